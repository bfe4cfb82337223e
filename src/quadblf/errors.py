"""Exceptions raised by quadblf.

All input errors subclass :class:`ValueError` (as python-control's
``ControlDimension`` does), so ``except ValueError`` keeps working for callers
who do not care about the details, while the attributes say exactly which field
was wrong and what was allowed.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["ConfigError", "check_finite", "check_positive", "check_range", "check_choice"]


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
        super().__init__(f"{field} = {value!r} is not allowed: expected {allowed}")


def check_finite(field: str, value: Any) -> float:
    """Return ``value`` as a float, or raise :class:`ConfigError` if it is not finite."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(field, value, "a finite real number") from None
    if isinstance(value, bool) or not math.isfinite(v):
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
    """Return ``value`` after checking it is one of ``choices``."""
    if value not in choices:
        raise ConfigError(field, value, "one of " + ", ".join(repr(c) for c in choices))
    return str(value)
