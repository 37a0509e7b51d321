/*
 * px4_platform_common/tasks.h, the __PX4_POSIX / __PX4_LINUX branch of PX4 main
 * (platforms/common/include/px4_platform_common/tasks.h@00d281a512d1d91250511f8ff810dbbda41fe216).
 * px4_task_spawn_cmd starts a real thread whose running is granted by the stand-in's lock-step
 * scheduler (runtime/sched.cpp); see ../README.md "Runtime" for how it differs from PX4.
 * Written for this project, not PX4 code.
 */
#pragma once

#include <stdbool.h>
#include <pthread.h>
#include <sched.h>

#include <visibility.h>

#define SCHED_DEFAULT SCHED_FIFO
#define SCHED_PRIORITY_MAX sched_get_priority_max(SCHED_FIFO)
#define SCHED_PRIORITY_MIN sched_get_priority_min(SCHED_FIFO)
#define SCHED_PRIORITY_DEFAULT (((sched_get_priority_max(SCHED_FIFO) - sched_get_priority_min(SCHED_FIFO)) / 2) + sched_get_priority_min(SCHED_FIFO))

typedef int px4_task_t;

typedef struct {
	int argc;
	char **argv;
} px4_task_args_t;

#define PX4_WQ_HP_BASE (SCHED_PRIORITY_MAX - 15)
#define SCHED_PRIORITY_FAST_DRIVER (SCHED_PRIORITY_MAX - 0)
#define SCHED_PRIORITY_ACTUATOR_OUTPUTS (PX4_WQ_HP_BASE - 3)
#define SCHED_PRIORITY_ATTITUDE_CONTROL (PX4_WQ_HP_BASE - 4)
#define SCHED_PRIORITY_ESTIMATOR (PX4_WQ_HP_BASE - 5)
#define SCHED_PRIORITY_LOG_WATCHDOG (PX4_WQ_HP_BASE - 6)
#define SCHED_PRIORITY_POSITION_CONTROL (PX4_WQ_HP_BASE - 7)
#define SCHED_PRIORITY_LOG_CAPTURE (PX4_WQ_HP_BASE - 10)
#define SCHED_PRIORITY_SLOW_DRIVER (PX4_WQ_HP_BASE - 35)
#define SCHED_PRIORITY_NAVIGATION (SCHED_PRIORITY_DEFAULT + 5)
#define SCHED_PRIORITY_LOG_WRITER (SCHED_PRIORITY_DEFAULT - 10)
#define SCHED_PRIORITY_PARAMS (SCHED_PRIORITY_DEFAULT - 15)

typedef int (*px4_main_t)(int argc, char *argv[]);

__BEGIN_DECLS

/** Starts a task (argv[0] of the entry is the name, then argv up to its nullptr); its id, or -1 */
__EXPORT px4_task_t px4_task_spawn_cmd(const char *name, int scheduler, int priority, int stack_size, px4_main_t entry,
				       char *const argv[]);

/** Deletes a task; the stand-in parks it (it never runs again, its stack is not unwound) */
__EXPORT int px4_task_delete(px4_task_t pid);

/** Exits the calling task (the stand-in parks it, see px4_task_delete) */
__EXPORT void px4_task_exit(int ret);

__EXPORT void px4_show_tasks(void);

__EXPORT bool px4_task_is_running(const char *taskname);

__EXPORT const char *px4_get_taskname(void);

__END_DECLS
