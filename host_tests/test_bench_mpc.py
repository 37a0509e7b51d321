"""The DAQP-on-the-blocks peer of `python -m codegen bench mpc` solves the QP the generated MPC
solves, in the paper's design (13 states) and in the shipped default (16: the disturbance d last in
x, in the linear terms and the velocity rows' offsets): the data it forms in C is the condensed
QP's, its solutions are the generated solver's (and, with soft rows active, those of the
explicit-slack QP solved by DAQP's Python package), its warm start is the previous solve's working
set, and its repetitions start from the same state.  The benchmark runs on the shipped default, and
a peer given another problem makes the command fail without a ratio.  No timing is asserted."""
from __future__ import annotations

import os
import re

import numpy as np
import pytest

pytest.importorskip("daqp")
#: the benchmarks' own harnesses (peers built from source, timing code): nothing the shipped code
#: runs, so the sanitized pass leaves them to the plain pass (CI's time)
pytestmark = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                                reason="benchmark harnesses: the plain pass runs them")

from codegen.host.handles import Mpc  # noqa: E402
from codegen.devtools import bench  # noqa: E402


#: the disturbance [N] in the shipped default's instances: a 3 m/s wind with a side component and
#: a 0.3 kg cable's weight (the conditions of bench.PLAN_D)
D = np.array(bench.PLAN_D)


@pytest.fixture(scope="module", params=["paper", "shipped"])
def design(request, problem, gen_dirs, shipped_problem, shipped_dirs):
    """(problem, generated directories, d): the paper's 13-state design, or the shipped default
    with the disturbance states (x = [x; d])."""
    if request.param == "paper":
        return problem, gen_dirs, np.zeros(0)
    assert shipped_problem.mpc_qp.nd == 3
    return shipped_problem, shipped_dirs, D


@pytest.fixture(scope="module")
def peer(design):
    return bench.DaqpBlocks(design[0])


@pytest.fixture(scope="module")
def instances(design):
    """A warm sequence and its solutions: the generated MPC in closed loop on its own prediction
    (the model's next state) after a 20 m reference jump from hover (the tilt bound active), then
    a jump to 1 m/s past the velocity bound (soft rows active); and cold instances: jumps of 5 m
    from hover in x and y.  With the disturbance states, d is D throughout."""
    problem, dirs, d = design
    c = problem.mpc_qp
    N = c.N
    x_h, u_h = np.r_[problem.model.x_hover, d], problem.model.u_hover
    mpc = Mpc(dirs["double"])
    ref = np.zeros((N, 6))
    ref[:, 0] = 20.0
    ref[:, 2] = x_h[2]
    ref[:, 5] = u_h[2]
    x, u = x_h.copy(), u_h.copy()
    seq = []
    for k in range(40):
        if k == 25:   # a velocity beyond the bound: the first stages' velocity rows cannot hold
            x = x.copy()
            x[5] = c.hi[-1] + 1.0
        seq.append((x.copy(), u.copy(), ref.copy()))
        u, traj, _, _ = mpc.step(x, u, ref)
        x = np.r_[traj[1, :13], d]
    cold = []
    for axis, step in ((0, 5.0), (1, -5.0), (0, -5.0)):
        r = np.zeros((N, 6))
        r[:, 2] = x_h[2]
        r[:, 5] = u_h[2]
        r[:, axis] += step
        cold.append((x_h.copy(), u_h.copy(), r))
    return seq, cold


def _generated(gen_dir, insts, warm):
    """du, status, hard-active and soft-active flags of the generated solver on each instance."""
    mpc = Mpc(gen_dir)
    out = []
    for x, u, r in insts:
        if not warm:
            mpc.reset()
        _, _, st, _ = mpc.step(x, u, r)
        act = mpc.active_set()
        out.append((mpc.z, st, any(k < mpc.nc_hard for k in act), any(k >= mpc.nc_hard for k in act)))
    return out


