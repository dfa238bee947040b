"""Reliability: every bad input fails at the boundary with a clear error, losses stay finite
under adversarial weights, pickles are refused, and killed runs resume cleanly."""
import json
import os
import pickle
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from bad_input_cases import CASES, expected_exception
from torchrl_fmirl import FlowMatchingDiscriminator, FlowMatchingDiscriminatorLoss, FMRewardTransform
from torchrl_fmirl.testing import make_discriminator_batch
from torchrl_fmirl.training import load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("boundary, what, call, exc, message", CASES, ids=[f"{c[0]}: {c[1]}" for c in CASES])
def test_bad_input_gets_a_clear_error(boundary, what, call, exc, message):
    with pytest.raises(expected_exception(exc), match=message):
        call()


def test_docs_table_lists_every_case():
    table = (ROOT / "docs" / "reliability.md").read_text()
    for boundary, what, *_ in CASES:
        assert f"| {boundary} | {what} |" in table, f"docs/reliability.md lacks: {boundary} / {what}"


@pytest.mark.parametrize("scale", [1e4, 1e12, 1e30])
def test_losses_and_rewards_finite_under_adversarial_weights(scale):
    disc = FlowMatchingDiscriminator(4, 2, hidden_dim=16, num_layers=2, temperature=0.01)
    with torch.no_grad():
        for p in disc.parameters():
            p.copy_(torch.randn_like(p).sign() * scale)
    out = FlowMatchingDiscriminatorLoss(disc, fm_bc_coeff=1.0, fm_agent_coeff=1.0)(
        make_discriminator_batch(4, 2, 32, 32, seed=0, agent_shift=1e3)
    )
    for key, value in out.items():
        assert torch.isfinite(value).all(), key
    for kind in ("airl", "gail", "airl_positive", "raw"):
        r = FMRewardTransform(disc, reward_type=kind, num_samples=3).reward(1e6 * torch.randn(16, 4), torch.randn(16, 2))
        assert torch.isfinite(r).all(), kind


class _Exploit:
    def __reduce__(self):
        return (os.system, ("touch /tmp/torchrl_fmirl_pwned",))


def test_malicious_pickle_checkpoint_is_refused(tmp_path):
    marker = Path("/tmp/torchrl_fmirl_pwned")
    marker.unlink(missing_ok=True)
    bad = tmp_path / "checkpoint.pt"
    torch.save({"model": _Exploit()}, bad)  # a real pickle payload inside a torch file
    with pytest.raises(pickle.UnpicklingError):
        load_checkpoint(bad)
    assert not marker.exists()
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(_Exploit()))
    with pytest.raises(pickle.UnpicklingError):
        load_checkpoint(raw)
    assert not marker.exists()


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint({"step": torch.tensor(1)}, path)

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("killed mid-write")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint({"step": torch.tensor(2)}, path)
    monkeypatch.undo()
    assert int(load_checkpoint(path)["step"]) == 1  # the old checkpoint is intact
    assert not list(tmp_path.glob("*.tmp"))  # and no temporary file is left behind


def test_replay_buffer_save_swaps_whole_folders_and_survives_a_killed_swap(tmp_path):
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from tensordict import TensorDict

    from torchrl_fmirl.training import load_replay_buffer, save_replay_buffer

    def buffer(values=()):
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(8), batch_size=2)
        if len(values):
            rb.extend(TensorDict({"x": torch.tensor(values, dtype=torch.float32)}, [len(values)]))
        return rb

    path = tmp_path / "replay_buffer"
    assert load_replay_buffer(buffer(), path) is False  # nothing saved yet
    save_replay_buffer(buffer([1.0, 2.0]), path, frames=2)
    save_replay_buffer(buffer([1.0, 2.0, 3.0]), path, frames=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay_buffer"]  # no .tmp / .old left
    rb = buffer()
    assert load_replay_buffer(rb, path) == 3 and len(rb) == 3
    os.replace(path, tmp_path / "replay_buffer.old")  # a writer killed between its two renames
    rb = buffer()
    assert load_replay_buffer(rb, path) == 3 and len(rb) == 3  # the previous copy is used
    save_replay_buffer(buffer([5.0]), path, frames=4)  # the next save goes straight into place
    rb = buffer()
    assert load_replay_buffer(rb, path) == 4 and rb[:]["x"].tolist() == [5.0]
    assert not (tmp_path / "replay_buffer.old").exists()


def test_killed_at_random_moments_then_resumed(tmp_path):
    """kill -9 three times at random moments; each time the checkpoint loads, and the final
    metrics have every iteration exactly once."""
    sys.path.insert(0, str(ROOT / "tests"))
    from test_recipes import RECIPE, TINY

    run_dir = tmp_path / "run"
    args = [*TINY, "task=pointmaze", "collector.total_frames=3072", "checkpoint.interval_batches=1",
            "logger.backend=", f"hydra.run.dir={run_dir}"]
    env = {**os.environ, "WANDB_MODE": "offline"}
    rng = random.Random(0)
    ckpt = run_dir / "checkpoint.pt"
    last_frames = 0
    for attempt in range(3):
        cmd = [sys.executable, str(RECIPE), *args] if attempt == 0 else [sys.executable, str(RECIPE), "--resume", str(run_dir)]
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 180
        while time.time() < deadline and proc.poll() is None:
            if ckpt.exists() and load_checkpoint(ckpt)["frames"] > last_frames:
                break
            time.sleep(0.1)
        time.sleep(rng.uniform(0.0, 1.5))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        state = load_checkpoint(ckpt)  # never corrupted
        assert state["frames"] >= last_frames
        last_frames = state["frames"]
        if last_frames >= 3072:
            break
    if last_frames < 3072 or not (run_dir / "metrics.json").exists():  # killed before the final artefacts
        done = subprocess.run([sys.executable, str(RECIPE), "--resume", str(run_dir)], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
    history = json.loads((run_dir / "metrics.json").read_text())["history"]
    assert [r["frames"] for r in history] == list(range(0, 3073, 256))
    assert [r["iteration"] for r in history] == list(range(len(history)))
