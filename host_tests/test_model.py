"""The derived model: linearization, swing frequency, discretization, passivity, singularity."""
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from codegen.generator import config, discrete
from codegen.generator import model as mdl
from codegen.sim.plant import Plant

ROOT = Path(__file__).resolve().parents[1]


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


# ---- the cable's mass (model.cable_mass): a uniform rigid rod from the UAV to the payload ------

def _with_model(cfg, **model):
    """cfg with model fields replaced (validated like a file), the paper's 13-state estimator."""
    d = cfg.to_dict()
    d["model"].update(model)
    return config.from_dict(d)


def _rot_np(theta, phi):
    """R_BW = Ry(theta) Rx(phi) in numpy."""
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    return np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]]) @ np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])


# 2-point Gauss-Legendre on [0, 1]: exact for polynomials of degree <= 3 in sigma, so for the rod's
# |v(sigma)|^2 (degree 2) and height (degree 1); the rod is then two point masses m_c/2 at these.
GAUSS = (0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0))


def _bodies(m):
    """(mass, drag, position(q)) of the point masses the reference builds from the configuration
    alone: the UAV, the payload at the cable's end, the rod as its two Gauss points."""
    l = m.cable_length

    def s_uav(q):
        return np.asarray(q[0:3], dtype=float)

    def s_l(q):
        return s_uav(q) + l * np.array([-np.sin(q[3]), np.cos(q[3]) * np.sin(q[4]), -np.cos(q[3]) * np.cos(q[4])])
    out = [(m.uav_mass, m.uav_drag, s_uav), (m.payload_mass, m.payload_drag, s_l)]
    for sg in GAUSS:
        out.append((m.cable_mass / 2.0, 0.0, lambda q, sg=sg: (1.0 - sg) * s_uav(q) + sg * s_l(q)))
    return out


def _jac(fun, q, h=1e-6):
    return np.column_stack([(fun(q + h * e) - fun(q - h * e)) / (2 * h) for e in np.eye(q.size)])


def reference_linearization(cfg):
    """A, B at hover and the hover thrust, from point masses and finite differences (no CasADi, no
    Lagrangian of the generator): at an equilibrium at rest the velocity-quadratic terms and
    dM/dq q'' vanish, so M q'' = -K dq - D dq' + dQ/datt datt with M = sum m_i J_i' J_i,
    D = sum d_i J_i' J_i, K the Hessian of V = g sum m_i z_i, the thrust R_BW [0, 0, F] on the
    UAV, and F0 = dV/dz (what holds the vehicle up)."""
    m, fcu = cfg.model, cfg.fcu
    bodies = _bodies(m)
    q0 = np.zeros(5)
    J = [_jac(p, q0) for _, _, p in bodies]
    M = sum(mi * Ji.T @ Ji for (mi, _, _), Ji in zip(bodies, J))
    D = sum(di * Ji.T @ Ji for (_, di, _), Ji in zip(bodies, J))

    def V(q):
        return m.gravity * sum(mi * p(q)[2] for mi, _, p in bodies)
    h = 1e-4
    K = np.zeros((5, 5))
    for i, ei in enumerate(np.eye(5)):
        for j, ej in enumerate(np.eye(5)):
            K[i, j] = (V(h * ei + h * ej) - V(h * ei - h * ej) - V(-h * ei + h * ej) + V(-h * ei - h * ej)) / (4 * h * h)
    F0 = (V(h * np.eye(5)[2]) - V(-h * np.eye(5)[2])) / (2 * h)
    thrust = lambda a: _rot_np(a[0], a[1]) @ np.array([0.0, 0.0, a[2]])   # noqa: E731
    Q_att = J[0].T @ _jac(thrust, np.array([0.0, 0.0, F0]))
    Minv = np.linalg.inv(M)
    A = np.zeros((13, 13))
    A[0:5, 5:10] = np.eye(5)
    A[5:10, 0:5], A[5:10, 5:10], A[5:10, 10:13] = -Minv @ K, -Minv @ D, Minv @ Q_att
    B = np.zeros((13, 3))
    for i in range(3):
        A[10 + i, 10 + i] = -1.0 / fcu.tau[i]
        B[10 + i, i] = fcu.gain[i] / fcu.tau[i]
    return A, B, F0


