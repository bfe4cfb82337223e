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
  :attr:`Metric.description`);
* the metric columns of the report's tables (:attr:`Metric.report`,
  :func:`report_columns`, :func:`report_cells`): which tables show the metric,
  where, in which words and unit; :mod:`quadblf.experiments.columns` and the
  report's rows (:func:`quadblf.experiments.paper.summarize_runs`, the baselines'
  and tuned presets' tables) take them from here.

Adding a metric is one entry here plus its two computations: online, in
:func:`quadblf.results.online.metrics_row` / ``metrics_finish`` (its slot is
``slot("name")``), and from a recorded series, in
:func:`quadblf.results.metrics.summary` (``docs/design.md``, "Add a metric").
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from .._names import ANGLE_AXES, AXES, TABLE_AXES
from ..model.parameters import MAMBO

__all__ = [
    "Metric",
    "InReport",
    "REPORT_TABLES",
    "METRICS",
    "metric",
    "slot",
    "NM",
    "column_names",
    "sweep_columns",
    "summary_row",
    "missing_row",
    "ReportColumn",
    "report_columns",
    "report_unit",
    "report_cells",
    "ALWAYS",
]

# in a per-axis metric's place in metrics.json, this key stands for each axis name in turn
AXIS = "{axis}"


REPORT_TABLES = ("runs", "measured")
"""The report's tables of metrics: ``runs`` (a row per run, measured against the run's own
bounds) and ``measured`` (the baselines' and the tuned presets' tables, measured against
the study's bounds)."""


@dataclass(frozen=True)
class InReport:
    """How the report's tables show a metric.

    A per-axis metric is shown as a column per axis (``name_<axis>``, in
    ``TABLE_AXES`` order), or, if it has a total, as the total alone.

    Attributes
    ----------
    tables : tuple of (str, int)
        ``(table, position)``: each table of :data:`REPORT_TABLES` it is a column
        of, and its place there: the columns are shown in ascending position,
        the report's own columns (the run's name, the controller, ...: positions
        in :data:`quadblf.experiments.paper.OWN_COLUMNS`) among them.
    column : str
        Its column name (the CSV header) where it is not the metric's name.
    unit : str or None
        The shown unit where it is not the metric's (``%`` for a fraction shown
        scaled by 100); a per-axis metric's ``"m, deg"`` gives m to the positions
        and deg to the angles.
    description : str
        The report's glossary entry where it says more than the metric's
        :attr:`~Metric.description`.
    group : str
        Header spanning a per-axis metric's columns (their labels are the axes).
    scale : float
        Factor from the value to the shown one (100 for a fraction in %).
    """

    tables: tuple[tuple[str, int], ...]
    column: str = ""
    unit: str | None = None
    description: str = ""
    group: str = ""
    scale: float = 1.0

    def position(self, table: str) -> int | None:
        """Its position in report table ``table``; None if it is not a column of it."""
        return dict(self.tables).get(table)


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
    report : InReport or None
        The report's tables that show it, and how; None: none does.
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
    report: InReport | None = None

    @property
    def width(self) -> int:
        """Slots it takes in the metric vector (6 per-axis, 1, or 0 when derived)."""
        return 0 if self.kind == "derived" else (6 if self.axes else 1)

    def columns(self, axes: Sequence[str] = AXES) -> tuple[str, ...]:
        """Its column names: ``name`` or ``name_<axis>`` for each of ``axes``."""
        return tuple(f"{self.name}_{a}" for a in axes) if self.axes else (self.name,)


_BOUND = "the paper's bound (or the controller's own, for the BLF)"

