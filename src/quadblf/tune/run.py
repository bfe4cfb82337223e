"""Running a tuning: the optimisers' generation loops, evaluation, checkpoints, resuming.

Each generation's candidates are evaluated together: one batch call of the
compiled kernel here (:func:`~quadblf.tune.objective.simulate_candidates`), or
contiguous pieces of the generation sent to Dask workers and put back in
order. Every run's metrics do not depend on how runs are grouped into batch
calls (the batch kernel gives the single runs' results bit for bit), so the
values and hence the search are the same on every backend.

Checkpoints and resuming
------------------------
After each generation the candidates (their points in the optimiser's unit
cube, bit for bit) and their ranking values are written to
``OUT/checkpoints/CONTROLLER.parquet`` (atomically). ``--resume`` starts the
optimiser again from its seed and *replays* the stored generations: each
stored generation's candidates must be exactly those the optimiser asks for
again (else the checkpoint is refused), and it is told the stored values
instead of simulating them. Both optimisers are deterministic functions of
their seed and of the values they are told, so the run continues in exactly
the state it stopped in, and ends with the same result as an uninterrupted
run. (Pickling the optimiser would not do for CMA-ES: the ``cma`` package
draws from NumPy's global generator, which a pickle of the strategy does not
hold.)
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..control import Controller
from ..errors import ConfigError
from ..files import check_folders, check_replaceable, ensure_dir, rewritten_folder, write_json
from ..sweep.run import _write_parquet_atomic
from .objective import Evaluation, score_runs, simulate_candidates
from .spec import ControllerSearch, TuneSpec, parse_tune

__all__ = ["run_tune", "tune_controller", "TuneResult", "check_resumable", "Evaluator"]

_META = b"quadblf"


@dataclass
class TuneResult:
    """One controller's tuning.

    Attributes
    ----------
    controller : str
    gains : dict
        The best evaluated candidate's gains (every gain of the controller).
    start : dict
        The start preset's gains.
    history : DataFrame
        One row per evaluated candidate (see :func:`tune_controller`).
    wall_time : float
        Seconds spent in this call (a resumed run counts only its own part).
    """

    controller: str
    gains: dict[str, float]
    start: dict[str, float]
    history: pd.DataFrame
    wall_time: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------------
# evaluation: here or on Dask
# ---------------------------------------------------------------------------


def _simulate_piece(
    source: dict[str, Any],
    name: str,
    gains: list[dict[str, float]],
    first: int,
    threads: int | None,
    backend: str,
) -> pd.DataFrame:
    """What a Dask worker runs: a piece of a generation, from plain data."""
    spec = parse_tune(source)
    search = spec.search(name)
    ctrls = [search.controller(g) for g in gains]
    return simulate_candidates(spec.scenarios, ctrls, first=first, threads=threads, backend=backend)


class Evaluator:
    """Evaluates generations of candidates: one batch call here, or pieces on Dask.

    Parameters
    ----------
    spec : TuneSpec
    scheduler : None, "local" or an address
        None: this process. ``"local"``: a Dask ``LocalCluster`` of
        ``n_workers`` single-threaded workers (processes unless
        ``processes=False``). An address: an existing scheduler.
    backend : str
        Batch backend passed to :func:`~quadblf.sweep.batch_runs.metrics_for_scenarios`.
    """

    def __init__(
        self,
        spec: TuneSpec,
        *,
        scheduler: str | None = None,
        n_workers: int = 2,
        processes: bool = True,
        backend: str = "cpu",
    ) -> None:
        self.spec = spec
        self.backend = backend
        self.client: Any = None
        self.cluster: Any = None
        if scheduler is not None:
            from dask.distributed import Client, LocalCluster

            if scheduler == "local":
                self.cluster = LocalCluster(
                    n_workers=n_workers,
                    threads_per_worker=1,
                    processes=processes,
                    dashboard_address=None,
                )
                self.client = Client(self.cluster)
            else:
                try:
                    self.client = Client(scheduler, timeout="10s")
                except OSError as exc:
                    raise ConfigError(
                        "scheduler", scheduler, f"a reachable Dask scheduler address ({exc})"
                    ) from None

    def close(self) -> None:
        """Close the Dask client and cluster, if any."""
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def runs(self, search: ControllerSearch, gains: list[dict[str, float]]) -> pd.DataFrame:
        """The runs' metrics of candidates ``gains`` on the tuning scenarios."""
        if self.client is None:
            ctrls = [search.controller(g) for g in gains]
            return simulate_candidates(self.spec.scenarios, ctrls, backend=self.backend)
        n_pieces = max(1, min(len(gains), len(self.client.scheduler_info()["workers"]) or 1))
        bounds = np.linspace(0, len(gains), n_pieces + 1).astype(int)
        futures = [
            self.client.submit(
                _simulate_piece,
                self.spec.source,
                search.name,
                gains[a:b],
                int(a),
                1,
                self.backend,
                pure=False,
            )
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)
            if b > a
        ]
        return pd.concat(self.client.gather(futures), ignore_index=True)

    def evaluate(self, search: ControllerSearch, gains: list[dict[str, float]]) -> Evaluation:
        """Simulate and rank candidates ``gains``."""
        return score_runs(self.runs(search, gains), len(gains), self.spec.objective)


