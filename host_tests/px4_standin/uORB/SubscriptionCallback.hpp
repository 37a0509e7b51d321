/*
 * uORB/SubscriptionCallback.hpp as PX4 main declares it
 * (platforms/common/uORB/SubscriptionCallback.hpp@0b21f690eb83d891189937d2161876d1158e38da), without
 * the intrusive list base (the broker keeps the registered callbacks): call() runs inside the
 * publisher's publish(); SubscriptionCallbackWorkItem schedules its px4::WorkItem on each
 * publication (or once required_updates are queued). Written for this project, not PX4 code.
 */
#pragma once

#include <uORB/SubscriptionInterval.hpp>
#include <px4_platform_common/px4_work_queue/WorkItem.hpp>

namespace uORB
{

// Subscription wrapper class with callbacks on new publications
class SubscriptionCallback : public SubscriptionInterval
{
public:
	/**
	 * @param meta The uORB metadata (usually from the ORB_ID() macro) for the topic.
	 * @param interval_us The requested maximum update interval in microseconds.
	 * @param instance The instance for multi sub.
	 */
	SubscriptionCallback(const orb_metadata *meta, uint32_t interval_us = 0, uint8_t instance = 0) :
		SubscriptionInterval(meta, interval_us, instance)
	{
	}

	virtual ~SubscriptionCallback()
	{
		unregisterCallback();
	};

	bool registerCallback()
	{
		if (!_registered) {
			if (_subscription.get_node() && Manager::register_callback(_subscription.get_node(), this)) {
				// registered
				_registered = true;

			} else {
				// force topic creation by subscribing with old API
				int fd = orb_subscribe_multi(_subscription.get_topic(), _subscription.get_instance());

				// try to register callback again
				if (_subscription.subscribe()) {
					if (_subscription.get_node() && Manager::register_callback(_subscription.get_node(), this)) {
						_registered = true;
					}
				}

				orb_unsubscribe(fd);
			}
		}

		return _registered;
	}

	void unregisterCallback()
	{
		if (_subscription.get_node()) {
			Manager::unregister_callback(_subscription.get_node(), this);
		}

		_registered = false;
	}

	/** change subscription instance (only instance 0 exists) */
	bool ChangeInstance(uint8_t instance)
	{
		return instance == get_instance();
	}

	virtual void call() = 0;

	bool registered() const { return _registered; }

protected:

	bool _registered{false};

};

// Subscription with callback that schedules a WorkItem
class SubscriptionCallbackWorkItem : public SubscriptionCallback
{
public:
	/**
	 * @param work_item The WorkItem that will be scheduled immediately on new publications.
	 * @param meta The uORB metadata (usually from the ORB_ID() macro) for the topic.
	 * @param instance The instance for multi sub.
	 */
	SubscriptionCallbackWorkItem(px4::WorkItem *work_item, const orb_metadata *meta, uint8_t instance = 0) :
		SubscriptionCallback(meta, 0, instance),	// interval 0
		_work_item(work_item)
	{
	}

	virtual ~SubscriptionCallbackWorkItem() = default;

	void call() override
	{
		// schedule immediately if updated (queue depth or subscription interval)
		uint8_t req = _required_updates.load();

		if ((req == 0)
		    || (Manager::updates_available(_subscription.get_node(), _subscription.get_last_generation()) >= req)) {
			if (updated()) {
				_work_item->ScheduleNow();
			}
		}
	}

	/** call back only once required_updates messages are queued */
	void set_required_updates(uint8_t required_updates)
	{
		_required_updates.store(required_updates);
	}

private:
	px4::WorkItem *_work_item;

	px4::atomic<uint8_t> _required_updates{0};
};

} // namespace uORB
