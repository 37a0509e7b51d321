"""Independent reference for the trajectory-planner QP, written from the math (not from the
project's generator or C code) and solved by independent solvers: OSQP and HPIPM through
casadi.conic, and DAQP on the condensed problem.

Independence: the problem is assembled from the configuration (codegen.generator.config.Config)
and the continuous nonlinear model f(x, u) (codegen.generator.model.derive_from_config(cfg).f, the
CasADi function of the Lagrangian model) alone.  Nothing else of codegen.generator is used: the
hover point is computed here from the masses, the Jacobians at hover are taken here with CasADi,
the zero-order hold is the matrix exponential written here, the tracked-output map is written
here from the project's conventions (the linearized payload position s_uav + l (-theta_l, phi_l,
-1), then the command; stage weights w_i W), and the weights, bounds, sigma, horizon and sampling
time are read from the configuration.  A wrong table in the generator (discretization, output map, weights, bounds, time
grid) therefore shows as a difference between the generated planner and this reference.

Problem (all variables in deviation from hover, xi = [x; u] - xi_h, xi_h = [x_hover; u_hover]):

    minimise   sum_{i=1..N} w_i/2 e_i' W e_i + sum_{i=0..N-1} 1/2 du_i' R du_i
               + sum_{i=1..N} sum_{k in (5,6,7)} rho/2 ((s^u_{i,k})^2 + (s^l_{i,k})^2)
    over       xi_1..xi_N (16 each), du_0..du_{N-1} (3 each), slacks s >= 0 (6 per stage)
    subject to xi_{i+1} = Aa xi_i + Ba du_i,  xi_0 given,
               |xi_abs[13]|, |xi_abs[14]| <= tilt_bound,  u_lo[2] <= xi_abs[15] <= u_hi[2],
               -v_max - s^l_{i,k} <= xi_abs[k] <= v_max + s^u_{i,k},  k = 5, 6, 7,
    with       e_i = Cy (xi_i + xi_h) + cy - r_i,  xi_abs = xi + xi_h,
               Aa = [[Ad, Bd], [0, I3]],  Ba = [[Bd], [I3]],
               (Ad, Bd) the exact zero-order hold of (df/dx, df/du) at hover over ts,
               w_i = max_k exp(-(t_k - t_i)^2 / (2 sigma^2)), t_i = i ts, r_i = [p_k*, 0, 0, u_hover[2]]
               with k* the waypoint attaining the max (the first on ties).

Configuration values used (cfg.planner: horizon, sampling_time, input_rate_weights (R),
tilt_bound, sigma; cfg.mpc: output_weights (W), velocity_bound (v_max), slack_weight (rho),
thrust_bounds (u_lo[2], u_hi[2] = thrust_bounds x (m_u + m_l + m_c) g); cfg.model: masses (the
cable's m_c too), gravity, cable length; cfg.fcu: the thrust gain K_F for
u_hover[2] = (m_u + m_l + m_c) g / K_F).

Units: positions m, angles rad, velocities m/s, thrust N, times s.  Augmented state index map
(16): 0-12 = model state (x y z theta_l phi_l vx vy vz dtheta_l dphi_l theta phi F),
13-15 = last command (theta_cmd phi_cmd F_cmd).

Public API
    stage_weights(times, waypoints, sigma) -> (w (len(times),), kstar (len(times),) int)
    hover_point(cfg)                          -> (x_hover (13,), u_hover (3,))
    output_map(cable_length)                  -> (Cy (6,16), cy (6,))
    dynamics(cfg, ts=None)                    -> (Aa (16,16), Ba (16,3), xi_h (16,))
    build(cfg, xi0_abs, waypoints, N=None)    -> PlannerQP   (N defaults to cfg.planner.horizon)
    solve_osqp(qp, eps=1e-10, max_iter=OSQP_MAX_ITER, escalate=True)
                                              -> (xi_abs (N+1,16), du (N,3), info)
    solve_hpipm(qp, with_velocity=True)       -> (xi_abs (N+1,16), du (N,3), info)
    solve_dense(qp)                           -> (xi_abs (N+1,16), du (N,3), info)   N <= 60
    split_blocks(qp)                          -> [BlockQP]  (the independent blocks of qp)
    solve_hpipm_blocks(qp, with_velocity=True)
                                              -> (xi_abs (N+1,16), du (N,3), info)   HPIPM per block
    solve_piqp_blocks(qp, eps_abs, eps_rel, eps_gap_abs, eps_gap_rel, kkt_solver='sparse_ldlt')
                                              -> (xi_abs (N+1,16), du (N,3), info)   piqp per block
    objective(qp, xi_abs, du)                 -> float (exact cost, optimal slacks implied)
    dynamics_residual(qp, xi_abs, du)         -> float (max |xi_{i+1} - Aa xi_i - Ba du_i|)
    rollout(qp, du)                           -> xi_abs (N+1,16)
    max_velocity_violation(qp, xi_abs)        -> float (max over stages 1..N of |v| - v_max, m/s)

With a disturbance (build(..., d=d), d (3) a constant force [N] on the vehicle as the filter's
estimator.disturbance = "split" models it; see disturbance()): the dynamics gain the constant
affine term e = Ea d, xi_{i+1} = Aa xi_i + Ba du_i + e, and the command reference becomes the
steady-state command under d, r_i[3:6] = u_s(d) = u_hover + Tu d.  Written here from the model:
G = (df_dist/dw at hover, CasADi) x the split of a force on the vehicle (horizontal: the payload's
share d_l / (d_uav + d_l), vertical: all on the UAV), Ea from one matrix exponential of
[[A, B, G], [0, 0, 0]], (x_s, u_s) from the continuous equilibrium A x + B u + G d = 0 with the
linearized payload position at its reference.  Every solver takes it; the per-block ones give each
block its rows of e (d enters no coupling: the blocks are those of the problem without d).

    disturbance(cfg, ts=None)                 -> (Ea (16,3), Tu (3,3), xs (16,3)) (deviation per N of d)

`info` always holds 'status', 'success', 'iterations' (None when the solver does not report
it), 't_wall_solver' [s], 't_wall_call' [s] (wall time of the solver call measured here),
'objective' (exact cost of the returned trajectory), 'dyn_residual' and, where the slacks
are variables, 'slack' (N, 6) = per stage [s^u_5, s^u_6, s^u_7, s^l_5, s^l_6, s^l_7].
The per-block solvers' info also holds 'blocks': one dict per block (states, inputs, status,
success, iterations, t_wall_solver, t_wall_call, ...); their 't_wall_solver' / 't_wall_call'
are the sums over the blocks and 'iterations' the largest block's count.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.csgraph

# Index maps written from the state order of the conventions (not imported from the generator):
# x y z theta_l phi_l vx vy vz dtheta_l dphi_l theta phi F, then the last command theta_cmd
# phi_cmd F_cmd in the augmented state.
NXM = 13                  # model state size
NX = 16                   # augmented state size (13 model states + 3 last commands)
NU = 3                    # input-rate size
F_STATE = 12              # collective thrust F in the model state
THETA_L, PHI_L = 3, 4     # payload swing angles in the model state
HARD_IDX = (13, 14, 15)   # theta_cmd, phi_cmd, F_cmd in the augmented state
VEL_IDX = (5, 6, 7)       # vx, vy, vz
NS = 2 * len(VEL_IDX)     # slacks per stage: 3 upper then 3 lower
#: |f(x_hover, u_hover)| must vanish (hover is an equilibrium of the model); the symbolic solve
#: of M(q) leaves round-off of ~1e-15 at most, so 1e-9 (in m/s^2, rad/s^2, N/s) separates a
#: wrong hover point (error of order g or F0 / tau) from round-off by many decades.
HOVER_EQUILIBRIUM_TOL = 1e-9

#: Options given to casadi.conic(..., 'hpipm', ...) besides N/nx/nu/ng (see solve_hpipm).
#: Valid keys of the 'hpipm' sub-dict in CasADi 3.8 (hpipm_interface.cpp, HpipmInterface::init;
#: anything else raises "Unknown option."): mode ('speed_abs'|'speed'|'balance'|'robust',
#: default robust), mu0, alpha_min, res_g_max, res_b_max, res_d_max, res_m_max, iter_max,
#: stat_max, pred_corr, cond_pred_corr, itref_pred_max, itref_corr_max, reg_prim, lq_fact,
#: lam_min, t_min, warm_start, abs_form, comp_dual_sol_eq, comp_res_exit.  HPIPM's own names
#: tol_stat/tol_eq/tol_ineq/tol_comp are res_g_max/res_b_max/res_d_max/res_m_max here, and
#: split_step / tau_min / var_init_scheme are not accepted.  Robust-mode defaults: mu0 1e2,
#: iter_max 100, res_g_max 1e-6, res_b/d/m_max 1e-8.  Top-level plugin options: N, nx (len N+1),
#: nu (the doc string says length N, but the code asserts N+1: pass a trailing 0), ng (len N+1),
#: inf (default 1e8: the plugin puts a box bound on every x and u entry and replaces infinite
#: bounds by +-inf), hpipm.  Stats: 'return_status' (0 = solved, 1 = max iterations, 2 = min
#: step, 3 = NaN), 'iter_count', 't_wall_solver' (wall time of the HPIPM solve alone).
#: Measured here: with inf = 1e4 and 1e-10 tolerances the N = 40 / 300 instances converge in
#: 11-20 iterations, 3e-7 / 5e-10 from DAQP; with inf = 1e6 or 1e8 (or 1e-12 tolerances) HPIPM
#: stops at iter_max with status 1 although its iterate is then within 1e-11 of DAQP.
HPIPM_OPTIONS = {
    "inf": 1e4,
    "error_on_fail": False,
    "hpipm": {"mode": "robust", "iter_max": 200, "res_g_max": 1e-10, "res_b_max": 1e-10,
              "res_d_max": 1e-10, "res_m_max": 1e-10},
}

#: OSQP through casadi.conic(..., 'osqp', ...): CasADi 3.8 ships OSQP 1.0, where the polish
#: setting is called 'polishing' (CasADi also maps the old name 'polish').  CasADi's OSQP plugin
#: reports neither the iteration count (stats 'iter_count' is -1) nor a solver time (stats
#: 't_wall_solver' stays 0), so solve_osqp times the call itself.  OSQP 1.0 also checks the
#: duality gap (not switchable through CasADi); on the N = 40 instances the gap stalls near
#: 5e-6 (relative ~1e-9), so eps = 1e-10 never terminates ('maximum iterations reached' /
#: 'solved inaccurate', hence no polishing, accuracy ~1e-10), while eps = 1e-9 terminates in a
#: few hundred iterations and the polished solution matches DAQP to ~1e-13.  solve_osqp
#: therefore retries with 10x larger eps (up to OSQP_EPS_MAX) until OSQP reports 'solved'.
OSQP_MAX_ITER = 20_000     # per attempt (about 0.7 s at N = 40, 5 s at N = 300)
OSQP_EPS_MAX = 1e-8


@dataclass
class PlannerQP:
    """One planner QP instance.  Shapes: N stages, NX = 16, NU = 3, M waypoints.

    Aa (16,16), Ba (16,3): augmented ZOH dynamics in deviation from hover (ts [s]), read-only.
    xi_h (16,): hover [x_hover; u_hover].  xi0_abs (16,): absolute initial augmented state;
    xi0 (16,) = xi0_abs - xi_h.
    times (N+1,) [s]: t_i = i ts.  waypoints (M,4): rows (t_k [s], x, y, z [m]).
    w (N+1,): stage weights, kstar (N+1,) int: attaining waypoint (-1 if M = 0).
    r (N+1,6): references [x_l, y_l, z_l, 0, 0, u_hover[2]] (m, m, m, rad, rad, N).
    Cy (6,16), cy (6,): tracked outputs y = Cy xi_abs + cy.  W (6,): output weights.
    R (3,): input-rate weights.  hard_lo/hard_hi (3,): absolute bounds on xi_abs[13,14,15]
    (rad, rad, N).  v_max [m/s]: soft bound on |xi_abs[5,6,7]|.  rho: slack weight.
    """
    N: int
    ts: float
    Aa: np.ndarray
    Ba: np.ndarray
    xi_h: np.ndarray
    xi0_abs: np.ndarray
    xi0: np.ndarray
    times: np.ndarray
    waypoints: np.ndarray
    w: np.ndarray
    kstar: np.ndarray
    r: np.ndarray
    Cy: np.ndarray
    cy: np.ndarray
    W: np.ndarray
    R: np.ndarray
    hard_lo: np.ndarray
    hard_hi: np.ndarray
    v_max: float
    rho: float
    d: np.ndarray | None = None     # (3,) the constant disturbance [N] (None: none)
    e: np.ndarray | None = None     # (16,) its affine term Ea d of the dynamics (zeros without d)

    def affine(self) -> np.ndarray:
        """(16,) the dynamics' constant term e (zeros without a disturbance)."""
        return np.zeros(NX) if self.e is None else self.e

    # ---- per-stage cost terms in deviation variables -------------------------------------
    def stage_Q(self, i: int) -> np.ndarray:
        """Hessian (16,16) of stage i's tracking cost in xi: w_i Cy' W Cy."""
        return self.w[i] * (self.Cy.T * self.W) @ self.Cy

    def stage_q(self, i: int) -> np.ndarray:
        """Gradient (16,) at xi = 0 of stage i's tracking cost: w_i Cy' W (Cy xi_h + cy - r_i)."""
        return self.w[i] * self.Cy.T @ (self.W * (self.Cy @ self.xi_h + self.cy - self.r[i]))

    def hard_bounds_dev(self):
        """(lo, hi) (3,) bounds on xi[13,14,15] in deviation."""
        h = self.xi_h[list(HARD_IDX)]
        return self.hard_lo - h, self.hard_hi - h

    def vel_bounds_dev(self):
        """(lo, hi) (3,) = (-v_max, v_max) - xi_h[5,6,7]: velocity bounds in deviation."""
        h = self.xi_h[list(VEL_IDX)]
        return -self.v_max - h, self.v_max - h