# finite differences: J with h = 1e-6, K with h = 1e-4 (round-off ~ eps |V| / h^2 of K's ~ 30 N m
# entries): measured at most 5.3e-9 of A's largest entry over the cases below; 5e-8 is 10x that and
# 4-6 orders below what lumping the cable's mass changes (measured 2.2e-3 ... 9.1e-2).
REF_TOL = 5e-8


@pytest.mark.parametrize("mass,length,cable", [(1.5, 2.0, 0.3), (0.5, 1.0, 0.5), (1.0, 3.0, 0.05), (1.5, 2.0, 0.0)])
def test_cable_mass_linearization_matches_the_point_mass_reference(default_cfg, mass, length, cable):
    """The generator's A, B and hover point with a rod cable against reference_linearization; the
    two usual shortcuts fail it: the cable's mass lumped at the payload, and split between its
    ends (its weight right, its inertia wrong)."""
    cfg = _with_model(default_cfg, payload_mass=mass, cable_length=length, cable_mass=cable)
    model = mdl.derive_from_config(cfg)
    A, B = mdl.linearize(model)
    Ar, Br, F0 = reference_linearization(cfg)
    scale = np.abs(Ar).max()
    np.testing.assert_allclose(A, Ar, rtol=0, atol=REF_TOL * scale)
    np.testing.assert_allclose(B, Br, rtol=0, atol=1e-12 * np.abs(Br).max())   # the lag: exact
    # hover: the thrust carries all three masses (F0 from V's gradient, central differences of a
    # function linear in z: round-off only, measured <= 9e-13 relative)
    assert model.hover_thrust == pytest.approx(F0, rel=1e-11)
    assert model.hover_thrust == pytest.approx(cfg.hover_thrust, rel=1e-15)
    if cable == 0.0:
        return
    m = cfg.model
    for wrong in (dict(payload_mass=m.payload_mass + cable, cable_mass=0.0),
                  dict(uav_mass=m.uav_mass + cable / 2, payload_mass=m.payload_mass + cable / 2, cable_mass=0.0)):
        Aw, _ = mdl.linearize(mdl.derive_from_config(_with_model(cfg, **wrong)))
        assert np.abs(Aw - Ar).max() > 100 * REF_TOL * scale, wrong


def test_cable_mass_hover_equilibrium(default_cfg):
    """With a 0.3 kg cable, hover (F = (m_u + m_l + m_c) g) is an equilibrium, and the references
    hold it at the same thrust; the massless hover thrust lets the whole vehicle fall at
    m_c g / (m_u + m_l + m_c) (a free body: all of it accelerates together)."""
    from codegen.references import kf as ref_kf, mpc as ref_mpc, planner as ref_planner
    cfg = _with_model(default_cfg, cable_mass=0.3)
    m = cfg.model
    model = mdl.derive_from_config(cfg)
    F0 = (m.uav_mass + m.payload_mass + m.cable_mass) * m.gravity
    assert model.hover_thrust == pytest.approx(F0, rel=1e-15) and cfg.hover_thrust == pytest.approx(F0, rel=1e-15)
    # round-off of M^-1 rhs with terms ~ g: measured 1.3e-15 m/s^2 (the massless thrust's is 0.55)
    assert np.abs(f_np(model, model.x_hover, model.u_hover)).max() < 1e-12
    for x_h, u_h in (ref_kf.hover(cfg), ref_planner.hover_point(cfg)):
        np.testing.assert_allclose(x_h, model.x_hover, rtol=1e-15)
        np.testing.assert_allclose(u_h, model.u_hover, rtol=1e-15)
    assert ref_mpc.MpcReference(cfg).F0 == pytest.approx(F0, rel=1e-15)
    x = model.x_hover.copy()
    x[12] = (m.uav_mass + m.payload_mass) * m.gravity
    xd = f_np(model, x, model.u_hover)
    assert xd[7] == pytest.approx(-m.cable_mass * m.gravity / (m.uav_mass + m.payload_mass + m.cable_mass), rel=1e-12)
    np.testing.assert_allclose(np.delete(xd, [7, 12]), 0.0, atol=1e-12)


