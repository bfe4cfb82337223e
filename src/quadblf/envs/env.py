"""``quadblf/MamboTrack-v0``: one Parrot Mambo tracking a reference, as a Gymnasium env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..errors import ConfigError, check_array
from ..results.status import Status
from . import _kernel as K
from .core import Engine, EnvSettings

__all__ = ["MamboTrackEnv", "observation_space", "action_space"]


def observation_space() -> spaces.Box:
    """The observation of one drone: 25 unbounded float64 values (see ``docs/envs.md``)."""
    return spaces.Box(-np.inf, np.inf, shape=(K.NOBS,), dtype=np.float64)


def action_space() -> spaces.Box:
    """The action of one drone: 4 values in ``[-1, 1]`` (float32)."""
    return spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)


class MamboTrackEnv(gym.Env[np.ndarray, np.ndarray]):
    """A Mambo tracking a reference; the physics are quadblf's compiled RK4 step.

    Parameters
    ----------
    settings : EnvSettings, optional
        The task (action mode, controller, reference, plant, wind, noise,
        constraints, reward). Default :class:`EnvSettings()`.
    **overrides
        Fields of :class:`EnvSettings` to set instead (``gymnasium.make(
        "quadblf/MamboTrack-v0", action="rotor")``).

    Notes
    -----
    One step is one controller period (``settings.simulation.controller_rate``).
    ``terminated``: the tilt limit, a bound of ``settings.constraints`` (with
    ``terminate_on_barrier``), the base controller's barrier, or a non-finite
    state; ``truncated``: the end of the scenario (``simulation.duration``).
    ``info`` holds the constraint evaluation of the true state after the step;
    see ``docs/envs.md``.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, settings: EnvSettings | None = None, **overrides: Any) -> None:
        if settings is None:
            settings = EnvSettings(**overrides)
        elif overrides:
            raise ConfigError("overrides", sorted(overrides), "either settings or keywords")
        self.settings = settings
        self._engine = Engine(settings, 1)
        self.observation_space = observation_space()
        self.action_space = action_space()
        self._index = np.zeros(1, dtype=np.int64)
        self._done = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` seeds the generator of initial states, noise and wind.

        ``options={"x0": 12 values}`` starts at that paper-form state instead of a draw.
        """
        super().reset(seed=seed)
        e = self._engine
        x0 = None
        if options and "x0" in options:
            tilt = self.settings.simulation.tilt_limit
            allowed = f"12 finite real values, |phi|, |theta| < {tilt:.4g}"
            x0 = check_array("options.x0", options["x0"], (12,), what=allowed)
            if max(abs(x0[0]), abs(x0[2])) >= tilt:
                raise ConfigError("options.x0", options["x0"], allowed)
        e.reset(self._index, [self.np_random], x0)
        self._done = False
        return e.OBS[0].copy(), e.info(0)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the command the action sets over one controller period."""
        if self._done:
            raise ConfigError("step", "after the episode ended", "reset() first")
        # real numbers of shape (4,) only: a complex action is not cut to its real part,
        # a (4, 1) one not flattened; NaN or inf is allowed (it ends the episode, non_finite)
        a = check_array("action", action, (4,), finite=False)[None, :]
        e = self._engine
        e.step(a, self._index)
        status = e.status(0)
        terminated = status is not None and status is not Status.COMPLETED
        truncated = status is Status.COMPLETED
        self._done = terminated or truncated
        return e.OBS[0].copy(), float(e.F[0, K.F_REWARD]), terminated, truncated, e.info(0)
