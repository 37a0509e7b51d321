"""`python -m codegen px4-build`: compile the PX4 module the way PX4 compiles it.

Every translation unit of the module payload_mpc (firmware_module/src/modules/payload_mpc: the
SRCS of its px4_add_module, i.e. PayloadMpc.cpp, the adapter and the generated C) is compiled with
the flags of PX4's build (codegen/devtools/px4_flags.py, each group cited to PX4's CMake files):

- ``nuttx``: arm-none-eabi-gcc/g++ for the Cortex-M7 of px4_fmu-v6x/v5x, with
  ``-Wframe-larger-than=STACK_MAX`` (STACK_MAX read from the module's CMakeLists.txt) as
  px4_add_module adds it on NuttX; under PX4's -Werror a larger frame fails the build;
- ``sitl``: the host gcc/g++ with px4_sitl's flags (no frame limit: PX4 adds none on POSIX).

Each unit is also compiled with ``-fstack-usage``; the report lists every function's frame (the
.su figure: the frame with the saved registers, a few bytes above the figure -Wframe-larger-than
compares), the largest frames, for nuttx the object sizes (text/data/bss, arm-none-eabi-size) and
``sizeof(PayloadMpc)`` on both (a probe unit defines an array of that many bytes; nm -S reads its
size).  Exit status 1 when a unit does not compile or a NuttX frame exceeds STACK_MAX, with the
function and its frame size on stderr.  The PX4 API comes from host_tests/px4_standin, the C
library from newlib (NuttX's own headers are not here: px4_flags.OMITTED says what that leaves out).
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from . import px4_flags

ROOT = Path(__file__).resolve().parents[2]          # the repository
FIRMWARE = ROOT / "firmware_module"
MODULE_DIR = FIRMWARE / "src" / "modules" / "payload_mpc"
MODULE_CMAKE = MODULE_DIR / "CMakeLists.txt"
STANDIN = ROOT / "host_tests" / "px4_standin"    # the PX4 API (a PX4 tree has the real headers)
VISIBILITY_H = STANDIN / "visibility.h"
PRECISIONS = ("float", "double")
#: the module class whose size the probe measures, and its header
MODULE_CLASS, MODULE_HEADER = "PayloadMpc", "PayloadMpc.hpp"
PROBE_SYMBOL = "sp_probe_sizeof_module"
#: px4_add_module's defaults (cmake/px4_add_module.cmake): STACK_MAIN 2048, STACK_MAX = STACK_MAIN
STACK_MAIN_DEFAULT = 2048
TOP_FRAMES = 5

_KEYWORDS = {"MODULE", "MAIN", "STACK", "STACK_MAIN", "STACK_MAX", "PRIORITY", "COMPILE_FLAGS", "LINK_FLAGS", "SRCS",
             "INCLUDES", "DEPENDS", "MODULE_CONFIG", "EXTERNAL", "DYNAMIC", "UNITY_BUILD", "NO_DAEMON"}


class Px4BuildError(RuntimeError):
    pass


# --------------------------------------------------------------------------------------------
# the module's CMakeLists.txt
# --------------------------------------------------------------------------------------------

@dataclass
class ModuleSpec:
    main: str
    stack_main: int
    stack_max: int
    stack_max_given: bool
    srcs: list[str]          # as written, ${VAR} unexpanded
    includes: list[str]
    variables: dict          # set(NAME value) of the file, as written


def _strip_comments(text: str) -> str:
    return "\n".join(line.split("#", 1)[0] for line in text.splitlines())


def parse_module_cmake(text: str) -> ModuleSpec:
    """The px4_add_module() call of a module's CMakeLists.txt: MAIN, STACK_MAIN, STACK_MAX (with
    px4_add_module's defaults: STACK_MAIN 2048, STACK_MAX = STACK_MAIN), SRCS and INCLUDES, and the
    file's set() variables."""
    body = _strip_comments(text)
    m = re.search(r"\bpx4_add_module\s*\((.*?)\)", body, re.S)
    if not m:
        raise Px4BuildError("no px4_add_module(...) call in the module's CMakeLists.txt")
    args: dict[str, list[str]] = {}
    key = None
    for tok in m.group(1).split():
        if tok in _KEYWORDS:
            key = tok
            args.setdefault(key, [])
        elif key is not None:
            args[key].append(tok)

    def one(name):
        v = args.get(name) or []
        return v[0] if v else None

    def integer(name, value):
        try:
            return int(value)
        except ValueError:
            raise Px4BuildError(f"px4_add_module {name} {value!r}: expected a number of bytes") from None

    main = one("MAIN")
    if main is None:
        raise Px4BuildError("px4_add_module without MAIN")
    stack_main = integer("STACK_MAIN", one("STACK_MAIN")) if one("STACK_MAIN") else STACK_MAIN_DEFAULT
    stack_max_given = one("STACK_MAX") is not None
    stack_max = integer("STACK_MAX", one("STACK_MAX")) if stack_max_given else stack_main
    variables = {}
    for vm in re.finditer(r"\bset\s*\(\s*(\w+)\s+([^\s)]+)", body):
        variables.setdefault(vm.group(1), vm.group(2))
    return ModuleSpec(main, stack_main, stack_max, stack_max_given, args.get("SRCS", []), args.get("INCLUDES", []),
                      variables)


