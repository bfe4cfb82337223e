"""Compiling controllers' simulators before a command's work, on every core.

numba compiles one function at a time in one thread, and a controller's
simulator takes about 10-15 s to compile on the project's 2-core machine
(``docs/performance.md``). When a command needs several controllers and
numba's disk cache is in use, :func:`warm` compiles them in worker processes,
one controller per process, as many at once as there are cores; each worker
writes the machine code to the cache, and the calling process then loads it
from there in a fraction of a second. Controllers that a worker cannot import
by name (a class defined in a user's plugin file, or in ``__main__``) and
machines without a usable cache are compiled in the calling process, one after
the other, as before.

Every controller's simulator calls the same plant, reference, wind, noise and
actuator kernels (about 5 s of compiling): before the controllers, the
workers compile those once (:func:`shared_kernels`), in one worker while another
compiles the first controllers' laws (:func:`law_kernels`), so that no two
workers compile the same kernel and the controllers' own compiles load them
from the cache.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from typing import Any, TextIO

from ..control.base import Controller
from . import jit as _jit
from .progress import compile_name, compiling, uncached

__all__ = ["warm", "warm_announced", "warm_one", "warm_workers"]


Item = type[Controller] | Controller
"""What is warmed: a controller class (its default instance), or an instance (a host
controller names its inner controller: ``CBF(inner=PID())``)."""


def warm_one(item: Item, *, batch: bool = False) -> None:
    """Compile (or load from the cache) ``item``'s simulator with a run of two steps.

    With ``batch``, a batch of one run too (the same compiled loop: nothing more to
    compile). A host controller's run compiles its run kernels for its inner controller
    (:data:`quadblf._compile.progress.HOST_KERNELS`); its batches fly the same runs in
    worker processes, so ``batch`` adds nothing for it.
    """
    from ..control import registry
    from ..references import Hover
    from ..sim.settings import SimSettings
    from ..sim.single import simulate

    ctrl = registry.make(item) if isinstance(item, type) else item
    settings = SimSettings(duration=2e-3, dt=1e-3)
    simulate(ctrl, Hover(position=(0.0, 0.0, 0.0)), settings=settings)
    if batch and not ctrl.runs_on == "host":
        from ..sim.batch import Run, simulate_batch

        simulate_batch([Run(ctrl, Hover(position=(0.0, 0.0, 0.0)))], settings=settings)


def _arg_types() -> tuple[Any, Any, Any, Any]:
    """numba's types of the simulator's arguments: 1-D and 2-D C-contiguous float64 arrays,
    float64, int64."""
    from numba import types as nt

    return nt.float64[::1], nt.float64[:, ::1], nt.float64, nt.int64


def shared_kernels() -> list[tuple[Any, tuple[Any, ...]]]:
    """The kernels every controller's simulator calls, with the argument types it calls them
    with (one compile each serves every controller; ``tests/test_warmup.py`` checks that
    a controller compiled after them compiles none of them again)."""
    from .. import references
    from ..model import disturbances, dynamics
    from ..sim import kernel as time_loop

    a1, a2, f, i = _arg_types()
    return [
        (references.reference_kernel, (a1, f, a1)),
        (dynamics.plant_to_paper_state, (a1, a1, a1)),
        (dynamics.paper_to_plant_state, (a1, a1, a1)),
        (dynamics.actuate, (a1, a1, a1, a1)),
        (dynamics.rigid_body_rhs, (a1, f, f, f, f, f, a1, a1)),
        (dynamics.paper_rhs, (a1, f, f, f, f, f, a1, a1)),
        (disturbances.noise_active, (a1,)),
        (disturbances.add_measurement_noise, (a1, i, a1, a1)),
        (disturbances.add_wind_drag, (f, a1, a1, a2, a1)),
        (time_loop._omega_r, (a1, a1, a1)),
        (time_loop._flush, (a2, i, a2, i)),
    ]


def law_kernels(classes: Iterable[type[Controller]]) -> list[tuple[Any, tuple[Any, ...]]]:
    """The laws and state-constraint hooks of ``classes``, with the argument types of
    ``controller_eval`` and ``controller_constrain`` (:mod:`quadblf.control.dispatch`)."""
    from numba import types as nt

    from ..layout.controller import LAW_ARGUMENTS, LAW_SCALARS

    a1, _, f, _ = _arg_types()
    scalar = {"float": f, "bool": nt.boolean}
    law = tuple(scalar[LAW_SCALARS[n]] if n in LAW_SCALARS else a1 for n in LAW_ARGUMENTS)
    out: list[tuple[Any, tuple[Any, ...]]] = []
    for cls in classes:
        k = cls.kernels()
        out += [(k.law, law), (k.constraint, (a1, a1))]
    return out


def _compile_group(group: str, names: list[str]) -> str:
    """Worker: compile one group of kernels into numba's disk cache (see :func:`warm`)."""
    from ..control import registry

    kernels = shared_kernels() if group == "shared" else law_kernels(registry.get(n) for n in names)
    for dispatcher, signature in dict.fromkeys(kernels):
        if hasattr(dispatcher, "compile"):  # not under NUMBA_DISABLE_JIT
            dispatcher.compile(signature)
    return group


