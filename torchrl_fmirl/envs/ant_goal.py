"""Ant-goal: an ``Ant-v5`` that must walk to a goal on a radius-5 half circle."""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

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

    def _goal_distance(self) -> float:
        ant: Any = self.env.unwrapped
        return float(_norm(ant.data.qpos[:2] - self.goal))

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self.goal])

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        theta = self.np_random.uniform(0.0, np.pi)
        self.goal = self.goal_radius * np.array([np.cos(theta), np.sin(theta)])
        dist = self._goal_distance()
        self._distance = dist
        info.update(distance=dist, success=np.array([dist < self.success_radius]))
        return self._obs(obs), info

    def step(self, action):
        obs, ant_reward, terminated, truncated, info = self.env.step(action)
        dist = self._goal_distance()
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
        dataclasses.replace(gym.spec("Ant-v5"), entry_point=_ant_cls()),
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


def _norm(x: np.ndarray) -> np.floating:
    """``np.linalg.norm(x)`` of a 1-D float array: the same ``sqrt(x.dot(x))`` (its own path for
    that case) without its Python argument handling."""
    return np.sqrt(x.dot(x))


@functools.cache
def _ant_cls():
    """Gymnasium's ``AntEnv`` with a leaner step (built on first use)."""
    from gymnasium.envs.mujoco.ant_v5 import AntEnv

    # the stock class's name: env-state snapshots (training/env_state.py) match objects by class name
    class AntEnv(AntEnv):
        """Gymnasium's ``AntEnv`` whose step gives the stock observation, reward, flags and info
        bit for bit with fewer Python and numpy calls: the torso is read by index instead of
        through ``data.body`` twice, the health test (a state-vector copy) runs once instead of
        twice, ``np.linalg.norm`` is its own 1-D arithmetic and the cost terms skip numpy's
        wrappers. Resets are the stock ones."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self._main_body_id = self.data.body(self._main_body).id

        # The stock terms with the same ufuncs minus numpy's Python wrappers: ``np.sum(x)`` is
        # ``np.add.reduce(x, axis=None)``, ``np.clip(x, ...)`` is ``x.clip(...)``, and the
        # state vector is the same concatenation of arrays instead of ``flat`` iterators.
        def control_cost(self, action):
            return self._ctrl_cost_weight * np.add.reduce(np.square(action), axis=None)

        @property
        def contact_cost(self):
            low, high = self._contact_force_range
            return self._contact_cost_weight * np.add.reduce(np.square(self.data.cfrc_ext.clip(low, high)), axis=None)

        @property
        def is_healthy(self):
            state = np.concatenate((self.data.qpos, self.data.qvel))
            min_z, max_z = self._healthy_z_range
            return np.isfinite(state).all() and min_z <= state[2] <= max_z

        def step(self, action):
            body = self._main_body_id
            xy_position_before = self.data.xpos[body, :2].copy()
            self.do_simulation(action, self.frame_skip)
            xy_position_after = self.data.xpos[body, :2].copy()

            xy_velocity = (xy_position_after - xy_position_before) / self.dt
            x_velocity, y_velocity = xy_velocity

            observation = self._get_obs()
            is_healthy = self.is_healthy
            forward_reward = x_velocity * self._forward_reward_weight
            healthy_reward = is_healthy * self._healthy_reward
            ctrl_cost = self.control_cost(action)
            contact_cost = self.contact_cost
            reward = (forward_reward + healthy_reward) - (ctrl_cost + contact_cost)
            terminated = (not is_healthy) and self._terminate_when_unhealthy
            qpos = self.data.qpos
            info = {
                "x_position": qpos[0],
                "y_position": qpos[1],
                "distance_from_origin": _norm(qpos[0:2]),
                "x_velocity": x_velocity,
                "y_velocity": y_velocity,
                "reward_forward": forward_reward,
                "reward_ctrl": -ctrl_cost,
                "reward_contact": -contact_cost,
                "reward_survive": healthy_reward,
            }
            if self.render_mode == "human":
                self.render()
            return observation, reward, terminated, False, info

    return AntEnv
