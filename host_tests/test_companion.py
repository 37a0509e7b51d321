"""Companion-computer build: the CMake package installs and is found by a downstream project,
and the replay example reproduces the Python handles on a recorded measurement log."""
import shutil
import sys
import subprocess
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
