"""The compiled time loop: fixed-step RK4 with zero-order-hold control.

The integrated state is the plant (12 rigid-body states, 4 motor states used
with motor lag) **together with the controller's own states** (command filter,
adaptive estimates): one RK4 step advances all of them, so no controller state
is updated by a hidden Euler step. The control input ``[U1..U4]`` is computed
at the controller's sample times and held over the step(s) in between (ZOH);
the controller's state dynamics are evaluated at every RK4 stage with the held
input and the held commanded attitude (the filter input), as a sampled
controller would hold them.

One implementation serves single runs (:func:`quadblf.sim.single.simulate`),
batches on CPU threads (:func:`quadblf.sim.batch.simulate_arrays`) and the GPU
(:mod:`quadblf.sim.gpu` compiles :func:`_run_loop` for the device); the Gymnasium
environments step the same :func:`_rk4_step`. Each controller gets one copy of the
loop with its law called directly (:func:`run_loop_for`), and that one compiled copy
serves its single runs and its CPU batches: a controller is compiled once, whatever
a process or a command asks of it (``docs/performance.md``, "Cold start").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import _layout as L
from .._compile.cache import compiled
from .._compile.jit import inline_kernel, kernel, loop_kernel
from .._compile.specialize import instantiate
from ..control.dispatch import Kernels, controller_constrain, controller_eval
from ..model.disturbances import add_measurement_noise, add_wind_drag, noise_active
from ..model.dynamics import (
    actuate,
    mix_scalar,
    omega_r_of,
    plant_rhs,
    plant_to_paper_state,
)
from ..references import reference_kernel
from ..results.online import Meter, metrics_finish, metrics_row, metrics_start, ring_size
from .bundles import Held, Outputs, Stages, Steps, Vectors, Work

__all__ = ["run_loop_for", "work_arrays"]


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
    H: Held,
    mask: int,
    P: np.ndarray,
) -> None:
    """Write recorded row ``j`` into the row-major chunk buffer ``rec`` (``rec[j, REC_*]``)."""
    rec[j, L.REC_T] = t
    for i in range(L.NX):
        rec[j, L.REC_X + i] = xm[i]
    for i in range(L.NREF):
        rec[j, L.REC_REF + i] = r[i]
    if P[L.P_TAU] > 0.0:  # motor lag: the rotor speeds are states
        w1 = y[L.NX + 0]
        w2 = y[L.NX + 1]
        w3 = y[L.NX + 2]
        w4 = y[L.NX + 3]
        rec[j, L.REC_W + 0] = w1
        rec[j, L.REC_W + 1] = w2
        rec[j, L.REC_W + 2] = w3
        rec[j, L.REC_W + 3] = w4
        ua1, ua2, ua3, ua4 = mix_scalar(
            w1 * abs(w1), w2 * abs(w2), w3 * abs(w3), w4 * abs(w4), P[L.P_B], P[L.P_L], P[L.P_D]
        )
    else:
        for i in range(4):
            rec[j, L.REC_W + i] = H.w_held[i]
        ua1 = H.u_app[0]
        ua2 = H.u_app[1]
        ua3 = H.u_app[2]
        ua4 = H.u_app[3]
    for i in range(4):
        rec[j, L.REC_UCMD + i] = H.u_cmd[i]
    rec[j, L.REC_UAPP + 0] = ua1
    rec[j, L.REC_UAPP + 1] = ua2
    rec[j, L.REC_UAPP + 2] = ua3
    rec[j, L.REC_UAPP + 3] = ua4
    rec[j, L.REC_SAT] = mask
    for i in range(L.ND):
        rec[j, L.REC_DIAG + i] = H.diag[i]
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
    V: Vectors,
    H: Held,
    S: Stages,
    with_controller: bool,
    ref_ready: bool,
    dy: np.ndarray,
    dyc: np.ndarray,
    noisy: bool,
) -> None:
    """Derivative of the augmented state at one RK4 stage.

    Plant part into ``dy``; with ``with_controller``, the controller-state
    derivatives into ``dyc`` (the held command ``H.u_cmd`` and the held
    commanded attitude in ``H.diag``, read only). Controllers whose state
    dynamics depend on the plant (adaptive) also get the reference at ``t``,
    which is taken as already in ``S.r`` when ``ref_ready`` (RK4 stages 2 and 3
    share their time). The wind's drag (``V.wind``, see
    :func:`~quadblf.model.disturbances.add_wind_drag`) acts on the plant; the
    controller sees the stage state plus the measurement noise held since the
    last sample (``H.noise``, when ``noisy``).
    """
    P = V.P
    C = V.C
    plant_rhs(y, H.u_app, H.w_held, P, dy)
    add_wind_drag(t, y, P, V.wind, dy)
    if with_controller:
        wr = 0.0
        xm = S.xm
        r = S.r
        if C[L.C_NEEDS_PLANT] != 0.0:
            if not ref_ready:
                reference_kernel(V.R, t, r)
            plant_to_paper_state(y, P, xm)
            if noisy:
                for i in range(L.NX):
                    xm[i] += H.noise[i]
            wr = _omega_r(y, P, H.w_held)
        controller_eval(C, t, xm, yc, r, wr, H.u_cmd, False, S.u, dyc, H.diag)


@inline_kernel
def _rk4_step(
    t: float,
    h: float,
    y: np.ndarray,
    yc: np.ndarray,
    nxc: int,
    V: Vectors,
    H: Held,
    S: Stages,
    sample: bool,
    noisy: bool,
) -> int:
    """One RK4 step of the augmented state ``(y, yc)`` from ``t`` to ``t + h``, in place.

    The input ``H.u_cmd``/``H.u_app``/``H.w_held`` is held over the step. At a
    controller sample (``sample``) the controller-state derivatives of the
    first stage are ``H.xcdot``, which the law wrote at the sample; otherwise
    the first stage evaluates them. ``S`` is work space. The
    one step shared by :func:`_run_loop` (single runs and batches) and the
    Gymnasium environments (:mod:`quadblf.envs`).

    Returns
    -------
    int
        -1, or the first augmented-state index that became non-finite.
    """
    hh = 0.5 * h
    h6 = h / 6.0
    yt = S.yt
    yct = S.yct
    k1 = S.k1
    k2 = S.k2
    k3 = S.k3
    k4 = S.k4
    c1 = S.c1
    c2 = S.c2
    c3 = S.c3
    c4 = S.c4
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
        _stage(ts, yy, yyc, V, H, S, st > 0 or not sample, st == 2, kk, cc, noisy)
        if st == 0 and sample:
            for i in range(nxc):
                c1[i] = H.xcdot[i]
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


def work_arrays(rec: np.ndarray, met: np.ndarray, dt: float, steady_last: float) -> Work:
    """The work arrays :func:`_run_loop` takes after its run's arguments.

    ``W`` (the loop's state, stages and scratch, one row each), ``buf`` (the
    record's chunk buffer), ``acc`` and ``ring`` (the online metrics'
    accumulators): allocated for each run, by :func:`~quadblf.sim.single.simulate`
    and by the CPU batch (:func:`~quadblf.sim.batch.simulate_arrays`).
    """
    record = rec.shape[1] > 0
    measure = met.shape[0] > 0
    W = np.zeros((_W_ROWS, _W_WIDTH))
    buf = np.empty((_CHUNK if record else 1, rec.shape[0]))
    acc = np.zeros(L.NA)
    ring = np.zeros((2, ring_size(steady_last, dt) if measure else 1))
    return Work(W, buf, acc, ring)


@inline_kernel
def _held_and_stages(W: np.ndarray) -> tuple:
    """The :class:`Held` and :class:`Stages` views of the work array ``W``."""
    H = Held(
        W[_W_UCMD, :4], W[_W_UAPP, :4], W[_W_WHELD, :4], W[_W_XCDOT], W[_W_DIAG, : L.ND],
        W[_W_NOISE, : L.NX],
    )  # fmt: skip
    S = Stages(
        W[_W_YT, : L.NXP], W[_W_YCT], W[_W_K1, : L.NXP], W[_W_K2, : L.NXP], W[_W_K3, : L.NXP],
        W[_W_K4, : L.NXP], W[_W_C1], W[_W_C2], W[_W_C3], W[_W_C4], W[_W_XMS, : L.NX],
        W[_W_RS, : L.NREF], W[_W_USCR, :4],
    )  # fmt: skip
    return H, S


@inline_kernel
def _sample(
    V: Vectors, k: int, t: float, y: np.ndarray, yc: np.ndarray, W: np.ndarray, H: Held, noisy: bool
) -> tuple:
    """The controller sample at step ``k``: the law's new command into ``W[_W_UNEW]``.

    The reference and the true paper-form state at ``t`` into ``W[_W_R]``,
    ``W[_W_XM]``; the law sees the latter plus the measurement noise of step
    ``k`` (drawn into ``H.noise``) when ``noisy``. Returns the law's
    ``(code, axis, value)``.
    """
    P = V.P
    xm = W[_W_XM, : L.NX]
    r = W[_W_R, : L.NREF]
    reference_kernel(V.R, t, r)
    plant_to_paper_state(y, P, xm)
    wr = _omega_r(y, P, H.w_held)
    xs = xm  # what the controller measures
    if noisy:
        xn = W[_W_XN, : L.NX]  # the state the controller sees (with measurement noise)
        for i in range(L.NX):
            xn[i] = xm[i]
        add_measurement_noise(P, k, xn, H.noise)
        xs = xn
    # one call site: the law is compiled into the loop once
    return controller_eval(V.C, t, xs, yc, r, wr, H.u_cmd, True, W[_W_UNEW, :4], H.xcdot, H.diag)


@loop_kernel
def _run_loop(V: Vectors, y0: np.ndarray, steps: Steps, out: Outputs, work: Work) -> tuple:
    """Integrate one closed-loop run: see :func:`run_loop_for` for the arguments."""
    P = V.P
    C = V.C
    R = V.R
    dt = steps.dt
    n_steps = steps.n_steps
    tilt_limit = steps.tilt_limit
    W = work.W
    buf = work.buf
    rec = out.rec
    nxc = int(C[L.C_NXC])
    y = W[_W_Y, : L.NXP]
    yc = W[_W_YC]
    for i in range(L.NXP):
        y[i] = y0[i]
    for i in range(nxc):
        yc[i] = y0[L.NXP + i]
    H, S = _held_and_stages(W)
    xm = W[_W_XM, : L.NX]  # paper-form state at the current step
    r = W[_W_R, : L.NREF]  # reference at the current step
    u_new = W[_W_UNEW, :4]
    noisy = noise_active(P)
    record = rec.shape[1] > 0
    n_buf = 0
    M = Meter(out.met, work.acc, work.ring, out.bounds, out.tol)
    measure = out.met.shape[0] > 0
    if measure:
        metrics_start(M)
    blf = C[L.C_V2] != 0.0  # the V2 diagnostic at t = 0 is a metric
    lag = P[L.P_TAU] > 0.0
    mask = 0
    # int(0), not 0: a literal 0 makes numba compile the callees these reach (_flush,
    # metrics_finish) once more, for the literal, before the loop's type is settled
    n_rec = int(0)  # noqa: UP018
    status = L.ST_COMPLETED
    t_event = n_steps * dt
    ev_axis = -1
    ev_val = 0.0
    clips = int(0)  # noqa: UP018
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
            to_sample = steps.ctrl_every
            code, axis, value = _sample(V, k, t, y, yc, W, H, noisy)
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
                H.u_cmd[i] = u_new[i]
            mask = actuate(H.u_cmd, P, H.w_held, H.u_app)
            if lag and k == 0:
                for i in range(4):
                    y[L.NX + i] = H.w_held[i]
        to_sample -= 1
        row = to_record == 0
        if (row or measure) and not sample:
            # else xm and r hold this step's values already
            plant_to_paper_state(y, P, xm)
            reference_kernel(R, t, r)
        if measure:
            metrics_row(M, k, t, xm, r, H.diag, H.u_cmd, mask, blf)
        if row:
            to_record = steps.rec_every
            _record(buf, n_buf, t, xm, r, y, yc, nxc, H, mask, P)
            n_buf += 1
            if n_buf == _CHUNK:
                _flush(buf, n_buf, rec, n_rec)
                n_rec += n_buf
                n_buf = 0
        to_record -= 1
        if k == n_steps:
            break
        bad = _rk4_step(t, dt, y, yc, nxc, V, H, S, sample, noisy)
        if bad >= 0:
            status = L.ST_NONFINITE
            t_event = t + dt
            ev_axis = bad
            ev_val = y[bad] if bad < L.NXP else yc[bad - L.NXP]
            break
        clips += controller_constrain(C, yc)
    if n_buf > 0:
        _flush(buf, n_buf, rec, n_rec)
        n_rec += n_buf
    if measure:
        metrics_finish(M, dt, out.steady_last, status, t_event, ev_axis, ev_val, clips)
    return status, n_rec, t_event, ev_axis, ev_val, clips


def _copies(tag: str, names: tuple[str, ...], overrides: dict[str, Any]) -> dict[str, Any]:
    """The copies of the kernels ``names`` with ``overrides`` (:func:`~quadblf._compile.specialize.
    instantiate`), named by ``tag``: made on first use and kept for the process
    (:func:`quadblf._compile.cache.compiled`)."""
    return compiled((__name__, tag), lambda: instantiate(globals(), names, overrides, tag))


def reference_override(kernels: Kernels) -> dict[str, Any]:
    """What the copies bound to ``kernels`` call for ``reference_kernel``: nothing new for
    the built-in references (their copies are those of the law alone), the bound
    evaluation of a reference from outside the package otherwise."""
    if kernels.reference is reference_kernel:
        return {}
    return {"reference_kernel": kernels.reference}


def run_loop_for(kernels: Kernels) -> Any:
    """:func:`_run_loop` compiled for one controller (its law called directly).

    The copy is made on first use and kept for the process; numba caches its
    machine code on disk (:mod:`quadblf._compile.specialize`). The same copy serves
    :func:`~quadblf.simulate` (no metric vector: the online metrics are skipped at
    run time), the CPU batches (one call per run, from threads: the loop releases
    the GIL) and, compiled for the device, the GPU backend (:mod:`quadblf.sim.gpu`).
    One copy, not one per use: a controller's loop is about half of its compile
    (``docs/performance.md``, "Cold start").

    Parameters
    ----------
    kernels : Kernels
        The controller's :class:`~quadblf.control.dispatch.Kernels`
        (``Controller.kernels()``, or ``Controller.kernels(reference class)`` for a
        reference from outside the package, whose ``eval`` the copy then calls).

    Returns
    -------
    dispatcher
        ``loop(V, y0, steps, out, work) -> (status, n_rec, t_event, axis, value,
        clips)``, which integrates one closed-loop run:

        * ``V`` (:class:`Vectors`): plant, controller and reference vectors
          (``quadblf._layout``) and the wind velocity samples (m/s, paper frame)
          every ``P[P_WDT]`` s, acting through the drag ``P[P_DRAG]``; unused when
          ``P[P_WDT] = 0``;
        * ``y0`` (NXP + C[C_NXC],): the augmented initial state, 16 plant states
          (12 rigid-body, 4 motor) followed by the controller states;
        * ``steps`` (:class:`Steps`): step (s), number of steps, controller and
          record periods (in steps), tilt limit (rad);
        * ``out`` (:class:`Outputs`): the signal-major record (column ``j``
          receives the ``j``-th recorded step, every ``rec_every``-th; no columns:
          nothing recorded), the metric vector of :mod:`quadblf.results.online`
          (computed at every step, whatever ``rec_every``; size 0: none, as for
          :func:`~quadblf.simulate`, which measures the record instead), the
          constraint bounds, the convergence tolerance (m) and the final window of
          the steady U1 (s);
        * ``work`` (:class:`Work`): :func:`work_arrays` for ``out`` (the loop
          allocates nothing, so that it runs without the GIL and without numba's
          reference counting).

        After each step the controller's state constraints are applied (the
        discrete part of the adaptive estimates' projection). It returns the
        ``ST_*`` status; the rows of the record written; the time the run ended
        (the final time if completed); the index of the offending quantity
        (augmented-state index, ``EV_CONTROL`` + control channel, tilt axis 0/1,
        or constrained axis; -1 if none) and its value; and the number of
        controller-state components the constraints moved.
    """
    return _copies(
        kernels.tag,
        ("_stage", "_rk4_step", "_sample", "_run_loop"),
        {
            "controller_eval": kernels.eval,
            "controller_constrain": kernels.constrain,
            **reference_override(kernels),
        },
    )["_run_loop"]
