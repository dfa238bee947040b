"""torchrl loggers for the recipes, and the learning-curve plot."""
from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TextIO

from torchrl.record.loggers import Logger, get_logger

from torchrl_fmirl._validation import require_optional
from torchrl_fmirl.training.config_sections import LOGGER_BACKENDS

# logger.backend: torchrl's loggers of that name ("" or null: none)


def make_logger(backend: str | None, run_dir: str | os.PathLike, exp_name: str, project: str = "torchrl_fmirl",
                config: dict | None = None, *, mode: str = "auto", group: str | None = None,
                tags: list[str] | tuple[str, ...] = ()) -> Logger | None:
    """torchrl's logger of ``backend`` (``torchrl.record.loggers.get_logger``): ``"csv"`` →
    ``CSVLogger`` under ``run_dir/logs``; ``"wandb"`` → ``WandbLogger`` (:func:`wandb_mode`
    picks online, offline or disabled from ``mode``), in ``group`` with ``tags``, its files
    under ``run_dir`` and its run id kept in ``run_dir/wandb_run_id`` so that every process
    of a resumed run logs to the same wandb run; ``"tensorboard"`` → ``TensorboardLogger``
    (event files under ``run_dir/logs``: ``tensorboard --logdir run_dir/logs``); ``""``/``None``
    → no logger."""
    if not backend:
        return None
    run_dir = Path(run_dir)
    if backend == "csv":
        logger = get_logger("csv", str(run_dir / "logs"), exp_name)
    elif backend == "wandb":
        require_optional("wandb", "wandb", "logger.backend=wandb")
        resolved = wandb_mode(mode)
        wandb_kwargs = dict(project=project, offline=resolved == "offline", id=wandb_run_id(run_dir),
                            group=group or None, tags=list(tags) or None)
        if resolved == "disabled":
            wandb_kwargs["mode"] = "disabled"
        logger = get_logger("wandb", str(run_dir), exp_name, wandb_kwargs=wandb_kwargs)
    elif backend == "tensorboard":
        require_optional("tensorboard", "tensorboard", "logger.backend=tensorboard")
        logger = get_logger("tensorboard", str(run_dir / "logs"), exp_name)
    else:
        known = ", ".join(map(repr, LOGGER_BACKENDS))
        raise ValueError(f"Unknown logger backend {backend!r}; expected one of {known}.")
    if config is not None:  # tensorboard takes flat scalars; the others keep the nesting
        logger.log_hparams(flat_hparams(config) if backend == "tensorboard" else config)
    return logger


def flat_hparams(config: dict, prefix: str = "") -> dict[str, int | float | str | bool]:
    """``config`` as one level of dotted keys (``ppo.lr``) with scalar values: what
    tensorboard's ``add_hparams`` accepts; lists and
    ``None`` become their text."""
    out: dict[str, int | float | str | bool] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flat_hparams(value, f"{name}."))
        else:
            out[name] = value if isinstance(value, (int, float, str, bool)) else str(value)
    return out


def logger_options(cfg) -> dict:
    """``mode``, ``group`` and ``tags`` of :func:`make_logger` from a recipe's ``logger`` section."""
    section = cfg.logger
    return {"mode": section.get("mode", "auto"), "group": section.get("group"), "tags": list(section.get("tags") or [])}


WANDB_MODES = ("auto", "online", "offline", "disabled")


def wandb_mode(mode: str = "auto") -> str:
    """``online``, ``offline`` or ``disabled``. ``auto`` honours the user's setup: ``WANDB_MODE``
    if set, else online when the user is logged in (``WANDB_API_KEY`` or a wandb entry in
    ``~/.netrc``, where ``wandb login`` puts the key), else offline (no network needed; sync
    later with ``wandb sync <run_dir>/wandb``)."""
    if mode not in WANDB_MODES:
        raise ValueError(f"logger.mode must be one of {', '.join(WANDB_MODES)}, got {mode!r}")
    if mode != "auto":
        return mode
    env = os.environ.get("WANDB_MODE", "").strip().lower()
    if env in ("online", "run"):
        return "online"
    if env in ("offline", "dryrun"):
        return "offline"
    if env == "disabled":
        return "disabled"
    if os.environ.get("WANDB_API_KEY"):
        return "online"
    import netrc

    try:
        logged_in = any(netrc.netrc().authenticators(host)
                        for host in ("api.wandb.ai", os.environ.get("WANDB_BASE_URL", "api.wandb.ai")))
    except (OSError, netrc.NetrcParseError):
        logged_in = False
    return "online" if logged_in else "offline"


def log_run_artifacts(logger: Logger | None, name: str, files: list[Path]) -> None:
    """Upload ``files`` (the exported student, metrics.json) as one wandb artifact of type
    ``model`` named ``name``; nothing for other loggers or a disabled run."""
    from torchrl.record.loggers.wandb import WandbLogger

    if not isinstance(logger, WandbLogger):
        return
    import wandb

    run = logger.experiment
    if run is None or getattr(run, "disabled", False) or os.environ.get("WANDB_MODE") == "disabled":
        return
    artifact = wandb.Artifact(name, type="model")
    for f in files:
        if Path(f).is_file():
            artifact.add_file(str(f))
    run.log_artifact(artifact)


def close_logger(logger: Logger | None) -> None:
    """End the logger's run: for wandb, ``finish()`` the run, so that the next job of a sweep in the
    same process (``-m seed=0,1``) starts a run of its own instead of logging into this one and the
    offline run folder is complete (its ``.wandb`` file written); for tensorboard, close the event file."""
    from torchrl.record.loggers.wandb import WandbLogger

    if isinstance(logger, WandbLogger) and logger.experiment is not None:
        logger.experiment.finish()
        return
    from torchrl.record.loggers.tensorboard import TensorboardLogger

    if isinstance(logger, TensorboardLogger) and logger.experiment is not None:
        logger.experiment.close()  # the event file flushed and closed


