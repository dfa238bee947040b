"""Pickle-free, read-only access to tensordict memmap folders written by others.

``TensorDict.load_memmap`` unpickles non-tensor leaves (``allow_pickle`` defaults to allowing
them in tensordict 0.15), imports the classes named in ``meta.json`` and, for a ``.memmap``
file shorter than its ``meta.json`` says, maps it anyway (zeros) and grows it on disk. The
helpers here read such a folder without any of that:

* :func:`check_tensordict_dir` walks the folder: every file must be a ``meta.json`` or a
  ``.memmap`` named by one, every entry of a ``meta.json`` a plain tensor (``dtype`` + ``shape``)
  or a nested ``TensorDict``, and every ``.memmap`` exactly as long as its shape and dtype say.
  Anything else (a pickle, a non-tensor leaf, a tensorclass, a truncated file) is a
  :class:`UnsafeFileError` naming the file.
* :func:`read_tensordict` checks, then reads the bytes (files opened ``"rb"``, never mapped
  writable) into an in-memory ``TensorDict``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

_DTYPES = {
    f"torch.{name}": getattr(torch, name)
    for name in ("float16", "bfloat16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool")
}
_TD_CLASSES = {"tensordict:TensorDict", None}
_TD_TYPES = {"<class 'tensordict._td.TensorDict'>", None}
_META_KEYS = {"shape", "device", "_type", "_format_version", "_class", "_names", "_is_batched"}


class UnsafeFileError(ValueError):
    """A file that would run code, or that disagrees with its own metadata, was refused."""


def _leaves(path: Path) -> dict[str, tuple]:
    """``{key: (dtype, shape)}`` of one ``meta.json`` level, or raises :class:`UnsafeFileError`."""
    meta_file = path / "meta.json"
    if not meta_file.is_file():
        raise UnsafeFileError(f"{meta_file}: missing (not a tensordict memmap folder)")
    try:
        meta = json.loads(meta_file.read_text())
    except (ValueError, UnicodeDecodeError) as err:
        raise UnsafeFileError(f"{meta_file}: not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise UnsafeFileError(f"{meta_file}: expected a JSON object")
    if meta.get("_class") not in _TD_CLASSES or meta.get("_type") not in _TD_TYPES:
        raise UnsafeFileError(
            f"{meta_file}: class {meta.get('_class') or meta.get('_type')!r} refused; only plain TensorDicts "
            "are read (tensorclasses and non-tensor data would import or unpickle code)")
    out: dict[str, tuple[Any, tuple[int, ...] | None]] = {}
    for key, entry in meta.items():
        if key in _META_KEYS:
            continue
        if not isinstance(entry, dict):
            raise UnsafeFileError(f"{meta_file}: entry {key!r} is not a tensor description")
        if entry.get("type") == "TensorDict" and set(entry) == {"type"}:
            out[key] = ("td", None)
            continue
        dtype = _DTYPES.get(str(entry.get("dtype")))
        shape = entry.get("shape")
        if dtype is None or not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape) \
                or entry.get("is_nested", False):
            raise UnsafeFileError(
                f"{meta_file}: entry {key!r} ({entry.get('type') or entry.get('dtype')!r}) refused: only dense "
                "tensors of a plain dtype are read (non-tensor leaves are pickles)")
        out[key] = (dtype, tuple(shape))
    return out


def check_tensordict_dir(path, *, extra_files: tuple[str, ...] = ()) -> dict:
    """Validate a tensordict memmap folder (see the module docstring); returns the nested
    ``{key: (dtype, shape) | {...}}`` layout. ``extra_files``: other file names allowed at the
    top level (e.g. ``storage_metadata.json``)."""
    path = Path(path)
    if not path.is_dir():
        raise UnsafeFileError(f"{path}: not a directory")
    leaves = _leaves(path)
    allowed = {"meta.json", *extra_files}
    layout: dict[str, Any] = {}
    for key, (dtype, shape) in leaves.items():
        if dtype == "td":
            layout[key] = check_tensordict_dir(path / key)
            allowed.add(key)
            continue
        file = path / f"{key}.memmap"
        allowed.add(file.name)
        if not file.is_file():
            raise UnsafeFileError(f"{file}: missing (listed in {path / 'meta.json'})")
        want = math.prod(shape) * torch.empty((), dtype=dtype).element_size()
        got = file.stat().st_size
        if got != want:
            raise UnsafeFileError(
                f"{file}: {got} bytes but {path / 'meta.json'} describes {dtype} {list(shape)} = {want} bytes "
                "(truncated or altered file; nothing was read or written)")
        layout[key] = (dtype, shape)
    for child in path.iterdir():
        if child.name not in allowed:
            raise UnsafeFileError(
                f"{child}: unexpected {'folder' if child.is_dir() else 'file'} in a tensordict memmap folder; refused "
                "(only meta.json and the .memmap files it lists are read; pickles are never loaded)")
    return layout


def _read(path: Path, layout: dict, batch_size) -> TensorDict:
    data: dict[str, torch.Tensor | TensorDict] = {}
    for key, spec in layout.items():
        if isinstance(spec, dict):
            data[key] = _read(path / key, spec, None)
        else:
            dtype, shape = spec
            with open(path / f"{key}.memmap", "rb") as f:
                raw = bytearray(f.read())
            data[key] = (torch.frombuffer(raw, dtype=dtype) if raw else torch.empty(0, dtype=dtype)).reshape(shape)
    meta = json.loads((path / "meta.json").read_text())
    shape = meta.get("shape", [])
    return TensorDict(data, batch_size=shape if batch_size is None else batch_size)


def read_tensordict(path) -> TensorDict:
    """The tensordict memmap folder ``path`` as an in-memory ``TensorDict``: checked with
    :func:`check_tensordict_dir`, read without pickle, the files opened read-only."""
    path = Path(path)
    layout = check_tensordict_dir(path)
    try:
        return _read(path, layout, None)
    except RuntimeError as err:  # batch size disagreeing with a leaf's shape
        raise UnsafeFileError(f"{path}: inconsistent meta.json ({err})") from None
