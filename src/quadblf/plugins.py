"""Controllers and references from the user's own files: importing a module or a
``.py`` file by name.

A controller or reference written outside the package registers itself when its
module is imported (``@quadblf.control.register``, ``@quadblf.references.register``).
:func:`load_plugin` imports one, so that the CLI (``quadblf --plugin mine.py
simulate --controller mine --trajectory my_path``) and sweep files (``[sweep]
plugins = ["mine.py"]``, imported again by every Dask worker) can name
controllers and references that quadblf does not ship.

A file is imported under a module name derived from its absolute path
(``quadblf_plugin_<stem>_<8 hex digits>``), the same in every process, so a
controller instance pickled to a worker on the same machine (or one that sees
the file at the same path) unpickles there.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

from .errors import ConfigError

__all__ = ["load_plugin", "plugin_module_name"]


def plugin_module_name(path: Path) -> str:
    """The module name a plugin file is imported under."""
    path = path.resolve()
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:8]
    stem = "".join(c if c.isalnum() else "_" for c in path.stem)
    return f"quadblf_plugin_{stem}_{digest}"


def _imported_from(path: Path) -> ModuleType | None:
    """A module already imported from the file ``path`` (``import mine`` before
    ``--plugin mine.py``), else None."""
    real = os.path.realpath(path)
    for module in list(sys.modules.values()):
        file = getattr(module, "__file__", None)
        if isinstance(file, str) and os.path.basename(file) == path.name:
            if os.path.realpath(file) == real:
                return module
    return None


PLUGIN_MAX_BYTES = 10**7
"""Largest ``--plugin`` file read (a source file of 10 MB is no plugin)."""


def load_plugin(spec: str, *, field: str = "plugin") -> ModuleType:
    """Import a plugin: a module name (``my_pkg.controllers``) or a ``.py`` file path.

    Importing it again returns the module already imported, and so does naming
    the file of a module imported otherwise (``import mine``, then ``--plugin
    mine.py``): the file runs once, its controllers are registered and compiled
    once.

    Raises
    ------
    ConfigError
        If the file or module does not exist; an error raised while the
        plugin runs is reported with its type and message.
    """
    if not isinstance(spec, str) or not spec:
        raise ConfigError(field, spec, "a module name or the path of a .py file")
    if spec.endswith(".py") or "/" in spec or "\\" in spec:
        from .files import read_input_file

        path = Path(spec).expanduser()
        # a FIFO (which blocks), a device or a folder: refused before Python reads it
        read_input_file(path, field=field, what=".py file", max_bytes=PLUGIN_MAX_BYTES)
        name = plugin_module_name(path)
        if name in sys.modules:
            return sys.modules[name]
        imported = _imported_from(path)
        if imported is not None:  # the same file imported already: its classes, compiled once
            sys.modules[name] = imported
            return imported
        loader_spec = importlib.util.spec_from_file_location(name, path.resolve())
        if loader_spec is None or loader_spec.loader is None:  # pragma: no cover
            raise ConfigError(field, spec, "a Python source file")
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[name] = module
        try:
            loader_spec.loader.exec_module(module)
        except ConfigError:
            del sys.modules[name]
            raise
        except Exception as exc:
            del sys.modules[name]
            raise ConfigError(
                field, spec, f"a plugin that imports cleanly ({type(exc).__name__}: {exc})"
            ) from exc
        return module
    try:
        return importlib.import_module(spec)
    except ModuleNotFoundError as exc:
        raise ConfigError(field, spec, f"an importable module ({exc})") from None
