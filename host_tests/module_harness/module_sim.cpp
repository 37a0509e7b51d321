/**
 * @file module_sim.cpp
 * The flight harness of the PX4 module: see module_sim.h.  The Commander stand-in below keeps the
 * part of Commander's external-mode management the module meets, written from PX4's sources
 * (read through the project's search tools; see /docs/firmware.md for the commits):
 * - registration (src/modules/commander/ModeManagement.cpp): a register_ext_component_request with
 *   register_mode and register_arming_check gets a reply echoing request_id and name, success, the
 *   mode's nav_state (EXTERNAL1 + slot) as mode_id and an arming-check id.  Requests while armed are
 *   accepted as with COM_MODE_ARM_CHK = 1 (PX4's default 0 refuses them: the in-flight stop/start
 *   test needs the parameter on a real vehicle too).
 * - arming checks (HealthAndArmingChecks/checks/externalChecks.cpp): an arming_check_request every
 *   300 ms; a reply counts within 50 ms with the same request_id; more than 3 missed requests make
 *   the mode unresponsive.
 * - set point configuration (setpoint_config -> setpoint_config_reply): the type and timeout_ms the
 *   mode asks for; with an attitude type the position controller stops publishing set points.
 * - failsafe (failsafe.cpp checkModeFallback): while the mode is selected and it cannot run
 *   (can_arm_and_run false, unresponsive, no vehicle_attitude_setpoint for timeout_ms, unregistered)
 *   nav_state falls back.  PX4 falls back to RTL; the stand-in holds position (AUTO_LOITER), which
 *   keeps the tests' flights short; the harness's position controller then flies.
 */
#include "module_sim.h"

#include <drivers/drv_hrt.h>
#include <parameters/param.h>
#include <px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp>
#include <sim/px4_standin_sim.h>
#include <uORB/Publication.hpp>
#include <uORB/Subscription.hpp>
#include <uORB/topics/arming_check_reply.h>
#include <uORB/topics/arming_check_request.h>
#include <uORB/topics/hover_thrust_estimate.h>
#include <uORB/topics/payload_mpc_status.h>
#include <uORB/topics/payload_waypoints.h>
#include <uORB/topics/register_ext_component_reply.h>
#include <uORB/topics/register_ext_component_request.h>
#include <uORB/topics/setpoint_config.h>
#include <uORB/topics/setpoint_config_reply.h>
#include <uORB/topics/unregister_ext_component.h>
#include <uORB/topics/vehicle_attitude.h>
#include <uORB/topics/vehicle_attitude_setpoint.h>
#include <uORB/topics/vehicle_land_detected.h>
#include <uORB/topics/vehicle_local_position.h>
#include <uORB/topics/vehicle_status.h>

#include <string.h>

using namespace time_literals;

extern "C" int payload_mpc_main(int argc, char *argv[]);

namespace
{

class CommanderStandin : public px4::ScheduledWorkItem
{
public:
	explicit CommanderStandin(uint8_t nav_state) : ScheduledWorkItem("commander_standin", px4::wq_configurations::hp_default)
	{
		_nav_state = nav_state;
		_user_nav_state = nav_state;
	}

	~CommanderStandin() override { ScheduleClear(); }

	void start() { ScheduleOnInterval(10_ms); }

	int requestNavState(uint8_t nav_state)
	{
		if (nav_state >= vehicle_status_s::NAVIGATION_STATE_EXTERNAL1 && nav_state <= vehicle_status_s::NAVIGATION_STATE_EXTERNAL8) {
			if (!_registered || nav_state != _mode_id || !canRun()) {
				return 1; /* not a registered mode that can run: denied, as Commander's mode requirements */
			}
		}

		_user_nav_state = nav_state;
		_nav_state = nav_state;
		publishStatus();
		return 0;
	}

	void state(msim_commander *c) const
	{
		c->nav_state = _nav_state;
		c->arming_state = vehicle_status_s::ARMING_STATE_ARMED;
		c->mode_id = _registered ? _mode_id : -1;
		c->setpoint_type = _sp_type;
		c->setpoint_timeout_ms = _sp_timeout_ms;
		c->mode_can_run = _can_run;
		c->mode_unresponsive = _missed > kMaxMissed;
		c->registrations = _registrations;
		c->unregistrations = _unregistrations;
		c->arming_requests = _arming_requests;
		c->arming_replies = _arming_replies;
		c->failsafes = _failsafes;
		c->last_failsafe_reason = _failsafe_reason;
	}

private:
	static constexpr hrt_abstime kArmingCheckInterval = 300_ms;  // externalChecks.hpp UPDATE_INTERVAL
	static constexpr hrt_abstime kReplyTimeout = 50_ms;          // REQUEST_TIMEOUT
	static constexpr int kMaxMissed = 3;

