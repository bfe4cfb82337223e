"""A random policy in ``quadblf/MamboTrack-v0``: the Gymnasium API, and what ``info`` holds.

Each step the agent sets collective thrust and torques (``action="thrust_torques"``)
at random around hover; the episode ends when the drone leaves a constraint
(terminated) or the scenario ends (truncated). The constraint evaluation of
each step (error over bound, 1 on the barrier) and, at the end, the episode's
metrics are those quadblf reports for any run.

Run it::

    python examples/random_policy.py
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import quadblf.envs  # noqa: F401  (registers quadblf/MamboTrack-v0)
from quadblf import SimSettings


def main(episodes: int = 3, seed: int = 0, amplitude: float = 0.05) -> list[dict]:
    """Run ``episodes`` episodes of uniform random actions in ``[-amplitude, amplitude]``.

    Returns one summary per episode: steps, return, how it ended, the largest
    bound ratio of the states it went on from, and the episode's violations.
    """
    env = gym.make(
        "quadblf/MamboTrack-v0",
        action="thrust_torques",
        simulation=SimSettings(duration=5.0, dt=1e-3, controller_rate=100.0),
    )
    env.action_space.seed(seed)
    rng = np.random.default_rng(seed)
    out = []
    obs, info = env.reset(seed=seed)
    for _ in range(episodes):
        total, steps, peak = 0.0, 0, 0.0
        while True:
            action = (amplitude * rng.uniform(-1, 1, 4)).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            steps += 1
            if terminated or truncated:
                break
            # a state the episode goes on from (the metrics measure it at the next step)
            peak = max(peak, max(info["bound_ratio"].values()))
        out.append(
            {
                "steps": steps,
                "return": total,
                "status": info["status"],
                "message": info["message"],
                "peak_bound_ratio": peak,
                "violations": info["metrics"]["constraint_violations"],
            }
        )
        obs, info = env.reset()
    env.close()
    return out


if __name__ == "__main__":
    for i, ep in enumerate(main()):
        print(f"episode {i}: {ep['steps']} steps, return {ep['return']:.2f}, {ep['message']}")
