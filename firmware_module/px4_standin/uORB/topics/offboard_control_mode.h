/* COMPILE-ONLY STAND-IN (see ../../README.md): the fields the module uses. */
#pragma once
#include <stdint.h>
#include <uORB/uORB.h>
struct offboard_control_mode_s {
	uint64_t timestamp;
	bool position, velocity, acceleration, attitude, body_rate;
};
ORB_DECLARE(offboard_control_mode);
