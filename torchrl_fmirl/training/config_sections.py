"""The recipes' config, one typed definition per key: a dataclass per section, each field with
its type, its range (a :mod:`~torchrl_fmirl.training.config_specs` spec), whether ``--resume``
may change it, and a docstring. This module holds the sections every recipe shares and the
helpers that read them; the recipes' own sections are in
:mod:`~torchrl_fmirl.training.fmirl_configs` and :mod:`~torchrl_fmirl.training.baseline_configs`,
and each recipe's whole config class in :mod:`~torchrl_fmirl.training.recipe_configs`.

The YAML files under ``recipes/config/`` hold the values (defaults, task presets, profiles); these
classes say what each key is. A field's default is ``MISSING``: its value comes from the YAML, so
no default is written twice. The ``discriminator`` section is a config group of its own, one class
per kind (:mod:`~torchrl_fmirl.training.discriminator_configs`).

Examples:
    >>> from torchrl_fmirl.training.config_sections import EvalConfig, section_specs
    >>> section_specs(EvalConfig, "eval.")["eval.episodes"].describe()
    'an integer in [1, 100000]'
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from omegaconf import MISSING

from torchrl_fmirl.training.config_specs import (
    BATCH_FRAMES,
    DEMO_COUNT,
    ENVS,
    EPISODE_STEPS,
    EPISODES,
    FRAMES,
    LR,
    POOL,
    SEED,
    THREADS,
    WORKERS,
    Choice,
    Device,
    Float,
    List,
    Nullable,
    Spec,
    Str,
    spec_field,
)

__all__ = [
    "COLLECTOR_BACKENDS", "LOGGER_BACKENDS", "section", "walk_keys", "section_specs",
    "LoggerConfig", "DemosConfig", "TaskConfig", "TaskReferenceCodeConfig", "TaskPaperScaleConfig",
    "TaskPaperProtocolConfig", "EnvConfig", "CollectorConfig", "EvalConfig", "CheckpointConfig", "RunConfig",
    "CollectingRunConfig",
]

COLLECTOR_BACKENDS = ("direct", "process", "ray")
"""``collector.backend``: one process | torchrl's multi-process collector | RayCollector."""
LOGGER_BACKENDS = ("csv", "wandb", "tensorboard", "")
"""``logger.backend``: torchrl's loggers by name; empty: none."""


def section(cls: type, *, optional: bool = False, free: bool = False):
    """A field holding a nested section ``cls`` (its keys are ``<name>.<key>``). ``optional``: a
    config may leave the whole section out (a user's own task preset need not give
    ``task.paper_protocol``). ``free``: a mapping of any scalar values (``env.knobs``)."""
    meta = {"section": cls, "optional": optional, "free": free}
    if free:
        return field(default_factory=dict, metadata=meta)
    return field(default=None, metadata=meta) if optional else field(default_factory=cls, metadata=meta)


# ---------------------------------------------------------------- shared sections
@dataclass
class LoggerConfig:
    """``logger``: the run's logger (torchrl's, by name); its files under the run directory."""

    backend: str | None = spec_field(MISSING, Nullable(Choice(LOGGER_BACKENDS)), resume_mutable=True)
    """csv | wandb | tensorboard | empty or null: none."""
    project: str = spec_field(MISSING, Str())
    """wandb / tensorboard project name."""
    exp_name: str = spec_field(MISSING, Str())
    """Experiment name (each recipe sets its own from the method, task and seed)."""
    mode: str = spec_field(MISSING, Choice(("auto", "online", "offline", "disabled")))
    """wandb: auto (WANDB_MODE, else online if logged in, else offline) | online | offline | disabled."""
    group: str | None = spec_field(MISSING, Nullable(Str()))
    """wandb run group (e.g. one per sweep)."""
    tags: list[str] = spec_field(MISSING, List(Str(), min_len=0))
    """wandb run tags."""


