/* COMPILE-ONLY STAND-IN (see ../../README.md). */
#pragma once
#include <stdint.h>
#include <uORB/uORB.h>
struct parameter_update_s {
	uint64_t timestamp;
};
ORB_DECLARE(parameter_update);
