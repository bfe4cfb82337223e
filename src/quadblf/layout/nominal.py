"""The nominal vehicle model in the controller vector ``C``: ``C[nominal.m]`` ... ``C[nominal.Jr]``.

What the law believes about the vehicle (``Controller.nominal``; the simulated
plant may differ): mass (kg), inertias (kg m^2), gravity (m/s^2), arm length (m)
and rotor inertia (kg m^2) of Table I. These are slots of ``C`` itself.
"""

FIRST = 7
"""Slot of the first nominal value in ``C``."""

m = FIRST + 0
Ix = FIRST + 1
Iy = FIRST + 2
Iz = FIRST + 3
g = FIRST + 4
l = FIRST + 5  # the paper's arm length
Jr = FIRST + 6

N = 7
"""Nominal values."""

NAMES = ("m", "Ix", "Iy", "Iz", "g", "l", "Jr")
"""The names in slot order (``VehicleParams`` fields)."""
assert all(globals()[n] == FIRST + k for k, n in enumerate(NAMES))
