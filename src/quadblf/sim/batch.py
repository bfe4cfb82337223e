"""Batch simulation: many closed-loop runs in parallel, with per-run metrics.

Each run has its own controller (gains, nominal model), reference, vehicle,
plant settings and initial state. All runs of a batch share the integration
settings (:class:`~quadblf.sim.settings.SimSettings`). The runs are integrated
by the same compiled copy of the time loop as :func:`~quadblf.sim.single.simulate`
(:func:`~quadblf.sim.kernel.run_loop_for`, one per controller), one run per
thread at a time, so a batch gives bit for bit the results of the single runs,
whatever the number of threads or the chunking, and a controller compiled for
its single runs needs no compile for its batches.

Per-run metrics (those of :func:`quadblf.results.metrics.summary`, for the run
recorded at every step) are accumulated during the run, so no time series is
kept unless asked for: ``record`` selects runs whose full
:class:`~quadblf.results.result.SimResult` is returned.

Two entry points:

:func:`simulate_batch`
    A sequence of :class:`Run` descriptions.
:func:`simulate_arrays`
    The stacked kernel inputs (one row per run), for sweeps that build
    parameter arrays directly; :func:`pack_runs` and :func:`initial_states`
    produce them.

Per-run disturbances (wind, sensor noise) are not modelled yet: the plant
vector's constant external force ``P[:, P_FX:P_FZ + 1]`` is where a per-run
force goes today, and a per-run seed column is the place for noise inputs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import numba
import numpy as np

from .. import _layout as L
from .. import references
from .._names import AXES
from ..control import registry
from ..control.base import Controller
from ..control.checks import user_law_errors
from ..control.host import HostController
from ..errors import ConfigError, check_array, check_choice, check_positive
from ..model.constraints import PAPER_CONSTRAINTS, Constraints
from ..model.dynamics import PlantSettings, pack_plant, paper_to_plant_state
from ..model.parameters import MAMBO, VehicleParams
from ..references import PaperTrajectory, Reference
from ..results import table as MT
from ..results.batch import BatchResult
from ..results.result import SimResult, from_record
from .bundles import BatchRows, BatchWrites, Outputs, Steps, Vectors, steps_of
from .kernel import run_loop_for, work_arrays
from .settings import SimSettings

__all__ = [
    "Run",
    "BatchInputs",
    "simulate_batch",
    "simulate_arrays",
    "simulate_host_runs",
    "pack_runs",
    "initial_states",
]

BACKENDS = ("cpu", "cuda")
"""Where a batch can run: this machine's cores, or an NVIDIA GPU (:mod:`quadblf.sim.gpu`)."""

NY = L.NXP + L.NXC_MAX
"""Width of the stacked augmented initial states (plant + controller, padded)."""


Group = tuple[type[Controller], type[Reference] | None, np.ndarray]
"""A controller class, the reference class bound into its kernels (None: the built-in
references, which share one set), and the indices of their runs."""


def _max_threads() -> int:
    """Threads numba can use (``NUMBA_NUM_THREADS``, by default the number of cores)."""
    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]


# ---------------------------------------------------------------------------
# run description and packing
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """One run of a batch: what :func:`~quadblf.sim.single.simulate` takes, minus the settings.

    Parameters
    ----------
    controller : Controller
    reference : Reference, optional
        Default :class:`~quadblf.references.PaperTrajectory`.
    vehicle : VehicleParams
        True plant parameters; default the Mambo of Table I.
    plant : PlantSettings, optional
        Default :class:`~quadblf.model.dynamics.PlantSettings` (the paper's plant).
    x0 : (12,) array_like or {"auto", "origin", "reference"}, optional
        Initial paper-form state, or the rule giving it, as for
        :func:`~quadblf.sim.single.simulate` (default ``"auto"``: the origin for the
        paper's trajectory, the reference at t = 0 for any other). Stored as a tuple.
    """

    controller: Controller
    reference: Reference | None = None
    vehicle: VehicleParams = MAMBO
    plant: PlantSettings | None = None
    x0: Any = None

    def __post_init__(self) -> None:
        if not isinstance(self.controller, HostController):  # a host one may be unregistered
            registry.check_registered(self.controller, field="controller")
        if self.reference is None:
            object.__setattr__(self, "reference", PaperTrajectory())
        elif not isinstance(self.reference, Reference):
            raise ConfigError("reference", self.reference, "a quadblf.references.Reference")
        else:
            references.check_registered(self.reference)
        if not isinstance(self.vehicle, VehicleParams):
            raise ConfigError("vehicle", self.vehicle, "a quadblf.model.parameters.VehicleParams")
        if self.plant is None:
            object.__setattr__(self, "plant", PlantSettings())
        elif not isinstance(self.plant, PlantSettings):
            raise ConfigError("plant", self.plant, "a quadblf.model.dynamics.PlantSettings")
        x0 = self.x0
        if x0 is None or isinstance(x0, str):  # the start rule simulate() follows
            assert self.reference is not None
            x0 = references.run_start(self.reference, "auto" if x0 is None else x0)[1]
        x0 = check_array("x0", x0, (L.NX,))  # strings, mappings, complex, other shapes refused
        object.__setattr__(self, "x0", tuple(float(v) for v in x0))


