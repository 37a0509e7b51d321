"""`verify --gen DIR`: check code that `generate` wrote (any configuration, either precision)
against references built from the configuration in its manifest and the model alone, never from
the generated tables: the filter against the exact discretization, the MPC and the planner against
independent QP solutions, and the closed loop on the committed square and identification
missions, each component's output along the flight against the references fed the same inputs.

DIR is a directory `generate` wrote (its manifest.json beside the C files) or the parent of the
double/ and float/ that `generate --precision both` writes.  One line per check: PASS or FAIL, the
measured error and its bound; exit status 0 when every check passes, 1 when any fails, 2 on an
input error (no manifest, a manifest whose config_hash is not its configuration's, a file it
lists missing), reported as one line.  --junit FILE writes the checks as JUnit XML (testsuite per
precision, testcase per check, failure elements).

Every bound below says why it is that size; the measured values they were set from are those of
the shipped default and of a second configuration (host_tests/test_verify.py)."""
from __future__ import annotations

import dataclasses
import json
import re
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .. import _extras
from ..generator import config as cfgmod
from ..generator.model import derive_from_config
from ..host.handles import KalmanFilter, Mpc, Planner
from ..references import planner as pref
from ..references.kf import exact_hold
from ..references.mpc import MpcReference
from ..references.verify_refs import ReferenceFilter
from ..sim import closedloop as cl
from ..sim import waypoints as wpmod
from ..sim.plant import Plant
from ..sim.sensors import SensorModel

EPS = {"double": float(np.finfo(np.float64).eps), "float": float(np.finfo(np.float32).eps)}

#: filter prediction (predict-only steps from random states over [PRED_DT_MIN, dt_max]) against the
#: exact zero-order hold, relative to the step's change after one rounding of the stored result:
#: measured 9.8e-15 / 6.6e-14 (x / P) in double and 2.1e-8 / 3.6e-6 in float on the default (test_kf:
#: 9e-15 / 4.9e-14, 4.5e-8 / 1.1e-5 with dt down to 1e-6 s); the bounds leave 50-100x for other
#: configurations' conditioning; the largest prediction coefficient changed by 1 % gives 1.6e-2
PREDICTION_BOUND = {"double": (1e-12, 5e-12), "float": (2e-6, 2e-4)}
#: filter predict/update sequence (random dt, commands, measurements, dropped groups) against the
#: reference filter, x relative to max(1, |x|), P relative to its largest entry: test_kf measured
#: 1.7e-13 in double and 1.6e-6 in float; the bounds are those of test_kf (1e-12 / 1e-5) times 10 for
#: other tunings.  Along the flights on the default: 1.5e-14 in double, x 3.7e-7 and P 3.5e-5 in float
#: (P relative to its largest entry).  The error dynamics are contractive but for the disturbance
#: states' variances (a random walk seen only through the dynamics), whose float round-off builds up
#: along a flight and levels off slowly: on the square, the largest error (at P_dd) 1.8e-5 at 5 s,
#: 2.9e-5 at 10 s, 3.5e-5 at 20 s; the float bound stands 2.9x above it
SEQUENCE_BOUND = {"double": 1e-11, "float": 1e-4}
#: MPC solves (cold near hover, and along the flights) against DAQP on the sparse problem,
#: |C - ref| / (1 + |ref|) per channel, and the predicted trajectory per state relative to 1 + its
#: range: measured 3.3e-15 / 4.9e-13 in double and 1.2e-6 / 6.9e-6 in float on the default; the
#: float bounds are test_mpc_reference's (3-7x its worst over 1,000 instances), the double ones the
#: C's primal tolerance 1e-9 (1 + |bound|), the ceiling of a legitimate difference
MPC_BOUND = {"double": {"u": 1e-9, "traj": 5e-9}, "float": {"u": 5e-5, "traj": 1.5e-4}}
#: planner plans against HPIPM per block on the reference's problem (with the plan's own stage
#: weights and references, checked separately: a stage midway between two waypoints may take either
#: in float), over the stages the MPC tracks before the next plan: the payload path [m] and the
#: commands relative to 1 + |u|; in double also the relative suboptimality of the plan's increments
#: (the exact cost of their exact roll-out against the optimum).  The interior point stops at
#: complementarity 1e-13 (cost 1e-13 relative, payload 4.5e-13 m, trajectory 8.6e-8 where a bound is
#: weakly active in test_planner) and HPIPM at residuals 1e-10: double 1e-8 / 1e-6 m / 1e-6 (measured
#: at most 9.9e-14 / 1.4e-12 m / 9.6e-13).  Float plans are float roll-outs of float increments:
#: measured up to 6.6e-5 m and 3e-5 on the default and a second configuration -> 5e-4 m and 3e-4
PLAN_BOUND = {"double": {"cost": 1e-8, "payload": 1e-6, "command": 1e-6}, "float": {"payload": 5e-4, "command": 3e-4}}
#: planner stage weights against exp(-(t_k - t_i)^2 / (2 sigma^2)): double round-off (test_planner
#: 1.1e-16 -> 1e-13); float: the stage times in float are ~1e-7 relative off, and the weight's slope
#: is up to (1 / sigma) e^-1/2 per second: 1e-7 x 15 s / 0.25 s ~ 6e-6 -> 5e-5
WEIGHT_BOUND = {"double": 1e-13, "float": 5e-5}
#: the flight itself: the payload's mean distance from the last waypoint over the last second of
#: the mission (TAIL after it).  The rigid plant is the controller's own model in still air with
#: the sensor model's 7-14 mm noise; 2 s after the square's last 5 m step the payload is still
#: settling (measured 7.5 cm on the default, 1.1 cm after the identification manoeuvre's 1 m
#: steps); a loop that does not track misses by the mission's metres
FINAL_OFFSET_BOUND = 0.25

