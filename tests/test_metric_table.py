"""The metric table: one entry per metric, and everything else derived from it.

The recipe of ``docs/design.md`` ("Add a metric") is followed once, on a copy of
the package: a throwaway metric ``u4_peak`` (the largest |U4| commanded) is added
as one table entry plus its two computations, and must then appear in the batch
result (attribute, column, ``metrics()``), in the sweep columns, in ``summary()``
and in the report's tables (the runs table and the baselines' table, their CSV,
their HTML with the entry's words and unit, the glossary), with the online value
equal to one computed here from the recorded series.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import quadblf
from quadblf._names import AXES, TABLE_AXES
from quadblf.results import table as T

DESIGN = Path(__file__).resolve().parents[1] / "docs" / "design.md"


def test_slots_tile_the_metric_vector_without_gaps_or_overlaps():
    covered = np.zeros(T.NM, dtype=int)
    for m in T.METRICS:
        if m.slot is not None:
            covered[m.slot : m.slot + m.width] += 1
        else:
            assert m.kind == "derived"
    assert np.all(covered == 1)
    # the offsets the kernels use are the table's
    assert T.M_RMSE == T.slot("rmse") and T.M_VCOUNT == T.slot("violations")
    assert T.M_MEASURED <= min(
        m.slot for m in T.METRICS if m.slot is not None and m.name not in T.ALWAYS
    )


def test_columns_follow_one_naming_scheme():
    cols = T.column_names()
    assert len(cols) == len(set(cols))
    for m in T.METRICS:
        if m.axes:
            assert {f"{m.name}_{a}" for a in AXES} <= set(cols) or m.name == "event_axis"
    sweep = T.sweep_columns()
    # a sweep's metric columns are batch columns, plus the totals over the axes
    assert set(sweep) - set(cols) == {m.name for m in T.METRICS if m.total}
    assert "max_abs_error_x" in sweep and "violations_phi" in sweep and "violations" in sweep


def test_summary_row_places_and_defaults():
    s = {
        "status": "completed",
        "t_end": 3.0,
        "event": {},
        "rmse": dict.fromkeys(AXES, 0.5),
        "convergence_time": None,
        "constraint_violations": {a: {"count": k, "time_outside": 0.1 * k} for k, a in
                                  enumerate(AXES)},
    }  # fmt: skip
    row = T.summary_row(s)
    assert list(row) == list(T.sweep_columns())
    assert row["rmse_z"] == 0.5 and math.isnan(row["u1_peak"])  # absent: missing (NaN)
    assert math.isnan(row["convergence_time"])  # None: NaN
    assert row["violations_phi"] == 0 and row["violations_y"] == 5
    assert row["violations"] == sum(range(6))  # the total over the axes
    assert row["time_outside_theta"] == pytest.approx(0.1)
    assert row["projection_clips"] == 0 and row["event_quantity"] == ""
    refused = T.missing_row(status="refused_start", t_end=0.0)
    assert refused["violations"] == 0 and refused["violations_x"] == 0
    assert math.isnan(refused["rmse_x"]) and refused["status"] == "refused_start"
    assert list(refused) == list(T.sweep_columns(TABLE_AXES))


# --- the recipe of docs/design.md, followed on a copy of the package ----------------

ENTRY = """    Metric(
        "u4_peak",
        "Peak |U4|",
        "N m",
        "largest |U4| commanded (a throwaway metric of tests/test_metric_table.py)",
        place=("u4_peak",),
        report=InReport((("runs", 99), ("measured", 99))),
    ),
)
"""
EDITS = {
    # 1. one entry in the table (appended), and its slot constant beside the others
    "results/table.py": [
        ('        kind="optional",\n        sweep=False,\n    ),\n)\n', None),
        ('M_V2_0 = slot("V2_0")\n', 'M_V2_0 = slot("V2_0")\nM_U4_PEAK = slot("u4_peak")\n'),
    ],
    # 2. its online computation (every step)
    "results/online.py": [
        (
            "    met[T.M_U1_FINAL] = u1\n",
            "    met[T.M_U1_FINAL] = u1\n"
            "    if abs(u_cmd[3]) > met[T.M_U4_PEAK]:\n"
            "        met[T.M_U4_PEAK] = abs(u_cmd[3])\n",
        )
    ],
    # 3. its computation from a series
    "results/metrics.py": [
        (
            '        "convergence_time": ct,\n',
            '        "convergence_time": ct,\n'
            '        "u4_peak": float(np.max(np.abs(result.u[:, 3]))),\n',
        )
    ],
}

PROBE = r"""
import json, numpy as np
from quadblf import MAMBO, Backstepping, PaperTrajectory, SimSettings, simulate
from quadblf.sim.batch import Run, simulate_batch
from quadblf.results.table import sweep_columns
from quadblf.sweep.batch_runs import METRIC_COLUMNS
settings = SimSettings(duration=0.3)
x0 = [np.zeros(12), np.zeros(12)]
x0[0][4], x0[1][4] = 0.1, 0.2  # a yaw error, so that U4 acts
runs = [Run(Backstepping(), PaperTrajectory(), x0=x0[0]),
        Run(Backstepping(), PaperTrajectory(), vehicle=MAMBO.with_errors(m=0.2), x0=x0[1])]
