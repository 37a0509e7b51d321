"""The firmware adapter library (firmware_module/adapter): every conversion round-trips, the
conventions match an independent construction (scipy's rotations), the plan hand-over reproduces
the simulation's reference, the watchdog's transitions, and a recorded closed-loop flight replayed
through the adapter's PX4 boundary gives the same commands as the pure simulation."""
from pathlib import Path

import cffi
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from codegen.host import build as cbuild
from codegen.sim import closedloop as cl

ADAPTER = Path(__file__).resolve().parent.parent / "firmware_module" / "adapter"


@pytest.fixture(scope="module")
def ad(tmp_path_factory):
    """The adapter built with the project's strict flags and loaded through cffi."""
    lib_path = cbuild.compile_shared([ADAPTER / "sp_adapter.c"], tmp_path_factory.mktemp("ad") / "libsp_adapter.so")
    ffi = cffi.FFI()
    ffi.cdef(cbuild.cdef_of(ADAPTER / "sp_adapter.h"))
    return ffi, ffi.dlopen(str(lib_path))


def f3(ffi, v):
    return ffi.new("float[3]", [float(x) for x in v])


def arr(ffi, c, n):
    return np.array([c[i] for i in range(n)], dtype=float)


def T_of(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, s, 0], [s, -c, 0], [0, 0, -1.0]])


def test_frames_round_trip_and_convention(ad):
    ffi, lib = ad
    rng = np.random.default_rng(0)
    out, back = ffi.new("float[3]"), ffi.new("float[3]")
    for _ in range(200):
        psi, p = rng.uniform(-np.pi, np.pi), rng.normal(0, 10, 3)
        lib.sp_ad_ned_to_model(psi, f3(ffi, p), out)
        lib.sp_ad_model_to_ned(psi, out, back)
        np.testing.assert_allclose(arr(ffi, back, 3), p, atol=1e-5)          # float32 of |p| ~ 10
        np.testing.assert_allclose(arr(ffi, out, 3), T_of(psi) @ p, atol=1e-5)
    # heading north: model x = north, y = west (left), z = up
    lib.sp_ad_ned_to_model(0.0, f3(ffi, [1.0, 2.0, 3.0]), out)
    np.testing.assert_allclose(arr(ffi, out, 3), [1.0, -2.0, -3.0])
    # (the reference itself: T is a proper rotation and its own inverse)
    assert np.linalg.det(T_of(0.7)) == pytest.approx(1.0) and np.allclose(T_of(0.7) @ T_of(0.7), np.eye(3))


def test_attitude_round_trip_and_independent_convention(ad):
    ffi, lib = ad
    rng = np.random.default_rng(1)
    q = ffi.new("float[4]")
    th, ph, yaw = ffi.new("float *"), ffi.new("float *"), ffi.new("float *")
    D = np.diag([1.0, -1.0, -1.0])
    for _ in range(300):
        psi, theta, phi = rng.uniform(-np.pi, np.pi), rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8)
        lib.sp_ad_tilt_to_quat(psi, theta, phi, q)
        qv = arr(ffi, q, 4)
        # independent: R_NED_FRD = T Ry(theta) Rx(phi) D, via scipy (quaternion x y z w)
        RM = Rotation.from_euler("YX", [theta, phi]).as_matrix()
        R = T_of(psi) @ RM @ D
        R_q = Rotation.from_quat([qv[1], qv[2], qv[3], qv[0]]).as_matrix()
        np.testing.assert_allclose(R_q, R, atol=2e-6)
        assert lib.sp_ad_quat_to_tilt(psi, q, th, ph, yaw) == 1
        assert th[0] == pytest.approx(theta, abs=2e-6) and ph[0] == pytest.approx(phi, abs=2e-6)
        assert abs(yaw[0]) < 2e-6
    # a positive model pitch tilts the thrust forward: nose down, i.e. a negative PX4 (FRD) pitch
    lib.sp_ad_tilt_to_quat(0.0, 0.1, 0.0, q)
    eul = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_euler("ZYX")
    assert eul[1] == pytest.approx(-0.1, abs=1e-6) and abs(eul[0]) < 1e-6 and abs(eul[2]) < 1e-6
    assert lib.sp_ad_quat_to_tilt(0.0, ffi.new("float[4]", [float("nan"), 0, 0, 0]), th, ph, ffi.NULL) == 0
    assert lib.sp_ad_quat_to_tilt(0.0, ffi.new("float[4]", [0, 0, 0, 0]), th, ph, ffi.NULL) == 0


