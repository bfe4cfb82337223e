"""Sweep specification: what a ``SWEEP.toml`` file may say, validated with one-line errors.

A sweep file::

    [sweep]
    name = "robustness"
    plugins = ["my_controller.py"]  # optional: files or modules registering controllers or
                                    # references of your own (imported by every worker too;
                                    # relative paths from the folder quadblf runs in)
    runs = 1000               # --runs overrides
    seed = 1                  # --seed overrides
    chunk_size = 250          # runs per chunk (the unit of work and of saving)
    max_steps = 100000000000  # optional: bound on runs x controllers x RK4 steps

    [[controllers]]           # every controller sees the same random draws
    name = "backstepping"     # label in the results; default: the type
    type = "backstepping"
    [[controllers]]
    name = "adaptive"
    type = "adaptive"
    preset = "mambo"          # a preset of the controller (quadblf gains lists them) or a
                              # preset file ("tune-blf/blf.toml", as simulate --gains reads it);
                              # default its default preset; single gains in a
                              # [controllers.gains] table. (``gain_set``: its old name.)
    gamma = 0.05              # any adaptive setting
    [[controllers]]
    type = "blf"
    preset = "mambo"

    [scenario]
    duration = 30.0
    dt = 0.001
    rotor_saturation = true
    motor_time_constant = 0.0
    model = "paper"
    reference = { type = "paper" }

    [uncertainty]             # relative errors of the true plant (nominal: Table I)
    m = { dist = "uniform", low = -0.3, high = 0.3 }
    Ix = { dist = "uniform", low = -0.2, high = 0.2 }

    [initial_state]           # absolute initial values (paper-state names)
    z = { dist = "normal", mean = 0.0, std = 0.05 }

    [wind]                    # with this table the plant has aerodynamic drag
    drag_area = 0.008         # C_D A (m^2): force 0.5 rho C_D A |v_w - v| (v_w - v)
    mean_speed = { dist = "uniform", low = 0.0, high = 2.0 }     # m/s, horizontal
    direction = { dist = "uniform", low = 0.0, high = 6.283185 }  # rad from +x
    turbulence = true         # Dryden (MIL-F-8785C low altitude) around the mean wind
    gust_amplitude = { dist = "uniform", low = 0.0, high = 1.0 }  # 1-cosine gust, mean direction
    gust_start = 10.0
    gust_duration = 2.0

    [noise]                   # std of the measurement noise on the state the controller sees
    phi = 0.002               # rad
    z = 0.01                  # m

    [metrics]
    convergence_tol = 0.05
    constraints = { x = 5.0 } # evaluation bounds; default the paper's

Distributions: ``constant`` (value), ``uniform`` (low, high), ``normal`` (mean,
std), ``truncnormal`` (mean, std, low, high). A bare number is a constant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._names import STATE_NAMES
from ..control import Controller, OuterLoopSettings, registry
from ..errors import ConfigError, check_finite, check_name, check_positive, fields_as_written
from ..model.constraints import PAPER_CONSTRAINTS, Constraints
from ..model.dynamics import PlantSettings
from ..model.parameters import MAMBO, VehicleParams
from ..plugins import load_plugin
from ..references import Reference, reference_from_dict
from ..sim.settings import SimSettings

__all__ = ["Distribution", "SweepSpec", "ControllerEntry", "WindSpec", "load_sweep", "parse_sweep"]

UNCERTAIN = ("m", "Ix", "Iy", "Iz", "l", "Jr", "b", "d")
DISTRIBUTIONS = {
    "constant": ("value",),
    "uniform": ("low", "high"),
    "normal": ("mean", "std"),
    "truncnormal": ("mean", "std", "low", "high"),
}


@dataclass(frozen=True)
class Distribution:
    """A scalar distribution; ``draw(rng)`` returns one value."""

    kind: str
    params: tuple[float, ...]

    @classmethod
    def parse(cls, field_name: str, value: Any) -> Distribution:
        """From a number (constant) or a table ``{dist = ..., ...}``."""
        if isinstance(value, int | float) and not isinstance(value, bool):
            return cls("constant", (check_finite(field_name, value),))
        if not isinstance(value, Mapping):
            raise ConfigError(field_name, value, "a number or a table {dist = ..., ...}")
        table = dict(value)
        kind = check_name(f"{field_name}.dist", table.pop("dist", None), DISTRIBUTIONS)
        names = DISTRIBUTIONS[kind]
        for key in table:
            if key not in names:
                raise ConfigError(
                    f"{field_name}.{key}", table[key], f"a parameter of {kind}: " + ", ".join(names)
                )
        missing = [n for n in names if n not in table]
        if missing:
            raise ConfigError(f"{field_name}.{missing[0]}", None, f"a number (required by {kind})")
        params = tuple(check_finite(f"{field_name}.{n}", table[n]) for n in names)
        if kind in ("normal", "truncnormal") and params[1] < 0:
            raise ConfigError(f"{field_name}.std", params[1], ">= 0")
        if kind == "uniform" and params[0] > params[1]:
            raise ConfigError(f"{field_name}.low", params[0], f"<= high = {params[1]}")
        if kind == "truncnormal" and not params[2] < params[3]:
            raise ConfigError(f"{field_name}.low", params[2], f"< high = {params[3]}")
        return cls(kind, params)

    def draw(self, rng: np.random.Generator) -> float:
        """One draw (every distribution consumes exactly one uniform or normal variate)."""
        if self.kind == "constant":
            rng.random()  # keep the stream aligned whatever the distribution
            return self.params[0]
        if self.kind == "uniform":
            return float(self.params[0] + (self.params[1] - self.params[0]) * rng.random())
        if self.kind == "normal":
            return float(self.params[0] + self.params[1] * rng.standard_normal())
        mean, std, lo, hi = self.params
        from scipy.stats import truncnorm

        a, b = ((lo - mean) / std, (hi - mean) / std) if std > 0 else (-np.inf, np.inf)
        if std == 0:
            rng.random()
            return float(min(max(mean, lo), hi))
        return float(truncnorm.ppf(rng.random(), a, b, loc=mean, scale=std))

    def describe(self) -> str:
        """Short text, e.g. ``uniform(-0.3, 0.3)``."""
        return f"{self.kind}(" + ", ".join(f"{p:g}" for p in self.params) + ")"

    def support(self) -> tuple[float, float]:
        """The interval the draws fall in (a normal's: mean +- 8 std, beyond 1e-15)."""
        if self.kind == "constant":
            return self.params[0], self.params[0]
        if self.kind == "uniform":
            return self.params[0], self.params[1]
        if self.kind == "normal":
            mean, std = self.params
            return mean - NORMAL_REACH * std, mean + NORMAL_REACH * std
        return self.params[2], self.params[3]


NORMAL_REACH = 8.0
"""A normal distribution's draws are taken to lie within mean +- this many std."""

MAX_WIND_SPEED = 100.0
"""Largest mean wind or gust amplitude (m/s) a sweep may draw: a Mambo flies below 10 m/s."""

MAX_TOTAL_STEPS = 10**11
"""Default bound on a sweep's work, runs x controllers x RK4 steps (``sweep.max_steps``)."""

MAX_ROWS = 10**7
"""Largest results table (runs x controllers rows) a sweep may produce."""


@dataclass(frozen=True)
class ControllerEntry:
    """A controller of the sweep and its label."""

    name: str
    controller: Controller


@dataclass(frozen=True)
class WindSpec:
    """Wind settings; distributions are drawn per run."""

    drag_area: float = 0.008
    mean_speed: Distribution = field(default_factory=lambda: Distribution("constant", (0.0,)))
    direction: Distribution = field(default_factory=lambda: Distribution("constant", (0.0,)))
    turbulence: bool = False
    gust_amplitude: Distribution = field(default_factory=lambda: Distribution("constant", (0.0,)))
    gust_start: float = 10.0
    gust_duration: float = 2.0

    @property
    def active(self) -> bool:
        """True if any wind can be non-zero."""
        zero = Distribution("constant", (0.0,))
        return self.turbulence or self.mean_speed != zero or self.gust_amplitude != zero


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep."""

    name: str
    runs: int
    seed: int
    chunk_size: int
    controllers: tuple[ControllerEntry, ...]
    reference: Reference
    plant: PlantSettings
    settings: SimSettings
    uncertainty: tuple[tuple[str, Distribution], ...]
    initial_state: tuple[tuple[str, Distribution], ...]
    wind: WindSpec
    noise: tuple[tuple[str, float], ...]
    constraints: Constraints = PAPER_CONSTRAINTS
    convergence_tol: float = 0.05
    wind_enabled: bool = False
    source: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def nominal(self) -> VehicleParams:
        """The controllers' model (Table I)."""
        return MAMBO


def _int(field_name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(field_name, value, f"an integer >= {low}")
    return value


def _preset_key(table: Mapping[str, Any], prefix: str) -> str:
    """Which key names an entry's preset: ``preset``, or ``gain_set``, its old spelling
    (still read; not both)."""
    if "preset" in table and "gain_set" in table:
        raise ConfigError(
            f"{prefix}.gain_set", table["gain_set"], "absent beside preset (its old name)"
        )
    return "gain_set" if "gain_set" in table else "preset"


def _controller(i: int, table: Any) -> ControllerEntry:
    prefix = f"controllers[{i}]"
    if isinstance(table, str):
        table = {"type": table}
    if not isinstance(table, Mapping):
        raise ConfigError(prefix, table, "a controller name or a table with type = ...")
    t = dict(table)
    kind = t.pop("type", None)
    cls = registry.get(kind, field=f"{prefix}.type")
    name = t.pop("name", kind)
    if not isinstance(name, str) or not name or not name.isprintable() or len(name) > 64:
        raise ConfigError(
            f"{prefix}.name", name, "a non-empty printable string of <= 64 characters"
        )
    kwargs: dict[str, Any] = {}
    key = _preset_key(t, prefix)
    gain_set = t.pop(key, None)
    gains_table = t.pop("gains", None)
    if gains_table is not None and not isinstance(gains_table, Mapping):
        names = ", ".join(cls.gains_class().names())
        raise ConfigError(f"{prefix}.gains", gains_table, f"a table of gains ({names})")
    if gain_set is not None and not isinstance(gain_set, str):
        raise ConfigError(
            f"{prefix}.{key}", gain_set, "a preset name or a preset file (e.g. quadblf tune's)"
        )
    if isinstance(gain_set, str) and (gain_set.endswith(".toml") or "/" in gain_set):
        # a preset file, as simulate --gains FILE reads it (relative to the working folder)
        from ..config import load_preset_file

        base = load_preset_file(gain_set, cls, field=f"{prefix}.{key}")
        kwargs["gains"] = (
            cls.gains_class().from_dict(dict(gains_table), prefix=f"{prefix}.gains", base=base)
            if gains_table
            else base
        )
    else:
        kwargs["gains"] = registry.preset_gains(
            cls, gain_set, gains_table, prefix=f"{prefix}.gains", preset_field=f"{prefix}.{key}"
        )
    outer = t.pop("outer_loop", None)
    if outer is not None:
        if not isinstance(outer, Mapping):
            raise ConfigError(f"{prefix}.outer_loop", outer, "a table")
        from dataclasses import fields as dc_fields

        known = {f.name for f in dc_fields(OuterLoopSettings)}
        for k in outer:
            if k not in known:
                raise ConfigError(
                    f"{prefix}.outer_loop.{k}", outer[k], "one of " + ", ".join(sorted(known))
                )
        kwargs["outer"] = OuterLoopSettings(**outer)
    constraints = t.pop("constraints", None)
    if constraints is not None:
        if kind != "blf":
            raise ConfigError(
                f"{prefix}.constraints", constraints, "barriers only for a blf controller"
            )
        if not isinstance(constraints, Mapping):
            raise ConfigError(f"{prefix}.constraints", constraints, "a table of bounds per axis")
        kwargs["constraints"] = Constraints.from_dict(
            dict(constraints), prefix=f"{prefix}.constraints"
        )
    kwargs.update(cls.settings_from_dict(t, prefix=prefix))
    kwargs["nominal"] = MAMBO
    inner = kwargs.get("inner")
    if inner is not None:  # a filter's inner controller is designed on Table I too
        from dataclasses import replace

        kwargs["inner"] = replace(inner, nominal=MAMBO)
    return ControllerEntry(name, cls(**kwargs))


def check_rate(controller: Any, dt: float, field: str) -> None:
    """A host controller's rate against the scenario's step ``dt``, named ``field`` (as the
    sweep or tune file writes it); nothing for a compiled controller."""
    period = getattr(controller, "period", None)
    if period is not None:
        with fields_as_written({"rate": field}):
            period(dt)


def _check_rates(controllers: tuple[ControllerEntry, ...], settings: SimSettings) -> None:
    for i, entry in enumerate(controllers):
        check_rate(entry.controller, settings.dt, f"controllers[{i}].rate")


def parse_sweep(
    data: dict[str, Any], *, runs: int | None = None, seed: int | None = None, bands: int = 1
) -> SweepSpec:
    """Validate parsed TOML data (see the module docstring); CLI overrides win.

    ``bands``: how many sweeps of these runs will be made, counted against the work
    and memory bounds (certify makes two: inside and outside the barriers).
    """
    known = (
        "sweep",
        "controllers",
        "scenario",
        "uncertainty",
        "initial_state",
        "wind",
        "noise",
        "metrics",
    )
    for key, value in data.items():
        if key not in known:
            raise ConfigError(key, value, "a table among " + ", ".join(known))

    name, n_runs, n_seed, chunk, max_steps = _sweep_table(_table(data, "sweep"), runs, seed)
    controllers = _controllers(data)
    reference, plant, settings = _scenario(_table(data, "scenario"))
    _check_rates(controllers, settings)
    _check_work(n_runs, len(controllers), settings, max_steps, bands=bands)
    uncertainty = _uncertainty(_table(data, "uncertainty"))
    initial = _initial_state(_table(data, "initial_state"), settings)
    wind = _wind(_table(data, "wind"))
    noise = _noise(_table(data, "noise"))
    constraints, tol = _metrics(_table(data, "metrics"))
    return SweepSpec(
        name=name,
        runs=n_runs,
        seed=n_seed,
        chunk_size=chunk,
        controllers=controllers,
        reference=reference,
        plant=plant,
        settings=settings,
        uncertainty=uncertainty,
        initial_state=initial,
        wind=wind,
        noise=noise,
        constraints=constraints,
        convergence_tol=tol,
        wind_enabled="wind" in data,
        source=data,
    )


def _table(data: dict[str, Any], name: str) -> dict[str, Any]:
    """Table ``name`` of a sweep file (empty when absent)."""
    v = data.get(name, {})
    if not isinstance(v, Mapping):
        raise ConfigError(name, v, "a table")
    return dict(v)


def _sweep_table(
    sw: dict[str, Any], runs: int | None, seed: int | None
) -> tuple[str, int, int, int, int]:
    """``[sweep]``: name, runs, seed, chunk size and step budget (plugins loaded)."""
    for key in sw:
        if key not in ("name", "runs", "seed", "chunk_size", "plugins", "max_steps"):
            raise ConfigError(
                f"sweep.{key}", sw[key], "one of name, runs, seed, chunk_size, plugins, max_steps"
            )
    plugins = sw.get("plugins", [])
    if not isinstance(plugins, list):
        raise ConfigError("sweep.plugins", plugins, "a list of .py files or module names")
    for i, p in enumerate(plugins):
        load_plugin(p, field=f"sweep.plugins[{i}]")
    n_runs = _int("sweep.runs", runs if runs is not None else sw.get("runs", 100), 1)
    n_seed = _int("sweep.seed", seed if seed is not None else sw.get("seed", 0), 0)
    if n_seed >= 2**128:  # numpy's SeedSequence takes any size; JSON and Parquet do not
        raise ConfigError("sweep.seed", n_seed, "an integer in [0, 2^128)")
    chunk = _int("sweep.chunk_size", sw.get("chunk_size", 250), 1)
    max_steps = _int("sweep.max_steps", sw.get("max_steps", MAX_TOTAL_STEPS), 1)
    name = sw.get("name", "sweep")
    if not isinstance(name, str) or not name or not name.isprintable() or len(name) > 64:
        raise ConfigError("sweep.name", name, "a non-empty printable string of <= 64 characters")

    return name, n_runs, n_seed, chunk, max_steps


def _controllers(data: dict[str, Any]) -> tuple[ControllerEntry, ...]:
    """``controllers = [...]``: distinct entries."""
    ctrl_list = data.get("controllers", list(registry.paper_controllers()))
    if not isinstance(ctrl_list, list) or not ctrl_list:
        raise ConfigError("controllers", ctrl_list, "a non-empty list of controllers")
    controllers = tuple(_controller(i, c) for i, c in enumerate(ctrl_list))
    names = [c.name for c in controllers]
    if len(set(names)) != len(names):
        raise ConfigError(
            "controllers", names, "distinct names (set name = ... to tell them apart)"
        )

    return controllers


SCENARIO_FIELDS = {
    "reference.": "scenario.reference.",
    "simulation.": "scenario.",
    "plant.": "scenario.",
}
"""The names :class:`SimSettings`, :class:`PlantSettings` and the references give the
keys of ``[scenario]``, and the names the sweep file writes them as."""


def _scenario(sc: dict[str, Any]) -> tuple[Reference, PlantSettings, SimSettings]:
    """``[scenario]``: the reference, the plant and the integration settings."""
    allowed = (
        "duration",
        "dt",
        "controller_rate",
        "rotor_saturation",
        "motor_time_constant",
        "model",
        "reference",
    )
    for key in sc:
        if key not in allowed:
            raise ConfigError(f"scenario.{key}", sc[key], "one of " + ", ".join(allowed))
    ref_table = sc.get("reference", {"type": "paper"})
    if not isinstance(ref_table, Mapping):
        raise ConfigError("scenario.reference", ref_table, "a table with type = ...")
    # named as the sweep file writes them: [scenario] controller_rate, not simulation.*
    with fields_as_written(SCENARIO_FIELDS):
        reference = reference_from_dict(dict(ref_table))
        plant = PlantSettings(
            model=sc.get("model", "paper"),
            rotor_saturation=sc.get("rotor_saturation", False),
            motor_time_constant=sc.get("motor_time_constant", 0.0),
        )
        settings = SimSettings(
            duration=sc.get("duration", 30.0),
            dt=sc.get("dt", 1e-3),
            controller_rate=sc.get("controller_rate"),
        )
    return reference, plant, settings


RESULT_ROW_BYTES = 1200
"""Bytes a results row holds in memory at the peak: measured 600 B a row (73 columns,
pandas, ``memory_usage(deep=True)``), held twice while the chunks are concatenated."""


def _check_work(
    n_runs: int, n_controllers: int, settings: SimSettings, max_steps: int, *, bands: int = 1
) -> None:
    """Refuse a sweep over :data:`MAX_ROWS` rows, ``max_steps`` RK4 steps in all, or a
    results table this machine's memory cannot hold (:func:`quadblf.budget.check_memory`).

    ``bands``: how many sweeps of these runs are made (certify's inside and outside).

    Raises
    ------
    ConfigError
        Naming ``sweep.runs``, before anything is run.
    """
    from ..budget import check_memory

    rows = n_runs * n_controllers
    if rows > MAX_ROWS:
        raise ConfigError(
            "sweep.runs",
            n_runs,
            f"at most {MAX_ROWS:.3g} rows of results (runs x {n_controllers} controllers): "
            "split the sweep into several with different seeds",
        )
    work = float(rows) * bands * (settings.n_steps + 1)
    if work > max_steps:
        times = f" x {bands} bands" if bands > 1 else ""
        raise ConfigError(
            "sweep.runs",
            n_runs,
            f"at most sweep.max_steps = {max_steps:.3g} RK4 steps in all, but runs x "
            f"{n_controllers} controllers{times} x {settings.n_steps + 1} steps = {work:.3g}: "
            "fewer runs, a shorter scenario, or raise sweep.max_steps",
        )
    check_memory(
        "sweep.runs",
        n_runs,
        float(rows) * bands * RESULT_ROW_BYTES,
        what=f"a results table of {rows * bands:.3g} rows",
        fix="fewer runs, or split the sweep into several with different seeds",
    )


def _uncertainty(unc: dict[str, Any]) -> tuple[tuple[str, Distribution], ...]:
    """``[uncertainty]``: bounded relative errors of vehicle parameters."""
    uncertainty = []
    for key in sorted(unc):
        if key not in UNCERTAIN:
            raise ConfigError(
                f"uncertainty.{key}", unc[key], "a vehicle parameter among " + ", ".join(UNCERTAIN)
            )
        d = Distribution.parse(f"uncertainty.{key}", unc[key])
        if d.kind == "normal":
            raise ConfigError(
                f"uncertainty.{key}", d.describe(), "a bounded distribution (use truncnormal)"
            )
        lo = {"constant": 0, "uniform": 0, "truncnormal": 2}[d.kind]
        if d.params[lo] <= -1.0:
            raise ConfigError(
                f"uncertainty.{key}",
                unc[key],
                "relative errors > -1 (the parameter stays positive)",
            )
        uncertainty.append((key, d))

    return tuple(uncertainty)


def _initial_state(
    init: dict[str, Any], settings: SimSettings
) -> tuple[tuple[str, Distribution], ...]:
    """``[initial_state]``: distributions of initial states, inside the tilt limit."""
    initial = []
    for key in sorted(init):
        if key not in STATE_NAMES:
            raise ConfigError(
                f"initial_state.{key}", init[key], "a state among " + ", ".join(STATE_NAMES)
            )
        dist = Distribution.parse(f"initial_state.{key}", init[key])
        if key in ("phi", "theta"):
            first, last = dist.support()
            if max(abs(first), abs(last)) >= settings.tilt_limit:
                raise ConfigError(
                    f"initial_state.{key}",
                    dist.describe(),
                    f"draws within +-{settings.tilt_limit:.4g} rad, the tilt limit "
                    f"(a normal's mean +- {NORMAL_REACH:g} std)",
                )
        initial.append((key, dist))

    return tuple(initial)


def _wind(w: dict[str, Any]) -> WindSpec:
    """``[wind]``: drag, mean wind, turbulence and gust."""
    wallowed = (
        "drag_area",
        "mean_speed",
        "direction",
        "turbulence",
        "gust_amplitude",
        "gust_start",
        "gust_duration",
    )
    for key in w:
        if key not in wallowed:
            raise ConfigError(f"wind.{key}", w[key], "one of " + ", ".join(wallowed))
    turbulence = w.get("turbulence", False)
    if not isinstance(turbulence, bool):
        raise ConfigError("wind.turbulence", turbulence, "true or false")
    wind = WindSpec(
        drag_area=check_positive(
            "wind.drag_area", w.get("drag_area", 0.008), "m^2", allow_zero=True
        ),
        mean_speed=Distribution.parse("wind.mean_speed", w.get("mean_speed", 0.0)),
        direction=Distribution.parse("wind.direction", w.get("direction", 0.0)),
        turbulence=turbulence,
        gust_amplitude=Distribution.parse("wind.gust_amplitude", w.get("gust_amplitude", 0.0)),
        gust_start=check_positive(
            "wind.gust_start", w.get("gust_start", 10.0), "s", allow_zero=True
        ),
        gust_duration=check_positive("wind.gust_duration", w.get("gust_duration", 2.0), "s"),
    )
    for d, fname in ((wind.mean_speed, "mean_speed"), (wind.gust_amplitude, "gust_amplitude")):
        lows = {"constant": 0, "uniform": 0, "truncnormal": 2}
        if d.kind in lows and d.params[lows[d.kind]] < 0:
            raise ConfigError(f"wind.{fname}", d.describe(), "non-negative speeds (m/s)")
        if d.kind == "normal":
            raise ConfigError(
                f"wind.{fname}", d.describe(), "a non-negative distribution (not normal)"
            )
        if d.support()[1] > MAX_WIND_SPEED:
            raise ConfigError(
                f"wind.{fname}", d.describe(), f"speeds of at most {MAX_WIND_SPEED:g} m/s"
            )

    return wind


def _noise(nz: dict[str, Any]) -> tuple[tuple[str, float], ...]:
    """``[noise]``: standard deviations of the measurement noise per state."""
    noise = []
    for key in sorted(nz):
        if key not in STATE_NAMES:
            raise ConfigError(f"noise.{key}", nz[key], "a state among " + ", ".join(STATE_NAMES))
        noise.append((key, check_positive(f"noise.{key}", nz[key], allow_zero=True)))

    return tuple(noise)


def _metrics(mt: dict[str, Any]) -> tuple[Constraints, float]:
    """``[metrics]``: the bounds violations are counted against, the convergence tolerance."""
    for key in mt:
        if key not in ("convergence_tol", "constraints"):
            raise ConfigError(f"metrics.{key}", mt[key], "one of convergence_tol, constraints")
    cons = mt.get("constraints", {})
    if not isinstance(cons, Mapping):
        raise ConfigError("metrics.constraints", cons, "a table of bounds per axis")
    constraints = (
        Constraints.from_dict(dict(cons), prefix="metrics.constraints")
        if cons
        else PAPER_CONSTRAINTS
    )
    tol = check_positive("metrics.convergence_tol", mt.get("convergence_tol", 0.05), "m")
    if not math.isfinite(tol):
        raise ConfigError("metrics.convergence_tol", tol, "a finite number")
    return constraints, tol


def load_sweep(path: str | Path, *, runs: int | None = None, seed: int | None = None) -> SweepSpec:
    """Read and validate a sweep file (``ConfigError`` with one line on any problem)."""
    from ..config import read_toml

    return parse_sweep(read_toml(path, field="sweep"), runs=runs, seed=seed)