def test_peer_forms_the_condensed_qp(design, peer, instances):
    """f and the bounds formed in C are the condensed QP's (Condensed.qp, d included), block by
    block: to 1e-14 of their largest magnitude (the C sums the same products in another order,
    with the hover offsets folded into the constants; measured 2.7e-15 for f, 5.5e-16 for the
    bounds); with d the same QP without d is far off (d's terms reach 1e5)."""
    problem, _, d = design
    c = problem.mpc_qp
    cons = np.concatenate(peer.cons)
    assert sorted(cons) == list(range(c.nc))
    for x, u, r in instances[0][::7] + instances[1]:
        _, f, _, lo, hi = c.qp(x, u, r)
        f_c, bu, bl = peer.form(x, u, r)
        assert np.abs(f_c - f).max() <= 1e-14 * np.abs(f).max()
        assert np.abs(bu - hi[cons]).max() <= 1e-14 * np.abs(hi).max()
        assert np.abs(bl - lo[cons]).max() <= 1e-14 * np.abs(lo).max()
        if d.size:
            _, f0, _, _, _ = c.qp(np.r_[x[:13], np.zeros(3)], u, r)
            assert np.abs(f_c - f0).max() > 1.0
    with pytest.raises(ValueError):   # a state of the other design's size
        peer.form(np.zeros(c.xi_hover.size - 3 + (3 - c.nd)), instances[1][0][1], instances[1][0][2])


@pytest.mark.parametrize("warm", [True, False])
def test_peer_solutions_are_the_generated_solvers(design, peer, instances, warm):
    """Where the generated solver reports OPTIMAL, DAQP's du on the blocks equals its du to
    bench.DU_TOL (the same strictly convex QP; see DU_TOL for the tolerance), hard and soft rows
    active included; the repetitions of one instance are bit-identical."""
    insts = instances[0] if warm else instances[1]
    gen = _generated(design[1]["double"], insts, warm)
    peer.reset()
    hard = soft = 0
    for (x, u, r), (z_g, st, h, s) in zip(insts, gen):
        _, z, flag, _, _, differ = peer.solve(x, u, r, reps=3, cold=not warm)
        assert not differ
        assert flag > 0
        if st == 0:
            assert np.abs(z - z_g).max() <= bench.DU_TOL
            hard += h
            soft += s
    assert hard >= 3 and (soft >= 1 or not warm)   # the test exercises both kinds of rows


def test_peer_soft_rows_are_the_slack_qp(design, peer, instances):
    """With velocity rows violated, DAQP's soft rows (per-row weight 1/rho) give the solution of the
    QP with explicit slacks and the penalty 1/2 rho s^2 (Condensed.slack_qp, solved by DAQP's Python
    package with hard rows only, to the same primal tolerance): to bench.DU_TOL (measured 4.5e-11)."""
    import daqp
    c = design[0].mpc_qp
    x, u, r = instances[0][25]
    peer.reset()
    _, z, _, _, _, _ = peer.solve(x, u, r, cold=True)
    H, f, A, lo, hi = c.slack_qp(x, u, r)
    zs, _, flag, _ = daqp.solve(H, f, A, hi, lo, primal_tol=bench.DAQP_PRIMAL_TOL)
    assert flag > 0
    s = np.asarray(zs)[c.nz:]
    assert s.max() > 1.0                          # the slacks are far from zero here (1.4 m/s)
    assert np.abs(np.asarray(zs)[:c.nz] - z).max() <= bench.DU_TOL


def test_peer_warm_start_is_the_previous_working_set(peer, instances):
    """Solved again warm, an instance needs one iteration per block (its working set is already
    optimal); cold it needs more.  A reset forgets the warm start."""
    x, u, r = instances[1][0]
    peer.reset()
    _, z_cold, _, it_cold, nw, _ = peer.solve(x, u, r)
    _, z_warm, _, it_warm, nw2, _ = peer.solve(x, u, r)
    nb = len(peer.cons)
    assert nw > 0 and nw2 == nw
    assert it_warm == nb < it_cold
    assert np.abs(z_warm - z_cold).max() <= bench.DU_TOL
    peer.reset()
    assert peer.solve(x, u, r)[3] == it_cold


