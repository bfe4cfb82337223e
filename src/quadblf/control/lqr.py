"""LQR about hover on the linearisation of eq. (4), with reference feed-forward.

Linearisation (:func:`hover_linearization`): the 12-state paper model
(:func:`quadblf.model.dynamics.paper_rhs`) about hover at ``psi = 0``, all angles
and rates zero, with input deviations ``du = U - [m g, 0, 0, 0]``. At hover
the gyroscopic and coupling terms vanish (they are products of rates) and::

    phi'' = U2/Ix,  theta'' = U3/Iy,  psi'' = U4/Iz,
    z''   = -du1/m,  x'' = g theta,  y'' = -g phi

(z down; ``x'' = g theta`` and ``y'' = -g phi`` from the ``U_x``, ``U_y`` of
eq. (4) with ``U1 = m g``). The gain ``K`` (4 x 12) is
``control.lqr(A, B, Q, R)`` (python-control) with

    Q = diag(q_att, q_rate, q_att, q_rate, q_yaw, q_ryaw, q_z, q_vz, q_xy, q_vxy, q_xy, q_vxy)
    R = diag(r_thrust / m^2, r_torque / Ix^2, r_torque / Iy^2, r_torque / Iz^2)

in the paper's state order: ``r_thrust`` weighs the vertical acceleration
``du1/m`` and ``r_torque`` the angular accelerations ``U_i/I_i``, so the
weights (and the closed-loop poles) do not depend on the vehicle's scale.
``K`` is computed on the host from the controller's nominal model and packed
into ``C[C_EXTRA:C_EXTRA+48]`` (row-major).

Law, with every error actual - reference (:func:`lqr_eval`)::

    delta = x - x_ref,     u = u_hover + u_ff - K delta
    U1 = max(0, (m (g - z_d'') + du1) / (c(phi) c(theta))),  du1 = -(K delta)_0

**Yaw frame.** The design about ``psi = 0`` holds at any yaw once the
horizontal position and velocity errors, and the reference's horizontal
acceleration, jerk and snap, are rotated into the frame of the measured yaw:
``e_b = Rz(psi)^T e_world``. (The terms of ``psi'`` in the derivatives of the
rotated quantities are neglected; they vanish for a constant yaw.)

**Feed-forward** (what makes a moving reference trackable: the linear
model's flat outputs are x, y, z, psi):

* reference roll/pitch and their two derivatives from the linear model,
  ``theta_r = a_xb/g``, ``theta_r' = j_xb/g``, ``theta_r'' = s_xb/g`` and
  ``phi_r = -a_yb/g`` (likewise), with ``a, j, s`` the reference's
  acceleration, jerk and snap in the yaw frame;
* torques ``U2_ff = Ix phi_r''``, ``U3_ff = Iy theta_r''``, ``U4_ff = Iz psi_d''``;
* thrust: gravity and the reference's vertical acceleration,
  ``m (g - z_d'')``, and, for both it and the feedback ``du1``, division by
  ``c(phi) c(theta)`` so that the commanded vertical acceleration is realised
  at any tilt (``z'' = z_d'' - du1/m`` exactly).

With these, ``x_ref`` is a trajectory of the linearised model under
``u_hover + u_ff``, and the tracking error obeys ``delta' = (A - B K) delta``
to first order.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from .. import _layout as L
from .._compile.jit import inline_kernel, kernel
from ..layout import command, controller, diagnostics, nominal, reference, state
from ..model.parameters import VehicleParams
from .base import Controller, Gains
from .registry import register
from .tuned_presets import tuned_preset

__all__ = ["LQR", "LQRGains", "MAMBO_LQR_GAINS", "hover_linearization", "lqr_gain", "lqr_eval"]


E_K = controller.EXTRA  # K, 4 x 12, row-major
N_K = 48


@dataclass(frozen=True)
class LQRGains(Gains):
    """State and input weights of the hover LQR (the diagonals of Q and R).

    Defaults: the ``"mambo"`` preset for the Parrot Mambo with its rotor
    limits (docs/baselines/lqr.md).

    Parameters
    ----------
    q_xy, q_vxy : 1/m^2, 1/(m/s)^2
        Horizontal position and velocity error (x and y alike).
    q_z, q_vz : 1/m^2, 1/(m/s)^2
        Vertical position and velocity error.
    q_att, q_rate : 1/rad^2, 1/(rad/s)^2
        Roll and pitch error and their rate error.
    q_yaw, q_ryaw : 1/rad^2, 1/(rad/s)^2
        Yaw error and yaw-rate error.
    r_thrust : 1/(m/s^2)^2
        Weight of the vertical acceleration ``du1/m``.
    r_torque : 1/(rad/s^2)^2
        Weight of the angular accelerations ``U2/Ix, U3/Iy, U4/Iz``.
    """

    q_xy: float = 1.35
    q_vxy: float = 0.1
    q_z: float = 0.390625
    q_vz: float = 0.125
    q_att: float = 1.6
    q_rate: float = 1e-3
    q_yaw: float = 6.25e-3
    q_ryaw: float = 5e-4
    r_thrust: float = 0.01
    r_torque: float = 1e-5

    def q_diagonal(self) -> np.ndarray:
        """Diagonal of ``Q`` in the paper's state order."""
        a, r, xy, vxy = self.q_att, self.q_rate, self.q_xy, self.q_vxy
        return np.array(
            [a, r, a, r, self.q_yaw, self.q_ryaw, self.q_z, self.q_vz, xy, vxy, xy, vxy]
        )


