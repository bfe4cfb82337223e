"""Cross-validation against RotorPy, an independent simulator (docs/validation.md).

Open loop: quadblf's ``rigid_body`` plant against RotorPy's ``Multirotor``
(same Mambo, aerodynamics off) at random states and rotor speeds. Closed loop:
the same quadblf controller flown by quadblf's simulator and by RotorPy's
(``rotorpy.environments.Environment``, i.e. ``rotorpy.simulate``).

Skipped, with a message, when the ``rotorpy`` extra is not installed; CI
installs it (it is part of the ``test`` extra).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

rotorpy = pytest.importorskip(
    "rotorpy",
    reason='RotorPy is not installed (pip install ".[rotorpy]"); cross-validation skipped',
)
from rotorpy.environments import Environment  # noqa: E402
from rotorpy.vehicles.multirotor import quat_dot  # noqa: E402

from quadblf import SimSettings, simulate  # noqa: E402
from quadblf import _layout as L  # noqa: E402
from quadblf.bridges import rotorpy as B  # noqa: E402
from quadblf.control import registry  # noqa: E402
from quadblf.errors import ConfigError  # noqa: E402
from quadblf.model.dynamics import PlantSettings, mix, rotor_speeds, state_derivative  # noqa: E402
from quadblf.model.parameters import MAMBO  # noqa: E402
from quadblf.references import Circle, PaperTrajectory  # noqa: E402

N_STATES = 1000
RIGID = PlantSettings(model="rigid_body")
NO_JR = replace(MAMBO, Jr=0.0)  # RotorPy's rigid body has no rotor inertia


def _random_cases(seed: int, n: int, vehicle=MAMBO):
    """Plant states (p, q, r in slots 1, 3, 5; tilt up to 80 deg) and rotor speeds."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.empty(L.NX)
        x[[0, 2]] = rng.uniform(-1.4, 1.4, 2)
        x[4] = rng.uniform(-math.pi, math.pi)
        x[[1, 3, 5]] = rng.uniform(-8.0, 8.0, 3)
        x[[6, 8, 10]] = rng.uniform(-3.0, 3.0, 3)
        x[[7, 9, 11]] = rng.uniform(-4.0, 4.0, 3)
        w = rng.uniform(vehicle.omega_min, vehicle.omega_max, 4)
        yield x, w


def _both(x: np.ndarray, w: np.ndarray, vehicle, multirotor):
    """(quadblf's derivative (12,), RotorPy's state and statedot) at one state."""
    dq = state_derivative(x, mix(w**2, vehicle), w[3] + w[1] - w[0] - w[2], vehicle, RIGID)
    s = B.paper_to_rotorpy_state(x, w, body_rates=True)
    sd = multirotor.statedot(s, {"cmd_motor_speeds": w}, 0.005)
    return dq, s, sd


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_open_loop_accelerations_agree_to_1e_9() -> None:
    """Linear and angular accelerations (and the attitude kinematics) at 1000 random
    states, RotorPy's z-up quaternion frame against quadblf's z-down Euler frame."""
    mr = B.make_multirotor(NO_JR)
    worst = np.zeros(3)
    h = 1e-30
    for x, w in _random_cases(11, N_STATES, NO_JR):
        dq, s, sd = _both(x, w, NO_JR, mr)
        lin_q = np.array([dq[9], dq[11], -dq[7]])  # z down -> z up
        worst[0] = max(worst[0], _rel(lin_q, sd["vdot"]))
        worst[1] = max(worst[1], _rel(dq[[1, 3, 5]], sd["wdot"]))
        # quaternion rate along quadblf's Euler rates (complex step) vs RotorPy's quat_dot
        qd_q = (
            B.euler_to_quaternion(
                x[0] + 1j * h * dq[0], x[2] + 1j * h * dq[2], x[4] + 1j * h * dq[4]
            ).imag
            / h
        )
        worst[2] = max(worst[2], _rel(qd_q, quat_dot(s["q"], s["w"])))
    assert worst.max() <= 1e-9, worst


def test_open_loop_difference_is_exactly_the_gyroscopic_term() -> None:
    """With the Mambo's rotor inertia, quadblf's angular acceleration exceeds RotorPy's by
    eq. (2)'s gyroscopic term ``(-Jr q w_r / Ix, Jr p w_r / Iy, 0)`` and nothing else."""
    mr = B.make_multirotor(MAMBO)
    worst = np.zeros(2)
    largest = 0.0
    for x, w in _random_cases(12, N_STATES):
        dq, _s, sd = _both(x, w, MAMBO, mr)
        wr = w[3] + w[1] - w[0] - w[2]
        gyro = np.array([-MAMBO.Jr * x[3] * wr / MAMBO.Ix, MAMBO.Jr * x[1] * wr / MAMBO.Iy, 0.0])
        worst[0] = max(worst[0], _rel(np.array([dq[9], dq[11], -dq[7]]), sd["vdot"]))
        worst[1] = max(worst[1], _rel(dq[[1, 3, 5]] - gyro, sd["wdot"]))
        largest = max(largest, float(np.linalg.norm(gyro) / np.linalg.norm(sd["wdot"])))
    assert worst.max() <= 1e-9, worst
    assert largest > 1e-2  # the term is there and this test would see it missing


