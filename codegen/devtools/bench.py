"""Benchmarks: the generated solvers against the anchors, in one process, on the same inputs.

`python -m codegen bench mpc` times the generated MPC (C, in-process, timed in C by
codegen/devtools/csrc/mpc_bench.c around each call) and DAQP's C library on the same three blocks (built
from the installed version's source distribution; timed in C around the same step, its linear terms
and bounds formed in C: codegen/devtools/csrc/mpc_daqp_blocks.c) on the same QP instances, each
repeated and the fastest repetition kept, warm starts reproduced exactly for every repetition.
`bench planner` times the generated planner and HPIPM (through CasADi) and piqp on the same three
blocks.  Every peer's solutions are compared with the generated code's (DU_TOL, PLAN_AGREE): a
peer that disagrees gets no ratio and the command exits 2 (main, disagreements).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .._extras import check
from ..generator import config as cfgmod
from ..generator import derive, render_all
from ..host.handles import Mpc
from ..generator import render_to_dir
from ..sim import closedloop as cl


def _instances(cfg, problem, gen_dir, seed: int):
    """(closed-loop sequence, cold-start jump instances) as lists of (x, u_last, ref): the jumps
    from states of the loop, the payload reference 5 m from the payload in x or y, the command
    columns those of the loop's reference at that step (the command target under the estimated
    disturbance; the hover command without disturbance states)."""
    wp = cl.square_waypoints(2.0, steps=8)
    rec = cl.run(cfg, cl.step_reference(wp), float(wp[-1, 0]) + 2.0, problem=problem, gen_dir=gen_dir,
                 record_qp=True, seed=seed)
    seq = rec.qp_instances
    rng = np.random.default_rng(seed)
    jumps = []
    for k in rng.choice(len(seq), size=200, replace=False):
        x, u, r = seq[k]
        ref = np.zeros((cfg.mpc.horizon, 6))
        step = np.zeros(3)
        step[rng.integers(0, 2)] = rng.choice([-5.0, 5.0])
        ref[:, 0:3] = rec.payload[k] + step
        ref[:, 3:6] = np.asarray(r)[:, 3:6]
        jumps.append((x, u, ref))
    return seq, jumps


#: the scenario at the limits: payload reference steps of this size [m], alternating on x and y, at
#: this spacing [s] (a square of LIMITS_STEP m flown step by step)
LIMITS_STEP, LIMITS_SPACING = 40.0, 8.0


def _limits_instances(cfg, problem, gen_dir, seed: int):
    """A closed loop (filter + MPC, estimated state) whose reference jumps LIMITS_STEP m at a
    time: the tilt bound is reached after each step and the (soft) velocity bound while the payload
    covers the distance, for seconds at a time (the evaluation's missions never reach a bound)."""
    s = LIMITS_STEP
    pts = [(s, 0.0), (s, s), (0.0, s), (0.0, 0.0)]
    wp = np.array([[1.0 + LIMITS_SPACING * i, x, y, -2.0] for i, (x, y) in enumerate([(0.0, 0.0), *pts])])
    rec = cl.run(cfg, cl.step_reference(wp), float(wp[-1, 0]) + LIMITS_SPACING, problem=problem,
                 gen_dir=gen_dir, record_qp=True, seed=seed)
    return rec.qp_instances


CSRC = Path(__file__).resolve().parent / "csrc"


class _MpcBench(Mpc):
    """The generated MPC linked with the C timing helper (codegen/devtools/csrc/mpc_bench.c)."""

    def __init__(self, gen_dir: Path, opt: str):
        from ..host import build as cbuild
        super().__init__(gen_dir, build_dir=cbuild.BUILD_CACHE / ("bench" + opt.replace(" ", "_")), opt=opt)
        lib_path = self._c.path.with_name(self._c.path.stem + "_timer.so")
        if not lib_path.exists():
            cbuild.compile_shared([Path(gen_dir) / "sp_mpc.c", CSRC / "mpc_bench.c"], lib_path,
                                  opt=opt.split()[0], extra_flags=[*opt.split()[1:], f"-I{gen_dir}"])
        self.ffi.cdef("double sp_bench_mpc(sp_mpc_memory *, const sp_mpc_memory *, sp_mpc_workspace *, "
                      "const sp_mpc_real *, const sp_mpc_real *, const sp_mpc_real *, sp_mpc_output *, int, int);")
        self.lib = self.ffi.dlopen(str(lib_path))
        self.reset()


# ---- DAQP's C library on the MPC's blocks (codegen/devtools/csrc/mpc_daqp_blocks.c) ----------------
#: DAQP's C sources are built with these flags, the fastest of those measured here side by side
#: (docs/performance.md): DAQP's own Python build (its setup.py: -O3 and the fast-math subset below;
#: without its -DPROFILING, whose timer this harness does not need) with -funroll-loops, 8 % faster
DAQP_CFLAGS = ("-O3", "-funroll-loops", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math")
#: DAQP's primal tolerance, as for the coupled comparison (the generated solver's is 1e-9 too)
DAQP_PRIMAL_TOL = 1e-9


def _daqp_sources(version: str) -> Path:
    """DAQP's C sources (csrc/) from the source distribution of the installed version, downloaded
    once with pip into the build cache."""
    import shutil
    import subprocess
    import sys
    import tarfile
    import tempfile
    from ..host import build as cbuild
    root = cbuild.BUILD_CACHE / f"daqp-{version}-src"
    if (root / "csrc" / "src" / "daqp.c").exists():
        return root / "csrc"
    cbuild.BUILD_CACHE.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cbuild.BUILD_CACHE) as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", "daqp",
               "--disable-pip-version-check", "-q", "-d", tmp, f"daqp=={version}"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        sdists = sorted(Path(tmp).glob(f"daqp-{version}.tar.gz"))
        if res.returncode != 0 or not sdists:
            raise RuntimeError(f"bench mpc: could not download DAQP {version}'s source distribution "
                               f"({' '.join(cmd)}):\n{res.stderr.strip()}")
        with tarfile.open(sdists[0]) as tf:
            try:
                tf.extractall(tmp, filter="data")
            except TypeError:   # Python before 3.11.4: no extraction filters
                tf.extractall(tmp)
        unpacked = Path(tmp) / f"daqp-{version}"
        if not (unpacked / "csrc" / "src" / "daqp.c").exists():
            raise RuntimeError(f"bench mpc: DAQP {version}'s source distribution has no csrc/src/daqp.c")
        if root.exists():
            shutil.rmtree(root)
        unpacked.rename(root)   # in the same directory: one rename
    return root / "csrc"


def _daqp_blocks_library(cflags=DAQP_CFLAGS) -> Path:
    """The harness linked with DAQP's C library (the installed daqp package's version, its sources
    compiled with cflags once per version and flags; the harness with the strict flags)."""
    import hashlib
    import importlib.metadata
    import os
    import subprocess
    from ..host import build as cbuild
    version = importlib.metadata.version("daqp")
    if tuple(int(v) for v in version.split(".")[:2]) < (0, 11):
        raise RuntimeError(f"bench mpc: the DAQP harness uses DAQP 0.11's C API (per-row soft weights); "
                           f"daqp {version} is installed: pip install 'daqp>=0.11'")
    src = _daqp_sources(version)
    flags = [*cflags, *cbuild.sanitize_flags()]
    tag = hashlib.sha256(" ".join(flags).encode()).hexdigest()[:12]
    objdir = cbuild.BUILD_CACHE / f"daqp-{version}-obj-{tag}"
    sources = sorted((src / "src").glob("*.c"))
    if not all((objdir / (c.stem + ".o")).exists() for c in sources):
        objdir.mkdir(parents=True, exist_ok=True)
        for c in sources:
            tmp = objdir / f"{c.stem}.{os.getpid()}.tmp.o"
            cmd = [cbuild.cc(), *flags, "-fPIC", "-I", str(src / "include"), "-c", str(c), "-o", str(tmp)]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                raise RuntimeError(f"compilation failed: {' '.join(cmd)}\n{res.stderr}")
            os.replace(tmp, objdir / (c.stem + ".o"))
    harness = CSRC / "mpc_daqp_blocks.c"
    digest = hashlib.sha256(harness.read_bytes() + " ".join(flags).encode() + version.encode()).hexdigest()[:16]
    lib = cbuild.BUILD_CACHE / f"libsp_daqp_blocks_{digest}.so"
    if not lib.exists():
        tmp = lib.with_name(f"{lib.stem}.{os.getpid()}.tmp.so")
        cbuild.compile_shared([harness, *[objdir / (c.stem + ".o") for c in sources]], tmp, opt="-O2",
                              extra_flags=["-I", str(src / "include")])
        os.replace(tmp, lib)
    return lib


_BD_CDEF = """
typedef struct bd_set bd_set;
bd_set *sp_bd_setup(int *status, int nb, int nref, int nd, int check_unconstrained, const int *nz, const int *nc,
    const int *vars, const double *H, const double *A, const int *soft, const double *rho_w, double primal_tol,
    const int *nfx, const int *fx_idx, const double *fx, const int *nfr, const int *fr_idx, const double *fr,
    const double *f0, const int *ncx, const int *cx_idx, const double *cx, const double *hu, const double *hl);
void sp_bd_reset(bd_set *S);
void sp_bd_form(bd_set *S, const double *x, const double *u_last, const double *ref, double *f, double *bu, double *bl);
double sp_bd_bench(bd_set *S, const double *x, const double *u_last, const double *ref, int reps, int cold,
    double *z, int *exitflag, int *iters, int *n_active, int *differ);
void sp_bd_free(bd_set *S);
"""


class DaqpBlocks:
    """DAQP's C library on the MPC's QP split as the generated solver splits it (blocks=None: the
    generator's blocks; or a list of (vars, cons) index arrays, e.g. one block for the coupled QP).

    Each block's data comes from the condensed QP (problem.mpc_qp): H and A restricted to the
    block, the linear term f = F_xi (xi - xi_hover) + F_d d + F_r r + f_0 and the constraint
    offsets c = A_xi (xi - xi_hover) + A_d d + a_0 as tables over the columns of xi = [x (13);
    u_last; d] and of ref that they depend on (the hover offsets folded into the constants; d: the
    disturbance states at the end of x, none without them), the velocity rows soft with the
    generated solver's penalty 1/2 rho s^2 (DAQP's per-row weight 1/rho)."""

    def __init__(self, problem, blocks=None, check_unconstrained: bool = True,
                 primal_tol: float = DAQP_PRIMAL_TOL, cflags=DAQP_CFLAGS):
        check("bench", "daqp")
        import cffi
        c = problem.mpc_qp
        if blocks is None:
            blocks = [(b.vars, b.cons) for b in problem.mpc_blocks]
        self.nz, self.nc, self.nref, self.nd = c.nz, c.nc, c.N * 6, c.nd
        self.nx = c.xi_hover.size - 3 + c.nd      # the state x given to a solve: the model's, then d
        # the columns of xi = [x (13); u_last (3); d (nd)]: d enters f and the velocity rows' offsets
        F_xi = np.hstack([c.F_xi, c.F_d]) if c.nd else c.F_xi
        A_xi = np.hstack([c.A_xi, c.A_d]) if c.nd else c.A_xi
        xh = np.concatenate([c.xi_hover, np.zeros(c.nd)])
        arr = {k: [] for k in ("nz", "nc", "vars", "H", "A", "soft", "rho_w", "nfx", "fx_idx", "fx", "nfr",
                               "fr_idx", "fr", "f0", "ncx", "cx_idx", "cx", "hu", "hl")}
        self.cons = []
        for vars_, cons in blocks:
            vars_, cons = np.asarray(vars_, int), np.asarray(cons, int)
            Fx, Fr, Cx = F_xi[vars_], c.F_r[vars_], A_xi[cons]
            fx_cols = np.flatnonzero(np.any(Fx != 0.0, axis=0))
            fr_cols = np.flatnonzero(np.any(Fr != 0.0, axis=0))
            cx_cols = np.flatnonzero(np.any(Cx != 0.0, axis=0))
            c0 = c.a_0[cons] - Cx @ xh
            arr["nz"].append(vars_.size)
            arr["nc"].append(cons.size)
            arr["vars"].append(vars_)
            arr["H"].append(c.H[np.ix_(vars_, vars_)].ravel())
            arr["A"].append(c.A[np.ix_(cons, vars_)].ravel())
            arr["soft"].append(c.soft[cons].astype(int))
            arr["rho_w"].append(np.where(c.soft[cons], 1.0 / c.rho, 0.0))
            arr["nfx"].append(fx_cols.size)
            arr["fx_idx"].append(fx_cols)
            arr["fx"].append(Fx[:, fx_cols].T.ravel())        # column by column
            arr["nfr"].append(fr_cols.size)
            arr["fr_idx"].append(fr_cols)
            arr["fr"].append(Fr[:, fr_cols].T.ravel())
            arr["f0"].append(c.f_0[vars_] - Fx @ xh)
            arr["ncx"].append(cx_cols.size)
            arr["cx_idx"].append(cx_cols)
            arr["cx"].append(Cx[:, cx_cols].T.ravel())
            arr["hu"].append(c.hi[cons] - c0)
            arr["hl"].append(c.lo[cons] - c0)
            self.cons.append(cons)
        self.ffi = cffi.FFI()
        self.ffi.cdef(_BD_CDEF)
        self.lib = self.ffi.dlopen(str(_daqp_blocks_library(tuple(cflags))))
        ints = {"nz", "nc", "vars", "soft", "nfx", "fx_idx", "nfr", "fr_idx", "ncx", "cx_idx"}
        self._keep = {}
        for k, v in arr.items():   # one entry per block, or the blocks' arrays one after another
            a = np.ascontiguousarray(np.array(v) if k in ("nz", "nc", "nfx", "nfr", "ncx") else np.concatenate(v),
                                     dtype=np.int32 if k in ints else np.float64)
            if a.size == 0:
                a = np.zeros(1, dtype=a.dtype)
            self._keep[k] = a
        p = {k: self.ffi.cast("int *" if k in ints else "double *", a.ctypes.data) for k, a in self._keep.items()}
        status = self.ffi.new("int *")
        self.set = self.lib.sp_bd_setup(status, len(blocks), self.nref, self.nd, int(bool(check_unconstrained)), p["nz"],
                                        p["nc"], p["vars"], p["H"], p["A"], p["soft"], p["rho_w"], float(primal_tol),
                                        p["nfx"], p["fx_idx"], p["fx"], p["nfr"], p["fr_idx"], p["fr"], p["f0"],
                                        p["ncx"], p["cx_idx"], p["cx"], p["hu"], p["hl"])
        if self.set == self.ffi.NULL:
            raise RuntimeError(f"bench mpc: DAQP setup of the blocks failed (status {status[0]})")
        self.set = self.ffi.gc(self.set, self.lib.sp_bd_free)
        self._z = np.zeros(self.nz)
        self._f = np.zeros(self.nz)
        self._bu = np.zeros(self.nc)
        self._bl = np.zeros(self.nc)
        self._ints = self.ffi.new("int[4]")

    def _ptr(self, a):
        return self.ffi.cast("double *", a.ctypes.data)

    def _inst(self, x, u_last, ref):
        x = np.ascontiguousarray(x, dtype=np.float64)
        r = np.ascontiguousarray(np.asarray(ref, dtype=np.float64).ravel())
        if x.size != self.nx or r.size != self.nref:   # the C reads exactly these many
            raise ValueError(f"DaqpBlocks: x has {x.size} entries, ref {r.size} (expected {self.nx}, {self.nref})")
        return x, np.ascontiguousarray(u_last, dtype=np.float64), r

    def form(self, x, u_last, ref):
        """(f, bupper, blower) that DAQP is given (f in du order; the bounds block after block, rows
        in the order of self.cons)."""
        x, u, r = self._inst(x, u_last, ref)
        self.lib.sp_bd_form(self.set, self._ptr(x), self._ptr(u), self._ptr(r), self._ptr(self._f),
                            self._ptr(self._bu), self._ptr(self._bl))
        return self._f.copy(), self._bu.copy(), self._bl.copy()

    def reset(self):
        self.lib.sp_bd_reset(self.set)

    def solve(self, x, u_last, ref, reps: int = 1, cold: bool = False):
        """One instance: (fastest time [us], du, worst exit flag, iterations, working-set size,
        whether the repetitions differed)."""
        x, u, r = self._inst(x, u_last, ref)
        n = self._ints
        ns = self.lib.sp_bd_bench(self.set, self._ptr(x), self._ptr(u), self._ptr(r), int(reps), int(bool(cold)),
                                  self._ptr(self._z), n + 0, n + 1, n + 2, n + 3)
        return ns * 1e-3, self._z.copy(), int(n[0]), int(n[1]), int(n[2]), bool(n[3])


def _daqp_blocks_steps(peer: DaqpBlocks, instances, warm: bool, reps: int):
    """Per instance: fastest time [us], iterations (all blocks), du, worst exit flag."""
    peer.reset()
    for x, u, r in instances:
        t, z, flag, it, _, differ = peer.solve(x, u, r, reps=reps, cold=not warm)
        if differ:
            raise RuntimeError("bench mpc: DAQP's repetitions of one instance differ (the restored start is not the same)")
        yield t, it, z, flag


def _ours_steps(mpc: Mpc, instances, warm: bool, reps: int):
    """Per instance: fastest time [us], iterations, du, status, and whether a soft and a hard row
    are in the working set at the solution."""
    lib, ffi = mpc.lib, mpc.ffi
    mpc.reset()
    start = ffi.new("sp_mpc_memory *")
    for x, u, r in instances:
        mpc._load(x, u, r)
        ffi.memmove(start, mpc.mem, ffi.sizeof("sp_mpc_memory"))
        ns = lib.sp_bench_mpc(mpc.mem, start, mpc.work, mpc._x, mpc._u, mpc._r, mpc.out, reps, 0 if warm else 1)
        active = mpc.active_set()
        yield (ns * 1e-3, mpc.out.iterations, mpc.z.copy(), mpc.out.status,
               any(k >= mpc.nc_hard for k in active), any(k < mpc.nc_hard for k in active))


def _columns(rows):
    """Per-instance tuples to one array per field (solutions as a list of arrays)."""
    return [list(c) if isinstance(c[0], np.ndarray) else np.array(c) for c in zip(*rows)]


def _time_side_by_side(mpc: Mpc, peer: DaqpBlocks, instances, warm: bool, reps: int):
    """The generated solver and DAQP on the blocks instance by instance (one's repetitions, then the
    other's), so that a change in the machine's load falls on both alike; each keeps its own warm
    start.  Returns (t, iterations, du, status, soft, hard) of the generated solver and
    (t, iterations, du, exit flag) of DAQP."""
    rows = list(zip(_ours_steps(mpc, instances, warm, reps), _daqp_blocks_steps(peer, instances, warm, reps)))
    return _columns([a for a, _ in rows]), _columns([b for _, b in rows])


def _summary(t, it):
    return {"median_us": float(np.median(t)), "max_us": float(np.max(t)),
            "iterations_median": float(np.median(it)), "iterations_max": int(np.max(it))}


#: the largest |du| difference between DAQP on the blocks and the generated solver accepted as the
#: same solution, where both report their optimum.  Both solve the same strictly convex QP (one
#: solution) and stop when every row holds to a primal tolerance of 1e-9 (the generated solver's
#: relative to 1 + |bound|, DAQP's on its normalized rows) with the multipliers of their working
#: sets exact, so their du differ by round-off amplified by the block's conditioning.  Measured
#: (double, -O2, every instance of the three scenarios), the largest: the shipped default (16
#: states, d in the linear terms, which reach 3e5) 7.2e-10 on a cold jump (closed loop 1.5e-10,
#: limits 1.9e-10); the paper's design (13 states) 3.6e-10.  2e-9 is about 3x the largest.  A
#: wrong peer problem is far outside: the same QP without d is 4.5 off on the shipped default, one
#: Hessian entry 1e-4 off moves du by far more (host_tests/test_bench_mpc.py).
DU_TOL = 2e-9


def _compare(z_o, z_b, ok):
    """(max |du diff| where ok, count beyond DU_TOL there, max |du diff| elsewhere or None)."""
    d = np.array([np.abs(a - b).max() for a, b in zip(z_o, z_b)])
    return (float(d[ok].max()) if ok.any() else None, int(np.sum(d[ok] > DU_TOL)),
            float(d[~ok].max()) if (~ok).any() else None)


#: the scenarios of bench_mpc, in order: (name, warm-started)
MPC_SCENARIOS = (("closed_loop", True), ("cold_jump", False), ("limits", True))


def _machine() -> dict:
    """What the timings ran on: the CPU, its cores and the load averages (1, 5, 15 min) now."""
    import os
    import platform
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "load_average": [round(v, 2) for v in os.getloadavg()]}


