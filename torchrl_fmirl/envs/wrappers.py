"""Small gymnasium wrappers used by the task factories (one job each).

They act on the gymnasium side so that every task reaches torchrl as a plain
``Box`` observation with a ``success`` info entry, which
:class:`torchrl.envs.GymEnv` then turns into tensordict keys.
"""
from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np

__all__ = ["FlattenGoalObservation", "SuccessInfo"]


class FlattenGoalObservation(gym.ObservationWrapper):
    """Concatenates selected entries of a dict observation into one float vector.

    Goal-conditioned gymnasium-robotics envs return ``{"observation", "achieved_goal",
    "desired_goal"}``. ``achieved_goal`` repeats part of ``observation`` (ball / object
    position), so by default the output is ``concat(observation, desired_goal)``:
    shape ``[obs_dim + goal_dim]``, in that order.

    Args:
        env: an env with a ``gymnasium.spaces.Dict`` observation space.
        keys: the dict entries to concatenate, in order.
    """

    def __init__(self, env: gym.Env, keys: Sequence[str] = ("observation", "desired_goal")):
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict):
            raise ValueError(f"FlattenGoalObservation needs a Dict observation space, got {space}.")
        missing = [k for k in keys if k not in space.spaces]
        if missing:
            raise ValueError(f"Observation keys {missing} not in {list(space.spaces)}.")
        self._keys = tuple(keys)
        lows = [np.asarray(space[k].low, dtype=np.float64).ravel() for k in self._keys]
        highs = [np.asarray(space[k].high, dtype=np.float64).ravel() for k in self._keys]
        self.observation_space = gym.spaces.Box(
            np.concatenate(lows), np.concatenate(highs), dtype=np.float64
        )

    def observation(self, observation: dict) -> np.ndarray:
        return np.concatenate(
            [np.asarray(observation[k], dtype=np.float64).ravel() for k in self._keys]
        )


class SuccessInfo(gym.Wrapper):
    """Writes ``info["success"]`` as a ``bool`` array of shape ``[1]`` at reset and step.

    Args:
        env: the env to wrap.
        source_key: the info entry holding the task's success flag (``"success"`` for
            PointMaze, ``"is_success"`` for Fetch / Hand). Missing at reset means ``False``.
    """

    def __init__(self, env: gym.Env, source_key: str = "success"):
        super().__init__(env)
        self._source_key = source_key

    def _write(self, info: dict) -> dict:
        info["success"] = np.array([bool(info.get(self._source_key, False))])
        return info

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._write(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._write(info)
