"""Saying what happens while numba compiles a controller's simulator (no silent minutes)."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Any, TextIO

from ..control.base import Controller
from .specialize import is_cached

__all__ = ["compiling", "uncached"]

COMPILE_SECONDS = {"_run_loop": (5, 5), "_batch_kernel": (10, 10)}
"""About how long the kernels every controller shares take to compile, and then
each controller's simulator (``_run_loop``, the time loop :func:`~quadblf.simulate`
runs), or its batch simulator with the single-run one, on one core of this
project's 2-core machine (``docs/performance.md``, "Cold start"); a single
run's start check has compiled a part of them before the notice. Workers
compiling at once share both (:func:`quadblf._compile.warmup.warm`), and take about a
second to start."""


def uncached(
    controllers: Iterable[type[Controller]], kernel: str = "_run_loop", reference: Any = None
) -> list[str]:
    """Names of the controller classes whose ``kernel`` copy is not in numba's disk cache
    (their copy bound to ``reference``, a reference class from outside the package, if
    given: ``Controller.kernels``)."""
    seen: dict[str, None] = {}
    for cls in controllers:
        tag = cls.kernels(reference).tag
        if not is_cached(tag, kernel):
            seen[cls.name] = None
    return list(seen)


@contextmanager
def compiling(
    controllers: Iterable[type[Controller]],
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
    names = uncached(controllers, kernel, reference)
    if not names:
        yield
        return
    n = len(names)
    w = max(1, min(workers, n))
    shared, each = COMPILE_SECONDS.get(kernel, (8, 8))
    estimate = round((shared + each * n) / w + (1 if w > 1 else 0))
    print(
        f"compiling the {what} of {', '.join(names)} (once per install and controller "
        f"version; about {estimate} s on 2 cores) ...",
        file=out,
        flush=True,
    )
    done = threading.Event()
    tic = time.perf_counter()

    def tick() -> None:
        while not done.wait(every):
            print(f"  ... compiling, {time.perf_counter() - tic:.0f} s", file=out, flush=True)

    thread = threading.Thread(target=tick, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()
        print(f"compiled in {time.perf_counter() - tic:.1f} s", file=out, flush=True)
