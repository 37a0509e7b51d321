"""Cross build for Cortex-M and instruction-counting emulation of the generated code.

build() generates the code and cross-compiles it with the GNU Arm toolchain
(firmware_module/target/CMakeLists.txt: the three components plus a bare-metal harness, linked for
the STM32F765's memory map).  size_report(), heap_symbols() and stack_report() read the build;
Emulator loads the ELF into unicorn (Cortex-M7 or M4 model), calls the harness entries on the
harness's static buffers and counts the instructions executed; bench_target() replays a recorded
closed loop through the emulator and the host build and compares them.

Instruction counts are exact counts of the Thumb instructions executed (UC_HOOK_CODE: a
conditional instruction inside an IT block whose condition fails is not counted).  The CPU share assumes one instruction per cycle at 216 MHz:
a rough figure, not a cycle count (the M7 dual-issues; flash wait states, FP divide and
square-root latencies and soft-float calls on the M4 cost more).
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import time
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

    count="code" (the default) counts with a UC_HOOK_CODE callback per instruction: unicorn calls
    it for every instruction executed, but not for a conditional instruction inside an IT block
    whose condition fails (the core still spends an issue slot on it).  count="block" uses one
    UC_HOOK_BLOCK callback per translated block and adds the block's instruction count, decoded
    once from its bytes: about 2-3x faster, and it includes those skipped IT slots, so it is
    slightly larger (12 of 175,000 instructions in an MPC solve; the tests bound the gap)."""

    PAINT = 0xA5

    def __init__(self, elf: Path, cpu: str | None = None, count: str = "code"):
        from elftools.elf.elffile import ELFFile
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
        self.uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        model = {"m7": "UC_CPU_ARM_CORTEX_M7", "m4": "UC_CPU_ARM_CORTEX_M4"}[cpu]
        self.cpu_model = model if hasattr(ac, model) else None
        if self.cpu_model:
            self.uc.ctl_set_cpu_model(getattr(ac, self.cpu_model))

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
        if count == "code":
            self.uc.hook_add(UC_HOOK_CODE, self._on_code)
        elif count == "block":
            self.uc.hook_add(UC_HOOK_BLOCK, self._on_block)
        else:
            raise ValueError(f"count: expected 'code' or 'block', got {count!r}")
        self.startup = self.call("emu_startup")        # the reset handler's .data copy, .bss zeroing, CPACR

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
        ac = self.ac
        fn = self.symbols[name][0] & ~1
        # paint the free RAM below the stack top, to find the high-water mark afterwards
        paint_len = min(self.ram_top - self.stack_floor, 64 * 1024)
        self.uc.mem_write(self.ram_top - paint_len, bytes([self.PAINT]) * paint_len)
        self.uc.reg_write(ac.UC_ARM_REG_SP, self.ram_top)
        self.uc.reg_write(ac.UC_ARM_REG_LR, HALT | 1)
        self._n = 0
        t0 = time.perf_counter()
        self.uc.emu_start(fn | 1, HALT, timeout=int(timeout_s * 1e6))
        dt = time.perf_counter() - t0
        pc = self.uc.reg_read(ac.UC_ARM_REG_PC)
        if pc & ~1 != HALT:
            raise TargetError(f"{name}: stopped at pc {pc:#x}, not at the return address (timeout or fault)")
        if self.uc.reg_read(ac.UC_ARM_REG_SP) != self.ram_top:
            raise TargetError(f"{name}: SP not restored on return")
        below = bytes(self.uc.mem_read(self.ram_top - paint_len, paint_len))
        used = paint_len - next((i for i, b in enumerate(below) if b != self.PAINT), paint_len)
        if used >= paint_len:
            raise TargetError(f"{name}: stack use reached the painted limit ({paint_len} B)")
        return CallResult(self._n, used, dt)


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
    """Largest differences between target and host results, and whether they are bit-identical."""

    def __init__(self):
        self.max_abs = 0.0
        self.max_rel = 0.0
        self.values = 0
        self.differing = 0
        self.int_mismatches = 0

    def add(self, target: np.ndarray, host: np.ndarray, floor: float = 1e-6):
        t, h = np.asarray(target, dtype=np.float64).ravel(), np.asarray(host, dtype=np.float64).ravel()
        d = np.abs(t - h)
        self.values += t.size
        self.differing += int(np.count_nonzero(t != h))
        if t.size:
            self.max_abs = max(self.max_abs, float(d.max()))
            self.max_rel = max(self.max_rel, float((d / np.maximum(np.abs(h), floor)).max()))

    def add_int(self, target: int, host: int):
        self.int_mismatches += int(target != host)

    def to_dict(self) -> dict:
        return {"values": self.values, "differing_values": self.differing, "max_abs": self.max_abs,
                "max_rel": self.max_rel, "status_or_count_mismatches": self.int_mismatches,
                "bit_identical": self.differing == 0 and self.int_mismatches == 0}


