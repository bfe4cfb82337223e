"""The ``tuned`` presets: gains found by ``quadblf tune`` with the same budget for every controller.

Each built-in controller declares ``"tuned": tuned_preset(NAME, GAINS_TYPE)`` among its
presets; the values are package data, ``quadblf/control/tuned/NAME.toml``, preset files
exactly as ``quadblf tune`` writes them (:func:`quadblf.config.load_preset_file` format).
They are regenerated, never typed by hand (``docs/tuning.md``, "Equal-budget presets")::

    quadblf tune examples/tune_equal_budget.toml --out tune-equal
    python tools/install_tuned_presets.py tune-equal
"""

from __future__ import annotations

import tomllib
from importlib import resources
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from .base import Gains

__all__ = ["tuned_preset", "tuned_file"]


def tuned_file(name: str) -> Any:
    """The package-data file of controller ``name``'s tuned preset (a Traversable)."""
    return resources.files("quadblf.control") / "tuned" / f"{name}.toml"


def tuned_preset(name: str, gains_type: type[Gains]) -> Any:
    """Controller ``name``'s tuned gains, read from the package's ``tuned/NAME.toml``.

    Raises
    ------
    ConfigError
        If the file names another controller or does not give exactly the gains of
        ``gains_type`` (a regenerated file from another version of a controller).
    """
    f = tuned_file(name)
    data = tomllib.loads(f.read_text(encoding="utf-8"))
    where = f"quadblf/control/tuned/{name}.toml"
    if data.get("controller") != name:
        raise ConfigError(f"{where}: controller", data.get("controller"), repr(name))
    table = data.get("gains", {})
    names = gains_type.names()
    if not isinstance(table, dict) or sorted(table) != sorted(names):
        raise ConfigError(f"{where}: gains", table, "every gain of " + ", ".join(names))
    return gains_type(**table)
