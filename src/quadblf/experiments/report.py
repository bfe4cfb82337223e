"""Figures, tables and the self-contained HTML report of the paper study, from saved data.

:func:`build_outputs` reads only what :func:`~quadblf.experiments.paper.run_study`
wrote (``manifest.json`` and each run's ``timeseries.csv``/``metrics.json``),
so ``quadblf plot DIR`` regenerates everything without simulating.
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import glob
import html
import io
import json
import math
import multiprocessing
import multiprocessing.connection
import os
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import matplotlib
from matplotlib.figure import Figure

from .. import plots
from .._compile.warmup import _cores
from ..control import registry
from ..control.adaptive import PARAMETER_NAMES, true_parameters
from ..errors import check_int
from ..files import check_folders, write_bytes_atomic, write_figure, write_text_atomic
from ..interrupts import follow_parent, processes_starting, terminate
from ..model.constraints import PAPER_CONSTRAINTS, Constraints
from ..model.parameters import MAMBO, VehicleParams
from ..results.result import SimResult
from ..results.status import Status
from . import figure_cache
from .columns import AXIS_SYMBOLS, COLUMNS, Column, column, format_bound, format_number
from .paper import (
    AXES,
    CONTROLLER_ORDER,
    UNITS,
    VARIANTS,
    Claim,
    baselines_table,
    evaluate_claims,
    load_study,
    mismatch_text,
    note_text,
    summarize_runs,
    table_ii,
    tuned_table,
)

__all__ = [
    "build_outputs",
    "DrawingWorkers",
    "write_report_animations",
    "FIGURE_NUMBERS",
    "position_rmse",
    "tracking_ranking",
]

# paper figure numbers per controller: positions, controls, 3-D, position errors, attitude errors
FIGURE_NUMBERS = {
    "backstepping": (4, 5, 6, 7, 8),
    "adaptive": (9, 10, 11, 12, 13),
    "blf": (14, 15, 16, 17, 18),
}
KINDS = ("positions", "controls", "trajectory3d", "position_errors", "attitude_errors")
CAPTIONS = {
    "positions": "Real and reference positions",
    "controls": "Control heave force and roll, pitch, yaw torques",
    "trajectory3d": "Real and reference trajectories in 3-D",
    "position_errors": "Position tracking errors",
    "attitude_errors": "Attitude tracking errors",
}
PNG_DPI = 200
"""Resolution of every PNG figure (SVGs are vector)."""

EXPLAIN = {
    "positions": "Dashed: the reference; solid: the flown position. z points down (the paper's frame).",
    "controls": "Commanded inputs; where the plant applies the Mambo's rotor limits, the applied "
    "inputs (dashed red) and the rotor speeds against the limits are drawn too.",
    "trajectory3d": "Reference (dashed) and flown path in 3-D, height = −z.",
    "position_errors": "Left: error = actual − desired (m), bound drawn where it is in view; "
    "right: |e| / bound on a log scale, 1 = on the barrier.",
    "attitude_errors": "Left: error = actual − desired (deg) against the controller's own desired "
    "roll and pitch; right: |e| / bound on a log scale, 1 = on the barrier.",
    "compare_errors": "Errors of the three controllers overlaid; bounds off scale are stated "
    "in the panel (the margins figure shows every error against its bound).",
    "compare_thrust": "Commanded heave force of each controller.",
    "compare_margins": "Fraction of each bound used, |e| / bound, log scale: 1 is the barrier.",
    "adaptive_estimates": "Each estimate (solid, its own colour and style) and its true value "
    "(dotted, same colour), both divided by the initial estimate.",
    "baselines_errors": "The paper's controllers and the baselines, one colour and style each.",
    "baselines_thrust": "Commanded heave force of every controller.",
    "failure": "Why the run stopped: every error as a fraction of its bound (log scale), the "
    "tilt, the heave force commanded and applied, the rotor speeds against their limits; "
    "the dotted line marks the end of the run.",
}
"""What each figure shows, for the report's captions (the figure's own title names it)."""


def _fmt(v: Any, digits: int = 4) -> str:
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.{digits}g}"
    if isinstance(v, dict | list | tuple):  # as text, never a Python repr
        return format_number(v, digits)
    return "—" if v is None else str(v)


def _save(fig: Figure, path: Path) -> dict[str, str]:
    # The layout (constrained: axes, labels, legends) is computed once, at the PNG's
    # resolution, as savefig would for the PNG, and both files keep it (positions are
    # fractions of the figure; the SVG's own, measured at 72 dpi, would move an axes edge by
    # at most 0.8 pt). With no layout engine left, savefig skips the extra draw it makes
    # to lay out: the PNG is byte for byte the same, 5 % sooner, and the SVG takes about
    # 40 % of the time it took. The rc settings make None mean "no engine" whatever the
    # user's matplotlibrc says.
    engine = fig.get_layout_engine()
    if engine is not None:
        dpi = fig.get_dpi()
        fig.set_dpi(PNG_DPI)
        engine.execute(fig)
        fig.set_dpi(dpi)
    with matplotlib.rc_context(
        {"figure.autolayout": False, "figure.constrained_layout.use": False}
    ):
        fig.set_layout_engine(None)
    # through temporary files: an interrupted report never leaves a truncated figure,
    # and a symbolic link planted at a figure's path is replaced, not followed
    write_figure(fig, path.with_suffix(".png"), dpi=PNG_DPI)
    # text as text (a third smaller than glyphs drawn as paths, and editable in a vector editor)
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        svg = write_figure(fig, path.with_suffix(".svg"))
    return {
        # the report embeds the SVG (sharp at any zoom and in print, and smaller than the
        # 200-dpi PNG), shown 100 px per inch of figure wide
        "width": str(round(fig.get_size_inches()[0] * 100)),
        "png": str(path.with_suffix(".png")),
        "svg": str(path.with_suffix(".svg")),
        "data": base64.b64encode(svg).decode("ascii"),
    }


def _figure(kind: str, r: SimResult, title: str, constraints: Constraints) -> Figure:
    if kind == "positions":
        return plots.plot_positions(r, title=title)
    if kind == "controls":
        return plots.plot_controls(r, title=title)
    if kind == "trajectory3d":
        return plots.plot_trajectory_3d(r, title=title)
    if kind == "position_errors":
        return plots.plot_position_errors(r, constraints=constraints, title=title)
    return plots.plot_attitude_errors(r, constraints=constraints, title=title)


def _md_table(headers: list[str], rows: list[list[Any]]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    # a | inside a cell (|e|/bound) would end the cell: escaped, as Markdown tables need
    out += ["| " + " | ".join(_fmt(v).replace("|", "\\|") for v in row) + " |" for row in rows]
    return "\n".join(out) + "\n"


def _tex_table(headers: list[str], rows: list[list[Any]], caption: str) -> str:
    def esc(s: str) -> str:
        return s.replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")

    out = [
        r"\begin{table}[ht]",
        r"\centering",
        r"\small",
        f"\\caption{{{esc(caption)}}}",
        r"\begin{tabular}{" + "l" * 2 + "r" * (len(headers) - 2) + "}",
        r"\hline",
        " & ".join(esc(h) for h in headers) + r" \\",
        r"\hline",
    ]
    out += [" & ".join(esc(_fmt(v)) for v in row) + r" \\" for row in rows]
    out += [r"\hline", r"\end{tabular}", r"\end{table}"]
    return "\n".join(out) + "\n"


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0].keys()), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return buf.getvalue()


def _table_ii_wide(rows: list[dict[str, Any]], variant: str) -> tuple[list[str], list[list[Any]]]:
    headers = ["controller"]
    for a in AXES:
        headers += [f"e_{a} ours ({UNITS[a]})", f"e_{a} paper", f"e_{a} ratio"]
    body = []
    for c in CONTROLLER_ORDER:
        sel = {r["axis"]: r for r in rows if r["variant"] == variant and r["controller"] == c}
        if not sel:
            continue
        row: list[Any] = [
            registry.label(c)
            + ("" if sel["x"]["status"] == Status.COMPLETED.value else f" ({sel['x']['status']})")
        ]
        for a in AXES:
            row += [sel[a]["ours"], sel[a]["paper"], sel[a]["ratio"]]
        body.append(row)
    return headers, body


def _run_length(manifest: dict[str, Any]) -> tuple[str, str]:
    """The study's run length in words, and a caution where it is not the paper's 30 s.

    Returns
    -------
    (str, str)
        ``"whole 12-s run"`` (or ``"whole run (6 to 30 s)"`` if the runs
        differ) and ``""`` or a sentence saying that the paper's values are
        over 30 s.
    """
    durations = sorted(
        {float(e["settings"]["simulation"]["duration"]) for e in manifest["runs"]}
        or {PAPER_DURATION}
    )
    if len(durations) == 1:
        words = f"whole {durations[0]:g}-s run"
    else:
        words = f"whole run ({durations[0]:g} to {durations[-1]:g} s)"
    caution = (
        ""
        if durations == [PAPER_DURATION]
        else f" The paper's values are over its {PAPER_DURATION:g}-s runs: the ratios compare "
        "runs of different lengths."
    )
    return words, caution


PAPER_DURATION = 30.0
"""Length of the paper's runs (s, section 7)."""


