"""The shipped discriminator kinds as their registry records build them: from each method's composed
config, every network and loss constructor receives the arguments its config section means (the
renames, the reward's ``S``, AIRL's discount and the conversions included), and each record holds
the kind's classes, reward and generative flag."""
from __future__ import annotations

import functools

import pytest

from conftest import METHOD_KINDS, compose_recipe
from torchrl_fmirl import modules, objectives
from torchrl_fmirl.training.components import components_from_config, config_options, make_reward_transform
from torchrl_fmirl.training.discriminator_kinds import DISCRIMINATOR_KINDS

# kind: network, loss, default reward type, generative
SHIPPED = {
    "fm": (modules.FlowMatchingDiscriminator, objectives.FlowMatchingDiscriminatorLoss, "airl", True),
    "drail": (modules.DRAILDiscriminator, objectives.FlowMatchingDiscriminatorLoss, "airl", True),
    "gail": (modules.GAILDiscriminator, objectives.AdversarialDiscriminatorLoss, "gail", False),
    "wail": (modules.WAILDiscriminator, objectives.WAILDiscriminatorLoss, "wail", False),
    "airl": (modules.AIRLDiscriminator, objectives.AIRLDiscriminatorLoss, "airl", False),
    "vail": (modules.VAILDiscriminator, objectives.VAILDiscriminatorLoss, "gail", False),
}


def _generative(d, r, gamma):
    network = {"hidden_dim": d.hidden_dim, "num_layers": d.num_layers, "num_samples": r.num_samples,
               "time_sampling": d.time_sampling, "noise_scale": d.noise_scale, "temperature": d.temperature,
               "common_random_numbers": d.common_random_numbers, "fm_num_steps": d.time_grid_size,
               "dim_reduction": d.dim_reduction}
    return network, {"num_samples": d.num_samples, "fm_bc_coeff": d.fm_bc_coeff, "fm_agent_coeff": d.fm_agent_coeff}


def _mlp(d, r, gamma):
    return {"hidden_sizes": tuple(d.hidden_sizes)}, {}


def _airl(d, r, gamma):
    shaping = None if d.shaping_hidden_sizes is None else tuple(d.shaping_hidden_sizes)
    return {**_mlp(d, r, gamma)[0], "gamma": gamma, "state_only": d.state_only, "shaping_hidden_sizes": shaping}, {}


def _vail(d, r, gamma):
    return ({**_mlp(d, r, gamma)[0], "latent_dim": d.latent_dim, "beta_init": d.beta_init},
            {"information_constraint": d.information_constraint, "beta_lr": d.beta_lr})


# each kind's own constructor keywords, from its section `d`, the reward section `r` and the discount
OWN_KEYWORDS = {"fm": _generative, "drail": _generative, "gail": _mlp, "wail": _mlp, "airl": _airl, "vail": _vail}


def expected_keywords(cfg, gamma) -> tuple[dict, dict]:
    d = cfg.discriminator
    network, loss = OWN_KEYWORDS[d.kind](d, cfg.reward, gamma)
    return ({"normalize_observations": d.normalize_observations, "normalize_actions": d.normalize_actions, **network},
            {"gp_coeff": d.gp_coeff, **loss})


def typed(kwargs: dict) -> dict:
    return {k: (type(v), v) for k, v in kwargs.items()}


@pytest.fixture
def constructor_calls(monkeypatch):
    """``watch(cls, role)``: record the keywords of the first ``cls(...)`` call (the builder's, not
    a base class's ``super().__init__``) in ``calls[role]``."""
    calls: dict[str, dict] = {}

    def watch(cls, role):
        init = cls.__init__

        @functools.wraps(init)  # the builders read the accepted options off the signature
        def recording(self, *args, **kwargs):
            calls.setdefault(role, kwargs)
            init(self, *args, **kwargs)

        monkeypatch.setattr(cls, "__init__", recording)

    return calls, watch


def test_the_shipped_kinds_records():
    assert list(DISCRIMINATOR_KINDS)[:len(SHIPPED)] == ["fm", "drail", "gail", "wail", "airl", "vail"]
    for kind, (network, loss, reward_type, generative) in SHIPPED.items():
        record = DISCRIMINATOR_KINDS[kind]
        assert (record.name, record.network, record.loss, record.reward_type, record.generative) == (
            kind, network, loss, reward_type, generative)
        assert record.config().kind == kind
    # the one kind whose generator the FM regularizer imitates (fm.coeff > 0 refused for every other)
    assert [k for k, r in DISCRIMINATOR_KINDS.items() if r.regularizer_generator] == ["fm"]


@pytest.mark.parametrize("recipe, method, profile", [
    *[("fmirl_ppo", m, p) for m in ("fmirl", "drail", "gail", "wail", "airl", "vail") for p in ("fast", "paper")],
    ("fmirl_ppo", "survival", "reference_code"), ("fmirl_sac", "airl", "fast"), ("fmirl_sac", "fmirl", "paper"),
])
def test_each_shipped_kind_is_built_with_its_configs_arguments(constructor_calls, recipe, method, profile):
    # catches a record whose keys drop, rename or convert a value differently from what the section means
    calls, watch = constructor_calls
    cfg = compose_recipe(f"method={method}", f"profile={profile}", "task=hopper", recipe=recipe)
    kind = METHOD_KINDS[method]
    network, loss, reward_type, generative = SHIPPED[kind]
    watch(network, "network")
    watch(loss, "loss")
    gamma = cfg.sac.gamma if recipe == "fmirl_sac" else None
    parts = components_from_config(cfg, 11, 3, gamma=gamma)
    want_network, want_loss = expected_keywords(cfg, cfg.ppo.gamma if gamma is None else gamma)
    assert typed(calls["network"]) == typed(want_network)
    assert typed(calls["loss"]) == typed(want_loss)
    assert (parts.kind, type(parts.discriminator), type(parts.loss), parts.generative) == (
        kind, network, loss, generative)
    assert parts.reward_transform.reward_type == cfg.reward.type
    assert parts.reward_transform.num_samples == (cfg.reward.num_samples if generative else None)
    assert make_reward_transform(parts.discriminator).reward_type == reward_type  # the kind's default


@pytest.mark.parametrize("section, network, loss", [
    ({"kind": "drail", "time_grid_size": 50.0, "gp_coeff": 1}, {"fm_num_steps": 50}, {"gp_coeff": 1.0}),
    ({"kind": "gail", "hidden_sizes": [8, 9.0]}, {"hidden_sizes": (8, 9)}, {}),
    ({"kind": "airl", "state_only": 1, "shaping_hidden_sizes": [4]},
     {"gamma": 1.0, "state_only": True, "shaping_hidden_sizes": (4,)}, {}),
    ({"kind": "vail", "latent_dim": 16.0, "beta_init": 1, "information_constraint": 1, "beta_lr": 0},
     {"latent_dim": 16, "beta_init": 1.0}, {"information_constraint": 1.0, "beta_lr": 0.0}),
])
def test_a_plain_sections_values_are_converted_as_the_constructors_take_them(section, network, loss):
    # a config read back from a saved config.yaml or given as dicts has loose types; the records' conversions
    # give the constructors what the composed configs would
    cfg = {"discriminator": section, "reward": {"type": "airl", "num_samples": 2, "offset": 0}, "ppo": {"gamma": 1}}
    opts = config_options(cfg)
    assert typed({k: opts["discriminator"][k] for k in network}) == typed(network)
    assert typed({k: opts["loss"][k] for k in loss}) == typed(loss)
