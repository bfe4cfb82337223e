"""Controllers that run on the host (quadblf.control.host, quadblf.sim.host).

The reference computation here is the compiled loop itself, run independently:
a compiled law wrapped as a host controller whose policy returns the law's own
command must give the compiled run bit for bit, whatever the controller's states
(command filter, integrators that need the plant), the rotor limits, the noise
and the control rate. Any slip in the cut loop (a row recorded twice, the held
command applied one step late, the noise of the wrong step, motor states
started twice) breaks the equality.
"""

from __future__ import annotations

import numpy as np
import pytest

from quadblf import simulate
from quadblf.control import PID, Backstepping
from quadblf.control.host import HostController, HostInput
from quadblf.errors import ConfigError
from quadblf.model.dynamics import PlantSettings
from quadblf.results.status import Status
from quadblf.sim.settings import SimSettings

FIELDS = ("t", "x", "u", "u_applied", "rotor_speeds", "controller_states", "reference")


def _same(a, b) -> None:
    assert a.status is b.status and a.t_end == b.t_end
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.diagnostics.keys() == b.diagnostics.keys()
    for k in a.diagnostics:
        assert np.array_equal(a.diagnostics[k], b.diagnostics[k]), k


def _nominal(inp: HostInput) -> np.ndarray:
    return inp.u_nominal


@pytest.mark.parametrize(
    ("inner", "plant", "settings"),
    [
        (Backstepping(), PlantSettings(), SimSettings(duration=6.0)),
        (
            PID(),
            PlantSettings(
                rotor_saturation=True,
                motor_time_constant=0.02,
                noise_std={"phi": 0.002, "z": 0.01},
                noise_seed=3,
            ),
            SimSettings(duration=6.0, controller_rate=200.0, record_every=3),
        ),
    ],
    ids=["backstepping", "pid-limits-lag-noise-200Hz"],
)
def test_a_compiled_law_wrapped_as_host_controller_gives_the_compiled_run(
    inner, plant, settings
) -> None:
    compiled = simulate(inner, plant=plant, settings=settings)
    rate = settings.controller_rate or 1.0 / settings.dt
    host = simulate(
        HostController(policy=_nominal, inner=inner, rate=rate), plant=plant, settings=settings
    )
    _same(compiled, host)
    assert host.host["call_s"].size == settings.n_steps // round(1 / (rate * settings.dt)) + 1
    assert host.host["period_s"] == pytest.approx(1.0 / rate)


def test_a_policy_is_called_at_its_rate_and_its_command_is_held() -> None:
    """A pure host policy (no inner law): open-loop hover thrust, switched at known times."""
    seen: list[float] = []
    m, g = 0.063, 9.81

    def policy(inp: HostInput) -> list[float]:
        seen.append(inp.t)
        return [m * g * (1.5 if inp.t >= 0.5 else 1.0), 0.0, 0.0, 0.0]

    from quadblf.model.parameters import MAMBO

    r = simulate(
        HostController(policy=policy, rate=20.0),
        vehicle=MAMBO,
        settings=SimSettings(duration=1.0),
        x0="origin",
    )
    assert r.success
    assert np.allclose(seen, np.arange(21) * 0.05)
    m, g = MAMBO.m, MAMBO.g
    # commanded U1 held between calls: m g until 0.5 s, 1.5 m g after (the policy's m, g
    # are not the vehicle's: that does not matter, what matters is the hold)
    u1 = r.u[:, 0]
    assert np.all(u1[r.t < 0.5 - 1e-12] == 0.063 * 9.81)
    assert np.all(u1[r.t >= 0.5 - 1e-12] == 0.063 * 9.81 * 1.5)
    # z (down) from rest under constant net force: closed form
    a1 = g - 0.063 * 9.81 / m
    a2 = g - 1.5 * 0.063 * 9.81 / m
    t = r.t
    z_exact = np.where(
        t < 0.5, 0.5 * a1 * t**2, 0.5 * a1 * 0.25 + a1 * 0.5 * (t - 0.5) + 0.5 * a2 * (t - 0.5) ** 2
    )
    assert np.allclose(r.state("z"), z_exact, atol=1e-9)


def test_a_non_finite_command_ends_the_run_with_its_channel() -> None:
    def policy(inp: HostInput) -> list[float]:
        return [0.6, 0.0, float("nan") if inp.t >= 0.2 else 0.0, 0.0]

    r = simulate(HostController(policy=policy, rate=50.0), settings=SimSettings(duration=1.0))
    assert r.status is Status.NONFINITE
    assert r.t_end == pytest.approx(0.2)
    assert "U3" in r.message
    assert np.all(np.isfinite(r.x))


def test_bad_host_settings_are_refused_naming_the_field() -> None:
    with pytest.raises(ConfigError, match="rate"):
        simulate(HostController(policy=_nominal, rate=300.0), settings=SimSettings(duration=1.0))
    with pytest.raises(ConfigError, match="rate"):
        HostController(policy=_nominal, rate=-1.0)
    with pytest.raises(ConfigError, match="policy"):
        HostController(policy="mpc")
    with pytest.raises(ConfigError, match="inner"):
        HostController(policy=_nominal, inner="backstepping")


def test_a_policy_returning_the_wrong_shape_is_a_clear_error() -> None:
    with pytest.raises(TypeError, match=r"\[U1, U2, U3, U4\]"):
        simulate(
            HostController(policy=lambda inp: [1.0, 2.0], rate=50.0),
            settings=SimSettings(duration=0.1),
        )


def test_a_batch_with_host_runs_gives_the_compiled_batch_rows() -> None:
    """Metric rows of host runs (in 2 worker processes) equal the compiled batch's, and a
    mixed batch keeps the runs' order."""
    from dataclasses import replace

    from quadblf.control.host import passthrough
    from quadblf.model.parameters import MAMBO
    from quadblf.sim.batch import Run, simulate_batch

    settings = SimSettings(duration=3.0)
    vehicles = [MAMBO, replace(MAMBO, m=0.07)]
    compiled = simulate_batch([Run(Backstepping(), vehicle=v) for v in vehicles], settings=settings)
    wrapped = HostController(policy=passthrough, inner=Backstepping(), rate=1000.0)
    runs = [Run(wrapped, vehicle=vehicles[0]), Run(PID(), vehicle=vehicles[0])]
    runs += [Run(wrapped, vehicle=vehicles[1])]
    mixed = simulate_batch(runs, settings=settings, threads=2, record=[2])
    assert np.array_equal(mixed.values[0], compiled.values[0], equal_nan=True)
    assert np.array_equal(mixed.values[2], compiled.values[1], equal_nan=True)
    alone = simulate_batch([Run(PID(), vehicle=vehicles[0])], settings=settings)
    assert np.array_equal(mixed.values[1], alone.values[0], equal_nan=True)
    single = simulate(wrapped, vehicle=vehicles[1], settings=settings)
    _same(single, mixed.results[2])
    assert mixed.results[2].host["call_s"].size == 3001


def test_a_batch_refuses_a_host_run_on_the_gpu_and_an_unpicklable_policy() -> None:
    from quadblf.sim.batch import Run, simulate_batch

    ctrl = HostController(policy=lambda inp: inp.u_nominal, inner=Backstepping(), rate=100.0)
    with pytest.raises(ConfigError, match="backend"):
        simulate_batch([Run(ctrl)], backend="cuda", settings=SimSettings(duration=0.1))
    with pytest.raises(ConfigError, match=r"runs\[0\]\.controller\.policy"):
        simulate_batch([Run(ctrl), Run(ctrl)], threads=2, settings=SimSettings(duration=0.1))
