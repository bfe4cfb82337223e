"""The compiled step of the Gymnasium environments: N drones advanced in one call.

Each drone is one closed-loop run of :func:`quadblf.sim.kernel.run_kernel`
cut at the controller's sample times: the agent's action sets the command
held over the next ``n_sub`` RK4 steps (one controller period), and the step
itself is :func:`quadblf.sim.kernel._rk4_step`, the RK4 step of single runs
and batches (plant, wind, controller-state dynamics). The tilt check, the
controller's own barrier check and the measurement noise are those of
``run_kernel``; the constraints are measured at every step by
:func:`quadblf.results.online.metrics_row`, the evaluator of batches and
sweeps, and its per-error verdict :func:`~quadblf.results.online.bound_ratio`.

Like the simulator's loops, these functions are templates: ``environment_kernels``
in :mod:`quadblf.envs.core` copies them bound to one controller's law
(:mod:`quadblf._compile.specialize`); the direct action modes use the unbound
templates with an empty controller vector, so no law is ever called.

Per-drone memory is a few flat arrays (layout below), so that a batch of
10 000 drones is a handful of allocations made once.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from .. import _layout as L
from .._compile.jit import CACHE, inline_kernel, kernel
from ..control.dispatch import controller_constrain, controller_eval, controller_start
from ..model.disturbances import add_measurement_noise, noise_active
from ..model.dynamics import actuate, mix_scalar, paper_to_plant_state, plant_to_paper_state
from ..references import reference_kernel
from ..results.online import (
    Meter,
    axis_errors,
    bound_ratio,
    metrics_finish,
    metrics_row,
    metrics_start,
)
from ..sim.bundles import Held, Stages, Vectors
from ..sim.kernel import _omega_r, _rk4_step

# action modes
MODE_THRUST = 0  # a -> [U1..U4] = offset + scale * a
MODE_ROTOR = 1  # a -> squared rotor speeds offset + scale * a, mixed by eq. (3)
MODE_RESIDUAL = 2  # a -> the controller's [U1..U4] + scale * a

RUNNING = -1  # status of a drone whose episode goes on (else an ST_* code)

# float slots of a drone (rows of S)
S_UCMD = 0  # the command held since the last sample (4)
S_UAPP = 4  # the input the plant receives (4)
S_WHELD = 8  # rotor speeds of the held command (4)
S_UBASE = 12  # the controller's command at the current sample (residual mode) (4)
S_XN = 16  # the state the controller and the agent see at the current sample (12)
S_NOISE = S_XN + L.NX  # the noise drawn at the current sample (12)
S_DIAG = S_NOISE + L.NX  # controller diagnostics (ND)
S_XCD = S_DIAG + L.ND  # controller-state derivatives at the current sample (NXC_MAX)
NS = S_XCD + L.NXC_MAX

# integer slots (rows of I)
I_K = 0  # step index of the current sample
I_MASK = 1  # rotors whose command is out of range (bit mask)
I_CLIPS = 2  # controller-state constraint clips so far
NI = 3

# work rows (rows of WK[i])
(
    _K_YT,
    _K_YCT,
    _K_K1,
    _K_K2,
    _K_K3,
    _K_K4,
    _K_C1,
    _K_C2,
    _K_C3,
    _K_C4,
    _K_XM,
    _K_R,
    _K_XMS,
    _K_RS,
    _K_USCR,
    _K_YSAVE,
) = range(16)
NK = 16
K_WIDTH = L.NXP + L.NXC_MAX  # the widest row: a saved augmented state

NOBS = 25
"""Observation: measured state (12), errors actual - desired (6, AXES order),
velocity errors of z, x, y (3), held command (4, (U - u_nom) / u_scale)."""

# event outputs (rows of F) and integer outputs (rows of O)
F_REWARD = 0
F_TIME = 1  # time of the drone's state after the step (s)
F_VALUE = 2  # offending value of an event
F_EVENT = 3  # time of the event (s)
NF = 4
O_STATUS = 0  # RUNNING or ST_*
O_AXIS = 1  # event index, as run_kernel returns it
NO = 2


class Fleet(NamedTuple):
    """The drones' arrays, one row per drone (allocated once by ``quadblf.envs.core``)."""

    P: np.ndarray
    """(n, NP) plant vectors (their noise seeds drawn at each reset)."""
    WIND: np.ndarray
    """(n or 1, n_w, 3) wind samples."""
    Y: np.ndarray
    """(n, NXP + NXC_MAX) augmented states."""
    S: np.ndarray
    """(n, NS) float slots ``S_*``."""
    II: np.ndarray
    """(n, NI) integer slots ``I_*``."""
    WK: np.ndarray
    """(n, NK, K_WIDTH) work rows ``_K_*``."""
    MET: np.ndarray
    """(n, NM) episode metrics."""
    ACC: np.ndarray
    """(n, NA) their accumulators."""
    RING: np.ndarray
    """(n, 2, n_ring) their U1 rings."""


