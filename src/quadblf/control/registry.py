"""The controller registry: every controller quadblf can run, by name and by kind.

A controller class declares everything about itself in its own module (see
:class:`~quadblf.control.base.Controller`): a stable ``name``, its compiled
``law``, its states, whether they need the plant between samples, its
constraint hook, its gains type and named presets, its diagnostics. The
decorator :func:`register` adds it here; everything else derives from the
registry: the CLI's ``--controller`` choices, config and sweep
validation, the batch tables, the docs' controller table and the tests'
parametrisation.

Kinds
-----
``C[C_KIND]`` of a packed controller vector names its controller in stacked
batch inputs. The built-in controllers have fixed small kinds (declared in
their modules); a controller from outside the package gets a kind derived
from its name (``1000 + crc32(name) mod 10^9``), so that every process — a
Dask worker included — agrees on it without talking to the others.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from .. import _layout as L
from .._registry import NAME, USER_KIND_BASE, ordered_names, remove, user_kind
from ..errors import ConfigError
from .base import Controller, Gains
from .checks import check_definition

__all__ = [
    "register",
    "unregister",
    "get",
    "names",
    "require_compiled",
    "by_kind",
    "check_registered",
    "preset_gains",
    "make",
    "label",
    "colour",
    "paper_controllers",
    "REGISTERED",
    "USER_KIND_BASE",
]

_NAME = NAME
_BY_NAME: dict[str, type[Controller]] = {}
_BY_KIND: dict[int, type[Controller]] = {}
REGISTERED: Mapping[str, type[Controller]] = MappingProxyType(_BY_NAME)
"""Registered controller classes by name, in registration order (read-only, live)."""


def _is_builtin(cls: type) -> bool:
    return cls.__module__.startswith("quadblf.")


def register(cls: type[Controller]) -> type[Controller]:
    """Class decorator: add a controller class to the registry.

    Checks what the class declares (a valid, unused ``name``; a compiled
    ``law``; state names; presets of its gains type; a ``default_preset``
    among them) and gives a class from outside the package its kind. A class
    from outside the package is also built and its law called once, interpreted
    (:func:`~quadblf.control.checks.check_definition`).

    Raises
    ------
    ControllerDefinitionError
        For a class from outside the package with a method missing, a law of
        the wrong arguments, or a probe call of the law that fails, returns
        anything but ``(code, axis, value)`` or writes past the end of an output
        array: at most three lines naming the file, line and function.
    ConfigError
        If the declaration is incomplete or the name or kind is taken by
        another class. Registering the same class again (a module reloaded)
        replaces it.
    """
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ConfigError("controller class", cls, "a subclass of quadblf.control.Controller")
    name = getattr(cls, "name", "")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(
            f"{cls.__qualname__}.name", name, "a lower-case identifier of at most 32 characters"
        )
    if not _is_builtin(cls):  # the package's own classes are held to this by its tests
        check_definition(cls)
    law = cls.law  # a staticmethod gives its function
    if law is None or not callable(law):
        raise ConfigError(f"{cls.__qualname__}.law", law, "the controller's compiled law")
    if _is_builtin(cls):
        kind = cls.__dict__.get("kind", -1)
        if not isinstance(kind, int) or not 0 <= kind < USER_KIND_BASE:
            raise ConfigError(f"{cls.__qualname__}.kind", kind, f"in [0, {USER_KIND_BASE})")
    else:
        kind = user_kind(name)
        cls.kind = kind
    for other, what, value in (
        (_BY_NAME.get(name), "name", name),
        (_BY_KIND.get(kind), "kind", kind),
    ):
        same = other is not None and (other.__module__, other.__qualname__) == (
            cls.__module__,
            cls.__qualname__,
        )
        if other is not None and not same:
            raise ConfigError(
                f"{cls.__qualname__}.{what}",
                value,
                f"a {what} no other controller has "
                f"({other.__module__}.{other.__qualname__} has it)",
            )
    if not isinstance(cls.label, str):
        raise ConfigError(f"{name}.label", cls.label, "a display name (str; empty: the name)")
    if cls.colour is not None and (not isinstance(cls.colour, str) or not cls.colour):
        raise ConfigError(f"{name}.colour", cls.colour, "a Matplotlib colour name or None")
    section = cls.paper_section
    if section is not None and (not isinstance(section, int) or isinstance(section, bool)):
        raise ConfigError(f"{name}.paper_section", section, "a section number (int) or None")
    gains_type = cls.gains_class()
    if not issubclass(gains_type, Gains):
        raise ConfigError(f"{cls.__qualname__}.gains", gains_type, "a quadblf.control.Gains type")
    presets = cls.presets
    for key, preset in presets.items():
        if not isinstance(preset, gains_type):
            raise ConfigError(f"{name}.presets.{key}", preset, f"a {gains_type.__name__}")
    if cls.default_preset is not None and cls.default_preset not in presets:
        raise ConfigError(
            f"{name}.default_preset", cls.default_preset, "one of " + ", ".join(presets)
        )
    n = len(cls.state_names_of())
    if n > L.NXC_MAX:
        raise ConfigError(f"{name}.extra_states", n, f"at most {L.NXC_MAX} controller states")
    _BY_NAME[name] = cls
    _BY_KIND[kind] = cls
    return cls


def unregister(name: str) -> None:
    """Remove a controller from the registry (e.g. one defined by a test)."""
    remove(_BY_NAME, _BY_KIND, name)


def names(runs_on: str | None = None) -> tuple[str, ...]:
    """Registered names: the built-in controllers by kind, then the others by name.

    ``runs_on``: only the controllers whose law runs there, ``"compiled"`` (numba laws:
    every simulator, the GPU and the environments) or ``"host"`` (Python policies,
    :mod:`quadblf.control.host`: single runs and process batches); None: all.
    """
    if runs_on not in (None, "compiled", "host"):
        raise ConfigError("runs_on", runs_on, "None, 'compiled' or 'host'")
    every = ordered_names(_BY_NAME)
    return every if runs_on is None else tuple(n for n in every if _BY_NAME[n].runs_on == runs_on)


def require_compiled(controller: Any, what: str, *, field: str = "controller") -> None:
    """Refuse a controller that runs on the host where ``what`` needs a compiled law.

    Raises
    ------
    ConfigError
        Naming ``field``, the controller and the compiled ones.
    """
    if getattr(controller, "runs_on", "compiled") != "compiled":
        raise ConfigError(
            field,
            controller.name,
            f"a compiled controller for {what} ({', '.join(names('compiled'))}): "
            f"{controller.name} runs on the host",
        )


def get(name: Any, *, field: str = "controller") -> type[Controller]:
    """The controller class registered as ``name``.

    Raises
    ------
    ConfigError
        Naming ``field`` and the registered names, for anything else.
    """
    if isinstance(name, str) and name in _BY_NAME:
        return _BY_NAME[name]
    raise ConfigError(field, name, "one of " + ", ".join(names()))


def by_kind(kind: int, *, field: str = "C[kind]") -> type[Controller]:
    """The controller class of a packed kind ``C[C_KIND]``."""
    try:
        return _BY_KIND[int(kind)]
    except (KeyError, ValueError, TypeError, OverflowError):
        known = ", ".join(f"{c.kind} ({c.name})" for c in map(get, names()))
        raise ConfigError(field, kind, "a registered controller kind: " + known) from None


def preset_gains(
    cls: type[Controller],
    preset: Any = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    prefix: str = "gains",
    preset_field: str | None = None,
) -> Gains:
    """The gains a controller runs with: a named preset, with single gains overridden.

    Parameters
    ----------
    cls : controller class
    preset : str, optional
        One of ``cls.presets``; default ``cls.default_preset`` (the gains
        type's defaults if that is None).
    overrides : mapping, optional
        Gains by name, replacing the preset's.
    prefix : str
        Field name of the gains in error messages (``gains``, ``controllers[0].gains``).
    preset_field : str, optional
        Field name of the preset in error messages; default ``prefix.preset``.

    Raises
    ------
    ConfigError
        For an unknown preset or gain name, or a gain out of its range.
    """
    name = cls.default_preset if preset is None else preset
    if name is None:
        base = None
    elif isinstance(name, str) and name in cls.presets:
        base = cls.presets[name]
    else:
        allowed = ", ".join(cls.presets) or "none (this controller has no presets)"
        raise ConfigError(
            preset_field or f"{prefix}.preset", preset, f"a {cls.name} preset: {allowed}"
        )
    if overrides:
        return cls.gains_class().from_dict(dict(overrides), prefix=prefix, base=base)
    return base if base is not None else cls.gains_class()()


def make(name: Any, preset: Any = None, **settings: Any) -> Controller:
    """A controller by registry name with a preset's gains (default: its default preset).

    ``settings``: other keyword arguments of the class (``nominal``, ``outer``, ...).
    """
    cls = get(name) if not isinstance(name, type) else name
    kwargs: dict[str, Any] = {"gains": preset_gains(cls, preset), **settings}
    return cls(**kwargs)


def label(name: str) -> str:
    """How figures and tables name the series ``name``: its controller's ``label``
    (the registry name if it declares none), or ``name`` itself when no controller
    is registered under it (a sweep entry's own name, ``"blf (mambo)"``)."""
    cls = _BY_NAME.get(name)
    return (cls.label or cls.name) if cls is not None else name


def colour(name: str) -> str | None:
    """The Matplotlib colour its controller declares for the series ``name``; None when
    it declares none or no controller is registered under ``name``."""
    cls = _BY_NAME.get(name)
    return cls.colour if cls is not None else None


def paper_controllers() -> tuple[str, ...]:
    """The paper's controllers, in the order of its sections (each class's
    ``paper_section``): ``("backstepping", "adaptive", "blf")``."""
    found = [(c.paper_section, n) for n, c in _BY_NAME.items() if c.paper_section is not None]
    return tuple(n for _, n in sorted(found))


def check_registered(controller: Any, *, field: str = "controller") -> type[Controller]:
    """The class of ``controller`` (an instance), checked to be the registered one.

    Raises
    ------
    ConfigError
        For anything that is not an instance of a registered controller class.
    """
    cls = type(controller)
    if not isinstance(controller, Controller):
        raise ConfigError(field, controller, "a quadblf.control.Controller")
    if _BY_NAME.get(cls.name) is not cls:
        raise ConfigError(
            field,
            cls.__qualname__,
            "an instance of a registered controller class (decorate the class with "
            "quadblf.control.register); registered: " + ", ".join(names()),
        )
    return cls


def markdown_table() -> str:
    """The table of the built-in controllers in ``docs/controllers.md``, made from the registry.

    ``python -c "from quadblf.control import registry; print(registry.markdown_table())"``
    prints it; a test checks that the page carries exactly this table.
    """
    rows = [
        "| name | kind | class | law from | states | presets (default first) | gains |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in names():
        cls = get(name)
        if cls.kind >= USER_KIND_BASE:
            continue
        states = cls.state_names_of()
        presets = list(cls.presets)
        if cls.default_preset in presets:
            presets.remove(cls.default_preset)
            presets.insert(0, f"**{cls.default_preset}**")
        rows.append(
            f"| `{name}` | {cls.kind} | `{cls.__module__}.{cls.__qualname__}` "
            f"| {cls.reference or '-'} | {len(states)}"
            + (f" ({', '.join(states)})" if states and len(states) <= 6 else "")
            + f" | {', '.join(presets) or '-'} | {', '.join(cls.gains_class().names())} |"
        )
    return "\n".join(rows)
