"""Writes that never leave a partial file and never destroy the last good one.

A file is written into a temporary file beside it, fsync'd, then renamed over it (the replaced
file optionally kept as its backup, ``<stem>.prev<suffix>``), so a reader sees the old file or the
new one. A write that fails (full disk, read-only or foreign-owned folder) is one
:class:`CheckpointWriteError` line naming the path, the cause (``ENOSPC``, ``EROFS``, ``EACCES``,
...) and what was kept.
"""
from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

__all__ = ["CheckpointWriteError", "backup_path", "describe_os_error", "fsync_dir", "write_atomic",
           "write_bytes_atomic", "write_error"]


class CheckpointWriteError(OSError):
    """A checkpoint or replay buffer could not be written (``errno``: the cause, e.g.
    ``ENOSPC``); the message (one line) names the path, the cause, and what was kept."""

    def __init__(self, code: int | None, message: str):
        super().__init__(code, message)
        self.message = message

    def __str__(self) -> str:
        return self.message



def backup_path(path: str | os.PathLike) -> Path:
    """Where :func:`save_checkpoint` keeps the previous checkpoint: ``checkpoint.prev.pt``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def fsync_dir(path: Path) -> None:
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


# ---------------------------------------------------------------- write errors
_CAUSES = {errno.ENOSPC: "no space left on device", errno.EROFS: "read-only file system",
           errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
           errno.EDQUOT: "disk quota exceeded", errno.EIO: "input/output error",
           errno.EFBIG: "file too large", errno.ENAMETOOLONG: "file name too long"}


def describe_os_error(err: OSError) -> str:
    """``no space left on device (ENOSPC)``: the errno's meaning and name."""
    code = err.errno
    if code is None:
        return " ".join(str(err).split()) or type(err).__name__
    return f"{_CAUSES.get(code) or os.strerror(code).lower()} ({errno.errorcode.get(code, code)})"


def write_error(err: OSError, target: Path, what: str, kept: str) -> CheckpointWriteError:
    if isinstance(err, CheckpointWriteError):
        return err
    return CheckpointWriteError(err.errno, f"{target}: cannot write {what}: {describe_os_error(err)}; {kept}")


def write_atomic(path: Path, write, *, keep_backup: bool, mode: int | None = None,
                  what: str = "the file", kept=None) -> Path:
    """``write(file)`` into a temporary file beside ``path``, fsync'd, then renamed over
    ``path`` (the replaced file kept as :func:`backup_path` with ``keep_backup``); ``mode``: the
    new file's permissions (default: ``mkstemp``'s owner-only 0600). An ``OSError`` (full disk,
    read-only folder, ...) is a :class:`CheckpointWriteError`; ``path`` stays as it was."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        for stale in path.parent.glob(path.name + ".*.tmp"):  # left by a writer killed mid-write
            stale.unlink(missing_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
        if mode is not None:
            os.chmod(tmp, mode)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if keep_backup and path.exists():
            os.replace(path, backup_path(path))  # killed here: the backup is found by the loader
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except BaseException as err:
        if tmp is not None and os.path.exists(tmp):
            try:
                os.unlink(tmp)
            except OSError:
                pass
        if isinstance(err, OSError):
            raise write_error(err, path, what, kept(path) if kept is not None else
                               f"{path} is unchanged" if path.exists() else "nothing was written over") from None
        raise
    return path


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (a temporary file in the same folder, fsync'd,
    renamed over ``path``): a reader sees the old file or the new one, never a partial one."""
    path = Path(path)
    mode = path.stat().st_mode & 0o777 if path.is_file() else 0o644  # an exported file, like write_bytes'
    return write_atomic(path, lambda f: f.write(data), keep_backup=False, mode=mode)
