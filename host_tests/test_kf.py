"""The generated Kalman filter against an independent numpy implementation; bad input; build
rules (strict flags, no heap, prefixed symbols); memory figures; byte-identical regeneration."""
import json
import shutil
import subprocess

import numpy as np
import pytest

from codegen import generator
from codegen.generator import config, kf as kfmod
from codegen.host import build as cbuild
from codegen.references.kf import NumpyKF, random_sequence

ROOT = config.CONFIG_DIR.parent.parent


def run_pair(kf, man, steps, seed, dt_range=(0.002, 0.05), scale=1.0):
    """C filter and the numpy reference side by side; the largest difference of x (relative to
    max(1, |x|)) and of P (relative to its largest entry: P's scale is set by Q and R), and the
    gate's counters, which must agree exactly (every gate decision the same)."""
    ref = NumpyKF(man)
    dts, us, ys, masks = random_sequence(man, steps, seed, dt_range, scale)
    ex = ep = 0.0
    for k in range(steps):
        st = kf.step(dts[k], us[k], ys[k], int(masks[k]))
        assert st == kf.lib.SP_KF_OK, f"step {k}: status {kf.status_names.get(st, st)}"
        ref.step(dts[k], us[k], ys[k], int(masks[k]))
        ex = max(ex, np.abs(kf.x - ref.x).max() / max(1.0, np.abs(ref.x).max()))
        ep = max(ep, np.abs(kf.P - ref.P).max() / np.abs(ref.P).max())
    for name in ("n_used", "n_gated", "n_forced"):
        assert list(getattr(kf.state, name)) == getattr(ref, name), name
    return ex, ep, ref


def test_double_matches_numpy_over_long_random_sequence(kf_factory, manifest):
    kf = kf_factory("double")
    ex, ep, ref = run_pair(kf, manifest, 20000, seed=1)
    # double: the two implementations round differently at ~1e-16 per operation and the filter's
    # error dynamics are contractive, so differences do not accumulate: measured 2e-15 over
    # 20000 steps.  Bound 1e-12 (tighter than the 1e-10; leaves room for FMA contraction
    # on other compilers, ~10x eps per step).
    assert ex <= 1e-12 and ep <= 1e-12, (ex, ep)
    # and the run was not trivial: P converged to a non-trivial value, and the truth moves faster
    # than Q admits, so every gate path occurs (measured: 2096 / 332 groups gated, 13730 / 15604
    # used after the timeout), with the counters equal to the reference's
    assert np.all(np.linalg.eigvalsh(ref.P) > 0)
    assert min(ref.n_gated) > 100 and min(ref.n_forced) > 100 and min(ref.n_used) > min(ref.n_forced)


def test_float_matches_numpy_within_float_tolerance(kf_factory, manifest):
    kf = kf_factory("float")
    ex, ep, _ = run_pair(kf, manifest, 20000, seed=2)
    # float32 eps is 6e-8; an entry of P- sums ~2 x 13 products per step and the innovation
    # update amplifies by the gain, so ~20 eps (1.2e-6) per step is expected; the closed error
    # dynamics settle such errors within a few steps instead of accumulating them.  Measured
    # 1.0e-6 (x) and 3.1e-6 (P, relative to its largest entry) over 20000 steps with every gate
    # path taken (the gate decisions, compared exactly in run_pair, all agree); the bound 1e-5 is
    # ~3x that, and any wrong term in the filter gives >= 1e-3.
    assert ex <= 1e-5 and ep <= 1e-5, (ex, ep)


def test_jitter_extremes_and_predict_only(kf_factory, manifest):
    kf = kf_factory("double")
    cfg_dt_max = manifest["config"]["estimator"]["dt_max"]
    ex, ep, _ = run_pair(kf, manifest, 3000, seed=3, dt_range=(1e-4, cfg_dt_max))
    assert ex <= 1e-12 and ep <= 1e-12


def test_predict_only_grows_covariance(kf_factory, manifest):
    kf = kf_factory("double")
    uh = manifest["u_hover"]
    p0 = np.trace(kf.P)
    for _ in range(50):
        assert kf.step(0.01, uh, None, 0) == kf.lib.SP_KF_OK
    assert np.trace(kf.P) > p0
    # and the hover state is a fixed point of the prediction
    np.testing.assert_allclose(kf.x, manifest["x_hover"], atol=1e-12)


