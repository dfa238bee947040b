"""Who owns a run directory: its lock (one process per run), the refusal of links that lead out
of it, the files that show it holds a run, and whether this process was asked to resume it
(``--resume``, and ``--allow-empty-buffer``)."""
from __future__ import annotations

import os
from pathlib import Path

_RESUME_REQUESTED: set[str] = set()  # run directories named by --resume in this process
_EMPTY_BUFFER_ALLOWED: set[str] = set()  # ... and by --allow-empty-buffer
_LOCKS: dict[str, int] = {}  # run directory -> fd holding its lock (kept for the process' life)
CHECKPOINT_MARKERS = ("checkpoint.pt", "checkpoint.prev.pt")  # the newest checkpoint and its backup
RUN_MARKERS = (*CHECKPOINT_MARKERS, "metrics.json")


def _key(run_dir) -> str:
    return str(Path(run_dir).resolve())


def acquire_run_lock(run_dir) -> Path:
    """Hold ``run_dir/.lock`` (``fcntl.flock``, released when the process exits, even by
    ``kill -9``) for this process; a second process on the same run directory fails naming it
    and the holder's pid."""
    import fcntl

    run_dir = Path(run_dir)
    key = _key(run_dir)
    lock = run_dir / ".lock"
    if key in _LOCKS:
        return lock
    run_dir.mkdir(parents=True, exist_ok=True)
    check_no_links(run_dir)
    try:  # O_NOFOLLOW: a .lock that is a link is refused, never truncated through
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as err:
        raise RuntimeError(f"run directory {run_dir}: cannot open its lock file {lock} ({err.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        try:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
        finally:
            os.close(fd)
        raise RuntimeError(
            f"run directory {run_dir} is in use by another process (pid {holder} holds {lock}); "
            "two processes on one run directory would interleave its checkpoints and logs") from None
    os.ftruncate(fd, 0)
    os.write(fd, str(os.getpid()).encode())
    _LOCKS[key] = fd
    return lock


def check_no_links(run_dir) -> None:
    """Refuse a run directory holding a symbolic link whose target lies outside it.

    A run writes, appends to and replaces files in its directory (the lock, logs, CSVs, metrics,
    plots, checkpoints); a link placed there by whoever made the directory would carry those
    writes to its target. Links that stay inside (wandb's ``latest-run`` and log links) are
    harmless; the directory itself may be a link the user made."""
    root = Path(run_dir)
    inside = Path(os.path.realpath(root))
    for folder, dirs, files in os.walk(root, followlinks=False):
        for name in (*dirs, *files):
            path = Path(folder) / name
            if path.is_symlink() and not Path(os.path.realpath(path)).is_relative_to(inside):
                raise RuntimeError(
                    f"run directory {root}: {path} is a symbolic link to {os.readlink(path)}, outside the run "
                    "directory; a run writes only inside its directory, and a write through the link would land "
                    "there: remove the link or use another run directory")


def holds_a_run(run_dir) -> str | None:
    """The file showing ``run_dir`` already holds a run (a checkpoint or final metrics), if any."""
    return next((m for m in RUN_MARKERS if (Path(run_dir) / m).exists()), None)


def holds_a_checkpoint(run_dir) -> str | None:
    """The checkpoint ``--resume`` would continue ``run_dir`` from (``checkpoint.pt``, or only its
    backup ``checkpoint.prev.pt``), if it holds one."""
    return next((m for m in CHECKPOINT_MARKERS if (Path(run_dir) / m).exists()), None)


def claim_run_dir(run_dir, *, resuming: bool, resume_with: str, elsewhere: str) -> Path:
    """Take ``run_dir`` for this process: its lock (:func:`acquire_run_lock`: a second process is
    refused), and, unless the run is continued (``resuming``), the refusal of a directory that
    already holds a run (:func:`holds_a_run`), whose history a fresh run would take over. The
    refusal names how to continue it (``resume_with``, e.g. ``--resume``) and where else to go
    (``elsewhere``, e.g. ``another --output``). A ``RuntimeError`` either way."""
    lock = acquire_run_lock(run_dir)
    marker = holds_a_run(run_dir)
    if marker and not resuming:
        raise RuntimeError(
            f"run directory {run_dir} already holds a run ({marker}); a fresh run would take over its "
            f"history under a new config. Continue it with {resume_with}, or choose {elsewhere}")
    return lock


def release_run_lock(run_dir) -> None:
    """Give up this process' hold on ``run_dir`` (its lock, and any :func:`request_resume` of it),
    as the end of the process would: another process, or a later :class:`TrainingRun` of this one,
    may then take the directory."""
    key = _key(run_dir)
    fd = _LOCKS.pop(key, None)
    if fd is not None:
        os.close(fd)
    _RESUME_REQUESTED.discard(key)
    _EMPTY_BUFFER_ALLOWED.discard(key)


def request_resume(run_dir, *, allow_empty_buffer: bool = False) -> None:
    """Record that this process continues ``run_dir`` (``--resume``, rewritten by
    :func:`~torchrl_fmirl.training.cli.rewrite_resume_flag`), and whether a missing replay buffer
    may be replaced by an empty one; read by :class:`~torchrl_fmirl.training.run.TrainingRun`."""
    _RESUME_REQUESTED.add(_key(run_dir))
    if allow_empty_buffer:
        _EMPTY_BUFFER_ALLOWED.add(_key(run_dir))


def resume_requested(run_dir) -> bool:
    """Whether ``--resume`` named ``run_dir`` in this process (:func:`request_resume`)."""
    return _key(run_dir) in _RESUME_REQUESTED


def empty_buffer_allowed(run_dir) -> bool:
    """Whether ``--allow-empty-buffer`` came with that ``--resume``."""
    return _key(run_dir) in _EMPTY_BUFFER_ALLOWED
