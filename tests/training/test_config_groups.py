"""The ``discriminator`` config group: one typed section per kind, selected by the method, with the
FM profile's values reaching the FM teacher only."""
from __future__ import annotations

import dataclasses

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from conftest import compose_recipe
from torchrl_fmirl.training import DISCRIMINATOR_CONFIGS
from torchrl_fmirl.training.config_schema import check_config

METHOD_KINDS = {"fmirl": "fm", "survival": "fm", "gail": "gail", "drail": "drail", "airl": "airl",
                "wail": "wail", "vail": "vail"}


def _section(cfg) -> dict:
    return OmegaConf.to_container(cfg.discriminator, resolve=True)


@pytest.mark.parametrize("recipe", ["fmirl_ppo", "fmirl_sac"])
@pytest.mark.parametrize("profile", ["fast", "paper", "reference_code"])
@pytest.mark.parametrize("method", sorted(METHOD_KINDS))
def test_each_method_gets_exactly_its_kinds_keys(recipe, profile, method):
    # catches a flat union coming back (keys of every kind in every section) and a method whose
    # yaml selects the wrong kind
    cfg = compose_recipe(f"method={method}", f"profile={profile}", "task=hopper", recipe=recipe)
    kind = METHOD_KINDS[method]
    assert set(_section(cfg)) == {f.name for f in dataclasses.fields(DISCRIMINATOR_CONFIGS[kind])}
    assert cfg.discriminator.kind == kind
    check_config(cfg, recipe)


def test_the_embedded_default_teacher_keeps_its_values():
    # the fast profile's FM teacher, as every measured FM-IRL row was run with; catches the profile's
    # values not reaching the fm section (discriminator_profile/fm_fast.yaml not selected)
    assert _section(compose_recipe()) == {
        "kind": "fm", "lr": 1e-3, "adam_betas": [0.9, 0.999], "batch_size": 256, "updates_per_batch": 16,
        "gp_coeff": 0.0, "normalize_observations": True, "normalize_actions": False, "hidden_dim": 128,
        "num_layers": 4, "num_samples": 1, "time_sampling": "antithetic", "time_grid_size": 100, "noise_scale": 0.5,
        "temperature": 1.0, "dim_reduction": "mean", "common_random_numbers": True, "fm_bc_coeff": 1.0,
        "fm_agent_coeff": 0.0, "pretrain_steps": 1000, "pretrain_batch_size": 512,
    }


@pytest.mark.parametrize("profile, hidden_dim, temperature, time_sampling",
                         [("paper", 128, 0.1, "stratified"), ("reference_code", 1024, 1.0, "antithetic")])
def test_the_profile_sets_the_fm_teacher_and_not_drail(profile, hidden_dim, temperature, time_sampling):
    fm = _section(compose_recipe(f"profile={profile}"))
    assert (fm["hidden_dim"], fm["temperature"], fm["time_sampling"]) == (hidden_dim, temperature, time_sampling)
    drail = _section(compose_recipe(f"profile={profile}", "method=drail"))
    fast_drail = _section(compose_recipe("method=drail"))
    shared = ("lr", "updates_per_batch")  # every kind's training follows the profile
    own = {k: v for k, v in drail.items() if k not in shared}
    assert own == {k: v for k, v in fast_drail.items() if k not in shared}
    assert (drail["noise_scale"], drail["temperature"], drail["dim_reduction"]) == (1.0, 1.0, "mean")


def test_wail_keeps_the_wgan_gp_settings_under_every_profile():
    for profile in ("fast", "paper", "reference_code"):
        d = _section(compose_recipe("method=wail", f"profile={profile}"))
        assert (d["adam_betas"], d["gp_coeff"]) == ([0.5, 0.9], 10.0)


def test_a_kinds_own_key_is_overridable_on_the_command_line():
    assert compose_recipe("method=vail", "discriminator.latent_dim=64").discriminator.latent_dim == 64
    assert compose_recipe("method=airl", "discriminator.state_only=true").discriminator.state_only is True
    assert compose_recipe("discriminator=gail", "fm.coeff=0").discriminator.kind == "gail"


def test_fm_policy_rl_has_the_fm_section_only():
    cfg = compose_recipe(recipe="fm_policy_rl")
    assert set(_section(cfg)) == {f.name for f in dataclasses.fields(DISCRIMINATOR_CONFIGS["fm"])}
    check_config(cfg, "fm_policy_rl")
    with pytest.raises(ConfigCompositionException, match="fm_bc_coeff"):  # its FM values do not fit GAIL's section
        compose_recipe("discriminator=gail", recipe="fm_policy_rl")


def test_each_recipe_has_only_its_students_section():
    # catches a flat union of student sections (a ppo section in the SAC recipe's config, unused there)
    ppo, sac = compose_recipe(), compose_recipe(recipe="fmirl_sac")
    assert "ppo" in ppo and "sac" not in ppo
    assert "sac" in sac and "ppo" not in sac
    assert compose_recipe("profile=reference_code").ppo.anneal_lr is True  # the profile's student values arrive
    assert compose_recipe("profile=reference_code", recipe="fmirl_sac").sac.lr == 3e-4
    check_config(sac, "fmirl_sac")
