"""Atomic, pickle-free checkpoints and RNG state capture for resumable runs.

Why not ``torchrl.checkpoint`` (torchrl 0.15's ``Checkpoint`` / ``RunCheckpointer`` /
``CheckpointRotation``)? Its default state-dict payload is a tensordict directory read back with
``tensordict.load(directory)``, i.e. ``TensorDict.load_memmap`` with tensordict 0.15's default
``allow_pickle`` (non-tensor leaves are unpickled, with a warning): a shared checkpoint folder
could run code when opened. The single-file format here is read with
``torch.load(weights_only=True)`` only; rotation (the newest checkpoint plus one backup) and the
fallback to the backup are implemented below.
"""
from __future__ import annotations

import os
import pickle
import random
import shutil
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np
import torch

from torchrl_fmirl._safe_files import UnsafeFileError, check_tensordict_dir


class CheckpointLoadError(ValueError):
    """A checkpoint file is missing, corrupt, or holds pickled code; the message names the file."""


def rng_state() -> dict:
    """torch, numpy and python RNG states as tensors/ints (loadable with ``weights_only``)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "python": {"version": int(py_version), "state": torch.tensor(py_state, dtype=torch.int64),
                   "gauss": py_gauss},
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"]))
    p = state["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["state"].tolist()), p["gauss"]))


def backup_path(path: str | os.PathLike) -> Path:
    """Where :func:`save_checkpoint` keeps the previous checkpoint: ``checkpoint.prev.pt``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_checkpoint(state: dict, path: str | os.PathLike, *, keep_backup: bool = True) -> Path:
    """Write ``state`` (tensors, state dicts, numbers, strings, lists, dicts) to ``path``
    atomically: a temporary file in the same folder, fsync'd, then renamed over ``path``. With
    ``keep_backup`` the checkpoint it replaces is kept as ``<stem>.prev<suffix>`` (rotation: the
    newest and one backup), which :func:`load_checkpoint_with_fallback` uses when the newest is
    corrupt."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(path.name + ".*.tmp"):  # left by a writer killed mid-write
        stale.unlink(missing_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        if keep_backup and path.exists():
            os.replace(path, backup_path(path))  # killed here: the backup is found by the loader
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load a checkpoint written by :func:`save_checkpoint` without unpickling code
    (``torch.load(weights_only=True)``). A missing file is a ``FileNotFoundError``; a file that
    is not a torch checkpoint, is truncated, or holds anything but tensors and plain containers
    (a pickled object: its code is never run) is a :class:`CheckpointLoadError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {path}.")
    if path.stat().st_size == 0:
        raise CheckpointLoadError(f"{path}: empty file (0 bytes), not a checkpoint.")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        import re

        found = re.search(r"Unsupported (global|class): \S+( \S+)?", str(err))
        if found:
            raise CheckpointLoadError(
                f"{path}: refused, it holds pickled objects other than tensors ({found.group(0).strip()}); "
                "checkpoints are loaded with weights_only=True and no code from them is run."
            ) from None
        raise CheckpointLoadError(f"{path}: corrupt or not a torch checkpoint (neither a torch zip archive nor a "
                                  "readable stream of tensors).") from None
    except (RuntimeError, EOFError, ValueError, OSError, zipfile.BadZipFile, KeyError, AttributeError) as err:
        msg = " ".join(str(err).split())[:200]
        raise CheckpointLoadError(f"{path}: corrupt or not a torch checkpoint ({type(err).__name__}: {msg}).") from None
    if not isinstance(state, dict):
        raise CheckpointLoadError(f"{path}: expected a dict of states, got {type(state).__name__}.")
    return state


def load_checkpoint_with_fallback(path: str | os.PathLike, *, required: tuple[str, ...] = ()) -> tuple[dict, Path]:
    """The newest loadable checkpoint of ``path`` and its backup ``<stem>.prev<suffix>``:
    ``(state, file_used)``. If the newest is missing, corrupt or lacks a ``required`` key, the
    backup is used with a warning naming both; if neither loads, a :class:`CheckpointLoadError`
    names both files and their errors."""
    path = Path(path)
    errors = []
    for candidate in (path, backup_path(path)):
        if not candidate.exists():
            errors.append(f"{candidate}: missing")
            continue
        try:
            state = load_checkpoint(candidate)
            missing = [k for k in required if k not in state]
            if missing:
                raise CheckpointLoadError(f"{candidate}: lacks {missing}")
        except CheckpointLoadError as err:
            errors.append(str(err))
            continue
        if candidate != path:
            msg = (f"checkpoint {path} could not be used ({errors[0]}); falling back to the backup "
                   f"{candidate} (one checkpoint interval older)")
            warnings.warn(msg, stacklevel=2)
            print(f"WARNING: {msg}")
        return state, candidate
    raise CheckpointLoadError("no usable checkpoint: " + "; ".join(errors))


def save_replay_buffer(buffer, path: str | os.PathLike, frames: int | None = None) -> Path:
    """``buffer.dumps(...)`` (torchrl: storage as a tensordict memmap + JSON, no pickle) to the
    folder ``path``, swapped in whole: written to ``path.tmp``, the previous copy kept as
    ``path.old`` until the new one is in place (see :func:`load_replay_buffer`). ``frames``
    (e.g. the frame count of the checkpoint saved with it) is recorded in ``frames.json``."""
    import json

    path = Path(path)
    tmp, old = path.with_name(path.name + ".tmp"), path.with_name(path.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    if getattr(buffer, "_prefetch_cap", 0):
        raise ValueError("save_replay_buffer: buffers with prefetch are not supported (torchrl pickles the "
                         "prefetch queue to prefetch.pkl, which load_replay_buffer refuses)")
    buffer.dumps(tmp)
    (tmp / "prefetch.pkl").unlink(missing_ok=True)  # torchrl writes it even without prefetch (None state)
    (tmp / "frames.json").write_text(json.dumps({"frames": frames}))
    if path.exists():  # only then is .old stale: path is a complete copy while .old goes
        shutil.rmtree(old, ignore_errors=True)
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)
    return path


_RB_FILES = {"buffer_metadata.json", "frames.json"}
_RB_DIRS = {"storage": ("storage_metadata.json",), "writer": ("metadata.json",), "sampler": ()}


def check_replay_buffer_dir(path: str | os.PathLike) -> None:
    """Refuse (:class:`~torchrl_fmirl._safe_files.UnsafeFileError`, naming the file) a replay-buffer
    folder holding anything ``buffer.loads`` would unpickle or ``torch.load``: ``prefetch.pkl``,
    ``transform.t``, sampler ``.pt`` files, non-tensor or truncated storage leaves. Only JSON
    metadata and a plain-tensor memmap storage pass."""
    path = Path(path)
    for child in path.iterdir():
        if child.is_file() and child.name in _RB_FILES:
            continue
        if child.is_file() and child.name == "transform.t":  # the buffer transform's state dict
            try:  # torchrl reads it with torch.load: only accept what weights_only=True reads
                torch.load(child, map_location="cpu", weights_only=True)
            except Exception:  # noqa: BLE001
                raise UnsafeFileError(f"{child}: refused, it is not a plain tensor state dict (weights_only=True "
                                      "cannot read it: it holds pickled objects or is corrupt)") from None
            continue
        if child.is_dir() and child.name == "storage" and (child / "meta.json").exists():
            check_tensordict_dir(child, extra_files=_RB_DIRS["storage"])
            continue
        if child.is_dir() and child.name in _RB_DIRS:
            for sub in child.iterdir():
                if not (sub.is_file() and sub.name in _RB_DIRS[child.name]):
                    raise UnsafeFileError(f"{sub}: refused, replay-buffer {child.name} state other than JSON "
                                          "metadata would be unpickled or torch.load'ed")
            continue
        kind = "a pickle: its code would run on load" if child.suffix in (".pkl", ".pickle", ".pt", ".t") \
            else "unexpected entry"
        raise UnsafeFileError(f"{child}: refused, a saved replay buffer holds only JSON metadata and tensor "
                              f"memmaps ({kind})")


def load_replay_buffer(buffer, path: str | os.PathLike) -> int | None | bool:
    """Fill ``buffer`` from a folder written by :func:`save_replay_buffer` (or the ``.old`` copy
    a writer killed mid-swap left), after :func:`check_replay_buffer_dir` (pickles such as
    ``prefetch.pkl`` are refused, naming the file). Returns the ``frames`` recorded with it
    (``None`` if none was), or ``False`` if there is no saved buffer."""
    import json

    path = Path(path)
    for candidate in (path, path.with_name(path.name + ".old")):
        if candidate.is_dir():
            check_replay_buffer_dir(candidate)
            buffer.loads(candidate)
            marker = candidate / "frames.json"
            return json.loads(marker.read_text())["frames"] if marker.is_file() else None
    return False
