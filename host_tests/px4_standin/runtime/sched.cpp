/*
 * The stand-in's lock-step scheduler: simulated clock, managed threads (tasks, shells, work queue
 * threads), sleeps, hrt callouts, scheduler-aware locks. See internal.hpp for the design and the
 * PX4 files it follows, ../README.md "Runtime" for how it differs from PX4. Not PX4 code.
 */
#ifndef MODULE_NAME
#define MODULE_NAME "standin"
#endif

#include "internal.hpp"

#include <sim/px4_standin_sim.h>

#include <px4_platform_common/log.h>
#include <px4_platform_common/px4_work_queue/WorkQueue.hpp>
#include <px4_platform_common/tasks.h>
#include <px4_platform_common/time.h>

#include <chrono>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include <errno.h>
#include <time.h>

namespace px4_standin
{

Runtime &rt()
{
	static Runtime *r = new Runtime(); // immortal: parked threads wait on its lock until the process exits
	return *r;
}

static thread_local SimThread *tl_self = nullptr;

SimThread *self()
{
	return tl_self;
}

/* Concurrent mode: the threads of a wave start their work together. Each, once granted, counts
 * itself in here on its way back to its own code, with no runtime lock held, and waits until all
 * of the wave have (spinning: no lock taken). Were a thread to take the runtime's lock after
 * another of its wave had already done its work and blocked, ThreadSanitizer would see their work
 * as ordered and miss a race between them. A thread that blocks again first just counts itself. */
static thread_local bool tl_arrival_due = false;

static void arrive(Runtime &r, bool wait)
{
	if (!tl_arrival_due) {
		return;
	}

	tl_arrival_due = false;

	if (r.wave_pending.fetch_sub(1) > 1 && wait) {
		while (r.wave_pending.load(std::memory_order_relaxed) > 0) {
			sched_yield();
		}
	}
}

void wave_barrier()
{
	arrive(rt(), true);
}

namespace
{

constexpr size_t kThreadStack = 8u << 20; // [B] host stack of every managed thread (sanitizers need room)
constexpr uint64_t kMaxGrantsPerInstant = 10000000; // a thread yielding at one instant this often spins

uint64_t unlock_count = 0; // sim_mutex_unlock calls (guarded by Runtime::mtx): a waiter retries after one

void digest_add(Runtime &r, uint64_t v)
{
	for (int i = 0; i < 8; ++i) {
		r.digest ^= (v >> (8 * i)) & 0xffU;
		r.digest *= 1099511628211ULL;
	}
}

void grant(Runtime &r, SimThread *t)
{
	t->state = ThreadState::Running;
	t->granted = true;
	r.running++;
	digest_add(r, r.now.load());
	digest_add(r, static_cast<uint64_t>(t->id));
	t->cv.notify_one();
}

[[noreturn]] void park_forever(std::unique_lock<std::mutex> &lk, SimThread *t)
{
	t->state = ThreadState::Parked;
	t->granted = false;

	for (;;) {
		t->cv.wait(lk); // never granted again
	}
}

void release_grant(Runtime &r, SimThread *t)
{
	arrive(r, false); // (lock held: count, do not wait)
	t->granted = false;
	r.running--;
	r.driver_cv.notify_all();
}

const char *state_name(ThreadState s)
{
	switch (s) {
	case ThreadState::Runnable: return "runnable";
	case ThreadState::Running: return "running";
	case ThreadState::Sleeping: return "sleeping";
	case ThreadState::WaitWork: return "waiting for work";
	case ThreadState::WaitMutex: return "waiting for a lock";
	case ThreadState::WaitItem: return "waiting for a work item";
	case ThreadState::Finished: return "finished";
	case ThreadState::Parked: return "parked";
	}

	return "?";
}

void dump_threads(Runtime &r, FILE *out)
{
	for (SimThread *t : r.threads) {
		fprintf(out, "  %3d %-28s prio %3d  %s", t->id, t->name.c_str(), t->priority, state_name(t->state));

		if (t->state == ThreadState::Sleeping) {
			fprintf(out, " until %llu us", static_cast<unsigned long long>(t->wake_at));
		}

		fprintf(out, "\n");
	}
}

void wait_quiescent(Runtime &r, std::unique_lock<std::mutex> &lk)
{
	const auto start = std::chrono::steady_clock::now();

	while (r.running > 0) {
		r.driver_cv.wait_for(lk, std::chrono::milliseconds(500));
		const std::chrono::duration<double> waited = std::chrono::steady_clock::now() - start;

		if (r.running > 0 && waited.count() > r.stall_timeout_s) {
			fprintf(stderr, "px4_standin: a granted thread ran %.0f s (real time) without blocking at t = %llu us:\n",
				waited.count(), static_cast<unsigned long long>(r.now.load()));
			dump_threads(r, stderr);
			abort();
		}
	}
}

/* the due callout with the earliest (deadline, seq), or calls.end() */
std::vector<Runtime::Call>::iterator due_call(Runtime &r, uint64_t now)
{
	auto best = r.calls.end();

	for (auto it = r.calls.begin(); it != r.calls.end(); ++it) {
		if (it->entry->deadline <= now && (best == r.calls.end() || it->entry->deadline < best->entry->deadline
						   || (it->entry->deadline == best->entry->deadline && it->seq < best->seq))) {
			best = it;
		}
	}

	return best;
}

void run_until(Runtime &r, std::unique_lock<std::mutex> &lk, uint64_t t_end, bool inclusive)
{
	uint64_t grants_here = 0;
	uint64_t instant = r.now.load();

	for (;;) {
		wait_quiescent(r, lk);
		const uint64_t now = r.now.load();

		if (!inclusive && now >= t_end) {
			return; // what is due at t_end stays pending for the next advance
		}

		if (now != instant) {
			instant = now;
			grants_here = 0;
		}

		// 1. callouts due now, one at a time (a callout may enter or cancel others)
		auto due = due_call(r, now);

		if (due != r.calls.end()) {
			hrt_call *e = due->entry;
			const hrt_callout callout = e->callout;
			void *const arg = e->arg;

			if (e->period != 0) {
				e->deadline += e->period; // timed between scheduled times: no drift
				due->seq = r.call_seq++;

			} else {
				r.calls.erase(due);
				e->deadline = 0;
			}

			lk.unlock();

			if (callout != nullptr) {
				callout(arg);
			}

			lk.lock();
			continue;
		}

		// 2. sleepers due now
		for (SimThread *t : r.threads) {
			if (t->state == ThreadState::Sleeping && t->wake_at <= now) {
				t->state = ThreadState::Runnable;
			}
		}

		// 3. grant: the best runnable thread (serialized), or all of them (concurrent)
		SimThread *best = nullptr;
		bool granted_any = false;

		for (SimThread *t : r.threads) {
			if (t->state != ThreadState::Runnable || t->killed) {
				continue;
			}

			if (r.concurrent) {
				grant(r, t);
				granted_any = true;

			} else if (best == nullptr || t->priority > best->priority || (t->priority == best->priority && t->id < best->id)) {
				best = t;
			}
		}

		if (best != nullptr) {
			grant(r, best);
			granted_any = true;
		}

		if (r.concurrent && granted_any) {
			int n = 0;

			for (SimThread *t : r.threads) {
				n += (t->state == ThreadState::Running && t->granted) ? 1 : 0;
			}

			r.wave_pending.store(n);
		}

		if (granted_any) {
			if (++grants_here > kMaxGrantsPerInstant) {
				fprintf(stderr, "px4_standin: %llu grants at t = %llu us without the clock advancing (a thread spins):\n",
					static_cast<unsigned long long>(grants_here), static_cast<unsigned long long>(now));
				dump_threads(r, stderr);
				abort();
			}

			continue;
		}

		// 4. nothing to do now: on to the next deadline, or to t_end
		uint64_t next = UINT64_MAX;

		for (const Runtime::Call &c : r.calls) {
			next = (c.entry->deadline < next) ? c.entry->deadline : next;
		}

		for (SimThread *t : r.threads) {
			if (t->state == ThreadState::Sleeping && t->wake_at < next) {
				next = t->wake_at;
			}
		}

		if (next <= t_end) {
			r.now.store(next);
			continue;
		}

		if (t_end > now) {
			r.now.store(t_end);
		}

		return;
	}
}

void *thread_main(void *arg)
{
	SimThread *t = static_cast<SimThread *>(arg);
	tl_self = t;
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);
	t->cv.wait(lk, [t] { return t->granted; }); // the first grant
	tl_arrival_due = r.concurrent;
	lk.unlock();

