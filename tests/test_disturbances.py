"""Wind force and measurement-noise helpers."""

import math

import numpy as np
import pytest
from scipy import stats

from quadblf.errors import ConfigError
from quadblf.model.disturbances import (
    DEFAULT_DRAG_AREA,
    check_seed,
    drag_acceleration,
    drag_constant,
    normal_from_counter,
    wind_at,
    wind_series,
)


def test_counter_normals_are_standard_and_independent():
    x = np.array([normal_from_counter(11, k, 0) for k in range(20000)])
    y = np.array([normal_from_counter(11, k, 1) for k in range(20000)])
    z = np.array([normal_from_counter(12, k, 0) for k in range(20000)])
    # mean within 5 standard errors, variance within 5 of its standard errors (sqrt(2/n))
    for v in (x, y, z):
        assert abs(v.mean()) < 5 / math.sqrt(v.size)
        assert abs(v.var() - 1) < 5 * math.sqrt(2 / v.size)
    assert stats.kstest(x, "norm").pvalue > 1e-3
    for a, b in ((x, y), (x, z), (x[1:], x[:-1])):
        assert abs(np.corrcoef(a, b)[0, 1]) < 5 / math.sqrt(a.size)


def test_counter_normals_depend_only_on_their_counter():
    assert normal_from_counter(5, 100, 3) == normal_from_counter(5, 100, 3)
    assert normal_from_counter(5, 100, 3) != normal_from_counter(5, 101, 3)
    assert normal_from_counter(5, 100, 3) != normal_from_counter(6, 100, 3)


def test_wind_series_components():
    calm = wind_series(5.0)
    assert np.all(calm == 0.0) and calm.shape == (502, 3)
    steady = wind_series(5.0, mean_speed=2.0, direction=math.pi / 2)
    assert np.allclose(steady, [0.0, 2.0, 0.0], atol=1e-12)
    gust = wind_series(20.0, gust_amplitude=1.5, gust_start=10.0, gust_duration=2.0)
    t = np.arange(gust.shape[0]) * 0.01
    assert gust[np.argmin(np.abs(t - 11.0)), 0] == pytest.approx(1.5)
    assert np.all(gust[t < 10.0] == 0.0) and np.all(gust[t > 12.0 + 1e-9] == 0.0)
    turb = wind_series(300.0, mean_speed=3.0, turbulence=True, seed=1)
    assert turb.mean(axis=0)[0] == pytest.approx(3.0, abs=0.6)
    assert 0.2 < turb.std(axis=0)[0] < 1.5
    assert np.array_equal(turb, wind_series(300.0, mean_speed=3.0, turbulence=True, seed=1))
    assert not np.array_equal(turb, wind_series(300.0, mean_speed=3.0, turbulence=True, seed=2))


