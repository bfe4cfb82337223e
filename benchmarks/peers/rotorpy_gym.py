"""Steps per second of RotorPy's own Gymnasium environment (``Quadrotor-v0``).

RotorPy's ``QuadrotorEnv`` is batched (PyTorch): ``num_envs`` drones per
``step``. Measured here as quadblf's vector env is measured
(benchmarks/suite.py, ``bench_envs``): ``cmd_ctbm`` (collective thrust and
body moments, the counterpart of quadblf's ``thrust_torques``), 100 Hz agent
steps, RotorPy's aerodynamic effects off, uniform random actions, on the CPU;
steps/s counts drone-steps (``num_envs`` per call). Prints one JSON line.

Usage: python benchmarks/peers/rotorpy_gym.py --sizes 1,100,10000 --seconds 3
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1,100,10000")
    ap.add_argument("--seconds", type=float, default=3.0, help="least time measured per size")
    args = ap.parse_args()
    try:
        import numpy as np
        import torch
        from rotorpy.learning.quadrotor_environments import QuadrotorEnv
        from rotorpy.vehicles.crazyflie_params import quad_params
    except ImportError as exc:
        print(json.dumps({"available": False, "reason": f"{type(exc).__name__}: {exc}"}))
        return
    torch.set_num_threads(torch.get_num_threads())
    rows = []
    for n in [int(s) for s in args.sizes.split(",")]:
        init = {
            "x": torch.zeros(n, 3).double(),
            "v": torch.zeros(n, 3).double(),
            "q": torch.tensor([0, 0, 0, 1]).repeat(n, 1).double(),
            "w": torch.zeros(n, 3).double(),
            "wind": torch.zeros(n, 3).double(),
            "rotor_speeds": torch.full((n, 4), 1788.53).double(),
        }
        env = QuadrotorEnv(n, init, control_mode="cmd_ctbm", quad_params=quad_params,
                           max_time=30, sim_rate=100, aero=False, render_mode="None")  # fmt: skip
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        env.step(rng.uniform(-0.1, 0.1, (n, 4)))  # warm
        steps = 0
        tic = time.perf_counter()
        while time.perf_counter() - tic < args.seconds or steps < 3:
            env.step(rng.uniform(-0.1, 0.1, (n, 4)))
            steps += 1
        wall = time.perf_counter() - tic
        rows.append({"n": n, "calls": steps, "wall_s": wall, "steps_per_s": n * steps / wall})
    from importlib.metadata import version

    print(json.dumps({"available": True, "version": version("rotorpy"),
                      "torch": torch.__version__, "threads": torch.get_num_threads(),
                      "rows": rows}))  # fmt: skip


if __name__ == "__main__":
    main()
