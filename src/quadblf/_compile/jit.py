"""The numba decorators of the compiled hot path.

``kernel`` compiles the pure array functions (dynamics, references, control
laws, integrator stages). They never allocate, so they are compiled without
numba's reference counting (NRT): a call with array arguments then costs a
plain function call. With reference counting, each array argument of a call
that LLVM does not inline costs two atomic operations, and in a 1 kHz RK4
loop those dominated the arithmetic (the plant derivative took 77 ns instead
of 19 ns). The caller keeps its arrays alive for the duration of the call, so
nothing is freed early.

``inline_kernel`` is ``kernel`` inlined by numba into its (compiled)
callers: for the integrator's stage functions, which LLVM finds too large to
inline, while passing their dozen arrays (seven machine words each) at every
RK4 stage cost more than their arithmetic. Called from Python they behave
like ``kernel``.

``loop_kernel`` is ``kernel`` releasing the GIL: the time loop, which
:func:`quadblf.simulate` calls from Python, so that threads run several
simulations at once.

``engine`` compiles the functions that allocate (the simulation loops); they
keep NRT.

Both keep IEEE semantics (no ``fastmath``) and numpy's error model (division
by zero gives inf/nan, as in NumPy, instead of raising), and cache their
machine code next to the sources.

numba checks a cached kernel against its own source file only: a kernel that
calls (and so contains the machine code of) a kernel from another file keeps
running the old callee after that file changes. Since the kernels of this
package call each other across files, :func:`refresh_kernel_cache` runs at
import: it hashes every source file of the package and, in each numba cache
directory of the package whose recorded hash differs, deletes the cached
kernels (``*.nbi``, ``*.nbc``) so that they are compiled afresh. An unchanged
install pays about a millisecond for the check.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path
from typing import Any

import numba
from numba.core.cpu import CPUTargetOptions

# the package folder (this file is quadblf/_compile/jit.py), as numba names it (no symlinks
# resolved): every source of the package is hashed and every cache folder refreshed
_ROOT = Path(os.path.abspath(__file__)).parent.parent
_STAMP = "quadblf-sources.sha256"


def source_digest(root: Path = _ROOT) -> str:
    """SHA-256 over the relative paths and contents of every ``*.py`` under ``root``."""
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(f.read_bytes() + b"\0")
    return h.hexdigest()


def kernel_cache_dirs(root: Path = _ROOT) -> list[Path]:
    """The directories where numba may cache this package's kernels.

    For each source folder: its ``__pycache__`` (numba's default), and its
    counterparts (``<folder name>_<sha1 of its path>``, numba's naming) under
    ``NUMBA_CACHE_DIR`` if set and under the user-wide cache (used when the
    folder is not writable).
    """
    from numba.misc.appdirs import AppDirs

    bases = [Path(AppDirs(appname="numba", appauthor=False).user_cache_dir)]
    cache_dir = getattr(numba.config, "CACHE_DIR", "")  # NUMBA_CACHE_DIR
    if cache_dir:
        bases.insert(0, Path(cache_dir))
    out = []
    for d in sorted({f.parent for f in root.rglob("*.py")}):
        out.append(d / "__pycache__")
        sub = f"{d.name}_{hashlib.sha1(str(d).encode()).hexdigest()}"
        out += [b / sub for b in bases]
    return out


def refresh_kernel_cache(dirs: list[Path], digest: str) -> int:
    """Delete cached kernels in ``dirs`` not recorded as built from sources ``digest``.

    Each directory holding cached kernels records the digest it was checked
    against in a small stamp file. Returns the number of files deleted.
    Directories that cannot be written are left alone (numba then caches
    elsewhere, or not at all).
    """
    deleted = 0
    for d in dirs:
        try:
            # numba caches only in writable folders: a read-only one holds nothing it loads
            if not (d.is_dir() and os.access(d, os.W_OK)):
                continue
            stamp = d / _STAMP
            if stamp.is_file() and stamp.read_text() == digest:
                continue
        except (OSError, UnicodeDecodeError):  # a folder or stamp we may not read: not ours
            continue
        try:
            for f in [*d.glob("*.nbi"), *d.glob("*.nbc")]:
                f.unlink(missing_ok=True)
                deleted += 1
            tmp = d / f"{_STAMP}.{os.getpid()}"
            tmp.write_text(digest)
            tmp.replace(stamp)  # atomic: concurrent imports agree
        except OSError as exc:
            warnings.warn(
                f"quadblf could not clear numba's cached kernels in {d} ({exc}); they may "
                "predate a source change: delete the *.nbi and *.nbc files there",
                RuntimeWarning,
                stacklevel=2,
            )
    return deleted


# ``_nrt`` is a numba target option (numba.core.cpu.CPUTargetOptions); should a
# numba release drop it, the kernels still compile, only with reference counting.
_NO_REFCOUNT: dict[str, Any] = {"_nrt": False} if hasattr(CPUTargetOptions, "_nrt") else {}

SOURCE_DIGEST = source_digest()
"""Digest of this package's sources at import (:func:`source_digest`)."""


def create_cache_dirs(root: Path = _ROOT) -> None:
    """Create the cache directories numba will write this package's kernels to.

    :func:`refresh_kernel_cache` can vouch only for directories it has
    stamped; one that numba creates after the refresh (a first run with
    ``NUMBA_CACHE_DIR``, say) would hold unstamped kernels, deleted by the
    next process's refresh. Creating them first lets the refresh stamp them.
    """
    cache_dir = getattr(numba.config, "CACHE_DIR", "")
    for d in kernel_cache_dirs(root):
        mine = Path(cache_dir) in d.parents if cache_dir else d.name == "__pycache__"
        if mine and (cache_dir or os.access(d.parent, os.W_OK)):
            try:
                d.mkdir(parents=True, exist_ok=True)
            except OSError:  # numba then caches elsewhere or not at all
                pass


if not getattr(numba.config, "DISABLE_JIT", False):
    create_cache_dirs()
    refresh_kernel_cache(kernel_cache_dirs(), SOURCE_DIGEST)


def _cache_probe() -> None:  # pragma: no cover - never called, only decorated
    pass


def caching_available(probe: Any = _cache_probe) -> bool:
    """Whether numba can cache kernels of this package (a writable cache folder exists).

    numba looks for a writable ``__pycache__`` next to the sources, then for
    ``NUMBA_CACHE_DIR`` and the user-wide cache; with none (an install owned
    by another user, whose home folder is unreadable) decorating a function
    with ``cache=True`` raises. quadblf then compiles without a cache, with a
    warning, instead of failing at import.
    """
    try:
        numba.njit(cache=True)(probe)
    except (RuntimeError, OSError) as exc:
        warnings.warn(
            f"quadblf: numba cannot cache compiled kernels ({exc}); compiling them in every "
            "process instead (each command compiles its simulators again): set "
            "NUMBA_CACHE_DIR to a writable folder",
            RuntimeWarning,
            stacklevel=2,
        )
        return False
    return True


CACHE = caching_available()
"""Whether the kernels are cached on disk (:func:`caching_available`)."""


def _cached_per_module(**options: Any) -> Any:
    """``numba.njit(**options)``, caching a function apart for each module name it is
    imported under, and not at all where no later process could load it.

    numba names a function's cache entries after its file and qualified name,
    not its module. A user's controller file imported as a plugin (module
    ``quadblf_plugin_NAME_HASH``, :func:`quadblf.plugins.load_plugin`) and the
    same file run as a script (``__main__``) would share entries, and each
    process would then fail to load the other's (numba re-imports the module
    it recorded: ``ModuleNotFoundError``). Outside the package, the module
    name is therefore appended to the qualified name numba caches under; the
    package's own kernels keep theirs.

    A file executed by :func:`runpy.run_path` under a name of its own is a
    module only while it runs (it has no import spec and leaves
    ``sys.modules`` afterwards): numba records its kernels under a module it
    calls ``<dynamic>``, and the next process fails loading them with
    ``ModuleNotFoundError``. Such kernels are compiled without the disk cache.
    """
    import sys

    def wrap(fn: Any) -> Any:
        module = str(getattr(fn, "__module__", "") or "")
        opts = dict(options)
        if module != "quadblf" and not module.startswith("quadblf."):
            fn.__qualname__ = f"{fn.__qualname__}__in_{module.replace('.', '_')}"
            spec = getattr(sys.modules.get(module), "__spec__", None)
            if module != "__main__" and spec is None:
                opts["cache"] = False
        return numba.njit(**opts)(fn)

    return wrap


kernel = _cached_per_module(cache=CACHE, error_model="numpy", **_NO_REFCOUNT)
engine = _cached_per_module(cache=CACHE, error_model="numpy")
inline_kernel = _cached_per_module(
    cache=CACHE, error_model="numpy", inline="always", **_NO_REFCOUNT
)
loop_kernel = _cached_per_module(cache=CACHE, error_model="numpy", nogil=True, **_NO_REFCOUNT)
"""``kernel`` that releases the GIL while it runs, called from Python: the time loop, so
that threads run several simulations at once (``quadblf reproduce`` does)."""

__all__ = [
    "CACHE",
    "SOURCE_DIGEST",
    "caching_available",
    "kernel",
    "engine",
    "inline_kernel",
    "loop_kernel",
    "kernel_cache_dirs",
    "refresh_kernel_cache",
    "source_digest",
]
