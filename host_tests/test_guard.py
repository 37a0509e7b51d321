"""The filter's mismatch guard (issue 25 item 5; sp_kf.h, estimator.guard_*): the C statistic
against the independent reference of codegen/references/kf.py (Guard, fed by the reference
filter's own innovations) in double and float, over random sequences with gating, forced groups,
dropouts and loop gaps; wrong variants of the statistic (the window off by one, S without R) fail
that comparison; under the correct model (the rigid plant of codegen/sim/plant.py with the
configuration's own parameters, sensor noise as R states) the NIS window's mean is its
chi-squared expectation; a heavier payload on the plant is declared, the right one is not; bad
input leaves the guard as it was and the guard stays finite; the defaults' chi-squared numbers
against scipy; the configuration keys are named when wrong."""
import numpy as np
import pytest
from scipy.stats import chi2

from codegen import generator
from codegen.generator import config
from codegen.generator.config import ConfigError
from codegen.generator.render import render_to_dir
from codegen.host.handles import KalmanFilter
from codegen.references.kf import Guard, random_sequence
from codegen.sim import closedloop as cl
from codegen.sim.sensors import SensorModel
from conftest import default_raw  # host_tests is on sys.path
from test_kf_disturbance import DisturbanceKF

#: a short window (so that one update more or less in it changes the sums by ~5 %), a quick
#: persistence and a narrow mass band: the random sequences then switch every kind of evidence
#: on and off many times
TEST_GUARD = {"guard_window": 20, "guard_persistence": 0.05, "guard_mass_tolerance": 0.005, "guard_mass_chi2": 1.0}


def guard_raw(**est):
    raw = default_raw("split")
    raw["estimator"].update(TEST_GUARD, **est)
    return raw


@pytest.fixture(scope="module")
def guard_cfg():
    return config.from_dict(guard_raw(), name="guard")


@pytest.fixture(scope="module")
def guard_dirs(guard_cfg, tmp_path_factory):
    p = generator.derive(guard_cfg)
    return {prec: render_to_dir(p, prec, tmp_path_factory.mktemp(f"guard_{prec}")) for prec in ("double", "float")}


