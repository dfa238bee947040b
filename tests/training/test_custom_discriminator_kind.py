"""A discriminator kind of the user's own, added with ``register_discriminator_kind``: selected by
``discriminator=<kind>`` in the recipes' configs, checked like the shipped kinds, built by
``components_from_config`` with its own keys routed to its network and its loss."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from hydra.core.config_store import ConfigStore

from conftest import compose_recipe
from torchrl_fmirl.modules.gail import GAILDiscriminator
from torchrl_fmirl.modules.wail import WAILDiscriminator
from torchrl_fmirl.objectives.discriminator_loss import AdversarialDiscriminatorLoss
from torchrl_fmirl.training import components, discriminator_configs, register_discriminator_kind
from torchrl_fmirl.training.config_schema import check_config
from torchrl_fmirl.training.config_specs import NONNEG, SIZES
from torchrl_fmirl.training.discriminator_configs import DiscriminatorConfig, spec_field

ROOT = Path(__file__).resolve().parents[2]


class TwinGAIL(GAILDiscriminator):
    """A GAIL subclass: the registered kind must be told from its base."""


class ScaledLoss(AdversarialDiscriminatorLoss):
    def __init__(self, discriminator, *, gp_coeff: float = 0.0, label_smoothing: float = 0.0):
        super().__init__(discriminator, gp_coeff=gp_coeff)
        self.label_smoothing = label_smoothing


@dataclass
class TwinGAILConfig(DiscriminatorConfig):
    kind: str = "twin_gail"
    hidden_sizes: list[int] = spec_field([16, 16], SIZES)
    label_smoothing: float = spec_field(0.1, NONNEG)


@pytest.fixture
def registered():
    """Register ``twin_gail`` for one test and put every registry back afterwards."""
    saved = (dict(components.DISCRIMINATORS), dict(components.LOSSES), dict(components.DEFAULT_REWARD_TYPES),
             dict(discriminator_configs.DISCRIMINATOR_CONFIGS), dict(components._REGISTERED_KEYS))
    register_discriminator_kind("twin_gail", TwinGAILConfig, TwinGAIL, ScaledLoss)
    yield "twin_gail"
    for registry, before in zip((components.DISCRIMINATORS, components.LOSSES, components.DEFAULT_REWARD_TYPES,
                                 discriminator_configs.DISCRIMINATOR_CONFIGS, components._REGISTERED_KEYS), saved):
        registry.clear()
        registry.update(before)
    for group in ("discriminator", "method"):
        ConfigStore.instance().repo[group].pop("twin_gail.yaml", None)


def test_a_registered_kind_is_selected_checked_and_built(registered):
    # catches the schema's kind list frozen at import (the kind refused) and its keys not reaching
    # the constructors
    cfg = compose_recipe("discriminator=twin_gail", "fm.coeff=0", "task=hopper", "discriminator.label_smoothing=0.2")
    check_config(cfg, "fmirl_ppo")
    parts = components.components_from_config(cfg, 11, 3)
    assert parts.kind == "twin_gail" and type(parts.discriminator) is TwinGAIL
    assert components.discriminator_kind(parts.discriminator) == "twin_gail"
    assert components.discriminator_kind(GAILDiscriminator(11, 3)) == "gail"  # the base keeps its kind
    assert components.discriminator_kind(WAILDiscriminator(11, 3)) == "wail"  # and its other subclasses theirs
    assert [m.out_features for m in parts.discriminator.modules() if isinstance(m, torch.nn.Linear)] == [16, 16, 1]
    assert type(parts.loss) is ScaledLoss and parts.loss.label_smoothing == 0.2
    assert not parts.generative


def test_method_runs_a_registered_kind_as_a_baseline(registered):
    cfg = compose_recipe("method=twin_gail", "task=hopper")
    check_config(cfg, "fmirl_ppo")
    assert (cfg.algorithm, cfg.reward.type, cfg.fm.coeff, cfg.discriminator.kind) == ("twin_gail", "gail", 0.0,
                                                                                     "twin_gail")


def test_a_registered_kinds_values_are_range_checked(registered):
    cfg = compose_recipe("discriminator=twin_gail", "fm.coeff=0", "discriminator.label_smoothing=-1")
    with pytest.raises(ValueError, match="discriminator.label_smoothing"):
        check_config(cfg, "fmirl_ppo")
    with pytest.raises(ValueError, match="fm.coeff > 0 needs the FM generator"):
        check_config(compose_recipe("discriminator=twin_gail"), "fmirl_ppo")


def test_registration_refuses_what_it_could_not_build(registered):
    class OtherGAIL(GAILDiscriminator):
        pass

    @dataclass
    class Stray(DiscriminatorConfig):
        kind: str = "stray"
        widths: list[int] = spec_field([8], SIZES)  # neither TwinGAIL's nor the loss's keyword

    @dataclass
    class Unchecked(DiscriminatorConfig):
        kind: str = "unchecked"
        hidden_sizes: list[int] = (8,)  # no spec

    @dataclass
    class BaseKeyUnchecked(DiscriminatorConfig):
        kind: str = "base_key_unchecked"
        gp_coeff: float = 10.0  # a shared key given a new default, without its spec

    @dataclass
    class Plain(DiscriminatorConfig):
        kind: str = "plain_gail"
        hidden_sizes: list[int] = spec_field([8], SIZES)

    with pytest.raises(ValueError, match="registered already"):
        register_discriminator_kind("twin_gail", TwinGAILConfig, TwinGAIL)
    with pytest.raises(ValueError, match="GAILDiscriminator is the 'gail' kind's network"):
        register_discriminator_kind("plain_gail", Plain, GAILDiscriminator)  # would take over gail and wail
    with pytest.raises(ValueError, match="BaseKeyUnchecked.gp_coeff has no spec"):
        register_discriminator_kind("base_key_unchecked", BaseKeyUnchecked, OtherGAIL)
    with pytest.raises(ValueError, match="Stray.widths is a parameter of neither"):
        register_discriminator_kind("stray", Stray, OtherGAIL)
    with pytest.raises(ValueError, match="Unchecked.hidden_sizes has no spec"):
        register_discriminator_kind("unchecked", Unchecked, OtherGAIL)
    with pytest.raises(ValueError, match="`kind` default is 'other'"):
        register_discriminator_kind("other", TwinGAILConfig, OtherGAIL)
    with pytest.raises(TypeError, match="discriminator must be a subclass of StateActionDiscriminator"):
        register_discriminator_kind("plain", Unchecked, dict)
    assert "stray" not in components.DISCRIMINATORS and "stray" not in discriminator_configs.DISCRIMINATOR_CONFIGS


@pytest.mark.slow
def test_the_recipe_trains_a_registered_kind(tmp_path):
    """The documented way: a script registers the kind, then runs the recipe's command."""
    script = tmp_path / "my_recipe.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path[:0] = [{str(Path(__file__).parent)!r}, {str(Path(__file__).parents[1])!r}]  # this file, conftest
        from test_custom_discriminator_kind import TwinGAIL, TwinGAILConfig, ScaledLoss
        from torchrl_fmirl.training import register_discriminator_kind
        register_discriminator_kind("twin_gail", TwinGAILConfig, TwinGAIL, ScaledLoss)
        from torchrl_fmirl.recipes.fmirl_ppo import cli
        cli()
    """))
    run_dir = tmp_path / "run"
    args = ["method=twin_gail",
            "task=pointmaze", "collector.total_frames=512", "collector.frames_per_batch=256", "env.num_envs=2",
            "ppo.epochs=1", "ppo.num_minibatches=4", "ppo.hidden_sizes=[32,32]", "discriminator.batch_size=64",
            "eval.episodes=1", "eval.final_episodes=1", "logger.backend=csv", f"hydra.run.dir={run_dir}"]
    proc = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (run_dir / "metrics.json").is_file()
    assert "kind: twin_gail" in (run_dir / "hydra" / "config.yaml").read_text()
