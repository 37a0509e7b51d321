"""The MAVLink test vehicle (codegen/sim/mavlink_vehicle.py) behaves as PX4 does for the messages an
offboard companion uses; each test names the behaviour and docs/notes/mavlink_vehicle.md cites PX4's
source for it.  Most tests drive the vehicle in lock-step from a pymavlink client that answers the
vehicle's clock socket (deterministic: the vehicle's clock only advances when the client says so);
the MAVSDK test runs it in real time against a client nobody here wrote."""
from __future__ import annotations

import asyncio
import hashlib
import socket
import struct
import threading
import time

import os

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from scipy.spatial.transform import Rotation

from codegen.sim import mavlink_vehicle as mv
from codegen.sim.module_loop import Event, T_of

pytestmark = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                                reason="the vehicle is Python only, nothing the sanitized pass instruments: the plain pass runs it")

KEY = bytes(range(32))
NAV_POSCTL, NAV_LOITER, NAV_LAND, NAV_OFFBOARD = 2, 4, 18, 14


_Cap = mv._Capture    # a file-like sink for pymavlink's encoder


class Client:
    """A companion stand-in: a pymavlink endpoint on an ephemeral port plus the clock socket of
    lock-step; `script(c, k, t_s, msgs)` runs once per vehicle tick before the clock reply."""

    def __init__(self, cfg, problem, *, sysid=255, compid=190, key=None, lockstep=True, **vkw):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.clock = None
        if lockstep:
            self.clock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.clock.bind(("127.0.0.1", 0))
        self.veh = mv.MavlinkVehicle(cfg, problem=problem, bind=("127.0.0.1", 0), companion=self.sock.getsockname(),
                                     lockstep=self.clock.getsockname() if lockstep else None, signing_key=key, **vkw)
        self.vaddr = self.veh.sock.getsockname()
        self.cap = _Cap()
        self.mav = mavlink2.MAVLink(self.cap, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - mv.SIGN_EPOCH) * 1e5)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.raw = []            # (t_s, raw bytes) of everything received
        self.msgs = []           # (t_s, message)
        self.error = None
        self.result = None

    def send(self, msg):
        self.mav.send(msg)
        for b in self.cap.buf:
            self.sock.sendto(b, self.vaddr)
        self.cap.buf.clear()

    def command(self, cmd, *p, target=(1, 1)):
        p = list(p) + [0.0] * (7 - len(p))
        self.send(self.mav.command_long_encode(target[0], target[1], cmd, 0, *p))

    def attitude(self, q=(1.0, 0.0, 0.0, 0.0), thrust=0.5, mask=7, t_ms=0, target=(1, 1)):
        self.send(self.mav.set_attitude_target_encode(t_ms, target[0], target[1], mask, list(q), 0, 0, 0, thrust))

    def drain(self, t_s):
        out = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except BlockingIOError:
                break
            for pkt in mv.split_packets(data):
                self.raw.append((t_s, pkt))
                for m in self.parser.parse_buffer(pkt) or []:
                    out.append(m)
                    self.msgs.append((t_s, m))
        return out

    def run(self, duration, script, engage_timeout=20.0, expect_error=False):
        def target():
            try:
                self.result = self.veh.run(duration, engage_timeout=engage_timeout)
            except mv.VehicleError as e:
                self.error = e
        th = threading.Thread(target=target, daemon=True)
        th.start()
        self.clock.settimeout(0.2)
        while th.is_alive():
            try:
                data, addr = self.clock.recvfrom(64)
            except socket.timeout:
                continue
            magic, seq, t_us = struct.unpack("<IIQ", data)
            assert magic == mv.CLOCK_REQ
            msgs = self.drain(t_us / 1e6)
            script(self, seq, t_us / 1e6, msgs)
            self.clock.sendto(struct.pack("<IIQ", mv.CLOCK_REP, seq, t_us), addr)
        th.join()
        if not expect_error and self.error is not None:
            raise self.error
        self.drain(None)
        return self.result if self.result is not None else self.veh.result()

    def of(self, name):
        return [(t, m) for t, m in self.msgs if m.get_type() == name]

    def acks(self, command=None):
        return [(t, m.command, m.result) for t, m in self.of("COMMAND_ACK") if command is None or m.command == command]

    def close(self):
        self.sock.close()
        if self.clock is not None:
            self.clock.close()


