"""Runs of controllers that run on the host (:mod:`quadblf.control.host`).

The compiled loop of :mod:`quadblf.sim.kernel` is cut at the host controller's
sample times. At each sample, :func:`_host_sample` (compiled) checks the tilt,
evaluates the inner compiled controller's law if there is one (else a law that
commands nothing) on the measured state, and returns; the policy, called from
Python, gives the command; :func:`_host_advance` (compiled) holds it over the
steps to the next sample (rotor limits, motor lag, wind, noise, the inner
controller's states integrated with the plant, the record and the online
metrics, exactly as the compiled loop does them) and returns. The pieces are
the compiled loop's own (its ``_sample``, ``_rk4_step``, ``_record``, the
metrics), so a compiled law wrapped as a host controller whose policy returns
the law's command gives bit for bit the compiled run (``tests/test_host.py``).

The time each policy call takes is measured (``SimResult.host``), beside the
control period it had.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from .. import _layout as L
from .._compile.cache import compiled
from .._compile.jit import loop_kernel
from .._compile.specialize import instantiate
from ..control.dispatch import Kernels, controller_constrain
from ..control.host import HostContext, HostController, HostInput
from ..model.disturbances import noise_active
from ..model.dynamics import actuate, plant_to_paper_state
from ..references import reference_kernel
from ..results.online import Meter, metrics_finish, metrics_row, metrics_start
from . import kernel as K
from .bundles import Outputs, Steps, Vectors, Work
from .kernel import _CHUNK, _flush, _held_and_stages, _record, _rk4_step, _sample

__all__ = ["host_kernels", "run_host", "RUNNING"]

RUNNING = -1
"""Status of a host run that goes on (else an ``ST_*`` code)."""

# the loop-carried integers of a host run (entries of its array I)
_I_TO_RECORD = 0  # steps until the next recorded row
_I_NBUF = 1  # rows in the record's chunk buffer
_I_NREC = 2  # rows flushed to the record
_I_MASK = 3  # rotors whose command is out of range (bit mask)
_I_CLIPS = 4  # controller-state constraint clips so far
_NI = 5


@loop_kernel
def _host_sample(V: Vectors, k: int, steps: Steps, W: np.ndarray) -> tuple:
    """The start of sample step ``k``: the tilt check, then the inner law on the measured state.

    Leaves the reference and the true state at ``t`` in ``W[_W_R]``, ``W[_W_XM]``, the
    measured state in ``W[_W_XN]`` (with noise), the inner law's command in
    ``W[_W_UNEW]`` and its diagnostics in ``W[_W_DIAG]``. Returns ``(status, axis,
    value)``: ``RUNNING`` or the ``ST_*`` that ends the run here.
    """
    y = W[K._W_Y, : L.NXP]
    yc = W[K._W_YC]
    H, S = _held_and_stages(W)
    tl = steps.tilt_limit
    if abs(y[0]) >= tl or abs(y[2]) >= tl:
        axis = 0 if abs(y[0]) >= tl else 1
        return L.ST_TILT, axis, y[2 * axis]
    noisy = noise_active(V.P)
    code, axis, value = _sample(V, k, k * steps.dt, y, yc, W, H, noisy)
    if not noisy:  # the measured state is the true one
        xm = W[K._W_XM, : L.NX]
        xn = W[K._W_XN, : L.NX]
        for i in range(L.NX):
            xn[i] = xm[i]
    if code == L.CODE_BARRIER:
        return L.ST_BARRIER, axis, value
    return RUNNING, -1, 0.0


@loop_kernel
def _host_advance(
    V: Vectors, k0: int, steps: Steps, out: Outputs, work: Work, I: np.ndarray
) -> tuple:
    """Hold the command ``W[_W_UNEW]`` from sample step ``k0`` to the next sample.

    What :func:`~quadblf.sim.kernel._run_loop` does between two samples, from
    the command on: rotor limits, motor start, the row of step ``k0`` and of each
    step after it (record, online metrics), the RK4 steps, the inner controller's
    state constraints. ``I`` carries the loop's integers from call to call.
    Returns ``(status, t_event, axis, value)``: ``RUNNING`` or the ``ST_*`` of the
    run's end.
    """
    P = V.P
    C = V.C
    R = V.R
    dt = steps.dt
    n_steps = steps.n_steps
    tl = steps.tilt_limit
    W = work.W
    buf = work.buf
    rec = out.rec
    nxc = int(C[L.C_NXC])
    y = W[K._W_Y, : L.NXP]
    yc = W[K._W_YC]
    H, S = _held_and_stages(W)
    xm = W[K._W_XM, : L.NX]
    r = W[K._W_R, : L.NREF]
    u_new = W[K._W_UNEW, :4]
    noisy = noise_active(P)
    record = rec.shape[1] > 0
    measure = out.met.shape[0] > 0
    M = Meter(out.met, work.acc, work.ring, out.bounds, out.tol)
    blf = C[L.C_V2] != 0.0
    to_record = I[_I_TO_RECORD] if record else -1
    n_buf = I[_I_NBUF]
    n_rec = I[_I_NREC]
    clips = I[_I_CLIPS]
    if measure and k0 == 0:
        metrics_start(M)
    for i in range(4):
        H.u_cmd[i] = u_new[i]
    mask = actuate(H.u_cmd, P, H.w_held, H.u_app)
    if P[L.P_TAU] > 0.0 and k0 == 0:
        for i in range(4):
            y[L.NX + i] = H.w_held[i]
    status = RUNNING
    t_event = 0.0
    ev_axis = -1
    ev_val = 0.0
    k_end = min(k0 + steps.ctrl_every, n_steps + 1)
    for k in range(k0, k_end):
        t = k * dt
        sample = k == k0
        if not sample and (abs(y[0]) >= tl or abs(y[2]) >= tl):
            status = L.ST_TILT
            t_event = t
            ev_axis = 0 if abs(y[0]) >= tl else 1
            ev_val = y[2 * ev_axis]
            break
        row = to_record == 0
        if (row or measure) and not sample:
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
            status = L.ST_COMPLETED
            t_event = n_steps * dt
            break
        bad = _rk4_step(t, dt, y, yc, nxc, V, H, S, sample, noisy)
        if bad >= 0:
            status = L.ST_NONFINITE
            t_event = t + dt
            ev_axis = bad
            ev_val = y[bad] if bad < L.NXP else yc[bad - L.NXP]
            break
        clips += controller_constrain(C, yc)
    I[_I_TO_RECORD] = to_record
    I[_I_NBUF] = n_buf
    I[_I_NREC] = n_rec
    I[_I_MASK] = mask
    I[_I_CLIPS] = clips
    return status, t_event, ev_axis, ev_val


@loop_kernel
def _host_finish(
    steps: Steps,
    out: Outputs,
    work: Work,
    I: np.ndarray,
    status: int,
    t_event: float,
    ev_axis: int,
    ev_val: float,
    started: bool,
) -> int:
    """Flush the record's last rows and finish the online metrics (started here if the run
    ended before its first command was held, ``not started``); returns the rows written."""
    n_buf = I[_I_NBUF]
    n_rec = I[_I_NREC]
    if n_buf > 0:
        _flush(work.buf, n_buf, out.rec, n_rec)
        n_rec += n_buf
    I[_I_NBUF] = 0
    I[_I_NREC] = n_rec
    if out.met.shape[0] > 0:
        M = Meter(out.met, work.acc, work.ring, out.bounds, out.tol)
        if not started:
            metrics_start(M)
        metrics_finish(M, steps.dt, out.steady_last, status, t_event, ev_axis, ev_val, I[_I_CLIPS])
    return n_rec


_TEMPLATES = ("_host_sample", "_host_advance", "_host_finish")


def host_kernels(kernels: Kernels) -> dict[str, Any]:
    """The host-run kernels bound to an inner controller's compiled functions.

    They call the copies of the compiled loop's ``_sample`` and ``_rk4_step`` made
    for that controller (:func:`~quadblf.sim.kernel.run_loop_for` makes the same
    ones), so a host run and a compiled run of one law share their machine code.
    Made on first use and kept for the process; numba caches them on disk.
    """
    loop = K._copies(
        kernels.tag,
        ("_stage", "_rk4_step", "_sample", "_run_loop"),
        {
            "controller_eval": kernels.eval,
            "controller_constrain": kernels.constrain,
            **K.reference_override(kernels),
        },
    )
    tag = f"host__{kernels.tag}"
    return compiled(
        (__name__, tag),
        lambda: instantiate(
            globals(),
            _TEMPLATES,
            {
                "_sample": loop["_sample"],
                "_rk4_step": loop["_rk4_step"],
                "controller_constrain": kernels.constrain,
                **K.reference_override(kernels),
            },
            tag,
        ),
    )


def _command(value: Any) -> np.ndarray:
    """A policy's return value as 4 floats; a wrong shape or type raises TypeError."""
    u = np.asarray(value)
    if u.shape != (4,) or u.dtype.kind not in "fiu":
        raise TypeError(
            f"a host policy returned {type(value).__name__} of shape {u.shape} and dtype "
            f"{u.dtype}: it must return the 4 real numbers [U1, U2, U3, U4]"
        )
    return u.astype(float, copy=False)


