"""`python -m codegen bench target`: builds, replays, CPU shares and the printed report.

The CPU share assumes one instruction per cycle at 216 MHz: a rough figure, not a cycle count (the
M7 dual-issues; flash wait states, multi-cycle FP operations such as VDIV and the double-precision
VMLA, and the M4's soft-float double arithmetic inside expf cost more)."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..._extras import check
from .budget import module_budget
from .build import F_CPU_HZ, LOOP_HZ, PLANNER_HZ, build, build_info, toolchain_missing
from .elf import heap_symbols, size_report, stack_report, undefined_references
from .replay import adversarial_mpc_instances, planner_at_cap, record_loop, record_stress, replay

#: What the emulated target must reproduce of the host build of the same generated code (the peer
#: of `bench target`), per compared sequence.  The filter and the MPC call no libm function (only
#: memcpy, memmove, memset), and both builds compute in IEEE single or double precision with
#: round-to-nearest and without contraction (-ffp-contract=off here, ISO C on the host), so their
#: outputs are bit-identical: any difference is a fault (measured: bit-identical on every build).
#: The planner's time weights are exp() values from each side's libm (newlib on the target,
#: glibc on the host: up to 1 ulp apart), so its plans may differ by how far each interior-point
#: run stops from the optimum, an iteration more or less included: bounded by the planner's own
#: relative termination tolerance (termination_tol: 1.8e-4 in float at N = 300, 1e-10 in double;
#: measured 1.4e-5 on the Cortex-M4 float build, bit-identical on the M7 builds), with the same
#: statuses.
BIT_IDENTICAL = ("kf", "mpc", "mpc_stress", "mpc_cap")


def target_disagreements(res: dict) -> list[str]:
    """One `error:` line per build and sequence whose emulated outputs differ from the host
    build's beyond what is stated above (empty if none)."""
    lines = []
    for key, fig in res["per_build"].items():
        tol = res["plan_rel_tolerance"][res["build"][key]["precision"]]
        for comp, d in fig["emulation_vs_host"].items():
            if comp in BIT_IDENTICAL:
                bad = not d["bit_identical"]
                why = f"{d['differing_values']} of {d['values']} values differ (largest {d['max_abs']:.3g}), " \
                      f"{d['status_or_count_mismatches']} status or count mismatches; expected bit-identical"
            else:
                bad = d["max_rel"] > tol or d["status_mismatches"] > 0
                why = f"largest relative difference {d['max_rel']:.3g} (bound {tol:.1e}), " \
                      f"{d['status_mismatches']} status mismatches, {d['differing_values']} of {d['values']} values differ"
            if bad:
                lines.append(f"error: bench target: the emulated {key} build disagrees with the host build on {comp}: {why}")
    return lines


def cpu_share(instructions: float, rate_hz: float, f_cpu: float = F_CPU_HZ) -> float:
    """Fraction of the CPU at f_cpu for `instructions` per call at rate_hz, one instruction per cycle."""
    return float(instructions) * rate_hz / f_cpu


def _figures(mission: dict, stress: dict, t_plan: float) -> dict:
    kf, mpc, pl, mps = mission["kf"]["stats"], mission["mpc"]["stats"], mission["plan"]["stats"], stress["mpc"]["stats"]
    return {
        "kf_instructions": int(kf["median"]), "kf_instructions_max": int(kf["max"]),
        "mpc_instructions_median": int(mpc["median"]), "mpc_instructions_max": int(mpc["max"]),
        "mpc_iterations_max": mission["mpc"]["iterations_max"],
        "mpc_stress_instructions_median": int(mps["median"]), "mpc_stress_instructions_max": int(mps["max"]),
        "mpc_stress_iterations_max": stress["mpc"]["iterations_max"],
        "planner_instructions": int(pl["max"]), "planner_instructions_max": int(pl["max"]),
        "planner_instructions_median": int(pl["median"]),
        "planner_iterations": mission["plan"]["iterations"],
        "cpu_share_loop_median": cpu_share(kf["median"] + mpc["median"], LOOP_HZ),
        "cpu_share_loop_max": cpu_share(kf["max"] + mpc["max"], LOOP_HZ),
        "cpu_share_loop_stress_max": cpu_share(kf["max"] + mps["max"], LOOP_HZ),
        "cpu_share_planner": cpu_share(pl["max"], PLANNER_HZ),
        "cpu_share_planner_median": cpu_share(pl["median"], PLANNER_HZ),
        "planner_ms_at_f_cpu": pl["max"] / F_CPU_HZ * 1e3,
        "planner_ms_at_f_cpu_median": pl["median"] / F_CPU_HZ * 1e3,
        "planner_within_t_plan": bool(pl["max"] / F_CPU_HZ <= t_plan),
        "stack_measured_bytes": max(mission[k]["stack_bytes"] for k in ("kf", "mpc", "plan")),
        "emulation_vs_host": {"kf": mission["kf"]["diff"], "mpc": mission["mpc"]["diff"],
                              "mpc_stress": stress["mpc"]["diff"], "plan": mission["plan"]["diff"]},
        "emulation_seconds": {k: round(mission[k]["emulation_s"], 2) for k in ("kf", "mpc", "plan")},
    }


