"""The documentation cannot go stale: README.md, docs/ and the firmware READMEs against what the
repository measures and runs.

- **Figures** (FIGURES): each figure a document states is named with the committed file it comes
  from (a file a command writes: the evaluation's results.json and report.md, the campaign's
  summary.json, a flight's JSON in docs/flights/, the generator's manifest.json, a benchmark's JSON)
  and the key in it, and is read from there, formatted as the document writes it, and looked for
  in its sentence.  SOURCES names the command that writes each source file; the commands test runs
  it (reduced).  Every number in the README's prose must be one of its registered figures or a
  name (NOT_FIGURES: a version, a paper's year), so that a new sentence with a figure fails here
  until its figure is registered.
- **Commands**: every command quoted in README.md, docs/*.md and the firmware READMEs (```sh
  blocks; inline `python -m codegen ...`, `cmake ...`, ...) parses through the command line's own
  parser (every alternative of a synopsis) and runs in a scratch workspace (cwd: a copy of the
  repository's layout, outputs there) at a reduced size: flights --duration 2, campaigns
  --missions 1, soak and real-time benchmarks a few seconds, a tiny evaluation (one flight per plant
  standing in for every run, the disturbance section's hover 1 s); what cannot run here (PX4, the
  network, hours) is named with its reason and checked as far as it can be (the Debian packages
  installed, the extras declared, the options it uses listed by the program's --help).
- **Paths and history**: no document points outside the repository (an absolute path, ../shared)
  or names how the work was done (issue numbers, "this session", a wave, a brief).

The commands' runs are the slow part (marked slow, plain pass only: the sanitized pass instruments
nothing here); the rest takes seconds.
"""
from __future__ import annotations

import contextlib
import functools
import io
import json
import math
import os
import re
import shlex
import shutil
import stat
import subprocess
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = "README.md"


def doc_files(notes: bool = True) -> list[str]:
    """The documents, as paths from the repository root.  docs/notes/ holds the studies' records:
    their commands are the study tools' (codegen/references/, codegen/sim/offsetfree.py), so they
    are checked for paths and history, not run."""
    files = [ROOT / README, *sorted((ROOT / "docs").glob("*.md")),
             *(sorted((ROOT / "docs" / "notes").glob("*.md")) if notes else ()),
             *sorted((ROOT / "firmware_module").rglob("README.md")),
             *sorted((ROOT / "host_tests").rglob("README.md"))]   # the stand-in of PX4, the Cortex-M harness
    return [str(f.relative_to(ROOT)) for f in files]


def command_docs() -> list[str]:
    return doc_files(notes=False)


def read(doc: str) -> str:
    return (ROOT / doc).read_text()


# ---------------------------------------------------------------------------------------------
# Markdown: prose (code, link targets and comments blanked, offsets kept), tables, code
# ---------------------------------------------------------------------------------------------

FENCE = re.compile(r"^[ \t]*(```|~~~)([^\n]*)\n(.*?)^[ \t]*\1[ \t]*$", re.S | re.M)
INLINE = re.compile(r"`[^`]+`")


def _blank(text: str, spans) -> str:
    chars = list(text)
    for a, b in spans:
        for i in range(a, b):
            if chars[i] != "\n":
                chars[i] = " "
    return "".join(chars)


def prose(text: str) -> str:
    """The text with fenced blocks, inline code, link targets and HTML comments blanked (offsets kept)."""
    text = _blank(text, [m.span() for m in FENCE.finditer(text)])
    text = _blank(text, [m.span() for m in re.finditer(r"<!--.*?-->", text, re.S)])
    text = _blank(text, [m.span() for m in INLINE.finditer(text)])
    return _blank(text, [m.span(1) for m in re.finditer(r"\]\(([^)]*)\)", text)])


def md_table(text: str, heading: str) -> list[list[str]]:
    """The rows (cells stripped) of the first table after the first line matching `heading` (a
    regex), its header first, the |---| line left out."""
    m = re.search(heading, text, re.M)
    assert m, f"no line matching {heading!r}"
    rows, started = [], False
    for line in text[m.end():].splitlines():
        s = line.strip()
        if s.startswith("|"):
            started = True
            cells = [c.strip() for c in s.strip("|").split("|")]
            if not all(re.fullmatch(r":?-+:?", c) for c in cells):
                rows.append(cells)
        elif started:
            break
    assert rows, f"no table after {heading!r}"
    return rows


# ---------------------------------------------------------------------------------------------
# Sources: committed files a command writes, and the keys in them
# ---------------------------------------------------------------------------------------------

#: every source file of a figure and the command (quoted in the docs, so run by the commands
#: test) that writes it
SOURCES = {
    "docs/evaluation/results.json": "python -m codegen evaluate --out docs/evaluation --plant both --jobs 1",
    "docs/evaluation/report.md": "python -m codegen evaluate --out docs/evaluation --plant both --jobs 1",
    "docs/campaign/summary.json": "python -m codegen campaign --spec codegen/campaigns/default.toml --out docs/campaign",
    "docs/performance/bench_mpc.json": "python -m codegen bench mpc --json docs/performance/bench_mpc.json",
    "docs/performance/bench_planner.json": "python -m codegen bench planner --json docs/performance/bench_planner.json",
    "docs/performance/bench_target.json": "python -m codegen bench target --json docs/performance/bench_target.json",
    "docs/reliability/soak.json": "python -m codegen bench soak --json docs/reliability/soak.json",
    "docs/identify/study.json": "python -m codegen identify --study 60 --jobs 2 --out docs/identify/study.json",
    "docs/guard/match/summary.json": "python -m codegen campaign --spec codegen/campaigns/guard_match.toml --out docs/guard/match",
    "docs/guard/mass_plus20/summary.json": "python -m codegen campaign --spec codegen/campaigns/guard_mass_plus20.toml --out docs/guard/mass_plus20",
    "docs/guard/mass_minus20/summary.json": "python -m codegen campaign --spec codegen/campaigns/guard_mass_minus20.toml --out docs/guard/mass_minus20",
    "docs/guard/length_plus10/summary.json": "python -m codegen campaign --spec codegen/campaigns/guard_length_plus10.toml --out docs/guard/length_plus10",
    "docs/guard/length_minus10/summary.json": "python -m codegen campaign --spec codegen/campaigns/guard_length_minus10.toml --out docs/guard/length_minus10",
    "docs/campaign_identify/summary.json": "python -m codegen campaign --spec codegen/campaigns/identify.toml --out docs/campaign_identify",
    "generated/double/manifest.json": "python -m codegen generate --out generated --precision both",
    "generated/float/manifest.json": "python -m codegen generate --out generated --precision both",
}
FLIGHTS = ROOT / "docs" / "flights"


def flight_sources() -> dict[str, str]:
    """docs/flights/NAME.json: the flights the docs quote, each written by the `simulate ... --json
    docs/flights/NAME.json` command quoted beside its figures."""
    out = {}
    for doc in command_docs():
        for c in extract_commands(doc):
            for part in c.parts():
                m = re.search(r"--json (docs/flights/[\w.-]+\.json)", part)
                if m and part.startswith("python -m codegen simulate"):
                    out[m.group(1)] = part
    return out


@dataclass(frozen=True)
class Cell:
    """A cell of a Markdown table in a committed report: the first table after `heading`, the row
    whose first cell is `row` (or the row index, header = 0), the column whose header is `col` (or
    its index); `pick` a regex whose group 1 is the figure within the cell."""
    heading: str
    row: str | int
    col: str | int
    pick: str = r"([-+]?\d[\d.,eE+-]*)"


@dataclass(frozen=True)
class Const:
    """A value of the code: `expr` evaluated with `module` imported as m."""
    module: str
    expr: str


_cache: dict = {}


def source_data(path: str):
    if path not in _cache:
        p = ROOT / path
        _cache[path] = json.loads(p.read_text()) if path.endswith(".json") else p.read_text()
    return _cache[path]


def lookup(source: str, key):
    """The value `key` names in `source`."""
    if isinstance(key, Const):
        import importlib
        return eval(key.expr, {"m": importlib.import_module(key.module), "math": math})
    data = source_data(source) if source else None
    if callable(key):
        return key(data)
    if isinstance(key, Cell):
        rows = md_table(data, key.heading)
        row = rows[key.row] if isinstance(key.row, int) else next((r for r in rows if r[0] == key.row), None)
        assert row is not None, f"{source}: no row {key.row!r} in the table after {key.heading!r}"
        col = key.col if isinstance(key.col, int) else rows[0].index(key.col)
        m = re.search(key.pick, row[col])
        assert m, f"{source}: cell {row[col]!r} has no {key.pick!r}"
        return float(m.group(1).replace(",", ""))
    for k in key:
        data = data[k]
    return data


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Figure:
    """A figure a document states: `text` is its sentence as the document writes it (whitespace
    matches any run of whitespace: lines wrap), with {} where the figure stands; the figure is
    `fmt` (a format string or a function) of the value `key` names in `source`."""
    text: str
    source: str
    key: Any
    fmt: Any = "{}"
    doc: str = README
    after: str | None = None     # a regex: the figure is in the first table after its match

    def region(self, text: str) -> tuple[int, int]:
        if self.after is None:
            return 0, len(text)
        m = re.search(self.after, text, re.M)
        if m is None:
            return 0, 0
        end = m.end()
        for line in text[m.end():].splitlines(keepends=True):
            if end > m.end() and not line.lstrip().startswith("|"):
                break
            end += len(line)
        return m.start(), end

    def value(self):
        return lookup(self.source, self.key)

    def rendered(self) -> str:
        v = self.value()
        return self.fmt(v) if callable(self.fmt) else self.fmt.format(v)

    def regex(self, value_re: str | None = None) -> re.Pattern:
        head, sep, tail = self.text.partition("{}")
        assert sep, f"{self.text!r}: no {{}}"

        def ws(s):       # words as written, any whitespace between them, {#} any other number
            return r"\s+".join(NUM.join(re.escape(p) for p in w.split("{#}")) for w in s.split(" "))
        return re.compile(ws(head) + "(" + (value_re or re.escape(self.rendered())) + ")" + ws(tail))


#: a number as the docs write one (a sign, thousands separators, a decimal point, an exponent)
NUM = r"[-+]?\d[\d,]*(?:\.\d+)?(?:e-?\d+)?"


def cm(v):
    return f"{100 * v:.1f}"


def cm2(v):
    return f"{100 * v:.2f}"


def sci1(v):
    """2e-4, as the docs write one significant digit."""
    m, e = f"{v:.0e}".split("e")
    return f"{m}e{int(e)}"


def pct_signed(v):
    return f"{v:+.2f}"


def mega1(v):
    return f"{v / 1e6:.1f}"


def mega2(v):
    return f"{v / 1e6:.2f}"


def kb(v):
    return f"{v / 1024:.1f}"


def thousands(v):
    return f"{int(v):,}"


TGT = "docs/performance/bench_target.json"
MPCB = "docs/performance/bench_mpc.json"
PLN = "docs/performance/bench_planner.json"
RES = "docs/evaluation/results.json"
REPORT = "docs/evaluation/report.md"
MAN = "generated/double/manifest.json"
MANF = "generated/float/manifest.json"
CAMP = "docs/campaign/summary.json"