ANIMATION_SETTINGS = {"fps": 5, "speed": 3.0, "dpi": 85, "width": 7.2, "height": 4.05}
"""The report's animations: 5 frames per second (a GIF's delays are whole 10 ms: 200 ms
exactly), 3 s of flight per second (51 frames for a 30-s run), 612 x 344 px GIFs (a
7.2 x 4.05-inch figure at 85 dpi: its text larger than the full-size MP4's at the same
pixel count)."""


def _animation_paths(out: Path, manifest: dict[str, Any]) -> list[tuple[str, Path]]:
    """(run key, GIF path) of every animation the report holds: the first variant's main runs."""
    variants = sorted({e["variant"] for e in manifest["runs"]}, key=VARIANTS.index)
    return [
        (e["key"], out / e["variant"] / "animations" / f"{e['controller']}.gif")
        for e in manifest["runs"]
        if e["variant"] == variants[0] and e["main"]
    ]


def write_report_animations(
    out: Path,
    *,
    progress: Callable[[str], None] | None = None,
    workers: int | None = None,
) -> list[Path]:
    """One GIF per controller of the study's first variant, to ``<variant>/animations/``.

    The GIFs (:data:`ANIMATION_SETTINGS`, made by
    :func:`quadblf.animation.write_animation`) are small enough to embed:
    :func:`build_outputs` puts every GIF it finds there into ``report.html``.

    Parameters
    ----------
    out : Path
        A folder written by :func:`~quadblf.experiments.paper.run_study`.
    progress : callable, optional
        Called with a line per animation written.
    workers : int, optional
        Processes drawing at once, as for :func:`build_outputs`.

    Returns
    -------
    list of Path
        The GIFs written.
    """
    workers = _workers(workers)
    manifest, results = load_study(out)
    jobs = _animation_jobs(out, manifest)
    done = None if progress is None else _ordered_progress(jobs, progress)
    # the bounds are not drawn in the GIFs
    _render_all(jobs, out, (manifest, results, PAPER_CONSTRAINTS), workers=workers, done=done)
    return [job.path for job in jobs]


def remove_report_animations(out: Path) -> list[Path]:
    """Remove the study's GIFs from an earlier run into ``out`` (``reproduce --no-animations``).

    A report built without animations must not embed those of another run;
    only the files :func:`write_report_animations` would write are removed.

    Returns
    -------
    list of Path
        The files removed.
    """
    removed = []
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    for _key, gif in _animation_paths(out, manifest):
        for path in (gif, figure_cache.sidecar(gif)):
            if path.is_file():
                path.unlink()
                removed.append(path)
    return removed


def _animations(out: Path, variants: list[str]) -> list[dict[str, str]]:
    from PIL import Image

    found = []
    for v in variants:
        for gif in sorted((out / v / "animations").glob("*.gif")):
            data = gif.read_bytes()
            with Image.open(gif) as im:
                n_frames = int(getattr(im, "n_frames", 1))
                size = im.size
            found.append(
                {
                    "title": f"{registry.label(gif.stem)}, {v} variant",
                    "file": f"{v}/animations/{gif.name}",
                    "data": base64.b64encode(data).decode("ascii"),
                    "about": f"{n_frames} frames, {size[0]}×{size[1]} px, {len(data) / 1e3:.0f} kB",
                }
            )
    return found


@dataclass(frozen=True)
class _Job:
    """One figure (or GIF) of the report: what to draw, from which runs, and where.

    ``kind`` is a member of :data:`KINDS` (a figure of run ``key``), a
    variant's comparison figure (``compare_errors``, ``adaptive_estimates``,
    ``baselines_thrust``, ...), ``failure`` or ``failure_controls`` (the two
    figures of the run ``key`` that is not a main run), or ``animation`` (the
    GIF of run ``key``). ``path`` has no suffix for a figure (a PNG and an
    SVG are written) and is the GIF's path for an animation. ``digest``: what
    it is drawn from (:mod:`.figure_cache`), stored beside it once written;
    empty: none stored.
    """

    kind: str
    variant: str
    key: str
    path: Path
    title: str = ""
    explain: str = ""
    digest: str = ""


BASELINE_FIGURES = ("baselines_errors", "baselines_thrust")


def _animation_jobs(out: Path, manifest: dict[str, Any]) -> list[_Job]:
    variants = {e["key"]: e["variant"] for e in manifest["runs"]}
    return [
        _Job("animation", variants[key], key, path) for key, path in _animation_paths(out, manifest)
    ]


def _failure_stem(key: str) -> str:
    """File name (no suffix) of the figure of run ``key`` that is not a main run."""
    return "run_" + key.split("/", 1)[1]


def _figure_jobs(out: Path, manifest: dict[str, Any], variants: list[str]) -> list[_Job]:
    """Every figure of the report, in the report's order."""
    jobs = []
    for e in manifest["runs"]:
        if not e["main"]:
            continue
        c, v = e["controller"], e["variant"]
        for num, kind in zip(FIGURE_NUMBERS[c], KINDS, strict=True):
            title = f"Fig. {num}: {CAPTIONS[kind]} ({registry.label(c)}, {v} variant)"
            path = out / v / "figures" / f"fig{num:02d}_{c}_{kind}"
            jobs.append(_Job(kind, v, e["key"], path, title, EXPLAIN[kind]))
    for v in variants:
        runs = [e for e in manifest["runs"] if e["variant"] == v]
        extra = {
            "compare_errors": f"Tracking errors, all controllers ({v} variant)",
            "compare_thrust": f"Heave force U1, all controllers ({v} variant)",
            "compare_margins": f"Barrier margins ({v} variant)",
        }
        if any(e["main"] and e["controller"] == "adaptive" for e in runs):
            extra["adaptive_estimates"] = (
                f"Adaptive estimates against their true values ({v} variant)"
            )
        if any(e.get("group") == "baselines" for e in runs):
            extra["baselines_errors"] = (
                f"Tracking errors, the paper's controllers and the baselines ({v})"
            )
            extra["baselines_thrust"] = (
                f"Heave force U1, the paper's controllers and the baselines ({v})"
            )
        for name, title in extra.items():
            jobs.append(_Job(name, v, "", out / v / "figures" / name, title, EXPLAIN[name]))
        for e in runs:
            if e["main"] or e.get("group") in ("baselines", "tuned"):
                continue
            figs = out / v / "figures"
            jobs += [
                _Job(
                    "failure",
                    v,
                    e["key"],
                    figs / _failure_stem(e["key"]),
                    f"Run {e['key']} ({e['note']})",
                    EXPLAIN["failure"],
                ),
                _Job(
                    "failure_controls",
                    v,
                    e["key"],
                    figs / f"{_failure_stem(e['key'])}_controls",
                    f"Inputs of run {e['key']}",
                    EXPLAIN["controls"],
                ),
            ]
    return jobs


def _sources(job: _Job, manifest: dict[str, Any]) -> list[dict[str, Any]]:
    """The manifest entries of the runs ``job`` is drawn from, in the order drawn: all that
    :func:`_draw` is given (so that the figure's digest covers all it draws)."""
    if job.kind in KINDS or job.kind in ("failure", "failure_controls", "animation"):
        return [e for e in manifest["runs"] if e["key"] == job.key]
    runs = [e for e in manifest["runs"] if e["variant"] == job.variant]
    main = {e["controller"]: e for e in runs if e["main"]}
    ordered = [main[c] for c in CONTROLLER_ORDER if c in main]
    if job.kind == "adaptive_estimates":
        return [main["adaptive"]]
    if job.kind in BASELINE_FIGURES:
        return ordered + [e for e in runs if e.get("group") == "baselines"]
    return ordered


def _draw(
    job: _Job,
    sources: list[dict[str, Any]],
    results: dict[str, SimResult],
    constraints: Constraints,
) -> Figure:
    """The figure of ``job``, from the runs of ``sources`` (:func:`_sources`) in ``results``."""
    if job.kind in KINDS:
        return _figure(job.kind, results[job.key], job.title, constraints)
    if job.kind == "failure":
        return plots.plot_run_failure(results[job.key], constraints=constraints, title=job.title)
    if job.kind == "failure_controls":
        return plots.plot_controls(results[job.key], title=job.title)
    if job.kind == "adaptive_estimates":
        (e_ad,) = sources
        true = VehicleParams.from_dict(e_ad["settings"]["vehicle"])
        tv = dict(zip(PARAMETER_NAMES, true_parameters(true), strict=True))
        return plots.plot_estimates(results[e_ad["key"]], true_values=tv, title=job.title)
    # the paper's controllers in their order, then (baselines figures) the baselines
    ordered = {e["controller"]: results[e["key"]] for e in sources}
    if job.kind in ("compare_errors", "baselines_errors"):
        return plots.plot_compare_errors(ordered, constraints=constraints, title=job.title)
    if job.kind in ("compare_thrust", "baselines_thrust"):
        return plots.plot_compare_thrust(ordered, hover=None, title=job.title)
    if job.kind == "compare_margins":
        return plots.plot_compare_margins(ordered, constraints=constraints, title=job.title)
    raise ValueError(f"no figure of kind {job.kind!r}")  # a _figure_jobs bug, not input


Study = tuple[dict[str, Any], dict[str, SimResult], Constraints]
"""What a job is drawn from: the manifest, the loaded runs and the bounds."""