def test_thrust_mapping(ad):
    ffi, lib = ad
    m = ffi.new("sp_ad_thrust_map *", {"hover_thrust_n": 49.05, "hover_throttle": 0.5, "throttle_min": 0.1,
                                       "throttle_max": 0.9})
    for f in np.linspace(10.0, 88.0, 40):
        thr = lib.sp_ad_newton_to_throttle(m, f)
        assert thr == pytest.approx(f / 49.05 * 0.5, rel=1e-6)
        assert lib.sp_ad_throttle_to_newton(m, thr) == pytest.approx(f, rel=1e-6)
    assert lib.sp_ad_newton_to_throttle(m, 49.05) == pytest.approx(0.5)
    assert lib.sp_ad_newton_to_throttle(m, 500.0) == pytest.approx(0.9)
    assert lib.sp_ad_newton_to_throttle(m, -5.0) == pytest.approx(0.1)
    assert lib.sp_ad_newton_to_throttle(m, float("nan")) == pytest.approx(0.5)
    q, tb = ffi.new("float[4]"), ffi.new("float[3]")
    assert lib.sp_ad_setpoint(0.3, m, f3(ffi, [0.1, float("inf"), 50.0]), q, tb) == 0
    np.testing.assert_allclose(arr(ffi, tb, 3), [0.0, 0.0, -0.5])
    # the fallback is the level attitude at the held heading (independent: R_NED_FRD = T(psi) D)
    qv = arr(ffi, q, 4)
    R_q = Rotation.from_quat([qv[1], qv[2], qv[3], qv[0]]).as_matrix()
    np.testing.assert_allclose(R_q, T_of(0.3) @ np.diag([1.0, -1.0, -1.0]), atol=2e-7)
    # a finite command: the set point's tilt and throttle are the command's
    assert lib.sp_ad_setpoint(0.3, m, f3(ffi, [0.1, -0.2, 60.0]), q, tb) == 1
    th, ph = ffi.new("float *"), ffi.new("float *")
    assert lib.sp_ad_quat_to_tilt(0.3, q, th, ph, ffi.NULL) == 1
    assert th[0] == pytest.approx(0.1, abs=2e-6) and ph[0] == pytest.approx(-0.2, abs=2e-6)
    np.testing.assert_allclose(arr(ffi, tb, 3), [0.0, 0.0, -60.0 / 49.05 * 0.5], rtol=1e-6)


def fill_plan(ffi, lib, buf, t_start, payload, u, ts=0.05):
    slot = lib.sp_ad_plan_write_slot(buf)
    slot.t_start, slot.ts, slot.n = t_start, ts, len(payload)
    for i in range(len(payload)):
        for j in range(3):
            slot.payload[3 * i + j] = payload[i, j]
            slot.u[3 * i + j] = u[i, j]
    lib.sp_ad_plan_commit(buf)


def test_plan_hand_over_matches_the_simulation(ad):
    ffi, lib = ad
    rng = np.random.default_rng(2)
    buf = ffi.new("sp_ad_plan_buffer *")
    lib.sp_ad_plan_buffer_init(buf)
    ref = ffi.new("float[300]")
    assert lib.sp_ad_plan_reference(buf, 0.0, 0.05, 50, ref) == 0      # nothing committed yet
    for t_start, t in ((1.1, 1.13), (2.1, 2.5), (3.1, 17.9)):
        payload, u = rng.normal(0, 3, (301, 3)), rng.normal(0, 1, (301, 3))
        first = lib.sp_ad_plan_write_slot(buf)
        fill_plan(ffi, lib, buf, t_start, payload, u)
        assert lib.sp_ad_plan_write_slot(buf) != first                 # the next write goes to the other slot
        assert lib.sp_ad_plan_reference(buf, t, 0.05, 50, ref) == 1
        # the adapter's stage lengths are float32 (0.05 -> 0.050000000745): so are the reference's
        ts32 = float(np.float32(0.05))
        expect = cl.Plan(t_start, ts32, payload, u).reference(t + ts32 * np.arange(1, 51))
        # float32 storage of the plan and of the result (values up to ~10): 1e-6
        np.testing.assert_allclose(arr(ffi, ref, 300).reshape(50, 6), expect, rtol=1e-6, atol=1e-6)


