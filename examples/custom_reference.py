"""Your own reference, in your own file, flown by quadblf like a built-in one.

A reference is two things: a compiled ``eval(p, t, r)`` that writes the
reference sample ``r`` at time ``t`` from the parameter vector ``p``, and a
small frozen dataclass of its parameters that declares it. Registering the
class (``@register``) is all it takes for ``simulate``, ``simulate_batch``,
configuration files (``[reference] type = "lissajous"``), sweeps
(``[sweep] plugins = ["examples/custom_reference.py"]``), the environments and
the CLI (``quadblf --plugin examples/custom_reference.py simulate
--trajectory lissajous``) to fly it.

This one is a Lissajous curve in space: each axis a sinusoid of its own
amplitude and frequency about a centre, the yaw turning at a constant rate.

Run it::

    python examples/custom_reference.py            # 20 s with SE(3), alone and in a batch
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from quadblf import SE3, PlantSettings, SimSettings, simulate
from quadblf.references import YAW, Circle, Reference, Vec3, X, Y, Z, kernel, register
from quadblf.sim.batch import Run, simulate_batch


@kernel
def sine_axis(r, k, centre, amplitude, omega, arg):
    """``r[k + m]``: the m-th derivative (m <= 4) of ``centre + amplitude sin(arg)``,
    ``d arg / dt = omega``."""
    s = math.sin(arg)
    c = math.cos(arg)
    r[k] = centre + amplitude * s
    r[k + 1] = amplitude * omega * c
    r[k + 2] = -amplitude * omega**2 * s
    r[k + 3] = -amplitude * omega**3 * c
    r[k + 4] = amplitude * omega**4 * s


@kernel
def lissajous_eval(p, t, r):
    """The sample at ``t`` (s). ``p`` is :meth:`Lissajous.parameters`: its fields in
    order, each point as three numbers (centre, amplitude, omega, phase, yaw, yaw_rate).

    ``r[X + k]``, ``r[Y + k]``, ``r[Z + k]``: the k-th derivatives of the position
    (k <= 4; m, z positive down); ``r[YAW + k]``: those of the yaw (k <= 2).
    """
    for i, slot in enumerate((X, Y, Z)):
        sine_axis(r, slot, p[i], p[3 + i], p[6 + i], p[6 + i] * t + p[9 + i])
    r[YAW] = p[12] + p[13] * t
    r[YAW + 1] = p[13]
    r[YAW + 2] = 0.0


@register
@dataclass(frozen=True)
class Lissajous(Reference):
    """A Lissajous curve in space: ``x = cx + ax sin(wx t + phx)``, likewise y and z.

    Parameters
    ----------
    center, amplitude : (3,) m
        ``(x, y, z)``, z positive down.
    omega : (3,) rad/s
    phase : (3,) rad
    yaw, yaw_rate : rad, rad/s
    """

    name = "lissajous"
    eval = staticmethod(lissajous_eval)
    center: Vec3 = (0.0, 0.0, 1.0)
    amplitude: Vec3 = (0.6, 0.4, 0.1)
    omega: Vec3 = (0.4, 0.8, 0.4)
    phase: Vec3 = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    yaw_rate: float = 0.0


def main(duration: float = 20.0) -> dict[str, float]:
    """Fly the curve with rotor limits, alone and in a batch beside a built-in circle."""
    plant = PlantSettings(rotor_saturation=True)
    settings = SimSettings(duration=duration)
    ref = Lissajous()
    res = simulate(SE3(), ref, plant=plant, settings=settings, x0=ref.start_state())
    batch = simulate_batch(
        [
            Run(SE3(), ref, plant=plant, x0=ref.start_state()),
            Run(SE3(), Circle(), plant=plant, x0=Circle().start_state()),
        ],
        settings=settings,
        record=[0],
    )
    out = {}
    for i, name in enumerate(("lissajous", "circle")):
        m = batch.metrics(i)
        out[name] = m["rmse"]["x"]
        print(f"{name:>10}: {m['status']}, RMSE x {m['rmse']['x']:.5f} m, y {m['rmse']['y']:.5f} m")
    assert np.array_equal(batch.result(0).x, res.x)  # a batch gives the single runs bit for bit
    return out


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0)