def _render(job: _Job, study: Study) -> dict[str, str]:
    """Draw and write ``job``; its entry of the report (a figure) or its GIF's size.

    The digest stored beside an earlier drawing is removed first and the new one
    written last: a drawing interrupted between leaves none, and is drawn again.
    """
    manifest, results, constraints = study
    figure_cache.sidecar(job.path).unlink(missing_ok=True)
    sources = _sources(job, manifest)
    drawn_from = {e["key"]: results[e["key"]] for e in sources}
    if job.kind == "animation":
        from ..animation import write_animation

        write_animation(drawn_from[job.key], job.path, **ANIMATION_SETTINGS)  # type: ignore[arg-type]
        rec = {"gif": str(job.path), "size": str(job.path.stat().st_size)}
        stored: dict[str, str] = {}
    else:
        fig = _draw(job, sources, drawn_from, constraints)
        saved = _save(fig, job.path)
        # the main runs' figures are listed by the title given; the others by the one drawn
        title = job.title if job.kind in KINDS else fig.get_suptitle() or job.path.name
        rec = {"title": title, "explain": job.explain, **saved}
        stored = {"title": title, "width": saved["width"]}
    if job.digest:
        figure_cache.write_sidecar(job.path, job.digest, _files(job), stored)
    return rec


_WORKER_STUDY: list[Study] = []
"""In a drawing worker process: the study it draws from (read once, at its first job)."""


_WORKER_SOURCE: list[tuple[str, Constraints]] = []
"""In a drawing worker process: the folder and the bounds it draws from."""


def _worker_start(out: str, constraints: Constraints) -> None:
    # the main process stops the workers itself (before the staging folder they write
    # into is removed)
    follow_parent()
    # the study is read at the first job: a pool started early (DrawingWorkers) starts
    # before it is written
    _WORKER_SOURCE.append((out, constraints))


def _worker_ready() -> int:
    """A first job that makes a pool start its process (the pool starts them on demand)."""
    return os.getpid()


def _worker_render(job: _Job) -> dict[str, str]:
    if not _WORKER_STUDY:
        out, constraints = _WORKER_SOURCE[0]
        manifest, results = load_study(Path(out))
        _WORKER_STUDY.append((manifest, results, constraints))
    return _render(job, _WORKER_STUDY[0])


def _files(job: _Job) -> list[Path]:
    """The files ``job`` draws: its GIF, or its PNG and SVG."""
    return (
        [job.path]
        if job.kind == "animation"
        else [job.path.with_suffix(x) for x in (".png", ".svg")]
    )


def _outputs(job: _Job) -> list[Path]:
    """Every file ``job`` writes: :func:`_files` and the digest beside them."""
    return [*_files(job), figure_cache.sidecar(job.path)]


def _remove_temporaries(job: _Job) -> None:
    """Remove the temporary files a worker stopped while writing ``job`` left.

    ``quadblf.files.replace_atomic`` and ``quadblf.files.atomic_file``
    (``write_animation``) name them
    ``.<file name>.<random>``, beside the file, and remove them themselves
    unless the process is ended from outside.
    """
    for target in _outputs(job):
        for tmp in target.parent.glob(f".{glob.escape(target.name)}.*"):
            tmp.unlink(missing_ok=True)


def _stop_workers(pool: ProcessPoolExecutor, jobs: list[_Job]) -> None:
    """End the workers at once (not after their current figure), wait until they have, and
    remove what the ``jobs`` they were drawing left half written."""
    terminate(pool)
    for job in jobs:
        _remove_temporaries(job)


MAX_WORKERS = 8
"""Most processes drawing by default: each reads the whole study (about 150 MB with
Matplotlib) and takes about a second to start, and the report has about 50 figures."""


def _workers(workers: int | None) -> int:
    if workers is None:
        return min(_cores(), MAX_WORKERS)
    return check_int("workers", workers, 1)


def _start_pool(n_pool: int, out: Path, constraints: Constraints) -> ProcessPoolExecutor | None:
    """``n_pool`` drawing processes for the study in ``out``; None where none can be made."""
    if n_pool < 1:
        return None
    try:
        return ProcessPoolExecutor(
            max_workers=n_pool,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_start,
            initargs=(str(out), constraints),
        )
    except (OSError, ImportError):  # no process queues here (no /dev/shm): one process
        return None


class DrawingWorkers:
    """The processes :func:`build_outputs` draws on, started before the study is written.

    A worker takes a second or two to start (a new interpreter importing
    Matplotlib and quadblf); started while the caller still simulates (as
    ``quadblf reproduce`` does), they are ready when the figures are. They
    read the study in ``out`` at their first figure. Use as a context
    manager, and pass to :func:`build_outputs` as ``pool``.

    Parameters
    ----------
    out : Path
        The folder :func:`build_outputs` will be called on.
    constraints : Constraints
        The bounds it will be called with.
    workers : int, optional
        As :func:`build_outputs`' ``workers`` (this process included).
    previous : Path, optional
        As :func:`build_outputs`' ``previous``: where its figures were drawn by
        this very code (:func:`.figure_cache.likely_kept`), they will likely be
        kept, and the workers are started only if some must be drawn after all.
    """

    def __init__(
        self,
        out: Path,
        *,
        constraints: Constraints = PAPER_CONSTRAINTS,
        workers: int | None = None,
        previous: Path | None = None,
    ) -> None:
        self.out = Path(out)
        self.constraints = constraints
        self.workers = _workers(workers)
        self.executor: ProcessPoolExecutor | None = None
        self.deferred = previous is not None and figure_cache.likely_kept(Path(previous))
        if not self.deferred:
            self.start()

    def start(self) -> None:
        """Start the workers, if they were deferred (``previous``); nothing otherwise."""
        if self.executor is not None or self.workers < 2:
            return
        self.deferred = False
        self.executor = _start_pool(self.workers - 1, self.out, self.constraints)
        if self.executor is not None:
            try:
                with processes_starting():  # deaf to a Ctrl-C meant for this process
                    for _ in range(self.workers - 1):  # the pool starts a process per job
                        self.executor.submit(_worker_ready)
            except (OSError, BrokenProcessPool):  # none could be started: build_outputs draws
                self.close()

    def close(self) -> None:
        """Stop the workers (after the figures they are drawing)."""
        self.deferred = False
        if self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            self.executor = None

    def __enter__(self) -> DrawingWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _render_all(
    jobs: list[_Job],
    out: Path,
    study: Study,
    *,
    workers: int,
    done: Callable[[int, dict[str, str]], None] | None = None,
    started: DrawingWorkers | None = None,
) -> list[dict[str, str]]:
    """Render every job, on ``workers`` processes (this one included); records in job order.

    Workers take jobs from the front of the list, this process from the back,
    so the longest (the GIFs, first) go to the workers. A job that raises
    (a full disk, a bug) raises here, after the workers are stopped; a worker
    that cannot start or dies leaves its jobs to this process. ``done(i, record)``
    is called as each job ends. ``started``: workers started already (their
    number replaces ``workers``); they are left running for their owner to close.
    """
    records: list[dict[str, str] | None] = [None] * len(jobs)
    if not jobs:
        return []
    todo = deque(range(len(jobs)))
    if started is not None:
        pool, n_pool, own = started.executor, started.workers - 1, False
    else:
        n_pool = min(workers - 1, len(jobs) - 1)
        pool, own = _start_pool(n_pool, out, study[2]), True
    running: dict[Future[dict[str, str]], int] = {}

    def finish(i: int, rec: dict[str, str]) -> None:
        records[i] = rec
        if done is not None:
            done(i, rec)

    try:
        while todo or running:
            if pool is not None:
                # two jobs queued per worker, so that none waits while this process draws;
                # one at the end, so that this process is not left waiting for a worker's
                # second job when the list is done
                depth = 2 if len(todo) > 2 * n_pool else 1
                try:
                    with processes_starting():  # a worker started here starts deaf to Ctrl-C
                        while todo and len(running) < depth * n_pool:
                            running[pool.submit(_worker_render, jobs[todo[0]])] = todo[0]
                            todo.popleft()
                except (OSError, BrokenProcessPool):  # no worker could be started
                    pool.shutdown(wait=True, cancel_futures=True)
                    pool = None
                    if started is not None:
                        started.executor = None
            if todo:
                i = todo.pop()
                finish(i, _render(jobs[i], study))
            elif running:
                wait(running, return_when=FIRST_COMPLETED)
            for f in [f for f in running if f.done()]:
                i = running.pop(f)
                try:
                    rec = f.result()
                except BrokenProcessPool:  # the worker died: this process draws it
                    todo.append(i)
                    continue
                finish(i, rec)
    except BaseException:
        if pool is not None:
            _stop_workers(pool, [jobs[i] for i in running.values()])
            pool = None
            if started is not None:
                started.executor = None
        raise
    finally:
        if pool is not None and own:
            pool.shutdown(wait=True)
    assert all(r is not None for r in records)  # the loop ends when every job has
    return cast(list[dict[str, str]], records)


