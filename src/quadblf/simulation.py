"""Closed-loop simulation: fixed-step RK4 with zero-order-hold control.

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
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

from . import _layout as L
from .control.base import Controller
from .control.dispatch import controller_constrain, controller_eval, controller_needs_state
from .dynamics import (
    PlantSettings,
    actuate,
    mix_kernel,
    omega_r_of,
    pack_plant,
    paper_to_plant_state,
    plant_derivative,
    plant_to_paper_state,
)
from .errors import ConfigError, check_positive, check_range
from .parameters import MAMBO, VehicleParams
from .references import PaperTrajectory, Reference, reference_kernel

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = ["SimSettings", "Status", "SimResult", "simulate", "STATE_NAMES"]

jit = numba.njit(cache=True, error_model="numpy")

STATE_NAMES = (
    "phi",
    "phi_dot",
    "theta",
    "theta_dot",
    "psi",
    "psi_dot",
    "z",
    "z_dot",
    "x",
    "x_dot",
    "y",
    "y_dot",
)
"""Paper state order (eq. 4); angles rad, rates rad/s, positions m (z down)."""

AXES = ("phi", "theta", "psi", "z", "x", "y")
"""Order of the six controlled axes in controller codes and constraints."""

REF_NAMES = (
    tuple(f"{a}_d{s}" for a in ("x", "y", "z") for s in ("", "_dot", "_ddot", "_dddot", "_ddddot"))
    + ("psi_d", "psi_d_dot", "psi_d_ddot")
    + tuple(f"{a}_r{s}" for a in ("phi", "theta") for s in ("", "_dot", "_ddot"))
)


class Status(Enum):
    """How a run ended."""

    COMPLETED = "completed"
    """The run reached its final time."""
    NONFINITE = "non_finite"
    """A state or control value became NaN or infinite."""
    TILT_LIMIT = "tilt_limit"
    """|phi| or |theta| reached the tilt limit (eq. 45 and U1 singular near pi/2)."""
    BARRIER_LEFT = "barrier_left"
    """A barrier controller's tracking error reached its barrier."""


_STATUS_OF_CODE = {
    L.ST_COMPLETED: Status.COMPLETED,
    L.ST_NONFINITE: Status.NONFINITE,
    L.ST_TILT: Status.TILT_LIMIT,
    L.ST_BARRIER: Status.BARRIER_LEFT,
}


@dataclass(frozen=True)
class SimSettings:
    """Integration settings.

    Parameters
    ----------
    duration : float
        Final time (s). Default 30 (paper section 7).
    dt : float
        RK4 step (s). Default 1e-3.
    controller_rate : float or None
        Controller sample rate (Hz). ``None`` (default): every step. The
        Mambo's flight controller runs at 200 Hz; ``1/controller_rate`` must be
        a whole multiple of ``dt``.
    record_every : int
        Keep every n-th step in the result. Default 1.
    tilt_limit : float
        |phi| or |theta| (rad) at which the run stops with
        ``Status.TILT_LIMIT``. Default 85 deg; in (0, pi/2).
    """

    duration: float = 30.0
    dt: float = 1e-3
    controller_rate: float | None = None
    record_every: int = 1
    tilt_limit: float = math.radians(85.0)

    def __post_init__(self) -> None:
        check_positive("simulation.duration", self.duration, "s")
        check_range("simulation.dt", self.dt, 0.0, 0.1, "s", low_open=True)
        if self.dt > self.duration:
            raise ConfigError("simulation.dt", self.dt, f"<= simulation.duration = {self.duration}")
        if self.controller_rate is not None:
            rate = check_positive("simulation.controller_rate", self.controller_rate, "Hz")
            ratio = 1.0 / (rate * self.dt)
            if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
                raise ConfigError(
                    "simulation.controller_rate",
                    self.controller_rate,
                    f"a rate whose period is a whole multiple of dt = {self.dt} s",
                )
        if (
            isinstance(self.record_every, bool)
            or not isinstance(self.record_every, int)
            or self.record_every < 1
        ):
            raise ConfigError("simulation.record_every", self.record_every, "an integer >= 1")
        check_range(
            "simulation.tilt_limit",
            self.tilt_limit,
            0.0,
            math.pi / 2,
            "rad",
            low_open=True,
            high_open=True,
        )

    @property
    def n_steps(self) -> int:
        """Number of RK4 steps."""
        return int(round(self.duration / self.dt))

    @property
    def control_every(self) -> int:
        """Controller period in steps."""
        if self.controller_rate is None:
            return 1
        return int(round(1.0 / (self.controller_rate * self.dt)))


