"""The command line: every option takes effect on the path it reaches, or is refused with exit
status 2 and a message naming it (issue 12, item 8).  Runs go through codegen.cli.main in this
process (argparse's error() raises SystemExit(2) exactly as the command does); one test checks the
exit status of the real command."""
import json
import subprocess
import sys

import pytest

from codegen import cli
from codegen.sim import closedloop as cl
from codegen.sim import metrics
from codegen.sim import waypoints as wpmod

MISSION_S = 6.0     # [s] flown by the mission tests: three waypoints of the square at dt = 2 s


def _run(argv) -> int:
    """The exit status of `python -m codegen ARGV`, run in this process."""
    try:
        return cli.main(argv)
    except SystemExit as exc:      # argparse's error(): status 2
        return exc.code


def _json_run(argv, path):
    rc = cli.main([*argv, "--json", str(path)])
    assert rc == 0
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def missions(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    argv = ["simulate", "--trajectory", "square", "--dt", "2", "--duration", f"{MISSION_S:g}"]
    return {prec: _json_run([*argv, "--precision", prec], d / f"{prec}.json") for prec in ("double", "float")}


def test_simulate_precision_float_flies_the_float_build(missions, shipped_cfg):
    """Before: --precision reached only the estimation run; a mission flew the double build."""
    f, d = missions["float"], missions["double"]
    assert f["precision"] == "float" and d["precision"] == "double"
    assert f["component_precision"] == {"kf": "float", "mpc": "float", "planner": "float"}
    assert d["component_precision"] == {"kf": "double", "mpc": "double", "planner": "double"}
    # the open-loop baseline is the double build in both (an offline reference, not flown)
    assert f["rmse_ol"] == d["rmse_ol"]
    # a float build flying the double code would give bit-identical results
    assert f["rmse_exec"] != d["rmse_exec"]
    assert all(f["est_rmse"][k] != d["est_rmse"][k] for k in f["est_rmse"])
    # and the figures are those of the float build flown directly (same library, inputs and seed:
    # bit-identical, so exact equality)
    wp = wpmod.builtin("square", 2.0)
    rec = cl.fly(shipped_cfg, MISSION_S, waypoints=wp, precision="float")
    assert rec.precision == {"kf": "float", "mpc": "float", "planner": "float"}
    for k, i in (("theta_l", 3), ("phi_l", 4), ("dtheta_l", 8), ("dphi_l", 9)):
        assert f["est_rmse"][k] == metrics.state_rmse(rec.x_true[:, i], rec.x_est[:, i])
    g = metrics.grid(shipped_cfg.planner.sampling_time, MISSION_S)
    assert f["rmse_exec"] == metrics.rmse(metrics.zoh_reference(wp, g), metrics.resample(rec.t, rec.payload, g))


def test_simulate_mission_duration_takes_effect(missions, default_cfg):
    """Before: --duration reached only the estimation run; a mission flew the whole trajectory."""
    for res in missions.values():
        assert res["duration_s"] == MISSION_S
        assert res["steps"] == round(MISSION_S * default_cfg.mpc.rate)


def test_estimation_plant_mismatch_takes_effect(tmp_path):
    """Before: --plant-payload-mass/--plant-cable-length were ignored by the estimation run."""
    argv = ["simulate", "--duration", "3"]
    nominal = _json_run(argv, tmp_path / "n.json")
    mism = _json_run([*argv, "--plant-payload-mass", "1.0", "--plant-cable-length", "2.5"], tmp_path / "m.json")
    assert nominal["plant_model"] == {"payload_mass": 1.5, "cable_length": 2.0}
    assert mism["plant_model"] == {"payload_mass": 1.0, "cable_length": 2.5}
    assert all(mism["est_rmse"][k] != nominal["est_rmse"][k] for k in nominal["est_rmse"])


def test_estimation_duration_with_jitter_is_simulated_time(tmp_path):
    """Before: the estimation run took duration / 10 ms steps, so jittered intervals (mean 12.5 ms
    here) flew 25 % longer than --duration."""
    res = _json_run(["simulate", "--duration", "3", "--jitter", "0.005", "0.02"], tmp_path / "j.json")
    assert res["jitter_s"] == [0.005, 0.02]
    assert 3.0 <= res["t_end_s"] < 3.0 + 0.02      # the step that crosses 3 s is the last one (<= MAX long)


def test_plant_mass_zero_is_refused_not_ignored(capsys):
    """Before: `--plant-payload-mass 0` fell back to the generated mass (`0 or m_l`) silently."""
    rc = _run(["simulate", "--trajectory", "square", "--plant-payload-mass", "0"])
    assert rc == 2
    assert "--plant-payload-mass" in capsys.readouterr().err


REFUSED = [
    # simulate: mission-only options on the open-loop estimation run
    (["simulate", "--dt", "2"], "--dt"),
    (["simulate", "--feedback", "ground-truth"], "--feedback"),
    (["simulate", "--latency", "0.01"], "--latency"),
    (["simulate", "--fault", "gusts"], "--fault"),
    (["simulate", "--plant", "mujoco"], "--plant mujoco"),
    # simulate: estimation-only options and contradictions on a mission
    (["simulate", "--trajectory", "square", "--scenario", "excitation"], "--scenario"),
    (["simulate", "--trajectory", "square", "--waypoints", "wp.csv"], "--trajectory and --waypoints"),
    (["simulate", "--waypoints", "wp.csv", "--dt", "1.5"], "--dt"),
    (["simulate", "--trajectory", "square", "--fault", "latency", "--latency", "0.05"], "--latency"),
    (["simulate", "--trajectory", "square", "--fault", "jitter", "--jitter", "0.01", "0.01"], "--jitter"),
    (["simulate", "--trajectory", "square", "--fault", "mass-plus", "--plant-payload-mass", "1"],
     "--plant-payload-mass"),
    (["simulate", "--trajectory", "square", "--latency", "-0.01"], "--latency"),
    (["simulate", "--jitter", "0.02", "0.01"], "--jitter"),
    (["simulate", "--trajectory", "square", "--duration", "0"], "--duration"),
    # simulate --through module: the module runs its own filter at PX4's timing on the configuration's plant
    (["simulate", "--through", "module"], "--through"),
    (["simulate", "--trajectory", "square", "--through", "module", "--latency", "0.01"], "--latency"),
    (["simulate", "--trajectory", "square", "--through", "module", "--feedback", "ground-truth"], "--feedback"),
    (["simulate", "--trajectory", "square", "--through", "module", "--fault", "gusts"], "--fault"),
    (["simulate", "--trajectory", "square", "--through", "module", "--jitter", "0.01", "0.02"], "--jitter"),
    (["simulate", "--trajectory", "square", "--through", "module", "--plant-cable-length", "2.5"],
     "--plant-cable-length"),
    # simulate --through mavlink: sp_companion likewise; --realtime is its option only
    (["simulate", "--through", "mavlink"], "--through"),
    (["simulate", "--trajectory", "square", "--through", "mavlink", "--latency", "0.01"], "--latency"),
    (["simulate", "--trajectory", "square", "--through", "mavlink", "--fault", "gusts"], "--fault"),
    (["simulate", "--trajectory", "square", "--realtime"], "--realtime"),
    (["simulate", "--trajectory", "square", "--through", "module", "--realtime"], "--realtime"),
    (["bench", "mavlink", "--reps", "3"], "--reps"),
    # bench: options a component does not use
    (["bench", "mpc", "--duration", "10"], "--duration"),
    (["bench", "planner", "--duration", "10"], "--duration"),
    (["bench", "target", "--duration", "10"], "--duration"),
    (["bench", "target", "--reps", "3"], "--reps"),
    (["bench", "target", "--opt=-O3"], "--opt"),
    (["bench", "soak", "--reps", "3"], "--reps"),
    (["bench", "soak", "--opt=-O3"], "--opt"),
    (["bench", "mpc", "--reps", "0"], "--reps"),
    # evaluate
    (["evaluate", "--out", "x", "--jobs", "0"], "--jobs"),
]


@pytest.mark.parametrize("argv,option", REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_option_that_cannot_apply_is_refused(argv, option, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)          # nothing may be written; a refusal happens before any work
    rc = _run(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"error: {option}" in err, err
    assert list(tmp_path.iterdir()) == []


def test_refusal_exit_status_of_the_command():
    res = subprocess.run([sys.executable, "-m", "codegen", "simulate", "--trajectory", "square", "--scenario",
                          "excitation"], capture_output=True, text=True)
    assert res.returncode == 2 and "--scenario" in res.stderr and "usage:" in res.stderr


@pytest.mark.parametrize("component,argv,expect", [
    ("planner", ["--reps", "12", "--opt=-O1"], {"reps": 12, "opt": "-O1"}),   # before: reps clamped to 7
    ("planner", [], {"reps": 7, "opt": "-O2"}),
    ("mpc", ["--reps", "3"], {"reps": 3, "opt": "-O2"}),
    ("mpc", [], {"reps": 15, "opt": "-O2"}),
    ("soak", ["--duration", "5"], {"duration": 5.0}),
    ("soak", [], {"duration": 3600.0}),
])
def test_bench_options_reach_the_component(component, argv, expect, monkeypatch):
    from codegen.devtools import bench
    seen = {}

    def fake(cfg, **kw):
        seen.update(kw)
        return {}
    monkeypatch.setattr(bench, f"bench_{component}", fake)
    monkeypatch.setattr(bench, "print_mpc", lambda res: None)
    monkeypatch.setattr(bench, "print_planner", lambda res: None)
    assert cli.main(["bench", component, *argv]) == 0
    assert seen == expect


def test_evaluate_precision_option(monkeypatch, tmp_path):
    from codegen.workflows import evaluate as evaluation
    seen = {}
    monkeypatch.setattr(evaluation, "evaluate", lambda cfg, out, **kw: seen.update(kw) or {"wall_time_s": 0.0})
    (tmp_path / "report.md").write_text("")
    for given, expect in ((None, ("double", "float")), ("float", ("float",)), ("double", ("double",))):
        extra = [] if given is None else ["--precision", given]
        assert cli.main(["evaluate", "--out", str(tmp_path), *extra]) == 0
        assert seen["precisions"] == expect
