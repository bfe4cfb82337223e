"""Ctrl-C never lost, workers deaf to it, and ``plot`` and ``tune`` rewriting their
folders as a whole (issue 30, items 3 and 4).

The fault points are those of ``tests/test_commit.py`` (every ``fsync``,
``os.replace``, ``os.rename``, folder exchange, ``mkdtemp`` and ``rmtree`` of
``quadblf.files``). A Ctrl-C that a library swallows is made as a library does:
SIGINT raised in the main thread inside a ``try/except KeyboardInterrupt: pass``.
The real-signal campaign over whole commands is ``tools/interrupt_campaign.py``
(``docs/reliability.md``).
"""

from __future__ import annotations

import multiprocessing
import os
import random
import shutil
import signal
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import pytest

import quadblf.experiments
from quadblf import interrupts
from quadblf.cli import main
from tests.test_commit import Faults, _install, _light, _reproduce, _tree


def _swallowed_sigint() -> None:
    """What a finaliser or callback of a library does with a Ctrl-C: eats it."""
    try:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.5)  # the handler runs at the next bytecode; the sleep is cut short
    except KeyboardInterrupt:
        pass


# -- lost interrupts -------------------------------------------------------------------


@pytest.fixture()
def old_study(tmp_path, monkeypatch):
    _light(monkeypatch)
    out = tmp_path / "parent" / "study"
    assert _reproduce(out, 0.3) == 0
    return out, _tree(out)


def test_a_ctrl_c_swallowed_while_writing_is_not_committed(old_study, monkeypatch, capsys):
    out, old = old_study
    light = quadblf.experiments.build_outputs

    def swallowing(folder: Path, **kw: Any) -> dict[str, Any]:
        info = light(folder, **kw)
        _swallowed_sigint()  # after the new output is complete in its staging folder
        return info

    monkeypatch.setattr(quadblf.experiments, "build_outputs", swallowing)
    assert _reproduce(out, 0.4) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == "quadblf: interrupted"
    assert _tree(out) == old
    assert sorted(p.name for p in out.parent.iterdir()) == ["study"]


def test_a_ctrl_c_swallowed_after_the_commit_is_no_success(old_study, monkeypatch, capsys):
    import quadblf.cli

    out, old = old_study
    monkeypatch.setattr(quadblf.cli, "_print_study_summary", lambda info: _swallowed_sigint())
    assert _reproduce(out, 0.4) == 130  # the new output is in place: what the user sees
    assert capsys.readouterr().err.strip().splitlines()[-1] == "quadblf: interrupted"
    assert _tree(out) != old


def test_counted_counts_and_restores_and_is_idle_outside_the_main_thread() -> None:
    before = signal.getsignal(signal.SIGINT)
    with interrupts.counted():
        assert interrupts.received() == 0
        _swallowed_sigint()
        assert interrupts.received() == 1
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
    assert signal.getsignal(signal.SIGINT) is before and interrupts.received() == 0
    interrupts.check()  # nothing counted outside a block


def test_a_ctrl_c_raised_in_a_callback_is_not_printed_and_comes_again(capsys) -> None:
    # what tools/interrupt_campaign.py met (1 in 30 reproduce runs): SIGINT's handler ran
    # inside a WeakSet's weakref callback; Python printed "Exception ignored in ..." with
    # a traceback and dropped the KeyboardInterrupt
    import weakref

    class Thing:
        pass

    def callback(ref: Any) -> None:
        _on_sigint = signal.getsignal(signal.SIGINT)
        assert callable(_on_sigint)
        _on_sigint(signal.SIGINT, None)  # the handler, run where the signal landed

    with interrupts.counted():
        thing = Thing()
        ref = weakref.ref(thing, callback)
        tic = time.perf_counter()
        with pytest.raises(KeyboardInterrupt):
            del thing  # the callback runs, its KeyboardInterrupt is unraisable
            time.sleep(5)  # raised again here, in the main thread
        assert time.perf_counter() - tic < 2
        assert ref() is None and interrupts.received() >= 1
    assert "Exception ignored" not in capsys.readouterr().err


# -- workers started deaf to Ctrl-C ---------------------------------------------------


