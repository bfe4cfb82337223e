"""Running a sweep: random draws, chunks, local or Dask execution, saving and resuming.

Every run index ``i`` has its own random stream, ``SeedSequence(seed,
spawn_key=(i,))``, so a run's draws do not depend on the chunking, the backend
or the number of workers; and every controller sees the same draws for the same
run (common random numbers), so comparisons are paired.

Chunks are the unit of work and of saving: each finished chunk is written to
``OUT/chunks/runs-FIRST-LAST.parquet`` under a temporary name and renamed, so
an interrupted sweep keeps every finished chunk and ``--resume`` runs only the
missing run indices.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .._names import STATE_NAMES, TABLE_AXES
from ..errors import ConfigError, escape
from ..files import ensure_dir, replace_atomic, to_jsonable, write_json
from ..results.table import sweep_columns
from .spec import SweepSpec, parse_sweep

__all__ = ["draw_run", "simulate_chunk", "run_sweep", "collect", "sweep_fingerprint", "RESULT_KEYS"]

RESULT_KEYS = ("run", "controller")

GPU_CHUNK_SIZE = 16384
"""Fewest runs in a sweep chunk on the GPU backend (a chunk is one launch a controller)."""
AXES = TABLE_AXES  # the order of the tables


def draw_run(spec: SweepSpec, i: int) -> dict[str, Any]:
    """The random draws of run ``i`` as named values (the sampled columns of the results).

    ``unc_<param>`` relative plant errors, ``x0_<state>`` initial values, wind
    ``wind_speed`` (m/s), ``wind_direction`` (rad), ``gust_amplitude`` (m/s),
    and integer seeds ``wind_seed``, ``noise_seed`` for the turbulence and the
    measurement noise.
    """
    rng = np.random.default_rng(np.random.SeedSequence(entropy=spec.seed, spawn_key=(int(i),)))
    out: dict[str, Any] = {}
    for name, dist in spec.uncertainty:
        out[f"unc_{name}"] = dist.draw(rng)
    for name, dist in spec.initial_state:
        out[f"x0_{name}"] = dist.draw(rng)
    w = spec.wind
    out["wind_speed"] = w.mean_speed.draw(rng)
    out["wind_direction"] = w.direction.draw(rng)
    out["gust_amplitude"] = w.gust_amplitude.draw(rng)
    out["wind_seed"] = int(rng.integers(0, 2**62))
    out["noise_seed"] = int(rng.integers(0, 2**62))
    return out


def sweep_fingerprint(spec: SweepSpec) -> str:
    """Hash of everything that determines the results (file content, runs, seed)."""
    blob = json.dumps(
        to_jsonable({"source": spec.source, "runs": spec.runs, "seed": spec.seed}), sort_keys=True
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _x0(spec: SweepSpec, draw: dict[str, Any]) -> np.ndarray:
    x0 = np.zeros(len(STATE_NAMES))
    for name, _ in spec.initial_state:
        x0[STATE_NAMES.index(name)] = draw[f"x0_{name}"]
    return x0


def simulate_chunk(
    source: dict[str, Any],
    runs: int,
    seed: int,
    indices: Sequence[int],
    threads: int | None = None,
    backend: str = "cpu",
) -> pd.DataFrame:
    """Simulate the runs ``indices`` for every controller; one row per (run, controller).

    Takes the sweep's parsed TOML (plain data, cheap to send to a Dask worker)
    and returns the sampled values, the status and every metric. ``threads``:
    compiled-kernel threads (default all of numba's; 1 inside Dask workers,
    which bring their own parallelism). Results do not depend on it.
    ``backend``: ``"cpu"`` or ``"cuda"`` (:func:`quadblf.sim.batch.simulate_arrays`).
    """
    from .batch_runs import chunk_winds, metrics_for_runs

    spec = parse_sweep(source, runs=runs, seed=seed)
    draws = [draw_run(spec, i) for i in indices]
    winds = chunk_winds(spec, draws)  # every controller flies the same air
    frames = []
    for entry in spec.controllers:
        metrics = metrics_for_runs(
            spec, entry, list(indices), draws, threads=threads, winds=winds, backend=backend
        )
        df = pd.DataFrame(
            [
                {"run": int(i), "controller": entry.name, **d}
                for i, d in zip(indices, draws, strict=True)
            ]
        )
        frames.append(pd.concat([df, metrics.reset_index(drop=True)], axis=1))
    out = pd.concat(frames, ignore_index=True)
    return out.sort_values(list(RESULT_KEYS), kind="stable").reset_index(drop=True)


def _chunk_name(indices: Sequence[int]) -> str:
    return f"runs-{min(indices):07d}-{max(indices):07d}.parquet"


def _write_parquet_atomic(df: pd.DataFrame, path: Path, meta: dict[str, Any] | None = None) -> None:
    """Through a temporary file in the same folder (removed on failure) and a rename.

    ``meta`` is stored in the file's schema metadata under ``quadblf``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    if meta is not None:
        extra = {_META_KEY: json.dumps(meta, sort_keys=True).encode()}
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **extra})
    replace_atomic(path, lambda fh: pq.write_table(table, fh))


