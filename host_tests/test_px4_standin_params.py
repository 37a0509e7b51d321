"""The stand-in's parameters: px4_parameters.hpp generated from module.yaml (current), the type
check of Param<T, p> (a ParamFloat on an int32/enum parameter does not compile), the parameter
store (defaults, parameter_update, ModuleParams::updateParams, threads; linked with a test-only
uORB stub), and module.yaml checked against PX4's module.yaml rules
(px4_standin/params/validate_module_yaml.py) with one mutated file per rule.

Expected defaults come from the YAML files read with PyYAML where it is installed (a parser
independent of the stand-in's), else with the stand-in's own subset parser."""
import shutil
import subprocess
import sys
from pathlib import Path

import os

import pytest

ROOT = Path(__file__).resolve().parent.parent
FW = ROOT / "firmware_module"
STANDIN = ROOT / "host_tests" / "px4_standin"
PARAMS = STANDIN / "params"
MODULE_YAML = FW / "src" / "modules" / "payload_mpc" / "module.yaml"
PX4_YAML = PARAMS / "px4_params.yaml"
HEADER = STANDIN / "parameters" / "px4_parameters.hpp"
TESTDIR = STANDIN / "checks"
FLAGS = ["-std=c++17", "-Werror", "-Wall", "-Wextra", "-Wdouble-promotion", "-Wshadow", "-Wfloat-equal",
         "-fno-exceptions", "-fno-rtti"]

sys.path.insert(0, str(PARAMS))
import validate_module_yaml as vmy  # noqa: E402
import yaml_subset  # noqa: E402

pytestmark = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1", reason="runs nothing the sanitized pass instruments (cross builds, static analysis, its own programs): the plain pass runs it")

try:
    import yaml as pyyaml
except ImportError:  # not a dependency of the project
    pyyaml = None


def load_reference(path):
    text = Path(path).read_text()
    return pyyaml.safe_load(text) if pyyaml else yaml_subset.load(text)


def run(script, *args):
    return subprocess.run([sys.executable, str(PARAMS / script), *args], capture_output=True, text=True)


# ---------------------------------------------------------------------------------------- generated

def test_px4_parameters_hpp_is_current(tmp_path):
    out = tmp_path / "px4_parameters.hpp"
    res = run("gen_params.py", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert out.read_bytes() == HEADER.read_bytes(), "stale: run python host_tests/px4_standin/params/gen_params.py"


def test_header_lists_every_parameter_sorted_with_its_type():
    names, types = [], {}
    for path in (MODULE_YAML, PX4_YAML):
        for group in load_reference(path)["parameters"]:
            for name, p in group["definitions"].items():
                names.append(name)
                types[name] = "FLOAT" if p["type"] == "float" else "INT32"
    text = HEADER.read_text()
    enum = text.split("enum class params : uint16_t {")[1].split("};")[0].split()
    assert [e.rstrip(",") for e in enum] == sorted(names)
    table = text.split("parameters_type[] = {")[1].split("};")[0].split()
    assert [t.rstrip(",") for t in table] == [f"PARAM_TYPE_{types[n]}" for n in sorted(names)]


# ---------------------------------------------------------------------------------------- type check

SNIPPET = """#include <px4_platform_common/module_params.h>
class C : public ModuleParams {{
public:
	C() : ModuleParams(nullptr) {{}}
	float f() const {{ return 0.f; }}
private:
	DEFINE_PARAMETERS({params})
}};
int main() {{ C c; return (int)c.f(); }}
"""


def compile_snippet(tmp_path, params):
    src = tmp_path / "snippet.cpp"
    src.write_text(SNIPPET.format(params=params))
    return subprocess.run(["g++", *FLAGS, "-fsyntax-only", "-I", str(STANDIN), str(src)], capture_output=True, text=True)


@pytest.mark.parametrize("decl,message", [
    ("(ParamFloat<px4::params::PMPC_WP_SRC>) _p", "parameter type must be float"),   # enum -> INT32
    ("(ParamFloat<px4::params::PMPC_EN>) _p", "parameter type must be float"),       # boolean -> INT32
    ("(ParamInt<px4::params::PMPC_MASS>) _p", "parameter type must be int32_t"),
    ("(ParamBool<px4::params::MPC_THR_HOVER>) _p", "parameter type must be int32_t"),
])
def test_wrong_param_type_does_not_compile(tmp_path, decl, message):
    res = compile_snippet(tmp_path, decl)
    assert res.returncode != 0
    assert "static assertion failed" in res.stderr and message in res.stderr, res.stderr[-2000:]
    assert decl.split("::")[-1].split(">")[0] in res.stderr  # the instantiation names the parameter


def test_right_param_types_compile(tmp_path):
    res = compile_snippet(tmp_path, "(ParamInt<px4::params::PMPC_WP_SRC>) _a, (ParamBool<px4::params::PMPC_EN>) _b, "
                                    "(ParamFloat<px4::params::PMPC_MASS>) _c, (ParamFloat<px4::params::MPC_THR_HOVER>) _d")
    assert res.returncode == 0, res.stderr[-2000:]


def test_param_outside_define_parameters_does_not_compile(tmp_path):
    src = tmp_path / "direct.cpp"
    src.write_text("#include <px4_platform_common/module_params.h>\nParamFloat<px4::params::PMPC_MASS> p;\n")
    res = subprocess.run(["g++", *FLAGS, "-fsyntax-only", "-I", str(STANDIN), str(src)], capture_output=True, text=True)
    assert res.returncode != 0 and "use the DEFINE_PARAMETERS macro" in res.stderr


# ---------------------------------------------------------------------------------------- store

def expected_defaults_header(path):
    rows = []
    for yml in (MODULE_YAML, PX4_YAML):
        for group in load_reference(yml)["parameters"]:
            for name, p in group["definitions"].items():
                d = p["default"]
                if p["type"] == "float":
                    rows.append(f'\t{{"{name}", true, {float(d)!r}f, 0}},')
                else:
                    rows.append(f'\t{{"{name}", false, 0.f, {int(d)}}},')
    path.write_text("#pragma once\n#include <stdint.h>\n"
                    "struct Expected { const char *name; bool is_float; float f; int32_t i; };\n"
                    "static const Expected kExpected[] = {\n" + "\n".join(rows) + "\n};\n")


def clean_env():
    """The environment without the sanitized pass's preloaded libasan (a ThreadSanitizer program
    cannot run with the ASan runtime loaded)."""
    import os
    return {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "ASAN_OPTIONS")}


