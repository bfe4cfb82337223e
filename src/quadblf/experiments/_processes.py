"""What the study's worker processes share (the drawing workers, the bounds section's)."""

from __future__ import annotations

import multiprocessing.connection
import os

__all__ = ["exit_with"]


def exit_with(sentinel: int) -> None:
    """Wait until the process of ``sentinel`` (the main process) ends, then end this one:
    a main process killed outright takes its workers with it."""
    multiprocessing.connection.wait([sentinel])
    os._exit(1)
