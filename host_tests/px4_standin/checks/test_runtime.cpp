/*
 * Behaviour tests of the PX4 stand-in's runtime (host_tests/px4_standin/runtime), driven by
 * host_tests/test_px4_standin_runtime.py. Each subtest checks its expectations itself (CHECK: the
 * first failure prints the expression and exits 1) and ends with "<name> OK"; "determinism <seed>"
 * prints a trace that the Python side compares between seeds (different real-time delays).
 *
 *   test_runtime all | <subtest> | determinism <seed>
 */
#ifndef MODULE_NAME
#define MODULE_NAME "standin_test"
#endif

#include "test_topics.h"

#include <drivers/drv_hrt.h>
#include <lib/perf/perf_counter.h>
#include <px4_platform_common/atomic.h>
#include <px4_platform_common/log.h>
#include <px4_platform_common/module.h>
#include <px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp>
#include <px4_platform_common/px4_work_queue/WorkItem.hpp>
#include <px4_platform_common/tasks.h>
#include <px4_platform_common/time.h>
#include <sim/px4_standin_sim.h>
#include <uORB/Publication.hpp>
#include <uORB/Subscription.hpp>
#include <uORB/SubscriptionCallback.hpp>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <random>
#include <string>
#include <vector>

#include <pthread.h>
#include <time.h>
#include <unistd.h>

using namespace time_literals;

ORB_DEFINE(test_value, struct test_value_s, 12, 0x1111, 0, 1);
ORB_DEFINE(test_queued, struct test_queued_s, 12, 0x2222, 1, 4);
ORB_DEFINE(test_other, struct test_value_s, 12, 0x3333, 2, 1);