def run(key):
    return ("runs", key)


def _float_vs_double(results, what):
    """The largest difference between a float run and the double run of the same case, over every
    case of both plants: Delta_RMSE [pp] or the swing estimate's RMSE [rad]."""
    runs, worst = results["runs"], 0.0
    for k, d in runs.items():
        if "float:" in k:
            continue
        f = runs[k.replace("mujoco:", "mujoco:float:") if k.startswith("mujoco:") else "float:" + k]
        if what == "delta":
            worst = max(worst, abs(f["delta_rmse_pct"] - d["delta_rmse_pct"]))
        else:
            worst = max(worst, *(abs(f["est_rmse"][a] - d["est_rmse"][a]) for a in ("theta_l", "phi_l")))
    return worst


def _shipped_t_plan(_):
    from codegen.generator import config as cfgmod
    values = {cfgmod.load(p).planner.t_plan for p in sorted((ROOT / "codegen" / "configs").glob("*.toml"))}
    assert len(values) == 1, f"the shipped configurations' t_plan differ: {values}"
    return values.pop()


def _readme_figures() -> dict[str, Figure]:
    """The README's headline table: every figure of its prose."""
    F = {}
    row = r"^\| what \| measured \| from \|"     # the headline table
    # filter + MPC on the Cortex-M7 (bench target)
    F["filter + MPC median"] = Figure("| filter + MPC, per control step | {} instructions in a mission's median step", TGT,
                                      lambda t: t["kf_instructions"] + t["mpc_instructions_median"], thousands, after=row)
    F["f_cpu"] = Figure("on a Cortex-M7 at {} MHz in float:", TGT, ("f_cpu_hz",), lambda v: f"{v / 1e6:g}", after=row)
    F["filter + MPC share"] = Figure("in float: {} % of the", TGT, ("cpu_share_loop_median",), lambda v: f"{100 * v:.1f}",
                                     after=row)
    F["control period"] = Figure("% of the {} ms period,", MAN, ("config", "mpc", "rate"), lambda v: f"{1000 / v:g}", after=row)
    F["filter + MPC share, cap"] = Figure("at most {} % at the MPC's work cap", TGT, ("cpu_share_loop_cap_max",),
                                          lambda v: f"{100 * v:.1f}", after=row)
    # the MPC and the planner on the host (bench mpc, bench planner) and the planner on the M7
    F["MPC vs DAQP, median"] = Figure("median solve {}x the time of DAQP's C library", MPCB, ("ratio_median_vs_daqp_blocks",),
                                      "{:.2f}", after=row)
    F["MPC vs DAQP, worst"] = Figure("({}x in the worst instance)", MPCB, ("ratio_max_vs_daqp_blocks",), "{:.2f}", after=row)
    F["planner worst solve"] = Figure("worst mission solve {} M instructions", TGT, ("planner_instructions_max",), mega2,
                                      after=row)
    F["planner worst solve [ms]"] = Figure("M instructions, {} ms on the M7", TGT, ("planner_ms_at_f_cpu",), "{:.0f}", after=row)
    F["t_plan"] = Figure("within its {} s lead;", TGT, ("t_plan_s",), "{:g}", after=row)
    F["t_plan, shipped"] = Figure("within its {} s lead;", "", _shipped_t_plan, "{:g}", after=row)
    F["planner vs HPIPM"] = Figure("on the host {}x the time of CasADi's HPIPM", PLN, ("ratio_median_vs_casadi_hpipm_blocks",),
                                   "{:.3f}", after=row)
    # tracking against the paper (the evaluation) and over MAVLink
    F["square spacing"] = Figure("| tracking, square at dt = {} s |", REPORT, Cell(r"^## Table I:", 2, "dt [s]"), "{:g}", after=row)
    e, m = run("square/2/estimated"), run("mujoco:square/2/estimated")
    F["square, rigid"] = Figure("Delta_RMSE {} % (rigid plant)", RES, e + ("delta_rmse_pct",), pct_signed, after=row)
    F["square, MuJoCo"] = Figure("(rigid plant) / {} % (MuJoCo)", RES, m + ("delta_rmse_pct",), pct_signed, after=row)
    F["square, paper"] = Figure("against the paper's {} % in Gazebo", REPORT, Cell(r"^## Table I:", 2, "Delta [%]", r"\(([\d.]+)\)"),
                                "{:.2f}", after=row)
    F["square swing theta_l"] = Figure("swing estimation RMSE {}, {#} rad against", RES, e + ("est_rmse", "theta_l"), "{:.3f}",
                                       after=row)
    F["square swing phi_l"] = Figure("swing estimation RMSE {#}, {} rad against", RES, e + ("est_rmse", "phi_l"), "{:.3f}", after=row)
    for j, col in enumerate(("theta_l [rad]", "phi_l [rad]")):
        cells = ["{#}"] * 2
        cells[j] = "{}"
        F[f"square swing, paper {col}"] = Figure(f"rad against the paper's {cells[0]}, {cells[1]} |", REPORT,
                                                 Cell(r"^## Table II:", 2, col, r"\(([\d.]+)\)"), "{:.3f}", after=row)
    F["square over MAVLink"] = Figure("the same square on MuJoCo: Delta_RMSE {} % against", "docs/flights/square_mavlink.json",
                                      ("delta_rmse_pct",), "{:.2f}", after=row)
    F["square, Python loop, MuJoCo"] = Figure("against {} % in the Python loop", RES, m + ("delta_rmse_pct",), "{:.2f}", after=row)
    # the campaign and the soak
    F["campaign missions"] = Figure("| {} seeded missions on MuJoCo", CAMP, ("missions_recorded",), thousands, after=row)
    for j, q in enumerate(("p50", "p90", "max")):
        cells = ["{#}"] * 3
        cells[j] = "{}"
        F[f"campaign final offset {q}"] = Figure("final offset p50 / p90 / max " + " / ".join(cells) + " m", CAMP,
                                                 ("metrics", "final_offset_m", q), "{:.3f}", after=row)
    SOAK = "docs/reliability/soak.json"
    F["soak (headline): hour"] = Figure("| {} hour of flight", SOAK, ("duration_s",), lambda v: {3600.0: "one"}.get(v, f"{v / 3600:g}"),
                             after=row)
    F["soak (headline): steps"] = Figure("hour of flight ({} control steps)", SOAK, ("steps",), thousands, after=row)
    F["soak (headline): statuses"] = Figure("no NaN, {} filter and MPC status OK", SOAK,
                                 lambda d: "every" if (d["finite"] and set(d["kf_status_counts"]) == {"0"}
                                                      and set(d["mpc_status_counts"]) == {"0"}) else "not every", "{}",
                                 after=row)
    # the firmware's footprint
    F["module flash"] = Figure("flight controller: {} B of flash", TGT, ("flash_bytes",), thousands, after=row)
    F["module RAM"] = Figure("B of flash and {} B of RAM", TGT, ("ram_bytes",), thousands, after=row)
    F["module budget"] = Figure("(budget: {} B each)", TGT, ("module_budget", "budget_bytes"), thousands, after=row)
    F["paper's design states"] = Figure("the paper's {}-state design as context", MAN, ("dimensions", "nx"))
    return F


def _moved_from_readme() -> dict[str, Figure]:
    """docs/components.md's summary of what is generated and what the estimator assumes, and
    docs/performance.md's paragraph on where the planner runs."""
    F, C, PF = {}, "docs/components.md", "docs/performance.md"
    # what is generated: dimensions and horizons (the generator's manifest)
    F["model states"] = Figure("the model's {} states and, by default,", MAN, ("dimensions", "nx"), doc=C)
    F["disturbance components"] = Figure("a {}-component force disturbance", MAN,
                                         lambda m: len(m["kf_prediction"]["state_names"]) - m["dimensions"]["nx"], doc=C)
    F["filter states"] = Figure("force disturbance ({})", MAN, lambda m: len(m["kf_prediction"]["state_names"]), doc=C)
    F["MPC horizon"] = Figure("`sp_mpc_`), N = {} at", MAN, ("dimensions", "mpc_horizon"), doc=C)
    F["MPC sampling time"] = Figure("N = 50 at {} s,", MAN, ("config", "mpc", "sampling_time"), "{:g}", doc=C)
    F["planner horizon"] = Figure("`sp_plan_`), N = {}, Gaussian", MAN, ("dimensions", "planner_horizon"), doc=C)
    # what the estimator assumes
    F["disturbance_q"] = Figure("(a random walk of density `disturbance_q`, {} N^2/s)", MAN,
                                ("config", "estimator", "disturbance_q"), "{:g}", doc=C)
    F["filter states (estimator)"] = Figure("The filter estimates it ({} states:", MAN,
                                            lambda m: len(m["kf_prediction"]["state_names"]), doc=C)
    F["model states (estimator)"] = Figure("states: the model's {}, then d_x", MAN, ("dimensions", "nx"), doc=C)
    hover = "docs/flights/holdout_hover_wind.json"
    cable = "docs/flights/holdout_hover_cable.json"
    F["held-out hover in wind"] = Figure("the payload is {} cm from its waypoint in a", hover, ("final_offset_m",), cm, doc=C)
    F["held-out wind"] = Figure("from its waypoint in a {} m/s wind and", hover, ("conditions", "wind_mps", 0), "{:g}", doc=C)
    F["held-out hover with cable"] = Figure("wind and {} cm with a", cable, ("final_offset_m",), cm, doc=C)
    F["held-out cable mass"] = Figure("cm with a {} kg cable;", cable, ("conditions", "cable_mass_kg"), "{:g}", doc=C)
    dist = r"^## Disturbance estimation"
    F["square wind speed"] = Figure("the square flown in a {} m/s wind", REPORT,
                                    lambda t: float(re.search(r"steady wind ([\d.]+) m/s", t).group(1)), "{:g}", doc=C)
    F["square wind, rigid, estimated"] = Figure("ends {} cm off on the rigid plant", REPORT,
                                                Cell(dist, "rigid", "final offset, estimated [cm]"), "{:.1f}", doc=C)
    F["square wind, MuJoCo, estimated"] = Figure("rigid plant and {} cm on MuJoCo", REPORT,
                                                 Cell(dist, "mujoco", "final offset, estimated [cm]"), "{:.1f}", doc=C)
    F["paper's estimator states"] = Figure("where the paper's {}-state estimator", MAN, ("dimensions", "nx"), doc=C)
    F["square wind, rigid, none"] = Figure("estimator leaves {} and", REPORT, Cell(dist, "rigid", "final offset, none [cm]"),
                                           "{:.1f}", doc=C)
    F["square wind, MuJoCo, none"] = Figure("leaves 13.5 and {} cm", REPORT, Cell(dist, "mujoco", "final offset, none [cm]"),
                                            "{:.1f}", doc=C)
    F["model states (paper)"] = Figure("is the paper's {}-state design", MAN, ("dimensions", "nx"), doc=C)
    # where the planner runs, and planner.t_plan
    F["t_plan"] = Figure("({} s in the shipped configurations)", "", _shipped_t_plan, "{:g}", doc=PF)
    F["planner worst solve on the M7 [ms]"] = Figure("worst mission solve: {} ms of CPU on a", TGT, ("planner_ms_at_f_cpu",),
                                                     "{:.0f}", doc=PF)
    F["f_cpu (planner)"] = Figure("Cortex-M7 at {} MHz in float (6.50 M", TGT, ("f_cpu_hz",), lambda v: f"{v / 1e6:g}", doc=PF)
    F["planner worst solve on the M7"] = Figure("in float ({} M instructions, `bench target`", TGT,
                                                ("planner_instructions_max",), mega2, doc=PF)
    F["planner worst solve on the host"] = Figure("CPU time), {} ms on this host", PLN,
                                                  lambda p: max(v["generated"]["time_ms"] for v in p["problems"].values()), "{:.2f}",
                                                  doc=PF)
    F["t_plan (both fit)"] = Figure("Both fit {} s.", TGT, ("t_plan_s",), "{:g}", doc=PF)
    F["planner iteration cap"] = Figure("At its iteration cap ({} per block, not reached", MAN,
                                        ("config", "planner", "max_iterations"), doc=PF)
    F["planner at its cap"] = Figure("the planner takes {} M instructions,", TGT, ("planner_cap", "instructions_at_cap"), mega1,
                                     doc=PF)
    F["planner at its cap [ms]"] = Figure("M instructions, {} ms on the M7", TGT, ("planner_cap_ms_at_f_cpu",), "{:.0f}", doc=PF)
    F["double image RAM"] = Figure("static RAM is {} KB in double", TGT, ("sizes", "m7_double", "image", "ram"), kb, doc=PF)
    F["float image RAM"] = Figure("KB in double against {} KB in float", TGT, ("sizes", "m7_float", "image", "ram"), kb, doc=PF)
    return {f"{v.doc}: {k}": v for k, v in F.items()}


