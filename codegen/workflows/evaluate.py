"""The paper's evaluation (`evaluate`): Tables I-IV on the reference plant(s), the disturbance
section, figures, report.md and results.json."""
from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from .._extras import check
from ..generator import config as cfgmod
from ..sim import waypoints as wpmod
from ..sim import closedloop as cl
from ..sim import metrics
from ..sim.faults import NAMES as FAULT_NAMES
from ..sim.faults import fly_kwargs
from ..sim.plant import wind_force
from .simulate import run_case

PAPER = {  # the paper's figures (anchors, not targets to hard-code)
    "square": {1.5: (0.873, 32.45, 38.03), 2.0: (0.864, 16.12, 18.79), 2.5: (0.874, 1.33, 4.61)},
    "square_est": {1.5: (0.085, 0.097, 0.167, 0.202), 2.0: (0.049, 0.052, 0.115, 0.126), 2.5: (0.075, 0.095, 0.149, 0.203)},
    "sweep_est": {(0.5, 1): 0.201, (0.5, 2): 0.145, (0.5, 3): 0.186, (1.0, 1): 0.190, (1.0, 2): 0.146, (1.0, 3): 0.168,
                  (1.5, 1): 0.179, (1.5, 2): 0.141, (1.5, 3): 0.163},
    "sweep_delta": {(0.5, 1): 4.50, (0.5, 2): 5.76, (0.5, 3): 5.66, (1.0, 1): 2.29, (1.0, 2): 4.97, (1.0, 3): 3.37,
                    (1.5, 1): 1.53, (1.5, 2): 4.26, (1.5, 3): 1.62},
}


def _job(spec: dict) -> tuple[str, dict]:
    cfg = cfgmod.from_dict(spec["cfg"], name=spec["cfg_name"])
    wp = np.array(spec["wp"])
    extra = fly_kwargs(spec["fault"], cfg, spec["seed"]) if spec.get("fault") else {}
    res = run_case(cfg, wp, feedback=spec["feedback"], seed=spec["seed"], keep=spec.get("keep", False),
                   gen_dir=Path(spec["gen_dir"]) if spec.get("gen_dir") else None, plant=spec.get("plant", "rigid"),
                   precision=spec.get("precision", "double"), **extra)
    res["case"] = spec.get("case", spec["key"])
    if spec.get("keep"):
        rec = res.pop("_rec")
        ol, weight = res.pop("_ol")
        g = res.pop("_grid")
        res["_series"] = {"t": rec.t.tolist(), "payload": rec.payload.tolist(), "x_true": rec.x_true[:, [0, 1, 3, 4]].tolist(),
                          "x_est": rec.x_est[:, [3, 4]].tolist(), "ol": ol[:len(g)].tolist(), "grid": g.tolist(),
                          "weight": weight[:len(g)].tolist()}
    return spec["key"], res


def run_key(plant: str, precision: str, case: str) -> str:
    """The key of a run in results.json: the case ("square/2/estimated"), prefixed by the plant
    unless rigid and by the precision unless double ("mujoco:float:square/2/estimated")."""
    return "".join(f"{v}:" for v, dflt in ((plant, "rigid"), (precision, "double")) if v != dflt) + case


def jobs_list(cfg: cfgmod.Config, seed: int = 0, plant: str = "rigid", precision: str = "double",
              keep: bool = True) -> list[dict]:
    """The evaluation's missions on one plant in one precision; keep=False drops the records kept
    for the figures (which are drawn from one precision only)."""
    specs = _jobs(cfg, seed)
    for sp in specs:
        sp["plant"], sp["precision"], sp["case"] = plant, precision, sp["key"]
        sp["key"] = run_key(plant, precision, sp["key"])
        sp["keep"] = sp.get("keep", False) and keep
    return specs


def select(results: dict, plant: str, precision: str) -> dict:
    """The runs on one plant in one precision, by case."""
    return {r["case"]: r for r in results.values() if r["plant"] == plant and r["precision"] == precision}