_META_KEY = b"quadblf"


def _content_digest(df: pd.DataFrame) -> str:
    """SHA-256 of a chunk's values (column names, dtypes and every cell), as read back."""
    h = hashlib.sha256()
    h.update(json.dumps([[str(c), str(t)] for c, t in df.dtypes.items()]).encode())
    h.update(pd.util.hash_pandas_object(df, index=False).to_numpy().tobytes())
    return h.hexdigest()


def _chunk_meta(spec: SweepSpec, df: pd.DataFrame, indices: Sequence[int]) -> dict[str, Any]:
    return {
        "fingerprint": sweep_fingerprint(spec),
        "first": int(min(indices)),
        "last": int(max(indices)),
        "digest": _content_digest(df),
    }


def _check_chunk(path: Path, spec: SweepSpec, fp: str) -> tuple[range | None, str]:
    """The runs a chunk file holds, or None and why it cannot be used.

    A usable chunk is a readable Parquet file written by this sweep (its
    fingerprint), named after the runs it holds, with one row per (run,
    controller) of those runs, and values whose digest matches the one written
    with them (a bit flipped anywhere is found).
    """
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
        raw = (table.schema.metadata or {}).get(_META_KEY)
        if raw is None:
            return None, "not written by a quadblf sweep of this version"
        meta = json.loads(raw)
        if not isinstance(meta, dict) or meta.get("fingerprint") != fp:
            return None, "from another sweep"
        first, last = int(meta["first"]), int(meta["last"])
        if path.name != _chunk_name([first, last]):
            return None, f"holds runs {first}-{last}, not those of its name"
        df = table.to_pandas()
        if meta.get("digest") != _content_digest(df):
            return None, "its values differ from those written"
        if not set(sweep_columns(TABLE_AXES)) <= set(df.columns):
            return None, "written with other metric columns (an older quadblf)"
    except Exception as exc:  # any unreadable file is damaged, whatever pyarrow raises
        return None, escape(f"unreadable: {str(exc).splitlines()[0] if str(exc) else exc!r}")
    names = sorted(c.name for c in spec.controllers)
    expected = sorted((i, n) for i in range(first, last + 1) for n in names)
    if last >= spec.runs or sorted(zip(df["run"], df["controller"], strict=True)) != expected:
        return None, "rows missing or of other runs"
    return range(first, last + 1), ""