def stage_weights(times, waypoints, sigma):
    """Stage weights w_i = max_k exp(-(t_k - t_i)^2 / (2 sigma^2)).

    times (n,) [s]; waypoints (M,4) rows (t_k [s], x, y, z) (only column 0 is used); sigma [s].
    Returns (w (n,), kstar (n,) int): kstar[i] is the first k attaining the max (exact ties in
    floating point -> the lowest k).  With M = 0: w = 0 and kstar = -1.
    """
    times = np.asarray(times, dtype=float)
    wp = np.asarray(waypoints, dtype=float).reshape(-1, 4)
    if wp.shape[0] == 0:
        return np.zeros(times.shape), -np.ones(times.shape, dtype=int)
    g = np.exp(-(wp[None, :, 0] - times[:, None]) ** 2 / (2.0 * sigma ** 2))   # (n, M)
    kstar = np.argmax(g, axis=1)          # first maximiser on ties
    return g[np.arange(times.size), kstar], kstar.astype(int)


def hover_point(cfg):
    """Hover with the payload at rest: every angle and rate 0, F = F0 = (m_u + m_l + m_c) g, and the
    command holding it, u = (0, 0, F0 / K_F) (K_F: the flight controller's thrust gain).
    Returns (x_hover (13,), u_hover (3,))."""
    return _hover(cfg.model, cfg.fcu)


def _hover(model_params, fcu_params):
    m = model_params
    F0 = (m.uav_mass + m.payload_mass + m.cable_mass) * m.gravity
    x_h = np.zeros(NXM)
    x_h[F_STATE] = F0
    return x_h, np.array([0.0, 0.0, F0 / fcu_params.gain[2]])


def output_map(cable_length):
    """Tracked output y~ = Cy xi_abs + cy (6): the linearized payload position
    s_uav + l (-theta_l, phi_l, -1) [m], then the command (theta_cmd, phi_cmd, F_cmd).
    Returns (Cy (6,16), cy (6,))."""
    l = float(cable_length)
    Cy = np.zeros((6, NX))
    Cy[0:3, 0:3] = np.eye(3)
    Cy[0, THETA_L] = -l
    Cy[1, PHI_L] = l
    Cy[3:6, NXM:NX] = np.eye(NU)
    return Cy, np.array([0.0, 0.0, -l, 0.0, 0.0, 0.0])


