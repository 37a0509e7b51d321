"""Cross build for Cortex-M and instruction-counting emulation of the generated code.

build() generates the code and cross-compiles it with the GNU Arm toolchain
(firmware_module/target/CMakeLists.txt: the three components plus a bare-metal harness, linked for
the STM32F765's memory map).  size_report(), heap_symbols() and stack_report() read the build;
Emulator loads the ELF into unicorn (Cortex-M7 or M4 model), calls the harness entries on the
harness's static buffers and counts the instructions executed; bench_target() replays a recorded
closed loop through the emulator and the host build and compares them.

Instruction counts are exact counts of the Thumb instructions executed (UC_HOOK_CODE, with a
callback in C; a conditional instruction inside an IT block whose condition fails is not counted).
The CPU share assumes one instruction per cycle at 216 MHz: a rough figure, not a cycle count (the
M7 dual-issues; flash wait states, multi-cycle FP operations such as VDIV and the double-precision
VMLA, and the M4's soft-float double arithmetic inside expf cost more).

unicorn 2.1.x ignores the CPU model under UC_MODE_MCLASS (always a Cortex-M33, single-precision
FPU), so the emulator selects the Cortex-M7/M4 model in plain Thumb mode (see Emulator).
"""
from __future__ import annotations

import ctypes
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
FIRMWARE = ROOT / "firmware_module"
TARGET_SRC = FIRMWARE / "target"
TOOLCHAIN = FIRMWARE / "cmake" / "arm-none-eabi.cmake"

FLASH_BASE, FLASH_SIZE = 0x08000000, 2 * 1024 * 1024
RAM_BASE, RAM_SIZE = 0x20000000, 512 * 1024       # STM32F765
STACK_RESERVE = 8 * 1024
F_CPU_HZ = 216e6
LOOP_HZ, PLANNER_HZ = 100.0, 1.0
CPUS = {"m7": "Cortex-M7", "m4": "Cortex-M4"}
COMPONENTS = {"kf": "sp_kf", "mpc": "sp_mpc", "plan": "sp_plan", "harness": "sp_harness"}
ENTRY_POINTS = {"kf": "sp_kf_step", "mpc": "sp_mpc_solve", "plan": "sp_plan_solve"}
HARNESS_ENTRIES = {"kf": "emu_kf", "mpc": "emu_mpc", "plan": "emu_plan"}
HEAP_SYMBOLS = ("malloc", "calloc", "realloc", "free", "_sbrk", "_sbrk_r", "_malloc_r", "_calloc_r",
                "_realloc_r", "_free_r", "sbrk", "__malloc_av_", "_malloc_r_nano", "memalign", "aligned_alloc")
HALT = 0x00F00000          # return address of every emulated call (a mapped page of bkpt)


class TargetError(RuntimeError):
    pass


def toolchain_missing() -> str | None:
    """None when the cross toolchain and cmake are installed, else what is missing."""
    missing = [t for t in ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "cmake")
               if shutil.which(t) is None]
    if missing:
        return ("missing " + ", ".join(missing) +
                " (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi binutils-arm-none-eabi cmake)")
    if not TOOLCHAIN.exists():
        return f"{TOOLCHAIN} not found (the firmware_module directory is not next to the codegen package)"
    return None


def _run(cmd: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True)


def _size_arg(n: int) -> str:
    return f"{n // 1024}K" if n % 1024 == 0 else str(n)


# --------------------------------------------------------------------------------------------
# build
# --------------------------------------------------------------------------------------------

@dataclass
class Build:
    elf: Path
    build_dir: Path
    gen_dir: Path
    precision: str
    cpu: str
    ram_bytes: int                 # RAM length the image was linked for
    fits_device_ram: bool          # False: linked for an enlarged RAM, for emulation only
    ram_overflow_bytes: int = 0    # by how much the 512 KB link overflowed (when it did)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {"elf": str(self.elf), "build_dir": str(self.build_dir), "gen_dir": str(self.gen_dir),
                "precision": self.precision, "cpu": self.cpu, "ram_bytes": self.ram_bytes,
                "fits_device_ram": self.fits_device_ram, "ram_overflow_bytes": self.ram_overflow_bytes,
                "seconds": round(self.seconds, 2)}


def build_info(elf: Path) -> Build:
    """The Build record written next to an ELF by build()."""
    d = json.loads((Path(elf).parent / "sp_target.build.json").read_text())
    return Build(Path(d["elf"]), Path(d["build_dir"]), Path(d["gen_dir"]), d["precision"], d["cpu"],
                 d["ram_bytes"], d["fits_device_ram"], d["ram_overflow_bytes"], d["seconds"])


def _cmake_build(gen_dir: Path, cpu: str, build_dir: Path, ram: int) -> subprocess.CompletedProcess:
    conf = _run(["cmake", "-S", TARGET_SRC, "-B", build_dir, f"-DCMAKE_TOOLCHAIN_FILE={TOOLCHAIN}",
                 f"-DGEN_DIR={gen_dir}", f"-DSP_CPU={cpu}", f"-DSP_RAM_SIZE={_size_arg(ram)}",
                 f"-DSP_STACK_SIZE={_size_arg(STACK_RESERVE)}"])
    if conf.returncode != 0:
        raise TargetError(f"cmake configure failed ({build_dir}):\n{conf.stdout}\n{conf.stderr}")
    return _run(["cmake", "--build", build_dir])