	bool canRun() const { return _can_run && _missed <= kMaxMissed; }

	void failsafe(int reason)
	{
		_nav_state = vehicle_status_s::NAVIGATION_STATE_AUTO_LOITER;
		++_failsafes;
		_failsafe_reason = reason;
	}

	void publishStatus()
	{
		vehicle_status_s st{};
		st.arming_state = vehicle_status_s::ARMING_STATE_ARMED;
		st.nav_state = _nav_state;
		st.nav_state_user_intention = _user_nav_state;
		st.timestamp = hrt_absolute_time();
		_status_pub.publish(st);
	}

	void Run() override
	{
		const hrt_abstime now = hrt_absolute_time();
		register_ext_component_request_s req;

		while (_reg_request_sub.update(&req)) {
			register_ext_component_reply_s reply{};
			reply.request_id = req.request_id;
			memcpy(reply.name, req.name, sizeof(reply.name));
			reply.px4_ros2_api_version = register_ext_component_request_s::LATEST_PX4_ROS2_API_VERSION;
			reply.success = req.register_mode && req.register_arming_check && !_registered;
			reply.mode_id = reply.success ? static_cast<int8_t>(vehicle_status_s::NAVIGATION_STATE_EXTERNAL1) : -1;
			reply.arming_check_id = reply.success ? 0 : -1;
			reply.mode_executor_id = -1;

			if (reply.success) {
				_registered = true;
				_mode_id = static_cast<uint8_t>(reply.mode_id);
				_missed = 0;
				_can_run = false;
				_sp_type = setpoint_config_s::TYPE_TRAJECTORY; // Mode::kDefaultSetpointType
				_sp_timeout_ms = 0;
				++_registrations;
			}

			reply.timestamp = hrt_absolute_time();
			_reg_reply_pub.publish(reply);
		}

		unregister_ext_component_s unreg;

		while (_unregister_sub.update(&unreg)) {
			if (_registered && unreg.mode_id == static_cast<int8_t>(_mode_id)) {
				_registered = false;
				++_unregistrations;

				if (_nav_state == _mode_id) {
					failsafe(4);
				}
			}
		}

		setpoint_config_s cfg;

		while (_sp_config_sub.update(&cfg)) {
			setpoint_config_reply_s r{};
			r.type = cfg.type;
			r.source_id = cfg.source_id;
			r.result = (_registered && cfg.source_id == _mode_id) ? setpoint_config_reply_s::RESULT_SUCCESS
				   : setpoint_config_reply_s::RESULT_FAILURE_OTHER;

			if (r.result == setpoint_config_reply_s::RESULT_SUCCESS && cfg.should_apply) {
				_sp_type = cfg.type;
				_sp_timeout_ms = cfg.timeout_ms;
			}

			r.timestamp = hrt_absolute_time();
			_sp_config_reply_pub.publish(r);
		}

		/* arming checks: collect the reply to the open request, send the next one */
		arming_check_reply_s ar;

		while (_arming_reply_sub.update(&ar)) {
			if (_request_open && ar.request_id == _request_id && ar.registration_id == 0 && now - _request_time <= kReplyTimeout) {
				_request_open = false;
				_missed = 0;
				_can_run = ar.can_arm_and_run;
				++_arming_replies;
			}
		}

		if (_registered && (_request_time == 0 || now - _request_time >= kArmingCheckInterval)) {
			if (_request_open) {
				++_missed;
			}

			arming_check_request_s rq{};
			rq.request_id = ++_request_id;
			rq.valid_registrations_mask = 1U;
			rq.timestamp = now;
			_arming_request_pub.publish(rq);
			_request_time = now;
			_request_open = true;
			++_arming_requests;
		}

		/* failsafe of the selected external mode */
		if (_registered && _nav_state == _mode_id) {
			vehicle_attitude_setpoint_s sp{};
			const bool have_sp = _att_sp_sub.copy(&sp);

			if (!canRun()) {
				failsafe(_missed > kMaxMissed ? 3 : 2);

			} else if (_sp_type == setpoint_config_s::TYPE_ATTITUDE && _sp_timeout_ms > 0
				   && (!have_sp || now - sp.timestamp > static_cast<hrt_abstime>(_sp_timeout_ms) * 1000U)) {
				failsafe(1);
			}
		}

		if (now - _status_time >= 100_ms || _nav_state != _published_nav_state) {
			publishStatus();
			_status_time = now;
			_published_nav_state = _nav_state;
		}
	}

