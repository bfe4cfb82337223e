"""``quadblf reproduce`` commits its output as a whole (issue 16): fault injection.

Each test runs the real ``quadblf reproduce`` (the paper variant, short runs;
the figures stage replaced by a light writer through the same ``quadblf.files``
helpers, so that a run takes about a second) over the output of an earlier
one, and interrupts it at the k-th *fault point* of ``quadblf.files``: every
``fsync``, ``os.replace`` (a file put in place), ``os.rename``, the atomic
exchange of two folders, ``mkdtemp`` and ``rmtree``. Two kinds of interruption:

* Ctrl-C (``KeyboardInterrupt`` raised there): the command exits 130 and the
  output folder must be the previous output, byte for byte, or the complete new
  one, with nothing left beside it;
* a kill (``SIGKILL`` leaves the disk as it is at that moment): the folder tree
  is copied just before the k-th point, and what the next run finds there after
  its recovery step must again be the old output or the new one.

"The new one" means: the same files as the old, none of them equal to its old
bytes (the new study is of another duration, so every file differs), and
``load_study`` accepts it (its manifest's digests chain to every run's files).
A mix of old and new files fails both.

The points are counted by an uninterrupted run; CI tries a seeded sample of
them (every commit point always), ``QUADBLF_FUZZ_SCALE=100`` tries all.
"""

from __future__ import annotations

import os
import random
import shutil
from pathlib import Path
from typing import Any

import pytest

import quadblf.experiments
import quadblf.files as qio
from quadblf.cli import main
from quadblf.errors import OutputFolderError
from quadblf.experiments import load_study

SCALE = int(os.environ.get("QUADBLF_FUZZ_SCALE", "1"))
FAULT_FUNCTIONS = {
    "os": ("fsync", "replace", "rename"),
    "shutil": ("rmtree",),
    "tempfile": ("mkdtemp",),
}


class Killed(BaseException):
    """The process was killed here (the test copied the disk just before)."""


class Faults:
    """Counts the fault points passed; at the k-th, interrupts (or snapshots and kills)."""

    def __init__(self, k: int | None = None, *, kill_copy: tuple[Path, Path] | None = None):
        self.k, self.n, self.kill_copy, self.where = k, 0, kill_copy, ""

    def point(self, name: str) -> None:
        self.n += 1
        if self.n != self.k:
            return
        self.where = name
        if self.kill_copy is None:
            raise KeyboardInterrupt
        src, dst = self.kill_copy
        shutil.copytree(src, dst, symlinks=True)
        raise Killed


class _Proxy:
    def __init__(self, module: Any, names: tuple[str, ...], faults: Faults):
        self._module, self._names, self._faults = module, names, faults

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._module, name)
        if name not in self._names:
            return attr

        def faulty(*args: Any, **kwargs: Any) -> Any:
            self._faults.point(f"{self._module.__name__}.{name}")
            return attr(*args, **kwargs)

        return faulty


def _install(monkeypatch: pytest.MonkeyPatch, faults: Faults) -> None:
    import shutil as shutil_mod
    import tempfile as tempfile_mod

    for mod, names in (("os", FAULT_FUNCTIONS["os"]), ("shutil", FAULT_FUNCTIONS["shutil"])):
        real = {"os": os, "shutil": shutil_mod}[mod]
        monkeypatch.setattr(qio, mod, _Proxy(real, names, faults))
    monkeypatch.setattr(qio, "tempfile", _Proxy(tempfile_mod, FAULT_FUNCTIONS["tempfile"], faults))
    real_exchange = qio._exchange

    def exchange(a: Path, b: Path) -> bool:
        faults.point("exchange")
        return real_exchange(a, b)

    monkeypatch.setattr(qio, "_exchange", exchange)


def _light_build(out: Path, *, progress: Any = None, **_: Any) -> dict[str, Any]:
    """What ``build_outputs`` does, without Matplotlib: reads the study, writes files."""
    manifest, results = load_study(out)
    for i, e in enumerate(manifest["runs"]):
        r = results[e["key"]]
        qio.write_text_atomic(out / "tables" / f"run{i}.csv", f"{e['key']},{r.t[-1]!r}\n")
    duration = manifest["runs"][0]["settings"]["simulation"]["duration"]
    qio.write_text_atomic(out / "report.html", f"<html>{duration!r} {manifest['created']}")
    return {"runs": [], "claims": []}


