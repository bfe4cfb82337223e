"""Cascaded PID in the structure of MathWorks' Parrot Minidrone flight controller.

The structure is that of the flight control system of MathWorks' Simulink
Parrot Minidrone models (``asbQuadcopter`` / ``parrotMinidroneHover``, the
Minidrone Competition template): an outer x/y position loop whose output is
turned into roll and pitch references through the current yaw, an altitude
loop with gravity feed-forward, and inner roll/pitch PID and yaw PD loops
producing torques. Here every loop is written in acceleration units and
multiplied by the nominal mass or inertia, so one set of gains means the same
bandwidths on any vehicle (MathWorks' gains are in N and N m per unit error).

Errors are desired - actual; derivative terms act on the **measured** rate
(the reference's own analytic rate enters as velocity feed-forward), so the
paper trajectory's jump at t = 3 s gives no derivative kick. With
``i_*`` the integrator states (``i' = e``)::

    a_x = x_d'' + kp_xy e_x + ki_xy i_x + kd_xy (x_d' - x')       (world frame)
    a_y = y_d'' + kp_xy e_y + ki_xy i_y + kd_xy (y_d' - y')
    a_z = z_d'' + kp_z  e_z + ki_z  i_z + kd_z  (z_d' - z')       (z down)
    U1  = max(0, m (g - a_z) / (c(phi) c(theta)))                  (gravity feed-forward)

The commanded roll and pitch make the thrust axis point along the commanded
specific force ``f = (a_x, a_y, g - a_z)`` (z-up components) at the *measured*
yaw ``psi`` (MathWorks rotates by the estimated yaw, so the body-frame tilt
is right at any heading): with ``n = f / |f|``, eq. (45) as corrected in
docs/paper-errata.md#eq45 (:func:`~quadblf.control.outer.attitude_command`) gives
``phi_c = asin(n_x s(psi) - n_y c(psi))``,
``theta_c = asin((n_x c(psi) + n_y s(psi)) / c(phi_c))``. Before that the tilt
is limited to ``C[C_MAXTILT]`` by scaling the horizontal acceleration
(``|a_h| <= (g - a_z) tan(max_tilt)``: the direction of ``a_h`` is kept), and
``g - a_z`` has the floor ``thrust_floor / m`` (diagnostics ``tilt_limited``,
``thrust_guard``). The inner loops::

    U2 = Ix [kp_att (phi_c - phi)     + ki_att i_phi   - kd_att phi']
    U3 = Iy [kp_att (theta_c - theta) + ki_att i_theta - kd_att theta']
    U4 = Iz [kp_yaw (psi_d - psi) + kd_yaw (psi_d' - psi') + psi_d'']

MathWorks' yaw loop is a PD on the measured rate; ``psi_d'`` and ``psi_d''``
are the reference's feed-forward (zero for a constant yaw). No coupling or
gyroscopic term is compensated: this is a plain PID baseline.

Anti-windup, by **clamping**: each integrator lies in ``[-limit, limit]``
(``i_xy_max`` for x, y; ``i_z_max``; ``i_att_max`` for roll, pitch). While an
integrator sits on its limit and its error pushes outward, its derivative is
zero (so RK4 does not carry it past the limit); the ``constrain`` hook
(:func:`pid_constrain`) puts back what a step still carries beyond and
reports how many states it moved. There is no conditional integration on
output saturation: the limits bound the integral action directly.

The integrators are controller states integrated by RK4 with the plant;
between controller samples the law computes their derivatives only, from the
stage state (so the attitude commands inside them follow the stage state,
while the applied command is held).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .._compile.jit import inline_kernel, kernel
from ..layout import command, controller, diagnostics, nominal, reference, state
from ..model.parameters import VehicleParams
from .base import Controller, Gains
from .outer import attitude_command
from .registry import register
from .tuned_presets import tuned_preset

__all__ = ["PID", "PIDGains", "MAMBO_PID_GAINS", "pid_eval", "pid_constrain", "PID_STATE_NAMES"]


PID_STATE_NAMES = ("i_x", "i_y", "i_z", "i_phi", "i_theta")
"""The integrator states (integrals of the errors: m s, m s, m s, rad s, rad s)."""

# controller states (relative to the start of this controller's states)
XC_IX = 0
XC_IY = 1
XC_IZ = 2
XC_IPHI = 3
XC_ITHETA = 4

# gains in C[C_EXTRA:], in PIDGains' field order
G_KP_XY = controller.EXTRA + 0
G_KI_XY = controller.EXTRA + 1
G_KD_XY = controller.EXTRA + 2
G_KP_Z = controller.EXTRA + 3
G_KI_Z = controller.EXTRA + 4
G_KD_Z = controller.EXTRA + 5
G_KP_ATT = controller.EXTRA + 6
G_KI_ATT = controller.EXTRA + 7
G_KD_ATT = controller.EXTRA + 8
G_KP_YAW = controller.EXTRA + 9
G_KD_YAW = controller.EXTRA + 10
G_I_XY_MAX = controller.EXTRA + 11
G_I_Z_MAX = controller.EXTRA + 12
G_I_ATT_MAX = controller.EXTRA + 13
N_GAINS = 14


@dataclass(frozen=True)
class PIDGains(Gains):
    """Gains of the cascaded PID, in acceleration units (multiplied by m or I in the law).

    Defaults: the ``"mambo"`` preset, pole placement for the Parrot Mambo with
    its rotor limits (docs/baselines/pid.md). Each PID loop ``e''' + kd e'' + kp e'
    + ki e = 0`` (integrator included) has its poles at
    ``-p`` and ``-zeta w +- j w sqrt(1 - zeta^2)``:
    ``kd = p + 2 zeta w``, ``kp = w^2 + 2 zeta w p``, ``ki = p w^2``.

    Parameters
    ----------
    kp_xy, ki_xy, kd_xy : 1/s^2, 1/s^3, 1/s
        x/y position loop (world frame), shared by x and y.
    kp_z, ki_z, kd_z : 1/s^2, 1/s^3, 1/s
        Altitude loop.
    kp_att, ki_att, kd_att : 1/s^2, 1/s^3, 1/s
        Roll and pitch loops (torque = inertia x angular acceleration).
    kp_yaw, kd_yaw : 1/s^2, 1/s
        Yaw PD loop.
    i_xy_max : m s
        Limit of the x/y integrators (integral action at most ``ki_xy i_xy_max``).
    i_z_max : m s
        Limit of the altitude integrator.
    i_att_max : rad s
        Limit of the roll/pitch integrators.
    """

    kp_xy: float = 6.8
    ki_xy: float = 2.8
    kd_xy: float = 4.7
    kp_z: float = 6.8
    ki_z: float = 2.8
    kd_z: float = 4.7
    kp_att: float = 580.0
    ki_att: float = 2000.0
    kd_att: float = 41.0
    kp_yaw: float = 100.0
    kd_yaw: float = 20.0
    i_xy_max: float = 0.2
    i_z_max: float = 0.8
    i_att_max: float = 0.01

    nonnegative: ClassVar[frozenset[str]] = frozenset({"ki_xy", "ki_z", "ki_att"})


MAMBO_PID_GAINS = PIDGains()
"""The ``"mambo"`` preset (docs/baselines/pid.md): pole placement for the Parrot Mambo."""


@kernel
def _integrate(e: float, i: float, limit: float) -> float:
    """``i' = e``, except 0 while ``i`` sits on ``+-limit`` and ``e`` pushes outward."""
    if (i >= limit and e > 0.0) or (i <= -limit and e < 0.0):
        return 0.0
    return e


@inline_kernel
def _thrust_direction(
    ax: float, ay: float, fz: float, fz_min: float, max_tilt: float, psi: float
) -> tuple:
    """The attitude ``(phi_c, theta_c)`` that points the thrust along ``f = (a_x, a_y, f_z)``,
    ``f_z`` at least ``fz_min`` and the tilt at most ``max_tilt``, with the thrust-floor and
    tilt-limit flags: ``(phi_c, theta_c, guard, limited)``."""
    guard = 0.0
    if fz < fz_min:
        fz = fz_min
        guard = 1.0
    ah = math.sqrt(ax * ax + ay * ay)
    ah_max = fz * math.tan(max_tilt)
    limited = 0.0
    if ah > ah_max:
        scale = ah_max / ah
        ax *= scale
        ay *= scale
        limited = 1.0
    fn = math.sqrt(ax * ax + ay * ay + fz * fz)
    phi_c, theta_c, lim2 = attitude_command(ax / fn, ay / fn, psi, max_tilt)
    if lim2 > 0.0:  # only by rounding: the cone limit keeps both within max_tilt
        limited = 1.0
    return phi_c, theta_c, guard, limited


@kernel
def pid_eval(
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
    """Cascaded PID law (module docstring); integrator derivatives on every call.

    ``C`` controller vector, ``x`` paper-form state (12,), ``xc`` the five
    integrators (:data:`PID_STATE_NAMES`), ``r`` reference sample (NREF,).
    Writes the integrators' derivatives into ``xcdot`` always; at a sample
    (``at_sample``) also ``[U1..U4]`` into ``u_out`` and the diagnostics
    (commanded = desired roll/pitch with zero derivatives, guards) into
    ``diag``. Returns ``(CODE_OK, -1, 0.0)``.
    """
    m = C[nominal.m]
    ix = C[nominal.Ix]
    iy = C[nominal.Iy]
    iz = C[nominal.Iz]
    g = C[nominal.g]
    max_tilt = C[controller.max_tilt]
    phi = x[state.phi]
    dphi = x[state.phi_dot]
    th = x[state.theta]
    dth = x[state.theta_dot]
    psi = x[state.psi]
    dpsi = x[state.psi_dot]

    # position and altitude loops: errors desired - actual, D on the measured rate
    ex = r[reference.x] - x[state.x]
    ey = r[reference.y] - x[state.y]
    ez = r[reference.z] - x[state.z]
    i_x = xc[XC_IX]
    i_y = xc[XC_IY]
    i_z = xc[XC_IZ]
    kp_xy = C[G_KP_XY]
    ki_xy = C[G_KI_XY]
    kd_xy = C[G_KD_XY]
    ax = (
        r[reference.x_ddot]
        + kp_xy * ex
        + ki_xy * i_x
        + kd_xy * (r[reference.x_dot] - x[state.x_dot])
    )
    ay = (
        r[reference.y_ddot]
        + kp_xy * ey
        + ki_xy * i_y
        + kd_xy * (r[reference.y_dot] - x[state.y_dot])
    )
    az = (
        r[reference.z_ddot]
        + C[G_KP_Z] * ez
        + C[G_KI_Z] * i_z
        + C[G_KD_Z] * (r[reference.z_dot] - x[state.z_dot])
    )

    # thrust direction along f = (a_x, a_y, g - a_z), tilt at most max_tilt
    phi_c, theta_c, guard, limited = _thrust_direction(
        ax, ay, g - az, C[controller.u1_min] / m, max_tilt, psi
    )

    ephi = phi_c - phi
    eth = theta_c - th
    i_phi = xc[XC_IPHI]
    i_th = xc[XC_ITHETA]
    xy_max = C[G_I_XY_MAX]
    att_max = C[G_I_ATT_MAX]
    xcdot[XC_IX] = _integrate(ex, i_x, xy_max)
    xcdot[XC_IY] = _integrate(ey, i_y, xy_max)
    xcdot[XC_IZ] = _integrate(ez, i_z, C[G_I_Z_MAX])
    xcdot[XC_IPHI] = _integrate(ephi, i_phi, att_max)
    xcdot[XC_ITHETA] = _integrate(eth, i_th, att_max)
    if not at_sample:
        return controller.OK, -1, 0.0

    u1 = m * (g - az) / (math.cos(phi) * math.cos(th))
    if u1 < 0.0:
        u1 = 0.0
    kp_att = C[G_KP_ATT]
    ki_att = C[G_KI_ATT]
    kd_att = C[G_KD_ATT]
    u_out[command.U1] = u1
    u_out[command.U2] = ix * (kp_att * ephi + ki_att * i_phi - kd_att * dphi)
    u_out[command.U3] = iy * (kp_att * eth + ki_att * i_th - kd_att * dth)
    u_out[command.U4] = iz * (
        C[G_KP_YAW] * (r[reference.psi] - psi)
        + C[G_KD_YAW] * (r[reference.psi_dot] - dpsi)
        + r[reference.psi_ddot]
    )

    diag[diagnostics.phi_c] = phi_c
    diag[diagnostics.theta_c] = theta_c
    diag[diagnostics.phi_d] = phi_c
    diag[diagnostics.phi_d_dot] = 0.0
    diag[diagnostics.phi_d_ddot] = 0.0
    diag[diagnostics.theta_d] = theta_c
    diag[diagnostics.theta_d_dot] = 0.0
    diag[diagnostics.theta_d_ddot] = 0.0
    diag[diagnostics.thrust_guard] = guard
    diag[diagnostics.tilt_limited] = limited
    return controller.OK, -1, 0.0


# inlined: called with constant indices, which numba would compile a copy for, one per constant
@inline_kernel
def _clamp_state(xc: np.ndarray, j: int, limit: float) -> int:
    v = xc[j]
    if v > limit:
        xc[j] = limit
        return 1
    if v < -limit:
        xc[j] = -limit
        return 1
    return 0


@kernel
def pid_constrain(C: np.ndarray, xc: np.ndarray) -> int:
    """Anti-windup clamp after each integration step; returns how many integrators moved."""
    xy_max = C[G_I_XY_MAX]
    att_max = C[G_I_ATT_MAX]
    n = _clamp_state(xc, XC_IX, xy_max)
    n += _clamp_state(xc, XC_IY, xy_max)
    n += _clamp_state(xc, XC_IZ, C[G_I_Z_MAX])
    n += _clamp_state(xc, XC_IPHI, att_max)
    n += _clamp_state(xc, XC_ITHETA, att_max)
    return n


@register
@dataclass(frozen=True, kw_only=True)
class PID(Controller):
    """Cascaded PID in the structure of MathWorks' Parrot Minidrone flight controller.

    Position PID (x, y, world frame) -> roll/pitch commands at the measured
    yaw with a tilt limit (``outer.max_tilt``); altitude PID with gravity and
    reference feed-forward; roll/pitch PID and yaw PD producing torques;
    clamped integrators (module docstring, docs/baselines/pid.md).

    Parameters
    ----------
    gains : PIDGains
        Default: the ``"mambo"`` preset.
    outer : OuterLoopSettings
        Only ``max_tilt`` and ``thrust_floor`` are used (no command filter:
        derivative action is on the measured rates).
    nominal
        See :class:`~quadblf.control.base.Controller`.
    """

    name = "pid"
    kind = 3
    law = staticmethod(pid_eval)
    constrain = staticmethod(pid_constrain)
    states_need_plant = True
    uses_command_filter = False
    extra_states = PID_STATE_NAMES
    reference = "MathWorks Parrot Minidrone flight controller structure (docs/baselines/pid.md)"
    colour = "tab:red"
    presets = {
        "mambo": MAMBO_PID_GAINS,
        "tuned": tuned_preset("pid", PIDGains),  # docs/tuning.md
    }
    default_preset = "mambo"
    # the recommended preset (default_preset); PID(gains="paper") for another
    gains: PIDGains = field(default_factory=lambda: PID.default_gains())

    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        C[controller.EXTRA : controller.EXTRA + N_GAINS] = self.gains.as_array()

    def diagnostic_names(self) -> tuple[str, ...]:
        return (
            "phi_c",
            "theta_c",
            "phi_d",
            "phi_d_dot",
            "phi_d_ddot",
            "theta_d",
            "theta_d_dot",
            "theta_d_ddot",
            "thrust_guard",
            "tilt_limited",
        )
