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
    if args.component == "mpc":
        res = bench_mpc(cfg, reps=15 if args.reps is None else args.reps, opt=opt)
        print_mpc(res)
    elif args.component == "planner":
        res = bench_planner(cfg, reps=7 if args.reps is None else args.reps, opt=opt)
        print_planner(res)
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
    return 0


def _time_planner(pl, xi0, wp, reps):
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        st, it = pl.solve(xi0, wp)
        best = min(best, time.perf_counter() - t0)
    return best * 1e3, st, it


def bench_planner(cfg, reps: int = 7, opt: str = "-O2", progress: bool = True) -> dict:
    """The generated planner against HPIPM (CasADi, its t_wall_solver) and OSQP (CasADi, wall
    time) on the same problems: the first 15 s of the square at dt 1.5, 2.0, 2.5 s and of the
    complex trajectory, planned from hover."""
    import dataclasses
    check("bench", "tqdm")
    from tqdm import tqdm
    from ..host.handles import Planner
    from ..references import planner as ref
    from ..sim import waypoints as wpmod
    problem = derive(cfg)
    out = {"config": cfg.name, "opt_flags": opt, "problems": {}}
    gen = render_to_dir(problem, "double")
    pl = Planner(gen, opt=opt)
    xi0 = np.concatenate([problem.model.x_hover, problem.model.u_hover])
    cases = [(f"square_dt{dt:g}", wpmod.builtin("square", dt)) for dt in (1.5, 2.0, 2.5)]
    cases.append(("complex_dt2", wpmod.builtin("complex", 2.0)))
    N, horizon_s = problem.planner.N, problem.planner.N * problem.planner.ts
    bar = tqdm(total=len(cases) + 1, desc="bench planner", disable=not progress)
    ratios = []
    for name, wp in cases:
        wp = wp[wp[:, 0] <= horizon_s]
        t_ms, st, it = _time_planner(pl, xi0, wp, reps)
        qp = ref.build(cfg, xi0, wp, N)   # from the configuration and the model, not the tables
        hp = [ref.solve_hpipm(qp) for _ in range(3)]
        xi_h, _, info_h = hp[-1]
        t_h = float(np.median([h[2]["t_wall_solver"] for h in hp])) * 1e3
        xi_o, _, info_o = ref.solve_osqp(qp)
        res = {
            "waypoints": int(len(wp)),
            "generated": {"median_ms": t_ms, "iterations": int(it), "status": int(st)},
            "casadi_hpipm": {"median_ms": t_h, "iterations": info_h.get("iterations"),
                             "max_abs_traj_diff": float(np.abs(pl.traj - xi_h).max())},
            "casadi_osqp": {"median_ms": float(info_o["t_wall_solver"]) * 1e3, "iterations": info_o.get("iterations"),
                            "max_abs_traj_diff": float(np.abs(pl.traj - xi_o).max())},
        }
        res["ratio_vs_casadi_hpipm"] = t_ms / t_h
        ratios.append(res["ratio_vs_casadi_hpipm"])
        out["problems"][name] = res
        bar.update()
    # linear cost in N: the same generator at N = 600 on a trajectory twice as long
    p600 = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, horizon=2 * cfg.planner.horizon,
                                                                max_waypoints=2 * cfg.planner.max_waypoints))
    pr600 = derive(p600)
    pl600 = Planner(render_to_dir(pr600, "double"), opt=opt)
    wp2 = wpmod.builtin("square", 2.0)
    long = np.vstack([wp2, wp2[1:] + np.array([wp2[-1, 0], 0.0, 0.0, 0.0])])
    t300, _, it300 = _time_planner(pl, xi0, long[long[:, 0] <= horizon_s], reps)
    t600, _, it600 = _time_planner(pl600, xi0, long[long[:, 0] <= 2 * horizon_s], reps)
    bar.update()
    bar.close()
    out["scaling_600_over_300"] = t600 / t300
    out["scaling_iterations"] = {"N300": int(it300), "N600": int(it600)}
    out["ratio_vs_casadi_hpipm"] = float(np.median(ratios))
    for prec in ("double", "float"):
        man = json.loads(render_all(problem, prec)["manifest.json"])
        out[f"memory_bytes_{prec}"] = man["memory"]["planner"]["total_bytes"]
    return out


def print_planner(res: dict):
    print(f"Planner benchmark (config {res['config']}, generated C built with {res['opt_flags']}; HPIPM: CasADi's "
          f"t_wall_solver; OSQP: wall time of the CasADi call)")
    print(f"  {'problem':<14} {'wp':>3} {'generated [ms]':>15} {'it':>3} {'HPIPM [ms]':>11} {'it':>4} {'OSQP [ms]':>10} "
          f"{'ratio':>6} {'|diff| HPIPM':>13}")
    for name, r in res["problems"].items():
        g, h, o = r["generated"], r["casadi_hpipm"], r["casadi_osqp"]
        print(f"  {name:<14} {r['waypoints']:3d} {g['median_ms']:15.2f} {g['iterations']:3d} {h['median_ms']:11.2f} "
              f"{str(h['iterations']):>4} {o['median_ms']:10.1f} {r['ratio_vs_casadi_hpipm']:6.3f} "
              f"{h['max_abs_traj_diff']:13.2e}")
    print(f"  ratio generated / CasADi-HPIPM (median over problems): {res['ratio_vs_casadi_hpipm']:.3f}")
    print(f"  scaling: solve time at N = 600 over N = 300: {res['scaling_600_over_300']:.2f} "
          f"(iterations {res['scaling_iterations']['N300']} -> {res['scaling_iterations']['N600']})")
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
