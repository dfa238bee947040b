"""Replay buffers saved beside checkpoints, and the pairing of the two.

An off-policy run's checkpoint records which buffer was saved with it (``{"frames", "id"}`` under
:data:`~torchrl_fmirl.training.checkpoint.REPLAY_BUFFER_KEY`), and the buffer's folder carries the
same record: :func:`save_checkpoint_and_replay_buffer` writes the buffer first, then the
checkpoint, so a kill between the two leaves the previous pair usable, and
:func:`load_paired_replay_buffer` loads only the buffer of the checkpoint being resumed. A buffer
folder is checked before torchrl reads it (no pickle files, no links out of it), and its disk space
is reserved before torchrl writes it through memory maps, where a full disk would be a ``SIGBUS``
rather than an error.
"""
from __future__ import annotations

import errno
import json
import logging
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch

from torchrl_fmirl._safe_files import UnsafeFileError, check_tensordict_dir
from torchrl_fmirl.training.atomic_files import CheckpointWriteError, backup_path, fsync_dir, write_error
from torchrl_fmirl.training.checkpoint import (
    REPLAY_BUFFER_KEY,
    CheckpointLoadError,
    load_checkpoint,
    save_checkpoint,
)

__all__ = ["ReplayBufferMismatchError", "check_replay_buffer_dir", "find_paired_replay_buffer",
           "load_paired_replay_buffer", "load_replay_buffer", "paired_replay_buffer_path",
           "save_checkpoint_and_replay_buffer", "save_replay_buffer"]

log = logging.getLogger("torchrl_fmirl")

# ---------------------------------------------------------------- replay buffers
_SPACE_CHECK = ".space-check."


def _buffer_nbytes(buffer) -> int:
    """Bytes of the tensors ``buffer.dumps`` writes (its storage; 0 if unknown)."""
    from tensordict import TensorDictBase

    storage = getattr(buffer, "storage", None) or getattr(buffer, "_storage", None)
    data = getattr(storage, "_storage", None)
    if isinstance(data, torch.Tensor):
        return data.numel() * data.element_size()
    if isinstance(data, TensorDictBase):
        leaves = [t for t in data.values(True, True) if isinstance(t, torch.Tensor)]
        return sum(t.numel() * t.element_size() for t in leaves) + 4096 * len(leaves)
    return 0


def _reserve_space(folder: Path, nbytes: int) -> None:
    """Make sure ``nbytes`` can be written in ``folder`` (``posix_fallocate`` of a scratch file,
    removed again; where unsupported, the free space): torchrl writes a buffer's storage through
    memory maps of sparse files, where a full disk kills the process with ``SIGBUS`` (rc 135)
    instead of raising. Raises ``OSError(ENOSPC)`` / the folder's own error."""
    for stale in folder.glob(_SPACE_CHECK + "*.tmp"):  # left by a process killed during the check
        stale.unlink(missing_ok=True)
    if nbytes <= 0:
        return
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=_SPACE_CHECK, suffix=".tmp")
    try:
        try:
            if not hasattr(os, "posix_fallocate"):
                raise OSError(errno.EOPNOTSUPP, "posix_fallocate unavailable")
            os.posix_fallocate(fd, 0, nbytes)
        except OSError as err:
            if err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
                raise OSError(err.errno, os.strerror(err.errno)) from None
            if shutil.disk_usage(folder).free < nbytes:  # fallocate unsupported here: the free space
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)) from None
    finally:
        os.close(fd)
        os.unlink(tmp)


def _buffer_write_error(err: OSError, where: Path, nbytes: int, kept: str, frames=None) -> CheckpointWriteError:
    size = f"{nbytes / 2 ** 20:.1f} MiB" if nbytes else ""
    which = f"saved with the checkpoint of frame {frames}" if frames is not None else ""
    detail = f" ({', '.join(x for x in (which, size) if x)})" if which or size else ""
    return write_error(err, where, f"the replay buffer{detail}", kept)


