"""Fly a mission over MAVLink (`simulate --through mavlink`): sp_companion against the test vehicle.

Three parties, two of them separate processes:
- the vehicle (codegen/sim/mavlink_vehicle.py: the plant behind a MAVLink endpoint that behaves as
  PX4 does) in a child process, owning the clock;
- sp_companion (firmware_module/companion, built here through the companion CMake package, which
  runs pymavlink's mavgen at build time) as a subprocess, flying the vehicle over UDP;
- this process: the ground station (it uploads the mission over the MAVLink mission protocol when
  asked to) and, for the fault runs, a second sender spoofing other systems.

Clock: lock-step by default (the vehicle ticks the companion every 10 ms of its time and waits for
its answer, as PX4's SITL lock-step waits for PX4), so a run is deterministic and as fast as the
machine; `lockstep=False` flies in real time.  Mission time 0 is the companion's engagement (the
first control cycle it flies with PX4 in OFFBOARD and armed), as closedloop.fly's t = 0.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ..generator import model as mdl
from ..generator.problem import Problem, derive
from ..generator.render import render_to_dir
from .closedloop import LoopRecord, with_hold
from .module_loop import T_of

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware_module"
COMPANION = FW / "companion"
GCS_SYSID, GCS_COMPID = 255, 190
SPOOF_SYSID = 42
SANITIZE_FLAGS = {None: "", "thread": "-fsanitize=thread -g -O1",
                  "address": "-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1"}


class CompanionError(RuntimeError):
    """sp_companion cannot be built or did not fly."""


def free_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def build(gen_dir: Path, out_dir: Path, sanitize: str | None = None) -> Path:
    """sp_companion from the companion CMake package (firmware_module/CMakeLists.txt) for the
    generated code in gen_dir; cached under out_dir by the hash of every input."""
    if not (COMPANION / "sp_companion.c").exists():
        raise CompanionError(f"{COMPANION} not found: --through mavlink needs a source checkout of the repository")
    import pymavlink
    h = hashlib.sha256(repr((SANITIZE_FLAGS[sanitize], pymavlink.__version__, sys.executable)).encode())
    for p in sorted([*COMPANION.glob("*"), FW / "CMakeLists.txt", *(FW / "adapter").glob("*"), *gen_dir.glob("*.[ch]")]):
        h.update(p.name.encode() + p.read_bytes())
    key = h.hexdigest()[:16]
    bdir = Path(out_dir) / f"companion_{key}"
    exe = bdir / "sp_companion"
    if exe.exists():
        return exe
    cfg_cmd = ["cmake", "-S", str(FW), "-B", str(bdir), f"-DGEN_DIR={gen_dir}", f"-DPython3_EXECUTABLE={sys.executable}",
               "-DCMAKE_BUILD_TYPE=Release"]
    if sanitize:
        cfg_cmd += [f"-DCMAKE_C_FLAGS={SANITIZE_FLAGS[sanitize]}", f"-DCMAKE_EXE_LINKER_FLAGS={SANITIZE_FLAGS[sanitize]}"]
    for cmd in (cfg_cmd, ["cmake", "--build", str(bdir), "--target", "sp_companion", "-j", "2"]):
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise CompanionError(f"sp_companion build failed: {' '.join(cmd[:4])} ...\n{res.stdout[-3000:]}{res.stderr[-3000:]}")
    return exe


# ---------------------------------------------------------------- ground station and spoofer

def _mavutil():
    """pymavlink's mavutil speaking MAVLink 2 (it reads MAVLINK20 when first imported)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    return mavutil


def _gcs(port_companion: int):
    mavutil = _mavutil()
    return mavutil.mavlink_connection(f"udpout:127.0.0.1:{port_companion}", source_system=GCS_SYSID,
                                      source_component=GCS_COMPID, dialect="common")


