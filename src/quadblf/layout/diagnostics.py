"""The diagnostics a law may write: ``diag[diagnostics.phi_d]`` ... ``diag[diagnostics.sphi_c]``.

Commanded and desired attitude (rad, with the desired angles' two derivatives),
the Lyapunov values, the guards (1.0 when active) and the BLF's margins. A
controller lists the ones it writes in ``diagnostic_names()``; a result carries
them by name.
"""

from ._slots import slot_names

phi_c = 0  # commanded roll, the command filter's input (rad)
theta_c = 1
phi_d = 2  # desired roll, the filter's output (rad)
phi_d_dot = 3
phi_d_ddot = 4
theta_d = 5
theta_d_dot = 6
theta_d_ddot = 7
V_att = 8  # attitude Lyapunov value
V_pos = 9  # position Lyapunov value
thrust_guard = 10  # 1.0 when the floor on U1 acted
tilt_limited = 11  # 1.0 when the tilt-command limit acted
V1 = 12
V2 = 13  # the BLF's barrier Lyapunov value
margin_phi = 14  # 1 - |e| / bound of each axis (BLF)
margin_theta = 15
margin_psi = 16
margin_z = 17
margin_x = 18
margin_y = 19
cphi_c_stheta_c = 20  # c(phi_c) s(theta_c) of the held commanded attitude (internal)
sphi_c = 21  # s(phi_c) (internal)

N = 22
"""Entries of the diagnostics."""

NAMES = slot_names(globals(), N)
"""The names in slot order."""
