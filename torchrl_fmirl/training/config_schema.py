"""One schema for the recipes' configs: every key with its type and its range.

``check_config(cfg, recipe)`` (the first thing each recipe does) walks the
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
from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from torchrl_fmirl.training.components import check_generator_fitted
from torchrl_fmirl.training.config_specs import (
    ANY_NUMBER,
    NONNEG,
    NONNEG_INT,
    POS,
    POS_INT,
    SIZES,
    UNIT,
    Bool,
    Choice,
    Device,
    Float,
    Label,
    List,
    Nullable,
    OneOf,
    Spec,
    Str,
    fail,
)
from torchrl_fmirl.training.discriminator_configs import DISCRIMINATOR_CONFIGS, discriminator_specs

__all__ = ["check_config", "is_known_key", "recipe_schema", "SCHEMAS", "FREE_SECTIONS", "GROUPS"]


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
    "demos.subsample": Nullable(POS_INT),
    "demos.subsample_seed": NONNEG_INT,
    "demos.coverage": Nullable(Float(0, 1, lo_open=True)),
    "demos.coverage_seed": NONNEG_INT,
    "demos.fraction": Nullable(Float(0, 1, lo_open=True)),
    "demos.fraction_seed": NONNEG_INT,
    "protocol": Choice(("ours", "paper")),
    "task.name": Str(),
    "task.metric": Choice(("success", "return")),
    "task.num_envs": POS_INT,
    "task.frames_per_batch": POS_INT,
    "task.total_frames": POS_INT,
    "task.eval_interval": POS_INT,
    "task.max_episode_steps": POS_INT,
    "task.demo_episodes": Nullable(POS_INT),
    "task.demo_subsample": Nullable(POS_INT),
    "task.fast.reward_offset": ANY_NUMBER,
    "task.fast.logit_clip": POS,
    "task.reference_code.disc_lr": POS,
    "task.reference_code.reward_type": Str(),
    "task.reference_code.num_generated": POS_INT,
    "task.paper_scale.total_frames": POS_INT,
    "task.paper_scale.num_envs": POS_INT,
    "task.paper_scale.frames_per_batch": POS_INT,
    "task.paper_protocol.demo_episodes": Nullable(POS_INT),
    "task.paper_protocol.demo_transitions": Nullable(POS_INT),
    "task.paper_protocol.coverage": Nullable(Float(0, 1, lo_open=True)),
    "task.paper_protocol.fraction": Nullable(Float(0, 1, lo_open=True)),
    "task.paper_protocol.demos": Nullable(Str()),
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
FMIRL_PPO = {
    **COMMON, **COLLECTOR,
    "algorithm": Label(),  # set by the method group; the grid labels ablations (fmirl_beta0)
    "compile": Bool(),
    "update_order": Choice(("authors", "paper")),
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
    **{k: v for k, v in FMIRL_PPO.items() if not k.startswith("ppo.")},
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
    **COMMON, **COLLECTOR,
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
# the recipes whose `discriminator` section may be any kind of DISCRIMINATOR_CONFIGS (read when a
# config is checked, so kinds registered with components.register_discriminator_kind count); its
# keys are those of the kind's dataclass (discriminator_configs.py)
ANY_DISCRIMINATOR_RECIPES = ("fmirl_ppo", "fmirl_sac")
FM_ONLY_RECIPES = ("fm_policy_rl",)


def discriminator_kinds(recipe: str) -> tuple[str, ...]:
    """The kinds ``recipe``'s ``discriminator`` section may be (empty: it has none)."""
    if recipe in ANY_DISCRIMINATOR_RECIPES:
        return tuple(DISCRIMINATOR_CONFIGS)
    return ("fm",) if recipe in FM_ONLY_RECIPES else ()


SCHEMAS: dict[str, dict[str, Spec]] = {
    "fmirl_ppo": FMIRL_PPO, "fmirl_sac": FMIRL_SAC, "bc": BC, "fm_policy_rl": FM_POLICY_RL,
}
# sections whose keys are free (task knobs; the speed options another module reads): scalar
# values only (bool, str, int, finite float, null), not validated further
FREE_SECTIONS = ("env.knobs", "speed", "fm_a2c")
# task-preset keys a user's own preset may leave out (see docs/recipe.md, "Your own task")
OPTIONAL_TASK_KEYS = ("task.reference_code", "task.paper_scale", "task.demo_episodes", "task.demo_subsample",
                      "task.fast", "task.paper_protocol")
# config groups a command line (or a saved overrides.yaml) may select, per recipe
GROUPS = {
    "fmirl_ppo": ("task", "protocol", "profile", "scale", "method", "discriminator", "student"),
    "fmirl_sac": ("task", "protocol", "profile", "scale", "method", "discriminator", "student"),
    "bc": ("task", "protocol"),
    "fm_policy_rl": ("task", "protocol", "algo", "discriminator"),
}


def _free_section(key: str) -> str | None:
    return next((s for s in FREE_SECTIONS if key == s or key.startswith(s + ".")), None)


