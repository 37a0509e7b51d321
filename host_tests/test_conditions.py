"""Plant and sensor conditions of `simulate` (issue 16, item 3): the Dryden turbulence generator
against the handbook's spectra, the time-varying wind of the MuJoCo plant, the wind on the rigid
plant, final_offset_m, and the command line (each option reaches the plant or is refused)."""
import json
import math

import numpy as np
import pytest
from scipy import integrate

from codegen import cli
from codegen.generator import derive
from codegen.sim import closedloop as cl
from codegen.sim import metrics
from codegen.sim import turbulence as tb
from codegen.sim import waypoints as wpmod
from codegen.sim.sensors import SensorModel, scaled


# ---------------------------------------------------------------------------------------------
# the handbook's numbers

def test_low_altitude_intensities_and_scales_are_the_handbooks():
    """MIL-F-8785C / MIL-HDBK-1797 low altitude at h = 10 m = 32.81 ft, moderate (W20 = 30 kt):
    sigma_w = 0.1 W20, sigma_u = sigma_w / (0.177 + 0.000823 h)^0.4, L_w = h,
    L_u = h / (0.177 + 0.000823 h)^1.2 (h in ft), worked here by hand from the formulas:
    0.177 + 0.000823 * 32.808 = 0.204001; 0.204001^0.4 = 0.52948; 0.204001^1.2 = 0.14844 (L_u = 67.37 m)."""
    p = tb.low_altitude(tb.w20_of("moderate"), 10.0)
    w20 = 30 * 1852 / 3600
    assert p["sigma_w"] == pytest.approx(0.1 * w20, rel=1e-12)
    assert p["sigma_u"] == p["sigma_v"] == pytest.approx(0.1 * w20 / 0.52948, rel=2e-5)   # 5 digits worked
    assert p["L_w"] == pytest.approx(10.0, rel=1e-12)
    assert p["L_u"] == p["L_v"] == pytest.approx(32.808 / 0.14844 * 0.3048, rel=4e-5)
    assert tb.w20_of("light") == pytest.approx(15 * 1852 / 3600) and tb.w20_of("SEVERE") == pytest.approx(45 * 1852 / 3600)
    assert tb.w20_of("4.5") == 4.5
    for bad in ("strong", "-1", "nan", "inf"):
        with pytest.raises(ValueError):
            tb.w20_of(bad)
    with pytest.raises(ValueError):
        tb.low_altitude(5.0, 2.0)        # 6.6 ft: below the model's range


def test_dryden_spectra_integrate_to_the_variances():
    """Each one-sided PSD integrates to sigma^2 over omega in [0, inf) (quad: 1e-8 relative)."""
    for psd in (tb.psd_u, tb.psd_vw):
        val, _ = integrate.quad(lambda w: psd(w, 1.3, 20.0, 4.0), 0, np.inf, epsabs=0, epsrel=1e-10, limit=400)
        assert val == pytest.approx(1.3 ** 2, rel=1e-8)


# ---------------------------------------------------------------------------------------------
# the generator against the spectra

DT = 0.1                 # [s] sample interval of the statistics test (the exact discretization holds at any dt)
NSEG, NPER = 64, 8192    # segments x samples: 52,429 s of record; resolution 1 / 819 s = 1.2 mHz
WIND = (10.0, 0.0, 0.0)  # [m/s]: T_u = L_u / V = 6.7 s, T_w = 1 s, both corners 10-100 bins above the resolution


@pytest.fixture(scope="module")
def record():
    g = tb.DrydenGust("moderate", WIND, dt=DT, seed=3)
    return g, g.samples(NSEG * NPER).copy()


def _aliased(psd, f, sigma, L, V, fs, k=2000):
    """One-sided PSD per Hz of the samples at fs of a process with the one-sided PSD `psd` per
    rad/s: 2 pi sum_k Phi(2 pi |f + k fs|) (the generator samples the continuous process exactly,
    so its spectrum is the aliased one; k up to 2000 leaves < 1e-6 of the sum out)."""
    ks = np.arange(-k, k + 1)[:, None]
    return 2 * np.pi * np.sum(psd(2 * np.pi * np.abs(f[None, :] + ks * fs), sigma, L, V), axis=0)