# ---------------------------------------------------------------------------
# kernel
# ---------------------------------------------------------------------------


@jit
def _omega_r(y: np.ndarray, P: np.ndarray, w_held: np.ndarray) -> float:
    if P[L.P_TAU] > 0.0:
        return y[L.NX + 3] + y[L.NX + 1] - y[L.NX + 0] - y[L.NX + 2]
    return omega_r_of(w_held)


@jit
def _derivative(
    t: float,
    y: np.ndarray,
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    nxc: int,
    u_cmd: np.ndarray,
    u_app: np.ndarray,
    w_held: np.ndarray,
    with_controller: bool,
    diag: np.ndarray,
    dy: np.ndarray,
    work: np.ndarray,
) -> None:
    """Derivative of the augmented state (plant + controller states).

    ``diag`` holds the last sample's diagnostics (read only: the held
    commanded attitude). ``work`` is scratch of length ``>= 8 + NX + NREF + 4 + nxc``.
    """
    plant_derivative(y[: L.NXP], u_app, w_held, P, dy[: L.NXP], work[0:8])
    if with_controller and nxc > 0:
        o = 8
        xm = work[o : o + L.NX]
        o += L.NX
        r = work[o : o + L.NREF]
        o += L.NREF
        u_scr = work[o : o + 4]
        o += 4
        xcdot = work[o : o + nxc]
        wr = 0.0
        if controller_needs_state(C):
            reference_kernel(R, t, r)
            plant_to_paper_state(y, P, xm)
            wr = _omega_r(y, P, w_held)
        controller_eval(C, t, xm, y[L.NXP : L.NXP + nxc], r, wr, u_cmd, False, u_scr, xcdot, diag)
        for i in range(nxc):
            dy[L.NXP + i] = xcdot[i]