def _row(label: str, n: int, j: int, sep=" | ", unit="") -> str:
    """A table row's text: `label`, then n cells of numbers, the j-th the figure."""
    cells = ["{#}" + unit] * n
    cells[j] = "{}" + unit
    return f"| {label} | " + sep.join(cells) + " |"


#: the line before each memory table of docs/components.md
MEMORY_TABLE = {"kf": r"^Memory \(default configuration.*\n\n\| precision \| const tables \| state \|",
                "mpc": r"^Memory \(default configuration.*\n\n\| precision \| const tables \| warm start \|",
                "planner": r"^Memory \(default configuration.*\n\n\| precision \| const tables \| workspace \| output \|"}


CAMPI = "docs/campaign_identify/summary.json"


def _campaign_records(path: str) -> dict:
    """mission index -> record of a committed campaign's missions.jsonl (the missions that flew)."""
    if path not in _cache:
        from codegen.workflows import campaign
        _, recs = campaign.read_lines(ROOT / path)
        _cache[path] = {r["mission"]: r for r in recs if r["status"] == "ok"}
    return _cache[path]


def _paired(metric: str, q: str, identify: bool):
    """A percentile of a metric over the identification campaign's missions, with identification
    (docs/campaign_identify) or the same mission indices without it (docs/campaign)."""
    a, b = _campaign_records("docs/campaign/missions.jsonl"), _campaign_records("docs/campaign_identify/missions.jsonl")
    recs = b if identify else a
    v = [recs[k]["result"][metric] for k in sorted(set(a) & set(b))]
    return float(np.max(v)) if q == "max" else float(np.percentile(v, float(q[1:])))


def _identify_correlation(what: str) -> float:
    """docs/campaign_identify: the correlation over the missions of the final offset with the wind
    speed or with the identified cable length's |relative error|."""
    recs = list(_campaign_records("docs/campaign_identify/missions.jsonl").values())
    x = [r["params"]["wind_speed"] if what == "wind" else abs(r["identification"]["cable_length"]["rel_error"])
         for r in recs]
    return float(np.corrcoef(x, [r["result"]["final_offset_m"] for r in recs])[0, 1])


#: docs/reliability.md's guard table: each campaign's row label
GUARD_ROWS = {"match": "mass within 5 %, length within 2 %", "mass_plus20": "mass +20 %", "mass_minus20": "mass -20 %",
              "length_plus10": "cable +10 %", "length_minus10": "cable -10 %"}


def _guard_row(s: dict) -> str:
    """A guard campaign's cells as docs/reliability.md's table writes them (summary.json's guard):
    missions, how many declared a mismatch, the fraction within the deadline, the first declaration's
    p50 / max [s] ("-" when none did), the largest NIS window and implied mass error of any mission."""
    g = s["guard"]
    ff = g["first_fired_s"]
    return " | ".join([str(s["missions_recorded"]), str(g["fired"]), f"{100 * g['fired_within_deadline_fraction']:.0f} %",
                       f"{ff['p50']:.2f} / {ff['max']:.2f}" if ff else "-", f"{g['nis_ratio_max']['max']:.2f}",
                       f"{g['mass_error_max']['max']:.3f}"])