	if (t->kind != ThreadKind::WorkQueue) {
		wave_barrier(); // (a work queue thread counts itself before running an item)
	}


	int ret = 0;

	if (t->kind == ThreadKind::WorkQueue) {
		t->wq->Run();

	} else if (t->entry != nullptr) {
		ret = t->entry(static_cast<int>(t->argv.size()) - 1, t->argv.data());
	}

	lk.lock();
	t->exit_code = ret;
	t->state = ThreadState::Finished;
	release_grant(r, t);
	return nullptr;
}

void real_sleep_us(uint64_t usec)
{
	struct timespec ts;
	ts.tv_sec = static_cast<time_t>(usec / 1000000U);
	ts.tv_nsec = static_cast<long>((usec % 1000000U) * 1000U);

	while (nanosleep(&ts, &ts) != 0 && errno == EINTR) {}
}

} // namespace

SimThread *create_thread(std::unique_lock<std::mutex> &lk, const char *name, ThreadKind kind, int priority)
{
	(void)lk;
	Runtime &r = rt();
	SimThread *t = new SimThread();
	t->id = r.next_id++;
	t->name = (name != nullptr) ? name : "";
	t->kind = kind;
	t->priority = priority;
	t->state = ThreadState::Runnable;
	r.threads.push_back(t);
	return t;
}

