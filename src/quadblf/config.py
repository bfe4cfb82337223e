"""Run configuration from TOML files (and CLI overrides).

A configuration file may contain these tables, every key optional::

    [controller]            # type = a registered controller (quadblf.control.registry.names())
    type = "backstepping"   # ... and that controller's own keys (e.g. adaptive's gamma)

    [gains]                 # the controller's gains: a named preset, single gains on top
    preset = "paper"        # default: the controller's default preset
    k7 = 2.7

    [outer_loop]            # OuterLoopSettings
    derivatives = "filter"  # or "none"
    filter_omega = 50.0

    [reference]             # type = paper | hover | step | circle | helix | lemniscate
    type = "paper"
    z = 1.0

    [vehicle]               # the simulated plant (VehicleParams)
    m = 0.063

    [nominal]               # the controller's model; default: same as [vehicle]
    m = 0.070

    [plant]                 # PlantSettings
    model = "paper"         # or "rigid_body"
    rotor_saturation = false
    motor_time_constant = 0.0
    gyroscopic_sign = "paper"   # or "physical" (docs/paper-errata.md, entry 7)

    [simulation]            # SimSettings
    duration = 30.0
    dt = 0.001
    controller_rate = 200.0 # Hz; omit for every step
    max_steps = 100000000   # bound on duration / dt (raise it for longer runs)

    [initial_state]         # where the run starts
    start = "auto"          # "origin" (all 0), "reference" (on the reference at t = 0), or
                            # "auto" (default): origin for the paper trajectory (its start is
                            # part of the scenario) and when states are given, else reference
    z = 0.0                 # paper-state names (phi = 0.1, ...) replace the start's values

    [constraints]           # error bounds (actual - desired) per axis: eps or [lower, upper]
    phi = 0.3141592653589793  # used by the BLF controller and by every run's evaluation
    x = [-1.0, 2.0]

Unknown tables or keys, values of the wrong type (a string for a number, a
list for a name, a number for a point) and out-of-range values raise
:class:`~quadblf.errors.ConfigError` naming the dotted key; so do a file that
is not UTF-8, not TOML or nested too deeply (:func:`read_toml`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ._names import STATE_NAMES
from .control import Controller, OuterLoopSettings, registry
from .errors import ConfigError, check_finite
from .model.constraints import PAPER_CONSTRAINTS, Constraints
from .model.dynamics import PlantSettings
from .model.parameters import VehicleParams
from .references import START_RULES, Reference, reference_from_dict, run_start
from .sim.settings import SimSettings

__all__ = ["RunConfig", "load_config", "build_config", "load_preset_file", "read_toml", "TABLES"]

TABLES = (
    "controller",
    "gains",
    "outer_loop",
    "reference",
    "vehicle",
    "nominal",
    "plant",
    "simulation",
    "initial_state",
    "constraints",
)


@dataclass(frozen=True)
class RunConfig:
    """Everything needed for one :func:`~quadblf.sim.single.simulate` call."""

    controller: Controller
    reference: Reference
    vehicle: VehicleParams
    plant: PlantSettings
    settings: SimSettings
    x0: tuple[float, ...]
    constraints: Constraints = PAPER_CONSTRAINTS
    gains_source: str = ""
    """Where the gains came from: ``preset NAME``, a preset file, with overridden gains."""
    start: str = "origin"
    """How the initial state was chosen: ``origin`` or ``reference``."""

    def simulate_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`quadblf.sim.single.simulate`."""
        return {
            "reference": self.reference,
            "vehicle": self.vehicle,
            "plant": self.plant,
            "settings": self.settings,
            "x0": np.array(self.x0),
        }


def _table(data: dict[str, Any], name: str) -> dict[str, Any]:
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise ConfigError(name, value, "a table")
    return dict(value)


def _dataclass_from(cls: type, table: dict[str, Any], prefix: str) -> Any:
    known = {f.name for f in fields(cls)}
    for key, value in table.items():
        if key not in known:
            raise ConfigError(f"{prefix}.{key}", value, "a key among " + ", ".join(sorted(known)))
    return cls(**table)


