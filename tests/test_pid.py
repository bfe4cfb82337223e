"""Cascaded PID (MathWorks Minidrone structure): law vs an independent NumPy version,
thrust direction vs scipy's rotations, anti-windup clamping."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadblf import PlantSettings, SimSettings, simulate
from quadblf import _layout as L
from quadblf.control import OuterLoopSettings
from quadblf.control.pid import PID, PID_STATE_NAMES, PIDGains, pid_constrain, pid_eval
from quadblf.model.parameters import MAMBO
from quadblf.references import Circle, Helix, Lemniscate, PaperTrajectory, reference_kernel

MAX_TILT = 1.0  # rad, not the default: the tests must see the setting arrive
THRUST_FLOOR = 0.1


def controller_vector(gains: PIDGains) -> np.ndarray:
    outer = OuterLoopSettings(max_tilt=MAX_TILT, thrust_floor=THRUST_FLOOR)
    return PID(gains=gains, outer=outer).pack(MAMBO)


def random_gains(rng: np.random.Generator) -> PIDGains:
    return PIDGains(
        kp_xy=rng.uniform(1, 10),
        ki_xy=rng.uniform(0, 5),
        kd_xy=rng.uniform(1, 6),
        kp_z=rng.uniform(1, 10),
        ki_z=rng.uniform(0, 5),
        kd_z=rng.uniform(1, 6),
        kp_att=rng.uniform(100, 800),
        ki_att=rng.uniform(0, 3000),
        kd_att=rng.uniform(10, 60),
        kp_yaw=rng.uniform(10, 200),
        kd_yaw=rng.uniform(5, 30),
        i_xy_max=rng.uniform(0.1, 1),
        i_z_max=rng.uniform(0.1, 1),
        i_att_max=rng.uniform(0.01, 0.1),
    )


def random_case(rng):
    x = np.empty(12)
    x[[0, 2]] = rng.uniform(-0.4, 0.4, 2)
    x[4] = rng.uniform(-3, 3)
    x[[1, 3, 5]] = rng.uniform(-2, 2, 3)
    x[[6, 8, 10]] = rng.uniform(-1, 1, 3)
    x[[7, 9, 11]] = rng.uniform(-1, 1, 3)
    r = rng.uniform(-1, 1, L.NREF)
    return x, r


def evaluate(C, x, xc, r, t=0.0):
    u = np.full(4, np.nan)
    xcdot = np.full(len(PID_STATE_NAMES), np.nan)
    diag = np.zeros(L.ND)
    code, axis, value = pid_eval(C, t, x, xc, r, 0.0, u, True, u, xcdot, diag)
    assert (code, axis, value) == (L.CODE_OK, -1, 0.0)
    return u, xcdot, diag


def reference_law(gains: PIDGains, x, xc, r, max_tilt=MAX_TILT):
    """The module docstring's equations, written again with NumPy."""
    g = gains
    m, Ix, Iy, Iz, grav = MAMBO.m, MAMBO.Ix, MAMBO.Iy, MAMBO.Iz, MAMBO.g
    phi, dphi, th, dth, psi, dpsi = x[:6]
    pos = x[[8, 10, 6]]  # x, y, z
    vel = x[[9, 11, 7]]
    pd = r[[L.REF_X, L.REF_Y, L.REF_Z]]
    vd = r[[L.REF_X + 1, L.REF_Y + 1, L.REF_Z + 1]]
    ad = r[[L.REF_X + 2, L.REF_Y + 2, L.REF_Z + 2]]
    kp = np.array([g.kp_xy, g.kp_xy, g.kp_z])
    ki = np.array([g.ki_xy, g.ki_xy, g.ki_z])
    kd = np.array([g.kd_xy, g.kd_xy, g.kd_z])
    e = pd - pos
    a = ad + kp * e + ki * xc[:3] + kd * (vd - vel)
    # specific force in z-up components; the thrust axis must point along it
    f = np.array([a[0], a[1], max(grav - a[2], THRUST_FLOOR / m)])
    horizontal = np.hypot(f[0], f[1])
    if horizontal > f[2] * np.tan(max_tilt):
        f[:2] *= f[2] * np.tan(max_tilt) / horizontal
    n = f / np.linalg.norm(f)
    # in the yaw frame, Ry(theta) Rx(phi) e3 = (c(phi) s(theta), -s(phi), c(phi) c(theta))
    nb = np.array([[np.cos(psi), np.sin(psi), 0], [-np.sin(psi), np.cos(psi), 0], [0, 0, 1]]) @ n
    phi_c = np.arcsin(-nb[1])
    theta_c = np.arctan2(nb[0], nb[2])
    u1 = max(0.0, m * (grav - a[2]) / (np.cos(phi) * np.cos(th)))
    u2 = Ix * (g.kp_att * (phi_c - phi) + g.ki_att * xc[3] - g.kd_att * dphi)
    u3 = Iy * (g.kp_att * (theta_c - th) + g.ki_att * xc[4] - g.kd_att * dth)
    u4 = Iz * (
        g.kp_yaw * (r[L.REF_PSI] - psi) + g.kd_yaw * (r[L.REF_PSI + 1] - dpsi) + r[L.REF_PSI + 2]
    )
    errors = np.array([e[0], e[1], e[2], phi_c - phi, theta_c - th])
    return np.array([u1, u2, u3, u4]), errors, (phi_c, theta_c)