def build_store_check(tmp_path, extra=()):
    expected_defaults_header(tmp_path / "expected_defaults.h")
    exe = tmp_path / "store_check"
    srcs = [PARAMS / "param_store.cpp", TESTDIR / "uorb_stub_for_tests.cpp", TESTDIR / "param_store_check.cpp",
            STANDIN / "uORB" / "topics" / "topics.cpp", STANDIN / "uORB" / "topics" / "uORBTopics.cpp"]
    res = subprocess.run(["g++", *FLAGS, *extra, "-pthread", "-I", str(STANDIN), "-I", str(TESTDIR), "-I", str(tmp_path),
                          *map(str, srcs), "-o", str(exe)], capture_output=True, text=True, env=clean_env())
    return res, exe


def test_store(tmp_path):
    """Defaults from the yaml files, name-sorted handles, parameter_update on a change only (and on
    param_notify_changes), ModuleParams::updateParams() re-reading every parameter (children too),
    commit/reset, and 4 threads setting and reading at once (param_store_check.cpp)."""
    res, exe = build_store_check(tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    run_ = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert run_.returncode == 0 and "ALL OK" in run_.stdout, run_.stdout + run_.stderr


def test_store_under_thread_sanitizer(tmp_path):
    res, exe = build_store_check(tmp_path, ["-fsanitize=thread", "-g", "-O1"])
    if res.returncode != 0 and "tsan" in res.stderr.lower():
        pytest.skip("ThreadSanitizer runtime not available")
    assert res.returncode == 0, res.stderr[-3000:]
    run_ = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120, env=clean_env())
    assert run_.returncode == 0 and "ALL OK" in run_.stdout and "WARNING: ThreadSanitizer" not in run_.stderr, run_.stderr[-3000:]


# ---------------------------------------------------------------------------------------- yaml rules

def test_shipped_yaml_files_pass():
    for path in (MODULE_YAML, PX4_YAML):
        res = run("validate_module_yaml.py", str(path))
        assert res.returncode == 0, res.stderr


@pytest.mark.skipif(pyyaml is None, reason="PyYAML not installed (cross-check of the subset parser)")
@pytest.mark.parametrize("path", [MODULE_YAML, PX4_YAML])
def test_subset_parser_agrees_with_pyyaml(path):
    text = path.read_text()
    assert yaml_subset.load(text) == pyyaml.safe_load(text)


