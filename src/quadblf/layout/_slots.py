"""The names of a layout module, in slot order (shared by the layout modules)."""

from __future__ import annotations

from typing import Any


def slot_names(namespace: dict[str, Any], n: int) -> tuple[str, ...]:
    """The public integer constants of ``namespace`` below ``n``, ordered by value; each
    value in ``range(n)`` must be named exactly once."""
    names = {v: k for k, v in namespace.items() if not k.startswith("_") and type(v) is int}
    out = tuple(names[i] for i in range(n))
    assert len({v for k, v in namespace.items() if k in out}) == n, "one name per slot"
    return out