def _config_ids(cfg, gen_dirs: dict) -> dict:
    """What was measured: the configuration (name, digest) and the generated code's stamp per
    precision (manifest.json: the bytes it stands for)."""
    stamps = {p: json.loads((Path(d) / "manifest.json").read_text())["stamp"] for p, d in gen_dirs.items()}
    return {"config": cfg.name, "config_digest": cfg.digest(), "generated_stamp": stamps}


def bench_mpc(cfg, reps: int = 15, seed: int = 0, opt: str = "-O2", progress: bool = True,
              scenarios=tuple(n for n, _ in MPC_SCENARIOS), max_instances: int | None = None) -> dict:
    """The generated MPC against DAQP's C library on the same blocks (timed in C around the same
    step: codegen/devtools/csrc/mpc_daqp_blocks.c) in three scenarios: the closed loop on the square
    (warm), cold starts after a 5 m jump, and a closed loop at the limits (warm).  Every solution
    DAQP returns is compared with the generated one (DU_TOL); res["peers"] says whether each peer
    agrees (a peer that does not has no ratio in res).  scenarios: a subset of MPC_SCENARIOS'
    names; max_instances: the first this many instances of each (None: all)."""
    import importlib.metadata
    check("bench", "tqdm", "daqp")
    from tqdm import tqdm
    known = [n for n, _ in MPC_SCENARIOS]
    if not scenarios or any(s not in known for s in scenarios):
        raise ValueError(f"scenarios: expected a subset of {known}, got {list(scenarios)}")
    machine_before = _machine()
    problem = derive(cfg)
    gen = render_to_dir(problem, "double")
    steps = []
    if "closed_loop" in scenarios or "cold_jump" in scenarios:
        seq, jumps = _instances(cfg, problem, gen, seed)
        steps += [("closed_loop", seq, True)] if "closed_loop" in scenarios else []
        steps += [("cold_jump", jumps, False)] if "cold_jump" in scenarios else []
    if "limits" in scenarios:
        steps.append(("limits", _limits_instances(cfg, problem, gen, seed), True))
    if max_instances is not None:
        steps = [(n, inst[:max_instances], w) for n, inst, w in steps]
    mpc = _MpcBench(gen, opt)
    target = [f for f in opt.split() if f.startswith("-m")]   # a target ISA given to the generated code applies to DAQP too
    daqp_flags = [*DAQP_CFLAGS, *target]
    peer = DaqpBlocks(problem, cflags=daqp_flags)
    out = {"benchmark": "mpc", **_config_ids(cfg, {"double": gen}), "state_size": mpc.nx, "disturbance_states": mpc.nd,
           "opt_flags": opt, "reps": reps,
           "timing": "fastest of reps per instance, timed in C around one step from (x, u_last, ref) to du: the generated "
                     "sp_mpc_solve; DAQP forming each block's linear term and bounds, daqp_update_ldp and daqp_solve",
           "daqp_blocks_build": {"version": importlib.metadata.version("daqp"), "cflags": " ".join(daqp_flags),
                                 "unconstrained_check": True},
           "du_tolerance": DU_TOL, "machine_before": machine_before, "scenarios": {}}
    bar = tqdm(total=len(steps), desc="bench mpc", disable=not progress)
    pooled = {"generated": [], "daqp_blocks": []}
    agree = {"compared": 0, "beyond_tolerance": 0, "not_solved": 0, "max_abs_du_diff": 0.0}
    for name, inst, warm in steps:
        (t_o, i_o, z_o, st_o, soft_o, hard_o), (t_b, i_b, z_b, fl_b) = _time_side_by_side(mpc, peer, inst, warm, reps)
        bar.update()
        opt_o = st_o == 0
        d_b, beyond, d_b_capped = _compare(z_o, z_b, opt_o & (fl_b > 0))
        s_o, s_b = _summary(t_o, i_o), _summary(t_b, i_b)
        # the same work: the instances both solved to their optimum (a solve the generated solver
        # stopped at a cap, e.g. WORKSET_FULL at the configured working-set capacity, did less)
        same = opt_o & (fl_b > 0)
        not_solved = int(np.sum(opt_o & (fl_b <= 0)))   # the generated solver's optimum, DAQP none
        agree["compared"] += int(same.sum())
        agree["beyond_tolerance"] += beyond
        agree["not_solved"] += not_solved
        agree["max_abs_du_diff"] = max(agree["max_abs_du_diff"], d_b or 0.0)
        pooled["generated"].append(t_o[same])
        pooled["daqp_blocks"].append(t_b[same])
        out["scenarios"][name] = {
            "instances": len(inst), "warm_start": warm,
            "instances_with_hard_active": int(hard_o.sum()),
            "instances_with_soft_active": int(soft_o.sum()),
            "longest_active_run": _longest_run(hard_o | soft_o),
            "statuses": {str(int(k)): int(v) for k, v in zip(*np.unique(st_o, return_counts=True))},
            "solvers": {
                "generated": s_o,
                "daqp_blocks": dict(s_b, exit_flags={str(int(k)): int(v) for k, v in zip(*np.unique(fl_b, return_counts=True))},
                                    compared=int(same.sum()), max_abs_du_diff=d_b,
                                    beyond_tolerance=beyond, not_solved=not_solved,
                                    max_abs_du_diff_not_optimal=d_b_capped)},
            "ratio_median_vs_daqp_blocks": float(np.median(t_o[same]) / np.median(t_b[same])) if same.any() else None,
            "ratio_max_vs_daqp_blocks": float(t_o[same].max() / t_b[same].max()) if same.any() else None,
            "instances_both_optimal": int(same.sum()),
            # every instance, capped solves included
            "ratio_median_vs_daqp_blocks_all_instances": s_o["median_us"] / s_b["median_us"],
            "ratio_max_vs_daqp_blocks_all_instances": s_o["max_us"] / s_b["max_us"],
            # instance by instance (generated / DAQP on the blocks), and over the instances with a row active
            "ratio_per_instance_percentiles": {f"p{q}": float(np.percentile(t_o / t_b, q)) for q in (10, 50, 90, 99)},
            "active_instances": _active_summary(t_o, t_b, hard_o | soft_o),
        }
    bar.close()
    g, b = np.concatenate(pooled["generated"]), np.concatenate(pooled["daqp_blocks"])
    out["instances_both_optimal"] = int(g.size)
    if g.size:
        out["ratio_median_vs_daqp_blocks"] = float(np.median(g) / np.median(b))
        out["ratio_max_vs_daqp_blocks"] = float(g.max() / b.max())
        sc = [v for v in out["scenarios"].values() if v["ratio_median_vs_daqp_blocks"] is not None]
        out["ratio_median_vs_daqp_blocks_worst_scenario"] = max(v["ratio_median_vs_daqp_blocks"] for v in sc)
        out["ratio_max_vs_daqp_blocks_worst_scenario"] = max(v["ratio_max_vs_daqp_blocks"] for v in sc)
    agree["agrees"] = agree["beyond_tolerance"] == 0 and agree["not_solved"] == 0 and agree["compared"] > 0
    agree["tolerance"] = DU_TOL
    out["peers"] = {"daqp_blocks": agree}
    out["all_agree"] = agree["agrees"]
    out["machine_after"] = _machine()
    _drop_ratios(out, [p for p, a in out["peers"].items() if not a["agrees"]])
    return out


