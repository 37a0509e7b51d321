"""libFuzzer harnesses for the generated filter, MPC and planner (host_tests/fuzz/fuzz_*.c).

What is fuzzed: the code rendered for this session (the `gen_dirs` fixture, default configuration),
in both precisions, built with clang-14 `-fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all
-g -O1`.  Each harness decodes the input bytes into the arguments of its entry point (format at the
top of host_tests/fuzz/fuzz_common.h and of each harness): values are small perturbations of hover
or of the previous call's result, or raw IEEE bit patterns, special values (NaN, Inf, denormals,
the largest finite) and values 10^e times beyond any bound; dt, the measurement mask, the waypoint
count and NULL pointers are chosen from the bytes too.  The filter runs up to 48 steps per input and
the MPC up to 6 solves in a closed loop (state, counters and warm start carry across the calls of an
input, every input starts from a fresh init); the planner does one or two solves (~0.2 s each under
the sanitizers).

Invariants (a violation prints "FUZZ VIOLATION" and traps; details in each harness):
- sp_kf_step: the status the bad-input contract names; on any rejection the state is byte-identical;
  on OK x and P finite, P exactly symmetric with a positive diagonal, the counters never decrease and
  grow by one per group in the mask, the gate timeout (gated_for, n_forced) as documented; NaN in an
  absent group and a gated group change nothing.
- sp_mpc_solve: ERR_INPUT exactly for NaN/Inf input or a magnitude above SP_MPC_INPUT_MAX, then the
  warm start byte-identical and the documented u_cmd (the last command, clipped) / traj; u_cmd and traj always finite; for the other statuses the commands of
  stages 1..N inside the hard bounds within twice the solver's primal tolerance plus rounding.
- sp_plan_solve: ERR_NULL / ERR_INPUT / ERR_WAYPOINTS exactly for the malformed input, and then the
  previous plan byte-identical; OPTIMAL / ITER_LIMIT plans finite with consistent fields, weights in
  [0, 1] and references taken from the waypoints; OPTIMAL commands inside the tilt and thrust bounds.
- every workspace is filled with NaN bytes before each call (its contents are meaningless between
  calls); a failure status the input does not force (ERR_NUMERIC, the MPC's non-OPTIMAL statuses)
  must repeat with a zeroed workspace, so no result depends on stale workspace data.
- any AddressSanitizer, LeakSanitizer or UndefinedBehaviorSanitizer report, a libFuzzer error
  (crash, timeout of 10 s per input, 2 GB RSS), a nonzero exit.

FIXED_FINDINGS lists what the fuzzers found in the generated code (a planner workspace that kept a
failed solve's directions, MPC overflow on huge finite inputs, float planner stalls from a few
metres away), fixed in the generator; test_fixed_finding replays each minimal reproducer against
the strict harness: it must pass, and the status histogram of the replay must show the fixed
behaviour (so a harness that ignored its input would fail).  KNOWN_FINDINGS (none open) would relax
the fuzz run for an open finding (a compile-time define of the harness);
test_open_findings_still_reproduce replays every open reproducer and xfails while any reproduces,
or passes and prints that none is open; test_findings_are_well_formed checks that every finding has
what its replay needs.

Budget: the three fuzzers of a precision run concurrently (2 cores) for SP_FUZZ_SECONDS each
(default 40 s for double, 15 s for float: 55 s of fuzzing, cut from 80 s to keep CI under 20 min
when the MAVLink tests came; longer campaigns: SP_FUZZ_SECONDS),
-seed=1, on a seed corpus of a few valid and malformed inputs written to tmp_path.  Each fuzzer must
go on past its seeds (MIN_NEW_INPUTS executed beyond them; a count, not a rate, which the machine's
load would decide), so a harness that stops after the seeds fails; one that exits or hangs is caught
by libFuzzer itself (ERROR: libFuzzer, -timeout=10 per input).  A missing clang-14 or fuzzer runtime
skips the test (fails instead when CI is set).
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

#: not in the quick tier (python -m pytest -m 'not slow'): libFuzzer campaigns of 60 + 20 s and clang builds of the finding replays
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
FUZZ = ROOT / "host_tests" / "fuzz"
HARNESSES = ("kf", "mpc", "plan")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=all",
          "-g", "-O1", "-fno-omit-frame-pointer"]
DEFAULT_SECONDS = {"double": 40, "float": 15}
FUZZ_FLAGS = ["-seed=1", "-timeout=10", "-rss_limit_mb=2048", "-print_final_stats=1"]
FAILURE_MARKERS = ("ERROR: AddressSanitizer", "ERROR: LeakSanitizer", "runtime error", "ERROR: libFuzzer",
                   "FUZZ VIOLATION")
# Inputs each fuzzer must execute beyond its seed corpus: it went on mutating after the seeds.  How
# many it executes in its budget is the machine's speed and load (on this 2-core machine, the three of
# a precision concurrently: double kf 53/s, mpc 69/s, plan 2.8/s; float kf 42/s, mpc 63/s, plan 4.0/s,
# a planner solve taking ~0.2 s under ASan + UBSan + coverage; 30-40 % less with the rest of the suite
# beside it): printed, not asserted.  Even the planner at a twentieth of its quiet rate executes more
# than this in the 15 s float budget.
MIN_NEW_INPUTS = 3


@dataclass
class Finding:
    """A finding of the fuzzers in the generated code: the relaxation of the fuzz run, a reproducer."""
    id: str
    harness: str
    what: str
    relax: dict[str, list[str]]               # precision -> -D flags of the fuzz build
    reproducer: dict[str, bytes]              # precision -> input that violates the strict harness
    expect: str                               # regex of the strict harness's violation message
    replay_flags: list[str] = field(default_factory=list)   # extra -D flags of the strict replay build
    # FIXED_FINDINGS: precision -> the replay's status histogram once fixed ({status name: count}; every
    # status not named must count 0)
    fixed_stats: dict[str, dict[str, int]] = field(default_factory=dict)


# ---- encoders of the harness input format (host_tests/fuzz/fuzz_common.h) ----

def val(delta: float = 0.0) -> bytes:
    """fz_value = base + delta * scale, |delta| < 16 (classes 0..3, 15 bits of resolution)."""
    if delta == 0.0:
        return b"\x00\x00\x00"
    e = max(0, min(7, 3 + math.ceil(math.log2(abs(delta) * 32768.0 / 32767.0))))
    s = max(-32768, min(32767, round(delta / 2.0 ** (e - 3) * 32768.0)))
    return bytes([e]) + struct.pack("<h", s)


def special(i: int) -> bytes:
    """fz_value special value i (0 NaN, 2 +Inf, 10 largest finite, ...)."""
    return bytes([0xC0 | i])


def raw(x: float, precision: str) -> bytes:
    """fz_value as the raw IEEE bits of x."""
    return b"\xa0" + struct.pack("<f" if precision == "float" else "<d", x)


def kf_step(u=(0.0, 0.0, 0.0), y=(0.0,) * 5, mask=3, dt=0.0, dt_special=None, ctl=0, mask_bit=None) -> bytes:
    out = bytes([ctl])
    out += bytes([0xE0 | dt_special]) if dt_special is not None else b"\x00" + val(dt)
    out += b"".join(val(d) for d in u)
    out += bytes([0xF0 | mask, mask_bit]) if mask_bit is not None else bytes([mask])
    return out + b"".join(v if isinstance(v, bytes) else val(v) for v in y)


def mpc_solve(x=None, u=(0.0, 0.0, 0.0), kind=0, step_at=0, a=(0.0,) * 3, b=(0.0,) * 3, tilt=(0.0, 0.0), f=0.0,
              pokes=(), ctl=0) -> bytes:
    x = x or {}
    out = bytes([ctl]) + b"".join(x[i] if isinstance(x.get(i), bytes) else val(x.get(i, 0.0)) for i in range(13))
    out += b"".join(val(d) for d in u)
    out += bytes([(kind & 3) | (len(pokes) << 2), step_at]) + b"".join(val(d) for d in a)
    if kind & 3:
        out += b"".join(val(d) for d in b)
    out += val(tilt[0]) + val(tilt[1]) + val(f)
    for idx, v in pokes:
        out += struct.pack("<H", idx) + v
    return out


def plan_solve(n_byte=0, xi0=None, wps=(), ctl=0) -> bytes:
    xi0 = xi0 or {}
    out = bytes([ctl, n_byte]) + b"".join(xi0[i] if isinstance(xi0.get(i), bytes) else val(xi0.get(i, 0.0))
                                          for i in range(16))
    for wp in wps:   # (t delta [0.5 s units], x, y, z deltas [3 m units]); bytes pass through
        out += b"".join(v if isinstance(v, bytes) else val(v) for v in wp)
    return out


def seeds(harness: str) -> dict[str, bytes]:
    """A few valid and malformed inputs per harness (libFuzzer mutates from these)."""
    if harness == "kf":
        walk = b"".join(kf_step(u=(0.1 * ((k % 5) - 2), -0.05 * ((k % 3) - 1), 0.2 * ((k % 7) - 3)),
                                y=(0.2 * ((k % 4) - 1.5), 0.1, -0.3, 0.2 * ((k % 3) - 1), 0.1),
                                mask=(3, 1, 2, 0)[k % 4], dt=0.5 * ((k % 5) - 2)) for k in range(40))
        bad = (kf_step(dt_special=8) + kf_step(dt_special=0) + kf_step(dt_special=4) + kf_step(mask=3, mask_bit=5)
               + kf_step(y=(special(0), 0.0, 0.0, 0.0, 0.0), mask=1) + kf_step(y=(special(0),) * 3 + (0.0, 0.0), mask=2)
               + kf_step(u=(0.0, 0.0, 0.0), y=(bytes([0xE3]) + struct.pack("<h", 19661),) + (0.0,) * 4)  # 12 m outlier
               + kf_step(ctl=0x1F) + kf_step(ctl=0x7F, mask=3) + kf_step(dt=1.0))
        x0 = b"\x01" + b"".join(val(d) for d in (0.5, -0.5, 0.2, 1.0, -1.0) + (0.0,) * 8)
        # a 12 m position jump held for 40 steps of 0.02 s: gated, then used past the gate timeout
        jump = b"".join(kf_step(dt=2.0, mask=1, y=(bytes([0xE3]) + struct.pack("<h", 19661),) + (0.0,) * 4)
                        for _ in range(40))
        return {"hover": bytes(600), "walk": b"\x00" + walk, "bad": b"\x00" + bad + walk[:300],
                "x0": x0 + walk[:600], "jump": b"\x00" + jump}
    if harness == "mpc":
        step = b"".join(mpc_solve(kind=1, step_at=10, b=(2.5, 0.0, 0.0)) for _ in range(6))
        outside = (mpc_solve(u=(8.0, -8.0, 12.0), x={5: 8.0, 3: 2.0})
                   + mpc_solve(pokes=((17, special(0)),)) + mpc_solve(kind=2, b=(0.0, 1.5, 1.5), x={7: -8.0})
                   + mpc_solve(ctl=0x1F) + mpc_solve(x={2: special(2)}))
        return {"hover": bytes(600), "step": step, "outside": outside}
    square = [(0.0, 5 / 3 * (k % 2), 5 / 3 * ((k // 2) % 2), 0.0) for k in range(4)]
    nonincr = square[:2] + [(-6.0, 0.0, 0.0, 0.0), square[3]]
    return {"hover": bytes(200),
            "square": plan_solve(3, wps=square, ctl=0x80) + plan_solve(3, wps=nonincr),
            "counts": plan_solve(0xF0, ctl=0x80) + plan_solve(0xF2),
            "nan": plan_solve(0, xi0={0: special(0)}, wps=[(0.0,) * 4], ctl=0x80)
                   + plan_solve(1, wps=[(0.0,) * 4, (0.0, special(0), 0.0, 0.0)]),
            "null": plan_solve(0, wps=[(0.0,) * 4], ctl=0x87)}


#: Findings of the fuzzers, fixed in the generator; each reproducer replays against the strict harness
#: (test_fixed_finding) and must pass.
FIXED_FINDINGS = [
    Finding(
        id="mpc-overflow",
        harness="mpc",
        what=("sp_mpc_solve checks its inputs only for NaN/Inf: a finite but huge state (|x_i| from ~1e305 in "
              "double, ~1e35 in float; here z = 1e306 / 1e36 m) overflows inside the solve, and u_cmd / traj "
              "hold Inf/NaN with a non-rejection status (here OPTIMAL with F_cmd NaN: the output guard of "
              "OPTIMAL compares with the bounds, which a NaN passes; ITER_LIMIT for other components).  Fix: "
              "reject inputs beyond a physical magnitude as ERR_INPUT, or check the outputs for finiteness and "
              "fall back as for ERR_INPUT."),
        relax={"double": ["-DFZ_MPC_MAX_INPUT=1e290"], "float": ["-DFZ_MPC_MAX_INPUT=1e30"]},
        reproducer={"float": b"\x00" + val(0.0) * 2 + raw(1e36, "float"),      # x[2] = z, rest hover
                    "double": b"\x00" + val(0.0) * 2 + raw(1e306, "double")},
        expect=r"FUZZ VIOLATION \[sp_mpc \w+\]: solve 0: status \d, (u_cmd not finite|traj\[)",
        fixed_stats={"double": {"ERR_INPUT": 1}, "float": {"ERR_INPUT": 1}}),   # rejected, nothing non-finite
    Finding(
        id="plan-stale-workspace",
        harness="plan",
        what=("sp_plan_solve reads the previous solve's Newton directions from the workspace: solve_block's "
              "first complementarity(B, bw, ZERO, &m) computes (lam + 0 * dlam) (t + 0 * dt) with dt / dlam "
              "left by the last solve, and solve_block does not reset them.  After one solve that ends "
              "non-finite (ERR_NUMERIC on a huge finite xi0: phi_l = -3e302 in double, 1e30 in float) every "
              "later solve with that workspace returns ERR_NUMERIC at iteration 0, also from hover (a fresh or "
              "zeroed workspace: OPTIMAL in 7 iterations): the planner stays dead until the workspace is "
              "cleared.  A NaN-filled workspace shows it on every input.  Fix: set dt, dlam (and ds, corr) to 0 "
              "in solve_block's initialization (checked: resetting dt and dlam removes it)."),
        relax={"double": ["-DFZ_WS_FILL=0"], "float": ["-DFZ_WS_FILL=0"]},
        reproducer={p: plan_solve(0, xi0={4: raw(-3.0792216e302 if p == "double" else 1e30, p)}, wps=[(0.0,) * 4],
                                  ctl=0x80) + plan_solve(0, wps=[(0.0,) * 4]) for p in ("double", "float")},
        expect=(r"FUZZ VIOLATION \[sp_plan \w+\]: solve 1: ERR_NUMERIC depends on the workspace contents "
                r"\(zeroed: status 0\)"),
        replay_flags=["-DFZ_WS_FILL=-1"],
        # the huge xi0 still fails, the next solve from hover with the same workspace converges
        fixed_stats={p: {"ERR_NUMERIC": 1, "OPTIMAL": 1} for p in ("double", "float")}),
    Finding(
        id="plan-float-err-numeric",
        harness="plan",
        what=("float sp_plan_solve returns ERR_NUMERIC when the UAV starts a few metres from waypoints that sit "
              "at the origin (xi0 x = 5 m, hover otherwise, 6 waypoints at the hover payload position 1.5 s "
              "apart; with them also y or z >= 5 m, theta_l >= 2 rad; 1 waypoint: from 10 m): the dual residual "
              "stalls at ~3e-4 (float rounding of w Q x) while the termination test scales it by max(1, |q|) = "
              "1 when the references are 0, so the interior point runs on until a Riccati pivot fails.  Double "
              "converges (18 iterations).  The contract allows ERR_NUMERIC, so the fuzz run does not flag it; "
              "the replay adds FZ_PLAN_REQUIRE_CONVERGENCE."),
        relax={},
        reproducer={"float": plan_solve(5, xi0={0: 5.0})[:5]},                      # n = 6, xi0 x = 5 m
        expect=r"FUZZ VIOLATION \[sp_plan float\]: solve 0: plausible input \(n 6\) gave ERR_NUMERIC",
        replay_flags=["-DFZ_PLAN_REQUIRE_CONVERGENCE=1"],
        fixed_stats={"float": {"OPTIMAL": 1}}),
]


#: Open findings: the fuzz run is relaxed for each (a compile-time define of the harness) and its
#: reproducer must still reproduce (test_open_findings_still_reproduce, which xfails while any is open).  None open.
KNOWN_FINDINGS: list[Finding] = []


# ---- build and run ----

def _toolchain_or_skip(tmp_path: Path) -> str:
    clang = shutil.which("clang-14") or ("/usr/bin/clang-14" if Path("/usr/bin/clang-14").exists() else None)
    reason = None
    if clang is None:
        reason = "clang-14 not installed (Debian packages clang-14, libclang-rt-14-dev)"
    else:
        probe = tmp_path / "probe.c"
        probe.write_text("#include <stddef.h>\n#include <stdint.h>\n"
                         "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n) { (void)d; (void)n; return 0; }\n")
        r = subprocess.run([clang, *CFLAGS, str(probe), "-o", str(tmp_path / "probe")], capture_output=True, text=True)
        if r.returncode != 0:
            reason = "the libFuzzer / sanitizer runtime of clang-14 is missing (libclang-rt-14-dev): " + r.stderr[-400:]
    if reason:
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    return clang


def _config_defines(gen: Path) -> list[str]:
    """Bounds and hover point of the generated configuration, for the harnesses' checks."""
    m = json.loads((gen / "manifest.json").read_text())
    c = lambda v: "{" + ",".join(repr(float(a)) for a in v) + "}"   # noqa: E731
    xi = list(m["x_hover"]) + list(m["u_hover"])
    payload = [sum(row[j] * xi[j] for j in range(len(xi))) + m["cy"][i] for i, row in enumerate(m["Cy"][:3])]
    return [f"-DFZ_U_LO={c(m['mpc_constraints']['u_lo'])}", f"-DFZ_U_HI={c(m['mpc_constraints']['u_hi'])}",
            f"-DFZ_U_HOVER={c(m['u_hover'])}", f"-DFZ_X_HOVER={c(m['x_hover'])}", f"-DFZ_PAYLOAD_HOVER={c(payload)}",
            f"-DFZ_PLAN_TILT={float(m['config']['planner']['tilt_bound'])!r}",
            f"-DFZ_GATE_TIMEOUT={float(m['config']['estimator']['gate_timeout'])!r}"]


