"""`bench planner`'s peers solve the generated planner's problem: the reference's block split
(codegen/references/planner.py, from the configuration and the model) is the generator's, HPIPM
and piqp on those blocks give the generated plan (bench.PLAN_AGREE), and the per-block iteration
counts are the generated planner's own.  No timing is asserted."""
from __future__ import annotations

import os

import numpy as np
import pytest

from codegen.references import planner as ref
from codegen.sim import waypoints as wpmod
from codegen.tools import bench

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
def test_hpipm_on_the_blocks_is_hpipm_on_the_coupled_problem(default_cfg, problem):
    qp = ref.build(default_cfg, hover(problem), _square(problem), problem.planner.N)
    xb, ub, ib = ref.solve_hpipm_blocks(qp)
    xc, uc, ic = ref.solve_hpipm(qp)
    assert ib["success"] and ic["success"] and len(ib["blocks"]) == 3
    # both stop at HPIPM's residuals of 1e-10: measured 2.2e-13 (trajectory), 9.7e-16 (du),
    # equal costs to 1e-16 relative -> 1e-11, 1e-14 relative
    assert np.abs(xb - xc).max() <= 1e-11 and np.abs(ub - uc).max() <= 1e-11
    assert abs(ib["objective"] - ic["objective"]) <= 1e-14 * ic["objective"]
    assert ib["dyn_residual"] <= 1e-12


@casadi_plugins
def test_bench_planner_peers_agree_with_the_generated_plan(default_cfg):
    res = bench.bench_planner(default_cfg, reps=1, cases=("square_dt2",), context=False, progress=False)
    r = res["problems"]["square_dt2"]
    assert r["generated"]["status"] == 0 and not r["velocity_bound_active"]
    assert r["casadi_hpipm_blocks"]["success"] and r["piqp_blocks"]["success"]
    # agreement within bench.PLAN_AGREE (the bounds and their measurement are stated there)
    assert r["casadi_hpipm_blocks"]["agrees"] and r["piqp_blocks"]["agrees"] and res["all_agree"], r
    ib = r["iterations_per_block"]
    assert len(ib["generated"]) == len(ib["casadi_hpipm"]) == len(ib["piqp"]) == 3
    assert max(ib["generated"]) == r["generated"]["iterations"]          # the per-block solves are sp_plan_solve's
    assert all(isinstance(v, int) and v >= 1 for k in ib for v in ib[k])
    assert res["ratio_vs_casadi_hpipm_blocks"] == r["ratio_vs_casadi_hpipm_blocks"] > 0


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
