"""The RotorPy bridge's frame conversions and parameter mapping (RotorPy itself not needed).

Each conversion is compared with a computation written here: scipy's ZYX
rotations, a complex-step derivative of the rotation matrix for the body
rates, and the rotor wrench summed from the parameter dictionary's rotor
positions and spin directions against the package's mixer, eq. (3).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadblf import _layout as L
from quadblf.bridges import rotorpy as B
from quadblf.errors import ConfigError
from quadblf.model.dynamics import mix, rotation_matrix
from quadblf.model.parameters import MAMBO
from quadblf.references import Circle, Helix, PaperTrajectory


def _angles(rng: np.random.Generator, n: int) -> np.ndarray:
    a = np.empty((n, 3))
    a[:, 0] = rng.uniform(-math.pi, math.pi, n)
    a[:, 1] = rng.uniform(-1.4, 1.4, n)
    a[:, 2] = rng.uniform(-math.pi, math.pi, n)
    return a


def _R(phi, th, psi):
    """Rz(psi) Ry(th) Rx(phi) with numpy (complex-safe), written independently of eq. (1)'s code."""
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    ry = np.array([[c(th), 0, s(th)], [0, 1, 0], [-s(th), 0, c(th)]])
    rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_quaternion_is_scipys_zyx_and_eq1s_matrix() -> None:
    rng = np.random.default_rng(1)
    for phi, th, psi in _angles(rng, 300):
        q = B.euler_to_quaternion(phi, th, psi)
        ref = Rotation.from_euler("ZYX", [psi, th, phi]).as_quat()  # scalar last
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-14
        np.testing.assert_allclose(
            Rotation.from_quat(q).as_matrix(), rotation_matrix(phi, th, psi), atol=1e-14
        )