#: [s] flown after a mission's last waypoint (simulate's TAIL)
TAIL = 2.0
#: MPC steps compared per mission (DAQP on the sparse problem takes ~35 ms a step): every k-th;
#: plans compared per mission (HPIPM on the three blocks at N = 300: ~0.7 s a plan), evenly spaced
MPC_SAMPLES, PLAN_SAMPLES = 30, 6
#: cold MPC solves near hover
MPC_COLD = 10
#: random states of the prediction check and its shortest dt [s] (the filter's interval at 10 kHz;
#: below it the covariance's change is a few ulps of P and the relative error measures rounding);
#: steps of the sequence check
PRED_STATES, PRED_DT_MIN, SEQ_STEPS = 3, 1e-4, 400
#: a plan's stage reference differs from the reference's nearest waypoint beyond float rounding
#: (relative 1e-6: float32 holds 6e-8) only where two waypoints are equally near, to 1e-6 s
#: relative (float stage times)
TIE_POS, TIE_TIME = 1e-6, 1e-6
#: a stage weight below this contributes nothing a solver resolves (its waypoint's choice is free:
#: far from every waypoint the weights underflow, in float from 3.3 s = 13 sigma on)
TIE_WEIGHT = 1e-20
#: the missions flown: the committed square at dt = 2 s and the identification manoeuvre
MISSIONS = (("square", 2.0), ("identify", None))


class VerifyError(Exception):
    """An input error: the message is one line naming the directory or file and the problem."""


@dataclasses.dataclass
class Check:
    name: str
    error: float
    bound: float
    what: str                 # what the error measures
    passed: bool | None = None
    detail: str = ""
    seconds: float = 0.0

    def __post_init__(self):
        if self.passed is None:
            self.passed = bool(np.isfinite(self.error) and self.error <= self.bound)

    def line(self, precision: str) -> str:
        verdict = "PASS" if self.passed else "FAIL"
        extra = f"; {self.detail}" if self.detail else ""
        return (f"{verdict} {precision:6s} {self.name:32s} error {self.error:9.3g}  bound {self.bound:8.3g}  "
                f"({self.what}{extra})")


# ---- the input -------------------------------------------------------------------------------------

@dataclasses.dataclass
class Build:
    path: Path
    manifest: dict
    cfg: cfgmod.Config
    precision: str


def builds(gen: Path) -> list[Build]:
    """The generated directories under --gen: DIR itself when it holds a manifest, else its
    double/ and float/ that do; each checked (VerifyError naming the problem)."""
    gen = Path(gen)
    if not gen.is_dir():
        raise VerifyError(f"--gen {gen}: {'not a directory' if gen.exists() else 'no such directory'}")
    if (gen / "manifest.json").exists():
        return [load_build(gen)]
    subs = [gen / p for p in ("double", "float") if (gen / p / "manifest.json").exists()]
    if not subs:
        raise VerifyError(f"--gen {gen}: no manifest.json there (nor in {gen}/double or {gen}/float): not a "
                          "directory `python -m codegen generate` wrote")
    return [load_build(s) for s in subs]


def load_build(d: Path) -> Build:
    mpath = d / "manifest.json"
    try:
        man = json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VerifyError(f"{mpath}: not a readable JSON manifest ({exc})") from None
    if not isinstance(man, dict):
        raise VerifyError(f"{mpath}: not a manifest (expected a JSON object)")
    for key in ("config", "config_hash", "precision", "files"):
        if key not in man:
            raise VerifyError(f"{mpath}: no '{key}' entry (not a manifest `generate` wrote)")
    try:
        cfg = cfgmod.from_dict(man["config"], name=str(man.get("config_name", "config")))
    except cfgmod.ConfigError as exc:
        raise VerifyError(f"{mpath}: its configuration is invalid: {exc}") from None
    if cfg.digest() != man["config_hash"]:
        raise VerifyError(f"{mpath}: config_hash {str(man['config_hash'])[:12]}... is not its configuration's "
                          f"({cfg.digest()[:12]}...): the manifest was edited")
    if man["precision"] not in ("double", "float"):
        raise VerifyError(f"{mpath}: precision {man['precision']!r} (expected double or float)")
    missing = [f for f in man["files"] if not (d / f).is_file()]
    if missing:
        raise VerifyError(f"{d}: {', '.join(missing)} listed in manifest.json but missing")
    return Build(d, man, cfg, man["precision"])


# ---- the files' provenance -------------------------------------------------------------------------