@pytest.fixture
def client(default_cfg, problem):
    made = []

    def make(**kw):
        c = Client(default_cfg, problem, **kw)
        made.append(c)
        return c
    yield make
    for c in made:
        c.close()


def engage_script(at=0.05, stream_until=np.inf, restart_at=np.inf, thrust=0.5, stamp=True):
    """Arm in Hold at `at`, stream level set points at the hover thrust every tick (stamped with
    the latest ODOMETRY's time), ask for OFFBOARD one tick later; stop streaming at stream_until
    (vehicle time), resume at restart_at."""
    state = {"odom_ms": 0, "armed": False, "offboard": False}

    def script(c, k, t, msgs):
        for m in msgs:
            if m.get_type() == "ODOMETRY":
                state["odom_ms"] = m.time_usec // 1000
            if m.get_type() == "COMMAND_ACK" and m.result == 0:
                state["armed" if m.command == 400 else "offboard"] = True
        if at < t < stream_until or t >= restart_at:
            c.attitude(thrust=thrust, t_ms=state["odom_ms"] if stamp else 0)
        if t >= at - 1e-9 and round((t - at) / 0.01) % 5 == 0:      # retried until acknowledged (a lossy link)
            if not state["armed"]:
                c.command(400, 1)
            elif not state["offboard"] and t >= at + 0.05 - 1e-9:
                c.command(176, 1, 6)
    return script


# ---- the attitude conversion (an independent implementation; scipy checks it) ----
def test_attitude_conversion_round_trip(problem):
    """SET_ATTITUDE_TARGET q is body FRD -> local NED (mavlink_receiver.cpp copies it to q_d); the
    vehicle turns it into the plant's (theta, phi) in W through T_of(heading) and F through the hover
    throttle.  Round trip and an independent check: scipy rotates -z_FRD into NED, which must be
    T (thrust direction of Ry(theta) Rx(phi) in W)."""
    rng = np.random.default_rng(1)
    F0 = float(problem.model.u_hover[2])
    for _ in range(200):
        psi_f, yaw = rng.uniform(-np.pi, np.pi, 2)
        theta, phi = rng.uniform(-0.6, 0.6, 2)
        q = mv.attitude_of_tilt(psi_f, yaw, theta, phi)
        th2, ph2, yaw2 = mv.tilt_of_attitude(psi_f, q)
        # float64 round trip: 1e-9 rad is far above its rounding (1e-15) and far below any error
        assert abs(th2 - theta) < 1e-9 and abs(ph2 - phi) < 1e-9
        assert abs(np.angle(np.exp(1j * (yaw2 - yaw)))) < 1e-9
        r = Rotation.from_quat([q[1], q[2], q[3], q[0]])            # scipy: scalar last
        t_ned = r.apply([0.0, 0.0, -1.0])
        assert np.allclose(t_ned, T_of(psi_f) @ mv.thrust_dir_model(theta, phi), atol=1e-12)
        u = mv.command_of_setpoint(psi_f, q, 0.55, 0.5, F0)
        assert abs(u[2] - 0.55 / 0.5 * F0) < 1e-12
    # level at any heading: theta = phi = 0
    q = mv.attitude_of_tilt(0.7, 2.0, 0.0, 0.0)
    assert np.allclose(mv.tilt_of_attitude(0.7, q)[:2], 0.0, atol=1e-12)


