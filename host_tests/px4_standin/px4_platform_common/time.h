/*
 * px4_platform_common/time.h of PX4 main in its lock-step variant (ENABLE_LOCKSTEP_SCHEDULER, as
 * px4_sitl builds it; platforms/common/include/px4_platform_common/time.h@25ed6b67fb1174d88b4834076ec812c3fabd139d):
 * px4_usleep / px4_sleep / px4_clock_gettime read and wait on the simulated clock (runtime/sched.cpp).
 * Written for this project, not PX4 code.
 */
#pragma once

#include <pthread.h>
#include <sys/types.h>
#include <time.h>
#include <unistd.h>

#include <visibility.h>

__BEGIN_DECLS
/* CLOCK_MONOTONIC and CLOCK_REALTIME: the simulated clock; other clocks: the system's */
__EXPORT int px4_clock_gettime(clockid_t clk_id, struct timespec *tp);
__EXPORT int px4_usleep(useconds_t usec);
__EXPORT unsigned int px4_sleep(unsigned int seconds);
__END_DECLS