def build_config(data: dict[str, Any], **overrides: Any) -> RunConfig:
    """Build a :class:`RunConfig` from parsed TOML data and CLI overrides.

    Parameters
    ----------
    data : dict
        Parsed TOML (see module docstring).
    **overrides
        ``controller`` (name), ``trajectory`` (reference type), ``duration``,
        ``dt`` (s), ``gains`` (a preset name or a preset file), ``start``
        (``auto``, ``origin``, ``reference``), ``trajectory_file`` (the CSV
        file of a ``table`` reference); ``None`` values are ignored.
        Overrides win over the file.
    """
    for key, value in data.items():
        if key not in TABLES:
            raise ConfigError(key, value, "a table among " + ", ".join(TABLES))
    ctrl = _table(data, "controller")
    if overrides.get("controller") is not None:
        ctrl["type"] = overrides["controller"]
    gains_table = _table(data, "gains")
    preset = gains_table.pop("preset", None)
    if overrides.get("gains") is not None:  # --gains NAME|FILE replaces the file's preset
        preset = overrides["gains"]
    # the preset (file) as the user wrote it: --gains, or the file's [gains] preset
    preset_field = "--gains" if overrides.get("gains") is not None else "gains.preset"
    field = "controller.type"
    if "type" not in ctrl and _is_preset_file(preset):
        # a preset file names its controller: it is the run's unless one is given
        named = _preset_file_controller(preset, field=preset_field)
        if named is not None:
            ctrl["type"], field = named, f"{preset}: controller"
    ctrl_name = ctrl.pop("type", "backstepping")
    cls = registry.get(ctrl_name, field=field)

    vehicle = VehicleParams.from_dict(_table(data, "vehicle"), prefix="vehicle")
    nominal_table = _table(data, "nominal")
    nominal = VehicleParams.from_dict(nominal_table, prefix="nominal") if nominal_table else None
    outer = _dataclass_from(OuterLoopSettings, _table(data, "outer_loop"), "outer_loop")
    constraints = Constraints.from_dict(_table(data, "constraints"))
    kwargs: dict[str, Any] = {"outer": outer, "nominal": nominal}
    gains, gains_source = _gains(cls, preset, gains_table, field=preset_field)
    kwargs["gains"] = gains
    kwargs.update(cls.settings_from_dict(ctrl, prefix="controller"))
    if "constraints" in {f.name for f in fields(cls)}:
        kwargs["constraints"] = constraints
    controller = cls(**kwargs)

    ref_table = _table(data, "reference")
    if overrides.get("trajectory") is not None:
        ref_table["type"] = overrides["trajectory"]
    if overrides.get("trajectory_file") is not None:  # a table reference from a CSV file
        if ref_table.get("type", "table") != "table":
            path = str(overrides["trajectory_file"])
            raise ConfigError("trajectory_file", path, "a file for --trajectory table")
        ref_table = {"type": "table", "file": str(overrides["trajectory_file"])}
    reference = reference_from_dict(ref_table)

    plant = _dataclass_from(PlantSettings, _table(data, "plant"), "plant")
    sim = _table(data, "simulation")
    for key in ("duration", "dt"):
        if overrides.get(key) is not None:
            sim[key] = overrides[key]
    settings = _dataclass_from(SimSettings, sim, "simulation")

    init = _table(data, "initial_state")
    start = init.pop("start", "auto")
    if overrides.get("start") is not None:
        start = overrides["start"]
    if start not in START_RULES:  # the states themselves are not a config's start
        raise ConfigError("initial_state.start", start, "one of " + ", ".join(START_RULES))
    start, base = run_start(reference, start, states_given=bool(init), field="initial_state.start")
    x0 = [float(v) for v in base]
    for key, value in init.items():
        if key not in STATE_NAMES:
            raise ConfigError(
                f"initial_state.{key}", value, "a state among " + ", ".join(STATE_NAMES)
            )
        x0[STATE_NAMES.index(key)] = check_finite(f"initial_state.{key}", value)
    if max(abs(x0[0]), abs(x0[2])) >= min(settings.tilt_limit, math.pi / 2):
        raise ConfigError("initial_state.phi", x0[0], "|phi|, |theta| below simulation.tilt_limit")
    period = getattr(controller, "period", None)
    if period is not None:  # a host controller's rate against the step, named as written
        try:
            period(settings.dt)
        except ConfigError as exc:
            raise ConfigError("controller.rate", exc.value, exc.allowed) from None
    return RunConfig(
        controller,
        reference,
        vehicle,
        plant,
        settings,
        tuple(x0),
        constraints,
        gains_source=gains_source,
        start=start,
    )


