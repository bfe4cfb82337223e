"""Which of the report's figures changed since the last run: digests of what each is drawn from.

A figure of the report (its PNG and SVG) or one of its GIFs is a function of
the runs it is drawn from (each run's data as loaded, a
:class:`~quadblf.results.result.SimResult`, and its manifest entry), the
bounds, its title and caption, and the code that draws it: quadblf's sources,
the versions of Matplotlib, NumPy and Pillow, and Matplotlib's rc settings.
:func:`digest` hashes all of these. The report stores it beside the figure,
in ``NAME.digest`` (JSON: the digest, the SHA-256 of each file written, what
the report lists), written after the files; a later
:func:`~quadblf.experiments.report.build_outputs` keeps a figure whose digest
and files are unchanged (:func:`kept`) and draws the others. A changed run, a
changed bound, an edited, truncated or missing file, another version of
quadblf or Matplotlib: the figure is drawn again.

The run's wall time is left out (it changes at every run, and no figure draws
it); anything else that changes between two runs of the same study would only
make every figure be drawn again, never one be kept that should not.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import os
import stat
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..files import write_text_atomic
from ..results.result import SimResult

__all__ = [
    "code_fingerprint",
    "result_digest",
    "digest",
    "sidecar",
    "kept",
    "likely_kept",
]

NOT_DRAWN = frozenset({"wall_time"})
"""Fields of a :class:`SimResult` no figure draws and that differ between two runs of the
same study: left out of :func:`result_digest`."""

NOT_DRAWN_ENTRY = frozenset({"wall_time_s"})
"""Keys of a run's manifest entry left out of :func:`digest`, for the same reason."""


NOT_RENDERING_RC = ("backend", "interactive", "toolbar", "savefig.directory", "webagg.", "keymap.")
"""Matplotlib rc settings that do not change a saved figure, left out of
:func:`code_fingerprint`: ``matplotlib.use("Agg")`` (``quadblf certify`` calls it) turns
``backend`` from ``'agg'`` into ``'Agg'``, and a ``quadblf plot`` after a
``quadblf reproduce`` would draw every figure again."""


def _feed(h: Any, value: Any) -> None:
    """Feed ``value`` to the hash ``h``, with its type and shape, so that no two values
    (an array and its transpose, ``"1"`` and ``1``) feed the same bytes."""
    if isinstance(value, np.ndarray):
        h.update(f"array {value.dtype.str} {value.shape}\0".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, Mapping):
        h.update(f"map {len(value)}\0".encode())
        for k in sorted(value, key=repr):
            _feed(h, k)
            _feed(h, value[k])
    elif isinstance(value, list | tuple):
        h.update(f"seq {len(value)}\0".encode())
        for v in value:
            _feed(h, v)
    elif isinstance(value, enum.Enum):
        h.update(f"enum {type(value).__qualname__}.{value.name}\0".encode())
    elif value is None or isinstance(value, bool | int | float | str):
        h.update(f"{type(value).__name__} {value!r}\0".encode())
    else:  # a type this module does not know: its repr, which is stable for dataclasses
        h.update(f"other {type(value).__qualname__} {value!r}\0".encode())


def result_digest(result: SimResult) -> str:
    """SHA-256 of everything a figure can draw from ``result``: every field but the wall time.

    Parameters
    ----------
    result : SimResult
        A run as loaded from its saved files.

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    h = hashlib.sha256()
    for f in dataclasses.fields(result):
        if f.name not in NOT_DRAWN:
            h.update(f"{f.name}\0".encode())
            _feed(h, getattr(result, f.name))
    return h.hexdigest()


def _package_sources() -> str:
    """The digest of the package's sources taken at import
    (:data:`quadblf._compile.jit.SOURCE_DIGEST`, which numba's cached kernels are checked
    against: every ``*.py`` file), not hashed again."""
    from .._compile import jit

    return jit.SOURCE_DIGEST


def code_fingerprint() -> str:
    """SHA-256 of the code that draws the figures.

    Every source file of the installed quadblf package (a figure's style, a
    controller's label or colour, the report's settings: any change draws
    every figure again), the versions of Matplotlib,
    NumPy and Pillow, and Matplotlib's rc settings as they are now.

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    import matplotlib
    import PIL

    h = hashlib.sha256()
    h.update(_package_sources().encode())
    versions = (matplotlib.__version__, np.__version__, PIL.__version__)
    h.update(f"{versions}\0".encode())
    rc = matplotlib.rcParams
    _feed(h, {k: repr(v) for k, v in rc.items() if not k.startswith(NOT_RENDERING_RC)})
    return h.hexdigest()


