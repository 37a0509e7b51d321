/*
 * px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp as PX4 main declares it
 * (platforms/common/include/px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp@1c346a1b765890ec46ca9e994ac97683a19ba6d9),
 * without print_run_status: the schedule is an hrt callout (drivers/drv_hrt.h) that calls
 * ScheduleNow() at each deadline of the simulated clock (runtime/work_queue.cpp, after
 * platforms/common/px4_work_queue/ScheduledWorkItem.cpp@1357b10ee3395d741ab928435adddac7be0f060f).
 * Written for this project, not PX4 code.
 */
#pragma once

#include "WorkItem.hpp"

#include <drivers/drv_hrt.h>

namespace px4
{

class ScheduledWorkItem : public WorkItem
{
public:

	/** schedule the next run delay_us from now */
	void ScheduleDelayed(uint32_t delay_us);

	/** schedule a run every interval_us, the first delay_us from now */
	void ScheduleOnInterval(uint32_t interval_us, uint32_t delay_us = 0);

	/** clear any scheduled work */
	void ScheduleClear();

protected:

	ScheduledWorkItem(const char *name, const wq_config_t &config) : WorkItem(name, config) {}
	virtual ~ScheduledWorkItem() override;

private:

	virtual void Run() override = 0;

	static void	schedule_trampoline(void *arg);

	hrt_call	_call{};
};

} // namespace px4