def _jobs(cfg: cfgmod.Config, seed: int) -> list[dict]:
    base = cfg.to_dict()
    specs = []
    for dt in (1.5, 2.0, 2.5):
        wp = wpmod.builtin("square", dt).tolist()
        for fb in ("estimated", "ground-truth"):
            specs.append({"key": f"square/{dt:g}/{fb}", "cfg": base, "cfg_name": cfg.name, "wp": wp, "feedback": fb,
                          "seed": seed, "keep": True})
    wp2 = wpmod.builtin("complex", 2.0).tolist()
    for m in (0.5, 1.0, 1.5):
        for length in (1.0, 2.0, 3.0):
            c = json.loads(json.dumps(base))
            c["model"]["payload_mass"], c["model"]["cable_length"] = m, length
            for fb in ("estimated", "ground-truth"):
                specs.append({"key": f"sweep/{m:g}/{length:g}/{fb}", "cfg": c, "cfg_name": cfg.name, "wp": wp2,
                              "feedback": fb, "seed": seed})
    for fault in FAULT_NAMES:
        specs.append({"key": f"fault/{fault}", "cfg": base, "cfg_name": cfg.name, "wp": wpmod.builtin("square", 2.0).tolist(),
                      "feedback": "estimated", "seed": seed, "fault": fault})
    wp3 = wpmod.builtin("complex", 3.0).tolist()
    for fb in ("estimated", "ground-truth"):
        specs.append({"key": f"complex3/{fb}", "cfg": base, "cfg_name": cfg.name, "wp": wp3, "feedback": fb,
                      "seed": seed, "keep": fb == "estimated"})
    return specs


def run_jobs(specs: list[dict], jobs: int | None = None, progress: bool = True) -> tuple[dict, float, int]:
    """Run the specs over a process pool: (results by key, wall time [s], worker processes)."""
    check("sim", "tqdm")
    from tqdm import tqdm
    jobs = jobs or max(1, os.cpu_count() or 1)
    results = {}
    t0 = time.time()
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futs = [pool.submit(_job, s) for s in specs]
        for f in tqdm(as_completed(futs), total=len(futs), desc="evaluate", disable=not progress):
            k, r = f.result()
            results[k] = r
    return {s["key"]: results[s["key"]] for s in specs}, time.time() - t0, jobs