@jit
def run_kernel(
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    y0: np.ndarray,
    dt: float,
    n_steps: int,
    ctrl_every: int,
    rec_every: int,
    tilt_limit: float,
    rec: np.ndarray,
) -> tuple:
    """Integrate one closed-loop run; rows of ``rec`` receive the record layout.

    After each step the controller's state constraints are applied (the
    discrete part of the adaptive estimates' projection); the number of
    components moved is returned as ``clips``.

    Returns
    -------
    status : int
        ``ST_*`` code.
    n_rec : int
        Rows of ``rec`` written.
    t_event : float
        Time at which the run ended (final time if completed).
    axis : int
        Index of the offending quantity (state index, 12 + control channel,
        tilt axis 0/1, or constrained axis), -1 if none.
    value : float
        Offending value (state, control, angle or error).
    clips : int
        Total number of controller-state components moved by constraints.
    """
    nxc = int(C[L.C_NXC])
    ny = L.NXP + nxc
    y = y0.copy()
    yt = np.empty(ny)
    k1 = np.zeros(ny)
    k2 = np.zeros(ny)
    k3 = np.zeros(ny)
    k4 = np.zeros(ny)
    xm = np.empty(L.NX)
    r = np.empty(L.NREF)
    u_cmd = np.zeros(4)
    u_new = np.zeros(4)
    u_app = np.zeros(4)
    u_rec = np.zeros(4)
    w_held = np.zeros(4)
    w2 = np.zeros(4)
    xcdot_s = np.zeros(max(nxc, 1))
    diag = np.zeros(L.ND)
    work = np.zeros(8 + L.NX + L.NREF + 4 + max(nxc, 1))
    lag = P[L.P_TAU] > 0.0
    mask = 0
    n_rec = 0
    status = L.ST_COMPLETED
    t_event = n_steps * dt
    ev_axis = -1
    ev_val = 0.0
    clips = 0
    for k in range(n_steps + 1):
        t = k * dt
        if abs(y[0]) >= tilt_limit or abs(y[2]) >= tilt_limit:
            status = L.ST_TILT
            t_event = t
            ev_axis = 0 if abs(y[0]) >= tilt_limit else 1
            ev_val = y[2 * ev_axis]
            break
        sample = (k % ctrl_every) == 0
        if sample:
            reference_kernel(R, t, r)
            plant_to_paper_state(y, P, xm)
            wr = _omega_r(y, P, w_held)
            code, axis, value = controller_eval(
                C, t, xm, y[L.NXP : ny], r, wr, u_cmd, True, u_new, xcdot_s, diag
            )
            if code == L.CODE_BARRIER:
                status = L.ST_BARRIER
                t_event = t
                ev_axis = axis
                ev_val = value
                break
            bad = -1
            for i in range(4):
                if not math.isfinite(u_new[i]):
                    bad = i
                    break
            if bad >= 0:
                status = L.ST_NONFINITE
                t_event = t
                ev_axis = L.NX + bad
                ev_val = u_new[bad]
                break
            for i in range(4):
                u_cmd[i] = u_new[i]
            mask = actuate(u_cmd, P, w_held, u_app)
            if lag and k == 0:
                for i in range(4):
                    y[L.NX + i] = w_held[i]
        if k % rec_every == 0:
            row = rec[n_rec]
            row[L.REC_T] = t
            plant_to_paper_state(y, P, xm)
            for i in range(L.NX):
                row[L.REC_X + i] = xm[i]
            reference_kernel(R, t, r)
            for i in range(L.NREF):
                row[L.REC_REF + i] = r[i]
            if lag:
                for i in range(4):
                    wi = y[L.NX + i]
                    w2[i] = wi * abs(wi)
                    row[L.REC_W + i] = wi
                mix_kernel(w2, P[L.P_B], P[L.P_L], P[L.P_D], u_rec)
            else:
                for i in range(4):
                    u_rec[i] = u_app[i]
                    row[L.REC_W + i] = w_held[i]
            for i in range(4):
                row[L.REC_UCMD + i] = u_cmd[i]
                row[L.REC_UAPP + i] = u_rec[i]
            row[L.REC_SAT] = mask
            for i in range(L.ND):
                row[L.REC_DIAG + i] = diag[i]
            for i in range(nxc):
                row[L.REC_XC + i] = y[L.NXP + i]
            n_rec += 1
        if k == n_steps:
            break
        # RK4 with the input held over the step
        h = dt
        _derivative(t, y, P, C, R, nxc, u_cmd, u_app, w_held, not sample, diag, k1, work)
        if sample:
            for i in range(nxc):
                k1[L.NXP + i] = xcdot_s[i]
        for i in range(ny):
            yt[i] = y[i] + 0.5 * h * k1[i]
        _derivative(t + 0.5 * h, yt, P, C, R, nxc, u_cmd, u_app, w_held, True, diag, k2, work)
        for i in range(ny):
            yt[i] = y[i] + 0.5 * h * k2[i]
        _derivative(t + 0.5 * h, yt, P, C, R, nxc, u_cmd, u_app, w_held, True, diag, k3, work)
        for i in range(ny):
            yt[i] = y[i] + h * k3[i]
        _derivative(t + h, yt, P, C, R, nxc, u_cmd, u_app, w_held, True, diag, k4, work)
        bad = -1
        for i in range(ny):
            y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if bad < 0 and not math.isfinite(y[i]):
                bad = i
        if bad >= 0:
            status = L.ST_NONFINITE
            t_event = t + h
            ev_axis = bad
            ev_val = y[bad]
            break
        if nxc > 0:
            clips += controller_constrain(C, y[L.NXP : ny])
    return status, n_rec, t_event, ev_axis, ev_val, clips


# ---------------------------------------------------------------------------
# result
# ---------------------------------------------------------------------------


