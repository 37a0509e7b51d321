"""The PX4 module class compiles with PX4's flags against the stand-in of the PX4 API
(host_tests/px4_standin; MODULE_NAME defined as px4_add_module does), for the float and the double generated code, and the module's files
are consistent (parameters of module.yaml are the ones the class reads; names <= 16 characters)."""
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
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
    res = subprocess.run([cxx, *FLAGS, '-DMODULE_NAME="payload_mpc"', "-c", str(MODULE / "PayloadMpc.cpp"), "-I", str(ROOT / "host_tests" / "px4_standin"),
                          "-I", str(FW / "adapter"), "-I", str(gen_dirs[precision]), "-o", str(tmp_path / "m.o")],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    # the module allocates nothing at run time but its own object in task_spawn (PX4's pattern)
    nm = subprocess.run(["nm", "-uC", str(tmp_path / "m.o")], capture_output=True, text=True).stdout
    assert "malloc" not in nm and "operator new[]" not in nm


def module_parameters() -> dict[str, dict]:
    """The parameter definitions of module.yaml ({name: {field: text}}), read by indentation (the file's
    layout: names at 6 spaces, fields at 8, description fields at 10)."""
    params, cur, sub = {}, None, None
    for line in (MODULE / "module.yaml").read_text().splitlines():
        m = re.match(r"^( *)([A-Za-z_0-9]+):\s*(.*)$", line)
        if not m:
            continue
        indent, key, value = len(m.group(1)), m.group(2), m.group(3).strip()
        if indent == 6:
            cur = params.setdefault(key, {})
        elif indent == 8 and cur is not None:
            cur[key], sub = value, key
        elif indent == 10 and cur is not None and sub == "description":
            cur[f"description.{key}"] = value
    return params


def test_parameters_match_module_yaml(default_cfg):
    """Every parameter the class reads is declared and no other (names <= 16 characters, PX4's
    limit); each declaration is well formed (a known type, a short description of at most 70
    characters, a float default inside [min, max]); the mass and length the module checks against
    the generated code default to the default configuration's (else the module refuses to start
    with its defaults on the committed code)."""
    params = module_parameters()
    declared = set(params)
    used = set(re.findall(r"px4::params::(PMPC_[A-Z_]+)", (MODULE / "PayloadMpc.hpp").read_text()))
    assert declared == used and len(declared) >= 8, (declared, used)
    assert all(len(n) <= 16 for n in declared)
    for name, p in params.items():
        assert p.get("type") in {"boolean", "float", "int32", "enum", "bitmask"}, (name, p)
        short = p.get("description.short", "")
        assert 0 < len(short) <= 70, (name, short)
        assert "default" in p, name
        if p["type"] == "float":
            d, lo, hi = float(p["default"]), float(p["min"]), float(p["max"])
            assert lo <= d <= hi, (name, lo, d, hi)
    assert float(params["PMPC_MASS"]["default"]) == default_cfg.model.payload_mass
    assert float(params["PMPC_LEN"]["default"]) == default_cfg.model.cable_length


def test_build_files_list_every_generated_source(gen_dirs):
    """The module's CMakeLists compiles every C file the generator writes (the PX4 build links
    them; the compile check above does not), and the out-of-tree wiring PX4 needs is there:
    EXTERNAL in px4_add_module, the module in config_module_list_external, and a start-up line
    (an external module has no Kconfig entry: kconfig maps CONFIG_MODULES_x to src/modules/x of the
    PX4 tree only; it is started from etc/extras.txt)."""
    cmake = (MODULE / "CMakeLists.txt").read_text()
    listed = set(re.findall(r"\$\{SP_GEN\}/(\w+\.c)\b", cmake))
    generated = {f.name for f in gen_dirs["float"].glob("*.c")}
    assert generated and listed == generated, (listed, generated)
    assert re.search(r"px4_add_module\((?:[^)]*\n)*\s*EXTERNAL\s*\n\)", cmake)
    assert re.search(r"set\(config_module_list_external\s+modules/payload_mpc\s+PARENT_SCOPE\s*\)",
                     (FW / "src" / "CMakeLists.txt").read_text())
    assert not (MODULE / "Kconfig").exists()
    assert re.search(r"^payload_mpc start$", (FW / "etc" / "extras.txt").read_text(), re.M)


def test_firmware_module_holds_only_what_a_build_uses():
    """firmware_module/ is what a user hands to PX4 (EXTERNAL_MODULES_LOCATION: src/ with the module,
    msg/, etc/) or builds as the companion CMake package (CMakeLists.txt, cmake/, adapter/, companion/,
    examples/): the stand-in of PX4, the module's flight harness and the Cortex-M harness are test
    equipment under host_tests/, and nothing in firmware_module/ names them (a PX4 tree provides the
    headers the stand-in stands in for; the host builds pass -I host_tests/px4_standin)."""
    top = {p.name for p in FW.iterdir()}
    assert top <= {"CMakeLists.txt", "adapter", "cmake", "companion", "etc", "examples", "msg", "src"}, top
    named = [(str(p.relative_to(ROOT)), word) for p in sorted(FW.rglob("*")) if p.is_file()
             for word in ("px4_standin", "module_harness", "cortex_m", "host_tests")
             if word in p.read_text(errors="replace")]
    assert not named, named


# ---- the filter's mismatch guard: payload_mpc_status and a PX4 event (issue 25 item 5) --------------

def _px4_event_id(name: str) -> int:
    """PX4's events::ID(name) (px4_platform_common/events.h @ 1357b10e): FNV-1a-32 of the name, its
    low 24 bits, with the autopilot component 1 << 24; computed here independently of the C++."""
    h = 0x811C9DC5
    for b in name.encode():
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return (h & 0xFFFFFF) | (1 << 24)


def test_status_message_carries_the_guard():
    """payload_mpc_status has the guard's verdict and statistics, and the module fills each of them."""
    msg = (FW / "msg" / "PayloadMpcStatus.msg").read_text()
    fields = {"guard_mismatch": "uint8", "guard_evidence": "uint8", "guard_fired": "uint16",
              "guard_nis_ratio": "float32", "guard_mass_error": "float32"}
    for name, typ in fields.items():
        assert re.search(rf"^{typ} {name}\b", msg, re.M), name
        assert re.search(rf"\bst\.{name} = ", (MODULE / "PayloadMpc.cpp").read_text()), name


@pytest.mark.parametrize("cable_mass, sent", [(0.5, 1), (0.02, 0)])
def test_guard_event_is_sent_once_when_the_mismatch_is_declared(shipped_cfg, shipped_problem, cable_mass, sent,
                                                                tmp_path):
    """The module flown on the MuJoCo plant (the harness, host_tests/module_harness) holding a point
    for 14 s: with a 0.5 kg cable (a third of the configured payload's mass more weight than the
    code was generated for) the guard declares a mismatch and the module sends the PX4 event
    "payload_mpc_config_mismatch" (events::Log::Warning) once (the stand-in's log shows each event sent,
    as PX4's CONSOLE_PRINT_EVENT would); with a 0.02 kg cable it sends none."""
    from codegen.sim import module_loop
    from codegen.sim.mujoco_plant import MujocoParams
    z = -shipped_cfg.model.cable_length
    wp = np.array([[1.0, 0.0, 0.0, z], [3.0, 1.0, 0.0, z]])
    rec, info = module_loop.fly(shipped_cfg, 14.0, waypoints=wp, plant="mujoco", problem=shipped_problem,
                                gen_dir=tmp_path / "gen", mujoco_params=MujocoParams(cable_mass=cable_mass))
    log = info["log"]
    eid = _px4_event_id("payload_mpc_config_mismatch")
    lines = [ln for ln in log.splitlines() if ln.startswith("Event 0x") or "Event 0x" in ln]
    ours = [ln for ln in lines if f"Event 0x{eid:08x}: Payload configuration does not match" in ln]
    assert len(ours) == sent, lines
    assert len(re.findall(r"WARN +\[payload_mpc\] payload configuration does not match", log)) == sent, log[-2000:]
