"""Figures of runs: each function takes results and returns a :class:`matplotlib.figure.Figure`.

Nothing is shown or written here (the CLI saves). Figures are built with
``matplotlib.figure.Figure`` directly, so no GUI backend is ever needed.
Tracking errors are drawn as **actual - desired** (section 6's sign) with the
constraint bounds as shaded bands; z points down (the paper's frame), which
every z axis label says.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.artist import Artist
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import LogFormatterSciNotation, NullLocator

from ._names import AXES
from .control import registry
from .model.constraints import PAPER_CONSTRAINTS, Constraints, bound_fraction
from .results.result import SimResult
from .results.status import Status

__all__ = [
    "plot_positions",
    "plot_controls",
    "plot_trajectory_3d",
    "plot_position_errors",
    "plot_attitude_errors",
    "plot_compare_errors",
    "plot_compare_thrust",
    "plot_compare_margins",
    "plot_estimates",
    "plot_run_failure",
    "series_styles",
    "bound_fraction",
    "PALETTE",
]

PALETTE = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:gray",
    "tab:olive",
    "tab:cyan",
)
LINESTYLES = ("-", "--", "-.", ":")
AXIS_LABELS = {
    "x": "x (m)",
    "y": "y (m)",
    "z": "z (m, positive down)",
    "phi": "roll φ (deg)",
    "theta": "pitch θ (deg)",
    "psi": "yaw ψ (deg)",
}
ANGLES = ("phi", "theta", "psi")
SYMBOLS = {"x": "x", "y": "y", "z": "z", "phi": "φ", "theta": "θ", "psi": "ψ"}


MAX_POINTS = 4000


def _thin(t: np.ndarray, y: np.ndarray, n: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``2 n`` points per line: the min and max of each bucket, so peaks survive.

    The first and last samples are kept too (the line starts and ends where the run
    does, not at a bucket's extreme up to a bucket later or earlier); points stay in
    time order. Lines of at most ``2 n`` points are returned as they are.
    """
    if t.size <= 2 * n:
        return t, y
    k = int(np.ceil(t.size / n))
    m = (t.size // k) * k
    tb = t[:m].reshape(-1, k)
    yb = y[:m].reshape(-1, k)
    i_min = np.argmin(yb, axis=1)
    i_max = np.argmax(yb, axis=1)
    rows = np.arange(tb.shape[0])
    first = np.minimum(i_min, i_max)
    second = np.maximum(i_min, i_max)
    tt = np.stack([tb[rows, first], tb[rows, second]], axis=1).ravel()
    yy = np.stack([yb[rows, first], yb[rows, second]], axis=1).ravel()
    # the remainder (fewer than k samples) as it is, else the last sample
    tail = slice(m, None) if m < t.size else slice(-1, None)
    return np.concatenate([t[:1], tt, t[tail]]), np.concatenate([y[:1], yy, y[tail]])


def _plot(ax, t: np.ndarray, y: np.ndarray, *args, **kwargs):
    tt, yy = _thin(np.asarray(t), np.asarray(y))
    return ax.plot(tt, yy, *args, **kwargs)


def _fig(
    nrows: int, ncols: int = 1, *, height: float = 2.0, width: float = 7.0
) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(width, max(2.6, height * nrows)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, squeeze=False)).ravel()
    return fig, axes


