"""What a run counts, and so what its run directory holds: :data:`FRAMES` (the RL recipes:
environment frames, checkpoints every N batches, an untrained evaluation first) or :data:`STEPS`
(recipes/bc.py: gradient steps on the demonstrations, no environment interaction to count).
:class:`~torchrl_fmirl.training.run.TrainingRun` reads the budget, the intervals and the layout of
its history rows, checkpoints and summary from one of them; both layouts are read back by
benchmarks/learning.py and benchmarks/speed.py, so neither changes with the other.
"""
from __future__ import annotations

import dataclasses

from omegaconf import DictConfig, OmegaConf


@dataclasses.dataclass(frozen=True)
class RunCount:
    """How a run counts its progress.

    Attributes:
        key: the counter's key in history rows and checkpoints (``frames`` / ``step``).
        summary_key: the counter's key in ``metrics.json``'s summary (``frames`` / ``steps``).
        budget, eval_interval, checkpoint_interval: the config keys of the run's length, of the
            evaluation interval and of the checkpoint interval.
        checkpoint_per_iteration: the checkpoint interval counts iterations (batches), not the counter.
        unit: the progress bar's unit; ``label`` the counter in messages (``frame 512``, ``step 40``).
        untrained_row: the history starts with the untrained policy's evaluation at 0 (an RL
            student's x = 0 point; a cloned policy has none in the paper's tables).
        demo_column: evaluation rows repeat the demonstrations' score (``eval/demo_<metric>``).
        logs_counter: the counter is also sent to the logger as a value, not only as its step.
        time_keys: the timing entries of a row: ``elapsed`` (``time/iteration_s``, ``time/fps``,
            ``time/elapsed_s``) or ``split`` (``time/train_s`` and ``time/eval_s``, cumulative: the
            training time without the evaluations, which benchmarks/speed.py reads per step).
        learning_curve: ``learning_curve.png`` of the evaluations against the counter is written.
        final_episodes: the summary's final scores name their number of episodes (``final.episodes``).
    """

    key: str
    summary_key: str
    budget: str
    eval_interval: str
    checkpoint_interval: str
    checkpoint_per_iteration: bool
    unit: str
    label: str
    untrained_row: bool
    demo_column: bool
    logs_counter: bool
    time_keys: str
    learning_curve: bool
    final_episodes: bool

    def total(self, cfg: DictConfig) -> int:
        return int(OmegaConf.select(cfg, self.budget))

    def interval(self, cfg: DictConfig) -> int:
        return int(OmegaConf.select(cfg, self.eval_interval))

    def checkpoint_due(self, cfg: DictConfig, count: int, iteration: int) -> bool:
        every = int(OmegaConf.select(cfg, self.checkpoint_interval))
        return (iteration if self.checkpoint_per_iteration else count) % every == 0


FRAMES = RunCount(key="frames", summary_key="frames", budget="collector.total_frames",
                  eval_interval="eval.interval_frames", checkpoint_interval="checkpoint.interval_batches",
                  checkpoint_per_iteration=True, unit="frames", label="frame", untrained_row=True, demo_column=True,
                  logs_counter=True, time_keys="elapsed", learning_curve=True, final_episodes=False)
STEPS = RunCount(key="step", summary_key="steps", budget="train.steps", eval_interval="eval.interval_steps",
                 checkpoint_interval="checkpoint.interval_steps", checkpoint_per_iteration=False, unit="steps",
                 label="step", untrained_row=False, demo_column=False, logs_counter=False, time_keys="split",
                 learning_curve=False, final_episodes=True)
