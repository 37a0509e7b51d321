/* Checks of the stand-in's parameter store and ModuleParams (built and run by
 * host_tests/test_px4_standin_params.py, linked with the test-only uORB stub). expected_defaults.h
 * is written by the test from module.yaml / px4_params.yaml, read with a YAML parser independent of
 * the generator. Exit status 0 and "ALL OK" when every check holds, else the failing line. */
// Exact float comparisons are intended: the store copies values bit for bit, no arithmetic.
#pragma GCC diagnostic ignored "-Wfloat-equal"

#include <px4_platform_common/module_params.h>
#include <uORB/topics/parameter_update.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <thread>
#include <vector>

#include "uorb_stub_for_tests.h"
#include "expected_defaults.h"   // kExpected[]: {name, is_float, f, i}

#define CHECK(cond) do { if (!(cond)) { std::printf("FAIL %s:%d: %s\n", __FILE__, __LINE__, #cond); std::exit(1); } } while (0)

static float getf(param_t p)
{
	float v = 0.f;
	CHECK(param_get(p, &v) == 0);
	return v;
}

static int32_t geti(param_t p)
{
	int32_t v = 0;
	CHECK(param_get(p, &v) == 0);
	return v;
}

class Child : public ModuleParams
{
public:
	explicit Child(ModuleParams *parent) : ModuleParams(parent) {}
	float length() const { return _param_length.get(); }
private:
	DEFINE_PARAMETERS((ParamFloat<px4::params::PMPC_LEN>) _param_length)
};

class Parent : public ModuleParams
{
public:
	Parent() : ModuleParams(nullptr) {}
	void refresh() { updateParams(); }
	bool enabled() const { return _param_enable.get(); }
	int32_t source() const { return _param_wp_source.get(); }
	float mass() const { return _param_mass.get(); }
	bool commit_mass(float m) { _param_mass.set(m); return _param_mass.commit(); }
	Child child{this};
private:
	DEFINE_PARAMETERS(
		(ParamBool<px4::params::PMPC_EN>) _param_enable,
		(ParamInt<px4::params::PMPC_WP_SRC>) _param_wp_source,
		(ParamFloat<px4::params::PMPC_MASS>) _param_mass
	)
};

