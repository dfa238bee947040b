"""Every checkpoint is verified: a SHA-256 record over the whole file (bit flips, random bytes),
the identity of the run that wrote it (recipe / method / student), NaN and counters checked on
load, pickled code refused by what the file holds (not by torch's wording), and a write that
fails (full disk, read-only folder) is a one-line error that keeps the last good state."""
import collections
import errno
import os
import pickle
import random
import re
import shutil
import tempfile

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

import torchrl_fmirl.training.replay_checkpoint as replay_mod
from torchrl_fmirl.training.atomic_files import CheckpointWriteError, backup_path
from torchrl_fmirl.training.checkpoint import (
    CheckpointLoadError,
    CheckpointMismatchError,
    checkpoint_info,
    load_checkpoint,
    load_checkpoint_with_fallback,
    run_identity,
    save_checkpoint,
)
from torchrl_fmirl.training.replay_checkpoint import load_paired_replay_buffer, save_checkpoint_and_replay_buffer

PPO = {"recipe": "fmirl_ppo", "method": "fmirl", "student": "ppo"}
SAC = {"recipe": "fmirl_sac", "method": "fmirl", "student": "sac"}


def _state(frames: int) -> dict:
    torch.manual_seed(frames)
    return {"frames": frames, "iteration": frames // 10, "history": [{"frames": frames}],
            "net": torch.nn.Linear(8, 8).state_dict(), "w": torch.randn(16)}


def _two_checkpoints(tmp_path, **identity):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(_state(10), path, **identity)
    save_checkpoint(_state(20), path, **identity)
    return path


def _assert_backup_used(path, reason: str, **kwargs):
    """load_checkpoint refuses ``path`` (its message matching ``reason``) and the fallback uses the
    backup, naming both files and the reason."""
    with pytest.raises(CheckpointLoadError, match=reason):
        load_checkpoint(path, **kwargs)
    with pytest.warns(UserWarning, match=rf"checkpoint {re.escape(str(path))} could not be used "
                                         rf"\({re.escape(str(path))}: .*{reason}.*falling back to the backup "
                                         rf"{re.escape(str(backup_path(path)))}"):
        state, used = load_checkpoint_with_fallback(path, required=("frames",), **kwargs)
    assert used == backup_path(path) and state["frames"] == 10
    assert torch.equal(state["w"], _state(10)["w"])


# ---------------------------------------------------------------- integrity: bit flips, random bytes
def test_every_single_bit_flip_is_refused_and_the_backup_used(tmp_path):
    """Bug: 16 of 40 checkpoints with a bit flip or 64 random bytes loaded with altered tensors and
    no warning (the zip's CRCs are not checked by torch.load). Now the SHA-256 record catches a flip
    anywhere: in the tensors, the pickle, the zip structure, the record itself."""
    path = _two_checkpoints(tmp_path)
    good = path.read_bytes()
    rng = random.Random(0)
    tail = range(max(0, len(good) - 400), len(good))  # the record, the zip directory, the last tensor bytes
    positions = sorted(set(tail) | set(rng.sample(range(len(good)), 150)))
    for pos in positions:
        flipped = bytearray(good)
        flipped[pos] ^= 1 << rng.randrange(8)
        path.write_bytes(bytes(flipped))
        with pytest.raises(CheckpointLoadError, match=re.escape(str(path))):
            load_checkpoint(path)
    at = good.find(_state(20)["w"].numpy().tobytes()) + 5  # in the bytes of the tensor "w"
    assert at > 5
    path.write_bytes(good[:at] + bytes([good[at] ^ 4]) + good[at + 1:])
    _assert_backup_used(path, r"SHA-256 mismatch \(the file's content differs from the hash recorded in it\): it "
                              r"was altered or corrupted after it was written \(a bit flip on disk, a partial copy\); "
                              r"not loaded")


def test_random_bytes_anywhere_are_refused_and_the_backup_used(tmp_path):
    path = _two_checkpoints(tmp_path)
    good = path.read_bytes()
    rng = random.Random(1)
    for _ in range(40):
        at = rng.randrange(len(good) - 64)
        spoilt = good[:at] + bytes(rng.randrange(256) for _ in range(64)) + good[at + 64:]
        path.write_bytes(spoilt)
        with pytest.raises(CheckpointLoadError, match=re.escape(str(path))):
            load_checkpoint(path)
    path.write_bytes(good[:200] + bytes(64) + good[264:])
    _assert_backup_used(path, r"SHA-256 mismatch")


