"""Dynamics of eq. (2)-(4) checked against independent computations."""

import math

import numpy as np
import pytest

from quadblf import _layout as L
from quadblf.errors import ConfigError
from quadblf.model.dynamics import (
    PlantSettings,
    actuate,
    body_to_euler_rates,
    euler_to_body_rates,
    mix,
    pack_plant,
    paper_dynamics,
    plant_derivative,
    rotation_matrix,
    rotor_speeds,
    state_derivative,
    unmix,
)
from quadblf.model.parameters import MAMBO

RNG_SEED = 20231


def random_states(n, rng, max_angle=1.2):
    x = rng.uniform(-3, 3, size=(n, 12))
    x[:, [0, 2]] = rng.uniform(-max_angle, max_angle, size=(n, 2))
    x[:, 4] = rng.uniform(-math.pi, math.pi, size=n)
    x[:, [1, 3, 5]] = rng.uniform(-5, 5, size=(n, 3))
    return x


def random_inputs(n, rng):
    u = np.empty((n, 4))
    u[:, 0] = rng.uniform(0, 1.4, n)
    u[:, 1:3] = rng.uniform(-5e-3, 5e-3, (n, 2))
    u[:, 3] = rng.uniform(-1e-4, 1e-4, n)
    return u


def test_hover_equilibrium():
    x = np.zeros(12)
    x[4] = 0.7  # any yaw
    x[6], x[8], x[10] = 1.0, -2.0, 3.0  # any position
    dx = paper_dynamics(x, [MAMBO.m * MAMBO.g, 0, 0, 0])
    assert np.allclose(dx, 0.0, atol=1e-15)


def test_free_fall_accelerates_down_at_g():
    rng = np.random.default_rng(RNG_SEED)
    for x in random_states(50, rng):
        dx = paper_dynamics(x, [0.0, 0.0, 0.0, 0.0])
        # z points down: free fall is +g along z, no horizontal acceleration
        assert dx[7] == pytest.approx(MAMBO.g)
        assert dx[9] == 0.0 and dx[11] == 0.0
        assert np.allclose(dx[[6, 8, 10]], x[[7, 9, 11]])


def test_thrust_above_hover_accelerates_up():
    dx = paper_dynamics(np.zeros(12), [1.2 * MAMBO.m * MAMBO.g, 0, 0, 0])
    assert dx[7] < 0  # up is -z


@pytest.mark.parametrize(
    "channel, row, inertia", [(1, 1, MAMBO.Ix), (2, 3, MAMBO.Iy), (3, 5, MAMBO.Iz)]
)
def test_torque_sign_and_size(channel, row, inertia):
    u = np.array([MAMBO.m * MAMBO.g, 0.0, 0.0, 0.0])
    u[channel] = 1e-4
    dx = paper_dynamics(np.zeros(12), u)
    assert dx[row] == pytest.approx(1e-4 / inertia)
    others = [r for r in (1, 3, 5) if r != row]
    assert np.allclose(dx[others], 0.0)


def test_rotor_speed_pattern_gives_expected_torque_signs():
    w0 = MAMBO.hover_rotor_speed
    base = np.full(4, w0**2)
    # eq. (3): U2 > 0 with rotors 1, 4 faster; U3 > 0 with rotors 1, 2; U4 > 0 with 2, 4
    for faster, channel in (((0, 3), 1), ((0, 1), 2), ((1, 3), 3)):
        w2 = base.copy()
        w2[list(faster)] *= 1.1
        u = mix(w2)
        assert u[channel] > 0
        assert np.allclose(np.delete(u[1:], channel - 1), 0.0, atol=1e-18)


def test_mixer_round_trip():
    rng = np.random.default_rng(RNG_SEED)
    u = random_inputs(1000, rng)
    # each channel is a difference of terms of size b w^2 (times l or d/b): scale the tolerance so
    scale = u[:, :1] * np.array([1.0, MAMBO.l, MAMBO.l, MAMBO.d / MAMBO.b])
    assert np.all(np.abs(mix(unmix(u)) - u) <= 1e-13 * scale)
    w2 = rng.uniform(0, 2600**2, (1000, 4))
    assert np.allclose(unmix(mix(w2)), w2, rtol=1e-10)


def test_mixer_matrix_rows_orthogonal():
    M = mix(np.eye(4))  # columns of eq. (3) as rows of mix(e_i)
    G = M.T @ M.T.T
    assert np.allclose(G - np.diag(np.diag(G)), 0.0, atol=1e-30)


def test_signed_rotor_speeds_and_omega_r():
    u = np.array([MAMBO.m * MAMBO.g, 0, 0, -5e-4])  # large yaw torque
    w = rotor_speeds(u)
    assert np.allclose(np.sign(w) * w**2, unmix(u))


def test_translation_against_rotation_matrix():
    """Eq. (2) translation = R(eq. 1) e3 U1/m - g e3 in z-up, with z reported as -altitude."""
    rng = np.random.default_rng(RNG_SEED)
    xs, us = random_states(1000, rng, max_angle=1.5), random_inputs(1000, rng)
    for x, u in zip(xs, us, strict=True):
        dx = paper_dynamics(x, u)
        R = rotation_matrix(x[0], x[2], x[4])
        a_up = R @ np.array([0.0, 0.0, u[0]]) / MAMBO.m - np.array([0.0, 0.0, MAMBO.g])
        assert dx[9] == pytest.approx(a_up[0], abs=1e-12)
        assert dx[11] == pytest.approx(a_up[1], abs=1e-12)
        assert dx[7] == pytest.approx(-a_up[2], abs=1e-12)


