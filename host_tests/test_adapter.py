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


def fill_plan(ffi, lib, buf, t_start, payload, u, ts=0.05, hold_t=float("inf"), hold=(0.0,) * 6):
    slot = lib.sp_ad_plan_write_slot(buf)
    slot.t_start, slot.ts, slot.n, slot.hold_t = t_start, ts, len(payload), hold_t
    for j in range(6):
        slot.hold[j] = hold[j]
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
    for t_start, t, hold_t in ((1.1, 1.13, np.inf), (2.1, 2.5, 3.0), (3.1, 17.9, 10.0), (4.1, 4.2, 4.0)):
        payload, u = rng.normal(0, 3, (301, 3)), rng.normal(0, 1, (301, 3))
        hold = rng.normal(0, 2, 6)
        first = lib.sp_ad_plan_write_slot(buf)
        fill_plan(ffi, lib, buf, t_start, payload, u, hold_t=hold_t, hold=hold)
        assert lib.sp_ad_plan_write_slot(buf) != first                 # the next write goes to the other slot
        assert lib.sp_ad_plan_reference(buf, t, 0.05, 50, ref) == 1
        # the adapter's stage lengths are float32 (0.05 -> 0.050000000745): so are the reference's
        ts32 = float(np.float32(0.05))
        expect = cl.Plan(t_start, ts32, payload, u, hold_t, np.float32(hold)).reference(t + ts32 * np.arange(1, 51))
        # the hold from hold_t on (the last waypoint within the horizon reached), as the simulation's
        # float32 storage of the plan and of the result (values up to ~10): 1e-6
        np.testing.assert_allclose(arr(ffi, ref, 300).reshape(50, 6), expect, rtol=1e-6, atol=1e-6)