@dataclass
class DemosConfig:
    """``demos``: the demonstrations a run trains from, and how they are cut (applied in this
    order: episodes, subsample, coverage, fraction)."""

    name: str = spec_field(MISSING, Str())
    """A shipped set's name or a folder written by ``save_demonstrations``."""
    num_transitions: int | None = spec_field(MISSING, Nullable(DEMO_COUNT))
    """Keep the first N transitions; null: all."""
    num_episodes: int | None = spec_field(MISSING, Nullable(DEMO_COUNT))
    """Keep the first N episodes (default: the task preset's ``demo_episodes``)."""
    subsample: int | None = spec_field(MISSING, Nullable(EPISODE_STEPS))
    """Keep 1 transition in every k of each episode, at a random offset per episode (GAIL's protocol)."""
    subsample_seed: int = spec_field(MISSING, SEED)
    """Seed of the subsample offsets."""
    coverage: float | None = spec_field(MISSING, Nullable(Float(0, 1, lo_open=True)))
    """Maze sets: keep the episodes of this fraction of start/goal scenarios."""
    coverage_seed: int = spec_field(MISSING, SEED)
    """Seed of the scenario draw."""
    fraction: float | None = spec_field(MISSING, Nullable(Float(0, 1, lo_open=True)))
    """Keep a random share of the transitions left (applied last; the authors' ``traj-frac``)."""
    fraction_seed: int = spec_field(MISSING, SEED)
    """Seed of that draw (protocol=paper: the run's seed, as the authors' loader)."""


@dataclass
class TaskReferenceCodeConfig:
    """``task.reference_code``: the authors' public code's per-task values (profile=reference_code)."""

    disc_lr: float = spec_field(MISSING, LR)
    """Their ``disc-lr``."""
    reward_type: str = spec_field(MISSING, Str())
    """Their reward type (``airl`` | ``airl_positive``)."""
    num_generated: int = spec_field(MISSING, POOL)
    """Their generated pairs per minibatch."""


@dataclass
class TaskPaperScaleConfig:
    """``task.paper_scale``: the authors' frames, envs and batches (scale=paper)."""

    total_frames: int = spec_field(MISSING, FRAMES)
    """Their environment steps."""
    num_envs: int = spec_field(MISSING, ENVS)
    """Their parallel envs."""
    frames_per_batch: int = spec_field(MISSING, BATCH_FRAMES)
    """Their frames per PPO batch."""


@dataclass
class TaskPaperProtocolConfig:
    """``task.paper_protocol``: the authors' demonstration amount for this task (protocol=paper)."""

    demo_episodes: int | None = spec_field(MISSING, Nullable(DEMO_COUNT))
    """Episodes of their set."""
    demo_transitions: int | None = spec_field(MISSING, Nullable(DEMO_COUNT))
    """Transitions of their set."""
    coverage: float | None = spec_field(MISSING, Nullable(Float(0, 1, lo_open=True)))
    """Their maze coverage."""
    fraction: float | None = spec_field(MISSING, Nullable(Float(0, 1, lo_open=True)))
    """Their ``traj-frac``."""
    demos: str | None = spec_field(MISSING, Nullable(Str()))
    """The shipped set written as theirs was (e.g. with sampled actions)."""


@dataclass
class TaskConfig:
    """``task``: a task preset's facts (``recipes/config/task/<name>.yaml``; docs/recipe.md,
    "Your own task")."""

    name: str = spec_field(MISSING, Str())
    """The task's name (env factory key and demonstration set)."""
    metric: str = spec_field(MISSING, Choice(("success", "return")))
    """What an evaluation reports."""
    num_envs: int = spec_field(MISSING, ENVS)
    """Envs stepped side by side."""
    frames_per_batch: int = spec_field(MISSING, BATCH_FRAMES)
    """Frames of one collected batch."""
    total_frames: int = spec_field(MISSING, FRAMES)
    """The run's frame budget."""
    eval_interval: int = spec_field(MISSING, FRAMES)
    """Frames between evaluations."""
    max_episode_steps: int = spec_field(MISSING, EPISODE_STEPS)
    """The env's time limit."""
    demo_episodes: int | None = spec_field(MISSING, Nullable(DEMO_COUNT), optional=True)
    """Default of ``demos.num_episodes``."""
    demo_subsample: int | None = spec_field(MISSING, Nullable(EPISODE_STEPS), optional=True)
    """Default of ``demos.subsample``."""
    reference_code: TaskReferenceCodeConfig | None = section(TaskReferenceCodeConfig, optional=True)
    paper_scale: TaskPaperScaleConfig | None = section(TaskPaperScaleConfig, optional=True)
    paper_protocol: TaskPaperProtocolConfig | None = section(TaskPaperProtocolConfig, optional=True)