def mission_items(waypoints_ned: np.ndarray):
    """The timed waypoints as a MAVLink mission (MAV_FRAME_LOCAL_NED, x y as metres * 1e4): a leading
    NAV_DELAY whose param1 is the first waypoint's time [s], then NAV_WAYPOINTs whose param1 (hold time)
    is the time to the next waypoint (docs/companion.md)."""
    from pymavlink.dialects.v20 import common as m
    wp = np.asarray(waypoints_ned, float)
    items = [(m.MAV_CMD_NAV_DELAY, float(wp[0, 0]), 0, 0, 0.0)]
    for k in range(len(wp)):
        hold = float(wp[k + 1, 0] - wp[k, 0]) if k + 1 < len(wp) else 0.0
        items.append((m.MAV_CMD_NAV_WAYPOINT, hold, int(round(wp[k, 1] * 1e4)), int(round(wp[k, 2] * 1e4)), float(wp[k, 3])))
    return items


def upload_mission(port_companion: int, waypoints_ned: np.ndarray, target=(1, 191), timeout: float = 10.0) -> int:
    """Upload over the mission protocol as a GCS does (MISSION_COUNT, answer each MISSION_REQUEST_INT,
    wait for MISSION_ACK); returns the ack's type (0: accepted)."""
    from pymavlink.dialects.v20 import common as m
    conn = _gcs(port_companion)
    items = mission_items(waypoints_ned)
    t_end = time.monotonic() + timeout
    last_count = 0.0
    try:
        while time.monotonic() < t_end:
            if time.monotonic() - last_count > 1.0:
                conn.mav.mission_count_send(target[0], target[1], len(items), m.MAV_MISSION_TYPE_MISSION)
                last_count = time.monotonic()
            msg = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                return int(msg.type)
            seq = int(msg.seq)
            last_count = time.monotonic() + 1e9 if seq >= 0 else last_count   # the receiver took the count
            cmd, p1, x, y, z = items[seq]
            conn.mav.mission_item_int_send(target[0], target[1], seq, m.MAV_FRAME_LOCAL_NED, cmd, 0, 1, p1, 0, 0, 0,
                                           x, y, z, m.MAV_MISSION_TYPE_MISSION)
    finally:
        conn.close()
    raise CompanionError(f"mission upload: no MISSION_ACK from the companion within {timeout:g} s")


SPOOF_KINDS = ("companion", "vehicle-ids", "setpoints")


class Spoofer(threading.Thread):
    """A second sender, at 50 Hz, of the kinds asked for:
    "companion": ODOMETRY (the vehicle 5 m away) and HEARTBEAT (Hold) to the companion from system
    SPOOF_SYSID; "vehicle-ids": the same with the vehicle's own ids (1:1), unsigned; "setpoints":
    SET_ATTITUDE_TARGET (30 deg roll, full thrust) to the vehicle from system SPOOF_SYSID (PX4 does
    not check a setpoint's sender: only signing stops these)."""

    def __init__(self, port_vehicle: int, port_companion: int, kinds):
        super().__init__(daemon=True)
        mavutil = _mavutil()
        bad = [k for k in kinds if k not in SPOOF_KINDS]
        if bad:
            raise ValueError(f"spoof: unknown kind {bad[0]!r} (one of {', '.join(SPOOF_KINDS)})")
        self.kinds = set(kinds)
        conn = lambda port, sysid: mavutil.mavlink_connection(  # noqa: E731
            f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=1, dialect="common")
        self.conns = {"companion": conn(port_companion, SPOOF_SYSID), "vehicle-ids": conn(port_companion, 1),
                      "setpoints": conn(port_vehicle, SPOOF_SYSID)}
        self.stop_ev = threading.Event()
        self.sent = 0

    def run(self):
        nan = float("nan")
        q_roll = [float(np.cos(0.26)), float(np.sin(0.26)), 0.0, 0.0]
        while not self.stop_ev.wait(0.02):
            for kind in self.kinds:
                c = self.conns[kind]
                if kind == "setpoints":
                    c.mav.set_attitude_target_send(0, 1, 1, 7, q_roll, 0, 0, 0, 1.0)
                    self.sent += 1
                else:
                    c.mav.odometry_send(int(time.monotonic() * 1e6), 1, 1, 5.0, 5.0, -10.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                        [nan] * 21, [nan] * 21, 7, 0, 0)
                    c.mav.heartbeat_send(2, 12, 0, 0, 3)
                    self.sent += 2

    def stop(self):
        self.stop_ev.set()
        self.join(timeout=2.0)
        for c in self.conns.values():
            c.close()


# ---------------------------------------------------------------- the flight

