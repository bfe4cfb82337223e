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

import numba
import numpy as np

from .. import _layout as L
from .._compile.jit import CACHE, kernel
from ..control.dispatch import controller_constrain, controller_eval, controller_start
from ..model.disturbances import add_measurement_noise, noise_active
from ..model.dynamics import actuate, mix_scalar, paper_to_plant_state, plant_to_paper_state
from ..references import reference_kernel
from ..results.online import axis_errors, bound_ratio, metrics_finish, metrics_row, metrics_start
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


@kernel
def _observe(
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    y: np.ndarray,
    yc: np.ndarray,
    s: np.ndarray,
    k: int,
    dt: float,
    residual: bool,
    xm: np.ndarray,
    r: np.ndarray,
    bounds: np.ndarray,
    un: np.ndarray,
    obs: np.ndarray,
    ev: np.ndarray,
) -> tuple:
    """The controller sample at step ``k``: measurement, the controller's command, observation.

    As at a sample of ``run_kernel``: the reference and the true paper-form
    state at ``t = k dt`` into ``r``, ``xm``; the measured state (true state
    plus the noise of step ``k``) into ``s[S_XN:]``; in residual mode the law
    evaluated on it (command into ``s[S_UBASE:]``, diagnostics, state
    derivatives). Then the observation ``obs`` (from the measured state) and
    ``ev``: errors ``e = actual - desired`` of the true state (6, AXES order)
    and their bound ratios (6).

    Returns ``(code, axis, value)`` of the law (``CODE_BARRIER`` if an error
    reached its barrier).
    """
    t = k * dt
    xn = s[S_XN : S_XN + L.NX]
    noise = s[S_NOISE : S_NOISE + L.NX]
    diag = s[S_DIAG : S_DIAG + L.ND]
    u_cmd = s[S_UCMD : S_UCMD + 4]
    reference_kernel(R, t, r)
    plant_to_paper_state(y, P, xm)
    for i in range(L.NX):
        xn[i] = xm[i]
    if noise_active(P):
        add_measurement_noise(P, k, xn, noise)
    code = L.CODE_OK
    axis = -1
    value = 0.0
    if residual:
        wr = _omega_r(y, P, s[S_WHELD : S_WHELD + 4])
        code, axis, value = controller_eval(
            C, t, xn, yc, r, wr, u_cmd, True, s[S_UBASE : S_UBASE + 4], s[S_XCD:], diag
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
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    x0: np.ndarray,
    extra: np.ndarray,
    y: np.ndarray,
    s: np.ndarray,
    ii: np.ndarray,
    wk: np.ndarray,
    met: np.ndarray,
    acc: np.ndarray,
    dt: float,
    residual: bool,
    bounds: np.ndarray,
    un: np.ndarray,
    obs: np.ndarray,
    ev: np.ndarray,
    f: np.ndarray,
    o: np.ndarray,
) -> None:
    """Start a drone's episode at the paper-form state ``x0`` (as ``simulate`` starts a run)."""
    nxc = int(C[L.C_NXC])
    paper_to_plant_state(x0, P, y[: L.NX])
    for j in range(L.NX, y.shape[0]):
        y[j] = 0.0
    yc = y[L.NXP : L.NXP + nxc]
    for i in range(NS):
        s[i] = 0.0
    ii[I_K] = 0
    ii[I_MASK] = 0
    ii[I_CLIPS] = 0
    metrics_start(met, acc)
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
            C, R, x0, 0.0, yc, wk[_K_R, : L.NREF], wk[_K_USCR, :4], wk[_K_C1], wk[_K_XMS, : L.ND]
        )
        if code == L.CODE_BARRIER:
            o[O_STATUS] = L.ST_BARRIER
            o[O_AXIS] = axis
            f[F_VALUE] = value
            return
        for i in range(L.ND):
            s[S_DIAG + i] = 0.0
    code, axis, value = _observe(
        P, C, R, y, yc, s, 0, dt, residual, wk[_K_XM, : L.NX], wk[_K_R, : L.NREF], bounds, un,
        obs, ev,
    )  # fmt: skip
    if code == L.CODE_BARRIER:
        o[O_STATUS] = L.ST_BARRIER
        o[O_AXIS] = axis
        f[F_VALUE] = value


