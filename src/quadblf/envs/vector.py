"""``quadblf/MamboTrack-v0`` as a :class:`gymnasium.vector.VectorEnv`: N drones in one call."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..errors import ConfigError, check_array
from . import _kernel as K
from .core import Engine, EnvSettings
from .env import action_space, observation_space

__all__ = ["MamboTrackVectorEnv"]

_L = K.L


class MamboTrackVectorEnv(VectorEnv):
    """``num_envs`` independent drones of one task, stepped together in one compiled call.

    Drone ``i`` behaves exactly as a :class:`~quadblf.envs.MamboTrackEnv` reset
    with seed ``seed + i`` and stepped with ``actions[i]`` (tested against
    :class:`gymnasium.vector.SyncVectorEnv` of single envs).

    Parameters
    ----------
    num_envs : int
    settings : EnvSettings, optional
    autoreset_mode : AutoresetMode or str
        ``NEXT_STEP`` (default, Gymnasium's): the step after an episode ends
        resets that drone (its action is ignored, reward 0, ``terminated``
        and ``truncated`` False); ``SAME_STEP``: the drone is reset in the
        step that ends its episode, whose last observation and info are in
        ``info["final_obs"]``, ``info["final_info"]``; ``DISABLED``: reset
        finished drones with ``reset(options={"reset_mask": mask})``.
    **overrides
        Fields of :class:`EnvSettings` instead of ``settings``.

    Notes
    -----
    ``info`` holds arrays over the drones (with Gymnasium's ``_key`` masks):
    ``t``, ``errors`` and ``bound_ratio`` (N, 6, AXES order), ``status``
    (``""`` while running), and ``metrics`` (episode metrics, a list with
    None for drones whose episode goes on) where an episode ended.
    """

    def __init__(
        self,
        num_envs: int,
        settings: EnvSettings | None = None,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **overrides: Any,
    ) -> None:
        if settings is None:
            settings = EnvSettings(**overrides)
        elif overrides:
            raise ConfigError("overrides", sorted(overrides), "either settings or keywords")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ConfigError(
                "autoreset_mode", autoreset_mode, "NextStep, SameStep or Disabled"
            ) from None
        self.settings = settings
        self._engine = Engine(settings, num_envs)
        self.num_envs = self._engine.n
        self.autoreset_mode = mode
        self.metadata = {"autoreset_mode": mode}
        self.single_observation_space = observation_space()
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs: list[np.random.Generator] = []
        self._ended = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    def _seed(self, seed: int | list[int | None] | None) -> None:
        if seed is None or isinstance(seed, int | np.integer):
            seeds: list[int | None] = (
                [None] * self.num_envs
                if seed is None
                else [int(seed) + i for i in range(self.num_envs)]
            )
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ConfigError("seed", len(seeds), f"{self.num_envs} seeds")
        self._rngs = [seeding.np_random(s)[0] for s in seeds]

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all drones (or those of ``options["reset_mask"]``); seeds ``seed + i``."""
        if seed is not None or not self._rngs:
            self._seed(seed)
        index = self._engine.all
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                allowed = f"a bool array ({self.num_envs},), not all False"
                raise ConfigError("options.reset_mask", mask.shape, allowed)
            index = index[mask]
        self._engine.reset(index, self._rngs)
        self._ended[index] = False
        self._started = True
        e = self._engine
        return e.OBS.copy(), self._info(np.zeros(self.num_envs, dtype=bool), index)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every running drone; autoreset as ``autoreset_mode`` says."""
        if not self._started:
            raise ConfigError("step", "before reset", "reset() first")
        a = check_array("actions", actions, (self.num_envs, 4), finite=False)
        e = self._engine
        rewards = np.zeros(self.num_envs)
        ended_before = self._ended.copy()
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            reset_idx = e.all[ended_before]
            if reset_idx.size:
                e.reset(reset_idx, self._rngs)
            step_idx = e.all[~ended_before]
        else:
            if self.autoreset_mode is AutoresetMode.DISABLED and ended_before.any():
                raise ConfigError(
                    "step", "a finished drone", "reset(options={'reset_mask': ...}) first"
                )
            step_idx = e.all
        e.step(a, step_idx)
        codes = e.O[:, K.O_STATUS]
        stepped = np.zeros(self.num_envs, dtype=bool)
        stepped[step_idx] = True
        done = stepped & (codes != K.RUNNING)
        truncated = done & (codes == _L.ST_COMPLETED)
        terminated = done & ~truncated
        rewards[stepped] = e.F[stepped, K.F_REWARD]
        obs = e.OBS.copy()
        info = self._info(done, e.all)
        if self.autoreset_mode is AutoresetMode.SAME_STEP and done.any():
            idx = e.all[done]
            info["final_obs"] = np.array([obs[i] if done[i] else None for i in e.all], dtype=object)
            info["_final_obs"] = done.copy()
            info["final_info"] = {k: v for k, v in info.items() if k != "final_obs"}
            e.reset(idx, self._rngs)
            obs = e.OBS.copy()
            fresh = self._info(np.zeros(self.num_envs, dtype=bool), e.all)
            fresh["final_obs"], fresh["_final_obs"] = info["final_obs"], info["_final_obs"]
            fresh["final_info"], fresh["_final_info"] = info["final_info"], done.copy()
            info = fresh
            self._ended[:] = False
        else:
            self._ended = done
        return obs, rewards, terminated, truncated, info

    def _info(self, done: np.ndarray, index: np.ndarray) -> dict[str, Any]:
        e = self._engine
        n = self.num_envs
        mask = np.zeros(n, dtype=bool)
        mask[index] = True
        info: dict[str, Any] = {
            "t": e.I[:, K.I_K] * e.dt,
            "_t": mask,
            "errors": e.EV[:, :6].copy(),
            "_errors": mask,
            "bound_ratio": e.EV[:, 6:].copy(),
            "_bound_ratio": mask,
        }
        if done.any():
            status = np.full(n, "", dtype=object)
            metrics = np.full(n, None, dtype=object)
            for i in np.nonzero(done)[0]:
                st = e.status(int(i))
                status[i] = st.value if st is not None else ""
                metrics[i] = e.episode_metrics(int(i))
            info.update({"status": status, "_status": done, "metrics": metrics, "_metrics": done})
        return info
