"""The DAQP-on-the-blocks peer of `python -m codegen bench mpc` solves the QP the generated MPC
solves: the data it forms in C is the condensed QP's, its solutions are the generated solver's (and,
with soft rows active, those of the explicit-slack QP solved by DAQP's Python package), its warm
start is the previous solve's working set, and its repetitions start from the same state.  No
timing is asserted."""
from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("daqp")
#: the benchmarks' own harnesses (peers built from source, timing code): nothing the shipped code
#: runs, so the sanitized pass leaves them to the plain pass (CI's time)
pytestmark = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                                reason="benchmark harnesses: the plain pass runs them")

from codegen.host.handles import Mpc  # noqa: E402
from codegen.tools import bench  # noqa: E402


@pytest.fixture(scope="module")
def peer(problem):
    return bench.DaqpBlocks(problem)


@pytest.fixture(scope="module")
def instances(problem, gen_dirs):
    """A warm sequence and its solutions: the generated MPC in closed loop on its own prediction
    (the model's next state) after a 20 m reference jump from hover (the tilt bound active), then
    a jump to 1 m/s past the velocity bound (soft rows active); and cold instances: jumps of 5 m
    from hover in x and y."""
    c = problem.mpc_qp
    N = c.N
    x_h, u_h = problem.model.x_hover, problem.model.u_hover
    mpc = Mpc(gen_dirs["double"])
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
        x = traj[1, :13]
    cold = []
    for axis, d in ((0, 5.0), (1, -5.0), (0, -5.0)):
        r = np.zeros((N, 6))
        r[:, 2] = x_h[2]
        r[:, 5] = u_h[2]
        r[:, axis] += d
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


def test_peer_forms_the_condensed_qp(problem, peer, instances):
    """f and the bounds formed in C are the condensed QP's (Condensed.qp), block by block: to 1e-14
    of their largest magnitude (the C sums the same products in another order, with the hover
    offsets folded into the constants; measured 2.7e-15 for f, 5.5e-16 for the bounds)."""
    c = problem.mpc_qp
    cons = np.concatenate(peer.cons)
    assert sorted(cons) == list(range(c.nc))
    for x, u, r in instances[0][::7] + instances[1]:
        _, f, _, lo, hi = c.qp(x, u, r)
        f_c, bu, bl = peer.form(x, u, r)
        assert np.abs(f_c - f).max() <= 1e-14 * np.abs(f).max()
        assert np.abs(bu - hi[cons]).max() <= 1e-14 * np.abs(hi).max()
        assert np.abs(bl - lo[cons]).max() <= 1e-14 * np.abs(lo).max()


@pytest.mark.parametrize("warm", [True, False])
def test_peer_solutions_are_the_generated_solvers(gen_dirs, peer, instances, warm):
    """Where the generated solver reports OPTIMAL, DAQP's du on the blocks equals its du to
    bench.DU_TOL (the same strictly convex QP; see DU_TOL for the tolerance), hard and soft rows
    active included; the repetitions of one instance are bit-identical."""
    insts = instances[0] if warm else instances[1]
    gen = _generated(gen_dirs["double"], insts, warm)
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


def test_peer_soft_rows_are_the_slack_qp(problem, peer, instances):
    """With velocity rows violated, DAQP's soft rows (per-row weight 1/rho) give the solution of the
    QP with explicit slacks and the penalty 1/2 rho s^2 (Condensed.slack_qp, solved by DAQP's Python
    package with hard rows only, to the same primal tolerance): to bench.DU_TOL (measured 4.5e-11)."""
    import daqp
    c = problem.mpc_qp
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
