"""Saying what happens while numba compiles a controller's simulator (no silent minutes),
and how long it will take: as long as it took here the last time.

Every announced compile's wall time (and CPU seconds) is recorded, per kernel and
number of controllers, in a small JSON file beside numba's cache of the simulator
kernels (:func:`record_file`); the next notice's estimate is that record, not a
constant measured elsewhere. Before the first compile on a machine there is none,
and the notice says so. An unreadable or damaged record is ignored (and replaced at
the next compile).
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

from ..control.base import Controller
from .specialize import is_cached

__all__ = [
    "compiling",
    "compile_name",
    "uncached",
    "record_file",
    "last_compile",
    "estimate_text",
    "HOST_KERNELS",
]

RECORD_NAME = "quadblf-compile-times.json"
"""The record's file name in the cache folder (:func:`record_file`); numba's cache
refresh (:func:`quadblf._compile.jit.refresh_kernel_cache`) deletes only ``*.nbi`` and
``*.nbc``, so the record outlives a source change, whose compile it then estimates."""


def record_file() -> Path | None:
    """The file of the compile times measured on this machine.

    It lies in the folder where numba caches the simulator kernels of ``quadblf/sim``
    (:func:`quadblf._compile.jit.kernel_cache_dirs`): under ``NUMBA_CACHE_DIR`` if set,
    else the first writable of ``quadblf/sim/__pycache__`` and the user-wide cache, so
    it belongs to this install and this machine, as the cached kernels do.

    Returns
    -------
    Path or None
        :data:`RECORD_NAME` in that folder (the file may not exist yet); None where
        no such folder exists or can be written (nothing is recorded or estimated).
    """
    import numba

    from . import jit

    sim = Path(os.path.abspath(jit.__file__)).parent.parent / "sim"
    dirs = jit.kernel_cache_dirs(sim)
    user_dir = getattr(numba.config, "CACHE_DIR", "")
    if user_dir:
        dirs = [d for d in dirs if Path(user_dir) in d.parents]
    for d in dirs:
        if d.is_dir() and os.access(d, os.W_OK):
            return d / RECORD_NAME
    return None


def _read_record(path: Path | None) -> dict[str, dict[str, dict[str, Any]]]:
    """``{kernel: {controllers: entry}}`` from ``path``; {} for a missing, unreadable or
    damaged file, and entries without a positive finite ``wall_s`` are dropped."""
    if path is None:
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        compiles = data["compiles"]
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for kernel, by_n in dict(compiles).items():
            for n, entry in dict(by_n).items():
                wall, n_int = float(entry["wall_s"]), int(n)
                if 0 < wall < float("inf") and n_int >= 1:
                    out.setdefault(str(kernel), {})[str(n_int)] = dict(entry)
        return out
    except (OSError, ValueError, TypeError, KeyError, AttributeError, RecursionError):
        return {}


def last_compile(kernel: str, n: int, path: Path | None = None) -> dict[str, Any] | None:
    """The last recorded compile of ``kernel`` for ``n`` controllers, else the one for the
    nearest number recorded (fewer on a tie), else None.

    Parameters
    ----------
    kernel : str
        The compiled kernel's name: ``"_run_loop"``, the one copy per controller that
        serves its single runs and its batches; ``"_run_loop+host"`` for a compile that
        includes a host controller's run kernels (:func:`compiling`).
    n : int
        Controllers compiled.
    path : Path, optional
        The record; default :func:`record_file`.

    Returns
    -------
    dict or None
        ``controllers`` (int), ``wall_s``, ``cpu_s`` (this process and its ended
        workers), ``workers``, ``names``, ``load`` (1-min load average before it) and
        ``when`` (Unix time).
    """
    by_n = _read_record(record_file() if path is None else path).get(kernel, {})
    if not by_n:
        return None
    k = min((int(m) for m in by_n), key=lambda m: (abs(m - n), m))
    return {**by_n[str(k)], "controllers": k}


def estimate_text(kernel: str, n: int, workers: int = 1, path: Path | None = None) -> str:
    """What the compile notice says of the time ``n`` controllers' ``kernel`` copies take
    on ``workers`` processes, from :func:`last_compile`.

    The recorded time itself for the same number and workers; otherwise scaled by the
    controllers per worker (``wall * (n / w) / (n0 / w0)``, the controllers compiling one
    after another in each worker). With no record: no number.

    Parameters
    ----------
    kernel : str
        The compiled kernel's name (``"_run_loop"``, or ``"_run_loop+host"``).
    n : int
        Controllers to compile.
    workers : int
        Processes compiling them at once (at most ``n`` count).
    path : Path, optional
        The record; default :func:`record_file`.

    Returns
    -------
    str
        ``"about 13 s: the last compile here took 12.6 s"``, or with another count
        ``"about 38 s: the last compile here, of 1 controller, took 12.6 s"``, or
        ``"no estimate yet: the first compile of its kind here"``.
    """
    rec = last_compile(kernel, n, path)
    if rec is None:
        return "no estimate yet: the first compile of its kind here"
    n0, w0, wall = int(rec["controllers"]), max(1, int(rec.get("workers", 1))), rec["wall_s"]
    w = max(1, min(workers, n))
    took = f"took {wall:.1f} s"
    if (n0, w0) == (n, w):
        return f"about {wall:.0f} s: the last compile here {took}"
    estimate = wall * (n / w) / (n0 / min(w0, n0))
    of = f"{n0} controller{'s' if n0 > 1 else ''}" + (f" on {w0} processes" if w0 > 1 else "")
    return f"about {estimate:.0f} s: the last compile here, of {of}, {took}"


def _record_compile(
    path: Path | None,
    kernel: str,
    names: list[str],
    workers: int,
    wall: float,
    cpu: float,
    load: float,
) -> None:
    """Add one compile to the record (atomically); a failure to write it is ignored."""
    if path is None:
        return
    from ..files import write_json

    compiles = _read_record(path)
    compiles.setdefault(kernel, {})[str(len(names))] = {
        "wall_s": round(wall, 6),
        "cpu_s": round(cpu, 3),
        "workers": workers,
        "names": names,
        "load": round(load, 2),
        "when": round(time.time()),
    }
    try:
        write_json(path, {"version": 1, "compiles": compiles})
    except (OSError, ValueError):  # a full disk, a folder gone read-only: only the next
        pass  # estimate is lost


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its child processes that have ended (this
    process's only where there is no ``resource`` module: Windows)."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not on Unix
        return time.process_time()
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _load() -> float:
    """The 1-minute load average (NaN, recorded as null, where the system has none)."""
    try:
        return os.getloadavg()[0]
    except (OSError, AttributeError):  # pragma: no cover - not on Unix
        return float("nan")


HOST_KERNELS = ("_host_sample", "_host_advance", "_host_finish")
"""The kernels of a host controller's runs (:mod:`quadblf.sim.host`), one copy per inner
controller (or per class, with the null law): what "compiled" means for a host
controller, which has no ``_run_loop`` copy of its own."""


def compile_name(item: type[Controller] | Controller) -> str:
    """How compile notices name a controller class or instance: its registry name, and for
    a host controller with an inner one, that one's too (``"cbf (pid)"``: one compile each)."""
    inner = getattr(item, "inner", None) if not isinstance(item, type) else None
    return f"{item.name} ({inner.name})" if isinstance(inner, Controller) else item.name


