"""One schema for the recipes' configs: every key with its type and its range.

``check_config(cfg, recipe)`` (called first by each recipe's ``validate_config``) walks the
resolved config and raises ``ValueError("config: <key> ...")`` for a key the schema does not
know, a value of the wrong type (``ppo.epochs=1.5``, ``ppo.lr=abc``), or a value out of range
(``threads=-1``, ``discriminator.temperature=inf``, ``ppo.hidden_sizes=[0]``,
``device=cuda:abc``), plus the cross-key checks no single type can say (``collector.total_frames``
below one batch). Sections named in :data:`FREE_SECTIONS` (``env.knobs``, ``speed``) take any
scalar values. ``is_known_key`` lets ``--resume`` check a run directory's saved overrides
against the same schema.
"""
from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

__all__ = ["check_config", "is_known_key", "SCHEMAS", "FREE_SECTIONS", "GROUPS"]


class Spec:
    def check(self, key: str, value: Any) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError


def _fail(key: str, what: str, value: Any) -> None:
    raise ValueError(f"config: {key} must be {what}, got {value!r}")


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Int(Spec):
    lo: int | None = None
    hi: int | None = None

    def describe(self):
        if self.lo is not None and self.hi is not None:
            return f"an integer in [{self.lo}, {self.hi}]"
        if self.lo is not None:
            return f"an integer >= {self.lo}"
        return "an integer"

    def check(self, key, value):
        if not _is_int(value) or (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            _fail(key, self.describe(), value)


@dataclass(frozen=True)
class Float(Spec):
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def describe(self):
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        if self.lo is not None and self.hi is None:
            return f"a finite number {'>' if self.lo_open else '>='} {lo}"
        if self.lo is None and self.hi is None:
            return "a finite number"
        return f"a number in {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"

    def check(self, key, value):
        if not _is_number(value) or not math.isfinite(value):
            _fail(key, self.describe(), value)
        if self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)):
            _fail(key, self.describe(), value)
        if self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi)):
            _fail(key, self.describe(), value)


@dataclass(frozen=True)
class Bool(Spec):
    def describe(self):
        return "true or false"

    def check(self, key, value):
        if not isinstance(value, bool):
            _fail(key, self.describe(), value)


@dataclass(frozen=True)
class Str(Spec):
    nonempty: bool = True

    def describe(self):
        return "a non-empty string" if self.nonempty else "a string"

    def check(self, key, value):
        if not isinstance(value, str) or (self.nonempty and not value):
            _fail(key, self.describe(), value)


_LABEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class Label(Spec):
    """A name that ends up in paths and logger names (``algorithm``: ``fmirl``, ``fmirl_beta0``,
    ...): letters, digits, ``_``, ``.``, ``-``, no path separators."""

    def describe(self):
        return "a name of letters, digits, '_', '.' or '-'"

    def check(self, key, value):
        if not isinstance(value, str) or not _LABEL.match(value):
            _fail(key, self.describe(), value)


@dataclass(frozen=True)
class Choice(Spec):
    values: tuple

    def describe(self):
        return "one of " + ", ".join(repr(v) for v in self.values)

    def check(self, key, value):
        if isinstance(value, bool) and not any(isinstance(v, bool) for v in self.values):
            _fail(key, self.describe(), value)
        if value not in self.values:
            _fail(key, self.describe(), value)


@dataclass(frozen=True)
class Nullable(Spec):
    inner: Spec

    def describe(self):
        return f"null or {self.inner.describe()}"

    def check(self, key, value):
        if value is not None:
            try:
                self.inner.check(key, value)
            except ValueError:
                _fail(key, self.describe(), value)


@dataclass(frozen=True)
class OneOf(Spec):
    options: tuple

    def describe(self):
        return " or ".join(o.describe() for o in self.options)

    def check(self, key, value):
        for option in self.options:
            try:
                option.check(key, value)
                return
            except ValueError:
                pass
        _fail(key, self.describe(), value)


@dataclass(frozen=True)
class List(Spec):
    item: Spec
    min_len: int = 1
    length: int | None = None

    def describe(self):
        n = f"{self.length} " if self.length is not None else ("a non-empty list of " if self.min_len else "a list of ")
        return (f"a list of {n}" if self.length is not None else n) + f"values each {self.item.describe()}"

    def check(self, key, value):
        if not isinstance(value, (list, tuple)) or len(value) < self.min_len or (
                self.length is not None and len(value) != self.length):
            _fail(key, self.describe(), value)
        for i, v in enumerate(value):
            try:
                self.item.check(f"{key}[{i}]", v)
            except ValueError:
                _fail(key, self.describe(), value)


