#!/usr/bin/env python3
"""Peer benchmark: RotorPy's own multirotor + SE3 controller on a circle.

Standalone on purpose: it runs in its own virtual environment / process (see
README.md beside this file) and imports nothing from quadblf.  It prints ONE
JSON line on stdout and nothing else; RotorPy's own chatter, if any, goes to
stderr.

Single drone (what matters): RotorPy's Crazyflie parameters
(``rotorpy.vehicles.crazyflie_params.quad_params``), ``Multirotor`` with its
defaults (aero on, ``cmd_motor_speeds``, scipy ``solve_ivp`` RK45 per step),
``SE3Control``, a horizontal circle (``CircularTraj`` where the installed
RotorPy still has it, else the identical planar ``ThreeDCircularTraj`` with
radius ``(r, r, 0)``), no wind, run through RotorPy's normal path
``Environment(..., sim_rate=1/dt).run(t_final=..., plot=False,
animate_bool=False, ...)`` with default IMU / mocap / null estimator.  Each
repeat builds fresh objects (not timed) and times only ``run()`` with
``time.perf_counter``.

``--batched`` additionally times RotorPy's torch batch path
(``BatchedMultirotor`` + ``BatchedSE3Control`` + ``BatchedThreeDCircularTraj``
through ``rotorpy.simulate.simulate_batch``) for ``--batch-drones`` drones with
``--batch-threads`` torch threads over a shorter horizon.

Exit status: 0 when a JSON line with ``"available": true`` or the
"not importable" line was printed; 1 when RotorPy imported but a run failed
(a JSON line with ``"available": false`` and the error is still printed).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import statistics
import sys
import time
import traceback

os.environ.setdefault("MPLBACKEND", "Agg")  # RotorPy imports matplotlib; never open a window.

# Circle: RotorPy's CircularTraj defaults (radius 1 m, 0.2 Hz, centre at origin).
CIRCLE_CENTER = (0.0, 0.0, 0.0)
CIRCLE_RADIUS = 1.0
CIRCLE_FREQ_HZ = 0.2


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def _quad_params():
    """RotorPy's default vehicle parameters: Crazyflie, else Hummingbird."""
    try:
        from rotorpy.vehicles.crazyflie_params import quad_params

        return quad_params, "rotorpy.vehicles.crazyflie_params"
    except ImportError:
        from rotorpy.vehicles.hummingbird_params import quad_params

        return quad_params, "rotorpy.vehicles.hummingbird_params"


def _hover_speed(qp) -> float:
    return math.sqrt(qp["mass"] * 9.81 / (qp["num_rotors"] * qp["k_eta"]))


def _circle_traj():
    """A fresh horizontal circle and the name of the class that made it."""
    import numpy as np
    from rotorpy.trajectories import circular_traj as ct

    if hasattr(ct, "CircularTraj"):  # RotorPy <= 2.x
        traj = ct.CircularTraj(
            center=np.array(CIRCLE_CENTER), radius=CIRCLE_RADIUS, freq=CIRCLE_FREQ_HZ
        )
        return traj, "CircularTraj"
    # RotorPy 3.x removed CircularTraj; ThreeDCircularTraj with a zero z radius
    # is exactly the old planar XY circle.
    traj = ct.ThreeDCircularTraj(
        center=np.array(CIRCLE_CENTER),
        radius=np.array([CIRCLE_RADIUS, CIRCLE_RADIUS, 0.0]),
        freq=np.array([CIRCLE_FREQ_HZ] * 3),
    )
    return traj, "ThreeDCircularTraj(radius=[r,r,0])"


def _initial_state(qp, traj):
    """On the circle's start point with its start velocity, level, rotors at hover speed."""
    import numpy as np

    flat0 = traj.update(0.0)
    return {
        "x": np.asarray(flat0["x"], dtype=float),
        "v": np.asarray(flat0["x_dot"], dtype=float),
        "q": np.array([0.0, 0.0, 0.0, 1.0]),
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.full(qp["num_rotors"], _hover_speed(qp)),
    }