# ---- heartbeat, modes, arming ----
def test_heartbeat_and_arming_rules(client):
    """HEARTBEAT.hpp: QUADROTOR, PX4, base_mode/custom_mode/system_status; Commander's arming and
    mode rules (UserModeIntention, modeCheck), and the command target check (mavlink_receiver)."""
    c = client()
    steps = {0.10: lambda: c.command(176, 1, 6),            # OFFBOARD while disarmed: accepted
             0.20: lambda: c.command(400, 1),               # arm in OFFBOARD without a signal: rejected
             0.30: lambda: c.command(176, 1, 4, 3),         # Hold
             0.40: lambda: c.command(400, 2),               # param1 neither 0 nor 1
             0.50: lambda: c.command(400, 1, target=(7, 1)),  # another system: FAILED
             0.60: lambda: c.command(400, 1),               # arm in Hold: accepted
             0.70: lambda: c.command(176, 1 | 128, 6),      # OFFBOARD armed without a signal: rejected
             0.80: lambda: c.command(400, 0),               # disarm in the air: rejected
             0.90: lambda: c.command(31999, 0),             # unknown command
             1.00: lambda: c.command(176, 1, 2),            # ALTCTL armed without RC: rejected
             2.30: lambda: c.command(400, 0, 21196)}        # forced disarm: accepted

    def script(c_, k, t, msgs):
        for ts, f in steps.items():
            if abs(t - ts) < 1e-6:
                f()
    c.run(5.0, script, engage_timeout=2.5, expect_error=True)
    acks = [(cmd, res) for _, cmd, res in c.acks()]
    assert acks == [(176, 0), (400, 1), (176, 0), (400, 3), (400, 4), (400, 0), (176, 1), (400, 1), (31999, 3),
                    (176, 1), (400, 0)]
    hb = c.of("HEARTBEAT")
    assert len(hb) == 3                    # t = 0, 1, 2 s at 1 Hz over 2.5 s of vehicle time
    for t, m in hb:
        assert (m.type, m.autopilot) == (2, 12)
    t0, m0 = hb[0]
    assert (m0.base_mode, m0.custom_mode, m0.system_status) == (1 | 4 | 8 | 16, (4 << 16) | (3 << 24), 3)
    _, m1 = hb[1]                          # armed in Hold (t = 1 s)
    assert (m1.base_mode, m1.custom_mode, m1.system_status) == (1 | 4 | 8 | 16 | 128, (4 << 16) | (3 << 24), 4)
    assert c.veh.counts["wrong_target"] == 1


@pytest.mark.parametrize("act, nav", [(0, NAV_POSCTL), (5, NAV_LOITER), (4, NAV_LAND)])
def test_offboard_signal_and_failsafe(client, act, nav):
    """offboardCheck.cpp: OFFBOARD needs an offboard_control_mode newer than COM_OF_LOSS_T;
    failsafe.cpp: on loss, COM_OBL_RC_ACT (0 Position, 4 Land, 5 Hold) and back to OFFBOARD when the
    signal returns (the mode fallback clears with its condition)."""
    c = client(params={"COM_OBL_RC_ACT": act})
    res = c.run(4.0, engage_script(stream_until=1.5, restart_at=3.5), engage_timeout=5.0)
    assert [(cmd, r) for _, cmd, r in c.acks()] == [(400, 0), (176, 0)]
    tr = [(nav_, reason) for t, nav_, armed, reason in res.transitions]
    navs = [n for i, (n, _) in enumerate(tr) if i == 0 or n != tr[i - 1][0]]
    assert navs[navs.index(NAV_OFFBOARD):][:3] == [NAV_OFFBOARD, nav, NAV_OFFBOARD]
    t_fs = res.failsafes[0][0]
    # the last set point, sent at tick 1.49 s, is read at the next tick (1.50 s); loss once
    # now >= last + COM_OF_LOSS_T (1.0 s): at 2.50 s
    assert abs((t_fs + res.info["t_engage_s"]) - 2.50) < 1e-6, t_fs
    hb = [m for t, m in c.of("HEARTBEAT") if t is not None and 2.6 < t < 3.4]
    main, sub = mv.CUSTOM_OF_NAV[nav]
    assert hb and all(m.custom_mode == (main << 16 | sub << 24) and m.system_status == 5 for m in hb)
    assert res.nav_state[-1] == NAV_OFFBOARD


def test_offboard_refused_for_setpoints_to_another_system(client):
    """mavlink_receiver.cpp: SET_ATTITUDE_TARGET counts only for target_system in {own, 0} and
    target_component in {own, 0}: set points for system 2 give no offboard signal."""
    c = client()

    def script(c_, k, t, msgs):
        if abs(t - 0.05) < 1e-6:
            c_.command(400, 1)
        if t > 0.05:
            c_.attitude(target=(2, 1))
        if abs(t - 0.3) < 1e-6:
            c_.command(176, 1 | 128, 6)
    c.run(1.0, script, engage_timeout=0.5, expect_error=True)
    assert [(cmd, r) for _, cmd, r in c.acks()] == [(400, 0), (176, 1)]
    assert c.veh.counts["ignored_setpoints"] > 0 and c.veh.last_ocm is None