def _docs_figures() -> dict[str, Figure]:
    """Figures of docs/*.md that mirror a committed file (the tables a command writes)."""
    F = {}
    C = "docs/components.md"
    for prec, man in (("double", MAN), ("float", MANF)):
        for comp, keys in (("kf", ("const_bytes", "state_bytes", "workspace_bytes")),
                           ("mpc", ("const_bytes", "memory_bytes", "workspace_bytes", "output_bytes")),
                           ("planner", ("const_bytes", "workspace_bytes", "output_bytes"))):
            for j, k in enumerate(keys):
                F[f"components: {comp} {k} {prec}"] = Figure(_row(prec, len(keys), j, unit=" B"), man, ("memory", comp, k),
                                                             thousands, C, after=MEMORY_TABLE[comp])
    # the companion over MAVLink against the Python loop (the evaluation's runs: same plant, build, seed)
    CO = "docs/companion.md"
    for name, flight, py in (("square, dt = 2 s", "square_mavlink", "mujoco:square/2/estimated"),
                             ("complex, dt = 2 s", "complex_mavlink", "mujoco:sweep/1.5/2/estimated")):
        f = f"docs/flights/{flight}.json"
        F[f"companion: {name} MAVLink"] = Figure(f"| {name} | {{}} % | {{#}} % |", f, ("delta_rmse_pct",), pct_signed, CO)
        F[f"companion: {name} Python"] = Figure(f"| {name} | {{#}} % | {{}} % |", RES, run(py) + ("delta_rmse_pct",),
                                                pct_signed, CO)
        F[f"companion: {name} swing MAVLink"] = Figure(f"| {name} | {{#}} % | {{#}} % | {{}} / {{#}} rad |", f,
                                                       ("est_rmse", "theta_l"), "{:.4f}", CO)
        F[f"companion: {name} swing Python"] = Figure(f"| {name} | {{#}} % | {{#}} % | {{#}} / {{}} rad |", RES,
                                                      run(py) + ("est_rmse", "theta_l"), "{:.4f}", CO)
    # the module through PX4's runtime stand-in
    FW = "docs/firmware.md"
    for name, flight, py in (("square (dt 2 s)", "square_module", "mujoco:square/2/estimated"),
                             ("complex", "complex_module", "mujoco:sweep/1.5/2/estimated")):
        f = f"docs/flights/{flight}.json"
        F[f"firmware: {name} module"] = Figure(f"{name} Delta_RMSE {{}} % through the module", f, ("delta_rmse_pct",),
                                               pct_signed, FW)
        F[f"firmware: {name} Python"] = Figure(f"{name} Delta_RMSE {{#}} % through the module against {{}} % in the "
                                               "Python loop", RES, run(py) + ("delta_rmse_pct",), pct_signed, FW)
    # the held-out case's flights: at the mission's end, and in a settled hover
    CD = "docs/conditions.md"
    for row, end, hover in (("nothing", "holdout", "holdout_hover"), ("`--wind 3,0,0`", "holdout_wind", "holdout_hover_wind"),
                            ("`--cable-mass 0.3`", "holdout_cable", "holdout_hover_cable"),
                            ("all four", "holdout_all", "holdout_hover_all")):
        fe, fh = f"docs/flights/{end}.json", f"docs/flights/{hover}.json"
        keys = [(fe, ("final_offset_m",), cm2), (fh, ("final_offset_m",), cm2), (fe, ("rmse_exec",), "{:.3f}"),
                (fe, ("delta_rmse_pct",), pct_signed), (fe, ("est_rmse", "theta_l"), "{:.4f}"),
                (fe, ("est_rmse", "phi_l"), "{:.4f}")]
        for j, (src, key, fmt) in enumerate(keys):
            cells = ["{#}"] * 6
            cells[j] = "{}"
            F[f"conditions: {row} {key[-1]} {j}"] = Figure(f"| {row} | " + " | ".join(cells[:4]) + f" | {cells[4]}, {cells[5]} |",
                                                          src, key, fmt, CD)
    for row, flight in (("`--turbulence light`", "holdout_turbulence_light"),
                        ("`--wind 3,0,0 --turbulence moderate`", "holdout_wind_turbulence_moderate"),
                        ("all four, float build", "holdout_all_float"), ("all four, ground-truth feedback", "holdout_all_ground_truth"),
                        ("`--wind 3,0,0`, seed 1", "holdout_wind_seed1"), ("`--wind 3,0,0`, seed 2", "holdout_wind_seed2"),
                        ("`--wind 3,0,0`, rigid plant", "holdout_wind_rigid")):
        F[f"conditions: {row}"] = Figure(f"| {row} | {{}} |", f"docs/flights/{flight}.json", ("final_offset_m",), cm2, CD)
    # the heavy-cable flights: the massless model cable / model.cable_mass = the plant's
    for traj in ("square", "complex"):
        for mc in ("0.1", "0.2", "0.3"):
            row = f"{traj}, {mc} kg"
            pair = (f"docs/flights/heavy_cable_{traj}_{mc}.json", f"docs/flights/heavy_cable_{traj}_{mc}_model.json")
            keys = [(("rmse_exec",), "{:.3f}"), (("delta_rmse_pct",), pct_signed), (("final_offset_m",), cm2),
                    (("est_rmse", "theta_l"), "{:.4f}"), (("est_rmse", "phi_l"), "{:.4f}")]
            slots = [(side, key, fmt) for key, fmt in keys for side in (0, 1)]
            for j, (side, key, fmt) in enumerate(slots):
                c = ["{#}"] * len(slots)
                c[j] = "{}"
                text = f"| {row} | {c[0]} / {c[1]} | {c[2]} / {c[3]} | {c[4]} / {c[5]} | {c[6]}, {c[8]} / {c[7]}, {c[9]} |"
                F[f"evaluation: heavy cable {row} {key[-1]} {side}"] = Figure(text, pair[side], key, fmt, "docs/evaluation.md")

            def verdicts(_, pair=pair):       # the guard's verdict of both flights: its first firing time, or no
                return " / ".join(f"{g['first_fired_s']:.2f} s" if g["mismatch"] else "no"
                                  for g in (source_data(f)["guard"] for f in pair))
            F[f"evaluation: heavy cable {row} guard"] = Figure(
                f"| {row} | {{#}} / {{#}} | {{#}} / {{#}} | {{#}} / {{#}} | {{#}}, {{#}} / {{#}}, {{#}} | {{}} |", pair[0], verdicts,
                "{}", "docs/evaluation.md")
    for row, end, hover in (("massless model cable", "holdout_cable", "holdout_hover_cable"),
                            ("`model.cable_mass = 0.3`", "heavy_cable_holdout_0.3_model", "heavy_cable_holdout_hover_0.3_model")):
        fe, fh = f"docs/flights/{end}.json", f"docs/flights/{hover}.json"
        keys = [(fe, ("final_offset_m",), cm2), (fh, ("final_offset_m",), cm2), (fe, ("rmse_exec",), "{:.3f}"),
                (fe, ("delta_rmse_pct",), pct_signed), (fe, ("est_rmse", "theta_l"), "{:.4f}"),
                (fe, ("est_rmse", "phi_l"), "{:.4f}")]
        for j, (src, key, fmt) in enumerate(keys):
            cells = ["{#}"] * 6
            cells[j] = "{}"
            F[f"evaluation: heavy cable held-out {row} {key[-1]} {j}"] = Figure(
                f"| {row} | " + " | ".join(cells[:4]) + f" | {cells[4]}, {cells[5]} |", src, key, fmt, "docs/evaluation.md")
    # the evaluation's committed run and the campaign's
    EV = "docs/evaluation.md"
    F["evaluation: runs"] = Figure("(`--precision both`, the default: {} runs for both plants)", RES,
                                   lambda r: len(r["runs"]), "{}", EV)
    F["evaluation: wall time"] = Figure("the figures: {} s on one process", RES, ("wall_time_s",), "{:.0f}", EV)
    for i, dt in enumerate(("1.5", "2", "2.5")):
        e, g = run(f"square/{dt}/estimated"), run(f"square/{dt}/ground-truth")
        me, mg = run(f"mujoco:square/{dt}/estimated"), run(f"mujoco:square/{dt}/ground-truth")

        def gap(a, b):
            return lambda r: r["runs"][a[1]]["delta_rmse_pct"] - r["runs"][b[1]]["delta_rmse_pct"]
        vals = [(e + ("rmse_ol",), "{:.3f}"), (g + ("delta_rmse_pct",), pct_signed), (e + ("delta_rmse_pct",), pct_signed),
                (gap(e, g), pct_signed), (mg + ("delta_rmse_pct",), pct_signed), (me + ("delta_rmse_pct",), pct_signed),
                (gap(me, mg), pct_signed), (e + ("est_rmse", "theta_l"), "{:.3f}"), (e + ("est_rmse", "phi_l"), "{:.3f}"),
                (me + ("est_rmse", "theta_l"), "{:.3f}"), (me + ("est_rmse", "phi_l"), "{:.3f}")]
        tmpl = "| {} | {} | {} / {} ({} pp) | {} / {} ({} pp) | {}, {} / {}, {} |"
        for j, (k, f) in enumerate(vals):
            cells = ["{#}"] * len(vals)
            cells[j] = "{}"
            F[f"evaluation: Table I {dt} {j}"] = Figure(tmpl.format(dt, *cells), RES, k, f, EV)
    for name, key, fmt in (("Delta_RMSE [%]", "delta_rmse_pct", pct_signed), ("final offset, last 2 s [m]", "final_offset_m",
                                                                               "{:.3f}")):
        for j, q in enumerate(("p50", "p90", "p99", "max")):
            F[f"evaluation: campaign {key} {q}"] = Figure(_row(name, 4, j), CAMP, ("metrics", key, q), fmt, EV)
    def sweep(plant, what, pick):
        def f(r):
            runs = [v for k, v in r["runs"].items() if k.startswith(plant + "sweep/") and k.endswith("/estimated")]
            vals = ([v["est_rmse"][a] for v in runs for a in ("theta_l", "phi_l")] if what == "swing"
                    else [v["delta_rmse_pct"] for v in runs])
            assert len(runs) == 9
            return pick(vals)
        return f

    def paper(table, pick):
        return lambda t: pick(float(x) for row in md_table(t, table)[1:] for c in row[1:]
                              for x in re.findall(r"\(([\d.]+)\)", c))
    for plant, name in (("", "rigid"), ("mujoco:", "MuJoCo")):
        F[f"evaluation: sweep swing min {name}"] = Figure(f"{{}}-{{#}} rad ({name})", RES, sweep(plant, "swing", min), "{:.3f}", EV)
        F[f"evaluation: sweep swing max {name}"] = Figure(f"{{#}}-{{}} rad ({name})", RES, sweep(plant, "swing", max), "{:.3f}", EV)
        F[f"evaluation: sweep Delta min {name}"] = Figure(f"{{}} ... {{#}} % ({name})", RES, sweep(plant, "delta", min),
                                                          pct_signed, EV)
        F[f"evaluation: sweep Delta max {name}"] = Figure(f"{{#}} ... {{}} % ({name})", RES, sweep(plant, "delta", max),
                                                          pct_signed, EV)
    F["evaluation: sweep paper swing min"] = Figure("(MuJoCo), paper {}-{#};", REPORT, paper(r"^## Table III", min), "{:.3f}", EV)
    F["evaluation: sweep paper swing max"] = Figure("(MuJoCo), paper {#}-{};", REPORT, paper(r"^## Table III", max), "{:.3f}", EV)
    F["evaluation: sweep paper Delta min"] = Figure("paper {}-{#} %.", REPORT, paper(r"^## Table IV", min), "{:.1f}", EV)
    F["evaluation: sweep paper Delta max"] = Figure("paper {#}-{} %.", REPORT, paper(r"^## Table IV", max), "{:.1f}", EV)
    F["evaluation: float vs double, Delta"] = Figure("flies every mission within {} pp of the double build's", RES,
                                                     lambda r: _float_vs_double(r, "delta"), "{:.2f}", EV)
    F["evaluation: float vs double, swing"] = Figure("dt = 1.5 s) and {} rad of its swing", RES,
                                                     lambda r: _float_vs_double(r, "swing"), sci1, EV)
    F["evaluation: slow attitude loop, estimated"] = Figure("Delta {} % with the estimate against", "docs/flights/square_katt3.json",
                                                            ("delta_rmse_pct",), pct_signed, EV)
    F["evaluation: slow attitude loop, ground truth"] = Figure("with the estimate against {} % with ground truth",
                                                               "docs/flights/square_katt3_ground_truth.json",
                                                               ("delta_rmse_pct",), pct_signed, EV)
    F["evaluation: disturbance section, none"] = Figure("(rigid plant {} -> {#} cm;", REPORT,
                                                        Cell(r"^## Disturbance estimation", "rigid", "final offset, none [cm]"),
                                                        "{:.1f}", EV)
    F["evaluation: disturbance section, split"] = Figure("(rigid plant {#} -> {} cm;", REPORT,
                                                         Cell(r"^## Disturbance estimation", "rigid",
                                                              "final offset, estimated [cm]"), "{:.1f}", EV)
    for cfg, prec, flight in (("default", "double", "estimation"), ("default", "float", "estimation_float"),
                              ("paper", "double", "estimation_paper")):
        for j, k in enumerate(("theta_l", "phi_l", "dtheta_l", "dphi_l")):
            F[f"evaluation: estimation run {cfg} {prec} {k}"] = Figure(_row(f"{cfg} | {prec}", 4, j),
                                                                       f"docs/flights/{flight}.json", ("est_rmse", k), "{:.4f}", EV)
    for name, flight, pattern in (("default", "complex_dt2", "the disturbance states) gives Delta {} % with"),
                                  ("paper", "complex_dt2_paper", "the 13-state estimator) gives {} % and")):
        F[f"evaluation: vz, {name}"] = Figure(pattern, f"docs/flights/{flight}.json", ("delta_rmse_pct",), pct_signed, EV)
    F["evaluation: vz, default iterations"] = Figure("with at most {} active-set iterations", "docs/flights/complex_dt2.json",
                                                     ("solvers", "mpc", "iterations", "max"), "{:.0f}", EV)
    F["evaluation: vz, paper iterations"] = Figure("active-set iterations up to {} (a noisier", "docs/flights/complex_dt2_paper.json",
                                                   ("solvers", "mpc", "iterations", "max"), "{:.0f}", EV)
    for name, comp, status in (("kf", "kf", "OK"), ("mpc", "mpc", "OPTIMAL")):
        F[f"evaluation: campaign {name} steps"] = Figure("(filter OK and MPC OPTIMAL in all {} steps", CAMP,
                                                         ("status_counts", comp, status), thousands, EV)
    F["evaluation: campaign planner solves"] = Figure("planner OPTIMAL in all {} solves", CAMP,
                                                      ("status_counts", "planner", "OPTIMAL"), thousands, EV)
    F["evaluation: campaign planner iterations"] = Figure("solves, at most {} iterations)", CAMP,
                                                          ("metrics", "planner_iterations_max", "max"), "{:.0f}", EV)
    # docs/performance.md's headline figures (its tables are written from the same files)
    PF = "docs/performance.md"
    F["performance: filter + MPC median"] = Figure("Filter + MPC median in M7 float: **{}** instructions", TGT,
                                                   lambda t: t["kf_instructions"] + t["mpc_instructions_median"], thousands, PF)
    F["performance: MPC vs DAQP, median"] = Figure("`ratio_median_vs_daqp_blocks` **{}** and", MPCB,
                                                   ("ratio_median_vs_daqp_blocks",), "{:.3f}", PF)
    F["performance: MPC vs DAQP, max"] = Figure("`ratio_max_vs_daqp_blocks` **{}** (the worst", MPCB,
                                                ("ratio_max_vs_daqp_blocks",), "{:.2f}", PF)
    F["performance: module flash"] = Figure("| flash, shipped default | {#} | {#} | {#} | {#} | {#} | **{}** |", TGT,
                                            ("flash_bytes",), thousands, PF)
    F["performance: module RAM"] = Figure("| RAM, shipped default | {#} | {#} | {#} | {#} | {#} | **{}** |", TGT,
                                          ("ram_bytes",), thousands, PF)
    RL, SOAK = "docs/reliability.md", "docs/reliability/soak.json"
    F["soak: steps"] = Figure("flies one hour ({} control steps,", SOAK, ("steps",), thousands, RL)
    F["soak: hour"] = Figure("`python -m codegen bench soak --json docs/reliability/soak.json` flies {} hour", SOAK,
                             ("duration_s",), lambda v: {3600.0: "one"}.get(v, f"{v / 3600:g}"), RL)
    F["soak: wall"] = Figure("control steps, {} s here)", SOAK, ("wall_s",), "{:.0f}", RL)
    F["soak: statuses"] = Figure("no NaN, {} filter and MPC status OK", SOAK,
                                 lambda d: "every" if (d["finite"] and set(d["kf_status_counts"]) == {"0"}
                                                      and set(d["mpc_status_counts"]) == {"0"}) else "not every", "{}", RL)
    F["soak: planner solves"] = Figure("all {} planner solves optimal", SOAK,
                                       lambda d: d["planner_status_counts"]["0"] if set(d["planner_status_counts"]) == {"0"}
                                       else -1, thousands, RL)
    F["soak: gated"] = Figure("optimal, {} of 360,000 position samples gated", SOAK, ("kf_gate", "n_gated", 0), "{}", RL)
    F["soak: samples"] = Figure("4 of {} position samples gated", SOAK, lambda d: sum(d["kf_gate"][k][0] for k in
                                                                                  ("n_used", "n_gated")), thousands, RL)
    F["soak: none forced"] = Figure("threshold; {} forced)", SOAK, ("kf_gate", "n_forced", 0),
                                    lambda v: "none" if v == 0 else str(v), RL)
    F["soak: trace first"] = Figure("covariance trace (16 states) at {} in the median of the first minute", SOAK,
                                    ("P_trace_first_minute_median",), "{:.3f}", RL)
    F["soak: trace last"] = Figure("first minute and {} in that of the last", SOAK, ("P_trace_last_minute_median",), "{:.3f}", RL)
    F["soak: trace max"] = Figure("(at most {}, in the first steps", SOAK, ("P_trace_max",), "{:.3f}", RL)
    F["evaluation: campaign missions"] = Figure("per mission `missions.jsonl`, figures): {} missions on the MuJoCo plant",
                                                CAMP, ("missions_recorded",), thousands, EV)
    # docs/identify.md: the payload identification's recovery study (docs/identify/study.json)
    ID, ST = "docs/identify.md", "docs/identify/study.json"
    for j, q in enumerate(("cable_length", "payload_mass")):
        def cells(k, n):
            c = ["{#}"] * n
            c[k] = "{}"
            return c
        c = cells(2 * j, 4)
        F[f"identify: {q} within"] = Figure(f"| draws within the target | {c[0]} of {c[1]} | {c[2]} of {c[3]} |", ST,
                                            ("summary", q, "within_target"), "{}", ID)
        c = cells(2 * j + 1, 4)
        F[f"identify: {q} of"] = Figure(f"| draws within the target | {c[0]} of {c[1]} | {c[2]} of {c[3]} |", ST,
                                        ("summary", "identified"), "{}", ID)
        for i, stat in enumerate(("p50", "p90", "max")):
            c = cells(3 * j + i, 6)
            F[f"identify: {q} error {stat}"] = Figure(
                f"| absolute error p50 / p90 / max | {c[0]} / {c[1]} / {c[2]} % | {c[3]} / {c[4]} / {c[5]} % |", ST,
                ("summary", q, f"abs_rel_error_{stat}"), lambda v: f"{100 * v:.2f}", ID)
        for i, stat in enumerate(("mean", "std")):
            c = cells(2 * j + i, 4)
            F[f"identify: {q} signed {stat}"] = Figure(
                f"| signed error mean +- std | {c[0]} +- {c[1]} % | {c[2]} +- {c[3]} % |", ST, ("summary", q, f"rel_error_{stat}"),
                (lambda v: f"{100 * v:+.2f}") if stat == "mean" else (lambda v: f"{100 * v:.2f}"), ID)
        c = cells(j, 2)
        F[f"identify: {q} coverage"] = Figure(f"| 95 % interval covers the truth | {c[0]} % | {c[1]} % |", ST,
                                              ("summary", q, "ci95_coverage"), lambda v: f"{100 * v:.0f}", ID)
        F[f"identify: {q} white coverage"] = Figure(f"| white-error 95 % interval covers the truth | {c[0]} % | {c[1]} % |",
                                                    ST, ("summary", q, "ci95_white_coverage"), lambda v: f"{100 * v:.0f}",
                                                    ID)
    F["identify: draws"] = Figure("{} draws flown,", ST, ("summary", "draws"), "{}", ID)
    F["identify: identified"] = Figure("draws flown, {} identified", ST, ("summary", "identified"), "{}", ID)
    F["identify: drag supported"] = Figure("the payload's drag supported in {} of them", ST,
                                           ("summary", "payload_drag_supported"), "{}", ID)
    F["identify: cable supported"] = Figure("the cable's mass in {}", ST, ("summary", "cable_mass_supported"), "{}", ID)
    M = ("summary", "manoeuvre")
    for name, key, fmt in (("swing min", M + ("swing_peak_rad", "min"), "{:.2f}"),
                           ("swing max", M + ("swing_peak_rad", "max"), "{:.2f}"),
                           ("swing p50", M + ("swing_peak_rad", "p50"), "{:.2f}"),
                           ("tilt", M + ("tilt_cmd_max_rad",), "{:.2f}"),
                           ("thrust min", M + ("thrust_cmd_hover_min",), "{:.2f}"),
                           ("thrust max", M + ("thrust_cmd_hover_max",), "{:.2f}")):
        text = {"swing min": "the payload's swing peaks at {} to {#} rad",
                "swing max": "the payload's swing peaks at {#} to {} rad",
                "swing p50": "rad (median {})", "tilt": "the tilt command stays within {} rad",
                "thrust min": "the thrust command within {}-{#} x hover",
                "thrust max": "the thrust command within {#}-{} x hover"}[name]
        F[f"identify: manoeuvre {name}"] = Figure(text, ST, key, fmt, ID)
    F["identify: min swing"] = Figure("the payload fit needs at least {} rad", "",
                                      Const("codegen.workflows.identify_payload", "m.MIN_SWING"), "{:g}", ID)
    # docs/campaign.md: the campaign with identification against the same missions without it
    CA = "docs/campaign.md"
    F["identify campaign: recorded"] = Figure("`missions.jsonl`, figures) holds {} of the specification's", CAMPI,
                                              ("missions_recorded",), thousands, CA)
    F["identify campaign: specified"] = Figure("of the specification's {} missions", CAMPI, ("missions_specified",),
                                               thousands, CA)
    F["identify campaign: wall"] = Figure("took a median {} s of worker time", CAMPI, ("mission_wall_s", "p50"), "{:.0f}", CA)
    rows = {"final_offset_m": ("final offset p50 / p99 [m]", "{:.3f}"), "delta_rmse_pct": ("Delta_RMSE p50 / p99 [%]", "{:+.2f}")}
    for metric, (label, fmt) in rows.items():
        for j, (q, ident) in enumerate((("p50", False), ("p99", False), ("p50", True), ("p99", True))):
            c = ["{#}"] * 4
            c[j] = "{}"
            F[f"identify campaign: {metric} {q} {ident}"] = Figure(
                f"| {label} | {c[0]} / {c[1]} | {c[2]} / {c[3]} |", "",
                (lambda m, qq, i: lambda _: _paired(m, qq, i))(metric, q, ident), fmt, CA)
    F["identify campaign: diverged"] = Figure("| diverged | {#} | {} |", CAMPI, lambda s: len(s["diverged_missions"]), "{}", CA)
    F["identify campaign: diverged without"] = Figure("| diverged | {} | {#} |", CAMP, lambda s: len(s["diverged_missions"]),
                                                      "{}", CA)
    for k, name in (("cable_length", "The identified cable length is within"), ("payload_mass", "the payload mass")):
        for j, q in enumerate(("p50", "max")):
            c = ["{#}"] * 2
            c[j] = "{}"
            text = (f"{name} {c[0]} % (p50) and {c[1]} % (max)" if k == "cable_length" else f"{name} within {c[0]} % / {c[1]} %")
            F[f"identify campaign: {k} {q}"] = Figure(text, CAMPI, ("identification", k, "abs_rel_error", q), cm2, CA)
        F[f"identify campaign: {k} coverage"] = Figure(
            "their 95 % intervals cover the truth in " + ("{} % and {#} %" if k == "cable_length" else "{#} % and {} %"),
            CAMPI, ("identification", k, "ci95_coverage"), lambda v: f"{100 * v:.0f}", CA)
    F["identify campaign: guard"] = Figure("mismatch guard declared a mismatch in {} of the missions", CAMPI,
                                           ("guard", "fired"), "{}", CA)
    F["identify campaign: wind correlation"] = Figure("with the wind speed over the missions is {}", "",
                                                      lambda _: _identify_correlation("wind"), "{:.1f}", CA)
    F["identify campaign: length correlation"] = Figure("with the identified length's error {}", "",
                                                        lambda _: _identify_correlation("length"), "{:.2f}", CA)
    # docs/reliability.md: the mismatch guard's campaigns (docs/guard/NAME/summary.json), a row each
    RL = "docs/reliability.md"
    for name, label in GUARD_ROWS.items():
        F[f"guard: {name}"] = Figure(f"| `{name}`: {label} | {{}} |", f"docs/guard/{name}/summary.json", _guard_row, "{}", RL,
                                     after=r"^\| campaign: the plant's payload \|")
    return F


