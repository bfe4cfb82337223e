"""RotorPy bridge: the Mambo, every registered controller and the references in RotorPy's terms.

RotorPy (``pip install "quadblf[rotorpy]"``) is an independent quadrotor
simulator. This module gives

* :func:`rotorpy_params` -- a parameter dictionary for RotorPy's
  ``Multirotor`` built from a :class:`~quadblf.model.parameters.VehicleParams`
  (rotor layout and spin directions implied by eq. (3), aerodynamic terms off);
* :class:`RotorPyController` -- any registered quadblf controller with
  RotorPy's ``update(t, state, flat_output)`` interface, calling the
  controller's own compiled law;
* :class:`ReferenceTrajectory` (a quadblf reference as a RotorPy trajectory)
  and :func:`reference_from_rotorpy` (a RotorPy trajectory as a quadblf
  reference, where a compiled reference kind reproduces it exactly);
* the frame conversions, written once: quadblf's paper state (z down, ZYX
  Euler angles and their rates) to and from RotorPy's state (z up, scalar-last
  quaternion, body rates).

Frames (``docs/validation.md``): quadblf's model is the z-up rigid body with
the reported ``z`` negated (``docs/paper-errata.md#frame``); its attitude
``R = Rz(psi) Ry(theta) Rx(phi)`` (eq. 1) maps the z-up body frame (thrust
along +z) to the z-up world. RotorPy's world and body frames are those same
z-up frames, so ``x, y`` are shared, ``z_rotorpy = -z_quadblf`` and RotorPy's
quaternion is the quaternion of eq. (1)'s ``R``.

Only :func:`make_multirotor` imports RotorPy; the rest of the module needs
only numpy.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from .. import _layout as L
from .._names import AXES
from ..control.base import Controller
from ..control.registry import check_registered
from ..errors import ConfigError, check_positive
from ..model.dynamics import (
    PlantSettings,
    actuate,
    body_to_euler_rates,
    euler_to_body_rates,
    pack_plant,
)
from ..model.parameters import MAMBO, VehicleParams
from ..references import Circle, Hover, Lemniscate, Reference, Tabulated, reference_sampler
from ..results.status import Status

__all__ = [
    "ROTORPY_G",
    "ControllerStopped",
    "RotorPyController",
    "ReferenceTrajectory",
    "euler_to_quaternion",
    "quaternion_to_euler",
    "paper_to_rotorpy_state",
    "rotorpy_to_paper_state",
    "reference_vector",
    "sampled_reference",
    "rotor_positions",
    "rotorpy_params",
    "make_multirotor",
    "reference_from_rotorpy",
]

ROTORPY_G = 9.81
"""RotorPy's gravity (m/s^2), fixed in ``Multirotor.__init__`` (not a parameter)."""

ROTOR_DIRECTIONS = np.array([-1.0, 1.0, -1.0, 1.0])
"""RotorPy's ``rotor_directions`` (sign of each rotor's yaw reaction torque) from
eq. (3)'s ``U4 = d(-w1^2 + w2^2 - w3^2 + w4^2)``: rotors 1 and 3 spin
counter-clockwise seen from above, 2 and 4 clockwise."""

_INSTALL = 'RotorPy is not installed: pip install "quadblf[rotorpy]" (or pip install rotorpy)'

# ---------------------------------------------------------------------------
# frames
# ---------------------------------------------------------------------------


def euler_to_quaternion(phi: Any, theta: Any, psi: Any) -> np.ndarray:
    """Quaternion ``[x, y, z, w]`` (scalar last) of ``R = Rz(psi) Ry(theta) Rx(phi)``.

    Works on scalars or arrays (and on complex numbers, for complex-step
    derivatives); the last axis of the result holds the four components. The
    scalar part ``w`` is non-negative for ``|phi|, |theta|, |psi| <= pi/2``.
    """
    cr, sr = np.cos(np.asarray(phi) / 2), np.sin(np.asarray(phi) / 2)
    cp, sp = np.cos(np.asarray(theta) / 2), np.sin(np.asarray(theta) / 2)
    cy, sy = np.cos(np.asarray(psi) / 2), np.sin(np.asarray(psi) / 2)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def quaternion_to_euler(q: Any) -> tuple[float, float, float]:
    """ZYX Euler angles ``(phi, theta, psi)`` of a quaternion ``[x, y, z, w]``.

    The quaternion is normalised first; ``theta`` in ``[-pi/2, pi/2]``,
    ``phi`` and ``psi`` in ``(-pi, pi]``.

    Raises
    ------
    ConfigError
        If ``q`` is not four finite numbers of non-zero norm.
    """
    qq = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(qq)) if qq.shape == (4,) else 0.0
    if not (math.isfinite(n) and n > 0.0):
        raise ConfigError("state.q", q, "a quaternion [x, y, z, w]: four finite numbers, norm > 0")
    x, y, z, w = qq / n
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - x * z))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def _near(angle: float, ref: float | None) -> float:
    """``angle`` plus the multiple of 2 pi that brings it closest to ``ref``."""
    if ref is None:
        return angle
    return angle + 2.0 * math.pi * round((ref - angle) / (2.0 * math.pi))


