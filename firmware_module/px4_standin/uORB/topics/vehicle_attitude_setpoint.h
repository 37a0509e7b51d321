/* COMPILE-ONLY STAND-IN (see ../../README.md): the fields the module uses. */
#pragma once
#include <stdint.h>
#include <uORB/uORB.h>
struct vehicle_attitude_setpoint_s {
	uint64_t timestamp;
	float q_d[4];
	float thrust_body[3];
};
ORB_DECLARE(vehicle_attitude_setpoint);
