"""What the controller and the reference registries share: names, user kinds, order.

:mod:`quadblf.control.registry` and the registry of :mod:`quadblf.references` each
keep two dicts (classes by name and by kind); the rules for a name, the kind of a
class registered from outside the package, the order of the names and removal
are stated here once. Imports nothing of quadblf's.
"""

from __future__ import annotations

import re
import zlib
from typing import Any

__all__ = ["USER_KIND_BASE", "NAME", "user_kind", "ordered_names", "remove"]

USER_KIND_BASE = 1000
"""Kinds of classes registered from outside the package start here."""

NAME = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
"""A registered name: a lower-case identifier of at most 32 characters."""


def user_kind(name: str) -> int:
    """The kind of a class registered from outside the package, the same in every
    process: ``1000 + crc32(name) mod 10^9``."""
    return USER_KIND_BASE + zlib.crc32(name.encode()) % 1_000_000_000


def ordered_names(by_name: dict[str, Any]) -> tuple[str, ...]:
    """Registered names: the built-in classes by kind, then the others by name."""
    order = sorted(by_name.values(), key=lambda c: (c.kind >= USER_KIND_BASE, c.kind, c.name))
    return tuple(c.name for c in order)


def remove(by_name: dict[str, Any], by_kind: dict[int, Any], name: str) -> None:
    """Remove ``name`` (and its kind) from a registry; nothing if it is not there."""
    cls = by_name.pop(name, None)
    if cls is not None:
        by_kind.pop(cls.kind, None)
