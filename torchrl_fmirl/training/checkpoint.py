"""Atomic, pickle-free checkpoints and RNG state capture for resumable runs."""
from __future__ import annotations

import os
import random
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch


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


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """Write ``state`` (tensors, state dicts, numbers, strings, lists, dicts) to ``path``
    atomically: a temporary file in the same folder, fsync'd, then renamed over ``path``."""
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
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load a checkpoint written by :func:`save_checkpoint` without unpickling code
    (``torch.load(weights_only=True)``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {path}.")
    return torch.load(path, map_location="cpu", weights_only=True)


def save_replay_buffer(buffer, path: str | os.PathLike, frames: int | None = None) -> Path:
    """``buffer.dumps(...)`` (torchrl: storage as a tensordict memmap + JSON, no pickle) to the
    folder ``path``, swapped in whole: written to ``path.tmp``, the previous copy kept as
    ``path.old`` until the new one is in place (see :func:`load_replay_buffer`). ``frames``
    (e.g. the frame count of the checkpoint saved with it) is recorded in ``frames.json``."""
    import json

    path = Path(path)
    tmp, old = path.with_name(path.name + ".tmp"), path.with_name(path.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    buffer.dumps(tmp)
    (tmp / "frames.json").write_text(json.dumps({"frames": frames}))
    if path.exists():  # only then is .old stale: path is a complete copy while .old goes
        shutil.rmtree(old, ignore_errors=True)
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)
    return path


def load_replay_buffer(buffer, path: str | os.PathLike) -> int | None | bool:
    """Fill ``buffer`` from a folder written by :func:`save_replay_buffer` (or the ``.old`` copy
    a writer killed mid-swap left). Returns the ``frames`` recorded with it (``None`` if none
    was), or ``False`` if there is no saved buffer."""
    import json

    path = Path(path)
    for candidate in (path, path.with_name(path.name + ".old")):
        if candidate.is_dir():
            buffer.loads(candidate)
            marker = candidate / "frames.json"
            return json.loads(marker.read_text())["frames"] if marker.is_file() else None
    return False
