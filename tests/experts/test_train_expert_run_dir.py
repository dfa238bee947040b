"""recipes/tools/train_expert.py's ``--output`` as a run directory of the shared lifecycle
(torchrl_fmirl.training.run_dir / checkpoint / replay_checkpoint / run_end / guard): one process per
output, a fresh run never takes over one that holds a run, ``--resume`` from the backup checkpoint
alone, the NaN guard before each checkpoint, ``metrics.json`` at the end."""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_fmirl.training.checkpoint import load_checkpoint
from torchrl_fmirl.training.guard import NonFiniteLossError

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "recipes" / "tools" / "train_expert.py"


def _train_expert():
    spec = importlib.util.spec_from_file_location("train_expert_run_dir", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _tiny(out: Path, total: int) -> list[str]:
    """A run of ``total`` frames in batches of 100 (tiny nets, a checkpoint each batch, eager update)."""
    return ["--task", "hopper", "--total-frames", str(total), "--seed", "0", "--output", str(out),
            "--frames-per-batch", "100", "--init-random-frames", "100", "--batch-size", "16", "--buffer-size", "1000",
            "--hidden", "8", "8", "--utd", "0.2", "--eval-every", "100000", "--eval-episodes", "1",
            "--ckpt-every", "100", "--no-compile-update"]


class _Stop(Exception):
    pass


def test_a_second_process_on_one_output_is_refused(tmp_path, monkeypatch):
    """While a run holds --output, a second train_expert.py process on it stops at once naming the
    holder's pid, before writing anything there; the hold ends with the run."""
    from torchrl_fmirl.training import run_dir

    train_expert = _train_expert()
    out = tmp_path / "run"
    second = {}

    def make_env(*args, **kwargs):  # the first run is under way (out is claimed, train.log open)
        env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
        second["proc"] = subprocess.run([sys.executable, str(SCRIPT), *_tiny(out, 100)], cwd=ROOT, env=env,
                                        capture_output=True, text=True, timeout=300)
        raise _Stop

    monkeypatch.setattr(train_expert, "make_env", make_env)
    with pytest.raises(_Stop):
        train_expert.main(_tiny(out, 100))
    proc = second["proc"]
    assert proc.returncode != 0
    assert f"is in use by another process (pid {os.getpid()} holds {out / '.lock'})" in proc.stderr, proc.stderr
    assert (out / "train.log").read_text() == ""  # the second process wrote nothing there
    assert str(out.resolve()) not in run_dir._LOCKS  # given back when main() ends, even by an exception


@pytest.mark.parametrize("marker", ["checkpoint.pt", "checkpoint.prev.pt", "metrics.json"])
def test_a_fresh_run_in_an_output_holding_a_run_is_refused(tmp_path, marker):
    """Without --resume, an --output holding a run (a checkpoint, its backup alone, or final metrics) is
    refused as the recipes refuse a fresh run in their run directory; nothing there is touched."""
    out = tmp_path / "run"
    out.mkdir()
    (out / marker).write_bytes(b"kept")
    with pytest.raises(SystemExit, match=rf"already holds a run \({marker}\).*Continue it with --resume"):
        _train_expert().main(_tiny(out, 100))
    assert (out / marker).read_bytes() == b"kept" and not (out / "train.log").exists()


def test_resume_from_the_backup_checkpoint_alone_and_metrics(tmp_path):
    """--resume in an empty --output starts a new run; with only checkpoint.prev.pt left (checkpoint.pt
    lost), --resume continues from it and the replay buffer saved with it; metrics.json sums the run up
    in the recipes' layout."""
    train_expert = _train_expert()
    out = tmp_path / "run"
    train_expert.main([*_tiny(out, 200), "--resume"])
    log = (out / "train.log").read_text()
    assert "holds no checkpoint yet" in log and "done: frames=200" in log
    summary = json.loads((out / "metrics.json").read_text())["summary"]
    assert summary["frames"] == 200 and summary["stopped_by"] == "frames" and summary["metric"] == "return"
    assert load_checkpoint(out / "checkpoint.prev.pt")["frames"] == 100

    (out / "checkpoint.pt").unlink()
    with pytest.warns(UserWarning, match="falling back to the backup"):
        result = train_expert.main([*_tiny(out, 300), "--resume"])
    log = (out / "train.log").read_text()
    assert f"resumed from {out / 'checkpoint.prev.pt'} at 100 frames" in log
    assert "replay buffer: 100 transitions restored from" in log and "replay_buffer.frames-100." in log
    assert result["frames"] == 300 and load_checkpoint(out / "checkpoint.pt")["frames"] == 300
    metrics = json.loads((out / "metrics.json").read_text())
    summary, history = metrics["summary"], metrics["history"]
    assert summary["frames"] == 300 and summary["updates"] == 60 and summary["task"] == "hopper"
    assert summary["command"].startswith("python recipes/tools/train_expert.py --task hopper")
    evals = json.loads((out / "eval.json").read_text())
    # the history of the backup (frame 100), which the first run's final evaluation (frame 200) came after
    assert [h["frames"] for h in history] == [h["frames"] for h in evals] == [300]
    assert [h["eval/return_mean"] for h in history] == [h["return_mean"] for h in evals]
    assert summary["final"] == {k: v for k, v in history[-1].items() if k.startswith("eval/")}


def test_a_nan_state_is_not_checkpointed_over_the_last_good_one(tmp_path, monkeypatch):
    """Weights turned NaN stop the run at the next checkpoint (NonFiniteLossError naming the entries and
    the last good checkpoint), which stays as it was."""
    train_expert = _train_expert()
    out = tmp_path / "run"
    step, calls = train_expert.sac_step, []

    def poisoned(loss, *args):
        calls.append(1)
        if len(calls) == 25:  # in the second batch's updates (20 a batch)
            with torch.no_grad():
                next(iter(loss.parameters())).fill_(float("nan"))
        return step(loss, *args)

    monkeypatch.setattr(train_expert, "sac_step", poisoned)
    with pytest.raises(NonFiniteLossError, match=r"at 200 frames holds NaN \(loss\..*checkpoint\.pt\) was not "
                                                 r"written over"):
        train_expert.main(_tiny(out, 300))
    assert load_checkpoint(out / "checkpoint.pt")["frames"] == 100 and not (out / "checkpoint.prev.pt").exists()