def test_declaration():
    g = PIDGains()
    assert len(g.names()) == 14
    assert g.nonnegative == {"ki_xy", "ki_z", "ki_att"}
    PIDGains(ki_xy=0.0, ki_z=0.0, ki_att=0.0)  # integral action may be off
    with pytest.raises(ValueError, match="kp_xy"):
        PIDGains(kp_xy=0.0)
    assert PID().state_names() == PID_STATE_NAMES == ("i_x", "i_y", "i_z", "i_phi", "i_theta")
    assert PID.presets["mambo"] == PID().gains


def test_law_matches_an_independent_numpy_version():
    rng = np.random.default_rng(7)
    limited = 0
    for _ in range(300):
        gains = random_gains(rng)
        C = controller_vector(gains)
        x, r = random_case(rng)
        limits = np.array([gains.i_xy_max, gains.i_xy_max, gains.i_z_max] + [gains.i_att_max] * 2)
        xc = rng.uniform(-0.9, 0.9, 5) * limits  # inside the limits: i' = e
        u, xcdot, diag = evaluate(C, x, xc, r)
        u_ref, errors, (phi_c, theta_c) = reference_law(gains, x, xc, r)
        np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(xcdot, errors, rtol=1e-9, atol=1e-12)
        assert diag[L.D_PHI_C] == pytest.approx(phi_c, abs=1e-12)
        assert diag[L.D_THETA_C] == pytest.approx(theta_c, abs=1e-12)
        assert diag[L.D_PHI_D] == diag[L.D_PHI_C] and diag[L.D_THETA_D] == diag[L.D_THETA_C]
        limited += diag[L.D_TILTLIM]
    assert 20 < limited < 280  # both branches of the tilt limit were exercised


def test_between_samples_only_the_integrators_move():
    rng = np.random.default_rng(3)
    gains = random_gains(rng)
    C = controller_vector(gains)
    x, r = random_case(rng)
    xc = np.zeros(5)
    u_held = np.array([0.6, 1e-4, -2e-4, 3e-5])
    u = u_held.copy()
    xcdot = np.full(5, np.nan)
    diag = np.zeros(L.ND)
    pid_eval(C, 0.0, x, xc, r, 0.0, u_held, False, u, xcdot, diag)
    np.testing.assert_array_equal(u, u_held)
    _, errors, _ = reference_law(gains, x, xc, r)
    np.testing.assert_allclose(xcdot, errors, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.5, 3.1])
