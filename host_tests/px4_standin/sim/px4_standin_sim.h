/*
 * The simulation's C API to the PX4 stand-in's runtime (not a PX4 interface).
 *
 * One thread, the "driver" (the flight harness: Python through cffi/ctypes, or a test program),
 * owns the simulated clock. Between its calls every thread the runtime manages (work queue threads,
 * tasks of px4_task_spawn_cmd, shell tasks of px4_standin_command_start) is blocked: the driver may
 * publish, copy and read freely. px4_standin_advance_to(t) runs them, lock-step, until every work
 * item due up to t has run and every task waits beyond t or on something; see README.md "Runtime".
 * Unless stated otherwise a function returns 0 on success and -1 on error, and must be called from
 * the driver (not from a managed thread).
 */
#pragma once

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

struct orb_metadata;

/* ---- clock and lock-step ------------------------------------------------------------------ */

/** Run everything due at the current time, then advance the clock event by event (callouts,
 *  sleeps) up to t_us [us] and set it to t_us. -1 if t_us is in the past or if called from a
 *  managed thread or a callout. */
int px4_standin_advance_to(uint64_t t_us);

/** Like px4_standin_advance_to, but what is due exactly at t_us (sleeps ending, callouts) is left
 *  pending: the clock stops at t_us, and the next advance runs those threads together with the
 *  work the caller triggers at t_us (e.g. by publishing sensor data), in one wave (see
 *  px4_standin_set_concurrent). */
int px4_standin_advance_before(uint64_t t_us);

/** the simulated time [us] (hrt_absolute_time()) */
uint64_t px4_standin_now(void);

/** Stop everything and start over at time 0: running modules' objects are deleted (their
 *  Descriptors marked stopped; their tasks are still alive then), then tasks still alive are
 *  parked (never run again), work queue threads stop, topics are emptied (nodes stay allocated),
 *  callouts cleared, perf records of freed counters dropped, reset hooks called. Registered mains
 *  and topics stay. */
void px4_standin_reset(void);

/** Scheduling of the threads runnable at one simulated instant: 0 (default) one at a time in a
 *  fixed order (priority, then creation): deterministic; 1 all at once: concurrent, like PX4's
 *  lock-step SITL (for ThreadSanitizer to see races between them), not deterministic. Only while
 *  no managed thread exists (after reset, before start). */
int px4_standin_set_concurrent(int on);

/** FNV-1a digest of the schedule so far (each grant: time and thread id); equal digests of two
 *  runs mean the same interleaving */
uint64_t px4_standin_schedule_digest(void);

/** real-time seconds a granted thread may run without blocking before the runtime reports the
 *  stall (thread states on stderr) and aborts; default 300 */
void px4_standin_set_stall_timeout(double seconds);

/** managed tasks (px4_task_spawn_cmd, shells) that have neither returned nor been parked */
int px4_standin_live_tasks(void);

/* ---- shell ----------------------------------------------------------------------------------- */

/** register `<name>_main` under name (as PX4's builtin command list) */
int px4_standin_register_main(const char *name, int (*main_fn)(int argc, char **argv));

/** Run a command line ("payload_mpc start") in the calling thread: the registered main with
 *  argv split at spaces. Returns the main's return value, or -1 if no such command. If the command
 *  sleeps (px4_usleep, e.g. "stop" waiting for the module to exit), the clock is advanced to its
 *  wake-up with no other input arriving meanwhile: to keep flying during a command, use
 *  px4_standin_command_start. */
int px4_standin_command(const char *cmdline);

/** Start a command line in a new shell task and run it (with everything else due at the current
 *  time) as far as it gets without the clock advancing. Returns a handle >= 0, or -1 if no such
 *  command. */
int px4_standin_command_start(const char *cmdline);

/** 1 and *ret = the main's return value once the shell task has returned, 0 while it runs,
 *  -1 for a bad handle */
int px4_standin_command_status(int handle, int *ret);

/* ---- topics ---------------------------------------------------------------------------------- */

/** make a topic known by its metadata (so publishing it by name gets its size and queue length) */
int px4_standin_register_topic(const struct orb_metadata *meta);

/** publish a message on a topic by name, as a publisher outside the process would (callbacks
 *  schedule their work items; they run at the next advance). size must be the topic's o_size.
 *  A topic not yet known is created with that size and a queue of 1. */
int px4_standin_publish(const char *topic, const void *data, size_t size);

/** copy the latest message of a topic by name (no subscriber state changes): returns its
 *  generation (the number of messages published on the topic, >= 1), 0 if none was published,
 *  -1 if the topic is unknown or size is not its o_size */
long long px4_standin_copy(const char *topic, void *data, size_t size);

/** messages subscribers of the topic missed (read too late: overwritten in the queue); -1 if unknown */
long long px4_standin_topic_lost(const char *topic);

/* ---- perf counters ---------------------------------------------------------------------------- */

typedef struct px4_standin_perf_info {
	char name[64];
	int type;                  /* enum perf_counter_type: 0 PC_COUNT, 1 PC_ELAPSED, 2 PC_INTERVAL */
	int live;                  /* 0 once perf_free'd (the record keeps its last values until reset) */
	uint64_t events;
	uint64_t elapsed_total_us; /* simulated time (PC_ELAPSED: 0 in lock-step; PC_INTERVAL: first to last event) */
	uint64_t elapsed_max_us;   /* PC_ELAPSED: longest event; PC_INTERVAL: longest interval */
	uint64_t elapsed_min_us;
	uint64_t cpu_total_ns;     /* PC_ELAPSED: thread CPU time between perf_begin and perf_end, summed */
	uint64_t cpu_max_ns;
} px4_standin_perf_info;

/** number of counter records (live and freed), in allocation order */
int px4_standin_perf_count(void);

int px4_standin_perf_get(int index, px4_standin_perf_info *info);

/* ---- log and hooks ---------------------------------------------------------------------------- */

/** move up to size-1 bytes of the captured log (PX4_INFO ... lines since the last take) into buf,
 *  NUL-terminated; returns the number of bytes written */
size_t px4_standin_log_take(char *buf, size_t size);

/** 1 (default): log lines also go to stderr; 0: captured only */
void px4_standin_log_echo(int on);

/** a function px4_standin_reset calls (e.g. the parameter store's reset); at most 16 */
int px4_standin_register_reset_hook(void (*hook)(void));

#ifdef __cplusplus
}
#endif
