"""Every command answers a bad input with one line (issue 23, item 4): malformed arguments and
files (binary, empty, truncated TOML, CSV and ULog, NaN, huge values), missions that cannot be
flown and outputs that cannot be written each end in exit status 2 and a single `error: ...` line
on stderr naming the input, with no traceback, no warning and nothing written; the inputs a
command can take end in exit status 0.  The commands run in this process (codegen.cli.main; an
argparse error is SystemExit(2)); SUBPROCESS runs a few as the real `python -m codegen`."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from codegen import cli
from codegen.generator import config
from codegen.workflows import campaign as cp
from codegen.workflows import identify as idf

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------ the malformed inputs

def _identify_csv(columns=idf.CSV_COLUMNS, edit=None) -> str:
    """A log of the model's own response (K 1, tau 0.15 s, delay 0.04 s) to steps on each channel,
    with 3 mrad / 0.05 N noise: what identify fits (4 s at 100 Hz)."""
    rng = np.random.default_rng(3)
    t = np.arange(400) * 0.01
    hover = config.load_default().hover_thrust
    cols = {"t": t}
    for ch, amp, base in (("theta", 0.05, 0.0), ("phi", 0.04, 0.0), ("F", 0.1 * hover, hover)):
        u = base + amp * np.sign(np.sin(2 * np.pi * t / rng.uniform(1.4, 2.2) + rng.uniform(0, 6)))
        y = idf.simulate(u - base, 0.01, 1.0, 0.15, 0.04, 0.0, 0.0) + base
        cols[f"{ch}_cmd"] = u
        cols[ch] = y + (0.05 if ch == "F" else 0.003) * rng.standard_normal(t.size)
    if edit is not None:
        edit(cols)
    rows = [",".join(f"{cols[c][k]:.9g}" for c in columns) for k in range(t.size)]
    return ",".join(columns) + "\n" + "\n".join(rows) + "\n"


def _ulog_bytes() -> bytes:
    """A well-formed ULog header and format messages, then no data (flightlog's writer)."""
    from codegen.sim.flightlog import ATTITUDE, ATTITUDE_SETPOINT, UlogWriter
    w = UlogWriter(start_us=1_000_000)
    w.format("vehicle_attitude_setpoint", ATTITUDE_SETPOINT)
    w.format("vehicle_attitude", ATTITUDE)
    a, b = w.subscribe("vehicle_attitude_setpoint"), w.subscribe("vehicle_attitude")
    for k in range(300):
        ts = 1_000_000 + 10_000 * k
        w.data(a, {"timestamp": ts, "q_d": [1.0, 0.0, 0.0, 0.0], "thrust_body": [0.0, 0.0, -0.5]})
        w.data(b, {"timestamp": ts, "timestamp_sample": ts, "q": [1.0, 0.0, 0.0, 0.0]})
    return bytes(w.buf)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("inputs")
    default_toml = config.DEFAULT_CONFIG.read_text()
    cut = default_toml.index("[estimator]")
    spec_toml = (Path(cp.__file__).resolve().parent.parent / "campaigns" / "default.toml").read_text()
    ulog = _ulog_bytes()
    texts = {
        "bin.dat": bytes([0x89]) + b"PNG\r\n\x1a\n" + bytes(range(256)) * 4,
        "empty.toml": b"",
        "trunc.toml": default_toml[: default_toml.index("Q = [") + 12].encode(),        # inside an array
        "cut.toml": default_toml[:cut].encode(),                                        # after [fcu]
        "nan.toml": default_toml.replace("payload_mass = 1.5", "payload_mass = nan").encode(),
        "huge.toml": default_toml.replace("payload_mass = 1.5", "payload_mass = 1e300").encode(),
        "types.toml": b"model = 3\n",
        "empty.csv": b"",
        "trunc.csv": b"t,x,y,z\n2,5,0",
        "nan.csv": b"t,x,y,z\n2,0,0,-2\n4,nan,0,-2\n",
        "huge.csv": b"t,x,y,z\n2,1e300,0,-2\n",
        "far.csv": b"t,x,y,z\n2,500,0,-2\n",
        "high.csv": b"t,x,y,z\n2,0,0,50\n",
        "long.csv": b"t,x,y,z\n2,0,0,-2\n1000,1,0,-2\n",
        "start.csv": b"t,x,y,z\n0,0,0,-2\n",          # one waypoint, where the payload hangs at the start
        "log.csv": _identify_csv().encode(),
        "log_trunc.csv": _identify_csv().encode()[:5000],
        "log_header.csv": _identify_csv().split("\n")[0].encode() + b"\n",
        "log_nan.csv": _identify_csv(edit=lambda c: c["phi"].__setitem__(200, np.nan)).encode(),
        "log_huge.csv": _identify_csv(edit=lambda c: c["F"].__setitem__(slice(100, None), 1e300)).encode(),
        "log_deg.csv": _identify_csv(edit=lambda c: c.update(theta_cmd=np.degrees(c["theta_cmd"]))).encode(),
        "log_noF.csv": _identify_csv(columns=("t", "theta_cmd", "phi_cmd", "theta", "phi")).encode(),
        "head.ulg": ulog[:16],
        "trunc.ulg": ulog[: len(ulog) // 3],
        "garbage.ulg": ulog[:16] + bytes(range(256)) * 8,
        "empty.spec.toml": b"",
        "trunc.spec.toml": spec_toml[: spec_toml.index("[plant]") + 3].encode(),
        "bad.spec.toml": spec_toml.replace("missions = 1000", "missions = nan").encode(),
        "many.spec.toml": spec_toml.replace("missions = 1000", "missions = 1000000000000").encode(),
    }
    texts["hugecfg.spec.toml"] = f'[campaign]\nmissions = 3\nplant = "rigid"\nconfig = "{d / "huge.toml"}"\n'.encode()
    paths = {}
    for name, blob in texts.items():
        paths[name] = d / name
        paths[name].write_bytes(blob)
    paths["adir"] = d / "adir"
    paths["adir"].mkdir()
    report = d / "report_bin"
    report.mkdir()
    (report / "missions.jsonl").write_bytes(texts["bin.dat"])
    paths["report_bin"] = report
    paths["nope"] = d / "nope"
    return paths


# ------------------------------------------------------------------ the cases

#: (id, argv, exit status, what the error line must name (None: no error line)).
#: In argv, {NAME} is an input of the fixture; {new} a path that does not exist, {file} an existing
#: file, {dir} an existing directory with a file 'double' in it, {ro} a directory nobody may write
#: (each in the case's own directory, which must be as it was afterwards).
CASES = [
    # no command, unknown ones, --version
    ("no-command", [], 2, "command"),
    ("unknown-command", ["fly"], 2, "fly"),
    ("version", ["--version"], 0, None),
    # generate
    ("generate: no --out", ["generate"], 2, "--out"),
    ("generate: binary --config", ["generate", "--config", "{bin.dat}", "--out", "{new}"], 2, "bin.dat"),
    ("generate: empty --config", ["generate", "--config", "{empty.toml}", "--out", "{new}"], 2, "empty.toml"),
    ("generate: truncated --config", ["generate", "--config", "{trunc.toml}", "--out", "{new}"], 2, "trunc.toml"),
    ("generate: --config cut after a section", ["generate", "--config", "{cut.toml}", "--out", "{new}"], 2,
     "no [estimator] section"),
    ("generate: missing --config", ["generate", "--config", "{nope}", "--out", "{new}"], 2, "nope"),
    ("generate: --config a directory", ["generate", "--config", "{adir}", "--out", "{new}"], 2, "adir"),
    ("generate: --config with NaN", ["generate", "--config", "{nan.toml}", "--out", "{new}"], 2,
     "model.payload_mass"),
    ("generate: --config with a huge mass", ["generate", "--config", "{huge.toml}", "--out", "{new}"], 2,
     "configuration huge"),
    ("generate: --config of wrong types", ["generate", "--config", "{types.toml}", "--out", "{new}"], 2, "model"),
    ("generate: --out an existing file", ["generate", "--out", "{file}"], 2, "--out"),
    ("generate: --out under a file", ["generate", "--out", "{file}/sub"], 2, "--out"),
    ("generate: --out read-only", ["generate", "--out", "{ro}/gen"], 2, "--out"),
    ("generate: --precision both, OUT/double a file", ["generate", "--out", "{dir}", "--precision", "both"], 2,
     "double"),
    ("generate: --payload-mass nan", ["generate", "--out", "{new}", "--payload-mass", "nan"], 2, "--payload-mass"),
    ("generate: --payload-mass inf", ["generate", "--out", "{new}", "--payload-mass", "inf"], 2, "--payload-mass"),
    ("generate: --payload-mass -1", ["generate", "--out", "{new}", "--payload-mass", "-1"], 2, "--payload-mass"),
    ("generate: --payload-mass 1e300", ["generate", "--out", "{new}", "--payload-mass", "1e300"], 2,
     "--payload-mass"),
    ("generate: --cable-length 1e-300", ["generate", "--out", "{new}", "--cable-length", "1e-300"], 2,
     "--cable-length"),
    ("generate: --cable-length text", ["generate", "--out", "{new}", "--cable-length", "two"], 2, "--cable-length"),
    ("generate: --precision half", ["generate", "--out", "{new}", "--precision", "half"], 2, "--precision"),
    # simulate: the mission
    ("simulate: binary --waypoints", ["simulate", "--waypoints", "{bin.dat}"], 2, "bin.dat"),
    ("simulate: empty --waypoints", ["simulate", "--waypoints", "{empty.csv}"], 2, "empty.csv"),
    ("simulate: truncated --waypoints", ["simulate", "--waypoints", "{trunc.csv}"], 2, "trunc.csv"),
    ("simulate: NaN waypoint", ["simulate", "--waypoints", "{nan.csv}"], 2, "nan.csv"),
    ("simulate: missing --waypoints", ["simulate", "--waypoints", "{nope}"], 2, "nope"),
    ("simulate: --waypoints a directory", ["simulate", "--waypoints", "{adir}"], 2, "adir"),
    ("simulate: huge waypoint", ["simulate", "--waypoints", "{huge.csv}", "--json", "{new}"], 2,
     "huge.csv: the open-loop planner found no plan"),
    ("simulate: unreachable waypoint (tilt)", ["simulate", "--waypoints", "{far.csv}", "--json", "{new}"], 2,
     "waypoint 1 of 1 (t = 2 s, at (500, 0, -2) m)"),
    ("simulate: unreachable waypoint (thrust)", ["simulate", "--waypoints", "{high.csv}"], 2, "thrust bound"),
    ("simulate: a mission too long to plan", ["simulate", "--waypoints", "{long.csv}"], 2, "t = 1000 s"),
    ("simulate: one waypoint at the start", ["simulate", "--waypoints", "{start.csv}", "--duration", "1"], 0, None),
    ("simulate: --trajectory unknown", ["simulate", "--trajectory", "circle"], 2, "--trajectory"),
    ("simulate: --dt not committed", ["simulate", "--trajectory", "square", "--dt", "7"], 2, "--dt"),
    ("simulate: --dt nan", ["simulate", "--trajectory", "square", "--dt", "nan"], 2, "--dt"),
    ("simulate: --dt with holdout", ["simulate", "--trajectory", "holdout", "--dt", "2"], 2, "--dt"),
    ("simulate: --trajectory and --waypoints", ["simulate", "--trajectory", "square", "--waypoints", "{far.csv}"], 2,
     "--waypoints"),
    ("simulate: binary --config", ["simulate", "--trajectory", "square", "--config", "{bin.dat}"], 2, "bin.dat"),
    ("simulate: --fault unknown", ["simulate", "--trajectory", "square", "--fault", "fire"], 2, "--fault"),
    ("simulate: unknown option", ["simulate", "--trajectory", "square", "--speed", "3"], 2, "--speed"),
    # simulate: numbers
    *[(f"simulate: --duration {v}", ["simulate", "--duration", v], 2, "--duration") for v in ("nan", "inf", "1e300", "-1")],
    *[(f"simulate: --jitter {a} {b}", ["simulate", "--jitter", a, b], 2, "--jitter")
      for a, b in (("0", "0.01"), ("1e-300", "1e-300"), ("0.01", "1e300"), ("nan", "0.01"), ("0.02", "0.01"))],
    *[(f"simulate: --latency {v}", ["simulate", "--trajectory", "square", "--latency", v], 2, "--latency")
      for v in ("-0.1", "1e300", "inf")],
    *[(f"simulate: --seed {v}", ["simulate", "--seed", v], 2, "--seed") for v in ("-1", str(2**70), "1.5")],
    *[(f"simulate: --wind {v}", ["simulate", "--trajectory", "square", "--wind", v], 2, "--wind")
      for v in ("nan,0,0", "1e300,0,0", "3,0", "east")],
    *[(f"simulate: --turbulence {v}", ["simulate", "--trajectory", "square", "--turbulence", v], 2, "--turbulence")
      for v in ("1e300", "stormy", "-1")],
    *[(f"simulate: --noise-scale {v}", ["simulate", "--trajectory", "square", "--noise-scale", v], 2, "--noise-scale")
      for v in ("1e300", "-1")],
    ("simulate: --plant-payload-mass 0", ["simulate", "--trajectory", "square", "--plant-payload-mass", "0"], 2,
     "--plant-payload-mass"),
    ("simulate: --cable-mass on the rigid plant", ["simulate", "--trajectory", "square", "--cable-mass", "1e300"], 2,
     "--cable-mass"),
    ("simulate: --cable-mass 1e300", ["simulate", "--trajectory", "square", "--plant", "mujoco", "--cable-mass", "1e300"],
     2, "--cable-mass"),
    ("simulate: --attitude-gain 1e300",
     ["simulate", "--trajectory", "square", "--plant", "mujoco", "--attitude-gain", "1e300"], 2, "--attitude-gain"),
    ("simulate: --attitude-tau 1e-300",
     ["simulate", "--trajectory", "square", "--plant", "mujoco", "--attitude-tau", "1e-300"], 2, "--attitude-tau"),
    ("simulate: --plant-payload-mass 1e300",
     ["simulate", "--trajectory", "square", "--plant-payload-mass", "1e300", "--json", "{new}"], 2,
     "--plant-payload-mass 1e+300"),
    # simulate: outputs
    ("simulate: --json a directory", ["simulate", "--json", "{dir}"], 2, "--json"),
    ("simulate: --json read-only", ["simulate", "--json", "{ro}/run.json"], 2, "--json"),
    ("simulate: --plot under a file", ["simulate", "--plot", "{file}/run.png"], 2, "--plot"),
    ("simulate: --gen-dir a file", ["simulate", "--gen-dir", "{file}"], 2, "--gen-dir"),
    ("simulate: --json and --plot one file", ["simulate", "--json", "{new}", "--plot", "{new}"], 2, "--plot"),
    # evaluate
    ("evaluate: --out a file", ["evaluate", "--out", "{file}"], 2, "--out"),
    ("evaluate: --jobs 0", ["evaluate", "--out", "{new}", "--jobs", "0"], 2, "--jobs"),
    ("evaluate: --jobs huge", ["evaluate", "--out", "{new}", "--jobs", str(10**9)], 2, "--jobs"),
    ("evaluate: truncated --config", ["evaluate", "--out", "{new}", "--config", "{trunc.toml}"], 2, "trunc.toml"),
    ("evaluate: --plant unknown", ["evaluate", "--out", "{new}", "--plant", "gazebo"], 2, "--plant"),
    ("evaluate: --payload-mass 1e300", ["evaluate", "--out", "{new}", "--payload-mass", "1e300"], 2,
     "--payload-mass 1e+300"),
    # bench
    ("bench: no component", ["bench"], 2, "component"),
    ("bench: unknown component", ["bench", "gpu"], 2, "gpu"),
    ("bench: --json under a file", ["bench", "mpc", "--json", "{file}/b.json"], 2, "--json"),
    ("bench: --reps 0", ["bench", "mpc", "--reps", "0"], 2, "--reps"),
    ("bench: --reps huge", ["bench", "mpc", "--reps", str(10**9)], 2, "--reps"),
    ("bench: --duration nan", ["bench", "soak", "--duration", "nan"], 2, "--duration"),
    ("bench: --duration huge", ["bench", "soak", "--duration", "1e300"], 2, "--duration"),
    ("bench: --reps for soak", ["bench", "soak", "--reps", "3"], 2, "--reps"),
    ("bench: binary --config", ["bench", "mpc", "--config", "{bin.dat}"], 2, "bin.dat"),
    ("bench: --opt the compiler refuses", ["bench", "mpc", "--opt=-Obogus"], 2, "--opt"),
    ("bench: --opt empty", ["bench", "planner", "--opt="], 2, "--opt"),
    # identify
    ("identify: no --log", ["identify"], 2, "--log"),
    ("identify: binary --log", ["identify", "--log", "{bin.dat}"], 2, "bin.dat"),
    ("identify: empty --log", ["identify", "--log", "{empty.csv}"], 2, "empty.csv"),
    ("identify: truncated CSV", ["identify", "--log", "{log_trunc.csv}"], 2, "log_trunc.csv"),
    ("identify: CSV header only", ["identify", "--log", "{log_header.csv}"], 2, "log_header.csv"),
    ("identify: NaN in the CSV", ["identify", "--log", "{log_nan.csv}"], 2, "column phi"),
    ("identify: huge thrust in the CSV", ["identify", "--log", "{log_huge.csv}"], 2, "column F"),
    ("identify: degrees in the CSV", ["identify", "--log", "{log_deg.csv}"], 2, "column theta_cmd"),
    ("identify: CSV without F, all channels", ["identify", "--log", "{log_noF.csv}"], 2, "F_cmd, F"),
    ("identify: CSV without F, --channels theta,phi",
     ["identify", "--log", "{log_noF.csv}", "--channels", "theta,phi"], 0, None),
    ("identify: ULog header only", ["identify", "--log", "{head.ulg}"], 2, "head.ulg"),
    ("identify: truncated ULog", ["identify", "--log", "{trunc.ulg}"], 2, "trunc.ulg"),
    ("identify: garbled ULog", ["identify", "--log", "{garbage.ulg}"], 2, "garbage.ulg"),
    ("identify: missing --log", ["identify", "--log", "{nope}"], 2, "nope"),
    ("identify: --log a directory", ["identify", "--log", "{adir}"], 2, "adir"),
    ("identify: --channels unknown", ["identify", "--log", "{log.csv}", "--channels", "theta,yaw"], 2, "--channels"),
    ("identify: binary --config", ["identify", "--log", "{log.csv}", "--config", "{bin.dat}"], 2, "bin.dat"),
    ("identify: --out a directory", ["identify", "--log", "{log.csv}", "--out", "{dir}"], 2, "--out"),
    ("identify: --out read-only", ["identify", "--log", "{log.csv}", "--out", "{ro}/fcu.toml"], 2, "--out"),
    ("identify: --out the log", ["identify", "--log", "{log.csv}", "--out", "{log.csv}"], 2, "--out"),
    ("identify: --json under a file", ["identify", "--log", "{log.csv}", "--json", "{file}/f.json"], 2, "--json"),
    ("identify: --plot a directory", ["identify", "--log", "{log.csv}", "--plot", "{dir}"], 2, "--plot"),
    ("identify: --fcu-only without --out", ["identify", "--log", "{log.csv}", "--fcu-only"], 2, "--fcu-only"),
    # campaign
    ("campaign: no --spec", ["campaign", "--out", "{new}"], 2, "--spec"),
    ("campaign: binary --spec", ["campaign", "--spec", "{bin.dat}", "--out", "{new}"], 2, "bin.dat"),
    ("campaign: empty --spec", ["campaign", "--spec", "{empty.spec.toml}", "--out", "{new}"], 2, "empty.spec.toml"),
    ("campaign: truncated --spec", ["campaign", "--spec", "{trunc.spec.toml}", "--out", "{new}"], 2,
     "trunc.spec.toml"),
    ("campaign: NaN in --spec", ["campaign", "--spec", "{bad.spec.toml}", "--out", "{new}"], 2, "campaign.missions"),
    ("campaign: --spec with too many missions", ["campaign", "--spec", "{many.spec.toml}", "--out", "{new}"], 2,
     "campaign.missions"),
    ("campaign: missing --spec", ["campaign", "--spec", "{nope}", "--out", "{new}"], 2, "nope"),
    ("campaign: a configuration the generator cannot derive",
     ["campaign", "--spec", "{hugecfg.spec.toml}", "--out", "{new}"], 2, "campaign.config huge"),
    ("campaign: --out a file", ["campaign", "--spec", "{trunc.spec.toml}", "--out", "{file}"], 2, "--out"),
    ("campaign: --missions 0", ["campaign", "--spec", "{trunc.spec.toml}", "--out", "{new}", "--missions", "0"], 2,
     "--missions"),
    ("campaign: --missions huge",
     ["campaign", "--spec", "{trunc.spec.toml}", "--out", "{new}", "--missions", str(10**12)], 2, "--missions"),
    ("campaign: --jobs huge", ["campaign", "--spec", "{trunc.spec.toml}", "--out", "{new}", "--jobs", str(10**9)], 2,
     "--jobs"),
    ("campaign: --report without a campaign", ["campaign", "--report", "{dir}"], 2, "--report"),
    ("campaign: --report of a binary record", ["campaign", "--report", "{report_bin}"], 2, "missions.jsonl"),
    # px4-build
    ("px4-build: --json under a file", ["px4-build", "--json", "{file}/r.json"], 2, "--json"),
    ("px4-build: --out a file", ["px4-build", "--out", "{file}"], 2, "--out"),
    ("px4-build: --gen without code", ["px4-build", "--gen", "{dir}", "--platform", "sitl"], 2, "--gen"),
    ("px4-build: --gen missing", ["px4-build", "--gen", "{nope}"], 2, "--gen"),
    ("px4-build: --extra missing", ["px4-build", "--extra", "{nope}"], 2, "--extra"),
    ("px4-build: --extra not a source", ["px4-build", "--extra", "{bin.dat}"], 2, "--extra"),
    ("px4-build: --gen with --config", ["px4-build", "--gen", "{dir}", "--config", "{bin.dat}"], 2, "--config"),
    # mutate
    ("mutate: no --out", ["mutate"], 2, "--out"),
    ("mutate: --out a file", ["mutate", "--out", "{file}"], 2, "--out"),
    # verify
    ("verify: no --gen", ["verify"], 2, "--gen"),
    ("verify: --gen missing", ["verify", "--gen", "{nope}"], 2, "nope"),
    ("verify: --gen not generated code", ["verify", "--gen", "{dir}"], 2, "manifest.json"),
    ("verify: --gen a file", ["verify", "--gen", "{bin.dat}"], 2, "not a directory"),
    ("verify: --junit a directory", ["verify", "--gen", "{dir}", "--junit", "{dir}"], 2, "--junit"),
]


def _readonly_dir(tmp: Path) -> Path | None:
    """A directory this process cannot write into: a fresh one made read-only; for a user whom
    permissions do not stop (root), /proc/1 on Linux; None where there is none."""
    ro = tmp / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if not os.access(ro, os.W_OK):
        return ro
    proc = Path("/proc/1")
    return proc if proc.is_dir() and not os.access(proc, os.W_OK) else None


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.is_dir(), p.stat().st_size if p.is_file() else 0, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*"))}


def _argv(template, inputs, paths) -> list[str]:
    names = {**{k: str(v) for k, v in inputs.items()}, **{k: str(v) for k, v in paths.items()}}
    return [re.sub(r"\{([^}]+)\}", lambda m: names[m.group(1)], a) for a in template]


def run_cli(argv) -> tuple[int, list]:
    """(exit status, warnings shown) of codegen.cli.main(argv)."""
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")
        warnings.simplefilter("ignore", DeprecationWarning)          # hidden outside __main__
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        try:
            rc = cli.main(argv)
        except SystemExit as exc:           # argparse: --version, --help and argument errors
            rc = exc.code
    return rc, [f"{w.category.__name__}: {w.message}" for w in shown]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_error_line(case, inputs, tmp_path, capsys):
    name, template, want_rc, named = case
    ro = _readonly_dir(tmp_path)
    if "{ro}" in " ".join(template) and ro is None:
        pytest.skip("no directory this user cannot write to")
    (tmp_path / "file").write_text("an existing file\n")
    (tmp_path / "dir").mkdir()
    (tmp_path / "dir" / "double").write_text("not a directory\n")
    paths = {"new": tmp_path / "new", "file": tmp_path / "file", "dir": tmp_path / "dir", "ro": ro or tmp_path}
    before = _tree(tmp_path)
    rc, shown = run_cli(_argv(template, inputs, paths))
    out, err = capsys.readouterr()
    assert "Traceback" not in err and not shown, (err, shown)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if want_rc != 0:
        assert rc == want_rc, (rc, err)
        assert len(lines) == 1 and lines[0].startswith("error: "), err
        assert named in lines[0], lines[0]
        assert "usage:" not in lines[0] or lines[0].endswith("--help)"), lines[0]
        assert _tree(tmp_path) == before, "written: " + ", ".join(sorted(set(_tree(tmp_path)) - set(before)))
    else:
        assert rc == 0, (rc, err)
        assert not any(ln.startswith("error") for ln in lines), err


def test_a_byte_order_mark_is_no_error(tmp_path):
    """A CSV saved with a UTF-8 byte-order mark (spreadsheets) reads as without it."""
    from codegen.sim import waypoints as wpmod
    plain, marked = tmp_path / "a.csv", tmp_path / "b.csv"
    plain.write_text("t,x,y,z\n2,1,0,-2\n")
    marked.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    assert (wpmod.load_csv(marked) == wpmod.load_csv(plain)).all()
    log, mlog = tmp_path / "l.csv", tmp_path / "m.csv"
    log.write_text(_identify_csv())
    mlog.write_bytes(b"\xef\xbb\xbf" + log.read_bytes())
    a, b = idf.read_csv(log), idf.read_csv(mlog)
    assert (a.cmd == b.cmd).all() and (a.meas == b.meas).all()


def test_cases_cover_every_command():
    commands = {c[1][0] for c in CASES if c[1] and not c[1][0].startswith("-")}
    assert set(cli.OUTPUTS) <= commands


#: the real command (python -m codegen) on a few of CASES: its exit status and stderr
SUBPROCESS = ["generate: binary --config", "simulate: unknown option", "simulate: unreachable waypoint (tilt)"]


@pytest.mark.parametrize("name", SUBPROCESS)
def test_the_command_itself_answers_in_one_line(name, inputs, tmp_path):
    _, template, want_rc, named = next(c for c in CASES if c[0] == name)
    paths = {"new": tmp_path / "new", "file": tmp_path, "dir": tmp_path, "ro": tmp_path}
    res = subprocess.run([sys.executable, "-m", "codegen", *_argv(template, inputs, paths)], capture_output=True,
                         text=True, cwd=ROOT, timeout=300)
    assert res.returncode == want_rc
    assert res.stderr.count("\n") == 1 and res.stderr.startswith("error: ") and named in res.stderr, res.stderr
    assert not (tmp_path / "new").exists()


def test_version_is_the_package_version(capsys):
    """--version prints the installed distribution's version, which is pyproject.toml's and the one
    the generated files' stamp names (codegen.__version__)."""
    import tomllib
    from importlib import metadata

    import codegen
    rc, _ = run_cli(["--version"])
    out = capsys.readouterr().out.strip()
    want = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert rc == 0 and out == f"python -m codegen {want}"
    assert metadata.version(codegen.DIST) == want == codegen.__version__ == codegen.package_version()