@functools.lru_cache(maxsize=16)
def _dynamics(model_params, fcu_params, ts):
    from codegen.generator.model import derive   # the continuous model f only
    f = derive(model_params, fcu_params).f
    x_h, u_h = _hover(model_params, fcu_params)
    x = ca.SX.sym("x", NXM)
    u = ca.SX.sym("u", NU)
    fx = f(x, u)
    jac = ca.Function("ref_jac", [x, u], [fx, ca.jacobian(fx, x), ca.jacobian(fx, u)])
    f0, A, B = (np.array(v, dtype=float) for v in jac(x_h, u_h))
    if np.abs(f0).max() > HOVER_EQUILIBRIUM_TOL:
        raise ValueError(f"hover point is not an equilibrium of the model: max |f| = {np.abs(f0).max():.3g}")
    # exact zero-order hold: expm([[A, B], [0, 0]] ts) = [[Ad, Bd], [0, I]]
    M = np.zeros((NXM + NU, NXM + NU))
    M[:NXM, :NXM] = A
    M[:NXM, NXM:] = B
    E = scipy.linalg.expm(M * ts)
    Ad, Bd = E[:NXM, :NXM], E[:NXM, NXM:]
    Aa = np.block([[Ad, Bd], [np.zeros((NU, NXM)), np.eye(NU)]])
    Ba = np.vstack([Bd, np.eye(NU)])
    xi_h = np.concatenate([x_h, u_h])
    for a in (Aa, Ba, xi_h):
        a.setflags(write=False)
    return Aa, Ba, xi_h


def dynamics(cfg, ts=None):
    """Augmented ZOH dynamics in deviation from hover at ts (default cfg.planner.sampling_time):
    the Jacobians of the configuration's nonlinear model f at hover, taken here with CasADi, and
    the matrix exponential of the block matrix.  Returns (Aa (16,16), Ba (16,3), xi_h (16,))
    (read-only; cached per model, flight controller and ts)."""
    return _dynamics(cfg.model, cfg.fcu, float(cfg.planner.sampling_time if ts is None else ts))


def _split_map(model_params) -> np.ndarray:
    """(6,3): a force f on the vehicle -> [force on the UAV (3); force on the payload (3)]: the
    horizontal components shared in the ratio of the linear drags (payload's share
    d_l / (d_uav + d_l)), the vertical component all on the UAV."""
    a = model_params.payload_drag / (model_params.uav_drag + model_params.payload_drag)
    return np.vstack([np.diag([1.0 - a, 1.0 - a, 1.0]), np.diag([a, a, 0.0])])


@functools.lru_cache(maxsize=16)
def _disturbance(model_params, fcu_params, ts):
    from codegen.generator.model import derive   # the continuous model f_dist only
    mdl = derive(model_params, fcu_params)
    x_h, u_h = _hover(model_params, fcu_params)
    x, u, w = ca.SX.sym("x", NXM), ca.SX.sym("u", NU), ca.SX.sym("w", 6)
    fw = mdl.f_dist(x, u, w)
    jac = ca.Function("ref_jac_w", [x, u, w], [ca.jacobian(fw, x), ca.jacobian(fw, u), ca.jacobian(fw, w)])
    A, B, Bw = (np.array(v, dtype=float) for v in jac(x_h, u_h, np.zeros(6)))
    G = Bw @ _split_map(model_params)
    # exact hold of [B G] at once: expm([[A, B, G], [0, 0, 0]] ts)
    n = NXM + NU + 3
    M = np.zeros((n, n))
    M[:NXM, :NXM], M[:NXM, NXM:NXM + NU], M[:NXM, NXM + NU:] = A, B, G
    Ea = np.zeros((NX, 3))
    Ea[:NXM] = scipy.linalg.expm(M * ts)[:NXM, NXM + NU:]
    # equilibrium with the payload at its reference: A x + B u = -G d, x_pos + l (-theta_l, phi_l, -1)... = ref
    Cy, _ = output_map(model_params.cable_length)
    K = np.block([[A, B], [Cy[0:3, :NXM], np.zeros((3, NU))]])
    xs = np.linalg.solve(K, np.vstack([-G, np.zeros((3, 3))]))
    for a in (Ea, xs):
        a.setflags(write=False)
    return Ea, xs[NXM:].copy(), xs


def disturbance(cfg, ts=None):
    """(Ea (16,3), Tu (3,3), xs (16,3)): the affine term per N of d of the augmented dynamics at ts
    (default cfg.planner.sampling_time), the steady-state command per N (u_s = u_hover + Tu d) and
    the steady augmented state per N (deviation from hover, payload at its reference, du = 0)."""
    return _disturbance(cfg.model, cfg.fcu, float(cfg.planner.sampling_time if ts is None else ts))


def build(cfg, xi0_abs, waypoints, N=None, d=None) -> PlannerQP:
    """Assemble the planner QP from a configuration (codegen.generator.config.Config) and its model.

    xi0_abs (16,): absolute augmented initial state [x (13); last command (3)].
    waypoints (M,4): rows (t_k [s] from the planning start, payload x, y, z [m]).
    N: number of stages (default cfg.planner.horizon); stage times 0, ts, ..., N ts with
    ts = cfg.planner.sampling_time.
    d (3,): a constant disturbance force [N] (None: none): the dynamics gain Ea d, the command
    reference is u_hover + Tu d (disturbance()).
    """
    p, m = cfg.planner, cfg.mpc
    N = int(p.horizon if N is None else N)
    ts = float(p.sampling_time)
    Aa, Ba, xi_h = dynamics(cfg, ts)
    u_h = xi_h[NXM:]
    F0 = (cfg.model.uav_mass + cfg.model.payload_mass + cfg.model.cable_mass) * cfg.model.gravity
    Cy, cy = output_map(cfg.model.cable_length)
    tilt = float(p.tilt_bound)
    xi0_abs = np.asarray(xi0_abs, dtype=float).reshape(NX)
    wp = np.asarray(waypoints, dtype=float).reshape(-1, 4)
    times = ts * np.arange(N + 1)
    w, kstar = stage_weights(times, wp, float(p.sigma))
    r = np.zeros((N + 1, 6))
    r[:, 5] = u_h[2]
    if wp.shape[0]:
        r[:, 0:3] = wp[kstar, 1:4]
    dist = {}
    if d is not None:
        Ea, Tu, _ = disturbance(cfg, ts)
        d = np.asarray(d, dtype=float).reshape(3)
        r[:, 3:6] = u_h + Tu @ d
        dist = {"d": d, "e": Ea @ d}
    return PlannerQP(**dist,
        N=N, ts=ts, Aa=Aa, Ba=Ba, xi_h=xi_h.copy(), xi0_abs=xi0_abs, xi0=xi0_abs - xi_h,
        times=times, waypoints=wp, w=w, kstar=kstar, r=r, Cy=Cy, cy=cy,
        W=np.asarray(m.output_weights, dtype=float),
        R=np.asarray(p.input_rate_weights, dtype=float),
        hard_lo=np.array([-tilt, -tilt, float(m.thrust_bounds[0]) * F0]),
        hard_hi=np.array([tilt, tilt, float(m.thrust_bounds[1]) * F0]),
        v_max=float(m.velocity_bound), rho=float(m.slack_weight),
    )


# ---- evaluation helpers ------------------------------------------------------------------
def optimal_slacks(qp: PlannerQP, xi_abs) -> np.ndarray:
    """(N,6) slacks implied by a trajectory: [max(0, v - v_max) (3), max(0, -v - v_max) (3)]."""
    v = np.asarray(xi_abs)[1:, list(VEL_IDX)]
    return np.hstack([np.maximum(0.0, v - qp.v_max), np.maximum(0.0, -v - qp.v_max)])


def max_velocity_violation(qp: PlannerQP, xi_abs) -> float:
    """max_{i>=1,k} |xi_abs[i,k]| - v_max for k in (5,6,7) [m/s] (<= 0: no soft bound active)."""
    return float(np.abs(np.asarray(xi_abs)[1:, list(VEL_IDX)]).max() - qp.v_max)


def objective(qp: PlannerQP, xi_abs, du) -> float:
    """Exact cost of a trajectory (xi_abs (N+1,16) absolute, du (N,3)) with optimal slacks."""
    xi_abs, du = np.asarray(xi_abs), np.asarray(du)
    e = xi_abs[1:] @ qp.Cy.T + qp.cy - qp.r[1:]
    J = 0.5 * np.sum(qp.w[1:] * np.sum(qp.W * e * e, axis=1))
    J += 0.5 * np.sum(qp.R * du * du)
    s = optimal_slacks(qp, xi_abs)
    return float(J + 0.5 * qp.rho * np.sum(s * s))


