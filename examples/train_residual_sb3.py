"""Train a residual policy on top of the BLF controller with stable-baselines3 (PPO).

The agent adds ``residual_scale * a * (m g, U2_max, U3_max, U4_max)`` to the
command of the BLF (with its Mambo gains, ``BLF_MAMBO_GAINS``) at 100 Hz
(``action="residual"``); the plant is the Mambo with rotor saturation, a 20 ms
motor lag and measurement noise, which the BLF was not designed for, so there
is something for the residual to learn. The BLF's
barriers stay in force (the episode terminates if an error reaches one), and
every step's ``info`` measures the constraints with quadblf's evaluator.

Needs ``pip install "quadblf[rl]"`` (stable-baselines3, which brings PyTorch).
Run it (about 10 minutes for the default 200 000 steps on 4 cores)::

    python examples/train_residual_sb3.py --steps 200000

The tests run a few hundred steps of it (``main(total_timesteps=256)``) to keep
it working; a few hundred steps teach nothing, so no result is claimed here.
"""

from __future__ import annotations

import argparse

import numpy as np

from quadblf import PlantSettings, SimSettings
from quadblf.control import BLF, BLF_MAMBO_GAINS
from quadblf.envs import EnvSettings, MamboTrackEnv
from quadblf.references import Circle


def task(duration: float = 10.0) -> EnvSettings:
    """The task: a BLF tracking a circle on a lagged, saturated, noisy Mambo."""
    return EnvSettings(
        action="residual",
        controller=BLF(gains=BLF_MAMBO_GAINS),  # the paper's gains leave their barrier here
        residual_scale=0.1,
        reference=Circle(),
        plant=PlantSettings(
            rotor_saturation=True,
            motor_time_constant=0.02,
            noise_std={"phi": 0.002, "theta": 0.002, "x": 0.005, "y": 0.005, "z": 0.005},
        ),
        simulation=SimSettings(duration=duration, dt=1e-3, controller_rate=100.0),
    )


def evaluate(model, settings: EnvSettings, seed: int = 100, episodes: int = 3) -> float:
    """Mean episode return of ``model`` (None: the BLF alone, a zero residual)."""
    env = MamboTrackEnv(settings)
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            if model is None:
                action = np.zeros(4, dtype=np.float32)
            else:
                action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(action)
            total += r
            done = term or trunc
        returns.append(total)
    return float(np.mean(returns))


def main(total_timesteps: int = 200_000, seed: int = 0, n_steps: int = 1024,
         duration: float = 10.0, evaluate_after: bool = True) -> dict:  # fmt: skip
    """Train PPO for ``total_timesteps`` and compare it with the BLF alone.

    Returns ``{"model", "blf_return", "residual_return"}`` (returns None
    without ``evaluate_after``).
    """
    from stable_baselines3 import PPO

    settings = task(duration)
    env = MamboTrackEnv(settings)
    model = PPO(
        "MlpPolicy", env, n_steps=n_steps, batch_size=min(64, n_steps), seed=seed,
        learning_rate=3e-4, gamma=0.99, verbose=0, device="cpu",
    )  # fmt: skip
    model.learn(total_timesteps=total_timesteps)
    out = {"model": model, "blf_return": None, "residual_return": None}
    if evaluate_after:
        out["blf_return"] = evaluate(None, settings)
        out["residual_return"] = evaluate(model, settings)
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    res = main(args.steps, args.seed)
    print(f"mean return, BLF alone:    {res['blf_return']:.2f}")
    print(f"mean return, BLF+residual: {res['residual_return']:.2f}")
