"""A demonstration set's ``manifest.json``: the SHA-256 and size of every other file of the set.

:func:`~torchrl_fmirl.data.demonstrations.save_demonstrations` writes it; loading checks every
file against it (a file that differs, is missing or is not listed is refused, naming the file),
and :func:`demonstration_digest` names
a set's exact contents by one hash. A set made or edited by other means gets its manifest from
:func:`~torchrl_fmirl.data.demonstrations.rehash_demonstrations` after the load checks.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from pathlib import Path

from torchrl_fmirl._safe_files import UnsafeFileError, open_no_follow, read_text_no_follow, refuse_links
from torchrl_fmirl.data.store import is_int, resolve_set

MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "torchrl_fmirl.manifest/1"


class ManifestMismatchError(UnsafeFileError):
    """A demonstration set's files differ from its ``manifest.json`` (or it has none); the
    message names the file."""


# ---------------------------------------------------------------- manifest.json
def _rehash_hint(path: Path) -> str:
    return f"fmirl-rehash-demos {path} (python recipes/tools/rehash_demos.py {path})"


def _set_files(path: Path) -> list[str]:
    """Every file of the set at ``path`` but ``manifest.json``, relative, ``/``-separated, sorted;
    a symbolic link or a non-regular file anywhere is an :class:`~torchrl_fmirl._safe_files.UnsafeFileError`."""
    refuse_links(path)
    out = []
    for root, dirs, files in os.walk(path, followlinks=False):
        dirs.sort()
        for name in files:
            file = Path(root) / name
            rel = file.relative_to(path).as_posix()
            if rel == MANIFEST_FILE:
                continue
            if not file.is_file():
                raise UnsafeFileError(f"{file}: refused, not a regular file")
            out.append(rel)
    return sorted(out)


def _digest(file: Path) -> tuple[str, int]:
    h, size = hashlib.sha256(), 0
    with open_no_follow(file) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
            size += len(chunk)
    return h.hexdigest(), size


def _manifest_of(path: Path) -> dict:
    files = {}
    for rel in _set_files(path):
        digest, size = _digest(path / rel)
        files[rel] = {"sha256": digest, "size": size}
    return {"format": MANIFEST_FORMAT, "hash": "sha256", "files": files}


def write_manifest(path) -> Path:
    """Write ``path/manifest.json``: the SHA-256 and size of every other file of the set
    (atomically: a temporary file renamed into place). Returns the manifest's path. It checks
    nothing else: :func:`~torchrl_fmirl.data.demonstrations.rehash_demonstrations` checks the set first."""
    path = Path(path)
    text = json.dumps(_manifest_of(path), indent=1, sort_keys=True) + "\n"
    target = path / MANIFEST_FILE
    fd, tmp = tempfile.mkstemp(dir=path, prefix=f".{MANIFEST_FILE}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target


def read_manifest(path: Path) -> dict[str, dict]:
    """The ``files`` of ``path/manifest.json``, its structure checked; refusals name it."""
    file = path / MANIFEST_FILE
    if not file.exists() and not file.is_symlink():
        raise ManifestMismatchError(
            f"{file}: missing; a demonstration set lists the SHA-256 and size of each of its files there "
            f"(save_demonstrations writes it). For a set made or edited by other means, check it, then write one with "
            f"{_rehash_hint(path)}")
    try:
        manifest = json.loads(read_text_no_follow(file))
    except (ValueError, UnicodeDecodeError) as err:
        raise ManifestMismatchError(f"{file}: not valid JSON ({err})") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT or not isinstance(files, dict):
        raise ManifestMismatchError(f"{file}: not a {MANIFEST_FORMAT} manifest (an object with 'format' and 'files')")
    for rel, entry in files.items():
        parts = rel.split("/") if isinstance(rel, str) else []
        if not parts or any(p in ("", ".", "..") for p in parts) or "\\" in rel or "\0" in rel or rel == MANIFEST_FILE:
            raise ManifestMismatchError(f"{file}: entry {rel!r} refused (not a plain relative path inside the set)")
        if not (isinstance(entry, dict) and isinstance(entry.get("sha256"), str)
                and re.fullmatch(r"[0-9a-f]{64}", entry["sha256"]) and is_int(entry.get("size"))
                and entry["size"] >= 0):
            raise ManifestMismatchError(f"{file}: entry {rel!r} is not {{'sha256': <64 hex>, 'size': <bytes>}}")
    return files


def demonstration_digest(name_or_path) -> str | None:
    """The SHA-256 of a set's ``manifest.json`` (which holds the SHA-256 of each of its files):
    one hex string that names exactly these demonstrations, recorded in run summaries so that two
    runs can be told to have trained on the same data. ``None`` for a set without a manifest.
    A manifest that is a symbolic link is refused (:class:`~torchrl_fmirl._safe_files.UnsafeFileError`).

    Examples:
        >>> from torchrl_fmirl.data import demonstration_digest
        >>> digest = demonstration_digest("hopper")
        >>> len(digest), digest == demonstration_digest("hopper")
        (64, True)
    """
    path = resolve_set(name_or_path)
    file = path / MANIFEST_FILE
    if not os.path.lexists(file):
        return None
    return hashlib.sha256(read_text_no_follow(file).encode()).hexdigest()


def verify_manifest(name_or_path) -> Path:
    """Check every file of a demonstration set against its ``manifest.json``: each listed file
    present with its size and SHA-256, no file unlisted. A :class:`ManifestMismatchError` names
    the first file that differs (and the manifest); returns the set's path."""
    path = resolve_set(name_or_path)
    files = read_manifest(path)
    manifest = path / MANIFEST_FILE
    present = _set_files(path)
    hint = (f"refusing to load the set. If the change is yours (a set edited on purpose), check it, then re-hash it: "
            f"{_rehash_hint(path)}")
    for rel in present:
        if rel not in files:
            raise ManifestMismatchError(f"{path / rel}: not listed in {manifest} (added after the set was written); "
                                        + hint)
    for rel, entry in sorted(files.items()):
        file = path / rel
        if rel not in present:
            raise ManifestMismatchError(f"{file}: listed in {manifest} but missing; " + hint)
        size = os.lstat(file).st_size
        if size != entry["size"]:
            raise ManifestMismatchError(f"{file}: {size} bytes but {manifest} records {entry['size']}: the file "
                                        "changed after the set was written; " + hint)
        digest, _ = _digest(file)
        if digest != entry["sha256"]:
            raise ManifestMismatchError(
                f"{file}: SHA-256 differs from the one recorded in {manifest}: the file changed after the set was "
                "written (corrupted or edited); " + hint)
    return path