def test_thrust_and_moment_allocation_is_eq3_inverse() -> None:
    """RotorPy's ``cmd_ctbm`` allocation of (U1, U2, U3, U4) gives quadblf's rotor speeds."""
    mr = B.make_multirotor(MAMBO, control_abstraction="cmd_ctbm")
    rng = np.random.default_rng(13)
    state = B.paper_to_rotorpy_state(np.zeros(L.NX))
    for _ in range(200):
        w = rng.uniform(MAMBO.omega_min, MAMBO.omega_max, 4)
        u = mix(w**2, MAMBO)
        got = mr.get_cmd_motor_speeds(state, {"cmd_thrust": u[0], "cmd_moment": u[1:]})
        np.testing.assert_allclose(got, rotor_speeds(u, MAMBO), rtol=1e-12)
        np.testing.assert_allclose(got, w, rtol=1e-12)


# ---------------------------------------------------------------------------
# closed loop
# ---------------------------------------------------------------------------

TAU = 0.01  # motor time constant in both simulators (s)
RATE = 200.0  # controller rate in both (Hz); quadblf's RK4 step 1 ms
TIGHT = {"method": "RK45", "rtol": 1e-10, "atol": 1e-12}


def _fly_both(
    name: str,
    reference,
    x0: np.ndarray,
    duration: float,
    integrator=TIGHT,
    command="motor_speeds",
    exact_reference=False,
    rotorpy_trajectory=None,
):
    ctrl = registry.make(name)
    res = simulate(
        ctrl,
        reference,
        vehicle=NO_JR,
        plant=PlantSettings(model="rigid_body", rotor_saturation=True, motor_time_constant=TAU),
        settings=SimSettings(duration=duration, dt=1e-3, controller_rate=RATE),
        x0=x0,
    )
    assert res.success, res.message
    bridge = B.RotorPyController(
        ctrl, vehicle=NO_JR, command=command, reference=reference if exact_reference else None
    )
    traj = rotorpy_trajectory or B.ReferenceTrajectory(reference)
    s0 = B.paper_to_rotorpy_state(x0)
    s0["rotor_speeds"] = bridge.initial_rotor_speeds(0.0, s0, traj.update(0.0))
    mr = B.make_multirotor(
        NO_JR,
        motor_time_constant=TAU,
        initial_state=s0,
        integrator_kwargs=integrator,
        control_abstraction="cmd_ctbm" if command == "ctbm" else "cmd_motor_speeds",
    )
    out = Environment(mr, bridge, traj, sim_rate=RATE).run(
        t_final=duration, terminate=False, plot=False
    )
    keep = out["time"] <= duration + 1e-9  # RotorPy runs one step past t_final
    t = out["time"][keep]
    k = np.round(t * 1000.0).astype(int)  # quadblf's rows at RotorPy's sample times
    pos_q = np.stack([res.state("x")[k], res.state("y")[k], -res.state("z")[k]], axis=1)
    pos_err = np.linalg.norm(pos_q - out["state"]["x"][keep], axis=1)
    att = np.array([B.quaternion_to_euler(q) for q in out["state"]["q"][keep]])
    att_err = np.max(np.abs(att[:, :2] - np.stack([res.state("phi")[k], res.state("theta")[k]], 1)))
    tracking = float(np.max(np.abs(res.tracking_error("x"))))
    return float(pos_err.max()), float(att_err), tracking


@pytest.mark.parametrize(
    ("name", "exact_reference", "tol"), [("backstepping", False, 1e-7), ("pid", True, 1e-5)]
)
def test_closed_loop_paper_trajectory_agrees(name: str, exact_reference: bool, tol: float) -> None:
    """The paper's run (eqs. 48-49, from rest at the origin) for 5 s, through the jump.

    The jump is moved off both clocks' grids, to 3.00225 s: RotorPy's clock is a
    running sum of its step (600 x 0.005 s = 2.99999999999996 s), so a jump exactly
    on a sample reaches RotorPy one sample later than quadblf, and a jump on one of
    quadblf's RK4 stage times (multiples of 0.5 ms) is seen by one stage and not by
    the bridge's. ``pid``'s integrators need the reference between samples: the
    bridge gets the quadblf reference (a jump cannot be interpolated from flat
    outputs; docs/validation.md)."""
    ref = PaperTrajectory(t_jump=3.00225)
    pos, att, tracking = _fly_both(name, ref, np.zeros(L.NX), 5.0, exact_reference=exact_reference)
    assert tracking > 0.05  # a real manoeuvre, not a hover
    assert pos <= tol, pos
    assert att <= 10 * tol, att


