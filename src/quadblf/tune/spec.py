"""Tune specification: what a ``TUNE.toml`` file may say, validated with one-line errors.

A tune file (``examples/tune_blf_mambo.toml`` is a commented one)::

    [tune]
    name = "blf-mambo"
    controllers = ["blf"]     # tuned one after the other, each with the same budget
    optimizer = "cma"         # "cma" (CMA-ES, the cma package) or "de" (SciPy's
                              # differential_evolution)
    budget = 480              # candidate evaluations per controller (--budget), rounded
                              # down to whole generations
    population = 12           # candidates per generation (one batch call each)
    seed = 1                  # --seed
    sigma0 = 0.15             # CMA-ES: first step, as a fraction of each gain's search range
    runs = 8                  # mismatch draws per reference (every candidate sees the same)

    [controllers.blf]         # per controller (optional): where it starts and what is searched
    preset = "mambo"          # the preset it starts from (default: the controller's default
                              # preset; ``start``: its old name)
    range = 10.0              # default bounds [start / range, start * range]
    tune = ["k1", "k2"]       # the gains searched (default: all); the others stay at start
    bounds = { k1 = [100.0, 3000.0] }   # explicit bounds of single gains
    settings = { constraints = { z = [-1.5, 0.25] } }  # the controller's own settings,
                              # as in a sweep's [[controllers]] entry

    [objective]
    rmse = { x = 1.0, y = 1.0, z = 1.0 }   # weights of the RMSE per axis (m; angles in deg)
    effort = 0.0              # weight of the control effort, integral of ||u||^2 dt (N^2 s)
    saturation = 0.0          # weight of the fraction of samples with a rotor out of range
    statistic = "mean"        # over the runs: "mean" or "quantile"
    quantile = 0.9            # with statistic = "quantile"

    [scenario]                # a sweep's [scenario] (quadblf.sweep.spec), with a list of
    references = [{ type = "paper" }, { type = "circle" }]   # references instead of one
    duration = 30.0
    rotor_saturation = true
    controller_rate = 200.0

    [uncertainty]             # and a sweep's [uncertainty], [initial_state], [wind], [noise],
    m = { dist = "uniform", low = -0.2, high = 0.2 }          # [metrics] tables, unchanged

    [validation]              # held-out scenarios: references and draws never seen in tuning
    references = [{ type = "helix" }, { type = "lemniscate" }, { type = "step" }]
    runs = 16
    seed = 1001               # must differ from tune.seed (fresh draws)

Every key is checked before anything runs: unknown keys, values of the wrong
type or outside their range raise :class:`~quadblf.errors.ConfigError` naming
the dotted key.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._names import TABLE_AXES
from ..control import Controller, registry
from ..errors import (
    ConfigError,
    check_choice,
    check_finite,
    check_int,
    check_range,
    fields_as_written,
)
from ..files import to_jsonable
from ..sweep.spec import MAX_TOTAL_STEPS, SweepSpec, _controller, check_rate, parse_sweep

__all__ = [
    "TuneSpec",
    "ControllerSearch",
    "Objective",
    "load_tune",
    "parse_tune",
    "OPTIMIZERS",
    "SWEEP_TABLES",
]

OPTIMIZERS = ("cma", "de")
SWEEP_TABLES = ("uncertainty", "initial_state", "wind", "noise", "metrics")
"""Tables of a tune file that are a sweep's, passed on unchanged."""
STATISTICS = ("mean", "quantile")
MAX_SEED = 2**31 - 1
"""Largest seed (CMA-ES seeds NumPy's legacy generator, which takes 32-bit seeds)."""
MAX_BUDGET = 10**6
GAIN_BOUNDS = (1e-12, 1e12)
"""Where a searched gain's bounds must lie (``controllers.NAME.bounds``, and the bounds a
``range`` gives): beyond them the optimisers' log-space steps overflow (a bound of 1e300
gives ``inf`` gains) and no controller of this package has a preset (1e-5 to 3e3)."""
MAX_GENERATION_RUNS = 10**5
"""Largest generation, ``tune.population x tune.runs x references`` runs (and the
validation's 2 x ``validation.runs`` x references): a generation is one batch call that
holds all its runs, their inputs and metrics, in memory at once."""
MAX_GENERATION_STEPS = MAX_TOTAL_STEPS
"""Largest generation's work, its runs x RK4 steps (a sweep's default ``sweep.max_steps``)."""