def _drop_ratios(res: dict, peers):
    """Remove every ratio against the given peers from res (their times compare other work)."""
    def walk(d):
        for k in list(d):
            if k.startswith("ratio") and any(f"_vs_{p}" in k for p in peers):
                del d[k]
            elif k == "active_instances" and "daqp_blocks" in peers:
                d[k] = None
            elif isinstance(d[k], dict):
                walk(d[k])
    if peers:
        walk(res)
        for sc in res.get("scenarios", {}).values():   # MPC: the per-instance ratios are DAQP's
            sc.pop("ratio_per_instance_percentiles", None)


def disagreements(res: dict, what: str) -> list[str]:
    """One `error:` line per peer of res["peers"] that does not agree with the generated code:
    the peer, how many instances (of how many compared) and the largest difference."""
    lines = []
    for peer, a in res.get("peers", {}).items():
        if a["agrees"]:
            continue
        if what == "mpc":
            n = a["beyond_tolerance"] + a["not_solved"]
            lines.append(f"error: bench mpc: {peer} disagrees with the generated MPC on {n} of {a['compared'] + a['not_solved']} "
                         f"instances ({a['beyond_tolerance']} beyond |du| {a['tolerance']:.0e}, {a['not_solved']} not solved "
                         f"where the generated solver is optimal; largest |du| difference {a['max_abs_du_diff']:.3g}): "
                         f"no ratio against it")
        else:
            lines.append(f"error: bench planner: {peer} disagrees with the generated plan on {a['disagreeing']} of "
                         f"{a['problems']} problems (largest |trajectory or du| difference {a['max_abs_diff']:.3g}, "
                         f"bound {a['tolerance_traj_du']:.0e}; largest relative cost difference {a['max_rel_cost_diff']:.3g}, "
                         f"bound {a['tolerance_rel_cost']:.0e}{'' if a['solved'] else '; not solved on every problem'}): "
                         f"no ratio against it")
    return lines