# ---------------------------------------------------------------------------
# checkpoints
# ---------------------------------------------------------------------------


def _checkpoint_path(out: Path, name: str) -> Path:
    return Path(out) / "checkpoints" / f"{name}.parquet"


def _read_checkpoint(path: Path, fingerprint: str) -> pd.DataFrame:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
        meta = json.loads((table.schema.metadata or {})[_META])
    except Exception as exc:  # any unreadable file is refused, whatever pyarrow raises
        raise ConfigError(
            "resume", str(path), f"a readable tune checkpoint ({type(exc).__name__}): delete it"
        ) from None
    if meta.get("fingerprint") != fingerprint:
        raise ConfigError(
            "resume",
            str(path),
            "a checkpoint of the same tune file, --budget, --seed and --controller",
        )
    return table.to_pandas()


def check_resumable(spec: TuneSpec, out: Path, *, resume: bool) -> None:
    """Refuse, before anything is written, an output folder the tuning cannot use.

    Raises
    ------
    ConfigError
        Checkpoints there without ``resume``, or checkpoints of another tuning.
    OutputFolderError
        A symbolic link (or a file) planted at ``out/checkpoints``; an ``out`` that
        holds other files than a tune's (no ``tune.json``), or is the working directory.
    """
    # a link planted at OUT/checkpoints sent the checkpoints elsewhere (sweeps refuse it)
    check_folders(out, ["checkpoints"])
    # the outputs replace the folder as a whole at the end: refused now, not after the work
    check_replaceable(out, owned="tune.json")
    for s in spec.searches:
        p = _checkpoint_path(out, s.name)
        if not p.exists():
            continue
        if not resume:
            raise ConfigError(
                "out", str(out), "a folder without checkpoints, or --resume to continue the tuning"
            )
        _read_checkpoint(p, spec.fingerprint(s.name))


# ---------------------------------------------------------------------------
# the generation loops
# ---------------------------------------------------------------------------