def _ordered_progress(
    jobs: list[_Job], progress: Callable[[str], None]
) -> Callable[[int, dict[str, str]], None]:
    """A ``done`` for :func:`_render_all` that reports in job order, whatever order jobs end in,
    with a count of the jobs done whenever :data:`TICK` seconds passed without a line (the
    main process draws from the end of the list, so lines in order can wait)."""
    import time

    ended: dict[int, dict[str, str]] = {}
    last_of = {job.variant: i for i, job in enumerate(jobs) if job.kind != "animation"}
    reported = 0
    count = 0
    last_line = time.monotonic()

    def say(line: str) -> None:
        nonlocal last_line
        progress(line)
        last_line = time.monotonic()

    def done(i: int, rec: dict[str, str]) -> None:
        nonlocal reported, count
        ended[i] = rec
        count += 1
        before = reported
        while reported in ended:
            job, rec = jobs[reported], ended.pop(reported)
            if job.kind == "animation":
                say(f"animation {rec['gif']} ({int(rec['size']) / 1e3:.0f} kB)")
            elif last_of[job.variant] == reported:
                say(f"figures for the {job.variant} variant written")
            reported += 1
        if reported == before and time.monotonic() - last_line >= TICK:
            say(f"  ... {count} of {len(jobs)} figures and animations drawn")

    return done


TICK = 3.0
"""Seconds without a progress line after which a finished figure is counted aloud."""


def output_folders() -> list[str]:
    """The folders :func:`build_outputs` writes in, relative to the study folder."""
    return ["tables", *(f"{v}/{sub}" for v in VARIANTS for sub in ("figures", "animations"))]


def build_outputs(
    out: Path,
    *,
    constraints: Constraints = PAPER_CONSTRAINTS,
    progress: Callable[[str], None] | None = None,
    animations: bool | None = None,
    workers: int | None = None,
    pool: DrawingWorkers | None = None,
    previous: Path | None = None,
) -> dict[str, Any]:
    """Write figures (PNG and SVG), tables (CSV, Markdown, LaTeX) and ``report.html``.

    The figures and animations are drawn on ``workers`` processes at once:
    this one and ``workers - 1`` worker processes (started with ``spawn``),
    each reading the study from ``out`` itself; every file is the same, and
    ``report.html`` the same, whatever their number. If a worker cannot be
    started or dies, this process draws what it left.

    Only what changed is drawn: each figure and GIF has a digest of what it
    is drawn from (its runs' data and manifest entries, the bounds, its title,
    and the code that draws it: :mod:`.figure_cache`), stored beside it as
    ``NAME.digest``. A figure whose digest and files are unchanged, in ``out``
    or in ``previous``, is kept (copied from ``previous``), not drawn again.

    Parameters
    ----------
    out : Path
        A folder written by :func:`~quadblf.experiments.paper.run_study`.
    constraints : Constraints
        The bounds every run is measured against (default the paper's).
    progress : callable, optional
        Called with a line per step.
    animations : bool, optional
        True: render the report's GIFs first (:func:`write_report_animations`);
        False: remove those of an earlier run (:func:`remove_report_animations`);
        None (default): embed the GIFs found in ``<variant>/animations/``.
    workers : int, optional
        Processes drawing figures at once (>= 1; 1: all in this process, no
        worker started); default: the cores this process may use, at most
        :data:`MAX_WORKERS`.
    pool : DrawingWorkers, optional
        Workers started ahead for this folder and these bounds (their number
        replaces ``workers``); they are left running.
    previous : Path, optional
        An earlier output of the same study (``quadblf reproduce`` passes the
        folder its new output replaces), whose unchanged figures are copied
        instead of drawn.

    Returns
    -------
    dict
        The table rows, the claims and the figure paths.

    Notes
    -----
    The workers are started with ``spawn``, which imports the calling script
    again in each of them: a script that calls this function must keep its
    own work under ``if __name__ == "__main__":`` (as for any use of
    :mod:`multiprocessing` with ``spawn``), or pass ``workers=1``. The
    ``quadblf`` command and ``python -m quadblf`` need nothing.
    """
    # before anything is read or written: links planted at the folders written here
    # (tables/, VARIANT/figures/, VARIANT/animations/) sent 42 figures and 9 tables outside
    check_folders(out, output_folders())
    workers = _workers(workers)
    if pool is not None and (Path(pool.out) != Path(out) or pool.constraints != constraints):
        raise ValueError(
            f"pool: workers started for {pool.out} and other bounds cannot draw {out}"
        )  # a caller's bug, not input
    manifest, results = load_study(out)
    variants = sorted({e["variant"] for e in manifest["runs"]}, key=VARIANTS.index)
    figures = _draw_figures(
        out,
        (manifest, results, constraints),
        variants,
        progress=progress,
        animations=animations,
        workers=workers,
        pool=pool,
        previous=previous,
    )
    n_fig = sum(len(f) for f in figures.values())
    rows = table_ii(manifest, results)
    claims = evaluate_claims(manifest, results, constraints=constraints)
    runs = summarize_runs(manifest, results)
    tables = out / "tables"
    _write_table_ii(tables, manifest, rows, variants)
    _write_claims(tables, claims)
    baselines, tuned = _write_baselines(tables, manifest, results, variants, constraints)
    write_text_atomic(tables / "runs.csv", _csv(runs))
    write_text_atomic(
        tables / "runs.md",
        "# Runs\n\n" + _md_table(list(runs[0].keys()), [list(r.values()) for r in runs]),
    )
    embedded = _animations(out, variants)
    compact = any(r.compact_every is not None for r in results.values())
    from .bounds_study import bounds_section  # issue 28: "Keeping inside the bounds"
    from .certify_study import certify_section  # issue 29: "How often the bounds hold"

    section = certify_section(out, tables)
    extra = [("certify", *section)] if section is not None else []
    bounds = bounds_section(out, tables)
    extra = ([("bounds", *bounds)] if bounds is not None else []) + extra
    report = _html(
        manifest, rows, claims, runs, figures, constraints, baselines, embedded, tuned, compact,
        extra=extra,
    )  # fmt: skip
    write_text_atomic(out / "report.html", report)
    if progress:
        progress(f"{n_fig} figures, tables and report.html written to {out}")
    return {
        "table2": rows,
        "claims": claims,
        "runs": runs,
        "figures": figures,
        "baselines": baselines,
        "tuned": tuned,
    }


def _with_digests(jobs: list[_Job], study: Study) -> list[_Job]:
    """``jobs``, each with the digest of what it is drawn from (:mod:`.figure_cache`)."""
    manifest, results, constraints = study
    runs: dict[str, str] = {}
    code = figure_cache.code_fingerprint()
    out = []
    for job in jobs:
        sources = _sources(job, manifest)
        for e in sources:
            if e["key"] not in runs:
                runs[e["key"]] = figure_cache.result_digest(results[e["key"]])
        what: tuple[Any, ...] = (job.kind, job.variant, job.key, job.path.name, job.title)
        what += (job.explain,)
        if job.kind == "animation":
            what += (tuple(sorted(ANIMATION_SETTINGS.items())),)
        else:
            what += (constraints, PNG_DPI)
        value = figure_cache.digest(code, what, sources, [runs[e["key"]] for e in sources])
        out.append(dataclasses.replace(job, digest=value))
    return out


def _no_link_below(root: Path, folder: Path) -> bool:
    """Whether no folder from ``root`` (excluded) down to ``folder`` is a symbolic link."""
    return not any(p.is_symlink() for p in [folder, *folder.parents] if root in p.parents)


def _kept(job: _Job, out: Path, previous: Path | None) -> dict[str, str] | None:
    """The report's record of ``job`` if it is kept: its files in ``out``, or in ``previous``
    (copied into ``out``), unchanged since they were drawn from what it is drawn from now."""
    files = _files(job)
    found = figure_cache.kept(job.path, job.digest, files)
    if found is None and previous is not None:
        old = Path(previous) / job.path.relative_to(out)
        if not _no_link_below(Path(previous), old.parent):
            return None
        found = figure_cache.kept(old, job.digest, [old.with_name(f.name) for f in files])
        if found is None:
            return None
        for f in files:  # the files first, then the digest: as _render writes them
            write_bytes_atomic(f, found[1][old.with_name(f.name)])
        figure_cache.write_sidecar(job.path, job.digest, files, found[0])
        found = found[0], {f: found[1][old.with_name(f.name)] for f in files}
    if found is None:
        return None
    stored, data = found
    if job.kind == "animation":
        return {"gif": str(job.path), "size": str(len(data[job.path]))}
    png, svg = files
    if set(stored) != {"title", "width"}:
        return None
    return {
        "title": stored["title"],
        "explain": job.explain,
        "width": stored["width"],
        "png": str(png),
        "svg": str(svg),
        "data": base64.b64encode(data[svg]).decode("ascii"),
    }


