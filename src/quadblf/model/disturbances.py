"""Disturbances that reach the simulated plant: wind force and measurement noise.

**Wind force.** The wind velocity ``v_w(t)`` (paper frame, z down; from
:mod:`quadblf.model.wind`) acts on the body through quadratic drag on the relative
air velocity,

    F = 1/2 rho C_D A |v_w - v| (v_w - v),

with ``v`` the body's velocity (``x', y', z'``). ``C_D A`` (the *drag area*,
m^2) is an assumption: the Mambo is about 18 cm across and 4 cm high, so its
frontal area is about 0.007 m^2; with ``C_D`` near 1.1 we take
``C_D A = 0.008 m^2`` as the default. The force enters ``x'', y'', z''`` as
``F/m``; the model has no aerodynamic torque. The wind is sampled on a uniform
grid (``dt_w``, default 10 ms) and interpolated linearly in time inside the
compiled loop.

**Measurement noise.** At each controller sample the controller sees
``x + sigma * n`` with independent standard normal ``n``. The normals come from
a counter-based generator (SplitMix64 of the run's seed, the step index and the
state index, then Box-Muller), so they depend only on ``(seed, step, state)``:
not on threads, chunking or the order runs are computed in. Each pair of
states (0-1, 2-3, ...) shares one Box-Muller draw (its cosine and sine halves,
which are independent).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import _layout as L
from .._compile.jit import kernel
from ..errors import ConfigError
from .parameters import MAMBO_RHO
from .wind import DrydenTurbulence, Gust, WindModel

__all__ = [
    "DEFAULT_DRAG_AREA",
    "WIND_DT",
    "wind_series",
    "wind_at",
    "drag_acceleration",
    "normal_from_counter",
    "drag_constant",
]

DEFAULT_DRAG_AREA = 0.008
"""``C_D A`` of the Mambo in m^2 (an assumption, see the module docstring)."""
WIND_DT = 0.01
"""Sample step of wind series (s)."""

jit = kernel


def drag_constant(drag_area: float = DEFAULT_DRAG_AREA, rho: float = MAMBO_RHO) -> float:
    """``1/2 rho C_D A`` in kg/m."""
    return 0.5 * rho * drag_area


MIN_TURBULENCE_SPEED = 1e-6
"""Slowest mean wind (m/s) that carries Dryden turbulence in :func:`wind_series`
(whose intensity is then 1e-7 m/s); below it the turbulence is left out, as at zero."""


def wind_series(
    duration: float,
    *,
    mean_speed: float = 0.0,
    direction: float = 0.0,
    turbulence: bool = False,
    gust_amplitude: float = 0.0,
    gust_start: float = 10.0,
    gust_duration: float = 2.0,
    seed: int = 0,
    altitude: float = 1.0,
    dt: float = WIND_DT,
) -> np.ndarray:
    """Wind velocity samples ``(n, 3)`` (m/s, paper frame) on ``t = 0, dt, ..., >= duration``.

    Parameters
    ----------
    mean_speed, direction : float
        Horizontal mean wind (m/s) and the direction it blows toward (rad from +x).
    turbulence : bool
        Add Dryden turbulence (MIL-F-8785C low altitude) whose 20-ft wind
        speed is ``mean_speed`` and whose along-wind axis is ``direction``
        (none if ``mean_speed`` is below :data:`MIN_TURBULENCE_SPEED`: the
        Dryden intensities are a tenth of it, and its filters, advected at
        that speed, cannot be discretised below about 1e-13 m/s).
    gust_amplitude, gust_start, gust_duration : float
        A 1-cosine gust along ``direction`` (m/s, s, s).
    seed : int
        Seed of the turbulence.
    altitude : float
        Height for the turbulence scale lengths (m); floored by the standard's
        model at 10 ft.
    """
    n = int(math.ceil(duration / dt)) + 2
    t = np.arange(n) * dt
    c, s = math.cos(direction), math.sin(direction)
    gusts: tuple[Gust, ...] = ()
    if gust_amplitude > 0.0:
        gusts = (
            Gust(
                start=gust_start,
                duration=gust_duration,
                amplitude=(gust_amplitude * c, gust_amplitude * s, 0.0),
            ),
        )
    turb = None
    if turbulence and mean_speed >= MIN_TURBULENCE_SPEED:
        turb = DrydenTurbulence.low_altitude(mean_speed, altitude, heading=direction)
    from .wind import ConstantWind

    model = WindModel(
        constant=ConstantWind(velocity=(mean_speed * c, mean_speed * s, 0.0)),
        gusts=gusts,
        turbulence=turb,
    )
    return np.ascontiguousarray(model.sample(t, seed=int(seed)))


@jit
def wind_at(W: np.ndarray, dt_w: float, t: float) -> tuple:
    """Linear interpolation of the wind samples ``W`` (n, 3) at time ``t`` (held after the end)."""
    n = W.shape[0]
    if n == 1 or dt_w <= 0.0:
        return W[0, 0], W[0, 1], W[0, 2]
    s = t / dt_w
    k = int(math.floor(s))
    if k < 0:
        return W[0, 0], W[0, 1], W[0, 2]
    if k >= n - 1:
        return W[n - 1, 0], W[n - 1, 1], W[n - 1, 2]
    a = s - k
    return (
        W[k, 0] + a * (W[k + 1, 0] - W[k, 0]),
        W[k, 1] + a * (W[k + 1, 1] - W[k, 1]),
        W[k, 2] + a * (W[k + 1, 2] - W[k, 2]),
    )


@jit
def drag_acceleration(
    kd_over_m: float, wx: float, wy: float, wz: float, vx: float, vy: float, vz: float
) -> tuple:
    """Drag acceleration ``(k_d/m) |v_w - v| (v_w - v)`` (m/s^2), ``k_d = rho C_D A / 2``."""
    rx = wx - vx
    ry = wy - vy
    rz = wz - vz
    mag = math.sqrt(rx * rx + ry * ry + rz * rz)
    return kd_over_m * mag * rx, kd_over_m * mag * ry, kd_over_m * mag * rz


@jit
def _splitmix64(z: np.uint64) -> np.uint64:
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@jit
def _uniform(seed: np.uint64, counter: np.uint64) -> float:
    """A uniform in (0, 1) from 53 bits of SplitMix64 at ``seed * gamma + counter``."""
    h = _splitmix64(seed * np.uint64(0xD1B54A32D192ED03) + counter)
    return ((h >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@jit
def normal_pair_from_counter(seed: int, k: int, p: int) -> tuple:
    """Two independent standard normals that depend only on ``(seed, k, p)`` (Box-Muller)."""
    s = np.uint64(seed)
    c = np.uint64(k) * np.uint64(16) + np.uint64(p) * np.uint64(2)
    u1 = _uniform(s, c)
    u2 = _uniform(s, c + np.uint64(1))
    rad = math.sqrt(-2.0 * math.log(u1))
    ang = 2.0 * math.pi * u2
    return rad * math.cos(ang), rad * math.sin(ang)


@jit
def normal_from_counter(seed: int, k: int, i: int) -> float:
    """The standard normal of state ``i`` at step ``k``: one of the pair ``i // 2``."""
    a, b = normal_pair_from_counter(seed, k, i // 2)
    return a if i % 2 == 0 else b


def check_seed(field: str, seed: Any) -> int:
    """A seed usable by :func:`normal_from_counter` (an integer in [0, 2^62))."""
    if (
        isinstance(seed, bool)
        or not isinstance(seed, int | np.integer)
        or not 0 <= int(seed) < 2**62
    ):
        raise ConfigError(field, seed, "an integer in [0, 2**62)")
    return int(seed)


@jit
def add_wind_drag(t: float, y: np.ndarray, P: np.ndarray, wind: np.ndarray, dy: np.ndarray) -> None:
    """Add the drag acceleration of the run's wind (and of still air) to ``dy``.

    ``y``, ``dy``: plant state and its derivative (paper order: z', x', y' in
    slots 7, 9, 11); ``wind``: the run's wind samples ``(n, 3)`` every
    ``P[P_WDT]`` s (still air when ``P[P_WDT] = 0``). Nothing happens when
    ``P[P_DRAG] = 0``.
    """
    kd = P[L.P_DRAG]
    if kd == 0.0:
        return
    wx = 0.0
    wy = 0.0
    wz = 0.0
    if P[L.P_WDT] > 0.0:
        wx, wy, wz = wind_at(wind, P[L.P_WDT], t)
    ax, ay, az = drag_acceleration(kd / P[L.P_M], wx, wy, wz, y[9], y[11], y[7])
    dy[9] += ax
    dy[11] += ay
    dy[7] += az


@jit
def add_measurement_noise(P: np.ndarray, k: int, x: np.ndarray, noise: np.ndarray) -> None:
    """Draw the noise of step ``k`` into ``noise`` (12,) and add it to ``x`` (paper form)."""
    seed = int(P[L.P_NSEED])
    for p in range(L.NX // 2):
        s0 = P[L.P_NOISE + 2 * p]
        s1 = P[L.P_NOISE + 2 * p + 1]
        n0 = 0.0
        n1 = 0.0
        if s0 > 0.0 or s1 > 0.0:
            a, b = normal_pair_from_counter(seed, k, p)
            n0 = s0 * a
            n1 = s1 * b
        noise[2 * p] = n0
        noise[2 * p + 1] = n1
        x[2 * p] += n0
        x[2 * p + 1] += n1


@jit
def noise_active(P: np.ndarray) -> bool:
    """True if any measurement-noise standard deviation is positive."""
    for i in range(L.NX):
        if P[L.P_NOISE + i] > 0.0:
            return True
    return False
