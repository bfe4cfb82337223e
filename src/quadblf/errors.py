"""Exceptions raised by quadblf.

All input errors subclass :class:`ValueError` (as python-control's
``ControlDimension`` does), so ``except ValueError`` keeps working for callers
who do not care about the details, while the attributes say exactly which field
was wrong and what was allowed.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from numpy import bool_ as np_bool

__all__ = [
    "ConfigError",
    "OutputFolderError",
    "BackendUnavailableError",
    "ControllerDefinitionError",
    "check_finite",
    "check_positive",
    "check_range",
    "check_choice",
    "check_name",
    "check_int",
    "check_array",
    "fields_as_written",
    "is_number",
    "escape",
    "safe_repr",
]

#: longest rendering of a value in an error message (the rest is elided)
_MAX_VALUE_CHARS = 120


def escape(text: object) -> str:
    """``text`` with control characters, newlines and escapes written as ``repr`` does.

    Field names come from the user's keys: a key holding a newline must not forge
    a second line of an error message, nor one holding a terminal escape clear the
    screen. Printable characters (any script) are kept as they are.
    """
    s = str(text)
    if s.isprintable():
        return s
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in s)


def safe_repr(value: object, limit: int = _MAX_VALUE_CHARS) -> str:
    """A one-line ``repr`` of ``value``, at most ``limit`` characters, that never raises.

    Deeply nested data (``RecursionError``), integers beyond the decimal-string
    limit (``ValueError``) and objects with broken ``__repr__`` are rendered by
    their type alone.
    """
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 256:
        return f"<an integer of {value.bit_length()} bits>"
    try:
        text = repr(value)
    except Exception:  # a value's own repr failing must not hide the message
        text = f"<{type(value).__name__}>"
    text = escape(text)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


def is_number(value: object) -> bool:
    """True for a real number (Python or NumPy) that is not a bool and not a string."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np_bool)


