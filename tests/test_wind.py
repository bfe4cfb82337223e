"""Tests of quadblf.model.wind: constant wind, 1-cosine gusts, Dryden turbulence.

Statistical tests use fixed seeds, so they are deterministic; their tolerances
are nevertheless set from the sampling error a correct generator would have
(k standard errors, k stated at each test), so that they would pass for almost
any seed while a wrong variance, correlation time or start-up would fail.
"""

import math

import numpy as np
import pytest
import scipy.linalg

from quadblf.errors import ConfigError
from quadblf.model import wind as W
from quadblf.model.wind import FT, KNOT, W20_LIGHT, ConstantWind, DrydenTurbulence, Gust, WindModel

# Test turbulence: different intensity and correlation time on every axis, so
# that a swapped axis or a wrong filter form shows up.
SIGMA = np.array([1.5, 1.0, 0.5])  # m/s
LENGTH = np.array([20.0, 10.0, 5.0])  # m
V = 10.0  # m/s
T = LENGTH / V  # correlation times L/V = (2, 1, 0.5) s
TURB = DrydenTurbulence(sigma=tuple(SIGMA), length=tuple(LENGTH), airspeed=V)


def rho_theory(tau, axis):
    """Normalised Dryden autocorrelation (MIL-F-8785C) at lags ``tau`` (s)."""
    x = np.abs(np.asarray(tau, dtype=float)) / T[axis]
    if axis == 0:
        return np.exp(-x)
    return (1.0 - 0.5 * x) * np.exp(-x)


def lags(axis, dt, n_corr=60.0):
    """Integer lags -M..M covering ``n_corr`` correlation times."""
    m = int(math.ceil(n_corr * T[axis] / dt))
    return np.arange(-m, m + 1)


def acf(y, kmax):
    """Sample autocorrelation (known zero mean) at lags 0..kmax of each column."""
    n = y.shape[0]
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    f = np.fft.rfft(y, nfft, axis=0)
    r = np.fft.irfft(f * np.conj(f), nfft, axis=0)[: kmax + 1]
    r /= (n - np.arange(kmax + 1))[:, None]
    return r / r[0]


# --------------------------------------------------------------------------
# exact discretisation (deterministic)


