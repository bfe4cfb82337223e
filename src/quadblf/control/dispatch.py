"""Compiled dispatch from the controller vector's kind to its law.

One function with a branch per controller keeps a single compiled simulator
(and its on-disk cache) for all controllers.
"""

from __future__ import annotations

import numpy as np

from .. import _layout as L
from .._jit import inline_kernel, kernel
from ..references import reference_kernel
from .adaptive import adaptive_constrain, adaptive_eval
from .backstepping import backstepping_eval
from .blf import blf_eval
from .outer import filtered_attitude

__all__ = [
    "controller_eval",
    "controller_constrain",
    "controller_needs_state",
    "controller_start",
]


@kernel
def controller_needs_state(C: np.ndarray) -> bool:
    """True if the controller's state derivatives between samples depend on the plant
    state and reference (adaptive estimates); False if only the command filter runs."""
    return int(C[L.C_KIND]) == L.CTRL_ADAPTIVE


@inline_kernel
def controller_eval(
    C: np.ndarray,
    t: float,
    x: np.ndarray,
    xc: np.ndarray,
    r: np.ndarray,
    wr: float,
    u_held: np.ndarray,
    at_sample: bool,
    u_out: np.ndarray,
    xcdot: np.ndarray,
    diag: np.ndarray,
) -> tuple:
    """Evaluate the controller selected by ``C[C_KIND]``; see ``backstepping_eval``.

    At a sample (``at_sample``) the full law runs: ``u_out``, ``diag`` and the
    controller-state derivatives ``xcdot`` are written. Between samples (RK4
    stages, steps between controller samples) only ``xcdot`` is needed and the
    commanded attitude ``phi_c, theta_c`` is held: it is read from ``diag`` as
    the last sample left it (the sampled implementation of the command filter's
    input). Controllers without further states then need no evaluation at all.
    """
    kind = int(C[L.C_KIND])
    if not at_sample and not controller_needs_state(C):
        filtered_attitude(C, xc, diag[L.D_PHI_C], diag[L.D_THETA_C], xcdot)
        return L.CODE_OK, -1, 0.0
    if kind == L.CTRL_BACKSTEPPING:
        return backstepping_eval(C, t, x, xc, r, wr, u_held, at_sample, u_out, xcdot, diag)
    if kind == L.CTRL_ADAPTIVE:
        return adaptive_eval(C, t, x, xc, r, wr, u_held, at_sample, u_out, xcdot, diag)
    if kind == L.CTRL_BLF:
        return blf_eval(C, t, x, xc, r, wr, u_held, at_sample, u_out, xcdot, diag)
    # unknown kind: report through a non-finite command
    for i in range(4):
        u_out[i] = np.nan
    return L.CODE_OK, -1, 0.0


@kernel
def controller_constrain(C: np.ndarray, xc: np.ndarray) -> int:
    """Apply a controller's state constraints after an integration step.

    Adaptive: the discrete-time part of the estimate projection. Returns the
    number of states moved (0 for controllers without constraints).
    """
    if int(C[L.C_KIND]) == L.CTRL_ADAPTIVE:
        return adaptive_constrain(C, xc)
    return 0


@kernel
def controller_start(
    C: np.ndarray,
    R: np.ndarray,
    x: np.ndarray,
    t0: float,
    xc: np.ndarray,
    r: np.ndarray,
    u: np.ndarray,
    xcdot: np.ndarray,
    diag: np.ndarray,
) -> tuple:
    """Initial controller state of a run (shared by single runs and batches).

    The command filter starts at the first commanded roll and pitch with zero
    rates (no start-up transient); ``xc`` holds the extra states (adaptive
    estimates) on entry and the complete initial state on return. ``r``,
    ``u``, ``xcdot``, ``diag`` are work space.

    Returns
    -------
    code, axis : int
        Of the law evaluated at the start: ``CODE_BARRIER`` and the axis if
        an error lies on or beyond its barrier.
    """
    reference_kernel(R, t0, r)
    for i in range(L.NXC_FILTER):
        xc[i] = 0.0
    for i in range(4):
        u[i] = 0.0
    for i in range(L.ND):
        diag[i] = 0.0
    controller_eval(C, t0, x, xc, r, 0.0, u, True, u, xcdot, diag)
    xc[L.XC_PHI_F] = diag[L.D_PHI_C]
    xc[L.XC_THETA_F] = diag[L.D_THETA_C]
    for i in range(4):
        u[i] = 0.0
    for i in range(L.ND):
        diag[i] = 0.0
    code, axis, _value = controller_eval(C, t0, x, xc, r, 0.0, u, True, u, xcdot, diag)
    return code, axis
