"""`quadblf bench` runs (with --smoke: tiny sizes, no RotorPy) and writes its report.

The benchmarks themselves are not tests; this only checks that the command works.
"""

from pathlib import Path

from quadblf.cli import main

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_bench_smoke_writes_report(tmp_path, capsys):
    # tests/ is not packaged: it always runs from a clone, next to benchmarks/
    assert (BENCHMARKS / "suite.py").is_file(), "benchmarks/suite.py is missing from the clone"
    out = tmp_path / "performance.md"
    assert main(["bench", "--smoke", "--benchmarks-dir", str(BENCHMARKS), "--out", str(out)]) == 0
    text = out.read_text()
    for needle in ("## Machine", "| cpu |", "| numba |", "drone-steps/s", "NUMBA_DISABLE_JIT"):
        assert needle in text
    printed = capsys.readouterr().out
    assert "batch N = 4" in printed and f"wrote {out}" in printed


def test_bench_without_benchmarks_folder_is_a_clear_error(tmp_path, capsys):
    assert main(["bench", "--benchmarks-dir", str(tmp_path)]) == 2
    assert "--benchmarks-dir" in capsys.readouterr().err


def _quick():
    import runpy
    import sys

    sys.path.insert(0, str(BENCHMARKS))  # quick.py imports suite.py beside it
    try:
        return runpy.run_path(str(BENCHMARKS / "quick.py"))
    finally:
        sys.path.remove(str(BENCHMARKS))


def test_quick_ratios_say_slower_here_above_one():
    # bench --quick prints here / reference for times and reference / here for rates:
    # a machine twice as slow reads 2.0 on both (computed by hand, not by quick.py)
    quick = _quick()
    machine = {"cpu": "X", "cores": 2, "simd": "avx2", "date": "d", "quadblf": "0"}
    ref = {
        "machine": machine,
        "load_before": [0.1],
        "load_after": [0.2],
        "figures": {
            "warm run": {"wall_s": 0.010},
            "cold": {"wall_s": 10.0, "cpu_s": 9.0},
            "batch": {"drone_steps_per_s": 4e6},
        },
    }
    here = {
        "machine": machine,
        "load_before": [3.0],
        "load_after": [3.0],
        "figures": {
            "warm run": {"wall_s": 0.020},
            "cold": {"wall_s": 15.0, "cpu_s": 12.0},
            "batch": {"drone_steps_per_s": 2e6},
            "new figure": {"wall_s": 1.0},
        },
    }
    rows = {line.split("  ")[0]: line for line in quick["render"](here, ref).splitlines()}
    assert rows["warm run"].split()[-1] == "2.00"
    assert rows["cold"].split()[-1] == "1.50"
    assert rows["batch"].split()[-1] == "2.00"
    assert rows["new figure"].split()[-1] == "-"  # no reference: no ratio
    assert "12.00" in rows["cold"] and "9.00" in rows["cold"]  # CPU seconds beside wall


def test_quick_reference_names_its_machine_and_load():
    import json

    ref = json.loads((BENCHMARKS / "quick_reference.json").read_text())
    for key in ("cpu", "cores", "simd", "date", "quadblf"):
        assert ref["machine"][key] not in ("", None)
    assert ref["load_before"] and ref["load_after"]
    names = set(ref["figures"])
    assert any(n.startswith("fresh process, first result, no cache") for n in names)
    assert any(n.startswith("warm quadblf simulate") for n in names)


def test_quick_refuses_an_out_file_in_a_missing_folder_before_measuring(tmp_path, capsys):
    out = tmp_path / "missing" / "quick.json"
    argv = ["bench", "--quick", "--benchmarks-dir", str(BENCHMARKS), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "existing folder" in err[0]
    assert not (tmp_path / "missing").exists()
