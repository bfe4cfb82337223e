"""Writing run outputs (``timeseries.csv``, ``metrics.json``); reading them back is
:func:`quadblf.simulation.load_result`.

Every file is written to a temporary name in the target directory and renamed
into place, so an interrupted write never leaves a partial file, and a
symbolic link planted at the destination is replaced, never followed.
A whole output folder (``quadblf reproduce``) is committed at once by
:func:`committed_folder`; :func:`ensure_dir` creates folders inside an output
folder without following a link planted there.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .simulation import SimResult

__all__ = [
    "save_result",
    "check_result_files",
    "write_json",
    "write_text_atomic",
    "write_bytes_atomic",
    "replace_atomic",
    "atomic_file",
    "write_figure",
    "to_jsonable",
    "check_output_dir",
    "ensure_dir",
    "committed_folder",
    "TIMESERIES_FORMATS",
    "COMPACT_SAMPLES",
    "compact_rows",
]

_UMASK = os.umask(0)
os.umask(_UMASK)


def to_jsonable(obj: Any) -> Any:
    """Convert NumPy scalars/arrays, tuples, enums and non-finite floats to JSON data.

    Non-finite floats become ``None`` (JSON has no NaN).
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [to_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "value") and obj.__class__.__class__.__name__ == "EnumType":
        return obj.value
    return obj


def check_output_dir(path: str | Path, *, field: str = "--out") -> Path:
    """Check, before anything is computed or written, that ``path`` can be an output folder.

    The folder may exist (then it must be a folder we may write in) or not
    (then its nearest existing parent must be such a folder, and no component
    of the name too long for the file system). Nothing is created.

    Raises
    ------
    OutputFolderError
        A :class:`~quadblf.errors.ConfigError` naming the path and what is wrong
        with it (the command line exits with status 1).
    """
    from .errors import OutputFolderError as ConfigError

    p = Path(path)
    if str(p) == "" or "\0" in str(p):
        raise ConfigError(field, str(p), "a folder name")
    allowed = "a folder that exists or can be created, and can be written"
    probe = p.absolute()
    missing: list[str] = []
    try:
        while not probe.exists() and not probe.is_symlink():
            missing.append(probe.name)
            probe = probe.parent
        if not probe.is_dir():
            what = "not a folder" if probe == p.absolute() else f"{probe} is not a folder"
            raise ConfigError(field, str(p), f"{allowed} ({what})")
        if not os.access(probe, os.W_OK | os.X_OK):
            raise ConfigError(field, str(p), f"{allowed} ({probe} is not writable)")
        name_max = os.pathconf(probe, "PC_NAME_MAX") if hasattr(os, "pathconf") else 255
    except OSError as exc:
        raise ConfigError(field, str(p), f"{allowed} ({exc.strerror})") from None
    for name in missing:
        if len(os.fsencode(name)) > name_max:
            raise ConfigError(field, str(p), f"{allowed} (a name longer than {name_max} bytes)")
    return p


def ensure_dir(path: str | Path, *, root: str | Path) -> Path:
    """Create the folder ``path`` inside the output folder ``root``, never through a link.

    ``root`` (the user's ``--out``; it may itself be a link the user gave) is
    created if needed; below it, a component of ``path`` that is a symbolic
    link (planted to send the output elsewhere) or not a folder is refused,
    never followed.

    Raises
    ------
    OutputFolderError
        Naming the component.
    """
    from .errors import OutputFolderError

    root, path = Path(root), Path(path)
    rel = Path(os.path.relpath(path.absolute(), root.absolute()))
    if rel.parts[:1] == ("..",):
        raise ValueError(f"{path} is not inside {root}")
    root.mkdir(parents=True, exist_ok=True)
    cur = root
    for part in () if rel == Path(".") else rel.parts:
        cur = cur / part
        if cur.is_symlink():
            raise OutputFolderError(
                "--out", str(cur), "a folder, not a symbolic link (it is never followed: remove it)"
            )
        try:
            cur.mkdir()
        except FileExistsError:
            if not cur.is_dir():
                raise OutputFolderError("--out", str(cur), "a folder (this is a file)") from None
    return path