BAD_CASES = {
    "dt zero": dict(dt=0.0), "dt negative": dict(dt=-0.01), "dt nan": dict(dt=float("nan")),
    "dt inf": dict(dt=float("inf")), "dt above max": dict(dt=0.1000001),
    "u nan": dict(u=[0.0, float("nan"), 49.05]), "u inf": dict(u=[float("inf"), 0.0, 49.05]),
    "y nan in present group": dict(y=[0, 0, float("nan"), 0, 0], mask=1),
    "y inf attitude": dict(y=[0, 0, 0, 0, float("-inf")], mask=2),
    "unknown mask bit": dict(mask=4),
}
EXPECTED = {"dt": "SP_KF_ERR_DT", "u": "SP_KF_ERR_INPUT", "y": "SP_KF_ERR_MEAS", "unknown": "SP_KF_ERR_MEAS"}


@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input_gets_status_and_leaves_state_unchanged(kf_factory, manifest, precision, case):
    kf = kf_factory(precision)
    uh = manifest["u_hover"]
    for k in range(20):   # a non-trivial state first
        kf.step(0.01, uh, [0.01 * k, 0.0, 0.0, 0.001, 0.0], 3)
    before = kf.snapshot()
    args = dict(dt=0.01, u=uh, y=[0.0] * 5, mask=3)
    args.update(BAD_CASES[case])
    st = kf.step(args["dt"], args["u"], args["y"], args["mask"])
    assert st == getattr(kf.lib, EXPECTED[case.split()[0]])
    assert kf.snapshot() == before
    # the filter goes on normally afterwards
    assert kf.step(0.01, uh, [0.0] * 5, 3) == kf.lib.SP_KF_OK


def test_nan_in_absent_group_is_ignored(kf_factory, manifest):
    kf = kf_factory("double")
    ref = NumpyKF(manifest)
    y = [0.1, 0.2, 0.3, float("nan"), float("nan")]
    assert kf.step(0.01, manifest["u_hover"], y, 1) == kf.lib.SP_KF_OK
    ref.step(0.01, manifest["u_hover"], y, 1)
    np.testing.assert_allclose(kf.x, ref.x, rtol=1e-12, atol=1e-14)


def test_null_pointers_and_init(kf_factory):
    kf = kf_factory("double")
    ffi, lib = kf.ffi, kf.lib
    u = ffi.new("sp_kf_real[3]", [0.0, 0.0, 49.05])
    assert lib.sp_kf_step(ffi.NULL, kf.work, 0.01, u, ffi.NULL, 0) == lib.SP_KF_ERR_NULL
    assert lib.sp_kf_step(kf.state, kf.work, 0.01, u, ffi.NULL, 3) == lib.SP_KF_ERR_NULL
    assert lib.sp_kf_init(ffi.NULL, ffi.NULL) == lib.SP_KF_ERR_NULL
    before = kf.snapshot()
    assert kf.reset([float("nan")] + [0.0] * 12) == lib.SP_KF_ERR_INPUT
    assert kf.snapshot() == before
    x0 = np.arange(13.0)
    assert kf.reset(x0) == lib.SP_KF_OK
    np.testing.assert_array_equal(kf.x, x0)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_memory_in_manifest_matches_c(gen_dirs, precision):
    man = json.loads((gen_dirs[precision] / "manifest.json").read_text())
    mem = man["memory"]["kf"]
    L = cbuild.Loaded(gen_dirs[precision], "sp_kf")
    assert mem["state_bytes"] == L.ffi.sizeof("sp_kf_state")
    assert mem["workspace_bytes"] == L.ffi.sizeof("sp_kf_workspace")
    assert mem["const_bytes"] == L.lib.sp_kf_const_bytes()
    assert mem["total_bytes"] == mem["state_bytes"] + mem["workspace_bytes"] + mem["const_bytes"]