@pytest.mark.skipif(pyyaml is None, reason="PyYAML not installed (cross-check of the subset parser)")
def test_subset_parser_agrees_with_pyyaml_on_px4_forms():
    """Forms PX4's own yaml files use: block scalars, folded plain scalars, quoted values with ': ',
    negative keys, a sequence at its key's indentation, yes/no and float forms."""
    text = """module_name: commander
parameters:
- group: Commander
  definitions:
    COM_DL_LOSS_T:
      description:
        short: GCS connection loss time threshold
        long: After this amount of seconds without datalink, the GCS connection lost
          mode triggers
      type: int32
      default: 10
      increment: 1e3
    COM_RC_IN_MODE:
      description:
        short: "Manual control \\"input\\""
        long: |-
          Selects stick input:
          either RC

          or MAVLink.
        extra: >
          folded
          text
      type: enum   # comment
      values:
        -1: Warning only
        5: 'Prio: RC > MAVL 1'
      default: 0x3
      reboot_required: yes
      min: .5
      max: -2.5e+3
"""
    assert yaml_subset.load(text) == pyyaml.safe_load(text)


@pytest.mark.parametrize("text,phrase", [
    ("a: {b: 1}\n", "flow collections"),
    ("a: 1\na: 2\n", "duplicate key 'a'"),
    ("a:\n\tb: 1\n", "tab in indentation"),
    ("a: &x 1\n", "anchors"),
    ("a: b: c\n", "': '"),
])
def test_subset_parser_rejects_what_it_does_not_read(text, phrase):
    with pytest.raises(yaml_subset.YamlError, match=phrase):
        yaml_subset.load(text)


EXTRA_PARAM = """      PMPC_BITS:
        description:
          short: Bits
        type: bitmask
        bit:
          0: first
          5: sixth
        default: 0
        min: 0
        max: 31
"""

MUTATIONS = [
    # (id, old text, new text, parameter, rule phrase)
    ("name length", "      PMPC_POS_TOUT:\n", "      PMPC_POSITION_TOUT_S:\n", "PMPC_POSITION_TOUT_S", "name length"),
    ("name pattern", "      PMPC_HOLD_T:\n", "      pmpc_hold_t:\n", "pmpc_hold_t", "name: must match"),
    ("short too long", "short: Local position timeout\n", "short: " + "x" * 71 + "\n", "PMPC_POS_TOUT", "description.short: 71 characters"),
    ("short missing", "          short: Enable payload MPC offboard control\n", "", "PMPC_EN", "description.short: required"),
    ("description missing", "        description:\n          short: Attitude timeout\n", "", "PMPC_ATT_TOUT", "description: required"),
    ("type not allowed", "        type: boolean\n", "        type: bool\n", "PMPC_EN", "type: 'bool' is not one of"),
    ("type missing", "        type: float\n        default: 0.05\n", "        default: 0.05\n", "PMPC_ATT_TOUT", "type: required"),
    ("default missing", "        default: 0.05\n", "", "PMPC_ATT_TOUT", "default: required"),
    ("default < min", "        default: 1.5\n", "        default: 0.001\n", "PMPC_MASS", "default < min"),
    ("default > max", "        default: -1.0\n        min: -1.0\n", "        default: 0.95\n        min: -1.0\n", "PMPC_THR_HOV", "default > max"),
    ("min not a number", "        min: 0.01\n", "        min: small\n", "PMPC_MASS", "min: must be a number"),
    ("unit not allowed", "        unit: kg\n", "        unit: kilogram\n", "PMPC_MASS", "unit: 'kilogram' is not an allowed unit"),
    ("unknown key", "        unit: kg\n", "        unit: kg\n        colour: red\n", "PMPC_MASS", "unknown key: 'colour'"),
    ("enum without values", "        values:\n          0: payload_waypoints topic\n          1: hold position\n", "",
     "PMPC_WP_SRC", "values: an enum needs values"),
    ("enum value key", "          0: payload_waypoints topic\n", "          first: payload_waypoints topic\n", "PMPC_WP_SRC",
     "values: key 'first' is not an integer"),
    ("enum value description", "          1: hold position\n", "          1: ''\n", "PMPC_WP_SRC", "values: 1: empty description"),
    ("enum default", "          1: hold position\n        default: 0\n", "          1: hold position\n        default: 5\n",
     "PMPC_WP_SRC", "enum default"),
    ("int default", "          1: hold position\n        default: 0\n", "          1: hold position\n        default: 0.5\n",
     "PMPC_WP_SRC", "is not an integer for a enum parameter"),
    ("boolean default", "        type: boolean\n        default: 0\n", "        type: boolean\n        default: 2\n", "PMPC_EN",
     "boolean default"),
    ("default type", "        default: 2.0\n        min: 0.1\n", "        default: two\n        min: 0.1\n", "PMPC_LEN",
     "default: 'two' is not a boolean or a number"),
    ("category", "        unit: kg\n", "        unit: kg\n        category: Expert\n", "PMPC_MASS", "category: 'Expert'"),
    ("flag type", "        unit: kg\n", "        unit: kg\n        reboot_required: maybe\n", "PMPC_MASS", "reboot_required: must be a boolean"),
    ("num_instances", "        unit: kg\n", "        unit: kg\n        num_instances: 0\n", "PMPC_MASS", "num_instances: must be an integer >= 1"),
    ("bitmask bit", "      PMPC_HOLD_T:\n", EXTRA_PARAM + "      PMPC_HOLD_T:\n", "PMPC_BITS", "bit: bit 5 (value 32) is outside"),
    ("duplicate", "parameters:\n", "parameters:\n  - group: Twice\n    definitions:\n      PMPC_EN:\n        description:\n"
     "          short: Again\n        type: boolean\n        default: 0\n", "PMPC_EN", "duplicate: 'PMPC_EN' is defined twice"),
]


