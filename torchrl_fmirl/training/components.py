"""One entry point for every discriminator kind (fm | gail | drail | airl | wail | vail, or one
registered): the discriminator, its loss, its reward transform, and the mapping from the recipe's
config. What differs per kind is read off its record
(:mod:`~torchrl_fmirl.training.discriminator_kinds`), so the code here is the same for all.

It lives in ``training`` (the config-aware layer) because it ties together ``modules`` (the
discriminators), ``objectives`` (their losses) and ``transforms`` (the reward): ``modules`` may import neither
of the other two, and ``objectives`` and ``transforms`` not each other (the import-linter
contracts in pyproject.toml).

    from torchrl_fmirl.training.components import components_from_config, discriminator_input
    parts = components_from_config(cfg, obs_dim, act_dim)      # cfg: recipes/config/fmirl_ppo.yaml
    parts.discriminator.fit_normalization(demos["observation"], demos["action"])
    out = parts.loss(discriminator_input(parts.loss, expert, agent, policy=actor, observation_transform=norm))
    batch = parts.reward_transform(batch)                      # writes ("next", "reward")
"""
from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.objectives.adversarial_baselines import AIRLDiscriminatorLoss
from torchrl_fmirl.objectives.discriminator_loss import AdversarialDiscriminatorLoss
from torchrl_fmirl.training.discriminator_kinds import (  # noqa: F401  (the tables, importable from here too)
    DEFAULT_REWARD_TYPES,
    DISCRIMINATOR_KINDS,
    DISCRIMINATORS,
    GENERATIVE_KINDS,
    KINDS,
    LOSSES,
    REGULARIZER_KINDS,
    ConfigKey,
    discriminator_kind,
    kind_record,
    register_discriminator_kind,
)
from torchrl_fmirl.transforms.fm_reward import FMRewardTransform, RewardType


class DiscriminatorComponents(NamedTuple):
    """What :func:`components_from_config` builds; the three share one live discriminator."""

    kind: str
    discriminator: StateActionDiscriminator
    loss: AdversarialDiscriminatorLoss
    reward_transform: FMRewardTransform

    @property
    def generative(self) -> bool:
        """``fm``/``drail`` (a generative kind): has ``fm_loss`` (teacher pre-training) and a Monte
        Carlo estimate."""
        return DISCRIMINATOR_KINDS[self.kind].generative


def _keyword_names(*functions: Callable) -> set[str]:
    names = set()
    for fn in functions:
        for p in inspect.signature(fn).parameters.values():
            if p.kind is p.KEYWORD_ONLY or (p.kind is p.POSITIONAL_OR_KEYWORD and p.default is not p.empty):
                names.add(p.name)
    return names


def _check_options(what: str, options: Mapping[str, Any], accepted: set[str]) -> None:
    unknown = set(options) - accepted
    if unknown:
        raise ValueError(f"{what}: unknown options {sorted(unknown)}; accepted: {sorted(accepted)}.")


def make_discriminator(kind: str, observation_dim: int, action_dim: int, **options) -> StateActionDiscriminator:
    """The discriminator of ``kind`` with the given constructor ``options``.

    Every kind takes ``normalize_observations``, ``normalize_actions``, ``action_low``,
    ``action_high``; besides (see each class):

    - ``fm`` (:class:`FlowMatchingDiscriminator`) and ``drail`` (:class:`DRAILDiscriminator`):
      ``hidden_dim``, ``num_layers``, ``num_samples`` (the reward's ``S``), ``time_sampling``,
      ``jitter``, ``noise_scale``, ``temperature``, ``common_random_numbers``, ``fm_num_steps``,
      ``max_chunk_rows``.
    - ``gail`` (:class:`GAILDiscriminator`), ``wail`` (:class:`WAILDiscriminator`):
      ``hidden_sizes``, ``activation``.
    - ``airl`` (:class:`AIRLDiscriminator`): ``gamma`` (pass the RL discount, ``ppo.gamma``),
      ``state_only``, ``hidden_sizes`` (``g``), ``shaping_hidden_sizes`` (``h``), ``activation``.
    - ``vail`` (:class:`VAILDiscriminator`): ``latent_dim``, ``hidden_sizes`` (encoder),
      ``head_hidden_sizes``, ``beta_init``, ``activation``.

    Unknown options raise a ``ValueError`` naming the accepted ones.

    Examples:
        >>> from torchrl_fmirl import make_discriminator
        >>> type(make_discriminator("fm", 4, 2, hidden_dim=32, num_layers=2)).__name__
        'FlowMatchingDiscriminator'
        >>> type(make_discriminator("gail", 4, 2, hidden_sizes=(32,))).__name__
        'GAILDiscriminator'
    """
    cls = kind_record(kind).network
    _check_options(f"make_discriminator({kind!r})", options,
                   _keyword_names(cls.__init__, StateActionDiscriminator.__init__) - {"observation_dim", "action_dim"})
    return cls(observation_dim, action_dim, **options)


