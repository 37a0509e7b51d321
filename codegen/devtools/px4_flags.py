"""The compiler flags PX4 builds a module with, transcribed from PX4-Autopilot's CMake files.

Two platforms: ``nuttx`` (a Cortex-M7 flight controller: px4_fmu-v6x / px4_fmu-v5x, GCC
arm-none-eabi) and ``sitl`` (px4_sitl on a Linux host, the host GCC).  Every group below names
the PX4 file and the commit it was read at (the search index of PX4/PX4-Autopilot; the flags are
written out here, not copied).  The index holds several undated versions of most files; each
citation is the newest version found, judged by content (the version of
cmake/px4_add_common_flags.cmake cited is the one of the native-Windows SITL work, PX4 PR #27297,
May 2026).  `OMITTED` lists what PX4 adds and this build cannot, with the reason.

How PX4 assembles a module's command line (CMake): CMAKE_<LANG>_FLAGS (the CPU flags of the
platform file), then CMAKE_<LANG>_FLAGS_<BUILD TYPE>, then the directory's compile options
(px4_add_common_flags, px4_os_add_flags), then the module target's own (px4_add_module), then
definitions and include directories.  `c_flags` / `cxx_flags` return them in that order.
"""
from __future__ import annotations

from dataclasses import dataclass

PX4_REPO = "PX4/PX4-Autopilot"
PLATFORMS = ("nuttx", "sitl")


@dataclass(frozen=True)
class Source:
    path: str
    commit: str
    what: str

    def cite(self) -> str:
        return f"{PX4_REPO}:{self.path}@{self.commit[:12]}"


SOURCES = {
    "common": Source("cmake/px4_add_common_flags.cmake", "6732e10601221556a171ebd34efca74627116add",
                     "px4_add_common_flags(): the flags of every PX4 target (GNU-like compilers)"),
    "common_before": Source("cmake/px4_add_common_flags.cmake", "b646f9bfbc5e7a0c4cc32b2a3ae2693391955ef5",
                            "the previous px4_add_common_flags(): -fno-exceptions, -fno-threadsafe-statics and "
                            "-Wbad-function-cast were still common flags there"),
    "module": Source("cmake/px4_add_module.cmake", "0b446b6929dfb2244462fa54b7d1bca8d39ef389",
                     "px4_add_module(): MODULE_NAME, PX4_MAIN, STACK_MAX (default STACK_MAIN, default 2048) "
                     "-> -Wframe-larger-than on NuttX only"),
    "top": Source("CMakeLists.txt", "6732e10601221556a171ebd34efca74627116add",
                  "build type (nuttx MinSizeRel, otherwise RelWithDebInfo), CMAKE_CXX_STANDARD 17, "
                  "CMAKE_C_STANDARD 11, posix CMAKE_POSITION_INDEPENDENT_CODE ON"),
    "nuttx_os": Source("platforms/nuttx/cmake/px4_impl_os.cmake", "b24a8675ba701545bb59b973cbc569b2e8c942f1",
                       "px4_os_add_flags() for NuttX"),
    "posix_os": Source("platforms/posix/cmake/px4_impl_os.cmake", "42d0abb114d5fba4dc56b775d817dd422b1c715b",
                       "px4_os_add_flags() for POSIX"),
    "cortex_m7": Source("platforms/nuttx/cmake/Platform/Generic-arm-none-eabi-gcc-cortex-m7.cmake",
                        "32ef8071c38661e182701bda85a44d66d8fa2115", "CPU flags of CONFIG_BOARD_ARCHITECTURE cortex-m7"),
    "toolchain": Source("platforms/nuttx/cmake/Toolchain-arm-none-eabi.cmake", "de39afdd313f24e62d6374897102aa8287d4ad35",
                        "the NuttX compilers: arm-none-eabi-gcc, arm-none-eabi-g++"),
    "fmu_v6x": Source("boards/px4/fmu-v6x/default.px4board", "2f491d68ba6353b1a09682593ad8ac9ad40c44ee",
                      "CONFIG_BOARD_TOOLCHAIN arm-none-eabi, CONFIG_BOARD_ARCHITECTURE cortex-m7"),
    "fmu_v5x": Source("boards/px4/fmu-v5x/default.px4board", "fc338e19970ce809e89687e2891215e04314917d",
                      "CONFIG_BOARD_TOOLCHAIN arm-none-eabi, CONFIG_BOARD_ARCHITECTURE cortex-m7 (as fmu-v6x)"),
    "sitl": Source("boards/px4/sitl/default.px4board", "db08c9d57c52b27a71dc61d5e7b961aa903bea63",
                   "px4_sitl: CONFIG_PLATFORM_POSIX, the host toolchain"),
    "visibility": Source("src/include/visibility.h", "1304f3aaf21d80b6568f131e8d589a82380fe0c9",
                         "the header every PX4 unit includes first (-include visibility.h)"),
}


