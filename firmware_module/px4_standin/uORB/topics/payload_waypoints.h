/* COMPILE-ONLY STAND-IN (see ../../README.md): what PX4 generates from msg/PayloadWaypoints.msg. */
#pragma once
#include <stdint.h>
#include <uORB/uORB.h>
struct payload_waypoints_s {
	uint64_t timestamp;
	uint64_t t0;
	uint8_t count;
	float t[64], x[64], y[64], z[64];
};
ORB_DECLARE(payload_waypoints);
