"""The paper's comparison study (section 7): runs, Table II, claims.

Two variants:

``paper``
    The model as printed: no rotor limits, nominal parameters, the paper's
    gains for all three controllers (sections 7.1-7.3).
``mambo``
    The real Mambo: rotor-speed limits on; the adaptive run flies a plant
    whose parameters differ from its nominal model (mass +30 %, Ix +20 %,
    Iy -20 %, Iz +20 %: the "unknown parameters" of section 5). Where the
    paper's gains fail under the limits, the documented gain sets are used
    (:data:`~quadblf.control.MAMBO_LIMITS_GAINS`,
    :data:`~quadblf.control.BLF_MAMBO_GAINS`); the paper's gains are run too
    (``*_paper_gains``) so their failure is on record.

Every number here is computed from every sample of each run
(:func:`report_quantities`): by ``quadblf reproduce`` before it saves a
study, and again from the saved time series when they hold every sample
(``--timeseries csv|parquet``). A ``compact`` study (the default) keeps
the numbers in each run's ``metrics.json`` and a plotting sample of its
series, so ``quadblf plot DIR`` rebuilds the same tables, and the same
figures from the same samples, from data alone.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._compile.warmup import _cores
from .._names import TABLE_AXES
from ..control import (
    BLF,
    BLF_MAMBO_GAINS,
    MAMBO_LIMITS_GAINS,
    Adaptive,
    Backstepping,
    Controller,
    registry,
)
from ..errors import ConfigError, check_int
from ..files import write_json
from ..model.constraints import PAPER_CONSTRAINTS, Constraints, constraint_violations
from ..model.dynamics import PlantSettings
from ..model.parameters import MAMBO, VehicleParams
from ..references import PaperTrajectory, Reference
from ..results.metrics import convergence_time, summary, thrust_peak, thrust_steady
from ..results.result import SimResult, load_result
from ..results.status import Status
from ..results.table import report_cells
from ..sim.settings import SimSettings
from ..sim.single import simulate
from .columns import format_bound

__all__ = [
    "StudyRun",
    "study_runs",
    "run_study",
    "load_study",
    "table_ii",
    "evaluate_claims",
    "PAPER_TABLE_II",
    "PAPER_HEAVE_FORCE",
    "MISMATCH",
    "mismatch_text",
    "CONTROLLER_ORDER",
    "VARIANTS",
    "check_manifest",
    "baseline_names",
    "baseline_runs",
    "baselines_table",
    "report_quantities",
    "tuned_runs",
    "tuned_table",
    "OWN_COLUMNS",
]

VARIANTS = ("paper", "mambo")
CONTROLLER_ORDER = registry.paper_controllers()  # backstepping, adaptive, blf
AXES = TABLE_AXES  # the order of the tables
UNITS = {"x": "m", "y": "m", "z": "m", "phi": "deg", "theta": "deg", "psi": "deg"}

MISMATCH = {"m": 0.3, "Ix": 0.2, "Iy": -0.2, "Iz": 0.2}
"""Relative errors of the true plant against the adaptive run's nominal model (mambo variant)."""


def mismatch_text(errors: dict[str, float] | None = None) -> str:
    """Relative parameter errors in words, for notes and the report.

    Parameters
    ----------
    errors : dict, optional
        Parameter name -> relative error of the true plant; default :data:`MISMATCH`.

    Returns
    -------
    str
        ``"m +30 %, Ix +20 %, Iy −20 %, Iz +20 %"`` (percent, the minus sign U+2212).
    """
    items = (MISMATCH if errors is None else errors).items()
    return ", ".join(f"{k} {100 * v:+.3g} %".replace("-", "−") for k, v in items)


def note_text(note: str) -> str:
    """A run's note as the report shows it, for a study saved by an older quadblf.

    Notes once held the mismatch as a Python dict (``plant mismatch {'m':
    0.3, ...}``); such a dict of numbers is written as :func:`mismatch_text`
    writes it, so ``quadblf plot`` of an old folder shows no repr either.

    Parameters
    ----------
    note : str
        The ``note`` of a manifest entry.

    Returns
    -------
    str
        The note, every dict of numbers in it in words.
    """
    import ast
    import re

    def words(found: re.Match[str]) -> str:
        try:
            value = ast.literal_eval(found.group(0))
        except (ValueError, SyntaxError, MemoryError, RecursionError):
            return found.group(0)
        if isinstance(value, dict) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value.values()
        ):
            return mismatch_text({str(k): float(v) for k, v in value.items()})
        return found.group(0)

    return re.sub(r"\{[^{}]*\}", words, note)


# Table II as printed (strings kept: the table has typos such as "01,037")
PAPER_TABLE_II: dict[str, dict[str, str]] = {
    "backstepping": {
        "x": "78e-4",
        "y": "1.9203e-4",
        "z": "4.4152e-9",
        "phi": "0.3445",
        "theta": "01,037",
        "psi": "6.4722e-12",
    },
    "adaptive": {
        "x": "8.6405e-4",
        "y": "15e-4",
        "z": "4.4042e-9",
        "phi": "6.6111e-4",
        "theta": "0.0182",
        "psi": "5.9191e-15",
    },
    "blf": {
        "x": "8.4716e-4",
        "y": "16e-4",
        "z": "0.2692e-4",
        "phi": "5.227e-28",
        "theta": "5.227e-28",
        "psi": "5.267e-31",
    },
}
PAPER_HEAVE_FORCE = {"blf": 0.6, "adaptive": 0.8, "backstepping": 0.9}
"""Section 7.4: heave force 'needed to stabilize the quadrotor' (N)."""


