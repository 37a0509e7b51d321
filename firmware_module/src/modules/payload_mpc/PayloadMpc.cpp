/**
 * @file PayloadMpc.cpp
 * Wiring only: topics <-> adapter <-> generated code.  See PayloadMpc.hpp.
 */
#include "PayloadMpc.hpp"

#include <math.h>

ModuleBase::Descriptor PayloadMpc::desc{task_spawn, custom_command, print_usage};

namespace
{
/* planner workspace and output in static storage (not on any stack) */
sp_plan_workspace g_plan_work;
sp_plan_output g_plan_out;
PayloadMpc *g_instance = nullptr;

constexpr float kGravity = 9.81f;     // [m/s^2], as in the default configuration
constexpr float kRadDeg = 57.29578f;
} // namespace

PayloadMpc::PayloadMpc() :
	ModuleParams(nullptr),
	ScheduledWorkItem(MODULE_NAME, px4::wq_configurations::nav_and_controllers)
{
	sp_ad_plan_buffer_init(&_plans);
	sp_ad_watchdog_init(&_watchdog, 0U);
	sp_kf_init(&_kf, nullptr);
	sp_mpc_init(&_mpc_mem);

	for (int i = 0; i < SP_MPC_NU; ++i) {
		_u_sent[i] = static_cast<sp_mpc_real>(sp_kf_u_hover[i]);
	}
}

PayloadMpc::~PayloadMpc()
{
	perf_free(_kf_perf);
	perf_free(_mpc_perf);
	perf_free(_plan_perf);
	perf_free(_fallback_perf);
}

bool PayloadMpc::configurationMatches() const
{
	return fabsf(_param_mass.get() - static_cast<float>(SP_KF_PAYLOAD_MASS)) < 1e-3f
	       && fabsf(_param_length.get() - static_cast<float>(SP_KF_CABLE_LENGTH)) < 1e-3f;
}

bool PayloadMpc::init()
{
	updateParams();
	_configured = configurationMatches();

	if (!_configured) {
		PX4_ERR("PMPC_MASS/PMPC_LEN (%.3f kg, %.3f m) differ from the generated code (%.3f kg, %.3f m)",
			static_cast<double>(_param_mass.get()), static_cast<double>(_param_length.get()),
			static_cast<double>(SP_KF_PAYLOAD_MASS), static_cast<double>(SP_KF_CABLE_LENGTH));
		return false;
	}

	if (!_local_pos_sub.registerCallback()) {
		PX4_ERR("callback registration failed");
		return false;
	}

	g_instance = this;
	_planner_task = px4_task_spawn_cmd("payload_planner", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT - 10, 4096,
					   &PayloadMpc::plannerMain, nullptr);
	return _planner_task >= 0;
}

