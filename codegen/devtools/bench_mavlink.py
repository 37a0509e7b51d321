"""`python -m codegen bench mavlink`: sp_companion flying the test vehicle in real time over UDP.

A long flight (default 600 s) around the square, the vehicle paced by the wall clock: the latency
from the sending of each ODOMETRY to the reception of the SET_ATTITUDE_TARGET that used it (the
vehicle's wall clock: UDP both ways, the companion's filter, MPC and send), the setpoint intervals
on the vehicle's 10 ms ticks (a cycle without a setpoint is an interval above one tick), the
companion's CPU use (getrusage over its lifetime) and the messages each way.  No peer runs beside
it: the bars are the issue's (p99 <= 2 ms, no 10 ms cycle without a setpoint), measured on this
machine with the vehicle's Python process sharing its cores.  Beside it, when rt-tests is
installed, cyclictest measures the machine's own wake-up latency of a SCHED_FIFO thread over the
same minutes: the floor under "not one cycle without a setpoint" on this machine.
"""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time

import numpy as np

from ..generator import config as cfgmod
from ..sim import mavlink_loop
from ..sim.closedloop import square_waypoints


def _start_cyclictest(duration: float):
    """The machine's own scheduling latency over the same minutes, by a tool nobody here wrote:
    cyclictest (rt-tests) with one SCHED_FIFO 50 thread, memory locked, waking every 1 ms.  None
    when it is not installed (`apt-get install rt-tests`)."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    return subprocess.Popen([exe, "-m", "-p", "50", "-t", "1", "-i", "1000", "-D", str(int(round(duration))),
                             "-h", "60000", "-q"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)


def _cyclictest_result(proc) -> dict | None:
    """cyclictest's histogram (-h, 1 us bins, the last line of counts is the overflow) summarized."""
    if proc is None:
        return None
    out, _ = proc.communicate()
    n = over5 = over10 = 0
    worst = None
    for line in out.splitlines():
        if line.startswith("# Max Latencies:"):
            worst = int(line.split(":")[1].split()[0])
        elif line.startswith("# Histogram Overflows:"):
            over5 += int(line.split(":")[1].split()[0])
            over10 += int(line.split(":")[1].split()[0])
        elif line and not line.startswith("#"):
            us, cnt = (int(v) for v in line.split()[:2])
            n += cnt
            over5 += cnt if us > 5000 else 0
            over10 += cnt if us > 10000 else 0
    return {"wakeups": n, "over_5ms": over5, "over_10ms": over10, "max_us": worst}