@pytest.mark.parametrize("old,new,param,phrase", [m[1:] for m in MUTATIONS], ids=[m[0] for m in MUTATIONS])
def test_each_rule_fails_a_mutated_module_yaml(tmp_path, old, new, param, phrase):
    text = MODULE_YAML.read_text()
    assert old in text
    bad = tmp_path / "module.yaml"
    bad.write_text(text.replace(old, new, 1))
    res = run("validate_module_yaml.py", str(bad))
    assert res.returncode == 1
    hits = [line for line in res.stderr.splitlines() if f"parameter {param}:" in line and phrase in line]
    assert hits, res.stderr


@pytest.mark.parametrize("old,new,phrase", [
    ("module_name: payload_mpc\n", "", "module_name: required"),
    ("  - group: Payload MPC\n    definitions:\n", "  - definitions:\n", "group: required"),
    ("module_name: payload_mpc\n", "module_name: payload_mpc\nserial_config:\n  - command: x\n", "unsupported section"),
    ("module_name: payload_mpc\n", "module_name: payload_mpc\nversion: 2\n", "unknown key: 'version'"),
])
def test_top_level_rules(tmp_path, old, new, phrase):
    text = MODULE_YAML.read_text()
    assert old in text
    bad = tmp_path / "module.yaml"
    bad.write_text(text.replace(old, new, 1))
    res = run("validate_module_yaml.py", str(bad))
    assert res.returncode == 1 and phrase in res.stderr, res.stderr


def test_duplicate_key_in_one_group_is_a_yaml_error(tmp_path):
    text = MODULE_YAML.read_text()
    bad = tmp_path / "module.yaml"
    bad.write_text(text.replace("      PMPC_HOLD_T:\n", "      PMPC_EN:\n", 1))
    res = run("validate_module_yaml.py", str(bad))
    assert res.returncode == 1 and "duplicate key 'PMPC_EN'" in res.stderr, res.stderr


def test_generator_refuses_an_invalid_module_yaml(tmp_path):
    bad = tmp_path / "module.yaml"
    bad.write_text(MODULE_YAML.read_text().replace("        default: 1.5\n", "        default: 0.001\n", 1))
    res = run("gen_params.py", "--out", str(tmp_path / "p.hpp"), str(bad), str(PX4_YAML))
    assert res.returncode == 2 and "parameter PMPC_MASS: default < min" in res.stderr, res.stderr
    assert not (tmp_path / "p.hpp").exists()


def test_validator_takes_a_parsed_structure():
    doc = load_reference(MODULE_YAML)
    assert vmy.validate(doc) == []
    doc["parameters"][0]["definitions"]["PMPC_MASS"]["max"] = 1.0
    errs = vmy.validate(doc, "x.yaml")
    assert errs and all(e.startswith("x.yaml: parameter PMPC_MASS: default > max") for e in errs), errs


@pytest.mark.skipif(shutil.which("arm-none-eabi-g++") is None, reason="arm-none-eabi-g++ not installed")
def test_params_headers_compile_for_cortex_m7(tmp_path):
    src = tmp_path / "s.cpp"
    src.write_text(SNIPPET.format(params="(ParamInt<px4::params::PMPC_WP_SRC>) _a, (ParamFloat<px4::params::PMPC_MASS>) _c"))
    res = subprocess.run(["arm-none-eabi-g++", *FLAGS, "-mcpu=cortex-m7", "-mthumb", "-mfloat-abi=hard",
                          "-mfpu=fpv5-d16", "-fsyntax-only", "-I", str(STANDIN), str(src)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
