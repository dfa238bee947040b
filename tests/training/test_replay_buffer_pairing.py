"""A replay buffer saved with a checkpoint is resumed only with that checkpoint.

The off-policy recipes (``fmirl_sac.py`` through ``TrainingRun(replay_buffer=...)``,
``train_expert.py`` directly) save each checkpoint with its buffer as a pair
(:func:`~torchrl_fmirl.training.checkpoint.save_checkpoint_and_replay_buffer`: the buffer first,
in a new folder, then the checkpoint naming it, then the pairs of neither ``checkpoint.pt`` nor
``checkpoint.prev.pt`` are deleted). Whatever the kill point, or when the backup checkpoint is
used, the resumed buffer must be the one saved with the checkpoint that was loaded, and a missing
one is refused rather than silently replaced. Each buffer here holds ``range(frames)`` so that
buffers of different checkpoints differ.
"""
from __future__ import annotations

import os
import pickle
import shutil
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

import conftest
import torchrl_fmirl.training.replay_checkpoint as ckpt_mod  # the pairing's module: its save_checkpoint is patched
from torchrl_fmirl._safe_files import UnsafeFileError
from torchrl_fmirl.training.atomic_files import backup_path
from torchrl_fmirl.training.checkpoint import load_checkpoint, load_checkpoint_with_fallback, save_checkpoint
from torchrl_fmirl.training.replay_checkpoint import (
    ReplayBufferMismatchError,
    load_paired_replay_buffer,
    save_checkpoint_and_replay_buffer,
    save_replay_buffer,
)


class Killed(BaseException):
    """Stands for a SIGKILL: nothing after the kill point runs (no ``except Exception`` catches it)."""


def _killed(*args, **kwargs):
    raise Killed


def buffer(frames: int | None = None) -> TensorDictReplayBuffer:
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(32), batch_size=2)
    if frames:
        rb.extend(TensorDict({"x": torch.arange(float(frames))}, [frames]))
    return rb


def content(rb) -> list[float]:
    return rb[:]["x"].tolist() if len(rb) else []


def save(run: Path, frames: int):
    """One checkpoint of a run at ``frames``, with its buffer (what TrainingRun.checkpoint and
    train_expert.py's save_full do)."""
    save_checkpoint_and_replay_buffer({"frames": frames, "w": torch.tensor(float(frames))}, run / "checkpoint.pt",
                                      buffer(frames), run / "replay_buffer")


def resume(run: Path, **kwargs) -> tuple[int, list[float]]:
    """What a resume does: the newest usable checkpoint, then its buffer."""
    state, _ = load_checkpoint_with_fallback(run / "checkpoint.pt", required=("frames",))
    rb = buffer()
    load_paired_replay_buffer(rb, run / "replay_buffer", state, **kwargs)
    return int(state["frames"]), content(rb)


def buffer_dirs(run: Path) -> list[str]:
    return sorted(p.name for p in run.iterdir() if p.name.startswith("replay_buffer"))


# ---------------------------------------------------------------- the kill points
def test_kill_after_the_buffer_write_before_the_checkpoint(tmp_path, monkeypatch):
    save(tmp_path, 2)
    save(tmp_path, 4)

    monkeypatch.setattr(ckpt_mod, "save_checkpoint", _killed)
    with pytest.raises(Killed):
        save(tmp_path, 6)
    monkeypatch.undo()
    assert any(name.startswith("replay_buffer.frames-6.") for name in buffer_dirs(tmp_path))  # it was written
    frames, got = resume(tmp_path)
    assert frames == 4 and got == content(buffer(4))  # the checkpoint's own, not the newer unpaired one
    save(tmp_path, 6)  # the resumed run's next checkpoint: the unpaired buffer goes
    assert resume(tmp_path) == (6, content(buffer(6)))
    assert [n.split(".")[1] for n in buffer_dirs(tmp_path)] == ["frames-4", "frames-6"]