	uORB::Subscription _reg_request_sub{ORB_ID(register_ext_component_request)};
	uORB::Subscription _unregister_sub{ORB_ID(unregister_ext_component)};
	uORB::Subscription _sp_config_sub{ORB_ID(setpoint_config)};
	uORB::Subscription _arming_reply_sub{ORB_ID(arming_check_reply)};
	uORB::Subscription _att_sp_sub{ORB_ID(vehicle_attitude_setpoint)};
	uORB::Publication<register_ext_component_reply_s> _reg_reply_pub{ORB_ID(register_ext_component_reply)};
	uORB::Publication<setpoint_config_reply_s> _sp_config_reply_pub{ORB_ID(setpoint_config_reply)};
	uORB::Publication<arming_check_request_s> _arming_request_pub{ORB_ID(arming_check_request)};
	uORB::Publication<vehicle_status_s> _status_pub{ORB_ID(vehicle_status)};

	uint8_t _nav_state{0};
	uint8_t _user_nav_state{0};
	uint8_t _published_nav_state{255};
	hrt_abstime _status_time{0};
	bool _registered{false};
	uint8_t _mode_id{0};
	bool _can_run{false};
	int _missed{0};
	uint8_t _request_id{0};
	bool _request_open{false};
	hrt_abstime _request_time{0};
	uint16_t _sp_type{setpoint_config_s::TYPE_TRAJECTORY};
	uint16_t _sp_timeout_ms{0};
	unsigned _registrations{0};
	unsigned _unregistrations{0};
	unsigned _arming_requests{0};
	unsigned _arming_replies{0};
	unsigned _failsafes{0};
	int _failsafe_reason{0};
};

CommanderStandin *g_commander = nullptr;
bool g_registered_main = false;

template<typename T>
void publish(const char *topic, const T &msg)
{
	px4_standin_publish(topic, &msg, sizeof(msg));
}

} // namespace

