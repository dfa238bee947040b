"""Pickle-free, read-only access to tensordict memmap folders written by others.

``TensorDict.load_memmap`` unpickles non-tensor leaves (``allow_pickle`` defaults to allowing
them in tensordict 0.15), imports the classes named in ``meta.json`` and, for a ``.memmap``
file shorter than its ``meta.json`` says, maps it anyway (zeros) and grows it on disk. The
helpers here read such a folder without any of that:

* :func:`check_tensordict_dir` walks the folder: every file must be a ``meta.json`` or a
  ``.memmap`` named by one, every entry of a ``meta.json`` a plain tensor (``dtype`` + ``shape``)
  or a nested ``TensorDict``, and every ``.memmap`` exactly as long as its shape and dtype say.
  No entry may be a symbolic link, and no ``meta.json`` key may contain ``..``, a path
  separator or an absolute path (either would read a file outside the folder). Anything else
  (a pickle, a non-tensor leaf, a tensorclass, a truncated file) is a :class:`UnsafeFileError`
  naming the file.
* :func:`read_tensordict` checks, then reads the bytes (files opened ``"rb"`` with
  ``O_NOFOLLOW``, never mapped writable) into an in-memory ``TensorDict``.
* :func:`refuse_links` and :func:`open_no_follow` do the same for the other files of a folder
  (a demonstration set's ``metadata.json``, ``manifest.json``).
"""
from __future__ import annotations

import json
import math
import os
import stat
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
    """A file that would run code, that disagrees with its own metadata, or that lies (or
    points) outside its folder, was refused."""


def _link_refusal(path: Path) -> UnsafeFileError:
    try:
        target = f" (to {os.readlink(path)})"
    except OSError:
        target = ""
    return UnsafeFileError(f"{path}: refused, a symbolic link{target}; the files of a data folder are read only "
                           "where they are (a link could make it read a file outside the folder)")


def refuse_links(path, *, include_root: bool = False) -> None:
    """Raise :class:`UnsafeFileError` naming the first symbolic link inside the folder ``path``
    (any depth; the links are not followed), or ``path`` itself with ``include_root``."""
    path = Path(path)
    if include_root and path.is_symlink():
        raise _link_refusal(path)
    for root, dirs, files in os.walk(path, followlinks=False):
        for name in sorted(dirs + files):
            if os.path.islink(os.path.join(root, name)):
                raise _link_refusal(Path(root) / name)


def open_no_follow(path):
    """``open(path, "rb")`` that refuses a symbolic link (``O_NOFOLLOW``) and anything but a
    regular file, as an :class:`UnsafeFileError` naming ``path``."""
    path = Path(path)
    if path.is_symlink():
        raise _link_refusal(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        if path.is_symlink():  # swapped for a link after the check
            raise _link_refusal(path) from None
        raise
    f = os.fdopen(fd, "rb")
    if not stat.S_ISREG(os.fstat(fd).st_mode):  # a FIFO or device would block or never end
        f.close()
        raise UnsafeFileError(f"{path}: refused, not a regular file")
    return f


def read_text_no_follow(path) -> str:
    with open_no_follow(path) as f:
        return f.read().decode()


def check_key(meta_file: Path, key) -> None:
    """A ``meta.json`` key names a file or folder beside it: one plain name, nothing that
    leaves the folder (``..``, separators, absolute paths, NUL)."""
    if not isinstance(key, str) or not key or ".." in key or "/" in key or "\\" in key or "\0" in key \
            or os.path.isabs(key) or (os.altsep and os.altsep in key) or os.sep in key:
        raise UnsafeFileError(
            f"{meta_file}: entry {key!r} refused: a key names a file inside the folder, and this one contains '..', "
            "a path separator or an absolute path (it would read outside the folder)")


def _leaves(path: Path) -> dict[str, tuple]:
    """``{key: (dtype, shape)}`` of one ``meta.json`` level, or raises :class:`UnsafeFileError`."""
    meta_file = path / "meta.json"
    if meta_file.is_symlink():
        raise _link_refusal(meta_file)
    if not meta_file.is_file():
        raise UnsafeFileError(f"{meta_file}: missing (not a tensordict memmap folder)")
    try:
        meta = json.loads(read_text_no_follow(meta_file))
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
        check_key(meta_file, key)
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
    if path.is_symlink():
        raise _link_refusal(path)
    if not path.is_dir():
        raise UnsafeFileError(f"{path}: not a directory")
    for child in path.iterdir():  # before anything is read: no link inside, whatever it is named
        if child.is_symlink():
            raise _link_refusal(child)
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
        got = os.lstat(file).st_size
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
            with open_no_follow(path / f"{key}.memmap") as f:
                raw = bytearray(f.read())
            data[key] = (torch.frombuffer(raw, dtype=dtype) if raw else torch.empty(0, dtype=dtype)).reshape(shape)
    meta = json.loads(read_text_no_follow(path / "meta.json"))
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
