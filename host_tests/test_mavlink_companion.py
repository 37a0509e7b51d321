"""sp_companion flies the test vehicle over MAVLink 2 (codegen/sim/mavlink_loop.py).

The companion is built through the companion CMake package (mavgen at build time); the vehicle
(codegen/sim/mavlink_vehicle.py, tested against PX4's behaviour in test_mavlink_vehicle.py) runs in
its own process.  Flights are lock-step on the vehicle's clock unless said otherwise, so two runs
with the same inputs are identical to the bit, which the spoofing and mission tests use: a
foreign packet or the route the mission took must change nothing at all.
"""
from __future__ import annotations

import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from codegen.generator import config as cfgmod  # noqa: E402
from codegen.generator.problem import derive  # noqa: E402
from codegen.generator.render import render_to_dir  # noqa: E402
from codegen.host import build as cbuild  # noqa: E402
from codegen.sim import mavlink_loop as ml  # noqa: E402
from codegen.sim import waypoints as wpmod  # noqa: E402
from codegen.sim.mavlink_vehicle import LinkFaults  # noqa: E402
from codegen.sim.module_loop import Event  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SANITIZED = bool(cbuild.sanitize_flags())
#: the sanitized pass (SP_SANITIZE=1) runs one flight with an ASan companion (the fault test); the
#: others exercise the same program on paths the plain pass covers
plain_only = pytest.mark.skipif(SANITIZED, reason="plain pass only (the sanitized pass flies test_link_faults)")
pytestmark = pytest.mark.slow    # flights of separate processes: the full suite, not the quick tier
KEY = bytes(range(1, 33))


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    cfg = cfgmod.load()
    problem = derive(cfg)
    d = tmp_path_factory.mktemp("mavlink")
    return {"cfg": cfg, "problem": problem, "gen": d / "gen", "build": d / "build",
            "wp": wpmod.builtin("square", 2.0)}


def fly(setup, duration=5.0, **kw):
    kw.setdefault("plant", "mujoco")
    kw.setdefault("build_dir", setup["build"])
    return ml.fly(setup["cfg"], duration, waypoints=kw.pop("waypoints", setup["wp"]), problem=setup["problem"],
                  gen_dir=setup["gen"], **kw)


@pytest.fixture(scope="module")
def base(setup):
    """The reference flight: 5 s of the square, no faults."""
    return fly(setup)


def test_the_mavlink_library_is_generated_at_build_time_not_committed(setup, base):
    """The companion's MAVLink headers come from pymavlink's mavgen in the build tree; none is in the repository."""
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert not [f for f in tracked if f.endswith("mavlink.h") or "mavlink_msg_" in f]
    gen = render_to_dir(setup["problem"], "float", setup["gen"])
    exe = ml.build(gen, setup["build"])
    header = exe.parent / "mavlink" / "common" / "mavlink_msg_set_attitude_target.h"
    assert "mavlink_msg_set_attitude_target_pack" in header.read_text()
    # and the program it built is the one that flew: it streamed one setpoint per estimate once engaged
    rec, info = base
    c = info["companion"]
    assert c["link"]["received"]["ODOMETRY"] == info["vehicle"]["link"]["sent"]["ODOMETRY"]


