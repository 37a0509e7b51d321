/*
 * px4_platform_common/defines.h: the part the stand-in needs, as PX4 main declares it for POSIX
 * (platforms/common/include/px4_platform_common/defines.h@00d281a512d1d91250511f8ff810dbbda41fe216).
 * Written for this project, not PX4 code.
 */
#pragma once

#include <visibility.h>

#define PX4_ERROR (-1)
#define PX4_OK 0

#ifdef __cplusplus
static inline constexpr bool PX4_ISFINITE(float x) { return __builtin_isfinite(x); }
static inline constexpr bool PX4_ISFINITE(double x) { return __builtin_isfinite(x); }
#else
#define PX4_ISFINITE(x) __builtin_isfinite(x)
#endif

/* POSIX build */
#define OK 0
#define ERROR -1

/* float literals of common constants (PX4 does not rely on M_PI) */
#define M_PI_F 3.14159265f
#define M_TWOPI_F 6.28318531f
#define M_PI_2_F 1.57079632f
#define M_DEG_TO_RAD_F 0.0174532925f
#define M_RAD_TO_DEG_F 57.2957795f
#define M_DEG_TO_RAD 0.017453292519943295
#define M_RAD_TO_DEG 57.295779513082323