def test_kill_inside_the_checkpoint_rotation(tmp_path, monkeypatch):
    """Killed between save_checkpoint's two renames: checkpoint.pt is gone, the backup is used."""
    save(tmp_path, 2)
    save(tmp_path, 4)

    def rotate_then_killed(state, path, **kwargs):
        os.replace(path, backup_path(path))
        raise Killed

    monkeypatch.setattr(ckpt_mod, "save_checkpoint", rotate_then_killed)
    with pytest.raises(Killed):
        save(tmp_path, 6)
    monkeypatch.undo()
    assert not (tmp_path / "checkpoint.pt").exists()
    with pytest.warns(UserWarning, match="falling back to the backup"):
        assert resume(tmp_path) == (4, content(buffer(4)))


def test_kill_after_the_checkpoint_before_the_old_buffers_are_deleted(tmp_path, monkeypatch):
    save(tmp_path, 2)
    save(tmp_path, 4)

    def saved_then_killed(*args, **kwargs):
        save_checkpoint(*args, **kwargs)
        raise Killed

    monkeypatch.setattr(ckpt_mod, "save_checkpoint", saved_then_killed)
    with pytest.raises(Killed):
        save(tmp_path, 6)
    monkeypatch.undo()
    assert len(buffer_dirs(tmp_path)) == 3  # the pruning did not run
    assert resume(tmp_path) == (6, content(buffer(6)))
    save(tmp_path, 8)
    assert [n.split(".")[1] for n in buffer_dirs(tmp_path)] == ["frames-6", "frames-8"]


def test_corrupt_newest_checkpoint_resumes_the_backup_with_the_backups_buffer(tmp_path):
    for frames in (2, 4, 6):
        save(tmp_path, frames)
    (tmp_path / "checkpoint.pt").write_bytes(b"\x00" * 100)  # a bad disk, a torn copy
    with pytest.warns(UserWarning, match="falling back to the backup"):
        assert resume(tmp_path) == (4, content(buffer(4)))


def test_training_run_checkpoints_and_resumes_its_buffer_as_a_pair(tmp_path, monkeypatch):
    """The fmirl_sac.py path: TrainingRun(replay_buffer=...) saves the buffer with each checkpoint and
    its resume refills the buffer of the checkpoint it loaded (kill before a checkpoint, then a
    corrupt newest checkpoint)."""
    from omegaconf import OmegaConf

    from torchrl_fmirl.training.run import TrainingRun
    from torchrl_fmirl.training.run_dir import release_run_lock

    cfg = OmegaConf.create({"task": {"metric": "return"}, "logger": {"backend": "csv", "exp_name": "x", "project": "p"},
                            "eval": {"interval_frames": 10}, "collector": {"total_frames": 100},
                            "checkpoint": {"interval_batches": 1}, "threads": None})
    run_dir = tmp_path / "run"

    def new_run(rb, **kwargs):
        release_run_lock(run_dir)  # as if a new process
        return TrainingRun(cfg, run_dir, script="x.py", state={"net": torch.nn.Linear(2, 2)}, eval_env=None,
                           policy=None, replay_buffer=rb, **kwargs)

    rb = buffer()
    run = new_run(rb, allow_resume=False)
    for it in range(3):  # checkpoints at frames 10, 20, 30; the third killed after its buffer write
        run.begin_iteration(10)
        rb.extend(TensorDict({"x": torch.arange(10.0) + 10 * it}, [10]))
        if it == 2:
            monkeypatch.setattr(ckpt_mod, "save_checkpoint", _killed)
            with pytest.raises(Killed):
                run.checkpoint()
            monkeypatch.undo()
        else:
            run.checkpoint()
    resumed_rb = buffer()
    resumed = new_run(resumed_rb, allow_resume=True)
    assert resumed.resume() and resumed.frames == 20
    assert content(resumed_rb) == [float(v) for v in range(20)]

    resumed.begin_iteration(10)
    resumed_rb.extend(TensorDict({"x": torch.arange(20.0, 30.0)}, [10]))
    resumed.checkpoint()  # frame 30, its pair; the backup is frame 20's
    (run_dir / "checkpoint.pt").write_bytes(b"garbage")
    again_rb = buffer()
    with pytest.warns(UserWarning, match="falling back to the backup"):
        assert new_run(again_rb, allow_resume=True).resume()
    assert content(again_rb) == [float(v) for v in range(20)]  # frame 20's buffer with frame 20's checkpoint


