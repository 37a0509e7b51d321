"""Cortex-M7/M4 builds of the generated code and their instruction-counting emulation.

build.py cross-compiles (host_tests/cortex_m/CMakeLists.txt with the GNU Arm toolchain); elf.py
reads the build (sizes, symbols, stack); emulator.py runs it instruction by instruction in
unicorn; replay.py replays recorded inputs through the target and the host build and compares
them; report.py is `python -m codegen bench target`."""
from .build import (CPUS, ENTRY_POINTS, F_CPU_HZ, FLASH_SIZE, LOOP_HZ, PLANNER_HZ, RAM_SIZE, ROOT,  # noqa: F401
                    STACK_RESERVE, TARGET_SRC,
                    Build, TargetError, build, build_info, toolchain_missing)
from .elf import heap_symbols, size_report, stack_report, undefined_references  # noqa: F401
from .emulator import CallResult, Emulator, TargetComponents  # noqa: F401
from .replay import (Diff, adversarial_mpc_instances, planner_at_cap, record_loop, record_stress,  # noqa: F401
                     replay)
from .report import bench_target, cpu_share, main, print_report, target_disagreements  # noqa: F401