def _active_summary(t_o, t_b, active):
    """Medians and maxima over the instances whose generated solution has a row active."""
    if not active.any():
        return None
    a, b = t_o[active], t_b[active]
    return {"instances": int(active.sum()), "generated_median_us": float(np.median(a)),
            "daqp_blocks_median_us": float(np.median(b)), "ratio_median": float(np.median(a) / np.median(b)),
            "ratio_max": float(a.max() / b.max())}


def _longest_run(flags) -> int:
    best = cur = 0
    for f in flags:
        cur = cur + 1 if f else 0
        best = max(best, cur)
    return int(best)


def _load_line(res: dict) -> str:
    a, b = res.get("machine_before"), res.get("machine_after")
    if not a:
        return ""
    la = lambda m: "/".join(f"{v:.2f}" for v in m["load_average"])   # noqa: E731
    return f"machine: {a['cpu']}, {a['cores']} cores, load average (1/5/15 min) {la(a)} before" + \
        (f", {la(b)} after" if b else "")


def print_mpc(res: dict):
    bd = res["daqp_blocks_build"]
    has = "ratio_median_vs_daqp_blocks" in res
    print(f"MPC benchmark (config {res['config']} {res['config_digest'][:12]}, {res['state_size']} states, generated C "
          f"built with {res['opt_flags']}, DAQP {bd['version']} built with {bd['cflags']}; fastest of {res['reps']} "
          f"repetitions per instance)")
    print("  daqp_blocks: DAQP's C library on the same three blocks, timed in C around the same step "
          "(linear terms and bounds formed in C)")
    print(f"  {_load_line(res)}")
    for name, sc in res["scenarios"].items():
        print(f"\n{name}: {sc['instances']} instances, warm start {sc['warm_start']}, hard rows active in "
              f"{sc['instances_with_hard_active']}, soft rows in {sc['instances_with_soft_active']} (longest run "
              f"{sc['longest_active_run']}), statuses {sc['statuses']}")
        print(f"  {'solver':<12} {'median [us]':>12} {'max [us]':>10} {'it med':>7} {'it max':>7} {'max |du diff|':>14}")
        for s, v in sc["solvers"].items():
            d = v.get("max_abs_du_diff")
            print(f"  {s:<12} {v['median_us']:12.1f} {v['max_us']:10.1f} {v['iterations_median']:7.1f} "
                  f"{v['iterations_max']:7d} {('' if d is None else f'{d:.2e}'):>14}")
        b = sc["solvers"]["daqp_blocks"]
        capped = b["max_abs_du_diff_not_optimal"]
        print(f"  DAQP on the blocks vs generated: {b['compared']} instances compared (both optimal), "
              f"{b['beyond_tolerance']} beyond {res['du_tolerance']:.0e}, {b['not_solved']} not solved by DAQP"
              + ("" if capped is None else f"; where the generated solver stopped at a cap: up to {capped:.2e}"))
        if has and sc.get("ratio_median_vs_daqp_blocks") is not None:
            print(f"  ratio generated / DAQP on the blocks ({sc['instances_both_optimal']} instances both solved to the optimum): "
                  f"median {sc['ratio_median_vs_daqp_blocks']:.3f}, max {sc['ratio_max_vs_daqp_blocks']:.3f}; every instance, "
                  f"capped ones included: median {sc['ratio_median_vs_daqp_blocks_all_instances']:.3f}, "
                  f"max {sc['ratio_max_vs_daqp_blocks_all_instances']:.3f}")
            pr, act = sc["ratio_per_instance_percentiles"], sc["active_instances"]
            print(f"  per instance: p10 {pr['p10']:.2f}, p50 {pr['p50']:.2f}, p90 {pr['p90']:.2f}, p99 {pr['p99']:.2f}"
                  + ("" if act is None else f"; the {act['instances']} with a row active: median {act['generated_median_us']:.1f} "
                     f"vs {act['daqp_blocks_median_us']:.1f} us (ratio {act['ratio_median']:.3f})"))
    if has:
        print(f"\nall {res['instances_both_optimal']} instances both solved: ratio generated / DAQP on the blocks: median "
              f"{res['ratio_median_vs_daqp_blocks']:.3f}, max {res['ratio_max_vs_daqp_blocks']:.3f}; "
              f"worst scenario: median {res['ratio_median_vs_daqp_blocks_worst_scenario']:.3f}, "
              f"max {res['ratio_max_vs_daqp_blocks_worst_scenario']:.3f}")


