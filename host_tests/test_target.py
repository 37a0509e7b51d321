"""Cross build for Cortex-M (host_tests/cortex_m) and the emulated target against the host build.

The three images (Cortex-M7 float and double, Cortex-M4 float) are built once per module with the
strict flags (-Werror among them).  The emulator (unicorn, Cortex-M7 model) replays a short
recorded mission, MPC steps after a 5 m reference jump (active-set iterations) and one full planner
solve (N = 300: about 10^8 instructions, about 1 s emulated with the C counting callback, so the
small-horizon fallback is not needed), and every output must equal the host build's bit for bit.

Why bit-identical and not a tolerance: the host and the target compile the same C99 with GCC in
ISO mode, which turns floating-point contraction off (the target also passes -ffp-contract=off;
the Cortex-M7's VMLA.F64 is an unfused multiply then add); both evaluate binary32 (binary64)
operations in that precision (x86-64 SSE, no excess precision; FPv5 in round-to-nearest with
flush-to-zero off, the reset state); and the only libm call, expf (exp in double), is the same
Arm optimized-routines algorithm in glibc and in newlib's v7e-m+dp multilib.  The Cortex-M4
multilib has no double FPU and newlib falls back to its older expf, which differs by 1 ulp on a
few time weights: there the filter and the MPC are still bit-identical and the planner is
checked against a tolerance (below).
"""
from __future__ import annotations

import json
import time

import numpy as np
import os

import pytest

from codegen.generator.planner import termination_tol
from codegen.host.handles import KalmanFilter, Mpc, Planner
from codegen.devtools import target

#: not in the quick tier (python -m pytest -m 'not slow'): Cortex-M cross builds and emulated replays
pytestmark = [pytest.mark.slow, pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1", reason="runs nothing the sanitized pass instruments (cross builds, static analysis, its own programs): the plain pass runs it"),
              pytest.mark.skipif(target.toolchain_missing() is not None,
                                 reason=f"cross toolchain: {target.toolchain_missing()}")]

BUILDS = (("float", "m7"), ("double", "m7"), ("float", "m4"))
ALLOWED_LIBRARY_CALLS = {"memcpy", "memset", "memmove", "expf", "exp"}


@pytest.fixture(scope="module")
def elfs(gen_dirs, tmp_path_factory):
    out = {}
    for prec, cpu in BUILDS:
        t0 = time.perf_counter()
        out[f"{cpu}_{prec}"] = target.build(prec, cpu, tmp_path_factory.mktemp(f"target_{cpu}_{prec}"),
                                            gen_dir=gen_dirs[prec])
        print(f"{cpu} {prec}: built in {time.perf_counter() - t0:.1f} s")
    return out


@pytest.fixture(scope="module")
def mission(default_cfg, problem, tmp_path_factory):
    """A short recorded mission (float, planner in the loop): 30 filter and MPC steps, one plan.
    (fly() renders the code into its own directory: the same bytes as gen_dirs["float"].)"""
    return target.record_loop(default_cfg, problem, tmp_path_factory.mktemp("mission_gen"), duration=0.3)


def _jump_instances(mission, problem, n=6):
    """MPC inputs after a 5 m jump of the payload reference (the warm start then has to move)."""
    x, u_last, ref = mission["mpc"][-1]
    ref = ref.copy()
    ref[:, 0] += 5.0
    return [(x, u_last, ref)] * n


def test_builds_compile_with_strict_flags(elfs):
    for key, elf in elfs.items():
        info = target.build_info(elf)
        assert elf.exists() and info.cpu == key.split("_")[0]
        flags = (info.build_dir / "CMakeFiles" / "sp_mpc.dir" / "flags.make").read_text()
        for f in ("-Werror", "-Wconversion", "-Wdouble-promotion", "-std=c99", "-O2", "-fstack-usage",
                  "-ffunction-sections", "-fdata-sections", "-mthumb", "-mfloat-abi=hard"):
            assert f in flags, (key, f)
        cpu_flags = ("-mcpu=cortex-m7", "-mfpu=fpv5-d16") if info.cpu == "m7" else ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16")
        for f in cpu_flags:
            assert f in flags, (key, f)
    with pytest.raises(ValueError, match="single precision"):
        target.build("double", "m4", elfs["m7_float"].parent / "unused")


