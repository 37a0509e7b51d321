"""The workspace contract of every component: its contents are meaningless between calls.  The
fuzzers fill the workspaces with NaN bytes, which the MPC's ratio test treats like zero, so a
solver that read a multiplier it had not cleared survived them (a mutant that dropped the MPC's
clearing of the warm members' multipliers passed the suite).  Here the workspace holds finite junk
before every call, and every result, state and warm start must be bit-identical to the same
sequence run with a workspace that is never touched between calls."""
import numpy as np
import pytest

from codegen.host.handles import KalmanFilter, Mpc, Planner
from codegen.references.kf import random_sequence
from test_mpc import loop_instances  # noqa: F401 (a fixture)


def _junk(handle, rng):
    """Fill the handle's workspace with finite values of the real type (magnitudes up to 1e3, so
    that a stale multiplier, iterate or product changes the result), integers and flags included."""
    buf = handle.ffi.buffer(handle.work)
    n = len(buf) // np.dtype(handle.dtype).itemsize
    vals = rng.uniform(-1e3, 1e3, n).astype(handle.dtype)
    raw = vals.tobytes() + bytes(len(buf) - vals.nbytes)
    buf[:] = raw


def _bytes(handle, *names):
    return b"".join(bytes(handle.ffi.buffer(getattr(handle, n))) for n in names)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_mpc_ignores_its_workspace(gen_dirs, loop_instances, precision):
    clean, dirty = Mpc(gen_dirs[precision]), Mpc(gen_dirs[precision])
    rng = np.random.default_rng(5)
    active = 0
    for inst in loop_instances[::5]:
        clean.step(*inst)
        _junk(dirty, rng)
        dirty.step(*inst)
        assert _bytes(dirty, "out", "mem") == _bytes(clean, "out", "mem")
        active += clean.out.n_active > 0
    assert active > 10          # the warm start held rows (their multipliers are what junk would corrupt)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_filter_ignores_its_workspace(kf_factory, manifest, precision):
    clean, dirty = kf_factory(precision), kf_factory(precision)
    rng = np.random.default_rng(6)
    dts, us, ys, masks = random_sequence(manifest, 300, 7, (0.002, 0.2))   # gaps above dt_max too
    for k in range(300):
        a = clean.step(dts[k], us[k], ys[k], int(masks[k]))
        _junk(dirty, rng)
        b = dirty.step(dts[k], us[k], ys[k], int(masks[k]))
        assert a == b and dirty.snapshot() == clean.snapshot(), k


@pytest.mark.parametrize("precision", ["double", "float"])
def test_planner_ignores_its_workspace(problem, gen_dirs, precision):
    from test_planner import square_waypoints
    clean, dirty = Planner(gen_dirs[precision]), Planner(gen_dirs[precision])
    rng = np.random.default_rng(8)
    xi0 = np.concatenate([problem.model.x_hover, problem.model.u_hover])
    for k in range(3):
        x = xi0.copy()
        x[0:3] += rng.normal(0, 1, 3)
        wp = square_waypoints(0.4 + 0.3 * k, 0.7, 4)
        clean.solve(x, wp)
        _junk(dirty, rng)
        dirty.solve(x, wp)
        assert clean.out.status == 0 and dirty.output_snapshot() == clean.output_snapshot()