@pytest.mark.parametrize("component", ["sp_kf", "sp_mpc", "sp_plan"])
@pytest.mark.parametrize("precision", ["double", "float"])
def test_strict_build_no_heap_prefixed_symbols(gen_dirs, precision, component, tmp_path):
    src = gen_dirs[precision] / f"{component}.c"
    obj = tmp_path / f"{component}.o"
    for opt in ("-O0", "-O2", "-Os"):
        res = cbuild.compile_object(src, obj, [opt])
        assert res.returncode == 0, res.stderr
    # a build in which the heap functions are poisoned identifiers (PX4 matrix-test style)
    poison = tmp_path / "poison.h"
    poison.write_text("#pragma GCC poison malloc calloc realloc free\n")
    res = cbuild.compile_object(src, tmp_path / "p.o", ["-include", str(poison)])
    assert res.returncode == 0, res.stderr
    nm = shutil.which("nm")
    undefined = [ln.split()[-1] for ln in subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True,
                                                         check=True).stdout.splitlines() if ln.strip()]
    assert not {"malloc", "calloc", "realloc", "free"} & set(undefined), undefined
    # the only library calls: the planner's exp, and memset/memmove the compiler may emit
    assert set(undefined) <= {"exp", "expf", "memset", "memmove", "memcpy"}, undefined
    defined = subprocess.run([nm, "-g", "--defined-only", str(obj)], capture_output=True, text=True,
                             check=True).stdout.split("\n")
    names = [ln.split()[-1] for ln in defined if ln.strip()]
    assert names, "no exported symbols found"
    assert all(n.startswith(component + "_") for n in names), names
    # and the public header only defines prefixed macros and types
    header = (gen_dirs[precision] / f"{component}.h").read_text()
    for line in header.splitlines():
        if line.startswith("#define "):
            assert line.split()[1].startswith(component.upper() + "_"), line


def test_generation_is_deterministic_and_generated_dir_is_current(problem):
    for prec in ("double", "float"):
        files = generator.render_all(problem, prec)
        assert files == generator.render_all(generator.derive(config.load_default()), prec)
        committed = ROOT / "generated" / prec
        assert sorted(p.name for p in committed.iterdir() if p.is_file()) == sorted(files), \
            f"generated/{prec} lists other files; run `python -m codegen generate --out generated --precision both`"
        for name, text in files.items():
            assert (committed / name).read_bytes() == text.encode(), \
                f"generated/{prec}/{name} is stale; run `python -m codegen generate --out generated --precision both`"


def test_manifest_contents(manifest, problem):
    assert manifest["dimensions"] == {"nx": 13, "nu": 3, "ny": 5, "nx_aug": 16, "ny_tracked": 6,
                                      "mpc_horizon": 50, "planner_horizon": 300}
    assert manifest["state_names"] == ["x", "y", "z", "theta_l", "phi_l", "vx", "vy", "vz",
                                       "dtheta_l", "dphi_l", "theta", "phi", "F"]
    assert manifest["input_names"] == ["theta_cmd", "phi_cmd", "F_cmd"]
    assert manifest["measurement_names"] == ["x", "y", "z", "theta", "phi"]
    assert manifest["config_hash"] == problem.cfg.digest()
    assert manifest["u_hover"] == [0.0, 0.0, pytest.approx(5.0 * 9.81)]
    np.testing.assert_array_equal(np.array(manifest["A"]), problem.A)
    np.testing.assert_array_equal(np.array(manifest["Ad"]), problem.augmented.Ad)
    assert np.array(manifest["Bd"]).shape == (13, 3)
    # the manifest's configuration reloads to the same configuration
    assert config.from_dict(manifest["config"]).digest() == problem.cfg.digest()


@pytest.mark.parametrize("precision", ["double", "float"])
def test_innovation_gate_drops_an_outlier_group(kf_factory, manifest, precision):
    """A 60 m position jump is rejected by the gate (e' S^-1 e ~ 360 against 16.27): the step equals
    the same step with the position group left out of the mask, and the counter says so."""
    kf, ref = kf_factory(precision), kf_factory(precision)
    uh = manifest["u_hover"]
    for k in range(50):
        y = [0.01 * k, 0.0, 0.0, 0.0, 0.0]
        kf.step(0.01, uh, y, 3)
        ref.step(0.01, uh, y, 3)
    assert kf.state.n_used[0] == 50 and kf.state.n_gated[0] == 0
    assert kf.step(0.01, uh, [60.0, 0.0, 0.0, 0.0, 0.0], 3) == kf.lib.SP_KF_OK
    assert ref.step(0.01, uh, [60.0, 0.0, 0.0, 0.0, 0.0], 2) == ref.lib.SP_KF_OK
    np.testing.assert_array_equal(kf.x, ref.x)
    np.testing.assert_array_equal(kf.P, ref.P)
    assert kf.state.n_gated[0] == 1 and kf.state.n_used[0] == 50 and kf.state.n_used[1] == 51
    # a plausible sample is used again, and the reset entry point clears the counters
    assert kf.step(0.01, uh, [0.5, 0.0, 0.0, 0.0, 0.0], 3) == kf.lib.SP_KF_OK and kf.state.n_used[0] == 51
    kf.reset()
    assert kf.state.n_used[0] == 0 and kf.state.n_gated[0] == 0


