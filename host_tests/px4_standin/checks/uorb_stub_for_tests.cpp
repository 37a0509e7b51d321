/* TEST-ONLY stub of the two uORB C functions and the clock the parameter store calls
 * (host_tests/px4_standin/params/param_store.cpp), for host_tests/test_px4_standin_params.py.
 * Not the stand-in's uORB runtime: it only records the parameter_update messages it is given. */
#include <drivers/drv_hrt.h>
#include <uORB/uORB.h>
#include <uORB/topics/parameter_update.h>

#include <atomic>
#include <cstring>
#include <mutex>
#include <vector>

#include "uorb_stub_for_tests.h"

namespace
{
std::mutex g_lock;
std::vector<parameter_update_s> g_published;
int g_advertise_calls = 0;
int g_wrong_topic = 0;
std::atomic<uint64_t> g_clock{1000};
char g_handle;
}

hrt_abstime hrt_absolute_time() { return g_clock.fetch_add(1); }

orb_advert_t orb_advertise(const struct orb_metadata *meta, const void *data)
{
	std::lock_guard<std::mutex> guard(g_lock);
	g_advertise_calls++;

	if (meta != ORB_ID(parameter_update)) {
		g_wrong_topic++;
		return nullptr;
	}

	if (data != nullptr) {
		parameter_update_s m;
		std::memcpy(&m, data, sizeof(m));
		g_published.push_back(m);
	}

	return &g_handle;
}

int orb_publish(const struct orb_metadata *meta, orb_advert_t handle, const void *data)
{
	std::lock_guard<std::mutex> guard(g_lock);

	if (meta != ORB_ID(parameter_update) || handle != &g_handle || data == nullptr) {
		g_wrong_topic++;
		return -1;
	}

	parameter_update_s m;
	std::memcpy(&m, data, sizeof(m));
	g_published.push_back(m);
	return 0;
}

std::vector<parameter_update_s> stub_published()
{
	std::lock_guard<std::mutex> guard(g_lock);
	return g_published;
}

int stub_advertise_calls()
{
	std::lock_guard<std::mutex> guard(g_lock);
	return g_advertise_calls;
}

int stub_wrong_calls()
{
	std::lock_guard<std::mutex> guard(g_lock);
	return g_wrong_topic;
}