def main(args) -> int:
    """`python -m codegen bench mpc|planner|soak`; cli.py has refused the options a component does
    not use; None means the component's default (mpc: 15 reps, planner: 7, -O2; soak: 3600 s).
    Exit status 2, one `error:` line per peer, if a peer's solutions differ from the generated
    code's beyond the benchmark's tolerance: its times compare other work, so no ratio is printed
    for it and --json is not written."""
    import sys
    cfg = cfgmod.load(args.config)
    opt = "-O2" if args.opt is None else args.opt
    errors = []
    if args.component == "mpc":
        res = bench_mpc(cfg, reps=15 if args.reps is None else args.reps, opt=opt)
        print_mpc(res)
        errors = disagreements(res, "mpc")
    elif args.component == "planner":
        res = bench_planner(cfg, reps=7 if args.reps is None else args.reps, opt=opt)
        print_planner(res)
        errors = disagreements(res, "planner")
    elif args.component == "soak":
        res = bench_soak(cfg, duration=3600.0 if args.duration is None else args.duration)
        for k, v in res.items():
            print(f"  {k}: {v}")
    else:
        raise SystemExit(f"bench: unknown component {args.component!r}")
    if errors:
        sys.stdout.flush()
        for line in errors:
            print(line, file=sys.stderr)
        return 2
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1) + "\n")
        print(f"\nwrote {args.json}")
    return 0


#: Agreement of each peer's plan with the generated one (double), checked on every problem: the
#: largest |difference| of the absolute augmented trajectory ([x; u], 16 components, stages 0..N:
#: m, rad, m/s, rad/s, N) and of du, and the difference of the exact costs (ref.objective, slacks
#: implied) relative to the generated plan's.  Every solver stops at residuals of about 1e-10 (the
#: generated planner: TOL = 1e-10 relative and average complementarity 1e-13; HPIPM:
#: ref.HPIPM_OPTIONS, 1e-10; piqp: matched to the generated planner's, see below), so two plans
#: differ by how far each stops from the optimum, most where the cost is flat.  Measured on the
#: four problems (host -O2), the largest: HPIPM on the blocks 6.2e-10 (trajectory, square dt 2.5,
#: the shipped default under PLAN_D; the paper's design 3.7e-10), 2.8e-10 (du), 1.5e-13 (cost,
#: square dt 1.5 in the paper's design, where the tilt bound is active: there the cost is not
#: stationary along the bound, so each solver's residual of about 1e-10 times the multiplier shows
#: in it; 1.6e-15 elsewhere); piqp 1.1e-9, 2.1e-10, 5.6e-13 (both designs).  Bounds: about 3x the
#: largest.  A plan an iteration short of convergence differs by 1e-4 or more
#: (host_tests/test_planner.py), the same problem planned without the disturbance by 4.1
#: (host_tests/test_bench_planner.py): far outside them.
PLAN_AGREE = {
    # peer: (trajectory and du [units of the state], relative cost)
    "casadi_hpipm_blocks": (2e-9, 5e-13),
    "piqp_blocks": (3e-9, 2e-12),
}
#: piqp's termination matched to the generated planner's (double, N = 300): primal and dual
#: residuals eps_abs = eps_rel = termination_tol(N) (1e-10; the planner's residuals are relative to
#: max(1, the largest gradient / bound term)), and the duality gap, which is the sum of the rows'
#: complementarity products, at most PLAN_MU_TOL (the planner's bound on their average) times the
#: planner's row count of the block (two per bounded component and stage), relative TOL.
PIQP_KKT = "sparse_ldlt"   # piqp's default sparse LDL'; its "sparse_multistage" backend took 2-6x longer per block here (square, dt 2)


