"""The ``protocol`` config group: ``ours`` keeps each task preset's demonstrations, ``paper`` cuts the
authors' amounts, the same for every recipe, and a run's seed draws its share."""
from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from conftest import compose_recipe
from torchrl_fmirl.data import load_demonstrations, load_metadata, subset_options
from torchrl_fmirl.training.config_schema import check_config

# task -> (shipped set, transitions kept at seed 0) under protocol=paper
PAPER = {"pointmaze": ("pointmaze", 1016), "fetch_pick": ("fetch_pick", 5000),
         "hand_rotate": ("hand_rotate_sampled", 5000), "hopper": ("hopper_sampled", 1000),
         "walker2d": ("walker2d_sampled", 1000), "antgoal": ("antgoal_sampled", 756)}


def test_protocol_ours_is_the_default_and_leaves_the_presets_demonstrations():
    for recipe in ("fmirl_ppo", "fmirl_sac", "bc", "fm_policy_rl"):
        cfg = compose_recipe(recipe=recipe)
        assert cfg.protocol == "ours"
        assert cfg.demos.fraction is None and cfg.demos.name == cfg.task.name
    default = compose_recipe()
    assert (default.demos.num_episodes, default.demos.subsample) == (4, 20)  # the embedded default's 200 pairs


@pytest.mark.parametrize("task", sorted(PAPER))
def test_protocol_paper_cuts_the_authors_amount_the_same_for_the_rl_and_bc_recipes(task):
    name, size = PAPER[task]
    demos = []
    for recipe in ("fmirl_ppo", "bc"):
        cfg = compose_recipe(f"task={task}", "protocol=paper", recipe=recipe)
        check_config(cfg, recipe)
        assert cfg.demos.name == name and cfg.demos.subsample is None
        demos.append(OmegaConf.to_container(cfg.demos, resolve=True))
    assert demos[0] == demos[1], "FP/DP train on what the online methods see"
    td = load_demonstrations(demos[0]["name"], **subset_options(demos[0]))
    assert td.shape[0] == size


def test_the_embedded_default_under_protocol_paper_is_one_sampled_hopper_trajectory():
    cfg = compose_recipe("protocol=paper")
    td = load_demonstrations(cfg.demos.name, **subset_options(cfg.demos))
    assert td.shape[0] == 1000 and td["episode"].unique().numel() == 1
    assert load_metadata(cfg.demos.name)["actions"] == "sampled"


def test_each_seed_draws_its_own_share():
    a, b = (compose_recipe("task=fetch_pick", "protocol=paper", f"seed={s}") for s in (1, 2))
    assert (a.demos.fraction_seed, b.demos.fraction_seed) == (1, 2)
    ta, tb = (load_demonstrations(c.demos.name, **subset_options(c.demos)) for c in (a, b))
    assert ta.shape == tb.shape and not (ta["observation"] == tb["observation"]).all()


def test_protocol_paper_refuses_a_task_without_its_section(tmp_path):
    cfg = OmegaConf.to_container(compose_recipe("task=hopper", "protocol=paper"))
    del cfg["task"]["paper_protocol"]
    with pytest.raises(ValueError, match="protocol=paper reads the task preset's `paper_protocol:`"):
        check_config(OmegaConf.create(cfg), "fmirl_ppo")


def test_protocol_paper_runs_are_measured_against_the_episode_they_train_on():
    """Catches the "1" of Walker2d's normalized score taken from the sampled set's whole mean
    (4,823) when protocol=paper trains on its first episode only (4,915)."""
    from torchrl_fmirl.data import episode_returns
    from torchrl_fmirl.training.task import task_demonstration_score

    cfg = compose_recipe("task=walker2d", "protocol=paper")
    one = load_demonstrations(cfg.demos.name, num_episodes=1)
    assert task_demonstration_score(cfg) == pytest.approx(float(episode_returns(one)[0]))
    assert abs(task_demonstration_score(cfg) - load_metadata(cfg.demos.name)["return_mean"]) > 50


def test_a_run_records_which_files_and_subset_it_trained_on(tmp_path):
    """The summary's ``demos`` names the set, its manifest digest and the subset: catches two runs
    on different files (a re-generated set under the same name) or subsets looking alike."""
    import shutil

    from torchrl_fmirl.data import demonstration_digest
    from torchrl_fmirl.data.manifest import write_manifest
    from torchrl_fmirl.data.store import SHIPPED_DIR
    from torchrl_fmirl.training.task import task_demonstration_record

    cfg = compose_recipe("task=walker2d", "protocol=paper")
    record = task_demonstration_record(cfg)
    assert record == {"name": "walker2d_sampled", "manifest_sha256": demonstration_digest("walker2d_sampled"),
                      "num_episodes": 1}
    assert task_demonstration_record(compose_recipe("task=walker2d"))["manifest_sha256"] != record["manifest_sha256"]
    copy = shutil.copytree(SHIPPED_DIR / "walker2d_sampled", tmp_path / "set")
    assert demonstration_digest(copy) == record["manifest_sha256"]  # the same files: the same digest
    meta = copy / "metadata.json"
    meta.write_text(meta.read_text().replace('"seed": 0', '"seed": 1'))
    write_manifest(copy)
    assert demonstration_digest(copy) != record["manifest_sha256"]