def dynamics_residual(qp: PlannerQP, xi_abs, du) -> float:
    """max_i |xi_{i+1} - Aa xi_i - Ba du_i| over the trajectory (deviation form)."""
    xi = np.asarray(xi_abs) - qp.xi_h
    return float(np.abs(xi[1:] - xi[:-1] @ qp.Aa.T - np.asarray(du) @ qp.Ba.T - qp.affine()).max())


def rollout(qp: PlannerQP, du) -> np.ndarray:
    """Absolute augmented trajectory (N+1,16) from xi_0 and du (N,3)."""
    xi = np.empty((qp.N + 1, NX))
    xi[0] = qp.xi0
    for i in range(qp.N):
        xi[i + 1] = qp.Aa @ xi[i] + qp.Ba @ du[i] + qp.affine()
    return xi + qp.xi_h


def _finish(qp, xi_dev, du, info):
    """Common output: absolute trajectory incl. xi_0, du, info with the exact objective."""
    xi_abs = np.vstack([qp.xi0_abs, xi_dev + qp.xi_h])
    info["objective"] = objective(qp, xi_abs, du)
    info["dyn_residual"] = dynamics_residual(qp, xi_abs, du)
    return xi_abs, du, info


def _dm(M):
    """scipy/numpy matrix -> casadi DM with the same sparsity (explicit zeros dropped)."""
    M = sp.csc_matrix(M)
    M.eliminate_zeros()
    return ca.DM(M)


# ---- 1. generic sparse QP, OSQP ----------------------------------------------------------
def sparse_qp(qp: PlannerQP):
    """The exact QP over z = [xi_1..xi_N (16N), du_0..du_{N-1} (3N), s_1..s_N (6N)].

    Returns (H, g, A, lba, uba, lbx, ubx) for 1/2 z'Hz + g'z, lba <= A z <= uba,
    lbx <= z <= ubx.  Rows of A: 16N dynamics equalities (stage order), then per stage the
    3 upper soft rows xi[k] - s^u_k <= v_max - h_k and the 3 lower rows xi[k] + s^l_k >=
    -v_max - h_k.  Hard tilt/thrust bounds and s >= 0 are simple bounds.
    """
    N = qp.N
    nxt, nut, nst = NX * N, NU * N, NS * N
    ix = lambda i: NX * (i - 1)            # offset of xi_i, i = 1..N
    iu = lambda i: nxt + NU * i            # offset of du_i, i = 0..N-1
    isl = lambda i: nxt + nut + NS * (i - 1)
    nz = nxt + nut + nst

    H = sp.block_diag([qp.stage_Q(i) for i in range(1, N + 1)]
                      + [sp.diags(np.tile(qp.R, N)), sp.identity(nst) * qp.rho], format="csc")
    g = np.concatenate([qp.stage_q(i) for i in range(1, N + 1)] + [np.zeros(nut + nst)])

    rows, cols, vals = [], [], []

    def put(r0, c0, B):
        B = sp.coo_matrix(B)
        rows.append(B.row + r0), cols.append(B.col + c0), vals.append(B.data)

    for i in range(N):                     # xi_{i+1} - Aa xi_i - Ba du_i = 0 (xi_0 term -> rhs)
        r0 = NX * i
        put(r0, ix(i + 1), np.eye(NX))
        put(r0, iu(i), -qp.Ba)
        if i > 0:
            put(r0, ix(i), -qp.Aa)
    rhs = np.concatenate([qp.Aa @ qp.xi0, np.zeros(NX * (N - 1))]) + np.tile(qp.affine(), N)
    lba, uba = [rhs], [rhs.copy()]
    vlo, vhi = qp.vel_bounds_dev()
    sel = np.zeros((3, NX))
    sel[range(3), list(VEL_IDX)] = 1.0
    for i in range(1, N + 1):
        r0 = nxt + NS * (i - 1)
        put(r0, ix(i), sel)                            # xi[k] - s^u <= vhi
        put(r0, isl(i), -np.eye(3))
        put(r0 + 3, ix(i), sel)                        # xi[k] + s^l >= vlo
        put(r0 + 3, isl(i) + 3, np.eye(3))
        lba += [np.full(3, -np.inf), vlo]
        uba += [vhi, np.full(3, np.inf)]
    A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(nxt + nst, nz))

    lbx, ubx = np.full(nz, -np.inf), np.full(nz, np.inf)
    hlo, hhi = qp.hard_bounds_dev()
    for i in range(1, N + 1):
        lbx[ix(i) + np.array(HARD_IDX)] = hlo
        ubx[ix(i) + np.array(HARD_IDX)] = hhi
    lbx[nxt + nut:] = 0.0
    return H, g, A, np.concatenate(lba), np.concatenate(uba), lbx, ubx


