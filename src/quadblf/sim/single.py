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
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import _layout as L
from .._compile.jit import engine, inline_kernel, kernel, loop_kernel
from .._compile.specialize import instantiate, single_run_tag
from .._names import AXES, REF_NAMES, STATE_NAMES
from ..control.base import Controller
from ..control.dispatch import Kernels, controller_constrain, controller_eval
from ..control.registry import check_registered
from ..errors import ConfigError, check_int, check_positive, check_range, escape
from ..files import check_result_files, save_result
from ..model.disturbances import WIND_DT, add_measurement_noise, add_wind_drag, noise_active
from ..model.dynamics import (
    PlantSettings,
    actuate,
    mix_scalar,
    omega_r_of,
    pack_plant,
    paper_to_plant_state,
    plant_rhs,
    plant_to_paper_state,
)
from ..model.parameters import MAMBO, VehicleParams
from ..references import PaperTrajectory, Reference, reference_kernel
from ..results.online import measure_nothing, metrics_finish, metrics_row, metrics_start, ring_size
from ..results.status import STATUS_OF_CODE, Status, event_quantity, status_message

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = [
    "SimSettings",
    "Status",
    "SimResult",
    "simulate",
    "check_record_size",
    "run_kernel_for",
    "load_result",
    "STATE_NAMES",
    "AXES",
    "REF_NAMES",
]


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
    max_steps : int
        Largest number of RK4 steps (``duration / dt``) a run may take: a bound
        on the work asked for, checked here, before anything is allocated.
        Default 10^8 (about a minute of computing); raise it for longer runs.
    """

    duration: float = 30.0
    dt: float = 1e-3
    controller_rate: float | None = None
    record_every: int = 1
    tilt_limit: float = math.radians(85.0)
    max_steps: int = 100_000_000

    def __post_init__(self) -> None:
        duration = check_positive("simulation.duration", self.duration, "s")
        dt = check_range("simulation.dt", self.dt, 0.0, 0.1, "s", low_open=True)
        if dt > duration:
            raise ConfigError("simulation.dt", self.dt, f"<= simulation.duration = {self.duration}")
        max_steps = check_int("simulation.max_steps", self.max_steps, 1)
        steps = duration / dt
        if steps > max_steps:
            raise ConfigError(
                "simulation.duration",
                self.duration,
                f"at most simulation.max_steps = {max_steps:.3g} RK4 steps, but duration / dt "
                f"= {steps:.3g}: shorten the run, lengthen dt, or raise simulation.max_steps",
            )
        if self.controller_rate is not None:
            rate = check_positive("simulation.controller_rate", self.controller_rate, "Hz")
            # the period 1/rate lies in [dt, duration]; the products cannot overflow
            if rate * dt > 1.0 + 1e-9 or rate * duration < 1.0:
                raise ConfigError(
                    "simulation.controller_rate",
                    self.controller_rate,
                    f"a rate in [1/duration, 1/dt] = [{1 / duration:.4g}, {1 / dt:.4g}] Hz",
                )
            ratio = 1.0 / (rate * dt)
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


@kernel
def _omega_r(y: np.ndarray, P: np.ndarray, w_held: np.ndarray) -> float:
    if P[L.P_TAU] > 0.0:
        return y[L.NX + 3] + y[L.NX + 1] - y[L.NX + 0] - y[L.NX + 2]
    return omega_r_of(w_held)


_CHUNK = 256  # recorded rows buffered row-major before they go to the signal-major record


@inline_kernel
def _record(
    rec: np.ndarray,
    j: int,
    t: float,
    xm: np.ndarray,
    r: np.ndarray,
    y: np.ndarray,
    yc: np.ndarray,
    nxc: int,
    u_cmd: np.ndarray,
    u_app: np.ndarray,
    w_held: np.ndarray,
    mask: int,
    diag: np.ndarray,
    lag: bool,
    b: float,
    l: float,
    d: float,
) -> None:
    """Write recorded row ``j`` into the row-major chunk buffer ``rec`` (``rec[j, REC_*]``)."""
    rec[j, L.REC_T] = t
    for i in range(L.NX):
        rec[j, L.REC_X + i] = xm[i]
    for i in range(L.NREF):
        rec[j, L.REC_REF + i] = r[i]
    if lag:
        w1 = y[L.NX + 0]
        w2 = y[L.NX + 1]
        w3 = y[L.NX + 2]
        w4 = y[L.NX + 3]
        rec[j, L.REC_W + 0] = w1
        rec[j, L.REC_W + 1] = w2
        rec[j, L.REC_W + 2] = w3
        rec[j, L.REC_W + 3] = w4
        ua1, ua2, ua3, ua4 = mix_scalar(
            w1 * abs(w1), w2 * abs(w2), w3 * abs(w3), w4 * abs(w4), b, l, d
        )
    else:
        for i in range(4):
            rec[j, L.REC_W + i] = w_held[i]
        ua1 = u_app[0]
        ua2 = u_app[1]
        ua3 = u_app[2]
        ua4 = u_app[3]
    for i in range(4):
        rec[j, L.REC_UCMD + i] = u_cmd[i]
    rec[j, L.REC_UAPP + 0] = ua1
    rec[j, L.REC_UAPP + 1] = ua2
    rec[j, L.REC_UAPP + 2] = ua3
    rec[j, L.REC_UAPP + 3] = ua4
    rec[j, L.REC_SAT] = mask
    for i in range(L.ND):
        rec[j, L.REC_DIAG + i] = diag[i]
    for i in range(nxc):
        rec[j, L.REC_XC + i] = yc[i]


@kernel
def _flush(buf: np.ndarray, n: int, rec: np.ndarray, first: int) -> None:
    """Copy ``n`` rows of the chunk buffer into columns ``first ..`` of the signal-major record.

    Writing each recorded row straight into the signal-major record touches
    every signal's stream at every step (70 streams, too many for the hardware
    prefetchers; it doubled the cost of a run); a chunk of rows is copied one
    signal at a time instead.
    """
    for i in range(rec.shape[0]):
        for j in range(n):
            rec[i, first + j] = buf[j, i]


@inline_kernel
def _stage(
    t: float,
    y: np.ndarray,
    yc: np.ndarray,
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    u_cmd: np.ndarray,
    u_app: np.ndarray,
    w_held: np.ndarray,
    with_controller: bool,
    ref_ready: bool,
    diag: np.ndarray,
    dy: np.ndarray,
    dyc: np.ndarray,
    xm: np.ndarray,
    r: np.ndarray,
    u_scr: np.ndarray,
    wind: np.ndarray,
    noise: np.ndarray,
    noisy: bool,
) -> None:
    """Derivative of the augmented state at one RK4 stage.

    Plant part into ``dy``; with ``with_controller``, the controller-state
    derivatives into ``dyc`` (the held command ``u_cmd`` and the held
    commanded attitude in ``diag``, read only). Controllers whose state
    dynamics depend on the plant (adaptive) also get the reference at ``t``,
    which is taken as already in ``r`` when ``ref_ready`` (RK4 stages 2 and 3
    share their time). The wind's drag (``wind``, see
    :func:`~quadblf.model.disturbances.add_wind_drag`) acts on the plant; the
    controller sees the stage state plus the measurement noise held since the
    last sample (``noise``, when ``noisy``).
    """
    plant_rhs(y, u_app, w_held, P, dy)
    add_wind_drag(t, y, P, wind, dy)
    if with_controller:
        wr = 0.0
        if C[L.C_NEEDS_PLANT] != 0.0:
            if not ref_ready:
                reference_kernel(R, t, r)
            plant_to_paper_state(y, P, xm)
            if noisy:
                for i in range(L.NX):
                    xm[i] += noise[i]
            wr = _omega_r(y, P, w_held)
        controller_eval(C, t, xm, yc, r, wr, u_cmd, False, u_scr, dyc, diag)


@inline_kernel
def _rk4_step(
    t: float,
    h: float,
    y: np.ndarray,
    yc: np.ndarray,
    nxc: int,
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    u_cmd: np.ndarray,
    u_app: np.ndarray,
    w_held: np.ndarray,
    sample: bool,
    xcdot_s: np.ndarray,
    diag: np.ndarray,
    yt: np.ndarray,
    yct: np.ndarray,
    k1: np.ndarray,
    k2: np.ndarray,
    k3: np.ndarray,
    k4: np.ndarray,
    c1: np.ndarray,
    c2: np.ndarray,
    c3: np.ndarray,
    c4: np.ndarray,
    xm_s: np.ndarray,
    r_s: np.ndarray,
    u_scr: np.ndarray,
    wind: np.ndarray,
    noise: np.ndarray,
    noisy: bool,
) -> int:
    """One RK4 step of the augmented state ``(y, yc)`` from ``t`` to ``t + h``, in place.

    The input ``u_cmd``/``u_app``/``w_held`` is held over the step. At a
    controller sample (``sample``) the controller-state derivatives of the
    first stage are ``xcdot_s``, which the law wrote at the sample; otherwise
    the first stage evaluates them. ``yt`` .. ``u_scr`` are work space. The
    one step shared by :func:`run_kernel` (single runs and batches) and the
    Gymnasium environments (:mod:`quadblf.envs`).

    Returns
    -------
    int
        -1, or the first augmented-state index that became non-finite.
    """
    hh = 0.5 * h
    h6 = h / 6.0
    # one stage call in a loop, not four inlined copies: a quarter of the stage code
    # for numba and LLVM to compile, per controller
    for st in range(4):
        if st == 0:
            ts, yy, yyc, kk, cc = t, y, yc, k1, c1
        elif st == 1:
            ts, yy, yyc, kk, cc = t + hh, yt, yct, k2, c2
        elif st == 2:
            ts, yy, yyc, kk, cc = t + hh, yt, yct, k3, c3
        else:
            ts, yy, yyc, kk, cc = t + h, yt, yct, k4, c4
        _stage(
            ts,
            yy,
            yyc,
            P,
            C,
            R,
            u_cmd,
            u_app,
            w_held,
            st > 0 or not sample,
            st == 2,
            diag,
            kk,
            cc,
            xm_s,
            r_s,
            u_scr,
            wind,
            noise,
            noisy,
        )
        if st == 0 and sample:
            for i in range(nxc):
                c1[i] = xcdot_s[i]
        f = h if st == 2 else hh
        if st < 3:
            for i in range(L.NXP):
                yt[i] = y[i] + f * kk[i]
            for i in range(nxc):
                yct[i] = yc[i] + f * cc[i]
    bad = -1
    for i in range(L.NXP):
        y[i] += h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if bad < 0 and not math.isfinite(y[i]):
            bad = i
    for i in range(nxc):
        yc[i] += h6 * (c1[i] + 2.0 * c2[i] + 2.0 * c3[i] + c4[i])
        if bad < 0 and not math.isfinite(yc[i]):
            bad = L.NXP + i
    return bad


@engine
def run_kernel(
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    y0: np.ndarray,
    wind: np.ndarray,
    dt: float,
    n_steps: int,
    ctrl_every: int,
    rec_every: int,
    tilt_limit: float,
    rec: np.ndarray,
    met: np.ndarray,
    bounds: np.ndarray,
    tol: float,
    steady_last: float,
) -> tuple:
    """Integrate one closed-loop run (the one kernel behind single runs and batches).

    Parameters
    ----------
    P, C, R : (NP,), (NC,), (NR,)
        Plant, controller and reference vectors (``quadblf._layout``).
    y0 : (NXP + C[C_NXC],)
        Augmented initial state: 16 plant states (12 rigid-body, 4 motor)
        followed by the controller states.
    wind : (n_w, 3)
        Wind velocity samples (m/s, paper frame) every ``P[P_WDT]`` s, acting
        through the drag ``P[P_DRAG]``; unused when ``P[P_WDT] = 0``.
    dt, n_steps, ctrl_every, rec_every, tilt_limit
        Step (s), number of steps, controller period and record period (in
        steps), tilt limit (rad).
    rec : (REC_XC + nxc, n_rows)
        Signal-major record: column ``j`` receives the ``j``-th recorded step
        (every ``rec_every``-th). ``n_rows = 0``: nothing recorded.
    met : (NM,) or (0,)
        Receives the per-run metrics of :mod:`quadblf.results.online`
        (computed at every step, whatever ``rec_every``); size 0: none.
    bounds : (12,)
        Constraint bounds ``[lower (6), upper (6)]`` for the metrics.
    tol, steady_last : float
        Convergence tolerance (m) and the final window of the steady U1 (s).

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
        Index of the offending quantity (augmented-state index,
        ``EV_CONTROL`` + control channel, tilt axis 0/1, or constrained axis),
        -1 if none.
    value : float
        Offending value (state, control, angle or error).
    clips : int
        Total number of controller-state components moved by constraints.
    """
    W, buf, acc, ring = _work_arrays(rec, met, dt, steady_last)
    return _run_loop(
        P,
        C,
        R,
        y0,
        wind,
        dt,
        n_steps,
        ctrl_every,
        rec_every,
        tilt_limit,
        rec,
        met,
        bounds,
        tol,
        steady_last,
        W,
        buf,
        acc,
        ring,
    )


# rows of the run's work array (views of one allocation: no reference counting in the loop)
_W_WIDTH = max(L.NXP, L.NXC_MAX, L.NREF, L.ND)
(
    _W_Y,
    _W_YC,
    _W_YT,
    _W_YCT,
    _W_K1,
    _W_K2,
    _W_K3,
    _W_K4,
    _W_C1,
    _W_C2,
    _W_C3,
    _W_C4,
    _W_XM,
    _W_R,
    _W_XMS,
    _W_RS,
    _W_UCMD,
    _W_UNEW,
    _W_UAPP,
    _W_USCR,
    _W_WHELD,
    _W_XCDOT,
    _W_DIAG,
    _W_XN,
    _W_NOISE,
) = range(25)
_W_ROWS = 25


def work_arrays(rec: np.ndarray, met: np.ndarray, dt: float, steady_last: float) -> tuple:
    """The work arrays :func:`_run_loop` takes after the arguments of :func:`run_kernel`.

    ``W`` (the loop's state, stages and scratch, one row each), ``buf`` (the
    record's chunk buffer), ``acc`` and ``ring`` (the online metrics'
    accumulators): allocated by :func:`run_kernel` for each run of a batch, and
    by :func:`simulate`, which calls the loop itself.
    """
    record = rec.shape[1] > 0
    measure = met.shape[0] > 0
    W = np.zeros((_W_ROWS, _W_WIDTH))
    buf = np.empty((_CHUNK if record else 1, rec.shape[0]))
    acc = np.zeros(L.NA)
    ring = np.zeros((2, ring_size(steady_last, dt) if measure else 1))
    return W, buf, acc, ring


_work_arrays = engine(work_arrays)
""":func:`work_arrays` compiled, for :func:`run_kernel` (:func:`simulate` calls it as
Python: nothing to compile)."""


@loop_kernel
def _run_loop(
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    y0: np.ndarray,
    wind: np.ndarray,
    dt: float,
    n_steps: int,
    ctrl_every: int,
    rec_every: int,
    tilt_limit: float,
    rec: np.ndarray,
    met: np.ndarray,
    bounds: np.ndarray,
    tol: float,
    steady_last: float,
    W: np.ndarray,
    buf: np.ndarray,
    acc: np.ndarray,
    ring: np.ndarray,
) -> tuple:
    """The time loop of :func:`run_kernel`, on preallocated work arrays."""
    nxc = int(C[L.C_NXC])
    y = W[_W_Y, : L.NXP]
    yc = W[_W_YC]
    for i in range(L.NXP):
        y[i] = y0[i]
    for i in range(nxc):
        yc[i] = y0[L.NXP + i]
    yt = W[_W_YT, : L.NXP]
    yct = W[_W_YCT]
    k1 = W[_W_K1, : L.NXP]
    k2 = W[_W_K2, : L.NXP]
    k3 = W[_W_K3, : L.NXP]
    k4 = W[_W_K4, : L.NXP]
    c1 = W[_W_C1]
    c2 = W[_W_C2]
    c3 = W[_W_C3]
    c4 = W[_W_C4]
    xm = W[_W_XM, : L.NX]  # paper-form state at the current step
    r = W[_W_R, : L.NREF]  # reference at the current step
    xm_s = W[_W_XMS, : L.NX]  # ... and at RK4 stages
    r_s = W[_W_RS, : L.NREF]
    u_cmd = W[_W_UCMD, :4]
    u_new = W[_W_UNEW, :4]
    u_app = W[_W_UAPP, :4]
    u_scr = W[_W_USCR, :4]
    w_held = W[_W_WHELD, :4]
    xcdot_s = W[_W_XCDOT]
    diag = W[_W_DIAG, : L.ND]
    xn = W[_W_XN, : L.NX]  # the state the controller sees (with measurement noise)
    noise = W[_W_NOISE, : L.NX]  # the noise drawn at the last sample
    noisy = noise_active(P)
    record = rec.shape[1] > 0
    n_buf = 0
    measure = met.shape[0] > 0
    if measure:
        metrics_start(met, acc)
    blf = C[L.C_V2] != 0.0  # the V2 diagnostic at t = 0 is a metric
    lag = P[L.P_TAU] > 0.0
    b = P[L.P_B]
    l = P[L.P_L]
    d = P[L.P_D]
    mask = 0
    # int(0), not 0: a literal 0 makes numba compile the callees these reach (_flush,
    # metrics_finish) once more, for the literal, before the loop's type is settled
    n_rec = int(0)  # noqa: UP018
    status = L.ST_COMPLETED
    t_event = n_steps * dt
    ev_axis = -1
    ev_val = 0.0
    clips = int(0)  # noqa: UP018
    h = dt
    to_sample = 0  # steps until the next controller sample
    to_record = 0 if record else -1  # steps until the next recorded row
    for k in range(n_steps + 1):
        t = k * dt
        if abs(y[0]) >= tilt_limit or abs(y[2]) >= tilt_limit:
            status = L.ST_TILT
            t_event = t
            ev_axis = 0 if abs(y[0]) >= tilt_limit else 1
            ev_val = y[2 * ev_axis]
            break
        sample = to_sample == 0
        if sample:
            to_sample = ctrl_every
            reference_kernel(R, t, r)
            plant_to_paper_state(y, P, xm)
            wr = _omega_r(y, P, w_held)
            xs = xm  # what the controller measures
            if noisy:
                for i in range(L.NX):
                    xn[i] = xm[i]
                add_measurement_noise(P, k, xn, noise)
                xs = xn
            # one call site: the law is compiled into the loop once
            code, axis, value = controller_eval(
                C, t, xs, yc, r, wr, u_cmd, True, u_new, xcdot_s, diag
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
                ev_axis = L.EV_CONTROL + bad
                ev_val = u_new[bad]
                break
            for i in range(4):
                u_cmd[i] = u_new[i]
            mask = actuate(u_cmd, P, w_held, u_app)
            if lag and k == 0:
                for i in range(4):
                    y[L.NX + i] = w_held[i]
        to_sample -= 1
        row = to_record == 0
        if (row or measure) and not sample:
            # else xm and r hold this step's values already
            plant_to_paper_state(y, P, xm)
            reference_kernel(R, t, r)
        if measure:
            metrics_row(met, acc, ring, k, t, xm, r, diag, u_cmd, mask, bounds, tol, blf)
        if row:
            to_record = rec_every
            _record(
                buf, n_buf, t, xm, r, y, yc, nxc, u_cmd, u_app, w_held, mask, diag, lag, b, l, d
            )
            n_buf += 1
            if n_buf == _CHUNK:
                _flush(buf, n_buf, rec, n_rec)
                n_rec += n_buf
                n_buf = 0
        to_record -= 1
        if k == n_steps:
            break
        bad = _rk4_step(
            t, h, y, yc, nxc, P, C, R, u_cmd, u_app, w_held, sample, xcdot_s, diag,
            yt, yct, k1, k2, k3, k4, c1, c2, c3, c4, xm_s, r_s, u_scr, wind, noise, noisy,
        )  # fmt: skip
        if bad >= 0:
            status = L.ST_NONFINITE
            t_event = t + h
            ev_axis = bad
            ev_val = y[bad] if bad < L.NXP else yc[bad - L.NXP]
            break
        clips += controller_constrain(C, yc)
    if n_buf > 0:
        _flush(buf, n_buf, rec, n_rec)
        n_rec += n_buf
    if measure:
        metrics_finish(met, acc, ring, dt, steady_last, status, t_event, ev_axis, ev_val, clips)
    return status, n_rec, t_event, ev_axis, ev_val, clips


_COPIES: dict[str, dict[str, Any]] = {}
_COPYING = threading.Lock()


def _copies(tag: str, names: tuple[str, ...], overrides: dict[str, Any]) -> dict[str, Any]:
    """The copies of the kernels ``names`` with ``overrides`` (:func:`~quadblf._compile.specialize.
    instantiate`), named by ``tag``: made on first use and kept for the process."""
    try:
        return _COPIES[tag]
    except KeyError:
        pass
    with _COPYING:  # threads simulating at once make one copy (compiled once), not one each
        if tag not in _COPIES:
            _COPIES[tag] = instantiate(globals(), names, overrides, tag)
    return _COPIES[tag]


def _measuring_copies(kernels: Kernels) -> dict[str, Any]:
    """The loop and :func:`run_kernel` bound to a controller, with the online metrics."""
    return _copies(
        kernels.tag,
        ("_stage", "_rk4_step", "_run_loop", "run_kernel"),
        {"controller_eval": kernels.eval, "controller_constrain": kernels.constrain},
    )


def run_kernel_for(kernels: Kernels) -> Any:
    """:func:`run_kernel` compiled for one controller (its law called directly).

    ``kernels``: the controller's :class:`~quadblf.control.dispatch.Kernels`
    (``Controller.kernels()``). The copy of the loop is made on first use and
    kept for the process; numba caches its machine code on disk
    (:mod:`quadblf._compile.specialize`).
    """
    return _measuring_copies(kernels)["run_kernel"]


def single_loop_for(kernels: Kernels) -> Any:
    """:func:`_run_loop` compiled for one controller's single runs (:func:`simulate`).

    A copy of its own (tag :func:`~quadblf._compile.specialize.single_run_tag`), whose
    online metrics are :func:`~quadblf.results.online.measure_nothing`, which does
    nothing: :func:`simulate` measures the record, and passes no metric
    vector, so the metrics need not be compiled into it. Batches and the GPU
    backend, which do measure online, use :func:`run_kernel_for`'s copy.
    """
    return _copies(
        single_run_tag(kernels.tag),
        ("_stage", "_rk4_step", "_run_loop"),
        {
            "controller_eval": kernels.eval,
            "controller_constrain": kernels.constrain,
            "metrics_start": measure_nothing,
            "metrics_row": measure_nothing,
            "metrics_finish": measure_nothing,
        },
    )["_run_loop"]


def run_loop_for(kernels: Kernels) -> Any:
    """:func:`_run_loop` compiled for one controller: the allocation-free time loop
    that :func:`run_kernel_for` wraps (the GPU backend, :mod:`quadblf.sim.gpu`, calls it
    with work arrays of its own)."""
    return _measuring_copies(kernels)["_run_loop"]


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
    compact_every : int or None
        None for every sample of the run; k for a run read back from a
        ``compact`` save (:data:`quadblf.files.TIMESERIES_FORMATS`), which keeps
        every k-th sample and the last, in float32, for plotting. The metrics
        of such a run are those of its ``metrics.json`` (computed from every
        sample before saving), not those of these samples.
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
    compact_every: int | None = None

    def __repr__(self) -> str:
        ctrl = self.settings.get("controller", {}).get("controller", "?")
        ref = self.settings.get("reference", {}).get("type", "?")
        return (
            f"SimResult(controller={ctrl!r}, reference={ref!r}, status={self.status.value!r}, "
            f"t_end={self.t_end:.6g}, samples={self.t.size}, message={self.message!r})"
        )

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
        (command-filter output); zero for a controller that declares no such
        diagnostic (as the batch metrics measure it); for the others the
        reference.
        """
        if axis in ("phi", "theta"):
            d = self.diagnostics.get(f"{axis}_d")
            return d if d is not None else np.zeros_like(self.t)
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
        """Summary metrics (see :func:`quadblf.results.metrics.summary`)."""
        from ..results.metrics import summary

        return summary(self, **kwargs)

    def save(
        self,
        directory: str | Path,
        *,
        metrics: dict[str, Any] | None = None,
        timeseries: str = "csv",
    ) -> Path:
        """Write the time series (``timeseries`` = ``csv``, ``parquet`` or ``none``) and
        ``metrics.json`` into ``directory``.

        Files are written under temporary names and renamed, so a directory
        never holds a partial file.
        """
        return save_result(self, Path(directory), metrics=metrics, timeseries=timeseries)

    @classmethod
    def load(cls, directory: str | Path) -> SimResult:
        """Read a run folder written by :meth:`save` (see :func:`load_result`)."""
        return load_result(directory)


