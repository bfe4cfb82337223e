"""quadblf.results.io.csv_bytes: the fast CSV writer is pandas' ``to_csv(float_format="%.9g")``,
byte for byte (pandas is the independent reference here)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from quadblf.results.io import csv_bytes


def _pandas(df: pd.DataFrame) -> bytes:
    return df.to_csv(index=False, float_format="%.9g").encode("utf-8")


floats = st.floats(allow_nan=False, width=64)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    x=arrays(np.float64, st.integers(0, 40), elements=floats),
    n=st.integers(-(2**62), 2**62),
    flag=st.booleans(),
)
def test_random_frames_are_written_as_pandas_writes_them(x, n, flag):
    df = pd.DataFrame({"t": x, "U1": x[::-1].copy(), "k": np.full(x.size, n), "ok": flag})
    assert csv_bytes(df) == _pandas(df)


def test_a_run_s_time_series_is_written_as_pandas_writes_it():
    from quadblf import SimSettings, simulate
    from quadblf.control import registry

    df = simulate(registry.make("adaptive"), settings=SimSettings(duration=2.0)).to_dataframe()
    assert df.shape[1] > 60
    assert csv_bytes(df) == _pandas(df)


def test_frames_outside_the_fast_path_still_match():
    df = pd.DataFrame({"a": [1.0, np.nan, 3.0], "b": ["x", "y,z", "w"]})
    assert csv_bytes(df) == _pandas(df)  # NaN (empty field) and quoted text
    odd = pd.DataFrame({"a,b": [1.0, 2.0]})
    assert csv_bytes(odd) == _pandas(odd)  # a header that needs quoting
    empty = pd.DataFrame({"t": np.zeros(0), "x": np.zeros(0)})
    assert csv_bytes(empty) == _pandas(empty)