def solve_osqp(qp: PlannerQP, eps=1e-10, max_iter=OSQP_MAX_ITER, escalate=True):
    """Exact problem (explicit slacks) as one sparse QP (see sparse_qp), solved by
    casadi.conic(..., 'osqp', ...) with eps_abs = eps_rel = eps, polishing on, max_iter,
    verbose off.  If escalate and OSQP does not report 'solved' (so it did not polish), it is
    re-run with eps x10, x100, ... up to OSQP_EPS_MAX (see the note at OSQP_MAX_ITER).

    Returns (xi_abs (N+1,16) incl. xi_0, du (N,3), info): the states are OSQP's own primal
    variables (info['dyn_residual'] = max |xi_{i+1} - Aa xi_i - Ba du_i|).  info['status'] =
    OSQP status of the last attempt, 'eps_used', 'attempts' = [(eps, status, seconds)],
    't_wall_solver' = wall time of the last conic call [s] (includes CasADi's data transfer
    and OSQP's refactorisation; OSQP's own timers are not exposed), 't_wall_call' = all
    attempts, 'iterations' None (not reported by the plugin).
    """
    H, g, A, lba, uba, lbx, ubx = sparse_qp(qp)
    Hd, Ad = _dm(H), _dm(A)
    attempts, e = [], float(eps)
    while True:
        S = ca.conic("planner_osqp", "osqp", {"h": Hd.sparsity(), "a": Ad.sparsity()},
                     {"error_on_fail": False,
                      "osqp": {"eps_abs": e, "eps_rel": e, "polishing": True,
                               "max_iter": int(max_iter), "verbose": False}})
        t0 = time.perf_counter()
        res = S(h=Hd, g=g, a=Ad, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        t_call = time.perf_counter() - t0
        st = S.stats()
        attempts.append((e, st.get("return_status"), t_call))
        if st.get("return_status") == "solved" or not escalate or e * 10 > OSQP_EPS_MAX * 1.0001:
            break
        e *= 10
    z = np.asarray(res["x"]).ravel()
    N = qp.N
    xi = z[:NX * N].reshape(N, NX)
    du = z[NX * N:NX * N + NU * N].reshape(N, NU)
    it = st.get("iter_count")
    info = {"status": st.get("return_status"), "success": bool(st.get("success")),
            "iterations": it if isinstance(it, int) and it >= 0 else None,
            "t_wall_solver": t_call, "t_wall_call": sum(a[2] for a in attempts),
            "eps_used": e, "attempts": attempts,
            "slack": z[NX * N + NU * N:].reshape(N, NS)}
    return _finish(qp, xi, du, info)


# ---- 2. structured OCP QP, HPIPM ---------------------------------------------------------
def _dynamics_rows(A_d, B_d, N: int):
    """The equality rows x_{k+1} = A x_k + B u_k, k = 0..N-1, over the stacked [x_0; u_0; ...; x_N]
    (stage k at (nx + nu) k; the last stage's input is not a variable), as a sparse CSC matrix."""
    nx, nu = B_d.shape
    blk = nx + nu
    nz = blk * N + nx
    AB = np.hstack([A_d, B_d])
    A = sp.lil_matrix((nx * N, nz))
    for k in range(N):
        A[nx * k:nx * (k + 1), blk * k:blk * k + blk] = AB
        A[nx * k:nx * (k + 1), blk * (k + 1):blk * (k + 1) + nx] = -np.eye(nx)
    return A.tocsc()


def hpipm_qp(qp: PlannerQP, with_velocity=True):
    """HPIPM's structured form over z = [x_0 u_0 x_1 u_1 ... x_{N-1} u_{N-1} x_N]
    (x = 16 deviation states, u = du, 3).  Returns (H, g, A, lba, uba, lbx, ubx, opts).

    A holds only the dynamics rows Aa x_k + Ba u_k - x_{k+1} = 0 in stage order (ng = 0 at
    every stage); x_0 is fixed by lbx = ubx = xi0; the tilt/thrust bounds (and, if
    with_velocity, the velocity bounds as HARD bounds |xi_abs[5,6,7]| <= v_max) are simple
    bounds on x_1..x_N.  There are no slacks: the structured interface does not expose them.
    """
    N = qp.N
    blk = NX + NU
    ox = lambda k: blk * k                 # offset of x_k (k = 0..N); u_k follows at +16
    nz = blk * N + NX
    Hb = [sp.block_diag([qp.stage_Q(k), np.diag(qp.R)]) for k in range(N)]
    Hb[0] = sp.block_diag([np.zeros((NX, NX)), np.diag(qp.R)])   # stage 0 is fixed
    H = sp.block_diag(Hb + [qp.stage_Q(N)], format="csc")
    g = np.zeros(nz)
    for k in range(1, N + 1):
        g[ox(k):ox(k) + NX] = qp.stage_q(k)
    A = _dynamics_rows(qp.Aa, qp.Ba, N)
    lba = uba = -np.tile(qp.affine(), N)             # Aa x_k + Ba u_k - x_{k+1} = -e
    lbx, ubx = np.full(nz, -np.inf), np.full(nz, np.inf)
    lbx[:NX] = ubx[:NX] = qp.xi0
    hlo, hhi = qp.hard_bounds_dev()
    vlo, vhi = qp.vel_bounds_dev()
    for k in range(1, N + 1):
        lbx[ox(k) + np.array(HARD_IDX)] = hlo
        ubx[ox(k) + np.array(HARD_IDX)] = hhi
        if with_velocity:
            lbx[ox(k) + np.array(VEL_IDX)] = vlo
            ubx[ox(k) + np.array(VEL_IDX)] = vhi
    opts = dict(HPIPM_OPTIONS, N=N, nx=[NX] * (N + 1), nu=[NU] * N + [0], ng=[0] * (N + 1))
    return H, g, A, lba, uba, lbx, ubx, opts


def solve_hpipm(qp: PlannerQP, with_velocity=True):
    """Structured problem through casadi.conic(..., 'hpipm', ...) (options HPIPM_OPTIONS plus
    N, nx = [16]*(N+1), nu = [3]*N + [0], ng = [0]*(N+1)).

    The velocity bounds are HARD here (or dropped with with_velocity=False), so the result
    equals the exact soft-constrained optimum only when no velocity bound is active at the
    exact optimum (then the hard and soft problems have the same solution).  If the exact
    optimum needs slack, the hard problem has a different optimum or is infeasible
    (info['success'] False).
    Returns (xi_abs (N+1,16) incl. xi_0, du (N,3), info) with info['t_wall_solver'] =
    stats 't_wall_solver' (HPIPM's IPM alone), 'iterations' = stats 'iter_count',
    'status' = stats 'return_status' (0 = solved).
    """
    H, g, A, lba, uba, lbx, ubx, opts = hpipm_qp(qp, with_velocity)
    Hd, Ad = _dm(H), _dm(A)
    S = ca.conic("planner_hpipm", "hpipm", {"h": Hd.sparsity(), "a": Ad.sparsity()}, opts)
    t0 = time.perf_counter()
    res = S(h=Hd, g=g, a=Ad, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
    t_call = time.perf_counter() - t0
    st = S.stats()
    z = np.asarray(res["x"]).ravel()
    N = qp.N
    blk = NX + NU
    xi = np.vstack([z[blk * k:blk * k + NX] for k in range(1, N + 1)])
    du = np.vstack([z[blk * k + NX:blk * (k + 1)] for k in range(N)])
    info = {"status": st.get("return_status"), "success": bool(st.get("success")),
            "iterations": st.get("iter_count"), "t_wall_solver": st.get("t_wall_solver"),
            "t_wall_call": t_call, "with_velocity": with_velocity}
    return _finish(qp, xi, du, info)


# ---- 3. condensed QP, DAQP ---------------------------------------------------------------
def condensed(qp: PlannerQP):
    """Prediction matrices: X = Phi xi0 + G U (+ c with a disturbance: c_{i+1} = sum_{k<=i} Aa^k e,
    free_response) with X = [xi_1..xi_N] (16N), U = [du_0..] (3N).

    Returns (Phi (16N,16), G (16N,3N)); block (i,j) of G (stage i+1, input j) = Aa^(i-j) Ba.
    """
    N = qp.N
    P = [qp.Ba]                            # P[m] = Aa^m Ba
    Phi = np.empty((NX * N, NX))
    Ap = np.eye(NX)
    for i in range(N):
        Ap = qp.Aa @ Ap
        Phi[NX * i:NX * (i + 1)] = Ap
        if i:
            P.append(qp.Aa @ P[-1])
    G = np.zeros((NX * N, NU * N))
    for i in range(N):
        for j in range(i + 1):
            G[NX * i:NX * (i + 1), NU * j:NU * (j + 1)] = P[i - j]
    return Phi, G


def free_response(qp: PlannerQP) -> np.ndarray:
    """(16N,) the states xi_1..xi_N with du = 0 (deviation): Phi xi0 plus the disturbance's c."""
    X = np.empty((qp.N, NX))
    x = qp.xi0.copy()
    for i in range(qp.N):
        x = qp.Aa @ x + qp.affine()
        X[i] = x
    return X.ravel()


def dense_qp(qp: PlannerQP):
    """Condensed exact problem over z = [s_1..s_N (6N), du_0..du_{N-1} (3N)] (slacks first so
    that s >= 0 are DAQP simple bounds).  Returns (H, f, A, bupper, blower, ns): minimise
    1/2 z'Hz + f'z s.t. the first ns entries of (blower, bupper) bound z[:ns] and the rest
    bound A z: 3N hard rows (tilt, tilt, thrust per stage), 3N upper soft rows
    G_v U - s^u <= v_max - h - Phi_v xi0, 3N lower soft rows G_v U + s^l >= -v_max - h - ...
    """
    N = qp.N
    Phi, G = condensed(qp)
    Qb = sp.block_diag([qp.stage_Q(i) for i in range(1, N + 1)]).toarray()
    qb = np.concatenate([qp.stage_q(i) for i in range(1, N + 1)])
    X0 = Phi @ qp.xi0 if qp.e is None else free_response(qp)
    nu_t, ns_t = NU * N, NS * N
    Hu = G.T @ Qb @ G + np.diag(np.tile(qp.R, N))
    H = np.zeros((ns_t + nu_t, ns_t + nu_t))
    H[:ns_t, :ns_t] = qp.rho * np.eye(ns_t)
    H[ns_t:, ns_t:] = 0.5 * (Hu + Hu.T)
    f = np.concatenate([np.zeros(ns_t), G.T @ (Qb @ X0 + qb)])

    stage_rows = lambda idx: np.array([NX * i + k for i in range(N) for k in idx])
    rh, rv = stage_rows(HARD_IDX), stage_rows(VEL_IDX)
    hlo, hhi = qp.hard_bounds_dev()
    vlo, vhi = qp.vel_bounds_dev()
    A_hard = np.hstack([np.zeros((3 * N, ns_t)), G[rh]])
    Su = np.zeros((3 * N, ns_t))           # picks s^u_{i,k} for row (i,k)
    Sl = np.zeros((3 * N, ns_t))
    for i in range(N):
        for k in range(3):
            Su[3 * i + k, NS * i + k] = 1.0
            Sl[3 * i + k, NS * i + 3 + k] = 1.0
    A_up = np.hstack([-Su, G[rv]])
    A_lo = np.hstack([Sl, G[rv]])
    A = np.vstack([A_hard, A_up, A_lo])
    big = 1e30                             # DAQP's infinity
    bupper = np.concatenate([np.full(ns_t, big), np.tile(hhi, N) - X0[rh],
                             np.tile(vhi, N) - X0[rv], np.full(3 * N, big)])
    blower = np.concatenate([np.zeros(ns_t), np.tile(hlo, N) - X0[rh],
                             np.full(3 * N, -big), np.tile(vlo, N) - X0[rv]])
    return H, f, A, bupper, blower, ns_t


def solve_dense(qp: PlannerQP, primal_tol=1e-12):
    """Condensed exact problem (du and slacks as variables) solved by daqp.solve with
    primal_tol = 1e-12.  Only for N <= 60 (dense matrices).  Returns (xi_abs (N+1,16) incl.
    xi_0, du (N,3), info); info['t_wall_solver'] = DAQP's reported solve_time,
    'iterations' = DAQP's iteration count, 'status' = DAQP exitflag (1 = optimal)."""
    import daqp
    if qp.N > 60:
        raise ValueError("solve_dense is meant for N <= 60")
    H, f, A, bu, bl, ns_t = dense_qp(qp)
    sense = np.zeros(bu.size, dtype=np.int32)
    t0 = time.perf_counter()
    z, _, flag, dinfo = daqp.solve(H, f, A, bu, bl, sense, primal_tol=primal_tol)
    t_call = time.perf_counter() - t0
    N = qp.N
    du = np.asarray(z[ns_t:]).reshape(N, NU)
    xi_abs = rollout(qp, du)
    info = {"status": int(flag), "success": flag == 1, "iterations": dinfo.get("iterations"),
            "t_wall_solver": dinfo.get("solve_time"), "t_wall_call": t_call,
            "slack": np.asarray(z[:ns_t]).reshape(N, NS)}
    return _finish(qp, xi_abs[1:] - qp.xi_h, du, info)


# ---- 4. the independent blocks -----------------------------------------------------------
@dataclass
class BlockQP:
    """One independent block of a PlannerQP: a connected component of the coupling graph of its
    states and inputs (coupled by Aa, Ba or the tracking Hessian Cy' W Cy; every bound and R
    touch one variable).  The QP is the sum of its blocks' QPs, each over its own states and
    inputs alone.  Shapes (nx states, nu inputs of the block, N stages):

    states (nx,) int: indices into the augmented state (ascending); inputs (nu,) int: into du.
    A (nx,nx), B (nx,nu): the rows and columns of Aa, Ba.  Q (nx,nx): Cy' W Cy restricted
    (stage i's Hessian is w_i Q).  q (N+1,nx): stage i's gradient at xi = 0 (qp.stage_q(i)
    restricted; row 0 unused).  R (nu,).  x0 (nx,): initial deviation state.
    hard_idx (local), hard_lo/hard_hi: deviation bounds of the block's tilt/thrust commands;
    vel_idx (local), vel_lo/vel_hi: the block's velocity components and their (soft) bounds.
    e (nx,): the block's rows of the dynamics' constant term (qp.affine(): zeros without d).
    """
    qp: PlannerQP
    states: np.ndarray
    inputs: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    q: np.ndarray
    R: np.ndarray
    x0: np.ndarray
    hard_idx: np.ndarray
    hard_lo: np.ndarray
    hard_hi: np.ndarray
    vel_idx: np.ndarray
    vel_lo: np.ndarray
    vel_hi: np.ndarray
    e: np.ndarray

    @property
    def nx(self) -> int:
        return int(self.states.size)

    @property
    def nu(self) -> int:
        return int(self.inputs.size)


def split_blocks(qp: PlannerQP) -> list:
    """The independent blocks of qp (list of BlockQP, ordered by their smallest state index).

    The coupling graph has a node per augmented state (16) and per input (3); an edge joins two
    variables wherever Aa, Ba or Cy' W Cy has a nonzero between them (exact zeros decide: at
    hover the x, y and z axes decouple exactly).  Its connected components (scipy.sparse.csgraph)
    are the blocks.  Raises ValueError if the blocks do not reproduce qp exactly (an entry of
    Aa, Ba or Cy' W Cy outside every block) or if a block has no input."""
    Qf = (qp.Cy.T * qp.W) @ qp.Cy
    n = NX + NU
    G = np.zeros((n, n), dtype=bool)
    G[:NX, :NX] = (qp.Aa != 0) | (qp.Aa.T != 0) | (Qf != 0)
    G[:NX, NX:] = qp.Ba != 0
    G[NX:, :NX] = G[:NX, NX:].T
    ncomp, label = scipy.sparse.csgraph.connected_components(sp.csr_matrix(G), directed=False)
    groups = sorted((np.flatnonzero(label == c) for c in range(ncomp)), key=lambda g: g[0])
    hlo, hhi = qp.hard_bounds_dev()
    vlo, vhi = qp.vel_bounds_dev()
    out = []
    cover_x, cover_u = np.zeros((NX, NX), bool), np.zeros((NX, NU), bool)
    for g in groups:
        st = g[g < NX]
        inp = g[g >= NX] - NX
        if st.size == 0 or inp.size == 0:
            raise ValueError(f"block {g.tolist()} has no state or no input")
        cover_x[np.ix_(st, st)] = True
        cover_u[np.ix_(st, inp)] = True
        loc = {int(s): j for j, s in enumerate(st)}
        hk = [k for k, s in enumerate(HARD_IDX) if s in loc]
        vk = [k for k, s in enumerate(VEL_IDX) if s in loc]
        q = np.zeros((qp.N + 1, st.size))
        for i in range(1, qp.N + 1):
            q[i] = qp.stage_q(i)[st]
        out.append(BlockQP(
            qp=qp, states=st, inputs=inp, A=qp.Aa[np.ix_(st, st)].copy(), B=qp.Ba[np.ix_(st, inp)].copy(),
            Q=Qf[np.ix_(st, st)].copy(), q=q, R=qp.R[inp].copy(), x0=qp.xi0[st].copy(),
            hard_idx=np.array([loc[HARD_IDX[k]] for k in hk], dtype=int), hard_lo=hlo[hk], hard_hi=hhi[hk],
            vel_idx=np.array([loc[VEL_IDX[k]] for k in vk], dtype=int), vel_lo=vlo[vk], vel_hi=vhi[vk],
            e=qp.affine()[st].copy()))
    # the decomposition is exact: nothing of Aa, Ba, Cy' W Cy lies outside the blocks
    if np.any(qp.Aa[~cover_x] != 0) or np.any(Qf[~cover_x] != 0) or np.any(qp.Ba[~cover_u] != 0):
        raise ValueError("the blocks do not cover every coupling of the QP")
    return out


def _assemble(qp: PlannerQP, blocks, parts):
    """Block solutions [(x (N+1,nx) deviation incl. x_0, u (N,nu))] -> (xi_dev (N,16) of stages
    1..N, du (N,3)) of the whole problem."""
    xi = np.full((qp.N + 1, NX), np.nan)
    du = np.full((qp.N, NU), np.nan)
    for b, (x, u) in zip(blocks, parts):
        xi[:, b.states] = x
        du[:, b.inputs] = u
    return xi[1:], du


def _sum_info(binfo, **extra):
    info = {"status": [i["status"] for i in binfo], "success": all(i["success"] for i in binfo),
            "iterations": max(i["iterations"] for i in binfo) if all(i["iterations"] is not None for i in binfo)
            else None,
            "t_wall_solver": sum(i["t_wall_solver"] for i in binfo), "t_wall_call": sum(i["t_wall_call"] for i in binfo),
            "blocks": binfo}
    info.update(extra)
    return info


def hpipm_block_qp(b: BlockQP, with_velocity=True):
    """One block in HPIPM's structured form over z = [x_0 u_0 x_1 u_1 ... x_{N-1} u_{N-1} x_N]
    (as hpipm_qp for the whole problem: x_0 fixed by its bounds, the dynamics as the only
    rows of A, the tilt/thrust bounds and, if with_velocity, the velocity bounds as HARD simple
    bounds on x_1..x_N).  Returns (H, g, A, lba, uba, lbx, ubx, opts) with opts = HPIPM_OPTIONS
    plus N, nx = [nx]*(N+1), nu = [nu]*N + [0], ng = [0]*(N+1)."""
    qp, nx, nu, N = b.qp, b.nx, b.nu, b.qp.N
    blk = nx + nu
    ox = lambda k: blk * k
    nz = blk * N + nx
    Hb = [sp.block_diag([qp.w[k] * b.Q, np.diag(b.R)]) for k in range(N)]
    Hb[0] = sp.block_diag([np.zeros((nx, nx)), np.diag(b.R)])   # stage 0 is fixed
    H = sp.block_diag(Hb + [qp.w[N] * b.Q], format="csc")
    g = np.zeros(nz)
    for k in range(1, N + 1):
        g[ox(k):ox(k) + nx] = b.q[k]
    A = _dynamics_rows(b.A, b.B, N)
    lba = uba = -np.tile(b.e, N)                     # A x_k + B u_k - x_{k+1} = -e
    lbx, ubx = np.full(nz, -np.inf), np.full(nz, np.inf)
    lbx[:nx] = ubx[:nx] = b.x0
    for k in range(1, N + 1):
        lbx[ox(k) + b.hard_idx] = b.hard_lo
        ubx[ox(k) + b.hard_idx] = b.hard_hi
        if with_velocity:
            lbx[ox(k) + b.vel_idx] = b.vel_lo
            ubx[ox(k) + b.vel_idx] = b.vel_hi
    opts = dict(HPIPM_OPTIONS, N=N, nx=[nx] * (N + 1), nu=[nu] * N + [0], ng=[0] * (N + 1))
    return H, g, A, lba, uba, lbx, ubx, opts


def solve_hpipm_blocks(qp: PlannerQP, with_velocity=True):
    """Each block of split_blocks(qp) as its own OCP-structured QP (hpipm_block_qp) through
    casadi.conic(..., 'hpipm', ...) with HPIPM_OPTIONS, one solver per block, solved one after the
    other.  As in solve_hpipm the velocity bounds are hard (or dropped): the result is the exact
    optimum only when no velocity bound is active there.  Returns (xi_abs (N+1,16) incl. xi_0,
    du (N,3), info): info['blocks'][b] = {'states', 'inputs', 'status' (stats return_status,
    0 = solved), 'success', 'iterations' (iter_count), 't_wall_solver' (HPIPM's IPM alone [s]),
    't_wall_call' [s]}; info['t_wall_solver'] and 't_wall_call' are their sums."""
    blocks = split_blocks(qp)
    parts, binfo = [], []
    N = qp.N
    for b in blocks:
        H, g, A, lba, uba, lbx, ubx, opts = hpipm_block_qp(b, with_velocity)
        Hd, Ad = _dm(H), _dm(A)
        S = ca.conic(f"planner_hpipm_block{len(parts)}", "hpipm", {"h": Hd.sparsity(), "a": Ad.sparsity()}, opts)
        t0 = time.perf_counter()
        res = S(h=Hd, g=g, a=Ad, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        t_call = time.perf_counter() - t0
        st = S.stats()
        z = np.asarray(res["x"]).ravel()
        blk = b.nx + b.nu
        x = np.vstack([z[blk * k:blk * k + b.nx] for k in range(N + 1)])
        u = np.vstack([z[blk * k + b.nx:blk * (k + 1)] for k in range(N)])
        parts.append((x, u))
        binfo.append({"states": b.states.tolist(), "inputs": b.inputs.tolist(), "status": st.get("return_status"),
                      "success": bool(st.get("success")), "iterations": st.get("iter_count"),
                      "t_wall_solver": st.get("t_wall_solver"), "t_wall_call": t_call})
    xi, du = _assemble(qp, blocks, parts)
    return _finish(qp, xi, du, _sum_info(binfo, with_velocity=with_velocity))


def piqp_block_qp(b: BlockQP):
    """One block's exact problem (soft velocity bounds with explicit slacks) in piqp's form
    min 1/2 z'Pz + c'z s.t. A z = bv, h_l <= G z <= h_u, x_l <= z <= x_u, over the stage-ordered
    z = [u_0, x_1, s_1, u_1, x_2, s_2, ..., u_{N-1}, x_N, s_N] (s_i: nv upper then nv lower
    slacks of the block's nv velocity components at stage i).  A: x_{i+1} - A x_i - B u_i = e
    (x_0 and the constant term e to the right-hand side); G: per stage the nv rows x_v - s^u <= vhi and the nv rows
    x_v + s^l >= vlo; the tilt/thrust bounds and s >= 0 are simple bounds.
    Returns (P, c, A, bv, G, h_l, h_u, x_l, x_u, layout) with layout = (offset of u_i,
    offset of x_{i+1}, offset of s_{i+1}, stage size) for unpacking."""
    qp, nx, nu, N = b.qp, b.nx, b.nu, b.qp.N
    nv = b.vel_idx.size
    ns = 2 * nv
    stg = nu + nx + ns
    ou = lambda i: stg * i                 # u_i, i = 0..N-1
    ox = lambda i: stg * (i - 1) + nu      # x_i, i = 1..N
    osl = lambda i: stg * (i - 1) + nu + nx
    nz = stg * N
    P = sp.block_diag([sp.block_diag([np.diag(b.R), qp.w[i + 1] * b.Q, qp.rho * np.eye(ns)]) for i in range(N)],
                      format="csc")
    c = np.zeros(nz)
    for i in range(1, N + 1):
        c[ox(i):ox(i) + nx] = b.q[i]
    rows, cols, vals = [], [], []

    def put(r0, c0, M):
        M = sp.coo_matrix(M)
        rows.append(M.row + r0), cols.append(M.col + c0), vals.append(M.data)

    for i in range(N):
        put(nx * i, ox(i + 1), np.eye(nx))
        put(nx * i, ou(i), -b.B)
        if i > 0:
            put(nx * i, ox(i), -b.A)
    A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nx * N, nz))
    bv = np.concatenate([b.A @ b.x0, np.zeros(nx * (N - 1))]) + np.tile(b.e, N)   # x_{i+1} - A x_i - B u_i = e
    rows, cols, vals = [], [], []
    sel = np.zeros((nv, nx))
    sel[range(nv), b.vel_idx] = 1.0
    h_l, h_u = [], []
    for i in range(1, N + 1):
        r0 = ns * (i - 1)
        put(r0, ox(i), sel)
        put(r0, osl(i), -np.eye(nv))
        put(r0 + nv, ox(i), sel)
        put(r0 + nv, osl(i) + nv, np.eye(nv))
        h_l += [np.full(nv, -np.inf), b.vel_lo]
        h_u += [b.vel_hi, np.full(nv, np.inf)]
    if nv:
        G = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(ns * N, nz))
        h_l, h_u = np.concatenate(h_l), np.concatenate(h_u)
    else:
        G, h_l, h_u = None, None, None
    x_l, x_u = np.full(nz, -np.inf), np.full(nz, np.inf)
    for i in range(1, N + 1):
        x_l[ox(i) + b.hard_idx] = b.hard_lo
        x_u[ox(i) + b.hard_idx] = b.hard_hi
        x_l[osl(i):osl(i) + ns] = 0.0
    return P, c, A, bv, G, h_l, h_u, x_l, x_u, (ou, ox, osl, stg)