extern "C" {

int msim_init(int nav_state, int concurrent)
{
	msim_shutdown();

	if (px4_standin_set_concurrent(concurrent != 0 ? 1 : 0) != 0) {
		return -1;
	}

	if (!g_registered_main) {
		px4_standin_register_main("payload_mpc", payload_mpc_main);
		g_registered_main = true;
	}

	px4_standin_log_echo(0);
	param_reset_all();
	g_commander = new CommanderStandin(static_cast<uint8_t>(nav_state));
	g_commander->start();
	vehicle_land_detected_s land{};
	land.landed = false;
	publish("vehicle_land_detected", land);
	return 0;
}

void msim_shutdown(void)
{
	delete g_commander; /* between driver calls no managed thread runs */
	g_commander = nullptr;
	px4_standin_reset();
}

int msim_command(const char *line)
{
	return px4_standin_command(line);
}

int msim_command_start(const char *line)
{
	return px4_standin_command_start(line);
}

int msim_command_status(int handle, int *ret)
{
	return px4_standin_command_status(handle, ret);
}

int msim_param_set_float(const char *name, float v)
{
	const param_t p = param_find(name);
	return p == PARAM_INVALID ? -1 : param_set(p, &v);
}

int msim_param_set_int(const char *name, int v)
{
	const param_t p = param_find(name);
	const int32_t i = v;
	return p == PARAM_INVALID ? -1 : param_set(p, &i);
}

void msim_publish_local_position(const msim_lpos *p)
{
	vehicle_local_position_s l{};
	l.timestamp = p->t_us;
	l.timestamp_sample = p->t_us;
	l.xy_valid = p->xy_valid != 0;
	l.z_valid = p->z_valid != 0;
	l.v_xy_valid = l.xy_valid;
	l.v_z_valid = l.z_valid;
	l.x = p->x;
	l.y = p->y;
	l.z = p->z;
	l.vx = p->vx;
	l.vy = p->vy;
	l.vz = p->vz;
	l.heading = p->heading;
	l.heading_good_for_control = true;
	l.delta_xy[0] = p->delta_xy[0];
	l.delta_xy[1] = p->delta_xy[1];
	l.delta_z = p->delta_z;
	l.delta_heading = p->delta_heading;
	l.xy_reset_counter = p->xy_reset_counter;
	l.z_reset_counter = p->z_reset_counter;
	l.heading_reset_counter = p->heading_reset_counter;
	l.eph = 0.02f;
	l.epv = 0.02f;
	publish("vehicle_local_position", l);
}

void msim_publish_attitude(unsigned long long t_us, const float q[4])
{
	vehicle_attitude_s a{};
	a.timestamp = t_us;
	a.timestamp_sample = t_us;

	for (int i = 0; i < 4; ++i) { a.q[i] = q[i]; }

	publish("vehicle_attitude", a);
}

void msim_publish_other_setpoint(unsigned long long t_us, const float q_d[4], const float thrust_body[3])
{
	vehicle_attitude_setpoint_s s{};
	s.timestamp = t_us;

	for (int i = 0; i < 4; ++i) { s.q_d[i] = q_d[i]; }

	for (int i = 0; i < 3; ++i) { s.thrust_body[i] = thrust_body[i]; }

	publish("vehicle_attitude_setpoint", s);
}

void msim_publish_hover_thrust(unsigned long long t_us, float hover_thrust, int valid)
{
	hover_thrust_estimate_s h{};
	h.timestamp = t_us;
	h.timestamp_sample = t_us;
	h.hover_thrust = hover_thrust;
	h.valid = valid != 0;
	publish("hover_thrust_estimate", h);
}

int msim_publish_waypoints(unsigned long long t_us, unsigned long long t0_us, int n, const float *t, const float *north,
			   const float *east, const float *down)
{
	payload_waypoints_s w{};

	if (n < 1 || n > static_cast<int>(sizeof(w.t) / sizeof(w.t[0]))) {
		return -1;
	}

	w.timestamp = t_us;
	w.t0 = t0_us;
	w.count = static_cast<uint8_t>(n);

	for (int k = 0; k < n; ++k) {
		w.t[k] = t[k];
		w.x[k] = north[k];
		w.y[k] = east[k];
		w.z[k] = down[k];
	}

	publish("payload_waypoints", w);
	return 0;
}

int msim_advance_to(unsigned long long t_us)
{
	return px4_standin_advance_to(t_us);
}

int msim_advance_before(unsigned long long t_us)
{
	return px4_standin_advance_before(t_us);
}

long long msim_attitude_setpoint(float q_d[4], float thrust_body[3], unsigned long long *timestamp)
{
	vehicle_attitude_setpoint_s s{};
	const long long gen = px4_standin_copy("vehicle_attitude_setpoint", &s, sizeof(s));

	for (int i = 0; i < 4; ++i) { q_d[i] = s.q_d[i]; }

	for (int i = 0; i < 3; ++i) { thrust_body[i] = s.thrust_body[i]; }

	*timestamp = s.timestamp;
	return gen;
}

long long msim_module_status(msim_status *o)
{
	payload_mpc_status_s s{};
	const long long gen = px4_standin_copy("payload_mpc_status", &s, sizeof(s));
	o->timestamp = s.timestamp;
	o->engaged = s.engaged;
	o->mode_id = s.mode_id;
	o->fallback = s.fallback;
	o->fault_flags = s.fault_flags;
	o->kf_status = s.kf_status;
	o->mpc_status = s.mpc_status;
	o->plan_status = s.plan_status;
	o->mpc_iterations = s.mpc_iterations;
	o->plan_iterations = s.plan_iterations;
	o->plans_committed = s.plans_committed;
	o->plans_discarded = s.plans_discarded;
	o->resets_handled = s.resets_handled;

	for (int j = 0; j < 3; ++j) {
		o->payload_ref[j] = s.payload_ref[j];
		o->payload_est[j] = s.payload_est[j];
	}

	o->heading_hold = s.heading_hold;

	for (int j = 0; j < 4; ++j) { o->swing_est[j] = s.swing_est[j]; }

	return gen;
}

int msim_request_nav_state(int nav_state)
{
	return g_commander != nullptr ? g_commander->requestNavState(static_cast<uint8_t>(nav_state)) : -1;
}

void msim_commander_state(msim_commander *c)
{
	memset(c, 0, sizeof(*c));

	if (g_commander != nullptr) {
		g_commander->state(c);
	}
}

int msim_perf_count(void)
{
	return px4_standin_perf_count();
}

int msim_perf(int i, char name[64], unsigned long long *events, unsigned long long *cpu_total_ns,
	      unsigned long long *cpu_max_ns)
{
	px4_standin_perf_info info{};

	if (px4_standin_perf_get(i, &info) != 0) {
		return -1;
	}

	memcpy(name, info.name, 64);
	*events = info.events;
	*cpu_total_ns = info.cpu_total_ns;
	*cpu_max_ns = info.cpu_max_ns;
	return 0;
}

unsigned long msim_log_take(char *buf, unsigned long size)
{
	return static_cast<unsigned long>(px4_standin_log_take(buf, size));
}

} // extern "C"