MAMBO_LQR_GAINS = LQRGains()
"""The ``"mambo"`` preset (docs/baselines/lqr.md)."""


def hover_linearization(vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (12, 12) and ``B`` (12, 4) of eq. (4) about hover at ``psi = 0``.

    Input deviations ``du = U - [m g, 0, 0, 0]``; paper state order; z down.
    """
    v = vehicle
    A = np.zeros((L.NX, L.NX))
    for i in range(0, L.NX, 2):
        A[i, i + 1] = 1.0  # each position's derivative is its rate
    A[9, 2] = v.g  # x'' = g theta
    A[11, 0] = -v.g  # y'' = -g phi
    B = np.zeros((L.NX, 4))
    B[7, 0] = -1.0 / v.m  # z'' = -du1/m (z down)
    B[1, 1] = 1.0 / v.Ix
    B[3, 2] = 1.0 / v.Iy
    B[5, 3] = 1.0 / v.Iz
    return A, B


def lqr_gain(gains: LQRGains, vehicle: VehicleParams) -> np.ndarray:
    """The LQR gain ``K`` (4, 12) of ``gains`` on ``vehicle``'s hover linearisation."""
    return _lqr_gain_cached(
        tuple(gains.as_array()), vehicle.m, vehicle.Ix, vehicle.Iy, vehicle.Iz, vehicle.g
    ).copy()


@functools.lru_cache(maxsize=64)
def _lqr_gain_cached(
    weights: tuple[float, ...], m: float, Ix: float, Iy: float, Iz: float, g: float
) -> np.ndarray:
    import control

    gains = LQRGains(*weights)
    vehicle = VehicleParams(m=m, Ix=Ix, Iy=Iy, Iz=Iz, g=g)
    A, B = hover_linearization(vehicle)
    Q = np.diag(gains.q_diagonal())
    R = np.diag(
        [
            gains.r_thrust / m**2,
            gains.r_torque / Ix**2,
            gains.r_torque / Iy**2,
            gains.r_torque / Iz**2,
        ]
    )
    K, _S, _E = control.lqr(A, B, Q, R)
    return np.asarray(K, dtype=float)


# inlined: called with constant rows, which numba would compile a copy for, one per constant
@inline_kernel
def _k_row(C: np.ndarray, k: int, d: tuple) -> float:
    """``(K delta)_k`` for the 12-tuple ``d``."""
    o = E_K + 12 * k
    s = 0.0
    for j in range(12):
        s += C[o + j] * d[j]
    return s


@kernel
def lqr_eval(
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
    """LQR law with feed-forward (module docstring); no controller states.

    ``C`` controller vector (K in ``C[C_EXTRA:C_EXTRA+48]``), ``x`` paper-form
    state (12,), ``r`` reference sample (NREF,). At a sample writes
    ``[U1..U4]`` into ``u_out`` and the reference roll/pitch with their
    derivatives into ``diag``. Returns ``(CODE_OK, -1, 0.0)``.
    """
    if not at_sample:
        return controller.OK, -1, 0.0
    m = C[nominal.m]
    ix = C[nominal.Ix]
    iy = C[nominal.Iy]
    iz = C[nominal.Iz]
    g = C[nominal.g]
    phi = x[state.phi]
    th = x[state.theta]
    psi = x[state.psi]
    c = math.cos(psi)
    s = math.sin(psi)

    # horizontal errors (actual - reference) and reference derivatives in the yaw frame
    ex = x[state.x] - r[reference.x]
    ey = x[state.y] - r[reference.y]
    evx = x[state.x_dot] - r[reference.x_dot]
    evy = x[state.y_dot] - r[reference.y_dot]
    exb = c * ex + s * ey
    eyb = -s * ex + c * ey
    evxb = c * evx + s * evy
    evyb = -s * evx + c * evy
    axb = c * r[reference.x_ddot] + s * r[reference.y_ddot]
    ayb = -s * r[reference.x_ddot] + c * r[reference.y_ddot]
    jxb = c * r[reference.x_dddot] + s * r[reference.y_dddot]
    jyb = -s * r[reference.x_dddot] + c * r[reference.y_dddot]
    sxb = c * r[reference.x_ddddot] + s * r[reference.y_ddddot]
    syb = -s * r[reference.x_ddddot] + c * r[reference.y_ddddot]

    # reference attitude of the linear model: x_b'' = g theta, y_b'' = -g phi
    th_r = axb / g
    dth_r = jxb / g
    ddth_r = sxb / g
    phi_r = -ayb / g
    dphi_r = -jyb / g
    ddphi_r = -syb / g

    d = (
        phi - phi_r,
        x[state.phi_dot] - dphi_r,
        th - th_r,
        x[state.theta_dot] - dth_r,
        psi - r[reference.psi],
        x[state.psi_dot] - r[reference.psi_dot],
        x[state.z] - r[reference.z],
        x[state.z_dot] - r[reference.z_dot],
        exb,
        evxb,
        eyb,
        evyb,
    )
    du1 = -_k_row(C, 0, d)
    u1 = (m * (g - r[reference.z_ddot]) + du1) / (math.cos(phi) * math.cos(th))
    if u1 < 0.0:
        u1 = 0.0
    u_out[command.U1] = u1
    u_out[command.U2] = ix * ddphi_r - _k_row(C, 1, d)
    u_out[command.U3] = iy * ddth_r - _k_row(C, 2, d)
    u_out[command.U4] = iz * r[reference.psi_ddot] - _k_row(C, 3, d)

    diag[diagnostics.phi_c] = phi_r
    diag[diagnostics.theta_c] = th_r
    diag[diagnostics.phi_d] = phi_r
    diag[diagnostics.phi_d_dot] = dphi_r
    diag[diagnostics.phi_d_ddot] = ddphi_r
    diag[diagnostics.theta_d] = th_r
    diag[diagnostics.theta_d_dot] = dth_r
    diag[diagnostics.theta_d_ddot] = ddth_r
    return controller.OK, -1, 0.0


@register
@dataclass(frozen=True, kw_only=True)
class LQR(Controller):
    """LQR about hover (python-control) on the linearisation of eq. (4), with the
    reference's feed-forward and the horizontal errors in the yaw frame (module docstring,
    docs/baselines/lqr.md).

    Parameters
    ----------
    gains : LQRGains
        Q and R weights; default: the ``"mambo"`` preset. ``K`` is designed on
        the controller's model (``nominal``, or the simulated vehicle).
    outer
        Not used (the LQR has no outer loop, tilt limit or command filter).
    nominal
        See :class:`~quadblf.control.base.Controller`.
    """

    name = "lqr"
    kind = 5
    law = staticmethod(lqr_eval)
    uses_command_filter = False
    reference = "LQR about hover on eq. (4) via python-control (docs/baselines/lqr.md)"
    colour = "tab:brown"
    presets = {
        "mambo": MAMBO_LQR_GAINS,
        "tuned": tuned_preset("lqr", LQRGains),  # docs/tuning.md
    }
    default_preset = "mambo"
    # the recommended preset (default_preset); LQR(gains="paper") for another
    gains: LQRGains = field(default_factory=lambda: LQR.default_gains())

    def gain_matrix(self, vehicle: VehicleParams) -> np.ndarray:
        """``K`` (4, 12) for a run on ``vehicle`` (designed on :meth:`model`)."""
        return lqr_gain(self.gains, self.model(vehicle))

    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        C[E_K : E_K + N_K] = self.gain_matrix(vehicle).ravel()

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
        )
