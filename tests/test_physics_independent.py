"""Independent checks of the physics (issue 18, item 1).

Every test here computes its expectation from something other than the package:
scipy's rotation class, a finite difference of the rotation matrix, the command
filter's and the laws' own equations written again in the test, Lyapunov
functions recomputed from the recorded errors, and the rotors' angular momentum
built from the spin directions that eq. (3) implies. The mutants each test is
meant to kill are listed in ``tests/mutations/mutations.toml``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadblf import MAMBO, Backstepping, PaperTrajectory, PlantSettings, SimSettings, simulate
from quadblf.control import BLF
from quadblf.model.dynamics import mix, rotation_matrix, state_derivative

RNG_SEED = 20261216


def _tilted_states(n: int, rng: np.random.Generator) -> np.ndarray:
    """Random paper-order states with roll/pitch up to +-70 deg, any yaw."""
    x = rng.normal(size=(n, 12))
    x[:, 0] = rng.uniform(-1.2, 1.2, n)
    x[:, 2] = rng.uniform(-1.2, 1.2, n)
    x[:, 4] = rng.uniform(-math.pi, math.pi, n)
    x[:, [1, 3, 5]] = rng.uniform(-3.0, 3.0, (n, 3))
    return x


def _scipy_R(phi: float, theta: float, psi: float) -> np.ndarray:
    # intrinsic Z-Y-X: R = Rz(psi) Ry(theta) Rx(phi)
    return Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()


def _skew_inv(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2.0


# ---------------------------------------------------------------------------
# frames
# ---------------------------------------------------------------------------


def test_rotation_matrix_is_scipy_zyx_and_orthonormal() -> None:
    rng = np.random.default_rng(RNG_SEED)
    for phi, theta, psi in rng.uniform(-math.pi, math.pi, (200, 3)):
        R = rotation_matrix(phi, theta, psi)
        np.testing.assert_allclose(R, _scipy_R(phi, theta, psi), atol=1e-14)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize("model", ["paper", "rigid_body"])
def test_translation_rows_are_thrust_along_scipy_body_z(model: str) -> None:
    """x'' = R13 U1/m, y'' = R23 U1/m and (z down) z'' = g - R33 U1/m with R from scipy."""
    rng = np.random.default_rng(RNG_SEED + 1)
    settings = PlantSettings(model=model)
    for x in _tilted_states(100, rng):
        u = np.array([rng.uniform(0.1, 1.3), 0.0, 0.0, 0.0])
        dx = state_derivative(x, u, 0.0, MAMBO, settings)
        R = _scipy_R(x[0], x[2], x[4])
        a_up = R[:, 2] * u[0] / MAMBO.m - np.array([0.0, 0.0, MAMBO.g])
        np.testing.assert_allclose(dx[[9, 11]], a_up[:2], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dx[7], -a_up[2], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(dx[[6, 8, 10]], x[[7, 9, 11]])


def test_rigid_body_kinematic_rows_against_finite_difference_of_R() -> None:
    """R^T R' = [w]x for body rates w = (p, q, r) at random tilted attitudes.

    The Euler-angle rates the rigid-body plant returns, fed into a central
    difference of scipy's R, must reproduce the body rates held in the state.
    Kills ``theta' = c(phi) q + s(phi) r`` (the audit's surviving mutant).
    """
    rng = np.random.default_rng(RNG_SEED + 2)
    rb = PlantSettings(model="rigid_body")
    h = 1e-6
    for x in _tilted_states(300, rng):
        dx = state_derivative(x, np.zeros(4), 0.0, MAMBO, rb)
        ang = x[[0, 2, 4]]
        rates = dx[[0, 2, 4]]
        Rp = _scipy_R(*(ang + h * rates))
        Rm = _scipy_R(*(ang - h * rates))
        Rdot = (Rp - Rm) / (2.0 * h)
        w = _skew_inv(_scipy_R(*ang).T @ Rdot)
        np.testing.assert_allclose(w, x[[1, 3, 5]], rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------------------
# gyroscopic term from the rotors' spin directions
# ---------------------------------------------------------------------------


def _spin_directions() -> np.ndarray:
    """Spin sign of each rotor about body +z, derived from eq. (3)'s U4 row.

    A rotor spinning with s_i w_i about body +z feels aerodynamic drag torque
    -s_i d w_i^2 z; the motor balances it, so the body receives the reaction
    -s_i d w_i^2 about z. Eq. (3) writes U4 = d(-w1^2 + w2^2 - w3^2 + w4^2) as
    the yaw torque on the body, hence s_i = -(U4 coefficient of rotor i)/d.
    """
    s = np.empty(4)
    for i in range(4):
        w2 = np.zeros(4)
        w2[i] = 1.0
        s[i] = -mix(w2)[3] / MAMBO.d
    return s


def test_spin_directions_from_eq3_alternate_on_the_diagonals() -> None:
    s = _spin_directions()
    np.testing.assert_allclose(s, [1.0, -1.0, 1.0, -1.0], atol=1e-12)


def test_gyroscopic_term_is_the_papers_and_opposite_to_the_physical_one() -> None:
    """The rigid-body plant's rotor term against -w x h with h built from the spins.

    Physically, the rotors carry h = J_r sum_i s_i w_i z (body frame); the
    body's Euler equation gains -w x h. With the spins of eq. (3) this is
    h = -J_r w_r z (w_r = w4 + w2 - w1 - w3). The package follows the paper's
    eq. (2) (``-J_r theta' w_r`` in phi'', ``+J_r phi' w_r`` in theta''), which is
    the *opposite* sign: docs/design.md, "Gyroscopic term". This test pins both
    facts; a sign flip of the term in either plant fails it.
    """
    rng = np.random.default_rng(RNG_SEED + 3)
    s = _spin_directions()
    J = np.diag([MAMBO.Ix, MAMBO.Iy, MAMBO.Iz])
    for model in ("rigid_body", "paper"):
        settings = PlantSettings(model=model)
        for x in _tilted_states(50, rng):
            w = rng.uniform(400.0, 2600.0, 4) * rng.choice([-1.0, 1.0], 4)
            wr = w[3] + w[1] - w[0] - w[2]
            h = MAMBO.Jr * np.sum(s * w) * np.array([0.0, 0.0, 1.0])
            physical = np.linalg.solve(J, -np.cross(x[[1, 3, 5]], h))
            u = np.zeros(4)
            with_r = state_derivative(x, u, wr, MAMBO, settings)
            without = state_derivative(x, u, 0.0, MAMBO, settings)
            term = (with_r - without)[[1, 3, 5]]
            np.testing.assert_allclose(term, -physical, rtol=1e-9, atol=1e-12)
            assert np.abs(physical).max() > 0.0


# ---------------------------------------------------------------------------
# closed loop: filter, laws and Lyapunov functions recomputed from the record
# ---------------------------------------------------------------------------

SHORT = SimSettings(duration=4.0)  # through the t = 3 s jump of eqs. (48)-(49)


@pytest.fixture(scope="module")
def bs_run():
    return simulate(Backstepping(), PaperTrajectory(), settings=SHORT)


@pytest.fixture(scope="module")
def blf_run():
    return simulate(BLF(gains="paper"), PaperTrajectory(), settings=SHORT)


def test_command_filter_recomputed_from_its_equations(bs_run) -> None:
    """phi_f'' = wn^2 (phi_c - phi_f) - 2 zeta wn phi_f', integrated in the test.

    The filter is linear with the command held over each step, so its exact
    discrete-time transition (matrix exponential) from the recorded held
    commands must reproduce the recorded phi_d, phi_d' to RK4 accuracy, and
    phi_d'' must equal the right-hand side at each sample.
    """
    from scipy.linalg import expm

    res = bs_run
    d = res.diagnostics
    wn, zeta = 20.0, 1.0
    dt = float(res.t[1] - res.t[0])
    A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
    Bv = np.array([0.0, wn * wn])
    M = expm(np.block([[A, Bv[:, None]], [np.zeros((1, 3))]]) * dt)
    for c, f, df, ddf in (
        ("phi_c", "phi_d", "phi_d_dot", "phi_d_ddot"),
        ("theta_c", "theta_d", "theta_d_dot", "theta_d_ddot"),
    ):
        np.testing.assert_allclose(
            d[ddf], wn * wn * (d[c] - d[f]) - 2.0 * zeta * wn * d[df], rtol=1e-12, atol=1e-12
        )
        s = np.array([d[f][0], d[df][0]])
        assert s[1] == 0.0 and s[0] == d[c][0]  # starts at the first command at rest
        sim = np.empty((len(res.t), 2))
        sim[0] = s
        for j in range(len(res.t) - 1):
            s = M[:2, :2] @ s + M[:2, 2] * d[c][j]
            sim[j + 1] = s
        scale = np.abs(d[df]).max()
        assert scale > 1e-3  # the jump moves the filter
        np.testing.assert_allclose(sim[:, 0], d[f], atol=1e-9 * max(1.0, scale))
        np.testing.assert_allclose(sim[:, 1], d[df], atol=1e-8 * scale)


def _residual(V: np.ndarray, W: np.ndarray, dt: float) -> np.ndarray:
    """Per-step ``V(t+dt) - V(t) - int(-W)`` with the integral by the trapezoid rule."""
    return np.diff(V) + 0.5 * (W[1:] + W[:-1]) * dt


def _check_vdot(fine: tuple, coarse: tuple, *, order: int, moves: bool) -> None:
    """V' = -W along a run, up to the zero-order hold, judged by its order in dt.

    With the input held over a step the law's cancellation is exact only at the
    sample: the per-step residual is O(dt^2) |e2|, so the run's summed residual
    is O(dt) and halves with dt (``order=1``); where the errors themselves are
    driven only by the hold (e2 = O(dt), backstepping's attitude) it falls 4x
    (``order=2``). The trapezoid rule's error is O(dt^2). A wrong law term
    leaves an O(1) residual that does not shrink. With ``moves`` the run must
    also move V by far more than the residual.
    """
    (Vf, Wf, dtf), (Vc, Wc, dtc) = fine, coarse
    assert dtc == pytest.approx(2.0 * dtf)
    rf = np.abs(_residual(Vf, Wf, dtf)).sum()
    rc = np.abs(_residual(Vc, Wc, dtc)).sum()
    need = {1: 1.7, 2: 3.0}[order]
    assert rc > 0.0 and rc / rf > need, (rc, rf)
    if moves:
        decrease = (0.5 * (Wc[1:] + Wc[:-1]) * dtc).sum()
        assert decrease > 10.0 * rc, (decrease, rc)


def _runs(controller, dt: float):
    return simulate(controller, PaperTrajectory(), settings=SimSettings(duration=4.0, dt=dt))


@pytest.fixture(scope="module")
def bs_fine():
    return _runs(Backstepping(), 0.5e-3)


@pytest.fixture(scope="module")
def blf_fine():
    return _runs(BLF(gains="paper"), 0.5e-3)


def _attitude_channels(res):
    """(y_d, y_d', x1, x2, index of the first gain) per attitude channel."""
    d = res.diagnostics
    x = res.x
    return [
        (d["phi_d"], d["phi_d_dot"], x[:, 0], x[:, 1], 0),
        (d["theta_d"], d["theta_d_dot"], x[:, 2], x[:, 3], 2),
        (res.ref("psi_d"), res.ref("psi_d_dot"), x[:, 4], x[:, 5], 4),
    ]


def _bs_attitude_v(res):
    k = (55.0, 45.0, 52.0, 47.0, 2.0, 1.9)
    V = np.zeros(len(res.t))
    W = np.zeros(len(res.t))
    for yd, dyd, x1, x2, i in _attitude_channels(res):
        e1 = yd - x1
        e2 = dyd + k[i] * e1 - x2
        V += 0.5 * (e1**2 + e2**2)
        W += k[i] * e1**2 + k[i + 1] * e2**2
    return V, W, float(res.t[1] - res.t[0])


def _bs_z_v(res):
    k7, k8 = 2.7, 1.4
    e7 = res.ref("z_d") - res.state("z")
    e8 = res.ref("z_d_dot") + k7 * e7 - res.state("z_dot")
    return 0.5 * (e7**2 + e8**2), k7 * e7**2 + k8 * e8**2, float(res.t[1] - res.t[0])


def test_backstepping_vdot_along_a_run_is_minus_sum_k_e2(bs_run, bs_fine) -> None:
    """V of the attitude subsystem, recomputed from recorded errors, decreases as
    -k1 e1^2 - k2 e2^2 per channel up to the zero-order hold of the input."""
    V, _, _ = _bs_attitude_v(bs_run)
    np.testing.assert_allclose(V, bs_run.diagnostics["V_att"], rtol=1e-9, atol=1e-15)
    _check_vdot(_bs_attitude_v(bs_fine), _bs_attitude_v(bs_run), order=2, moves=False)


def test_backstepping_z_channel_vdot(bs_run, bs_fine) -> None:
    """z'' = g - c(phi)c(theta) U1/m is realised exactly by U1 of section 4.2, so
    V_z = (e7^2 + e8^2)/2 decays as -k7 e7^2 - k8 e8^2 up to the held input."""
    _check_vdot(_bs_z_v(bs_fine), _bs_z_v(bs_run), order=1, moves=True)


def test_backstepping_attitude_law_recomputed_from_the_record(bs_run) -> None:
    """U2, U3, U4 of eq. (16) / section 4.2 written again here, from the recorded
    state, filter outputs (phi_d'' from the filter equation), reference and the
    rotor imbalance the law saw (the speeds applied before the sample)."""
    res = bs_run
    d = res.diagnostics
    x = res.x
    k = (55.0, 45.0, 52.0, 47.0, 2.0, 1.9)
    ix, iy, iz, jr = MAMBO.Ix, MAMBO.Iy, MAMBO.Iz, MAMBO.Jr
    w = res.rotor_speeds
    wr = np.zeros(len(res.t))
    wr[1:] = w[:-1, 3] + w[:-1, 1] - w[:-1, 0] - w[:-1, 2]
    wn = 20.0
    ddphi = wn * wn * (d["phi_c"] - d["phi_d"]) - 2.0 * wn * d["phi_d_dot"]
    ddth = wn * wn * (d["theta_c"] - d["theta_d"]) - 2.0 * wn * d["theta_d_dot"]

    def law(yd, dyd, ddyd, x1, x2, k1, k2):
        e1 = yd - x1
        e2 = dyd + k1 * e1 - x2
        return ddyd + k1 * (e2 - k1 * e1) + e1 + k2 * e2

    phi, dphi, th, dth, dpsi = x[:, 0], x[:, 1], x[:, 2], x[:, 3], x[:, 5]
    u2 = ix * law(d["phi_d"], d["phi_d_dot"], ddphi, phi, dphi, *k[0:2]) - (
        (iy - iz) * dth * dpsi - jr * dth * wr
    )
    u3 = iy * law(d["theta_d"], d["theta_d_dot"], ddth, th, dth, *k[2:4]) - (
        (iz - ix) * dphi * dpsi + jr * dphi * wr
    )
    psi_d, dpsi_d, ddpsi_d = res.ref("psi_d"), res.ref("psi_d_dot"), res.ref("psi_d_ddot")
    u4 = iz * law(psi_d, dpsi_d, ddpsi_d, x[:, 4], dpsi, *k[4:6]) - (ix - iy) * dth * dphi
    for got, want in ((res.u[:, 1], u2), (res.u[:, 2], u3), (res.u[:, 3], u4)):
        scale = np.abs(want).max()
        assert scale > 0.0
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * scale)


def _blf_v2(res, *, with_position: bool):
    """V2 of eqs. (35)-(42) from the recorded errors (symmetric barriers, paper gains)."""
    eps = (math.pi / 10, math.pi / 10, math.pi, 3.0, 5.0, 5.0)
    k = (0.1, 10.0, 0.1, 10.0, 0.1, 10.0, 1.0, 10.0, 1.0, 10.0, 1.0, 10.0)
    d = res.diagnostics
    x = res.x
    chans = [
        (x[:, 0], x[:, 1], d["phi_d"], d["phi_d_dot"]),
        (x[:, 2], x[:, 3], d["theta_d"], d["theta_d_dot"]),
        (x[:, 4], x[:, 5], res.ref("psi_d"), res.ref("psi_d_dot")),
        (res.state("z"), res.state("z_dot"), res.ref("z_d"), res.ref("z_d_dot")),
    ]
    if with_position:
        chans += [
            (res.state("x"), res.state("x_dot"), res.ref("x_d"), res.ref("x_d_dot")),
            (res.state("y"), res.state("y_dot"), res.ref("y_d"), res.ref("y_d_dot")),
        ]
    V = np.zeros(len(res.t))
    W = np.zeros(len(res.t))
    for i, (x1, x2, yd, dyd) in enumerate(chans):
        e1 = x1 - yd
        kb2 = eps[i] ** 2
        assert np.all(e1**2 < kb2)
        alpha = -k[2 * i] * (kb2 - e1**2) * e1 + dyd
        e2 = x2 - alpha
        V += 0.5 * np.log(kb2 / (kb2 - e1**2)) + 0.5 * e2**2
        W += k[2 * i] * e1**2 + k[2 * i + 1] * e2**2
    return V, W, float(res.t[1] - res.t[0])


def test_blf_v2_recomputed_from_recorded_errors(blf_run) -> None:
    res = blf_run
    assert res.success
    V, _, _ = _blf_v2(res, with_position=True)
    np.testing.assert_allclose(V, res.diagnostics["V2"], rtol=1e-9, atol=1e-15)


def test_blf_attitude_and_z_v2_non_increasing(blf_run, blf_fine) -> None:
    """Section 6: with exact desired-angle derivatives (the filter) and U1 realised
    exactly, V2 of the attitude and z channels obeys V2' = -sum k e^2 <= 0,
    up to the held input: its summed increases vanish with dt.
    (The x/y channels are not covered: they rely on phi = phi_d.)"""
    fine = _blf_v2(blf_fine, with_position=False)
    coarse = _blf_v2(blf_run, with_position=False)
    _check_vdot(fine, coarse, order=1, moves=True)
    rise_f = np.clip(np.diff(fine[0]), 0.0, None).sum()
    rise_c = np.clip(np.diff(coarse[0]), 0.0, None).sum()
    assert rise_c / max(rise_f, 1e-300) > 1.7, (rise_c, rise_f)


def test_commanded_attitude_points_the_thrust_at_the_position_laws_acceleration(bs_run) -> None:
    """Eq. (45) and the x/y laws together, from the record: with the commanded roll
    and pitch, the desired yaw and U1, scipy's body z axis gives the horizontal
    acceleration R[:2, 2] U1/m, which must be the NOTES.md x/y law's
    v = x_d'' + k9 (e10 - k9 e9) + e9 + k10 e10 written here (no limiter active)."""
    res = bs_run
    d = res.diagnostics
    assert not np.any(d["thrust_guard"]) and not np.any(d["tilt_limited"])
    k9, k10, k11, k12 = 2.8, 1.3, 2.5, 2.5

    def v(axis, k1, k2):
        e1 = res.ref(f"{axis}_d") - res.state(axis)
        e2 = res.ref(f"{axis}_d_dot") + k1 * e1 - res.state(f"{axis}_dot")
        return res.ref(f"{axis}_d_ddot") + k1 * (e2 - k1 * e1) + e1 + k2 * e2

    R = Rotation.from_euler(
        "ZYX", np.column_stack([res.ref("psi_d"), d["theta_c"], d["phi_c"]])
    ).as_matrix()
    a = R[:, :2, 2] * (res.u[:, 0] / MAMBO.m)[:, None]
    want = np.column_stack([v("x", k9, k10), v("y", k11, k12)])
    assert np.abs(want).max() > 0.1
    np.testing.assert_allclose(a, want, rtol=0, atol=1e-9 * np.abs(want).max())


def test_attitude_command_at_random_yaw_against_scipy() -> None:
    """phi_c, theta_c of eq. (45) at any desired yaw: R(phi_c, theta_c, psi_d) e3
    has horizontal part (U_x, U_y) (unit thrust direction)."""
    from quadblf.control.outer import attitude_command

    rng = np.random.default_rng(RNG_SEED + 4)
    for _ in range(300):
        ux, uy = rng.uniform(-0.6, 0.6, 2)
        psi = rng.uniform(-math.pi, math.pi)
        phi_c, theta_c, limited = attitude_command(ux, uy, psi, math.pi / 3)
        assert limited == 0.0
        b3 = _scipy_R(phi_c, theta_c, psi)[:, 2]
        np.testing.assert_allclose(b3[:2], [ux, uy], atol=1e-12)


def test_blf_laws_recomputed_from_the_record(blf_run) -> None:
    """Eq. (43) (gravity restored in U1, NOTES.md) written again here, channel by
    channel, from the recorded state, the filter's outputs (phi_d'' from its
    equation), the reference and the rotor imbalance the law saw."""
    res = blf_run
    d = res.diagnostics
    x = res.x
    eps = (math.pi / 10, math.pi / 10, math.pi, 3.0)
    k = (0.1, 10.0, 0.1, 10.0, 0.1, 10.0, 1.0, 10.0)
    m, g, ix, iy, iz, jr = MAMBO.m, MAMBO.g, MAMBO.Ix, MAMBO.Iy, MAMBO.Iz, MAMBO.Jr
    w = res.rotor_speeds
    wr = np.zeros(len(res.t))
    wr[1:] = w[:-1, 3] + w[:-1, 1] - w[:-1, 0] - w[:-1, 2]
    wn = 20.0
    ddphi = wn * wn * (d["phi_c"] - d["phi_d"]) - 2.0 * wn * d["phi_d_dot"]
    ddth = wn * wn * (d["theta_c"] - d["theta_d"]) - 2.0 * wn * d["theta_d_dot"]

    def law(x1, x2, yd, dyd, ddyd, kb, k1, k2):
        e1 = x1 - yd
        dd = kb * kb - e1 * e1
        alpha = -k1 * dd * e1 + dyd
        e2 = x2 - alpha
        alpha_dot = -k1 * (kb * kb - 3.0 * e1 * e1) * (x2 - dyd) + ddyd
        return -k2 * e2 + alpha_dot - e1 / dd

    phi, dphi, th, dth, dpsi = x[:, 0], x[:, 1], x[:, 2], x[:, 3], x[:, 5]
    v2 = law(phi, dphi, d["phi_d"], d["phi_d_dot"], ddphi, eps[0], k[0], k[1])
    v4 = law(th, dth, d["theta_d"], d["theta_d_dot"], ddth, eps[1], k[2], k[3])
    v6 = law(
        x[:, 4],
        dpsi,
        res.ref("psi_d"),
        res.ref("psi_d_dot"),
        res.ref("psi_d_ddot"),
        eps[2],
        *k[4:6],
    )
    v8 = law(
        x[:, 6], x[:, 7], res.ref("z_d"), res.ref("z_d_dot"), res.ref("z_d_ddot"), eps[3], *k[6:8]
    )
    want = {
        0: m / (np.cos(phi) * np.cos(th)) * (g - v8),
        1: ix * v2 - ((iy - iz) * dth * dpsi - jr * dth * wr),
        2: iy * v4 - ((iz - ix) * dphi * dpsi + jr * dphi * wr),
        3: iz * v6 - (ix - iy) * dth * dphi,
    }
    for j, u in want.items():
        scale = np.abs(u).max()
        assert scale > 0.0
        np.testing.assert_allclose(res.u[:, j], u, rtol=0, atol=1e-9 * scale, err_msg=f"U{j + 1}")


def test_smooth_projection_keeps_the_estimate_and_never_raises_v() -> None:
    """The adaptive laws' projection (docs/adaptive.md), from its definition: inside
    the boundary layer of width delta the outward update falls linearly to zero at
    the bound and reverses beyond it; inward updates pass. Hence (continuous time)
    the interval is invariant, and for a true value in [lo + delta, hi - delta]
    (theta_hat - theta*) (Proj(tau) - tau) <= 0: V's derivative only decreases."""
    from quadblf.control.adaptive import project

    rng = np.random.default_rng(RNG_SEED + 5)
    lo, hi, delta = 0.25, 4.0, 0.2
    for _ in range(2000):
        theta = rng.uniform(lo - 0.1, hi + 0.1)
        tau = rng.normal() * 10.0
        got = project(theta, tau, lo, hi, delta)
        if tau > 0 and theta > hi - delta:
            want = tau * (hi - theta) / delta
        elif tau < 0 and theta < lo + delta:
            want = tau * (theta - lo) / delta
        else:
            want = tau
        assert got == pytest.approx(want, rel=1e-12, abs=1e-300)
        if theta >= hi:
            assert got <= 0.0
        if theta <= lo:
            assert got >= 0.0
        star = rng.uniform(lo + delta, hi - delta)
        assert (theta - star) * (got - tau) <= 1e-12
    assert project(hi, 3.0, lo, hi, delta) == 0.0 and project(lo, -3.0, lo, hi, delta) == 0.0


# eq. (3): U4 = d(-w1^2 + w2^2 - w3^2 + w4^2) is the body's reaction to the rotors'
# drag torques, so rotor i spins about body +z with the sign -(its U4 coefficient):
# 1 and 3 counter-clockwise seen from above, 2 and 4 clockwise (as printed, not via mix)
EQ3_SPINS = np.array([1.0, -1.0, 1.0, -1.0])


@pytest.mark.parametrize("model", ["rigid_body", "paper"])
def test_physical_gyroscopic_sign_is_newton_euler_with_the_rotor_momenta(model) -> None:
    """``gyroscopic_sign="physical"``: the rotational rows of the plant are Euler's
    equations J w' = tau - w x J w - w x h with h = sum_i J_r s_i w_i z, the angular
    momentum of each rotor spinning as eq. (3) says, written here with numpy; the
    paper's sign (the default) differs from them by exactly the rotor term."""
    rng = np.random.default_rng(RNG_SEED + 4)
    J = np.diag([MAMBO.Ix, MAMBO.Iy, MAMBO.Iz])
    physical = PlantSettings(model=model, gyroscopic_sign="physical")
    paper = PlantSettings(model=model)
    for x in _tilted_states(50, rng):
        w = rng.uniform(400.0, 2600.0, 4) * rng.choice([-1.0, 1.0], 4)
        wr = w[3] + w[1] - w[0] - w[2]  # eq. (3)'s w_r, what the plant is given
        tau = rng.normal(scale=1e-3, size=3)
        u = np.array([0.3, *tau])
        omega = x[[1, 3, 5]]  # body rates (eq. 2 takes the Euler rates for them)
        h = MAMBO.Jr * np.sum(EQ3_SPINS * w) * np.array([0.0, 0.0, 1.0])
        rotor = np.linalg.solve(J, -np.cross(omega, h))
        expected = np.linalg.solve(J, tau - np.cross(omega, J @ omega)) + rotor
        got = state_derivative(x, u, wr, MAMBO, physical)[[1, 3, 5]]
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
        as_printed = state_derivative(x, u, wr, MAMBO, paper)[[1, 3, 5]]
        np.testing.assert_allclose(as_printed, expected - 2.0 * rotor, rtol=1e-9, atol=1e-9)
        assert np.abs(rotor).max() > 1e-6 * np.abs(expected).max()


def test_gyroscopic_sign_is_validated_and_read_from_a_config_file() -> None:
    import tomllib

    from quadblf import ConfigError
    from quadblf.config import build_config

    with pytest.raises(ConfigError, match="plant.gyroscopic_sign"):
        PlantSettings(gyroscopic_sign="up")  # type: ignore[arg-type]
    cfg = build_config(
        tomllib.loads('[plant]\nmodel = "rigid_body"\ngyroscopic_sign = "physical"\n')
    )
    assert cfg.plant == PlantSettings(model="rigid_body", gyroscopic_sign="physical")


def _newton_euler_flight(u: np.ndarray, w: np.ndarray, p0: float, spins: np.ndarray):
    """1 s of open-loop flight from level hover at rest (roll rate ``p0``), written
    with a rotation matrix: R' = R W^, J W' = tau - W x J W - W x h (h the rotor
    momenta, ``spins`` per rotor), p'' = U1 R e3 / m - g e3 in the z-up frame.
    Returns the final position in the package's frame (x, y, z down)."""
    from scipy.integrate import solve_ivp

    J = np.diag([MAMBO.Ix, MAMBO.Iy, MAMBO.Iz])
    h = MAMBO.Jr * np.sum(spins * w) * np.array([0.0, 0.0, 1.0])
    e3 = np.array([0.0, 0.0, 1.0])

    def rhs(_t, y):
        R = y[6:15].reshape(3, 3)
        W = y[15:18]
        Wx = np.array([[0.0, -W[2], W[1]], [W[2], 0.0, -W[0]], [-W[1], W[0], 0.0]])
        dW = np.linalg.solve(J, u[1:] - np.cross(W, J @ W) - np.cross(W, h))
        acc = u[0] * (R @ e3) / MAMBO.m - MAMBO.g * e3
        return np.concatenate([y[3:6], acc, (R @ Wx).ravel(), dW])

    y0 = np.concatenate([np.zeros(6), np.eye(3).ravel(), [p0, 0.0, 0.0]])
    sol = solve_ivp(rhs, (0.0, 1.0), y0, rtol=1e-11, atol=1e-12)
    x, y, up = sol.y[0:3, -1]
    return np.array([x, y, -up])


def test_the_two_gyroscopic_signs_part_under_a_yaw_differential() -> None:
    """Open loop on the rigid body for 1 s: hover thrust, rotors 2/4 100 rad/s above
    and 1/3 100 rad/s below hover (a yaw differential, w_r = 400 rad/s), a small roll
    torque and a 0.5 rad/s initial roll rate. The package's plant with each sign
    follows the test's own Newton-Euler flight with the matching rotor momenta
    (eq. 3's spins, or their opposite for the paper's sign), and the two flights
    end about 0.45 m apart (docs/paper-errata.md#gyroscopic)."""
    from scipy.integrate import solve_ivp

    wh = MAMBO.hover_rotor_speed
    w = np.array([wh - 100.0, wh + 100.0, wh - 100.0, wh + 100.0])
    b, d, arm = MAMBO.b, MAMBO.d, MAMBO.l
    w2 = w**2
    u = np.array([b * w2.sum(), 2e-4, 0.0, d * (-w2[0] + w2[1] - w2[2] + w2[3])])  # eq. (3)
    assert b * arm * (w2[0] - w2[1] - w2[2] + w2[3]) == 0.0  # the differential rolls nothing
    wr = w[3] + w[1] - w[0] - w[2]
    end = {}
    for sign, spins in (("physical", EQ3_SPINS), ("paper", -EQ3_SPINS)):
        expected = _newton_euler_flight(u, w, 0.5, spins)
        st = PlantSettings(model="rigid_body", gyroscopic_sign=sign)
        x0 = np.zeros(12)
        x0[1] = 0.5
        sol = solve_ivp(
            lambda _t, x, st=st: state_derivative(x, u, wr, MAMBO, st),
            (0.0, 1.0),
            x0,
            rtol=1e-11,
            atol=1e-12,
        )
        end[sign] = sol.y[[8, 10, 6], -1]
        np.testing.assert_allclose(end[sign], expected, atol=1e-6)
    apart = float(np.linalg.norm(end["physical"] - end["paper"]))
    assert 0.40 < apart < 0.50, apart
