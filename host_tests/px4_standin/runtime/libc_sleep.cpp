/*
 * usleep / sleep of a managed thread wait on the simulated clock (px4_usleep); elsewhere they sleep
 * for real. This interposes libc's functions where the runtime is linked into the executable (or a
 * shared object linked with -Wl,-Bsymbolic); PX4's own lock-step build leaves them real, so modules
 * should call px4_usleep. Not PX4 code.
 */
#ifndef MODULE_NAME
#define MODULE_NAME "standin"
#endif

#include "internal.hpp"

#include <cerrno>

#include <time.h>
#include <unistd.h>

extern "C" int usleep(useconds_t usec)
{
	if (px4_standin::self() != nullptr) {
		px4_standin::sim_sleep_us(usec);
		return 0;
	}

	struct timespec ts;
	ts.tv_sec = static_cast<time_t>(usec / 1000000U);
	ts.tv_nsec = static_cast<long>((usec % 1000000U) * 1000U);

	while (nanosleep(&ts, &ts) != 0) {
		if (errno != EINTR) {
			return -1;
		}
	}

	return 0;
}

extern "C" unsigned int sleep(unsigned int seconds)
{
	if (px4_standin::self() != nullptr) {
		px4_standin::sim_sleep_us(static_cast<uint64_t>(seconds) * 1000000U);
		return 0;
	}

	struct timespec ts;
	ts.tv_sec = static_cast<time_t>(seconds);
	ts.tv_nsec = 0;

	while (nanosleep(&ts, &ts) != 0) {
		if (errno != EINTR) {
			return static_cast<unsigned int>(ts.tv_sec);
		}
	}

	return 0;
}
