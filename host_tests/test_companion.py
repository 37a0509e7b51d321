"""Companion-computer build: the CMake package installs and is found by a downstream project,
and the replay example reproduces the Python handles on a recorded measurement log."""
import shutil
import sys
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from codegen.generator.names import GROUP_ATTITUDE
from codegen.host.handles import KalmanFilter, Mpc
from codegen.sim.plant import Plant
from codegen.sim.sensors import SensorModel

ROOT = Path(__file__).resolve().parent.parent


def run(cmd, **kw):
    res = subprocess.run(cmd, capture_output=True, text=True, **kw)
    assert res.returncode == 0, " ".join(map(str, cmd)) + "\n" + res.stdout + res.stderr
    return res.stdout


@pytest.fixture(scope="module")
def installed(gen_dirs, tmp_path_factory):
    if not shutil.which("cmake"):
        pytest.fail("cmake is required")
    base = tmp_path_factory.mktemp("companion")
    run(["cmake", "-S", ROOT / "firmware_module", "-B", base / "build", f"-DGEN_DIR={gen_dirs['double']}",
         f"-DPython3_EXECUTABLE={sys.executable}"])   # sp_companion: mavgen of this interpreter's pymavlink
    run(["cmake", "--build", base / "build"])
    run(["cmake", "--install", base / "build", "--prefix", base / "prefix"])
    return base


def test_find_package_after_install(installed, problem):
    """A downstream CMake project finds the installed package, links it and runs: the filter starts
    at the configuration's hover thrust, one MPC solve at hover is OPTIMAL and commands hover thrust
    (0.5 throttle in the consumer's map, whose hover thrust is 49.05 N)."""
    prefix = installed / "prefix"
    run(["cmake", "-S", ROOT / "host_tests" / "consumer", "-B", installed / "consumer", f"-DCMAKE_PREFIX_PATH={prefix}"])
    run(["cmake", "--build", installed / "consumer"])
    out = run([installed / "consumer" / "consumer"])
    F0 = problem.model.u_hover[2]
    throttle = min(0.9, max(0.1, 0.5 * float(np.float32(F0)) / float(np.float32(49.05))))
    assert out.strip() == f"hover_thrust={F0:.6f} status=0 throttle={throttle:.4f}"


def test_replay_example_reproduces_the_handles(installed, gen_dirs, problem, tmp_path):
    """A 5 s log (plant at hover after a push, sensors with noise and dropouts) through sp_replay
    and through the Python handles of the same generated code: the same commands (1e-9: the same
    C, built by CMake at -O3 and by the tests at -O2, without FMA on generic x86-64)."""
    plant = Plant(problem.model)
    plant.x[5] = 1.0                                    # a push: 1 m/s along x
    sensors = SensorModel(seed=4, dropout_prob=0.2)
    rows = []
    for _ in range(500):
        plant.step(problem.model.u_hover, 0.01)
        y, mask = sensors.measure(plant.x)
        rows.append([0.01, *y, mask])
    log = tmp_path / "log.csv"
    log.write_text("dt,x,y,z,theta,phi,mask\n" + "\n".join(
        ",".join(f"{v:.17g}" for v in r[:6]) + f",{int(r[6])}" for r in rows) + "\n")
    ref_pos = [0.5, 0.0, -2.0]
    out = run([installed / "build" / "sp_replay", log, *map(str, ref_pos)]).strip().splitlines()
    got = np.array([[float(v) for v in ln.split(",")] for ln in out[1:]])
    kf, mpc = KalmanFilter(gen_dirs["double"]), Mpc(gen_dirs["double"])
    ref = np.tile(np.r_[ref_pos, problem.model.u_hover], (50, 1))
    u = problem.model.u_hover.copy()
    expect = []
    for r in rows:
        ks = kf.step(r[0], u, r[1:6], int(r[6]))
        u, _, ms, _ = mpc.step(kf.x, u, ref)
        expect.append([*u, ms, ks])
    expect = np.array(expect)
    assert got.shape == expect.shape
    np.testing.assert_array_equal(got[:, 3:], expect[:, 3:])
    np.testing.assert_allclose(got[:, :3], expect[:, :3], rtol=0, atol=1e-9)
    # the log exercises what the replay must reproduce: position dropouts (the attitude-only mask,
    # about 20 % of the rows) and commands that reach the hard tilt bound (the active-set path)
    masks = [int(r[6]) for r in rows]
    assert 0.1 * len(rows) < masks.count(GROUP_ATTITUDE) < 0.3 * len(rows)
    assert np.abs(got[:, 0:2]).max() == problem.cfg.mpc.tilt_bound


# ---- the filter's mismatch guard over MAVLink: one STATUSTEXT per declared mismatch (issue 25 item 5) ----

class _GroundStation:
    """A ground station on the companion's port (pymavlink, MAVLink 2, the companion's GCS ids):
    heartbeats every 0.2 s so that the companion knows it, every STATUSTEXT it receives kept as
    (severity, text)."""

    def __init__(self, port):
        import threading
        from codegen.sim import mavlink_loop as ml
        self.conn, self.got, self.stop = ml._gcs(port), [], threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        last = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - last >= 0.2:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)     # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE
                last = now
            m = self.conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.05)
            if m is not None:
                self.got.append((int(m.severity), m.text))


@pytest.mark.parametrize("cable_mass, sent", [(0.5, 1), (0.02, 0)])
def test_companion_sends_one_statustext_when_the_guard_declares_a_mismatch(cable_mass, sent, tmp_path):
    """sp_companion flies the MuJoCo vehicle over MAVLink (lock-step) holding a point for 14 s: with a
    0.5 kg cable (a third of the configured payload's mass more weight) the filter's guard declares
    a mismatch and the companion sends one STATUSTEXT, severity MAV_SEVERITY_WARNING (4, common.xml),
    text "payload configuration does not match", which the ground station receives (and the vehicle,
    which forwards it); with a 0.02 kg cable none."""
    pytest.importorskip("pymavlink")
    from codegen.generator import config as cfgmod
    from codegen.generator.problem import derive
    from codegen.sim import mavlink_loop as ml
    from codegen.sim.mujoco_plant import MujocoParams
    cfg = cfgmod.load()
    z = -cfg.model.cable_length
    wp = np.array([[1.0, 0.0, 0.0, z], [3.0, 1.0, 0.0, z]])
    gcs = []

    def before_vehicle(ports):
        gcs.append(_GroundStation(ports["companion"]))
    try:
        rec, info = ml.fly(cfg, 14.0, waypoints=wp, plant="mujoco", problem=derive(cfg), gen_dir=tmp_path / "gen",
                           build_dir=tmp_path / "build", mujoco_params=MujocoParams(cable_mass=cable_mass),
                           before_vehicle=before_vehicle)
    finally:
        for g in gcs:
            g.stop.set()
            g.thread.join(5.0)
    guard = info["companion"]["guard"]
    assert guard["statustexts"] == sent and guard["fired"] == sent, guard
    assert info["companion"]["link"]["sent"]["STATUSTEXT"] >= sent
    assert gcs[0].got == [(4, "payload configuration does not match")] * sent, gcs[0].got
    if sent:
        assert guard["mass_error"] > 0.2, guard      # the heavy cable read as payload mass: +0.5 / 1.5
