"""What resuming a run decides, and the sweep job that relies on it: which recorded settings
a resumed run may change (:func:`settings_changes`), whether a finished run covers the budget a
config asks for (:func:`reached_budget`), and :func:`recipe_job`, the recipes' Hydra entry that
skips the finished jobs of a rerun sweep under ``resume=auto``. :class:`~torchrl_fmirl.training.run.TrainingRun`
refuses a checkpoint whose settings changed, for the RL recipes and recipes/bc.py alike.
"""
from __future__ import annotations

import functools
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, cast

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from torchrl_fmirl.training.console import console_logging, log
from torchrl_fmirl.training.recipe_configs import resume_mutable_keys


def completed_run(run_dir: str | os.PathLike) -> dict | None:
    """The summary of the finished run in ``run_dir`` (its ``metrics.json``, written last by
    :meth:`TrainingRun.finish`), or ``None`` when it has not finished."""
    path = Path(run_dir) / "metrics.json"
    if not path.is_file():
        return None
    try:
        summary = json.loads(path.read_text()).get("summary")
    except (ValueError, AttributeError):
        return None
    return summary if isinstance(summary, dict) else None


# config paths a resumed run may change without changing what it learns from here on (where and how it
# runs, logs and checkpoints; the keys --resume accepts, resume_mutable_keys)
_RESUME_FREE = ("hydra", "logger", "checkpoint", "resume", "threads", "device", "compile", "speed", "export",
                "collector.backend", "collector.num_workers")


def run_settings_record(cfg: DictConfig) -> dict:
    """The resolved config as plain data (what a checkpoint records of its run's settings)."""
    return cast(dict, OmegaConf.to_container(cfg, resolve=True))


def settings_changes(before: Mapping, after: Mapping, prefix: str = "") -> list[str]:
    """``key: old -> new`` for every leaf that differs between two settings records, leaving out
    :data:`_RESUME_FREE` and the ``--resume``-mutable keys
    (:func:`~torchrl_fmirl.training.recipe_configs.resume_mutable_keys`)."""
    return _changes(before, after, prefix, frozenset(resume_mutable_keys()))


def _changes(before: Mapping, after: Mapping, prefix: str, mutable: frozenset[str]) -> list[str]:
    out = []
    for key in sorted(set(before) | set(after)):
        path = f"{prefix}{key}"
        if path in mutable or any(path == k or path.startswith(k + ".") for k in _RESUME_FREE):
            continue
        a, b = before.get(key), after.get(key)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out.extend(_changes(a, b, path + ".", mutable))
        elif a != b:
            out.append(f"{path}: {a!r} -> {b!r}")
    return out


def reached_budget(summary: Mapping, cfg: DictConfig) -> bool:
    """Whether a finished run's ``summary`` covers the budget ``cfg`` asks for (its ``frames``
    against ``collector.total_frames``, its ``steps`` against ``train.steps``): a larger budget
    continues the run instead (the budget keys may change on resume)."""
    for done, asked in (("frames", "collector.total_frames"), ("steps", "train.steps")):
        want = OmegaConf.select(cfg, asked, default=None)
        if isinstance(summary.get(done), int) and isinstance(want, int) and summary[done] < want:
            return False
    return True


def recipe_job(train: Callable[[DictConfig], Any]) -> Callable[[DictConfig], Any]:
    """A recipe's ``train(cfg)`` as Hydra runs it, once or as each job of a sweep: with
    ``resume=auto``, a run directory whose run finished (:func:`completed_run`) at this config's
    budget (:func:`reached_budget`) is skipped and its recorded summary returned, so that
    rerunning a killed sweep runs only what is left (the unfinished jobs continue from their
    checkpoints: ``TrainingRun`` resumes under ``auto``)."""

    @functools.wraps(train)
    def job(cfg: DictConfig) -> Any:
        if OmegaConf.select(cfg, "resume") == "auto":
            run_dir = Path(HydraConfig.get().runtime.output_dir)
            done = completed_run(run_dir)
            if done is not None and reached_budget(done, cfg):
                console_logging()
                log.info(f"{run_dir} holds a finished run (metrics.json): skipped (resume=auto)")
                return done
        return train(cfg)

    return job
