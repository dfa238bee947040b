"""Gym step time of the robotics tasks with this package's lean steps and with the stock ones.

    python benchmarks/robot_obs.py --repeats 7 --steps 500

Per task, two envs: this package's, and one built the same way with the stock part swapped
back in: gymnasium-robotics' ``mujoco_utils`` for Hand-rotate (``_IndexedJointReads``: the robot
joints read through index arrays), gymnasium-robotics' ``MujocoFetchPickAndPlaceEnv`` for
Fetch-pick and gymnasium's ``AntEnv`` for Ant-goal (their leaner steps; the transitions are the
same bit for bit, ``tests/envs/test_envs.py``). Both are stepped with the same random actions in
interleaved repetitions; prints the medians and their ratio.
"""
from __future__ import annotations

import argparse
import statistics
import time
from unittest import mock

import numpy as np


def step_time_ms(env, steps: int, rng: np.random.Generator) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - start) / steps * 1e3


def stock_env(task: str):
    """``make_gym_env(task)`` with the stock gymnasium(-robotics) part in place of this package's."""
    from torchrl_fmirl.envs import ant_goal, make_gym_env, robotics

    if task == "fetch_pick":
        from gymnasium_robotics.envs.fetch.pick_and_place import MujocoFetchPickAndPlaceEnv

        with mock.patch.object(robotics, "_fetch_pick_cls", lambda: MujocoFetchPickAndPlaceEnv):
            return make_gym_env(task)
    if task == "antgoal":
        from gymnasium.envs.mujoco.ant_v5 import AntEnv

        with mock.patch.object(ant_goal, "_ant_cls", lambda: AntEnv):
            return make_gym_env(task)
    from gymnasium_robotics.utils import mujoco_utils

    env = make_gym_env(task)
    env.unwrapped._utils = mujoco_utils
    return env


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["hand_rotate", "fetch_pick", "antgoal"])
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--steps", type=int, default=500)
    args = p.parse_args(argv)
    from torchrl_fmirl.envs import make_gym_env

    out = {}
    for task in args.tasks:
        fast, stock = make_gym_env(task), stock_env(task)
        rng = np.random.default_rng(0)
        times: dict[str, list[float]] = {"stock": [], "lean": []}
        for _ in range(args.repeats):
            times["stock"].append(step_time_ms(stock, args.steps, rng))
            times["lean"].append(step_time_ms(fast, args.steps, rng))
        med = {k: statistics.median(v) for k, v in times.items()}
        out[task] = {**med, "ratio": med["stock"] / med["lean"]}
        print(f"{task}: stock {med['stock']:.3f} ms/step, lean {med['lean']:.3f} ms/step, "
              f"x {out[task]['ratio']:.2f} (medians of {args.repeats} x {args.steps} steps)")
    return out


if __name__ == "__main__":
    main()
