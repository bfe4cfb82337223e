"""The CLI's time estimates come from what was measured here: the compile notice from
the last recorded compile (quadblf._compile.progress), a sweep's and a tune's ETA from
the runs and generations flown so far."""

from __future__ import annotations

import io
import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from quadblf._compile import progress
from quadblf.control import BLF, PID, Backstepping


def _record(path: Path, kernel: str = "_run_loop", n: int = 1, wall: float = 42.0, workers=1):
    entry = {"wall_s": wall, "cpu_s": wall, "workers": workers, "names": ["blf"] * n}
    path.write_text(json.dumps({"version": 1, "compiles": {kernel: {str(n): entry}}}))


_CACHED: set[str] = set()  # the stand-in numba cache of the tests below


@pytest.fixture
def record(tmp_path, monkeypatch):
    """The record in ``tmp_path``; a controller is uncached until :func:`_notice` compiles it."""
    path = tmp_path / progress.RECORD_NAME
    monkeypatch.setattr(progress, "record_file", lambda: path)
    monkeypatch.setattr(
        progress,
        "uncached",
        lambda classes, kernel="_run_loop", reference=None: [
            c.name for c in classes if (kernel, c.name) not in _CACHED
        ],
    )
    _CACHED.clear()
    return path


def _notice(classes, seconds: float = 0.0, **kwargs) -> str:
    """What the compile of ``classes`` prints (taking ``seconds``); cached after it, then
    forgotten again."""
    out = io.StringIO()
    with progress.compiling(classes, stream=out, **kwargs):
        time.sleep(seconds)
        _CACHED.update((kwargs.get("kernel", "_run_loop"), c.name) for c in classes)
    _CACHED.clear()
    return out.getvalue()


def test_the_estimate_is_the_recorded_time(record):
    _record(record, wall=42.0)
    text = _notice([BLF])
    assert "compiling the simulator of blf" in text
    assert "about 42 s: the last compile here took 42.0 s" in text
    _record(record, wall=7.4)
    assert "about 7 s: the last compile here took 7.4 s" in _notice([BLF])


def test_each_compile_is_recorded_and_estimates_the_next(record):
    assert not record.exists()
    text = _notice([BLF], seconds=0.3)
    assert "no estimate yet: the first compile of its kind here" in text
    took = float(re.search(r"compiled in ([0-9.]+) s", text).group(1))
    entry = json.loads(record.read_text())["compiles"]["_run_loop"]["1"]
    assert 0.3 <= entry["wall_s"] < 30 and entry["names"] == ["blf"]
    assert entry["wall_s"] == pytest.approx(took, abs=0.06)
    assert "cpu_s" in entry and "load" in entry
    assert f"the last compile here took {entry['wall_s']:.1f} s" in _notice([BLF])


def test_kernels_and_controller_counts_are_recorded_apart(record):
    _record(record, kernel="_batch_kernel", n=2, wall=30.0)
    assert "no estimate yet" in _notice([BLF])  # no _run_loop compile recorded
    text = _notice([BLF, PID], what="batch simulator", kernel="_batch_kernel")
    assert "about 30 s: the last compile here took 30.0 s" in text
    compiles = json.loads(record.read_text())["compiles"]
    assert set(compiles) == {"_batch_kernel", "_run_loop"}  # the _run_loop one, just now
    assert compiles["_batch_kernel"]["2"]["wall_s"] < 30.0  # replaced by this one


def test_another_count_is_scaled_by_controllers_per_worker(record):
    _record(record, n=1, wall=10.0)
    assert "about 30 s: the last compile here, of 1 controller, took 10.0 s" in _notice(
        [BLF, PID, Backstepping]
    )
    _record(record, n=2, wall=12.0, workers=2)  # 1 controller per worker
    assert progress.estimate_text("_run_loop", 4, 2, record).startswith("about 24 s")
    assert progress.estimate_text("_run_loop", 2, 1, record).startswith("about 24 s")
    assert progress.estimate_text("_run_loop", 2, 2, record).startswith("about 12 s: the last")
    assert progress.last_compile("_run_loop", 7, record)["controllers"] == 2


@pytest.mark.parametrize(
    "text",
    [
        "",
        "{not json",
        "\udcff",
        "[]",
        '{"compiles": 3}',
        '{"compiles": {"_run_loop": {"1": {"wall_s": -1}}}}',
        '{"compiles": {"_run_loop": {"1": {"wall_s": NaN}}}}',
        '{"compiles": {"_run_loop": {"x": {"wall_s": 3}}}}',
        '{"compiles": {"_run_loop": {"1": "fast"}}}',
    ],
)
def test_a_damaged_record_is_ignored_and_replaced(record, text):
    record.write_text(text, errors="surrogateescape")
    assert "no estimate yet" in _notice([BLF])  # no exception, no number made up
    entry = json.loads(record.read_text())["compiles"]["_run_loop"]["1"]
    assert entry["wall_s"] >= 0 and entry["names"] == ["blf"]


