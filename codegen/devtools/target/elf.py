"""Reading a Cortex-M build: section sizes per component, heap and undefined symbols, the stack
report from GCC's call graph (-fstack-usage, -fcallgraph-info)."""
from __future__ import annotations

import re
from pathlib import Path


from .build import COMPONENTS, ENTRY_POINTS, HARNESS_ENTRIES, HEAP_SYMBOLS, STACK_RESERVE, TargetError, _run, build_info

def _objects(build_dir: Path, comp: str) -> list[Path]:
    objs = sorted((Path(build_dir) / "CMakeFiles" / f"{comp}.dir").rglob("*.obj"))
    if not objs:
        raise TargetError(f"no object files of {comp} under {build_dir}")
    return objs


# --------------------------------------------------------------------------------------------
# sizes, heap, stack
# --------------------------------------------------------------------------------------------

def _size_sections(path: Path) -> dict:
    """text (code + read-only data, as arm-none-eabi-size counts it), rodata, data, bss of an
    object file or ELF, from the sysv (-A) listing."""
    res = _run(["arm-none-eabi-size", "-A", "-d", path])
    if res.returncode != 0:
        raise TargetError(res.stderr)
    out = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    for line in res.stdout.splitlines():
        parts = line.split()
        if len(parts) < 3 or not parts[1].isdigit():
            continue
        name, size = parts[0], int(parts[1])
        if name.startswith((".text", ".isr_vector", ".ARM.ex", ".glue", ".vfp11", ".v4_bx")):
            out["text"] += size
        elif name.startswith(".rodata"):
            out["rodata"] += size
            out["text"] += size
        elif name.startswith(".data"):
            out["data"] += size
        elif name.startswith((".bss", "COMMON")):
            out["bss"] += size
    out["code"] = out["text"] - out["rodata"]
    return out


def size_report(elf: Path) -> dict:
    """Per component (object files, before --gc-sections) text/data/bss as arm-none-eabi-size
    counts them (text includes .rodata, the constant tables; listed apart as rodata), the linked
    image's flash and RAM use, and what the libraries (newlib libc-nano/libm, libgcc) add."""
    info = build_info(elf)
    rep = {}
    for key, comp in COMPONENTS.items():
        tot = {"text": 0, "rodata": 0, "data": 0, "bss": 0, "code": 0}
        for o in _objects(info.build_dir, comp):
            for k, v in _size_sections(o).items():
                tot[k] += v
        rep[key] = tot
    img = _size_sections(elf)
    img["flash"] = img["text"] + img["data"]
    img["ram"] = img["data"] + img["bss"]
    img["ram_with_stack_reserve"] = img["ram"] + STACK_RESERVE
    rep["image"] = img
    rep["libraries"] = _linked_library_bytes(info.build_dir / "sp_target.map")
    return rep


def _linked_library_bytes(map_path: Path) -> dict:
    """Bytes the linker took from each archive member (after --gc-sections), from the map file."""
    text = map_path.read_text()
    i = text.find("Linker script and memory map")
    text = text[i:] if i >= 0 else text
    pat = re.compile(r"^ (\.\S+)\s*\n?\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S+\.a\((\S+)\))$", re.M)
    out: dict[str, int] = {}
    for m in pat.finditer(text):
        sec, size, member = m.group(1), int(m.group(3), 16), m.group(4)
        if size == 0 or sec.startswith((".debug", ".comment", ".ARM.attributes")):
            continue
        lib = Path(member.split("(")[0]).name
        key = f"{lib}({m.group(5)})"
        out[key] = out.get(key, 0) + size
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _nm(path: Path) -> list[tuple[str, str]]:
    res = _run(["arm-none-eabi-nm", path])
    if res.returncode != 0:
        raise TargetError(res.stderr)
    syms = []
    for line in res.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2:
            syms.append((parts[-2], parts[-1]))
    return syms