# ---------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------


_STILL_AIR = np.zeros((1, 3))


def check_record_size(
    controller: Controller, settings: SimSettings, max_record_bytes: float = 4e9
) -> int:
    """The rows a run records, checked to fit ``max_record_bytes`` (see :func:`simulate`).

    Raises
    ------
    ConfigError
        With the size the run needs and the ``record_every`` that fits.
    """
    n_rows = settings.n_steps // settings.record_every + 1
    rec_bytes = 8.0 * (L.REC_XC + controller.n_states) * n_rows
    if rec_bytes > check_positive("max_record_bytes", max_record_bytes, "B"):
        keep = math.ceil(rec_bytes / max_record_bytes * settings.record_every)
        raise ConfigError(
            "simulation.duration",
            settings.duration,
            f"a record below max_record_bytes = {max_record_bytes:.3g} B (this run needs "
            f"{rec_bytes:.3g} B for {n_rows} rows): set simulation.record_every >= {keep} "
            "or raise max_record_bytes",
        )
    return n_rows


def _check_type(name: str, value: Any, cls: type, allowed: str) -> None:
    """Refuse an argument of the wrong type at entry, not as an AttributeError deep inside."""
    if not isinstance(value, cls):
        raise ConfigError(name, value, allowed)


def _check_wind(wind: Any, wind_dt: float, plant: PlantSettings) -> np.ndarray:
    """The wind samples as a C-contiguous (n, 3) array, checked; still air for None."""
    if wind is None:
        return _STILL_AIR
    W = np.ascontiguousarray(np.asarray(wind, dtype=float))
    if W.ndim != 2 or W.shape[1] != 3 or W.shape[0] < 1:
        raise ConfigError("wind", W.shape, "an array of shape (n, 3) (m/s, paper frame)")
    if not np.all(np.isfinite(W)):
        raise ConfigError("wind", "non-finite samples", "finite wind velocities")
    check_positive("wind_dt", wind_dt, "s")
    if plant.drag_area <= 0.0:
        raise ConfigError(
            "plant.drag_area", plant.drag_area, "> 0 (m^2) for the wind to act on the plant"
        )
    return W