def test_an_unreadable_record_is_ignored(record):
    record.mkdir()  # reading a folder fails
    assert "no estimate yet" in _notice([BLF])


def test_a_failed_or_interrupted_compile_is_not_recorded(record):
    _record(record, wall=42.0)
    with pytest.raises(KeyboardInterrupt), progress.compiling([BLF], stream=io.StringIO()):
        raise KeyboardInterrupt
    assert json.loads(record.read_text())["compiles"]["_run_loop"]["1"]["wall_s"] == 42.0


def test_a_block_that_left_the_kernels_uncached_is_not_recorded(record):
    # no cache to write to, or a stand-in for the simulator (tests): no compile measured
    with progress.compiling([BLF], stream=io.StringIO()):
        pass
    assert not record.exists()


def test_no_writable_cache_folder_means_no_record_and_no_error(monkeypatch, record):
    monkeypatch.setattr(progress, "record_file", lambda: None)
    assert "no estimate yet" in _notice([BLF])

    def full(path, data):
        raise OSError(28, "No space left on device")

    import quadblf.files

    monkeypatch.setattr(progress, "record_file", lambda: record)
    monkeypatch.setattr(quadblf.files, "write_json", full)
    _notice([BLF])  # the command goes on
    assert not record.exists()


def test_nothing_is_said_or_recorded_when_cached(tmp_path, monkeypatch):
    path = tmp_path / progress.RECORD_NAME
    monkeypatch.setattr(progress, "record_file", lambda: path)
    monkeypatch.setattr(progress, "uncached", lambda *a, **k: [])
    assert _notice([BLF]) == "" and not path.exists()


def test_the_record_lies_beside_numba_s_cache_of_the_simulators(tmp_path, monkeypatch):
    import numba

    from quadblf._compile import jit

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    assert progress.record_file() is None  # no such folder yet: nothing to record in
    sim = Path(jit.__file__).absolute().parent.parent / "sim"
    folder = next(d for d in jit.kernel_cache_dirs(sim) if tmp_path in d.parents)
    folder.mkdir(parents=True)
    assert progress.record_file() == folder / progress.RECORD_NAME


def test_no_constant_estimate_is_left():
    source = Path(progress.__file__).read_text()
    assert "COMPILE_SECONDS" not in source and "on 2 cores" not in source


def test_a_machine_without_a_load_average_still_records(record, monkeypatch):
    def no_load():
        raise OSError("no load average here")

    monkeypatch.setattr(progress.os, "getloadavg", no_load)
    _notice([BLF], seconds=0.05)
    entry = json.loads(record.read_text())["compiles"]["_run_loop"]["1"]
    assert entry["load"] is None and entry["wall_s"] >= 0.05


# -- a sweep's and a tune's ETA ------------------------------------------------------


def test_a_sweep_s_rate_and_eta_count_only_the_runs_flown_now():
    from quadblf.sweep.run import _progress_line

    t0 = time.perf_counter() - 10.0
    line = _progress_line(60, 100, t0, resumed=50)  # 10 flown in 10 s, 40 to go
    rate = float(re.search(r"([0-9.]+) runs/s", line).group(1))
    eta = float(re.search(r"eta +([0-9.]+) s", line).group(1))
    assert rate == pytest.approx(1.0, rel=0.05) and eta == pytest.approx(40.0, rel=0.05)
    assert "60/100 runs" in line


def test_a_tune_s_eta_follows_the_generations_measured():
    from types import SimpleNamespace

    from quadblf.tune import parse_tune
    from quadblf.tune.run import _Generations

    from .test_tune import small

    spec = parse_tune(small())  # 3 generations of 5
    search = spec.searches[0]

    class Slow:  # an evaluator taking 0.25 s a generation
        def evaluate(self, search, gains):
            time.sleep(0.25)
            k = len(gains)
            z = np.zeros(k)
            return SimpleNamespace(
                n_infeasible=z, score=z + 1, value=z + 1, tracking=z, effort=z, saturation=z
            )

    lines: list[str] = []
    gens = _Generations(spec, search, Slow(), None, None, lines.append, None)
    x = np.full((spec.population, search.dim), 0.5)
    gens(x)
    gens(x)
    assert len(lines) == 2 and "generation 1/3" in lines[0]
    for line, left in zip(lines, (2, 1), strict=True):
        per = float(re.search(r"([0-9.e+-]+) s a generation", line).group(1))
        eta = float(re.search(r"at most ([0-9]+) s to go", line).group(1))
        assert per >= 0.25
        assert eta == pytest.approx(left * per, abs=0.05 * left + 0.5)