static bool start_thread(SimThread *t)
{
	pthread_attr_t attr;
	pthread_attr_init(&attr);
	pthread_attr_setstacksize(&attr, kThreadStack);
	const int ret = pthread_create(&t->handle, &attr, thread_main, t);
	pthread_attr_destroy(&attr);

	if (ret != 0) {
		t->state = ThreadState::Finished;
		t->joined = true;
		return false;
	}

	t->started = true;
	return true;
}

void block_self(std::unique_lock<std::mutex> &lk, ThreadState state)
{
	Runtime &r = rt();
	SimThread *t = tl_self;
	release_grant(r, t);

	if (t->killed) {
		park_forever(lk, t);
	}

	t->state = state;
	t->cv.wait(lk, [t] { return t->granted; });
	tl_arrival_due = r.concurrent;
}

void make_runnable(SimThread *t)
{
	switch (t->state) {
	case ThreadState::Sleeping:
	case ThreadState::WaitWork:
	case ThreadState::WaitMutex:
	case ThreadState::WaitItem:
		t->state = ThreadState::Runnable;
		break;

	default:
		break;
	}
}

void wake_waiters(ThreadState state, const void *obj)
{
	for (SimThread *t : rt().threads) {
		if (t->state == state && t->wait_obj == obj) {
			t->state = ThreadState::Runnable;
			t->wait_obj = nullptr;
		}
	}
}

void sim_sleep_us(uint64_t usec)
{
	Runtime &r = rt();

	if (tl_self != nullptr) {
		std::unique_lock<std::mutex> lk(r.mtx);
		tl_self->wake_at = r.now.load() + usec;
		block_self(lk, ThreadState::Sleeping);
		lk.unlock();
		wave_barrier();
		return;
	}

	// the driver: time passes by advancing the clock; a foreign thread during an advance sleeps for real
	if (px4_standin_advance_to(r.now.load() + usec) != 0) {
		real_sleep_us(usec);
	}
}

void sim_mutex_lock(pthread_mutex_t *m)
{
	Runtime &r = rt();

	if (tl_self == nullptr) {
		// the driver: the holder is a blocked managed thread; let time pass until it lets go
		while (pthread_mutex_trylock(m) != 0) {
			if (px4_standin_advance_to(r.now.load() + 1000) != 0) {
				pthread_mutex_lock(m); // a foreign thread during an advance: block as usual
				return;
			}
		}

		return;
	}

	for (;;) {
		uint64_t seen;
		{
			std::lock_guard<std::mutex> lg(r.mtx);
			seen = unlock_count;
		}

		if (pthread_mutex_trylock(m) == 0) {
			wave_barrier();
			return;
		}

		std::unique_lock<std::mutex> lk(r.mtx);

		if (unlock_count == seen) { // no unlock since the try: wait for one
			tl_self->wait_obj = m;
			block_self(lk, ThreadState::WaitMutex);
		}
	}
}

void sim_mutex_unlock(pthread_mutex_t *m)
{
	pthread_mutex_unlock(m);
	std::lock_guard<std::mutex> lg(rt().mtx);
	unlock_count++;
	wake_waiters(ThreadState::WaitMutex, m);
}

void tasks_reset()
{
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);

	for (SimThread *t : r.threads) {
		if (t->kind != ThreadKind::WorkQueue && t->state != ThreadState::Finished && t->state != ThreadState::Parked) {
			t->killed = true;
			t->state = ThreadState::Parked;
		}
	}
}

