"""Your own controller, in your own file, run by quadblf like a built-in one.

A controller is two things: a compiled law (a numba function with the
signature below) and a small frozen dataclass that declares it. Registering
the class (``@register``) is all it takes for ``simulate``, ``simulate_batch``,
sweeps (``[sweep] plugins = ["examples/custom_controller.py"]``) and the CLI
(``quadblf --plugin examples/custom_controller.py simulate --controller
pd_hover``) to run it.

This one is a small-angle cascaded PD (a textbook design, not tuned for
anything in particular): desired accelerations from PD position loops with
the reference's acceleration as feed-forward, the thrust from the vertical
one (gravity compensated, z points down), roll and pitch commands from the
horizontal ones rotated into the yaw frame, PD attitude loops.

Run it::

    python examples/custom_controller.py            # 30-s circle, compared with backstepping
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np

from quadblf import PlantSettings, SimSettings, simulate
from quadblf.control import Backstepping, Controller, Gains, law, register
from quadblf.layout import command, controller, diagnostics, nominal, reference, state
from quadblf.references import Circle
from quadblf.sim.batch import Run, simulate_batch

# where the gains sit in the controller vector C (from the first slot of a controller's own)
G_KP_XY, G_KD_XY, G_KP_Z, G_KD_Z, G_KP_ATT, G_KD_ATT, G_KP_YAW, G_KD_YAW = range(
    controller.EXTRA, controller.EXTRA + 8
)


@law
def pd_hover_eval(C, t, x, xc, r, wr, u_held, at_sample, u_out, xcdot, diag):
    """The law: ``u_out = [U1, U2, U3, U4]`` from the state ``x`` and the reference ``r``.

    ``C``: controller vector (``C[nominal.m]``: the law's nominal mass, ...);
    ``t``: time (s); ``x``: paper-form state (``x[state.phi]`` ...
    ``x[state.y_dot]``, z down); ``xc``/``xcdot``: the controller's own states
    and their derivatives (none here); ``r``: reference sample
    (``r[reference.x_ddot]``: the desired x acceleration); ``wr``: rotor-speed
    imbalance; ``u_held``: the command held since the last sample;
    ``at_sample``: True when the command is due; ``diag``: diagnostics
    (``diag[diagnostics.phi_d]`` ...). Returns ``(code, axis, value)``.
    """
    if not at_sample:  # no states: nothing to do between samples
        return controller.OK, -1, 0.0
    m, g = C[nominal.m], C[nominal.g]
    ix, iy, iz = C[nominal.Ix], C[nominal.Iy], C[nominal.Iz]
    phi, theta, psi = x[state.phi], x[state.theta], x[state.psi]
    # desired accelerations: PD on the position errors, the reference's acceleration ahead
    ax = (
        r[reference.x_ddot]
        + C[G_KP_XY] * (r[reference.x] - x[state.x])
        + C[G_KD_XY] * (r[reference.x_dot] - x[state.x_dot])
    )
    ay = (
        r[reference.y_ddot]
        + C[G_KP_XY] * (r[reference.y] - x[state.y])
        + C[G_KD_XY] * (r[reference.y_dot] - x[state.y_dot])
    )
    az = (
        r[reference.z_ddot]
        + C[G_KP_Z] * (r[reference.z] - x[state.z])
        + C[G_KD_Z] * (r[reference.z_dot] - x[state.z_dot])
    )
    u1 = max(m * (g - az) / (math.cos(phi) * math.cos(theta)), 0.0)
    # x'' = (U1/m)(theta c(psi) + phi s(psi)), y'' = (U1/m)(theta s(psi) - phi c(psi)) near hover
    s = m / max(u1, 1e-3)
    lim = C[controller.max_tilt]
    theta_d = min(max(s * (ax * math.cos(psi) + ay * math.sin(psi)), -lim), lim)
    phi_d = min(max(s * (ax * math.sin(psi) - ay * math.cos(psi)), -lim), lim)
    u_out[command.U1] = u1
    u_out[command.U2] = ix * (C[G_KP_ATT] * (phi_d - phi) - C[G_KD_ATT] * x[state.phi_dot])
    u_out[command.U3] = iy * (C[G_KP_ATT] * (theta_d - theta) - C[G_KD_ATT] * x[state.theta_dot])
    u_out[command.U4] = iz * (
        C[G_KP_YAW] * (r[reference.psi] - psi)
        + C[G_KD_YAW] * (r[reference.psi_dot] - x[state.psi_dot])
    )
    diag[diagnostics.phi_c] = phi_d
    diag[diagnostics.theta_c] = theta_d
    diag[diagnostics.phi_d] = phi_d
    diag[diagnostics.theta_d] = theta_d
    return controller.OK, -1, 0.0


@dataclass(frozen=True)
class PDGains(Gains):
    """Position loops at 1 rad/s-ish, attitude ten times faster (critically damped pairs)."""

    kp_xy: float = 4.0
    kd_xy: float = 4.0
    kp_z: float = 4.0
    kd_z: float = 4.0
    kp_att: float = 400.0
    kd_att: float = 40.0
    kp_yaw: float = 16.0
    kd_yaw: float = 8.0


@register
@dataclass(frozen=True, kw_only=True)
class PDHover(Controller):
    """Small-angle cascaded PD (an example of a user controller)."""

    name = "pd_hover"
    law = staticmethod(pd_hover_eval)
    uses_command_filter = False  # its own attitude commands; no command-filter states
    presets = {"default": PDGains()}
    default_preset = "default"
    reference = "examples/custom_controller.py"
    gains: PDGains = field(default_factory=PDGains)

    def _pack_extra(self, C: np.ndarray, vehicle) -> None:
        C[G_KP_XY : G_KP_XY + 8] = self.gains.as_array()

    def diagnostic_names(self) -> tuple[str, ...]:
        return ("phi_c", "theta_c", "phi_d", "theta_d")


def main(duration: float = 30.0) -> dict[str, float]:
    """Fly the circle with rotor limits, alone and in a batch beside backstepping."""
    plant = PlantSettings(rotor_saturation=True)
    settings = SimSettings(duration=duration)
    res = simulate(PDHover(), Circle(), plant=plant, settings=settings)
    batch = simulate_batch(
        [Run(PDHover(), Circle(), plant=plant), Run(Backstepping(), Circle(), plant=plant)],
        settings=settings,
        record=[0],
    )
    out = {}
    for i, name in enumerate(("pd_hover", "backstepping")):
        m = batch.metrics(i)
        out[name] = m["rmse"]["x"]
        print(f"{name:>12}: {m['status']}, RMSE x {m['rmse']['x']:.4f} m, y {m['rmse']['y']:.4f} m")
    assert np.array_equal(batch.result(0).x, res.x)  # a batch gives the single runs bit for bit
    return out


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 30.0)