def test_the_record_is_read_without_unpickling_and_plain_torch_load_still_reads_the_file(tmp_path):
    path = _two_checkpoints(tmp_path, **SAC)
    info = checkpoint_info(path)
    assert {k: info[k] for k in SAC} == SAC and re.fullmatch(r"[0-9a-f]{64}", info["sha256"])
    assert torch.load(path, weights_only=True)["frames"] == 20  # still a torch checkpoint
    assert load_checkpoint(path, **SAC)["frames"] == 20


def test_a_checkpoint_without_a_record_is_refused_unless_allowed(tmp_path):
    """Checkpoints of plain torch.save (or of the versions before verified checkpoints) cannot be
    checked: refused with a message saying so, read with allow_unverified=True (other checks kept)."""
    path = tmp_path / "checkpoint.pt"
    torch.save({"frames": 3}, path)
    with pytest.raises(CheckpointLoadError, match=rf"{re.escape(str(path))}: no SHA-256 integrity record \(written by "
                                                  r"plain torch.save.*allow_unverified=True"):
        load_checkpoint(path)
    assert load_checkpoint(path, allow_unverified=True) == {"frames": 3}
    torch.save({"frames": -3}, path)
    with pytest.raises(CheckpointLoadError, match="'frames' = -3 is not a counter"):
        load_checkpoint(path, allow_unverified=True)


# ---------------------------------------------------------------- content: NaN, counters
def test_a_nan_tensor_is_refused_and_the_backup_used(tmp_path):
    """Bug: a checkpoint holding NaN loaded unchecked and was called "the last good checkpoint"."""
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(_state(10), path)
    bad = _state(20)
    bad["net"]["weight"][3, 4] = float("nan")
    bad["bounds"] = torch.tensor([-float("inf"), float("inf")])  # +-inf is legit (unbounded action spaces)
    save_checkpoint(bad, path)
    _assert_backup_used(path, r"tensor net.weight holds NaN; not a good checkpoint")
    assert load_checkpoint(path, check_finite=False)["frames"] == 20  # for inspection only


@pytest.mark.parametrize("fields, named", [
    ({"frames": -5, "iteration": "x"},
     r"field 'frames' = -5 is not a counter \(an integer >= 0\); field 'iteration' = 'x' is not a counter"),
    ({"frames": 2.5}, r"field 'frames' = 2.5 is not a counter"),
    ({"frames": True}, r"field 'frames' = True is not a counter"),
    ({"step": torch.tensor(-1)}, r"field 'step' = tensor\(-1\) is not a counter"),
    ({"updates": torch.tensor(1.5)}, r"field 'updates' = tensor\(1.5\) is not a counter"),
    ({"history": "rows"}, r"field 'history' = 'rows' is not a list"),
    ({"train_s": float("nan")}, r"field 'train_s' = nan is not a duration"),
    ({"replay_buffer": {"frames": 4, "id": "../x"}}, r"field 'replay_buffer' = .* is not None or"),
])
def test_bad_counters_are_named_and_the_backup_used(tmp_path, fields, named):
    """Bug: frames=-5, iteration='x' in a checkpoint gave a raw TypeError later in the run."""
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(_state(10), path)
    save_checkpoint({**_state(20), **fields}, path)
    _assert_backup_used(path, named)


def test_a_counter_may_be_an_integer_tensor(tmp_path):
    save_checkpoint({"step": torch.tensor(3)}, tmp_path / "c.pt")
    assert int(load_checkpoint(tmp_path / "c.pt")["step"]) == 3


# ---------------------------------------------------------------- identity: recipe, method, student
def test_a_sac_checkpoint_is_refused_by_a_ppo_run_naming_why(tmp_path):
    """Bug: a SAC checkpoint resumed into a PPO run was accepted (the PPO state skipped). The refusal
    comes before anything is unpickled, the backup is not tried and nothing is set aside."""
    path = _two_checkpoints(tmp_path, **SAC)
    with pytest.raises(CheckpointMismatchError,
                       match=rf"{re.escape(str(path))}: a checkpoint of another kind of run: its recipe is 'fmirl_sac' "
                             r"but this run's is 'fmirl_ppo', its student is 'sac' but this run's is 'ppo'; resuming"):
        load_checkpoint_with_fallback(path, set_aside_unusable=True, **PPO)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]
    with pytest.raises(CheckpointMismatchError, match="its method is 'fmirl' but this run's is 'gail'"):
        load_checkpoint(path, **{**SAC, "method": "gail"})
    state, used = load_checkpoint_with_fallback(path, **SAC)
    assert used == path and state["frames"] == 20
    # a checkpoint that records no identity, loaded by a run that expects one
    save_checkpoint(_state(30), tmp_path / "bare.pt")
    with pytest.raises(CheckpointMismatchError, match=r"it records no recipe \(this run's is 'fmirl_ppo'\)"):
        load_checkpoint(tmp_path / "bare.pt", **PPO)