@pytest.mark.parametrize("cable", [0.1, 0.3, 1.5])
def test_cable_mass_swing_frequency_is_the_linearizations(default_cfg, cable):
    """Undamped, the swing eigenvalues of A are +-j swing_frequency (the rod's formula, derived in
    its docstring); the massless formula with the cable's mass lumped at the payload is off."""
    cfg = _with_model(default_cfg, cable_mass=cable, uav_drag=0.0, payload_drag=0.0)
    lam = np.linalg.eigvals(mdl.linearize(mdl.derive_from_config(cfg))[0])
    swing = lam[np.abs(lam.imag) > 1e-6]
    assert swing.size == 4
    w = mdl.swing_frequency(cfg.model)
    # eigenvalues of a 13 x 13 real matrix with entries ~ 30 (backward stable: ~1e-14 relative to the
    # ~3 rad/s swing): measured <= 4.4e-16 relative and real parts exactly 0; 1e-12 is 100x the estimate
    np.testing.assert_allclose(np.abs(swing.imag), w, rtol=1e-12)
    np.testing.assert_allclose(swing.real, 0.0, atol=1e-12)
    lumped = mdl.swing_frequency(_with_model(cfg, payload_mass=cfg.model.payload_mass + cable, cable_mass=0.0).model)
    assert abs(lumped / w - 1.0) > 1e-4        # measured 0.069 % at 0.1 kg, 0.40 % at 1.5 kg


def test_cable_mass_energy_is_conserved(default_cfg):
    """No drag, the thrust held vertical at hover (a conservative force, potential -F z), 0.5 and
    0.3 rad of swing and a 1.5 kg rod: E = T + V - F z stays constant over 20 s of RK4 at 1 kHz,
    where T is checked against the rod's two Gauss points, a reference independent of T_c's
    formula; the same states' energy with the cable's mass lumped at the payload drifts."""
    cfg = _with_model(default_cfg, cable_mass=1.5, uav_drag=0.0, payload_drag=0.0)
    model = mdl.derive_from_config(cfg)
    lumped = mdl.derive_from_config(_with_model(cfg, payload_mass=3.0, cable_mass=0.0))
    x0 = model.x_hover.copy()
    x0[3], x0[4], x0[5], x0[9] = 0.5, 0.3, 0.4, -0.2
    # the model's T and V against the point masses at a moving, swung state
    bodies, q, dq = _bodies(cfg.model), x0[0:5], x0[5:10]
    T_ref = 0.5 * sum(mi * np.dot(_jac(p, q) @ dq, _jac(p, q) @ dq) for mi, _, p in bodies)
    V_ref = cfg.model.gravity * sum(mi * p(q)[2] for mi, _, p in bodies)
    T, V = (float(v) for v in model.energy(x0))
    assert T == pytest.approx(T_ref, rel=1e-9) and V == pytest.approx(V_ref, rel=1e-12)   # J by central differences: ~1e-12
    plant = Plant(model, rate=1000.0, x0=x0)
    E, E_lumped = [mdl.mechanical_energy(model, plant.x)], [mdl.mechanical_energy(lumped, plant.x)]
    for _ in range(2000):
        plant.step(model.u_hover, 0.01)
        E.append(mdl.mechanical_energy(model, plant.x))
        E_lumped.append(mdl.mechanical_energy(lumped, plant.x))
    E, E_lumped = np.array(E), np.array(E_lumped)
    swing = E[0] - mdl.mechanical_energy(model, model.x_hover)       # the energy in the motion [J]
    drift = np.abs(E - E[0]).max()
    # RK4 at h = 1 ms on a ~3 rad/s swing: measured 2.7e-13 of the 7.8 J in the swing (round-off
    # scale); 1e-11 is 40x that.  The lumped cable's energy of the same states moves by 19 %.
    assert drift < 1e-11 * swing, f"energy drifted by {drift:.3e} J of {swing:.3f} J"
    assert np.abs(E_lumped - E_lumped[0]).max() > 1e-2 * swing