def solve_piqp_blocks(qp: PlannerQP, eps_abs: float, eps_rel: float, eps_gap_abs: float, eps_gap_rel: float,
                      kkt_solver: str = "sparse_ldlt", max_iter: int = 250, solvers: list | None = None):
    """Each block's exact problem (piqp_block_qp: slacks explicit, so the velocity bounds are
    soft as in the planner's problem) solved by piqp.SparseSolver (the `piqp` package) with
    eps_abs, eps_rel (primal and dual residuals), eps_duality_gap_abs / _rel, the KKT backend
    kkt_solver ('sparse_ldlt' or 'sparse_multistage', a name of piqp.KKTSolver) and timings on.
    eps_gap_abs may be a callable of the block's count of bound rows, two per bounded component
    (tilt/thrust command, velocity) and stage 1..N (then an average complementarity bound times
    that count; piqp's own rows s >= 0 are not counted).  Returns (xi_abs (N+1,16) incl. xi_0, du (N,3),
    info): info['blocks'][b] = {'states', 'inputs', 'status' (piqp status name), 'success',
    'iterations', 't_wall_solver' (piqp's solve_time [s], the iterations; setup excluded),
    't_setup' (piqp's setup_time [s]: scaling, symbolic and first factorization; 0 when updated),
    't_update' (piqp's update_time [s] when updated, else 0), 't_wall_call' (setup or update and
    solve, measured here [s])}.
    solvers: a list the caller keeps across calls on problems of one structure (the same blocks
    and sparsity, e.g. the same problem repeated): empty, it receives each block's solver after
    its setup; filled, each block's solver is given the new data by piqp's update (scaling and
    numeric factorization again, the symbolic analysis kept; the settings those of its setup) and
    solved from piqp's own start (no warm start: the same iterations as after a setup)."""
    import piqp
    blocks = split_blocks(qp)
    parts, binfo = [], []
    N = qp.N
    reuse = solvers is not None and len(solvers) == len(blocks)
    for k, b in enumerate(blocks):
        P, c, A, bv, G, h_l, h_u, x_l, x_u, (ou, ox, osl, stg) = piqp_block_qp(b)
        m_rows = 2 * (b.hard_idx.size + b.vel_idx.size) * N
        if reuse:
            solver = solvers[k]
            s = solver.settings
            t0 = time.perf_counter()
            solver.update(P=P, c=c, A=A, b=bv, G=G, h_l=h_l, h_u=h_u, x_l=x_l, x_u=x_u)
        else:
            solver = piqp.SparseSolver()
            s = solver.settings
            s.eps_abs, s.eps_rel = float(eps_abs), float(eps_rel)
            s.eps_duality_gap_abs = float(eps_gap_abs(m_rows) if callable(eps_gap_abs) else eps_gap_abs)
            s.eps_duality_gap_rel = float(eps_gap_rel)
            s.kkt_solver = getattr(piqp.KKTSolver, kkt_solver)
            s.max_iter = int(max_iter)
            s.compute_timings = True
            s.verbose = False
            t0 = time.perf_counter()
            solver.setup(P, c, A, bv, G, h_l, h_u, x_l, x_u)
            if solvers is not None:
                solvers.append(solver)
        status = solver.solve()
        t_call = time.perf_counter() - t0
        z = np.asarray(solver.result.x)
        inf = solver.result.info
        x = np.vstack([b.x0] + [z[ox(i):ox(i) + b.nx] for i in range(1, N + 1)])
        u = np.vstack([z[ou(i):ou(i) + b.nu] for i in range(N)])
        parts.append((x, u))
        binfo.append({"states": b.states.tolist(), "inputs": b.inputs.tolist(), "status": status.name,
                      "success": status == piqp.PIQP_SOLVED, "iterations": int(inf.iter),
                      "t_wall_solver": float(inf.solve_time), "t_setup": 0.0 if reuse else float(inf.setup_time),
                      "t_update": float(inf.update_time) if reuse else 0.0, "t_wall_call": t_call, "eps_duality_gap_abs": s.eps_duality_gap_abs, "bound_rows": m_rows})
    xi, du = _assemble(qp, blocks, parts)
    return _finish(qp, xi, du, _sum_info(binfo, kkt_solver=kkt_solver,
                                         t_setup=sum(i["t_setup"] for i in binfo)))