def test_thrust_axis_points_along_the_commanded_acceleration(psi):
    """scipy's ZYX rotation of the commanded attitude at the measured yaw carries the body
    z axis onto the commanded specific force (a_x, a_y, g - a_z) (z-up components)."""
    rng = np.random.default_rng(11)
    gains = PIDGains(ki_xy=0.0, ki_z=0.0)
    C = controller_vector(gains)
    for _ in range(50):
        x, r = random_case(rng)
        x[4] = psi
        r[[L.REF_X + 2, L.REF_Y + 2, L.REF_Z + 2]] *= 2
        _u, _xcdot, diag = evaluate(C, x, np.zeros(5), r)
        e = r[[L.REF_X, L.REF_Y, L.REF_Z]] - x[[8, 10, 6]]
        ev = r[[L.REF_X + 1, L.REF_Y + 1, L.REF_Z + 1]] - x[[9, 11, 7]]
        kp = np.array([gains.kp_xy, gains.kp_xy, gains.kp_z])
        kd = np.array([gains.kd_xy, gains.kd_xy, gains.kd_z])
        a = r[[L.REF_X + 2, L.REF_Y + 2, L.REF_Z + 2]] + kp * e + kd * ev
        f = np.array([a[0], a[1], MAMBO.g - a[2]])
        axis = Rotation.from_euler("ZYX", [psi, diag[L.D_THETA_C], diag[L.D_PHI_C]]).apply(
            [0.0, 0.0, 1.0]
        )
        tilt = math.atan2(math.hypot(f[0], f[1]), f[2])
        if f[2] > THRUST_FLOOR / MAMBO.m and tilt < MAX_TILT:
            assert diag[L.D_TILTLIM] == 0.0
            np.testing.assert_allclose(axis, f / np.linalg.norm(f), atol=1e-12)
        elif f[2] > THRUST_FLOOR / MAMBO.m:
            # limited: tilt exactly max_tilt, horizontal direction kept
            assert diag[L.D_TILTLIM] == 1.0
            assert math.acos(axis[2]) == pytest.approx(MAX_TILT, abs=1e-12)
            assert math.atan2(axis[1], axis[0]) == pytest.approx(math.atan2(f[1], f[0]), abs=1e-9)


def test_no_derivative_kick_at_the_reference_jump():
    """The law uses the reference's rate, never a differentiated error: across the paper
    trajectory's jump the command changes by exactly the gains times the jump."""
    gains = PIDGains()
    C = controller_vector(gains)
    R = PaperTrajectory().pack()
    before, after = np.empty(L.NREF), np.empty(L.NREF)
    reference_kernel(R, 3.0 - 1e-9, before)
    reference_kernel(R, 3.0, after)
    x = np.zeros(12)
    x[6] = 1.0
    _u0, _, d0 = evaluate(C, x, np.zeros(5), before)
    _u1, _, d1 = evaluate(C, x, np.zeros(5), after)
    jump_ax = gains.kp_xy * after[L.REF_X] + gains.kd_xy * after[L.REF_X + 1]
    # from hover, the x acceleration jump a_x tilts by atan(a_x/g) (pitch at psi = 0)
    assert d1[L.D_THETA_C] - d0[L.D_THETA_C] == pytest.approx(
        math.atan2(jump_ax + after[L.REF_X + 2], MAMBO.g), rel=1e-9
    )


def rk4_integrators(C, x, r, xc, dt, steps):
    """Integrate the integrators alone (plant held) with RK4 and the clamp, as the
    simulator does; returns the trajectory after each step and before each clamp."""
    u = np.zeros(4)
    diag = np.zeros(L.ND)
    k = [np.zeros(5) for _ in range(4)]

    def f(xc_stage, out):
        pid_eval(C, 0.0, x, xc_stage, r, 0.0, u, False, u, out, diag)

    after, before, moved = [], [], []
    for _ in range(steps):
        f(xc, k[0])
        f(xc + 0.5 * dt * k[0], k[1])
        f(xc + 0.5 * dt * k[1], k[2])
        f(xc + dt * k[2], k[3])
        xc = xc + dt / 6 * (k[0] + 2 * k[1] + 2 * k[2] + k[3])
        before.append(xc.copy())
        moved.append(pid_constrain(C, xc))
        after.append(xc.copy())
    return np.array(after), np.array(before), np.array(moved)


