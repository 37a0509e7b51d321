"""The first hour of a new user (issue 23, item 7): identify's [fcu] goes into a configuration by
one command, --trajectory holdout flies, the summary line says what the MPC's iteration count
means, and a run with --payload-mass / --cable-length is labelled with them (output and JSON).
(--version: test_cli_errors.py.)"""
from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from codegen import cli
from codegen.generator import config
from codegen.sim import waypoints as wpmod
from codegen.workflows import simulate
from codegen.workflows import identify as idf

from test_cli_errors import _identify_csv, run_cli

HOLDOUT = config.CONFIG_DIR / "holdout.toml"


@pytest.fixture(scope="module")
def log_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("identify") / "flight.csv"
    path.write_text(_identify_csv())
    return path


def test_identify_out_writes_the_base_configuration_with_the_fitted_fcu(log_csv, tmp_path, capsys):
    """identify --config BASE --out MY writes BASE with [fcu] replaced, which generate takes."""
    my = tmp_path / "my.toml"
    rc, _ = run_cli(["identify", "--log", str(log_csv), "--config", str(HOLDOUT), "--out", str(my)])
    out = capsys.readouterr().out
    assert rc == 0 and f"wrote {my} (a complete configuration)" in out
    base, mine = tomllib.loads(HOLDOUT.read_text()), tomllib.loads(my.read_text())
    assert {k: v for k, v in mine.items() if k != "fcu"} == {k: v for k, v in base.items() if k != "fcu"}
    assert "[fcu]" not in out                    # with --out the section is written, not printed
    # the fitted values (the printed fit lines, 4 digits) went in, not the base's
    fit = idf.identify(idf.read_log(log_csv, config.load(HOLDOUT).hover_thrust))
    for i, ch in enumerate(idf.CHANNELS):
        assert mine["fcu"]["tau"][i] == pytest.approx(fit[ch].chosen.tau, rel=1e-3)
        assert mine["fcu"]["gain"][i] == pytest.approx(fit[ch].chosen.K, rel=1e-3)
    assert mine["fcu"]["tau"] != base["fcu"]["tau"]
    # the base's other lines, comments included, are kept as they were
    text = my.read_text()
    for line in HOLDOUT.read_text().splitlines():
        if line.strip() and not line.lstrip().startswith(("gain =", "tau =")):
            assert line in text, line
    assert config.load(my).name == "my"
    gen = tmp_path / "gen"
    rc, _ = run_cli(["generate", "--config", str(my), "--out", str(gen)])
    assert rc == 0 and (gen / "manifest.json").is_file()
    man = json.loads((gen / "manifest.json").read_text())
    assert man["config"]["fcu"]["tau"] == mine["fcu"]["tau"]


def test_identify_into_its_own_output_replaces_the_section(log_csv, tmp_path):
    """A configuration identify wrote, given again as --config, comes out as it went in (its
    provenance comments and fitted section replaced, not added to)."""
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    assert run_cli(["identify", "--log", str(log_csv), "--out", str(a)])[0] == 0
    assert run_cli(["identify", "--log", str(log_csv), "--config", str(a), "--out", str(b)])[0] == 0
    first, second = a.read_text().split("\n", 1), b.read_text().split("\n", 1)
    assert second[1] == first[1] and second[0] == first[0].replace("default.toml", "a.toml")


def test_identify_fcu_only_writes_the_section(log_csv, tmp_path, capsys):
    """--fcu-only keeps the section alone (to merge by hand); without --out it is printed."""
    out = tmp_path / "fcu.toml"
    rc, _ = run_cli(["identify", "--log", str(log_csv), "--channels", "theta", "--out", str(out), "--fcu-only"])
    assert rc == 0
    written = tomllib.loads(out.read_text())
    assert list(written) == ["fcu"]
    dflt = config.load_default().fcu
    assert written["fcu"]["tau"][1:] == list(dflt.tau[1:]) and written["fcu"]["tau"][0] != dflt.tau[0]
    capsys.readouterr()
    rc, _ = run_cli(["identify", "--log", str(log_csv), "--channels", "theta"])
    printed = capsys.readouterr().out
    assert rc == 0 and tomllib.loads(printed[printed.index("# identified by"):]) == written


def test_identify_merges_into_a_base_without_a_plain_fcu_table(log_csv, tmp_path, capsys):
    """A base whose [fcu] is an inline table is written whole from its values (still complete)."""
    base = tmp_path / "inline.toml"
    text = config.DEFAULT_CONFIG.read_text()
    start, end = text.index("[fcu]"), text.index("[estimator]")
    base.write_text('fcu = { gain = [1.0, 1.0, 1.0], tau = [0.2, 0.2, 0.05] }\n' + text[:start] + text[end:])
    my = tmp_path / "my.toml"
    rc, _ = run_cli(["identify", "--log", str(log_csv), "--config", str(base), "--out", str(my)])
    assert rc == 0, capsys.readouterr().err
    mine, raw = tomllib.loads(my.read_text()), tomllib.loads(base.read_text())
    assert {k: v for k, v in mine.items() if k != "fcu"} == {k: v for k, v in raw.items() if k != "fcu"}
    assert mine["fcu"]["tau"] != raw["fcu"]["tau"]
    config.from_dict(mine)


