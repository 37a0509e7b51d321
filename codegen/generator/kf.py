"""Kalman filter component: the data its templates need, and its static memory.

The prediction is the exact zero-order hold of the linearized model for the measured interval h:

    x- = x + D(h) (x - x_hover) + Bd(h) (u - u_hover),   D = Ad - I,  Ad = expm(A h),
    Bd(h) = int_0^h expm(A s) ds B,
    P- = Ad P Ad' + Qd(h),   Qd(h) = int_0^h expm(A s) Qc expm(A s)' ds,   Qc = Q / q_nominal_dt

(the configured Q is the covariance a continuous white process noise of spectral density Qc
produces over one nominal step, to first order; Qd is its exact integral, Van Loan).  D(h)/h,
Bd(h)/h and Qd(h)/h are entire functions of h; each structurally nonzero entry is tabulated as a
Chebyshev series in t = 2 h / dt_max - 1 on [0, dt_max], with as many terms as that entry needs
for the truncation error, checked here on a dense grid against the exact matrix exponential
(numerics.expm), to stay below FIT_TOL (relative to the largest entry of its block over the
interval; a configuration is refused only beyond FIT_ACCEPT, clear of round-off).  Dividing by h makes the
tabulated change accurate relative to its own size however small h is.

The structure comes from exact zeros: the state blocks are the connected components of A's
graph (codegen.generator.blocks.components; at hover the x, y and z axes), an entry of D can be
nonzero only if its row reaches its column in that graph, an entry of Bd only if its row reaches
a state the input drives, an entry of Qd only if its row and column reach two states Q couples
(with a full Q, Qd couples the blocks; its Van Loan integral is then taken over the blocks of
A joined by Q's off-diagonal entries).

Disturbance states (estimator.disturbance = "split", docs/notes/disturbance.md): the filter's
state is z = [x (13); d (3)], d a constant force on the vehicle [N] (a random walk), and its model

    dz/dt = [[A, G], [0, 0]] (z - z_hover) + [B; 0] (u - u_hover),   y = [C, 0] z,
    Qc = blkdiag(Q / q_nominal_dt, disturbance_q I3),   P0 = blkdiag(P0, disturbance_p0 I3),

G = Bw S, Bw = df_dist/dw the model's force Jacobian at hover (model.force_jacobian) and S the
split map (split_map).  Everything above then applies to the 16-state model unchanged: G joins each
d component to its axis's block (5/5/3 -> 6/6/4 states), D's d rows are zero (d- = d), Qd's d
block is disturbance_q h I3.

The mismatch guard (estimator.guard_*, sp_kf.h): its constants are the configuration's numbers
and plain arithmetic on them (guard_constants), no function of the generator's matrices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import model as mdl
from .numerics import cos_pi, expm, matmul
from .blocks import canonical_signs, components, hold_patterns, mirror_of, reach
from .config import MAX_GAP_STEPS, Config, ConfigError
from .constants import CHECK_POINTS, FIT_ACCEPT, FIT_MAX_TERMS, FIT_NODES, FIT_TOL, JACOBIAN_ZERO
from .literals import literal
from .names import MEAS_GROUP_BITS, MEAS_GROUPS, MEAS_ROW_GROUP, filter_state

PREFIX = "sp_kf"
#: rendered templates (template, output)
TEMPLATES = (("sp_kf.h.j2", "sp_kf.h"), ("sp_kf_tables.h.j2", "sp_kf_tables.h"))
#: plain C sources copied verbatim into the output (sp_kf.c includes sp_kf.h, sp_kf_tables.h, sp_linalg.h)
VERBATIM = ("sp_kf.c", "sp_linalg.h")

#: most sub-steps of one call (estimator.max_gap / estimator.dt_max, rounded up; the
#: configuration keeps the ratio <= MAX_GAP_STEPS, rounding may add one)
MAX_SPLIT = MAX_GAP_STEPS + 1

#: the mismatch guard: an update's NIS enters its window at most this much per measured row (under
#: the filter's model a row's share exceeds it with probability below 1e-20: no bias; it keeps one
#: forced outlier from holding the window, and the sums finite in float)
GUARD_NIS_CAP = 100.0


@dataclass(frozen=True)
class Tabulated:
    """The tabulated prediction of one precision: entry e of kind D (e < nd), Bd (nd <= e < nd +
    nbd) or Qd (the rest, upper triangle) is h * sum_k coef[start[e] + k] T_k(2 h / dt_max - 1),
    k < length[e]."""
    rows: np.ndarray      # row index of each entry (state; for Qd the row <= the column)
    cols: np.ndarray      # column index (state for D and Qd, input for Bd)
    start: np.ndarray     # first coefficient of each entry in coef
    length: np.ndarray    # number of coefficients of each entry
    coef: np.ndarray      # all coefficients, entry after entry
    nd: int               # entries of D = Ad - I
    nbd: int              # entries of Bd
    nqd: int              # entries of Qd (row <= column)
    n_cheb: int           # Chebyshev polynomials evaluated per step (the longest entry)
    fit_error: dict       # {"D"|"Bd"|"Qd": largest error on the check grid, relative to its block}


@dataclass(frozen=True)
class KfData:
    A: np.ndarray        # the filter's continuous model (nx x nx; with disturbance states [[A, G], [0, 0]])
    B: np.ndarray        # (nx x 3; [B; 0])
    x_hover: np.ndarray  # (nx; d = 0)
    u_hover: np.ndarray
    Q: np.ndarray        # the configured Q (13 x 13)
    R: np.ndarray
    P0: np.ndarray       # the filter's initial covariance (nx x nx)
    Qc: np.ndarray       # the filter's continuous process-noise density (nx x nx)
    nx: int              # the filter's state size (13, or 16 with disturbance states)
    state_names: tuple   # the filter's state names (names.filter_state)
    state_units: tuple
    disturbance: str     # estimator.disturbance
    G: np.ndarray | None  # 13 x 3: the disturbance's input matrix (None without disturbance states)
    q_nominal_dt: float
    dt_max: float
    max_gap: float       # [s] longest accepted interval (predicted in sub-steps of at most dt_max)
    max_split: int       # sub-steps of the longest accepted interval
    payload_mass: float
    cable_length: float
    hover_thrust: float   # [N] (m_uav + m_payload + m_cable) g
    gravity: float        # [m/s^2]
    gate: tuple          # chi-square threshold of each measurement group (MEAS_GROUPS order)
    gate_timeout: float  # [s] a group gated this long in a row is used again
    guard: dict          # the mismatch guard's constants (guard_constants)
    blocks: list         # state blocks of A (connected components)
    noise_blocks: list   # blocks of A joined by Q's off-diagonal entries (those of Qd)
    tables: dict         # precision -> Tabulated


# ---- structure -----------------------------------------------------------------------------------

def _edges(M: np.ndarray):
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(M)) if i != j]


def state_blocks(A: np.ndarray) -> list[list[int]]:
    """The blocks of A: connected components of its graph, from its exact zeros."""
    return components(A.shape[0], _edges(A))


def noise_blocks(A: np.ndarray, Q: np.ndarray) -> list[list[int]]:
    """The blocks of A joined by Q's off-diagonal entries (the blocks Qd couples)."""
    return components(A.shape[0], _edges(A) + _edges(Q))