FIGURES = {**_readme_figures(), **_moved_from_readme(), **_docs_figures()}

#: numbers in the README's prose that are names, not figures
NOT_FIGURES = {
    r"ICINCO 2025": "the paper's venue and year",
    r"exit status 2\b": "the command line's status for a bad input",
    r"MAVLink 2\b": "the protocol's version",
    r"Tables I-IV": "the paper's tables",
}
NUMBER = re.compile(r"(?<![\w.^/\\-])[-+]?\d+(?:[.,]\d+)*(?:e-?\d+)?(?![\w])")


def _figure_spans(doc: str, text: str) -> tuple[list, list]:
    """(spans of the registered figures found in text, messages for those not found)."""
    spans, missing = [], []
    for name, f in FIGURES.items():
        if f.doc != doc:
            continue
        try:
            rx = f.regex()
        except Exception as exc:         # a key the source no longer has: reported with the others
            missing.append(f"{name}: {f.source} has no {f.key!r} ({type(exc).__name__}: {exc})")
            continue
        a, b = f.region(text)
        found = list(rx.finditer(text, a, b))
        if not found:
            said = f.regex(NUM).search(text, a, b)
            missing.append(f"{name}: {f.source} {f.key!r} gives {f.rendered()!r}, "
                           + (f"the document says {said.group(1)!r}" if said else f"and the document has no {f.text!r}"))
        spans += [m.span(1) for m in found]
    return spans, missing


@pytest.mark.parametrize("doc", sorted({f.doc for f in FIGURES.values()}))
def test_figures_are_read_from_their_sources(doc):
    """Every registered figure of the document is its source's value, formatted as the document
    writes it, in its sentence."""
    _, missing = _figure_spans(doc, read(doc))
    assert not missing, f"{doc}: figures that are not their source's:\n  " + "\n  ".join(missing)


def loose_numbers(raw: str) -> list[str]:
    """The numbers of the README's prose (raw: its text) that are neither a registered figure's
    nor part of a name."""
    text = prose(raw)                        # the same offsets, code blanked
    spans, _ = _figure_spans(README, raw)
    names = [m.span() for rx in NOT_FIGURES for m in re.finditer(rx, text)]
    loose = []
    for m in NUMBER.finditer(text):
        a, b = m.span()
        if not any(s <= a and b <= e for s, e in spans + names):
            line = text.count("\n", 0, a) + 1
            loose.append(f"line {line}: {m.group(0)!r} in {' '.join(text[max(0, a - 50):b + 30].split())!r}")
    return loose