# ---- self-check --------------------------------------------------------------------------
def _diff(a, b):
    """Max abs differences (trajectory, du) between two solver outputs."""
    return float(np.abs(a[0] - b[0]).max()), float(np.abs(a[1] - b[1]).max())


def _report(name, out, qp):
    i = out[2]
    print(f"  {name:<22s} status={i['status']!s:<8} iters={i['iterations']!s:<6} "
          f"t_solver={i['t_wall_solver'] * 1e3 if i['t_wall_solver'] is not None else float('nan'):9.3f} ms  "
          f"t_call={i['t_wall_call'] * 1e3:9.3f} ms  J={i['objective']:.10g}  "
          f"max|v|-vmax={max_velocity_violation(qp, out[0]):+.4f} m/s dyn_res={i['dyn_residual']:.1e}")


def _hpipm_option_findings():
    print("HPIPM plugin options (casadi %s):" % ca.__version__)
    print("  top level: N, nx (len N+1), nu (len N+1 with trailing 0; doc says N but code "
          "asserts N+1), ng (len N+1), inf (default 1e8), hpipm (dict)")
    print("  'hpipm' dict: mode, mu0, alpha_min, res_g_max, res_b_max, res_d_max, res_m_max, "
          "iter_max, stat_max, pred_corr, cond_pred_corr, itref_pred_max, itref_corr_max, "
          "reg_prim, lq_fact, lam_min, t_min, warm_start, abs_form, comp_dual_sol_eq, "
          "comp_res_exit")
    for bad in ("tol_stat", "split_step"):
        try:
            H = ca.DM(sp.csc_matrix(np.eye(3)))
            A = ca.DM(sp.csc_matrix(np.array([[1.0, 1.0, -1.0]])))
            ca.conic("probe", "hpipm", {"h": H.sparsity(), "a": A.sparsity()},
                     {"N": 1, "nx": [1, 1], "nu": [1, 0], "ng": [0, 0], "hpipm": {bad: 1}})
            print(f"  '{bad}': accepted")
        except RuntimeError as e:
            print(f"  '{bad}': rejected ({str(e).strip().splitlines()[-1].split(':')[-1].strip()})")
    print("  used:", HPIPM_OPTIONS)


