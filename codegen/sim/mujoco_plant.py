"""High-fidelity plant in MuJoCo: not the controller's model.

- UAV: a free rigid body (mass m_u, inertia of a 650-class quadrotor, diag(0.08, 0.08, 0.15) kg m^2).
- Cable: a chain of n rigid links (default 10) joined by ball joints with viscous damping, total
  mass `cable_mass` (default 0.05 kg), attached at the UAV's centre of mass (no torque on the UAV,
  as in the model's assumption) and at the payload.
- Payload: a rigid sphere of mass m_l at the end of the chain.
- Linear air drag on the UAV and the payload (d_uav, d_l, relative to an optional constant wind
  `wind` plus an optional time-varying gust `gust(t)`, e.g. sim/turbulence.DrydenGust), applied as
  forces. The wind is in the world frame of the model and of this plant: x, y horizontal, z up
  (MuJoCo's gravity is -z), so wind (3, 0, 0) blows towards +x and pushes the vehicle that way.
- Flight controller: a real inner loop at the physics rate (PX4-like cascade), not the model's
  first-order lag: thrust along the body z axis through a first-order motor lag (time constant
  `motor_tau`, 0.03 s) and limited to [0, thrust_max]; an attitude P loop (gain `k_att`, 5 1/s)
  on the geometric attitude error to the commanded pitch and roll at the held heading (psi = 0),
  giving body-rate set points limited to `rate_max` (3 rad/s), and a rate loop
  tau = J (k_rate (w_sp - w)) + w x J w with k_rate = 25 1/s, torques limited to `torque_max`
  (2 N m per axis).

The 13-state vector of the controller's model is read off the simulation: UAV position,
velocity and attitude (R = Rz(psi) Ry(theta) Rx(phi)), the thrust, and the payload angles and
rates of the line from the UAV to the payload (the chain need not be straight).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._extras import check
from ..generator import model as mdl


@dataclass(frozen=True)
class MujocoParams:
    links: int = 10
    cable_mass: float = 0.05        # [kg] total
    joint_damping: float = 0.002    # [N m s / rad] per ball joint
    inertia: tuple = (0.08, 0.08, 0.15)   # UAV [kg m^2]
    motor_tau: float = 0.03         # [s]
    k_att: float = 5.0              # attitude loop [1/s]
    k_rate: float = 25.0            # rate loop [1/s]
    rate_max: float = 3.0           # [rad/s]
    torque_max: float = 2.0         # [N m]
    thrust_ratio_max: float = 2.5   # thrust limit / hover thrust of the UAV + payload [-]
    wind: tuple = (0.0, 0.0, 0.0)   # [m/s] constant, world frame (z up)
    gust: object = None             # callable t [s] -> (3,) [m/s] added to wind at each physics step, or None
    timestep: float = 0.001         # [s]


def _xml(p: mdl.PayloadModel, q: MujocoParams) -> str:
    m = p.params
    n = q.links
    L = m.cable_length / n
    mc = q.cable_mass / n
    ixx, iyy, izz = q.inertia
    chain_open, chain_close = [], []
    for k in range(n):
        pos = "0 0 0" if k == 0 else f"0 0 {-L!r}"
        chain_open.append(
            f'<body name="link{k}" pos="{pos}">'
            f'<joint name="ball{k}" type="ball" damping="{q.joint_damping!r}"/>'
            f'<geom type="capsule" fromto="0 0 0 0 0 {-L!r}" size="0.005" mass="{mc!r}" contype="0" conaffinity="0"/>')
        chain_close.append("</body>")
    payload = (f'<body name="payload" pos="0 0 {-L!r}"><geom type="sphere" size="0.1" mass="{m.payload_mass!r}" '
               f'contype="0" conaffinity="0"/></body>')
    return f"""<mujoco model="uav_payload">
  <option timestep="{q.timestep!r}" gravity="0 0 {-m.gravity!r}" integrator="implicitfast"/>
  <worldbody>
    <body name="uav" pos="0 0 0">
      <freejoint name="uav_free"/>
      <inertial pos="0 0 0" mass="{m.uav_mass!r}" diaginertia="{ixx!r} {iyy!r} {izz!r}"/>
      {''.join(chain_open)}{payload}{''.join(chain_close)}
    </body>
  </worldbody>
