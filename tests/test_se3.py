"""Geometric SE(3) controller (Lee, Leok & McClamroch 2010): the law against independent
computations (scipy rotations, NumPy algebra, finite differences) and the closed loop."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadblf import _layout as L
from quadblf.control import OuterLoopSettings, registry
from quadblf.control.se3 import SE3, SE3Gains, rotation_columns, se3_eval, se3_law
from quadblf.errors import ConfigError
from quadblf.model.dynamics import PlantSettings, state_derivative
from quadblf.model.parameters import MAMBO
from quadblf.references import Circle, Helix, Hover, Lemniscate, PaperTrajectory, reference_kernel
from quadblf.sim.settings import SimSettings
from quadblf.sim.single import simulate

M, IX, IY, IZ, G, JR = MAMBO.m, MAMBO.Ix, MAMBO.Iy, MAMBO.Iz, MAMBO.g, MAMBO.Jr
J = np.diag([IX, IY, IZ])
E3 = np.array([0.0, 0.0, 1.0])
# distinct values, so that a gain read from the wrong slot shows
GAINS = {
    "kx_xy": 5.0,
    "kx_z": 7.0,
    "kv_xy": 4.0,
    "kv_z": 5.5,
    "kR_xy": 350.0,
    "kR_z": 60.0,
    "kW_xy": 38.0,
    "kW_z": 15.0,
}
KX = np.array([GAINS["kx_xy"], GAINS["kx_xy"], GAINS["kx_z"]])
KV = np.array([GAINS["kv_xy"], GAINS["kv_xy"], GAINS["kv_z"]])
KR = np.array([GAINS["kR_xy"], GAINS["kR_xy"], GAINS["kR_z"]])
KW = np.array([GAINS["kW_xy"], GAINS["kW_xy"], GAINS["kW_z"]])


def pack(max_tilt=math.pi / 3, rotation_model="rigid_body"):
    outer = OuterLoopSettings(max_tilt=max_tilt)
    return SE3(gains=SE3Gains(**GAINS), outer=outer, rotation_model=rotation_model).pack(MAMBO)


def vee(S):
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rot(phi, theta, psi):
    """Body-to-world rotation of ZYX Euler angles (intrinsic z, y', x'')."""
    return Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()


def desired_rotation(A, psi):
    """R_d of a desired force A (z-up) and heading psi, built from scratch: b3 along A,
    b1 in the vertical plane of heading psi (so R_d's ZYX yaw is psi)."""
    b3 = A / np.linalg.norm(A)
    c2 = np.array([-math.sin(psi), math.cos(psi), 0.0])
    b1 = np.cross(c2, b3)
    b1 /= np.linalg.norm(b1)
    return np.column_stack([b1, np.cross(b3, b1), b3])


def body_rates(phi, theta, psi, dphi, dtheta, dpsi, h=1e-6):
    """Omega = vee(R^T R') by central differences of scipy's rotation along the Euler rates."""
    Rp = rot(phi + h * dphi, theta + h * dtheta, psi + h * dpsi)
    Rm = rot(phi - h * dphi, theta - h * dtheta, psi - h * dpsi)
    return vee(rot(phi, theta, psi).T @ (Rp - Rm) / (2 * h))


def desired_force(x, r):
    """A = -Kx e_x - Kv e_v + a_d + g e3 in the z-up frame (x, y, -z)."""
    up = np.array([1.0, 1.0, -1.0])
    p = up * x[[8, 10, 6]]
    v = up * x[[9, 11, 7]]
    pd = [up * r[[L.REF_X + k, L.REF_Y + k, L.REF_Z + k]] for k in range(5)]
    return -KX * (p - pd[0]) - KV * (v - pd[1]) + pd[2] + G * E3, pd


def random_case(rng):
    x = np.zeros(12)
    x[[0, 2]] = rng.uniform(-0.6, 0.6, 2)
    x[4] = rng.uniform(-math.pi, math.pi)
    x[[1, 3, 5]] = rng.uniform(-3, 3, 3)
    x[6:] = rng.uniform(-0.5, 0.5, 6)
    r = rng.uniform(-1, 1, L.NREF)
    r[L.REF_PSI] = rng.uniform(-math.pi, math.pi)
    return x, r


def test_rotation_matches_scipy_zyx():
    rng = np.random.default_rng(0)
    for _ in range(50):
        phi, theta, psi = rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)
        cols = np.column_stack(rotation_columns(phi, theta, psi))
        np.testing.assert_allclose(cols, rot(phi, theta, psi), atol=1e-14)