def _main():
    from codegen.generator.config import load_default
    cfg = load_default()
    xi_h = np.concatenate(hover_point(cfg))
    e5 = np.eye(NX)[5]
    _hpipm_option_findings()

    wp = np.array([[0.5, 5.0, 0.0, -2.0], [1.2, 5.0, 5.0, -2.0], [1.9, 10.0, 5.0, -2.0]])
    wp_far = np.array([[1.0, 20.0, 0.0, -2.0], [1.9, 30.0, 0.0, -2.0]])
    cases = (("hover start, 3 waypoints", xi_h.copy(), wp),
             ("initial vx = 11 m/s, 3 waypoints", xi_h + 11.0 * e5, wp),
             ("initial vx = 9 m/s, far waypoints (hard-v problem feasible)", xi_h + 9.0 * e5,
              wp_far))
    for title, xi0, w in cases:
        qp = build(cfg, xi0, w, 40)
        print(f"\nN = 40, {title}:")
        o = solve_osqp(qp)
        d = solve_dense(qp)
        h = solve_hpipm(qp)
        h0 = solve_hpipm(qp, with_velocity=False)
        for name, r in (("osqp", o), ("dense/daqp", d), ("hpipm (v hard)", h),
                        ("hpipm (no v bound)", h0)):
            _report(name, r, qp)
        print("  osqp attempts (eps, status, s): "
              + ", ".join(f"({a:.0e}, {b}, {c:.2f})" for a, b, c in o[2]["attempts"]))
        print(f"  max slack: osqp {o[2]['slack'].max():.6f}, daqp {d[2]['slack'].max():.6f} m/s;"
              f" tilt bound active: {bool(np.any(np.abs(d[0][1:, 13:15]) > qp.hard_hi[0] - 1e-6))}")
        print("  max|dxi_abs|, max|ddu|:  osqp-daqp %.2e %.2e" % _diff(o, d))
        for name, r in (("hpipm(v hard)-daqp", h), ("hpipm(no v)-daqp", h0)):
            print("                           %s %.2e %.2e" % (name, *_diff(r, d)))

    # N = 300: waypoints every 1.5 s with 5 m steps alternately in x and y
    N = 300
    t_k = np.arange(0.5, N * cfg.planner.sampling_time, 1.5)
    steps = np.array([[5.0, 0.0] if k % 2 == 0 else [0.0, 5.0] for k in range(t_k.size)])
    wp300 = np.column_stack([t_k, np.cumsum(steps, axis=0), np.full(t_k.size, -2.0)])
    qp = build(cfg, xi_h, wp300, N)
    print(f"\nN = 300 ({t_k.size} waypoints every 1.5 s, 5 m steps), hover start:")
    os_ = [solve_osqp(qp) for _ in range(3)]
    hs = [solve_hpipm(qp) for _ in range(5)]
    for r in os_:
        _report("osqp", r, qp)
    for r in hs:
        _report("hpipm (v hard)", r, qp)
    print("  median t_wall_solver: osqp %.1f ms, hpipm %.1f ms"
          % (1e3 * np.median([r[2]["t_wall_solver"] for r in os_]),
             1e3 * np.median([r[2]["t_wall_solver"] for r in hs])))
    print("  max|dxi_abs|, max|ddu| osqp-hpipm %.2e %.2e" % _diff(os_[0], hs[0]))


if __name__ == "__main__":
    _main()