def paper_value(controller: str, axis: str) -> float:
    """A Table II entry as a float (NaN where the printed value cannot be read, e.g. '01,037')."""
    text = PAPER_TABLE_II[controller][axis]
    try:
        return float(text)
    except ValueError:
        return math.nan


@dataclass(frozen=True)
class StudyRun:
    """One run of the study."""

    variant: str
    name: str
    controller: Controller
    vehicle: VehicleParams = MAMBO
    plant: PlantSettings = field(default_factory=PlantSettings)
    reference: Reference = field(default_factory=PaperTrajectory)
    settings: SimSettings = field(default_factory=SimSettings)
    main: bool = True
    note: str = ""
    group: str = "paper"
    """``paper`` (the paper's controllers) or ``baselines`` (the controllers researchers
    compare against, registered beside the paper's)."""

    @property
    def key(self) -> str:
        """``variant/name``: the run's folder below the output directory."""
        return f"{self.variant}/{self.name}"

    @property
    def kind(self) -> str:
        """The controller type (``backstepping``, ``adaptive``, ``blf``)."""
        return self.controller.name


def baseline_names() -> tuple[str, ...]:
    """The registered built-in compiled controllers that are not the paper's: the baselines
    (the host ones, MPC and the CBF filters, have their own section)."""
    return tuple(
        n
        for n in registry.names("compiled")
        if n not in CONTROLLER_ORDER and registry.get(n).kind < registry.USER_KIND_BASE
    )


def baseline_runs(variant: str, settings: SimSettings) -> list[StudyRun]:
    """Each baseline with its default preset on the variant's plant (rotor limits for mambo)."""
    plant = PlantSettings(rotor_saturation=variant == "mambo")
    runs = []
    for name in baseline_names():
        cls = registry.get(name)
        runs.append(
            StudyRun(
                variant,
                f"baseline_{name}",
                registry.make(cls),
                plant=plant,
                settings=settings,
                main=False,
                group="baselines",
                note=f"{cls.default_preset} preset"
                + ("; rotor limits" if plant.rotor_saturation else ""),
            )
        )
    return runs


def study_runs(
    variants: Sequence[str] = VARIANTS, *, duration: float = 30.0, baselines: bool = True
) -> list[StudyRun]:
    """The runs of the paper study for the given variants (section 7 settings).

    With ``baselines``, each variant also runs every baseline controller
    (:func:`baseline_runs`) on the same scenario.
    """
    settings = SimSettings(duration=duration)
    runs: list[StudyRun] = []
    for v in variants:
        if v == "paper":
            runs += [
                StudyRun(
                    v, "backstepping", Backstepping(), settings=settings, note="paper gains (7.1)"
                ),
                StudyRun(
                    v,
                    "adaptive",
                    Adaptive.preset("paper"),
                    settings=settings,
                    note="paper gains (7.2)",
                ),
                StudyRun(
                    v,
                    "blf",
                    BLF.preset("paper"),
                    settings=settings,
                    note="paper gains and bounds (7.3)",
                ),
            ]
        elif v == "mambo":
            sat = PlantSettings(rotor_saturation=True)
            true = MAMBO.with_errors(**MISMATCH)
            runs += [
                StudyRun(
                    v,
                    "backstepping",
                    Backstepping(),
                    plant=sat,
                    settings=settings,
                    note="paper gains; rotor limits",
                ),
                StudyRun(
                    v,
                    "adaptive",
                    Adaptive(gains=MAMBO_LIMITS_GAINS, nominal=MAMBO),
                    vehicle=true,
                    plant=sat,
                    settings=settings,
                    note="MAMBO_LIMITS_GAINS; rotor limits; plant mismatch " + mismatch_text(),
                ),
                StudyRun(
                    v,
                    "blf",
                    BLF(gains=BLF_MAMBO_GAINS),
                    plant=sat,
                    settings=settings,
                    note="BLF_MAMBO_GAINS; rotor limits",
                ),
                StudyRun(
                    v,
                    "backstepping_mismatch",
                    Backstepping(nominal=MAMBO),
                    vehicle=true,
                    plant=sat,
                    settings=settings,
                    main=False,
                    note="paper gains; rotor limits; the adaptive run's mismatched plant",
                ),
                StudyRun(
                    v,
                    "adaptive_paper_gains",
                    Adaptive.preset("paper", nominal=MAMBO),
                    vehicle=true,
                    plant=sat,
                    settings=settings,
                    main=False,
                    note="paper gains under rotor limits and mismatch",
                ),
                StudyRun(
                    v,
                    "blf_paper_gains",
                    BLF.preset("paper"),
                    plant=sat,
                    settings=settings,
                    main=False,
                    note="paper gains under rotor limits",
                ),
            ]
        else:
            from ..errors import ConfigError

            raise ConfigError("variant", v, "paper, mambo or all")
        if baselines:
            runs += baseline_runs(v, settings)
    if baselines:
        runs += tuned_runs(runs)
    return runs


