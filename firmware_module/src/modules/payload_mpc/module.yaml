module_name: payload_mpc
parameters:
  - group: Payload MPC
    definitions:
      PMPC_EN:
        description:
          short: Enable payload MPC offboard control
          long: When enabled and in offboard mode, the module publishes attitude set points.
        type: boolean
        default: 0
      PMPC_MASS:
        description:
          short: Payload mass the code was generated for (check)
          long: Must equal the generated configuration's payload mass (manifest.json); otherwise the module refuses to run.
        type: float
        default: 1.5
        min: 0.01
        max: 20.0
        unit: kg
        decimal: 3
      PMPC_LEN:
        description:
          short: Cable length the code was generated for (check)
          long: Must equal the generated configuration's cable length (manifest.json); otherwise the module refuses to run.
        type: float
        default: 2.0
        min: 0.1
        max: 20.0
        unit: m
        decimal: 3
      PMPC_THR_HOV:
        description:
          short: Hover throttle of the newton-to-throttle mapping
          long: throttle = F / F_hover * hover throttle, F_hover = (m_uav + m_payload + m_cable) g (the generated SP_KF_HOVER_THRUST), clamped to [MPC_THR_MIN, MPC_THR_MAX]. Positive values set the hover throttle; negative values take hover_thrust_estimate while it is valid and the vehicle flies, else MPC_THR_HOVER; zero takes MPC_THR_HOVER.
        type: float
        default: -1.0
        min: -1.0
        max: 0.9
        decimal: 3
      PMPC_WP_SRC:
        description:
          short: Waypoint source
          long: 0 payload_waypoints topic, 1 hold the payload where it is.
        type: enum
        values:
          0: payload_waypoints topic
          1: hold position
        default: 0
      PMPC_POS_TOUT:
        description:
          short: Local position timeout
        type: float
        default: 0.1
        min: 0.02
        max: 1.0
        unit: s
        decimal: 2
      PMPC_ATT_TOUT:
        description:
          short: Attitude timeout
        type: float
        default: 0.05
        min: 0.01
        max: 1.0
        unit: s
        decimal: 2
      PMPC_HOLD_T:
        description:
          short: Time to hold the last plan before hovering
          long: After a fault (stale input, failing solver, estimator reset) the last good plan is tracked for this long, then the vehicle hovers over the payload.
        type: float
        default: 2.0
        min: 0.0
        max: 10.0
        unit: s
        decimal: 1
