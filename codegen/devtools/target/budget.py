"""The module's flash and RAM on a PX4 flight controller (`bench target`: `flash_bytes`, `ram_bytes`).

What a PX4 build for the Cortex-M7 (px4_fmu-v6x, NuttX) puts on the board for this module, with
PX4's own flags (`codegen/devtools/px4_flags.py`: -Os, -ffunction-sections, -fdata-sections; the
units of the module's CMakeLists.txt, compiled by `px4_build`):

- **flash**: the generated code and the adapter as the final link keeps them, measured by linking
  their objects with --gc-sections, every symbol the module's object uses kept (-u), and reading
  the bytes each object contributes from the linker map; plus the module's own object (text and
  data: it calls into PX4, so it cannot be linked here; PX4's link keeps its functions, all
  reachable from the module's entry points). The libraries the link pulls in (newlib's expf,
  memcpy...) are listed apart: PX4 links them anyway.
- **RAM**: the module object (`sizeof(PayloadMpc)`, allocated once at start, holding the filter,
  the MPC, the plan buffer and the adapter state), the static data and bss of every object (the
  planner's workspace and output are static in PayloadMpc.cpp; the generated code and the adapter
  have none), and the planner task's stack (PLANNER_STACK).  The controller runs on a PX4 work
  queue whose stack is shared with other modules, so it is not counted.

Per component, the RAM of the state each one needs is read from the same compiler (`sizeof` of the
generated types in a probe unit), so the module object's remainder is the module's own.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

from .. import px4_build, px4_flags

#: per component, the types whose instances the module holds (in the object or static storage)
STATE_TYPES = {
    "kf": ("sp_kf_state", "sp_kf_workspace"),
    "mpc": ("sp_mpc_memory", "sp_mpc_workspace", "sp_mpc_output"),
    "plan": ("sp_plan_workspace", "sp_plan_output"),
    "adapter": ("sp_ad_plan_buffer", "sp_ad_watchdog", "sp_ad_thrust_map"),
}
#: what PayloadMpc.hpp declares for the planner task's stack
_PLANNER_STACK = re.compile(r"PLANNER_STACK\s*=\s*(\d+)")
BUDGET_BYTES = 128 * 1024  # flash and RAM of the whole module on the flight controller, each


def _run(cmd, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, cwd=cwd)


def _symbols(obj: Path, undefined: bool) -> set[str]:
    nm = _run(["arm-none-eabi-nm", "-u" if undefined else "--defined-only", obj])
    if nm.returncode != 0:
        raise px4_build.Px4BuildError(f"nm {obj}: {nm.stderr.strip()}")
    out = set()
    for line in nm.stdout.splitlines():
        parts = line.split()
        if undefined and parts:
            out.add(parts[-1])
        elif len(parts) == 3 and parts[1] in "TtDdBbRr":
            out.add(parts[2])
    return out


def _type_sizes(includes, stack_max: int, out_dir: Path) -> dict:
    """sizeof of each STATE_TYPES type as PX4's C++ compiler lays it out (a probe unit of arrays)."""
    probe = Path(out_dir) / "state_sizes_probe.cpp"
    lines = ["/* probe of bench target: sizeof the generated types, as array sizes */",
             '#include "sp_kf.h"', '#include "sp_mpc.h"', '#include "sp_plan.h"', '#include "sp_adapter.h"']
    for comp, types in STATE_TYPES.items():
        for t in types:
            lines.append(f'extern "C" const unsigned char sp_probe_{t}[sizeof({t})];')
            lines.append(f'extern "C" const unsigned char sp_probe_{t}[sizeof({t})] = {{0U}};')
    probe.write_text("\n".join(lines) + "\n")
    obj = probe.with_suffix(".o")
    res = _run(px4_build.unit_command("nuttx", probe, obj, includes, stack_max))
    if res.returncode != 0:
        raise px4_build.Px4BuildError(f"state-size probe does not compile:\n{res.stderr.strip()[-3000:]}")
    nm = _run([px4_flags.TOOLS["nuttx"]["nm"], "-S", "--defined-only", obj])
    sizes = {}
    for line in nm.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3].startswith("sp_probe_"):
            sizes[parts[3][len("sp_probe_"):]] = int(parts[1], 16)
    missing = [t for ts in STATE_TYPES.values() for t in ts if t not in sizes]
    if missing:
        raise px4_build.Px4BuildError(f"state-size probe: no size for {missing}")
    return sizes


def _map_contributions(map_path: Path, objects: dict) -> tuple[dict, dict]:
    """Bytes of .text*, .rodata*, .data* and .bss* input sections kept from each object of
    `objects` (name -> path) and from each library member, read from a GNU ld map."""
    per_obj = {k: {"text": 0, "rodata": 0, "data": 0, "bss": 0} for k in objects}
    by_path = {str(Path(p).resolve()): k for k, p in objects.items()}
    libs: dict[str, int] = {}
    text = map_path.read_text()
    start = text.find("Linker script and memory map")
    if start < 0:
        raise px4_build.Px4BuildError(f"{map_path}: no memory map")
    sec = None
    pending = None
    # an input section line: " .text.name  0xADDR  0xSIZE file" (long names wrap onto the next line)
    line_re = re.compile(r"^\s+0x[0-9a-f]+\s+0x([0-9a-f]+)\s+(\S.*)$")
    for line in text[start:].splitlines():
        m_head = re.match(r"^ (\.(?:text|rodata|data|bss|sdata|sbss)\S*)(.*)$", line)
        if m_head:
            sec = m_head.group(1)
            rest = m_head.group(2).split()
            pending = None
            if len(rest) >= 3 and rest[0].startswith("0x"):
                size, where = int(rest[1], 16), " ".join(rest[2:])
            else:
                pending = sec
                continue
        elif pending is not None:
            m = line_re.match(line)
            pending_sec, pending = pending, None
            if not m:
                continue
            sec, size, where = pending_sec, int(m.group(1), 16), m.group(2).strip()
        else:
            continue
        kind = ("text" if sec.startswith(".text") else "rodata" if sec.startswith(".rodata") else
                "bss" if sec.startswith((".bss", ".sbss")) else "data")
        path = str(Path(where).resolve()) if not where.endswith(")") else None
        if path in by_path:
            per_obj[by_path[path]][kind] += size
        elif where.endswith(")"):
            libs[Path(where).name] = libs.get(Path(where).name, 0) + size
    return per_obj, libs