def _light(monkeypatch: pytest.MonkeyPatch, *, exchange: bool = True) -> None:
    import quadblf.cli

    monkeypatch.setattr(quadblf.experiments, "build_outputs", _light_build)
    monkeypatch.setattr(quadblf.cli, "_print_study_summary", lambda info: None)
    if not exchange:  # the path of systems without renameat2(RENAME_EXCHANGE)
        monkeypatch.setattr(qio, "_exchange", lambda a, b: False)


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _reproduce(out: Path, duration: float) -> int:
    return main(["reproduce", "--variant", "paper", "--duration", str(duration), "--out", str(out)])


@pytest.fixture()
def old_output(tmp_path, monkeypatch):
    _light(monkeypatch)
    out = tmp_path / "parent" / "study"
    assert _reproduce(out, 0.3) == 0
    return out, _tree(out)


def _is_new(out: Path, old: dict[str, bytes]) -> bool:
    tree = _tree(out)
    if sorted(tree) != sorted(old) or any(tree[k] == old[k] for k in tree):
        return False
    manifest, results = load_study(out)  # raises for runs that are not the manifest's
    return all(r.t[-1] == pytest.approx(0.4) for r in results.values())


def _check_old_or_new(out: Path, old: dict[str, bytes]) -> str:
    leftovers = [p.name for p in out.parent.iterdir() if p.name != out.name]
    assert leftovers == [], leftovers
    if _tree(out) == old:
        return "old"
    assert _is_new(out, old), "a mix of old and new files"
    return "new"


def _count_points(out: Path, monkeypatch: pytest.MonkeyPatch) -> int:
    faults = Faults()
    _install(monkeypatch, faults)
    assert _reproduce(out, 0.4) == 0
    monkeypatch.undo()
    return faults.n


def _sample(total: int, seed: int) -> list[int]:
    last = list(range(max(1, total - 5), total + 1))  # the commit: exchange, renames, rmtree
    rest = [k for k in range(1, total + 1) if k not in last]
    n = min(len(rest), 10 * SCALE)
    return sorted(random.Random(seed).sample(rest, n)) + last


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_ctrl_c_at_any_write_leaves_the_old_output_or_the_new(
    old_output, tmp_path, monkeypatch, capsys, exchange
):
    out, old = old_output
    scratch = tmp_path / "count" / "study"
    shutil.copytree(out, scratch)
    _light(monkeypatch, exchange=exchange)
    total = _count_points(scratch, monkeypatch)
    assert total > 40  # every run's two files, the manifest, the tables, the commit
    seen = {"old": 0, "new": 0}
    for k in _sample(total, seed=16 + exchange):
        _light(monkeypatch, exchange=exchange)
        faults = Faults(k)
        _install(monkeypatch, faults)
        rc = _reproduce(out, 0.4)
        monkeypatch.undo()
        assert rc == 130, (k, faults.where)
        assert capsys.readouterr().err.strip().splitlines()[-1] == "quadblf: interrupted"
        state = _check_old_or_new(out, old)
        seen[state] += 1
        if state == "new":  # the next interruption is tried over the old output again
            _restore(out, old)
    # the early points leave the old output; only an interrupt after the commit, the new
    assert seen["old"] > 0


def _restore(out: Path, tree: dict[str, bytes]) -> None:
    if out.exists():
        shutil.rmtree(out)
    for name, data in tree.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_bytes(data)