def _vehicle_main(kw_path: str, out_path: str) -> int:
    """The vehicle's process (`python -m codegen.sim.mavlink_loop VEHICLE_ARGS RESULT`): fly, pickle
    the VehicleResult (or the error) to RESULT."""
    import pickle
    import traceback
    with open(kw_path, "rb") as f:
        kw = pickle.load(f)
    duration, engage_timeout = kw.pop("duration"), kw.pop("engage_timeout")
    try:
        from .mavlink_vehicle import MavlinkVehicle
        res = ("ok", MavlinkVehicle(kw.pop("cfg"), **kw).run(duration, engage_timeout=engage_timeout))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        res = ("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()[-3000:]}")
    with open(out_path, "wb") as f:
        pickle.dump(res, f)
    return 0 if res[0] == "ok" else 1


def fly(cfg, duration: float, *, waypoints: np.ndarray, seed: int = 0, plant: str = "mujoco", precision: str = "float",
        heading: float = 0.7, hover_throttle: float = 0.5, lockstep: bool = True, faults=None,
        signing_key: bytes | None = None, spoof: str | None = None, mission: str = "csv", events=None,
        params: dict | None = None, problem: Problem | None = None, gen_dir: Path | None = None,
        build_dir: Path | None = None, sanitize: str | None = None, mujoco_params=None, extra_args=(),
        timeout: float | None = None, vehicle_key: bytes | None = None, before_vehicle=None,
        engage_timeout: float = 20.0) -> tuple[LoopRecord, dict]:
    """Fly the mission over MAVLink.  Returns the record (mission time from the companion's
    engagement) and the run's summary: the vehicle's link counts, latencies, transitions and
    failsafes, the companion's counters and CPU use.
    mission: "csv" (--waypoints file) or "mavlink" (uploaded over the mission protocol by this
    process acting as the GCS).  spoof: kinds of a second sender (Spoofer, SPOOF_KINDS).  vehicle_key: the vehicle's signing key
    when it differs from the companion's (default the same).  before_vehicle(ports): called once the
    companion listens, before the vehicle starts (ports: vehicle, companion, clock)."""
    from ..host import build as cbuild
    if sanitize is None and cbuild.sanitize_flags():
        sanitize = "address"
    problem = problem or derive(cfg)
    gen = render_to_dir(problem, precision, gen_dir)
    exe = build(gen, Path(build_dir or (gen.parent / "companion_build")), sanitize)
    T = T_of(heading)
    ts = cfg.planner.sampling_time
    margin = 2.0                                    # [s] the vehicle flies on past the companion's engagement delay
    wp_all = with_hold(waypoints, duration + cfg.planner.horizon * ts + 2.0)
    wp_ned = np.column_stack([wp_all[:, 0], wp_all[:, 1:4] @ T.T])
    p_veh, p_comp, p_clock = free_ports(3)
    # the companion's per-cycle log on tmpfs where there is one: a write-back to disk must not stall its loop
    shm = Path("/dev/shm")
    tmp = Path(tempfile.mkdtemp(prefix="sp_mavlink_", dir=str(shm) if shm.is_dir() and os.access(shm, os.W_OK) else None))
    log_path, stats_path, wp_path = tmp / "cycles.csv", tmp / "stats.json", tmp / "waypoints.csv"
    args = [str(exe), "--listen", f"127.0.0.1:{p_comp}", "--vehicle", f"127.0.0.1:{p_veh}", "--arm",
            "--duration", f"{duration:.6f}", "--hover-throttle", f"{hover_throttle:g}", "--log", str(log_path),
            "--stats", str(stats_path), "--quiet", *extra_args]
    if lockstep:
        args += ["--lockstep", str(p_clock)]
    if signing_key is not None:
        args += ["--signing-key", signing_key.hex()]
    if mission == "csv":
        with open(wp_path, "w") as f:
            f.write("t,north,east,down\n")
            for r in wp_ned:
                f.write(",".join(repr(float(v)) for v in r) + "\n")
        args += ["--waypoints", str(wp_path)]
    elif mission != "mavlink":
        raise ValueError(f"mission: 'csv' or 'mavlink', got {mission!r}")
    env = dict(os.environ)                           # the companion's
    if sanitize:
        env.pop("LD_PRELOAD", None)                  # the companion is its own (instrumented) program
        env["ASAN_OPTIONS"] = "detect_leaks=1:abort_on_error=1"
        env["TSAN_OPTIONS"] = "halt_on_error=1:exitcode=66"
    err_path = tmp / "companion.stderr"      # a file, not a pipe: a long sanitizer report cannot block it
    err_file = open(err_path, "w")
    comp = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=err_file, env=env)
    comp.err_path = err_path
    spoofer = None
    try:
        time.sleep(0.05)
        upload = None
        if before_vehicle is not None:
            before_vehicle({"vehicle": p_veh, "companion": p_comp, "clock": p_clock})
        if mission == "mavlink":
            upload = upload_mission(p_comp, wp_ned)
            if upload != 0:
                raise CompanionError(f"mission upload refused: MISSION_ACK type {upload}")
        vkw = dict(cfg=cfg, plant=plant, mujoco_params=mujoco_params, seed=seed, heading=heading,
                   hover_throttle=hover_throttle, bind=("127.0.0.1", p_veh), companion=("127.0.0.1", p_comp),
                   lockstep=("127.0.0.1", p_clock) if lockstep else None, faults=faults,
                   signing_key=signing_key if vehicle_key is None else vehicle_key,
                   params=params, events=events)
        import pickle
        kw_path, res_path = tmp / "vehicle_args.pkl", tmp / "vehicle_result.pkl"
        with open(kw_path, "wb") as f:
            pickle.dump({**vkw, "duration": duration + margin, "engage_timeout": engage_timeout}, f)
        t_wall = time.monotonic()
        vp = subprocess.Popen([sys.executable, "-m", "codegen.sim.mavlink_loop", str(kw_path), str(res_path)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])})
        if spoof:
            spoofer = Spoofer(p_veh, p_comp, spoof)
            spoofer.start()
        limit = timeout or (60.0 + (duration + margin) * (20.0 if lockstep else 2.0))
        try:
            _, verr = vp.communicate(timeout=limit)
        except subprocess.TimeoutExpired:
            vp.kill()
            raise CompanionError(f"the vehicle did not finish within {limit:.0f} s\ncompanion stderr:\n{_drain(comp)}") from None
        wall = time.monotonic() - t_wall
        if not res_path.exists():
            raise CompanionError(f"the vehicle exited {vp.returncode}:\n{verr[-3000:]}\ncompanion stderr:\n{_drain(comp)}")
        with open(res_path, "rb") as f:
            kind, res = pickle.load(f)
        if kind != "ok":
            raise CompanionError(f"the vehicle failed: {res}\ncompanion stderr:\n{_drain(comp)}")
    except BaseException:
        if comp.poll() is None:
            _drain(comp)
        raise
    finally:
        if spoofer is not None:
            spoofer.stop()
    try:
        comp.wait(timeout=15)
    except subprocess.TimeoutExpired:
        comp.terminate()
        comp.wait(timeout=10)
    err_file.close()
    err = err_path.read_text(errors="replace")
    import json
    if not stats_path.exists():
        raise CompanionError(f"sp_companion exited {comp.returncode} without statistics:\n{err[-4000:]}")
    stats = json.loads(stats_path.read_text())
    if sanitize and comp.returncode not in (0, 3):
        raise CompanionError(f"sp_companion (sanitized) exited {comp.returncode}:\n{err[-4000:]}")
    rec, extra = _record(res, log_path, stats, T, duration, precision)
    shutil.rmtree(tmp, ignore_errors=True)          # everything is read; a failed flight keeps its files
    vs = res.summary()
    info = {"vehicle": vs, "companion": stats, "latency_s_all": list(res.latency_s),
            "setpoint_gaps_s_all": list(res.setpoint_gaps_s), "companion_exit": comp.returncode, "companion_stderr": err[-20000:],
            "wall_s": wall,
            "lockstep": lockstep, "mission_via": mission, "upload_ack": upload,
            "spoof_sent": spoofer.sent if spoofer else 0, "link": _link_summary(res, vs, stats), **extra}
    return rec, info


