"""Coupled UAV-payload model, derived symbolically in CasADi from the Lagrangian.

Generalized coordinates q = (x, y, z, theta_l, phi_l) (UAV position in the world frame, z up;
payload swing angles, R_LW = Rx(phi_l) Ry(theta_l)).  Taut cable of length l, a uniform rigid rod
of mass m_c (model.cable_mass; 0, the paper's massless cable, by default):

    s_l = s_uav + l [-sin(theta_l), cos(theta_l) sin(phi_l), -cos(theta_l) cos(phi_l)]

    T   = 1/2 (m_u |ds_uav|^2 + m_l |ds_l|^2) + T_c,   V = g (m_u z + m_l z_l) + V_c
    Ray = 1/2 d_uav |ds_uav|^2 + 1/2 d_l |ds_l|^2                 (linear air drag, Rayleigh)
    d/dt dL/dq' - dL/dq + dRay/dq' = [R_BW [0,0,F]^T ; 0 ; 0],    R_BW = Ry(theta) Rx(phi)

so M(q) q'' = Q_thrust - dRay/dq' + dL/dq - (d^2 L / dq' dq) q'.

The cable.  Its point at the fraction sigma in [0, 1] of its length from the UAV is
s(sigma) = (1 - sigma) s_uav + sigma s_l (the rod is straight), moving at
v(sigma) = (1 - sigma) v_u + sigma v_l (v_u = ds_uav, v_l = ds_l), with mass m_c dsigma, so

    T_c = m_c/2 int_0^1 |v(sigma)|^2 dsigma
        = m_c/2 (|v_u|^2 int (1-sigma)^2 + 2 v_u.v_l int sigma (1-sigma) + |v_l|^2 int sigma^2)
        = m_c/6 (|v_u|^2 + v_u.v_l + |v_l|^2)                    (the integrals are 1/3, 1/6, 1/3)
    V_c = m_c g int_0^1 z(sigma) dsigma = m_c g (z + z_l)/2          (its centre of mass)

(the rod's rotation about its own axis carries no energy: a line has no inertia about itself).
The cable has no drag of its own and its ends are the UAV's centre of mass and the payload, so it
adds no generalized force.  At hover it hangs straight down and the thrust carries the whole
vehicle: F0 = (m_u + m_l + m_c) g.  The small-swing frequency with it: swing_frequency.

The flight controller is a first-order lag per channel, a' = (K a_cmd - a) / tau.  Full state (13):
x y z theta_l phi_l vx vy vz dtheta_l dphi_l theta phi F; input (3): theta_cmd phi_cmd F_cmd.
Nothing here is typed in by hand beyond T, V, Ray and the thrust direction; M, the Coriolis
terms and the forces are CasADi's derivatives of them.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .config import Config, FcuParams, ModelParams
from .constants import JACOBIAN_ZERO

from .names import (INPUT_NAMES, INPUT_UNITS, MEASUREMENT_INDEX, MEASUREMENT_NAMES,  # noqa: F401 (re-exported)
                    MEASUREMENT_UNITS, NU, NX, NY, STATE_NAMES, STATE_UNITS, VEL_IDX, F_IDX, Z_IDX)

# Half-width of the region around theta_l = +-pi/2 (where M(q) is singular) that the
# reference simulation refuses to enter [rad].
SINGULARITY_MARGIN = 0.05


class SingularityError(RuntimeError):
    """The payload reached the mass-matrix singularity theta_l = +-pi/2 (the model is invalid there)."""


def _rx(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def _ry(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


@dataclass(frozen=True)
class PayloadModel:
    """The nonlinear model and the CasADi functions derived from it."""
    params: ModelParams
    fcu: FcuParams
    f: ca.Function            # (x[13], u[3]) -> dx/dt[13]
    f_dist: ca.Function       # (x[13], u[3], w[6]) -> dx/dt[13] with external forces w = [on UAV; on payload] [N]
    mass_matrix: ca.Function  # (q[5]) -> M[5x5]
    energy: ca.Function       # (x[13]) -> [T, V]
    payload_position: ca.Function  # (x[13]) -> s_l[3]
    x_hover: np.ndarray
    u_hover: np.ndarray

    @property
    def hover_thrust(self) -> float:
        return float(self.x_hover[F_IDX])


def derive(params: ModelParams, fcu: FcuParams) -> PayloadModel:
    m_u, m_l, l, g = params.uav_mass, params.payload_mass, params.cable_length, params.gravity
    d_u, d_l = params.uav_drag, params.payload_drag
    m_c = params.cable_mass

    q = ca.SX.sym("q", 5)
    dq = ca.SX.sym("dq", 5)
    att = ca.SX.sym("att", 3)      # theta, phi, F
    u = ca.SX.sym("u", 3)
    s_uav, th_l, ph_l = q[0:3], q[3], q[4]
    s_l = s_uav + _rx(ph_l) @ _ry(th_l) @ ca.vertcat(0, 0, -l)
    ds_uav = dq[0:3]
    ds_l = ca.jtimes(s_l, q, dq)

    T = 0.5 * (m_u * ca.dot(ds_uav, ds_uav) + m_l * ca.dot(ds_l, ds_l))
    V = g * (m_u * s_uav[2] + m_l * s_l[2])
    if m_c != 0.0:      # the uniform rod (module docstring); without it the massless cable's expressions exactly
        T = T + m_c / 6.0 * (ca.dot(ds_uav, ds_uav) + ca.dot(ds_uav, ds_l) + ca.dot(ds_l, ds_l))
        V = V + m_c * g * 0.5 * (s_uav[2] + s_l[2])
    L = T - V
    ray = 0.5 * d_u * ca.dot(ds_uav, ds_uav) + 0.5 * d_l * ca.dot(ds_l, ds_l)

    theta, phi, F = att[0], att[1], att[2]
    thrust = _ry(theta) @ _rx(phi) @ ca.vertcat(0, 0, F)          # R_BW [0,0,F]^T, psi = 0
    Q = ca.vertcat(thrust, 0, 0)
    w = ca.SX.sym("w", 6)            # external forces on the UAV and on the payload (world frame) [N]
    Q_w = ca.jacobian(s_uav, q).T @ w[0:3] + ca.jacobian(s_l, q).T @ w[3:6]

    dL_ddq = ca.gradient(L, dq)
    M = ca.jacobian(dL_ddq, dq)
    rhs = Q - ca.gradient(ray, dq) + ca.gradient(L, q) - ca.jacobian(dL_ddq, q) @ dq
    ddq = ca.solve(M, rhs)
    ddq_w = ca.solve(M, rhs + Q_w)

    K = fcu.gain
    tau = fcu.tau
    datt = ca.vertcat(*[(K[i] * u[i] - att[i]) / tau[i] for i in range(3)])

    x = ca.vertcat(q, dq, att)
    xdot = ca.vertcat(dq, ddq, datt)
    f = ca.Function("f", [x, u], [xdot], ["x", "u"], ["xdot"])
    f_dist = ca.Function("f_dist", [x, u, w], [ca.vertcat(dq, ddq_w, datt)], ["x", "u", "w"], ["xdot"])
    Mf = ca.Function("M", [q], [M], ["q"], ["M"])
    Ef = ca.Function("E", [x], [T, V], ["x"], ["T", "V"])
    slf = ca.Function("s_l", [x], [s_l], ["x"], ["s_l"])

    F0 = (m_u + m_l + m_c) * g
    x_h = np.zeros(NX)
    x_h[F_IDX] = F0
    u_h = np.array([0.0, 0.0, F0 / K[2]])
    return PayloadModel(params, fcu, f, f_dist, Mf, Ef, slf, x_h, u_h)


def derive_from_config(cfg: Config) -> PayloadModel:
    return derive(cfg.model, cfg.fcu)


def linearize(model: PayloadModel) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians A = df/dx, B = df/du at hover: dx' = A (x - x_hover) + B (u - u_hover)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    fx = model.f(x, u)
    jac = ca.Function("lin", [x, u], [ca.jacobian(fx, x), ca.jacobian(fx, u)])
    A, B = jac(model.x_hover, model.u_hover)
    A, B = np.array(A, dtype=float), np.array(B, dtype=float)
    # CasADi's symbolic solve of M(q) leaves round-off (~1e-17) where the exact Jacobian is 0;
    # entries below JACOBIAN_ZERO of the largest entry are set to exact zeros.
    for J in (A, B):
        J[np.abs(J) < JACOBIAN_ZERO * np.abs(J).max()] = 0.0
    return A, B


def force_jacobian(model: PayloadModel) -> np.ndarray:
    """Bw = df_dist/dw at hover (13 x 6): the state's response to external forces w = [on the
    UAV; on the payload] [N, world frame], cleaned of CasADi's round-off like linearize's."""
    x, u, w = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("w", 6)
    jac = ca.Function("lin_w", [x, u, w], [ca.jacobian(model.f_dist(x, u, w), w)])
    Bw = np.array(jac(model.x_hover, model.u_hover, np.zeros(6)), dtype=float)
    Bw[np.abs(Bw) < JACOBIAN_ZERO * np.abs(Bw).max()] = 0.0
    return Bw


def check_state(x: np.ndarray, t: float | None = None):
    """Raise SingularityError near theta_l = +-pi/2 and ValueError on a non-finite state."""
    where = f" at t = {t:.3f} s" if t is not None else ""
    if not np.all(np.isfinite(x)):
        bad = [STATE_NAMES[i] for i in np.flatnonzero(~np.isfinite(x))]
        raise ValueError(f"non-finite plant state{where}: {', '.join(bad)}")
    th = float(x[3])
    if abs(abs(th) - np.pi / 2) < SINGULARITY_MARGIN or abs(th) > np.pi / 2:
        raise SingularityError(
            f"payload angle theta_l = {th:.4f} rad{where} is within {SINGULARITY_MARGIN} rad of the "
            f"mass-matrix singularity at +-pi/2 (or beyond it); the taut-cable model is not valid there")


def mechanical_energy(model: PayloadModel, x: np.ndarray, thrust_potential: bool = True) -> float:
    """T + V, and with thrust_potential the work potential -F z of a constant vertical thrust F
    (at theta = phi = 0 the thrust is a constant vertical force, i.e. conservative)."""
    T, V = model.energy(x)
    e = float(T) + float(V)
    if thrust_potential:
        e -= float(x[F_IDX]) * float(x[Z_IDX])
    return e


def swing_frequency(params: ModelParams) -> float:
    """Undamped small-swing natural frequency [rad/s] of the coupled system at hover, attitude and
    thrust held (no horizontal force):

        w^2 = g m_t m_1 / (l (m_t m_2 - m_1^2)),   m_t = m_u + m_l + m_c,
              m_1 = m_l + m_c/2,  m_2 = m_l + m_c/3,

    sqrt(g (m_u + m_l) / (m_u l)) for the massless cable (m_c = 0).  Derivation, one axis (the two
    decouple at hover): UAV position x, swing angle a, the cable's point at sigma at
    x + sigma l sin(a), height -sigma l cos(a).  To second order
      T = 1/2 m_u x'^2 + 1/2 m_l (x' + l a')^2 + m_c/2 int_0^1 (x' + sigma l a')^2 dsigma
        = 1/2 m_t x'^2 + m_1 l x' a' + 1/2 m_2 l^2 a'^2,
      V = m_l g l a^2/2 + m_c g (l/2) a^2/2 = 1/2 m_1 g l a^2   (+ const),
    so M = [[m_t, m_1 l], [m_1 l, m_2 l^2]], K = diag(0, m_1 g l), and det(K - w^2 M) = 0 has the
    root w = 0 (free translation) and w^2 = m_t m_1 g l / (m_t m_2 l^2 - m_1^2 l^2)."""
    m_u, m_l, m_c = params.uav_mass, params.payload_mass, params.cable_mass
    m_t, m_1, m_2 = m_u + m_l + m_c, m_l + m_c / 2.0, m_l + m_c / 3.0
    return float(np.sqrt(params.gravity * m_t * m_1 / (params.cable_length * (m_t * m_2 - m_1 * m_1))))
