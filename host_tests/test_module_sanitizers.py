"""The module in the loop under ThreadSanitizer and AddressSanitizer + UBSan (issue 13).

ThreadSanitizer cannot be preloaded into a Python interpreter, so the flight runs in a C++ driver
(host_tests/module_harness/module_sim_main.cpp: the module on the stand-in's runtime with the Commander
stand-in; the vehicle hovers, the module is engaged, waypoints arrive, and the in-flight events
happen: estimator resets of position and heading, position stale, `payload_mpc stop` and `start`
while flying, the mode left and re-entered, PMPC_EN off and on, and a final stop).  Under
ThreadSanitizer the runtime runs the threads of one instant concurrently (as PX4's lock-step SITL),
so races between the controller (work queue thread), the planner task and the shell's commands are
visible.  What the checks can see, measured on variants not committed: with the module's lock made
a no-op, ThreadSanitizer reports 12-13 races in each of 3 runs; with `stop` not waiting for the
planner task, AddressSanitizer reports a heap-use-after-free.
"""
import os
import subprocess

import pytest

from codegen.sim import module_loop as ml

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                                 reason="builds its own ThreadSanitizer and ASan/UBSan variants in the plain pass")]
REPORTS = ("WARNING: ThreadSanitizer", "ERROR: AddressSanitizer", "ERROR: LeakSanitizer", "runtime error:")


def env():
    e = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "ASAN_OPTIONS", "TSAN_OPTIONS")}
    e["TSAN_OPTIONS"] = "halt_on_error=1 second_deadlock_stack=1"
    e["ASAN_OPTIONS"] = "detect_leaks=1"
    return e


@pytest.mark.parametrize("sanitize", [None, "thread", "address"])
def test_module_flight_is_clean_under_the_sanitizers(gen_dirs, tmp_path_factory, sanitize):
    exe = ml.build_driver(gen_dirs["float"], tmp_path_factory.mktemp("msim_driver"), sanitize)
    concurrent = "1" if sanitize == "thread" else "0"
    res = subprocess.run([str(exe), "8", concurrent], capture_output=True, text=True, env=env(), timeout=300)
    assert res.returncode == 0 and res.stdout.strip().endswith("done"), res.stdout[-2000:] + res.stderr[-4000:]
    assert not any(r in res.stderr for r in REPORTS), res.stderr[-4000:]
    # the run went through its phases: engaged, then left for the stop, then engaged again
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("t ")]
    engaged = [int(ln.split()[3]) for ln in lines]
    assert engaged[0] == 1 and 0 in engaged and engaged.index(0) < len(engaged) - 1 and 1 in engaged[engaged.index(0):]
