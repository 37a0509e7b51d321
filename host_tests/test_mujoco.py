"""The MuJoCo plant (10-link cable, PX4-like attitude loop): hover, pendulum frequency, decay,
the attitude loop against the model's first-order lag, and the closed loop on it."""
import mujoco
import numpy as np
import pytest

from codegen.generator import model as mdl
from codegen.sim import waypoints as wpmod
from codegen.sim import closedloop as cl
from codegen.sim.mujoco_plant import MujocoPlant


@pytest.fixture(scope="module")
def pmodel(default_cfg):
    return mdl.derive_from_config(default_cfg)


def hover(p):
    return np.array([0.0, 0.0, p.total_mass * p.model.params.gravity])


def swung(pmodel, angle):
    """The plant with the cable's first joint turned by `angle` about y (the payload displaced)."""
    p = MujocoPlant(pmodel)
    j = mujoco.mj_name2id(p.m, mujoco.mjtObj.mjOBJ_JOINT, "ball0")
    a = p.m.jnt_qposadr[j]
    p.d.qpos[a:a + 4] = [np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0]
    mujoco.mj_forward(p.m, p.d)
    p.x = p._state()
    return p


def test_hover_equilibrium_holds(pmodel):
    p = MujocoPlant(pmodel)
    for _ in range(500):
        p.step(hover(p), 0.01)
    assert np.abs(p.x[:12]).max() < 1e-9
    np.testing.assert_allclose(p.payload_position(), [0.0, 0.0, -pmodel.params.cable_length], atol=1e-9)


def test_pendulum_frequency_matches_the_rigid_model(pmodel, default_cfg):
    """Small swing (0.05 rad), attitude held level, thrust at hover: the chain's swing frequency
    is within 2 % of sqrt(g (m_u + m_l) / (m_u l)) (measured 0.4 %: the 0.05 kg cable)."""
    p = swung(pmodel, 0.05)
    th = []
    for _ in range(1200):
        p.step(hover(p), 0.01)
        th.append(p.x[3])
    th = np.array(th)
    t = 0.01 * np.arange(1, th.size + 1)
    up = t[1:][(th[:-1] < 0) & (th[1:] >= 0)]
    w = 2 * np.pi / np.mean(np.diff(up))
    assert w == pytest.approx(mdl.swing_frequency(default_cfg.model), rel=0.02)


def test_swing_decays_without_control(pmodel):
    """0.3 rad swing, no control but the level attitude hold and hover thrust: the energy
    (all bodies' kinetic + potential, minus the thrust's work potential F z) falls from one half
    second to the next, and the swing amplitude shrinks (measured 0.30 -> 0.06 rad in 60 s)."""
    p = swung(pmodel, 0.3)
    E, th = [], []
    for k in range(3000):
        p.step(hover(p), 0.01)
        th.append(p.x[3])
        if k % 50 == 0:
            E.append(p.energy() - p.thrust * p.x[2])
    assert np.all(np.diff(E) < 0), np.diff(E).max()
    assert np.abs(th[-500:]).max() < 0.5 * np.abs(th[:500]).max()


def test_attitude_loop_against_first_order_model(pmodel, default_cfg):
    """A 0.1 rad pitch step: the cascade reaches 63 % after 0.21 s against the model's
    tau = 0.2 s (the rate loop adds a short S-shaped start); within 25 % of tau and settled to 1 %."""
    p = MujocoPlant(pmodel)
    th = []
    for _ in range(150):
        p.step(hover(p) + [0.1, 0.0, 0.0], 0.01)
        th.append(p.x[10])
    th = np.array(th)
    t63 = 0.01 * (1 + np.argmax(th >= 0.1 * (1 - np.exp(-1))))
    assert t63 == pytest.approx(default_cfg.fcu.tau[0], rel=0.25)
    assert abs(th[-1] - 0.1) < 1e-3


def test_closed_loop_on_mujoco_square(default_cfg, problem, gen_dirs):
    wp = wpmod.builtin("square", 2.5)
    rec = cl.fly(default_cfg, float(wp[-1, 0]) + 2.0, waypoints=wp, problem=problem, gen_dir=gen_dirs["double"],
                 plant="mujoco")
    assert np.all(np.isfinite(rec.x_true)) and np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.payload))
    assert set(rec.mpc_status) <= {0, 1, 2, 3} and set(rec.kf_status) == {0} and set(rec.planner["status"]) == {0}
    assert np.linalg.norm(rec.payload[-1] - wp[-1, 1:]) < 0.5
