/* COMPILE-ONLY STAND-IN (see ../../README.md). */
#pragma once
#include <stdint.h>
namespace px4
{
struct wq_config_t {
	const char *name;
	uint16_t stacksize;
	int8_t relative_priority;
};
namespace wq_configurations
{
extern const wq_config_t nav_and_controllers;
extern const wq_config_t lp_default;
} // namespace wq_configurations
class ScheduledWorkItem
{
public:
	ScheduledWorkItem(const char *name, const wq_config_t &config);
	virtual ~ScheduledWorkItem() = default;
	void ScheduleNow();
	void ScheduleOnInterval(uint32_t interval_us, uint32_t delay_us = 0);
	void ScheduleClear();
protected:
	virtual void Run() = 0;
};
} // namespace px4