def _drain(p) -> str:
    """Stop the companion (SIGTERM: it hands back and exits; SIGKILL after 5 s) and return its stderr."""
    p.terminate()
    try:
        p.wait(timeout=5)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    return p.err_path.read_text(errors="replace")[-3000:]


def _link_summary(res, vs: dict, stats: dict) -> dict:
    """The JSON's `link`: messages per type each way, drops, rejections, latency median/p99."""
    lat = np.asarray(res.latency_s, float)
    link = vs.get("link", {})
    return {"vehicle_sent": link.get("sent", {}), "vehicle_received": link.get("received", {}),
            "companion_sent": stats["link"]["sent"], "companion_received": stats["link"]["received"],
            "dropped": {"vehicle_to_companion": link.get("dropped_out"), "companion_to_vehicle": link.get("dropped_in"),
                        "faults": link.get("faults", {})},
            "vehicle_rejected": {k: v for k, v in link.items() if k not in ("sent", "received", "dropped_out", "dropped_in", "faults")},
            "companion_rejected": {k: stats["link"][k] for k in ("bad_crc", "unknown", "bad_signature", "foreign", "malformed")},
            "latency_ms": {"n": int(lat.size), "median": float(np.median(lat) * 1e3) if lat.size else None,
                           "p99": float(np.percentile(lat, 99) * 1e3) if lat.size else None,
                           "max": float(lat.max() * 1e3) if lat.size else None},
            "companion_estimate_to_setpoint_us": stats["estimate_to_setpoint_us"]}


