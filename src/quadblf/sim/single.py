"""One closed-loop run: :func:`simulate`.

The integrated state is the plant (12 rigid-body states, 4 motor states used
with motor lag) **together with the controller's own states** (command filter,
adaptive estimates): one RK4 step advances all of them, so no controller state
is updated by a hidden Euler step. The control input ``[U1..U4]`` is computed
at the controller's sample times and held over the step(s) in between (ZOH);
the controller's state dynamics are evaluated at every RK4 stage with the held
input and the held commanded attitude (the filter input), as a sampled
controller would hold them.

A run ends early, with a :class:`Status`, the time and the cause, when the
state or the control becomes non-finite, when roll or pitch reaches the tilt
limit (eq. 45 and ``U1`` are singular at pi/2), or when a barrier controller's
error reaches its barrier. The result holds the samples up to the last valid
one, never NaN.

The time loop is :mod:`quadblf.sim.kernel`'s; the result is a
:class:`~quadblf.results.result.SimResult`.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from .. import _layout as L
from ..control.base import Controller
from ..control.checks import user_law_errors
from ..control.host import HostContext, HostController
from ..control.registry import check_registered
from ..errors import ConfigError, check_array, check_positive
from ..model.constraints import PAPER_CONSTRAINTS
from ..model.disturbances import WIND_DT
from ..model.dynamics import (
    PlantSettings,
    pack_plant,
    paper_to_plant_state,
)
from ..model.parameters import MAMBO, VehicleParams
from ..references import PaperTrajectory, Reference, run_start
from ..references import check_registered as check_reference
from ..results.result import SimResult, from_record
from .bundles import Outputs, Steps, Vectors, steps_of
from .host import run_host
from .kernel import run_loop_for, work_arrays
from .settings import SimSettings

__all__ = ["simulate", "check_record_size"]


_STILL_AIR = np.zeros((1, 3))


TABLE_BYTES_PER_VALUE = {"none": 0.0, "csv": 75.0, "parquet": 24.0, "compact": 14.0}
"""Bytes held at once, per value of the time series (a row's column), while ``save()``
writes it in each format: the :class:`pandas.DataFrame` (8), and for CSV the row values
as Python floats and the text, joined and encoded; for Parquet, pandas' and Arrow's
copies. Measured (peak RSS of ``save``) on 200-s runs, 2e5 rows of the BLF's 76 signals:
60, 18 and 10 B a value; a quarter to a third more here. :data:`TABLE_EXTRA_COLUMNS`
covers the table's columns beyond the record's signals (altitude, rotor flags)."""
TABLE_EXTRA_COLUMNS = 16


def check_record_size(
    controller: Controller,
    settings: SimSettings,
    max_record_bytes: float = 4e9,
    *,
    timeseries: str = "none",
) -> int:
    """The rows a run records, checked to fit ``max_record_bytes`` (see :func:`simulate`).

    Parameters
    ----------
    controller : Controller
    settings : SimSettings
    max_record_bytes : float
        The largest record (B) the run may allocate.
    timeseries : {"none", "csv", "parquet", "compact"}
        What will be written of it (``SimResult.save``; the CLI's ``--timeseries``):
        the record and the table and file made of it, held at once, must then fit in
        this machine's memory too.

    Returns
    -------
    int
        The rows of the record.

    Raises
    ------
    ConfigError
        With the size the run needs and the ``record_every`` that fits, for a
        record over ``max_record_bytes``, or a record and its time series over
        this machine's memory.
    """
    from ..budget import check_memory, machine_memory

    limit = check_positive("max_record_bytes", max_record_bytes, "B")
    if timeseries not in TABLE_BYTES_PER_VALUE:
        raise ConfigError("timeseries", timeseries, "one of " + ", ".join(TABLE_BYTES_PER_VALUE))
    n_rows = settings.n_steps // settings.record_every + 1
    n_signals = L.REC_XC + controller.n_states
    record = 8.0 * n_signals * n_rows
    table = TABLE_BYTES_PER_VALUE[timeseries] * (n_signals + TABLE_EXTRA_COLUMNS) * n_rows
    have = machine_memory() or math.inf
    # the advice: the record_every at which both fit
    keep = math.ceil(max(record / limit, (record + table) / have) * settings.record_every)
    fix = f"set simulation.record_every >= {keep}"
    check_memory(
        "simulation.duration",
        settings.duration,
        record,
        what=f"a record of {n_rows} rows",
        fix=fix + " or raise max_record_bytes",
        limit=limit,
        limit_name="max_record_bytes",
    )
    if timeseries != "none":  # what save() builds of it, measured: TABLE_BYTES_PER_VALUE
        check_memory(
            "simulation.duration",
            settings.duration,
            record + table,
            what=f"a record of {n_rows} rows and its {timeseries} time series",
            fix=fix + (" (or write --timeseries compact or none)" if timeseries == "csv" else ""),
        )
    return n_rows


def _check_type(name: str, value: Any, cls: type, allowed: str) -> None:
    """Refuse an argument of the wrong type at entry, not as an AttributeError deep inside."""
    if not isinstance(value, cls):
        raise ConfigError(name, value, allowed)


def _check_wind(
    wind: Any, wind_dt: float, plant: PlantSettings, *, field: str = "wind"
) -> np.ndarray:
    """The wind samples as a C-contiguous (n, 3) array, checked; still air for None."""
    if wind is None:
        return _STILL_AIR
    W = np.ascontiguousarray(np.asarray(wind, dtype=float))
    if W.ndim != 2 or W.shape[1] != 3 or W.shape[0] < 1:
        raise ConfigError(field, W.shape, "an array of shape (n, 3) (m/s, paper frame)")
    if not np.all(np.isfinite(W)):
        raise ConfigError(field, "non-finite samples", "finite wind velocities")
    check_positive("wind_dt", wind_dt, "s")
    if plant.drag_area <= 0.0:
        raise ConfigError(
            "plant.drag_area", plant.drag_area, "> 0 (m^2) for the wind to act on the plant"
        )
    return W


def _check_x0(x0: Any, settings: SimSettings, reference: Reference) -> np.ndarray:
    """The initial paper-form state, checked (None or a rule name: :func:`run_start`'s)."""
    if x0 is None or isinstance(x0, str):
        x0 = run_start(reference, "auto" if x0 is None else x0)[1]
    x0 = check_array("x0", x0, (L.NX,))  # strings, mappings, complex, other shapes refused
    if max(abs(x0[0]), abs(x0[2])) >= settings.tilt_limit:
        raise ConfigError(
            "x0", x0.tolist(), f"|phi|, |theta| < tilt_limit = {settings.tilt_limit:.4g} rad"
        )
    return x0


def _initial_vector(
    controller: Controller,
    reference: Reference,
    vehicle: VehicleParams,
    P: np.ndarray,
    x0: np.ndarray,
) -> np.ndarray:
    """The augmented state at t = 0: the plant's (in its own form), no motor states yet,
    then the controller's (which may refuse the start: a BLF outside its barrier)."""
    xc0 = controller.initial_state(x0, reference, vehicle)
    y0 = np.zeros(L.NXP + xc0.size)
    xp0 = np.empty(L.NX)
    paper_to_plant_state(x0, P, xp0)
    y0[: L.NX] = xp0
    y0[L.NXP :] = xc0
    return y0


def simulate(
    controller: Controller,
    reference: Reference | None = None,
    *,
    vehicle: VehicleParams = MAMBO,
    plant: PlantSettings | None = None,
    settings: SimSettings | None = None,
    x0: np.ndarray | str | None = None,
    wind: np.ndarray | None = None,
    wind_dt: float = WIND_DT,
    max_record_bytes: float = 4e9,
) -> SimResult:
    """Simulate one closed-loop run.

    Parameters
    ----------
    controller : Controller
        E.g. :class:`~quadblf.control.Backstepping`. Its ``nominal`` model
        (default: ``vehicle``) is what the law uses; ``vehicle`` is the plant.
    reference : Reference, optional
        Default :class:`~quadblf.references.PaperTrajectory` (eqs. 48-49).
    vehicle : VehicleParams
        True parameters of the simulated plant. Default: the Mambo of Table I.
    plant : PlantSettings, optional
        Rotational model, rotor saturation, motor lag. Default: the paper's.
    settings : SimSettings, optional
        Duration, step, controller rate. Default: 30 s at 1 ms.
    x0 : (12,) array or {"auto", "origin", "reference"}, optional
        Initial paper-form state, or the rule that gives it
        (:func:`~quadblf.references.start_rule`, the CLI's ``--start``): ``"origin"``
        (all zero), ``"reference"`` (on the reference at t = 0,
        :meth:`~quadblf.references.Reference.start_state`) or ``"auto"``
        (None, the default): the origin for the paper's trajectory (its section 7),
        the reference for any other.
    wind : (n, 3) array, optional
        Wind velocity (m/s, paper frame: z down) sampled every ``wind_dt``
        seconds from t = 0 (held after its end), e.g. from
        :func:`quadblf.model.disturbances.wind_series`. It acts through the drag of
        ``plant.drag_area``, which must then be positive. Default: still air.
    wind_dt : float
        Sample step of ``wind`` (s).
    max_record_bytes : float
        Largest record (every signal of every kept step, 8 bytes each) the run
        may allocate; a longer run is refused before it starts, with the size it
        needs. Raise ``settings.record_every`` to keep fewer steps, or this.

    Returns
    -------
    SimResult

    Raises
    ------
    ConfigError
        For an argument of the wrong type or out of its range, before anything
        is computed.
    """
    reference = reference if reference is not None else PaperTrajectory()
    plant = plant if plant is not None else PlantSettings()
    settings = settings if settings is not None else SimSettings()
    _check_type("controller", controller, Controller, "a Controller (e.g. Backstepping())")
    _check_type("reference", reference, Reference, "a Reference (e.g. PaperTrajectory())")
    check_reference(reference)
    _check_type("vehicle", vehicle, VehicleParams, "a VehicleParams (e.g. MAMBO)")
    _check_type("plant", plant, PlantSettings, "a PlantSettings")
    _check_type("settings", settings, SimSettings, "a SimSettings")
    host = isinstance(controller, HostController)
    cls = type(controller) if host else check_registered(controller)
    if host:
        assert isinstance(controller, HostController)
        controller.period(settings.dt)  # its rate against the step, before anything compiles
    x0 = _check_x0(x0, settings, reference)
    P = pack_plant(vehicle, plant)
    W = _check_wind(wind, wind_dt, plant)
    if wind is not None:
        P[L.P_WDT] = wind_dt
    C = controller.pack(vehicle)
    R = reference.pack()
    y0 = _initial_vector(controller, reference, vehicle, P, x0)
    nxc = y0.size - L.NXP
    n_rec_max = check_record_size(controller, settings, max_record_bytes)
    # signal-major: each recorded signal is one contiguous row, handed out as a view
    rec = np.empty((L.REC_XC + nxc, n_rec_max))
    work = work_arrays(rec, _NO_METRICS, settings.dt, 0.0)
    vectors = Vectors(P, C, R, W)
    outputs = Outputs(rec, _NO_METRICS, _NO_BOUNDS, 0.0, 0.0)
    tic = time.perf_counter()
    code, n_rec, t_event, axis, value, clips, host_info = _integrate(
        controller, cls, vectors, y0, settings, outputs, work, (vehicle, plant, reference)
    )
    wall = time.perf_counter() - tic
    result = from_record(
        rec[:, :n_rec],
        code,
        t_event,
        axis,
        value,
        clips,
        wall,
        controller,
        vehicle,
        plant,
        reference,
        settings,
    )
    result.host = host_info
    return result


def _integrate(
    controller: Controller,
    cls: type[Controller],
    vectors: Vectors,
    y0: np.ndarray,
    settings: SimSettings,
    outputs: Outputs,
    work: Any,
    run: tuple[VehicleParams, PlantSettings, Reference],
) -> tuple[int, int, float, int, float, int, dict[str, Any]]:
    """One run's loop: the controller's compiled one, or the host run's (its policy called
    at its samples); the loop's returns and, for a host controller, its calls' times."""
    vehicle, plant, reference = run
    if isinstance(controller, HostController):
        steps, context = host_steps(controller, vehicle, plant, reference, settings)
        inner = type(controller.inner) if controller.inner is not None else cls
        with user_law_errors(inner):
            return run_host(
                controller,
                context,
                vectors,
                y0,
                steps,
                outputs,
                work,
                controller.run_kernels(type(reference)),
            )
    # the controller's one compiled loop, which its batches call too (no metric vector:
    # the online metrics are skipped; from_record measures the record)
    loop = run_loop_for(cls.kernels(type(reference)))
    with user_law_errors(cls):
        code, n_rec, t_event, axis, value, clips = loop(
            vectors, y0, steps_of(settings), outputs, work
        )
    return int(code), int(n_rec), float(t_event), int(axis), float(value), int(clips), {}


def host_steps(
    controller: HostController,
    vehicle: VehicleParams,
    plant: PlantSettings,
    reference: Reference,
    settings: SimSettings,
) -> tuple[Steps, HostContext]:
    """The time grid of a host controller's run (its own control period) and its policy's
    :class:`~quadblf.control.host.HostContext`."""
    period, every = controller.period(settings.dt)
    steps = steps_of(settings)._replace(ctrl_every=int(every))
    context = HostContext(
        vehicle=controller.model(vehicle),
        plant=plant,
        reference=reference,
        constraints=getattr(controller, "constraints", PAPER_CONSTRAINTS),
        period=period,
        dt=settings.dt,
    )
    return steps, context


_NO_METRICS = np.zeros(0)
_NO_BOUNDS = np.zeros(12)