def digest(
    code: str, what: Iterable[Any], entries: Iterable[Mapping[str, Any]], runs: Iterable[str]
) -> str:
    """The digest of one figure: the code that draws it, what it is (kind, title, bounds,
    ...), the manifest entries of the runs it is drawn from, and those runs.

    Parameters
    ----------
    code : str
        :func:`code_fingerprint` (computed once for every figure of a report).
    what : iterable
        Plain values (str, float, dataclasses, ...) that say what is drawn.
    entries : iterable of dict
        The manifest entries of the runs drawn, in the order drawn.
    runs : iterable of str
        The :func:`result_digest` of each of those runs, as loaded.

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    h = hashlib.sha256()
    h.update(f"code {code}\0".encode())
    _feed(h, list(what))
    _feed(h, [{k: v for k, v in e.items() if k not in NOT_DRAWN_ENTRY} for e in entries])
    for r in runs:
        h.update(f"run {r}\0".encode())
    return h.hexdigest()


def sidecar(path: Path) -> Path:
    """Where the digest of the figure (or GIF) at ``path`` is stored: ``path`` + ``.digest``."""
    return path.with_name(path.name + ".digest")


def _regular_bytes(path: Path) -> bytes | None:
    """The bytes of ``path`` if it is a regular file (not a link), else None."""
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):
            return None
        return path.read_bytes()
    except OSError:
        return None


def write_sidecar(path: Path, value: str, files: list[Path], record: dict[str, str]) -> None:
    """Store ``value`` (a :func:`digest`) beside the figure at ``path``, once ``files`` are written.

    Parameters
    ----------
    path : Path
        The figure (as :func:`sidecar` takes it).
    value : str
        Its digest.
    files : list of Path
        The files written for it (their SHA-256 are stored: one edited later is drawn again).
    record : dict
        What the report lists for it besides the files (title, width), returned by :func:`kept`.
    """
    hashes = {}
    for f in files:
        data = _regular_bytes(f)
        if data is None:  # not written after all: nothing to keep
            return
        hashes[f.name] = hashlib.sha256(data).hexdigest()
    content = {"digest": value, "code": code_fingerprint(), "files": hashes, "record": record}
    write_text_atomic(sidecar(path), json.dumps(content, indent=1, sort_keys=True) + "\n")


def kept(
    path: Path, value: str, files: list[Path]
) -> tuple[dict[str, str], dict[Path, bytes]] | None:
    """The stored record and the bytes of ``files`` if the figure at ``path`` has digest
    ``value`` and its files are those written with it; None if it must be drawn.

    Parameters
    ----------
    path : Path
        The figure (as :func:`sidecar` takes it).
    value : str
        The digest it must have.
    files : list of Path
        Its files.

    Returns
    -------
    tuple or None
        ``(record, {file: bytes})``.
    """
    raw = _regular_bytes(sidecar(path))
    if raw is None:
        return None
    try:
        content = json.loads(raw)
        if content["digest"] != value:
            return None
        hashes, record = dict(content["files"]), dict(content["record"])
    except (ValueError, KeyError, TypeError, RecursionError):  # not one this module wrote
        return None
    if sorted(hashes) != sorted(f.name for f in files):
        return None
    found = {}
    for f in files:
        data = _regular_bytes(f)
        if data is None or hashlib.sha256(data).hexdigest() != hashes[f.name]:
            return None
        found[f] = data
    if not all(isinstance(v, str) for v in record.values()):
        return None
    return {str(k): str(v) for k, v in record.items()}, found


def likely_kept(folder: Path) -> bool:
    """Whether ``folder`` (a study) holds a figure digest written by this very code: its
    figures will likely be kept, so drawing processes need not be started ahead."""
    for found in sorted(folder.glob("*/figures/*.digest")):
        raw = _regular_bytes(found)
        try:
            return raw is not None and json.loads(raw).get("code") == code_fingerprint()
        except (ValueError, AttributeError, RecursionError):
            return False
    return False