def test_gust_variance_is_the_dryden_intensity(record):
    """The sample variance of each component against sigma^2. Its standard deviation for a
    Gaussian process over a record T is sigma^2 sqrt(2 int R(tau)^2 dtau / T), and
    int R^2 dtau = pi int_0^inf Phi^2 domega (Parseval), computed from the formula here: 1.6, 1.3
    and 0.5 % for u, v, w. The bound is 4 of those (a fixed seed: the test is deterministic;
    measured z-scores 0.2, -1.5, -0.7; of the means 0.1, -0.8, -0.4)."""
    g, s = record
    p, V, T = g.params, g.airspeed, NSEG * NPER * DT
    for j, c in enumerate("uvw"):
        psd = tb.psd_u if c == "u" else tb.psd_vw
        sig, L = p[f"sigma_{c}"], p[f"L_{c}"]
        r2, _ = integrate.quad(lambda w: psd(w, sig, L, V) ** 2, 0, np.inf, limit=400)
        rel_sd = math.sqrt(2 * math.pi * r2 / T) / sig ** 2
        assert rel_sd < 0.03                                   # the test can see a 10 % error
        z = (np.var(s[:, j]) / sig ** 2 - 1) / rel_sd
        assert abs(z) < 4, (c, z)
        assert abs(np.mean(s[:, j])) < 4 * sig * math.sqrt(np.pi * psd(0.0, sig, L, V) / T)   # mean: S(0) / T


def test_gust_spectrum_is_the_dryden_psd(record):
    """Welch-type estimate (Hann-windowed periodograms of NSEG disjoint segments) averaged over
    eight log-spaced bands from 4 mHz to 2 Hz (below fs / 2 = 5 Hz), against the aliased Dryden PSD
    averaged over the same bins. The tolerance is the estimate's own standard error: the scatter
    of the band value across the NSEG independent segments (each 819 s, over 100 correlation
    times T_u), / sqrt(NSEG); 4 standard errors (measured: at most 2.1 over the 24 bands; the
    standard errors are 0.6 to 9.3 %). The window's bias (the PSD's curvature over the main lobe,
    2 bins = 2.4 mHz, against corners of 24 and 160 mHz) is below 1 %, inside the bound."""
    from scipy.signal import periodogram
    g, s = record
    p, V, fs = g.params, g.airspeed, 1.0 / DT
    edges = np.geomspace(4e-3, 2.0, 9)
    for j, c in enumerate("uvw"):
        f, P = periodogram(s[:, j].reshape(NSEG, NPER), fs=fs, window="hann", detrend=False, axis=1)
        psd = tb.psd_u if c == "u" else tb.psd_vw
        model = _aliased(psd, f, p[f"sigma_{c}"], p[f"L_{c}"], V, fs)
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (f >= lo) & (f < hi)
            assert sel.sum() >= 3
            band = P[:, sel].mean(axis=1)                     # per segment
            se = band.std(ddof=1) / math.sqrt(NSEG)
            want = model[sel].mean()
            assert se / want < 0.12                           # power to see a 50 % error in every band
            assert abs(band.mean() - want) < 4 * se, (c, lo, band.mean() / want, se / want)


