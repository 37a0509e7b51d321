"""`python -m codegen mutate`: mutation testing of the solvers' plain C with universalmutator.

For each component: universalmutator (PyPI, `mutate FILE c`) writes every single-change mutant of
the component's plain C source (templates/sp_kf.c, sp_mpc.c, sp_plan.c).  Each mutant is compiled
with the project's strict flags at -O2 against the default configuration's generated headers:
- a mutant that does not compile is discarded (not a mutant a programmer could ship);
- a mutant whose object code is byte-identical to the original's is equivalent by construction
  (trivial compiler equivalence: the compiler proved it means the same);
- mutants with identical object code share one fate: one representative is tested per group.
A seeded random sample of the remaining groups (or all of them) is run against the tests that
exercise the component, each mutant in a scratch copy of the repository with the mutant in
templates/, with pytest stopping at the first failure; a mutant that fails a test, crashes or
times out is killed.  The report lists the kill rate per component and every survivor with its
change, for the survivors to be argued equivalent or killed by a new test.

Not part of the CI suite: a full run takes hours (see --sample).
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import hashlib
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ..generator import render
from ..host import build as cbuild

ROOT = Path(__file__).resolve().parents[2]

#: component -> (plain C source in templates/, the tests that exercise it, fastest first; the
#: sanitizer driver last, for the mutants whose only effect is an out-of-bounds access)
TESTS = {
    "kf": ("sp_kf.c", ["host_tests/test_kf.py", "host_tests/test_workspace.py", "host_tests/test_eigen.py",
                       "host_tests/test_sim.py", "host_tests/test_sanitizers.py"]),
    "mpc": ("sp_mpc.c", ["host_tests/test_mpc.py", "host_tests/test_workspace.py", "host_tests/test_mpc_reference.py",
                         "host_tests/test_bounded_time.py", "host_tests/test_closedloop.py",
                         "host_tests/test_sanitizers.py"]),
    "plan": ("sp_plan.c", ["host_tests/test_planner.py", "host_tests/test_workspace.py", "host_tests/test_bounded_time.py",
                           "host_tests/test_closedloop.py", "host_tests/test_sanitizers.py"]),
}
#: tests that compare with the committed generated/ or the packaged files: any change of a
#: template fails them, so they would kill every mutant without telling anything
DESELECT = ["host_tests/test_kf.py::test_generation_is_deterministic_and_generated_dir_is_current"]
#: what the scratch copy of the repository leaves out
COPY_IGNORE = shutil.ignore_patterns(".git", "docs", "out", "build", "_build", "__pycache__", "*.egg-info",
                                     ".pytest_cache", "*.so", "*.o")


@dataclasses.dataclass
class Mutant:
    index: int            # universalmutator's number
    line: int             # 1-based line of the change
    before: str
    after: str
    digest: str = ""      # of the object code; "" when it does not compile
    verdict: str = ""     # killed / survived / timeout / equivalent (TCE) / invalid / untested
    killer: str = ""      # the first failing test, or the reason
    seconds: float = 0.0


def _universalmutator() -> str:
    exe = shutil.which("mutate")
    if exe is None:
        raise SystemExit("error: mutate needs universalmutator's `mutate` command from the 'mutate' extra: "
                         "pip install 'suspended-payload-codegen[mutate]'")
    return exe


def generate_mutants(source: Path, work: Path) -> tuple[str, list[tuple[Mutant, str]]]:
    """universalmutator's mutants of source: (original text, [(mutant, mutant text)])."""
    work.mkdir(parents=True, exist_ok=True)
    src = work / source.name
    shutil.copy(source, src)
    mdir = work / "mutants"
    mdir.mkdir(exist_ok=True)
    subprocess.run([_universalmutator(), str(src), "c", "--noCheck", "--mutantDir", str(mdir)],
                   cwd=work, capture_output=True, text=True, check=True)
    original = src.read_text()
    orig_lines = original.splitlines()
    out = []
    for f in sorted(mdir.glob(f"{source.stem}.mutant.*{source.suffix}"), key=lambda p: int(p.name.split(".")[-2])):
        text = f.read_text()
        lines = text.splitlines()
        ln = next((i for i, (a, b) in enumerate(zip(orig_lines, lines)) if a != b), min(len(lines), len(orig_lines)))
        before = orig_lines[ln] if ln < len(orig_lines) else ""
        after = lines[ln] if ln < len(lines) else ""
        out.append((Mutant(int(f.name.split(".")[-2]), ln + 1, before.strip(), after.strip()), text))
    return original, out


