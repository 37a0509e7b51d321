/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
#include <px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp>
#include <uORB/uORB.h>
namespace uORB
{
class SubscriptionCallbackWorkItem
{
public:
	SubscriptionCallbackWorkItem(px4::ScheduledWorkItem *work_item, const orb_metadata *meta);
	bool registerCallback();
	void unregisterCallback();
	bool update(void *dst);
};
} // namespace uORB
