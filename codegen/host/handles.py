"""Python handles on the generated C components (built and loaded through cffi).

Used by the tests, the reference simulation and the benchmarks.  Each handle owns the C state
and workspace structs (allocated once by cffi; the C itself never allocates)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import build as cbuild


def status_names(ffi, prefix: str) -> dict[int, str]:
    """{value: name} of the component's `enum <prefix>_status`, read from the library's header
    (names without the prefix: OPTIMAL, ERR_INPUT, ...)."""
    cut = len(prefix) + 1
    return {v: n[cut:] for v, n in ffi.typeof(f"enum {prefix}_status").elements.items()}


class _Component:
    """A generated component's library, loaded: .ffi, .lib, and .real / .dtype, the precision it
    was generated in (its `<prefix>_real`)."""

    def __init__(self, gen_dir: Path, prefix: str, build_dir: Path | None = None, opt: str = "-O2"):
        self._c = cbuild.Loaded(gen_dir, prefix, build_dir, opt)
        self.ffi, self.lib = self._c.ffi, self._c.lib
        self.real = "double" if self.ffi.sizeof(f"{prefix}_real") == 8 else "float"
        self.dtype = np.float64 if self.real == "double" else np.float32


class KalmanFilter(_Component):
    """The generated sp_kf filter.  Arrays in and out are float64 numpy arrays."""

    def __init__(self, gen_dir: Path, x0=None):
        super().__init__(gen_dir, "sp_kf")
        self.state = self.ffi.new("sp_kf_state *")
        self.work = self.ffi.new("sp_kf_workspace *")
        self.nx = len(self.state.x)   # the filter's state size: 13, or 16 with disturbance states
        self._u = self.ffi.new("sp_kf_real[3]")
        self._y = self.ffi.new("sp_kf_real[5]")
        self.status_names = status_names(self.ffi, "sp_kf")
        self._guard = self.ffi.new("sp_kf_guard_report *")
        self.reset(x0)

    def reset(self, x0=None) -> int:
        if x0 is None:
            return self.lib.sp_kf_init(self.state, self.ffi.NULL)
        if len(x0) != self.nx:
            raise ValueError(f"x0: expected {self.nx} entries (the filter's state), got {len(x0)}")
        buf = self.ffi.new(f"sp_kf_real[{self.nx}]", [float(v) for v in x0])
        return self.lib.sp_kf_init(self.state, buf)

    def step(self, dt: float, u, y=None, mask: int | None = None) -> int:
        for i in range(3):
            self._u[i] = float(u[i])
        if y is None:
            return self.lib.sp_kf_step(self.state, self.work, dt, self._u, self.ffi.NULL, 0 if mask is None else mask)
        for i in range(5):
            self._y[i] = float(y[i])
        return self.lib.sp_kf_step(self.state, self.work, dt, self._u, self._y,
                                   self.lib.SP_KF_MEAS_ALL if mask is None else mask)

    @property
    def x(self) -> np.ndarray:
        return np.frombuffer(self.ffi.buffer(self.state.x), dtype=self.dtype).astype(np.float64)

    @property
    def P(self) -> np.ndarray:
        return np.frombuffer(self.ffi.buffer(self.state.P), dtype=self.dtype).astype(np.float64).reshape(self.nx, self.nx)

    def snapshot(self) -> bytes:
        """The raw bytes of the filter state (to check that a rejected call changed nothing)."""
        return bytes(self.ffi.buffer(self.state))

    def guard(self) -> dict:
        """The mismatch guard (sp_kf_guard): mismatch (bool), evidence (its SP_KF_GUARD_* bits),
        fired (times declared), nis_ratio, nis_bound, mass_error, mass_tolerance, held_for [s]."""
        r = self._guard
        st = self.lib.sp_kf_guard(self.state, r)
        if st != self.lib.SP_KF_OK:
            raise RuntimeError(f"sp_kf_guard: status {self.status_names.get(st, st)}")
        return {"mismatch": bool(r.mismatch), "evidence": int(r.evidence), "fired": int(r.fired),
                **{k: float(getattr(r, k)) for k in ("nis_ratio", "nis_bound", "mass_error", "mass_tolerance", "held_for")}}


class Mpc(_Component):
    """The generated sp_mpc controller.  step() returns (u_cmd, traj, status, iterations).

    The state it takes is the library's SP_MPC_NX (13, or 16 with estimator.disturbance =
    "split": the model's 13, then d_x d_y d_z [N]); a 13-entry x on a 16-state library is taken
    with d = 0.  traj rows are [x (13); u] (SP_MPC_NXA) either way."""

    def __init__(self, gen_dir: Path, build_dir: Path | None = None, opt: str = "-O2"):
        super().__init__(gen_dir, "sp_mpc", build_dir, opt)
        self.mem = self.ffi.new("sp_mpc_memory *")
        self.work = self.ffi.new("sp_mpc_workspace *")
        self.out = self.ffi.new("sp_mpc_output *")
        self.nxa = 16                                  # a trajectory row: [x (13); u (3)] (SP_MPC_NXA)
        self.nd = len(self.work.xi0) - self.nxa        # SP_MPC_ND: the workspace's xi0 holds [xi; d]
        self.nx = self.nxa - 3 + self.nd              # SP_MPC_NX: the state sp_mpc_solve takes
        self.N = len(self.out.traj) // self.nxa - 1   # horizon, from the output's size
        self.nc_hard = 3 * self.N                 # constraints 0..3N-1 are the hard command bounds
        self._x = self.ffi.new(f"sp_mpc_real[{self.nx}]")
        self._u = self.ffi.new("sp_mpc_real[3]")
        self._d = self.ffi.new("sp_mpc_real[3]")
        self._r = self.ffi.new(f"sp_mpc_real[{self.N * 6}]")
        self.status_names = status_names(self.ffi, "sp_mpc")
        self.reset()

    def reset(self):
        self.lib.sp_mpc_init(self.mem)

    def _load(self, x, u_last, ref):
        x = np.asarray(x, dtype=np.float64).ravel()
        if x.size == self.nx - self.nd:
            x = np.concatenate([x, np.zeros(self.nd)])
        if x.size != self.nx:
            raise ValueError(f"x: expected {self.nx} entries (or {self.nx - self.nd}), got {x.size}")
        self.ffi.memmove(self._x, np.ascontiguousarray(x, dtype=self.dtype).tobytes(), self.nx * self.dtype().itemsize)
        self.ffi.memmove(self._u, np.ascontiguousarray(u_last, dtype=self.dtype).tobytes(), 3 * self.dtype().itemsize)
        r = np.ascontiguousarray(np.asarray(ref, dtype=self.dtype).reshape(-1))
        if r.size != self.N * 6:
            raise ValueError(f"ref: expected {self.N} x 6 values, got {r.size}")
        self.ffi.memmove(self._r, r.tobytes(), r.nbytes)

    def step(self, x, u_last, ref):
        self._load(x, u_last, ref)
        st = self.lib.sp_mpc_solve(self.mem, self.work, self._x, self._u, self._r, self.out)
        return self.u_cmd, self.traj, st, self.out.iterations

    def command_target(self, d=None):
        """(u, status) of sp_mpc_command_target: u_hover + Tu_d d (d None: NULL, i.e. d = 0)."""
        u = self.ffi.new("sp_mpc_real[3]")
        if d is None:
            st = self.lib.sp_mpc_command_target(self.ffi.NULL, u)
        else:
            for i in range(3):
                self._d[i] = float(d[i])
            st = self.lib.sp_mpc_command_target(self._d, u)
        return np.array([float(u[i]) for i in range(3)]), int(st)

    @property
    def u_cmd(self) -> np.ndarray:
        return np.frombuffer(self.ffi.buffer(self.out.u_cmd), dtype=self.dtype).astype(np.float64)

    @property
    def traj(self) -> np.ndarray:
        return np.frombuffer(self.ffi.buffer(self.out.traj), dtype=self.dtype).astype(np.float64).reshape(-1, self.nxa)

    @property
    def z(self) -> np.ndarray:
        return np.frombuffer(self.ffi.buffer(self.work.z), dtype=self.dtype).astype(np.float64)

    def _active(self):
        cap = 6 * self.N
        idx = self.ffi.new(f"unsigned short[{cap}]")
        side = self.ffi.new(f"signed char[{cap}]")
        lam = self.ffi.new(f"sp_mpc_real[{cap}]")
        n = self.lib.sp_mpc_active_set(self.mem, self.work, idx, side, lam, cap)
        return [(int(idx[k]), int(side[k]), float(lam[k])) for k in range(n)]

    @property
    def nw(self) -> int:
        """Rows in the working set (all blocks)."""
        return len(self._active())

    @property
    def lam(self) -> np.ndarray:
        """Multipliers of the last solve, in the order of active_set()."""
        return np.array([l for _, _, l in self._active()])

    def active_set(self) -> dict:
        """{global row index: +1 upper / -1 lower} of the working set."""
        return {i: s for i, s, _ in self._active()}

    def memory_snapshot(self) -> bytes:
        return bytes(self.ffi.buffer(self.mem))


class Planner(_Component):
    """The generated sp_plan planner.  solve() returns (status, iterations); the plan is in
    .traj ((N+1) x NXA, absolute: [x; u], or [x; d; u] with a disturbance model), .du (N x 3),
    .payload / .ref ((N+1) x 3), .weight (N+1).  The sizes are read from the library's structs:
    .nxa (16, or 19 with d), .nx (the state before the commands: 13, or 16), .nd (0 or 3)."""

    def __init__(self, gen_dir: Path, build_dir: Path | None = None, opt: str = "-O2"):
        super().__init__(gen_dir, "sp_plan", build_dir, opt)
        self.work = self.ffi.new("sp_plan_workspace *")
        self.out = self.ffi.new("sp_plan_output *")
        self.N = len(self.out.weight) - 1
        self.nu = len(self.out.du) // self.N
        self.nxa = len(self.out.traj) // (self.N + 1)
        self.nx = self.nxa - self.nu
        self.nd = self.nx - 13
        self._xi = self.ffi.new(f"sp_plan_real[{self.nxa}]")
        self.status_names = status_names(self.ffi, "sp_plan")
        self._wp_plan = np.zeros((1, 4), dtype=self.dtype)   # the waypoints of the plan in .out

    def solve(self, xi0, waypoints):
        """xi0: absolute state (nxa: [x; u], or [x; d; u]); waypoints: M x 4 rows (t [s], x, y, z [m])."""
        xi = np.ascontiguousarray(xi0, dtype=self.dtype).reshape(-1)
        if xi.size != self.nxa:
            raise ValueError(f"xi0: expected {self.nxa} entries, got {xi.size}")
        self.ffi.memmove(self._xi, xi.tobytes(), xi.nbytes)
        wp = np.ascontiguousarray(np.asarray(waypoints, dtype=self.dtype).reshape(-1, 4) if np.size(waypoints) else
                                  np.zeros((0, 4), dtype=self.dtype))
        buf = self.ffi.new(f"sp_plan_real[{max(1, wp.size)}]")
        self.ffi.memmove(buf, wp.tobytes(), wp.nbytes)
        st = self.lib.sp_plan_solve(self.work, self._xi, buf, int(wp.shape[0]), self.out)
        if st in (self.lib.SP_PLAN_OPTIMAL, self.lib.SP_PLAN_ITER_LIMIT):   # the output was written
            self._wp_plan = wp.copy()
        return st, self.out.iterations

    def u_target(self, d) -> np.ndarray:
        """The steady-state command under the disturbance d (3) (sp_plan_u_target; disturbance model only)."""
        if not self.nd:
            raise ValueError("this planner has no disturbance model")
        dd = self.ffi.new(f"sp_plan_real[{self.nd}]", [float(v) for v in d])
        u = self.ffi.new(f"sp_plan_real[{self.nu}]")
        self.lib.sp_plan_u_target(dd, u)
        return np.array([u[k] for k in range(self.nu)], dtype=np.float64)

    def _arr(self, name, shape):
        return np.frombuffer(self.ffi.buffer(getattr(self.out, name)), dtype=self.dtype).astype(np.float64).reshape(shape)

    @property
    def traj(self):
        return self._arr("traj", (self.N + 1, self.nxa))

    @property
    def du(self):
        return self._arr("du", (self.N, self.nu))

    @property
    def payload(self):
        return self._arr("payload", (self.N + 1, 3))

    @property
    def wpk(self):
        """Per stage, the index of the waypoint attaining its weight (sp_plan_output.wpk)."""
        return np.array([self.out.wpk[i] for i in range(self.N + 1)], dtype=int)

    @property
    def ref(self):
        """The reference payload position per stage: its waypoint's x y z (the plan's waypoints)."""
        return self._wp_plan[self.wpk, 1:4].astype(np.float64)

    @property
    def weight(self):
        return self._arr("weight", (self.N + 1,))

    def output_snapshot(self) -> bytes:
        return bytes(self.ffi.buffer(self.out))
