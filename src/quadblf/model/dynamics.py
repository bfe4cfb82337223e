"""Quadrotor dynamics: eq. (2)/(4) of the paper, the full rigid body, and the mixer eq. (3).

Frame and state (docs/paper-errata.md#frame): the state is in the paper's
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

Both carry the rotor gyroscopic torque with the paper's sign unless
:class:`PlantSettings` ``gyroscopic_sign = "physical"`` (docs/paper-errata.md#gyroscopic).

All kernels are pure functions of float64 arrays, compiled with numba (and
still runnable with ``NUMBA_DISABLE_JIT=1``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .. import _layout as L
from .._names import STATE_NAMES
from ..errors import ConfigError, check_choice, check_positive
from .parameters import MAMBO, MAMBO_RHO, VehicleParams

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

from .._compile.jit import inline_kernel
from .._compile.jit import kernel as jit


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
    drag_area : float
        ``C_D A`` (m^2) of the quadratic drag ``F = 1/2 rho C_D A |v_w - v| (v_w - v)``
        on the air-relative velocity (:mod:`quadblf.model.disturbances`); it is how
        wind reaches the plant. ``0`` (default): no aerodynamic drag, as in the
        paper's model; the Mambo's is about 0.008 m^2 (our estimate).
    noise_std : mapping of state name to float, or 12 floats
        Standard deviation of the measurement noise added to the state the
        controller sees at each controller sample (paper-state names, e.g.
        ``{"phi": 0.002, "z": 0.01}``; rad, rad/s, m, m/s). Default ``()``:
        none (as an empty table); a sequence of another length than 12, an
        empty list included, is refused.
        The plant and the metrics use the true state.
    noise_seed : int
        Seed of the noise, an integer in [0, 2^52); the noise depends only
        on the seed, the step and the state index.
    gyroscopic_sign : {"paper", "physical"}
        Sign of the rotor gyroscopic torque in both plants. ``"paper"``
        (default) is eq. (2)'s ``-J_r theta' w_r`` in roll and ``+J_r phi' w_r``
        in pitch, the rotor momentum ``(0, 0, J_r w_r)`` in the body frame;
        ``"physical"`` is the momentum of rotors spinning as eq. (3)'s torque
        row says, ``(0, 0, -J_r w_r)``: both terms change sign
        (docs/paper-errata.md#gyroscopic). The controllers keep cancelling the
        paper's term, so ``"physical"`` is a model error for them.
    """

    model: Literal["paper", "rigid_body"] = "paper"
    rotor_saturation: bool = False
    motor_time_constant: float = 0.0
    drag_area: float = 0.0
    noise_std: Any = ()
    noise_seed: int = 0
    gyroscopic_sign: Literal["paper", "physical"] = "paper"

    def __post_init__(self) -> None:
        check_choice("plant.model", self.model, ("paper", "rigid_body"))
        check_choice("plant.gyroscopic_sign", self.gyroscopic_sign, ("paper", "physical"))
        if not isinstance(self.rotor_saturation, bool):
            raise ConfigError("plant.rotor_saturation", self.rotor_saturation, "true or false")
        check_positive("plant.motor_time_constant", self.motor_time_constant, "s", allow_zero=True)
        check_positive("plant.drag_area", self.drag_area, "m^2", allow_zero=True)
        std = self.noise_std
        if isinstance(std, Mapping):
            values = [0.0] * L.NX
            for key, v in std.items():
                if key not in STATE_NAMES:
                    raise ConfigError(
                        f"plant.noise_std.{key}", v, "a state among " + ", ".join(STATE_NAMES)
                    )
                values[STATE_NAMES.index(key)] = check_positive(
                    f"plant.noise_std.{key}", v, allow_zero=True
                )
            std = tuple(values)
        else:
            if not isinstance(std, tuple | list | np.ndarray):  # not a number, not a string
                raise ConfigError(
                    "plant.noise_std", std, "12 values (paper-state order) or a table by state name"
                )
            given = std
            std = tuple(std)
            if len(std) != L.NX and not (isinstance(given, tuple) and not given):
                # only the default () means none: an empty list ([] in a file) is no 12 values
                raise ConfigError(
                    "plant.noise_std",
                    given,
                    "12 values (paper-state order) or a table by state name",
                )
            std = tuple(
                check_positive(f"plant.noise_std.{STATE_NAMES[i]}", v, allow_zero=True)
                for i, v in enumerate(std)
            )
        object.__setattr__(self, "noise_std", std if any(v > 0 for v in std) else ())
        seed = self.noise_seed
        if (
            isinstance(seed, bool)
            or not isinstance(seed, int | np.integer)
            or not 0 <= int(seed) < 2**52
        ):
            raise ConfigError("plant.noise_seed", seed, "an integer in [0, 2**52)")
        object.__setattr__(self, "noise_seed", int(seed))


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
    p[L.P_DRAG] = 0.5 * MAMBO_RHO * settings.drag_area
    p[L.P_NSEED] = settings.noise_seed
    p[L.P_GYRO] = 1.0 if settings.gyroscopic_sign == "physical" else 0.0
    if settings.noise_std:
        p[L.P_NOISE : L.P_NOISE + L.NX] = settings.noise_std
    return p