#: the line `generate` writes at the top of each header: its precision, the generator's stamp and the
#: configuration's hash (the first 16 hex digits of each)
PROVENANCE = re.compile(r"Generated by codegen \S+ \((double|float)\), stamp ([0-9a-f]+), configuration ([0-9a-f]+)")


def check_files(build: Build) -> Check:
    """Each generated file that names its provenance names the manifest's precision, stamp and
    configuration: a file copied from a directory generated for another configuration (or by another
    generator, or in the other precision) says so.  It names what the file claims; the numeric
    checks find a file whose numbers were changed under an unchanged first line."""
    m = build.manifest
    want = (build.precision, str(m.get("stamp", ""))[:16], str(m["config_hash"])[:16])
    bad, n = [], 0
    for name in m["files"]:
        head = (build.path / name).read_text(errors="replace")[:2000]
        got = PROVENANCE.search(head)
        if got is None:
            continue
        n += 1
        if got.groups() != want:
            what = [f"{k} {g}" for k, g, w in zip(("precision", "stamp", "configuration"), got.groups(), want) if g != w]
            bad.append(f"{name} says {', '.join(what)}")
    if n == 0:          # generate writes it into every header of a configuration's: none is no check at all
        bad.append("no file names its provenance (generate writes it into sp_kf.h, sp_mpc_tables.h, ...)")
    return Check("files", float(len(bad)), 0.0, f"files of {n} naming their provenance whose precision, generator "
                 f"stamp or configuration is not the manifest's ({want[0]}, {want[1]}, {want[2]})",
                 detail="; ".join(bad))


# ---- the filter ------------------------------------------------------------------------------------

def _set_state(kf: KalmanFilter, x, P):
    n = kf.nx
    kf.ffi.memmove(kf.state.x, np.ascontiguousarray(x, dtype=kf.dtype).tobytes(), n * kf.dtype().itemsize)
    kf.ffi.memmove(kf.state.P, np.ascontiguousarray(P, dtype=kf.dtype).tobytes(), n * n * kf.dtype().itemsize)


def check_prediction(kf: KalmanFilter, ref: ReferenceFilter, prec: str) -> list[Check]:
    """Predict-only steps from random states and covariances over dt in (0, dt_max] against the
    exact hold of the reference's A, B, Qc (test_kf's prediction_errors, for either design)."""
    rng = np.random.default_rng(4)
    n = ref.A.shape[0]
    scale = np.array([1, 1, 1, .1, .1, 1, 1, 1, .3, .3, .1, .1, 5.0] + [1.0] * (n - 13))
    dt_max = ref.cfg.estimator.dt_max
    dts = np.concatenate([np.geomspace(PRED_DT_MIN, dt_max, 9), rng.uniform(PRED_DT_MIN, dt_max, 6)])
    dts = dts[(dts > 0) & (dts <= dt_max)]
    u_r = EPS[prec] / 2
    wx = wp = 0.0
    for _ in range(PRED_STATES):
        L = rng.normal(size=(n, n)) * np.sqrt(np.diag(ref.P0))[:, None]
        P = L @ L.T / n + ref.P0
        x = ref.xh + rng.normal(size=n) * scale
        u = ref.uh + rng.normal(size=3) * np.array([0.05, 0.05, 2.0])
        for dt in dts:
            _set_state(kf, x, P)
            x0, P0 = kf.x, kf.P
            u0 = np.array(u, dtype=kf.dtype).astype(float)
            h = float(kf.dtype(dt))
            if h > dt_max:
                h = dt_max
            st = kf.step(h, u0, None, 0)
            if st != kf.lib.SP_KF_OK:
                return [Check("filter.prediction", np.inf, PREDICTION_BOUND[prec][0], "x- against the exact hold",
                              detail=f"status {kf.status_names.get(st, st)} at dt {h:g} s")]
            D, Bd, Qd = exact_hold(ref.A, ref.B, ref.Qc, h)
            change = D @ (x0 - ref.xh) + Bd @ (u0 - ref.uh)
            dP = D @ P0 + P0 @ D.T + D @ P0 @ D.T + Qd
            rx = np.maximum(0.0, np.abs((kf.x - x0) - change) - u_r * np.abs(kf.x))
            rp = np.maximum(0.0, np.abs((kf.P - P0) - dP) - u_r * np.abs(kf.P))
            wx = max(wx, rx.max() / (np.abs(D @ (x0 - ref.xh)).max() + np.abs(Bd @ (u0 - ref.uh)).max()))
            wp = max(wp, rp.max() / np.abs(dP).max())
    bx, bp = PREDICTION_BOUND[prec]
    what = f"{PRED_STATES} random states x {len(dts)} dt in [{PRED_DT_MIN:g}, {dt_max:g}] s"
    return [Check("filter.prediction.x", wx, bx, f"x- against the exact hold, relative to the step's change; {what}"),
            Check("filter.prediction.P", wp, bp,
                  f"P- against the exact hold (Van Loan), relative to its change; {what}")]


