"""`python -m codegen verify --gen DIR` (issue 25 item 7): generated code of the shipped default and
of a second configuration (another payload and cable, the 13-state filter) passes against the
references built from each manifest's configuration; a number changed by hand in a table of the
filter, the MPC or the planner, and a table copied from the other configuration's directory, fail
with the failing check named (in the lines, the summary and the JUnit XML); input errors are one
line with exit status 2.  The tampering tests run the checks without the two flights
(verify.MISSIONS emptied: the component checks name the failure; the flights take 20 s each)."""
import json
import re
import shutil
import tomllib
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from codegen import cli
from codegen.generator import config
from codegen.sim import waypoints as wpmod
from codegen.workflows import verify
from conftest import casadi_plugins  # host_tests is on sys.path

LINE = re.compile(r"^(PASS|FAIL) (double|float) +(\S+) +error +(\S+) +bound +(\S+) +\(")


def run(argv, capsys):
    """(exit status, stdout lines, stderr) of `python -m codegen ARGV` in this process."""
    try:
        rc = cli.main(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out.splitlines(), err


def checks_of(lines) -> dict:
    """{(precision, check name): (verdict, error, bound)} of verify's check lines."""
    out = {}
    for ln in lines:
        m = LINE.match(ln)
        if m:
            out[m[2], m[3]] = (m[1], float(m[4]), float(m[5]))
    return out


def second_toml(path):
    """The default with another payload (0.8 kg on 1.2 m) and the paper's 13-state filter."""
    raw = tomllib.loads(config.DEFAULT_CONFIG.read_text())
    raw["model"].update(payload_mass=0.8, cable_length=1.2)
    raw["estimator"]["disturbance"] = "none"
    lines = []
    for sec, vals in raw.items():
        lines.append(f"[{sec}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in vals.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def gens(tmp_path_factory):
    """{"default": DIR, "second": DIR}, each written by `generate --precision both`."""
    d = tmp_path_factory.mktemp("verify")
    out = {}
    for name, extra in (("default", []), ("second", ["--config", str(second_toml(d / "second.toml"))])):
        assert cli.main(["generate", *extra, "--out", str(d / name), "--precision", "both"]) == 0
        out[name] = d / name
    return out


def copy_build(src, dst):
    shutil.copytree(src, dst)
    return dst


def tamper(path, array, pick):
    """Multiply an entry of the table `array` in the header `path` by 1.01: the first or the
    largest (pick) other than 0 and +-1, which the kernels may take as structure; return (old, new)
    text.  (Not every entry shows in every check: a gain of a row that no instance activates
    changes nothing there; the entries below do.)"""
    text = path.read_text()
    i = re.search(rf"static const \w+ {array}\[", text).end()
    j, k = text.index("{", i), text.index("}", i)
    nums = [m for m in re.finditer(r"-?\d+\.\d*(?:e-?\d+)?", text[j:k]) if float(m[0]) not in (0.0, 1.0, -1.0)]
    m = nums[0] if pick == "first" else max(nums, key=lambda m: abs(float(m[0])))
    new = repr(float(m[0]) * 1.01)
    path.write_text(text[:j + m.start()] + new + text[j + m.end():])
    return m[0], new


def failed(lines) -> set:
    return {name for (_, name), (verdict, _, _) in checks_of(lines).items() if verdict == "FAIL"}


# ---- it passes ------------------------------------------------------------------------------------

@casadi_plugins     # the planner's reference: HPIPM through CasADi's plugin (not under ASan)
@pytest.mark.slow   # both missions flown, about 25 s each: not in the quick tier
def test_default_passes_in_double_with_a_junit_file(gens, tmp_path, capsys):
    xml = tmp_path / "verify.xml"
    rc, lines, err = run(["verify", "--gen", str(gens["default"] / "double"), "--junit", str(xml)], capsys)
    checks = checks_of(lines)
    assert rc == 0, "\n".join(lines)
    # every component and both missions checked: the identification manoeuvre is committed, and flown
    names = {n for _, n in checks}
    assert "identify" in wpmod.committed()
    for prefix in ("filter.prediction", "filter.sequence", "mpc.cold", "planner.cold", "loop.square_dt2.flight",
                   "loop.square_dt2.mpc", "loop.square_dt2.planner", "loop.identify.flight", "loop.identify.filter",
                   "loop.identify.mpc", "loop.identify.planner"):
        assert any(n.startswith(prefix) for n in names), prefix
    assert all(v == "PASS" and e <= b for v, e, b in checks.values())
    assert lines[-1].startswith(f"{len(checks)} of {len(checks)} checks passed")
    root = ET.parse(xml).getroot()
    assert root.tag == "testsuites"
    (suite,) = root.findall("testsuite")
    assert int(suite.get("tests")) == len(checks) == len(suite.findall("testcase"))
    assert suite.get("failures") == "0" and not suite.findall(".//failure")


@casadi_plugins     # the planner's reference: HPIPM through CasADi's plugin (not under ASan)
@pytest.mark.slow   # both missions flown, about 25 s each: not in the quick tier
def test_second_configuration_passes_in_float(gens, capsys):
    rc, lines, _ = run(["verify", "--gen", str(gens["second"] / "float")], capsys)
    assert rc == 0, "\n".join(lines)
    checks = checks_of(lines)
    assert {p for p, _ in checks} == {"float"}
    assert len(checks) >= 20 and all(v == "PASS" for v, _, _ in checks.values())
    # the bounds are float's, the errors not zero (a comparison that measured nothing would be 0)
    assert checks["float", "loop.square_dt2.filter.P"][1] > 0


def test_the_parent_of_double_and_float_is_both_builds(gens):
    found = verify.builds(gens["second"])
    assert [b.precision for b in found] == ["double", "float"]
    assert {b.cfg.model.payload_mass for b in found} == {0.8}


def test_the_flight_is_the_reference_simulations(gens, tmp_path):
    """verify's flight is closedloop.fly's (the loop `simulate` flies): with the same code, the same
    payload path and estimates to the bit, over 4 s of the square with its first replans."""
    from codegen.sim import closedloop
    cfg = verify.load_build(gens["default"] / "double").cfg
    wp = wpmod.builtin("square", 2.0)[:3]
    rec = closedloop.fly(cfg, 4.0, waypoints=wp, precision="double", gen_dir=tmp_path / "gen")
    f = verify.fly(verify.load_build(tmp_path / "gen"), wp, 4.0)
    assert len(f.t) == len(rec.t) == 400 and len(rec.plans) >= 4
    assert (f.payload == rec.payload).all() and (f.t == rec.t).all()
    assert (np.array([s[4] for s in f.steps]) == rec.x_est).all()
    assert (np.array([m[3] for m in f.mpc]) == rec.u).all()


# ---- it fails ------------------------------------------------------------------------------------

@pytest.fixture
def no_flights(monkeypatch):
    monkeypatch.setattr(verify, "MISSIONS", ())


@casadi_plugins
@pytest.mark.parametrize("header, array, pick, expect", [
    ("sp_kf_tables.h", "COEF", "largest", "filter.prediction.x"),
    ("sp_mpc_tables.h", "KF_0", "first", "mpc.cold.command"),
    ("sp_plan_tables.h", "A_0", "first", "planner.cold.payload"),
])
def test_a_table_changed_by_hand_fails(gens, tmp_path, capsys, no_flights, header, array, pick, expect):
    d = copy_build(gens["default"] / "double", tmp_path / "double")
    old, new = tamper(d / header, array, pick)
    xml = tmp_path / "verify.xml"
    rc, lines, _ = run(["verify", "--gen", str(d), "--junit", str(xml)], capsys)
    assert rc == 1, (old, new, lines)
    assert expect in failed(lines), (old, new, lines)
    assert "files" not in failed(lines)             # its first line still names the manifest's configuration
    assert "FAILED" in lines[-1] and expect in lines[-1]
    names = {tc.get("name") for tc in ET.parse(xml).getroot().iter("testcase") if tc.find("failure") is not None}
    assert expect in names


@casadi_plugins
@pytest.mark.slow   # the square flown, about 12 s
def test_an_entry_the_cold_solves_do_not_use_fails_in_flight(gens, tmp_path, capsys, monkeypatch):
    """The MPC gain entry of the largest magnitude, changed by 1 %, belongs to a constraint row no
    cold solve near hover activates: the cold checks pass, the square's steps find it."""
    monkeypatch.setattr(verify, "MISSIONS", (("square", 2.0),))
    d = copy_build(gens["default"] / "double", tmp_path / "double")
    tamper(d / "sp_mpc_tables.h", "KF_0", "largest")
    rc, lines, _ = run(["verify", "--gen", str(d)], capsys)
    assert rc == 1
    assert {"loop.square_dt2.mpc.command", "loop.square_dt2.mpc.trajectory"} <= failed(lines)
    assert not failed(lines) & {"files", "mpc.cold.command", "mpc.cold.trajectory"}


@casadi_plugins
def test_a_table_from_another_configuration_fails(gens, tmp_path, capsys, no_flights):
    d = copy_build(gens["default"] / "float", tmp_path / "float")
    shutil.copy(gens["second"] / "float" / "sp_mpc_tables.h", d / "sp_mpc_tables.h")
    rc, lines, _ = run(["verify", "--gen", str(d)], capsys)
    assert rc == 1
    assert {"files", "mpc.cold.command", "mpc.cold.trajectory"} <= failed(lines)
    (files,) = [ln for ln in lines if " files " in ln]
    other = json.loads((gens["second"] / "float" / "manifest.json").read_text())["config_hash"][:16]
    assert "sp_mpc_tables.h says " in files and f"configuration {other}" in files
    # the filter and planner, untouched, still pass
    assert not any(n.startswith(("filter", "planner")) for n in failed(lines))


def test_files_without_their_provenance_line_fail(gens, tmp_path):
    """The files check passes only having read a provenance line: headers stripped of theirs fail it."""
    d = copy_build(gens["default"] / "double", tmp_path / "double")
    build = verify.load_build(d)
    assert verify.check_files(build).passed
    for name in build.manifest["files"]:
        f = d / name
        f.write_text(verify.PROVENANCE.sub("", f.read_text()))
    c = verify.check_files(build)
    assert not c.passed and c.error == 1 and "no file names its provenance" in c.detail


def test_a_mission_not_installed_is_a_failure_not_a_skip(monkeypatch):
    monkeypatch.setattr(verify, "MISSIONS", (("square", 2.0), ("no_such_mission", None)))
    got = verify.missions()
    assert [(n, wp is None) for n, wp, _ in got] == [("square_dt2", False), ("no_such_mission", True)]
    assert "no_such_mission.csv" in got[1][2]


# ---- input errors -------------------------------------------------------------------------------

def _edit_manifest(d, edit):
    m = json.loads((d / "manifest.json").read_text())
    edit(m)
    (d / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("case, expect", [
    ("no manifest", "no manifest.json"),
    ("hash", "config_hash"),
    ("missing file", "sp_plan.c listed in manifest.json but missing"),
    ("not json", "not a readable JSON manifest"),
    ("no directory", "no such directory"),
])
def test_input_errors_are_one_line_and_status_2(gens, tmp_path, capsys, case, expect):
    d = copy_build(gens["default"] / "double", tmp_path / "g")
    if case == "no manifest":
        (d / "manifest.json").unlink()
    elif case == "hash":
        _edit_manifest(d, lambda m: m["config"]["model"].update(payload_mass=1.6))
    elif case == "missing file":
        (d / "sp_plan.c").unlink()
    elif case == "not json":
        (d / "manifest.json").write_text("{")
    else:
        d = tmp_path / "absent"
    rc, lines, err = run(["verify", "--gen", str(d)], capsys)
    assert rc == 2 and not lines
    assert len(err.strip().splitlines()) == 1 and err.startswith("error: ") and expect in err, err


# ---- the documented bounds ------------------------------------------------------------------------

def _sci(v: float) -> str:
    """1e-12, 1.5e-4: as docs/verification.md writes a bound."""
    m, e = f"{v:e}".split("e")
    return f"{m.rstrip('0').rstrip('.')}e{int(e)}"


def test_the_documented_bounds_are_the_codes():
    """docs/verification.md's table of bounds states verify.py's constants."""
    text = (config.CONFIG_DIR.parent.parent / "docs" / "verification.md").read_text()
    table = text[text.index("The bounds (in `codegen/workflows/verify.py`"):]
    rows = {}
    for ln in table.splitlines()[2:]:
        if not ln.startswith("|"):
            if rows:
                break
            continue
        cells = [c.strip() for c in ln.strip("|").split("|")]
        rows[cells[0]] = cells[1:3]
    assert rows.pop("check") == ["double", "float"]
    P, S, M, PL, W = (verify.PREDICTION_BOUND, verify.SEQUENCE_BOUND, verify.MPC_BOUND, verify.PLAN_BOUND,
                      verify.WEIGHT_BOUND)
    want = {
        "`files`": ["0", "0"],
        "`filter.prediction.x` / `.P`": [f"{_sci(P[p][0])} / {_sci(P[p][1])}" for p in ("double", "float")],
        "`filter.sequence.*`, `loop.*.filter.*`": [_sci(S[p]) for p in ("double", "float")],
        "`*.mpc.command` / `.trajectory`": [f"{_sci(M[p]['u'])} / {_sci(M[p]['traj'])}" for p in ("double", "float")],
        "`*.planner.payload` [m] / `.command`": [f"{_sci(PL[p]['payload'])} / {_sci(PL[p]['command'])}"
                                                 for p in ("double", "float")],
        "`*.planner.weights`": [_sci(W[p]) for p in ("double", "float")],
        "`*.planner.cost` (double only)": [_sci(PL["double"]["cost"]), ""],
        "`loop.*.flight` [m]": [f"{verify.FINAL_OFFSET_BOUND:g}"] * 2,
    }
    assert "cost" not in PL["float"]
    assert {k: v for k, v in rows.items() if not set(k) <= {"-"}} == want


def test_a_check_that_raises_is_a_failure_naming_it():
    """A flight that diverges (the plant raises at the model's singularity) or a reference that
    cannot be built is a failed check with the exception named, and the other checks still run."""
    def diverged(bar):
        raise RuntimeError("theta_l = 1.57 rad at t = 3.2 s: the model's singularity")
    (c,) = verify._run_group("loop.square_dt2", diverged, "double loop.square_dt2", 0, None)
    assert not c.passed and c.name == "loop.square_dt2"
    assert c.detail.startswith("RuntimeError: theta_l = 1.57 rad")
    (c,) = verify._run_group("loop.identify", "codegen/trajectories/identify.csv is not in this installation", "", 0,
                             None)
    assert not c.passed and "identify.csv" in c.detail