def _warm_item(item: Item, batch: bool) -> str:
    """Worker: compile a built-in controller class's simulator, or a host controller
    instance's run kernels for its inner controller, into numba's disk cache (both reach
    the worker pickled: a class by its importable name)."""
    warm_one(item, batch=batch)
    return compile_name(item)


def _importable(item: Item) -> bool:
    """True if a fresh process finds ``item``'s class by its registered name (a built-in),
    and an instance's inner controller's too."""
    from ..control import registry

    cls = item if isinstance(item, type) else type(item)
    inner = None if isinstance(item, type) else getattr(item, "inner", None)
    return (
        cls.__module__.startswith("quadblf.")
        and registry.REGISTERED.get(cls.name) is cls
        and (inner is None or _importable(inner))
    )


def _unique(controllers: Iterable[Item]) -> list[Item]:
    """``controllers`` once each by :func:`~quadblf._compile.progress.compile_name` (the
    same compile), in their order; an instance of a compiled controller stands for its
    class (its gains do not change what is compiled)."""
    out: dict[str, Item] = {}
    for item in controllers:
        if not isinstance(item, type) and item.runs_on != "host":
            item = type(item)
        out.setdefault(compile_name(item), item)
    return list(out.values())


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def warm_workers(controllers: Iterable[Item], workers: int | None = None) -> int:
    """How many of ``controllers`` :func:`warm` compiles at once (1: one after another)."""
    parallel = [c for c in _unique(controllers) if _importable(c)]
    n = min(workers if workers is not None else _cores(), len(parallel))
    return n if n >= 2 and _jit.CACHE else 1


def warm_announced(
    controllers: Iterable[Item],
    *,
    batch: bool = False,
    backend: str = "cpu",
    stream: TextIO | None = None,
    on_idle: Callable[[], None] | None = None,
) -> None:
    """:func:`warm`, announced as it happens (:func:`quadblf._compile.progress.compiling`) on
    ``stream`` (default stderr): what a command does before its clock starts, so that
    its rates and ETA exclude the compile. With ``backend="cuda"`` only the notice
    (the GPU kernels compile at their first launch and are not cached on disk).
    ``on_idle``: as :func:`warm`'s."""
    out = sys.stderr if stream is None else stream
    items = _unique(controllers)
    if backend == "cuda":
        print(f"compiling the GPU batch kernels of {len(items)} controller(s) on first use")
        return
    what = "batch simulator" if batch else "simulator"  # the same compiled loop
    with compiling(items, stream=out, what=what, workers=warm_workers(items)):
        warm(
            items,
            batch=batch,
            report=lambda line: print(line, file=out, flush=True),
            on_idle=on_idle,
        )