def test_run_identity_of_the_recipes():
    from omegaconf import OmegaConf

    sac = OmegaConf.create({"algorithm": "fmirl", "sac": {"lr": 3e-4}, "task": {"name": "hopper"}})
    assert run_identity("recipes/fmirl_sac.py", sac) == SAC
    ppo = OmegaConf.create({"algorithm": "fmirl", "ppo": {"lr": 1e-4}})
    assert run_identity("recipes/fmirl_ppo.py", ppo) == PPO
    assert run_identity("recipes/fm_policy_rl.py", OmegaConf.create({"algorithm": "fpo", "optim": {}})) == \
        {"recipe": "fm_policy_rl", "method": "fpo", "student": None}
    assert run_identity("x.py", OmegaConf.create({})) == {"recipe": "x", "method": None, "student": None}


def test_paired_replay_buffer_saves_carry_the_identity(tmp_path):
    save_checkpoint_and_replay_buffer({"frames": 4}, tmp_path / "checkpoint.pt", _buffer(4), tmp_path / "replay_buffer",
                                      **SAC)
    assert checkpoint_info(tmp_path / "checkpoint.pt")["student"] == "sac"
    with pytest.raises(CheckpointMismatchError, match="its recipe is 'fmirl_sac'"):
        load_checkpoint_with_fallback(tmp_path / "checkpoint.pt", **PPO)