def _expand(value: str, variables: dict, fixed: dict, depth: int = 0) -> str:
    if depth > 8:
        raise Px4BuildError(f"CMake variable expansion too deep: {value!r}")

    def repl(m):
        name = m.group(1)
        if name in fixed:
            return fixed[name]
        if name in variables:
            return _expand(variables[name], variables, fixed, depth + 1)
        raise Px4BuildError(f"${{{name}}} in the module's CMakeLists.txt: not set there")
    return re.sub(r"\$\{(\w+)\}", repl, value)


def module_units(spec: ModuleSpec, gen_dir: Path, module_dir: Path = MODULE_DIR) -> list[tuple[Path, str]]:
    """The module's translation units (the .c/.cpp of SRCS) as (path, kind), kind one of module,
    adapter, generated; ${SP_GEN} is the generated code being built."""
    fixed = {"CMAKE_CURRENT_LIST_DIR": str(module_dir), "CMAKE_CURRENT_SOURCE_DIR": str(module_dir),
             "SP_GEN": str(gen_dir)}
    units = []
    for raw in spec.srcs:
        p = Path(_expand(raw, spec.variables, fixed))
        p = (p if p.is_absolute() else module_dir / p).resolve()
        if p.suffix not in (".c", ".cpp", ".cc", ".cxx"):
            continue
        if not p.exists():
            raise Px4BuildError(f"{raw} (SRCS of {MODULE_CMAKE.name}): {p} does not exist")
        kind = ("generated" if p.is_relative_to(Path(gen_dir).resolve()) else
                "module" if p.is_relative_to(module_dir.resolve()) else
                "adapter" if p.is_relative_to((FIRMWARE / "adapter").resolve()) else "other")
        units.append((p, kind))
    return units


def module_includes(spec: ModuleSpec, gen_dir: Path, module_dir: Path = MODULE_DIR) -> list[Path]:
    fixed = {"CMAKE_CURRENT_LIST_DIR": str(module_dir), "CMAKE_CURRENT_SOURCE_DIR": str(module_dir),
             "SP_GEN": str(gen_dir)}
    incs = [Path(_expand(raw, spec.variables, fixed)) for raw in spec.includes]
    return [module_dir, *[(p if p.is_absolute() else module_dir / p).resolve() for p in incs], STANDIN]


# --------------------------------------------------------------------------------------------
# compiling one unit
# --------------------------------------------------------------------------------------------

@dataclass
class Frame:
    function: str
    bytes: int
    qualifier: str           # static, dynamic, dynamic,bounded (gcc -fstack-usage)
    file: str
    line: int


@dataclass
class Violation:
    function: str
    bytes: int               # the frame size -Wframe-larger-than compares
    limit: int
    file: str
    line: int


@dataclass
class UnitResult:
    source: str
    kind: str
    lang: str
    ok: bool
    frames: list[Frame] = field(default_factory=list)
    violations: list[Violation] = field(default_factory=list)
    error: str = ""
    sizes: dict | None = None        # text, data, bss [B] (nuttx)
    command: list[str] = field(default_factory=list)


_SU = re.compile(r"^(.*?):(\d+):(\d+):(.*)\t(\d+)\t(\S+)\s*$")
_IN_FUNCTION = re.compile(r"^(.*?): In [^']*'(.+)':\s*$")
_FRAME_DIAG = re.compile(r"^(.*?):(\d+):\d+: (?:error|warning): the frame size of (\d+) bytes is larger than "
                         r"(\d+) bytes")


def parse_su(text: str) -> list[Frame]:
    frames = []
    for line in text.splitlines():
        m = _SU.match(line)
        if m:
            name = m.group(4)
            if name.endswith(")") and "(" not in name:
                # gcc 12 writes the unit's static initializer "(static initializers for X.cpp)" cut
                # after the last '.', e.g. "cpp)"
                name = "(static initializers)"
            frames.append(Frame(name, int(m.group(5)), m.group(6), m.group(1), int(m.group(2))))
    return frames