def _mask_and_handler() -> tuple[bool, bool]:
    blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    return blocked, signal.getsignal(signal.SIGINT) is signal.default_int_handler


def _pid() -> int:
    return os.getpid()


def _sleep_then(x: int) -> int:
    time.sleep(1.0)
    return x


def test_a_worker_started_in_the_block_never_sees_sigint_and_this_process_does() -> None:
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(1, mp_context=ctx) as pool:
        with pytest.raises(KeyboardInterrupt), interrupts.processes_starting():
            first = pool.submit(_mask_and_handler)  # the process starts here
            os.kill(os.getpid(), signal.SIGINT)  # held until the block ends, then raised
        # the worker has Python's default handler, as every process, but SIGINT blocked
        assert first.result(60) == (True, True)
        pid = pool.submit(_pid).result(60)
        job = pool.submit(_sleep_then, 7)
        os.kill(pid, signal.SIGINT)  # a Ctrl-C at the group reaches it too
        assert job.result(60) == 7  # not a BrokenProcessPool: it lives on
    # and a worker started outside the block dies of the same signal
    with ProcessPoolExecutor(1, mp_context=ctx) as pool:
        pid = pool.submit(_pid).result(60)
        job = pool.submit(_sleep_then, 7)
        time.sleep(0.2)
        os.kill(pid, signal.SIGINT)
        with pytest.raises((KeyboardInterrupt, BrokenProcessPool)):  # its job's, sent back
            job.result(60)


def _nap(seconds: float, value: int) -> int:
    time.sleep(seconds)
    return value


def test_spawned_map_keeps_the_order_and_a_ctrl_c_ends_its_deaf_workers_at_once(capfd) -> None:
    """What a sweep's host runs and the bounds section fly in: results in the calls'
    order; a Ctrl-C (to this process and, as a terminal sends it, to the workers) is
    raised here, and the workers, which ignore it, are ended at once without a word."""
    import threading

    assert interrupts.spawned_map(_nap, [(0.4, 1), (0.0, 2), (0.2, 3)], 2) == [1, 2, 3]

    def ctrl_c() -> None:
        for delay, me in ((0.5, False), (2.5, True)):  # while the workers import, then nap
            time.sleep(delay)
            for child in multiprocessing.active_children():
                os.kill(child.pid, signal.SIGINT)
            if me:
                os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=ctrl_c, daemon=True).start()
    tic = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        interrupts.spawned_map(_nap, [(60.0, k) for k in range(4)], 2)
    assert time.perf_counter() - tic < 20.0  # not after the naps
    assert multiprocessing.active_children() == []
    assert "Traceback" not in capfd.readouterr().err  # no worker printed one


# -- plot rewrites the folder as a whole -------------------------------------------------


def _plot(out: Path) -> int:
    return main(["plot", str(out)])


def _stale(out: Path) -> dict[str, bytes]:
    """Make every file plot rewrites differ from what it will write; the tree then."""
    for p in sorted(out.glob("tables/*.csv")) + [out / "report.html"]:
        p.write_text("stale\n")
    return _tree(out)


def test_ctrl_c_at_any_write_of_plot_leaves_the_folder_as_it_was_or_the_new(
    old_study, tmp_path, monkeypatch, capsys
):
    out, _ = old_study
    old = _stale(out)
    scratch = tmp_path / "count" / "study"
    shutil.copytree(out, scratch)
    _light(monkeypatch)
    faults = Faults()
    _install(monkeypatch, faults)
    assert _plot(scratch) == 0
    monkeypatch.undo()
    new, total = _tree(scratch), faults.n
    assert total > 10 and new != old
    assert sorted(new) == sorted(old)  # plot rewrote; it added and removed nothing
    seen = {"old": 0, "new": 0}
    rng = random.Random(30)
    for k in sorted(set(rng.sample(range(1, total + 1), min(total, 12)) + [total - 1, total])):
        _light(monkeypatch)
        faults = Faults(k)
        _install(monkeypatch, faults)
        rc = _plot(out)
        monkeypatch.undo()
        assert rc == 130, (k, faults.where)
        assert capsys.readouterr().err.strip().splitlines()[-1] == "quadblf: interrupted"
        assert sorted(p.name for p in out.parent.iterdir()) == ["study"]
        tree = _tree(out)
        assert tree in (old, new), f"a mix at point {k} ({faults.where})"
        seen["old" if tree == old else "new"] += 1
        if tree == new:
            shutil.rmtree(out)
            shutil.copytree(scratch, out)
            old = _stale(out)
    assert seen["old"] > 0, seen


