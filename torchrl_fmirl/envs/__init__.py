"""Environments of the paper's six tasks (and any gymnasium id) as torchrl envs.

>>> from torchrl_fmirl.envs import make_env, TASKS
>>> env = make_env("pointmaze", seed=0)
>>> td = env.rollout(10)
>>> td["next", "success"].shape
torch.Size([10, 1])
"""
from torchrl_fmirl.envs.factory import (
    make_antgoal,
    make_env,
    make_fetch_pick,
    make_hand_rotate,
    make_hopper,
    make_pointmaze,
    make_walker2d,
    parse_knobs,
)
from torchrl_fmirl.envs.lean import LeanVectorEnv
from torchrl_fmirl.envs.point_maze import free_cells
from torchrl_fmirl.envs.registry import TASKS, TaskSpec, env_settings, make_gym_env, task_spec

__all__ = [
    "LeanVectorEnv",
    "TASKS",
    "TaskSpec",
    "env_settings",
    "free_cells",
    "make_antgoal",
    "make_env",
    "make_fetch_pick",
    "make_gym_env",
    "make_hand_rotate",
    "make_hopper",
    "parse_knobs",
    "make_pointmaze",
    "make_walker2d",
    "task_spec",
]