void PayloadMpc::Run()
{
	if (should_exit()) {
		_local_pos_sub.unregisterCallback();
		exit_and_cleanup(desc);
		return;
	}

	if (_parameter_update_sub.updated()) {
		parameter_update_s pupdate;
		_parameter_update_sub.copy(&pupdate);
		updateParams();
	}

	vehicle_local_position_s lpos;

	if (!_local_pos_sub.update(&lpos)) {
		return;
	}

	vehicle_attitude_s att{};
	_attitude_sub.copy(&att);
	vehicle_control_mode_s mode{};
	_control_mode_sub.copy(&mode);
	const hrt_abstime now = hrt_absolute_time();

	_thrust_map.hover_thrust_n = static_cast<float>(sp_kf_x_hover[12]);
	_thrust_map.hover_throttle = _param_hover_throttle.get() > 0.f ? _param_hover_throttle.get() : 0.5f;
	_thrust_map.throttle_min = 0.05f;
	_thrust_map.throttle_max = 0.95f;

	/* measurements in the model frame at the held heading */
	const float pos_ned[3] = {lpos.x, lpos.y, lpos.z};
	float pos[3];
	float tilt[2] = {0.f, 0.f};
	sp_ad_ned_to_model(_heading, pos_ned, pos);
	const int att_ok = sp_ad_quat_to_tilt(_heading, att.q, &tilt[0], &tilt[1], nullptr);
	const sp_kf_real y[SP_KF_NY] = {pos[0], pos[1], pos[2], tilt[0], tilt[1]};
	const unsigned mask = (lpos.xy_valid && lpos.z_valid ? static_cast<unsigned>(SP_KF_MEAS_POSITION) : 0U)
			      | (att_ok ? static_cast<unsigned>(SP_KF_MEAS_ATTITUDE) : 0U);
	const float dt = (_last_sample > 0) ? 1e-6f * static_cast<float>(lpos.timestamp_sample - _last_sample) : 0.01f;
	_last_sample = lpos.timestamp_sample;

	/* watchdog: ages, solver health, estimator resets */
	const unsigned resets = static_cast<unsigned>(lpos.xy_reset_counter) + static_cast<unsigned>(lpos.z_reset_counter);
	const float t = 1e-6f * static_cast<float>(now);
	const sp_ad_watchdog_cfg wd_cfg{_param_pos_timeout.get(), _param_att_timeout.get(), 5, _param_hold_time.get(), 1.0f};
	const int solver_ok = _mpc_status < SP_MPC_ERR_NULL; /* suboptimal statuses still give a clipped, usable command */
	const int wd = sp_ad_watchdog_update(&_watchdog, &wd_cfg, t, 1e-6f * static_cast<float>(now - lpos.timestamp_sample),
					     1e-6f * static_cast<float>(now - att.timestamp_sample), solver_ok, resets);

	if ((_watchdog.flags & SP_AD_FLAG_EST_RESET) != 0) {
		sp_kf_init(&_kf, nullptr); /* restart from hover at the new origin */
	}

	perf_begin(_kf_perf);
	sp_kf_real u_applied[SP_KF_NU];

	for (int i = 0; i < SP_KF_NU; ++i) {
		u_applied[i] = static_cast<sp_kf_real>(_u_sent[i]);
	}

	_kf_status = sp_kf_step(&_kf, &_kf_work, static_cast<sp_kf_real>(dt), u_applied, y, mask);
	perf_end(_kf_perf);

	/* reference: the current plan, or hover over the payload's last position */
	const double t_now = 1e-6 * static_cast<double>(now);

	const bool have_plan = sp_ad_plan_reference(&_plans, t_now, SP_MPC_TS, SP_MPC_N, _ref_f) != 0;

	for (int i = 0; i < SP_MPC_N * SP_MPC_NYT; ++i) {
		_ref[i] = static_cast<sp_mpc_real>(_ref_f[i]); /* the adapter is float32; the MPC may be double */
	}

	if (wd == SP_AD_HOVER || !have_plan) {
		perf_count(_fallback_perf);

		for (int k = 0; k < SP_MPC_N; ++k) {
			for (int j = 0; j < 3; ++j) {
				_ref[k * SP_MPC_NYT + j] = _hover_pos[j];
				_ref[k * SP_MPC_NYT + 3 + j] = static_cast<sp_mpc_real>(sp_kf_u_hover[j]);
			}
		}
	}

	sp_mpc_real x[SP_MPC_NX];

	for (int i = 0; i < SP_MPC_NX; ++i) {
		x[i] = static_cast<sp_mpc_real>(_kf.x[i]);
	}

	perf_begin(_mpc_perf);
	_mpc_status = sp_mpc_solve(&_mpc_mem, &_mpc_work, x, _u_sent, _ref, &_mpc_out);
	perf_end(_mpc_perf);

	if (wd == SP_AD_NORMAL) { /* the payload position a fallback would hold (linearized, as the MPC sees it) */
		_hover_pos[0] = static_cast<float>(_kf.x[0]) - static_cast<float>(SP_KF_CABLE_LENGTH) * static_cast<float>(_kf.x[3]);
		_hover_pos[1] = static_cast<float>(_kf.x[1]) + static_cast<float>(SP_KF_CABLE_LENGTH) * static_cast<float>(_kf.x[4]);
		_hover_pos[2] = static_cast<float>(_kf.x[2]) - static_cast<float>(SP_KF_CABLE_LENGTH);
	}

	/* hand the prediction at t + t_plan to the planner (stage T_PLAN / TS of the MPC's trajectory) */
	const int stage = static_cast<int>(lroundf(static_cast<float>(SP_PLAN_T_PLAN) / static_cast<float>(SP_MPC_TS)));
	_planner_in.seq = _planner_in.seq + 1U;
	_planner_in.t_start = t_now + static_cast<double>(SP_PLAN_T_PLAN);

	for (int i = 0; i < SP_PLAN_NXA; ++i) {
		_planner_in.xi0[i] = static_cast<float>(_mpc_out.traj[stage * SP_MPC_NXA + i]);
	}

	_planner_in.seq = _planner_in.seq + 1U;

	for (int i = 0; i < SP_MPC_NU; ++i) {
		_u_sent[i] = _mpc_out.u_cmd[i];
	}

	/* set point: q_d at the held heading, normalized thrust; never NaN */
	if (_param_enable.get() && mode.flag_control_offboard_enabled) {
		vehicle_attitude_setpoint_s sp{};
		const float u_cmd[3] = {static_cast<float>(_u_sent[0]), static_cast<float>(_u_sent[1]), static_cast<float>(_u_sent[2])};
		sp_ad_setpoint(_heading, &_thrust_map, u_cmd, sp.q_d, sp.thrust_body);
		sp.timestamp = hrt_absolute_time();
		_att_sp_pub.publish(sp);

		offboard_control_mode_s ocm{};
		ocm.attitude = true;
		ocm.timestamp = sp.timestamp;
		_offboard_pub.publish(ocm);

	} else {
		_heading = lpos.heading; /* the heading to hold once offboard control starts */
	}
}

int PayloadMpc::plannerMain(int argc, char *argv[])
{
	(void)argc;
	(void)argv;

	if (g_instance != nullptr) {
		g_instance->plannerLoop();
	}

	return 0;
}

