"""The generated MPCC planner against independent solvers (DAQP dense, HPIPM and OSQP through
CasADi, see planner_reference.py), the weight formula, bad input, the cap path and linearity."""
import json
import tomllib

import numpy as np
import pytest

from codegen.references import planner as ref
from codegen import generator
from codegen.generator import config
from codegen.host import build as cbuild
from codegen.host.handles import Planner
from codegen.generator import render_to_dir
from conftest import casadi_plugins


def cfg_with(**planner):
    raw = tomllib.loads(config.DEFAULT_CONFIG.read_text())
    raw["planner"].update(planner)
    return config.from_dict(raw)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A planner generated for N = 40 (small enough for the dense exact reference)."""
    p = generator.derive(cfg_with(horizon=40))
    gens = {prec: render_to_dir(p, prec, tmp_path_factory.mktemp(f"plan40_{prec}")) for prec in ("double", "float")}
    return p, gens


def square_waypoints(t0=0.5, dt=0.7, n=4):
    pts = [(0, 0), (5, 0), (5, 5), (0, 5), (0, 0), (5, 0)]
    return np.array([[t0 + dt * k, *pts[k], -2.0] for k in range(n)])


def hover_state(p):
    return np.concatenate([p.model.x_hover, p.model.u_hover])


CASES = {
    "square from hover": lambda p: (hover_state(p), square_waypoints()),
    "moving, swinging start": lambda p: (hover_state(p) + np.r_[0, 0, 0, 0.2, -0.1, 2.0, -1.0, 0.5, 0.3, 0.0, 0.1,
                                                                 -0.05, 3.0, 0.1, -0.05, 2.0], square_waypoints(0.3, 0.5, 5)),
    "soft velocity row active": lambda p: (hover_state(p) + np.r_[0, 0, 0, 0, 0, 11.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
                                           np.array([[1.0, 12.0, 0.0, -2.0], [1.9, 14.0, 0.0, -2.0]])),
}


@pytest.mark.parametrize("case", list(CASES))
def test_against_dense_exact_solution(small, case):
    p, gens = small
    pl = Planner(gens["double"])
    xi0, wp = CASES[case](p)
    st, it = pl.solve(xi0, wp)
    assert st == 0, pl.status_names[st]
    qp = ref.build(json.loads((gens["double"] / "manifest.json").read_text()), xi0, wp, 40)
    xi_ref, du_ref, info = ref.solve_dense(qp)
    assert info["status"] == 1
    # double: the interior point stops at a relative tolerance of 1e-10; the trajectory then
    # agrees with the exact active-set solution to ~1e-8 (the bound is 1e-5)
    assert np.abs(pl.traj - xi_ref).max() <= 1e-5
    assert np.abs(pl.du - du_ref).max() <= 1e-5
    if case == "soft velocity row active":
        assert ref.max_velocity_violation(qp, xi_ref) > 1e-3     # the soft row really is active
    # the objective is optimal: not above the reference's beyond round-off
    assert ref.objective(qp, pl.traj, pl.du) <= info["objective"] * (1 + 1e-9) + 1e-9


@casadi_plugins
def test_against_hpipm_and_osqp_at_full_horizon(problem, gen_dirs):
    pl = Planner(gen_dirs["double"])
    xi0 = hover_state(problem)
    wp = np.array([[1.0, 0, 0, -2], [3.0, 5, 0, -2], [5.0, 5, 5, -2], [7.0, 0, 5, -2], [9.0, 0, 0, -2],
                   [11.0, 5, 0, -2], [13.0, 5, 5, -2]])
    st, it = pl.solve(xi0, wp)
    assert st == 0
    qp = ref.build(json.loads((gen_dirs["double"] / "manifest.json").read_text()), xi0, wp, 300)
    xi_h, du_h, info_h = ref.solve_hpipm(qp)
    assert ref.max_velocity_violation(qp, xi_h) < 0      # no velocity row active: hard = soft
    assert np.abs(pl.traj - xi_h).max() <= 1e-5
    xi_o, du_o, info_o = ref.solve_osqp(qp)
    # OSQP (ADMM, eps 1e-10, polished) agrees less tightly on a 5400-variable problem
    assert np.abs(pl.traj - xi_o).max() <= 1e-4


def test_float_against_double(small):
    """float: the interior point stops when its own float32 residuals reach 2e-5 relative; on
    this problem (position weights 10, cost scale 1e4 on altitude) that is a plan within 0.1 %
    of the optimal cost, whose trajectory may still differ from the double plan where the cost
    is flat.  Measured: cost +0.086 % and 0.24 m on the payload in the hardest case (moving,
    swinging start), 1.3e-3 m and 4e-6 m in the others."""
    p, gens = small
    d, f = Planner(gens["double"]), Planner(gens["float"])
    man = json.loads((gens["double"] / "manifest.json").read_text())
    for case in CASES:
        xi0, wp = CASES[case](p)
        assert d.solve(xi0, wp)[0] == 0 and f.solve(xi0, wp)[0] == 0
        qp = ref.build(man, xi0, wp, 40)
        Jd, Jf = ref.objective(qp, d.traj, d.du), ref.objective(qp, f.traj, f.du)
        assert Jd * (1 - 1e-5) <= Jf <= Jd * (1 + 2e-3), (case, Jd, Jf)   # below: float round-off on the bounds
        assert np.abs(d.payload - f.payload).max() <= 0.3
        # the float plan satisfies the hard bounds and its own dynamics
        assert np.all(np.abs(f.traj[1:, 13:15]) <= 0.5 + 1e-5)
        assert np.abs(ref.rollout(qp, f.du) - f.traj).max() <= 1e-4


def test_weights_reproduce_the_formula(problem, gen_dirs):
    pl = Planner(gen_dirs["double"])
    wp = np.array([[0.4, 1, 2, -2], [1.0, 3, 4, -1], [2.5, -1, 0, -3], [2.6, 0, 0, -2], [9.0, 7, 7, -2]])
    assert pl.solve(hover_state(problem), wp)[0] == 0
    t = 0.05 * np.arange(301)
    w, k = ref.stage_weights(t, wp, 0.25)
    np.testing.assert_allclose(pl.weight, w, rtol=1e-13, atol=1e-300)
    np.testing.assert_array_equal(pl.ref, wp[k, 1:4])


@pytest.mark.parametrize("bad", ["empty", "too many", "not increasing", "equal times", "nan", "inf time"])
def test_bad_waypoints_leave_the_plan_intact(problem, gen_dirs, bad):
    pl = Planner(gen_dirs["double"])
    xi0 = hover_state(problem)
    assert pl.solve(xi0, square_waypoints())[0] == 0
    before = pl.output_snapshot()
    wp = square_waypoints()
    if bad == "empty":
        wp = np.zeros((0, 4))
    elif bad == "too many":
        wp = np.column_stack([0.1 * np.arange(1, 66), np.zeros((65, 2)), -2 * np.ones(65)])
    elif bad == "not increasing":
        wp[2, 0] = wp[1, 0] - 0.1
    elif bad == "equal times":
        wp[2, 0] = wp[1, 0]
    elif bad == "nan":
        wp[1, 2] = np.nan
    else:
        wp[3, 0] = np.inf
    assert pl.solve(xi0, wp)[0] == pl.lib.SP_PLAN_ERR_WAYPOINTS
    assert pl.output_snapshot() == before
    xi_bad = xi0.copy()
    xi_bad[4] = np.nan
    assert pl.solve(xi_bad, square_waypoints())[0] == pl.lib.SP_PLAN_ERR_INPUT
    assert pl.output_snapshot() == before


def test_iteration_cap_path(tmp_path):
    p = generator.derive(cfg_with(max_iterations=2))
    pl = Planner(render_to_dir(p, "double", tmp_path))
    st, it = pl.solve(hover_state(p), square_waypoints())
    assert st == pl.lib.SP_PLAN_ITER_LIMIT and it == 2
    assert np.all(np.isfinite(pl.traj)) and pl.out.status == st


def test_cost_linear_in_horizon(problem, gen_dirs, tmp_path):
    """Iterations do not grow with N and the memory grows linearly (time: see bench planner)."""
    p600 = generator.derive(cfg_with(horizon=600))
    g600 = render_to_dir(p600, "double", tmp_path)
    wp = np.array([[1.0 + 2 * k, 5.0 * (k % 2), 5.0 * ((k // 2) % 2), -2.0] for k in range(14)])
    pl300, pl600 = Planner(gen_dirs["double"]), Planner(g600)
    st3, it3 = pl300.solve(hover_state(problem), wp[wp[:, 0] < 15])
    st6, it6 = pl600.solve(hover_state(problem), wp)
    assert st3 == 0 and st6 == 0
    assert it6 <= it3 + 3
    m3 = json.loads((gen_dirs["double"] / "manifest.json").read_text())["memory"]["planner"]
    m6 = json.loads((g600 / "manifest.json").read_text())["memory"]["planner"]
    assert 1.95 < m6["total_bytes"] / m3["total_bytes"] < 2.05


@pytest.mark.parametrize("precision", ["double", "float"])
def test_memory_in_manifest_matches_c(gen_dirs, precision):
    man = json.loads((gen_dirs[precision] / "manifest.json").read_text())
    mem = man["memory"]["planner"]
    L = cbuild.Loaded(gen_dirs[precision], "sp_plan")
    assert mem["workspace_bytes"] == L.ffi.sizeof("sp_plan_workspace")
    assert mem["output_bytes"] == L.ffi.sizeof("sp_plan_output")
    assert mem["const_bytes"] == L.lib.sp_plan_const_bytes()
    assert man["memory"]["planner"]["total_bytes"] <= 1_000_000   # the goal: <= 1 MB in double


def test_open_loop_baseline_through_the_same_generator(default_cfg, tmp_path):
    """The OL plan of the whole square (dt 2 s, 9 waypoints, 21 s) from one long-horizon planner:
    the payload passes every waypoint within 0.3 m at its time (the weights peak there; measured
    0.07-0.17 m: 5 m steps in 2 s within the 0.5 rad tilt bound leave that much lag)."""
    from codegen.sim import waypoints as wpmod
    from codegen.sim.openloop import plan_open_loop
    wp = wpmod.builtin("square", 2.0)
    pl = plan_open_loop(default_cfg, wp, gen_dir=tmp_path)
    assert pl.N == int(np.ceil((wp[-1, 0] + 3.0) / 0.05))
    idx = np.rint(wp[:, 0] / 0.05).astype(int)
    err = np.linalg.norm(pl.payload[idx] - wp[:, 1:4], axis=1)
    assert err.max() <= 0.3, err
    assert np.abs(pl.traj[:, 13:15]).max() <= 0.5 + 1e-9


@pytest.mark.parametrize("precision", ["double", "float"])
def test_waypoints_beyond_reach(problem, gen_dirs, precision):
    """Waypoints no plan can reach (100 m, 1 km and 10 km away, 1 s apart): the planner's QP stays
    feasible (waypoints enter only the cost) and every solve returns OPTIMAL or ITER_LIMIT with a
    finite plan; OPTIMAL plans respect the tilt bound (to 1e-3 rad).  These need 45-75 iterations
    against the cap of 25 (sized for the M7's 1 s period): an ITER_LIMIT iterate is feasible in
    the hard rows only approximately (measured: 0.93 rad tilt against 0.5 at 1 km), and the MPC
    tracking it still commands inside its own hard bounds.  Afterwards a normal mission is
    planned to OPTIMAL with the same workspace."""
    from codegen.host.handles import Mpc
    from codegen.sim.closedloop import Plan
    pl, mpc = Planner(gen_dirs[precision]), Mpc(gen_dirs[precision])
    xi0 = hover_state(problem)
    bound = problem.cfg.planner.tilt_bound
    lo, hi = problem.mpc_qp.lo[:3], problem.mpc_qp.hi[:3]
    tol = (1e-9 if precision == "double" else 1e-6) * np.maximum(1.0, np.abs(hi))
    ts, N = problem.cfg.mpc.sampling_time, problem.cfg.mpc.horizon
    for dist in (1e2, 1e3, 1e4):
        wp = np.array([[1.0, dist, 0.0, -2.0], [2.0, dist, dist, -2.0], [3.0, 0.0, dist, dist]])
        st, _ = pl.solve(xi0, wp)
        assert st in (pl.lib.SP_PLAN_OPTIMAL, pl.lib.SP_PLAN_ITER_LIMIT), st
        assert np.all(np.isfinite(pl.traj)) and np.all(np.isfinite(pl.payload))
        if st == pl.lib.SP_PLAN_OPTIMAL:
            assert np.abs(pl.traj[:, 13:15]).max() <= bound + 1e-3
        plan = Plan(0.0, problem.cfg.planner.sampling_time, pl.payload.copy(), pl.traj[:, 13:16].copy())
        u_cmd, traj, st_m, _ = mpc.step(xi0[:13], xi0[13:16], plan.reference(ts * np.arange(1, N + 1)))
        assert np.all(np.isfinite(traj)) and np.all(traj[1:, 13:] >= lo - tol) and np.all(traj[1:, 13:] <= hi + tol)
    assert pl.solve(xi0, square_waypoints())[0] == pl.lib.SP_PLAN_OPTIMAL


@pytest.mark.parametrize("precision", ["double", "float"])
def test_a_failed_solve_leaves_the_workspace_usable(problem, gen_dirs, precision):
    """The fuzzers' finding: a solve from a huge finite start (phi_l = -3e302 in double, 1e30 in
    float) ends non-finite (ERR_NUMERIC), and every later solve with that workspace returned
    ERR_NUMERIC at iteration 0, because the first complementarity measure read the previous
    solve's search direction (0 * NaN).  Now the next solve from hover is OPTIMAL, equal to a
    solve with a fresh workspace."""
    pl, fresh = Planner(gen_dirs[precision]), Planner(gen_dirs[precision])
    xi0 = hover_state(problem)
    bad = xi0.copy()
    bad[4] = -3.08e302 if precision == "double" else 1e30
    st, _ = pl.solve(bad, square_waypoints())
    assert st == pl.lib.SP_PLAN_ERR_NUMERIC
    assert pl.solve(xi0, square_waypoints())[0] == pl.lib.SP_PLAN_OPTIMAL
    assert fresh.solve(xi0, square_waypoints())[0] == pl.lib.SP_PLAN_OPTIMAL
    np.testing.assert_array_equal(pl.traj, fresh.traj)


@pytest.mark.parametrize("offset", [[5.0, 0, 0], [0, 5.0, 0], [0, 0, 5.0], [10.0, 0, 0]])
def test_float_plan_from_an_offset_start_converges(problem, gen_dirs, offset):
    """The fuzzers' finding: from 5 m beside waypoints at the origin the float planner's dual
    residual stalled near 3e-4 against TOL x max(1, |linear term|) = TOL (the references are 0)
    and it ended in ERR_NUMERIC; the residual is now scaled by the quadratic gradient term too:
    OPTIMAL in 11-15 iterations, within 0.05 m of the double plan (measured 0.013 m)."""
    xi0 = hover_state(problem)
    xi0[0:3] += offset
    wp = np.array([[float(k), 0.0, 0.0, 0.0] for k in range(1, 7)])
    pf, pd = Planner(gen_dirs["float"]), Planner(gen_dirs["double"])
    assert pf.solve(xi0, wp)[0] == pf.lib.SP_PLAN_OPTIMAL
    assert pd.solve(xi0, wp)[0] == pd.lib.SP_PLAN_OPTIMAL
    assert np.linalg.norm(pf.payload - pd.payload, axis=1).max() < 0.05
