"""Performance metrics of a run, as plain functions with keyword thresholds.

Errors are ``desired - actual``. Positions are in m and angles in **degrees**
where the paper's Table II reports them (``rmse``, ``max_abs_error``); the
desired roll and pitch are the controller's (command-filter outputs).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .._names import ANGLE_AXES, AXES
from ..errors import ConfigError
from ..model.constraints import PAPER_CONSTRAINTS, Constraints, constraint_violations, prop1_bound

if TYPE_CHECKING:  # pragma: no cover
    from .result import SimResult

__all__ = [
    "ANGLE_AXES",
    "tracking_verdict",
    "TRACKING_VERDICTS",
    "rmse",
    "max_abs_error",
    "thrust_peak",
    "thrust_final",
    "thrust_steady",
    "control_effort",
    "saturation_fraction",
    "convergence_time",
    "guard_fractions",
    "summary",
]


def _window_mask(result: SimResult, window: tuple[float, float] | None) -> np.ndarray:
    if window is None:
        return np.ones(result.t.size, dtype=bool)
    t0, t1 = window
    if not (math.isfinite(t0) and math.isfinite(t1)) or t1 < t0:
        raise ConfigError("window", window, "(t0, t1) with finite t0 <= t1 (s)")
    mask = (result.t >= t0) & (result.t <= t1)
    if not mask.any():
        raise ConfigError(
            "window", window, f"an interval that contains samples in [0, {result.t_end}]"
        )
    return mask


def _scaled_error(result: SimResult, axis: str) -> np.ndarray:
    e = result.tracking_error(axis)
    return np.degrees(e) if axis in ANGLE_AXES else e


def rmse(
    result: SimResult, *, axes: tuple[str, ...] = AXES, window: tuple[float, float] | None = None
) -> dict[str, float]:
    """Root-mean-square tracking error per axis, as in Table II.

    Parameters
    ----------
    result : SimResult
    axes : tuple of str
        Among ``x, y, z`` (m) and ``phi, theta, psi`` (deg).
    window : (t0, t1), optional
        Time interval (s); default the whole run.

    Returns
    -------
    dict
        Axis name to RMSE (m or deg).
    """
    mask = _window_mask(result, window)
    return {a: float(np.sqrt(np.mean(_scaled_error(result, a)[mask] ** 2))) for a in axes}


def max_abs_error(
    result: SimResult, *, axes: tuple[str, ...] = AXES, window: tuple[float, float] | None = None
) -> dict[str, float]:
    """Largest absolute tracking error per axis (m or deg)."""
    mask = _window_mask(result, window)
    return {a: float(np.max(np.abs(_scaled_error(result, a)[mask]))) for a in axes}


def thrust_peak(result: SimResult, *, window: tuple[float, float] | None = None) -> float:
    """Largest commanded heave force U1 (N)."""
    return float(np.max(result.u[_window_mask(result, window), 0]))


def thrust_final(result: SimResult) -> float:
    """Commanded U1 at the last sample (N)."""
    return float(result.u[-1, 0])


def thrust_steady(result: SimResult, *, last: float = 1.0) -> float:
    """Mean commanded U1 over the final ``last`` seconds of the run (N)."""
    if not last > 0:
        raise ConfigError("last", last, "> 0 (s)")
    mask = result.t >= result.t[-1] - last
    return float(np.mean(result.u[mask, 0]))


def control_effort(result: SimResult) -> float:
    """``integral of ||u||^2 dt`` over the run for the commanded ``[U1..U4]``.

    A rectangle rule, exact for the zero-order-held input when every step is
    recorded (U1 in N dominates; torques in N m are orders smaller).
    """
    if result.t.size < 2:
        return 0.0
    dt = np.diff(result.t)
    return float(np.sum(np.sum(result.u[:-1] ** 2, axis=1) * dt))


def saturation_fraction(result: SimResult) -> float:
    """Fraction of samples in which any rotor's commanded speed is outside its limits.

    Counted whether or not saturation is applied to the plant, so it also
    tells how far a paper (unsaturated) run is from what a Mambo could do.
    """
    return float(np.mean(result.rotor_out_of_range.any(axis=1)))


def convergence_time(
    result: SimResult,
    *,
    tol: float = 0.05,
    axes: tuple[str, ...] = ("x", "y", "z"),
    after: float = 0.0,
) -> float | None:
    """Time after which the position error norm stays below ``tol``.

    Parameters
    ----------
    tol : float
        Tolerance on ``||(e_x, e_y, e_z)||`` (m) over ``axes``.
    axes : tuple of str
        Position axes included.
    after : float
        Only consider samples with ``t >= after`` (s), e.g. the time of a
        reference jump.

    Returns
    -------
    float or None
        The first time from which the error stays below ``tol`` to the end,
        measured from ``t = 0``; ``None`` if it is above ``tol`` at the end.
    """
    if not tol > 0:
        raise ConfigError("tol", tol, "> 0 (m)")
    mask = result.t >= after
    t = result.t[mask]
    if t.size == 0:
        return None
    err = np.sqrt(sum(result.tracking_error(a)[mask] ** 2 for a in axes))
    above = np.nonzero(err >= tol)[0]
    if above.size == 0:
        return float(t[0])
    last = above[-1]
    if last == t.size - 1:
        return None
    return float(t[last + 1])


def guard_fractions(result: SimResult) -> dict[str, float]:
    """Fraction of samples in which the thrust floor or the tilt-command limit acted."""
    out: dict[str, float] = {}
    for name in ("thrust_guard", "tilt_limited"):
        if name in result.diagnostics:
            out[name] = float(np.mean(result.diagnostics[name] > 0))
    return out


TRACKING_WINDOW = 0.2
"""The tracking verdict looks at the last fifth of the run."""
DIVERGED_ERROR = 2.0
"""A position error above this (m, any axis, any time) is a diverged run."""
TRACKING_VERDICTS = ("converged", "not_converged", "diverged")


def tracking_verdict(
    status: str,
    t_end: float,
    convergence_time: float | None,
    max_position_error: float,
) -> str:
    """Whether a run tracked its reference: ``converged``, ``not_converged`` or ``diverged``.

    ``diverged``: the run ended early because the state became non-finite or
    reached the tilt limit, or a position error exceeded
    :data:`DIVERGED_ERROR` = 2 m at any time. ``converged``: the run completed
    and the position error norm stayed below the convergence tolerance over
    the last :data:`TRACKING_WINDOW` (a fifth) of the run, i.e. its
    convergence time is at most ``0.8 t_end``. ``not_converged``: anything
    else (a completed run still off its reference, or a run that left a
    barrier).

    Parameters
    ----------
    status : str
        ``Status.value`` of the run.
    t_end : float
        Time the run ended (s).
    convergence_time : float or None
        First time after which the position error norm stays below the
        tolerance (None or NaN: never).
    max_position_error : float
        Largest |x|, |y| or |z| tracking error over the run (m).
    """
    if status in ("non_finite", "tilt_limit") or not max_position_error <= DIVERGED_ERROR:
        return "diverged"
    ct = convergence_time
    if status == "completed" and ct is not None and ct <= (1.0 - TRACKING_WINDOW) * t_end:
        return "converged"
    return "not_converged"


def summary(
    result: SimResult,
    *,
    window: tuple[float, float] | None = None,
    tol: float = 0.05,
    steady_last: float = 1.0,
    constraints: Constraints | None = None,
) -> dict[str, Any]:
    """All metrics of a run as plain data (the content of ``metrics.json``).

    Keys: ``status``, ``message``, ``t_end``, ``event``, ``rmse`` and
    ``max_abs_error`` (per axis; m and deg), ``u1_peak``, ``u1_min``,
    ``u1_final``, ``u1_steady`` (mean over the last ``steady_last`` s),
    ``control_effort``, ``saturation_fraction``, ``convergence_time``
    (``tol`` m on the position error norm), guard fractions,
    ``constraint_violations`` against ``constraints`` (default: the BLF
    controller's own bounds, else the paper's) and, for BLF runs,
    ``prop1_bound``.
    """
    if constraints is None:
        ctrl = result.settings.get("controller", {})
        constraints = (
            Constraints.from_dict(ctrl["constraints"])
            if isinstance(ctrl.get("constraints"), dict)
            else PAPER_CONSTRAINTS
        )
    if result.t.size == 0:
        return {
            "status": result.status.value,
            "message": result.message,
            "t_end": result.t_end,
            "event": result.event,
            "samples": 0,
            "tracking": "diverged",
        }
    ct = convergence_time(result, tol=tol)
    mx = max_abs_error(result)
    return {
        "status": result.status.value,
        "message": result.message,
        "t_end": result.t_end,
        "event": result.event,
        "samples": int(result.t.size),
        "rmse": rmse(result, window=window),
        "rmse_units": {"x": "m", "y": "m", "z": "m", "phi": "deg", "theta": "deg", "psi": "deg"},
        "max_abs_error": max_abs_error(result, window=window),
        "u1_peak": thrust_peak(result, window=window),
        "u1_min": float(np.min(result.u[_window_mask(result, window), 0])),
        "u1_final": thrust_final(result),
        "u1_steady": thrust_steady(result, last=steady_last),
        "control_effort": control_effort(result),
        "saturation_fraction": saturation_fraction(result),
        "convergence_time": ct,
        "convergence_tol": tol,
        "tracking": tracking_verdict(
            result.status.value, result.t_end, ct, max(mx[a] for a in ("x", "y", "z"))
        ),
        "projection_clips": result.projection_clips,
        **{f"{k}_fraction": v for k, v in guard_fractions(result).items()},
        "constraints": constraints.to_dict(),
        "constraint_violations": constraint_violations(result, constraints),
        **({"prop1_bound": prop1_bound(result, constraints)} if "V2" in result.diagnostics else {}),
    }
