"""Atomic, pickle-free, verified checkpoints and RNG state capture for resumable runs.

Why not ``torchrl.checkpoint`` (torchrl 0.15's ``Checkpoint`` / ``RunCheckpointer`` /
``CheckpointRotation``)? Its default state-dict payload is a tensordict directory read back with
``tensordict.load(directory)``, i.e. ``TensorDict.load_memmap`` with tensordict 0.15's default
``allow_pickle`` (non-tensor leaves are unpickled, with a warning): a shared checkpoint folder
could run code when opened. The single-file format here is read with
``torch.load(weights_only=True)`` only; rotation (the newest checkpoint plus one backup) and the
fallback to the backup are implemented below; the writes themselves in
:mod:`~torchrl_fmirl.training.atomic_files`, and the pairing of a checkpoint with the replay
buffer saved with it in :mod:`~torchrl_fmirl.training.replay_checkpoint`.

The file format (``torchrl_fmirl.checkpoint/1``): the torch zip archive ``torch.save`` writes,
whose zip comment (the end-of-central-directory record's, which torch never writes and ignores
on load, so ``torch.load(path, weights_only=True)`` still reads the file) holds an integrity
record::

    torchrl_fmirl.checkpoint/1\\n{"method": ..., "recipe": ..., "student": ..., ...}\\n<sha256 hex>

The SHA-256 covers every byte of the file before it (the whole archive, the comment's length
field and the JSON identity of the run that wrote it), so a bit flip anywhere is detected
without unpickling anything: in the archive or the JSON (the hash differs), in the hash itself
(it no longer matches), in the record's framing (no record at the end of a zip: refused).

:func:`load_checkpoint` checks, in this order: the hash; the recipe / method / student the
caller expects; ``torch.load(weights_only=True)`` (pickled code is refused by name, whatever
torch's wording); then the content: no NaN in any tensor, counters (``frames``,
``iteration``, ...) non-negative integers. A failure is a :class:`CheckpointLoadError` naming the
file and the field; :func:`load_checkpoint_with_fallback` then uses the backup. Files without
the record (plain ``torch.save``, versions before 0.1.0's verified checkpoints) are refused
unless ``allow_unverified=True``.

A write that fails (full disk, read-only or foreign-owned run directory) is a one-line
:class:`~torchrl_fmirl.training.atomic_files.CheckpointWriteError` naming the path and the cause
(``ENOSPC``, ``EROFS``, ``EACCES``, ...); the previous checkpoint and its backup are never
written over.
"""
from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
import random
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_fmirl._version import __version__ as _PACKAGE_VERSION
from torchrl_fmirl.training.atomic_files import backup_path, describe_os_error, write_atomic
from torchrl_fmirl.training.load_refusal import refusal_of_load_error

log = logging.getLogger("torchrl_fmirl")


class CheckpointLoadError(ValueError):
    """A checkpoint file is missing, corrupt, altered, holds pickled code or values out of range;
    the message names the file (and the field)."""


class CheckpointMismatchError(CheckpointLoadError):
    """A checkpoint written by another recipe, method or student kind than the run loading it."""


