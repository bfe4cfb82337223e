"""What the study's worker processes share (the drawing workers, the bounds section's)."""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
from concurrent.futures import ProcessPoolExecutor

__all__ = ["exit_with", "follow_parent", "terminate"]


def exit_with(sentinel: int) -> None:
    """Wait until the process of ``sentinel`` (the main process) ends, then end this one:
    a main process killed outright takes its workers with it."""
    multiprocessing.connection.wait([sentinel])
    os._exit(1)


def follow_parent() -> None:
    """Start a worker: Ctrl-C reaches the whole process group, and the main process stops
    the workers itself; a main process killed outright takes this one with it."""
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
