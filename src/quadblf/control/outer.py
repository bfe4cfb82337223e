"""Shared outer loop: desired roll/pitch from the position loop, and the command filter.

The position loop produces the virtual inputs ``U_x, U_y`` (``x'' = U_x U1/m``,
``y'' = U_y U1/m``); eq. (45), corrected as in ``docs/paper-errata.md#eq45``,
turns them into desired roll and pitch. The attitude laws also need ``phi_d'``
and ``phi_d''`` (theta likewise), which the paper never says how to obtain
(``docs/paper-errata.md#desired-angle-derivatives``). The default here is a
second-order command filter (Farrell et al., *Command Filtered Backstepping*,
IEEE TAC 54(6), 2009)::

    phi_f'' = wn^2 (phi_c - phi_f) - 2 zeta wn phi_f'

whose states ``phi_f, phi_f'`` are integrated with the plant, so
``(phi_d, phi_d', phi_d'') = (phi_f, phi_f', phi_f'')`` are exactly consistent.
The alternative ``"none"`` uses the raw command with zero derivatives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .. import _layout as L
from ..errors import check_choice, check_positive, check_range
from ..layout import controller, diagnostics

__all__ = [
    "OuterLoopSettings",
    "attitude_command",
    "filtered_attitude",
    "desired_attitude",
    "gains_of",
]

from .._compile.jit import kernel as jit


@dataclass(frozen=True)
class OuterLoopSettings:
    """How desired roll and pitch and their derivatives are produced.

    Parameters
    ----------
    derivatives : {"filter", "none"}
        ``"filter"`` (default): second-order command filter gives
        ``phi_d, phi_d', phi_d''`` (theta likewise). ``"none"``: use the raw
        eq. (45) angles and neglect their derivatives.
    filter_omega : float
        Command-filter natural frequency (rad/s). Default 20: ten times the
        paper's position-loop bandwidth (~2 rad/s), and slow enough for a
        1 kHz zero-order-held attitude law to follow. Faster filters pass the
        t = 3 s reference jump on as a large third derivative of ``phi_d``
        that the held input cannot follow within a step: with 50 rad/s the
        attitude Lyapunov function rises to 0.05 after the jump (6e-4 with
        20 rad/s; both shrink as dt^2), while the position RMSE changes by
        less than 1 %.
    filter_zeta : float
        Command-filter damping ratio. Default 1 (critically damped: the
        filtered command does not overshoot).
    max_tilt : float
        Largest commanded roll or pitch (rad): the arguments of the two
        ``asin`` of eq. (45) are kept within ``[-sin(max_tilt), sin(max_tilt)]``.
        Default ``pi/3`` (60 deg); must lie in (0, pi/2). How often the limit
        is active is recorded (diagnostic ``tilt_limited``).
    thrust_floor : float
        Smallest ``U1`` (N) used as the divisor in ``U_x = m (...) / U1`` (the
        paper's eq. (45) needs ``U1 > 0``). ``U1`` itself is not changed.
        Default 0.1 N (about 16 % of hover thrust). Activity recorded as
        diagnostic ``thrust_guard``.
    attitude_source : {"position_loop", "reference"}
        Where desired roll and pitch come from. ``"position_loop"`` (default):
        eq. (45) and the derivative setting above. ``"reference"``: straight
        from the reference's attitude signals with exact derivatives (see
        :class:`~quadblf.references.AttitudeTrajectory`), for attitude-subsystem
        experiments; the x/y loops are then open.
    """

    derivatives: Literal["filter", "none"] = "filter"
    filter_omega: float = 20.0
    filter_zeta: float = 1.0
    max_tilt: float = math.pi / 3.0
    thrust_floor: float = 0.1
    attitude_source: Literal["position_loop", "reference"] = "position_loop"

    def __post_init__(self) -> None:
        check_choice("outer_loop.derivatives", self.derivatives, ("filter", "none"))
        check_choice(
            "outer_loop.attitude_source", self.attitude_source, ("position_loop", "reference")
        )
        check_positive("outer_loop.filter_omega", self.filter_omega, "rad/s")
        check_positive("outer_loop.filter_zeta", self.filter_zeta)
        check_range(
            "outer_loop.max_tilt",
            self.max_tilt,
            0.0,
            math.pi / 2,
            "rad",
            low_open=True,
            high_open=True,
        )
        check_positive("outer_loop.thrust_floor", self.thrust_floor, "N")

    def pack_into(self, C: np.ndarray) -> None:
        """Write into a controller vector."""
        C[L.C_DERIV] = L.DERIV_FILTER if self.derivatives == "filter" else L.DERIV_NONE
        C[L.C_WN] = self.filter_omega
        C[L.C_ZETA] = self.filter_zeta
        C[controller.max_tilt] = self.max_tilt
        C[controller.u1_min] = self.thrust_floor
        C[L.C_ATTSRC] = (
            L.ATT_FROM_REFERENCE if self.attitude_source == "reference" else L.ATT_FROM_POSITION
        )


@jit
def gains_of(C: np.ndarray) -> tuple:
    """The twelve gains ``(k1, ..., k12)`` of a controller vector as a tuple.

    A tuple (indexed with constants) rather than a slice of ``C``: no array
    view is created on the hot path.
    """
    o = L.C_K
    return (
        C[o],
        C[o + 1],
        C[o + 2],
        C[o + 3],
        C[o + 4],
        C[o + 5],
        C[o + 6],
        C[o + 7],
        C[o + 8],
        C[o + 9],
        C[o + 10],
        C[o + 11],
    )


@jit
def _clip(v: float, lim: float) -> float:
    if v > lim:
        return lim
    if v < -lim:
        return -lim
    return v


@jit
def attitude_command(ux: float, uy: float, psi_d: float, max_tilt: float) -> tuple:
    """Eq. (45) as corrected in docs/paper-errata.md#eq45, with the asin arguments limited.

    ``phi_d = asin(U_x s(psi_d) - U_y c(psi_d))``,
    ``theta_d = asin((U_x c(psi_d) + U_y s(psi_d)) / c(phi_d))``; both follow
    from ``U_x s(psi) - U_y c(psi) = s(phi)`` and ``U_x c(psi) + U_y s(psi) = c(phi) s(theta)``.

    Returns
    -------
    phi_c, theta_c : float
        Commanded roll and pitch (rad).
    limited : float
        1.0 if either argument was limited to ``sin(max_tilt)``, else 0.0.
    """
    smax = math.sin(max_tilt)
    s = math.sin(psi_d)
    c = math.cos(psi_d)
    a1 = ux * s - uy * c
    a1c = _clip(a1, smax)
    phi_c = math.asin(a1c)
    # docs/paper-errata.md#eq45: the paper prints (U_x s psi_d - U_y c psi_d)/c phi_d here
    a2 = (ux * c + uy * s) / math.cos(phi_c)
    a2c = _clip(a2, smax)
    theta_c = math.asin(a2c)
    limited = 1.0 if (a1c != a1 or a2c != a2) else 0.0
    return phi_c, theta_c, limited


@jit
def filtered_attitude(
    C: np.ndarray, xc: np.ndarray, phi_c: float, theta_c: float, xcdot: np.ndarray
) -> tuple:
    """Desired roll/pitch and derivatives from the command filter (or raw).

    Returns ``(phi_d, phi_d', phi_d'', theta_d, theta_d', theta_d'')`` and
    writes the filter-state derivatives into ``xcdot[0:4]``.
    """
    if C[L.C_DERIV] == L.DERIV_NONE:
        for i in range(L.NXC_FILTER):
            xcdot[i] = 0.0
        return phi_c, 0.0, 0.0, theta_c, 0.0, 0.0
    wn = C[L.C_WN]
    zeta = C[L.C_ZETA]
    pf = xc[L.XC_PHI_F]
    dpf = xc[L.XC_DPHI_F]
    tf = xc[L.XC_THETA_F]
    dtf = xc[L.XC_DTHETA_F]
    ddpf = wn * wn * (phi_c - pf) - 2.0 * zeta * wn * dpf
    ddtf = wn * wn * (theta_c - tf) - 2.0 * zeta * wn * dtf
    xcdot[L.XC_PHI_F] = dpf
    xcdot[L.XC_DPHI_F] = ddpf
    xcdot[L.XC_THETA_F] = dtf
    xcdot[L.XC_DTHETA_F] = ddtf
    return pf, dpf, ddpf, tf, dtf, ddtf


@jit
def desired_attitude(
    C: np.ndarray, xc: np.ndarray, r: np.ndarray, phi_c: float, theta_c: float, xcdot: np.ndarray
) -> tuple:
    """``(phi_d, phi_d', phi_d'', theta_d, theta_d', theta_d'')`` for the attitude laws.

    From the command filter / raw command (:func:`filtered_attitude`), or from
    the reference's attitude signals when ``attitude_source = "reference"``.
    Also writes the filter-state derivatives into ``xcdot[0:4]``.
    """
    out = filtered_attitude(C, xc, phi_c, theta_c, xcdot)
    if C[L.C_ATTSRC] == L.ATT_FROM_REFERENCE:
        a = L.REF_ATT
        return r[a], r[a + 1], r[a + 2], r[a + 3], r[a + 4], r[a + 5]
    return out


@jit
def write_outer_diagnostics(
    diag: np.ndarray,
    phi_c: float,
    theta_c: float,
    ad: tuple,
    v_att: float,
    v_pos: float,
    guard: float,
    limited: float,
) -> None:
    """The diagnostics every controller records at a sample: commanded and desired attitude
    (``ad`` from :func:`desired_attitude`), attitude and position Lyapunov values, guards."""
    diag[diagnostics.phi_c] = phi_c
    diag[diagnostics.theta_c] = theta_c
    diag[diagnostics.phi_d] = ad[0]
    diag[diagnostics.phi_d_dot] = ad[1]
    diag[diagnostics.phi_d_ddot] = ad[2]
    diag[diagnostics.theta_d] = ad[3]
    diag[diagnostics.theta_d_dot] = ad[4]
    diag[diagnostics.theta_d_ddot] = ad[5]
    diag[diagnostics.V_att] = v_att
    diag[diagnostics.V_pos] = v_pos
    diag[diagnostics.thrust_guard] = guard
    diag[diagnostics.tilt_limited] = limited