def test_a_held_error_drives_each_integrator_to_its_limit_and_not_beyond():
    gains = PIDGains()
    C = controller_vector(gains)
    x = np.zeros(12)
    x[0] = -0.05  # roll below the command: e_phi > 0
    x[2] = 0.6  # pitch above it: e_theta < 0
    r = np.zeros(L.NREF)
    r[L.REF_X] = 0.3  # held position errors of +0.3, -0.2, +0.3 m
    r[L.REF_Y] = -0.2
    r[L.REF_Z] = 0.3
    dt = 1e-3
    after, before, _moved = rk4_integrators(C, x, r, np.zeros(5), dt, 3000)
    limits = np.array([gains.i_xy_max, gains.i_xy_max, gains.i_z_max] + [gains.i_att_max] * 2)
    signs = np.sign(after[-1])
    np.testing.assert_array_equal(signs, [1, -1, 1, 1, -1])
    np.testing.assert_array_equal(np.abs(after[-1]), limits)  # on the limit exactly
    assert np.all(np.abs(after) <= limits)  # never beyond after a step
    # and the integration stops there: before the clamp at most one step's worth beyond
    assert np.all(np.abs(before) <= limits + 0.35 * dt)
    # the error reversed: the integrator leaves its limit at once
    r[L.REF_X] = -0.3
    back, _, _ = rk4_integrators(C, x, r, after[-1].copy(), dt, 10)
    assert back[-1, 0] == pytest.approx(gains.i_xy_max - 0.3 * 10 * dt, rel=1e-9)


def test_constrain_puts_states_back_and_counts_them():
    gains = PIDGains()
    C = controller_vector(gains)
    xc = np.array([1.0, -1.0, 0.1, 0.0, -0.5])
    n = pid_constrain(C, xc)
    assert n == 3
    np.testing.assert_array_equal(xc, [gains.i_xy_max, -gains.i_xy_max, 0.1, 0.0, -gains.i_att_max])
    assert pid_constrain(C, xc) == 0


# --- closed loop on the Mambo with its rotor limits -------------------------------------

REFERENCES = [PaperTrajectory(), Circle(), Helix(), Lemniscate()]


def position_error(res):
    return np.sqrt(sum(res.tracking_error(a) ** 2 for a in "xyz"))


@pytest.mark.slow
@pytest.mark.parametrize("reference", REFERENCES, ids=lambda r: r.name)
def test_tracks_each_reference_within_5_cm_after_10_s_with_rotor_limits(reference):
    # from the origin: the clamp must act on the big initial errors (below)
    res = simulate(PID(), reference, plant=PlantSettings(rotor_saturation=True), x0="origin")
    assert res.status.value == "completed" and res.t[-1] == pytest.approx(30.0)
    assert position_error(res)[res.t > 10].max() < 0.05
    # the integrators stay within their limits; the clamp acted on the big initial errors
    g = PID().gains
    limits = [g.i_xy_max, g.i_xy_max, g.i_z_max, g.i_att_max, g.i_att_max]
    assert np.all(np.abs(res.controller_states) <= limits)
    assert res.projection_clips > 0


@pytest.mark.slow
@pytest.mark.parametrize("reference", [PaperTrajectory(), Lemniscate()], ids=lambda r: r.name)
def test_rigid_body_at_200_hz(reference):
    res = simulate(
        PID(),
        reference,
        plant=PlantSettings(rotor_saturation=True, model="rigid_body"),
        settings=SimSettings(controller_rate=200),
    )
    assert res.status.value == "completed"
    assert position_error(res)[res.t > 10].max() < 0.05


@pytest.mark.slow
def test_tracks_at_any_heading():
    """The roll/pitch commands are built at the measured yaw: a circle flown at psi_d = 2 rad
    (the vehicle starts at psi = 0) is tracked as well."""
    res = simulate(PID(), Circle(yaw=2.0), plant=PlantSettings(rotor_saturation=True), x0="origin")
    assert res.status.value == "completed"
    assert position_error(res)[res.t > 10].max() < 0.05
