/*
 * drivers/drv_hrt.h as PX4 main declares it (src/drivers/drv_hrt.h@001bb4d7af9db15bdfca7e241cccd30b38a44079),
 * without the latency counters and the NuttX ioctl interface. hrt_absolute_time() is the simulated
 * clock of the stand-in's lock-step scheduler; callouts (hrt_call_*) fire in the simulation's thread
 * when the clock reaches their deadline, all threads of the process being blocked (as an interrupt
 * would). Written for this project, not PX4 code.
 */
#pragma once

#include <sys/types.h>
#include <stdbool.h>
#include <inttypes.h>
#include <time.h>

#include <px4_platform_common/time.h>
#include <visibility.h>

#ifndef PX4_STANDIN_SQ_ENTRY
#define PX4_STANDIN_SQ_ENTRY
/* singly-linked queue entry of PX4's <queue.h> */
struct sq_entry_s {
	struct sq_entry_s *flink;
};
#endif

__BEGIN_DECLS

/** absolute time in microseconds since the start of the simulation; never wraps or goes back */
typedef uint64_t hrt_abstime;

/** callout function type */
typedef void (*hrt_callout)(void *arg);

/** callout record */
typedef struct hrt_call {
	struct sq_entry_s link;

	hrt_abstime deadline;
	hrt_abstime period;
	hrt_callout callout;
	void *arg;
} *hrt_call_t;

/** absolute time in [us] (the simulated clock) */
__EXPORT extern hrt_abstime hrt_absolute_time(void);

static inline hrt_abstime ts_to_abstime(const struct timespec *ts)
{
	hrt_abstime result = (hrt_abstime)(ts->tv_sec) * 1000000;
	result += (hrt_abstime)(ts->tv_nsec / 1000);
	return result;
}

static inline void abstime_to_ts(struct timespec *ts, hrt_abstime abstime)
{
	ts->tv_sec = (time_t)(abstime / 1000000);
	abstime -= (hrt_abstime)(ts->tv_sec) * 1000000;
	ts->tv_nsec = (long)(abstime * 1000);
}

/** time since *then (0 if *then is in the future) */
static inline hrt_abstime hrt_elapsed_time(const hrt_abstime *then)
{
	hrt_abstime now = hrt_absolute_time();

	if (*then > now) {
		return 0;
	}

	return now - *then;
}

__EXPORT extern void hrt_store_absolute_time(volatile hrt_abstime *time);

/** callout(arg) after delay */
__EXPORT extern void hrt_call_after(struct hrt_call *entry, hrt_abstime delay, hrt_callout callout, void *arg);

/** callout(arg) at calltime */
__EXPORT extern void hrt_call_at(struct hrt_call *entry, hrt_abstime calltime, hrt_callout callout, void *arg);

/** callout(arg) after delay, then every interval (timed between scheduled times: no drift) */
__EXPORT extern void hrt_call_every(struct hrt_call *entry, hrt_abstime delay, hrt_abstime interval,
				    hrt_callout callout, void *arg);

/** true if a one-shot entry has been invoked and removed, or was never entered */
__EXPORT extern bool hrt_called(struct hrt_call *entry);

/** remove the entry from the callout list */
__EXPORT extern void hrt_cancel(struct hrt_call *entry);

__EXPORT extern void hrt_call_init(struct hrt_call *entry);

/** move the next deadline of an entry to now + delay */
__EXPORT extern void hrt_call_delay(struct hrt_call *entry, hrt_abstime delay);

__EXPORT extern void hrt_init(void);

__END_DECLS

#ifdef __cplusplus

namespace time_literals
{

/* integer literals of time units; the base unit is hrt_abstime in microseconds */
constexpr hrt_abstime operator ""_s(unsigned long long seconds)
{
	return hrt_abstime(seconds * 1000000ULL);
}

constexpr hrt_abstime operator ""_ms(unsigned long long milliseconds)
{
	return hrt_abstime(milliseconds * 1000ULL);
}

constexpr hrt_abstime operator ""_us(unsigned long long microseconds)
{
	return hrt_abstime(microseconds);
}

} /* namespace time_literals */

#endif /* __cplusplus */