def make_discriminator_loss(discriminator: StateActionDiscriminator, **options) -> AdversarialDiscriminatorLoss:
    """The training loss of ``discriminator`` (its kind from its class); all write
    ``loss_discriminator`` (+ ``loss_*`` terms: sum every ``loss_*`` entry to train).

    - ``fm``/``drail``: :class:`FlowMatchingDiscriminatorLoss` (BCE), options ``num_samples``,
      ``fm_bc_coeff``, ``fm_agent_coeff``, ``gp_coeff``.
    - ``gail``: :class:`AdversarialDiscriminatorLoss` (BCE), ``gp_coeff``.
    - ``airl``: :class:`AIRLDiscriminatorLoss` (BCE on ``f − log π``), ``gp_coeff``. Its input
      needs, per side, ``("next", "observation")``, ``("next", "terminated")`` and
      ``action_log_prob`` (the current policy's log-prob; for the expert side compute it
      with :func:`policy_log_prob`, or build the input with :func:`discriminator_input`).
    - ``wail``: :class:`WAILDiscriminatorLoss` (critic loss ``E_agent f − E_expert f`` + λ GP,
      ``loss_gradient_penalty``), ``gp_coeff`` (default 10).
    - ``vail``: :class:`VAILDiscriminatorLoss` (BCE + ``loss_bottleneck``; updates the
      discriminator's ``beta`` buffer in each training-mode forward), ``information_constraint``,
      ``beta_lr``, ``update_beta``, ``gp_coeff``.

    Examples:
        >>> from torchrl_fmirl import make_discriminator, make_discriminator_loss
        >>> disc = make_discriminator("fm", 4, 2, hidden_dim=32, num_layers=2)
        >>> type(make_discriminator_loss(disc, fm_bc_coeff=1.0)).__name__
        'FlowMatchingDiscriminatorLoss'
    """
    kind = discriminator_kind(discriminator)
    cls = kind_record(kind).loss
    _check_options(f"make_discriminator_loss({kind!r})", options, _keyword_names(cls.__init__))
    return cls(discriminator, **options)


def make_reward_transform(discriminator: StateActionDiscriminator, *, reward_type: RewardType | None = None,
                           **options) -> FMRewardTransform:
    """:class:`FMRewardTransform` for ``discriminator``; ``reward_type=None`` takes the kind's
    default (fm/drail/airl ``"airl"``, gail/vail ``"gail"``, wail ``"wail"``). ``num_samples``
    is passed only to ``fm``/``drail`` (the others have no Monte Carlo estimate). AIRL's
    ``"airl"`` reward reads ``("next", "observation")``, ``("next", "terminated")`` and
    ``action_log_prob`` from the batch (keys: ``next_observation_key``, ``done_key``,
    ``log_prob_key``).

    Examples:
        >>> from torchrl_fmirl import make_discriminator, make_reward_transform
        >>> make_reward_transform(make_discriminator("gail", 4, 2, hidden_sizes=(32,))).reward_type  # the kind's own
        'gail'
    """
    record = kind_record(discriminator_kind(discriminator))
    if not record.generative:
        options["num_samples"] = None
    return FMRewardTransform(discriminator, reward_type=reward_type or record.reward_type, **options)


def discriminator_section(cfg: Mapping) -> dict[str, Any]:
    """The config's ``discriminator`` section completed with its kind's defaults
    (:mod:`~torchrl_fmirl.training.discriminator_configs`); a ``ValueError`` names a key the
    kind does not have (e.g. ``temperature`` for ``gail``)."""
    d = dict(cfg["discriminator"])
    kind = d.get("kind", "fm")
    defaults = dataclasses.asdict(kind_record(kind).config())
    _check_options(f"the {kind!r} discriminator config", d, set(defaults))
    return {**defaults, **d}


