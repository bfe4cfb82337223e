"""Geometric tracking control on SE(3) (Lee, Leok & McClamroch, CDC 2010).

T. Lee, M. Leok, N. H. McClamroch, *Geometric tracking control of a quadrotor
UAV on SE(3)*, IEEE CDC 2010, pp. 5420-5425, as RotorPy
(``rotorpy/controllers/quadrotor_control.py``, ``SE3Control``) and the
Crazyflie firmware (``controller_mellinger.c``) implement it, with the
differential-flatness feed-forward of Mellinger & Kumar, *Minimum snap
trajectory generation and control for quadrotors*, ICRA 2011.

Frame
-----
quadblf's state has **z down** while x and y are those of a z-up frame
(``x'' = U1 (c phi s theta c psi + s phi s psi)/m``, ``y'' = U1 (c phi s theta
s psi - s phi c psi)/m``, ``z'' = g - U1 c phi c theta / m``, see
:mod:`quadblf.model.dynamics`). With ``R = Rz(psi) Ry(theta) Rx(phi)`` (ZYX Euler
angles, body to world) the third column is ``R e3 = (c phi s theta c psi +
s phi s psi, c phi s theta s psi - s phi c psi, c phi c theta)``, so these are
``m p'' = U1 R e3 - m g e3`` for ``p = (x, y, -z)``: the right-handed **z-up**
frame, with the thrust along **+b3 = R e3**. quadblf's ``(x, y, z)`` is that
frame *reflected* (``z -> -z``, determinant -1), not rotated, so Lee et al.'s
e3-down form cannot be applied to quadblf's coordinates as they stand (it
needs a right-handed NED frame, e.g. ``(y, x, z)``). The law therefore works
in the z-up frame: positions, velocities and reference derivatives enter as
``(x, y, -z)``. The torques ``U2, U3, U4`` of eq. (3) act about body x, y, z
of this frame (``rigid_body_rhs``: ``Ix p' = (Iy - Iz) q r + U2``, ...), so
``(U2, U3, U4) = M``. The controller sees Euler-angle rates on either plant;
the body rates ``Omega`` it uses depend on the rotational model it is designed
on (``SE3.rotation_model``, packed at ``E_ROTATION``):

* ``"rigid_body"`` (default, the physical vehicle and
  ``PlantSettings(model="rigid_body")``): ``Omega = (p, q, r) = W(phi,
  theta)^-1 (phi', theta', psi')`` (:func:`~quadblf.model.dynamics.euler_to_body_rates`),
  for which ``R' = R Omega^`` holds exactly;
* ``"paper"`` (eq. 2, ``PlantSettings(model="paper")``): ``Omega = (phi',
  theta', psi')``, the paper's near-hover identification of body and Euler
  rates, under which its Euler's equations hold exactly.

Either law runs on either plant (the mismatch is second order near hover);
matching the plant keeps more margin in large transients under rotor limits.

Law (vectors in the z-up world frame, ``K* = diag(k*_xy, k*_xy, k*_z)``)
------------------------------------------------------------------------
::

    e_x = p - p_d,  e_v = p' - p_d'
    A   = -Kx e_x - Kv e_v + p_d'' + g e3           desired force / m
    f   = m A . R e3,  U1 = max(f, 0)                thrust f (Lee et al.)
    b3_d = A / |A|
    b1_d = (c2 x b3_d)/|c2 x b3_d|,  c2 = (-s psi_d, c psi_d, 0),  b2_d = b3_d x b1_d
    R_d = [b1_d, b2_d, b3_d]
    e_R = 1/2 vee(R_d^T R - R^T R_d),  e_W = Omega - R^T R_d Omega_d     (Lee et al.)
    M = J (-KR e_R - KW e_W) + Omega x J Omega
        - J (Omega^ R^T R_d Omega_d - R^T R_d Omega_d') + Omega x (0, 0, J_r w_r)  (Lee et al.)

Choices and deviations, each for a reason:

* **Heading.** Lee et al. leave the heading direction ``b1d`` free (any
  vector not parallel to ``b3_d``, projected onto the plane normal to it).
  We take the one whose projection is exactly ZYX-consistent:
  ``b1_d ∝ c2 x b3_d`` with ``c2 = Rz(psi_d) e2``. Then the ZYX angles of
  ``R_d`` are exactly ``(phi_d, theta_d, psi_d)``, the same roll/pitch the
  paper's eq. (45) gives for the same force, and the yaw metric measures
  what the law tracks. (RotorPy's ``c1 = (c psi, s psi, 0)`` choice gives
  ``R_d`` a ZYX yaw that differs from ``psi_d`` at second order in the tilt.)
* **Gains** are mass- and inertia-normalised: ``kx, kv`` in s^-2, s^-1 (RotorPy's
  convention), ``kR, kW`` in rad/s^2 per rad and per rad/s (Lee's ``kR`` is
  ``J KR``). Diagonal rather than scalar: Lee's proof is for scalars; the
  linearisation about hover decouples the axes, each pair critically damped.
* **Feed-forward.** ``Omega_d``, ``Omega_d'`` are the exact first and second
  derivatives of ``R_d`` when ``A' = p_d'''`` and ``A'' = p_d''''`` (the
  reference's jerk and snap; the derivatives of the feedback terms are
  neglected), as Mellinger & Kumar do: ``b3_d' = (A' - (b3_d . A') b3_d)/|A|``
  is their ``h_Omega`` and ``Omega_d = (b3_d . b2_d', b1_d . b3_d', b2_d .
  b1_d')`` from ``R_d' = R_d Omega_d^``. On the reference they are exact.
  Lee et al. assume the exact derivative of ``R_d`` including the feedback
  terms, which needs the measured acceleration (``A' = -Kx e_v - Kv e_v' +
  p_d'''``); we do not differentiate measurements.
* **Rotor gyroscopic torque** ``Omega x (0, 0, J_r w_r)`` is compensated (the
  plant has it, and quadblf's other laws cancel it); Lee's plant has none.
* **Guards** (absent in Lee et al., needed for ``R_d`` to exist): the
  vertical part of ``A`` used for the *direction* ``b3_d`` is at least
  ``thrust_floor / m`` (``OuterLoopSettings.thrust_floor``; diagnostic
  ``thrust_guard``) and the tilt of ``b3_d`` at most
  ``OuterLoopSettings.max_tilt`` (horizontal part scaled down; diagnostic
  ``tilt_limited``). While either acts, the jerk/snap feed-forward is off.
  ``f`` itself uses the unmodified ``A``; ``U1 = max(f, 0)`` is the only
  change to it.

``SE3(variant="rotorpy")`` drops the choices above that RotorPy's
``SE3Control`` does not make (heading ``c1``, ``Omega_d = (0, 0, psi_d')``
subtracted from ``Omega`` directly, no ``Omega_d'`` nor rotor term), so that
with the ``rotorpy`` preset it computes RotorPy 3.0.0's command
(:class:`SE3`; ``docs/baselines/se3.md``).

Diagnostics: ``phi_d, theta_d`` are the ZYX angles of ``R_d``, their rates
and second derivatives follow from ``Omega_d, Omega_d'`` by the ZYX
kinematics, ``phi_c, theta_c`` equal ``phi_d, theta_d`` (no command filter),
``V_att = |e_R|`` and ``V_pos = |e_x|^2/2 + |e_v|^2/2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .. import _layout as L
from .._compile.jit import inline_kernel, kernel
from ..errors import ConfigError, check_choice
from ..layout import command, controller, diagnostics, nominal, reference, state
from ..model.dynamics import body_to_euler_rates, euler_to_body_rates
from ..model.parameters import VehicleParams
from .base import Controller, Gains
from .registry import register
from .tuned_presets import tuned_preset

__all__ = [
    "SE3",
    "SE3Gains",
    "SE3_MAMBO_GAINS",
    "se3_eval",
    "se3_law",
    "se3_desired_attitude",
    "rotation_columns",
    "E_GAINS",
    "N_GAINS",
    "E_ROTATION",
    "ROT_RIGID_BODY",
    "ROT_PAPER",
    "E_VARIANT",
    "VARIANT_FLATNESS",
    "VARIANT_ROTORPY",
    "SE3_ROTORPY_GAINS",
]

E_GAINS = controller.EXTRA  # kx_xy, kx_z, kv_xy, kv_z, kR_xy, kR_z, kW_xy, kW_z
N_GAINS = 8
E_ROTATION = controller.EXTRA + N_GAINS  # ROT_RIGID_BODY or ROT_PAPER: what Omega is
ROT_RIGID_BODY = 0  # Omega = W(phi, theta)^-1 (phi', theta', psi'), the rigid body's body rates
ROT_PAPER = 1  # Omega = (phi', theta', psi'): eq. (2) identifies body and Euler rates
E_VARIANT = E_ROTATION + 1  # VARIANT_FLATNESS or VARIANT_ROTORPY: which form of the law
VARIANT_FLATNESS = 0  # Omega_d, Omega_d' from jerk and snap, heading c2, rotor term (default)
VARIANT_ROTORPY = 1  # RotorPy 3.0.0's SE3Control: Omega_d = (0, 0, psi_d'), heading c1
VARIANTS = ("flatness", "rotorpy")  # SE3.variant, in the order of the codes above


# ---------------------------------------------------------------------------
# 3-vectors as tuples (no allocation in the kernels)
# ---------------------------------------------------------------------------


@kernel
def _dot(a: tuple, b: tuple) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def _cross(a: tuple, b: tuple) -> tuple:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def _axpy(s: float, a: tuple, b: tuple) -> tuple:
    """``s a + b``."""
    return (s * a[0] + b[0], s * a[1] + b[1], s * a[2] + b[2])


@kernel
def _combo(c: tuple, e1: tuple, e2: tuple, e3: tuple) -> tuple:
    """``c[0] e1 + c[1] e2 + c[2] e3``: a vector from its components on the axes ``e1, e2, e3``."""
    return (
        c[0] * e1[0] + c[1] * e2[0] + c[2] * e3[0],
        c[0] * e1[1] + c[1] * e2[1] + c[2] * e3[1],
        c[0] * e1[2] + c[1] * e2[2] + c[2] * e3[2],
    )


@kernel
def _unit(w: tuple, dw: tuple, ddw: tuple) -> tuple:
    """``v = w/|w|`` and its first two time derivatives from those of ``w``.

    ``n = |w|``, ``n' = v . w'``, ``v' = (w' - n' v)/n``,
    ``n'' = (|w'|^2 + w . w'' - n'^2)/n``, ``v'' = (w'' - n'' v - 2 n' v')/n``.
    """
    n = math.sqrt(_dot(w, w))
    v = (w[0] / n, w[1] / n, w[2] / n)
    dn = _dot(v, dw)
    dv = _axpy(-dn / n, v, (dw[0] / n, dw[1] / n, dw[2] / n))
    ddn = (_dot(dw, dw) + _dot(w, ddw) - dn * dn) / n
    t = _axpy(-2.0 * dn, dv, _axpy(-ddn, v, ddw))
    ddv = (t[0] / n, t[1] / n, t[2] / n)
    return v, dv, ddv


@kernel
def se3_desired_attitude(
    a: tuple, da: tuple, dda: tuple, psi: float, dpsi: float, ddpsi: float
) -> tuple:
    """Desired attitude ``R_d = [b1_d, b2_d, b3_d]`` and its body rate and acceleration.

    Parameters
    ----------
    a, da, dda : 3-tuples
        Desired force per unit mass ``A`` (m/s^2, z-up world frame) and its first
        two time derivatives.
    psi, dpsi, ddpsi : float
        Reference yaw (rad) and its derivatives.

    Returns
    -------
    b1, b2, b3 : 3-tuples
        Columns of ``R_d`` (``b3 = A/|A|``, ``b1 ∝ c2 x b3``, ``c2 = (-s psi, c psi, 0)``).
    omega, domega : 3-tuples
        ``Omega_d = vee(R_d^T R_d')`` (rad/s) and its derivative (rad/s^2), body frame.
    """
    b3, db3, ddb3 = _unit(a, da, dda)
    s = math.sin(psi)
    c = math.cos(psi)
    c2 = (-s, c, 0.0)
    dc2 = (-dpsi * c, -dpsi * s, 0.0)  # c2' = -psi' c1
    ddc2 = (-ddpsi * c + dpsi * dpsi * s, -ddpsi * s - dpsi * dpsi * c, 0.0)
    u = _cross(c2, b3)
    du = _axpy(1.0, _cross(dc2, b3), _cross(c2, db3))
    ddu = _axpy(1.0, _cross(ddc2, b3), _axpy(2.0, _cross(dc2, db3), _cross(c2, ddb3)))
    b1, db1, ddb1 = _unit(u, du, ddu)
    b2 = _cross(b3, b1)
    db2 = _axpy(1.0, _cross(db3, b1), _cross(b3, db1))
    ddb2 = _axpy(1.0, _cross(ddb3, b1), _axpy(2.0, _cross(db3, db1), _cross(b3, ddb1)))
    # R_d' = R_d Omega^ : Omega_x = b3.b2', Omega_y = b1.b3', Omega_z = b2.b1'
    omega = (_dot(b3, db2), _dot(b1, db3), _dot(b2, db1))
    domega = (
        _dot(db3, db2) + _dot(b3, ddb2),
        _dot(db1, db3) + _dot(b1, ddb3),
        _dot(db2, db1) + _dot(b2, ddb1),
    )
    return b1, b2, b3, omega, domega


@kernel
def rotation_columns(phi: float, theta: float, psi: float) -> tuple:
    """Columns ``b1, b2, b3`` of ``R = Rz(psi) Ry(theta) Rx(phi)`` (body to z-up world)."""
    sp = math.sin(phi)
    cp = math.cos(phi)
    st = math.sin(theta)
    ct = math.cos(theta)
    ss = math.sin(psi)
    cs = math.cos(psi)
    return (
        (ct * cs, ct * ss, -st),
        (st * sp * cs - ss * cp, st * sp * ss + cs * cp, ct * sp),
        (st * cp * cs + ss * sp, st * cp * ss - cs * sp, ct * cp),
    )


@kernel
def _euler_of(b1: tuple, b2: tuple, b3: tuple) -> tuple:
    """ZYX angles ``(phi, theta)`` of ``R = [b1, b2, b3]`` (``R31 = -s theta``)."""
    st = -b1[2]
    if st > 1.0:
        st = 1.0
    elif st < -1.0:
        st = -1.0
    return math.atan2(b2[2], b3[2]), math.asin(st)


@kernel
def _euler_accelerations(
    phi: float, th: float, dphi: float, dth: float, dpsi: float, domega: tuple
) -> tuple:
    """Euler-angle accelerations from the body angular acceleration (ZYX).

    Differentiating ``Omega = W^-1(phi, theta) eta'`` gives ``Omega' = W^-1 eta'' + c``
    with the ``c`` below, so ``eta'' = W (Omega' - c)``.
    """
    sp = math.sin(phi)
    cp = math.cos(phi)
    st = math.sin(th)
    ct = math.cos(th)
    c1 = -ct * dth * dpsi
    c2 = -sp * dphi * dth + cp * ct * dphi * dpsi - sp * st * dth * dpsi
    c3 = -cp * dphi * dth - sp * ct * dphi * dpsi - cp * st * dth * dpsi
    return body_to_euler_rates(phi, th, domega[0] - c1, domega[1] - c2, domega[2] - c3)


@inline_kernel
def _direction_guards(a: tuple, amin: float, C: np.ndarray) -> tuple:
    """``(a_z, scale, guard, limited)``: the desired force's vertical part floored at
    ``amin`` and the scale of its horizontal part that keeps the tilt within
    ``C[controller.max_tilt]`` (module docstring), with the 0/1 flags of either guard."""
    guard = 0.0
    limited = 0.0
    az = a[2]
    if az < amin:
        az = amin
        guard = 1.0
    ah = math.sqrt(a[0] * a[0] + a[1] * a[1])
    ahmax = az * math.tan(C[controller.max_tilt])
    scale = 1.0
    if ah > ahmax:
        scale = ahmax / ah
        limited = 1.0
    return az, scale, guard, limited


@inline_kernel
def _rotorpy_desired_attitude(fa: tuple, psi_d: float, psi_d_dot: float) -> tuple:
    """RotorPy's SE3Control: b2_d = b3_d x c1 / |.|, c1 = (c psi_d, s psi_d, 0), b1_d =
    b2_d x b3_d; its "oversimplified" desired rate (0, 0, psi_d'), no Omega_d'.
    Returns ``(b1_d, b2_d, b3_d, Omega_d, Omega_d')`` as :func:`se3_desired_attitude`."""
    na = math.sqrt(_dot(fa, fa))
    b3d = (fa[0] / na, fa[1] / na, fa[2] / na)
    t2 = _cross(b3d, (math.cos(psi_d), math.sin(psi_d), 0.0))
    n2 = math.sqrt(_dot(t2, t2))
    b2d = (t2[0] / n2, t2[1] / n2, t2[2] / n2)
    b1d = _cross(b2d, b3d)
    return b1d, b2d, b3d, (0.0, 0.0, psi_d_dot), (0.0, 0.0, 0.0)


@kernel
def se3_law(C: np.ndarray, x: np.ndarray, r: np.ndarray, wr: float) -> tuple:
    """The SE(3) law at one state (module docstring), everything a caller may need.

    Parameters
    ----------
    C : (NC,) controller vector (nominal model at ``C_NOM``, gains at ``E_GAINS``).
    x : (12,) paper-form state (z down, Euler-angle rates).
    r : (NREF,) reference sample.
    wr : float
        Rotor-speed imbalance (rad/s) for the gyroscopic compensation.

    Returns
    -------
    tuple
        ``(u, e_x, e_v, e_R, e_W, b1_d, b2_d, b3_d, omega_d, domega_d, omega, guard, limited)``:
        ``u = (U1, U2, U3, U4)`` (N, N m), errors and vectors as 3-tuples in
        the z-up frame (module docstring), ``omega`` the body rates, ``guard``
        and ``limited`` 0/1 flags.
    """
    m = C[nominal.m]
    ix = C[nominal.Ix]
    iy = C[nominal.Iy]
    iz = C[nominal.Iz]
    g = C[nominal.g]
    jr = C[nominal.Jr]
    kx_xy = C[E_GAINS + 0]
    kx_z = C[E_GAINS + 1]
    kv_xy = C[E_GAINS + 2]
    kv_z = C[E_GAINS + 3]
    kr_xy = C[E_GAINS + 4]
    kr_z = C[E_GAINS + 5]
    kw_xy = C[E_GAINS + 6]
    kw_z = C[E_GAINS + 7]
    X = L.REF_X
    Y = L.REF_Y
    Z = L.REF_Z

    # translational errors in the z-up frame p = (x, y, -z)
    ex = (x[state.x] - r[X], x[state.y] - r[Y], -(x[state.z] - r[Z]))
    ev = (x[state.x_dot] - r[X + 1], x[state.y_dot] - r[Y + 1], -(x[state.z_dot] - r[Z + 1]))
    # desired force per unit mass (Lee et al.'s f, mass-normalised gains)
    a = (
        -kx_xy * ex[0] - kv_xy * ev[0] + r[X + 2],
        -kx_xy * ex[1] - kv_xy * ev[1] + r[Y + 2],
        -kx_z * ex[2] - kv_z * ev[2] - r[Z + 2] + g,
    )
    da = (r[X + 3], r[Y + 3], -r[Z + 3])
    dda = (r[X + 4], r[Y + 4], -r[Z + 4])

    # guards on the direction b3_d only (module docstring)
    az, scale, guard, limited = _direction_guards(a, C[controller.u1_min] / m, C)
    if guard != 0.0 or limited != 0.0:
        da = (0.0, 0.0, 0.0)
        dda = (0.0, 0.0, 0.0)
    rotorpy = C[E_VARIANT] == VARIANT_ROTORPY
    if rotorpy:
        b1d, b2d, b3d, wd, dwd = _rotorpy_desired_attitude(
            (scale * a[0], scale * a[1], az), r[reference.psi], r[reference.psi_dot]
        )
    else:
        b1d, b2d, b3d, wd, dwd = se3_desired_attitude(
            (scale * a[0], scale * a[1], az),
            da,
            dda,
            r[reference.psi],
            r[reference.psi_dot],
            r[reference.psi_ddot],
        )

    # attitude and body rates of the rigid body (ZYX)
    phi = x[state.phi]
    th = x[state.theta]
    psi = x[state.psi]
    b1, b2, b3 = rotation_columns(phi, th, psi)
    if C[E_ROTATION] == ROT_PAPER:
        w = (x[state.phi_dot], x[state.theta_dot], x[state.psi_dot])
    else:
        w = euler_to_body_rates(phi, th, x[state.phi_dot], x[state.theta_dot], x[state.psi_dot])

    # thrust: desired force projected on the body axis b3 (Lee et al.)
    f = m * _dot(a, b3)
    u1 = f if f > 0.0 else 0.0

    # E = R_d^T R (E_ij = b_d,i . b_j); e_R = vee(E - E^T)/2 (Lee et al.)
    e12 = _dot(b1d, b2)
    e13 = _dot(b1d, b3)
    e21 = _dot(b2d, b1)
    e23 = _dot(b2d, b3)
    e31 = _dot(b3d, b1)
    e32 = _dot(b3d, b2)
    er = (0.5 * (e32 - e23), 0.5 * (e13 - e31), 0.5 * (e21 - e12))
    # R^T R_d Omega_d: body components of the world vector R_d Omega_d; likewise Omega_d'
    v = _combo(wd, b1d, b2d, b3d)
    wdb = (_dot(b1, v), _dot(b2, v), _dot(b3, v))
    v = _combo(dwd, b1d, b2d, b3d)
    dwdb = (_dot(b1, v), _dot(b2, v), _dot(b3, v))
    ew = (w[0] - wdb[0], w[1] - wdb[1], w[2] - wdb[2])  # Lee et al.

    if rotorpy:
        # RotorPy: w_err = Omega - (0, 0, psi_d'); M = J(-KR e_R - KW e_W) + W x J W
        ew = (w[0], w[1], w[2] - r[reference.psi_dot])
        jw = (ix * w[0], iy * w[1], iz * w[2])
        gyro = _cross(w, jw)
        mx = ix * (-kr_xy * er[0] - kw_xy * ew[0]) + gyro[0]
        my = iy * (-kr_xy * er[1] - kw_xy * ew[1]) + gyro[1]
        mz = iz * (-kr_z * er[2] - kw_z * ew[2]) + gyro[2]
        return (u1, mx, my, mz), ex, ev, er, ew, b1d, b2d, b3d, wd, dwd, w, guard, limited

    # moments (Lee et al.): J(-KR e_R - KW e_W) + W x JW - J(W^ R^T R_d W_d - R^T R_d W_d')
    jw = (ix * w[0], iy * w[1], iz * w[2] + jr * wr)  # J Omega plus the rotor momentum
    gyro = _cross(w, jw)
    wx = _cross(w, wdb)
    mx = ix * (-kr_xy * er[0] - kw_xy * ew[0] - wx[0] + dwdb[0]) + gyro[0]
    my = iy * (-kr_xy * er[1] - kw_xy * ew[1] - wx[1] + dwdb[1]) + gyro[1]
    mz = iz * (-kr_z * er[2] - kw_z * ew[2] - wx[2] + dwdb[2]) + gyro[2]
    return (u1, mx, my, mz), ex, ev, er, ew, b1d, b2d, b3d, wd, dwd, w, guard, limited


@kernel
def se3_eval(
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
    """SE(3) controller kernel (the interface of every law; see :func:`se3_law`).

    No controller states: ``xcdot`` is not written. At a sample writes
    ``u_out = [U1, U2, U3, U4]`` and the diagnostics (module docstring).
    """
    if not at_sample:
        return controller.OK, -1, 0.0
    u, ex, ev, er, ew, b1d, b2d, b3d, wd, dwd, w, guard, limited = se3_law(C, x, r, wr)
    u_out[command.U1] = u[0]
    u_out[command.U2] = u[1]
    u_out[command.U3] = u[2]
    u_out[command.U4] = u[3]
    phi_d, theta_d = _euler_of(b1d, b2d, b3d)
    dphi_d, dtheta_d, dpsi_d = body_to_euler_rates(phi_d, theta_d, wd[0], wd[1], wd[2])
    ddphi_d, ddtheta_d, _ = _euler_accelerations(phi_d, theta_d, dphi_d, dtheta_d, dpsi_d, dwd)
    diag[diagnostics.phi_c] = phi_d
    diag[diagnostics.theta_c] = theta_d
    diag[diagnostics.phi_d] = phi_d
    diag[diagnostics.phi_d_dot] = dphi_d
    diag[diagnostics.phi_d_ddot] = ddphi_d
    diag[diagnostics.theta_d] = theta_d
    diag[diagnostics.theta_d_dot] = dtheta_d
    diag[diagnostics.theta_d_ddot] = ddtheta_d
    diag[diagnostics.V_att] = math.sqrt(_dot(er, er))
    diag[diagnostics.V_pos] = 0.5 * (_dot(ex, ex) + _dot(ev, ev))
    diag[diagnostics.thrust_guard] = guard
    diag[diagnostics.tilt_limited] = limited
    return controller.OK, -1, 0.0


# ---------------------------------------------------------------------------
# the controller class
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SE3Gains(Gains):
    """Diagonal gains of the SE(3) law (module docstring), normalised by mass and inertia.

    Defaults: the ``mambo`` preset (:data:`SE3_MAMBO_GAINS`), for the Parrot
    Mambo with its rotor limits. Each pair is a critically damped
    ``s^2 + kv s + kx`` (``kx = wn^2``, ``kv = 2 wn``) about hover.

    Parameters
    ----------
    kx_xy, kx_z : float
        Position gains (1/s^2): desired acceleration per metre of error.
        Default 6.25 (``wn = 2.5 rad/s``).
    kv_xy, kv_z : float
        Velocity gains (1/s). Default 5.0.
    kR_xy, kR_z : float
        Attitude gains ((rad/s^2)/rad; Lee's ``kR`` is ``J kR``). Default 400
        roll/pitch (``wn = 20 rad/s``), 25 yaw (``wn = 5 rad/s``).
    kW_xy, kW_z : float
        Body-rate gains ((rad/s^2)/(rad/s)). Default 40 roll/pitch, 10 yaw.
    """

    kx_xy: float = 6.25
    kx_z: float = 6.25
    kv_xy: float = 5.0
    kv_z: float = 5.0
    kR_xy: float = 400.0
    kR_z: float = 25.0
    kW_xy: float = 40.0
    kW_z: float = 10.0


SE3_MAMBO_GAINS = SE3Gains()
"""The ``mambo`` preset: for the Mambo with rotor limits at 1 kHz or 200 Hz.

Attitude (roll, pitch) ``wn = 20 rad/s`` (``kR = 400``, ``kW = 40``): one
tenth of the 200 Hz sample rate in rad/s (``wn T = 0.1``), and a 0.3 rad
error asks ``Ix kR 0.3 = 7e-3 N m`` of the 0.037 N m that the rotor limits
leave about hover (0.148 N per rotor down to 372 rad/s, lever ``l``). Yaw
``wn = 5 rad/s`` (``kR = 25``, ``kW = 10``): the drag-torque lever
``d/b = 2.4 mm`` leaves only 1.4e-3 N m (14 rad/s^2) about hover; RotorPy's
hummingbird yaw gain (544) saturates the rotors. Position ``wn = 2.5 rad/s`` on every
axis (``kx = 6.25``, ``kv = 5``), eight times below the attitude loop: the
paper trajectory's 1 m start offset then asks ``g - 6.25 = 3.6 m/s^2`` of
vertical force, above the thrust-floor guard (1.6 m/s^2), and a 1 m climb
``m (g + 6.25) = 1.0 N`` of the 1.31 N available; a 1 m horizontal error asks
a 32 deg tilt, inside the 60 deg limit. ``docs/baselines/se3.md`` has the
measurements.
"""


SE3_ROTORPY_GAINS = SE3Gains(
    kx_xy=6.5, kx_z=15.0, kv_xy=4.0, kv_z=9.0, kR_xy=310.0, kR_z=310.0, kW_xy=57.0, kW_z=57.0
)
"""The ``rotorpy`` preset: RotorPy 3.0.0's ``SE3Control`` defaults
(``rotorpy/controllers/quadrotor_control.py``: ``kp_pos = (6.5, 6.5, 15)``,
``kd_pos = (4, 4, 9)``, ``kp_att = quad_params.get("kp_att", 310)``,
``kd_att = quad_params.get("kd_att", 57.0)``, one attitude pair for all three
axes; the same normalisation as ours). Its vehicle files may override the
attitude pair (``hummingbird_params``: 544, 46.64). With ``variant="rotorpy"``
the law is RotorPy's (:class:`SE3`). Not tuned for the Mambo: its yaw pair
saturates the Mambo's rotors (``docs/baselines/se3.md``).
"""


@register
@dataclass(frozen=True, kw_only=True)
class SE3(Controller):
    """Geometric tracking controller on SE(3) (Lee, Leok & McClamroch 2010).

    The law, its frame and its choices are in the module docstring
    (:mod:`quadblf.control.se3`). No states of its own and no command filter.

    Parameters
    ----------
    gains : SE3Gains
        Default the ``mambo`` preset.
    rotation_model : {"rigid_body", "paper"}
        Which body rates the law uses: ``"rigid_body"`` (default, the
        physical vehicle) ``Omega = W^-1 (phi', theta', psi')``; ``"paper"``
        (eq. 2) ``Omega = (phi', theta', psi')``. Either runs on either plant.
    variant : {"flatness", "rotorpy"}
        Which form of the law: ``"flatness"`` (default) is the module
        docstring's; ``"rotorpy"`` is the law exactly as RotorPy 3.0.0's
        ``SE3Control.update`` computes it, to reproduce RotorPy's numbers: heading
        ``b2_d ∝ b3_d x (c psi_d, s psi_d, 0)``, ``e_W = Omega - (0, 0, psi_d')``
        (no ``Omega_d`` from jerk, no ``Omega_d'``, no ``Omega x R^T R_d Omega_d``
        term) and no rotor gyroscopic compensation. The guards and
        ``U1 = max(f, 0)`` stay (RotorPy has none; they act only where
        ``R_d`` would not exist or the thrust would pull down). With the
        ``rotorpy`` preset these are RotorPy's default gains too.
    outer : OuterLoopSettings
        Only ``thrust_floor`` and ``max_tilt`` are used (the guards on the
        direction of ``b3_d``); the command-filter settings do not apply and
        ``attitude_source`` must be ``"position_loop"``.
    nominal
        See :class:`~quadblf.control.base.Controller`.
    """

    name = "se3"
    kind = 4
    law = staticmethod(se3_eval)
    reference = "Lee, Leok & McClamroch, CDC 2010 (as RotorPy SE3Control, Crazyflie Mellinger)"
    colour = "tab:purple"
    states_need_plant = False
    uses_command_filter = False
    extra_states = ()
    presets = {
        "mambo": SE3_MAMBO_GAINS,
        "tuned": tuned_preset("se3", SE3Gains),  # docs/tuning.md
        "rotorpy": SE3_ROTORPY_GAINS,
    }
    default_preset = "mambo"
    positive_slots = slice(E_GAINS, E_GAINS + N_GAINS)
    # the recommended preset (default_preset); SE3(gains="paper") for another
    gains: SE3Gains = field(default_factory=lambda: SE3.default_gains())
    rotation_model: Literal["rigid_body", "paper"] = "rigid_body"
    variant: Literal["flatness", "rotorpy"] = "flatness"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("controller.rotation_model", self.rotation_model, ("rigid_body", "paper"))
        check_choice("controller.variant", self.variant, VARIANTS)
        if self.outer.attitude_source != "position_loop":
            raise ConfigError(
                "outer_loop.attitude_source",
                self.outer.attitude_source,
                "'position_loop' (the se3 controller builds its attitude from the desired force)",
            )

    @classmethod
    def settings_from_dict(cls, table: dict[str, Any], *, prefix: str) -> dict[str, Any]:
        """``rotation_model`` and ``variant`` from a config table; any other key raises
        ``ConfigError``."""
        choices = {"rotation_model": ("rigid_body", "paper"), "variant": VARIANTS}
        out: dict[str, Any] = {}
        for key, value in table.items():
            if key not in choices:
                raise ConfigError(
                    f"{prefix}.{key}", value, "no such se3 setting (known: rotation_model, variant)"
                )
            out[key] = check_choice(f"{prefix}.{key}", value, choices[key])
        return out

    def diagnostic_names(self) -> tuple[str, ...]:
        return L.DIAG_NAMES[: L.D_TILTLIM + 1]

    def _pack_extra(self, C: np.ndarray, vehicle: VehicleParams) -> None:
        C[E_GAINS : E_GAINS + N_GAINS] = self.gains.as_array()
        C[E_ROTATION] = ROT_PAPER if self.rotation_model == "paper" else ROT_RIGID_BODY
        C[E_VARIANT] = VARIANT_ROTORPY if self.variant == "rotorpy" else VARIANT_FLATNESS
