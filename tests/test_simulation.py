"""Closed-loop runs of classical backstepping: tracking, Lyapunov decrease, statuses."""

import functools
import math

import numpy as np
import pytest

from quadblf import _layout as L
from quadblf._names import STATE_NAMES
from quadblf.control import Backstepping, BacksteppingGains, OuterLoopSettings
from quadblf.errors import ConfigError
from quadblf.model.dynamics import PlantSettings
from quadblf.model.parameters import MAMBO
from quadblf.references import Circle, Hover, PaperTrajectory
from quadblf.results.metrics import convergence_time, rmse
from quadblf.results.status import Status
from quadblf.sim.settings import SimSettings
from quadblf.sim.single import simulate

from .golden.measured import load as load_measured
from .golden.measured import rtol as measured_rtol

MEASURED = load_measured()  # measured anchors with their provenance: tests/golden/measured.py


@pytest.fixture(scope="module")
def paper_run():
    return simulate(Backstepping(), PaperTrajectory())


def test_paper_scenario_completes_and_tracks(paper_run):
    r = paper_run
    assert r.status is Status.COMPLETED and r.success
    assert r.t[-1] == pytest.approx(30.0) and r.t.size == 30001
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u))
    # the measured figures of docs/reproduction.md, each with its provenance and tolerance
    # in tests/golden/measured.json (one labelled place)
    e = rmse(r)
    for axis in ("x", "y", "z", "phi", "theta", "psi"):
        name = f"paper_backstepping_rmse_{axis}"
        assert e[axis] == pytest.approx(MEASURED[name], rel=measured_rtol(name)), axis
    # at the end the drone is on the reference
    tail = r.t >= 25.0
    for axis in ("x", "y", "z"):
        name = f"paper_backstepping_tail_max_{axis}"
        got = np.max(np.abs(r.tracking_error(axis)[tail]))
        assert got == pytest.approx(MEASURED[name], rel=measured_rtol(name)), axis
    # steady heave force is the weight
    assert r.u[-1, 0] == pytest.approx(MAMBO.m * MAMBO.g, rel=1e-3)
    name = "paper_backstepping_convergence_time"
    ct = convergence_time(r, tol=0.05)
    assert ct == pytest.approx(MEASURED[name], rel=measured_rtol(name))


def test_attitude_lyapunov_non_increasing_from_an_attitude_error():
    """V_att = sum (e1^2 + e2^2)/2 over roll, pitch, yaw decreases along a smooth run."""
    x0 = np.zeros(12)
    x0[0], x0[2], x0[4] = 0.25, -0.2, 0.3
    x0[1], x0[3] = -1.0, 0.5
    x0[6] = 1.0
    r = simulate(
        Backstepping(), Hover(position=(0.0, 0.0, 1.0)), x0=x0, settings=SimSettings(duration=3.0)
    )
    V = r.diagnostics["V_att"]
    assert V[0] > 0.1
    live = V[:-1] > 1e-10 * V[0]  # above the round-off/ZOH floor
    assert live.sum() > 500
    assert np.all(np.diff(V)[live] <= 1e-6 * V[:-1][live])


def test_attitude_lyapunov_paper_scenario(paper_run):
    """Paper run: V_att is zero before the jump; after it, it rises only by a zero-order-hold
    term that vanishes as dt^2 (the law makes V' = -sum k e^2 for a continuous input)."""
    r = paper_run
    V = r.diagnostics["V_att"]
    assert np.max(V[r.t < 3.0]) < 1e-20

    def rise_after_jump(dt):
        run = simulate(Backstepping(), settings=SimSettings(dt=dt, duration=6.0))
        dV = np.diff(run.diagnostics["V_att"])
        return np.sum(dV[run.t[:-1] > 3.0 + 1.5 * dt].clip(0.0))

    r1, r2 = rise_after_jump(1e-3), rise_after_jump(5e-4)
    assert 3.0 < r1 / r2 < 5.0
    # once the filter transient is over (5 time constants), V decreases strictly until it is
    # within 2.5 decades of the hold-error floor (V' = -sum k e^2 + O(dt) |e2|), stays far
    # below its peak, and ends at the floor
    seg = r.t > 3.0 + 5.0 / 20.0
    Vs = V[seg]
    live = Vs[:-1] > 3e-3 * np.max(V)
    assert live.sum() > 200
    assert np.all(np.diff(Vs)[live] < 0.0)
    assert np.max(Vs) < 0.1 * np.max(V)
    assert Vs[-1] < 1e-6 * np.max(V)