def test_thrust_acts_along_b3_in_the_z_up_frame_of_the_plant():
    """The frame claim of the module: quadblf's x'', y'', -z'' are U1 R e3 / m - g e3."""
    rng = np.random.default_rng(1)
    for model in ("paper", "rigid_body"):
        for _ in range(20):
            x = rng.uniform(-0.7, 0.7, 12)
            u1 = rng.uniform(0.1, 1.2)
            dx = state_derivative(x, [u1, 0, 0, 0], 0.0, MAMBO, PlantSettings(model=model))
            acc_up = np.array([dx[9], dx[11], -dx[7]])
            np.testing.assert_allclose(
                acc_up, u1 / M * rot(x[0], x[2], x[4])[:, 2] - G * E3, atol=1e-12
            )


def test_errors_and_moments_against_numpy_at_random_states():
    rng = np.random.default_rng(2)
    C = pack()
    checked = 0
    for _ in range(200):
        x, r = random_case(rng)
        wr = rng.uniform(-500, 500)
        A, pd = desired_force(x, r)
        u, ex, ev, er, ew, b1d, b2d, b3d, wd, dwd, w, guard, limited = se3_law(C, x, r, wr)
        if guard or limited:
            continue
        checked += 1
        psi, dpsi, ddpsi = r[L.REF_PSI : L.REF_PSI + 3]
        Rd = desired_rotation(A, psi)
        np.testing.assert_allclose(np.column_stack([b1d, b2d, b3d]), Rd, atol=1e-12)

        # Omega_d, Omega_d': derivatives of R_d along A(s) = A + s jerk + s^2/2 snap
        def Rd_at(s, A=A, pd=pd, psi=psi, dpsi=dpsi, ddpsi=ddpsi):
            return desired_rotation(
                A + s * pd[3] + 0.5 * s * s * pd[4], psi + s * dpsi + 0.5 * s * s * ddpsi
            )

        def omega_at(s, h=1e-5):
            return vee(Rd_at(s).T @ (Rd_at(s + h) - Rd_at(s - h)) / (2 * h))

        Wd = omega_at(0.0)
        dWd = (omega_at(1e-4) - omega_at(-1e-4)) / 2e-4
        np.testing.assert_allclose(wd, Wd, atol=1e-7 * (1 + np.abs(Wd).max()))
        np.testing.assert_allclose(dwd, dWd, atol=1e-5 * (1 + np.abs(dWd).max()))

        R = rot(x[0], x[2], x[4])
        W = body_rates(x[0], x[2], x[4], x[1], x[3], x[5])
        np.testing.assert_allclose(w, W, atol=1e-8)
        eR = 0.5 * vee(Rd.T @ R - R.T @ Rd)
        eW = W - R.T @ Rd @ Wd
        np.testing.assert_allclose(er, eR, atol=1e-12)
        np.testing.assert_allclose(ew, eW, atol=1e-6 * (1 + np.abs(eW).max()))
        Mom = (
            J @ (-KR * eR - KW * eW)
            + np.cross(W, J @ W)
            - J @ (hat(W) @ R.T @ Rd @ Wd - R.T @ Rd @ dWd)
            + np.cross(W, [0.0, 0.0, JR * wr])
        )
        np.testing.assert_allclose(u[1:], Mom, rtol=1e-5, atol=1e-8 * np.abs(Mom).max())
        f = M * A @ R[:, 2]
        np.testing.assert_allclose(u[0], max(f, 0.0), rtol=1e-12, atol=1e-15)
    assert checked > 150


def test_hover_on_the_reference_gives_weight_and_no_torque():
    C = pack()
    r = np.empty(L.NREF)
    for pos, yaw in (((0.0, 0.0, 1.0), 0.0), ((0.3, -0.2, -0.5), 1.1)):
        reference_kernel(Hover(position=pos, yaw=yaw).pack(), 2.0, r)
        x = np.zeros(12)
        x[[8, 10, 6]] = pos
        x[4] = yaw
        u = np.zeros(4)
        diag = np.zeros(L.ND)
        se3_eval(C, 2.0, x, np.zeros(1), r, 0.0, u, True, u, np.zeros(1), diag)
        np.testing.assert_allclose(u, [M * G, 0.0, 0.0, 0.0], atol=1e-15)
        assert diag[L.D_VATT] == pytest.approx(0.0, abs=1e-15)
        assert diag[L.D_VPOS] == 0.0