</mujoco>"""


def _vee(M):
    return np.array([M[2, 1], M[0, 2], M[1, 0]])


def _rot(theta, phi):
    """R_BW = Ry(theta) Rx(phi) (heading 0)."""
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    Ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    return Ry @ Rx


class MujocoPlant:
    """Same interface as Plant: .x (13 model states), .t, .step(u, duration), .payload_position()."""

    def __init__(self, model: mdl.PayloadModel, params: MujocoParams | None = None):
        check("sim", "mujoco", what="the MuJoCo plant")
        import mujoco
        self._mj = mujoco
        self.model = model
        self.q = params or MujocoParams()
        self.m = mujoco.MjModel.from_xml_string(_xml(model, self.q))
        self.d = mujoco.MjData(self.m)
        self.uav = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, "uav")
        self.pay = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, "payload")
        self.J = np.diag(self.q.inertia)
        g = model.params.gravity
        self.total_mass = model.params.uav_mass + model.params.payload_mass + self.q.cable_mass
        self.thrust_max = self.q.thrust_ratio_max * (model.params.uav_mass + model.params.payload_mass) * g
        self.thrust = self.total_mass * g       # motors start at hover of the whole vehicle
        self.t = 0.0
        self._k = 0                              # physics steps taken (the gust's clock: k timestep)
        self._t_asked = 0.0                      # [s] the durations step() was asked for, summed
        mujoco.mj_forward(self.m, self.d)
        self.x = self._state()

    # ---- the flight controller and the applied forces, once per physics step ----
    def _forces(self, u, extra=None, t=0.0):
        d, q = self.d, self.q
        R = d.xmat[self.uav].reshape(3, 3)
        w_body = d.qvel[3:6].copy()                  # free joint: angular velocity in the body frame
        F_cmd = float(np.clip(u[2], 0.0, self.thrust_max))
        self.thrust += (F_cmd - self.thrust) * (1.0 - np.exp(-q.timestep / q.motor_tau))
        Rd = _rot(float(u[0]), float(u[1]))
        e_R = 0.5 * _vee(Rd.T @ R - R.T @ Rd)
        w_sp = np.clip(-q.k_att * e_R, -q.rate_max, q.rate_max)
        tau = self.J @ (q.k_rate * (w_sp - w_body)) + np.cross(w_body, self.J @ w_body)
        tau = np.clip(tau, -q.torque_max, q.torque_max)
        wind = np.asarray(q.wind) if q.gust is None else np.asarray(q.wind, dtype=float) + q.gust(t)
        v_uav = d.qvel[0:3]
        v_pay = self._body_velocity(self.pay)
        pm = self.model.params
        f = np.zeros((self.m.nbody, 6))
        f[self.uav, 0:3] = R[:, 2] * self.thrust - pm.uav_drag * (v_uav - wind)
        f[self.uav, 3:6] = R @ tau
        f[self.pay, 0:3] = -pm.payload_drag * (v_pay - wind)
        if extra is not None:
            f[self.uav, 0:3] += extra[0:3]
            f[self.pay, 0:3] += extra[3:6]
        d.xfrc_applied[:] = f

    def _body_velocity(self, body):
        res = np.zeros(6)
        self._mj.mj_objectVelocity(self.m, self.d, self._mj.mjtObj.mjOBJ_BODY, body, res, 0)
        return res[3:6]

    def step(self, u, duration: float, force=None) -> np.ndarray:
        """Advance by duration [s] with the command u (and external forces [on UAV; on payload] [N])."""
        # The physics clock follows the time asked for in total, not each call rounded to whole steps:
        # a segment shorter than half a step (a command latency within 0.5 ms of a multiple of the
        # loop interval splits the loop's 10 ms into 9.9 + 0.1 ms) takes no step, and the plant's time
        # stays within half a step of its caller's (rounded per call, with at least one step each,
        # such a split took 11 steps per 10 ms: the plant ran 10 % fast).
        self._t_asked += duration
        n = int(round(self._t_asked / self.q.timestep)) - self._k
        extra = None if force is None else np.asarray(force, dtype=float)
        for _ in range(max(n, 0)):
            self._forces(u, extra, self._k * self.q.timestep)
            self._mj.mj_step(self.m, self.d)
            self._k += 1
        self.t = self._k * self.q.timestep
        x = self._state()
        if not np.all(np.isfinite(x)):
            raise ValueError(f"MuJoCo plant state not finite at t = {self.t:.3f} s")
        self.x = x
        return x

    def _state(self) -> np.ndarray:
        d = self.d
        s = d.xpos[self.uav].copy()
        v = d.qvel[0:3].copy()
        R = d.xmat[self.uav].reshape(3, 3)
        theta = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
        phi = float(np.arctan2(R[2, 1], R[2, 2]))
        rel = d.xpos[self.pay] - s
        drel = self._body_velocity(self.pay) - v
        r = np.linalg.norm(rel)
        n = rel / r
        ndot = (drel - n * (n @ drel)) / r
        th_l = float(-np.arcsin(np.clip(n[0], -1.0, 1.0)))
        ph_l = float(np.arctan2(n[1], -n[2]))
        dth_l = float(-ndot[0] / np.cos(th_l))
        dph_l = float((ndot[1] * (-n[2]) + n[1] * ndot[2]) / (n[1] ** 2 + n[2] ** 2))
        return np.array([s[0], s[1], s[2], th_l, ph_l, v[0], v[1], v[2], dth_l, dph_l, theta, phi, self.thrust])

    def payload_position(self, x=None) -> np.ndarray:
        return self.d.xpos[self.pay].copy()

    def energy(self) -> float:
        """Kinetic + potential energy of all bodies [J] (mj_energyPos/Vel)."""
        self._mj.mj_energyPos(self.m, self.d)
        self._mj.mj_energyVel(self.m, self.d)
        return float(self.d.energy[0] + self.d.energy[1])
