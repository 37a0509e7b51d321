/*
 * The stand-in's in-process uORB broker: one node per topic (instance 0), a queue of the topic's
 * length (rounded up to a power of two, as PX4's DeviceNode::update_queue_size does), a generation
 * counter per node. Semantics after PX4 main's platforms/common/uORB/uORBDeviceNode.hpp@3f67814fd0a4c7ec1986431d7bef82b150015d2a
 * (copy: the latest message for a queue of 1; else the one after the reader's generation, the
 * oldest still queued if the reader fell behind, counting the lost ones) and uORBDeviceNode.cpp
 * (write: store at generation % queue, advance the generation, call the registered callbacks inside
 * the publication; get_initial_generation: a new subscriber sees the latest message).
 * The orb_* C API is the one PX4 main's uORB.h declares (handles: node pointers and small ints).
 * One lock per topic (as PX4's per-node lock), so that two threads using different topics are not
 * ordered by the broker (ThreadSanitizer then still sees races between them).
 * Not PX4 code.
 */
#ifndef MODULE_NAME
#define MODULE_NAME "uorb"
#endif

#include "internal.hpp"

#include <px4_platform_common/defines.h>
#include <sim/px4_standin_sim.h>
#include <uORB/Subscription.hpp>
#include <uORB/SubscriptionCallback.hpp>
#include <uORB/uORB.h>
#include <uORB/uORBManager.hpp>

#include <algorithm>
#include <atomic>
#include <cstring>
#include <mutex>
#include <string>
#include <vector>

