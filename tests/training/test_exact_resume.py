"""Exact resume: on the direct collector backend, a run killed at any moment
and resumed with ``--resume RUN_DIR`` produces the same history, bit for bit, as the
uninterrupted run with the same seed, and its logs hold every iteration exactly once.

* ``test_env_state_roundtrip_*`` (fast): the env/collector snapshot of
  :mod:`torchrl_fmirl.training.env_state` continues an env exactly, restored into the same
  collector or into a fresh one built with another seed.
* ``test_sigkill_resume_matches_uninterrupted_run`` (slow, subprocesses): a tiny fmirl_ppo run
  uninterrupted, then the same seed killed with SIGKILL at random moments (a seeded RNG; one
  kill during start-up, the others at random times inside the training loop) and resumed each
  time; the metrics.json history (wall-clock keys aside), the CSV scalars and the final
  weights must be identical.
"""
from __future__ import annotations

import io
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import conftest

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "fmirl_ppo.py"


# ---------------------------------------------------------------- env state roundtrip (fast)
def _make(task: str, backend: str, seed: int):
    from torchrl_fmirl.envs import make_env

    # a short horizon so that episodes end (truncation and reset) inside the compared batches
    if backend == "lean":
        from torchrl_fmirl.envs.lean import LeanVectorEnv

        env = LeanVectorEnv(task, 2, {"horizon": 25})
        env.set_seed(seed)
        return env
    return make_env(task, num_envs=2, seed=seed, backend=backend, horizon=25)


def _collector(task: str, backend: str, seed: int):
    from torchrl.collectors import Collector

    return Collector(lambda: _make(task, backend, seed), None, frames_per_batch=40, total_frames=-1)


def _assert_same_batches(ref, out):
    assert len(ref) == len(out)
    for i, (a, b) in enumerate(zip(ref, out)):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key]), f"batch {i}: {key} differs"


def _roundtrip(task: str, backend: str, *, fresh: bool):
    from torchrl_fmirl.training.env_state import collector_state, set_collector_state

    torch.manual_seed(0)
    collector = _collector(task, backend, seed=0)
    it = iter(collector)
    for _ in range(2):
        next(it)
    state, rng = collector_state(collector), torch.get_rng_state()
    buf = io.BytesIO()
    torch.save(state, buf)  # what checkpoints hold, read back as load_checkpoint does
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    ref = [next(it).clone() for _ in range(4)]
    assert ref[-1]["next", "done"].any() or any(b["next", "done"].any() for b in ref), "no episode ended"
    if fresh:  # what a resumed run does: a new collector, built with another seed
        other = _collector(task, backend, seed=123)
        it = iter(other)
        target = other
    else:  # back in time on the same collector
        target = collector
    set_collector_state(target, state)
    torch.set_rng_state(rng)
    out = [next(it).clone() for _ in range(4)]
    _assert_same_batches(ref, out)
    collector.shutdown()
    if fresh:
        other.shutdown()


@pytest.mark.parametrize("task,backend", [("pointmaze", "vector"), ("pointmaze", "serial"), ("pointmaze", "lean"),
                                          ("hopper", "vector"), ("hopper", "lean"), ("fetch_pick", "serial")])
def test_env_state_roundtrip_into_fresh_collector(task, backend):
    _roundtrip(task, backend, fresh=True)


def test_env_state_roundtrip_same_collector():
    _roundtrip("pointmaze", "vector", fresh=False)


def test_env_state_is_needed():
    """The roundtrip test can fail: without the restore, the fresh collector diverges."""
    torch.manual_seed(0)
    a = _collector("pointmaze", "vector", seed=0)
    it = iter(a)
    next(it)
    rng = torch.get_rng_state()
    ref = next(it).clone()
    b = _collector("pointmaze", "vector", seed=0)
    torch.set_rng_state(rng)
    out = next(iter(b)).clone()
    assert not torch.equal(ref["observation"], out["observation"])
    a.shutdown()
    b.shutdown()


def test_reward_normalizer_state_dict_carries_the_open_episodes_return():
    """The running discounted return of the open episodes is in the transform's own state_dict
    (extra state), read back with weights_only=True; a state dict of an older version (without it)
    still loads, the return starting from zero."""
    from torchrl_fmirl import DiscountedReturnNormalization

    norm = DiscountedReturnNormalization(0.99)
    assert norm.state_dict()["_extra_state"] == {}
    norm._returns = torch.randn(2, 1)  # the open episodes' running discounted return
    buf = io.BytesIO()
    torch.save(norm.state_dict(), buf)
    buf.seek(0)
    fresh = DiscountedReturnNormalization(0.99)
    fresh.load_state_dict(torch.load(buf, weights_only=True))
    assert torch.equal(fresh._returns, norm._returns) and fresh._returns is not norm._returns
    legacy = {k: v for k, v in norm.state_dict().items() if k != "_extra_state"}
    fresh.load_state_dict(legacy)
    assert fresh._returns is None and torch.equal(fresh.return_stats.mean, norm.return_stats.mean)


def test_wandb_ledger_sends_each_scalar_once(tmp_path):
    from torchrl_fmirl.training.loggers import SentLedger, wandb_run_id

    ledger = SentLedger(tmp_path / "sent.tsv")
    ledger.add(256, "train/loss")
    with open(tmp_path / "sent.tsv", "a") as f:
        f.write("512\ttrain/lo")  # torn by a kill: never sent
    again = SentLedger(tmp_path / "sent.tsv")
    assert (256, "train/loss") in again and (512, "train/lo") not in again and (512, "train/loss") not in again
    assert wandb_run_id(tmp_path) == wandb_run_id(tmp_path)