def test_every_readme_number_is_a_registered_figure():
    """The README's prose has no number that is not a registered figure (or a name, NOT_FIGURES): a
    figure added to the README must name its source here."""
    loose = loose_numbers(read(README))
    assert not loose, "README figures without a source (register them in FIGURES):\n  " + "\n  ".join(loose)


def test_a_stale_or_new_figure_fails():
    """The checks above on a README changed as it would go stale: a figure that is no longer its
    source's is named with both values, a new figure without a source is found."""
    raw = read(README)
    now = re.search(r"\| ([0-9,]+) instructions in a mission's median step", raw).group(1)   # the README's figure
    stale = raw.replace(f"{now} instructions", "47,660 instructions", 1)
    _, missing = _figure_spans(README, stale)
    assert any(m.startswith("filter + MPC median:") and f"'{now}'" in m and "'47,660'" in m for m in missing), missing
    added = raw.replace("## Documentation", "The planner's plan takes 42 ms on a Raspberry Pi.\n\n## Documentation", 1)
    assert [n for n in loose_numbers(added) if "'42'" in n] and not loose_numbers(raw)


def test_every_source_is_written_by_a_quoted_command():
    """Each figure's source file is committed and written by a command quoted in the docs (the
    commands test parses and runs it); a source measured on a configuration names the shipped one."""
    from codegen.generator import config as cfgmod
    sources = {**SOURCES, **flight_sources()}
    quoted = {p for c in all_commands() for p in c.parts()}
    problems = []
    for name, f in FIGURES.items():
        if f.source and f.source not in sources:
            problems.append(f"{name}: {f.source} has no command in SOURCES or docs/flights")
    in_git = subprocess.run(["git", "rev-parse", "--git-dir"], cwd=ROOT, capture_output=True).returncode == 0
    for path, cmd in sources.items():
        if not (ROOT / path).exists():
            problems.append(f"{path}: missing")
        elif in_git and subprocess.run(["git", "ls-files", "--error-unmatch", path], cwd=ROOT,
                                       capture_output=True).returncode != 0:
            problems.append(f"{path}: not committed")
        if cmd not in quoted:
            problems.append(f"{path}: its command {cmd!r} is not quoted in the docs")
    digest = cfgmod.load().digest()
    for path, key in (("docs/evaluation/results.json", "config_hash"), (MAN, "config_hash"), (MANF, "config_hash")):
        if source_data(path)[key] != digest:
            problems.append(f"{path}: measured on configuration {source_data(path)[key][:12]}, the shipped default is "
                            f"{digest[:12]}: run {sources[path]!r}")
    for path in [p for p in sources if p.endswith("/summary.json") and (ROOT / p).with_name("missions.jsonl").exists()]:
        camp = json.loads((ROOT / path).with_name("missions.jsonl").read_text().splitlines()[0])
        if camp["config_digest"] != digest:
            problems.append(f"{path}: flown on configuration {camp['config_digest'][:12]}, the shipped default is {digest[:12]}")
    assert not problems, "\n".join(problems)


def test_flight_sources_are_what_their_commands_write():
    """Each docs/flights/*.json was written by the command quoted beside its figures: the JSON's
    mission, plant, build, duration, feedback, seed and conditions are the command's."""
    from codegen.cli import build_parser, check_simulate
    from codegen.workflows.simulate import load_trajectory
    problems = []
    flights = flight_sources()
    on_disk = {str(p.relative_to(ROOT)) for p in FLIGHTS.glob("*.json")}
    for extra in sorted(on_disk - set(flights)):
        problems.append(f"{extra}: no command quoted in the docs writes it")
    for path, cmd in flights.items():
        if path not in on_disk:
            continue
        d = source_data(path)
        a = build_parser().parse_args(shlex.split(cmd)[3:])
        want = {"seed": a.seed, "precision": a.precision}
        if a.trajectory or a.waypoints:       # a mission (else the open-loop estimation run)
            def refuse(msg):
                raise AssertionError(f"{cmd}: {msg}")
            with contextlib.chdir(ROOT):      # the mission's name as simulate gives it, defaults filled in
                check_simulate(a, refuse)
                name = load_trajectory(a)[0]
            want.update(trajectory=name, plant=a.plant, feedback=a.feedback)
        else:
            want["config"] = Path(a.config).stem if a.config else "default"
        if a.duration is not None:
            want["duration_s"] = a.duration
        c = d.get("conditions", {})
        for k, v in want.items():
            if d.get(k) != v:
                problems.append(f"{path}: {k} {d.get(k)!r}, but {cmd!r} flies {v!r}")
        if not (a.trajectory or a.waypoints):
            continue
        wind = [float(x) for x in a.wind] if a.wind else [0.0, 0.0, 0.0]     # check_simulate parsed it
        for k, v in (("wind_mps", wind), ("cable_mass_kg", a.cable_mass), ("noise_scale", a.noise_scale),
                     ("k_att_per_s", a.attitude_gain)):
            if v is not None and c.get(k) != v:
                problems.append(f"{path}: conditions.{k} {c.get(k)!r}, but {cmd!r} sets {v!r}")
        if a.through in ("module", "mavlink") and a.through not in d:
            problems.append(f"{path}: no '{a.through}' section, but {cmd!r} flies --through {a.through}")
    assert not problems, "\n".join(problems)


# ---------------------------------------------------------------------------------------------
# Paths and history
# ---------------------------------------------------------------------------------------------

OUTSIDE = [
    (re.compile(r"(?<![\w.~$])\.\./(?:\.\./)*shared\b"), "a path outside the repository"),
    (re.compile(r"(?<![\w.~$:/])/(?:work|home|root|tmp|opt|mnt|srv|Users)/[\w./-]*"), "an absolute path"),
]
HISTORY = [
    (re.compile(r"\bissues? \d+", re.I), "an issue number"),
    (re.compile(r"(?<![\w/])#\d{1,4}\b"), "an issue number"),
    (re.compile(r"\bthis session\b", re.I), "the session"),
    (re.compile(r"\bwave \d+\b", re.I), "a wave"),
    (re.compile(r"\bthe brief\b|\bbrief for\b|\bthe brief's\b", re.I), "the brief"),
]


def _findings(doc: str, rules) -> list[str]:
    out = []
    for n, line in enumerate(read(doc).splitlines(), 1):
        for rx, what in rules:
            for m in rx.finditer(line):
                out.append(f"{doc}:{n}: {what}: {m.group(0)!r}")
    return out


@pytest.mark.parametrize("doc", doc_files())
def test_no_path_outside_the_repository(doc):
    found = _findings(doc, OUTSIDE)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("doc", doc_files())
def test_no_history_of_the_work(doc):
    """A document says what is, not how it came to be: no issue numbers, sessions, waves or briefs."""
    found = _findings(doc, HISTORY)
    assert not found, "\n".join(found)


def test_the_checks_see_what_they_are_for():
    """The rules above reject what they are for and accept what is fine."""
    bad = ["see `../../shared/notes/px4-module.md`", "docs: `/work/shared/notes/x.md`", "made after issue 12",
           "issue 15's bar", "in this session", "Wave 3 of the plan", "The brief for this work said"]
    fine = ["`host_tests/px4_standin`", "out/campaign", "a wave of threads", "#include <math.h>", "0.5 m/s",
            "$PWD/generated/float", "https://docs.px4.io/main/en/"]
    for s in bad:
        assert any(rx.search(s) for rx, _ in OUTSIDE + HISTORY), s
    for s in fine:
        assert not any(rx.search(s) for rx, _ in OUTSIDE + HISTORY), s
    # the number scan: a figure, names and code are told apart
    text = prose("Filter + MPC take 53,265 instructions (2.2 %) in C99 on a Cortex-M7 at 216 MHz `--dt 2` [x](a/b2.md)")
    assert [m.group(0) for m in NUMBER.finditer(text)] == ["53,265", "2.2", "216"]


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------

#: how an inline code span that is a command starts
PROGRAMS = ("python ", "python3 ", "cmake ", "make ", "build/", ".ci/", "pip ", "apt-get ", "LD_PRELOAD=", "cyclictest ")
CODEGEN = "python -m codegen"
SHELL_BLOCKS = ("sh", "bash", "shell", "console")


@dataclass(frozen=True)
class DocCommand:
    doc: str
    text: str        # whitespace collapsed, its block's variables substituted, comments dropped
    block: bool      # in a ```sh block (else an inline code span)

    def parts(self) -> list[str]:
        return [p.strip() for p in self.text.split(" && ")]


@functools.lru_cache(maxsize=None)
def extract_commands(doc: str) -> tuple[DocCommand, ...]:
    return tuple(_extract(doc))


def _extract(doc: str) -> list[DocCommand]:
    text = read(doc)
    out, env = [], {}                  # a document's blocks are one shell session: a variable set stays set
    for m in FENCE.finditer(text):
        if m.group(2).strip() not in SHELL_BLOCKS:
            continue
        for line in m.group(3).replace("\\\n", " ").splitlines():
            line = re.sub(r"(^|\s)#.*$", "", line).strip()
            if not line:
                continue
            va = re.fullmatch(r'(\w+)="([^"]*)"', line)
            if va:
                env[va.group(1)] = va.group(2)
                continue
            for k, v in env.items():
                line = re.sub(r"\$" + k + r"\b", v, line)
            out.append(DocCommand(doc, " ".join(line.split()), True))
    for m in INLINE.finditer(_blank(text, [m.span() for m in FENCE.finditer(text)])):
        c = " ".join(m.group(0)[1:-1].split())
        if c.startswith(PROGRAMS):
            out.append(DocCommand(doc, c, False))
    return out


def all_commands() -> list[DocCommand]:
    return [c for doc in command_docs() for c in extract_commands(doc)]


def _drop_groups(s: str) -> str:
    while True:
        t = re.sub(r"\s*\[[^\[\]]*\]", "", s)
        if t == s:
            return t
        s = t


def expansions(part: str) -> list[list[str]]:
    """The concrete argv of a synopsis (`generate --out DIR [--precision double|float|both]`):
    every optional group in and every one out, each alternative a|b in turn; the first is the form
    that runs (the groups in, the first alternatives)."""
    out = []
    for form in (part.replace("[", "").replace("]", ""), _drop_groups(part)):
        tokens = shlex.split(form)
        alts = [t.split("|") if "|" in t and not t.startswith(("'", '"')) else [t] for t in tokens]
        n = max(len(a) for a in alts)
        for i in range(n):
            argv = [a[i % len(a)] for a in alts]
            if argv not in out:
                out.append(argv)
    return out


#: option values a synopsis names by their kind (paths, DIR and FILE, are names in the workspace)
VALUE_PLACEHOLDERS = {"N": "1", "NAME": "gnss-dropout", "K": "5"}


def concrete(argv: list[str]) -> list[str]:
    return [VALUE_PLACEHOLDERS.get(t, t) if i and argv[i - 1].startswith("-") else t for i, t in enumerate(argv)]