@pytest.mark.parametrize("name", list(registry.names("compiled")))
def test_closed_loop_circle_agrees_for_every_controller(name: str) -> None:
    """Every registered controller on a circle (radius 0.5 m, 1 rad/s) for 2 s, from
    the reference's position and velocity, level (so the run starts with a transient
    into the tilted turn)."""
    ref = Circle(center=(0.0, 0.0, 1.0), radius=0.5, omega=1.0)
    pos, att, tracking = _fly_both(name, ref, ref.start_state(0.0), 2.0)
    assert tracking > 1e-3  # not already on the reference
    # controllers whose states need the plant between samples see it interpolated
    # linearly in the bridge (docs/validation.md): a looser, stated bound for them
    tol = 1e-5 if registry.get(name).states_need_plant else 1e-7
    assert pos <= tol, pos
    assert att <= 100 * tol, att


@pytest.mark.parametrize("name", ["backstepping", "blf"])
def test_closed_loop_on_a_minimum_snap_trajectory_agrees(name: str) -> None:
    """RotorPy flies its own minimum-snap trajectory; quadblf flies the table sampled
    from it every 20 ms (the whole 4.5 s, from rest at the first waypoint)."""
    traj = _minsnap()
    ref = B.reference_from_rotorpy(traj)
    x0 = ref.start_state(0.0)
    pos, att, tracking = _fly_both(name, ref, x0, 4.4, rotorpy_trajectory=traj)
    assert tracking > 1e-3  # a real manoeuvre
    assert pos <= 1e-7, pos
    assert att <= 1e-5, att


def test_closed_loop_thrust_and_moment_commands_agree() -> None:
    """The ``cmd_ctbm`` abstraction (RotorPy allocates U1..U4 to the rotors)."""
    ref = Circle(center=(0.0, 0.0, 1.0), radius=0.5, omega=1.0)
    pos, att, _ = _fly_both("backstepping", ref, ref.start_state(0.0), 2.0, command="ctbm")
    assert pos <= 1e-7, pos
    assert att <= 1e-5, att


def test_barrier_and_clock_errors_of_the_bridge() -> None:
    """A start outside BLF's barrier stops the bridge with the axis; time cannot go back."""
    ctrl = registry.make("blf")
    bound = ctrl.constraints.bounds()[3][1]  # z error upper bound (m)
    ref = PaperTrajectory()
    x0 = np.zeros(L.NX)
    x0[6] = ref.z + 2.0 * bound  # z error beyond the barrier
    bridge = B.RotorPyController(ctrl, reference=ref)
    with pytest.raises(B.ControllerStopped, match="the z error") as info:
        bridge.update(0.0, B.paper_to_rotorpy_state(x0))
    assert info.value.status.value == "barrier_left" and info.value.quantity == "z"
    assert info.value.value == pytest.approx(2.0 * bound)
    bridge = B.RotorPyController(registry.make("backstepping"), reference=ref)
    s = B.paper_to_rotorpy_state(np.zeros(L.NX))
    bridge.update(0.01, s)
    with pytest.raises(ConfigError, match="reset"):
        bridge.update(0.005, s)
    bridge.reset()
    assert bridge.update(0.005, s)["cmd_motor_speeds"].shape == (4,)


# ---------------------------------------------------------------------------
# RotorPy's trajectories as quadblf references
# ---------------------------------------------------------------------------


def _rotorpy_trajectories():
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.trajectories.hover_traj import HoverTraj
    from rotorpy.trajectories.lissajous_traj import TwoDLissajous

    return [
        HoverTraj(x0=np.array([0.3, -0.2, 1.5])),
        ThreeDCircularTraj(
            center=np.array([0.5, -1.0, 2.0]),
            radius=np.array([0.8, 0.8, 0.0]),
            freq=np.array([0.3, 0.3, 0.0]),
        ),
        TwoDLissajous(A=1.2, B=0.6, a=0.7, b=1.4, x_offset=0.1, y_offset=-0.3, height=1.1),
    ]


@pytest.mark.parametrize("traj", _rotorpy_trajectories(), ids=lambda t: type(t).__name__)
def test_reference_from_rotorpy_reproduces_its_flat_outputs(traj) -> None:
    """RotorPy's own ``update(t)`` against quadblf's compiled reference (back to z up)."""
    ref = B.reference_from_rotorpy(traj)
    mine = B.ReferenceTrajectory(ref)
    for t in np.linspace(0.0, 12.0, 37):
        want, got = traj.update(t), mine.update(t)
        for key in ("x", "x_dot", "x_ddot", "x_dddot", "x_ddddot"):
            np.testing.assert_allclose(got[key], want[key], rtol=1e-12, atol=1e-12, err_msg=key)
        assert got["yaw"] == want["yaw"] and got["yaw_dot"] == want["yaw_dot"]