def run_single(sim_time: float, dt: float, seed: int):
    """One RotorPy simulation; returns (wall seconds, summary dict)."""
    import numpy as np
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.environments import Environment
    from rotorpy.vehicles.multirotor import Multirotor
    from rotorpy.wind.default_winds import NoWind

    qp, _ = _quad_params()
    traj, traj_name = _circle_traj()
    vehicle = Multirotor(qp, initial_state=_initial_state(qp, traj))
    env = Environment(
        vehicle=vehicle,
        controller=SE3Control(qp),
        trajectory=traj,
        wind_profile=NoWind(),
        sim_rate=round(1.0 / dt),
    )
    np.random.seed(seed)  # noqa: NPY002  (RotorPy draws from NumPy's global RNG)
    with contextlib.redirect_stdout(sys.stderr):
        t0 = time.perf_counter()
        result = env.run(
            t_final=sim_time,
            use_mocap=False,
            terminate=False,
            plot=False,
            plot_mocap=False,
            plot_estimator=False,
            plot_imu=False,
            animate_bool=False,
            animate_wind=False,
            verbose=False,
            fname=None,
        )
        wall = time.perf_counter() - t0
    t = result["time"]
    err = np.linalg.norm(result["state"]["x"] - result["flat"]["x"], axis=1)
    return wall, {
        "steps_executed": int(len(t) - 1),
        "t_end_s": float(t[-1]),
        "exit": getattr(result["exit"], "name", str(result["exit"])),
        "pos_err_rms_m": float(np.sqrt(np.mean(err**2))),
        "pos_err_max_m": float(np.max(err)),
        "trajectory": traj_name,
    }


class _SharedClockTraj:
    """Hands a batched trajectory one scalar time.

    ``simulate_batch`` passes a numpy array of per-drone times, which
    ``BatchedThreeDCircularTraj.update`` (RotorPy 3.0.0) cannot take: its yaw
    line multiplies a numpy array by a torch tensor and raises TypeError.  All
    drones here start together, so the times are equal and the scalar is exact.
    """

    def __init__(self, inner):
        self._inner = inner

    def update(self, t):
        import numpy as np

        t = np.asarray(t, dtype=float)
        if t.ndim and not np.all(t == t.flat[0]):
            raise ValueError("drones with different clocks are not supported here")
        return self._inner.update(float(t.flat[0]) if t.ndim else float(t))

    def __getattr__(self, name):
        return getattr(self._inner, name)