def tuned_runs(runs: Sequence[StudyRun]) -> list[StudyRun]:
    """Each controller's ``tuned`` preset (equal-budget tuning, docs/tuning.md) in the mambo
    variant, on the same vehicle, plant and reference as its hand-set run there."""
    out = []
    for r in runs:
        if r.variant != "mambo" or not (r.main or r.group == "baselines"):
            continue
        cls = type(r.controller)
        if "tuned" not in cls.presets:
            continue
        changes: dict[str, Any] = {"gains": registry.preset_gains(cls, "tuned")}
        out.append(
            replace(
                r,
                name=f"tuned_{cls.name}",
                controller=replace(r.controller, **changes),
                main=False,
                group="tuned",
                note=f"tuned preset (equal budget) beside {r.name}",
            )
        )
    return out


def run_study(
    runs: Sequence[StudyRun],
    out: Path,
    *,
    progress: Callable[[str], None] | None = None,
    timeseries: str = "compact",
    workers: int | None = None,
) -> dict[str, Any]:
    """Simulate every run and save ``out/<variant>/<name>/{timeseries.*,metrics.json}``.

    ``timeseries``: ``compact`` (the default: at most 3001 float32 samples per
    run for the figures, the tables' numbers computed from every sample and
    kept in ``metrics.json``; a study of about 4 MB of series), ``parquet``
    (every sample, float64, about 12 MB per 30-s run) or ``csv`` (every sample,
    9 digits, about 33 MB per 30-s run). The report is rebuilt from any of them;
    only ``csv`` and ``parquet`` let :func:`evaluate_claims` measure against
    other bounds or tolerances later.

    ``workers``: runs simulated at once, in threads (the compiled time loop
    releases the GIL); default: the cores this process may use; 1: one after
    another. Each run is independent, so the results are the same whatever
    their number, and the progress lines come in the order of ``runs``.

    Every run is simulated before anything is written, so an interruption
    while simulating (nearly all of the time) leaves a previous study in
    ``out`` as it was. The manifest is written last and holds the digest of
    each run's ``metrics.json`` (which holds that of its time series):
    :func:`load_study` refuses a folder whose runs are not those of its
    manifest (a study interrupted while writing).

    Returns the manifest (also written to ``out/manifest.json``).
    """
    if timeseries not in ("compact", "csv", "parquet"):
        raise ConfigError(
            "timeseries", timeseries, "compact, csv or parquet (the report reads them)"
        )
    from .. import __version__

    n_threads = min(_cores() if workers is None else check_int("workers", workers, 1), len(runs))
    tic = time.perf_counter()
    entries = []
    done = []
    with ThreadPoolExecutor(max_workers=max(1, n_threads)) as pool:
        futures = [pool.submit(_simulate_run, run) for run in runs]
        try:
            for i, (run, future) in enumerate(zip(runs, futures, strict=True), 1):
                result, dt = future.result()
                done.append((run, result))
                if progress:
                    progress(
                        f"[{i}/{len(runs)}] {run.key:<32} {result.status.value:<13} {dt:6.2f} s"
                    )
                entries.append(
                    {
                        "key": run.key,
                        "variant": run.variant,
                        "name": run.name,
                        "controller": run.kind,
                        "main": run.main,
                        "group": run.group,
                        "note": run.note,
                        "status": result.status.value,
                        "message": result.message,
                        "wall_time_s": dt,
                        "settings": {
                            **result.settings,
                            "vehicle_nominal": asdict(run.controller.model(run.vehicle)),
                        },
                    }
                )
        except BaseException:  # the runs not yet started are dropped; those running end
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        if progress:
            progress(f"saving {len(done)} runs ({timeseries} time series)")
        # saved in the threads too (Parquet and NumPy work without the GIL)
        digests = list(pool.map(lambda d: _save_run(d[0], d[1], out, timeseries), done))
    for entry, digest in zip(entries, digests, strict=True):
        entry["metrics_sha256"] = digest
    import platform

    import numba

    manifest = {
        "package": "quadblf",
        "version": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "seeds": "none: every run of the paper study is deterministic (no random input)",
        "evaluation_constraints": PAPER_CONSTRAINTS.to_dict(),
        "runs": entries,
        "wall_time_s": time.perf_counter() - tic,
    }
    write_json(out / "manifest.json", manifest)
    return manifest


def _simulate_run(run: StudyRun) -> tuple[SimResult, float]:
    """Simulate one study run; its result and wall time (s)."""
    t0 = time.perf_counter()
    result = simulate(
        run.controller,
        run.reference,
        vehicle=run.vehicle,
        plant=run.plant,
        settings=run.settings,
    )
    return result, time.perf_counter() - t0


def _save_run(run: StudyRun, result: SimResult, out: Path, timeseries: str) -> str:
    """Save one study run; the SHA-256 of its ``metrics.json``."""
    metrics = {**summary(result), "report": report_quantities(result)}
    result.save(out / run.key, metrics=metrics, timeseries=timeseries)
    return hashlib.sha256((out / run.key / "metrics.json").read_bytes()).hexdigest()