def test_cable_mass_zero_reproduces_the_committed_generated_code():
    """The shipped default with model.cable_mass = 0 written out has the digest, the manifest and
    every generated file of the committed generated/ (byte for byte); a 0.3 kg cable changes the
    configuration's digest and the tables."""
    from codegen import generator
    raw = tomllib.loads(config.DEFAULT_CONFIG.read_text())
    shipped = config.from_dict({s: {k: v for k, v in t.items() if k != "cable_mass"} for s, t in raw.items()},
                               name="default")
    zero = config.from_dict({**raw, "model": {**raw["model"], "cable_mass": 0.0}}, name="default")
    heavy = config.from_dict({**raw, "model": {**raw["model"], "cable_mass": 0.3}}, name="default")
    assert zero.digest() == shipped.digest() and "cable_mass" not in zero.to_dict()["model"]
    assert heavy.digest() != zero.digest() and heavy.to_dict()["model"]["cable_mass"] == 0.3
    ours = generator.render_all(generator.derive(zero), "double")
    assert ours == generator.render_all(generator.derive(shipped), "double")
    stamp = re.compile(r'stamp[": ]+[0-9a-f]+')     # the generator's sources' hash: generated/ is regenerated on their change
    for name, text in ours.items():
        assert stamp.sub("", (ROOT / "generated" / "double" / name).read_text()) == stamp.sub("", text), name
    theirs = generator.render_all(generator.derive(heavy), "double")
    assert theirs["sp_kf_tables.h"] != ours["sp_kf_tables.h"] and theirs["sp_mpc_tables.h"] != ours["sp_mpc_tables.h"]


#: codegen/configs/cable_mass/: the configuration each copies, by the file name's prefix
CABLE_MASS_BASES = {"heavy_cable": "default.toml", "holdout_cable": "holdout.toml"}


@pytest.mark.parametrize("path", sorted((config.CONFIG_DIR / "cable_mass").glob("*.toml")), ids=lambda p: p.name)
def test_cable_mass_configurations_are_their_base_with_a_cable_mass(path):
    """codegen/configs/cable_mass/PREFIX_M.toml (docs/evaluation.md's heavy-cable flights) is its
    shipped base (CABLE_MASS_BASES) with model.cable_mass = M and nothing else changed."""
    prefix, mass = path.stem.rsplit("_", 1)
    base = config.CONFIG_DIR / CABLE_MASS_BASES[prefix]
    raw, want = tomllib.loads(path.read_text()), tomllib.loads(base.read_text())
    assert raw["model"].pop("cable_mass") == float(mass)
    want["model"].pop("cable_mass", None)
    assert raw == want, (f"{path.name}: not {base.name} but for model.cable_mass: copy {base.name}, set cable_mass, "
                         "and fly docs/evaluation.md's heavy-cable commands again")


def test_cable_mass_swing_frequency_is_the_mujoco_chains(default_cfg):
    """The MuJoCo plant's 10-link, 0.3 kg chain swung by 0.05 rad, attitude held level at hover
    thrust: its swing frequency (upward zero crossings of theta_l, interpolated, over 12 s) is the
    rod model's within 0.5 % (measured -0.18 %; the chain is not rigid: -1.3 % at 1.5 kg), while
    the massless model's is more than 2 % off (measured +2.93 %)."""
    mujoco = pytest.importorskip("mujoco")
    from codegen.sim.mujoco_plant import MujocoParams, MujocoPlant
    mc, ang = 0.3, 0.05
    p = MujocoPlant(mdl.derive_from_config(default_cfg), MujocoParams(cable_mass=mc))
    a = p.m.jnt_qposadr[mujoco.mj_name2id(p.m, mujoco.mjtObj.mjOBJ_JOINT, "ball0")]
    p.d.qpos[a:a + 4] = [np.cos(ang / 2), 0.0, np.sin(ang / 2), 0.0]
    mujoco.mj_forward(p.m, p.d)
    p.x = p._state()
    th = [p.x[3]]
    for _ in range(1200):
        p.step(np.array([0.0, 0.0, p.total_mass * default_cfg.model.gravity]), 0.01)
        th.append(p.x[3])
    th, t = np.array(th), 0.01 * np.arange(len(th))
    k = np.flatnonzero((th[:-1] < 0) & (th[1:] >= 0))
    up = t[k] - th[k] * 0.01 / (th[k + 1] - th[k])
    w = 2 * np.pi / np.mean(np.diff(up))
    rod = mdl.swing_frequency(_with_model(default_cfg, cable_mass=mc).model)
    assert w == pytest.approx(rod, rel=5e-3)
    assert abs(w / mdl.swing_frequency(default_cfg.model) - 1.0) > 0.02