def paper_to_rotorpy_state(
    x: Any, rotor_speeds: Any = None, *, body_rates: bool = False
) -> dict[str, np.ndarray]:
    """A RotorPy state dictionary from a quadblf state.

    Parameters
    ----------
    x : (12,) array
        ``[phi, phi', theta, theta', psi, psi', z, z', x, x', y, y']`` with
        z down. Slots 1, 3, 5 hold the Euler-angle rates (paper form), or the
        body rates ``p, q, r`` with ``body_rates=True`` (the ``rigid_body``
        plant's own state).
    rotor_speeds : (4,) array, optional
        Rotor speeds (rad/s); default zeros.

    Returns
    -------
    dict
        ``x, v`` (z up, m and m/s), ``q`` ``[x, y, z, w]``, ``w`` body rates
        (rad/s), ``wind`` zeros, ``rotor_speeds``.
    """
    s = np.asarray(x, dtype=float)
    if s.shape != (L.NX,) or not np.all(np.isfinite(s)):
        raise ConfigError("x", s.tolist() if s.ndim == 1 else s.shape, "12 finite values")
    phi, th, psi = s[0], s[2], s[4]
    if body_rates:
        w = np.array([s[1], s[3], s[5]])
    else:
        w = np.array(euler_to_body_rates(phi, th, s[1], s[3], s[5]))
    speeds = np.zeros(4) if rotor_speeds is None else np.array(rotor_speeds, dtype=float)
    if speeds.shape != (4,):
        raise ConfigError("rotor_speeds", speeds.shape, "four rotor speeds (rad/s)")
    return {
        "x": np.array([s[8], s[10], -s[6]]),
        "v": np.array([s[9], s[11], -s[7]]),
        "q": euler_to_quaternion(phi, th, psi),
        "w": w,
        "wind": np.zeros(3),
        "rotor_speeds": speeds,
    }


def rotorpy_to_paper_state(
    state: Mapping[str, Any], *, near: Any = None, body_rates: bool = False
) -> np.ndarray:
    """quadblf's paper-form state (12,) from a RotorPy state dictionary.

    Parameters
    ----------
    state : mapping
        With keys ``x``, ``v``, ``q`` ``[x, y, z, w]`` and ``w`` (body rates).
    near : (12,) array, optional
        A previous paper state: roll and yaw are taken, among their values
        2 pi apart, closest to its (so an angle that passes pi stays
        continuous instead of jumping to -pi).
    body_rates : bool
        Return ``p, q, r`` in slots 1, 3, 5 instead of the Euler-angle rates.
    """
    for key in ("x", "v", "q", "w"):
        if key not in state:
            raise ConfigError(f"state.{key}", None, "a RotorPy state with keys x, v, q, w")
    pos = np.asarray(state["x"], dtype=float)
    vel = np.asarray(state["v"], dtype=float)
    w = np.asarray(state["w"], dtype=float)
    for key, v in (("x", pos), ("v", vel), ("w", w)):
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ConfigError(f"state.{key}", state[key], "three finite numbers")
    phi, th, psi = quaternion_to_euler(state["q"])
    if near is not None:
        phi = _near(phi, float(near[0]))
        psi = _near(psi, float(near[4]))
    if body_rates:
        rates = (w[0], w[1], w[2])
    else:
        rates = body_to_euler_rates(phi, th, w[0], w[1], w[2])
    return np.array(
        [
            phi,
            rates[0],
            th,
            rates[1],
            psi,
            rates[2],
            -pos[2],
            -vel[2],
            pos[0],
            vel[0],
            pos[1],
            vel[1],
        ]
    )


_FLAT_KEYS = ("x", "x_dot", "x_ddot", "x_dddot", "x_ddddot")