class ConfigError(ValueError):
    """A parameter, setting or configuration entry is invalid.

    Parameters
    ----------
    field : str
        Dotted name of the offending field, e.g. ``"vehicle.m"``.
    value : object
        The value that was given.
    allowed : str
        Human-readable description of the allowed values, e.g. ``"> 0 (kg)"``.

    Attributes
    ----------
    field, value, allowed : as above.
    """

    def __init__(self, field: str, value: Any, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(
            f"{escape(field)} = {safe_repr(value)} is not allowed: expected {escape(allowed)}"
        )


class OutputFolderError(ConfigError):
    """An output folder cannot be used: a file, not writable, a name too long, a
    symbolic link planted where a folder of the output goes, or a folder with files
    that are not a command's own output.

    A :class:`ConfigError` (so a :class:`ValueError`), found before anything is
    computed or written; the command line reports it in one line, naming the
    path, with exit status 1, as a full disk or a refused permission.
    """


class BackendUnavailableError(ConfigError):
    """A compute backend was asked for that this machine cannot run.

    Raised, before anything is computed, for ``backend="cuda"`` without
    numba-cuda, without a CUDA driver or without a CUDA device;
    ``allowed`` says what is missing and how to get it.
    """


class ControllerDefinitionError(ConfigError):
    """A controller class (the user's own, ``docs/controllers.md``) is declared wrongly.

    Raised when the class is registered (:func:`quadblf.control.register`, so when its
    file is imported or named with ``--plugin``), or when numba cannot compile its law,
    before anything is simulated. The message is at most three lines; the first names
    the file, line and function of the mistake. The command line prints it alone and
    exits with status 2.

    Parameters
    ----------
    where : str
        ``"path:line: function"`` of the mistake.
    problem : str
        What is wrong, in one line.
    fix : str
        What to do instead, in one line ("" for none).
    """

    def __init__(self, where: str, problem: str, fix: str = "") -> None:
        self.field = where
        self.value = problem
        self.allowed = fix
        lines = [f"{escape(where)}: {escape(problem)}"] + ([f"  {escape(fix)}"] if fix else [])
        ValueError.__init__(self, "\n".join(lines))


def check_finite(field: str, value: Any) -> float:
    """Return ``value`` as a float, or raise :class:`ConfigError` if it is not finite.

    Only real numbers are accepted: a string (``"30"``), a bool, a list or
    ``None`` is refused, as is an integer too large for a float.
    """
    if not is_number(value):
        raise ConfigError(field, value, "a finite real number")
    try:
        v = float(value)
    except (OverflowError, TypeError, ValueError):
        raise ConfigError(field, value, "a finite real number") from None
    if not math.isfinite(v):
        raise ConfigError(field, value, "a finite real number")
    return v


def check_positive(field: str, value: Any, unit: str = "", *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float after checking it is finite and > 0 (or >= 0)."""
    v = check_finite(field, value)
    op = ">=" if allow_zero else ">"
    if v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(field, value, f"a finite number {op} 0" + (f" ({unit})" if unit else ""))
    return v


def check_range(
    field: str,
    value: Any,
    low: float,
    high: float,
    unit: str = "",
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``value`` as a float after checking ``low <= value <= high``.

    ``low_open`` / ``high_open`` make the corresponding end exclusive.
    """
    v = check_finite(field, value)
    bad_low = v <= low if low_open else v < low
    bad_high = v >= high if high_open else v > high
    if bad_low or bad_high:
        lb = "(" if low_open else "["
        hb = ")" if high_open else "]"
        raise ConfigError(
            field, value, f"a number in {lb}{low:g}, {high:g}{hb}" + (f" {unit}" if unit else "")
        )
    return v


def check_choice(field: str, value: Any, choices: tuple[str, ...]) -> str:
    """Return ``value`` after checking it is a string among ``choices``."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(field, value, "one of " + ", ".join(repr(c) for c in choices))
    return value


def check_name(field: str, value: Any, choices: Any) -> str:
    """Return ``value`` after checking it is a string and a key of ``choices``.

    ``choices`` may be a mapping (the registered names); a list or table given
    where a name is expected is refused, not looked up (it is unhashable).
    """
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(field, value, "one of " + ", ".join(str(c) for c in choices))
    return value


def check_int(field: str, value: Any, low: int, high: int | None = None) -> int:
    """Return ``value`` after checking it is an integer (not a bool) in ``[low, high]``."""
    import numpy as np

    ok = isinstance(value, int | np.integer) and not isinstance(value, bool)
    if not ok or value < low or (high is not None and value > high):
        allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high:g}]"
        raise ConfigError(field, value, allowed)
    return int(value)


def check_array(
    field: str, value: Any, shape: tuple[int, ...], *, finite: bool = True, what: str = ""
) -> Any:
    """Return ``value`` as a float array of exactly ``shape``, or raise :class:`ConfigError`.

    Only real numbers are accepted, as by :func:`check_finite`: a string, a
    mapping, ``None``, complex numbers (whose imaginary part would be dropped),
    bools, dates and ragged nestings are refused, as is an array of another
    shape (``(4, 1)`` where ``(4,)`` is expected is not reshaped).

    Parameters
    ----------
    field : str
        The name reported (``"x0"``, ``"action"``).
    value : array_like
        What the user gave.
    shape : tuple of int
        The exact shape expected.
    finite : bool
        Also refuse NaN and infinities (default).
    what : str
        How the allowed values read in the message (default: from ``shape``).

    Returns
    -------
    numpy.ndarray
        A new float64 array of ``shape``.
    """
    import numpy as np

    allowed = what or (
        f"an array of shape {shape} of " + ("finite real numbers" if finite else "real numbers")
    )
    if value is None or isinstance(value, str | bytes | bytearray | dict | set | frozenset):
        raise ConfigError(field, value, allowed)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError, RecursionError):  # ragged, broken sequences
        raise ConfigError(field, value, allowed) from None
    if arr.dtype.kind == "O":
        if not all(is_number(v) for v in arr.flat):
            raise ConfigError(field, value, allowed)
        try:
            arr = arr.astype(float)
        except (TypeError, ValueError, OverflowError):  # an integer too large for a float
            raise ConfigError(field, value, allowed) from None
    elif arr.dtype.kind not in "iuf":  # complex, bool, strings, dates, records
        raise ConfigError(field, value, allowed)
    if arr.shape != tuple(shape):
        raise ConfigError(field, arr.shape, allowed)
    out = np.array(arr, dtype=float)
    if finite and not np.all(np.isfinite(out)):
        raise ConfigError(field, out.tolist(), allowed)
    return out


@contextmanager
def fields_as_written(prefixes: Mapping[str, str]) -> Iterator[None]:
    """Report a :class:`ConfigError` raised inside under the name the user wrote.

    A sweep's ``[scenario] controller_rate`` is checked by
    :class:`~quadblf.sim.settings.SimSettings`, which names it
    ``simulation.controller_rate``, a key the sweep file does not have: inside
    ``fields_as_written({"simulation.": "scenario."})`` it is reported as
    ``scenario.controller_rate``. The first prefix of ``prefixes`` (in order) that
    begins the field is replaced; other fields, and the subclasses of
    :class:`ConfigError` (a bad folder, a controller declared wrongly), pass as
    they are.
    """
    try:
        yield
    except ConfigError as exc:
        if type(exc) is not ConfigError:
            raise
        for old, new in prefixes.items():
            if exc.field.startswith(old):
                raise ConfigError(new + exc.field[len(old) :], exc.value, exc.allowed) from None
        raise
