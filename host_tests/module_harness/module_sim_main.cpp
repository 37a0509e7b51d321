/**
 * @file module_sim_main.cpp
 * A flight of the module on the stand-in without Python, for the sanitizers (ThreadSanitizer cannot
 * be preloaded into a Python interpreter): the vehicle hovers (position and attitude measured with
 * deterministic pseudo-noise around a hover point, NED at a heading of 0.7 rad), the module is
 * engaged, waypoints arrive, and the events of the in-flight tests happen: an estimator position and
 * heading reset, position stale, `payload_mpc stop` and `start` while flying, the mode left and
 * re-entered, PMPC_EN off and on.  The vehicle does not respond to the set points (no plant): the
 * run exercises the module's threads, locks and lifetimes, not its control.
 *
 * Usage: module_sim_main [seconds] [concurrent 0|1]; prints one line per phase and "done" on success.
 */
#include "module_sim.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

namespace
{
unsigned g_rng = 12345U;

float noise(float scale)
{
	g_rng = g_rng * 1103515245U + 12345U;
	return scale * (static_cast<float>((g_rng >> 8) & 0xffffU) / 65535.f - 0.5f);
}

bool check(bool ok, const char *what)
{
	if (!ok) {
		fprintf(stderr, "module_sim_main: %s\n", what);
	}

	return ok;
}
} // namespace

int main(int argc, char **argv)
{
	const double seconds = argc > 1 ? atof(argv[1]) : 8.0;
	const int concurrent = argc > 2 ? atoi(argv[2]) : 1;
	const float heading = 0.7f;
	const float t_plan_wp[2] = {0.f, 30.f};
	const float north[2] = {0.f, 0.f}, east[2] = {0.f, 0.f}, down[2] = {2.f, 2.f};

	if (!check(msim_init(2, concurrent) == 0, "init")) { return 1; }

	msim_param_set_int("PMPC_EN", 1);

	if (!check(msim_command("payload_mpc start") == 0, "start")) { return 1; }

	msim_lpos lp{};
	float q[4], tb[3];
	unsigned long long ts = 0;
	unsigned char xy_rc = 0, hd_rc = 0;
	float off_n = 0.f, off_e = 0.f, yaw_off = 0.f;
	int stop = -1, start = -1, ret = 0;
	const int steps = static_cast<int>(seconds * 100.0);

	for (int k = 1; k <= steps; ++k) {
		const unsigned long long t = static_cast<unsigned long long>(k) * 10000ULL;
		const double tm = 0.01 * k;
		msim_advance_before(t);

		if (k == 5) { msim_request_nav_state(23); }

		if (k == 5 || k % 100 == 0) { msim_publish_waypoints(t, 50000ULL, 2, t_plan_wp, north, east, down); }

		if (k == 150) { off_n += 1.f; off_e += 0.5f; lp.delta_xy[0] = 1.f; lp.delta_xy[1] = 0.5f; ++xy_rc; }

		if (k == 200) { yaw_off += 0.5f; lp.delta_heading = 0.5f; ++hd_rc; }

		if (k == 300) { stop = msim_command_start("payload_mpc stop"); }

		if (k == 350) { start = msim_command_start("payload_mpc start"); }

		if (k == 420) { msim_request_nav_state(23); }

		if (k == 500) { msim_request_nav_state(2); }

		if (k == 550) { msim_request_nav_state(23); }

		if (k == 620) { msim_param_set_int("PMPC_EN", 0); }

		if (k == 700) { msim_param_set_int("PMPC_EN", 1); }

		const bool stale = k >= 250 && k < 280;
		lp.t_us = t;
		lp.x = off_n + noise(0.01f);
		lp.y = off_e + noise(0.01f);
		lp.z = noise(0.02f);
		lp.vx = lp.vy = lp.vz = 0.f;
		lp.heading = heading + yaw_off;
		lp.xy_valid = lp.z_valid = stale ? 0 : 1;
		lp.xy_reset_counter = xy_rc;
		lp.z_reset_counter = 0;
		lp.heading_reset_counter = hd_rc;
		const float half = 0.5f * (heading + yaw_off);
		const float qa[4] = {cosf(half), noise(0.002f), noise(0.002f), sinf(half)};
		msim_publish_attitude(t, qa);
		msim_publish_local_position(&lp);

		if (k < 5) {
			const float qd[4] = {cosf(half), 0.f, 0.f, sinf(half)}, thr[3] = {0.f, 0.f, -0.5f};
			msim_publish_other_setpoint(t, qd, thr);
		}

		msim_publish_hover_thrust(t, 0.5f, 1);

		if (msim_advance_to(t) != 0) { return check(false, "advance"), 1; }

		if (msim_attitude_setpoint(q, tb, &ts) > 0 && !(isfinite(q[0]) && isfinite(tb[2]))) {
			return check(false, "non-finite set point"), 1;
		}

		if (k % 100 == 0) {
			msim_status st{};
			msim_module_status(&st);
			printf("t %.1f engaged %d fallback %d plans %u\n", tm, st.engaged, st.fallback, st.plans_committed);
		}
	}

	if (!check(stop >= 0 && msim_command_status(stop, &ret) == 1 && ret == 0, "stop did not return 0")) { return 1; }

	if (!check(start >= 0 && msim_command_status(start, &ret) == 1 && ret == 0, "start did not return 0")) { return 1; }

	if (!check(msim_command("payload_mpc stop") == 0, "final stop")) { return 1; }

	msim_shutdown();
	printf("done\n");
	return 0;
}