_STAGE = ".quadblf-new-"
_OLD = ".quadblf-old"


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where the
    system or the file system cannot."""
    import sys

    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), ctypes.c_uint(rename_exchange))
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def _recover(target: Path) -> None:
    """Undo what a process killed inside :func:`committed_folder` left beside ``target``
    (folders named ``.NAME.quadblf-*``, which only it creates)."""
    old = target.with_name(f".{target.name}{_OLD}")
    if old.is_dir() and not old.is_symlink():
        if not os.path.lexists(target):  # killed between the two renames: put it back
            os.rename(old, target)
        else:  # killed while removing the previous output
            shutil.rmtree(old)
    for stale in target.parent.glob(f".{target.name}{_STAGE}*"):
        if stale.is_dir() and not stale.is_symlink():
            shutil.rmtree(stale)


@contextmanager
def committed_folder(out: str | Path, *, owned: str = "manifest.json") -> Iterator[Path]:
    """Write a whole output folder and commit it at once: the previous one or the new one.

    Yields a fresh, empty staging folder beside ``out`` (``.NAME.quadblf-new-*``).
    When the block ends normally, the staging folder takes ``out``'s place in
    one atomic step (Linux: ``renameat2(RENAME_EXCHANGE)``; elsewhere two
    renames, the second undone if it fails, and a process killed between them
    is repaired by the next call) and the previous output is removed. If the
    block raises (Ctrl-C included), the staging folder is removed and ``out``
    is left exactly as it was.

    ``out`` belongs to the command: an existing ``out`` must be empty or hold
    ``owned`` at its top (the output of an earlier run), and it is replaced as a
    whole. A link given as ``out`` is followed (it is the user's argument); a
    link inside is never followed (the new output is written into a fresh folder).

    Raises
    ------
    OutputFolderError
        Before anything is written, for an ``out`` that holds other files, that
        is the working directory or one of its parents, or whose parent cannot
        be written.
    """
    from .errors import OutputFolderError

    given = Path(out)
    target = Path(os.path.realpath(given))
    _recover(target)
    if target.exists():
        if not target.is_dir():
            raise OutputFolderError("--out", str(given), "a folder (this is a file)")
        cwd = Path.cwd().resolve()
        if target == cwd or target in cwd.parents:
            raise OutputFolderError(
                "--out",
                str(given),
                "a folder other than the working directory and its parents (it is replaced "
                "as a whole)",
            )
        if any(target.iterdir()) and not (target / owned).is_file():
            raise OutputFolderError(
                "--out",
                str(given),
                f"a new or empty folder, or the output of an earlier run (with {owned}): it "
                "holds other files, and is replaced as a whole",
            )
    created = [p for p in reversed(target.parents) if not os.path.lexists(p)]
    for p in created:  # removed again if nothing is committed
        p.mkdir()
    stage = None
    try:
        if not os.access(target.parent, os.W_OK | os.X_OK):
            raise OutputFolderError(
                "--out", str(given), f"a folder in a writable folder ({target.parent} is not)"
            )
        stage = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}{_STAGE}"))
        os.chmod(stage, 0o777 & ~_UMASK)
        yield stage
        _commit(stage, target)
    except BaseException:
        if stage is not None and os.path.lexists(stage):
            shutil.rmtree(stage, ignore_errors=True)
        for p in reversed(created):
            if not os.path.lexists(target):
                try:
                    p.rmdir()
                except OSError:
                    break
        raise


def _commit(stage: Path, target: Path) -> None:
    """Put ``stage`` in ``target``'s place at once; remove what was there."""
    if not os.path.lexists(target):
        os.rename(stage, target)
        return
    old = target.with_name(f".{target.name}{_OLD}")
    if _exchange(stage, target):  # stage now holds the previous output
        os.rename(stage, old)
    else:
        os.rename(target, old)
        try:
            os.rename(stage, target)
        except BaseException:
            os.rename(old, target)
            raise
    try:  # committed: the previous output goes, even if interrupted while it goes
        shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(old, ignore_errors=True)
        raise


def _publish(tmp: str | Path, path: Path) -> None:
    """Give the finished temporary file ``tmp`` the mode of a new file and rename it onto ``path``.

    ``tempfile.mkstemp`` creates its file readable by its owner only (0600);
    every output gets the mode ``open()`` would give a new file instead
    (0666 less the umask: 0644 under the usual 022), whoever wrote it.
    """
    os.chmod(tmp, 0o666 & ~_UMASK)
    os.replace(tmp, path)


def replace_atomic(path: Path, write: Any) -> None:
    """Write a file through a temporary one in the same folder and an atomic rename.

    ``write(fh)`` fills the temporary file (opened in binary mode). The rename
    replaces whatever is at ``path`` (a symbolic link planted there is
    replaced, never followed); on any failure the temporary file is removed.
    The file gets the mode of a new file (0666 less the umask).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        _publish(tmp, path)
    except BaseException as exc:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:  # a write: name the file
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise


@contextmanager
def atomic_file(path: str | Path, *, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary file beside ``path`` for a writer that needs a file name; renamed onto
    ``path`` when the block ends.

    For the writers :func:`replace_atomic` cannot hand a file object (an
    ffmpeg process, Pillow's GIF writer): the block writes the yielded path,
    then the file gets the mode of a new file (0666 less the umask) and
    replaces ``path`` at once. If the block raises, the temporary file is
    removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or Path
        The file to write (its folder is created if needed).
    suffix : str
        End of the temporary file's name (a writer may pick its format by it).

    Yields
    ------
    Path
        The temporary file, ``.<name>.<random><suffix>`` in ``path``'s folder
        (empty, created readable by its owner only until it is published).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        _publish(tmp, path)
    finally:
        if os.path.lexists(tmp):
            tmp.unlink()


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    replace_atomic(path, lambda fh: fh.write(data))


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file and a rename."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_figure(fig: Any, path: Path, **savefig_kwargs: Any) -> bytes:
    """Render a Matplotlib figure in the format of ``path``'s suffix and write it atomically.

    Returns the bytes written (the report embeds the PNG).
    """
    import io as _io

    buf = _io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip("."), **savefig_kwargs)
    data = buf.getvalue()
    write_bytes_atomic(path, data)
    return data


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON (atomically)."""
    write_text_atomic(path, json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n")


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

    ``metrics`` defaults to :func:`quadblf.metrics.summary` of the result;
    the run's settings are stored alongside under ``"settings"``.
    ``timeseries``: one of :data:`TIMESERIES_FORMATS`; a time series of the
    other format left in ``directory`` by an earlier run is removed.
    ``metrics.json`` is written last and records the SHA-256 of the time
    series it belongs to (:func:`check_result_files`): a run interrupted
    between the two files leaves a pair that ``load_result`` refuses.
    """
    from .errors import ConfigError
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
    from .errors import ConfigError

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
