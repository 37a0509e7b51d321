"""Fly a mission through the compiled PX4 module (`simulate --through module`).

The PayloadMpc class (firmware_module/src/modules/payload_mpc) is compiled with the generated code,
the adapter and the PX4 stand-in's runtime (host_tests/px4_standin: in-process uORB, work
queues and tasks on a lock-step simulated clock, parameter store) into one shared library with the
harness host_tests/module_harness/module_sim.cpp (a stand-in of Commander's external-mode management).
This module drives it from the simulation, as PX4 would see the vehicle:

- the plant (MuJoCo, or the rigid model) lives in its world frame W (z up, the model's frame);
  PX4's NED frame is W turned by `heading` about the vertical (p_NED = T(heading) p_W, see
  sp_adapter.h), so the module runs at a non-zero heading;
- every 10 ms: vehicle_attitude (the measured tilt, the vehicle's yaw) and vehicle_local_position
  (the measured position, NED, with estimator reset counters), then lock-step to that time;
- whoever is in charge publishes vehicle_attitude_setpoint: before the mode is entered (and after a
  failsafe) a position controller standing in for mc_pos_control holds the vehicle; once the mode is
  entered and its setpoint_config (attitude) acknowledged, the module; the plant's attitude loop
  flies the latest set point (normalized thrust through the plant's true hover throttle);
- waypoints arrive on payload_waypoints during the flight (a window of at most 64 every second).

Mission time 0 is the moment the mode is entered (after `pre_roll` seconds hovering in Position
mode); the record, the metrics and the sensor noise (a fresh SensorModel(seed) at engagement) count
from there, so the flight is comparable with closedloop.fly on the same plant and seed.
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import subprocess
from pathlib import Path

import numpy as np

from ..generator import model as mdl
from ..generator.problem import Problem, derive
from ..generator.render import render_to_dir
from ..host import build as cbuild
from .closedloop import LoopRecord, _select_waypoints, with_hold
from .sensors import GROUP_POSITION, SensorModel

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware_module"
STANDIN = ROOT / "host_tests" / "px4_standin"
HARNESS = ROOT / "host_tests" / "module_harness"
MODULE = FW / "src" / "modules" / "payload_mpc"

NAV_POSCTL, NAV_LOITER, NAV_EXTERNAL1 = 2, 4, 23
SETPOINT_TYPE_ATTITUDE = 6
CXXFLAGS = ["-std=c++17", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-Wdouble-promotion", "-Wfloat-equal",
            "-fno-exceptions", "-fno-rtti", "-fPIC", "-pthread"]
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-fPIC"]
SANITIZERS = {None: [], "thread": ["-fsanitize=thread"],
              "address": ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]}


def sources(gen_dir: Path) -> tuple[list[Path], list[Path]]:
    """(C++ sources, C sources) of the harness library."""
    cxx = [MODULE / "PayloadMpc.cpp", HARNESS / "module_sim.cpp", STANDIN / "params" / "param_store.cpp",
           STANDIN / "uORB" / "topics" / "topics.cpp", STANDIN / "uORB" / "topics" / "uORBTopics.cpp",
           *sorted((STANDIN / "runtime").glob("*.cpp"))]
    c = [FW / "adapter" / "sp_adapter.c", *(gen_dir / f"{n}.c" for n in ("sp_kf", "sp_mpc", "sp_plan"))]
    return cxx, c


class ModuleSimError(RuntimeError):
    """The harness cannot be built (no source checkout, or a compile error)."""


def _objects(gen_dir: Path, out_dir: Path, sanitize: str | None, opt: str) -> tuple[list[Path], list[str], str]:
    """Compile the harness's units (cached under out_dir by the hash of every input): (objects,
    flags, hash)."""
    if not (MODULE / "PayloadMpc.cpp").exists():
        raise ModuleSimError(f"{MODULE / 'PayloadMpc.cpp'} not found: --through module needs a source checkout of the "
                             "repository (the PX4 module and its stand-in are not part of the wheel)")
    cxx_src, c_src = sources(gen_dir)
    inc = ["-I", str(STANDIN), "-I", str(FW / "adapter"), "-I", str(gen_dir), "-I", str(HARNESS)]
    flags = [opt, "-g", *SANITIZERS[sanitize]]
    h = hashlib.sha256(repr((flags, CXXFLAGS, CFLAGS)).encode())
    for p in sorted({*cxx_src, *c_src, *STANDIN.rglob("*.h"), *STANDIN.rglob("*.hpp"), *HARNESS.glob("*"),
                     *MODULE.glob("*.hpp"), *(FW / "adapter").glob("*.h"), *gen_dir.glob("*.h")}):
        h.update(p.name.encode() + p.read_bytes())
    key = h.hexdigest()[:16]
    out_dir.mkdir(parents=True, exist_ok=True)
    objs = []
    for src in cxx_src:
        obj = out_dir / f"{src.stem}_{key}.o"
        name = "payload_mpc" if src.parent == MODULE else src.stem
        if not obj.exists():
            _run([_cxx(), *CXXFLAGS, *flags, f'-DMODULE_NAME="{name}"', *inc, "-c", str(src), "-o", str(obj)])
        objs.append(obj)
    for src in c_src:
        obj = out_dir / f"{src.stem}_c_{key}.o"
        if not obj.exists():
            _run([cbuild.cc(), *CFLAGS, *flags, *inc, "-c", str(src), "-o", str(obj)])
        objs.append(obj)
    return objs, flags, key


def build(gen_dir: Path, out_dir: Path, sanitize: str | None = None, opt: str = "-O2") -> Path:
    """The harness as a shared library (cached under out_dir by the hash of its inputs)."""
    objs, flags, key = _objects(gen_dir, out_dir, sanitize, opt)
    lib = out_dir / f"module_sim_{key}.so"
    if not lib.exists():
        tmp = lib.with_suffix(".tmp")
        _run([_cxx(), "-shared", *flags, "-pthread", *map(str, objs), "-o", str(tmp), "-lm"])
        tmp.replace(lib)
    return lib


def build_driver(gen_dir: Path, out_dir: Path, sanitize: str | None = None, opt: str = "-O1") -> Path:
    """host_tests/module_harness/module_sim_main.cpp linked with the harness: the module's flight without
    Python, for ThreadSanitizer (which cannot be preloaded into a Python interpreter) and ASan."""
    objs, flags, key = _objects(gen_dir, out_dir, sanitize, opt)
    exe = out_dir / f"module_sim_main_{key}"
    if not exe.exists():
        main = HARNESS / "module_sim_main.cpp"
        inc = ["-I", str(HARNESS)]
        tmp = exe.with_suffix(".tmp")
        _run([_cxx(), *CXXFLAGS, *flags, '-DMODULE_NAME="module_sim_main"', *inc, str(main), *map(str, objs), "-o",
              str(tmp), "-lm"])
        tmp.replace(exe)
    return exe


def _cxx() -> str:
    return os.environ.get("CXX", "g++")


def _run(cmd):
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise ModuleSimError(f"harness build failed: {' '.join(cmd[:3])} ... {cmd[-3]}\n{res.stderr[-4000:]}")


class Harness:
    """The loaded library: .ffi, .lib (module_sim.h and sp_adapter.h)."""

    def __init__(self, lib_path: Path):
        import cffi
        self.ffi = cffi.FFI()
        self.ffi.cdef(cbuild.cdef_of(HARNESS / "module_sim.h"))
        self.ffi.cdef(cbuild.cdef_of(FW / "adapter" / "sp_adapter.h"))
        self.lib = self.ffi.dlopen(str(lib_path))

    def f(self, n, v=None):
        return self.ffi.new(f"float[{n}]", None if v is None else [float(x) for x in v])


def T_of(psi: float) -> np.ndarray:
    """p_NED = T p_W (sp_adapter.h): x forward at the heading, y left, z up."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


