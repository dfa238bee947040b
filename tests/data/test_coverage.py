"""Maze coverage subsets (the paper's Table 4): scenario choice, cell decoding, filtering, collecting."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium_robotics.envs.maze.maps import MEDIUM_MAZE

from torchrl_fmirl.data import load_demonstrations, load_metadata
from torchrl_fmirl.data.coverage import (
    coverage_scenarios,
    episode_scenarios,
    maze_scenarios,
    subset_by_coverage,
    xy_to_cell,
)
from torchrl_fmirl.envs import make_gym_env
from torchrl_fmirl.envs.point_maze import free_cells

ROOT = Path(__file__).resolve().parents[2]


def test_scenarios_are_all_ordered_pairs_of_distinct_free_cells():
    cells = free_cells(MEDIUM_MAZE)
    scenarios = maze_scenarios(MEDIUM_MAZE)
    assert len(cells) == 26 and len(scenarios) == 26 * 25 == len(set(scenarios))
    assert all(s != g and s in cells and g in cells for s, g in scenarios)


def test_coverage_levels_have_the_right_size_and_are_nested_for_one_seed():
    levels = [set(coverage_scenarios(MEDIUM_MAZE, f, seed=3)) for f in (0.25, 0.5, 0.75, 1.0)]
    assert [len(x) for x in levels] == [round(f * 650) for f in (0.25, 0.5, 0.75, 1.0)]
    assert levels[0] < levels[1] < levels[2] < levels[3] == set(maze_scenarios(MEDIUM_MAZE))
    assert set(coverage_scenarios(MEDIUM_MAZE, 0.25, seed=4)) != levels[0]  # the seed matters
    assert coverage_scenarios(MEDIUM_MAZE, 0.25, seed=3) == coverage_scenarios(MEDIUM_MAZE, 0.25, seed=3)
    assert len(coverage_scenarios(MEDIUM_MAZE, 1e-6)) == 1


@pytest.mark.parametrize("fraction", [0.0, -0.5, 1.5, float("nan")])
def test_bad_coverage_fraction_raises(fraction):
    with pytest.raises(ValueError, match="coverage fraction"):
        coverage_scenarios(MEDIUM_MAZE, fraction)


def test_xy_to_cell_matches_gymnasium_robotics():
    env = make_gym_env("pointmaze")
    maze = env.unwrapped.maze
    rng = np.random.default_rng(0)
    for cell in free_cells(maze.maze_map):
        xy = maze.cell_rowcol_to_xy(np.array(cell)) + rng.uniform(-0.45, 0.45, size=2)
        assert tuple(xy_to_cell(torch.tensor(xy), maze.maze_map).tolist()) == cell
        assert tuple(maze.cell_xy_to_rowcol(xy)) == cell
    env.close()


def test_shipped_pointmaze_set_filters_by_coverage():
    full = load_demonstrations("pointmaze")
    meta = load_metadata("pointmaze")
    maze_map = meta["maze_map"]
    assert meta["scenarios_total"] == 650 and meta["scenarios_covered"] == 94
    per_episode = episode_scenarios(full, maze_map)
    cells = set(free_cells(maze_map))
    decoded = [((a, b), (c, d)) for a, b, c, d in per_episode.tolist()]
    assert len(decoded) == meta["num_episodes"]
    assert all(s in cells and g in cells and s != g for s, g in decoded)

    chosen = set(coverage_scenarios(maze_map, 0.5, seed=0))
    half = load_demonstrations("pointmaze", coverage=0.5)
    assert torch.equal(half["observation"], subset_by_coverage(full, maze_map, 0.5)["observation"])
    kept_ids = set(torch.unique(half["episode"]).tolist())
    for episode_id, scenario in zip(torch.unique_consecutive(full["episode"]).tolist(), decoded):
        assert (episode_id in kept_ids) == (scenario in chosen)
    assert 0 < len(kept_ids) < meta["num_episodes"]
    counts = torch.unique_consecutive(half["episode"], return_counts=True)[1]
    full_counts = dict(zip(*[x.tolist() for x in torch.unique_consecutive(full["episode"], return_counts=True)]))
    assert counts.tolist() == [full_counts[i] for i in sorted(kept_ids)]  # whole episodes
    assert load_demonstrations("pointmaze", coverage=1.0).shape == full.shape
    quarter = load_demonstrations("pointmaze", coverage=0.25, num_episodes=3)
    assert torch.unique(quarter["episode"]).numel() == 3  # coverage first, then the first episodes


def test_coverage_needs_a_maze_set_and_covering_episodes():
    with pytest.raises(ValueError, match="pointmaze demonstration set"):
        load_demonstrations("fetch_pick", coverage=0.5)
    one_episode = load_demonstrations("pointmaze", num_episodes=1)
    maze_map = load_metadata("pointmaze")["maze_map"]
    a, b, c, d = episode_scenarios(one_episode, maze_map)[0].tolist()
    seed = next(s for s in range(100) if ((a, b), (c, d)) not in coverage_scenarios(maze_map, 0.01, seed=s))
    with pytest.raises(ValueError, match="No episode"):
        subset_by_coverage(one_episode, maze_map, 0.01, seed=seed)


def test_collect_recipe_visits_every_chosen_scenario(tmp_path):
    spec = importlib.util.spec_from_file_location("collect_demos", ROOT / "recipes" / "tools" / "collect_demos.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    meta = module.main(["--task", "pointmaze", "--expert", "planner", "--num-episodes", "6", "--seed", "5",
                        "--coverage", "0.01", "--coverage-seed", "1", "--output", str(tmp_path / "cov")])
    chosen = set(coverage_scenarios(MEDIUM_MAZE, 0.01, seed=1))
    assert meta["coverage"] == 0.01 and meta["coverage_seed"] == 1 and meta["num_scenarios"] == len(chosen) == 6
    assert meta["maze_map"] == MEDIUM_MAZE and meta["maze_size_scaling"] == 1.0 and meta["scenarios_total"] == 650
    td = load_demonstrations(tmp_path / "cov")
    decoded = [((a, b), (c, d)) for a, b, c, d in episode_scenarios(td, meta["maze_map"]).tolist()]
    assert set(decoded) == chosen and len(decoded) == 6  # without replacement: each scenario once
    assert meta["scenarios_covered"] == 6
    assert load_demonstrations(tmp_path / "cov", coverage=0.01, coverage_seed=1).shape == td.shape
    with pytest.raises(SystemExit, match="pointmaze"):
        module.main(["--task", "fetch_pick", "--expert", "scripted", "--num-episodes", "1", "--coverage", "0.5",
                     "--output", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="cell_pairs"):
        module.main(["--task", "pointmaze", "--expert", "planner", "--num-episodes", "1", "--coverage", "0.5",
                     "--knob", "cell_pairs=[[[1,1],[1,2]]]", "--output", str(tmp_path / "y")])


def test_cycle_pairs_needs_pairs():
    with pytest.raises(ValueError, match="cycle_pairs needs cell_pairs"):
        make_gym_env("pointmaze", cycle_pairs=True)


def test_subset_options_of_a_demos_config_group():
    from omegaconf import OmegaConf

    from torchrl_fmirl.data import subset_options

    cfg = OmegaConf.create({"name": "pointmaze", "num_transitions": None, "num_episodes": 10, "coverage": None,
                            "coverage_seed": 0})
    assert subset_options(cfg) == {"num_episodes": 10}
    cfg.coverage = 0.5
    assert subset_options(cfg) == {"num_episodes": 10, "coverage": 0.5, "coverage_seed": 0}
    assert subset_options({"name": "x"}) == {}