@dataclass
class BatchInputs:
    """Stacked kernel inputs, one row per run (layouts in ``quadblf._layout``).

    Attributes
    ----------
    P : (N, NP)
        Plant vectors (:func:`~quadblf.model.dynamics.pack_plant`).
    C : (N, NC)
        Controller vectors (:meth:`Controller.pack`).
    R : (N, >= NR)
        Reference vectors (:meth:`Reference.pack`); a table reference
        (:class:`~quadblf.references.Tabulated`) is longer than ``NR``, and
        shorter rows are zero-padded to the longest.
    y0 : (N, NY)
        Augmented initial states: 16 plant states (rigid-body slots 1, 3, 5 hold
        body rates with the rigid-body plant), then ``C[:, C_NXC]`` controller
        states, zero-padded to ``NY``.
    bounds : (N, 6, 2), optional
        ``[lower, upper]`` of the constraints each run's metrics use, in
        :data:`~quadblf.model.constraints.AXES` order; default the paper's
        (:data:`~quadblf.model.constraints.PAPER_CONSTRAINTS`) for every run.
    wind : (K, n_w, 3), optional
        Wind series (m/s, paper frame) sampled every ``P[:, P_WDT]`` s; run
        ``i`` uses ``wind[wind_index[i]]`` (and still air for an index < 0 or
        ``P[i, P_WDT] = 0``). Wind acts through the drag ``P[:, P_DRAG]``.
    wind_index : (N,) int, optional
        Which series each run uses; default ``arange(N)`` when ``wind`` has N
        series, else ``-1`` (still air).
    """

    P: np.ndarray
    C: np.ndarray
    R: np.ndarray
    y0: np.ndarray
    bounds: np.ndarray | None = None
    wind: np.ndarray | None = None
    wind_index: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.P.shape[0])


def _default_constraints(controller: Controller, constraints: Constraints | None) -> Constraints:
    if constraints is not None:
        return constraints
    own = getattr(controller, "constraints", None)  # the BLF's barriers, the MPC's and CBF's bounds
    return own if isinstance(own, Constraints) else PAPER_CONSTRAINTS


def pack_runs(
    runs: Sequence[Run], *, constraints: Constraints | None = None, t0: float = 0.0
) -> BatchInputs:
    """Stack the kernel inputs of ``runs``.

    Vectors are packed once per distinct controller, reference, vehicle and
    plant (runs are frozen and hashable), so batches that vary one thing over
    many runs pack quickly; the initial controller states are computed in one
    compiled call (:func:`initial_states`).

    Parameters
    ----------
    runs : sequence of Run
    constraints : Constraints, optional
        Bounds for every run's constraint metrics; default: a BLF run's own
        bounds, the paper's for other controllers (as
        :func:`quadblf.results.metrics.summary` does).
    t0 : float
        Start time (s).

    Raises
    ------
    ConfigError
        A run that is not a :class:`Run`, or an initial state outside a
        barrier (naming the run).
    """
    runs = list(runs)
    n = len(runs)
    if n == 0:
        raise ConfigError("runs", runs, "at least one Run")
    P = np.empty((n, L.NP))
    C = np.empty((n, L.NC))
    packed: list[np.ndarray] = []
    x0 = np.empty((n, L.NX))
    extra = np.zeros((n, L.NXC_MAX - L.NXC_FILTER))
    bounds = np.empty((n, 6, 2))
    cache: dict[Any, Any] = {}

    def cached(key: Any, make: Any) -> Any:
        try:
            return cache[key]
        except KeyError:
            value = cache[key] = make()
            return value
        except TypeError:  # an unhashable user subclass: no caching
            return make()

    for i, run in enumerate(runs):
        if not isinstance(run, Run):
            raise ConfigError(f"runs[{i}]", run, "a quadblf.sim.batch.Run")
        ctrl, veh = run.controller, run.vehicle
        assert run.reference is not None and run.plant is not None
        ref, plant = run.reference, run.plant
        P[i] = cached(("P", veh, plant), lambda veh=veh, plant=plant: pack_plant(veh, plant))
        C[i] = cached(("C", ctrl, veh), lambda ctrl=ctrl, veh=veh: ctrl.pack(veh))
        packed.append(cached(("R", ref), ref.pack))
        x0[i] = run.x0
        ex = cached(("X", ctrl, veh), lambda ctrl=ctrl, veh=veh: ctrl.extra_initial_state(veh))
        extra[i, : ex.size] = ex
        bounds[i] = cached(
            ("B", ctrl, constraints),
            lambda ctrl=ctrl: _default_constraints(ctrl, constraints).bounds(),
        )
    # a table reference is longer than NR: every row as wide as the widest, zero-padded
    R = np.zeros((n, max(len(r) for r in packed)))
    for i, r in enumerate(packed):
        R[i, : len(r)] = r
    y0 = initial_states(P, C, R, x0, extra, t0=t0)
    return BatchInputs(P=P, C=C, R=R, y0=y0, bounds=bounds)


def _initial_states_of(
    start: Any,
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    x0: np.ndarray,
    extra: np.ndarray,
    t0: float,
    y0: np.ndarray,
    codes: np.ndarray,
    values: np.ndarray,
    work: np.ndarray,
    index: np.ndarray,
) -> None:
    """Initial states of the runs ``index`` (all of one controller), by its compiled
    start-up ``start``: the copy :meth:`Controller.initial_state` calls for a single
    run, called with the same argument types (nothing more to compile)."""
    xp = np.empty(L.NX)
    for i in index.tolist():
        nxc = int(C[i, L.C_NXC])
        paper_to_plant_state(x0[i], P[i], xp)
        y0[i, : L.NX] = xp
        y0[i, L.NX :] = 0.0
        xc = y0[i, L.NXP : L.NXP + nxc] if nxc else np.zeros(1)  # as initial_state passes
        if nxc > L.NXC_FILTER:
            xc[L.NXC_FILTER :] = extra[i, : nxc - L.NXC_FILTER]
        code, axis, value = start(
            C[i], R[i], x0[i], t0, xc, work[0], work[1, :4], work[2], work[3, : L.ND]
        )
        codes[i, 0] = code
        codes[i, 1] = axis
        values[i] = value


