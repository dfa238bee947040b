"""The lines a run prints: readable numbers, the return not repeated, one line per evaluation."""
import logging

from torchrl_fmirl.training.run import console_logging, final_line, log, progress_line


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
