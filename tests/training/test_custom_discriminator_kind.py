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
from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator
from torchrl_fmirl.modules.gail import GAILDiscriminator
from torchrl_fmirl.modules.wail import WAILDiscriminator
from torchrl_fmirl.objectives.discriminator_loss import AdversarialDiscriminatorLoss, FlowMatchingDiscriminatorLoss
from torchrl_fmirl.training import components, discriminator_configs, discriminator_kinds, register_discriminator_kind
from torchrl_fmirl.training.config_schema import check_config
from torchrl_fmirl.training.config_specs import NONNEG, SIZES
from torchrl_fmirl.training.discriminator_configs import DiscriminatorConfig, FMDiscriminatorConfig, spec_field
from torchrl_fmirl.training.discriminator_kinds import ConfigKey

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


class SlimFM(FlowMatchingDiscriminator):
    """A generative kind of the user's own."""


@dataclass
class SlimFMConfig(FMDiscriminatorConfig):
    kind: str = "slim_fm"


@pytest.fixture
def restore_kinds():
    """Put the registry of kinds and Hydra's ConfigStore back after the test."""
    saved = dict(discriminator_kinds._RECORDS)
    yield
    added = set(discriminator_kinds._RECORDS) - set(saved)
    discriminator_kinds._RECORDS.clear()
    discriminator_kinds._RECORDS.update(saved)
    for group in ("discriminator", "method"):
        for kind in added:
            ConfigStore.instance().repo.get(group, {}).pop(f"{kind}.yaml", None)


@pytest.fixture
def registered(restore_kinds):
    """Register ``twin_gail`` for one test."""
    register_discriminator_kind("twin_gail", TwinGAILConfig, TwinGAIL, ScaledLoss)
    return "twin_gail"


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


def test_a_registered_kind_is_in_every_derived_view(registered):
    # catches a per-kind table kept beside the registry (filled by the shipped kinds only)
    record = discriminator_kinds.DISCRIMINATOR_KINDS["twin_gail"]
    assert (record.config, record.network, record.loss, record.reward_type, record.generative) == (
        TwinGAILConfig, TwinGAIL, ScaledLoss, "gail", False)
    assert [k.keyword for k in record.network_keys] == ["normalize_observations", "normalize_actions", "hidden_sizes"]
    assert [k.keyword for k in record.loss_keys] == ["gp_coeff", "label_smoothing"]
    assert components.DISCRIMINATORS["twin_gail"] is TwinGAIL and components.LOSSES["twin_gail"] is ScaledLoss
    assert components.DEFAULT_REWARD_TYPES["twin_gail"] == "gail"
    assert "twin_gail" in components.KINDS and "twin_gail" not in components.GENERATIVE_KINDS
    assert discriminator_configs.DISCRIMINATOR_CONFIGS["twin_gail"] is TwinGAILConfig
    assert list(discriminator_configs.DISCRIMINATOR_CONFIGS)[-1] == "twin_gail"
    assert "discriminator.label_smoothing" in discriminator_configs.discriminator_specs("twin_gail")
    repo = ConfigStore.instance().repo
    assert "twin_gail.yaml" in repo["method"]
    del repo["discriminator"]["twin_gail.yaml"]
    discriminator_configs.register_discriminator_configs()  # every registered kind's dataclass, not the shipped only
    assert "twin_gail.yaml" in repo["discriminator"]
    with pytest.raises(TypeError):
        components.DISCRIMINATORS["twin_gail"] = GAILDiscriminator


def test_a_generative_kind_with_its_keys_given(restore_kinds):
    # catches the explicit keys (a rename, the reward section's S) not reaching the constructors, and a
    # registered generative kind built as a non-generative one (no Monte Carlo S in its reward)
    register_discriminator_kind(
        "slim_fm", SlimFMConfig, SlimFM, FlowMatchingDiscriminatorLoss, reward_type="airl", generative=True,
        network_keys=["hidden_dim", ConfigKey("num_samples", section="reward"),
                      ConfigKey("fm_num_steps", "time_grid_size", convert=int)],
        loss_keys=["fm_bc_coeff"], method=False)
    assert "slim_fm" in components.GENERATIVE_KINDS
    assert "slim_fm.yaml" not in ConfigStore.instance().repo.get("method", {})  # method=False
    cfg = {"discriminator": {"kind": "slim_fm", "hidden_dim": 16, "time_grid_size": 7.0, "fm_bc_coeff": 2.0},
           "reward": {"type": "airl", "num_samples": 3, "offset": 0.0}}
    parts = components.components_from_config(cfg, 4, 2)
    assert type(parts.discriminator) is SlimFM and parts.generative
    assert (parts.discriminator.fm_num_steps, parts.discriminator.num_samples) == (7, 3)
    assert parts.loss.fm_bc_coeff == 2.0 and parts.reward_transform.num_samples == 3
    assert parts.discriminator.noise_scale == 1.0  # not among its keys: the network's own default


def test_a_registered_kind_flagged_as_the_regularizers_generator_takes_fm_coeff(restore_kinds):
    # catches the schema's and the fitted-generator check's fm-only tests ignoring the record's flag
    register_discriminator_kind(
        "slim_fm", SlimFMConfig, SlimFM, FlowMatchingDiscriminatorLoss, reward_type="airl", generative=True,
        network_keys=["hidden_dim"], loss_keys=["fm_bc_coeff"], regularizer_generator=True)
    assert "slim_fm" in components.REGULARIZER_KINDS
    check_config(compose_recipe("discriminator=slim_fm", "fm.coeff=2", "discriminator.fm_bc_coeff=1"), "fmirl_ppo")
    with pytest.raises(ValueError, match="nothing fits that generator"):
        check_config(compose_recipe("discriminator=slim_fm", "fm.coeff=2", "discriminator.fm_bc_coeff=0",
                                    "discriminator.pretrain_steps=0"), "fmirl_ppo")
    with pytest.raises(ValueError, match="regularizer_generator=True needs generative=True"):
        register_discriminator_kind("twin_gail", TwinGAILConfig, TwinGAIL, ScaledLoss, regularizer_generator=True)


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
    with pytest.raises(ValueError, match="'widths' is not a parameter of OtherGAIL"):
        register_discriminator_kind("plain_gail", Plain, OtherGAIL, network_keys=["widths"])
    with pytest.raises(ValueError, match="Plain has no field 'sizes'"):
        register_discriminator_kind("plain_gail", Plain, OtherGAIL, network_keys=[ConfigKey("hidden_sizes", "sizes")])
    with pytest.raises(ValueError, match="'normalize_actions' is given twice"):
        register_discriminator_kind("plain_gail", Plain, OtherGAIL, network_keys=["normalize_actions"])
    with pytest.raises(ValueError, match="a generative kind's network is a FlowMatchingDiscriminator"):
        register_discriminator_kind("plain_gail", Plain, OtherGAIL, generative=True)
    with pytest.raises(ValueError, match="reward_type must be one of"):
        register_discriminator_kind("plain_gail", Plain, OtherGAIL, reward_type="bogus")
    assert "stray" not in components.DISCRIMINATORS and "stray" not in discriminator_configs.DISCRIMINATOR_CONFIGS
    assert "plain_gail" not in discriminator_kinds.DISCRIMINATOR_KINDS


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
