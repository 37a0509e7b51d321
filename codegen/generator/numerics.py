"""Machine-independent numerics for the generator: every number it emits is computed here or by
elementwise IEEE-754 arithmetic, so that the same configuration gives the same bytes on every
machine.

numpy's `@` and np.linalg, and scipy.linalg, run on the BLAS and LAPACK that numpy and scipy
bundle (OpenBLAS).  OpenBLAS picks its kernels for the CPU at run time and splits large products
over its threads; each kernel and each split sums in its own order, so the last bits of a product
change with the CPU and the thread count (measured: 5 of the 22 generated files differed between
OpenBLAS's Haswell and SkylakeX kernels on one machine).  The transcendental functions of numpy
(np.cos, np.exp) are dispatched to CPU-specific SIMD code as well.

The functions below use only numpy's elementwise +, -, *, / and sqrt, which IEEE-754 defines to be
correctly rounded, and comparisons, in a fixed order that does not depend on the machine: a sum is
accumulated term after term in index order, never by a reduction whose order a library chooses.
The results are therefore the same bits on every IEEE-754 machine with any BLAS, any CPU and any
thread count.  The sizes here are small (at most a few hundred), so the cost is a few seconds for
one generation.

What they compute, and the references the tests hold them against (scipy's LAPACK-based functions,
to round-off):
  matmul(A, B)                 A @ B, batched over leading axes
  solve(A, B), inv(A)          Gaussian elimination with partial pivoting
  cholesky(A), spd_inv(A)      Cholesky factor (lower) and the inverse of a positive-definite matrix
  expm(A)                      matrix exponential: scaling and squaring, diagonal Pade of degree 13
                               (Higham 2005, as scipy.linalg.expm for large norms), batched
  solve_discrete_are(A, B, Q, R)  the stabilizing solution of the DARE, by the structure-preserving
                               doubling algorithm (Chu, Fan, Lin and Wang 2004)
  cos_pi(m, d)                 cos(pi m / d), correctly rounded (decimal arithmetic)
"""
from __future__ import annotations

import decimal
import math

import numpy as np


class LinAlgError(ValueError):
    """A singular or indefinite matrix where the generator needs a regular or positive one."""


# ---- products -------------------------------------------------------------------------------------