def replay_filter(ref: ReferenceFilter, steps) -> tuple[float, float, str]:
    """Feed the reference the C filter's inputs, steps [(dt, u, y, mask, x_C, P_C)], and compare
    after each: the largest differences of x and P (as SEQUENCE_BOUND measures them) and why the
    reference refused a step, if it did."""
    ex = ep = 0.0
    for k, (dt, u, y, mask, xc, Pc) in enumerate(steps):
        if ref.step(dt, u, y, mask) != "OK":
            return np.inf, np.inf, f"the reference refused step {k} (dt {dt:g} s)"
        ex = max(ex, np.abs(xc - ref.x).max() / max(1.0, np.abs(ref.x).max()))
        ep = max(ep, np.abs(Pc - ref.P).max() / np.abs(ref.P).max())
    return ex, ep, ""


def check_sequence(kf: KalmanFilter, ref: ReferenceFilter, prec: str) -> list[Check]:
    from ..references.kf import random_sequence
    kf.reset()
    ref.reset()
    dts, us, ys, masks = random_sequence(ref.cfg, SEQ_STEPS, seed=1, dt_range=(1e-3, ref.cfg.estimator.dt_max),
                                         gap_fraction=0.02)
    steps = []
    for k in range(SEQ_STEPS):
        st = kf.step(dts[k], us[k], ys[k], int(masks[k]))
        if st != kf.lib.SP_KF_OK:
            return [Check("filter.sequence", np.inf, SEQUENCE_BOUND[prec], "x, P against the reference filter",
                          detail=f"step {k}: status {kf.status_names.get(st, st)}")]
        steps.append((dts[k], us[k], ys[k], int(masks[k]), kf.x, kf.P))
    ex, ep, why = replay_filter(ref, steps)
    counters = [list(kf.state.n_used), list(kf.state.n_gated), list(kf.state.n_forced), int(kf.state.n_split)]
    same = counters == [ref.n_used, ref.n_gated, ref.n_forced, ref.n_split]
    detail = why or ("" if same else f"gate/split counters differ: C {counters}, reference "
                                      f"{[ref.n_used, ref.n_gated, ref.n_forced, ref.n_split]}")
    what = f"{SEQ_STEPS} steps: dt in [1 ms, dt_max] and 2 % gaps, commands, measurements, dropped groups"
    return [Check("filter.sequence.x", ex, SEQUENCE_BOUND[prec], f"x relative to max(1, |x|); {what}",
                  passed=ex <= SEQUENCE_BOUND[prec] and same, detail=detail),
            Check("filter.sequence.P", ep, SEQUENCE_BOUND[prec], "P relative to its largest entry")]


# ---- the MPC and the planner on their own -----------------------------------------------------------

def check_mpc(mpc: Mpc, ref: MpcReference, prec: str) -> list[Check]:
    """Cold solves from random states near hover (positions 0.2 m, angles 0.02 rad, velocities
    0.2 m/s, thrust 0.5 N, disturbance 0.2 N off) with the payload's reference 0.5 m away: small
    enough for the work cap of a cold start, every status OPTIMAL, against DAQP on the sparse problem."""
    rng = np.random.default_rng(7)
    scale = np.array([.2, .2, .2, .02, .02, .2, .2, .2, .02, .02, .02, .02, .5] + [.2] * ref.nd)
    eu = et = 0.0
    bad = []
    for k in range(MPC_COLD):
        x = np.concatenate([ref.x_hover, np.zeros(ref.nd)]) + rng.normal(size=13 + ref.nd) * scale
        target = np.r_[0.0, 0.0, -ref.cfg.model.cable_length] + rng.normal(size=3) * 0.5 / np.sqrt(3)
        r = np.tile(np.r_[target, ref.u_hover], (ref.N, 1))
        mpc.reset()
        u_cmd, traj, st, _ = mpc.step(x, ref.u_hover, r)
        if st != mpc.lib.SP_MPC_OPTIMAL:
            bad.append(f"instance {k}: status {mpc.status_names.get(st, st)}")
            continue
        sol = ref.solve(x, ref.u_hover, r)
        eu = max(eu, float(np.max(np.abs(u_cmd - sol.u_cmd) / (1.0 + np.abs(sol.u_cmd)))))
        et = max(et, float(np.max(np.abs(traj - sol.traj).max(axis=0) / (1.0 + np.abs(sol.traj).max(axis=0)))))
    b = MPC_BOUND[prec]
    return [Check("mpc.cold.command", eu if not bad else np.inf, b["u"], f"|u_C - u_ref| / (1 + |u_ref|), {MPC_COLD} "
                  "cold solves near hover against DAQP on the sparse problem", detail="; ".join(bad[:2])),
            Check("mpc.cold.trajectory", et if not bad else np.inf, b["traj"], "predicted [x; u], per state relative "
                  "to 1 + its range over the horizon")]


