"""A run's files: its time series (CSV, Parquet, compact) and ``metrics.json``.

:func:`save_result` writes them (atomically, through :mod:`quadblf.files`);
:func:`read_result_fields` reads them back for
:func:`quadblf.results.result.load_result`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._names import REF_NAMES, STATE_NAMES
from ..errors import ConfigError, escape
from ..files import replace_atomic, write_json
from .status import Status

if TYPE_CHECKING:  # pragma: no cover
    from .result import SimResult

__all__ = [
    "save_result",
    "check_result_files",
    "read_result_fields",
    "TIMESERIES_FORMATS",
    "COMPACT_SAMPLES",
    "compact_rows",
    "write_csv",
]


TIMESERIES_FORMATS = ("csv", "parquet", "compact", "none")
"""Formats of a run's saved time series.

``csv`` (the default; every float64 in the shortest text that reads back exactly,
:func:`write_csv`) and ``parquet`` (float64, zstd) keep every recorded sample;
``compact`` keeps at most :data:`COMPACT_SAMPLES` of them (every k-th and the
last), in float32, for plotting: the metrics of such a run
are those of ``metrics.json``, computed from every sample before saving;
``none`` keeps the metrics only.
"""

COMPACT_SAMPLES = 3000
"""The most samples (plus the last) a ``compact`` time series keeps: ten per
millisecond-sampled second of a 30-s run, two per pixel of a 1400-px-wide figure."""


def compact_rows(n: int, max_samples: int = COMPACT_SAMPLES) -> np.ndarray:
    """Row indices a ``compact`` series keeps of ``n``: every k-th and the last.

    ``k = ceil((n - 1) / max_samples)``, so at most ``max_samples + 1`` rows
    and every row of a series already that short.
    """
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    every = max(1, -(-(n - 1) // max_samples))
    return np.unique(np.r_[np.arange(0, n, every), n - 1])


def _arrow_table(columns: dict[str, np.ndarray]) -> Any:
    """``columns`` (:meth:`~quadblf.results.result.SimResult.columns`) as a
    :class:`pyarrow.Table`, column order kept, without importing pandas.

    ``pyarrow.array`` and ``pyarrow.table`` import pandas to check for its types (half a
    second, a third of a warm ``quadblf simulate``); an array made from the numbers'
    buffer does not. Booleans (none in a run's columns) go through ``pyarrow.array``.
    """
    import pyarrow as pa

    arrays = []
    for v in columns.values():
        a = np.ascontiguousarray(v)
        if a.dtype.kind in "fiu" and a.dtype.isnative:
            arrays.append(
                pa.Array.from_buffers(pa.from_numpy_dtype(a.dtype), a.size, [None, pa.py_buffer(a)])
            )
        else:
            arrays.append(pa.array(a))
    return pa.Table.from_arrays(arrays, names=[str(c) for c in columns])


def _compact_parquet(columns: dict[str, np.ndarray]) -> tuple[Any, dict[str, int]]:
    """The compact series (see :data:`TIMESERIES_FORMATS`) as Parquet (a
    :class:`pyarrow.Buffer`), and its layout."""
    import pyarrow.parquet as pq

    n = len(columns["t"])
    rows = compact_rows(n)
    every = int(rows[1] - rows[0]) if rows.size > 1 else 1
    part = {
        name: v[rows].astype(np.float32) if name != "t" and v.dtype == np.float64 else v[rows]
        for name, v in columns.items()
    }
    sink = _pa_sink()
    # byte-stream-split separates the floats' bytes so zstd finds the slowly varying exponents
    pq.write_table(
        _arrow_table(part),
        sink,
        compression="zstd",
        compression_level=9,
        use_byte_stream_split=True,
        use_dictionary=False,
    )
    return sink.getvalue(), {
        "every": every,
        "samples": int(rows.size),
        "full_samples": n,
    }


def _pa_sink() -> Any:
    import pyarrow as pa

    return pa.BufferOutputStream()


def _parquet(columns: dict[str, np.ndarray]) -> tuple[Any, dict[str, int]]:
    """Every sample in float64, zstd-compressed Parquet (a :class:`pyarrow.Buffer`), and
    its layout (none)."""
    import pyarrow.parquet as pq

    sink = _pa_sink()
    pq.write_table(_arrow_table(columns), sink, compression="zstd")
    return sink.getvalue(), {}


class _HashingWriter:
    """A binary file that hashes what it passes on (pyarrow streams the CSV through it)."""

    closed = False

    def __init__(self, fh: Any, digest: Any) -> None:
        self.fh, self.digest = fh, digest

    def write(self, data: Any) -> int:
        self.digest.update(data)
        return int(self.fh.write(data))

    def flush(self) -> None:
        self.fh.flush()

    def close(self) -> None:  # the file is the caller's: flushed, synced and renamed there
        self.flush()


def write_csv(columns: dict[str, np.ndarray], fh: Any) -> None:
    """Write ``columns`` as CSV text (UTF-8) to the binary file ``fh``: a header row of
    the names, then one row per sample.

    Floats are written by Arrow's CSV writer in the shortest form that reads back
    as the same float64 (``0.1``, ``-0``, ``1e-7``, ``nan``, ``inf``), so a reader
    that rounds correctly (``pyarrow.csv.read_csv``, Python's ``float``, pandas >= 3's
    ``read_csv``) gets every value back bit for bit. A run's 30 001 rows x 63 columns
    take 0.15-0.25 CPU-s on the 2-core machine of ``docs/performance.md``, where
    pandas' ``to_csv`` (9 digits) took 0.8-1.6 s and its import another 0.5 s. The
    header is written as :mod:`csv` (and pandas) write it: unquoted unless a name
    needs it; booleans as ``True``/``False``, integers in decimal; each line ends in
    ``\\n``.

    Parameters
    ----------
    columns : dict of str to numpy.ndarray
        Equal-length 1-D arrays of float, integer or boolean values, in column order.
    fh : binary file
        Written in pieces of 1024 rows (the text is never held whole). Formatting
        pieces in two threads saved no wall time on the 2-core machine under load and
        cost CPU (``docs/performance.md``, "Default outputs").

    Raises
    ------
    TypeError
        For a column of another kind (text, objects) or shape.
    """
    import csv
    import io

    import pyarrow.csv as pc

    head = io.StringIO()
    csv.writer(head, lineterminator="\n").writerow([str(c) for c in columns])
    body: dict[str, np.ndarray] = {}
    for name, v in columns.items():
        a = np.asarray(v)
        if a.ndim != 1 or a.dtype.kind not in "fiub":
            raise TypeError(f"column {name!r}: 1-D float, integer or boolean values, not {a.dtype}")
        # Arrow writes booleans as true/false; pandas (and Python) as True/False
        body[name] = np.where(a, "True", "False") if a.dtype.kind == "b" else a
    fh.write(head.getvalue().encode("utf-8"))
    if body and len(next(iter(body.values()))):  # numbers and True/False: no quotes needed
        options = pc.WriteOptions(include_header=False, quoting_style="none")
        pc.write_csv(_arrow_table(body), fh, options)


def save_result(
    result: SimResult,
    directory: Path,
    *,
    metrics: dict[str, Any] | None = None,
    timeseries: str = "csv",
) -> Path:
    """Write the time series (header row, SI units, angles in rad) and ``metrics.json``.

    ``metrics`` defaults to :func:`quadblf.results.metrics.summary` of the result;
    the run's settings are stored alongside under ``"settings"``.
    ``timeseries``: one of :data:`TIMESERIES_FORMATS`; a time series of the
    other format left in ``directory`` by an earlier run is removed.
    ``metrics.json`` is written last and records the SHA-256 of the time
    series it belongs to (:func:`check_result_files`): a run interrupted
    between the two files leaves a pair that ``load_result`` refuses.
    """
    from .metrics import summary

    if timeseries not in TIMESERIES_FORMATS:
        raise ConfigError("timeseries", timeseries, "one of " + ", ".join(TIMESERIES_FORMATS))
    directory.mkdir(parents=True, exist_ok=True)
    files: dict[str, Any] = {}
    layout: dict[str, int] = {}
    suffix = "parquet" if timeseries == "compact" else timeseries
    if timeseries != "none":
        columns = result.columns()  # to_dataframe()'s columns, without pandas
        name = f"timeseries.{suffix}"
        digest = hashlib.sha256()
        if timeseries == "csv":  # streamed into the file, hashed on the way
            replace_atomic(
                directory / name, lambda fh: write_csv(columns, _HashingWriter(fh, digest))
            )
        else:
            data, layout = (
                _parquet(columns) if timeseries == "parquet" else _compact_parquet(columns)
            )
            digest.update(data)
            replace_atomic(directory / name, lambda fh: fh.write(data))
        files[name] = {"sha256": digest.hexdigest(), **layout}
    for fmt in ("csv", "parquet"):
        if fmt != suffix:
            (directory / f"timeseries.{fmt}").unlink(missing_ok=True)
    meta = dict(metrics if metrics is not None else summary(result))
    meta.setdefault("settings", result.settings)
    meta["files"] = files
    write_json(directory / "metrics.json", meta)
    return directory


def check_result_files(directory: Path, meta: dict[str, Any]) -> None:
    """Refuse a run folder whose files do not belong together (see :func:`save_result`)."""

    files = meta.get("files")
    if files is None:  # written before the files were recorded
        return
    for name, info in dict(files).items():
        path = directory / str(name)
        try:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError as exc:
            raise ConfigError("results", str(path), f"a readable file ({exc.strerror})") from None
        if digest != dict(info).get("sha256"):
            raise ConfigError(
                "results",
                str(path),
                "the file metrics.json was written with (this one is from another run, or was "
                "cut short): run again",
            )


def read_result_fields(directory: Path) -> dict[str, Any]:
    """The fields of a :class:`~quadblf.results.result.SimResult` read from a run folder.

    See :func:`quadblf.results.result.load_result`, which builds the result from them.
    """

    import pyarrow as pa

    from ..control import CONTROLLERS

    d = directory
    series = d / "timeseries.parquet"
    if not series.is_file():
        series = d / "timeseries.csv"
    try:
        meta = json.loads((d / "metrics.json").read_text(encoding="utf-8"))
        if not isinstance(meta, dict):
            raise ValueError("metrics.json is not a JSON object")
        check_result_files(d, meta)  # the two files were written together
        table = _read_series(series)
    except (OSError, ValueError, RecursionError, pa.ArrowException) as exc:
        detail = escape(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        raise ConfigError(
            "results",
            str(d),
            f"a run folder with timeseries.csv (or .parquet) and metrics.json ({detail})",
        ) from None
    n = table.num_rows
    first = {name: i for i, name in reversed(list(enumerate(table.column_names)))}

    def col(name: str, default: float | None = None) -> np.ndarray:
        if name in first:
            try:
                return np.asarray(
                    table.column(first[name]).to_numpy(zero_copy_only=False), dtype=float
                )
            except (ValueError, TypeError):
                raise ConfigError(str(series), name, "a column of numbers") from None
        if default is None:
            raise ConfigError(str(series), name, "a time series with this column")
        return np.full(n, default)

    x = np.stack([col(s) for s in STATE_NAMES], axis=1)
    reference = np.stack([col(s, 0.0) for s in REF_NAMES], axis=1)
    u = np.stack([col(f"U{i}") for i in range(1, 5)], axis=1)
    u_applied = np.stack([col(f"U{i}_applied", None) for i in range(1, 5)], axis=1)
    w = np.stack([col(f"w{i}", 0.0) for i in range(1, 5)], axis=1)
    oor = np.repeat(col("rotor_out_of_range", 0.0)[:, None] > 0, 4, axis=1)
    settings = meta.get("settings", {})
    name = settings.get("controller", {}).get("controller", "backstepping")
    ctrl_cls = CONTROLLERS.get(name)
    saved = settings.get("controller", {})
    diag_names, state_names = ctrl_cls.saved_names(saved) if ctrl_cls else ((), ())
    diagnostics = {k: col(k) for k in diag_names if k in first}
    xc = np.stack([col(s) for s in state_names], axis=1) if state_names else np.zeros((n, 0))
    return dict(
        t=col("t"),
        x=x,
        reference=reference,
        u=u,
        u_applied=u_applied,
        rotor_speeds=w,
        rotor_out_of_range=oor,
        diagnostics=diagnostics,
        controller_states=xc,
        controller_state_names=tuple(state_names),
        status=Status(meta["status"]),
        message=meta.get("message", ""),
        t_end=float(meta.get("t_end", col("t")[-1] if n else 0.0)),
        event=meta.get("event", {}) or {},
        settings=settings,
        wall_time=0.0,
        projection_clips=int(meta.get("projection_clips", 0)),
        compact_every=_compact_every(meta, series.name),
    )


def _read_series(path: Path) -> Any:
    """A saved time series as a :class:`pyarrow.Table`: Parquet as stored; CSV with every
    column read as float64 by Arrow's parser, which rounds correctly, so the values
    :func:`write_csv` wrote come back bit for bit (before pandas 3, pandas' default
    parser could be an ulp off), whatever Arrow would infer from the text (integers
    for whole numbers, nulls for NaN; empty fields, pandas' NaN, are NaN too)."""
    import csv

    import pyarrow as pa
    import pyarrow.csv as pc
    import pyarrow.parquet as pq

    if path.suffix == ".parquet":
        return pq.read_table(path)
    with open(path, encoding="utf-8", newline="") as fh:
        names = next(csv.reader(fh), [])
    convert = pc.ConvertOptions(column_types=dict.fromkeys(names, pa.float64()))
    return pc.read_csv(path, convert_options=convert)


def _compact_every(meta: dict[str, Any], name: str) -> int | None:
    """``every`` of a compact series as ``save_result`` recorded it, else None."""
    info = dict(meta.get("files") or {}).get(name)
    if isinstance(info, dict) and "full_samples" in info:
        return int(info["every"])
    return None