def test_no_heap_and_only_expected_library_calls(elfs):
    for key, elf in elfs.items():
        assert target.heap_symbols(elf) == [], key
        calls = target.undefined_references(elf)
        for comp in ("kf", "mpc", "plan"):
            assert set(calls[comp]) <= ALLOWED_LIBRARY_CALLS, (key, comp, calls[comp])


def test_sizes_and_memory_map(elfs):
    for key, elf in elfs.items():
        info = target.build_info(elf)
        mem = json.loads((info.gen_dir / "manifest.json").read_text())["memory"]
        rep = target.size_report(elf)
        # the constant tables are in .rodata (flash; the manifest's figure also counts the scalar
        # constants, which the compiler may fold into the code: the filter's 15 reals (CHEB_SCALE,
        # MAX_GAP, DT_MAX, GATE_TIMEOUT, the two GATE thresholds and the mismatch guard's 9), 120 B in
        # double; 64 B for the others), nothing in .data/.bss of the components
        real = 8 if info.precision == "double" else 4
        for comp, m, fold in (("kf", "kf", 15 * real), ("mpc", "mpc", 64), ("plan", "planner", 64)):
            assert mem[m]["const_bytes"] - fold <= rep[comp]["rodata"] <= mem[m]["const_bytes"] + 512, (key, comp)
            assert rep[comp]["data"] == 0 and rep[comp]["bss"] == 0, (key, comp)
        img = rep["image"]
        assert img["flash"] <= target.FLASH_SIZE
        statics = (mem["kf"]["state_bytes"] + mem["kf"]["workspace_bytes"] + mem["mpc"]["memory_bytes"]
                           + mem["mpc"]["workspace_bytes"] + mem["mpc"]["output_bytes"]
                           + mem["planner"]["workspace_bytes"] + mem["planner"]["output_bytes"])
        assert img["bss"] >= statics
        fits = img["ram_with_stack_reserve"] <= target.RAM_SIZE
        assert info.fits_device_ram == fits, key
        if fits:
            assert info.ram_bytes == target.RAM_SIZE
        else:   # the double image: linked for a larger RAM, for the emulation only
            assert info.precision == "double" and info.ram_overflow_bytes > 0
            assert info.ram_bytes >= img["ram_with_stack_reserve"]
    assert target.build_info(elfs["m7_float"]).fits_device_ram
    assert target.build_info(elfs["m4_float"]).fits_device_ram


def test_static_stack_bound(elfs):
    for key, elf in elfs.items():
        rep = target.stack_report(elf)
        for comp, fn in target.ENTRY_POINTS.items():
            r = rep[comp]
            assert r["entry"] == fn and r["chain"][0] == fn
            assert not r["dynamic"], (key, fn)
            assert 0 < r["chain_bytes"] + r["harness_frame"] <= target.STACK_RESERVE, (key, fn)
            assert r["chain_bytes"] >= max(r["frames"].values())


def compared_values(gen, inputs):
    """How many output values replay() must compare: per filter step x and P, per MPC solve u_cmd and
    the trajectory, per planner solve traj, du, payload, ref and weight (sizes from the host handles)."""
    kf, mpc, plan = KalmanFilter(gen), Mpc(gen), Planner(gen)
    per = {"kf": kf.x.size + kf.P.size, "mpc": mpc.u_cmd.size + mpc.traj.size,
           "plan": sum(getattr(plan, a).size for a in ("traj", "du", "payload", "wpk", "weight"))}
    return {c: per[c] * len(v) for c, v in inputs.items()}


