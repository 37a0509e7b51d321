"""Flight logs for identification (`python -m codegen identify`, `identify --payload`).

`fly` flies the MuJoCo plant (mujoco_plant.py: a P attitude loop of gain k_att on a rate loop and
a first-order motor lag, not the model's first-order lag) in open loop from hover on an excitation
of the attitude and thrust set points (random steps, alternating in sign around hover, one
independent sequence per channel), samples it at the set-point rate with sensor noise, and `write_csv`
/ `write_ulog` store it as the two kinds of log `identify` reads.

CSV (one header line, comma-separated, SI units): ``t`` [s], ``theta_cmd``, ``phi_cmd`` [rad],
``F_cmd`` [N], ``theta``, ``phi`` [rad], ``F`` [N] -- the model's names (codegen/generator/names.py):
theta > 0 tilts the thrust forward, phi > 0 to the right, F is the total thrust.

ULog: written here byte by byte after PX4's ULog specification (PX4-Autopilot
docs/en/dev_log/ulog_file_format.md, commit 1e905bd5dc0b81d4421328008239c430894ba1f8: header
"ULog" 0x01 0x12 0x35, version, start time; a 'B' flag-bits message first; 'I' information, 'F'
formats (nested types allowed), 'A' subscriptions, 'D' data; little endian, fields packed). Topics,
with PX4's field lists (the commits are those of the .msg files read):
- vehicle_attitude_setpoint (msg/versioned/VehicleAttitudeSetpoint.msg at PX4 03bf4a5e, as
  host_tests/px4_standin/msg/fields.toml): q_d (w x y z, FRD body -> NED) and thrust_body
  (normalized, thrust_body[2] = -throttle);
- vehicle_attitude (msg/versioned/VehicleAttitude.msg at 03bf4a5e): q;
- hover_thrust_estimate (msg/HoverThrustEstimate.msg at 03bf4a5e): hover_thrust, valid;
- esc_status (msg/EscStatus.msg with msg/EscReport.msg at PX4 01e5e962): esc_count and
  esc[i].esc_rpm, the measured motor speeds; a propeller's thrust is proportional to its speed
  squared, so the rotors' total thrust is F = k_f sum_i rpm_i^2.
- vehicle_local_position (msg/versioned/VehicleLocalPosition.msg at 03bf4a5e, as
  host_tests/px4_standin/msg/fields.toml; the same field list at PX4 15b82b4a): x, y, z (NED:
  north = the model's x, east = -y, down = -z) and vx, vy, vz, with the valid flags, heading 0 and
  eph / epv the position sensor's standard deviations; written only by a log that has the UAV's
  position (`from_loop`, `simulate --log`).
The throttle maps to newtons linearly through hover, as firmware_module/adapter/sp_adapter.h does
(F = throttle / hover_throttle x (m_u + m_l + m_c) g, m_c the configuration's cable mass).

Logs of every flight (`simulate ... --log FILE`): `from_loop` turns a closed-loop record
(closedloop.LoopRecord) into a FlightLog with what a vehicle logs and nothing else: the commands
sent, the attitude and the UAV's position as the filter saw them (the loop's own sensor model
replayed with its seed: the same noise, sample for sample), the thrust as ESC rpm (each motor's
share with THRUST_NOISE, rounded to whole rpm) and the velocity with VELOCITY_NOISE (PX4 logs its
estimator's velocity; no sensor of the loop measures it). No payload state: PX4 has none. `save`
writes CSV (the columns above, then x, y, z, vx, vy, vz) or ULog by the file's suffix; the readers
are workflows/identify.read_log's (the position with position=True, for identify --payload).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..generator import model as mdl
from ..generator.config import Config
from .mujoco_plant import MujocoParams, MujocoPlant

#: the three flight-controller states of the model's state vector: theta, phi, F
_FCU_IDX = tuple(mdl.STATE_NAMES.index(n) for n in ("theta", "phi", "F"))
CSV_COLUMNS = ("t", "theta_cmd", "phi_cmd", "F_cmd", "theta", "phi", "F")
#: the CSV's position and velocity columns (a flight's log; model frame, z up) [m], [m/s]
CSV_POSITION = ("x", "y", "z", "vx", "vy", "vz")
#: std of each motor's thrust in a flight's log, fraction of its share [-] (as Noise.thrust)
THRUST_NOISE = 0.01
#: [m/s] std of the logged velocity (an RTK receiver's velocity noise is about 2 cm/s)
VELOCITY_NOISE = 0.02
#: motor speed at hover [rpm] (sets k_f: the rpm's scale, which the readers do not need)
HOVER_RPM = 5000.0


@dataclass(frozen=True)
class Excitation:
    duration: float = 4.0            # [s] after the lead-in
    lead_in: float = 0.3             # [s] of hover before the first step
    rate: float = 100.0              # set-point and log rate [Hz]
    tilt_amplitude: float = 0.06     # [rad] largest step level of theta_cmd, phi_cmd
    thrust_amplitude: float = 0.1    # largest step level of F_cmd, fraction of hover thrust [-]
    hold: tuple = (0.6, 1.2)         # [s] range of each step's length (uniform): long enough for a
                                     # response of 0.3 s (k_att 3) to settle
    seed: int = 0


@dataclass(frozen=True)
class Noise:
    attitude: float = 0.003          # [rad] std, as the simulation's attitude sensor (sensors.py)
    thrust: float = 0.01             # std of each motor's thrust, fraction of its hover share [-]
    seed: int = 1


@dataclass
class FlightLog:
    t: np.ndarray                    # [s] sample times, uniform
    cmd: np.ndarray                  # (n, 3) theta_cmd, phi_cmd [rad], F_cmd [N], held from t[k] to t[k+1]
    meas: np.ndarray                 # (n, 3) theta, phi [rad], F [N] measured at t[k] (with noise)
    true: np.ndarray                 # (n, 3) the same without noise
    hover_thrust: float              # [N] (m_u + m_l + m_c) g of the configuration
    rpm: np.ndarray = field(default=None)  # (n, 4) measured motor speeds [rpm]
    k_f: float = 0.0                 # [N / rpm^2] per motor
    pos: np.ndarray = field(default=None)  # (n, 3) measured UAV position [m] (model frame, z up), or None
    vel: np.ndarray = field(default=None)  # (n, 3) logged UAV velocity [m/s], or None
    pos_std: tuple = (0.0, 0.0)      # [m] the position sensor's std, horizontal and vertical (eph, epv)


def _rpm(thrust: np.ndarray, hover: float, std: float, rng) -> tuple[np.ndarray, float, np.ndarray]:
    """Four motors, each carrying a quarter of `thrust` [N] with its own relative noise `std`,
    measured as whole rpm (hover at HOVER_RPM): (rpm (n, 4), k_f, the thrust they measure [N])."""
    share = np.asarray(thrust)[:, None] / 4.0 * (1.0 + std * rng.standard_normal((len(thrust), 4)))
    k_f = (hover / 4.0) / HOVER_RPM ** 2
    rpm = np.rint(np.sqrt(np.maximum(share, 0.0) / k_f))
    return rpm, k_f, k_f * np.sum(rpm ** 2, axis=1)


def from_loop(rec, hover_thrust: float, sensors, seed: int = 0) -> FlightLog:
    """The log of a closed-loop flight (closedloop.LoopRecord `rec`, flown with `sensors`): per loop
    step k, the command sent at t[k] (held to t[k+1]), the attitude and position measured at t[k]
    (`sensors` replayed: a fresh copy with its seed draws the loop's noise again), the thrust
    as ESC rpm and the velocity with noise (THRUST_NOISE, VELOCITY_NOISE; seeded by `seed`).
    hover_thrust: (m_u + m_l + m_c) g of the configuration flown [N] (the throttle's scale in a ULog)."""
    import dataclasses
    replay = dataclasses.replace(sensors)          # __post_init__ restarts its generator at its seed
    y = np.empty((len(rec.t), 5))
    held = None
    from ..generator.names import GROUP_POSITION
    for k, (tk, xk) in enumerate(zip(rec.t, rec.x_true)):
        y[k], mask = replay.measure(xk, tk)
        if mask & GROUP_POSITION:
            held = y[k, 0:3].copy()
        elif held is not None:                     # a dropped position sample: the last one held
            y[k, 0:3] = held
    rng = np.random.default_rng(seed + 1)
    true = rec.x_true[:, list(_FCU_IDX)]
    rpm, k_f, thrust = _rpm(true[:, 2], hover_thrust, THRUST_NOISE, rng)
    meas = np.column_stack([y[:, 3], y[:, 4], thrust])
    vi = [mdl.STATE_NAMES.index(n) for n in ("vx", "vy", "vz")]
    vel = rec.x_true[:, vi] + VELOCITY_NOISE * rng.standard_normal((len(rec.t), 3))
    return FlightLog(t=np.asarray(rec.t, dtype=float), cmd=np.asarray(rec.u, dtype=float), meas=meas, true=true,
                     hover_thrust=hover_thrust, rpm=rpm, k_f=k_f, pos=y[:, 0:3].copy(), vel=vel,
                     pos_std=(float(sensors.pos_std_xy), float(sensors.pos_std_z)))


def save(log: FlightLog, path: Path, hover_throttle: float = 0.5) -> Path:
    """Write the log as a PX4 ULog (suffix .ulg) or as CSV (.csv); another suffix is a ValueError."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ulg":
        return write_ulog(log, path, hover_throttle)
    if suffix == ".csv":
        return write_csv(log, path)
    raise ValueError(f"{path}: the log's suffix must be .ulg (PX4 ULog) or .csv, got {suffix or 'none'!r}")


def _steps(rng, n, dt, hold, amplitude, lead):
    """Piecewise-constant levels, alternating in sign, |level| in [amplitude/2, amplitude]."""
    out = np.zeros(n)
    k = int(round(lead / dt))
    sign = 1.0 if rng.random() < 0.5 else -1.0
    while k < n:
        m = max(1, int(round(rng.uniform(*hold) / dt)))
        out[k:k + m] = sign * amplitude * rng.uniform(0.5, 1.0)
        sign = -sign
        k += m
    return out


def excitation(exc: Excitation, hover: float) -> tuple[np.ndarray, np.ndarray]:
    """(t [n], u [n, 3]): the set points around hover (theta = phi = 0, F = hover [N])."""
    dt = 1.0 / exc.rate
    n = int(round((exc.lead_in + exc.duration) * exc.rate))
    rng = np.random.default_rng(exc.seed)
    u = np.empty((n, 3))
    u[:, 0] = _steps(rng, n, dt, exc.hold, exc.tilt_amplitude, exc.lead_in)
    u[:, 1] = _steps(rng, n, dt, exc.hold, exc.tilt_amplitude, exc.lead_in)
    u[:, 2] = hover * (1.0 + _steps(rng, n, dt, exc.hold, exc.thrust_amplitude, exc.lead_in))
    return np.arange(n) * dt, u


def fly(cfg: Config, params: MujocoParams | None = None, exc: Excitation | None = None,
        noise: Noise | None = None) -> FlightLog:
    """Fly the MuJoCo plant in open loop on the excitation; sample at exc.rate."""
    params = params or MujocoParams()
    exc = exc or Excitation()
    noise = noise or Noise()
    plant = MujocoPlant(mdl.derive_from_config(cfg), params)
    # the set points' hover: the plant's whole weight (with the cable), which it starts at
    hover_cmd = plant.total_mass * cfg.model.gravity
    t, u = excitation(exc, hover_cmd)
    dt = 1.0 / exc.rate
    true = np.empty((len(t), 3))
    for k in range(len(t)):
        x = plant.x
        true[k] = x[list(_FCU_IDX)]
        plant.step(u[k], dt)
    rng = np.random.default_rng(noise.seed)
    meas = true.copy()
    meas[:, 0:2] += noise.attitude * rng.standard_normal((len(t), 2))
    # four motors, each carrying a quarter of the thrust, each with its own noise; measured as rpm
    rpm, k_f, meas[:, 2] = _rpm(true[:, 2], hover_cmd, noise.thrust, rng)
    return FlightLog(t=t, cmd=u, meas=meas, true=true, hover_thrust=cfg.hover_thrust, rpm=rpm, k_f=k_f)


# ---------------------------------------------------------------- CSV

def write_csv(log: FlightLog, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols, data = CSV_COLUMNS, [log.t, log.cmd, log.meas]
    if log.pos is not None:
        cols, data = cols + CSV_POSITION, data + [log.pos, log.vel]
    np.savetxt(path, np.column_stack(data), delimiter=",", header=",".join(cols), comments="", fmt="%.9g")
    return path


# ---------------------------------------------------------------- ULog

_TYPES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
          "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c"}


class UlogWriter:
    """A minimal ULog (version 1) writer after PX4's specification (see the module's docstring)."""

    def __init__(self, start_us: int = 0):
        self.formats: dict[str, list[tuple[str, int, str]]] = {}
        self.buf = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", start_us))
        # 'B' flag bits: no compatible or incompatible flags, no appended data (msg_size 40)
        self._msg(b"B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
        self.subs: dict[int, str] = {}

    def _msg(self, kind: bytes, payload: bytes):
        self.buf += struct.pack("<HB", len(payload), kind[0]) + payload

    def info(self, key: str, value: str):
        raw = value.encode()
        k = f"char[{len(raw)}] {key}".encode()
        self._msg(b"I", bytes([len(k)]) + k + raw)

    def format(self, name: str, fields: list[str]):
        """fields: "type name" or "type[n] name", ULog types or the name of a format given before."""
        parsed = []
        for f in fields:
            typ, fname = f.split()
            n = 1
            if "[" in typ:
                typ, n = typ[:-1].split("[")
                n = int(n)
            if typ not in _TYPES and typ not in self.formats:
                raise ValueError(f"{name}.{fname}: unknown type {typ}")
            parsed.append((typ, n, fname))
        self.formats[name] = parsed
        self._msg(b"F", f"{name}:{''.join(f + ';' for f in fields)}".encode())

    def subscribe(self, name: str, multi_id: int = 0) -> int:
        msg_id = len(self.subs)
        self.subs[msg_id] = name
        self._msg(b"A", struct.pack("<BH", multi_id, msg_id) + name.encode())
        return msg_id

    def _pack(self, name: str, values: dict) -> bytes:
        out = bytearray()
        for typ, n, fname in self.formats[name]:
            v = values.get(fname, 0 if n == 1 else [0] * n)
            items = [v] if n == 1 else list(v)
            if len(items) != n:
                raise ValueError(f"{name}.{fname}: expected {n} values, got {len(items)}")
            for item in items:
                if typ in self.formats:
                    out += self._pack(typ, item or {})
                else:
                    out += struct.pack("<" + _TYPES[typ], item)
        return bytes(out)

    def data(self, msg_id: int, values: dict):
        self._msg(b"D", struct.pack("<H", msg_id) + self._pack(self.subs[msg_id], values))

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(bytes(self.buf))
        return path


def tilt_to_quat(theta, phi):
    """PX4 q (w x y z, FRD body -> NED) of the model's (theta, phi) at heading 0: the NED Euler
    angles roll = phi, pitch = -theta, yaw = 0 (sp_adapter.h: R_NED = T R_M D with T = D at psi = 0;
    D Ry(theta) Rx(phi) D = Ry(-theta) Rx(phi))."""
    r, p = 0.5 * np.asarray(phi), -0.5 * np.asarray(theta)
    cr, sr, cp, sp = np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    return np.stack([cr * cp, sr * cp, cr * sp, -sr * sp], axis=-1)   # q = q_y(pitch) q_x(roll)


ATTITUDE_SETPOINT = ["uint64_t timestamp", "float yaw_sp_move_rate", "float[4] q_d", "float[3] thrust_body"]
ATTITUDE = ["uint64_t timestamp", "uint64_t timestamp_sample", "float[4] q", "float[4] delta_q_reset",
            "uint8_t quat_reset_counter"]
HOVER_THRUST = ["uint64_t timestamp", "uint64_t timestamp_sample", "float hover_thrust", "float hover_thrust_var",
                "float accel_innov", "float accel_innov_var", "float accel_innov_test_ratio", "float accel_noise_var",
                "bool valid"]
ESC_REPORT = ["uint64_t timestamp", "uint32_t esc_errorcount", "int32_t esc_rpm", "float esc_voltage",
              "float esc_current", "float esc_temperature", "float motor_temperature", "uint8_t esc_address",
              "uint8_t esc_cmdcount", "uint8_t esc_state", "uint8_t actuator_function", "uint16_t failures",
              "int8_t esc_power"]
LOCAL_POSITION = ["uint64_t timestamp", "uint64_t timestamp_sample", "bool xy_valid", "bool z_valid", "bool v_xy_valid",
                  "bool v_z_valid", "float x", "float y", "float z", "float[2] delta_xy", "uint8_t xy_reset_counter",
                  "float delta_z", "uint8_t z_reset_counter", "float vx", "float vy", "float vz", "float z_deriv",
                  "float[2] delta_vxy", "uint8_t vxy_reset_counter", "float delta_vz", "uint8_t vz_reset_counter",
                  "float ax", "float ay", "float az", "float heading", "float heading_var", "float unaided_heading",
                  "float delta_heading", "uint8_t heading_reset_counter", "bool heading_good_for_control",
                  "float tilt_var", "bool xy_global", "bool z_global", "uint64_t ref_timestamp", "double ref_lat",
                  "double ref_lon", "float ref_alt", "bool dist_bottom_valid", "float dist_bottom",
                  "float dist_bottom_var", "float delta_dist_bottom", "uint8_t dist_bottom_reset_counter",
                  "uint8_t dist_bottom_sensor_bitfield", "float eph", "float epv", "float evh", "float evv",
                  "bool dead_reckoning", "float vxy_max", "float vz_max", "float hagl_min", "float hagl_max_z",
                  "float hagl_max_xy"]
ESC_STATUS = ["uint64_t timestamp", "uint16_t counter", "uint16_t motor_temperature_counter", "uint8_t esc_count",
              "uint8_t esc_connectiontype", "uint8_t esc_online_flags", "uint8_t esc_armed_flags", "esc_report[8] esc"]


def write_ulog(log: FlightLog, path: Path, hover_throttle: float = 0.5, t0_us: int = 10_000_000,
               topics: tuple = ("vehicle_attitude_setpoint", "vehicle_attitude", "hover_thrust_estimate",
                                "esc_status", "vehicle_local_position")) -> Path:
    """Write the log as a PX4 ULog (`topics`: which to include, for tests of bad logs;
    vehicle_local_position only if the log has the position)."""
    if log.pos is None:
        topics = tuple(tp for tp in topics if tp != "vehicle_local_position")
    w = UlogWriter(start_us=t0_us)
    w.info("sys_name", "suspended-payload-codegen flightlog (MuJoCo plant)")
    w.format("vehicle_attitude_setpoint", ATTITUDE_SETPOINT)
    w.format("vehicle_attitude", ATTITUDE)
    w.format("hover_thrust_estimate", HOVER_THRUST)
    w.format("esc_report", ESC_REPORT)
    w.format("esc_status", ESC_STATUS)
    w.format("vehicle_local_position", LOCAL_POSITION)
    ids = {name: w.subscribe(name) for name in topics}
    inf = float("inf")
    q_d = tilt_to_quat(log.cmd[:, 0], log.cmd[:, 1])
    q = tilt_to_quat(log.meas[:, 0], log.meas[:, 1])
    throttle = log.cmd[:, 2] / log.hover_thrust * hover_throttle
    for k, tk in enumerate(log.t):
        ts = t0_us + int(round(tk * 1e6))
        if "hover_thrust_estimate" in ids and k % 10 == 0:
            w.data(ids["hover_thrust_estimate"], {"timestamp": ts, "timestamp_sample": ts,
                                                   "hover_thrust": hover_throttle, "valid": True})
        if "vehicle_local_position" in ids:
            (x, y, z), (vx, vy, vz) = log.pos[k], log.vel[k]
            w.data(ids["vehicle_local_position"], {
                "timestamp": ts, "timestamp_sample": ts, "xy_valid": True, "z_valid": True, "v_xy_valid": True,
                "v_z_valid": True, "x": float(x), "y": -float(y), "z": -float(z), "vx": float(vx), "vy": -float(vy),
                "vz": -float(vz), "z_deriv": -float(vz), "heading": 0.0, "heading_good_for_control": True,
                "eph": log.pos_std[0], "epv": log.pos_std[1], "evh": VELOCITY_NOISE, "evv": VELOCITY_NOISE,
                "vxy_max": inf, "vz_max": inf, "hagl_min": inf, "hagl_max_z": inf, "hagl_max_xy": inf})
        if "vehicle_attitude" in ids:
            w.data(ids["vehicle_attitude"], {"timestamp": ts, "timestamp_sample": ts, "q": q[k].tolist()})
        if "esc_status" in ids:
            esc = [{"timestamp": ts, "esc_rpm": int(r), "esc_address": i + 1, "actuator_function": 101 + i}
                   for i, r in enumerate(log.rpm[k])] + [{}] * 4
            w.data(ids["esc_status"], {"timestamp": ts, "counter": k & 0xFFFF, "esc_count": 4,
                                       "esc_connectiontype": 5, "esc_online_flags": 0x0F,
                                       "esc_armed_flags": 0x0F, "esc": esc})
        if "vehicle_attitude_setpoint" in ids:
            w.data(ids["vehicle_attitude_setpoint"], {"timestamp": ts, "q_d": q_d[k].tolist(),
                                                      "thrust_body": [0.0, 0.0, -float(throttle[k])]})
    return w.save(path)


def main(argv=None) -> int:
    """python -m codegen.sim.flightlog --k-att K --out DIR: DIR/flight.csv and DIR/flight.ulg."""
    import argparse
    from ..generator import config
    ap = argparse.ArgumentParser(prog="python -m codegen.sim.flightlog", description=main.__doc__)
    ap.add_argument("--k-att", type=float, default=MujocoParams().k_att, help="attitude loop gain [1/s]")
    ap.add_argument("--duration", type=float, default=Excitation().duration, help="excitation [s]")
    ap.add_argument("--seed", type=int, default=0, help="excitation seed (the noise's is seed + 1)")
    ap.add_argument("--config", type=Path, default=None, help="configuration (default: the shipped one)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    log = fly(config.load(a.config), MujocoParams(k_att=a.k_att), Excitation(duration=a.duration, seed=a.seed),
              Noise(seed=a.seed + 1))
    print(write_csv(log, a.out / "flight.csv"), write_ulog(log, a.out / "flight.ulg"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
