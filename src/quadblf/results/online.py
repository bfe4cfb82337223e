"""Per-run metrics accumulated during the run, so that no time series is needed.

The simulator calls :func:`metrics_row` at every step with the quantities a
recorded row would hold (paper-form state, reference, diagnostics, commanded
input, rotor mask) and :func:`metrics_finish` once at the end. The results
are the quantities of :func:`quadblf.results.metrics.summary` with the same discrete
conventions, for the run recorded at every step (``record_every = 1``):

* RMS and max of the tracking error ``desired - actual`` (angles in degrees);
* ``U1`` peak, minimum, final and mean over the final ``steady_last`` seconds;
* control effort ``sum ||u_i||^2 (t_{i+1} - t_i)`` over all rows but the last;
* fractions of rows with a rotor out of range, the thrust floor, the tilt
  limit;
* convergence time: the time of the row after the last one whose position
  error norm is ``>= tol`` (the first row if none; nan if the last row is);
* constraint excursions of ``e = actual - desired`` against ``[lower, upper]``:
  entries into ``e/upper >= 1`` or ``e/lower >= 1``, time outside (each row
  outside counts until the next row; the last row counts as long as the one
  before it), peak ratio, first time outside, and the range of ``e``;
* the BLF's ``V2`` at the first row (Proposition 1).

Sums are accumulated in time order, where NumPy sums pairwise; the two agree
to rounding (relative differences of order 1e-13 over a 30 000-step run).
Layout of the metric vector: :mod:`quadblf.results.table` (the ``M_*`` offsets).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .. import _layout as L
from .._compile.jit import inline_kernel, kernel
from ..layout import diagnostics, reference, state
from . import table as T

__all__ = [
    "Meter",
    "metrics_start",
    "metrics_row",
    "metrics_finish",
    "ring_size",
    "axis_errors",
    "bound_ratio",
    "RAD2DEG",
]

RAD2DEG = 180.0 / math.pi
"""The factor of ``numpy.degrees`` (``np.degrees(e) == e * RAD2DEG`` bit for bit)."""


class Meter(NamedTuple):
    """What the online metrics of one run read and write (a bundle numba passes as a struct)."""

    met: np.ndarray
    """(NM,) the metric vector (layout :mod:`quadblf.results.table`)."""
    acc: np.ndarray
    """(NA,) accumulators between rows."""
    ring: np.ndarray
    """(2, n) ``(t, U1)`` of the latest rows, for the steady U1."""
    bounds: np.ndarray
    """(12,) constraint bounds ``[lower (6), upper (6)]`` in AXES order."""
    tol: float
    """Convergence tolerance (m)."""


@kernel
def ring_size(steady_last: float, dt: float) -> int:
    """Length of the U1 ring buffer that holds the final ``steady_last`` seconds."""
    return int(steady_last / dt) + 3


@kernel
def metrics_start(M: Meter) -> None:
    """Initialise the metric vector ``M.met`` (NM,) and its accumulators ``M.acc`` (NA,)."""
    met = M.met
    acc = M.acc
    for i in range(T.NM):
        met[i] = 0.0
    for i in range(L.NA):
        acc[i] = 0.0
    for a in range(6):
        met[T.M_MAXERR + a] = 0.0
        met[T.M_VPEAK + a] = -math.inf
        met[T.M_VFIRST + a] = math.nan
        met[T.M_EMIN + a] = math.inf
        met[T.M_EMAX + a] = -math.inf
    met[T.M_U1_PEAK] = -math.inf
    met[T.M_U1_MIN] = math.inf
    met[T.M_V2_0] = math.nan
    acc[L.A_LAST_ABOVE] = -1.0


@inline_kernel
def bound_ratio(e: float, lower: float, upper: float) -> float:
    """``e / upper`` for ``e >= 0``, ``e / lower`` below: 1 on the barrier, >= 1 outside.

    The evaluator's verdict on one error ``e = actual - desired``
    (:func:`quadblf.model.constraints.bound_fraction` on a recorded run).
    """
    return e / upper if e >= 0.0 else e / lower


@kernel
def axis_errors(xm: np.ndarray, r: np.ndarray, diag: np.ndarray) -> tuple:
    """Errors ``desired - actual`` in AXES order (rad, m), as ``SimResult.tracking_error``."""
    return (
        diag[diagnostics.phi_d] - xm[state.phi],
        diag[diagnostics.theta_d] - xm[state.theta],
        r[reference.psi] - xm[state.psi],
        r[reference.z] - xm[state.z],
        r[reference.x] - xm[state.x],
        r[reference.y] - xm[state.y],
    )


@kernel
def metrics_row(
    M: Meter,
    i: int,
    t: float,
    xm: np.ndarray,
    r: np.ndarray,
    diag: np.ndarray,
    u_cmd: np.ndarray,
    mask: int,
    blf: bool,
) -> None:
    """Account for row ``i`` (time ``t``) of the run: paper-form state ``xm``,
    reference ``r``, diagnostics ``diag``, commanded input ``u_cmd``, rotor mask
    ``mask``; ``blf``: the run's controller reports V2 (its first value is a metric).

    ``M.bounds`` (12,) holds ``[lower (6), upper (6)]`` of the constraints in
    AXES order; ``M.ring`` (2, n) receives ``(t, U1)`` of the latest rows.
    """
    met = M.met
    acc = M.acc
    ring = M.ring
    bounds = M.bounds
    tol = M.tol
    e = axis_errors(xm, r, diag)
    if i > 0:
        dt_prev = t - acc[L.A_PREV_T]
        acc[L.A_EFFORT] += acc[L.A_PREV_USQ] * dt_prev
        for a in range(6):
            if acc[L.A_PREV_OUT + a] != 0.0:
                met[T.M_VTIME + a] += dt_prev
    else:
        if blf:
            met[T.M_V2_0] = diag[diagnostics.V2]
    for a in range(6):
        ea = e[a]
        se = ea * RAD2DEG if a < 3 else ea
        acc[L.A_SUM2 + a] += se * se
        if abs(se) > met[T.M_MAXERR + a]:
            met[T.M_MAXERR + a] = abs(se)
        # constraints act on e = actual - desired
        ec = -ea
        ratio = bound_ratio(ec, bounds[a], bounds[6 + a])
        outside = ratio >= 1.0
        if outside:
            if acc[L.A_PREV_OUT + a] == 0.0:
                met[T.M_VCOUNT + a] += 1.0
            if math.isnan(met[T.M_VFIRST + a]):
                met[T.M_VFIRST + a] = t
        acc[L.A_PREV_OUT + a] = 1.0 if outside else 0.0
        if ratio > met[T.M_VPEAK + a]:
            met[T.M_VPEAK + a] = ratio
        if ec < met[T.M_EMIN + a]:
            met[T.M_EMIN + a] = ec
        if ec > met[T.M_EMAX + a]:
            met[T.M_EMAX + a] = ec
    u1 = u_cmd[0]
    if u1 > met[T.M_U1_PEAK]:
        met[T.M_U1_PEAK] = u1
    if u1 < met[T.M_U1_MIN]:
        met[T.M_U1_MIN] = u1
    met[T.M_U1_FINAL] = u1
    acc[L.A_PREV_USQ] = u_cmd[0] ** 2 + u_cmd[1] ** 2 + u_cmd[2] ** 2 + u_cmd[3] ** 2
    if mask != 0:
        acc[L.A_NSAT] += 1.0
    if diag[diagnostics.thrust_guard] > 0.0:
        acc[L.A_NGUARD] += 1.0
    if diag[diagnostics.tilt_limited] > 0.0:
        acc[L.A_NTILT] += 1.0
    # position error norm over (x, y, z), as metrics.convergence_time sums it
    err = math.sqrt(e[4] ** 2 + e[5] ** 2 + e[3] ** 2)
    if err >= tol:
        acc[L.A_LAST_ABOVE] = i
    n_ring = ring.shape[1]
    slot = i % n_ring
    ring[0, slot] = t
    ring[1, slot] = u1
    acc[L.A_PREV_T2] = acc[L.A_PREV_T]
    acc[L.A_PREV_T] = t
    met[T.M_SAMPLES] = i + 1


@kernel
def metrics_finish(
    M: Meter,
    dt: float,
    steady_last: float,
    status: int,
    t_event: float,
    ev_axis: int,
    ev_value: float,
    clips: int,
) -> None:
    """Turn the accumulators into the metrics after the last row."""
    met = M.met
    acc = M.acc
    ring = M.ring
    n = int(met[T.M_SAMPLES])
    met[T.M_STATUS] = status
    met[T.M_CLIPS] = clips
    if status == L.ST_COMPLETED:
        met[T.M_EV_TIME] = math.nan
        met[T.M_EV_AXIS] = -1.0
        met[T.M_EV_VALUE] = math.nan
    else:
        met[T.M_EV_TIME] = t_event
        met[T.M_EV_AXIS] = ev_axis
        met[T.M_EV_VALUE] = ev_value
    if n == 0:
        met[T.M_T_END] = t_event
        for j in range(T.M_MEASURED, T.NM):
            met[j] = math.nan
        return
    t_last = acc[L.A_PREV_T]
    met[T.M_T_END] = t_last if status == L.ST_COMPLETED else t_event
    for a in range(6):
        met[T.M_RMSE + a] = math.sqrt(acc[L.A_SUM2 + a] / n)
        if acc[L.A_PREV_OUT + a] != 0.0:
            # the last row counts as long as the one before it (np.diff with append)
            gap = t_last - acc[L.A_PREV_T2] if n > 1 else 0.0
            met[T.M_VTIME + a] += (t_last + gap) - t_last
    met[T.M_EFFORT] = acc[L.A_EFFORT]
    met[T.M_SATFRAC] = acc[L.A_NSAT] / n
    met[T.M_GUARD] = acc[L.A_NGUARD] / n
    met[T.M_TILTLIM] = acc[L.A_NTILT] / n
    last_above = int(acc[L.A_LAST_ABOVE])
    if last_above < 0:
        met[T.M_CONV] = 0.0 * dt  # the first row's time
    elif last_above == n - 1:
        met[T.M_CONV] = math.nan
    else:
        met[T.M_CONV] = (last_above + 1) * dt
    # mean U1 over rows with t >= t_last - steady_last, oldest first
    n_ring = ring.shape[1]
    start = t_last - steady_last
    total = 0.0
    count = 0
    first = n - n_ring if n > n_ring else 0
    for row in range(first, n):
        slot = row % n_ring
        if ring[0, slot] >= start:
            total += ring[1, slot]
            count += 1
    met[T.M_U1_STEADY] = total / count