def test_wind_interpolation_and_drag():
    W = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, -1.0], [3.0, 2.0, 0.0]])
    assert wind_at(W, 0.5, 0.25) == pytest.approx((0.5, 1.0, -0.5))
    assert wind_at(W, 0.5, 0.75) == pytest.approx((2.0, 2.0, -0.5))
    assert wind_at(W, 0.5, 10.0) == pytest.approx((3.0, 2.0, 0.0))
    kd = drag_constant(DEFAULT_DRAG_AREA)
    ax, ay, az = drag_acceleration(kd / 0.063, 3.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    assert ax == pytest.approx(kd / 0.063 * 2.0 * 2.0) and ay == 0.0 and az == 0.0
    # drag opposes motion in still air
    ax, _, _ = drag_acceleration(kd / 0.063, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0)
    assert ax < 0


def test_seed_check():
    assert check_seed("s", 5) == 5
    for bad in (-1, 2**62, 1.5, True):
        with pytest.raises(ConfigError):
            check_seed("s", bad)


# --- in the closed loop ------------------------------------------------------------

from quadblf import MAMBO, Backstepping, Hover, PlantSettings, SimSettings, simulate  # noqa: E402
from quadblf.sim.batch import BatchInputs, Run, pack_runs, simulate_arrays  # noqa: E402


def test_constant_wind_gives_the_analytic_steady_offset():
    """Hover in a steady 2 m/s wind along +x: the drag a_w = (rho C_D A / 2m) |v_w| v_w pushes the
    drone downwind; classical backstepping (no integral action) settles at
    x - x_d = a_w / (1 + k9 k10), from the x law at rest."""
    plant = PlantSettings(drag_area=0.008)
    wind = np.tile([2.0, 0.0, 0.0], (2, 1))
    r = simulate(
        Backstepping(),
        Hover(position=(0.0, 0.0, 0.0)),
        plant=plant,
        wind=wind,
        settings=SimSettings(duration=20.0),
    )
    assert r.success
    a_w = drag_constant(0.008) / MAMBO.m * 2.0 * 2.0
    expected = a_w / (1 + 2.8 * 1.3)
    assert r.state("x")[-1] == pytest.approx(expected, rel=1e-3)
    assert abs(r.state("y")[-1]) < 1e-9
    # and it leans into the wind: negative pitch... or positive? x'' = +U1 c(phi) s(theta)/m,
    # so pushing back against +x wind needs theta < 0
    assert r.state("theta")[-1] < 0


def test_wind_needs_a_drag_area_and_a_valid_array():
    with pytest.raises(ConfigError, match="plant.drag_area"):
        simulate(Backstepping(), wind=np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="wind"):
        simulate(Backstepping(), plant=PlantSettings(drag_area=0.008), wind=np.zeros((3, 2)))
    with pytest.raises(ConfigError, match="plant.drag_area"):
        PlantSettings(drag_area=-1.0)


def test_measurement_noise_is_seeded_and_reaches_only_the_controller():
    std = {"phi": 0.003, "theta": 0.003, "z": 0.01, "x_dot": 0.02}
    settings = SimSettings(duration=5.0)
    a = simulate(
        Backstepping(), plant=PlantSettings(noise_std=std, noise_seed=1), settings=settings
    )
    b = simulate(
        Backstepping(), plant=PlantSettings(noise_std=std, noise_seed=1), settings=settings
    )
    c = simulate(
        Backstepping(), plant=PlantSettings(noise_std=std, noise_seed=2), settings=settings
    )
    clean = simulate(Backstepping(), settings=settings)
    zero = simulate(Backstepping(), plant=PlantSettings(noise_std={"phi": 0.0}), settings=settings)
    assert np.array_equal(a.x, b.x) and not np.array_equal(a.x, c.x)
    assert np.array_equal(zero.x, clean.x)
    # the controller reacts to noise: commands jitter; the recorded state is the true one
    before = a.t < 2.9  # the clean run holds U2 = 0 until the reference jumps at t = 3 s
    assert np.all(clean.u[before, 1] == 0.0) and np.std(a.u[before, 1]) > 1e-5
    assert np.max(np.abs(np.diff(a.state("z")))) < 1e-2 * 0.5  # no 1-cm jumps in the true z
    with pytest.raises(ConfigError, match="plant.noise_std.roll"):
        PlantSettings(noise_std={"roll": 0.1})
    with pytest.raises(ConfigError, match="plant.noise_seed"):
        PlantSettings(noise_seed=-3)


def test_batch_with_wind_and_noise_equals_single_runs():
    plant = PlantSettings(drag_area=0.008, noise_std={"phi": 0.002, "x": 0.005})
    settings = SimSettings(duration=4.0)
    winds = np.stack(
        [
            wind_series(4.0, mean_speed=s, direction=d, turbulence=True, seed=i)
            for i, (s, d) in enumerate(((1.0, 0.3), (2.5, 2.0), (0.5, -1.0)))
        ]
    )
    runs = [
        Run(Backstepping(), Hover(), plant=PlantSettings(**{**plant.__dict__, "noise_seed": i}))
        for i in range(3)
    ]
    packed = pack_runs(runs)
    P = packed.P.copy()
    P[:, 18] = 0.01  # P_WDT: the series' step
    inputs = BatchInputs(
        P=P,
        C=packed.C,
        R=packed.R,
        y0=packed.y0,
        bounds=packed.bounds,
        wind=winds,
        wind_index=np.array([0, 1, 2]),
    )
    batch = simulate_arrays(inputs, settings=settings)
    for i, run in enumerate(runs):
        single = simulate(
            run.controller, run.reference, plant=run.plant, settings=settings, wind=winds[i]
        )
        assert batch.rmse[i] == pytest.approx(
            np.array([single.metrics()["rmse"][a] for a in ("phi", "theta", "psi", "z", "x", "y")]),
            rel=1e-12,
            abs=1e-15,
        )
    assert len(set(np.round(batch.rmse[:, 4], 12))) == 3  # the runs differ
