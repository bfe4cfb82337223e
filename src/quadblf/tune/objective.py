"""The tuning objective: candidates simulated in one batch, scored, ranked lexicographically.

Per run, the score is ``s = sum_a w_a rmse_a + w_e effort + w_s saturation``
(RMSE in m and deg, effort ``integral ||u||^2 dt`` in N^2 s, saturation the
fraction of samples with a rotor commanded out of range: the batch kernel's
metrics, :mod:`quadblf.results.online`). A run is **feasible** if it completed
(no barrier left, no tilt limit, no non-finite state, its start inside the
barriers) and violated none of the scenario's bounds (``[metrics]
constraints``, by default the paper's, which are also the BLF's barriers).

A candidate's ranking key is lexicographic, ``(n_infeasible, S)``: the number
of its infeasible runs first, then the statistic ``S`` (mean or quantile) of
its runs' scores. The optimisers receive the single number

    f = n_infeasible + S / (1 + S)

(``S / (1 + S)`` in ``[0, 1)``, at most :data:`BELOW_ONE`, which a score that
could not be computed also gets). A feasible candidate (``n_infeasible = 0``) has
``f < 1``, a candidate with one infeasible run ``f >= 1``: no tracking score
buys back a failure. CMA-ES and differential evolution only compare ``f``
values (CMA-ES ranks them, DE keeps the better of two), so the monotone map
changes nothing else. For an infeasible candidate ``S`` is the statistic of
the scores of all its runs, a failed run's metrics being those up to its
failure; it orders candidates with the same number of failures.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from .._names import TABLE_AXES
from ..control import Controller
from ..results.status import Status
from ..sweep.batch_runs import chunk_winds, metrics_for_scenarios
from ..sweep.run import draw_run
from ..sweep.spec import SweepSpec
from .spec import Objective

__all__ = [
    "run_scores",
    "feasible",
    "candidate_value",
    "Evaluation",
    "evaluate_controllers",
    "BELOW_ONE",
]

BELOW_ONE = 1.0 - 2.0**-30
"""The largest mapped score: that of a candidate whose score could not be computed (all
NaN) or is so large that ``S / (1 + S)`` rounds to 1. Far enough below 1 that
``n + BELOW_ONE < n + 1`` in floating point for any count of runs up to 2^22."""


def run_scores(runs: pd.DataFrame, objective: Objective) -> np.ndarray:
    """Per-run weighted score (NaN where a metric is missing, e.g. a refused start)."""
    s = np.zeros(len(runs))
    for a, w in objective.rmse:
        if w:
            s = s + w * runs[f"rmse_{a}"].to_numpy(dtype=float)
    if objective.effort:
        s = s + objective.effort * runs["control_effort"].to_numpy(dtype=float)
    if objective.saturation:
        s = s + objective.saturation * runs["saturation_fraction"].to_numpy(dtype=float)
    return s


def feasible(runs: pd.DataFrame) -> np.ndarray:
    """True for a run that completed without violating a bound."""
    status = runs["status"].to_numpy()
    viol = runs["violations"].to_numpy(dtype=float)
    return (status == Status.COMPLETED.value) & (viol == 0)


def statistic(values: np.ndarray, objective: Objective) -> float:
    """Mean or quantile of the finite ``values`` (NaN if there are none)."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return float("nan")
    if objective.statistic == "mean":
        return float(np.mean(v))
    return float(np.quantile(v, objective.quantile))


def candidate_value(n_infeasible: int, score: float) -> float:
    """The number the optimisers minimise: ``n_infeasible + score / (1 + score)``."""
    u = score / (1.0 + score) if np.isfinite(score) else BELOW_ONE
    return float(n_infeasible) + min(u, BELOW_ONE)


@dataclass
class Evaluation:
    """The candidates of one call, their runs' metrics and their ranking values.

    Attributes
    ----------
    runs : DataFrame
        One row per (candidate, scenario, draw): ``candidate``, ``scenario``
        (reference name), ``run`` (draw index) and the sweep's metric columns.
    n_infeasible : (n,) int
    score : (n,) float
        The statistic of each candidate's run scores.
    value : (n,) float
        :func:`candidate_value`.
    tracking, effort, saturation : (n,) float
        Means over the runs of the weighted RMSE sum, the control effort and
        the saturation fraction (for the trade-off figure and the tables).
    """

    runs: pd.DataFrame
    n_infeasible: np.ndarray
    score: np.ndarray
    value: np.ndarray
    tracking: np.ndarray
    effort: np.ndarray
    saturation: np.ndarray


