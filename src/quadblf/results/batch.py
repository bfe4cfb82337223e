"""The result of a batch, as plain data: :class:`BatchResult`.

One row of metrics per run (the metric vector the compiled loop filled, laid out
by :mod:`quadblf.results.table`) and the time series of the runs that were
recorded. Every metric of the table is an attribute of the same name
(``out.rmse``, ``out.violations``, ...) and a column of :meth:`BatchResult.columns`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import _layout as L
from .._names import AXES
from ..errors import ConfigError
from ..model.constraints import Constraints
from . import table as T
from .metrics import tracking_verdict
from .result import SimResult
from .status import STATUS_OF_CODE, Status, event_quantity, status_message

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from ..sim.batch import Run

__all__ = ["BatchResult"]

_UNITS = {"x": "m", "y": "m", "z": "m", "phi": "deg", "theta": "deg", "psi": "deg"}


def _counts(v: np.ndarray) -> np.ndarray:
    """A count metric as int64, or as float with NaN where a run measured nothing.

    A run that ends at its first step has no samples and its counts are missing
    (NaN in the kernel's metrics): casting NaN to int64 would give -2^63, so such
    a batch keeps its counts as floats.
    """
    return v.astype(np.int64) if np.all(np.isfinite(v)) else v.copy()


@dataclass
class BatchResult:
    """Per-run metrics of a batch, as arrays (one entry per run), plus recorded runs.

    Each metric equals the corresponding entry of
    :func:`quadblf.results.metrics.summary` of the single run recorded at every
    step (see :mod:`quadblf.results.online`); :meth:`metrics` returns that
    dictionary for one run. Every metric of :data:`quadblf.results.table.METRICS`
    is an attribute of its name: ``out.rmse``, ``out.max_abs_error``,
    ``out.violations``, ``out.time_outside``, ``out.peak_ratio``,
    ``out.first_violation``, ``out.error_min``, ``out.error_max`` have shape
    ``(N, 6)`` with columns in :data:`~quadblf._names.AXES` order (phi, theta,
    psi, z, x, y); the others (``out.t_end``, ``out.u1_peak``,
    ``out.control_effort``, ``out.convergence_time``, ``out.V2_0``, ...) shape
    ``(N,)``. Angles are in degrees for ``rmse``/``max_abs_error``, in rad for
    the constraint quantities (errors ``actual - desired``); counts are int64
    (float with NaN where a run measured nothing). ``nan`` stands for "none"
    (no event, never outside, not converged). ``docs/api/batch.md`` lists the
    table.

    Attributes
    ----------
    values : (N, NM)
        All metrics, laid out by :func:`quadblf.results.table.slot`; the metric
        attributes are views of it.
    results : dict of int to SimResult
        Time series of the recorded runs.
    runs : list of Run or None
        The runs, for batches built from :class:`~quadblf.sim.batch.Run` descriptions.
    bounds : (N, 6, 2)
        Constraint bounds of each run's metrics.
    settings : dict
        Integration settings, metric settings, threads and chunk size.
    wall_time : float
        Seconds spent in the compiled batch kernel.
    """

    values: np.ndarray
    results: dict[int, SimResult]
    runs: list[Run] | None
    bounds: np.ndarray
    settings: dict[str, Any] = field(default_factory=dict)
    wall_time: float = 0.0

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def __getattr__(self, name: str) -> np.ndarray:
        # only reached for a name that is neither a field nor a metric of the table
        raise AttributeError(
            f"BatchResult has no attribute {name!r}; its metrics are "
            + ", ".join(m.name for m in T.METRICS if m.width and m.kind != "code")
        )

    def metric(self, name: str) -> np.ndarray:
        """The values of metric ``name`` of :data:`~quadblf.results.table.METRICS`,
        ``(N,)`` or ``(N, 6)`` (the attribute of the same name)."""
        m = T.metric(name)
        if m.slot is None:
            raise ConfigError("name", name, "a metric with a slot (not a derived one)")
        v = self.values[:, m.slot] if m.width == 1 else self.values[:, m.slot : m.slot + 6]
        return _counts(v) if m.kind == "count" else v

    @property
    def status_code(self) -> np.ndarray:
        """``ST_*`` codes (N,) int."""
        return self.values[:, T.M_STATUS].astype(np.int64)

    @property
    def status(self) -> np.ndarray:
        """Status values (N,) of str (``Status.value``: ``"completed"``, ...)."""
        names = np.array([STATUS_OF_CODE[c].value for c in sorted(STATUS_OF_CODE)])
        return names[self.status_code]

    @property
    def success(self) -> np.ndarray:
        """True where the run reached its final time (N,) bool."""
        return self.status_code == L.ST_COMPLETED

    @property
    def event_quantity(self) -> np.ndarray:
        """Offending quantity (str, ``""`` for completed runs), as ``SimResult.event``."""
        codes = self.status_code
        axes = self.values[:, T.M_EV_AXIS].astype(np.int64)
        return np.array(
            [
                event_quantity(STATUS_OF_CODE[int(c)], int(a), self._state_names(i))
                for i, (c, a) in enumerate(zip(codes, axes, strict=True))
            ]
        )

    def _state_names(self, i: int) -> tuple[str, ...]:
        """Run ``i``'s controller state names, when the batch was built from runs."""
        return self.runs[i].controller.state_names() if self.runs is not None else ()

    @property
    def tracking(self) -> np.ndarray:
        """Tracking verdicts (N,) of str (:func:`quadblf.results.metrics.tracking_verdict`)."""
        pos = [AXES.index(a) for a in ("x", "y", "z")]
        worst = self.metric("max_abs_error")[:, pos].max(axis=1)
        return np.array(
            [
                tracking_verdict(s, float(t), float(c), float(w))
                for s, t, c, w in zip(
                    self.status,
                    self.metric("t_end"),
                    self.metric("convergence_time"),
                    worst,
                    strict=True,
                )
            ]
        )

    def result(self, i: int) -> SimResult:
        """The :class:`SimResult` of recorded run ``i``."""
        try:
            return self.results[i]
        except KeyError:
            raise ConfigError(
                "i", i, f"a recorded run ({sorted(self.results)[:10]}...); see record="
            ) from None

    def metrics(self, i: int) -> dict[str, Any]:
        """Run ``i``'s metrics as :func:`quadblf.results.metrics.summary` returns them."""
        v = self.values[i]
        status = STATUS_OF_CODE[int(v[T.M_STATUS])]
        t_end = float(v[T.M_T_END])
        quantity = event_quantity(status, int(v[T.M_EV_AXIS]), self._state_names(i))
        tilt = float(self.settings.get("simulation", {}).get("tilt_limit", math.nan))
        value = float(v[T.M_EV_VALUE])
        t_ev = t_end if status is Status.COMPLETED else float(v[T.M_EV_TIME])
        out: dict[str, Any] = {
            "status": status.value,
            "message": status_message(status, t_ev, quantity, value, tilt),
            "t_end": t_end,
            "event": {}
            if status is Status.COMPLETED
            else {"time": t_ev, "quantity": quantity, "value": value},
            "samples": int(v[T.M_SAMPLES]),
        }
        if out["samples"] == 0:
            return out
        given = set(out)  # status, message, t_end, event, samples: above
        for m in T.METRICS:
            if m.slot is None or m.place is None or m.place[0] in given or m.kind == "code":
                continue
            for k, a in enumerate(AXES if m.axes else ("",)):
                _put(out, [a if p == T.AXIS else p for p in m.place], _scalar(m, v[m.slot + k]))
        b = self.bounds[i]
        lo_hi = [(float(b[j, 0]), float(b[j, 1])) for j in range(len(AXES))]
        spec = {a: (hi if lo == -hi else (lo, hi)) for a, (lo, hi) in zip(AXES, lo_hi, strict=True)}
        for a in AXES:
            cv = out["constraint_violations"][a]
            cv["min_margin"] = 1.0 - cv["peak_ratio"]
        out["rmse_units"] = dict(_UNITS)
        sim = self.settings.get("simulation", {})
        asked, dt = float(sim.get("duration", t_end)), float(sim.get("dt", 0.0))
        short = t_end < asked - 0.5 * dt
        out["rmse_window"] = {"from": 0.0, "to": min(t_end, asked), "asked": asked, "short": short}
        out["convergence_tol"] = self.settings.get("tol", 0.05)
        out["tracking"] = str(self.tracking[i])
        out["constraints"] = Constraints(**spec).to_dict()
        v20 = float(v[T.M_V2_0])
        if not math.isnan(v20):
            s = math.sqrt(1.0 - math.exp(-2.0 * v20))
            p1: dict[str, Any] = {"V2_0": v20, "factor": s}
            for j, a in enumerate(AXES):
                lo, hi = lo_hi[j][0] * s, lo_hi[j][1] * s
                emin, emax = float(v[T.M_EMIN + j]), float(v[T.M_EMAX + j])
                p1[a] = {
                    "bound": [lo, hi],
                    "observed": [emin, emax],
                    "holds": bool(emin >= lo and emax <= hi),
                }
            out["prop1_bound"] = p1
        return out

    def columns(self) -> dict[str, np.ndarray]:
        """The per-run metrics as named columns (the order of :meth:`to_dataframe`):
        :func:`quadblf.results.table.column_names`, ``name`` or ``name_<axis>``."""
        cols: dict[str, np.ndarray] = {}
        for m in T.METRICS:
            if m.name == "event_axis":
                continue
            v = getattr(self, m.name)
            if m.axes:
                for j, a in enumerate(AXES):
                    cols[f"{m.name}_{a}"] = v[:, j]
            else:
                cols[m.name] = v
        return cols

    def to_dataframe(self) -> pd.DataFrame:
        """One row per run, the columns of :meth:`columns` (SI units; rmse angles in deg).

        Count columns (``samples``, ``projection_clips``, ``violations_*``) are
        int64; where a run measured nothing (it ended at its first step) they are
        pandas' nullable ``Int64`` with the missing counts as ``<NA>``.
        """
        import pandas as pd

        counted = {c for m in T.METRICS if m.kind == "count" for c in m.columns()}
        cols: dict[str, Any] = {}
        for name, v in self.columns().items():
            missing = name in counted and v.dtype.kind == "f"
            cols[name] = pd.array(v, dtype="Int64") if missing else v
        return pd.DataFrame(cols)


def _scalar(m: T.Metric, x: float) -> Any:
    """A metric value as ``metrics.json`` holds it: int counts, None for "none"."""
    if m.kind == "count":
        return int(x)
    if m.kind == "optional" and math.isnan(x):
        return None
    return float(x)


def _put(d: dict[str, Any], place: list[str], value: Any) -> None:
    for key in place[:-1]:
        d = d.setdefault(key, {})
    d[place[-1]] = value


def _metric_property(m: T.Metric) -> property:
    def get(self: BatchResult) -> np.ndarray:
        return self.metric(m.name)

    unit = f" ({m.unit})" if m.unit else ""
    shape = "(N, 6), AXES order" if m.axes else "(N,)"
    get.__doc__ = f"{m.label}{unit}, {shape}: {m.description}."
    return property(get)


# one attribute per metric of the table that has slots (out.rmse, out.violations, ...)
for _m in T.METRICS:
    if _m.width and _m.kind != "code" and _m.name not in vars(BatchResult):
        setattr(BatchResult, _m.name, _metric_property(_m))