#define CHECK(cond) \
	do { \
		if (!(cond)) { \
			fprintf(stdout, "FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond); \
			fflush(stdout); \
			_exit(1); \
		} \
	} while (0)

#define CHECK_EQ(a, b) \
	do { \
		const long long va_ = static_cast<long long>(a); \
		const long long vb_ = static_cast<long long>(b); \
		if (va_ != vb_) { \
			fprintf(stdout, "FAIL %s:%d: %s == %s (%lld != %lld)\n", __FILE__, __LINE__, #a, #b, va_, vb_); \
			fflush(stdout); \
			_exit(1); \
		} \
	} while (0)

namespace
{

static_assert(sizeof(test_value_s) == sizeof(test_queued_s), "the tests read one as the other");

/* a Subscription whose node the tests can look at */
class PeekSubscription : public uORB::Subscription
{
public:
	using uORB::Subscription::Subscription;
	void *node() { return get_node(); }
};

test_value_s value_msg(int32_t v)
{
	test_value_s m{};
	m.timestamp = hrt_absolute_time();
	m.value = v;
	return m;
}

test_queued_s queued_msg(int32_t v)
{
	test_queued_s m{};
	m.timestamp = hrt_absolute_time();
	m.value = v;
	return m;
}

/* ---- publish / copy / generation -------------------------------------------------------------- */

void test_pubsub()
{
	uORB::Subscription early{ORB_ID(test_value)};
	CHECK(!early.valid());   // the topic does not exist yet
	CHECK(!early.updated());
	test_value_s m{};
	CHECK(!early.copy(&m));

	{
		uORB::Publication<test_value_s> pub{ORB_ID(test_value)};
		CHECK(!pub.advertised());
		CHECK(pub.publish(value_msg(1)));
		CHECK(pub.advertised());

		CHECK(early.updated()); // subscribes now: the message published before is seen as new
		CHECK(early.update(&m));
		CHECK_EQ(m.value, 1);
		CHECK(!early.updated());
		CHECK(!early.update(&m));
		m.value = 0;
		CHECK(early.copy(&m)); // copy returns the latest again
		CHECK_EQ(m.value, 1);

		// a subscriber created after the publication sees the latest message as updated
		PeekSubscription late{ORB_ID(test_value)};
		CHECK(late.valid());
		CHECK(late.updated());

		// queue of 1: three publications, one update with the last
		CHECK(pub.publish(value_msg(2)));
		CHECK(pub.publish(value_msg(3)));
		CHECK(pub.publish(value_msg(4)));
		CHECK_EQ(uORB::Manager::updates_available(late.node(), late.get_last_generation()), 4);
		CHECK(late.update(&m));
		CHECK_EQ(m.value, 4);
		CHECK(!late.update(&m));
		CHECK_EQ(px4_standin_copy("test_value", &m, sizeof(m)), 4); // generation = publications so far

		uORB::SubscriptionData<test_value_s> data{ORB_ID(test_value)};
		CHECK_EQ(data.get().value, 4);
		CHECK(pub.publish(value_msg(5)));
		CHECK(data.update());
		CHECK_EQ(data.get().value, 5);
		CHECK(early.advertised());
	}

	// a queue-1 publication unadvertises when destroyed
	CHECK(!early.advertised());

	// by name from outside: size checked, topic created when unknown
	test_value_s big[2]{};
	CHECK_EQ(px4_standin_publish("test_value", big, sizeof(big)), -1);
	CHECK_EQ(px4_standin_copy("test_value", big, sizeof(big)), -1);
	CHECK_EQ(px4_standin_copy("no_such_topic", &m, sizeof(m)), -1);
	test_value_s ext = value_msg(42);
	CHECK_EQ(px4_standin_publish("test_other", &ext, sizeof(ext)), 0);
	uORB::Subscription other{ORB_ID(test_other)};
	CHECK(other.valid());
	CHECK(other.advertised());
	CHECK(other.update(&m));
	CHECK_EQ(m.value, 42);
	CHECK_EQ(px4_standin_copy("test_other", &m, sizeof(m)), 1);
	printf("pubsub OK\n");
}

/* ---- queue > 1: missed messages in order, lost ones counted ------------------------------------ */

void test_queue()
{
	uORB::Publication<test_queued_s> pub{ORB_ID(test_queued)};
	static_assert(uORB::DefaultQueueSize<test_queued_s>::value == 4, "ORB_QUEUE_LENGTH");
	static_assert(uORB::DefaultQueueSize<test_value_s>::value == 1, "no ORB_QUEUE_LENGTH");
	CHECK(pub.advertise());
	PeekSubscription sub{ORB_ID(test_queued)};
	CHECK(sub.valid());
	CHECK_EQ(uORB::Manager::orb_get_queue_size(sub.node()), 4);

	for (int i = 1; i <= 3; ++i) {
		CHECK(pub.publish(queued_msg(i)));
	}

	test_queued_s m{};

	for (int i = 1; i <= 3; ++i) {
		CHECK(sub.update(&m));
		CHECK_EQ(m.value, i); // in order
	}

	CHECK(!sub.update(&m));
	CHECK_EQ(px4_standin_topic_lost("test_queued"), 0);

	for (int i = 4; i <= 9; ++i) { // 6 messages into a queue of 4
		CHECK(pub.publish(queued_msg(i)));
	}

	for (int i = 6; i <= 9; ++i) {
		CHECK(sub.update(&m));
		CHECK_EQ(m.value, i); // the 4 still queued, oldest first
	}

	CHECK(!sub.update(&m));
	CHECK_EQ(px4_standin_topic_lost("test_queued"), 2); // 4 and 5 were overwritten

	// the C API rounds a queue length up to a power of two, as PX4 does
	orb_advert_t adv = orb_advertise_queue(ORB_ID(test_other), nullptr, 3);
	CHECK(adv != nullptr);
	const int fd = orb_subscribe(ORB_ID(test_other));
	CHECK(fd >= 0);
	CHECK_EQ(uORB::Manager::orb_get_queue_size(adv), 4);
	CHECK_EQ(orb_unsubscribe(fd), 0);
	CHECK_EQ(orb_unadvertise(adv), 0);
	printf("queue OK\n");
}

/* ---- callbacks schedule work items -------------------------------------------------------------- */

struct RunRecord {
	hrt_abstime t;
	int32_t value;
	pthread_t thread;
};

class CallbackItem : public px4::WorkItem
{
public:
	explicit CallbackItem(const orb_metadata *meta) : WorkItem("callback_item", px4::wq_configurations::nav_and_controllers),
		_sub(this, meta) {}

	bool start() { return _sub.registerCallback(); }
	void stop() { _sub.unregisterCallback(); }
	void require(uint8_t n) { _sub.set_required_updates(n); }

	std::vector<RunRecord> runs; // written in Run() only, read by the driver between advances

private:
	void Run() override
	{
		test_value_s m{};

		if (_sub.update(&m)) {
			runs.push_back(RunRecord{hrt_absolute_time(), m.value, pthread_self()});
		}
	}

	uORB::SubscriptionCallbackWorkItem _sub;
};

void test_callback()
{
	CHECK_EQ(px4_standin_advance_to(2_s), 0);
	CallbackItem item{ORB_ID(test_value)};
	CHECK(item.start()); // creates the topic (old API), then registers
	uORB::Publication<test_value_s> pub{ORB_ID(test_value)};

	for (int k = 0; k < 5; ++k) {
		CHECK_EQ(px4_standin_advance_to(2_s + static_cast<hrt_abstime>(k) * 7_ms), 0);
		CHECK(pub.publish(value_msg(k)));
		CHECK(item.runs.size() == static_cast<size_t>(k)); // scheduled, not run yet
		CHECK_EQ(px4_standin_advance_to(2_s + static_cast<hrt_abstime>(k) * 7_ms), 0);
		CHECK(item.runs.size() == static_cast<size_t>(k + 1));
		CHECK_EQ(item.runs.back().t, 2_s + static_cast<hrt_abstime>(k) * 7_ms); // ran at the publication's time
		CHECK_EQ(item.runs.back().value, k);
	}

	CHECK(!pthread_equal(item.runs.back().thread, pthread_self())); // on the work queue's thread

	// two publications before the item runs: scheduled once (an item is queued once), latest read
	CHECK(pub.publish(value_msg(10)));
	CHECK(pub.publish(value_msg(11)));
	CHECK_EQ(px4_standin_advance_to(3_s), 0);
	CHECK(item.runs.size() == 6);
	CHECK_EQ(item.runs.back().value, 11);

	// unregistered: publications no longer schedule it
	item.stop();
	CHECK(pub.publish(value_msg(12)));
	CHECK_EQ(px4_standin_advance_to(3_s + 1_ms), 0);
	CHECK(item.runs.size() == 6);

	// published from outside by name: the callback schedules the item just the same
	CHECK(item.start());
	test_value_s ext = value_msg(13);
	CHECK_EQ(px4_standin_publish("test_value", &ext, sizeof(ext)), 0);
	CHECK_EQ(px4_standin_advance_to(3_s + 2_ms), 0);
	CHECK(item.runs.size() == 7);
	CHECK_EQ(item.runs.back().value, 13);
	CHECK_EQ(item.runs.back().t, 3_s + 1_ms);

	// required updates: the callback schedules only once 2 messages are queued
	CallbackItem queued{ORB_ID(test_queued)};
	uORB::Publication<test_queued_s> qpub{ORB_ID(test_queued)};
	CHECK(qpub.advertise());
	CHECK(queued.start());
	queued.require(2);
	CHECK(qpub.publish(queued_msg(1)));
	CHECK_EQ(px4_standin_advance_to(3_s + 3_ms), 0);
	CHECK(queued.runs.empty());
	CHECK(qpub.publish(queued_msg(2)));
	CHECK_EQ(px4_standin_advance_to(3_s + 4_ms), 0);
	CHECK(queued.runs.size() == 1);
	CHECK_EQ(queued.runs.back().value, 1); // the first of the two queued
	printf("callback OK\n");
}

/* ---- scheduled items: intervals at exact simulated times, one queue = one thread, in order ------ */

px4::atomic_int g_inside{0};   // items of one queue inside Run() at once
px4::atomic_int g_overlaps{0};

class IntervalItem : public px4::ScheduledWorkItem
{
public:
	IntervalItem(const char *name, const px4::wq_config_t &config, std::vector<std::string> *order = nullptr) :
		ScheduledWorkItem(name, config), _order(order) {}

	using ScheduledWorkItem::ScheduleClear;
	using ScheduledWorkItem::ScheduleDelayed;
	using ScheduledWorkItem::ScheduleOnInterval;

	std::vector<hrt_abstime> times;
	std::vector<pthread_t> threads;

private:
	void Run() override
	{
		if (g_inside.fetch_add(1) != 0) {
			g_overlaps.fetch_add(1);
		}

		times.push_back(hrt_absolute_time());
		threads.push_back(pthread_self());

		if (_order != nullptr) {
			_order->push_back(ItemName());
		}

		volatile double x = 1.0; // some work, so that overlapping runs would be seen

		for (int i = 0; i < 20000; ++i) {
			x = x * 1.0000001 + 1e-9;
		}

		g_inside.fetch_sub(1);
	}

	std::vector<std::string> *_order;
};

void test_interval()
{
	const hrt_abstime t0 = 1_s;
	CHECK_EQ(px4_standin_advance_to(t0), 0);
	IntervalItem a{"a", px4::wq_configurations::nav_and_controllers};
	a.ScheduleOnInterval(10000); // 10 ms, first run now
	CHECK_EQ(px4_standin_advance_to(t0 + 990_ms), 0);
	CHECK_EQ(a.times.size(), 100);

	for (size_t k = 0; k < a.times.size(); ++k) {
		CHECK_EQ(a.times[k], t0 + k * 10_ms); // exactly, no drift
	}

	a.ScheduleClear();
	CHECK_EQ(px4_standin_advance_to(t0 + 2_s), 0);
	CHECK_EQ(a.times.size(), 100);

	// a delay, then an interval with a delay
	IntervalItem b{"b", px4::wq_configurations::nav_and_controllers};
	b.ScheduleDelayed(2500);
	CHECK_EQ(px4_standin_advance_to(t0 + 2_s + 2499_us), 0);
	CHECK(b.times.empty());
	CHECK_EQ(px4_standin_advance_to(t0 + 3_s), 0);
	CHECK_EQ(b.times.size(), 1);
	CHECK_EQ(b.times[0], t0 + 2_s + 2500_us);
	b.ScheduleOnInterval(4000, 1000);
	CHECK_EQ(px4_standin_advance_to(t0 + 3_s + 9_ms), 0);
	CHECK_EQ(b.times.size(), 4);
	CHECK_EQ(b.times[1], t0 + 3_s + 1_ms);
	CHECK_EQ(b.times[3], t0 + 3_s + 9_ms);
	b.ScheduleClear();

	// items of one queue: run one after another, in the order they were scheduled, on one thread;
	// another queue has its own thread
	std::vector<std::string> order;
	IntervalItem c{"c", px4::wq_configurations::lp_default, &order};
	IntervalItem d{"d", px4::wq_configurations::lp_default, &order};
	IntervalItem e{"e", px4::wq_configurations::lp_default, &order};
	IntervalItem f{"f", px4::wq_configurations::hp_default};
	const hrt_abstime t1 = t0 + 4_s;
	CHECK_EQ(px4_standin_advance_to(t1), 0);
	d.ScheduleOnInterval(5000);
	c.ScheduleOnInterval(5000);
	e.ScheduleNow();
	f.ScheduleOnInterval(5000);
	CHECK_EQ(px4_standin_advance_to(t1 + 20_ms), 0);
	CHECK_EQ(g_overlaps.load(), 0);
	CHECK_EQ(c.times.size(), 5);
	CHECK_EQ(d.times.size(), 5);
	CHECK_EQ(f.times.size(), 5);
	CHECK(order.size() == 11);
	CHECK(order[0] == "e"); // queued first (ScheduleNow), then the callouts in the order they were set
	CHECK(order[1] == "d");
	CHECK(order[2] == "c");

	for (size_t k = 0; k < c.threads.size(); ++k) {
		CHECK(pthread_equal(c.threads[k], d.threads[0]));
		CHECK(pthread_equal(d.threads[k], d.threads[0]));
		CHECK(!pthread_equal(f.threads[k], d.threads[0]));
	}

	c.ScheduleClear();
	d.ScheduleClear();
	f.ScheduleClear();
	printf("interval OK\n");
}

/* ---- tasks: sleeps wake at exact simulated times ------------------------------------------------ */

px4::atomic<hrt_abstime> g_woke{0};
px4::atomic<hrt_abstime> g_woke2{0};
px4::atomic<hrt_abstime> g_woke3{0};
px4::atomic_int g_task_argc{0};
char g_task_arg[32];

int sleeper_main(int argc, char *argv[])
{
	g_task_argc.store(argc);
	snprintf(g_task_arg, sizeof(g_task_arg), "%s", argc > 1 ? argv[1] : "");
	const hrt_abstime t = hrt_absolute_time();
	px4_usleep(1000000);
	g_woke.store(hrt_absolute_time() - t);
	px4_sleep(2);
	g_woke2.store(hrt_absolute_time() - t);
	usleep(250000); // libc's, interposed for managed threads
	g_woke3.store(hrt_absolute_time() - t);
	return 0;
}

void test_sleep()
{
	CHECK_EQ(px4_standin_advance_to(500_ms), 0);
	char arg[] = "hello";
	char *const argv[] = {arg, nullptr};
	const int id = px4_task_spawn_cmd("sleeper", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 2048, sleeper_main, argv);
	CHECK(id >= 0);
	CHECK_EQ(px4_standin_live_tasks(), 1);
	CHECK(px4_task_is_running("sleeper"));
	CHECK_EQ(px4_standin_advance_to(1500_ms - 1), 0);
	CHECK_EQ(g_woke.load(), 0);           // still asleep 1 us before
	CHECK_EQ(g_task_argc.load(), 2);      // argv[0] is the task's name
	CHECK(strcmp(g_task_arg, "hello") == 0);
	CHECK_EQ(px4_standin_advance_to(1500_ms), 0);
	CHECK_EQ(g_woke.load(), 1_s);         // woke at exactly t + 1 s
	CHECK_EQ(px4_standin_advance_to(10_s), 0);
	CHECK_EQ(g_woke2.load(), 3_s);
	CHECK_EQ(g_woke3.load(), 3_s + 250_ms);
	CHECK_EQ(px4_standin_live_tasks(), 0);
	CHECK(!px4_task_is_running("sleeper"));
	CHECK_EQ(px4_standin_now(), 10_s);

	// the driver's own px4_usleep advances the clock
	px4_usleep(1234);
	CHECK_EQ(px4_standin_now(), 10_s + 1234_us);
	CHECK_EQ(px4_standin_advance_to(1_s), -1); // no going back

	// a deleted task never runs again
	g_woke.store(0);
	const int id2 = px4_task_spawn_cmd("sleeper", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 2048, sleeper_main, nullptr);
	CHECK_EQ(px4_standin_advance_to(10_s + 2_ms), 0);
	CHECK_EQ(px4_task_delete(id2), 0);
	CHECK_EQ(px4_standin_advance_to(15_s), 0);
	CHECK_EQ(g_woke.load(), 0);
	CHECK_EQ(px4_standin_live_tasks(), 0);
	CHECK_EQ(px4_task_delete(id2), -1);
	printf("sleep OK\n");
}

/* ---- lock-step determinism with real-time delays injected -------------------------------------- */

std::mutex g_trace_mtx;
std::vector<std::string> g_trace;
unsigned g_seed = 1;

void trace(const char *who, long long value)
{
	char line[128];
	snprintf(line, sizeof(line), "%llu %s %lld", static_cast<unsigned long long>(hrt_absolute_time()), who, value);
	std::lock_guard<std::mutex> lg(g_trace_mtx);
	g_trace.emplace_back(line);
}

/* a real-time delay of 0..300 us, differing between seeds (and threads) */
void jitter(std::mt19937 &rng)
{
	const unsigned us = rng() % 300U;

	if (rng() % 2U == 0U) {
		struct timespec ts {0, static_cast<long>(us) * 1000L};
		nanosleep(&ts, nullptr);

	} else {
		struct timespec a, b;
		clock_gettime(CLOCK_MONOTONIC, &a);

		do {
			clock_gettime(CLOCK_MONOTONIC, &b);
		} while ((b.tv_sec - a.tv_sec) * 1000000000L + (b.tv_nsec - a.tv_nsec) < static_cast<long>(us) * 1000L);
	}
}

px4::atomic_bool g_det_stop{false};

class Producer : public px4::ScheduledWorkItem
{
public:
	Producer() : ScheduledWorkItem("producer", px4::wq_configurations::nav_and_controllers), _rng(g_seed * 7919U + 1U) {}
	using ScheduledWorkItem::ScheduleOnInterval;
	using ScheduledWorkItem::ScheduleClear;

private:
	void Run() override
	{
		jitter(_rng);
		_count++;
		_pub.publish(value_msg(_count));
		trace("producer", _count);
	}

	uORB::Publication<test_value_s> _pub{ORB_ID(test_value)};
	std::mt19937 _rng;
	int32_t _count{0};
};

class Consumer : public px4::WorkItem
{
public:
	Consumer() : WorkItem("consumer", px4::wq_configurations::lp_default), _rng(g_seed * 104729U + 3U) {}
	bool start() { return _sub.registerCallback(); }

private:
	void Run() override
	{
		test_value_s m{};

		while (_sub.update(&m)) {
			jitter(_rng);
			trace("consumer", m.value);
		}
	}

	uORB::SubscriptionCallbackWorkItem _sub{this, ORB_ID(test_other)};
	std::mt19937 _rng;
};

int relay_main(int argc, char *argv[])
{
	(void)argc;
	(void)argv;
	std::mt19937 rng(g_seed * 15485863U + 5U);
	uORB::Subscription sub{ORB_ID(test_value)};
	uORB::Publication<test_value_s> pub{ORB_ID(test_other)};

	while (!g_det_stop.load()) {
		test_value_s m{};

		if (sub.update(&m)) { // the producer's latest at this instant, if it ran first
			jitter(rng);
			m.value = m.value * 10;
			pub.publish(m);
			trace("relay", m.value);
		}

		px4_usleep(3000);
	}

	return 0;
}

int ticker_main(int argc, char *argv[])
{
	(void)argc;
	(void)argv;
	std::mt19937 rng(g_seed * 32452843U + 9U);
	long long n = 0;

	while (!g_det_stop.load()) {
		jitter(rng);
		trace("ticker", n++);
		px4_usleep(7000);
	}

	return 0;
}

void determinism_scenario()
{
	g_det_stop.store(false);
	CHECK_EQ(px4_standin_advance_to(1_s), 0);
	Producer producer;
	Consumer consumer;
	CHECK(consumer.start());
	CHECK(px4_task_spawn_cmd("relay", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 4096, relay_main, nullptr) >= 0);
	CHECK(px4_task_spawn_cmd("ticker", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT - 5, 4096, ticker_main, nullptr) >= 0);
	producer.ScheduleOnInterval(10000);

	for (int k = 1; k <= 60; ++k) {
		CHECK_EQ(px4_standin_advance_to(1_s + static_cast<hrt_abstime>(k) * 5_ms), 0);
	}

	producer.ScheduleClear();
	g_det_stop.store(true);
	CHECK_EQ(px4_standin_advance_to(2_s), 0);
	CHECK_EQ(px4_standin_live_tasks(), 0);
}

void test_determinism(unsigned seed)
{
	g_seed = seed;
	determinism_scenario();
	const uint64_t digest = px4_standin_schedule_digest();
	std::vector<std::string> first;
	{
		std::lock_guard<std::mutex> lg(g_trace_mtx);
		first.swap(g_trace);
	}

	// the same run again after a reset: the same trace and schedule
	px4_standin_reset();
	determinism_scenario();
	CHECK(px4_standin_schedule_digest() == digest);
	{
		std::lock_guard<std::mutex> lg(g_trace_mtx);
		CHECK(g_trace == first);
	}

	CHECK(first.size() > 100);

	for (const std::string &line : first) {
		printf("%s\n", line.c_str());
	}

	printf("digest %016llx\n", static_cast<unsigned long long>(digest));
	printf("determinism OK\n");
}

/* ---- modules: start, status, stop (also while a task runs), the module lock ------------------- */

class TestMod;
TestMod *g_testmod = nullptr;
px4::atomic_int g_helper_loops{0};
px4::atomic_bool g_helper_done{false};
px4::atomic<hrt_abstime> g_destroyed_at{0};
px4::atomic_int g_testmod_runs{0};

class TestMod : public ModuleBase, public px4::ScheduledWorkItem
{
public:
	static Descriptor desc;

	TestMod() : ScheduledWorkItem(MODULE_NAME, px4::wq_configurations::nav_and_controllers) {}

	~TestMod() override
	{
		// the helper task uses this object: ask it to finish and wait until it has
		_helper_should_exit.store(true);

		while (!g_helper_done.load()) {
			px4_usleep(1000);
		}

		g_destroyed_at.store(hrt_absolute_time());
		perf_free(_loop_perf);
	}

	static int task_spawn(int argc, char *argv[])
	{
		(void)argc;
		(void)argv;
		TestMod *instance = new TestMod();
		desc.object.store(instance);
		desc.task_id = task_id_is_work_queue;

		if (instance->init()) {
			return PX4_OK;
		}

		delete instance;
		desc.object.store(nullptr);
		desc.task_id = -1;
		return PX4_ERROR;
	}

	static int custom_command(int argc, char *argv[])
	{
		(void)argc;
		(void)argv;
		return print_usage("unknown command");
	}

	static int print_usage(const char *reason = nullptr)
	{
		if (reason != nullptr) {
			PX4_WARN("%s", reason);
		}

		PRINT_MODULE_USAGE_NAME("testmod", "template");
		PRINT_MODULE_USAGE_COMMAND("start");
		PRINT_MODULE_USAGE_DEFAULT_COMMANDS();
		return 0;
	}

	int print_status() override
	{
		PX4_INFO("runs %d", g_testmod_runs.load());
		return 0;
	}

	bool init()
	{
		if (!_sub.registerCallback()) {
			return false;
		}

		g_testmod = this;
		g_helper_done.store(false);
		return px4_task_spawn_cmd("testmod_helper", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 2048, helper_main, nullptr) >= 0;
	}

private:
	static int helper_main(int argc, char *argv[])
	{
		(void)argc;
		(void)argv;
		TestMod *self = g_testmod;

		while (!self->_helper_should_exit.load()) {
			g_helper_loops.fetch_add(1);
			perf_count(self->_loop_perf);
			px4_usleep(100000);
		}

		g_helper_done.store(true);
		return 0;
	}

	void Run() override
	{
		if (should_exit()) {
			_sub.unregisterCallback();
			exit_and_cleanup(desc);
			return;
		}

		test_value_s m{};

		if (_sub.update(&m)) {
			g_testmod_runs.fetch_add(1);
		}
	}

	uORB::SubscriptionCallbackWorkItem _sub{this, ORB_ID(test_value)};
	px4::atomic_bool _helper_should_exit{false};
	perf_counter_t _loop_perf{perf_alloc(PC_COUNT, MODULE_NAME ": helper loops")};
};

ModuleBase::Descriptor TestMod::desc{task_spawn, custom_command, print_usage};

int testmod_main(int argc, char *argv[])
{
	return ModuleBase::main(TestMod::desc, argc, argv);
}

/* a thread-based module (run_trampoline_impl), slow to instantiate: its start holds the module
 * lock across simulated time */
px4::atomic_int g_threadmod_loops{0};

class ThreadMod : public ModuleBase
{
public:
	static Descriptor desc;

	static int task_spawn(int argc, char *argv[])
	{
		(void)argc;
		desc.task_id = px4_task_spawn_cmd("threadmod", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 2048, run_trampoline, argv);

		if (desc.task_id < 0) {
			desc.task_id = -1;
			return -1;
		}

		if (wait_until_running(desc) < 0) {
			return -1;
		}

		return 0;
	}

	static int run_trampoline(int argc, char *argv[])
	{
		return run_trampoline_impl(desc, instantiate, argc, argv);
	}

	static ModuleBase *instantiate(int argc, char *argv[])
	{
		(void)argc;
		(void)argv;
		px4_usleep(5000); // slow start
		return new ThreadMod();
	}

	static int custom_command(int argc, char *argv[])
	{
		(void)argc;
		(void)argv;
		return print_usage("unknown command");
	}

	static int print_usage(const char *reason = nullptr)
	{
		(void)reason;
		return 0;
	}

	void run() override
	{
		while (!should_exit()) {
			g_threadmod_loops.fetch_add(1);
			px4_usleep(50000);
		}
	}
};

ModuleBase::Descriptor ThreadMod::desc{task_spawn, custom_command, print_usage};

int threadmod_main(int argc, char *argv[])
{
	return ModuleBase::main(ThreadMod::desc, argc, argv);
}

void publish_for(hrt_abstime duration, int32_t &v)
{
	const hrt_abstime end = px4_standin_now() + duration;

	while (px4_standin_now() < end) {
		test_value_s m = value_msg(v++);
		CHECK_EQ(px4_standin_publish("test_value", &m, sizeof(m)), 0);
		CHECK_EQ(px4_standin_advance_to(px4_standin_now() + 10_ms), 0);
	}
}

void test_module()
{
	CHECK_EQ(px4_standin_register_main("testmod", testmod_main), 0);
	CHECK_EQ(px4_standin_register_main("threadmod", threadmod_main), 0);
	CHECK_EQ(px4_standin_command("nosuchcmd start"), -1);
	CHECK_EQ(px4_standin_command("testmod status"), -1); // not running
	CHECK_EQ(px4_standin_advance_to(1_s), 0);

	// start, fly, stop in flight (asynchronous stop: the module exits from its own Run())
	CHECK_EQ(px4_standin_command("testmod start"), 0);
	CHECK(ModuleBase::is_running(TestMod::desc));
	CHECK_EQ(px4_standin_command("testmod start"), -1); // already running
	CHECK_EQ(px4_standin_command("testmod status"), 0);
	int32_t v = 0;
	publish_for(1_s, v);
	CHECK_EQ(g_testmod_runs.load(), 100);
	CHECK(g_helper_loops.load() >= 10);
	const hrt_abstime t_stop = px4_standin_now();
	const int h = px4_standin_command_start("testmod stop");
	CHECK(h >= 0);
	int ret = 99;
	CHECK_EQ(px4_standin_command_status(h, &ret), 0); // waits for the module to exit

	while (px4_standin_command_status(h, &ret) == 0 && px4_standin_now() < t_stop + 1_s) {
		test_value_s m = value_msg(v++);
		CHECK_EQ(px4_standin_publish("test_value", &m, sizeof(m)), 0);
		CHECK_EQ(px4_standin_advance_to(px4_standin_now() + 10_ms), 0);
	}

	CHECK_EQ(px4_standin_command_status(h, &ret), 1);
	CHECK_EQ(ret, 0);
	CHECK(!ModuleBase::is_running(TestMod::desc));
	CHECK(TestMod::desc.object.load() == nullptr);
	CHECK(g_helper_done.load());
	CHECK(g_destroyed_at.load() >= t_stop);
	CHECK(g_destroyed_at.load() <= t_stop + 110_ms); // the next run sees should_exit, then the helper's next wake
	CHECK_EQ(px4_standin_live_tasks(), 0);

	// the helper's perf counter was freed with the object: its record stays readable
	bool found = false;

	for (int i = 0; i < px4_standin_perf_count(); ++i) {
		px4_standin_perf_info info;
		CHECK_EQ(px4_standin_perf_get(i, &info), 0);

		if (strcmp(info.name, MODULE_NAME ": helper loops") == 0) {
			found = true;
			CHECK_EQ(info.live, 0);
			CHECK_EQ(static_cast<long long>(info.events), g_helper_loops.load());
		}
	}

	CHECK(found);

	// a synchronous stop with nothing published: the module never runs, stop times out after 5 s
	// (500 steps of 10 ms) and deletes the object from the calling thread
	CHECK_EQ(px4_standin_command("testmod start"), 0);
	CHECK_EQ(px4_standin_advance_to(px4_standin_now() + 300_ms), 0);
	const hrt_abstime t_force = px4_standin_now();
	CHECK_EQ(px4_standin_command("testmod stop"), -1);
	CHECK(!ModuleBase::is_running(TestMod::desc));
	CHECK(g_helper_done.load());
	CHECK(px4_standin_now() >= t_force + 5010_ms);
	CHECK(px4_standin_now() <= t_force + 5010_ms + 101_ms);

	// a thread-based module: start holds the module lock while its task starts (5 ms); a status
	// command meanwhile waits for the lock (yielding), then finds the module running
	CHECK_EQ(px4_standin_advance_to(20_s), 0);
	const int h1 = px4_standin_command_start("threadmod start");
	const int h2 = px4_standin_command_start("threadmod status");
	CHECK(h1 >= 0 && h2 >= 0);
	CHECK_EQ(px4_standin_command_status(h1, &ret), 0);
	CHECK_EQ(px4_standin_command_status(h2, &ret), 0);
	CHECK_EQ(px4_standin_advance_to(20_s + 20_ms), 0);
	CHECK_EQ(px4_standin_command_status(h1, &ret), 1);
	CHECK_EQ(ret, 0);
	CHECK_EQ(px4_standin_command_status(h2, &ret), 1);
	CHECK_EQ(ret, 0); // print_status of the running module (not -1: "not running")
	CHECK(ModuleBase::is_running(ThreadMod::desc));
	CHECK_EQ(px4_standin_advance_to(21_s), 0);
	CHECK(g_threadmod_loops.load() >= 19);
	CHECK_EQ(px4_standin_command("threadmod stop"), 0); // the task sees should_exit at its next wake
	CHECK(!ModuleBase::is_running(ThreadMod::desc));
	CHECK(px4_standin_now() <= 21_s + 60_ms);
	CHECK_EQ(px4_standin_live_tasks(), 0);
	printf("module OK\n");
}

/* ---- the orb_* C API ------------------------------------------------------------------------------ */

void test_capi()
{
	CHECK_EQ(px4_standin_advance_to(1_s), 0);
	CHECK_EQ(orb_exists(ORB_ID(test_other), 0), -1);
	const int early = orb_subscribe(ORB_ID(test_other)); // creates the topic
	CHECK(early >= 0);
	bool updated = true;
	CHECK_EQ(orb_check(early, &updated), 0);
	CHECK(!updated);
	test_value_s m = value_msg(7);
	orb_advert_t adv = orb_advertise(ORB_ID(test_other), &m); // publishes the initial data
	CHECK(adv != nullptr);
	CHECK_EQ(orb_exists(ORB_ID(test_other), 0), 0);
	CHECK_EQ(orb_exists(ORB_ID(test_other), 1), -1);
	CHECK_EQ(orb_check(early, &updated), 0);
	CHECK(updated);
	test_value_s got{};
	CHECK_EQ(orb_copy(ORB_ID(test_other), early, &got), 0);
	CHECK_EQ(got.value, 7);
	CHECK_EQ(orb_check(early, &updated), 0);
	CHECK(!updated);
	CHECK_EQ(orb_copy(ORB_ID(test_value), early, &got), -1); // wrong topic for the handle
	m.value = 8;
	CHECK_EQ(orb_publish(ORB_ID(test_other), adv, &m), 0);
	CHECK_EQ(orb_publish(ORB_ID(test_value), adv, &m), -1);   // wrong topic for the handle
	CHECK_EQ(orb_check(early, &updated), 0);
	CHECK(updated);

	// an interval of 10 ms: an update within it is not reported
	CHECK_EQ(orb_copy(ORB_ID(test_other), early, &got), 0);
	CHECK_EQ(got.value, 8);
	CHECK_EQ(orb_set_interval(early, 10), 0);
	unsigned interval = 0;
	CHECK_EQ(orb_get_interval(early, &interval), 0);
	CHECK_EQ(interval, 10);
	CHECK_EQ(px4_standin_advance_to(1_s + 5_ms), 0);
	m.value = 9;
	CHECK_EQ(orb_publish(ORB_ID(test_other), adv, &m), 0);
	CHECK_EQ(orb_check(early, &updated), 0);
	CHECK(!updated);
	CHECK_EQ(px4_standin_advance_to(1_s + 10_ms), 0);
	CHECK_EQ(orb_check(early, &updated), 0);
	CHECK(updated);

	CHECK_EQ(orb_unsubscribe(early), 0);
	CHECK_EQ(orb_unsubscribe(early), -1);
	CHECK_EQ(orb_check(early, &updated), -1);
	CHECK_EQ(orb_unadvertise(adv), 0);
	CHECK_EQ(orb_exists(ORB_ID(test_other), 0), -1);
	printf("capi OK\n");
}

/* ---- perf counters ------------------------------------------------------------------------------- */

class PerfItem : public px4::ScheduledWorkItem
{
public:
	PerfItem() : ScheduledWorkItem("perf_item", px4::wq_configurations::hp_default) {}
	~PerfItem() override
	{
		perf_free(_elapsed);
		perf_free(_interval);
	}
	using ScheduledWorkItem::ScheduleOnInterval;
	using ScheduledWorkItem::ScheduleClear;

	perf_counter_t _elapsed{perf_alloc(PC_ELAPSED, "perf_item: cycle")};
	perf_counter_t _interval{perf_alloc(PC_INTERVAL, "perf_item: interval")};

private:
	void Run() override
	{
		perf_count(_interval);
		perf_begin(_elapsed);
		volatile double x = 1.0;

		for (int i = 0; i < 200000; ++i) {
			x = x * 1.0000001 + 1e-9;
		}

		perf_end(_elapsed);
	}
};

bool perf_find(const char *name, px4_standin_perf_info *info)
{
	for (int i = 0; i < px4_standin_perf_count(); ++i) {
		CHECK_EQ(px4_standin_perf_get(i, info), 0);

		if (strcmp(info->name, name) == 0) {
			return true;
		}
	}

	return false;
}

void test_perf()
{
	CHECK_EQ(px4_standin_advance_to(1_s), 0);
	perf_counter_t count = perf_alloc(PC_COUNT, "test: count");

	for (int i = 0; i < 7; ++i) {
		perf_count(count);
	}

	CHECK_EQ(perf_event_count(count), 7);
	char line[256];
	CHECK(perf_print_counter_buffer(line, sizeof(line), count) > 0);
	CHECK(strstr(line, "test: count: 7 events") != nullptr);
	{
		PerfItem item;
		item.ScheduleOnInterval(10000);
		CHECK_EQ(px4_standin_advance_to(1_s + 490_ms), 0);
		item.ScheduleClear();
		px4_standin_perf_info info;
		CHECK(perf_find("perf_item: cycle", &info));
		CHECK_EQ(info.live, 1);
		CHECK_EQ(info.type, PC_ELAPSED);
		CHECK_EQ(info.events, 50);
		CHECK_EQ(info.elapsed_total_us, 0); // a computation takes no simulated time in lock-step
		CHECK(info.cpu_total_ns > 0);       // but thread CPU time
		CHECK(info.cpu_max_ns <= info.cpu_total_ns);
		CHECK(perf_find("perf_item: interval", &info));
		CHECK_EQ(info.events, 50);
		CHECK_EQ(info.elapsed_max_us, 10000);
		CHECK_EQ(info.elapsed_min_us, 10000);
		CHECK_EQ(info.elapsed_total_us, 490000); // first to last event
		CHECK(perf_mean(item._interval) > 9999.f && perf_mean(item._interval) < 10001.f);
	}
	px4_standin_perf_info info;
	CHECK(perf_find("perf_item: cycle", &info)); // freed: values kept
	CHECK_EQ(info.live, 0);
	CHECK_EQ(info.events, 50);
	perf_free(count);
	printf("perf OK\n");
}

/* ---- reset with everything still running ---------------------------------------------------- */

void test_reset()
{
	CHECK_EQ(px4_standin_register_main("testmod", testmod_main), 0);
	CHECK_EQ(px4_standin_advance_to(1_s), 0);
	CHECK_EQ(px4_standin_command("testmod start"), 0);
	const int id = px4_task_spawn_cmd("sleeper", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 2048, sleeper_main, nullptr);
	CHECK(id >= 0);
	int32_t v = 0;
	publish_for(200_ms, v);
	CHECK_EQ(px4_standin_live_tasks(), 2); // the helper and the sleeper

	// reset deletes the module's object first (its destructor waits for the helper task, still
	// alive), then parks the sleeper
	px4_standin_reset();
	CHECK(g_helper_done.load());
	CHECK_EQ(px4_standin_now(), 0);
	CHECK_EQ(px4_standin_live_tasks(), 0);
	CHECK(!ModuleBase::is_running(TestMod::desc));
	CHECK(TestMod::desc.object.load() == nullptr);
	test_value_s m{};
	CHECK_EQ(px4_standin_copy("test_value", &m, sizeof(m)), 0); // emptied
	px4_standin_perf_info info;
	CHECK(!perf_find(MODULE_NAME ": helper loops", &info));

	// everything works again
	g_woke.store(0);
	CHECK(px4_task_spawn_cmd("sleeper", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 2048, sleeper_main, nullptr) >= 0);
	CHECK_EQ(px4_standin_advance_to(1_s), 0);
	CHECK_EQ(g_woke.load(), 1_s);
	CHECK_EQ(px4_standin_command("testmod start"), 0);
	const int runs = g_testmod_runs.load();
	publish_for(100_ms, v);
	CHECK_EQ(g_testmod_runs.load(), runs + 10);
	printf("reset OK\n");
}

/* ---- concurrent mode: threads of one instant run at once (for ThreadSanitizer) ---------------- */

px4::atomic<hrt_abstime> g_conc_wake[4];

int conc_main(int argc, char *argv[])
{
	const int k = (argc > 1) ? atoi(argv[1]) : 0;
	uORB::Publication<test_value_s> pub{ORB_ID(test_value)};

	for (int i = 0; i < 20; ++i) {
		px4_usleep(5000);
		pub.publish(value_msg(k * 100 + i));
	}

	g_conc_wake[k].store(hrt_absolute_time());
	px4_usleep(1000); // the publication stays advertised until the subscriber has run
	return 0;
}

void test_concurrent()
{
	CHECK_EQ(px4_standin_set_concurrent(1), 0);
	CHECK_EQ(px4_standin_advance_to(1_s), 0);
	CallbackItem item{ORB_ID(test_value)};
	CHECK(item.start());
	CHECK_EQ(px4_standin_set_concurrent(0), -1); // threads exist

	for (int k = 0; k < 4; ++k) {
		char arg[16];
		snprintf(arg, sizeof(arg), "%d", k);
		char *const argv[] = {arg, nullptr};
		CHECK(px4_task_spawn_cmd("conc", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 2048, conc_main, argv) >= 0);
	}

	CHECK_EQ(px4_standin_advance_to(2_s), 0);

	for (int k = 0; k < 4; ++k) {
		CHECK_EQ(g_conc_wake[k].load(), 1_s + 100_ms); // 20 sleeps of 5 ms, exactly
	}

	CHECK(item.runs.size() == 20); // the 4 publications of an instant schedule one run, after them

	for (size_t i = 1; i < item.runs.size(); ++i) {
		CHECK(item.runs[i].t >= item.runs[i - 1].t);
	}

	CHECK_EQ(px4_standin_live_tasks(), 0);
	item.stop();
	printf("concurrent OK\n");
}

/* ---- one wave at an instant: advance_before leaves what is due at t pending ------------------ */

int g_plain = 0; // deliberately unsynchronized: the two writers below race when they run at once
constexpr int kWaves = 20;
px4::atomic_int g_seq{0};
int g_item_seq[kWaves];  // order of the two in each wave (written before the racy access)
int g_task_seq[kWaves];
hrt_abstime g_item_at[kWaves];
hrt_abstime g_task_at[kWaves];
px4::atomic_int g_item_runs{0};
px4::atomic_int g_task_runs{0};

class RacyItem : public px4::WorkItem
{
public:
	RacyItem() : WorkItem("racy_item", px4::wq_configurations::nav_and_controllers) {}
	bool start() { return _sub.registerCallback(); }

private:
	void Run() override
	{
		test_value_s m{};

		if (_sub.update(&m) && m.value >= 0 && m.value < kWaves) {
			g_item_at[m.value] = hrt_absolute_time();
			g_item_seq[m.value] = g_seq.fetch_add(1);
			g_item_runs.fetch_add(1);
			g_plain++;
		}
	}

	uORB::SubscriptionCallbackWorkItem _sub{this, ORB_ID(test_value)};
};

int racy_main(int argc, char *argv[])
{
	(void)argc;
	(void)argv;

	for (int k = 0; k < kWaves; ++k) {
		px4_usleep(100000);
		g_task_at[k] = hrt_absolute_time();
		g_task_seq[k] = g_seq.fetch_add(1);
		g_task_runs.fetch_add(1);
		g_plain++;
	}

	return 0;
}

/* kWaves instants at which a task's sleep ends and the driver publishes: the task and the work
 * item the publication schedules run in one wave (advance_before) */
void test_wave(bool concurrent)
{
	CHECK_EQ(px4_standin_set_concurrent(concurrent ? 1 : 0), 0);
	CHECK_EQ(px4_standin_advance_to(1_s), 0);
	RacyItem item;
	CHECK(item.start());
	CHECK(px4_task_spawn_cmd("racy", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT, 2048, racy_main, nullptr) >= 0);

	for (int k = 0; k < kWaves; ++k) {
		const hrt_abstime t = 1100_ms + static_cast<hrt_abstime>(k) * 100_ms;
		CHECK_EQ(px4_standin_advance_before(t), 0);
		CHECK_EQ(px4_standin_now(), t);
		CHECK_EQ(g_task_runs.load(), k); // due at t: still pending
		test_value_s m = value_msg(k);
		CHECK_EQ(px4_standin_publish("test_value", &m, sizeof(m)), 0);
		CHECK_EQ(px4_standin_advance_to(t), 0); // the task's wake and the item: one wave
		CHECK_EQ(g_task_runs.load(), k + 1);
		CHECK_EQ(g_item_runs.load(), k + 1);
		CHECK_EQ(g_task_at[k], t);
		CHECK_EQ(g_item_at[k], t);

		if (!concurrent) { // one at a time, by priority: the work queue (max + -13) before the task (default)
			CHECK_EQ(g_item_seq[k], 2 * k);
			CHECK_EQ(g_task_seq[k], 2 * k + 1);
		}
	}

	if (concurrent) { // the racy increments of a wave may lose one of the two (seen: 39 of 40 under load)
		CHECK(g_plain >= kWaves && g_plain <= 2 * kWaves);

	} else {
		CHECK_EQ(g_plain, 2 * kWaves);
	}

	CHECK_EQ(px4_standin_advance_to(4_s), 0);
	CHECK_EQ(px4_standin_live_tasks(), 0);
	printf("%s OK\n", concurrent ? "wave_concurrent" : "wave");
}

void test_wave_serialized()
{
	test_wave(false);
}

void test_wave_concurrent()
{
	test_wave(true);
}

} // namespace

int main(int argc, char **argv)
{
	px4_standin_log_echo(0);
	px4_standin_set_stall_timeout(120.0);
	const std::string which = (argc > 1) ? argv[1] : "all";

	if (which == "wave_concurrent") { // not in "all": ThreadSanitizer must report its race
		px4_standin_reset();
		test_wave_concurrent();
		px4_standin_reset();
		return 0;
	}

	if (which == "determinism") {
		test_determinism((argc > 2) ? static_cast<unsigned>(atoi(argv[2])) : 1U);
		px4_standin_reset();
		return 0;
	}

	struct {
		const char *name;
		void (*fn)();
	} tests[] = {
		{"pubsub", test_pubsub}, {"queue", test_queue}, {"callback", test_callback}, {"interval", test_interval},
		{"sleep", test_sleep}, {"module", test_module}, {"capi", test_capi}, {"perf", test_perf},
		{"reset", test_reset}, {"concurrent", test_concurrent}, {"wave", test_wave_serialized},
	};
	bool ran = false;

	for (auto &t : tests) {
		if (which == "all" || which == t.name) {
			px4_standin_reset();
			CHECK_EQ(px4_standin_set_concurrent(0), 0);
			t.fn();
			ran = true;
		}
	}

	px4_standin_reset();
	return ran ? 0 : 2;
}
