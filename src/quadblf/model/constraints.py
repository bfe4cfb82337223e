"""Tracking-error constraints: one specification for the BLF controller and the evaluator.

Section 6 constrains the tracking errors ``e = actual - desired`` of the six
axes (phi, theta, psi, z, x, y) to ``-eps < e < eps`` (symmetric BLF) or, as an
option here, to ``lower < e < upper`` (asymmetric BLF, Tee, Ge & Tay,
Automatica 45(4), 2009). The same :class:`Constraints` object configures the
BLF controller's barriers and measures any controller's run against those
bounds (:func:`constraint_violations`), so the paper's claim "backstepping and
adaptive violate the bounds, BLF does not" is measured, not asserted.

Errors here are **actual - desired** (section 6's sign); the desired roll and
pitch are the controller's own (command-filter outputs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from .._names import AXES, AXIS_UNITS
from ..errors import ConfigError, check_finite

if TYPE_CHECKING:  # pragma: no cover
    from ..results.result import SimResult

__all__ = [
    "Constraints",
    "PAPER_CONSTRAINTS",
    "constraint_violations",
    "bound_fraction",
    "prop1_bound",
    "AXES",
]

UNITS = AXIS_UNITS

Bound = float | tuple[float, float]


def _normalise(name: str, value: Any) -> tuple[float, float]:
    field = f"constraints.{name}"
    if isinstance(value, list | tuple):
        if len(value) != 2:
            raise ConfigError(
                field, value, f"eps > 0 or [lower, upper] with lower < 0 < upper ({UNITS[name]})"
            )
        lo = check_finite(field, value[0])
        hi = check_finite(field, value[1])
        if lo >= hi:
            raise ConfigError(field, value, "[lower, upper] with lower < upper")
        if not (lo < 0.0 < hi):
            raise ConfigError(
                field, value, "[lower, upper] with lower < 0 < upper (e = 0 must be admissible)"
            )
        return lo, hi
    eps = check_finite(field, value)
    if eps <= 0.0:
        raise ConfigError(field, value, f"eps > 0 ({UNITS[name]})")
    return -eps, eps


@dataclass(frozen=True)
class Constraints:
    """Bounds on the tracking errors ``e = actual - desired`` of each axis.

    Each field is either a symmetric bound ``eps > 0`` (``|e| < eps``) or a pair
    ``(lower, upper)`` with ``lower < 0 < upper``. Angles in rad, positions in m.
    Defaults are the paper's section 7.3 values, read as
    ``docs/paper-errata.md#blf-bounds`` explains (the paper lists eps1..eps6
    while its design uses eps1, eps3, ..., eps11):
    ``(phi, theta, psi, z, x, y) = (pi/10, pi/10, pi, 3, 5, 5)``.

    Raises
    ------
    ConfigError
        For ``eps <= 0``, ``lower >= upper`` or a pair that excludes 0.
    """

    phi: Bound = math.pi / 10
    theta: Bound = math.pi / 10
    psi: Bound = math.pi
    z: Bound = 3.0
    x: Bound = 5.0
    y: Bound = 5.0

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = _normalise(f.name, getattr(self, f.name))
            value: Bound = hi if lo == -hi else (lo, hi)
            object.__setattr__(self, f.name, value)

    def bounds(self) -> np.ndarray:
        """``(6, 2)`` array of ``[lower, upper]`` in :data:`AXES` order."""
        return np.array([_normalise(a, getattr(self, a)) for a in AXES])

    def is_symmetric(self, axis: str) -> bool:
        """True if the bound of ``axis`` is a single ``eps``."""
        return not isinstance(getattr(self, axis), tuple)

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping (a number or a ``[lower, upper]`` list per axis)."""
        return {a: list(v) if isinstance(v, tuple) else v for a in AXES for v in [getattr(self, a)]}

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, prefix: str = "constraints") -> Constraints:
        """Build from a mapping; unknown keys raise :class:`ConfigError`."""
        for key, value in data.items():
            if key not in AXES:
                raise ConfigError(f"{prefix}.{key}", value, "an axis among " + ", ".join(AXES))
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
        except ConfigError as exc:  # name the field as the caller's table does
            raise ConfigError(
                exc.field.replace("constraints", prefix, 1), exc.value, exc.allowed
            ) from None


PAPER_CONSTRAINTS = Constraints()
"""The paper's bounds (section 7.3)."""