namespace
{

/* one topic; all fields but the atomics, name and size (fixed at creation) guarded by mtx */
struct Node {
	std::recursive_mutex mtx; // per topic, as PX4's DeviceNode lock; recursive: callbacks run inside a publication
	std::string name;
	const orb_metadata *meta{nullptr}; // nullptr while only known by name (published from outside)
	size_t size{0};
	unsigned queue{1};
	std::vector<uint8_t> data;          // size * queue, allocated on the first publication
	std::atomic<unsigned> generation{0}; // messages published
	bool data_valid{false};
	std::atomic<int> publishers{0};
	std::atomic<bool> external{false};   // published by name from outside the process
	std::vector<uORB::SubscriptionCallback *> callbacks;
	uint64_t lost{0};
	int subscribers{0};
};

struct CSub {
	Node *node{nullptr};
	unsigned generation{0};
	uint64_t interval_us{0};
	hrt_abstime last_update{0};
	bool used{false};
};

/* the broker's state, immortal (Subscription objects may outlive a reset). Locks: list_mtx (the
 * node list, the registered topics) before a node's mtx; csub_mtx (the C API's subscriptions)
 * before a node's mtx; a node's mtx before the scheduler's (callbacks schedule work items). */
struct Broker {
	std::mutex list_mtx;
	std::vector<Node *> nodes;
	std::vector<const orb_metadata *> registered;
	std::mutex csub_mtx;
	std::vector<CSub> csubs;
};

Broker &broker()
{
	static Broker *b = new Broker();
	return *b;
}

using ListLock = std::lock_guard<std::mutex>;
using NodeLock = std::lock_guard<std::recursive_mutex>;

unsigned round_pow2(unsigned q)
{
	unsigned p = 1;

	while (p < q && p < 128) {
		p <<= 1;
	}

	return p;
}

/* list_mtx held */
Node *find(const char *name)
{
	for (Node *n : broker().nodes) {
		if (n->name == name) {
			return n;
		}
	}

	return nullptr;
}

/* list_mtx held */
const orb_metadata *registered_meta(const char *name)
{
	for (const orb_metadata *m : broker().registered) {
		if (strcmp(m->o_name, name) == 0) {
			return m;
		}
	}

	return nullptr;
}

/* node mtx held: a queue can only grow before the first publication (PX4: update_queue_size) */
void grow_queue(Node *n, unsigned q)
{
	const unsigned p = round_pow2(q);

	if (n->data.empty() && p > n->queue) {
		n->queue = p;
	}
}

/* node mtx held */
void adopt_meta(Node *n, const orb_metadata *meta)
{
	if (n->meta == nullptr && meta != nullptr && meta->o_size == n->size) {
		n->meta = meta;
		grow_queue(n, meta->o_queue);
	}
}

/* list_mtx held */
Node *create(const char *name, const orb_metadata *meta, size_t size)
{
	Node *n = new Node();
	n->name = name;
	n->meta = meta;
	n->size = (meta != nullptr) ? meta->o_size : size;

	if (meta != nullptr) {
		grow_queue(n, meta->o_queue);
	}

	broker().nodes.push_back(n);
	return n;
}

/* the node of meta, created if needed; nullptr if a node of that name has another size */
Node *find_or_create(const orb_metadata *meta)
{
	ListLock ll(broker().list_mtx);
	Node *n = find(meta->o_name);

	if (n == nullptr) {
		return create(meta->o_name, meta, meta->o_size);
	}

	NodeLock nl(n->mtx);
	adopt_meta(n, meta);
	return (n->size == meta->o_size) ? n : nullptr;
}

Node *find_by_name(const char *name)
{
	ListLock ll(broker().list_mtx);
	return find(name);
}

/* node mtx held */
void write(Node *n, const void *data)
{
	if (n->data.empty()) {
		n->data.resize(n->size * n->queue);
	}

	const unsigned generation = n->generation.load();
	memcpy(&n->data[n->size * (generation % n->queue)], data, n->size);
	n->generation.store(generation + 1);
	n->data_valid = true;

	// callbacks, inside the publication (PX4 calls them within its ATOMIC_ENTER)
	for (size_t i = 0; i < n->callbacks.size(); ++i) {
		n->callbacks[i]->call();
	}
}

bool in_range(unsigned left, unsigned value, unsigned right)
{
	if (right > left) {
		return (left <= value) && (value <= right);
	}

	return (left <= value) || (value <= right); // wrapped around
}

/* node mtx held */
bool copy(Node *n, void *dst, unsigned &generation)
{
	if (!n->data_valid) {
		return false;
	}

	const unsigned current = n->generation.load();

	if (n->queue == 1) {
		if (dst != nullptr) {
			memcpy(dst, &n->data[0], n->size);
		}

		generation = current;
		return true;
	}

	if (current == generation) {
		--generation; // already read the latest: return it again
	}

	if (!in_range(current - n->queue, generation, current - 1)) {
		n->lost += (current - n->queue) - generation; // too far behind: overwritten
		generation = current - n->queue;
	}

	if (dst != nullptr) {
		memcpy(dst, &n->data[n->size * (generation % n->queue)], n->size);
	}

	++generation;
	return true;
}

/* node mtx held */
unsigned initial_generation(const Node *n)
{
	return n->generation.load() - (n->data_valid ? 1 : 0);
}

bool advertised(const Node *n)
{
	return n->publishers.load() > 0 || n->external.load();
}

/* csub_mtx held */
CSub *csub(int handle)
{
	Broker &b = broker();

	if (handle < 0 || static_cast<size_t>(handle) >= b.csubs.size() || !b.csubs[static_cast<size_t>(handle)].used) {
		return nullptr;
	}

	return &b.csubs[static_cast<size_t>(handle)];
}

} // namespace