def compare_plan(cfg, xi0, sel, traj, du, pay, w, ref_c) -> dict:
    """One plan of the C (its start xi0, the waypoints it was handed, its outputs) against HPIPM
    per block on the reference's problem with the plan's own stage weights and references: the
    weights' error, the relative suboptimality of its increments (exactly rolled out), and over
    the stages the MPC tracks before the next plan replaces it (TRACKED) the payload path's error
    [m] and the commands' relative error; and why the plan's references are wrong, if they are."""
    nd = xi0.size - 16
    xi16 = np.concatenate([xi0[:13], xi0[13 + nd:]])
    qp = pref.build(cfg, xi16, sel, d=xi0[13:13 + nd] if nd else None)
    out = {"weights": float(np.abs(w - qp.w).max()), "why": ""}
    own_r = qp.r.copy()
    own_r[:, 0:3] = ref_c
    # a weighted stage tracking another waypoint than the reference's nearest must be a tie:
    # midway between two waypoints (to the float times' resolution); else the C picked a wrong one
    other = np.flatnonzero(np.any(np.abs(ref_c - qp.r[:, 0:3]) > TIE_POS * (1.0 + np.abs(qp.r[:, 0:3])), axis=1)
                           & (qp.w > TIE_WEIGHT))
    for i in other:
        dist = np.sort(np.abs(sel[:, 0] - qp.times[i]))
        if dist.size < 2 or dist[1] - dist[0] > TIE_TIME * (1.0 + qp.times[i]):
            out["why"] = (f"stage {i} tracks {np.round(ref_c[i], 6).tolist()}, its nearest waypoint is "
                          f"{qp.r[i, 0:3].tolist()}")
            break
    own = dataclasses.replace(qp, w=np.asarray(w, dtype=float), r=own_r)
    xr, _, info = pref.solve_hpipm_blocks(own)
    if not info["success"]:
        out["why"] = out["why"] or f"HPIPM failed (status {info['status']})"
        return {**out, "cost": np.inf, "payload": np.inf, "command": np.inf}
    if pref.max_velocity_violation(own, xr) >= -1e-9:
        out["why"] = out["why"] or ("a velocity bound is active at HPIPM's optimum, which holds it hard (the C's is "
                                    "soft): no reference for this plan")
    J = pref.objective(own, pref.rollout(own, du), du)      # the C's increments, exactly rolled out
    out["cost"] = abs(J - info["objective"]) / max(info["objective"], np.finfo(float).tiny)
    n = min(qp.N, int(np.ceil((1.0 / cfg.planner.rate + cfg.planner.t_plan + cfg.mpc.horizon * cfg.mpc.sampling_time)
                              / cfg.planner.sampling_time))) + 1
    pay_ref = xr @ own.Cy[0:3].T + own.cy[0:3]
    out["payload"] = float(np.abs(pay[:n] - pay_ref[:n]).max())
    u_c, u_r = traj[:n, -3:], xr[:n, 13:16]
    out["command"] = float(np.max(np.abs(u_c - u_r) / (1.0 + np.abs(u_r))))
    return out


def plan_checks(prefix: str, prec: str, results, what: str) -> list[Check]:
    """The planner checks over compare_plan's results: the payload path and the commands the MPC
    tracks, the stage weights, and in double the suboptimality of the increments (in float the
    increments are float numbers, whose suboptimality is second order in their rounding and relative
    to a cost near zero when a plan holds a waypoint: the path and the commands measure the plan)."""
    worst = {k: max((r[k] for r in results), default=np.inf) for k in ("cost", "payload", "command", "weights")}
    why = "; ".join(r["why"] for r in results if r["why"])[:300]
    b = PLAN_BOUND[prec]
    out = [Check(f"{prefix}.payload", worst["payload"], b["payload"], f"planned payload path [m] against HPIPM's per "
                 f"block over the stages the MPC tracks; {what}", passed=worst["payload"] <= b["payload"] and not why,
                 detail=why),
           Check(f"{prefix}.command", worst["command"], b["command"],
                 "planned commands, |u_C - u_ref| / (1 + |u_ref|)"),
           Check(f"{prefix}.weights", worst["weights"], WEIGHT_BOUND[prec],
                 "stage weights against exp(-(t_k - t_i)^2 / (2 sigma^2))")]
    if "cost" in b:
        out.append(Check(f"{prefix}.cost", worst["cost"], b["cost"], "exact cost of the plan's increments relative "
                         "to the optimum"))
    return out


def check_planner(pl: Planner, cfg, prec: str) -> list[Check]:
    """One cold plan from hover through the square's first five waypoints (2 s apart)."""
    xi0 = np.concatenate(pref.hover_point(cfg))
    nd = pl.nd
    xi0 = np.concatenate([xi0[:13], np.zeros(nd), xi0[13:]])
    z = -cfg.model.cable_length
    sel = np.array([[1.0, 0.0, 0.0, z], [3.0, 5.0, 0.0, z], [5.0, 5.0, 5.0, z], [7.0, 0.0, 5.0, z], [9.0, 0.0, 0.0, z]])
    st, _ = pl.solve(xi0, sel)
    if st != pl.lib.SP_PLAN_OPTIMAL:
        return [Check("planner.cold.payload", np.inf, PLAN_BOUND[prec]["payload"], "a cold plan from hover",
                      detail=f"status {pl.status_names.get(st, st)}")]
    r = compare_plan(cfg, xi0, sel, pl.traj, pl.du, pl.payload, pl.weight, pl.ref)
    return plan_checks("planner.cold", prec, [r], "a cold plan from hover through five waypoints 5 m, 2 s apart")