int main()
{
	// 1. every parameter of the yaml files, with its default and type; the table sorted by name
	const unsigned n_expected = sizeof(kExpected) / sizeof(kExpected[0]);
	CHECK(param_count() == n_expected);

	for (unsigned k = 0; k < n_expected; k++) {
		const param_t p = param_find_no_notification(kExpected[k].name);
		CHECK(p != PARAM_INVALID);
		CHECK(std::strcmp(param_name(p), kExpected[k].name) == 0);

		if (kExpected[k].is_float) {
			CHECK(param_type(p) == PARAM_TYPE_FLOAT);
			CHECK(getf(p) == kExpected[k].f);

		} else {
			CHECK(param_type(p) == PARAM_TYPE_INT32);
			CHECK(geti(p) == kExpected[k].i);
		}

		CHECK(param_value_is_default(p));
		CHECK(param_size(p) == 4);
	}

	for (unsigned i = 1; i < param_count(); i++) {
		CHECK(std::strcmp(param_name((param_t)(i - 1)), param_name((param_t)i)) < 0);
	}

	CHECK(param_find("PMPC_NOPE") == PARAM_INVALID);
	CHECK(param_find("") == PARAM_INVALID);
	float dummy = 0.f;
	CHECK(param_get(PARAM_INVALID, &dummy) != 0);
	CHECK(param_set((param_t)param_count(), &dummy) != 0);
	CHECK(param_type(PARAM_INVALID) == PARAM_TYPE_UNKNOWN);
	CHECK(param_name(PARAM_INVALID) == nullptr);
	CHECK(stub_published().empty());

	// 2. the enum's handle is the table index
	CHECK(param_find_no_notification("PMPC_WP_SRC") == (param_t)px4::params::PMPC_WP_SRC);
	CHECK(param_find_no_notification("MPC_THR_HOVER") == (param_t)px4::params::MPC_THR_HOVER);

	// 3. ModuleParams: constructed with the current values, updated by updateParams() only
	Parent parent;
	const param_t mass = param_find("PMPC_MASS");
	const param_t len = param_find("PMPC_LEN");
	const param_t en = param_find("PMPC_EN");
	const param_t src = param_find("PMPC_WP_SRC");
	CHECK(param_used(mass) && param_used(len) && param_used(en) && param_used(src));
	CHECK(parent.mass() == getf(mass) && parent.child.length() == getf(len));
	CHECK(parent.enabled() == (geti(en) != 0) && parent.source() == geti(src));

	const float new_mass = getf(mass) + 0.25f, new_len = getf(len) + 0.5f;
	const int32_t new_en = geti(en) ? 0 : 1, new_src = geti(src) ? 0 : 1;
	const float old_mass = parent.mass();
	CHECK(param_set(mass, &new_mass) == 0);
	CHECK(param_set(len, &new_len) == 0);
	CHECK(param_set(en, &new_en) == 0);
	CHECK(param_set(src, &new_src) == 0);
	CHECK(parent.mass() == old_mass);          // members keep their copy until updateParams()
	parent.refresh();
	CHECK(parent.mass() == new_mass && parent.child.length() == new_len);  // child updated by the parent
	CHECK(parent.enabled() == (new_en != 0) && parent.source() == new_src);
	CHECK(!param_value_is_default(mass));

	// 4. parameter_update: published on a change, not on an unchanged set nor without notification
	std::vector<parameter_update_s> pub = stub_published();
	CHECK(pub.size() == 4);
	CHECK(stub_advertise_calls() == 1);

	for (unsigned k = 0; k < pub.size(); k++) {
		CHECK(pub[k].instance == k);
		CHECK(k == 0 || pub[k].timestamp > pub[k - 1].timestamp);
	}

	CHECK(pub.back().changed == 4);
	CHECK(param_set(mass, &new_mass) == 0);    // same value
	CHECK(stub_published().size() == 4);
	const float quiet_mass = new_mass + 1.f;
	CHECK(param_set_no_notification(mass, &quiet_mass) == 0);
	CHECK(stub_published().size() == 4 && getf(mass) == quiet_mass);
	param_notify_changes();
	CHECK(stub_published().size() == 5 && stub_published().back().instance == 4);

	// 5. Param::commit() writes through param_set()
	CHECK(parent.commit_mass(7.5f));
	CHECK(getf(mass) == 7.5f && stub_published().size() == 6);

	// 6. reset
	CHECK(param_reset(mass) == 0);
	CHECK(param_value_is_default(mass) && stub_published().size() == 7);
	param_reset_all();
	for (unsigned i = 0; i < param_count(); i++) {
		CHECK(param_value_is_default((param_t)i));
	}
	CHECK(stub_published().size() == 8 && stub_published().back().changed == 0);

	// 7. threads: writers (notifying or not) and readers at once; a reader sees only values that
	//    were written (no torn value), the publications stay in instance order
	const param_t hold = param_find("PMPC_HOLD_T");
	const param_t tout = param_find("PMPC_POS_TOUT");
	const float hold0 = getf(hold);
	const float vals[3] = {hold0, 1.25f, 3.5f};
	std::atomic<bool> bad{false};
	std::vector<std::thread> threads;

	for (int w = 0; w < 2; w++) {
		threads.emplace_back([&, w] {
			for (int k = 0; k < 5000; k++) {
				const float v = vals[1 + (k + w) % 2];
				const int r = (k % 3 == 0) ? param_set(hold, &v) : param_set_no_notification(hold, &v);
				const int32_t bits = 0x3f800000 + k;   // float bit patterns on the other parameter
				float f;
				std::memcpy(&f, &bits, sizeof(f));
				if (r != 0 || param_set_no_notification(tout, &f) != 0) { bad = true; }
			}
		});
	}

	int32_t tout_default_bits;
	CHECK(param_get_default_value(tout, &tout_default_bits) == 0);

	for (int r = 0; r < 2; r++) {
		threads.emplace_back([&] {
			for (int k = 0; k < 20000; k++) {
				const float v = getf(hold);
				if (!(v == vals[0] || v == vals[1] || v == vals[2])) { bad = true; }
				int32_t bits;
				if (param_get(tout, &bits) != 0) { bad = true; }
				// the default or one of the written bit patterns, never a mix of two
				if (!(bits == tout_default_bits || (bits >= 0x3f800000 && bits < 0x3f800000 + 5000))) { bad = true; }
			}
		});
	}

	for (auto &t : threads) { t.join(); }

	CHECK(!bad);
	pub = stub_published();

	for (unsigned k = 1; k < pub.size(); k++) {
		CHECK(pub[k].instance == pub[k - 1].instance + 1);
	}

	CHECK(pub.size() > 8);
	CHECK(stub_wrong_calls() == 0);
	std::printf("ALL OK %u parameters, %zu parameter_update messages\n", param_count(), pub.size());
	return 0;
}