namespace uORB
{

/* ---- Manager ----------------------------------------------------------------------------------- */

void *Manager::orb_add_internal_subscriber(const struct orb_metadata *meta, uint8_t instance, unsigned *initial)
{
	if (meta == nullptr || instance != 0) {
		return nullptr;
	}

	Node *n = find_by_name(meta->o_name);

	if (n == nullptr) {
		return nullptr; // the topic does not exist yet (PX4: the subscription stays invalid until then)
	}

	NodeLock nl(n->mtx);
	adopt_meta(n, meta);

	if (n->size != meta->o_size) {
		return nullptr;
	}

	n->subscribers++;
	*initial = initial_generation(n);
	return n;
}

void Manager::orb_remove_internal_subscriber(void *node_handle)
{
	Node *n = static_cast<Node *>(node_handle);
	NodeLock nl(n->mtx);
	n->subscribers--;
}

uint8_t Manager::orb_get_queue_size(const void *node_handle)
{
	Node *n = static_cast<Node *>(const_cast<void *>(node_handle));
	NodeLock nl(n->mtx);
	return static_cast<uint8_t>(n->queue);
}

bool Manager::orb_data_copy(void *node_handle, void *dst, unsigned &generation, bool only_if_updated)
{
	Node *n = static_cast<Node *>(node_handle);
	NodeLock nl(n->mtx);

	if (only_if_updated && n->generation.load() == generation) {
		return false;
	}

	return copy(n, dst, generation);
}

bool Manager::register_callback(void *node_handle, SubscriptionCallback *callback_sub)
{
	if (node_handle == nullptr || callback_sub == nullptr) {
		return false;
	}

	Node *n = static_cast<Node *>(node_handle);
	NodeLock nl(n->mtx);

	if (std::find(n->callbacks.begin(), n->callbacks.end(), callback_sub) == n->callbacks.end()) {
		n->callbacks.push_back(callback_sub);
	}

	return true;
}

void Manager::unregister_callback(void *node_handle, SubscriptionCallback *callback_sub)
{
	Node *n = static_cast<Node *>(node_handle);
	NodeLock nl(n->mtx);
	n->callbacks.erase(std::remove(n->callbacks.begin(), n->callbacks.end(), callback_sub), n->callbacks.end());
}

uint8_t Manager::orb_get_instance(const void *node_handle)
{
	(void)node_handle;
	return 0;
}

unsigned Manager::updates_available(const void *node_handle, unsigned last_generation)
{
	return static_cast<const Node *>(node_handle)->generation.load() - last_generation;
}

bool Manager::is_advertised(const void *node_handle)
{
	return advertised(static_cast<const Node *>(node_handle));
}

int Manager::orb_publish(const struct orb_metadata *meta, orb_advert_t handle, const void *data)
{
	Node *n = static_cast<Node *>(handle);

	if (n == nullptr || meta == nullptr || data == nullptr || n->name != meta->o_name || n->size != meta->o_size) {
		return PX4_ERROR;
	}

	NodeLock nl(n->mtx);
	write(n, data);
	return PX4_OK;
}

int Manager::orb_unadvertise(orb_advert_t handle)
{
	Node *n = static_cast<Node *>(handle);

	if (n == nullptr) {
		return PX4_ERROR;
	}

	int p = n->publishers.load();

	while (p > 0 && !n->publishers.compare_exchange_weak(p, p - 1)) {}

	return PX4_OK;
}

int Manager::orb_exists(const struct orb_metadata *meta, int instance)
{
	if (meta == nullptr || instance != 0) {
		return PX4_ERROR;
	}

	const Node *n = find_by_name(meta->o_name);
	return (n != nullptr && advertised(n)) ? PX4_OK : PX4_ERROR;
}

/* ---- Subscription ------------------------------------------------------------------------------ */

Subscription::Subscription(const orb_metadata *meta, uint8_t instance) :
	_meta(meta),
	_instance(instance)
{
	subscribe();
}

Subscription::Subscription(const Subscription &other) : _meta(other._meta), _instance(other._instance) {}

Subscription::Subscription(const Subscription &&other) noexcept : _meta(other._meta), _instance(other._instance) {}

Subscription &Subscription::operator=(const Subscription &other)
{
	if (this == &other) {
		return *this;
	}

	unsubscribe();
	_meta = other._meta;
	_instance = other._instance;
	return *this;
}

Subscription &Subscription::operator=(Subscription &&other) noexcept
{
	unsubscribe();
	_meta = other._meta;
	_instance = other._instance;
	return *this;
}

Subscription::~Subscription()
{
	unsubscribe();
}

bool Subscription::subscribe()
{
	if (_node != nullptr) {
		return true;
	}

	if (_meta != nullptr) {
		unsigned initial = 0;
		void *node = Manager::orb_add_internal_subscriber(_meta, _instance, &initial);

		if (node != nullptr) {
			_node = node;
			_last_generation = initial;
			return true;
		}
	}

	return false;
}

void Subscription::unsubscribe()
{
	if (_node != nullptr) {
		Manager::orb_remove_internal_subscriber(_node);
	}

	_node = nullptr;
	_last_generation = 0;
}

bool Subscription::advertised()
{
	return subscribe() && Manager::is_advertised(_node);
}

bool Subscription::updated()
{
	return subscribe() && Manager::updates_available(_node, _last_generation) > 0;
}

bool Subscription::update(void *dst)
{
	return subscribe() && Manager::orb_data_copy(_node, dst, _last_generation, true);
}

bool Subscription::copy(void *dst)
{
	return subscribe() && Manager::orb_data_copy(_node, dst, _last_generation, false);
}

bool Subscription::ChangeInstance(uint8_t instance)
{
	return instance == _instance;
}

} // namespace uORB

