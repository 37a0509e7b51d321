"""The generated code and the adapter under AddressSanitizer and UndefinedBehaviorSanitizer
(host_tests/sanitize/driver.c): 2000 filter steps and 200 MPC solves with random and bad input
(NaN, Inf, dt <= 0 and too large, unknown mask bits, commands outside their bounds, NaN in the
reference), planner solves with valid and malformed waypoints, the adapter's NaN path.  Any
sanitizer report aborts the run (-fno-sanitize-recover=all); a NaN output fails it."""
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("precision", ["double", "float"])
def test_asan_ubsan_clean(gen_dirs, precision, tmp_path):
    cc = shutil.which("gcc") or shutil.which("cc")
    gen = gen_dirs[precision]
    exe = tmp_path / "driver"
    build = subprocess.run([cc, "-std=c99", "-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                            "-fno-omit-frame-pointer", "-I", str(gen), "-I", str(ROOT / "firmware_module" / "adapter"),
                            str(ROOT / "host_tests" / "sanitize" / "driver.c"), str(gen / "sp_kf.c"), str(gen / "sp_mpc.c"),
                            str(gen / "sp_plan.c"), str(ROOT / "firmware_module" / "adapter" / "sp_adapter.c"), "-lm",
                            "-o", str(exe)], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "runtime error" not in run.stderr and "AddressSanitizer" not in run.stderr
    assert run.stdout.strip() == "sanitized run ok"


BUG_C = """
int sp_bug(int n);
int sp_ovf(int n);
int sp_bug(int n)
{
    static int a[4] = {1, 2, 3, 4};
    static int *volatile p = a;   /* opaque to UBSan's object-size check: ASan must catch it */
    volatile int i = n;
    return p[i];
}
int sp_ovf(int n)
{
    volatile int big = 2147483647;
    return big + n;
}
"""

BUG_PY = """
import sys
from pathlib import Path
import cffi
from codegen.host import build as cbuild
out = cbuild.compile_shared([Path(sys.argv[1])], Path(sys.argv[2]))
ffi = cffi.FFI()
ffi.cdef("int sp_bug(int n); int sp_ovf(int n);")
lib = ffi.dlopen(str(out))
fn = getattr(lib, sys.argv[3])
print("in range", fn(0), flush=True)
print("out of range", fn(4 if sys.argv[3] == "sp_bug" else 1), flush=True)
"""


@pytest.mark.parametrize("fn, report", [("sp_bug", "global-buffer-overflow"), ("sp_ovf", "signed integer overflow")])
def test_sanitized_mode_catches_bugs_in_a_cffi_library(tmp_path, fn, report):
    """The mechanism of the sanitized suite pass (.ci/run): with SP_SANITIZE=1 cbuild builds the
    library with ASan + UBSan, and in a Python started with libasan preloaded a read past a
    static array (ASan) or a signed overflow (UBSan) aborts the process with the sanitizer's
    report; without SP_SANITIZE the same calls go unnoticed (so the flag is what catches them)."""
    import os
    import sys
    cc = shutil.which("gcc")
    asan = subprocess.run([cc, "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    (tmp_path / "bug.c").write_text(BUG_C)
    (tmp_path / "bug.py").write_text(BUG_PY)
    script = [sys.executable, str(tmp_path / "bug.py"), str(tmp_path / "bug.c")]
    env = dict(os.environ, LD_PRELOAD=asan, ASAN_OPTIONS="detect_leaks=0", SP_SANITIZE="1", CC=cc)
    run = subprocess.run(script + [str(tmp_path / "libbug.so"), fn], capture_output=True, text=True, env=env, timeout=120)
    assert "in range" in run.stdout and "out of range" not in run.stdout
    assert run.returncode != 0 and report in run.stderr, run.stderr[-2000:]
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "SP_SANITIZE")}
    run = subprocess.run(script + [str(tmp_path / "plain.so"), fn], capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0 and "out of range" in run.stdout


def test_the_sanitized_pass_loads_sanitized_libraries(gen_dirs):
    """In the sanitized pass (SP_SANITIZE=1) every generated library the suite loads links the ASan
    runtime (its own NEEDED entries, read with readelf: ldd would also list the preloaded
    libasan for any library); in the plain pass none does."""
    import os
    from codegen.host import build as cbuild
    sanitized = os.environ.get("SP_SANITIZE") == "1"
    for comp in ("sp_kf", "sp_mpc", "sp_plan"):
        lib = cbuild.Loaded(gen_dirs["float"], comp)
        dyn = subprocess.run(["readelf", "-d", str(lib.path)], capture_output=True, text=True, check=True).stdout
        needed = [ln for ln in dyn.splitlines() if "(NEEDED)" in ln]
        assert needed, dyn
        assert any("libasan" in ln for ln in needed) == sanitized, (comp, needed)
