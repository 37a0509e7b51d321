/**
 * @file PayloadMpc.cpp
 * Wiring only: topics <-> adapter <-> generated code, and the external-mode protocol.  See PayloadMpc.hpp.
 */
#include "PayloadMpc.hpp"

#include <math.h>
#include <string.h>

ModuleBase::Descriptor PayloadMpc::desc{task_spawn, custom_command, print_usage}; // NOLINT(cert-err58-cpp): PX4 builds without exceptions

namespace
{
/* the planner's workspace and output in static storage (66 KB float, 133 KB double: not on any stack, not in the object) */
sp_plan_workspace g_plan_work;
sp_plan_output g_plan_out;

/* The steady-state command that holds the payload still: hover, or, when the filter estimates a
 * disturbance (its last SP_MPC_ND states), the command balancing it (sp_mpc_command_target). */
static void hold_command(const sp_mpc_real x[SP_MPC_NX], sp_mpc_real u[SP_MPC_NU])
{
#if SP_MPC_ND > 0
	(void)sp_mpc_command_target(&x[SP_MPC_NXM], u); /* a non-finite d: u_hover (ERR_INPUT) */
#else
	(void)x;

	for (int i = 0; i < SP_MPC_NU; ++i) { u[i] = static_cast<sp_mpc_real>(sp_kf_u_hover[i]); }

#endif
}
PayloadMpc *g_instance = nullptr;

constexpr char kModeName[] = "Payload MPC";
constexpr float kRadDeg = 57.29578f;
constexpr hrt_abstime kRegisterRetry = 1_s;     ///< re-send the registration until Commander replies
constexpr hrt_abstime kSetpointConfigRetry = 200_ms;
constexpr hrt_abstime kPlannerSlice = 20_ms;
constexpr float kHorizon = static_cast<float>(SP_PLAN_N) * static_cast<float>(SP_PLAN_TS); ///< [s] the plan's horizon
constexpr float kWaypointMargin = 1.0f;
constexpr float kEngageRamp = 0.5f;             ///< [s] the reference moves from the payload to the plan's over this after engagement         ///< [s] waypoints this far outside the plan's horizon still matter (time weighting)    ///< the planner task sleeps in slices: `stop` waits at most this (plus a solve)

class Lock
{
public:
	explicit Lock(pthread_mutex_t &m) : _m(m) { pthread_mutex_lock(&_m); }
	~Lock() { pthread_mutex_unlock(&_m); }
	Lock(const Lock &) = delete;
	Lock &operator=(const Lock &) = delete;
private:
	pthread_mutex_t &_m;
};
} // namespace

PayloadMpc::PayloadMpc() :
	ModuleParams(nullptr),
	ScheduledWorkItem(MODULE_NAME, px4::wq_configurations::nav_and_controllers)
{
	pthread_mutex_init(&_lock, nullptr);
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
	pthread_mutex_destroy(&_lock);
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
	_planner_running.store(true);
	_planner_task = px4_task_spawn_cmd("payload_planner", SCHED_DEFAULT, SCHED_PRIORITY_DEFAULT - 10, PLANNER_STACK,
					   &PayloadMpc::plannerMain, nullptr);

	if (_planner_task < 0) {
		_planner_running.store(false);
		_local_pos_sub.unregisterCallback();
		g_instance = nullptr;
		return false;
	}

	return true;
}

/* ---------------------------------------------------------------- mode protocol */

void PayloadMpc::updateRegistration(hrt_abstime now)
{
	register_ext_component_reply_s reply;

	while (_reg_reply_sub.update(&reply)) {
		if (!_registered && reply.request_id == _reg_request_id && strncmp(reply.name, kModeName, sizeof(reply.name)) == 0) {
			if (reply.success) {
				_registered = true;
				_mode_id = reply.mode_id;
				_arming_check_id = reply.arming_check_id;
				PX4_INFO("registered as external mode %d", static_cast<int>(_mode_id));

			} else {
				PX4_WARN("mode registration refused");
			}
		}
	}

	if (!_registered && (_reg_request_time == 0 || now - _reg_request_time >= kRegisterRetry)) {
		register_ext_component_request_s req{};
		_reg_request_id = (static_cast<uint64_t>(now) << 16) ^ 0x5041594cULL; /* any value Commander echoes back */
		req.request_id = _reg_request_id;
		strncpy(req.name, kModeName, sizeof(req.name) - 1);
		req.px4_ros2_api_version = register_ext_component_request_s::LATEST_PX4_ROS2_API_VERSION;
		req.register_arming_check = true;
		req.register_mode = true;
		req.timestamp = hrt_absolute_time();
		_reg_request_pub.publish(req);
		_reg_request_time = now;
	}
}

