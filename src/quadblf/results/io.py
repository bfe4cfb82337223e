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
from ..files import write_bytes_atomic, write_json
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
    "csv_bytes",
]


TIMESERIES_FORMATS = ("csv", "parquet", "compact", "none")
"""Formats of a run's saved time series.

``csv`` (9 significant digits) and ``parquet`` (full float64) keep every
recorded sample; ``compact`` keeps at most :data:`COMPACT_SAMPLES` of them
(every k-th and the last), in float32, for plotting: the metrics of such a run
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


def _compact_parquet(df: Any) -> tuple[bytes, dict[str, int]]:
    """The compact series (see :data:`TIMESERIES_FORMATS`) as Parquet bytes, and its layout."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    n = len(df)
    rows = compact_rows(n)
    every = int(rows[1] - rows[0]) if rows.size > 1 else 1
    part = df.iloc[rows]
    floats = [c for c in part.columns if c != "t" and part[c].dtype == "float64"]
    part = part.astype(dict.fromkeys(floats, "float32"))
    buf = io.BytesIO()
    # byte-stream-split separates the floats' bytes so zstd finds the slowly varying exponents
    pq.write_table(
        pa.Table.from_pandas(part, preserve_index=False),
        buf,
        compression="zstd",
        compression_level=9,
        use_byte_stream_split=True,
        use_dictionary=False,
    )
    return buf.getvalue(), {"every": every, "samples": int(rows.size), "full_samples": n}


def csv_bytes(df: Any) -> bytes:
    """``df.to_csv(index=False, float_format="%.9g")``, byte for byte, about three
    times faster.

    pandas formats every value in its own call; a run's 30 001 rows x 63
    columns took 1.6 s, most of a warm ``quadblf simulate``. Here each row is
    one ``%``-format of the row's values. Frames this fast path does not cover
    (NaN, which pandas writes as an empty field, or columns other than float,
    integer and boolean) go through pandas.
    """
    import numpy as np

    kinds = [df[c].dtype.kind for c in df.columns]
    names = [str(c) for c in df.columns]
    plain = all(k in "fib" for k in kinds) and all(
        n.isidentifier() and n.isascii()
        for n in names  # no quoting needed in the header
    )
    floats = [df[c].to_numpy() for c, k in zip(df.columns, kinds, strict=True) if k == "f"]
    if not plain or any(np.isnan(a).any() for a in floats):
        return str(df.to_csv(index=False, float_format="%.9g")).encode("utf-8")
    fmt = ",".join({"f": "%.9g", "i": "%d", "b": "%s"}[k] for k in kinds)
    columns = [df[c].to_numpy().tolist() for c in df.columns]
    lines = [",".join(names), *(fmt % row for row in zip(*columns, strict=True))]
    return ("\n".join(lines) + "\n").encode("utf-8")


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
        df = result.to_dataframe()
        if timeseries == "csv":
            data_bytes = csv_bytes(df)
        elif timeseries == "parquet":
            data_bytes = df.to_parquet(index=False, compression="zstd")
        else:
            data_bytes, layout = _compact_parquet(df)
        name = f"timeseries.{suffix}"
        files[name] = {"sha256": hashlib.sha256(data_bytes).hexdigest(), **layout}
        write_bytes_atomic(directory / name, data_bytes)
    for fmt in ("csv", "parquet"):
        if fmt != suffix:
            (directory / f"timeseries.{fmt}").unlink(missing_ok=True)
    data = dict(metrics if metrics is not None else summary(result))
    data.setdefault("settings", result.settings)
    data["files"] = files
    write_json(directory / "metrics.json", data)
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

    import pandas as pd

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
        df = pd.read_parquet(series) if series.suffix == ".parquet" else pd.read_csv(series)
    except (OSError, ValueError, RecursionError) as exc:
        detail = escape(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        raise ConfigError(
            "results",
            str(d),
            f"a run folder with timeseries.csv (or .parquet) and metrics.json ({detail})",
        ) from None
    n = len(df)

    def col(name: str, default: float | None = None) -> np.ndarray:
        if name in df.columns:
            return df[name].to_numpy(dtype=float)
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
    diag_names = ctrl_cls().diagnostic_names() if ctrl_cls else ()
    diagnostics = {k: col(k) for k in diag_names if k in df.columns}
    state_names = ctrl_cls().state_names() if ctrl_cls else ()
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


def _compact_every(meta: dict[str, Any], name: str) -> int | None:
    """``every`` of a compact series as ``save_result`` recorded it, else None."""
    info = dict(meta.get("files") or {}).get(name)
    if isinstance(info, dict) and "full_samples" in info:
        return int(info["every"])
    return None
