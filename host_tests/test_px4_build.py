"""The module builds the way PX4 builds it (issue 13, item 3): `python -m codegen px4-build` compiles
the module, the adapter and the generated code with PX4's NuttX flags for the Cortex-M7
(arm-none-eabi, -Wframe-larger-than at the module's STACK_MAX) and with px4_sitl's host flags
(codegen/devtools/px4_flags.py cites each group to PX4's CMake files).  The check itself is shown to
fail: a unit with a 2 KB local array, compiled with the same flags, fails with its function named."""
import json
import os

import pytest

from codegen import cli
from codegen.devtools import px4_build, px4_flags

pytestmark = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1", reason="runs nothing the sanitized pass instruments (cross builds, static analysis, its own programs): the plain pass runs it")

ARM_MISSING = px4_build.toolchain_missing("nuttx")
#: without the cross toolchain the NuttX tests skip, except in CI (CI=1, .ci/run installs it), where they fail
SKIP_ARM = ARM_MISSING is not None and not os.environ.get("CI")
needs_arm = pytest.mark.skipif(SKIP_ARM, reason=f"arm-none-eabi toolchain not installed ({ARM_MISSING}); "
                                                ".ci/run installs it")
PRECISIONS = ("float", "double")


@pytest.fixture(scope="module")
def builds(gen_dirs, tmp_path_factory):
    """Every platform (nuttx only with the cross toolchain, or in CI) and precision, built once."""
    out = tmp_path_factory.mktemp("px4_build")
    plats = [p for p in px4_flags.PLATFORMS if not (p == "nuttx" and SKIP_ARM)]
    return {(plat, prec): px4_build.build(plat, prec, gen_dirs[prec], out / f"{plat}-{prec}")
            for plat in plats for prec in PRECISIONS}


def _big_frame_unit(path, n_bytes: int, name: str):
    """A C unit whose function keeps an n_bytes local array (volatile: not optimised away)."""
    path.write_text("#include <stddef.h>\n"
                    f"unsigned {name}(size_t i);\n"
                    f"unsigned {name}(size_t i)\n"
                    "{\n"
                    f"\tvolatile unsigned char buf[{n_bytes}];\n"
                    f"\tfor (size_t k = 0; k < {n_bytes}; ++k) {{ buf[k] = (unsigned char)k; }}\n"
                    f"\treturn buf[i % {n_bytes}];\n"
                    "}\n")
    return path


def test_stack_max_as_px4_add_module_reads_it():
    """STACK_MAX as written, else STACK_MAIN, else 2048 (cmake/px4_add_module.cmake's defaults)."""
    base = "px4_add_module(\n\tMODULE modules__x\n\tMAIN x\n{}\tSRCS\n\t\tx.cpp # a comment\n)\n"
    assert px4_build.parse_module_cmake(base.format("\tSTACK_MAIN 3000\n\tSTACK_MAX 999\n")).stack_max == 999
    assert px4_build.parse_module_cmake(base.format("\tSTACK_MAIN 3000\n")).stack_max == 3000
    spec = px4_build.parse_module_cmake(base.format(""))
    assert (spec.stack_max, spec.stack_max_given, spec.srcs) == (2048, False, ["x.cpp"])


def test_every_unit_of_the_module_is_built(gen_dirs):
    """The units come from the module's SRCS: the class, the adapter and every C file the generator
    writes (the PX4 build links them all)."""
    spec = px4_build.parse_module_cmake(px4_build.MODULE_CMAKE.read_text())
    units = px4_build.module_units(spec, gen_dirs["float"])
    by_kind = {}
    for path, kind in units:
        by_kind.setdefault(kind, set()).add(path.name)
    assert by_kind["module"] == {"PayloadMpc.cpp"}
    assert by_kind["adapter"] == {"sp_adapter.c"}
    assert by_kind["generated"] == {f.name for f in gen_dirs["float"].glob("*.c")}
    assert set(by_kind) == {"module", "adapter", "generated"}


@pytest.mark.parametrize("precision", PRECISIONS)
def test_sitl_build(builds, precision):
    """px4_sitl's flags: every unit compiles (no frame limit: PX4 adds -Wframe-larger-than on NuttX
    only), the frames and sizeof(PayloadMpc) are measured."""
    b = builds[("sitl", precision)]
    assert b.ok, px4_build.failures({"builds": [b.to_dict()]})
    assert not b.frame_check
    assert all(not any(f.startswith("-Wframe-larger-than") for f in u.command) for u in b.units)
    assert any("PayloadMpc::Run" in f.function for _, f in b.frames())
    assert b.sizeof_module > 0


@needs_arm
@pytest.mark.parametrize("precision", PRECISIONS)
def test_nuttx_generated_code_and_adapter_within_stack_max(builds, precision, gen_dirs):
    """With PX4's NuttX flags for the Cortex-M7 the generated code and the adapter compile, every
    frame (the .su figure, saved registers included) is within STACK_MAX, and they keep no static
    state (data and bss 0: all memory is the caller's)."""
    b = builds[("nuttx", precision)]
    assert b.frame_check and b.stack_max > 0
    lib = [u for u in b.units if u.kind in ("generated", "adapter")]
    assert len(lib) == 1 + len(list(gen_dirs[precision].glob("*.c")))
    for u in lib:
        assert u.ok, (u.source, u.error, u.violations)
        assert "-mcpu=cortex-m7" in u.command and f"-Wframe-larger-than={b.stack_max}" in u.command
        assert u.frames and max(f.bytes for f in u.frames) <= b.stack_max, (u.source, u.frames[:3])
        assert u.sizes["data"] == 0 and u.sizes["bss"] == 0, (u.source, u.sizes)


