"""Each recipe's config class (:data:`RECIPE_CONFIGS`), and what is read off their fields: the
specs :func:`~torchrl_fmirl.training.config_schema.check_config` applies, the keys a config may
leave out, the free sections, and :func:`resume_mutable_keys`, the keys ``--resume`` may change (the
fields flagged ``resume_mutable``, of every recipe and discriminator kind).

The classes are the schema :func:`~torchrl_fmirl.training.config_schema.check_config` reads, not
Hydra structured configs under the YAMLs: a structured merge would give every optional key a
``???`` value (changing the composed configs, and the results' settings fingerprints with them)
and replace the one-line ``config: <key> ...`` errors with OmegaConf's. The ``discriminator``
group is the exception: one kind's keys differ from another's, and Hydra's typed merge is what
refuses ``method=gail discriminator.temperature=1``.

Examples:
    >>> from torchrl_fmirl.training.recipe_configs import recipe_specs, resume_mutable_keys
    >>> recipe_specs("fmirl_ppo")["fm.solver"].describe()
    "one of 'euler', 'midpoint'"
    >>> "ppo.lr" in resume_mutable_keys(), "ppo.gamma" in resume_mutable_keys()
    (True, False)
"""
from __future__ import annotations

from dataclasses import fields

from torchrl_fmirl.training.baseline_configs import BCConfig, FMPolicyRLConfig
from torchrl_fmirl.training.config_sections import section_specs, walk_keys
from torchrl_fmirl.training.config_specs import Spec
from torchrl_fmirl.training.discriminator_configs import DISCRIMINATOR_CONFIGS
from torchrl_fmirl.training.fmirl_configs import FMIRLPPOConfig, FMIRLSACConfig

__all__ = ["RECIPE_CONFIGS", "recipe_specs", "optional_keys", "free_sections",
           "resume_mutable_keys"]

RECIPE_CONFIGS: dict[str, type] = {
    "fmirl_ppo": FMIRLPPOConfig, "fmirl_sac": FMIRLSACConfig, "bc": BCConfig, "fm_policy_rl": FMPolicyRLConfig,
}
"""Each recipe's config class."""



def recipe_specs(recipe: str) -> dict[str, Spec]:
    """The specs of every key of ``recipe`` but its ``discriminator`` section."""
    return section_specs(RECIPE_CONFIGS[recipe])


def optional_keys(recipe: str) -> tuple[str, ...]:
    """The keys of ``recipe`` a config may leave out (a user's own task preset's optional parts)."""
    return tuple(key for key, _, optional, free in walk_keys(RECIPE_CONFIGS[recipe], "") if optional and not free)


def free_sections(recipe: str) -> tuple[str, ...]:
    """The sections of ``recipe`` that take any scalar values (``env.knobs``)."""
    return tuple(key for key, _, _, free in walk_keys(RECIPE_CONFIGS[recipe], "") if free)


def resume_mutable_keys() -> tuple[str, ...]:
    """The keys ``--resume <run dir> key=value`` applies, of any recipe or discriminator kind (a kind
    registered later included): where and how the run goes on (its budget, intervals, learning
    rates, threads, device, logger). Any other key given with ``--resume`` is refused, because the
    checkpoint (weights, loss-module buffers, RNG) would silently win over it."""
    keys: dict[str, None] = {}
    for cls in RECIPE_CONFIGS.values():
        for key, f, _, free in walk_keys(cls, ""):
            if not free and f.metadata.get("resume_mutable"):
                keys[key] = None
    for cls in DISCRIMINATOR_CONFIGS.values():
        for f in fields(cls):
            if f.metadata.get("resume_mutable"):
                keys["discriminator." + f.name] = None
    return tuple(keys)