def module_budget(gen_dir: Path, out_dir: Path, precision: str = "float") -> dict:
    """Flash and RAM of the whole module (generated code, adapter, PX4 module) on a NuttX Cortex-M7,
    in bytes, per component and in total, against BUDGET_BYTES."""
    out_dir = Path(out_dir)
    b = px4_build.build("nuttx", precision, gen_dir, out_dir / "px4_nuttx")
    if not b.ok:
        raise px4_build.Px4BuildError("the module does not build for NuttX: "
                                      + "; ".join(u.error or str(u.violations) for u in b.units if not u.ok))
    objs = {Path(u.source).stem: (out_dir / "px4_nuttx" / f"{i:02d}_{Path(u.source).stem}.o", u)
            for i, u in enumerate(b.units)}
    module = [k for k, (_, u) in objs.items() if u.kind == "module"]
    linkable = {k: p for k, (p, u) in objs.items() if u.kind in ("generated", "adapter")}
    # what the module's objects need from the generated code and the adapter: kept in the link
    needed = set()
    for k in module:
        needed |= _symbols(objs[k][0], undefined=True)
    provided = set()
    for p in linkable.values():
        provided |= _symbols(p, undefined=False)
    keep = sorted(needed & provided)
    if not keep:
        raise px4_build.Px4BuildError("the module's object uses nothing of the generated code: wrong objects?")
    elf = out_dir / "module_link.elf"
    map_path = out_dir / "module_link.map"
    cpu = px4_flags.flags("nuttx", "c", stack_max=b.stack_max, visibility=str(px4_build.VISIBILITY_H))
    arch = [f for f in cpu if f.startswith(("-mcpu", "-mthumb", "-mfpu", "-mfloat-abi"))]
    cmd = ["arm-none-eabi-gcc", *arch, "-nostartfiles", "-Wl,--gc-sections", f"-Wl,-Map={map_path}",
           "-Wl,--entry=0", *[f"-Wl,-u,{s}" for s in keep], *linkable.values(), "-lm", "-o", elf]
    res = _run(cmd)
    if res.returncode != 0:
        raise px4_build.Px4BuildError(f"link of the generated code and the adapter failed:\n{res.stderr[-3000:]}")
    linked, libs = _map_contributions(map_path, linkable)
    includes = px4_build.module_includes(px4_build.parse_module_cmake(px4_build.MODULE_CMAKE.read_text()), gen_dir)
    tsize = _type_sizes(includes, b.stack_max, out_dir / "px4_nuttx")
    hpp = (px4_build.MODULE_CMAKE.parent / "PayloadMpc.hpp").read_text()
    m = _PLANNER_STACK.search(hpp)
    planner_stack = int(m.group(1)) if m else 0

    comp_of = {"sp_kf": "kf", "sp_mpc": "mpc", "sp_plan": "plan", "sp_adapter": "adapter"}
    flash = {c: 0 for c in ("kf", "mpc", "plan", "adapter", "module")}
    static_ram = {c: 0 for c in flash}
    for k, v in linked.items():
        c = comp_of.get(k)
        if c is None:   # a unit the module's CMakeLists.txt gained: say so rather than book it anywhere
            raise px4_build.Px4BuildError(f"module budget: no component for the unit {k}; add it to comp_of")
        flash[c] += v["text"] + v["rodata"] + v["data"]
        static_ram[c] += v["data"] + v["bss"]
    for k in module:
        s = objs[k][1].sizes
        flash["module"] += s["text"] + s["data"]
        static_ram["module"] += s["data"] + s["bss"]
    state = {c: sum(tsize[t] for t in ts) for c, ts in STATE_TYPES.items()}
    # the planner's workspace and output are static in the module's object; the rest are members
    in_object = {c: state[c] for c in ("kf", "mpc", "adapter")}
    ram = {"kf": state["kf"], "mpc": state["mpc"], "plan": state["plan"], "adapter": state["adapter"],
           "module": b.sizeof_module - sum(in_object.values()) + static_ram["module"] - state["plan"]
           + planner_stack}
    for c in ("kf", "mpc", "plan", "adapter"):
        ram[c] += static_ram[c]          # none: the generated code and the adapter keep no static state
    ram_total = b.sizeof_module + sum(static_ram.values()) + planner_stack
    flash_total = sum(flash.values())
    return {
        "flash_bytes": flash_total, "ram_bytes": ram_total, "budget_bytes": BUDGET_BYTES,
        "flash_within_budget": flash_total <= BUDGET_BYTES, "ram_within_budget": ram_total <= BUDGET_BYTES,
        "flash_by_component": flash, "ram_by_component": ram,
        "linked_from_map": linked, "libraries_linked": libs, "libraries_bytes": sum(libs.values()),
        "module_object_bytes": b.sizeof_module, "static_ram_by_component": static_ram,
        "planner_task_stack_bytes": planner_stack, "state_type_bytes": tsize,
        "objects_before_gc": {k: u.sizes for k, (_, u) in objs.items()},
        "kept_symbols": keep, "precision": precision, "optimization": "PX4 NuttX flags (-Os)",
    }
