"""The generated code and the adapter under AddressSanitizer and UndefinedBehaviorSanitizer
(host_tests/sanitize/driver.c): 2000 filter steps and 200 MPC solves with random and bad input
(NaN, Inf, dt <= 0 and too large, unknown mask bits, commands outside their bounds, NaN in the
reference), planner solves with valid and malformed waypoints, the adapter's NaN path.  Any
sanitizer report aborts the run (-fno-sanitize-recover=all); a NaN output fails it; the status of
every filter step and MPC solve must be the one the bad-input contract gives for its input."""
import shutil
import subprocess
from pathlib import Path

import pytest

#: not in the quick tier (python -m pytest -m 'not slow'): ASan + UBSan builds of every entry point
pytestmark = pytest.mark.slow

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
    lines = run.stdout.strip().splitlines()
    assert lines[-1] == "sanitized run ok" and len(lines) == 3, run.stdout[-2000:]
    kf_st = [int(c) for c in lines[0].removeprefix("kf-status ")]
    mpc_st = [int(c) for c in lines[1].removeprefix("mpc-status ")]
    assert kf_st == expected_kf_statuses()
    # MPC: ERR_INPUT (5) exactly where the reference holds a NaN (solves at k = 0 and 1010); the other
    # solves (references +-5 m apart from stage to stage, last commands often outside their bounds)
    # OPTIMAL or at the work cap (ITER_LIMIT): measured 25 / 18 of 200 (double / float), no CYCLING,
    # WORKSET_FULL or ERR_NUMERIC
    nan_solves = [k // 10 for k in range(0, 2000, 10) if k % 101 == 0]
    assert [i for i, st in enumerate(mpc_st) if st == 5] == nan_solves == [0, 101]
    assert set(mpc_st) <= {0, 1, 5} and mpc_st.count(1) <= 0.25 * len(mpc_st), mpc_st


def expected_kf_statuses():
    """The filter's status for each of the driver's 2000 steps, from its schedule of bad input and the
    contract's order of checks (dt, then u, then the mask's unknown bits and NaN in a present group):
    dt NaN/Inf/-1/1e9 every 97th step (ERR_DT 2), NaN/Inf in u every 83rd (ERR_INPUT 3), the mask k % 5
    (4: an unknown bit) and NaN/Inf in row k % 5 of y every 89th step (ERR_MEAS 4 when that row's group
    is in the mask: rows 0-2 position = bit 1, rows 3-4 attitude = bit 2); everything else OK (gated
    samples are OK too)."""
    out = []
    for k in range(2000):
        mask = k % 5
        row_bit = 1 if k % 5 < 3 else 2
        if k % 97 == 0:
            out.append(2)
        elif k % 83 == 0:
            out.append(3)
        elif mask == 4 or (k % 89 == 0 and mask & row_bit):
            out.append(4)
        else:
            out.append(0)
    return out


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
    root = str(Path(__file__).resolve().parent.parent)    # this checkout's codegen, whatever is installed
    env = dict(os.environ, LD_PRELOAD=asan, ASAN_OPTIONS="detect_leaks=0", SP_SANITIZE="1", CC=cc,
               PYTHONPATH=os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])]))
    run = subprocess.run(script + [str(tmp_path / "libbug.so"), fn], capture_output=True, text=True, env=env, timeout=120)
    assert "in range" in run.stdout and "out of range" not in run.stdout
    assert run.returncode != 0 and report in run.stderr, run.stderr[-2000:]
    env = {k: v for k, v in env.items() if k not in ("LD_PRELOAD", "SP_SANITIZE")}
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
