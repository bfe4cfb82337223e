"""Figures of runs: each function takes results and returns a :class:`matplotlib.figure.Figure`.

Nothing is shown or written here (the CLI saves). Figures are built with
``matplotlib.figure.Figure`` directly, so no GUI backend is ever needed.
Tracking errors are drawn as **actual - desired** (section 6's sign) with the
constraint bounds as shaded bands; z points down (the paper's frame), which
every z axis label says.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from .constraints import PAPER_CONSTRAINTS, Constraints
from .simulation import SimResult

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
    "COLORS",
]

COLORS = {"backstepping": "tab:blue", "adaptive": "tab:orange", "blf": "tab:green"}
LABELS = {"backstepping": "backstepping", "adaptive": "adaptive", "blf": "BLF"}
AXIS_LABELS = {
    "x": "x (m)",
    "y": "y (m)",
    "z": "z (m, positive down)",
    "phi": "roll φ (deg)",
    "theta": "pitch θ (deg)",
    "psi": "yaw ψ (deg)",
}
ANGLES = ("phi", "theta", "psi")


MAX_POINTS = 4000


def _thin(t: np.ndarray, y: np.ndarray, n: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """At most about ``2 n`` points per line: the min and max of each bucket, so peaks survive."""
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
    return np.concatenate([tt, t[m:]]), np.concatenate([yy, y[m:]])


def _plot(ax, t: np.ndarray, y: np.ndarray, *args, **kwargs):
    tt, yy = _thin(np.asarray(t), np.asarray(y))
    return ax.plot(tt, yy, *args, **kwargs)


def _fig(
    nrows: int, ncols: int = 1, *, height: float = 2.0, width: float = 7.0
) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(width, max(2.6, height * nrows)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, squeeze=False)).ravel()
    return fig, axes


def _title(fig: Figure, title: str | None, result: SimResult) -> None:
    text = title or ""
    if result.status.value != "completed":
        text += f" — ended: {result.message}"
    if text:
        fig.suptitle(text, fontsize=10)


def _error(result: SimResult, axis: str) -> np.ndarray:
    e = -result.tracking_error(axis)  # actual - desired
    return np.degrees(e) if axis in ANGLES else e


def _band(ax, constraints: Constraints | None, axis: str, t: np.ndarray) -> None:
    if constraints is None:
        return
    lo, hi = constraints.bounds()[("phi", "theta", "psi", "z", "x", "y").index(axis)]
    if axis in ANGLES:
        lo, hi = np.degrees(lo), np.degrees(hi)
    ax.axhspan(lo, hi, color="0.85", alpha=0.5, lw=0, label="constraint bound", zorder=0)
    ax.axhline(lo, color="0.5", lw=0.8, ls="--")
    ax.axhline(hi, color="0.5", lw=0.8, ls="--")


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


def plot_controls(result: SimResult, *, title: str | None = None) -> Figure:
    """Heave force U1 and torques U2..U4 (paper Figs. 5, 10, 15); applied values dashed
    where rotor saturation or motor lag changed them."""
    fig, axes = _fig(4)
    names = (
        "U1 heave force (N)",
        "U2 roll torque (N m)",
        "U3 pitch torque (N m)",
        "U4 yaw torque (N m)",
    )
    for i, (ax, label) in enumerate(zip(axes, names, strict=True)):
        _plot(ax, result.t, result.u[:, i], lw=1.2, label="commanded")
        if not np.allclose(result.u_applied[:, i], result.u[:, i]):
            _plot(ax, result.t, result.u_applied[:, i], "--", lw=1.0, label="applied")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s)")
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


def plot_position_errors(
    result: SimResult,
    *,
    constraints: Constraints | None = PAPER_CONSTRAINTS,
    title: str | None = None,
) -> Figure:
    """Position tracking errors with the constraint bands (paper Figs. 7, 12, 17)."""
    fig, axes = _fig(3)
    for ax, axis in zip(axes, ("x", "y", "z"), strict=True):
        _band(ax, constraints, axis, result.t)
        _plot(ax, result.t, _error(result, axis), lw=1.2)
        ax.set_ylabel(f"e_{axis} (m)")
        ax.grid(alpha=0.3)
        e = _error(result, axis)
        span = max(np.max(np.abs(e)) * 1.2, 1e-6)
        ax.set_ylim(-span, span)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(
        "error = actual − desired; shaded: constraint bound (may extend beyond the axes)",
        fontsize=8,
    )
    _title(fig, title, result)
    return fig


def plot_attitude_errors(
    result: SimResult,
    *,
    constraints: Constraints | None = PAPER_CONSTRAINTS,
    title: str | None = None,
) -> Figure:
    """Attitude tracking errors in degrees with the constraint bands (paper Figs. 8, 13, 18).

    Desired roll and pitch are the controller's (command-filter outputs)."""
    fig, axes = _fig(3)
    for ax, axis in zip(axes, ANGLES, strict=True):
        _band(ax, constraints, axis, result.t)
        e = _error(result, axis)
        _plot(ax, result.t, e, lw=1.2)
        ax.set_ylabel(f"e_{axis} (deg)")
        ax.grid(alpha=0.3)
        span = max(np.max(np.abs(e)) * 1.2, 1e-9)
        ax.set_ylim(-span, span)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(
        "error = actual − desired; shaded: constraint bound (may extend beyond the axes)",
        fontsize=8,
    )
    _title(fig, title, result)
    return fig


