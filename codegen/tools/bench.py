"""Benchmarks: the generated solvers against the anchors, in one process, on the same inputs.

`python -m codegen bench mpc` times the generated MPC (C, in-process, timed in C by
codegen/tools/csrc/mpc_bench.c around each call) and DAQP (its own reported solve time; through daqp.Model, so the
Hessian's setup is done once) on the same QP instances, each repeated and the fastest repetition
kept, warm starts reproduced exactly for every repetition.  qpOASES and OSQP through CasADi solve a
subset for correctness and scale (their wall time includes CasADi's copying of the dense data).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .._extras import check
from ..generator import config as cfgmod
from ..generator import derive, render_all
from ..host.handles import Mpc
from ..generator import render_to_dir
from ..sim import closedloop as cl


def _instances(cfg, problem, gen_dir, seed: int):
    """(closed-loop sequence, cold-start jump instances) as lists of (x, u_last, ref)."""
    wp = cl.square_waypoints(2.0, steps=8)
    rec = cl.run(cfg, cl.step_reference(wp), float(wp[-1, 0]) + 2.0, problem=problem, gen_dir=gen_dir,
                 record_qp=True, seed=seed)
    seq = rec.qp_instances
    rng = np.random.default_rng(seed)
    jumps = []
    for k in rng.choice(len(seq), size=200, replace=False):
        x, u, _ = seq[k]
        ref = np.zeros((cfg.mpc.horizon, 6))
        d = np.zeros(3)
        d[rng.integers(0, 2)] = rng.choice([-5.0, 5.0])
        ref[:, 0:3] = rec.payload[k] + d
        ref[:, 5] = problem.model.u_hover[2]
        jumps.append((x, u, ref))
    return seq, jumps


CSRC = Path(__file__).resolve().parent / "csrc"


class _MpcBench(Mpc):
    """The generated MPC linked with the C timing helper (codegen/tools/csrc/mpc_bench.c)."""

    def __init__(self, gen_dir: Path, opt: str):
        from ..host import build as cbuild
        super().__init__(gen_dir, build_dir=cbuild.BUILD_CACHE / ("bench" + opt.replace(" ", "_")), opt=opt)
        lib_path = self._c.path.with_name(self._c.path.stem + "_timer.so")
        if not lib_path.exists():
            cbuild.compile_shared([Path(gen_dir) / "sp_mpc.c", CSRC / "mpc_bench.c"], lib_path,
                                  opt=opt.split()[0], extra_flags=[*opt.split()[1:], f"-I{gen_dir}"])
        self.ffi.cdef("double sp_bench_mpc(sp_mpc_memory *, const sp_mpc_memory *, sp_mpc_workspace *, "
                      "const sp_mpc_real *, const sp_mpc_real *, const sp_mpc_real *, sp_mpc_output *, int, int);")
        self.lib = self.ffi.dlopen(str(lib_path))
        self.reset()


def _time_ours(mpc: Mpc, instances, warm: bool, reps: int):
    """Per-instance fastest time [us], iterations, solutions, statuses, soft-active flags."""
    lib, ffi = mpc.lib, mpc.ffi
    times, iters, sols, stats, soft = [], [], [], [], []
    mpc.reset()
    start = ffi.new("sp_mpc_memory *")
    for x, u, r in instances:
        mpc._load(x, u, r)
        ffi.memmove(start, mpc.mem, ffi.sizeof("sp_mpc_memory"))
        ns = lib.sp_bench_mpc(mpc.mem, start, mpc.work, mpc._x, mpc._u, mpc._r, mpc.out, reps, 0 if warm else 1)
        times.append(ns * 1e-3)
        iters.append(mpc.out.iterations)
        stats.append(mpc.out.status)
        sols.append(mpc.z.copy())
        soft.append(any(k >= mpc.nc_hard for k in mpc.active_set()))
    return np.array(times), np.array(iters), sols, np.array(stats), np.array(soft)


def _time_daqp(qp, instances, warm: bool, reps: int):
    check("bench", "daqp")
    import daqp
    H, f, A, lo, hi = qp.qp(*instances[0])
    model = daqp.Model()
    model.setup(H, f, A, hi, lo)
    model.settings = {"primal_tol": 1e-9}
    times, iters, sols = [], [], []
    sense = np.zeros(A.shape[0], dtype=np.int32)
    for inst in instances:
        _, f, _, lo, hi = qp.qp(*inst)
        best, res = np.inf, None
        for _ in range(reps):
            model.update(f=f, bupper=hi, blower=lo, sense=sense if warm else np.zeros_like(sense))
            res = model.solve()
            best = min(best, res[3]["solve_time"] * 1e6)
        z, _, flag, info = res
        if flag < 0:
            raise RuntimeError(f"daqp failed with exit flag {flag}")
        times.append(best)
        iters.append(info["iterations"])
        sols.append(np.array(z))
        sense = (np.abs(np.asarray(info["lam"])) > 0).astype(np.int32)
    return np.array(times), np.array(iters), sols


def _time_casadi(qp, instances, solver: str):
    import casadi as ca
    H, f, A, lo, hi = qp.qp(*instances[0])
    opts = {"printLevel": "none"} if solver == "qpoases" else {
        "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 200000, "polish": True, "verbose": False}}
    if solver == "qpoases":
        opts["error_on_fail"] = False
    S = ca.conic("s", solver, {"h": ca.DM(H).sparsity(), "a": ca.DM(A).sparsity()}, opts)
    times, iters, sols = [], [], []
    for inst in instances:
        _, f, _, lo, hi = qp.qp(*inst)
        t0 = time.perf_counter()
        r = S(h=H, g=f, a=A, lba=lo, uba=hi)
        times.append((time.perf_counter() - t0) * 1e6)
        st = S.stats()
        iters.append(int(st.get("iter_count", st.get("n_iter", -1)) or -1))
        sols.append(np.array(r["x"]).ravel())
    return np.array(times), np.array(iters), sols


def _summary(t, it):
    return {"median_us": float(np.median(t)), "max_us": float(np.max(t)),
            "iterations_median": float(np.median(it)), "iterations_max": int(np.max(it))}


def bench_mpc(cfg, reps: int = 15, casadi_subset: int = 60, seed: int = 0, opt: str = "-O2",
              progress: bool = True) -> dict:
    check("bench", "tqdm")
    from tqdm import tqdm
    problem = derive(cfg)
    gen = render_to_dir(problem, "double")
    seq, jumps = _instances(cfg, problem, gen, seed)
    mpc = _MpcBench(gen, opt)
    out = {"config": cfg.name, "opt_flags": opt, "reps": reps, "scenarios": {}}
    steps = [("closed_loop", seq, True), ("cold_jump", jumps, False)]
    bar = tqdm(total=len(steps) * 3, desc="bench mpc", disable=not progress)
    for name, inst, warm in steps:
        t_o, i_o, z_o, st_o, soft_o = _time_ours(mpc, inst, warm, reps)
        bar.update()
        t_d, i_d, z_d = _time_daqp(problem.mpc_qp, inst, warm, reps)
        bar.update()
        sub = inst[:: max(1, len(inst) // casadi_subset)][:casadi_subset]
        idx = list(range(0, len(inst), max(1, len(inst) // casadi_subset)))[:casadi_subset]
        cas = {}
        for solver in ("qpoases", "osqp"):
            t_c, i_c, z_c = _time_casadi(problem.mpc_qp, sub, solver)
            same = [k for k, j in enumerate(idx) if not soft_o[j]]
            cas[solver] = dict(_summary(t_c, i_c), instances=len(sub),
                               max_abs_du_diff=float(max(np.abs(z_c[k] - z_o[idx[k]]).max() for k in same)) if same else None)
        bar.update()
        hard_only = ~soft_o
        diff = max(np.abs(z_o[k] - z_d[k]).max() for k in np.flatnonzero(hard_only))
        s_o, s_d = _summary(t_o, i_o), _summary(t_d, i_d)
        out["scenarios"][name] = {
            "instances": len(inst), "warm_start": warm,
            "instances_with_soft_active": int(soft_o.sum()),
            "statuses": {str(int(k)): int(v) for k, v in zip(*np.unique(st_o, return_counts=True))},
            "solvers": {"generated": s_o, "daqp": dict(s_d, max_abs_du_diff=float(diff)), **cas},
            "ratio_median_vs_daqp": s_o["median_us"] / s_d["median_us"],
            "ratio_max_vs_daqp": s_o["max_us"] / s_d["max_us"],
        }
    bar.close()
    return out


def print_mpc(res: dict):
    print(f"MPC benchmark (config {res['config']}, generated C built with {res['opt_flags']}, "
          f"fastest of {res['reps']} repetitions per instance)")
    for name, sc in res["scenarios"].items():
        print(f"\n{name}: {sc['instances']} instances, warm start {sc['warm_start']}, "
              f"{sc['instances_with_soft_active']} with soft rows active (excluded from the DAQP comparison), "
              f"statuses {sc['statuses']}")
        print(f"  {'solver':<10} {'median [us]':>12} {'max [us]':>10} {'it med':>7} {'it max':>7} {'max |du diff|':>14}")
        for s, v in sc["solvers"].items():
            d = v.get("max_abs_du_diff")
            its = (f"{v['iterations_median']:7.1f} {v['iterations_max']:7d}" if v["iterations_max"] >= 0
                   else f"{'n/a':>7} {'n/a':>7}")   # OSQP through CasADi reports no iteration count
            print(f"  {s:<10} {v['median_us']:12.1f} {v['max_us']:10.1f} {its} {('' if d is None else f'{d:.2e}'):>14}")
        print(f"  ratio generated/DAQP: median {sc['ratio_median_vs_daqp']:.3f}, max {sc['ratio_max_vs_daqp']:.3f}")


def main(args) -> int:
    """`python -m codegen bench mpc|planner|soak`; cli.py has refused the options a component does
    not use; None means the component's default (mpc: 15 reps, planner: 7, -O2; soak: 3600 s)."""
    cfg = cfgmod.load(args.config)
    opt = "-O2" if args.opt is None else args.opt
    status = 0
    if args.component == "mpc":
        res = bench_mpc(cfg, reps=15 if args.reps is None else args.reps, opt=opt)
        print_mpc(res)
    elif args.component == "planner":
        res = bench_planner(cfg, reps=7 if args.reps is None else args.reps, opt=opt)
        print_planner(res)
        status = 0 if res.get("all_agree", True) else 1   # a peer's plan differs: the times compare other work
    elif args.component == "soak":
        res = bench_soak(cfg, duration=3600.0 if args.duration is None else args.duration)
        for k, v in res.items():
            print(f"  {k}: {v}")
    else:
        raise SystemExit(f"bench: unknown component {args.component!r}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1) + "\n")
        print(f"\nwrote {args.json}")
    return status


#: Agreement of each peer's plan with the generated one (double), checked on every problem: the
#: largest |difference| of the absolute augmented trajectory (16 components, stages 0..N: m, rad,
#: m/s, rad/s, N) and of du, and the difference of the exact costs (ref.objective, slacks implied)
#: relative to the generated plan's.  Every solver stops at residuals of about 1e-10 (the
#: generated planner: TOL = 1e-10 relative and average complementarity 1e-13; HPIPM:
#: ref.HPIPM_OPTIONS, 1e-10; piqp: matched to the generated planner's, see below), so two plans
#: differ by how far each stops from the optimum, most where the cost is flat.  Measured on the
#: four problems (host -O2, the planner of issue 12): HPIPM on the blocks 3.7e-10 (trajectory),
#: 2.2e-10 (du), 1.4e-14 (cost); HPIPM on the coupled problem 3.4e-11, 2.8e-11, 1.6e-14; piqp
#: 1.1e-9, 2.0e-10, 7.0e-13.  Bounds: about 3x the largest.  A plan an iteration short of
#: convergence differs by 1e-4 or more (host_tests/test_planner.py), far outside them.
PLAN_AGREE = {
    # peer: (trajectory and du [units of the state], relative cost)
    "casadi_hpipm_blocks": (1e-9, 5e-14),
    "casadi_hpipm": (1e-9, 5e-14),
    "piqp_blocks": (3e-9, 2e-12),
}
#: piqp's termination matched to the generated planner's (double, N = 300): primal and dual
#: residuals eps_abs = eps_rel = termination_tol(N) (1e-10; the planner's residuals are relative to
#: max(1, the largest gradient / bound term)), and the duality gap, which is the sum of the rows'
#: complementarity products, at most PLAN_MU_TOL (the planner's bound on their average) times the
#: planner's row count of the block (two per bounded component and stage), relative TOL.
PIQP_KKT = "sparse_ldlt"   # piqp's default sparse LDL'; its "sparse_multistage" backend took 2-6x longer per block here (square, dt 2)


class _PlannerBench:
    """The generated sp_plan planner built together with its timing helper
    (codegen/tools/csrc/plan_bench.c includes the generated sp_plan.c): .handle is a host Planner
    whose library is the helper's, so its plans are the generated planner's."""

    def __init__(self, gen_dir: Path, opt: str):
        import hashlib
        from ..host import build as cbuild
        from ..host.handles import Planner
        self.handle = pl = Planner(gen_dir, build_dir=cbuild.BUILD_CACHE / ("bench" + opt.replace(" ", "_")), opt=opt)
        src = CSRC / "plan_bench.c"
        tag = hashlib.sha256(src.read_bytes() + opt.encode()).hexdigest()[:12]
        lib_path = pl._c.path.with_name(f"{pl._c.path.stem}_timer_{tag}.so")
        if not lib_path.exists():
            import os
            tmp = lib_path.with_name(f"{lib_path.stem}.{os.getpid()}.tmp.so")
            cbuild.compile_shared([src], tmp, opt=opt.split()[0], extra_flags=[*opt.split()[1:], f"-I{gen_dir}"])
            os.replace(tmp, lib_path)
        pl.ffi.cdef("double sp_bench_plan(sp_plan_workspace *, const sp_plan_real *, const sp_plan_real *, int, "
                    "sp_plan_output *, int, int *);\n"
                    "int sp_bench_plan_blocks(sp_plan_workspace *, const sp_plan_real *, const sp_plan_real *, int, "
                    "int, int *, int *, double *);")
        pl.lib = self.lib = pl.ffi.dlopen(str(lib_path))
        self.ffi = pl.ffi
        self.nb = len(pl.work.blk)

    def _args(self, xi0, wp):
        pl = self.handle
        xi = self.ffi.new("sp_plan_real[16]", [float(v) for v in np.asarray(xi0, dtype=float)])
        wp = np.asarray(wp, dtype=float).reshape(-1, 4)
        buf = self.ffi.new(f"sp_plan_real[{max(1, wp.size)}]", [float(v) for v in wp.ravel()])
        return pl.work, xi, buf, int(wp.shape[0])

    def solve(self, xi0, wp, reps: int):
        """sp_plan_solve, reps times: (fastest [ms], status, iterations); the plan stays in .handle."""
        st = self.ffi.new("int *")
        ns = self.lib.sp_bench_plan(*self._args(xi0, wp), self.handle.out, int(reps), st)
        return ns * 1e-6, int(st[0]), int(self.handle.out.iterations)

    def blocks(self, xi0, wp, reps: int):
        """Each block's solve on its own (plan_bench.c): [(iterations, status, fastest [ms])]."""
        it, st = self.ffi.new(f"int[{self.nb}]"), self.ffi.new(f"int[{self.nb}]")
        ns = self.ffi.new(f"double[{self.nb}]")
        self.lib.sp_bench_plan_blocks(*self._args(xi0, wp), int(reps), it, st, ns)
        return [(int(it[b]), int(st[b]), ns[b] * 1e-6) for b in range(self.nb)]


def _blocks_fastest(runs):
    """Repeated per-block solves -> per block {iterations, status, time_ms} (fastest t_wall_solver),
    and their sum [ms].  Each run must give the same iterations (the solvers are deterministic)."""
    first = runs[0][2]["blocks"]
    out = []
    for k, b in enumerate(first):
        its = {r[2]["blocks"][k]["iterations"] for r in runs}
        if len(its) != 1:
            raise RuntimeError(f"block {k}: iteration counts differ between repetitions: {sorted(its)}")
        d = {"states": b["states"], "inputs": b["inputs"], "iterations": b["iterations"], "status": b["status"],
             "time_ms": 1e3 * min(r[2]["blocks"][k]["t_wall_solver"] for r in runs)}
        if "t_setup" in b:
            d["setup_ms"] = 1e3 * min(r[2]["blocks"][k]["t_setup"] for r in runs)
        out.append(d)
    return out, float(sum(d["time_ms"] for d in out))


def _agreement(ref, qp, traj, du, sol, peer: str) -> dict:
    """The peer's plan against the generated one (PLAN_AGREE)."""
    xi_p, du_p, info = sol
    j_gen = ref.objective(qp, traj, du)
    d = {"max_abs_traj_diff": float(np.abs(traj - xi_p).max()), "max_abs_du_diff": float(np.abs(du - du_p).max()),
         "rel_cost_diff": float(abs(info["objective"] - j_gen) / j_gen)}
    tol_x, tol_j = PLAN_AGREE[peer]
    d["agrees"] = bool(d["max_abs_traj_diff"] <= tol_x and d["max_abs_du_diff"] <= tol_x and d["rel_cost_diff"] <= tol_j)
    return d


PLANNER_CASES = ("square_dt1.5", "square_dt2", "square_dt2.5", "complex_dt2")


def bench_planner(cfg, reps: int = 7, opt: str = "-O2", progress: bool = True, cases=PLANNER_CASES,
                  context: bool = True) -> dict:
    """The generated planner (double, its three independent blocks solved one after the other;
    timed in C, fastest of reps) against, on the same problems (the first 15 s of the square at dt
    1.5, 2.0, 2.5 s and of the complex trajectory, planned from hover):

    - casadi_hpipm_blocks: HPIPM through CasADi on the same blocks (each block's stage-wise QP
      its own OCP-structured problem, ref.solve_hpipm_blocks, options ref.HPIPM_OPTIONS), its
      t_wall_solver summed over the blocks, fastest of reps per block;
    - piqp_blocks: piqp (sparse interior point) on the same blocks, exact soft problem, its
      solve_time summed (setup excluded, reported apart), tolerances PIQP_* matched;
    - context (context=True): casadi_hpipm, HPIPM on the coupled 16-state problem (fastest of
      reps), and the scaling of the generated planner from N = 300 to 600.

    Every peer's plan is checked against the generated one (PLAN_AGREE); 'all_agree' is False if
    any differs.  cases: a subset of PLANNER_CASES."""
    import dataclasses
    check("bench", "tqdm", "piqp")
    from tqdm import tqdm
    from ..generator import planner as gen_planner
    from ..generator.constants import PLAN_MU_TOL
    from ..references import planner as ref
    from ..sim import waypoints as wpmod
    problem = derive(cfg)
    N, horizon_s = problem.planner.N, problem.planner.N * problem.planner.ts
    tol = gen_planner.termination_tol(N, "double")
    piqp_tol = {"eps_abs": tol, "eps_rel": tol, "eps_gap_abs_per_row": PLAN_MU_TOL["double"], "eps_gap_rel": tol,
                "kkt_solver": PIQP_KKT}
    out = {"config": cfg.name, "opt_flags": opt, "reps": reps,
           "timing": "fastest of reps, the solvers interleaved (one repetition of each per round): generated sp_plan_solve timed in C; HPIPM its t_wall_solver; piqp its "
                     "solve_time; block peers summed over the blocks",
           "agreement_tolerances": {k: {"traj_du": v[0], "rel_cost": v[1]} for k, v in PLAN_AGREE.items()},
           "piqp_settings": piqp_tol, "problems": {}}
    gen = render_to_dir(problem, "double")
    bench = _PlannerBench(gen, opt)
    pl = bench.handle
    xi0 = np.concatenate([problem.model.x_hover, problem.model.u_hover])
    all_cases = {f"square_dt{dt:g}": ("square", dt) for dt in (1.5, 2.0, 2.5)}
    all_cases["complex_dt2"] = ("complex", 2.0)
    bar = tqdm(total=len(cases) + int(context), desc="bench planner", disable=not progress)
    for name in cases:
        wp = wpmod.builtin(*all_cases[name])
        wp = wp[wp[:, 0] <= horizon_s]
        qp = ref.build(cfg, xi0, wp, N)   # from the configuration and the model, not the tables
        # the repetitions interleave the solvers (one of each per round, fastest kept), so that a
        # busy spell of the machine slows every solver's repetitions alike
        gen_runs, blk_runs, hb_runs, pq_runs, hp = [], [], [], [], []
        for _ in range(reps):
            gen_runs.append(bench.solve(xi0, wp, 1))
            blk_runs.append(bench.blocks(xi0, wp, 1))
            hb_runs.append(ref.solve_hpipm_blocks(qp))
            pq_runs.append(ref.solve_piqp_blocks(qp, tol, tol, lambda m: m * PLAN_MU_TOL["double"], tol,
                                                 kkt_solver=PIQP_KKT))
            if context:
                hp.append(ref.solve_hpipm(qp))
        t_ms = min(g[0] for g in gen_runs)
        _, st, it = gen_runs[-1]
        traj, du = pl.traj.copy(), pl.du.copy()
        blk = [(b[0], b[1], min(r[k][2] for r in blk_runs)) for k, b in enumerate(blk_runs[-1])]
        if len({g[1:] for g in gen_runs}) != 1 or len({tuple(b[:2] for b in r) for r in blk_runs}) != 1:
            raise RuntimeError(f"{name}: the generated planner's statuses or iterations differ between repetitions")
        if max(b[0] for b in blk) != it or max(b[1] for b in blk) != st:
            raise RuntimeError(f"{name}: the per-block solves ({blk}) do not match sp_plan_solve (status {st}, "
                               f"iterations {it})")
        hb_blocks, t_hb = _blocks_fastest(hb_runs)
        pq_blocks, t_pq = _blocks_fastest(pq_runs)
        gen_blocks = [{"states": b["states"], "iterations": g[0], "status": g[1], "time_ms": g[2]}
                      for b, g in zip(hb_blocks, blk)]
        res = {
            "waypoints": int(len(wp)),
            "velocity_bound_active": bool(ref.max_velocity_violation(qp, traj) > 0),
            "generated": {"time_ms": t_ms, "iterations": it, "status": st, "blocks": gen_blocks},
            "casadi_hpipm_blocks": {"time_ms": t_hb, "blocks": hb_blocks,
                                    "success": all(r[2]["success"] for r in hb_runs),
                                    **_agreement(ref, qp, traj, du, hb_runs[-1], "casadi_hpipm_blocks")},
            "piqp_blocks": {"time_ms": t_pq, "setup_ms": float(sum(b["setup_ms"] for b in pq_blocks)),
                            "blocks": pq_blocks, "success": all(r[2]["success"] for r in pq_runs),
                            **_agreement(ref, qp, traj, du, pq_runs[-1], "piqp_blocks")},
        }
        res["iterations_per_block"] = {"generated": [b["iterations"] for b in gen_blocks],
                                       "casadi_hpipm": [b["iterations"] for b in hb_blocks],
                                       "piqp": [b["iterations"] for b in pq_blocks]}
        res["ratio_vs_casadi_hpipm_blocks"] = t_ms / t_hb
        res["ratio_per_block_vs_casadi_hpipm"] = [g["time_ms"] / h["time_ms"] for g, h in zip(gen_blocks, hb_blocks)]
        res["ratio_vs_piqp_blocks"] = t_ms / t_pq
        if context:
            t_h = 1e3 * min(h[2]["t_wall_solver"] for h in hp)
            res["casadi_hpipm"] = {"time_ms": t_h, "iterations": hp[-1][2]["iterations"], "status": hp[-1][2]["status"],
                                   **_agreement(ref, qp, traj, du, hp[-1], "casadi_hpipm")}
            res["ratio_vs_casadi_hpipm"] = t_ms / t_h
        peers = [k for k in PLAN_AGREE if k in res]
        res["all_agree"] = all(res[k]["agrees"] for k in peers)
        out["problems"][name] = res
        bar.update()
    probs = out["problems"].values()
    out["ratio_vs_casadi_hpipm_blocks"] = float(np.median([r["ratio_vs_casadi_hpipm_blocks"] for r in probs]))
    out["ratio_vs_piqp_blocks"] = float(np.median([r["ratio_vs_piqp_blocks"] for r in probs]))
    out["iterations_per_block_within_hpipm"] = all(
        g <= h for r in probs for g, h in zip(r["iterations_per_block"]["generated"], r["iterations_per_block"]["casadi_hpipm"]))
    out["all_agree"] = all(r["all_agree"] for r in probs)
    if context:
        out["ratio_vs_casadi_hpipm"] = float(np.median([r["ratio_vs_casadi_hpipm"] for r in probs]))
        # linear cost in N: the same generator at N = 600 on a trajectory twice as long
        p600 = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, horizon=2 * cfg.planner.horizon,
                                                                    max_waypoints=2 * cfg.planner.max_waypoints))
        b600 = _PlannerBench(render_to_dir(derive(p600), "double"), opt)
        wp2 = wpmod.builtin("square", 2.0)
        long = np.vstack([wp2, wp2[1:] + np.array([wp2[-1, 0], 0.0, 0.0, 0.0])])
        t300, _, it300 = bench.solve(xi0, long[long[:, 0] <= horizon_s], reps)
        t600, _, it600 = b600.solve(xi0, long[long[:, 0] <= 2 * horizon_s], reps)
        out["scaling_600_over_300"] = t600 / t300
        out["scaling_iterations"] = {"N300": int(it300), "N600": int(it600)}
        bar.update()
    bar.close()
    for prec in ("double", "float"):
        man = json.loads(render_all(problem, prec)["manifest.json"])
        out[f"memory_bytes_{prec}"] = man["memory"]["planner"]["total_bytes"]
    return out