# ---------------------------------------------------------------- SIGKILL and resume (slow)
# the PPO recipe's tiny run (conftest.TINY), longer, checkpointing every batch
TINY = [
    *conftest.TINY["fmirl_ppo"], "seed=3", "collector.total_frames=2048", "ppo.epochs=3",
    "discriminator.updates_per_batch=4", "discriminator.pretrain_steps=20", "eval.interval_frames=768",
    "checkpoint.interval_batches=1", "threads=1", "logger.backend=csv",
    "reward.normalize=true",  # its running return of the open episodes is state too
    "fm.pool_refresh=0.5",  # the generated-pair pool then outlives an iteration: state too
]
ENV = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "PYTHONHASHSEED": "0"}
TIME_KEYS = ("time/",)


def _start(args):
    return subprocess.Popen([sys.executable, str(RECIPE), *args], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _finish(proc, timeout=240):
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out[-4000:]
    return out


def _checkpoint_iteration(run_dir: Path) -> int:
    try:
        return int(torch.load(run_dir / "checkpoint.pt", weights_only=True)["iteration"])
    except Exception:  # noqa: BLE001 - missing or being replaced
        return -1


def _csv_rows(run_dir: Path) -> dict:
    out = {}
    for csv in sorted(run_dir.glob("logs/*/scalars/**/*.csv")):
        key = str(csv.relative_to(next(run_dir.glob("logs/*/scalars"))))
        if key.startswith(TIME_KEYS):
            continue
        out[key] = csv.read_text().splitlines()
    return out


def _history(run_dir: Path) -> list[dict]:
    rows = json.loads((run_dir / "metrics.json").read_text())["history"]
    return [{k: v for k, v in r.items() if not k.startswith(TIME_KEYS)} for r in rows]


def _weights(run_dir: Path) -> dict:
    ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    student = torch.export.load(str(run_dir / "student.pt2")).module()
    return {"ppo_loss": ckpt["ppo_loss"], "discriminator": ckpt["discriminator"],
            "student": {k: v.clone() for k, v in student.state_dict().items()}}


def _assert_nested_equal(a, b, path=""):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), f"{path} differs"
    elif isinstance(a, dict):
        assert set(a) == set(b), f"{path}: keys differ"
        for k in a:
            _assert_nested_equal(a[k], b[k], f"{path}.{k}")
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.mark.slow  # subprocesses, ~1-2 minutes on 2 cores
@pytest.mark.timeout(600)
def test_sigkill_resume_matches_uninterrupted_run(tmp_path):
    ref_dir, run_dir = tmp_path / "uninterrupted", tmp_path / "killed"
    t0 = time.time()
    _finish(_start([*TINY, f"hydra.run.dir={ref_dir}"]))
    wall = time.time() - t0
    loop_s = json.loads((ref_dir / "metrics.json").read_text())["history"][-1]["time/elapsed_s"]

    rng = random.Random(16)
    proc = _start([*TINY, f"hydra.run.dir={run_dir}"])
    kills, where = 0, []
    # kill 1: at a random moment of the start-up (before or after the first checkpoint);
    # kills 2..: at a random moment after the run's checkpoint advanced, so each lands inside
    # the training loop (collection, updates, evaluation, logging, checkpoint writes, final export)
    for i in range(5):
        if i == 0:
            time.sleep(rng.uniform(0.3, max(0.5, wall - loop_s)))
        else:
            start_iter = _checkpoint_iteration(run_dir)
            deadline = time.time() + 120
            while proc.poll() is None and _checkpoint_iteration(run_dir) <= start_iter and time.time() < deadline:
                time.sleep(0.02)
            time.sleep(rng.uniform(0.0, max(0.2, loop_s / 3)))
        if proc.poll() is not None:  # finished before the kill: nothing left to interrupt
            break
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills += 1
        where.append(_checkpoint_iteration(run_dir))
        if (run_dir / "hydra" / "overrides.yaml").is_file():
            proc = _start(["--resume", str(run_dir)])
        else:  # killed before the run wrote its config: nothing to resume, the original command again
            proc = _start([*TINY, f"hydra.run.dir={run_dir}"])
    _finish(proc)
    print(f"{kills} SIGKILLs, at checkpoint iterations {where} (-1: none yet)")
    assert kills >= 3, f"only {kills} kills landed before the run finished (checkpoint iterations {where})"
    assert any(0 < it < 8 for it in where), f"no kill landed inside the training loop ({where})"

    ref_hist, hist = _history(ref_dir), _history(run_dir)
    assert [r["iteration"] for r in hist] == [r["iteration"] for r in ref_hist]  # each iteration once
    for a, b in zip(ref_hist, hist):
        assert a == b, f"history differs at iteration {a['iteration']} (kills after checkpoints {where}):\n{a}\n{b}"
    ref_csv, csv = _csv_rows(ref_dir), _csv_rows(run_dir)
    assert set(ref_csv) == set(csv)
    for key in ref_csv:
        assert csv[key] == ref_csv[key], f"CSV {key} differs (kills after checkpoints {where})"
    _assert_nested_equal(_weights(ref_dir), _weights(run_dir))
