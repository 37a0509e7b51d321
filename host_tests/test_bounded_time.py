"""Bounded time: every solver stops at its iteration cap, and the cap path gives a usable result on
the hardest instances the closed loop produces.

The instances come from two closed-loop runs in float (the flight-controller build): the MPC
tracking raw 5 m waypoint steps at 1.5 s spacing (its tilt bounds become active; the hardest MPC
problems of any loop run), and the mission with the planner at the same spacing (the hardest
planner problems).  Builds with caps below what those instances need must still return finite
commands inside the hard bounds, recover once the cap is lifted, and keep the loop flying.  The
instruction count of a solve at the cap on the Cortex-M7 is in `python -m codegen bench target`."""

import numpy as np
import pytest

from codegen import generator
from codegen.generator import config
from codegen.devtools import target
from codegen.host.handles import Mpc, Planner
from codegen.generator import render_to_dir
from codegen.sim import closedloop as cl
from codegen.sim import waypoints as wpmod
from conftest import default_raw  # host_tests is on sys.path


def cfg_with(section, **kw):
    raw = default_raw()
    raw[section].update(kw)
    return config.from_dict(raw)


@pytest.fixture(scope="module")
def stress(default_cfg, problem, gen_dirs):
    """MPC instances of the stress loop and the iterations the default float build needs for each
    (in order, warm-started, as in the loop)."""
    rec = target.record_stress(default_cfg, problem, gen_dirs["float"], duration=12.0, spacing=1.5)
    mpc = Mpc(gen_dirs["float"])
    its = [mpc.step(*inst)[3] for inst in rec["mpc"]]
    return rec["mpc"], np.array(its)


@pytest.fixture(scope="module")
def mission(default_cfg, problem, gen_dirs):
    return target.record_loop(default_cfg, problem, gen_dirs["float"], duration=12.0, spacing=1.5)


def usable(p, u_cmd, traj, tol):
    lo, hi = p.mpc_qp.lo[:3], p.mpc_qp.hi[:3]
    return (np.all(np.isfinite(u_cmd)) and np.all(np.isfinite(traj))
            and np.all(u_cmd >= lo - tol * np.abs(lo) - tol) and np.all(u_cmd <= hi + tol * np.abs(hi) + tol))


# float32: a clipped command is the bound rounded to float, 6e-8 relative; 1e-6 leaves 16 ulp
F32 = 1e-6


def test_mpc_cap_path_on_the_worst_loop_instances(problem, stress, tmp_path):
    seq, its = stress
    worst = int(its.max())
    assert worst >= 8, "the stress loop should make the active-set solver iterate"   # measured 18
    cap = max(1, worst // 3)
    capped_p = generator.derive(cfg_with("mpc", max_iterations=cap))
    capped = Mpc(render_to_dir(capped_p, "float", tmp_path / "capped"))
    statuses = []
    for inst in seq:                       # the whole loop sequence, warm-started, through the capped build
        u_cmd, traj, st, it = capped.step(*inst)
        assert st in (capped.lib.SP_MPC_OPTIMAL, capped.lib.SP_MPC_ITER_LIMIT) and it <= cap
        assert usable(capped_p, u_cmd, traj, F32)
        statuses.append(st)
    # the cap binds: measured 108 ITER_LIMIT of 1200 solves at cap 6, where the default build needs more
    # than 6 iterations on 66 (the capped build carries unfinished working sets, so more solves hit
    # the cap); a cap that was not applied, or applied to one solve only, gives 0 or 1
    assert statuses.count(capped.lib.SP_MPC_ITER_LIMIT) >= np.count_nonzero(its > cap) / 2
    # the five hardest instances cold: ITER_LIMIT at exactly the cap, a usable command equal to
    # the first stage of the returned trajectory, and the default build solves the same
    # instance from that (capped) warm start
    full = Mpc(render_to_dir(problem, "float", tmp_path / "full"))
    for k in np.argsort(its)[-5:]:
        capped.reset()
        u_cmd, traj, st, it = capped.step(*seq[k])
        if its[k] > cap:
            assert st == capped.lib.SP_MPC_ITER_LIMIT and it == cap
        assert usable(capped_p, u_cmd, traj, F32)
        np.testing.assert_array_equal(u_cmd, traj[1, 13:])
        full.reset()
        full.ffi.memmove(full.mem, capped.mem, full.ffi.sizeof("sp_mpc_memory"))
        assert full.step(*seq[k])[2] == full.lib.SP_MPC_OPTIMAL


def test_loop_keeps_flying_with_the_mpc_capped_at_one_iteration(default_cfg, gen_dirs, tmp_path):
    """The stress loop (5 m steps) with the MPC capped at 1 iteration: ITER_LIMIT on more than half
    of the steps, no NaN, and the payload path stays within 0.1 m of the uncapped loop's (measured
    0.055 m; 0.029 / 0.018 / 0.008 m at caps 2 / 3 / 5): the warm start carries the unfinished
    working set into the next solve, so the solver converges across steps."""
    wp = wpmod.builtin("square", 1.5)[:6]
    duration = float(wp[-1, 0]) + 3.0
    ref = cl.run(default_cfg, cl.step_reference(wp), duration, precision="float", gen_dir=gen_dirs["float"])
    rec = cl.run(cfg_with("mpc", max_iterations=1), cl.step_reference(wp), duration, precision="float",
                 gen_dir=tmp_path)
    assert ref.mpc_iterations.max() > 10
    assert set(rec.mpc_status) <= {0, 1} and np.count_nonzero(rec.mpc_status == 1) > 0.5 * len(rec.t)
    assert np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.payload))
    assert np.linalg.norm(rec.payload - ref.payload, axis=1).max() < 0.1