def _draw_figures(
    out: Path,
    study: Study,
    variants: list[str],
    *,
    progress: Callable[[str], None] | None,
    animations: bool | None,
    workers: int,
    pool: DrawingWorkers | None,
    previous: Path | None,
) -> dict[str, list[dict[str, str]]]:
    """Draw every figure (and, if ``animations``, the GIFs first) as :func:`build_outputs`
    says, but those kept (:func:`_kept`); each variant's figure records in the report's order."""
    manifest = study[0]
    if animations is not None and not animations:
        remove_report_animations(out)
    jobs = _animation_jobs(out, manifest) if animations else []
    jobs = _with_digests(jobs + _figure_jobs(out, manifest, variants), study)
    records: dict[int, dict[str, str]] = {}
    for i, job in enumerate(jobs):
        rec = _kept(job, out, previous)
        if rec is not None:
            records[i] = rec
    todo = [i for i in range(len(jobs)) if i not in records]
    if pool is not None and len(todo) > 1:
        pool.start()  # deferred where the figures were likely to be kept
    done = None if progress is None else _ordered_progress(jobs, progress)
    if progress is not None:
        n_gif = sum(jobs[i].kind == "animation" for i in todo)
        gifs = f" and {n_gif} animations" if n_gif else ""
        n_proc = pool.workers if pool is not None and pool.executor else min(workers, len(todo))
        kept = f"{len(records)} unchanged since they were drawn, kept"
        if todo:
            kept = f"; {kept}" if records else ""
            progress(f"drawing {len(todo) - n_gif} figures{gifs} on {n_proc} process(es){kept}")
        else:
            progress(f"figures and animations: all {kept}")
    if done is not None:
        for i, rec in records.items():
            done(i, rec)
    drawn = _render_all(
        [jobs[i] for i in todo],
        out,
        study,
        workers=workers,
        done=None if done is None else lambda k, rec: done(todo[k], rec),
        started=pool,
    )
    records.update(zip(todo, drawn, strict=True))
    figures: dict[str, list[dict[str, str]]] = {v: [] for v in variants}
    for i, job in enumerate(jobs):
        if job.kind != "animation":
            figures[job.variant].append(records[i])
    return figures


def _write_table_ii(
    tables: Path, manifest: dict[str, Any], rows: list[dict[str, Any]], variants: list[str]
) -> None:
    """``table2.csv``, ``table2.md`` and ``table2.tex``."""
    length, caution = _run_length(manifest)
    write_text_atomic(tables / "table2.csv", _csv(rows))
    md = [
        "# Table II: RMSE between real and reference states\n",
        f"Ours recomputed from the saved time series (positions in m, angles in deg, {length}); "
        f"paper values as printed; ratio = ours / paper.{caution}\n",
    ]
    tex = []
    for v in variants:
        h, b = _table_ii_wide(rows, v)
        md += [f"\n## {v} variant\n\n", _md_table(h, b)]
        tex.append(_tex_table(h, b, f"Table II reproduced ({v} variant): RMSE ours vs paper"))
    write_text_atomic(tables / "table2.md", "".join(md))
    write_text_atomic(tables / "table2.tex", "\n".join(tex))


def _write_claims(tables: Path, claims: list[Claim]) -> None:
    """``claims.csv`` and ``claims.md``."""
    claim_rows = [c.__dict__ for c in claims]
    write_text_atomic(tables / "claims.csv", _csv(claim_rows))
    write_text_atomic(
        tables / "claims.md",
        "# The paper's claims, measured\n\n"
        + _md_table(
            ["variant", "claim", "paper", "measured", "verdict", "reason"],
            [[c.variant, c.claim, c.paper, c.measured, c.verdict, c.reason] for c in claims],
        ),
    )


def _write_baselines(
    tables: Path,
    manifest: dict[str, Any],
    results: dict[str, SimResult],
    variants: list[str],
    constraints: Constraints,
) -> tuple[dict[str, list[dict[str, Any]]], dict[str, list[dict[str, Any]]]]:
    """The baselines' and the tuned presets' tables of each variant that has them
    (``baselines_<variant>.csv``, ``tuned_<variant>.csv``, ``baselines.md``)."""
    baselines = {
        v: baselines_table(manifest, results, v, constraints=constraints)
        for v in variants
        if any(e["variant"] == v and e.get("group") == "baselines" for e in manifest["runs"])
    }
    tuned: dict[str, list[dict[str, Any]]] = {}
    if baselines:
        bmd = [
            "# The paper's controllers beside the baselines\n\n",
            "Same scenario and the same constraint evaluation for every controller; RMSE over "
            "the whole run (m, deg), largest position error after 10 s (m), effort "
            "(integral of |u|^2 dt), U1 (N), saturation = fraction of samples with a rotor "
            "command out of range, violations of the paper's bounds. Roll and pitch errors are measured against each controller's own "
            "desired attitude (command-filtered in the paper's cascade, unfiltered in the "
            "baselines, whose roll leaves the paper's bound at the reference's step at t = 3 s)."
            "\n",
        ]
        for v, brows in baselines.items():
            write_text_atomic(tables / f"baselines_{v}.csv", _csv(brows))
            bmd += [
                f"\n## {v} variant\n\n",
                _md_table(list(brows[0].keys()), [list(r.values()) for r in brows]),
            ]
        tuned = {
            v: tuned_table(manifest, results, v, constraints=constraints)
            for v in variants
            if any(e["variant"] == v and e.get("group") == "tuned" for e in manifest["runs"])
        }
        for v, trows in tuned.items():
            write_text_atomic(tables / f"tuned_{v}.csv", _csv(trows))
            bmd += [
                f"\n## Each controller tuned with the same budget ({v} variant)\n\n",
                TUNED_NOTE + "\n\n",
                _md_table(list(trows[0].keys()), [list(r.values()) for r in trows]),
            ]
        write_text_atomic(tables / "baselines.md", "".join(bmd))
    return baselines, tuned


TUNED_NOTE = (
    "Each controller's hand-set preset (the rows above) beside its 'tuned' preset on the same "
    "vehicle, plant and reference: presets found by quadblf tune with the same scenario set, "
    "objective, optimiser and budget for every controller (examples/tune_equal_budget.toml: "
    "the Mambo with rotor limits, mass error within +-20 %, CMA-ES; docs/tuning.md). Measured "
    "as the rows above."
)


def _cell(name: str, v: Any, digits: int = 3) -> str:
    """One ``<td>``: numbers right-aligned and unbreakable, verdicts coloured, text wrapping."""
    if isinstance(v, float | int) and not isinstance(v, bool):
        col = column(name)
        shown = v * col.scale if isinstance(v, float) and col.scale != 1.0 else v
        return f'<td class="num">{html.escape(format_number(shown, digits))}</td>'
    text = html.escape(format_number(v))
    cls = VERDICT_CLASSES.get(text)
    if cls:
        return f'<td class="{cls}">{text}</td>'
    # long names (run keys, MAMBO_LIMITS_GAINS, tilt_limit) may break after / and _ only
    text = text.replace("/", "/<wbr>").replace("_", "_<wbr>")
    return f"<td>{text}</td>"


VERDICT_CLASSES = {"holds": "ok", "does not hold": "bad", "not comparable": "nc"}


def _th(col: Column, attrs: str = "") -> str:
    unit = f'<span class="unit">({html.escape(col.unit)})</span>' if col.unit else ""
    title = f' title="{html.escape(col.description)}"' if col.description else ""
    return f"<th{attrs}{title}>{html.escape(col.label)}{unit}</th>"


def _html_table(
    names: list[str],
    rows: list[list[Any]],
    caption: str = "",
    row_ids: list[str] | None = None,
) -> str:
    """A table of named columns: headers in words with units, grouped headers spanning columns.

    ``names`` are the machine names (CSV headers) looked up in
    :data:`~quadblf.experiments.columns.COLUMNS`; the table is wrapped in a
    container that scrolls sideways on a narrow screen. ``row_ids``: an
    ``id`` per row (links to a row), or none.
    """
    cols = [column(n) for n in names]
    grouped = any(c.group for c in cols)
    top, sub = [], []
    i = 0
    while i < len(cols):
        g = cols[i].group
        if not g:
            top.append(_th(cols[i], ' rowspan="2"' if grouped else ""))
            i += 1
            continue
        j = i
        while j < len(cols) and cols[j].group == g:
            sub.append(_th(cols[j]))
            j += 1
        top.append(f'<th colspan="{j - i}" class="group">{html.escape(g)}</th>')
        i = j
    head = "<tr>" + "".join(top) + "</tr>" + ("<tr>" + "".join(sub) + "</tr>" if grouped else "")
    ids = [f" id='{html.escape(i)}'" for i in row_ids] if row_ids else [""] * len(rows)
    body = "".join(
        f"<tr{rid}>" + "".join(_cell(n, v) for n, v in zip(names, row, strict=True)) + "</tr>"
        for rid, row in zip(ids, rows, strict=True)
    )
    cap = f"<caption>{caption}</caption>" if caption else ""
    return (
        f'<div class="tablewrap"><table>{cap}<thead>{head}</thead>'
        f"<tbody>{body}</tbody></table></div>"
    )