class _PlannerBench:
    """The generated sp_plan planner built together with its timing helper
    (codegen/devtools/csrc/plan_bench.c includes the generated sp_plan.c): .handle is a host Planner
    whose library is the helper's, so its plans are the generated planner's."""

    def __init__(self, gen_dir: Path, opt: str):
        import hashlib
        from ..host import build as cbuild
        from ..host.handles import Planner
        self.handle = pl = Planner(gen_dir, build_dir=cbuild.BUILD_CACHE / ("bench" + opt.replace(" ", "_")), opt=opt)
        src = CSRC / "plan_bench.c"
        tag = hashlib.sha256(src.read_bytes() + opt.encode()).hexdigest()[:12]
        lib_path = pl._c.path.with_name(f"{pl._c.path.stem}_timer_{tag}.so")
        if not lib_path.exists():
            import os
            tmp = lib_path.with_name(f"{lib_path.stem}.{os.getpid()}.tmp.so")
            cbuild.compile_shared([src], tmp, opt=opt.split()[0], extra_flags=[*opt.split()[1:], f"-I{gen_dir}"])
            os.replace(tmp, lib_path)
        pl.ffi.cdef("double sp_bench_plan(sp_plan_workspace *, const sp_plan_real *, const sp_plan_real *, int, "
                    "sp_plan_output *, int, int *);\n"
                    "int sp_bench_plan_blocks(sp_plan_workspace *, const sp_plan_real *, const sp_plan_real *, int, "
                    "int, int *, int *, double *);")
        pl.lib = self.lib = pl.ffi.dlopen(str(lib_path))
        self.ffi = pl.ffi
        self.nb = len(pl.work.iterations)

    def _args(self, xi0, wp):
        pl = self.handle
        xi0 = np.asarray(xi0, dtype=float).ravel()
        if xi0.size != pl.nxa:   # the C reads exactly this many: [x; u], or [x; d; u] with the disturbance
            raise ValueError(f"xi0: expected {pl.nxa} entries, got {xi0.size}")
        xi = self.ffi.new(f"sp_plan_real[{pl.nxa}]", [float(v) for v in xi0])
        wp = np.asarray(wp, dtype=float).reshape(-1, 4)
        buf = self.ffi.new(f"sp_plan_real[{max(1, wp.size)}]", [float(v) for v in wp.ravel()])
        return pl.work, xi, buf, int(wp.shape[0])

    def solve(self, xi0, wp, reps: int):
        """sp_plan_solve, reps times: (fastest [ms], status, iterations); the plan stays in .handle."""
        st = self.ffi.new("int *")
        ns = self.lib.sp_bench_plan(*self._args(xi0, wp), self.handle.out, int(reps), st)
        return ns * 1e-6, int(st[0]), int(self.handle.out.iterations)

    def blocks(self, xi0, wp, reps: int):
        """Each block's solve on its own (plan_bench.c): [(iterations, status, fastest [ms])]."""
        it, st = self.ffi.new(f"int[{self.nb}]"), self.ffi.new(f"int[{self.nb}]")
        ns = self.ffi.new(f"double[{self.nb}]")
        self.lib.sp_bench_plan_blocks(*self._args(xi0, wp), int(reps), it, st, ns)
        return [(int(it[b]), int(st[b]), ns[b] * 1e-6) for b in range(self.nb)]


def _blocks_fastest(runs):
    """Repeated per-block solves -> per block {iterations, status, time_ms} (the fastest
    repetition's t_wall_solver, plus its t_update where the solver was updated: piqp), and their
    sum [ms].  Each run must give the same iterations (the solvers are deterministic)."""
    first = runs[0][2]["blocks"]
    out = []
    for k, b in enumerate(first):
        its = {r[2]["blocks"][k]["iterations"] for r in runs}
        if len(its) != 1:
            raise RuntimeError(f"block {k}: iteration counts differ between repetitions: {sorted(its)}")
        rb = [r[2]["blocks"][k] for r in runs]
        best = min(rb, key=lambda v: v["t_wall_solver"] + v.get("t_update", 0.0))
        d = {"states": b["states"], "inputs": b["inputs"], "iterations": b["iterations"], "status": b["status"],
             "time_ms": 1e3 * (best["t_wall_solver"] + best.get("t_update", 0.0))}
        if "t_update" in b:
            d["update_ms"], d["solve_ms"] = 1e3 * best["t_update"], 1e3 * best["t_wall_solver"]
        out.append(d)
    return out, float(sum(d["time_ms"] for d in out))


def _agreement(ref, qp, traj, du, sol, peer: str) -> dict:
    """The peer's plan against the generated one (PLAN_AGREE); traj: the generated plan's [x; u]
    columns (the reference's 16, without the disturbance states)."""
    xi_p, du_p, info = sol
    j_gen = ref.objective(qp, traj, du)
    d = {"max_abs_traj_diff": float(np.abs(traj - xi_p).max()), "max_abs_du_diff": float(np.abs(du - du_p).max()),
         "rel_cost_diff": float(abs(info["objective"] - j_gen) / j_gen)}
    tol_x, tol_j = PLAN_AGREE[peer]
    d["agrees"] = bool(d["max_abs_traj_diff"] <= tol_x and d["max_abs_du_diff"] <= tol_x and d["rel_cost_diff"] <= tol_j)
    return d


PLANNER_CASES = ("square_dt1.5", "square_dt2", "square_dt2.5", "complex_dt2")
#: the constant disturbance [N] the problems are planned under when the configuration estimates one
#: (estimator.disturbance = "split": xi0 = [x; d; u]): a 3 m/s wind through both drags (0.6 N in
#: x) with a side component and a 0.3 kg cable's weight (docs/notes/disturbance.md's conditions)
PLAN_D = (0.6, 0.2, -2.94)
#: the peers of bench_planner, each on the generated planner's three blocks
PLANNER_PEERS = ("casadi_hpipm_blocks", "piqp_blocks")


