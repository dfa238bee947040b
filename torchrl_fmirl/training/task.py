"""The task a run trains on: its env with the student's observation normalization (a picklable
factory for collector workers), the env knobs and the env record a run keeps, and the
demonstrations checked against the env, with their level (the run's ``demo_score``)."""
from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any, cast

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.envs import ClipTransform, ObservationNorm

from torchrl_fmirl.envs import env_settings, make_env, task_spec

NORM_KEY = "observation_norm"  # what the student sees: (obs - loc) / scale, expert statistics


@dataclasses.dataclass
class TaskEnvFactory:
    """A picklable env constructor (for process and Ray collector workers): the task's env,
    then a torchrl ``ObservationNorm`` writing :data:`NORM_KEY` with the expert statistics
    ``loc``/``scale``, then clipping of the executed action to the env's bounds. ``backend``:
    how ``num_envs > 1`` copies are batched (:func:`~torchrl_fmirl.envs.make_env`: ``"serial"``
    or ``"vector"``, the same transitions)."""

    task: str
    knobs: Mapping[str, Any]
    num_envs: int
    seed: int
    loc: torch.Tensor
    scale: torch.Tensor
    backend: str = "serial"

    def __call__(self):
        if self.backend == "lean" and self.num_envs > 1:  # ObservationNorm and the clip inline too
            from torchrl_fmirl.envs.lean import LeanVectorEnv

            env = LeanVectorEnv(self.task, self.num_envs, dict(self.knobs),
                                observation_norm=(self.loc, self.scale, NORM_KEY))
            low, high = env.action_spec.space.low, env.action_spec.space.high
            if (low == low.min()).all() and (high == high.max()).all():
                env.action_clip = (float(low.min()), float(high.max()))
            env.set_seed(self.seed)
            return env
        env = make_env(self.task, num_envs=self.num_envs, seed=self.seed, backend=self.backend, **dict(self.knobs))
        env.append_transform(ObservationNorm(loc=self.loc.clone(), scale=self.scale.clone(),
                                             in_keys=["observation"], out_keys=[NORM_KEY], standard_normal=True))
        low, high = env.action_spec.space.low, env.action_spec.space.high
        if (low == low.min()).all() and (high == high.max()).all():  # ClipTransform takes scalars
            env.append_transform(ClipTransform(in_keys_inv=["action"], low=float(low.min()), high=float(high.max())))
        return env


def env_factory(cfg: DictConfig, normalization: ObservationNorm, num_envs: int, seed: int) -> TaskEnvFactory:
    """:class:`TaskEnvFactory` of ``cfg.task.name`` with ``cfg.env.knobs`` and the statistics of
    ``normalization`` (e.g. ``discriminator.observation_norm()``); ``speed.env_backend`` (where the
    config has it) picks how the copies are batched (serial | vector | lean, the same transitions)."""
    backend = OmegaConf.select(cfg, "speed.env_backend", default="serial")
    if backend not in ("serial", "vector", "lean"):
        raise ValueError(f"config: speed.env_backend must be serial, vector or lean, got {backend!r}")
    return TaskEnvFactory(cfg.task.name, task_knobs(cfg), num_envs, seed,
                          normalization.loc.detach().cpu(), normalization.scale.detach().cpu(), backend)


def task_knobs(cfg: DictConfig) -> dict:
    """``cfg.env.knobs`` as a plain dict (interpolations resolved; ``{}`` where the config has none):
    the knobs every env of the run is built with."""
    knobs = OmegaConf.select(cfg, "env.knobs", default=None)
    return cast(dict, OmegaConf.to_container(knobs, resolve=True)) if knobs is not None else {}


def run_env_settings(cfg: DictConfig) -> dict:
    """What a run's ``metrics.json`` records as ``summary.env``, as JSON values: the task's
    registered gymnasium id (versioned when its dynamics change), the knobs given, and
    :func:`~torchrl_fmirl.envs.env_settings`, the builder's arguments with its defaults. The config
    holds only the knobs given, so this is what tells a later reader that a default changed under
    an unchanged config (``benchmarks/learning.py`` keeps such runs apart)."""
    knobs = task_knobs(cfg)
    record = {"gym_id": task_spec(cfg.task.name).gym_id, "knobs": knobs,
              "settings": env_settings(cfg.task.name, **knobs)}
    return json.loads(json.dumps(record, default=str))