def print_planner(res: dict):
    print(f"Planner benchmark (config {res['config']}, generated C built with {res['opt_flags']}, fastest of "
          f"{res['reps']} interleaved repetitions; generated: sp_plan_solve timed in C; HPIPM (CasADi): its "
          f"t_wall_solver; piqp: its solve_time; the block peers' times summed over the three blocks)")
    print(f"  {'problem':<14} {'wp':>3} {'generated [ms]':>15} {'HPIPM blocks':>13} {'piqp blocks':>12} "
          f"{'ratio':>6} {'ratio piqp':>10}   iterations per block: generated / HPIPM / piqp")
    for name, r in res["problems"].items():
        g, h, q, ib = r["generated"], r["casadi_hpipm_blocks"], r["piqp_blocks"], r["iterations_per_block"]
        its = " / ".join(",".join(str(v) for v in ib[k]) for k in ("generated", "casadi_hpipm", "piqp"))
        print(f"  {name:<14} {r['waypoints']:3d} {g['time_ms']:15.2f} {h['time_ms']:13.2f} {q['time_ms']:12.2f} "
              f"{r['ratio_vs_casadi_hpipm_blocks']:6.3f} {r['ratio_vs_piqp_blocks']:10.3f}   {its}")
    print(f"  ratio generated / CasADi-HPIPM on the blocks (median over problems): {res['ratio_vs_casadi_hpipm_blocks']:.3f}")
    print(f"  ratio generated / piqp on the blocks (median over problems): {res['ratio_vs_piqp_blocks']:.3f}")
    print(f"  iterations per block no more than HPIPM's on every problem: {res['iterations_per_block_within_hpipm']}")
    print("  per block [ms] (generated / HPIPM), ratio:")
    for name, r in res["problems"].items():
        cells = [f"{g['time_ms']:.2f} / {h['time_ms']:.2f} ({x:.2f})" for g, h, x in
                 zip(r["generated"]["blocks"], r["casadi_hpipm_blocks"]["blocks"], r["ratio_per_block_vs_casadi_hpipm"])]
        print(f"    {name:<14} " + "   ".join(cells))
    if "ratio_vs_casadi_hpipm" in res:
        print("  context, the coupled 16-state problem:")
        print(f"    {'problem':<14} {'HPIPM [ms]':>11} {'it':>3} {'ratio':>6}")
        for name, r in res["problems"].items():
            print(f"    {name:<14} {r['casadi_hpipm']['time_ms']:11.2f} {r['casadi_hpipm']['iterations']!s:>3} "
                  f"{r['ratio_vs_casadi_hpipm']:6.3f}")
        print(f"    ratio generated / CasADi-HPIPM coupled (median): {res['ratio_vs_casadi_hpipm']:.3f}")
        print(f"  scaling: solve time at N = 600 over N = 300: {res['scaling_600_over_300']:.2f} "
              f"(iterations {res['scaling_iterations']['N300']} -> {res['scaling_iterations']['N600']})")
    print("  agreement with the generated plan (max |traj diff|, max |du diff|, relative cost diff; bound):")
    for name, r in res["problems"].items():
        for peer in PLAN_AGREE:
            if peer in r:
                a = r[peer]
                tx, tj = res["agreement_tolerances"][peer]["traj_du"], res["agreement_tolerances"][peer]["rel_cost"]
                print(f"    {name:<14} {peer:<20} {a['max_abs_traj_diff']:.1e} {a['max_abs_du_diff']:.1e} "
                      f"{a['rel_cost_diff']:.1e}  ({tx:.0e}, {tj:.0e}) {'ok' if a['agrees'] else 'DIFFERS'}")
        if r["velocity_bound_active"]:
            print(f"    {name:<14} a velocity bound is active in the plan: HPIPM's hard-bound problem differs")
    print(f"  all peers agree: {res['all_agree']}")
    print(f"  static memory: {res['memory_bytes_double']} B double, {res['memory_bytes_float']} B float")


