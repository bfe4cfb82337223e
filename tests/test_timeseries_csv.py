"""quadblf.results.io.write_csv, the default time series: every float64 reads back bit for
bit, the header and columns are those of ``SimResult.to_dataframe()``, integers and
booleans are written as pandas writes them, and writing it needs no pandas."""

from __future__ import annotations

import csv
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from quadblf.results import io as rio
from quadblf.results.io import write_csv


def _text(columns: dict[str, np.ndarray]) -> bytes:
    fh = io.BytesIO()
    write_csv(columns, fh)
    return fh.getvalue()


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal as float64 bit patterns (so -0.0 is not 0.0), any NaN equal to any NaN."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    nan = np.isnan(a)
    return bool(
        a.shape == b.shape
        and np.array_equal(nan, np.isnan(b))
        and np.array_equal(a[~nan].view(np.int64), b[~nan].view(np.int64))
    )


@settings(max_examples=200, deadline=None, derandomize=True)
@given(x=arrays(np.float64, st.integers(0, 60), elements=st.floats(width=64)))
def test_every_float64_reads_back_bit_for_bit(tmp_path_factory, x):
    text = _text({"t": x, "U1": x[::-1].copy()})
    # an independent reader: the csv module and Python's correctly rounded float()
    rows = list(csv.reader(io.StringIO(text.decode("utf-8"))))
    assert rows[0] == ["t", "U1"] and len(rows) == x.size + 1
    assert _same_bits(np.array([float(r[0]) for r in rows[1:]]), x)
    # and what load_result reads it with (Arrow's parser, every column float64)
    path = tmp_path_factory.mktemp("csv") / "timeseries.csv"
    path.write_bytes(text)
    table = rio._read_series(path)
    assert _same_bits(table.column("t").to_numpy(), x)
    assert _same_bits(table.column("U1").to_numpy(), x[::-1])


def test_hard_values_read_back():
    x = np.array(
        [0.0, -0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3]
        + [np.inf, -np.inf, np.nan, 123456789.0, 1e-7, 2.0**-1074, np.nextafter(1.0, 2.0)]
    )
    rows = _text({"a": x}).decode().splitlines()
    assert _same_bits(np.array([float(v) for v in rows[1:]]), x)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    n=st.integers(0, 30),
    k=st.integers(-(2**62), 2**62),
    flag=st.booleans(),
)
def test_integers_and_booleans_are_written_as_pandas_writes_them(n, k, flag):
    cols = {"k": np.full(n, k), "ok": np.full(n, flag), "u": np.arange(n, dtype=np.uint8)}
    expected = pd.DataFrame(cols).to_csv(index=False).encode("utf-8")
    assert _text(cols) == expected


def test_header_is_written_as_the_csv_module_writes_it():
    assert _text({"t": np.zeros(0), "x": np.zeros(0)}) == b"t,x\n"  # no rows: the header
    odd = {"a,b": np.ones(2), 'say "hi"': np.ones(2), "c": np.ones(2)}
    head = _text(odd).decode().splitlines()[0]
    assert head == '"a,b","say ""hi""",c'
    assert next(csv.reader([head])) == list(odd)


def test_other_columns_are_refused():
    with pytest.raises(TypeError, match="'s'"):
        _text({"s": np.array(["a", "b"])})
    with pytest.raises(TypeError, match="'m'"):
        _text({"m": np.zeros((2, 2))})


def test_every_column_is_read_as_float64(tmp_path):
    # not what Arrow would infer from the text: integers for whole numbers ("0"), nulls for
    # a column of NaN (and for the empty fields pandas wrote for NaN before)
    x = np.r_[np.zeros(3000), 0.5]
    path = tmp_path / "timeseries.csv"
    path.write_bytes(_text({"t": x, "zero": np.zeros(x.size), "nan": np.full(x.size, np.nan)}))
    table = rio._read_series(path)
    assert [str(f.type) for f in table.schema] == ["double"] * 3
    assert _same_bits(table.column("t").to_numpy(), x)
    assert np.isnan(table.column("nan").to_numpy(zero_copy_only=False)).all()
    path.write_text("t,x\n0,\n1,2\n")  # pandas' NaN
    assert _same_bits(
        rio._read_series(path).column("x").to_numpy(zero_copy_only=False), [np.nan, 2]
    )


@pytest.fixture(scope="module")
def run():
    from quadblf import SimSettings, simulate
    from quadblf.control import registry

    return simulate(registry.make("adaptive"), settings=SimSettings(duration=2.0))


def test_a_run_s_csv_has_the_dataframe_s_columns_and_its_values_exactly(run, tmp_path):
    from quadblf.results.result import load_result

    df = run.to_dataframe()
    assert df.shape[1] > 60
    run.save(tmp_path / "r")  # the default: csv
    path = tmp_path / "r" / "timeseries.csv"
    assert path.read_text().splitlines()[0] == ",".join(df.columns)
    back = pd.read_csv(path)  # pandas >= 3 parses floats exactly too
    assert list(back.columns) == list(df.columns)
    for c in df.columns:
        assert _same_bits(back[c].to_numpy(), df[c].to_numpy()), c
    loaded = load_result(tmp_path / "r")
    for name, v in run.columns().items():
        assert _same_bits(loaded.columns()[name], v), name


def test_writing_a_time_series_imports_no_pandas(tmp_path):
    code = """
import sys
import numpy as np
from pathlib import Path
from quadblf.results import io as rio
cols = {"t": np.linspace(0, 1, 5001), "x": np.zeros(5001), "k": np.zeros(5001, dtype=np.int64)}
with open(Path(sys.argv[1]) / "a.csv", "wb") as fh:
    rio.write_csv(cols, fh)
rio._parquet(cols)
rio._compact_parquet(cols)
assert "pandas" not in sys.modules, "pandas was imported"
"""
    src = str(Path(rio.__file__).parents[2])
    r = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": src, "PATH": ""},
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
