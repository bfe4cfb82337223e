"""The process's one cache of compiled copies, safe for threads.

Every simulator copy made for a controller (:func:`quadblf._compile.specialize.
instantiate`) — the law's dispatch functions, the time loop for single runs and
for batches, the batch kernel, the Gymnasium step, the CUDA kernel — is made once
per process and kept here, under a key naming the module it is copied from and
the copy's tag. Threads that ask for the same copy at once get one copy, compiled
once, not one each; numba's on-disk cache then serves the machine code to other
processes.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

__all__ = ["compiled"]

T = TypeVar("T")

_COPIES: dict[Hashable, Any] = {}
# re-entrant: making a batch kernel asks for the time loop it calls, under the same lock
_MAKING = threading.RLock()


def compiled(key: Hashable, make: Callable[[], T]) -> T:
    """The copy stored under ``key``, made by ``make()`` on first use and kept.

    Parameters
    ----------
    key : hashable
        Names the copy: by convention ``(module name, tag, ...)``.
    make : callable
        Makes the copy (e.g. calls :func:`~quadblf._compile.specialize.instantiate`);
        called once per process for each key, under the cache's lock.

    Returns
    -------
    object
        What ``make()`` returned for ``key``.
    """
    try:
        return _COPIES[key]
    except KeyError:
        pass
    with _MAKING:
        if key not in _COPIES:
            _COPIES[key] = make()
    return _COPIES[key]