def _build(clang: str, gen: Path, harness: str, exe: Path, extra: list[str]) -> subprocess.Popen:
    cmd = [clang, *CFLAGS, *_config_defines(gen), *extra, "-I", str(gen), "-I", str(FUZZ),
           str(FUZZ / f"fuzz_{harness}.c"), str(gen / f"sp_{harness}.c"), "-lm", "-o", str(exe)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_builds(builds: dict[str, subprocess.Popen]) -> None:
    for name, p in builds.items():
        log, _ = p.communicate(timeout=600)
        assert p.returncode == 0, f"build of {name} failed:\n{log}"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("LD_PRELOAD", None)   # a preloaded gcc libasan (the sanitized pass of .ci/run) clashes with clang's
    env["ASAN_OPTIONS"] = "detect_leaks=1:abort_on_error=0"
    env["UBSAN_OPTIONS"] = "print_stacktrace=1:halt_on_error=1"
    return env


def _fuzz_seconds(precision: str) -> int:
    v = os.environ.get("SP_FUZZ_SECONDS")
    return int(v) if v else DEFAULT_SECONDS[precision]


@pytest.mark.parametrize("precision", ["double", "float"])
def test_fuzz(gen_dirs, precision, tmp_path, capsys):
    clang = _toolchain_or_skip(tmp_path)
    gen = gen_dirs[precision]
    seconds = _fuzz_seconds(precision)
    relax = {h: [f for fd in KNOWN_FINDINGS if fd.harness == h for f in fd.relax.get(precision, [])]
             for h in HARNESSES}
    exes = {h: tmp_path / f"fuzz_{h}" for h in HARNESSES}
    _wait_builds({h: _build(clang, gen, h, exes[h], relax[h]) for h in HARNESSES})

    procs, logs = {}, {}
    for h in HARNESSES:
        corpus = tmp_path / f"corpus_{h}"
        corpus.mkdir()
        for name, data in seeds(h).items():
            (corpus / name).write_bytes(data)
        (tmp_path / f"artifacts_{h}").mkdir()
        logs[h] = tmp_path / f"fuzz_{h}.log"
        with open(logs[h], "w") as log:
            procs[h] = subprocess.Popen(
                [str(exes[h]), str(corpus), f"-max_total_time={seconds}", *FUZZ_FLAGS,
                 f"-artifact_prefix={tmp_path / f'artifacts_{h}'}/"],
                stdout=log, stderr=subprocess.STDOUT, env=_env(), cwd=tmp_path)
    t0 = time.monotonic()
    for h, p in procs.items():
        try:
            p.wait(timeout=max(5.0, seconds + 120 - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    wall = time.monotonic() - t0

    lines, problems = [], []
    for h in HARNESSES:
        text = logs[h].read_text(errors="replace")
        runs = re.search(r"stat::number_of_executed_units:\s*(\d+)", text)
        runs = int(runs.group(1)) if runs else 0
        stats = re.search(r"^fuzz-stats .*$", text, re.M)
        line = (f"fuzz sp_{h} {precision}: {runs} runs in {seconds} s ({runs / seconds:.1f}/s); "
                f"{stats.group(0) if stats else 'no status histogram'}")
        lines.append(line)
        found = [m for m in FAILURE_MARKERS if m in text]
        floor = len(seeds(h)) + MIN_NEW_INPUTS
        if procs[h].returncode != 0 or found or runs < floor or stats is None:
            crashes = sorted((tmp_path / f"artifacts_{h}").glob("*"))
            detail = "".join(f"\n  {c.name}: {c.read_bytes()[:2048].hex() or '(empty input)'}" for c in crashes)
            violation = "\n".join(ln for ln in text.splitlines() if "FUZZ VIOLATION" in ln or "runtime error" in ln
                                  or "ERROR:" in ln or "SUMMARY:" in ln)
            problems.append(f"{line}\n  exit {procs[h].returncode}, markers {found}, floor {floor} runs"
                            f"\n{violation}\n  inputs (hex):{detail}\n  log tail:\n{text[-3000:]}")
    with capsys.disabled():
        print()
        for line in lines:
            print(line)
        print(f"fuzz {precision}: wall {wall:.1f} s")
    assert not problems, "\n\n".join(problems)
    # both accepted and rejected calls were reached (the seeds alone guarantee this)
    joined = "\n".join(lines)
    for pattern in (r"sp_kf .*OK=[1-9]", r"sp_kf .*ERR_DT=[1-9]", r"sp_kf .*GATED=[1-9]", r"sp_kf .*FORCED=[1-9]",
                    r"sp_mpc .*OPTIMAL=[1-9]",
                    r"sp_mpc .*ERR_INPUT=[1-9]", r"sp_plan .*OPTIMAL=[1-9]", r"sp_plan .*ERR_WAYPOINTS=[1-9]"):
        assert re.search(pattern, joined), f"{pattern} not reached:\n{joined}"


def _replay(gen_dirs, finding, precision, tmp_path):
    """Build the strict harness of a finding (with its replay flags) and run its reproducer:
    (completed process, stdout + stderr)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    clang = _toolchain_or_skip(tmp_path)
    exe = tmp_path / f"strict_{finding.harness}"
    _wait_builds({finding.harness: _build(clang, gen_dirs[precision], finding.harness, exe, finding.replay_flags)})
    repro = tmp_path / "reproducer"
    repro.write_bytes(finding.reproducer[precision])
    r = subprocess.run([str(exe), str(repro)], capture_output=True, text=True, env=_env(), timeout=120)
    return r, r.stdout + r.stderr


def test_open_findings_still_reproduce(gen_dirs, tmp_path, capsys):
    """Every reproducer of every open finding (KNOWN_FINDINGS), replayed against the strict harness:
    each must still violate it with the finding's message, else the finding is fixed and its
    relaxation must go.  While any is open the test xfails, naming them; with none open it passes
    and says so (one test, not an empty parametrization that shows as a skip)."""
    cases = [(f, p) for f in KNOWN_FINDINGS for p in f.reproducer]
    if not cases:
        with capsys.disabled():
            print("\nfuzz: no open finding (KNOWN_FINDINGS is empty), nothing to replay; "
                  f"{len(FIXED_FINDINGS)} fixed findings replay in test_fixed_finding")
        return
    problems = []
    for finding, precision in cases:
        r, out = _replay(gen_dirs, finding, precision, tmp_path / f"{finding.id}-{precision}")
        if r.returncode == 0 and "FUZZ VIOLATION" not in out:
            problems.append(f"known finding {finding.id} ({precision}) no longer reproduces: drop its relaxation "
                            f"{finding.relax.get(precision)} from KNOWN_FINDINGS")
        elif not re.search(finding.expect, out):
            problems.append(f"the reproducer of {finding.id} ({precision}) fails differently:\n{out[-3000:]}")
    assert not problems, "\n\n".join(problems)
    pytest.xfail("open fuzz findings: " + "; ".join(f"{f.id} ({p}): {f.what}" for f, p in cases))


def test_findings_are_well_formed():
    """Every finding, open or fixed, is replayed: a unique id, a known harness, a reproducer for each
    precision it names (its relaxation and its fixed-status pattern too), and an open finding relaxes
    the fuzz run (else the fuzzers would fail on it) while a fixed one relaxes nothing."""
    ids = [f.id for f in KNOWN_FINDINGS + FIXED_FINDINGS]
    assert len(ids) == len(set(ids)), ids
    for f in KNOWN_FINDINGS + FIXED_FINDINGS:
        assert f.harness in HARNESSES and f.reproducer, f.id
        assert set(f.reproducer) <= {"double", "float"} and all(f.reproducer.values()), f.id
        re.compile(f.expect)
    for f in KNOWN_FINDINGS:
        assert f.relax and set(f.relax) <= set(f.reproducer), f.id
    for f in FIXED_FINDINGS:
        assert set(f.fixed_stats) == set(f.reproducer), f.id


@pytest.mark.parametrize("finding,precision", [(f, p) for f in FIXED_FINDINGS for p in f.reproducer],
                         ids=[f"{f.id}-{p}" for f in FIXED_FINDINGS for p in f.reproducer])
def test_fixed_finding(gen_dirs, finding, precision, tmp_path):
    """The reproducer of a fixed finding passes the strict harness (with the finding's replay flags,
    e.g. FZ_PLAN_REQUIRE_CONVERGENCE): no violation, no sanitizer report, exit 0."""
    r, out = _replay(gen_dirs, finding, precision, tmp_path)
    assert r.returncode == 0 and not any(m in out for m in FAILURE_MARKERS), \
        f"fixed finding {finding.id} ({precision}) reproduces again:\n{out[-3000:]}"
    # the reproducer was run, and the calls it makes end as the fix makes them end
    stats = re.search(r"^fuzz-stats .*$", out, re.M)
    assert stats, out[-2000:]
    counts = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", stats.group(0))}
    assert {k: v for k, v in counts.items() if v} == finding.fixed_stats[precision], (finding.id, precision, stats.group(0))