@dataclass
class SimResult:
    """Everything one closed-loop run produced.

    Attributes
    ----------
    t : (n,) s
        Sample times.
    x : (n, 12)
        Paper-form state (:data:`STATE_NAMES`; Euler-angle rates also for the
        rigid-body plant).
    reference : (n, 24)
        Reference sample (:data:`REF_NAMES`).
    u : (n, 4)
        ``[U1..U4]`` commanded by the controller, held from each sample time.
    u_applied : (n, 4)
        Inputs the plant received (after rotor saturation / motor lag).
    rotor_speeds : (n, 4)
        Signed rotor speeds (rad/s).
    rotor_out_of_range : (n, 4) bool
        Rotors whose *commanded* speed lies outside ``[omega_min, omega_max]``.
    diagnostics : dict of (n,) arrays
        Controller internals: desired angles (``phi_d`` ...), raw commands
        (``phi_c``, ``theta_c``), Lyapunov values, guards.
    controller_states : (n, n_states)
        With names in ``controller_state_names``.
    status : Status
    message : str
    t_end : float
        Time at which the run ended (s).
    event : dict
        ``{"time", "quantity", "value"}`` for an early end, else empty.
    settings : dict
        Every setting of the run (controller, vehicle, plant, reference,
        simulation), as plain data.
    wall_time : float
        Seconds spent in the kernel.
    projection_clips : int
        How many times an integration step carried a projected controller
        state (adaptive estimate) outside its interval and it was put back on
        the bound; 0 when the smooth projection sufficed.
    """

    t: np.ndarray
    x: np.ndarray
    reference: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    rotor_speeds: np.ndarray
    rotor_out_of_range: np.ndarray
    diagnostics: dict[str, np.ndarray]
    controller_states: np.ndarray
    controller_state_names: tuple[str, ...]
    status: Status
    message: str
    t_end: float
    event: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    wall_time: float = 0.0
    projection_clips: int = 0

    @property
    def success(self) -> bool:
        """True if the run reached its final time."""
        return self.status is Status.COMPLETED

    def state(self, name: str) -> np.ndarray:
        """One state by name (e.g. ``"phi"``, ``"z_dot"``), shape (n,)."""
        return self.x[:, STATE_NAMES.index(name)]

    def ref(self, name: str) -> np.ndarray:
        """One reference signal by name (e.g. ``"x_d"``, ``"psi_d_dot"``)."""
        return self.reference[:, REF_NAMES.index(name)]

    @property
    def altitude(self) -> np.ndarray:
        """Height ``-z`` (m): the paper's z points down."""
        return -self.state("z")

    def desired(self, axis: str) -> np.ndarray:
        """Desired value of an axis as the controller tracks it.

        For ``phi`` and ``theta`` this is the controller's ``phi_d``/``theta_d``
        (command-filter output); for the others the reference.
        """
        if axis in ("phi", "theta"):
            return self.diagnostics[f"{axis}_d"]
        return self.ref(f"{axis}_d")

    def tracking_error(self, axis: str) -> np.ndarray:
        """``desired - actual`` for one of ``x, y, z, phi, theta, psi`` (m or rad)."""
        return self.desired(axis) - self.state(axis)

    def columns(self, *, full: bool = False) -> dict[str, np.ndarray]:
        """Recorded signals as named columns (the order of ``timeseries.csv``).

        ``full=True`` adds the reference's jerk and snap.
        """
        cols: dict[str, np.ndarray] = {"t": self.t}
        for n in ("x", "y", "z", "phi", "theta", "psi"):
            cols[n] = self.state(n)
        for n in ("x", "y", "z", "phi", "theta", "psi"):
            cols[f"{n}_d"] = self.desired(n)
        for i in range(4):
            cols[f"U{i + 1}"] = self.u[:, i]
        for n in ("x_dot", "y_dot", "z_dot", "phi_dot", "theta_dot", "psi_dot"):
            cols[n] = self.state(n)
        cols["altitude"] = 0.0 - self.state("z")
        for n in REF_NAMES:
            if n in cols:
                continue
            v = self.ref(n)
            attitude_ref = n.startswith(("phi_r", "theta_r"))
            if full or (attitude_ref and np.any(v != 0.0)) or not (attitude_ref or "ddd" in n):
                cols[n] = v
        for i in range(4):
            cols[f"U{i + 1}_applied"] = self.u_applied[:, i]
        for i in range(4):
            cols[f"w{i + 1}"] = self.rotor_speeds[:, i]
        cols["rotor_out_of_range"] = self.rotor_out_of_range.any(axis=1).astype(int)
        for n, v in self.diagnostics.items():
            if n not in cols:
                cols[n] = v
        for j, n in enumerate(self.controller_state_names):
            cols[n] = self.controller_states[:, j]
        return cols

    def to_dataframe(self, *, full: bool = False) -> pd.DataFrame:
        """Signals as a :class:`pandas.DataFrame` (see :meth:`columns`), SI units, angles in rad."""
        import pandas as pd

        return pd.DataFrame(self.columns(full=full))

    def metrics(self, **kwargs: Any) -> dict[str, Any]:
        """Summary metrics (see :func:`quadblf.metrics.summary`)."""
        from .metrics import summary

        return summary(self, **kwargs)

    def save(self, directory: str | Path, *, metrics: dict[str, Any] | None = None) -> Path:
        """Write ``timeseries.csv`` and ``metrics.json`` into ``directory``.

        Files are written under temporary names and renamed, so a directory
        never holds a partial file.
        """
        from .io import save_result

        return save_result(self, Path(directory), metrics=metrics)


# ---------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------


def _event_quantity(status: Status, axis: int) -> str:
    if status is Status.NONFINITE:
        return STATE_NAMES[axis] if axis < L.NX else f"U{axis - L.NX + 1}"
    if status is Status.TILT_LIMIT:
        return ("phi", "theta")[axis]
    if status is Status.BARRIER_LEFT:
        return AXES[axis]
    return ""


