/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
#include <stdint.h>
typedef uint64_t hrt_abstime;
hrt_abstime hrt_absolute_time();