def patterns(A: np.ndarray, B: np.ndarray, Qc: np.ndarray):
    """Structural nonzeros of D = Ad - I (paths of length >= 1), Bd (a reachable state is driven)
    and Qd (both ends reach a coupled pair of states), as boolean matrices."""
    pd = reach(A)                                     # paths of length >= 1
    Rs, pb = hold_patterns(A, B)                      # paths of length >= 0; reached from a driven state
    pq = (Rs.astype(int) @ (Qc != 0).astype(int) @ Rs.T.astype(int)) > 0
    return pd, pb, pq


# ---- exact functions (numerics.expm, batched over h) ----------------------------------------------

def phi_functions(Ab: np.ndarray, Bb: np.ndarray, hs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D(h)/h and Bd(h)/h for every h of hs, from expm([[A, I], [0, 0]] h) = [[Ad, Phi1], [0, I]]
    (Phi1 = int_0^h expm(A s) ds, D = A Phi1, Bd = Phi1 B: exact to rounding however small h)."""
    n = Ab.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = Ab
    M[:n, n:] = np.eye(n)
    F = expm(M[None] * hs[:, None, None])
    phi1 = F[:, :n, n:] / hs[:, None, None]
    return matmul(Ab, phi1), matmul(phi1, Bb)


def qd_function(Ab: np.ndarray, Qb: np.ndarray, hs: np.ndarray) -> np.ndarray:
    """Qd(h)/h (Van Loan: expm([[-A, Qc], [0, A']] h) = [[., F12], [0, F22]], Qd = F22' F12).

    Qd is linear in Qc: the exponential is taken of Qc / sq, sq the largest power of two at most
    Qc's largest entry (exact), and the result multiplied back.  A Qc much larger than A (the paper's
    1e5 on vz) otherwise sets the exponential's norm and with it its round-off (measured on the
    paper's configuration: 1.2e-13 of Qd's largest entry unscaled, against 1e-15 scaled)."""
    n = Ab.shape[0]
    qmax = float(np.abs(Qb).max())
    sq = math.ldexp(1.0, math.frexp(qmax)[1] - 1) if qmax > 0.0 else 1.0
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -Ab
    M[:n, n:] = Qb / sq
    M[n:, n:] = Ab.T
    F = expm(M[None] * hs[:, None, None])
    Qd = matmul(np.swapaxes(F[:, n:, n:], 1, 2), F[:, :n, n:])
    return (0.5 * sq) * (Qd + np.swapaxes(Qd, 1, 2)) / hs[:, None, None]


# ---- Chebyshev fit ---------------------------------------------------------------------------------

def chebyshev_T(t: np.ndarray, n: int) -> np.ndarray:
    """T_0..T_{n-1} at t (three-term recurrence, as the C evaluates them), shape (t.size, n)."""
    T = np.empty((t.size, n))
    T[:, 0] = 1.0
    if n > 1:
        T[:, 1] = t
    for k in range(2, n):
        T[:, k] = 2.0 * t * T[:, k - 1] - T[:, k - 2]
    return T


def _nodes(dt_max: float) -> tuple[np.ndarray, np.ndarray]:
    theta = np.pi * (np.arange(FIT_NODES) + 0.5) / FIT_NODES
    cos = np.array([cos_pi(2 * k + 1, 2 * FIT_NODES) for k in range(FIT_NODES)])
    return theta, 0.5 * dt_max * (cos + 1.0)


def _check_grid(dt_max: float) -> np.ndarray:
    tiny = dt_max * np.array([1e-8, 1e-6, 1e-4, 1e-2])
    return np.concatenate([tiny, dt_max * np.arange(1, CHECK_POINTS + 1) / CHECK_POINTS])


def _interpolate(theta: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Chebyshev coefficients (FIT_NODES x m) of the interpolant through samples at the nodes;
    each sum exactly rounded (math.fsum): a plain dot product leaves ~1e-15 of noise."""
    n, m = samples.shape
    if n != FIT_NODES or theta.size != FIT_NODES:
        raise ValueError("_interpolate: samples at the FIT_NODES nodes expected")
    # cos(j theta_k), theta_k = pi (2 k + 1) / (2 n), correctly rounded
    cosm = np.array([[cos_pi(j * (2 * k + 1), 2 * n) for k in range(n)] for j in range(n)])
    c = np.array([[math.fsum(samples[:, e] * cosm[j]) for e in range(m)] for j in range(n)]) * (2.0 / n)
    c[0] *= 0.5
    return c


def _fit_group(theta, node_vals, grid_T, grid_vals, entries, group: str, tols: dict):
    """Per entry of the group (flat indices into the sampled matrices): coefficients and, per
    precision, the number of terms that meets the tolerance on the check grid."""
    S = float(np.abs(grid_vals).max())
    c = _interpolate(theta, node_vals[:, entries])
    partial = np.cumsum(grid_T[:, :, None] * c[None, :, :], axis=1)      # (grid, terms, entries)
    err = np.abs(partial - grid_vals[:, None, entries]).max(axis=0) / (S if S > 0 else 1.0)
    lengths, errors = {}, {}
    for prec, tol in tols.items():
        ok = err[:FIT_MAX_TERMS] <= tol
        # the fewest terms that meet the tolerance, else the most accurate length (FIT_ACCEPT)
        lengths[prec] = np.where(ok.any(axis=0), ok.argmax(axis=0), err[:FIT_MAX_TERMS].argmin(axis=0)) + 1
        errors[prec] = float(err[lengths[prec] - 1, np.arange(len(entries))].max())
        if not errors[prec] <= FIT_ACCEPT[prec]:
            raise ConfigError(
                f"estimator.dt_max: the exact prediction cannot be tabulated over (0, dt_max] to "
                f"{FIT_ACCEPT[prec]:g} ({prec}) with {FIT_MAX_TERMS} Chebyshev terms ({group}: best "
                f"{errors[prec]:.2g}); the model's fastest rate times dt_max is too large: reduce estimator.dt_max")
    return c, lengths, errors


def tabulate(A: np.ndarray, B: np.ndarray, Qc: np.ndarray, dt_max: float) -> dict:
    """The prediction tables of both precisions (see the module docstring)."""
    pd, pb, pq = patterns(A, B, Qc)
    theta, nodes = _nodes(dt_max)
    grid = _check_grid(dt_max)
    grid_T = chebyshev_T(2.0 * grid / dt_max - 1.0, FIT_NODES)
    parts = {"D": [], "Bd": [], "Qd": []}        # (row, col, coef column, lengths per precision)
    errors = {p: {"D": 0.0, "Bd": 0.0, "Qd": 0.0} for p in FIT_TOL}

    def add(kind, idx_rows, idx_cols, mask, node_vals, grid_vals, width):
        ent = [(a, b) for a in range(len(idx_rows)) for b in range(len(idx_cols)) if mask[a, b]]
        if not ent:
            return
        flat = [a * width + b for a, b in ent]
        c, lengths, errs = _fit_group(theta, node_vals, grid_T, grid_vals, flat, kind, FIT_TOL)
        for p in FIT_TOL:
            errors[p][kind] = max(errors[p][kind], errs[p])
        for k, (a, b) in enumerate(ent):
            parts[kind].append((idx_rows[a], idx_cols[b], c[:, k], {p: int(lengths[p][k]) for p in FIT_TOL}))

    # Mirror-image blocks (the x and y axes: the same model up to the signs of some states, within
    # blocks.MIRROR_TOL in the coordinates of blocks.canonical_signs) take the earlier block's
    # samples with those signs: computed once, their entries' series are then equal up to sign
    # exactly and the C evaluates each once (series).
    sign = np.ones(A.shape[0])
    seen, samples = [], []
    for I in state_blocks(A):
        Ab, Bb = A[np.ix_(I, I)], B[I, :]
        used = np.flatnonzero(np.any(Bb != 0.0, axis=0))
        D = canonical_signs(Ab, Bb[:, used])
        sign[I] = D
        structure = (len(I), used.size, pd[np.ix_(I, I)].tobytes(), pb[np.ix_(I, used)].tobytes())
        data = (D[:, None] * Ab * D[None, :], D[:, None] * Bb[:, used])
        j = mirror_of(seen, structure, data)
        seen.append((structure, data, j))
        if j >= 0:
            DJ, usedJ, (Dn, Gn, Dg, Gg) = samples[j]
            s2, s1 = np.outer(D * DJ, D * DJ), (D * DJ)[:, None]
            Dn, Dg = s2 * Dn, s2 * Dg
            Gn2, Gg2 = np.zeros_like(Gn), np.zeros_like(Gg)
            Gn2[:, :, used], Gg2[:, :, used] = s1 * Gn[:, :, usedJ], s1 * Gg[:, :, usedJ]
            Gn, Gg = Gn2, Gg2
        else:
            Dn, Gn = phi_functions(Ab, Bb, nodes)
            Dg, Gg = phi_functions(Ab, Bb, grid)
        samples.append((D, used, (Dn, Gn, Dg, Gg)))
        m = len(I)
        add("D", I, I, pd[np.ix_(I, I)], Dn.reshape(FIT_NODES, -1), Dg.reshape(grid.size, -1), m)
        cols = list(range(B.shape[1]))
        add("Bd", I, cols, pb[I, :], Gn.reshape(FIT_NODES, -1), Gg.reshape(grid.size, -1), len(cols))
    seen, samples = [], []
    for J in noise_blocks(A, Qc):
        Ab, Qb = A[np.ix_(J, J)], Qc[np.ix_(J, J)]
        D = sign[J]
        structure = (len(J), pq[np.ix_(J, J)].tobytes())
        data = (D[:, None] * Ab * D[None, :], D[:, None] * Qb * D[None, :])
        j = mirror_of(seen, structure, data)
        seen.append((structure, data, j))
        if j >= 0:
            DJ, (Qn, Qg) = samples[j]
            s2 = np.outer(D * DJ, D * DJ)
            Qn, Qg = s2 * Qn, s2 * Qg
        else:
            Qn, Qg = qd_function(Ab, Qb, nodes), qd_function(Ab, Qb, grid)
        samples.append((D, (Qn, Qg)))
        m = len(J)
        upper = pq[np.ix_(J, J)] & np.triu(np.ones((m, m), dtype=bool))
        add("Qd", J, J, upper, Qn.reshape(FIT_NODES, -1), Qg.reshape(grid.size, -1), m)

    out = {}
    for p in FIT_TOL:
        rows, cols, start, length, coef = [], [], [], [], []
        for kind in ("D", "Bd", "Qd"):
            for r, cidx, c, ln in sorted(parts[kind], key=lambda e: (e[0], e[1])):
                rows.append(r)
                cols.append(cidx)
                start.append(len(coef))
                length.append(ln[p])
                coef.extend(c[:ln[p]])
        out[p] = Tabulated(rows=np.array(rows), cols=np.array(cols), start=np.array(start),
                           length=np.array(length), coef=np.array(coef), nd=len(parts["D"]),
                           nbd=len(parts["Bd"]), nqd=len(parts["Qd"]), n_cheb=int(max(length)),
                           fit_error=dict(errors[p]))
    return out


# ---- the component ---------------------------------------------------------------------------

def guard_constants(cfg: Config) -> dict:
    """The mismatch guard's constants (sp_kf.h): the window's weight a = 1 - 1/N, the least W_dof
    judged (N times the smallest group's rows: the attitude group alone), the NIS bound per degree
    of freedom and cap per row, the mass band [N] = tolerance m_payload g, its chi-squared factor,
    the scale -1 / (g m_payload) [1/N] of the reported mass error, and the persistence [s]."""
    e, m = cfg.estimator, cfg.model
    n_min = min(len(rows) for _, rows in MEAS_GROUPS)
    return {"window": e.guard_window, "decay": 1.0 - 1.0 / e.guard_window,
            "dof_min": float(n_min * e.guard_window), "nis_bound": e.guard_nis_bound,
            "nis_cap": GUARD_NIS_CAP, "mass_band": e.guard_mass_tolerance * m.payload_mass * m.gravity,
            "mass_chi2": e.guard_mass_chi2, "mass_scale": -1.0 / (m.gravity * m.payload_mass),
            "mass_tolerance": e.guard_mass_tolerance, "persistence": e.guard_persistence}


def group_gates(cfg: Config) -> tuple:
    """The gate threshold of each measurement group, in MEAS_GROUPS order."""
    e = cfg.estimator
    by_name = {"position": e.gate_position, "attitude": e.gate_attitude}
    names = [name for name, _ in MEAS_GROUPS]
    if sorted(names) != sorted(by_name):
        raise ValueError(f"measurement groups {names} have no gate thresholds in the configuration")
    return tuple(by_name[n] for n in names)


def split_count(dt_max: float, max_gap: float) -> int:
    """Sub-steps of the longest accepted interval: the smallest n with n dt_max >= max_gap, in
    either precision (the C finds n for a dt by the same comparison)."""
    n = max(1, math.ceil(max_gap / dt_max))
    while n * dt_max < max_gap or np.float32(n) * np.float32(dt_max) < np.float32(max_gap):
        n += 1
    return n


def split_map(cfg: Config) -> np.ndarray:
    """6 x 3: a force f [N] on the vehicle -> [on the UAV; on the payload]: its horizontal
    components shared in the drag ratio (the payload's share d_l / (d_uav + d_l)), the vertical one
    on the UAV (at hover only the sum acts vertically: docs/notes/disturbance.md)."""
    p = cfg.model
    a = p.payload_drag / (p.uav_drag + p.payload_drag)
    S = np.zeros((6, 3))
    S[0, 0] = S[1, 1] = 1.0 - a
    S[3, 0] = S[4, 1] = a
    S[2, 2] = 1.0
    return S


def disturbance_input(cfg: Config, model: mdl.PayloadModel) -> np.ndarray | None:
    """G (13 x 3): how the disturbance states enter dx/dt (None for "none")."""
    if cfg.estimator.disturbance == "none":
        return None
    if cfg.estimator.disturbance != "split":
        raise ConfigError(f"estimator.disturbance: unknown model {cfg.estimator.disturbance!r}")
    G = matmul(mdl.force_jacobian(model), split_map(cfg))
    G[np.abs(G) < JACOBIAN_ZERO * np.abs(G).max()] = 0.0
    return G


def filter_model(cfg: Config, A: np.ndarray, B: np.ndarray, model: mdl.PayloadModel):
    """(A_f, B_f, x_hover_f, Qc_f, P0_f, G) of the filter's state (the module docstring)."""
    e = cfg.estimator
    Qc, P0 = np.array(e.Q) / e.q_nominal_dt, np.array(e.P0)
    G = disturbance_input(cfg, model)
    if G is None:
        return A, B, model.x_hover, Qc, P0, None
    n, nd = A.shape[0], G.shape[1]
    Af = np.zeros((n + nd, n + nd))
    Af[:n, :n], Af[:n, n:] = A, G
    Bf = np.vstack([B, np.zeros((nd, B.shape[1]))])
    xh = np.concatenate([model.x_hover, np.zeros(nd)])
    Qcf = scipy.linalg.block_diag(Qc, e.disturbance_q * np.eye(nd))
    P0f = scipy.linalg.block_diag(P0, e.disturbance_p0 * np.eye(nd))
    return Af, Bf, xh, Qcf, P0f, G


def build(cfg: Config, A: np.ndarray, B: np.ndarray, model: mdl.PayloadModel) -> KfData:
    e = cfg.estimator
    nsplit = split_count(e.dt_max, e.max_gap)
    if nsplit > MAX_SPLIT:
        raise ConfigError(f"estimator.max_gap: at most {MAX_SPLIT} x estimator.dt_max = {MAX_SPLIT * e.dt_max:g} s "
                          f"(sub-steps of one call, a bound on its time), got {e.max_gap:g}")
    Af, Bf, xh, Qc, P0, G = filter_model(cfg, A, B, model)
    names, units = filter_state(e.disturbance)
    return KfData(A=Af, B=Bf, x_hover=xh, u_hover=model.u_hover,
                  Q=np.array(e.Q), R=np.array(e.R), P0=P0, Qc=Qc, nx=Af.shape[0],
                  state_names=names, state_units=units, disturbance=e.disturbance, G=G,
                  q_nominal_dt=e.q_nominal_dt, dt_max=e.dt_max, max_gap=e.max_gap, max_split=nsplit,
                  payload_mass=cfg.model.payload_mass, cable_length=cfg.model.cable_length,
                  hover_thrust=cfg.hover_thrust, gravity=cfg.model.gravity,
                  gate=group_gates(cfg), gate_timeout=e.gate_timeout, guard=guard_constants(cfg),
                  blocks=state_blocks(Af), noise_blocks=noise_blocks(Af, Qc),
                  tables=tabulate(Af, Bf, Qc, e.dt_max))


def series(t: Tabulated, precision: str) -> dict:
    """The distinct Chebyshev series of the entries: entries whose coefficients, as the C holds
    them (rounded to `precision`), are equal up to one sign share a series, evaluated once (the x
    and y axes have the same dynamics up to signs: about half the entries).  A negated series
    gives the negated value exactly, so sharing changes no result.  Returns the template's
    coef_desc (each series' coefficients from the highest order down), ser_len, ser_nout (entries
    per series) and ser_out (entry | 0x8000 for a negated one, series after series)."""
    cast = np.float32 if precision == "float" else np.float64
    keys, members = {}, []
    for e, (a, n) in enumerate(zip(t.start, t.length)):
        c = cast(t.coef[a:a + n])
        nonzero = np.flatnonzero(c)
        neg = bool(nonzero.size) and bool(c[nonzero[0]] < 0)
        key = tuple((-c if neg else c).tolist())
        if key not in keys:
            keys[key] = len(members)
            members.append((key, []))
        members[keys[key]][1].append(e | (0x8000 if neg else 0))
    coef = [v for key, _ in members for v in reversed(key)]
    return {"coef_desc": np.array(coef, dtype=float), "n_ser": len(members),
            "ser_len": [len(key) for key, _ in members], "ser_nout": [len(m) for _, m in members],
            "ser_out": [e for _, m in members for e in m]}


def d_start(t: Tabulated, nx: int) -> list:
    """Row pointers of D's entries (sorted by row): row r is entries d_start[r] .. d_start[r + 1] - 1."""
    rows = t.rows[:t.nd]
    if np.any(np.diff(rows) < 0):
        raise AssertionError("the entries of D are not sorted by row")
    return [int(v) for v in np.searchsorted(rows, np.arange(nx + 1), side="left")]


def d_local_cols(t: Tabulated, blocks: list) -> list:
    """Position of each D entry's column in its state block (the row's block: D pairs states of
    one block); the blocks must be in rising order (the C relies on it for the triangles)."""
    pos, blk = {}, {}
    for b, states in enumerate(blocks):
        if list(states) != sorted(states):
            raise AssertionError(f"state block {states} is not in rising order")
        for k, i in enumerate(states):
            pos[i], blk[i] = k, b
    out = []
    for r, c in zip(t.rows[:t.nd], t.cols[:t.nd]):
        if blk[int(r)] != blk[int(c)]:
            raise AssertionError(f"D entry ({r}, {c}) pairs two state blocks")
        out.append(pos[int(c)])
    return out


def context(d: KfData, precision: str) -> dict:
    t = d.tables[precision]
    if len(set(mdl.MEASUREMENT_INDEX)) != len(mdl.MEASUREMENT_INDEX):
        # the update sets the measured column of P from P h = r k (sp_kf.c): one row per state
        raise AssertionError(f"two measurement rows of one state: {mdl.MEASUREMENT_INDEX}")
    return {
        "prefix": PREFIX, "PREFIX": PREFIX.upper(),
        "nx": d.nx, "nu": mdl.NU, "ny": mdl.NY, "ng": len(MEAS_GROUPS),
        "x_hover": d.x_hover, "u_hover": d.u_hover, "R": d.R, "P0": d.P0,
        "q_nominal_dt": repr(d.q_nominal_dt),
        "dt_max": repr(d.dt_max), "dt_max_literal": literal(d.dt_max, precision),
        "cheb_scale_literal": literal(2.0 / d.dt_max, precision),
        "max_gap": repr(d.max_gap), "max_gap_literal": literal(d.max_gap, precision),
        "max_split": d.max_split,
        "meas_index": list(mdl.MEASUREMENT_INDEX),
        "meas_group": list(MEAS_ROW_GROUP), "group_bits": list(MEAS_GROUP_BITS),
        "groups": [{"name": name, "NAME": name.upper(), "bit": bit,
                    "rows": [mdl.MEASUREMENT_NAMES.index(r) for r in rows], "names": " ".join(rows)}
                   for (name, rows), bit in zip(MEAS_GROUPS, MEAS_GROUP_BITS)],
        "meas_all": sum(MEAS_GROUP_BITS),
        "payload_mass": literal(d.payload_mass, precision), "cable_length": literal(d.cable_length, precision),
        "hover_thrust": literal(d.hover_thrust, precision), "gravity": literal(d.gravity, precision),
        "pos_idx": [d.state_names.index(n) for n in ("x", "y", "z")],
        "state_index": [(n.upper(), i) for i, n in enumerate(d.state_names)],
        "gate": list(d.gate),
        "gate_timeout_literal": literal(d.gate_timeout, precision), "gate_timeout": repr(d.gate_timeout),
        "guard_window": d.guard["window"], "guard_nis_bound": repr(d.guard["nis_bound"]),
        "guard_dof_min": repr(d.guard["dof_min"]), "guard_nis_cap": repr(d.guard["nis_cap"]),
        "guard_mass_band": f"{d.guard['mass_band']:.6g}", "guard_mass_chi2": repr(d.guard["mass_chi2"]),
        "guard_persistence": repr(d.guard["persistence"]),
        **{f"guard_{k}_literal": literal(d.guard[k], precision)
           for k in ("decay", "dof_min", "nis_bound", "nis_cap", "mass_band", "mass_chi2", "mass_scale", "persistence")},
        "guard_mass_tol_literal": literal(d.guard["mass_tolerance"], precision),
        "blocks": [" ".join(d.state_names[i] for i in b) for b in d.blocks],
        "noise_blocks": [" ".join(d.state_names[i] for i in b) for b in d.noise_blocks],
        "fit_tol": repr(FIT_TOL[precision]),
        "fit_error": {k: f"{v:.1e}" for k, v in t.fit_error.items()},
        "tab": t, "n_entries": t.nd + t.nbd + t.nqd, "n_coef": int(t.coef.size),
        **series(t, precision),
        "d_start": d_start(t, d.nx), "d_lcol": d_local_cols(t, d.blocks),
        "r_diagonal": int(np.count_nonzero(d.R - np.diag(np.diag(d.R))) == 0),
        "block_max": max(len(b) for b in d.blocks),
        "blk_start": [int(v) for v in np.cumsum([0] + [len(b) for b in d.blocks])],
        "blk_state": [i for b in d.blocks for i in b],
        "entry_kinds": ["D"] * t.nd + ["Bd"] * t.nbd + ["Qd"] * t.nqd,
        "disturbance": d.disturbance, "nx_model": mdl.NX,
        "disturbance_q": repr(float(d.Qc[-1, -1])) if d.G is not None else "",
        "disturbance_p0": repr(float(d.P0[-1, -1])) if d.G is not None else "",
        "g_entries": ([(mdl.STATE_NAMES[i], d.state_names[mdl.NX + j], f"{d.G[i, j]:.6g}")
                       for j in range(d.G.shape[1]) for i in range(d.G.shape[0]) if d.G[i, j] != 0.0]
                      if d.G is not None else []),
    }


def memory(d: KfData, precision: str) -> dict:
    """Static memory in bytes: const tables, the caller's state and workspace structs (checked
    against sizeof and sp_kf_const_bytes() by the tests)."""
    t = d.tables[precision]
    r = 8 if precision == "double" else 4
    nx, nu, ny, ng = d.nx, mdl.NU, mdl.NY, len(MEAS_GROUPS)
    nf = t.nd + t.nbd + t.nqd
    ser = series(t, precision)
    const = (r * (nx + nu                    # x_hover, u_hover
                  + ny * ny + nx * nx        # R, P0
                  + len(ser["coef_desc"])    # the coefficients of the distinct series
                  + ng                       # GATE
                  + 4                        # CHEB_SCALE, MAX_GAP, DT_MAX, GATE_TIMEOUT
                  + 9)                       # the guard's GUARD_* constants
             + 2 * ny                        # MEAS_STATE, MEAS_GROUP (unsigned char)
             + 4 * ng                        # GROUP_BIT (unsigned int)
             + nf * (1 + 1 + 2)              # ENTRY_ROW, ENTRY_COL (uchar), SER_OUT (ushort)
             + 2 * ser["n_ser"]              # SER_LEN, SER_NOUT (uchar)
             + 2 * (nx + 1) + t.nd           # D_START (ushort), D_LCOL (uchar)
             + (len(d.blocks) + 1) + nx)     # BLK_START, BLK_STATE (uchar)
    state = (r * (nx + nx * nx + ng) + 4 * (3 * ng + 1)   # x, P, gated_for; n_used/n_gated/n_forced, n_split
             + r * 4 + 4 * 3)                            # the guard: nis, dof, on, off; evidence, mismatch, fired
    state = -(-state // r) * r                            # padded to the struct's alignment (its real)
    nb = max(len(b) for b in d.blocks)
    work = r * (nx + nx * nx + 2 * nb * nb  # x, P, M, T (a pair of state blocks)
                + nf + t.n_cheb + 2 * nx + nu   # f, cheb, dx, change, du
                + 2 * nx + ny * ny + ny)        # c, k, S, e
    return {"const_bytes": const, "state_bytes": state, "workspace_bytes": work,
            "total_bytes": const + state + work}


def manifest_entry(d: KfData, precision: str) -> dict:
    """The prediction's structure and accuracy, for the manifest."""
    t = d.tables[precision]
    extra = {} if d.G is None else {"disturbance": d.disturbance, "state_names": list(d.state_names),
                                    "state_units": list(d.state_units), "G": d.G.tolist()}
    return {"dt_max": d.dt_max, "max_gap": d.max_gap, "max_split": d.max_split,
            "blocks": [[d.state_names[i] for i in b] for b in d.blocks],
            "noise_blocks": [[d.state_names[i] for i in b] for b in d.noise_blocks],
            "entries": {"D": t.nd, "Bd": t.nbd, "Qd": t.nqd}, "coefficients": int(t.coef.size),
            "distinct_series": series(t, precision)["n_ser"],
            "chebyshev_terms_max": t.n_cheb, "fit_tolerance": FIT_TOL[precision], "guard": dict(d.guard),
            "fit_error": t.fit_error, **extra}