def mixed_sequence(cfg, steps, seed):
    """random_sequence's inputs in blocks of 150 steps at scales from gate-free (0.004) to
    gated-and-forced (1): the NIS window rises above its bound and falls back below it."""
    parts = [random_sequence(cfg, 150, seed + b, scale=s, gap_fraction=0.01)
             for b, s in enumerate(np.resize([0.004, 0.3, 0.004, 0.02, 1.0, 0.004], steps // 150))]
    return [np.concatenate([p[k] for p in parts]) for k in range(4)]


@pytest.mark.parametrize("precision", ["double", "float"])
def test_statistic_matches_the_reference_and_wrong_variants_fail(guard_dirs, guard_cfg, precision):
    """3000 steps (gates, forced groups, 20 % dropped groups, 1 % loop gaps).  Tolerances on W_nis
    and W_dof relative to their largest values: double 1e-11 (measured 2.4e-13), float 5e-6
    (measured 3.9e-7: the state's own float error, test_kf_disturbance's 1e-5 bound, carried into
    the innovations); on the mass error d_z's own (1e-10 / 1e-5; measured 1.2e-13 / 2.8e-7).  The
    evidence and verdict sequences must be equal in double.  A window of 21 updates instead of 20
    changes W_nis by 4.2e-2 of its largest value, S without R by 0.34: both beyond 10x either
    tolerance."""
    kf, ref = KalmanFilter(guard_dirs[precision]), DisturbanceKF(guard_cfg)
    seq = mixed_sequence(guard_cfg, 3000, seed=5)
    off_by_one = Guard(guard_cfg, decay=1.0 - 1.0 / (guard_cfg.estimator.guard_window + 1))
    no_r = Guard(guard_cfg)
    # S without R: the variant sees the reference filter's innovations against H P- H^T alone
    out = {"c": [], "ref": [], "off": [], "nor": []}
    nor_kf = DisturbanceKF(guard_cfg)
    nor_kf.guard_with_r = False
    for k in range(len(seq[0])):
        dt, u, y, mask = seq[0][k], seq[1][k], seq[2][k], int(seq[3][k])
        assert kf.step(dt, u, y, mask) == kf.lib.SP_KF_OK, k
        assert ref.step(dt, u, y, mask) == "OK"
        assert nor_kf.step(dt, u, y, mask) == "OK"
        off_by_one.step(dt, ref.nis, ref.n_rows, ref.x, ref.P)
        g, r = kf.guard(), ref.guard
        out["c"].append((kf.state.guard_nis, kf.state.guard_dof, g["mass_error"], g["evidence"], g["mismatch"]))
        out["ref"].append((r.nis, r.dof, r.mass_error(ref.x), r.evidence, r.mismatch))
        out["off"].append((off_by_one.nis, off_by_one.dof))
        out["nor"].append((nor_kf.guard.nis, nor_kf.guard.dof))
    c, rf, off, nor = (np.array(out[k], dtype=float) for k in ("c", "ref", "off", "nor"))
    scale = np.abs(rf[:, 0]).max()

    def err(a):
        return float(np.abs(a[:, 0] - rf[:, 0]).max() / scale)
    e_nis, e_dof = err(c), float(np.abs(c[:, 1] - rf[:, 1]).max() / rf[:, 1].max())
    e_mass = float(np.abs(c[:, 2] - rf[:, 2]).max())
    print(f"{precision}: W_nis {e_nis:.2g}, W_dof {e_dof:.2g}, mass {e_mass:.2g}; off by one {err(off):.2g}, "
          f"without R {float(np.abs(nor[:, 0] - rf[:, 0]).max() / scale):.2g}; evidence steps "
          f"{int((rf[:, 3] == 1).sum())} nis / {int((rf[:, 3] >= 2).sum())} mass, fired {ref.guard.fired}")
    tol = 1e-11 if precision == "double" else 5e-6
    assert e_nis <= tol and e_dof <= tol, (e_nis, e_dof)
    # the mass error is -d_z / (g m_l): d_z's own tolerance (test_kf_disturbance: 1e-12 / 1e-5 of max(1, |x|))
    assert e_mass <= (1e-10 if precision == "double" else 1e-5), e_mass
    assert err(off) > 10 * tol and float(np.abs(nor[:, 0] - rf[:, 0]).max() / scale) > 10 * tol
    # every kind of evidence occurred, and the verdict was declared and cleared more than once
    ev = rf[:, 3].astype(int)
    assert (ev & 1).any() and (ev & 2).any() and (ev == 0).any()
    assert ref.guard.fired >= 2 and (np.diff(rf[:, 4]) < 0).any()
    if precision == "double":
        assert np.array_equal(c[:, 3], rf[:, 3]) and np.array_equal(c[:, 4], rf[:, 4])
        assert kf.guard()["fired"] == ref.guard.fired


def _consistent_hover(cfg, kf, steps, noise_factor, seed):
    """Hover on the rigid plant (codegen/sim/plant.py, the configuration's own parameters) driven
    as the filter's model says: each 10 ms step adds white process noise of the configured Q to
    the plant's state (estimator.Q is the covariance per q_nominal_dt = 10 ms) and moves a random-
    walk force of density disturbance_q, split between the UAV and the payload as the filter's
    d_x d_y d_z are; measured with noise_factor x R's standard deviations.  Yields the filter's
    guard report after each step."""
    from codegen.sim.plant import Plant
    p = generator.derive(cfg)
    plant = Plant(p.model)
    e, m = cfg.estimator, cfg.model
    R = np.array(e.R)
    assert np.allclose(R, np.diag(np.diag(R))) and np.allclose(np.diag(R), R[0, 0])   # the shipped R
    sd = noise_factor * float(np.sqrt(R[0, 0]))
    sensors = SensorModel(pos_std_xy=sd, pos_std_z=sd, att_std=sd, seed=seed)
    rng = np.random.default_rng(seed + 1)
    dt = 0.01
    q_sd = np.sqrt(np.diag(np.array(e.Q)) * dt / e.q_nominal_dt)
    share = m.payload_drag / (m.uav_drag + m.payload_drag)
    d = np.zeros(3)
    for _ in range(steps):
        force = np.r_[d * np.array([1.0 - share, 1.0 - share, 1.0]), d * np.array([share, share, 0.0])]
        plant.step(p.model.u_hover, dt, force)
        plant.x = plant.x + q_sd * rng.standard_normal(q_sd.size)
        d = d + np.sqrt(e.disturbance_q * dt) * rng.standard_normal(3)
        y, mask = sensors.measure(plant.x)
        assert kf.step(dt, p.model.u_hover, y, mask) == kf.lib.SP_KF_OK
        yield kf.guard()


def test_nis_window_mean_is_its_chi_squared_expectation(shipped_dirs, shipped_cfg):
    """Under the filter's own model (_consistent_hover) the NIS per degree of freedom averages 1:
    the window's mean over three 12 s hovers (seeds 1-3), each after a 3 s start-up (open loop, so
    short: the swing's random walk leaves the hover's linear range).  Bound 0.05: 2,700 updates of
    5 degrees of freedom average to within sqrt(2 / 13500) = 0.012 (one sigma) if independent, the
    window's values are correlated over ~200 updates (fewer effective samples), and the plant is
    nonlinear with its process noise added once per step.  Measured: 1.021 (1.012, 1.036, 1.016).
    The guard declares nothing."""
    ratios = []
    for seed in (1, 2, 3):
        kf = KalmanFilter(shipped_dirs["double"])
        ratios += [g["nis_ratio"] for g in _consistent_hover(shipped_cfg, kf, 1200, 1.0, seed)][300:]
        assert kf.guard()["fired"] == 0, seed
    mean = float(np.mean(ratios))
    print(f"NIS per degree of freedom, mean of the window: {mean:.3f}; range {min(ratios):.3f}-{max(ratios):.3f}")
    assert abs(mean - 1.0) <= 0.05


@pytest.fixture(scope="module")
def quantile_dirs(shipped_cfg, tmp_path_factory):
    """The shipped default with guard_nis_bound at the bare chi-squared quantile (1.162), double."""
    raw = shipped_cfg.to_dict()
    raw["estimator"]["guard_nis_bound"] = 1.162
    return render_to_dir(generator.derive(config.from_dict(raw, name="quantile")), "double",
                         tmp_path_factory.mktemp("quantile"))


def test_wrong_noise_model_is_seen_by_the_window(shipped_dirs, quantile_dirs, shipped_cfg):
    """The same hover with noise 1.5x R's standard deviation (the window's NIS per degree of freedom
    ~2): at the bare chi-squared bound (1.162) the guard declares a mismatch within 4 s by the NIS
    evidence; at the shipped bound (4.0, which admits the campaign's noise draws up to 3x) it does
    not."""
    def first(gen):
        kf = KalmanFilter(gen)
        t = next((0.01 * (k + 1) for k, g in enumerate(_consistent_hover(shipped_cfg, kf, 400, 1.5, seed=3))
                  if g["mismatch"]), None)
        return t, kf.guard()
    t, g = first(quantile_dirs)
    assert t is not None and g["evidence"] & 1, g          # SP_KF_GUARD_NIS
    t, g = first(shipped_dirs["double"])
    assert t is None and 1.162 < g["nis_ratio"] < g["nis_bound"] == 4.0, g


@pytest.mark.parametrize("error, declared", [(0.2, True), (-0.2, True), (0.02, False)])
def test_payload_mass_error_on_the_plant(shipped_cfg, error, declared):
    """The shipped default flown on the rigid plant with a payload (1 + error) x the configured
    mass, hovering: a 20 % error (either sign) is declared within 10 s by the mass evidence, a 2 %
    one is not in 12 s."""
    raw = shipped_cfg.to_dict()
    raw["model"]["payload_mass"] *= 1.0 + error
    plant_cfg = config.from_dict(raw, name="plant")
    hover = np.array([[0.0, 0.0, 0.0, -shipped_cfg.model.cable_length]])
    rec = cl.run(shipped_cfg, cl.step_reference(hover), 12.0, plant_cfg=plant_cfg, seed=1)
    s = cl.guard_summary(rec.t, rec.guard)
    print(error, s)
    if declared:
        assert s["first_fired_s"] is not None and s["first_fired_s"] <= 10.0, s
        assert np.sign(rec.guard["mass_error"][-1]) == np.sign(error)
        assert int(rec.guard["evidence"][-1]) & 2      # SP_KF_GUARD_MASS
    else:
        assert s["first_fired_s"] is None, s


@pytest.mark.parametrize("precision", ["double", "float"])
def test_bad_input_leaves_the_guard_and_it_stays_finite(guard_dirs, guard_cfg, precision):
    """Every rejected call (NaN dt, dt beyond max_gap, NaN command, NaN in a present group, unknown
    mask bits) leaves the whole state, the guard included, byte for byte; 20,000 steps of outliers,
    gaps and dropouts at scale 1 (NIS up to ~1e7 per update, capped at 100 per row) keep its
    statistics finite."""
    kf = KalmanFilter(guard_dirs[precision])
    seq = mixed_sequence(guard_cfg, 1500, seed=9)
    for k in range(len(seq[0])):
        assert kf.step(seq[0][k], seq[1][k], seq[2][k], int(seq[3][k])) == kf.lib.SP_KF_OK
    u = seq[1][-1]
    for args in ((float("nan"), u, [0.0] * 5, 3), (2.0 * guard_cfg.estimator.max_gap, u, [0.0] * 5, 3),
                 (0.01, [float("nan"), 0.0, 0.0], [0.0] * 5, 3), (0.01, u, [float("nan")] + [0.0] * 4, 3),
                 (0.01, u, [0.0] * 5, 8)):
        before, g = kf.snapshot(), kf.guard()
        assert kf.step(*args) != kf.lib.SP_KF_OK
        assert kf.snapshot() == before and kf.guard() == g
    big = random_sequence(guard_cfg, 20000, seed=3, scale=1.0, gap_fraction=0.02)
    for k in range(20000):
        assert kf.step(big[0][k], big[1][k], big[2][k], int(big[3][k])) == kf.lib.SP_KF_OK
    g = kf.guard()
    assert all(np.isfinite(g[k]) for k in ("nis_ratio", "mass_error", "held_for")), g
    assert np.isfinite(kf.state.guard_nis) and 0.0 < kf.state.guard_dof <= 5 * guard_cfg.estimator.guard_window
    assert kf.lib.sp_kf_guard(kf.ffi.NULL, kf._guard) == kf.lib.SP_KF_ERR_NULL
    assert kf.lib.sp_kf_guard(kf.state, kf.ffi.NULL) == kf.lib.SP_KF_ERR_NULL


def test_default_bounds_are_the_stated_chi_squared_quantiles(shipped_cfg):
    """default.toml states the chi-squared 99.9 % quantile per degree of freedom at the window's
    least judged fill, nu = 2 N (the attitude rows) x (1 + a) = 4 N - 2 (Satterthwaite; a = 1 - 1/N):
    its figure is scipy's to the 4 digits given, and the shipped guard_nis_bound is the stated
    multiple of it (never below it); guard_mass_chi2 is the 1-degree-of-freedom 68.27 % (one
    sigma) quantile, to 3."""
    import re
    e = shipped_cfg.estimator
    nu = 4 * e.guard_window - 2
    text = config.DEFAULT_CONFIG.read_text()
    m = re.search(r"chi2\.ppf\(0\.999, (\d+)\) / (\d+) = ([0-9]+\.[0-9]+)", text)
    assert m and int(m.group(1)) == int(m.group(2)) == nu
    q = float(m.group(3))
    assert q == pytest.approx(chi2.ppf(0.999, nu) / nu, abs=5e-4)
    f = re.search(r"the bound is ([0-9]+\.[0-9]+) x\s*#?\s*the quantile, ([0-9]+\.[0-9]+)", text)
    assert f and float(f.group(2)) == e.guard_nis_bound and float(f.group(1)) == pytest.approx(e.guard_nis_bound / q, abs=5e-3)
    assert e.guard_nis_bound >= q
    assert e.guard_mass_chi2 == pytest.approx(chi2.ppf(0.6827, 1), abs=5e-4)
    # Satterthwaite's match: the exponentially weighted sum of chi2(m) terms has mean m / (1 - a)
    # and variance 2 m / (1 - a^2); (1 + a) W_dof degrees of freedom have the same mean-to-variance ratio
    a = 1.0 - 1.0 / e.guard_window
    mean, var = 2 / (1 - a), 2 * 2 / (1 - a * a)
    assert 2 * mean ** 2 / var == pytest.approx((1 + a) * mean) == pytest.approx(nu)


@pytest.mark.parametrize("key, value, msg", [
    ("guard_window", 1, "estimator.guard_window: must be >= 2"),
    ("guard_window", 2.5, "estimator.guard_window: expected an integer"),
    ("guard_nis_bound", 0.9, "estimator.guard_nis_bound: must be > 1"),
    ("guard_mass_tolerance", -0.1, "estimator.guard_mass_tolerance: must be > 0"),
    ("guard_mass_chi2", "x", "estimator.guard_mass_chi2: expected a number"),
    ("guard_persistence", 0.0, "estimator.guard_persistence: must be > 0"),
])
def test_bad_guard_keys_are_named(key, value, msg):
    raw = default_raw("split")
    raw["estimator"][key] = value
    with pytest.raises(ConfigError, match=msg):
        config.from_dict(raw)


def test_defaults_leave_the_digest_and_a_changed_key_enters_it(shipped_cfg):
    raw = shipped_cfg.to_dict()
    assert not any(k.startswith("guard_") for k in raw["estimator"])
    raw["estimator"]["guard_window"] = 300
    changed = config.from_dict(raw)
    assert changed.digest() != shipped_cfg.digest() and changed.to_dict()["estimator"]["guard_window"] == 300


def test_simulate_json_has_the_verdict_and_the_first_time(tmp_path):
    """`simulate --json` writes the guard's verdict and the time it first declared a mismatch: a
    payload 20 % heavier than configured (1.8 kg on the plant, 1.5 kg in the code) is declared
    within 10 s of the square; with the configured payload nothing is (null)."""
    import json
    import subprocess
    import sys
    out = {}
    for name, extra in (("heavy", ["--plant-payload-mass", "1.8"]), ("right", [])):
        path = tmp_path / f"{name}.json"
        res = subprocess.run([sys.executable, "-m", "codegen", "simulate", "--trajectory", "square", "--dt", "2",
                              "--duration", "12", "--json", str(path), *extra], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr[-2000:]
        out[name] = json.loads(path.read_text())["guard"]
    print(out)
    assert out["heavy"]["mismatch"] is True and 0.0 < out["heavy"]["first_fired_s"] <= 10.0, out
    assert out["right"]["mismatch"] is False and out["right"]["first_fired_s"] is None, out