def simulate(
    controller: Controller,
    reference: Reference | None = None,
    *,
    vehicle: VehicleParams = MAMBO,
    plant: PlantSettings | None = None,
    settings: SimSettings | None = None,
    x0: np.ndarray | None = None,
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
    x0 : (12,) array, optional
        Initial paper-form state; default all zero (paper section 7).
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
    _check_type("vehicle", vehicle, VehicleParams, "a VehicleParams (e.g. MAMBO)")
    _check_type("plant", plant, PlantSettings, "a PlantSettings")
    _check_type("settings", settings, SimSettings, "a SimSettings")
    cls = check_registered(controller)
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
    W = _check_wind(wind, wind_dt, plant)
    if wind is not None:
        P[L.P_WDT] = wind_dt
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
    n_rec_max = check_record_size(controller, settings, max_record_bytes)
    # signal-major: each recorded signal is one contiguous row, handed out as a view
    rec = np.empty((L.REC_XC + nxc, n_rec_max))
    # the time loop itself, not run_kernel: one compiled layer (a second of compile per
    # controller, docs/performance.md) less, for the price of allocating its work here
    loop = single_loop_for(cls.kernels())
    work = work_arrays(rec, _NO_METRICS, settings.dt, 0.0)
    tic = time.perf_counter()
    code, n_rec, t_event, axis, value, clips = loop(
        P,
        C,
        R,
        y0,
        W,
        settings.dt,
        n_steps,
        settings.control_every,
        settings.record_every,
        settings.tilt_limit,
        rec,
        _NO_METRICS,
        _NO_BOUNDS,
        0.0,
        0.0,
        *work,
    )
    wall = time.perf_counter() - tic
    return _result(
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


def load_result(directory: str | Path) -> SimResult:
    """Rebuild a :class:`~quadblf.sim.single.SimResult` from a folder written by ``save``.

    Reads ``timeseries.parquet`` or ``timeseries.csv``, and ``metrics.json``.

    What the files do not hold comes back as zeros: the reference's jerk and
    snap, and which rotor (not whether any rotor) was out of range (all four
    columns carry the "any rotor" flag). Values carry the CSV's 9 significant
    digits, or the Parquet file's full float64; a ``compact`` series comes
    back with its float32 samples and ``compact_every`` set (see
    :class:`SimResult`).

    Raises
    ------
    ConfigError
        If a file is missing or lacks a required column, or the two files were
        not written together (:func:`quadblf.files.save_result` records the time
        series' digest in ``metrics.json``).
    """
    import json

    import pandas as pd

    from ..control import CONTROLLERS

    d = Path(directory)
    series = d / "timeseries.parquet"
    if not series.is_file():
        series = d / "timeseries.csv"
    try:
        meta = json.loads((d / "metrics.json").read_text(encoding="utf-8"))
        if not isinstance(meta, dict):
            raise ValueError("metrics.json is not a JSON object")
        check_result_files(d, meta)  # the two files were written together
        df = pd.read_parquet(series) if series.suffix == ".parquet" else pd.read_csv(series)
    except (OSError, ValueError, RecursionError) as exc:
        detail = escape(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        raise ConfigError(
            "results",
            str(d),
            f"a run folder with timeseries.csv (or .parquet) and metrics.json ({detail})",
        ) from None
    n = len(df)

    def col(name: str, default: float | None = None) -> np.ndarray:
        if name in df.columns:
            return df[name].to_numpy(dtype=float)
        if default is None:
            raise ConfigError(str(series), name, "a time series with this column")
        return np.full(n, default)

    x = np.stack([col(s) for s in STATE_NAMES], axis=1)
    reference = np.stack([col(s, 0.0) for s in REF_NAMES], axis=1)
    u = np.stack([col(f"U{i}") for i in range(1, 5)], axis=1)
    u_applied = np.stack([col(f"U{i}_applied", None) for i in range(1, 5)], axis=1)
    w = np.stack([col(f"w{i}", 0.0) for i in range(1, 5)], axis=1)
    oor = np.repeat(col("rotor_out_of_range", 0.0)[:, None] > 0, 4, axis=1)
    settings = meta.get("settings", {})
    name = settings.get("controller", {}).get("controller", "backstepping")
    ctrl_cls = CONTROLLERS.get(name)
    diag_names = ctrl_cls().diagnostic_names() if ctrl_cls else ()
    diagnostics = {k: col(k) for k in diag_names if k in df.columns}
    state_names = ctrl_cls().state_names() if ctrl_cls else ()
    xc = np.stack([col(s) for s in state_names], axis=1) if state_names else np.zeros((n, 0))
    return SimResult(
        t=col("t"),
        x=x,
        reference=reference,
        u=u,
        u_applied=u_applied,
        rotor_speeds=w,
        rotor_out_of_range=oor,
        diagnostics=diagnostics,
        controller_states=xc,
        controller_state_names=tuple(state_names),
        status=Status(meta["status"]),
        message=meta.get("message", ""),
        t_end=float(meta.get("t_end", col("t")[-1] if n else 0.0)),
        event=meta.get("event", {}) or {},
        settings=settings,
        wall_time=0.0,
        projection_clips=int(meta.get("projection_clips", 0)),
        compact_every=_compact_every(meta, series.name),
    )


def _compact_every(meta: dict[str, Any], name: str) -> int | None:
    """``every`` of a compact series as ``save_result`` recorded it, else None."""
    info = dict(meta.get("files") or {}).get(name)
    if isinstance(info, dict) and "full_samples" in info:
        return int(info["every"])
    return None


_NO_METRICS = np.zeros(0)
_NO_BOUNDS = np.zeros(12)


def _result(
    rec: np.ndarray,
    code: int,
    t_event: float,
    axis: int,
    value: float,
    clips: int,
    wall: float,
    controller: Controller,
    vehicle: VehicleParams,
    plant: PlantSettings,
    reference: Reference,
    settings: SimSettings,
) -> SimResult:
    """A :class:`SimResult` whose arrays are views of the signal-major record ``rec``."""
    nxc = rec.shape[0] - L.REC_XC
    status = STATUS_OF_CODE[int(code)]
    event: dict[str, Any] = {}
    quantity = event_quantity(status, int(axis), controller.state_names())
    message = status_message(status, float(t_event), quantity, float(value), settings.tilt_limit)
    if status is not Status.COMPLETED:
        event = {"time": float(t_event), "quantity": quantity, "value": float(value)}
    names = controller.diagnostic_names()
    diagnostics = {n: rec[L.REC_DIAG + L.DIAG_NAMES.index(n)] for n in names}
    sat = rec[L.REC_SAT].astype(np.int64)
    out_of_range = ((sat[:, None] >> np.arange(4)) & 1).astype(bool)
    return SimResult(
        t=rec[L.REC_T],
        x=rec[L.REC_X : L.REC_X + L.NX].T,
        reference=rec[L.REC_REF : L.REC_REF + L.NREF].T,
        u=rec[L.REC_UCMD : L.REC_UCMD + 4].T,
        u_applied=rec[L.REC_UAPP : L.REC_UAPP + 4].T,
        rotor_speeds=rec[L.REC_W : L.REC_W + 4].T,
        rotor_out_of_range=out_of_range,
        diagnostics=diagnostics,
        controller_states=rec[L.REC_XC : L.REC_XC + nxc].T,
        controller_state_names=controller.state_names(),
        status=status,
        message=message,
        t_end=float(t_event) if status is not Status.COMPLETED else float(rec[L.REC_T, -1]),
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
