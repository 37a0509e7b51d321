/*
 * uORB/SubscriptionInterval.hpp as PX4 main declares it
 * (platforms/common/uORB/SubscriptionInterval.hpp@13a452ad48cc9e5da5387b938b61312464fdcbdf), without
 * the ORB_ID constructor: updated() is true only once interval_us has passed (simulated time) since
 * the last copy; the last-update time advances by the interval, kept within [now - interval, now].
 * Written for this project, not PX4 code.
 */
#pragma once

#include <uORB/uORB.h>
#include <px4_platform_common/defines.h>
#include <drivers/drv_hrt.h>

#include "uORBManager.hpp"
#include "Subscription.hpp"

namespace uORB
{

class SubscriptionInterval
{
public:

	/**
	 * @param meta The uORB metadata (usually from the ORB_ID() macro) for the topic.
	 * @param interval_us The requested maximum update interval in microseconds.
	 * @param instance The instance for multi sub.
	 */
	SubscriptionInterval(const orb_metadata *meta, uint32_t interval_us = 0, uint8_t instance = 0) :
		_subscription{meta, instance},
		_interval_us(interval_us)
	{}

	SubscriptionInterval() : _subscription{nullptr} {}

	~SubscriptionInterval() = default;

	bool subscribe() { return _subscription.subscribe(); }
	void unsubscribe() { _subscription.unsubscribe(); }

	bool advertised() { return _subscription.advertised(); }

	/** check if there is a new update (and the interval has passed) */
	bool updated()
	{
		if (advertised() && (hrt_elapsed_time(&_last_update) >= _interval_us)) {
			return _subscription.updated();
		}

		return false;
	}

	/** copy the struct if updated */
	bool update(void *dst)
	{
		if (updated()) {
			return copy(dst);
		}

		return false;
	}

	/** copy the struct */
	bool copy(void *dst)
	{
		if (_subscription.copy(dst)) {
			const hrt_abstime now = hrt_absolute_time();

			if (now > _interval_us) {
				// shift the last update forward, no further behind than one interval
				const hrt_abstime shifted = _last_update + _interval_us;
				const hrt_abstime lower = now - _interval_us;
				_last_update = (shifted < lower) ? lower : ((shifted > now) ? now : shifted);

			} else {
				_last_update = now;
			}

			return true;
		}

		return false;
	}

	bool		valid() const { return _subscription.valid(); }

	uint8_t		get_instance() const { return _subscription.get_instance(); }
	uint32_t        get_interval_us() const { return _interval_us; }
	unsigned	get_last_generation() const { return _subscription.get_last_generation(); }
	const orb_metadata *get_topic() const { return _subscription.get_topic(); }

	void		set_interval_us(uint32_t interval) { _interval_us = interval; }
	void		set_interval_ms(uint32_t interval) { _interval_us = interval * 1000; }

	/** set the last data update (in [now - interval, now]) */
	void		set_last_update(hrt_abstime t) { _last_update = t; }

protected:

	Subscription	_subscription;
	uint64_t	_last_update{0};	// last subscription update in microseconds
	uint32_t	_interval_us{0};	// maximum update interval in microseconds

};

} // namespace uORB