def codegen_argvs(part: str) -> list[list[str]]:
    """The `python -m codegen` argv (after the module) of each expansion of a quoted part."""
    return [concrete(a[3:]) for a in expansions(part) if a[:3] == ["python", "-m", "codegen"]]


def test_commands_are_found():
    """The extraction sees blocks, inline spans, continuation lines, variables and comments."""
    cmds = [c.text for c in all_commands()]
    assert any(c.startswith("apt-get update && ") and c.endswith("--plot out/square.png") for c in cmds)
    assert any(c.startswith("python -m codegen simulate --plant mujoco --config codegen/configs/holdout.toml") for c in cmds)
    assert not any("$H" in c or c.endswith("#") or " \\ " in c for c in cmds)
    assert expansions("python -m codegen generate --out DIR [--precision double|float|both]") == [
        ["python", "-m", "codegen", "generate", "--out", "DIR", "--precision", p] for p in ("double", "float", "both")] + [
        ["python", "-m", "codegen", "generate", "--out", "DIR"]]
    assert len(cmds) >= 60


def _is_name(c: DocCommand, argv: list[str]) -> bool:
    """An inline `python -m codegen SUBCOMMAND` with nothing after it names the command (the prose
    around it says what it does); its subcommand must exist."""
    if c.block or len(argv) != 1:
        return False
    from codegen.cli import build_parser
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return argv[0] in sub.choices


def test_every_quoted_command_parses():
    """Every `python -m codegen` command quoted in the docs (each form of a synopsis) parses through
    the command line's own parser: a renamed or removed option fails here."""
    from codegen.cli import build_parser
    bad = []
    for c in all_commands():
        for part in c.parts():
            for argv in codegen_argvs(part):
                try:
                    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
                        build_parser().parse_args(argv)
                except SystemExit as exc:
                    if exc.code and not _is_name(c, argv):
                        bad.append(f"{c.doc}: {' '.join(argv)}: {err.getvalue().strip().splitlines()[-1:]}")
    assert not bad, "\n".join(bad)


# ---- what each quoted part of a command is, and how it runs here ----

@dataclass
class Step:
    """One part of a quoted command (between &&): run(ws) does it in the workspace and returns what
    it checked; `slow` ones (flights through the module or MAVLink, builds) are the full suite's."""
    part: str
    kind: str                  # codegen, shell, check, external, covered
    how: str                   # the reduced form, or the reason it does not run here
    action: Callable | None = None
    slow: bool = False


#: the `python -m codegen bench` components that an existing test runs at a reduced size through
#: the same entry point as the command (the benchmarks' own tests), and `campaign --scheduler`
COVERED = {
    ("bench", "mpc"): "host_tests/test_bench_mpc.py::test_bench_mpc_runs_on_the_shipped_default",
    ("bench", "planner"): "host_tests/test_bench_planner.py::test_bench_planner_peers_agree_with_the_generated_plan",
    ("bench", "target"): "host_tests/test_target.py::test_bench_target_runs_on_the_shipped_default",
    ("campaign", "--scheduler"): "host_tests/test_campaign.py::test_dask_local_cluster_gives_the_pools_lines",
    ("campaign", "guard"): "host_tests/test_campaign.py::test_guard_specs_are_the_default_draws_with_the_named_payload",
}
FLIGHT_S = "2"          # [s] flown by a reduced simulate
SOAK_S = "5"            # [s] of simulated flight of a reduced bench soak
REALTIME_S = "2"        # [s] of a reduced bench mavlink (real time)


def _set(argv: list[str], opt: str, value: str) -> list[str]:
    argv = list(argv)
    if opt in argv:
        argv[argv.index(opt) + 1] = value
    else:
        argv += [opt, value]
    return argv


def reduce_codegen(argv: list[str]) -> tuple[str, list[str] | str]:
    """(kind, the reduced argv or the reason it is not run here) of a `python -m codegen` argv."""
    cmd = argv[0] if argv else ""
    if cmd == "simulate" and "--log" in argv:
        return "codegen", argv          # a log for identify --payload: the whole manoeuvre (19 s flown)
    if cmd == "simulate":
        return "codegen", _set(argv, "--duration", FLIGHT_S)
    if cmd == "identify" and "--study" in argv:
        return "codegen", _set(argv, "--study", "1")
    if cmd == "campaign":
        if "--scheduler" in argv:
            return "covered", COVERED[("campaign", "--scheduler")]
        if "--spec" in argv and Path(argv[argv.index("--spec") + 1]).name.startswith("guard_"):
            # the guard's campaigns: the default campaign's command (run here) with another spec, which
            # the covering test reads and draws
            return "covered", COVERED[("campaign", "guard")]
        return "codegen", argv if "--report" in argv else _set(argv, "--missions", "1")
    if cmd == "bench":
        comp = argv[1]
        if ("bench", comp) in COVERED:
            return "covered", COVERED[("bench", comp)]
        return "codegen", _set(argv, "--duration", SOAK_S if comp == "soak" else REALTIME_S)
    if cmd == "px4-build":
        for opt, v in (("--platform", "nuttx"), ("--precision", "float")):
            if opt not in argv:
                argv = argv + [opt, v]
        return "codegen", argv
    if cmd == "verify":     # of a parent of double/ and float/, the double build (float runs the same checks)
        gen = argv[argv.index("--gen") + 1]
        return "codegen", argv if gen.rstrip("/").endswith(("double", "float")) else _set(argv, "--gen", f"{gen}/double")
    if cmd == "evaluate":
        return "evaluate", argv
    if cmd == "mutate":
        return "mutate", argv
    return "codegen", argv


#: the README's first two commands (set-up and simulate; set-up and tests) run as they stand
EXACT = 2


def _debian_installed(pkgs: str):
    missing = []
    for pkg in pkgs.split():
        r = subprocess.run(["dpkg-query", "-W", "-f=${Status}", pkg], capture_output=True, text=True)
        if "install ok installed" not in r.stdout:
            missing.append(pkg)
    assert not missing, f"Debian packages the command installs are not installed here (misspelt?): {missing}"
    return f"installed: {pkgs}"


def _extra_declared(extra: str):
    from importlib import metadata
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert extra in project["optional-dependencies"], f"no extra {extra!r} in pyproject.toml"
    dist = metadata.distribution(project["name"])
    assert extra in (dist.metadata.get_all("Provides-Extra") or []), f"{project['name']} installed without extra {extra!r}"
    return f"extra {extra!r} declared and installed"


def _pytest_options(opts: str):
    """The suite's options: its marker declared, its --ignore a file of the suite."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    markers = [m.split(":")[0] for m in project["tool"]["pytest"]["ini_options"]["markers"]]
    for tok in shlex.split(opts):
        if tok.startswith("--ignore="):
            assert (ROOT / tok.split("=", 1)[1]).is_file(), tok
    m = re.search(r'-m "not (\w+)"', opts)
    if m:
        assert m.group(1) in markers, f"marker {m.group(1)!r} not declared"
    return "the suite (this test is in it); options checked"


def _in_ci(part: str):
    """The command is the one .ci/run runs (python3 for python)."""
    ci = " ".join((ROOT / ".ci" / "run").read_text().replace("\\\n", " ").split())
    want = " ".join(part.replace("python -m", "python3 -m").split())
    assert want in ci, f"{part!r} is not what .ci/run runs"
    return ".ci/run runs it (CI's second pass)"


def _ci_script(name: str):
    p = ROOT / ".ci" / name
    assert p.is_file() and p.stat().st_mode & stat.S_IXUSR, f".ci/{name}: missing or not executable"
    if name != "run":
        assert f".ci/{name}" in (ROOT / ".ci" / "run").read_text(), f".ci/run does not run .ci/{name}"
    return f".ci/{name} exists" + ("" if name == "run" else ", .ci/run runs it")


def _module_tree(path: str):
    """An external module tree for PX4's EXTERNAL_MODULES_LOCATION: the firmware_module folder."""
    fm = ROOT / "firmware_module"
    assert (fm / "CMakeLists.txt").is_file() and (fm / "src" / "modules" / "payload_mpc" / "CMakeLists.txt").is_file()
    return "needs a PX4 tree: firmware_module has the external module's CMakeLists.txt and src/modules"


