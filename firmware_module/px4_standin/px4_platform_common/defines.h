/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
#define __EXPORT __attribute__((visibility("default")))
#define PX4_OK 0
#define PX4_ERROR (-1)
