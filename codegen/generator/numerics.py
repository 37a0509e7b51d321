"""Deterministic numerics for the generator.

The tables the generator emits come from BLAS/LAPACK calls (the MPC's condensing multiplies
matrices of 800 x 150 and more).  OpenBLAS, which numpy and scipy bundle, splits a large product
over its threads, and the split changes the rounding of the result: with OPENBLAS_NUM_THREADS=1
and =2 the same configuration gave different bytes in sp_mpc_tables.h.  The generator therefore
runs its numerics with every loaded OpenBLAS set to one thread (what threadpoolctl does, through
the library's own openblas_set_num_threads), and restores the previous setting afterwards.

The output is then the same on every run of a machine, whatever its core count or environment.
A different BLAS build or CPU family (OpenBLAS picks its kernels at run time) may still round
a table entry differently in its last bit; the test that `generated/` is current runs where the
committed files were made (CI on the same kind of machine).
"""
from __future__ import annotations

import ctypes
from contextlib import contextmanager
from pathlib import Path

#: the names OpenBLAS builds give their thread control ({} = get / set): plain, 64-bit-integer
#: interface, and the scipy-openblas builds that numpy and scipy bundle
_NAMES = ("openblas_{}_num_threads", "openblas_{}_num_threads64_", "scipy_openblas_{}_num_threads",
          "scipy_openblas_{}_num_threads64_")


def _loaded_openblas() -> list[Path]:
    """The OpenBLAS shared libraries loaded into this process (Linux: /proc/self/maps)."""
    try:
        lines = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return []
    libs = []
    for ln in lines:
        parts = ln.split()
        if len(parts) >= 6 and "openblas" in Path(parts[-1]).name.lower():
            p = Path(parts[-1])
            if p not in libs:
                libs.append(p)
    return libs


def _controls(lib: ctypes.CDLL):
    """(get, set) of the library's thread count, or None."""
    for name in _NAMES:
        get, put = getattr(lib, name.format("get"), None), getattr(lib, name.format("set"), None)
        if get is not None and put is not None:
            get.restype = ctypes.c_int
            put.argtypes = [ctypes.c_int]
            return get, put
    return None


@contextmanager
def single_threaded_blas():
    """Run the body with every loaded OpenBLAS on one thread (numpy and scipy are imported by
    the generator's modules before this is entered, so their libraries are loaded)."""
    restore = []
    for path in _loaded_openblas():
        try:
            ctl = _controls(ctypes.CDLL(str(path)))
        except OSError:
            ctl = None
        if ctl is not None:
            get, put = ctl
            restore.append((put, get()))
            put(1)
    try:
        yield len(restore)
    finally:
        for put, n in restore:
            put(n)
