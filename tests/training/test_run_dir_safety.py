"""A run directory is data: ``--resume`` takes no config code from it, and no write of a run leaves
it (links, concurrent starts). Each case is one a hostile run directory was seen to exploit."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from torchrl_fmirl.training.checkpoint import save_checkpoint
from torchrl_fmirl.training.cli import rewrite_resume_flag
from torchrl_fmirl.training.loggers import plot_learning_curve
from torchrl_fmirl.training.run_dir import acquire_run_lock

ROOT = Path(__file__).resolve().parents[2]
RECIPE = str(ROOT / "recipes" / "fmirl_ppo.py")


def _run_dir(path: Path, overrides: list[str]) -> Path:
    (path / "hydra").mkdir(parents=True)
    save_checkpoint({"frames": 0}, path / "checkpoint.pt")
    (path / "hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    return path


def _evil_preset(folder: Path, marker: Path) -> Path:
    """A preset whose Hydra callback would create ``marker`` (builtins.open(path, 'w')) when Hydra loads it."""
    folder.mkdir(parents=True, exist_ok=True)
    preset = folder / "evil.yaml"
    preset.write_text(yaml.safe_dump({"hydra": {"callbacks": {"x": {"_target_": "builtins.open",
                                                                      "file": str(marker), "mode": "w"}}}}))
    return preset


@pytest.mark.parametrize("choice", ["task=../../../{run}/presets/evil", "task={run}/presets/evil",
                                    "task=evil", "profile=../presets/evil"])
def test_resume_refuses_a_group_choice_that_is_a_path_or_no_option(tmp_path, choice):
    run = tmp_path / "runs" / "X"
    marker = tmp_path / "pwned"
    _evil_preset(run / "presets", marker)
    _run_dir(run, [choice.format(run=run), "seed=1"])
    with pytest.raises(SystemExit, match=r"--resume: .*overrides.yaml: group choice (task|profile)=.* refused"):
        rewrite_resume_flag([RECIPE, "--resume", str(run)], recipe="fmirl_ppo")
    assert not marker.exists()
    # the same choice given on the resume command line is refused too
    plain = _run_dir(tmp_path / "plain", ["seed=1"])
    with pytest.raises(SystemExit, match="the command line: group choice"):
        rewrite_resume_flag([RECIPE, "--resume", str(plain), choice.format(run=run)], recipe="fmirl_ppo")


def test_resume_accepts_the_recipes_options_and_those_of_a_named_config_dir(tmp_path):
    run = _run_dir(tmp_path / "run", ["task=pointmaze", "method=gail", "protocol=paper", "seed=1"])
    assert rewrite_resume_flag([RECIPE, "--resume", str(run)], recipe="fmirl_ppo")[1:4] == [
        "task=pointmaze", "method=gail", "protocol=paper"]
    mine = tmp_path / "my_tasks"
    (mine / "task").mkdir(parents=True)
    (mine / "task" / "my_task.yaml").write_text("name: my_task\n")
    own = _run_dir(tmp_path / "own", ["task=my_task"])
    sources = [{"path": str(mine), "schema": "file", "provider": "command-line"}]
    (own / "hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"runtime": {"config_sources": sources}}}))
    argv = rewrite_resume_flag([RECIPE, "--resume", str(own), "--config-dir", str(mine)], recipe="fmirl_ppo")
    assert argv[1:4] == ["--config-dir", str(mine), "task=my_task"]


def test_resume_never_takes_a_config_dir_from_the_run_directory_unnamed(tmp_path):
    outside = tmp_path / "somewhere"
    marker = tmp_path / "pwned"
    _evil_preset(outside / "task", marker)
    run = _run_dir(tmp_path / "run", ["task=evil"])
    sources = [{"path": str(outside), "schema": "file", "provider": "command-line"}]
    (run / "hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"runtime": {"config_sources": sources}}}))
    with pytest.raises(SystemExit, match=rf"started with --config-dir {outside} .*taken only when this command "
                                         rf"names it: --resume {run} --config-dir {outside}"):
        rewrite_resume_flag([RECIPE, "--resume", str(run)], recipe="fmirl_ppo")
    assert not marker.exists()


@pytest.mark.parametrize("name", [".lock", "metrics.json", "fmirl_ppo.log", "logs/x/scalars/a.csv",
                                  "hydra/config.yaml"])
def test_a_link_out_of_the_run_directory_is_refused_before_anything_is_written(tmp_path, name):
    target = tmp_path / "victim.txt"
    target.write_text("precious")
    run = tmp_path / "run"
    link = run / name
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(target)
    with pytest.raises(RuntimeError, match=rf"{link} is a symbolic link to {target}, outside the run directory"):
        acquire_run_lock(run)
    with pytest.raises(SystemExit, match="symbolic link"):  # a fresh run into it: refused before Hydra
        rewrite_resume_flag([RECIPE, f"hydra.run.dir={run}"], recipe="fmirl_ppo")
    assert target.read_text() == "precious"


def test_links_that_stay_inside_are_kept(tmp_path):
    run = tmp_path / "run"
    (run / "wandb" / "run-1").mkdir(parents=True)
    (run / "wandb" / "latest-run").symlink_to(run / "wandb" / "run-1")  # what wandb leaves
    acquire_run_lock(run)


def test_the_learning_curve_replaces_a_link_rather_than_writing_through_it(tmp_path):
    target = tmp_path / "victim.txt"
    target.write_text("precious")
    png = tmp_path / "learning_curve.png"
    png.symlink_to(target)
    plot_learning_curve([{"frames": 0, "eval/return_mean": 1.0}, {"frames": 10, "eval/return_mean": 2.0}], png,
                        "return")
    assert target.read_text() == "precious" and not png.is_symlink() and png.read_bytes()[:4] == b"\x89PNG"
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".tmp"] == []


_HOLD = """
import sys, time
from torchrl_fmirl.training.cli import rewrite_resume_flag
rewrite_resume_flag([sys.argv[1], sys.argv[2]], recipe="fmirl_ppo")
print("locked", flush=True)
time.sleep(60)
"""


# two recipe subprocesses each: the two other spellings of the override are slow smokes
@pytest.mark.parametrize("flag", ["hydra.run.dir=", pytest.param("++hydra.run.dir=", marks=pytest.mark.slow),
                                  pytest.param("+hydra.run.dir=", marks=pytest.mark.slow)])
def test_a_second_start_into_a_new_run_directory_is_refused_before_hydra_writes(tmp_path, flag):
    run = tmp_path / "new_run"  # does not exist yet: the first start creates and locks it
    first = subprocess.Popen([sys.executable, "-c", _HOLD, RECIPE, f"{flag}{run}"], stdout=subprocess.PIPE,
                             text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert first.stdout.readline().strip() == "locked"
        assert (run / ".lock").read_text() == str(first.pid)
        with pytest.raises(SystemExit, match=rf"run directory {run} is in use by another process \(pid {first.pid}"):
            rewrite_resume_flag([RECIPE, f"{flag}{run}"], recipe="fmirl_ppo")
        assert not (run / "hydra").exists(), "the second start wrote nothing into the live run"
    finally:
        first.kill()
        first.wait()