def test_m7_float_emulation_equals_host(elfs, mission, problem):
    elf = elfs["m7_float"]
    inputs = {"kf": mission["kf"], "mpc": mission["mpc"] + _jump_instances(mission, problem), "plan": mission["plan"][:1]}
    t0 = time.perf_counter()
    res = target.replay(elf, inputs)
    elapsed = time.perf_counter() - t0
    assert res["cpu_model"] == "UC_CPU_ARM_CORTEX_M7"
    assert "C callback" in res["counter"], "the planner solve needs the C counting callback to stay fast"
    n = compared_values(target.build_info(elf).gen_dir, inputs)
    for comp in ("kf", "mpc", "plan"):
        d = res[comp]["diff"]
        assert d["bit_identical"], (comp, d)
        assert d["values"] == n[comp], (comp, d["values"], n[comp])    # every output of every call compared
    assert len(res["kf"]["instructions"]) == len(mission["kf"]) >= 30
    assert max(res["mpc"]["iterations"]) > 0, "the jump instances should exercise the active-set iterations"
    assert res["plan"]["statuses"] == [0]
    # the filter has no data-dependent path (fixed dimensions, full measurement every step)
    assert len(set(res["kf"]["instructions"])) == 1
    # the MPC's cost grows with the active-set iterations
    ins, its = np.array(res["mpc"]["instructions"]), np.array(res["mpc"]["iterations"])
    assert ins[its > 0].min() > ins[its == 0].max()
    # measured stack (libraries included) within the reservation; the static chain is a bound on
    # the component's own frames
    rep = target.stack_report(elf)
    for comp in ("kf", "mpc", "plan"):
        assert res[comp]["stack_bytes"] <= target.STACK_RESERVE
        assert res[comp]["stack_bytes"] >= rep[comp]["chain_bytes"]
    print(f"M7 float: filter {res['kf']['stats']['median']:.0f}, MPC median {res['mpc']['stats']['median']:.0f} "
          f"max {res['mpc']['stats']['max']:.0f}, planner {res['plan']['instructions'][0]} instructions; "
          f"replay {elapsed:.1f} s")


def test_m7_double_emulation_equals_host(elfs, mission, problem):
    inputs = {"kf": mission["kf"][:10], "mpc": mission["mpc"][:5] + _jump_instances(mission, problem, 3),
              "plan": mission["plan"][:1]}
    res = target.replay(elfs["m7_double"], inputs)
    n = compared_values(target.build_info(elfs["m7_double"]).gen_dir, inputs)
    for comp in ("kf", "mpc", "plan"):
        assert res[comp]["diff"]["bit_identical"], (comp, res[comp]["diff"])
        assert res[comp]["diff"]["values"] == n[comp], comp
    assert max(res["mpc"]["iterations"]) > 0 and res["plan"]["statuses"] == [0]


def test_m4_float_emulation(elfs, mission, problem):
    """Filter and MPC bit-identical; the planner's expf (newlib's fallback without a double FPU) is
    within 1 ulp of glibc's on every time weight, and the float interior point, which then takes
    a different path (another iteration count), ends within its termination tolerance (1.8e-4 in
    float at N = 300: planner.termination_tol) of the host's plan relative to its magnitude: both
    are solutions to that tolerance, so a larger difference is a real mismatch (measured 3.4e-5
    relative over the seven plans of `python -m codegen bench target`)."""
    res = target.replay(elfs["m4_float"], {"kf": mission["kf"][:10],
                                           "mpc": mission["mpc"][:5] + _jump_instances(mission, problem, 3),
                                           "plan": mission["plan"][:1]})
    assert res["cpu_model"] == "UC_CPU_ARM_CORTEX_M4"
    assert res["kf"]["diff"]["bit_identical"] and res["mpc"]["diff"]["bit_identical"]
    d = res["plan"]["diff"]
    assert res["plan"]["statuses"] == [0]
    assert d["weight_ulp_max"] <= 1
    assert d["max_rel"] <= termination_tol(problem.planner.N, "float"), d
    assert d["values"] == compared_values(target.build_info(elfs["m4_float"]).gen_dir, {"plan": [0]})["plan"]