void PayloadMpc::replyToArmingCheck(bool healthy)
{
	arming_check_request_s request;

	if (!_registered || !_arming_request_sub.update(&request)) {
		return;
	}

	arming_check_reply_s reply{};
	reply.request_id = request.request_id;
	reply.registration_id = static_cast<uint8_t>(_arming_check_id);
	reply.health_component_index = arming_check_reply_s::HEALTH_COMPONENT_INDEX_NONE;
	reply.can_arm_and_run = healthy;
	reply.num_events = 0;
	reply.mode_req_angular_velocity = true;
	reply.mode_req_attitude = true;
	reply.mode_req_local_alt = true;
	reply.mode_req_local_position = true;
	/* the mode flies the payload in the air; take off in Takeoff or Position mode, then switch */
	reply.mode_req_prevent_arming = true;
	reply.timestamp = hrt_absolute_time();
	_arming_reply_pub.publish(reply);
}

void PayloadMpc::updateEngagement(const vehicle_status_s &status, hrt_abstime now)
{
	const bool active = _registered && status.nav_state == static_cast<uint8_t>(_mode_id)
			    && status.arming_state == vehicle_status_s::ARMING_STATE_ARMED && _kf_running;

	if (active && !_engaged) {
		/* engage: hold the heading flown now, start from the command flown now (bumpless), hover
		 * over the payload until the planner's first plan from here arrives */
		vehicle_attitude_s att{};
		_attitude_sub.copy(&att);
		float yaw = 0.f;
		_psi_h = sp_ad_quat_heading(att.q, &yaw) ? yaw : _psi_f;
		sp_mpc_init(&_mpc_mem);
		sp_ad_watchdog_init(&_watchdog, 0U);
		sp_mpc_real y[SP_MPC_NYT];
		sp_mpc_tracked_output(_kf.x, _u_sent, y);

		for (int j = 0; j < 3; ++j) {
			_hover_pos[j] = static_cast<float>(y[j]);
			_engage_pos[j] = _hover_pos[j];
		}

		_engage_t = 1e-6 * static_cast<double>(now);

		{
			Lock lock(_lock);
			sp_ad_plan_clear(&_plans);
			_planner_in.valid = false;
		}

		_sp_config_acked = false;
		_sp_config_time = 0;
		_engaged = true;
		_first_plan = true;
		_next_plan_t = 1e-6 * static_cast<double>(now);

	} else if (!active && _engaged) {
		_engaged = false; /* the user or a failsafe switched away: stop publishing at once */
		_mpc_status = -1;
		Lock lock(_lock);
		_planner_in.valid = false;
	}

	if (_engaged) {
		setpoint_config_reply_s reply;

		while (_sp_config_reply_sub.update(&reply)) {
			if (reply.source_id == static_cast<uint8_t>(_mode_id) && reply.type == setpoint_config_s::TYPE_ATTITUDE
			    && reply.result == setpoint_config_reply_s::RESULT_SUCCESS) {
				_sp_config_acked = true;
			}
		}

		if (!_sp_config_acked && (_sp_config_time == 0 || now - _sp_config_time >= kSetpointConfigRetry)) {
			setpoint_config_s cfg{};
			cfg.type = setpoint_config_s::TYPE_ATTITUDE;
			cfg.source_id = static_cast<uint8_t>(_mode_id);
			cfg.should_apply = true;
			cfg.timeout_ms = SETPOINT_TIMEOUT_MS;
			cfg.timestamp = hrt_absolute_time();
			_sp_config_pub.publish(cfg);
			_sp_config_time = now;
		}
	}
}

/* ---------------------------------------------------------------- estimator resets */