def bench_soak(cfg, duration: float = 3600.0, progress: bool = True) -> dict:
    """One hour of simulated flight (360,000 control steps at 100 Hz): the square at dt = 2 s
    flown over and over with estimated-state feedback; no NaN, statuses counted, the filter
    covariance bounded, the warm start and every struct of constant size (static by design)."""
    from ..host.handles import KalmanFilter, Mpc, Planner
    from ..sim import waypoints as wpmod
    problem = derive(cfg)
    sq = wpmod.builtin("square", 2.0)
    period = float(sq[-1, 0])
    reps = int(np.ceil(duration / period)) + 1
    wp = np.vstack([sq + np.array([k * period, 0.0, 0.0, 0.0]) for k in range(reps)])
    gen = render_to_dir(problem, "double")
    # every struct is fixed at compile time (no allocation anywhere): report the sizes flown with
    sizes = {"kf_state": KalmanFilter(gen).ffi.sizeof("sp_kf_state"), "mpc_memory": Mpc(gen).ffi.sizeof("sp_mpc_memory"),
             "planner_workspace": Planner(gen).ffi.sizeof("sp_plan_workspace")}
    t0 = time.time()
    rec = cl.fly(cfg, duration, waypoints=wp, problem=problem, gen_dir=gen)
    wall = time.time() - t0
    tr = rec.kf_P_trace
    n = len(rec.t)
    return {
        "duration_s": duration, "steps": int(n), "wall_s": wall,
        "finite": bool(np.all(np.isfinite(rec.x_true)) and np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.x_est))),
        "kf_status_counts": {str(int(k)): int(v) for k, v in zip(*np.unique(rec.kf_status, return_counts=True))},
        "mpc_status_counts": {str(int(k)): int(v) for k, v in zip(*np.unique(rec.mpc_status, return_counts=True))},
        "planner_status_counts": {str(int(k)): int(v) for k, v in zip(*np.unique(rec.planner["status"], return_counts=True))},
        "mpc_iterations_max": int(rec.mpc_iterations.max()),
        "P_trace_first_minute_max": float(tr[:6000].max()), "P_trace_max": float(tr.max()),
        "P_trace_last_minute_max": float(tr[-6000:].max()),
        "P_trace_first_minute_median": float(np.median(tr[:6000])),
        "P_trace_last_minute_median": float(np.median(tr[-6000:])),
        "kf_gate": rec.kf_gate,   # a gated sample lets P grow for that step (the max above)
        "payload_error_last_minute_max_m": float(np.linalg.norm(rec.payload[-6000:] - rec.ref[-6000:], axis=1).max()),
        "struct_bytes": sizes,
    }
