"""The derived model: linearization, swing frequency, discretization, passivity, singularity."""
import numpy as np
import pytest
import scipy.signal

from codegen.generator import config, discrete
from codegen.generator import model as mdl
from codegen.sim.plant import Plant


def f_np(model, x, u):
    return np.array(model.f(x, u)).ravel()


def central_fd(model, x0, u0, h=1e-5):
    n, m = x0.size, u0.size
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        A[:, j] = (f_np(model, x0 + e, u0) - f_np(model, x0 - e, u0)) / (2 * h)
    for j in range(m):
        e = np.zeros(m)
        e[j] = h
        B[:, j] = (f_np(model, x0, u0 + e) - f_np(model, x0, u0 - e)) / (2 * h)
    return A, B


@pytest.mark.parametrize("mass,length", [(1.5, 2.0), (0.5, 1.0), (1.0, 3.0)])
def test_linearization_matches_central_differences(mass, length):
    cfg = config.load_default(payload_mass=mass, cable_length=length)
    model = mdl.derive_from_config(cfg)
    A, B = mdl.linearize(model)
    Afd, Bfd = central_fd(model, model.x_hover, model.u_hover)
    # h = 1e-5: truncation error ~ h^2 |f'''| ~ 1e-9 and round-off ~ eps |f| / h ~ 1e-9 relative
    # to the largest entry (~20), so 1e-6 relative leaves a wide margin yet catches any wrong term.
    np.testing.assert_allclose(A, Afd, rtol=1e-6, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(B, Bfd, rtol=1e-6, atol=1e-6 * np.abs(B).max())
    # hover is an equilibrium
    assert np.abs(f_np(model, model.x_hover, model.u_hover)).max() < 1e-12


def test_mass_matrix_at_hover_is_the_textbook_one(default_cfg):
    m = default_cfg.model
    model = mdl.derive_from_config(default_cfg)
    M = np.array(model.mass_matrix(np.zeros(5)))
    mt, ml, l = m.uav_mass + m.payload_mass, m.payload_mass, m.cable_length
    expect = np.diag([mt, mt, mt, ml * l * l, ml * l * l])
    expect[0, 3] = expect[3, 0] = -ml * l   # x_l = x - l sin(theta_l)
    expect[1, 4] = expect[4, 1] = ml * l    # y_l = y + l cos(theta_l) sin(phi_l)
    np.testing.assert_allclose(M, expect, rtol=0, atol=1e-12)


def test_swing_frequency_matches_pendulum_figure(default_cfg):
    # undamped: the swing eigenvalues are exactly +-j sqrt(g (m_u + m_l) / (m_u l))
    undamped = config.from_dict({**default_cfg.to_dict(),
                                 "model": {**default_cfg.to_dict()["model"], "uav_drag": 0.0, "payload_drag": 0.0}})
    A, _ = mdl.linearize(mdl.derive_from_config(undamped))
    w = mdl.swing_frequency(default_cfg.model)
    assert w == pytest.approx(2.647, abs=5e-4)          # the notes' sanity figure
    lam = np.linalg.eigvals(A)
    swing = lam[np.abs(lam.imag) > 1e-6]
    assert swing.size == 4                                # two axes, a conjugate pair each
    np.testing.assert_allclose(np.abs(swing.imag), w, rtol=1e-9)
    np.testing.assert_allclose(swing.real, 0.0, atol=1e-9)
    # damped (default drag): lightly damped, natural frequency within 0.1 % of the figure
    A, _ = mdl.linearize(mdl.derive_from_config(default_cfg))
    lam = np.linalg.eigvals(A)
    swing = lam[np.abs(lam.imag) > 1e-6]
    assert np.all(swing.real < 0) and np.all(-swing.real / np.abs(swing) < 0.02)
    np.testing.assert_allclose(np.abs(swing), w, rtol=1e-3)


def test_zoh_matches_scipy_cont2discrete(problem):
    ts = problem.cfg.mpc.sampling_time
    C, D = np.eye(13), np.zeros((13, 3))
    Ad, Bd, *_ = scipy.signal.cont2discrete((problem.A, problem.B, C, D), ts, method="zoh")
    np.testing.assert_allclose(problem.augmented.Ad, Ad, rtol=0, atol=1e-13)
    np.testing.assert_allclose(problem.augmented.Bd, Bd, rtol=0, atol=1e-13)


def test_augmented_model_structure(problem):
    a = problem.augmented
    assert a.Aa.shape == (16, 16) and a.Ba.shape == (16, 3)
    np.testing.assert_array_equal(a.Aa[:13, :13], a.Ad)       # Ad, Bd: checked against scipy above
    np.testing.assert_array_equal(a.Aa[:13, 13:], a.Bd)
    np.testing.assert_array_equal(a.Aa[13:, :13], 0.0)
    np.testing.assert_array_equal(a.Aa[13:, 13:], np.eye(3))
    np.testing.assert_array_equal(a.Ba[:13], a.Bd)
    np.testing.assert_array_equal(a.Ba[13:], np.eye(3))
    # the output map is the linearization of the nonlinear payload position at hover (central
    # differences, h = 1e-6: truncation ~ h^2 l ~ 1e-12 m, round-off ~ eps / h ~ 1e-10) in every
    # state, inputs excluded, and passes the inputs through
    model = problem.model
    pos = lambda x: np.array(model.payload_position(x)).ravel()   # noqa: E731
    x0, h = model.x_hover, 1e-6
    J = np.column_stack([(pos(x0 + h * e) - pos(x0 - h * e)) / (2 * h) for e in np.eye(13)])
    np.testing.assert_allclose(a.Cy[:3, :13], J, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(a.Cy[:3, 13:], 0.0)
    np.testing.assert_allclose(a.Cy[:3, :13] @ x0 + a.cy[:3], pos(x0), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a.Cy[3:6, :13], 0.0)
    np.testing.assert_array_equal(a.Cy[3:6, 13:], np.eye(3))
    np.testing.assert_array_equal(a.cy[3:6], 0.0)
    # a random state with small swing: the affine map agrees with the nonlinear position to O(angle^2 l)
    rng = np.random.default_rng(3)
    x = x0 + np.r_[rng.normal(0, 3, 3), rng.normal(0, 1e-4, 2), rng.normal(0, 1, 8)]
    xi = np.concatenate([x, model.u_hover + rng.normal(0, 0.1, 3)])
    np.testing.assert_allclose((a.Cy @ xi + a.cy)[:3], pos(x), atol=1e-7)  # angles 1e-4: l angle^2 ~ 1e-8 m
    np.testing.assert_array_equal((a.Cy @ xi + a.cy)[3:], xi[13:])


def test_passivity_energy_never_increases(default_cfg):
    """Thrust held at hover (F = F0, theta = phi = 0, no command change), 0.5 rad initial swing:
    E = T + V - F0 z (the constant vertical thrust as a potential) never increases over 60 s."""
    model = mdl.derive_from_config(default_cfg)
    x0 = model.x_hover.copy()
    x0[3], x0[4] = 0.5, 0.3
    plant = Plant(model, rate=1000.0, x0=x0)
    E = [mdl.mechanical_energy(model, plant.x)]
    for _ in range(6000):
        plant.step(model.u_hover, 0.01)
        E.append(mdl.mechanical_energy(model, plant.x))
    dE = np.diff(E)
    # Measured: E falls in every 10 ms step (the largest change is -1.7e-8 J) and 4.6 J are
    # dissipated in all; 1e-10 J of slack is left for RK4 round-off.  The paper's printed drag
    # sign pattern, or a wrong sign in the Rayleigh term, makes E grow and fails at once.
    assert dE.max() <= 1e-10, f"energy grew by {dE.max():.3e} J in one 10 ms step"
    assert E[0] - E[-1] > 4.0


def test_singularity_stops_with_clear_error(default_cfg):
    model = mdl.derive_from_config(default_cfg)
    x0 = model.x_hover.copy()
    x0[8] = 12.0   # dtheta_l [rad/s]: enough to swing the payload up to theta_l = pi/2
    plant = Plant(model, x0=x0)
    with pytest.raises(mdl.SingularityError, match=r"theta_l = .* singularity at \+-pi/2"):
        for _ in range(200):
            plant.step(model.u_hover, 0.01)
            assert np.all(np.isfinite(plant.x))
    x_bad = model.x_hover.copy()
    x_bad[3] = np.pi / 2
    with pytest.raises(mdl.SingularityError):
        Plant(model, x0=x_bad)
