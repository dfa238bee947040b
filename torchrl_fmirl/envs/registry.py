"""The paper's six tasks: per-task metadata (:data:`TASKS`) and gymnasium builders.

Every task is built on the gymnasium side by :func:`make_gym_env` as a plain ``Box``
observation env (dict observations flattened as ``concat(observation, desired_goal)``)
whose info carries ``success`` (``bool[1]``) where the task has one. Each is also
registered with gymnasium as ``torchrl_fmirl/<Name>-v<k>`` (``k`` counts the changes of a task's
dynamics or goals: HandRotate-v1, AntGoal-v2 with its 0.1 s steps; the others -v0) so that
:class:`torchrl.envs.GymEnv` can build it by id.
"""
from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import gymnasium as gym

from torchrl_fmirl.envs.ant_goal import make_antgoal_gym
from torchrl_fmirl.envs.point_maze import make_pointmaze_gym
from torchrl_fmirl.envs.robotics import make_fetch_pick_gym, make_hand_rotate_gym
from torchrl_fmirl.envs.wrappers import FlattenGoalObservation, SuccessInfo

__all__ = ["TASKS", "TaskSpec", "env_settings", "make_gym_env", "task_spec"]


@dataclass(frozen=True)
class TaskSpec:
    """Metadata of one task.

    Attributes:
        name: task name accepted by ``make_env``.
        env_id: the underlying gymnasium id.
        gym_id: the id :class:`~torchrl.envs.GymEnv` builds (registered by this module).
        horizon: episode length (``StepCounter`` ``max_steps``); ``None`` if unbounded.
        metric: ``"success"`` (success rate) or ``"return"`` (episode return).
        obs_dim: size of the flat float32 ``"observation"``.
        action_dim: size of ``"action"`` (continuous, in [-1, 1] for all six tasks).
        success_key: the info entry giving success, ``None`` if the task has none.
        builder: builds the raw gymnasium env from the task knobs.
        knobs: the task-specific keyword arguments, with defaults, for documentation.
    """

    name: str
    env_id: str
    gym_id: str
    horizon: int | None
    metric: str
    obs_dim: int | None
    action_dim: int | None
    success_key: str | None
    builder: Callable[..., gym.Env] = field(repr=False)
    knobs: dict = field(default_factory=dict)


def _make_gym(env_id: str, horizon: int | None) -> Callable[..., gym.Env]:
    def build(*, horizon: int | None = horizon, **kwargs) -> gym.Env:
        if horizon is not None:
            kwargs["max_episode_steps"] = horizon
        return gym.make(env_id, disable_env_checker=True, **kwargs)

    build.__name__ = f"make_{env_id}"
    return build


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec("hopper", "Hopper-v5", "torchrl_fmirl/Hopper-v0", 1000, "return", 11, 3,
                 None, _make_gym("Hopper-v5", 1000)),
        TaskSpec("walker2d", "Walker2d-v5", "torchrl_fmirl/Walker2d-v0", 1000, "return", 17, 6,
                 None, _make_gym("Walker2d-v5", 1000)),
        TaskSpec("pointmaze", "PointMaze_Medium-v3", "torchrl_fmirl/PointMaze-v0", 400,
                 "success", 6, 2, "success", make_pointmaze_gym,
                 {"start_cell": None, "goal_cell": None, "cell_pairs": None, "cycle_pairs": False}),
        TaskSpec("fetch_pick", "FetchPickAndPlace-v4", "torchrl_fmirl/FetchPick-v0", 50,
                 "success", 28, 4, "is_success", make_fetch_pick_gym, {"noise_scale": 1.0}),
        TaskSpec("hand_rotate", "HandManipulateBlockRotateZ-v1", "torchrl_fmirl/HandRotate-v1",
                 50, "success", 68, 20, "is_success", make_hand_rotate_gym,
                 {"noise_scale": 1.0, "variant": "authors"}),
        TaskSpec("antgoal", "Ant-v5", "torchrl_fmirl/AntGoal-v2", 50, "success", 31, 8,
                 "success", make_antgoal_gym,
                 {"spawn_noise": 1.0, "goal_radius": 5.0, "success_radius": 0.5,
                  "terminate_when_unhealthy": False, "progress_reward": 0.0, "frame_skip": 10}),
    )
}


def task_spec(task: str) -> TaskSpec:
    """The :class:`TaskSpec` of a named task, or a generic one for any gymnasium id.

    Generic ids get ``metric="return"``, no success, the id's registered
    ``max_episode_steps`` as horizon, and unknown (``None``) dims.
    """
    if task in TASKS:
        return TASKS[task]
    try:
        gspec = gym.spec(task)
    except gym.error.Error as err:
        raise ValueError(
            f"Unknown task {task!r}: not one of {sorted(TASKS)} nor a registered gymnasium id "
            f"({err})."
        ) from None
    gym_id = "torchrl_fmirl/" + task.replace("/", "-")
    return TaskSpec(task, task, gym_id, gspec.max_episode_steps, "return", None, None, None,
                    _make_gym(task, gspec.max_episode_steps))


def env_settings(task: str, **knobs) -> dict:
    """The keyword arguments ``task``'s builder runs with for ``knobs``: its own defaults (the
    signature's), then ``knobs`` over them. A record of a run's env that a later change of a
    default does not silently rewrite (``recipes/tools/train_expert.py`` compares it on ``--resume``).

    Examples:
        >>> env_settings("antgoal", progress_reward=20.0)["frame_skip"]
        10
    """
    params = inspect.signature(task_spec(task).builder).parameters.values()
    defaults = {p.name: p.default for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
                and p.default is not p.empty}
    return {**defaults, **knobs}


def make_gym_env(task: str, **knobs) -> gym.Env:
    """Builds the gymnasium env of ``task``: flat ``Box`` observation, ``info["success"]``.

    Args:
        task: a :data:`TASKS` name or any gymnasium id.
        **knobs: task knobs (see ``TASKS[task].knobs``), plus ``horizon`` to override the
            episode length; anything else is passed to the underlying builder / ``gym.make``.
    """
    spec = task_spec(task)
    env = spec.builder(**knobs)
    if isinstance(env.observation_space, gym.spaces.Dict):
        if "desired_goal" in env.observation_space.spaces:
            env = FlattenGoalObservation(env)
        else:
            env = gym.wrappers.FlattenObservation(env)
    if spec.success_key is not None:
        env = SuccessInfo(env, spec.success_key)
    return env


def _register(spec: TaskSpec) -> None:
    if spec.gym_id not in gym.registry:
        gym.register(
            spec.gym_id,
            entry_point=partial(make_gym_env, spec.name),
            disable_env_checker=True,
            order_enforce=False,
        )


for _spec in TASKS.values():
    _register(_spec)