def run_host(
    controller: HostController,
    context: HostContext,
    V: Vectors,
    y0: np.ndarray,
    steps: Steps,
    out: Outputs,
    work: Work,
    kernels: Kernels,
) -> tuple[int, int, float, int, float, int, dict[str, Any]]:
    """Integrate one closed-loop run of a host controller (see the module docstring).

    Parameters
    ----------
    controller : HostController
    context : HostContext
        What its policy is reset with.
    V, y0, steps, out, work
        As :func:`~quadblf.sim.kernel.run_loop_for`'s loop takes them; ``steps.ctrl_every``
        is the host controller's period in steps.
    kernels : Kernels
        The inner controller's compiled functions (or the null law's).

    Returns
    -------
    tuple
        ``(status, n_rec, t_event, axis, value, clips, host)``: those of the compiled
        loop, and ``host``: the time of each policy call (``call_s``, an array), the
        period, and the policy's ``stats()``.
    """
    k = host_kernels(kernels)
    sample, advance, finish = k["_host_sample"], k["_host_advance"], k["_host_finish"]
    W = work.W
    nxc = int(V.C[L.C_NXC])
    W[K._W_Y, : L.NXP] = y0[: L.NXP]
    W[K._W_YC, :nxc] = y0[L.NXP :]
    I = np.zeros(_NI, dtype=np.int64)
    x_meas = W[K._W_XN, : L.NX]
    r = W[K._W_R, : L.NREF]
    u_nom = W[K._W_UNEW, :4]
    diag = W[K._W_DIAG, : L.ND]
    policy = controller.policy_for_run()
    policy.reset(context)
    n_samples = steps.n_steps // steps.ctrl_every + 1
    calls = np.zeros(n_samples)
    n_calls = 0
    budget = context.period
    status, t_event, ev_axis, ev_val = RUNNING, 0.0, -1, 0.0
    advanced = False
    for k0 in range(0, steps.n_steps + 1, steps.ctrl_every):
        t = k0 * steps.dt
        status, ev_axis, ev_val = sample(V, k0, steps, W)
        if status != RUNNING:
            t_event = t
            break
        inp = HostInput(t, x_meas.copy(), r.copy(), u_nom.copy(), diag, budget)
        tic = time.perf_counter()
        u = _command(policy(inp))
        calls[n_calls] = time.perf_counter() - tic
        n_calls += 1
        bad = next((i for i in range(4) if not math.isfinite(u[i])), -1)
        if bad >= 0:
            status, t_event, ev_axis, ev_val = L.ST_NONFINITE, t, L.EV_CONTROL + bad, float(u[bad])
            break
        u_nom[:] = u
        status, t_event, ev_axis, ev_val = advance(V, k0, steps, out, work, I)
        advanced = True
        if status != RUNNING:
            break
    if status == RUNNING:  # pragma: no cover - the last advance always ends the run
        raise AssertionError("a host run ended without a status")
    n_rec = finish(steps, out, work, I, status, t_event, ev_axis, ev_val, advanced)
    stats = policy.stats() if hasattr(policy, "stats") else {}
    host = {"call_s": calls[:n_calls], "period_s": budget, "stats": dict(stats)}
    clips = int(I[_I_CLIPS])
    return int(status), int(n_rec), float(t_event), int(ev_axis), float(ev_val), clips, host