def test_message_interval_changes_the_rate(client):
    """SET_MESSAGE_INTERVAL (mavlink_receiver.cpp): interval in us, -1 off, 0 the default
    (ODOMETRY 30 Hz in PX4's onboard mode, mavlink_main.cpp); an unknown stream is FAILED."""
    c = client()
    # sent one tick early: the vehicle reads a tick's datagrams at the start of the next one
    steps = {0.99: lambda: c.command(511, 331, 10000), 1.99: lambda: c.command(511, 331, -1),
             2.99: lambda: c.command(511, 331, 0), 3.5: lambda: c.command(511, 9999, 1000)}

    def script(c_, k, t, msgs):
        for ts, f in steps.items():
            if abs(t - ts) < 1e-6:
                f()
    c.run(5.0, script, engage_timeout=4.0, expect_error=True)
    t_odom = np.array([m.time_usec / 1e6 for _, m in c.of("ODOMETRY")])

    def count(a, b):
        return int(np.sum((t_odom >= a - 1e-9) & (t_odom < b - 1e-9)))
    # 30 Hz on 100 Hz ticks: 30 in a second (the schedule carries the fraction); 100 Hz: one a tick
    assert count(0.0, 1.0) == 30 and count(1.0, 2.0) == 100 and count(2.0, 3.0) == 0 and count(3.0, 4.0) == 30
    assert [(cmd, r) for _, cmd, r in c.acks()] == [(511, 0)] * 3 + [(511, 4)]


def test_timesync(client):
    """mavlink_timesync.cpp: a request (tc1 = 0) is answered with tc1 = now [ns] and ts1 echoed;
    in onboard mode PX4 sends its own requests at 10 Hz (TIMESYNC stream)."""
    c = client()

    def script(c_, k, t, msgs):
        if abs(t - 0.5) < 1e-6:
            c_.send(c_.mav.timesync_encode(0, 123456789))
        for m in msgs:                 # answer the vehicle's requests
            if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                c_.send(c_.mav.timesync_encode(int(t * 1e9) + 1, m.ts1))   # tc1 > 0: a reply
    res = c.run(3.0, script, engage_timeout=2.0, expect_error=True)
    replies = [(t, m) for t, m in c.of("TIMESYNC") if m.tc1 != 0]
    assert len(replies) == 1 and replies[0][1].ts1 == 123456789 and replies[0][1].tc1 == 510_000_000   # read at the tick after 0.5 s
    reqs = [m for t, m in c.of("TIMESYNC") if m.tc1 == 0 and m.ts1 < 2_000_000_000]
    assert len(reqs) == 20                 # 10 Hz over 2 s of vehicle time
    assert res.info["timesync"]["replies"] >= 19


def test_signing(client):
    """mavlink_sign_control.cpp + the MAVLink C library: with a key, everything sent is signed;
    unsigned or wrongly signed packets are rejected (and counted) except RADIO_STATUS, ADSB_VEHICLE,
    COLLISION."""
    c = client(key=KEY)
    other = mavlink2.MAVLink(_Cap(), srcSystem=255, srcComponent=190)
    other.signing.secret_key = bytes(32)
    other.signing.sign_outgoing = True
    other.signing.timestamp = int((time.time() - mv.SIGN_EPOCH) * 1e5)
    plain = mavlink2.MAVLink(_Cap(), srcSystem=255, srcComponent=190)

    def raw(m, msg):
        m.send(msg)
        b = m.file.buf.pop()
        c.sock.sendto(b, c.vaddr)

    def script(c_, k, t, msgs):
        if abs(t - 0.1) < 1e-6:
            raw(plain, plain.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))     # unsigned arm
            raw(other, other.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))     # another key
            raw(plain, plain.radio_status_encode(200, 180, 100, 0, 0, 0, 0))              # allowed unsigned
        if abs(t - 0.3) < 1e-6:
            c_.command(400, 1)                                                             # signed: accepted
    c.run(1.0, script, engage_timeout=0.6, expect_error=True)
    assert [(cmd, r) for _, cmd, r in c.acks()] == [(400, 0)]
    assert c.veh.counts["bad_signature"] == 2 and c.veh.counts["received"]["RADIO_STATUS"] == 1
    assert c.veh.armed
    # everything the vehicle sent is signed with the key (SHA-256 of key + frame, first 6 bytes)
    assert c.raw and all(p[2] & 1 and hashlib.sha256(KEY + p[:-6]).digest()[:6] == p[-6:] for _, p in c.raw)