def bench_planner(cfg, reps: int = 7, opt: str = "-O2", progress: bool = True, cases=PLANNER_CASES,
                  scaling: bool = True) -> dict:
    """The generated planner (double, its three independent blocks solved one after the other;
    timed in C, fastest of reps) against, on the same problems (the first 15 s of the square at dt
    1.5, 2.0, 2.5 s and of the complex trajectory, planned from hover; under the disturbance
    PLAN_D when the configuration estimates one):

    - casadi_hpipm_blocks: HPIPM through CasADi on the same blocks (each block's stage-wise QP
      its own OCP-structured problem, ref.solve_hpipm_blocks, options ref.HPIPM_OPTIONS), its
      t_wall_solver summed over the blocks, fastest of reps per block;
    - piqp_blocks: piqp (sparse interior point) on the same blocks, exact soft problem, set up
      once per problem (untimed, reported apart) and then timed by its update_time + solve_time
      per repetition, summed over the blocks, tolerances PIQP_* matched;
    - scaling (scaling=True): the generated planner's solve time from N = 300 to 600.

    Every peer's plan is checked against the generated one (PLAN_AGREE); res["peers"] says
    whether each agrees on every problem (a peer that does not has no ratio in res).  cases: a
    subset of PLANNER_CASES."""
    import dataclasses
    check("bench", "tqdm", "piqp")
    from tqdm import tqdm
    from ..generator import planner as gen_planner
    from ..generator.constants import PLAN_MU_TOL
    from ..references import planner as ref
    from ..sim import waypoints as wpmod
    if not cases or any(c not in PLANNER_CASES for c in cases):
        raise ValueError(f"cases: expected a subset of {list(PLANNER_CASES)}, got {list(cases)}")
    machine_before = _machine()
    problem = derive(cfg)
    N, horizon_s = problem.planner.N, problem.planner.N * problem.planner.ts
    tol = gen_planner.termination_tol(N, "double")
    piqp_tol = {"eps_abs": tol, "eps_rel": tol, "eps_gap_abs_per_row": PLAN_MU_TOL["double"], "eps_gap_rel": tol,
                "kkt_solver": PIQP_KKT}
    gen = render_to_dir(problem, "double")
    bench = _PlannerBench(gen, opt)
    pl = bench.handle
    nd = pl.nd
    d = np.array(PLAN_D) if nd else None
    xi0_16 = np.concatenate([problem.model.x_hover, problem.model.u_hover])   # the reference's [x; u]
    xi0 = np.concatenate([problem.model.x_hover, d, problem.model.u_hover]) if nd else xi0_16
    xu = list(range(13)) + list(range(13 + nd, 16 + nd))    # the [x; u] columns of the generated plan
    out = {"benchmark": "planner", **_config_ids(cfg, {"double": gen}), "xi0_size": int(pl.nxa), "disturbance_states": int(nd),
           "disturbance_N": None if d is None else d.tolist(), "opt_flags": opt, "reps": reps,
           "timing": "fastest of reps, the solvers interleaved (one repetition of each per round): generated sp_plan_solve "
                     "timed in C (from xi0 and the waypoints to the plan); HPIPM its t_wall_solver; piqp its update_time + "
                     "solve_time (set up once per problem, untimed); the peers' times summed over the blocks",
           "agreement_tolerances": {k: {"traj_du": v[0], "rel_cost": v[1]} for k, v in PLAN_AGREE.items()},
           "piqp_settings": piqp_tol, "machine_before": machine_before, "problems": {}}
    all_cases = {f"square_dt{dt:g}": ("square", dt) for dt in (1.5, 2.0, 2.5)}
    all_cases["complex_dt2"] = ("complex", 2.0)
    bar = tqdm(total=len(cases) + int(scaling), desc="bench planner", disable=not progress)
    for name in cases:
        wp = wpmod.builtin(*all_cases[name])
        wp = wp[wp[:, 0] <= horizon_s]
        qp = ref.build(cfg, xi0_16, wp, N, d=d)   # from the configuration and the model, not the tables
        # the repetitions interleave the solvers (one of each per round, fastest kept), so that a
        # busy spell of the machine slows every solver's repetitions alike
        gen_runs, blk_runs, hb_runs, pq_runs = [], [], [], []
        # piqp set up once on this problem (untimed: its symbolic analysis of the structure, which
        # the generated planner does at generation), then given the data by its update in every
        # repetition: timed from its data to its solution, as the generated planner from its inputs
        pq_solvers = []
        pq_setup = ref.solve_piqp_blocks(qp, tol, tol, lambda m: m * PLAN_MU_TOL["double"], tol,
                                         kkt_solver=PIQP_KKT, solvers=pq_solvers)[2]
        for _ in range(reps):
            gen_runs.append(bench.solve(xi0, wp, 1))
            blk_runs.append(bench.blocks(xi0, wp, 1))
            hb_runs.append(ref.solve_hpipm_blocks(qp))
            pq_runs.append(ref.solve_piqp_blocks(qp, tol, tol, lambda m: m * PLAN_MU_TOL["double"], tol,
                                                 kkt_solver=PIQP_KKT, solvers=pq_solvers))
        t_ms = min(g[0] for g in gen_runs)
        _, st, it = gen_runs[-1]
        traj, du = pl.traj[:, xu].copy(), pl.du.copy()
        blk = [(b[0], b[1], min(r[k][2] for r in blk_runs)) for k, b in enumerate(blk_runs[-1])]
        if len({g[1:] for g in gen_runs}) != 1 or len({tuple(b[:2] for b in r) for r in blk_runs}) != 1:
            raise RuntimeError(f"{name}: the generated planner's statuses or iterations differ between repetitions")
        if max(b[0] for b in blk) != it or max(b[1] for b in blk) != st:
            raise RuntimeError(f"{name}: the per-block solves ({blk}) do not match sp_plan_solve (status {st}, "
                               f"iterations {it})")
        hb_blocks, t_hb = _blocks_fastest(hb_runs)
        pq_blocks, t_pq = _blocks_fastest(pq_runs)
        gen_blocks = [{"states": b["states"], "iterations": g[0], "status": g[1], "time_ms": g[2]}
                      for b, g in zip(hb_blocks, blk)]
        res = {
            "waypoints": int(len(wp)),
            "velocity_bound_active": bool(ref.max_velocity_violation(qp, traj) > 0),
            "generated": {"time_ms": t_ms, "iterations": it, "status": st, "blocks": gen_blocks},
            "casadi_hpipm_blocks": {"time_ms": t_hb, "blocks": hb_blocks,
                                    "success": all(r[2]["success"] for r in hb_runs),
                                    **_agreement(ref, qp, traj, du, hb_runs[-1], "casadi_hpipm_blocks")},
            "piqp_blocks": {"time_ms": t_pq, "update_ms": float(sum(b["update_ms"] for b in pq_blocks)),
                            "setup_ms": 1e3 * pq_setup["t_setup"],
                            "blocks": pq_blocks, "success": all(r[2]["success"] for r in pq_runs),
                            **_agreement(ref, qp, traj, du, pq_runs[-1], "piqp_blocks")},
        }
        res["iterations_per_block"] = {"generated": [b["iterations"] for b in gen_blocks],
                                       "casadi_hpipm": [b["iterations"] for b in hb_blocks],
                                       "piqp": [b["iterations"] for b in pq_blocks]}
        res["ratio_vs_casadi_hpipm_blocks"] = t_ms / t_hb
        res["ratio_per_block_vs_casadi_hpipm_blocks"] = [g["time_ms"] / h["time_ms"] for g, h in zip(gen_blocks, hb_blocks)]
        res["ratio_vs_piqp_blocks"] = t_ms / t_pq
        res["all_agree"] = all(res[k]["agrees"] and res[k]["success"] for k in PLANNER_PEERS)
        out["problems"][name] = res
        bar.update()
    probs = out["problems"].values()
    out["ratio_median_vs_casadi_hpipm_blocks"] = float(np.median([r["ratio_vs_casadi_hpipm_blocks"] for r in probs]))
    out["ratio_max_vs_casadi_hpipm_blocks"] = float(max(r["ratio_vs_casadi_hpipm_blocks"] for r in probs))
    out["ratio_median_vs_piqp_blocks"] = float(np.median([r["ratio_vs_piqp_blocks"] for r in probs]))
    out["ratio_max_vs_piqp_blocks"] = float(max(r["ratio_vs_piqp_blocks"] for r in probs))
    out["iterations_per_block_within_hpipm"] = all(
        g <= h for r in probs for g, h in zip(r["iterations_per_block"]["generated"], r["iterations_per_block"]["casadi_hpipm"]))
    out["peers"] = {}
    for peer in PLANNER_PEERS:
        rs = [r[peer] for r in probs]
        out["peers"][peer] = {
            "problems": len(rs), "disagreeing": sum(not (r["agrees"] and r["success"]) for r in rs),
            "solved": all(r["success"] for r in rs),
            "max_abs_diff": max(max(r["max_abs_traj_diff"], r["max_abs_du_diff"]) for r in rs),
            "max_rel_cost_diff": max(r["rel_cost_diff"] for r in rs),
            "tolerance_traj_du": PLAN_AGREE[peer][0], "tolerance_rel_cost": PLAN_AGREE[peer][1]}
        out["peers"][peer]["agrees"] = out["peers"][peer]["disagreeing"] == 0
    out["all_agree"] = all(a["agrees"] for a in out["peers"].values())
    if scaling:
        # linear cost in N: the same generator at N = 600 on a trajectory twice as long
        p600 = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, horizon=2 * cfg.planner.horizon,
                                                                    max_waypoints=2 * cfg.planner.max_waypoints))
        b600 = _PlannerBench(render_to_dir(derive(p600), "double"), opt)
        wp2 = wpmod.builtin("square", 2.0)
        long = np.vstack([wp2, wp2[1:] + np.array([wp2[-1, 0], 0.0, 0.0, 0.0])])
        t300, _, it300 = bench.solve(xi0, long[long[:, 0] <= horizon_s], reps)
        t600, _, it600 = b600.solve(xi0, long[long[:, 0] <= 2 * horizon_s], reps)
        out["scaling_600_over_300"] = t600 / t300
        out["scaling_iterations"] = {"N300": int(it300), "N600": int(it600)}
        bar.update()
    bar.close()
    for prec in ("double", "float"):
        man = json.loads(render_all(problem, prec)["manifest.json"])
        out[f"memory_bytes_{prec}"] = man["memory"]["planner"]["total_bytes"]
    out["machine_after"] = _machine()
    _drop_ratios(out, [p for p, a in out["peers"].items() if not a["agrees"]])
    return out