void PayloadMpc::handleResets(const vehicle_local_position_s &lpos)
{
	if (!_reset_counters_set) {
		_xy_reset_counter = lpos.xy_reset_counter;
		_z_reset_counter = lpos.z_reset_counter;
		_heading_reset_counter = lpos.heading_reset_counter;
		_reset_counters_set = true;
		return;
	}

	float d_ned[3] = {0.f, 0.f, 0.f};
	bool moved = false;

	if (lpos.xy_reset_counter != _xy_reset_counter) {
		d_ned[0] = lpos.delta_xy[0];
		d_ned[1] = lpos.delta_xy[1];
		_xy_reset_counter = lpos.xy_reset_counter;
		moved = true;
	}

	if (lpos.z_reset_counter != _z_reset_counter) {
		d_ned[2] = lpos.delta_z;
		_z_reset_counter = lpos.z_reset_counter;
		moved = true;
	}

	if (lpos.heading_reset_counter != _heading_reset_counter) {
		/* the estimate of the heading jumped, the vehicle did not turn: hold the same physical heading */
		_psi_h = sp_ad_wrap_pi(_psi_h + lpos.delta_heading);
		_heading_reset_counter = lpos.heading_reset_counter;
		++_resets_handled;
	}

	if (!moved || !isfinite(d_ned[0]) || !isfinite(d_ned[1]) || !isfinite(d_ned[2])) {
		return;
	}

	float d[3];
	sp_ad_ned_to_model(_psi_f, d_ned, d);
	const sp_kf_real dk[3] = {d[0], d[1], d[2]};
	sp_kf_translate(&_kf, dk);

	for (int j = 0; j < 3; ++j) { _hover_pos[j] += d[j]; }

	Lock lock(_lock);
	sp_ad_plan_shift(&_plans, d);
	++_planner_in.frame_epoch;   /* a plan being computed now is in the old frame: dropped */
	_planner_in.reset_time = lpos.timestamp;

	for (int j = 0; j < 3; ++j) {
		_planner_in.wp_shift_ned[j] += d_ned[j];
		_planner_in.reset_d_ned[j] = d_ned[j];
	}

	++_resets_handled;
}

/* ---------------------------------------------------------------- control step */

void PayloadMpc::updateThrustMap(bool flying)
{
	hover_thrust_estimate_s hte{};
	const bool have_hte = _hover_thrust_sub.copy(&hte);
	/* as mc_pos_control: the estimate only while flying and valid, MPC_THR_MIN only in the air */
	const float hover = sp_ad_hover_throttle(_param_hover_throttle.get(), have_hte && hte.valid && flying,
			    hte.hover_thrust, _param_mpc_thr_hover.get());
	_thrust_map.hover_thrust_n = static_cast<float>(SP_KF_HOVER_THRUST);
	_thrust_map.hover_throttle = hover;
	_thrust_map.throttle_min = flying ? _param_mpc_thr_min.get() : 0.f;
	_thrust_map.throttle_max = _param_mpc_thr_max.get();
}