def evaluate(cfg: cfgmod.Config, out: Path, jobs: int | None = None, seed: int = 0, progress: bool = True,
             plants: tuple = ("rigid",), precisions: tuple = ("double", "float")) -> dict:
    """Every mission on every plant in every precision.  The tables I-IV, the fault table and the
    figures come from the first precision (double when it is flown); with both precisions each
    plant's section adds the float-beside-double table."""
    main_prec = precisions[0]
    specs = [sp for pl in plants for prec in precisions
             for sp in jobs_list(cfg, seed, pl, prec, keep=prec == main_prec)]
    results, wall, jobs = run_jobs(specs, jobs, progress)
    out.mkdir(parents=True, exist_ok=True)
    series = {k: r.pop("_series") for k, r in results.items() if "_series" in r}
    summary = {"config": cfg.name, "config_hash": cfg.digest(), "wall_time_s": wall, "jobs": jobs,
               "plants": list(plants), "precisions": list(precisions), "runs": results}
    (out / "results.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    text = []
    for pl in plants:
        sub = select(results, pl, main_prec)
        ser = {results[k]["case"]: v for k, v in series.items() if results[k]["plant"] == pl}
        d = out if pl == plants[0] else out / pl
        d.mkdir(parents=True, exist_ok=True)
        figures(ser, cfg, d)
        text.append(report(sub, cfg, wall, jobs, pl, "" if pl == plants[0] else f"{pl}/", main_prec, len(results)))
        if len(precisions) > 1:
            text.append(precision_table(results, pl, precisions))
    if len(plants) > 1:
        text.append(side_by_side(results, plants, main_prec))
    if cfg.estimator.disturbance != "none":
        text.append(disturbance_section(cfg, out, plants, seed))
    (out / "report.md").write_text("\n".join(text))
    return summary


#: the disturbance figure's case: the square (dt 2 s) in a steady wind, then a settled hover
DIST_WIND = (3.0, 0.0, 0.0)   # [m/s], model world frame
DIST_HOLD = 14.0              # [s] flown after the last waypoint


def disturbance_section(cfg, out: Path, plants: tuple, seed: int = 0) -> str:
    """The disturbance estimate against the force the wind exerts, and the payload's distance from
    the last waypoint, with the configuration's estimator and with the paper's ("none"), on each
    plant: figure disturbance_estimation.png and a table of the final offsets."""
    import dataclasses
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..sim.mujoco_plant import MujocoParams
    none = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, disturbance="none"))
    wp = wpmod.builtin("square", 2.0)
    dur = float(wp[-1, 0]) + DIST_HOLD
    m = cfg.model
    w = np.asarray(DIST_WIND)
    # the force of the wind in the split model's terms: the drags' share on the vehicle [N]
    d_true = (m.uav_drag + m.payload_drag) * w
    fig, axes = plt.subplots(2, len(plants), figsize=(6.5 * len(plants), 6.5), squeeze=False)
    L = ["## Disturbance estimation (square, dt = 2 s, steady wind 3 m/s along x, then a 14 s hover)", "",
         f"The configuration's estimator ({cfg.estimator.disturbance}, disturbance_q = "
         f"{cfg.estimator.disturbance_q:g} N^2/s) against the paper's (none). The wind's force on the vehicle in "
         f"the split model's terms is (d_uav + d_l) w = {d_true[0]:.2f} N along x; on the MuJoCo plant the "
         "cable's weight adds a vertical force the model does not have. Final offset: mean distance of the "
         "payload from the last waypoint over the last 2 s. Figure: disturbance_estimation.png.", "",
         "| plant | final offset, none [cm] | final offset, estimated [cm] | d at the end (x, y, z) [N] |",
         "|---|---|---|---|"]
    for j, pl in enumerate(plants):
        kw = ({"plant": "mujoco", "mujoco_params": MujocoParams(wind=DIST_WIND)} if pl == "mujoco" else
              {"force": wind_force(m, DIST_WIND)})
        recs = {name: cl.fly(c, dur, waypoints=wp, seed=seed, **kw) for name, c in (("none", none), ("estimated", cfg))}
        offs = {k: metrics.final_offset(r.t, r.payload, wp[-1, 1:4]) for k, r in recs.items()}
        r = recs["estimated"]
        d_end = r.x_est[r.t >= r.t[-1] - 2.0, 13:16].mean(axis=0)
        L.append(f"| {pl} | {100 * offs['none']:.2f} | {100 * offs['estimated']:.2f} | "
                 + ", ".join(f"{v:+.3f}" for v in d_end) + " |")
        ax = axes[0, j]
        for k, c in zip(range(3), ("C0", "C1", "C2")):
            ax.plot(r.t, r.x_est[:, 13 + k], c, lw=1, label=f"d_{'xyz'[k]} estimated")
        ax.axhline(d_true[0], color="C0", ls=":", lw=1, label="wind force along x (drag model)")
        ax.set_title(f"{pl} plant: disturbance estimate")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("[N]")
        ax.legend(fontsize=7)
        ax = axes[1, j]
        for k, c in (("none", "C3"), ("estimated", "C2")):
            e = np.linalg.norm(recs[k].payload - wp[-1, 1:4], axis=1)
            ax.semilogy(recs[k].t, np.maximum(e, 1e-4), c, lw=1, label=f"{k}: final offset {100 * offs[k]:.2f} cm")
        ax.axvline(wp[-1, 0], color="k", ls=":", lw=0.8)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("payload distance from the last waypoint [m]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "disturbance_estimation.png", dpi=100)
    plt.close(fig)
    return "\n".join(L + [""])


def precision_table(results: dict, plant: str, precisions: tuple = ("double", "float")) -> str:
    """Float beside double on one plant: Delta_RMSE and the swing estimation RMSE of every case
    flown in both precisions (in the order of the runs), the largest differences, and the float
    runs' statuses."""
    a, b = precisions
    A, B = select(results, plant, a), select(results, plant, b)
    cases = [c for c in A if c in B]
    L = [f"## {b.capitalize()} beside {a}: the {b} build flies the same missions ({plant} plant)", "",
         f"Every mission above flown again with the filter, MPC and planner generated in {b} (the build a flight "
         f"controller runs) on the same plant, seed and sensor noise; the open-loop baseline (RMSE_OL) is the "
         f"double build's in both. Differences: {b} - {a}.", "",
         f"| run | Delta_RMSE {a} / {b} [%] | diff [pp] | est. RMSE theta_l {a} / {b} [rad] | "
         f"est. RMSE phi_l {a} / {b} [rad] | max est. diff [rad] | planner solves not OPTIMAL {a} / {b} |",
         "|---|---|---|---|---|---|---|"]

    def not_optimal(r):
        return sum(v for k, v in r["solvers"]["planner"]["status_counts"].items() if k != "0")

    worst_d, worst_e = (0.0, None), (0.0, None)
    for c in cases:
        x, y = A[c], B[c]
        dd = y["delta_rmse_pct"] - x["delta_rmse_pct"]
        de = max(abs(y["est_rmse"][k] - x["est_rmse"][k]) for k in ("theta_l", "phi_l"))
        worst_d = max(worst_d, (abs(dd), c), key=lambda v: v[0])
        worst_e = max(worst_e, (de, c), key=lambda v: v[0])
        L.append(f"| {c} | {x['delta_rmse_pct']:+.3f} / {y['delta_rmse_pct']:+.3f} | {dd:+.1e} | "
                 f"{x['est_rmse']['theta_l']:.4f} / {y['est_rmse']['theta_l']:.4f} | "
                 f"{x['est_rmse']['phi_l']:.4f} / {y['est_rmse']['phi_l']:.4f} | {de:.1e} | "
                 f"{not_optimal(x)} / {not_optimal(y)} |")
    st = {}
    for c in cases:
        for comp in ("kf", "mpc", "planner"):
            for k, v in B[c]["solvers"][comp]["status_counts"].items():
                st.setdefault(comp, {}).setdefault(k, 0)
                st[comp][k] += v
    L += ["", f"- {len(cases)} runs in both precisions; largest |Delta_RMSE difference| {worst_d[0]:.1e} pp "
          f"({worst_d[1]}); largest swing estimation RMSE difference {worst_e[0]:.1e} rad ({worst_e[1]})",
          f"- {b} runs: statuses (code: count; the enums of sp_kf.h, sp_mpc.h, sp_plan.h) filter {st.get('kf', {})}, "
          f"MPC {st.get('mpc', {})}, planner {st.get('planner', {})}; every run finite: "
          f"{all(B[c]['finite'] for c in cases)}", ""]
    return "\n".join(L)


def side_by_side(results: dict, plants: tuple, precision: str = "double") -> str:
    def key(pl, k):
        return run_key(pl, precision, k)
    L = [f"# Both plants side by side ({precision} build)", "",
         "| run | " + " | ".join(f"{pl}: Delta est / gt [%]" for pl in plants) + " | "
         + " | ".join(f"{pl}: est. RMSE theta_l, phi_l [rad]" for pl in plants) + " |",
         "|---" * (1 + 2 * len(plants)) + "|"]
    runs = [f"square/{dt:g}" for dt in (1.5, 2.0, 2.5)] + [f"sweep/{m:g}/{l:g}" for m in (0.5, 1.0, 1.5)
                                                           for l in (1.0, 2.0, 3.0)] + ["complex3"]
    for r in runs:
        cells, ests = [], []
        for pl in plants:
            e, g = results[key(pl, r + "/estimated")], results[key(pl, r + "/ground-truth")]
            cells.append(f"{e['delta_rmse_pct']:+.2f} / {g['delta_rmse_pct']:+.2f}")
            ests.append(f"{e['est_rmse']['theta_l']:.3f}, {e['est_rmse']['phi_l']:.3f}")
        L.append(f"| {r} | " + " | ".join(cells) + " | " + " | ".join(ests) + " |")
    return "\n".join(L) + "\n"


def figures(series: dict, cfg, out: Path):
    check("sim", "matplotlib", what="plotting")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    # Fig. 5-like: the OL plans of the square at three speeds
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for ax, dt in zip(axes, (1.5, 2.0, 2.5)):
        s = series[f"square/{dt:g}/estimated"]
        ol = np.array(s["ol"])
        wp = wpmod.builtin("square", dt)
        ax.plot(wp[:, 1], wp[:, 2], "ks", label="waypoints")
        ax.plot(ol[:, 0], ol[:, 1], "C1", label="OL plan")
        ax.set_title(f"square, dt = {dt:g} s")
        ax.set_xlabel("x [m]")
        ax.axis("equal")
    axes[0].set_ylabel("y [m]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ol_plans_square.png", dpi=100)
    plt.close(fig)
    # Fig. 6-like: closed-loop tracking on the square at dt = 2 s
    s = series["square/2/estimated"]
    t, pay, g, ol = np.array(s["t"]), np.array(s["payload"]), np.array(s["grid"]), np.array(s["ol"])
    wp = wpmod.builtin("square", 2.0)
    ref = metrics.zoh_reference(wp, t)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1, 1.6]})
    axes[0].plot(wp[:, 1], wp[:, 2], "ks", label="waypoints")
    axes[0].plot(ol[:, 0], ol[:, 1], "C1--", label="OL plan")
    axes[0].plot(pay[:, 0], pay[:, 1], "C0", label="payload (closed loop)")
    axes[0].axis("equal")
    axes[0].set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    axes[0].legend(fontsize=8)
    for j, c in ((0, "C0"), (1, "C2")):
        axes[1].plot(t, ref[:, j], "k", lw=0.8)
        axes[1].plot(g, ol[:, j], c + "--", lw=1)
        axes[1].plot(t, pay[:, j], c, lw=1.2, label=f"{'xy'[j]}_l flown (dashed: OL plan, black: ZOH reference)")
    axes[1].set_xlabel("t [s]")
    axes[1].set_ylabel("payload position [m]")
    axes[1].legend(fontsize=8)
    fig.suptitle("Closed-loop tracking, square dt = 2 s, estimated-state feedback")
    fig.tight_layout()
    fig.savefig(out / "tracking_square_dt2.png", dpi=100)
    plt.close(fig)
    # estimated vs true swing angles (complex, dt = 3 s)
    s = series["complex3/estimated"]
    t, xt, xe = np.array(s["t"]), np.array(s["x_true"]), np.array(s["x_est"])
    fig, axes = plt.subplots(2, 1, figsize=(11, 5), sharex=True)
    for ax, j, name in ((axes[0], 2, "theta_l"), (axes[1], 3, "phi_l")):
        ax.plot(t, xt[:, j], "k", lw=1, label="true")
        ax.plot(t, xe[:, j - 2], "C3", lw=0.9, label="estimated")
        ax.set_ylabel(f"{name} [rad]")
        ax.legend(fontsize=8)
    axes[1].set_xlabel("t [s]")
    fig.suptitle("Payload angles, estimated vs true (complex trajectory, dt = 3 s)")
    fig.tight_layout()
    fig.savefig(out / "swing_estimation_complex_dt3.png", dpi=100)
    plt.close(fig)
    # Fig. 4-like: the Gaussian weighting over a planning horizon
    wp = wpmod.builtin("square", 2.0)
    tt = cfg.planner.sampling_time * np.arange(cfg.planner.horizon + 1)
    from ..references.planner import stage_weights
    w, _ = stage_weights(tt, wp[wp[:, 0] <= tt[-1]], cfg.planner.sigma)
    fig, ax = plt.subplots(figsize=(10, 3))
    ax.plot(tt, w, "C0")
    for tk in wp[wp[:, 0] <= tt[-1], 0]:
        ax.axvline(tk, color="k", lw=0.5, ls=":")
    ax.set_xlabel("t_i [s]")
    ax.set_ylabel("w_i")
    ax.set_title(f"Gaussian time weighting, sigma = {cfg.planner.sigma:g} s (square, dt = 2 s; dotted: waypoint times)")
    fig.tight_layout()
    fig.savefig(out / "weighting.png", dpi=100)
    plt.close(fig)


