# PX4 parameters the payload_mpc module reads, transcribed (type, default, min, max, unit, decimal,
# increment; descriptions shortened) from PX4-Autopilot as the search index holds it:
#   MPC_THR_HOVER  src/modules/mc_pos_control/multicopter_position_control_params.yaml @ 3f37953fe9dec3723a320d1ab69fe3582eecd44d
#   MPC_THR_MIN,
#   MPC_THR_MAX    src/modules/mc_pos_control/multicopter_position_control_limits_params.yaml @ 0d67d76adabb747ccb15470e64f10e72e35726fc
#   COM_OF_LOSS_T  src/modules/commander/commander_params.yaml @ 00fdcaa3c7700c3c36631bc1a5f963b6c3b3276f
# MPC_MANTHR_MIN is left out: it bounds the manual throttle of Stabilized mode, which this module
# never flies.
module_name: px4 (stand-in copy)
parameters:
  - group: Multicopter Position Control
    definitions:
      MPC_THR_HOVER:
        description:
          short: Vertical thrust required to hover
          long: Used for initialization of the hover thrust estimator.
        type: float
        default: 0.5
        unit: norm
        min: 0.1
        max: 0.8
        decimal: 2
        increment: 0.01
      MPC_THR_MIN:
        description:
          short: Minimum collective thrust in climb rate controlled modes
          long: Too low thrust leads to loss of roll/pitch/yaw torque control authority.
        type: float
        default: 0.12
        unit: norm
        min: 0.05
        max: 0.5
        decimal: 2
        increment: 0.01
      MPC_THR_MAX:
        description:
          short: Maximum collective thrust in climb rate controlled modes
          long: Limit allowed thrust e.g. for indoor test of overpowered vehicle.
        type: float
        default: 1.0
        unit: norm
        min: 0
        max: 1
        decimal: 2
        increment: 0.05
  - group: Commander
    definitions:
      COM_OF_LOSS_T:
        description:
          short: Offboard connection loss timeout
          long: Time-out to wait when offboard connection is lost before triggering offboard lost action.
        type: float
        default: 1.0
        unit: s
        min: 0
        max: 60
        increment: 0.01
