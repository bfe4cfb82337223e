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