@dataclass(frozen=True)
class FlagGroup:
    name: str
    flags: tuple[str, ...]
    source: str                 # key of SOURCES
    lang: str = "all"           # "all", "c" or "cxx"
    platforms: tuple[str, ...] = PLATFORMS
    note: str = ""

    def cite(self) -> str:
        return SOURCES[self.source].cite()


#: the placeholder for the path of the visibility.h stand-in (host_tests/px4_standin/visibility.h)
VISIBILITY = "<visibility.h>"
#: the placeholder for the module's STACK_MAX (read from its CMakeLists.txt)
STACK_MAX = "<STACK_MAX>"

GROUPS: tuple[FlagGroup, ...] = (
    # -- CMAKE_<LANG>_FLAGS: the CPU ---------------------------------------------------------------
    FlagGroup("cpu", ("-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard"), "cortex_m7",
              platforms=("nuttx",), note="fmu-v6x (STM32H7) and fmu-v5x (STM32F7) both select cortex-m7"),
    # -- CMAKE_<LANG>_FLAGS_<BUILD TYPE>: CMake's GNU defaults for the build type PX4 chooses ----------
    FlagGroup("optimization", ("-Os", "-DNDEBUG"), "top", platforms=("nuttx",),
              note="PX4_BUILD_TYPE MinSizeRel on nuttx; CMake's CMAKE_<LANG>_FLAGS_MINSIZEREL for GNU"),
    FlagGroup("optimization", ("-O2", "-g", "-DNDEBUG"), "top", platforms=("sitl",),
              note="PX4_BUILD_TYPE RelWithDebInfo elsewhere; CMake's CMAKE_<LANG>_FLAGS_RELWITHDEBINFO for GNU"),
    FlagGroup("standard", ("-std=gnu11",), "top", lang="c",
              note="CMAKE_C_STANDARD 11 with CMake's default extensions (ON)"),
    FlagGroup("standard", ("-std=gnu++17",), "top", lang="cxx",
              note="CMAKE_CXX_STANDARD 17 with CMake's default extensions (ON)"),
    FlagGroup("position independent", ("-fPIC",), "top", platforms=("sitl",),
              note="CMAKE_POSITION_INDEPENDENT_CODE ON on posix"),
    # -- px4_add_common_flags() ---------------------------------------------------------------------
    FlagGroup("debug", ("-g",), "common"),
    FlagGroup("optimization options", (
        "-fdata-sections", "-ffunction-sections", "-fomit-frame-pointer", "-fmerge-all-constants",
        "-fno-signed-zeros", "-fno-trapping-math", "-freciprocal-math", "-fno-math-errno",
        "-fno-strict-aliasing"), "common"),
    FlagGroup("visibility", ("-fvisibility=hidden", "-include", VISIBILITY), "common"),
    FlagGroup("warnings", (
        "-Wall", "-Wextra", "-Werror",
        "-Warray-bounds", "-Wcast-align", "-Wdisabled-optimization", "-Wdouble-promotion", "-Wfatal-errors",
        "-Wfloat-equal", "-Wformat-security", "-Winit-self", "-Wlogical-op", "-Wpointer-arith", "-Wshadow",
        "-Wuninitialized", "-Wunknown-pragmas", "-Wunused-variable",
        "-Wno-missing-field-initializers", "-Wno-missing-include-dirs", "-Wno-unused-parameter"), "common"),
    FlagGroup("GCC > 9.3", ("-Wno-stringop-truncation",), "common"),
    FlagGroup("GCC", ("-fno-builtin-printf", "-fno-strength-reduce", "-Wformat=1", "-Wunused-but-set-variable",
                      "-Wno-format-truncation"), "common"),
    FlagGroup("GCC, C++", ("-fcheck-new",), "common", lang="cxx"),
    FlagGroup("C", ("-fno-common", "-Wnested-externs", "-Wstrict-prototypes"), "common", lang="c"),
    FlagGroup("C++", ("-Wreorder", "-Wno-overloaded-virtual"), "common", lang="cxx"),
    FlagGroup("C++, not px4_sitl and not testing", ("-fno-rtti",), "common", lang="cxx", platforms=("nuttx",)),
    FlagGroup("definitions", ("-DCONFIG_ARCH_BOARD_PX4_FMU_V6X",), "common", platforms=("nuttx",),
              note="-DCONFIG_ARCH_BOARD_${PX4_BOARD_NAME} for px4_fmu-v6x"),
    FlagGroup("definitions", ("-DCONFIG_ARCH_BOARD_PX4_SITL",), "common", platforms=("sitl",),
              note="-DCONFIG_ARCH_BOARD_${PX4_BOARD_NAME} for px4_sitl"),
    FlagGroup("definitions", ("-D__STDC_FORMAT_MACROS",), "common"),
    FlagGroup("definitions", ("-D__CUSTOM_FILE_IO__",), "common", platforms=("sitl",)),
    # -- px4_os_add_flags() -------------------------------------------------------------------------
    FlagGroup("NuttX, C++", ("-nostdinc++", "-fno-sized-deallocation"), "nuttx_os", lang="cxx", platforms=("nuttx",),
              note="-nostdinc++: no libstdc++ header; PX4 offers NuttX's include/cxx C wrappers instead"),
    FlagGroup("NuttX, C++", ("-fno-exceptions", "-fno-threadsafe-statics"), "common_before", lang="cxx",
              platforms=("nuttx",),
              note="common flags in the version cited; the newest px4_add_common_flags no longer has them and the "
                   "index holds no version of the NuttX px4_os_add_flags that shows where they went"),
    FlagGroup("NuttX, C", ("-Wbad-function-cast",), "common_before", lang="c", platforms=("nuttx",),
              note="a common C flag before; now added per platform (posix: see below)"),
    FlagGroup("NuttX, definitions", ("-D__PX4_NUTTX",), "nuttx_os", platforms=("nuttx",)),
    FlagGroup("POSIX, definitions", ("-D__PX4_POSIX", "-Dnoreturn_function=__attribute__((noreturn))", "-D__PX4_LINUX"),
              "posix_os", platforms=("sitl",), note="-D__PX4_LINUX: a sitl board on Linux"),
    FlagGroup("POSIX, C", ("-Wbad-function-cast",), "posix_os", lang="c", platforms=("sitl",)),
    # -- px4_add_module() ---------------------------------------------------------------------------
    FlagGroup("module", ("-DPX4_MAIN=payload_mpc_app_main", '-DMODULE_NAME="payload_mpc"'), "module",
              note="MAIN payload_mpc (the module's CMakeLists.txt)"),
    FlagGroup("STACK_MAX", (f"-Wframe-larger-than={STACK_MAX}",), "module", platforms=("nuttx",),
              note="only if PX4_PLATFORM is nuttx"),
)