@pytest.mark.parametrize("precision", ["double", "float"])
def test_gate_timeout_prevents_lock_out(kf_factory, manifest, precision):
    """A true 1 m jump of the measured position (an RTK fix change) is first gated (distance
    ~5000 with R = (14 mm)^2), for gate_timeout; then the group is used again (counted in
    n_forced) until the estimate has followed and the distance is back inside the threshold,
    after which the gate is closed again: a 5 m outlier (the `outliers` fault) is dropped."""
    timeout = manifest["config"]["estimator"]["gate_timeout"]
    kf, ref = kf_factory(precision), kf_factory(precision)
    uh = manifest["u_hover"]
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 1.0, (700, 5)) * np.array([0.007, 0.007, 0.014, 0.003, 0.003])
    for k in range(100):
        assert kf.step(0.01, uh, noise[k], 3) == kf.lib.SP_KF_OK
    assert list(kf.state.n_gated) == [0, 0]
    gated, forced = [], []
    for k in range(100, 600):
        assert kf.step(0.01, uh, noise[k] + [1.0, 0, 0, 0, 0], 3) == kf.lib.SP_KF_OK
        gated.append(kf.state.n_gated[0])
        forced.append(kf.state.n_forced[0])
        if k == 140:
            assert abs(kf.x[0]) < 0.05              # still gated: the jump is not in the estimate
    n_gate_steps = round(timeout / 0.01)
    # gated_for accumulates dt in the filter's precision: the 50th or 51st step reaches 0.5 s
    assert n_gate_steps <= gated[-1] <= n_gate_steps + 1, gated[-1]
    assert 0 < forced[-1] < 200 and forced[-1] == forced[-300]    # the gate closed again
    assert abs(kf.x[0] - 1.0) < 0.03 and kf.state.gated_for[0] == 0.0
    # closed again: a 5 m outlier is dropped, exactly as a step without the position group
    ref.state.x = kf.state.x
    for i in range(13 * 13):
        ref.state.P[i] = kf.state.P[i]
    y = noise[600] + [6.0, 0, 0, 0, 0]
    n0 = kf.state.n_gated[0]
    assert kf.step(0.01, uh, y, 3) == kf.lib.SP_KF_OK and ref.step(0.01, uh, y, 2) == ref.lib.SP_KF_OK
    assert kf.state.n_gated[0] == n0 + 1
    np.testing.assert_array_equal(kf.x, ref.x)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_covariance_stays_spd_and_bounded_over_a_million_steps(kf_factory, manifest, precision):
    """10^6 steps (2.8 h at 100 Hz) with varying dt, dropouts and outliers: P stays symmetric
    positive definite and bounded (its largest eigenvalue stays below 10x its largest value in
    the first 10^4 steps) in both precisions."""
    kf = kf_factory(precision)
    lib, ffi = kf.lib, kf.ffi
    rng = np.random.default_rng(9)
    u = ffi.new("sp_kf_real[3]", manifest["u_hover"])
    dts = [float(v) for v in rng.uniform(0.005, 0.02, 1000)]
    masks = [int(v) for v in rng.choice([3, 3, 3, 3, 2, 1, 0], 1000)]
    masks[500] = 3
    ys = []
    for j, row in enumerate(rng.normal(0, 0.01, (1000, 5))):
        if j == 500:
            row[0] += 30.0                       # one 30 m outlier per 1000 steps
        ys.append(ffi.new("sp_kf_real[5]", [float(v) for v in row]))
    step, state, work = lib.sp_kf_step, kf.state, kf.work
    first_max = None
    for k in range(1_000_000):
        j = k % 1000
        assert step(state, work, dts[j], u, ys[j], masks[j]) == 0
        if k % 10_000 == 9_999:
            P = kf.P
            lam = np.linalg.eigvalsh(0.5 * (P + P.T))
            assert np.abs(P - P.T).max() == 0.0        # symmetrized every step
            assert lam.min() > 0.0
            first_max = first_max or lam.max()
            assert lam.max() < 10 * first_max
    assert kf.state.n_gated[0] > 0