def env_record_changes(recorded: Mapping | None, now: Mapping | None) -> dict[str, list]:
    """``{name: [then, now]}`` for the gym id and each builder setting two :func:`run_env_settings`
    records both have and disagree on; empty where either is missing (a run from before the
    record) or a setting is on one side only (a knob added or removed since)."""
    if not recorded or not now:
        return {}
    then_, now_ = ({"gym_id": e.get("gym_id"), **(e.get("settings") or {})} for e in (recorded, now))
    return {k: [then_[k], now_[k]] for k in sorted(then_.keys() & now_.keys()) if then_[k] != now_[k]}


def env_change_refusal(what: str, recorded: Mapping | None, now: Mapping | None) -> str | None:
    """Why resuming ``what`` (a run whose checkpoint recorded the env ``recorded``) with code that
    builds ``now`` is refused, or ``None`` where :func:`env_record_changes` finds no difference: the
    resumed part would otherwise train on another task than the part before it."""
    changed = env_record_changes(recorded, now)
    if not changed:
        return None
    return (f"{what}: this code builds the run's env differently ("
            + ", ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in changed.items())
            + "), so the resumed part would train on another task; resume it with the code it ran at "
            "(its cell.json or hydra/ files name the command) or start a new run")


def load_task_demonstrations(cfg: DictConfig, **kwargs) -> TensorDictBase:
    """``load_demonstrations(cfg.demos.name, env=<the task's env>, **subset_options(cfg.demos))``:
    the demonstrations checked against the env of ``cfg.task.name`` (with ``cfg.env.knobs``)
    before any model is built from them: observation/action shapes and dtypes, and actions
    inside the action space, each failing with a message naming the set (instead of a shape
    error deep inside torch). ``kwargs`` override the subset options."""
    from torchrl_fmirl.data import load_demonstrations, subset_options

    knobs = task_knobs(cfg)
    probe = make_env(cfg.task.name, **knobs)
    try:
        try:
            return load_demonstrations(cfg.demos.name, env=probe, **{**subset_options(cfg.demos), **kwargs})
        except ValueError as err:
            if str(cfg.demos.name) in str(err):
                raise
            raise ValueError(f"demos.name={cfg.demos.name} does not fit task={cfg.task.name}: {err}") from None
    finally:
        probe.close()


# the summary's ``demo_anchor``: its ``demo_score`` covers the episodes the run trained on
# (task_demonstration_score); summaries without it hold the whole set's metadata mean
DEMO_ANCHOR = "subset"


def task_demonstration_record(cfg: DictConfig) -> dict | None:
    """Which demonstrations this run trained on, for its summary: the set's ``name``, the SHA-256
    of its ``manifest.json`` (:func:`torchrl_fmirl.data.demonstration_digest`: the same digest is
    the same files) and the subset options of ``cfg.demos``. ``None`` for a config without
    ``demos``."""
    from omegaconf import OmegaConf

    from torchrl_fmirl.data import demonstration_digest, subset_options

    demos = OmegaConf.select(cfg, "demos")
    if demos is None:
        return None
    return {"name": str(demos.name), "manifest_sha256": demonstration_digest(demos.name), **subset_options(demos)}


def task_demonstration_score(cfg: DictConfig) -> float | None:
    """The level of the demonstrations this run learns from (``cfg.task.metric`` over the episodes
    of ``cfg.demos``' subset, :func:`torchrl_fmirl.data.demonstration_score`): the run's
    ``demo_score``, the "1" of its normalized score; ``None`` for a set that does not record the
    metric (no rewards or no success flags)."""
    from torchrl_fmirl.data import demonstration_score, subset_options

    try:
        return demonstration_score(cfg.demos.name, cfg.task.metric, **subset_options(cfg.demos))
    except ValueError as err:
        if "is unknown" in str(err):
            return None
        raise
