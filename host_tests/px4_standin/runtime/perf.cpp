/*
 * Performance counters (lib/perf/perf_counter.h) on the simulated clock, with the thread CPU time of
 * each PC_ELAPSED event recorded besides (the simulated elapsed time of a computation is 0 in
 * lock-step). A freed counter's values stay readable (px4_standin_perf_get) until reset.
 * Semantics after PX4's src/lib/perf/perf_counter.cpp (events counted by perf_count / perf_end;
 * elapsed: total, min, max; interval: first, last, min, max). Not PX4 code.
 */
#ifndef MODULE_NAME
#define MODULE_NAME "perf"
#endif

#include "internal.hpp"

#include <lib/perf/perf_counter.h>
#include <px4_platform_common/log.h>
#include <sim/px4_standin_sim.h>

#include <atomic>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <string>
#include <vector>

#include <time.h>

/* a counter's statistics: relaxed atomics, so that counting takes no lock (a lock shared by all
 * counters would order the threads that use them and hide races between those threads from
 * ThreadSanitizer); one thread counts an event at a time, as in PX4 */
struct perf_ctr_header {
	char name[64]{};
	int type{PC_COUNT};
	std::atomic<uint64_t> events{0};
	std::atomic<uint64_t> elapsed_total{0}; // [us] PC_ELAPSED: summed; PC_INTERVAL: first to last event
	std::atomic<uint64_t> elapsed_max{0};   // [us]
	std::atomic<uint64_t> elapsed_min{UINT64_MAX};
	std::atomic<uint64_t> cpu_total{0};     // [ns]
	std::atomic<uint64_t> cpu_max{0};       // [ns]
	std::atomic<uint64_t> begin_us{0};
	std::atomic<uint64_t> begin_cpu{0};
	std::atomic<bool> begun{false};
	std::atomic<uint64_t> first_us{0};
	std::atomic<uint64_t> last_us{0};
};

namespace
{

constexpr std::memory_order kRelaxed = std::memory_order_relaxed;

struct Record {
	perf_ctr_header *live; // nullptr once freed
	px4_standin_perf_info final_info;
};

/* the list of counters (allocation, freeing, reading) */
struct Perf {
	std::mutex mtx;
	std::vector<Record> records;
};

Perf &perf()
{
	static Perf *p = new Perf();
	return *p;
}

uint64_t thread_cpu_ns()
{
	struct timespec ts;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
	return static_cast<uint64_t>(ts.tv_sec) * 1000000000ULL + static_cast<uint64_t>(ts.tv_nsec);
}

void store_max(std::atomic<uint64_t> &a, uint64_t v)
{
	if (v > a.load(kRelaxed)) {
		a.store(v, kRelaxed);
	}
}

void store_min(std::atomic<uint64_t> &a, uint64_t v)
{
	if (v < a.load(kRelaxed)) {
		a.store(v, kRelaxed);
	}
}

void clear_stats(perf_ctr_header *h)
{
	h->events.store(0, kRelaxed);
	h->elapsed_total.store(0, kRelaxed);
	h->elapsed_max.store(0, kRelaxed);
	h->elapsed_min.store(UINT64_MAX, kRelaxed);
	h->cpu_total.store(0, kRelaxed);
	h->cpu_max.store(0, kRelaxed);
	h->begun.store(false, kRelaxed);
	h->first_us.store(0, kRelaxed);
	h->last_us.store(0, kRelaxed);
}

px4_standin_perf_info info_of(const perf_ctr_header *h)
{
	px4_standin_perf_info i{};
	memcpy(i.name, h->name, sizeof(i.name));
	i.type = h->type;
	i.live = 1;
	i.events = h->events.load(kRelaxed);
	i.elapsed_total_us = h->elapsed_total.load(kRelaxed);
	i.elapsed_max_us = h->elapsed_max.load(kRelaxed);
	i.elapsed_min_us = h->elapsed_min.load(kRelaxed);
	i.cpu_total_ns = h->cpu_total.load(kRelaxed);
	i.cpu_max_ns = h->cpu_max.load(kRelaxed);

	if (i.elapsed_min_us == UINT64_MAX) {
		i.elapsed_min_us = 0;
	}

	return i;
}

void record_elapsed(perf_ctr_header *h, uint64_t elapsed_us, uint64_t cpu_ns)
{
	h->events.fetch_add(1, kRelaxed);
	h->elapsed_total.fetch_add(elapsed_us, kRelaxed);
	store_max(h->elapsed_max, elapsed_us);
	store_min(h->elapsed_min, elapsed_us);
	h->cpu_total.fetch_add(cpu_ns, kRelaxed);
	store_max(h->cpu_max, cpu_ns);
}

int format(char *buffer, int length, const px4_standin_perf_info &i)
{
	const double events = static_cast<double>(i.events > 0 ? i.events : 1);

	switch (i.type) {
	case PC_COUNT:
		return snprintf(buffer, static_cast<size_t>(length), "%s: %llu events\n", i.name,
				static_cast<unsigned long long>(i.events));

	case PC_ELAPSED:
		return snprintf(buffer, static_cast<size_t>(length),
				"%s: %llu events, %lluus elapsed, %.2fus avg, min %lluus max %lluus (cpu %.1fus avg, max %.1fus)\n",
				i.name, static_cast<unsigned long long>(i.events), static_cast<unsigned long long>(i.elapsed_total_us),
				static_cast<double>(i.elapsed_total_us) / events, static_cast<unsigned long long>(i.elapsed_min_us),
				static_cast<unsigned long long>(i.elapsed_max_us), static_cast<double>(i.cpu_total_ns) / events / 1e3,
				static_cast<double>(i.cpu_max_ns) / 1e3);

	default:
		return snprintf(buffer, static_cast<size_t>(length), "%s: %llu events, %.2fus avg, min %lluus max %lluus\n",
				i.name, static_cast<unsigned long long>(i.events),
				(i.events > 1) ? static_cast<double>(i.elapsed_total_us) / static_cast<double>(i.events - 1) : 0.0,
				static_cast<unsigned long long>(i.elapsed_min_us), static_cast<unsigned long long>(i.elapsed_max_us));
	}
}

} // namespace