@pytest.fixture(scope="module")
def holdout_run(tmp_path_factory):
    """simulate --trajectory holdout with the held-out payload given as overrides (2 s flown)."""
    d = tmp_path_factory.mktemp("holdout")
    argv = ["simulate", "--trajectory", "holdout", "--duration", "2", "--payload-mass", "1", "--cable-length", "1.5",
            "--json", str(d / "run.json")]
    import contextlib
    import io
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc, shown = run_cli(argv)
    return rc, buf.getvalue(), err.getvalue(), json.loads((d / "run.json").read_text())


def test_holdout_trajectory_flies(holdout_run):
    rc, out, err, res = holdout_run
    assert rc == 0 and not err, err
    wp = wpmod.builtin("holdout")
    assert res["trajectory"] == "holdout" and out.startswith(f"holdout: {len(wp)} waypoints, 2.0 s flown")
    assert res["duration_s"] == 2.0 and res["finite"]


def test_overrides_label_the_run(holdout_run, tmp_path, capsys):
    """The configuration is named with the overrides in the summary and the JSON, whose values are
    the ones flown."""
    _, out, _, res = holdout_run
    label = "default with --payload-mass 1 --cable-length 1.5"
    assert f"config {label} (m_l 1 kg, l 1.5 m)" in out
    assert res["config"]["name"] == label and res["config"]["overrides"] == {"payload_mass": 1.0, "cable_length": 1.5}
    # the overridden default is the held-out configuration in its values
    assert res["config"]["digest"] == config.load(HOLDOUT).digest()
    assert res["plant_model"] == {"payload_mass": 1.0, "cable_length": 1.5}
    # without overrides, the configuration's own name
    rc, _ = run_cli(["simulate", "--duration", "0.5", "--json", str(tmp_path / "e.json")])
    assert rc == 0 and json.loads((tmp_path / "e.json").read_text())["config"] == "default"
    rc, _ = run_cli(["simulate", "--duration", "0.5", "--cable-length", "1.5", "--json", str(tmp_path / "o.json")])
    assert rc == 0 and json.loads((tmp_path / "o.json").read_text())["config"] == "default with --cable-length 1.5"
    assert "config default with --cable-length 1.5" in capsys.readouterr().out


def test_summary_line_says_what_the_mpc_iterations_mean(holdout_run):
    _, out, _, res = holdout_run
    it = res["solvers"]["mpc"]["iterations"]["max"]
    (line,) = [ln for ln in out.splitlines() if ln.startswith("  statuses:")]
    assert f"mpc {res['solvers']['mpc']['status_counts']} ({simulate.mpc_iterations_text(it)})" in line
    assert "warm-started working set was optimal in every solve" in simulate.mpc_iterations_text(0)
    assert simulate.mpc_iterations_text(3).startswith("active-set iterations max 3: constraint rows")


def test_one_waypoint_at_the_start_has_no_delta_rmse(tmp_path, capsys):
    """Before: ZeroDivisionError (the open-loop plan never leaves the waypoint: RMSE_OL = 0)."""
    wp = tmp_path / "hover.csv"
    wp.write_text(f"t,x,y,z\n0,0,0,{-config.load_default().model.cable_length:g}\n")
    rc, _ = run_cli(["simulate", "--waypoints", str(wp), "--duration", "1", "--json", str(tmp_path / "h.json")])
    res = json.loads((tmp_path / "h.json").read_text())
    assert rc == 0 and res["rmse_ol"] == 0.0 and res["delta_rmse_pct"] is None and res["rmse_exec"] > 0.0
    assert "Delta_RMSE undefined" in capsys.readouterr().out


def test_unreachable_waypoint_names_the_bound_with_its_numbers():
    """The most demanding move is named with what it needs and what the bound allows, computed
    here from the configuration's values."""
    from codegen.sim.openloop import unreachable_message
    cfg = config.load_default()
    g, tilt = cfg.model.gravity, cfg.planner.tilt_bound
    wp = np.array([[2.0, 1.0, 0.0, -2.0], [4.0, 41.0, 0.0, -2.0], [8.0, 41.0, 0.0, -2.0]])
    msg = unreachable_message(cfg, wp, "ITER_LIMIT")
    need, allow = 4 * 40.0 / 2.0**2, g * np.tan(tilt)
    assert "waypoint 2 of 3 (t = 4 s, at (41, 0, -2) m) is 40 m from waypoint 1 (1, 0, -2) m in 2 s" in msg
    assert f"horizontal acceleration of {need:.4g} m/s^2, {need / allow:.3g} x the tilt bound {allow:.4g} m/s^2" in msg
    lo, hi = cfg.mpc.thrust_bounds
    up = unreachable_message(cfg, np.array([[1.0, 0.0, 0.0, 3.0]]), "ITER_LIMIT")
    assert f"vertical acceleration up of {4 * 5.0:.4g} m/s^2" in up and f"{(hi - 1) * g:.4g} m/s^2" in up
