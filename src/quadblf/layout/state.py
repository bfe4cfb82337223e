"""The paper-form state ``x`` of eq. (4): ``x[state.phi]`` ... ``x[state.y_dot]``.

Angles in rad, rates in rad/s, positions in m, the paper's z pointing down. A law
sees Euler-angle rates also with the rigid-body plant.
"""

from ._slots import slot_names

phi = 0  # roll (rad)
phi_dot = 1
theta = 2  # pitch (rad)
theta_dot = 3
psi = 4  # yaw (rad)
psi_dot = 5
z = 6  # height, positive down (m)
z_dot = 7
x = 8  # (m)
x_dot = 9
y = 10  # (m)
y_dot = 11

N = 12
"""Entries of the state."""

NAMES = slot_names(globals(), N)
"""The names in slot order (the columns of a result's state)."""