PLANT_TEXT = {
    "rigid": "the nonlinear model of the generator (RK4, 1 kHz; no mismatch)",
    "mujoco": ("MuJoCo: free-flying UAV, 10-link ball-jointed cable (0.05 kg), payload sphere, PX4-like attitude/rate "
               "cascade with motor lag and limits (codegen/sim/mujoco_plant.py)"),
}


def report(results: dict, cfg, wall: float, jobs: int, plant: str = "rigid", fig_prefix: str = "",
           precision: str = "double", total: int | None = None) -> str:
    total = len(results) if total is None else total
    L = [f"# Evaluation on the {plant} plant (config `{cfg.name}`, {precision} build)", "",
         f"{len(results)} closed-loop runs of the {precision} build on this plant ({total} runs in the whole evaluation, "
         f"{wall:.0f} s on {jobs} processes). Plant: "
         f"{PLANT_TEXT[plant]}; sensors at 100 Hz (RTK 7 mm / 14 mm, attitude 3 mrad). "
         f"RMSE: {next(iter(results.values()))['rmse_sampling']}. The paper's figures (Gazebo, 10-link cable) "
         "are the anchors in parentheses.", "",
         f"## Table I: square trajectory (l = {cfg.model.cable_length:g} m, m_l = {cfg.model.payload_mass:g} kg)", "",
         "| dt [s] | RMSE(x_OL) [m] | RMSE(x_exec) gt / est [m] | Delta_gt [%] | Delta [%] | est - gt [pp] |",
         "|---|---|---|---|---|---|"]
    for dt in (1.5, 2.0, 2.5):
        e, g = results[f"square/{dt:g}/estimated"], results[f"square/{dt:g}/ground-truth"]
        p = PAPER["square"][dt]
        L.append(f"| {dt:g} | {e['rmse_ol']:.3f} ({p[0]}) | {g['rmse_exec']:.3f} / {e['rmse_exec']:.3f} | "
                 f"{g['delta_rmse_pct']:+.2f} ({p[1]}) | {e['delta_rmse_pct']:+.2f} ({p[2]}) | "
                 f"{e['delta_rmse_pct'] - g['delta_rmse_pct']:+.2f} |")
    L += ["", "## Table II: estimation RMSE, square trajectory", "",
          "| dt [s] | theta_l [rad] | phi_l [rad] | dtheta_l [rad/s] | dphi_l [rad/s] |", "|---|---|---|---|---|"]
    for dt in (1.5, 2.0, 2.5):
        e = results[f"square/{dt:g}/estimated"]["est_rmse"]
        p = PAPER["square_est"][dt]
        L.append(f"| {dt:g} | {e['theta_l']:.3f} ({p[0]}) | {e['phi_l']:.3f} ({p[1]}) | {e['dtheta_l']:.3f} ({p[2]}) | "
                 f"{e['dphi_l']:.3f} ({p[3]}) |")
    L += ["", "## Table III: estimation RMSE of the payload angles [rad], complex trajectory dt = 2 s", "",
          "RMS over theta_l and phi_l.", "", "| | l = 1 m | l = 2 m | l = 3 m |", "|---|---|---|---|"]
    for m in (0.5, 1.0, 1.5):
        row = []
        for length in (1.0, 2.0, 3.0):
            e = results[f"sweep/{m:g}/{length:g}/estimated"]["est_rmse"]
            row.append(f"{np.sqrt((e['theta_l'] ** 2 + e['phi_l'] ** 2) / 2):.3f} ({PAPER['sweep_est'][(m, int(length))]})")
        L.append(f"| m_l = {m:g} kg | " + " | ".join(row) + " |")
    L += ["", "## Table IV: Delta_RMSE [%] (estimated / ground-truth feedback), complex trajectory dt = 2 s", "",
          "| | l = 1 m | l = 2 m | l = 3 m |", "|---|---|---|---|"]
    for m in (0.5, 1.0, 1.5):
        row = []
        for length in (1.0, 2.0, 3.0):
            e, g = results[f"sweep/{m:g}/{length:g}/estimated"], results[f"sweep/{m:g}/{length:g}/ground-truth"]
            row.append(f"{e['delta_rmse_pct']:+.2f} / {g['delta_rmse_pct']:+.2f} ({PAPER['sweep_delta'][(m, int(length))]})")
        L.append(f"| m_l = {m:g} kg | " + " | ".join(row) + " |")
    e, g = results["complex3/estimated"], results["complex3/ground-truth"]
    est = np.sqrt((e["est_rmse"]["theta_l"] ** 2 + e["est_rmse"]["phi_l"] ** 2) / 2)
    L += ["", "## Complex trajectory, dt = 3 s (the paper's field-trial trajectory idea)", "",
          "| | Delta_RMSE [%] | tracking RMSE [m] | estimation RMSE [rad] |", "|---|---|---|---|",
          f"| this plant, estimated | {e['delta_rmse_pct']:+.2f} | {e['rmse_exec']:.3f} | {est:.3f} |",
          f"| this plant, ground truth | {g['delta_rmse_pct']:+.2f} | {g['rmse_exec']:.3f} | |",
          "| paper, simulation | 1.36 | 1.563 | 0.134 |", "",
          ""]
    if any(k.startswith("fault/") for k in results):
        base = results["square/2/estimated"]
        L += ["## Faults (square, dt = 2 s, estimated-state feedback; see codegen/sim/faults.py)", "",
              "| fault | tracking RMSE [m] | Delta_RMSE [%] | est. RMSE theta_l / phi_l [rad] | finite | MPC statuses "
              "| gated position / attitude (forced) |",
              "|---|---|---|---|---|---|---|"]

        def gate(r):
            k = r["solvers"]["kf"]
            return f"{k['n_gated'][0]} / {k['n_gated'][1]} ({k['n_forced'][0]} / {k['n_forced'][1]})"

        for f, r in [("none", base)] + [(f, results[f"fault/{f}"]) for f in FAULT_NAMES]:
            L.append(f"| {f} | {r['rmse_exec']:.3f} | {r['delta_rmse_pct']:+.2f} | {r['est_rmse']['theta_l']:.3f} / "
                     f"{r['est_rmse']['phi_l']:.3f} | {r['finite']} | {r['solvers']['mpc']['status_counts']} | {gate(r)} |")
        L.append("")
    L += ["## Solver statistics (all runs)", ""]
    mpc_it = max(r["solvers"]["mpc"]["iterations"]["max"] for r in results.values())
    pl_it = max(r["solvers"]["planner"]["iterations"]["max"] for r in results.values())
    pl_ms = max(r["solvers"]["planner"]["time_ms"]["max"] for r in results.values())
    st = {}
    for r in results.values():
        for comp in ("kf", "mpc", "planner"):
            for k, v in r["solvers"][comp]["status_counts"].items():
                st.setdefault(comp, {}).setdefault(k, 0)
                st[comp][k] += v
    L += [f"- statuses (code: count): filter {st['kf']}, MPC {st['mpc']}, planner {st['planner']}",
          f"- MPC iterations at most {mpc_it:.0f}; planner iterations at most {pl_it:.0f}, solve at most {pl_ms:.1f} ms",
          f"- every run finite: {all(r['finite'] for r in results.values())}", "",
          f"Figures: `{fig_prefix}ol_plans_square.png`, `{fig_prefix}tracking_square_dt2.png`, "
          f"`{fig_prefix}swing_estimation_complex_dt3.png`, `{fig_prefix}weighting.png`; all numbers in `results.json`.", ""]
    return "\n".join(L)


def evaluate_main(cfg, args) -> int:
    plants = ("rigid", "mujoco") if args.plant == "both" else (args.plant,)
    precisions = ("double", "float") if args.precision == "both" else (args.precision,)
    summary = evaluate(cfg, args.out, jobs=args.jobs, plants=plants, precisions=precisions)
    print((args.out / "report.md").read_text())
    print(f"wrote {args.out}/report.md, results.json and figures ({summary['wall_time_s']:.0f} s)")
    return 0