def parse_frame_diagnostics(stderr: str) -> list[Violation]:
    """-Wframe-larger-than diagnostics of gcc, each with the function named in the 'In function'
    line before it."""
    out, current = [], "?"
    for line in stderr.splitlines():
        m = _IN_FUNCTION.match(line)
        if m:
            current = m.group(2)
            continue
        m = _FRAME_DIAG.match(line)
        if m:
            out.append(Violation(current, int(m.group(3)), int(m.group(4)), m.group(1), int(m.group(2))))
    return out


def _run(cmd) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True)


def lang_of(source: Path) -> str:
    return "c" if Path(source).suffix == ".c" else "cxx"


def unit_command(platform: str, source: Path, obj: Path, includes, stack_max: int, extra=()) -> list[str]:
    lang = lang_of(source)
    tools = px4_flags.TOOLS[platform]
    fl = px4_flags.flags(platform, lang, stack_max=stack_max, visibility=str(VISIBILITY_H))
    return [tools[lang], *fl, "-fstack-usage", *extra, *[f"-I{p}" for p in includes], "-c", str(source),
            "-o", str(obj)]


def object_sizes(platform: str, obj: Path) -> dict:
    res = _run([px4_flags.TOOLS[platform]["size"], "-B", obj])
    if res.returncode != 0:
        raise Px4BuildError(f"size {obj}: {res.stderr.strip()}")
    fields = res.stdout.strip().splitlines()[-1].split()
    return {"text": int(fields[0]), "data": int(fields[1]), "bss": int(fields[2])}


def compile_unit(platform: str, source: Path, obj: Path, includes, stack_max: int, kind: str = "other") -> UnitResult:
    """Compile one unit with PX4's flags (plus -fstack-usage).  When PX4's -Werror turns a frame
    above STACK_MAX into an error, the unit is compiled once more with that one error made a warning
    (-Wno-error=frame-larger-than=), to list every function over the limit and every frame
    (-Wfatal-errors stops at the first); the unit still counts as failed."""
    source, obj = Path(source), Path(obj)
    obj.parent.mkdir(parents=True, exist_ok=True)
    su = obj.with_suffix(".su")
    su.unlink(missing_ok=True)
    cmd = unit_command(platform, source, obj, includes, stack_max)
    res = _run(cmd)
    r = UnitResult(str(source), kind, lang_of(source), res.returncode == 0, command=cmd)
    if res.returncode != 0:
        r.violations = parse_frame_diagnostics(res.stderr)
        if not r.violations:
            r.error = res.stderr.strip()[-4000:]
            return r
        res = _run(unit_command(platform, source, obj, includes, stack_max, extra=("-Wno-error=frame-larger-than=",)))
        if res.returncode != 0:
            r.error = res.stderr.strip()[-4000:]
            return r
        r.violations = parse_frame_diagnostics(res.stderr)
    if su.exists():
        r.frames = sorted(parse_su(su.read_text()), key=lambda f: -f.bytes)
    if platform == "nuttx":
        r.sizes = object_sizes(platform, obj)
    return r


def sizeof_module(platform: str, out_dir: Path, includes, stack_max: int) -> int:
    """sizeof(PayloadMpc) as the platform's compiler lays it out: a probe unit (PX4's C++ flags)
    defines a byte array of that size; nm -S prints the array's size."""
    probe = Path(out_dir) / "sizeof_probe.cpp"
    probe.write_text(f'/* probe of python -m codegen px4-build: sizeof({MODULE_CLASS}) as an array size */\n'
                     f'#include "{MODULE_HEADER}"\n'
                     f'extern "C" const unsigned char {PROBE_SYMBOL}[sizeof({MODULE_CLASS})];\n'
                     f'extern "C" const unsigned char {PROBE_SYMBOL}[sizeof({MODULE_CLASS})] = {{0U}};\n')
    obj = probe.with_suffix(".o")
    res = _run(unit_command(platform, probe, obj, includes, stack_max))
    if res.returncode != 0:
        raise Px4BuildError(f"sizeof probe ({platform}) does not compile:\n{res.stderr.strip()[-3000:]}")
    nm = _run([px4_flags.TOOLS[platform]["nm"], "-S", "--defined-only", obj])
    for line in nm.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] == PROBE_SYMBOL:
            return int(parts[1], 16)
    raise Px4BuildError(f"sizeof probe ({platform}): {PROBE_SYMBOL} not in nm -S output:\n{nm.stdout}")