_DEVICE = re.compile(r"^(cpu|cuda|auto|cuda:\d+)$")


@dataclass(frozen=True)
class Device(Spec):
    def describe(self):
        return "cpu, cuda, cuda:N or auto"

    def check(self, key, value):
        if not isinstance(value, str) or not _DEVICE.match(value):
            _fail(key, self.describe(), value)


POS_INT, NONNEG_INT = Int(1), Int(0)
POS, NONNEG = Float(0, lo_open=True), Float(0)
UNIT = Float(0, 1)
SIZES = List(POS_INT)
ANY_NUMBER = Float()

# ---------------------------------------------------------------- shared sections
COMMON = {
    "seed": NONNEG_INT,
    "threads": Nullable(POS_INT),
    "logger.backend": Nullable(Choice(("csv", "wandb", ""))),
    "logger.project": Str(),
    "logger.exp_name": Str(),
    "logger.mode": Choice(("auto", "online", "offline", "disabled")),
    "logger.group": Nullable(Str()),
    "logger.tags": List(Str(), min_len=0),
    "demos.name": Str(),
    "demos.num_transitions": Nullable(POS_INT),
    "demos.num_episodes": Nullable(POS_INT),
    "demos.coverage": Nullable(Float(0, 1, lo_open=True)),
    "demos.coverage_seed": NONNEG_INT,
    "task.name": Str(),
    "task.metric": Choice(("success", "return")),
    "task.num_envs": POS_INT,
    "task.frames_per_batch": POS_INT,
    "task.total_frames": POS_INT,
    "task.eval_interval": POS_INT,
    "task.max_episode_steps": POS_INT,
    "task.demo_episodes": Nullable(POS_INT),
    "task.reference_code.disc_lr": POS,
    "task.reference_code.reward_type": Str(),
    "task.reference_code.num_generated": POS_INT,
    "task.paper_scale.total_frames": POS_INT,
    "task.paper_scale.num_envs": POS_INT,
    "task.paper_scale.frames_per_batch": POS_INT,
}
COLLECTOR = {
    "device": Device(),
    "env.num_envs": POS_INT,
    "collector.total_frames": POS_INT,
    "collector.frames_per_batch": POS_INT,
    "collector.backend": Choice(("direct", "process", "ray")),
    "collector.num_workers": POS_INT,
    "eval.interval_frames": POS_INT,
    "eval.episodes": POS_INT,
    "eval.final_episodes": POS_INT,
    "checkpoint.interval_batches": POS_INT,
}
DISCRIMINATOR = {
    "discriminator.hidden_dim": POS_INT,
    "discriminator.num_layers": POS_INT,
    "discriminator.lr": POS,
    "discriminator.batch_size": POS_INT,
    "discriminator.updates_per_batch": NONNEG_INT,
    "discriminator.num_samples": POS_INT,
    "discriminator.time_sampling": Choice(("stratified", "antithetic", "uniform")),
    "discriminator.noise_scale": POS,
    "discriminator.temperature": POS,
    "discriminator.common_random_numbers": Bool(),
    "discriminator.fm_bc_coeff": NONNEG,
    "discriminator.fm_agent_coeff": NONNEG,
    "discriminator.gp_coeff": NONNEG,
    "discriminator.normalize_observations": Bool(),
    "discriminator.normalize_actions": Bool(),
    "discriminator.pretrain_steps": NONNEG_INT,
    "discriminator.pretrain_batch_size": POS_INT,
}
FMIRL_PPO = {
    **COMMON, **COLLECTOR, **DISCRIMINATOR,
    "algorithm": Label(),  # set by the method group; the grid labels ablations (fmirl_beta0)
    "compile": Bool(),
    "update_order": Choice(("authors", "paper")),
    "discriminator.kind": Choice(("fm", "gail", "drail", "airl", "wail", "vail")),
    "discriminator.mlp_hidden_sizes": SIZES,
    "discriminator.airl_state_only": Bool(),
    "discriminator.airl_shaping_hidden_sizes": Nullable(SIZES),
    "discriminator.vail_latent_dim": POS_INT,
    "discriminator.vail_information_constraint": NONNEG,
    "discriminator.vail_beta_lr": NONNEG,
    "discriminator.vail_beta_init": NONNEG,
    "discriminator.adam_betas": List(Float(0, 1, hi_open=True), length=2),
    "discriminator.dim_reduction": Choice(("sum", "mean")),
    "discriminator.time_grid_size": POS_INT,
    "reward.type": Choice(("airl", "gail", "airl_positive", "raw", "wail", "airl_f", "airl_g", "constant")),
    "reward.num_samples": POS_INT,
    "reward.offset": ANY_NUMBER,
    "reward.logit_normalization": Choice(("none", "rms")),
    "reward.logit_clip": POS,
    "reward.logit_momentum": Float(0, 1, lo_open=True),
    "reward.normalize": Bool(),
    "reward.clip": Nullable(POS),
    "fm.coeff": NONNEG,
    "fm.num_generated": OneOf((Choice(("minibatch",)), POS_INT)),
    "fm.steps": POS_INT,
    "fm.solver": Choice(("euler", "midpoint")),
    "fm.reduction": Choice(("sum", "mean")),
    "fm.action": Choice(("mean", "sample")),
    "fm.allow_unfitted_generator": Bool(),
    "fm.pool_size": OneOf((Choice(("epoch",)), NONNEG_INT)),
    "ppo.lr": POS,
    "ppo.anneal_lr": Bool(),
    "ppo.adam_eps": POS,
    "ppo.epochs": POS_INT,
    "ppo.num_minibatches": POS_INT,
    "ppo.gamma": UNIT,
    "ppo.lmbda": UNIT,
    "ppo.clip_epsilon": POS,
    "ppo.entropy_coeff": NONNEG,
    "ppo.critic_coeff": NONNEG,
    "ppo.max_grad_norm": POS,
    "ppo.hidden_sizes": SIZES,
    "ppo.log_std_init": ANY_NUMBER,
    "ppo.minibatch_sampler": Choice(("slice", "replay_buffer")),
}
FMIRL_SAC = {
    **FMIRL_PPO,
    "fm.pool_size": NONNEG_INT,  # a number of pairs (0: sac.batch_size x 16); no `epoch` without PPO epochs
    "sac.lr": POS,
    "sac.gamma": UNIT,
    "sac.tau": Float(0, 1, lo_open=True),
    "sac.batch_size": POS_INT,
    "sac.buffer_size": POS_INT,
    "sac.utd": POS,
    "sac.init_random_frames": NONNEG_INT,
    "sac.alpha_init": POS,
    "sac.hidden_sizes": SIZES,
}
BC = {
    **COMMON,
    "policy": Choice(("fp", "dp")),
    "network.hidden_dim": POS_INT,
    "network.num_layers": POS_INT,
    "network.num_time_frequencies": POS_INT,
    "fp.steps": POS_INT,
    "dp.num_steps": POS_INT,
    "dp.schedule": Choice(("cosine", "linear")),
    "dp.clip_sample": Bool(),
    "train.steps": POS_INT,
    "train.batch_size": POS_INT,
    "train.lr": POS,
    "train.lr_schedule": Choice(("cosine", "constant")),
    "train.weight_decay": NONNEG,
    "train.max_grad_norm": Nullable(POS),
    "eval.interval_steps": POS_INT,
    "eval.episodes": POS_INT,
    "eval.final_episodes": POS_INT,
    "eval.num_envs": POS_INT,
    "eval.deterministic": Bool(),
    "export": Bool(),
    "checkpoint.interval_steps": POS_INT,
}
FM_POLICY_RL = {
    **COMMON, **COLLECTOR, **DISCRIMINATOR,
    "algorithm": Choice(("fm_ppo", "fm_a2c", "fpo")),
    "reward": OneOf((Choice((True,)), Choice(("true", "learned", "True", "Learned")))),
    "normalization": Choice(("demos", "none")),
    "policy.steps": POS_INT,
    "policy.hidden_dim": POS_INT,
    "policy.num_layers": POS_INT,
    "policy.num_time_frequencies": POS_INT,
    "critic.hidden_sizes": SIZES,
    "optim.lr": POS,
    "optim.adam_eps": POS,
    "optim.epochs": POS_INT,
    "optim.num_minibatches": POS_INT,
    "optim.max_grad_norm": POS,
    "optim.gamma": UNIT,
    "optim.lmbda": UNIT,
    "optim.critic_coeff": NONNEG,
    "fm_ppo.clip_epsilon": Float(0, 1, lo_open=True, hi_open=True),
    "fm_ppo.entropy_coeff": NONNEG,
    "fm_ppo.trace_estimator": Choice(("hutchinson", "exact")),
    "fm_ppo.num_probes": POS_INT,
    "fpo.clip_epsilon": Float(0, 1, lo_open=True, hi_open=True),
    "fpo.num_samples": POS_INT,
    "fpo.cfm_reduction": Choice(("mean", "sum")),
    "learned_reward.type": Choice(("airl", "gail", "airl_positive", "raw")),
    "learned_reward.num_samples": POS_INT,
    "learned_reward.offset": ANY_NUMBER,
}
SCHEMAS: dict[str, dict[str, Spec]] = {
    "fmirl_ppo": FMIRL_PPO, "fmirl_sac": FMIRL_SAC, "bc": BC, "fm_policy_rl": FM_POLICY_RL,
}
# sections whose keys are free (task knobs; the speed options another module reads): scalar
# values only (bool, str, int, finite float, null), not validated further
FREE_SECTIONS = ("env.knobs", "speed", "fm_a2c")
# task-preset keys a user's own preset may leave out (see docs/recipe.md, "Your own task")
OPTIONAL_TASK_KEYS = ("task.reference_code", "task.paper_scale", "task.demo_episodes")
# config groups a command line (or a saved overrides.yaml) may select, per recipe
GROUPS = {
    "fmirl_ppo": ("task", "profile", "scale", "method"),
    "fmirl_sac": ("task", "profile", "scale", "method"),
    "bc": ("task",),
    "fm_policy_rl": ("task", "algo"),
}