def _html_table_ii(rows: list[dict[str, Any]], variant: str) -> str:
    """Table II with one row per axis and, per controller, ours / paper / ratio (fits 1280 px)."""
    ctrls = [
        c
        for c in CONTROLLER_ORDER
        if any(r["variant"] == variant and r["controller"] == c for r in rows)
    ]
    sel = {(r["controller"], r["axis"]): r for r in rows if r["variant"] == variant}
    top = ['<th rowspan="2">Axis</th>', '<th rowspan="2">Unit</th>']
    sub = []
    for c in ctrls:
        status = sel[(c, AXES[0])]["status"]
        extra = "" if status == Status.COMPLETED.value else f" ({html.escape(status)})"
        top.append(f'<th colspan="3" class="group">{html.escape(registry.label(c))}{extra}</th>')
        sub += ["<th>ours</th>", "<th>paper</th>", '<th title="ours / paper">ratio</th>']
    body = []
    for a in AXES:
        cells = [f"<td>{AXIS_SYMBOLS[a]}</td>", f"<td>{UNITS[a]}</td>"]
        for c in ctrls:
            r = sel[(c, a)]
            cells += [
                _cell("ours", r["ours"], 4),
                f'<td class="num">{html.escape(str(r["paper"]))}</td>',
                _cell("ratio", r["ratio"], 3),
            ]
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        '<div class="tablewrap"><table><thead><tr>'
        + "".join(top)
        + "</tr><tr>"
        + "".join(sub)
        + "</tr></thead><tbody>"
        + "".join(body)
        + "</tbody></table></div>"
    )