def record_loop(cfg, problem, gen_dir: Path, steps: int, trajectory: str = "square", spacing: float = 2.0,
                seed: int = 0) -> dict:
    """A closed loop in float (filter, MPC and planner on the host) on a committed trajectory, and
    the inputs each component saw: per step the filter's (dt, u, y, mask) and the MPC's (x_est,
    u_last, ref); the planner's first solve (from the initial state)."""
    from . import waypoints
    from .sim import closedloop as cl
    from .sim.plant import Plant
    from .sim.sensors import SensorModel

    wp = waypoints.builtin(trajectory, spacing)
    dt = 1.0 / cfg.mpc.rate
    rec = cl.fly(cfg, steps * dt, waypoints=wp, precision="float", record_qp=True, problem=problem,
                 gen_dir=gen_dir, seed=seed)
    # the filter's inputs, as fly() produced them: the same sensor model and seed on the true states
    sensors = SensorModel(seed=seed)
    u_hover = problem.model.u_hover
    kf_in = []
    for k in range(len(rec.t)):
        y, mask = sensors.measure(rec.x_true[k])
        kf_in.append((dt, (u_hover if k == 0 else rec.u[k - 1]).copy(), y, mask))
    # the planner's first problem in fly(): from the initial state and u_hover
    x0 = Plant(problem.model).x.copy()
    wp_all = cl.with_hold(wp, steps * dt + cfg.planner.horizon * cfg.mpc.sampling_time + 2.0)
    sel = cl._select_waypoints(wp_all, 0.0, cfg.planner.horizon * cfg.mpc.sampling_time,
                               cfg.planner.max_waypoints)
    plan_in = [(np.concatenate([x0, u_hover]), sel)]
    return {"kf": kf_in, "mpc": rec.qp_instances, "plan": plan_in, "record": rec, "waypoints": wp,
            "x_est": rec.x_est}


def replay(elf: Path, inputs: dict, kf_steps: int | None = None, mpc_steps: int | None = None,
           plan_solves: int | None = None, count: str = "code", progress=None) -> dict:
    """Run the recorded inputs through the emulated target and through the host build of the
    same generated code (both from a cold start, in the same order) and compare the results."""
    from .handles import KalmanFilter, Mpc, Planner

    tc = TargetComponents(elf, count=count)
    gen = build_info(elf).gen_dir
    out: dict = {"cpu": tc.emu.cpu, "cpu_model": tc.emu.cpu_model, "precision": tc.real, "count_mode": count}

    kf_in = inputs["kf"][:kf_steps] if kf_steps is not None else inputs["kf"]
    if kf_in:
        host = KalmanFilter(gen)
        st0 = tc.kf_init()
        diff, ins, stk, secs = Diff(), [], 0, 0.0
        diff.add_int(st0, 0)
        for dt, u, y, mask in kf_in:
            st, r = tc.kf_step(dt, u, y, mask)
            hs = host.step(dt, u, y, mask)
            diff.add_int(st, hs)
            tstate = tc.ffi.new("sp_kf_state *")
            tc.ffi.memmove(tstate, tc.kf_state_bytes(), tc.ffi.sizeof("sp_kf_state"))
            diff.add(_as_array(tc.ffi, tstate.x, tc.dtype), host.x)
            diff.add(_as_array(tc.ffi, tstate.P, tc.dtype), host.P)
            ins.append(r.instructions)
            stk = max(stk, r.stack_bytes)
            secs += r.seconds
            if progress:
                progress("kf")
        out["kf"] = {"steps": len(kf_in), "instructions": ins, "stack_bytes": stk, "emulation_s": secs,
                     "diff": diff.to_dict()}

    mpc_in = inputs["mpc"][:mpc_steps] if mpc_steps is not None else inputs["mpc"]
    if mpc_in:
        host = Mpc(gen)
        tc.mpc_init()
        diff, ins, its, stk, secs, stats = Diff(), [], [], 0, 0.0, []
        for x, u_last, ref in mpc_in:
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
            stk = max(stk, r.stack_bytes)
            secs += r.seconds
            if progress:
                progress("mpc")
        out["mpc"] = {"steps": len(mpc_in), "instructions": ins, "iterations": its, "statuses": stats,
                      "stack_bytes": stk, "emulation_s": secs, "diff": diff.to_dict()}

    plan_in = inputs["plan"][:plan_solves] if plan_solves is not None else inputs["plan"]
    if plan_in:
        host = Planner(gen)
        diff, ins, its, stk, secs, stats = Diff(), [], [], 0, 0.0, []
        for xi0, wp in plan_in:
            st, r = tc.plan_solve(xi0, wp)
            hs, hit = host.solve(xi0, wp)
            o = tc.plan_out()
            diff.add_int(st, hs)
            diff.add_int(o.iterations, hit)
            for name, ref in (("traj", host.traj), ("du", host.du), ("payload", host.payload),
                              ("ref", host.ref), ("weight", host.weight)):
                diff.add(_as_array(tc.ffi, getattr(o, name), tc.dtype), ref)
            ins.append(r.instructions)
            its.append(int(o.iterations))
            stats.append(int(st))
            stk = max(stk, r.stack_bytes)
            secs += r.seconds
            if progress:
                progress("plan")
        out["plan"] = {"solves": len(plan_in), "instructions": ins, "iterations": its, "statuses": stats,
                       "stack_bytes": stk, "emulation_s": secs, "diff": diff.to_dict()}
    return out


