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
from .status import Status, Tracking
from .table import AXIS, METRICS

if TYPE_CHECKING:  # pragma: no cover
    from .result import SimResult

__all__ = [
    "ANGLE_AXES",
    "tracking_verdict",
    "rmse_window",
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
    "rmse_window",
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
TRACKING_VERDICTS = tuple(v.value for v in Tracking)
"""The values of :class:`~quadblf.results.status.Tracking`, in its order."""
_ENDED_DIVERGED = (Status.NONFINITE.value, Status.TILT_LIMIT.value)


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
    if status in _ENDED_DIVERGED or not max_position_error <= DIVERGED_ERROR:
        return Tracking.DIVERGED.value
    ct = convergence_time
    if (
        status == Status.COMPLETED.value
        and ct is not None
        and ct <= (1.0 - TRACKING_WINDOW) * t_end
    ):
        return Tracking.CONVERGED.value
    return Tracking.NOT_CONVERGED.value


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
            "tracking": Tracking.DIVERGED.value,
        }
    ct = convergence_time(result, tol=tol)
    mx = max_abs_error(result)
    cv = constraint_violations(result, constraints)
    guards = guard_fractions(result)
    values: dict[str, Any] = {
        "status": result.status.value,
        "tracking": tracking_verdict(
            result.status.value, result.t_end, ct, max(mx[a] for a in ("x", "y", "z"))
        ),
        "t_end": result.t_end,
        "samples": int(result.t.size),
        "projection_clips": result.projection_clips,
        "rmse": rmse(result, window=window),
        "max_abs_error": max_abs_error(result, window=window),
        "u1_peak": thrust_peak(result, window=window),
        "u1_min": float(np.min(result.u[_window_mask(result, window), 0])),
        "u1_final": thrust_final(result),
        "u1_steady": thrust_steady(result, last=steady_last),
        "control_effort": control_effort(result),
        "saturation_fraction": saturation_fraction(result),
        "convergence_time": ct,
        **{f"{k}_fraction": v for k, v in guards.items()},
        **{
            name: {a: cv[a][key] for a in AXES}
            for name, key in (
                ("violations", "count"),
                ("time_outside", "time_outside"),
                ("peak_ratio", "peak_ratio"),
                ("first_violation", "first_time"),
            )
        },
    }
    out = place_metrics(values)
    out = _insert_after(out, "t_end", message=result.message, event=result.event)
    sim = result.settings.get("simulation", {})
    asked, dt = float(sim.get("duration", result.t_end)), float(sim.get("dt", 0.0))
    out = _insert_after(out, "rmse", rmse_units=dict(RMSE_UNITS))
    out = _insert_after(out, "rmse_units", rmse_window=rmse_window(result, window, asked, dt))
    out = _insert_after(out, "convergence_time", convergence_tol=tol)
    out["constraints"] = constraints.to_dict()
    out["constraint_violations"] = out.pop("constraint_violations")  # after its bounds
    for a in AXES:
        out["constraint_violations"][a]["min_margin"] = cv[a]["min_margin"]
    if "V2" in result.diagnostics:
        out["prop1_bound"] = prop1_bound(result, constraints)
    if result.host:
        out["compute"] = compute_summary(result.host)
    return out


def compute_summary(host: dict[str, Any]) -> dict[str, Any]:
    """The compute of a host controller's run (``SimResult.host``) as plain data.

    ``calls``; ``median_s``, ``p99_s`` and ``max_s`` of the time per call (s);
    ``period_s``, the control period each call had; ``over_period``, the calls
    that took longer than it; and the policy's own counters under ``stats``.
    """
    calls = np.asarray(host.get("call_s", ()), dtype=float)
    period = float(host.get("period_s", math.nan))
    med: float | None
    p99: float | None
    mx: float | None
    if calls.size == 0:  # a run that ended before its first call
        med = p99 = mx = None
    else:
        med, p99 = (float(v) for v in np.percentile(calls, [50, 99]))
        mx = float(calls.max())
    return {
        "calls": int(calls.size),
        "median_s": med,
        "p99_s": p99,
        "max_s": mx,
        "period_s": period,
        "over_period": int(np.count_nonzero(calls > period)),
        "stats": {k: float(v) for k, v in dict(host.get("stats", {})).items()},
    }


def rmse_window(
    result: SimResult, window: tuple[float, float] | None, asked: float, dt: float = 0.0
) -> dict[str, Any]:
    """The time span the RMSE covers: ``from``, ``to`` (s), the ``asked`` span and
    ``short``: True when the run ended (by more than half a step ``dt``) before the end
    of the span asked for, so that its RMSE covers less than was asked."""
    lo, hi = (0.0, asked) if window is None else (float(window[0]), float(window[1]))
    t0 = max(lo, float(result.t[0]))
    t1 = min(hi, float(result.t_end))
    return {"from": t0, "to": t1, "asked": hi - lo, "short": bool(result.t_end < hi - 0.5 * dt)}


RMSE_UNITS = {"x": "m", "y": "m", "z": "m", "phi": "deg", "theta": "deg", "psi": "deg"}
"""Units of the RMSE and the largest error of each axis (metres, degrees)."""


def place_metrics(values: dict[str, Any]) -> dict[str, Any]:
    """The nested dictionary of :func:`summary` from metric values by name.

    Each value of ``values`` (a number, or a dict by axis for per-axis metrics)
    goes where its entry of :data:`quadblf.results.table.METRICS` places it
    (``violations`` -> ``constraint_violations[axis]["count"]``), in the table's
    order; names the table does not place are refused.
    """
    out: dict[str, Any] = {}
    for m in METRICS:
        if m.name not in values:
            continue
        if m.place is None:
            raise KeyError(f"the metric table places no {m.name!r} in a summary")
        v = values[m.name]
        for a in AXES if m.axes else ("",):
            d = out
            keys = [a if k == AXIS else k for k in m.place]
            for k in keys[:-1]:
                d = d.setdefault(k, {})
            d[keys[-1]] = v[a] if m.axes else v
    unknown = set(values) - {m.name for m in METRICS}
    if unknown:
        raise KeyError(f"not in the metric table: {sorted(unknown)}")
    return out


def _insert_after(d: dict[str, Any], key: str, **items: Any) -> dict[str, Any]:
    """``d`` with ``items`` inserted after ``key`` (at the end if ``key`` is absent)."""
    if key not in d:
        return {**d, **items}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out[k] = v
        if k == key:
            out.update(items)
    return out
