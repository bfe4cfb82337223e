"""Barrier-Lyapunov-function backstepping, paper section 6, eqs. (35)-(43).

Errors are **actual - desired** here (opposite of section 4): for each channel
``x1' = x2, x2' = f(x) + b u`` with bounds ``lower < e1 < upper``,

    e1 = x1 - y_d,   V1 = 1/2 log(kb^2 / (kb^2 - e1^2))           (eq. 35)
    alpha = -k1 (kb^2 - e1^2) e1 + y_d'                          (eq. 38)
    alpha' = -k1 (kb^2 - 3 e1^2)(x2 - y_d') + y_d''              (analytic)
    e2 = x2 - alpha
    u = (1/b) [-k2 e2 + alpha' - e1/(kb^2 - e1^2) - f(x)]        (eq. 43)

with ``kb = upper`` for ``e1 >= 0`` and ``kb = -lower`` for ``e1 < 0`` (the
asymmetric BLF of Tee, Ge & Tay 2009; symmetric when ``lower = -upper = -eps``),
so that ``V2 = V1 + e2^2/2`` has ``V2' = -k1 e1^2 - k2 e2^2`` (eq. 44).

When an error reaches its barrier (``kb^2 - e1^2 <= 0``: the logarithm is
undefined) the controller reports it and the simulator ends the run with
``Status.BARRIER_LEFT``; nothing is clamped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _layout as L
from ..errors import ConfigError
from ..layout import command, controller, diagnostics, nominal, reference, state
from ..model.constraints import Constraints
from ..model.parameters import VehicleParams
from .base import CascadeGains, Controller
from .outer import attitude_command, desired_attitude, gains_of, write_outer_diagnostics
from .registry import register
from .tuned_presets import tuned_preset

__all__ = ["BLF", "BLFGains", "BLF_MAMBO_GAINS", "blf_eval", "blf_channel"]

from .._compile.jit import inline_kernel
from .._compile.jit import kernel as jit

E_LO = controller.EXTRA
E_HI = controller.EXTRA + 6


@dataclass(frozen=True)
class BLFGains(CascadeGains):
    """Gains of section 6; defaults are the paper's section 7.3 values.

    Note the effective first-step gain is ``k_odd eps^2``: 0.0099 for roll and
    pitch, 25 for x and y with the paper's bounds.
    """

    k1: float = 0.1
    k2: float = 10.0
    k3: float = 0.1
    k4: float = 10.0
    k5: float = 0.1
    k6: float = 10.0
    k7: float = 1.0
    k8: float = 10.0
    k9: float = 1.0
    k10: float = 10.0
    k11: float = 1.0
    k12: float = 10.0


_EPS_ATT = math.pi / 10

BLF_MAMBO_GAINS = BLFGains(
    k1=55.0 / _EPS_ATT**2,
    k2=45.0,
    k3=52.0 / _EPS_ATT**2,
    k4=47.0,
    k5=2.0 / math.pi**2,
    k6=1.9,
    k7=2.7 / 3.0**2,
    k8=1.4,
    k9=2.8 / 5.0**2,
    k10=1.3,
    k11=2.5 / 5.0**2,
    k12=2.5,
)
"""A BLF gain set for the real Mambo (rotor limits on), for the paper's bounds.

Near ``e = 0`` the BLF's first step ``alpha = -k (eps^2 - e^2) e`` acts like the
classical ``x2d`` with gain ``k eps^2``; this set takes ``k_odd = k_bs / eps^2``
with the paper's classical backstepping gains (section 7.1) and the same even
gains, so its small-error behaviour matches the classical design while the
barriers still hold. The paper's BLF gains (effective roll gain 0.0099, x/y 25)
ask for U1 between -4.4 and 2.3 N and leave the pitch barrier under rotor
saturation (``docs/blf.md``)."""


# inlined: called with constant offsets, which numba would compile a copy for, one per constant
@inline_kernel
def _six(C: np.ndarray, o: int) -> tuple:
    """``C[o:o+6]`` as a tuple (no array view on the hot path)."""
    return C[o], C[o + 1], C[o + 2], C[o + 3], C[o + 4], C[o + 5]


@jit
def blf_channel(
    x1: float,
    x2: float,
    yd: float,
    dyd: float,
    ddyd: float,
    lo: float,
    hi: float,
    k1: float,
    k2: float,
) -> tuple:
    """One channel of eqs. (35)-(43).

    Returns ``(v, e1, e2, d, kb, alpha, alpha_dot)``: ``v`` is the desired
    ``x2'`` (``-k2 e2 + alpha' - e1/d``), ``d = kb^2 - e1^2`` (<= 0 means the
    barrier is reached; ``v`` is then meaningless), ``kb`` the active bound
    and ``alpha``, ``alpha'`` the virtual control of eq. (38) and its
    analytic derivative.
    """
    e1 = x1 - yd
    kb = hi if e1 >= 0.0 else -lo
    kb2 = kb * kb
    d = kb2 - e1 * e1
    alpha = -k1 * d * e1 + dyd
    e2 = x2 - alpha
    alpha_dot = -k1 * (kb2 - 3.0 * e1 * e1) * (x2 - dyd) + ddyd
    v = -k2 * e2 + alpha_dot - e1 / d
    return v, e1, e2, d, kb, alpha, alpha_dot


@inline_kernel
def _barrier_reached(position_loop: bool, att: tuple, cz: tuple, cx: tuple, cy: tuple) -> tuple:
    """``(CODE_BARRIER, axis, e)`` for the first error at its barrier, in axis order phi,
    theta, psi, z, x, y (x, y only with the position loop), else ``(CODE_OK, -1, 0)``.
    Each channel is :func:`blf_channel`'s tuple (``e = c[1]``, ``d = c[3]``)."""
    cphi, cth, cpsi = att
    if cphi[3] <= 0.0:
        return controller.BARRIER, 0, cphi[1]
    if cth[3] <= 0.0:
        return controller.BARRIER, 1, cth[1]
    if cpsi[3] <= 0.0:
        return controller.BARRIER, 2, cpsi[1]
    if cz[3] <= 0.0:
        return controller.BARRIER, 3, cz[1]
    if position_loop:
        if cx[3] <= 0.0:
            return controller.BARRIER, 4, cx[1]
        if cy[3] <= 0.0:
            return controller.BARRIER, 5, cy[1]
    return controller.OK, -1, 0.0