out = simulate_batch(runs, settings=settings, record="all", threads=1)
single = simulate(Backstepping(), PaperTrajectory(), settings=settings, x0=x0[0])
# the report's tables of a study of these two runs (built as quadblf reproduce builds them)
from quadblf.experiments.paper import baselines_table, summarize_runs
from quadblf.experiments.report import _csv, _glossary, _html_table
results = {"paper/one": out.result(0), "paper/two": out.result(1)}
manifest = {"runs": [{"key": k, "variant": "paper", "controller": "backstepping", "main": False,
                      "group": "baselines", "note": "a run", "settings": r.settings}
                     for k, r in results.items()]}
runs, measured = summarize_runs(manifest, results), baselines_table(manifest, results, "paper")
html = _html_table(list(runs[0]), [list(r.values()) for r in runs])
html += _html_table(list(measured[0]), [list(r.values()) for r in measured])
print(json.dumps({
    "report": {
        "runs": [r["u4_peak"] for r in runs],
        "measured": [r["u4_peak"] for r in measured],
        "last": [list(runs[0])[-1], list(measured[0])[-1]],
        "csv": _csv(runs).splitlines()[0].split(",")[-1],
        "header": html.count('title="largest |U4| commanded (a throwaway metric of tests/'
                             'test_metric_table.py)">Peak |U4|<span class="unit">(N m)</span></th>'),
        "glossary": "<code>u4_peak</code>" in _glossary(list(runs[0])),
    },
    "attr": out.u4_peak.tolist(),
    "column": out.to_dataframe()["u4_peak"].tolist(),
    "metrics": [out.metrics(i)["u4_peak"] for i in range(2)],
    "series": [float(np.max(np.abs(out.result(i).u[:, 3]))) for i in range(2)],
    "summary": single.metrics()["u4_peak"],
    "sweep": "u4_peak" in sweep_columns() and "u4_peak" in METRIC_COLUMNS,
}))
"""


def _apply(pkg: Path) -> None:
    for rel, edits in EDITS.items():
        f = pkg / rel
        text = f.read_text()
        for old, new in edits:
            assert text.count(old) == 1, f"the recipe's anchor moved in {rel}: {old!r}"
            text = text.replace(old, old[: -len(")\n")] + ENTRY if new is None else new)
        f.write_text(text)


def test_the_design_docs_recipe_names_the_files_it_edits():
    text = DESIGN.read_text()
    recipe = text[text.index("* **A metric**") :].split("\n* **")[0]
    for rel in EDITS:
        assert f"src/quadblf/{rel}" in recipe, rel


@pytest.mark.slow
def test_a_metric_added_by_the_recipe_reaches_every_table(tmp_path):
    pkg = tmp_path / "quadblf"
    shutil.copytree(
        Path(quadblf.__file__).parent, pkg, ignore=shutil.ignore_patterns("__pycache__")
    )
    _apply(pkg)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["NUMBA_DISABLE_JIT"] = "1"  # the copy runs as Python: same code, nothing to compile
    proc = subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(tmp_path)!r})\n" + PROBE],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.splitlines()[-1])
    assert got["sweep"]
    assert got["attr"] == got["column"] == got["metrics"]
    assert got["attr"][0] > 0.0 and got["attr"][0] != got["attr"][1]  # the runs differ
    # the online value is the series' value (independent: numpy over the record)
    np.testing.assert_allclose(got["attr"], got["series"], rtol=0, atol=0)
    assert got["summary"] == got["series"][0]
    # the report's tables show it: a column (last, at position 99) of the runs table and of
    # the baselines' table, in the CSV, in the HTML with its entry's words and unit (one
    # header per table), in the glossary; its values the series' (the report recomputes
    # every number from the saved series)
    rep = got["report"]
    assert rep["runs"] == rep["measured"] == got["series"]
    assert rep["last"] == ["u4_peak", "u4_peak"] and rep["csv"] == "u4_peak"
    assert rep["header"] == 2 and rep["glossary"]