@dataclasses.dataclass
class Event:
    """Something that happens in flight, at mission time t [s]:
    kind "pos_reset" (value: [dn, de, dd] m, the estimator's frame jumps), "heading_reset" (value:
    rad), "pos_stale" (value: seconds without a position), "stop_start" (value: seconds between
    `payload_mpc stop` and `start`), "mode_cycle" (value: seconds in Position mode, then back),
    "disable" (PMPC_EN off; value: seconds until it is on again and the mode is re-entered)."""
    t: float
    kind: str
    value: object = None


class PositionController:
    """Stands in for mc_pos_control while it is in charge: holds the UAV at a point with a PD law
    on position (model frame W), tilt and thrust through the adapter as PX4's set point."""

    def __init__(self, problem: Problem, kp: float = 1.2, kd: float = 1.6):
        self.kp, self.kd = kp, kd
        self.g = float(problem.cfg.model.gravity)
        self.F0 = float(problem.model.u_hover[2])
        self.hold = None

    def command(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        if self.hold is None:
            self.hold = pos.copy()
        a = self.kp * (self.hold - pos) - self.kd * vel
        theta = float(np.clip(a[0] / self.g, -0.3, 0.3))
        phi = float(np.clip(-a[1] / self.g, -0.3, 0.3))
        return np.array([theta, phi, self.F0 * (1.0 + float(np.clip(a[2] / self.g, -0.5, 0.5)))])


def fly(cfg, duration: float, *, waypoints: np.ndarray, seed: int = 0, plant: str = "mujoco", precision: str = "float",
        heading: float = 0.7, hover_throttle: float = 0.5, pre_roll: float = 0.05, events: list[Event] | None = None,
        mpc_thr_hover: float | None = None, params: dict | None = None, pre_roll_yaw_rate: float = 0.0,
        problem: Problem | None = None, gen_dir: Path | None = None, build_dir: Path | None = None,
        sanitize: str | None = None, mujoco_params=None) -> tuple[LoopRecord, dict]:
    """Fly the mission through the module; returns the record (mission time) and the module's
    summary: mode and fallback transitions, Commander's view, perf counters, the largest jump of
    the payload reference between control steps.  hover_throttle: the plant's true hover throttle
    (and the hover thrust estimate's); mpc_thr_hover: PX4's MPC_THR_HOVER (default the same);
    params: further parameters {name: value}; pre_roll_yaw_rate [rad/s]: the position controller
    turns the vehicle during the pre-roll (the module must not follow with its frame)."""
    if sanitize is None and cbuild.sanitize_flags():
        sanitize = "address"        # the sanitized pass of .ci/run (SP_SANITIZE=1, libasan preloaded)
    problem = problem or derive(cfg)
    gen = render_to_dir(problem, precision, gen_dir)
    lib_path = build(gen, Path(build_dir or (gen.parent / "module_sim_build")), sanitize)
    h = Harness(lib_path)
    ffi, lib = h.ffi, h.lib
    model = problem.model
    if plant == "mujoco":
        from .mujoco_plant import MujocoPlant
        pl = MujocoPlant(model, mujoco_params)
    else:
        from .plant import Plant
        pl = Plant(model)
    events = sorted(events or [], key=lambda e: e.t)
    dt = 1.0 / cfg.mpc.rate
    us = lambda t: int(round(t * 1e6))  # noqa: E731
    T = T_of(heading)
    N, ts = cfg.mpc.horizon, cfg.mpc.sampling_time
    F0 = float(model.u_hover[2])
    truth_map = ffi.new("sp_ad_thrust_map *", {"hover_thrust_n": F0, "hover_throttle": hover_throttle,
                                              "throttle_min": 0.0, "throttle_max": 1.0})

    assert lib.msim_init(NAV_POSCTL, 1 if sanitize == "thread" else 0) == 0
    for name, v in (("PMPC_MASS", cfg.model.payload_mass), ("PMPC_LEN", cfg.model.cable_length),
                    ("MPC_THR_HOVER", hover_throttle if mpc_thr_hover is None else mpc_thr_hover),
                    *(params or {}).items()):
        set_ = lib.msim_param_set_int if isinstance(v, int) and not isinstance(v, bool) else lib.msim_param_set_float
        assert set_(name.encode(), v) == 0, name
    assert lib.msim_param_set_int(b"PMPC_EN", 1) == 0
    assert lib.msim_command(b"payload_mpc start") == 0, _log(h)

    wp_all = with_hold(waypoints, duration + cfg.planner.horizon * ts + 2.0)
    horizon_s = cfg.planner.horizon * ts
    pre_sensors = SensorModel(seed=seed + 1000)
    sensors = fresh = pre_sensors
    posctl = PositionController(problem)
    u_applied = model.u_hover.copy()
    yaw_cmd = heading                  # the yaw the attitude loop flies (NED)
    est = {"pos_offset": np.zeros(3), "yaw_offset": 0.0, "xy_rc": 0, "z_rc": 0, "hd_rc": 0,
           "delta_xy": np.zeros(2), "delta_z": 0.0, "delta_heading": 0.0, "stale_until": -1.0}
    q, tb, ts_out = h.f(4), h.f(3), ffi.new("unsigned long long *")
    lp = ffi.new("msim_lpos *")
    st = ffi.new("msim_status *")
    cs = ffi.new("msim_commander *")
    rec = {k: [] for k in ("t", "x_true", "x_est", "u", "payload", "ref", "ms", "mi", "ks")}
    transitions, fallbacks, ref_jumps, yaw_log, throttle = [], [], [], [], []
    engage_est = None
    pstat = {"status": [], "iterations": [], "solve_ms": []}   # solve times: the perf counters (CPU), in `module`
    t_engage = None
    next_wp_pub = 0.0
    pending = list(events)
    timers = []                        # (mission time, action)
    last_ref = None
    prev = {"nav": None, "engaged": None, "fallback": None, "plans": 0}
    t = 0.0
    t_end = pre_roll + duration
    while t < t_end - 1e-9:
        pl.step(u_applied, dt)
        t += dt
        tm = t - pre_roll              # mission time
        assert lib.msim_advance_before(us(t)) == 0   # the clock at t: what the data stamped t triggers runs at t
        if t_engage is None and t >= pre_roll - 1e-9:
            assert lib.msim_request_nav_state(NAV_EXTERNAL1) == 0, "the mode was not ready to be entered"
            t_engage = t
            fresh = SensorModel(seed=seed)   # its first sample at mission time dt, as closedloop.fly's
        while pending and t_engage is not None and tm >= pending[0].t - 1e-9:
            ev = pending.pop(0)
            timers.extend(_start_event(h, ev, tm, est))
        for item in [x for x in timers if tm >= x[0] - 1e-9]:
            timers.remove(item)
            item[1]()
        # sensors -> PX4's estimate (NED), with the estimator's own frame offsets
        y, mask = sensors.measure(pl.x, tm)
        if t_engage is not None and sensors is pre_sensors:
            sensors = fresh
        pos_ned = T @ y[0:3] + est["pos_offset"]
        vel_ned = T @ pl.x[5:8]
        q_att = h.f(4)
        lib.sp_ad_thrust_attitude(heading + est["yaw_offset"], yaw_cmd + est["yaw_offset"], float(y[3]), float(y[4]), q_att)
        lib.msim_publish_attitude(us(t), q_att)
        lp.t_us = us(t)
        lp.x, lp.y, lp.z = map(float, pos_ned)
        lp.vx, lp.vy, lp.vz = map(float, vel_ned)
        lp.heading = float(yaw_cmd + est["yaw_offset"])
        valid = int(bool(mask & GROUP_POSITION)) and tm >= est["stale_until"]
        lp.xy_valid = lp.z_valid = valid
        lp.delta_xy = list(map(float, est["delta_xy"]))
        lp.delta_z, lp.delta_heading = float(est["delta_z"]), float(est["delta_heading"])
        lp.xy_reset_counter, lp.z_reset_counter, lp.heading_reset_counter = est["xy_rc"] % 256, est["z_rc"] % 256, est["hd_rc"] % 256
        lib.msim_publish_local_position(lp)   # EKF2 publishes on: a lost position is xy_valid/z_valid false
        lib.msim_publish_hover_thrust(us(t), hover_throttle, 1)
        # mc_pos_control's set point while it is in charge (nav_state not the external mode, or the
        # mode's attitude set-point type not applied yet)
        lib.msim_commander_state(cs)
        in_charge = not (cs.nav_state == cs.mode_id and cs.setpoint_type == SETPOINT_TYPE_ATTITUDE)
        if in_charge:
            if cs.nav_state != NAV_EXTERNAL1 and posctl.hold is not None and prev["nav"] == NAV_EXTERNAL1:
                posctl.hold = None      # a fallback: hold where the vehicle is now
            u_pc = posctl.command(pl.x[0:3], pl.x[5:8])
            if tm < 0 and pre_roll_yaw_rate:
                yaw_cmd += pre_roll_yaw_rate * dt
            qq, tt = h.f(4), h.f(3)
            lib.sp_ad_setpoint_frame(heading, yaw_cmd, truth_map, h.f(3, u_pc), qq, tt)
            lib.msim_publish_other_setpoint(us(t), qq, tt)
        else:
            posctl.hold = None
        prev["nav"] = cs.nav_state
        if tm >= next_wp_pub - 1e-9 and t_engage is not None:
            _publish_window(h, wp_all, tm, horizon_s, cfg.planner.max_waypoints, T, t_engage, us(t), est["pos_offset"])
            next_wp_pub += 1.0
        assert lib.msim_advance_to(us(t)) == 0
        # the plant's attitude loop flies the latest set point (in the true frame)
        lib.msim_attitude_setpoint(q, tb, ts_out)
        u_new = h.f(3)
        if lib.sp_ad_command_of_setpoint(heading + est["yaw_offset"], truth_map, q, tb, u_new):
            u_applied = np.array([u_new[0], u_new[1], u_new[2]])
            yaw = ffi.new("float *")
            if lib.sp_ad_quat_heading(q, yaw):
                yaw_cmd = float(yaw[0]) - est["yaw_offset"]
        lib.msim_module_status(st)
        if prev["engaged"] != st.engaged or prev.get("nav_seen") != cs.nav_state:
            transitions.append({"t": round(tm, 3), "engaged": int(st.engaged), "nav_state": int(cs.nav_state)})
            prev["engaged"], prev["nav_seen"] = st.engaged, cs.nav_state
        if prev["fallback"] != st.fallback:
            fallbacks.append({"t": round(tm, 3), "fallback": int(st.fallback), "flags": int(st.fault_flags)})
            prev["fallback"] = st.fallback
        if st.plans_committed != prev["plans"]:
            pstat["status"].append(int(st.plan_status))
            pstat["iterations"].append(int(st.plan_iterations))
            prev["plans"] = st.plans_committed
        if tm < 1e-9:
            continue
        ref_w = T @ (np.array(list(st.payload_ref)) - est["pos_offset"])   # the module's reference in W
        if st.engaged and last_ref is not None:
            ref_jumps.append((tm, float(np.linalg.norm(ref_w - last_ref))))
        last_ref = ref_w if st.engaged else None
        yaw_log.append((tm, yaw_cmd))
        if st.engaged:
            throttle.append(float(-tb[2]))
        if st.engaged and engage_est is None:   # the filter's swing estimate at engagement, and the truth
            engage_est = (list(st.swing_est), pl.x[[3, 4, 8, 9]].tolist())
        x_est = np.full(mdl.NX, np.nan)
        x_est[[3, 4, 8, 9]] = list(st.swing_est)
        for k, v in (("t", tm), ("x_true", pl.x.copy()), ("x_est", x_est), ("u", u_applied.copy()),
                     ("payload", pl.payload_position()), ("ref", ref_w), ("ms", int(st.mpc_status)),
                     ("mi", int(st.mpc_iterations)), ("ks", int(st.kf_status))):
            rec[k].append(v)
    lib.msim_commander_state(cs)
    commands = []
    ret = ffi.new("int *")
    for line, handle in est.get("commands", []):
        done = lib.msim_command_status(handle, ret)
        commands.append({"command": line, "done": bool(done == 1), "exit": int(ret[0]) if done == 1 else None})
    perf = _perf(h)
    log = _log(h)
    lib.msim_shutdown()
    n = len(rec["t"])
    record = LoopRecord(np.array(rec["t"]), np.array(rec["x_true"]), np.array(rec["x_est"]), np.array(rec["u"]),
                        np.array(rec["payload"]), np.array(rec["ref"]), np.array(rec["ms"]), np.array(rec["mi"]),
                        np.array(rec["ks"]), np.full(n, np.nan), np.full(n, np.nan), kf_P_trace=np.full(n, np.nan),
                        planner={k: np.array(v) for k, v in pstat.items()}, kf_gate={}, qp_instances=[], plans=[],
                        precision={"module": precision})
    jumps = np.array([j for _, j in ref_jumps]) if ref_jumps else np.zeros(1)
    info = {"transitions": transitions, "fallback_transitions": fallbacks,
            "commander": {k: int(getattr(cs, k)) for k in ("nav_state", "mode_id", "setpoint_type", "setpoint_timeout_ms",
                                                             "registrations", "unregistrations", "arming_requests",
                                                             "arming_replies", "failsafes", "last_failsafe_reason")},
            "plans_committed": int(st.plans_committed), "plans_discarded": int(st.plans_discarded),
            "resets_handled": int(st.resets_handled),
            "commands": commands, "perf": perf,
            "throttle": {"median": float(np.median(throttle)) if throttle else None,
                         "max": float(np.max(throttle)) if throttle else None},
            "swing_at_engagement": engage_est, "ref_jump_max_m": float(jumps.max()),
            "ref_jumps": ref_jumps, "yaw_true": yaw_log, "log": log, "heading_rad": heading, "pre_roll_s": pre_roll, "sanitize": sanitize}
    return record, info


def _publish_window(h, wp_all, tm, horizon_s, cap, T, t_engage, t_us, offset):
    """payload_waypoints: the waypoints of the next planning horizon (at most cap), in the vehicle's
    local NED frame (the estimator's: `offset` after its resets, as a ground station using the
    vehicle's local position sends them), times after the mode was entered (t0)."""
    sel = _select_waypoints(wp_all, tm, horizon_s + 1.0, cap)
    sel = sel.copy()
    sel[:, 0] += tm                   # absolute mission times
    ned = sel[:, 1:4] @ T.T + offset
    n = min(len(sel), cap)
    h.lib.msim_publish_waypoints(t_us, int(round(t_engage * 1e6)), n, h.f(n, sel[:n, 0]), h.f(n, ned[:n, 0]),
                                 h.f(n, ned[:n, 1]), h.f(n, ned[:n, 2]))


def _start_event(h, ev: Event, tm: float, est: dict) -> list:
    """Apply an event now; returns the timers [(mission time, action)] that finish it."""
    lib = h.lib
    if ev.kind == "pos_reset":
        d = np.asarray(ev.value, float)
        est["pos_offset"] = est["pos_offset"] + d
        est["delta_xy"], est["delta_z"] = d[:2].copy(), float(d[2])
        est["xy_rc"] += 1
        est["z_rc"] += 1
        return []
    if ev.kind == "heading_reset":
        est["yaw_offset"] += float(ev.value)
        est["delta_heading"] = float(ev.value)
        est["hd_rc"] += 1
        return []
    if ev.kind == "pos_stale":
        est["stale_until"] = tm + float(ev.value)
        return []
    if ev.kind == "stop_start":
        stop = lib.msim_command_start(b"payload_mpc stop")
        assert stop >= 0
        est.setdefault("commands", []).append(("payload_mpc stop", stop))

        def restart():
            start = lib.msim_command_start(b"payload_mpc start")
            assert start >= 0
            est["commands"].append(("payload_mpc start", start))
        return [(tm + float(ev.value), restart), (tm + float(ev.value) + 0.5, lambda: lib.msim_request_nav_state(NAV_EXTERNAL1))]
    if ev.kind == "mode_cycle":
        assert lib.msim_request_nav_state(NAV_POSCTL) == 0
        return [(tm + float(ev.value), lambda: lib.msim_request_nav_state(NAV_EXTERNAL1))]
    if ev.kind == "disable":
        assert lib.msim_param_set_int(b"PMPC_EN", 0) == 0

        def enable():
            assert lib.msim_param_set_int(b"PMPC_EN", 1) == 0
        return [(tm + float(ev.value), enable), (tm + float(ev.value) + 1.5, lambda: lib.msim_request_nav_state(NAV_EXTERNAL1))]
    raise ValueError(f"event kind: unknown {ev.kind!r}")


def _perf(h) -> list[dict]:
    ffi, lib = h.ffi, h.lib
    out = []
    name = ffi.new("char[64]")
    ev, tot, mx = (ffi.new("unsigned long long *") for _ in range(3))
    for i in range(lib.msim_perf_count()):
        if lib.msim_perf(i, name, ev, tot, mx) == 0:
            out.append({"name": ffi.string(name).decode(), "events": int(ev[0]),
                        "cpu_mean_us": (tot[0] / ev[0] / 1e3) if ev[0] else 0.0, "cpu_max_us": mx[0] / 1e3})
    return out


def _log(h) -> str:
    buf = h.ffi.new("char[65536]")
    n = h.lib.msim_log_take(buf, 65536)
    return h.ffi.string(buf, n).decode(errors="replace")
