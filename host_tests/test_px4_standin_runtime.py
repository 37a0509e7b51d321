"""The PX4 stand-in's runtime (host_tests/px4_standin/runtime) behaves as PX4 does where the
module relies on it: uORB publish/copy/queue/generation semantics, callbacks that schedule work
items, work queues and intervals on the simulated clock, tasks whose sleeps end at exact simulated
times, ModuleBase start/stop/status (also stop while a task runs), the orb_* C API, perf counters,
reset; and the lock-step clock makes runs deterministic whatever the real-time delays.

The behaviour checks live in a C++ test program (host_tests/px4_standin/checks/test_runtime.cpp:
each subtest asserts its expectations and prints "<name> OK"), built here with PX4's warning flags
three times: plain, -fsanitize=thread, and -fsanitize=address,undefined (a sanitizer report fails
the run).
"""
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
STANDIN = ROOT / "host_tests" / "px4_standin"
TESTDIR = STANDIN / "checks"
FLAGS = ["-std=c++17", "-Werror", "-Wall", "-Wextra", "-Wshadow", "-Wdouble-promotion", "-fno-exceptions", "-fno-rtti",
         "-O1", "-g", "-pthread"]
VARIANTS = {
    "plain": [],
    "tsan": ["-fsanitize=thread"],
    "asan": ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"],
}
SUBTESTS = ["pubsub", "queue", "callback", "interval", "sleep", "module", "capi", "perf", "reset", "concurrent", "wave"]
REPORTS = ("WARNING: ThreadSanitizer", "ERROR: AddressSanitizer", "ERROR: LeakSanitizer", "runtime error:")
TIMEOUT = 120  # [s] per run; the slowest (ThreadSanitizer, "all") takes about 2 s on the 2-core CI machine

pytestmark = pytest.mark.skipif(os.environ.get("SP_SANITIZE") == "1",
                                reason="builds its own ThreadSanitizer and ASan/UBSan variants in the plain pass")


def _env():
    # a preloaded libasan (the sanitized pass of .ci/run) must not leak into the compiler or the programs
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "ASAN_OPTIONS", "TSAN_OPTIONS")}
    env["TSAN_OPTIONS"] = "halt_on_error=1 second_deadlock_stack=1"
    env["ASAN_OPTIONS"] = "detect_leaks=1"
    return env


def _includes():
    """the stand-in's headers and the test's own topics"""
    return ["-I", str(STANDIN), "-I", str(TESTDIR)]


def _sanitizer_missing(cxx, flags, tmp):
    """the reason a sanitizer cannot be used (its runtime is missing), or None"""
    src = tmp / "probe.cpp"
    src.write_text("int main() { return 0; }\n")
    res = subprocess.run([cxx, *flags, str(src), "-o", str(tmp / "probe")], capture_output=True, text=True, env=_env())
    if res.returncode != 0:
        return f"{' '.join(flags)} cannot link: {res.stderr.strip()[-300:]}"
    run = subprocess.run([str(tmp / "probe")], capture_output=True, text=True, env=_env())
    return None if run.returncode == 0 else f"{' '.join(flags)} program does not run: {run.stderr.strip()[-300:]}"


@pytest.fixture(scope="module")
def programs(tmp_path_factory):
    """{variant: path of the test program, or the reason it is skipped}, the three built in parallel"""
    cxx = shutil.which("g++")
    assert cxx, "g++ is required"
    tmp = tmp_path_factory.mktemp("standin_runtime")
    sources = sorted(str(p) for p in (STANDIN / "runtime").glob("*.cpp")) + [str(TESTDIR / "test_runtime.cpp")]
    out, procs = {}, {}
    for name, extra in VARIANTS.items():
        reason = _sanitizer_missing(cxx, extra, tmp) if extra else None
        if reason:
            out[name] = reason
            continue
        exe = tmp / f"test_runtime_{name}"
        procs[name] = (exe, subprocess.Popen([cxx, *FLAGS, *extra, *_includes(), *sources, "-o", str(exe)],
                                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env()))
    for name, (exe, proc) in procs.items():
        log, _ = proc.communicate(timeout=600)
        assert proc.returncode == 0, f"{name} build failed:\n{log[-4000:]}"
        out[name] = exe
    return out


