"""Hover LQR: linearisation vs finite differences of eq. (4), K vs scipy's Riccati solver,
closed loop Hurwitz, law vs an independent NumPy version, yaw invariance, feed-forward."""

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from quadblf import PlantSettings, SimSettings, simulate
from quadblf import _layout as L
from quadblf.control.lqr import LQR, LQRGains, hover_linearization, lqr_eval, lqr_gain
from quadblf.model.dynamics import paper_dynamics
from quadblf.model.parameters import MAMBO
from quadblf.references import Circle, Helix, Lemniscate, PaperTrajectory, reference_kernel


def controller_vector(gains: LQRGains, vehicle=MAMBO) -> np.ndarray:
    return LQR(gains=gains).pack(vehicle)


def random_gains(rng) -> LQRGains:
    """Each weight of the preset times a factor in [0.1, 10]."""
    preset = LQRGains().to_dict()
    return LQRGains(**{k: v * 10 ** rng.uniform(-1, 1) for k, v in preset.items()})


def test_declaration():
    assert LQRGains.names() == (
        "q_xy", "q_vxy", "q_z", "q_vz", "q_att", "q_rate", "q_yaw", "q_ryaw", "r_thrust",
        "r_torque",
    )  # fmt: skip
    assert LQR().state_names() == ()
    assert LQR.presets["mambo"] == LQR().gains
    with pytest.raises(ValueError, match="r_torque"):
        LQRGains(r_torque=0.0)
    # K is packed row-major after the shared part, designed on the nominal model
    heavy = MAMBO.with_errors(m=0.3)
    C = LQR(nominal=heavy).pack(MAMBO)
    np.testing.assert_array_equal(
        C[L.C_EXTRA : L.C_EXTRA + 48], lqr_gain(LQRGains(), heavy).ravel()
    )