def test_thrust_along_the_desired_force_when_attitude_is_desired():
    """R = R_d: the plant's acceleration (dynamics.py) is exactly the desired one, A - g e3."""
    rng = np.random.default_rng(3)
    C = pack()
    for _ in range(100):
        x, r = random_case(rng)
        A, _ = desired_force(x, r)
        if A[2] < 1.0 or np.hypot(A[0], A[1]) > A[2] * math.tan(1.0):
            continue
        psi_d, theta_d, phi_d = Rotation.from_matrix(desired_rotation(A, r[L.REF_PSI])).as_euler(
            "ZYX"
        )
        x[[0, 2, 4]] = phi_d, theta_d, psi_d
        u = se3_law(C, x, r, 0.0)[0]
        assert u[0] == pytest.approx(M * np.linalg.norm(A), rel=1e-12)
        dx = state_derivative(x, np.array(u), 0.0, MAMBO)
        acc_up = np.array([dx[9], dx[11], -dx[7]])
        np.testing.assert_allclose(acc_up + G * E3, A, atol=1e-12)


@pytest.mark.parametrize(
    "ref",
    [
        Circle(radius=0.6, omega=1.2, yaw=0.3, yaw_rate=0.4),
        Helix(radius=0.5, omega=1.5, z_rate=-0.2, yaw_rate=-0.3),
        Lemniscate(a=0.8, omega=1.0),
    ],
    ids=lambda ref: ref.name,
)
def test_flatness_feedforward_matches_finite_differences_of_r_d(ref):
    """On the reference, Omega_d and Omega_d' are the derivatives of R_d(t), which the
    test builds from the reference's acceleration and yaw alone; likewise the diagnostics'
    Euler rates of R_d."""
    C = pack()
    R = ref.pack()

    def sample(t):
        r = np.empty(L.NREF)
        reference_kernel(R, t, r)
        return r

    def Rd_of(t):
        r = sample(t)
        a = np.array([r[L.REF_X + 2], r[L.REF_Y + 2], -r[L.REF_Z + 2]])
        return desired_rotation(a + G * E3, r[L.REF_PSI])

    def omega_fd(t, h=1e-5):
        return vee(Rd_of(t).T @ (Rd_of(t + h) - Rd_of(t - h)) / (2 * h))

    def euler(t):
        return Rotation.from_matrix(Rd_of(t)).as_euler("ZYX")[::-1]  # phi, theta, psi

    h = 1e-4
    for t in np.linspace(0.3, 6.0, 9):
        r = sample(t)
        x = np.zeros(12)  # on the reference (the attitude does not enter R_d)
        x[[8, 9, 10, 11]] = r[[L.REF_X, L.REF_X + 1, L.REF_Y, L.REF_Y + 1]]
        x[[6, 7]] = r[[L.REF_Z, L.REF_Z + 1]]
        out = se3_law(C, x, r, 0.0)
        wd, dwd = np.array(out[8]), np.array(out[9])
        np.testing.assert_allclose(wd, omega_fd(t), atol=1e-8)
        np.testing.assert_allclose(dwd, (omega_fd(t + h) - omega_fd(t - h)) / (2 * h), atol=1e-5)
        assert np.abs(wd).max() > 0.05  # the reference does turn the attitude
        diag = np.zeros(L.ND)
        u = np.zeros(4)
        se3_eval(C, t, x, np.zeros(1), r, 0.0, u, True, u, np.zeros(1), diag)
        e0, ep, em = euler(t), euler(t + h), euler(t - h)
        assert e0[2] == pytest.approx(r[L.REF_PSI], abs=1e-12)  # R_d's ZYX yaw is psi_d
        np.testing.assert_allclose(diag[[L.D_PHI_D, L.D_THETA_D]], e0[:2], atol=1e-12)
        np.testing.assert_allclose(
            diag[[L.D_DPHI_D, L.D_DTHETA_D]], ((ep - em) / (2 * h))[:2], atol=1e-7
        )
        np.testing.assert_allclose(
            diag[[L.D_DDPHI_D, L.D_DDTHETA_D]], ((ep - 2 * e0 + em) / h**2)[:2], atol=1e-4
        )
        np.testing.assert_allclose(diag[[L.D_PHI_C, L.D_THETA_C]], e0[:2], atol=1e-12)


