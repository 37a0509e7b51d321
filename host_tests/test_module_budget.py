"""The module's flash and RAM on a PX4 flight controller (issue 15, item 1; `bench target`'s
`flash_bytes` and `ram_bytes`, codegen/devtools/target/budget.py).

The budget's own reading of the link is checked against independent readings of the same files:
the symbols' sizes from `nm -S` (each function and table the module needs must be inside what the
map says the link kept of its object, and the link keeps no more than the object has), the
module object's size against the sum of the member types it is made of, and the totals against
their parts."""
import os
import subprocess

import pytest

from codegen.devtools import px4_build
from codegen.devtools.target import budget as bmod

pytestmark = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                                reason="runs nothing the sanitized pass instruments (cross builds): the plain pass runs it")
ARM_MISSING = px4_build.toolchain_missing("nuttx")
SKIP_ARM = ARM_MISSING is not None and not os.environ.get("CI")
needs_arm = pytest.mark.skipif(SKIP_ARM, reason=f"arm-none-eabi toolchain not installed ({ARM_MISSING})")


@pytest.fixture(scope="module")
def budget(gen_dirs, tmp_path_factory):
    out = tmp_path_factory.mktemp("budget")
    return bmod.module_budget(gen_dirs["float"], out, "float"), out


def _nm_sizes(obj) -> dict:
    res = subprocess.run(["arm-none-eabi-nm", "-S", "--defined-only", str(obj)], capture_output=True, text=True)
    out = {}
    for line in res.stdout.splitlines():
        p = line.split()
        if len(p) == 4:
            out[p[3]] = int(p[1], 16)
    return out


@needs_arm
def test_totals_are_the_sums_of_their_parts(budget):
    b, _ = budget
    assert b["flash_bytes"] == sum(b["flash_by_component"].values())
    assert b["ram_bytes"] == sum(b["ram_by_component"].values())
    assert b["ram_bytes"] == (b["module_object_bytes"] + sum(b["static_ram_by_component"].values())
                              + b["planner_task_stack_bytes"])
    # the generated code and the adapter keep no static state (test_px4_build checks the objects; here the link)
    assert all(b["static_ram_by_component"][c] == 0 for c in ("kf", "mpc", "plan", "adapter"))
    assert b["planner_task_stack_bytes"] > 0


@needs_arm
def test_the_map_keeps_every_needed_symbol_and_no_more_than_the_objects(budget):
    """Independent of the map's parser: nm -S of each object gives the size of every symbol the
    module needs; what the map says the link kept of an object is at least the sizes of the kept
    symbols defined there, and at most the object's own text + data before --gc-sections."""
    b, out = budget
    objs = {p.stem.split("_", 1)[1]: p for p in (out / "px4_nuttx").glob("[0-9][0-9]_*.o")}
    for name, kept in b["linked_from_map"].items():
        sizes = _nm_sizes(objs[name])
        needed = sum(v for s, v in sizes.items() if s in b["kept_symbols"])
        total = kept["text"] + kept["rodata"] + kept["data"]
        before = b["objects_before_gc"][name]
        assert needed > 0, name
        assert needed <= total <= before["text"] + before["data"], (name, needed, total, before)


@needs_arm
def test_the_module_object_holds_the_component_state(budget):
    """sizeof(PayloadMpc) is at least the members of the generated and adapter types it holds
    (filter, MPC, plan buffer), and the planner's static workspace is in the module's bss."""
    b, _ = budget
    t = b["state_type_bytes"]
    members = sum(t[x] for c in ("kf", "mpc", "adapter") for x in bmod.STATE_TYPES[c])
    # the rest of the object is the module's own members (MPC references, waypoints, uORB handles,
    # parameters): 9,640 B measured; 12 KB leaves room for alignment, not for a missed component
    assert members <= b["module_object_bytes"] < members + 12 * 1024
    plan = t["sp_plan_workspace"] + t["sp_plan_output"]
    # PayloadMpc.cpp's other statics: 28 B measured (its descriptor); 256 B would not hide a workspace
    assert plan <= b["static_ram_by_component"]["module"] < plan + 256
