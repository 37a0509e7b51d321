"""Static analysis in CI: cppcheck and clang-tidy (Debian) over the generated code (float, the
flight-controller build), the adapter and the PX4 module class, clean.

Checks chosen:
- cppcheck: --enable=warning,performance,portability (style is left to the compilers' -Wall
  -Wextra -Wconversion -pedantic, which already run with -Werror).
- clang-tidy: clang-analyzer-* (path-sensitive: null dereferences, uninitialized reads, dead
  stores), bugprone-*, cert-*, misc-redundant-expression, readability-misleading-indentation;
  without bugprone-easily-swappable-parameters (the APIs take several arrays of one type by
  design) and bugprone-implicit-widening-of-multiplication-result (every index is a product of
  compile-time dimensions far below 2^31)."""
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FW = ROOT / "firmware_module"
TIDY_CHECKS = ("-*,clang-analyzer-*,bugprone-*,-bugprone-easily-swappable-parameters,"
               "-bugprone-implicit-widening-of-multiplication-result,cert-*,misc-redundant-expression,"
               "readability-misleading-indentation")


def tool(name):
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is required (apt-get install -y cppcheck clang-tidy)")
    return path


def c_sources(gen):
    return [gen / "sp_kf.c", gen / "sp_mpc.c", gen / "sp_plan.c", FW / "adapter" / "sp_adapter.c"]


def test_cppcheck_clean(gen_dirs):
    gen = gen_dirs["float"]
    res = subprocess.run([tool("cppcheck"), "--enable=warning,performance,portability", "--std=c99", "--error-exitcode=1",
                          "--quiet", "-I", str(gen), "-I", str(FW / "adapter"), *map(str, c_sources(gen))],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    res = subprocess.run([tool("cppcheck"), "--enable=warning,performance,portability", "--std=c++17", "--language=c++",
                          "--error-exitcode=1", "--quiet", "-I", str(FW / "px4_stub"), "-I", str(FW / "adapter"),
                          "-I", str(gen), str(FW / "src" / "modules" / "payload_mpc" / "PayloadMpc.cpp")],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_clang_tidy_clean(gen_dirs):
    gen = gen_dirs["float"]
    res = subprocess.run([tool("clang-tidy"), "--quiet", f"-checks={TIDY_CHECKS}", "-warnings-as-errors=*",
                          *map(str, c_sources(gen)), "--", "-std=c99", "-I", str(gen), "-I", str(FW / "adapter")],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
    res = subprocess.run([tool("clang-tidy"), "--quiet", f"-checks={TIDY_CHECKS}", "-warnings-as-errors=*",
                          str(FW / "src" / "modules" / "payload_mpc" / "PayloadMpc.cpp"), "--", "-std=c++17",
                          "-I", str(FW / "px4_stub"), "-I", str(FW / "adapter"), "-I", str(gen)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