# ---------------------------------------------------------------------------
# mixer, eq. (3)
# ---------------------------------------------------------------------------


@jit
def mix_scalar(
    w2_1: float, w2_2: float, w2_3: float, w2_4: float, b: float, l: float, d: float
) -> tuple:
    """Eq. (3) on scalars: squared rotor speeds -> ``(U1, U2, U3, U4)``."""
    return (
        b * (w2_1 + w2_2 + w2_3 + w2_4),
        b * l * (w2_1 - w2_2 - w2_3 + w2_4),
        b * l * (w2_1 + w2_2 - w2_3 - w2_4),
        d * (-w2_1 + w2_2 - w2_3 + w2_4),
    )


@jit
def mix_kernel(w2: np.ndarray, b: float, l: float, d: float, out: np.ndarray) -> None:
    """Eq. (3): squared rotor speeds ``w2`` (4,) -> ``[U1, U2, U3, U4]`` into ``out``."""
    out[0], out[1], out[2], out[3] = mix_scalar(w2[0], w2[1], w2[2], w2[3], b, l, d)


@jit
def unmix_scalar(u1: float, u2: float, u3: float, u4: float, b: float, l: float, d: float) -> tuple:
    """Inverse of eq. (3) on scalars: ``U1..U4`` -> squared rotor speeds (4-tuple).

    The rows of the mixing matrix are orthogonal, so its inverse is its
    transpose scaled by the inverse squared row norms (4b^2, 4b^2l^2, 4b^2l^2, 4d^2).
    """
    f = u1 / (4.0 * b)
    r = u2 / (4.0 * b * l)
    p = u3 / (4.0 * b * l)
    y = u4 / (4.0 * d)
    return f + r + p - y, f - r + p + y, f - r - p - y, f + r - p + y


