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

#include <cstdio>
#include <cstring>
#include <mutex>
#include <string>
#include <vector>

#include <time.h>

struct perf_ctr_header {
	px4_standin_perf_info info; // name, type, events, elapsed / interval in [us], cpu in [ns]
	uint64_t begin_us{0};
	uint64_t begin_cpu_ns{0};
	bool begun{false};
	uint64_t first_us{0};
	uint64_t last_us{0};
};

namespace
{

struct Record {
	perf_ctr_header *live; // nullptr once freed
	px4_standin_perf_info final_info;
};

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

void clear_stats(perf_ctr_header *h)
{
	const int type = h->info.type;
	char name[sizeof(h->info.name)];
	memcpy(name, h->info.name, sizeof(name));
	*h = perf_ctr_header();
	memcpy(h->info.name, name, sizeof(name));
	h->info.type = type;
	h->info.live = 1;
	h->info.elapsed_min_us = UINT64_MAX;
}

void record_elapsed(perf_ctr_header *h, uint64_t elapsed_us, uint64_t cpu_ns)
{
	h->info.events++;
	h->info.elapsed_total_us += elapsed_us;
	h->info.elapsed_max_us = (elapsed_us > h->info.elapsed_max_us) ? elapsed_us : h->info.elapsed_max_us;
	h->info.elapsed_min_us = (elapsed_us < h->info.elapsed_min_us) ? elapsed_us : h->info.elapsed_min_us;
	h->info.cpu_total_ns += cpu_ns;
	h->info.cpu_max_ns = (cpu_ns > h->info.cpu_max_ns) ? cpu_ns : h->info.cpu_max_ns;
}

int format(char *buffer, int length, const px4_standin_perf_info &i)
{
	const double events = static_cast<double>(i.events > 0 ? i.events : 1);
	const unsigned long long min_us = (i.events > 0) ? static_cast<unsigned long long>(i.elapsed_min_us) : 0ULL;

	switch (i.type) {
	case PC_COUNT:
		return snprintf(buffer, static_cast<size_t>(length), "%s: %llu events\n", i.name,
				static_cast<unsigned long long>(i.events));

	case PC_ELAPSED:
		return snprintf(buffer, static_cast<size_t>(length),
				"%s: %llu events, %lluus elapsed, %.2fus avg, min %lluus max %lluus (cpu %.1fus avg, max %.1fus)\n",
				i.name, static_cast<unsigned long long>(i.events), static_cast<unsigned long long>(i.elapsed_total_us),
				static_cast<double>(i.elapsed_total_us) / events, min_us,
				static_cast<unsigned long long>(i.elapsed_max_us), static_cast<double>(i.cpu_total_ns) / events / 1e3,
				static_cast<double>(i.cpu_max_ns) / 1e3);

	default:
		return snprintf(buffer, static_cast<size_t>(length), "%s: %llu events, %.2fus avg, min %lluus max %lluus\n",
				i.name, static_cast<unsigned long long>(i.events),
				(i.events > 1) ? static_cast<double>(i.elapsed_total_us) / static_cast<double>(i.events - 1) : 0.0,
				min_us, static_cast<unsigned long long>(i.elapsed_max_us));
	}
}

} // namespace

perf_counter_t perf_alloc(enum perf_counter_type type, const char *name)
{
	perf_ctr_header *h = new perf_ctr_header();
	snprintf(h->info.name, sizeof(h->info.name), "%s", (name != nullptr) ? name : "");
	h->info.type = static_cast<int>(type);
	clear_stats(h);
	std::lock_guard<std::mutex> lg(perf().mtx);
	perf().records.push_back(Record{h, px4_standin_perf_info()});
	return h;
}

