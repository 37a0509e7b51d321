/* COMPILE-ONLY STAND-IN (see ../../README.md): the fields the module uses. */
#pragma once
#include <stdint.h>
#include <uORB/uORB.h>
struct vehicle_local_position_s {
	uint64_t timestamp;
	uint64_t timestamp_sample;
	float x, y, z, vx, vy, vz, heading;
	bool xy_valid, z_valid;
	uint8_t xy_reset_counter, z_reset_counter;
};
ORB_DECLARE(vehicle_local_position);