def score_runs(runs: pd.DataFrame, n: int, objective: Objective) -> Evaluation:
    """Rank ``n`` candidates from their runs' metrics (column ``candidate`` in 0..n-1)."""
    scores = run_scores(runs, objective)
    ok = feasible(runs)
    cand = runs["candidate"].to_numpy()
    track_obj = Objective(rmse=objective.rmse)
    tracking = run_scores(runs, track_obj) if any(w for _, w in objective.rmse) else scores * 0
    n_inf = np.zeros(n, dtype=np.int64)
    score = np.zeros(n)
    tr = np.zeros(n)
    ef = np.zeros(n)
    sa = np.zeros(n)
    for c in range(n):
        m = cand == c
        n_inf[c] = int(np.sum(~ok[m]))
        score[c] = statistic(scores[m], objective)
        tr[c] = np.nanmean(tracking[m]) if np.isfinite(tracking[m]).any() else np.nan
        e = runs["control_effort"].to_numpy(dtype=float)[m]
        ef[c] = np.nanmean(e) if np.isfinite(e).any() else np.nan
        s = runs["saturation_fraction"].to_numpy(dtype=float)[m]
        sa[c] = np.nanmean(s) if np.isfinite(s).any() else np.nan
    value = np.array([candidate_value(int(k), float(s)) for k, s in zip(n_inf, score, strict=True)])
    return Evaluation(runs, n_inf, score, value, tr, ef, sa)


def simulate_candidates(
    specs: Sequence[SweepSpec],
    controllers: Sequence[Controller],
    *,
    first: int = 0,
    threads: int | None = None,
    backend: str = "cpu",
) -> pd.DataFrame:
    """Every controller on every scenario's runs (one batch call); one row per run.

    ``first``: the candidate number of ``controllers[0]`` (pieces sent to
    Dask workers keep the generation's numbering).
    """
    draws = [draw_run(specs[0], i) for i in range(specs[0].runs)]
    winds = [chunk_winds(sp, draws) for sp in specs]
    out = metrics_for_scenarios(
        specs, controllers, draws, threads=threads, winds=winds, backend=backend
    )
    frames = []
    for c, per in enumerate(out):
        for sp, df in zip(specs, per, strict=True):
            head = pd.DataFrame(
                {
                    "candidate": first + c,
                    "scenario": sp.reference.name,
                    "run": np.arange(len(draws)),
                }
            )
            frames.append(pd.concat([head, df.reset_index(drop=True)], axis=1))
    return pd.concat(frames, ignore_index=True)


def evaluate_controllers(
    specs: Sequence[SweepSpec],
    controllers: Sequence[Controller],
    objective: Objective,
    *,
    threads: int | None = None,
    backend: str = "cpu",
) -> Evaluation:
    """Simulate and rank ``controllers`` (e.g. a tuned and a starting preset) on ``specs``."""
    runs = simulate_candidates(specs, controllers, threads=threads, backend=backend)
    return score_runs(runs, len(controllers), objective)


def rmse_axes() -> tuple[str, ...]:
    """The axes of the RMSE weights, in the tables' order."""
    return TABLE_AXES


def summary_row(ev: Evaluation, c: int) -> dict[str, Any]:
    """Candidate ``c``'s ranking values as a table row."""
    m = ev.runs["candidate"].to_numpy() == c
    r = ev.runs[m]
    return {
        "runs": int(m.sum()),
        "infeasible": int(ev.n_infeasible[c]),
        "barrier_left": int((r["status"] == Status.BARRIER_LEFT.value).sum()),
        "violations": int(r["violations"].fillna(0).sum()),
        "score": float(ev.score[c]),
        "objective": float(ev.value[c]),
        "tracking": float(ev.tracking[c]),
        "effort": float(ev.effort[c]),
        "saturation": float(ev.saturation[c]),
    }
