/* COMPILE-ONLY STAND-IN (see ../README.md). */
#pragma once
#include <unistd.h>
typedef int (*px4_main_t)(int argc, char *argv[]);
#define SCHED_DEFAULT 1
#define SCHED_PRIORITY_DEFAULT 100
int px4_task_spawn_cmd(const char *name, int scheduler, int priority, int stack_size, px4_main_t entry,
		       char *const argv[]);
int px4_usleep(useconds_t usec);
