"""One schema for the recipes' configs: every key with its type and its range.

``check_config(cfg, recipe)`` (the first thing each recipe does) walks the
resolved config and raises ``ValueError("config: <key> ...")`` for a key the schema does not
know, a value of the wrong type (``ppo.epochs=1.5``, ``ppo.lr=abc``), or a value out of range
(``threads=-1``, ``discriminator.temperature=inf``, ``ppo.hidden_sizes=[0]``,
``device=cuda:abc``, and above every numeric key's physical upper bound: ``seed=2**70``,
``threads=10000``, ``eval.episodes=1000000000``, ``discriminator.lr=1e30``; the bounds and their
reasons are in :mod:`~torchrl_fmirl.training.config_specs`), plus the cross-key checks no single
type can say (``collector.total_frames`` below one batch, ``sac.buffer_size`` below
``sac.batch_size``, a generated-pair draw larger than ``fm.pool_size``). Each error is one line
that names the key. The keys, their types and ranges are the fields of each recipe's config class
(the classes of :mod:`~torchrl_fmirl.training.recipe_configs`, one typed definition per key); the sections of
:data:`FREE_SECTIONS` (``env.knobs``) take any scalar values. ``is_known_key`` lets ``--resume`` check a run
directory's saved overrides against the same schema.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NoReturn

from omegaconf import DictConfig, ListConfig, OmegaConf

from torchrl_fmirl.training.components import check_generator_fitted
from torchrl_fmirl.training.config_specs import MAX_POOL, Spec, _one_line, fail
from torchrl_fmirl.training.discriminator_configs import DISCRIMINATOR_CONFIGS, discriminator_specs
from torchrl_fmirl.training.discriminator_kinds import REGULARIZER_KINDS
from torchrl_fmirl.training.recipe_configs import RECIPE_CONFIGS, free_sections, optional_keys, recipe_specs

__all__ = ["check_config", "is_known_key", "recipe_schema", "SCHEMAS", "FREE_SECTIONS", "GROUPS"]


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


SCHEMAS: dict[str, dict[str, Spec]] = {recipe: recipe_specs(recipe) for recipe in RECIPE_CONFIGS}
"""Each recipe's keys and their specs, from its config class (config_sections.py), but the
``discriminator`` section's (:func:`recipe_schema` adds the selected kind's)."""
# sections whose keys are free (task knobs): scalar values only (bool, str, int, finite float, null),
# not validated further; the task says which knobs it knows
FREE_SECTIONS: dict[str, tuple[str, ...]] = {recipe: free_sections(recipe) for recipe in RECIPE_CONFIGS}
# what the error says a free section must be when it is given a scalar (env.knobs=5)
FREE_SECTION_VALUES = {
    "env.knobs": "a mapping of task knob names to values, given as +env.knobs.noise_scale=1.5 or "
                 "'+env.knobs={noise_scale:1.5}' ({} for none)",
    "fm_a2c": "a mapping ({}: FM-A2C has no settings of its own)",
}
# keys a config may leave out (a user's own task preset's optional parts; docs/recipe.md, "Your own task")
OPTIONAL_KEYS: dict[str, frozenset[str]] = {recipe: frozenset(optional_keys(recipe)) for recipe in RECIPE_CONFIGS}
# config groups a command line (or a saved overrides.yaml) may select, per recipe
GROUPS = {
    "fmirl_ppo": ("task", "protocol", "profile", "scale", "method", "discriminator", "student"),
    "fmirl_sac": ("task", "protocol", "profile", "scale", "method", "discriminator", "student"),
    "bc": ("task", "protocol"),
    "fm_policy_rl": ("task", "protocol", "algo", "discriminator"),
}


def _free_section(recipe: str, key: str) -> str | None:
    return next((s for s in FREE_SECTIONS[recipe] if key == s or key.startswith(s + ".")), None)


def is_known_key(recipe: str, key: str) -> bool:
    """Whether ``key`` (dotted) is a key of ``recipe``'s schema, a config group it selects, or
    lies under a free section."""
    schema = SCHEMAS[recipe]
    if key.startswith("discriminator.") and discriminator_kinds(recipe):
        return any(key in discriminator_specs(kind) for kind in discriminator_kinds(recipe))
    return key in schema or key in GROUPS.get(recipe, ()) or _free_section(recipe, key) is not None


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
    # top-level keys first: an error in `seed` is reported as `seed`, not as the key interpolating it
    # (protocol=paper's demos.fraction_seed: ${seed})
    for key, value in sorted(_leaves(data), key=lambda leaf: "." in leaf[0]):
        section = _free_section(recipe, key)
        if section is not None:
            if isinstance(value, Mapping):
                continue
            if key == section:  # env.knobs=5: the section itself given a scalar (task_knobs needs a mapping)
                fail(key, FREE_SECTION_VALUES.get(key, "a mapping of name: value"), value)
            _check_free(key, value)
            continue
        spec = schema.get(key)
        if spec is None:
            _unknown_key(schema, data, key, value, recipe)
        spec.check(key, value)
        seen.add(key)
    missing = sorted(k for k in schema if k not in seen and k not in OPTIONAL_KEYS[recipe])
    if missing:
        raise ValueError(f"config: missing key(s) {missing} for recipes/{recipe}.py")
    _cross_checks(data, recipe)


def _unknown_key(schema: Mapping[str, Spec], data: Mapping, key: str, value, recipe: str) -> NoReturn:
    """The error for a leaf the schema has no spec for: a section given a scalar (``eval=5``), a
    scalar key given a mapping (``seed={a: 1}``), or a key the schema does not know."""
    subkeys = sorted(k[len(key) + 1:] for k in schema if k.startswith(key + "."))
    if subkeys:
        names = ", ".join(subkeys[:6]) + (", ..." if len(subkeys) > 6 else "")
        fail(key, f"a section (a mapping of {names})", value)
    parts = key.split(".")
    for i in range(1, len(parts)):
        parent = ".".join(parts[:i])
        if parent in schema:
            schema[parent].check(parent, _get(data, parent))
    kind = data.get("discriminator", {}).get("kind") if isinstance(data.get("discriminator"), Mapping) else None
    if key.startswith("discriminator.") and isinstance(kind, str) and kind in DISCRIMINATOR_CONFIGS:
        where = f"{DISCRIMINATOR_CONFIGS[kind].__name__}, torchrl_fmirl/training/discriminator_configs.py"
    else:
        where = f"{RECIPE_CONFIGS[recipe].__name__}, torchrl_fmirl/training/recipe_configs.py"
    raise ValueError(
        f"config: unknown key {key!r} (value {_one_line(repr(value))}); the schema of recipes/{recipe}.py "
        f"({where}) has no such key: add a field to its section's config class with its type and range "
        "(spec_field)")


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
            f"optionally demos, demo_transitions, coverage, fraction), which task {task.get('name')!r} has none "
            "of; add it to the preset or use protocol=ours")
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
    if recipe == "fmirl_sac":
        _sac_checks(data, total)
    _pool_checks(data, recipe, batch)
    kind = _get(data, "discriminator.kind")
    if kind not in REGULARIZER_KINDS and _get(data, "fm.coeff") > 0:
        raise ValueError(f"config: fm.coeff > 0 needs the FM generator, but discriminator.kind is {kind!r}; "
                         f"use method={kind} (it sets fm.coeff=0) or set fm.coeff=0")
    if recipe == "fmirl_ppo" and _get(data, "update_order") == "paper" and kind == "airl":
        raise ValueError("config: update_order=paper updates the discriminator after PPO, but AIRL's loss needs the "
                         "log-probs of the policy that collected the batch; use update_order=authors with method=airl")
    check_generator_fitted(data)


def _sac_checks(data: dict, total: int) -> None:
    """The SAC recipe updates once the buffer holds ``max(sac.batch_size, sac.init_random_frames)``
    transitions: a buffer or a run too small for that would never train the student."""
    batch, size = _get(data, "sac.batch_size"), _get(data, "sac.buffer_size")
    random_frames = _get(data, "sac.init_random_frames")
    if size < batch:
        raise ValueError(f"config: sac.buffer_size ({size}) is smaller than one SAC minibatch (sac.batch_size = "
                         f"{batch}): the buffer never holds a minibatch, so SAC would never update. Set "
                         "sac.buffer_size >= sac.batch_size.")
    if size < random_frames:
        raise ValueError(f"config: sac.init_random_frames ({random_frames}) exceeds sac.buffer_size ({size}): SAC "
                         "starts once the buffer holds that many transitions, which it never would. Set "
                         "sac.init_random_frames <= sac.buffer_size.")
    warmup = max(batch, random_frames)
    if total < warmup:
        which = "sac.batch_size" if batch >= random_frames else "sac.init_random_frames"
        raise ValueError(f"config: {which} ({warmup}) exceeds collector.total_frames ({total}): SAC starts updating "
                         f"once the buffer holds max(sac.batch_size, sac.init_random_frames) = {warmup} transitions, "
                         "so the run would end before the student's first update. Lower it or raise "
                         "collector.total_frames.")


def _pool_checks(data: dict, recipe: str, batch: int) -> None:
    """The FM regularizer's generated pairs (fm.coeff > 0): one draw (a PPO minibatch's
    ``fm.num_generated``, a SAC step's ``sac.batch_size``) of more pairs than the pool holds repeats
    pairs, and the pool that ``fm.pool_size`` implies (``epoch``: one epoch's draws; SAC's 0:
    ``sac.batch_size x 16``) is solved in one batched pass, so it is bounded like a number."""
    if _get(data, "fm.coeff") <= 0:  # no generator, no pool
        return
    pool = _get(data, "fm.pool_size")
    if recipe == "fmirl_sac":
        num, what, num_key = _get(data, "sac.batch_size"), "each SAC step", "sac.batch_size"
        drawn = f"sac.batch_size ({num})"
        if pool == 0:
            pool, implied = num * 16, f"fm.pool_size=0 makes the pool sac.batch_size x 16 = {num * 16} pairs"
        else:
            implied = None
    else:
        minibatches = _get(data, "ppo.num_minibatches")
        what, num_key = "each PPO minibatch", "fm.num_generated"
        if _get(data, "fm.num_generated") == "minibatch":
            num = max(1, batch // minibatches)
            drawn = (f"fm.num_generated=minibatch ({num} pairs: collector.frames_per_batch // "
                     f"ppo.num_minibatches = {batch} // {minibatches})")
        else:
            num = _get(data, "fm.num_generated")
            drawn = f"fm.num_generated ({num})"
        if pool == 0:  # a fresh solve of num pairs per minibatch: no pool
            if _get(data, "fm.pool_refresh") < 1:
                raise ValueError(f"config: fm.pool_refresh={_get(data, 'fm.pool_refresh')} renews part of a pool, but "
                                 "fm.pool_size=0 draws fresh pairs for every minibatch (no pool); set fm.pool_size "
                                 "(a number or epoch) or fm.pool_refresh=1")
            return
        if pool == "epoch":
            pool, implied = num * minibatches, (f"fm.pool_size=epoch makes the pool {num} x ppo.num_minibatches = "
                                                f"{num * minibatches} pairs")
        else:
            implied = None
    if implied is not None and pool > MAX_POOL:
        raise ValueError(f"config: {implied}, more than one batched ODE solve may hold (at most {MAX_POOL}); "
                         f"set fm.pool_size to a number <= {MAX_POOL}")
    if num > pool:
        raise ValueError(f"config: {drawn} exceeds fm.pool_size ({pool}): {what} would draw more generated pairs "
                         f"than the pool holds, repeating them; raise fm.pool_size or lower {num_key}")
