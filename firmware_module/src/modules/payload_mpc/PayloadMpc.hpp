/**
 * @file PayloadMpc.hpp
 * Payload-position control for a UAV with a cable-suspended payload (PX4 module).
 *
 * Targets the non-template ModuleBase API of PX4 main since February 2026 (static Descriptor,
 * ModuleBase::main(desc, argc, argv)).  All math lives in the generated code and in the adapter
 * library (firmware_module/adapter); this class only subscribes, publishes, reads parameters,
 * schedules and counts time.
 *
 * - filter + MPC at 100 Hz: a work item on nav_and_controllers, triggered by vehicle_local_position;
 *   their state and scratch are members (no stack use beyond locals of a few hundred bytes).
 * - planner at 1 Hz: its own task (px4_task_spawn_cmd, 4 kB stack), workspace in static storage;
 *   plans reach the controller through the adapter's double buffer without blocking it.
 */
#pragma once

#include <drivers/drv_hrt.h>
#include <lib/perf/perf_counter.h>
#include <px4_platform_common/log.h>
#include <px4_platform_common/module.h>
#include <px4_platform_common/module_params.h>
#include <px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp>
#include <px4_platform_common/tasks.h>
#include <uORB/Publication.hpp>
#include <uORB/Subscription.hpp>
#include <uORB/SubscriptionCallback.hpp>
#include <uORB/topics/offboard_control_mode.h>
#include <uORB/topics/parameter_update.h>
#include <uORB/topics/payload_waypoints.h>
#include <uORB/topics/vehicle_attitude.h>
#include <uORB/topics/vehicle_attitude_setpoint.h>
#include <uORB/topics/vehicle_control_mode.h>
#include <uORB/topics/vehicle_local_position.h>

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

private:
	void Run() override;
	static int plannerMain(int argc, char *argv[]);
	void plannerLoop();
	bool configurationMatches() const;

	uORB::SubscriptionCallbackWorkItem _local_pos_sub{this, ORB_ID(vehicle_local_position)};
	uORB::Subscription _attitude_sub{ORB_ID(vehicle_attitude)};
	uORB::Subscription _control_mode_sub{ORB_ID(vehicle_control_mode)};
	uORB::Subscription _waypoints_sub{ORB_ID(payload_waypoints)};
	uORB::SubscriptionInterval _parameter_update_sub{ORB_ID(parameter_update), 1000000};
	uORB::Publication<vehicle_attitude_setpoint_s> _att_sp_pub{ORB_ID(vehicle_attitude_setpoint)};
	uORB::Publication<offboard_control_mode_s> _offboard_pub{ORB_ID(offboard_control_mode)};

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
	sp_mpc_real _u_sent[SP_MPC_NU]{};

	/* adapter state */
	sp_ad_plan_buffer _plans{};
	sp_ad_watchdog _watchdog{};
	sp_ad_thrust_map _thrust_map{};

	/* planner hand-in: the MPC's prediction at t + t_plan and the waypoints (sequence-counted) */
	struct PlannerInput {
		volatile unsigned seq{0};
		double t_start{0.0};
		float xi0[SP_PLAN_NXA]{};
		int n_wp{0};                       /* written by the planner task only */
		double wp_t0{0.0};                 /* [s] the waypoints' time origin */
		float wp[SP_PLAN_MAX_WP * 4]{};    /* t [s] after wp_t0, x y z [m] model frame */
	} _planner_in{};

	float _heading{0.f};            /**< [rad] held heading (NED yaw) */
	float _hover_pos[3]{};          /**< [m] payload position held in SP_AD_HOVER (model frame) */
	hrt_abstime _last_sample{0};
	int _mpc_status{0};
	int _kf_status{0};
	int _plan_status{-1};
	int _planner_task{-1};
	bool _configured{false};

	DEFINE_PARAMETERS(
		(ParamBool<px4::params::PMPC_EN>) _param_enable,
		(ParamFloat<px4::params::PMPC_MASS>) _param_mass,
		(ParamFloat<px4::params::PMPC_LEN>) _param_length,
		(ParamFloat<px4::params::PMPC_THR_HOV>) _param_hover_throttle,
		(ParamInt<px4::params::PMPC_WP_SRC>) _param_wp_source,
		(ParamFloat<px4::params::PMPC_POS_TOUT>) _param_pos_timeout,
		(ParamFloat<px4::params::PMPC_ATT_TOUT>) _param_att_timeout,
		(ParamFloat<px4::params::PMPC_HOLD_T>) _param_hold_time
	)
};
