"""Monte Carlo robustness sweeps: uncertainty, wind, noise, limits; local or on a Dask cluster.

``quadblf sweep SWEEP.toml`` (see :mod:`quadblf.sweep.spec` for the file format).

May import: the simulators and everything below them, configs and figures; it is
imported by ``quadblf tune`` and the CLI.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from ..files import ensure_dir, write_figure, write_json, write_text_atomic
from .run import collect, draw_run, run_sweep, simulate_chunk
from .spec import SweepSpec, load_sweep, parse_sweep
from .summary import (
    plot_failure_map,
    plot_rmse_distributions,
    plot_violation_rate,
    summarize,
    summary_markdown,
)

__all__ = [
    "SweepSpec",
    "collect",
    "draw_run",
    "load_sweep",
    "parse_sweep",
    "report",
    "run_sweep",
    "simulate_chunk",
    "summarize",
]


def report(table: pd.DataFrame, out: Path, *, title: str = "Sweep summary") -> dict[str, Any]:
    """Write ``summary.md``, ``summary.json`` and the figures of a results table into ``out``."""
    out = Path(out)
    s = summarize(table)
    write_json(out / "summary.json", s)
    write_text_atomic(out / "summary.md", summary_markdown(s, title=title))
    figs = out / "figures"
    ensure_dir(figs, root=out)  # a symbolic link planted at figures/ is refused
    for name, fig in (
        ("rmse_distributions", plot_rmse_distributions(table)),
        ("violation_rate", plot_violation_rate(table)),
        ("failure_map", plot_failure_map(table)),
    ):
        write_figure(fig, figs / f"{name}.png", dpi=200)  # atomic, never through a symlink
        write_figure(fig, figs / f"{name}.svg")
    return s
