"""Recorded inputs (a closed-loop mission, a stress sequence, adversarial MPC states, the planner at
its cap) replayed through the emulated target and the host build, compared value by value."""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .build import TargetError, build, build_info
from .emulator import TargetComponents


def _as_array(ffi, cdata, dtype) -> np.ndarray:
    return np.frombuffer(ffi.buffer(cdata), dtype=dtype).astype(np.float64)


class Diff:
    """Largest differences between target and host results over a sequence of calls: absolute,
    normwise relative (per output array: max |target - host| / max |host|), how many values
    differ at all, and mismatches of statuses and iteration counts."""

    def __init__(self):
        self.max_abs = 0.0
        self.max_rel = 0.0
        self.values = 0
        self.differing = 0
        self.int_mismatches = 0
        self.status_mismatches = 0

    def add(self, target: np.ndarray, host: np.ndarray):
        t, h = np.asarray(target, dtype=np.float64).ravel(), np.asarray(host, dtype=np.float64).ravel()
        self.values += t.size
        self.differing += int(np.count_nonzero(t != h))
        if t.size:
            d = float(np.abs(t - h).max())
            self.max_abs = max(self.max_abs, d)
            scale = float(np.abs(h).max())
            self.max_rel = max(self.max_rel, d / scale if scale > 0 else (0.0 if d == 0 else np.inf))

    def add_int(self, target: int, host: int, status: bool = False):
        """A status (status=True) or a count (iterations, working-set size)."""
        self.int_mismatches += int(target != host)
        self.status_mismatches += int(status and target != host)

    def to_dict(self) -> dict:
        return {"values": self.values, "differing_values": self.differing, "max_abs": self.max_abs,
                "max_rel": self.max_rel, "status_or_count_mismatches": self.int_mismatches,
                "status_mismatches": self.status_mismatches,
                "bit_identical": self.differing == 0 and self.int_mismatches == 0}


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in units in the last place between two float32 (or float64) arrays of one sign."""
    it = np.int32 if a.dtype == np.float32 else np.int64
    return np.abs(a.view(it).astype(np.int64) - b.view(it).astype(np.int64))


@contextmanager
def _recording(cl):
    """Within this context, closedloop.fly's filter and planner record the arguments of every
    call (fly builds them from the module's names KalmanFilter and Planner)."""
    calls: dict[str, list] = {"kf": [], "plan": []}
    kf_cls, pl_cls = cl.KalmanFilter, cl.Planner

    class RecordingKf(kf_cls):
        def step(self, dt, u, y=None, mask=None):
            calls["kf"].append((float(dt), np.array(u, dtype=float),
                                None if y is None else np.array(y, dtype=float), mask))
            return super().step(dt, u, y, mask)

    class RecordingPlanner(pl_cls):
        def solve(self, xi0, waypoints):
            calls["plan"].append((np.array(xi0, dtype=float), np.array(waypoints, dtype=float).reshape(-1, 4)))
            return super().solve(xi0, waypoints)

    cl.KalmanFilter, cl.Planner = RecordingKf, RecordingPlanner
    try:
        yield calls
    finally:
        cl.KalmanFilter, cl.Planner = kf_cls, pl_cls


def record_loop(cfg, problem, gen_dir: Path, duration: float = 6.0, trajectory: str = "square",
                spacing: float = 2.0, seed: int = 0) -> dict:
    """A mission in float on the host (filter, MPC and planner in closed loop, codegen.sim.closedloop.fly)
    and the inputs each component was given: per 10 ms step the filter's (dt, u, y, mask) and the
    MPC's (x_est, u_last, ref), and every planner solve's (xi0, waypoints), once per second."""
    from ...sim import closedloop as cl
    from ...sim import waypoints

    wp = waypoints.builtin(trajectory, spacing)
    with _recording(cl) as calls:
        rec = cl.fly(cfg, duration, waypoints=wp, precision="float", record_qp=True, problem=problem,
                     gen_dir=gen_dir, seed=seed)
    return {"kf": calls["kf"], "mpc": rec.qp_instances, "plan": calls["plan"], "record": rec,
            "name": f"mission: {trajectory} at {spacing:g} s waypoint spacing, {duration:g} s, planner in the loop"}


def record_stress(cfg, problem, gen_dir: Path, duration: float = 6.0, trajectory: str = "square",
                  spacing: float = 2.0, seed: int = 0) -> dict:
    """The MPC's inputs when it tracks the waypoints directly (zero-order hold, 5 m steps, no
    planner: the loop of `python -m codegen bench mpc`): its tilt bounds become active and the
    active-set solver iterates, unlike in the mission, where the plan keeps the MPC unconstrained."""
    from ...sim import closedloop as cl
    from ...sim import waypoints

    wp = waypoints.builtin(trajectory, spacing)
    rec = cl.run(cfg, cl.step_reference(wp), duration, precision="float", record_qp=True, problem=problem,
                 gen_dir=gen_dir, seed=seed)
    return {"mpc": rec.qp_instances, "record": rec,
            "name": f"stress: MPC tracking the {trajectory} waypoints directly ({spacing:g} s spacing), {duration:g} s"}


def adversarial_mpc_instances(problem, n: int = 8) -> list:
    """The MPC's worst case for the work cap: 25 m/s against the 10 m/s bound, a 0.6 rad swing,
    commands far outside their bounds and the payload reference 50 m away, n times in a row
    (warm-started: the working set grows from call to call).  Every solve stops at a cap."""
    x = problem.model.x_hover.copy()
    x[5:8] = [25.0, -25.0, 15.0]
    x[3] = 0.6
    u = np.array([1.5, -1.5, 3.0 * problem.model.u_hover[2]])
    ref = np.tile(np.r_[50.0, 50.0, 10.0, 0.0, 0.0, u[2]], (problem.cfg.mpc.horizon, 1))
    return [(x, u, ref)] * n


def planner_at_cap(cfg, gen_float_elf_dir: Path, xi0, wp, cpu: str = "m7") -> dict:
    """Instructions of a planner solve at its iteration cap, extrapolated from two float builds
    capped at 2 and 4 iterations (every block stops at the cap there; an interior-point iteration
    costs the same every time): cost(cap) = cost(2) + (cap - 2) (cost(4) - cost(2)) / 2."""
    import dataclasses

    from ... import generator
    from ...generator import render_to_dir
    ins = {}
    for k in (2, 4):
        c = cfg.replace(planner=dataclasses.replace(cfg.planner, max_iterations=k))
        p = generator.derive(c)
        gen = render_to_dir(p, "float", gen_float_elf_dir / f"plan_cap{k}" / "gen")
        elf = build("float", cpu, gen_float_elf_dir / f"plan_cap{k}", gen_dir=gen)
        tc = TargetComponents(elf)
        st, r = tc.plan_solve(xi0, wp)
        o = tc.plan_out()
        if st != 1 or int(o.iterations) != k:
            raise TargetError(f"planner capped at {k}: status {st}, {int(o.iterations)} iterations (expected the cap)")
        ins[k] = r.instructions
    per_it = (ins[4] - ins[2]) / 2.0
    cap = cfg.planner.max_iterations
    return {"instructions_cap2": ins[2], "instructions_cap4": ins[4], "instructions_per_iteration": per_it,
            "max_iterations": cap, "instructions_at_cap": int(ins[2] + (cap - 2) * per_it)}


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"n": int(v.size), "median": float(np.median(v)), "max": float(v.max()), "min": float(v.min()),
            "mean": float(v.mean())}


