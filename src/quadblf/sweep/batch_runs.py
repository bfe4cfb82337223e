"""From a sweep's draws to batch simulations and their per-run metrics.

One controller's runs of a chunk go through :func:`quadblf.sim.batch.simulate_arrays`
(the compiled batch kernel, parallel over this machine's cores); the wind
series are sampled here from each run's drawn wind speed, direction, gust and
turbulence seed, and the measurement noise uses each run's drawn noise seed.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from .. import _layout as L
from .._names import STATE_NAMES, TABLE_AXES
from ..control import Controller
from ..control.host import HostController
from ..errors import ConfigError
from ..model.disturbances import WIND_DT, wind_series
from ..model.dynamics import PlantSettings
from ..model.parameters import MAMBO
from ..results.status import Status
from ..results.table import missing_row, summary_row, sweep_columns
from ..sim.batch import BatchInputs, Run, pack_runs, simulate_arrays, simulate_host_runs
from .spec import ControllerEntry, SweepSpec

__all__ = ["metrics_for_runs", "metrics_for_scenarios", "METRIC_COLUMNS", "BACKENDS"]

AXES = TABLE_AXES  # the order of the tables
METRIC_COLUMNS = sweep_columns(AXES)
"""The metric columns of a sweep's rows (:func:`quadblf.results.table.sweep_columns`)."""


def _row(s: dict[str, Any]) -> dict[str, Any]:
    """A results row from a metrics dictionary in :func:`quadblf.results.metrics.summary` form."""
    return summary_row(s, AXES)


def _refused(axis: str) -> dict[str, Any]:
    """A BLF run whose initial error lies outside a barrier: refused, recorded as such."""
    return missing_row(AXES, status=Status.REFUSED_START.value, t_end=0.0, event_quantity=axis)


def _plant(spec: SweepSpec, draw: dict[str, Any]) -> PlantSettings:
    p = spec.plant
    return PlantSettings(
        model=p.model,
        rotor_saturation=p.rotor_saturation,
        motor_time_constant=p.motor_time_constant,
        drag_area=spec.wind.drag_area if spec.wind_enabled else 0.0,
        noise_std=dict(spec.noise),
        noise_seed=int(draw["noise_seed"]) % 2**52,
    )


def _wind(spec: SweepSpec, draw: dict[str, Any]) -> np.ndarray:
    w = spec.wind
    return wind_series(
        spec.settings.duration,
        mean_speed=draw["wind_speed"],
        direction=draw["wind_direction"],
        turbulence=w.turbulence,
        gust_amplitude=draw["gust_amplitude"],
        gust_start=w.gust_start,
        gust_duration=w.gust_duration,
        seed=int(draw["wind_seed"]),
    )


def _run_wind(series: np.ndarray | None, d: int, plant: PlantSettings | None) -> np.ndarray | None:
    """Draw ``d``'s wind series of a scenario (None in still air or without drag, where a
    compiled run's wind does nothing either)."""
    if series is None or plant is None or plant.drag_area <= 0.0:
        return None
    return series[d]


def chunk_winds(spec: SweepSpec, draws: Sequence[dict[str, Any]]) -> np.ndarray | None:
    """The wind series of a chunk's runs, ``(len(draws), n_w, 3)``; None in still air."""
    if not spec.wind.active:
        return None
    return np.stack([_wind(spec, d) for d in draws])


def metrics_for_runs(
    spec: SweepSpec,
    entry: ControllerEntry,
    indices: Sequence[int],
    draws: Sequence[dict[str, Any]],
    *,
    threads: int | None = None,
    winds: np.ndarray | None = None,
    backend: str = "cpu",
) -> pd.DataFrame:
    """Simulate ``entry``'s controller on the drawn plants, winds and noises; one row per run.

    ``winds``: the runs' wind series ``(len(draws), n_w, 3)`` from :func:`chunk_winds`
    (sampled once per chunk and shared by the controllers); computed here if None.
    ``backend``: where the batch runs (:func:`quadblf.sim.batch.simulate_arrays`).
    """
    out = metrics_for_scenarios(
        [spec], [entry.controller], draws, threads=threads, winds=[winds], backend=backend
    )
    return out[0][0]


BACKENDS = ("cpu", "cuda")
"""Batch backends :func:`metrics_for_scenarios` accepts (``quadblf tune --backend``; see
:func:`quadblf.sim.batch.simulate_arrays`, which says in one line what a machine without a GPU
lacks)."""


def _host_rows(
    base: SweepSpec,
    runs: list[Run],
    keys: list[tuple[int, int, int]],
    on_host: list[int],
    series: list[np.ndarray | None],
    threads: int | None,
    backend: str,
) -> list[dict[str, Any]]:
    """The rows of the host-controller runs ``on_host``, each in its draw's wind."""
    batch = simulate_host_runs(
        [runs[j] for j in on_host],
        winds=[_run_wind(series[keys[j][1]], keys[j][2], runs[j].plant) for j in on_host],
        settings=base.settings,
        tol=base.convergence_tol,
        threads=threads,
        constraints=base.constraints,
        backend=backend,
    )
    return [_row(batch.metrics(k)) for k in range(len(on_host))]


