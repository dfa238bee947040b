"""Demonstration format: round trip, shipped sets, subsetting, and every rejected input."""
import json

import pytest
import torch
from tensordict import TensorDict

from torchrl_fmirl.data import (
    available_demonstrations,
    collect_episodes,
    load_demonstrations,
    load_metadata,
    save_demonstrations,
    subset_demonstrations,
    validate_demonstrations,
)
from torchrl_fmirl.envs import TASKS, make_env
from torchrl_fmirl.experts import PointMazeExpert


def _demos(episodes=(3, 2, 4), obs_dim=6, act_dim=2) -> TensorDict:
    n = sum(episodes)
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[torch.tensor(episodes).cumsum(0) - 1] = True
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim),
            "action": torch.rand(n, act_dim) * 2 - 1,
            "episode": torch.repeat_interleave(torch.arange(len(episodes)), torch.tensor(episodes)),
            "next": {
                "observation": torch.randn(n, obs_dim),
                "done": done,
                "terminated": done.clone(),
                "reward": torch.ones(n, 1),
                "success": done.clone(),
            },
        },
        batch_size=[n],
    )


@pytest.fixture(scope="module")
def maze_env():
    return make_env("pointmaze", seed=0)


def test_round_trip(tmp_path):
    td = _demos()
    td["extra"] = torch.zeros(td.shape[0])  # not a demonstration key: dropped
    path = save_demonstrations(td, tmp_path / "set", {"task": "pointmaze", "command": "x"})
    assert not list(path.rglob("*.pkl")) and not list(path.rglob("*.pickle"))
    back = load_demonstrations(path)
    assert "extra" not in back.keys()
    for key in ("observation", "action", "episode", ("next", "observation"), ("next", "done"),
                ("next", "terminated"), ("next", "reward"), ("next", "success")):
        assert torch.equal(back[key], td[key]), key
    meta = load_metadata(path)
    assert meta["num_transitions"] == 9 and meta["num_episodes"] == 3
    assert meta["return_mean"] == pytest.approx(3.0) and meta["success_mean"] == 1.0
    assert meta["task"] == "pointmaze" and meta["command"] == "x"
    assert "torchrl_fmirl_version" in meta
    assert json.loads((path / "metadata.json").read_text()) == meta


def test_save_refuses_to_overwrite(tmp_path):
    save_demonstrations(_demos(), tmp_path / "set")
    with pytest.raises(ValueError, match="exists"):
        save_demonstrations(_demos(), tmp_path / "set")
    save_demonstrations(_demos((2,)), tmp_path / "set", overwrite=True)
    assert load_demonstrations(tmp_path / "set").shape == (2,)


def test_metadata_must_be_json(tmp_path):
    with pytest.raises(ValueError, match="JSON"):
        save_demonstrations(_demos(), tmp_path / "set", {"bad": object()})


def test_subsets():
    td = _demos()
    assert subset_demonstrations(td, num_transitions=4).shape == (4,)
    first2 = subset_demonstrations(td, num_episodes=2)
    assert first2.shape == (5,) and first2["episode"].unique().tolist() == [0, 1]
    assert subset_demonstrations(td, num_episodes=2, num_transitions=4).shape == (4,)
    with pytest.raises(ValueError, match="num_episodes"):
        subset_demonstrations(td, num_episodes=4)
    with pytest.raises(ValueError, match="num_transitions"):
        subset_demonstrations(td, num_transitions=0)


def test_subsample_keeps_every_kth_transition_of_each_episode():
    td = _demos(episodes=(20, 7, 1))
    td["position"] = torch.cat([torch.arange(20), torch.arange(7), torch.arange(1)])
    kept = subset_demonstrations(td, subsample=5, subsample_seed=3)
    for ep, length in enumerate((20, 7, 1)):
        pos = kept["position"][kept["episode"] == ep]
        assert pos.numel() >= 1, "every episode keeps a transition"
        offset = int(pos[0])
        assert offset < 5 and pos.tolist() == list(range(offset, length, 5)), (ep, pos.tolist())
    # the offsets are random per episode, fixed by the seed
    assert torch.equal(subset_demonstrations(td, subsample=5, subsample_seed=3)["position"], kept["position"])
    offsets = {int(subset_demonstrations(td, subsample=5, subsample_seed=s)["position"][0]) for s in range(10)}
    assert len(offsets) > 1
    assert subset_demonstrations(td, subsample=1).shape == td.shape
    # after num_episodes, before num_transitions
    assert subset_demonstrations(td, num_episodes=1, subsample=5).shape == (4,)
    assert subset_demonstrations(td, subsample=5, num_transitions=3).shape == (3,)
    for bad in (0, -2, 2.5, True):
        with pytest.raises(ValueError, match="subsample must be a positive integer"):
            subset_demonstrations(td, subsample=bad)