def config_options(cfg: Mapping, *, reward: Mapping | None = None, gamma: float | None = None) -> dict[str, Any]:
    """Map the recipe's config (``recipes/config/fmirl_ppo.yaml``: the ``discriminator``,
    ``reward`` and ``ppo`` sections; an OmegaConf ``DictConfig`` or nested dicts) to
    ``{"kind", "discriminator": ..., "loss": ..., "reward": ...}``, the keyword options of
    :func:`make_discriminator`, :func:`make_discriminator_loss` and
    :func:`make_reward_transform` for ``discriminator.kind``. The ``discriminator`` section
    holds the keys of its kind's dataclass (missing keys take its defaults, see
    :func:`discriminator_section`); which of them each constructor takes, and under which
    keyword, is the kind's record's ``network_keys``/``loss_keys``. ``reward``: the reward section
    to use instead of ``cfg["reward"]``; ``gamma``: AIRL's discount (default
    ``cfg["ppo"]["gamma"]``, the PPO student's)."""
    d, r = discriminator_section(cfg), (cfg["reward"] if reward is None else reward)
    record = kind_record(d["kind"])

    def value(key: ConfigKey) -> Any:
        if key.section == "discount":
            return key.convert(cfg["ppo"]["gamma"] if gamma is None else gamma)
        return key.convert((d if key.section == "discriminator" else r)[key.name])

    disc = {k.keyword: value(k) for k in record.network_keys}
    loss = {k.keyword: value(k) for k in record.loss_keys}
    reward = dict(reward_type=r["type"], num_samples=r["num_samples"], offset=float(r["offset"]),
                  logit_normalization=r.get("logit_normalization", "none"), logit_clip=float(r.get("logit_clip", 5.0)),
                  logit_momentum=float(r.get("logit_momentum", 0.1)))
    return {"kind": record.name, "discriminator": disc, "loss": loss, "reward": reward}


def check_generator_fitted(cfg: Mapping) -> None:
    """Refuse a config whose regularizer (``fm.coeff > 0``) imitates a ``c = 1`` generator that
    nothing fits to the demonstrations: the BCE alone leaves the ``c = 1`` field arbitrary (adding
    any ``f(x)`` to both distances leaves every logit unchanged), so ``discriminator.fm_bc_coeff``
    or ``discriminator.pretrain_steps`` must be > 0, unless ``fm.allow_unfitted_generator`` is set.
    Raises a ``ValueError`` naming the keys."""
    d, fm = cfg["discriminator"], cfg["fm"]
    unfitted = (d.get("kind", "fm") in REGULARIZER_KINDS and fm["coeff"] > 0 and d["fm_bc_coeff"] == 0
                and d["pretrain_steps"] == 0)
    if unfitted and not fm.get("allow_unfitted_generator", False):
        raise ValueError(
            "config: fm.coeff > 0 regularizes the student towards the c = 1 generator, but nothing fits that "
            "generator to the demonstrations (discriminator.fm_bc_coeff = 0 and discriminator.pretrain_steps = 0; "
            "the BCE alone leaves it arbitrary). Set discriminator.fm_bc_coeff > 0 or "
            "discriminator.pretrain_steps > 0, "
            "or fm.allow_unfitted_generator=true to run anyway."
        )