def is_known_key(recipe: str, key: str) -> bool:
    """Whether ``key`` (dotted) is a key of ``recipe``'s schema, a config group it selects, or
    lies under a free section."""
    schema = SCHEMAS[recipe]
    if key.startswith("discriminator.") and discriminator_kinds(recipe):
        return any(key in discriminator_specs(kind) for kind in discriminator_kinds(recipe))
    return key in schema or key in GROUPS.get(recipe, ()) or _free_section(key) is not None


def recipe_schema(recipe: str, data: Mapping, section_kind: str | None = None) -> dict[str, Spec]:
    """The schema of ``recipe`` for this config: :data:`SCHEMAS` plus the ``discriminator``
    section of the kind the config selected. ``section_kind``: the kind whose dataclass the
    composed section is (:func:`composed_section_kind`), when known; a ``kind`` that differs
    from it was changed by hand and is refused."""
    schema = SCHEMAS[recipe]
    kinds = discriminator_kinds(recipe)
    if not kinds:
        return schema
    section = data.get("discriminator")
    kind = section.get("kind") if isinstance(section, Mapping) else None
    if not isinstance(kind, str) or kind not in kinds:
        fail("discriminator.kind", "one of " + ", ".join(repr(k) for k in kinds)
             + " (select the kind with discriminator=<kind> or method=<method>, not discriminator.kind=)", kind)
    if section_kind is not None and section_kind != kind:
        raise ValueError(f"config: discriminator.kind={kind!r} but the section holds the {section_kind!r} "
                         f"discriminator's keys; select the kind with discriminator={kind} or method=<method>, "
                         "not discriminator.kind=")
    return {**schema, **discriminator_specs(kind)}


def composed_section_kind(cfg) -> str | None:
    """The kind whose dataclass a composed config's ``discriminator`` section is (Hydra keeps the
    type), or ``None`` for a plain mapping (e.g. a saved ``config.yaml``)."""
    if not isinstance(cfg, DictConfig) or "discriminator" not in cfg:
        return None
    section_type = OmegaConf.get_type(cfg, "discriminator")
    return next((k for k, c in DISCRIMINATOR_CONFIGS.items() if section_type is c), None)


def register_config_resolvers() -> None:
    """OmegaConf resolvers the recipes' yaml files use: ``${lower:...}`` (fm_policy_rl's run
    names)."""
    OmegaConf.register_new_resolver("lower", lambda value: str(value).lower(), replace=True)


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
        fail(key, "a bool, string, number or null", value)


def check_config(cfg, recipe: str) -> None:
    """Validate the whole config of ``recipe`` (``fmirl_ppo``, ``fmirl_sac``, ``bc``,
    ``fm_policy_rl``): every key known, typed and in range; raises ``ValueError("config: ...")``."""
    if recipe not in SCHEMAS:
        raise ValueError(f"check_config: unknown recipe {recipe!r}; expected one of {sorted(SCHEMAS)}")
    data: dict[str, Any]
    if isinstance(cfg, (DictConfig, ListConfig)):
        container = OmegaConf.to_container(cfg, resolve=True)
        if not isinstance(container, dict):
            raise ValueError(f"config: expected a mapping of sections, got {type(container).__name__}")
        data = {str(k): v for k, v in container.items()}
    else:
        data = dict(cfg)
    data.pop("hydra", None)
    schema = recipe_schema(recipe, data, composed_section_kind(cfg))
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
    """What no single key's type can say: relations between keys."""
    section = data.get("task")
    task: Mapping = section if isinstance(section, Mapping) else {}
    if data.get("protocol") == "paper" and "paper_protocol" not in task:
        raise ValueError(
            f"config: protocol=paper reads the task preset's `paper_protocol:` section (demo_episodes, and "
            f"optionally demos, demo_transitions, coverage, fraction), which task {task.get('name')!r} has none of; add it to the "
            "preset or use protocol=ours")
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
    minibatches_key = {"fmirl_ppo": "ppo.num_minibatches", "fm_policy_rl": "optim.num_minibatches"}.get(recipe)
    if minibatches_key is not None and _get(data, minibatches_key) > batch:
        raise ValueError(f"config: {minibatches_key} must not exceed collector.frames_per_batch "
                         f"({_get(data, minibatches_key)} > {batch})")
    if recipe not in ("fmirl_ppo", "fmirl_sac"):
        return
    kind = _get(data, "discriminator.kind")
    if kind != "fm" and _get(data, "fm.coeff") > 0:
        raise ValueError(f"config: fm.coeff > 0 needs the FM generator, but discriminator.kind is {kind!r}; "
                         f"use method={kind} (it sets fm.coeff=0) or set fm.coeff=0")
    if recipe == "fmirl_ppo" and _get(data, "update_order") == "paper" and kind == "airl":
        raise ValueError("config: update_order=paper updates the discriminator after PPO, but AIRL's loss needs the "
                         "log-probs of the policy that collected the batch; use update_order=authors with method=airl")
    check_generator_fitted(data)
