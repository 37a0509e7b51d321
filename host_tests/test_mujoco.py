"""The MuJoCo plant (10-link cable, PX4-like attitude loop): hover, pendulum frequency, decay,
the attitude loop against the model's first-order lag, and the closed loop on it."""
import mujoco
import numpy as np
import pytest

from codegen.generator import model as mdl
from codegen.sim import waypoints as wpmod
from codegen.sim import closedloop as cl
from codegen.sim import metrics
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


def test_physics_clock_follows_the_time_asked_for(pmodel):
    """A loop interval split by a command latency (10 ms as 9.9 + 0.1 ms: a latency 0.1 ms short of
    the loop interval) advances the plant by 10 ms, as one call does: the same state, bit for bit
    (the short segment takes no physics step; rounded per call, it took one, and the plant ran 11 ms
    per 10 ms), and a jittered loop's plant stays within half a physics step (0.5 ms) of the loop."""
    u = hover(MujocoPlant(pmodel)) * np.array([1.0, 1.0, 1.02]) + np.array([0.05, -0.03, 0.0])
    one, split = MujocoPlant(pmodel), MujocoPlant(pmodel)
    for _ in range(100):
        one.step(u, 0.01)
        split.step(u, 0.0099)
        split.step(u, 0.0001)
    assert split.t == one.t == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(split.x, one.x)
    jit = MujocoPlant(pmodel)
    rng = np.random.default_rng(3)
    asked = 0.0
    for _ in range(300):
        d = float(rng.uniform(0.0081, 0.0119))
        jit.step(u, d)
        asked += d
        assert abs(jit.t - asked) <= 0.5 * jit.q.timestep + 1e-12


def test_pendulum_frequency_matches_the_rigid_model(pmodel, default_cfg):
    """Small swing (0.05 rad), attitude held level, thrust at hover: the chain's swing frequency
    is within 1 % of sqrt(g (m_u + m_l) / (m_u l)) (measured +0.36 %: the 0.05 kg cable)."""
    p = swung(pmodel, 0.05)
    th = []
    for _ in range(1200):
        p.step(hover(p), 0.01)
        th.append(p.x[3])
    th = np.array(th)
    t = 0.01 * np.arange(1, th.size + 1)
    up = t[1:][(th[:-1] < 0) & (th[1:] >= 0)]
    w = 2 * np.pi / np.mean(np.diff(up))
    assert w == pytest.approx(mdl.swing_frequency(default_cfg.model), rel=0.01)


def test_swing_decays_without_control(pmodel):
    """0.3 rad swing, no control but the level attitude hold and hover thrust: the energy
    (all bodies' kinetic + potential, minus the thrust's work potential F z) falls from one half
    second to the next, and the swing amplitude decays at the rate of the rigid model's linearized
    swing mode (the drag; the chain's joint damping is small): the largest swing of the last 5 s
    over that of the first 5 s is exp(Re(lambda) 25 s) = 0.501 within 5 % (measured 0.494, -1.5 %;
    the two windows' peaks are 25 s +- half a period apart, +-3 % by themselves)."""
    p = swung(pmodel, 0.3)
    E, th = [], []
    for k in range(3000):
        p.step(hover(p), 0.01)
        th.append(p.x[3])
        if k % 50 == 0:
            E.append(p.energy() - p.thrust * p.x[2])
    assert np.all(np.diff(E) < 0), np.diff(E).max()
    lam = np.linalg.eigvals(mdl.linearize(pmodel)[0])
    sigma = lam[np.abs(lam.imag) > 1e-6].real.max()
    assert np.abs(th[-500:]).max() / np.abs(th[:500]).max() == pytest.approx(np.exp(sigma * 25.0), rel=0.05)


def test_attitude_loop_against_first_order_model(pmodel, default_cfg):
    """A 0.1 rad pitch step: the cascade reaches 63 % after 0.21 s against the model's
    tau = 0.2 s (the rate loop adds a short S-shaped start): within 10 % of tau; after 1.5 s it is
    within 1e-5 rad of the command (measured 3.8e-6) and it never overshoots by more than 5e-5 rad
    (measured 1.1e-5)."""
    p = MujocoPlant(pmodel)
    th = []
    for _ in range(150):
        p.step(hover(p) + [0.1, 0.0, 0.0], 0.01)
        th.append(p.x[10])
    th = np.array(th)
    t63 = 0.01 * (1 + np.argmax(th >= 0.1 * (1 - np.exp(-1))))
    assert t63 == pytest.approx(default_cfg.fcu.tau[0], rel=0.1)
    assert abs(th[-1] - 0.1) < 1e-5
    assert th.max() < 0.1 + 5e-5


def test_closed_loop_on_mujoco_square(default_cfg, problem, gen_dirs):
    """The square at dt = 2.5 s on the MuJoCo plant: every MPC solve OPTIMAL, every filter step OK and
    every plan OPTIMAL (measured: all of them; no constraint becomes active), each waypoint passed
    within 0.15 m within 0.4 s of its time (measured at most 0.069 m), 0.1 m from the last one at the
    end (measured 0.054 m), swing estimation RMSE below 0.03 rad per axis (measured 0.0150 / 0.0152;
    depends on the filter's prediction), and the payload's RMSE against the waypoints within 0.5 % of
    the rigid plant's (measured +0.17 %: the README's "a few tenths of a percent")."""
    wp = wpmod.builtin("square", 2.5)
    duration = float(wp[-1, 0]) + 2.0
    rec = cl.fly(default_cfg, duration, waypoints=wp, problem=problem, gen_dir=gen_dirs["double"], plant="mujoco")
    assert np.all(np.isfinite(rec.x_true)) and np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.payload))
    assert np.count_nonzero(rec.mpc_status != 0) == 0, np.unique(rec.mpc_status, return_counts=True)
    assert np.count_nonzero(rec.kf_status != 0) == 0, np.unique(rec.kf_status, return_counts=True)
    n_plans = 1 + int(duration * default_cfg.planner.rate + 1e-9)
    assert list(rec.planner["status"]) == [0] * n_plans
    for tk, *p in wp:
        win = (rec.t > tk - 0.4) & (rec.t < tk + 0.4)
        assert np.linalg.norm(rec.payload[win] - p, axis=1).min() < 0.15, tk
    assert np.linalg.norm(rec.payload[-1] - wp[-1, 1:]) < 0.1
    est = np.sqrt(np.mean((rec.x_est[:, 3:5] - rec.x_true[:, 3:5]) ** 2, axis=0))
    assert np.all(est < 0.03), est
    rigid = cl.fly(default_cfg, duration, waypoints=wp, problem=problem, gen_dir=gen_dirs["double"])
    g = metrics.grid(0.05, duration - 0.05)
    ref = metrics.zoh_reference(wp, g)
    r_mj = metrics.rmse(metrics.resample(rec.t, rec.payload, g), ref)
    r_rigid = metrics.rmse(metrics.resample(rigid.t, rigid.payload, g), ref)
    assert abs(r_mj / r_rigid - 1.0) < 0.005, (r_mj, r_rigid)
