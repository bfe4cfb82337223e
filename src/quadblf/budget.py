"""The work budget: what a command will allocate, estimated before anything is.

A run's record and the table and file made of it (``simulate``), a fleet of env
drones, the frames of an animation: each caller estimates the bytes it will hold
at once and asks :func:`check_memory`, which refuses, in one
:class:`~quadblf.errors.ConfigError` naming the user's field, an estimate over a
documented ``max_*`` setting or over this machine's memory, before the first
array is allocated (and before any kernel is compiled). The counts of work
(steps, rows, runs per generation) have their own documented limits where they
are parsed (``simulation.max_steps``, ``sweep.max_steps``,
:data:`quadblf.tune.spec.MAX_GENERATION_RUNS`).
"""

from __future__ import annotations

import os
from typing import Any

from .errors import ConfigError

__all__ = ["machine_memory", "check_memory"]


def machine_memory() -> float | None:
    """This machine's physical memory in bytes, or None where the system does not say."""
    try:
        return float(os.sysconf("SC_PHYS_PAGES")) * float(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):  # not a POSIX system
        return None


def check_memory(
    field: str,
    value: Any,
    need: float,
    *,
    what: str,
    fix: str,
    limit: float | None = None,
    limit_name: str = "",
) -> None:
    """Refuse ``need`` bytes over ``limit`` (a documented setting) or this machine's memory.

    Parameters
    ----------
    field : str
        The field the user wrote (``"--fps"``, ``"num_envs"``), reported.
    value : object
        Its value, reported.
    need : float
        The estimated bytes held at once.
    what : str
        What they hold (``"a record of 6.5e+06 rows"``).
    fix : str
        How to need less.
    limit : float, optional
        The documented bound, named ``limit_name`` in the message.
    limit_name : str
        Its name (``"max_record_bytes"``).

    Raises
    ------
    ConfigError
        Naming ``field``, the estimate and the bound it exceeds.
    """
    if limit is not None and need > limit:
        raise ConfigError(
            field,
            value,
            f"at most {limit_name} = {limit:.3g} B in memory, but {what} needs {need:.3g} B: {fix}",
        )
    have = machine_memory()
    if have is not None and need > have:
        raise ConfigError(
            field,
            value,
            f"what this machine's {have:.3g} B of memory holds, but {what} needs "
            f"{need:.3g} B: {fix}",
        )