def simulate(
    controller: Controller,
    reference: Reference | None = None,
    *,
    vehicle: VehicleParams = MAMBO,
    plant: PlantSettings | None = None,
    settings: SimSettings | None = None,
    x0: np.ndarray | None = None,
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
    x0 : (12,) array, optional
        Initial paper-form state; default all zero (paper section 7).

    Returns
    -------
    SimResult
    """
    reference = reference if reference is not None else PaperTrajectory()
    plant = plant or PlantSettings()
    settings = settings or SimSettings()
    if not isinstance(controller, Controller):
        raise ConfigError("controller", controller, "a quadblf.control.Controller")
    if x0 is None:
        x0 = np.zeros(L.NX)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (L.NX,):
        raise ConfigError("x0", x0.shape, "shape (12,)")
    if not np.all(np.isfinite(x0)):
        raise ConfigError("x0", x0.tolist(), "finite values")
    if max(abs(x0[0]), abs(x0[2])) >= settings.tilt_limit:
        raise ConfigError(
            "x0", x0.tolist(), f"|phi|, |theta| < tilt_limit = {settings.tilt_limit:.4g} rad"
        )

    P = pack_plant(vehicle, plant)
    C = controller.pack(vehicle)
    R = reference.pack()
    xc0 = controller.initial_state(x0, reference, vehicle)
    nxc = xc0.size
    y0 = np.zeros(L.NXP + nxc)
    xp0 = np.empty(L.NX)
    paper_to_plant_state(x0, P, xp0)
    y0[: L.NX] = xp0
    y0[L.NXP :] = xc0
    n_steps = settings.n_steps
    n_rec_max = n_steps // settings.record_every + 1
    rec = np.zeros((n_rec_max, L.REC_XC + nxc))
    tic = time.perf_counter()
    code, n_rec, t_event, axis, value, clips = run_kernel(
        P,
        C,
        R,
        y0,
        settings.dt,
        n_steps,
        settings.control_every,
        settings.record_every,
        settings.tilt_limit,
        rec,
    )
    wall = time.perf_counter() - tic
    rec = rec[:n_rec]
    status = _STATUS_OF_CODE[int(code)]
    event: dict[str, Any] = {}
    if status is Status.COMPLETED:
        message = f"completed at t = {t_event:.6g} s"
    else:
        quantity = _event_quantity(status, int(axis))
        event = {"time": float(t_event), "quantity": quantity, "value": float(value)}
        if status is Status.NONFINITE:
            message = f"{quantity} became non-finite at t = {t_event:.6g} s"
        elif status is Status.TILT_LIMIT:
            message = (
                f"|{quantity}| = {abs(value):.4g} rad reached the tilt limit "
                f"{settings.tilt_limit:.4g} rad at t = {t_event:.6g} s"
            )
        else:
            message = f"the {quantity} error {value:.6g} reached its barrier at t = {t_event:.6g} s"
    names = controller.diagnostic_names()
    diagnostics = {n: rec[:, L.REC_DIAG + L.DIAG_NAMES.index(n)].copy() for n in names}
    sat = rec[:, L.REC_SAT].astype(np.int64)
    out_of_range = np.stack([(sat >> i) & 1 for i in range(4)], axis=1).astype(bool)
    return SimResult(
        t=rec[:, L.REC_T].copy(),
        x=rec[:, L.REC_X : L.REC_X + L.NX].copy(),
        reference=rec[:, L.REC_REF : L.REC_REF + L.NREF].copy(),
        u=rec[:, L.REC_UCMD : L.REC_UCMD + 4].copy(),
        u_applied=rec[:, L.REC_UAPP : L.REC_UAPP + 4].copy(),
        rotor_speeds=rec[:, L.REC_W : L.REC_W + 4].copy(),
        rotor_out_of_range=out_of_range,
        diagnostics=diagnostics,
        controller_states=rec[:, L.REC_XC : L.REC_XC + nxc].copy(),
        controller_state_names=controller.state_names(),
        status=status,
        message=message,
        t_end=float(t_event) if status is not Status.COMPLETED else float(rec[-1, L.REC_T]),
        event=event,
        settings={
            "controller": controller.to_dict(),
            "vehicle": vehicle.to_dict(),
            "plant": asdict(plant),
            "reference": reference.to_dict(),
            "simulation": asdict(settings),
        },
        wall_time=wall,
        projection_clips=int(clips),
    )
