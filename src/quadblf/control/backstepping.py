"""Classical backstepping, paper section 4 (errors are desired - actual).

For each channel ``x1' = x2, x2' = f(x) + b u`` the two steps are
``e1 = y_d - x1``, ``x2d = y_d' + k1 e1``, ``e2 = x2d - x2`` and

    u = (1/b) [y_d'' - f(x) + k1 (e2 - k1 e1) + e1 + k2 e2]        (eq. 16)

so that ``V = (e1^2 + e2^2)/2`` has ``V' = -k1 e1^2 - k2 e2^2``. Roll, pitch,
yaw use eq. (16) and section 4.2; z uses section 4.2's ``U1``; x and y (which
the paper does not write) follow docs/paper-errata.md#backstepping:
``U_x = (m/U1)[x_d'' + k9 (e10 - k9 e9) + e9 + k10 e10]``, likewise ``U_y``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import _layout as L
from ..layout import command, controller, nominal, reference, state
from ..model.parameters import VehicleParams
from .base import CascadeGains, Controller
from .outer import attitude_command, desired_attitude, gains_of, write_outer_diagnostics
from .registry import register
from .tuned_presets import tuned_preset

__all__ = ["Backstepping", "BacksteppingGains", "backstepping_eval"]

from .._compile.jit import kernel as jit


@dataclass(frozen=True)
class BacksteppingGains(CascadeGains):
    """Gains of section 4; defaults are the paper's section 7.1 values."""

    k1: float = 55.0
    k2: float = 45.0
    k3: float = 52.0
    k4: float = 47.0
    k5: float = 2.0
    k6: float = 1.9
    k7: float = 2.7
    k8: float = 1.4
    k9: float = 2.8
    k10: float = 1.3
    k11: float = 2.5
    k12: float = 2.5


@jit
def channel_law(
    yd: float, dyd: float, ddyd: float, x1: float, x2: float, k1: float, k2: float
) -> tuple:
    """Two-step backstepping for ``x1' = x2, x2' = v`` (errors desired - actual).

    Returns ``(v, e1, e2)`` where ``v = y_d'' + k1 (e2 - k1 e1) + e1 + k2 e2``
    is the acceleration that makes ``V' = -k1 e1^2 - k2 e2^2``.
    """
    e1 = yd - x1
    e2 = dyd + k1 * e1 - x2
    v = ddyd + k1 * (e2 - k1 * e1) + e1 + k2 * e2
    return v, e1, e2


@jit
def backstepping_eval(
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
    """Classical backstepping law (section 4) and the command-filter derivatives.

    ``x`` paper-form state (12,), ``xc`` controller states, ``r`` reference
    sample (NREF,), ``wr`` rotor-speed imbalance. Writes ``[U1..U4]`` into
    ``u_out`` (only when ``at_sample``), the controller-state derivatives into
    ``xcdot`` and diagnostics into ``diag``. Returns ``(code, axis, value)``:
    ``code`` 0 (law defined) or 1 (an error reached its barrier: ``axis`` in
    phi, theta, psi, z, x, y order and the error ``value``).
    """
    m = C[nominal.m]
    ix = C[nominal.Ix]
    iy = C[nominal.Iy]
    iz = C[nominal.Iz]
    g = C[nominal.g]
    jr = C[nominal.Jr]
    k = gains_of(C)
    phi = x[state.phi]
    dphi = x[state.phi_dot]
    th = x[state.theta]
    dth = x[state.theta_dot]
    psi = x[state.psi]
    dpsi = x[state.psi_dot]
    cc = math.cos(phi) * math.cos(th)

    # altitude, section 4.2 (z down: z'' = g - U1 c(phi) c(theta) / m)
    vz, e7, e8 = channel_law(
        r[reference.z],
        r[reference.z_dot],
        r[reference.z_ddot],
        x[state.z],
        x[state.z_dot],
        k[6],
        k[7],
    )
    u1 = m / cc * (g - vz)

    # position, the x/y laws of docs/paper-errata.md#backstepping: x'' = U_x U1 / m
    vx, e9, e10 = channel_law(
        r[reference.x],
        r[reference.x_dot],
        r[reference.x_ddot],
        x[state.x],
        x[state.x_dot],
        k[8],
        k[9],
    )
    vy, e11, e12 = channel_law(
        r[reference.y],
        r[reference.y_dot],
        r[reference.y_ddot],
        x[state.y],
        x[state.y_dot],
        k[10],
        k[11],
    )
    u1g = u1
    guard = 0.0
    if u1g < C[controller.u1_min]:
        u1g = C[controller.u1_min]
        guard = 1.0
    ux = m * vx / u1g
    uy = m * vy / u1g
    psi_d = r[reference.psi]
    phi_c, theta_c, limited = attitude_command(ux, uy, psi_d, C[controller.max_tilt])
    ad = desired_attitude(C, xc, r, phi_c, theta_c, xcdot)
    if not at_sample:
        return controller.OK, -1, 0.0

    # attitude, eq. (16) and section 4.2 (a_i, b_i of eq. 4 from the nominal model)
    a1 = (iy - iz) / ix
    a3 = -jr / ix
    a4 = (iz - ix) / iy
    a6 = jr / iy
    a7 = (ix - iy) / iz
    v2, e1, e2 = channel_law(ad[0], ad[1], ad[2], phi, dphi, k[0], k[1])
    v3, e3, e4 = channel_law(ad[3], ad[4], ad[5], th, dth, k[2], k[3])
    v4, e5, e6 = channel_law(
        psi_d, r[reference.psi_dot], r[reference.psi_ddot], psi, dpsi, k[4], k[5]
    )
    u_out[command.U1] = u1
    u_out[command.U2] = ix * (v2 - a1 * dth * dpsi - a3 * dth * wr)
    u_out[command.U3] = iy * (v3 - a4 * dphi * dpsi - a6 * dphi * wr)
    u_out[command.U4] = iz * (v4 - a7 * dth * dphi)

    write_outer_diagnostics(
        diag,
        phi_c,
        theta_c,
        ad,
        0.5 * (e1 * e1 + e2 * e2 + e3 * e3 + e4 * e4 + e5 * e5 + e6 * e6),
        0.5 * (e7 * e7 + e8 * e8 + e9 * e9 + e10 * e10 + e11 * e11 + e12 * e12),
        guard,
        limited,
    )
    return controller.OK, -1, 0.0


@register
@dataclass(frozen=True, kw_only=True)
class Backstepping(Controller):
    """Classical backstepping controller (paper section 4) for all six channels.

    Parameters
    ----------
    gains : BacksteppingGains
        Paper defaults ``k1..k12 = 55, 45, 52, 47, 2, 1.9, 2.7, 1.4, 2.8, 1.3, 2.5, 2.5``.
    outer, nominal
        See :class:`~quadblf.control.base.Controller`.
    """

    name = "backstepping"
    kind = 0
    law = staticmethod(backstepping_eval)
    reference = "paper section 4; x/y laws: docs/design.md"
    label = "backstepping"
    colour = "tab:blue"
    paper_section = 4
    presets = {
        "paper": BacksteppingGains(),
        "tuned": tuned_preset("backstepping", BacksteppingGains),  # docs/tuning.md
    }
    default_preset = "paper"
    positive_slots = slice(L.C_K, L.C_K + 12)
    # the recommended preset (default_preset); Backstepping(gains="paper") for another
    gains: BacksteppingGains = field(default_factory=lambda: Backstepping.default_gains())

    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        C[L.C_K : L.C_K + 12] = self.gains.as_array()