def initial_states(
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    x0: np.ndarray,
    extra: np.ndarray | None = None,
    *,
    t0: float = 0.0,
) -> np.ndarray:
    """Augmented initial states ``y0`` (N, NY) for stacked runs.

    The plant part is ``x0`` converted to the plant's form; the controller
    part is the command filter at the first commanded attitude, at rest
    (as :meth:`Controller.initial_state`), followed by ``extra``.

    Parameters
    ----------
    P, C, R : (N, NP), (N, NC), (N, NR)
    x0 : (N, 12)
        Paper-form initial states.
    extra : (N, NXC_MAX - 4), optional
        Controller states beyond the command filter (adaptive estimates:
        :meth:`Adaptive.extra_initial_state`); default zero.
    t0 : float

    Raises
    ------
    ConfigError
        If a run's initial tracking error lies on or beyond a BLF barrier.
    """
    n = P.shape[0]
    x0 = np.ascontiguousarray(x0, dtype=float)
    if x0.shape != (n, L.NX):
        raise ConfigError("x0", x0.shape, f"shape ({n}, {L.NX})")
    if extra is None:
        extra = np.zeros((n, L.NXC_MAX - L.NXC_FILTER))
    extra = np.ascontiguousarray(extra, dtype=float)
    if extra.shape != (n, L.NXC_MAX - L.NXC_FILTER):
        raise ConfigError("extra", extra.shape, f"shape ({n}, {L.NXC_MAX - L.NXC_FILTER})")
    y0 = np.zeros((n, NY))
    codes = np.zeros((n, 2), dtype=np.int64)
    values = np.zeros(n)
    work = np.zeros((4, max(L.NREF, L.NXC_MAX, L.ND)))
    for cls, ref, index in _groups(C, R):
        with user_law_errors(cls):  # a user's law compiles here first: say where it fails
            _initial_states_of(
                cls.kernels(ref).start, P, C, R, x0, extra, float(t0), y0, codes, values,
                work, index,
            )  # fmt: skip
    bad = np.nonzero(codes[:, 0] == L.CODE_BARRIER)[0]
    if bad.size:
        i = int(bad[0])
        name = AXES[int(codes[i, 1])]
        raise ConfigError(
            f"runs[{i}].x0.{name}",
            float(values[i]),
            f"an initial {name} error (actual - desired) inside the barrier "
            f"(the BLF guarantee needs lower < e(0) < upper); {bad.size} run(s) affected",
        )
    return y0


# ---------------------------------------------------------------------------
# validation of stacked inputs
# ---------------------------------------------------------------------------

_P_NAMES = {
    L.P_M: "m",
    L.P_IX: "Ix",
    L.P_IY: "Iy",
    L.P_IZ: "Iz",
    L.P_G: "g",
    L.P_L: "l",
    L.P_JR: "Jr",
    L.P_B: "b",
    L.P_D: "d",
    L.P_WMIN: "omega_min",
    L.P_WMAX: "omega_max",
    L.P_MODEL: "model",
    L.P_SAT: "rotor_saturation",
    L.P_TAU: "motor_time_constant",
    L.P_FX: "fx",
    L.P_FY: "fy",
    L.P_FZ: "fz",
    L.P_DRAG: "drag",
    L.P_WDT: "wind_dt",
    L.P_NSEED: "noise_seed",
    **{L.P_NOISE + j: f"noise_std[{j}]" for j in range(12)},
    L.P_GYRO: "gyroscopic_sign",
}
_C_NAMES = {
    L.C_KIND: "kind",
    L.C_DERIV: "derivatives",
    L.C_WN: "filter_omega",
    L.C_ZETA: "filter_zeta",
    L.C_MAXTILT: "max_tilt",
    L.C_U1MIN: "thrust_floor",
    L.C_NXC: "n_states",
    L.C_ATTSRC: "attitude_source",
    **{L.C_NOM + j: f"nominal.{n}" for j, n in enumerate(("m", "Ix", "Iy", "Iz", "g", "l", "Jr"))},
    **{L.C_K + j: f"k{j + 1}" for j in range(12)},
}


def _col(names: dict[int, str], j: int) -> str:
    return names.get(j, str(j))


def _as_stack(
    name: str, a: Any, n: int | None, width: int, *, at_least: bool = False
) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    ok = arr.ndim == 2 and (arr.shape[1] >= width if at_least else arr.shape[1] == width)
    if not ok or (n is not None and arr.shape[0] != n):
        rows = "N" if n is None else str(n)
        cols = f">= {width}" if at_least else str(width)
        raise ConfigError(name, arr.shape, f"a 2-D array of shape ({rows}, {cols})")
    return np.ascontiguousarray(arr)


def _check_finite(name: str, a: np.ndarray, names: dict[int, str]) -> None:
    bad = np.argwhere(~np.isfinite(a))
    if bad.size:
        i, j = (int(v) for v in bad[0])
        raise ConfigError(f"{name}[{i}, {_col(names, j)}]", float(a[i, j]), "a finite number")


def _check_col(
    stack: str, a: np.ndarray, j: int, names: dict[int, str], ok: np.ndarray, allowed: str
) -> None:
    """Raise for the first run whose column ``j`` is not ``ok``, naming ``stack[i, name]``."""
    bad = np.nonzero(~ok)[0]
    if bad.size:
        i = int(bad[0])
        raise ConfigError(f"{stack}[{i}, {_col(names, j)}]", float(a[i, j]), allowed)