def test_watchdog_transitions(ad):
    ffi, lib = ad
    w = ffi.new("sp_ad_watchdog *")
    c = ffi.new("sp_ad_watchdog_cfg *", {"pos_timeout": 0.1, "att_timeout": 0.05, "max_solver_failures": 3,
                                          "hold_time": 1.0, "recover_time": 0.5})
    for t0 in (0, 36 * 3600 * 10**6):  # at start-up and after 36 h of flight (hrt microseconds)
        lib.sp_ad_watchdog_init(w, 7)
        step = lambda t, pa=0.01, aa=0.01, ok=1, rc=7: lib.sp_ad_watchdog_update(  # noqa: E731
            w, c, t0 + round(t * 1e6), pa, aa, ok, rc)
        assert step(0.0) == lib.SP_AD_NORMAL
        assert step(0.01, pa=0.5) == lib.SP_AD_HOLD_PLAN and w.flags == lib.SP_AD_FLAG_POS_STALE
        assert step(0.5, pa=0.5) == lib.SP_AD_HOLD_PLAN
        assert step(1.0099, pa=0.5) == lib.SP_AD_HOLD_PLAN                    # 0.9999 s of 1.0 s
        assert step(1.011, pa=float("nan")) == lib.SP_AD_HOVER                # stale for longer than hold_time
        # recover_time (0.5 s) counts from the last faulty update (1.011 s), to the microsecond
        assert step(1.3) == lib.SP_AD_HOVER and step(1.510999) == lib.SP_AD_HOVER
        assert step(1.511) == lib.SP_AD_NORMAL
        assert step(2.0, ok=0) == lib.SP_AD_NORMAL and step(2.01, ok=0) == lib.SP_AD_NORMAL
        assert step(2.02, ok=0) == lib.SP_AD_HOLD_PLAN and w.flags == lib.SP_AD_FLAG_SOLVER
        lib.sp_ad_watchdog_init(w, 7)
        assert step(3.0, rc=8) == lib.SP_AD_HOLD_PLAN and w.flags == lib.SP_AD_FLAG_EST_RESET


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def quat_R(q):
    """FRD -> NED rotation of a Hamilton quaternion (w x y z), written independently of the adapter."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_frame_apart_from_heading(ad):
    """The model frame psi_f and the held heading psi_h apart (an estimator heading reset moves
    psi_h, not the frame): q_d's thrust direction is the model's, expressed in NED through psi_f,
    and its heading is psi_h; the tilt read back is the commanded one; with psi_f = psi_h the set
    point is the one of sp_ad_tilt_to_quat."""
    ffi, lib = ad
    rng = np.random.default_rng(11)
    q, q0 = ffi.new("float[4]"), ffi.new("float[4]")
    th, ph = ffi.new("float *"), ffi.new("float *")
    worst_dir = worst_yaw = worst_tilt = worst_same = 0.0
    for _ in range(300):
        psi_f, psi_h = rng.uniform(-np.pi, np.pi, 2)
        theta, phi = rng.uniform(-0.6, 0.6, 2)
        lib.sp_ad_thrust_attitude(psi_f, psi_h, theta, phi, q)
        R = quat_R(arr(ffi, q, 4))
        t_model = np.array([np.cos(phi) * np.sin(theta), -np.sin(phi), np.cos(phi) * np.cos(theta)])  # z up
        T = np.array([[np.cos(psi_f), np.sin(psi_f), 0], [np.sin(psi_f), -np.cos(psi_f), 0], [0, 0, -1]])
        worst_dir = max(worst_dir, np.abs(-R[:, 2] - T @ t_model).max())   # thrust along -z_FRD
        # heading: body x lies in the vertical plane of psi_h (PX4's bodyzToAttitude), pointing forward
        x_b = R[:, 0]
        worst_yaw = max(worst_yaw, abs(np.arctan2(np.sin(np.arctan2(x_b[1], x_b[0]) - psi_h),
                                                  np.cos(np.arctan2(x_b[1], x_b[0]) - psi_h))))
        assert lib.sp_ad_thrust_tilt(psi_f, q, th, ph) == 1
        worst_tilt = max(worst_tilt, abs(th[0] - theta), abs(ph[0] - phi))
        lib.sp_ad_thrust_attitude(psi_h, psi_h, theta, phi, q)
        lib.sp_ad_tilt_to_quat(psi_h, theta, phi, q0)
        worst_same = max(worst_same, np.abs(arr(ffi, q, 4) - arr(ffi, q0, 4)).max())
    # float32: measured direction 1.3e-7, heading 2.4e-7 rad, tilt 1.9e-7 rad, same-frame quaternion
    # 1.2e-7 (1 ulp); bounds about 3x (a sign or axis error is O(0.1))
    assert worst_dir < 4e-7 and worst_yaw < 7e-7 and worst_tilt < 6e-7 and worst_same < 4e-7, \
        (worst_dir, worst_yaw, worst_tilt, worst_same)
    assert lib.sp_ad_thrust_tilt(0.0, ffi.new("float[4]", [float("nan"), 0, 0, 0]), th, ph) == 0
    assert lib.sp_ad_thrust_tilt(0.0, ffi.new("float[4]", [0, 0, 0, 0]), th, ph) == 0


def test_command_of_a_px4_setpoint(ad):
    """The command another controller flew, read back from its attitude set point (what the filter
    is fed before the module flies): the inverse of sp_ad_setpoint_frame, at any heading."""
    ffi, lib = ad
    rng = np.random.default_rng(5)
    m = ffi.new("sp_ad_thrust_map *", {"hover_thrust_n": 49.05, "hover_throttle": 0.42, "throttle_min": 0.05,
                                       "throttle_max": 1.0})
    q, tb, u = ffi.new("float[4]"), ffi.new("float[3]"), ffi.new("float[3]")
    worst = np.zeros(3)
    for _ in range(200):
        psi_f, psi_h = rng.uniform(-np.pi, np.pi, 2)
        cmd = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(30.0, 90.0)]
        assert lib.sp_ad_setpoint_frame(psi_f, psi_h, m, f3(ffi, cmd), q, tb) == 1
        assert lib.sp_ad_command_of_setpoint(psi_f, m, q, tb, u) == 1
        worst = np.maximum(worst, np.abs(arr(ffi, u, 3) - cmd))
    # float32: measured 1.2e-7 rad, 1.5e-7 rad, 1.1e-5 N (thrust up to 90 N: 1.5 ulp); bounds ~3x
    assert worst[0] < 4e-7 and worst[1] < 5e-7 and worst[2] < 3.5e-5, worst
    tb_bad = ffi.new("float[3]", [0.0, 0.0, float("nan")])
    assert lib.sp_ad_command_of_setpoint(0.0, m, q, tb_bad, u) == 0 and list(u) == [0.0, 0.0, np.float32(49.05)]


def test_hover_throttle_source(ad):
    """PMPC_THR_HOV > 0 wins; < 0 takes a valid, finite hover thrust estimate, else MPC_THR_HOVER."""
    _, lib = ad
    f32 = lambda v: float(np.float32(v))  # noqa: E731
    assert lib.sp_ad_hover_throttle(0.55, 1, 0.4, 0.5) == f32(0.55)
    assert lib.sp_ad_hover_throttle(-1.0, 1, 0.4, 0.5) == f32(0.4)
    assert lib.sp_ad_hover_throttle(-1.0, 0, 0.4, 0.5) == f32(0.5)
    assert lib.sp_ad_hover_throttle(-1.0, 1, float("nan"), 0.5) == f32(0.5)
    assert lib.sp_ad_hover_throttle(0.0, 1, 0.4, 0.5) == f32(0.5)


def test_plan_shift_and_clear(ad):
    """An estimator position reset moves the readable plan with the frame; clearing forgets it."""
    ffi, lib = ad
    buf = ffi.new("sp_ad_plan_buffer *")
    lib.sp_ad_plan_buffer_init(buf)
    rng = np.random.default_rng(3)
    payload, u = rng.normal(0, 3, (301, 3)), rng.normal(0, 1, (301, 3))
    fill_plan(ffi, lib, buf, 0.0, payload, u)
    ref0, ref1 = ffi.new("float[300]"), ffi.new("float[300]")
    assert lib.sp_ad_plan_reference(buf, 1.0, 0.05, 50, ref0) == 1
    d = [1.0, -0.5, 0.25]
    lib.sp_ad_plan_shift(buf, f3(ffi, d))
    assert lib.sp_ad_plan_reference(buf, 1.0, 0.05, 50, ref1) == 1
    a, b = arr(ffi, ref0, 300).reshape(50, 6), arr(ffi, ref1, 300).reshape(50, 6)
    np.testing.assert_allclose(b[:, :3] - a[:, :3], np.tile(d, (50, 1)), atol=2e-6)   # float32 of |p| ~ 10
    np.testing.assert_array_equal(b[:, 3:], a[:, 3:])                                 # commands are frame-free
    lib.sp_ad_plan_clear(buf)
    assert lib.sp_ad_plan_reference(buf, 1.0, 0.05, 50, ref1) == 0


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


def test_waypoint_window_is_the_simulations(ad):
    """The module hands the planner the waypoints closedloop._select_waypoints hands it in the
    simulation, for random waypoint sets, plan starts and caps."""
    ffi, lib = ad
    rng = np.random.default_rng(12)
    first = ffi.new("int *")
    for _ in range(400):
        n = int(rng.integers(1, 80))
        times = np.cumsum(rng.uniform(0.1, 3.0, n)) - rng.uniform(0, 20)
        wp = np.column_stack([times, rng.normal(0, 1, (n, 3))])
        t0, cap, horizon = float(rng.uniform(-5, 25)), int(rng.integers(1, 70)), 15.0
        expect = cl._select_waypoints(wp, t0, horizon, cap)
        rel = ffi.new("float[]", [float(v) for v in wp[:, 0] - t0])
        cnt = lib.sp_ad_waypoint_window(rel, n, horizon, 1.0, cap, first)
        got = wp[first[0]:first[0] + cnt]
        assert cnt == len(expect) and np.allclose(got[:, 1:], expect[:, 1:]), (n, t0, cap, cnt, len(expect))


def test_plan_takes_over_at_its_start(ad):
    """A committed plan takes over at its t_start; before, the previous one stays in force (as
    closedloop.fly keeps it pending), and its slot is not handed to the writer meanwhile."""
    ffi, lib = ad
    buf = ffi.new("sp_ad_plan_buffer *")
    lib.sp_ad_plan_buffer_init(buf)
    rng = np.random.default_rng(9)
    (p1, u1), (p2, u2) = [(rng.normal(0, 3, (301, 3)), rng.normal(0, 1, (301, 3))) for _ in range(2)]
    fill_plan(ffi, lib, buf, 0.0, p1, u1)
    ref = ffi.new("float[300]")
    ts32 = float(np.float32(0.05))
    assert lib.sp_ad_plan_reference(buf, 0.9, 0.05, 50, ref) == 1
    fill_plan(ffi, lib, buf, 1.1, p2, u2)                       # committed at 0.9 + 0.02, starts at 1.1
    assert lib.sp_ad_plan_write_slot(buf) == ffi.NULL             # the first plan is still in force
    for t, (p, u, t0) in ((1.0, (p1, u1, 0.0)), (1.09, (p1, u1, 0.0)), (1.1, (p2, u2, 1.1)), (1.5, (p2, u2, 1.1))):
        assert lib.sp_ad_plan_reference(buf, t, 0.05, 50, ref) == 1
        expect = cl.Plan(t0, ts32, p, u).reference(t + ts32 * np.arange(1, 51))
        np.testing.assert_allclose(arr(ffi, ref, 300).reshape(50, 6), expect, rtol=1e-6, atol=1e-6)
    assert lib.sp_ad_plan_write_slot(buf) != ffi.NULL             # the newest has started: the old slot is free


def test_reference_ramp_after_engagement(ad):
    """The payload reference blends from the payload's position to the plan's over t_ramp (commands
    unchanged); at t_since >= t_ramp the plan's is untouched."""
    ffi, lib = ad
    rng = np.random.default_rng(21)
    base = rng.normal(0, 1, (50, 6)).astype(np.float32)
    start = np.array([0.3, -0.2, -2.1], np.float32)
    for t_since in (0.0, 0.2, 0.5, 0.7):
        ref = ffi.new("float[300]", [float(v) for v in base.ravel()])
        lib.sp_ad_reference_ramp(ref, 50, f3(ffi, start), 0.05, t_since, 0.5)
        a = np.clip((t_since + 0.05 * np.arange(1, 51)) / 0.5, 0, 1)[:, None]
        expect = base.copy()
        expect[:, :3] = start + a * (base[:, :3] - start)
        np.testing.assert_allclose(arr(ffi, ref, 300).reshape(50, 6), expect, atol=1e-6)   # float32 of |v| ~ 3