def _inside(key: str) -> bool:
    """Whether a run's key names a folder inside the study (``paper/blf``)."""
    p = Path(key)
    return bool(p.parts) and not p.is_absolute() and ".." not in p.parts and "\0" not in key


def check_manifest(manifest: Any, path: Path) -> None:
    """Refuse a manifest that is valid JSON but not what :func:`run_study` writes.

    Every field the figures, tables and report read of it (``plot`` read an edited
    one and crashed at four places, some after rewriting figures for half a
    minute): ``runs`` a non-empty list of entries, each with a ``key`` that is a
    folder name inside the study (no ``..``, not absolute, listed once), a
    ``variant`` of :data:`VARIANTS`, a registered ``controller``, ``main`` a bool,
    ``note`` and ``group`` strings, ``metrics_sha256`` a hex digest (or absent),
    and a finite positive ``settings.simulation.duration``.

    Raises
    ------
    ConfigError
        Naming the file and the entry's field (``manifest.json: runs[3].variant``).
    """
    from ..control import registry

    where = str(path)

    def bad(field: str, value: Any, allowed: str) -> ConfigError:
        return ConfigError(f"{where}: {field}", value, allowed + " (edited? run quadblf reproduce)")

    runs = manifest.get("runs") if isinstance(manifest, dict) else None
    if not isinstance(runs, list) or not runs:
        raise bad("runs", runs, "a non-empty list of runs")
    seen: set[str] = set()
    for i, e in enumerate(runs):
        if not isinstance(e, dict):
            raise bad(f"runs[{i}]", e, "a table of the run")
        key = e.get("key")
        if not isinstance(key, str) or key in seen or not _inside(key):
            raise bad(f"runs[{i}].key", key, "a distinct folder name inside the study")
        seen.add(key)
        if e.get("variant") not in VARIANTS:
            raise bad(f"runs[{i}].variant", e.get("variant"), "one of " + ", ".join(VARIANTS))
        if not isinstance(e.get("controller"), str) or e["controller"] not in registry.names():
            names = ", ".join(registry.names())
            raise bad(f"runs[{i}].controller", e.get("controller"), f"one of {names}")
        if not isinstance(e.get("main"), bool):
            raise bad(f"runs[{i}].main", e.get("main"), "true or false")
        for name in ("note", "group"):
            if not isinstance(e.get(name, ""), str):
                raise bad(f"runs[{i}].{name}", e.get(name), "a string")
        digest = e.get("metrics_sha256")
        hexdigits = set("0123456789abcdef")
        if digest is not None and (
            not isinstance(digest, str) or len(digest) != 64 or not set(digest) <= hexdigits
        ):
            raise bad(f"runs[{i}].metrics_sha256", digest, "a SHA-256 in hex")
        sim = (
            e.get("settings", {}).get("simulation") if isinstance(e.get("settings"), dict) else None
        )
        duration = sim.get("duration") if isinstance(sim, dict) else None
        if not (
            isinstance(duration, int | float)
            and not isinstance(duration, bool)
            and math.isfinite(duration)
            and duration > 0
        ):
            raise bad(f"runs[{i}].settings.simulation.duration", duration, "a duration > 0 (s)")


def load_study(out: Path) -> tuple[dict[str, Any], dict[str, SimResult]]:
    """Read ``manifest.json`` and every run's saved data (no simulation).

    Each manifest entry gains ``"report"``: the numbers
    :func:`report_quantities` gave for that run when it was saved (a study
    saved before they were kept has none).

    Raises
    ------
    ConfigError
        One line, for a manifest that is not what ``run_study`` writes, or
        runs that are not those it lists (missing, or written by another
        study: an interrupted ``quadblf reproduce``).
    """
    import json

    path = out / "manifest.json"
    allowed = "the manifest.json of a complete quadblf reproduce: run it again"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
        entries = manifest["runs"]
        keys = [str(e["key"]) for e in entries]
        digests = [e.get("metrics_sha256") for e in entries]
    except (OSError, ValueError, RecursionError, TypeError, KeyError, AttributeError):
        raise ConfigError("directory", str(path), allowed) from None
    check_manifest(manifest, path)  # what the figures and tables read, before any is drawn
    for key, digest in zip(keys, digests, strict=True):
        if digest is None:  # a manifest written before the digests were recorded
            continue
        try:
            found = hashlib.sha256((out / key / "metrics.json").read_bytes()).hexdigest()
        except OSError:
            found = None
        if found != digest:
            raise ConfigError(
                "directory",
                str(out / key),
                "the run listed in manifest.json (this folder holds a study interrupted "
                "while writing, or runs of another): run quadblf reproduce again",
            )
    results = {key: load_result(out / key) for key in keys}
    for e in entries:
        try:
            meta = json.loads((out / str(e["key"]) / "metrics.json").read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError):  # load_result read it a moment ago
            raise ConfigError("directory", str(out / str(e["key"])), allowed) from None
        if isinstance(meta, dict) and isinstance(meta.get("report"), dict):
            e["report"] = meta["report"]
    return manifest, results


def _steady_error(r: SimResult, axis: str, last: float = 10.0) -> float:
    m = r.t >= r.t[-1] - last
    return float(np.max(np.abs(r.tracking_error(axis)[m])))