void PayloadMpc::Run()
{
	if (should_exit()) {
		_local_pos_sub.unregisterCallback();

		if (_registered) {
			unregister_ext_component_s unreg{};
			strncpy(unreg.name, kModeName, sizeof(unreg.name) - 1);
			unreg.arming_check_id = _arming_check_id;
			unreg.mode_id = _mode_id;
			unreg.mode_executor_id = -1;
			unreg.timestamp = hrt_absolute_time();
			_unregister_pub.publish(unreg);
			_registered = false;
		}

		if (_planner_running.load()) {
			ScheduleDelayed(kPlannerSlice); /* the planner task still runs: free nothing yet */
			return;
		}

		g_instance = nullptr;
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

	const hrt_abstime now = hrt_absolute_time();
	vehicle_attitude_s att{};
	_attitude_sub.copy(&att);
	vehicle_status_s status{};
	_status_sub.copy(&status);
	vehicle_land_detected_s land{};
	const bool have_land = _land_detected_sub.copy(&land);
	const bool flying = status.arming_state == vehicle_status_s::ARMING_STATE_ARMED && !(have_land && land.landed);

	updateRegistration(now);

	if (!_frame_set && isfinite(lpos.heading)) {
		Lock lock(_lock);
		_psi_f = lpos.heading;
		_psi_h = lpos.heading;
		_frame_set = true;
	}

	if (!_frame_set) {
		return;
	}

	handleResets(lpos);
	updateThrustMap(flying);

	/* measurements in the model frame */
	const float pos_ned[3] = {lpos.x, lpos.y, lpos.z};
	float pos[3];
	float tilt[2] = {0.f, 0.f};
	sp_ad_ned_to_model(_psi_f, pos_ned, pos);
	_att_ok = sp_ad_thrust_tilt(_psi_f, att.q, &tilt[0], &tilt[1]) != 0;
	const sp_kf_real y[SP_KF_NY] = {pos[0], pos[1], pos[2], tilt[0], tilt[1]};
	const bool pos_ok = lpos.xy_valid && lpos.z_valid && isfinite(pos[0]) && isfinite(pos[1]) && isfinite(pos[2]);
	const unsigned mask = (pos_ok ? static_cast<unsigned>(SP_KF_MEAS_POSITION) : 0U)
			      | (_att_ok ? static_cast<unsigned>(SP_KF_MEAS_ATTITUDE) : 0U);
	const hrt_abstime sample = lpos.timestamp_sample;
	const float dt = (_last_sample > 0 && sample > _last_sample) ? 1e-6f * static_cast<float>(sample - _last_sample) : 0.01f;
	_last_sample = sample;

	/* the command flown: ours while engaged, else what the controller in charge asks for */
	if (!_engaged) {
		vehicle_attitude_setpoint_s other{};
		float u_other[3];

		if (_att_sp_sub.copy(&other) && sp_ad_command_of_setpoint(_psi_f, &_thrust_map, other.q_d, other.thrust_body, u_other)) {
			for (int i = 0; i < SP_MPC_NU; ++i) { _u_sent[i] = static_cast<sp_mpc_real>(u_other[i]); }

		} else {
			for (int i = 0; i < SP_MPC_NU; ++i) { _u_sent[i] = static_cast<sp_mpc_real>(sp_kf_u_hover[i]); }
		}
	}

	/* the filter runs in the air; on the ground (cable slack, model invalid) it waits at the measured position */
	perf_begin(_kf_perf);

	if (!flying || !pos_ok) {
		if (!flying && pos_ok) {
			sp_kf_real x0[SP_KF_NX];

			for (int i = 0; i < SP_KF_NX; ++i) { x0[i] = sp_kf_x_hover[i]; }

			x0[SP_KF_IX_X] = pos[0];
			x0[SP_KF_IX_Y] = pos[1];
			x0[SP_KF_IX_Z] = pos[2];
			sp_kf_init(&_kf, x0);
			_kf_running = false;
		}
	}

	if (flying) {
		sp_kf_real u_applied[SP_KF_NU];

		for (int i = 0; i < SP_KF_NU; ++i) { u_applied[i] = static_cast<sp_kf_real>(_u_sent[i]); }

		_kf_status = sp_kf_step(&_kf, &_kf_work, static_cast<sp_kf_real>(dt), u_applied, y, mask);
		_kf_running = _kf_running || pos_ok;
	}

	perf_end(_kf_perf);
	checkGuard();

	updateEngagement(status, now);

	/* watchdog: ages and solver health (estimator resets are moved into the frame, not faults) */
	const sp_ad_watchdog_cfg wd_cfg{_param_pos_timeout.get(), _param_att_timeout.get(), 5, _param_hold_time.get(), 1.0f};
	const int solver_ok = _mpc_status < SP_MPC_ERR_NULL; /* suboptimal statuses still give a clipped, usable command */
	const float pos_age = now >= lpos.timestamp_sample ? 1e-6f * static_cast<float>(now - lpos.timestamp_sample) : 0.f;
	const float att_age = now >= att.timestamp_sample ? 1e-6f * static_cast<float>(now - att.timestamp_sample) : 0.f;
	const int wd = sp_ad_watchdog_update(&_watchdog, &wd_cfg, now, pos_ok ? pos_age : INFINITY, _att_ok ? att_age : INFINITY,
					     solver_ok, 0U);
	replyToArmingCheck(_configured && _param_enable.get() && _watchdog.mode != SP_AD_HOVER);

	if (_engaged) {
		/* reference: the current plan, or hover over the payload's last position */
		const double t_now = 1e-6 * static_cast<double>(now);
		bool have_plan = false;
		{
			Lock lock(_lock);
			have_plan = _param_wp_source.get() == 0 && sp_ad_plan_reference(&_plans, t_now, SP_MPC_TS, SP_MPC_N, _ref_f) != 0;
		}

		sp_ad_reference_ramp(_ref_f, SP_MPC_N, _engage_pos, SP_MPC_TS, static_cast<float>(t_now - _engage_t), kEngageRamp);

		for (int i = 0; i < SP_MPC_N * SP_MPC_NYT; ++i) {
			_ref[i] = static_cast<sp_mpc_real>(_ref_f[i]); /* the adapter is float32; the MPC may be double */
		}

		sp_mpc_real x[SP_MPC_NX];

		for (int i = 0; i < SP_MPC_NX; ++i) { x[i] = static_cast<sp_mpc_real>(_kf.x[i]); }

		if (wd == SP_AD_HOVER || !have_plan) {
			perf_count(_fallback_perf);
			sp_mpc_real u_hold[SP_MPC_NU];
			hold_command(x, u_hold);

			for (int k = 0; k < SP_MPC_N; ++k) {
				for (int j = 0; j < 3; ++j) {
					_ref[k * SP_MPC_NYT + j] = _hover_pos[j];
					_ref[k * SP_MPC_NYT + 3 + j] = u_hold[j];
				}
			}
		}

		perf_begin(_mpc_perf);
		_mpc_status = sp_mpc_solve(&_mpc_mem, &_mpc_work, x, _u_sent, _ref, &_mpc_out);
		perf_end(_mpc_perf);

		if (wd == SP_AD_NORMAL) { /* the payload position a fallback would hold (linearized, as the MPC sees it) */
			sp_mpc_real yo[SP_MPC_NYT];
			sp_mpc_tracked_output(x, _u_sent, yo);

			for (int j = 0; j < 3; ++j) { _hover_pos[j] = static_cast<float>(yo[j]); }
		}

		/* ask for a plan every period from engagement: the first from the state now, the next ones from
		 * the MPC's prediction at t + t_plan (stage T_PLAN / TS of its trajectory), where they start */
		if (t_now >= _next_plan_t - 1e-6) {
			const int stage = static_cast<int>(lroundf(static_cast<float>(SP_PLAN_T_PLAN) / static_cast<float>(SP_MPC_TS)));
			Lock lock(_lock);
			_planner_in.valid = true;
			_planner_in.wp_from_topic = _param_wp_source.get() == 0;
			++_planner_in.request;

			if (_first_plan) {
				_planner_in.t_start = t_now;

				/* [x; d; u]: the filter's state (d last when it estimates a disturbance), the command */
				for (int i = 0; i < SP_MPC_NX; ++i) { _planner_in.xi0[i] = static_cast<float>(x[i]); }

				for (int i = 0; i < SP_MPC_NU; ++i) { _planner_in.xi0[SP_PLAN_NX + i] = static_cast<float>(_u_sent[i]); }

			} else {
				_planner_in.t_start = t_now + static_cast<double>(SP_PLAN_T_PLAN);

				/* the MPC's predicted [x; u] at the stage, with the disturbance estimated now (constant) */
				for (int i = 0; i < SP_MPC_NXM; ++i) {
					_planner_in.xi0[i] = static_cast<float>(_mpc_out.traj[stage * SP_MPC_NXA + i]);
				}

				for (int i = SP_MPC_NXM; i < SP_MPC_NX; ++i) { _planner_in.xi0[i] = static_cast<float>(x[i]); }

				for (int i = 0; i < SP_MPC_NU; ++i) {
					_planner_in.xi0[SP_PLAN_NX + i] = static_cast<float>(_mpc_out.traj[stage * SP_MPC_NXA + SP_MPC_NXM + i]);
				}
			}

			_first_plan = false;
			_next_plan_t += static_cast<double>(SP_PLAN_PERIOD);
		}

		for (int i = 0; i < SP_MPC_NU; ++i) { _u_sent[i] = _mpc_out.u_cmd[i]; }

		/* set point: thrust direction from the model, heading psi_h, normalized thrust; never NaN */
		vehicle_attitude_setpoint_s sp{};
		const float u_cmd[3] = {static_cast<float>(_u_sent[0]), static_cast<float>(_u_sent[1]), static_cast<float>(_u_sent[2])};
		sp_ad_setpoint_frame(_psi_f, _psi_h, &_thrust_map, u_cmd, sp.q_d, sp.thrust_body);
		sp.yaw_sp_move_rate = 0.f;
		sp.timestamp = hrt_absolute_time();
		_att_sp_pub.publish(sp);
	}

	publishStatus(now);
}

void PayloadMpc::checkGuard()
{
	sp_kf_guard(&_kf, &_guard);
	const bool mismatch = _guard.mismatch != 0U;

	if (mismatch && !_guard_reported) {
		/* EVENT
		 * @description
		 * The filter's innovations or its disturbance estimate do not fit the payload configuration the code
		 * was generated for (mass, cable length): identify the payload and regenerate.
		 */
		events::send(events::ID("payload_mpc_config_mismatch"), events::Log::Warning,
			     "Payload configuration does not match");
		PX4_WARN("payload configuration does not match (NIS window %.2f, bound %.2f; mass error %.2f)",
			 static_cast<double>(_guard.nis_ratio), static_cast<double>(_guard.nis_bound),
			 static_cast<double>(_guard.mass_error));
	}

	_guard_reported = mismatch;
}

void PayloadMpc::publishStatus(hrt_abstime now)
{
	payload_mpc_status_s st{};
	st.engaged = _engaged;
	st.mode_id = _registered ? _mode_id : static_cast<int8_t>(-1);
	st.fallback = static_cast<uint8_t>(_watchdog.mode);
	st.fault_flags = static_cast<uint8_t>(_watchdog.flags);
	st.kf_status = static_cast<int8_t>(_kf_status);
	st.mpc_status = static_cast<int8_t>(_engaged ? _mpc_status : -1);
	st.mpc_iterations = static_cast<uint16_t>(_engaged ? _mpc_out.iterations : 0);
	{
		Lock lock(_lock);
		st.plan_status = static_cast<int8_t>(_plan_status);
		st.plan_iterations = static_cast<uint16_t>(_plan_iterations);
		st.plans_committed = _plans_committed;
		st.plans_discarded = _plans_discarded;
	}
	st.resets_handled = _resets_handled;
	const float ref_m[3] = {static_cast<float>(_ref[0]), static_cast<float>(_ref[1]), static_cast<float>(_ref[2])};
	sp_ad_model_to_ned(_psi_f, ref_m, st.payload_ref);
	sp_mpc_real x[SP_MPC_NX];

	for (int i = 0; i < SP_MPC_NX; ++i) { x[i] = static_cast<sp_mpc_real>(_kf.x[i]); }

	sp_mpc_real yo[SP_MPC_NYT];
	sp_mpc_tracked_output(x, _u_sent, yo);
	const float est_m[3] = {static_cast<float>(yo[0]), static_cast<float>(yo[1]), static_cast<float>(yo[2])};
	sp_ad_model_to_ned(_psi_f, est_m, st.payload_est);
	st.heading_hold = _psi_h;
	st.swing_est[0] = static_cast<float>(_kf.x[SP_KF_IX_THETA_L]);
	st.swing_est[1] = static_cast<float>(_kf.x[SP_KF_IX_PHI_L]);
	st.swing_est[2] = static_cast<float>(_kf.x[SP_KF_IX_DTHETA_L]);
	st.swing_est[3] = static_cast<float>(_kf.x[SP_KF_IX_DPHI_L]);
	st.guard_mismatch = static_cast<uint8_t>(_guard.mismatch != 0U);
	st.guard_evidence = static_cast<uint8_t>(_guard.evidence);
	st.guard_fired = static_cast<uint16_t>(_guard.fired);
	st.guard_nis_ratio = static_cast<float>(_guard.nis_ratio);
	st.guard_mass_error = static_cast<float>(_guard.mass_error);
	st.timestamp = now;
	_status_pub.publish(st);
}

/* ---------------------------------------------------------------- planner task */

int PayloadMpc::plannerMain(int argc, char *argv[])
{
	(void)argc;
	(void)argv;
	PayloadMpc *self = g_instance;

	if (self != nullptr) {
		self->plannerLoop();
		self->_planner_running.store(false); /* last access to the object from this task */
	}

	return 0;
}

void PayloadMpc::plannerLoop()
{
	uint32_t served = 0;

	while (!should_exit()) {
		bool pending = false;
		{
			Lock lock(_lock);
			pending = _planner_in.valid && _planner_in.request != served;
			served = _planner_in.request;
		}

		if (!pending) {
			px4_usleep(static_cast<useconds_t>(kPlannerSlice)); /* `stop` waits at most a slice (plus a solve) */
			continue;
		}

		plannerSolve();
	}
}

void PayloadMpc::plannerSolve()
{
	double t_start = 0.0;
	uint32_t epoch = 0;
	float psi_f = 0.f;
	bool wp_from_topic = false;
	hrt_abstime reset_time = 0;
	float reset_d[3] = {0.f, 0.f, 0.f};
	{
		Lock lock(_lock);

		for (int k = 0; k < _n_wp; ++k) { /* estimator resets since the stored waypoints arrived */
			for (int j = 0; j < 3; ++j) { _wp_ned[4 * k + 1 + j] += _planner_in.wp_shift_ned[j]; }
		}

		for (int j = 0; j < 3; ++j) {
			_planner_in.wp_shift_ned[j] = 0.f;
			reset_d[j] = _planner_in.reset_d_ned[j];
		}

		reset_time = _planner_in.reset_time;

		if (!_planner_in.valid) {
			return;
		}

		t_start = _planner_in.t_start;
		epoch = _planner_in.frame_epoch;
		psi_f = _psi_f;
		wp_from_topic = _planner_in.wp_from_topic;

		for (int i = 0; i < SP_PLAN_NXA; ++i) { _plan_xi0[i] = static_cast<sp_plan_real>(_planner_in.xi0[i]); }
	}

	if (wp_from_topic && _waypoints_sub.update(&_wps) && _wps.count > 0 && _wps.count <= SP_PLAN_MAX_WP) {
		/* waypoints are in the local frame of their timestamp: one sent before the latest estimator
		 * reset moves with it (a sender using the vehicle's local position sends in the new frame after) */
		const bool before_reset = reset_time != 0 && _wps.timestamp < reset_time;
		_n_wp = _wps.count;
		_wp_t0 = 1e-6 * static_cast<double>(_wps.t0);

		for (int k = 0; k < _n_wp; ++k) {
			_wp_ned[4 * k] = _wps.t[k];
			_wp_ned[4 * k + 1] = _wps.x[k] + (before_reset ? reset_d[0] : 0.f);
			_wp_ned[4 * k + 2] = _wps.y[k] + (before_reset ? reset_d[1] : 0.f);
			_wp_ned[4 * k + 3] = _wps.z[k] + (before_reset ? reset_d[2] : 0.f);
		}
	}

	if (_n_wp == 0) {
		return;
	}

	/* the waypoints that matter for [t_start, t_start + horizon], as the simulation hands them over */
	for (int k = 0; k < _n_wp; ++k) {
		_wp_rel[k] = static_cast<float>(_wp_t0 + static_cast<double>(_wp_ned[4 * k]) - t_start);
	}

	int first = 0;
	const int n_sel = sp_ad_waypoint_window(_wp_rel, _n_wp, kHorizon, kWaypointMargin, SP_PLAN_MAX_WP, &first);

	if (n_sel == 0) {
		return;
	}

	for (int k = 0; k < n_sel; ++k) {
		float m[3];
		sp_ad_ned_to_model(psi_f, &_wp_ned[4 * (first + k) + 1], m);
		_plan_wp[SP_PLAN_WP_STRIDE * k] = static_cast<sp_plan_real>(_wp_rel[first + k]);

		for (int j = 0; j < 3; ++j) { _plan_wp[SP_PLAN_WP_STRIDE * k + 1 + j] = static_cast<sp_plan_real>(m[j]); }
	}

	perf_begin(_plan_perf);
	const int status = sp_plan_solve(&g_plan_work, _plan_xi0, _plan_wp, n_sel, &g_plan_out);
	perf_end(_plan_perf);

	const bool usable = status == SP_PLAN_OPTIMAL || status == SP_PLAN_ITER_LIMIT;
	sp_ad_plan *slot = nullptr;
	{
		Lock lock(_lock);
		_plan_status = status;
		_plan_iterations = g_plan_out.iterations;
		slot = usable ? sp_ad_plan_write_slot(&_plans) : nullptr;
	}

	if (!usable) {
		return;
	}

	if (slot != nullptr) { /* the reader reads this slot only after the commit */
		slot->t_start = t_start;
		slot->ts = static_cast<float>(SP_PLAN_TS);
		slot->n = SP_PLAN_N + 1;
		slot->hold_t = HUGE_VAL;

		/* once the last waypoint within the horizon is reached, hold it (the plan beyond is free of
		 * waypoints), as the simulation's loop does */
		for (int k = n_sel - 1; k >= 0; --k) {
			if (static_cast<float>(_plan_wp[SP_PLAN_WP_STRIDE * k]) <= kHorizon) {
				slot->hold_t = t_start + static_cast<double>(_plan_wp[SP_PLAN_WP_STRIDE * k]);

				sp_mpc_real xs[SP_MPC_NX], u_hold[SP_MPC_NU]; /* the disturbance the plan started from */

				for (int i = 0; i < SP_MPC_NX; ++i) { xs[i] = static_cast<sp_mpc_real>(_plan_xi0[i]); }

				hold_command(xs, u_hold);

				for (int j = 0; j < 3; ++j) {
					slot->hold[j] = static_cast<float>(_plan_wp[SP_PLAN_WP_STRIDE * k + 1 + j]);
					slot->hold[3 + j] = static_cast<float>(u_hold[j]);
				}

				break;
			}
		}

		for (int i = 0; i <= SP_PLAN_N; ++i) {
			for (int j = 0; j < 3; ++j) {
				slot->payload[3 * i + j] = static_cast<float>(g_plan_out.payload[3 * i + j]);
				slot->u[3 * i + j] = static_cast<float>(g_plan_out.traj[i * SP_PLAN_NXA + SP_PLAN_NX + j]);
			}
		}
	}

	Lock lock(_lock);

	if (slot == nullptr || epoch != _planner_in.frame_epoch || !_planner_in.valid) {
		++_plans_discarded; /* the plan before the newest still in force, computed across an estimator reset, or the mode was left */
		return;
	}

	sp_ad_plan_commit(&_plans);
	++_plans_committed;
}

/* ---------------------------------------------------------------- ModuleBase */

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

void PayloadMpc::request_stop()
{
	ModuleBase::request_stop();
	ScheduleNow();
}

int PayloadMpc::print_status()
{
	PX4_INFO("configuration: m_l %.3f kg, l %.3f m, hover thrust %.2f N (g = %.2f m/s^2)",
		 static_cast<double>(SP_KF_PAYLOAD_MASS), static_cast<double>(SP_KF_CABLE_LENGTH),
		 static_cast<double>(SP_KF_HOVER_THRUST), static_cast<double>(SP_KF_GRAVITY));
	PX4_INFO("mode: %s (nav_state %d), %s; frame %.1f deg, heading %.1f deg; fallback %d (flags 0x%x)",
		 _registered ? "registered" : "not registered", static_cast<int>(_mode_id), _engaged ? "engaged" : "idle",
		 static_cast<double>(_psi_f * kRadDeg), static_cast<double>(_psi_h * kRadDeg), _watchdog.mode, _watchdog.flags);
	int plan_status = 0, plan_iterations = 0;
	{
		Lock lock(_lock); /* written by the planner task */
		plan_status = _plan_status;
		plan_iterations = _plan_iterations;
	}
	PX4_INFO("filter status %d; MPC status %d, %d iterations, %d active rows; planner status %d, %d iterations",
		 _kf_status, _mpc_status, _mpc_out.iterations, _mpc_out.n_active, plan_status, plan_iterations);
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

	PRINT_MODULE_DESCRIPTION("Payload-position control (generated filter, MPC and MPCC planner) as the external mode \"Payload MPC\".");
	PRINT_MODULE_USAGE_NAME("payload_mpc", "controller");
	PRINT_MODULE_USAGE_COMMAND("start");
	PRINT_MODULE_USAGE_DEFAULT_COMMANDS();
	return 0;
}

extern "C" __EXPORT int payload_mpc_main(int argc, char *argv[])
{
	return ModuleBase::main(PayloadMpc::desc, argc, argv);
}