def _host_tag(item: type[Controller] | Controller, reference: Any) -> str:
    """The tag of a host controller's run kernels (a class: its default instance's); ""
    for a host class that cannot be made without arguments (a policy to give)."""
    from ..control.host import HostController
    from ..errors import ConfigError

    inst = item
    if isinstance(item, type):
        try:
            inst = item()
        except (ConfigError, TypeError):  # HostController itself: its policy is required
            return ""
    assert isinstance(inst, HostController)
    return f"host__{inst.run_kernels(reference).tag}"


def uncached(
    controllers: Iterable[type[Controller] | Controller],
    kernel: str = "_run_loop",
    reference: Any = None,
) -> list[str]:
    """Names (:func:`compile_name`) of the controllers whose ``kernel`` copy is not in
    numba's disk cache (their copy bound to ``reference``, a reference class from outside
    the package, if given: ``Controller.kernels``).

    ``controllers`` are classes or instances. A host controller (``mpc``, ``cbf``) has no
    ``kernel`` copy: it counts as cached when its run kernels (:data:`HOST_KERNELS`, for
    its inner controller) are; an instance names its inner controller, a class stands
    for its default instance.
    """
    seen: dict[str, None] = {}
    for item in controllers:
        if item.runs_on == "host":
            host = _host_tag(item, reference)
            missing = not host or not all(is_cached(host, k) for k in HOST_KERNELS)
        else:
            cls = item if isinstance(item, type) else type(item)
            missing = not is_cached(cls.kernels(reference).tag, kernel)
        if missing:
            seen[compile_name(item)] = None
    return list(seen)


@contextmanager
def compiling(
    controllers: Iterable[type[Controller] | Controller],
    *,
    stream: TextIO | None = None,
    every: float = 4.0,
    what: str = "simulator",
    kernel: str = "_run_loop",
    workers: int = 1,
    reference: Any = None,
) -> Iterator[None]:
    """Announce the compile of uncached controllers, and tick every ``every`` s until done.

    Nothing is printed when every controller's ``kernel`` copy is cached.
    ``workers``: controllers compiled at once (:func:`quadblf._compile.warmup.warm`),
    for the estimate of the wall time. ``reference``: the reference class flown (see
    :func:`uncached`).
    """
    out = sys.stderr if stream is None else stream
    classes = list(controllers)
    names = uncached(classes, kernel, reference)
    if not names:
        yield
        return
    n = len(names)
    w = max(1, min(workers, n))
    path = record_file()
    # a host controller's run kernels compile in another time than a compiled loop: a set
    # with one is recorded, and estimated, apart
    key = kernel + ("+host" if any(c.runs_on == "host" for c in classes) else "")
    print(
        f"compiling the {what} of {', '.join(names)} (once per install and controller "
        f"version; {estimate_text(key, n, w, path)}) ...",
        file=out,
        flush=True,
    )
    done = threading.Event()
    load, cpu0, tic = _load(), _cpu_seconds(), time.perf_counter()

    def tick() -> None:
        while not done.wait(every):
            print(f"  ... compiling, {time.perf_counter() - tic:.0f} s", file=out, flush=True)

    thread = threading.Thread(target=tick, daemon=True)
    thread.start()
    finished = False
    try:
        yield
        finished = True
    finally:
        done.set()
        thread.join()
        wall = time.perf_counter() - tic
        print(f"compiled in {wall:.1f} s", file=out, flush=True)
        # an interrupted or failed compile says nothing of the next one, nor a block that
        # left the kernels uncached (no cache to write to; a stand-in for the simulator)
        if finished and not uncached(classes, kernel, reference):
            _record_compile(path, key, names, w, wall, _cpu_seconds() - cpu0, load)