def series_styles(names: Sequence[str]) -> dict[str, tuple[str, str]]:
    """A distinct ``(colour, linestyle)`` for each of any number of series.

    A series named after a registered controller keeps the colour its class
    declares (``colour``, :func:`quadblf.control.registry.colour`); every other
    series takes the next colour of :data:`PALETTE` not yet used, and after ten series the
    colours repeat with the next line style of :data:`LINESTYLES`, so no two
    series look alike.

    Parameters
    ----------
    names : sequence of str
        Series names, in legend order.

    Returns
    -------
    dict
        ``name -> (colour, linestyle)``.
    """
    out: dict[str, tuple[str, str]] = {}
    used: set[tuple[str, str]] = set()
    for n in names:
        c = registry.colour(n)
        if c is not None and (c, "-") not in used:
            out[n] = (c, "-")
            used.add(out[n])
    k = 0
    for n in names:
        if n in out:
            continue
        while True:
            style = (PALETTE[k % len(PALETTE)], LINESTYLES[(k // len(PALETTE)) % len(LINESTYLES)])
            k += 1
            if style not in used:
                break
        out[n] = style
        used.add(style)
    return out


def _title(fig: Figure, title: str | None, result: SimResult) -> None:
    text = title or ""
    if result.status is not Status.COMPLETED:
        text += ("\n" if text else "") + f"ended: {result.message}"
    if text:
        fig.suptitle(text, fontsize=10)


def _error(result: SimResult, axis: str) -> np.ndarray:
    e = -result.tracking_error(axis)  # actual - desired
    return np.degrees(e) if axis in ANGLES else e


def plot_positions(result: SimResult, *, title: str | None = None) -> Figure:
    """Real and reference positions (paper Figs. 4, 9, 14)."""
    fig, axes = _fig(3)
    for ax, axis in zip(axes, ("x", "y", "z"), strict=True):
        _plot(ax, result.t, result.ref(f"{axis}_d"), "k--", lw=1.0, label="reference")
        _plot(ax, result.t, result.state(axis), lw=1.3, label="real")
        ax.set_ylabel(AXIS_LABELS[axis])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    _title(fig, title, result)
    return fig


def _rotor_limits(result: SimResult) -> tuple[float, float] | None:
    """The rotor-speed limits (rad/s) where the run's plant applies them, else None."""
    if not result.settings.get("plant", {}).get("rotor_saturation", False):
        return None
    v = result.settings.get("vehicle", {})
    return float(v.get("omega_min", 372.0)), float(v.get("omega_max", 2630.7))


def plot_controls(result: SimResult, *, title: str | None = None) -> Figure:
    """Heave force U1 and torques U2..U4 (paper Figs. 5, 10, 15), commanded and applied.

    Where the plant applies rotor limits (or a motor lag changed the input),
    the applied input is drawn beside the commanded one and a fifth panel
    shows the four rotor speeds against the limits. A run that stopped early
    has its end marked.
    """
    limits = _rotor_limits(result)
    differs = not np.allclose(result.u_applied, result.u)
    fig, axes = _fig(5 if limits else 4)
    names = (
        "U1 heave force (N)",
        "U2 roll torque (N m)",
        "U3 pitch torque (N m)",
        "U4 yaw torque (N m)",
    )
    for i, (ax, label) in enumerate(zip(axes, names, strict=False)):
        _plot(ax, result.t, result.u[:, i], lw=1.2, color="tab:blue", label="commanded")
        if limits or differs:
            _plot(
                ax,
                result.t,
                result.u_applied[:, i],
                "--",
                lw=1.0,
                color="tab:red",
                label="applied (after rotor limits)" if limits else "applied",
            )
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    if limits:
        ax = axes[4]
        for k in range(result.rotor_speeds.shape[1]):
            _plot(ax, result.t, result.rotor_speeds[:, k], lw=0.9, label=f"rotor {k + 1}")
        for b in limits:
            ax.axhline(b, color="r", lw=0.9, ls="--")
        ax.plot([], [], color="r", lw=0.9, ls="--", label="rotor limits")
        ax.set_ylabel("rotor speed (rad/s)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7, ncol=5)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    _mark_event(axes, result)
    _title(fig, title, result)
    return fig


def plot_run_failure(
    result: SimResult,
    *,
    constraints: Constraints = PAPER_CONSTRAINTS,
    title: str | None = None,
) -> Figure:
    """Where and why a run failed: errors against their bounds, inputs, rotor speeds, the event.

    Panels: the fraction of each bound used by the six errors (log scale, 1 =
    on the barrier), the tilt (roll and pitch, deg), the commanded and applied
    heave force U1 and, where rotor limits act, the rotor speeds against them.
    A dotted line marks the time the run stopped, labelled with its status;
    the title gives the simulator's message (cause, quantity and value).

    Parameters
    ----------
    result : SimResult
        The run (any status; a completed run simply has no event line).
    constraints : Constraints
        The bounds the errors are measured against.
    title : str, optional
        Figure title.

    Returns
    -------
    Figure
    """
    limits = _rotor_limits(result)
    fig, axes = _fig(4 if limits else 3, height=2.1, width=8.0)
    styles = series_styles(list(AXES))
    ax = axes[0]
    for axis in ("x", "y", "z", "phi", "theta", "psi"):
        color, ls = styles[axis]
        frac = np.maximum(bound_fraction(result, axis, constraints), FRACTION_FLOOR)
        _plot(ax, result.t, frac, color=color, ls=ls, lw=1.0, label=f"e_{SYMBOLS[axis]}")
    _fraction_axes(ax)
    ax.set_ylabel("|e| / bound (1)", fontsize=8)
    ax.legend(loc="lower left", fontsize=7, ncol=7)
    ax.grid(alpha=0.3, which="both")
    ax = axes[1]
    _plot(ax, result.t, np.degrees(result.state("phi")), lw=1.0, label="roll φ")
    _plot(ax, result.t, np.degrees(result.state("theta")), lw=1.0, label="pitch θ")
    ax.set_ylabel("attitude (deg)", fontsize=8)
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.3)
    ax = axes[2]
    _plot(ax, result.t, result.u[:, 0], lw=1.1, color="tab:blue", label="commanded")
    _plot(ax, result.t, result.u_applied[:, 0], "--", lw=1.0, color="tab:red", label="applied")
    ax.set_ylabel("U1 (N)", fontsize=8)
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.3)
    if limits:
        ax = axes[3]
        for k in range(result.rotor_speeds.shape[1]):
            _plot(ax, result.t, result.rotor_speeds[:, k], lw=0.9, label=f"rotor {k + 1}")
        for b in limits:
            ax.axhline(b, color="r", lw=0.9, ls="--")
        ax.plot([], [], color="r", lw=0.9, ls="--", label="rotor limits")
        ax.set_ylabel("rotor speed (rad/s)", fontsize=8)
        ax.legend(loc="best", fontsize=7, ncol=5)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    _mark_event(axes, result)
    _title(fig, title, result)
    return fig


def plot_trajectory_3d(result: SimResult, *, title: str | None = None) -> Figure:
    """Real and reference trajectories in 3-D (paper Figs. 6, 11, 16); height is -z."""
    fig = Figure(figsize=(6.0, 5.0), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    k = max(1, result.t.size // 3000)  # a 3-D curve needs no more points to look right
    ax.plot(
        result.ref("x_d")[::k],
        result.ref("y_d")[::k],
        -result.ref("z_d")[::k],
        "k--",
        lw=1.0,
        label="reference",
    )
    ax.plot(
        result.state("x")[::k],
        result.state("y")[::k],
        -result.state("z")[::k],
        lw=1.3,
        label="real",
    )
    ax.scatter(
        [result.state("x")[0]],
        [result.state("y")[0]],
        [-result.state("z")[0]],
        color="k",
        s=12,
        label="start",
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("height −z (m)")
    ax.legend(loc="upper left", fontsize=8)
    _title(fig, title, result)
    return fig


def _bounds_deg(constraints: Constraints, axis: str) -> tuple[float, float]:
    lo, hi = constraints.bounds()[AXES.index(axis)]
    if axis in ANGLES:
        return float(np.degrees(lo)), float(np.degrees(hi))
    return float(lo), float(hi)


def _raw_error_axes(
    ax, constraints: Constraints | None, axis: str, peak: float, *, ratio_panel: bool = True
) -> None:
    """Scale a raw-error panel to the errors; draw the bound if it is in view, else say where
    (and, with ``ratio_panel``, that the panel beside it shows e / bound)."""
    span = max(1.2 * peak, 1e-9)
    unit = "deg" if axis in ANGLES else "m"
    if constraints is not None:
        lo, hi = _bounds_deg(constraints, axis)
        if -lo <= 1.5 * span and hi <= 1.5 * span:
            span = max(span, 1.1 * max(-lo, hi))
            for b in (lo, hi):
                ax.axhline(b, color="r", lw=0.9, ls="--")
            ax.plot([], [], color="r", lw=0.9, ls="--", label="bound")
        else:
            ax.text(
                0.99,
                0.04,
                f"bound {lo:.3g} … {hi:.3g} {unit}: off scale"
                + (" (the right panel shows e / bound)" if ratio_panel else ""),
                transform=ax.transAxes,
                ha="right",
                va="bottom",
                fontsize=7,
                color="0.35",
            )
    ax.set_ylim(-span, span)


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


class _PlainLogFormatter(LogFormatterSciNotation):
    """Matplotlib's log-axis labels (``10⁻²``, ``2×10⁻¹``), as plain text, not mathtext.

    The same labels on the same ticks as :class:`~matplotlib.ticker.LogFormatterSciNotation`
    (it decides which), written with Unicode superscripts: Matplotlib's mathtext
    parser took a quarter of the time of drawing a figure with such an axis
    (and more, as its cache of 50 parsed labels overflows across figures).
    """

    def __call__(self, x: float, pos: int | None = None) -> str:
        label = super().__call__(x, pos)
        if not (label.startswith("$\\mathdefault{") and label.endswith("}$")):
            return label  # '' (an unlabelled tick), or a format this class does not know
        body = label[len("$\\mathdefault{") : -2].replace("\\times", "\u00d7")
        head, _, exponent = body.partition("^{")
        if not exponent:
            return head.replace("-", "\u2212")
        return head.replace("-", "\u2212") + exponent.rstrip("}").translate(_SUPERSCRIPT)


class _MinorTicks(Artist):
    """An axis' unlabelled minor ticks and grid lines, drawn as two lines, not a Tick each.

    Matplotlib makes a :class:`~matplotlib.axis.Tick` (three lines, two texts)
    for every minor tick and updates each several times per draw (layout, PNG,
    SVG): the 50 minor ticks of a log panel spanning six decades took 40 % of
    the drawing time of the figures with such panels. This artist takes over
    the axis' minor locator (the axis gets a ``NullLocator``) and, at each
    draw, puts the same marks and grid lines where that locator and
    Matplotlib's own rules would (inside the view, not on a major tick), with
    the properties of the axis' own minor tick (so ``grid``, ``tick_params``
    and rcParams apply as usual). Where the minor ticks would be labelled (a
    view of about a decade or less) it hands the locator back to the axis,
    which then draws them itself, labels included.
    """

    def __init__(self, axis) -> None:
        super().__init__()
        self.axis = axis
        self.locator = axis.get_minor_locator()
        axis.set_minor_locator(NullLocator())
        self.set_zorder(axis.get_zorder())  # drawn just before the axis itself
        self.set_in_layout(False)  # marks at the axes edge, inside the tick labels' room

    def locations(self) -> np.ndarray:
        """Where the axis would draw its minor ticks now (data coordinates)."""
        axis = self.axis
        locs = np.asarray(self.locator(), dtype=float)
        tr = axis.get_transform()
        lo, hi = sorted(tr.transform(np.asarray(axis.get_view_interval(), dtype=float)))
        t = tr.transform(locs)
        # as Axis.get_minorticklocs (minor ticks on a major one dropped) and
        # Axis._update_ticks (ticks outside the view, up to a rounding, dropped)
        major = tr.transform(np.asarray(axis.get_major_locator()(), dtype=float))
        on_major = np.isclose(t[:, None], major[None, :], atol=(hi - lo) * 1e-5, rtol=0.0)
        slack = (hi - lo) * 1e-10
        keep = ~on_major.any(axis=1) & (t >= lo - slack) & (t <= hi + slack)
        return locs[keep]

    def labelled(self, locs: np.ndarray) -> bool:
        """Whether the axis' minor formatter would label any of ``locs``."""
        return any(self.axis.get_minor_formatter().format_ticks(list(locs)))

    def hand_back(self) -> None:
        """Give the minor locator back to the axis, which draws its minor ticks itself."""
        self.axis.set_minor_locator(self.locator)
        if self.axes is not None:
            self.remove()

    def draw(self, renderer) -> None:
        if not self.get_visible():
            return
        locs = self.locations()
        if self.labelled(locs):  # zoomed in: the axis, drawn next, draws and labels them
            self.hand_back()
            return
        if not locs.size:
            return
        tick = self.axis.get_minor_ticks(1)[0]  # the axis' own, with its current properties
        y_axis = self.axis.axis_name == "y"
        for template, ends in (
            (tick.gridline, None),
            (tick.tick1line, tick.tick1line.get_xdata() if y_axis else tick.tick1line.get_ydata()),
            (tick.tick2line, tick.tick2line.get_xdata() if y_axis else tick.tick2line.get_ydata()),
        ):
            if not template.get_visible():
                continue
            if ends is None:  # grid lines across the axes, one path with gaps
                across = np.tile([0.0, 1.0, np.nan], locs.size)
                along = np.repeat(locs, 3)
            else:  # marks at the axes edge
                across = np.full(locs.size, float(np.ravel(ends)[0]))
                along = locs
            line = Line2D([], [])
            line.update_from(template)
            line.set_figure(self.axis.get_figure(root=False))
            line.set_data((across, along) if y_axis else (along, across))
            line.draw(renderer)


def _fraction_axes(ax) -> None:
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(_PlainLogFormatter(10.0))
    ax.yaxis.set_minor_formatter(_PlainLogFormatter(10.0, labelOnlyBase=False))
    ax.axhline(1.0, color="r", lw=0.9, ls="--", label="bound (1)")
    lo, hi = ax.get_ylim()
    ax.set_ylim(max(lo, 1e-6), max(hi, 2.0))
    ax.set_ylabel("|e| / bound", fontsize=8)
    minor = _MinorTicks(ax.yaxis)
    if minor.labelled(minor.locations()):  # about a decade or less: Matplotlib's own ticks
        minor.hand_back()
    else:
        ax.add_artist(minor)


FRACTION_FLOOR = 1e-6
"""Smallest fraction of a bound drawn on the log-scaled panels (exact zeros sit there)."""


def _mark_event(axes, result: SimResult) -> None:
    """A vertical line where a run that did not complete stopped, labelled with its cause."""
    if result.status is Status.COMPLETED:
        return
    t = result.t_end
    for ax in np.ravel(axes):
        ax.axvline(t, color="k", lw=1.0, ls=":")
    first = np.ravel(axes)[0]
    first.annotate(
        f"{result.status.value} at t = {t:.3g} s",
        xy=(t, 0.9),
        xycoords=("data", "axes fraction"),
        xytext=(-4, 0),
        textcoords="offset points",
        ha="right",
        va="top",
        fontsize=7,
        color="k",
    )


def _error_panels(
    result: SimResult,
    axes_names: Sequence[str],
    constraints: Constraints | None,
    title: str | None,
) -> Figure:
    fig = Figure(figsize=(10.0, 2.2 * len(axes_names) + 0.6), layout="constrained")
    grid = fig.subplots(
        len(axes_names), 2 if constraints is not None else 1, sharex=True, squeeze=False
    )
    for row, axis in zip(grid, axes_names, strict=True):
        e = _error(result, axis)
        unit = "deg" if axis in ANGLES else "m"
        ax = row[0]
        _plot(ax, result.t, e, lw=1.2, label="error e")
        _raw_error_axes(ax, constraints, axis, float(np.max(np.abs(e))) if e.size else 0.0)
        ax.set_ylabel(f"e_{SYMBOLS[axis]} ({unit})")
        ax.grid(alpha=0.3)
        if constraints is not None:
            frac = np.maximum(bound_fraction(result, axis, constraints), FRACTION_FLOOR)
            _plot(row[1], result.t, frac, lw=1.2, color="tab:purple", label="|e| / bound")
            _fraction_axes(row[1])
            row[1].set_ylabel(f"|e_{SYMBOLS[axis]}| / bound", fontsize=8)
            row[1].grid(alpha=0.3, which="both")
    grid[0][0].set_title("error = actual − desired", fontsize=8)
    if constraints is not None:
        grid[0][1].set_title(
            "fraction of the bound used (log scale; 1 = on the barrier)", fontsize=8
        )
        grid[0][1].legend(loc="lower right", fontsize=7)
    grid[0][0].legend(loc="upper right", fontsize=7)
    for ax in grid[-1]:
        ax.set_xlabel("time (s)")
    _mark_event(grid, result)
    _title(fig, title, result)
    return fig


def plot_position_errors(
    result: SimResult,
    *,
    constraints: Constraints | None = PAPER_CONSTRAINTS,
    title: str | None = None,
) -> Figure:
    """Position tracking errors and their fraction of the bounds (paper Figs. 7, 12, 17).

    Left: the error ``actual − desired`` (m), scaled to the error, with the
    bound drawn where it is in view; right: ``|e| / bound`` on a log scale, so
    an error of 0.2 % of its bound and one on the barrier are both readable.
    """
    return _error_panels(result, ("x", "y", "z"), constraints, title)


def plot_attitude_errors(
    result: SimResult,
    *,
    constraints: Constraints | None = PAPER_CONSTRAINTS,
    title: str | None = None,
) -> Figure:
    """Attitude tracking errors (deg) and their fraction of the bounds (paper Figs. 8, 13, 18).

    As :func:`plot_position_errors`. Desired roll and pitch are the
    controller's (command-filter outputs)."""
    return _error_panels(result, ANGLES, constraints, title)


def _each(results: Mapping[str, SimResult]):
    styles = series_styles(list(results))
    for name, r in results.items():
        color, ls = styles[name]
        yield name, r, color, ls, registry.label(name)


def plot_compare_errors(
    results: Mapping[str, SimResult],
    *,
    constraints: Constraints | None = PAPER_CONSTRAINTS,
    title: str | None = None,
) -> Figure:
    """Tracking errors of several controllers overlaid, one panel per axis."""
    fig = Figure(figsize=(10.0, 7.0), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True).T.ravel()
    for ax, axis in zip(axes, ("x", "y", "z", "phi", "theta", "psi"), strict=True):
        peak = 1e-9
        for _name, r, color, ls, label in _each(results):
            e = _error(r, axis)
            peak = max(peak, float(np.max(np.abs(e))) if e.size else 0.0)
            _plot(ax, r.t, e, color=color, ls=ls, lw=1.1, label=label)
        _raw_error_axes(ax, constraints, axis, peak, ratio_panel=False)
        unit = "deg" if axis in ANGLES else "m"
        ax.set_ylabel(f"e_{SYMBOLS[axis]} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    for ax in (axes[2], axes[5]):
        ax.set_xlabel("time (s)")
    fig.suptitle(title or "tracking errors (actual − desired), all controllers", fontsize=10)
    return fig


def plot_compare_thrust(
    results: Mapping[str, SimResult], *, hover: float | None = None, title: str | None = None
) -> Figure:
    """Commanded heave force U1 of several controllers overlaid."""
    fig, axes = _fig(1, height=3.5)
    ax = axes[0]
    for _name, r, color, ls, label in _each(results):
        _plot(ax, r.t, r.u[:, 0], color=color, ls=ls, lw=1.1, label=label)
    if hover is not None:
        ax.axhline(hover, color="k", ls=":", lw=1.0, label="m g (hover)")
    ax.set_ylabel("U1 (N)")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(title or "heave force U1", fontsize=10)
    return fig


def plot_compare_margins(
    results: Mapping[str, SimResult],
    *,
    constraints: Constraints = PAPER_CONSTRAINTS,
    title: str | None = None,
) -> Figure:
    """How much of each bound several controllers use: ``|e| / bound`` per axis, log scale.

    1 is the barrier (the bound's dashed line); the barrier margin is
    ``1 - |e| / bound``. A log scale shows an error of 0.1 % of its bound and
    one on the barrier on the same axes.
    """
    fig = Figure(figsize=(10.0, 6.5), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True).T.ravel()
    for k, (ax, axis) in enumerate(zip(axes, ("x", "y", "z", "phi", "theta", "psi"), strict=True)):
        for _name, r, color, ls, label in _each(results):
            frac = np.maximum(bound_fraction(r, axis, constraints), FRACTION_FLOOR)
            _plot(ax, r.t, frac, color=color, ls=ls, lw=1.1, label=label)
        _fraction_axes(ax)
        ax.set_ylabel(f"|e_{SYMBOLS[axis]}| / bound")
        ax.grid(alpha=0.3, which="both")
        if k == 0:
            ax.legend(fontsize=7, ncol=2)
    for ax in (axes[2], axes[5]):
        ax.set_xlabel("time (s)")
    fig.suptitle(
        title or "fraction of each bound used, |e| / bound (1: on the barrier)", fontsize=10
    )
    return fig


def plot_estimates(
    result: SimResult, *, true_values: Mapping[str, float] | None = None, title: str | None = None
) -> Figure:
    """Adaptive estimates against their true values, each divided by its initial estimate.

    One colour and line style per estimate (:func:`series_styles`, as many as
    there are estimates); the true value of each, where known, is a dotted line
    of the same colour, and the legend says so.
    """
    from matplotlib.lines import Line2D

    names = [n for n in result.controller_state_names if n.endswith("_hat")]
    styles = series_styles(names)
    fig, axes = _fig(1, height=4.5, width=8.5)
    ax = axes[0]
    any_true = False
    for n in names:
        color, ls = styles[n]
        v = result.controller_states[:, result.controller_state_names.index(n)]
        v0 = v[0] if v[0] != 0 else 1.0
        _plot(ax, result.t, v / v0, color=color, ls=ls, lw=1.2, label=n.replace("_hat", "̂"))
        if true_values and n[:-4] in true_values:
            ax.axhline(true_values[n[:-4]] / v0, color=color, ls=":", lw=1.0)
            any_true = True
    handles, labels = ax.get_legend_handles_labels()
    if any_true:
        handles.append(Line2D([], [], color="0.3", ls=":", lw=1.0))
        labels.append("true value (dotted, the estimate's colour)")
    ax.set_ylabel("value / initial estimate (1)")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    fig.legend(handles, labels, loc="outside lower center", ncol=6, fontsize=7)
    fig.suptitle(title or "adaptive parameter estimates against their true values", fontsize=10)
    return fig