def _run(programs, variant, *args):
    exe = programs[variant]
    if not isinstance(exe, Path):
        pytest.skip(exe)
    return subprocess.run([str(exe), *args], capture_output=True, text=True, env=_env(), timeout=TIMEOUT)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_runtime_behaviour(programs, variant):
    """every subtest's assertions hold (pubsub, queue, callback, interval, sleep, module, capi,
    perf, reset, concurrent, wave), in each build, without a sanitizer report"""
    res = _run(programs, variant, "all")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-6000:]
    ok = [line[:-3] for line in res.stdout.splitlines() if line.endswith(" OK")]
    assert ok == SUBTESTS, res.stdout[-3000:]
    assert not any(r in res.stderr for r in REPORTS), res.stderr[-6000:]


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_lockstep_is_deterministic(programs, variant):
    """A scenario of two work queues (an interval item publishing, a callback item consuming), two
    tasks (3 ms and 7 ms sleeps) relaying a topic, with random real-time delays of 0..300 us in
    every step (a different random sequence per seed): the trace (simulated time, who, value) and
    the schedule digest are identical between seeds, between a run and its rerun after
    px4_standin_reset (checked inside), and between the plain and the sanitized builds (which run
    several times slower)."""
    traces = []
    for seed in ("1", "2"):
        res = _run(programs, variant, "determinism", seed)
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-6000:]
        assert not any(r in res.stderr for r in REPORTS), res.stderr[-6000:]
        lines = res.stdout.splitlines()
        assert lines[-1] == "determinism OK" and lines[-2].startswith("digest ")
        traces.append(lines)
    assert traces[0] == traces[1]
    trace = traces[0][:-2]
    assert len(trace) > 100
    # every actor ran, and at the simulated times their schedules imply (not real time)
    times = {who: [int(line.split()[0]) for line in trace if line.split()[1] == who]
             for who in ("producer", "relay", "consumer", "ticker")}
    assert times["producer"] == [1_000_000 + 10_000 * k for k in range(len(times["producer"]))]
    assert times["ticker"] == [1_000_000 + 7_000 * k for k in range(len(times["ticker"]))]
    assert all((t - 1_000_000) % 3_000 == 0 for t in times["relay"])
    assert times["consumer"] == times["relay"]   # the callback item runs at the instant of each relay
    if variant != "plain" and isinstance(programs["plain"], Path):
        plain = _run(programs, "plain", "determinism", "1")
        assert plain.stdout.splitlines() == traces[0]


def test_thread_sanitizer_sees_races_between_threads_of_one_wave(programs):
    """In concurrent mode (px4_standin_set_concurrent(1)) the threads runnable at one instant run at
    once, like PX4's lock-step SITL: at 20 instants a task's sleep ends at t and a work item is
    triggered by a publication at t (px4_standin_advance_before); both write one unsynchronized
    int, and ThreadSanitizer reports the race (100 of 100 runs tried; 12 of 20 before the wave's
    threads were made to start together, with one instant); serialized (the default, in "all" as
    subtest "wave") the same accesses are ordered and the run is clean. The plain build runs the
    concurrent case to its end."""
    res = _run(programs, "tsan", "wave_concurrent")
    assert res.returncode != 0 and "WARNING: ThreadSanitizer: data race" in res.stderr, res.stderr[-4000:]
    # the two accesses: the task's and the work item's (on its work queue's thread)
    assert "racy_main" in res.stderr and "px4::WorkQueue::Run" in res.stderr, res.stderr[-4000:]
    plain = _run(programs, "plain", "wave_concurrent")
    assert plain.returncode == 0 and plain.stdout.strip().endswith("wave_concurrent OK"), plain.stdout + plain.stderr


HEADERS = ["px4_platform_common/module.h", "px4_platform_common/atomic.h", "px4_platform_common/tasks.h",
           "px4_platform_common/time.h", "px4_platform_common/posix.h", "px4_platform_common/log.h",
           "px4_platform_common/defines.h", "px4_platform_common/px4_work_queue/WorkItem.hpp",
           "px4_platform_common/px4_work_queue/ScheduledWorkItem.hpp",
           "px4_platform_common/px4_work_queue/WorkQueue.hpp", "px4_platform_common/px4_work_queue/WorkQueueManager.hpp",
           "drivers/drv_hrt.h", "lib/perf/perf_counter.h", "uORB/Publication.hpp", "uORB/Subscription.hpp",
           "uORB/SubscriptionInterval.hpp", "uORB/SubscriptionCallback.hpp", "uORB/uORBManager.hpp",
           "sim/px4_standin_sim.h"]


def test_headers_stand_alone(tmp_path):
    """each of the runtime's headers compiles on its own with PX4's flags (includes what it uses)"""
    cxx = shutil.which("g++")
    assert cxx
    srcs = []
    for i, h in enumerate(HEADERS):
        src = tmp_path / f"h{i}.cpp"
        src.write_text(f'#define MODULE_NAME "h"\n#include <{h}>\n')
        srcs.append(str(src))
    res = subprocess.run([cxx, *FLAGS, "-fsyntax-only", *_includes(), *srcs], capture_output=True, text=True, env=_env())
    assert res.returncode == 0, res.stderr[-4000:]
