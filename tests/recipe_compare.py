"""Two end-to-end runs of recipes/fmirl_ppo.py that must log the same losses: the helpers of the
tests that check a fast path against its plain path on the whole recipe."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# pointmaze, 2 iterations of 256 frames, tiny networks: a few seconds per run
TINY = ["task=pointmaze", "collector.total_frames=512", "collector.frames_per_batch=256", "env.num_envs=2",
        "ppo.epochs=2", "ppo.num_minibatches=4", "ppo.hidden_sizes=[32,32]", "discriminator.hidden_dim=32",
        "discriminator.num_layers=2", "discriminator.batch_size=64", "discriminator.pretrain_steps=5",
        "reward.num_samples=4", "fm.steps=4", "eval.episodes=1", "eval.final_episodes=1",
        "task.max_episode_steps=20", "logger.backend="]


METHOD_KINDS = {"fmirl": "fm", "survival": "fm", "drail": "drail", "gail": "gail", "airl": "airl", "wail": "wail",
                "vail": "vail"}


def for_method(overrides: list[str], args: list[str]) -> list[str]:
    """``overrides`` fitted to the discriminator kind ``args`` select (``method=...``): each kind's
    section refuses another kind's keys, so the FM teacher's size keys become a small MLP
    (``discriminator.hidden_sizes=[32]``) for the MLP kinds and its other own keys are dropped."""
    from dataclasses import fields

    from torchrl_fmirl.training import DISCRIMINATOR_CONFIGS

    method = next((a.split("=", 1)[1] for a in args if a.startswith("method=")), "fmirl")
    own = {f.name for f in fields(DISCRIMINATOR_CONFIGS[METHOD_KINDS[method]])}
    kept = [o for o in overrides if not o.startswith("discriminator.") or o.split("=")[0].split(".", 1)[1] in own]
    if "hidden_sizes" in own and len(kept) < len(overrides):
        kept.append("discriminator.hidden_sizes=[32]")
    return kept


def training_rows(run_dir: Path, overrides: list[str]) -> list[dict]:
    """The history rows with PPO losses of one tiny recipe run in ``run_dir``."""
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "fmirl_ppo.py"), *TINY, *overrides,
                           f"hydra.run.dir={run_dir}"], capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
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