# --------------------------------------------------------------------------------------------
# one build: a platform and a precision
# --------------------------------------------------------------------------------------------

@dataclass
class BuildResult:
    platform: str
    precision: str
    gen_dir: str
    stack_max: int
    frame_check: bool        # PX4 adds -Wframe-larger-than on this platform
    units: list[UnitResult]
    sizeof_module: int | None
    seconds: float

    @property
    def violations(self) -> list[tuple[UnitResult, Violation]]:
        return [(u, v) for u in self.units for v in u.violations]

    @property
    def ok(self) -> bool:
        return all(u.ok for u in self.units)

    def frames(self) -> list[tuple[UnitResult, Frame]]:
        return sorted(((u, f) for u in self.units for f in u.frames), key=lambda uf: -uf[1].bytes)

    def to_dict(self) -> dict:
        units = []
        for u in self.units:
            d = asdict(u)
            d["source"] = _rel(u.source)
            for f in d["frames"] + d["violations"]:
                f["file"] = _rel(f["file"])
            units.append(d)
        sizes = {k: sum((u.sizes or {}).get(k, 0) for u in self.units) for k in ("text", "data", "bss")}
        return {"platform": self.platform, "precision": self.precision, "gen_dir": _rel(self.gen_dir),
                "stack_max": self.stack_max, "frame_check": self.frame_check, "ok": self.ok,
                "violations": [{"unit": _rel(u.source), **{**asdict(v), "file": _rel(v.file)}}
                               for u, v in self.violations],
                "largest_frames": [{"unit": _rel(u.source), "function": f.function, "bytes": f.bytes,
                                    "qualifier": f.qualifier} for u, f in self.frames()[:TOP_FRAMES]],
                "sizeof_module": self.sizeof_module, "module_class": MODULE_CLASS,
                "object_sizes_total": sizes if self.platform == "nuttx" else None,
                "units": units, "seconds": round(self.seconds, 2)}


def _rel(p) -> str:
    p = Path(p)
    try:
        return str(p.resolve().relative_to(ROOT))
    except ValueError:
        return str(p)


def toolchain_missing(platform: str) -> str | None:
    """None when the platform's compilers and binutils are installed, else what is missing."""
    tools = px4_flags.TOOLS[platform]
    absent = [t for t in tools.values() if shutil.which(t) is None]
    if not absent:
        return None
    pkg = ("gcc-arm-none-eabi libnewlib-arm-none-eabi" if platform == "nuttx" else "gcc g++ binutils")
    return f"missing {', '.join(absent)} (Debian: apt-get install {pkg})"


