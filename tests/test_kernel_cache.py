"""numba's kernel cache is refreshed when any source of the package changes.

numba validates a cached kernel against its own file only, so a kernel that
calls a kernel from another file would keep the old callee's machine code;
``quadblf._compile.jit`` clears the package's cached kernels when its sources change.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import quadblf
from quadblf._compile.jit import _STAMP, refresh_kernel_cache, source_digest

CALLEE = "from quadblf._compile.jit import kernel\n\n\n@kernel\ndef f():\n    return {value}\n"
CALLER = (
    "from quadblf._compile.jit import kernel\nfrom quadblf._probe_callee import f\n\n\n"
    "@kernel\ndef g():\n    return f() + 0.5\n"
)


def test_digest_follows_every_source_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    (tmp_path / "notes.txt").write_text("not a source")
    d0 = source_digest(tmp_path)
    assert source_digest(tmp_path) == d0
    (tmp_path / "notes.txt").write_text("changed, but not a source")
    assert source_digest(tmp_path) == d0
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    d1 = source_digest(tmp_path)
    assert d1 != d0
    (tmp_path / "sub" / "b.py").rename(tmp_path / "sub" / "c.py")
    assert source_digest(tmp_path) != d1


def test_the_package_digest_and_cache_folders_cover_every_subpackage():
    """The import-time refresh hashes the whole package, not the folder of the module that
    runs it: a law edited in control/ must invalidate the cached time loop in sim/."""
    import hashlib

    from quadblf._compile import jit

    pkg = Path(os.path.abspath(quadblf.__file__)).parent
    h = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):
        h.update(f.relative_to(pkg).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    assert jit.SOURCE_DIGEST == h.hexdigest()
    folders = {d.parent for d in jit.kernel_cache_dirs() if d.name == "__pycache__"}
    for sub in ("control", "model", "sim", "results", "envs", "_compile"):
        assert pkg / sub in folders, sub
    assert pkg in folders


def test_refresh_deletes_only_kernels_of_other_sources(tmp_path):
    fresh, stale, new, absent = (tmp_path / n for n in ("fresh", "stale", "new", "absent"))
    for d in (fresh, stale, new):
        d.mkdir()
    (fresh / _STAMP).write_text("abc")
    (fresh / "k.f-1.py311.nbi").write_bytes(b"i")
    (stale / _STAMP).write_text("old")
    for name in ("k.f-1.py311.nbi", "k.f-1.py311.1.nbc", "k.cpython-311.pyc"):
        (stale / name).write_bytes(b"x")
    (new / "k.g-9.py311.nbi").write_bytes(b"i")  # cached before stamps existed
    assert refresh_kernel_cache([fresh, stale, new, absent], "abc") == 3
    assert (fresh / "k.f-1.py311.nbi").exists()
    assert sorted(p.name for p in stale.iterdir()) == sorted([_STAMP, "k.cpython-311.pyc"])
    assert [p.name for p in new.iterdir()] == [_STAMP]
    assert all((d / _STAMP).read_text() == "abc" for d in (fresh, stale, new))
    assert not absent.exists()
    assert refresh_kernel_cache([fresh, stale, new, absent], "abc") == 0


def _copy_with_probe(dest: Path, guard: bool) -> Path:
    pkg = dest / "quadblf"
    src = Path(quadblf.__file__).parent
    shutil.copytree(src, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    if not guard:
        jit = pkg / "_compile" / "jit.py"
        text = jit.read_text()
        call = "    refresh_kernel_cache(kernel_cache_dirs(), SOURCE_DIGEST)\n"
        assert call in text
        jit.write_text(text.replace(call, "    pass\n"))
    (pkg / "_probe_callee.py").write_text(CALLEE.format(value="1.0"))
    (pkg / "_probe_caller.py").write_text(CALLER)
    return pkg


def _g(root: Path) -> float:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    code = (
        "import quadblf, quadblf._probe_caller as c\n"
        f"assert quadblf.__file__.startswith({str(root)!r}), quadblf.__file__\n"
        "print(c.g())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return float(out.stdout.split()[-1])


def test_a_changed_callee_in_another_file_reaches_its_cached_caller(tmp_path):
    results = {}
    for guard in (True, False):
        root = tmp_path / ("guarded" if guard else "unguarded")
        pkg = _copy_with_probe(root, guard)
        before = _g(root)  # compiles g (with f inside it) and caches it
        assert list((pkg / "__pycache__").glob("_probe_caller.g-*.nbi"))
        (pkg / "_probe_callee.py").write_text(CALLEE.format(value="2.0"))
        results[guard] = (before, _g(root))
    assert results[True] == (1.5, 2.5)
    # the control: without the refresh, numba runs the cached caller with the old callee
    # (should a numba release fix this, the refresh in quadblf._compile.jit can go)
    assert results[False] == (1.5, 1.5)
