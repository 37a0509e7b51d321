"""python -m codegen identify: the flight controller's response fitted from a log.

Logs are flown on the MuJoCo plant (codegen/sim/flightlog.py) with known inner loops. What "the
attitude gain recovered" means (docs/identify.md): linearized per axis, the plant's P attitude loop
(gain k_att) on its rate loop (k_rate) is G(s) = 1 / (1 + s / k_att + s^2 / (k_att k_rate)); the mean
of its impulse response, -G'(0) / G(0), is 1 / k_att whatever k_rate is. The model fitted,
exp(-s T) / (1 + s tau), has mean tau + T. So the recovered gain is 1 / (tau + T) of the fit. The
motor lag enters the thrust only: G_F(s) = 1 / (1 + s motor_tau), recovered as the F channel's tau.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest

from codegen import cli
from codegen.generator import config
from codegen.sim import flightlog as fl
from codegen.sim.mujoco_plant import MujocoParams
from codegen.workflows import identify as idf

pytest.importorskip("mujoco")
pytest.importorskip("pyulog")

#: the requirement of issue 16: the attitude gain recovered within 5 %. Measured (4 s flights, the
#: default excitation, seeds 0/1): |1 / ((tau + T) k_att) - 1| at most 3.3 % over k_att 3, 5, 8 and
#: both axes; the plain first-order fit's 1 / (tau k_att) misses by 6-21 %.
GAIN_TOL = 0.05
#: the motor lag 0.03 s recovered as the thrust channel's tau: measured 0.0300-0.0309 s (3 %);
#: 5 % is a small factor above it
MOTOR_TAU_TOL = 0.05
FLIGHT = fl.Excitation(duration=4.0)


@pytest.fixture(scope="module")
def cfg():
    return config.load_default()


@pytest.fixture(scope="module")
def flights(cfg):
    return {k: fl.fly(cfg, MujocoParams(k_att=float(k)), FLIGHT) for k in (3, 5, 8)}


def test_simulate_is_the_exact_response_of_the_model():
    """The fit's model response against an ODE solver (scipy's RK45, tight tolerances) on a held
    input with a fractional delay: the response is exact, so they agree to the solver's accuracy."""
    from scipy.integrate import solve_ivp
    dt, K, tau, T, b = 0.01, 0.9, 0.13, 0.0437, 0.02
    rng = np.random.default_rng(4)
    u = np.repeat(rng.uniform(-1, 1, 30), 10)
    t = dt * np.arange(len(u))

    def u_of(s):
        return u[min(max(int(math.floor((s - T) / dt + 1e-12)), 0), len(u) - 1)]

    sol = solve_ivp(lambda s, a: [(K * u_of(s) + b - a[0]) / tau], (0, t[-1]), [0.1], t_eval=t,
                    max_step=dt / 20, rtol=1e-10, atol=1e-12)
    ours = idf.simulate(u, dt, K, tau, T, b, 0.1)
    # RK45 with max_step dt/20 across the input's discontinuities: measured 2e-7
    assert np.max(np.abs(ours - sol.y[0])) < 1e-6


def test_fit_recovers_a_first_order_plus_delay_log():
    """Data made by the model itself with known parameters and white noise: the fit finds them within
    3.29 standard errors (the 99.9 % interval: the draws are fixed by the seeds, and this one's worst
    is 2.0; the 95 % intervals covered 95-97.5 % of 40 draws, docs/identify.md), and the delay test
    keeps a 40 ms delay and refuses a zero one."""
    dt = 0.01
    t, u = fl.excitation(fl.Excitation(duration=4.0, seed=3), 1.0)
    u = u[:, 0]
    rng = np.random.default_rng(5)
    for T in (0.04, 0.0):
        y = idf.simulate(u, dt, 0.95, 0.15, T, 0.0, 0.0) + 0.003 * rng.standard_normal(len(u))
        r = idf.fit_channel("theta", t, u, y)
        assert r.delay_kept == (T > 0), (T, r.z_delay)
        c = r.chosen
        for name, true in (("K", 0.95), ("tau", 0.15)) + ((("delay", T),) if T > 0 else ()):
            z = (getattr(c, name) - true) / c.stderr[name]
            assert abs(z) < 3.29, (name, getattr(c, name), true, z)


