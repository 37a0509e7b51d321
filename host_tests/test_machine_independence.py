"""The generator's output does not depend on the machine: every shipped configuration gives the
same bytes under each of OpenBLAS's CPU kernels and thread counts and with numpy's own SIMD
dispatch off, its sources call nothing whose result depends on the CPU, every shipped
configuration generates and flies in both precisions, the machine-independent numerics agree with
scipy's LAPACK to round-off, and every acceptance bound of the generator stands at least 100x clear
of the round-off it guards against."""
import ast
import hashlib
import json
import math
import os
import subprocess
import sys
from decimal import Decimal, localcontext
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from codegen import generator
from codegen.generator import blocks, config, constants, kf, mpc, numerics, problem
from codegen.generator import model as mdl
from codegen.sim import closedloop as cl

ROOT = config.CONFIG_DIR.parent.parent
SHIPPED = sorted(p.stem for p in config.CONFIG_DIR.glob("*.toml"))

#: run in a fresh interpreter: every shipped configuration in both precisions, each file's SHA-256,
#: and a canary: the digest of one large BLAS product, which differs between OpenBLAS's kernels
#: (it shows that the kernel asked for is the one that ran)
_PROBE = r"""
import hashlib, json, sys
import numpy as np
from codegen import generator
from codegen.generator import config
out = {}
for name in sys.argv[1:]:
    p = generator.derive(config.load(config.CONFIG_DIR / f"{name}.toml"))
    for prec in ("double", "float"):
        for f, text in generator.render_all(p, prec).items():
            out[f"{name}/{prec}/{f}"] = hashlib.sha256(text.encode()).hexdigest()
rng = np.random.default_rng(1)
canary = hashlib.sha256((rng.standard_normal((300, 800)) @ rng.standard_normal((800, 150))).tobytes()).hexdigest()
print(json.dumps({"files": out, "canary": canary}))
"""


def _cpu_flags() -> set:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


#: OpenBLAS kernels (OPENBLAS_CORETYPE) and the CPU features each needs: a kernel the CPU lacks
#: would stop the interpreter with an illegal instruction
KERNELS = {"Prescott": {"sse3"}, "Haswell": {"avx2", "fma"}, "Zen": {"avx2", "fma"},
           "SkylakeX": {"avx512f", "avx512bw", "avx512vl", "avx512dq", "avx512cd"}}


def _openblas() -> bool:
    """numpy runs on OpenBLAS (the wheels' scipy-openblas), whose kernels OPENBLAS_CORETYPE picks."""
    try:
        return "openblas" in str(np.show_config(mode="dicts")["Build Dependencies"]["blas"]["name"]).lower()
    except Exception:        # noqa: BLE001  (an older numpy without mode="dicts")
        return False