_ENTRIES = (
    Metric(
        "status",
        "Status",
        "",
        "how the run ended (Status)",
        kind="code",
        place=("status",),
        report=InReport(
            (("runs", 1), ("measured", 3)),
            description="how the run ended: completed, or stopped early (non-finite state, "
            "tilt limit, barrier left) at the time in 'Ends at'",
        ),
    ),
    Metric(
        "tracking",
        "Tracking",
        "",
        "converged, not converged or diverged (quadblf.results.metrics.tracking_verdict)",
        kind="derived",
        place=("tracking",),
        sweep=False,
        report=InReport(
            (("runs", 2), ("measured", 4)),
            description="converged: the position error norm stayed below 0.05 m over the run's "
            "last fifth; diverged: the run ended on a non-finite state or the tilt limit, or a "
            "position error exceeded 2 m; not converged: anything else "
            "(quadblf.results.metrics.tracking_verdict)",
        ),
    ),
    Metric(
        "t_end",
        "Ends at",
        "s",
        "time of the last simulated sample",
        place=("t_end",),
        report=InReport((("runs", 3),)),
    ),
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
        report=InReport(
            (("runs", 4), ("measured", 5)),
            description="root-mean-square tracking error over the whole run, as in the paper's "
            "Table II (positions in m, angles in degrees)",
            group="RMSE over the whole run",
        ),
    ),
    Metric(
        "max_abs_error",
        "Largest |error|",
        "m, deg",
        "largest absolute tracking error over the run (positions in m, angles in degrees)",
        axes=True,
        place=("max_abs_error", AXIS),
    ),
    Metric(
        "u1_peak",
        "Peak U1",
        "N",
        "largest commanded heave force U1",
        place=("u1_peak",),
        report=InReport((("runs", 5), ("measured", 8))),
    ),
    Metric(
        "u1_min",
        "Lowest U1",
        "N",
        "smallest commanded heave force U1",
        place=("u1_min",),
        report=InReport((("runs", 6), ("measured", 9))),
    ),
    Metric("u1_final", "Final U1", "N", "commanded U1 at the last step", place=("u1_final",)),
    Metric(
        "u1_steady",
        "U1 at the end",
        "N",
        "mean commanded heave force over the run's last second",
        place=("u1_steady",),
        report=InReport((("runs", 7),)),
    ),
    Metric(
        "control_effort",
        "Control effort",
        "N²·s",
        "∫ ‖u‖² dt of the commanded [U1, U2, U3, U4] (U1 in N dominates; torques in N·m)",
        place=("control_effort",),
        report=InReport((("measured", 7),), column="effort"),
    ),
    Metric(
        "saturation_fraction",
        "Saturated samples",
        "",
        "share of samples in which a rotor's commanded speed is outside its limits "
        "(counted whether or not the plant applies the limit)",
        place=("saturation_fraction",),
        report=InReport(
            (("runs", 10), ("measured", 10)),
            unit="%",
            description="share of samples in which a rotor's commanded speed is outside the "
            f"Mambo's {MAMBO.omega_min:.1f}–{MAMBO.omega_max:.1f} rad/s (counted whether or not "
            "the plant applies the limit)",
            scale=100.0,
        ),
    ),
    Metric(
        "convergence_time",
        "Converged at",
        "s",
        "time from which the position error norm stays below the tolerance (0.05 m) to the "
        "end; none if it is above at the end",
        kind="optional",
        place=("convergence_time",),
        report=InReport(
            (("runs", 8),),
            description="time from which the position error norm stays below 0.05 m to the "
            "end (— if it is above at the end)",
        ),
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
        report=InReport(
            (("runs", 9), ("measured", 11)),
            unit="count",
            description="number of times a tracking error left the paper's bound (entries into "
            "e ≤ lower or e ≥ upper), summed over the six axes",
        ),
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


class ReportColumn(NamedTuple):
    """A metric column of a report table: its position there, its name (the CSV header), the
    metric and the axis it shows (``""`` for a single value or a total over the axes)."""

    position: int
    name: str
    metric: Metric
    axis: str


def _report_columns_of(m: Metric, position: int) -> list[ReportColumn]:
    assert m.report is not None
    name = m.report.column or m.name
    if m.axes and not m.total:
        return [ReportColumn(position, f"{name}_{a}", m, a) for a in TABLE_AXES]
    return [ReportColumn(position, name, m, "")]


def report_columns(table: str | None = None) -> list[ReportColumn]:
    """The metric columns of a report table, from the entries' :attr:`Metric.report`.

    Parameters
    ----------
    table : str, optional
        One of :data:`REPORT_TABLES`; None: the columns of every table, each once.

    Returns
    -------
    list of ReportColumn
        In ascending position (ties in the metric table's order, a per-axis
        metric's columns in ``TABLE_AXES`` order); for None, in the metric
        table's order.
    """
    if table is not None and table not in REPORT_TABLES:
        raise KeyError(f"no report table {table!r}: {', '.join(REPORT_TABLES)}")
    out: dict[str, ReportColumn] = {}
    for m in METRICS:
        if m.report is None:
            continue
        tables = REPORT_TABLES if table is None else (table,)
        for t in tables:
            pos = m.report.position(t)
            if pos is not None:
                for c in _report_columns_of(m, pos):
                    out.setdefault(c.name, c)
    return (
        sorted(out.values(), key=lambda c: c.position) if table is not None else list(out.values())
    )


def report_unit(c: ReportColumn) -> str:
    """The unit a report column shows.

    Parameters
    ----------
    c : ReportColumn
        A column of :func:`report_columns`.

    Returns
    -------
    str
        :attr:`InReport.unit` or the metric's unit; of a per-axis metric's
        ``"m, deg"``, ``m`` for a position's column and ``deg`` for an angle's.
    """
    assert c.metric.report is not None
    unit = c.metric.unit if c.metric.report.unit is None else c.metric.report.unit
    if c.axis and ", " in unit:
        positions, angles = unit.split(", ", 1)
        return angles if c.axis in ANGLE_AXES else positions
    return unit


def _report_value(m: Metric, s: Mapping[str, Any], axis: str) -> Any:
    assert m.place is not None, f"{m.name}: a metric the report shows has a place in summary()"
    if m.axes and m.total:  # the total over the axes a summary has
        counts = (_lookup(s, tuple(a if k == AXIS else k for k in m.place)) for a in AXES)
        return sum(v for v in counts if v is not None)
    v = _lookup(s, tuple(axis if k == AXIS else k for k in m.place))
    if m.kind in ("code", "derived"):
        return "" if v is None else v
    if m.kind == "optional":  # None stays None: "—" in the report, empty in its CSV
        return v
    if m.kind == "count":
        return m.missing if v is None else v
    return math.nan if v is None else float(v)


def report_cells(s: Mapping[str, Any], table: str) -> list[tuple[int, str, Any]]:
    """The metric cells of a row of a report table, from a run's summary.

    Parameters
    ----------
    s : mapping
        A :func:`~quadblf.results.metrics.summary` dictionary.
    table : str
        One of :data:`REPORT_TABLES`.

    Returns
    -------
    list of (int, str, Any)
        ``(position, column, value)`` in the order of :func:`report_columns`.
        Values as the report shows them: a float (NaN where the summary has
        none), an optional metric's None kept (shown "—"), a code or verdict as
        its text (``""`` where none), a total over the axes an integer.
    """
    return [(c.position, c.name, _report_value(c.metric, s, c.axis)) for c in report_columns(table)]