#: what PX4 adds and this build leaves out, with the reason
OMITTED: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("-fdiagnostics-color=always", "common", "colour codes in the diagnostics only; the build reads them", PLATFORMS),
    ("-D__CUSTOM_FILE_IO__", "common",
     "on NuttX it selects NuttX's own file I/O; newlib, the C library here in NuttX's place, then stops at "
     "<sys/custom_file.h> ('System-specific custom_file.h is missing')", ("nuttx",)),
    ("-D_SYS_CDEFS_H_ -D_SYS_REENT_H_", "nuttx_os",
     "skip the toolchain's <sys/cdefs.h> and <sys/reent.h> for NuttX's libc headers; with newlib's headers in "
     "their place <math.h> needs them", ("nuttx",)),
    ("NuttX include directories (nuttx/include, include/cxx, arch/...)", "nuttx_os",
     "NuttX is not here: newlib's C headers stand in for NuttX's; the PX4 API comes from host_tests/px4_standin",
     ("nuttx",)),
    ("-ffixed-r10 -finstrument-functions", "nuttx_os", "only with CONFIG_ARMV7M_STACKCHECK (the stackcheck boards)",
     ("nuttx",)),
    ("-DENABLE_LOCKSTEP_SCHEDULER", "top", "lockstep SITL only changes PX4's clock; no header of the module reads it",
     ("sitl",)),
)