@jit
def unmix_kernel(u: np.ndarray, b: float, l: float, d: float, out: np.ndarray) -> None:
    """Inverse of eq. (3): ``[U1..U4]`` -> squared rotor speeds into ``out``."""
    out[0], out[1], out[2], out[3] = unmix_scalar(u[0], u[1], u[2], u[3], b, l, d)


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
def paper_rhs(
    x: np.ndarray,
    u1: float,
    u2: float,
    u3: float,
    u4: float,
    wr: float,
    P: np.ndarray,
    dx: np.ndarray,
) -> None:
    """Eq. (2)/(4) with the y-row typo fixed (docs/paper-errata.md#y-row); with
    ``P[P_GYRO]`` the gyroscopic terms take the physical sign (docs/paper-errata.md#gyroscopic).

    ``x`` (>= 12,) paper state, ``u1..u4`` the inputs ``[U1..U4]``, ``wr``
    rotor speed imbalance (rad/s), ``P`` plant vector; writes ``dx[0:12]``.
    """
    m = P[L.P_M]
    ix = P[L.P_IX]
    iy = P[L.P_IY]
    iz = P[L.P_IZ]
    g = P[L.P_G]
    jr = P[L.P_JR]
    if P[L.P_GYRO] != 0.0:  # docs/paper-errata.md#gyroscopic: the physical sign
        jr = -jr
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
    dx[0] = dphi
    dx[1] = ((iy - iz) * dth * dpsi - jr * dth * wr + u2) / ix
    dx[2] = dth
    dx[3] = ((iz - ix) * dphi * dpsi + jr * dphi * wr + u3) / iy
    dx[4] = dpsi
    dx[5] = ((ix - iy) * dth * dphi + u4) / iz
    dx[6] = x[7]
    dx[7] = g - cphi * cth * u1 / m + P[L.P_FZ] / m
    dx[8] = x[9]
    dx[9] = (cphi * sth * cpsi + sphi * spsi) * u1 / m + P[L.P_FX] / m
    dx[10] = x[11]
    # docs/paper-errata.md#y-row: eq. (2) prints (s th s psi s phi - c psi s phi);
    # eq. (1) gives the line below
    dx[11] = (cphi * sth * spsi - sphi * cpsi) * u1 / m + P[L.P_FY] / m


@jit
def paper_dynamics_kernel(
    x: np.ndarray, u: np.ndarray, wr: float, P: np.ndarray, dx: np.ndarray
) -> None:
    """Eq. (2)/(4) (:func:`paper_rhs`) with ``u`` (4,) ``[U1..U4]``; writes ``dx`` (12,)."""
    paper_rhs(x, u[0], u[1], u[2], u[3], wr, P, dx)


@jit
def rigid_body_rhs(
    x: np.ndarray,
    u1: float,
    u2: float,
    u3: float,
    u4: float,
    wr: float,
    P: np.ndarray,
    dx: np.ndarray,
) -> None:
    """Full rigid body: slots 1, 3, 5 of ``x`` hold body rates p, q, r.

    Euler's equations ``J w' = tau - w x J w - w x (0, 0, J_r w_r)`` (``-J_r w_r``
    with ``P[P_GYRO]``, the physical sign) and the ZYX
    kinematics ``[phi', theta', psi'] = W(phi, theta) [p, q, r]``. Translation
    is as in eq. (2) (it is exact there). Writes ``dx[0:12]``.
    """
    m = P[L.P_M]
    ix = P[L.P_IX]
    iy = P[L.P_IY]
    iz = P[L.P_IZ]
    g = P[L.P_G]
    jr = P[L.P_JR]
    if P[L.P_GYRO] != 0.0:  # docs/paper-errata.md#gyroscopic: the physical sign
        jr = -jr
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
    dx[1] = ((iy - iz) * q * r - jr * q * wr + u2) / ix
    dx[3] = ((iz - ix) * p * r + jr * p * wr + u3) / iy
    dx[5] = ((ix - iy) * p * q + u4) / iz
    dx[6] = x[7]
    dx[7] = g - cphi * cth * u1 / m + P[L.P_FZ] / m
    dx[8] = x[9]
    dx[9] = (cphi * sth * cpsi + sphi * spsi) * u1 / m + P[L.P_FX] / m
    dx[10] = x[11]
    dx[11] = (cphi * sth * spsi - sphi * cpsi) * u1 / m + P[L.P_FY] / m


