"""`bench planner`'s peers solve the generated planner's problem: the reference's block split
(codegen/references/planner.py, from the configuration and the model) is the generator's, HPIPM
and piqp on those blocks give the generated plan (bench.PLAN_AGREE), in the paper's design and in
the shipped default (planned under a disturbance d: xi0 = [x; d; u]), and the per-block iteration
counts are the generated planner's own.  A peer given another problem makes the command fail
without a ratio.  No timing is asserted."""
from __future__ import annotations

import os
import re

import numpy as np
import pytest

from codegen.references import planner as ref
from codegen.sim import waypoints as wpmod
from codegen.devtools import bench

from conftest import casadi_plugins

pytest.importorskip("piqp")
#: the benchmarks' own harnesses (peers built from source, timing code): nothing the shipped code
#: runs, so the sanitized pass leaves them to the plain pass (CI's time)
pytestmark = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                                reason="benchmark harnesses: the plain pass runs them")


def _square(problem):
    wp = wpmod.builtin("square", 2.0)
    return wp[wp[:, 0] <= problem.planner.N * problem.planner.ts]


def hover(problem):
    return np.concatenate([problem.model.x_hover, problem.model.u_hover])


def test_reference_blocks_are_the_generators(default_cfg, problem):
    """The reference finds its blocks from Aa, Ba and Cy' W Cy alone; they must be the
    generator's (x, y, z axes: 6 + 6 + 4 states, one input each)."""
    qp = ref.build(default_cfg, hover(problem), _square(problem), problem.planner.N)
    blocks = ref.split_blocks(qp)
    assert [(b.states.tolist(), b.inputs.tolist()) for b in blocks] == \
        [(pb.states.tolist(), pb.inputs.tolist()) for pb in problem.planner.blocks]
    assert sorted(np.concatenate([b.states for b in blocks]).tolist()) == list(range(16))


def test_split_follows_the_couplings(default_cfg, problem):
    """A QP whose Cy' W Cy couples two axes is one block fewer (the split follows the couplings)."""
    qp = ref.build(default_cfg, hover(problem), _square(problem), problem.planner.N)
    Cy = qp.Cy.copy()
    Cy[0, 1] = 0.1            # the tracked x output now depends on y: the x and y blocks merge
    coupled = ref.PlannerQP(**{**qp.__dict__, "Cy": Cy})
    assert len(ref.split_blocks(coupled)) == len(ref.split_blocks(qp)) - 1


@casadi_plugins
@pytest.mark.parametrize("d", [None, bench.PLAN_D])
def test_hpipm_on_the_blocks_is_hpipm_on_the_coupled_problem(default_cfg, problem, d):
    """The blocks with the disturbance's constant term (each block its rows of e) are the coupled
    problem with it."""
    qp = ref.build(default_cfg, hover(problem), _square(problem), problem.planner.N, d=d)
    xb, ub, ib = ref.solve_hpipm_blocks(qp)
    xc, uc, ic = ref.solve_hpipm(qp)
    assert ib["success"] and ic["success"] and len(ib["blocks"]) == 3
    # both stop at HPIPM's residuals of 1e-10: measured 2.2e-13 (trajectory), 9.7e-16 (du),
    # equal costs to 1e-16 relative -> 1e-11, 1e-14 relative
    assert np.abs(xb - xc).max() <= 1e-11 and np.abs(ub - uc).max() <= 1e-11
    assert abs(ib["objective"] - ic["objective"]) <= 1e-14 * ic["objective"]
    assert ib["dyn_residual"] <= 1e-12


@casadi_plugins
@pytest.mark.parametrize("which", ["paper", "shipped"])
def test_bench_planner_peers_agree_with_the_generated_plan(default_cfg, shipped_cfg, which):
    cfg = default_cfg if which == "paper" else shipped_cfg
    res = bench.bench_planner(cfg, reps=1, cases=("square_dt2",), scaling=False, progress=False)
    assert (res["config"], res["config_digest"]) == ("default", cfg.digest())
    assert (res["xi0_size"], res["disturbance_states"]) == ((16, 0) if which == "paper" else (19, 3))
    assert res["all_agree"] and all(a["agrees"] for a in res["peers"].values()) and bench.disagreements(res, "planner") == []
    r = res["problems"]["square_dt2"]
    assert r["generated"]["status"] == 0 and not r["velocity_bound_active"]
    assert r["casadi_hpipm_blocks"]["success"] and r["piqp_blocks"]["success"]
    # agreement within bench.PLAN_AGREE (the bounds and their measurement are stated there)
    assert r["casadi_hpipm_blocks"]["agrees"] and r["piqp_blocks"]["agrees"] and res["all_agree"], r
    ib = r["iterations_per_block"]
    assert len(ib["generated"]) == len(ib["casadi_hpipm"]) == len(ib["piqp"]) == 3
    assert max(ib["generated"]) == r["generated"]["iterations"]          # the per-block solves are sp_plan_solve's
    assert all(isinstance(v, int) and v >= 1 for k in ib for v in ib[k])
    assert res["ratio_median_vs_casadi_hpipm_blocks"] == r["ratio_vs_casadi_hpipm_blocks"] > 0
    assert res["ratio_median_vs_piqp_blocks"] == r["ratio_vs_piqp_blocks"] > 0


def test_agreement_check_rejects_a_perturbed_plan(default_cfg, problem):
    """The check the benchmark applies can fail: a plan 1e-6 off in one command (far below what
    moves the payload visibly, far above PLAN_AGREE) is rejected."""
    qp = ref.build(default_cfg, hover(problem), _square(problem), problem.planner.N)
    du = np.zeros((qp.N, 3))
    xi = ref.rollout(qp, du)
    sol = (xi, du, {"objective": ref.objective(qp, xi, du)})
    assert bench._agreement(ref, qp, xi, du, sol, "casadi_hpipm_blocks")["agrees"]
    du2 = du.copy()
    du2[10, 0] = 1e-6
    xi2 = ref.rollout(qp, du2)
    assert not bench._agreement(ref, qp, xi2, du2, sol, "casadi_hpipm_blocks")["agrees"]


@casadi_plugins
def test_a_peer_that_disagrees_fails_the_command(shipped_cfg, monkeypatch, capsys, tmp_path):
    """`bench planner` whose peers are given the shipped default's problem without the disturbance
    (the benchmark's error before its peers took d): exit status 2, one `error:` line per peer
    naming it, the problems and the largest difference, no ratio printed, --json not written."""
    import argparse
    import functools
    real = ref.build
    monkeypatch.setattr(ref, "build", lambda cfg, xi0, wp, N=None, d=None: real(cfg, xi0, wp, N))
    monkeypatch.setattr(bench, "bench_planner", functools.partial(bench.bench_planner, cases=("square_dt2",),
                                                                  scaling=False, progress=False))
    out = tmp_path / "planner.json"
    args = argparse.Namespace(component="planner", config=None, reps=1, opt=None, json=out, duration=None)
    assert bench.main(args) == 2
    o, e = capsys.readouterr()
    lines = e.strip().splitlines()
    assert len(lines) == 2, e
    for line, peer in zip(lines, bench.PLANNER_PEERS):
        assert line.startswith(f"error: bench planner: {peer} disagrees with the generated plan on 1 of 1 problems"), line
        big = float(line.split("largest |trajectory or du| difference ")[1].split(",")[0])
        assert big > 1e3 * bench.PLAN_AGREE[peer][0], line      # measured: 4.1 (relative cost 0.35)
    assert not re.search(r"\bratio", o, re.I) and "square_dt2" in o and "DIFFERS" in o
    assert not out.exists()
