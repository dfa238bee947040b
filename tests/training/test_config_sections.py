"""One typed definition per key: every key of every recipe's config is a field of a config
section (``config_sections.py``, ``fmirl_configs.py``, ``baseline_configs.py``,
``discriminator_configs.py``) with its spec, its ``--resume`` flag and a docstring, and what
``check_config`` and ``--resume`` apply is read from those fields."""
from __future__ import annotations

import ast
import dataclasses
import inspect
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from conftest import compose_recipe
from torchrl_fmirl.training import baseline_configs, config_sections, discriminator_configs, fmirl_configs
from torchrl_fmirl.training.config_schema import SCHEMAS, check_config
from torchrl_fmirl.training.config_specs import Spec
from torchrl_fmirl.training.recipe_configs import RECIPE_CONFIGS, optional_keys, resume_mutable_keys
from torchrl_fmirl.training.resume import settings_changes

SECTION_MODULES = (config_sections, fmirl_configs, baseline_configs, discriminator_configs)


def _config_classes():
    for module in SECTION_MODULES:
        for _, cls in inspect.getmembers(module, dataclasses.is_dataclass):
            if cls.__module__ == module.__name__:
                yield module, cls


def _documented_fields(module) -> dict[str, set[str]]:
    """``{class name: names of its fields followed by a docstring}`` read from the source."""
    tree = ast.parse(Path(module.__file__).read_text())
    out: dict[str, set[str]] = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            documented = set()
            for stmt, following in zip(node.body, node.body[1:] + [None]):
                if (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)
                        and isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                        and isinstance(following.value.value, str)):
                    documented.add(stmt.target.id)
            out[node.name] = documented
    return out


def test_every_field_has_a_spec_a_resume_flag_and_a_docstring():
    """Catches a key added to a section without its range check (check_config would have nothing to
    apply), without its ``--resume`` contract, or without a word of what it is."""
    problems = []
    for module, cls in _config_classes():
        documented = _documented_fields(module)
        own = set(cls.__dict__.get("__annotations__", {}))  # fields this class declares or overrides
        for f in dataclasses.fields(cls):
            if f.name not in own or f.name == "kind":
                continue
            if "section" in f.metadata:  # a nested section: its own class is checked
                if f.metadata["free"] and f.name not in documented.get(cls.__name__, ()):
                    problems.append(f"{cls.__name__}.{f.name}: free section without a docstring")
                continue
            if not isinstance(f.metadata.get("spec"), Spec):
                problems.append(f"{cls.__name__}.{f.name}: no spec")
            if not isinstance(f.metadata.get("resume_mutable"), bool):
                problems.append(f"{cls.__name__}.{f.name}: no resume_mutable flag")
            if f.name not in documented.get(cls.__name__, ()):
                problems.append(f"{cls.__name__}.{f.name}: no docstring")
    assert not problems, problems


def test_section_defaults_come_from_the_yaml():
    """Catches a default written in a class as well as in the YAML (two definitions that can
    drift): every recipe section's leaf field is MISSING. (The discriminator kinds are Hydra's
    group options, whose values are their classes' defaults.)"""
    written = []
    for module, cls in _config_classes():
        if module is discriminator_configs:
            continue
        for f in dataclasses.fields(cls):
            if "section" not in f.metadata and f.default != "???":
                written.append(f"{cls.__name__}.{f.name} = {f.default!r}")
    assert not written, written


@pytest.mark.parametrize("recipe", sorted(RECIPE_CONFIGS))
def test_composed_default_config_has_every_required_key_and_no_other(compose, recipe):
    """The recipe's YAML and its class agree: check_config passes on the composed default, and
    every non-optional key of the class is in it (a field without a YAML value would be reported
    as missing; a YAML key without a field as unknown)."""
    cfg = compose(recipe=recipe)
    check_config(cfg, recipe)
    leaves = set()

    def walk(node, prefix=""):
        for k, v in node.items():
            if isinstance(v, dict) and v and f"{prefix}{k}" not in ("env.knobs",):
                walk(v, f"{prefix}{k}.")
            else:
                leaves.add(f"{prefix}{k}")

    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    walk(data)
    required = set(SCHEMAS[recipe]) - set(optional_keys(recipe))
    assert required <= leaves, sorted(required - leaves)


def test_resume_mutable_keys_are_the_flagged_fields():
    """Catches a hand-kept list drifting from the fields: the keys ``--resume`` applies are
    exactly the fields flagged ``resume_mutable`` (learning rates, budgets, intervals, where the
    run goes on), and what a resumed run may not change stays out."""
    flagged = {key for recipe in RECIPE_CONFIGS for key, f, _, free in
               config_sections.walk_keys(RECIPE_CONFIGS[recipe], "") if not free and f.metadata["resume_mutable"]}
    flagged |= {"discriminator." + f.name for cls in discriminator_configs.DISCRIMINATOR_CONFIGS.values()
                for f in dataclasses.fields(cls) if f.metadata.get("resume_mutable")}
    mutable = resume_mutable_keys()
    assert set(mutable) == flagged
    for key in ("ppo.lr", "sac.lr", "optim.lr", "discriminator.lr", "collector.total_frames", "train.steps",
                "eval.interval_steps", "threads", "device", "logger.backend"):
        assert key in mutable, key
    for key in ("seed", "ppo.gamma", "fm.coeff", "discriminator.temperature", "task.name", "sac.batch_size"):
        assert key not in mutable, key


def test_settings_changes_leaves_out_the_flagged_keys():
    """A resumed run's record of changed settings follows the flag: ``ppo.lr`` may change,
    ``ppo.gamma`` is reported."""
    before = {"ppo": {"lr": 1e-4, "gamma": 0.99}}
    after = {"ppo": {"lr": 3e-4, "gamma": 0.9}}
    assert settings_changes(before, after) == ["ppo.gamma: 0.99 -> 0.9"]


def test_unknown_key_error_names_the_config_class():
    """The error says where a key would be defined."""
    cfg = compose_recipe("+ppo.dropout=0.1")
    with pytest.raises(ValueError, match=r"unknown key 'ppo.dropout'.*FMIRLPPOConfig"):
        check_config(cfg, "fmirl_ppo")


def test_speed_section_is_typed():
    """``speed`` is no longer a free section: a switch given a wrong type, or a switch no recipe
    reads, is refused naming the key."""
    with pytest.raises(ValueError, match="config: speed.fused_ppo must be true or false"):
        check_config(compose_recipe("speed.fused_ppo=3"), "fmirl_ppo")
    with pytest.raises(ValueError, match="unknown key 'speed.fused_pop'"):
        check_config(compose_recipe("+speed.fused_pop=true"), "fmirl_ppo")
    with pytest.raises(ValueError, match="config: speed.compile_bc must be true or false or one of 'auto'"):
        check_config(compose_recipe("speed.compile_bc=sometimes", recipe="bc"), "bc")