def _glossary(names: list[str]) -> str:
    """``<dl>`` of the columns' descriptions; the columns of one group share an entry."""
    entries: dict[str, tuple[str, list[str]]] = {}
    for n in dict.fromkeys(names):
        col = COLUMNS.get(n)
        if col is None or not col.description:
            continue
        key = col.group or n
        if key not in entries:
            label = col.group or col.label
            entries[key] = (label, [])
        entries[key][1].append(n)
    items = []
    for label, members in entries.values():
        cols = [COLUMNS[m] for m in members]
        units = ", ".join(dict.fromkeys(c.unit for c in cols if c.unit))
        parts = ", ".join(
            f"{html.escape(c.label)} <code>{html.escape(m)}</code>"
            if len(cols) > 1
            else f"<code>{html.escape(m)}</code>"
            for c, m in zip(cols, members, strict=True)
        )
        unit = f" ({html.escape(units)})" if units else ""
        items.append(
            f"<dt>{html.escape(label)}{unit}: {parts}</dt><dd>{html.escape(cols[0].description)}</dd>"
        )
    return "<dl class='glossary'>" + "".join(items) + "</dl>"


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.45}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
.tablewrap{max-width:100%;overflow-x:auto;margin:1em 0}
table{border-collapse:collapse;font-size:.76em}th,td{border:1px solid #ccc;padding:.25em .3em;
vertical-align:top;overflow-wrap:break-word}
th{background:#f3f3f3;font-weight:600;vertical-align:bottom;text-align:center}th.group{vertical-align:middle}
th .unit{display:block;font-weight:normal;color:#555;white-space:nowrap}
td.num{text-align:right;white-space:nowrap;font-variant-numeric:tabular-nums}
td.ok{background:#e3f5e1}td.bad{background:#fbe3e1}td.nc{background:#f6f0d8}
caption{caption-side:top;text-align:left;font-size:.95em;color:#444;padding:.2em 0}
dl.glossary{font-size:.85em;columns:2 28em;column-gap:2em}dl.glossary dt{font-weight:600;break-after:avoid}
dl.glossary dd{margin:0 0 .5em 1em;break-inside:avoid}
figure{margin:1.5em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.9em;color:#444}figcaption .file{font-family:monospace;color:#777}
pre{background:#f7f7f7;padding:.8em;overflow-x:auto;font-size:.8em}.note{color:#555;font-size:.9em}
section.summary{background:#f8f9fb;border:1px solid #dde;border-radius:4px;padding:0 1.2em .6em;
margin-top:1.5em}section.summary h2{margin-top:.6em}table.verdicts{font-size:.85em}
table.verdicts td.ok a,table.verdicts td.bad a,table.verdicts td.nc a{color:inherit}
ul.left-out li{margin:.25em 0}
#contents>ol{columns:2 24em;column-gap:2em;margin:.4em 0}#contents li{break-inside:avoid}
#contents ol ol{display:inline;padding:0}#contents ol ol:before{content:": "}
#contents ol ol li{display:inline}#contents ol ol li+li:before{content:", "}
:target{scroll-margin-top:.5em}tr:target td{outline:2px solid #c90}
@page{size:A4;margin:12mm}
@media print{
body{max-width:none;margin:0;padding:0;font-size:9pt}
.tablewrap{overflow:visible}
table{font-size:5.6pt;width:100%}th,td{padding:1px 1.5px}th .unit{white-space:normal}
h2,h3{break-after:avoid}figure,tr{break-inside:avoid}
pre{white-space:pre-wrap;overflow:visible}
}
"""


REAL_VARIANT = "mambo"
"""The variant that flies the real Mambo (rotor limits): the summary ranks its runs."""

POSITION_AXES = tuple(a for a in AXES if UNITS[a] == "m")
"""The position axes of the tables (x, y, z)."""


def position_rmse(row: dict[str, Any]) -> float:
    """The position RMSE of a run: the RMS over the whole run of ``‖(e_x, e_y, e_z)‖``.

    Equal to ``√(RMSE_x² + RMSE_y² + RMSE_z²)`` (the mean of a sum is the sum
    of the means), from the run's row of the runs table.

    Parameters
    ----------
    row : dict
        A row of :func:`~quadblf.experiments.paper.summarize_runs` (``rmse_x``,
        ``rmse_y``, ``rmse_z`` in m).

    Returns
    -------
    float
        Metres; NaN if an axis has none.
    """
    values = [row.get(f"rmse_{a}") for a in POSITION_AXES]
    numbers = [float(v) for v in values if isinstance(v, int | float)]
    if len(numbers) < len(values):
        return math.nan
    return math.sqrt(sum(v * v for v in numbers))


def tracking_ranking(
    manifest: dict[str, Any], runs: list[dict[str, Any]], variant: str
) -> list[dict[str, Any]]:
    """The runs of ``variant`` that completed, best tracking (lowest position RMSE) first.

    A run that stopped early (tilt limit, barrier left, non-finite state) is
    left out: its RMSE covers only the time it flew.

    Parameters
    ----------
    manifest : dict
        The study's manifest.
    runs : list of dict
        :func:`~quadblf.experiments.paper.summarize_runs` of the study (a row
        per manifest entry, in its order).
    variant : str
        The variant whose runs are ranked.

    Returns
    -------
    list of dict
        ``key``, ``controller``, ``group``, ``note`` and ``position_rmse``
        (:func:`position_rmse`, m) of each run, in ascending ``position_rmse``
        (runs without a finite one are left out).
    """
    ranked = []
    for e, row in zip(manifest["runs"], runs, strict=True):
        if e["variant"] != variant or row["status"] != Status.COMPLETED.value:
            continue
        value = position_rmse(row)
        if math.isfinite(value):
            ranked.append(
                {
                    "key": e["key"],
                    "controller": e["controller"],
                    "group": e.get("group", "paper"),
                    "main": bool(e["main"]),
                    "note": note_text(e["note"]),
                    "position_rmse": value,
                }
            )
    return sorted(ranked, key=lambda r: r["position_rmse"])


def _anchor(*parts: str) -> str:
    """A stable ``id`` from words and names: lower case, runs of other characters as ``-``."""
    import re

    return re.sub(r"[^a-z0-9_]+", "-", "-".join(parts).lower()).strip("-")


def _link(anchor: str, text: str) -> str:
    return f"<a href='#{html.escape(anchor)}'>{text}</a>"


def _label(controller: str) -> str:
    """A controller as the report names it (its class's ``label``, :func:`registry.label`)."""
    return html.escape(registry.label(controller))


def _summary(
    manifest: dict[str, Any],
    claims: list[Claim],
    runs: list[dict[str, Any]],
    figures: dict[str, list[dict[str, str]]],
    animations: list[dict[str, str]],
    compact: bool,
    anchors: dict[str, str],
) -> str:
    """The report's first section: the verdicts, the best tracking on the real Mambo, what was
    left out. ``anchors``: section name -> id of the sections it links to."""
    variants = list(figures)
    out = _summary_claims(claims, variants, anchors)
    out += _summary_best(manifest, runs, variants, anchors)
    left = _left_out_runs(manifest, runs, figures)
    left += _left_out_rest(manifest, claims, variants, animations, compact, anchors)
    out.append(
        "<p><b>Left out</b>:</p><ul class='left-out'>"
        + "".join(f"<li>{x}</li>" for x in left)
        + "</ul>"
    )
    return "".join(out)


def _summary_claims(claims: list[Claim], variants: list[str], anchors: dict[str, str]) -> list[str]:
    """The summary's verdicts: a line of counts per variant and a table, a claim per row."""
    out = []
    # the paper's claims: one row per claim, one column per variant
    by_claim: dict[str, dict[str, tuple[str, str]]] = {}
    for v in variants:
        for i, c in enumerate([c for c in claims if c.variant == v], 1):
            by_claim.setdefault(c.claim, {})[v] = (c.verdict, _anchor("claim", v, str(i)))
    if by_claim:
        counts = []
        for v in variants:
            verdicts = [c.verdict for c in claims if c.variant == v]
            if verdicts:
                n = {k: verdicts.count(k) for k in VERDICT_CLASSES}
                rest = [
                    f"{html.escape(k)}: {n[k]}" for k in VERDICT_CLASSES if k != "holds" and n[k]
                ]
                counts.append(
                    f"{html.escape(v)} variant, {n['holds']} of {len(verdicts)} hold"
                    + (f" ({', '.join(rest)})" if rest else "")
                )
        head = "".join(f"<th>{html.escape(v)} variant</th>" for v in variants)
        body = []
        for claim, cells in by_claim.items():
            row = [f"<td>{html.escape(claim)}</td>"]
            for v in variants:
                if v not in cells:
                    row.append("<td>—</td>")
                    continue
                verdict, anchor = cells[v]
                cls = VERDICT_CLASSES.get(verdict, "")
                row.append(f"<td class='{cls}'>{_link(anchor, html.escape(verdict))}</td>")
            body.append("<tr>" + "".join(row) + "</tr>")
        out += [
            f"<p><b>The paper's claims</b> ({_link(anchors['claims'], 'measured below')}; "
            f"verdicts computed from the data, against the bounds given under "
            f"{_link('variants', 'Variants')}): " + "; ".join(counts) + ".</p>",
            "<div class='tablewrap'><table class='verdicts'><thead><tr><th>Claim</th>"
            + head
            + "</tr></thead><tbody>"
            + "".join(body)
            + "</tbody></table></div>",
        ]
    else:
        out.append(
            "<p><b>The paper's claims</b>: none measured (a variant's three main runs are "
            "needed to compare them).</p>"
        )
    return out


def _summary_best(
    manifest: dict[str, Any],
    runs: list[dict[str, Any]],
    variants: list[str],
    anchors: dict[str, str],
) -> list[str]:
    """The summary's best tracking on the real Mambo (nothing without its variant)."""
    out = []
    # the best tracking on the real Mambo
    metric = (
        "position RMSE: the RMS over the whole run of ‖(e<sub>x</sub>, e<sub>y</sub>, "
        "e<sub>z</sub>)‖ = √(RMSE<sub>x</sub>² + RMSE<sub>y</sub>² + RMSE<sub>z</sub>²)"
    )
    if REAL_VARIANT in variants:
        ranked = tracking_ranking(manifest, runs, REAL_VARIANT)
        n_runs = sum(e["variant"] == REAL_VARIANT for e in manifest["runs"])
        if ranked:
            best = ranked[0]
            paper = [r for r in ranked if r["main"]]

            def run(r: dict[str, Any]) -> str:
                return (
                    f"<b>{_label(r['controller'])}</b>, {format_number(r['position_rmse'])} m "
                    f"(<code>{html.escape(r['key'])}</code>: {html.escape(r['note'])})"
                )

            text = (
                f"<p><b>Best tracking on the real Mambo</b> (the {REAL_VARIANT} variant, with "
                f"rotor limits): {run(best)}"
            )
            if len(ranked) > 1:
                text += f"; next {run(ranked[1])}"
            if paper and paper[0] is not best:
                text += f"; the best of the paper's controllers as set: {run(paper[0])}"
            text += (
                f". Ranked by {metric}, lowest first, among the {len(ranked)} of the variant's "
                f"{n_runs} runs that completed"
            )
            see = [_link(anchors["runs"], "runs")]
            if f"baselines-{REAL_VARIANT}" in anchors:
                see.append(_link(anchors[f"baselines-{REAL_VARIANT}"], "baselines"))
            if f"tuned-{REAL_VARIANT}" in anchors:
                see.append(_link(anchors[f"tuned-{REAL_VARIANT}"], "tuned presets"))
            out.append(text + " (every run's numbers: " + ", ".join(see) + ").</p>")
        else:
            out.append(
                f"<p><b>Best tracking on the real Mambo</b>: none of the {REAL_VARIANT} "
                "variant's runs completed.</p>"
            )
    return out


def _left_out_runs(
    manifest: dict[str, Any],
    runs: list[dict[str, Any]],
    figures: dict[str, list[dict[str, str]]],
) -> list[str]:
    """What was left out: the variants not run, the runs that stopped before the end."""
    variants = list(figures)
    # what was left out, and why
    left = []
    missing = [v for v in VARIANTS if v not in variants]
    for v in missing:
        left.append(
            f"The {html.escape(v)} variant was not run (<code>quadblf reproduce --variant "
            f"{html.escape(variants[0]) if variants else 'all'}</code>)"
            + (": no ranking on the real Mambo." if v == REAL_VARIANT else ".")
        )
    stems = {
        (v, Path(f["svg"]).stem): _anchor("fig", v, Path(f["svg"]).stem)
        for v, figs in figures.items()
        for f in figs
    }
    stopped = []
    for e, summary in zip(manifest["runs"], runs, strict=True):
        if summary["status"] == Status.COMPLETED.value:
            continue
        figure = stems.get((e["variant"], _failure_stem(e["key"])))
        name = f"<code>{html.escape(e['key'])}</code>"
        stopped.append(
            (_link(figure, name) if figure else name)
            + f" ({html.escape(summary['status'])} at {format_number(summary['t_end'])} s)"
        )
    if stopped:
        left.append(
            "Runs that stopped before the end (their numbers cover only the time they flew; "
            "left out of the ranking; a link opens the figure of why): " + ", ".join(stopped) + "."
        )
    return left


def _left_out_rest(
    manifest: dict[str, Any],
    claims: list[Claim],
    variants: list[str],
    animations: list[dict[str, str]],
    compact: bool,
    anchors: dict[str, str],
) -> list[str]:
    """What was left out: claims not measured or not comparable, animations, every
    sample's series, the paper's run length."""
    left = []
    for v in variants:
        if not any(c.variant == v for c in claims):
            left.append(
                f"No claims measured in the {html.escape(v)} variant: its three main runs are "
                "not all in the study."
            )
    not_comparable = [c for c in claims if c.verdict == "not comparable"]
    if not_comparable:
        left.append(
            f"{len(not_comparable)} claim verdict(s) not comparable (a run they need stopped "
            f"early): {_link(anchors['claims'], 'reasons in the claims table')}."
        )
    if "animations" in anchors:
        animated = sorted({a["file"].split("/", 1)[0] for a in animations})
        others = [v for v in variants if v not in animated]
        left.append(
            f"{_link(anchors['animations'], f'{len(animations)} animations')}: the main runs of "
            f"the {', '.join(html.escape(v) for v in animated)} variant"
            + (
                f"; none of the {', '.join(html.escape(v) for v in others)} variant "
                "(<code>quadblf animate RUN_DIR --out FILE.gif</code> makes any run's)."
                if others
                else "."
            )
        )
    else:
        left.append(
            "No animations: the report was built without them (<code>quadblf reproduce "
            "--no-animations</code>); <code>quadblf animate RUN_DIR --out FILE.gif</code> "
            "makes any run's."
        )
    if compact:
        left.append(
            "The saved time series are compact (a plotting sample of each run; every number "
            "was computed from every sample before saving): to measure the claims again "
            "against other bounds, run <code>quadblf reproduce --timeseries parquet</code>."
        )
    durations = sorted({float(e["settings"]["simulation"]["duration"]) for e in manifest["runs"]})
    if durations and durations != [PAPER_DURATION]:
        span = " to ".join(dict.fromkeys(f"{d:g}" for d in (durations[0], durations[-1])))
        left.append(
            f"Runs of {span} s, not the paper's {PAPER_DURATION:g} s: the ratios of "
            f"{_link('table-ii', 'Table II')} compare runs of different lengths."
        )
    return left


def _html(
    manifest: dict[str, Any],
    rows: list[dict[str, Any]],
    claims: list[Claim],
    runs: list[dict[str, Any]],
    figures: dict[str, list[dict[str, str]]],
    constraints: Constraints,
    baselines: dict[str, list[dict[str, Any]]] | None = None,
    animations: list[dict[str, str]] | None = None,
    tuned: dict[str, list[dict[str, Any]]] | None = None,
    compact: bool = False,
    extra: Sequence[tuple[str, str, str]] = (),
) -> str:
    """The report's HTML; ``extra``: sections ``(id, title, body)`` placed before the
    paper's claims (the certify table)."""
    length, caution = _run_length(manifest)
    toc: list[tuple[int, str, str]] = []  # level, id, title (HTML)

    def heading(level: int, anchor: str, title: str) -> str:
        toc.append((level, anchor, title))
        return f"<h{level} id='{html.escape(anchor)}'>{title}</h{level}>"

    anchors = {"claims": "claims", "runs": "runs"}
    for v in baselines or {}:
        anchors[f"baselines-{v}"] = _anchor("baselines", v)
    for v in tuned or {}:
        anchors[f"tuned-{v}"] = _anchor("tuned", v)
    if animations:
        anchors["animations"] = "animations"
    summary_head = heading(2, "summary", "Summary")
    parts = [
        *_html_start(manifest, length),
        "<section class='summary'>" + summary_head,
        _summary(manifest, claims, runs, figures, animations or [], compact, anchors),
        "</section>",
    ]
    toc_at = len(parts)  # the contents go after the summary, once every heading is known
    parts += _html_runs(heading, manifest, rows, runs, figures, constraints, baselines)
    parts += _html_baselines(heading, anchors, baselines, tuned)
    parts += _html_claims(heading, claims, extra)
    parts += _html_animations(heading, anchors, animations)
    parts += _html_figures(heading, figures)
    parts += _html_settings(heading, manifest)
    parts.insert(toc_at, _contents(toc))
    parts.append("</body></html>")
    return "\n".join(parts)


Heading = Callable[[int, str, str], str]
"""``heading(level, id, title)``: an ``<h2>``/``<h3>`` of the report, entered in its contents."""


def _html_start(manifest: dict[str, Any], length: str) -> list[str]:
    """The document's head, title and the line on the software and the runs."""
    return [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>quadblf: reproduction of Khadhraoui, Zouaoui &amp; Saad (2023)</title>",
        f"<style>{CSS}</style></head><body>",
        "<h1>Reproduction of <i>Barrier Lyapunov function and adaptive backstepping-based control of a "
        "quadrotor UAV</i> (Khadhraoui, Zouaoui &amp; Saad, Robotica 2023)</h1>",
        f"<p class='note'>quadblf {html.escape(manifest['version'])}, created {html.escape(manifest['created'])}; "
        f"Python {html.escape(manifest['python'])}, NumPy {html.escape(manifest['numpy'])}, numba "
        f"{html.escape(manifest['numba'])}. {len(manifest['runs'])} runs ({html.escape(length)}); "
        f"simulation wall time {manifest['wall_time_s']:.1f} s.</p>",
    ]


def _html_runs(
    heading: Heading,
    manifest: dict[str, Any],
    rows: list[dict[str, Any]],
    runs: list[dict[str, Any]],
    figures: dict[str, list[dict[str, str]]],
    constraints: Constraints,
    baselines: dict[str, list[dict[str, Any]]] | None,
) -> list[str]:
    """The sections Variants, Runs (with the glossary) and Table II."""
    length, caution = _run_length(manifest)
    parts: list[str] = []
    parts += [
        heading(2, "variants", "Variants"),
        "<p class='note'>z points down (the paper's frame): z<sub>d</sub> = 1 m is one metre "
        "below the start. Errors in plots are actual − desired. The constraint bounds used to "
        "measure every run (the paper's, section 7.3, unless set otherwise): "
        + ", ".join(format_bound(a, b) for a, b in constraints.to_dict().items())
        + ".</p>",
        "<ul>"
        "<li><b>paper</b>: the model as printed (no rotor limits, nominal parameters, the paper's gains).</li>"
        f"<li><b>mambo</b>: rotor-speed limits of the real Mambo ({MAMBO.omega_min:.1f}–"
        f"{MAMBO.omega_max:.1f} rad/s); the adaptive run's plant differs from its nominal model "
        f"({html.escape(mismatch_text())}); documented gain sets where the paper's fail under "
        "limits (the paper's gains are run too: <code>*_paper_gains</code>).</li></ul>",
        heading(2, "runs", "Runs"),
        _html_table(list(runs[0].keys()), [list(r.values()) for r in runs]),
        heading(3, "columns", "What the columns mean"),
        _glossary(list(runs[0].keys()) + [k for b in (baselines or {}).values() for k in b[0]]),
        heading(2, "table-ii", "Table II: RMSE between real and reference states"),
        f"<p class='note'>Ours: {html.escape(length)}, recomputed from the saved time series; positions in m, angles in "
        "deg. Paper: as printed (its typos kept, e.g. <code>01,037</code>). Ratio = ours / paper."
        f"{html.escape(caution)}</p>",
    ]
    for v in figures:
        parts += [heading(3, _anchor("table-ii", v), f"{v} variant"), _html_table_ii(rows, v)]
    return parts


def _html_baselines(
    heading: Heading,
    anchors: dict[str, str],
    baselines: dict[str, list[dict[str, Any]]] | None,
    tuned: dict[str, list[dict[str, Any]]] | None,
) -> list[str]:
    """The baselines' tables and the tuned presets' (nothing where the study has none)."""
    parts: list[str] = []
    if baselines:
        parts += [
            heading(2, "baselines", "The paper's controllers beside the baselines"),
            "<p class='note'>Each baseline (<code>docs/controllers.md</code>) with its default "
            "preset on the variant's scenario (rotor limits in the mambo variant), measured as the "
            "paper's runs are: RMSE over the whole run (m, deg), largest position error after "
            "10 s (m), effort (∫|u|² dt), U1 (N), saturation fraction, violations of the paper's "
            "bounds. Roll and pitch errors are measured against each controller's own desired "
            "attitude: the paper's cascade tracks a command-filtered one, the baselines an "
            "unfiltered one, whose jump at the reference's step (t = 3 s) the vehicle cannot "
            "follow at once — that is where the baselines' roll leaves the paper's ±π/10 "
            "bound. Figures <code>baselines_errors</code> and <code>baselines_thrust</code> "
            "below.</p>",
        ]
        for v, brows in baselines.items():
            parts += [
                heading(3, anchors[f"baselines-{v}"], f"{v} variant"),
                _html_table(list(brows[0].keys()), [list(r.values()) for r in brows]),
            ]
    for v, trows in (tuned or {}).items():
        parts += [
            heading(
                2,
                anchors[f"tuned-{v}"],
                f"Each controller tuned with the same budget ({v} variant)",
            ),
            f"<p class='note'>{html.escape(TUNED_NOTE)}</p>",
            # the group column tells the pair apart; the gains notes are in tuned_<variant>.csv
            _html_table(
                [k for k in trows[0] if k != "gains"],
                [[v for k, v in r.items() if k != "gains"] for r in trows],
            ),
        ]
    return parts


def _html_claims(
    heading: Heading, claims: list[Claim], extra: Sequence[tuple[str, str, str]]
) -> list[str]:
    """The ``extra`` sections (the certify table), then the claims table."""
    parts: list[str] = []
    # a row id per claim, the i-th of its variant (the summary links to each)
    order = {v: 0 for v in dict.fromkeys(c.variant for c in claims)}
    claim_ids = []
    for c in claims:
        order[c.variant] += 1
        claim_ids.append(_anchor("claim", c.variant, str(order[c.variant])))
    for anchor, title, body in extra:
        parts += [heading(2, anchor, html.escape(title)), body]
    parts += [
        heading(2, "claims", "The paper's claims, measured"),
        _html_table(
            ["variant", "claim", "paper", "measured", "verdict", "reason"],
            [[c.variant, c.claim, c.paper, c.measured, c.verdict, c.reason] for c in claims],
            row_ids=claim_ids,
        ),
    ]
    return parts


def _html_animations(
    heading: Heading, anchors: dict[str, str], animations: list[dict[str, str]] | None
) -> list[str]:
    """The GIFs (nothing without them)."""
    parts: list[str] = []
    if animations:
        parts += [
            heading(2, anchors["animations"], "The flights in 3-D"),
            "<p class='note'>Made by <code>quadblf animate</code> (body frame from the attitude: "
            "body x red, body y green, thrust blue; reference path dashed, flown trace orange; "
            "position errors, tilt and U1 with a time cursor; height = −z). 3 s of flight per "
            "second; a full-size MP4 of any run: <code>quadblf animate RUN_DIR --out "
            "FILE.mp4</code>.</p>",
        ]
        for a in animations:
            parts.append(
                f"<figure class='animation'><img alt='animation: {html.escape(a['title'])}' "
                f"src='data:image/gif;base64,{a['data']}'><figcaption>{html.escape(a['title'])}: "
                f"{html.escape(a['about'])} <span class='file'>{html.escape(a['file'])}</span>"
                "</figcaption></figure>"
            )
    return parts


def _html_figures(heading: Heading, figures: dict[str, list[dict[str, str]]]) -> list[str]:
    """Every variant's figures, embedded as SVG."""
    parts: list[str] = []
    for v, figs in figures.items():
        parts.append(heading(2, _anchor("figures", v), f"Figures: {v} variant"))
        for f in figs:
            stem = Path(f["svg"]).stem
            parts.append(
                f"<figure id='{_anchor('fig', v, stem)}'><img alt='{html.escape(f['title'])}' "
                f"width='{f['width']}' src='data:image/svg+xml;base64,{f['data']}'>"
                f"<figcaption>{html.escape(f['explain'])} <span class='file'>"
                f"{html.escape(stem)}.svg|png</span></figcaption></figure>"
            )
    return parts


def _html_settings(heading: Heading, manifest: dict[str, Any]) -> list[str]:
    """Every run's settings, folded."""
    parts: list[str] = []
    parts.append(heading(2, "settings", "Settings of every run"))
    for e in manifest["runs"]:
        parts.append(
            f"<details id='{_anchor('settings', e['key'])}'><summary>{html.escape(e['key'])}: "
            f"{html.escape(note_text(e['note']))}</summary><pre>"
            f"{html.escape(json.dumps(e['settings'], indent=1))}</pre></details>"
        )
    return parts


def _contents(toc: list[tuple[int, str, str]]) -> str:
    """The table of contents: a link to every ``h2``, its ``h3`` nested under it."""
    out: list[str] = []
    nested = False
    for level, anchor, title in toc:
        if level == 2 or not out:
            if out:
                out.append("</ol></li>" if nested else "</li>")
            out.append(f"<li>{_link(anchor, title)}")
            nested = False
        else:
            if not nested:
                out.append("<ol>")
                nested = True
            out.append(f"<li>{_link(anchor, title)}</li>")
    if out:
        out.append("</ol></li>" if nested else "</li>")
    return (
        "<nav id='contents' aria-label='Contents'><h2>Contents</h2><ol class='toc'>"
        + "".join(out)
        + "</ol></nav>"
    )
