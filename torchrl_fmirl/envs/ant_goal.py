"""Ant-goal: an ``Ant-v5`` that must walk to a goal on a radius-5 half circle."""
from __future__ import annotations

import gymnasium as gym
import numpy as np

__all__ = ["AntGoal", "make_antgoal_gym"]


class AntGoal(gym.Wrapper):
    """Goal-reaching wrapper around ``Ant-v5``.

    * Goal: at each reset, angle ``θ ~ U[0, π]``, goal ``= goal_radius · (cos θ, sin θ)``
      (the upper half circle, ``y ≥ 0``), drawn from the env's seeded ``np_random``.
    * Observation: the Ant observation (which must include the torso x, y: build Ant with
      ``exclude_current_positions_from_observation=False``) followed by the goal ``(x, y)``.
    * Reward: **negative distance** ``−‖torso_xy − goal‖`` after the step (dense; the Ant's
      own reward is kept in ``info["ant_reward"]``), plus ``progress_reward × (d_before −
      d_after)`` when ``progress_reward > 0``: a shaping term (its sum over an episode is
      ``progress_reward × (d_start − d_end)``) that pays at each step for the distance walked
      toward the goal, a training aid for an RL expert (a −distance reward changes little per
      step and the return is dominated by the start's distance); the task's metric is success,
      which it leaves alone.
    * Success: ``‖torso_xy − goal‖ < success_radius`` (0.5); the episode terminates on
      success. It ends on an unhealthy Ant (the stock Ant rule) only when the inner env was
      built with ``terminate_when_unhealthy=True``: :func:`make_antgoal_gym` does not, because
      with a negative per-step reward an early end is worth more than walking, and an RL
      learner is paid to fall (the authors' AntGoal never terminates early either).
    * ``info["distance"]`` holds the current distance.

    Args:
        env: an ``Ant-v5`` env (possibly wrapped) observing its own x, y.
        goal_radius: radius of the goal half circle.
        success_radius: success threshold on the xy distance.
        progress_reward: weight of the shaping term (0: none).
    """

    def __init__(self, env: gym.Env, goal_radius: float = 5.0, success_radius: float = 0.5,
                 progress_reward: float = 0.0):
        super().__init__(env)
        if goal_radius <= 0 or success_radius <= 0:
            raise ValueError("goal_radius and success_radius must be positive.")
        if not progress_reward >= 0:
            raise ValueError(f"progress_reward must be >= 0, got {progress_reward}.")
        self.progress_reward = float(progress_reward)
        self._distance = 0.0
        if env.unwrapped._exclude_current_positions_from_observation:
            raise ValueError(
                "AntGoal needs the torso position in the observation: "
                "make Ant-v5 with exclude_current_positions_from_observation=False."
            )
        self.goal_radius = float(goal_radius)
        self.success_radius = float(success_radius)
        self.goal = np.zeros(2)
        space = env.observation_space
        self.observation_space = gym.spaces.Box(
            np.concatenate([space.low, np.full(2, -np.inf)]),
            np.concatenate([space.high, np.full(2, np.inf)]),
            dtype=np.float64,
        )

    def _xy(self) -> np.ndarray:
        return self.env.unwrapped.data.qpos[:2].copy()

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self.goal])

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        theta = self.np_random.uniform(0.0, np.pi)
        self.goal = self.goal_radius * np.array([np.cos(theta), np.sin(theta)])
        dist = float(np.linalg.norm(self._xy() - self.goal))
        self._distance = dist
        info.update(distance=dist, success=np.array([dist < self.success_radius]))
        return self._obs(obs), info

    def step(self, action):
        obs, ant_reward, terminated, truncated, info = self.env.step(action)
        dist = float(np.linalg.norm(self._xy() - self.goal))
        success = dist < self.success_radius
        reward = -dist + self.progress_reward * (self._distance - dist)
        self._distance = dist
        info.update(distance=dist, success=np.array([success]), ant_reward=ant_reward)
        return self._obs(obs), reward, bool(terminated or success), truncated, info


def make_antgoal_gym(
    *,
    horizon: int = 50,
    spawn_noise: float = 1.0,
    goal_radius: float = 5.0,
    success_radius: float = 0.5,
    terminate_when_unhealthy: bool = False,
    progress_reward: float = 0.0,
    frame_skip: int = 10,
    **kwargs,
) -> gym.Env:
    """``Ant-v5`` (xy observed, no contact forces: 29 dims) + :class:`AntGoal` (31 dims).

    ``frame_skip`` (default 10): physics steps of 0.01 s per action, so one step lasts 0.1 s
    and the 50-step horizon 5 s, the authors' AntGoal timing (their model steps 0.02 s, 5 per
    action). ``Ant-v5``'s own 5 halves both: walking the 4.5 m to the goal's 0.5 m disc then
    takes 1.8 m/s where the authors' task asks 0.9 m/s.

    ``spawn_noise`` multiplies Ant's ``reset_noise_scale`` (0.1): the uniform ±0.1 noise
    on the initial qpos (and the N(0, 0.1²) noise on the initial qvel).
    ``terminate_when_unhealthy`` (default ``False``): end the episode when the torso leaves
    Ant's healthy height range. Off by default, as in the authors' AntGoal: the reward is
    ``−distance``, so ending early would pay a learner to fall.
    """
    if spawn_noise < 0:
        raise ValueError(f"spawn_noise must be >= 0, got {spawn_noise}.")
    if isinstance(frame_skip, bool) or int(frame_skip) != frame_skip or frame_skip < 1:
        raise ValueError(f"frame_skip must be a positive integer, got {frame_skip!r}.")
    env = gym.make(
        "Ant-v5",
        exclude_current_positions_from_observation=False,
        include_cfrc_ext_in_observation=False,
        reset_noise_scale=0.1 * spawn_noise,
        max_episode_steps=horizon,
        terminate_when_unhealthy=terminate_when_unhealthy,
        frame_skip=int(frame_skip),
        disable_env_checker=True,
        **kwargs,
    )
    return AntGoal(env, goal_radius=goal_radius, success_radius=success_radius, progress_reward=progress_reward)