def _one_saver(monkeypatch: pytest.MonkeyPatch) -> None:
    """Save the study's runs in one thread. A kill stops every thread at once, but the
    test's stand-in for it copies the disk (``Faults.kill_copy``) while the other saving
    threads go on writing (pyarrow writes without the GIL): the copy then meets files
    renamed under it and fails with an OSError of its own, which is not what a kill
    does. The commit protocol under test is the same with one saving thread."""
    import quadblf.experiments.paper

    monkeypatch.setattr(quadblf.experiments.paper, "_cores", lambda: 1)


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_a_kill_at_any_write_leaves_the_old_output_or_the_new_after_recovery(
    old_output, tmp_path, monkeypatch, exchange
):
    out, old = old_output
    scratch = tmp_path / "count" / "study"
    shutil.copytree(out, scratch)
    _light(monkeypatch, exchange=exchange)
    _one_saver(monkeypatch)
    total = _count_points(scratch, monkeypatch)
    seen = {"old": 0, "new": 0}
    for k in _sample(total, seed=61 + exchange):
        disk = tmp_path / f"killed{k}"
        _light(monkeypatch, exchange=exchange)
        _one_saver(monkeypatch)
        faults = Faults(k, kill_copy=(out.parent, disk))
        _install(monkeypatch, faults)
        with pytest.raises(Killed):
            _reproduce(out, 0.4)  # main() handles Ctrl-C and OSError, not a kill
        monkeypatch.undo()
        _restore(out, old)  # the live folder ran the cleanup a kill would not: ignore it
        left = disk / out.name
        qio._recover(left)  # what the next committed_folder() does first
        seen[_check_old_or_new(left, old)] += 1
        shutil.rmtree(disk)
    assert seen["old"] > 0 and seen["new"] > 0, seen


def test_a_successful_reproduce_replaces_the_old_output_and_leaves_nothing_beside(
    old_output, monkeypatch
):
    out, old = old_output
    _light(monkeypatch)
    assert _reproduce(out, 0.4) == 0
    assert _check_old_or_new(out, old) == "new"


def test_a_folder_with_other_files_is_refused_before_anything_runs(tmp_path, monkeypatch, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    ran = []
    monkeypatch.setattr(quadblf.experiments, "run_study", lambda *a, **k: ran.append(1))
    assert _reproduce(out, 0.3) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "other files" in err[0]
    assert ran == [] and sorted(p.name for p in tmp_path.iterdir()) == ["mine"]
    assert (out / "notes.txt").read_text() == "keep" and len(list(out.iterdir())) == 1


def test_the_working_directory_is_refused(tmp_path, monkeypatch):
    (tmp_path / "manifest.json").write_text("{}")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OutputFolderError, match="working directory"):
        with qio.committed_folder("."):
            pass


def test_a_failed_block_removes_the_parents_it_created(tmp_path):
    out = tmp_path / "a" / "b" / "study"
    with pytest.raises(RuntimeError):
        with qio.committed_folder(out) as stage:
            (stage / "x").write_text("1")
            raise RuntimeError
    assert list(tmp_path.iterdir()) == []


def test_recovery_puts_back_an_output_moved_aside_by_a_killed_commit(tmp_path):
    out = tmp_path / "study"
    aside = tmp_path / ".study.quadblf-old"
    aside.mkdir()
    (aside / "manifest.json").write_text("{}")
    stale = tmp_path / ".study.quadblf-new-abc"
    stale.mkdir()
    (stale / "half").write_text("x")
    with qio.committed_folder(out) as stage:
        assert (out / "manifest.json").read_text() == "{}"  # put back before anything else
        assert not stale.exists()
        (stage / "manifest.json").write_text('{"new": 1}')
    assert (out / "manifest.json").read_text() == '{"new": 1}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]


def test_a_link_planted_at_a_folder_inside_out_is_refused_not_followed(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "figures").symlink_to(outside, target_is_directory=True)
    with pytest.raises(OutputFolderError, match="symbolic link"):
        qio.ensure_dir(out / "figures" / "sub", root=out)
    assert list(outside.iterdir()) == []
    assert qio.ensure_dir(out / "tables" / "x", root=out).is_dir()


SWEEP = """
[sweep]
runs = 2
seed = 3
chunk_size = 1
[[controllers]]
type = "backstepping"
[scenario]
duration = 0.05
"""


@pytest.mark.parametrize("folder", ["chunks", "figures"])
def test_sweep_refuses_a_link_planted_at_its_folders_before_writing(tmp_path, capsys, folder):
    spec = tmp_path / "s.toml"
    spec.write_text(SWEEP)
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / folder).symlink_to(outside, target_is_directory=True)
    assert main(["sweep", str(spec), "--out", str(out)]) == 1
    err = [
        ln
        for ln in capsys.readouterr().err.splitlines()
        if not ln.lstrip(" .").startswith("compil")
    ]
    assert len(err) == 1 and "symbolic link" in err[0] and folder in err[0]
    assert list(outside.iterdir()) == [] and sorted(p.name for p in out.iterdir()) == [folder]