def warm(
    controllers: Iterable[Item],
    *,
    batch: bool = False,
    workers: int | None = None,
    report: Callable[[str], None] | None = None,
    on_idle: Callable[[], None] | None = None,
) -> None:
    """Compile every controller's simulator before it is needed, in parallel where possible.

    Parameters
    ----------
    controllers : iterable of Controller classes or instances
        Each compile is done once (:func:`_unique`). A host controller (``mpc``,
        ``cbf``) compiles its run kernels for its inner controller, after that one's
        own compile when it is in the list (they call its compiled pieces); it is not
        loaded into this process, which does not fly it (its runs load it where they
        fly), unless it is compiled here.
    batch : bool
        Also run a batch of one run (:func:`quadblf.simulate_batch`), which calls the
        loop the single run compiled.
    workers : int, optional
        Processes compiling at once; default: the cores this process may use.
    report : callable, optional
        Called with a line as each worker finishes (``compiled blf``).
    on_idle : callable, optional
        Called once, as soon as a compiling worker has nothing left to compile
        (a core is free for what the command does next: ``quadblf reproduce``
        starts its figure workers); not called if no worker is started.
    """
    from ..control import registry

    items = _unique(controllers)
    todo = set(uncached(items))
    parallel = [c for c in items if compile_name(c) in todo and _importable(c)]
    n = warm_workers(parallel, workers)
    loaded: set[str] = set()
    if n >= 2:
        from ..interrupts import follow_parent, processes_starting, terminate

        pool = ProcessPoolExecutor(
            max_workers=n, mp_context=get_context("spawn"), initializer=follow_parent
        )
        try:
            compiled_classes = [c for c in parallel if c.runs_on != "host"]
            hosts = [c for c in parallel if c.runs_on == "host"]
            # a host controller waits for its inner controller's compile, if there is one
            waiting: dict[str, list[Item]] = {}
            ready: list[Item] = []
            for h in hosts:
                inner = getattr(h, "inner", None)
                key = inner.name if isinstance(inner, Controller) else None
                if key is not None and any(c.name == key for c in compiled_classes):
                    waiting.setdefault(key, []).append(h)
                else:
                    ready.append(h)

            # first what every controller shares, in one worker, while another compiles the
            # first half of the laws (about as long); the other laws compile in their own
            # controllers' jobs, each in one worker
            first = [c.name for c in compiled_classes[: (len(compiled_classes) + 1) // 2]]
            with processes_starting():  # the workers start deaf to a Ctrl-C meant for this one
                groups = {g: pool.submit(_compile_group, g, first) for g in ("shared", "laws")}
                futures = {pool.submit(_warm_item, c, batch): c for c in compiled_classes + ready}
            pending = set(futures)
            idle = False
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    pending.discard(f)
                    item = futures[f]
                    try:
                        line = f"  compiled {f.result()}"
                        ok = True
                    except Exception as exc:  # noqa: BLE001 - compiled again below, where it raises
                        line = f"  a compiling worker failed ({type(exc).__name__}): compiling here"
                        ok = False
                    if report:
                        report(line)
                    later = waiting.pop(item.name, []) if isinstance(item, type) else []
                    for h in later:  # its inner controller is compiled now
                        g = pool.submit(_warm_item, h, batch)
                        futures[g] = h
                        pending.add(g)
                    if ok:
                        loaded.add(compile_name(item))
                        if item.runs_on != "host":  # loaded from the cache now, while the workers
                            warm_one(item, batch=batch)  # compile the others
                    if not idle and len(pending) < n:  # a worker has nothing left: a core is free
                        idle = True
                        if on_idle is not None:
                            on_idle()
                        for g in pending:  # what does not compile (an LQR design, its imports)
                            if isinstance(futures[g], type):
                                registry.make(futures[g]).pack()
            for group, g in groups.items():  # done by now; the controllers compiled their parts
                failure = g.exception()
                if failure is not None and report:
                    report(f"  a worker compiling the {group} kernels failed ({failure!r})")
        except BaseException:  # Ctrl-C: the workers end now, not after their compile
            terminate(pool)
            raise
        # the workers end on their own (a second, tearing down numba), not waited for
        pool.shutdown(wait=False)
    for item in items:  # the others: cached already, not importable, or a failed worker's
        name = compile_name(item)
        if name in loaded or (item.runs_on == "host" and name not in todo):
            continue  # a cached host controller loads where its runs fly
        warm_one(item, batch=batch)
