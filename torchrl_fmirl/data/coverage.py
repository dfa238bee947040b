"""Maze coverage subsets: demonstrations drawn from k % of a maze's start/goal scenarios.

The paper's Table 4 trains on Maze2d demonstrations covering 25 / 50 / 75 / 100 % "of all
possible scenarios". A *scenario* here is a ``(start cell, goal cell)`` pair of distinct free
cells of the maze map (``(row, col)``, ``1`` = wall); PointMaze_Medium has 26 free cells, so
650 scenarios. A coverage level ``k`` chooses the first ``round(k · 650)`` scenarios of one
seeded permutation, so for one seed the levels are nested (25 % ⊂ 50 % ⊂ 75 % ⊂ 100 %).

Two ways to get a set for a level, with the same scenario choice:

* collect one restricted to those scenarios: ``recipes/tools/collect_demos.py --task pointmaze
  --coverage 0.25`` (the env goes through the chosen scenarios without replacement, so
  ``--num-episodes >= round(k · 650)`` visits every one and the set really covers ``k``);
* filter an existing set: :func:`subset_by_coverage`, or ``load_demonstrations(name,
  coverage=0.25)`` for a PointMaze set. This keeps the episodes whose scenario was chosen; a
  set that covers few scenarios to begin with (the shipped 100 episodes visit 94 of the 650)
  loses episodes as well as coverage, so use it for quick looks, collecting for the study.

Sets record ``scenarios_covered`` (distinct scenarios of their episodes) in their metadata.
Observations follow this package's PointMaze layout: ``[x, y, vx, vy, goal_x, goal_y]``
(position first, goal last).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

from torchrl_fmirl.envs.point_maze import Cell, free_cells

__all__ = ["coverage_scenarios", "episode_scenarios", "maze_metadata", "maze_scenarios", "subset_by_coverage",
           "xy_to_cell"]


def maze_scenarios(maze_map: Sequence[Sequence]) -> list[tuple[Cell, Cell]]:
    """Every ``(start, goal)`` pair of distinct free cells, row-major in start then goal."""
    cells = free_cells(maze_map)
    return [(s, g) for s in cells for g in cells if s != g]


def coverage_scenarios(maze_map: Sequence[Sequence], fraction: float, seed: int = 0) -> list[tuple[Cell, Cell]]:
    """``round(fraction · S)`` of the ``S`` scenarios (at least one): a prefix of a permutation
    drawn with ``seed``, so levels drawn with the same seed are nested."""
    fraction = float(fraction)
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"coverage fraction must be in (0, 1], got {fraction}.")
    scenarios = maze_scenarios(maze_map)
    if not scenarios:
        raise ValueError("The maze has fewer than two free cells: no start/goal scenario.")
    order = np.random.default_rng(seed).permutation(len(scenarios))
    keep = max(1, round(fraction * len(scenarios)))
    return [scenarios[i] for i in sorted(order[:keep])]


def xy_to_cell(xy: torch.Tensor, maze_map: Sequence[Sequence], maze_size_scaling: float = 1.0) -> torch.Tensor:
    """``(row, col)`` of the cells holding the positions ``xy`` ``[..., 2]`` (gymnasium-robotics'
    ``Maze.cell_xy_to_rowcol``, batched); returns ``int64[..., 2]``."""
    rows, cols = len(maze_map), len(maze_map[0])
    scale = float(maze_size_scaling)
    row = torch.floor((rows / 2 * scale - xy[..., 1]) / scale)
    col = torch.floor((xy[..., 0] + cols / 2 * scale) / scale)
    return torch.stack([row, col], -1).long()


def episode_scenarios(td: TensorDictBase, maze_map: Sequence[Sequence],
                      maze_size_scaling: float = 1.0) -> torch.Tensor:
    """Each episode's ``(start row, start col, goal row, goal col)``, ``int64[E, 4]``, read from
    its first observation (position ``[..., :2]``, goal ``[..., -2:]``)."""
    episode = td["episode"]
    first = torch.ones_like(episode, dtype=torch.bool)
    first[1:] = episode[1:] != episode[:-1]
    obs = td["observation"][first]
    if obs.shape[-1] < 4:
        raise ValueError(f"Maze observations need position and goal (>= 4 dims), got {obs.shape[-1]}.")
    start = xy_to_cell(obs[..., :2], maze_map, maze_size_scaling)
    goal = xy_to_cell(obs[..., -2:], maze_map, maze_size_scaling)
    return torch.cat([start, goal], -1)


def subset_by_coverage(td: TensorDictBase, maze_map: Sequence[Sequence], fraction: float, seed: int = 0,
                       maze_size_scaling: float = 1.0) -> TensorDictBase:
    """The episodes of ``td`` whose scenario is among :func:`coverage_scenarios` ``(fraction, seed)``.

    Raises ``ValueError`` when no episode of ``td`` falls in the chosen scenarios.
    """
    chosen = torch.tensor([[*s, *g] for s, g in coverage_scenarios(maze_map, fraction, seed)])
    per_episode = episode_scenarios(td, maze_map, maze_size_scaling)
    keep_episode = (per_episode[:, None, :] == chosen[None]).all(-1).any(-1)
    ids = torch.unique_consecutive(td["episode"])
    kept_ids = ids[keep_episode]
    if kept_ids.numel() == 0:
        raise ValueError(
            f"No episode of the {ids.numel()} covers the {chosen.shape[0]} scenarios of coverage "
            f"{fraction} (seed {seed}); collect a set for it with recipes/tools/collect_demos.py --coverage."
        )
    return td[torch.isin(td["episode"], kept_ids)]


def maze_metadata(maze, td: TensorDictBase) -> dict:
    """Metadata entries of a PointMaze set collected in ``maze`` (a gymnasium-robotics ``Maze``):
    its map (``maze_map``; ints, or the map's own strings such as ``"g"``), ``maze_size_scaling``,
    ``scenarios_total`` and ``scenarios_covered`` (distinct start/goal scenarios of ``td``)."""
    maze_map = [[c if isinstance(c, str) else int(c) for c in row] for row in maze.maze_map]
    scaling = float(maze.maze_size_scaling)
    covered = torch.unique(episode_scenarios(td, maze_map, scaling), dim=0).shape[0]
    return {"maze_map": maze_map, "maze_size_scaling": scaling, "scenarios_total": len(maze_scenarios(maze_map)),
            "scenarios_covered": int(covered)}