def heap_symbols(elf: Path) -> list[str]:
    """Heap functions defined or referenced in the linked ELF (expected: none)."""
    return sorted({name for _, name in _nm(elf) if name in HEAP_SYMBOLS})


def undefined_references(elf: Path) -> dict:
    """Per component, the functions its object files call outside themselves (libc/libm)."""
    info = build_info(elf)
    out = {}
    for key, comp in COMPONENTS.items():
        names = set()
        for o in _objects(info.build_dir, comp):
            names |= {n for t, n in _nm(o) if t == "U"}
        out[key] = sorted(names)
    return out


def _parse_ci(path: Path) -> tuple[dict, list]:
    """Nodes {name: own stack bytes or None (external)} and edges of a -fcallgraph-info=su file."""
    nodes, edges = {}, []
    for m in re.finditer(r'node: \{ title: "([^"]+)" label: "([^"]*)"', path.read_text()):
        title, label = m.group(1), m.group(2)
        name = title.rsplit(":", 1)[-1]
        s = re.search(r"(\d+) bytes \((static|dynamic|dynamic,bounded)\)", label)
        nodes[name] = (int(s.group(1)), s.group(2)) if s else None
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', path.read_text()):
        edges.append((m.group(1).rsplit(":", 1)[-1], m.group(2).rsplit(":", 1)[-1]))
    return nodes, edges


def stack_report(elf: Path) -> dict:
    """Worst-case stack per entry point from GCC's call graph (-fcallgraph-info=su, the .su
    figures on the edges of the static call graph): the largest sum of frames along a call chain
    from the entry through its static callees.  Library callees (memcpy, memset, memmove, expf)
    have no .su: they are listed as external and measured by the emulator instead."""
    info = build_info(elf)
    nodes: dict = {}
    calls: dict[str, set] = {}
    for comp in COMPONENTS.values():
        d = info.build_dir / "CMakeFiles" / f"{comp}.dir"
        cis = sorted(d.rglob("*.ci"))
        if not cis:
            raise TargetError(f"no .ci call-graph files under {d} (build with -fcallgraph-info=su)")
        for ci in cis:
            n, e = _parse_ci(ci)
            for k, v in n.items():
                if v is not None or k not in nodes:
                    nodes[k] = v
            for a, b in e:
                calls.setdefault(a, set()).add(b)

    def worst(fn: str, seen: tuple) -> tuple[int, list, set, bool]:
        if fn in seen:
            raise TargetError(f"recursion through {fn}: no static stack bound")
        own = nodes.get(fn)
        if own is None:
            return 0, [], {fn}, True
        best, chain, ext, dyn = 0, [], set(), own[1] != "static"
        for callee in sorted(calls.get(fn, ())):
            b, c, e, d = worst(callee, seen + (fn,))
            ext |= e
            dyn |= d if nodes.get(callee) is not None else False
            if b > best or (b == best and not chain):
                best, chain = b, c
        return own[0] + best, [fn, *chain], ext, dyn

    rep = {}
    for key, fn in ENTRY_POINTS.items():
        total, chain, ext, dyn = worst(fn, ())
        tree = _callees(fn, calls)
        frames = {f: nodes[f][0] for f in tree if nodes.get(f) is not None}
        big = max(frames, key=frames.get)
        harness = nodes.get(HARNESS_ENTRIES[key])
        rep[key] = {"entry": fn, "chain": [c for c in chain if nodes.get(c) is not None],
                    "chain_bytes": total, "frames": frames, "largest_frame": [big, frames[big]],
                    "external_callees": sorted(e for e in ext if nodes.get(e) is None),
                    "harness_frame": harness[0] if harness else None, "dynamic": dyn}
    return rep


def _callees(fn: str, calls: dict) -> set:
    out, todo = {fn}, [fn]
    while todo:
        for c in calls.get(todo.pop(), ()):
            if c not in out:
                out.add(c)
                todo.append(c)
    return out


# --------------------------------------------------------------------------------------------
# emulator
# --------------------------------------------------------------------------------------------
