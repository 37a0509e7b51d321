/**
 * @file PayloadMpc.hpp
 * Payload-position control for a UAV with a cable-suspended payload (PX4 module), flown as a PX4
 * external mode ("Payload MPC") registered over uORB, as PX4 main's onboard controllers do
 * (src/modules/mc_nn_control/mc_nn_control.cpp, src/modules/mc_raptor/mc_raptor.cpp @014866564299;
 * Commander's src/modules/commander/ModeManagement.cpp, HealthAndArmingChecks/checks/externalChecks.cpp).
 *
 * Targets the non-template ModuleBase API of PX4 main since February 2026 (static Descriptor,
 * ModuleBase::main(desc, argc, argv)).  All math lives in the generated code and in the adapter
 * library (firmware_module/adapter); this class subscribes, publishes, reads parameters, schedules,
 * keeps the mode protocol and counts time.
 *
 * Threads:
 * - filter + MPC at the rate of vehicle_local_position (100 Hz): a work item on nav_and_controllers;
 *   state and scratch are members (the frame stays under STACK_MAX = 1536 B, see CMakeLists.txt).
 * - planner at 1 Hz: its own task (px4_task_spawn_cmd, PLANNER_STACK bytes); its workspace and every
 *   buffer it uses are members or static storage.
 * The two share the planner input, the plan buffer and the frame under one mutex, held only for
 * copies of at most 2 x 301 x 3 floats and never during a solve.  `stop` waits for the planner
 * task to leave before the object is freed.
 *
 * Frames: the model frame M is fixed at the first valid heading (psi_f) for the life of the module;
 * the vehicle holds heading psi_h (set on engagement, moved by delta_heading on an estimator heading
 * reset, as mc_pos_control moves its yaw set point).  An estimator position reset (delta_xy,
 * delta_z) moves the filter's estimate, the plan, the hover point and the waypoints by the same
 * vector.
 */
#pragma once

#include <drivers/drv_hrt.h>
#include <lib/perf/perf_counter.h>
#include <px4_platform_common/atomic.h>
#include <px4_platform_common/events.h>
#include <px4_platform_common/log.h>
#include <px4_platform_common/module.h>
#include <px4_platform_common/module_params.h>
#include <px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp>
#include <px4_platform_common/tasks.h>
#include <uORB/Publication.hpp>
#include <uORB/Subscription.hpp>
#include <uORB/SubscriptionCallback.hpp>
#include <uORB/topics/arming_check_reply.h>
#include <uORB/topics/arming_check_request.h>
#include <uORB/topics/hover_thrust_estimate.h>
#include <uORB/topics/parameter_update.h>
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

#include <pthread.h>

using namespace time_literals;

extern "C" {
#include "sp_adapter.h"
#include "sp_kf.h"
#include "sp_mpc.h"
#include "sp_plan.h"
}

class PayloadMpc : public ModuleBase, public ModuleParams, public px4::ScheduledWorkItem
{
public:
	static Descriptor desc;

	PayloadMpc();
	~PayloadMpc() override;

	static int task_spawn(int argc, char *argv[]);
	static int custom_command(int argc, char *argv[]);
	static int print_usage(const char *reason = nullptr);

	bool init();
	int print_status() override;
	/** `stop`: run once more at once (not at the next vehicle_local_position, which may never come) */
	void request_stop() override;

	static constexpr int PLANNER_STACK = 3072;   ///< [B] the planner task's stack (its frames are small: buffers are members)
	static constexpr uint16_t SETPOINT_TIMEOUT_MS = 100;  ///< Commander's failsafe after this long without a set point

private:
	void Run() override;
	static int plannerMain(int argc, char *argv[]);
	void plannerLoop();
	void plannerSolve();
	bool configurationMatches() const;

	/* mode protocol (external mode over uORB) */
	void updateRegistration(hrt_abstime now);
	void replyToArmingCheck(bool healthy);
	void updateEngagement(const vehicle_status_s &status, hrt_abstime now);

