"""The metric table: every per-run metric described once.

Each :class:`Metric` names one quantity a run is measured by — its name (the one
name it has everywhere: the :class:`~quadblf.sim.batch.BatchResult` attribute,
the stem of its table columns, its key in ``metrics.json``), unit, meaning, its
slots in the metric vector the compiled loop fills, and where it sits in the
nested dictionary of :func:`quadblf.results.metrics.summary`. From this table
are derived:

* the layout of the metric vector (:func:`slot`, the ``M_*`` offsets below,
  :data:`NM`) that :mod:`quadblf.results.online` fills during a run;
* the batch result's accessors and columns (:meth:`BatchResult.columns
  <quadblf.sim.batch.BatchResult.columns>`: ``rmse_x``, ``violations_phi``, ...);
* the per-run rows of sweeps and tunes (:func:`summary_row`, :func:`sweep_columns`);
* the report's and the docs' words for each metric (:attr:`Metric.label`,
  :attr:`Metric.description`).

Adding a metric is one entry here plus its two computations: online, in
:func:`quadblf.results.online.metrics_row` / ``metrics_finish`` (its slot is
``slot("name")``), and from a recorded series, in
:func:`quadblf.results.metrics.summary` (``docs/design.md``, "Add a metric").
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .._names import AXES, TABLE_AXES

__all__ = [
    "Metric",
    "METRICS",
    "metric",
    "slot",
    "NM",
    "column_names",
    "sweep_columns",
    "summary_row",
    "missing_row",
    "ALWAYS",
]

# in a per-axis metric's place in metrics.json, this key stands for each axis name in turn
AXIS = "{axis}"


@dataclass(frozen=True)
class Metric:
    """One per-run metric.

    Attributes
    ----------
    name : str
        Its one name: the batch result's attribute, the stem of its columns
        (``name`` or ``name_<axis>`` for each axis), its key in ``metrics.json``.
    label : str
        The report's header in words.
    unit : str
        Unit of its value (``"m, deg"``: metres for x, y, z, degrees for the angles).
    description : str
        What it is and how it is measured (the report's glossary, the docs).
    axes : bool
        One value per axis (``AXES`` order in the metric vector), else one value.
    kind : str
        ``"value"`` (a float), ``"count"`` (an integer count, missing as ``<NA>``
        where a run measured nothing), ``"optional"`` (a float whose NaN means
        "none": ``None`` in ``metrics.json``), ``"code"`` (an integer code, shown
        through a name) or ``"derived"`` (computed from other metrics, no slot).
    place : tuple of str or None
        Where the value sits in :func:`~quadblf.results.metrics.summary`'s
        dictionary (``("constraint_violations", "{axis}", "count")``); None: not
        there under its own name.
    missing : float
        Its value in a sweep row where the summary has no entry (a run that
        ended at its first step).
    sweep : bool
        A column of sweep and tune tables.
    total : bool
        Sweep tables also carry ``name``: the sum over the axes.
    slot : int or None
        First index in the metric vector; None for a derived metric.
    """

    name: str
    label: str
    unit: str
    description: str
    axes: bool = False
    kind: str = "value"
    place: tuple[str, ...] | None = None
    missing: float = math.nan
    sweep: bool = True
    total: bool = False
    slot: int | None = None

    @property
    def width(self) -> int:
        """Slots it takes in the metric vector (6 per-axis, 1, or 0 when derived)."""
        return 0 if self.kind == "derived" else (6 if self.axes else 1)

    def columns(self, axes: Sequence[str] = AXES) -> tuple[str, ...]:
        """Its column names: ``name`` or ``name_<axis>`` for each of ``axes``."""
        return tuple(f"{self.name}_{a}" for a in axes) if self.axes else (self.name,)


_BOUND = "the paper's bound (or the controller's own, for the BLF)"

_ENTRIES = (
    Metric("status", "Status", "", "how the run ended (Status)", kind="code", place=("status",)),
    Metric(
        "tracking",
        "Tracking",
        "",
        "converged, not converged or diverged (quadblf.results.metrics.tracking_verdict)",
        kind="derived",
        place=("tracking",),
        sweep=False,
    ),
    Metric("t_end", "Ends at", "s", "time of the last simulated sample", place=("t_end",)),
    Metric(
        "event_time",
        "Early end at",
        "s",
        "time of the early end; none for a completed run",
        kind="optional",
        place=("event", "time"),
        sweep=False,
    ),
    Metric(
        "event_quantity",
        "Cause",
        "",
        "the quantity that ended the run early (e.g. theta error); empty if completed",
        kind="derived",
        place=("event", "quantity"),
    ),
    Metric(
        "event_axis",
        "Event index",
        "",
        "index of the quantity that ended the run (the kernel's code; see event_quantity)",
        kind="code",
        sweep=False,
    ),
    Metric(
        "event_value",
        "Offending value",
        "",
        "value of the quantity that ended the run early",
        kind="optional",
        place=("event", "value"),
        sweep=False,
    ),
    Metric(
        "samples", "Samples", "", "steps measured", kind="count", place=("samples",), sweep=False
    ),
    Metric(
        "projection_clips",
        "Projection clips",
        "",
        "adaptive estimates put back on their interval by the projection",
        kind="count",
        place=("projection_clips",),
        missing=0.0,
    ),
    Metric(
        "rmse",
        "RMSE",
        "m, deg",
        "root-mean-square tracking error desired − actual over the whole run, as in the "
        "paper's Table II (positions in m, angles in degrees)",
        axes=True,
        place=("rmse", AXIS),
    ),
    Metric(
        "max_abs_error",
        "Largest |error|",
        "m, deg",
        "largest absolute tracking error over the run (positions in m, angles in degrees)",
        axes=True,
        place=("max_abs_error", AXIS),
    ),
    Metric("u1_peak", "Peak U1", "N", "largest commanded heave force U1", place=("u1_peak",)),
    Metric("u1_min", "Lowest U1", "N", "smallest commanded heave force U1", place=("u1_min",)),
    Metric("u1_final", "Final U1", "N", "commanded U1 at the last step", place=("u1_final",)),
    Metric(
        "u1_steady",
        "U1 at the end",
        "N",
        "mean commanded heave force over the run's last second",
        place=("u1_steady",),
    ),
    Metric(
        "control_effort",
        "Control effort",
        "N²·s",
        "∫ ‖u‖² dt of the commanded [U1, U2, U3, U4] (U1 in N dominates; torques in N·m)",
        place=("control_effort",),
    ),
    Metric(
        "saturation_fraction",
        "Saturated samples",
        "",
        "share of samples in which a rotor's commanded speed is outside its limits "
        "(counted whether or not the plant applies the limit)",
        place=("saturation_fraction",),
    ),
    Metric(
        "convergence_time",
        "Converged at",
        "s",
        "time from which the position error norm stays below the tolerance (0.05 m) to the "
        "end; none if it is above at the end",
        kind="optional",
        place=("convergence_time",),
    ),
    Metric(
        "thrust_guard_fraction",
        "Thrust floor active",
        "",
        "share of samples in which the floor on U1 (as divisor of the position loop) acted",
        place=("thrust_guard_fraction",),
        sweep=False,
    ),
    Metric(
        "tilt_limited_fraction",
        "Tilt limit active",
        "",
        "share of samples in which the limit on the commanded tilt acted",
        place=("tilt_limited_fraction",),
        sweep=False,
    ),
    Metric(
        "violations",
        "Bound violations",
        "",
        f"entries of the error actual − desired into e ≥ upper or e ≤ lower of {_BOUND}",
        axes=True,
        kind="count",
        place=("constraint_violations", AXIS, "count"),
        missing=0.0,
        total=True,
    ),
    Metric(
        "time_outside",
        "Time outside",
        "s",
        f"time the error spent outside {_BOUND}",
        axes=True,
        place=("constraint_violations", AXIS, "time_outside"),
        missing=0.0,
    ),
    Metric(
        "peak_ratio",
        "Peak error / bound",
        "",
        "largest e/upper (or e/lower below zero); 1 on the bound, above 1 outside",
        axes=True,
        place=("constraint_violations", AXIS, "peak_ratio"),
    ),
    Metric(
        "first_violation",
        "First outside at",
        "s",
        "first time the error was outside its bound; none if never",
        axes=True,
        kind="optional",
        place=("constraint_violations", AXIS, "first_time"),
        sweep=False,
    ),
    Metric(
        "error_min",
        "Smallest error",
        "m, rad",
        "smallest error actual − desired (Proposition 1's observed range)",
        axes=True,
        sweep=False,
    ),
    Metric(
        "error_max",
        "Largest error",
        "m, rad",
        "largest error actual − desired (Proposition 1's observed range)",
        axes=True,
        sweep=False,
    ),
    Metric(
        "V2_0",
        "V2 at t = 0",
        "",
        "the BLF's V2 at the first sample (Proposition 1); none for other controllers",
        kind="optional",
        sweep=False,
    ),
)


def _with_slots(entries: Sequence[Metric]) -> tuple[Metric, ...]:
    out, k = [], 0
    for m in entries:
        if m.width:
            m = Metric(**{**m.__dict__, "slot": k})
            k += m.width
        out.append(m)
    return tuple(out)


METRICS: tuple[Metric, ...] = _with_slots(_ENTRIES)
"""Every metric, in the order of the batch result's columns."""

_BY_NAME: dict[str, Metric] = {m.name: m for m in METRICS}
assert len(_BY_NAME) == len(METRICS), "metric names are unique"

NM: int = sum(m.width for m in METRICS)
"""Length of a run's metric vector."""


def metric(name: str) -> Metric:
    """The :class:`Metric` called ``name`` (KeyError if none is)."""
    return _BY_NAME[name]


def slot(name: str) -> int:
    """First index of metric ``name`` in the metric vector."""
    s = _BY_NAME[name].slot
    if s is None:
        raise KeyError(f"{name} is derived: it has no slot")
    return s


# The offsets the compiled kernels index the metric vector with (numba reads module
# integers as constants): derived from the table, never written as numbers.
M_STATUS = slot("status")
M_T_END = slot("t_end")
M_EV_TIME = slot("event_time")
M_EV_AXIS = slot("event_axis")
M_EV_VALUE = slot("event_value")
M_SAMPLES = slot("samples")
M_RMSE = slot("rmse")
M_MAXERR = slot("max_abs_error")
M_U1_PEAK = slot("u1_peak")
M_U1_MIN = slot("u1_min")
M_U1_FINAL = slot("u1_final")
M_U1_STEADY = slot("u1_steady")
M_EFFORT = slot("control_effort")
M_SATFRAC = slot("saturation_fraction")
M_CONV = slot("convergence_time")
M_CLIPS = slot("projection_clips")
M_GUARD = slot("thrust_guard_fraction")
M_TILTLIM = slot("tilt_limited_fraction")
M_VCOUNT = slot("violations")
M_VTIME = slot("time_outside")
M_VPEAK = slot("peak_ratio")
M_VFIRST = slot("first_violation")
M_EMIN = slot("error_min")
M_EMAX = slot("error_max")
M_V2_0 = slot("V2_0")
ALWAYS = (
    "status",
    "t_end",
    "event_time",
    "event_axis",
    "event_value",
    "samples",
    "projection_clips",
)
"""Metrics a run has even when it measured nothing (it ended at its first step)."""
M_MEASURED = min(m.slot for m in METRICS if m.slot is not None and m.name not in ALWAYS)
"""Slots from here on are NaN for a run that measured nothing (the others are :data:`ALWAYS`)."""
assert all(slot(n) < M_MEASURED for n in ALWAYS), "the ALWAYS metrics come first"


def column_names(axes: Sequence[str] = AXES) -> tuple[str, ...]:
    """Every metric's column names, in table order (the batch result's columns)."""
    return tuple(c for m in METRICS if m.name != "event_axis" for c in m.columns(axes))


def sweep_columns(axes: Sequence[str] = TABLE_AXES) -> tuple[str, ...]:
    """The metric columns of a sweep or tune table, in table order, totals last."""
    cols = tuple(c for m in METRICS if m.sweep for c in m.columns(axes))
    return cols + tuple(m.name for m in METRICS if m.total)


def _lookup(d: Mapping[str, Any], place: Sequence[str]) -> Any:
    v: Any = d
    for key in place:
        if not isinstance(v, Mapping) or key not in v:
            return None
        v = v[key]
    return v


def _places(m: Metric, axes: Sequence[str]) -> Iterator[tuple[str, tuple[str, ...]]]:
    assert m.place is not None
    if m.axes:
        for a in axes:
            yield f"{m.name}_{a}", tuple(a if k == AXIS else k for k in m.place)
    else:
        yield m.name, m.place


def summary_row(s: Mapping[str, Any], axes: Sequence[str] = TABLE_AXES) -> dict[str, Any]:
    """A sweep row of :func:`sweep_columns` from a :func:`~quadblf.results.metrics.summary`
    dictionary (or :meth:`BatchResult.metrics <quadblf.sim.batch.BatchResult.metrics>`).

    An entry the dictionary lacks (a run that ended at its first step) takes the
    metric's :attr:`~Metric.missing` value; ``None`` (an optional metric's "none")
    becomes NaN.
    """
    row: dict[str, Any] = {}
    for m in METRICS:
        if not m.sweep:
            continue
        for col, place in _places(m, axes):
            v = _lookup(s, place)
            if v is None:
                v = "" if m.kind in ("code", "derived") else m.missing
            row[col] = v
    for m in METRICS:
        if m.sweep and m.total:
            row[m.name] = sum(row[c] for c in m.columns(axes))
    return row


def missing_row(axes: Sequence[str] = TABLE_AXES, **values: Any) -> dict[str, Any]:
    """A sweep row for a run that never ran (a refused start): NaN everywhere, counts 0,
    and ``values`` (e.g. ``status=``, ``event_quantity=``)."""
    row: dict[str, Any] = {}
    for m in METRICS:
        if not m.sweep:
            continue
        for c in m.columns(axes):
            row[c] = 0 if m.kind == "count" else math.nan
    row.update({m.name: 0 for m in METRICS if m.sweep and m.total})
    row.update(values)
    return row
