"""The study's runs simulated in threads: the same study as simulated one after another.

``run_study(workers=2)`` runs two simulations at once (the compiled time loop
releases the GIL). Each run is independent, so every saved file must be the
same byte for byte as with ``workers=1`` (the tolerance is zero: a difference
means two threads shared state), and the progress lines come in the order of
the runs.
"""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from quadblf import Backstepping, SimSettings, simulate
from quadblf.experiments import run_study, study_runs
from quadblf.references import Circle


def test_runs_in_threads_save_the_same_study_as_runs_one_after_another(tmp_path):
    runs = study_runs(("paper", "mambo"), duration=1.0)
    lines: dict[int, list[str]] = {1: [], 2: []}
    manifests = {
        w: run_study(runs, tmp_path / str(w), progress=lines[w].append, workers=w) for w in (1, 2)
    }
    assert [line.split()[:3] for line in lines[1]] == [line.split()[:3] for line in lines[2]]
    assert [line.split()[1] for line in lines[2][:-1]] == [r.key for r in runs]
    assert lines[2][-1] == f"saving {len(runs)} runs (compact time series)"
    files = sorted(
        p.relative_to(tmp_path / "1") for p in (tmp_path / "1").rglob("*") if p.is_file()
    )
    assert len(files) == 2 * len(runs) + 1
    for f in files:
        if f.name != "manifest.json":
            assert (tmp_path / "1" / f).read_bytes() == (tmp_path / "2" / f).read_bytes(), f

    def timeless(entry):
        return {k: v for k, v in entry.items() if k != "wall_time_s"}

    assert [timeless(e) for e in manifests[1]["runs"]] == [
        timeless(e) for e in manifests[2]["runs"]
    ]
    saved = json.loads((tmp_path / "2" / "manifest.json").read_text())
    assert [e["key"] for e in saved["runs"]] == [r.key for r in runs]


def test_simulations_in_threads_at_once_equal_those_run_alone():
    # the same run in four threads at once, and alone: the time loop shares nothing. Long
    # enough (about 0.2 s each here) for the four loops to run at the same time
    settings = SimSettings(duration=40.0, dt=1e-4, record_every=20)
    ref = Circle(radius=1.0, omega=1.5)
    alone = simulate(Backstepping(), ref, settings=settings)
    out: list = [None] * 4
    start = threading.Barrier(4)

    def one(i):
        start.wait()
        out[i] = simulate(Backstepping(), ref, settings=settings)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert max(r.wall_time for r in out) > 0.05  # (they overlap: each loop runs that long)
    for r in out:
        np.testing.assert_array_equal(r.x, alone.x)
        np.testing.assert_array_equal(r.u, alone.u)


def test_workers_must_be_a_positive_integer(tmp_path):
    runs = study_runs(("paper",), duration=0.1)[:1]
    with pytest.raises(ValueError, match="workers"):
        run_study(runs, tmp_path, workers=0)
    assert not any(tmp_path.iterdir())
