"""Python handles on the generated C components (built and loaded through cffi).

Used by the tests, the reference simulation and the benchmarks.  Each handle owns the C state
and workspace structs (allocated once by cffi; the C itself never allocates)."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from . import cbuild
from .generate import Problem, render_all, write


def generate_and_load(problem: Problem, precision: str, out_dir: Path | None = None) -> Path:
    """Render the problem's code into out_dir (a fresh temporary directory by default)."""
    out = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix=f"sp_gen_{precision}_"))
    write(render_all(problem, precision), out)
    return out


class KalmanFilter:
    """The generated sp_kf filter.  Arrays in and out are float64 numpy arrays."""

    def __init__(self, gen_dir: Path, x0=None):
        self._c = cbuild.Loaded(gen_dir, "sp_kf")
        self.ffi, self.lib = self._c.ffi, self._c.lib
        self.real = "double" if self.ffi.sizeof("sp_kf_real") == 8 else "float"
        self.dtype = np.float64 if self.real == "double" else np.float32
        self.state = self.ffi.new("sp_kf_state *")
        self.work = self.ffi.new("sp_kf_workspace *")
        self._u = self.ffi.new("sp_kf_real[3]")
        self._y = self.ffi.new("sp_kf_real[5]")
        self.status_names = {getattr(self.lib, n): n for n in dir(self.lib)
                             if n.startswith("SP_KF_") and (n.startswith("SP_KF_ERR") or n == "SP_KF_OK")}
        self.reset(x0)

    def reset(self, x0=None) -> int:
        if x0 is None:
            return self.lib.sp_kf_init(self.state, self.ffi.NULL)
        buf = self.ffi.new("sp_kf_real[13]", [float(v) for v in x0])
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
        return np.frombuffer(self.ffi.buffer(self.state.P), dtype=self.dtype).astype(np.float64).reshape(13, 13)

    def snapshot(self) -> bytes:
        """The raw bytes of the filter state (to check that a rejected call changed nothing)."""
        return bytes(self.ffi.buffer(self.state))