def run_batched(
    n_drones: int, sim_time: float, dt: float, threads: int, integrator: str, seed: int
) -> dict:
    """RotorPy's torch batch path; returns a dict for the "batched" key."""
    try:
        import roma  # noqa: F401
        import torch
        import torchdiffeq  # noqa: F401  (BatchedMultirotor integrates with it)
    except ImportError as exc:
        return {"available": False, "reason": f"batched extras not importable: {exc}"}
    try:
        import rotorpy.simulate as rsim
        from rotorpy.controllers.quadrotor_control import BatchedSE3Control
        from rotorpy.sensors.imu import BatchedImu
        from rotorpy.trajectories.circular_traj import BatchedThreeDCircularTraj
        from rotorpy.vehicles.multirotor import BatchedMultirotor, BatchedMultirotorParams
        from rotorpy.wind.default_winds import BatchedNoWind
        from rotorpy.world import World

        simulate_batch = rsim.simulate_batch
    except (ImportError, AttributeError) as exc:
        return {"available": False, "reason": f"no batched API in this RotorPy: {exc}"}

    import numpy as np

    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    np.random.seed(seed)  # noqa: NPY002  (RotorPy draws from NumPy's global RNG)
    device = torch.device("cpu")
    qp, _ = _quad_params()
    r, f = CIRCLE_RADIUS, CIRCLE_FREQ_HZ
    params = BatchedMultirotorParams([dict(qp) for _ in range(n_drones)], n_drones, device)
    # numpy float64 inputs so the trajectory's tensors are double, like the states.
    traj = BatchedThreeDCircularTraj(
        np.tile(np.array(CIRCLE_CENTER), (n_drones, 1)),
        np.tile(np.array([r, r, 0.0]), (n_drones, 1)),
        np.tile(np.array([f, f, f]), (n_drones, 1)),
        [False] * n_drones,
        device=device,
    )
    flat0 = traj.update(0.0)
    traj = _SharedClockTraj(traj)
    w_h = _hover_speed(qp)
    init = {
        "x": flat0["x"].double().clone(),
        "v": flat0["x_dot"].double().clone(),
        "q": torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.double).repeat(n_drones, 1),
        "w": torch.zeros(n_drones, 3, dtype=torch.double),
        "wind": torch.zeros(n_drones, 3, dtype=torch.double),
        "rotor_speeds": torch.full((n_drones, qp["num_rotors"]), w_h, dtype=torch.double),
    }
    vehicle = BatchedMultirotor(params, n_drones, init, device=device, integrator=integrator)
    ctrl = BatchedSE3Control(params, n_drones, device=device)
    imu = BatchedImu(n_drones, sampling_rate=round(1.0 / dt), device=device)
    world = World.empty((-10, 10, -10, 10, -10, 10))
    t_final = np.full(n_drones, sim_time)
    with contextlib.redirect_stdout(sys.stderr):
        t0 = time.perf_counter()
        out = simulate_batch(
            world,
            init,
            vehicle,
            ctrl,
            traj,
            BatchedNoWind(n_drones),
            imu,
            t_final,
            dt,
            0.25,
            terminate=False,
        )
        wall = time.perf_counter() - t0
    time_arr, state, _, flat = out[0], out[1], out[2], out[3]
    steps = int(len(time_arr) - 1)
    err = np.linalg.norm(state["x"] - flat["x"], axis=-1)
    exits = [getattr(e, "name", str(e)) for e in out[6]]
    return {
        "available": True,
        "drones": n_drones,
        "torch_threads": threads,
        "torch": torch.__version__,
        "integrator": integrator,
        "steps": steps,
        "sim_time_s": sim_time,
        "dt": dt,
        "wall_s": wall,
        "drone_steps_per_s": n_drones * steps / wall,
        "exit_counts": {k: exits.count(k) for k in sorted(set(exits))},
        "pos_err_rms_m": float(np.sqrt(np.nanmean(err**2))),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="timed single-drone runs (default 3)")
    ap.add_argument("--sim-time", type=float, default=30.0, help="simulated seconds (default 30)")
    ap.add_argument("--dt", type=float, default=0.001, help="step, s (default 0.001)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batched", action="store_true", help="also time RotorPy's torch batch path")
    ap.add_argument("--batch-drones", type=int, default=1000)
    ap.add_argument(
        "--batch-sim-time",
        type=float,
        default=1.0,
        help="simulated seconds for the batched run (default 1)",
    )
    ap.add_argument("--batch-threads", type=int, default=2)
    ap.add_argument(
        "--batch-integrator",
        choices=("rk4", "dopri5"),
        default="rk4",
        help="torchdiffeq method (RotorPy's default is dopri5; rk4 is its fast option)",
    )
    args = ap.parse_args(argv)

    try:
        import rotorpy  # noqa: F401
    except Exception as exc:  # ImportError, or a broken dependency underneath it
        reason = f"rotorpy not importable: {type(exc).__name__}: {exc}"
        _emit({"available": False, "reason": reason})
        return 0

    import numpy as np

    try:
        from importlib.metadata import version

        rotorpy_version = version("rotorpy")
    except Exception:
        rotorpy_version = getattr(sys.modules["rotorpy"], "__version__", "unknown")

    try:
        run_single(min(0.05, args.sim_time), args.dt, args.seed)  # warm-up, untimed
        walls, info = [], None
        for i in range(args.repeats):
            wall, info = run_single(args.sim_time, args.dt, args.seed + i)
            walls.append(wall)
    except Exception as exc:
        _emit(
            {
                "available": False,
                "rotorpy_version": rotorpy_version,
                "reason": f"RotorPy run failed: {type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(),
            }
        )
        return 1

    steps = int(round(args.sim_time / args.dt))
    median = statistics.median(walls)
    _, params_module = _quad_params()
    out = {
        "available": True,
        "rotorpy_version": rotorpy_version,
        "steps": steps,
        "sim_time_s": args.sim_time,
        "dt": args.dt,
        "wall_times_s": walls,
        "median_s": median,
        "drone_steps_per_s": steps / median,
        "controller": "SE3Control",
        "trajectory": info["trajectory"],
        "vehicle": f"Multirotor({params_module}.quad_params)",
        "integrator": "scipy.integrate.solve_ivp RK45 per step (Multirotor default)",
        "path": "rotorpy.environments.Environment.run",
        "steps_executed": info["steps_executed"],
        "exit": info["exit"],
        "pos_err_rms_m": info["pos_err_rms_m"],
        "pos_err_max_m": info["pos_err_max_m"],
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    try:
        import scipy

        out["scipy"] = scipy.__version__
    except ImportError:
        pass

    if args.batched:
        try:
            out["batched"] = run_batched(
                args.batch_drones,
                args.batch_sim_time,
                args.dt,
                args.batch_threads,
                args.batch_integrator,
                args.seed,
            )
        except Exception as exc:
            out["batched"] = {
                "available": False,
                "reason": f"batched run failed: {type(exc).__name__}: {exc}",
            }
    _emit(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
