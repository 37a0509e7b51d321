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