def test_euler_round_trip_and_quaternion_sign() -> None:
    rng = np.random.default_rng(2)
    for phi, th, psi in _angles(rng, 300):
        q = B.euler_to_quaternion(phi, th, psi)
        for qq in (q, -q, 3.0 * q):  # same rotation
            np.testing.assert_allclose(B.quaternion_to_euler(qq), (phi, th, psi), atol=1e-12)
    with pytest.raises(ConfigError, match="state.q"):
        B.quaternion_to_euler([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ConfigError, match="state.q"):
        B.quaternion_to_euler([0.0, 0.0, 1.0])


def test_state_conversion_z_up_and_body_rates_by_complex_step() -> None:
    rng = np.random.default_rng(3)
    h = 1e-30
    for _ in range(200):
        x = rng.uniform(-2.0, 2.0, L.NX)
        x[2] = rng.uniform(-1.4, 1.4)
        speeds = rng.uniform(400.0, 2500.0, 4)
        s = B.paper_to_rotorpy_state(x, speeds)
        np.testing.assert_array_equal(s["x"], [x[8], x[10], -x[6]])
        np.testing.assert_array_equal(s["v"], [x[9], x[11], -x[7]])
        np.testing.assert_array_equal(s["rotor_speeds"], speeds)
        # body rates: [w]x = R^T dR/dt, dR/dt by a complex step along the Euler rates
        R = _R(x[0], x[2], x[4])
        dR = _R(x[0] + 1j * h * x[1], x[2] + 1j * h * x[3], x[4] + 1j * h * x[5]).imag / h
        W = R.T @ dR
        np.testing.assert_allclose(s["w"], [W[2, 1], W[0, 2], W[1, 0]], rtol=1e-12, atol=1e-12)
        back = B.rotorpy_to_paper_state(s, near=x)
        np.testing.assert_allclose(back, x, rtol=1e-12, atol=1e-12)
        # the rigid-body plant's own slots (p, q, r) pass through unchanged
        sb = B.paper_to_rotorpy_state(x, body_rates=True)
        np.testing.assert_array_equal(sb["w"], [x[1], x[3], x[5]])
        np.testing.assert_allclose(
            B.rotorpy_to_paper_state(sb, body_rates=True, near=x), x, rtol=1e-12, atol=1e-12
        )


def test_near_keeps_roll_and_yaw_continuous_through_pi() -> None:
    x = np.zeros(L.NX)
    x[4] = math.pi - 0.01
    s = B.paper_to_rotorpy_state(np.where(np.arange(L.NX) == 4, math.pi + 0.02, 0.0))
    assert B.rotorpy_to_paper_state(s)[4] == pytest.approx(-math.pi + 0.02)
    assert B.rotorpy_to_paper_state(s, near=x)[4] == pytest.approx(math.pi + 0.02)


def test_params_reproduce_eq3_wrench() -> None:
    """Sum RotorPy's rotor wrench from the dictionary (thrust along body z at each hub,
    yaw reaction ``dir_i k_m w_i^2``) and compare with the mixer of eq. (3)."""
    p = B.rotorpy_params(MAMBO, motor_time_constant=0.02)
    assert (p["mass"], p["Ixx"], p["Iyy"], p["Izz"]) == (MAMBO.m, MAMBO.Ix, MAMBO.Iy, MAMBO.Iz)
    assert (p["rotor_speed_min"], p["rotor_speed_max"]) == (MAMBO.omega_min, MAMBO.omega_max)
    assert p["tau_m"] == 0.02
    for key in ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h", "k_flap", "Ixy", "Ixz", "Iyz"):
        assert p[key] == 0.0, key
    rng = np.random.default_rng(4)
    pos = np.array([p["rotor_pos"][f"r{i}"] for i in range(1, 5)])
    for _ in range(100):
        w = rng.uniform(MAMBO.omega_min, MAMBO.omega_max, 4)
        f = p["k_eta"] * w**2
        force = sum(np.array([0.0, 0.0, fi]) for fi in f)
        moment = sum(np.cross(r, [0.0, 0.0, fi]) for r, fi in zip(pos, f, strict=True))
        moment = moment + np.array([0.0, 0.0, np.sum(p["rotor_directions"] * p["k_m"] * w**2)])
        u = mix(w**2, MAMBO)
        # each row is a sum of four terms that may cancel: compare against the terms' size
        size = np.sum(w**2) * np.array([MAMBO.b, MAMBO.b * MAMBO.l, MAMBO.b * MAMBO.l, MAMBO.d])
        assert np.all(np.abs(np.array([force[2], *moment]) - u) <= 1e-13 * size)
        assert force[0] == force[1] == 0.0


def test_params_reject_what_rotorpy_cannot_carry() -> None:
    with pytest.raises(ConfigError, match="vehicle.g"):
        B.rotorpy_params(replace(MAMBO, g=9.80665))
    with pytest.raises(ConfigError, match="motor_time_constant"):
        B.rotorpy_params(MAMBO, motor_time_constant=0.0)
    with pytest.raises(ConfigError, match="vehicle"):
        B.rotorpy_params("mambo")  # type: ignore[arg-type]


@pytest.mark.parametrize("ref", [PaperTrajectory(), Circle(radius=0.7, omega=0.9), Helix()])
def test_reference_trajectory_is_the_reference_z_up(ref) -> None:
    traj = B.ReferenceTrajectory(ref)
    for t in (0.0, 1.3, 3.0, 7.25):
        s = ref.evaluate(t)
        flat = traj.update(t)
        flip = np.array([1.0, 1.0, -1.0])
        for key, v in zip(
            ("x", "x_dot", "x_ddot", "x_dddot", "x_ddddot"),
            (s.position, s.velocity, s.acceleration, s.jerk, s.snap),
            strict=True,
        ):
            np.testing.assert_array_equal(flat[key], v[0] * flip)
        assert (flat["yaw"], flat["yaw_dot"], flat["yaw_ddot"]) == (
            s.yaw[0],
            s.yaw_rate[0],
            s.yaw_acceleration[0],
        )
        r = B.reference_vector(flat)
        r_ref = np.empty(L.NREF)
        from quadblf.references import reference_kernel

        reference_kernel(ref.pack(), t, r_ref)
        np.testing.assert_array_equal(r, r_ref)


def test_reference_vector_rejects_malformed_flat_outputs() -> None:
    flat = B.ReferenceTrajectory(Circle()).update(0.5)
    del flat["x_ddddot"]
    with pytest.raises(ConfigError, match="x_ddddot"):
        B.reference_vector(flat)
    flat = B.ReferenceTrajectory(Circle()).update(0.5)
    flat["x"] = np.array([0.0, np.nan, 1.0])
    with pytest.raises(ConfigError, match="flat_output.x"):
        B.reference_vector(flat)
