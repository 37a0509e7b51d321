/*
 * Internal interface of the stand-in's runtime (not PX4 code, not part of the PX4 API).
 *
 * Lock-step scheduling after the idea of PX4 SITL's lockstep scheduler
 * (platforms/posix/src/px4/common/lockstep_scheduler/src/lockstep_scheduler.cpp@c707997b9e8c8766e64d6b91806117e051647a86:
 * the simulator sets the time, timed waits whose deadline has passed are released;
 * lockstep_components.cpp@b106175cb8ff400ad9d1d35231eade4d32d064cb: the simulator waits for the
 * registered components to progress). Here the driver not only sets the time but grants every
 * managed thread its turn: a thread runs only while granted and gives the grant back when it blocks
 * (sleep, waiting for work, for a lock, for an item to finish) or returns. The clock advances only
 * when no thread is granted and none is runnable, to the next deadline (sleep or callout).
 *
 * Locks, in the only order they are ever nested: the broker's lock (uorb.cpp, recursive) before the
 * scheduler's lock (Runtime::mtx); the perf and log locks are leaves.
 */
#pragma once

#include <drivers/drv_hrt.h>
#include <px4_platform_common/tasks.h>

#include <atomic>
#include <condition_variable>
#include <mutex>
#include <string>
#include <vector>

#include <pthread.h>

namespace px4
{
class WorkQueue;
class WorkItem;
}

namespace px4_standin
{

enum class ThreadState : uint8_t {
	Runnable,   // may be granted
	Running,    // granted
	Sleeping,   // until wake_at
	WaitWork,   // work queue thread with an empty queue
	WaitMutex,  // a lock held by another thread (wait_obj)
	WaitItem,   // a work item running on another thread (wait_obj)
	Finished,   // returned
	Parked      // deleted: never granted again
};

enum class ThreadKind : uint8_t { Task, WorkQueue, Shell };

struct SimThread {
	int id{0};
	std::string name;
	ThreadKind kind{ThreadKind::Task};
	int priority{0};
	ThreadState state{ThreadState::Runnable};
	bool granted{false};
	bool killed{false};
	hrt_abstime wake_at{0};
	const void *wait_obj{nullptr};
	std::condition_variable cv;
	pthread_t handle{};
	bool started{false};
	bool joined{false};
	/* task / shell */
	px4_main_t entry{nullptr};
	std::vector<std::string> args;
	std::vector<char *> argv;
	int exit_code{0};
	/* work queue thread */
	px4::WorkQueue *wq{nullptr};
};

struct Runtime {
	std::mutex mtx;
	std::condition_variable driver_cv;
	std::atomic<uint64_t> now{0};
	std::vector<SimThread *> threads;   // since the last reset, in creation order
	std::vector<SimThread *> graveyard; // parked threads of earlier runs (never freed)
	int running{0};
	int next_id{0};
	bool concurrent{false};
	std::atomic<int> wave_pending{0}; // concurrent: threads of the current wave not yet awake
	bool in_advance{false};
	uint64_t digest{1469598103934665603ULL};
	double stall_timeout_s{300.0};
	/* callouts */
	struct Call {
		hrt_call *entry;
		uint64_t seq;
	};
	std::vector<Call> calls;
	uint64_t call_seq{0};
	/* work queues of this run (stopped ones of earlier runs are kept, never freed) */
	std::vector<px4::WorkQueue *> wqs;
	std::vector<px4::WorkQueue *> old_wqs;
};

Runtime &rt();

/** the calling thread's record, or nullptr for a thread the runtime does not manage (the driver) */
SimThread *self();

/** create a managed thread (Runnable: it runs when granted); lk must hold rt().mtx */
SimThread *create_thread(std::unique_lock<std::mutex> &lk, const char *name, ThreadKind kind, int priority);

/** give the grant back and wait in `state` until granted again; lk holds rt().mtx; a killed thread
 *  never returns */
void block_self(std::unique_lock<std::mutex> &lk, ThreadState state);

/** mark a blocked thread runnable (lk held) */
void make_runnable(SimThread *t);

/** wake the threads waiting in `state` on `obj` (lk held) */
void wake_waiters(ThreadState state, const void *obj);

/** concurrent mode: a granted thread, on its way back to its own code (no runtime lock held),
 *  waits until every thread of its wave is awake; a no-op otherwise */
void wave_barrier();

/** sleep on the simulated clock (managed thread) or advance the clock (driver) */
void sim_sleep_us(uint64_t usec);

/** locks aware of the scheduler (for px4_modules_mutex): a managed thread waiting yields */
void sim_mutex_lock(pthread_mutex_t *m);
void sim_mutex_unlock(pthread_mutex_t *m);

/** start a task or shell thread running entry(argc, argv) (argv copied; argc < 0: up to nullptr) */
SimThread *start_task(const char *name, ThreadKind kind, int priority, px4_main_t entry, const char *const *argv, int argc);

/** start the thread of a work queue (lk holds rt().mtx); it runs wq->Run() */
SimThread *start_work_queue_thread(std::unique_lock<std::mutex> &lk, px4::WorkQueue *wq, const char *name, int priority);

int live_tasks();

/* resets of the parts (called by px4_standin_reset in reset.cpp, in this order) */
void module_reset();      // module.cpp: delete running modules' objects
void tasks_reset();       // sched.cpp: park tasks and shells
void work_queues_reset(); // work_queue.cpp: stop and join work queue threads
void uorb_reset();        // uorb.cpp
void perf_reset_records();// perf.cpp
void log_reset();         // log.cpp
void clock_reset();       // sched.cpp

} // namespace px4_standin