#: not PX4's: what the C library standing in for NuttX's needs to declare what NuttX's declares
LIBC_STANDIN: dict[str, tuple[tuple[str, str], ...]] = {
    "nuttx": (("-D_POSIX_THREADS",
               "NuttX's libc declares the POSIX threads API (pthread_mutex_lock, ...: NuttX include/pthread.h); "
               "newlib's <pthread.h>, here in its place, declares it only with _POSIX_THREADS"),
              ("-D_POSIX_PRIORITY_SCHEDULING",
               "likewise sched_get_priority_max/min (NuttX include/sched.h), which the stand-in's tasks.h uses for "
               "SCHED_PRIORITY_DEFAULT as PX4's POSIX tasks.h does"),),
    "sitl": (),
}


def _selected(platform: str, lang: str) -> list[FlagGroup]:
    if platform not in PLATFORMS:
        raise ValueError(f"platform: expected one of {PLATFORMS}, got {platform!r}")
    return [g for g in GROUPS if platform in g.platforms and g.lang in ("all", lang)]


def flags(platform: str, lang: str, *, stack_max: int, visibility: str) -> list[str]:
    """The command-line flags (no sources, outputs or include directories) of one language ("c" or
    "cxx") of a module unit on `platform`, with the module's STACK_MAX and the path of the
    visibility.h stand-in filled in."""
    if lang not in ("c", "cxx"):
        raise ValueError(f"lang: expected 'c' or 'cxx', got {lang!r}")
    out: list[str] = []
    for g in _selected(platform, lang):
        for f in g.flags:
            out.append(f.replace(STACK_MAX, str(stack_max)).replace(VISIBILITY, visibility))
    out.extend(f for f, _ in LIBC_STANDIN[platform])
    return out


def c_flags(platform: str, *, stack_max: int, visibility: str) -> list[str]:
    return flags(platform, "c", stack_max=stack_max, visibility=visibility)


def cxx_flags(platform: str, *, stack_max: int, visibility: str) -> list[str]:
    return flags(platform, "cxx", stack_max=stack_max, visibility=visibility)


#: the compilers and binutils of each platform (nuttx: Toolchain-arm-none-eabi.cmake; sitl: the host's)
TOOLS = {
    "nuttx": {"c": "arm-none-eabi-gcc", "cxx": "arm-none-eabi-g++", "size": "arm-none-eabi-size",
              "nm": "arm-none-eabi-nm"},
    "sitl": {"c": "gcc", "cxx": "g++", "size": "size", "nm": "nm"},
}


def frame_check_applies(platform: str) -> bool:
    """Whether PX4 adds -Wframe-larger-than=STACK_MAX on this platform (px4_add_module: NuttX only)."""
    return any(STACK_MAX in f for g in _selected(platform, "c") for f in g.flags)


def citations(platform: str) -> list[dict]:
    """Every group of the platform with its flags and the PX4 file@commit it comes from (for reports)."""
    rows = []
    for g in GROUPS:
        if platform in g.platforms:
            rows.append({"group": g.name, "lang": g.lang, "flags": list(g.flags), "source": g.cite(),
                         **({"note": g.note} if g.note else {})})
    return rows


def omitted(platform: str) -> list[dict]:
    return [{"flags": f, "source": SOURCES[s].cite(), "reason": r} for f, s, r, p in OMITTED if platform in p]