# ---- the fault layer ----
def test_fault_layer_loss_rate_and_outage():
    """LinkFaults: loss per direction within a binomial bound for its seed; an outage passes
    nothing either way; duplicates and reordering change count and order only."""
    n, p = 20000, 0.05
    fl = mv.FaultLayer(mv.LinkFaults(loss_out=p, loss_in=0.2, seed=3))
    out = sum(len(fl.apply("out", b"x", 0.0)) for _ in range(n))
    inn = sum(len(fl.apply("in", b"x", 0.0)) for _ in range(n))
    for got, pp in ((out, p), (inn, 0.2)):     # 4.5 sigma: a false alarm once in 150000 runs
        lost = n - got
        assert abs(lost - n * pp) < 4.5 * np.sqrt(n * pp * (1 - pp)), (lost, n * pp)
    fl = mv.FaultLayer(mv.LinkFaults(outage=(1.0, 0.3), seed=0))
    for t in np.arange(0.0, 2.0, 0.01):
        for d in ("out", "in"):
            assert (len(fl.apply(d, b"x", float(t))) == 0) == (1.0 <= t < 1.3)
    fl = mv.FaultLayer(mv.LinkFaults(duplicate=0.1, reorder=0.1, seed=1))
    got = []
    for i in range(2000):
        got += fl.apply("out", bytes([i % 256, i // 256]), 0.0)
    ids = [b[0] + 256 * b[1] for b in got]
    assert set(ids) >= set(range(1999)) and len(ids) > 2000 and ids != sorted(ids)


def test_outage_in_flight_blocks_both_ways(client):
    """An outage of 0.3 s in mission time: no ODOMETRY stamped inside it reaches the client, and
    the set points sent meanwhile are dropped (1 s of COM_OF_LOSS_T is not reached: no failsafe)."""
    c = client(faults=mv.LinkFaults(outage=(0.5, 0.3)))
    res = c.run(1.5, engage_script(), engage_timeout=2.0)
    t0 = res.info["t_engage_s"]
    tm = np.array([m.time_usec / 1e6 - t0 for _, m in c.of("ODOMETRY")])
    assert not np.any((tm >= 0.5 - 1e-9) & (tm < 0.8 - 1e-9)) and np.any(tm > 0.8)
    assert res.link["dropped_in"] == 30 and res.failsafes == []     # one set point a tick for 0.3 s
    assert max(res.setpoint_gaps_s) == pytest.approx(0.31, abs=1e-9)


# ---- flight, records, lock-step determinism ----
def test_hover_record_latency_and_determinism(client):
    """Lock-step: two runs with the same seed (sensor noise, 5 % loss both ways) give identical
    records; set point gaps are whole ticks; latency is recorded for every stamped set point; the
    estimator resets show in ODOMETRY (position offset, reset_counter = EKF2's sum of resets)."""
    evs = [Event(0.5, "pos_reset", [1.0, -2.0, 0.5]), Event(0.7, "heading_reset", 0.3)]
    runs = []
    for _ in range(2):
        c = client(faults=mv.LinkFaults(loss_out=0.05, loss_in=0.05, seed=4), seed=2, events=list(evs))
        res = c.run(1.5, engage_script(), engage_timeout=2.0)
        runs.append((c, res))
    (c1, r1), (c2, r2) = runs
    assert r1.record.t.size == 150 and np.array_equal(r1.record.t, r2.record.t)
    assert np.array_equal(r1.record.x_true, r2.record.x_true) and np.array_equal(r1.record.u, r2.record.u)
    assert r1.link["dropped_in"] == r2.link["dropped_in"] > 0
    gaps = np.array(r1.setpoint_gaps_s)
    assert np.allclose(gaps / 0.01, np.round(gaps / 0.01), atol=1e-6) and gaps.min() >= 0.01 - 1e-9
    # a latency is taken for the stamped set points that answered an ODOMETRY; how long they are (wall
    # seconds) the machine's load decides, so only that they were taken
    assert len(r1.latency_s) > 100
    t0 = r1.info["t_engage_s"]
    od = [(m.time_usec / 1e6 - t0, m) for _, m in c1.of("ODOMETRY")]
    rc = {round(t, 2): m.reset_counter for t, m in od}
    before = [m for t, m in od if 0.3 < t < 0.49]
    after = [m for t, m in od if 0.51 < t < 0.69]
    assert max(rc.values()) == 3 and all(m.reset_counter == 0 for m in before)
    assert all(m.reset_counter == 2 for m in after)
    jump = np.mean([[m.x, m.y, m.z] for m in after[:3]], axis=0) - np.mean([[m.x, m.y, m.z] for m in before[-3:]], axis=0)
    # the offset (1, -2, 0.5) m plus the motion in 0.1 s and the noise (mm): 5 cm
    assert np.allclose(jump, [1.0, -2.0, 0.5], atol=0.05), jump
    assert all(m.frame_id == 1 and m.child_frame_id == 1 for _, m in od[:5])


def test_position_stale_keeps_odometry_with_growing_variance(client):
    """EKF2 publishes vehicle_odometry after every update whatever the validity (EKF2.cpp): on
    pos_stale ODOMETRY goes on (no NaN, no gap) and its position variance grows (the growth rate is
    modelled: (0.5 m/s x age)^2 on the sensor's variance)."""
    c = client(events=[Event(0.3, "pos_stale", 0.4)])
    res = c.run(1.0, engage_script(), engage_timeout=2.0)
    t0 = res.info["t_engage_s"]
    od = [(m.time_usec / 1e6 - t0, m) for _, m in c.of("ODOMETRY")]
    tt = np.array([t for t, _ in od if t > 0])
    assert np.all(np.diff(tt) < 0.05)                              # 30 Hz on, through the stale window
    var = {round(t, 2): m.pose_covariance[0] for t, m in od}
    fresh = float(np.float32(0.007 ** 2))                           # the field is a float32
    assert all(v == fresh for t, v in var.items() if 0 < t < 0.3 or t > 0.71)
    stale = [(t, v) for t, v in var.items() if 0.3 < t < 0.7]
    assert stale and all(v > fresh for _, v in stale) and np.all(np.diff([v for _, v in sorted(stale)]) > 0)
    assert all(np.isfinite([m.x, m.y, m.z]).all() for _, m in od)


def test_level_setpoints_at_hover_thrust(client, problem):
    """Level set points at the hover thrust (MPC_THR_HOVER = the plant's hover throttle) give the
    model's hover thrust F = thrust / hover_throttle * F_hover: the MuJoCo plant stays level and
    still horizontally and sinks as the cable's 50 g (not in the model) pull it down:
    z(t) = -0.5 g m_c / (m_u + m_l + m_c) t^2."""
    c = client()
    res = c.run(3.0, engage_script(), engage_timeout=2.0)
    x, t = res.record.x_true, res.record.t
    assert np.allclose(res.record.u[:, 2], problem.model.u_hover[2], rtol=1e-12)
    pm = problem.model.params
    sink = 0.5 * pm.gravity * 0.05 / (pm.uav_mass + pm.payload_mass + 0.05) * t[-1] ** 2
    dz = x[-1, 2] - x[0, 2]
    # measured 0.428 m against 0.437 m: the motors start at the full weight and lag 30 ms; 5 %
    assert abs(-dz - sink) < 0.05 * sink, (dz, sink)
    assert np.abs(x[:, 0:2] - x[0, 0:2]).max() < 1e-9 and np.abs(x[:, 10:12]).max() < 1e-9   # measured 0


def test_real_time_and_lock_step_fly_the_same(client):
    """The clock does not change the flight: set points streamed from the start, OFFBOARD taken
    while disarmed, armed in OFFBOARD (engaged at the arming tick), level at the hover thrust:
    1 s in real time (a client thread pacing itself with sleep) and in lock-step give the same
    record, bit for bit (the plant sees the same command at every tick)."""
    def lock_script(c_, k, t, msgs):
        c_.attitude()
        if k == 3:
            c_.command(176, 1, 6)
        if k == 6:
            c_.command(400, 1)
    lock = client().run(1.0, lock_script, engage_timeout=1.0)
    rt = client(lockstep=False)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("res", rt.veh.run(1.0, engage_timeout=5.0)), daemon=True)
    th.start()
    t0 = time.monotonic()
    k = 0
    while th.is_alive():
        rt.attitude()
        if k == 10:
            rt.command(176, 1, 6)
        if k == 20:
            rt.command(400, 1)
        k += 1
        time.sleep(max(0.0, t0 + 0.01 * k - time.monotonic()))
    th.join()
    res = out["res"]
    n = min(res.record.t.size, lock.record.t.size)
    assert n >= 99
    assert np.allclose(res.record.t[:n], lock.record.t[:n], rtol=0, atol=1e-12)    # k dt - k0 dt in float
    assert np.array_equal(res.record.x_true[:n], lock.record.x_true[:n])
    assert res.info["lockstep"] is False and lock.info["lockstep"] is True


# ---- MAVSDK ----
@pytest.mark.slow
def test_mavsdk_flies_an_offboard_hover(default_cfg, problem):
    """MAVSDK (the `mavsdk` 4.1.0 native library): connects, reads telemetry, arms, sets an attitude
    set point (level, the vehicle's MPC_THR_HOVER), starts offboard, hovers 3 s, stops (-> Hold);
    every step accepted."""
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, Attitude
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk import Configuration, ComponentType
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    veh = mv.MavlinkVehicle(default_cfg, problem=problem, bind=("127.0.0.1", 0), companion=("127.0.0.1", port))
    out = {}

    def fly():
        try:
            out["res"] = veh.run(4.5, engage_timeout=40.0)
        except Exception as e:      # noqa: BLE001
            out["err"] = e
    th = threading.Thread(target=fly, daemon=True)
    th.start()

    async def main():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=10)
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            async for pv in tel.subscribe_position_velocity_ned():
                p0 = pv
                break
            async for att in tel.subscribe_attitude_quaternion():
                a0 = att
                break
            await act.arm()
            thr = veh.params["MPC_THR_HOVER"]
            await off.set_attitude(Attitude(0.0, 0.0, float(np.degrees(veh.heading)), thr))
            await off.start()
            await asyncio.sleep(3.0)
            async for pv in tel.subscribe_position_velocity_ned():
                p1 = pv
                break
            await off.stop()
            await asyncio.sleep(0.5)
            return p0, a0, p1
    p0, a0, p1 = asyncio.run(asyncio.wait_for(main(), 60))
    th.join(30)
    assert "err" not in out, out.get("err")
    res = out["res"]
    assert all(r == 0 for _, cmd, r in res.acks if cmd in (400, 176)), res.acks
    navs = [n for _, n, _, _ in res.transitions]
    assert NAV_OFFBOARD in navs and navs[-1] == NAV_LOITER
    # the true flight (the record): level, no horizontal motion, the cable's sink (see
    # test_level_setpoints_at_hover_thrust); MAVSDK's telemetry agrees with it within the noise
    x = res.record.x_true
    assert np.abs(x[:, 0:2] - x[0, 0:2]).max() < 1e-6 and np.abs(x[:, 10:12]).max() < 1e-6
    dn, de = p1.position.north_m - p0.position.north_m, p1.position.east_m - p0.position.east_m
    # position noise 7 mm per axis: the difference of two samples has 1 cm; 5 cm is 5 sigma
    assert np.hypot(dn, de) < 0.05, (p0, p1)
    assert 0.0 < p1.position.down_m - p0.position.down_m < 1.0      # it sank, by the cable's weight
    assert abs(abs(a0.w) - np.cos(veh.heading / 2)) < 0.01      # at rest: level at the heading 0.7 rad