@dataclass
class EnvConfig:
    """``env``: the training envs."""

    num_envs: int = spec_field(MISSING, ENVS)
    """Envs stepped side by side (default: the task preset's)."""
    knobs: dict[str, Any] = section(dict, free=True)
    """Task knobs, e.g. ``{noise_scale: 1.5}`` (any scalar values; the task says which it knows)."""


@dataclass
class CollectorConfig:
    """``collector``: torchrl's collector."""

    total_frames: int = spec_field(MISSING, FRAMES, resume_mutable=True)
    """The run's frame budget (a larger one on ``--resume`` extends the run)."""
    frames_per_batch: int = spec_field(MISSING, BATCH_FRAMES)
    """Frames per collected batch (the total over workers)."""
    backend: str = spec_field(MISSING, Choice(COLLECTOR_BACKENDS))
    """direct (one process) | process (torchrl's multi-process collector) | ray (RAY_ADDRESS selects a cluster)."""
    num_workers: int = spec_field(MISSING, WORKERS)
    """Collector workers of the process/ray backends, each with ``env.num_envs`` envs."""


@dataclass
class EvalConfig:
    """``eval`` of the RL recipes: evaluations counted in frames."""

    interval_frames: int = spec_field(MISSING, FRAMES, resume_mutable=True)
    """Frames between evaluations."""
    episodes: int = spec_field(MISSING, EPISODES, resume_mutable=True)
    """Episodes of each evaluation."""
    final_episodes: int = spec_field(MISSING, EPISODES, resume_mutable=True)
    """Episodes of the final evaluation (the score of metrics.json)."""


@dataclass
class CheckpointConfig:
    """``checkpoint`` of the RL recipes."""

    interval_batches: int = spec_field(MISSING, FRAMES, resume_mutable=True)
    """Collected batches between checkpoints (bounded by the frames: no more batches than frames)."""


@dataclass
class RunConfig:
    """Keys every recipe has."""

    seed: int = spec_field(MISSING, SEED)
    """Seed of the run (torch, numpy, the envs, the collector)."""
    resume: str = spec_field(MISSING, Choice(("never", "auto")), resume_mutable=True)
    """never: a run directory that already holds a run is refused | auto: continue the run there."""
    threads: int | None = spec_field(MISSING, Nullable(THREADS), resume_mutable=True)
    """torch intra-op threads; null: torch's default."""
    protocol: str = spec_field(MISSING, Choice(("ours", "paper")))
    """ours (the task preset's demonstrations) | paper (the authors' amounts); set by the protocol group."""
    logger: LoggerConfig = section(LoggerConfig)
    demos: DemosConfig = section(DemosConfig)
    task: TaskConfig = section(TaskConfig)


@dataclass
class CollectingRunConfig(RunConfig):
    """Keys of the recipes that collect with torchrl's collector."""

    device: str = spec_field(MISSING, Device(), resume_mutable=True)
    """cpu | cuda | cuda:N | auto."""
    env: EnvConfig = section(EnvConfig)
    collector: CollectorConfig = section(CollectorConfig)
    eval: EvalConfig = section(EvalConfig)
    checkpoint: CheckpointConfig = section(CheckpointConfig)



def walk_keys(cls: type, prefix: str, optional: bool = False):
    """``(key, field, optional, free)`` of every leaf key of ``cls``, nested sections flattened."""
    for f in fields(cls):
        meta = f.metadata
        key = prefix + f.name
        if "section" in meta:
            if meta["free"]:
                yield key, f, optional or meta["optional"], True
            else:
                yield from walk_keys(meta["section"], key + ".", optional or meta["optional"])
        else:
            yield key, f, optional or meta.get("optional", False), False


def section_specs(cls: type, prefix: str = "") -> dict[str, Spec]:
    """``{"<prefix><key>": spec}`` for every leaf key of the section ``cls``."""
    return {key: f.metadata["spec"] for key, f, _, free in walk_keys(cls, prefix) if not free}