def test_guards_shape_the_direction_only():
    C = pack(max_tilt=0.5)
    x = np.zeros(12)
    r = np.zeros(L.NREF)
    r[L.REF_X] = 3.0  # 3 m away: the x loop asks for a steep tilt
    out = se3_law(C, x, r, 0.0)
    b3d, limited, guard = np.array(out[7]), out[12], out[11]
    assert limited == 1.0 and guard == 0.0
    assert math.acos(b3d[2]) == pytest.approx(0.5, abs=1e-12)
    assert out[0][0] == pytest.approx(M * G, rel=1e-12)  # level now: f = m A . e3 = m g
    r[L.REF_X] = 0.0
    r[L.REF_Z] = 20.0  # 20 m below (z down): A_z < 0, more than free fall wanted
    out = se3_law(C, x, r, 0.0)
    assert out[11] == 1.0 and out[0][0] == 0.0  # U1 = max(f, 0)
    np.testing.assert_allclose(out[7], [0.0, 0.0, 1.0], atol=1e-15)


def test_paper_rotation_model_takes_euler_rates_as_body_rates():
    rng = np.random.default_rng(4)
    C = pack()
    Cp = pack(rotation_model="paper")
    for _ in range(20):
        x, r = random_case(rng)
        w_rigid = np.array(se3_law(C, x, r, 0.0)[10])
        w_paper = np.array(se3_law(Cp, x, r, 0.0)[10])
        np.testing.assert_allclose(w_paper, x[[1, 3, 5]], atol=0.0)
        W = body_rates(x[0], x[2], x[4], x[1], x[3], x[5])
        np.testing.assert_allclose(w_rigid, W, atol=1e-8)


# --- the controller class, the registry and the closed loop --------------------------------


def test_registered_with_its_preset_and_settings():
    assert registry.get("se3") is SE3
    assert registry.preset_gains(SE3) == SE3Gains() == SE3.presets["mambo"]
    assert SE3().n_states == 0 and SE3().state_names() == ()
    out = SE3().evaluate(0.0, np.zeros(12), Hover(position=(0.0, 0.0, 0.0)))
    np.testing.assert_allclose(out.u, [M * G, 0.0, 0.0, 0.0], atol=1e-15)
    assert SE3.settings_from_dict({"rotation_model": "paper"}, prefix="controller") == {
        "rotation_model": "paper"
    }
    with pytest.raises(ConfigError, match="controller.spin"):
        SE3.settings_from_dict({"spin": 1}, prefix="controller")
    with pytest.raises(ConfigError, match="rotation_model"):
        SE3(rotation_model="euler")
    with pytest.raises(ConfigError, match="attitude_source"):
        SE3(outer=OuterLoopSettings(attitude_source="reference"))
    with pytest.raises(ConfigError, match="gains.kR_z"):
        SE3Gains(kR_z=0.0)


CASES = [
    ("paper", None),
    ("rigid_body", None),
    ("paper", 200),
    ("rigid_body", 200),
]


@pytest.mark.slow
@pytest.mark.parametrize("model, rate", CASES, ids=[f"{m}-{r or 1000}Hz" for m, r in CASES])
@pytest.mark.parametrize(
    "ref", [PaperTrajectory(), Circle(), Helix(), Lemniscate()], ids=lambda ref: ref.name
)
def test_tracks_every_reference_with_rotor_limits(ref, model, rate):
    """The issue's target: position error norm below 5 cm after 10 s, with rotor limits."""
    res = simulate(
        SE3(),
        ref,
        plant=PlantSettings(rotor_saturation=True, model=model),
        settings=SimSettings(controller_rate=rate),
    )
    assert res.status.value == "completed"
    assert res.t[-1] == pytest.approx(30.0)
    err = np.sqrt(sum(res.tracking_error(a) ** 2 for a in ("x", "y", "z")))
    assert err[res.t > 10.0].max() < 0.05
    assert res.u[:, 0].min() >= 0.0
    # the diagnostics line up with the others': roll/pitch track phi_d, theta_d
    late = res.t > 10.0
    assert np.abs(res.tracking_error("phi")[late]).max() < 1e-3
    assert np.abs(res.tracking_error("theta")[late]).max() < 1e-3


def zyx_body_rates(phi, theta, dphi, dtheta, dpsi):
    """Body rates of ZYX Euler-angle rates (the textbook W^-1)."""
    return np.array(
        [
            dphi - dpsi * math.sin(theta),
            dtheta * math.cos(phi) + dpsi * math.sin(phi) * math.cos(theta),
            -dtheta * math.sin(phi) + dpsi * math.cos(phi) * math.cos(theta),
        ]
    )