def _wind_inputs(inputs: BatchInputs, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The stacked wind series and each run's index into them, checked."""
    n = P.shape[0]
    if inputs.wind is None:
        if inputs.wind_index is not None:
            raise ConfigError("wind_index", "given", "None without wind series")
        if np.any(P[:, L.P_WDT] > 0.0):
            i = int(np.argmax(P[:, L.P_WDT] > 0.0))
            raise ConfigError(f"P[{i}, wind_dt]", float(P[i, L.P_WDT]), "0 without wind series")
        return np.zeros((1, 1, 3)), np.full(n, -1, dtype=np.int64)
    wind = np.ascontiguousarray(np.asarray(inputs.wind, dtype=float))
    if wind.ndim != 3 or wind.shape[2] != 3 or wind.shape[1] < 1 or wind.shape[0] < 1:
        raise ConfigError("wind", wind.shape, "an array of shape (K, n_w, 3)")
    if not np.all(np.isfinite(wind)):
        raise ConfigError("wind", "non-finite samples", "finite wind velocities")
    if inputs.wind_index is None:
        if wind.shape[0] != n:
            raise ConfigError(
                "wind_index", None, f"given when wind has {wind.shape[0]} series for {n} runs"
            )
        index = np.arange(n, dtype=np.int64)
    else:
        index = np.asarray(inputs.wind_index)
        if index.shape != (n,) or not np.issubdtype(index.dtype, np.integer):
            raise ConfigError("wind_index", index.shape, f"{n} integers")
        if np.any(index >= wind.shape[0]):
            raise ConfigError(
                "wind_index", int(index.max()), f"indices < {wind.shape[0]} (or < 0: still air)"
            )
        index = index.astype(np.int64)
    return wind, index


def _check_tables(R: np.ndarray) -> None:
    """Each table reference's header against its row: the kernel reads what it says."""
    names = {L.R_TAB_N: "segments", L.R_TAB_K: "coefficients per segment"}
    for i in np.nonzero(R[:, L.R_KIND] == L.REF_TABLE)[0]:
        n, k = R[i, L.R_TAB_N], R[i, L.R_TAB_K]
        for j, v in ((L.R_TAB_N, n), (L.R_TAB_K, k)):
            if not (v >= 1 and v == int(v)):
                raise ConfigError(f"R[{i}, {names[j]}]", float(v), "an integer >= 1")
        need = L.NR + int(n) + 1 + 4 * int(n) * int(k)
        if R.shape[1] < need:
            raise ConfigError(
                f"R[{i}]", R.shape[1], f">= {need} columns (its table of {int(n)} segments)"
            )
        breaks = R[i, L.NR : L.NR + int(n) + 1]
        if not np.all(np.diff(breaks) > 0.0):
            raise ConfigError(f"R[{i}, breaks]", breaks.tolist()[:5], "strictly increasing times")


def _validate(
    P: np.ndarray, C: np.ndarray, R: np.ndarray, y0: np.ndarray, bounds: np.ndarray, tilt: float
) -> list[Group]:
    """Check the stacked inputs; returns the runs of each controller and reference
    binding (:func:`_groups`)."""
    _check_finite("P", P, _P_NAMES)
    _check_finite("C", C, _C_NAMES)
    _check_finite("R", R, {L.R_KIND: "kind"})
    _check_finite("y0", y0, {})
    _check_finite("bounds", bounds.reshape(len(bounds), 12), {})
    for j in (L.P_M, L.P_IX, L.P_IY, L.P_IZ, L.P_L, L.P_B, L.P_D, L.P_WMAX):
        _check_col("P", P, j, _P_NAMES, P[:, j] > 0.0, "> 0")
    for j in (
        L.P_G,
        L.P_JR,
        L.P_WMIN,
        L.P_TAU,
        L.P_DRAG,
        L.P_WDT,
        L.P_NSEED,
        *range(L.P_NOISE, L.P_NOISE + 12),
    ):
        _check_col("P", P, j, _P_NAMES, P[:, j] >= 0.0, ">= 0")
    _check_col("P", P, L.P_WMIN, _P_NAMES, P[:, L.P_WMIN] < P[:, L.P_WMAX], "< omega_max")
    for j in (L.P_MODEL, L.P_SAT, L.P_GYRO):
        _check_col("P", P, j, _P_NAMES, np.isin(P[:, j], (0.0, 1.0)), "0 or 1")
    rk = R[:, L.R_KIND]
    ok = np.isin(rk, references.kinds())
    known = ", ".join(f"{references.get(n).kind} ({n})" for n in references.names())
    _check_col("R", R, L.R_KIND, {L.R_KIND: "kind"}, ok, f"a registered reference kind: {known}")
    groups = _groups(C, R)
    for cls, _ref, index in groups:
        n_states = len(cls.state_names_of())
        ok = np.ones(len(C), dtype=bool)
        ok[index] = C[index, L.C_NXC] == n_states
        _check_col(
            "C", C, L.C_NXC, _C_NAMES, ok, f"{n_states} (the {cls.name} controller's states)"
        )
    for j in (L.C_WN, L.C_ZETA, L.C_U1MIN, *range(L.C_NOM, L.C_NOM + 4)):
        _check_col("C", C, j, _C_NAMES, C[:, j] > 0.0, "> 0")
    for cls, _ref, index in groups:
        if cls.positive_slots is not None:
            for j in range(*cls.positive_slots.indices(L.NC)):
                ok = np.ones(len(C), dtype=bool)
                ok[index] = C[index, j] > 0.0
                _check_col("C", C, j, _C_NAMES, ok, f"> 0 (a {cls.name} gain)")
    mt = C[:, L.C_MAXTILT]
    _check_col("C", C, L.C_MAXTILT, _C_NAMES, (mt > 0.0) & (mt < math.pi / 2), "in (0, pi/2)")
    _check_tables(R)
    lo, hi = bounds[:, :, 0], bounds[:, :, 1]
    bad = np.argwhere(~((lo < 0.0) & (hi > 0.0)))
    if bad.size:
        i, a = (int(v) for v in bad[0])
        raise ConfigError(
            f"bounds[{i}, {AXES[a]}]",
            bounds[i, a].tolist(),
            "[lower, upper] with lower < 0 < upper",
        )
    # the plant's roll and pitch are slots 0 and 2 in either plant form
    for j, name in ((0, "phi"), (2, "theta")):
        ok = np.abs(y0[:, j]) < tilt
        _check_col("y0", y0, j, {j: name}, ok, f"|{name}| < tilt_limit = {tilt:.4g} rad")
    return groups


# ---------------------------------------------------------------------------
# the runs, on threads
# ---------------------------------------------------------------------------


def _run_some(
    loop: Any, rows: BatchRows, steps: Steps, measured: tuple[float, float], writes: BatchWrites,
    index: np.ndarray,
) -> None:  # fmt: skip
    """Integrate the runs ``index`` (all of one controller) one after another with its
    compiled time loop ``loop``, which releases the GIL: threads calling this at once
    run in parallel. What each run writes is its own (its metric row, its record)."""
    P, C, R, Y0, B, WIND, wind_index = rows
    slot, recs, met, n_rec = writes
    tol, steady_last = measured
    no_record = recs[0, :, :0]  # the same (C-contiguous, 2-D) type as a record
    for i in index.tolist():
        nxc = int(C[i, L.C_NXC])
        s = int(slot[i])
        rec = recs[s, : L.REC_XC + nxc] if s >= 0 else no_record[: L.REC_XC + nxc]
        out = Outputs(rec, met[i], B[i], tol, steady_last)
        work = work_arrays(rec, out.met, steps.dt, steady_last)
        wind = WIND[max(int(wind_index[i]), 0)]
        n_rec[i] = loop(Vectors(P[i], C[i], R[i], wind), Y0[i], steps, out, work)[1]


def _chunks(index: np.ndarray, size: int) -> list[np.ndarray]:
    return [index[k : k + size] for k in range(0, index.size, size)]


def _groups(C: np.ndarray, R: np.ndarray) -> list[Group]:
    """The runs of each registered controller in ``C``, split by the reference bound into
    its kernels: the runs of all built-in references together (the controller's own
    kernels), those of each reference from outside the package apart."""
    kinds = C[:, L.C_KIND]
    ref_cls = {k: references.by_kind(k) for k in np.unique(R[:, L.R_KIND])}
    bound = np.array(
        [ref_cls[k].kind if ref_cls[k].eval is not None else -1.0 for k in R[:, L.R_KIND]]
    )
    out: list[Group] = []
    for k in np.unique(kinds):
        mine = kinds == k
        field = f"C[{int(np.argmax(mine))}, kind]"
        cls = registry.by_kind(int(k), field=field)
        if cls.runs_on != "compiled":  # stacked arrays run compiled laws only
            compiled = ", ".join(
                f"{registry.get(n).kind} ({n})" for n in registry.names("compiled")
            )
            raise ConfigError(
                field,
                float(k),
                f"a compiled controller's kind: {compiled} ({cls.name} runs on the host: "
                "simulate_batch runs it)",
            )
        for b in np.unique(bound[mine]):
            index = np.nonzero(mine & (bound == b))[0].astype(np.int64)
            ref = None if b < 0 else references.by_kind(b)
            out.append((cls, ref, index))
    return out


# ---------------------------------------------------------------------------
# entry points
# ---------------------------------------------------------------------------


def _record_slots(record: Any, n: int) -> np.ndarray:
    slot = np.full(n, -1, dtype=np.int64)
    if record is None:
        return slot
    if isinstance(record, str):
        if record != "all":
            raise ConfigError("record", record, "None, 'all' or a sequence of run indices")
        slot[:] = np.arange(n)
        return slot
    try:
        idx = [int(i) for i in record]
    except (TypeError, ValueError):
        raise ConfigError("record", record, "None, 'all' or a sequence of run indices") from None
    for i in idx:
        if not -n <= i < n:
            raise ConfigError("record", i, f"a run index in [0, {n})")
    for k, i in enumerate(dict.fromkeys(j % n for j in idx)):
        slot[i] = k
    return slot


def simulate_arrays(
    inputs: BatchInputs,
    *,
    settings: SimSettings | None = None,
    record: Any = None,
    record_every: int | None = None,
    threads: int | None = None,
    chunk_size: int | None = None,
    tol: float = 0.05,
    steady_last: float = 1.0,
    max_record_bytes: float = 4e9,
    runs: list[Run] | None = None,
    backend: str = "cpu",
) -> BatchResult:
    """Simulate stacked runs in parallel (the array entry point of :func:`simulate_batch`).

    Parameters
    ----------
    inputs : BatchInputs
        Stacked ``P``, ``C``, ``R``, ``y0``, ``bounds`` (one row per run), e.g.
        from :func:`pack_runs` with columns changed for a sweep, or built
        directly (see ``quadblf._layout``); checked for shapes, finite values
        and ranges before anything runs.
    settings : SimSettings, optional
        Shared by all runs; default 30 s at 1 ms.
    record : None, "all" or sequence of int
        Runs whose time series are returned as :class:`SimResult` (``None``:
        metrics only).
    record_every : int, optional
        Decimation of recorded time series; default ``settings.record_every``.
        Metrics always use every step.
    threads : int, optional
        Threads (default: all of numba's, ``NUMBA_NUM_THREADS``); CPU backend only.
    chunk_size : int, optional
        Runs handed to a thread at a time (default: about 8 chunks per thread);
        with ``backend="cuda"``, most runs per GPU launch (default 131 072,
        lowered to what half the device's free memory holds). Results do not
        depend on it nor on ``threads``.
    tol : float
        Convergence tolerance on the position error norm (m).
    steady_last : float
        Window of ``u1_steady`` (s).
    max_record_bytes : float
        Refuse (before allocating) a record larger than this; default 4 GB.
    runs : list of Run, optional
        Kept in the result; needed to build :class:`SimResult` for recorded runs.
    backend : {"cpu", "cuda"}
        ``"cpu"``: the compiled kernel on this machine's cores; ``"cuda"``: one
        GPU thread per run, compiled by numba-cuda from the same functions
        (:mod:`quadblf.sim.gpu`, ``docs/gpu.md``).

    Returns
    -------
    BatchResult

    Raises
    ------
    BackendUnavailableError
        ``backend="cuda"`` on a machine without numba-cuda, a CUDA driver or
        a device (the message says which), before anything runs.
    """
    backend = check_choice("backend", backend, BACKENDS)
    if backend == "cuda":
        from .gpu import require_cuda

        require_cuda()
    settings = settings or SimSettings()
    if not isinstance(settings, SimSettings):
        raise ConfigError("settings", settings, "a quadblf.SimSettings")
    P, C, R, y0, bounds = _stacked(inputs)
    n = P.shape[0]
    groups = _validate(P, C, R, y0, bounds, settings.tilt_limit)
    if backend == "cuda" and R.shape[1] > L.NR:  # the GPU kernel holds R in NR registers
        raise ConfigError(
            "R", R.shape, f"{L.NR} columns on backend 'cuda' (a table reference runs on 'cpu')"
        )
    wind, wind_index = _wind_inputs(inputs, P)
    tol = check_positive("tol", tol, "m")
    steady_last = check_positive("steady_last", steady_last, "s")
    rec_every, n_threads = _check_counts(settings, record_every, threads, chunk_size)
    slot = _record_slots(record, n)
    n_recorded = int(slot.max()) + 1
    if n_recorded and runs is None:
        raise ConfigError("record", record, "None unless the runs are given (runs=...)")
    recs = _record_arrays(n_recorded, int(C[:, L.C_NXC].max()), settings, rec_every,
                          max_record_bytes)  # fmt: skip
    met, n_rec = np.empty((n, MT.NM)), np.zeros(n, dtype=np.int64)
    B = np.ascontiguousarray(np.concatenate([bounds[:, :, 0], bounds[:, :, 1]], axis=1))
    steps = steps_of(settings)._replace(rec_every=int(rec_every))
    rows = BatchRows(P, C, R, y0, B, wind, wind_index)
    writes = BatchWrites(slot, recs, met, n_rec)
    measured = (float(tol), float(steady_last))  # the kernels' types
    tic = time.perf_counter()
    if backend == "cuda":
        from .gpu import simulate_groups

        simulate_groups(groups, rows, steps, *measured, writes, chunk_size=chunk_size)
    else:
        _run_cpu(groups, (rows, steps, *measured), writes, n_threads, chunk_size)
    wall = time.perf_counter() - tic
    results = _recorded_results(runs, slot, recs, met, n_rec, C, settings, rec_every)
    return BatchResult(
        values=met,
        results=results,
        runs=runs,
        bounds=bounds,
        settings={
            "simulation": asdict(settings),
            **dict(record_every=rec_every, tol=tol, steady_last=steady_last, backend=backend),
            "threads": int(n_threads) if backend == "cpu" else None,
            "chunk_size": None if chunk_size is None else int(chunk_size),
        },
        wall_time=wall,
    )


def _stacked(
    inputs: BatchInputs,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``P, C, R, y0, bounds`` of a batch as C-contiguous float stacks of one row per run
    (``y0`` padded to :data:`NY` columns, bounds the paper's where not given)."""
    if not isinstance(inputs, BatchInputs):
        raise ConfigError("inputs", inputs, "a quadblf.sim.batch.BatchInputs")
    P = _as_stack("P", inputs.P, None, L.NP)
    n = P.shape[0]
    if n == 0:
        raise ConfigError("P", P.shape, "at least one run")
    C = _as_stack("C", inputs.C, n, L.NC)
    R = _as_stack("R", inputs.R, n, L.NR, at_least=True)
    y0 = _as_stack("y0", inputs.y0, n, L.NXP + int(np.max(C[:, L.C_NXC], initial=0)), at_least=True)
    if y0.shape[1] > NY:
        raise ConfigError("y0", y0.shape, f"at most {NY} columns")
    y0 = np.pad(y0, ((0, 0), (0, NY - y0.shape[1]))) if y0.shape[1] < NY else y0
    if inputs.bounds is None:
        bounds = np.broadcast_to(PAPER_CONSTRAINTS.bounds(), (n, 6, 2)).copy()
    else:
        bounds = np.ascontiguousarray(np.asarray(inputs.bounds, dtype=float))
    if bounds.shape != (n, 6, 2):
        raise ConfigError("bounds", bounds.shape, f"shape ({n}, 6, 2)")
    return P, C, R, y0, bounds


def _run_cpu(
    groups: list[Group],
    inputs: tuple[Any, ...],
    writes: BatchWrites,
    n_threads: int,
    chunk_size: int | None,
) -> None:
    """Each controller's runs through its compiled time loop, on ``n_threads`` threads.

    The runs are handed out in chunks of ``chunk_size`` (default: about 8 chunks per
    thread), each to the next free thread. A controller's first run is integrated
    here, before the others start: the loop compiles (or loads from numba's cache)
    once, in this thread.
    """
    rows, steps, tol, steady_last = inputs
    measured = (tol, steady_last)
    pool = ThreadPoolExecutor(max_workers=n_threads) if n_threads > 1 else None
    try:
        for cls, ref, index in groups:
            loop = run_loop_for(cls.kernels(ref))
            with user_law_errors(cls):
                _run_some(loop, rows, steps, measured, writes, index[:1])
                rest = index[1:]
                if pool is None or rest.size == 0:
                    _run_some(loop, rows, steps, measured, writes, rest)
                    continue
                chunk = chunk_size or max(1, -(-rest.size // (8 * n_threads)))
                futures = [
                    pool.submit(_run_some, loop, rows, steps, measured, writes, part)
                    for part in _chunks(rest, chunk)
                ]
                for f in futures:
                    f.result()
    finally:
        if pool is not None:  # on an error or Ctrl-C: the chunks not started are dropped
            pool.shutdown(wait=True, cancel_futures=True)


def _record_arrays(
    n_recorded: int, nxc_max: int, settings: SimSettings, rec_every: int, max_bytes: float
) -> np.ndarray:
    """The records of the recorded runs (refused before allocation beyond ``max_bytes``)."""
    n_rows = settings.n_steps // rec_every + 1
    rec_bytes = 8.0 * n_recorded * (L.REC_XC + nxc_max) * n_rows
    if rec_bytes > max_bytes:
        raise ConfigError(
            "record",
            f"{n_recorded} runs x {n_rows} rows",
            f"a record below max_record_bytes = {max_bytes:.3g} B "
            f"(this one needs {rec_bytes:.3g} B): record fewer runs or raise record_every",
        )
    return np.empty((max(n_recorded, 1), L.REC_XC + nxc_max, n_rows if n_recorded else 0))


def _check_counts(
    settings: SimSettings, record_every: Any, threads: Any, chunk_size: Any
) -> tuple[int, int]:
    """``record_every`` (default the settings') and ``threads`` (default all), checked, and
    ``chunk_size`` (None or an integer >= 1)."""
    rec_every = settings.record_every if record_every is None else record_every
    if isinstance(rec_every, bool) or not isinstance(rec_every, int | np.integer) or rec_every < 1:
        raise ConfigError("record_every", rec_every, "an integer >= 1")
    n_threads = _max_threads() if threads is None else threads
    if isinstance(n_threads, bool) or not isinstance(n_threads, int | np.integer):
        raise ConfigError("threads", threads, "an integer >= 1")
    if not 1 <= n_threads <= _max_threads():
        raise ConfigError("threads", threads, f"an integer in [1, {_max_threads()}]")
    if chunk_size is not None and (
        isinstance(chunk_size, bool)
        or not isinstance(chunk_size, int | np.integer)
        or chunk_size < 1
    ):
        raise ConfigError("chunk_size", chunk_size, "an integer >= 1")
    return int(rec_every), int(n_threads)


def _recorded_results(
    runs: Sequence[Run] | None,
    slot: np.ndarray,
    recs: np.ndarray,
    met: np.ndarray,
    n_rec: np.ndarray,
    C: np.ndarray,
    settings: SimSettings,
    rec_every: int,
) -> dict[int, SimResult]:
    """The :class:`SimResult` of each recorded run, wrapping its record (no copy)."""
    results: dict[int, SimResult] = {}
    if not np.any(slot >= 0):
        return results
    assert runs is not None
    rec_settings = SimSettings(**{**asdict(settings), "record_every": rec_every})
    for i in np.nonzero(slot >= 0)[0]:
        run = runs[int(i)]
        nxc = int(C[i, L.C_NXC])
        v = met[i]
        assert run.plant is not None and run.reference is not None
        results[int(i)] = from_record(
            recs[slot[i], : L.REC_XC + nxc, : n_rec[i]],
            int(v[MT.M_STATUS]),
            float(v[MT.M_EV_TIME]) if v[MT.M_STATUS] != L.ST_COMPLETED else float(v[MT.M_T_END]),
            int(v[MT.M_EV_AXIS]),
            float(v[MT.M_EV_VALUE]),
            int(v[MT.M_CLIPS]),
            math.nan,
            run.controller,
            run.vehicle,
            run.plant,
            run.reference,
            rec_settings,
        )
    return results


def simulate_batch(
    runs: Sequence[Run],
    *,
    settings: SimSettings | None = None,
    record: Any = None,
    record_every: int | None = None,
    threads: int | None = None,
    chunk_size: int | None = None,
    tol: float = 0.05,
    steady_last: float = 1.0,
    constraints: Constraints | None = None,
    max_record_bytes: float = 4e9,
    backend: str = "cpu",
) -> BatchResult:
    """Simulate many closed-loop runs in parallel and return their metrics.

    Parameters
    ----------
    runs : sequence of Run
        What each run simulates (controller, reference, vehicle, plant, x0).
    settings : SimSettings, optional
        Integration settings shared by all runs; default 30 s at 1 ms.
    record : None, "all" or sequence of int
        Runs whose time series are kept (:attr:`BatchResult.results`);
        default none. Recording every run of a large batch needs
        ``n_runs x n_rows x ~75 x 8`` bytes (20 MB per 30-s run at 1 ms):
        decimate with ``record_every``.
    record_every : int, optional
        Decimation of the recorded time series; default
        ``settings.record_every``. Metrics always use every step.
    threads : int, optional
        Number of threads; default all (``NUMBA_NUM_THREADS``, the number of cores).
    chunk_size : int, optional
        Runs per scheduling chunk. The results do not depend on ``threads``
        or ``chunk_size``.
    tol : float
        Convergence tolerance (m) of ``convergence_time``; default 0.05.
    steady_last : float
        Window (s) of ``u1_steady``; default 1.
    constraints : Constraints, optional
        Bounds of the constraint metrics for every run; default: each BLF
        run's own bounds, the paper's for the others (as
        :func:`quadblf.results.metrics.summary`).
    max_record_bytes : float
        Largest record allowed (default 4 GB).
    backend : {"cpu", "cuda"}
        Where the runs are integrated: this machine's cores, or one NVIDIA GPU
        thread per run (:func:`simulate_arrays`).

    Returns
    -------
    BatchResult
        Per-run metric arrays, ``to_dataframe()``, and the :class:`SimResult`
        of each recorded run (equal to :func:`~quadblf.sim.single.simulate`'s
        with ``record_every`` as given).

    Examples
    --------
    >>> from quadblf import Backstepping, VehicleParams
    >>> from quadblf.sim.batch import Run, simulate_batch
    >>> runs = [Run(Backstepping(), vehicle=VehicleParams(m=m)) for m in (0.05, 0.063, 0.08)]
    >>> out = simulate_batch(runs)
    >>> out.rmse[:, 4]  # x RMSE of each run (m)  # doctest: +SKIP
    """
    runs = list(runs)
    if check_choice("backend", backend, BACKENDS) == "cuda":
        from .gpu import require_cuda

        require_cuda()  # before the runs are packed
    host = [
        i for i, r in enumerate(runs) if isinstance(getattr(r, "controller", None), HostController)
    ]
    if host:
        return _batch_with_host(
            runs, host, settings=settings, record=record, record_every=record_every,
            threads=threads, chunk_size=chunk_size, tol=tol, steady_last=steady_last,
            constraints=constraints, max_record_bytes=max_record_bytes, backend=backend,
        )  # fmt: skip
    inputs = pack_runs(runs, constraints=constraints)
    return simulate_arrays(
        inputs,
        settings=settings,
        record=record,
        record_every=record_every,
        threads=threads,
        chunk_size=chunk_size,
        tol=tol,
        steady_last=steady_last,
        max_record_bytes=max_record_bytes,
        runs=runs,
        backend=backend,
    )


def simulate_host_runs(
    runs: Sequence[Run],
    *,
    winds: Sequence[np.ndarray | None] | None = None,
    settings: SimSettings | None = None,
    record: Any = None,
    record_every: int | None = None,
    threads: int | None = None,
    tol: float = 0.05,
    steady_last: float = 1.0,
    constraints: Constraints | None = None,
    backend: str = "cpu",
) -> BatchResult:
    """A batch of host-controller runs, each in its own wind: what sweeps, ``certify``
    and ``quadblf tune`` fly for a controller that runs on the host.

    As :func:`simulate_batch` (the runs in ``threads`` worker processes; in this one
    where it may not start processes, as in a Dask worker), with ``winds[i]``
    run ``i``'s wind series, ``(n, 3)`` m/s in the paper frame sampled every
    :data:`~quadblf.model.disturbances.WIND_DT` (:func:`~quadblf.model.disturbances.wind_series`),
    or None for still air. The wind acts through the run's ``plant.drag_area``.

    Raises
    ------
    ConfigError
        If a run's controller is compiled (:func:`simulate_arrays` flies those),
        ``winds`` does not give one entry per run, or ``backend`` is not ``"cpu"``.
    """
    runs = list(runs)
    for i, r in enumerate(runs):
        if not isinstance(getattr(r, "controller", None), HostController):
            raise ConfigError(f"runs[{i}].controller", r.controller, "a host controller")
    if winds is not None:
        winds = list(winds)
        if len(winds) != len(runs):
            raise ConfigError("winds", len(winds), f"one series (or None) per run ({len(runs)})")
        from ..model.disturbances import WIND_DT
        from .single import _check_wind

        winds = [
            None
            if w is None
            else _check_wind(w, WIND_DT, runs[i].plant or PlantSettings(), field=f"winds[{i}]")
            for i, w in enumerate(winds)
        ]
    return _batch_with_host(
        runs, list(range(len(runs))), settings=settings, record=record,
        record_every=record_every, threads=threads, chunk_size=None, tol=tol,
        steady_last=steady_last, constraints=constraints, max_record_bytes=4e9,
        backend=backend, winds=winds,
    )  # fmt: skip


def _batch_with_host(
    runs: list[Run],
    host: list[int],
    *,
    settings: SimSettings | None,
    record: Any,
    record_every: int | None,
    threads: int | None,
    chunk_size: int | None,
    tol: float,
    steady_last: float,
    constraints: Constraints | None,
    max_record_bytes: float,
    backend: str,
    winds: Sequence[np.ndarray | None] | None = None,
) -> BatchResult:
    """:func:`simulate_batch` of runs some of whose controllers run on the host: those in
    worker processes (``threads`` of them, :func:`quadblf.sim.host.host_batch`), the
    compiled ones as always; one result, in the runs' order. ``winds``: each host run's
    wind series (see :func:`simulate_host_runs`); only host runs may have one."""
    from .host_batch import host_batch

    if backend != "cpu":
        name = runs[host[0]].controller.name
        raise ConfigError(
            "backend", backend, f"cpu: the {name} controller runs on the host, not on a GPU"
        )
    settings = settings or SimSettings()
    if not isinstance(settings, SimSettings):
        raise ConfigError("settings", settings, "a quadblf.SimSettings")
    tol = check_positive("tol", tol, "m")
    steady_last = check_positive("steady_last", steady_last, "s")
    rec_every, n_workers = _check_counts(settings, record_every, threads, chunk_size)
    n = len(runs)
    slot = _record_slots(record, n)
    for i in host:  # the rate against the step, before anything runs
        runs[i].controller.period(settings.dt)  # type: ignore[attr-defined]
    bounds = np.stack([_default_constraints(r.controller, constraints).bounds() for r in runs])
    met = np.empty((n, MT.NM))
    results: dict[int, SimResult] = {}
    tic = time.perf_counter()
    on_host = set(host)
    compiled_runs = [i for i in range(n) if i not in on_host]
    if compiled_runs:
        sub = [runs[i] for i in compiled_runs]
        keep = [j for j, i in enumerate(compiled_runs) if slot[i] >= 0]
        part = simulate_arrays(
            pack_runs(sub, constraints=constraints), settings=settings, record=keep or None,
            record_every=rec_every, threads=threads, chunk_size=chunk_size, tol=tol,
            steady_last=steady_last, max_record_bytes=max_record_bytes, runs=sub,
        )  # fmt: skip
        met[compiled_runs] = part.values
        results.update({compiled_runs[j]: r for j, r in part.results.items()})
    rows, recorded = host_batch(
        runs, host, settings, bounds, (float(tol), float(steady_last)), rec_every, slot,
        n_workers, winds,
    )  # fmt: skip
    met[host] = rows
    results.update(recorded)
    wall = time.perf_counter() - tic
    return BatchResult(
        values=met,
        results=dict(sorted(results.items())),
        runs=runs,
        bounds=bounds,
        settings={
            "simulation": asdict(settings),
            **dict(record_every=rec_every, tol=tol, steady_last=steady_last, backend=backend),
            "threads": int(n_workers),
            "chunk_size": None if chunk_size is None else int(chunk_size),
        },
        wall_time=wall,
    )
