/*
 * lib/perf/perf_counter.h as PX4 main declares it (src/lib/perf/perf_counter.h@10899c0fec5cc1d21abb899d8c6131a25098c81f),
 * without the hrt latency counters. Times are those of hrt_absolute_time(), the simulated clock (as
 * in PX4's lock-step SITL, where a computation takes no simulated time); the stand-in also records
 * each PC_ELAPSED event's thread CPU time, which the simulation reads through px4_standin_perf_get.
 * Written for this project, not PX4 code.
 */
#ifndef _SYSTEMLIB_PERF_COUNTER_H
#define _SYSTEMLIB_PERF_COUNTER_H value

#include <stdint.h>
#include <px4_platform_common/defines.h>

/** counter types */
enum perf_counter_type {
	PC_COUNT,    /**< count the number of times an event occurs */
	PC_ELAPSED,  /**< measure the time elapsed performing an event */
	PC_INTERVAL  /**< measure the interval between instances of an event */
};

struct perf_ctr_header;
typedef struct perf_ctr_header *perf_counter_t;

__BEGIN_DECLS

__EXPORT extern perf_counter_t perf_alloc(enum perf_counter_type type, const char *name);
__EXPORT extern perf_counter_t perf_alloc_once(enum perf_counter_type type, const char *name);
__EXPORT extern void perf_free(perf_counter_t handle);
__EXPORT extern void perf_count(perf_counter_t handle);
__EXPORT extern void perf_begin(perf_counter_t handle);
__EXPORT extern void perf_end(perf_counter_t handle);
__EXPORT extern void perf_set_elapsed(perf_counter_t handle, int64_t elapsed);
__EXPORT extern void perf_set_count(perf_counter_t handle, uint64_t count);
__EXPORT extern void perf_cancel(perf_counter_t handle);
__EXPORT extern void perf_reset(perf_counter_t handle);
__EXPORT extern void perf_print_counter(perf_counter_t handle);
__EXPORT extern void perf_print_counter_fd(int fd, perf_counter_t handle);
__EXPORT extern int perf_print_counter_buffer(char *buffer, int length, perf_counter_t handle);
__EXPORT extern void perf_print_all(int fd);

typedef void (*perf_callback)(perf_counter_t handle, void *user);
__EXPORT extern void perf_iterate_all(perf_callback cb, void *user);

__EXPORT extern void perf_reset_all(void);
__EXPORT extern uint64_t perf_event_count(perf_counter_t handle);
__EXPORT extern float perf_mean(perf_counter_t handle);

__END_DECLS

#endif
