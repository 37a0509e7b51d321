"""The math the PX4 module used to do itself, now in the generated code (issue 13): the payload
position a fallback holds (sp_mpc_tracked_output) and the move of the estimate on an estimator
position reset (sp_kf_translate).  Checked against the CasADi model, not the generator's tables."""
import casadi as ca
import numpy as np
import pytest

from codegen.generator import model as mdl
from codegen.host.handles import KalmanFilter, Mpc


@pytest.mark.parametrize("precision", ["double", "float"])
def test_tracked_output_is_the_models_linearized_payload_position(problem, gen_dirs, precision):
    """y = [payload position; u] of the MPC equals the first-order expansion of the CasADi model's
    payload_position at hover (Jacobian by CasADi's AD), and the nonlinear position itself to the
    second order in the swing angles."""
    m = Mpc(gen_dirs[precision])
    ffi, lib = m.ffi, m.lib
    fun = problem.model.payload_position
    xs = ca.SX.sym("x", mdl.NX)
    J = ca.Function("J", [xs], [ca.jacobian(fun(xs), xs)])
    x_h = np.asarray(problem.model.x_hover, float)
    p_h = np.asarray(fun(x_h), float).ravel()
    Jh = np.asarray(J(x_h), float)
    rng = np.random.default_rng(4)
    x, u, y = ffi.new("sp_mpc_real[13]"), ffi.new("sp_mpc_real[3]"), ffi.new("sp_mpc_real[6]")
    worst_lin = worst_nl = 0.0
    for _ in range(200):
        xv = x_h + rng.normal(0, 1, mdl.NX) * np.r_[5, 5, 5, 0.05, 0.05, 1, 1, 1, 0.1, 0.1, 0.1, 0.1, 3]
        uv = rng.normal(0, 1, 3)
        for i in range(mdl.NX):
            x[i] = xv[i]
        for i in range(3):
            u[i] = uv[i]
        lib.sp_mpc_tracked_output(x, u, y)
        yv = np.array([y[i] for i in range(6)])
        np.testing.assert_array_equal(yv[3:], np.asarray(uv, m.dtype))
        lin = p_h + Jh @ (xv - x_h)
        worst_lin = max(worst_lin, np.abs(yv[:3] - lin).max() / (1 + np.abs(lin).max()))
        sw = np.abs(xv[3:5]).max()
        worst_nl = max(worst_nl, np.abs(yv[:3] - np.asarray(fun(xv), float).ravel()).max() / (problem.cfg.model.cable_length * sw**2))
    # linear: double measured 0 (bound 1e-14); float 7.4e-8 relative (bound 3e-7, ~2.5 ulp)
    assert worst_lin < (1e-14 if precision == "double" else 3e-7), worst_lin
    # second order in the swing: z is off by l (1 - cos th cos ph) <= l (th^2 + ph^2) / 2 <= l sw^2,
    # x and y by third-order terms; measured ratio 0.994, bound 1.05 for those terms at |sw| <= 0.2.
    # A wrong lever sign or length is O(l sw), i.e. a ratio of O(1 / sw) >= 5
    assert worst_nl < 1.05, worst_nl


@pytest.mark.parametrize("precision", ["double", "float"])
def test_translate_moves_only_the_uav_position(gen_dirs, precision):
    kf = KalmanFilter(gen_dirs[precision])
    ffi, lib = kf.ffi, kf.lib
    rng = np.random.default_rng(8)
    x0 = rng.normal(0, 1, 13)
    kf.reset(x0)
    before = np.array([kf.state.x[i] for i in range(13)])
    P0 = bytes(ffi.buffer(kf.state.P))
    d = ffi.new("sp_kf_real[3]", [1.0, -0.5, 0.25])
    assert lib.sp_kf_translate(kf.state, d) == lib.SP_KF_OK
    after = np.array([kf.state.x[i] for i in range(13)])
    names = list(mdl.STATE_NAMES)
    pos = [names.index(n) for n in ("x", "y", "z")]
    np.testing.assert_allclose(after[pos] - before[pos], [1.0, -0.5, 0.25], atol=(0 if precision == "double" else 4e-7) + 1e-15)
    rest = [i for i in range(13) if i not in pos]
    np.testing.assert_array_equal(after[rest], before[rest])
    assert bytes(ffi.buffer(kf.state.P)) == P0
    snap = kf.snapshot()
    assert lib.sp_kf_translate(kf.state, ffi.new("sp_kf_real[3]", [0.0, float("nan"), 0.0])) == lib.SP_KF_ERR_INPUT
    assert lib.sp_kf_translate(kf.state, ffi.NULL) == lib.SP_KF_ERR_NULL
    assert lib.sp_kf_translate(ffi.NULL, d) == lib.SP_KF_ERR_NULL
    assert kf.snapshot() == snap