	/* estimator resets: move everything in the model frame */
	void handleResets(const vehicle_local_position_s &lpos);

	void updateThrustMap(bool flying);
	void publishStatus(hrt_abstime now);
	/** the filter's mismatch guard: its report for the status, and a PX4 event (warning) each time it declares a mismatch */
	void checkGuard();

	uORB::SubscriptionCallbackWorkItem _local_pos_sub{this, ORB_ID(vehicle_local_position)};
	uORB::Subscription _attitude_sub{ORB_ID(vehicle_attitude)};
	uORB::Subscription _att_sp_sub{ORB_ID(vehicle_attitude_setpoint)};   ///< what another controller flies while not engaged
	uORB::Subscription _status_sub{ORB_ID(vehicle_status)};
	uORB::Subscription _land_detected_sub{ORB_ID(vehicle_land_detected)};
	uORB::Subscription _hover_thrust_sub{ORB_ID(hover_thrust_estimate)};
	uORB::Subscription _reg_reply_sub{ORB_ID(register_ext_component_reply)};
	uORB::Subscription _arming_request_sub{ORB_ID(arming_check_request)};
	uORB::Subscription _sp_config_reply_sub{ORB_ID(setpoint_config_reply)};
	uORB::Subscription _waypoints_sub{ORB_ID(payload_waypoints)};         ///< read by the planner task only
	uORB::SubscriptionInterval _parameter_update_sub{ORB_ID(parameter_update), 1_s};

	uORB::Publication<vehicle_attitude_setpoint_s> _att_sp_pub{ORB_ID(vehicle_attitude_setpoint)};
	uORB::Publication<register_ext_component_request_s> _reg_request_pub{ORB_ID(register_ext_component_request)};
	uORB::Publication<unregister_ext_component_s> _unregister_pub{ORB_ID(unregister_ext_component)};
	uORB::Publication<arming_check_reply_s> _arming_reply_pub{ORB_ID(arming_check_reply)};
	uORB::Publication<setpoint_config_s> _sp_config_pub{ORB_ID(setpoint_config)};
	uORB::Publication<payload_mpc_status_s> _status_pub{ORB_ID(payload_mpc_status)};

	perf_counter_t _kf_perf{perf_alloc(PC_ELAPSED, MODULE_NAME ": filter")};
	perf_counter_t _mpc_perf{perf_alloc(PC_ELAPSED, MODULE_NAME ": mpc")};
	perf_counter_t _plan_perf{perf_alloc(PC_ELAPSED, MODULE_NAME ": planner")};
	perf_counter_t _fallback_perf{perf_alloc(PC_COUNT, MODULE_NAME ": fallback steps")};

	/* generated components (member storage) */
	sp_kf_state _kf{};
	sp_kf_workspace _kf_work{};
	sp_mpc_memory _mpc_mem{};
	sp_mpc_workspace _mpc_work{};
	sp_mpc_output _mpc_out{};
	sp_mpc_real _ref[SP_MPC_N * SP_MPC_NYT]{};
	float _ref_f[SP_MPC_N * SP_MPC_NYT]{};
	sp_mpc_real _u_sent[SP_MPC_NU]{};  ///< [rad, rad, N] the command flown last (by us, or read from another controller's set point)

	/* adapter state */
	sp_ad_watchdog _watchdog{};
	sp_ad_thrust_map _thrust_map{};