/* ---- the orb_* C API ---------------------------------------------------------------------------- */

orb_advert_t orb_advertise_queue(const struct orb_metadata *meta, const void *data, unsigned int queue_size)
{
	if (meta == nullptr) {
		return nullptr;
	}

	Node *n = find_or_create(meta);

	if (n == nullptr) {
		return nullptr;
	}

	NodeLock nl(n->mtx);
	grow_queue(n, std::max<unsigned>(queue_size, meta->o_queue));
	n->publishers.fetch_add(1);

	if (data != nullptr) {
		write(n, data);
	}

	return n;
}

orb_advert_t orb_advertise(const struct orb_metadata *meta, const void *data)
{
	return orb_advertise_queue(meta, data, (meta != nullptr) ? meta->o_queue : 1);
}

orb_advert_t orb_advertise_multi(const struct orb_metadata *meta, const void *data, int *instance)
{
	if (instance != nullptr) {
		*instance = 0; // the stand-in has instance 0 only
	}

	return orb_advertise(meta, data);
}

orb_advert_t orb_advertise_multi_queue(const struct orb_metadata *meta, const void *data, int *instance,
				       unsigned int queue_size)
{
	if (instance != nullptr) {
		*instance = 0;
	}

	return orb_advertise_queue(meta, data, queue_size);
}

int orb_unadvertise(orb_advert_t handle)
{
	return uORB::Manager::orb_unadvertise(handle);
}

int orb_publish(const struct orb_metadata *meta, orb_advert_t handle, const void *data)
{
	return uORB::Manager::orb_publish(meta, handle, data);
}

int orb_subscribe(const struct orb_metadata *meta)
{
	if (meta == nullptr) {
		return PX4_ERROR;
	}

	Node *n = find_or_create(meta); // subscribing creates the topic (PX4's node_open)

	if (n == nullptr) {
		return PX4_ERROR;
	}

	CSub s;
	s.node = n;
	s.used = true;
	{
		NodeLock nl(n->mtx);
		n->subscribers++;
		s.generation = initial_generation(n);
	}

	Broker &b = broker();
	std::lock_guard<std::mutex> cl(b.csub_mtx);

	for (size_t i = 0; i < b.csubs.size(); ++i) {
		if (!b.csubs[i].used) {
			b.csubs[i] = s;
			return static_cast<int>(i);
		}
	}

	b.csubs.push_back(s);
	return static_cast<int>(b.csubs.size() - 1);
}

int orb_subscribe_multi(const struct orb_metadata *meta, unsigned instance)
{
	return (instance == 0) ? orb_subscribe(meta) : PX4_ERROR;
}

int orb_unsubscribe(int handle)
{
	std::lock_guard<std::mutex> cl(broker().csub_mtx);
	CSub *s = csub(handle);

	if (s == nullptr) {
		return PX4_ERROR;
	}

	{
		NodeLock nl(s->node->mtx);
		s->node->subscribers--;
	}

	*s = CSub();
	return PX4_OK;
}

int orb_copy(const struct orb_metadata *meta, int handle, void *buffer)
{
	std::lock_guard<std::mutex> cl(broker().csub_mtx);
	CSub *s = csub(handle);

	if (s == nullptr || meta == nullptr || s->node->name != meta->o_name) {
		return PX4_ERROR;
	}

	NodeLock nl(s->node->mtx);

	if (!copy(s->node, buffer, s->generation)) {
		return PX4_ERROR;
	}

	s->last_update = hrt_absolute_time();
	return PX4_OK;
}