class Drone(NamedTuple):
    """One drone's rows of a :class:`Fleet`."""

    P: np.ndarray
    wind: np.ndarray
    y: np.ndarray
    s: np.ndarray
    ii: np.ndarray
    wk: np.ndarray
    met: np.ndarray
    acc: np.ndarray
    ring: np.ndarray


class Task(NamedTuple):
    """What every drone of an environment shares: controller, reference, bounds, maps."""

    C: np.ndarray
    """(NC,) controller vector (zeros in the direct action modes)."""
    R: np.ndarray
    """(NR,) reference vector."""
    bounds: np.ndarray
    """(12,) constraint bounds ``[lower (6), upper (6)]``."""
    amap: np.ndarray
    """(2, 4) action offset and scale."""
    un: np.ndarray
    """(2, 4) nominal input and input scale (observation and effort)."""
    rw: np.ndarray
    """(6,) reward weights."""


class Rules(NamedTuple):
    """How an environment steps and when an episode ends."""

    mode: int
    """``MODE_*`` action mode."""
    n_sub: int
    """RK4 steps per action (the controller period)."""
    n_steps: int
    """Steps of an episode."""
    dt: float
    """Integration step (s)."""
    tilt_limit: float
    """Tilt limit (rad)."""
    barrier: bool
    """End an episode when an error leaves its bound."""
    tol: float
    """Convergence tolerance of the metrics (m)."""


class Answers(NamedTuple):
    """What the kernels give back, one row per drone."""

    OBS: np.ndarray
    """(n, NOBS) observations."""
    EV: np.ndarray
    """(n, 12) errors and their bound ratios."""
    F: np.ndarray
    """(n, NF) float outputs ``F_*``."""
    O: np.ndarray
    """(n, NO) integer outputs ``O_*``."""


class Answer(NamedTuple):
    """One drone's rows of :class:`Answers`."""

    obs: np.ndarray
    ev: np.ndarray
    f: np.ndarray
    o: np.ndarray


@inline_kernel
def _drone(fleet: Fleet, i: int) -> Drone:
    """Drone ``i``'s rows of ``fleet`` (a wind field shared by all when there is one)."""
    w = fleet.WIND[i if fleet.WIND.shape[0] > 1 else 0]
    return Drone(
        fleet.P[i], w, fleet.Y[i], fleet.S[i], fleet.II[i], fleet.WK[i], fleet.MET[i],
        fleet.ACC[i], fleet.RING[i],
    )  # fmt: skip


@inline_kernel
def _answer(answers: Answers, i: int) -> Answer:
    """Drone ``i``'s rows of ``answers``."""
    return Answer(answers.OBS[i], answers.EV[i], answers.F[i], answers.O[i])


@inline_kernel
def _meter(d: Drone, task: Task, tol: float) -> Meter:
    """The online metrics' bundle of drone ``d``."""
    return Meter(d.met, d.acc, d.ring, task.bounds, tol)