@needs_arm
@pytest.mark.parametrize("precision", PRECISIONS)
def test_nuttx_module_memory_accounts_for_the_generated_state(builds, precision, gen_dirs):
    """The module holds the components' state somewhere: its object (sizeof(PayloadMpc) on the M7)
    plus its unit's static storage (bss) is at least the filter's state and workspace, the MPC's
    memory, workspace and output and the planner's workspace and output of the generated code's
    manifest (independent of where the module puts each)."""
    mem = json.loads((gen_dirs[precision] / "manifest.json").read_text())["memory"]
    need = (mem["kf"]["state_bytes"] + mem["kf"]["workspace_bytes"] + mem["mpc"]["memory_bytes"]
            + mem["mpc"]["workspace_bytes"] + mem["mpc"]["output_bytes"] + mem["planner"]["workspace_bytes"]
            + mem["planner"]["output_bytes"])
    b = builds[("nuttx", precision)]
    module = [u for u in b.units if u.kind == "module"]
    assert all(u.sizes is not None for u in module), [u.error for u in module if u.sizes is None]
    assert b.sizeof_module + sum(u.sizes["bss"] + u.sizes["data"] for u in module) >= need


@needs_arm
@pytest.mark.parametrize("precision", PRECISIONS)
def test_nuttx_module_within_stack_max(builds, precision):
    """The whole module builds with PX4's NuttX flags: no frame above STACK_MAX (the compiler's
    -Wframe-larger-than verdict, and every .su frame too)."""
    b = builds[("nuttx", precision)]
    assert b.ok, px4_build.failures({"builds": [b.to_dict()]})
    assert max(f.bytes for _, f in b.frames()) <= b.stack_max


@needs_arm
def test_frame_check_fails_on_a_planted_2kb_frame(tmp_path, gen_dirs):
    """The check can fail: a unit with a 2 KB local array, compiled with the module's NuttX flags,
    fails naming its function and a frame of at least the array; the same unit with 1 KB passes; on
    sitl (no frame limit in PX4) the 2 KB one compiles."""
    spec = px4_build.parse_module_cmake(px4_build.MODULE_CMAKE.read_text())
    incs = px4_build.module_includes(spec, gen_dirs["float"])
    big = _big_frame_unit(tmp_path / "big.c", 2048, "sp_test_big_frame")
    small = _big_frame_unit(tmp_path / "small.c", 1024, "sp_test_small_frame")
    r = px4_build.compile_unit("nuttx", big, tmp_path / "o" / "big.o", incs, spec.stack_max)
    assert not r.ok and not r.error
    assert [v.function for v in r.violations] == ["sp_test_big_frame"]
    assert r.violations[0].bytes >= 2048 and r.violations[0].limit == spec.stack_max
    assert [f.bytes for f in r.frames if f.function == "sp_test_big_frame"][0] >= r.violations[0].bytes
    ok = px4_build.compile_unit("nuttx", small, tmp_path / "o" / "small.o", incs, spec.stack_max)
    assert ok.ok and not ok.violations, ok.error
    host = px4_build.compile_unit("sitl", big, tmp_path / "h" / "big.o", incs, spec.stack_max)
    assert host.ok, host.error


@needs_arm
def test_command_exits_nonzero_naming_the_function(tmp_path, gen_dirs, capsys):
    """`python -m codegen px4-build --extra FILE`: exit status 1, the planted function and its frame
    on stderr and in the JSON report."""
    gen = tmp_path / "gen"
    gen.mkdir()
    (gen / "float").symlink_to(gen_dirs["float"], target_is_directory=True)
    big = _big_frame_unit(tmp_path / "big.c", 2048, "sp_test_big_frame")
    rc = cli.main(["px4-build", "--platform", "nuttx", "--precision", "float", "--gen", str(gen),
                   "--extra", str(big), "--out", str(tmp_path / "out"), "--json", str(tmp_path / "r.json")])
    assert rc == 1
    err = capsys.readouterr().err
    assert "sp_test_big_frame: frame " in err and "> STACK_MAX" in err
    report = json.loads((tmp_path / "r.json").read_text())
    (b,) = report["builds"]
    planted = [v for v in b["violations"] if v["function"] == "sp_test_big_frame"]
    assert len(planted) == 1 and planted[0]["bytes"] >= 2048
    assert report["flags"]["nuttx"]["groups"] and all("@" in g["source"] for g in report["flags"]["nuttx"]["groups"])


def test_gen_refuses_a_configuration(tmp_path):
    """--gen builds code generated already: a configuration option beside it would take no effect,
    so it is refused (exit status 2, as every CLI option that cannot apply)."""
    with pytest.raises(SystemExit) as exc:
        cli.main(["px4-build", "--gen", str(tmp_path), "--cable-length", "3"])
    assert exc.value.code == 2