def _shell(ws: Path, part: str, timeout=900):
    env = {**os.environ, "PWD": str(ws)}
    r = subprocess.run(["bash", "-c", part], cwd=ws, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    return r.stdout


def _companion_options(ws: Path, part: str):
    """A command against PX4: the companion built in the workspace lists every option it uses."""
    exe = ws / "build" / "sp_companion"
    assert exe.exists(), "build/sp_companion: not built by the commands before it"
    helptext = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    opts = [t for t in part.split() if t.startswith("--")]
    missing = [o for o in opts if o not in helptext.stdout + helptext.stderr]
    assert not missing, f"sp_companion --help does not list {missing}"
    return f"options {opts} listed by sp_companion --help"


def _covered(node: str):
    path, _, name = node.partition("::")
    assert re.search(rf"^def {name}\(", (ROOT / path).read_text(), re.M), f"{node}: no such test"
    return f"run by {node}"


#: the generators of the PX4 stand-in's committed files, run into a temporary folder and compared
GEN_TOPICS = "host_tests/test_px4_standin_topics.py::test_generated_files_are_current"
GEN_PARAMS = "host_tests/test_px4_standin_params.py::test_px4_parameters_hpp_is_current"

#: the parts of quoted commands that are not `python -m codegen`: (regex, kind, the reason or how
#: it is checked, the action)
RULES: list[tuple[str, str, str, Callable | None]] = [
    (r"apt-get update", "external", "needs root and the network (the packages it fetches: the install part)", None),
    (r"apt-get install -y (.+)", "check", "the Debian packages are installed here", lambda ws, m: _debian_installed(m.group(1))),
    (r"pip install -e '\.\[(\w+)\]'", "check", "the extra is declared and installed", lambda ws, m: _extra_declared(m.group(1))),
    (r"pip install 'suspended-payload-codegen\[(\w+)\]'", "check", "the extra is declared and installed",
     lambda ws, m: _extra_declared(m.group(1))),
    (r"pip download .*", "external", "needs the network", None),
    (r"python -m pytest(.*)", "check", "the suite itself: its options", lambda ws, m: _pytest_options(m.group(1))),
    (r"LD_PRELOAD=.* python -m pytest .*", "check", "CI's second pass", lambda ws, m: _in_ci(m.group(0))),
    (r"\.ci/(run|wheel-check)", "check", "CI runs it", lambda ws, m: _ci_script(m.group(1))),
    (r"cmake .*", "shell", "in the workspace", lambda ws, m: _shell(ws, m.group(0))),
    (r"build/sp_companion --help", "shell", "in the workspace", lambda ws, m: _shell(ws, m.group(0))),
    (r"build/sp_companion (--listen .*)", "external", "flies PX4 (SITL or a vehicle) on UDP 14540",
     lambda ws, m: _companion_options(ws, m.group(0))),
    (r"make (?:-C \S+ )?px4_\S+( gz_\w+)?( EXTERNAL_MODULES_LOCATION=\S.*)?", "external", "needs a PX4 tree",
     lambda ws, m: _module_tree(m.group(0))),
    (r"cyclictest .*", "external", "rt-tests, a measurement of the machine, not of this project", None),
    (r"python host_tests/px4_standin/msg/gen_topics\.py", "covered", GEN_TOPICS, lambda ws, m: _covered(GEN_TOPICS)),
    (r"python host_tests/px4_standin/params/gen_params\.py", "covered", GEN_PARAMS, lambda ws, m: _covered(GEN_PARAMS)),
    (r"python -m codegen\.devtools\.docfigures --out (\S+)", "shell", "in the workspace",
     lambda ws, m: _shell(ws, m.group(0))),
    (r"python -m codegen\.sim\.flightlog (.*)", "shell", "in the workspace",
     lambda ws, m: _shell(ws, "python -m codegen.sim.flightlog " + " ".join(concrete(["-"] + shlex.split(m.group(1)))[1:]))),
]


def plan_part(part: str, exact: bool = False, name_only: bool = False) -> Step:
    if part == CODEGEN or part.startswith(CODEGEN + " "):
        argv = codegen_argvs(part)[0]
        if name_only:
            return Step(part, "check", "names the command (its full forms are quoted beside it)", None)
        kind, red = ("codegen", argv) if exact else reduce_codegen(argv)
        if kind == "covered":
            return Step(part, "covered", red, lambda ws: _covered(red))
        if kind == "evaluate":
            return Step(part, "codegen", "a tiny evaluation: " + " ".join(red), lambda ws: _tiny_evaluate(ws, red), True)
        if kind == "mutate":
            return Step(part, "codegen", "the extra's check (hours; not in CI): " + " ".join(red), lambda ws: _mutate(ws, red))
        return Step(part, "codegen", " ".join(red), lambda ws: _run_codegen(ws, red), slow=not exact)
    for rx, kind, how, action in RULES:
        m = re.fullmatch(rx, part)
        if m:
            return Step(part, kind, how, None if action is None else (lambda ws, a=action, m=m: a(ws, m)),
                        slow=kind == "shell")
    return Step(part, "unknown", "no rule in RULES")


def _names_only(c: DocCommand, part: str) -> bool:
    """An inline `python -m codegen SUBCOMMAND` with nothing after it names the command in the prose
    (its full forms are quoted beside it); it is not run."""
    argvs = codegen_argvs(part) if part.startswith(CODEGEN) else []
    return bool(argvs) and _is_name(c, argvs[0])


def _fragment_of(c: DocCommand) -> str | None:
    """The document whose longer command an inline command is the tail of (`cmake --install build
    --prefix P` of the README's build and install): run there, with what comes before it."""
    if c.block:
        return None
    for doc in command_docs():
        for other in extract_commands(doc):
            if other.text != c.text and other.text.endswith(" && " + c.text):
                return doc
    return None


def plan(doc: str) -> list[tuple[DocCommand, list[Step]]]:
    out, blocks = [], 0
    for c in extract_commands(doc):
        exact = doc == README and c.block and blocks < EXACT
        blocks += c.block
        whole = _fragment_of(c)
        if whole:
            out.append((c, [Step(c.text, "check", f"the end of a command of {whole}, run there", None)]))
            continue
        names = [_names_only(c, p) for p in c.parts()]
        out.append((c, [plan_part(p, exact, n) for p, n in zip(c.parts(), names)]))
    return out


def test_every_quoted_command_has_a_plan():
    """Every part of every quoted command runs here (reduced), is checked, is run by a named test, or
    is named as needing what this machine has not (PX4, the network), with its reason."""
    unknown, covered = [], set()
    for doc in command_docs():
        for c, steps in plan(doc):
            unknown += [f"{doc}: {s.part}" for s in steps if s.kind == "unknown"]
            covered |= {s.how for s in steps if s.kind == "covered" and s.how}
    assert not unknown, "quoted commands with no plan (add a rule to RULES):\n  " + "\n  ".join(unknown)
    for node in covered:
        _covered(node)


def test_readme_set_up_commands_are_the_first_two():
    """The README opens with the set-up and simulate command and the set-up and test command."""
    first = [c for c in extract_commands(README) if c.block][:EXACT]
    assert first[0].text.startswith("apt-get update && apt-get install -y gcc libc6-dev && pip install -e '.[sim]' && ")
    assert first[0].parts()[-1].startswith("python -m codegen simulate --trajectory square")
    assert first[1].text.endswith("pip install -e '.[test]' && python -m pytest -q")


# ---- running them: a workspace with the repository's layout ----

#: what a user brings to a command that a synopsis only names (`--config my_payload.toml`, `--log
#: flight.ulg`): made in the workspace from the shipped files when the commands before did not
INPUT_FIXTURES = {"--config": "codegen/configs/default.toml", "--waypoints": "codegen/trajectories/holdout.csv",
                  "--spec": "codegen/campaigns/default.toml"}


@pytest.fixture(scope="session")
def workspace(tmp_path_factory):
    """A scratch copy of the repository's layout, the commands' working directory: the sources
    linked (read only: every output a quoted command names lands in the workspace), generated/
    copied (the commands that regenerate it write the copy)."""
    ws = tmp_path_factory.mktemp("docs_workspace")
    for name in ("codegen", "firmware_module", "host_tests", "templates"):
        (ws / name).symlink_to(ROOT / name)
    shutil.copytree(ROOT / "generated", ws / "generated")
    (ws / "docs").mkdir()
    return ws


def _ulog(ws: Path) -> Path:
    d = ws / "_fixtures" / "ulog"
    if not list(d.glob("*.ulg")):
        _shell(ws, f"python -m codegen.sim.flightlog --out {d}")
    return next(d.glob("*.ulg"))


def _materialize_inputs(ws: Path, argv: list[str]):
    for opt in (*INPUT_FIXTURES, "--log"):
        if opt in argv:
            p = ws / argv[argv.index(opt) + 1]
            if not p.exists():
                p.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(_ulog(ws) if opt == "--log" else ROOT / INPUT_FIXTURES[opt], p)


def _cli(ws: Path, argv: list[str]) -> tuple[int, str]:
    from codegen import cli
    err = io.StringIO()
    with contextlib.chdir(ws), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:
            rc = exc.code
    return rc, err.getvalue()


def _run_codegen(ws: Path, argv: list[str]):
    _materialize_inputs(ws, argv)
    rc, err = _cli(ws, argv)
    assert rc == 0, f"exit {rc}: {err.strip()[-3000:]}"
    return f"exit 0: python -m codegen {' '.join(argv)}"


def _tiny_evaluate(ws: Path, argv: list[str]):
    """evaluate through the command line, reduced: each plant and precision flies the square's first
    two waypoints once for real, and that run stands in for every mission of its plant and precision;
    the disturbance section's flights are the same two waypoints and a 1 s hover.  What runs is
    the command's whole path: its options, the job list, the process pool, results.json, the tables,
    the figures, the float-beside-double and side-by-side tables and the disturbance section."""
    import copy
    from codegen.workflows import evaluate as ev
    real_wp, real_run_jobs = ev.wpmod, ev.run_jobs

    class Short:
        def __getattr__(self, name):
            return getattr(real_wp, name)

        def builtin(self, name, *a, **kw):
            return real_wp.builtin(name, *a, **kw)[:2]

    def run_jobs(specs, jobs=None, progress=True):
        reps = {}
        for sp in specs:
            reps.setdefault((sp["plant"], sp["precision"]), dict(sp, keep=True))
        res, wall, n = real_run_jobs(list(reps.values()), jobs, progress=False)
        by_group = {(s["plant"], s["precision"]): res[s["key"]] for s in reps.values()}
        out = {}
        for sp in specs:
            r = copy.deepcopy(by_group[(sp["plant"], sp["precision"])])
            r["case"] = sp["case"]
            if not sp.get("keep"):
                r.pop("_series", None)
            out[sp["key"]] = r
        return out, wall, n

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ev, "wpmod", Short())
        mp.setattr(ev, "run_jobs", run_jobs)
        mp.setattr(ev, "DIST_HOLD", 1.0)
        out = _run_codegen(ws, argv)
    d = ws / argv[argv.index("--out") + 1]
    results = json.loads((d / "results.json").read_text())
    plants = {"both": 2}.get(argv[argv.index("--plant") + 1] if "--plant" in argv else "rigid", 1)
    assert len(results["runs"]) == 37 * plants * 2 and "## Table I" in (d / "report.md").read_text()
    return out + f" (tiny: {len(results['runs'])} runs from {2 * plants} flights)"


def _mutate(ws: Path, argv: list[str]):
    """Mutation testing takes hours and is not in CI; without its extra the command stops at once,
    naming it (exit 2), which is what runs here; with it, it is left to the one who runs it."""
    import importlib.util
    if importlib.util.find_spec("universalmutator") is not None:
        return "not run: the mutate extra is installed, and a run takes hours"
    rc, err = _cli(ws, argv)
    assert rc == 2 and "mutate" in err and "error:" in err, (rc, err)
    return "exit 2 naming the missing 'mutate' extra"


_done: dict[tuple[str, str, str], str] = {}


def _run_steps(ws: Path, doc: str, only_exact: bool = False) -> list[str]:
    failures = []
    for i, (c, steps) in enumerate(plan(doc)):
        if only_exact and i >= EXACT:
            break
        for s in steps:
            key = (s.kind, s.how, "" if s.kind == "codegen" else s.part)
            if s.action is None or key in _done:
                continue
            t0 = time.monotonic()
            try:
                _done[key] = s.action(ws)
            except Exception as exc:   # every failing command is reported, not only the first
                failures.append(f"{doc}: {s.part}\n    ran as: {s.how}\n    {type(exc).__name__}: {str(exc)[-3000:]}")
            print(f"{time.monotonic() - t0:6.1f} s  {s.kind:8s} {s.part}\n           -> {s.how}")
    return failures


plain_only = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                                reason="the commands run in the plain pass (the sanitized pass instruments nothing of theirs)")


@plain_only
def test_readme_set_up_commands_run_as_they_stand(workspace):
    """The README's first two commands, unreduced: the Debian packages and extras they install are
    here, generate writes both precisions, the simulation flies the whole square and writes its JSON
    and plot; the test command is this suite."""
    failures = _run_steps(workspace, README, only_exact=True)
    assert not failures, "\n".join(failures)
    sq = json.loads((workspace / "out" / "square.json").read_text())
    assert sq["finite"] and sq["trajectory"] == "square_dt2" and (workspace / "out" / "square.png").stat().st_size > 0
    assert sorted(p.name for p in (workspace / "out" / "default").iterdir()) == ["double", "float"]


@plain_only
@pytest.mark.slow
@pytest.mark.parametrize("doc", [d for d in command_docs() if extract_commands(d)])
def test_quoted_commands_run(doc, workspace):
    """Every command the document quotes, in its order, in the shared workspace (so a later command
    finds what an earlier one wrote, in this document or one before it), reduced as plan() says; a
    reduced command that another document quoted already is not run twice."""
    failures = _run_steps(workspace, doc)
    assert not failures, "\n\n".join(failures)
