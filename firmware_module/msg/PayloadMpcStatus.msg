# State of the payload MPC module, once per control step (for the log and the tests).
uint64 timestamp          # time since system start (microseconds)
uint8 engaged             # 1 while the module flies the vehicle (vehicle_status.nav_state == mode_id)
int8 mode_id              # the nav_state Commander assigned to the mode (-1: not registered)
uint8 fallback            # 0 track the plan, 1 hold the last plan (inputs stale or solver failing), 2 hover over the payload
uint8 fault_flags         # bit 0 position stale, 1 attitude stale, 2 solver failing
int8 kf_status            # sp_kf status of the last step
int8 mpc_status           # sp_mpc status of the last solve (-1 not solved: not engaged)
int8 plan_status          # sp_plan status of the last solve (-1 none yet)
uint16 mpc_iterations
uint16 plan_iterations
uint32 plans_committed    # plans handed to the controller
uint32 plans_discarded    # plans dropped: computed across an estimator reset
uint32 resets_handled     # estimator resets of position or heading moved into the model frame
float32[3] payload_ref    # [m] NED: the payload reference of the MPC's first stage
float32[3] payload_est    # [m] NED: the estimated (linearized) payload position
float32 heading_hold      # [rad] NED heading held while engaged
float32[4] swing_est      # the filter's payload swing: theta_l, phi_l [rad], their rates [rad/s] (model frame)
uint8 guard_mismatch      # 1 while the filter's mismatch guard declares "payload configuration does not match" (sp_kf_guard)
uint8 guard_evidence      # its evidence at the last step: bit 0 the NIS window above its bound, bit 1 the implied mass error beyond its band
uint16 guard_fired        # times the guard declared a mismatch since the filter started
float32 guard_nis_ratio   # the NIS window per degree of freedom [-] (bound: the configuration's estimator.guard_nis_bound)
float32 guard_mass_error  # the payload-mass error the vertical disturbance estimate implies, a fraction of the configured mass [-]