class _Generations:
    """The objective the optimisers call once per generation, with checkpoints and replay."""

    def __init__(
        self,
        spec: TuneSpec,
        search: ControllerSearch,
        evaluator: Evaluator,
        out: Path | None,
        stored: pd.DataFrame | None,
        progress: Callable[[str], None] | None,
        stop_after: int | None,
    ) -> None:
        self.spec, self.search, self.evaluator = spec, search, evaluator
        self.out = out
        self.rows: list[pd.DataFrame] = []
        self.stored = stored
        self.n_stored = 0 if stored is None else int(stored["generation"].max()) + 1
        self.gen = 0
        self.new = 0
        self.progress = progress
        self.stop_after = stop_after
        self.t0 = time.perf_counter()
        self.best = np.inf
        self.ucols = [f"u_{n}" for n in search.names]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        g = self.gen
        if g < self.n_stored:
            assert self.stored is not None
            rows = self.stored[self.stored["generation"] == g]
            if rows.shape[0] != X.shape[0] or not np.array_equal(rows[self.ucols].to_numpy(), X):
                raise ConfigError(
                    "resume",
                    f"generation {g}",
                    "the candidates the optimiser asks for again (the checkpoint is from "
                    "another version of quadblf, cma or scipy): delete the checkpoints",
                )
            df = rows.reset_index(drop=True)
        else:
            df = self._evaluate(g, X)
        self.rows.append(df)
        values = df["value"].to_numpy(dtype=float)
        self.best = min(self.best, float(values.min()))
        self.gen += 1
        if g >= self.n_stored:
            self._checkpoint()
            if self.progress is not None:
                self.progress(self._line(df))
            self.new += 1
            if self.stop_after is not None and self.new >= self.stop_after:
                raise KeyboardInterrupt
        # the optimisers' own state must not depend on anything but these values
        return values.copy()

    def _evaluate(self, g: int, X: np.ndarray) -> pd.DataFrame:
        gains = [self.search.from_unit(x) for x in X]
        # CMA-ES draws from NumPy's global generator: nothing evaluated may move it
        state = np.random.get_state()  # noqa: NPY002
        try:
            ev = self.evaluator.evaluate(self.search, gains)
        finally:
            np.random.set_state(state)  # noqa: NPY002
        df = pd.DataFrame(X, columns=self.ucols)
        head = pd.DataFrame(
            {
                "controller": self.search.name,
                "generation": g,
                "candidate": np.arange(len(X)),
                "evaluation": g * len(X) + np.arange(len(X)),
            }
        )
        gdf = pd.DataFrame(gains)
        vals = pd.DataFrame(
            {
                "n_infeasible": ev.n_infeasible,
                "score": ev.score,
                "value": ev.value,
                "tracking": ev.tracking,
                "effort": ev.effort,
                "saturation": ev.saturation,
            }
        )
        return pd.concat([head, df, gdf.add_prefix("gain_"), vals], axis=1)

    def history(self) -> pd.DataFrame:
        """Every evaluated candidate so far, with the best value so far."""
        if not self.rows:
            return pd.DataFrame()
        h = pd.concat(self.rows, ignore_index=True)
        h["best_so_far"] = np.minimum.accumulate(h["value"].to_numpy(dtype=float))
        return h

    def _checkpoint(self) -> None:
        if self.out is None:
            return
        meta = {"fingerprint": self.spec.fingerprint(self.search.name)}
        path = _checkpoint_path(self.out, self.search.name)
        ensure_dir(path.parent, root=self.out)  # never through a link
        _write_parquet_atomic(self.history(), path, meta)

    def _line(self, df: pd.DataFrame) -> str:
        n_gen = self.spec.generations
        best = self.best
        tag = "feasible" if best < 1.0 else f"{int(best)} infeasible runs"
        k = int(np.argmin(df["value"].to_numpy()))
        score = float(df["score"].iloc[k])
        elapsed = time.perf_counter() - self.t0
        # measured: the generations evaluated here so far (replayed ones cost nothing);
        # "at most": the optimiser may stop before its budget
        per_generation = elapsed / (self.new + 1)
        eta = max(0, n_gen - self.gen) * per_generation
        return (
            f"{self.search.name}: generation {self.gen}/{n_gen}, "
            f"{self.gen * self.spec.population} evaluations; best so far {best:.6f} ({tag}), "
            f"this generation's best score {score:.5g}; "
            f"{elapsed:.1f} s, {per_generation:.2g} s a generation, at most {eta:.0f} s to go"
            + (f" for {self.search.name}" if len(self.spec.searches) > 1 else "")
        )


def _cma_seed(seed: int) -> int:
    """The ``cma`` seed (it reads 0 as "seed from the clock")."""
    return seed + 1


def _run_cma(spec: TuneSpec, search: ControllerSearch, objective: _Generations) -> dict[str, Any]:
    import cma

    x0 = search.to_unit(search.start_gains())
    opts = {
        "seed": _cma_seed(spec.seed),
        "popsize": spec.population,
        "bounds": [0.0, 1.0],
        "verbose": -9,
        "verb_disp": 0,
        "verb_log": 0,
        "maxiter": spec.generations,
        "maxfevals": spec.generations * spec.population,
    }
    state = np.random.get_state()  # noqa: NPY002 (cma seeds and draws from it)
    try:
        es = cma.CMAEvolutionStrategy(list(x0), spec.sigma0, opts)
        for _ in range(spec.generations):  # the whole budget, whatever es.stop() says
            X = np.array(es.ask())
            es.tell(list(X), list(objective(X)))
    finally:
        np.random.set_state(state)  # noqa: NPY002 (leave the caller's generator as it was)
    return {"cma_stop": {k: str(v) for k, v in es.stop().items()}, "sigma": float(es.sigma)}


def _latin_hypercube(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    """``n`` points of ``[0, 1]^d``, one in each of ``n`` strata per coordinate."""
    strata = np.stack([rng.permutation(n) for _ in range(d)], axis=1)
    return (strata + rng.random((n, d))) / n


def _run_de(spec: TuneSpec, search: ControllerSearch, objective: _Generations) -> dict[str, Any]:
    from scipy.optimize import differential_evolution

    d = search.dim
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(1,)))
    init = _latin_hypercube(rng, spec.population, d)
    init[0] = search.to_unit(search.start_gains())  # the start preset is a member

    def mapper(func: Any, population: Any) -> list[float]:
        # a "map" of the whole generation: one batch call instead of one run per member
        return list(objective(np.array(list(population))))

    res = differential_evolution(
        lambda x: 0.0,  # never called: the mapper evaluates the generations
        bounds=[(0.0, 1.0)] * d,
        maxiter=spec.generations - 1,  # the initial population is generation 0
        init=init,
        tol=0.0,
        atol=0.0,
        polish=False,
        updating="deferred",
        workers=mapper,
        rng=np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(2,))),
    )
    return {"de_message": str(res.message), "de_nit": int(res.nit)}