# ---- the closed loop -------------------------------------------------------------------------------

@dataclasses.dataclass
class Flight:
    steps: list            # (dt, u, y, mask, x_C, P_C) per loop step
    mpc: list              # (x_fb, u_last, ref, u_cmd, traj, status) per loop step
    plans: list            # (xi0, waypoints handed, status, traj, du, payload, weight, ref) per planner solve
    payload: np.ndarray    # (steps, 3) the plant's payload position
    t: np.ndarray
    statuses: dict         # kf, mpc: the set of statuses seen


def fly(build: Build, wp: np.ndarray, duration: float, seed: int = 0, progress=None) -> Flight:
    """The mission on the reference plant (the configuration's nonlinear model, RK4 at 1 kHz) with
    the code in build.path: filter, MPC and planner as closedloop.fly flies them (nominal loop
    interval, no latency, estimated feedback, a plan every planning period from the MPC's
    prediction at t + t_plan), recording every component's inputs and outputs."""
    cfg = build.cfg
    kf, mpc, pl = KalmanFilter(build.path), Mpc(build.path), Planner(build.path)
    model = derive_from_config(cfg)
    plant = Plant(model)
    sensors = SensorModel(seed=seed)
    dt = 1.0 / cfg.mpc.rate
    N, ts = cfg.mpc.horizon, cfg.mpc.sampling_time
    nd = kf.nx - 13
    u_sent = np.array(model.u_hover, dtype=float).ravel()
    wp_all = cl.with_hold(wp, duration + cfg.planner.horizon * cfg.planner.sampling_time + 2.0)
    horizon = cfg.planner.horizon * cfg.planner.sampling_time
    period, t_plan = 1.0 / cfg.planner.rate, cfg.planner.t_plan
    rec = Flight([], [], [], None, None, {"kf": set(), "mpc": set()})
    payload, times = [], []

    def u_target(d):
        return mpc.command_target(d)[0] if nd else np.array(model.u_hover, dtype=float).ravel()

    def make_plan(xi0, t_start):
        sel = cl._select_waypoints(wp_all, t_start, horizon, cfg.planner.max_waypoints)
        st, _ = pl.solve(xi0, sel)
        rec.plans.append((xi0.copy(), sel.copy(), int(st), pl.traj, pl.du, pl.payload, pl.weight, pl.ref))
        if st not in (0, 1):
            return None
        inside = np.flatnonzero(sel[:, 0] <= horizon)
        hold_t, hold = np.inf, None
        if inside.size:
            hold_t = t_start + float(sel[inside[-1], 0])
            hold = np.r_[sel[inside[-1], 1:4], u_target(xi0[13:13 + nd])]
        return cl.Plan(t_start, cfg.planner.sampling_time, pl.payload.copy(), pl.traj[:, pl.nx:pl.nx + 3].copy(),
                       hold_t, hold)

    plan = make_plan(np.concatenate([plant.x, kf.x[13:], u_sent]), 0.0)
    pending, next_plan_t = None, period
    t = 0.0
    stage_offsets = ts * np.arange(1, N + 1)
    while t < duration - 1e-9:          # the time summed step by step, as closedloop.fly sums it: a
        plant.step(u_sent, t + dt - t)  # stage midway between two waypoints takes the same one
        t += dt
        y, mask = sensors.measure(plant.x, t)
        u_prev = u_sent.copy()
        rec.statuses["kf"].add(int(kf.step(dt, u_prev, y, mask)))
        rec.steps.append((dt, u_prev, y, int(mask), kf.x, kf.P))
        x_fb = kf.x
        if pending is not None and t >= pending.t_start - 1e-9:
            plan, pending = pending, None
        times_k = t + stage_offsets
        ref = (plan.reference(times_k) if plan is not None
               else np.tile(np.r_[plant.payload_position(), u_target(x_fb[13:])], (N, 1)))
        u_cmd, traj, st, _ = mpc.step(x_fb, u_prev, ref)
        rec.statuses["mpc"].add(int(st))
        rec.mpc.append((x_fb, u_prev, ref, u_cmd.copy(), traj.copy(), int(st)))
        if t >= next_plan_t - 1e-9:
            s = t_plan / ts
            i0 = min(int(np.floor(s)), N - 1)
            xi = traj[i0] + (s - i0) * (traj[i0 + 1] - traj[i0])
            new = make_plan(np.concatenate([xi[:13], x_fb[13:], xi[13:]]), t + t_plan)
            if new is not None:
                pending = new
            next_plan_t += period
        u_sent = u_cmd.copy()
        payload.append(plant.payload_position())
        times.append(t)
        if progress is not None:
            progress.update(1)
    rec.payload, rec.t = np.array(payload), np.array(times)
    return rec