def test_position_errors_decay_after_jump(paper_run):
    r = paper_run
    V = r.diagnostics["V_pos"]
    after = r.t > 3.0
    assert V[after][-1] < 1e-6 * np.max(V[after])


def test_deterministic(paper_run):
    again = simulate(Backstepping(), PaperTrajectory())
    assert np.array_equal(again.x, paper_run.x) and np.array_equal(again.u, paper_run.u)


def test_controller_at_200_hz_tracks_like_every_step(paper_run):
    r = simulate(Backstepping(), settings=SimSettings(controller_rate=200.0))
    assert r.success
    # the command is held for 5 steps
    u = r.u[:, 0]
    assert np.all(u[1:5] == u[0]) and u[5] != u[4]
    assert rmse(r)["z"] == pytest.approx(rmse(paper_run)["z"], rel=0.02)


@functools.lru_cache(maxsize=4)
def rigid_vs_paper(scale: float) -> dict[str, float]:
    """max |position(rigid body) - position(paper plant)| per axis, for the paper scenario
    with its x/y amplitude and offset multiplied by ``scale``."""
    ref = PaperTrajectory(amplitude=0.5 * scale, y_offset=0.5 * scale)
    a = simulate(Backstepping(), ref)
    b = simulate(Backstepping(), ref, plant=PlantSettings(model="rigid_body"))
    assert a.success and b.success
    return {ax: float(np.max(np.abs(b.state(ax) - a.state(ax)))) for ax in ("x", "y", "z")}


def test_rigid_body_plant_close_to_paper_model():
    """The two plants share the translational rows and the Coriolis terms of eq. (2); they
    differ only in the kinematics (Euler rates = body rates in the paper's), by terms such
    as s(phi) t(theta) q: of third order in (angles, rates). Tilts and rates scale with the
    reference's size in this near-linear regime, so the gap between the two runs must
    shrink as scale^3: halving the scale divides it by ~8 (a term of first or second order,
    e.g. a wrong inertia or kinematic index, divides it by 2 or 4). The next order is the
    fifth (the terms are odd), so the ratio tends to 8 from below as the scale falls."""
    d1, d2, d4 = rigid_vs_paper(1.0), rigid_vs_paper(0.5), rigid_vs_paper(0.25)
    for axis in ("x", "y"):
        r12, r24 = d1[axis] / d2[axis], d2[axis] / d4[axis]
        assert 7.0 < r12 < 8.5 and 7.0 < r24 < 8.5, (axis, r12, r24)
        assert abs(r24 - 8.0) < abs(r12 - 8.0), (axis, r12, r24)  # converging to the cubic law
    # z follows from the tilt (cos of it), far below x and y
    assert d1["z"] < 1e-3 * d1["x"]
    name = "rigid_body_vs_paper_plant_max_x"
    assert d1["x"] == pytest.approx(MEASURED[name], rel=measured_rtol(name))


def test_rotor_saturation_limits_applied_thrust():
    r = simulate(Backstepping(), plant=PlantSettings(rotor_saturation=True))
    assert r.success
    assert np.all(r.u_applied[:, 0] <= MAMBO.max_thrust + 1e-12)
    assert np.all(np.abs(r.rotor_speeds) <= MAMBO.omega_max + 1e-9)
    assert np.all(np.abs(r.rotor_speeds) >= MAMBO.omega_min - 1e-9)


def test_motor_lag_small_tau_close_to_no_lag(paper_run):
    r = simulate(Backstepping(), plant=PlantSettings(motor_time_constant=0.002))
    assert r.success
    assert np.max(np.abs(r.state("z") - paper_run.state("z"))) < 5e-3
    # rotor speeds are states: they lag the command
    assert not np.allclose(r.u_applied[:, 0], r.u[:, 0])


def test_recording_decimation(paper_run):
    r = simulate(Backstepping(), settings=SimSettings(record_every=10))
    assert r.t.size == 3001
    assert np.array_equal(r.x, paper_run.x[::10])


def test_status_tilt_limit():
    x0 = np.zeros(12)
    x0[0], x0[1] = 1.2, 10.0  # rolling fast toward 90 deg, with a weak roll loop
    weak = BacksteppingGains(k1=0.01, k2=0.01)
    r = simulate(Backstepping(gains=weak), Hover(), x0=x0, settings=SimSettings(duration=2.0))
    assert r.status is Status.TILT_LIMIT
    assert (
        r.event["quantity"] == "phi"
        and abs(r.event["value"]) >= r.settings["simulation"]["tilt_limit"]
    )
    assert 0 < r.t_end < 0.1
    assert np.all(np.isfinite(r.x)) and r.t[-1] < r.t_end
    assert "tilt limit" in r.message


