/* COMPILE-ONLY STAND-IN (see ../../README.md): the fields the module uses. */
#pragma once
#include <stdint.h>
#include <uORB/uORB.h>
struct vehicle_attitude_s {
	uint64_t timestamp;
	uint64_t timestamp_sample;
	float q[4];
};
ORB_DECLARE(vehicle_attitude);
