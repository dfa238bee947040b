"""Two end-to-end runs of recipes/fmirl_ppo.py that must log the same losses: the helpers of the
tests that check a fast path against its plain path on the whole recipe."""
import json
from pathlib import Path

import pytest

from conftest import run_recipe

# the PPO recipe's tiny run (conftest.TINY) cut to 2 iterations of 256 frames on 20-step episodes
COMPARED = ["collector.total_frames=512", "discriminator.pretrain_steps=5", "eval.final_episodes=1",
            "task.max_episode_steps=20", "logger.backend="]


def training_rows(run_dir: Path, overrides: list[str]) -> list[dict]:
    """The history rows with PPO losses of one tiny recipe run in ``run_dir``."""
    run_recipe("fmirl_ppo", [*COMPARED, *overrides], run_dir, timeout=600)
    history = json.loads((run_dir / "metrics.json").read_text())["history"]
    return [r for r in history if "train/loss_objective" in r]


def assert_same_logs(tmp_path: Path, common: list[str], switched_off: list[str], keys: tuple[str, ...]) -> None:
    """The recipe with its defaults and with ``switched_off`` logs the same ``keys`` at each iteration."""
    fast = training_rows(tmp_path / "fast", common)
    plain = training_rows(tmp_path / "plain", [*common, *switched_off])
    assert len(fast) == len(plain) == 2
    for rf, rp in zip(fast, plain):
        for key in keys:
            assert rf[key] == pytest.approx(rp[key], rel=1e-4, abs=1e-5), key