void PayloadMpc::plannerLoop()
{
	while (!should_exit()) {
		px4_usleep(static_cast<useconds_t>(1e6f * static_cast<float>(SP_PLAN_PERIOD)));

		payload_waypoints_s wps;

		if (_param_wp_source.get() == 0 && _waypoints_sub.update(&wps) && wps.count > 0 && wps.count <= SP_PLAN_MAX_WP) {
			_planner_in.n_wp = wps.count;
			_planner_in.wp_t0 = 1e-6 * static_cast<double>(wps.t0);

			for (int k = 0; k < wps.count; ++k) {
				const float ned[3] = {wps.x[k], wps.y[k], wps.z[k]};
				sp_ad_ned_to_model(_heading, ned, &_planner_in.wp[4 * k + 1]);
				_planner_in.wp[4 * k] = wps.t[k];
			}
		}

		if (_planner_in.n_wp == 0) {
			continue;
		}

		/* copy the hand-in under its sequence counter (the controller writes it every 10 ms) */
		sp_plan_real xi0[SP_PLAN_NXA];
		sp_plan_real wp[SP_PLAN_MAX_WP * 4];
		double t_start = 0.0;
		unsigned s0 = 0U;

		for (int tries = 0; tries < 3; ++tries) {
			s0 = _planner_in.seq;
			t_start = _planner_in.t_start;

			for (int i = 0; i < SP_PLAN_NXA; ++i) {
				xi0[i] = static_cast<sp_plan_real>(_planner_in.xi0[i]);
			}

			if ((s0 & 1U) == 0U && s0 == _planner_in.seq) {
				break;
			}
		}

		for (int k = 0; k < _planner_in.n_wp; ++k) {
			wp[4 * k] = static_cast<sp_plan_real>(_planner_in.wp_t0 + static_cast<double>(_planner_in.wp[4 * k]) - t_start);
			wp[4 * k + 1] = static_cast<sp_plan_real>(_planner_in.wp[4 * k + 1]);
			wp[4 * k + 2] = static_cast<sp_plan_real>(_planner_in.wp[4 * k + 2]);
			wp[4 * k + 3] = static_cast<sp_plan_real>(_planner_in.wp[4 * k + 3]);
		}

		perf_begin(_plan_perf);
		_plan_status = sp_plan_solve(&g_plan_work, xi0, wp, _planner_in.n_wp, &g_plan_out);
		perf_end(_plan_perf);

		if (_plan_status == SP_PLAN_OPTIMAL || _plan_status == SP_PLAN_ITER_LIMIT) {
			sp_ad_plan *slot = sp_ad_plan_write_slot(&_plans);
			slot->t_start = t_start;
			slot->ts = static_cast<float>(SP_PLAN_TS);
			slot->n = SP_PLAN_N + 1;

			for (int i = 0; i <= SP_PLAN_N; ++i) {
				for (int j = 0; j < 3; ++j) {
					slot->payload[3 * i + j] = static_cast<float>(g_plan_out.payload[3 * i + j]);
					slot->u[3 * i + j] = static_cast<float>(g_plan_out.traj[i * SP_PLAN_NXA + 13 + j]);
				}
			}

			sp_ad_plan_commit(&_plans);
		}
	}
}

int PayloadMpc::task_spawn(int argc, char *argv[])
{
	(void)argc;
	(void)argv;
	PayloadMpc *instance = new PayloadMpc();

	if (instance == nullptr) {
		PX4_ERR("alloc failed");
		return PX4_ERROR;
	}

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

int PayloadMpc::print_status()
{
	PX4_INFO("configuration: m_l %.3f kg, l %.3f m; heading %.1f deg; mode %d (flags 0x%x)",
		 static_cast<double>(SP_KF_PAYLOAD_MASS), static_cast<double>(SP_KF_CABLE_LENGTH),
		 static_cast<double>(_heading * kRadDeg), _watchdog.mode, _watchdog.flags);
	PX4_INFO("filter status %d; MPC status %d, %d iterations, %d active rows; planner status %d, %d iterations",
		 _kf_status, _mpc_status, _mpc_out.iterations, _mpc_out.n_active, _plan_status, g_plan_out.iterations);
	PX4_INFO("hover thrust %.2f N (g = %.2f m/s^2)", static_cast<double>(sp_kf_x_hover[12]), static_cast<double>(kGravity));
	perf_print_counter(_kf_perf);
	perf_print_counter(_mpc_perf);
	perf_print_counter(_plan_perf);
	perf_print_counter(_fallback_perf);
	return 0;
}

int PayloadMpc::custom_command(int argc, char *argv[])
{
	(void)argc;
	(void)argv;
	return print_usage("unknown command");
}

int PayloadMpc::print_usage(const char *reason)
{
	if (reason != nullptr) {
		PX4_WARN("%s", reason);
	}

	PRINT_MODULE_DESCRIPTION("Payload-position control (generated filter, MPC and MPCC planner) in offboard attitude mode.");
	PRINT_MODULE_USAGE_NAME("payload_mpc", "controller");
	PRINT_MODULE_USAGE_COMMAND("start");
	PRINT_MODULE_USAGE_DEFAULT_COMMANDS();
	return 0;
}

extern "C" __EXPORT int payload_mpc_main(int argc, char *argv[])
{
	return ModuleBase::main(PayloadMpc::desc, argc, argv);
}