def test_status_non_finite():
    # an absurd yaw gain with a coarse step makes RK4 diverge on the yaw channel
    gains = BacksteppingGains(k5=1e5, k6=1e5)
    r = simulate(
        Backstepping(gains=gains),
        Hover(yaw=0.5),
        settings=SimSettings(duration=2.0, dt=0.01),
        x0="origin",  # a 0.5 rad yaw error to start with
    )
    assert r.status is Status.NONFINITE
    assert r.event["quantity"] in (*STATE_NAMES, "U1", "U2", "U3", "U4")
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u))
    assert r.t_end < 2.0 and "non-finite" in r.message


def test_non_finite_controller_state_is_named_after_it():
    # an absurd command-filter frequency (wn^2 = 1e160): within one RK4 step
    # the filter's states overflow while the plant, driven by the held input,
    # is still finite
    ctrl = Backstepping(outer=OuterLoopSettings(filter_omega=1e80))
    # from the origin: a 0.5 m x error to command a tilt through the filter
    hover = Hover(position=(0.5, 0.0, 1.0))
    r = simulate(ctrl, hover, settings=SimSettings(duration=1.0), x0="origin")
    assert r.status is Status.NONFINITE
    assert r.event["quantity"] in ctrl.state_names(), r.event
    assert r.event["quantity"] in r.message
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.controller_states))


def test_event_quantity_names_every_index_range():
    from quadblf.results.status import event_quantity as _event_quantity

    nf = Status.NONFINITE
    names = ("phi_f", "dphi_f")
    assert _event_quantity(nf, 4, names) == STATE_NAMES[4]
    assert _event_quantity(nf, L.NX + 2, names) == "w3"  # motor state
    assert _event_quantity(nf, L.NXP + 1, names) == "dphi_f"
    assert _event_quantity(nf, L.NXP + 5) == "controller_state_5"
    assert _event_quantity(nf, L.EV_CONTROL + 0, names) == "U1"
    assert _event_quantity(nf, L.EV_CONTROL + 3, names) == "U4"


def test_circle_tracking():
    r = simulate(Backstepping(), Circle(radius=0.5, omega=0.5), settings=SimSettings(duration=40.0))
    assert r.success
    late = r.t > 30
    assert np.max(np.abs(r.tracking_error("x")[late])) < 0.01


def test_filter_none_option_runs():
    r = simulate(Backstepping(outer=OuterLoopSettings(derivatives="none")))
    assert r.success
    assert np.all(r.diagnostics["phi_d_dot"] == 0.0)
    assert np.allclose(r.diagnostics["phi_d"], r.diagnostics["phi_c"])


def test_filter_states_are_integrated_with_the_plant():
    """With a 200 Hz controller the filter still moves at every 1 ms step (it is part of the
    RK4 state), and phi_f' = phi_f_dot holds to integration accuracy."""
    r = simulate(Backstepping(), settings=SimSettings(controller_rate=200.0, duration=5.0))
    j = r.controller_state_names.index("phi_f")
    phi_f, dphi_f = r.controller_states[:, j], r.controller_states[:, j + 1]
    seg = ((r.t > 3.3) & (r.t < 4.0))[:-1]
    inc = np.diff(phi_f)[seg]
    assert np.all(inc != 0.0)  # changes between controller samples too
    trap = (0.5 * (dphi_f[1:] + dphi_f[:-1]) * 1e-3)[seg]
    assert np.max(np.abs(inc - trap)) < 1e-4 * np.max(np.abs(inc))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"duration": -1.0}, "simulation.duration"),
        ({"dt": 0.0}, "simulation.dt"),
        ({"dt": 0.5}, "simulation.dt"),
        ({"controller_rate": 300.0}, "simulation.controller_rate"),
        ({"controller_rate": 2000.0}, "simulation.controller_rate"),
        ({"record_every": 0}, "simulation.record_every"),
        ({"tilt_limit": 2.0}, "simulation.tilt_limit"),
    ],
)
def test_bad_settings(kwargs, field):
    with pytest.raises(ConfigError) as info:
        SimSettings(**kwargs)
    assert info.value.field == field


def test_bad_initial_state():
    with pytest.raises(ConfigError, match="x0"):
        simulate(Backstepping(), x0=np.zeros(11))
    x0 = np.zeros(12)
    x0[3] = math.nan
    with pytest.raises(ConfigError, match="x0"):
        simulate(Backstepping(), x0=x0)


def test_layout_consistency():
    assert L.REC_XC == L.REC_DIAG + L.ND
    assert len(set(L.DIAG_NAMES)) == L.ND