int orb_check(int handle, bool *updated)
{
	std::lock_guard<std::mutex> cl(broker().csub_mtx);
	CSub *s = csub(handle);

	if (s == nullptr || updated == nullptr) {
		return PX4_ERROR;
	}

	*updated = s->node->generation.load() != s->generation
		   && hrt_absolute_time() >= s->last_update + s->interval_us;
	return PX4_OK;
}

int orb_exists(const struct orb_metadata *meta, int instance)
{
	return uORB::Manager::orb_exists(meta, instance);
}

int orb_group_count(const struct orb_metadata *meta)
{
	return (orb_exists(meta, 0) == PX4_OK) ? 1 : 0;
}

int orb_set_interval(int handle, unsigned interval)
{
	std::lock_guard<std::mutex> cl(broker().csub_mtx);
	CSub *s = csub(handle);

	if (s == nullptr) {
		return PX4_ERROR;
	}

	s->interval_us = static_cast<uint64_t>(interval) * 1000U; // [ms], as PX4's orb_set_interval
	return PX4_OK;
}

int orb_get_interval(int handle, unsigned *interval)
{
	std::lock_guard<std::mutex> cl(broker().csub_mtx);
	CSub *s = csub(handle);

	if (s == nullptr || interval == nullptr) {
		return PX4_ERROR;
	}

	*interval = static_cast<unsigned>(s->interval_us / 1000U);
	return PX4_OK;
}

/* ---- the simulation's C API (topics) ------------------------------------------------------------ */

int px4_standin_register_topic(const struct orb_metadata *meta)
{
	if (meta == nullptr || meta->o_name == nullptr) {
		return -1;
	}

	Broker &b = broker();
	ListLock ll(b.list_mtx);

	if (registered_meta(meta->o_name) == nullptr) {
		b.registered.push_back(meta);
	}

	Node *n = find(meta->o_name);

	if (n != nullptr) {
		NodeLock nl(n->mtx);
		adopt_meta(n, meta);
		return (n->size == meta->o_size) ? 0 : -1;
	}

	return 0;
}

int px4_standin_publish(const char *topic, const void *data, size_t size)
{
	if (topic == nullptr || data == nullptr) {
		return -1;
	}

	Node *n;
	{
		ListLock ll(broker().list_mtx);
		n = find(topic);

		if (n == nullptr) {
			n = create(topic, registered_meta(topic), size);
		}
	}

	if (n->size != size) {
		return -1;
	}

	NodeLock nl(n->mtx);
	n->external.store(true);
	write(n, data);
	return 0;
}

long long px4_standin_copy(const char *topic, void *data, size_t size)
{
	if (topic == nullptr) {
		return -1;
	}

	Node *n = find_by_name(topic);

	if (n == nullptr || n->size != size) {
		return -1;
	}

	NodeLock nl(n->mtx);

	if (!n->data_valid) {
		return 0;
	}

	const unsigned generation = n->generation.load();

	if (data != nullptr) {
		memcpy(data, &n->data[n->size * ((generation - 1) % n->queue)], n->size);
	}

	return static_cast<long long>(generation);
}

long long px4_standin_topic_lost(const char *topic)
{
	if (topic == nullptr) {
		return -1;
	}

	Node *n = find_by_name(topic);

	if (n == nullptr) {
		return -1;
	}

	NodeLock nl(n->mtx);
	return static_cast<long long>(n->lost);
}

namespace px4_standin
{

void uorb_reset()
{
	Broker &b = broker();
	{
		std::lock_guard<std::mutex> cl(b.csub_mtx);
		b.csubs.clear();
	}
	ListLock ll(b.list_mtx);

	for (Node *n : b.nodes) {
		NodeLock nl(n->mtx);
		n->data.clear();
		n->data.shrink_to_fit();
		n->generation.store(0);
		n->data_valid = false;
		n->publishers.store(0);
		n->external.store(false);
		n->callbacks.clear();
		n->lost = 0;
		n->subscribers = 0;
		n->queue = 1;

		if (n->meta != nullptr) {
			grow_queue(n, n->meta->o_queue);
		}
	}
}

} // namespace px4_standin