def _write_replay_buffer(buffer, folder: Path, frames: int | None) -> None:
    """``buffer.dumps(folder)`` without ``prefetch.pkl``, plus ``frames.json``; the disk space
    of its storage is reserved first (:func:`_reserve_space`: a full disk is an ``OSError``,
    not the ``SIGBUS`` of a memory-mapped write)."""
    if getattr(buffer, "_prefetch_cap", 0):
        raise ValueError("save_replay_buffer: buffers with prefetch are not supported (torchrl pickles the "
                         "prefetch queue to prefetch.pkl, which load_replay_buffer refuses)")
    folder.parent.mkdir(parents=True, exist_ok=True)
    _reserve_space(folder.parent, _buffer_nbytes(buffer) + 2 ** 20)  # + the JSON metadata, blocks
    buffer.dumps(folder)
    (folder / "prefetch.pkl").unlink(missing_ok=True)  # torchrl writes it even without prefetch (None state)
    (folder / "frames.json").write_text(json.dumps({"frames": frames}))


def save_replay_buffer(buffer, path: str | os.PathLike, frames: int | None = None) -> Path:
    """``buffer.dumps(...)`` (torchrl: storage as a tensordict memmap + JSON, no pickle) to the
    folder ``path``, swapped in whole: written to ``path.tmp``, the previous copy kept as
    ``path.old`` until the new one is in place (see :func:`load_replay_buffer`). ``frames``
    (e.g. the frame count of the checkpoint saved with it) is recorded in ``frames.json``.

    To save a buffer *with a checkpoint*, use :func:`save_checkpoint_and_replay_buffer`, which
    pairs the two so that a resume never combines a checkpoint with another one's buffer."""
    path = Path(path)
    tmp, old = path.with_name(path.name + ".tmp"), path.with_name(path.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        _write_replay_buffer(buffer, tmp, frames)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise _buffer_write_error(err, path, _buffer_nbytes(buffer),
                                  f"the previous copy {path} is unchanged" if path.exists()
                                  else "nothing was written over") from None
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
    if path.is_symlink():
        raise UnsafeFileError(f"{path}: refused, a symbolic link (a saved replay buffer is read only through its "
                              "own files)")
    for child in path.iterdir():
        if child.is_symlink():
            raise UnsafeFileError(f"{child}: refused, a symbolic link in a saved replay buffer (it could point "
                                  "outside the folder)")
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
                if sub.is_symlink() or not (sub.is_file() and sub.name in _RB_DIRS[child.name]):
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
    path = Path(path)
    for candidate in (path, path.with_name(path.name + ".old")):
        if candidate.is_dir():
            check_replay_buffer_dir(candidate)
            buffer.loads(candidate)
            marker = candidate / "frames.json"
            return json.loads(marker.read_text())["frames"] if marker.is_file() else None
    return False


# ---------------------------------------------------------------- checkpoint + replay buffer pairs
class ReplayBufferMismatchError(CheckpointLoadError):
    """No saved replay buffer belongs to the checkpoint being resumed (missing, or saved with another
    checkpoint); the message names the folder, the frames wanted and the buffers found."""


_NOT_RECORDED = object()  # a checkpoint written before buffers were paired with checkpoints


def paired_replay_buffer_path(path: str | os.PathLike, frames: int, pair_id: str) -> Path:
    """The folder of the replay buffer saved with the checkpoint at ``frames`` whose record holds
    ``pair_id`` (a random hex string drawn at each save): ``<path>.frames-<frames>.<pair_id>``,
    e.g. ``replay_buffer.frames-4096.3f9a0c1d2b7e4a65``."""
    path = Path(path)
    return path.with_name(f"{path.name}.frames-{int(frames)}.{pair_id}")


def _marker(folder: Path) -> tuple:
    """``(frames, id)`` recorded in a saved buffer's ``frames.json`` (``id`` None for a buffer
    saved by :func:`save_replay_buffer`); ``(None, None)`` if unreadable."""
    try:
        data = json.loads((folder / "frames.json").read_text())
        return data["frames"], data.get("id")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None, None


def _record_key(checkpoint: dict):
    """``(frames, id)`` a checkpoint's buffer must record; ``None`` if no buffer was saved with it.
    A checkpoint of an older version (no record) pairs with a buffer of its frames and no id."""
    record = checkpoint.get(REPLAY_BUFFER_KEY, _NOT_RECORDED)
    if record is None:
        return None
    if record is _NOT_RECORDED:
        return int(checkpoint["frames"]), None
    pair_id = str(record.get("id")) if isinstance(record, dict) else ""
    if not isinstance(record, dict) or not re.fullmatch(r"[0-9a-f]{1,64}", pair_id):
        raise CheckpointLoadError(f"the checkpoint's replay-buffer record {record!r} "
                                  "is not {'frames': int, 'id': hex}")
    return int(record["frames"]), pair_id


def _buffer_folders(path: Path) -> list[tuple[Path, bool]]:
    """``(folder, complete)`` of every replay-buffer folder of ``path`` in its parent: the paired
    ``<name>.frames-<F>.<id>`` folders, the single-folder layout of older versions ``<name>`` /
    ``<name>.old`` (all complete) and the ``.tmp`` leftovers of a killed writer."""
    pattern = re.compile(re.escape(path.name) + r"(\.frames-\d+\.[0-9a-f]+)?(\.tmp|\.old)?")
    if not path.parent.is_dir():
        return []
    out = []
    for child in sorted(path.parent.iterdir()):
        m = pattern.fullmatch(child.name)
        if m and child.is_dir() and not (m.group(1) and m.group(2) == ".old"):
            out.append((child, m.group(2) != ".tmp"))
    return out


def save_checkpoint_and_replay_buffer(state: dict, path: str | os.PathLike, buffer,
                                      buffer_path: str | os.PathLike, **identity) -> Path:
    """Save a checkpoint and the replay buffer it belongs to as a pair, so that
    :func:`load_paired_replay_buffer` always gives a resumed run the buffer of the checkpoint it
    loaded (``checkpoint.pt``, or ``checkpoint.prev.pt`` when the newest is unusable).

    1. ``buffer`` goes to a new folder ``<buffer_path>.frames-<F>.<id>``
       (:func:`paired_replay_buffer_path`; ``F = state["frames"]``, ``id`` drawn from
       ``os.urandom``, so the global RNGs are untouched): written as ``<folder>.tmp`` and renamed
       into place (``os.replace``), ``F`` and ``id`` recorded in its ``frames.json``;
    2. then the checkpoint, holding ``state["replay_buffer"] = {"frames": F, "id": id}``,
       atomically with rotation (:func:`save_checkpoint`: the previous one becomes the backup
       ``<stem>.prev<suffix>``);
    3. then every buffer folder that belongs to neither ``path`` nor its backup is deleted (older
       pairs, the single-folder layout of older versions once no checkpoint uses it, leftovers
       of a killed writer): two buffers are kept, three while the next one is written.

    No existing folder is written over: a kill anywhere leaves each checkpoint with its own
    buffer (a buffer written but not yet paired is deleted by the next save). With
    ``buffer=None`` the checkpoint records that no buffer was saved with it
    (``state["replay_buffer"] = None``: its resume starts with an empty buffer).

    ``identity``: ``recipe``, ``method``, ``student``, ``metadata`` of :func:`save_checkpoint`.
    A failed write (full disk: the buffer's space is reserved before torchrl's memory-mapped
    write, which would otherwise die of ``SIGBUS``; read-only folder) is a
    :class:`CheckpointWriteError` naming the folder and the cause; the previous checkpoint, its
    backup and their buffers are then unchanged."""
    import secrets

    path, buffer_path = Path(path), Path(buffer_path)
    frames = int(state["frames"])
    record: dict[str, Any] | None = None
    if buffer is not None:
        record = {"frames": frames, "id": secrets.token_hex(8)}
        folder = paired_replay_buffer_path(buffer_path, frames, record["id"])
        tmp = folder.with_name(folder.name + ".tmp")
        try:
            _write_replay_buffer(buffer, tmp, frames)
            (tmp / "frames.json").write_text(json.dumps(record))
            os.replace(tmp, folder)
        except BaseException as err:
            shutil.rmtree(tmp, ignore_errors=True)
            if isinstance(err, OSError):
                kept = ("the previous checkpoint and the replay buffers saved with it are unchanged (fix the cause, "
                        "then --resume the run)" if path.exists() or backup_path(path).exists()
                        else "no checkpoint was there before")
                raise _buffer_write_error(err, buffer_path, _buffer_nbytes(buffer), kept, frames) from None
            raise
        fsync_dir(folder.parent)
    save_checkpoint({**state, REPLAY_BUFFER_KEY: record}, path, **identity)
    keep = {(record["frames"], record["id"])} if record is not None else set()
    try:
        backup = _record_key(load_checkpoint(backup_path(path)))
        if backup is not None:
            keep.add(backup)
    except (FileNotFoundError, CheckpointLoadError, KeyError, TypeError, ValueError):
        pass  # no usable backup: no resume could use its buffer
    for candidate, complete in _buffer_folders(buffer_path):
        if not (complete and _marker(candidate) in keep):
            shutil.rmtree(candidate, ignore_errors=True)
    return path


def find_paired_replay_buffer(buffer_path: str | os.PathLike, checkpoint: dict, *,
                              allow_empty: bool = False) -> Path | None:
    """The saved replay-buffer folder that belongs to ``checkpoint`` (a state read by
    :func:`load_checkpoint` / :func:`load_checkpoint_with_fallback`: the one being resumed), or
    ``None`` when the run is to continue with an empty buffer.

    A checkpoint written by :func:`save_checkpoint_and_replay_buffer` names its buffer
    (``checkpoint["replay_buffer"]``: frames and id); one of an older version (no record) pairs
    with ``<buffer_path>`` or ``<buffer_path>.old`` (the single-folder layout of
    :func:`save_replay_buffer`) if its ``frames.json`` records the checkpoint's frames. Every
    candidate is checked with :func:`check_replay_buffer_dir` (pickles refused, naming the file).
    ``None`` when the checkpoint records that no buffer was saved with it (``replay_buffer:
    None``, e.g. ``train_expert.py --no-save-buffer``).

    When no folder matches (deleted or moved by hand; a checkpoint of an older version whose
    buffer was saved at another frame count), resuming would either drop the buffer or mix one
    checkpoint with another's buffer, and the run would differ from the uninterrupted one, so a
    :class:`ReplayBufferMismatchError` names ``buffer_path``'s folder, the frames wanted and the
    buffers found. With ``allow_empty=True`` (the recipes' ``--allow-empty-buffer``) a warning says
    so and ``None`` is returned: the run continues with an empty buffer."""
    buffer_path = Path(buffer_path)
    key = _record_key(checkpoint)
    if key is None:
        return None
    frames, pair_id = key
    candidates = ([paired_replay_buffer_path(buffer_path, frames, pair_id)] if pair_id is not None else
                  [buffer_path, buffer_path.with_name(buffer_path.name + ".old")])
    for candidate in candidates:
        if candidate.is_dir():
            check_replay_buffer_dir(candidate)
            if _marker(candidate) == key:
                return candidate
    found = [f"{c.name} (frames {_marker(c)[0]})" for c, complete in _buffer_folders(buffer_path) if complete]
    msg = (f"{buffer_path.parent}: no saved replay buffer belongs to the checkpoint being resumed (frame {frames}; "
           f"looked for {' or '.join(c.name for c in candidates)} with frames {frames}"
           + (f" and id {pair_id}" if pair_id else "") + f"), found {', '.join(found) if found else 'none'}. "
           "Resuming with another buffer or none would make the run differ from the uninterrupted one")
    if not allow_empty:
        raise ReplayBufferMismatchError(msg + "; to continue with an empty replay buffer instead, resume with "
                                        "--allow-empty-buffer (allow_empty=True)")
    msg += "; continuing with an empty replay buffer (allow_empty=True)"
    warnings.warn(msg, stacklevel=2)
    log.warning(msg)
    return None


def load_paired_replay_buffer(buffer, buffer_path: str | os.PathLike, checkpoint: dict, *,
                              allow_empty: bool = False) -> Path | None:
    """Fill ``buffer`` with the replay buffer saved with ``checkpoint`` by
    :func:`save_checkpoint_and_replay_buffer` (:func:`find_paired_replay_buffer` picks the folder;
    none matching is a :class:`ReplayBufferMismatchError` unless ``allow_empty``). Returns the
    folder read, or ``None`` when ``buffer`` is left as it was (empty on a resume)."""
    folder = find_paired_replay_buffer(buffer_path, checkpoint, allow_empty=allow_empty)
    if folder is not None:
        load_replay_buffer(buffer, folder)  # checks the folder again, then buffer.loads
    return folder