def test_plot_names_the_folder_given_not_its_staging_copy(old_study, capsys) -> None:
    import json

    out, _ = old_study
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["runs"][0]["controller"] = "nope"  # edited, still valid JSON
    (out / "manifest.json").write_text(json.dumps(manifest))
    before = _tree(out)
    assert _plot(out) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"quadblf: error: {out.resolve() / 'manifest.json'}: runs[0].controller")
    assert "quadblf-new" not in err
    assert _tree(out) == before and sorted(p.name for p in out.parent.iterdir()) == ["study"]


def test_plot_keeps_files_it_does_not_draw_and_the_old_inodes_untouched(old_study, monkeypatch):
    out, _ = old_study
    _stale(out)
    (out / "notes.md").write_text("mine")
    report = out / "report.html"
    held = os.open(report, os.O_RDONLY)  # the old folder's file, as a reader holds it
    try:
        _light(monkeypatch)
        assert _plot(out) == 0
        assert os.pread(held, 100, 0) == b"stale\n"  # rewritten by rename, not in place
    finally:
        os.close(held)
    assert (out / "notes.md").read_text() == "mine"
    assert report.read_text() != "stale\n"


# -- tune's results, rewritten as a whole -----------------------------------------------


def test_an_interrupted_tune_leaves_its_previous_results_not_a_mix(tmp_path, monkeypatch):
    from quadblf.tune import parse_tune, run_tune
    from tests.test_tune import small

    spec = parse_tune(small())
    out = tmp_path / "tune"
    run_tune(spec, out, progress=False, processes=False)
    results = ["blf.toml", "history.parquet", "validation.csv", "validation.md"]
    for name in results:  # each differs from what the resumed tune writes
        (out / name).write_bytes(b"stale\n")
    old = _tree(out)
    count = tmp_path / "count"
    shutil.copytree(out, count)
    faults = Faults()
    _install(monkeypatch, faults)
    run_tune(spec, count, progress=False, processes=False, resume=True)
    monkeypatch.undo()
    shutil.rmtree(count)
    seen = {"old": 0, "new": 0}
    for k in sorted(random.Random(28).sample(range(1, faults.n + 1), min(faults.n, 8))):
        faults = Faults(k)
        _install(monkeypatch, faults)
        try:
            run_tune(spec, out, progress=False, processes=False, resume=True)
            state = "done"
        except KeyboardInterrupt:
            state = "interrupted"
        monkeypatch.undo()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["tune"], k
        tree = _tree(out)
        stale = [n for n in results if tree[n] == b"stale\n"]
        assert stale in ([], results), f"a mix at point {k} ({faults.where}): {stale}"
        if stale:
            assert tree == old and state == "interrupted"
            seen["old"] += 1
        else:
            seen["new"] += 1
            for name in results:
                (out / name).write_bytes(b"stale\n")
            old = _tree(out)
    assert seen["old"] > 0, seen


# -- a Ctrl-C before the command line has started ---------------------------------------


def test_a_ctrl_c_while_quadblf_is_imported_is_one_line(monkeypatch, capsys) -> None:
    import builtins

    import _quadblf_launcher  # the console script's entry point (pyproject.toml)

    real = builtins.__import__

    def importing(name: str, *args: Any, **kwargs: Any) -> Any:
        if name == "quadblf.cli":  # the Ctrl-C lands while quadblf imports NumPy, numba ...
            raise KeyboardInterrupt
        return real(name, *args, **kwargs)

    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(builtins, "__import__", importing)
    try:
        assert _quadblf_launcher.main() == 130
    finally:
        signal.signal(signal.SIGINT, before)
    assert capsys.readouterr().err == "quadblf: interrupted\n"


def test_the_console_script_is_the_launcher() -> None:
    import tomllib

    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert project["project"]["scripts"]["quadblf"] == "_quadblf_launcher:main"