def _gains(
    cls: type[Controller], preset: Any, overrides: dict[str, Any], *, field: str = "--gains"
) -> tuple[Any, str]:
    """The gains of a run and a description of where they came from.

    ``preset``: a preset name of ``cls``, the path of a preset file (TOML, see
    :func:`load_preset_file`), or None (the controller's default preset).
    """
    if _is_preset_file(preset):
        base = load_preset_file(preset, cls, field=field)
        source = f"file {preset}"
    else:
        base = registry.preset_gains(cls, preset, preset_field=field)  # as the user wrote it
        source = f"preset {preset if preset is not None else cls.default_preset}"
    if overrides:
        source += " with " + ", ".join(f"{k} = {v}" for k, v in overrides.items())
        return cls.gains_class().from_dict(dict(overrides), prefix="gains", base=base), source
    return base, source


def _is_preset_file(preset: Any) -> bool:
    """Whether a ``--gains`` / ``[gains] preset`` value names a file, not a preset."""
    return isinstance(preset, str) and (preset.endswith(".toml") or "/" in preset)


def _preset_file_controller(path: str, *, field: str = "--gains") -> str | None:
    """The ``controller = "NAME"`` of a preset file (None when it names none); the file
    itself is checked in full by :func:`load_preset_file`."""
    name = read_toml(Path(path), field=field).get("controller")
    if name is not None and not isinstance(name, str):
        raise ConfigError(f"{path}: controller", name, "a controller name")
    return name


def load_preset_file(path: str | Path, cls: type[Controller], *, field: str = "--gains") -> Any:
    """Gains from a preset file: a ``[gains]`` table, optionally ``controller = "NAME"``
    (checked against ``cls``) and ``preset = "NAME"`` (the preset it starts from)::

        controller = "blf"
        preset = "mambo"
        [gains]
        k1 = 600.0

    ``field``: how the user named the file, in an error about the file itself
    (``--gains``, a config's ``gains.preset``, a sweep's ``controllers[0].preset``).

    Raises
    ------
    ConfigError
        For a missing or unreadable file, invalid TOML, another controller's
        file, or an unknown gain.
    """
    p = Path(path)
    data = read_toml(p, field=field)
    for key in data:
        if key not in ("controller", "preset", "gains"):
            raise ConfigError(f"{p}: {key}", data[key], "one of controller, preset, [gains]")
    if (
        not isinstance(data.get("controller", cls.name), str)
        or data.get("controller", cls.name) != cls.name
    ):
        raise ConfigError(
            f"{p}: controller", data["controller"], f"{cls.name!r} (the controller of this run)"
        )
    table = data.get("gains", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{p}: gains", table, "a table of gains")
    return registry.preset_gains(
        cls, data.get("preset"), table, prefix=f"{p}: gains", preset_field=f"{p}: preset"
    )


def load_config(path: str | Path | None, **overrides: Any) -> RunConfig:
    """Read a TOML file (or none) and build a :class:`RunConfig`.

    Raises
    ------
    ConfigError
        On a missing/unreadable file, a TOML syntax error, or an invalid entry.
    """
    data = read_toml(path, field="config") if path is not None else {}
    return build_config(data, **overrides)


def read_toml(path: str | Path, *, field: str) -> dict[str, Any]:
    """Read and parse a TOML file; every failure is one :class:`ConfigError` line.

    Parameters
    ----------
    path : str or Path
        The file.
    field : str
        What the file is, in the message (``"config"``, ``"sweep"``).

    Raises
    ------
    ConfigError
        A missing, unreadable or oversized file, one not in UTF-8 (TOML's only
        encoding), a syntax error, or nesting too deep for the parser.
    """
    from .files import read_input_file

    p = Path(path)
    # a FIFO, a device or a folder is refused before it is read (a FIFO hung forever)
    raw = read_input_file(p, field=field, what="TOML file", max_bytes=MAX_TOML_BYTES)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            field, str(p), f"a UTF-8 text file (byte {exc.start} is not UTF-8)"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(field, str(p), f"valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(field, str(p), "TOML nested less deeply") from None
    except ValueError as exc:  # e.g. an integer beyond Python's decimal-string limit
        raise ConfigError(field, str(p), f"valid TOML ({str(exc).splitlines()[0]})") from None


MAX_TOML_BYTES = 16 * 2**20
"""Largest configuration or sweep file read (a guard against reading a device or a log)."""
