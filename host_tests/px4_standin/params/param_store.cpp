/* The stand-in's parameter store: the C API of parameters/param.h over the generated table
 * parameters/px4_parameters.hpp (see ../README.md). Written for the stand-in after the behaviour of
 * PX4's src/lib/parameters/parameters.cpp:
 *  - values start as the generated defaults; a handle is the index in the name-sorted table and
 *    param_find() is a binary search over the names;
 *  - param_set() writes the value and, if it changed, publishes parameter_update (instance counting
 *    up, timestamp from hrt_absolute_time(), the get/set/find counters, the number of used and of
 *    changed parameters); param_set_no_notification() writes without publishing and
 *    param_notify_changes() publishes;
 *  - parameter_update is advertised on the first notification and published through the uORB C API
 *    (orb_advertise / orb_publish, implemented by the stand-in's uORB runtime).
 * Thread-safe: one mutex guards the values and counters; parameter_update is published outside it
 * (under a second mutex that orders the publications), so a uORB callback may read parameters.
 * No range check on set, as in PX4 (min/max are metadata for ground stations). No storage backend. */
#define PARAM_IMPLEMENTATION
#include <parameters/param.h>
#include <parameters/px4_parameters.hpp>

#include <drivers/drv_hrt.h>
#include <uORB/uORB.h>
#include <uORB/topics/parameter_update.h>

#include <cstring>
#include <mutex>

/* the stand-in runtime's reset hook (sim/px4_standin_sim.h); weak: the store's own tests link a
 * uORB stub without the runtime */
extern "C" int px4_standin_register_reset_hook(void (*hook)(void)) __attribute__((weak));

namespace
{

constexpr unsigned kCount = sizeof(px4::parameters) / sizeof(px4::parameters[0]);
static_assert(sizeof(px4::parameters_type) / sizeof(px4::parameters_type[0]) == kCount,
	      "one type per parameter");
static_assert(kCount < PARAM_INVALID, "handles must not reach PARAM_INVALID");

struct Store {
	std::mutex lock;			// values, flags, counters
	std::mutex publish_lock;		// orders the parameter_update publications, guards the handle
	param_value_u values[kCount];
	bool used[kCount] {};
	uint32_t instance{0};
	uint32_t get_count{0};
	uint32_t set_count{0};
	uint32_t find_count{0};
	orb_advert_t parameter_update_pub{nullptr};

	Store()
	{
		for (unsigned i = 0; i < kCount; i++) {
			values[i] = px4::parameters[i].val;
		}
	}
};

void on_runtime_reset();

Store &store()
{
	static Store s; // initialised on first use, thread-safe (C++11)
	static const bool hooked = px4_standin_register_reset_hook != nullptr && px4_standin_register_reset_hook(on_runtime_reset) == 0;
	(void)hooked;
	return s;
}

/* the runtime's reset empties the topics: advertise parameter_update again at the next notification */
void on_runtime_reset()
{
	Store &s = store();
	std::lock_guard<std::mutex> publish_guard(s.publish_lock);
	s.parameter_update_pub = nullptr;
}

bool valid(param_t param) { return param < kCount; }

bool is_default(unsigned i, const param_value_u &v)
{
	return std::memcmp(&v, &px4::parameters[i].val, sizeof(int32_t)) == 0;
}

param_t find(const char *name, bool mark_used)
{
	if (name == nullptr) {
		return PARAM_INVALID;
	}

	unsigned lo = 0, hi = kCount;

	while (lo < hi) {
		const unsigned mid = lo + (hi - lo) / 2;
		const int c = std::strcmp(name, px4::parameters[mid].name);

		if (c == 0) {
			if (mark_used) {
				Store &s = store();
				std::lock_guard<std::mutex> guard(s.lock);
				s.used[mid] = true;
				s.find_count++;
			}

			return (param_t)mid;
		}

		if (c < 0) {
			hi = mid;

		} else {
			lo = mid + 1;
		}
	}

	return PARAM_INVALID;
}

int set_value(param_t param, const void *val, bool notify)
{
	if (!valid(param) || val == nullptr) {
		return -1;
	}

	Store &s = store();
	bool changed = false;
	{
		std::lock_guard<std::mutex> guard(s.lock);
		param_value_u v = s.values[param];
		std::memcpy(&v, val, sizeof(int32_t));
		changed = std::memcmp(&v, &s.values[param], sizeof(int32_t)) != 0;
		s.values[param] = v;
		s.used[param] = true;
		s.set_count++;
	}

	if (changed && notify) {
		param_notify_changes();
	}

	return 0;
}

int reset_value(param_t param, bool notify)
{
	if (!valid(param)) {
		return -1;
	}

	param_value_u def = px4::parameters[param].val;
	return set_value(param, &def, notify);
}

} // namespace

