"""Golden values of the paper's three controllers, recorded from the code before the
controller registry (commit bbe6597) and checked bit for bit by
``tests/test_golden_controllers.py``.

Regenerate (only when a change of results is intended and explained)::

    python tests/golden/controllers.py > tests/golden/controllers.json

Each scenario records the SHA-256 of every recorded signal of a run (the raw
float64 bytes of time, state, reference, commands, rotor speeds, diagnostics
and controller states) and a few metrics written with ``repr`` (all digits).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np

from quadblf import MAMBO, Backstepping, PlantSettings, SimSettings, simulate
from quadblf.control import BLF, BLF_MAMBO_GAINS, MAMBO_LIMITS_GAINS, Adaptive
from quadblf.references import Circle, Helix, PaperTrajectory
from quadblf.sim.batch import Run, simulate_batch

SHORT = SimSettings(duration=6.0)

# wind_series(6.0, mean_speed=2.0, direction=0.5, turbulence=True, seed=3), as made when
# the golden values were recorded. The Dryden filter's discretisation (scipy.linalg.expm,
# solve_discrete_lyapunov) runs on OpenBLAS, whose kernels differ in the last bit between
# CPUs (OPENBLAS_CORETYPE=Haswell against SkylakeX: 2.8e-17 m/s here), which would change
# this scenario's digest through its input alone: the input is kept, so that the digest
# checks the simulator. tests/test_wind.py checks the generator.
WIND = np.load(Path(__file__).with_name("wind_mean2_turbulent_seed3.npy"))


ORIGIN = np.zeros(12)


def scenarios() -> dict:
    """Name -> keyword arguments of :func:`quadblf.simulate`."""
    sat = PlantSettings(rotor_saturation=True)
    rb = PlantSettings(model="rigid_body", rotor_saturation=True, motor_time_constant=0.02)
    noisy = PlantSettings(
        rotor_saturation=True, drag_area=0.01, noise_std=[1e-3] * 12, noise_seed=7
    )
    mism = MAMBO.with_errors(m=0.2, Ix=-0.1)
    return {
        "backstepping_paper": dict(controller=Backstepping(), settings=SHORT),
        "adaptive_paper": dict(controller=Adaptive(gains="paper"), settings=SHORT),
        "blf_paper": dict(controller=BLF(gains="paper"), settings=SHORT),
        "backstepping_circle_sat": dict(
            controller=Backstepping(),
            reference=Circle(),
            plant=sat,
            settings=SHORT,
            x0=ORIGIN,  # stored from the origin, before simulate() started on the reference
        ),
        "adaptive_limits_mismatch": dict(
            controller=Adaptive(gains=MAMBO_LIMITS_GAINS, nominal=MAMBO),
            vehicle=mism,
            plant=sat,
            settings=SHORT,
        ),
        "blf_mambo_sat_200hz": dict(
            controller=BLF(gains=BLF_MAMBO_GAINS),
            plant=sat,
            settings=SimSettings(duration=6.0, controller_rate=200.0),
        ),
        "backstepping_rigid_lag_helix": dict(
            controller=Backstepping(), reference=Helix(), plant=rb, settings=SHORT, x0=ORIGIN
        ),
        "adaptive_limits_noise_wind": dict(
            controller=Adaptive(gains=MAMBO_LIMITS_GAINS),
            plant=noisy,
            settings=SHORT,
            wind=WIND,
        ),
        "blf_mambo_noise": dict(controller=BLF(gains=BLF_MAMBO_GAINS), plant=noisy, settings=SHORT),
    }


def digest(res) -> dict:
    h = hashlib.sha256()
    for a in (
        res.t,
        res.x,
        res.reference,
        res.u,
        res.u_applied,
        res.rotor_speeds,
        res.controller_states,
    ):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    for name in sorted(res.diagnostics):
        h.update(name.encode())
        h.update(np.ascontiguousarray(res.diagnostics[name]).tobytes())
    m = res.metrics()
    return {
        "sha256": h.hexdigest(),
        "status": res.status.value,
        "t_end": repr(res.t_end),
        "n": int(res.t.size),
        "rmse_x": repr(float(m["rmse"]["x"])),
        "rmse_z": repr(float(m["rmse"]["z"])),
        "x_final": repr(float(res.x[-1, 8])),
    }


def batch_digest() -> dict:
    runs = [
        Run(Backstepping(), reference=PaperTrajectory()),
        Run(Adaptive(gains=MAMBO_LIMITS_GAINS), plant=PlantSettings(rotor_saturation=True)),
        Run(BLF(gains=BLF_MAMBO_GAINS), plant=PlantSettings(rotor_saturation=True)),
        Run(Backstepping(nominal=MAMBO), vehicle=MAMBO.with_errors(m=-0.2)),
    ]
    out = simulate_batch(runs, settings=SHORT)
    v = np.where(np.isnan(out.values), -math.inf, out.values)
    return {"sha256": hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()}


def main() -> None:
    data = {name: digest(simulate(**kw)) for name, kw in scenarios().items()}
    data["batch_metrics"] = batch_digest()
    json.dump(data, sys.stdout, indent=1, sort_keys=True)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
