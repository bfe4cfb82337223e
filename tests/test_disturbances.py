"""Wind force and measurement-noise helpers."""

import math

import numpy as np
import pytest
from scipy import stats

from quadblf.disturbances import (
    DEFAULT_DRAG_AREA,
    check_seed,
    drag_acceleration,
    drag_constant,
    normal_from_counter,
    wind_at,
    wind_series,
)
from quadblf.errors import ConfigError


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
