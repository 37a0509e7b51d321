/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
#include <stdint.h>
#include <uORB/uORB.h>
namespace uORB
{
class Subscription
{
public:
	explicit Subscription(const orb_metadata *meta);
	bool update(void *dst);
	bool copy(void *dst);
	bool updated();
};
class SubscriptionInterval
{
public:
	SubscriptionInterval(const orb_metadata *meta, uint32_t interval_us);
	bool update(void *dst);
	bool copy(void *dst);
	bool updated();
};
} // namespace uORB