@dataclass(frozen=True)
class ControllerSearch:
    """What is searched for one controller: its start, the gains searched and their bounds.

    Attributes
    ----------
    name : str
        Registered controller name.
    start_preset : str
        The preset the search starts from (and the validation compares with).
    base : Controller
        The controller with the start gains and its own settings.
    names : tuple of str
        The searched gains, in the gains type's order.
    low, high : (d,) arrays
        Their bounds.
    log : (d,) bool array
        Searched in log space (positive bounds) or linearly (a gain that may be zero).
    """

    name: str
    start_preset: str
    base: Controller
    names: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray
    log: np.ndarray

    @property
    def dim(self) -> int:
        """Number of searched gains."""
        return len(self.names)

    def start_gains(self) -> dict[str, float]:
        """All gains of the start preset, by name."""
        gains: Any = self.base.gains  # type: ignore[attr-defined]  # every controller has one
        return dict(gains.to_dict())

    def to_unit(self, gains: Mapping[str, float]) -> np.ndarray:
        """Searched gains -> the unit cube the optimisers work in (log or linear in bounds)."""
        v = np.array([float(gains[n]) for n in self.names])
        lo, hi = self.low, self.high
        u = (v - lo) / (hi - lo)
        lg = self.log
        u[lg] = np.log(v[lg] / lo[lg]) / np.log(hi[lg] / lo[lg])
        return np.clip(u, 0.0, 1.0)

    def from_unit(self, u: np.ndarray) -> dict[str, float]:
        """A point of the unit cube -> every gain of the controller (the others at start)."""
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        lo, hi, lg = self.low, self.high, self.log
        v = lo + u * (hi - lo)
        v[lg] = lo[lg] * (hi[lg] / lo[lg]) ** u[lg]
        gains = self.start_gains()
        gains.update({n: float(x) for n, x in zip(self.names, v, strict=True)})
        return gains

    def controller(self, gains: Mapping[str, float]) -> Controller:
        """The base controller with ``gains`` (checked by its gains type)."""
        from dataclasses import replace

        cls = type(self.base)
        g = cls.gains_class().from_dict(dict(gains), prefix=f"{self.name}.gains")
        changes: dict[str, Any] = {"gains": g}
        return replace(self.base, **changes)


@dataclass(frozen=True)
class Objective:
    """Per-run score ``sum_a w_a rmse_a + w_e effort + w_s saturation``, and its statistic."""

    rmse: tuple[tuple[str, float], ...]
    effort: float = 0.0
    saturation: float = 0.0
    statistic: str = "mean"
    quantile: float = 0.9

    def describe(self) -> str:
        """Short text of the objective, e.g. ``mean of 1 rmse_x + 1 rmse_z``."""
        terms = [f"{w:g} rmse_{a}" for a, w in self.rmse if w]
        if self.effort:
            terms.append(f"{self.effort:g} effort")
        if self.saturation:
            terms.append(f"{self.saturation:g} saturation")
        stat = "mean" if self.statistic == "mean" else f"{self.quantile:g}-quantile"
        return f"{stat} over runs of " + " + ".join(terms)