def _rotorpy_params():
    """RotorPy's Crazyflie parameters with the Mambo's mass and inertia (no kp_att /
    kd_att keys: SE3Control then takes its own defaults)."""
    from rotorpy.vehicles.crazyflie_params import quad_params

    p = {k: v for k, v in quad_params.items() if k not in ("kp_att", "kd_att")}
    p.update(mass=M, Ixx=IX, Iyy=IY, Izz=IZ, Ixy=0.0, Ixz=0.0, Iyz=0.0)
    return p


def test_rotorpy_variant_is_rotorpys_se3control_command():
    """``SE3(variant="rotorpy", gains="rotorpy")`` gives the thrust and moments that
    RotorPy's own ``SE3Control.update`` computes (its default gains, the Mambo's
    mass and inertia) for the same state and flat outputs, mapped to RotorPy's
    z-up frame here: position (x, y, -z), scipy's quaternion of R = Rz Ry Rx, body
    rates by differencing R. The default law differs from it (its feed-forward)."""
    pytest.importorskip("rotorpy", reason="RotorPy not installed")
    from rotorpy.controllers.quadrotor_control import SE3Control

    theirs = SE3Control(_rotorpy_params())
    assert (theirs.kp_att, theirs.kd_att, theirs.g) == (310, 57.0, G)  # RotorPy 3.0.0
    np.testing.assert_array_equal(theirs.kp_pos, [6.5, 6.5, 15.0])
    np.testing.assert_array_equal(theirs.kd_pos, [4.0, 4.0, 9.0])
    ours = SE3(variant="rotorpy", gains="rotorpy").pack(MAMBO)
    default = SE3(gains="rotorpy").pack(MAMBO)
    rng = np.random.default_rng(25)
    up = np.array([1.0, 1.0, -1.0])
    differs = 0.0
    checked = 0
    for _ in range(200):
        x, r = random_case(rng)
        x[[1, 3, 5]] *= 0.3
        r[[L.REF_X + 3, L.REF_Y + 3, L.REF_Z + 3]] *= 5.0  # jerk: what the variant ignores
        state = {
            "x": up * x[[8, 10, 6]],
            "v": up * x[[9, 11, 7]],
            "q": Rotation.from_matrix(rot(x[0], x[2], x[4])).as_quat(),
            "w": zyx_body_rates(*x[[0, 2, 1, 3, 5]]),
        }
        flat = {
            "x": up * r[[L.REF_X, L.REF_Y, L.REF_Z]],
            "x_dot": up * r[[L.REF_X + 1, L.REF_Y + 1, L.REF_Z + 1]],
            "x_ddot": up * r[[L.REF_X + 2, L.REF_Y + 2, L.REF_Z + 2]],
            "x_dddot": up * r[[L.REF_X + 3, L.REF_Y + 3, L.REF_Z + 3]],
            "x_ddddot": up * r[[L.REF_X + 4, L.REF_Y + 4, L.REF_Z + 4]],
            "yaw": r[L.REF_PSI],
            "yaw_dot": r[L.REF_PSI + 1],
        }
        cmd = theirs.update(0.0, state, flat)
        expected = np.array([cmd["cmd_thrust"], *cmd["cmd_moment"]])
        u, *_, guard, limited = se3_law(ours, x, r, 300.0)
        if guard or limited:  # our guards (RotorPy has none): the law differs there
            continue
        checked += 1
        assert expected[0] > 0.0
        np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-15)
        differs = max(
            differs, float(np.abs(np.array(se3_law(default, x, r, 300.0)[0]) - expected).max())
        )
    assert checked >= 100 and differs > 1e-4


def test_variant_is_a_validated_setting_read_from_a_config_file():
    import tomllib

    from quadblf.config import build_config

    cfg = build_config(
        tomllib.loads(
            '[controller]\ntype = "se3"\nvariant = "rotorpy"\n[gains]\npreset = "rotorpy"\n'
        )
    )
    assert cfg.controller == SE3(variant="rotorpy", gains=SE3.presets["rotorpy"])
    assert SE3().variant == "flatness"
    with pytest.raises(ConfigError, match="controller.variant"):
        SE3(variant="lee")
    with pytest.raises(ConfigError, match="controller.variant"):
        SE3.settings_from_dict({"variant": "lee"}, prefix="controller")