@pytest.mark.parametrize("task", ["pointmaze", "fetch_pick"])
def test_shipped_sets(task):
    assert task in available_demonstrations()
    env = make_env(task)
    td = load_demonstrations(task, env=env)
    meta = load_metadata(task)
    assert td.shape == (meta["num_transitions"],)
    assert meta["task"] == task and meta["env_id"] == TASKS[task].env_id
    assert meta["success_mean"] >= 0.95
    assert meta["command"].startswith("python recipes/collect_demos.py")
    assert load_demonstrations(task, num_episodes=10)["episode"].unique().numel() == 10
    assert load_demonstrations(task, num_transitions=1000).shape == (1000,)


def test_collect_episodes(maze_env, tmp_path):
    td = collect_episodes(maze_env, PointMazeExpert.from_env(maze_env), 2)
    assert td["episode"].unique().tolist() == [0, 1]
    assert td["next", "done"].sum() == 2
    validate_demonstrations(td, maze_env)
    save_demonstrations(td, tmp_path / "c")
    assert load_metadata(tmp_path / "c")["success_mean"] == 1.0


def test_collect_recipe(tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "recipes" / "tools" / "collect_demos.py"
    spec = importlib.util.spec_from_file_location("collect_demos", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    argv = ["--task", "pointmaze", "--expert", "planner", "--num-episodes", "2",
            "--output", str(tmp_path / "r")]
    meta = module.main(argv)
    assert meta["command"] == "python recipes/tools/collect_demos.py " + " ".join(argv)
    assert meta["num_episodes"] == 2 and meta["expert"] == "planner"


# ----- rejected inputs -------------------------------------------------------------------

@pytest.mark.parametrize(
    "key", ["observation", "action", "episode", ("next", "observation"), ("next", "done"),
            ("next", "terminated")],
)
def test_missing_key(key, tmp_path):
    td = _demos().exclude(key)
    with pytest.raises(ValueError, match="miss required key"):
        validate_demonstrations(td)
    with pytest.raises(ValueError, match="miss required key"):
        save_demonstrations(td, tmp_path / "x")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("key", ["observation", "action", ("next", "observation"),
                                 ("next", "reward")])
def test_non_finite(key, value):
    td = _demos()
    td[key][4, 0] = value
    with pytest.raises(ValueError, match=r"NaN/inf value\(s\), first at transition 4"):
        validate_demonstrations(td)


def test_empty(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        validate_demonstrations(_demos()[:0])
    with pytest.raises(ValueError, match="empty"):
        save_demonstrations(_demos()[:0], tmp_path / "x")


def test_not_a_tensordict_or_not_flat():
    with pytest.raises(ValueError, match="must be a TensorDict"):
        validate_demonstrations({"observation": torch.zeros(3, 2)})
    with pytest.raises(ValueError, match="flat batch"):
        validate_demonstrations(_demos((2, 2)).reshape(2, 2))


def test_bad_dtypes_and_episode():
    td = _demos()
    td["next", "done"] = td["next", "done"].float()
    with pytest.raises(ValueError, match="must be bool"):
        validate_demonstrations(td)
    td = _demos()
    td["observation"] = td["observation"].long()
    with pytest.raises(ValueError, match="floating point"):
        validate_demonstrations(td)
    td = _demos()
    td["episode"] = td["episode"].flip(0)
    with pytest.raises(ValueError, match="non-decreasing"):
        validate_demonstrations(td)
    td = _demos()
    td["episode"] = td["episode"].float()
    with pytest.raises(ValueError, match="integer"):
        validate_demonstrations(td)
    td = _demos()
    td["next", "observation"] = torch.zeros(td.shape[0], 5)
    with pytest.raises(ValueError, match="shapes differ"):
        validate_demonstrations(td)


def test_mismatch_with_env(maze_env, tmp_path):
    validate_demonstrations(_demos(), maze_env)
    with pytest.raises(ValueError, match=r"'observation' has shape \(7,\).*expects \(6,\)"):
        validate_demonstrations(_demos(obs_dim=7), maze_env)
    with pytest.raises(ValueError, match=r"'action' has shape \(3,\).*expects \(2,\)"):
        validate_demonstrations(_demos(act_dim=3), maze_env)
    td = _demos()
    td["observation"] = td["observation"].double()
    td["next", "observation"] = td["next", "observation"].double()
    with pytest.raises(ValueError, match="dtype torch.float64 but the env expects torch.float32"):
        validate_demonstrations(td, maze_env)
    path = save_demonstrations(_demos(obs_dim=7), tmp_path / "wrong")
    with pytest.raises(ValueError, match="shape"):
        load_demonstrations(path, env=maze_env)
    with pytest.raises(ValueError, match="shape"):
        load_demonstrations("fetch_pick", env=maze_env)


def test_unknown_set():
    with pytest.raises(ValueError, match="No demonstration set 'nope'"):
        load_demonstrations("nope")


# ----- Minari (local files only) ---------------------------------------------------------

def _minari_backend():
    import importlib.util

    if not any(importlib.util.find_spec(m) for m in ("h5py", "pyarrow")):
        pytest.skip("minari needs h5py or pyarrow (minari[hdf5] / minari[arrow]) to write data")


def test_minari_round_trip(tmp_path, monkeypatch):
    _minari_backend()
    from torchrl_fmirl.data.minari_io import from_minari, to_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    td = _demos()
    td["next", "truncated"] = torch.zeros_like(td["next", "done"])
    to_minari(td, "fmirl/synthetic/test-v0", algorithm_name="synthetic")
    back = from_minari("fmirl/synthetic/test-v0")
    for key in ("observation", "action", "episode", ("next", "reward"), ("next", "terminated"),
                ("next", "done"), ("next", "truncated")):
        assert torch.equal(back[key], td[key]), key
    # Minari keeps T + 1 observations per episode: next obs is exact only at the episode end
    ends = td["next", "done"].squeeze(-1)
    assert torch.equal(back["next", "observation"][ends], td["next", "observation"][ends])


@pytest.mark.xfail(strict=True, reason="torchrl 0.15's MinariExperienceReplay stores its data with memmap_like, "
                   "a contentless copy: every field reads 0 (why from_minari has its own reader)")
def test_torchrl_minari_reader_round_trips_a_written_set(tmp_path, monkeypatch):
    # an XPASS (strict: a failure) means torchrl's reader works: from_minari can read through it
    _minari_backend()
    from torchrl.data.datasets import MinariExperienceReplay

    from torchrl_fmirl.data.minari_io import to_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    td = _demos()
    td["next", "truncated"] = torch.zeros_like(td["next", "done"])
    to_minari(td, "fmirl/synthetic/test-v0", algorithm_name="synthetic")
    replay = MinariExperienceReplay("fmirl/synthetic/test-v0", batch_size=4, root=str(tmp_path / "torchrl"),
                                    download=False, load_from_local_minari=True)
    stored = replay.storage[:len(replay)]
    assert torch.equal(stored["observation"], td["observation"])
    assert torch.equal(stored["episode"], td["episode"])


def test_minari_missing_dataset(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    from torchrl_fmirl.data.minari_io import from_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with pytest.raises(ValueError, match="No local Minari dataset"):
        from_minari("fmirl/none/missing-v0")


def test_fraction_keeps_a_seeded_random_share_of_the_transitions_in_order():
    td = _demos(episodes=(20, 7, 13))
    td["position"] = torch.arange(40)
    kept = subset_demonstrations(td, fraction=0.5, fraction_seed=1)
    assert kept.shape == (20,)
    pos = kept["position"]
    assert torch.all(pos[1:] > pos[:-1]), "original order kept (episode ids stay sorted)"
    assert len(set(kept["episode"].tolist())) > 1, "parts of several episodes, not whole first episodes"
    assert pos.tolist() != list(range(20)), "a random share, not the first half"
    assert torch.equal(subset_demonstrations(td, fraction=0.5, fraction_seed=1)["position"], pos)
    assert not torch.equal(subset_demonstrations(td, fraction=0.5, fraction_seed=2)["position"], pos)
    assert subset_demonstrations(td, fraction=1.0).shape == td.shape
    # applied last: after num_episodes and num_transitions
    assert subset_demonstrations(td, num_episodes=2, fraction=0.5).shape == (13,)
    assert subset_demonstrations(td, num_transitions=10, fraction=0.3).shape == (3,)
    for bad in (0, 1.5, -0.1, True, "half"):
        with pytest.raises(ValueError, match="fraction must be in"):
            subset_demonstrations(td, fraction=bad)
    with pytest.raises(ValueError, match="keeps none"):
        subset_demonstrations(td, fraction=0.01)


def test_demonstration_score_is_the_level_of_the_whole_episodes_a_subset_touches(tmp_path):
    """Catches the anchor of a normalized score taken from the whole set (a run on one episode
    measured against episodes it never saw) or from the kept transitions only (a cut episode's
    partial return)."""
    from torchrl_fmirl.data import demonstration_score

    td = _demos()  # episodes of 3, 2 and 4 transitions
    td["next", "reward"] = (td["episode"].float() + 1).unsqueeze(-1)  # returns 3, 4, 12
    td["next", "success"][4] = False  # episode 1 ends unsuccessful
    path = save_demonstrations(td, tmp_path / "set", {"task": "pointmaze"})
    assert demonstration_score(path, "return") == pytest.approx(19 / 3) == load_metadata(path)["return_mean"]
    assert demonstration_score(path, "return", num_episodes=1) == pytest.approx(3.0)
    assert demonstration_score(path, "return", num_transitions=4) == pytest.approx(3.5)  # not (3 + 2) / 2
    assert demonstration_score(path, "success", num_episodes=2) == pytest.approx(0.5)
    kept = load_demonstrations(path, fraction=0.3, fraction_seed=0)["episode"].unique()
    want = torch.tensor([3.0, 4.0, 12.0])[kept].mean()
    assert demonstration_score(path, "return", fraction=0.3, fraction_seed=0) == pytest.approx(float(want))
    with pytest.raises(ValueError, match="metric must be one of"):
        demonstration_score(path, "reward")