@inline_kernel
def _lyapunov(
    diag: np.ndarray, position_loop: bool, att: tuple, cz: tuple, cx: tuple, cy: tuple
) -> tuple:
    """The BLF's ``(V1, V2)`` of the attitude and of the position loops (eq. 44), and the
    margins ``1 - |e|/kb`` of the six errors into ``diag``."""
    cphi, cth, cpsi = att
    v1_att = 0.5 * (
        math.log(cphi[4] * cphi[4] / cphi[3])
        + math.log(cth[4] * cth[4] / cth[3])
        + math.log(cpsi[4] * cpsi[4] / cpsi[3])
    )
    v1_pos = 0.5 * math.log(cz[4] * cz[4] / cz[3])
    v2_pos = 0.5 * cz[2] * cz[2]
    if position_loop:
        v1_pos += 0.5 * (math.log(cx[4] * cx[4] / cx[3]) + math.log(cy[4] * cy[4] / cy[3]))
        v2_pos += 0.5 * (cx[2] * cx[2] + cy[2] * cy[2])
    v2_att = 0.5 * (cphi[2] * cphi[2] + cth[2] * cth[2] + cpsi[2] * cpsi[2])
    diag[diagnostics.margin_phi + 0] = 1.0 - abs(cphi[1]) / cphi[4]
    diag[diagnostics.margin_phi + 1] = 1.0 - abs(cth[1]) / cth[4]
    diag[diagnostics.margin_phi + 2] = 1.0 - abs(cpsi[1]) / cpsi[4]
    diag[diagnostics.margin_phi + 3] = 1.0 - abs(cz[1]) / cz[4]
    diag[diagnostics.margin_phi + 4] = 1.0 - abs(cx[1]) / cx[4]
    diag[diagnostics.margin_phi + 5] = 1.0 - abs(cy[1]) / cy[4]
    return v1_att, v2_att, v1_pos, v2_pos


