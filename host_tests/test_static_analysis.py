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

import os

import pytest

#: not in the quick tier (python -m pytest -m 'not slow'): cppcheck and clang-tidy over the generated code, the adapter and the module
pytestmark = [pytest.mark.slow, pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1", reason="runs nothing the sanitized pass instruments (cross builds, static analysis, its own programs): the plain pass runs it")]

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


def cppcheck(files, *includes, cxx=False):
    # C++ (the module): MODULE_NAME as px4_add_module defines it; __CPPCHECK__ selects the one
    # configuration cppcheck can preprocess (px4_standin param.h), inline suppressions on
    lang = (["--std=c++17", "--language=c++", "--inline-suppr", "-D__CPPCHECK__", '-DMODULE_NAME="payload_mpc"']
            if cxx else ["--std=c99"])
    return subprocess.run([tool("cppcheck"), "--enable=warning,performance,portability", *lang, "--error-exitcode=1",
                           "--quiet", *(a for i in includes for a in ("-I", str(i))), *map(str, files)],
                          capture_output=True, text=True)


def clang_tidy(files, *includes, cxx=False):
    return subprocess.run([tool("clang-tidy"), "--quiet", f"-checks={TIDY_CHECKS}", "-warnings-as-errors=*",
                           *map(str, files), "--", *(["-std=c++17", '-DMODULE_NAME="payload_mpc"'] if cxx else ["-std=c99"]),
                           *(a for i in includes for a in ("-I", str(i)))], capture_output=True, text=True)


def test_cppcheck_clean(gen_dirs):
    gen = gen_dirs["float"]
    res = cppcheck(c_sources(gen), gen, FW / "adapter")
    assert res.returncode == 0, res.stdout + res.stderr
    res = cppcheck([FW / "src" / "modules" / "payload_mpc" / "PayloadMpc.cpp"], ROOT / "host_tests" / "px4_standin", FW / "adapter", gen,
                   cxx=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_clang_tidy_clean(gen_dirs):
    gen = gen_dirs["float"]
    res = clang_tidy(c_sources(gen), gen, FW / "adapter")
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
    res = clang_tidy([FW / "src" / "modules" / "payload_mpc" / "PayloadMpc.cpp"], ROOT / "host_tests" / "px4_standin", FW / "adapter", gen,
                     cxx=True)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]


# A file with the kinds of bug the checks are there for: a NULL dereference on a path (analyzer) and a
# read past an array (cppcheck); the same invocations must reject it, so a check list or flag that
# silently enables nothing fails here instead of passing above.
CANARY = """
#include <stddef.h>
int sp_canary(int n);
int sp_canary(int n)
{
    int a[4] = {1, 2, 3, 4};
    int *p = NULL;
    if (n > 2) {
        p = &a[0];
    }
    return *p + a[4];
}
"""


@pytest.mark.parametrize("analyzer, finding", [(cppcheck, "arrayIndexOutOfBounds"),
                                               (clang_tidy, "clang-analyzer-core.NullDereference")])
def test_the_checks_catch_a_planted_bug(tmp_path, analyzer, finding):
    for ext, cxx in ((".c", False), (".cpp", True)):
        f = tmp_path / f"canary{ext}"
        f.write_text(CANARY)
        res = analyzer([f], tmp_path, cxx=cxx)
        assert res.returncode != 0 and finding in res.stdout + res.stderr, (ext, res.stdout[-2000:] + res.stderr[-2000:])
