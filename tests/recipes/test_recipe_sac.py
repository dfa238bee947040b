"""End-to-end smoke tests of recipes/fmirl_sac.py (subprocesses): the off-policy FM-IRL student
built from the same discriminator, reward transform and regularizer as the PPO recipe."""
import json
from pathlib import Path

import pytest
import torch

from conftest import run_recipe

pytestmark = pytest.mark.slow  # subprocess smokes: `python -m pytest -m slow` (.ci/run's second step)

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "fmirl_sac.py"
def run_sac(args, run_dir, timeout=300):
    """The SAC recipe's tiny run (:data:`conftest.TINY`) with ``args``, in ``run_dir``."""
    return run_recipe("fmirl_sac", args, run_dir, timeout=timeout)


def check_sac_run(run_dir: Path, metric: str, frames: int) -> dict:
    for name in ("checkpoint.pt", "student.pt2", "metrics.json", "learning_curve.png", "hydra/config.yaml"):
        assert (run_dir / name).exists(), name
    # the buffer saved with the newest checkpoint, which names it
    record = torch.load(run_dir / "checkpoint.pt", weights_only=True)["replay_buffer"]
    assert record["frames"] == frames and len(list(run_dir.glob(f"replay_buffer.frames-{frames}.{record['id']}"))) == 1
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["summary"]["frames"] == frames and f"eval/{metric}_mean" in metrics["summary"]["final"]
    trained = [r for r in metrics["history"] if "train/loss_actor" in r]
    assert trained, "no SAC update happened"
    for key in ("train/loss_qvalue", "train/loss_fm_regularization", "train/learned_reward_mean", "disc/d_expert"):
        assert key in trained[-1], key
    assert all(torch.isfinite(torch.tensor(v)) for v in trained[-1].values())
    student = torch.export.load(str(run_dir / "student.pt2")).module()
    obs_dim = torch.load(run_dir / "checkpoint.pt", weights_only=True)["discriminator"]["observation_loc"].shape[0]
    assert torch.isfinite(student(torch.zeros(3, obs_dim))).all()
    return metrics


def test_sac_student_on_a_success_task(tmp_path):
    run_dir = tmp_path / "maze"
    proc = run_sac(["task=pointmaze", "collector.total_frames=400"], run_dir)
    assert "final eval" in proc.stdout
    metrics = check_sac_run(run_dir, "success", 400)
    assert metrics["summary"]["command"].startswith("python recipes/fmirl_sac.py")
    trained = [r for r in metrics["history"] if "train/loss_fm_regularization" in r]
    assert trained[-1]["train/loss_fm_regularization"] > 0  # β > 0: the regularizer is active


def test_sac_student_on_a_return_task_resumes_with_its_replay_buffer(tmp_path):
    run_dir = tmp_path / "hopper"
    run_sac(["task=hopper", "collector.total_frames=200", "task.max_episode_steps=50"], run_dir)
    check_sac_run(run_dir, "return", 200)
    proc = run_sac(["--resume", str(run_dir), "collector.total_frames=400"], run_dir)
    assert "resumed" in proc.stdout
    metrics = check_sac_run(run_dir, "return", 400)
    assert [r["frames"] for r in metrics["history"] if "time/fps" in r] == [100, 200, 300, 400]
    # the buffer came back: the first SAC update after resuming needs >= batch_size transitions
    assert "train/loss_actor" in next(r for r in metrics["history"] if r["frames"] == 300)


@pytest.mark.parametrize("method", ["gail", "airl"])
def test_sac_student_with_baseline_discriminators(tmp_path, method):
    run_dir = tmp_path / method
    run_sac([f"method={method}", "task=pointmaze", "collector.total_frames=300"], run_dir)
    metrics = check_sac_run(run_dir, "success", 300)
    rows = [r for r in metrics["history"] if "train/loss_fm_regularization" in r]
    assert rows[-1]["train/loss_fm_regularization"] == 0