	/* shared between the controller and the planner task, under _lock */
	pthread_mutex_t _lock;
	sp_ad_plan_buffer _plans{};
	struct PlannerInput {
		bool valid{false};
		uint32_t request{0};             ///< counts the controller's requests (one per planning period)
		bool wp_from_topic{true};        ///< PMPC_WP_SRC == 0 at the request (the planner task does not read parameters)
		double t_start{0.0};             ///< [s] hrt time of the plan's stage 0
		float xi0[SP_PLAN_NXA]{};        ///< the MPC's prediction at t_start (model frame)
		uint32_t frame_epoch{0};         ///< estimator resets so far
		float wp_shift_ned[3]{};         ///< [m] NED moves of the waypoints not yet applied by the planner
		hrt_abstime reset_time{0};       ///< the latest estimator position reset (vehicle_local_position.timestamp)
		float reset_d_ned[3]{};          ///< [m] its move
	} _planner_in{};
	float _psi_f{0.f};                  ///< [rad] NED yaw of the model frame (set once)
	bool _frame_set{false};
	uint32_t _plans_committed{0};
	uint32_t _plans_discarded{0};

	/* planner task only */
	payload_waypoints_s _wps{};
	float _wp_ned[SP_PLAN_MAX_WP * 4]{}; ///< t [s] after _wp_t0, north east down [m]
	float _wp_rel[SP_PLAN_MAX_WP]{};    ///< [s] their times relative to the plan's start
	int _n_wp{0};
	double _wp_t0{0.0};                  ///< [s] hrt time the waypoint times count from
	sp_plan_real _plan_xi0[SP_PLAN_NXA]{};
	sp_plan_real _plan_wp[SP_PLAN_MAX_WP * SP_PLAN_WP_STRIDE]{};
	int _plan_status{-1};
	int _plan_iterations{0};
	int _planner_task{-1};
	px4::atomic<bool> _planner_running{false};

	/* mode protocol */
	uint64_t _reg_request_id{0};
	hrt_abstime _reg_request_time{0};
	bool _registered{false};
	int8_t _mode_id{-1};
	int8_t _arming_check_id{-1};
	bool _engaged{false};
	bool _sp_config_acked{false};
	bool _first_plan{false};
	double _next_plan_t{0.0};           ///< [s] when the controller asks for the next plan
	hrt_abstime _sp_config_time{0};

	/* controller */
	float _psi_h{0.f};              ///< [rad] held heading (NED yaw)
	float _hover_pos[3]{};          ///< [m] payload position held by the fallback (model frame)
	float _engage_pos[3]{};         ///< [m] the payload's estimated position at engagement (model frame)
	double _engage_t{0.0};          ///< [s] hrt time of engagement
	hrt_abstime _last_sample{0};
	uint8_t _xy_reset_counter{0};
	uint8_t _z_reset_counter{0};
	uint8_t _heading_reset_counter{0};
	bool _reset_counters_set{false};
	uint32_t _resets_handled{0};
	int _mpc_status{-1};
	int _kf_status{0};
	sp_kf_guard_report _guard{};    ///< the filter's mismatch guard at the last step
	bool _guard_reported{false};    ///< the guard's mismatch was reported (an event); again once it cleared and returns
	bool _kf_running{false};
	bool _configured{false};
	bool _att_ok{false};

	DEFINE_PARAMETERS(
		(ParamBool<px4::params::PMPC_EN>) _param_enable,
		(ParamFloat<px4::params::PMPC_MASS>) _param_mass,
		(ParamFloat<px4::params::PMPC_LEN>) _param_length,
		(ParamFloat<px4::params::PMPC_THR_HOV>) _param_hover_throttle,
		(ParamInt<px4::params::PMPC_WP_SRC>) _param_wp_source,
		(ParamFloat<px4::params::PMPC_POS_TOUT>) _param_pos_timeout,
		(ParamFloat<px4::params::PMPC_ATT_TOUT>) _param_att_timeout,
		(ParamFloat<px4::params::PMPC_HOLD_T>) _param_hold_time,
		(ParamFloat<px4::params::MPC_THR_HOVER>) _param_mpc_thr_hover,
		(ParamFloat<px4::params::MPC_THR_MIN>) _param_mpc_thr_min,
		(ParamFloat<px4::params::MPC_THR_MAX>) _param_mpc_thr_max
	)
};