def metrics_for_scenarios(
    specs: Sequence[SweepSpec],
    controllers: Sequence[Controller],
    draws: Sequence[dict[str, Any]],
    *,
    threads: int | None = None,
    winds: Sequence[np.ndarray | None] | None = None,
    backend: str = "cpu",
) -> list[list[pd.DataFrame]]:
    """Every controller on every scenario's drawn runs, in one batch call.

    Parameters
    ----------
    specs : sequence of SweepSpec
        Scenarios that differ at most in their reference (the integration
        settings and constraint bounds of ``specs[0]`` serve every run).
    controllers : sequence of Controller
        E.g. the candidates of one generation of ``quadblf tune``.
    draws : sequence of dict
        :func:`~quadblf.sweep.run.draw_run` of each run: the same draws for
        every scenario and controller (common random numbers).
    threads : int, optional
        Compiled-kernel threads; results do not depend on it.
    winds : sequence, optional
        Per scenario, the runs' wind series from :func:`chunk_winds` (computed
        here where None).
    backend : str
        The batch backend of :func:`quadblf.sim.batch.simulate_arrays`: ``"cpu"``
        (this machine's cores) or ``"cuda"`` (one GPU thread per run).

    Returns
    -------
    list of list of DataFrame
        ``out[c][s]``: controller ``c`` on scenario ``s``, one row per draw.
    """
    if backend not in BACKENDS:
        raise ConfigError("backend", backend, "one of " + ", ".join(BACKENDS))
    if not specs:
        raise ConfigError("specs", specs, "at least one scenario")
    base = specs[0]
    for k, sp in enumerate(specs[1:], start=1):
        if sp.settings != base.settings or sp.constraints != base.constraints:
            raise ConfigError(
                f"specs[{k}]", sp.name, "the integration settings and bounds of specs[0]"
            )
    series: list[np.ndarray | None] = list(winds) if winds is not None else [None] * len(specs)
    for k, sp in enumerate(specs):
        if series[k] is None and sp.wind.active:
            series[k] = chunk_winds(sp, draws)
    runs = []
    keys = []  # (controller, scenario, draw) of each run
    for c, controller in enumerate(controllers):
        for s, sp in enumerate(specs):
            for d, draw in enumerate(draws):
                rel = {k[4:]: v for k, v in draw.items() if k.startswith("unc_")}
                x0 = np.zeros(len(STATE_NAMES))
                for name, _ in sp.initial_state:
                    x0[STATE_NAMES.index(name)] = draw[f"x0_{name}"]
                runs.append(
                    Run(controller, sp.reference, MAMBO.with_errors(**rel), _plant(sp, draw), x0)
                )
                keys.append((c, s, d))
    rows: list[dict[str, Any] | None] = [None] * len(runs)
    on_host = [j for j, r in enumerate(runs) if isinstance(r.controller, HostController)]
    if on_host:
        host_rows = _host_rows(base, runs, keys, on_host, series, threads, backend)
        for j, row in zip(on_host, host_rows, strict=True):
            rows[j] = row
    host_set = set(on_host)
    todo = [j for j in range(len(runs)) if j not in host_set]
    while todo:  # a BLF start outside a barrier is a row of its own, not a failed chunk
        try:
            packed = pack_runs([runs[j] for j in todo], constraints=base.constraints)
            break
        except ConfigError as exc:
            m = re.match(r"runs\[(\d+)\]\.x0\.(\w+)", exc.field)
            if m is None:
                raise
            j = todo.pop(int(m.group(1)))
            rows[j] = _refused(m.group(2))
    if todo:
        P = packed.P.copy()
        wind = None
        wind_index = None
        if any(sp.wind.active for sp in specs):
            n_w = max(w.shape[1] for w in series if w is not None)
            still = np.zeros((len(draws), n_w, 3))
            # one series per (scenario, draw), shared by the controllers
            wind = np.ascontiguousarray(np.concatenate([still if w is None else w for w in series]))
            wind_index = np.array([keys[j][1] * len(draws) + keys[j][2] for j in todo])
            active = np.array([specs[keys[j][1]].wind.active for j in todo])
            P[active, L.P_WDT] = WIND_DT
        inputs = BatchInputs(
            P=P,
            C=packed.C,
            R=packed.R,
            y0=packed.y0,
            bounds=packed.bounds,
            wind=wind,
            wind_index=wind_index,
        )
        # the one call of the batch backend (backend="cuda" is wired here)
        batch = simulate_arrays(
            inputs,
            settings=base.settings,
            tol=base.convergence_tol,
            threads=threads,
            backend=backend,
        )
        for k, j in enumerate(todo):
            rows[j] = _row(batch.metrics(k))
    out: list[list[pd.DataFrame]] = []
    n_d = len(draws)
    for c in range(len(controllers)):
        per = []
        for s in range(len(specs)):
            first = (c * len(specs) + s) * n_d
            per.append(pd.DataFrame(rows[first : first + n_d], columns=list(METRIC_COLUMNS)))
        out.append(per)
    return out