def rng_state() -> dict:
    """torch, numpy and python RNG states as tensors/ints (loadable with ``weights_only``)."""
    name, keys, pos, has_gauss, cached = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        # get_state() returns the legacy tuple (its default); numpy's stub unions it with the dict form
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),  # type: ignore[attr-defined]
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "python": {"version": int(py_version), "state": torch.tensor(py_state, dtype=torch.int64),
                   "gauss": py_gauss},
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = state["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["state"].tolist()), p["gauss"]))


def _kept_checkpoint(path: Path) -> str:
    """What a failed checkpoint write left, for its message."""
    backup = backup_path(path)
    if path.exists():
        return (f"the previous checkpoint {path}{' and its backup are' if backup.exists() else ' is'} unchanged "
                "(fix the cause, then --resume the run)")
    if backup.exists():
        return f"the previous checkpoint is kept as {backup} (fix the cause, then --resume the run)"
    return "no checkpoint was there before"


# ---------------------------------------------------------------- the integrity record
FORMAT = "torchrl_fmirl.checkpoint/1"
_MAGIC = (FORMAT + "\n").encode()
_EOCD = b"PK\x05\x06"  # the zip end-of-central-directory record: 22 bytes + its comment
_HEX64 = re.compile(rb"[0-9a-f]{64}")
IDENTITY_FIELDS = ("recipe", "method", "student")


def _seal(body: bytes, record: dict) -> bytes:
    """``body`` (a ``torch.save`` zip archive) with the integrity record as its zip comment."""
    if len(body) < 22 or body[-22:-18] != _EOCD or body[-2:] != b"\0\0":
        raise RuntimeError("save_checkpoint: torch.save did not write a zip archive ending in a comment-free "
                           "end-of-central-directory record; the integrity record cannot be added")
    meta = json.dumps(record, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()
    comment_len = len(_MAGIC) + len(meta) + 1 + 64
    if comment_len > 0xFFFF:
        raise ValueError(f"save_checkpoint: the checkpoint's metadata is too long ({len(meta)} bytes of JSON)")
    prefix = body[:-2] + comment_len.to_bytes(2, "little") + _MAGIC + meta + b"\n"
    return prefix + hashlib.sha256(prefix).hexdigest().encode()


def _inspect(data: bytes) -> tuple[str, Any]:
    """``("ok", record)``, ``("mismatch", (recorded, actual))``, ``("damaged", why)`` or
    ``("none", None)`` (no record: a plain ``torch.save`` archive, or not a zip archive at all)."""
    recorded = data[-64:]
    actual = hashlib.sha256(data[:-64]).hexdigest()
    at = data.rfind(_MAGIC, max(0, len(data) - 0xFFFF - 64))
    if _HEX64.fullmatch(recorded) and recorded.decode() == actual:
        eocd = at - 22
        if at < 22 or data[eocd:eocd + 4] != _EOCD or \
                int.from_bytes(data[eocd + 20:eocd + 22], "little") != len(data) - at:
            return "damaged", "its integrity record is not the zip comment it should be"
        try:
            record = json.loads(data[at + len(_MAGIC):-65].decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            return "damaged", "its integrity record's JSON is unreadable"
        if not isinstance(record, dict):
            return "damaged", "its integrity record's JSON is not an object"
        return "ok", record
    if at >= 0:
        return "mismatch", (recorded.decode("ascii", "replace"), actual)
    eocd = data.rfind(_EOCD, max(0, len(data) - 0xFFFF - 22))
    if eocd >= 0 and eocd + 22 < len(data):  # a zip with a comment (torch writes none): ours, damaged
        return "damaged", "its integrity record (the zip comment) is damaged"
    return "none", None


def checkpoint_info(path: str | os.PathLike) -> dict:
    """The integrity record of a checkpoint written by :func:`save_checkpoint` (``recipe``,
    ``method``, ``student``, ``torchrl_fmirl_version``, ..., and ``sha256``), read and checked
    without unpickling anything; a :class:`CheckpointLoadError` if the file has no intact one."""
    path = Path(path)
    data = _read(path)
    status, detail = _inspect(data)
    if status != "ok":
        raise CheckpointLoadError(_integrity_refusal(path, status, detail))
    return {**detail, "sha256": data[-64:].decode()}


def _integrity_refusal(path: Path, status: str, detail) -> str:
    if status == "mismatch":
        return (f"{path}: SHA-256 mismatch (the file's content differs from the hash recorded in it): it was altered "
                "or corrupted after it was written (a bit flip on disk, a partial copy); not loaded")
    if status == "damaged":
        return f"{path}: {detail}; the file was altered or corrupted after it was written; not loaded"
    return (f"{path}: no SHA-256 integrity record (written by plain torch.save, or by torchrl_fmirl before "
            "checkpoints were verified); refused, its content cannot be checked. If you trust where it came from, "
            "load_checkpoint(path, allow_unverified=True) reads it and save_checkpoint rewrites it verified")


# ---------------------------------------------------------------- save
STUDENT_SECTIONS = ("sac", "ppo")  # a recipe config's student section (recipes/config/student/<kind>.yaml)


def run_identity(script: str | os.PathLike | None, cfg: Any = None) -> dict[str, Any]:
    """The ``recipe`` / ``method`` / ``student`` keywords of :func:`save_checkpoint` and
    :func:`load_checkpoint_with_fallback` for a run of ``script`` (``"recipes/fmirl_sac.py"`` ->
    ``"fmirl_sac"``) with the config ``cfg``: ``method`` is ``cfg.algorithm`` (``fmirl``,
    ``gail``, ``fm_ppo``, ...), ``student`` the student section the config holds (``sac`` or
    ``ppo``); ``None`` where there is none (not recorded, not checked)."""
    def select(key):
        if cfg is None:
            return None
        try:
            from omegaconf import OmegaConf

            if OmegaConf.is_config(cfg):
                return OmegaConf.select(cfg, key, default=None)
        except ImportError:  # pragma: no cover - omegaconf comes with hydra, a dependency
            pass
        return cfg.get(key) if isinstance(cfg, Mapping) else None

    method = select("algorithm")
    return {"recipe": Path(script).stem if script else None,
            "method": str(method) if method is not None else None,
            "student": next((kind for kind in STUDENT_SECTIONS if select(kind) is not None), None)}


def _identity(recipe, method, student, metadata) -> dict:
    record: dict[str, Any] = {}
    for key, value in {**(metadata or {}), "recipe": recipe, "method": method, "student": student}.items():
        if value is None:
            continue
        if not isinstance(key, str) or not isinstance(value, (str, int, float, bool)):
            raise TypeError(f"save_checkpoint: metadata {key!r} = {value!r} must be a string, number or bool")
        record[key] = value
    record.setdefault("torchrl_fmirl_version", _PACKAGE_VERSION)
    record.setdefault("torch_version", torch.__version__)
    return record


def save_checkpoint(state: dict, path: str | os.PathLike, *, keep_backup: bool = True, recipe: str | None = None,
                    method: str | None = None, student: str | None = None,
                    metadata: Mapping[str, Any] | None = None) -> Path:
    """Write ``state`` (tensors, state dicts, numbers, strings, lists, dicts) to ``path``
    atomically: a temporary file in the same folder, fsync'd, then renamed over ``path``. With
    ``keep_backup`` the checkpoint it replaces is kept as ``<stem>.prev<suffix>`` (rotation: the
    newest and one backup), which :func:`load_checkpoint_with_fallback` uses when the newest is
    unusable.

    The file carries an integrity record (see the module docstring): the SHA-256 of everything
    before it and the identity of the run that wrote it, ``recipe`` (e.g. ``"fmirl_ppo"``),
    ``method`` (``cfg.algorithm``: ``"fmirl"``, ``"gail"``, ...) and ``student`` (``"ppo"`` /
    ``"sac"``), which :func:`load_checkpoint` compares with the ones it is given; ``metadata``:
    other strings or numbers to record. A failed write (full disk, read-only folder) is a
    :class:`~torchrl_fmirl.training.atomic_files.CheckpointWriteError` naming the path and the
    cause; ``path`` and its backup are then unchanged."""
    path = Path(path)
    record = _identity(recipe, method, student, metadata)
    buf = io.BytesIO()
    torch.save(state, buf)
    data = _seal(buf.getvalue(), record)
    return write_atomic(path, lambda f: f.write(data), keep_backup=keep_backup, what="the checkpoint",
                         kept=_kept_checkpoint)


# ---------------------------------------------------------------- load
def _read(path: Path) -> bytes:
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {path}.")
    try:
        data = path.read_bytes()
    except OSError as err:
        raise CheckpointLoadError(f"{path}: cannot be read: {describe_os_error(err)}") from None
    if not data:
        raise CheckpointLoadError(f"{path}: empty file (0 bytes), not a checkpoint.")
    return data


REPLAY_BUFFER_KEY = "replay_buffer"  # in a checkpoint: {"frames": F, "id": hex} of its buffer, or None
COUNTERS = ("frames", "iteration", "step", "updates", "epoch")
DURATIONS = ("train_s", "eval_s")


def _is_count(value) -> bool:
    if isinstance(value, torch.Tensor):
        if value.numel() != 1 or value.dim() > 1 or value.dtype == torch.bool or value.is_floating_point() \
                or value.is_complex():
            return False
        value = int(value)
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2 ** 62


def _field_errors(state: dict) -> list[str]:
    """What is wrong with the counters and the well-known top-level fields of a loaded state."""
    bad = []
    for key in COUNTERS:
        if key in state and not _is_count(state[key]):
            bad.append(f"{key!r} = {_short(state[key])} is not a counter (an integer >= 0)")
    for key in DURATIONS:
        v = state.get(key)
        if key in state and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0):
            bad.append(f"{key!r} = {_short(v)} is not a duration (a finite number >= 0)")
    if "history" in state and not isinstance(state["history"], list):
        bad.append(f"'history' = {_short(state['history'])} is not a list (of logged rows)")
    if "rng" in state and not isinstance(state["rng"], dict):
        bad.append(f"'rng' = {_short(state['rng'])} is not a dict (of RNG states)")
    if REPLAY_BUFFER_KEY in state and state[REPLAY_BUFFER_KEY] is not None:
        record = state[REPLAY_BUFFER_KEY]
        if not (isinstance(record, dict) and _is_count(record.get("frames"))
                and isinstance(record.get("id"), str) and re.fullmatch(r"[0-9a-f]{1,64}", record["id"])):
            bad.append(f"{REPLAY_BUFFER_KEY!r} = {_short(record)} is not None or {{'frames': int >= 0, 'id': hex}}")
    return bad


def _short(value) -> str:
    if isinstance(value, torch.Tensor):
        return f"tensor {value.dtype} {list(value.shape)}" if value.numel() != 1 else f"tensor({value.item()!r})"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def nan_entries(state: Any, prefix: str = "") -> list[str]:
    """Names (``policy.0.weight``, ``history[3]``) of the floating-point or complex tensors of a
    nested state that hold NaN. ``+-inf`` is legit (the action bounds of unbounded spaces)."""
    bad: list[str] = []
    if isinstance(state, torch.Tensor):
        if (state.is_floating_point() or state.is_complex()) and torch.isnan(state).any():
            bad.append(prefix or "<tensor>")
    elif isinstance(state, Mapping):
        for k, v in state.items():
            bad += nan_entries(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            bad += nan_entries(v, f"{prefix}[{i}]")
    return bad


def _identity_refusal(path: Path, record: dict, expected: dict) -> str | None:
    wrong = [f"its {k} is {record.get(k)!r} but this run's is {v!r}" if record.get(k) is not None
             else f"it records no {k} (this run's is {v!r})"
             for k, v in expected.items() if v is not None and record.get(k) != v]
    if not wrong:
        return None
    return (f"{path}: a checkpoint of another kind of run: {', '.join(wrong)}; resuming it would silently skip the "
            "state this run does not have (e.g. a SAC student's networks in a PPO run). Resume it with the recipe, "
            "method and student that wrote it, or choose another run directory")


def load_checkpoint(path: str | os.PathLike, *, recipe: str | None = None, method: str | None = None,
                    student: str | None = None, allow_unverified: bool = False, check_finite: bool = True) -> dict:
    """Load and verify a checkpoint written by :func:`save_checkpoint`, without unpickling code.

    A missing file is a ``FileNotFoundError``; otherwise a :class:`CheckpointLoadError` naming the
    file (and the field) when:

    * its SHA-256 record is missing (``allow_unverified=True`` accepts that; the other checks
      still apply), damaged, or disagrees with the file (a bit flip, random bytes: not loaded);
    * ``recipe`` / ``method`` / ``student`` are given and the record holds others (or none):
      :class:`CheckpointMismatchError`, checked before anything is unpickled;
    * ``torch.load(weights_only=True)`` fails: a file holding pickled objects (code such as
      ``os.system``) is refused naming them, whatever torch's wording, and nothing from it runs;
      other failures are "corrupt or not a torch checkpoint";
    * it is not a dict, a tensor holds NaN (``check_finite``; ``+-inf`` is accepted), or a
      counter (``frames``, ``iteration``, ``step``, ``updates``, ``epoch``) is not an integer
      ``>= 0``, a duration (``train_s``, ``eval_s``) not a finite number ``>= 0``, ``history``
      not a list, ``rng`` not a dict, ``replay_buffer`` not its record."""
    path = Path(path)
    data = _read(path)
    status, detail = _inspect(data)
    if status in ("mismatch", "damaged"):
        raise CheckpointLoadError(_integrity_refusal(path, status, detail))
    expected = {"recipe": recipe, "method": method, "student": student}
    if status == "ok":
        refusal = _identity_refusal(path, detail, expected)
        if refusal:
            raise CheckpointMismatchError(refusal)
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - every failure is named by what the file holds
        raise CheckpointLoadError(refusal_of_load_error(path, data, err)) from None
    if status == "none":
        if not allow_unverified:
            raise CheckpointLoadError(_integrity_refusal(path, status, None))
        refusal = _identity_refusal(path, {}, expected)
        if refusal:
            raise CheckpointMismatchError(refusal)
    if not isinstance(state, dict):
        raise CheckpointLoadError(f"{path}: expected a dict of states, got {type(state).__name__}.")
    bad = _field_errors(state)
    if bad:
        raise CheckpointLoadError(f"{path}: field {'; field '.join(bad)}; not loaded")
    if check_finite:
        nan = nan_entries(state)
        if nan:
            raise CheckpointLoadError(f"{path}: tensor {', '.join(nan[:5])}{', ...' if len(nan) > 5 else ''} holds "
                                      "NaN; not a good checkpoint, not loaded")
    return state


def load_checkpoint_with_fallback(path: str | os.PathLike, *, required: tuple[str, ...] = (),
                                  set_aside_unusable: bool = False, recipe: str | None = None,
                                  method: str | None = None, student: str | None = None,
                                  allow_unverified: bool = False) -> tuple[dict, Path]:
    """The newest usable checkpoint of ``path`` and its backup ``<stem>.prev<suffix>``:
    ``(state, file_used)``, each checked by :func:`load_checkpoint` (hash, identity, pickles,
    NaN, counters). If the newest is missing, unusable or lacks a ``required`` key, the backup
    is used with a warning naming both files and the newest one's reason; if neither loads, a
    :class:`CheckpointLoadError` names both files and their reasons.

    A checkpoint of another recipe / method / student (:class:`CheckpointMismatchError`) is not
    a damaged file: it is raised at once, nothing is set aside and the backup is not tried.

    ``set_aside_unusable`` (for a run about to continue from the backup): the unusable newest
    file is renamed ``<stem>.unusable<suffix>``, so that the next :func:`save_checkpoint` does not
    rotate it into the backup's place; the good backup stays the backup until a new checkpoint
    exists."""
    path = Path(path)
    errors = []
    for candidate in (path, backup_path(path)):
        if not candidate.exists():
            errors.append(f"{candidate}: missing")
            continue
        try:
            state = load_checkpoint(candidate, recipe=recipe, method=method, student=student,
                                    allow_unverified=allow_unverified)
            missing = [k for k in required if k not in state]
            if missing:
                raise CheckpointLoadError(f"{candidate}: lacks {missing}")
        except CheckpointMismatchError:
            raise
        except CheckpointLoadError as err:
            errors.append(str(err))
            continue
        if candidate != path:
            msg = (f"checkpoint {path} could not be used ({errors[0]}); falling back to the backup "
                   f"{candidate} (one checkpoint interval older)")
            if set_aside_unusable and path.exists():
                aside = path.with_name(f"{path.stem}.unusable{path.suffix}")
                os.replace(path, aside)
                msg += f"; the unusable file is kept as {aside}"
            warnings.warn(msg, stacklevel=2)
            log.warning(msg)  # also where warnings are filtered: the run log and the console
        return state, candidate
    raise CheckpointLoadError("no usable checkpoint: " + "; ".join(errors))