@numba.njit(cache=CACHE, parallel=True, error_model="numpy")
def reset_kernel(
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    X0: np.ndarray,
    extra: np.ndarray,
    Y: np.ndarray,
    S: np.ndarray,
    II: np.ndarray,
    WK: np.ndarray,
    MET: np.ndarray,
    ACC: np.ndarray,
    dt: float,
    residual: bool,
    bounds: np.ndarray,
    un: np.ndarray,
    OBS: np.ndarray,
    EV: np.ndarray,
    F: np.ndarray,
    O: np.ndarray,
    index: np.ndarray,
) -> None:
    """Start the episodes of the drones ``index`` at the paper-form states ``X0[index]``."""
    for j in numba.prange(index.shape[0]):
        i = index[j]
        _reset_one(
            P[i], C, R, X0[i], extra, Y[i], S[i], II[i], WK[i], MET[i], ACC[i], dt, residual,
            bounds, un, OBS[i], EV[i], F[i], O[i],
        )  # fmt: skip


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


@kernel
def _step_one(
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    y: np.ndarray,
    s: np.ndarray,
    ii: np.ndarray,
    wk: np.ndarray,
    met: np.ndarray,
    acc: np.ndarray,
    ring: np.ndarray,
    wind: np.ndarray,
    a: np.ndarray,
    amap: np.ndarray,
    un: np.ndarray,
    rw: np.ndarray,
    mode: int,
    n_sub: int,
    n_steps: int,
    dt: float,
    tilt_limit: float,
    bounds: np.ndarray,
    barrier: bool,
    tol: float,
    obs: np.ndarray,
    ev: np.ndarray,
    f: np.ndarray,
    o: np.ndarray,
) -> None:
    """Advance one drone by one controller period with the action ``a`` (4,)."""
    nxc = int(C[L.C_NXC])
    residual = mode == MODE_RESIDUAL
    yp = y[: L.NXP]
    yc = y[L.NXP : L.NXP + nxc]
    ysave = wk[_K_YSAVE]
    u_cmd = s[S_UCMD : S_UCMD + 4]
    u_app = s[S_UAPP : S_UAPP + 4]
    w_held = s[S_WHELD : S_WHELD + 4]
    u_base = s[S_UBASE : S_UBASE + 4]
    diag = s[S_DIAG : S_DIAG + L.ND]
    noise = s[S_NOISE : S_NOISE + L.NX]
    xcd = s[S_XCD:]
    xm = wk[_K_XM, : L.NX]
    r = wk[_K_R, : L.NREF]
    noisy = residual and noise_active(P)
    blf = C[L.C_V2] != 0.0
    k = int(ii[I_K])
    f[F_REWARD] = 0.0
    # the command held over this period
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
    for j in range(4):
        if not math.isfinite(u_cmd[j]):
            _end(L.ST_NONFINITE, L.EV_CONTROL + j, u_cmd[j], k * dt, f, o)
            return
    mask = actuate(u_cmd, P, w_held, u_app)
    ii[I_MASK] = mask
    if P[L.P_TAU] > 0.0 and k == 0:
        for j in range(4):
            yp[L.NX + j] = w_held[j]
    for j in range(n_sub):
        t = k * dt
        plant_to_paper_state(yp, P, xm)
        reference_kernel(R, t, r)
        metrics_row(met, acc, ring, k, t, xm, r, diag, u_cmd, mask, bounds, tol, blf)
        for i in range(L.NXP + nxc):
            ysave[i] = y[i]
        bad = _rk4_step(
            t, dt, yp, yc, nxc, P, C, R, u_cmd, u_app, w_held, j == 0, xcd, diag,
            wk[_K_YT, : L.NXP], wk[_K_YCT], wk[_K_K1, : L.NXP], wk[_K_K2, : L.NXP],
            wk[_K_K3, : L.NXP], wk[_K_K4, : L.NXP], wk[_K_C1], wk[_K_C2], wk[_K_C3], wk[_K_C4],
            wk[_K_XMS, : L.NX], wk[_K_RS, : L.NREF], wk[_K_USCR, :4], wind, noise, noisy,
        )  # fmt: skip
        if bad >= 0:
            value = y[bad]
            for i in range(L.NXP + nxc):  # keep the last finite state
                y[i] = ysave[i]
            _end(L.ST_NONFINITE, bad, value, t + dt, f, o)
            break
        ii[I_CLIPS] += controller_constrain(C, yc)
        k += 1
        t = k * dt
        if abs(yp[0]) >= tilt_limit or abs(yp[2]) >= tilt_limit:
            axis = 0 if abs(yp[0]) >= tilt_limit else 1
            _end(L.ST_TILT, axis, yp[2 * axis], t, f, o)
            break
        if k == n_steps:
            break
        if j < n_sub - 1 and barrier:  # (the last step's state is checked after the sample)
            plant_to_paper_state(yp, P, xm)
            reference_kernel(R, t, r)
            e = axis_errors(xm, r, diag)
            for ax in range(6):
                if bound_ratio(-e[ax], bounds[ax], bounds[6 + ax]) >= 1.0:
                    _end(L.ST_BARRIER, ax, -e[ax], t, f, o)
                    break
            if o[O_STATUS] != RUNNING:
                break
    ii[I_K] = k
    t = k * dt
    f[F_TIME] = t
    code, axis, value = _observe(P, C, R, y, yc, s, k, dt, residual, xm, r, bounds, un, obs, ev)
    if o[O_STATUS] == RUNNING:
        if code == L.CODE_BARRIER:
            _end(L.ST_BARRIER, axis, value, t, f, o)
        elif residual:
            for j in range(4):
                if not math.isfinite(u_base[j]):
                    _end(L.ST_NONFINITE, L.EV_CONTROL + j, u_base[j], t, f, o)
                    break
    if o[O_STATUS] == RUNNING and barrier:
        for ax in range(6):
            if ev[6 + ax] >= 1.0:
                _end(L.ST_BARRIER, ax, ev[ax], t, f, o)
                break
    status = int(o[O_STATUS])
    if status == RUNNING and k == n_steps:
        # the final row, measured as run_kernel measures it (with the controller's command)
        last = u_base if residual else u_cmd
        metrics_row(met, acc, ring, k, t, xm, r, diag, last, mask, bounds, tol, blf)
        metrics_finish(met, acc, ring, dt, 0.0, L.ST_COMPLETED, t, -1, 0.0, ii[I_CLIPS])
        o[O_STATUS] = L.ST_COMPLETED
    elif status != RUNNING:
        metrics_finish(
            met, acc, ring, dt, 0.0, status, f[F_EVENT], int(o[O_AXIS]), f[F_VALUE], ii[I_CLIPS]
        )
    # reward of the state reached (errors of the true state, ev)
    cost = rw[1] * (ev[3] ** 2 + ev[4] ** 2 + ev[5] ** 2)
    evz = xm[7] - r[L.REF_Z + 1]
    evx = xm[9] - r[L.REF_X + 1]
    evy = xm[11] - r[L.REF_Y + 1]
    cost += rw[2] * (evz**2 + evx**2 + evy**2)
    cost += rw[3] * (ev[0] ** 2 + ev[1] ** 2) + rw[4] * ev[2] ** 2 + rw[5] * effort
    f[F_REWARD] = rw[0] - cost


