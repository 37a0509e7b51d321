"""Host build of generated C: compile to a shared library with the project's strict flags and
load it through cffi (ABI mode).  The cffi declarations are the public headers run through the
C preprocessor, so they cannot drift from the generated code.

SP_SANITIZE=1 in the environment builds every shared library with AddressSanitizer and
UndefinedBehaviorSanitizer (any report aborts).  The Python process must then load the ASan
runtime first: `LD_PRELOAD="$(gcc -print-file-name=libasan.so) $(gcc -print-file-name=libstdc++.so)" ASAN_OPTIONS=detect_leaks=0`
(see `.ci/run`, which runs the whole suite once this way)."""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import cffi

# compiled libraries are cached here by the hash of their sources
BUILD_CACHE = Path(tempfile.gettempdir()) / "sp_codegen_build"

STRICT_FLAGS = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wconversion", "-Wdouble-promotion", "-Werror"]
SANITIZE_FLAGS = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g"]


def sanitize_flags() -> list[str]:
    """The sanitizer flags when SP_SANITIZE=1 is set, else none."""
    v = os.environ.get("SP_SANITIZE", "")
    if v not in ("", "0", "1"):
        raise ValueError(f"SP_SANITIZE: expected 0 or 1, got {v!r}")
    return SANITIZE_FLAGS if v == "1" else []


def cc() -> str:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or "cc"


def flags_refused(flags: list[str]) -> str | None:
    """Why the host C compiler refuses these flags (tried on a one-line unit), or None."""
    try:
        res = subprocess.run([cc(), *flags, "-x", "c", "-c", "-", "-o", os.devnull],
                             input="int sp_probe;\n", capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot run the C compiler {cc()} ({exc})"
    if res.returncode != 0:
        why = next((ln.strip() for ln in res.stderr.splitlines() if "error" in ln), res.stderr.strip()[:200])
        return f"the C compiler {cc()} refuses it ({why})"
    return None


def compile_shared(sources: list[Path], out: Path, extra_flags: list[str] | None = None,
                   opt: str = "-O2") -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc(), *STRICT_FLAGS, opt, "-fPIC", "-shared", *sanitize_flags(), *(extra_flags or []),
           *[str(s) for s in sources], "-o", str(out), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"compilation failed: {' '.join(cmd)}\n{res.stderr}")
    return out


def compile_object(source: Path, out: Path, extra_flags: list[str] | None = None) -> subprocess.CompletedProcess:
    cmd = [cc(), *STRICT_FLAGS, "-O2", "-c", *(extra_flags or []), str(source), "-o", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True)


def cdef_of(header: Path) -> str:
    """The header's declarations with macros expanded and preprocessor lines removed."""
    res = subprocess.run([cc(), "-E", "-P", str(header)], capture_output=True, text=True, check=True)
    return res.stdout


_LOCAL_INCLUDE = re.compile(r'^\s*#\s*include\s*"([^"]+)"', re.M)


def local_sources(source: Path) -> list[Path]:
    """source and every file it includes with #include "..." from its own directory, recursively
    (the generated headers and verbatim helpers a component's .c pulls in), each once, in order."""
    seen: list[Path] = []
    todo = [Path(source)]
    while todo:
        f = todo.pop(0)
        if f in seen or not f.is_file():
            continue
        seen.append(f)
        todo.extend(f.parent / name for name in _LOCAL_INCLUDE.findall(f.read_text()))
    return seen


class Loaded:
    """A generated component compiled and loaded: .ffi and .lib."""

    def __init__(self, gen_dir: Path, component: str, build_dir: Path | None = None, opt: str = "-O2"):
        gen_dir = Path(gen_dir)
        header = gen_dir / f"{component}.h"
        sources = [gen_dir / f"{component}.c"]
        flags = " ".join([opt, *sanitize_flags()])
        # the hash covers every file the .c includes from gen_dir, not only the .c and its header
        hashed = [header, *[f for src in sources for f in local_sources(src) if f != header]]
        digest = hashlib.sha256(b"".join(f.read_bytes() for f in hashed) + flags.encode()).hexdigest()[:16]
        build_dir = Path(build_dir) if build_dir else BUILD_CACHE
        lib_path = build_dir / f"lib{component}_{digest}.so"
        if not lib_path.exists():
            # build under a private name, then rename: concurrent processes never see a partial file
            tmp = lib_path.with_name(f"{lib_path.stem}.{os.getpid()}.tmp.so")
            compile_shared(sources, tmp, opt=opt.split()[0], extra_flags=opt.split()[1:])
            os.replace(tmp, lib_path)
        self.ffi = cffi.FFI()
        self.ffi.cdef(cdef_of(header))
        self.lib = self.ffi.dlopen(str(lib_path))
        self.path = lib_path
