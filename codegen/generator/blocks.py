"""The structure of the model's graph: how the MPC's QP, the planner's problem and the filter split
into independent blocks (connected components: exact zeros of the model decide, at hover the x, y
and z axes decouple), which entries a path connects (reach), and which blocks are mirror images of
one another (canonical_signs, mirror_of: decided with a stated tolerance, never by comparing
computed numbers exactly)."""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np


def components(n: int, edges: Iterable[tuple[int, int]]) -> list[list[int]]:
    """The connected components of the graph on nodes 0..n-1, each sorted, ordered by their
    smallest node."""
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in edges:
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for v in range(n):
        groups.setdefault(find(v), []).append(v)
    return sorted(groups.values(), key=lambda g: g[0])


def reach(A: np.ndarray) -> np.ndarray:
    """R[i, j]: x_j influences x_i' through a path of length >= 1 in A's graph (A[i, k] != 0 is
    the edge i <- k); boolean, by repeated squaring of the adjacency."""
    n = A.shape[0]
    R = A != 0
    for _ in range(max(1, math.ceil(math.log2(n)) + 1)):
        R = R | ((R.astype(int) @ R.astype(int)) > 0)
    return R


def hold_patterns(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The structural nonzeros of the zero-order hold (Ad, Bd) of dx/dt = A x + B u: Ad[i, j] where
    state j reaches state i by a path of length >= 0 in A's graph, Bd[i, k] where a state input k
    drives reaches state i."""
    R = reach(A) | np.eye(A.shape[0], dtype=bool)
    return R, (R.astype(int) @ (B != 0).astype(int)) > 0


def canonical_signs(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Signs D (+-1 per state) that make the block's model D A D, D B canonical: each state's first
    nonzero in B positive, then, in breadth-first order over A's nonzeros, each newly
    reached state's coupling entry positive.  Two blocks that are mirror images (the x and y axes:
    the same model up to the signs of some states) get the same canonical model, hence the same
    Riccati gains, dual Hessian and bounds: the generator emits such tables once."""
    s = A.shape[0]
    D = np.zeros(s)
    queue = []
    for t in range(s):
        nz = np.flatnonzero(B[t])
        if nz.size:
            D[t] = np.sign(B[t, nz[0]])
            queue.append(t)
    while queue:
        t = queue.pop(0)
        for u in range(s):
            if D[u] == 0.0 and (A[t, u] != 0.0 or A[u, t] != 0.0):
                e = A[t, u] if A[t, u] != 0.0 else A[u, t]
                D[u] = D[t] * np.sign(e)
                queue.append(u)
    D[D == 0.0] = 1.0
    return D


#: two blocks whose tables are computed from arrays with the same zeros and every entry within this
#: of its counterpart, relative to the larger of the two, are mirror images and share their tables
#: (computed once).  The mirror-image x and
#: y axes differ by the round-off of the CasADi model and of the discretization (measured 0 on the
#: shipped configurations: the same bits); a physical difference between them (a drag, a gain, a
#: bound) that is worth its own tables is far above 1e-12 of the entry.
MIRROR_TOL = 1e-12


def mirror_of(earlier, structure, data) -> int:
    """The index of the first of earlier [(structure, data, mirror), ...] that is no mirror itself
    (mirror -1: the tables are computed there) with the same structure (compared exactly: sizes,
    index layouts, flags) and arrays within MIRROR_TOL of data's, or -1."""
    for j, (st, dt, mj) in enumerate(earlier):
        if mj >= 0 or st != structure or len(dt) != len(data):
            continue
        if all(np.shape(a) == np.shape(b) and _close(np.asarray(a, float), np.asarray(b, float))
               for a, b in zip(dt, data)):
            return j
    return -1


def _close(a, b) -> bool:
    """Entry by entry: equal (zeros and infinities included), or within MIRROR_TOL of the larger."""
    same = a == b
    near = np.abs(a - b) <= MIRROR_TOL * np.maximum(np.abs(a), np.abs(b))
    return bool(np.all(same | (np.isfinite(a) & np.isfinite(b) & (a != 0.0) & (b != 0.0) & near)))
