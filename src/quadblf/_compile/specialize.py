"""Copies of compiled kernels bound to another controller law: one simulator per controller.

The simulator kernels (the RK4 loop, the batch loop, the start-up of a run) are
written once, against two stand-in globals of
:mod:`quadblf.control.dispatch` (``controller_law`` and
``controller_state_constraint``). For each registered controller,
:func:`instantiate` makes copies of these functions whose globals name that
controller's law instead, and compiles them. numba resolves a global function
when it compiles the caller, so the law is called directly (and LLVM may
inline it) exactly as if it had been written into the loop: a copy costs
nothing at run time.

Why copies, and not the alternatives:

* A branch per controller in one dispatcher (what quadblf did before the
  registry) makes every controller compile every law, and a controller from a
  user's file cannot be added without editing the package.
* Passing the law as an argument (numba's first-class dispatcher types)
  specialises the loop just as well, but numba cannot find such a
  specialisation in its on-disk cache from another process: every process
  compiled the loop again (25 s) and appended another entry to the cache
  (tried with numba 0.68).

Each copy gets the qualified name of its template plus a *tag* (the
controller's name and a digest of the sources the law is built from), which
is what numba's on-disk cache is indexed by: a copy is compiled once per
install and law version, then loaded from the cache by every process (Dask
workers included), and a changed law file gives a new tag, so stale machine
code never runs.
"""

from __future__ import annotations

import hashlib
import inspect
import types
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numba

from . import jit as _jit

__all__ = ["instantiate", "law_tag", "is_cached"]


def _py_func(f: Any) -> Callable[..., Any]:
    """The Python function behind a numba dispatcher (the function itself without numba)."""
    return getattr(f, "py_func", f)


def law_tag(name: str, functions: Iterable[Any]) -> str:
    """A tag naming the compiled copies of a controller's simulator.

    ``name`` followed by 12 hex digits of the SHA-256 of quadblf's sources and of
    the modules and source files that define ``functions`` (the law and its
    constraint hook): the copies are compiled again whenever one of them changes.
    """
    h = hashlib.sha256(_jit.SOURCE_DIGEST.encode())
    for f in functions:
        if f is None:
            continue
        # the module too: a plugin file imported as a plugin and run as __main__ compiles
        # copies that must not share cache entries (see quadblf._compile.jit._cached_per_module)
        h.update(str(getattr(_py_func(f), "__module__", "")).encode() + b"\0")
        try:
            path = inspect.getsourcefile(_py_func(f))
        except TypeError:  # a builtin: nothing to hash
            path = None
        if path and Path(path).is_file():
            h.update(Path(path).read_bytes())
        else:
            h.update(getattr(_py_func(f), "__qualname__", repr(f)).encode())
    return f"{name}_{h.hexdigest()[:12]}"


def instantiate(
    module_globals: Mapping[str, Any], names: Iterable[str], overrides: Mapping[str, Any], tag: str
) -> dict[str, Any]:
    """Copies of the kernels ``names`` of one module, with some of their globals replaced.

    Parameters
    ----------
    module_globals : mapping
        The module's ``globals()``, where each of ``names`` is a numba
        dispatcher (or, with ``NUMBA_DISABLE_JIT=1``, a plain function).
    names : iterable of str
        The kernels to copy. Each copy's globals are those of the module with
        ``overrides`` and the other copies in place of the originals, so the
        copies call each other.
    overrides : mapping
        Global names and what they stand for in the copies (e.g.
        ``{"controller_eval": ...}``).
    tag : str
        Appended to each copy's qualified name (see :func:`law_tag`); it
        names the copy's entry in numba's on-disk cache.

    Returns
    -------
    dict of str to dispatcher
        The copies, compiled lazily with the options of their templates
        (caching included).
    """
    g = dict(module_globals)
    g.update(overrides)
    # a copy calling an uncached kernel (a law from a file run by runpy.run_path, see
    # quadblf._compile.jit._cached_per_module) is not cached either: it would hold that law's code
    # under a module no other process can import
    cached = all(_cached(v) for v in overrides.values() if hasattr(v, "py_func"))
    out: dict[str, Any] = {}
    for name in names:
        template = module_globals[name]
        py = _py_func(template)
        fn = types.FunctionType(py.__code__, g, py.__name__, py.__defaults__, py.__closure__)
        fn.__qualname__ = f"{py.__qualname__}__{tag}"
        fn.__module__ = py.__module__
        fn.__doc__ = py.__doc__
        fn.__kwdefaults__ = py.__kwdefaults__
        fn.__annotations__ = dict(py.__annotations__)
        copy: Any = fn
        if hasattr(template, "py_func"):
            options = dict(template.targetoptions)
            options.pop("nopython", None)
            copy = numba.njit(cache=cached and _cached(template), **options)(fn)
        g[name] = copy
        out[name] = copy
    return out


def _cached(dispatcher: Any) -> bool:
    """Whether a numba dispatcher caches its machine code on disk."""
    return type(getattr(dispatcher, "_cache", None)).__name__ not in ("NullCache", "NoneType")


def is_cached(tag: str, kernel: str = "_run_loop") -> bool:
    """True if numba's disk cache holds the copy of ``kernel`` named by ``tag`` (so the
    controller's simulator loads in a fraction of a second instead of compiling)."""
    dirs = _jit.kernel_cache_dirs()
    user_dir = getattr(numba.config, "CACHE_DIR", "")  # NUMBA_CACHE_DIR: numba looks only there
    if user_dir:
        dirs = [d for d in dirs if Path(user_dir) in d.parents]
    return any(
        next(d.glob(f"*.{kernel}__{tag}-*.nbi"), None) is not None for d in dirs if d.is_dir()
    )
