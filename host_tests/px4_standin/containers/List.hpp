/* STAND-IN for PX4's src/include/containers/List.hpp (see ../README.md): the intrusive singly linked
 * list ModuleParams keeps its children in. Same names (ListNode<T>, List<T> with add, remove, empty,
 * size, begin/end iteration over T); written for the stand-in, only the part ModuleParams uses. */
#pragma once

#include <stddef.h>

template<class T>
class ListNode
{
public:
	void setSibling(T sibling) { _list_node_sibling = sibling; }
	const T getSibling() const { return _list_node_sibling; }

protected:
	T _list_node_sibling{nullptr};
};

template<class T>
class List
{
public:
	void add(T newNode)
	{
		if (_head == nullptr) {
			_head = newNode;
			return;
		}

		T node = _head;

		while (node->getSibling() != nullptr) {
			node = node->getSibling();
		}

		node->setSibling(newNode);
	}

	bool remove(T removeNode)
	{
		if (removeNode == nullptr) {
			return false;
		}

		if (_head == removeNode) {
			_head = _head->getSibling();
			removeNode->setSibling(nullptr);
			return true;
		}

		for (T node = _head; node != nullptr; node = node->getSibling()) {
			if (node->getSibling() == removeNode) {
				node->setSibling(removeNode->getSibling());
				removeNode->setSibling(nullptr);
				return true;
			}
		}

		return false;
	}

	struct Iterator {
		T node;
		explicit Iterator(T v) : node(v) {}
		operator T() const { return node; }
		T operator*() const { return node; }
		Iterator &operator++()
		{
			if (node) {
				node = node->getSibling();
			}

			return *this;
		}
		bool operator!=(const Iterator &other) const { return node != other.node; }
	};

	Iterator begin() { return Iterator(_head); }
	Iterator end() { return Iterator(nullptr); }

	bool empty() const { return _head == nullptr; }

	size_t size() const
	{
		size_t n = 0;

		for (T node = _head; node != nullptr; node = node->getSibling()) {
			n++;
		}

		return n;
	}

	const T getHead() const { return _head; }

protected:
	T _head{nullptr};
};
