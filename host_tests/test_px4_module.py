"""The PX4 module class compiles with PX4's flags against the compile-only stand-in of the PX4 API
(firmware_module/px4_stub), for the float and the double generated code, and the module's files
are consistent (parameters of module.yaml are the ones the class reads; names <= 16 characters)."""
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FW = ROOT / "firmware_module"
MODULE = FW / "src" / "modules" / "payload_mpc"
FLAGS = ["-std=c++17", "-Werror", "-Wall", "-Wextra", "-Wdouble-promotion", "-Wshadow", "-Wfloat-equal",
         "-fno-exceptions", "-fno-rtti", "-O2"]


@pytest.mark.parametrize("precision", ["float", "double"])
def test_module_compiles_with_px4_flags(gen_dirs, precision, tmp_path):
    cxx = shutil.which("g++") or shutil.which("c++")
    assert cxx, "a C++ compiler is required"
    res = subprocess.run([cxx, *FLAGS, "-c", str(MODULE / "PayloadMpc.cpp"), "-I", str(FW / "px4_stub"),
                          "-I", str(FW / "adapter"), "-I", str(gen_dirs[precision]), "-o", str(tmp_path / "m.o")],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    # the module allocates nothing at run time but its own object in task_spawn (PX4's pattern)
    nm = subprocess.run(["nm", "-uC", str(tmp_path / "m.o")], capture_output=True, text=True).stdout
    assert "malloc" not in nm and "operator new[]" not in nm


def test_parameters_match_module_yaml():
    yaml = (MODULE / "module.yaml").read_text()
    declared = set(re.findall(r"^      (PMPC_[A-Z_]+):", yaml, flags=re.M))
    used = set(re.findall(r"px4::params::(PMPC_[A-Z_]+)", (MODULE / "PayloadMpc.hpp").read_text()))
    assert declared == used and declared
    assert all(len(n) <= 16 for n in declared)
    assert "EXTERNAL" in (MODULE / "CMakeLists.txt").read_text()
    assert "modules/payload_mpc" in (FW / "src" / "CMakeLists.txt").read_text()
    assert "menuconfig MODULES_PAYLOAD_MPC" in (MODULE / "Kconfig").read_text()