def reference_vector(flat_output: Mapping[str, Any]) -> np.ndarray:
    """quadblf's reference row ``r`` (NREF,) from a RotorPy flat output (z up -> z down).

    ``x .. x_ddddot`` and ``yaw, yaw_dot`` are required; ``yaw_ddot`` defaults
    to 0 (RotorPy's minimum-snap trajectory gives none). The attitude slots
    are zero (a position reference).
    """
    r = np.zeros(L.NREF)
    for k, key in enumerate(_FLAT_KEYS):
        if key not in flat_output:
            raise ConfigError(f"flat_output.{key}", None, "a RotorPy flat output (x .. x_ddddot)")
        v = np.asarray(flat_output[key], dtype=float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ConfigError(f"flat_output.{key}", flat_output[key], "three finite numbers")
        r[L.REF_X + k] = v[0]
        r[L.REF_Y + k] = v[1]
        r[L.REF_Z + k] = -v[2]
    for k, key in enumerate(("yaw", "yaw_dot", "yaw_ddot")):
        value = flat_output.get(key, 0.0 if key == "yaw_ddot" else None)
        if value is None:
            raise ConfigError(f"flat_output.{key}", None, "a RotorPy flat output with yaw, yaw_dot")
        r[L.REF_PSI + k] = float(value)
    return r


def flat_output_of(r: np.ndarray) -> dict[str, Any]:
    """RotorPy's flat output (z up) from quadblf's reference row ``r`` (inverse of
    :func:`reference_vector`)."""
    out: dict[str, Any] = {}
    for k, key in enumerate(_FLAT_KEYS):
        out[key] = np.array([r[L.REF_X + k], r[L.REF_Y + k], -r[L.REF_Z + k]])
    out["yaw"] = float(r[L.REF_PSI])
    out["yaw_dot"] = float(r[L.REF_PSI + 1])
    out["yaw_ddot"] = float(r[L.REF_PSI + 2])
    return out


# ---------------------------------------------------------------------------
# vehicle
# ---------------------------------------------------------------------------


def rotor_positions(l: float) -> dict[str, np.ndarray]:
    """Rotor hubs (body frame, z up, m) that reproduce eq. (3)'s roll and pitch rows.

    RotorPy's moment of the thrusts is ``sum r_i x (0, 0, f_i)``, i.e.
    ``(sum y_i f_i, -sum x_i f_i, 0)``. Eq. (3) has ``U2 = b l (w1^2 - w2^2 -
    w3^2 + w4^2)`` and ``U3 = b l (w1^2 + w2^2 - w3^2 - w4^2)``, so
    ``y = (+l, -l, -l, +l)`` and ``x = (-l, -l, +l, +l)``: an X layout with
    rotor 1 rear left, 2 rear right, 3 front right, 4 front left, each at
    ``l sqrt 2`` from the centre (the paper's ``l`` is the arm about the roll
    and pitch axes; docs/paper-errata.md, "Roll/pitch arm in eq. (3)").
    """
    return {
        "r1": np.array([-l, l, 0.0]),
        "r2": np.array([-l, -l, 0.0]),
        "r3": np.array([l, -l, 0.0]),
        "r4": np.array([l, l, 0.0]),
    }


def rotorpy_params(
    vehicle: VehicleParams = MAMBO, *, motor_time_constant: float = 0.01
) -> dict[str, Any]:
    """Parameters of RotorPy's ``Multirotor`` for a quadblf vehicle (aerodynamics off).

    Parameters
    ----------
    vehicle : VehicleParams
        Default: the Mambo of Table I. ``vehicle.Jr`` has no counterpart
        (RotorPy models no rotor inertia: its rigid body has no gyroscopic
        term; ``docs/validation.md``).
    motor_time_constant : float
        RotorPy's first-order motor lag ``tau_m`` (s), which must be positive
        there. Default 0.01 s, **an assumption** (no value is published for
        the Mambo); give quadblf's ``PlantSettings(motor_time_constant=...)``
        the same value to compare the two.

    Returns
    -------
    dict
        ``mass, Ixx .. Izz`` (principal axes, products zero), ``rotor_pos``
        (:func:`rotor_positions`), ``rotor_directions``
        (:data:`ROTOR_DIRECTIONS`), ``k_eta = b``, ``k_m = d``,
        ``rotor_speed_min/max = omega_min/max``, ``tau_m``, and every
        aerodynamic coefficient (parasitic drag, rotor drag, induced inflow,
        translational lift, flapping) zero.

    Raises
    ------
    ConfigError
        If ``vehicle.g`` differs from RotorPy's fixed 9.81 m/s^2, or
        ``motor_time_constant`` is not positive.
    """
    if not isinstance(vehicle, VehicleParams):
        raise ConfigError("vehicle", vehicle, "a VehicleParams (e.g. MAMBO)")
    tau = check_positive("motor_time_constant", motor_time_constant, "s")
    if vehicle.g != ROTORPY_G:
        raise ConfigError("vehicle.g", vehicle.g, f"{ROTORPY_G} m/s^2 (RotorPy's fixed gravity)")
    return {
        "mass": vehicle.m,
        "Ixx": vehicle.Ix,
        "Iyy": vehicle.Iy,
        "Izz": vehicle.Iz,
        "Ixy": 0.0,
        "Iyz": 0.0,
        "Ixz": 0.0,
        "num_rotors": 4,
        "rotor_pos": rotor_positions(vehicle.l),
        "rotor_directions": ROTOR_DIRECTIONS.copy(),
        "rI": np.zeros(3),
        "c_Dx": 0.0,
        "c_Dy": 0.0,
        "c_Dz": 0.0,
        "k_eta": vehicle.b,
        "k_m": vehicle.d,
        "k_d": 0.0,
        "k_z": 0.0,
        "k_h": 0.0,
        "k_flap": 0.0,
        "tau_m": tau,
        "rotor_speed_min": vehicle.omega_min,
        "rotor_speed_max": vehicle.omega_max,
        "motor_noise_std": 0.0,
    }


def make_multirotor(
    vehicle: VehicleParams = MAMBO,
    *,
    motor_time_constant: float = 0.01,
    initial_state: Mapping[str, Any] | None = None,
    control_abstraction: str = "cmd_motor_speeds",
    integrator_kwargs: Mapping[str, Any] | None = None,
) -> Any:
    """RotorPy ``Multirotor`` of a quadblf vehicle, aerodynamics off (see :func:`rotorpy_params`).

    ``initial_state``: a RotorPy state (e.g. from :func:`paper_to_rotorpy_state`);
    default hover attitude at the origin with every rotor at the hover speed.
    ``integrator_kwargs`` go to ``scipy.integrate.solve_ivp`` (RotorPy's default
    is RK45 with scipy's default tolerances, rtol 1e-3).

    Raises
    ------
    ImportError
        If RotorPy is not installed.
    """
    try:
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError as exc:  # pragma: no cover - the message is the point
        raise ImportError(_INSTALL) from exc
    params = rotorpy_params(vehicle, motor_time_constant=motor_time_constant)
    if initial_state is None:
        initial_state = paper_to_rotorpy_state(
            np.zeros(L.NX), np.full(4, vehicle.hover_rotor_speed)
        )
    return Multirotor(
        params,
        initial_state=dict(initial_state),
        control_abstraction=control_abstraction,
        aero=False,
        integrator_kwargs=None if integrator_kwargs is None else dict(integrator_kwargs),
    )


# ---------------------------------------------------------------------------
# references
# ---------------------------------------------------------------------------


class ReferenceTrajectory:
    """A quadblf reference as a RotorPy trajectory: ``update(t)`` gives its flat output.

    The reference is evaluated by quadblf's compiled kernel, so RotorPy sees
    exactly the reference a quadblf run follows (converted to z up).

    Raises
    ------
    ConfigError
        For an attitude reference (RotorPy's flat outputs carry no roll or pitch).
    """

    def __init__(self, reference: Reference) -> None:
        if not isinstance(reference, Reference):
            raise ConfigError("reference", reference, "a quadblf Reference")
        if reference.kind == L.REF_ATTITUDE:
            raise ConfigError(
                "reference", reference.name, "a position reference (flat outputs have no attitude)"
            )
        self.reference = reference
        self._R = reference.pack()
        self._sample = reference_sampler(reference)
        self._r = np.empty(L.NREF)

    def update(self, t: float) -> dict[str, Any]:
        """Flat output at ``t`` (s): ``x .. x_ddddot`` (z up), ``yaw, yaw_dot, yaw_ddot``."""
        self._sample(self._R, float(t), self._r)
        return flat_output_of(self._r)


def reference_from_rotorpy(
    trajectory: Any, *, t_end: float | None = None, spacing: float = 0.02
) -> Reference:
    """The quadblf reference that follows a RotorPy trajectory (z flips sign).

    Exact closed forms where quadblf has one: ``HoverTraj`` (fixed yaw) ->
    :class:`~quadblf.references.Hover`; ``ThreeDCircularTraj`` with equal x
    and y radii and frequencies, no vertical motion and fixed yaw ->
    :class:`~quadblf.references.Circle`; ``TwoDLissajous`` with ``B = A/2``,
    ``b = 2a``, ``delta = 0`` and fixed yaw (a figure-eight) ->
    :class:`~quadblf.references.Lemniscate`.

    Any other trajectory (minimum snap, other Lissajous figures, constant
    speed, yaw laws, a class of your own with ``update(t)``) becomes a
    :class:`~quadblf.references.Tabulated` reference: its flat output is
    sampled every ``spacing`` seconds from 0 to ``t_end`` (and at a
    minimum-snap trajectory's keyframes), and the samples are joined by
    degree-9 Hermite polynomials matching position, velocity, acceleration,
    jerk and snap (yaw, its rate and acceleration by quintic ones) at both ends
    of each interval. A smooth trajectory is then followed to rounding error
    between samples; a jump (a constant-speed trajectory's reversal) is
    smoothed over one interval. Yaw is unwrapped first.

    Parameters
    ----------
    trajectory : RotorPy trajectory
        Anything with ``update(t)`` returning RotorPy's flat output.
    t_end : float, optional
        Last sample time (s); default a minimum-snap trajectory's last
        keyframe. Needed for any other sampled trajectory.
    spacing : float
        Sample spacing (s), > 0.

    Raises
    ------
    ConfigError
        For a ``t_end`` or ``spacing`` out of range, or a flat output that is
        not finite.
    """
    kind = type(trajectory).__name__
    yaw_law = getattr(trajectory, "_yaw_traj", None) is not None or getattr(
        trajectory, "yaw_bool", False
    )
    if kind == "HoverTraj" and not yaw_law:
        x0 = np.asarray(trajectory.x0, dtype=float)
        return Hover(position=(float(x0[0]), float(x0[1]), float(-x0[2])))
    if kind == "ThreeDCircularTraj" and not yaw_law:
        rad = np.asarray(trajectory.radius, dtype=float)
        freq = np.asarray(trajectory.freq, dtype=float)
        c = np.asarray(trajectory.center, dtype=float)
        if rad[0] == rad[1] and rad[0] > 0 and rad[2] == 0 and freq[0] == freq[1]:
            return Circle(
                center=(float(c[0]), float(c[1]), float(-c[2])),
                radius=float(rad[0]),
                omega=float(2.0 * math.pi * freq[0]),
            )
    if kind == "TwoDLissajous" and not yaw_law:
        amp_x, amp_y = float(trajectory.A), float(trajectory.B)
        wx, wy = float(trajectory.a), float(trajectory.b)
        if amp_x > 0 and amp_y == 0.5 * amp_x and wy == 2.0 * wx and trajectory.delta == 0:
            return Lemniscate(
                center=(
                    float(trajectory.x_offset),
                    float(trajectory.y_offset),
                    -float(trajectory.height),
                ),
                a=amp_x,
                omega=wx,
            )
    return sampled_reference(trajectory, t_end=t_end, spacing=spacing)


INCONSISTENT = 1e-2
"""Largest mismatch, relative to the derivative's own size over one interval,
between a flat output's derivative and the change of the output below it (see
:func:`sampled_reference`)."""


def _check_consistent(t: np.ndarray, f: np.ndarray, df: np.ndarray, key: str, kind: str) -> None:
    """Warn where the samples of ``df`` are not the derivative of those of ``f``.

    By the trapezoidal rule, ``f[i+1] - f[i] = h (df[i] + df[i+1]) / 2`` up to
    ``h^3/12`` times the largest second derivative of ``df``: for a smooth
    trajectory sampled finely the mismatch is a small fraction (about
    ``(w h)^2 / 12`` at frequency ``w``) of ``h max|df|``; a derivative of the
    wrong sign or a jump makes it of order 1.
    """
    h = np.diff(t).reshape((-1,) + (1,) * (f.ndim - 1))
    gap = np.abs(np.diff(f, axis=0) - 0.5 * h * (df[1:] + df[:-1]))
    size = np.max(h * 0.5 * (np.abs(df[1:]) + np.abs(df[:-1])), axis=0)
    size = np.maximum(size, np.max(np.abs(f), axis=0) * 1e-12 + 1e-300)
    ratio = np.atleast_1d(np.max(gap, axis=0) / size)
    worst = int(np.argmax(ratio))
    if ratio[worst] > INCONSISTENT:
        comp = f"[{worst}]" if f.ndim > 1 else ""
        i = int(np.argmax(gap[:, worst] if f.ndim > 1 else gap))
        warnings.warn(
            f"{kind}'s {key}{comp} is not the derivative of the output below it (mismatch "
            f"{ratio[worst]:.2g} of its size, largest near t = {t[i]:.4g} s): the flat outputs "
            "are inconsistent, or jump, or the spacing is too coarse; the table follows the "
            "samples as given (z in quadblf's z-down frame)",
            RuntimeWarning,
            stacklevel=3,
        )


def sampled_reference(
    trajectory: Any, *, t_end: float | None = None, spacing: float = 0.02
) -> Tabulated:
    """A RotorPy trajectory sampled into a :class:`~quadblf.references.Tabulated`
    reference (what :func:`reference_from_rotorpy` does for the trajectories it
    has no closed form for; same arguments)."""
    spacing = check_positive("spacing", spacing, "s")
    keys = np.asarray(getattr(trajectory, "t_keyframes", []), dtype=float).ravel()
    if t_end is None:
        if keys.size < 2 or not np.all(np.isfinite(keys)):
            raise ConfigError(
                "t_end",
                None,
                f"the end time (s) of the samples of a {type(trajectory).__name__} "
                "(only a minimum-snap trajectory gives its own)",
            )
        t_end = float(keys[-1])
    t_end = check_positive("t_end", t_end, "s")
    n = max(1, math.ceil(t_end / spacing - 1e-9))
    t = np.union1d(np.linspace(0.0, t_end, n + 1), keys[(keys > 0.0) & (keys < t_end)])
    t = t[np.r_[True, np.diff(t) > 1e-9 * spacing]]  # a keyframe on the grid, once
    rows = np.array([reference_vector(trajectory.update(float(ti))) for ti in t])
    d = [rows[:, [L.REF_X + m, L.REF_Y + m, L.REF_Z + m]] for m in range(5)]
    yaw = np.unwrap(rows[:, L.REF_PSI])
    yaws = [yaw, rows[:, L.REF_PSI + 1], rows[:, L.REF_PSI + 2]]
    for chain, names in ((d, _FLAT_KEYS), (yaws, ("yaw", "yaw_dot", "yaw_ddot"))):
        for m in range(1, len(chain)):
            _check_consistent(t, chain[m - 1], chain[m], names[m], type(trajectory).__name__)
    return Tabulated.from_samples(
        t,
        d[0],
        velocity=d[1],
        acceleration=d[2],
        jerk=d[3],
        snap=d[4],
        yaw=yaw,
        yaw_rate=rows[:, L.REF_PSI + 1],
        yaw_acceleration=rows[:, L.REF_PSI + 2],
    )


# ---------------------------------------------------------------------------
# controllers
# ---------------------------------------------------------------------------


class ControllerStopped(RuntimeError):
    """A controller's law reported that it cannot go on (RotorPy has no status for it).

    Attributes
    ----------
    status : Status
        ``BARRIER_LEFT`` (an error reached its barrier) or ``NONFINITE``.
    t : float
        Time of the sample (s).
    quantity : str
        The axis (``phi`` .. ``y``) or command (``U1`` .. ``U4``).
    value : float
        The offending error or command.
    """

    def __init__(self, status: Status, t: float, quantity: str, value: float) -> None:
        self.status = status
        self.t = t
        self.quantity = quantity
        self.value = value
        if status is Status.BARRIER_LEFT:
            what = f"the {quantity} error {value:.6g} reached its barrier"
        else:
            what = f"{quantity} became non-finite ({value})"
        super().__init__(f"{what} at t = {t:.6g} s")


def _derivative_slots(n: int, chains: tuple[tuple[int, int], ...]) -> np.ndarray:
    """For each slot, the slot holding its time derivative (-1: none), from
    ``(first slot, length)`` chains of successive derivatives."""
    d = np.full(n, -1)
    for first, length in chains:
        for k in range(first, first + length - 1):
            d[k] = k + 1
    return d


# paper state: (phi, rate), (theta, rate), ...; reference: position and its four
# derivatives per axis, yaw and two, roll and pitch references and two each
_STATE_DERIVATIVE_SLOT = _derivative_slots(L.NX, tuple((i, 2) for i in range(0, L.NX, 2)))
_REF_DERIVATIVE_SLOT = _derivative_slots(
    L.NREF,
    ((L.REF_X, 5), (L.REF_Y, 5), (L.REF_Z, 5), (L.REF_PSI, 3), (L.REF_ATT, 3), (L.REF_ATT + 3, 3)),
)


def _hermite(a: np.ndarray, b: np.ndarray, s: float, span: float, dslot: np.ndarray) -> np.ndarray:
    """Between two samples ``a`` (s = 0) and ``b`` (s = 1) ``span`` seconds apart: cubic
    Hermite for each slot whose derivative is another slot, linear for the others."""
    h00 = (1.0 + 2.0 * s) * (1.0 - s) ** 2
    h10 = s * (1.0 - s) ** 2
    h01 = s * s * (3.0 - 2.0 * s)
    h11 = s * s * (s - 1.0)
    out = (1.0 - s) * a + s * b
    has = dslot >= 0
    j = dslot[has]
    out[has] = h00 * a[has] + h01 * b[has] + span * (h10 * a[j] + h11 * b[j])
    return out


class RotorPyController:
    """A registered quadblf controller as a RotorPy controller.

    ``update(t, state, flat_output)`` converts RotorPy's state to the paper
    form, evaluates the controller's compiled law (the same function
    :func:`quadblf.simulate` calls) at the sample and returns the command.
    The controller's own states (command filter, adaptive estimates, PID
    integrators) are integrated here as :func:`quadblf.simulate` integrates
    them: from one ``update`` to the next by RK4 steps of at most ``dt``, the
    first stage from the sample's law, the others with the held command and
    held commanded attitude, and the controller's state constraint after each
    step. RotorPy reveals the plant only at the samples, so for controllers
    whose states depend on the plant between samples (adaptive, PID) the RK4
    stages see the state and reference interpolated between the two samples
    (cubic Hermite for each angle, position and reference slot from its own
    and its derivative's values, linear for the rates, the reference's top
    derivatives and the rotor imbalance), where quadblf's own run uses its RK4
    stage states; ``docs/validation.md`` gives the difference this makes.

    Parameters
    ----------
    controller : Controller
        An instance of a registered controller class.
    vehicle : VehicleParams
        The vehicle the controller's model uses when its ``nominal`` is None.
    command : {"motor_speeds", "ctbm"}
        Use RotorPy's ``cmd_motor_speeds`` abstraction (rotor speeds from
        quadblf's inverse of eq. (3), clipped to the vehicle's limits) or
        ``cmd_ctbm`` (collective thrust ``U1`` and body moments ``U2..U4``,
        allocated by RotorPy). The Multirotor must use the same abstraction.
    reference : Reference, optional
        If given, the law follows this quadblf reference (evaluated exactly at
        every stage) and ``flat_output`` is ignored; otherwise the flat output
        RotorPy passes (z up) is the reference.
    dt : float
        Largest step (s) of the controller-state integration. Default 1e-3,
        quadblf's default RK4 step.

    Attributes
    ----------
    xc : (n_states,) array
        The controller's states after the last update.
    diagnostics : dict
        The diagnostics of the last sample (desired angles, Lyapunov value, ...).
    saturation_mask : int
        Bits of the rotors whose last commanded speed lay outside the limits.
    """

    def __init__(
        self,
        controller: Controller,
        *,
        vehicle: VehicleParams = MAMBO,
        command: Literal["motor_speeds", "ctbm"] = "motor_speeds",
        reference: Reference | None = None,
        dt: float = 1e-3,
    ) -> None:
        cls = check_registered(controller)
        if not isinstance(vehicle, VehicleParams):
            raise ConfigError("vehicle", vehicle, "a VehicleParams (e.g. MAMBO)")
        if command not in ("motor_speeds", "ctbm"):
            raise ConfigError("command", command, "'motor_speeds' or 'ctbm'")
        if reference is not None and not isinstance(reference, Reference):
            raise ConfigError("reference", reference, "a quadblf Reference or None")
        self.controller = controller
        self.vehicle = vehicle
        self.command = command
        self.reference = reference
        self.dt = check_positive("dt", dt, "s")
        self._kernels = cls.kernels()
        self._C = controller.pack(vehicle)
        self._P = pack_plant(vehicle, PlantSettings(rotor_saturation=True))
        self._R = reference.pack() if reference is not None else None
        self._sample = reference_sampler(reference) if reference is not None else None
        self._needs_plant = bool(controller.states_need_plant)
        self.reset()

    def reset(self) -> None:
        """Forget the run: the next ``update`` starts one (controller states initialised)."""
        n = self.controller.n_states
        self.xc = np.zeros(n)
        self._xcdot = np.zeros(max(n, 1))
        self._diag = np.zeros(L.ND)
        self._u_cmd = np.zeros(4)
        self._t: float | None = None
        self._x = np.zeros(L.NX)
        self._r = np.zeros(L.NREF)
        self._wr = 0.0
        self.diagnostics: dict[str, float] = {}
        self.saturation_mask = 0

    # -- helpers -------------------------------------------------------------
    def _reference_at(self, t: float, flat_output: Mapping[str, Any] | None) -> np.ndarray:
        r = np.empty(L.NREF)
        if self._R is not None and self._sample is not None:
            self._sample(self._R, float(t), r)
            return r
        assert flat_output is not None
        return reference_vector(flat_output)

    def _eval(
        self, t: float, x: np.ndarray, xc: np.ndarray, r: np.ndarray, wr: float, at_sample: bool
    ) -> tuple[np.ndarray, np.ndarray, int, int, float]:
        u = np.zeros(4)
        xcdot = np.zeros(max(xc.size, 1))
        code, axis, value = self._kernels.eval(
            self._C,
            float(t),
            x,
            xc if xc.size else np.zeros(1),
            r,
            float(wr),
            self._u_cmd,
            at_sample,
            u,
            xcdot,
            self._diag,
        )
        return u, xcdot, int(code), int(axis), float(value)

    def _start(self, t: float, x: np.ndarray, r: np.ndarray) -> None:
        # as quadblf.control.dispatch.controller_start: the command filter starts at the
        # first commanded roll and pitch with zero rates
        nf = self.controller.n_filter_states
        self.xc = np.concatenate(
            [np.zeros(nf), self.controller.extra_initial_state(self.vehicle)]
        ).astype(float)
        if nf:
            self._diag[:] = 0.0
            self._eval(t, x, self.xc, r, 0.0, True)
            self.xc[L.XC_PHI_F] = self._diag[L.D_PHI_C]
            self.xc[L.XC_THETA_F] = self._diag[L.D_THETA_C]
        self._diag[:] = 0.0
        self._u_cmd[:] = 0.0

    def _advance(self, t: float, x: np.ndarray, r: np.ndarray, wr: float) -> None:
        """Integrate the controller states from the last sample to ``t`` (RK4)."""
        t0 = self._t
        assert t0 is not None
        span = t - t0
        n = self.xc.size
        if n == 0 or span <= 0.0:
            return
        steps = max(1, math.ceil(span / self.dt - 1e-9))
        h = span / steps
        x0, r0, wr0 = self._x, self._r, self._wr
        R = self._R
        sample = self._sample

        def stage(ts: float, xc: np.ndarray) -> np.ndarray:
            s = (ts - t0) / span
            if self._needs_plant:
                xs = _hermite(x0, x, s, span, _STATE_DERIVATIVE_SLOT)
                if R is not None and sample is not None:
                    rs = np.empty(L.NREF)
                    sample(R, ts, rs)
                else:
                    rs = _hermite(r0, r, s, span, _REF_DERIVATIVE_SLOT)
                ws = (1.0 - s) * wr0 + s * wr
            else:  # only the command filter runs; it reads neither
                xs, rs, ws = x0, r0, wr0
            return self._eval(ts, xs, xc, rs, ws, False)[1][:n]

        xc = self.xc
        for j in range(steps):
            tj = t0 + j * h
            c1 = self._xcdot[:n].copy() if j == 0 else stage(tj, xc)
            c2 = stage(tj + 0.5 * h, xc + 0.5 * h * c1)
            c3 = stage(tj + 0.5 * h, xc + 0.5 * h * c2)
            c4 = stage(tj + h, xc + h * c3)
            xc = xc + (h / 6.0) * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
            if not np.all(np.isfinite(xc)):
                bad = int(np.flatnonzero(~np.isfinite(xc))[0])
                raise ControllerStopped(
                    Status.NONFINITE, tj + h, self.controller.state_names()[bad], float(xc[bad])
                )
            self._kernels.constrain(self._C, xc)
        self.xc = xc

    # -- RotorPy's interface -------------------------------------------------
    def update(
        self, t: float, state: Mapping[str, Any], flat_output: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        """The command at time ``t`` for RotorPy's state and flat output.

        Returns
        -------
        dict
            ``cmd_motor_speeds`` (rad/s), ``cmd_motor_thrusts`` (N),
            ``cmd_thrust`` (N) and ``cmd_moment`` (N m, body z up), ``cmd_q``
            (the commanded attitude ``phi_c, theta_c, psi_d``), and zero
            ``cmd_w``, ``cmd_v`` (unused abstractions).

        Raises
        ------
        ControllerStopped
            If the law reports an error on its barrier or a non-finite command.
        ConfigError
            For a malformed state or flat output, or a time before the last one
            (call :meth:`reset` to start again).
        """
        t = float(t)
        if self._t is not None and t < self._t:
            raise ConfigError("t", t, f">= the last update's time {self._t} (reset() first)")
        x = rotorpy_to_paper_state(state, near=self._x if self._t is not None else None)
        if self._R is None and flat_output is None:
            raise ConfigError("flat_output", None, "RotorPy's flat output (or give reference=)")
        r = self._reference_at(t, flat_output)
        speeds = np.asarray(state.get("rotor_speeds", np.zeros(4)), dtype=float)
        wr = float(speeds[3] + speeds[1] - speeds[0] - speeds[2]) if speeds.shape == (4,) else 0.0
        if self._t is None:
            self._start(t, x, r)
        else:
            self._advance(t, x, r, wr)
        u, xcdot, code, axis, value = self._eval(t, x, self.xc, r, wr, True)
        if code == L.CODE_BARRIER:
            raise ControllerStopped(Status.BARRIER_LEFT, t, AXES[axis], value)
        for i in range(4):
            if not math.isfinite(u[i]):
                raise ControllerStopped(Status.NONFINITE, t, f"U{i + 1}", float(u[i]))
        self._xcdot = xcdot
        self._u_cmd = u.copy()
        self._t, self._x, self._r, self._wr = t, x, r, wr
        w = np.zeros(4)
        u_app = np.zeros(4)
        self.saturation_mask = int(actuate(self._u_cmd, self._P, w, u_app))
        names = self.controller.diagnostic_names()
        self.diagnostics = {n: float(self._diag[L.DIAG_NAMES.index(n)]) for n in names}
        thrust, moment = (u[0], u[1:].copy()) if self.command == "ctbm" else (u_app[0], u_app[1:])
        return {
            "cmd_motor_speeds": w,
            "cmd_motor_thrusts": self.vehicle.b * w * w,
            "cmd_thrust": float(thrust),
            "cmd_moment": np.array(moment, dtype=float),
            "cmd_q": euler_to_quaternion(
                self._diag[L.D_PHI_C], self._diag[L.D_THETA_C], r[L.REF_PSI]
            ),
            "cmd_w": np.zeros(3),
            "cmd_v": np.zeros(3),
        }

    def initial_rotor_speeds(
        self, t: float, state: Mapping[str, Any], flat_output: Mapping[str, Any] | None = None
    ) -> np.ndarray:
        """The rotor speeds the first ``update`` would command (no state is kept).

        quadblf starts its motor states at the first command; give RotorPy's
        initial state these speeds to start the same way.
        """
        probe = RotorPyController(
            self.controller,
            vehicle=self.vehicle,
            command=self.command,
            reference=self.reference,
            dt=self.dt,
        )
        return np.asarray(probe.update(t, state, flat_output)["cmd_motor_speeds"])