@jit
def rigid_body_dynamics_kernel(
    x: np.ndarray, u: np.ndarray, wr: float, P: np.ndarray, dx: np.ndarray
) -> None:
    """Full rigid body (:func:`rigid_body_rhs`) with ``u`` (4,); writes ``dx`` (12,)."""
    rigid_body_rhs(x, u[0], u[1], u[2], u[3], wr, P, dx)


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
def actuate_scalar(u1: float, u2: float, u3: float, u4: float, P: np.ndarray) -> tuple:
    """:func:`actuate` on scalars.

    Returns
    -------
    tuple
        ``(mask, w1, w2, w3, w4, U1, U2, U3, U4)``: the out-of-range bit mask,
        signed rotor speeds and realised inputs.
    """
    b = P[L.P_B]
    l = P[L.P_L]
    d = P[L.P_D]
    wmin2 = P[L.P_WMIN] * P[L.P_WMIN]
    wmax2 = P[L.P_WMAX] * P[L.P_WMAX]
    q1, q2, q3, q4 = unmix_scalar(u1, u2, u3, u4, b, l, d)
    mask = 0
    if q1 < wmin2 or q1 > wmax2:
        mask |= 1
    if q2 < wmin2 or q2 > wmax2:
        mask |= 2
    if q3 < wmin2 or q3 > wmax2:
        mask |= 4
    if q4 < wmin2 or q4 > wmax2:
        mask |= 8
    if P[L.P_SAT] != 0.0:
        q1 = min(max(q1, wmin2), wmax2)
        q2 = min(max(q2, wmin2), wmax2)
        q3 = min(max(q3, wmin2), wmax2)
        q4 = min(max(q4, wmin2), wmax2)
        v1, v2, v3, v4 = mix_scalar(q1, q2, q3, q4, b, l, d)
    else:
        v1, v2, v3, v4 = u1, u2, u3, u4
    return (
        mask,
        signed_sqrt(q1),
        signed_sqrt(q2),
        signed_sqrt(q3),
        signed_sqrt(q4),
        v1,
        v2,
        v3,
        v4,
    )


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
    mask, w_out[0], w_out[1], w_out[2], w_out[3], u_out[0], u_out[1], u_out[2], u_out[3] = (
        actuate_scalar(u_cmd[0], u_cmd[1], u_cmd[2], u_cmd[3], P)
    )
    return mask


@inline_kernel
def plant_rhs(
    xp: np.ndarray, u_held: np.ndarray, w_held: np.ndarray, P: np.ndarray, dxp: np.ndarray
) -> None:
    """Derivative of the 16 plant states (12 rigid-body + 4 motor) into ``dxp[0:16]``.

    Without motor lag, the inputs are the held realised ``u_held`` and rotor
    speeds ``w_held``. With lag (``P[P_TAU] > 0``), motor states
    ``xp[12:16]`` are signed rotor speeds driven toward the held commanded
    speeds ``w_held``, and the inputs follow from the motor states by eq. (3).
    ``xp`` and ``dxp`` may be longer (the simulator's augmented state).
    """
    tau = P[L.P_TAU]
    if tau > 0.0:
        w1 = xp[L.NX + 0]
        w2 = xp[L.NX + 1]
        w3 = xp[L.NX + 2]
        w4 = xp[L.NX + 3]
        dxp[L.NX + 0] = (w_held[0] - w1) / tau
        dxp[L.NX + 1] = (w_held[1] - w2) / tau
        dxp[L.NX + 2] = (w_held[2] - w3) / tau
        dxp[L.NX + 3] = (w_held[3] - w4) / tau
        u1, u2, u3, u4 = mix_scalar(
            w1 * abs(w1), w2 * abs(w2), w3 * abs(w3), w4 * abs(w4), P[L.P_B], P[L.P_L], P[L.P_D]
        )
        wr = w4 + w2 - w1 - w3
    else:
        for i in range(4):
            dxp[L.NX + i] = 0.0
        wr = w_held[3] + w_held[1] - w_held[0] - w_held[2]
        u1 = u_held[0]
        u2 = u_held[1]
        u3 = u_held[2]
        u4 = u_held[3]
    if P[L.P_MODEL] == L.MODEL_RIGID_BODY:
        rigid_body_rhs(xp, u1, u2, u3, u4, wr, P, dxp)
    else:
        paper_rhs(xp, u1, u2, u3, u4, wr, P, dxp)


@jit
def plant_derivative(
    xp: np.ndarray,
    u_held: np.ndarray,
    w_held: np.ndarray,
    P: np.ndarray,
    dxp: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """Derivative of the 16 plant states; see :func:`plant_rhs`.

    ``scratch`` is accepted for compatibility and no longer used.
    """
    plant_rhs(xp, u_held, w_held, P, dxp)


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