def wandb_run_id(run_dir: str | os.PathLike) -> str:
    """The wandb run id of ``run_dir`` (``run_dir/wandb_run_id``), created on first use
    (atomically: a kill leaves either no file or a complete one)."""
    import uuid

    path = Path(run_dir) / "wandb_run_id"
    if path.is_file():
        text = path.read_text().strip()
        if text.isalnum():
            return text
    run_id = uuid.uuid4().hex[:16]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(run_id + "\n")
    os.replace(tmp, path)
    return run_id


class SentLedger:
    """The ``(step, key)`` scalars already sent to a logger that cannot take rows back (wandb),
    kept in an append-only file (one ``step<TAB>key`` line per scalar, flushed before the scalar
    is sent). A resumed run redoes the iterations after its checkpoint with identical values
    and skips the scalars its killed predecessor sent: each is sent at most once (a kill
    between the ledger line and the send loses that one scalar instead of duplicating it)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._sent: set[tuple[int, str]] = set()
        if self.path.is_file():
            for line in self.path.read_text().splitlines(keepends=True):
                step, sep, key = line.rstrip("\n").partition("\t")
                if sep and line.endswith("\n"):  # a torn last line was never sent
                    try:
                        self._sent.add((int(step), key))
                    except ValueError:
                        continue
        self._file: TextIO | None = None

    def __contains__(self, item) -> bool:
        step, key = item
        return (int(step), str(key)) in self._sent

    def add(self, step: int, key: str) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a")  # noqa: SIM115 - kept open for the run
        self._file.write(f"{int(step)}\t{key}\n")
        self._file.flush()
        self._sent.add((int(step), str(key)))


# backends whose rows cannot be taken back: a resumed run must not send again what an earlier process sent
LEDGER_BACKENDS = ("wandb", "tensorboard")


class RowLogger:
    """Sends one row of scalars per call to a torchrl logger (one wandb history step, not one per
    key). CSV rows after a checkpoint are dropped on resume (:func:`truncate_csv_logs`) and logged
    again; wandb and tensorboard cannot drop rows, so a ``(step, key)`` an earlier process of this
    run sent (the iterations a resumed run redoes, with identical values) is skipped, through a
    :class:`SentLedger` at ``run_dir/logs/<backend>_sent.tsv``. ``logger=None`` logs nothing."""

    def __init__(self, logger, backend: str, run_dir: str | os.PathLike):
        self.logger = logger
        self._sent = (SentLedger(Path(run_dir) / "logs" / f"{backend}_sent.tsv")
                      if logger is not None and backend in LEDGER_BACKENDS else None)

    def log(self, values: Mapping[str, float], step: int) -> None:
        if self.logger is None:
            return
        fresh = {}
        for k, v in values.items():
            if self._sent is not None:
                if (step, k) in self._sent:
                    continue
                self._sent.add(step, k)  # before sending: a kill in between loses it, never duplicates it
            fresh[k] = float(v)
        if fresh:
            self.logger.log_metrics(fresh, step=step)


def truncate_csv_logs(run_dir: str | os.PathLike, max_step: int) -> int:
    """Drop the rows of the run's CSV scalars (``run_dir/logs/*/scalars/**.csv``, ``step,value``
    lines) logged after ``max_step``: a run resumed from the checkpoint of frame ``max_step``
    logs those iterations again, and each must appear once. Files are rewritten atomically;
    returns the number of rows dropped."""
    dropped = 0
    for csv in Path(run_dir, "logs").glob("*/scalars/**/*.csv"):
        lines = csv.read_text().splitlines(keepends=True)
        keep = []
        for line in lines:
            head = line.split(",", 1)[0]
            try:
                step = float(head)
            except ValueError:
                keep.append(line)
                continue
            if step <= max_step and line.endswith("\n"):  # a torn last line is dropped too
                keep.append(line)
        if len(keep) != len(lines):
            dropped += len(lines) - len(keep)
            tmp = csv.with_name(csv.name + ".tmp")
            tmp.write_text("".join(keep))
            os.replace(tmp, csv)
    return dropped


def plot_learning_curve(history: list[dict], path: str | os.PathLike, metric: str, title: str = "",
                        label: str = "student (deterministic)") -> Path | None:
    """PNG of ``eval/<metric>_mean`` (± std band) against frames from the run's eval history."""
    rows = [h for h in history if f"eval/{metric}_mean" in h]
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = [r["frames"] for r in rows]
    mean = [r[f"eval/{metric}_mean"] for r in rows]
    std = [r.get(f"eval/{metric}_std", 0.0) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(frames, mean, marker="o", label=label)
    lo, hi = [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)]
    if metric == "success":  # a rate: keep the ± std band inside [0, 1]
        lo, hi = [max(0.0, v) for v in lo], [min(1.0, v) for v in hi]
    ax.fill_between(frames, lo, hi, alpha=0.2, label="± std over eval episodes")
    demo = rows[-1].get(f"eval/demo_{metric}")
    if demo is not None:
        # the demonstrations' metadata counts success at an episode's last step, the curve at any step
        label = "demonstrations (success at their last step)" if metric == "success" else "demonstrations"
        ax.axhline(demo, color="k", linestyle="--", label=label)
    ax.set_xlabel("env frames")
    ax.set_ylabel(metric)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:  # a finished file or none, and never a write through a link at `path`: os.replace swaps the name
        fig.savefig(tmp, dpi=100, format="png")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
        plt.close(fig)
    return path