def components_from_config(cfg: Mapping, observation_dim: int, action_dim: int, *, reward: Mapping | None = None,
                           gamma: float | None = None) -> DiscriminatorComponents:
    """Discriminator, loss and reward transform of the recipe's ``discriminator.kind``,
    sharing one discriminator (see :func:`config_options`).

    What the recipe must do per kind (beyond ``fit_normalization``/``set_action_bounds`` on the
    discriminator, and summing the ``loss_*`` entries of the loss output):

    - ``fm``, ``drail``, ``gail``, ``wail``, ``vail``: the loss input needs only expert and agent
      ``observation``/``action`` (``loss.make_input(expert, agent)``); the reward needs only
      ``observation``/``action``. ``wail``'s loss is a critic loss (may be negative) with
      ``loss_gradient_penalty``; ``vail``'s adds ``loss_bottleneck`` and updates ``β`` (a
      discriminator buffer: checkpointing ``discriminator.state_dict()`` keeps it).
      ``.generative`` (fm, drail) says whether ``fm_loss`` pre-training applies.
    - ``airl``: the loss input needs, for both sides, ``("next", "observation")``,
      ``("next", "terminated")`` and ``action_log_prob``: the agent batch has them from the
      collector; the expert side's log-prob is the CURRENT actor's log-prob of the expert action
      (the demonstrations have ``next``), so build the input with
      ``discriminator_input(loss, expert, agent, policy=actor, observation_transform=norm)``
      (``norm`` maps raw observations to what the actor reads, e.g.
      ``disc.observation_norm(in_keys=["observation"], out_keys=[NORM_KEY])``), and update the
      discriminator before the PPO epochs (the collector's log-probs are then the current
      policy's). The reward transform (``"airl"``: ``f − log π``) reads the batch's
      ``("next", "observation")``, ``("next", "terminated")`` and ``action_log_prob``; don't
      select only ``observation``/``action`` before it. ``discriminator.gamma`` is
      ``gamma`` (default ``ppo.gamma``; the SAC recipe passes ``sac.gamma``).

    Examples:
        >>> from torchrl_fmirl import components_from_config
        >>> cfg = {"discriminator": {"kind": "fm"}, "reward": {"type": "airl", "num_samples": 10, "offset": 0.0}}
        >>> parts = components_from_config(cfg, 4, 2)  # the kind's defaults for the keys not given
        >>> type(parts.discriminator).__name__, type(parts.loss).__name__, parts.generative
        ('FlowMatchingDiscriminator', 'FlowMatchingDiscriminatorLoss', True)
        >>> parts.reward_transform.discriminator is parts.discriminator  # one shared network
        True
    """
    opts = config_options(cfg, reward=reward, gamma=gamma)
    disc = make_discriminator(opts["kind"], observation_dim, action_dim, **opts["discriminator"])
    return DiscriminatorComponents(
        opts["kind"], disc, make_discriminator_loss(disc, **opts["loss"]),
        make_reward_transform(disc, **opts["reward"]),
    )


@torch.no_grad()
def policy_log_prob(
    policy,
    tensordict: TensorDictBase,
    *,
    action_key: NestedKey = "action",
    observation_transform: Callable[[TensorDictBase], TensorDictBase] | None = None,
) -> torch.Tensor:
    """``log π(a | s)`` ``(*B,)`` of ``tensordict[action_key]`` under a torchrl probabilistic
    actor (``policy.get_dist``), without gradients. ``observation_transform`` (e.g. an
    ``ObservationNorm`` writing the actor's input key) is applied to a shallow copy first; the
    input is not modified. Raises a ``ValueError`` on non-finite log-probs (e.g. actions on
    the bounds of a ``TanhNormal``)."""
    td = tensordict.copy()
    if observation_transform is not None:
        td = observation_transform(td)
    action = td.get(action_key)
    log_prob = policy.get_dist(td).log_prob(action)
    if log_prob.shape == action.shape:  # a non-Independent distribution: per-dimension log-probs
        log_prob = log_prob.sum(-1)
    if not torch.isfinite(log_prob).all():
        raise ValueError("policy_log_prob: the policy gives non-finite log-probabilities to some actions "
                         "(actions outside the distribution's support?).")
    return log_prob


def discriminator_input(
    loss: AdversarialDiscriminatorLoss,
    expert: TensorDictBase | Mapping,
    agent: TensorDictBase | Mapping,
    *,
    policy=None,
    observation_transform: Callable[[TensorDictBase], TensorDictBase] | None = None,
) -> TensorDictBase:
    """The input ``loss`` reads, from an expert batch and an agent batch (any sizes; the default
    ``"expert"``/``"agent"`` layout of ``make_input``), holding only ``loss.in_keys``. For
    :class:`AIRLDiscriminatorLoss`, a side without ``action_log_prob`` gets it from
    :func:`policy_log_prob` with ``policy`` (a ``ValueError`` if no policy is given)."""
    shallow = [b.copy() if isinstance(b, TensorDictBase) else b for b in (expert, agent)]
    td = loss.make_input(*shallow)  # log-probs are added to the copies, not to the caller's batches
    if isinstance(loss, AIRLDiscriminatorLoss):
        k = loss.tensor_keys
        for key in (k.expert_log_prob, k.agent_log_prob):
            if td.get(key, None) is not None:
                continue
            if policy is None:
                raise ValueError(f"discriminator_input: AIRL needs {key!r} (log π of the action under the current "
                                 "policy); pass policy=actor (and observation_transform) to compute it.")
            if not (isinstance(key, tuple) and len(key) > 1):
                raise ValueError(f"discriminator_input: the log-prob key {key!r} must lie inside a batch's "
                                 "sub-tensordict.")
            td.set(key, policy_log_prob(policy, td.get(key[:-1]), observation_transform=observation_transform))
    return td.select(*loss.in_keys)
