"""The lines a run prints: readable numbers, the return not repeated, one line per evaluation."""
import logging
import sys
from pathlib import Path

import pytest

from torchrl_fmirl.training.console import (
    console_logging,
    final_line,
    log,
    progress_line,
)

ROOT = Path(__file__).resolve().parents[2]


def test_final_line_rounds_and_does_not_repeat_the_return():
    success = final_line({"eval/success_mean": 0.85000001, "eval/success_std": 0.357, "eval/return_mean": 0.85},
                         "success", 20, untrained=0.10000000149011612, demo_score=1.0)
    assert success == ("final eval (20 episodes, deterministic policy): success 0.850 ± 0.357 | return 0.850 | "
                       "untrained 0.100 | demonstrations 1.000")
    ret = final_line({"eval/return_mean": 3030.123, "eval/return_std": 20.5}, "return", 20, 12.3, None)
    assert ret == ("final eval (20 episodes, deterministic policy): return 3,030.1 ± 20.5 | untrained 12.3 "
                   "| demonstrations —")


def test_progress_line_shows_frames_speed_score_and_d():
    row = {"frames": 40960, "time/fps": 512.3, "eval/success_mean": 0.6, "eval/success_std": 0.49,
           "disc/d_expert": 0.714, "disc/d_agent": 0.3, "time/elapsed_s": 80.0}
    assert progress_line(row, 204800, "success") == ("frames 40,960/204,800 | 512 fps | eval success 0.600 ± 0.490 | "
                                                      "D_expert 0.71 D_agent 0.30 | 1.3 min")
    assert "D_expert" not in progress_line({"frames": 1, "eval/return_mean": 5.0}, 10, "return")  # BC, no D
    # a return's std has the return's decimals, whatever its size (was "± 3.321")
    assert progress_line(
        {"frames": 1, "eval/return_mean": 3097.61, "eval/return_std": 3.321}, 10, "return").endswith("3,097.6 ± 3.3")


def test_messages_reach_stdout_outside_hydra(capsys, monkeypatch):
    monkeypatch.setattr(logging.getLogger(), "handlers", [])
    monkeypatch.setattr(log, "handlers", [])
    console_logging()
    log.info("hello from a run")
    assert "hello from a run" in capsys.readouterr().out


def test_metrics_record_the_command_the_run_was_started_with(monkeypatch):
    # an installed user reruns `fmirl-ppo ...`, not a path inside a checkout they do not have
    from torchrl_fmirl.training.cli import reproducing_command

    monkeypatch.setattr("sys.argv", ["/venv/bin/fmirl-ppo", "task=hopper", "seed=1"])
    assert reproducing_command("recipes/fmirl_ppo.py") == "fmirl-ppo task=hopper seed=1"
    monkeypatch.setattr("sys.argv", ["recipes/fmirl_ppo.py", "task=hopper"])
    assert reproducing_command("recipes/fmirl_ppo.py") == "python recipes/fmirl_ppo.py task=hopper"


def test_a_line_logged_while_the_bar_shows_goes_above_it(monkeypatch, capsys):
    """On a terminal the evaluation line goes through tqdm's write (above the bar), not onto the bar's
    line; with the bar off (no terminal) it is an ordinary log record."""
    import io
    import sys

    from tqdm import tqdm
    from tqdm.std import tqdm as std_tqdm

    from torchrl_fmirl.training.console import log_beside_bar

    written = []
    monkeypatch.setattr(std_tqdm, "write", classmethod(lambda cls, s, file=None, end="\n", nolock=False:
                                                        written.append(s)))
    monkeypatch.setattr(logging.getLogger(), "handlers", [])
    monkeypatch.setattr(log, "handlers", [logging.StreamHandler(sys.stdout)])
    monkeypatch.setattr(log, "level", logging.INFO)
    bar = tqdm(total=10, disable=False, file=io.StringIO())
    log_beside_bar(bar, "frames 10/100 | eval return 5.0")
    assert written == ["frames 10/100 | eval return 5.0"]
    bar.close()
    log_beside_bar(tqdm(total=10, disable=True), "frames 20/100")
    assert written == ["frames 10/100 | eval return 5.0"] and "frames 20/100" in capsys.readouterr().out


