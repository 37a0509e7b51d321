/*
 * px4_standin_reset: the runtime's reset, part by part in the order internal.hpp lists, then the
 * registered reset hooks (px4_standin_register_reset_hook, e.g. the parameter store's), then the
 * clock. Apart from the scheduler so that the parts stay one-way: the reset uses every part
 * (module.cpp, sched.cpp, work_queue.cpp, uorb.cpp, perf.cpp, log.cpp), none of them calls it.
 * See ../README.md "Runtime". Not PX4 code.
 */
#include "internal.hpp"

#include <sim/px4_standin_sim.h>

#include <mutex>

using namespace px4_standin;

enum { MAX_RESET_HOOKS = 16 };
static void (*g_reset_hooks[MAX_RESET_HOOKS])(void);
static int g_reset_hook_count = 0;

int px4_standin_register_reset_hook(void (*hook)(void))
{
	std::lock_guard<std::mutex> lg(rt().mtx);

	for (int i = 0; i < g_reset_hook_count; ++i) {
		if (g_reset_hooks[i] == hook) {
			return 0;
		}
	}

	if (hook == nullptr || g_reset_hook_count >= MAX_RESET_HOOKS) {
		return -1;
	}

	g_reset_hooks[g_reset_hook_count++] = hook;
	return 0;
}

void px4_standin_reset(void)
{
	if (self() != nullptr) {
		return;
	}

	module_reset();
	tasks_reset();
	work_queues_reset();
	uorb_reset();
	perf_reset_records();
	log_reset();

	int n;
	void (*hooks[MAX_RESET_HOOKS])(void);
	{
		std::lock_guard<std::mutex> lg(rt().mtx);
		n = g_reset_hook_count;

		for (int i = 0; i < n; ++i) {
			hooks[i] = g_reset_hooks[i];
		}
	}

	for (int i = 0; i < n; ++i) {
		hooks[i]();
	}

	clock_reset();
}