@jit
def blf_eval(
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
    """BLF backstepping law (signature of ``backstepping_eval``).

    At a sample, returns ``(CODE_BARRIER, axis, e)`` if an error has reached
    its barrier (axis in phi, theta, psi, z, x, y order), else ``(CODE_OK, -1, 0)``.
    """
    m = C[nominal.m]
    ix = C[nominal.Ix]
    iy = C[nominal.Iy]
    iz = C[nominal.Iz]
    g = C[nominal.g]
    jr = C[nominal.Jr]
    k = gains_of(C)
    lo = _six(C, E_LO)
    hi = _six(C, E_HI)
    position_loop = C[L.C_ATTSRC] == L.ATT_FROM_POSITION
    phi = x[state.phi]
    dphi = x[state.phi_dot]
    th = x[state.theta]
    dth = x[state.theta_dot]
    psi = x[state.psi]
    dpsi = x[state.psi_dot]
    cc = math.cos(phi) * math.cos(th)

    # z: eq. (43) with the gravity term restored (docs/paper-errata.md#blf-u1: the paper's
    # U1 omits g)
    cz = blf_channel(
        x[state.z], x[state.z_dot], r[reference.z], r[reference.z_dot], r[reference.z_ddot],
        lo[3], hi[3], k[6], k[7],
    )  # fmt: skip
    u1 = m / cc * (g - cz[0])
    # x, y: U_x = (m/U1)[-k10 e10 + alpha10' - e9/(eps9^2 - e9^2)]
    cx = blf_channel(
        x[state.x], x[state.x_dot], r[reference.x], r[reference.x_dot], r[reference.x_ddot],
        lo[4], hi[4], k[8], k[9],
    )  # fmt: skip
    cy = blf_channel(
        x[state.y], x[state.y_dot], r[reference.y], r[reference.y_dot], r[reference.y_ddot],
        lo[5], hi[5], k[10], k[11],
    )  # fmt: skip
    u1g = u1
    guard = 0.0
    if u1g < C[controller.u1_min]:
        u1g = C[controller.u1_min]
        guard = 1.0
    ux = m * cx[0] / u1g
    uy = m * cy[0] / u1g
    psi_d = r[reference.psi]
    phi_c, theta_c, limited = attitude_command(ux, uy, psi_d, C[controller.max_tilt])
    ad = desired_attitude(C, xc, r, phi_c, theta_c, xcdot)
    if not at_sample:
        return controller.OK, -1, 0.0

    # attitude, eq. (43)
    cphi = blf_channel(phi, dphi, ad[0], ad[1], ad[2], lo[0], hi[0], k[0], k[1])
    cth = blf_channel(th, dth, ad[3], ad[4], ad[5], lo[1], hi[1], k[2], k[3])
    cpsi = blf_channel(
        psi, dpsi, psi_d, r[reference.psi_dot], r[reference.psi_ddot], lo[2], hi[2], k[4], k[5]
    )
    # the commanded attitude first: the start's command filter is set from it even when
    # the barrier check below ends the evaluation (a start tilted as commanded is admissible)
    diag[L.D_PHI_C] = phi_c
    diag[L.D_THETA_C] = theta_c
    att = (cphi, cth, cpsi)
    code, axis, e = _barrier_reached(position_loop, att, cz, cx, cy)
    if code != controller.OK:
        return code, axis, e

    a1 = (iy - iz) / ix
    a3 = -jr / ix
    a4 = (iz - ix) / iy
    a6 = jr / iy
    a7 = (ix - iy) / iz
    u_out[command.U1] = u1
    # (e4 + alpha4) = theta', (e6 + alpha6) = psi', (e2 + alpha2) = phi'
    u_out[command.U2] = ix * (cphi[0] - a1 * dth * dpsi - a3 * dth * wr)
    u_out[command.U3] = iy * (cth[0] - a4 * dphi * dpsi - a6 * dphi * wr)
    u_out[command.U4] = iz * (cpsi[0] - a7 * dth * dphi)

    v1_att, v2_att, v1_pos, v2_pos = _lyapunov(diag, position_loop, att, cz, cx, cy)
    write_outer_diagnostics(
        diag, phi_c, theta_c, ad, v1_att + v2_att, v1_pos + v2_pos, guard, limited
    )
    diag[diagnostics.V1] = v1_att + v1_pos
    diag[diagnostics.V2] = v1_att + v1_pos + v2_att + v2_pos
    return controller.OK, -1, 0.0


@register
@dataclass(frozen=True, kw_only=True)
class BLF(Controller):
    """BLF backstepping (paper section 6) for all six channels.

    Parameters
    ----------
    gains : BLFGains
        Paper defaults ``k1 = k3 = k5 = 0.1``, ``k7 = k9 = k11 = 1``, even
        gains 10.
    constraints : Constraints
        The barriers; paper defaults ``eps(phi, theta, psi, z, x, y) =
        (pi/10, pi/10, pi, 3, 5, 5)``. An axis may have ``(lower, upper)``
        bounds instead (asymmetric BLF). The same object is what
        :func:`quadblf.model.constraints.constraint_violations` measures.
    outer, nominal
        See :class:`~quadblf.control.base.Controller`. With
        ``outer.attitude_source = "reference"`` the x and y loops are open, so
        their errors are neither constrained nor part of ``V1``/``V2``.

    Notes
    -----
    A run must start inside every barrier (``lower < e(0) < upper``);
    :func:`~quadblf.sim.single.simulate` refuses other starts with a
    :class:`~quadblf.errors.ConfigError`.
    """

    name = "blf"
    kind = 2
    law = staticmethod(blf_eval)
    reference = "paper section 6; asymmetric barriers: Tee, Ge & Tay, Automatica 2009"
    label = "BLF"
    colour = "tab:green"
    paper_section = 6
    presets = {
        "paper": BLFGains(),
        "mambo": BLF_MAMBO_GAINS,
        "tuned": tuned_preset("blf", BLFGains),  # docs/tuning.md
    }
    default_preset = "mambo"
    positive_slots = slice(L.C_K, L.C_K + 12)
    # the recommended preset (default_preset); BLF(gains="paper") for another
    gains: BLFGains = field(default_factory=lambda: BLF.default_gains())
    constraints: Constraints = field(default_factory=Constraints)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.constraints, Constraints):
            raise ConfigError(
                "constraints", self.constraints, "a quadblf.model.constraints.Constraints"
            )

    @classmethod
    def settings_from_dict(cls, table: dict[str, Any], *, prefix: str) -> dict[str, Any]:
        for key, value in table.items():
            raise ConfigError(
                f"{prefix}.{key}",
                value,
                "no such BLF setting (barriers go in the [constraints] table)",
            )
        return {}

    def diagnostic_names(self) -> tuple[str, ...]:
        return L.DIAG_NAMES[: L.D_MARGIN + 6]

    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        C[L.C_K : L.C_K + 12] = self.gains.as_array()
        b = self.constraints.bounds()
        C[E_LO : E_LO + 6] = b[:, 0]
        C[E_HI : E_HI + 6] = b[:, 1]
