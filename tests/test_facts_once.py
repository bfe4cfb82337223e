"""A fact lives in one place (issue 25, item 5): statuses, tracking verdicts,
controller labels and colours, the built-in controller list, the preset's name.

The checks read the sources (``ast``) or render what a user sees (a legend, a
table) and compare with the registry and the enums, so a copy that drifts from
them fails here.
"""

from __future__ import annotations

import ast
from pathlib import Path

from quadblf.results.status import Status, Tracking

SRC = Path(__file__).resolve().parents[1] / "src" / "quadblf"
STATUS_FILE = SRC / "results" / "status.py"
WORDS = {s.value for s in Status} | {t.value for t in Tracking}


def _compared_literals(tree: ast.AST):
    """String constants that a comparison (``==``, ``!=``, ``in``) tests a value against."""
    for node in ast.walk(tree):
        if not isinstance(node, ast.Compare):
            continue
        for side in (node.left, *node.comparators):
            items = side.elts if isinstance(side, ast.Tuple | ast.List | ast.Set) else [side]
            for item in items:
                if isinstance(item, ast.Constant) and isinstance(item.value, str):
                    yield node.lineno, item.value


def test_no_status_or_verdict_is_compared_as_a_string_literal():
    """Statuses and tracking verdicts are compared through the enums, never retyped:
    every ``x == "completed"`` outside ``results/status.py`` is a copy of the fact."""
    found = []
    for f in sorted(SRC.rglob("*.py")):
        if f == STATUS_FILE:
            continue
        for line, word in _compared_literals(ast.parse(f.read_text(encoding="utf-8"))):
            if word in WORDS:
                found.append(f"{f.relative_to(SRC)}:{line}: {word!r}")
    assert not found, "\n".join(found)


def test_the_literal_finder_finds_a_retyped_status():
    """The check above can fail: it sees the forms the sources used."""
    code = 'a == "completed"\nb != "diverged"\nc in ("non_finite", "tilt_limit")\n'
    words = [w for _, w in _compared_literals(ast.parse(code))]
    assert words == ["completed", "diverged", "non_finite", "tilt_limit"]


def test_statuses_written_by_sweeps_are_members():
    """The status a sweep records for a start it refuses is the enum's (it used to be
    a literal that only sweeps and certify knew)."""
    from quadblf.sweep.batch_runs import _refused

    assert Status(_refused("x")["status"]) is Status.REFUSED_START
    assert Status.REFUSED_START.value == "refused_start"  # the stored text is unchanged