void clock_reset()
{
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);

	// join the threads that returned, keep the parked ones (blocked for good) in the graveyard
	for (SimThread *t : r.threads) {
		if (t->state == ThreadState::Finished && t->started && !t->joined) {
			lk.unlock();
			pthread_join(t->handle, nullptr);
			lk.lock();
			t->joined = true;
			delete t;

		} else if (t->state == ThreadState::Finished) {
			delete t;

		} else {
			if (t->started) {
				pthread_detach(t->handle);
			}

			r.graveyard.push_back(t);
		}
	}

	r.threads.clear();
	r.calls.clear();
	r.call_seq = 0;
	r.next_id = 0;
	r.running = 0;
	r.now.store(0);
	r.digest = 1469598103934665603ULL;
	unlock_count = 0;
}

int live_tasks()
{
	Runtime &r = rt();
	std::lock_guard<std::mutex> lg(r.mtx);
	int n = 0;

	for (SimThread *t : r.threads) {
		if (t->kind != ThreadKind::WorkQueue && t->state != ThreadState::Finished && t->state != ThreadState::Parked) {
			++n;
		}
	}

	return n;
}

SimThread *start_task(const char *name, ThreadKind kind, int priority, px4_main_t entry, const char *const *argv, int argc)
{
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);
	SimThread *t = create_thread(lk, name, kind, priority);
	t->entry = entry;

	for (int i = 0; argv != nullptr && (argc < 0 ? argv[i] != nullptr : i < argc); ++i) {
		t->args.emplace_back(argv[i]);
	}

	for (std::string &s : t->args) {
		t->argv.push_back(&s[0]);
	}

	t->argv.push_back(nullptr);
	return start_thread(t) ? t : nullptr;
}

SimThread *start_work_queue_thread(std::unique_lock<std::mutex> &lk, px4::WorkQueue *wq, const char *name, int priority)
{
	SimThread *t = create_thread(lk, name, ThreadKind::WorkQueue, priority);
	t->wq = wq;
	return start_thread(t) ? t : nullptr;
}

} // namespace px4_standin

using namespace px4_standin;

/* ---- clock ------------------------------------------------------------------------------------ */

hrt_abstime hrt_absolute_time(void)
{
	return rt().now.load();
}

void hrt_store_absolute_time(volatile hrt_abstime *time)
{
	*time = rt().now.load();
}

static void hrt_call_enter(hrt_call *entry, hrt_abstime deadline, hrt_abstime interval, hrt_callout callout, void *arg)
{
	Runtime &r = rt();
	std::lock_guard<std::mutex> lg(r.mtx);

	for (auto it = r.calls.begin(); it != r.calls.end(); ++it) {
		if (it->entry == entry) {
			r.calls.erase(it);
			break;
		}
	}

	entry->deadline = deadline;
	entry->period = interval;
	entry->callout = callout;
	entry->arg = arg;
	r.calls.push_back(Runtime::Call{entry, r.call_seq++});
}

void hrt_call_after(struct hrt_call *entry, hrt_abstime delay, hrt_callout callout, void *arg)
{
	hrt_call_enter(entry, hrt_absolute_time() + delay, 0, callout, arg);
}

void hrt_call_at(struct hrt_call *entry, hrt_abstime calltime, hrt_callout callout, void *arg)
{
	hrt_call_enter(entry, calltime, 0, callout, arg);
}

void hrt_call_every(struct hrt_call *entry, hrt_abstime delay, hrt_abstime interval, hrt_callout callout, void *arg)
{
	hrt_call_enter(entry, hrt_absolute_time() + delay, interval, callout, arg);
}

bool hrt_called(struct hrt_call *entry)
{
	std::lock_guard<std::mutex> lg(rt().mtx);
	return entry->deadline == 0;
}

void hrt_cancel(struct hrt_call *entry)
{
	Runtime &r = rt();
	std::lock_guard<std::mutex> lg(r.mtx);

	for (auto it = r.calls.begin(); it != r.calls.end(); ++it) {
		if (it->entry == entry) {
			r.calls.erase(it);
			break;
		}
	}

	entry->period = 0;
}

void hrt_call_init(struct hrt_call *entry)
{
	std::lock_guard<std::mutex> lg(rt().mtx);
	memset(entry, 0, sizeof(*entry));
}