def test_planner_cap_path_on_the_hardest_mission_solve(default_cfg, problem, gen_dirs, mission, tmp_path):
    """The planner solve of the mission that needs the most interior-point iterations (5, measured),
    with the cap at 70 % of that (4): ITER_LIMIT, a finite plan whose tilt commands exceed the hard
    bound by at most 1e-4 rad (measured 6e-8 rad inside it), whose payload path is within 0.02 m
    of the converged plan's (measured 0.00013 m at cap 4; 0.0017 m at 3, 0.042 m at 2, 0.27 m at 1:
    the interior point converges superlinearly in its last iterations), and which the MPC tracks to
    a usable command."""
    full = Planner(gen_dirs["float"])
    its = [full.solve(xi0, wp)[1] for xi0, wp in mission["plan"]]
    k = int(np.argmax(its))
    assert its[k] >= 5                                    # measured 5
    xi0, wp = mission["plan"][k]
    assert full.solve(xi0, wp)[0] == full.lib.SP_PLAN_OPTIMAL
    best = full.payload.copy()
    cap = int(np.ceil(0.7 * its[k]))
    capped = Planner(render_to_dir(generator.derive(cfg_with("planner", max_iterations=cap)), "float",
                                       tmp_path / "capped"))
    st, it = capped.solve(xi0, wp)
    assert st == capped.lib.SP_PLAN_ITER_LIMIT and it == cap
    assert np.all(np.isfinite(capped.traj)) and np.all(np.isfinite(capped.payload))
    tilt = np.abs(capped.traj[:, 13:15]).max()
    dist = np.linalg.norm(capped.payload - best, axis=1).max()
    print(f"planner capped at {cap} of {its[k]} iterations: tilt {tilt:.4f} rad "
          f"(bound {default_cfg.planner.tilt_bound}), path {dist:.3f} m from the converged plan")
    assert tilt <= default_cfg.planner.tilt_bound + 1e-4
    assert dist < 0.02
    plan = cl.Plan(0.0, default_cfg.planner.sampling_time, capped.payload.copy(), capped.traj[:, 13:16].copy())
    ts = default_cfg.mpc.sampling_time
    ref = plan.reference(ts * np.arange(1, default_cfg.mpc.horizon + 1))
    mpc = Mpc(gen_dirs["float"])
    u_cmd, traj, st, _ = mpc.step(xi0[:13], xi0[13:16], ref)
    assert st == mpc.lib.SP_MPC_OPTIMAL and usable(problem, u_cmd, traj, F32)


def test_work_cap_does_not_starve_the_thrust_block(problem, gen_dirs, tmp_path):
    """The work cap is shared by the blocks in the order x, y, z (review finding: the x block could
    use it all, so the z block, which carries thrust, returned its unconstrained optimum clipped:
    98.1 N against the optimum's 12.26 N for 12-15 calls).  Each block now keeps a reserve for
    the later ones: on the adversarial instance (25 m/s, commands outside their bounds) every
    warm-started call stays within the cap, the z block's working set grows on every call, and
    the thrust command equals the uncapped optimum's from the 6th call on (measured: the 6th).
    Flown with every block's working-set capacity at its 100 rows (the default's 60 on the x block
    stops it at WORKSET_FULL here, which uses less work: the case of the finding needs room)."""
    from test_mpc import extreme_instance          # host_tests is on sys.path (conftest.py)
    inst = extreme_instance(problem)
    uncapped = generator.derive(cfg_with("mpc", max_iterations=1000, max_work=2**31 - 1, working_set_capacity=100))
    u_opt = Mpc(render_to_dir(uncapped, "double", tmp_path / "uncapped")).step(*inst)[0]
    roomy = generator.derive(cfg_with("mpc", working_set_capacity=100))
    mpc = Mpc(render_to_dir(roomy, "double", tmp_path / "roomy"))
    nz_prev = 0
    thrust = []
    for _ in range(8):
        u_cmd, traj, st, _ = mpc.step(*inst)
        assert st == mpc.lib.SP_MPC_ITER_LIMIT and mpc.out.work <= problem.cfg.mpc.max_work
        nz = mpc.mem.nw[2]
        assert nz > nz_prev
        nz_prev = nz
        thrust.append(u_cmd[2])
    np.testing.assert_allclose(thrust[5:], u_opt[2], rtol=1e-9)