def replay(elf: Path, inputs: dict, count: str = "code", progress=None) -> dict:
    """Run recorded inputs ({"kf": [(dt, u, y, mask)], "mpc": [(x, u_last, ref)], "plan": [(xi0, wp)]},
    any subset) through the emulated target and through the host build of the same generated
    code, both from a cold start and in order (the filter state and the MPC's warm start carry
    over between steps on both), and compare every output."""
    from ...host.handles import KalmanFilter, Mpc, Planner

    tc = TargetComponents(elf, count=count)
    gen = build_info(elf).gen_dir
    out: dict = {"cpu": tc.emu.cpu, "cpu_model": tc.emu.cpu_model, "uc_mode": tc.emu.uc_mode,
                 "counter": tc.emu.counter, "precision": tc.real}
    tick = progress or (lambda _: None)

    if inputs.get("kf"):
        host = KalmanFilter(gen)
        diff, ins, stk, secs = Diff(), [], 0, 0.0
        diff.add_int(tc.kf_init(), 0, status=True)
        for dt, u, y, mask in inputs["kf"]:
            m = (3 if y is not None else 0) if mask is None else int(mask)
            st, r = tc.kf_step(dt, u, np.zeros(5) if y is None else y, m)
            diff.add_int(st, host.step(dt, u, y, m), status=True)
            ts = tc.ffi.new("sp_kf_state *")
            tc.ffi.memmove(ts, tc.kf_state_bytes(), tc.ffi.sizeof("sp_kf_state"))
            diff.add(_as_array(tc.ffi, ts.x, tc.dtype), host.x)
            diff.add(_as_array(tc.ffi, ts.P, tc.dtype), host.P)
            ins.append(r.instructions)
            stk, secs = max(stk, r.stack_bytes), secs + r.seconds
            tick("kf")
        out["kf"] = {"instructions": ins, "stats": _stats(ins), "stack_bytes": stk, "emulation_s": secs,
                     "diff": diff.to_dict()}

    if inputs.get("mpc"):
        host = Mpc(gen)
        diff, ins, its, stk, secs, stats = Diff(), [], [], 0, 0.0, []
        diff.add_int(tc.mpc_init(), 0, status=True)
        for x, u_last, ref in inputs["mpc"]:
            st, r = tc.mpc_step(x, u_last, ref)
            _, _, hs, hit = host.step(x, u_last, ref)
            o = tc.mpc_out()
            diff.add_int(st, hs, status=True)
            diff.add_int(o.iterations, hit)
            diff.add_int(o.n_active, host.out.n_active)
            diff.add(_as_array(tc.ffi, o.u_cmd, tc.dtype), host.u_cmd)
            diff.add(_as_array(tc.ffi, o.traj, tc.dtype), host.traj)
            ins.append(r.instructions)
            its.append(int(o.iterations))
            stats.append(int(st))
            stk, secs = max(stk, r.stack_bytes), secs + r.seconds
            tick("mpc")
        out["mpc"] = {"instructions": ins, "stats": _stats(ins), "iterations": its,
                      "iterations_max": max(its), "statuses": sorted(set(stats)), "stack_bytes": stk,
                      "emulation_s": secs, "diff": diff.to_dict()}

    if inputs.get("plan"):
        host = Planner(gen)
        diff, ins, its, stk, secs, stats = Diff(), [], [], 0, 0.0, []
        weight_ulp_max, weights_differing = 0, 0
        for xi0, wp in inputs["plan"]:
            st, r = tc.plan_solve(xi0, wp)
            hs, hit = host.solve(xi0, wp)
            o = tc.plan_out()
            diff.add_int(st, hs, status=True)
            diff.add_int(o.iterations, hit)
            for name, ref in (("traj", host.traj), ("du", host.du), ("payload", host.payload),
                              ("weight", host.weight)):
                diff.add(_as_array(tc.ffi, getattr(o, name), tc.dtype), ref)
            diff.add(np.array([o.wpk[i] for i in range(len(host.wpk))], dtype=float), host.wpk.astype(float))
            # the time weights are exp() values: how far the target's libm is from the host's
            w_ulp = _ulps(np.frombuffer(tc.ffi.buffer(o.weight), dtype=tc.dtype),
                          np.frombuffer(host.ffi.buffer(host.out.weight), dtype=host.dtype))
            weight_ulp_max = max(weight_ulp_max, int(w_ulp.max()))
            weights_differing += int(np.count_nonzero(w_ulp))
            ins.append(r.instructions)
            its.append(int(o.iterations))
            stats.append(int(st))
            stk, secs = max(stk, r.stack_bytes), secs + r.seconds
            tick("plan")
        out["plan"] = {"instructions": ins, "stats": _stats(ins), "iterations": its, "statuses": sorted(set(stats)),
                       "stack_bytes": stk, "emulation_s": secs,
                       "diff": {**diff.to_dict(), "weight_ulp_max": weight_ulp_max,
                                "weights_differing": weights_differing}}
    return out


# --------------------------------------------------------------------------------------------
# benchmark
# --------------------------------------------------------------------------------------------
