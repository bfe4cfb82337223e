"""Batches of host-controller runs (:func:`quadblf.sim.batch.simulate_batch` calls these).

Each run is integrated by :func:`quadblf.sim.host.run_host` with the compiled batch's
online metrics; the runs go to worker processes, whose results do not depend on where
they ran.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .. import _layout as L
from .bundles import Outputs, Vectors
from .host import run_host

__all__ = ["host_batch_row", "host_batch"]


def host_batch_row(
    run: Any,
    settings: Any,
    bounds: np.ndarray,
    tol: float,
    steady_last: float,
    rec_every: int,
    record: bool,
    wind: np.ndarray | None = None,
) -> tuple[np.ndarray, Any]:
    """One run of a batch with a host controller: its metric row and, if ``record``, its
    :class:`~quadblf.results.result.SimResult` (``rec_every``: its decimation).

    ``wind``: the run's wind series ``(n, 3)`` (m/s, paper frame) sampled every
    :data:`~quadblf.model.disturbances.WIND_DT`, as a sweep draws it; None: still air.

    The metrics are the compiled batch's own (the online metrics of
    :mod:`quadblf.results.online`, at every step), so a host run and a compiled run
    of one law give the same row. Top-level, so that worker processes can call it.
    """
    from dataclasses import replace

    from ..model.disturbances import WIND_DT
    from ..model.dynamics import pack_plant
    from ..results import table as MT
    from ..results.result import from_record
    from .kernel import work_arrays
    from .single import _STILL_AIR, _initial_vector, host_steps

    controller = run.controller
    P = pack_plant(run.vehicle, run.plant)
    if wind is not None:
        P[L.P_WDT] = WIND_DT
    x0 = np.asarray(run.x0, dtype=float)
    y0 = _initial_vector(controller, run.reference, run.vehicle, P, x0)
    nxc = y0.size - L.NXP
    s = replace(settings, record_every=rec_every)
    n_rows = s.n_steps // rec_every + 1 if record else 0
    rec = np.empty((L.REC_XC + nxc, n_rows))
    met = np.empty(MT.NM)
    B = np.ascontiguousarray(np.concatenate([bounds[:, 0], bounds[:, 1]]))
    out = Outputs(rec, met, B, float(tol), float(steady_last))
    work = work_arrays(rec, met, s.dt, float(steady_last))
    steps, context = host_steps(controller, run.vehicle, run.plant, run.reference, s)
    V = Vectors(
        P,
        controller.pack(run.vehicle),
        run.reference.pack(),
        _STILL_AIR if wind is None else np.ascontiguousarray(wind, dtype=float),
    )
    tic = time.perf_counter()
    code, n_rec, t_event, axis, value, clips, info = run_host(
        controller, context, V, y0, steps, out, work, controller.run_kernels(type(run.reference))
    )
    wall = time.perf_counter() - tic
    result = None
    if record:
        result = from_record(
            rec[:, :n_rec], code, t_event, axis, value, clips, wall, controller,
            run.vehicle, run.plant, run.reference, s,
        )  # fmt: skip
        result.host = info
    return met, result


def host_batch(
    runs: list[Any],
    index: list[int],
    settings: Any,
    bounds: np.ndarray,
    measured: tuple[float, float],
    rec_every: int,
    slot: np.ndarray,
    workers: int,
    winds: Any = None,
) -> tuple[np.ndarray, dict[int, Any]]:
    """The metric rows (and the recorded results) of the host-controller runs ``index``
    of a batch, in ``workers`` processes (one: in this one).

    ``winds``: None (still air), or each run's wind series (``winds[i]`` for run ``i``,
    an ``(n, 3)`` array or None), as :func:`host_batch_row` takes it.

    A process that may not start processes (a Dask worker, which is a daemon) runs
    them in itself, whatever ``workers`` says.

    A run's row does not depend on where it ran. Worker processes start with
    ``spawn`` (each loads the compiled kernels from numba's cache) and receive the
    runs pickled, so a policy must be picklable to run in them.
    """
    import multiprocessing
    import pickle

    from ..errors import ConfigError
    from ..interrupts import spawned_map
    from ..results import table as MT

    tol, steady_last = measured
    met = np.empty((len(index), MT.NM))
    results: dict[int, Any] = {}
    args = [
        (
            runs[i], settings, bounds[i], tol, steady_last, rec_every, bool(slot[i] >= 0),
            None if winds is None else winds[i],
        )
        for i in index
    ]  # fmt: skip
    n = min(workers, len(index))
    if multiprocessing.current_process().daemon:  # a daemon may not have children
        n = 1
    if n > 1:
        for i in index:
            try:
                pickle.dumps(runs[i].controller)
            except Exception as exc:  # noqa: BLE001 - named in the message
                raise ConfigError(
                    f"runs[{i}].controller.policy",
                    type(exc).__name__,
                    "a picklable policy (a module-level function or class) to run in worker "
                    "processes, or threads=1",
                ) from None
        outs = spawned_map(host_batch_row, args, n)
    else:
        outs = [host_batch_row(*a) for a in args]
    for j, (i, (row, result)) in enumerate(zip(index, outs, strict=True)):
        met[j] = row
        if result is not None:
            results[i] = result
    return met, results
