"""Wind models: constant wind, 1-cosine gusts and Dryden turbulence.

All velocities are in m/s in the simulator's (paper) frame: ``x`` and ``y``
horizontal, **z positive down**, so a positive ``z`` component blows downwards.
The models give the *wind* velocity only; how it enters the dynamics (drag,
relative airspeed) is up to the caller.

Dryden turbulence (MIL-F-8785C)
-------------------------------
The three components are independent stationary Gaussian processes with the
MIL-F-8785C Dryden spectra, realised as the outputs of the shaping filters

.. math::

    H_u(s) = \\sigma_u \\sqrt{\\frac{2 L_u}{\\pi V}} \\frac{1}{1 + \\frac{L_u}{V} s},
    \\qquad
    H_{v,w}(s) = \\sigma \\sqrt{\\frac{L}{\\pi V}}
        \\frac{1 + \\frac{\\sqrt{3} L}{V} s}{\\left(1 + \\frac{L}{V} s\\right)^2},

with the standard's convention ``sigma^2 = int_0^inf |H(j w)|^2 dw``, i.e. a
driving white noise of two-sided spectral density ``pi``. The autocovariances
are ``R_u(tau) = sigma_u^2 exp(-V tau / L_u)`` and
``R_{v,w}(tau) = sigma^2 (1 - V tau / (2 L)) exp(-V tau / L)``.

Each filter is written as a continuous linear system driven by white noise and
discretised *exactly* for the sample step ``dt`` (Van Loan's method): the
samples ``y_k = C x_k`` of ``x_{k+1} = Phi x_k + w_k``, ``w_k ~ N(0, Qd)``,
``Qd = int_0^dt e^{A s} B B^T e^{A^T s} ds`` have exactly the continuous
process's autocovariance at the lags ``k dt``, whatever ``dt`` is. The state
starts from its stationary distribution (discrete Lyapunov equation), so there
is no start-up transient. Randomness comes only from the seed or
:class:`numpy.random.Generator` passed to ``sample``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import scipy.linalg

from .._compile.jit import CACHE
from ..errors import ConfigError, check_finite, check_positive, check_range

__all__ = [
    "FT",
    "KNOT",
    "W20_LIGHT",
    "W20_MODERATE",
    "W20_SEVERE",
    "MIN_ALTITUDE_FT",
    "ConstantWind",
    "Gust",
    "DrydenTurbulence",
    "DiscreteDryden",
    "WindModel",
]

FT = 0.3048  # m per foot
KNOT = 1852.0 / 3600.0  # m/s per knot

# MIL-F-8785C low-altitude wind speed at 20 ft for the three intensity levels (m/s)
W20_LIGHT = 15.0 * KNOT
W20_MODERATE = 30.0 * KNOT
W20_SEVERE = 45.0 * KNOT

#: Altitude floor of :meth:`DrydenTurbulence.low_altitude` (ft): the MIL-F-8785C
#: scale lengths shrink to zero with the altitude (``L_w = h``), which would make
#: the turbulence white; 10 ft (3.048 m) is the floor used in common
#: implementations of the standard.
MIN_ALTITUDE_FT = 10.0
MAX_ALTITUDE_FT = 1000.0  # upper limit of the low-altitude model

Vec3 = tuple[float, float, float]


def _vec3(
    field: str, value: Any, unit: str, *, positive: bool = False, allow_zero: bool = True
) -> Vec3:
    """``value`` as a tuple of three floats, or :class:`ConfigError` naming ``field``."""
    if isinstance(value, str | bytes):
        comps: list[Any] = [value]
    else:
        try:
            comps = list(value)
        except TypeError:
            comps = [value]
    what = "three finite numbers"
    if positive:
        what += " >= 0" if allow_zero else " > 0"
    allowed = f"{what} ({unit})"
    if len(comps) != 3:
        raise ConfigError(field, value, allowed)
    try:
        if positive:
            a, b, c = (check_positive(field, x, allow_zero=allow_zero) for x in comps)
        else:
            a, b, c = (check_finite(field, x) for x in comps)
    except ConfigError:
        raise ConfigError(field, value, allowed) from None
    return (a, b, c)


def _check_times(t: Any) -> tuple[np.ndarray, float | None]:
    """Return ``t`` as a 1-D float array and its uniform step (``None`` if < 2 samples)."""
    try:
        tt = np.asarray(t, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError("wind.t", t, "a 1-D array of finite times (s)") from None
    if tt.ndim == 0:
        tt = tt.reshape(1)
    if tt.ndim != 1 or not np.all(np.isfinite(tt)):
        raise ConfigError("wind.t", t, "a 1-D array of finite times (s)")
    if tt.size < 2:
        return tt, None
    steps = np.diff(tt)
    dt = (tt[-1] - tt[0]) / (tt.size - 1)
    # rounding of e.g. np.linspace / np.arange gives step errors of a few ulp of max |t|
    tol = max(1e-6 * abs(dt), 64.0 * np.finfo(float).eps * float(np.max(np.abs(tt))))
    if not dt > 0 or np.max(np.abs(steps - dt)) > tol:
        raise ConfigError("wind.t", t, "uniformly spaced, strictly increasing times (s)")
    return tt, float(dt)


def _rng(seed: Any) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool) and seed >= 0:
        return np.random.default_rng(int(seed))
    raise ConfigError("wind.seed", seed, "a non-negative int or a numpy.random.Generator")


@dataclass(frozen=True)
class ConstantWind:
    """A steady, uniform wind.

    Parameters
    ----------
    velocity : (3,) m/s
        ``(vx, vy, vz)`` in the simulator frame (z positive down, so ``vz > 0``
        is a downdraft). Default ``(0, 0, 0)``.
    """

    velocity: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "velocity", _vec3("wind.constant.velocity", self.velocity, "m/s"))

    def evaluate(self, t: Any) -> np.ndarray:
        """Wind velocity at times ``t`` (s).

        Parameters
        ----------
        t : float or array_like, shape (n,)
            Times (s).

        Returns
        -------
        ndarray, shape (n, 3)
            ``velocity`` repeated (m/s).
        """
        n = np.atleast_1d(np.asarray(t, dtype=float)).size
        return np.tile(np.asarray(self.velocity, dtype=float), (n, 1))


@dataclass(frozen=True)
class Gust:
    """A discrete "1-cosine" gust (MIL-F-8785C shape, in time).

    ``v(t) = A/2 (1 - cos(2 pi (t - start) / duration))`` for
    ``start <= t <= start + duration`` and 0 otherwise: it rises smoothly from
    zero, peaks at ``A`` at the midpoint and returns to zero (continuous, with a
    continuous first derivative).

    Parameters
    ----------
    start : float
        Onset time (s).
    duration : float
        Length of the gust (s), > 0.
    amplitude : (3,) m/s
        Peak velocity ``A = (ax, ay, az)`` in the simulator frame (z positive down).
    """

    start: float
    duration: float
    amplitude: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", check_finite("wind.gust.start", self.start))
        object.__setattr__(
            self, "duration", check_positive("wind.gust.duration", self.duration, "s")
        )
        object.__setattr__(self, "amplitude", _vec3("wind.gust.amplitude", self.amplitude, "m/s"))

    def evaluate(self, t: Any) -> np.ndarray:
        """Gust velocity at times ``t`` (s).

        Parameters
        ----------
        t : float or array_like, shape (n,)
            Times (s); need not be uniformly spaced.

        Returns
        -------
        ndarray, shape (n, 3)
            Wind velocity (m/s).
        """
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        phase = (tt - self.start) / self.duration
        inside = (phase >= 0.0) & (phase <= 1.0)
        shape = np.where(inside, 0.5 * (1.0 - np.cos(2.0 * math.pi * phase)), 0.0)
        return shape[:, None] * np.asarray(self.amplitude, dtype=float)[None, :]


def _low_altitude_params(wind_speed_20ft: float, altitude: float) -> tuple[Vec3, Vec3, float]:
    """MIL-F-8785C low-altitude intensities (m/s), scale lengths (m) and the used h (ft)."""
    h = max(altitude / FT, MIN_ALTITUDE_FT)  # ft
    d = 0.177 + 0.000823 * h
    sigma_w = 0.1 * wind_speed_20ft  # units of W20 (m/s)
    sigma_uv = sigma_w / d**0.4
    l_uv = h / d**1.2 * FT  # ft -> m
    l_w = h * FT
    return (sigma_uv, sigma_uv, sigma_w), (l_uv, l_uv, l_w), h


# Default: MIL-F-8785C "light" turbulence (W20 = 15 kt) at the Mambo's ~1 m flight
# height (floored to 10 ft), advected past the vehicle at V = W20.
_DEFAULT_SIGMA, _DEFAULT_LENGTH, _ = _low_altitude_params(W20_LIGHT, 1.0)
_DEFAULT_AIRSPEED = W20_LIGHT


@dataclass(frozen=True)
class DiscreteDryden:
    """Exact discrete-time form of :class:`DrydenTurbulence` for one step ``dt``.

    The five filter states are ``[u, v1, v2, w1, w2]`` (block diagonal).

    Attributes
    ----------
    dt : float
        Sample step (s).
    Phi : ndarray, shape (5, 5)
        State transition ``e^{A dt}``.
    Qd : ndarray, shape (5, 5)
        Covariance of the state noise ``w_k`` over one step.
    noise_factor : ndarray, shape (5, 5)
        ``S`` with ``S S^T = Qd`` (``w_k = S xi_k``, ``xi_k ~ N(0, I)``).
    P : ndarray, shape (5, 5)
        Stationary state covariance, ``P = Phi P Phi^T + Qd``.
    P_factor : ndarray, shape (5, 5)
        ``S0`` with ``S0 S0^T = P`` (initial state ``x_0 = S0 xi``).
    C : ndarray, shape (3, 5)
        Output matrix to the simulator-frame ``(x, y, z)`` components (m/s),
        including the rotation by ``heading``.
    """

    dt: float
    Phi: np.ndarray
    Qd: np.ndarray
    noise_factor: np.ndarray
    P: np.ndarray
    P_factor: np.ndarray
    C: np.ndarray


def _psd_factor(M: np.ndarray) -> np.ndarray:
    """A square root ``S`` with ``S S^T = M`` of a symmetric PSD matrix (robust to rank loss)."""
    lam, U = np.linalg.eigh(0.5 * (M + M.T))
    return U * np.sqrt(np.clip(lam, 0.0, None))[None, :]


def _van_loan(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``Phi = e^{A dt}`` and ``Qd = int_0^dt e^{A s} B B^T e^{A^T s} ds``."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = B @ B.T
    M[n:, n:] = A.T
    F = scipy.linalg.expm(M * dt)
    Phi = F[n:, n:].T
    Qd = Phi @ F[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


@functools.lru_cache(maxsize=256)
def _discretize_cached(turb: DrydenTurbulence, dt: float) -> DiscreteDryden:
    n = 5
    A = np.zeros((n, n))
    B = np.zeros((n, 3))
    Cf = np.zeros((3, n))  # to the turbulence axes (u, v, w)
    blocks = [(0, 1), (1, 3), (3, 5)]
    for axis, (i0, i1) in enumerate(blocks):
        a, b, c = turb._axis_state_space(axis)
        A[i0:i1, i0:i1] = a
        B[i0:i1, axis : axis + 1] = b
        Cf[axis, i0:i1] = c
    Phi = np.zeros((n, n))
    Qd = np.zeros((n, n))
    for axis, (i0, i1) in enumerate(blocks):
        Phi[i0:i1, i0:i1], Qd[i0:i1, i0:i1] = _van_loan(
            A[i0:i1, i0:i1], B[i0:i1, axis : axis + 1], dt
        )
    P = scipy.linalg.solve_discrete_lyapunov(Phi, Qd)
    P = 0.5 * (P + P.T)
    ch, sh = math.cos(turb.heading), math.sin(turb.heading)
    R = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
    arrays = {
        "Phi": Phi,
        "Qd": Qd,
        "noise_factor": _psd_factor(Qd),
        "P": P,
        "P_factor": _psd_factor(P),
        "C": R @ Cf,
    }
    for v in arrays.values():
        v.flags.writeable = False  # shared through the cache
    return DiscreteDryden(dt=dt, **arrays)


@numba.njit(cache=CACHE)
def _filter_kernel(
    phi: np.ndarray,
    s: np.ndarray,
    c: np.ndarray,
    x0: np.ndarray,
    xi: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """``out[k] = C x_k`` with ``x_{k+1} = Phi x_k + S xi[k]``, ``x_0 = x0``.

    ``xi`` (standard normals) has shape ``(n - 1, m)`` and ``out`` shape ``(n, p)``.
    """
    n = out.shape[0]
    p = out.shape[1]
    m = x0.shape[0]
    x = x0.copy()
    xn = np.empty(m)
    for k in range(n):
        for i in range(p):
            acc = 0.0
            for j in range(m):
                acc += c[i, j] * x[j]
            out[k, i] = acc
        if k + 1 < n:
            for i in range(m):
                acc = 0.0
                for j in range(m):
                    acc += phi[i, j] * x[j] + s[i, j] * xi[k, j]
                xn[i] = acc
            for i in range(m):
                x[i] = xn[i]


@dataclass(frozen=True)
class DrydenTurbulence:
    """Dryden turbulence, MIL-F-8785C form (see the module docstring).

    The turbulence axes ``(u, v, w)`` are the simulator's ``(x, y, z)`` rotated
    by ``heading`` about z: ``u`` (longitudinal) points along the azimuth
    ``heading`` in the horizontal plane, ``w`` is vertical (positive down). For
    the low-altitude model ``u`` should point along the mean wind.

    Parameters
    ----------
    sigma : (3,) m/s
        RMS intensities ``(sigma_u, sigma_v, sigma_w)``, each >= 0 (0 switches
        a component off).
    length : (3,) m
        Scale lengths ``(L_u, L_v, L_w)``, each > 0.
    airspeed : float
        Speed ``V`` (m/s, > 0) at which the frozen turbulence field is carried
        past the vehicle (Taylor's hypothesis); for a hovering quadrotor this is
        the mean wind speed. The correlation times are ``L/V``.
    heading : float
        Azimuth of the ``u`` axis from x towards y (rad). Default 0.

    Notes
    -----
    The defaults are ``DrydenTurbulence.low_altitude(W20_LIGHT, 1.0)``: the
    MIL-F-8785C *light* level (wind speed 15 kt = 7.72 m/s at 20 ft) at the
    Mambo's ~1 m flight height, which the model floors to 10 ft, giving
    ``sigma ~ (1.515, 1.515, 0.772) m/s``, ``length ~ (23.05, 23.05, 3.048) m``
    and ``airspeed = 7.72 m/s`` (correlation times ~3.0 s horizontally, 0.40 s
    vertically). It is the lightest level the standard defines, but a strong
    disturbance for a 63 g vehicle; for gentle (e.g. indoor) air use
    ``low_altitude`` with a smaller 20 ft wind speed.
    """

    sigma: Vec3 = _DEFAULT_SIGMA
    length: Vec3 = _DEFAULT_LENGTH
    airspeed: float = _DEFAULT_AIRSPEED
    heading: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "sigma", _vec3("wind.turbulence.sigma", self.sigma, "m/s", positive=True)
        )
        object.__setattr__(
            self,
            "length",
            _vec3("wind.turbulence.length", self.length, "m", positive=True, allow_zero=False),
        )
        object.__setattr__(
            self, "airspeed", check_positive("wind.turbulence.airspeed", self.airspeed, "m/s")
        )
        object.__setattr__(self, "heading", check_finite("wind.turbulence.heading", self.heading))

    @classmethod
    def low_altitude(
        cls,
        wind_speed_20ft: float,
        altitude: float,
        *,
        airspeed: float | None = None,
        heading: float = 0.0,
    ) -> DrydenTurbulence:
        """MIL-F-8785C low-altitude (h < 1000 ft) intensities and scale lengths.

        With ``h`` the altitude in **feet** (floored to ``MIN_ALTITUDE_FT`` = 10 ft)
        and ``W20`` the wind speed at 20 ft:

        * ``L_w = h``, ``L_u = L_v = h / (0.177 + 0.000823 h)^1.2`` (ft, then
          converted to m);
        * ``sigma_w = 0.1 W20``,
          ``sigma_u / sigma_w = sigma_v / sigma_w = 1 / (0.177 + 0.000823 h)^0.4``
          (the intensities have the units of ``W20``, here m/s).

        Parameters
        ----------
        wind_speed_20ft : float
            ``W20`` (m/s), >= 0. MIL-F-8785C levels: light 15 kt
            (``W20_LIGHT``), moderate 30 kt, severe 45 kt.
        altitude : float
            Height above ground (m), in ``[0, 304.8]`` (1000 ft); values below
            3.048 m (10 ft) use 10 ft.
        airspeed : float, optional
            ``V`` (m/s). Default: ``wind_speed_20ft`` (a hovering vehicle, the
            turbulence carried by the mean wind), which must then be > 0.
        heading : float
            Azimuth of the ``u`` axis (rad), i.e. the mean-wind direction.

        Returns
        -------
        DrydenTurbulence
        """
        w20 = check_positive(
            "wind.turbulence.wind_speed_20ft", wind_speed_20ft, "m/s", allow_zero=True
        )
        h_m = check_range(
            "wind.turbulence.altitude",
            altitude,
            0.0,
            MAX_ALTITUDE_FT * FT,
            "m",
            high_open=True,
        )
        sigma, length, _ = _low_altitude_params(w20, h_m)
        v = w20 if airspeed is None else airspeed
        return cls(sigma=sigma, length=length, airspeed=v, heading=heading)

    def _axis_state_space(self, axis: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C)`` of one shaping filter, driven by unit-intensity white noise.

        The standard's noise of two-sided density ``pi`` is folded into ``B``
        (factor ``sqrt(pi)``). ``u``: ``T x' = -x + sqrt(pi) eta``,
        ``y = K x``. ``v``/``w`` (relative degree 1, so no feed-through): two
        cascaded lags ``T x1' = -x1 + sqrt(pi) eta``, ``T x2' = -x2 + x1`` and
        ``y = K (x2 + sqrt(3) T x2') = K (sqrt(3) x1 + (1 - sqrt(3)) x2)``,
        which is ``K (1 + sqrt(3) T s) / (1 + T s)^2``. ``T = L / V``.
        """
        sig = self.sigma[axis]
        L = self.length[axis]
        V = self.airspeed
        T = L / V
        rp = math.sqrt(math.pi)
        if axis == 0:
            K = sig * math.sqrt(2.0 * L / (math.pi * V))
            return np.array([[-1.0 / T]]), np.array([[rp / T]]), np.array([K])
        K = sig * math.sqrt(L / (math.pi * V))
        s3 = math.sqrt(3.0)
        A = np.array([[-1.0 / T, 0.0], [1.0 / T, -1.0 / T]])
        B = np.array([[rp / T], [0.0]])
        return A, B, np.array([K * s3, K * (1.0 - s3)])

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous-time shaping filters as one block-diagonal system.

        Returns
        -------
        A : ndarray, shape (5, 5)
            States ``[u, v1, v2, w1, w2]``.
        B : ndarray, shape (5, 3)
            Input from three independent unit-intensity white noises
            (``E[eta(t) eta(s)^T] = I delta(t - s)``).
        C : ndarray, shape (3, 5)
            Output to the turbulence axes ``(u, v, w)`` (m/s); ``D = 0``.
        """
        A = np.zeros((5, 5))
        B = np.zeros((5, 3))
        C = np.zeros((3, 5))
        for axis, (i0, i1) in enumerate([(0, 1), (1, 3), (3, 5)]):
            a, b, c = self._axis_state_space(axis)
            A[i0:i1, i0:i1] = a
            B[i0:i1, axis : axis + 1] = b
            C[axis, i0:i1] = c
        return A, B, C

    def discretize(self, dt: float) -> DiscreteDryden:
        """Exact discretisation for the step ``dt`` (cached).

        Parameters
        ----------
        dt : float
            Sample step (s), > 0.

        Returns
        -------
        DiscreteDryden
            Read-only matrices; see its docstring.
        """
        return _discretize_cached(self, check_positive("wind.dt", dt, "s"))

    def sample(self, t: Any, *, seed: int | np.random.Generator) -> np.ndarray:
        """A realisation of the turbulence at uniformly spaced times.

        Parameters
        ----------
        t : array_like, shape (n,)
            Uniformly spaced, increasing times (s).
        seed : int or numpy.random.Generator
            Source of randomness; the same int gives the same series. A
            Generator is advanced (``5 n`` standard normals are drawn).

        Returns
        -------
        ndarray, shape (n, 3)
            Turbulence velocity in the simulator frame (m/s), stationary from
            the first sample.
        """
        tt, dt = _check_times(t)
        rng = _rng(seed)
        n = tt.size
        if n == 0:
            return np.empty((0, 3))
        # The stationary covariance does not depend on dt; with a single sample
        # any step serves, so use the shortest correlation time.
        disc = self.discretize(dt if dt is not None else min(self.length) / self.airspeed)
        x0 = disc.P_factor @ rng.standard_normal(5)
        xi = rng.standard_normal((n - 1, 5))
        out = np.empty((n, 3))
        _filter_kernel(disc.Phi, disc.noise_factor, disc.C, x0, xi, out)
        return out


@dataclass(frozen=True)
class WindModel:
    """Sum of an optional constant wind, any number of gusts and optional turbulence.

    Parameters
    ----------
    constant : ConstantWind, optional
    gusts : sequence of Gust
        Stored as a tuple.
    turbulence : DrydenTurbulence, optional
    """

    constant: ConstantWind | None = None
    gusts: tuple[Gust, ...] = ()
    turbulence: DrydenTurbulence | None = None

    def __post_init__(self) -> None:
        if self.constant is not None and not isinstance(self.constant, ConstantWind):
            raise ConfigError("wind.constant", self.constant, "a ConstantWind or None")
        if self.turbulence is not None and not isinstance(self.turbulence, DrydenTurbulence):
            raise ConfigError("wind.turbulence", self.turbulence, "a DrydenTurbulence or None")
        if isinstance(self.gusts, Gust) or not isinstance(self.gusts, Iterable):
            raise ConfigError("wind.gusts", self.gusts, "a sequence of Gust")
        gusts = tuple(self.gusts)
        for i, g in enumerate(gusts):
            if not isinstance(g, Gust):
                raise ConfigError(f"wind.gusts[{i}]", g, "a Gust")
        object.__setattr__(self, "gusts", gusts)

    def sample(self, t: Any, *, seed: int | np.random.Generator) -> np.ndarray:
        """Wind velocity at uniformly spaced times.

        Parameters
        ----------
        t : array_like, shape (n,)
            Uniformly spaced, increasing times (s).
        seed : int or numpy.random.Generator
            Randomness for the turbulence (unused without it, but still checked).

        Returns
        -------
        ndarray, shape (n, 3)
            ``constant + sum(gusts) + turbulence`` (m/s), simulator frame, z down.
        """
        tt, _ = _check_times(t)
        rng = _rng(seed)
        out = np.zeros((tt.size, 3))
        if self.constant is not None:
            out += self.constant.evaluate(tt)
        for g in self.gusts:
            out += g.evaluate(tt)
        if self.turbulence is not None and tt.size:
            out += self.turbulence.sample(tt, seed=rng)
        return out
