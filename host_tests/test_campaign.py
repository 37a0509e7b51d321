"""The robustness campaign (codegen/workflows/campaign.py): specification errors name the field;
mission parameters depend on the master seed and the mission index only; an interrupted campaign
resumes without flying a mission twice; a mission that raises is recorded and the rest goes on;
the report is regenerated from missions.jsonl alone; a dask.distributed LocalCluster gives the
same per-mission lines as the local process pool.

The flights are very short missions on the rigid plant (one or two moves, about 4 s of flight):
the point is the bookkeeping, not the control (host_tests/test_closedloop.py and test_mujoco.py
test that)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from codegen import cli
from codegen.generator import config as cfgmod
from codegen.sim import waypoints as wpmod
from codegen.workflows import campaign as cp

SHORT = {
    "campaign": {"missions": 4, "seed": 11, "plant": "rigid", "hold": 2.0},
    "waypoints": {"count": [1, 2], "spacing": [1.0, 1.0], "step_xy": [0.2, 0.8], "step_z": [-0.3, 0.3]},
    "plant": {"payload_mass_error": {"uniform": [-0.2, 0.2]}, "cable_length_error": {"uniform": [-0.1, 0.1]}},
    "sensors": {"noise_scale": {"normal": [1.0, 0.3], "clip": [0.5, 2.0]}, "latency": {"uniform": [0.0, 0.02]},
                "dropout_prob": {"uniform": [0.0, 0.05]}},
}


def _spec(**changes):
    raw = json.loads(json.dumps(SHORT))
    for dotted, v in changes.items():
        sec, key = dotted.split(".")
        if v is None:
            raw[sec].pop(key, None)
        else:
            raw.setdefault(sec, {})[key] = v
    return raw


def _lines(out: Path) -> dict:
    """Mission -> its JSON line without the wall-clock measurements (the only part that differs
    between two runs of the same mission)."""
    _, recs = cp.read_lines(out / "missions.jsonl")
    return {r["mission"]: json.dumps({k: v for k, v in r.items() if k != "timing"}, sort_keys=True) for r in recs}


# ---------------------------------------------------------------------------------------------
# specification

@pytest.mark.parametrize("changes, field", [
    ({"campaign.missions": None}, "campaign.missions"),
    ({"campaign.missions": 0}, "campaign.missions"),
    ({"campaign.missions": 2.5}, "campaign.missions"),
    ({"campaign.plant": "gazebo"}, "campaign.plant"),
    ({"campaign.hold": 1.0}, "campaign.hold"),
    ({"campaign.config": "no_such_config"}, "campaign.config"),
    ({"campaign.colour": 1}, "campaign.colour"),
    ({"waypoints.count": [3, 2]}, "waypoints.count"),
    ({"waypoints.spacing": [1.1, 1.4]}, "waypoints.spacing"),        # no multiple of time_step 0.5 in it
    ({"waypoints.step_xy": [0.2, 5.0]}, "waypoints.step_xy/step_z/spacing"),         # 5 m in 1 s: beyond the tilt bound
    ({"waypoints.step_z": [-3.0, 0.0]}, "waypoints.step_xy/step_z/spacing"),  # 3 m down in 1 s: beyond the thrust bounds
    ({"waypoints.z_range": [-1.0, 0.0]}, "waypoints.z_range"),        # the start (-2 m) outside
    ({"waypoints.tilt_margin": 0.0}, "waypoints.tilt_margin"),
    ({"plant.payload_mass_error": {"uniform": [-1.5, 0.2]}}, "plant.payload_mass_error"),
    ({"plant.payload_mass_error": {"normal": [0.0, 0.1]}}, "plant.payload_mass_error"),   # unbounded below -1
    ({"plant.payload_mass_error": {"normal": [0.0, -0.1], "clip": [-0.5, 0.5]}}, "plant.payload_mass_error.normal"),
    ({"plant.payload_mass_error": {"uniform": [0.0, 0.1], "clip": [0, 1]}}, "plant.payload_mass_error.clip"),
    ({"plant.payload_mass_error": {"beta": [1, 2]}}, "plant.payload_mass_error"),
    ({"plant.payload_mass_error": "big"}, "plant.payload_mass_error"),
    ({"plant.payload_mass_error": math.nan}, "plant.payload_mass_error"),
    ({"plant.wind_speed": 3.0}, "plant.wind_speed"),                  # MuJoCo only, and the plant is rigid
    ({"plant.cable_mass": {"uniform": [0.1, 0.3]}}, "plant.cable_mass"),
    ({"plant.gust": 1.0}, "plant.gust"),
    ({"sensors.latency": 1.0}, "sensors.latency"),
    ({"sensors.dropout_prob": 1.0}, "sensors.dropout_prob"),
    ({"sensors.noise_scale": -1.0}, "sensors.noise_scale"),
    ({"campaign.identify": "yes"}, "campaign.identify"),
    ({"campaign.identify": 1}, "campaign.identify"),
    ({"campaign.identify": True}, "campaign.identify"),             # the rigid plant: identification is MuJoCo's
])
def test_spec_error_names_the_field(changes, field):
    with pytest.raises(cp.SpecError) as e:
        cp.validate(_spec(**changes))
    assert str(e.value).startswith(f"{field}:"), str(e.value)
    assert "\n" not in str(e.value)


def test_turbulence_passes_only_where_the_plant_has_it():
    raw = _spec(**{"campaign.plant": "mujoco", "plant.turbulence": 7.7})
    if cp._turbulence_supported():
        assert cp.validate(raw)["plant"]["turbulence"] == {"constant": 7.7}
    else:
        with pytest.raises(cp.SpecError, match=r"^plant.turbulence: .*no turbulence model"):
            cp.validate(raw)
    assert cp.validate(_spec(**{"plant.turbulence": 0.0}))["plant"]["turbulence"] == {"constant": 0.0}


def test_shipped_spec_is_valid_and_every_field_documented():
    path = Path(cp.__file__).resolve().parent.parent / "campaigns" / "default.toml"
    spec, cfg = cp.load_spec(path)
    assert spec["campaign"]["missions"] >= 1000 and spec["campaign"]["plant"] == "mujoco"
    text = path.read_text()
    for sec in ("campaign", "waypoints", "plant", "sensors"):
        for key in spec[sec]:
            (line,) = [ln for ln in text.splitlines() if ln.startswith(f"{key} =")]
            assert "#" in line, f"{sec}.{key} has no comment in {path.name}"


def test_identify_spec_has_the_default_draws_and_its_own_digest():
    """codegen/campaigns/identify.toml is default.toml with campaign.identify = true: every mission
    draws the same payload, conditions and waypoints (the comparison is mission by mission), the
    digest differs (its results are another campaign's), and identify = false is the default's
    digest (a specification without the key keeps the digest it had)."""
    root = Path(cp.__file__).resolve().parent.parent / "campaigns"
    base, cfg = cp.load_spec(root / "default.toml")
    ident, cfg_i = cp.load_spec(root / "identify.toml")
    assert ident["campaign"].get("identify") is True and "identify" not in base["campaign"]
    assert cfg_i.digest() == cfg.digest()
    for i in (0, 1, 517):
        assert cp.draw(ident, cfg_i, i) == cp.draw(base, cfg, i)
    assert cp.digest(ident, cfg_i) != cp.digest(base, cfg)
    raw = cfgmod.read_toml(root / "default.toml")
    raw["campaign"]["identify"] = False
    assert cp.digest(cp.validate(raw, root), cfg) == cp.digest(base, cfg)


@pytest.mark.parametrize("name, mass, length", [("match", (-0.05, 0.05), (-0.02, 0.02)), ("mass_plus20", 0.2, 0.0),
                                                 ("mass_minus20", -0.2, 0.0), ("length_plus10", 0.0, 0.1),
                                                 ("length_minus10", 0.0, -0.1)])
def test_guard_specs_are_the_default_draws_with_the_named_payload(name, mass, length):
    """codegen/campaigns/guard_NAME.toml (docs/reliability.md's campaigns, whose commands the docs test
    does not fly: this covers them): valid, the payload error its name says (a constant, or the match
    campaign's uniform band), the cable 0.02 kg, and every other quantity drawn as in default.toml;
    mission i's waypoints are the default campaign's."""
    root = Path(cp.__file__).resolve().parent.parent / "campaigns"
    base, cfg = cp.load_spec(root / "default.toml")
    spec, cfg_g = cp.load_spec(root / f"guard_{name}.toml")
    assert cfg_g.digest() == cfg.digest()
    for key, want in (("payload_mass_error", mass), ("cable_length_error", length), ("cable_mass", 0.02)):
        d = spec["plant"][key]
        assert d == ({"uniform": list(want)} if isinstance(want, tuple) else {"constant": want}), (key, d)
    for sec in ("plant", "sensors"):
        for key, d in spec[sec].items():
            if key not in ("payload_mass_error", "cable_length_error", "cable_mass"):
                assert d == base[sec][key], (sec, key)
    assert spec["waypoints"] == base["waypoints"] and spec["campaign"]["seed"] == base["campaign"]["seed"]
    for i in (0, 7):
        assert cp.draw(spec, cfg_g, i)["waypoints"] == cp.draw(base, cfg, i)["waypoints"]


def test_identification_summary_on_constructed_records():
    """The summary's identification block: |value / true - 1| percentiles and the share of 95 %
    intervals that hold the truth, from the records alone; None for a campaign without it."""
    def rec(i, l_err, covered):
        return {"mission": i, "identification": {
            "cable_length": {"rel_error": l_err, "covered": covered},
            "payload_mass": {"rel_error": -2 * l_err, "covered": True}}}
    recs = [rec(0, 0.004, True), rec(1, -0.012, False), rec(2, 0.002, True), rec(3, -0.001, True)]
    s = cp.identification_stats(recs)
    assert s["missions"] == 4
    assert s["cable_length"]["ci95_coverage"] == 0.75 and s["payload_mass"]["ci95_coverage"] == 1.0
    assert s["cable_length"]["abs_rel_error"]["max"] == 0.012
    assert s["payload_mass"]["abs_rel_error"]["p50"] == pytest.approx(np.percentile([0.008, 0.024, 0.004, 0.002], 50))
    assert cp.identification_stats([{"mission": 0}]) is None


def test_report_states_the_guard_and_the_identification_of_the_records():
    """report.md's guard and identification sections say what the records say: the committed guard
    campaign with a 20 % heavier payload (docs/guard/mass_plus20) and the campaign with identification
    (docs/campaign_identify), recounted here from their missions.jsonl; a record set without them has
    neither section."""
    docs = Path(__file__).resolve().parents[1] / "docs"
    head, recs = cp.read_lines(docs / "guard" / "mass_plus20" / "missions.jsonl")
    text = cp.report_text(head, cp.summarize(head, recs))
    first = [r["result"]["guard"]["first_fired_s"] for r in recs]
    fired = [t for t in first if t is not None]
    assert fired, "the committed +20 % campaign declared no mismatch"
    assert (f'declared "payload configuration does not match": {len(fired)} of {len(recs)} missions '
            f"({100 * len(fired) / len(recs):.0f} %), within 10 s of the start in "
            f"{100 * sum(t <= 10.0 for t in fired) / len(recs):.0f} %; first declaration p50 "
            f"{np.percentile(fired, 50):.2f} s") in text
    nis = max(r["result"]["guard"]["nis_ratio_max"] for r in recs)
    assert f"max {nis:.2f}" in text and "## Identification" not in text
    head, recs = cp.read_lines(docs / "campaign_identify" / "missions.jsonl")
    text = cp.report_text(head, cp.summarize(head, recs))
    ok = [r for r in recs if r["status"] == "ok"]
    err = [abs(r["identification"]["cable_length"]["rel_error"]) for r in ok]
    cov = np.mean([r["identification"]["cable_length"]["covered"] for r in ok])
    assert (f"| cable length | {100 * np.percentile(err, 50):.2f} % | {100 * np.percentile(err, 90):.2f} % | "
            f"{100 * max(err):.2f} % | {100 * cov:.0f} % |") in text
    for r in recs:
        r["result"].pop("guard", None)
        r.pop("identification", None)
    text = cp.report_text(head, cp.summarize(head, recs))
    assert "## Mismatch guard" not in text and "## Identification" not in text


def test_cli_refuses_a_bad_spec_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[campaign]\nmissions = 3\nplant = "rigid"\n[plant]\nwind_speed = 2.0\n')
    assert cli.main(["campaign", "--spec", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: plant.wind_speed: applies to the mujoco plant only"), err
    assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit):
        cli.main(["campaign", "--report", str(tmp_path), "--jobs", "2"])


# ---------------------------------------------------------------------------------------------
# seeding and feasibility

def test_mission_parameters_depend_on_seed_and_index_only():
    spec = cp.validate(_spec())
    cfg = cfgmod.load_default()
    big = json.loads(json.dumps(spec))
    big["campaign"]["missions"] = 1000
    for i in (0, 3):                                  # the mission count changes nothing
        assert cp.draw(spec, cfg, i) == cp.draw(big, cfg, i)
    assert cp.digest(spec, cfg) == cp.digest(big, cfg)
    a, b = cp.draw(spec, cfg, 0), cp.draw(spec, cfg, 1)
    assert a["params"]["payload_mass_error"] != b["params"]["payload_mass_error"] and a["sim_seed"] != b["sim_seed"]
    other = json.loads(json.dumps(spec))
    other["campaign"]["seed"] += 1
    assert cp.draw(other, cfg, 0)["params"] != a["params"] and cp.digest(other, cfg) != cp.digest(spec, cfg)
    # the per-mission stream is the one numpy's SeedSequence.spawn gives mission i
    name = "plant.payload_mass_error"
    child = np.random.SeedSequence(11).spawn(4)[3]
    assert (np.random.SeedSequence(11, spawn_key=(3,)).generate_state(4) == child.generate_state(4)).all()
    want = np.random.default_rng(np.random.SeedSequence(11, spawn_key=(3, cp.zlib.crc32(name.encode())))).uniform(-0.2, 0.2)
    assert cp.draw(spec, cfg, 3)["params"]["payload_mass_error"] == want


def test_drawn_waypoints_are_feasible_and_the_check_can_fail():
    cfg = cfgmod.load_default()
    spec, _ = cp.load_spec(Path(cp.__file__).resolve().parent.parent / "campaigns" / "default.toml")
    w = spec["waypoints"]
    for i in range(200):
        wp = np.array(cp.draw(spec, cfg, i)["waypoints"])
        assert w["count"][0] + 1 <= len(wp) <= w["count"][1] + 1
        gaps = np.diff(np.r_[0.0, wp[:, 0]])
        assert np.allclose(gaps / w["time_step"], np.round(gaps / w["time_step"]), atol=1e-9)
        assert (gaps >= w["spacing"][0] - 1e-9).all() and (gaps <= w["spacing"][1] + 1e-9).all()
        assert (wp[:, 3] >= w["z_range"][0]).all() and (wp[:, 3] <= w["z_range"][1]).all()
        assert cp.feasibility(wp, cfg, w["tilt_margin"]) <= w["tilt_margin"] + 1e-12
    # the committed square: 5 m steps need 4 * 5 / dt^2 of g tan(0.5) = 5.36 m/s^2: 0.93 at dt = 2 s,
    # 1.66 at dt = 1.5 s (the speed at which the paper's Delta_RMSE is 32 %)
    use = {dt: cp.feasibility(wpmod.builtin("square", dt), cfg, 1.0) for dt in (1.5, 2.0)}
    g_tan = 9.81 * math.tan(0.5)
    assert use[2.0] == pytest.approx(4 * 5 / 2.0**2 / g_tan, rel=1e-12)
    assert use[1.5] == pytest.approx(4 * 5 / 1.5**2 / g_tan, rel=1e-12) and use[1.5] > 1.0


def test_final_offset_on_a_constructed_record():
    t = np.arange(0, 6.001, 0.01)
    target = np.array([1.0, 2.0, -2.0])
    payload = np.tile(target, (t.size, 1))
    payload[t < 4.0 - 1e-9, 0] += 5.0                  # far away before the last 2 s
    payload[t >= 4.0 - 1e-9, 1] += 0.03                # 3 cm off over the last 2 s
    assert cp.final_offset(t, payload, target) == pytest.approx(0.03, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# flights: pool, resume, failure, report, Dask

@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The short campaign flown in one go on a pool of 2."""
    out = tmp_path_factory.mktemp("camp_ref")
    spec = cp.validate(_spec())
    cfg = cfgmod.load_default()
    st = cp.run_campaign(spec, cfg, out, jobs=2, progress=False)
    assert st == dict(st, skipped=0, flown=4, errors=0)
    return spec, cfg, out


def test_campaign_flies_every_mission(reference):
    spec, cfg, out = reference
    lines = _lines(out)
    assert sorted(lines) == [0, 1, 2, 3]
    for i, ln in lines.items():
        r = json.loads(ln)
        assert r["status"] == "ok" and r["params"] == cp.draw(spec, cfg, i)["params"]
        # not diverged; the offset itself is mostly the cable length error (the generated code hangs the payload
        # at its own 2 m, up to 20 cm off), which no estimator in this design removes (issue 16, item 1)
        assert r["result"]["finite"] and r["result"]["final_offset_m"] < spec["campaign"]["divergence_offset"]
        pm = r["result"]["plant_model"]          # the plant is the drawn one, not the configuration's
        assert pm["payload_mass"] == pytest.approx(1.5 * (1 + r["params"]["payload_mass_error"]), rel=1e-12)
        assert pm["cable_length"] == pytest.approx(2.0 * (1 + r["params"]["cable_length_error"]), rel=1e-12)


def test_interrupted_campaign_resumes_and_skips_what_is_done(reference, tmp_path):
    spec, cfg, ref = reference
    st = cp.run_campaign(spec, cfg, tmp_path, jobs=2, progress=False, max_new=2)
    assert st["flown"] == 2 and len(_lines(tmp_path)) == 2
    with open(tmp_path / "missions.jsonl", "a") as f:      # killed while writing a line
        f.write('{"kind": "mission", "mission": 3, "sta')
    st = cp.run_campaign(spec, cfg, tmp_path, jobs=2, progress=False)
    assert st["skipped"] == 2 and st["flown"] == 2
    assert _lines(tmp_path) == _lines(ref)
    st = cp.run_campaign(spec, cfg, tmp_path, jobs=2, progress=False)      # all done: nothing flown
    assert st["flown"] == 0 and st["skipped"] == 4
    more = json.loads(json.dumps(spec))                                   # extended by --missions: one more
    more["campaign"]["missions"] = 5
    st = cp.run_campaign(more, cfg, tmp_path, jobs=2, progress=False)
    assert st["flown"] == 1 and st["skipped"] == 4 and sorted(_lines(tmp_path)) == [0, 1, 2, 3, 4]
    assert {k: v for k, v in _lines(tmp_path).items() if k < 4} == _lines(ref)
    assert cp.write_report(tmp_path, plots=False)["missions_specified"] == 5
    other = json.loads(json.dumps(spec))
    other["sensors"]["latency"] = {"constant": 0.01}
    with pytest.raises(cp.CampaignError, match="another specification"):
        cp.run_campaign(other, cfg, tmp_path, jobs=2, progress=False)


def test_a_raising_mission_is_recorded_and_the_campaign_goes_on(reference, tmp_path, monkeypatch):
    spec, cfg, ref = reference
    monkeypatch.setenv(cp.RAISE_ENV, "1")
    st = cp.run_campaign(spec, cfg, tmp_path, jobs=2, progress=False)
    assert st["flown"] == 4 and st["errors"] == 1
    got, want = _lines(tmp_path), _lines(ref)
    bad = json.loads(got.pop(1))
    assert bad["status"] == "error" and bad["seed"] == [11, 1] and "SP_CAMPAIGN_RAISE" in bad["error"]
    assert bad["traceback"] and bad["traceback"][-1].startswith("campaign.py:")
    assert bad["params"] == cp.draw(spec, cfg, 1)["params"]
    assert got == {k: v for k, v in want.items() if k != 1}
    s = cp.write_report(tmp_path, plots=False)
    assert s["errors"] == 1 and s["ok"] == 3 and s["error_list"][0]["mission"] == 1
    assert "## Missions that raised" in (tmp_path / "report.md").read_text()


def test_report_regenerates_from_the_lines_alone(reference, tmp_path):
    _, _, ref = reference
    (tmp_path / "missions.jsonl").write_bytes((ref / "missions.jsonl").read_bytes())
    s = cp.write_report(tmp_path)
    assert {p.name for p in tmp_path.glob("*.png")} == {"hist_metrics.png", "cdf_metrics.png", "vs_parameters.png"}
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(json.dumps(s))
    recs = [json.loads(v)["result"] for v in _lines(ref).values()]
    fo = [r["final_offset_m"] for r in recs]
    m = s["metrics"]["final_offset_m"]
    assert (m["p50"], m["p90"], m["max"]) == (np.percentile(fo, 50), np.percentile(fo, 90), max(fo))
    assert s["every_status_known"] and not s["diverged_missions"] and not s["non_finite_missions"]
    assert sum(s["status_counts"]["mpc"].values()) == sum(r["steps"] for r in recs)    # one MPC status per step
    assert cli.main(["campaign", "--report", str(tmp_path)]) == 0
    text = (tmp_path / "report.md").read_text()
    assert f"| final offset (last 2 s) | m | {m['p50']:.4f} |" in text
    # a status outside the generated enums is caught
    lines = (ref / "missions.jsonl").read_text().splitlines()
    r = json.loads(lines[1])
    r["result"]["solvers"]["planner"]["status_counts"]["UNKNOWN_9"] = 1
    (tmp_path / "missions.jsonl").write_text("\n".join([lines[0], json.dumps(r), *lines[2:]]) + "\n")
    s = cp.write_report(tmp_path, plots=False)
    assert not s["every_status_known"] and s["unknown_status"]["planner"] == ["UNKNOWN_9"]
    assert cli.main(["campaign", "--report", str(tmp_path)]) == 1         # the command says it failed


def test_dask_local_cluster_gives_the_pools_lines(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    spec, cfg, ref = reference
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        st = cp.run_campaign(spec, cfg, tmp_path, scheduler=cluster.scheduler_address, progress=False)
    assert st["executor"] == "dask" and st["flown"] == 4 and st["errors"] == 0
    assert _lines(tmp_path) == _lines(ref)
