"""The solvers' C API contract on the paths the other tests do not take (found by mutation testing,
docs/verification.md): every pointer argument checked for NULL, the output's bookkeeping (work
counted per solve, n_active the working-set size, reserved fields zeroed), and sp_mpc_active_set's
optional multiplier output and capacity."""
import numpy as np
import pytest

from codegen.host.handles import Mpc, Planner
from codegen.sim import closedloop as cl


@pytest.fixture(scope="module")
def mpc_case(default_cfg, problem, gen_dirs):
    """QP instances of a closed loop with 5 m reference steps (its first second: the tilt bounds are
    reached), every 5th step."""
    wp = cl.square_waypoints(2.0, steps=2)
    rec = cl.run(default_cfg, cl.step_reference(wp), 3.0, problem=problem, gen_dir=gen_dirs["double"],
                 record_qp=True, seed=3)
    return Mpc(gen_dirs["double"]), [tuple(np.array(a, dtype=float) for a in inst) for inst in rec.qp_instances[::5]]


def test_mpc_null_pointers(mpc_case):
    mpc, cases = mpc_case
    ffi, lib = mpc.ffi, mpc.lib
    x, u, r = cases[0]
    mpc.step(x, u, r)                                   # fills mpc._x, _u, _r
    args = [mpc.mem, mpc.work, mpc._x, mpc._u, mpc._r, mpc.out]
    for k in range(len(args)):
        a = list(args)
        a[k] = ffi.NULL
        assert lib.sp_mpc_solve(*a) == lib.SP_MPC_ERR_NULL, k


def test_mpc_output_bookkeeping(mpc_case):
    """out->work is this solve's (not accumulated), out->n_active is the working-set size that
    sp_mpc_active_set lists, and the active set is returned with or without its multipliers and
    within any capacity (0 and negative: nothing written)."""
    mpc, cases = mpc_case
    ffi, lib = mpc.ffi, mpc.lib
    idx, side, lam = ffi.new("unsigned short[400]"), ffi.new("signed char[400]"), ffi.new("double[400]")
    seen_active = False
    for x, u, r in cases:
        mpc.step(x, u, r)
        n = lib.sp_mpc_active_set(mpc.mem, mpc.work, idx, side, lam, 400)
        assert n == mpc.out.n_active
        n_nolam = lib.sp_mpc_active_set(mpc.mem, mpc.work, idx, side, ffi.NULL, 400)
        assert n_nolam == n
        assert lib.sp_mpc_active_set(mpc.mem, mpc.work, idx, side, lam, 0) == 0
        assert lib.sp_mpc_active_set(mpc.mem, mpc.work, idx, side, lam, -1) == 0
        seen_active |= n > 0
    # a cold solve from an instance whose warm start is another's: the work of one solve only
    works = []
    for x, u, r in cases[:5]:
        lib.sp_mpc_init(mpc.mem)
        mpc.step(x, u, r)
        works.append(mpc.out.work)
        lib.sp_mpc_init(mpc.mem)
        mpc.step(x, u, r)
        assert mpc.out.work == works[-1]                # not accumulated across solves
    assert seen_active, "no instance with an active constraint: the check above saw nothing"


def test_planner_null_pointers_and_output_fields(gen_dirs):
    pl = Planner(gen_dirs["double"])
    ffi, lib = pl.ffi, pl.lib
    wp = ffi.new("sp_plan_real[8]", [0.0, 0.0, 0.0, -2.0, 5.0, 1.0, 0.0, -2.0])
    xi = pl._xi
    for args in ((ffi.NULL, xi, wp, 2, pl.out), (pl.work, ffi.NULL, wp, 2, pl.out), (pl.work, xi, ffi.NULL, 2, pl.out),
                 (pl.work, xi, wp, 2, ffi.NULL)):
        assert lib.sp_plan_solve(*args) == lib.SP_PLAN_ERR_NULL
    pl.out.reserved = 12345
    for i, v in enumerate(np.r_[np.zeros(13), 0, 0, 49.05]):
        xi[i] = float(v)
    st = lib.sp_plan_solve(pl.work, xi, wp, 2, pl.out)
    assert st == lib.SP_PLAN_OPTIMAL and pl.out.reserved == 0 and pl.out.n_waypoints == 2


def test_mpc_rejected_input_reports_its_own_bookkeeping(mpc_case):
    """A rejected input (ERR_INPUT) reports no work and the (kept) warm working set's size, whatever
    the output held before."""
    mpc, cases = mpc_case
    ffi, lib = mpc.ffi, mpc.lib
    idx, side = ffi.new("unsigned short[400]"), ffi.new("signed char[400]")
    checked = 0
    for x, u, r in cases:
        mpc.step(x, u, r)
        n = lib.sp_mpc_active_set(mpc.mem, mpc.work, idx, side, ffi.NULL, 400)
        mpc.out.work, mpc.out.n_active = 123456, -7
        bad = r.copy()
        bad[0, 0] = np.nan
        assert mpc.step(x, u, bad)[2] == lib.SP_MPC_ERR_INPUT
        assert mpc.out.work == 0 and mpc.out.n_active == n
        checked += n > 0
    assert checked > 0


def test_mpc_stopped_before_its_first_row_returns_clipped_commands(default_cfg, problem, tmp_path):
    """A solve the work cap stops before any row entered the working set (ITER_LIMIT, empty working
    set) returns the unconstrained sequence clipped to the hard bounds, as its trajectory (found by
    mutation testing: with the re-simulation skipped the trajectory kept the unclipped commands)."""
    from test_mpc import small_config
    from codegen import generator
    from codegen.generator import render_to_dir
    p = generator.derive(small_config(max_work=50))          # below one iteration of a block (m + nc)
    mpc = Mpc(render_to_dir(p, "double", tmp_path / "gen"))
    m = default_cfg.mpc
    F0 = problem.model.u_hover[2]
    lo = np.array([-m.tilt_bound, -m.tilt_bound, m.thrust_bounds[0] * F0])
    hi = np.array([m.tilt_bound, m.tilt_bound, m.thrust_bounds[1] * F0])
    xh, uh = problem.model.x_hover, problem.model.u_hover
    ref = np.tile(np.r_[0.0, 0.0, -default_cfg.model.cable_length, 0.0, 0.0, F0], (mpc.N, 1))
    ref[:, 0:3] += [30.0, -20.0, 10.0]                        # far: the unconstrained commands leave the bounds
    u_cmd, traj, st, _ = mpc.step(xh, uh, ref)
    assert st == mpc.lib.SP_MPC_ITER_LIMIT and mpc.out.n_active == 0
    cmds = traj[1:, 13:16]
    assert np.all(cmds >= lo - 1e-12) and np.all(cmds <= hi + 1e-12)
    assert np.any(np.isclose(cmds, lo) | np.isclose(cmds, hi))   # the bounds were reached: clipping mattered