perf_counter_t perf_alloc_once(enum perf_counter_type type, const char *name)
{
	{
		std::lock_guard<std::mutex> lg(perf().mtx);

		for (Record &r : perf().records) {
			if (r.live != nullptr && name != nullptr && strcmp(r.live->info.name, name) == 0) {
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

	std::lock_guard<std::mutex> lg(perf().mtx);

	for (Record &r : perf().records) {
		if (r.live == handle) {
			r.final_info = handle->info;
			r.final_info.live = 0;
			r.live = nullptr;
			break;
		}
	}

	delete handle;
}

void perf_count(perf_counter_t handle)
{
	if (handle == nullptr) {
		return;
	}

	const uint64_t now = hrt_absolute_time();
	std::lock_guard<std::mutex> lg(perf().mtx);

	if (handle->info.type == PC_INTERVAL) {
		if (handle->info.events == 0) {
			handle->first_us = now;

		} else {
			const uint64_t interval = now - handle->last_us;
			handle->info.elapsed_max_us = (interval > handle->info.elapsed_max_us) ? interval : handle->info.elapsed_max_us;
			handle->info.elapsed_min_us = (interval < handle->info.elapsed_min_us) ? interval : handle->info.elapsed_min_us;
		}

		handle->last_us = now;
		handle->info.elapsed_total_us = now - handle->first_us;
	}

	handle->info.events++;
}

void perf_begin(perf_counter_t handle)
{
	if (handle == nullptr) {
		return;
	}

	const uint64_t now = hrt_absolute_time();
	const uint64_t cpu = thread_cpu_ns();
	std::lock_guard<std::mutex> lg(perf().mtx);

	if (handle->info.type == PC_ELAPSED) {
		handle->begin_us = now;
		handle->begin_cpu_ns = cpu;
		handle->begun = true;
	}
}

void perf_end(perf_counter_t handle)
{
	if (handle == nullptr) {
		return;
	}

	const uint64_t now = hrt_absolute_time();
	const uint64_t cpu = thread_cpu_ns();
	std::lock_guard<std::mutex> lg(perf().mtx);

	if (handle->info.type == PC_ELAPSED && handle->begun) {
		record_elapsed(handle, now - handle->begin_us, (cpu > handle->begin_cpu_ns) ? cpu - handle->begin_cpu_ns : 0);
		handle->begun = false;
	}
}

void perf_set_elapsed(perf_counter_t handle, int64_t elapsed)
{
	if (handle == nullptr) {
		return;
	}

	std::lock_guard<std::mutex> lg(perf().mtx);

	if (handle->info.type == PC_ELAPSED && elapsed >= 0) {
		record_elapsed(handle, static_cast<uint64_t>(elapsed), 0);
	}
}

void perf_set_count(perf_counter_t handle, uint64_t count)
{
	if (handle == nullptr) {
		return;
	}

	std::lock_guard<std::mutex> lg(perf().mtx);

	if (handle->info.type == PC_COUNT) {
		handle->info.events = count;
	}
}

void perf_cancel(perf_counter_t handle)
{
	if (handle == nullptr) {
		return;
	}

	std::lock_guard<std::mutex> lg(perf().mtx);
	handle->begun = false;
}

void perf_reset(perf_counter_t handle)
{
	if (handle == nullptr) {
		return;
	}

	std::lock_guard<std::mutex> lg(perf().mtx);
	clear_stats(handle);
}

int perf_print_counter_buffer(char *buffer, int length, perf_counter_t handle)
{
	if (handle == nullptr || buffer == nullptr || length <= 0) {
		return 0;
	}

	px4_standin_perf_info info;
	{
		std::lock_guard<std::mutex> lg(perf().mtx);
		info = handle->info;
	}
	return format(buffer, length, info);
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
				infos.push_back(r.live->info);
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
	if (handle == nullptr) {
		return 0;
	}

	std::lock_guard<std::mutex> lg(perf().mtx);
	return handle->info.events;
}

float perf_mean(perf_counter_t handle)
{
	if (handle == nullptr) {
		return 0.f;
	}

	std::lock_guard<std::mutex> lg(perf().mtx);
	const px4_standin_perf_info &i = handle->info;

	if (i.type == PC_ELAPSED && i.events > 0) {
		return static_cast<float>(static_cast<double>(i.elapsed_total_us) / static_cast<double>(i.events));
	}

	if (i.type == PC_INTERVAL && i.events > 1) {
		return static_cast<float>(static_cast<double>(i.elapsed_total_us) / static_cast<double>(i.events - 1));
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
	*info = (r.live != nullptr) ? r.live->info : r.final_info;

	if (info->events == 0 || info->type == PC_COUNT) {
		info->elapsed_min_us = 0;
	}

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