def test_instruction_counters_agree(elfs, mission):
    """The C callback counts exactly what the Python UC_HOOK_CODE callback counts; the block
    counter also counts conditional instructions skipped inside IT blocks, so it is a little larger."""
    elf = elfs["m7_float"]
    dt, u, y, mask = mission["kf"][0]
    x, u_last, ref = mission["mpc"][0]
    counts = {}
    for mode in ("code", "code-python", "block"):
        tc = target.TargetComponents(elf, count=mode)
        tc.kf_init()
        tc.mpc_init()
        counts[mode] = (tc.kf_step(dt, u, y, mask)[1].instructions, tc.mpc_step(x, u_last, ref)[1].instructions)
    assert counts["code"] == counts["code-python"]
    for a, b in zip(counts["code"], counts["block"]):
        assert a <= b <= a * 1.01


def test_emulator_rejects_a_runaway_call(elfs):
    emu = target.Emulator(elfs["m7_float"])
    with pytest.raises(target.TargetError):
        emu.call("Default_Handler", timeout_s=0.2)   # bkpt: never returns to the halt address


# ---- `bench target` on the shipped default, and a target that disagrees with the host ----------------
@pytest.fixture(scope="module")
def shipped_report(shipped_cfg, tmp_path_factory):
    """`bench target`'s result at a reduced size: the shipped default (16 states), the Cortex-M7
    float build only, a 0.3 s mission (30 steps, one plan) and stress run."""
    return target.bench_target(shipped_cfg, tmp_path_factory.mktemp("bench_target"), duration=0.3,
                               builds=("m7_float",), progress=False)


def test_bench_target_runs_on_the_shipped_default(shipped_report, shipped_cfg):
    r = shipped_report
    assert (r["benchmark"], r["config"], r["config_digest"]) == ("target", "default", shipped_cfg.digest())
    assert (r["state_size"], r["disturbance_states"]) == (16, 3)
    assert r["mission_steps"] == 30 and r["planner_solves"] >= 1 and r["kf_instructions"] > 0
    assert r["mpc_instructions_median"] > 0 and r["planner_instructions"] > 0
    assert 0 < r["flash_bytes"] and 0 < r["ram_bytes"]
    assert all(d["bit_identical"] for d in r["per_build"]["m7_float"]["emulation_vs_host"].values())
    assert target.report.target_disagreements(r) == []


@pytest.mark.parametrize("case", ["mpc value", "kf status", "plan beyond the tolerance", "plan status"])
def test_a_target_that_disagrees_fails_the_command(shipped_report, monkeypatch, capsys, tmp_path, case):
    """An emulated build whose outputs differ from the host build's (the filter and the MPC in one
    value or status, the planner beyond its termination tolerance or in a status): exit status 2,
    one `error:` line naming the build and the sequence, --json not written."""
    import argparse
    import copy
    r = copy.deepcopy(shipped_report)
    ev = r["per_build"]["m7_float"]["emulation_vs_host"]
    comp = case.split()[0]
    if case == "mpc value":
        ev["mpc"].update(differing_values=1, max_abs=1e-30, bit_identical=False)
    elif case == "kf status":
        ev["kf"].update(status_or_count_mismatches=1, status_mismatches=1, bit_identical=False)
    elif case == "plan beyond the tolerance":
        ev["plan"].update(max_rel=2.0 * r["plan_rel_tolerance"]["float"], differing_values=5, bit_identical=False)
    else:
        ev["plan"].update(status_mismatches=1, status_or_count_mismatches=1, bit_identical=False)
    monkeypatch.setattr(target.report, "bench_target", lambda cfg: r)
    monkeypatch.setattr(target.report, "print_report", lambda res: print("report"))
    out = tmp_path / "target.json"
    assert target.report.main(argparse.Namespace(config=None, json=out)) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: bench target: the emulated m7_float build disagrees "
                                                   f"with the host build on {comp}:"), lines
    assert not out.exists()
    # within the planner's tolerance and with the same statuses, a plan that differs is accepted
    ok = copy.deepcopy(shipped_report)
    ok["per_build"]["m7_float"]["emulation_vs_host"]["plan"].update(
        max_rel=0.5 * ok["plan_rel_tolerance"]["float"], differing_values=5, status_or_count_mismatches=1,
        bit_identical=False)
    assert target.report.target_disagreements(ok) == []
