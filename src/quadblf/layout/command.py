"""The command a law writes: ``u_out[command.U1]`` ... ``u_out[command.U4]``.

``U1`` the heave force (N), ``U2``, ``U3``, ``U4`` the roll, pitch and yaw
torques (N m) of eq. (3).
"""

from ._slots import slot_names

U1 = 0
U2 = 1
U3 = 2
U4 = 3

N = 4
"""Entries of the command."""

NAMES = slot_names(globals(), N)
"""The names in slot order."""