void param_init(void) {}

param_t param_find(const char *name) { return find(name, true); }

param_t param_find_no_notification(const char *name) { return find(name, false); }

unsigned param_count(void) { return kCount; }

unsigned param_count_used(void)
{
	Store &s = store();
	std::lock_guard<std::mutex> guard(s.lock);
	unsigned n = 0;

	for (unsigned i = 0; i < kCount; i++) {
		n += s.used[i] ? 1u : 0u;
	}

	return n;
}

bool param_used(param_t param)
{
	if (!valid(param)) {
		return false;
	}

	Store &s = store();
	std::lock_guard<std::mutex> guard(s.lock);
	return s.used[param];
}

void param_set_used(param_t param)
{
	if (!valid(param)) {
		return;
	}

	Store &s = store();
	std::lock_guard<std::mutex> guard(s.lock);
	s.used[param] = true;
}

param_t param_for_index(unsigned index) { return index < kCount ? (param_t)index : PARAM_INVALID; }

int param_get_index(param_t param) { return valid(param) ? (int)param : -1; }

const char *param_name(param_t param) { return valid(param) ? px4::parameters[param].name : nullptr; }

bool param_is_volatile(param_t param)
{
	(void)param;
	return false;
}

bool param_value_is_default(param_t param)
{
	if (!valid(param)) {
		return true;
	}

	Store &s = store();
	std::lock_guard<std::mutex> guard(s.lock);
	return is_default(param, s.values[param]);
}

param_type_t param_type(param_t param) { return valid(param) ? px4::parameters_type[param] : PARAM_TYPE_UNKNOWN; }

size_t param_size(param_t param) { return valid(param) ? sizeof(int32_t) : 0; }

int param_get(param_t param, void *val)
{
	if (!valid(param) || val == nullptr) {
		return -1;
	}

	Store &s = store();
	std::lock_guard<std::mutex> guard(s.lock);
	std::memcpy(val, &s.values[param], sizeof(int32_t));
	s.get_count++;
	return 0;
}

int param_get_default_value(param_t param, void *default_val)
{
	if (!valid(param) || default_val == nullptr) {
		return -1;
	}

	std::memcpy(default_val, &px4::parameters[param].val, sizeof(int32_t));
	return 0;
}

int param_set(param_t param, const void *val) { return set_value(param, val, true); }

int param_set_no_notification(param_t param, const void *val) { return set_value(param, val, false); }

int param_reset(param_t param) { return reset_value(param, true); }

int param_reset_no_notification(param_t param) { return reset_value(param, false); }

void param_reset_all(void)
{
	for (unsigned i = 0; i < kCount; i++) {
		reset_value((param_t)i, false);
	}

	param_notify_changes();
}

void param_notify_changes(void)
{
	Store &s = store();
	std::lock_guard<std::mutex> publish_guard(s.publish_lock);
	parameter_update_s pup{};
	{
		std::lock_guard<std::mutex> guard(s.lock);
		pup.instance = s.instance++;
		pup.get_count = s.get_count;
		pup.set_count = s.set_count;
		pup.find_count = s.find_count;
		pup.export_count = 0;
		uint16_t active = 0, changed = 0;

		for (unsigned i = 0; i < kCount; i++) {
			active = (uint16_t)(active + (s.used[i] ? 1 : 0));
			changed = (uint16_t)(changed + (is_default(i, s.values[i]) ? 0 : 1));
		}

		pup.active = active;
		pup.changed = changed;
		pup.custom_default = 0;
	}
	pup.timestamp = hrt_absolute_time();

	if (s.parameter_update_pub == nullptr) {
		s.parameter_update_pub = orb_advertise(ORB_ID(parameter_update), &pup);

	} else {
		orb_publish(ORB_ID(parameter_update), s.parameter_update_pub, &pup);
	}
}
