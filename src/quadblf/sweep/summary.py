"""Summaries of a sweep's results table: success rates, quantiles, paired differences, figures."""

from __future__ import annotations

import math
from itertools import combinations
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from scipy import stats

from ..plots import series_styles
from ..results.status import Status

__all__ = [
    "summarize",
    "summary_markdown",
    "plot_rmse_distributions",
    "plot_violation_rate",
    "plot_failure_map",
]

METRICS = (
    "rmse_x",
    "rmse_y",
    "rmse_z",
    "rmse_phi",
    "rmse_theta",
    "u1_peak",
    "violations",
    "saturation_fraction",
    "convergence_time",
)
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def _ci(d: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and two-sided t confidence interval of paired differences."""
    n = d.size
    if n == 0:
        return math.nan, math.nan, math.nan
    mean = float(np.mean(d))
    if n == 1:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * np.std(d, ddof=1) / math.sqrt(n))
    return mean, mean - half, mean + half


def summarize(table: pd.DataFrame, *, level: float = 0.95) -> dict[str, Any]:
    """Per-controller success rates and metric quantiles; paired differences between controllers.

    Quantiles use the completed runs only (a run that ended early has metrics
    over a shorter time). Paired differences ``A - B`` use the runs completed by
    both; the success-rate difference uses every run (paired 0/1 outcomes).
    Confidence intervals: two-sided t at ``level``.
    """
    controllers = list(dict.fromkeys(table["controller"]))
    out: dict[str, Any] = {
        "runs": int(table["run"].nunique()),
        "controllers": controllers,
        "level": level,
        "per_controller": {},
        "paired": [],
    }
    wide = {c: table[table["controller"] == c].set_index("run").sort_index() for c in controllers}
    for c, df in wide.items():
        ok = df["status"] == Status.COMPLETED.value
        entry: dict[str, Any] = {
            "runs": int(len(df)),
            "success_rate": float(ok.mean()),
            "clean_rate": float((ok & (df["violations"] == 0)).mean()),
            "statuses": {str(k): int(v) for k, v in df["status"].value_counts().items()},
            "violation_rate": float((df["violations"] > 0).mean()),
            "quantiles": {},
        }
        for m in METRICS:
            v = df.loc[ok, m].astype(float).dropna()
            entry["quantiles"][m] = {
                f"q{int(q * 100):02d}": float(v.quantile(q)) if len(v) else math.nan
                for q in QUANTILES
            }
            entry["quantiles"][m]["mean"] = float(v.mean()) if len(v) else math.nan
        out["per_controller"][c] = entry
    for a, b in combinations(controllers, 2):
        A, B = wide[a], wide[b]
        both = (A["status"] == Status.COMPLETED.value) & (B["status"] == Status.COMPLETED.value)
        pair: dict[str, Any] = {"a": a, "b": b, "n_both_completed": int(both.sum()), "metrics": {}}
        s = (A["status"] == Status.COMPLETED.value).astype(float) - (
            B["status"] == Status.COMPLETED.value
        ).astype(float)
        mean, lo, hi = _ci(s.to_numpy())
        pair["success_rate"] = {"mean_diff": mean, "ci_low": lo, "ci_high": hi}
        for m in METRICS:
            d = (A.loc[both, m].astype(float) - B.loc[both, m].astype(float)).dropna().to_numpy()
            mean, lo, hi = _ci(d, level)
            pair["metrics"][m] = {"mean_diff": mean, "ci_low": lo, "ci_high": hi, "n": int(d.size)}
        out["paired"].append(pair)

    # robustness ranking: runs completed without violating a bound, then median position RMSE
    def key(c: str) -> tuple[float, float]:
        e = out["per_controller"][c]
        med = np.nanmean([e["quantiles"][f"rmse_{ax}"]["q50"] for ax in ("x", "y", "z")])
        return (-e["clean_rate"], float(med) if np.isfinite(med) else math.inf)

    out["ranking"] = sorted(controllers, key=key)
    return out


def _f(v: float) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4g}"


def summary_markdown(s: dict[str, Any], *, title: str = "Sweep summary") -> str:
    """The summary as Markdown tables."""
    lines = [
        f"# {title}\n",
        f"{s['runs']} runs × {len(s['controllers'])} controllers, common random numbers.\n",
        "Robustness ranking (share of runs completed without violating a bound, then median "
        "position RMSE): " + " > ".join(s["ranking"]) + "\n",
        "## Per controller\n",
        "| controller | completed, no violation | completed | violated a bound | statuses | "
        "median RMSE x (m) | median RMSE y (m) | median RMSE z (m) | 95 % RMSE z (m) | median peak U1 (N) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in s["controllers"]:
        e = s["per_controller"][c]
        q = e["quantiles"]
        st = ", ".join(f"{k} {v}" for k, v in e["statuses"].items())
        lines.append(
            f"| {c} | {_f(e['clean_rate'])} | {_f(e['success_rate'])} | {_f(e['violation_rate'])} | {st} | "
            f"{_f(q['rmse_x']['q50'])} | {_f(q['rmse_y']['q50'])} | {_f(q['rmse_z']['q50'])} | "
            f"{_f(q['rmse_z']['q95'])} | {_f(q['u1_peak']['q50'])} |"
        )
    lines += [
        "",
        f"## Paired differences (A − B, {int(s['level'] * 100)} % confidence interval)\n",
        "| A | B | runs both completed | success rate | RMSE x (m) | RMSE z (m) | peak U1 (N) | violations |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in s["paired"]:

        def cell(d: dict[str, float]) -> str:
            return f"{_f(d['mean_diff'])} [{_f(d['ci_low'])}, {_f(d['ci_high'])}]"

        m = p["metrics"]
        lines.append(
            f"| {p['a']} | {p['b']} | {p['n_both_completed']} | {cell(p['success_rate'])} | "
            f"{cell(m['rmse_x'])} | {cell(m['rmse_z'])} | {cell(m['u1_peak'])} | {cell(m['violations'])} |"
        )
    return "\n".join(lines) + "\n"


def plot_rmse_distributions(table: pd.DataFrame) -> Figure:
    """Box plots of the position RMSEs of the completed runs, by controller."""
    controllers = list(dict.fromkeys(table["controller"]))
    fig = Figure(figsize=(10.0, 3.8), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, axis in zip(axes, ("x", "y", "z"), strict=True):
        data = [
            table[(table["controller"] == c) & (table["status"] == Status.COMPLETED.value)][
                f"rmse_{axis}"
            ].dropna()
            for c in controllers
        ]
        ax.boxplot(data, tick_labels=controllers, showfliers=True)
        ax.set_ylabel(f"RMSE {axis} (m)")
        values = np.concatenate([d.to_numpy(dtype=float) for d in data])
        if values.size and np.all(values > 0.0):
            ax.set_yscale("log")
        else:  # no completed run, or an RMSE of exactly 0 (a short sweep): no log axis
            # (an empty log panel, and a Matplotlib warning with its source line)
            note = "no completed run" if not values.size else "linear scale (an RMSE of 0)"
            ax.text(0.5, 0.5 if not values.size else 0.95, note, transform=ax.transAxes,
                    ha="center", va="center" if not values.size else "top", fontsize=8,
                    color="0.4")  # fmt: skip
        ax.grid(alpha=0.3)
    fig.suptitle("Position RMSE distributions (completed runs)", fontsize=10)
    return fig


_STATE_UNITS = {"phi": "rad", "theta": "rad", "psi": "rad", "z": "m", "x": "m", "y": "m"}
_DRAW_LABELS = {
    "wind_speed": "mean wind speed (m/s)",
    "wind_direction": "wind direction (rad)",
    "gust_amplitude": "gust amplitude (m/s)",
}


def draw_label(column: str) -> str:
    """An axis label in words with its unit for a sampled column of the results table.

    ``unc_m`` -> ``"plant error in m (relative, 0.1 = +10 %)"``, ``x0_z`` ->
    ``"initial z (m, positive down)"``, ``x0_phi_dot`` -> ``"initial phi_dot
    (rad/s)"``, wind columns with m/s or rad; any other column is returned as
    it is.

    Parameters
    ----------
    column : str
        Column name of ``results.parquet``.

    Returns
    -------
    str
    """
    if column.startswith("unc_"):
        return f"plant error in {column[4:]} (relative, 0.1 = +10 %)"
    if column.startswith("x0_"):
        state = column[3:]
        base = state.removesuffix("_dot")
        unit = _STATE_UNITS.get(base, "")
        if state.endswith("_dot") and unit:
            unit += "/s"
        if base == "z":
            unit += ", positive down"
        return f"initial {state} ({unit})" if unit else f"initial {state}"
    return _DRAW_LABELS.get(column, column)


def _sampled_columns(table: pd.DataFrame) -> list[str]:
    return [
        c
        for c in table.columns
        if (c.startswith(("unc_", "x0_")) or c in ("wind_speed", "gust_amplitude"))
        and table[c].nunique() > 1
    ]


def _bad(table: pd.DataFrame) -> pd.Series:
    return (table["violations"] > 0) | (table["status"] != Status.COMPLETED.value)


def influential_columns(table: pd.DataFrame, n: int = 2) -> list[str]:
    """The ``n`` sampled quantities most correlated with a run failing or violating a bound.

    Ranked by the largest absolute correlation, over the controllers, between the
    sampled value and the 0/1 outcome (ties keep the column order).
    """
    cols = _sampled_columns(table)
    bad = _bad(table).astype(float)
    score = {}
    for c in cols:
        best = 0.0
        for ctrl in dict.fromkeys(table["controller"]):
            sel = (table["controller"] == ctrl).to_numpy()
            b = bad[sel].to_numpy()
            v = table.loc[sel, c].astype(float).to_numpy()
            if b.std() > 0 and v.std() > 0:
                best = max(best, abs(float(np.corrcoef(v, b)[0, 1])))
        score[c] = best
    return sorted(cols, key=lambda c: -score[c])[:n]


def plot_violation_rate(table: pd.DataFrame, *, by: str | None = None, bins: int = 8) -> Figure:
    """Fraction of runs that violate a bound or end early, against a sampled quantity.

    By default the quantity most correlated with failing (:func:`influential_columns`).
    """
    if by is None:
        top = influential_columns(table, 1)
        by = top[0] if top else None
    fig = Figure(figsize=(6.5, 4.0), layout="constrained")
    ax = fig.subplots()
    if by is None:
        ax.text(
            0.5, 0.5, "no sampled quantity to plot against", ha="center", transform=ax.transAxes
        )
        return fig
    level = table[by].astype(float)
    edges = np.linspace(level.min(), level.max() + 1e-12, bins + 1)
    centers = 0.5 * (edges[1:] + edges[:-1])
    bad = _bad(table)
    controllers = list(dict.fromkeys(table["controller"]))
    styles = series_styles(controllers)
    for c in controllers:
        sel = (table["controller"] == c).to_numpy()
        idx = np.digitize(level[sel], edges) - 1
        b = bad[sel].to_numpy()
        rate = [float(b[idx == k].mean()) if np.any(idx == k) else np.nan for k in range(bins)]
        color, ls = styles[c]
        ax.plot(centers, rate, marker="o", color=color, ls=ls, label=c)
    ax.set_xlabel(draw_label(by))
    ax.set_ylabel("fraction of runs violating a bound or failing (1)")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(f"Violation / failure rate vs {by}", fontsize=10)
    return fig


def plot_failure_map(
    table: pd.DataFrame, *, x: str | None = None, y: str | None = None, max_points: int = 4000
) -> Figure:
    """Scatter of two sampled quantities, one panel per controller, marked by outcome.

    By default the two quantities most correlated with failing
    (:func:`influential_columns`); at most ``max_points`` runs per panel (the
    first ones: runs are independent draws).
    """
    top = influential_columns(table, 2)
    x = x or (top[0] if top else None)
    y = y or (top[1] if len(top) > 1 else None)
    controllers = list(dict.fromkeys(table["controller"]))
    fig = Figure(figsize=(4.0 * len(controllers), 3.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(controllers), sharex=True, sharey=True))
    styles = {
        Status.COMPLETED.value: ("tab:green", ".", 6),
        "violated": ("tab:orange", "o", 8),
        Status.BARRIER_LEFT.value: ("tab:red", "x", 14),
        Status.TILT_LIMIT.value: ("tab:purple", "^", 14),
        Status.NONFINITE.value: ("k", "s", 14),
        Status.REFUSED_START.value: ("tab:gray", "d", 14),
    }
    for ax, c in zip(axes, controllers, strict=True):
        df = table[table["controller"] == c].head(max_points)
        if x is None:
            ax.text(0.5, 0.5, "no sampled quantities", ha="center", transform=ax.transAxes)
            continue
        xs = df[x].to_numpy()
        ys = df[y].to_numpy() if y else np.zeros(len(df))
        outcome = np.where(
            df["status"] == Status.COMPLETED.value,
            np.where(df["violations"] > 0, "violated", Status.COMPLETED.value),
            df["status"],
        )
        for name, (color, marker, size) in styles.items():
            m = outcome == name
            if m.any():
                label = "completed, violated a bound" if name == "violated" else name
                ax.scatter(xs[m], ys[m], s=size, c=color, marker=marker, label=label)
        ax.set_title(c, fontsize=9)
        ax.set_xlabel(draw_label(x))
        if y:
            ax.set_ylabel(draw_label(y))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(
        "Failure map: outcome of each run against the two most influential draws", fontsize=10
    )
    return fig