@numba.njit(cache=CACHE, parallel=True, error_model="numpy")
def step_kernel(
    P: np.ndarray,
    C: np.ndarray,
    R: np.ndarray,
    Y: np.ndarray,
    S: np.ndarray,
    II: np.ndarray,
    WK: np.ndarray,
    MET: np.ndarray,
    ACC: np.ndarray,
    RING: np.ndarray,
    WIND: np.ndarray,
    A: np.ndarray,
    amap: np.ndarray,
    un: np.ndarray,
    rw: np.ndarray,
    mode: int,
    n_sub: int,
    n_steps: int,
    dt: float,
    tilt_limit: float,
    bounds: np.ndarray,
    barrier: bool,
    tol: float,
    OBS: np.ndarray,
    EV: np.ndarray,
    F: np.ndarray,
    O: np.ndarray,
    index: np.ndarray,
) -> None:
    """Advance the drones ``index`` by one controller period each, in parallel."""
    for j in numba.prange(index.shape[0]):
        i = index[j]
        w = WIND[i if WIND.shape[0] > 1 else 0]
        _step_one(
            P[i], C, R, Y[i], S[i], II[i], WK[i], MET[i], ACC[i], RING[i], w, A[i], amap, un, rw,
            mode, n_sub, n_steps, dt, tilt_limit, bounds, barrier, tol, OBS[i], EV[i], F[i], O[i],
        )  # fmt: skip
