"""torchrl loggers for the recipes, and the learning-curve plot."""
from __future__ import annotations

import os
from pathlib import Path

from torchrl.record.loggers import Logger
from torchrl.record.loggers.csv import CSVLogger


def make_logger(backend: str | None, run_dir: str | os.PathLike, exp_name: str, project: str = "torchrl_fmirl",
                config: dict | None = None) -> Logger | None:
    """``"csv"`` → torchrl ``CSVLogger`` under ``run_dir/logs``; ``"wandb"`` → ``WandbLogger``
    in offline mode unless ``WANDB_MODE=online`` or ``WANDB_API_KEY`` is set (no network is
    needed); ``""``/``None`` → no logger."""
    if not backend:
        return None
    run_dir = Path(run_dir)
    if backend == "csv":
        logger = CSVLogger(exp_name=exp_name, log_dir=str(run_dir / "logs"))
    elif backend == "wandb":
        from torchrl.record.loggers.wandb import WandbLogger

        online = os.environ.get("WANDB_MODE") == "online" or bool(os.environ.get("WANDB_API_KEY"))
        logger = WandbLogger(exp_name=exp_name, save_dir=str(run_dir), project=project, offline=not online)
    else:
        raise ValueError(f"Unknown logger backend {backend!r}; expected 'csv', 'wandb' or ''.")
    if config is not None:
        logger.log_hparams(config)
    return logger


def plot_learning_curve(history: list[dict], path: str | os.PathLike, metric: str, title: str = "") -> Path | None:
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
    ax.plot(frames, mean, marker="o", label="student (deterministic)")
    lo, hi = [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)]
    if metric == "success":  # a rate: keep the ± std band inside [0, 1]
        lo, hi = [max(0.0, v) for v in lo], [min(1.0, v) for v in hi]
    ax.fill_between(frames, lo, hi, alpha=0.2, label="± std over eval episodes")
    demo = rows[-1].get(f"eval/demo_{metric}")
    if demo is not None:
        ax.axhline(demo, color="k", linestyle="--", label="demonstrations")
    ax.set_xlabel("env frames")
    ax.set_ylabel(metric)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