def test_teacher_pretraining_logs_its_progress_off_a_terminal(caplog):
    """Off a terminal (tqdm's bar disabled) pre-training says it started and reports each fifth."""
    import torch
    from tensordict import TensorDict

    from torchrl_fmirl import FlowMatchingDiscriminator
    from torchrl_fmirl.training.steps import pretrain_teacher

    disc = FlowMatchingDiscriminator(3, 2, hidden_dim=16, num_layers=1)
    demos = TensorDict({"observation": torch.randn(40, 3), "action": torch.rand(40, 2) * 2 - 1}, [40])
    disc.fit_normalization(demos["observation"], demos["action"])
    with caplog.at_level(logging.INFO, logger="torchrl_fmirl"):
        pretrain_teacher(disc, torch.optim.Adam(disc.parameters()), demos, steps=10, batch_size=8)
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("teacher pre-training")]
    assert lines[0] == "teacher pre-training: 10 steps of batch 8 on the demonstrations"
    steps = [line.split(",")[0] for line in lines[1:]]
    assert steps == [f"teacher pre-training: step {k}/10" for k in (2, 4, 6, 8, 10)]


@pytest.mark.parametrize("recipe, groups, absent", [
    ("fmirl_ppo", {"task", "protocol", "profile", "scale", "method", "discriminator", "student"}, ("algo",)),
    ("fm_policy_rl", {"task", "protocol", "algo", "discriminator"}, ("method", "student", "profile")),
])
def test_help_shows_the_flags_hydra_does_not_know_and_only_the_recipe_s_groups(monkeypatch, capsys, recipe, groups,
                                                                               absent):
    """`fmirl-ppo --help` prints --resume and --config-dir, this recipe's own groups (Hydra's help
    lists every group of the shared config folder: `algo` of fm_policy_rl, `student: sac`) and
    the config composed with the overrides given beside --help; the recipe itself does not run."""
    from torchrl_fmirl.training.cli import recipe_cli, resume_help

    assert resume_help("fm_policy_rl").startswith("fmirl-fm-policy (python recipes/fm_policy_rl.py) [--resume RUN_DIR]")
    ran = []

    def main():
        ran.append(True)

    config_dir = ROOT / "recipes" / "config"
    # recipe_cli finds the config folder beside the file of the recipe's main: a stand-in file
    fake = config_dir.parent / f"{recipe}.py"
    main.__code__ = main.__code__.replace(co_filename=str(fake))
    monkeypatch.setattr("torchrl_fmirl.training.cli._FROM_CLI", False)  # recipe_cli marks the process a command
    monkeypatch.setattr("sys.argv", [recipe, "task=pointmaze", "--help"])
    recipe_cli(main, recipe)
    out = capsys.readouterr().out
    assert not ran
    command = resume_help(recipe).splitlines()[0]
    assert out.startswith(command) and "--config-dir" in out
    listed = {line.split(":")[0].strip() for line in out.split("== Config groups (group=option) ==\n")[1]
              .split("\n\n")[0].splitlines()}
    assert listed == groups and not set(absent) & listed
    assert "pointmaze (chosen)" in out and "\n  name: pointmaze\n" in out
    if "student" in groups:
        assert "  student: ppo (chosen)\n" in out
    monkeypatch.setattr("sys.argv", [recipe, "seed=1"])
    recipe_cli(main, recipe)
    assert ran and "--resume" not in capsys.readouterr().out


def test_bc_help_shows_its_two_groups(monkeypatch, capsys):
    sys.path.insert(0, str(ROOT / "recipes"))
    import bc

    monkeypatch.setattr("sys.argv", ["fmirl-bc", "--help"])
    bc.cli()
    out = capsys.readouterr().out
    assert out.startswith("fmirl-bc (python recipes/bc.py) [--resume RUN_DIR]")  # one --resume contract
    assert "  task: " in out and "  protocol: ours (chosen), paper" in out and "  algo:" not in out


def test_a_resume_without_env_state_says_why_for_its_backend():
    """A direct-backend run lacks env state only in an old checkpoint; it is not told to use the direct backend."""
    from torchrl_fmirl.training.console import resume_env_line

    direct = resume_env_line("direct", 7)
    assert "older version" in direct and "collector.backend=direct" not in direct and "(seed 7)" in direct
    assert "only collector.backend=direct resumes exactly" in resume_env_line("process", 7)
