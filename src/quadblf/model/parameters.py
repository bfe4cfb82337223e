"""Vehicle parameters of the Parrot Mambo (paper Table I plus the real rotor data).

The defaults are the paper's Table I for the rigid body. The rotor coefficients
``b`` and ``d`` are the *dimensional* Mambo values (see
``docs/paper-errata.md#rotor-coefficients``): the paper's Table I prints the
dimensionless ``Ct = 0.0107`` and ``Cq = 0.78264e-3`` with units ``N s^2``,
which would make hover need 3.8 rad/s per rotor.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

from .. import _layout as L
from ..errors import ConfigError, check_finite, check_positive

__all__ = ["VehicleParams", "MAMBO", "mambo_rotor_coefficients"]

# MathWorks asbQuadcopter vehicleVars.m (Parrot Mambo)
MAMBO_CT = 0.0107  # thrust coefficient, dimensionless
MAMBO_RHO = 1.184  # air density (kg/m^3)
MAMBO_ROTOR_RADIUS = 0.033  # (m)


def mambo_rotor_coefficients(
    ct: float = MAMBO_CT, rho: float = MAMBO_RHO, radius: float = MAMBO_ROTOR_RADIUS
) -> tuple[float, float]:
    """Dimensional thrust and torque coefficients from the dimensionless ones.

    Parameters
    ----------
    ct : float
        Dimensionless thrust coefficient (Mambo: 0.0107).
    rho : float
        Air density in kg/m^3.
    radius : float
        Rotor radius in m.

    Returns
    -------
    b, d : float
        ``b = Ct rho A r^2`` in N/(rad/s)^2 and ``d = Cq rho A r^3`` in
        N m/(rad/s)^2, with ``A = pi r^2`` and ``Cq = Ct sqrt(Ct/2)``.
    """
    area = math.pi * radius**2
    cq = ct * math.sqrt(ct / 2.0)
    return ct * rho * area * radius**2, cq * rho * area * radius**3


_B, _D = mambo_rotor_coefficients()


@dataclass(frozen=True)
class VehicleParams:
    """Rigid-body and rotor parameters of a quadrotor (SI units).

    Defaults are the Parrot Mambo of the paper's Table I, with dimensional
    rotor coefficients (docs/paper-errata.md#rotor-coefficients).

    Parameters
    ----------
    m : float
        Mass (kg). Table I: 0.063.
    Ix, Iy, Iz : float
        Principal moments of inertia (kg m^2). Table I: 58.2857e-6,
        71.9614e-6, 1e-4. The paper's ``Iy`` is kept for reproduction;
        MathWorks' Mambo model has ``Iy = 71.6914e-6`` (two digits swapped in
        the paper).
    g : float
        Gravitational acceleration (m/s^2). Table I: 9.81.
    l : float
        Arm length used in the mixer, eq. (3) (m). Table I: 0.0624.
    Jr : float
        Rotor inertia (kg m^2), gyroscopic term of eq. (2). Table I: 0.1021e-6.
    b : float
        Thrust coefficient, ``f_i = b w_i^2`` (N/(rad/s)^2). Mambo: 4.7200e-8.
    d : float
        Drag-torque coefficient (N m/(rad/s)^2). Mambo: 1.1393e-10.
    omega_min, omega_max : float
        Rotor speed limits (rad/s) used when rotor saturation is on. Mambo:
        372.0 and 2630.7 (``w^2 = 13840.8 cmd``, ``cmd`` in [10, 500]).

    Raises
    ------
    ConfigError
        If a value is non-finite or out of its physical range.
    """

    m: float = 0.063
    Ix: float = 58.2857e-6
    Iy: float = 71.9614e-6
    Iz: float = 1.0e-4
    g: float = 9.81
    l: float = 0.0624
    Jr: float = 0.1021e-6
    b: float = _B
    d: float = _D
    omega_min: float = 372.0
    omega_max: float = 2630.7

    _UNITS = {
        "m": "kg",
        "Ix": "kg m^2",
        "Iy": "kg m^2",
        "Iz": "kg m^2",
        "g": "m/s^2",
        "l": "m",
        "Jr": "kg m^2",
        "b": "N/(rad/s)^2",
        "d": "N m/(rad/s)^2",
        "omega_min": "rad/s",
        "omega_max": "rad/s",
    }

    def __post_init__(self) -> None:
        for f in fields(self):
            name = f.name
            value = getattr(self, name)
            field = f"vehicle.{name}"
            if name in ("Jr", "omega_min", "g"):
                v = check_positive(field, value, self._UNITS[name], allow_zero=True)
            else:
                v = check_positive(field, value, self._UNITS[name])
            object.__setattr__(self, name, v)
        if self.omega_min >= self.omega_max:
            raise ConfigError(
                "vehicle.omega_min", self.omega_min, f"< vehicle.omega_max = {self.omega_max}"
            )

    # derived quantities of eq. (4)
    @property
    def a1(self) -> float:
        """``(Iy - Iz) / Ix``."""
        return (self.Iy - self.Iz) / self.Ix

    @property
    def a3(self) -> float:
        """``-Jr / Ix``."""
        return -self.Jr / self.Ix

    @property
    def a4(self) -> float:
        """``(Iz - Ix) / Iy``."""
        return (self.Iz - self.Ix) / self.Iy

    @property
    def a6(self) -> float:
        """``Jr / Iy``."""
        return self.Jr / self.Iy

    @property
    def a7(self) -> float:
        """``(Ix - Iy) / Iz``."""
        return (self.Ix - self.Iy) / self.Iz

    @property
    def b1(self) -> float:
        """``1 / Ix``."""
        return 1.0 / self.Ix

    @property
    def b2(self) -> float:
        """``1 / Iy``."""
        return 1.0 / self.Iy

    @property
    def b3(self) -> float:
        """``1 / Iz``."""
        return 1.0 / self.Iz

    @property
    def b4(self) -> float:
        """``1 / m``."""
        return 1.0 / self.m

    @property
    def hover_thrust(self) -> float:
        """Heave force that balances gravity, ``m g`` (N)."""
        return self.m * self.g

    @property
    def hover_rotor_speed(self) -> float:
        """Rotor speed at hover, ``sqrt(m g / (4 b))`` (rad/s)."""
        return math.sqrt(self.m * self.g / (4.0 * self.b))

    @property
    def max_thrust(self) -> float:
        """Total thrust with every rotor at ``omega_max`` (N)."""
        return 4.0 * self.b * self.omega_max**2

    def with_errors(self, **relative: float) -> VehicleParams:
        """Return a copy with relative errors applied, e.g. ``with_errors(m=0.3)``.

        Parameters
        ----------
        **relative : float
            Field name to relative error; the new value is ``(1 + err) * value``.
        """
        changes: dict[str, float] = {}
        for name, err in relative.items():
            if name not in self._UNITS:
                raise ConfigError(f"vehicle.{name}", err, "a vehicle parameter name")
            e = check_finite(f"relative_error.{name}", err)
            if e <= -1.0:
                raise ConfigError(f"relative_error.{name}", err, "> -1")
            changes[name] = (1.0 + e) * getattr(self, name)
        return replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        """Plain dictionary of the fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, prefix: str = "vehicle") -> VehicleParams:
        """Build from a mapping, rejecting unknown keys with :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        for key in data:
            if key not in known:
                raise ConfigError(
                    f"{prefix}.{key}", data[key], "a key among " + ", ".join(sorted(known))
                )
        try:
            return cls(**data)
        except ConfigError as exc:  # __post_init__ says vehicle.*: name the table given
            if prefix == "vehicle" or not exc.field.startswith("vehicle."):
                raise
            raise ConfigError(
                prefix + exc.field[len("vehicle") :], exc.value, exc.allowed
            ) from None

    def pack_into(self, out: np.ndarray) -> None:
        """Write the rigid-body and rotor values into a plant vector (see ``_layout``)."""
        out[L.P_M] = self.m
        out[L.P_IX] = self.Ix
        out[L.P_IY] = self.Iy
        out[L.P_IZ] = self.Iz
        out[L.P_G] = self.g
        out[L.P_L] = self.l
        out[L.P_JR] = self.Jr
        out[L.P_B] = self.b
        out[L.P_D] = self.d
        out[L.P_WMIN] = self.omega_min
        out[L.P_WMAX] = self.omega_max

    def nominal_vector(self) -> np.ndarray:
        """The seven values (m, Ix, Iy, Iz, g, l, Jr) a controller's model uses."""
        return np.array([self.m, self.Ix, self.Iy, self.Iz, self.g, self.l, self.Jr])


MAMBO = VehicleParams()
"""The paper's Parrot Mambo (Table I, dimensional rotor coefficients)."""