def matmul(A, B) -> np.ndarray:
    """A @ B (batched over leading axes, broadcast as numpy does; a 1-D operand is a vector), each
    entry summed in index order of the inner dimension."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    va, vb = A.ndim == 1, B.ndim == 1
    if va:
        A = A[None, :]
    if vb:
        B = B[:, None]
    k = A.shape[-1]
    if B.shape[-2] != k:
        raise ValueError(f"matmul: inner dimensions {A.shape} and {B.shape} differ")
    if k == 0:
        C = np.zeros(np.broadcast_shapes(A.shape[:-2], B.shape[:-2]) + (A.shape[-2], B.shape[-1]))
    else:
        C = A[..., :, 0:1] * B[..., 0:1, :]
        for p in range(1, k):
            C = C + A[..., :, p:p + 1] * B[..., p:p + 1, :]
    if va and vb:
        return C[..., 0, 0]
    if va:
        return C[..., 0, :]
    if vb:
        return C[..., :, 0]
    return C


def mm(*ms) -> np.ndarray:
    """The product of several matrices, left to right."""
    out = ms[0]
    for m in ms[1:]:
        out = matmul(out, m)
    return out


def _colsum_abs(A: np.ndarray) -> np.ndarray:
    """Sum of |A| over the row axis (-2), in row order."""
    s = np.abs(A[..., 0, :])
    for i in range(1, A.shape[-2]):
        s = s + np.abs(A[..., i, :])
    return s


def norm1(A: np.ndarray) -> np.ndarray:
    """The 1-norm (largest column sum of |A|), batched."""
    return _colsum_abs(np.asarray(A, dtype=float)).max(axis=-1)


# ---- linear systems -------------------------------------------------------------------------------

def solve(A, B) -> np.ndarray:
    """X with A X = B (A n x n, B n or n x m; batched over a leading axis of both), by Gaussian
    elimination with partial pivoting (the first largest pivot), then back substitution."""
    A = np.array(A, dtype=float)
    B = np.array(B, dtype=float)
    batched = A.ndim == 3
    if not batched:
        A, B = A[None], B[None]
    vec = B.ndim == 2
    if vec:
        B = B[..., None]
    nb, n, _ = A.shape
    if A.shape[2] != n or B.shape[1] != n:
        raise ValueError(f"solve: shapes {A.shape} and {B.shape} do not fit")
    M = np.concatenate([A, B], axis=2)
    rows = np.arange(nb)
    for k in range(n):
        p = k + np.argmax(np.abs(M[:, k:, k]), axis=1)
        piv = M[rows, p, :].copy()
        M[rows, p, :] = M[:, k, :]
        M[:, k, :] = piv
        if np.any(piv[:, k] == 0.0) or not np.all(np.isfinite(piv[:, k])):
            raise LinAlgError("solve: the matrix is singular")
        f = M[:, k + 1:, k] / piv[:, k:k + 1]
        M[:, k + 1:, k:] = M[:, k + 1:, k:] - f[:, :, None] * piv[:, None, k:]
    X = np.empty((nb, n, B.shape[2]))
    for k in range(n - 1, -1, -1):
        s = M[:, k, n:]
        for j in range(k + 1, n):
            s = s - M[:, k, j:j + 1] * X[:, j, :]
        X[:, k, :] = s / M[:, k, k:k + 1]
    if vec:
        X = X[..., 0]
    return X if batched else X[0]


def inv(A) -> np.ndarray:
    A = np.asarray(A, dtype=float)
    return solve(A, np.broadcast_to(np.eye(A.shape[-1]), A.shape))


def cholesky(A) -> np.ndarray:
    """The lower Cholesky factor L (A = L L') of a symmetric positive-definite A (its lower triangle
    is read)."""
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    L = np.zeros_like(A)
    for j in range(n):
        s = A[j:, j].copy()
        for k in range(j):
            s = s - L[j:, k] * L[j, k]
        if not s[0] > 0.0:
            raise LinAlgError(f"its Cholesky factorization has a pivot {s[0]:.3g} <= 0 at row {j}")
        d = np.sqrt(s[0])
        L[j, j] = d
        L[j + 1:, j] = s[1:] / d
    return L


def spd_inv(A) -> np.ndarray:
    """The inverse of a symmetric positive-definite matrix through its Cholesky factor, symmetrized."""
    L = cholesky(A)
    n = L.shape[0]
    # Y = L^-1 (forward substitution on the identity), then A^-1 = Y' Y
    Y = np.zeros((n, n))
    for i in range(n):
        s = np.eye(n)[i]
        for k in range(i):
            s = s - L[i, k] * Y[k]
        Y[i] = s / L[i, i]
    X = matmul(Y.T, Y)
    return 0.5 * (X + X.T)


# ---- matrix exponential ---------------------------------------------------------------------------

#: the diagonal Pade approximant of degree 13 and its scaling threshold (Higham 2005, Table 2.3)
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152


def _squarings(nrm: float) -> int:
    """The smallest s >= 0 with nrm / 2^s <= theta_13 (exact: frexp, no logarithm)."""
    if not nrm > _THETA13:
        return 0
    m, e = math.frexp(nrm / _THETA13)   # nrm / theta = m 2^e, 0.5 <= m < 1
    return e - 1 if m == 0.5 else e


def expm(A) -> np.ndarray:
    """exp(A) of an n x n matrix or of a batch (b x n x n)."""
    A = np.array(A, dtype=float)
    single = A.ndim == 2
    if single:
        A = A[None]
    if not np.all(np.isfinite(A)):
        raise LinAlgError("expm: non-finite entries")
    n = A.shape[-1]
    if n == 0:
        return A[0] if single else A
    s = np.array([_squarings(float(v)) for v in norm1(A)], dtype=int)
    A = A * np.ldexp(1.0, -s)[:, None, None]           # exact: a power of two
    b = _PADE13
    eye = np.broadcast_to(np.eye(n), A.shape)
    A2 = matmul(A, A)
    A4 = matmul(A2, A2)
    A6 = matmul(A4, A2)
    U = matmul(A, matmul(A6, b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = matmul(A6, b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    R = solve(V - U, V + U)
    for i in range(int(s.max(initial=0))):
        sel = s > i
        R[sel] = matmul(R[sel], R[sel])
    return R[0] if single else R


# ---- Riccati --------------------------------------------------------------------------------------

#: doubling iterations at most (it converges quadratically: the generator's problems take 8-12)
DARE_MAX_ITER = 100
#: converged when the last step changed X by at most this, relative to its largest entry
DARE_TOL = 1e-14


def solve_discrete_are(A, B, Q, R) -> np.ndarray:
    """The stabilizing solution X of X = A' X A - A' X B (R + B' X B)^-1 B' X A + Q, by the
    structure-preserving doubling algorithm: A_0 = A, G_0 = B R^-1 B', H_0 = Q,
    W_k = I + G_k H_k, A_{k+1} = A_k W_k^-1 A_k, G_{k+1} = G_k + A_k W_k^-1 G_k A_k',
    H_{k+1} = H_k + A_k' H_k W_k^-1 A_k -> X."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    Ak = A.copy()
    G = matmul(B, solve(np.asarray(R, dtype=float), B.T))
    G = 0.5 * (G + G.T)
    H = np.array(Q, dtype=float)
    eye = np.eye(n)
    for _ in range(DARE_MAX_ITER):
        W = eye + matmul(G, H)
        WA = solve(W, Ak)
        WG = solve(W, G)
        A1 = matmul(Ak, WA)
        G1 = G + matmul(Ak, matmul(WG, Ak.T))
        H1 = H + matmul(Ak.T, matmul(H, WA))
        G1, H1 = 0.5 * (G1 + G1.T), 0.5 * (H1 + H1.T)
        step = float(np.abs(H1 - H).max())
        Ak, G, H = A1, G1, H1
        if not np.all(np.isfinite(H)):
            break
        if step <= DARE_TOL * float(np.abs(H).max()):
            return H
    raise LinAlgError("solve_discrete_are: the doubling iteration did not converge (is (A, B) stabilizable?)")


# ---- correctly rounded trigonometry ---------------------------------------------------------------

_PI = decimal.Decimal("3.14159265358979323846264338327950288419716939937510582097494459230781640628620899")


def cos_pi(m: int, d: int) -> float:
    """cos(pi m / d) for integers m, d > 0, correctly rounded to double (Taylor series in 40-digit
    decimal arithmetic after reducing the angle to [0, pi/4] by symmetry, then one rounding)."""
    if d <= 0:
        raise ValueError("cos_pi: d must be > 0")
    m %= 2 * d                                   # angle pi m / d in [0, 2 pi)
    if m > d:
        m = 2 * d - m                            # cos(2 pi - a) = cos(a): a in [0, pi]
    sign = 1
    if 2 * m > d:
        m, sign = d - m, -1                      # cos(pi - a) = -cos(a): a in [0, pi/2]
    with decimal.localcontext(decimal.Context(prec=40, rounding=decimal.ROUND_HALF_EVEN)):
        if 4 * m > d:                            # cos(a) = sin(pi/2 - a), pi/2 - a in [0, pi/4]
            x = _PI * (d - 2 * m) / (2 * d)
            term, total, k = x, x, 1
            while abs(term) > decimal.Decimal(10) ** -45:
                term = -term * x * x / ((2 * k) * (2 * k + 1))
                total += term
                k += 1
        else:
            x = _PI * m / d
            term, total, k = decimal.Decimal(1), decimal.Decimal(1), 1
            while abs(term) > decimal.Decimal(10) ** -45:
                term = -term * x * x / ((2 * k - 1) * (2 * k))
                total += term
                k += 1
        return sign * float(total)