@plain_only
@pytest.mark.slow
def test_square_over_mavlink_within_1pp_of_the_python_loop(setup):
    """The issue's bar: the square at dt = 2 s on the MuJoCo plant, Delta_RMSE within 1 pp of the
    Python loop's (same plant, seed and float build).  Measured with the shipped default: -0.23 %
    over MAVLink, -0.38 % in the Python loop; the swing estimate's RMSE 0.0436 against 0.0429 rad
    (theta_l), 0.0407 against 0.0405 rad (phi_l)."""
    from codegen.workflows.simulate import run_case
    wp = setup["wp"]
    py = run_case(setup["cfg"], wp, plant="mujoco", precision="float", gen_dir=setup["gen"])
    mav = run_case(setup["cfg"], wp, plant="mujoco", precision="float", gen_dir=setup["gen"], through="mavlink",
                   build_dir=setup["build"])
    assert abs(mav["delta_rmse_pct"] - py["delta_rmse_pct"]) < 1.0
    for k in ("theta_l", "phi_l"):
        # the companion runs the same filter on the same samples (the vehicle's sensor model, seed 0):
        # its estimate differs only by float rounding in the frames (1e-3 rad is 40x below the RMSE)
        assert abs(mav["est_rmse"][k] - py["est_rmse"][k]) < 1e-3
    lk = mav["link"]
    assert lk["vehicle_received"]["SET_ATTITUDE_TARGET"] >= 100 * 20   # one per estimate while flying
    assert mav["mavlink"]["vehicle"]["failsafes"] == []


@plain_only
def test_mission_over_the_mission_protocol_flies_as_the_csv(setup, base):
    """The same waypoints uploaded by a GCS over the mission protocol (MISSION_COUNT, ITEM_INT on
    request, ACK) fly the same mission.  The only difference is the protocol's encoding of local x, y
    as int32 metres * 1e4 (at most 5e-5 m off per coordinate): the payload stays within 1e-4 m of
    the CSV's flight (measured 1.6e-5 m); a lost or misplaced waypoint would move it by metres."""
    rec, info = fly(setup, mission="mavlink")
    assert info["upload_ack"] == 0
    assert info["companion"]["missions"] == {"accepted": 1, "rejected": 0}
    assert np.abs(rec.payload - base[0].payload).max() < 1e-4


