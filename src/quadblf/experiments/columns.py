"""The report's table columns in words: label, unit, glossary entry, display format.

Every table of :mod:`quadblf.experiments.report` keeps its machine-readable
column names (``rmse_x``, ``saturation_fraction``) in the CSV and Markdown
files; the HTML report shows them through :data:`COLUMNS`, which is also the
report's glossary, so a column's words, unit and meaning are written once: a
metric's column in its entry of the metric table (:attr:`Metric.report
<quadblf.results.table.Metric.report>`), the report's own columns (the run, the
controller, the claims' columns) here.
Formatting helpers render numbers with a few significant digits as text that
cannot break inside (``1.92×10⁻⁴``) and bounds as the user wrote them
(``π/10``, degrees otherwise).
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from .._names import ANGLE_AXES
from ..results.table import ReportColumn, report_columns, report_unit

__all__ = [
    "Column",
    "COLUMNS",
    "AXIS_SYMBOLS",
    "column",
    "format_number",
    "format_angle",
    "format_bound",
    "number_cell",
    "markdown_table",
    "html_table",
]

AXIS_SYMBOLS = {"x": "x", "y": "y", "z": "z", "phi": "φ", "theta": "θ", "psi": "ψ"}
"""How an axis is written in the report (the paper's Greek letters for the angles)."""


@dataclass(frozen=True)
class Column:
    """One table column as the report shows it.

    Attributes
    ----------
    label : str
        The header in words.
    unit : str
        Unit of the shown value (empty for text and counts without unit).
    description : str
        The glossary entry: what the number is and how it was measured.
    group : str
        Header spanning neighbouring columns of the same group (e.g. "RMSE over
        the whole run"), empty for none.
    scale : float
        Factor from the stored value to the shown one (fractions shown in %).
    """

    label: str
    unit: str
    description: str
    group: str = ""
    scale: float = 1.0


def _metric_column(c: ReportColumn) -> Column:
    """The words of a metric's column, from its entry in the metric table."""
    m, shown = c.metric, c.metric.report
    assert shown is not None
    return Column(
        AXIS_SYMBOLS[c.axis] if c.axis else m.label,
        report_unit(c),
        shown.description or m.description,
        group=shown.group,
        scale=shown.scale,
    )


COLUMNS: dict[str, Column] = {
    "run": Column("Run", "", "variant/controller; the folder of the run's saved series"),
    "controller": Column("Controller", "", "registry name of the controller"),
    "group": Column(
        "Family", "", "paper: the paper's three controllers; baselines: the comparison laws"
    ),
    "gains": Column("Gains", "", "the gain set of the run (a named preset)"),
    # every metric column of the report's tables, in the metric table's words
    **{c.name: _metric_column(c) for c in report_columns()},
    "max_pos_err_after_10s": Column(
        "Largest position error after 10 s",
        "m",
        "largest Euclidean position error ‖(e_x, e_y, e_z)‖ for t ≥ 10 s",
    ),
    "variant": Column("Variant", "", ""),
    "claim": Column("Claim", "", ""),
    "paper": Column("Paper says", "", ""),
    "measured": Column("Measured", "", ""),
    "verdict": Column("Verdict", "", ""),
    "reason": Column("Reason", "", ""),
}
"""The report's columns by their machine name (the CSV header)."""


def column(name: str) -> Column:
    """The :class:`Column` of ``name``; a column without an entry is shown by its name.

    Parameters
    ----------
    name : str
        Machine name of the column (a CSV header).

    Returns
    -------
    Column
    """
    return COLUMNS.get(name, Column(name.replace("_", " "), "", ""))


_MINUS = "\u2212"
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def format_number(value: Any, digits: int = 3) -> str:
    """Plain text of a table value with ``digits`` significant digits.

    Numbers with a decimal exponent from -3 to 4 are written in positional
    notation (``0.0203``, ``1234``), others as ``1.92×10⁻⁴`` with superscript
    digits, so no line break can fall inside the exponent; negative numbers
    use the minus sign (U+2212). Integers and booleans are written as they
    are, ``None`` as an em dash, non-finite floats as ``n/a``; a dict as
    ``key=value, ...`` and a list or tuple as ``a, b, ...`` (values formatted
    alike), a NumPy scalar as its number: a cell never shows a Python repr.

    Parameters
    ----------
    value : Any
        The cell's value.
    digits : int
        Significant digits of floats (at least 1).

    Returns
    -------
    str
    """
    if value is None:
        return "—"
    if hasattr(value, "dtype") and hasattr(value, "tolist"):
        value = value.tolist()  # a NumPy scalar or array as the Python number(s) it holds
    if isinstance(value, dict):  # as text, never a repr: "m=0.300, Ix=0.200"
        return ", ".join(f"{k}={format_number(v, digits)}" for k, v in value.items())
    if isinstance(value, list | tuple):
        return ", ".join(format_number(v, digits) for v in value)
    if isinstance(value, bool) or isinstance(value, int):
        return str(value).replace("-", _MINUS)
    if not isinstance(value, float):
        return str(value)
    if not math.isfinite(value):
        return "n/a"
    if value == 0.0:
        return "0"
    digits = max(1, int(digits))
    # round first: 9.996e-4 at 3 digits is 1.00e-3
    mantissa_text = f"{value:.{digits - 1}e}"
    mantissa, exp_text = mantissa_text.split("e")
    exponent = int(exp_text)
    if -3 <= exponent <= 4:
        decimals = max(digits - 1 - exponent, 0)
        text = f"{float(mantissa_text):.{decimals}f}"
    else:
        text = f"{mantissa}×10{str(exponent).translate(_SUPERSCRIPT)}"
    return text.replace("-", _MINUS, 1) if text.startswith("-") else text


def format_angle(rad: float) -> str:
    """An angle in rad as a simple multiple of π if it is one, with degrees.

    ``π/10`` becomes ``"π/10 (18°)"``, ``π`` ``"π (180°)"``; an angle that is
    no multiple ``p π / q`` with ``q ≤ 12`` is written in degrees alone.

    Parameters
    ----------
    rad : float
        Angle (rad).

    Returns
    -------
    str
    """
    deg = math.degrees(rad)
    deg_text = f"{deg:.4g}°".replace("-", _MINUS)
    frac = Fraction(rad / math.pi).limit_denominator(12)
    if frac != 0 and math.isclose(float(frac) * math.pi, rad, rel_tol=1e-9, abs_tol=0.0):
        p, q = frac.numerator, frac.denominator
        sign = _MINUS if p < 0 else ""
        num = "π" if abs(p) == 1 else f"{abs(p)}π"
        text = sign + (num if q == 1 else f"{num}/{q}")
        return f"{text} ({deg_text})"
    return deg_text


def format_bound(
    axis: str, bound: float | tuple[float, float] | list[float], *, text: bool = False
) -> str:
    """One constraint bound in words: ``|e_φ| < π/10 (18°)`` or ``−1 m < e_x < 2 m``.

    Parameters
    ----------
    axis : str
        Axis name (``phi``, ..., ``y``).
    bound : float or (float, float)
        Symmetric ``eps`` or ``(lower, upper)``; rad for angles, m for positions.
    text : bool
        False (default): HTML, escaped, the error's symbol as ``e`` with a
        subscript; True: plain text with ``e_φ`` (for CSV and Markdown).

    Returns
    -------
    str
    """
    name = AXIS_SYMBOLS.get(axis, axis)
    sym = f"e_{name}" if text else f"e<sub>{html.escape(name)}</sub>"
    esc = (lambda v: v) if text else html.escape
    lt = "<" if text else "&lt;"

    def one(v: float) -> str:
        if axis in ANGLE_AXES:
            return format_angle(float(v))
        return f"{float(v):.4g} m".replace("-", _MINUS)

    if isinstance(bound, list | tuple):
        lo, hi = bound
        return f"{esc(one(lo))} {lt} {sym} {lt} {esc(one(hi))}"
    return f"|{sym}| {lt} {esc(one(bound))}"


def number_cell(value: Any, fmt: str) -> str:
    """``format(value, fmt)`` for a number read back from a CSV table; "" for a missing,
    non-numeric or non-finite one (the study's section tables)."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        return ""
    return "" if not math.isfinite(f) else format(f, fmt)


def markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    """A Markdown table of text cells (``|`` escaped), one line per row."""
    esc = [h.replace("|", "\\|") for h in headers]
    md = "| " + " | ".join(esc) + " |\n" + "|" + "---|" * len(headers) + "\n"
    return md + "".join("| " + " | ".join(c.replace("|", "\\|") for c in r) + " |\n" for r in rows)


def html_table(headers: list[str], rows: list[list[str]]) -> str:
    """The report's HTML table of text cells (escaped), in its scrolling container."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows
    )
    return (
        f"<div class='tablewrap'><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody>"
        "</table></div>"
    )