def _minsnap():
    from rotorpy.trajectories.minsnap import MinSnap

    points = np.array([[0, 0, 0], [1, 0, 0.5], [1, 1, 1], [0, 1, 0.5], [0, 0, 0]], float)
    return MinSnap(points, v_avg=1.0, verbose=False)


def _sampled_trajectories():
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.trajectories.lissajous_traj import TwoDLissajous
    from rotorpy.trajectories.speed_traj import ConstantSpeed

    return [
        (_minsnap(), None),  # its own end: the last keyframe
        (TwoDLissajous(A=1, B=1, a=1, b=3, height=1.0), 10.0),  # not a figure-eight
        (ThreeDCircularTraj(radius=np.array([1.0, 1.0, 0.0]), freq=np.array([0.2, 0.2, 0.0])),
         10.0),  # closed form, sampled here to test the sampling
        (ConstantSpeed(np.zeros(3), dist=2.0, speed=1.0), 1.9),  # with a yaw law
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("traj", "t_end"), _sampled_trajectories(), ids=lambda t: type(t).__name__ if t else "-"
)
def test_sampled_rotorpy_trajectories_follow_their_flat_outputs_between_samples(traj, t_end):
    """RotorPy's ``update(t)`` at random times between the samples (every 20 ms)
    against quadblf's compiled table: degree-9 Hermite pieces through exact
    derivatives, so the error of the m-th derivative is rounding amplified by
    about 1/h^m (see ``hermite_pieces``) plus (w h)^(10 - m), tiny here."""
    ref = B.sampled_reference(traj, t_end=t_end)
    end = t_end if t_end is not None else float(traj.t_keyframes[-1])
    assert ref.t_end == pytest.approx(end, abs=1e-12)
    mine = B.ReferenceTrajectory(ref)
    tol = {"x": 1e-12, "x_dot": 1e-10, "x_ddot": 1e-8, "x_dddot": 1e-6, "x_ddddot": 1e-4}
    for t in np.random.default_rng(7).uniform(0.0, end, 200):
        want, got = traj.update(t), mine.update(t)
        for key, atol in tol.items():
            np.testing.assert_allclose(got[key], want[key], rtol=0, atol=atol, err_msg=key)
        # yaw unwrapped in the table, RotorPy's wraps at +-pi
        assert abs(math.remainder(got["yaw"] - float(want["yaw"]), 2 * math.pi)) < 1e-10
        assert abs(got["yaw_dot"] - float(want["yaw_dot"])) < 1e-8


def test_a_closed_form_trajectory_stays_exact_and_others_are_sampled() -> None:
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.trajectories.lissajous_traj import TwoDLissajous

    from quadblf.references import Circle as QCircle
    from quadblf.references import Tabulated

    horizontal = ThreeDCircularTraj(radius=np.array([1.0, 1.0, 0.0]))
    assert isinstance(B.reference_from_rotorpy(horizontal), QCircle)
    assert isinstance(B.reference_from_rotorpy(_minsnap()), Tabulated)
    assert isinstance(B.reference_from_rotorpy(TwoDLissajous(b=3), t_end=2.0), Tabulated)
    with pytest.raises(ConfigError, match="t_end"):  # no end of its own
        B.reference_from_rotorpy(TwoDLissajous(b=3))
    with pytest.raises(ConfigError, match="spacing"):
        B.reference_from_rotorpy(_minsnap(), spacing=0.0)


def test_inconsistent_flat_outputs_are_reported() -> None:
    """RotorPy 3.0's ThreeDCircularTraj gives the z jerk with the wrong sign (z = c
    + r sin(wt), jerk + r w^3 cos(wt)) and, with ``yaw_bool``, the yaw acceleration
    with the wrong sign too; a constant-speed trajectory jumps at its turn. Each is
    reported, naming the output."""
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.trajectories.speed_traj import ConstantSpeed

    with pytest.warns(RuntimeWarning, match=r"x_dddot\[2\]"):
        B.sampled_reference(ThreeDCircularTraj(), t_end=5.0)  # default: radius 1 in z
    with pytest.warns(RuntimeWarning, match="yaw_ddot"):
        B.sampled_reference(
            ThreeDCircularTraj(radius=np.array([1.0, 1.0, 0.0]), yaw_bool=True), t_end=5.0
        )
    with pytest.warns(RuntimeWarning, match=r"x_dot\[0\]"):
        B.sampled_reference(ConstantSpeed(np.zeros(3), dist=2.0, speed=1.0), t_end=3.0)
