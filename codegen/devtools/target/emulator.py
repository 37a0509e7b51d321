"""Instruction-counting emulation of a Cortex-M build in unicorn (ELF loaded with pyelftools).

Instruction counts are exact counts of the Thumb instructions executed (UC_HOOK_CODE, with a
callback in C; a conditional instruction inside an IT block whose condition fails is not counted).
unicorn 2.1.x ignores the CPU model under UC_MODE_MCLASS (always a Cortex-M33, single-precision
FPU), so the emulator selects the Cortex-M7/M4 model in plain Thumb mode (see Emulator)."""
from __future__ import annotations

import ctypes
import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..._extras import check
from .build import FLASH_BASE, FLASH_SIZE, HALT, RAM_BASE, TargetError, _run, build_info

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
        from ...host.build import BUILD_CACHE, cc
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
        check("target", "elftools", "unicorn", what="the Cortex-M emulator")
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
        from ...host.build import cdef_of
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