def _record(res, log_path: Path, stats: dict, T: np.ndarray, duration: float, precision: str):
    """The vehicle's record re-timed to the companion's engagement, with the companion's estimate
    and reference per cycle (its log), as a LoopRecord."""
    vr = res.record
    t0_c = float(stats["controller"]["engaged_at_s"])           # vehicle clock [s]
    t0_v = float(res.info["t_engage_s"])
    shift = t0_c - t0_v
    t = np.asarray(vr.t) - shift
    keep = (t >= -1e-9) & (t <= duration + 1e-9)
    log = np.genfromtxt(log_path, delimiter=",", names=True)
    lt = log["t_vehicle_s"] - t0_c
    eng = log["engaged"] > 0
    n = int(keep.sum())
    x_est = np.full((n, mdl.NX), np.nan)
    ref = np.full((n, 3), np.nan)
    ms = np.full(n, -1)
    mi = np.zeros(n, int)
    ks = np.zeros(n, int)
    if lt.size:
        idx = np.clip(np.searchsorted(lt, t[keep] - 1e-7, side="left"), 0, lt.size - 1)
        x_est[:, [3, 4, 8, 9]] = np.column_stack([log[k][idx] for k in ("theta_l", "phi_l", "dtheta_l", "dphi_l")])
        ref = np.column_stack([log[k][idx] for k in ("ref_n", "ref_e", "ref_d")]) @ T.T
        ms, mi, ks = log["mpc_status"][idx].astype(int), log["mpc_iterations"][idx].astype(int), log["kf_status"][idx].astype(int)
    nan = np.full(n, np.nan)
    # the planner's status of each committed or failed plan: the log's rows where the count of plans changes
    pc = log["plans_committed"] if lt.size else np.zeros(0)
    ch = np.flatnonzero(np.diff(pc) != 0) + 1 if pc.size > 1 else np.zeros(0, int)
    pstat = {"status": log["plan_status"][ch].astype(int) if ch.size else np.zeros(0, int),
             "iterations": np.zeros(ch.size), "solve_ms": np.full(ch.size, np.nan)}
    rec = LoopRecord(t[keep], np.asarray(vr.x_true)[keep], x_est, np.asarray(vr.u)[keep], np.asarray(vr.payload)[keep], ref,
                     ms, mi, ks, nan, nan.copy(), kf_P_trace=nan.copy(), planner=pstat, kf_gate={}, qp_instances=[], plans=[],
                     precision={"companion": precision})
    extra = {"engagement_delay_s": shift, "cycles_engaged": int(eng.sum()), "cycles": log,
             "fallback_cycles": int((log["fallback"][eng] > 0).sum()) if eng.any() else 0}
    return rec, extra


if __name__ == "__main__":
    sys.exit(_vehicle_main(sys.argv[1], sys.argv[2]))
