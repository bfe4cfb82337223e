import math

import numpy as np
import pytest

from quadblf.errors import ConfigError
from quadblf.references import (
    REFERENCES,
    AttitudeTrajectory,
    Circle,
    Helix,
    Hover,
    Lemniscate,
    PaperTrajectory,
    Step,
    reference_from_dict,
)

REFS = [
    Hover(position=(0.3, -0.2, 1.0), yaw=0.4),
    Step(start=(0, 0, 0), end=(1, 2, 0.5), t_step=2.0),
    PaperTrajectory(),
    Circle(center=(1.0, -1.0, 1.5), radius=0.8, omega=0.7, phase=0.3, yaw_rate=0.2),
    Helix(radius=0.4, omega=1.1, z_rate=-0.1, yaw=0.1),
    Lemniscate(a=0.9, omega=0.6, phase=0.2),
]


def fd(f, t, h):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize("ref", REFS, ids=lambda r: r.name)
def test_derivatives_match_finite_differences(ref):
    # times away from any discontinuity
    ts = np.array([0.37, 1.3, 4.1, 7.7, 12.9, 25.3])
    h = 1e-5
    chain = ["position", "velocity", "acceleration", "jerk", "snap"]
    for lower, upper in zip(chain[:-1], chain[1:], strict=True):
        num = fd(lambda t, name=lower: getattr(ref.evaluate(t), name), ts, h)
        exact = getattr(ref.evaluate(ts), upper)
        assert np.allclose(num, exact, rtol=1e-6, atol=1e-8), (lower, upper)
    num = fd(lambda t: ref.evaluate(t).yaw, ts, h)
    assert np.allclose(num, ref.evaluate(ts).yaw_rate, atol=1e-8)
    num = fd(lambda t: ref.evaluate(t).yaw_rate, ts, h)
    assert np.allclose(num, ref.evaluate(ts).yaw_acceleration, atol=1e-8)


def test_paper_trajectory_eqs_48_49():
    ref = PaperTrajectory()
    before = ref.evaluate([0.0, 1.0, 2.999])
    assert np.all(before.position[:, :2] == 0.0)
    assert np.all(before.position[:, 2] == 1.0)
    assert np.all(before.velocity == 0.0)
    after = ref.evaluate([3.0, 10.0, 29.0])
    t = after.t
    assert np.allclose(after.position[:, 0], 0.5 * np.sin(0.1 * t))
    assert np.allclose(after.position[:, 1], 0.5 * np.sin(0.1 * t) + 0.5)
    assert np.allclose(after.position[:, 2], 1.0)
    # the jump of docs/paper-errata.md#reference: x 0 -> 0.148 m, y 0 -> 0.648 m
    assert after.position[0, 0] == pytest.approx(0.1478, abs=1e-4)
    assert after.position[0, 1] == pytest.approx(0.6478, abs=1e-4)
    assert np.all(after.yaw == 0.0)
    assert ref.discontinuities == (3.0,)
    assert not ref.smooth


def test_circle_geometry():
    c = Circle(center=(1.0, 2.0, 3.0), radius=0.5, omega=2.0)
    s = c.evaluate(np.linspace(0, 10, 101))
    d = np.hypot(s.position[:, 0] - 1.0, s.position[:, 1] - 2.0)
    assert np.allclose(d, 0.5)
    assert np.allclose(np.linalg.norm(s.velocity[:, :2], axis=1), 1.0)
    assert np.allclose(s.position[:, 2], 3.0)


def test_helix_moves_along_z():
    h = Helix(center=(0, 0, 1.0), z_rate=-0.2)
    s = h.evaluate([0.0, 5.0])
    assert s.position[1, 2] - s.position[0, 2] == pytest.approx(-1.0)


def test_lemniscate_is_figure_eight():
    lem = Lemniscate(center=(0, 0, 1), a=1.0, omega=1.0)
    s = lem.evaluate(np.linspace(0, 2 * math.pi, 401))
    x, y = s.position[:, 0], s.position[:, 1]
    assert np.allclose(y, x * np.cos(np.linspace(0, 2 * math.pi, 401)))  # Gerono: y = x cos(s)
    # it crosses itself at the centre twice per period
    assert np.sum(np.abs(np.diff(np.sign(x[1:-1]))) > 0) == 1


def test_step():
    s = Step(start=(0, 0, 0), end=(1, 2, 3), t_step=1.0).evaluate([0.5, 1.0, 2.0])
    assert np.allclose(s.position, [[0, 0, 0], [1, 2, 3], [1, 2, 3]])


def test_reference_from_dict():
    r = reference_from_dict({"type": "circle", "radius": 2.0, "center": [0, 0, 1]})
    assert isinstance(r, Circle) and r.radius == 2.0 and r.center == (0.0, 0.0, 1.0)
    assert isinstance(reference_from_dict({}), PaperTrajectory)
    with pytest.raises(ConfigError, match="reference.type"):
        reference_from_dict({"type": "spiral"})
    with pytest.raises(ConfigError, match="reference.radius"):
        reference_from_dict({"type": "hover", "radius": 1.0})
    with pytest.raises(ConfigError, match="reference.radius"):
        Circle(radius=-1.0)
    with pytest.raises(ConfigError, match="reference.center"):
        Circle(center=(0.0, 1.0))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="reference.z"):
        PaperTrajectory(z=float("nan"))
    assert set(REFERENCES) == {
        "hover",
        "step",
        "paper",
        "circle",
        "helix",
        "lemniscate",
        "attitude",
        "table",
    }


@pytest.mark.parametrize("ref", REFS, ids=lambda r: r.name)
def test_round_trip_through_dict(ref):
    assert reference_from_dict(ref.to_dict()) == ref


def test_attitude_reference_derivatives():
    ref = AttitudeTrajectory(
        roll_amplitude=0.3, roll_omega=2.0, pitch_amplitude=0.1, pitch_omega=3.0
    )
    ts = np.array([0.3, 1.7, 5.2])
    h = 1e-5
    a = ref.evaluate(ts).attitude
    num = fd(lambda t: ref.evaluate(t).attitude, ts, h)
    assert np.allclose(num[:, [0, 1, 3, 4]], a[:, [1, 2, 4, 5]], atol=1e-7)
    assert np.allclose(a[:, 0], 0.3 * np.sin(2.0 * ts))
    with pytest.raises(ConfigError, match="reference.roll_amplitude"):
        AttitudeTrajectory(roll_amplitude=2.0)
    # position references carry no attitude signal
    assert np.all(PaperTrajectory().evaluate(ts).attitude == 0.0)