def test_linearization_matches_central_differences_of_eq4():
    """A, B against central differences of the nonlinear paper model at hover (psi = 0)."""
    v = MAMBO
    x0 = np.zeros(12)
    u0 = np.array([v.m * v.g, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(paper_dynamics(x0, u0, 0.0, v), 0.0, atol=1e-15)  # equilibrium
    A, B = hover_linearization(v)
    h = 1e-6
    A_fd = np.empty((12, 12))
    for j in range(12):
        dx = np.zeros(12)
        dx[j] = h
        A_fd[:, j] = (paper_dynamics(x0 + dx, u0, 0.0, v) - paper_dynamics(x0 - dx, u0, 0.0, v)) / (
            2 * h
        )
    B_fd = np.empty((12, 4))
    for k in range(4):
        # scale the step to the input's size (torques are ~1e-5 N m)
        hk = h * (v.m * v.g if k == 0 else 1e-4)
        du = np.zeros(4)
        du[k] = hk
        B_fd[:, k] = (paper_dynamics(x0, u0 + du, 0.0, v) - paper_dynamics(x0, u0 - du, 0.0, v)) / (
            2 * hk
        )
    np.testing.assert_allclose(A, A_fd, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, rtol=1e-7, atol=1e-9)
    # the rotor imbalance has no first-order effect at hover
    d_wr = (paper_dynamics(x0, u0, 1.0, v) - paper_dynamics(x0, u0, -1.0, v)) / 2
    np.testing.assert_allclose(d_wr, 0.0, atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_gain_matches_scipy_riccati_and_closes_a_hurwitz_loop(seed):
    rng = np.random.default_rng(seed)
    gains = LQRGains() if seed == 0 else random_gains(rng)
    v = MAMBO
    A, B = hover_linearization(v)
    # Q and R as documented, written again
    Q = np.diag(
        [gains.q_att, gains.q_rate, gains.q_att, gains.q_rate, gains.q_yaw, gains.q_ryaw]
        + [gains.q_z, gains.q_vz, gains.q_xy, gains.q_vxy, gains.q_xy, gains.q_vxy]
    )
    R = np.diag(
        [gains.r_thrust / v.m**2, gains.r_torque / v.Ix**2]
        + [gains.r_torque / v.Iy**2, gains.r_torque / v.Iz**2]
    )
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    K_ref = np.linalg.solve(R, B.T @ P)
    K = lqr_gain(gains, v)
    np.testing.assert_allclose(K, K_ref, rtol=1e-6, atol=1e-12 * np.abs(K_ref).max())
    assert np.linalg.eigvals(A - B @ K).real.max() < 0


def rotz(psi):
    return Rotation.from_euler("z", psi)


def reference_law(gains, x, r, vehicle=MAMBO):
    """The module docstring's law, written again with scipy's rotations."""
    v = vehicle
    K = lqr_gain(gains, v)
    psi = x[4]
    to_yaw = rotz(psi).inv()  # world -> yaw frame
    e_pos = to_yaw.apply([x[8] - r[L.REF_X], x[10] - r[L.REF_Y], 0.0])
    e_vel = to_yaw.apply([x[9] - r[L.REF_X + 1], x[11] - r[L.REF_Y + 1], 0.0])

    def yaw_frame(k):
        return to_yaw.apply([r[L.REF_X + k], r[L.REF_Y + k], 0.0])

    a, j, s = yaw_frame(2), yaw_frame(3), yaw_frame(4)
    att_ref = np.array([-a[1], -j[1], a[0], j[0]]) / v.g  # phi, phi', theta, theta'
    delta = np.array(
        [
            x[0] - att_ref[0],
            x[1] - att_ref[1],
            x[2] - att_ref[2],
            x[3] - att_ref[3],
            x[4] - r[L.REF_PSI],
            x[5] - r[L.REF_PSI + 1],
            x[6] - r[L.REF_Z],
            x[7] - r[L.REF_Z + 1],
            e_pos[0],
            e_vel[0],
            e_pos[1],
            e_vel[1],
        ]
    )
    fb = -K @ delta
    u1 = max(0.0, (v.m * (v.g - r[L.REF_Z + 2]) + fb[0]) / (np.cos(x[0]) * np.cos(x[2])))
    u_ff = np.array([0.0, -v.Ix * s[1] / v.g, v.Iy * s[0] / v.g, v.Iz * r[L.REF_PSI + 2]])
    return np.array([u1, *(u_ff[1:] + fb[1:])]), att_ref


def evaluate(C, x, r):
    u = np.full(4, np.nan)
    diag = np.zeros(L.ND)
    out = lqr_eval(C, 0.0, x, np.zeros(1), r, 0.0, u, True, u, np.zeros(1), diag)
    assert out == (L.CODE_OK, -1, 0.0)
    return u, diag


def random_case(rng):
    x = np.empty(12)
    x[[0, 2]] = rng.uniform(-0.3, 0.3, 2)
    x[4] = rng.uniform(-3, 3)
    x[[1, 3, 5]] = rng.uniform(-1, 1, 3)
    x[[6, 8, 10]] = rng.uniform(-1, 1, 3)
    x[[7, 9, 11]] = rng.uniform(-1, 1, 3)
    return x, rng.uniform(-1, 1, L.NREF)


def test_law_matches_an_independent_numpy_version():
    rng = np.random.default_rng(5)
    for i in range(200):
        gains = LQRGains() if i % 2 else random_gains(rng)
        C = controller_vector(gains)
        x, r = random_case(rng)
        u, diag = evaluate(C, x, r)
        u_ref, att_ref = reference_law(gains, x, r)
        np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(
            diag[[L.D_PHI_D, L.D_DPHI_D, L.D_THETA_D, L.D_DTHETA_D]], att_ref, rtol=1e-12
        )


def test_law_is_invariant_under_a_rotation_about_the_vertical():
    """Rotate the whole situation (positions, velocities, reference) about z by psi0 and
    add psi0 to the yaw and its reference: the command is the same."""
    rng = np.random.default_rng(9)
    C = controller_vector(LQRGains())
    for _ in range(50):
        x, r = random_case(rng)
        psi0 = rng.uniform(-np.pi, np.pi)
        rot = rotz(psi0)
        x2, r2 = x.copy(), r.copy()
        x2[[8, 10, 6]] = rot.apply(x[[8, 10, 6]])
        x2[[9, 11, 7]] = rot.apply(x[[9, 11, 7]])
        x2[4] += psi0
        r2[L.REF_PSI] += psi0
        for k in range(5):
            idx = [L.REF_X + k, L.REF_Y + k, L.REF_Z + k]
            r2[idx] = rot.apply(r[idx])
        u, _ = evaluate(C, x, r)
        u2, _ = evaluate(C, x2, r2)
        np.testing.assert_allclose(u2, u, rtol=1e-9, atol=1e-14)


def test_feed_forward_makes_the_reference_a_trajectory_of_the_linear_model():
    """On the reference (delta = 0) the command is u_hover + u_ff, and the linear model
    driven by it moves exactly as the reference's state does (finite differences in t)."""

    v = MAMBO
    C = controller_vector(LQRGains())
    A, B = hover_linearization(v)
    R = Lemniscate(a=0.7, omega=0.6).pack()

    def ref_state(t):
        r = np.empty(L.NREF)
        reference_kernel(R, t, r)
        xr = np.zeros(12)
        xr[[8, 9, 10, 11, 6, 7]] = r[
            [L.REF_X, L.REF_X + 1, L.REF_Y, L.REF_Y + 1] + [L.REF_Z, L.REF_Z + 1]
        ]
        xr[[0, 1, 2, 3]] = [-r[L.REF_Y + 2] / v.g, -r[L.REF_Y + 3] / v.g] + [
            r[L.REF_X + 2] / v.g,
            r[L.REF_X + 3] / v.g,
        ]
        return xr, r

    for t in (0.3, 2.0, 7.7):
        xr, r = ref_state(t)
        u, _ = evaluate(C, xr, r)
        du = u - [v.m * v.g / (np.cos(xr[0]) * np.cos(xr[2])), 0.0, 0.0, 0.0]
        h = 1e-4
        dxr = (ref_state(t + h)[0] - ref_state(t - h)[0]) / (2 * h)
        # the thrust's tilt compensation is second order: compare with the linear du1 = 0
        du[0] = 0.0
        np.testing.assert_allclose(A @ xr + B @ du, dxr, atol=1e-7)


# --- closed loop on the Mambo with its rotor limits -------------------------------------

REFERENCES = [PaperTrajectory(), Circle(), Helix(), Lemniscate()]


def position_error(res):
    return np.sqrt(sum(res.tracking_error(a) ** 2 for a in "xyz"))


@pytest.mark.slow
@pytest.mark.parametrize("reference", REFERENCES, ids=lambda r: r.name)
def test_tracks_each_reference_within_5_cm_after_10_s_with_rotor_limits(reference):
    res = simulate(LQR(), reference, plant=PlantSettings(rotor_saturation=True))
    assert res.status.value == "completed" and res.t[-1] == pytest.approx(30.0)
    assert position_error(res)[res.t > 10].max() < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("reference", [PaperTrajectory(), Lemniscate()], ids=lambda r: r.name)
def test_rigid_body_at_200_hz(reference):
    res = simulate(
        LQR(),
        reference,
        plant=PlantSettings(rotor_saturation=True, model="rigid_body"),
        settings=SimSettings(controller_rate=200),
    )
    assert res.status.value == "completed"
    assert position_error(res)[res.t > 10].max() < 0.05


@pytest.mark.slow
def test_tracks_at_a_yaw_the_design_did_not_assume():
    """Designed about psi = 0; with the errors in the yaw frame it tracks at any heading."""
    ref = Circle(yaw=2.0)
    res = simulate(LQR(), ref, plant=PlantSettings(rotor_saturation=True))
    assert res.status.value == "completed"
    assert position_error(res)[res.t > 10].max() < 0.05
