"""The reference sample ``r`` a law receives: ``r[reference.x]`` ... ``r[reference.theta_r_ddot]``.

Desired position with four derivatives per axis (m, m/s, ...), desired yaw with
two (rad, rad/s, rad/s^2), and the attitude references ``phi_r``, ``theta_r`` with
two derivatives each (used when the attitude reference comes from the reference
itself, ``OuterLoopSettings.attitude_source = "reference"``).
"""

from ._slots import slot_names

x = 0
x_dot = 1
x_ddot = 2
x_dddot = 3
x_ddddot = 4
y = 5
y_dot = 6
y_ddot = 7
y_dddot = 8
y_ddddot = 9
z = 10
z_dot = 11
z_ddot = 12
z_dddot = 13
z_ddddot = 14
psi = 15
psi_dot = 16
psi_ddot = 17
phi_r = 18
phi_r_dot = 19
phi_r_ddot = 20
theta_r = 21
theta_r_dot = 22
theta_r_ddot = 23

N = 24
"""Entries of the reference sample."""

NAMES = slot_names(globals(), N)
"""The names in slot order."""