# ---------------------------------------------------------------- no matching buffer
def test_missing_buffer_is_refused_naming_the_folder_or_left_empty_on_request(tmp_path):
    save(tmp_path, 2)
    save(tmp_path, 4)
    four = next(n for n in buffer_dirs(tmp_path) if n.startswith("replay_buffer.frames-4."))
    shutil.rmtree(tmp_path / four)
    with pytest.raises(ReplayBufferMismatchError, match=rf"{tmp_path}: no saved replay buffer belongs to the "
                       rf"checkpoint being resumed \(frame 4; looked for {four} .*found replay_buffer.frames-2.* "
                       r"\(frames 2\).*--allow-empty-buffer"):
        resume(tmp_path)
    with pytest.warns(UserWarning, match="continuing with an empty replay buffer"):
        assert resume(tmp_path, allow_empty=True) == (4, [])


def test_a_checkpoint_saved_without_a_buffer_resumes_with_an_empty_one(tmp_path):
    save(tmp_path, 2)
    save_checkpoint_and_replay_buffer({"frames": 4}, tmp_path / "checkpoint.pt", None, tmp_path / "replay_buffer")
    assert load_checkpoint(tmp_path / "checkpoint.pt")["replay_buffer"] is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning: the checkpoint says it has none
        assert resume(tmp_path) == (4, [])
    assert len(buffer_dirs(tmp_path)) == 1  # the backup's (frame 2) is kept


# ---------------------------------------------------------------- run folders of older versions
def test_single_folder_layout_of_older_versions_loads_only_when_its_frames_match(tmp_path):
    """Older versions wrote checkpoint.pt (no buffer record) and then replay_buffer/ (frames.json);
    a kill between the two left a buffer of the previous checkpoint."""
    save_checkpoint({"frames": 4}, tmp_path / "checkpoint.pt")
    save_replay_buffer(buffer(4), tmp_path / "replay_buffer", frames=4)
    assert resume(tmp_path) == (4, content(buffer(4)))
    os.replace(tmp_path / "replay_buffer", tmp_path / "replay_buffer.old")  # a writer killed mid-swap
    assert resume(tmp_path) == (4, content(buffer(4)))
    save_checkpoint({"frames": 6}, tmp_path / "checkpoint.pt")  # killed before its buffer was saved
    with pytest.raises(ReplayBufferMismatchError, match=r"frame 6; looked for replay_buffer or replay_buffer.old "
                       r"with frames 6\), found replay_buffer.old \(frames 4\)"):
        resume(tmp_path)
    save(tmp_path, 8)  # the first save of the new version: the old folder is paired with no checkpoint
    assert [n.split(".")[1] for n in buffer_dirs(tmp_path)] == ["frames-8"]
    assert resume(tmp_path) == (8, content(buffer(8)))


def test_every_candidate_folder_is_checked_for_pickles(tmp_path):
    marker = tmp_path / "pwned"
    save(tmp_path, 2)
    folder = tmp_path / buffer_dirs(tmp_path)[0]
    (folder / "prefetch.pkl").write_bytes(pickle.dumps(_Touch(marker)))
    with pytest.raises(UnsafeFileError, match=rf"{folder / 'prefetch.pkl'}: refused"):
        resume(tmp_path)
    legacy = tmp_path / "legacy"
    save_checkpoint({"frames": 3}, legacy / "checkpoint.pt")
    save_replay_buffer(buffer(3), legacy / "replay_buffer", frames=3)
    (legacy / "replay_buffer" / "sampler").mkdir(exist_ok=True)
    (legacy / "replay_buffer" / "sampler" / "sampler.pt").write_bytes(pickle.dumps(_Touch(marker)))
    with pytest.raises(UnsafeFileError, match="sampler.pt: refused"):
        resume(legacy)
    assert not marker.exists()


class _Touch:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (Path(self.path).touch, ())