def report_quantities(
    r: SimResult,
    *,
    constraints: Constraints = PAPER_CONSTRAINTS,
    convergence_tol: float = 0.05,
) -> dict[str, Any]:
    """Every number the study's tables and claims take from one run, as JSON data.

    Computed from every sample of ``r``. Keys: ``constraints`` and
    ``convergence_tol`` (what they were computed against), ``summary``
    (:func:`~quadblf.results.metrics.summary` with the run's own bounds) and
    ``summary_eval`` (against ``constraints``), ``u1_steady`` and
    ``u1_peak`` (N), ``convergence_time`` and ``convergence_time_after_jump``
    (s, or None), ``violations`` (against ``constraints``), ``steady_error``
    (max |e| over the last 10 s, m, for x and z) and
    ``max_pos_err_after_10s`` (m). Non-finite values are None, as in JSON.

    Raises
    ------
    ConfigError
        For a result read back from a ``compact`` save: its samples are a
        plotting subset, and its numbers are those saved with it.
    """
    import json

    from ..files import to_jsonable

    if r.compact_every is not None:
        raise ConfigError(
            "result",
            repr(r),
            "a result with every sample (this one was saved compact: its numbers are in its "
            "metrics.json)",
        )
    done = r.t.size > 0
    late = r.t >= 10.0
    pos = np.sqrt(sum(r.tracking_error(a) ** 2 for a in ("x", "y", "z"))) if done else r.t
    q = {
        "constraints": constraints.to_dict(),
        "convergence_tol": convergence_tol,
        "summary": summary(r),
        "summary_eval": summary(r, constraints=constraints),
        "u1_steady": thrust_steady(r) if done else math.nan,
        "u1_peak": thrust_peak(r) if done else math.nan,
        "convergence_time": convergence_time(r, tol=convergence_tol) if done else None,
        "convergence_time_after_jump": (
            convergence_time(r, tol=convergence_tol, after=3.0) if done else None
        ),
        "violations": constraint_violations(r, constraints),
        "steady_error": {a: _steady_error(r, a) if done else math.nan for a in ("x", "z")},
        "max_pos_err_after_10s": float(pos[late].max()) if late.any() else math.nan,
    }
    # through JSON and back, so numbers recomputed here equal those read from a compact save
    return json.loads(json.dumps(to_jsonable(q), allow_nan=False))


def _num(v: Any) -> float:
    """A JSON number of :func:`report_quantities` as a float (None: NaN)."""
    return math.nan if v is None else float(v)


def _same_json(a: Any, b: Any) -> bool:
    import json

    from ..files import to_jsonable

    return json.dumps(to_jsonable(a), sort_keys=True) == json.dumps(to_jsonable(b), sort_keys=True)


def _quantities(
    manifest: dict[str, Any],
    results: dict[str, SimResult],
    key: str,
    constraints: Constraints = PAPER_CONSTRAINTS,
    convergence_tol: float = 0.05,
) -> dict[str, Any]:
    """The numbers of run ``key``: recomputed from every sample, or those saved compact."""
    r = results[key]
    if r.compact_every is None:
        return report_quantities(r, constraints=constraints, convergence_tol=convergence_tol)
    entry: dict[str, Any] = next((e for e in manifest["runs"] if e["key"] == key), {})
    q = entry.get("report")
    if not isinstance(q, dict):
        raise ConfigError(
            "directory", key, "a run saved with its numbers (run quadblf reproduce again)"
        )
    if not _same_json(q.get("constraints"), constraints.to_dict()) or not _same_json(
        q.get("convergence_tol"), convergence_tol
    ):
        raise ConfigError(
            "constraints",
            f"{constraints.to_dict()} with convergence_tol {convergence_tol}",
            f"those this compact study was measured against ({q.get('constraints')} with "
            f"convergence_tol {q.get('convergence_tol')}); for other bounds run "
            "quadblf reproduce --timeseries parquet",
        )
    return q


def _main(manifest: dict[str, Any], variant: str) -> dict[str, str]:
    """Controller type -> run key of the main runs of a variant."""
    return {
        e["controller"]: e["key"] for e in manifest["runs"] if e["variant"] == variant and e["main"]
    }


def table_ii(manifest: dict[str, Any], results: dict[str, SimResult]) -> list[dict[str, Any]]:
    """Table II rows (RMSE per axis, positions m, angles deg) recomputed from the time series.

    One row per (variant, controller, axis) with ``ours``, ``paper`` (printed
    text), ``paper_value`` (float or NaN) and ``ratio`` = ours/paper.
    """
    rows = []
    for variant in sorted({e["variant"] for e in manifest["runs"]}, key=VARIANTS.index):
        for ctrl, key in sorted(
            _main(manifest, variant).items(), key=lambda kv: CONTROLLER_ORDER.index(kv[0])
        ):
            ours = {
                a: _num(v)
                for a, v in _quantities(manifest, results, key)["summary"].get("rmse", {}).items()
            }
            for axis in AXES:
                pv = paper_value(ctrl, axis)
                rows.append(
                    {
                        "variant": variant,
                        "controller": ctrl,
                        "axis": axis,
                        "unit": UNITS[axis],
                        "ours": ours.get(axis, math.nan),
                        "paper": PAPER_TABLE_II[ctrl][axis],
                        "paper_value": pv,
                        "ratio": (
                            ours.get(axis, math.nan) / pv if pv and math.isfinite(pv) else math.nan
                        ),
                        "status": results[key].status.value,
                    }
                )
    return rows