perf_counter_t perf_alloc(enum perf_counter_type type, const char *name)
{
	perf_ctr_header *h = new perf_ctr_header();
	snprintf(h->name, sizeof(h->name), "%s", (name != nullptr) ? name : "");
	h->type = static_cast<int>(type);
	std::lock_guard<std::mutex> lg(perf().mtx);
	perf().records.push_back(Record{h, px4_standin_perf_info()});
	return h;
}

perf_counter_t perf_alloc_once(enum perf_counter_type type, const char *name)
{
	{
		std::lock_guard<std::mutex> lg(perf().mtx);

		for (Record &r : perf().records) {
			if (r.live != nullptr && name != nullptr && strcmp(r.live->name, name) == 0) {
				return r.live;
			}
		}
	}
	return perf_alloc(type, name);
}

void perf_free(perf_counter_t handle)
{
	if (handle == nullptr) {
		return;
	}

	{
		std::lock_guard<std::mutex> lg(perf().mtx);

		for (Record &r : perf().records) {
			if (r.live == handle) {
				r.final_info = info_of(handle);
				r.final_info.live = 0;
				r.live = nullptr;
				break;
			}
		}
	}
	delete handle;
}

void perf_count(perf_counter_t handle)
{
	if (handle == nullptr) {
		return;
	}

	if (handle->type == PC_INTERVAL) {
		const uint64_t now = hrt_absolute_time();

		if (handle->events.load(kRelaxed) == 0) {
			handle->first_us.store(now, kRelaxed);

		} else {
			const uint64_t interval = now - handle->last_us.load(kRelaxed);
			store_max(handle->elapsed_max, interval);
			store_min(handle->elapsed_min, interval);
		}

		handle->last_us.store(now, kRelaxed);
		handle->elapsed_total.store(now - handle->first_us.load(kRelaxed), kRelaxed);
	}

	handle->events.fetch_add(1, kRelaxed);
}

void perf_begin(perf_counter_t handle)
{
	if (handle == nullptr || handle->type != PC_ELAPSED) {
		return;
	}

	handle->begin_us.store(hrt_absolute_time(), kRelaxed);
	handle->begin_cpu.store(thread_cpu_ns(), kRelaxed);
	handle->begun.store(true, kRelaxed);
}

