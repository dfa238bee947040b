"""The lines a run prints: readable numbers, the return not repeated, one line per evaluation."""
import logging

from torchrl_fmirl.training.console import (
    console_logging,
    final_line,
    log,
    progress_line,
)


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
    from torchrl_fmirl.training.run import reproducing_command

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


def test_help_names_the_flags_hydra_does_not_know(monkeypatch, capsys):
    """`fmirl-ppo --help` prints --resume and --config-dir before Hydra's help (the main it then runs)."""
    from torchrl_fmirl.training.cli import (
        recipe_cli,
        resume_help,
    )

    assert resume_help("fm_policy_rl").startswith("fmirl-fm-policy (python recipes/fm_policy_rl.py) [--resume RUN_DIR]")
    ran = []
    # recipe_cli marks the process as a command (config errors end it in one line): restored after the test
    monkeypatch.setattr("torchrl_fmirl.training.cli._FROM_CLI", False)
    monkeypatch.setattr("sys.argv", ["fmirl-ppo", "--help"])
    recipe_cli(lambda: ran.append(True), "fmirl_ppo")
    out = capsys.readouterr().out
    assert ran and out.startswith("fmirl-ppo (python recipes/fmirl_ppo.py) [--resume RUN_DIR]")
    assert "--config-dir" in out
    monkeypatch.setattr("sys.argv", ["fmirl-ppo", "seed=1"])
    recipe_cli(lambda: None, "fmirl_ppo")
    assert "--resume" not in capsys.readouterr().out


def test_a_resume_without_env_state_says_why_for_its_backend():
    """A direct-backend run lacks env state only in an old checkpoint; it is not told to use the direct backend."""
    from torchrl_fmirl.training.console import resume_env_line

    direct = resume_env_line("direct", 7)
    assert "older version" in direct and "collector.backend=direct" not in direct and "(seed 7)" in direct
    assert "only collector.backend=direct resumes exactly" in resume_env_line("process", 7)
