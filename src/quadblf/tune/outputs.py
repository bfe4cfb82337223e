"""What ``quadblf tune`` writes: preset files, history, figures, the validation table.

``OUT/<controller>.toml``
    The tuned gains as a preset file (:func:`quadblf.config.load_preset_file`
    reads it: ``simulate --gains FILE``, a sweep's ``gain_set``-free
    ``[controllers.gains]`` and ``reproduce`` take it).
``OUT/history.parquet``
    Every evaluated candidate of every controller (see
    :func:`~quadblf.tune.run.tune_controller`).
``OUT/convergence.png``, ``OUT/tradeoff.png``
    Best value so far per evaluation; tracking against effort of every
    evaluated candidate (feasible ones marked), the tuned one circled.
``OUT/validation.csv``, ``OUT/validation.md``
    Tuned against starting preset, on the tuning scenarios and on the
    held-out ones (other references, fresh draws), per reference and in all.
``OUT/tune.json``
    Settings, results and wall times.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..files import write_figure, write_json, write_text_atomic
from ..sweep.run import _write_parquet_atomic
from .objective import score_runs, simulate_candidates, summary_row
from .spec import TuneSpec

__all__ = ["write_outputs", "preset_text", "validation_rows", "VALIDATION_COLUMNS"]

VALIDATION_COLUMNS = (
    "controller",
    "gains",
    "set",
    "reference",
    "runs",
    "infeasible",
    "barrier_left",
    "violations",
    "score",
    "objective",
    "tracking",
    "effort",
    "saturation",
)


def preset_text(spec: TuneSpec, name: str, gains: dict[str, float], info: dict[str, Any]) -> str:
    """A preset file for ``gains`` (the format of :func:`quadblf.config.load_preset_file`)."""
    search = spec.search(name)
    lines = [
        f"# {name} gains tuned by quadblf tune ({spec.name!r}): {spec.optimizer}, "
        f"{info.get('evaluations', 0)} evaluations, seed {spec.seed}",
        f"# objective: {spec.objective.describe()}",
        f"# tuning scenarios: {', '.join(s.reference.name for s in spec.scenarios)}; "
        f"{spec.runs} draws each",
        f"# best: {info.get('best_infeasible', 0)} infeasible runs, score "
        f"{info.get('best_score', math.nan):.6g}; started from preset {search.start_preset!r}",
        f'controller = "{name}"',
        f'preset = "{search.start_preset}"',
        "",
        "[gains]",
    ]
    for k, v in gains.items():
        lines.append(f"{k} = {float(v)!r}")
    return "\n".join(lines) + "\n"


def validation_rows(
    spec: TuneSpec, name: str, tuned: dict[str, float], *, backend: str = "cpu"
) -> list[dict[str, Any]]:
    """Tuned against starting gains on the tuning and the held-out scenarios."""
    search = spec.search(name)
    ctrls = [search.controller(search.start_gains()), search.controller(tuned)]
    labels = [f"preset {search.start_preset}", "tuned"]
    rows = []
    for set_name, specs in (("tuning", spec.scenarios), ("held-out", spec.validation)):
        runs = simulate_candidates(specs, ctrls, backend=backend)
        groups = [(sp.reference.name, [sp.reference.name]) for sp in specs]
        groups.append(("all", [sp.reference.name for sp in specs]))
        for ref, refs in groups:
            sub = runs[runs["scenario"].isin(refs)]
            ev = score_runs(sub, len(ctrls), spec.objective)
            for c, label in enumerate(labels):
                rows.append(
                    {
                        "controller": name,
                        "gains": label,
                        "set": set_name,
                        "reference": ref,
                        **summary_row(ev, c),
                    }
                )
    return rows


def _markdown(rows: Sequence[dict[str, Any]]) -> str:
    cols = list(VALIDATION_COLUMNS)
    out = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    for r in rows:
        cells = []
        for c in cols:
            v = r[c]
            cells.append(f"{v:.5g}" if isinstance(v, float) else str(v))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def _figures(history: pd.DataFrame, results: Sequence[Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, h in history.groupby("controller", sort=False):
        best = h["best_so_far"].to_numpy(dtype=float)
        ax.plot(h["evaluation"].to_numpy() + 1, best, label=str(name))
    ax.set_xlabel("evaluations")
    ax.set_ylabel("best objective so far (>= 1: an infeasible run)")
    ax.set_yscale("log")
    ax.set_title("Convergence")
    ax.legend(fontsize=8)
    fig.tight_layout()
    write_figure(fig, out / "convergence.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, (name, h) in enumerate(history.groupby("controller", sort=False)):
        color = f"C{i}"
        ok = h["n_infeasible"].to_numpy() == 0
        ax.scatter(h["effort"][ok], h["tracking"][ok], s=6, color=color, label=f"{name} feasible")
        ax.scatter(
            h["effort"][~ok], h["tracking"][~ok], s=6, color=color, marker="x", alpha=0.3,
            label=f"{name} infeasible",
        )  # fmt: skip
        k = int(np.argmin(h["value"].to_numpy(dtype=float)))
        ax.scatter(
            [h["effort"].iloc[k]], [h["tracking"].iloc[k]], s=80, facecolors="none",
            edgecolors=color, linewidths=1.5,
        )  # fmt: skip
    ax.set_xlabel("mean control effort (N^2 s)")
    ax.set_ylabel("mean weighted tracking RMSE")
    ax.set_yscale("log")
    ax.set_title("Trade-off over the evaluated candidates (circle: tuned)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    write_figure(fig, out / "tradeoff.png", dpi=120)
    plt.close(fig)


def write_outputs(
    spec: TuneSpec,
    results: Sequence[Any],
    out: Path,
    *,
    evaluator: Any = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Write the preset files, history, figures, validation table and ``tune.json``."""
    out = Path(out)
    backend = getattr(evaluator, "backend", "cpu")
    history = pd.concat([r.history for r in results], ignore_index=True)
    _write_parquet_atomic(history, out / "history.parquet")
    rows: list[dict[str, Any]] = []
    for r in results:
        write_text_atomic(
            out / f"{r.controller}.toml", preset_text(spec, r.controller, r.gains, r.info)
        )
        if progress is not None:
            progress(f"{r.controller}: validating tuned against preset on held-out scenarios")
        rows += validation_rows(spec, r.controller, r.gains, backend=backend)
    pd_rows = pd.DataFrame(rows, columns=list(VALIDATION_COLUMNS))
    write_text_atomic(out / "validation.csv", pd_rows.to_csv(index=False))
    write_text_atomic(
        out / "validation.md",
        f"# Validation of {spec.name!r}\n\nObjective: {spec.objective.describe()}; "
        "objective = infeasible runs + score / (1 + score).\n\n" + _markdown(rows),
    )
    _figures(history, results, out)
    info = {
        "name": spec.name,
        "done": True,
        "optimizer": spec.optimizer,
        "budget": spec.budget,
        "population": spec.population,
        "generations": spec.generations,
        "seed": spec.seed,
        "objective": spec.objective.describe(),
        "controllers": {
            r.controller: {
                "gains": r.gains,
                "start": r.start,
                "wall_time": r.wall_time,
                "fingerprint": spec.fingerprint(r.controller),
                **r.info,
            }
            for r in results
        },
        "source": spec.source,
    }
    write_json(out / "tune.json", info)
    return info