# --------------------------------------------------------------------------------------------
# benchmark
# --------------------------------------------------------------------------------------------

def cpu_share(instructions: float, rate_hz: float, f_cpu: float = F_CPU_HZ) -> float:
    """Fraction of the CPU at f_cpu for `instructions` per call at rate_hz, one instruction per cycle."""
    return instructions * rate_hz / f_cpu


def bench_target(cfg, out_dir: Path | None = None, steps: int = 200, trajectory: str = "square",
                 spacing: float = 2.0, progress: bool = True) -> dict:
    """Build the three images (M7 float, M7 double, M4 float), report sizes, heap symbols and
    stack; replay `steps` closed-loop steps (filter + MPC) and the first planner solve of the
    square at 2 s spacing in float on the emulated Cortex-M7, against the host float build."""
    import tempfile

    from . import generate
    from .handles import generate_and_load

    t_start = time.perf_counter()
    out_dir = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="sp_target_"))
    problem = generate.derive(cfg)
    gens = {p: generate_and_load(problem, p, out_dir / f"gen_{p}") for p in ("float", "double")}
    builds = {}
    for prec, cpu in (("float", "m7"), ("double", "m7"), ("float", "m4")):
        elf = build(prec, cpu, out_dir / f"{cpu}_{prec}", gen_dir=gens[prec])
        info = build_info(elf)
        builds[f"{cpu}_{prec}"] = {"build": info.to_dict(), "sizes": size_report(elf),
                                   "heap_symbols": heap_symbols(elf), "stack": stack_report(elf),
                                   "library_calls": undefined_references(elf)}
    inputs = record_loop(cfg, problem, gens["float"], steps, trajectory, spacing)
    bar = None
    if progress:
        try:
            from tqdm import tqdm
            bar = tqdm(total=2 * len(inputs["kf"]) + len(inputs["plan"]), desc="emulating (M7 float)",
                       unit="call", leave=False)
        except ImportError:
            bar = None
    m7 = Path(builds["m7_float"]["build"]["elf"])
    res = replay(m7, inputs, progress=(lambda _: bar.update(1)) if bar else None)
    if bar:
        bar.close()
    kf_i, mpc_i, pl_i = (np.array(res[k]["instructions"]) for k in ("kf", "mpc", "plan"))
    st7 = builds["m7_float"]["stack"]
    static_max = max(v["chain_bytes"] + (v["harness_frame"] or 0) for v in st7.values())
    measured = max(res[k]["stack_bytes"] for k in ("kf", "mpc", "plan"))
    out = {
        "config": cfg.name, "trajectory": f"{trajectory} (waypoint spacing {spacing:g} s)",
        "steps": len(kf_i), "cpu_model": res["cpu_model"], "f_cpu_hz": F_CPU_HZ,
        "kf_instructions": int(np.median(kf_i)), "kf_instructions_max": int(kf_i.max()),
        "mpc_instructions_median": int(np.median(mpc_i)), "mpc_instructions_max": int(mpc_i.max()),
        "mpc_iterations_max": int(max(res["mpc"]["iterations"])),
        "planner_instructions": int(pl_i.max()), "planner_iterations": res["plan"]["iterations"],
        "max_stack_bytes": max(static_max, measured),
        "stack_static_bytes": static_max, "stack_measured_bytes": measured,
        "cpu_share_loop_median": cpu_share(np.median(kf_i) + np.median(mpc_i), LOOP_HZ),
        "cpu_share_loop_max": cpu_share(kf_i.max() + mpc_i.max(), LOOP_HZ),
        "cpu_share_planner": cpu_share(pl_i.max(), PLANNER_HZ),
        "planner_ms_at_f_cpu": pl_i.max() / F_CPU_HZ * 1e3,
        "cpu_share_assumption": "one instruction per cycle at 216 MHz; loop (filter + MPC) at 100 Hz, planner at 1 Hz",
        "emulation_vs_host": {k: res[k]["diff"] for k in ("kf", "mpc", "plan")},
        "emulation_seconds": {k: round(res[k]["emulation_s"], 2) for k in ("kf", "mpc", "plan")},
        "sizes": {k: v["sizes"] for k, v in builds.items()},
        "stack": {k: v["stack"] for k, v in builds.items()},
        "heap_symbols": {k: v["heap_symbols"] for k, v in builds.items()},
        "library_calls": builds["m7_float"]["library_calls"],
        "build": {k: v["build"] for k, v in builds.items()},
        "seconds": round(time.perf_counter() - t_start, 1),
    }
    return out