def object_digest(text: str, name: str, gen_dir: Path, work: Path) -> str:
    """SHA-256 of the object code of text compiled as gen_dir/name (strict flags, -O2); "" if it
    does not compile.  Compiled under the component's own file name so that the object files of
    equivalent sources are byte-identical."""
    d = work / f"tce_{os.getpid()}_{threading.get_ident()}"   # one directory per compiling thread
    d.mkdir(parents=True, exist_ok=True)
    for f in gen_dir.iterdir():
        if f.suffix in (".h",) and not (d / f.name).exists():
            shutil.copy(f, d / f.name)
    (d / name).write_text(text)
    obj = d / (Path(name).stem + ".o")
    res = cbuild.compile_object(d / name, obj)
    if res.returncode != 0:
        return ""
    return hashlib.sha256(obj.read_bytes()).hexdigest()


def _scratch_repo(base: Path, k: int) -> Path:
    dst = base / f"repo{k}"
    if not dst.exists():
        shutil.copytree(ROOT, dst, ignore=COPY_IGNORE)
    return dst


def run_tests(repo: Path, source_name: str, text: str, tests: list[str], timeout: float) -> tuple[str, str, float]:
    """Put the mutant into repo/templates and run the tests: (verdict, first failure, seconds)."""
    target = repo / "templates" / source_name
    original = target.read_text()
    target.write_text(text)
    t0 = time.monotonic()
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests,
           *[f"--deselect={d}" for d in DESELECT]]
    env = _env(repo)
    try:
        res = subprocess.run(cmd, cwd=repo, capture_output=True, text=True, timeout=timeout, env=env)
        verdict = "survived" if res.returncode == 0 else "killed"
        killer = ""
        if res.returncode != 0:
            failed = [ln for ln in res.stdout.splitlines() if ln.startswith(("FAILED", "ERROR"))]
            killer = failed[0].split(" - ")[0] if failed else f"exit status {res.returncode}"
    except subprocess.TimeoutExpired:
        verdict, killer = "timeout", f"no result within {timeout:.0f} s"
    finally:
        target.write_text(original)
    return verdict, killer, time.monotonic() - t0


def _env(repo: Path) -> dict:
    """The tests' environment in a scratch copy: its own package first on the path (tests that start
    a Python of their own, e.g. the sanitizer checks, import codegen from there, not the checkout's)."""
    return dict(os.environ, PYTHONDONTWRITEBYTECODE="1",
                PYTHONPATH=os.pathsep.join([str(repo), *filter(None, [os.environ.get("PYTHONPATH")])]))


def _baseline_seconds(repo: Path, tests: list[str]) -> float:
    t0 = time.monotonic()
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests, *[f"--deselect={d}" for d in DESELECT]]
    res = subprocess.run(cmd, cwd=repo, capture_output=True, text=True, env=_env(repo))
    if res.returncode != 0:
        raise SystemExit(f"error: the unmutated tests fail in the scratch copy:\n{res.stdout[-3000:]}")
    return time.monotonic() - t0