@pytest.mark.parametrize("dt", [1e-3, 0.05, 0.5, 3.0])
def test_stationary_covariance_gives_sigma_squared(dt):
    disc = TURB.discretize(dt)
    np.testing.assert_allclose(disc.P, disc.Phi @ disc.P @ disc.Phi.T + disc.Qd, atol=1e-12)
    np.testing.assert_allclose(np.diag(disc.C @ disc.P @ disc.C.T), SIGMA**2, rtol=1e-8)
    # the stationary covariance is that of the continuous system, whatever dt
    A, B, _ = TURB.state_space()
    Pc = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    np.testing.assert_allclose(disc.P, Pc, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(disc.noise_factor @ disc.noise_factor.T, disc.Qd, atol=1e-12)
    np.testing.assert_allclose(disc.P_factor @ disc.P_factor.T, disc.P, atol=1e-12)


def test_continuous_filters_have_the_mil_f_8785c_transfer_functions():
    A, B, C = TURB.state_space()
    s = 1j * np.array([0.0, 0.1, 1.0, 7.0, 50.0])  # rad/s
    for axis in range(3):
        sig, L = SIGMA[axis], LENGTH[axis]
        H = np.array([(C[axis] @ np.linalg.solve(si * np.eye(5) - A, B[:, axis])) for si in s])
        if axis == 0:
            ref = sig * np.sqrt(2 * L / (np.pi * V)) / (1 + L / V * s)
        else:
            ref = (
                sig * np.sqrt(L / (np.pi * V)) * (1 + np.sqrt(3) * L / V * s) / (1 + L / V * s) ** 2
            )
        # the standard's white noise has two-sided density pi; B carries sqrt(pi)
        np.testing.assert_allclose(H, np.sqrt(np.pi) * ref, rtol=1e-12)


@pytest.mark.parametrize("dt", [0.05, 0.7])
def test_discrete_autocovariance_is_exact_at_every_lag(dt):
    # An exact discretisation reproduces R(k dt) for any dt (Euler or a
    # zero-order hold of the noise would not, in particular at dt = 0.7 s > T_w).
    disc = TURB.discretize(dt)
    cov = disc.P @ disc.C.T  # E[x_k y_0^T]
    for k in range(40):
        R = np.diag(disc.C @ cov)
        expect = SIGMA**2 * np.array([rho_theory(k * dt, a) for a in range(3)])
        np.testing.assert_allclose(R, expect, rtol=1e-8, atol=1e-12)
        cov = disc.Phi @ cov


def test_kernel_runs_uncompiled_and_agrees():
    disc = TURB.discretize(0.05)
    rng = np.random.default_rng(11)
    x0 = disc.P_factor @ rng.standard_normal(5)
    xi = rng.standard_normal((199, 5))
    out_jit = np.empty((200, 3))
    out_py = np.empty((200, 3))
    W._filter_kernel(disc.Phi, disc.noise_factor, disc.C, x0, xi, out_jit)
    py = getattr(W._filter_kernel, "py_func", W._filter_kernel)  # NUMBA_DISABLE_JIT=1
    py(disc.Phi, disc.noise_factor, disc.C, x0, xi, out_py)
    np.testing.assert_allclose(out_jit, out_py, rtol=1e-12, atol=1e-14)
    # reference recursion in plain numpy
    x = x0.copy()
    for k in range(200):
        np.testing.assert_allclose(out_py[k], disc.C @ x, rtol=1e-12, atol=1e-14)
        if k < 199:
            x = disc.Phi @ x + disc.noise_factor @ xi[k]


# --------------------------------------------------------------------------
# statistics of sampled series


@pytest.mark.parametrize(("dt", "seed"), [(0.05, 1), (0.5, 2)])
def test_dryden_variance(dt, seed):
    # 1e5 s of data, at a fine and at a coarse step (0.5 s = T_w).
    n = int(round(1e5 / dt))
    y = TURB.sample(np.arange(n) * dt, seed=seed)
    var = np.mean(y**2, axis=0)  # the mean is known to be zero
    for axis in range(3):
        # Gaussian process: Var(var_hat) = 2 sigma^4 / N_eff with the effective
        # number of independent samples N_eff = N / sum_k rho(k dt)^2 (about
        # T_total / T for u and 1.6 T_total / T for v, w: 5e4 .. 3.2e5 here,
        # i.e. a relative standard error of 0.6 % .. 0.25 %). Tolerance: 5 s.e.
        n_eff = n / np.sum(rho_theory(lags(axis, dt) * dt, axis) ** 2)
        rel_se = math.sqrt(2.0 / n_eff)
        assert rel_se < 0.01
        assert var[axis] == pytest.approx(SIGMA[axis] ** 2, rel=5 * rel_se), axis


def bartlett_se(axis, k, dt, n):
    """Asymptotic standard error of the sample autocorrelation at lag k (Bartlett)."""
    m = lags(axis, dt)
    r = rho_theory(m * dt, axis)
    rp = rho_theory((m + k) * dt, axis)
    rm = rho_theory((m - k) * dt, axis)
    rk = rho_theory(k * dt, axis)
    w = np.sum(rp**2 + rm * rp + 2 * rk**2 * r**2 - 4 * rk * r * rp)
    return math.sqrt(w / n)


def test_dryden_autocorrelation_at_lags():
    dt, n = 0.05, 2_000_000  # 1e5 s
    y = TURB.sample(np.arange(n) * dt, seed=5)
    for axis in range(3):
        ks = [int(round(f * T[axis] / dt)) for f in (0.25, 0.5, 1.0, 2.0)]
        rho = acf(y[:, axis : axis + 1], max(ks))[:, 0]
        for k in ks:
            # Tolerance: 5 Bartlett standard errors (0.002 .. 0.006 here)
            se = bartlett_se(axis, k, dt, n)
            assert se < 0.01
            assert abs(rho[k] - rho_theory(k * dt, axis)) < 5 * se, (axis, k)
    # the u and v/w forms differ clearly at one correlation time (0.37 vs 0.18)
    assert rho_theory(T[0], 0) - rho_theory(T[1], 1) > 0.15


def test_dryden_correlation_time():
    # Correlation time = integral of the normalised autocorrelation:
    # L_u / V for u, L / (2 V) for v and w (since int (1 - x/2) e^-x dx = 1/2).
    dt = 0.1
    n_runs, n = 48, 100_000  # 48 independent runs of 1e4 s (>= 5000 T each)
    cut = [int(round(8 * T[a] / dt)) for a in range(3)]  # integrate to 8 T
    rng = np.random.default_rng(7)
    est = np.empty((n_runs, 3))
    for r in range(n_runs):
        y = TURB.sample(np.arange(n) * dt, seed=rng)
        rho = acf(y, max(cut))
        for a in range(3):
            est[r, a] = dt * (np.sum(rho[: cut[a] + 1, a]) - 0.5 * (rho[0, a] + rho[cut[a], a]))
    closed = np.array([T[0], T[1] / 2, T[2] / 2])
    for a in range(3):
        # the same trapezoid sum of the exact autocorrelation: the step dt (error
        # ~ dt^2 |rho'(0)| / 12) and the truncation at 8 T bias the estimator by
        # at most 1.2 % (w, dt = T_w / 5) ...
        k = np.arange(cut[a] + 1)
        rk = rho_theory(k * dt, a)
        expect = dt * (rk.sum() - 0.5 * (rk[0] + rk[-1]))
        assert expect == pytest.approx(closed[a], rel=0.015)
        # ... and the sampling error is measured from the independent runs
        # (relative s.e. of the mean ~0.5-1.2 %). Tolerance: 5 s.e.
        se = est[:, a].std(ddof=1) / math.sqrt(n_runs)
        assert se < 0.015 * closed[a]
        assert abs(est[:, a].mean() - expect) < 5 * se, a


def test_stationary_start_has_no_transient():
    # Variance across many independent short runs, at the first sample and a
    # few steps later, equals sigma^2: no start-up transient. Runs are
    # independent, so the relative s.e. is sqrt(2 / n_runs) = 0.71 %; tolerance
    # 5 s.e. A zero initial state would give 0 at k = 0 and e.g. 1 - e^{-2 dt/T}
    # ~ 10 % of sigma_u^2 at k = 1.
    n_runs, dt = 40_000, 0.05
    t = np.arange(21) * dt
    rng = np.random.default_rng(123)
    ys = np.stack([TURB.sample(t, seed=rng) for _ in range(n_runs)])  # (runs, 21, 3)
    rel_se = math.sqrt(2.0 / n_runs)
    for k in (0, 1, 5, 20):
        var = np.mean(ys[:, k, :] ** 2, axis=0)
        np.testing.assert_allclose(var, SIGMA**2, rtol=5 * rel_se, err_msg=f"k={k}")
    # and the cross-covariance between the first and a later sample is R(k dt)
    k = 10
    cov = np.mean(ys[:, 0, :] * ys[:, k, :], axis=0) / SIGMA**2
    expect = np.array([rho_theory(k * dt, a) for a in range(3)])
    np.testing.assert_allclose(cov, expect, atol=5 * math.sqrt(2.0 / n_runs))


# --------------------------------------------------------------------------
# reproducibility


def test_same_seed_same_series_and_different_seed_differs():
    t = np.arange(2000) * 0.01
    a = TURB.sample(t, seed=42)
    b = TURB.sample(t, seed=42)
    c = TURB.sample(t, seed=43)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # a Generator is advanced: two draws from one Generator differ, but two
    # Generators with the same seed agree
    g = np.random.default_rng(9)
    d1, d2 = TURB.sample(t, seed=g), TURB.sample(t, seed=g)
    assert not np.allclose(d1, d2)
    np.testing.assert_array_equal(d1, TURB.sample(t, seed=np.random.default_rng(9)))
    model = WindModel(turbulence=TURB)
    np.testing.assert_array_equal(model.sample(t, seed=42), a)


def test_no_global_random_state_used():
    t = np.arange(500) * 0.02
    # the legacy global state must not matter
    np.random.seed(0)  # noqa: NPY002
    a = TURB.sample(t, seed=3)
    np.random.seed(1)  # noqa: NPY002
    b = TURB.sample(t, seed=3)
    np.testing.assert_array_equal(a, b)


def test_heading_rotates_the_horizontal_axes():
    t = np.arange(300) * 0.02
    base = TURB.sample(t, seed=4)
    rot = DrydenTurbulence(
        sigma=TURB.sigma, length=TURB.length, airspeed=V, heading=math.pi / 2
    ).sample(t, seed=4)
    np.testing.assert_allclose(rot[:, 0], -base[:, 1], atol=1e-12)
    np.testing.assert_allclose(rot[:, 1], base[:, 0], atol=1e-12)
    np.testing.assert_allclose(rot[:, 2], base[:, 2], atol=1e-12)


def test_single_sample_and_empty_times():
    one = TURB.sample(np.array([3.0]), seed=1)
    assert one.shape == (1, 3) and np.all(np.isfinite(one))
    assert TURB.sample(np.array([]), seed=1).shape == (0, 3)
    assert WindModel(constant=ConstantWind((1, 2, 3))).sample([], seed=0).shape == (0, 3)


# --------------------------------------------------------------------------
# gusts, constant wind, combination


GUST = Gust(start=2.0, duration=1.5, amplitude=(1.0, -0.5, 0.25))


def test_gust_shape():
    A = np.array(GUST.amplitude)
    t = np.linspace(0.0, 5.0, 50_001)  # dt = 1e-4
    v = GUST.evaluate(t)
    outside = (t < GUST.start) | (t > GUST.start + GUST.duration)
    assert np.all(v[outside] == 0.0)
    assert np.all(np.any(v[~outside][1:-1] != 0.0, axis=1))
    # peak A at the midpoint, A/2 at the quarter points
    mid = GUST.start + GUST.duration / 2
    np.testing.assert_allclose(GUST.evaluate(mid)[0], A, rtol=1e-15)
    np.testing.assert_allclose(GUST.evaluate(GUST.start + GUST.duration / 4)[0], A / 2, rtol=1e-12)
    np.testing.assert_allclose(np.max(np.abs(v), axis=0), np.abs(A), rtol=1e-6)
    # continuous (no jump at the window edges): steps bounded by the maximum
    # slope pi |A| / duration times dt
    dt = t[1] - t[0]
    steps = np.max(np.abs(np.diff(v, axis=0)), axis=0)
    assert np.all(steps <= np.pi * np.abs(A) / GUST.duration * dt * (1 + 1e-6))
    np.testing.assert_allclose(
        GUST.evaluate([GUST.start, GUST.start + GUST.duration]), 0.0, atol=1e-15
    )


def test_constant_wind_and_combination_adds():
    t = np.arange(1000) * 0.01
    const = ConstantWind(velocity=(2.0, -1.0, 0.3))
    np.testing.assert_array_equal(const.evaluate(t), np.tile([2.0, -1.0, 0.3], (1000, 1)))
    np.testing.assert_array_equal(WindModel(constant=const).sample(t, seed=0)[-1], [2.0, -1.0, 0.3])
    assert np.all(WindModel().sample(t, seed=0) == 0.0)
    g2 = Gust(start=5.0, duration=2.0, amplitude=(0.0, 0.0, -1.0))
    model = WindModel(constant=const, gusts=[GUST, g2], turbulence=TURB)
    assert model.gusts == (GUST, g2)
    expect = const.evaluate(t) + GUST.evaluate(t) + g2.evaluate(t) + TURB.sample(t, seed=8)
    np.testing.assert_allclose(model.sample(t, seed=8), expect, rtol=1e-14, atol=1e-14)


# --------------------------------------------------------------------------
# MIL-F-8785C low-altitude model


def test_low_altitude_hand_computation():
    # h = 30.48 m = 100 ft, W20 = 10 m/s:
    #   0.177 + 0.000823 * 100 = 0.2593
    #   L_w = 100 ft = 30.48 m
    #   L_u = L_v = 100 / 0.2593^1.2 = 505.17 ft = 153.976 m
    #   sigma_w = 0.1 * 10 = 1.0 m/s,  sigma_u = sigma_v = 1 / 0.2593^0.4 = 1.71585 m/s
    d = DrydenTurbulence.low_altitude(10.0, 30.48, airspeed=4.0)
    assert d.length == pytest.approx((153.976, 153.976, 30.48), rel=2e-5)
    assert d.sigma == pytest.approx((1.71585, 1.71585, 1.0), rel=2e-5)
    assert d.airspeed == 4.0
    assert DrydenTurbulence.low_altitude(10.0, 30.48).airspeed == 10.0  # V defaults to W20


def test_low_altitude_floor_and_default():
    # below 10 ft (3.048 m) the 10 ft values are used
    lo = DrydenTurbulence.low_altitude(5.0, 1.0)
    assert lo == DrydenTurbulence.low_altitude(5.0, 0.0)
    assert lo == DrydenTurbulence.low_altitude(5.0, 10 * FT)
    assert lo.length[2] == pytest.approx(3.048)
    assert DrydenTurbulence.low_altitude(5.0, 4.0).length[2] == pytest.approx(4.0)
    # default: MIL-F-8785C light turbulence (W20 = 15 kt) at 1 m
    assert W20_LIGHT == pytest.approx(15 * KNOT) and KNOT == pytest.approx(0.514444, rel=1e-6)
    default = DrydenTurbulence()
    assert default == DrydenTurbulence.low_altitude(W20_LIGHT, 1.0)
    assert default.sigma == pytest.approx((1.5148, 1.5148, 0.77167), rel=1e-4)
    assert default.length == pytest.approx((23.055, 23.055, 3.048), rel=1e-4)


# --------------------------------------------------------------------------
# validation


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: DrydenTurbulence(sigma=(1.0, -0.1, 1.0)), "wind.turbulence.sigma"),
        (lambda: DrydenTurbulence(sigma=(1.0, 1.0)), "wind.turbulence.sigma"),
        (lambda: DrydenTurbulence(sigma=(1.0, math.nan, 1.0)), "wind.turbulence.sigma"),
        (lambda: DrydenTurbulence(length=(1.0, 0.0, 1.0)), "wind.turbulence.length"),
        (lambda: DrydenTurbulence(length=(1.0, 2.0, 3.0, 4.0)), "wind.turbulence.length"),
        (lambda: DrydenTurbulence(length=(1.0, 2.0, math.inf)), "wind.turbulence.length"),
        (lambda: DrydenTurbulence(airspeed=0.0), "wind.turbulence.airspeed"),
        (lambda: DrydenTurbulence(airspeed=math.nan), "wind.turbulence.airspeed"),
        (lambda: DrydenTurbulence(heading=math.nan), "wind.turbulence.heading"),
        (lambda: DrydenTurbulence.low_altitude(-1.0, 1.0), "wind.turbulence.wind_speed_20ft"),
        (lambda: DrydenTurbulence.low_altitude(0.0, 1.0), "wind.turbulence.airspeed"),
        (lambda: DrydenTurbulence.low_altitude(5.0, 400.0), "wind.turbulence.altitude"),
        (lambda: DrydenTurbulence.low_altitude(5.0, -1.0), "wind.turbulence.altitude"),
        (lambda: ConstantWind(velocity=(1.0, 2.0)), "wind.constant.velocity"),
        (lambda: ConstantWind(velocity=(1.0, math.nan, 0.0)), "wind.constant.velocity"),
        (lambda: ConstantWind(velocity="abc"), "wind.constant.velocity"),
        (lambda: Gust(start=math.nan, duration=1.0, amplitude=(1, 0, 0)), "wind.gust.start"),
        (lambda: Gust(start=0.0, duration=0.0, amplitude=(1, 0, 0)), "wind.gust.duration"),
        (lambda: Gust(start=0.0, duration=1.0, amplitude=(1, 0)), "wind.gust.amplitude"),
        (lambda: Gust(start=0.0, duration=1.0, amplitude=(1, 0, math.nan)), "wind.gust.amplitude"),
        (lambda: WindModel(gusts=[GUST, 3.0]), "wind.gusts[1]"),
        (lambda: WindModel(gusts=GUST), "wind.gusts"),
        (lambda: WindModel(constant=(1.0, 0.0, 0.0)), "wind.constant"),
        (lambda: WindModel(turbulence="light"), "wind.turbulence"),
        (lambda: TURB.discretize(0.0), "wind.dt"),
    ],
)
def test_bad_settings_raise_config_error(make, field):
    with pytest.raises(ConfigError) as err:
        make()
    assert err.value.field == field
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize(
    "t",
    [
        np.array([0.0, 0.1, 0.2, 0.35]),  # non-uniform
        np.array([0.0, 0.1, 0.2]) ** 2,  # non-uniform
        np.array([0.3, 0.2, 0.1]),  # decreasing
        np.array([0.0, 0.0, 0.0]),  # zero step
        np.array([0.0, 0.1, math.nan]),
        np.zeros((3, 2)),
    ],
)
def test_bad_times_raise_config_error(t):
    for sampler in (TURB, WindModel(gusts=(GUST,))):
        with pytest.raises(ConfigError) as err:
            sampler.sample(t, seed=0)
        assert err.value.field == "wind.t"


def test_uniform_times_from_linspace_are_accepted():
    t = np.linspace(1000.0, 1100.0, 1_000_001)  # ulp-level step jitter
    assert WindModel().sample(t, seed=0).shape == (t.size, 3)


@pytest.mark.parametrize("seed", [-1, 1.5, None, True, "x"])
def test_bad_seed_raises_config_error(seed):
    with pytest.raises(ConfigError) as err:
        TURB.sample(np.arange(3) * 0.1, seed=seed)
    assert err.value.field == "wind.seed"
