"""Cross build of the generated code for Cortex-M (host_tests/cortex_m/CMakeLists.txt with the
GNU Arm toolchain: the three components plus a bare-metal harness, linked for the STM32F765).

Instruction counts and the emulator: emulator.py; ELF sizes, symbols, stack: elf.py."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path


ROOT = Path(__file__).resolve().parents[3]   # the repository
TARGET_SRC = ROOT / "host_tests" / "cortex_m"
TOOLCHAIN = TARGET_SRC / "arm-none-eabi.cmake"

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
    """None when the sources (a checkout), the cross toolchain and cmake are there, else what is missing."""
    if not TOOLCHAIN.exists():
        return (f"{TOOLCHAIN} not found: the target build needs a source checkout of the repository "
                "(host_tests/cortex_m/ next to codegen/); an installed wheel does not ship it")
    missing = [t for t in ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "cmake")
               if shutil.which(t) is None]
    if missing:
        return ("missing " + ", ".join(missing) +
                " (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi binutils-arm-none-eabi cmake)")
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
        from ... import generator
        from ...generator import config
        from ...generator import render_to_dir
        problem = problem or generator.derive(cfg or config.load_default())
        gen_dir = render_to_dir(problem, precision, out_dir / "gen")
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
