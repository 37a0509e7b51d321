/*
 * uORB/Subscription.hpp: Subscription and SubscriptionData as PX4 main declares them
 * (platforms/common/uORB/Subscription.hpp@0367185e3c0b5b8c7850aff0f6fc7cd1bc69e422, members after
 * platforms/common/uORB/Subscription.cpp@002d0ab4fd6abe64d2d9025687029344a6e53696), on the
 * stand-in's broker (runtime/uorb.cpp). Differences: the topic is kept as its metadata pointer (PX4
 * keeps an ORB_ID enum, and also has constructors taking one), only instance 0 exists.
 * Semantics as PX4's: a new subscriber sees the latest message published before it subscribed as
 * updated; update() copies only when there is something new; with a queue longer than 1, successive
 * update() calls return the missed messages in order (the oldest still queued first).
 * Written for this project, not PX4 code.
 */
#pragma once

#include <uORB/uORB.h>
#include <px4_platform_common/defines.h>

#include "uORBManager.hpp"

namespace uORB
{

class SubscriptionCallback;

class Subscription
{
public:

	/**
	 * @param meta The uORB metadata (usually from the ORB_ID() macro) for the topic.
	 * @param instance The instance for multi sub (the stand-in has instance 0 only).
	 */
	Subscription(const orb_metadata *meta = nullptr, uint8_t instance = 0);

	// copies subscribe anew (the topic and instance are copied, not the subscription state)
	Subscription(const Subscription &other);
	Subscription(const Subscription &&other) noexcept;
	Subscription &operator=(const Subscription &other);
	Subscription &operator=(Subscription &&other) noexcept;

	~Subscription();

	bool subscribe();
	void unsubscribe();

	bool valid() const { return _node != nullptr; }
	bool advertised();

	/** check if there is a new update */
	bool updated();

	/** copy the struct if updated */
	bool update(void *dst);

	/** copy the struct (the latest, or the next one queued) */
	bool copy(void *dst);

	/** change subscription instance (only instance 0 exists) */
	bool ChangeInstance(uint8_t instance);

	uint8_t  get_instance() const { return _instance; }
	unsigned get_last_generation() const { return (_node != nullptr) ? _last_generation : 0; }
	const orb_metadata *get_topic() const { return _meta; }

protected:

	friend class SubscriptionCallback;
	friend class SubscriptionCallbackWorkItem;

	void *get_node() { return _node; }

	void *_node{nullptr};

	unsigned _last_generation{0}; /**< last generation the subscriber has seen */

	const orb_metadata *_meta{nullptr};
	uint8_t _instance{0};
};

// Subscription wrapper class with data
template<class T>
class SubscriptionData : public Subscription
{
public:
	SubscriptionData(const orb_metadata *meta, uint8_t instance = 0) :
		Subscription(meta, instance)
	{
		copy(&_data);
	}

	~SubscriptionData() = default;

	// no copy, assignment, move, move assignment
	SubscriptionData(const SubscriptionData &) = delete;
	SubscriptionData &operator=(const SubscriptionData &) = delete;
	SubscriptionData(SubscriptionData &&) = delete;
	SubscriptionData &operator=(SubscriptionData &&) = delete;

	// update the embedded struct.
	bool update() { return Subscription::update((void *)(&_data)); }

	const T &get() const { return _data; }

private:

	T _data{};
};

} // namespace uORB