def _companion(setup, *args):
    gen = render_to_dir(setup["problem"], "float", setup["gen"])
    exe = ml.build(gen, setup["build"])
    port = ml.free_ports(1)[0]
    p = subprocess.Popen([str(exe), "--listen", f"127.0.0.1:{port}", "--quiet", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    _wait_bound(port, p)
    return p, port


def _wait_bound(port, proc, limit=30.0):
    """Return once the companion has bound its UDP port (a datagram sent before would be lost), read
    from the kernel's socket table (/proc/net/udp): not a sleep of a guessed length, which a loaded
    machine can outlast, nor a probe bind, which could take the port in the companion's place."""
    t_end = time.monotonic() + limit
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.communicate()
        rows = Path("/proc/net/udp").read_text().splitlines()[1:]
        if any(int(r.split()[1].split(":")[1], 16) == port for r in rows):
            return
        time.sleep(0.01)
    raise AssertionError(f"the companion did not bind 127.0.0.1:{port} within {limit:g} s")


@plain_only
def test_mission_with_a_global_frame_is_refused(setup):
    """MISSION_ITEM_INT in MAV_FRAME_GLOBAL: MISSION_ACK UNSUPPORTED_FRAME (mission protocol), the
    mission is not taken; a count beyond the capacity: NO_SPACE."""
    from pymavlink.dialects.v20 import common as m
    p, port = _companion(setup)
    try:
        conn = ml._gcs(port)
        conn.mav.mission_count_send(1, 191, 2, m.MAV_MISSION_TYPE_MISSION)
        req = conn.recv_match(type="MISSION_REQUEST_INT", blocking=True, timeout=3)
        assert req is not None and req.seq == 0
        conn.mav.mission_item_int_send(1, 191, 0, m.MAV_FRAME_GLOBAL, m.MAV_CMD_NAV_WAYPOINT, 0, 1, 1.0, 0, 0, 0,
                                       473977000, 85456000, 10.0, m.MAV_MISSION_TYPE_MISSION)
        ack = conn.recv_match(type="MISSION_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.type == m.MAV_MISSION_UNSUPPORTED_FRAME
        conn.mav.mission_count_send(1, 191, 5000, m.MAV_MISSION_TYPE_MISSION)
        ack = conn.recv_match(type="MISSION_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.type == m.MAV_MISSION_NO_SPACE
        conn.close()
    finally:
        p.terminate()
        p.communicate(timeout=10)


def _frames(sysid=1, compid=1):
    """One good frame, one with a flipped CRC byte, one of a message id the dialect does not have
    (its CRC_EXTRA is unknown), and a truncated one, all from the vehicle's ids."""
    from pymavlink.dialects.v20 import common as m
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    good = mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav)
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")   # msgid 60000: not in common.xml
    return bytes(good), bytes(bad), bytes(unknown), bytes(good[:-4])


def test_link_faults_loss_duplicates_reordering_outage_and_garbage(setup, base):
    """5 % loss both ways, 2 % duplicated, 2 % reordered, a 300 ms outage at t = 2 s, and malformed,
    bad-CRC and unknown frames injected: the mission completes without a failsafe (the outage is
    shorter than COM_OF_LOSS_T = 1 s), every bad frame is counted as what it is, and the payload stays
    within 7 cm of the fault-free flight.  Measured: 0.5 cm from the losses alone, 5.0 cm from the
    outage alone (PX4 flies the last setpoint it got for 0.3 s in the middle of a 2.5 m/s move, as
    it would), 5.2 cm with everything."""
    good, bad, unknown, trunc = _frames()

    def inject(ports):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for pkt, n in ((bad, 3), (unknown, 4), (trunc, 5)):
            for _ in range(n):
                s.sendto(pkt, ("127.0.0.1", ports["companion"]))
        s.close()

    faults = LinkFaults(loss_out=0.05, loss_in=0.05, duplicate=0.02, reorder=0.02, outage=(2.0, 0.3), seed=3)
    rec, info = fly(setup, faults=faults, before_vehicle=inject)
    c, v = info["companion"], info["vehicle"]
    assert v["failsafes"] == []
    assert c["link"]["bad_crc"] == 3 and c["link"]["unknown"] == 4 and c["link"]["malformed"] == 5
    f = v["link"]["faults"]
    assert f["outage_out"] > 0 and f["outage_in"] > 0 and f["lost_out"] > 0 and f["lost_in"] > 0
    # a duplicated or reordered estimate is not fused twice or backwards (ODOMETRY is a third of what
    # the vehicle sends: some of its duplicates and reorderings hit estimates)
    assert 0 < c["link"]["stale_estimates"] <= f["duplicated_out"] + f["reordered_out"]
    # the outage and the lost estimates: cycles without an estimate kept the setpoints coming
    assert c["cycles_without_estimate"] >= 25
    n = min(len(rec.t), len(base[0].t))
    dev = np.linalg.norm(rec.payload[:n] - base[0].payload[:n], axis=1).max()
    assert dev < 0.07, dev
    assert info["companion_exit"] == 0


@plain_only
def test_spoofed_packets_change_nothing(setup, base):
    """A second system (id 42) streams odometry and heartbeats to the companion: it accepts only
    the configured system, so the flight is identical to the bit.  Setpoints from system 42 to the
    vehicle: PX4 does not check a setpoint's sender (mavlink_receiver.cpp; only signing stops them),
    so unsigned the vehicle takes them (the deliberately unprotected variant); with signing on both
    ends they, and a spoofer using the vehicle's own ids towards the companion, are rejected, and the
    signed flight is again identical to the bit."""
    rec, info = fly(setup, spoof=("companion",))
    assert info["spoof_sent"] > 100 and info["companion"]["link"]["foreign"] > 50
    np.testing.assert_array_equal(rec.payload, base[0].payload)
    def setpoints(info):
        lk = info["link"]
        return lk["vehicle_received"]["SET_ATTITUDE_TARGET"], lk["companion_sent"]["SET_ATTITUDE_TARGET"]
    _, info_u = fly(setup, spoof=("setpoints",))
    got, sent = setpoints(info_u)
    # unsigned, the vehicle took the spoofer's setpoints as PX4 would.  Their number depends on the
    # run's wall time (the spoofer sends at 50 Hz of wall clock; the lock-step flight takes 2-4 s:
    # 48 taken in a 3 s run), and whether one changes the flight on when it lands: in lock-step
    # the companion's setpoint for the tick usually comes after it and overrides it
    assert got > sent + 10
    rec_s, info_s = fly(setup, spoof=("companion", "vehicle-ids", "setpoints"), signing_key=KEY)
    assert info_s["companion"]["link"]["signing"] == 1
    # signing checks first: every unsigned frame, the other system's and the false vehicle's, is a bad signature
    assert info_s["companion"]["link"]["bad_signature"] > 100
    # (the spoofer's setpoints come at 50 Hz of wall clock: 47-48 in a 3 s lock-step run; more than
    # 10 says the vehicle saw them and refused every one)
    assert info_s["vehicle"]["link"]["bad_signature"] > 10
    got, sent = setpoints(info_s)
    assert got == sent
    np.testing.assert_array_equal(rec_s.payload, base[0].payload)


@plain_only
def test_a_wrong_signing_key_never_flies(setup):
    """The vehicle signs with another key: the companion drops everything it sends (bad signature),
    never sees a heartbeat, never asks for OFFBOARD; the vehicle is never engaged."""
    with pytest.raises(ml.CompanionError, match="not armed in OFFBOARD"):
        fly(setup, duration=1.0, signing_key=KEY, vehicle_key=bytes(32), engage_timeout=3.0)


@plain_only
def test_position_loss_holds_the_plan_and_link_loss_ends_in_the_px4_failsafe(setup):
    """A 0.6 s position loss (ODOMETRY keeps coming with a growing variance, as PX4 sends it): the
    companion holds the plan (fallback 1) and recovers, no failsafe.  A 1.5 s outage of the link:
    PX4's offboard loss after COM_OF_LOSS_T (1 s) switches to Position; when the setpoints are back
    PX4 returns to OFFBOARD by itself and the companion engages again; at the end it hands back to Hold."""
    rec, info = fly(setup, duration=5.0, events=[Event(2.0, "pos_stale", 0.6)])
    assert info["vehicle"]["failsafes"] == []
    assert info["fallback_cycles"] > 30
    assert info["companion"]["link"]["positions_invalid"] > 30
    assert np.all(np.isfinite(rec.payload))
    rec, info = fly(setup, duration=6.0, faults=LinkFaults(outage=(2.0, 1.5)))
    fs = info["vehicle"]["failsafes"]
    assert len(fs) == 1 and 2.9 < fs[0][0] < 3.2, fs
    navs = [t[1] for t in info["vehicle"]["transitions"]]
    i = navs.index(2)                       # POSCTL (the failsafe), then back to OFFBOARD (14), then the
    assert 14 in navs[i:] and navs[-1] == 4  # companion's hand-back to Hold (AUTO_LOITER, 4) at the end
    # the companion saw no heartbeat of Position mode (lost in the outage): it flew on, holding its
    # plan through the outage (fallback 1), and PX4 took its setpoints again
    assert info["fallback_cycles"] > 100 and info["companion_exit"] == 0


@plain_only
def test_estimator_reset_moves_the_frame_not_the_payload(setup, base):
    """The estimator's position jumps by (1, -0.5, 0.2) m at t = 2 s: one step of ODOMETRY's reset
    counter, no delta (MAVLink has none).  The companion takes the delta as the sample's jump against
    its filter's prediction and moves filter, plans and mission into the new frame: the payload's
    true path stays within 6 cm of the reset-free flight.  The delta's error is about one sample's
    noise (7 mm horizontal, 14 mm vertical): measured 2.4 cm; without the move the payload would be
    sent 1.1 m away."""
    rec, info = fly(setup, events=[Event(2.0, "pos_reset", [1.0, -0.5, 0.2])])
    assert info["companion"]["controller"]["resets_handled"] == 1
    n = min(len(rec.t), len(base[0].t))
    dev = np.linalg.norm(rec.payload[:n] - base[0].payload[:n], axis=1).max()
    assert dev < 0.06, dev


@plain_only
def test_reset_while_the_position_is_unusable_moves_the_frame_by_the_reported_jump(setup):
    """The position goes stale at 1.7 s for 0.6 s (its variance grows: unusable from about 1.9 s)
    and the estimator resets by (1, -0.5, 0.2) m at 2.1 s, inside that: the reset's sample has no
    usable position to take the jump from the filter's prediction.  The companion takes it from the
    reported positions (PX4 keeps reporting the dead-reckoned one, continuous but for the reset):
    the reset sample's less the previous one carried by its velocity.  The payload's path stays
    within 6 cm of the same stale flight without the reset (the bound of the test above): measured
    4.2 cm, the delta's error being that of a difference of two noisy samples.  Before, the reset was latched with no move and the 1.1 m jump fused as a measurement
    once the position was usable again: 2.24 m from the reset-free flight."""
    stale = Event(1.7, "pos_stale", 0.6)
    ref, _ = fly(setup, events=[stale])
    rec, info = fly(setup, events=[stale, Event(2.1, "pos_reset", [1.0, -0.5, 0.2])])
    assert info["companion"]["controller"]["resets_handled"] == 1
    assert info["companion"]["link"]["positions_invalid"] > 20
    n = min(len(rec.t), len(ref.t))
    dev = np.linalg.norm(rec.payload[:n] - ref.payload[:n], axis=1).max()
    assert dev < 0.06, dev


def _yaw(log):
    w, x, y, z = (log[k] for k in ("q_w", "q_x", "q_y", "q_z"))
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@plain_only
def test_heading_reset_turns_the_held_heading_with_the_estimate(setup, base):
    """The estimator's heading jumps by 0.2 rad at t = 2 s (the vehicle does not turn): the companion
    turns its held heading by the jump of the reported yaw, as the module does with PX4's
    delta_heading, so the setpoint's yaw steps by 0.2 rad (to the attitude noise, 3 mrad per
    sample: 0.012 rad is 3 sigma of a difference) and the vehicle keeps its physical heading."""
    rec, info = fly(setup, events=[Event(2.0, "heading_reset", 0.2)])
    assert info["companion"]["controller"]["resets_handled"] == 1
    log = info["cycles"]
    yaw = np.unwrap(_yaw(log))
    k = int(np.argmax(log["resets_handled"] > 0))        # the cycle that saw the reset
    before = yaw[k - 19:k].mean()
    after = yaw[k + 1:k + 20].mean()
    assert abs((after - before) - 0.2) < 0.012, after - before
    assert np.all(np.isfinite(rec.payload))


@plain_only
@pytest.mark.slow
def test_real_time_flies_the_lock_step_mission(setup, base):
    """The same 5 s in real time (wall clock, the vehicle paced by time.monotonic), compared with the
    lock-step flight on what the machine's load cannot change:

    - it completes: the companion exits 0 having flown every cycle engaged to the end, PX4 sees no
      failsafe (no setpoint gap reached COM_OF_LOSS_T, 1 s), and the link delivered every frame
      whole and in order (nothing malformed, no estimate stale or out of order);
    - every status is one the headers declare, every filter step OK, every plan committed;
    - the payload passes the same waypoints in the same order (its closest approach to each
      waypoint of the flown window comes in the waypoints' order), as close as in lock-step to within
      the path's bound below;
    - its path, on the mission clock (the vehicle's ticks re-timed to the companion's engagement,
      interpolated onto the lock-step grid), is within v_max tau of the lock-step path.  Timing only
      moves when a command takes effect: a setpoint takes effect up to one tick (10 ms: the phase
      of the engagement within the vehicle's tick) plus its lateness after the lock-step one, and a
      path delayed by tau is at most v_max tau from the original, v_max the payload's peak speed
      (4.0 m/s on the square).  The lateness is measured in this run, not assumed: the largest
      setpoint gap beyond the tick and the largest estimate-to-setpoint latency.  Measured on an
      idle machine: 1.8 cm against a bound of 6.0 cm (tau 15 ms).  Without the re-timing the two
      paths differ by up to v_max x 10 ms anyway (5.0 cm measured), which is why a fixed
      centimetre bound failed on a busy machine.
    """
    from codegen.sim.mavlink_vehicle import MavlinkVehicle
    from codegen.workflows.campaign import known_statuses
    rec, info = fly(setup, lockstep=False)
    ref, ref_info = base
    c, v = info["companion"], info["vehicle"]
    dt = MavlinkVehicle.DT
    # completes
    assert info["companion_exit"] == 0 and v["failsafes"] == []
    assert rec.t[0] < dt and rec.t[-1] > 5.0 - dt, (rec.t[0], rec.t[-1])
    assert info["cycles_engaged"] >= 5.0 / dt - 1
    assert all(c["link"][k] == 0 for k in ("bad_crc", "unknown", "malformed", "foreign", "stale_estimates")), c["link"]
    # statuses
    known = known_statuses(setup["cfg"], "float")
    for comp, codes in (("kf", rec.kf_status), ("mpc", rec.mpc_status), ("planner", rec.planner["status"])):
        assert {str(int(s)) for s in codes} <= set(known[comp]), (comp, np.unique(codes))
    assert np.all(rec.kf_status == 0)
    assert rec.planner["status"].size >= 4 and np.all(rec.planner["status"] == 0)
    # the same waypoints in the same order
    wp = setup["wp"]

    flown = wp[(wp[:, 0] > 0) & (wp[:, 0] <= 5.0)]

    def passes(r):
        d = np.linalg.norm(r.payload[:, None, :] - flown[None, :, 1:4], axis=2)
        return d.min(axis=0), r.t[d.argmin(axis=0)]
    (closest_ls, when_ls), (closest_rt, when_rt) = passes(ref), passes(rec)
    assert flown.shape[0] >= 2 and np.all(np.diff(when_ls) > 0) and np.all(np.diff(when_rt) > 0), (when_ls, when_rt)
    # the path, on the mission clock
    inside = (ref.t >= rec.t[0]) & (ref.t <= rec.t[-1])
    p_rt = np.column_stack([np.interp(ref.t[inside], rec.t, rec.payload[:, i]) for i in range(3)])
    dev = np.linalg.norm(p_rt - ref.payload[inside], axis=1).max()
    v_max = np.linalg.norm(np.gradient(ref.payload, ref.t, axis=0), axis=1).max()
    gaps = np.asarray(info["setpoint_gaps_s_all"])
    late = max(gaps.max() - dt, max(info["latency_s_all"]), 0.0)
    tau = dt + late
    print(f"real time: path {dev * 100:.2f} cm from lock-step, bound {v_max * tau * 100:.2f} cm "
          f"(v_max {v_max:.2f} m/s, tau {tau * 1e3:.1f} ms: largest gap {gaps.max() * 1e3:.1f} ms, "
          f"latency {max(info['latency_s_all']) * 1e3:.1f} ms)")
    assert dev < v_max * tau, (dev, v_max, tau)
    assert np.all(np.abs(closest_rt - closest_ls) < v_max * tau), (closest_rt, closest_ls)


@plain_only
@pytest.mark.slow
def test_threads_under_thread_sanitizer(setup):
    """The companion's main loop and planner thread under ThreadSanitizer: 3 s of flight, no report."""
    rec, info = fly(setup, duration=3.0, sanitize="thread", build_dir=setup["build"] / "tsan")
    assert "ThreadSanitizer" not in info["companion_stderr"], info["companion_stderr"][-3000:]
    assert info["companion_exit"] == 0
    assert info["companion"]["controller"]["plans_committed"] >= 3