def test_rotation_against_euler_equations():
    """Eq. (2) rotation = Euler's equations with body rates = Euler rates, plus rotor gyro torque."""
    rng = np.random.default_rng(RNG_SEED + 1)
    J = np.diag([MAMBO.Ix, MAMBO.Iy, MAMBO.Iz])
    xs, us = random_states(1000, rng), random_inputs(1000, rng)
    wrs = rng.uniform(-800, 800, 1000)
    for x, u, wr in zip(xs, us, wrs, strict=True):
        dx = paper_dynamics(x, u, wr)
        w = x[[1, 3, 5]]
        h_rotor = np.array([0.0, 0.0, MAMBO.Jr * wr])
        wdot = np.linalg.solve(J, u[1:] - np.cross(w, J @ w) - np.cross(w, h_rotor))
        assert np.allclose(dx[[1, 3, 5]], wdot, rtol=1e-10, atol=1e-9)
        assert np.allclose(dx[[0, 2, 4]], w)


def test_rigid_body_equals_paper_model_level_at_rest():
    rng = np.random.default_rng(RNG_SEED + 2)
    rb = PlantSettings(model="rigid_body")
    for _ in range(1000):
        x = np.zeros(12)
        x[4] = rng.uniform(-math.pi, math.pi)
        x[6:] = rng.uniform(-3, 3, 6)
        u = random_inputs(1, rng)[0]
        wr = rng.uniform(-800, 800)
        assert np.allclose(
            state_derivative(x, u, wr, MAMBO, rb), paper_dynamics(x, u, wr), rtol=1e-12, atol=1e-12
        )


def test_rigid_body_kinematics_against_rotation_matrix():
    """Euler-rate kinematics W(phi, theta) agree with dR/dt = R [w]x (finite difference)."""
    rng = np.random.default_rng(RNG_SEED + 3)
    for _ in range(200):
        phi, th, psi = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
        p, q, r = rng.uniform(-3, 3, 3)
        dphi, dth, dpsi = body_to_euler_rates(phi, th, p, q, r)
        h = 1e-6
        Rp = rotation_matrix(phi + h * dphi, th + h * dth, psi + h * dpsi)
        Rm = rotation_matrix(phi - h * dphi, th - h * dth, psi - h * dpsi)
        Rdot = (Rp - Rm) / (2 * h)
        R = rotation_matrix(phi, th, psi)
        W = R.T @ Rdot
        assert np.allclose([W[2, 1], W[0, 2], W[1, 0]], [p, q, r], atol=1e-6)
        assert np.allclose(euler_to_body_rates(phi, th, dphi, dth, dpsi), [p, q, r], atol=1e-12)


def test_rigid_body_rotation_is_eulers_equations_in_body_rates():
    rng = np.random.default_rng(RNG_SEED + 4)
    J = np.diag([MAMBO.Ix, MAMBO.Iy, MAMBO.Iz])
    rb = PlantSettings(model="rigid_body")
    for x, u in zip(random_states(300, rng), random_inputs(300, rng), strict=True):
        wr = 500.0
        dx = state_derivative(x, u, wr, MAMBO, rb)
        w = x[[1, 3, 5]]
        wdot = np.linalg.solve(J, u[1:] - np.cross(w, J @ w) - np.cross(w, [0, 0, MAMBO.Jr * wr]))
        assert np.allclose(dx[[1, 3, 5]], wdot, rtol=1e-10, atol=1e-9)


def test_saturation_clips_rotor_speeds():
    P = pack_plant(MAMBO, PlantSettings(rotor_saturation=True))
    u_cmd = np.array([3.0, 0.0, 0.0, 0.0])  # more than the Mambo's 1.31 N
    w = np.zeros(4)
    u = np.zeros(4)
    mask = actuate(u_cmd, P, w, u)
    assert mask == 0b1111
    assert np.allclose(w, MAMBO.omega_max)
    assert u[0] == pytest.approx(MAMBO.max_thrust)
    # without saturation the command is realised exactly, the mask still reports it
    P0 = pack_plant(MAMBO, PlantSettings())
    mask0 = actuate(u_cmd, P0, w, u)
    assert mask0 == 0b1111 and np.array_equal(u, u_cmd)
    # negative thrust: minimum speed with saturation
    mask = actuate(np.array([-1.0, 0, 0, 0]), P, w, u)
    assert np.allclose(w, MAMBO.omega_min) and u[0] == pytest.approx(
        4 * MAMBO.b * MAMBO.omega_min**2
    )


def test_motor_lag_first_order():
    tau = 0.02
    P = pack_plant(MAMBO, PlantSettings(motor_time_constant=tau))
    xp = np.zeros(L.NXP)
    xp[L.NX :] = 1000.0
    w_cmd = np.full(4, 1800.0)
    dxp = np.zeros(L.NXP)
    plant_derivative(xp, np.zeros(4), w_cmd, P, dxp, np.zeros(8))
    assert np.allclose(dxp[L.NX :], (1800.0 - 1000.0) / tau)
    # thrust comes from the motor states, not the command
    assert dxp[7] == pytest.approx(MAMBO.g - 4 * MAMBO.b * 1000.0**2 / MAMBO.m)


def test_plant_settings_validation():
    with pytest.raises(ConfigError, match="plant.model"):
        PlantSettings(model="exact")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="plant.motor_time_constant"):
        PlantSettings(motor_time_constant=-0.01)
    with pytest.raises(ConfigError, match="plant.rotor_saturation"):
        PlantSettings(rotor_saturation="yes")  # type: ignore[arg-type]
