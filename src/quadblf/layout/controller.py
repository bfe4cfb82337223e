"""The shared slots of the controller vector ``C`` and the codes a law returns.

Every controller's ``C`` starts with the same settings (``C[controller.max_tilt]``,
``C[controller.u1_min]``, the nominal model of :mod:`quadblf.layout.nominal`); a
controller keeps its own values (gains, limits) from ``C[controller.EXTRA]`` on
(``Controller._pack_extra``). A law returns ``(code, axis, value)``:
``(controller.OK, -1, 0.0)``, or ``(controller.BARRIER, axis, error)`` when an
error reached its barrier (``axis`` in phi, theta, psi, z, x, y order).
"""

max_tilt = 4
"""Largest commanded tilt (rad) of the outer loop."""
u1_min = 5
"""Floor on U1 as the divisor of the position loop (N)."""

EXTRA = 32
"""First slot of a controller's own values."""
N = 96
"""Length of ``C``: a controller has ``C[EXTRA:N]`` for its own values."""

OK = 0
"""A law's code: the law is defined."""
BARRIER = 1
"""A law's code: an error reached its barrier (the run ends with ``barrier_left``)."""

LAW_ARGUMENTS = ("C", "t", "x", "xc", "r", "wr", "u_held", "at_sample", "u_out", "xcdot", "diag")
"""The arguments of every control law, in this order (``docs/controllers.md``): the
controller vector, time (s), the paper-form state, the controller's states, the
reference sample, the rotor-speed sum Omega_r, the held command, whether this is a
controller sample, and the outputs: the command ``[U1..U4]``, the controller states'
derivatives and the diagnostics. Stated once: the dispatcher's call, the compile
warm-up's argument types and the registration check follow it, and every law's
definition is checked against it (``tests/test_code_shape.py``)."""

LAW_SCALARS = {"t": "float", "wr": "float", "at_sample": "bool"}
"""The law arguments that are scalars (the others are 1-D float64 arrays)."""