def print_planner(res: dict):
    peers = {"casadi_hpipm_blocks": "HPIPM blocks", "piqp_blocks": "piqp blocks"}
    ok = {p: f"ratio_median_vs_{p}" in res for p in peers}
    print(f"Planner benchmark (config {res['config']} {res['config_digest'][:12]}, {res['xi0_size']} entries in xi0"
          + ("" if not res["disturbance_states"] else f", planned under d = {res['disturbance_N']} N")
          + f", generated C built with {res['opt_flags']}, fastest of {res['reps']} interleaved repetitions; generated: "
          f"sp_plan_solve timed in C; HPIPM (CasADi): its t_wall_solver; piqp: its update_time + solve_time; the peers' times summed "
          f"over the three blocks)")
    print(f"  {_load_line(res)}")
    head = "".join(f" {'ratio ' + peers[p].split()[0]:>12}" for p in peers if ok[p])
    print(f"  {'problem':<14} {'wp':>3} {'generated [ms]':>15} {'HPIPM blocks':>13} {'piqp blocks':>12}{head}"
          f"   iterations per block: generated / HPIPM / piqp")
    for name, r in res["problems"].items():
        g, h, q, ib = r["generated"], r["casadi_hpipm_blocks"], r["piqp_blocks"], r["iterations_per_block"]
        its = " / ".join(",".join(str(v) for v in ib[k]) for k in ("generated", "casadi_hpipm", "piqp"))
        cells = "".join(f" {r[f'ratio_vs_{p}']:12.3f}" for p in peers if ok[p])
        print(f"  {name:<14} {r['waypoints']:3d} {g['time_ms']:15.2f} {h['time_ms']:13.2f} {q['time_ms']:12.2f}{cells}   {its}")
    for p, label in peers.items():
        if ok[p]:
            print(f"  ratio generated / {label.replace(' blocks', '')} on the blocks: median over problems "
                  f"{res[f'ratio_median_vs_{p}']:.3f}, max {res[f'ratio_max_vs_{p}']:.3f}")
    print(f"  iterations per block no more than HPIPM's on every problem: {res['iterations_per_block_within_hpipm']}")
    if ok["casadi_hpipm_blocks"]:
        print("  per block [ms] (generated / HPIPM), ratio:")
        for name, r in res["problems"].items():
            cells = [f"{g['time_ms']:.2f} / {h['time_ms']:.2f} ({x:.2f})" for g, h, x in
                     zip(r["generated"]["blocks"], r["casadi_hpipm_blocks"]["blocks"], r["ratio_per_block_vs_casadi_hpipm_blocks"])]
            print(f"    {name:<14} " + "   ".join(cells))
    if "scaling_600_over_300" in res:
        print(f"  scaling: solve time at N = 600 over N = 300: {res['scaling_600_over_300']:.2f} "
              f"(iterations {res['scaling_iterations']['N300']} -> {res['scaling_iterations']['N600']})")
    print("  agreement with the generated plan (max |traj diff|, max |du diff|, relative cost diff; bound):")
    for name, r in res["problems"].items():
        for peer in PLANNER_PEERS:
            a = r[peer]
            tx, tj = res["agreement_tolerances"][peer]["traj_du"], res["agreement_tolerances"][peer]["rel_cost"]
            print(f"    {name:<14} {peer:<20} {a['max_abs_traj_diff']:.1e} {a['max_abs_du_diff']:.1e} "
                  f"{a['rel_cost_diff']:.1e}  ({tx:.0e}, {tj:.0e}) {'ok' if a['agrees'] and a['success'] else 'DIFFERS'}")
        if r["velocity_bound_active"]:
            print(f"    {name:<14} a velocity bound is active in the plan: HPIPM's hard-bound problem differs")
    print(f"  all peers agree: {res['all_agree']}")
    print(f"  static memory: {res['memory_bytes_double']} B double, {res['memory_bytes_float']} B float")


def bench_soak(cfg, duration: float = 3600.0, progress: bool = True) -> dict:
    """One hour of simulated flight (360,000 control steps at 100 Hz): the square at dt = 2 s
    flown over and over with estimated-state feedback; no NaN, statuses counted, the filter
    covariance bounded, the warm start and every struct of constant size (static by design)."""
    from ..host.handles import KalmanFilter, Mpc, Planner
    from ..sim import waypoints as wpmod
    problem = derive(cfg)
    sq = wpmod.builtin("square", 2.0)
    period = float(sq[-1, 0])
    reps = int(np.ceil(duration / period)) + 1
    wp = np.vstack([sq + np.array([k * period, 0.0, 0.0, 0.0]) for k in range(reps)])
    gen = render_to_dir(problem, "double")
    # every struct is fixed at compile time (no allocation anywhere): report the sizes flown with
    sizes = {"kf_state": KalmanFilter(gen).ffi.sizeof("sp_kf_state"), "mpc_memory": Mpc(gen).ffi.sizeof("sp_mpc_memory"),
             "planner_workspace": Planner(gen).ffi.sizeof("sp_plan_workspace")}
    t0 = time.time()
    rec = cl.fly(cfg, duration, waypoints=wp, problem=problem, gen_dir=gen)
    wall = time.time() - t0
    tr = rec.kf_P_trace
    n = len(rec.t)
    return {
        "duration_s": duration, "steps": int(n), "wall_s": wall,
        "finite": bool(np.all(np.isfinite(rec.x_true)) and np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.x_est))),
        "kf_status_counts": {str(int(k)): int(v) for k, v in zip(*np.unique(rec.kf_status, return_counts=True))},
        "mpc_status_counts": {str(int(k)): int(v) for k, v in zip(*np.unique(rec.mpc_status, return_counts=True))},
        "planner_status_counts": {str(int(k)): int(v) for k, v in zip(*np.unique(rec.planner["status"], return_counts=True))},
        "mpc_iterations_max": int(rec.mpc_iterations.max()),
        "P_trace_first_minute_max": float(tr[:6000].max()), "P_trace_max": float(tr.max()),
        "P_trace_last_minute_max": float(tr[-6000:].max()),
        "P_trace_first_minute_median": float(np.median(tr[:6000])),
        "P_trace_last_minute_median": float(np.median(tr[-6000:])),
        "kf_gate": rec.kf_gate,   # a gated sample lets P grow for that step (the max above)
        "payload_error_last_minute_max_m": float(np.linalg.norm(rec.payload[-6000:] - rec.ref[-6000:], axis=1).max()),
        "struct_bytes": sizes,
    }