@dataclass(frozen=True)
class TuneSpec:
    """A validated tune file."""

    name: str
    optimizer: str
    budget: int
    population: int
    seed: int
    sigma0: float
    runs: int
    searches: tuple[ControllerSearch, ...]
    objective: Objective
    scenarios: tuple[SweepSpec, ...]
    """The tuning scenarios, one per reference; the same draws (``seed``) for each."""
    validation: tuple[SweepSpec, ...]
    """The held-out scenarios (``validation.seed``)."""
    source: dict[str, Any] = field(default_factory=dict, compare=False)
    """The parsed file with the CLI's overrides applied (what a Dask worker receives)."""

    @property
    def generations(self) -> int:
        """Generations per controller: ``budget // population`` (whole generations only)."""
        return self.budget // self.population

    def search(self, name: str) -> ControllerSearch:
        """The search of controller ``name``."""
        for s in self.searches:
            if s.name == name:
                return s
        raise ConfigError("controller", name, "one of " + ", ".join(s.name for s in self.searches))

    def fingerprint(self, controller: str) -> str:
        """Hash of everything that determines one controller's tuning (file, overrides)."""
        src = copy.deepcopy(self.source)
        src.pop("validation", None)  # held-out scenarios do not change the search
        src["tune"]["controllers"] = [controller]
        blob = json.dumps(to_jsonable(src), sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _table(data: Mapping[str, Any], key: str, prefix: str = "") -> dict[str, Any]:
    v = data.get(key, {})
    if not isinstance(v, Mapping):
        raise ConfigError(prefix + key, v, "a table")
    return dict(v)


def _known(table: Mapping[str, Any], prefix: str, keys: tuple[str, ...]) -> None:
    for k in table:
        if k not in keys:
            raise ConfigError(f"{prefix}.{k}", table[k], "one of " + ", ".join(keys))


def _references(value: Any, field_name: str) -> list[dict[str, Any]]:
    if not isinstance(value, list) or not value:
        raise ConfigError(field_name, value, "a non-empty list of reference tables {type = ...}")
    out = []
    for i, r in enumerate(value):
        if isinstance(r, str):
            r = {"type": r}
        if not isinstance(r, Mapping):
            raise ConfigError(f"{field_name}[{i}]", r, "a reference table {type = ...}")
        out.append(dict(r))
    return out


def _search(name: str, table: dict[str, Any], prefix: str) -> ControllerSearch:
    _known(table, prefix, ("preset", "start", "range", "tune", "bounds", "settings"))
    cls = registry.get(name, field=prefix)
    if "preset" in table and "start" in table:
        raise ConfigError(f"{prefix}.start", table["start"], "absent beside preset (its old name)")
    key = "start" if "start" in table else "preset"
    start = table.get(key, cls.default_preset)
    if not isinstance(start, str) or start not in cls.presets:
        raise ConfigError(
            f"{prefix}.{key}",
            start,
            f"a {name} preset: " + (", ".join(cls.presets) or "none (it has no presets)"),
        )
    settings = _table(table, "settings", prefix + ".")
    for k in ("type", "name", "preset", "gain_set", "gains"):
        if k in settings:
            raise ConfigError(f"{prefix}.settings.{k}", settings[k], "a setting of the controller")
    # named as the tune file writes them: controllers.cbf.settings.inner, not controllers[0]
    with fields_as_written(
        {"controllers[0].preset": f"{prefix}.{key}", "controllers[0].": f"{prefix}.settings."}
    ):
        entry = _controller(0, {"type": name, "preset": start, **settings})
    base = entry.controller
    gains_cls = cls.gains_class()
    all_names = gains_cls.names()
    start_values = base.gains.to_dict()  # type: ignore[attr-defined]
    tune = table.get("tune", "all")
    if tune == "all":
        names = all_names
    else:
        if not isinstance(tune, list) or not tune or not all(isinstance(t, str) for t in tune):
            raise ConfigError(f"{prefix}.tune", tune, '"all" or a non-empty list of gain names')
        for t in tune:
            if t not in all_names:
                raise ConfigError(f"{prefix}.tune", t, "gains among " + ", ".join(all_names))
        if len(set(tune)) != len(tune):
            raise ConfigError(f"{prefix}.tune", tune, "distinct gain names")
        names = tuple(n for n in all_names if n in tune)
    rng = check_range(f"{prefix}.range", table.get("range", 10.0), 1.0, 1e6, low_open=True)
    bounds = _table(table, "bounds", prefix + ".")
    for k in bounds:
        if k not in names:
            raise ConfigError(
                f"{prefix}.bounds.{k}", bounds[k], "a searched gain: " + ", ".join(names)
            )
    low, high, log = [], [], []
    for n in names:
        field_name = f"{prefix}.bounds.{n}"
        may_be_zero = n in gains_cls.nonnegative
        if n in bounds:
            b = bounds[n]
            if not isinstance(b, list) or len(b) != 2:
                raise ConfigError(field_name, b, "[low, high]")
            lo, hi = (check_finite(field_name, v) for v in b)
            if not (lo >= 0.0 if may_be_zero else lo > 0.0):
                raise ConfigError(
                    field_name, b, "a low bound " + (">= 0" if may_be_zero else "> 0")
                )
            if not hi > lo:
                raise ConfigError(field_name, b, "low < high")
        else:
            s = start_values[n]
            if s == 0.0:
                raise ConfigError(
                    field_name, None, f"explicit bounds (the start value of {n} is 0)"
                )
            lo, hi = s / rng, s * rng
        g_lo, g_hi = GAIN_BOUNDS
        if not ((lo == 0.0 and may_be_zero) or lo >= g_lo) or hi > g_hi:
            raise ConfigError(
                field_name,
                [lo, hi],
                f"bounds within [{g_lo:g}, {g_hi:g}]"
                + (" (or a low bound of 0)" if may_be_zero else "")
                + (
                    f" (range = {rng:g} around the start value {start_values[n]:g})"
                    if n not in bounds
                    else ""
                ),
            )
        sv = start_values[n]
        if not lo <= sv <= hi:
            raise ConfigError(field_name, [lo, hi], f"bounds around the start value {sv:g}")
        low.append(lo)
        high.append(hi)
        log.append(lo > 0.0)
    return ControllerSearch(
        name=name,
        start_preset=start,
        base=base,
        names=names,
        low=np.array(low),
        high=np.array(high),
        log=np.array(log, dtype=bool),
    )


def _scenarios(
    data: Mapping[str, Any],
    scenario: dict[str, Any],
    references: list[dict[str, Any]],
    runs: int,
    seed: int,
    name: str,
    where: str = "scenario",
) -> tuple[SweepSpec, ...]:
    """One sweep spec per reference: the same scenario, draws and bounds otherwise.

    ``where``: the table of the tune file that lists ``references`` (an error in
    the i-th is reported as ``where.references[i].KEY``, as the file writes it).
    """
    out = []
    for i, ref in enumerate(references):
        src: dict[str, Any] = {
            "sweep": {"name": name, "runs": runs, "seed": seed},
            "controllers": ["backstepping"],  # the candidates replace it
            "scenario": {**scenario, "reference": ref},
        }
        for t in SWEEP_TABLES:
            if t in data:
                src[t] = data[t]
        with fields_as_written({"scenario.reference.": f"{where}.references[{i}]."}):
            out.append(parse_sweep(src))
    return tuple(out)


def parse_tune(
    data: dict[str, Any],
    *,
    controller: str | None = None,
    budget: int | None = None,
    seed: int | None = None,
) -> TuneSpec:
    """Validate parsed TOML data (see the module docstring); CLI overrides win.

    Parameters
    ----------
    data : dict
        The parsed file.
    controller : str, optional
        ``--controller``: tune only this one (it need not be listed in the file).
    budget, seed : int, optional
        ``--budget``, ``--seed``.

    Raises
    ------
    ConfigError
        Naming the dotted key, for anything a tune file may not say.
    """
    known = ("tune", "controllers", "objective", "scenario", "validation", *SWEEP_TABLES)
    for key, value in data.items():
        if key not in known:
            raise ConfigError(key, value, "a table among " + ", ".join(known))
    source = copy.deepcopy(data)
    tn = _table(data, "tune")
    _known(
        tn,
        "tune",
        ("name", "controllers", "optimizer", "budget", "population", "seed", "sigma0", "runs"),
    )
    name = tn.get("name", "tune")
    if not isinstance(name, str) or not name or not name.isprintable() or len(name) > 64:
        raise ConfigError("tune.name", name, "a non-empty printable string of <= 64 characters")
    names = tn.get("controllers", ["blf"])
    if controller is not None:
        names = [controller]
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, list) or not names:
        raise ConfigError("tune.controllers", names, "a non-empty list of controller names")
    for i, n in enumerate(names):
        where = f"tune.controllers[{i}]" if controller is None else "--controller"
        registry.get(n, field=where)
    if len(set(names)) != len(names):
        raise ConfigError("tune.controllers", names, "distinct controller names")
    optimizer = check_choice("tune.optimizer", tn.get("optimizer", "cma"), OPTIMIZERS)
    n_budget = check_int(
        "--budget" if budget is not None else "tune.budget",
        budget if budget is not None else tn.get("budget", 480),
        1,
        MAX_BUDGET,
    )
    population = check_int("tune.population", tn.get("population", 12), 5, 10_000)
    if population > n_budget:
        raise ConfigError("tune.population", population, f"at most the budget ({n_budget})")
    n_seed = check_int(
        "--seed" if seed is not None else "tune.seed",
        seed if seed is not None else tn.get("seed", 0),
        0,
        MAX_SEED,
    )
    sigma0 = check_range("tune.sigma0", tn.get("sigma0", 0.15), 0.0, 1.0, low_open=True)
    runs = check_int("tune.runs", tn.get("runs", 8), 1, 100_000)
    tn.update(controllers=names, budget=n_budget, seed=n_seed)
    source["tune"] = tn

    ct = _table(data, "controllers")
    for k in ct:
        if k not in names:
            raise ConfigError(
                f"controllers.{k}", ct[k], "a table for a tuned controller: " + ", ".join(names)
            )
    searches = tuple(_search(n, _table(ct, n, "controllers."), f"controllers.{n}") for n in names)

    objective = _objective(_table(data, "objective"))

    sc = _table(data, "scenario")
    if "reference" in sc:
        raise ConfigError("scenario.reference", sc["reference"], "references = [...] (a list)")
    refs = _references(sc.pop("references", [{"type": "paper"}]), "scenario.references")
    _check_generation("tune.runs", runs, population, len(refs), "population x runs x references")
    scenarios = _scenarios(data, sc, refs, runs, n_seed, name)
    _check_generation_steps("tune.runs", runs, population, scenarios)
    for search in searches:  # a host controller's rate against the scenario's step
        where = f"controllers.{search.name}.settings.rate"
        check_rate(search.base, scenarios[0].settings.dt, where)

    validation = _validation(data, sc, _table(data, "validation"), scenarios, n_seed, name)
    return TuneSpec(
        name=name,
        optimizer=optimizer,
        budget=n_budget,
        population=population,
        seed=n_seed,
        sigma0=sigma0,
        runs=runs,
        searches=searches,
        objective=objective,
        scenarios=scenarios,
        validation=validation,
        source=source,
    )