def tune_controller(
    spec: TuneSpec,
    search: ControllerSearch,
    evaluator: Evaluator,
    *,
    out: Path | None = None,
    resume: bool = False,
    progress: Callable[[str], None] | None = None,
    stop_after: int | None = None,
) -> TuneResult:
    """Tune one controller's gains.

    Parameters
    ----------
    spec : TuneSpec
    search : ControllerSearch
        One of ``spec.searches``.
    evaluator : Evaluator
    out : Path, optional
        Folder of the checkpoints (``out/checkpoints``); none written if None.
    resume : bool
        Continue from the checkpoint in ``out`` (see the module docstring).
    progress : callable, optional
        Receives one line per generation evaluated.
    stop_after : int, optional
        Stop (``KeyboardInterrupt``) after this many generations are evaluated
        and checkpointed: for tests of resuming.

    Returns
    -------
    TuneResult
        The history has one row per evaluated candidate: ``controller``,
        ``generation``, ``candidate``, ``evaluation``, the unit-cube point
        ``u_<gain>`` of each searched gain, every gain ``gain_<name>``,
        ``n_infeasible``, ``score``, ``value`` (what the optimiser minimised),
        ``tracking``, ``effort``, ``saturation`` (means over the runs) and
        ``best_so_far``.
    """
    tic = time.perf_counter()
    stored = None
    if resume and out is not None and _checkpoint_path(out, search.name).exists():
        stored = _read_checkpoint(_checkpoint_path(out, search.name), spec.fingerprint(search.name))
    gens = _Generations(spec, search, evaluator, out, stored, progress, stop_after)
    info = _run_cma(spec, search, gens) if spec.optimizer == "cma" else _run_de(spec, search, gens)
    hist = gens.history()
    k = int(np.argmin(hist["value"].to_numpy(dtype=float)))  # the first of equal bests
    best = {n: float(hist[f"gain_{n}"].iloc[k]) for n in search.start_gains()}
    info.update(
        best_generation=int(hist["generation"].iloc[k]),
        best_value=float(hist["value"].iloc[k]),
        best_score=float(hist["score"].iloc[k]),
        best_infeasible=int(hist["n_infeasible"].iloc[k]),
        evaluations=len(hist),
    )
    return TuneResult(
        search.name, best, search.start_gains(), hist, time.perf_counter() - tic, info
    )


def run_tune(
    spec: TuneSpec,
    out: Path,
    *,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    backend: str = "cpu",
    n_workers: int = 2,
    processes: bool = True,
    stop_after: int | None = None,
) -> list[TuneResult]:
    """Tune every controller of ``spec``, then write the outputs (:mod:`quadblf.tune.outputs`).

    Raises
    ------
    KeyboardInterrupt
        After the checkpoint of the last finished generation (and on ``stop_after``).
    """
    from .outputs import write_outputs

    out = Path(out)
    check_resumable(spec, out, resume=resume)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "tune.json").exists():  # a finished tune's is replaced with its outputs
        write_json(out / "tune.json", {"name": spec.name, "source": spec.source, "done": False})

    def line(s: str) -> None:
        print(s, file=sys.stderr, flush=True)

    results = []
    with Evaluator(
        spec, scheduler=scheduler, n_workers=n_workers, processes=processes, backend=backend
    ) as ev:
        for search in spec.searches:
            results.append(
                tune_controller(
                    spec,
                    search,
                    ev,
                    out=out,
                    resume=resume,
                    progress=line if progress else None,
                    stop_after=stop_after,
                )
            )
        # written into a copy of the folder (checkpoints hard-linked) that replaces it at
        # once: an interruption leaves the previous outputs (or none) and the checkpoints
        with rewritten_folder(out, owned="tune.json") as stage:
            write_outputs(spec, results, stage, evaluator=ev, progress=line if progress else None)
    return results


def controllers_of(search: ControllerSearch, gains: list[dict[str, float]]) -> list[Controller]:
    """The controllers of ``gains`` (every gain by name)."""
    return [search.controller(g) for g in gains]