def print_report(res: dict):
    print(f"Target report (config {res['config']}; {res['cpu_model']} emulated by unicorn; {res['trajectory']}, "
          f"{res['steps']} closed-loop steps in float)")
    print("\nbuilds:")
    for k, b in res["build"].items():
        ram = (f"RAM {b['ram_bytes'] // 1024} KB" +
               ("" if b["fits_device_ram"] else
                f" (emulation only: the image exceeds the STM32F765's 512 KB by {b['ram_overflow_bytes']} B)"))
        print(f"  {k:<10} {ram}, heap symbols: {', '.join(res['heap_symbols'][k]) or 'none'}")
    print("\nsizes [B] (object files: text = code + const tables; image: linked, --gc-sections):")
    print(f"  {'build':<10} {'component':<9} {'text':>8} {'rodata':>8} {'data':>6} {'bss':>8}")
    for k, s in res["sizes"].items():
        for comp in ("kf", "mpc", "plan", "harness", "image"):
            v = s[comp]
            print(f"  {k:<10} {comp:<9} {v['text']:8d} {v['rodata']:8d} {v['data']:6d} {v['bss']:8d}")
    print("\nstack [B] (static: .su frames summed along the deepest call chain; library callees not included):")
    for k, st in res["stack"].items():
        for comp, v in st.items():
            print(f"  {k:<10} {v['entry']:<14} chain {v['chain_bytes']:4d}  ({' > '.join(v['chain'])}); "
                  f"largest frame {v['largest_frame'][0]} {v['largest_frame'][1]}; external: "
                  f"{', '.join(v['external_callees']) or '-'}")
    print(f"  max stack: {res['max_stack_bytes']} B (static chain + harness {res['stack_static_bytes']}, "
          f"emulated high-water mark incl. libm/libc {res['stack_measured_bytes']})")
    print(f"\ninstructions ({res['cpu_share_assumption']}):")
    print(f"  filter step     {res['kf_instructions']:>10,d} (max {res['kf_instructions_max']:,d})")
    print(f"  MPC step        {res['mpc_instructions_median']:>10,d} median, {res['mpc_instructions_max']:,d} max "
          f"(active-set iterations up to {res['mpc_iterations_max']})")
    print(f"  planner solve   {res['planner_instructions']:>10,d} ({res['planner_ms_at_f_cpu']:.1f} ms; "
          f"iterations {res['planner_iterations']})")
    print(f"  CPU share: loop {100 * res['cpu_share_loop_median']:.2f} % median, "
          f"{100 * res['cpu_share_loop_max']:.2f} % worst; planner {100 * res['cpu_share_planner']:.2f} %")
    print("\nemulated target vs host (same generated float code):")
    for k, d in res["emulation_vs_host"].items():
        print(f"  {k:<5} {d['values']:>8d} values, {d['differing_values']} differ, max abs {d['max_abs']:.3g}, "
              f"max rel {d['max_rel']:.3g}, status/count mismatches {d['status_or_count_mismatches']}"
              f"{'  (bit-identical)' if d['bit_identical'] else ''}")
    print(f"\n({res['seconds']:.0f} s)")


def main(args) -> int:
    """`args.config`: TOML configuration (None: the default); `args.json`: write the result there."""
    from . import config as cfgmod
    cfg = cfgmod.load(getattr(args, "config", None))
    why = toolchain_missing()
    if why:
        print(f"error: {why}")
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