def _check_generation(field_name: str, runs: int, candidates: int, n_refs: int, what: str) -> None:
    """Refuse, before any scenario is built, a generation over :data:`MAX_GENERATION_RUNS`."""
    total = candidates * runs * n_refs
    if total > MAX_GENERATION_RUNS:
        raise ConfigError(
            field_name,
            runs,
            f"at most {MAX_GENERATION_RUNS:.3g} runs per generation ({what}), but "
            f"{candidates} x {runs} x {n_refs} = {total:.3g}: fewer runs, candidates or references",
        )


def _check_generation_steps(
    field_name: str, runs: int, candidates: int, specs: tuple[SweepSpec, ...]
) -> None:
    """Refuse a generation over :data:`MAX_GENERATION_STEPS` RK4 steps."""
    work = float(candidates) * runs * sum(sp.settings.n_steps + 1 for sp in specs)
    if work > MAX_GENERATION_STEPS:
        raise ConfigError(
            field_name,
            runs,
            f"at most {MAX_GENERATION_STEPS:.3g} RK4 steps per generation, but {candidates} "
            f"candidates x {runs} runs x the references' steps = {work:.3g}: fewer runs or "
            "candidates, or a shorter scenario",
        )


def _objective(ob: dict[str, Any]) -> Objective:
    """``[objective]``: RMSE weights per axis, effort and saturation weights, statistic."""
    _known(ob, "objective", ("rmse", "effort", "saturation", "statistic", "quantile"))
    rm = _table(ob, "rmse", "objective.")
    for k in rm:
        if k not in TABLE_AXES:
            raise ConfigError(
                f"objective.rmse.{k}", rm[k], "an axis among " + ", ".join(TABLE_AXES)
            )
    weights = {a: 0.0 for a in TABLE_AXES}
    weights.update({"x": 1.0, "y": 1.0, "z": 1.0} if not rm else {})
    for k, v in rm.items():
        weights[k] = check_range(f"objective.rmse.{k}", v, 0.0, math.inf, high_open=True)
    effort = check_range("objective.effort", ob.get("effort", 0.0), 0.0, math.inf, high_open=True)
    saturation = check_range(
        "objective.saturation", ob.get("saturation", 0.0), 0.0, math.inf, high_open=True
    )
    if not any(weights.values()) and effort == 0.0 and saturation == 0.0:
        raise ConfigError("objective", ob, "at least one positive weight")
    statistic = check_choice("objective.statistic", ob.get("statistic", "mean"), STATISTICS)
    quantile = check_range("objective.quantile", ob.get("quantile", 0.9), 0.0, 1.0)
    objective = Objective(
        rmse=tuple((a, weights[a]) for a in TABLE_AXES),
        effort=effort,
        saturation=saturation,
        statistic=statistic,
        quantile=quantile,
    )
    return objective