def _done_runs(
    chunk_dir: Path, spec: SweepSpec, notify: Callable[[str], None] | None = None
) -> set[int]:
    """Runs held by usable chunks; a damaged, partial or foreign chunk is set aside.

    Each such file is renamed ``<name>.damaged`` (kept for inspection, no longer
    read) and its runs are run again; ``notify`` receives one line per file.
    Temporary files of an interrupted write are removed.
    """
    fp = sweep_fingerprint(spec)
    for tmp in chunk_dir.glob(".runs-*.tmp"):
        tmp.unlink(missing_ok=True)
    done: set[int] = set()
    for f in sorted(chunk_dir.glob("runs-*.parquet")):
        runs, why = _check_chunk(f, spec, fp)
        if runs is not None and done.isdisjoint(runs):
            done.update(runs)
            continue
        why = why or "its runs are in another chunk too"
        aside = f.with_name(f.name + ".damaged")
        os.replace(f, aside)
        if notify is not None:
            notify(f"quadblf: {f} is unusable ({why}): renamed {aside.name}, its runs run again")
    return done


def _plan(todo: list[int], chunk_size: int) -> list[list[int]]:
    """Consecutive pieces of the missing run indices, at most ``chunk_size`` each."""
    chunks: list[list[int]] = []
    cur: list[int] = []
    for i in todo:
        if cur and (len(cur) == chunk_size or i != cur[-1] + 1):
            chunks.append(cur)
            cur = []
        cur.append(i)
    if cur:
        chunks.append(cur)
    return chunks


def _progress_line(done: int, total: int, t0: float, resumed: int = 0) -> str:
    """The progress bar, with the rate and ETA measured on the runs flown since ``t0``
    (not the ``resumed`` ones, read from an earlier sweep's chunks)."""
    frac = done / total if total else 1.0
    bar = "#" * int(30 * frac)
    rate = (done - resumed) / max(time.perf_counter() - t0, 1e-9)
    eta = (total - done) / rate if rate > 0 else float("inf")
    return (
        f"\r[{bar:<30}] {done}/{total} runs ({100 * frac:5.1f} %), "
        f"{rate:7.1f} runs/s, eta {eta:6.1f} s"
    )


def run_sweep(
    spec: SweepSpec,
    out: Path,
    *,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
    chunk_size: int | None = None,
    n_workers: int = 2,
    on_chunk: Callable[[int], None] | None = None,
    backend: str = "cpu",
    chunk: Callable[..., pd.DataFrame] | None = None,
) -> pd.DataFrame:
    """Run (or finish) a sweep and return the full results table.

    Parameters
    ----------
    spec : SweepSpec
    out : Path
        Output folder: ``chunks/``, ``sweep.json``, ``results.parquet``.
    scheduler : None, "local" or "tcp://host:port"
        None: the batch kernel in this process, on this machine's cores.
        "local": a Dask ``LocalCluster`` with ``n_workers`` single-threaded
        worker processes. An address: an existing Dask distributed scheduler.
    resume : bool
        Keep the chunks already in ``out/chunks`` and run only the missing
        run indices. Without it an existing non-empty ``out/chunks`` is an
        error (nothing is overwritten).
    stop_after : int, optional
        Stop (as if interrupted) after this many chunks: for tests.
    chunk_size : int, optional
        Overrides the sweep file's ``chunk_size``; results do not depend on it.
    on_chunk : callable, optional
        Called with the number of chunks written so far (tests use it to
        disturb a running sweep).
    backend : {"cpu", "cuda"}
        Where the batch kernel runs (without a Dask scheduler): this
        machine's cores or its NVIDIA GPU (:mod:`quadblf.sim.gpu`). With
        ``"cuda"`` and no ``chunk_size``, chunks hold at least
        :data:`GPU_CHUNK_SIZE` runs, so that a launch fills the GPU.
    chunk : callable, optional
        What simulates a chunk, called as ``chunk(spec.source, spec.runs,
        spec.seed, indices, threads, backend=...)`` and returning one row per
        (run, controller); default :func:`simulate_chunk`. A module-level
        function (Dask sends it to its workers): ``quadblf certify`` passes its
        own, and gets this function's saving, resuming and repairs.

    Raises
    ------
    KeyboardInterrupt
        After writing every chunk finished so far (and on ``stop_after``).
    BackendUnavailableError
        ``backend="cuda"`` on a machine that cannot run it (before anything
        is written).
    """
    backend, chunk_size = _check_backend(spec, backend, scheduler, chunk_size)
    out = Path(out)
    chunk_dir = out / "chunks"
    check_resumable(spec, out, resume=resume, backend=backend)
    _start_folder(spec, out, backend)
    done = _done_runs(chunk_dir, spec, notify=_stderr if progress else None)
    todo = [i for i in range(spec.runs) if i not in done]
    plan = _plan(todo, chunk_size or spec.chunk_size)
    t0 = time.perf_counter()
    n_done = len(done)
    written = 0

    def save(df: pd.DataFrame, indices: Sequence[int]) -> None:
        nonlocal n_done, written
        _write_parquet_atomic(df, chunk_dir / _chunk_name(indices), _chunk_meta(spec, df, indices))
        n_done += len(indices)
        written += 1
        if progress:
            line = _progress_line(n_done, spec.runs, t0, resumed=len(done))
            print(line, end="", file=sys.stderr, flush=True)
        if on_chunk is not None:
            on_chunk(written)
        if stop_after is not None and written >= stop_after:
            raise KeyboardInterrupt

    simulate = simulate_chunk if chunk is None else chunk
    try:
        if scheduler is None:
            for indices in plan:
                save(
                    simulate(spec.source, spec.runs, spec.seed, indices, None, backend=backend),
                    indices,
                )
        else:
            _run_dask(spec, plan, scheduler, save, n_workers, simulate)
    finally:
        if progress:
            print(file=sys.stderr)
    table = collect(out)
    if len(table) != spec.runs * len(spec.controllers):
        raise RuntimeError(
            f"sweep incomplete: {len(table)} rows for {spec.runs} runs"
        )  # pragma: no cover
    _write_parquet_atomic(table, out / "results.parquet")
    return table