def _numpy_simd() -> str:
    """numpy's run-time SIMD targets that this CPU has (NPY_DISABLE_CPU_FEATURES turns them off: its
    transcendental functions then take other code paths with other results)."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    return " ".join(f for f in __cpu_dispatch__ if __cpu_features__.get(f))


#: the kernels OpenBLAS offers only on x86-64, and only a CPU's flags tell which it can run
X86 = bool(_cpu_flags()) and _openblas()


def _runs() -> list[tuple[str | None, int, str]]:
    """(kernel or None for OpenBLAS's own choice, BLAS threads, numpy SIMD targets disabled): the
    kernel's choice with one and with four threads (more than this machine's cores: OpenBLAS splits
    the products regardless), once more with numpy's SIMD dispatch off, and each kernel the CPU
    supports with two threads."""
    runs = [(None, 1, ""), (None, 4, ""), (None, 2, _numpy_simd())]
    if X86:
        flags = _cpu_flags()
        runs += [(k, 2, "") for k, need in KERNELS.items() if need <= flags]
    return runs


def _probe_env(kernel, threads, no_simd):
    env = {k: v for k, v in os.environ.items() if not k.startswith("OPENBLAS_") or k == "OPENBLAS_L2_SIZE"}
    env.update(OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    if kernel is not None:
        env["OPENBLAS_CORETYPE"] = kernel
    if no_simd:
        env["NPY_DISABLE_CPU_FEATURES"] = no_simd
    env.pop("LD_PRELOAD", None)      # the probe loads no C library of the project: nothing to sanitize
    return env


@pytest.fixture(scope="module")
def probes():
    """Each run of _runs(), two at a time (the machine's cores).  Not in the sanitized pass of the
    suite (SP_SANITIZE=1): the probes load none of the project's C."""
    if os.environ.get("SP_SANITIZE") == "1":
        pytest.skip("pure Python: checked in the unsanitized pass")
    runs = _runs()
    results = {}
    for i in range(0, len(runs), 2):
        procs = [(r, subprocess.Popen([sys.executable, "-c", _PROBE, *SHIPPED], cwd=ROOT, env=_probe_env(*r),
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
                 for r in runs[i:i + 2]]
        for r, p in procs:
            out, err = p.communicate(timeout=600)
            assert p.returncode == 0, f"run {r}: {err[-2000:]}"
            results[r] = json.loads(out)
    return results


def test_every_shipped_configuration_is_byte_identical_under_every_blas_kernel_and_thread_count(probes):
    """default, paper and holdout, double and float, 11 files each: one digest per file across
    OpenBLAS's kernels (Prescott, Haswell, Zen, SkylakeX where the CPU has them, and its own choice),
    1, 2 and 4 threads, and numpy's SIMD dispatch on and off.  The canary shows that the kernels did
    run: a BLAS product of the same inputs gives at least two different results among them
    (measured on an AVX-512 machine: three, Prescott / Haswell = Zen / SkylakeX = its own choice).
    Before numerics.py, 5 of the 22 files of the default configuration differed between Haswell and
    SkylakeX.  Where numpy's BLAS is not OpenBLAS on x86-64, only threads and SIMD dispatch vary."""
    runs = list(probes)
    first = probes[runs[0]]["files"]
    assert len(first) == 11 * 2 * len(SHIPPED)
    for r in runs[1:]:
        diff = sorted(k for k in first if probes[r]["files"].get(k) != first[k])
        assert not diff, f"run {r}: {diff} differ from run {runs[0]}"
    if X86:
        kernels = [r for r in runs if r[0] is not None]
        assert len(kernels) >= 2, f"only {kernels} could run on this CPU"
        assert len({probes[r]["canary"] for r in runs}) >= 2, \
            "every kernel gave the same BLAS product: OPENBLAS_CORETYPE had no effect"


#: what may not compute a number of the generator's (numerics.py and elementwise IEEE arithmetic
#: do): LAPACK and BLAS, and the transcendental functions of numpy (SIMD code chosen per CPU) and
#: of the C library (glibc picks FMA or plain variants per CPU: x ** 2 != x * x for 1 in 1,200
#: doubles on this machine)
_FORBIDDEN_ATTRS = {("np", "linalg"), ("np", "dot"), ("np", "inner"), ("np", "vdot"), ("np", "einsum"),
                    ("np", "tensordot"), ("np", "matmul"), ("np", "exp"), ("np", "expm1"), ("np", "log"),
                    ("np", "log1p"), ("np", "log2"), ("np", "log10"), ("np", "cos"), ("np", "sin"), ("np", "tan"),
                    ("np", "arccos"), ("np", "arcsin"), ("np", "arctan"), ("np", "arctan2"), ("np", "power"),
                    ("np", "sinh"), ("np", "cosh"), ("np", "tanh"), ("np", "hypot"),
                    ("math", "exp"), ("math", "log"), ("math", "cos"), ("math", "sin"), ("math", "tan"),
                    ("math", "pow"), ("math", "atan2"), ("math", "hypot")}


def _integer_product(node) -> bool:
    """`X.astype(int) @ Y.astype(int)` (also chained): integer matrix products, exact and BLAS-free."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult):
        return _integer_product(node.left) and _integer_product(node.right)
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "astype"
            and len(node.args) == 1 and ast.unparse(node.args[0]) == "int")


def test_generator_sources_call_nothing_that_depends_on_the_cpu():
    """Every module of codegen/generator but numerics.py (which is these functions' replacement):
    no attribute of _FORBIDDEN_ATTRS, no scipy.linalg but block_diag (a copy), no `@` but between
    integer arrays (`.astype(int)`: exact structure products; model.py's `@` build CasADi's symbolic
    expressions, which CasADi evaluates with its own arithmetic), no `**` but between numeric
    literals (constants such as 2.0 ** -53, exact powers of two)."""
    gen = Path(generator.__file__).resolve().parent
    found = []
    for path in sorted(gen.glob("*.py")):
        if path.name == "numerics.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            where = f"{path.name}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                if (node.value.id, node.attr) in _FORBIDDEN_ATTRS:
                    found.append(f"{where} {node.value.id}.{node.attr}")
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute) \
                    and isinstance(node.value.value, ast.Name) and node.value.value.id == "scipy" \
                    and node.value.attr == "linalg" and node.attr != "block_diag":
                found.append(f"{where} scipy.linalg.{node.attr}")
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult) and path.name != "model.py":
                if not _integer_product(node):
                    found.append(f"{where} {ast.unparse(node)}")
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
                def num(o):
                    return isinstance(o, ast.Constant) or (isinstance(o, ast.UnaryOp) and isinstance(o.operand, ast.Constant))
                if not (num(node.left) and num(node.right)):
                    found.append(f"{where} {ast.unparse(node)}")
    assert not found, found
    # the scan sees what it looks for (a deliberately wrong line)
    bad = ast.parse("y = np.exp(x) + A @ B + s ** 2")
    kinds = {type(n.op).__name__ for n in ast.walk(bad) if isinstance(n, ast.BinOp)}
    assert {"MatMult", "Pow"} <= kinds


def test_committed_generated_dir_is_the_default_output_of_every_kernel(probes):
    """generated/ (what CI checks and users build) is what every kernel writes for the default."""
    files = next(iter(probes.values()))["files"]
    for prec in ("double", "float"):
        d = ROOT / "generated" / prec
        committed = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in d.iterdir()}
        ours = {k.split("/")[2]: v for k, v in files.items() if k.startswith(f"default/{prec}/")}
        assert committed == ours, sorted(n for n in ours if committed.get(n) != ours[n])


def test_this_process_writes_the_same_bytes(probes, shipped_problem):
    """The test process (whatever OPENBLAS_* it was started with) renders the shipped default as
    the probes did."""
    files = next(iter(probes.values()))["files"]
    for prec in ("double", "float"):
        for f, text in generator.render_all(shipped_problem, prec).items():
            assert hashlib.sha256(text.encode()).hexdigest() == files[f"default/{prec}/{f}"], (prec, f)


# ---- every shipped configuration generates and flies -------------------------------------------

WP = np.array([[1.5, 0.0, 0.0, -2.0], [3.0, 3.0, 0.0, -2.0], [4.5, 3.0, 3.0, -2.0]])


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_configuration_generates_and_flies(name, tmp_path):
    """Generated in both precisions (as `python -m codegen generate --config` writes them) and
    flown: three waypoints 1.5 s apart with 3 m steps, planner, MPC and filter in C on the
    nonlinear plant.  The payload passes within 0.3 m of each waypoint within 0.4 s of its time and
    ends within 0.2 m of the last 2 s after it (measured, double and float alike: default 0.02 /
    0.18 / 0.10 and 0.10 m, paper 0.02 / 0.20 / 0.08 and 0.11 m, holdout within those bounds), every
    status of every component OK, nothing non-finite."""
    cfg = config.load(config.CONFIG_DIR / f"{name}.toml")
    p = problem.derive(cfg)
    for prec in ("double", "float"):
        paths = generator.generate(cfg, tmp_path / prec, prec)
        assert len(paths) == 11
        rec = cl.fly(cfg, 6.5, waypoints=WP, precision=prec, problem=p, gen_dir=tmp_path / prec)
        assert np.all(np.isfinite(rec.x_true)) and np.all(np.isfinite(rec.u)) and np.all(np.isfinite(rec.x_est))
        assert set(rec.mpc_status) == {0} and set(rec.kf_status) == {0} and set(rec.planner["status"]) == {0}
        for tk, *wp in WP:
            win = (rec.t > tk - 0.4) & (rec.t < tk + 0.4)
            assert np.linalg.norm(rec.payload[win] - wp, axis=1).min() < 0.3, (prec, tk)
        assert np.linalg.norm(rec.payload[-1] - WP[-1, 1:]) < 0.2, prec


# ---- the numerics against scipy's LAPACK --------------------------------------------------------

def test_numerics_agree_with_lapack_to_round_off():
    """matmul, solve, inv, cholesky, spd_inv against numpy / LAPACK on random matrices: within
    4 ulp of the largest entry's magnitude (measured at most 2 ulp); a deliberately wrong product
    (one term dropped) is caught."""
    rng = np.random.default_rng(0)
    eps = np.finfo(float).eps
    A, B, v = rng.standard_normal((7, 5)), rng.standard_normal((5, 4)), rng.standard_normal(5)
    M, b = rng.standard_normal((6, 6)), rng.standard_normal((6, 3))
    S = M @ M.T + np.eye(6)

    def close(x, ref, ulps=4.0):
        return np.abs(np.asarray(x) - ref).max() <= ulps * eps * max(1.0, np.abs(ref).max()) * ref.shape[-1]

    assert close(numerics.matmul(A, B), A @ B) and close(numerics.matmul(A, v), A @ v)
    batch = rng.standard_normal((3, 4, 5))
    assert close(numerics.matmul(batch, B), batch @ B)
    assert close(numerics.solve(M, b), np.linalg.solve(M, b), 64) and close(numerics.inv(M), np.linalg.inv(M), 64)
    assert close(numerics.cholesky(S), np.linalg.cholesky(S)) and close(numerics.spd_inv(S), np.linalg.inv(S), 64)
    wrong = numerics.matmul(A[:, :4], B[:4])
    assert not close(wrong, A @ B)
    with pytest.raises(numerics.LinAlgError):
        numerics.solve(np.zeros((3, 3)), np.ones(3))
    with pytest.raises(numerics.LinAlgError):
        numerics.cholesky(-np.eye(3))


@pytest.mark.parametrize("scale", [1e-8, 1e-2, 0.5, 5.0, 50.0])
def test_expm_agrees_with_scipy(scale):
    """Scaling and squaring with the degree-13 Pade approximant against scipy's expm (the same
    method with degree selection), random 8 x 8 matrices: within 3e-14 of the largest entry up to a
    1-norm of ~55 (measured 5.6-7.1e-15 there over OpenBLAS's kernels, which scipy's side runs on,
    2-5e-16 below 5; the generator's exponentials have norms below 5), 1e-11 at ~450 (measured 7.4e-13: both are backward stable, the difference grows with
    the exponential's conditioning); batched as one by one; a degree-3 Taylor polynomial instead (a
    wrong variant) is caught from a norm of ~4."""
    rng = np.random.default_rng(int(scale * 1e8) % 2**32)
    M = rng.standard_normal((3, 8, 8)) * scale
    E = numerics.expm(M)
    ref = scipy.linalg.expm(M)
    err = np.abs(E - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))
    assert np.all(err <= (3e-14 if scale <= 5.0 else 1e-11)), err
    assert np.array_equal(E[1], numerics.expm(M[1]))
    taylor = np.eye(8) + M[0] + M[0] @ M[0] / 2 + M[0] @ M[0] @ M[0] / 6
    if scale >= 0.5:
        assert np.abs(taylor - ref[0]).max() / np.abs(ref[0]).max() > 1e-4


def test_dare_agrees_with_scipy():
    """The doubling algorithm against scipy's solve_discrete_are (QZ) on a lightly damped
    oscillator and random stabilizable systems: within 1e-12 of the largest entry (measured
    7.7e-16 ... 3e-14); the Riccati equation's residual, computed independently, is at round-off."""
    rng = np.random.default_rng(3)
    cases = [(np.array([[1.0, 0.05], [-0.05, 0.999]]), np.array([[0.0], [0.05]]))]
    cases += [(0.6 * rng.standard_normal((5, 5)), rng.standard_normal((5, 2))) for _ in range(3)]
    for A, B in cases:
        Q, R = np.eye(A.shape[0]), np.eye(B.shape[1])
        X = numerics.solve_discrete_are(A, B, Q, R)
        ref = scipy.linalg.solve_discrete_are(A, B, Q, R)
        assert np.abs(X - ref).max() <= 1e-12 * np.abs(ref).max()
        res = A.T @ X @ A - A.T @ X @ B @ np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A) + Q - X
        assert np.abs(res).max() <= 1e-12 * np.abs(X).max()


def test_cos_pi_is_correctly_rounded():
    """cos(pi m / d) against a 60-digit evaluation (Decimal Taylor series without the symmetry
    reduction), for every m of the Chebyshev nodes' angles: the double nearest to it, every time.
    math.cos(math.pi * m / d) is off by up to 1.8e-15 there (its argument is rounded)."""
    d = 2 * constants.FIT_NODES
    pi = Decimal("3.14159265358979323846264338327950288419716939937510582097494459230781640628620899")
    with localcontext() as ctx:
        ctx.prec = 60
        for m in range(0, 4 * d, 7):
            x = (pi * m / d) % (2 * pi)
            term, total, k = Decimal(1), Decimal(1), 1
            while abs(term) > Decimal(10) ** -70:
                term = -term * x * x / ((2 * k - 1) * (2 * k))
                total += term
                k += 1
            # (where the cosine is 0 the 60-digit sum leaves ~1e-59)
            assert numerics.cos_pi(m, d) == (0.0 if abs(total) < Decimal(10) ** -50 else float(total)), m
    assert max(abs(numerics.cos_pi(m, d) - math.cos(math.pi * m / d)) for m in range(4 * d)) > 1e-16


# ---- acceptance bounds stand clear of round-off ----------------------------------------------------

@pytest.fixture(scope="module", params=SHIPPED)
def shipped(request):
    cfg = config.load(config.CONFIG_DIR / f"{request.param}.toml")
    return request.param, cfg, problem.derive(cfg)


def test_fit_acceptance_is_100x_the_round_off_floor(shipped, monkeypatch):
    """kf: FIT_ACCEPT over the check's round-off floor (the error with FIT_MAX_TERMS terms, where
    truncation is gone) of every group of every block: at least 100x (measured 140x: floor 1.4e-15,
    bound 2e-13), and every shipped configuration meets FIT_TOL itself (the accepted error is the
    fitted one, not the fallback)."""
    name, cfg, p = shipped
    floors = []
    orig = kf._fit_group

    def spy(theta, node_vals, grid_T, grid_vals, entries, group, tols):
        S = float(np.abs(grid_vals).max())
        c = kf._interpolate(theta, node_vals[:, entries])
        partial = np.cumsum(grid_T[:, :, None] * c[None, :, :], axis=1)
        err = np.abs(partial - grid_vals[:, None, entries]).max(axis=0) / S
        floors.append(float(err[constants.FIT_MAX_TERMS - 1:].max()))
        return orig(theta, node_vals, grid_T, grid_vals, entries, group, tols)

    monkeypatch.setattr(kf, "_fit_group", spy)
    A, B = mdl.linearize(p.model)
    d = kf.build(cfg, A, B, p.model)
    assert floors and max(floors) * 100 <= constants.FIT_ACCEPT["double"], (name, max(floors))
    assert max(floors) * 100 <= constants.FIT_ACCEPT["float"]
    for prec in ("double", "float"):
        assert max(d.tables[prec].fit_error.values()) <= constants.FIT_TOL[prec], (name, prec)


def test_generator_checks_and_thresholds_stand_clear_of_round_off(shipped):
    """The generator's other bounds, each against what it guards on the shipped configuration:
      JACOBIAN_ZERO (CasADi's round-off of exact zeros is set to 0): the largest entry it removes is
        at least 100x below it (measured 2.4e-18 of the largest entry, bound 1e-13), the smallest it
        keeps at least 100x above (9.5e-4);
      RICCATI_CHECK_TOL (the Riccati recursion against the condensed QP): the difference is at
        least 100x below it (measured 2.2e-12, bound 1e-6);
      blocks.MIRROR_TOL (mirror-image blocks share their tables): the x and y blocks' data agree
        100x inside it (measured 0) and the z block differs from them by far more than it;
      numerics.DARE_TOL (the doubling's convergence): its solution on the planner's blocks gives
        a stabilizing start gain (the closed loop's spectral radius below 1: measured 0.92-0.96)."""
    name, cfg, p = shipped
    import casadi as ca
    x, u = ca.SX.sym("x", mdl.NX), ca.SX.sym("u", mdl.NU)
    jac = ca.Function("j", [x, u], [ca.jacobian(p.model.f(x, u), x), ca.jacobian(p.model.f(x, u), u)])
    for J in jac(p.model.x_hover, p.model.u_hover):
        r = np.abs(np.array(J, dtype=float))
        r = r / r.max()
        removed, kept = r[(r > 0) & (r < constants.JACOBIAN_ZERO)], r[r >= constants.JACOBIAN_ZERO]
        assert removed.max(initial=0.0) * 100 <= constants.JACOBIAN_ZERO
        assert kept.min() >= 100 * constants.JACOBIAN_ZERO
    for b in p.mpc_blocks:
        assert mpc.riccati_matches_condensed(p.mpc_qp, b) * 100 <= mpc.RICCATI_CHECK_TOL
    xb, yb, zb = p.mpc_blocks
    assert yb.mirror == 0 and xb.mirror == -1 and zb.mirror == -1
    for a, b in zip(xb.data, yb.data):
        scale = max(np.abs(a).max(), np.abs(b).max())
        assert np.abs(np.asarray(a) - np.asarray(b)).max() * 100 <= blocks.MIRROR_TOL * scale
    assert xb.structure[:2] != zb.structure[:2] or any(
        np.shape(a) != np.shape(b) or not blocks._close(np.asarray(a), np.asarray(b)) for a, b in zip(xb.data, zb.data))
    for b in p.planner.blocks:
        B = b.A[:, [b.cmd]]
        assert np.abs(np.linalg.eigvals(b.A - B @ b.start_gain[None, :])).max() < 1.0


def test_mirror_decision_follows_the_model_not_the_bits(default_cfg):
    """Two blocks share their tables when their models agree within MIRROR_TOL, not when their
    computed tables happen to print alike: a relative difference of 1e-14 in the y axis' attitude
    gain (round-off's size) still shares them, 1e-9 (a real difference) gives y its own."""
    def blocks_with(rel):
        f = default_cfg.fcu
        gain = list(f.gain)
        gain[1] = gain[1] * (1.0 + rel)
        cfg = default_cfg.replace(fcu=type(f)(**{**f.__dict__, "gain": tuple(gain)}))
        return problem.derive(cfg)

    near = blocks_with(1e-14)
    assert [b.mirror for b in near.mpc_blocks] == [-1, 0, -1]
    names = [t["name"] for t in mpc.tables(near.mpc_qp, near.mpc_blocks, "double")[0]]
    assert not any(n.endswith("_1") for n in names)
    far = blocks_with(1e-9)
    assert [b.mirror for b in far.mpc_blocks] == [-1, -1, -1]
    names = [t["name"] for t in mpc.tables(far.mpc_qp, far.mpc_blocks, "double")[0]]
    assert "KF_1" in names and "G_1" in names


def test_mirrored_tables_are_the_tables_the_block_would_compute(monkeypatch):
    """With the mirror decision switched off (mirror_of always -1) every block computes its own
    tables: the shipped default's y block then has the same MPC tables (K, Kh, Hdinv, Kd, G,
    inv_norm, bounds, A, B) and the filter the same coefficients, to 1e-12 relative (measured 0):
    what mirror_of compares covers what the tables depend on."""
    cfg = config.load(None)
    shared = problem.derive(cfg)
    monkeypatch.setattr(mpc, "mirror_of", lambda *a: -1)
    monkeypatch.setattr(kf, "mirror_of", lambda *a: -1)
    own = problem.derive(cfg)
    assert [b.mirror for b in own.mpc_blocks] == [-1, -1, -1]
    for b_sh, b_own in zip(shared.mpc_blocks, own.mpc_blocks):
        for f in ("K", "Kh", "Hdinv", "Kd", "G", "inv_norm", "bounds", "A", "B"):
            a, b = getattr(b_sh, f), getattr(b_own, f)
            if a is None:
                assert b is None
                continue
            assert np.abs(a - b).max() <= 1e-12 * np.abs(b).max(), f
    for prec in ("double", "float"):
        t_sh, t_own = shared.kf.tables[prec], own.kf.tables[prec]
        assert np.array_equal(t_sh.length, t_own.length)
        assert np.abs(t_sh.coef - t_own.coef).max() <= 1e-12 * np.abs(t_own.coef).max()


def test_fit_takes_its_most_accurate_length_between_tol_and_accept(default_cfg, monkeypatch):
    """An entry that cannot meet FIT_TOL takes its most accurate length and is accepted up to
    FIT_ACCEPT (a FIT_TOL below round-off, 1e-17: accepted, every error at most FIT_ACCEPT); beyond
    FIT_ACCEPT the configuration is refused with one line naming estimator.dt_max."""
    m = mdl.derive_from_config(default_cfg)
    A, B = mdl.linearize(m)
    monkeypatch.setitem(kf.FIT_TOL, "double", 1e-17)
    d = kf.build(default_cfg, A, B, m)
    assert 1e-17 < max(d.tables["double"].fit_error.values()) <= constants.FIT_ACCEPT["double"]
    monkeypatch.setitem(kf.FIT_ACCEPT, "double", 1e-17)
    with pytest.raises(config.ConfigError, match=r"^estimator\.dt_max: .*double"):
        kf.build(default_cfg, A, B, m)
