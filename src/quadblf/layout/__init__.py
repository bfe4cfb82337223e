"""The public names of the slots of the kernels' vectors: state, reference, command.

A compiled law (``docs/controllers.md``) reads the state, the reference sample and
the nominal model, and writes its command, through these names rather than
integer indices; each is a module of integer constants, which numba compiles to
the same code as the index itself::

    from quadblf.layout import command, nominal, reference, state

    phi = x[state.phi]                      # roll (rad)
    z_ddot_d = r[reference.z_ddot]          # desired vertical acceleration (m/s^2)
    m = C[nominal.m]                        # the law's nominal mass (kg)
    u_out[command.U1] = m * (g - v) / c     # heave force (N)

* :mod:`.state` — the paper-form state of eq. (4), 12 entries;
* :mod:`.reference` — the reference sample, 24 entries (position with four
  derivatives per axis, yaw with two, the attitude references);
* :mod:`.command` — ``[U1, U2, U3, U4]``;
* :mod:`.nominal` — the nominal vehicle model in the controller vector;
* :mod:`.diagnostics` — the diagnostics a law may write (desired angles,
  Lyapunov values, margins, guards);
* :mod:`.controller` — the controller vector's shared slots, where a
  controller's own values start, and the codes a law returns.

May import: nothing of quadblf's (it is the foundation every layer reads).
"""

from . import command, controller, diagnostics, nominal, reference, state

__all__ = ["state", "reference", "command", "nominal", "diagnostics", "controller"]
