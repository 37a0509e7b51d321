"""The disturbance states through the closed loop (codegen/sim/closedloop.py): the filter's d, the
MPC's prediction and command target and the planner's plan under d, flown together.

On the rigid plant (the controller's own model) a steady 3 m/s wind acts through the model's
linear drags as a constant force (d_uav w on the UAV, d_l w on the payload: the split model's
shape exactly).  The payload holds a waypoint 2 m from the start: with estimator.disturbance =
"none" (the paper's design) it settles off the waypoint by what the linear model predicts (the
study's 134.8 mm, docs/notes/disturbance.md), with the shipped default ("split", disturbance_q =
0.05 N^2/s) on it."""
import dataclasses

import numpy as np
import pytest

from codegen.generator import config
from codegen.sim import closedloop as cl
from codegen.sim.metrics import final_offset
from codegen.sim.plant import wind_force

WIND = np.array([3.0, 0.0, 0.0])   # [m/s]
WP = np.array([[1.0, 2.0, 0.0, -2.0], [3.0, 2.0, 0.0, -2.0]])   # t [s], payload x y z [m]
DURATION = 24.0                    # [s]: 21 s held after the last waypoint


def _fly(disturbance, tmp_path):
    cfg = config.load_default()
    assert cfg.estimator.disturbance == "split"       # the shipped default
    cfg = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, disturbance=disturbance))
    rec = cl.fly(cfg, DURATION, waypoints=WP, force=wind_force(cfg.model, WIND), gen_dir=tmp_path / disturbance, seed=0)
    return rec, final_offset(rec.t, rec.payload, WP[-1, 1:4])


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dloop")
    return {d: _fly(d, tmp) for d in ("none", "split")}


def test_split_removes_the_wind_offset_in_the_loop(flights):
    rec_n, off_n = flights["none"]
    rec_s, off_s = flights["split"]
    print(f"final offset: none {off_n * 100:.2f} cm, split {off_s * 100:.2f} cm; d estimate at the end "
          f"{np.round(rec_s.x_est[-1, 13:16], 3)} N")
    # none: the linear model's steady offset is 13.48 cm (the study's fixed point); measured 13.37 cm
    # here (the nonlinear plant, sensor noise): bound 0.5 cm, about 4x that difference
    assert abs(off_n - 0.1348) < 0.005
    # split: the offset left is sensor noise and the estimate still converging (0.54 N for 0.6 N at
    # the end: the shipped density is low, docs/notes/disturbance.md), measured 1.05 cm; bound 2 cm,
    # twice that and a sixth of "none"'s
    assert off_s < 0.02
    # the estimate is the force the wind exerts, in the split model's frame: horizontal force on
    # the vehicle (UAV and payload together) (d_uav + d_l) x 3 m/s = 0.6 N along x; measured 0.056 N
    # off over the last 2 s (still converging), bound 0.1 N
    d_end = rec_s.x_est[rec_s.t >= DURATION - 2.0, 13:16].mean(axis=0)
    np.testing.assert_allclose(d_end[:2], [0.6, 0.0], atol=0.1)
    assert np.all(np.isfinite(rec_s.x_est)) and set(np.unique(rec_s.mpc_status)) <= {0, 1}


def test_split_flies_the_same_interfaces(flights):
    """Every step gave the MPC the 16-entry state and every plan came from [x; d; u] (the record
    keeps the filter's state: 16 columns), and the planner succeeded throughout."""
    rec_s, _ = flights["split"]
    assert rec_s.x_est.shape[1] == 16 and rec_s.x_true.shape[1] == 13
    assert set(np.unique(rec_s.planner["status"])) <= {0, 1}


def test_evaluation_disturbance_section(tmp_path):
    """The evaluation's disturbance section (codegen/workflows/evaluate.disturbance_section) on the
    rigid plant: the shipped estimator against the paper's on the square in a 3 m/s wind. Measured
    13.50 cm (none) and 1.16 cm (estimated), d_x 0.582 N of the wind's 0.60 N (the vertical
    estimate still recovering from the manoeuvres' tilt losses, which the linear model does not
    have: -0.22 N). Bounds: none within 0.5 cm of the linear model's 13.48 cm (measured 0.02 cm off;
    the other test's 0.11 cm), estimated below 2 cm, d_x within 0.1 N; the figure written."""
    from codegen.workflows.evaluate import disturbance_section
    text = disturbance_section(config.load_default(), tmp_path, ("rigid",))
    row = next(line for line in text.splitlines() if line.startswith("| rigid |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    off_none, off_est = float(cells[1]), float(cells[2])
    d = [float(v) for v in cells[3].split(",")]
    assert abs(off_none - 13.48) < 0.5 and off_est < 2.0
    assert abs(d[0] - 0.6) < 0.1 and abs(d[1]) < 0.1
    assert (tmp_path / "disturbance_estimation.png").stat().st_size > 10_000