def _each(results: Mapping[str, SimResult]):
    for name, r in results.items():
        yield name, r, COLORS.get(name), LABELS.get(name, name)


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
        _band(ax, constraints, axis, np.array([0.0]))
        peak = 1e-9
        for _name, r, color, label in _each(results):
            e = _error(r, axis)
            peak = max(peak, float(np.max(np.abs(e))))
            _plot(ax, r.t, e, color=color, lw=1.1, label=label)
        ax.set_ylim(-1.2 * peak, 1.2 * peak)
        unit = "deg" if axis in ANGLES else "m"
        ax.set_ylabel(f"e_{axis} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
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
    for _name, r, color, label in _each(results):
        _plot(ax, r.t, r.u[:, 0], color=color, lw=1.1, label=label)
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
    """Barrier margin ``1 - |e|/bound`` per axis for several controllers (0 = on the barrier)."""
    fig = Figure(figsize=(10.0, 6.5), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True).T.ravel()
    b = constraints.bounds()
    for k, (ax, axis) in enumerate(zip(axes, ("x", "y", "z", "phi", "theta", "psi"), strict=True)):
        i = ("phi", "theta", "psi", "z", "x", "y").index(axis)
        lo, hi = b[i]
        for _name, r, color, label in _each(results):
            e = -r.tracking_error(axis)
            margin = 1.0 - np.where(e >= 0, e / hi, e / lo)
            _plot(ax, r.t, margin, color=color, lw=1.1, label=label)
        ax.axhline(0.0, color="r", lw=0.8)
        ax.set_ylabel(f"margin {axis}")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(fontsize=8)
    for ax in (axes[2], axes[5]):
        ax.set_xlabel("time (s)")
    fig.suptitle(
        title or "barrier margin 1 − e/bound (0: on the barrier, < 0: violated)", fontsize=10
    )
    return fig


def plot_estimates(
    result: SimResult, *, true_values: Mapping[str, float] | None = None, title: str | None = None
) -> Figure:
    """Adaptive estimates divided by their initial values, with the true values if known."""
    names = [n for n in result.controller_state_names if n.endswith("_hat")]
    fig, axes = _fig(1, height=4.0, width=8.0)
    ax = axes[0]
    for n in names:
        v = result.controller_states[:, result.controller_state_names.index(n)]
        v0 = v[0] if v[0] != 0 else 1.0
        line = _plot(ax, result.t, v / v0, lw=1.1, label=n.replace("_hat", "̂"))[0]
        if true_values and n[:-4] in true_values:
            ax.axhline(true_values[n[:-4]] / v0, color=line.get_color(), ls=":", lw=0.9)
    ax.set_ylabel("estimate / initial estimate")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=4, fontsize=7)
    fig.suptitle(title or "adaptive parameter estimates (dotted: true values)", fontsize=10)
    return fig