@dataclass
class Claim:
    """One of the paper's claims with our measurement and a verdict computed from data."""

    variant: str
    claim: str
    paper: str
    measured: str
    verdict: str  # "holds" | "does not hold" | "not comparable"
    reason: str


def evaluate_claims(
    manifest: dict[str, Any],
    results: dict[str, SimResult],
    *,
    constraints: Constraints = PAPER_CONSTRAINTS,
    convergence_tol: float = 0.05,
) -> list[Claim]:
    """The paper's claims, measured on each variant. Verdicts follow only from the data."""
    claims: list[Claim] = []
    for variant in sorted({e["variant"] for e in manifest["runs"]}, key=VARIANTS.index):
        main = _main(manifest, variant)
        if not all(c in main for c in CONTROLLER_ORDER):
            continue
        R = {c: results[main[c]] for c in CONTROLLER_ORDER}
        Q = {
            c: _quantities(manifest, results, main[c], constraints, convergence_tol)
            for c in CONTROLLER_ORDER
        }
        done = {c: R[c].status is Status.COMPLETED for c in CONTROLLER_ORDER}
        failed = [c for c in CONTROLLER_ORDER if not done[c]]
        var = _Variant(variant, R, Q, done, failed, manifest, results, constraints, convergence_tol)
        for check in CLAIM_CHECKS:
            claims += check(var)
    return claims


@dataclass(frozen=True)
class _Variant:
    """What a claim check measures one variant by: its main runs (``R``) and their
    numbers (``Q``: :func:`report_quantities`) by controller, which of them completed
    (``done``) and which did not (``failed``), the study and the bounds."""

    variant: str
    R: dict[str, SimResult]
    Q: dict[str, dict[str, Any]]
    done: dict[str, bool]
    failed: list[str]
    manifest: dict[str, Any]
    results: dict[str, SimResult]
    constraints: Constraints
    convergence_tol: float


def _nc(reason: str) -> tuple[str, str]:
    return "not comparable", reason


def _claim_heave_force(var: _Variant) -> list[Claim]:
    """Less heave force with the BLF (0.6 / 0.8 / 0.9 N)."""
    variant, R, Q, failed = var.variant, var.R, var.Q, var.failed
    claims: list[Claim] = []
    # 1. heave force
    steady = {c: _num(Q[c]["u1_steady"]) for c in CONTROLLER_ORDER}
    peak = {c: _num(Q[c]["u1_peak"]) for c in CONTROLLER_ORDER}
    measured = (
        "steady U1 (mean of last 1 s): "
        + ", ".join(f"{c} {steady[c]:.3f} N" for c in ("blf", "adaptive", "backstepping"))
        + "; peak U1: "
        + ", ".join(f"{c} {peak[c]:.3f} N" for c in ("blf", "adaptive", "backstepping"))
    )
    if failed:
        verdict, reason = _nc(f"{', '.join(failed)} did not complete")
    else:
        order = steady["blf"] < steady["adaptive"] < steady["backstepping"]
        close = all(abs(steady[c] - PAPER_HEAVE_FORCE[c]) <= 0.05 for c in CONTROLLER_ORDER)
        verdict = "holds" if order and close else "does not hold"
        hover = {
            c: R[c].settings.get("vehicle", {}).get("m", MAMBO.m) * MAMBO.g
            for c in CONTROLLER_ORDER
        }
        reason = (
            "ordering BLF < adaptive < backstepping "
            + ("holds" if order else "does not hold")
            + " and the values "
            + ("match" if close else "do not match")
            + " 0.6/0.8/0.9 N within 0.05 N; "
            + "a steady hover needs U1 = m g ("
            + ", ".join(f"{hover[c]:.3f}" for c in CONTROLLER_ORDER)
            + " N for the simulated masses) whatever the controller"
        )
    claims.append(
        Claim(
            variant,
            "Less heave force with BLF: 0.6 N (BLF), 0.8 N (adaptive), 0.9 N (backstepping)",
            "0.6 / 0.8 / 0.9 N",
            measured,
            verdict,
            reason,
        )
    )
    return claims


def _claim_convergence(var: _Variant) -> list[Claim]:
    """The BLF converges within 5 s."""
    variant, R, Q, done = var.variant, var.R, var.Q, var.done
    convergence_tol = var.convergence_tol
    claims: list[Claim] = []
    # 2. BLF converges within 5 s
    ct = Q["blf"]["convergence_time"] if done["blf"] else None
    ct_jump = Q["blf"]["convergence_time_after_jump"] if done["blf"] else None
    measured = (
        f"position error norm below {convergence_tol} m from t = {ct:.2f} s"
        if ct is not None
        else "never settles below the tolerance"
    ) + (f" (after the t = 3 s jump: {ct_jump - 3.0:.2f} s)" if ct_jump is not None else "")
    if not done["blf"]:
        verdict, reason = _nc(f"BLF run ended early: {R['blf'].message}")
    else:
        verdict = "holds" if ct is not None and ct <= 5.0 else "does not hold"
        reason = (
            f"convergence time with tolerance {convergence_tol} m on ||(e_x, e_y, e_z)||, "
            "measured from t = 0"
        )
    claims.append(Claim(variant, "BLF converges within 5 s", "< 5 s", measured, verdict, reason))
    return claims