def build(platform: str, precision: str, gen_dir: Path, out_dir: Path, *, extra_sources=(),
          module_cmake: Path = MODULE_CMAKE) -> BuildResult:
    """Compile the module's units (and `extra_sources`, with the same flags) for one platform
    against the generated code in gen_dir (one precision) into out_dir."""
    if platform not in px4_flags.PLATFORMS:
        raise ValueError(f"platform: expected one of {px4_flags.PLATFORMS}, got {platform!r}")
    why = toolchain_missing(platform)
    if why:
        raise Px4BuildError(why)
    t0 = time.perf_counter()
    spec = parse_module_cmake(Path(module_cmake).read_text())
    gen_dir, out_dir = Path(gen_dir).resolve(), Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    module_dir = Path(module_cmake).resolve().parent
    units = module_units(spec, gen_dir, module_dir) + [(Path(s).resolve(), "extra") for s in extra_sources]
    includes = module_includes(spec, gen_dir, module_dir)
    results = [compile_unit(platform, src, out_dir / f"{i:02d}_{src.stem}.o", includes, spec.stack_max, kind)
               for i, (src, kind) in enumerate(units)]
    size = sizeof_module(platform, out_dir, includes, spec.stack_max)
    return BuildResult(platform, precision, str(gen_dir), spec.stack_max, px4_flags.frame_check_applies(platform),
                       results, size, time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------
# the command
# --------------------------------------------------------------------------------------------

def add_arguments(p) -> None:
    p.add_argument("--platform", choices=("nuttx", "sitl", "both"), default="both",
                   help="nuttx: arm-none-eabi for the Cortex-M7 (px4_fmu-v6x), with -Wframe-larger-than=STACK_MAX; "
                        "sitl: the host compiler with px4_sitl's flags (default both)")
    p.add_argument("--precision", choices=("float", "double", "both"), default="both",
                   help="generated code built into the module (default both; a flight controller runs float)")
    p.add_argument("--gen", type=Path, default=None, metavar="DIR",
                   help="generated code to build: DIR/float and DIR/double (the layout of generate --precision "
                        "both, e.g. generated/); default: render the configuration into OUT/gen")
    p.add_argument("--out", type=Path, default=None, help="build directory (default: a temporary one)")
    p.add_argument("--extra", type=Path, action="append", default=[], metavar="FILE",
                   help="also compile FILE with the module's flags (a check of the check)")
    p.add_argument("--json", type=Path, default=None, help="write the report as JSON")


def _gen_dirs(args, out: Path, precisions, cfg_loader) -> dict:
    if args.gen is not None:
        dirs = {p: Path(args.gen) / p for p in precisions}
        for p, d in dirs.items():
            if not (d / "sp_kf.h").exists():
                raise Px4BuildError(f"--gen {args.gen}: no generated code in {d} (run python -m codegen generate "
                                    f"--out {args.gen} --precision both)")
        return dirs
    from ..generator import derive, render_to_dir
    problem = derive(cfg_loader())
    return {p: render_to_dir(problem, p, out / "gen" / p) for p in precisions}


def run(args, cfg_loader) -> dict:
    if not MODULE_CMAKE.exists() or not VISIBILITY_H.exists():
        raise Px4BuildError(f"{MODULE_CMAKE} not found: px4-build needs a source checkout of the repository "
                            "(firmware_module/ and host_tests/ next to codegen/); an installed wheel does not ship them")
    platforms = px4_flags.PLATFORMS if args.platform == "both" else (args.platform,)
    precisions = PRECISIONS if args.precision == "both" else (args.precision,)
    for plat in platforms:
        why = toolchain_missing(plat)
        if why:
            raise Px4BuildError(f"{plat}: {why}")
    with tempfile.TemporaryDirectory(prefix="px4-build-") as tmp:
        out = Path(args.out).resolve() if args.out is not None else Path(tmp)
        gen = _gen_dirs(args, out, precisions, cfg_loader)
        builds = [build(plat, prec, gen[prec], out / f"{plat}-{prec}", extra_sources=args.extra)
                  for plat in platforms for prec in precisions]
        report = {"module_cmake": _rel(MODULE_CMAKE), "stack_max": builds[0].stack_max,
                  "ok": all(b.ok for b in builds),
                  "flags": {plat: {"c": px4_flags.c_flags(plat, stack_max=builds[0].stack_max, visibility="visibility.h"),
                                   "cxx": px4_flags.cxx_flags(plat, stack_max=builds[0].stack_max,
                                                              visibility="visibility.h"),
                                   "groups": px4_flags.citations(plat), "omitted": px4_flags.omitted(plat)}
                            for plat in platforms},
                  "builds": [b.to_dict() for b in builds]}
        return report


def summary(report: dict) -> str:
    lines = [f"STACK_MAX {report['stack_max']} B ({report['module_cmake']})"]
    for b in report["builds"]:
        head = f"{b['platform']}/{b['precision']}: {'ok' if b['ok'] else 'FAILED'}"
        if b["sizeof_module"] is not None:
            head += f", sizeof({b['module_class']}) = {b['sizeof_module']} B"
        if b["object_sizes_total"]:
            s = b["object_sizes_total"]
            head += f", objects text {s['text']} B data {s['data']} B bss {s['bss']} B"
        head += "" if b["frame_check"] else " (no frame limit: PX4 adds -Wframe-larger-than on NuttX only)"
        lines.append(head)
        for f in b["largest_frames"]:
            lines.append(f"    {f['bytes']:6d} B  {f['function']}  ({Path(f['unit']).name})")
    return "\n".join(lines)


def failures(report: dict) -> list[str]:
    out = []
    for b in report["builds"]:
        tag = f"{b['platform']}/{b['precision']}"
        for v in b["violations"]:
            out.append(f"{tag}: {v['function']}: frame {v['bytes']} B > STACK_MAX {v['limit']} B "
                       f"({v['file']}:{v['line']})")
        for u in b["units"]:
            if u["error"]:
                out.append(f"{tag}: {u['source']} does not compile:\n{u['error']}")
    return out


def main(args, cfg_loader) -> int:
    try:
        report = run(args, cfg_loader)
    except Px4BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(summary(report))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    bad = failures(report)
    for line in bad:
        print(f"error: {line}", file=sys.stderr)
    return 0 if report["ok"] else 1