def _check_backend(
    spec: SweepSpec, backend: str, scheduler: str | None, chunk_size: int | None
) -> tuple[str, int | None]:
    """The backend, checked (a GPU present for ``"cuda"``), and the chunk size it needs."""
    from ..errors import check_choice
    from ..sim.batch import BACKENDS

    backend = check_choice("backend", backend, BACKENDS)
    if backend == "cuda":
        if scheduler is not None:
            raise ConfigError(
                "scheduler", scheduler, "None with backend='cuda' (the GPU runs in this process)"
            )
        from ..sim.gpu import require_cuda

        require_cuda()
        if chunk_size is None:
            chunk_size = max(spec.chunk_size, GPU_CHUNK_SIZE)
    return backend, chunk_size


def _start_folder(spec: SweepSpec, out: Path, backend: str) -> None:
    """``chunks/`` made and ``sweep.json`` written (a planted link refused, never followed)."""
    if (out / "figures").is_symlink():
        ensure_dir(out / "figures", root=out)  # refuses it before anything is written
    ensure_dir(out / "chunks", root=out)
    write_json(
        out / "sweep.json",
        {
            "name": spec.name,
            "runs": spec.runs,
            "seed": spec.seed,
            "fingerprint": sweep_fingerprint(spec),
            "backend": backend,
            "controllers": [c.name for c in spec.controllers],
            "source": spec.source,
        },
    )


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def check_resumable(
    spec: SweepSpec, out: Path, *, resume: bool, backend: str | None = None
) -> None:
    """Refuse, before anything is written, an output folder the sweep cannot use.

    ``backend``: the one this run uses; a sweep is finished on the backend
    it started on (``cpu`` and ``cuda`` agree to rounding, not bit for bit,
    and a table should not mix them). None skips that check.

    Raises
    ------
    ConfigError
        ``chunks`` or ``sweep.json`` not what a sweep writes; finished chunks
        there without ``resume``; a ``sweep.json`` that is not JSON, or from
        another sweep (file, ``--runs`` or ``--seed``), or from another
        backend.
    """
    chunk_dir = Path(out) / "chunks"
    meta_path = Path(out) / "sweep.json"
    if chunk_dir.exists() and not chunk_dir.is_dir():
        raise ConfigError("out", str(chunk_dir), "a folder of chunks (it is a file): remove it")
    if not (chunk_dir.is_dir() and any(chunk_dir.glob("runs-*.parquet"))):
        return
    if not resume:
        raise ConfigError(
            "out", str(out), "an empty folder, or --resume to finish the sweep stored there"
        )
    try:
        stored = json.loads(meta_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        stored = {}
    except (OSError, ValueError, RecursionError) as exc:
        what = exc.strerror if isinstance(exc, OSError) else "not valid JSON"
        raise ConfigError(
            "resume",
            str(meta_path),
            f"the sweep.json of the interrupted sweep ({what}): delete {out} to start afresh",
        ) from None
    if not isinstance(stored, dict) or stored.get("fingerprint") != sweep_fingerprint(spec):
        raise ConfigError(
            "resume",
            str(out),
            "the same sweep file, --runs and --seed as the interrupted sweep stored there",
        )
    started = stored.get("backend", "cpu")  # sweeps written before it was stored ran on cpu
    if backend is not None and backend != started:
        raise ConfigError(
            "backend",
            backend,
            f"{started!r}, the backend the interrupted sweep in {out} ran on (cpu and cuda "
            "results agree to rounding, not bit for bit; one table does not mix them)",
        )


def check_scheduler(scheduler: str | None, *, timeout: float = 5.0) -> str | None:
    """Check a ``--scheduler`` value, and that its address answers, before anything is written.

    Returns it unchanged: None, ``"local"``, or an address ``tcp://host:port``
    (also ``tls://``, ``ws://``, ``wss://``).

    Raises
    ------
    ConfigError
        For another form, or an address where nothing accepts a connection.
    """
    import socket
    from urllib.parse import urlsplit

    if scheduler is None or scheduler == "local":
        return scheduler
    allowed = "'local' or a Dask scheduler address tcp://host:port"
    if not isinstance(scheduler, str) or not scheduler.isprintable():
        raise ConfigError("scheduler", scheduler, allowed)
    try:
        parts = urlsplit(scheduler)
        host, port = parts.hostname, parts.port
    except ValueError:
        raise ConfigError("scheduler", scheduler, allowed) from None
    if parts.scheme not in ("tcp", "tls", "ws", "wss") or not host or port is None:
        raise ConfigError("scheduler", scheduler, allowed)
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except (OSError, UnicodeError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        raise ConfigError(
            "scheduler", scheduler, f"a reachable Dask scheduler address ({reason})"
        ) from None
    return scheduler


def _run_dask(
    spec: SweepSpec,
    plan: list[list[int]],
    scheduler: str,
    save: Callable,
    n_workers: int,
    simulate: Callable[..., pd.DataFrame] = simulate_chunk,
) -> None:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise ConfigError(
                "scheduler", scheduler, f"a reachable Dask scheduler address ({exc})"
            ) from None
    futures = {}
    try:
        for indices in plan:
            fut = client.submit(
                simulate,
                spec.source,
                spec.runs,
                spec.seed,
                indices,
                1,
                key=f"quadblf-{sweep_fingerprint(spec)}-{_chunk_name(indices)}",
                retries=3,
            )
            futures[fut.key] = (fut, indices)
        for fut in as_completed([f for f, _ in futures.values()]):
            save(fut.result(), futures[fut.key][1])
    except BaseException:
        for f, _ in futures.values():
            f.cancel()
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def collect(out: Path) -> pd.DataFrame:
    """All finished chunks of a sweep folder as one table sorted by (run, controller)."""
    files = sorted((Path(out) / "chunks").glob("runs-*.parquet"))
    if not files:
        return pd.DataFrame(columns=list(RESULT_KEYS))
    table = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
    return table.sort_values(list(RESULT_KEYS), kind="stable").reset_index(drop=True)