def _validation(
    data: dict[str, Any],
    sc: dict[str, Any],
    va: dict[str, Any],
    scenarios: tuple[SweepSpec, ...],
    n_seed: int,
    name: str,
) -> tuple[SweepSpec, ...]:
    """``[validation]``: held-out references and fresh draws."""
    _known(va, "validation", ("references", "runs", "seed"))
    vrefs = _references(
        va.get("references", [{"type": "helix"}, {"type": "lemniscate"}, {"type": "step"}]),
        "validation.references",
    )
    vruns = check_int("validation.runs", va.get("runs", 16), 1, 100_000)
    vseed = check_int("validation.seed", va.get("seed", n_seed + 1000), 0, 2**63)
    if vseed == n_seed:
        raise ConfigError(
            "validation.seed", vseed, f"a seed other than tune.seed = {n_seed} (fresh draws)"
        )
    _check_generation("validation.runs", vruns, 2, len(vrefs), "2 gain sets x runs x references")
    validation = _scenarios(data, sc, vrefs, vruns, vseed, name, "validation")
    _check_generation_steps("validation.runs", vruns, 2, validation)
    tuned = {s.reference for s in scenarios}
    for i, v in enumerate(validation):
        if v.reference in tuned:
            raise ConfigError(
                f"validation.references[{i}]",
                vrefs[i],
                "a reference the tuning does not use (held out)",
            )
    return validation


def load_tune(
    path: str | Path,
    *,
    controller: str | None = None,
    budget: int | None = None,
    seed: int | None = None,
) -> TuneSpec:
    """Read and validate a tune file (``ConfigError`` with one line on any problem)."""
    from ..config import read_toml

    return parse_tune(
        read_toml(path, field="tune"), controller=controller, budget=budget, seed=seed
    )