def test_gust_is_seeded_and_independent_of_how_it_is_read():
    a = tb.DrydenGust("light", (3.0, 4.0, 0.0), dt=0.001, seed=5)
    b = tb.DrydenGust("light", (3.0, 4.0, 0.0), dt=0.001, seed=5)
    c = tb.DrydenGust("light", (3.0, 4.0, 0.0), dt=0.001, seed=6)
    ts = np.sort(np.random.default_rng(0).uniform(0, 10, 300))   # irregular calls, across blocks
    va = np.array([a(t) for t in ts])
    sb = b.samples(10001).copy()                                  # read all at once
    k = np.floor(ts / 0.001 + 1e-6).astype(int)
    # the samples are in the turbulence axes: u along the mean wind (0.6, 0.8, 0), v to its left, w up
    axes = np.array([[0.6, -0.8, 0.0], [0.8, 0.6, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(a.samples(10001), sb)           # the same samples, bit for bit
    np.testing.assert_allclose(a.axes, axes, rtol=0, atol=1e-15)  # (3 / 5 in floating point)
    np.testing.assert_allclose(va, sb[k] @ axes.T, rtol=0, atol=1e-14)   # the sample held at each t
    assert not np.array_equal(c.samples(10001), sb)
    assert a(0.0037).tolist() == a(0.0030).tolist() != a(0.0040).tolist()   # held between samples


def test_gust_without_mean_wind_uses_the_minimum_airspeed():
    g = tb.DrydenGust(2.0, (0.0, 0.0, 0.0), dt=0.01, seed=0)
    assert g.airspeed == tb.V_MIN
    np.testing.assert_array_equal(g.axes, np.eye(3))
    assert tb.DrydenGust(2.0, (0.3, 0.0, 0.0)).airspeed == tb.V_MIN
    assert tb.DrydenGust(2.0, (3.0, 4.0, 1.0)).airspeed == 5.0     # horizontal mean wind


# ---------------------------------------------------------------------------------------------
# the plants

@pytest.fixture(scope="module")
def mujoco_model(default_cfg):
    pytest.importorskip("mujoco")
    return derive(default_cfg).model


def _fly_mujoco(model, params, steps=30, u=None):
    from codegen.sim.mujoco_plant import MujocoPlant
    p = MujocoPlant(model, params)
    u = model.u_hover if u is None else u
    return np.array([p.step(u, 0.01) for _ in range(steps)]), p


def test_mujoco_gust_enters_as_the_wind_does(mujoco_model):
    """A constant gust equal to a wind flies bit-identically to that wind (the gust is added to the
    wind in the drag forces, nothing else); a varying gust changes the flight and is read once per
    physics step at t = k timestep."""
    from codegen.sim.mujoco_plant import MujocoParams
    x_wind, _ = _fly_mujoco(mujoco_model, MujocoParams(wind=(3.0, 1.0, 0.0)))
    x_gust, _ = _fly_mujoco(mujoco_model, MujocoParams(wind=(1.0, 0.0, 0.0), gust=lambda t: np.array([2.0, 1.0, 0.0])))
    np.testing.assert_array_equal(x_wind, x_gust)
    x_calm, _ = _fly_mujoco(mujoco_model, MujocoParams())
    assert np.abs(x_wind[-1, 5] - x_calm[-1, 5]) > 1e-3        # the wind pushes: vx differs by mm/s
    seen = []
    x_var, _ = _fly_mujoco(mujoco_model, MujocoParams(gust=lambda t: seen.append(t) or np.array([3.0 * t, 0.0, 0.0])),
                           steps=3)
    np.testing.assert_allclose(seen, 0.001 * np.arange(30), rtol=0, atol=1e-15)
    assert not np.array_equal(x_var, x_calm[:3])


def test_mujoco_wind_is_in_the_world_frame_z_up(mujoco_model):
    """A vertical wind of +2 m/s (z up) lifts the hovering vehicle: the drag -d (v - w) pushes
    +z, by (d_uav + d_l) w / m_total = 0.4 / 5.05 m/s^2 at first (0.01 m/s after 0.3 s, less as
    the vehicle moves with the air); a horizontal +x wind pushes +x."""
    from codegen.sim.mujoco_plant import MujocoParams
    x_up, _ = _fly_mujoco(mujoco_model, MujocoParams(wind=(0.0, 0.0, 2.0)))
    x_calm, _ = _fly_mujoco(mujoco_model, MujocoParams())
    dvz = x_up[-1, 7] - x_calm[-1, 7]
    assert 0.5 * 0.3 * 0.4 / 5.05 < dvz < 1.0 * 0.3 * 0.4 / 5.05
    x_x, _ = _fly_mujoco(mujoco_model, MujocoParams(wind=(2.0, 0.0, 0.0)))
    assert x_x[-1, 5] - x_calm[-1, 5] > 0


def test_rigid_plant_wind_force_is_the_drag_of_the_relative_velocity(default_cfg):
    """On the rigid plant --wind is the force d w on each body (the model's linear drag -d v, so
    -d (v - w) in all): a vehicle moving with the air, payload at rest below, at hover thrust feels
    no drag and keeps its velocity (to the RK4 rounding); without the force it slows down."""
    import argparse
    from codegen.sim.plant import Plant
    from codegen.workflows.simulate import conditions
    model = derive(default_cfg).model
    args = argparse.Namespace(plant="rigid", wind=(1.5, -0.5, 0.2), turbulence=None, k_att=None, cable_mass=None,
                              noise_scale=None, seed=0)
    kw, rec = conditions(args, default_cfg)
    assert rec["wind_mps"] == [1.5, -0.5, 0.2] and rec["cable_mass_kg"] is None
    x0 = np.array(model.x_hover, dtype=float)
    x0[5:8] = args.wind
    with_f, without = Plant(model, x0=x0), Plant(model, x0=x0)
    for _ in range(20):
        with_f.step(model.u_hover, 0.01, kw["force"](with_f.t))
        without.step(model.u_hover, 0.01)
    np.testing.assert_allclose(with_f.x[5:8], args.wind, rtol=0, atol=1e-12)   # measured 1e-15
    assert np.all(np.abs(without.x[5:8] - args.wind)[:2] > 1e-3)


def test_noise_scale_multiplies_the_standard_deviations():
    s = scaled(SensorModel(seed=4, pos_bias=(0.1, 0.0, 0.0)), 3.0)
    np.testing.assert_allclose(s.std, 3.0 * SensorModel().std, rtol=1e-15)
    assert s.pos_bias == (0.1, 0.0, 0.0) and s.seed == 4
    x = np.zeros(13)
    y3 = np.array([s.measure(x)[0] for _ in range(2000)])
    one = SensorModel(seed=4, pos_bias=(0.1, 0.0, 0.0))
    y1 = np.array([one.measure(x)[0] for _ in range(2000)])
    # the same draws (same seed, a fresh generator), three times larger about the bias (to rounding)
    off = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(y3 - off, 3.0 * (y1 - off), rtol=0, atol=1e-15)
    with pytest.raises(ValueError):
        scaled(SensorModel(), -1.0)


# ---------------------------------------------------------------------------------------------
# final_offset_m

def test_final_offset_on_a_constructed_record():
    t = 0.01 * np.arange(1, 1001)                          # 10 ms loop, 10 s
    target = np.array([1.0, -2.0, -1.5])
    p = np.tile(target + [10.0, 0.0, 0.0], (t.size, 1))    # far off before the last 2 s...
    last = t >= 8.0 - 1e-9
    p[last] = target + [0.03, 0.04, 0.0]                   # ... 5 cm off over them (201 samples)
    assert last.sum() == 201
    assert metrics.final_offset(t, p, target) == pytest.approx(0.05, rel=1e-12)
    # distance growing linearly over the window: the mean is the midpoint's
    p[last] = target + np.outer(t[last] - 8.0, [0.0, 0.0, 0.1])
    assert metrics.final_offset(t, p, target) == pytest.approx(0.1, rel=1e-12)
    p[~last] = target                                       # nothing before the window counts
    assert metrics.final_offset(t, p, target) == pytest.approx(0.1, rel=1e-12)
    with pytest.raises(ValueError):
        metrics.final_offset(t, p[:, :2], target)


# ---------------------------------------------------------------------------------------------
# the command line

def _run(argv) -> int:
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return exc.code


SQ = ["simulate", "--trajectory", "square"]
MJ = [*SQ, "--plant", "mujoco"]
REFUSED = [
    (["simulate", "--wind", "3,0,0"], "--wind"),                       # the open-loop estimation run
    (["simulate", "--noise-scale", "2"], "--noise-scale"),
    ([*SQ, "--cable-mass", "0.3"], "--cable-mass"),                   # rigid plant
    ([*SQ, "--attitude-gain", "3"], "--attitude-gain"),
    ([*SQ, "--attitude-tau", "0.3"], "--attitude-tau"),
    ([*MJ, "--cable-mass", "-0.1"], "--cable-mass"),
    ([*MJ, "--cable-mass", "0"], "--cable-mass"),
    ([*MJ, "--cable-mass", "nan"], "--cable-mass"),
    ([*MJ, "--attitude-gain", "inf"], "--attitude-gain"),
    ([*MJ, "--attitude-tau", "0"], "--attitude-tau"),
    ([*MJ, "--attitude-gain", "3", "--attitude-tau", "0.3"], "--attitude-gain and --attitude-tau"),
    ([*MJ, "--noise-scale", "-1"], "--noise-scale"),
    ([*MJ, "--wind", "3,0"], "--wind"),
    ([*MJ, "--wind", "3,inf,0"], "--wind"),
    ([*MJ, "--wind", "a,b,c"], "--wind"),
    ([*MJ, "--turbulence", "strong"], "--turbulence"),
    ([*MJ, "--turbulence", "-3"], "--turbulence"),
    ([*SQ, "--through", "module", "--wind", "3,0,0"], "--wind"),       # rigid: a force of the Python loop only
    ([*SQ, "--through", "mavlink", "--turbulence", "light"], "--turbulence"),
    ([*SQ, "--fault", "gusts", "--wind", "3,0,0"], "--wind"),          # the same force
    ([*MJ, "--through", "module", "--noise-scale", "2"], "--noise-scale"),
    ([*MJ, "--through", "mavlink", "--noise-scale", "2"], "--noise-scale"),
]


@pytest.mark.parametrize("argv,option", REFUSED, ids=[" ".join(a[3:] if a[1] == "--trajectory" else a[1:])
                                                      for a, _ in REFUSED])
def test_condition_that_cannot_apply_is_refused(argv, option, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = _run(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"error: {option}" in err, err
    assert list(tmp_path.iterdir()) == []


FLIGHT_S = 2.0   # [s]


def test_conditions_reach_the_mujoco_plant(tmp_path, shipped_cfg):
    """Every condition on the command line flies exactly what closedloop.fly flies when handed the
    same plant parameters and sensors (bit-identical final offset and RMSE), is recorded in the
    JSON, and changes the flight."""
    pytest.importorskip("mujoco")
    from codegen.sim.mujoco_plant import MujocoParams
    argv = [*MJ, "--duration", f"{FLIGHT_S:g}", "--wind", "3,1,0", "--turbulence", "light", "--cable-mass", "0.3",
            "--attitude-tau", "0.25", "--noise-scale", "3", "--seed", "2"]
    assert cli.main([*argv, "--json", str(tmp_path / "c.json")]) == 0
    res = json.loads((tmp_path / "c.json").read_text())
    c = res["conditions"]
    assert c["wind_mps"] == [3.0, 1.0, 0.0] and c["cable_mass_kg"] == 0.3 and c["k_att_per_s"] == 4.0
    assert c["noise_scale"] == 3.0 and c["turbulence"]["level"] == "light" and c["turbulence"]["seed"] == 2
    assert c["turbulence"]["airspeed_mps"] == pytest.approx(math.sqrt(10))
    wp = wpmod.builtin("square", 2.0)
    params = MujocoParams(wind=(3.0, 1.0, 0.0), gust=tb.DrydenGust("light", (3.0, 1.0, 0.0), dt=0.001, seed=2),
                          cable_mass=0.3, k_att=4.0)
    rec = cl.fly(shipped_cfg, FLIGHT_S, waypoints=wp, plant="mujoco", seed=2, mujoco_params=params,
                 sensors=scaled(SensorModel(seed=2), 3.0))
    assert res["final_offset_m"] == metrics.final_offset(rec.t, rec.payload, wp[-1, 1:4])
    calm = cl.fly(shipped_cfg, FLIGHT_S, waypoints=wp, plant="mujoco", seed=2)
    assert abs(res["final_offset_m"] - metrics.final_offset(calm.t, calm.payload, wp[-1, 1:4])) > 1e-3