def main(args) -> int:
    cfg = cfgmod.load(args.config) if args.config else cfgmod.load()
    duration = float(args.duration or 600.0)
    spacing = 2.5
    wp = square_waypoints(spacing, steps=int(duration / spacing) + 1)
    print(f"bench mavlink: {duration:.0f} s of the square in real time (sp_companion, float build, MuJoCo vehicle) ...",
          flush=True)
    t0 = time.time()
    cyc = _start_cyclictest(duration + 10.0)   # the flight's setup and hand-back included
    # the control loop as it runs on a companion computer: SCHED_FIFO, memory locked (--rt-priority)
    rec, info = mavlink_loop.fly(cfg, duration, waypoints=wp, plant="mujoco", precision="float", lockstep=False,
                                 extra_args=("--rt-priority", "50"))
    wall = time.time() - t0
    if cyc is not None and cyc.poll() is None:
        cyc.send_signal(signal.SIGINT)             # it prints its histogram on SIGINT too
    machine = _cyclictest_result(cyc)
    vs, c, lk = info["vehicle"], info["companion"], info["link"]
    lat = np.asarray(info["latency_s_all"], float) * 1e3
    gaps = np.asarray(info["setpoint_gaps_s_all"], float) * 1e3
    q = lambda a, p: float(np.percentile(a, p)) if a.size else None  # noqa: E731
    out = {
        "duration_s": duration, "wall_s": wall, "setpoints_received": lk["vehicle_received"].get("SET_ATTITUDE_TARGET", 0),
        "odometry_sent": lk["vehicle_sent"].get("ODOMETRY", 0),
        "latency_ms": {"n": int(lat.size), "median": q(lat, 50), "p90": q(lat, 90), "p99": q(lat, 99),
                       "p99.9": q(lat, 99.9), "max": float(lat.max()) if lat.size else None},
        "setpoint_interval_ms": {"n": int(gaps.size), "median": q(gaps, 50), "max": float(gaps.max()) if gaps.size else None,
                                 "intervals_over_10.5ms": int(np.sum(gaps > 10.5))},
        # a cycle without a setpoint: an ODOMETRY sent in OFFBOARD whose setpoint did not come within 10 ms
        "cycles": {"odometry_in_offboard": vs["info"]["odometry_in_offboard"],
                   "without_setpoint_within_10ms": vs["info"]["odometry_in_offboard"] - vs["info"]["odometry_answered_within_cycle"]},
        "companion": {"cpu_fraction": c["cpu_fraction"], "cpu_s": c["cpu_s"], "wall_s": c["wall_s"],
                      "estimate_to_setpoint_us": c["estimate_to_setpoint_us"], "cycles": c["cycles"],
                      "cycles_without_estimate": c["cycles_without_estimate"], "setpoint_gap_max_us": c["setpoint_gap_max_us"],
                      "socket_wait_us": c.get("socket_wait_us")},
        "messages": {k: lk[k] for k in ("vehicle_sent", "vehicle_received", "companion_sent", "companion_received")},
        "failsafes": vs["failsafes"], "payload_finite": bool(np.all(np.isfinite(rec.payload))),
        "machine_cyclictest": machine,
    }
    L = out["latency_ms"]
    G = out["setpoint_interval_ms"]
    print(f"  latency ODOMETRY -> SET_ATTITUDE_TARGET (vehicle's wall clock, {L['n']} samples): median {L['median']:.3f} ms, "
          f"p90 {L['p90']:.3f}, p99 {L['p99']:.3f}, p99.9 {L['p99.9']:.3f}, max {L['max']:.3f} ms  (bar: p99 <= 2 ms)")
    C = out["cycles"]
    print(f"  cycles: {C['odometry_in_offboard']} ODOMETRY sent in OFFBOARD, {C['without_setpoint_within_10ms']} without "
          f"their setpoint within 10 ms  (bar: 0); setpoint intervals at the vehicle max {G['max']:.1f} ms "
          f"({G['intervals_over_10.5ms']} over 10.5 ms: the vehicle's own Python loop late)")
    print(f"  sp_companion: CPU {100 * c['cpu_fraction']:.2f} % of one core ({c['cpu_s']:.1f} s in {c['wall_s']:.0f} s), "
          f"estimate -> setpoint inside it: median {c['estimate_to_setpoint_us']['median']:.0f} us, "
          f"p99 {c['estimate_to_setpoint_us']['p99']:.0f} us")
    w = c.get("socket_wait_us") or {}
    print(f"  sp_companion's wake-up (a datagram's kernel arrival to its read, SCHED_FIFO): max {w.get('max', 0) / 1e3:.2f} ms, "
          f"{w.get('over_5ms')} over 5 ms, {w.get('over_10ms')} over 10 ms")
    if machine is not None:
        print(f"  the machine in the same minutes (cyclictest, SCHED_FIFO 50, 1 ms): {machine['over_10ms']} of "
              f"{machine['wakeups']} wake-ups over 10 ms late, {machine['over_5ms']} over 5 ms, worst "
              f"{machine['max_us'] / 1e3:.1f} ms: a real-time thread cannot do better here")
    else:
        print("  (cyclictest not installed: `apt-get install rt-tests` measures the machine's own wake-up latency beside it)")
    print(f"  failsafes: {vs['failsafes'] or 'none'}; wall {wall:.0f} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json}")
    return 0