def _free_section(key: str) -> str | None:
    return next((s for s in FREE_SECTIONS if key == s or key.startswith(s + ".")), None)


def is_known_key(recipe: str, key: str) -> bool:
    """Whether ``key`` (dotted) is a key of ``recipe``'s schema, a config group it selects, or
    lies under a free section."""
    schema = SCHEMAS[recipe]
    return key in schema or key in GROUPS.get(recipe, ()) or _free_section(key) is not None


def _leaves(value, prefix=""):
    if isinstance(value, Mapping):
        if not value and prefix:
            yield prefix.rstrip("."), value
        for k, v in value.items():
            yield from _leaves(v, f"{prefix}{k}.")
    else:
        yield prefix.rstrip("."), value


def _check_free(key: str, value) -> None:
    ok = value is None or isinstance(value, (bool, str, int)) or (isinstance(value, float) and math.isfinite(value))
    if not ok:
        if isinstance(value, (list, tuple)) and all(
                v is None or isinstance(v, (bool, str, int)) or (isinstance(v, float) and math.isfinite(v))
                for v in value):
            return
        _fail(key, "a bool, string, number or null", value)


def check_config(cfg, recipe: str) -> None:
    """Validate the whole config of ``recipe`` (``fmirl_ppo``, ``fmirl_sac``, ``bc``,
    ``fm_policy_rl``): every key known, typed and in range; raises ``ValueError("config: ...")``."""
    if recipe not in SCHEMAS:
        raise ValueError(f"check_config: unknown recipe {recipe!r}; expected one of {sorted(SCHEMAS)}")
    schema = SCHEMAS[recipe]
    if isinstance(cfg, (DictConfig, ListConfig)):
        data = OmegaConf.to_container(cfg, resolve=True)
    else:
        data = dict(cfg)
    data.pop("hydra", None)
    seen = set()
    for key, value in _leaves(data):
        if _free_section(key) is not None:
            if isinstance(value, Mapping):
                continue
            _check_free(key, value)
            continue
        spec = schema.get(key)
        if spec is None:
            raise ValueError(
                f"config: unknown key {key!r} (value {value!r}); the schema of recipes/{recipe}.py "
                "(torchrl_fmirl/training/config_schema.py) has no such key: add it there with its type and range")
        spec.check(key, value)
        seen.add(key)
    missing = sorted(k for k in schema if k not in seen and not k.startswith(OPTIONAL_TASK_KEYS))
    if missing:
        raise ValueError(f"config: missing key(s) {missing} for recipes/{recipe}.py")
    _cross_checks(data, recipe)


def _get(data, key):
    for part in key.split("."):
        data = data[part]
    return data


def _cross_checks(data: dict, recipe: str) -> None:
    if recipe == "bc":
        return
    total, batch = _get(data, "collector.total_frames"), _get(data, "collector.frames_per_batch")
    if total < batch:
        raise ValueError(
            f"config: collector.total_frames ({total}) is below one batch (collector.frames_per_batch = {batch}); "
            "the collector would still run a full batch. Set collector.total_frames >= collector.frames_per_batch.")
    num_envs = _get(data, "env.num_envs")
    if batch % num_envs:
        raise ValueError(f"config: collector.frames_per_batch ({batch}) must be a multiple of "
                         f"env.num_envs ({num_envs})")