def test_watchdog_transitions(ad):
    ffi, lib = ad
    w = ffi.new("sp_ad_watchdog *")
    c = ffi.new("sp_ad_watchdog_cfg *", {"pos_timeout": 0.1, "att_timeout": 0.05, "max_solver_failures": 3,
                                          "hold_time": 1.0, "recover_time": 0.5})
    lib.sp_ad_watchdog_init(w, 7)
    step = lambda t, pa=0.01, aa=0.01, ok=1, rc=7: lib.sp_ad_watchdog_update(w, c, t, pa, aa, ok, rc)  # noqa: E731
    assert step(0.0) == lib.SP_AD_NORMAL
    assert step(0.01, pa=0.5) == lib.SP_AD_HOLD_PLAN and w.flags == lib.SP_AD_FLAG_POS_STALE
    assert step(0.5, pa=0.5) == lib.SP_AD_HOLD_PLAN
    assert step(1.2, pa=float("nan")) == lib.SP_AD_HOVER                      # stale for longer than hold_time
    # recover_time (0.5 s) counts from the last faulty update (1.2 s)
    assert step(1.3) == lib.SP_AD_HOVER and step(1.69) == lib.SP_AD_HOVER
    assert step(1.71) == lib.SP_AD_NORMAL
    assert step(2.0, ok=0) == lib.SP_AD_NORMAL and step(2.01, ok=0) == lib.SP_AD_NORMAL
    assert step(2.02, ok=0) == lib.SP_AD_HOLD_PLAN and w.flags == lib.SP_AD_FLAG_SOLVER
    lib.sp_ad_watchdog_init(w, 7)
    assert step(3.0, rc=8) == lib.SP_AD_HOLD_PLAN and w.flags == lib.SP_AD_FLAG_EST_RESET


def test_replay_of_a_flight_through_the_px4_boundary(ad, default_cfg, problem, gen_dirs):
    """A closed-loop flight (square, dt 2 s) is replayed as PX4 would see it: positions and
    velocities in NED at a held heading of 0.6 rad, attitudes as quaternions; the adapter turns
    them back into the model's measurements, and the commands into set points and back.  The
    measurements and commands agree with the simulation's to float32 resolution."""
    ffi, lib = ad
    from codegen.sim import waypoints as wpmod
    wp = wpmod.builtin("square", 2.0)
    rec = cl.fly(default_cfg, 8.0, waypoints=wp, problem=problem, gen_dir=gen_dirs["double"])
    psi = 0.6
    m = ffi.new("sp_ad_thrust_map *", {"hover_thrust_n": float(problem.model.u_hover[2]), "hover_throttle": 0.45,
                                       "throttle_min": 0.05, "throttle_max": 1.0})
    ned, back = ffi.new("float[3]"), ffi.new("float[3]")
    q, tb = ffi.new("float[4]"), ffi.new("float[3]")
    th, ph, yaw = ffi.new("float *"), ffi.new("float *"), ffi.new("float *")
    worst_pos = worst_att = worst_cmd = worst_f = 0.0
    for x, u in zip(rec.x_true[::5], rec.u[::5]):
        for sl in (slice(0, 3), slice(5, 8)):                               # position, velocity
            lib.sp_ad_model_to_ned(psi, f3(ffi, x[sl]), ned)                 # what PX4 publishes
            lib.sp_ad_ned_to_model(psi, ned, back)                           # what the module feeds in
            worst_pos = max(worst_pos, np.abs(arr(ffi, back, 3) - x[sl]).max())
        lib.sp_ad_tilt_to_quat(psi, x[10], x[11], q)                        # vehicle_attitude.q
        lib.sp_ad_quat_to_tilt(psi, q, th, ph, yaw)
        worst_att = max(worst_att, abs(th[0] - x[10]), abs(ph[0] - x[11]), abs(yaw[0]))
        assert lib.sp_ad_setpoint(psi, m, f3(ffi, u), q, tb) == 1           # vehicle_attitude_setpoint
        lib.sp_ad_quat_to_tilt(psi, q, th, ph, ffi.NULL)
        worst_cmd = max(worst_cmd, abs(th[0] - u[0]), abs(ph[0] - u[1]))
        worst_f = max(worst_f, abs(lib.sp_ad_throttle_to_newton(m, -tb[2]) - u[2]))
    # float32 resolution (eps 1.19e-7).  Measured: positions and velocities (up to 5.1 m, 2.2 m/s)
    # 6.9e-7 (1.5 ulp of the largest), attitude through the quaternion 2.4e-7 rad, commands 6.5e-8 rad,
    # thrust (about 50 N) 5.7e-6 N (1.5 ulp); the bounds are 3.5-5x that
    eps = float(np.finfo(np.float32).eps)
    assert worst_pos < 4 * eps * np.abs(rec.x_true[:, [0, 1, 2, 5, 6, 7]]).max(), worst_pos
    assert worst_att < 1e-6 and worst_cmd < 3e-7 and worst_f < 2e-5, (worst_att, worst_cmd, worst_f)