def check_flight(build: Build, name: str, wp: np.ndarray, refs: dict, progress=None) -> list[Check]:
    prec, cfg = build.precision, build.cfg
    duration = float(wp[-1, 0]) + TAIL
    f = fly(build, wp, duration, progress=progress)
    out = []
    # the flight: every status OK, the payload at the last waypoint at the end
    last = f.t >= duration - 1.0
    offset = float(np.linalg.norm(f.payload[last] - wp[-1, 1:4], axis=1).mean())
    bad = []
    if f.statuses["kf"] != {0}:
        bad.append(f"filter statuses {sorted(f.statuses['kf'])}")
    if f.statuses["mpc"] != {0}:
        bad.append(f"MPC statuses {sorted(f.statuses['mpc'])}")
    pst = sorted({p[2] for p in f.plans})
    if not set(pst) <= {0}:
        bad.append(f"planner statuses {pst}")
    out.append(Check(f"loop.{name}.flight", offset if np.isfinite(offset) else np.inf, FINAL_OFFSET_BOUND,
                     f"payload's mean distance [m] from the last waypoint over the last 1 s of {duration:g} s on the "
                     "rigid plant", passed=not bad and offset <= FINAL_OFFSET_BOUND, detail=", ".join(bad)))
    # the filter along the flight
    rf = refs["kf"]
    rf.reset()
    ex, ep, why = replay_filter(rf, f.steps)
    out.append(Check(f"loop.{name}.filter.x", ex, SEQUENCE_BOUND[prec], f"x of {len(f.steps)} steps, relative to "
                     "max(1, |x|), against the reference filter fed the flight's dt, commands, measurements",
                     detail=why))
    out.append(Check(f"loop.{name}.filter.P", ep, SEQUENCE_BOUND[prec], "P relative to its largest entry"))
    # the MPC: every k-th step against DAQP
    rm: MpcReference = refs["mpc"]
    every = max(1, len(f.mpc) // MPC_SAMPLES)
    eu = et = 0.0
    for x_fb, u_last, ref, u_cmd, traj, st in f.mpc[::every]:
        sol = rm.solve(x_fb, u_last, ref)
        eu = max(eu, float(np.max(np.abs(u_cmd - sol.u_cmd) / (1.0 + np.abs(sol.u_cmd)))))
        et = max(et, float(np.max(np.abs(traj - sol.traj).max(axis=0) / (1.0 + np.abs(sol.traj).max(axis=0)))))
        if progress is not None:
            progress.update(1)
    b = MPC_BOUND[prec]
    n = len(f.mpc[::every])
    out.append(Check(f"loop.{name}.mpc.command", eu, b["u"], f"|u_C - u_ref| / (1 + |u_ref|) at {n} of the flight's "
                     "steps, DAQP on the sparse problem"))
    out.append(Check(f"loop.{name}.mpc.trajectory", et, b["traj"], "predicted [x; u], per state relative to 1 + its "
                     "range over the horizon"))
    # the planner: plans along the flight against HPIPM per block on the reference problem
    solved = [p for p in f.plans if p[2] == 0]
    picked = solved[::max(1, -(-len(solved) // PLAN_SAMPLES))]
    results = []
    for xi0, sel, st, traj, du, pay, w, ref_c in picked:
        results.append(compare_plan(cfg, xi0, sel, traj, du, pay, w, ref_c))
        if progress is not None:
            progress.update(1)
    out += plan_checks(f"loop.{name}.planner", prec, results, f"{len(picked)} of the flight's {len(f.plans)} plans")
    return out


# ---- all checks of one build -----------------------------------------------------------------------

def missions() -> list[tuple[str, np.ndarray | None, str]]:
    """(name, waypoints or None, why not) of MISSIONS: a mission not committed in this
    installation is named with why (never skipped silently)."""
    have = wpmod.committed()
    out = []
    for name, dt in MISSIONS:
        if name not in have:
            out.append((name, None, f"codegen/trajectories/{name}.csv is not in this installation"))
            continue
        label = name if dt is None else f"{name}_dt{dt:g}"
        out.append((label, wpmod.builtin(name, dt if have[name] else None), ""))
    return out


def _component(build: Build, cls, name: str):
    """The handle, or (None, a one-line reason) when the C does not build or load."""
    try:
        return cls(build.path), ""
    except Exception as exc:            # a compile error, a header another configuration wrote
        text = " ".join(str(exc).split())
        err = next((ln for ln in str(exc).splitlines() if "error" in ln), text)
        return None, f"{name} does not build or load: {' '.join(err.split())[:300]}"


def _run_group(name: str, run, desc: str, size: int, progress_factory) -> list[Check]:
    """The checks run(bar) returns, each given its share of the time taken; `run` a string: the
    group cannot run (a failed check with that reason); an exception (a flight that diverged into
    the model's singularity, a reference that cannot be built for these values) is a failed check
    naming it."""
    if isinstance(run, str):
        return [Check(name, np.inf, 0.0, "not run", passed=False, detail=run)]
    t0 = time.perf_counter()
    bar = progress_factory(desc, size) if progress_factory and size else None
    try:
        new = run(bar)
    except Exception as exc:             # reported as the group's failure, the other groups still run
        text = " ".join(str(exc).split())[:300]
        new = [Check(name, np.inf, 0.0, "raised", passed=False, detail=f"{type(exc).__name__}: {text}")]
    finally:
        if bar is not None:
            bar.close()
    for c in new:
        c.seconds = (time.perf_counter() - t0) / len(new)
    return new


def verify_build(build: Build, progress_factory=None) -> list[Check]:
    checks: list[Check] = [check_files(build)]
    prec = build.precision
    t0 = time.perf_counter()
    kf, why = _component(build, KalmanFilter, "sp_kf")
    handles = {"kf": kf}
    for key, cls, nm in (("mpc", Mpc, "sp_mpc"), ("planner", Planner, "sp_plan")):
        handles[key], w = _component(build, cls, nm)
        why = why or w
    real = {k: h.real for k, h in handles.items() if h is not None}
    if why or set(real.values()) != {prec}:
        checks.append(Check("build", np.inf, 0.0, "the C files build with the strict flags in the manifest's "
                            "precision", passed=False, detail=why or f"built {real}, manifest says {prec}"))
        return checks
    checks.append(Check("build", 0.0, 0.0, f"sp_kf, sp_mpc, sp_plan build with the strict flags as {prec}",
                        seconds=time.perf_counter() - t0))
    try:
        refs = {"kf": ReferenceFilter(build.cfg), "mpc": MpcReference(build.cfg)}
    except Exception as exc:             # the configuration's values out of the references' range
        return checks + [Check("references", np.inf, 0.0, "the references of the manifest's configuration",
                               passed=False, detail=f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}")]
    n_state = refs["kf"].A.shape[0]
    if kf.nx != n_state:
        checks.append(Check("filter.state", abs(kf.nx - n_state), 0.0, "the filter's state size against the "
                            f"configuration's design ({n_state})", passed=False))
        return checks
    groups = [("filter", lambda bar: check_prediction(kf, refs["kf"], prec) + check_sequence(kf, refs["kf"], prec)),
              ("mpc.cold", lambda bar: check_mpc(handles["mpc"], refs["mpc"], prec)),
              ("planner.cold", lambda bar: check_planner(handles["planner"], build.cfg, prec))]
    for name, wp, why in missions():
        if wp is None:
            groups.append((f"loop.{name}", why))
        else:
            groups.append((f"loop.{name}", lambda bar, name=name, wp=wp: check_flight(build, name, wp, refs, bar),
                           int(round((wp[-1, 0] + TAIL) * build.cfg.mpc.rate)) + MPC_SAMPLES + PLAN_SAMPLES + 2))
    for name, run, *size in groups:
        checks += _run_group(name, run, f"{prec} {name}", size[0] if size else 0, progress_factory)
    return checks


def junit(results: list[tuple[Build, list[Check]]], path: Path) -> None:
    """The checks as JUnit XML: <testsuites> with one <testsuite> per build, one <testcase> per
    check (classname verify.<precision>), a <failure> with the line for each failed one."""
    root = ET.Element("testsuites", name="codegen verify")
    for b, checks in results:
        fails = [c for c in checks if not c.passed]
        s = ET.SubElement(root, "testsuite", name=f"verify {b.path}", tests=str(len(checks)), failures=str(len(fails)),
                          errors="0", skipped="0", time=f"{sum(c.seconds for c in checks):.3f}")
        props = ET.SubElement(s, "properties")
        for k in ("config_name", "config_hash", "precision", "stamp"):
            ET.SubElement(props, "property", name=k, value=str(b.manifest.get(k, "")))
        for c in checks:
            tc = ET.SubElement(s, "testcase", classname=f"verify.{b.precision}", name=c.name, time=f"{c.seconds:.3f}")
            if not c.passed:
                f = ET.SubElement(tc, "failure", message=f"error {c.error:.3g} > bound {c.bound:.3g}"
                                  + (f": {c.detail}" if c.detail else ""), type="VerifyFailure")
                f.text = c.line(b.precision)
            else:
                ET.SubElement(tc, "system-out").text = c.line(b.precision)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tree = ET.ElementTree(root)
    ET.indent(tree)
    tree.write(path, encoding="utf-8", xml_declaration=True)


def main(gen: Path, junit_path: Path | None = None, progress: bool = True) -> int:
    try:
        found = builds(gen)
    except VerifyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    factory = None
    if progress and not _extras.missing("tqdm"):
        from tqdm import tqdm
        # on stderr, and only on a terminal (disable=None)
        factory = lambda desc, total: tqdm(total=total, desc=desc, file=sys.stderr, leave=False,  # noqa: E731
                                           disable=None)
    results = []
    t0 = time.perf_counter()
    for b in found:
        print(f"verify {b.path}: config {b.manifest.get('config_name', '?')} {b.manifest['config_hash'][:12]}, "
              f"{b.precision}, generator stamp {str(b.manifest.get('stamp', '?'))[:12]}", flush=True)
        checks = verify_build(b, factory)
        for c in checks:
            print(c.line(b.precision), flush=True)
        results.append((b, checks))
    n = sum(len(c) for _, c in results)
    failed = [(b, c) for b, cs in results for c in cs if not c.passed]
    print(f"{n - len(failed)} of {n} checks passed in {time.perf_counter() - t0:.0f} s"
          + (": FAILED " + ", ".join(f"{b.precision} {c.name}" for b, c in failed) if failed else ""))
    if junit_path is not None:
        junit(results, Path(junit_path))
    return 1 if failed else 0
