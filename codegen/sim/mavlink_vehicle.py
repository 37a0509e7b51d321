"""A MAVLink 2 vehicle for the tests: the MuJoCo (or rigid) plant behind a UDP endpoint that behaves
as PX4 does for the messages an offboard companion uses (docs/notes/mavlink_vehicle.md cites PX4's
sources for each behaviour and names the test that shows it).

- Frames as codegen/sim/module_loop.py: the plant lives in W (z up, body FLU); PX4's local NED is W
  turned by `heading` (p_NED = T_of(heading) p_W); a heading reset turns the estimator's attitude
  frame by a yaw offset, a position reset shifts its position frame.
- Starts disarmed in Hold (AUTO_LOITER) with the plant frozen at its hover rest state (the initial
  condition of closedloop.fly); armed, the plant runs at 100 Hz.  While PX4's position control is in
  charge (Hold, the failsafe fallbacks) module_loop.PositionController holds where the mode was
  entered; in OFFBOARD the latest SET_ATTITUDE_TARGET drives the plant's attitude loop.
- Clock: real time (physics paced by time.monotonic) or lock-step (the vehicle owns the clock and
  waits for the companion's clock socket after every 10 ms tick, as PX4 SITL's lockstep waits for
  the simulator); in lock-step the fault layer runs on vehicle time, so a run is a function of the
  seed.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import select
import socket
import struct
import sys
import time
from collections import Counter

import numpy as np

from .module_loop import Event, PositionController, T_of
from .sensors import GROUP_POSITION, SensorModel

# PX4 vehicle_status NAVIGATION_STATE_* (msg/VehicleStatus.msg)
NAV_MANUAL, NAV_ALTCTL, NAV_POSCTL, NAV_MISSION, NAV_LOITER, NAV_RTL = 0, 1, 2, 3, 4, 5
NAV_ACRO, NAV_DESCEND, NAV_TERMINATION, NAV_OFFBOARD, NAV_STAB = 10, 12, 13, 14, 15
NAV_TAKEOFF, NAV_LAND = 17, 18
NAV_NAMES = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER", 5: "AUTO_RTL",
             10: "ACRO", 12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD", 15: "STAB", 17: "AUTO_TAKEOFF",
             18: "AUTO_LAND"}
# px4_custom_mode.h: main modes and AUTO sub modes; custom_mode = main << 16 | sub << 24
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STAB = 1, 2, 3, 4, 5, 6, 7
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 2, 3, 4, 5, 6
CUSTOM_OF_NAV = {NAV_MANUAL: (MAIN_MANUAL, 0), NAV_ALTCTL: (MAIN_ALTCTL, 0), NAV_POSCTL: (MAIN_POSCTL, 0),
                 NAV_MISSION: (MAIN_AUTO, SUB_MISSION), NAV_LOITER: (MAIN_AUTO, SUB_LOITER),
                 NAV_RTL: (MAIN_AUTO, SUB_RTL), NAV_ACRO: (MAIN_ACRO, 0), NAV_DESCEND: (MAIN_AUTO, SUB_LAND),
                 NAV_TERMINATION: (MAIN_MANUAL, 0), NAV_OFFBOARD: (MAIN_OFFBOARD, 0), NAV_STAB: (MAIN_STAB, 0),
                 NAV_TAKEOFF: (MAIN_AUTO, SUB_TAKEOFF), NAV_LAND: (MAIN_AUTO, SUB_LAND)}
NAV_OF_AUTO_SUB = {0: NAV_MISSION, SUB_TAKEOFF: NAV_TAKEOFF, SUB_LOITER: NAV_LOITER, SUB_MISSION: NAV_MISSION,
                   SUB_RTL: NAV_RTL, SUB_LAND: NAV_LAND}
NAV_OF_MAIN = {MAIN_MANUAL: NAV_MANUAL, MAIN_ALTCTL: NAV_ALTCTL, MAIN_POSCTL: NAV_POSCTL, MAIN_ACRO: NAV_ACRO,
               MAIN_OFFBOARD: NAV_OFFBOARD, MAIN_STAB: NAV_STAB}
MANUAL_MODES = {NAV_MANUAL, NAV_ALTCTL, NAV_POSCTL, NAV_ACRO, NAV_STAB}      # mode_req_manual_control
AUTO_MODES = {NAV_MISSION, NAV_LOITER, NAV_RTL, NAV_DESCEND, NAV_TAKEOFF, NAV_LAND}

# MAVLink enums (common.xml)
MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 = 2, 12
MAV_MODE_FLAG_CUSTOM, MAV_MODE_FLAG_AUTO, MAV_MODE_FLAG_GUIDED = 1, 4, 8
MAV_MODE_FLAG_STABILIZE, MAV_MODE_FLAG_MANUAL, MAV_MODE_FLAG_ARMED = 16, 64, 128
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_TERMINATION = 3, 4, 5, 8
RESULT_ACCEPTED, RESULT_TEMP_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED, RESULT_FAILED = 0, 1, 2, 3, 4
CMD_SET_MODE, CMD_ARM, CMD_SET_INTERVAL, CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPS = 176, 400, 511, 512, 520
FORCE_MAGIC = 21196
MAV_FRAME_LOCAL_NED = 1
TM_ROLL_RATE_IGN, TM_PITCH_RATE_IGN, TM_YAW_RATE_IGN, TM_THRUST_BODY, TM_THROTTLE_IGN, TM_ATT_IGN = 1, 2, 4, 32, 64, 128
UNSIGNED_OK = {109, 246, 247}      # RADIO_STATUS, ADSB_VEHICLE, COLLISION (mavlink_sign_control.cpp)
LANDED_ON_GROUND, LANDED_IN_AIR = 1, 2

# streams this vehicle models: msg id -> (name, PX4's onboard-mode default rate [Hz], mavlink_main.cpp)
STREAMS = {331: ("ODOMETRY", 30.0), 32: ("LOCAL_POSITION_NED", 30.0), 31: ("ATTITUDE_QUATERNION", 50.0),
           30: ("ATTITUDE", 100.0), 111: ("TIMESYNC", 10.0), 1: ("SYS_STATUS", 5.0),
           245: ("EXTENDED_SYS_STATE", 5.0), 242: ("HOME_POSITION", 0.5), 0: ("HEARTBEAT", 1.0)}
ONESHOT = {148, 242, 1, 245, 331, 32, 31, 30}    # REQUEST_MESSAGE answers these (AUTOPILOT_VERSION and the streams)

DEFAULT_PARAMS = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "COM_POSCTL_NAVL": 0, "MAV_SYS_ID": 1,
                  "MAV_COMP_ID": 1, "MAV_TYPE": MAV_TYPE_QUADROTOR, "MPC_THR_HOVER": 0.5, "MAV_FWDEXTSP": 1,
                  "MPC_LAND_SPEED": 0.7, "RTL_RETURN_ALT": 30.0, "MC_YAW_P": 2.8}

CLOCK_REQ, CLOCK_REP = 0x4B435053, 0x4E445053
CLOCK_FMT = "<IIQ"
SIGN_EPOCH = 1420070400          # signing timestamps: 10 us units since 2015-01-01 (mavlink message_signing)


class VehicleError(RuntimeError):
    """The vehicle cannot go on (no engagement in time, the companion's clock socket silent)."""


@dataclasses.dataclass
class LinkFaults:            # applied by the vehicle to its own link, seeded (seed field)
    loss_out: float = 0.0    # probability a packet the vehicle sends is dropped
    loss_in: float = 0.0     # probability a packet the vehicle receives is dropped
    duplicate: float = 0.0   # probability a packet (either way) is delivered twice
    reorder: float = 0.0     # probability a packet (either way) is held back and delivered after the next one
    outage: tuple | None = None   # (t_start, length) [s, mission time]: nothing passes either way
    seed: int = 0


class FaultLayer:
    """Per packet, per direction ("out", "in"): outage, loss, duplication, reordering (one held
    packet per direction, released after the next one that passes)."""

    def __init__(self, f: LinkFaults | None):
        self.f = f or LinkFaults()
        self.rng = np.random.default_rng(self.f.seed)
        self.held = {"out": None, "in": None}
        self.counts = Counter()

    def apply(self, direction: str, pkt: bytes, t_mission: float | None) -> list[bytes]:
        f = self.f
        u = self.rng.random(3)          # always three draws: the sequence does not depend on the outcomes
        if f.outage is not None and t_mission is not None and f.outage[0] <= t_mission < f.outage[0] + f.outage[1]:
            self.counts[f"outage_{direction}"] += 1
            return []
        if u[0] < (f.loss_out if direction == "out" else f.loss_in):
            self.counts[f"lost_{direction}"] += 1
            return []
        out = [pkt]
        if u[1] < f.duplicate:
            out.append(pkt)
            self.counts[f"duplicated_{direction}"] += 1
        if self.held[direction] is None and u[2] < f.reorder:
            self.held[direction] = out
            self.counts[f"reordered_{direction}"] += 1
            return []
        if self.held[direction] is not None:
            out, self.held[direction] = out + self.held[direction], None
        return out


def split_packets(data: bytes) -> list[bytes]:
    """MAVLink 2 (and 1) frames of one datagram; a trailing fragment is returned as it is (the
    parser counts it)."""
    out, i = [], 0
    while i < len(data):
        if data[i] == 0xFD and i + 3 <= len(data):
            n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        elif data[i] == 0xFE and i + 2 <= len(data):
            n = 8 + data[i + 1]
        else:
            j = i + 1
            while j < len(data) and data[j] not in (0xFD, 0xFE):
                j += 1
            out.append(data[i:j])
            i = j
            continue
        out.append(data[i:i + n])
        i += n
    return out


# ---- frames and the attitude conversion (written here, independent of the C adapter) ----
def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Hamilton quaternion [w, x, y, z] of a rotation matrix (Shepperd's method), w >= 0."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.zeros(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def matrix_from_quat(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def thrust_dir_model(theta: float, phi: float) -> np.ndarray:
    """The plant's thrust direction in W for the command (theta, phi): R = Ry(theta) Rx(phi), e3."""
    return np.array([np.cos(phi) * np.sin(theta), -np.sin(phi), np.cos(phi) * np.cos(theta)])


def attitude_of_tilt(psi_frame: float, yaw: float, theta: float, phi: float) -> np.ndarray:
    """q (body FRD -> local NED) whose thrust axis (-z_FRD) is the plant's thrust direction for
    (theta, phi) in the NED frame T_of(psi_frame), with heading `yaw` (NED)."""
    t_ned = T_of(psi_frame) @ thrust_dir_model(theta, phi)
    zb = -t_ned
    yc = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    xb = np.cross(yc, zb)
    xb /= np.linalg.norm(xb)
    yb = np.cross(zb, xb)
    return quat_from_matrix(np.column_stack([xb, yb, zb]))


def tilt_of_attitude(psi_frame: float, q) -> tuple[float, float, float]:
    """(theta, phi, yaw) of a body FRD -> NED quaternion in the frame T_of(psi_frame): the tilt of
    its thrust axis as the plant's command, and its heading (ZYX yaw)."""
    R = matrix_from_quat(q)
    t_m = T_of(psi_frame) @ (-R[:, 2])          # T is its own inverse
    phi = float(np.arcsin(np.clip(-t_m[1], -1.0, 1.0)))
    theta = float(np.arctan2(t_m[0], t_m[2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return theta, phi, yaw


def command_of_setpoint(psi_frame: float, q, thrust: float, hover_throttle: float, f_hover: float) -> np.ndarray:
    """The plant's command (theta, phi, F) for a SET_ATTITUDE_TARGET (q, normalized thrust)."""
    theta, phi, _ = tilt_of_attitude(psi_frame, q)
    return np.array([theta, phi, float(thrust) / hover_throttle * f_hover])


@dataclasses.dataclass
class VehicleResult:
    record: object                                    # closedloop.LoopRecord (mission time)
    nav_state: np.ndarray
    armed: np.ndarray
    transitions: list                                 # (mission time, nav_state, armed, reason); t < 0 before engagement
    failsafes: list                                   # (t, reason)
    acks: list                                        # (t, command, result)
    link: dict
    latency_s: list
    setpoint_gaps_s: list
    info: dict = dataclasses.field(default_factory=dict)

    def summary(self) -> dict:
        lat = np.array(self.latency_s) if self.latency_s else np.zeros(0)
        gaps = np.array(self.setpoint_gaps_s) if self.setpoint_gaps_s else np.zeros(0)

        def q(a, p):
            return float(np.percentile(a, p)) if a.size else None
        return {"transitions": [list(x) for x in self.transitions], "failsafes": [list(x) for x in self.failsafes],
                "acks": [list(x) for x in self.acks], "link": self.link,
                "latency_s": {"n": int(lat.size), "median": q(lat, 50), "p99": q(lat, 99),
                              "max": float(lat.max()) if lat.size else None},
                "setpoint_gaps_s": {"n": int(gaps.size), "max": float(gaps.max()) if gaps.size else None,
                                    "over_10ms": int(np.sum(gaps > 0.0105)) if gaps.size else 0},
                "ticks": int(self.nav_state.size), "info": self.info}


class _Capture:
    def __init__(self):
        self.buf = []

    def write(self, b):
        self.buf.append(bytes(b))


class MavlinkVehicle:
    DT = 0.01

    def __init__(self, cfg, *, plant="mujoco", mujoco_params=None, seed=0, heading=0.7, hover_throttle=0.5,
                 bind=("127.0.0.1", 14580), companion=("127.0.0.1", 14540), sysid=1, compid=1,
                 lockstep=None, faults=None, signing_key: bytes | None = None, params: dict | None = None,
                 events=None, problem=None):
        from pymavlink.dialects.v20 import common as mavlink2
        from ..generator.problem import derive
        self.cfg = cfg
        self.problem = problem or derive(cfg)
        model = self.problem.model
        if plant == "mujoco":
            from .mujoco_plant import MujocoPlant
            self.plant = MujocoPlant(model, mujoco_params)
        elif plant == "rigid":
            from .plant import Plant
            self.plant = Plant(model)
        else:
            raise ValueError(f"plant: expected 'mujoco' or 'rigid', got {plant!r}")
        self.params = dict(DEFAULT_PARAMS, MAV_SYS_ID=sysid, MAV_COMP_ID=compid, MPC_THR_HOVER=hover_throttle)
        self.params.update(params or {})
        self.sysid, self.compid = int(self.params["MAV_SYS_ID"]), int(self.params["MAV_COMP_ID"])
        self.heading, self.hover_throttle = float(heading), float(hover_throttle)
        self.f_hover = float(model.u_hover[2])
        self.seed = seed
        self.companion = tuple(companion)
        self.lockstep = None if lockstep is None else tuple(lockstep)
        self.events = sorted(events or [], key=lambda e: e.t)
        self.faults = FaultLayer(faults)
        self._m2 = mavlink2
        self._cap = _Capture()
        self.mav = mavlink2.MAVLink(self._cap, srcSystem=self.sysid, srcComponent=self.compid)
        self.mav.robust_parsing = True
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.key = None if signing_key is None else bytes(signing_key)
        if self.key is not None:
            if len(self.key) != 32:
                raise ValueError("signing_key: 32 bytes")
            self.mav.signing.secret_key = self.key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - SIGN_EPOCH) * 1e5)
        self.sig_timestamp = int((time.time() - SIGN_EPOCH) * 1e5)    # the receive side's (mavlink_signing_t)
        self.sig_streams: dict = {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        # the kernel's arrival time of each datagram (SO_TIMESTAMPNS, CLOCK_REALTIME): the latency is
        # measured to the arrival at this socket, not to when this Python process got to read it
        self._kernel_ts = hasattr(socket, "SO_TIMESTAMPNS")
        if self._kernel_ts:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_TIMESTAMPNS, 1)
        self.sock.bind(tuple(bind))
        self.sock.setblocking(False)
        self.clock = None
        if self.lockstep is not None:
            self.clock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.clock.bind((self.lockstep[0], 0))
            self.clock.setblocking(False)
        # state
        self.nav_state, self.user_mode, self.armed = NAV_LOITER, NAV_LOITER, False
        self.failsafe = None               # the failsafe's reason while one is active
        self.last_ocm = None               # vehicle time of the last offboard_control_mode (accepted setpoint)
        self.setpoint = None               # (q, thrust or None (THROTTLE_IGNORE: 0), type_mask)
        self.posctl = PositionController(self.problem)
        self.u = model.u_hover.copy()
        self.yaw = self.heading            # the vehicle's yaw (NED, the true frame)
        self.odom_offboard, self.odom_answered = [], set()
        self.est = {"pos_offset": np.zeros(3), "yaw_offset": 0.0, "pos_rc": 0, "vel_rc": 0, "quat_rc": 0,
                    "stale_until": -1.0, "last_pos": None, "last_t_valid": 0.0}
        self.home = None
        self.intervals = {mid: 1.0 / r for mid, (_, r) in STREAMS.items()}
        self.next_due = {mid: 0.0 for mid in STREAMS}
        self.oneshots: list[int] = []
        self.sensors_pre = SensorModel(seed=seed + 1000)
        self.sensors = self.sensors_pre
        self.y = None
        self.prev_att = None
        self.t = 0.0                       # vehicle time [s since boot]
        self.t_engage = None
        self.t_wall0 = None
        self.counts = {"sent": Counter(), "received": Counter(), "bad_crc": 0, "bad_signature": 0, "unknown": 0,
                       "malformed": 0, "wrong_target": 0, "ignored_setpoints": 0, "send_errors": 0}
        self.odom_sent_wall: dict[int, float] = {}
        self.latency, self.gaps, self.last_sp_t = [], [], None
        self.transitions, self.failsafes, self.acks = [], [], []
        self.timesync = {"requests_answered": 0, "replies": 0, "rtt_ms": []}
        self.rec = {k: [] for k in ("t", "x_true", "u", "payload", "nav", "armed")}
        self._note("boot")

    # ---- helpers ----
    def tm(self) -> float | None:
        return None if self.t_engage is None else self.t - self.t_engage

    def _note(self, reason):
        self.transitions.append((self.t, int(self.nav_state), bool(self.armed), reason))     # vehicle time

    def _set_nav(self, nav, reason):
        if nav != self.nav_state:
            if nav != NAV_OFFBOARD:
                self.posctl.hold = None        # position control holds where the mode is entered
                self.setpoint = None           # PX4 publishes attitude set points only in OFFBOARD
            self.nav_state = nav
            self._note(reason)

    def send(self, msg):
        self.mav.send(msg)
        name = msg.get_type()
        for b in self._cap.buf:
            self.counts["sent"][name] += 1
            for pkt in self.faults.apply("out", b, self.tm()):
                try:
                    self.sock.sendto(pkt, self.companion)
                except OSError:          # nobody listening yet (ICMP port unreachable on loopback)
                    self.counts["send_errors"] += 1
        self._cap.buf.clear()

    def ack(self, command, result, sysid, compid):
        self.acks.append((self.t, int(command), int(result)))
        self.send(self.mav.command_ack_encode(command, result, 0, 0, sysid, compid))

    def signal_ok(self) -> bool:
        """offboardCheck.cpp: the last offboard_control_mode is newer than COM_OF_LOSS_T."""
        return self.last_ocm is not None and self.t < self.last_ocm + float(self.params["COM_OF_LOSS_T"])

    def pos_valid(self) -> bool:
        tm = self.tm()
        return tm is None or tm >= self.est["stale_until"]

    # ---- reception ----
    def _check_signature(self, pkt: bytes, sysid: int, compid: int) -> bool:
        """mavlink_signature_check (MAVLink C library): signature first, then the stream's timestamp."""
        if len(pkt) < 13 or not (pkt[2] & 1):
            return False
        link_id = pkt[-13]
        ts = int.from_bytes(pkt[-12:-6], "little")
        if hashlib.sha256(self.key + pkt[:-6]).digest()[:6] != pkt[-6:]:
            return False
        k = (link_id, sysid, compid)
        if k in self.sig_streams:
            if ts <= self.sig_streams[k]:
                return False
        elif ts + 6000 * 1000 < self.sig_timestamp:      # a new stream at most 60 s behind
            return False
        self.sig_streams[k] = ts
        self.sig_timestamp = max(self.sig_timestamp, ts)
        return True

    def receive_packet(self, pkt: bytes, t_wall: float):
        try:
            msgs = self.parser.parse_buffer(pkt) or []
        except Exception:       # noqa: BLE001 - pymavlink raises its own MAVError and struct errors
            msgs = None
        if msgs is None or self.parser.buf_len() > 0:    # a truncated frame: never glued to the next datagram
            self.parser.buf, self.parser.buf_index = bytearray(), 0
            self.parser.expected_length = 8
            if msgs is None or not msgs:
                self.counts["malformed"] += 1
                return
        for m in msgs:
            name = m.get_type()
            if name == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                self.counts["bad_crc" if "CRC" in reason else "malformed"] += 1
                continue
            if name == "UNKNOWN" or name.startswith("UNKNOWN"):
                self.counts["unknown"] += 1
                continue
            if self.key is not None:
                raw = bytes(m.get_msgbuf())
                ok = self._check_signature(raw, m.get_srcSystem(), m.get_srcComponent())
                if not ok and m.get_msgId() not in UNSIGNED_OK:
                    self.counts["bad_signature"] += 1
                    continue
            self.counts["received"][name] += 1
            self.handle(m, t_wall)

    def handle(self, m, t_wall):
        name = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        if name == "SET_ATTITUDE_TARGET":
            self.on_attitude_target(m, t_wall)
        elif name == "COMMAND_LONG":
            self.on_command(m.command, [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7],
                            m.target_system, m.target_component, src)
        elif name == "COMMAND_INT":
            if m.x == 0x7FF80000 and m.y == 0x7FF80000:      # NaN sent as int (mavlink_receiver.cpp)
                self.ack(m.command, RESULT_DENIED, *src)
                return
            p5 = np.nan if m.x == 2**31 - 1 and m.y == 2**31 - 1 else m.x / 1e7
            p6 = np.nan if m.x == 2**31 - 1 and m.y == 2**31 - 1 else m.y / 1e7
            self.on_command(m.command, [m.param1, m.param2, m.param3, m.param4, p5, p6, m.z],
                            m.target_system, m.target_component, src)
        elif name == "TIMESYNC":
            now_ns = int(round(self.t * 1e6)) * 1000
            if m.tc1 == 0:            # a request: answer with our time, echo ts1 (mavlink_timesync.cpp)
                self.timesync["requests_answered"] += 1
                self.send(self.mav.timesync_encode(now_ns, m.ts1))
            elif m.tc1 > 0:           # a reply to ours: RTT = now - ts1 (Timesync.cpp)
                self.timesync["replies"] += 1
                self.timesync["rtt_ms"].append((now_ns - m.ts1) / 1e6)
        elif name == "PARAM_REQUEST_READ":
            self.on_param_read(m.param_id, m.param_index)
        elif name == "PARAM_REQUEST_LIST":
            for i in range(len(self.params)):
                self.on_param_read("", i)
        elif name == "PARAM_SET":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            pid = pid.rstrip("\x00")
            if pid in self.params:
                v = m.param_value
                if m.param_type == 6:         # INT32, bytewise in the float (PX4's encoding)
                    v = struct.unpack("<i", struct.pack("<f", v))[0]
                self.params[pid] = v
                if pid == "MAV_SYS_ID":
                    pass    # takes effect on reboot on PX4
                self.on_param_read(pid, -1)

    def on_param_read(self, pid, index):
        names = sorted(self.params)
        if isinstance(pid, bytes):
            pid = pid.decode(errors="replace")
        pid = (pid or "").rstrip("\x00")
        if index >= 0 and not pid:
            if index >= len(names):
                return
            pid = names[index]
        if pid not in self.params:
            return
        v = self.params[pid]
        if isinstance(v, int) and not isinstance(v, bool):
            val, typ = struct.unpack("<f", struct.pack("<i", v))[0], 6
        else:
            val, typ = float(v), 9
        self.send(self.mav.param_value_encode(pid.encode(), val, typ, len(names), names.index(pid)))

    def on_attitude_target(self, m, t_wall):
        """mavlink_receiver.cpp handle_message_set_attitude_target."""
        if not int(self.params["MAV_FWDEXTSP"]) or m.target_system not in (self.sysid, 0) \
                or m.target_component not in (self.compid, 0):
            self.counts["ignored_setpoints"] += 1
            return
        tmask = m.type_mask
        attitude = not (tmask & TM_ATT_IGN)
        rates = not (tmask & TM_ROLL_RATE_IGN) and not (tmask & TM_PITCH_RATE_IGN)
        if attitude:
            thrust = 0.0 if (tmask & TM_THROTTLE_IGN) else float(m.thrust)   # attitude_setpoint{} zero-filled
            if self.nav_state == NAV_OFFBOARD:
                self.setpoint = (np.array(m.q, float), thrust, tmask)
        if attitude or rates:
            self.last_ocm = self.t           # offboard_control_mode {attitude | body_rate}
        if self.nav_state == NAV_OFFBOARD:
            if self.last_sp_t is not None:
                self.gaps.append(self.t - self.last_sp_t)
            self.last_sp_t = self.t
        else:
            self.last_sp_t = None
        sent = self.odom_sent_wall.get(int(m.time_boot_ms))
        if sent is not None and 0.0 <= t_wall - sent < 1.0:    # a sender stamping its own clock matches nothing
            self.latency.append(t_wall - sent)
            if t_wall - sent < self.DT:
                self.odom_answered.add(int(m.time_boot_ms))     # the setpoint came within its 10 ms cycle

    def on_command(self, command, p, tgt_sys, tgt_comp, src):
        """mavlink_receiver.cpp handle_message_command_both (target check, the receiver's own
        commands) and Commander (mode and arming)."""
        if command in (CMD_REQUEST_CAPS,):
            target_ok = tgt_sys in (0, self.sysid)
        else:
            target_ok = tgt_sys == self.sysid and tgt_comp in (self.compid, 0)
        if not target_ok:
            self.counts["wrong_target"] += 1
            self.ack(command, RESULT_FAILED, *src)
            return
        if command == CMD_SET_INTERVAL:
            mid, interval = int(round(p[0])), p[1]
            if mid not in STREAMS:
                self.ack(command, RESULT_FAILED, *src)
                return
            if interval < 0:
                self.intervals[mid] = None
            elif interval == 0:
                self.intervals[mid] = 1.0 / STREAMS[mid][1]
            else:
                self.intervals[mid] = max(interval * 1e-6, self.DT)     # at most one per 10 ms tick (the topic rate)
            self.next_due[mid] = self.t
            self.ack(command, RESULT_ACCEPTED, *src)
        elif command in (CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPS):
            mid = 148 if command == CMD_REQUEST_CAPS else int(round(p[0]))
            if mid in ONESHOT and (mid != 242 or self.home is not None):
                self.oneshots.append(mid)
                self.ack(command, RESULT_ACCEPTED, *src)
            else:
                self.ack(command, RESULT_DENIED, *src)
        elif command == CMD_SET_MODE:
            self.ack(command, self.set_mode(p), *src)
        elif command == CMD_ARM:
            self.ack(command, self.arm_disarm(p), *src)
        else:
            self.ack(command, RESULT_UNSUPPORTED, *src)

    def set_mode(self, p) -> int:
        """Commander VEHICLE_CMD_DO_SET_MODE; UserModeIntention::change: disarmed, any mode is taken;
        armed, the mode must be able to run (modeCheck.cpp)."""
        base, main, sub = int(p[0]), int(round(p[1])), int(round(p[2]))
        if not base & MAV_MODE_FLAG_CUSTOM:
            return RESULT_UNSUPPORTED
        nav = NAV_OF_AUTO_SUB.get(sub) if main == MAIN_AUTO else NAV_OF_MAIN.get(main)
        if nav is None:
            return RESULT_UNSUPPORTED
        if nav != NAV_LAND and self.armed and not self.can_run(nav):
            return RESULT_TEMP_REJECTED
        self.user_mode = nav
        if self.failsafe is not None:          # a mode switch by the user takes over from the failsafe
            self.failsafe = None
        self._set_nav(nav, "DO_SET_MODE")
        return RESULT_ACCEPTED

    def can_run(self, nav) -> bool:
        if nav in MANUAL_MODES:
            return False                       # no manual control (no RC)
        if nav == NAV_OFFBOARD:
            return self.signal_ok()
        if nav in (NAV_MISSION, NAV_TAKEOFF):
            return False                       # no mission is uploaded to this vehicle
        if nav in (NAV_LOITER, NAV_RTL):
            return self.pos_valid()
        return True

    def arm_disarm(self, p) -> int:
        action = int(round(p[0])) if np.isfinite(p[0]) else -1
        forced = int(round(p[1])) == FORCE_MAGIC if np.isfinite(p[1]) else False
        if action not in (0, 1):
            return RESULT_UNSUPPORTED
        if action == 1:
            if self.armed:
                return RESULT_ACCEPTED
            if not self.can_run(self.nav_state) or self.nav_state in (NAV_RTL, NAV_LAND, NAV_DESCEND, NAV_TERMINATION):
                return RESULT_TEMP_REJECTED     # pre-arm: the current mode must be able to run
            self.armed = True
            self.home = self._pos_ned_true()
            self.posctl.hold = None
            self._note("armed")
            return RESULT_ACCEPTED
        if not self.armed:
            return RESULT_ACCEPTED
        if not forced:                          # the vehicle is in the air once armed (no ground here)
            return RESULT_TEMP_REJECTED
        self.armed = False
        self._note("disarmed (forced)")
        return RESULT_ACCEPTED

    def _pos_ned_true(self):
        return T_of(self.heading) @ self.plant.x[0:3]

    # ---- commander: failsafe on offboard loss ----
    def commander(self):
        if self.user_mode == NAV_OFFBOARD and self.armed:
            if not self.signal_ok() and self.failsafe is None:
                nav = self.fallback_mode()
                self.failsafe = "offboard signal lost"
                self.failsafes.append((self.t, self.failsafe))
                self._set_nav(nav, f"failsafe: offboard signal lost -> {NAV_NAMES.get(nav, nav)}")
            elif self.signal_ok() and self.failsafe is not None:
                self.failsafe = None             # the condition cleared: back to the user's mode
                self._set_nav(NAV_OFFBOARD, "failsafe cleared: offboard signal back")

    def fallback_mode(self) -> int:
        """failsafe.cpp fromOffboardLossActParam + checkModeFallback, framework.cpp fall-through;
        modeCanRun does not check manual control (handled separately, and not at all when RC was
        lost at arming): Position runs while the local position is valid."""
        act = int(self.params["COM_OBL_RC_ACT"])
        order = [NAV_POSCTL, NAV_ALTCTL, NAV_STAB, NAV_LOITER, NAV_RTL, NAV_LAND, NAV_DESCEND, NAV_TERMINATION]
        start = {0: NAV_POSCTL, 1: NAV_ALTCTL, 2: NAV_STAB, 3: NAV_RTL, 4: NAV_LAND, 5: NAV_LOITER,
                 6: NAV_TERMINATION}.get(act, NAV_POSCTL)
        if act == 7:
            return NAV_LOITER     # Disarm: modelled as Hold (this vehicle has no ground to disarm on)
        for nav in order[order.index(start):]:
            if nav in (NAV_POSCTL, NAV_LOITER, NAV_RTL) and not self.pos_valid():
                continue
            return nav
        return NAV_TERMINATION

    # ---- the plant's command ----
    def control(self):
        x = self.plant.x
        if self.nav_state == NAV_OFFBOARD and self.setpoint is not None:
            q, thrust, _ = self.setpoint
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5 and np.isfinite(thrust):
                psi = self.heading + self.est["yaw_offset"]
                self.u = command_of_setpoint(psi, q, thrust, self.hover_throttle, self.f_hover)
                # the heading follows the setpoint's at the yaw loop's gain (MC_YAW_P, default 2.8 1/s:
                # src/modules/mc_att_control/mc_att_control_params.c), not at once: after an
                # estimator heading reset the companion has the cycles PX4's own controllers have to
                # turn their yaw setpoint with the estimate before the vehicle turns
                yaw_sp = tilt_of_attitude(psi, q)[2] - self.est["yaw_offset"]
                err = (yaw_sp - self.yaw + np.pi) % (2 * np.pi) - np.pi
                self.yaw += float(self.params["MC_YAW_P"]) * self.DT * err
            return
        if self.nav_state == NAV_LAND:
            if self.posctl.hold is None:
                self.posctl.command(x[0:3], x[5:8])
            self.posctl.hold[2] -= float(self.params["MPC_LAND_SPEED"]) * self.DT
        elif self.nav_state == NAV_RTL and self.home is not None:
            if self.posctl.hold is None:
                self.posctl.command(x[0:3], x[5:8])
            home_w = T_of(self.heading) @ self.home
            self.posctl.hold[0:2] = home_w[0:2]
        self.u = self.posctl.command(x[0:3], x[5:8])

    # ---- sending ----
    def measure(self):
        y, mask = self.sensors.measure(self.plant.x, self.tm() if self.tm() is not None else 0.0)
        if self.t_engage is not None and self.sensors is self.sensors_pre:
            self.sensors = SensorModel(seed=self.seed)     # fresh at engagement (module_loop / closedloop)
        self.y, self.mask = y, mask

    def _estimate(self):
        T = T_of(self.heading)
        valid = self.pos_valid() and bool(self.mask & GROUP_POSITION)
        pos = T @ self.y[0:3] + self.est["pos_offset"]
        if valid:
            self.est["last_t_valid"] = self.t
        psi = self.heading + self.est["yaw_offset"]
        yaw_est = self.yaw + self.est["yaw_offset"]
        q = attitude_of_tilt(psi, yaw_est, float(self.y[3]), float(self.y[4]))
        vel = T @ self.plant.x[5:8]
        return pos, vel, q, valid

    def send_due(self, t_wall_fn):
        t = self.t
        pos, vel, q, valid = self._estimate()
        att = np.array([self.plant.x[11], self.plant.x[10], self.yaw])
        rates = np.zeros(3) if self.prev_att is None else (att - self.prev_att) / self.DT
        due = [mid for mid, iv in self.intervals.items() if iv is not None and t >= self.next_due[mid] - 1e-9]
        for mid in due:
            self.next_due[mid] = max(self.next_due[mid] + self.intervals[mid], t + 0.5 * self.intervals[mid])
        for mid in due + self.oneshots:
            self._send_one(mid, pos, vel, q, valid, rates, t_wall_fn)
        self.oneshots.clear()

    def _send_one(self, mid, pos, vel, q, valid, rates, t_wall_fn):
        t_us = int(round(self.t * 1e6))
        ms = t_us // 1000
        m = self.mav
        if mid == 0:
            self.send(m.heartbeat_encode(int(self.params["MAV_TYPE"]), MAV_AUTOPILOT_PX4, self.base_mode(),
                                         self.custom_mode(), self.system_status(), 3))
        elif mid == 331:
            sx = self.sensors.pos_std_xy ** 2
            sz = self.sensors.pos_std_z ** 2
            if not valid:      # dead reckoning (modelled): variance grows with the time without a position
                grow = (0.5 * (self.t - self.est["last_t_valid"])) ** 2
                sx, sz = sx + grow, sz + grow
            pc = [float("nan")] * 21
            pc[0], pc[6], pc[11] = sx, sx, sz
            pc[15] = pc[18] = pc[20] = self.sensors.att_std ** 2
            vc = [float("nan")] * 21
            vc[0] = vc[6] = vc[11] = 0.01
            rc = (self.est["pos_rc"] + self.est["vel_rc"] + self.est["quat_rc"]) % 256
            if self.nav_state == NAV_OFFBOARD and self.armed:
                self.odom_offboard.append(ms)
            if len(self.odom_sent_wall) > 4000:
                for k in sorted(self.odom_sent_wall)[:2000]:
                    del self.odom_sent_wall[k]
            self.send(m.odometry_encode(t_us, MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_NED, *map(float, pos),
                                        [float(v) for v in q], *map(float, vel), *map(float, rates), pc, vc, rc, 1, 0))
            self.odom_sent_wall[ms] = t_wall_fn()     # once it left: the latency starts at the sendto
        elif mid == 32:
            self.send(m.local_position_ned_encode(ms, *map(float, pos), *map(float, vel)))
        elif mid == 31:
            self.send(m.attitude_quaternion_encode(ms, *[float(v) for v in q], *map(float, rates)))
        elif mid == 30:
            R = matrix_from_quat(q)
            roll = float(np.arctan2(R[2, 1], R[2, 2]))
            pitch = float(np.arcsin(np.clip(-R[2, 0], -1, 1)))
            yaw = float(np.arctan2(R[1, 0], R[0, 0]))
            self.send(m.attitude_encode(ms, roll, pitch, yaw, *map(float, rates)))
        elif mid == 111:
            self.send(m.timesync_encode(0, t_us * 1000))     # a request: tc1 = 0, ts1 = our time [ns]
        elif mid == 1:
            sensors = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x8000 | 0x200000   # gyro acc mag baro gps ahrs(...)
            self.send(m.sys_status_encode(sensors, sensors, sensors, 0, 16000, -1, -1, 0, 0, 0, 0, 0, 0))
        elif mid == 245:
            self.send(m.extended_sys_state_encode(0, LANDED_IN_AIR if self.armed else LANDED_ON_GROUND))
        elif mid == 242:
            if self.home is not None:
                self.send(m.home_position_encode(0, 0, 0, *map(float, self.home), [1.0, 0, 0, 0], 0.0, 0.0, 0.0, t_us))
        elif mid == 148:
            # capabilities as PX4 reports for MAVLink 2 with offboard setpoints (MAV_PROTOCOL_CAPABILITY_*)
            caps = 0x1 | 0x4 | 0x8 | 0x80 | 0x100 | 0x2000 | 0x4000 | 0x10000 | 0x20000 | 0x40000
            self.send(m.autopilot_version_encode(caps, 0x010F00FF, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                 self.sysid))

    def base_mode(self) -> int:
        """HEARTBEAT.hpp: CUSTOM_MODE_ENABLED, SAFETY_ARMED, and the control mode's flags."""
        b = MAV_MODE_FLAG_CUSTOM | (MAV_MODE_FLAG_ARMED if self.armed else 0)
        nav = self.nav_state
        if nav in MANUAL_MODES:
            b |= MAV_MODE_FLAG_MANUAL
        if nav != NAV_ACRO and nav != NAV_MANUAL:
            b |= MAV_MODE_FLAG_STABILIZE        # flag_control_attitude_enabled
        if nav in AUTO_MODES:
            b |= MAV_MODE_FLAG_AUTO | MAV_MODE_FLAG_STABILIZE | MAV_MODE_FLAG_GUIDED
        return b

    def custom_mode(self) -> int:
        main, sub = CUSTOM_OF_NAV[self.nav_state]
        return (main << 16) | (sub << 24)

    def system_status(self) -> int:
        if self.nav_state == NAV_TERMINATION:
            return MAV_STATE_TERMINATION
        if self.armed:
            return MAV_STATE_CRITICAL if self.failsafe is not None else MAV_STATE_ACTIVE
        return MAV_STATE_STANDBY

    # ---- events (module_loop.Event kinds) ----
    def apply_events(self):
        tm = self.tm()
        while tm is not None and self.events and tm >= self.events[0].t - 1e-9:
            ev = self.events.pop(0)
            if ev.kind == "pos_reset":
                self.est["pos_offset"] = self.est["pos_offset"] + np.asarray(ev.value, float)
                self.est["pos_rc"] += 2       # EKF2: posNE and posD reset
            elif ev.kind == "heading_reset":
                self.est["yaw_offset"] += float(ev.value)
                self.est["quat_rc"] += 1
            elif ev.kind == "pos_stale":
                self.est["stale_until"] = tm + float(ev.value)
            else:
                raise ValueError(f"event kind: the MAVLink vehicle models pos_reset, heading_reset, pos_stale; got {ev.kind!r}")

    # ---- the loop ----
    def _drain(self, t_wall_fn, hold=None):
        """Read every datagram waiting; returns them with their wall arrival time (hold: a list to
        append to instead of processing)."""
        got = []
        while True:
            try:
                data, anc, _, _ = self.sock.recvmsg(65536, 64)
            except BlockingIOError:
                break
            now = t_wall_fn()
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == socket.SO_TIMESTAMPNS and len(raw) >= 16:
                    sec, nsec = struct.unpack("qq", raw[:16])
                    # the arrival on the monotonic clock: now less the time since the kernel stamped it
                    now -= max(0.0, time.time() - (sec + 1e-9 * nsec))
            got.append((data, now))
        if hold is not None:
            hold.extend(got)
            return
        for data, tw in got:
            self._process(data, tw)

    def _process(self, data, tw):
        for pkt in split_packets(data):
            for p in self.faults.apply("in", pkt, self.tm()):
                self.receive_packet(p, tw)

    def tick(self, t_wall_fn):
        self.apply_events()
        self.commander()
        engaged_now = False
        if self.t_engage is None and self.armed and self.nav_state == NAV_OFFBOARD:
            self.t_engage = self.t
            engaged_now = True
            self._note("engaged (mission time 0)")
        if self.armed:
            self.control()
            self.prev_att = np.array([self.plant.x[11], self.plant.x[10], self.yaw])
            self.plant.step(self.u, self.DT)
        self.measure()
        tm = self.tm()
        if tm is not None and tm > 1e-9 and not engaged_now:
            for k, v in (("t", tm), ("x_true", self.plant.x.copy()), ("u", self.u.copy()),
                         ("payload", self.plant.payload_position()), ("nav", self.nav_state), ("armed", self.armed)):
                self.rec[k].append(v)
        self.send_due(t_wall_fn)

    def run(self, duration: float, *, engage_timeout: float = 20.0) -> VehicleResult:
        wall = time.monotonic
        self.t_wall0 = wall()
        k = 0
        progress_next = 0.0
        try:
            while True:
                if self.lockstep is None:
                    t_target = k * self.DT
                    # wait for the tick, processing datagrams as they arrive (their wall time is the latency's)
                    while True:
                        now = wall() - self.t_wall0
                        if now >= t_target:
                            break
                        r, _, _ = select.select([self.sock], [], [], t_target - now)
                        if r:
                            self.t = now
                            self._drain(wall)
                    self.t = t_target
                    self._drain(wall)
                    self.tick(wall)
                else:
                    self.t = k * self.DT
                    pending = getattr(self, "_pending", [])
                    self._pending = []
                    for data, tw in pending:
                        self._process(data, tw)
                    self._drain(wall)
                    self.tick(wall)
                    self._clock_handshake(k, wall)
                k += 1
                tm = self.tm()
                if tm is None and self.t > engage_timeout:
                    raise VehicleError(f"not armed in OFFBOARD within {engage_timeout} s of vehicle time "
                                       f"(nav_state {NAV_NAMES.get(self.nav_state)}, armed {self.armed})")
                if tm is not None and tm >= duration - 1e-9:
                    break
                if tm is not None and tm >= progress_next:
                    print(f"[mavlink_vehicle] t = {tm:.1f} s, {NAV_NAMES.get(self.nav_state)}, "
                          f"armed {self.armed}", file=sys.stderr)
                    progress_next += 5.0
        finally:
            self.sock.close()
            if self.clock is not None:
                self.clock.close()
        return self.result()

    def _clock_handshake(self, k, wall):
        t_us = int(round(self.t * 1e6))
        self.clock.sendto(struct.pack(CLOCK_FMT, CLOCK_REQ, k & 0xFFFFFFFF, t_us), self.lockstep)
        deadline = wall() + 10.0
        self._pending = []
        while True:
            left = deadline - wall()
            if left <= 0:
                raise VehicleError(f"lock-step: the companion's clock socket {self.lockstep[0]}:{self.lockstep[1]} "
                                   f"did not answer tick {k} (t = {t_us} us) within 10 s")
            r, _, _ = select.select([self.clock, self.sock], [], [], left)
            if self.sock in r:
                self._drain(wall, hold=self._pending)
            if self.clock in r:
                try:
                    data, _ = self.clock.recvfrom(64)
                except BlockingIOError:
                    continue
                if len(data) == 16:
                    magic, seq, tu = struct.unpack(CLOCK_FMT, data)
                    if magic == CLOCK_REP and seq == (k & 0xFFFFFFFF) and tu == t_us:
                        self._drain(wall, hold=self._pending)
                        return

    def result(self) -> VehicleResult:
        from .closedloop import LoopRecord
        from ..generator import model as mdl
        n = len(self.rec["t"])
        nx = mdl.NX
        rec = LoopRecord(np.array(self.rec["t"]), np.array(self.rec["x_true"]).reshape(n, nx),
                         np.full((n, nx), np.nan), np.array(self.rec["u"]).reshape(n, 3),
                         np.array(self.rec["payload"]).reshape(n, 3), np.full((n, 3), np.nan),
                         np.zeros(n, int), np.zeros(n, int), np.zeros(n, int), np.full(n, np.nan), np.full(n, np.nan),
                         kf_P_trace=np.full(n, np.nan), precision={"mavlink_vehicle": "python"})
        link = {"sent": dict(self.counts["sent"]), "received": dict(self.counts["received"]),
                "dropped_out": int(self.faults.counts["lost_out"] + self.faults.counts["outage_out"]),
                "dropped_in": int(self.faults.counts["lost_in"] + self.faults.counts["outage_in"]),
                "faults": dict(self.faults.counts),
                **{k: int(self.counts[k]) for k in ("bad_crc", "bad_signature", "unknown", "malformed",
                                                      "wrong_target", "ignored_setpoints", "send_errors")}}
        rtt = self.timesync["rtt_ms"]
        info = {"timesync": {"requests_answered": self.timesync["requests_answered"],
                             "replies": self.timesync["replies"],
                             "rtt_ms_median": float(np.median(rtt)) if rtt else None},
                "params": self.params, "heading_rad": self.heading, "t_engage_s": self.t_engage,
                # every ODOMETRY sent in OFFBOARD, and those answered by a setpoint within one cycle (10 ms)
                "odometry_in_offboard": len(self.odom_offboard),
                "odometry_answered_within_cycle": sum(1 for ms in self.odom_offboard if ms in self.odom_answered),
                "lockstep": self.lockstep is not None}
        t0 = self.t_engage if self.t_engage is not None else 0.0      # times: mission time (negative before it)

        def mt(rows):
            return [(round(r[0] - t0, 4), *r[1:]) for r in rows]
        return VehicleResult(rec, np.array(self.rec["nav"], int), np.array(self.rec["armed"], bool),
                             mt(self.transitions), mt(self.failsafes), mt(self.acks), link, self.latency, self.gaps,
                             info)


def _addr(s: str) -> tuple:
    host, port = s.rsplit(":", 1)
    return host, int(port)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen.sim.mavlink_vehicle", description=__doc__.split("\n")[0])
    ap.add_argument("--config")
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--bind", default="127.0.0.1:14580")
    ap.add_argument("--companion", default="127.0.0.1:14540")
    ap.add_argument("--lockstep")
    ap.add_argument("--plant", default="mujoco", choices=("mujoco", "rigid"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--heading", type=float, default=0.7)
    ap.add_argument("--hover-throttle", type=float, default=0.5)
    ap.add_argument("--signing-key", help="64 hex digits")
    ap.add_argument("--loss", type=float, nargs="+", help="P (both ways) or P_OUT P_IN")
    ap.add_argument("--duplicate", type=float, default=0.0)
    ap.add_argument("--reorder", type=float, default=0.0)
    ap.add_argument("--outage", type=float, nargs=2, metavar=("T_START", "LENGTH"))
    ap.add_argument("--fault-seed", type=int, default=0)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--engage-timeout", type=float, default=20.0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    from ..generator import config
    cfg = config.load(a.config) if a.config else config.load_default()
    loss = a.loss or [0.0]
    faults = LinkFaults(loss_out=loss[0], loss_in=loss[-1], duplicate=a.duplicate, reorder=a.reorder,
                        outage=tuple(a.outage) if a.outage else None, seed=a.fault_seed)
    params = {}
    for kv in a.param:
        k, v = kv.split("=", 1)
        params[k] = int(v) if v.lstrip("-").isdigit() else float(v)
    veh = MavlinkVehicle(cfg, plant=a.plant, seed=a.seed, heading=a.heading, hover_throttle=a.hover_throttle,
                         bind=_addr(a.bind), companion=_addr(a.companion),
                         lockstep=_addr(a.lockstep) if a.lockstep else None, faults=faults,
                         signing_key=bytes.fromhex(a.signing_key) if a.signing_key else None, params=params)
    print(f"[mavlink_vehicle] bound {a.bind}, companion {a.companion}, "
          f"{'lock-step ' + a.lockstep if a.lockstep else 'real time'}", file=sys.stderr)
    try:
        res = veh.run(a.duration, engage_timeout=a.engage_timeout)
    except VehicleError as e:
        print(f"[mavlink_vehicle] error: {e}", file=sys.stderr)
        return 2
    r = res.record
    out = {"summary": res.summary(), "record": {"t": r.t.tolist(), "x_true": r.x_true.tolist(), "u": r.u.tolist(),
                                                "payload": r.payload.tolist(), "nav_state": res.nav_state.tolist(),
                                                "armed": res.armed.tolist()}}
    with open(a.out, "w") as fh:
        json.dump(out, fh, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    print(f"[mavlink_vehicle] done: {len(r.t)} ticks, wrote {a.out}", file=sys.stderr)
    return 0


__all__ = ["LinkFaults", "MavlinkVehicle", "VehicleResult", "VehicleError", "Event", "attitude_of_tilt",
           "tilt_of_attitude", "command_of_setpoint"]

if __name__ == "__main__":
    sys.exit(main())