@inline_kernel  # inlined into its two callers: a call would pass 22 arrays (drone, task, answer)
def _observe(
    d: Drone,
    task: Task,
    dt: float,
    residual: bool,
    yc: np.ndarray,
    k: int,
    xm: np.ndarray,
    r: np.ndarray,
    ans: Answer,
) -> tuple:
    """The controller sample at step ``k``: measurement, the controller's command, observation.

    As at a sample of ``run_kernel``: the reference and the true paper-form
    state at ``t = k dt`` into ``r``, ``xm``; the measured state (true state
    plus the noise of step ``k``) into ``s[S_XN:]``; in residual mode the law
    evaluated on it (command into ``s[S_UBASE:]``, diagnostics, state
    derivatives). Then the observation ``ans.obs`` (from the measured state) and
    ``ans.ev``: errors ``e = actual - desired`` of the true state (6, AXES order)
    and their bound ratios (6).

    Returns ``(code, axis, value)`` of the law (``CODE_BARRIER`` if an error
    reached its barrier).
    """
    P = d.P
    s = d.s
    un = task.un
    bounds = task.bounds
    obs = ans.obs
    ev = ans.ev
    t = k * dt
    xn = s[S_XN : S_XN + L.NX]
    noise = s[S_NOISE : S_NOISE + L.NX]
    diag = s[S_DIAG : S_DIAG + L.ND]
    u_cmd = s[S_UCMD : S_UCMD + 4]
    reference_kernel(task.R, t, r)
    plant_to_paper_state(d.y, P, xm)
    for i in range(L.NX):
        xn[i] = xm[i]
    if noise_active(P):
        add_measurement_noise(P, k, xn, noise)
    code = L.CODE_OK
    axis = -1
    value = 0.0
    if residual:
        wr = _omega_r(d.y, P, s[S_WHELD : S_WHELD + 4])
        code, axis, value = controller_eval(
            task.C, t, xn, yc, r, wr, u_cmd, True, s[S_UBASE : S_UBASE + 4], s[S_XCD:], diag
        )
    em = axis_errors(xn, r, diag)  # desired - actual
    for i in range(L.NX):
        obs[i] = xn[i]
    for a in range(6):
        obs[L.NX + a] = -em[a]
    obs[18] = xn[7] - r[L.REF_Z + 1]
    obs[19] = xn[9] - r[L.REF_X + 1]
    obs[20] = xn[11] - r[L.REF_Y + 1]
    for j in range(4):
        obs[21 + j] = (u_cmd[j] - un[0, j]) / un[1, j]
    et = axis_errors(xm, r, diag)
    for a in range(6):
        e = -et[a]
        ev[a] = e
        ev[6 + a] = bound_ratio(e, bounds[a], bounds[6 + a])
    return code, axis, value


@kernel
def _reset_one(
    d: Drone, task: Task, rules: Rules, x0: np.ndarray, extra: np.ndarray, ans: Answer
) -> None:
    """Start a drone's episode at the paper-form state ``x0`` (as ``simulate`` starts a run)."""
    C = task.C
    y = d.y
    s = d.s
    ii = d.ii
    wk = d.wk
    f = ans.f
    o = ans.o
    residual = rules.mode == MODE_RESIDUAL
    nxc = int(C[L.C_NXC])
    paper_to_plant_state(x0, d.P, y[: L.NX])
    for j in range(L.NX, y.shape[0]):
        y[j] = 0.0
    yc = y[L.NXP : L.NXP + nxc]
    for i in range(NS):
        s[i] = 0.0
    ii[I_K] = 0
    ii[I_MASK] = 0
    ii[I_CLIPS] = 0
    metrics_start(_meter(d, task, rules.tol))
    o[O_STATUS] = RUNNING
    o[O_AXIS] = -1
    f[F_REWARD] = 0.0
    f[F_TIME] = 0.0
    f[F_VALUE] = 0.0
    f[F_EVENT] = 0.0
    if residual:
        for j in range(L.NXC_FILTER, nxc):
            yc[j] = extra[j - L.NXC_FILTER]
        code, axis, value = controller_start(
            C, task.R, x0, 0.0, yc, wk[_K_R, : L.NREF], wk[_K_USCR, :4], wk[_K_C1],
            wk[_K_XMS, : L.ND],
        )  # fmt: skip
        if code == L.CODE_BARRIER:
            o[O_STATUS] = L.ST_BARRIER
            o[O_AXIS] = axis
            f[F_VALUE] = value
            return
        for i in range(L.ND):
            s[S_DIAG + i] = 0.0
    code, axis, value = _observe(
        d, task, rules.dt, residual, yc, 0, wk[_K_XM, : L.NX], wk[_K_R, : L.NREF], ans
    )
    if code == L.CODE_BARRIER:
        o[O_STATUS] = L.ST_BARRIER
        o[O_AXIS] = axis
        f[F_VALUE] = value


@numba.njit(cache=CACHE, parallel=True, error_model="numpy")
def reset_kernel(
    fleet: Fleet,
    task: Task,
    rules: Rules,
    X0: np.ndarray,
    extra: np.ndarray,
    answers: Answers,
    index: np.ndarray,
) -> None:
    """Start the episodes of the drones ``index`` at the paper-form states ``X0[index]``."""
    # the drones' rows are written by _reset_one and _step_one, called functions: inside
    # a prange loop numba drops writes to a named tuple's array field made in the loop
    # body itself (numba issues 7135, 10338)
    for j in numba.prange(index.shape[0]):
        i = index[j]
        _reset_one(_drone(fleet, i), task, rules, X0[i], extra, _answer(answers, i))


@kernel
def _end(
    status: int,
    axis: int,
    value: float,
    t: float,
    f: np.ndarray,
    o: np.ndarray,
) -> None:
    """Record the end of an episode: status, event index, value and time."""
    o[O_STATUS] = status
    o[O_AXIS] = axis
    f[F_VALUE] = value
    f[F_EVENT] = t


