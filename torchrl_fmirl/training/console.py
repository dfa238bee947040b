"""What a run prints: the ``torchrl_fmirl`` logger on the console, scores formatted for people,
one line per evaluation and the run's last line, log lines that cooperate with the progress bar."""
from __future__ import annotations

import logging
import sys

# Under Hydra (the recipes) the root logger writes to the console and to <run_dir>/<recipe>.log;
# elsewhere TrainingRun adds a console handler (see console_logging)
log = logging.getLogger("torchrl_fmirl")


def console_logging() -> None:
    """Route :data:`log` to stdout when nothing else is configured (outside Hydra), so that the
    run's messages are seen; under Hydra its own handlers (console and run-directory log file)
    already receive them."""
    if logging.getLogger().handlers or log.handlers:
        return
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("%(message)s"))
    log.addHandler(handler)
    log.setLevel(logging.INFO)


def format_value(value: float | None, metric: str = "") -> str:
    """A score for people, no float32 noise: 3 decimals for a success rate, 1 for a return (its
    std too: ``3,097.6 ± 3.3``); without a metric, 3 decimals below 10 and 1 above."""
    if value is None:
        return "—"
    value = float(value)
    if value != value:
        return "nan"
    if metric == "return":
        return f"{value:,.1f}"
    return f"{value:.3f}" if metric == "success" or abs(value) < 10 else f"{value:,.1f}"


def log_beside_bar(bar, message: str, logger: logging.Logger = log) -> None:
    """``logger.info(message)``; while ``bar`` (a tqdm bar) shows on a terminal, through tqdm's
    logging redirect, so the line prints above the bar instead of onto it."""
    if bar is None or bar.disable:
        logger.info(message)
        return
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm(loggers=[logging.getLogger(), logger]):
        logger.info(message)


def progress_line(row: dict, total: int, metric: str, key: str = "frames", unit: str = "frames") -> str:
    """One line per evaluation: the run's count (``row[key]`` of ``total`` ``unit``: frames, or a BC
    run's gradient steps), speed, the eval score and the discriminator's D on expert and agent data
    (where the run has one), elapsed time."""
    parts = [f"{unit} {row[key]:,}/{total:,}"]
    if "time/fps" in row:
        parts.append(f"{row['time/fps']:,.0f} fps")
    key = f"eval/{metric}_mean"
    if key in row:
        parts.append(f"eval {metric} {format_value(row[key], metric)} "
                     f"± {format_value(row.get(f'eval/{metric}_std'), metric)}")
    if "disc/d_expert" in row:
        parts.append(f"D_expert {row['disc/d_expert']:.2f} D_agent {row.get('disc/d_agent', float('nan')):.2f}")
    if "time/elapsed_s" in row:
        parts.append(f"{row['time/elapsed_s'] / 60:.1f} min")
    return " | ".join(parts)


def resume_env_line(backend: str, seed: int) -> str:
    """What a resume without saved env state says: process/Ray workers never save it; a direct-backend
    run lacks it only in a checkpoint written before env state was saved."""
    why = ("the checkpoint holds no env state (written by an older version)" if backend == "direct"
           else f"the {backend} backend's workers do not save their env state; only collector.backend=direct "
                "resumes exactly")
    return f"resume: the training envs restart from new episodes (seed {seed}): {why}"


def final_line(final: dict, metric: str, episodes: int, untrained: float | None, demo_score: float | None) -> str:
    """The run's last line: the deterministic policy's score (± std over episodes), the return when
    the metric is not the return, the untrained policy's and the demonstrations' scores."""
    m = metric
    text = (f"final eval ({episodes} episodes, deterministic policy): {m} "
            f"{format_value(final.get(f'eval/{m}_mean'), m)} ± {format_value(final.get(f'eval/{m}_std'), m)}")
    if m != "return" and "eval/return_mean" in final:
        text += f" | return {format_value(final['eval/return_mean'])}"
    return text + f" | untrained {format_value(untrained, m)} | demonstrations {format_value(demo_score, m)}"
