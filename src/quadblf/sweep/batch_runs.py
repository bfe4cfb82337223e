"""From a sweep's draws to simulations and their per-run metrics."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from ..constraints import constraint_violations
from ..errors import ConfigError
from ..metrics import summary
from ..parameters import MAMBO
from ..simulation import STATE_NAMES, simulate
from .spec import ControllerEntry, SweepSpec

__all__ = ["metrics_for_runs", "METRIC_COLUMNS"]

AXES = ("x", "y", "z", "phi", "theta", "psi")
METRIC_COLUMNS = (
    ("status", "t_end", "event_quantity")
    + tuple(f"rmse_{a}" for a in AXES)
    + tuple(f"max_{a}" for a in AXES)
    + (
        "u1_peak",
        "u1_min",
        "u1_final",
        "u1_steady",
        "control_effort",
        "saturation_fraction",
        "convergence_time",
        "projection_clips",
    )
    + tuple(f"viol_count_{a}" for a in AXES)
    + tuple(f"viol_time_{a}" for a in AXES)
    + tuple(f"peak_ratio_{a}" for a in AXES)
    + ("violations",)
)


def _row(result: Any, spec: SweepSpec) -> dict[str, Any]:
    s = summary(result, tol=spec.convergence_tol, constraints=spec.constraints)
    row: dict[str, Any] = {
        "status": s["status"],
        "t_end": s["t_end"],
        "event_quantity": (s.get("event") or {}).get("quantity", ""),
    }
    nan = float("nan")
    for a in AXES:
        row[f"rmse_{a}"] = s.get("rmse", {}).get(a, nan)
        row[f"max_{a}"] = s.get("max_abs_error", {}).get(a, nan)
    for k in (
        "u1_peak",
        "u1_min",
        "u1_final",
        "u1_steady",
        "control_effort",
        "saturation_fraction",
    ):
        row[k] = s.get(k, nan)
    ct = s.get("convergence_time")
    row["convergence_time"] = nan if ct is None else ct
    row["projection_clips"] = result.projection_clips
    v = constraint_violations(result, spec.constraints) if result.t.size else {}
    total = 0
    for a in AXES:
        va = v.get(a, {"count": 0, "time_outside": 0.0, "peak_ratio": nan})
        row[f"viol_count_{a}"] = va["count"]
        row[f"viol_time_{a}"] = va["time_outside"]
        row[f"peak_ratio_{a}"] = va["peak_ratio"]
        total += va["count"]
    row["violations"] = total
    return row


def _refused(axis: str) -> dict[str, Any]:
    """A BLF run whose initial error lies outside a barrier: refused, recorded as such."""
    row: dict[str, Any] = {c: float("nan") for c in METRIC_COLUMNS}
    row.update(
        status="refused_start", t_end=0.0, event_quantity=axis, projection_clips=0, violations=0
    )
    for a in AXES:
        row[f"viol_count_{a}"] = 0
    return row


def metrics_for_runs(
    spec: SweepSpec, entry: ControllerEntry, indices: Sequence[int], draws: Sequence[dict[str, Any]]
) -> pd.DataFrame:
    """Simulate ``entry``'s controller on the drawn plants; one metrics row per run."""
    rows = []
    for draw in draws:
        rel = {k[4:]: v for k, v in draw.items() if k.startswith("unc_")}
        vehicle = MAMBO.with_errors(**rel)
        x0 = np.zeros(len(STATE_NAMES))
        for name, _ in spec.initial_state:
            x0[STATE_NAMES.index(name)] = draw[f"x0_{name}"]
        try:
            result = simulate(
                entry.controller,
                spec.reference,
                vehicle=vehicle,
                plant=spec.plant,
                settings=spec.settings,
                x0=x0,
            )
        except ConfigError as exc:
            if not exc.field.startswith("x0."):
                raise
            rows.append(_refused(exc.field[3:]))
            continue
        rows.append(_row(result, spec))
    return pd.DataFrame(rows, columns=list(METRIC_COLUMNS))
