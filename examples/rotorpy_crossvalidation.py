"""Fly each registered controller in quadblf and in RotorPy and print how far apart they end up.

The measurements of docs/validation.md. Needs the rotorpy extra
(``pip install ".[rotorpy]"``); takes a few minutes (RotorPy's solver runs in
Python).

    python examples/rotorpy_crossvalidation.py [--duration 5] [--controllers backstepping,pid]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from rotorpy.environments import Environment
from rotorpy.trajectories.minsnap import MinSnap

from quadblf import SimSettings, simulate
from quadblf.bridges import rotorpy as B
from quadblf.control import registry
from quadblf.layout import state
from quadblf.model.dynamics import PlantSettings
from quadblf.model.parameters import MAMBO
from quadblf.references import Circle, PaperTrajectory

VEHICLE = replace(MAMBO, Jr=0.0)  # RotorPy has no rotor inertia
TAU = 0.01
RATE = 200.0
TIGHT = {"method": "RK45", "rtol": 1e-10, "atol": 1e-12}


def fly(
    name: str, reference, x0: np.ndarray, duration: float, integrator, traj=None
) -> tuple[float, float]:
    """Largest position (m) and roll/pitch (rad) difference over the run.

    RotorPy flies ``traj`` (default: the quadblf reference as a RotorPy trajectory)."""
    ctrl = registry.make(name)
    res = simulate(
        ctrl,
        reference,
        vehicle=VEHICLE,
        plant=PlantSettings(model="rigid_body", rotor_saturation=True, motor_time_constant=TAU),
        settings=SimSettings(duration=duration, dt=1e-3, controller_rate=RATE),
        x0=x0,
    )
    bridge = B.RotorPyController(ctrl, vehicle=VEHICLE)
    traj = traj or B.ReferenceTrajectory(reference)
    s0 = B.paper_to_rotorpy_state(x0)
    s0["rotor_speeds"] = bridge.initial_rotor_speeds(0.0, s0, traj.update(0.0))
    mr = B.make_multirotor(
        VEHICLE, motor_time_constant=TAU, initial_state=s0, integrator_kwargs=integrator
    )
    out = Environment(mr, bridge, traj, sim_rate=RATE).run(
        t_final=duration, terminate=False, plot=False
    )
    keep = out["time"] <= min(duration, res.t[-1]) + 1e-9
    t = out["time"][keep]
    k = np.round(t * 1000.0).astype(int)
    pos_q = np.stack([res.state("x")[k], res.state("y")[k], -res.state("z")[k]], axis=1)
    pos = np.linalg.norm(pos_q - out["state"]["x"][keep], axis=1).max()
    att = np.array([B.quaternion_to_euler(q) for q in out["state"]["q"][keep]])
    ang = np.abs(att[:, :2] - np.stack([res.state("phi")[k], res.state("theta")[k]], 1)).max()
    return float(pos), float(ang)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--controllers", default=",".join(registry.names()))
    args = ap.parse_args()
    circle = Circle(center=(0.0, 0.0, 1.0), radius=0.5, omega=1.0)
    x_circle = circle.start_state(0.0)
    # RotorPy's own minimum-snap trajectory in RotorPy; quadblf flies its table reference
    waypoints = np.array([[0, 0, 0], [1, 0, 0.5], [1, 1, 1], [0, 1, 0.5], [0, 0, 0]], float)
    minsnap = MinSnap(waypoints, v_avg=1.0, verbose=False)
    table = B.reference_from_rotorpy(minsnap)
    cases = [
        ("paper, jump at 3 s", PaperTrajectory(), np.zeros(state.N), None),
        (
            "paper, jump at 3.0025 s",
            PaperTrajectory(t_jump=3.0 + 0.5 / RATE),
            np.zeros(state.N),
            None,
        ),
        ("circle", circle, x_circle, None),
        ("minimum snap (table in quadblf)", table, table.start_state(0.0), minsnap),
    ]
    print("| controller | reference | RotorPy solver | position (m) | roll/pitch (rad) |")
    print("| --- | --- | --- | --- | --- |")
    for name in args.controllers.split(","):
        for label, ref, x0, traj in cases:
            solvers = [("RK45 rtol 1e-10", TIGHT)]
            if label != "paper, jump at 3 s":
                solvers.append(("RK45 default", None))
            for solver, kw in solvers:
                tic = time.perf_counter()
                duration = min(args.duration, 4.4) if traj is not None else args.duration
                pos, ang = fly(name, ref, x0, duration, kw, traj)
                print(
                    f"| {name} | {label} | {solver} | {pos:.2e} | {ang:.2e} |"
                    f" <!-- {time.perf_counter() - tic:.1f} s -->",
                    flush=True,
                )


if __name__ == "__main__":
    main()