@inline_kernel
def _command(d: Drone, task: Task, mode: int, a: np.ndarray) -> float:
    """The command held over the next period from the action ``a`` (into ``s[S_UCMD:]``);
    returns the period's effort term (squared scaled departure from the nominal)."""
    s = d.s
    P = d.P
    amap = task.amap
    un = task.un
    residual = mode == MODE_RESIDUAL
    u_cmd = s[S_UCMD : S_UCMD + 4]
    u_base = s[S_UBASE : S_UBASE + 4]
    effort = 0.0
    if mode == MODE_ROTOR:
        q0 = amap[0, 0] + amap[1, 0] * a[0]
        q1 = amap[0, 1] + amap[1, 1] * a[1]
        q2 = amap[0, 2] + amap[1, 2] * a[2]
        q3 = amap[0, 3] + amap[1, 3] * a[3]
        u_cmd[0], u_cmd[1], u_cmd[2], u_cmd[3] = mix_scalar(
            q0, q1, q2, q3, P[L.P_B], P[L.P_L], P[L.P_D]
        )
    for j in range(4):
        if mode == MODE_THRUST:
            u_cmd[j] = amap[0, j] + amap[1, j] * a[j]
        elif mode == MODE_RESIDUAL:
            u_cmd[j] = u_base[j] + amap[1, j] * a[j]
        nominal = u_base[j] if residual else un[0, j]
        effort += ((u_cmd[j] - nominal) / un[1, j]) ** 2
    return effort


@inline_kernel
def _integrate(
    d: Drone,
    task: Task,
    rules: Rules,
    yc: np.ndarray,
    k: int,
    mask: int,
    f: np.ndarray,
    o: np.ndarray,
) -> int:
    """The ``n_sub`` RK4 steps of one period from step ``k``, the held command; returns the
    step reached (the period's end, or where the episode ended: ``o`` says how)."""
    P = d.P
    C = task.C
    R = task.R
    y = d.y
    s = d.s
    wk = d.wk
    bounds = task.bounds
    dt = rules.dt
    tilt_limit = rules.tilt_limit
    nxc = int(C[L.C_NXC])
    residual = rules.mode == MODE_RESIDUAL
    yp = y[: L.NXP]
    ysave = wk[_K_YSAVE]
    H = Held(
        s[S_UCMD : S_UCMD + 4], s[S_UAPP : S_UAPP + 4], s[S_WHELD : S_WHELD + 4], s[S_XCD:],
        s[S_DIAG : S_DIAG + L.ND], s[S_NOISE : S_NOISE + L.NX],
    )  # fmt: skip
    S = Stages(
        wk[_K_YT, : L.NXP], wk[_K_YCT], wk[_K_K1, : L.NXP], wk[_K_K2, : L.NXP],
        wk[_K_K3, : L.NXP], wk[_K_K4, : L.NXP], wk[_K_C1], wk[_K_C2], wk[_K_C3], wk[_K_C4],
        wk[_K_XMS, : L.NX], wk[_K_RS, : L.NREF], wk[_K_USCR, :4],
    )  # fmt: skip
    V = Vectors(P, C, R, d.wind)
    M = _meter(d, task, rules.tol)
    xm = wk[_K_XM, : L.NX]
    r = wk[_K_R, : L.NREF]
    noisy = residual and noise_active(P)
    blf = C[L.C_V2] != 0.0
    for j in range(rules.n_sub):
        t = k * dt
        plant_to_paper_state(yp, P, xm)
        reference_kernel(R, t, r)
        metrics_row(M, k, t, xm, r, H.diag, H.u_cmd, mask, blf)
        for i in range(L.NXP + nxc):
            ysave[i] = y[i]
        bad = _rk4_step(t, dt, yp, yc, nxc, V, H, S, j == 0, noisy)
        if bad >= 0:
            value = y[bad]
            for i in range(L.NXP + nxc):  # keep the last finite state
                y[i] = ysave[i]
            _end(L.ST_NONFINITE, bad, value, t + dt, f, o)
            break
        d.ii[I_CLIPS] += controller_constrain(C, yc)
        k += 1
        t = k * dt
        if abs(yp[0]) >= tilt_limit or abs(yp[2]) >= tilt_limit:
            axis = 0 if abs(yp[0]) >= tilt_limit else 1
            _end(L.ST_TILT, axis, yp[2 * axis], t, f, o)
            break
        if k == rules.n_steps:
            break
        if j < rules.n_sub - 1 and rules.barrier:  # (the last step's state: after the sample)
            plant_to_paper_state(yp, P, xm)
            reference_kernel(R, t, r)
            e = axis_errors(xm, r, H.diag)
            for ax in range(6):
                if bound_ratio(-e[ax], bounds[ax], bounds[6 + ax]) >= 1.0:
                    _end(L.ST_BARRIER, ax, -e[ax], t, f, o)
                    break
            if o[O_STATUS] != RUNNING:
                break
    return k