def _errors(result: SimResult, axis: str) -> np.ndarray:
    # section 6 uses actual - desired
    return -result.tracking_error(axis)


def _ratio(e: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``e / upper`` for e >= 0 and ``e / lower`` for e < 0: 1 on the barrier."""
    return np.where(e >= 0.0, e / hi, e / lo)


def bound_fraction(
    result: SimResult, axis: str, constraints: Constraints = PAPER_CONSTRAINTS
) -> np.ndarray:
    """The error of ``axis`` as a fraction of its bound, per sample: 1 on the barrier.

    ``e / upper`` where ``e = actual - desired >= 0``, ``e / lower`` where it is
    negative, so the value is ``>= 0`` and ``>= 1`` exactly where
    :func:`constraint_violations` counts the error as outside.

    Parameters
    ----------
    result : SimResult
        The run.
    axis : str
        One of :data:`AXES`.
    constraints : Constraints
        The bounds.

    Returns
    -------
    numpy.ndarray
        ``(n_samples,)``, dimensionless.
    """
    lo, hi = constraints.bounds()[AXES.index(axis)]
    return _ratio(_errors(result, axis), lo, hi)


def constraint_violations(
    result: SimResult, constraints: Constraints = PAPER_CONSTRAINTS
) -> dict[str, dict[str, Any]]:
    """Measure a run's tracking errors against constraint bounds, per axis.

    Parameters
    ----------
    result : SimResult
        Any controller's run.
    constraints : Constraints
        Default: the paper's.

    Returns
    -------
    dict
        For each axis in :data:`AXES`: ``count`` (number of excursions: entries
        into the region ``e <= lower`` or ``e >= upper``), ``time_outside`` (s
        spent there), ``first_time`` (s, or None), ``peak_ratio`` (largest
        ``e/upper`` or ``e/lower``; >= 1 means violated) and ``min_margin``
        (``1 - peak_ratio``: the smallest remaining fraction of the barrier).
    """
    out: dict[str, dict[str, Any]] = {}
    b = constraints.bounds()
    t = result.t
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2] if t.size > 1 else 0.0)) if t.size else t
    for i, axis in enumerate(AXES):
        if t.size == 0:
            out[axis] = {
                "count": 0,
                "time_outside": 0.0,
                "first_time": None,
                "peak_ratio": 0.0,
                "min_margin": 1.0,
            }
            continue
        ratio = _ratio(_errors(result, axis), b[i, 0], b[i, 1])
        outside = ratio >= 1.0
        entries = int(np.count_nonzero(outside[1:] & ~outside[:-1]) + (1 if outside[0] else 0))
        peak = float(np.max(ratio))
        out[axis] = {
            "count": entries,
            "time_outside": float(np.sum(dt[outside])),
            "first_time": float(t[np.argmax(outside)]) if outside.any() else None,
            "peak_ratio": peak,
            "min_margin": 1.0 - peak,
        }
    return out


def prop1_bound(result: SimResult, constraints: Constraints = PAPER_CONSTRAINTS) -> dict[str, Any]:
    """Proposition 1's bound ``eps sqrt(1 - exp(-2 V2(0)))`` per axis, next to the observed peak.

    ``V2(0)`` is the BLF's total Lyapunov function at the first sample (the
    ``V2`` diagnostic). For an asymmetric bound the two sides scale alike:
    ``lower`` and ``upper`` times ``sqrt(1 - exp(-2 V2(0)))``.

    Returns
    -------
    dict
        ``V2_0`` and, for each axis, ``bound`` (``[lower, upper]`` scaled),
        ``observed`` (``[min e, max e]``) and ``holds`` (bool).
    """
    if "V2" not in result.diagnostics or result.t.size == 0:
        raise ConfigError("result", "no V2 diagnostic", "a BLF run (Proposition 1 applies to it)")
    v20 = float(result.diagnostics["V2"][0])
    s = math.sqrt(1.0 - math.exp(-2.0 * v20))
    b = constraints.bounds()
    out: dict[str, Any] = {"V2_0": v20, "factor": s}
    for i, axis in enumerate(AXES):
        e = _errors(result, axis)
        lo, hi = b[i, 0] * s, b[i, 1] * s
        out[axis] = {
            "bound": [lo, hi],
            "observed": [float(np.min(e)), float(np.max(e))],
            "holds": bool(np.min(e) >= lo and np.max(e) <= hi),
        }
    return out