def bench_target(cfg, out_dir: Path | None = None, duration: float = 6.0, trajectory: str = "square",
                 spacing: float = 2.0, builds: tuple = ("m7_float", "m7_double", "m4_float"),
                 progress: bool = True) -> dict:
    """Build the images (default: Cortex-M7 float and double, Cortex-M4 float), report sizes,
    heap symbols and stack, and replay two recorded closed loops through each emulated image
    and the host build of the same precision: a mission (square at 2 s spacing, filter + MPC
    every 10 ms, the planner every second) and a stress run (the MPC tracking the 5 m steps
    directly).  The headline keys are the Cortex-M7 float figures."""
    import tempfile

    from ... import generator
    from ...generator import render_to_dir

    from ..bench import _config_ids, _machine
    t_start = time.perf_counter()
    machine_before = _machine()
    out_dir = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="sp_target_"))
    problem = generator.derive(cfg)
    gens = {p: render_to_dir(problem, p, out_dir / f"gen_{p}") for p in ("float", "double")}
    mission = record_loop(cfg, problem, gens["float"], duration, trajectory, spacing)
    stress = record_stress(cfg, problem, gens["float"], duration, trajectory, spacing)
    n_calls = 2 * len(mission["kf"]) + len(mission["plan"]) + len(stress["mpc"])
    per_build = {}
    for key in builds:
        cpu, prec = key.split("_")
        elf = build(prec, cpu, out_dir / key, gen_dir=gens[prec])
        info = build_info(elf)
        st = stack_report(elf)
        bar = None
        if progress:
            check("target", "tqdm")
            from tqdm import tqdm
            bar = tqdm(total=n_calls, desc=f"emulating {key}", unit="call", leave=False,
                       disable=not sys.stderr.isatty(), mininterval=0.5)
        tick = (lambda _: bar.update(1)) if bar else None
        rm = replay(elf, mission, progress=tick)
        rs = replay(elf, {"mpc": stress["mpc"]}, progress=tick)
        rc = replay(elf, {"mpc": adversarial_mpc_instances(problem)})
        if bar:
            bar.close()
        fig = _figures(rm, rs, cfg.planner.t_plan)
        fig["emulation_vs_host"]["mpc_cap"] = rc["mpc"]["diff"]
        fig["mpc_cap_instructions_max"] = int(rc["mpc"]["stats"]["max"])
        fig["mpc_cap_statuses"] = rc["mpc"]["statuses"]
        fig["mpc_cap_ms_at_f_cpu"] = rc["mpc"]["stats"]["max"] / F_CPU_HZ * 1e3
        fig["cpu_share_loop_cap_max"] = cpu_share(rm["kf"]["stats"]["max"] + rc["mpc"]["stats"]["max"], LOOP_HZ)
        if key == "m7_float":
            # waypoints 1 km away: every block iterates past the caps of the two builds (27 to 110
            # iterations per block, host_tests/test_planner.py::test_waypoints_beyond_reach); the
            # mission's solves converge in 3-4, the z block in 1-2
            xi_h = np.concatenate([problem.model.x_hover, problem.model.u_hover])
            far = np.array([[1.0, 1e3, 0.0, -2.0], [2.0, 1e3, 1e3, -2.0], [3.0, 0.0, 1e3, 1e3]])
            pc = planner_at_cap(cfg, out_dir / key, xi_h, far)
            fig["planner_cap"] = pc
            fig["planner_cap_ms_at_f_cpu"] = pc["instructions_at_cap"] / F_CPU_HZ * 1e3
        fig["stack_static_bytes"] = max(v["chain_bytes"] + (v["harness_frame"] or 0) for v in st.values())
        fig["max_stack_bytes"] = max(fig["stack_static_bytes"], fig["stack_measured_bytes"])
        per_build[key] = {"build": info.to_dict(), "sizes": size_report(elf), "heap_symbols": heap_symbols(elf),
                          "stack": st, "library_calls": undefined_references(elf), "figures": fig,
                          "cpu_model": rm["cpu_model"], "uc_mode": rm["uc_mode"], "counter": rm["counter"]}
    # the whole module on a PX4 flight controller (NuttX, Cortex-M7, float, PX4's -Os flags)
    budget = module_budget(gens["float"], out_dir / "budget", "float")
    head_key = "m7_float" if "m7_float" in per_build else next(iter(per_build))
    head = per_build[head_key]
    from ...generator import planner as gen_planner
    out = {
        "benchmark": "target", **_config_ids(cfg, gens),
        "state_size": 13 + problem.mpc_qp.nd, "disturbance_states": problem.mpc_qp.nd,
        "headline_build": head_key, "cpu_model": head["cpu_model"], "uc_mode": head["uc_mode"],
        "counter": head["counter"], "f_cpu_hz": F_CPU_HZ, "t_plan_s": cfg.planner.t_plan,
        "mission": mission["name"], "stress": stress["name"],
        "mission_steps": len(mission["kf"]), "planner_solves": len(mission["plan"]), "stress_steps": len(stress["mpc"]),
        **head["figures"],
        "flash_bytes": budget["flash_bytes"], "ram_bytes": budget["ram_bytes"],
        "flash_by_component": budget["flash_by_component"], "ram_by_component": budget["ram_by_component"],
        "module_budget": budget,
        "cpu_share_assumption": ("one instruction per cycle at 216 MHz (instructions counted, not cycles); "
                                 "filter + MPC at 100 Hz, planner at 1 Hz"),
        "sizes": {k: v["sizes"] for k, v in per_build.items()},
        "stack": {k: v["stack"] for k, v in per_build.items()},
        "heap_symbols": {k: v["heap_symbols"] for k, v in per_build.items()},
        "library_calls": head["library_calls"],
        "build": {k: v["build"] for k, v in per_build.items()},
        "per_build": {k: v["figures"] for k, v in per_build.items()},
        "plan_rel_tolerance": {p: gen_planner.termination_tol(problem.planner.N, p) for p in ("float", "double")},
        "machine_before": machine_before, "machine_after": _machine(),
        "seconds": round(time.perf_counter() - t_start, 1),
    }
    return out


