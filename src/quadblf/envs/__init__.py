"""Gymnasium environments of quadblf: a Parrot Mambo tracking any quadblf reference.

Importing this package registers ``quadblf/MamboTrack-v0`` with Gymnasium
(``gymnasium.make("quadblf/MamboTrack-v0", action="rotor")``, or
``gymnasium.make_vec(..., num_envs=N, vectorization_mode="vector_entry_point")``
for :class:`MamboTrackVectorEnv`). The physics are the package's own compiled
RK4 step (:func:`quadblf.sim.kernel._rk4_step`); see ``docs/envs.md``.
Needs the ``gymnasium`` package (``pip install "quadblf[rl]"``).

May import: everything up to the simulators (its kernel steps theirs).
"""

from __future__ import annotations

import gymnasium as gym

from .core import ACTION_MODES, EnvSettings, RewardWeights
from .env import MamboTrackEnv
from .vector import MamboTrackVectorEnv

__all__ = ["EnvSettings", "RewardWeights", "ACTION_MODES", "MamboTrackEnv", "MamboTrackVectorEnv"]

ENV_ID = "quadblf/MamboTrack-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="quadblf.envs.env:MamboTrackEnv",
        vector_entry_point="quadblf.envs.vector:MamboTrackVectorEnv",
        disable_env_checker=False,
    )
