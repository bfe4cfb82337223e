"""The study's table "How often the bounds hold" (issue 29): ``quadblf certify`` in ``reproduce``.

For each variant of the study (the paper's model as printed; the real Mambo
with rotor limits) :func:`run_certify_study` draws ``runs`` starts uniformly
strictly inside the paper's barriers and flies the BLF with its presets and
the other controllers from the same start errors (:mod:`quadblf.certify`),
into ``OUT/certify/<variant>/``. :func:`certify_section` reads what is there
back (so ``quadblf plot`` rebuilds it), writes ``tables/certify.{md,csv}``
and puts the table into ``report.html``.
"""

from __future__ import annotations

import html
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from .columns import html_table, markdown_table, number_cell

__all__ = ["CERTIFY_RUNS", "certify_file", "run_certify_study", "certify_rows", "certify_section"]

TITLE = "How often the bounds hold"
"""The certify table's section title (report.html, tables/certify.md)."""

CERTIFY_RUNS = 100
"""Starts per variant in ``quadblf reproduce`` (``--certify-runs``): 100 starts x 4
controllers x 2 variants of 30 s take about half a minute on two cores; zero
violations in 100 runs bound the rate by 3 % (95 %), so ``--certify-runs 10000``
for a bound of 0.03 % (``docs/certify.md``)."""

CONTROLLERS = (
    {"name": "blf (mambo)", "type": "blf", "preset": "mambo"},
    {"name": "blf (paper)", "type": "blf", "preset": "paper"},
    {"name": "backstepping", "type": "backstepping", "preset": "paper"},
    {"name": "adaptive (mambo)", "type": "adaptive", "preset": "mambo"},
)

NOTE = (
    "Starts drawn uniformly strictly inside every barrier of the paper (section 7.3: "
    "|e_phi|, |e_theta| < pi/10, |e_psi| < pi, |e_z| < 3 m, |e_x|, |e_y| < 5 m; at rest), "
    "the same start errors for every controller, on the paper trajectory. left: runs in "
    "which an error reached its bound (the BLF's run then ends: barrier_left); upper bound: "
    "exact one-sided 95 % Clopper-Pearson bound on the rate, a statistical statement about "
    "these starts, not a proof; worst: the largest |e|/bound of any run. "
    "quadblf reproduce --certify-runs N for more starts; docs/certify.md."
)


def certify_file(variant: str, runs: int, duration: float, seed: int = 29) -> dict[str, Any]:
    """The certify file (as parsed TOML data) of one study variant.

    Parameters
    ----------
    variant : {"paper", "mambo"}
        The plant of :func:`quadblf.experiments.paper.certify_plant`.
    runs : int
        Starts.
    duration : float
        Simulated time per run (s).
    seed : int
        Of the starts.
    """
    from .paper import certify_plant

    plant = certify_plant(variant)
    return {
        "sweep": {"name": f"study-{variant}", "runs": runs, "seed": seed, "chunk_size": 500},
        "controllers": [dict(c) for c in CONTROLLERS],
        "scenario": {
            "duration": duration,
            "dt": 1e-3,
            "rotor_saturation": plant.rotor_saturation,
            "model": plant.model,
            "reference": {"type": "paper"},
        },
        "certify": {"outside": False, "keep": 0},
    }


def run_certify_study(
    out: Path,
    variants: Sequence[str],
    *,
    runs: int = CERTIFY_RUNS,
    duration: float = 30.0,
    progress: Callable[[str], None] | None = None,
) -> pd.DataFrame:
    """Certify every variant into ``out/certify/<variant>/``; the rows of the table.

    Parameters
    ----------
    out : Path
        The study folder.
    variants : sequence of str
        Of :data:`quadblf.experiments.paper.VARIANTS`.
    runs : int
        Starts per variant (>= 1).
    duration : float
        Simulated time per run (s).
    progress : callable, optional
        Called with a line per variant.

    Returns
    -------
    DataFrame
        :func:`certify_rows` of ``out``.
    """
    import sys
    import time

    from .._compile.warmup import warm_announced
    from ..certify import certify
    from ..control import registry

    # the batch simulators (compiled once per install), announced as reproduce's others are
    kinds = list(dict.fromkeys(registry.get(c["type"]) for c in CONTROLLERS))
    warm_announced(kinds, batch=True, stream=sys.stdout)
    for v in variants:
        tic = time.perf_counter()
        result = certify(certify_file(v, runs, duration), Path(out) / "certify" / v)
        if progress is not None:
            n = len(result.table)
            progress(
                f"how often the bounds hold ({v}): {n} runs from {runs} starts in "
                f"{time.perf_counter() - tic:.1f} s"
            )
    return certify_rows(out)


def certify_rows(out: Path) -> pd.DataFrame:
    """The certify summaries found in ``out/certify/<variant>/summary.csv``, one table."""
    from .paper import VARIANTS

    frames = []
    for v in VARIANTS:
        path = Path(out) / "certify" / v / "summary.csv"
        if path.is_file():
            df = pd.read_csv(path)
            df.insert(0, "variant", v)
            frames.append(df[df["band"] == "inside"])
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _cells(r: dict[str, Any]) -> list[str]:
    num = number_cell
    worst = num(r["worst_ratio"], ".3f")
    return [
        str(r["variant"]),
        str(r["controller"]),
        str(r["flown"]),
        str(r["left"]),
        num(r["rate"], ".3g"),
        num(r["upper"], ".3g"),
        str(r["ended"]),
        f"{worst} ({r['worst_axis']})" if worst else "",
        str(r["refused"]),
    ]


HEADERS = [
    "variant",
    "controller",
    "runs",
    "left a bound",
    "rate",
    "95 % upper bound",
    "ended early",
    "worst |e|/bound",
    "refused",
]


def certify_section(out: Path, tables: Path) -> tuple[str, str] | None:
    """Write ``tables/certify.{md,csv}`` and give the report's section: its title and body.

    None where ``out`` holds no certify results (``--certify-runs 0``). The
    report puts the section before "The paper's claims, measured", with an id
    and an entry in its contents like every other section.
    """
    from ..files import write_text_atomic

    rows = certify_rows(out)
    if rows.empty:
        return None
    cells = [_cells({str(k): v for k, v in r.items()}) for r in rows.to_dict("records")]
    write_text_atomic(tables / "certify.csv", rows.to_csv(index=False))
    md = markdown_table(HEADERS, cells)
    write_text_atomic(tables / "certify.md", f"# {TITLE}\n\n{NOTE}\n\n{md}")
    return TITLE, f"<p class='note'>{html.escape(NOTE)}</p>" + html_table(HEADERS, cells)
