"""The end of a run (:meth:`TrainingRun.finish <torchrl_fmirl.training.run.TrainingRun.finish>`): the
exported student, the learning curve, ``metrics.json`` (its summary in the layout of the run's count,
:mod:`~torchrl_fmirl.training.counting`) and the final line."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from torchrl_fmirl.training.atomic_files import write_bytes_atomic
from torchrl_fmirl.training.cli import reproducing_command
from torchrl_fmirl.training.console import final_line, log
from torchrl_fmirl.training.loggers import close_logger, log_run_artifacts, plot_learning_curve
from torchrl_fmirl.training.task import task_demonstration_record

# ``run`` below is a TrainingRun, typed Any: this module lies below run.py in the training layers


def finish_run(run: Any, title: str, student=None, extra_summary: dict | None = None, *,
               student_name: str = "student", formats: tuple[str, ...] = (".pt2", ".safetensors")) -> dict:
    """Write ``<student_name><format>`` for each of ``formats`` (if ``student`` is given: a module
    mapping raw observations to actions), ``learning_curve.png`` (a count with a ``learning_curve``)
    and ``metrics.json`` (its ``summary`` updated with ``extra_summary``), send them to the logger
    and close it; print the final scores. Returns the summary."""
    from torchrl_fmirl.training.export import export_student

    final = {k: v for k, v in run.history[-1].items() if k.startswith("eval/")} if run.history else {}
    if not final:
        final = run.evaluate(run.cfg.eval.final_episodes)
    exported = [run.run_dir / f"{student_name}{fmt}" for fmt in formats]
    if student is not None:  # the program (torch.export) and the weights with their architecture (no code)
        for path in exported:
            export_student(student, path)
    if run.count.learning_curve:
        plot_learning_curve(run.history, run.run_dir / "learning_curve.png", run.metric, title=title)
    summary = run_summary(run, final, extra_summary)
    write_metrics(run.run_dir, summary, run.history)
    log_run_artifacts(run.logger, f"{run.cfg.logger.exp_name}-{student_name}",
                      [*exported, run.run_dir / "metrics.json"])
    close_logger(run.logger)
    line = final_line(final, run.metric, run.cfg.eval.final_episodes, summary.get("untrained_score"),
                      run.demo_score)
    if OmegaConf.select(run.cfg, "eval.deterministic", default=True) is False:
        line = line.replace("deterministic policy", "sampled actions")
    if run.count.time_keys == "split":
        line += f" | training {run.train_s / 60:.1f} min, evaluation {run.eval_s / 60:.1f} min"
    log.info(line)
    log.info(f"run directory: {run.run_dir}")
    return summary


def write_metrics(run_dir, summary: dict, history: list[dict]) -> Path:
    """``run_dir/metrics.json``: ``{"summary": ..., "history": [...]}``, written atomically (a reader
    sees the old file or the new one); the file whose presence marks a run directory as holding a
    run (:func:`~torchrl_fmirl.training.run_dir.holds_a_run`)."""
    return write_bytes_atomic(Path(run_dir) / "metrics.json",
                              json.dumps({"summary": summary, "history": history}, indent=1).encode())


def run_summary(run: Any, final: dict, extra: dict | None = None) -> dict:
    """``metrics.json``'s summary of ``run``, in its count's layout: a frame-counted run's
    ``frames`` / ``untrained_score`` / ``minutes``; a step-counted run's ``steps``, ``final.episodes``
    and ``train_minutes`` / ``eval_minutes`` (benchmarks/learning.py reads both)."""
    cfg, count = run.cfg, run.count
    head = {"algorithm": cfg.algorithm} if "algorithm" in cfg else {}  # BC's config names a policy instead
    if count.final_episodes:
        final = {**final, "episodes": cfg.eval.final_episodes}
    summary = {**head, "task": cfg.task.name, "seed": cfg.seed, count.summary_key: run.counter,
               "metric": run.metric, "final": final, "demo_score": run.demo_score,
               "demo_anchor": run.demo_anchor, "demos": task_demonstration_record(cfg)}
    if count.untrained_row:
        summary["untrained_score"] = run.history[0].get(f"eval/{run.metric}_mean") if run.history else None
    if count.time_keys == "split":
        summary.update({"train_minutes": run.train_s / 60, "eval_minutes": run.eval_s / 60})
    else:
        summary["minutes"] = run.history[-1].get("time/elapsed_s", 0.0) / 60 if run.history else 0.0
    return {**summary, "command": reproducing_command(run.script), "env": run.env_record, **(extra or {})}