@pytest.mark.parametrize("k_att", [3, 5, 8])
def test_attitude_gain_recovered_from_ulog(flights, cfg, k_att, tmp_path):
    log = flights[k_att]
    path = fl.write_ulog(log, tmp_path / "flight.ulg")
    res = idf.identify(idf.read_log(path, cfg.hover_thrust))
    for ch in ("theta", "phi"):
        r = res[ch]
        assert r.delay_kept, (ch, r.z_delay)
        c = r.with_delay
        err = abs(1.0 / ((c.tau + c.delay) * k_att) - 1.0)
        err_first_order = abs(1.0 / (r.first_order.tau * k_att) - 1.0)
        assert err < GAIN_TOL, (ch, c.tau, c.delay, err)
        # the delay is what makes it work: the plain first order misses by more (measured 6-21 %)
        assert err_first_order > GAIN_TOL and err_first_order > 1.5 * err, (ch, err_first_order, err)
    F = res["F"]
    assert not F.delay_kept, F.z_delay
    assert abs(F.chosen.tau / MujocoParams().motor_tau - 1.0) < MOTOR_TAU_TOL, F.chosen.tau


def test_csv_and_ulog_give_the_same_fit(flights, cfg, tmp_path):
    log = flights[5]
    a = idf.identify(idf.read_log(fl.write_csv(log, tmp_path / "f.csv"), cfg.hover_thrust))
    b = idf.identify(idf.read_log(fl.write_ulog(log, tmp_path / "f.ulg"), cfg.hover_thrust))
    for ch in idf.CHANNELS:
        for p in ("K", "tau", "delay"):
            x, y = getattr(a[ch].with_delay, p), getattr(b[ch].with_delay, p)
            # the ULog stores float32 quaternions (1e-7 relative) and recovers F only up to the scale
            # of its rpm (the mean); measured differences below 1e-3 (delay: 1e-4 s)
            assert abs(x - y) <= 1e-3 * max(abs(x), 0.1), (ch, p, x, y)


def test_cli_writes_a_loadable_fcu_section(flights, tmp_path, capsys):
    log = flights[5]
    path = fl.write_ulog(log, tmp_path / "f.ulg")
    out, js, png = tmp_path / "fcu.toml", tmp_path / "fit.json", tmp_path / "fit.png"
    assert cli.main(["identify", "--log", str(path), "--out", str(out), "--json", str(js), "--plot", str(png)]) == 0
    fcu = tomllib.loads(out.read_text())["fcu"]
    raw = tomllib.loads(config.DEFAULT_CONFIG.read_text())
    raw["fcu"] = fcu
    cfg2 = config.from_dict(raw)            # the schema accepts what identify writes
    assert cfg2.fcu.tau[0] != config.load_default().fcu.tau[0]
    assert "delay = [" in out.read_text()   # the delay is reported, as a comment (not in the schema)
    assert png.stat().st_size > 10_000 and '"delay_kept": true' in js.read_text()


def _cut(log: fl.FlightLog, keep) -> fl.FlightLog:
    return dataclasses.replace(log, t=log.t[keep], cmd=log.cmd[keep], meas=log.meas[keep], true=log.true[keep],
                               rpm=log.rpm[keep])


def _text(path, text):
    path.write_text(text)
    return path


def _run(tmp_path, capsys, path, *extra):
    rc = cli.main(["identify", "--log", str(path), *extra])
    return rc, capsys.readouterr().err