# ---------------------------------------------------------------- recipes
def test_resume_flag_takes_allow_empty_buffer(tmp_path):
    from torchrl_fmirl.training.cli import rewrite_resume_flag
    from torchrl_fmirl.training.run_dir import empty_buffer_allowed, release_run_lock

    run = tmp_path / "run"
    (run / "hydra").mkdir(parents=True)
    (run / "hydra" / "overrides.yaml").write_text("- seed=3\n")
    save_checkpoint({"frames": 1}, run / "checkpoint.pt")
    argv = rewrite_resume_flag(["recipes/fmirl_sac.py", "--resume", str(run), "--allow-empty-buffer"])
    assert argv == ["recipes/fmirl_sac.py", "seed=3", f"hydra.run.dir={run}"]
    assert empty_buffer_allowed(run)
    with pytest.raises(SystemExit, match="--allow-empty-buffer only applies with --resume"):
        rewrite_resume_flag(["recipes/fmirl_sac.py", "--allow-empty-buffer"])
    release_run_lock(run)
    assert not empty_buffer_allowed(run)


def load_train_expert():
    """recipes/tools/train_expert.py as a module, loaded from its file (the checkout's copy)."""
    import importlib.util

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("train_expert_under_test",
                                                  root / "recipes" / "tools" / "train_expert.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_train_expert_resumes_the_buffer_saved_with_the_checkpoint_it_loads(tmp_path, monkeypatch):
    """recipes/tools/train_expert.py in-process (tiny Hopper run, checkpoints every 100 frames): killed after
    the buffer write of its last checkpoint, then resumed; then its newest checkpoint corrupted and
    resumed again (the backup and its buffer). The restored buffer is each time the one saved with
    the checkpoint that was loaded, in a storage of its capacity."""
    train_expert = load_train_expert()
    out = tmp_path / "expert"
    args = ["--task", "hopper", "--total-frames", "300", "--seed", "0", "--output", str(out),
            "--frames-per-batch", "100", "--init-random-frames", "100", "--batch-size", "16", "--buffer-size", "1000",
            "--hidden", "8", "8", "--utd", "0.05", "--eval-every", "100000", "--eval-episodes", "1",
            "--ckpt-every", "100"]
    saved, restored = {}, []
    write, save_ckpt, load_rb = ckpt_mod._write_replay_buffer, ckpt_mod.save_checkpoint, train_expert.load_replay_buffer

    def recording_write(rb, folder, frames):
        saved[frames] = rb[:].clone()
        write(rb, folder, frames)

    def killed_at_300(state, path, **kwargs):
        if Path(path).name == "checkpoint.pt" and state["frames"] == 300:
            raise Killed
        return save_ckpt(state, path, **kwargs)

    def recording_load(rb, folder):
        result = load_rb(rb, folder)
        restored.append((rb[:].clone(), rb.storage.max_size, Path(folder).name))
        return result

    monkeypatch.setattr(ckpt_mod, "_write_replay_buffer", recording_write)
    monkeypatch.setattr(ckpt_mod, "save_checkpoint", killed_at_300)
    monkeypatch.setattr(train_expert, "load_replay_buffer", recording_load)
    with pytest.raises(Killed):
        train_expert.main(args)
    assert sorted(saved) == [100, 200, 300] and load_checkpoint(out / "checkpoint.pt")["frames"] == 200
    monkeypatch.setattr(ckpt_mod, "save_checkpoint", save_ckpt)

    def same(a, b):
        return set(a.keys(True, True)) == set(b.keys(True, True)) and all(
            torch.equal(a[k], b[k]) for k in a.keys(True, True))

    # --buffer-size differs: the saved buffer's capacity wins, as before
    train_expert.main([*args, "--resume", "--buffer-size", "500"])
    (got, capacity, folder), = restored
    assert folder.startswith("replay_buffer.frames-200.") and capacity == 300  # min(--buffer-size, frames) of the run
    assert len(got) == 200 and same(got, saved[200][:200])
    assert "done: frames=300" in (out / "train.log").read_text()

    (out / "checkpoint.pt").write_bytes(b"\x00" * 64)  # the frame-300 checkpoint spoilt: its backup is frame 200's
    restored.clear()
    with pytest.warns(UserWarning, match="falling back to the backup"):
        train_expert.main([*args[:3], "400", *args[4:], "--resume"])
    (got, capacity, folder), = restored
    assert folder.startswith("replay_buffer.frames-200.") and same(got, saved[200][:200])


def test_train_expert_checkpoints_of_older_versions(tmp_path):
    """A train_expert.py checkpoint of an older version without a buffer (the shipped Walker2d state:
    no save_buffer in its args) resumes with an empty buffer, as documented; one whose args say a
    buffer was saved but whose buffer is gone stops, unless --allow-empty-buffer."""
    train_expert = load_train_expert()
    out = tmp_path / "expert"
    args = ["--task", "hopper", "--total-frames", "100", "--seed", "0", "--output", str(out),
            "--frames-per-batch", "100", "--init-random-frames", "100", "--batch-size", "16", "--hidden", "8", "8",
            "--utd", "0.05", "--eval-every", "100000", "--eval-episodes", "1", "--ckpt-every", "100"]
    train_expert.main(args)
    state = load_checkpoint(out / "checkpoint.pt")
    del state["replay_buffer"], state["args"]["save_buffer"]  # as an older version wrote it
    save_checkpoint(state, out / "checkpoint.pt")
    for folder in out.glob("replay_buffer*"):
        shutil.rmtree(folder)
    more = [*args[:3], "200", *args[4:], "--resume"]
    train_expert.main(more)
    assert "replay buffer starts empty (the checkpoint was saved without one)" in (out / "train.log").read_text()

    state = load_checkpoint(out / "checkpoint.pt")
    del state["replay_buffer"]  # an older version's checkpoint whose buffer (save_buffer=True) is gone
    save_checkpoint(state, out / "checkpoint.pt")
    for folder in out.glob("replay_buffer*"):
        shutil.rmtree(folder)
    more[3] = "300"
    with pytest.raises(ReplayBufferMismatchError, match=r"frame 200; looked for replay_buffer or replay_buffer.old"):
        train_expert.main(more)
    with pytest.warns(UserWarning, match="continuing with an empty replay buffer"):
        train_expert.main([*more, "--allow-empty-buffer"])
    log = (out / "train.log").read_text()
    assert "replay buffer starts empty (--allow-empty-buffer)" in log and "done: frames=300" in log

# ---------------------------------------------------------------- end to end (subprocesses)
# the SAC recipe's tiny run (conftest.TINY) on pointmaze, 4 batches
SAC_TINY = [*conftest.TINY["fmirl_sac"], "task=pointmaze", "collector.total_frames=400", "eval.interval_frames=200",
            "threads=1", "logger.backend=csv"]


def _sac(args, root: Path):
    import subprocess
    import sys

    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "PYTHONHASHSEED": "0"}
    proc = subprocess.run([sys.executable, str(root / "recipes" / "fmirl_sac.py"), *args], cwd=root, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


def _sac_history(run_dir: Path) -> list[dict]:
    import json

    rows = json.loads((run_dir / "metrics.json").read_text())["history"]
    return [{k: v for k, v in r.items() if not k.startswith("time/")} for r in rows]


@pytest.mark.slow  # three tiny fmirl_sac.py runs in subprocesses, ~1-2 minutes on 2 cores
@pytest.mark.timeout(900)
def test_fmirl_sac_resumed_from_the_backup_checkpoint_is_the_uninterrupted_run(tmp_path):
    """fmirl_sac.py with checkpoints at frames 200 and 400; the newest spoilt, --resume goes back to
    frame 200 with frame 200's buffer and redoes the last two iterations exactly as the
    uninterrupted run (with frame 400's buffer, as before, they would differ)."""
    root = Path(__file__).resolve().parents[2]
    ref, run = tmp_path / "uninterrupted", tmp_path / "resumed"
    _sac([*SAC_TINY, f"hydra.run.dir={ref}"], root)
    _sac([*SAC_TINY, f"hydra.run.dir={run}"], root)
    (run / "checkpoint.pt").write_bytes(b"\x00" * 64)
    out = _sac(["--resume", str(run)], root)
    assert "falling back to the backup" in out and "at frame 200" in out
    assert _sac_history(run) == _sac_history(ref)