def build(precision: str, cpu: str, out_dir: Path, *, cfg=None, gen_dir: Path | None = None,
          problem=None) -> Path:
    """Generate the code (into out_dir/gen unless gen_dir is given) and cross-build it for cpu
    ("m7" or "m4"; m4 takes float only) into out_dir/build.  Returns the ELF's path; build_info(elf)
    has the rest.  The image is linked for the STM32F765's 512 KB of RAM; when it does not fit
    (the double build: MPC warm start + planner workspace), it is linked again for a larger RAM,
    for emulation only, and the Build record says so."""
    if precision not in ("float", "double"):
        raise ValueError(f"precision: expected 'float' or 'double', got {precision!r}")
    if cpu not in CPUS:
        raise ValueError(f"cpu: expected one of {sorted(CPUS)}, got {cpu!r}")
    if cpu == "m4" and precision == "double":
        raise ValueError("the Cortex-M4's FPU (fpv4-sp-d16) is single precision: build float for m4")
    why = toolchain_missing()
    if why:
        raise TargetError(why)
    t0 = time.perf_counter()
    out_dir = Path(out_dir).resolve()
    if gen_dir is None:
        from . import config, generate
        from .handles import generate_and_load
        problem = problem or generate.derive(cfg or config.load_default())
        gen_dir = generate_and_load(problem, precision, out_dir / "gen")
    gen_dir = Path(gen_dir).resolve()
    build_dir = out_dir / "build"
    ram, overflow = RAM_SIZE, 0
    res = _cmake_build(gen_dir, cpu, build_dir, ram)
    if res.returncode != 0:
        m = re.search(r"region `RAM' overflowed by (\d+) bytes", res.stdout + res.stderr)
        if not m:
            raise TargetError(f"cross build failed ({build_dir}):\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}")
        overflow = int(m.group(1))
        need = RAM_SIZE + overflow
        ram = -(-need // (256 * 1024)) * 256 * 1024          # next multiple of 256 KB
        res = _cmake_build(gen_dir, cpu, build_dir, ram)
        if res.returncode != 0:
            raise TargetError(f"cross build failed ({build_dir}, RAM {ram} B):\n{res.stdout[-4000:]}\n{res.stderr[-4000:]}")
    elf = build_dir / "sp_target.elf"
    info = Build(elf, build_dir, gen_dir, precision, cpu, ram, overflow == 0, overflow,
                 time.perf_counter() - t0)
    (build_dir / "sp_target.build.json").write_text(json.dumps(info.to_dict(), indent=1) + "\n")
    return elf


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

@dataclass
class CallResult:
    instructions: int
    stack_bytes: int       # high-water mark below the initial SP (whole call, libraries included)
    seconds: float


# UC_HOOK_CODE callback in C: unicorn calls it once per instruction executed.  A Python callback
# does the same at about 1.5 M instructions/s; this one at about 100 M/s (a planner solve is
# ~10^8 instructions).  Built with the host C compiler, like the cffi handles.
_NATIVE_COUNTER_SRC = r"""
#include <stdint.h>
void sp_emu_count(void *uc, uint64_t address, uint32_t size, void *user);
void sp_emu_count(void *uc, uint64_t address, uint32_t size, void *user)
{
    (void)uc; (void)address; (void)size;
    ++*(uint64_t *)user;
}
"""
_native_lib = None


def _native_counter():
    """The compiled counting callback (ctypes library), or None when it cannot be built."""
    global _native_lib
    if _native_lib is None:
        from .cbuild import BUILD_CACHE, cc
        digest = hashlib.sha256(_NATIVE_COUNTER_SRC.encode()).hexdigest()[:12]
        lib = BUILD_CACHE / f"libsp_emu_count_{digest}.so"
        try:
            if not lib.exists():
                BUILD_CACHE.mkdir(parents=True, exist_ok=True)
                src = BUILD_CACHE / f"sp_emu_count_{digest}.{os.getpid()}.c"
                tmp = BUILD_CACHE / f"libsp_emu_count_{digest}.{os.getpid()}.tmp.so"
                src.write_text(_NATIVE_COUNTER_SRC)
                res = _run([cc(), "-O2", "-shared", "-fPIC", src, "-o", tmp])
                src.unlink()
                if res.returncode != 0:
                    raise OSError(res.stderr)
                os.replace(tmp, lib)
            _native_lib = ctypes.CDLL(str(lib))
        except OSError:
            _native_lib = False
    return _native_lib or None


def _uclib():
    """The ctypes handle on libunicorn that the Python binding uses (None if not found)."""
    try:
        from unicorn.unicorn_py3 import unicorn as m     # unicorn >= 2.1
        return m.uclib
    except (ImportError, AttributeError):
        try:
            from unicorn import unicorn as m
            return getattr(m, "_uc", None)
        except ImportError:
            return None


def _thumb_count(code: bytes) -> int:
    """Number of Thumb instructions in a straight run of code (32-bit encodings start with a
    halfword whose top five bits are 11101, 11110 or 11111)."""
    n, i = 0, 0
    while i + 1 < len(code):
        hw = code[i] | (code[i + 1] << 8)
        i += 4 if (hw >> 11) in (0b11101, 0b11110, 0b11111) else 2
        n += 1
    return n


class Emulator:
    """The target ELF in unicorn: a Cortex-M7 (or M4) with the FPU enabled, flash and RAM as
    linked, the harness's symbols for input and output.

    count="code" (the default) counts with a UC_HOOK_CODE callback, in C when the host compiler
    can build it (else in Python, 60x slower): unicorn calls it for every instruction executed,
    but not for a conditional instruction inside an IT block whose condition fails (the core
    still spends an issue slot on it).  count="block" uses one Python UC_HOOK_BLOCK callback per
    translated block and adds the block's instruction count, decoded once from its bytes: it
    includes those skipped IT slots, so it is slightly larger (12 of 175,000 instructions in an
    MPC solve, 0.2 % in a planner solve).  count="code-python" forces the Python callback."""

    PAINT = 0xA5

    def __init__(self, elf: Path, cpu: str | None = None, count: str = "code"):
        from elftools.elf.elffile import ELFFile
        import unicorn
        from unicorn import UC_ARCH_ARM, UC_MODE_MCLASS, UC_MODE_THUMB, UC_HOOK_BLOCK, UC_HOOK_CODE, Uc
        from unicorn import arm_const as ac

        self.elf = Path(elf)
        try:
            self.info = build_info(self.elf)
        except FileNotFoundError:
            self.info = None
        cpu = cpu or (self.info.cpu if self.info else "m7")
        self.cpu = cpu
        self.ac = ac
        model = {"m7": "UC_CPU_ARM_CORTEX_M7", "m4": "UC_CPU_ARM_CORTEX_M4"}[cpu]
        if not hasattr(ac, model):
            raise TargetError(f"this unicorn has no {model}")
        # UC_MODE_MCLASS with the model set first; unicorn 2.1.x ignores the model under
        # UC_MODE_MCLASS and always builds a Cortex-M33 (single-precision FPU: no vcvt.f64, no
        # double arithmetic).  Then the model is set in plain Thumb mode: qemu's cortex-m7/m4
        # models are M-profile by their own features (xPSR, CONTROL, MSP, Thumb only).
        self.uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        self.uc.ctl_set_cpu_model(getattr(ac, model))
        self.uc_mode = "UC_MODE_THUMB | UC_MODE_MCLASS"
        if self.uc.ctl_get_cpu_model() != getattr(ac, model):
            self.uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB)
            self.uc.ctl_set_cpu_model(getattr(ac, model))
            self.uc_mode = (f"UC_MODE_THUMB (UC_MODE_MCLASS would force the Cortex-M33 in unicorn "
                            f"{unicorn.__version__})")
            if self.uc.ctl_get_cpu_model() != getattr(ac, model):
                raise TargetError(f"unicorn did not take the CPU model {model}")
        self.cpu_model = model

        with open(self.elf, "rb") as fh:
            ef = ELFFile(fh)
            self.symbols = {}
            for s in ef.get_section_by_name(".symtab").iter_symbols():
                if s.name and s["st_info"]["type"] in ("STT_FUNC", "STT_OBJECT", "STT_NOTYPE"):
                    self.symbols.setdefault(s.name, (s["st_value"], s["st_size"]))
            segs = [(p["p_vaddr"], p["p_paddr"], p["p_memsz"], p.data()) for p in ef.iter_segments()
                    if p["p_type"] == "PT_LOAD"]
        self.ram_top = self.symbols["_estack"][0]
        ram_len = self.ram_top - RAM_BASE
        self.uc.mem_map(FLASH_BASE, FLASH_SIZE)
        self.uc.mem_map(RAM_BASE, -(-ram_len // 4096) * 4096)
        self.uc.mem_map(0xE000E000, 0x1000)          # stand-in for the SCS (unicorn has no NVIC/SCB)
        self.uc.mem_map(HALT, 0x1000)
        self.uc.mem_write(HALT, b"\x00\xbe" * 2048)  # bkpt #0
        for vaddr, paddr, memsz, data in segs:
            if memsz == 0:
                continue
            self.uc.mem_write(vaddr, data + bytes(memsz - len(data)))   # as after the startup code
            if paddr != vaddr and data:
                self.uc.mem_write(paddr, data)                         # the flash copy of .data
        # FPU: full access to cp10/cp11 (CPACR), FPEXC.EN
        self.uc.reg_write(ac.UC_ARM_REG_C1_C0_2, self.uc.reg_read(ac.UC_ARM_REG_C1_C0_2) | (0xF << 20))
        self.uc.reg_write(ac.UC_ARM_REG_FPEXC, 0x40000000)
        self.stack_floor = self.symbols["_ebss"][0]
        self.count_mode = count
        self._n = 0
        self._blocks: dict[tuple[int, int], int] = {}
        self._counter = ctypes.c_uint64(0)
        self._native = False
        if count == "code":
            self._native = self._hook_native(UC_HOOK_CODE)
            if not self._native:
                self.uc.hook_add(UC_HOOK_CODE, self._on_code)
        elif count == "code-python":
            self.uc.hook_add(UC_HOOK_CODE, self._on_code)
        elif count == "block":
            self.uc.hook_add(UC_HOOK_BLOCK, self._on_block)
        else:
            raise ValueError(f"count: expected 'code', 'code-python' or 'block', got {count!r}")
        self.counter = {"code": "UC_HOOK_CODE", "code-python": "UC_HOOK_CODE",
                        "block": "UC_HOOK_BLOCK"}[count] + (" (C callback)" if self._native else " (Python callback)")
        self.startup = self.call("emu_startup")        # the reset handler's .data copy, .bss zeroing, CPACR

    def _hook_native(self, hook_type: int) -> bool:
        lib, uclib = _native_counter(), _uclib()
        if lib is None or uclib is None:
            return False
        self._hook_handle = ctypes.c_size_t(0)
        st = uclib.uc_hook_add(self.uc._uch, ctypes.byref(self._hook_handle), hook_type,
                               ctypes.cast(lib.sp_emu_count, ctypes.c_void_p),
                               ctypes.cast(ctypes.byref(self._counter), ctypes.c_void_p),
                               ctypes.c_uint64(1), ctypes.c_uint64(0))
        return st == 0

    @property
    def native_counter(self) -> bool:
        """True when instructions are counted by the C callback (fast), False for Python's."""
        return self._native

    def _count(self) -> int:
        return int(self._counter.value) if self._native else self._n

    def _on_code(self, uc, address, size, user):
        self._n += 1

    def _on_block(self, uc, address, size, user):
        k = (address, size)
        n = self._blocks.get(k)
        if n is None:
            n = self._blocks[k] = _thumb_count(bytes(uc.mem_read(address, size)))
        self._n += n

    # -- memory by symbol ---------------------------------------------------------------------
    def addr(self, name: str) -> int:
        return self.symbols[name][0]

    def size(self, name: str) -> int:
        return self.symbols[name][1]

    def write(self, name: str, data: bytes, offset: int = 0):
        a, n = self.symbols[name]
        if offset + len(data) > n:
            raise ValueError(f"{name}: {len(data)} bytes at {offset} exceed its {n} bytes")
        self.uc.mem_write(a + offset, bytes(data))

    def read(self, name: str) -> bytes:
        a, n = self.symbols[name]
        return bytes(self.uc.mem_read(a, n))

    # -- calls ----------------------------------------------------------------------------------
    def call(self, name: str, timeout_s: float = 600.0) -> CallResult:
        """Call the function `name` (no arguments) with SP at the top of RAM and LR at the halt
        address; returns the instructions executed and the stack used."""
        from unicorn import UcError
        ac = self.ac
        fn = self.symbols[name][0] & ~1
        # paint the free RAM below the stack top, to find the high-water mark afterwards
        paint_len = min(self.ram_top - self.stack_floor, 64 * 1024)
        self.uc.mem_write(self.ram_top - paint_len, bytes([self.PAINT]) * paint_len)
        self.uc.reg_write(ac.UC_ARM_REG_SP, self.ram_top)
        self.uc.reg_write(ac.UC_ARM_REG_LR, HALT | 1)
        self._n = 0
        self._counter.value = 0
        t0 = time.perf_counter()
        try:
            self.uc.emu_start(fn | 1, HALT, timeout=int(timeout_s * 1e6))
        except UcError as exc:
            pc = self.uc.reg_read(ac.UC_ARM_REG_PC)
            raise TargetError(f"{name}: {exc} at pc {pc:#x}") from None
        dt = time.perf_counter() - t0
        pc = self.uc.reg_read(ac.UC_ARM_REG_PC)
        if pc & ~1 != HALT:
            raise TargetError(f"{name}: stopped at pc {pc:#x}, not at the return address (timeout or fault)")
        if self.uc.reg_read(ac.UC_ARM_REG_SP) != self.ram_top:
            raise TargetError(f"{name}: SP not restored on return")
        below = bytes(self.uc.mem_read(self.ram_top - paint_len, paint_len))
        used = len(below.lstrip(bytes([self.PAINT])))     # from the lowest byte the call wrote
        if used >= paint_len:
            raise TargetError(f"{name}: stack use reached the painted limit ({paint_len} B)")
        return CallResult(self._count(), used, dt)


class TargetComponents:
    """The three components on the emulator, with the same calls as the host handles.  Struct
    layouts come from the generated headers through cffi (the AAPCS layout of these structs is the
    host's: checked against the symbol sizes)."""

    def __init__(self, elf: Path, count: str = "code"):
        import cffi
        from .cbuild import cdef_of
        self.emu = Emulator(elf, count=count)
        gen = build_info(elf).gen_dir
        self.ffi = cffi.FFI()
        for h in ("sp_kf.h", "sp_mpc.h", "sp_plan.h"):
            self.ffi.cdef(cdef_of(gen / h))
        self.real = "double" if self.ffi.sizeof("sp_kf_real") == 8 else "float"
        self.dtype = np.float64 if self.real == "double" else np.float32
        for sym, typ in (("emu_kf_state", "sp_kf_state"), ("emu_kf_work", "sp_kf_workspace"),
                         ("emu_mpc_mem", "sp_mpc_memory"), ("emu_mpc_work", "sp_mpc_workspace"),
                         ("emu_mpc_out", "sp_mpc_output"), ("emu_plan_work", "sp_plan_workspace"),
                         ("emu_plan_out", "sp_plan_output")):
            if self.emu.size(sym) != self.ffi.sizeof(typ):
                raise TargetError(f"{sym}: {self.emu.size(sym)} B on the target, sizeof({typ}) = "
                                  f"{self.ffi.sizeof(typ)} on the host: layouts differ")
        self.N_mpc = len(self.ffi.new("sp_mpc_output *").traj) // 16 - 1
        self.N_plan = len(self.ffi.new("sp_plan_output *").weight) - 1
        self.max_wp = self.emu.size("emu_plan_wp") // (4 * self.ffi.sizeof("sp_plan_real"))

    def _arr(self, a) -> bytes:
        return np.ascontiguousarray(a, dtype=self.dtype).tobytes()

    def _int(self, name: str) -> int:
        return int(np.frombuffer(self.emu.read(name), dtype="<i4")[0])

    def _struct(self, sym: str, typ: str):
        buf = self.ffi.new(f"{typ} *")
        self.ffi.memmove(buf, self.emu.read(sym), self.ffi.sizeof(typ))
        return buf

    # -- filter ---------------------------------------------------------------------------------
    def kf_init(self) -> int:
        self.emu.call("emu_kf_init")
        return self._int("emu_kf_status")

    def kf_step(self, dt: float, u, y, mask: int) -> tuple[int, CallResult]:
        self.emu.write("emu_kf_dt", self._arr([dt]))
        self.emu.write("emu_kf_u", self._arr(u))
        self.emu.write("emu_kf_y", self._arr(y))
        self.emu.write("emu_kf_mask", np.array([mask], dtype="<u4").tobytes())
        r = self.emu.call("emu_kf")
        return self._int("emu_kf_status"), r

    def kf_state_bytes(self) -> bytes:
        return self.emu.read("emu_kf_state")

    # -- MPC ------------------------------------------------------------------------------------
    def mpc_init(self) -> int:
        self.emu.call("emu_mpc_init")
        return self._int("emu_mpc_status")

    def mpc_step(self, x, u_last, ref) -> tuple[int, CallResult]:
        self.emu.write("emu_mpc_x", self._arr(x))
        self.emu.write("emu_mpc_u_last", self._arr(u_last))
        self.emu.write("emu_mpc_ref", self._arr(np.asarray(ref).reshape(-1)))
        r = self.emu.call("emu_mpc")
        return self._int("emu_mpc_status"), r

    def mpc_out(self):
        return self._struct("emu_mpc_out", "sp_mpc_output")

    # -- planner --------------------------------------------------------------------------------
    def plan_solve(self, xi0, wp) -> tuple[int, CallResult]:
        wp = np.asarray(wp, dtype=float).reshape(-1, 4)
        if len(wp) > self.max_wp:
            raise ValueError(f"{len(wp)} waypoints, capacity {self.max_wp}")
        self.emu.write("emu_plan_xi0", self._arr(xi0))
        self.emu.write("emu_plan_wp", self._arr(wp.reshape(-1)))
        self.emu.write("emu_plan_n_wp", np.array([len(wp)], dtype="<i4").tobytes())
        r = self.emu.call("emu_plan")
        return self._int("emu_plan_status"), r

    def plan_out(self):
        return self._struct("emu_plan_out", "sp_plan_output")


# --------------------------------------------------------------------------------------------
# comparison with the host build and the closed-loop replay
# --------------------------------------------------------------------------------------------

def _as_array(ffi, cdata, dtype) -> np.ndarray:
    return np.frombuffer(ffi.buffer(cdata), dtype=dtype).astype(np.float64)


class Diff:
    """Largest differences between target and host results over a sequence of calls: absolute,
    normwise relative (per output array: max |target - host| / max |host|), how many values
    differ at all, and mismatches of statuses and iteration counts."""

    def __init__(self):
        self.max_abs = 0.0
        self.max_rel = 0.0
        self.values = 0
        self.differing = 0
        self.int_mismatches = 0

    def add(self, target: np.ndarray, host: np.ndarray):
        t, h = np.asarray(target, dtype=np.float64).ravel(), np.asarray(host, dtype=np.float64).ravel()
        self.values += t.size
        self.differing += int(np.count_nonzero(t != h))
        if t.size:
            d = float(np.abs(t - h).max())
            self.max_abs = max(self.max_abs, d)
            scale = float(np.abs(h).max())
            self.max_rel = max(self.max_rel, d / scale if scale > 0 else (0.0 if d == 0 else np.inf))

    def add_int(self, target: int, host: int):
        self.int_mismatches += int(target != host)

    def to_dict(self) -> dict:
        return {"values": self.values, "differing_values": self.differing, "max_abs": self.max_abs,
                "max_rel": self.max_rel, "status_or_count_mismatches": self.int_mismatches,
                "bit_identical": self.differing == 0 and self.int_mismatches == 0}


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance in units in the last place between two float32 (or float64) arrays of one sign."""
    it = np.int32 if a.dtype == np.float32 else np.int64
    return np.abs(a.view(it).astype(np.int64) - b.view(it).astype(np.int64))


@contextmanager
def _recording(cl):
    """Within this context, closedloop.fly's filter and planner record the arguments of every
    call (fly builds them from the module's names KalmanFilter and Planner)."""
    calls: dict[str, list] = {"kf": [], "plan": []}
    kf_cls, pl_cls = cl.KalmanFilter, cl.Planner

    class RecordingKf(kf_cls):
        def step(self, dt, u, y=None, mask=None):
            calls["kf"].append((float(dt), np.array(u, dtype=float),
                                None if y is None else np.array(y, dtype=float), mask))
            return super().step(dt, u, y, mask)

    class RecordingPlanner(pl_cls):
        def solve(self, xi0, waypoints):
            calls["plan"].append((np.array(xi0, dtype=float), np.array(waypoints, dtype=float).reshape(-1, 4)))
            return super().solve(xi0, waypoints)

    cl.KalmanFilter, cl.Planner = RecordingKf, RecordingPlanner
    try:
        yield calls
    finally:
        cl.KalmanFilter, cl.Planner = kf_cls, pl_cls


def record_loop(cfg, problem, gen_dir: Path, duration: float = 6.0, trajectory: str = "square",
                spacing: float = 2.0, seed: int = 0) -> dict:
    """A mission in float on the host (filter, MPC and planner in closed loop, codegen.sim.closedloop.fly)
    and the inputs each component was given: per 10 ms step the filter's (dt, u, y, mask) and the
    MPC's (x_est, u_last, ref), and every planner solve's (xi0, waypoints), once per second."""
    from . import waypoints
    from .sim import closedloop as cl

    wp = waypoints.builtin(trajectory, spacing)
    with _recording(cl) as calls:
        rec = cl.fly(cfg, duration, waypoints=wp, precision="float", record_qp=True, problem=problem,
                     gen_dir=gen_dir, seed=seed)
    return {"kf": calls["kf"], "mpc": rec.qp_instances, "plan": calls["plan"], "record": rec,
            "name": f"mission: {trajectory} at {spacing:g} s waypoint spacing, {duration:g} s, planner in the loop"}


def record_stress(cfg, problem, gen_dir: Path, duration: float = 6.0, trajectory: str = "square",
                  spacing: float = 2.0, seed: int = 0) -> dict:
    """The MPC's inputs when it tracks the waypoints directly (zero-order hold, 5 m steps, no
    planner: the loop of `python -m codegen bench mpc`): its tilt bounds become active and the
    active-set solver iterates, unlike in the mission, where the plan keeps the MPC unconstrained."""
    from . import waypoints
    from .sim import closedloop as cl

    wp = waypoints.builtin(trajectory, spacing)
    rec = cl.run(cfg, cl.step_reference(wp), duration, precision="float", record_qp=True, problem=problem,
                 gen_dir=gen_dir, seed=seed)
    return {"mpc": rec.qp_instances, "record": rec,
            "name": f"stress: MPC tracking the {trajectory} waypoints directly ({spacing:g} s spacing), {duration:g} s"}


def adversarial_mpc_instances(problem, n: int = 8) -> list:
    """The MPC's worst case for the work cap: 25 m/s against the 10 m/s bound, a 0.6 rad swing,
    commands far outside their bounds and the payload reference 50 m away, n times in a row
    (warm-started: the working set grows from call to call).  Every solve stops at a cap."""
    x = problem.model.x_hover.copy()
    x[5:8] = [25.0, -25.0, 15.0]
    x[3] = 0.6
    u = np.array([1.5, -1.5, 3.0 * problem.model.u_hover[2]])
    ref = np.tile(np.r_[50.0, 50.0, 10.0, 0.0, 0.0, u[2]], (problem.cfg.mpc.horizon, 1))
    return [(x, u, ref)] * n


def planner_at_cap(cfg, gen_float_elf_dir: Path, xi0, wp, cpu: str = "m7") -> dict:
    """Instructions of a planner solve at its iteration cap, extrapolated from two float builds
    capped at 2 and 4 iterations (every block stops at the cap there; an interior-point iteration
    costs the same every time): cost(cap) = cost(2) + (cap - 2) (cost(4) - cost(2)) / 2."""
    import dataclasses

    from . import generate
    from .handles import generate_and_load
    ins = {}
    for k in (2, 4):
        c = cfg.replace(planner=dataclasses.replace(cfg.planner, max_iterations=k))
        p = generate.derive(c)
        gen = generate_and_load(p, "float", gen_float_elf_dir / f"plan_cap{k}" / "gen")
        elf = build("float", cpu, gen_float_elf_dir / f"plan_cap{k}", gen_dir=gen)
        tc = TargetComponents(elf)
        st, r = tc.plan_solve(xi0, wp)
        o = tc.plan_out()
        if st != 1 or int(o.iterations) != k:
            raise TargetError(f"planner capped at {k}: status {st}, {int(o.iterations)} iterations (expected the cap)")
        ins[k] = r.instructions
    per_it = (ins[4] - ins[2]) / 2.0
    cap = cfg.planner.max_iterations
    return {"instructions_cap2": ins[2], "instructions_cap4": ins[4], "instructions_per_iteration": per_it,
            "max_iterations": cap, "instructions_at_cap": int(ins[2] + (cap - 2) * per_it)}


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"n": int(v.size), "median": float(np.median(v)), "max": float(v.max()), "min": float(v.min()),
            "mean": float(v.mean())}


def replay(elf: Path, inputs: dict, count: str = "code", progress=None) -> dict:
    """Run recorded inputs ({"kf": [(dt, u, y, mask)], "mpc": [(x, u_last, ref)], "plan": [(xi0, wp)]},
    any subset) through the emulated target and through the host build of the same generated
    code, both from a cold start and in order (the filter state and the MPC's warm start carry
    over between steps on both), and compare every output."""
    from .handles import KalmanFilter, Mpc, Planner

    tc = TargetComponents(elf, count=count)
    gen = build_info(elf).gen_dir
    out: dict = {"cpu": tc.emu.cpu, "cpu_model": tc.emu.cpu_model, "uc_mode": tc.emu.uc_mode,
                 "counter": tc.emu.counter, "precision": tc.real}
    tick = progress or (lambda _: None)

    if inputs.get("kf"):
        host = KalmanFilter(gen)
        diff, ins, stk, secs = Diff(), [], 0, 0.0
        diff.add_int(tc.kf_init(), 0)
        for dt, u, y, mask in inputs["kf"]:
            m = (3 if y is not None else 0) if mask is None else int(mask)
            st, r = tc.kf_step(dt, u, np.zeros(5) if y is None else y, m)
            diff.add_int(st, host.step(dt, u, y, m))
            ts = tc.ffi.new("sp_kf_state *")
            tc.ffi.memmove(ts, tc.kf_state_bytes(), tc.ffi.sizeof("sp_kf_state"))
            diff.add(_as_array(tc.ffi, ts.x, tc.dtype), host.x)
            diff.add(_as_array(tc.ffi, ts.P, tc.dtype), host.P)
            ins.append(r.instructions)
            stk, secs = max(stk, r.stack_bytes), secs + r.seconds
            tick("kf")
        out["kf"] = {"instructions": ins, "stats": _stats(ins), "stack_bytes": stk, "emulation_s": secs,
                     "diff": diff.to_dict()}

    if inputs.get("mpc"):
        host = Mpc(gen)
        diff, ins, its, stk, secs, stats = Diff(), [], [], 0, 0.0, []
        diff.add_int(tc.mpc_init(), 0)
        for x, u_last, ref in inputs["mpc"]:
            st, r = tc.mpc_step(x, u_last, ref)
            _, _, hs, hit = host.step(x, u_last, ref)
            o = tc.mpc_out()
            diff.add_int(st, hs)
            diff.add_int(o.iterations, hit)
            diff.add_int(o.n_active, host.out.n_active)
            diff.add(_as_array(tc.ffi, o.u_cmd, tc.dtype), host.u_cmd)
            diff.add(_as_array(tc.ffi, o.traj, tc.dtype), host.traj)
            ins.append(r.instructions)
            its.append(int(o.iterations))
            stats.append(int(st))
            stk, secs = max(stk, r.stack_bytes), secs + r.seconds
            tick("mpc")
        out["mpc"] = {"instructions": ins, "stats": _stats(ins), "iterations": its,
                      "iterations_max": max(its), "statuses": sorted(set(stats)), "stack_bytes": stk,
                      "emulation_s": secs, "diff": diff.to_dict()}

    if inputs.get("plan"):
        host = Planner(gen)
        diff, ins, its, stk, secs, stats = Diff(), [], [], 0, 0.0, []
        weight_ulp_max, weights_differing = 0, 0
        for xi0, wp in inputs["plan"]:
            st, r = tc.plan_solve(xi0, wp)
            hs, hit = host.solve(xi0, wp)
            o = tc.plan_out()
            diff.add_int(st, hs)
            diff.add_int(o.iterations, hit)
            for name, ref in (("traj", host.traj), ("du", host.du), ("payload", host.payload),
                              ("ref", host.ref), ("weight", host.weight)):
                diff.add(_as_array(tc.ffi, getattr(o, name), tc.dtype), ref)
            # the time weights are exp() values: how far the target's libm is from the host's
            w_ulp = _ulps(np.frombuffer(tc.ffi.buffer(o.weight), dtype=tc.dtype),
                          np.frombuffer(host.ffi.buffer(host.out.weight), dtype=host.dtype))
            weight_ulp_max = max(weight_ulp_max, int(w_ulp.max()))
            weights_differing += int(np.count_nonzero(w_ulp))
            ins.append(r.instructions)
            its.append(int(o.iterations))
            stats.append(int(st))
            stk, secs = max(stk, r.stack_bytes), secs + r.seconds
            tick("plan")
        out["plan"] = {"instructions": ins, "stats": _stats(ins), "iterations": its, "statuses": sorted(set(stats)),
                       "stack_bytes": stk, "emulation_s": secs,
                       "diff": {**diff.to_dict(), "weight_ulp_max": weight_ulp_max,
                                "weights_differing": weights_differing}}
    return out


# --------------------------------------------------------------------------------------------
# benchmark
# --------------------------------------------------------------------------------------------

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
        "planner_instructions": int(pl["max"]), "planner_instructions_median": int(pl["median"]),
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

    from . import generate
    from .handles import generate_and_load

    t_start = time.perf_counter()
    out_dir = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="sp_target_"))
    problem = generate.derive(cfg)
    gens = {p: generate_and_load(problem, p, out_dir / f"gen_{p}") for p in ("float", "double")}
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
        fig["mpc_cap_instructions_max"] = int(rc["mpc"]["stats"]["max"])
        fig["mpc_cap_statuses"] = rc["mpc"]["statuses"]
        fig["mpc_cap_ms_at_f_cpu"] = rc["mpc"]["stats"]["max"] / F_CPU_HZ * 1e3
        fig["cpu_share_loop_cap_max"] = cpu_share(rm["kf"]["stats"]["max"] + rc["mpc"]["stats"]["max"], LOOP_HZ)
        if key == "m7_float":
            hard = int(np.argmax(rm["plan"]["iterations"]))
            pc = planner_at_cap(cfg, out_dir / key, *mission["plan"][hard])
            fig["planner_cap"] = pc
            fig["planner_cap_ms_at_f_cpu"] = pc["instructions_at_cap"] / F_CPU_HZ * 1e3
        fig["stack_static_bytes"] = max(v["chain_bytes"] + (v["harness_frame"] or 0) for v in st.values())
        fig["max_stack_bytes"] = max(fig["stack_static_bytes"], fig["stack_measured_bytes"])
        per_build[key] = {"build": info.to_dict(), "sizes": size_report(elf), "heap_symbols": heap_symbols(elf),
                          "stack": st, "library_calls": undefined_references(elf), "figures": fig,
                          "cpu_model": rm["cpu_model"], "uc_mode": rm["uc_mode"], "counter": rm["counter"]}
    head_key = "m7_float" if "m7_float" in per_build else next(iter(per_build))
    head = per_build[head_key]
    out = {
        "config": cfg.name, "headline_build": head_key, "cpu_model": head["cpu_model"], "uc_mode": head["uc_mode"],
        "counter": head["counter"], "f_cpu_hz": F_CPU_HZ, "t_plan_s": cfg.planner.t_plan,
        "mission": mission["name"], "stress": stress["name"],
        "mission_steps": len(mission["kf"]), "planner_solves": len(mission["plan"]), "stress_steps": len(stress["mpc"]),
        **head["figures"],
        "cpu_share_assumption": ("one instruction per cycle at 216 MHz (instructions counted, not cycles); "
                                 "filter + MPC at 100 Hz, planner at 1 Hz"),
        "sizes": {k: v["sizes"] for k, v in per_build.items()},
        "stack": {k: v["stack"] for k, v in per_build.items()},
        "heap_symbols": {k: v["heap_symbols"] for k, v in per_build.items()},
        "library_calls": head["library_calls"],
        "build": {k: v["build"] for k, v in per_build.items()},
        "per_build": {k: v["figures"] for k, v in per_build.items()},
        "seconds": round(time.perf_counter() - t_start, 1),
    }
    return out


def print_report(res: dict):
    print(f"Target report (config {res['config']}; unicorn {res['cpu_model']} in {res['uc_mode']}; "
          f"instructions counted by {res['counter']})")
    print(f"  {res['mission']}: {res['mission_steps']} steps, {res['planner_solves']} planner solves")
    print(f"  {res['stress']}: {res['stress_steps']} steps")
    print("\nbuilds:")
    for k, b in res["build"].items():
        ram = (f"RAM {b['ram_bytes'] // 1024} KB" +
               ("" if b["fits_device_ram"] else
                f" (emulation only: the image exceeds the STM32F765's 512 KB by {b['ram_overflow_bytes']} B)"))
        print(f"  {k:<10} {ram}; heap symbols: {', '.join(res['heap_symbols'][k]) or 'none'}")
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
    print(f"\n({res['seconds']:.0f} s)")


def main(args) -> int:
    """`args.config`: TOML configuration (None: the default); `args.json`: write the result there."""
    from . import config as cfgmod
    cfg = cfgmod.load(getattr(args, "config", None))
    why = toolchain_missing()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    res = bench_target(cfg)
    print_report(res)
    path = getattr(args, "json", None)
    if path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(res, indent=1) + "\n")
        print(f"wrote {path}")
    return 0