void hrt_call_delay(struct hrt_call *entry, hrt_abstime delay)
{
	std::lock_guard<std::mutex> lg(rt().mtx);
	entry->deadline = rt().now.load() + delay;
}

void hrt_init(void)
{
}

int px4_clock_gettime(clockid_t clk_id, struct timespec *tp)
{
	if (clk_id == CLOCK_MONOTONIC || clk_id == CLOCK_REALTIME) {
		abstime_to_ts(tp, hrt_absolute_time());
		return 0;
	}

	return clock_gettime(clk_id, tp);
}

int px4_usleep(useconds_t usec)
{
	sim_sleep_us(usec);
	return 0;
}

unsigned int px4_sleep(unsigned int seconds)
{
	sim_sleep_us(static_cast<uint64_t>(seconds) * 1000000U);
	return 0;
}

/* ---- tasks ------------------------------------------------------------------------------------ */

px4_task_t px4_task_spawn_cmd(const char *name, int scheduler, int priority, int stack_size, px4_main_t entry,
			      char *const argv[])
{
	(void)scheduler;
	(void)stack_size; // recorded by PX4 for the NuttX stack; the host thread gets kThreadStack

	if (entry == nullptr) {
		return -1;
	}

	std::vector<const char *> args;
	args.push_back(name != nullptr ? name : "task");

	for (int i = 0; argv != nullptr && argv[i] != nullptr; ++i) {
		args.push_back(argv[i]);
	}

	SimThread *t = start_task(args[0], ThreadKind::Task, priority, entry, args.data(), static_cast<int>(args.size()));
	return (t != nullptr) ? t->id : -1;
}

int px4_task_delete(px4_task_t pid)
{
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);

	for (SimThread *t : r.threads) {
		if (t->id != pid || t->kind == ThreadKind::WorkQueue || t->state == ThreadState::Finished
		    || t->state == ThreadState::Parked) {
			continue;
		}

		if (t == tl_self) {
			release_grant(r, t);
			park_forever(lk, t);
		}

		t->killed = true;

		if (t->state != ThreadState::Running) {
			t->state = ThreadState::Parked;
		}

		return 0;
	}

	return -1;
}

void px4_task_exit(int ret)
{
	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);
	SimThread *t = tl_self;

	if (t == nullptr) {
		exit(ret);
	}

	t->exit_code = ret;
	release_grant(r, t);
	park_forever(lk, t);
}

void px4_show_tasks(void)
{
	Runtime &r = rt();
	std::lock_guard<std::mutex> lg(r.mtx);
	dump_threads(r, stdout);
}

bool px4_task_is_running(const char *taskname)
{
	Runtime &r = rt();
	std::lock_guard<std::mutex> lg(r.mtx);

	for (SimThread *t : r.threads) {
		if (t->name == taskname && t->state != ThreadState::Finished && t->state != ThreadState::Parked) {
			return true;
		}
	}

	return false;
}

const char *px4_get_taskname(void)
{
	return (tl_self != nullptr) ? tl_self->name.c_str() : "driver";
}

/* ---- the simulation's C API (clock) ---------------------------------------------------------- */

static int advance(uint64_t t_us, bool inclusive)
{
	if (tl_self != nullptr) {
		return -1;
	}

	Runtime &r = rt();
	std::unique_lock<std::mutex> lk(r.mtx);

	if (r.in_advance || t_us < r.now.load()) {
		return -1;
	}

	r.in_advance = true;
	run_until(r, lk, t_us, inclusive);
	r.in_advance = false;
	return 0;
}

int px4_standin_advance_to(uint64_t t_us)
{
	return advance(t_us, true);
}

int px4_standin_advance_before(uint64_t t_us)
{
	return advance(t_us, false);
}

uint64_t px4_standin_now(void)
{
	return rt().now.load();
}

int px4_standin_set_concurrent(int on)
{
	Runtime &r = rt();
	std::lock_guard<std::mutex> lg(r.mtx);

	if (!r.threads.empty() || tl_self != nullptr) {
		return -1;
	}

	r.concurrent = (on != 0);
	return 0;
}

uint64_t px4_standin_schedule_digest(void)
{
	Runtime &r = rt();
	std::lock_guard<std::mutex> lg(r.mtx);
	return r.digest;
}

void px4_standin_set_stall_timeout(double seconds)
{
	Runtime &r = rt();
	std::lock_guard<std::mutex> lg(r.mtx);
	r.stall_timeout_s = seconds;
}

int px4_standin_live_tasks(void)
{
	return live_tasks();
}