def _claims_violations(var: _Variant) -> list[Claim]:
    """The BLF never violates its constraints; backstepping and adaptive violate them."""
    variant, R, Q, done = var.variant, var.R, var.Q, var.done
    constraints = var.constraints
    claims: list[Claim] = []
    # 3./4. constraint violations
    viol = {c: Q[c]["violations"] for c in CONTROLLER_ORDER}
    count = {c: sum(v["count"] for v in viol[c].values()) for c in CONTROLLER_ORDER}
    peak_ratio = {c: max(_num(v["peak_ratio"]) for v in viol[c].values()) for c in CONTROLLER_ORDER}
    measured = "; ".join(
        f"{c}: {count[c]} violation(s), largest |e|/bound {peak_ratio[c]:.3f}"
        for c in CONTROLLER_ORDER
    )
    if R["blf"].status is Status.BARRIER_LEFT:
        verdict, reason = "does not hold", f"the BLF run left its barrier: {R['blf'].message}"
    elif not done["blf"]:
        verdict, reason = _nc(f"BLF run ended early: {R['blf'].message}")
    else:
        verdict = "holds" if count["blf"] == 0 else "does not hold"
        reason = "errors (actual − desired) against the bounds " + ", ".join(
            format_bound(axis, b, text=True) for axis, b in constraints.to_dict().items()
        )
    claims.append(
        Claim(
            variant,
            "BLF never violates its constraints",
            "no violation",
            measured,
            verdict,
            reason,
        )
    )
    others = [c for c in ("backstepping", "adaptive") if count[c] > 0]
    if any(not done[c] for c in ("backstepping", "adaptive")) and not others:
        verdict, reason = _nc("a run ended early")
    else:
        verdict = "holds" if len(others) == 2 else "does not hold"
        reason = (
            "both violate"
            if len(others) == 2
            else ("only " + others[0] + " violates" if others else "neither violates")
        ) + " the same bounds in this scenario"
    claims.append(
        Claim(
            variant,
            "Backstepping and adaptive violate the same bounds",
            "they do",
            measured,
            verdict,
            reason,
        )
    )
    return claims


def _claim_rmse(var: _Variant) -> list[Claim]:
    """The BLF has the smallest RMSE on every axis (Table II)."""
    variant, Q, failed = var.variant, var.Q, var.failed
    claims: list[Claim] = []
    # 5. BLF smallest RMSE
    rm = {
        c: {a: _num(v) for a, v in Q[c]["summary"].get("rmse", {}).items()}
        for c in CONTROLLER_ORDER
    }
    not_smallest = [a for a in AXES if rm["blf"][a] > min(rm["backstepping"][a], rm["adaptive"][a])]
    measured = (
        "; ".join(f"{a}: " + "/".join(f"{rm[c][a]:.3g}" for c in CONTROLLER_ORDER) for a in AXES)
        + " (backstepping/adaptive/BLF; m or deg)"
    )
    if failed:
        verdict, reason = _nc(f"{', '.join(failed)} did not complete")
    else:
        verdict = "holds" if not not_smallest else "does not hold"
        reason = (
            "BLF smallest on every axis"
            if not not_smallest
            else "BLF is not the smallest on " + ", ".join(not_smallest)
        )
    claims.append(
        Claim(
            variant,
            "BLF has the smallest RMSE (Table II)",
            "BLF smallest",
            measured,
            verdict,
            reason,
        )
    )
    return claims


def _claim_x_error(var: _Variant) -> list[Claim]:
    """Adaptive (and BLF) remove the classical steady x error."""
    variant, R, Q, done = var.variant, var.R, var.Q, var.done
    manifest, results = var.manifest, var.results
    constraints, convergence_tol = var.constraints, var.convergence_tol
    claims: list[Claim] = []
    # 6. adaptive removes the classical x error (on the same plant as the adaptive run)
    same_plant = f"{variant}/backstepping_mismatch"
    classical = results[same_plant] if same_plant in results else R["backstepping"]
    q_classical = (
        _quantities(manifest, results, same_plant, constraints, convergence_tol)
        if same_plant in results
        else Q["backstepping"]
    )
    ex = {
        "backstepping": _num(q_classical["steady_error"]["x"]),
        "adaptive": _num(Q["adaptive"]["steady_error"]["x"]),
    }
    ez = {
        "backstepping": _num(q_classical["steady_error"]["z"]),
        "adaptive": _num(Q["adaptive"]["steady_error"]["z"]),
    }
    measured = (
        f"max |e_x| over the last 10 s: backstepping {ex['backstepping']:.3g} m, "
        f"adaptive {ex['adaptive']:.3g} m "
        f"(|e_z|: {ez['backstepping']:.3g} m, {ez['adaptive']:.3g} m)"
        + ("; backstepping on the adaptive run's mismatched plant" if same_plant in results else "")
    )
    if classical.status is not Status.COMPLETED or not done["adaptive"]:
        verdict, reason = _nc("a run ended early")
    else:
        verdict = "holds" if ex["adaptive"] < 0.5 * ex["backstepping"] else "does not hold"
        reason = "holds if the adaptive steady x error is less than half the classical one"
        if ex["backstepping"] < 1e-3:
            reason += (
                "; the classical steady x error is already below 1 mm: there is none to remove"
            )
    claims.append(
        Claim(
            variant,
            "Adaptive (and BLF) remove the classical x error",
            "x error eliminated",
            measured,
            verdict,
            reason,
        )
    )
    return claims