def mutate_component(comp: str, out: Path, sample: int | None, seed: int, jobs: int, progress: bool = True,
                     max_mutants: int | None = None) -> dict:
    source_name, tests = TESTS[comp]
    source = render.template_dir() / source_name
    if not source.exists():
        raise SystemExit(f"error: {comp}: no plain C source templates/{source_name}")
    work = Path(tempfile.mkdtemp(prefix=f"sp_mutate_{comp}_"))
    from ..generator import derive, load_default, render_to_dir
    gen = render_to_dir(derive(load_default()), "double", work / "gen")
    repos = [_scratch_repo(work, k) for k in range(jobs)]
    base = _baseline_seconds(repos[0], tests)   # before the long compile: a broken selection fails at once
    original, mutants = generate_mutants(source, work / "um")
    generated = len(mutants)
    if max_mutants is not None and max_mutants < len(mutants):
        # a seeded random sample of the mutants before compiling (the compile of all of them is the
        # long part); the groups and the kill rate are then those of the sample
        mutants = sorted(random.Random(seed).sample(mutants, max_mutants), key=lambda mt: mt[0].index)
    ref = object_digest(original, source_name, gen, work)
    groups: dict[str, list[Mutant]] = {}
    texts = {}
    with cf.ThreadPoolExecutor(max_workers=jobs) as ex:     # the compiler runs in subprocesses
        it = ex.map(lambda mt: object_digest(mt[1], source_name, gen, work), mutants)
        if progress:
            from tqdm import tqdm
            it = tqdm(it, total=len(mutants), desc=f"{comp}: compile {len(mutants)} mutants", unit="mutant")
        digests = list(it)
    for (m, text), digest in zip(mutants, digests):
        m.digest = digest
        if not m.digest:
            m.verdict, m.killer = "invalid", "does not compile"
        elif m.digest == ref:
            m.verdict, m.killer = "equivalent", "object code identical to the original (TCE)"
        else:
            groups.setdefault(m.digest, []).append(m)
            texts[m.digest] = texts.get(m.digest, text)
    keys = sorted(groups)
    rng = random.Random(seed)
    chosen = keys if sample is None or sample >= len(keys) else sorted(rng.sample(keys, sample))
    timeout = max(120.0, 5.0 * base)
    results = {}
    with cf.ThreadPoolExecutor(max_workers=jobs) as ex:
        free = list(range(jobs))
        futs = {}
        pending = list(chosen)

        def submit(key):
            k = free.pop()
            futs[ex.submit(run_tests, repos[k], source_name, texts[key], tests, timeout)] = (key, k)

        while pending and free:
            submit(pending.pop(0))
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(chosen), desc=f"{comp}: test {len(chosen)} of {len(keys)} groups", unit="mutant")
        while futs:
            done, _ = cf.wait(futs, return_when=cf.FIRST_COMPLETED)
            for f in done:
                key, k = futs.pop(f)
                results[key] = f.result()
                free.append(k)
                if bar:
                    bar.update(1)
                if pending:
                    submit(pending.pop(0))
        if bar:
            bar.close()
    for key, members in groups.items():
        for m in members:
            if key in results:
                m.verdict, m.killer, m.seconds = results[key]
            else:
                m.verdict = "untested"
    all_m = [m for m, _ in mutants]
    tested = [groups[k][0] for k in chosen]
    killed = sum(m.verdict in ("killed", "timeout") for m in tested)
    survivors = [m for m in tested if m.verdict == "survived"]
    res = {
        "component": comp, "source": f"templates/{source_name}", "tests": tests, "seed": seed,
        "mutants_generated": generated, "mutants": len(all_m), "invalid": sum(m.verdict == "invalid" for m in all_m),
        "equivalent_tce": sum(m.verdict == "equivalent" for m in all_m),
        "groups": len(keys), "tested": len(tested), "killed": killed,
        "kill_rate": killed / len(tested) if tested else None,
        "baseline_seconds": base, "timeout_seconds": timeout,
        "survivors": [dataclasses.asdict(m) for m in survivors],
        "tested_mutants": [dataclasses.asdict(m) for m in tested],
    }
    (out / f"mutants_{comp}.json").write_text(json.dumps(res, indent=1) + "\n")
    shutil.rmtree(work, ignore_errors=True)
    return res


def report(results: list[dict]) -> str:
    lines = ["# Mutation testing of the solvers' C", "",
             "`python -m codegen mutate` (universalmutator over the plain C in templates/; one "
             "representative per group of mutants with identical object code; see codegen/devtools/mutate.py).", "",
             "| component | mutants | do not compile | equivalent (identical object code) | groups | tested | killed | kill rate |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        rate = "-" if r["kill_rate"] is None else f"{100 * r['kill_rate']:.1f} %"
        gen = r.get("mutants_generated", r["mutants"])
        count = f"{gen}" if gen == r["mutants"] else f"{gen} ({r['mutants']} sampled)"
        lines.append(f"| {r['component']} | {count} | {r['invalid']} | {r['equivalent_tce']} | {r['groups']} | "
                     f"{r['tested']} | {r['killed']} | {rate} |")
    for r in results:
        lines += ["", f"## {r['component']}: survivors ({len(r['survivors'])})", ""]
        for s in r["survivors"]:
            lines += [f"- line {s['line']} (mutant {s['index']}):", "  ```c", f"  - {s['before']}", f"  + {s['after']}", "  ```"]
    return "\n".join(lines) + "\n"


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--component", choices=(*TESTS, "all"), default="all")
    p.add_argument("--sample", type=int, default=None, metavar="N",
                   help="test a seeded random sample of N mutant groups per component (default: all)")
    p.add_argument("--max-mutants", type=int, default=None, metavar="M",
                   help="compile only a seeded random sample of M mutants per component (default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=2, help="mutants tested at once (each in its own copy of the repository)")
    p.add_argument("--out", type=Path, required=True, help="directory for report.md and mutants_<component>.json")


def main(args) -> int:
    if args.sample is not None and args.sample < 1:
        print("error: --sample: must be >= 1", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print("error: --jobs: must be >= 1", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    comps = list(TESTS) if args.component == "all" else [args.component]
    if args.max_mutants is not None and args.max_mutants < 1:
        print("error: --max-mutants: must be >= 1", file=sys.stderr)
        return 2
    results = [mutate_component(c, args.out, args.sample, args.seed, args.jobs, max_mutants=args.max_mutants)
               for c in comps]
    text = report(results)
    (args.out / "report.md").write_text(text)
    print(text)
    return 0

