"""PointMaze (gymnasium-robotics ``PointMaze_Medium-v3``) with controllable start / goal cells.

Cells are ``(row, col)`` indices into the maze map (``env.unwrapped.maze.maze_map``,
``1`` = wall). The env adds uniform noise of ±0.25 cell to both positions after a cell is
chosen, as the stock env does.
"""
from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np

__all__ = ["PointMazeCells", "free_cells", "make_pointmaze_gym"]

Cell = tuple[int, int]


def free_cells(maze_map: Sequence[Sequence]) -> list[Cell]:
    """All non-wall cells ``(row, col)`` of a gymnasium-robotics maze map, row-major."""
    return [
        (i, j)
        for i, row in enumerate(maze_map)
        for j, v in enumerate(row)
        if not (v == 1 or v == "1")
    ]


def _as_cell(cell, maze_map, what: str) -> Cell:
    try:
        i, j = (int(c) for c in cell)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a (row, col) pair of ints, got {cell!r}.") from None
    if (i, j) not in free_cells(maze_map):
        raise ValueError(
            f"{what} {(i, j)} is a wall or outside the {len(maze_map)}x{len(maze_map[0])} maze; "
            f"free cells are {free_cells(maze_map)}."
        )
    return i, j


class PointMazeCells(gym.Wrapper):
    """Chooses the start and goal cells of each PointMaze episode.

    With no arguments the stock behaviour is kept (goal and start drawn uniformly from all
    free cells, start not within 0.5 of the goal). Otherwise each reset passes
    ``options={"reset_cell", "goal_cell"}`` to the env.

    Args:
        env: a gymnasium-robotics PointMaze env (any wrapping).
        start_cell: fixed start cell, or ``None`` for random.
        goal_cell: fixed goal cell, or ``None`` for random.
        cell_pairs: a list of ``(start_cell, goal_cell)`` pairs; each reset picks one
            uniformly (for coverage subsets). Exclusive with ``start_cell`` / ``goal_cell``.
        cycle_pairs: draw ``cell_pairs`` without replacement: each pass goes through a fresh
            shuffle of all of them, so ``n >= len(cell_pairs)`` episodes visit every pair. A
            reset with a seed restarts the cycle without using it up (its episode gets the
            first pair and so does the next reset), because torchrl's ``set_seed`` resets once
            with the seed before the episodes that are kept.

    Random choices use the wrapper's own generator, seeded by ``reset(seed=...)``.
    Explicit ``options`` passed to ``reset`` win over the wrapper's choice.
    """

    def __init__(self, env: gym.Env, start_cell=None, goal_cell=None, cell_pairs=None, cycle_pairs: bool = False):
        super().__init__(env)
        maze_map = env.unwrapped.maze.maze_map
        self.free_cells = free_cells(maze_map)
        if cell_pairs is not None and (start_cell is not None or goal_cell is not None):
            raise ValueError("Give either cell_pairs or start_cell/goal_cell, not both.")
        self._start = None if start_cell is None else _as_cell(start_cell, maze_map, "start_cell")
        self._goal = None if goal_cell is None else _as_cell(goal_cell, maze_map, "goal_cell")
        if self._start is not None and self._start == self._goal:
            raise ValueError(f"start_cell and goal_cell are the same cell {self._start}.")
        self._pairs = None
        if cell_pairs is not None:
            if len(cell_pairs) == 0:
                raise ValueError("cell_pairs is empty.")
            pairs = []
            for pair in cell_pairs:
                if len(pair) != 2:
                    raise ValueError(f"Each cell pair must be (start, goal), got {pair!r}.")
                s = _as_cell(pair[0], maze_map, "start cell")
                g = _as_cell(pair[1], maze_map, "goal cell")
                if s == g:
                    raise ValueError(f"Cell pair {pair!r} has the same start and goal.")
                pairs.append((s, g))
            self._pairs = pairs
        if cycle_pairs and self._pairs is None:
            raise ValueError("cycle_pairs needs cell_pairs.")
        self._cycle, self._queue = bool(cycle_pairs), []
        self._rng = np.random.default_rng()

    def _next_pair(self, peek: bool) -> tuple[Cell, Cell]:
        if not self._cycle:
            return self._pairs[self._rng.integers(len(self._pairs))]
        if not self._queue:
            self._queue = [self._pairs[i] for i in self._rng.permutation(len(self._pairs))]
        return self._queue[-1] if peek else self._queue.pop()

    def _choose(self, peek: bool = False) -> dict | None:
        if self._pairs is not None:
            s, g = self._next_pair(peek)
            return {"reset_cell": np.array(s), "goal_cell": np.array(g)}
        if self._start is None and self._goal is None:
            return None
        goal = self._goal
        if goal is None:
            choices = [c for c in self.free_cells if c != self._start]
            goal = choices[self._rng.integers(len(choices))]
        start = self._start
        if start is None:
            choices = [c for c in self.free_cells if c != goal]
            start = choices[self._rng.integers(len(choices))]
        return {"reset_cell": np.array(start), "goal_cell": np.array(goal)}

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng, self._queue = np.random.default_rng(seed), []
        if options is None:
            options = self._choose(peek=seed is not None)
        return self.env.reset(seed=seed, options=options)


def make_pointmaze_gym(
    *,
    horizon: int = 400,
    start_cell=None,
    goal_cell=None,
    cell_pairs=None,
    cycle_pairs: bool = False,
    continuing_task: bool = False,
    **kwargs,
) -> gym.Env:
    """``PointMaze_Medium-v3`` ending on success, with cell control; dict observation.

    Extra ``kwargs`` go to ``gym.make`` (e.g. ``reward_type="dense"``,
    ``position_noise_range``). Success is the env's own ``‖ball − goal‖ ≤ 0.45``.
    """
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    env = gym.make(
        "PointMaze_Medium-v3",
        continuing_task=continuing_task,
        max_episode_steps=horizon,
        disable_env_checker=True,
        **kwargs,
    )
    return PointMazeCells(env, start_cell=start_cell, goal_cell=goal_cell, cell_pairs=cell_pairs,
                          cycle_pairs=cycle_pairs)
