"""Ctrl-C on the command line: never lost, never a worker's traceback.

Python raises :class:`KeyboardInterrupt` wherever the main thread is when
SIGINT arrives. Where that is a finaliser or a callback a library runs (a
``__del__``, a weak-reference callback), Python prints "Exception ignored in
..." and goes on: the interrupt is lost, and a command could then complete and
commit its output (issue 30 saw it in 1 of 30 interrupted ``reproduce`` runs).
And SIGINT reaches the whole process group: a worker process still starting
(importing, before its initializer tells it to ignore SIGINT) died with a
30-line traceback.

:func:`counted` (the ``quadblf`` command wraps every command in it) counts each
SIGINT as it raises it, so that :func:`check` finds an interrupt that was
swallowed: :func:`quadblf.files.committed_folder` calls it before it commits,
and the command line before it reports success. :func:`processes_starting`
blocks SIGINT in the main thread while worker processes are started: they
inherit the block (the signal is never delivered to them; their initializer
then ignores it), and a Ctrl-C that came meanwhile is raised in the main
process as the block ends. :func:`follow_parent` is such a worker's
initializer, and :func:`terminate` ends a pool of them at once.
"""

from __future__ import annotations

import _thread
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from types import FrameType
from typing import Any

__all__ = [
    "counted",
    "check",
    "received",
    "processes_starting",
    "follow_parent",
    "terminate",
    "exit_with",
    "spawned_map",
]

_received = 0


def _on_sigint(signum: int, frame: FrameType | None) -> None:
    global _received
    _received += 1
    raise KeyboardInterrupt


REDELIVER_S = 0.05
"""How long after a swallowed Ctrl-C it is raised again in the main thread (seconds)."""


def _redeliver() -> None:
    if signal.getsignal(signal.SIGINT) is not _on_sigint:  # the command has ended since
        return
    main = threading.main_thread().ident
    if hasattr(signal, "pthread_kill") and main is not None:
        signal.pthread_kill(main, signal.SIGINT)  # a real signal: it cuts a sleep or wait short
    else:
        _thread.interrupt_main()


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def counted() -> Iterator[None]:
    """Count every SIGINT within the block (each still raises ``KeyboardInterrupt``).

    A ``KeyboardInterrupt`` that Python could not raise (it came inside a
    finaliser or a weak-reference callback, and Python's ``sys.unraisablehook``
    would print "Exception ignored in ..." and drop it) is not printed, and is
    raised again :data:`REDELIVER_S` later in the main thread.
    Does nothing outside the main thread, or where SIGINT has a handler other
    than Python's default (a caller's own, or ignored). The count starts at 0.
    """
    global _received
    previous = signal.getsignal(signal.SIGINT)
    if not _main_thread() or previous is not signal.default_int_handler:
        yield
        return
    _received = 0
    hook = sys.unraisablehook

    def swallowed(unraisable: Any) -> None:
        # a Ctrl-C raised inside a finaliser or callback, which Python prints as
        # "Exception ignored in ..." and drops: not printed, and raised again shortly
        # in the main thread, where it is not eaten
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            threading.Timer(REDELIVER_S, _redeliver).start()
            return
        hook(unraisable)

    signal.signal(signal.SIGINT, _on_sigint)
    sys.unraisablehook = swallowed
    try:
        yield
    finally:
        _received = 0
        sys.unraisablehook = hook
        if signal.getsignal(signal.SIGINT) is _on_sigint:  # not if the block ignored it since
            signal.signal(signal.SIGINT, previous)


def received() -> int:
    """How many SIGINTs the :func:`counted` block has counted so far (0 outside one)."""
    return _received


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a SIGINT was counted: one a library swallowed.

    Raises
    ------
    KeyboardInterrupt
        If :func:`received` is not 0.
    """
    if received():
        raise KeyboardInterrupt


@contextmanager
def processes_starting() -> Iterator[None]:
    """Start worker processes in this block: they start with SIGINT blocked.

    A SIGINT that arrives within the block is held (pending) and raised in this
    process when the block ends. Outside the main thread, or where the
    platform has no ``pthread_sigmask``, does nothing.
    """
    if not _main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def exit_with(sentinel: int) -> None:
    """Wait until the process of ``sentinel`` (the main process) ends, then end this one:
    a main process killed outright takes its workers with it."""
    multiprocessing.connection.wait([sentinel])
    os._exit(1)


def follow_parent() -> None:
    """Start a worker (a pool's initializer): Ctrl-C reaches the whole process group, and
    the main process stops the workers itself; a main process killed outright takes this
    one with it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=exit_with, args=(parent.sentinel,), daemon=True).start()


def terminate(pool: ProcessPoolExecutor) -> None:
    """End a pool's workers at once (not after their current job) and wait until they have."""
    stop = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if stop is not None:
        stop()
    else:
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


def spawned_map(
    fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]], workers: int
) -> list[Any]:
    """``[fn(*c) for c in calls]``, in ``workers`` spawned processes, deaf to Ctrl-C.

    The workers start with SIGINT blocked (:func:`processes_starting`) and then ignore
    it (:func:`follow_parent`): a Ctrl-C, which reaches the whole process group, is
    raised here only, and the workers are ended at once (:func:`terminate`), so no
    worker prints the traceback of an interrupted import or solve.
    """
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=follow_parent,
    )
    try:
        with processes_starting():
            futures = [pool.submit(fn, *c) for c in calls]
        return [f.result() for f in futures]
    except BaseException:  # Ctrl-C or a failed call: the workers end now, not after theirs
        terminate(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
