/* COMPILE-ONLY STAND-IN (see ../../README.md): the fields the module uses. */
#pragma once
#include <stdint.h>
#include <uORB/uORB.h>
struct vehicle_control_mode_s {
	uint64_t timestamp;
	bool flag_armed;
	bool flag_control_offboard_enabled;
};
ORB_DECLARE(vehicle_control_mode);