# ---- the command on the shipped default, and a peer that disagrees ----------------------------------
#: a reduced benchmark: the closed-loop scenario's first 300 instances (a tilt bound active in many),
#: one repetition each
REDUCED = dict(reps=1, scenarios=("closed_loop",), max_instances=300, progress=False)


def test_bench_mpc_runs_on_the_shipped_default(shipped_cfg):
    res = bench.bench_mpc(shipped_cfg, **REDUCED)
    assert (res["config"], res["config_digest"]) == ("default", shipped_cfg.digest())
    assert res["state_size"] == 16 and res["disturbance_states"] == 3
    sc = res["scenarios"]["closed_loop"]
    assert sc["instances"] == 300 and sc["instances_with_hard_active"] > 0
    a = res["peers"]["daqp_blocks"]
    assert a["agrees"] and res["all_agree"] and a["compared"] >= 290 and a["max_abs_du_diff"] <= bench.DU_TOL, a
    assert bench.disagreements(res, "mpc") == []
    assert res["ratio_median_vs_daqp_blocks"] > 0 and sc["ratio_median_vs_daqp_blocks"] > 0


def _wrong_peer(monkeypatch, kind):
    """bench.DaqpBlocks given another QP than the generated solver's: the shipped default's without
    d ("no_d": the benchmark's error before the peer took d), or one Hessian entry of each block
    (the first variable's diagonal) 1e-4 relative off ("hessian")."""
    import dataclasses
    real = bench.DaqpBlocks

    def make(problem, **kw):
        c = problem.mpc_qp
        if kind == "no_d":
            c = dataclasses.replace(c, F_d=np.zeros_like(c.F_d), A_d=np.zeros_like(c.A_d))
        else:
            H = c.H.copy()
            for b in problem.mpc_blocks:
                H[b.vars[0], b.vars[0]] *= 1.0 + 1e-4
            c = dataclasses.replace(c, H=H)
        return real(dataclasses.replace(problem, mpc_qp=c), **kw)
    monkeypatch.setattr(bench, "DaqpBlocks", make)


@pytest.mark.parametrize("kind", ["no_d", "hessian"])
def test_a_peer_that_disagrees_fails_the_command(shipped_cfg, monkeypatch, capsys, tmp_path, kind):
    """`bench mpc` with a peer solving another QP: exit status 2, one `error:` line naming the peer,
    the instances and the largest difference, no ratio printed or returned, --json not written."""
    import argparse
    import functools
    _wrong_peer(monkeypatch, kind)
    monkeypatch.setattr(bench, "bench_mpc", functools.partial(bench.bench_mpc, **{**REDUCED, "reps": 1}))
    out = tmp_path / "mpc.json"
    args = argparse.Namespace(component="mpc", config=None, reps=1, opt=None, json=out, duration=None)
    assert bench.main(args) == 2
    o, e = capsys.readouterr()
    lines = e.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: bench mpc: daqp_blocks disagrees"), e
    n, of = (int(v) for v in lines[0].split(" on ")[1].split(" instances")[0].split(" of "))
    big = float(lines[0].split("largest |du| difference ")[1].split(")")[0])
    # measured: without d all 300 instances, up to 0.20 (4.5 over the three full scenarios); the
    # Hessian entries 1e-4 off: all 300, up to 0.65
    assert of >= 290 and n >= 100 and big > 100 * bench.DU_TOL, lines[0]
    assert not re.search(r"\bratio", o, re.I) and "closed_loop" in o
    assert not out.exists()
    res = bench.bench_mpc(shipped_cfg)   # the reduced run, with the wrong peer
    assert not res["all_agree"] and not any(k.startswith("ratio") for k in res) \
        and not any(k.startswith("ratio") for k in res["scenarios"]["closed_loop"])