# ---------------------------------------------------------------- pickled code
class _System:
    """Runs ``touch <marker>`` through os.system when unpickled."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("sealed", [False, True], ids=["plain_torch_save", "with_a_valid_record"])
def test_pickled_os_system_is_named_as_pickled_code_and_never_runs(tmp_path, sealed, monkeypatch):
    """Bug: torch 2.13 words its weights_only refusal differently ("unsupported GLOBAL posix.system whose
    module posix is blocked"), and a regex on the old wording reported the file as corrupt."""
    marker = tmp_path / "pwned"
    path = tmp_path / "checkpoint.pt"
    if sealed:  # a valid record does not make it loadable: the hash is integrity, not trust
        save_checkpoint({"frames": 1, "model": _System(marker)}, path)
    else:
        torch.save({"frames": 1, "model": _System(marker)}, path)
    control = tmp_path / "control.pt"
    shutil.copy(path, control)
    torch.load(control, weights_only=False)  # control: the payload is live
    assert marker.exists()
    marker.unlink()
    system = re.escape(f"{os.system.__module__}.{os.system.__name__}")  # posix.system
    message = (rf"{re.escape(str(path))}: refused, it holds pickled objects other than tensors \({system}\): pickled "
               r"code or objects, which weights_only loading refuses; checkpoints are read with "
               r"torch.load\(weights_only=True\) and nothing from this one was run")
    with pytest.raises(CheckpointLoadError, match=message) as err:
        load_checkpoint(path)
    assert not marker.exists()
    assert "weights_only=False" not in str(err.value) and "\n" not in str(err.value)
    # whatever torch's wording (or its exception type) is, the message comes from what the file holds
    real_load = torch.load

    def reworded(*args, **kwargs):
        kwargs["weights_only"] = True
        try:
            return real_load(*args, **kwargs)
        except Exception:
            raise pickle.UnpicklingError("a wording no regex has seen") from None

    monkeypatch.setattr(torch, "load", reworded)
    with pytest.raises(CheckpointLoadError, match=message):
        load_checkpoint(path)
    assert not marker.exists()


# ---------------------------------------------------------------- failed writes
def _only_line(err) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("code, cause", [(errno.ENOSPC, "no space left on device (ENOSPC)"),
                                         (errno.EROFS, "read-only file system (EROFS)"),
                                         (errno.EACCES, "permission denied (EACCES)")])
def test_a_failed_checkpoint_write_is_one_clear_line_and_keeps_the_last_good_one(tmp_path, monkeypatch, code, cause):
    """Bug: a read-only run directory gave a raw OSError; a full disk one without the path."""
    path = _two_checkpoints(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def fail(*args, **kwargs):
        raise OSError(code, os.strerror(code))

    if code == errno.ENOSPC:
        monkeypatch.setattr(os, "fsync", fail)  # the data did not fit: the write (or its flush) fails
    else:
        monkeypatch.setattr(tempfile, "mkstemp", fail)  # the folder refuses a new file
    with pytest.raises(CheckpointWriteError) as err:
        save_checkpoint(_state(30), path)
    monkeypatch.undo()
    assert _only_line(err) == (f"{path}: cannot write the checkpoint: {cause}; the previous checkpoint {path} and its "
                               "backup are unchanged (fix the cause, then --resume the run)")
    assert isinstance(err.value, OSError) and err.value.errno == code
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # nothing written over, no .tmp left
    assert load_checkpoint(path)["frames"] == 20


def _buffer(frames: int) -> TensorDictReplayBuffer:
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(64), batch_size=2)
    rb.extend(TensorDict({"x": torch.arange(float(frames)), "obs": torch.randn(frames, 32)}, [frames]))
    return rb


@pytest.mark.parametrize("how", ["fallocate_enospc", "no_fallocate_little_free_space", "dumps_enospc"])
def test_a_full_disk_while_saving_the_replay_buffer_is_a_clear_error_and_keeps_the_last_pair(tmp_path, monkeypatch,
                                                                                                how):
    """Bug: on a full disk SAC died with a bus error (rc 135) and no message: torchrl writes the buffer
    through memory maps of sparse files. Its space is now reserved first."""
    run = tmp_path / "run"
    for frames in (2, 4):
        save_checkpoint_and_replay_buffer({"frames": frames}, run / "checkpoint.pt", _buffer(frames),
                                          run / "replay_buffer", **SAC)
    before = sorted(p.name for p in run.iterdir())
    dumped = []
    rb = _buffer(6)
    real_dumps = rb.dumps

    def dumps(folder):
        dumped.append(folder)
        if how == "dumps_enospc":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_dumps(folder)

    monkeypatch.setattr(rb, "dumps", dumps)
    if how == "fallocate_enospc":
        def fallocate(fd, offset, length):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        monkeypatch.setattr(os, "posix_fallocate", fallocate, raising=False)
    elif how == "no_fallocate_little_free_space":
        monkeypatch.delattr(os, "posix_fallocate", raising=False)
        usage = collections.namedtuple("usage", "total used free")
        monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10 ** 9, 10 ** 9 - 4096, 4096))
    with pytest.raises(CheckpointWriteError) as err:
        save_checkpoint_and_replay_buffer({"frames": 6}, run / "checkpoint.pt", rb, run / "replay_buffer", **SAC)
    monkeypatch.undo()
    expected = (rf"{re.escape(str(run))}/replay_buffer: cannot write the replay buffer \(saved with the checkpoint of "
                r"frame 6, \d+\.\d MiB\): no space left on device \(ENOSPC\); the previous checkpoint and the replay "
                r"buffers saved with it are unchanged \(fix the cause, then --resume the run\)")
    assert re.fullmatch(expected, _only_line(err))
    assert err.value.errno == errno.ENOSPC
    assert len(dumped) == (1 if how == "dumps_enospc" else 0)  # else refused before torchrl's memory-mapped write
    assert sorted(p.name for p in run.iterdir()) == before  # no partial folder, no scratch file
    state, used = load_checkpoint_with_fallback(run / "checkpoint.pt", **SAC)
    restored = TensorDictReplayBuffer(storage=LazyTensorStorage(64), batch_size=2)
    load_paired_replay_buffer(restored, run / "replay_buffer", state)
    assert used.name == "checkpoint.pt" and state["frames"] == 4 and restored[:]["x"].tolist() == [0.0, 1.0, 2.0, 3.0]


def test_reserving_the_replay_buffer_space_leaves_nothing_behind(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint_and_replay_buffer({"frames": 5}, path, _buffer(5), tmp_path / "replay_buffer")
    assert not list(tmp_path.glob(".space-check.*"))
    assert replay_mod._buffer_nbytes(_buffer(5)) >= 64 * 33 * 4  # the storage's capacity, not its fill