@kernel
def _step_one(d: Drone, task: Task, rules: Rules, a: np.ndarray, ans: Answer) -> None:
    """Advance one drone by one controller period with the action ``a`` (4,)."""
    C = task.C
    s = d.s
    ii = d.ii
    f = ans.f
    o = ans.o
    ev = ans.ev
    dt = rules.dt
    nxc = int(C[L.C_NXC])
    residual = rules.mode == MODE_RESIDUAL
    yc = d.y[L.NXP : L.NXP + nxc]
    u_cmd = s[S_UCMD : S_UCMD + 4]
    u_base = s[S_UBASE : S_UBASE + 4]
    diag = s[S_DIAG : S_DIAG + L.ND]
    xm = d.wk[_K_XM, : L.NX]
    r = d.wk[_K_R, : L.NREF]
    blf = C[L.C_V2] != 0.0
    k = int(ii[I_K])
    f[F_REWARD] = 0.0
    effort = _command(d, task, rules.mode, a)
    for j in range(4):
        if not math.isfinite(u_cmd[j]):
            _end(L.ST_NONFINITE, L.EV_CONTROL + j, u_cmd[j], k * dt, f, o)
            return
    mask = actuate(u_cmd, d.P, s[S_WHELD : S_WHELD + 4], s[S_UAPP : S_UAPP + 4])
    ii[I_MASK] = mask
    if d.P[L.P_TAU] > 0.0 and k == 0:
        for j in range(4):
            d.y[L.NX + j] = s[S_WHELD + j]
    k = _integrate(d, task, rules, yc, k, mask, f, o)
    ii[I_K] = k
    t = k * dt
    f[F_TIME] = t
    code, axis, value = _observe(d, task, dt, residual, yc, k, xm, r, ans)
    if o[O_STATUS] == RUNNING:
        if code == L.CODE_BARRIER:
            _end(L.ST_BARRIER, axis, value, t, f, o)
        elif residual:
            for j in range(4):
                if not math.isfinite(u_base[j]):
                    _end(L.ST_NONFINITE, L.EV_CONTROL + j, u_base[j], t, f, o)
                    break
    if o[O_STATUS] == RUNNING and rules.barrier:
        for ax in range(6):
            if ev[6 + ax] >= 1.0:
                _end(L.ST_BARRIER, ax, ev[ax], t, f, o)
                break
    status = int(o[O_STATUS])
    M = _meter(d, task, rules.tol)
    if status == RUNNING and k == rules.n_steps:
        # the final row, measured as run_kernel measures it (with the controller's command)
        last = u_base if residual else u_cmd
        metrics_row(M, k, t, xm, r, diag, last, mask, blf)
        metrics_finish(M, dt, 0.0, L.ST_COMPLETED, t, -1, 0.0, ii[I_CLIPS])
        o[O_STATUS] = L.ST_COMPLETED
    elif status != RUNNING:
        metrics_finish(M, dt, 0.0, status, f[F_EVENT], int(o[O_AXIS]), f[F_VALUE], ii[I_CLIPS])
    f[F_REWARD] = _reward(task.rw, ev, xm, r, effort)


@kernel
def _reward(rw: np.ndarray, ev: np.ndarray, xm: np.ndarray, r: np.ndarray, effort: float) -> float:
    """Reward of the state reached (errors of the true state, ``ev``)."""
    cost = rw[1] * (ev[3] ** 2 + ev[4] ** 2 + ev[5] ** 2)
    evz = xm[7] - r[L.REF_Z + 1]
    evx = xm[9] - r[L.REF_X + 1]
    evy = xm[11] - r[L.REF_Y + 1]
    cost += rw[2] * (evz**2 + evx**2 + evy**2)
    cost += rw[3] * (ev[0] ** 2 + ev[1] ** 2) + rw[4] * ev[2] ** 2 + rw[5] * effort
    return rw[0] - cost


@numba.njit(cache=CACHE, parallel=True, error_model="numpy")
def step_kernel(
    fleet: Fleet, task: Task, rules: Rules, A: np.ndarray, answers: Answers, index: np.ndarray
) -> None:
    """Advance the drones ``index`` by one controller period each, in parallel."""
    for j in numba.prange(index.shape[0]):
        i = index[j]
        _step_one(_drone(fleet, i), task, rules, A[i], _answer(answers, i))
