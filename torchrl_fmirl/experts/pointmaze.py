"""Scripted PointMaze expert: BFS over maze cells + a PD controller toward the next cell.

The policy reads only the flat observation of ``make_env("pointmaze")``:
``observation = [x, y, vx, vy, goal_x, goal_y]`` (``float32[*B, 6]``) and writes
``action = clip(kp · (waypoint − xy) − kd · v, −1, 1)`` (``float32[*B, 2]``).
The waypoint is the centre of the next cell on a shortest 4-connected cell path to the
goal cell (the goal itself once in the goal cell); a waypoint two cells ahead is used
when the path runs straight, to go faster.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_fmirl.envs.point_maze import free_cells

__all__ = ["PointMazeExpert", "maze_map_of", "shortest_next_cells"]

_MOVES = ((1, 0), (-1, 0), (0, 1), (0, -1))


def shortest_next_cells(maze_map: Sequence[Sequence]) -> dict[tuple, dict[tuple, tuple]]:
    """``table[goal][cell]``: the neighbour of ``cell`` on a shortest path to ``goal``.

    One BFS per goal cell over the free cells, 4-connected. ``table[goal][goal] == goal``.
    """
    cells = set(free_cells(maze_map))
    table = {}
    for goal in cells:
        nxt = {goal: goal}
        queue = deque([goal])
        while queue:
            c = queue.popleft()
            for di, dj in _MOVES:
                n = (c[0] + di, c[1] + dj)
                if n in cells and n not in nxt:
                    nxt[n] = c  # from n, step to c (one closer to goal)
                    queue.append(n)
        table[goal] = nxt
    return table


def maze_of(env):
    """The gymnasium-robotics ``Maze`` of a PointMaze env (gymnasium env, torchrl ``GymEnv`` or
    ``TransformedEnv``): ``.maze_map``, ``.maze_size_scaling``."""
    while hasattr(env, "base_env"):
        env = env.base_env
    env = getattr(env, "_env", env)
    try:
        return env.unwrapped.maze
    except AttributeError:
        raise ValueError(f"{type(env).__name__} is not a PointMaze env (no .maze.maze_map).") from None


def maze_map_of(env) -> list[list]:
    """The maze map of a PointMaze env (see :func:`maze_of`)."""
    return maze_of(env).maze_map


class PointMazeExpert(TensorDictModuleBase):
    """Planner + PD controller for PointMaze; deterministic unless ``noise_std > 0``.

    Args:
        maze_map: the maze (``1`` = wall); defaults to gymnasium-robotics' ``MEDIUM_MAZE``.
        maze_size_scaling: cell size in metres (1.0 for PointMaze).
        kp, kd: PD gains on position error and velocity.
        noise_std: std of Gaussian noise added to the action before clipping.

    Keys: in ``"observation"`` ``[*B, 6]``; out ``"action"`` ``[*B, 2]``.
    """

    def __init__(
        self,
        maze_map: Sequence[Sequence] | None = None,
        maze_size_scaling: float = 1.0,
        kp: float = 10.0,
        kd: float = 1.0,
        noise_std: float = 0.0,
        in_key: str = "observation",
        out_key: str = "action",
    ):
        super().__init__()
        if maze_map is None:
            from gymnasium_robotics.envs.maze.maps import MEDIUM_MAZE

            maze_map = MEDIUM_MAZE
        self.in_keys, self.out_keys = [in_key], [out_key]
        self.maze_map = [list(row) for row in maze_map]
        self.scale = float(maze_size_scaling)
        self.kp, self.kd, self.noise_std = kp, kd, noise_std
        self._free = free_cells(self.maze_map)
        self._next = shortest_next_cells(self.maze_map)
        self._x_center = len(self.maze_map[0]) / 2 * self.scale
        self._y_center = len(self.maze_map) / 2 * self.scale

    @classmethod
    def from_env(cls, env, **kwargs) -> PointMazeExpert:
        """Builds the expert from the maze map of ``env``."""
        return cls(maze_map_of(env), **kwargs)

    def cell_of(self, xy: np.ndarray) -> tuple[int, int]:
        """The free cell ``(row, col)`` containing ``xy`` (the nearest free cell if none)."""
        cell = (
            int(np.floor((self._y_center - xy[1]) / self.scale)),
            int(np.floor((xy[0] + self._x_center) / self.scale)),
        )
        if cell in self._next:
            return cell
        centers = np.array([self.center(c) for c in self._free])
        return self._free[int(np.argmin(((centers - xy) ** 2).sum(-1)))]

    def center(self, cell: tuple[int, int]) -> np.ndarray:
        return np.array(
            [(cell[1] + 0.5) * self.scale - self._x_center,
             self._y_center - (cell[0] + 0.5) * self.scale]
        )

    def waypoint(self, xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The point to steer to from ``xy`` toward ``goal`` (both ``[2]``)."""
        nxt = self._next[self.cell_of(goal)]
        cell = self.cell_of(xy)
        step1 = nxt[cell]
        if step1 == cell:
            return goal
        step2 = nxt[step1]
        straight = (step2[0] - step1[0], step2[1] - step1[1]) == (step1[0] - cell[0], step1[1] - cell[1])
        if straight and step2 != step1:
            return self.center(step2)
        if step1 == self.cell_of(goal):
            return goal
        return self.center(step1)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """``obs [*B, 6] -> action [*B, 2]`` in numpy."""
        flat = obs.reshape(-1, obs.shape[-1])
        out = np.empty((flat.shape[0], 2))
        for k, o in enumerate(flat):
            xy, vel, goal = o[0:2], o[2:4], o[4:6]
            out[k] = self.kp * (self.waypoint(xy, goal) - xy) - self.kd * vel
        if self.noise_std > 0:
            out = out + self.noise_std * np.random.standard_normal(out.shape)
        return np.clip(out, -1.0, 1.0).reshape(*obs.shape[:-1], 2)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        if obs.shape[-1] != 6:
            raise ValueError(
                f"PointMazeExpert expects a 6-dim observation [x, y, vx, vy, gx, gy], "
                f"got shape {tuple(obs.shape)}."
            )
        action = self.act(obs.detach().cpu().double().numpy())
        tensordict.set(self.out_keys[0], torch.as_tensor(action, dtype=obs.dtype, device=obs.device))
        return tensordict