void perf_end(perf_counter_t handle)
{
	if (handle == nullptr || handle->type != PC_ELAPSED || !handle->begun.load(kRelaxed)) {
		return;
	}

	const uint64_t now = hrt_absolute_time();
	const uint64_t cpu = thread_cpu_ns();
	const uint64_t begin_cpu = handle->begin_cpu.load(kRelaxed);
	record_elapsed(handle, now - handle->begin_us.load(kRelaxed), (cpu > begin_cpu) ? cpu - begin_cpu : 0);
	handle->begun.store(false, kRelaxed);
}

void perf_set_elapsed(perf_counter_t handle, int64_t elapsed)
{
	if (handle != nullptr && handle->type == PC_ELAPSED && elapsed >= 0) {
		record_elapsed(handle, static_cast<uint64_t>(elapsed), 0);
	}
}

void perf_set_count(perf_counter_t handle, uint64_t count)
{
	if (handle != nullptr && handle->type == PC_COUNT) {
		handle->events.store(count, kRelaxed);
	}
}

void perf_cancel(perf_counter_t handle)
{
	if (handle != nullptr) {
		handle->begun.store(false, kRelaxed);
	}
}

void perf_reset(perf_counter_t handle)
{
	if (handle != nullptr) {
		clear_stats(handle);
	}
}

int perf_print_counter_buffer(char *buffer, int length, perf_counter_t handle)
{
	if (handle == nullptr || buffer == nullptr || length <= 0) {
		return 0;
	}

	return format(buffer, length, info_of(handle));
}

void perf_print_counter(perf_counter_t handle)
{
	char line[256];

	if (perf_print_counter_buffer(line, sizeof(line), handle) > 0) {
		PX4_INFO_RAW("%s", line);
	}
}

void perf_print_counter_fd(int fd, perf_counter_t handle)
{
	char line[256];

	if (perf_print_counter_buffer(line, sizeof(line), handle) > 0) {
		dprintf(fd, "%s", line);
	}
}

void perf_iterate_all(perf_callback cb, void *user)
{
	std::lock_guard<std::mutex> lg(perf().mtx);

	for (Record &r : perf().records) {
		if (r.live != nullptr) {
			cb(r.live, user);
		}
	}
}

void perf_print_all(int fd)
{
	std::vector<px4_standin_perf_info> infos;
	{
		std::lock_guard<std::mutex> lg(perf().mtx);

		for (Record &r : perf().records) {
			if (r.live != nullptr) {
				infos.push_back(info_of(r.live));
			}
		}
	}

	for (const px4_standin_perf_info &i : infos) {
		char line[256];
		format(line, sizeof(line), i);
		dprintf(fd, "%s", line);
	}
}

void perf_reset_all(void)
{
	std::lock_guard<std::mutex> lg(perf().mtx);

	for (Record &r : perf().records) {
		if (r.live != nullptr) {
			clear_stats(r.live);
		}
	}
}

uint64_t perf_event_count(perf_counter_t handle)
{
	return (handle != nullptr) ? handle->events.load(kRelaxed) : 0;
}

float perf_mean(perf_counter_t handle)
{
	if (handle == nullptr) {
		return 0.f;
	}

	const uint64_t events = handle->events.load(kRelaxed);
	const double total = static_cast<double>(handle->elapsed_total.load(kRelaxed));

	if (handle->type == PC_ELAPSED && events > 0) {
		return static_cast<float>(total / static_cast<double>(events));
	}

	if (handle->type == PC_INTERVAL && events > 1) {
		return static_cast<float>(total / static_cast<double>(events - 1));
	}

	return 0.f;
}

int px4_standin_perf_count(void)
{
	std::lock_guard<std::mutex> lg(perf().mtx);
	return static_cast<int>(perf().records.size());
}

int px4_standin_perf_get(int index, px4_standin_perf_info *info)
{
	std::lock_guard<std::mutex> lg(perf().mtx);

	if (index < 0 || static_cast<size_t>(index) >= perf().records.size() || info == nullptr) {
		return -1;
	}

	const Record &r = perf().records[static_cast<size_t>(index)];
	*info = (r.live != nullptr) ? info_of(r.live) : r.final_info;
	return 0;
}

namespace px4_standin
{

void perf_reset_records()
{
	std::lock_guard<std::mutex> lg(perf().mtx);
	std::vector<Record> live;

	for (Record &r : perf().records) {
		if (r.live != nullptr) {
			clear_stats(r.live);
			live.push_back(r);
		}
	}

	perf().records.swap(live);
}

} // namespace px4_standin
