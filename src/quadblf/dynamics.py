"""Quadrotor dynamics: eq. (2)/(4) of the paper, the full rigid body, and the mixer eq. (3).

Frame and state (NOTES.md, "Frame and state"): the state is in the paper's
order ``x = [phi, phi', theta, theta', psi, psi', z, z', x, x', y, y']``
and **z points down** (``z'' = g - U1 c(phi) c(theta) / m``), while x and y
carry ``+U1/m`` as in a z-up frame. The model is the usual z-up rigid body with
the reported z negated (``z = -altitude``), so it is physically consistent; we
keep the paper's frame so that every law and gain is the paper's.

Two rotational models are offered (:class:`PlantSettings` ``model``):

``"paper"`` (default)
    Eq. (2): body rates identified with Euler-angle rates (near-hover
    simplification), with the rotor gyroscopic terms ``J_r w_r``.
``"rigid_body"``
    Euler's equations in body rates ``p, q, r`` with the ZYX Euler-rate
    kinematics. State slots 1, 3, 5 then hold ``p, q, r``; controllers and
    results always see the paper-form state (Euler-angle rates).

All kernels are pure functions of float64 arrays, compiled with numba (and
still runnable with ``NUMBA_DISABLE_JIT=1``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np

from . import _layout as L
from .errors import ConfigError, check_choice, check_positive
from .parameters import MAMBO, VehicleParams

__all__ = [
    "PlantSettings",
    "pack_plant",
    "mix",
    "unmix",
    "rotor_speeds",
    "paper_dynamics",
    "state_derivative",
    "rotation_matrix",
]

jit = numba.njit(cache=True, fastmath=False, error_model="numpy")


@dataclass(frozen=True)
class PlantSettings:
    """How the simulated plant is modelled.

    Parameters
    ----------
    model : {"paper", "rigid_body"}
        ``"paper"`` is eq. (2)/(4) (body rates = Euler-angle rates);
        ``"rigid_body"`` integrates body rates with Euler's equations and the
        Euler-rate kinematics (exact physics). Default ``"paper"``.
    rotor_saturation : bool
        Clip each rotor speed to ``[omega_min, omega_max]`` of the vehicle.
        ``False`` (default) reproduces the paper (any U is realised exactly);
        ``True`` is the real Mambo.
    motor_time_constant : float
        First-order motor lag ``w' = (w_cmd - w) / tau`` in seconds; ``0``
        (default) means none. **An assumption of this project**: no motor time
        constant is published for the Mambo.
    """

    model: Literal["paper", "rigid_body"] = "paper"
    rotor_saturation: bool = False
    motor_time_constant: float = 0.0

    def __post_init__(self) -> None:
        check_choice("plant.model", self.model, ("paper", "rigid_body"))
        if not isinstance(self.rotor_saturation, bool):
            raise ConfigError("plant.rotor_saturation", self.rotor_saturation, "true or false")
        check_positive("plant.motor_time_constant", self.motor_time_constant, "s", allow_zero=True)


def pack_plant(vehicle: VehicleParams = MAMBO, settings: PlantSettings | None = None) -> np.ndarray:
    """Pack vehicle parameters and plant settings into the kernels' plant vector.

    Returns
    -------
    numpy.ndarray
        Shape ``(NP,)`` float64, layout in ``quadblf._layout``.
    """
    settings = settings or PlantSettings()
    p = np.zeros(L.NP)
    vehicle.pack_into(p)
    p[L.P_MODEL] = L.MODEL_RIGID_BODY if settings.model == "rigid_body" else L.MODEL_PAPER
    p[L.P_SAT] = 1.0 if settings.rotor_saturation else 0.0
    p[L.P_TAU] = settings.motor_time_constant
    return p


# ---------------------------------------------------------------------------
# mixer, eq. (3)
# ---------------------------------------------------------------------------


@jit
def mix_kernel(w2: np.ndarray, b: float, l: float, d: float, out: np.ndarray) -> None:
    """Eq. (3): squared rotor speeds ``w2`` (4,) -> ``[U1, U2, U3, U4]`` into ``out``."""
    out[0] = b * (w2[0] + w2[1] + w2[2] + w2[3])
    out[1] = b * l * (w2[0] - w2[1] - w2[2] + w2[3])
    out[2] = b * l * (w2[0] + w2[1] - w2[2] - w2[3])
    out[3] = d * (-w2[0] + w2[1] - w2[2] + w2[3])


@jit
def unmix_kernel(u: np.ndarray, b: float, l: float, d: float, out: np.ndarray) -> None:
    """Inverse of eq. (3): ``[U1..U4]`` -> squared rotor speeds into ``out``.

    The rows of the mixing matrix are orthogonal, so its inverse is its
    transpose scaled by the inverse squared row norms (4b^2, 4b^2l^2, 4b^2l^2, 4d^2).
    """
    f = u[0] / (4.0 * b)
    r = u[1] / (4.0 * b * l)
    p = u[2] / (4.0 * b * l)
    y = u[3] / (4.0 * d)
    out[0] = f + r + p - y
    out[1] = f - r + p + y
    out[2] = f - r - p - y
    out[3] = f + r - p + y


@jit
def signed_sqrt(v: float) -> float:
    """``sign(v) sqrt(|v|)``: the signed rotor speed of a squared speed."""
    if v >= 0.0:
        return math.sqrt(v)
    return -math.sqrt(-v)


@jit
def omega_r_of(w: np.ndarray) -> float:
    """Eq. (3): ``w_r = w4 + w2 - w1 - w3`` from signed rotor speeds."""
    return w[3] + w[1] - w[0] - w[2]


# ---------------------------------------------------------------------------
# dynamics
# ---------------------------------------------------------------------------


@jit
def paper_dynamics_kernel(
    x: np.ndarray, u: np.ndarray, wr: float, P: np.ndarray, dx: np.ndarray
) -> None:
    """Eq. (2)/(4) with the NOTES.md corrections (the y-row typo fixed).

    ``x`` (12,) paper state, ``u`` (4,) ``[U1..U4]``, ``wr`` rotor speed
    imbalance (rad/s), ``P`` plant vector, ``dx`` (12,) output.
    """
    m = P[L.P_M]
    ix = P[L.P_IX]
    iy = P[L.P_IY]
    iz = P[L.P_IZ]
    g = P[L.P_G]
    jr = P[L.P_JR]
    phi = x[0]
    dphi = x[1]
    th = x[2]
    dth = x[3]
    psi = x[4]
    dpsi = x[5]
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(th)
    sth = math.sin(th)
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    u1 = u[0]
    dx[0] = dphi
    dx[1] = ((iy - iz) * dth * dpsi - jr * dth * wr + u[1]) / ix
    dx[2] = dth
    dx[3] = ((iz - ix) * dphi * dpsi + jr * dphi * wr + u[2]) / iy
    dx[4] = dpsi
    dx[5] = ((ix - iy) * dth * dphi + u[3]) / iz
    dx[6] = x[7]
    dx[7] = g - cphi * cth * u1 / m + P[L.P_FZ] / m
    dx[8] = x[9]
    dx[9] = (cphi * sth * cpsi + sphi * spsi) * u1 / m + P[L.P_FX] / m
    dx[10] = x[11]
    # NOTES.md: eq. (2) prints (s th s psi s phi - c psi s phi); eq. (1) gives the line below
    dx[11] = (cphi * sth * spsi - sphi * cpsi) * u1 / m + P[L.P_FY] / m


@jit
def rigid_body_dynamics_kernel(
    x: np.ndarray, u: np.ndarray, wr: float, P: np.ndarray, dx: np.ndarray
) -> None:
    """Full rigid body: slots 1, 3, 5 of ``x`` hold body rates p, q, r.

    Euler's equations ``J w' = tau - w x J w - w x (0, 0, J_r w_r)`` and the ZYX
    kinematics ``[phi', theta', psi'] = W(phi, theta) [p, q, r]``. Translation
    is as in eq. (2) (it is exact there).
    """
    m = P[L.P_M]
    ix = P[L.P_IX]
    iy = P[L.P_IY]
    iz = P[L.P_IZ]
    g = P[L.P_G]
    jr = P[L.P_JR]
    phi = x[0]
    p = x[1]
    th = x[2]
    q = x[3]
    psi = x[4]
    r = x[5]
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(th)
    sth = math.sin(th)
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    tth = sth / cth
    dx[0] = p + sphi * tth * q + cphi * tth * r
    dx[2] = cphi * q - sphi * r
    dx[4] = (sphi * q + cphi * r) / cth
    dx[1] = ((iy - iz) * q * r - jr * q * wr + u[1]) / ix
    dx[3] = ((iz - ix) * p * r + jr * p * wr + u[2]) / iy
    dx[5] = ((ix - iy) * p * q + u[3]) / iz
    u1 = u[0]
    dx[6] = x[7]
    dx[7] = g - cphi * cth * u1 / m + P[L.P_FZ] / m
    dx[8] = x[9]
    dx[9] = (cphi * sth * cpsi + sphi * spsi) * u1 / m + P[L.P_FX] / m
    dx[10] = x[11]
    dx[11] = (cphi * sth * spsi - sphi * cpsi) * u1 / m + P[L.P_FY] / m


@jit
def body_to_euler_rates(phi: float, th: float, p: float, q: float, r: float) -> tuple:
    """``[phi', theta', psi'] = W(phi, theta) [p, q, r]`` (ZYX)."""
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(th)
    tth = math.sin(th) / cth
    return (
        p + sphi * tth * q + cphi * tth * r,
        cphi * q - sphi * r,
        (sphi * q + cphi * r) / cth,
    )


@jit
def euler_to_body_rates(phi: float, th: float, dphi: float, dth: float, dpsi: float) -> tuple:
    """Inverse of :func:`body_to_euler_rates`: ``[p, q, r] = W^-1 [phi', theta', psi']``."""
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cth = math.cos(th)
    sth = math.sin(th)
    return (
        dphi - sth * dpsi,
        cphi * dth + sphi * cth * dpsi,
        -sphi * dth + cphi * cth * dpsi,
    )


@jit
def plant_to_paper_state(xp: np.ndarray, P: np.ndarray, out: np.ndarray) -> None:
    """Copy the 12 plant states into ``out`` in paper form (Euler-angle rates)."""
    for i in range(L.NX):
        out[i] = xp[i]
    if P[L.P_MODEL] == L.MODEL_RIGID_BODY:
        a, b_, c = body_to_euler_rates(xp[0], xp[2], xp[1], xp[3], xp[5])
        out[1] = a
        out[3] = b_
        out[5] = c


@jit
def paper_to_plant_state(x: np.ndarray, P: np.ndarray, out: np.ndarray) -> None:
    """Inverse of :func:`plant_to_paper_state`."""
    for i in range(L.NX):
        out[i] = x[i]
    if P[L.P_MODEL] == L.MODEL_RIGID_BODY:
        a, b_, c = euler_to_body_rates(x[0], x[2], x[1], x[3], x[5])
        out[1] = a
        out[3] = b_
        out[5] = c


@jit
def actuate(u_cmd: np.ndarray, P: np.ndarray, w_out: np.ndarray, u_out: np.ndarray) -> int:
    """Rotor speeds and realised inputs for a commanded ``[U1..U4]``.

    Inverts eq. (3); with saturation on, clips each squared speed to
    ``[omega_min^2, omega_max^2]`` and recomputes the realised inputs. Writes
    signed rotor speeds into ``w_out`` and realised ``[U1..U4]`` into ``u_out``.

    Returns
    -------
    int
        Bit mask of rotors whose *command* lies outside the speed limits
        (whether or not saturation is applied).
    """
    b = P[L.P_B]
    l = P[L.P_L]
    d = P[L.P_D]
    wmin2 = P[L.P_WMIN] * P[L.P_WMIN]
    wmax2 = P[L.P_WMAX] * P[L.P_WMAX]
    w2 = np.empty(4)
    unmix_kernel(u_cmd, b, l, d, w2)
    mask = 0
    for i in range(4):
        if w2[i] < wmin2 or w2[i] > wmax2:
            mask |= 1 << i
    if P[L.P_SAT] != 0.0:
        for i in range(4):
            w2[i] = min(max(w2[i], wmin2), wmax2)
        mix_kernel(w2, b, l, d, u_out)
    else:
        for i in range(4):
            u_out[i] = u_cmd[i]
    for i in range(4):
        w_out[i] = signed_sqrt(w2[i])
    return mask


@jit
def plant_derivative(
    xp: np.ndarray,
    u_held: np.ndarray,
    w_held: np.ndarray,
    P: np.ndarray,
    dxp: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """Derivative of the 16 plant states (12 rigid-body + 4 motor).

    Without motor lag, the inputs are the held realised ``u_held`` and rotor
    speeds ``w_held``. With lag (``P[P_TAU] > 0``), motor states
    ``xp[12:16]`` are signed rotor speeds driven toward the held commanded
    speeds ``w_held``, and the inputs follow from the motor states by eq. (3).
    ``scratch`` (8,) is work space.
    """
    tau = P[L.P_TAU]
    if tau > 0.0:
        w2 = scratch[0:4]
        u_buf = scratch[4:8]
        for i in range(4):
            wi = xp[L.NX + i]
            w2[i] = wi * abs(wi)
            dxp[L.NX + i] = (w_held[i] - wi) / tau
        mix_kernel(w2, P[L.P_B], P[L.P_L], P[L.P_D], u_buf)
        wr = xp[L.NX + 3] + xp[L.NX + 1] - xp[L.NX + 0] - xp[L.NX + 2]
        u = u_buf
    else:
        for i in range(4):
            dxp[L.NX + i] = 0.0
        wr = omega_r_of(w_held)
        u = u_held
    if P[L.P_MODEL] == L.MODEL_RIGID_BODY:
        rigid_body_dynamics_kernel(xp, u, wr, P, dxp)
    else:
        paper_dynamics_kernel(xp, u, wr, P, dxp)


# ---------------------------------------------------------------------------
# Python conveniences (not on the hot path)
# ---------------------------------------------------------------------------


def mix(w_squared: np.ndarray, vehicle: VehicleParams = MAMBO) -> np.ndarray:
    """Eq. (3): squared rotor speeds (…, 4) in (rad/s)^2 -> ``[U1, U2, U3, U4]`` (…, 4)."""
    w2 = np.asarray(w_squared, dtype=float)
    out = np.empty_like(w2)
    for idx in np.ndindex(w2.shape[:-1]):
        mix_kernel(w2[idx], vehicle.b, vehicle.l, vehicle.d, out[idx])
    return out


def unmix(u: np.ndarray, vehicle: VehicleParams = MAMBO) -> np.ndarray:
    """Inverse of eq. (3): ``[U1..U4]`` (…, 4) -> squared rotor speeds (…, 4)."""
    uu = np.asarray(u, dtype=float)
    out = np.empty_like(uu)
    for idx in np.ndindex(uu.shape[:-1]):
        unmix_kernel(uu[idx], vehicle.b, vehicle.l, vehicle.d, out[idx])
    return out


def rotor_speeds(u: np.ndarray, vehicle: VehicleParams = MAMBO) -> np.ndarray:
    """Signed rotor speeds (rad/s) that realise ``[U1..U4]`` (no saturation)."""
    w2 = unmix(u, vehicle)
    return np.sign(w2) * np.sqrt(np.abs(w2))


def rotation_matrix(phi: float, theta: float, psi: float) -> np.ndarray:
    """Eq. (1): body-to-inertial rotation ``R = Rz(psi) Ry(theta) Rx(phi)`` (z-up inertial)."""
    c, s = math.cos, math.sin
    return np.array(
        [
            [
                c(theta) * c(psi),
                s(theta) * s(phi) * c(psi) - s(psi) * c(phi),
                s(theta) * c(phi) * c(psi) + s(psi) * s(phi),
            ],
            [
                c(theta) * s(psi),
                s(theta) * s(phi) * s(psi) + c(psi) * c(phi),
                s(theta) * c(phi) * s(psi) - c(psi) * s(phi),
            ],
            [-s(theta), c(theta) * s(phi), c(theta) * c(phi)],
        ]
    )


def paper_dynamics(
    x: np.ndarray, u: np.ndarray, omega_r: float = 0.0, vehicle: VehicleParams = MAMBO
) -> np.ndarray:
    """Eq. (2)/(4) right-hand side at one state.

    Parameters
    ----------
    x : array_like, shape (12,)
        Paper-order state (angles rad, rates rad/s, positions m, z down).
    u : array_like, shape (4,)
        ``[U1 (N), U2, U3, U4 (N m)]``.
    omega_r : float
        Rotor-speed imbalance ``w4 + w2 - w1 - w3`` (rad/s).
    vehicle : VehicleParams

    Returns
    -------
    numpy.ndarray, shape (12,)
    """
    return state_derivative(x, u, omega_r, vehicle, PlantSettings(model="paper"))


def state_derivative(
    x: np.ndarray,
    u: np.ndarray,
    omega_r: float = 0.0,
    vehicle: VehicleParams = MAMBO,
    settings: PlantSettings | None = None,
) -> np.ndarray:
    """Right-hand side of the chosen plant model (rigid-body slots hold p, q, r)."""
    P = pack_plant(vehicle, settings)
    dx = np.empty(L.NX)
    xx = np.ascontiguousarray(x, dtype=float)
    uu = np.ascontiguousarray(u, dtype=float)
    if P[L.P_MODEL] == L.MODEL_RIGID_BODY:
        rigid_body_dynamics_kernel(xx, uu, float(omega_r), P, dx)
    else:
        paper_dynamics_kernel(xx, uu, float(omega_r), P, dx)
    return dx