BAD = {
    "missing topic": (lambda log, p: fl.write_ulog(log, p / "a.ulg", topics=("vehicle_attitude_setpoint", "esc_status")),
                      "topic vehicle_attitude not in the log"),
    "missing ESC topic": (lambda log, p: fl.write_ulog(log, p / "a.ulg", topics=("vehicle_attitude_setpoint",
                                                                                  "vehicle_attitude")),
                          "topic esc_status not in the log"),
    "missing column": (lambda log, p: _text(p / "a.csv", fl.write_csv(log, p / "b.csv").read_text().replace(
        "phi_cmd", "roll_cmd", 1)), "missing column(s) phi_cmd"),
    "no excitation": (lambda log, p: fl.write_ulog(dataclasses.replace(log, cmd=log.cmd * [0, 1, 1]), p / "a.ulg"),
                      "theta: no excitation"),
    "gap": (lambda log, p: fl.write_ulog(_cut(log, np.r_[0:150, 200:len(log.t)]), p / "a.ulg"),
            "gap of 0.510 s at t = 1.490 s"),
    "too short": (lambda log, p: fl.write_csv(_cut(log, slice(0, 150)), p / "a.csv"), "too short: 1.49 s"),
    "NaN": (lambda log, p: fl.write_csv(dataclasses.replace(log, meas=np.where(
        np.arange(len(log.t))[:, None] == 120, [np.nan, 0, 0], log.meas)), p / "a.csv"),
        "column theta: NaN or infinite value at t = 1.200 s"),
    "not a log": (lambda log, p: _text(p / "a.csv", "hello\n"), "missing column(s) t"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_logs_are_refused_naming_what_is_wrong(flights, tmp_path, capsys, case):
    make, message = BAD[case]
    rc, err = _run(tmp_path, capsys, make(flights[5], tmp_path))
    assert rc == 2 and message in err, err


def test_attitude_only_without_esc_telemetry(flights, tmp_path, capsys):
    """--channels theta,phi fits a ULog without esc_status; the thrust keeps the configuration's."""
    path = fl.write_ulog(flights[5], tmp_path / "a.ulg", topics=("vehicle_attitude_setpoint", "vehicle_attitude"))
    out = tmp_path / "fcu.toml"
    assert cli.main(["identify", "--log", str(path), "--channels", "theta,phi", "--out", str(out)]) == 0
    fcu = tomllib.loads(out.read_text())["fcu"]
    assert fcu["tau"][2] == config.load_default().fcu.tau[2]


# ---------------------------------------------------------------- identify --payload

from codegen.sim import waypoints as wpmod                 # noqa: E402
from codegen.sim.sensors import SensorModel                # noqa: E402
from codegen.workflows import identify_payload as ipl      # noqa: E402
from codegen.workflows import simulate as simw             # noqa: E402

#: the payload the rigid-plant log is flown with (the plant is the model itself), and the
#: configuration flown: the default (1.5 kg on 2 m), the user's guess before identification
TRUE_MASS, TRUE_LENGTH = 1.1, 2.4
#: truth within this many standard errors of the fit: 3 (99.7 % two-sided) for one seeded log
#: (the 95 % interval's 1.96 would fail one log in twenty on a sound fit)
SE_TOL = 3.0


def _payload_flight(tmp_path_factory, wp=None, seed=3):
    base = config.load_default()
    raw = base.to_dict()
    raw["model"].update(payload_mass=TRUE_MASS, cable_length=TRUE_LENGTH)
    truth = config.from_dict(raw, name="truth")
    if wp is None:
        wp = wpmod.builtin("identify")
    d = tmp_path_factory.mktemp("payload_flight")
    sensors = SensorModel(seed=seed)
    res = simw.run_case(base, wp, seed=seed, gen_dir=d / "gen", ol_dir=d / "ol", plant_cfg=truth, keep=True,
                        sensors=sensors)
    return fl.from_loop(res["_rec"], base.hover_thrust, sensors, seed=seed), d


@pytest.fixture(scope="module")
def payload_logs(tmp_path_factory):
    log, d = _payload_flight(tmp_path_factory)
    return {"log": log, "csv": fl.save(log, d / "flight.csv"), "ulg": fl.save(log, d / "flight.ulg"), "dir": d}


@pytest.fixture(scope="module")
def payload_cli(payload_logs):
    """identify --payload on the ULog, through the command line: the configuration and the JSON."""
    d = payload_logs["dir"]
    out, js, png = d / "my_payload.toml", d / "fit.json", d / "fit.png"
    rc = cli.main(["identify", "--payload", "--log", str(payload_logs["ulg"]), "--out", str(out), "--json", str(js),
                   "--plot", str(png)])
    import json
    return rc, out, json.loads(js.read_text()), png


def test_payload_fit_recovers_the_plant_within_its_intervals(payload_cli):
    rc, out, js, png = payload_cli
    assert rc == 0
    for key, truth in (("cable_length", TRUE_LENGTH), ("payload_mass", TRUE_MASS)):
        p = js["parameters"][key]
        assert abs(p["value"] - truth) <= SE_TOL * p["stderr"], (key, p, truth)
        lo, hi = p["ci95"]
        assert lo < p["value"] < hi and hi - lo < 0.2 * truth      # an interval that says something
    # the targets on the model's own plant: the length within 1 %, the mass within 5 %
    assert abs(js["parameters"]["cable_length"]["value"] / TRUE_LENGTH - 1) < 0.01
    assert abs(js["parameters"]["payload_mass"]["value"] / TRUE_MASS - 1) < 0.05
    assert set(js["supported"]) == {"payload_drag", "cable_mass"}
    assert js["fcu"]["theta"]["first_order"]["tau"] == pytest.approx(config.load_default().fcu.tau[0], rel=0.05)
    assert png.stat().st_size > 10_000


def test_payload_configuration_generates_as_written(payload_cli, tmp_path):
    rc, out, js, _ = payload_cli
    cfg = config.load(out)
    assert cfg.model.cable_length == pytest.approx(js["parameters"]["cable_length"]["value"], rel=1e-5)
    assert cfg.model.payload_mass == pytest.approx(js["parameters"]["payload_mass"]["value"], rel=1e-5)
    assert cfg.model.uav_mass == config.load_default().model.uav_mass
    assert cli.main(["generate", "--config", str(out), "--out", str(tmp_path / "gen")]) == 0
    assert (tmp_path / "gen" / "sp_kf.c").is_file()


def test_payload_csv_and_ulog_give_the_same_estimate(payload_logs):
    base = config.load_default()
    fits = {k: ipl.identify_payload(payload_logs[k], base, fit_optional=(), fcu=False)[1].fit for k in ("csv", "ulg")}
    for key in ("cable_length", "payload_mass"):
        a, b = fits["csv"].values[key], fits["ulg"].values[key]
        # the ULog stores float32: a difference far below the estimate's own standard error
        assert abs(a - b) < 0.05 * fits["csv"].stderr[key], (key, a, b)


def test_payload_fit_with_a_wrong_uav_mass_is_detected(payload_logs):
    """The UAV mass is known (the configuration's); fitted with it 30 % too heavy, the payload mass
    comes out wrong and the truth falls outside the interval: the fit depends on the known mass."""
    base = config.load_default()
    wrong = base.replace(model=dataclasses.replace(base.model, uav_mass=base.model.uav_mass * 1.3))
    f = ipl.identify_payload(payload_logs["ulg"], wrong, fit_optional=(), fcu=False)[1].fit
    lo, hi = f.ci("payload_mass")
    assert not lo <= TRUE_MASS <= hi, (lo, hi)


def test_a_log_without_swing_is_refused_in_one_line(tmp_path_factory, capsys):
    hover = np.array([[1.0, 0.0, 0.0, -2.0], [8.0, 0.0, 0.0, -2.0]])
    log, d = _payload_flight(tmp_path_factory, wp=hover)
    path = fl.save(log, d / "hover.ulg")
    rc = cli.main(["identify", "--payload", "--log", str(path), "--out", str(d / "x.toml")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "the swing is not excited" in err and "rad more" in err, err
    assert not (d / "x.toml").exists()


def test_payload_log_without_position_is_refused(payload_logs, tmp_path, capsys):
    path = fl.write_ulog(payload_logs["log"], tmp_path / "a.ulg",
                         topics=("vehicle_attitude_setpoint", "vehicle_attitude", "esc_status"))
    rc = cli.main(["identify", "--payload", "--log", str(path)])
    err = capsys.readouterr().err
    assert rc == 2 and "vehicle_local_position not in the log" in err, err


@pytest.mark.parametrize("argv, message", [
    (["simulate", "--log", "x.ulg"], "--log: applies to a mission only"),
    (["simulate", "--trajectory", "identify", "--log", "x.txt"], "--log x.txt: the suffix sets the format"),
    (["simulate", "--trajectory", "identify", "--through", "module", "--log", "x.ulg"],
     "--log: applies to --through python"),
    (["identify", "--payload", "--log", "x.ulg", "--channels", "theta"], "--channels: not with --payload"),
    (["identify", "--payload", "--log", "x.ulg", "--fcu-only", "--out", "y.toml"], "--fcu-only: not with --payload"),
    (["identify", "--log", "x.ulg", "--jobs", "2"], "--jobs: applies to --study only"),
    (["identify", "--study", "3"], "--study: give --out FILE.json"),
    (["identify", "--study", "0", "--out", "s.json"], "--study: need 1 to"),
    (["identify", "--study", "3", "--out", "s.json", "--log", "x.ulg"], "--log: --study flies its own logs"),
    (["identify", "--payload"], "--log: required"),
])
def test_log_and_payload_options_refused_naming_the_option(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err and not list(tmp_path.iterdir()), err