def test_heading_and_wrap(ad):
    """The heading of a PX4 attitude (independent: the body x axis's azimuth from scipy-free
    quat_R), any tilt below 90 deg; sp_ad_wrap_pi against numpy's angle wrapping."""
    ffi, lib = ad
    rng = np.random.default_rng(17)
    q, yaw = ffi.new("float[4]"), ffi.new("float *")
    worst = 0.0
    for _ in range(300):
        psi, th, ph = rng.uniform(-np.pi, np.pi), rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)
        lib.sp_ad_thrust_attitude(psi, psi, th, ph, q)
        assert lib.sp_ad_quat_heading(q, yaw) == 1
        R = quat_R(arr(ffi, q, 4))
        expect = np.arctan2(R[1, 0], R[0, 0])
        worst = max(worst, abs(np.angle(np.exp(1j * (yaw[0] - expect)))))
    assert worst < 1e-6, worst            # float32 of angles ~ 3: measured 2.8e-7, bound ~3.5x
    assert lib.sp_ad_quat_heading(ffi.new("float[4]", [0, 0, 0, 0]), yaw) == 0
    for a in rng.uniform(-20, 20, 200):
        w = lib.sp_ad_wrap_pi(a)
        assert -np.pi - 1e-6 <= w <= np.pi + 1e-6 and abs(np.angle(np.exp(1j * (w - a)))) < 5e-6   # float32 of |a| <= 20