def print_report(res: dict):
    print(f"Target report (config {res['config']} {res['config_digest'][:12]}, {res['state_size']} states; unicorn {res['cpu_model']} in {res['uc_mode']}; "
          f"instructions counted by {res['counter']})")
    print(f"  {res['mission']}: {res['mission_steps']} steps, {res['planner_solves']} planner solves")
    print(f"  {res['stress']}: {res['stress_steps']} steps")
    print("\nbuilds:")
    for k, b in res["build"].items():
        ram = (f"RAM {b['ram_bytes'] // 1024} KB" +
               ("" if b["fits_device_ram"] else
                f" (emulation only: the image exceeds the STM32F765's 512 KB by {b['ram_overflow_bytes']} B)"))
        print(f"  {k:<10} {ram}; heap symbols: {', '.join(res['heap_symbols'][k]) or 'none'}")
    bu = res["module_budget"]
    print(f"\nthe module on a PX4 flight controller (Cortex-M7, float, {bu['optimization']}), "
          f"budget {bu['budget_bytes'] // 1024} KB each:")
    print(f"  flash {bu['flash_bytes']} B ({bu['flash_bytes'] / 1024:.1f} KB){'' if bu['flash_within_budget'] else ': OVER'}"
          f" = " + " + ".join(f"{k} {v}" for k, v in bu["flash_by_component"].items())
          + f" (generated code and adapter as linked with --gc-sections, from the map; libraries {bu['libraries_bytes']} B apart)")
    print(f"  RAM   {bu['ram_bytes']} B ({bu['ram_bytes'] / 1024:.1f} KB){'' if bu['ram_within_budget'] else ': OVER'}"
          f" = " + " + ".join(f"{k} {v}" for k, v in bu["ram_by_component"].items())
          + f" (module object {bu['module_object_bytes']} B, static {sum(bu['static_ram_by_component'].values())} B, "
          f"planner task stack {bu['planner_task_stack_bytes']} B)")
    print("\nsizes [B] (object files: text = code + const tables, as arm-none-eabi-size counts it; "
          "image: linked with --gc-sections):")
    print(f"  {'build':<10} {'component':<9} {'text':>8} {'rodata':>8} {'data':>6} {'bss':>8}")
    for k, s in res["sizes"].items():
        for comp in ("kf", "mpc", "plan", "harness", "image"):
            v = s[comp]
            print(f"  {k:<10} {comp:<9} {v['text']:8d} {v['rodata']:8d} {v['data']:6d} {v['bss']:8d}")
        print(f"  {k:<10} {'libs':<9} {sum(s['libraries'].values()):8d}  "
              f"({', '.join(f'{n} {b}' for n, b in list(s['libraries'].items())[:4])}, ...)")
    print("\nstack [B] (static: .su frames summed along the deepest static call chain, "
          "library callees excluded; measured: emulated high-water mark, libraries included):")
    for k, st in res["stack"].items():
        meas = res["per_build"][k]["stack_measured_bytes"]
        for comp, v in st.items():
            print(f"  {k:<10} {v['entry']:<14} {v['chain_bytes']:4d}  {' > '.join(v['chain'])}; largest frame "
                  f"{v['largest_frame'][0]} {v['largest_frame'][1]}; external: {', '.join(v['external_callees']) or '-'}")
        print(f"  {k:<10} max with the harness frame: static {res['per_build'][k]['stack_static_bytes']}, measured {meas}")
    print(f"\ninstructions per call ({res['cpu_share_assumption']}):")
    print(f"  {'build':<10} {'filter':>8} {'MPC med':>8} {'MPC max':>8} {'stress med':>10} {'stress max':>10} "
          f"{'planner med':>12} {'planner max':>12} {'loop %':>7} {'stress %':>8} {'planner %':>9}")
    for k, f in res["per_build"].items():
        print(f"  {k:<10} {f['kf_instructions']:8d} {f['mpc_instructions_median']:8d} {f['mpc_instructions_max']:8d} "
              f"{f['mpc_stress_instructions_median']:10d} {f['mpc_stress_instructions_max']:10d} "
              f"{f['planner_instructions_median']:12d} {f['planner_instructions']:12d} "
              f"{100 * f['cpu_share_loop_median']:7.2f} {100 * f['cpu_share_loop_stress_max']:8.2f} "
              f"{100 * f['cpu_share_planner']:9.1f}")
    print(f"  MPC active-set iterations: mission up to {res['mpc_iterations_max']}, stress up to "
          f"{res['mpc_stress_iterations_max']}; planner iterations {res['planner_iterations']}")
    print("\nworst case at the caps (the bound the caps guarantee; adversarial MPC state: 25 m/s, commands "
          "outside their bounds, reference 50 m away, 8 warm-started solves):")
    for k, f in res["per_build"].items():
        print(f"  {k:<10} MPC at its work cap: {f['mpc_cap_instructions_max']} instructions = "
              f"{f['mpc_cap_ms_at_f_cpu']:.2f} ms; filter + MPC {100 * f['cpu_share_loop_cap_max']:.1f} % of the "
              f"10 ms period (statuses {f['mpc_cap_statuses']})")
        if "planner_cap" in f:
            pc = f["planner_cap"]
            print(f"  {k:<10} planner at its cap of {pc['max_iterations']} iterations: {pc['instructions_at_cap']} "
                  f"instructions = {f['planner_cap_ms_at_f_cpu']:.0f} ms ({pc['instructions_per_iteration']:.0f} per "
                  f"iteration, from builds capped at 2 and 4)")
    print(f"  planner worst solve at 216 MHz: {res['planner_ms_at_f_cpu']:.0f} ms (median "
          f"{res['planner_ms_at_f_cpu_median']:.0f} ms) against planner.t_plan = {1e3 * res['t_plan_s']:.0f} ms"
          f"{'' if res['planner_within_t_plan'] else ': does NOT fit'}")
    print("\nemulated target vs host build of the same code (max abs / max rel difference over all outputs):")
    for k, f in res["per_build"].items():
        parts = []
        for comp, d in f["emulation_vs_host"].items():
            parts.append(f"{comp} " + ("bit-identical" if d["bit_identical"] else
                                      f"{d['differing_values']}/{d['values']} differ, {d['max_abs']:.2g} / {d['max_rel']:.2g}"
                                      f", {d['status_or_count_mismatches']} status/count mismatches"))
        w = f["emulation_vs_host"]["plan"]
        print(f"  {k:<10} " + "; ".join(parts) +
              (f" (time weights: {w['weights_differing']} differ, by at most {w['weight_ulp_max']} ulp)"
               if w["weights_differing"] else ""))
    m0, m1 = res["machine_before"], res["machine_after"]
    print(f"\n({res['seconds']:.0f} s; {m0['cpu']}, {m0['cores']} cores, load average (1/5/15 min) "
          f"{'/'.join(f'{v:.2f}' for v in m0['load_average'])} before, {'/'.join(f'{v:.2f}' for v in m1['load_average'])} after)")


def main(args) -> int:
    """`args.config`: TOML configuration (None: the default); `args.json`: write the result there.
    Exit status 2, one `error:` line per build and sequence, if an emulated build disagrees with
    the host build beyond target_disagreements' bounds (--json then not written)."""
    from ...generator import config as cfgmod
    cfg = cfgmod.load(getattr(args, "config", None))
    why = toolchain_missing()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    res = bench_target(cfg)
    print_report(res)
    errors = target_disagreements(res)
    if errors:
        sys.stdout.flush()
        for line in errors:
            print(line, file=sys.stderr)
        return 2
    path = getattr(args, "json", None)
    if path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(res, indent=1) + "\n")
        print(f"wrote {path}")
    return 0