CLAIM_CHECKS: tuple[Callable[[_Variant], list[Claim]], ...] = (
    _claim_heave_force,
    _claim_convergence,
    _claims_violations,
    _claim_rmse,
    _claim_x_error,
)
"""The checks of :func:`evaluate_claims`, in the order of the claims table: each measures
one variant and gives its claims (one, or two for the constraint violations)."""


def summarize_runs(manifest: dict[str, Any], results: dict[str, SimResult]) -> list[dict[str, Any]]:
    """One summary row per run (status, RMSE, heave force, convergence, violations)."""
    rows = []
    for e in manifest["runs"]:
        s = _quantities(manifest, results, e["key"])["summary"]
        rows.append(_report_row("runs", s, run=e["key"]))
    return rows


OWN_COLUMNS = {
    "runs": {"run": 0},
    "measured": {"controller": 0, "group": 1, "gains": 2, "max_pos_err_after_10s": 6},
}
"""The report's own columns of each table of :data:`quadblf.results.table.REPORT_TABLES`
(those that are no metric), by position among the metric columns (the positions of
:attr:`Metric.report <quadblf.results.table.Metric.report>`)."""


def _report_row(table: str, s: dict[str, Any], **own: Any) -> dict[str, Any]:
    """A row of report table ``table``: its metric columns from the summary ``s``, and its
    own columns (:data:`OWN_COLUMNS`) given by name, in the order of their positions."""
    cells = [(OWN_COLUMNS[table][k], k, v) for k, v in own.items()] + report_cells(s, table)
    return {name: v for _, name, v in sorted(cells, key=lambda c: c[0])}


def tuned_table(
    manifest: dict[str, Any],
    results: dict[str, SimResult],
    variant: str,
    *,
    constraints: Constraints = PAPER_CONSTRAINTS,
) -> list[dict[str, Any]]:
    """Each controller's hand-set run beside its ``tuned`` preset on the same scenario.

    The rows of :func:`baselines_table` (same columns, measured alike), in pairs:
    the hand-set run (the paper's main runs, the baselines) then the run of the
    controller's ``tuned`` preset.
    """
    measured = {
        (e["controller"], e.get("group", "paper")): row
        for e, row in zip(
            _measured_entries(manifest, variant, ("paper", "baselines", "tuned")),
            _measured_rows(manifest, results, variant, ("paper", "baselines", "tuned"),
                           constraints),
            strict=True,
        )
    }  # fmt: skip
    rows = []
    for (name, group), row in measured.items():
        if group == "tuned":
            hand = next((measured[k] for k in measured if k[0] == name and k[1] != "tuned"), None)
            if hand is not None:
                rows += [hand, row]
    return rows


def _measured_entries(
    manifest: dict[str, Any], variant: str, groups: tuple[str, ...]
) -> list[dict[str, Any]]:
    """The variant's main runs (if ``paper`` is among ``groups``) and those of the other groups."""
    out = []
    for e in manifest["runs"]:
        group = e.get("group", "paper")
        if e["variant"] != variant or group not in groups:
            continue
        if group != "paper" or e["main"]:
            out.append(e)
    return out


def _measured_rows(
    manifest: dict[str, Any],
    results: dict[str, SimResult],
    variant: str,
    groups: tuple[str, ...],
    constraints: Constraints,
) -> list[dict[str, Any]]:
    rows = []
    for e in _measured_entries(manifest, variant, groups):
        q = _quantities(manifest, results, e["key"], constraints)
        row = _report_row(
            "measured",
            q["summary_eval"],
            controller=e["controller"],
            group=e.get("group", "paper"),
            gains=note_text(e["note"]),
            max_pos_err_after_10s=_num(q["max_pos_err_after_10s"]),
        )
        rows.append(row)
    return rows


def baselines_table(
    manifest: dict[str, Any],
    results: dict[str, SimResult],
    variant: str,
    *,
    constraints: Constraints = PAPER_CONSTRAINTS,
) -> list[dict[str, Any]]:
    """The paper's main runs beside the baselines of one variant, measured alike.

    RMSE per axis in Table II's units (m, deg) over the whole run, the largest
    position error after 10 s (m), control effort, peak and lowest U1,
    saturation fraction and constraint violations against the same
    ``constraints`` for every controller.
    """
    return _measured_rows(manifest, results, variant, ("paper", "baselines"), constraints)


# --- issue 29: "How often the bounds hold" (quadblf certify; experiments/certify_study.py) ---


def certify_plant(variant: str) -> PlantSettings:
    """The plant of a study variant for the certify table: the paper's model as printed
    (``paper``: no rotor limits) or with the real Mambo's rotor limits (``mambo``)."""
    if variant not in VARIANTS:
        raise ConfigError("variant", variant, "paper or mambo")
    return PlantSettings(rotor_saturation=variant == "mambo")


# --- end of issue 29 ---
