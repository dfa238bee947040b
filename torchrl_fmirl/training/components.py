"""One entry point for every discriminator kind (fm | gail | drail | airl | wail | vail): the
discriminator, its loss, its reward transform, and the mapping from the recipe's config.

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
from omegaconf import DictConfig, ListConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_fmirl.modules.airl import AIRLDiscriminator
from torchrl_fmirl.modules.base import StateActionDiscriminator
from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator
from torchrl_fmirl.modules.drail import DRAILDiscriminator
from torchrl_fmirl.modules.gail import GAILDiscriminator
from torchrl_fmirl.modules.vail import VAILDiscriminator
from torchrl_fmirl.modules.wail import WAILDiscriminator
from torchrl_fmirl.objectives.adversarial_baselines import (
    AIRLDiscriminatorLoss,
    VAILDiscriminatorLoss,
    WAILDiscriminatorLoss,
)
from torchrl_fmirl.objectives.discriminator_loss import AdversarialDiscriminatorLoss, FlowMatchingDiscriminatorLoss
from torchrl_fmirl.training.discriminator_configs import DISCRIMINATOR_CONFIGS, DiscriminatorConfig
from torchrl_fmirl.transforms.fm_reward import FMRewardTransform, RewardType

# each kind's network (DRAIL's is an FM discriminator, WAIL's critic a GAIL MLP: discriminator_kind
# takes the most specific match)
DISCRIMINATORS: dict[str, type[StateActionDiscriminator]] = {
    "drail": DRAILDiscriminator,
    "fm": FlowMatchingDiscriminator,
    "wail": WAILDiscriminator,
    "gail": GAILDiscriminator,
    "airl": AIRLDiscriminator,
    "vail": VAILDiscriminator,
}
KINDS = ("fm", "gail", "drail", "airl", "wail", "vail")
GENERATIVE_KINDS = ("fm", "drail")  # Monte Carlo Dist estimates and an FM/diffusion loss
LOSSES: dict[str, type[AdversarialDiscriminatorLoss]] = {
    "fm": FlowMatchingDiscriminatorLoss,
    "drail": FlowMatchingDiscriminatorLoss,
    "gail": AdversarialDiscriminatorLoss,
    "airl": AIRLDiscriminatorLoss,
    "wail": WAILDiscriminatorLoss,
    "vail": VAILDiscriminatorLoss,
}
DEFAULT_REWARD_TYPES: dict[str, RewardType] = {"fm": "airl", "drail": "airl", "gail": "gail", "airl": "airl",
                                                "wail": "wail", "vail": "gail"}
# kinds added with register_discriminator_kind: which of their config's own keys go to the
# discriminator's constructor and which to the loss's
_REGISTERED_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {}


def register_discriminator_kind(
    kind: str,
    config: type[DiscriminatorConfig],
    discriminator: type[StateActionDiscriminator],
    loss: type[AdversarialDiscriminatorLoss] = AdversarialDiscriminatorLoss,
    *,
    reward_type: RewardType = "gail",
) -> None:
    """Add a discriminator kind of your own to the recipes and to :func:`components_from_config`.

    After the call, in ``fmirl_ppo``/``fmirl_sac``, ``method=<kind>`` runs it as the shipped
    baselines run (``algorithm: <kind>``, ``reward.type: <reward_type>``, no regularizer) and
    ``discriminator=<kind>`` selects only its section; the section is checked like the shipped
    kinds' (every field's spec), and :func:`build_discriminator`,
    :func:`build_discriminator_loss` and :func:`build_reward_transform` build it. Call it before
    the recipe composes its config, in every process that runs or resumes such a run (e.g. a
    script that registers, then calls the recipe's ``cli()``).

    Args:
        kind: the new kind's name (an identifier; not a kind already registered).
        config: a :class:`DiscriminatorConfig` subclass whose ``kind`` default is ``kind``; every
            field has a spec (:func:`~torchrl_fmirl.training.discriminator_configs.spec_field`),
            and each field it adds is a parameter of ``discriminator``'s or of ``loss``'s
            constructor, which receives its value.
        discriminator: the network, a :class:`StateActionDiscriminator` subclass not registered
            under another kind, built as ``discriminator(observation_dim, action_dim,
            normalize_observations=..., normalize_actions=..., **its keys)``.
        loss: its training loss, an :class:`AdversarialDiscriminatorLoss` subclass built as
            ``loss(discriminator, gp_coeff=..., **its keys)``.
        reward_type: the reward of ``method=<kind>``, and of :func:`build_reward_transform` when
            given none.

    A registered kind is not generative: no teacher pre-training, no Monte Carlo ``num_samples``
    and no FM regularizer (``fm.coeff`` must be 0).

    Examples:
        >>> from dataclasses import dataclass
        >>> from torchrl_fmirl.modules.gail import GAILDiscriminator
        >>> from torchrl_fmirl.training.config_specs import SIZES
        >>> from torchrl_fmirl.training.discriminator_configs import DiscriminatorConfig, spec_field
        >>> class WideGAIL(GAILDiscriminator):
        ...     pass
        >>> @dataclass
        ... class WideGAILConfig(DiscriminatorConfig):
        ...     kind: str = "wide_gail"
        ...     hidden_sizes: list[int] = spec_field([1024, 1024], SIZES)
        >>> register_discriminator_kind("wide_gail", WideGAILConfig, WideGAIL)
        >>> build_discriminator("wide_gail", 4, 2, hidden_sizes=(8,)).__class__.__name__
        'WideGAIL'
    """
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    what = "register_discriminator_kind"
    if not isinstance(kind, str) or not kind.isidentifier():
        raise ValueError(f"{what}: kind must be an identifier, got {kind!r}.")
    if kind in DISCRIMINATORS or kind in DISCRIMINATOR_CONFIGS:
        raise ValueError(f"{what}: kind {kind!r} is registered already ({sorted(DISCRIMINATORS)}).")
    checks = ((config, DiscriminatorConfig, "config"), (discriminator, StateActionDiscriminator, "discriminator"),
              (loss, AdversarialDiscriminatorLoss, "loss"))
    for cls, base, name in checks:
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise TypeError(f"{what}: {name} must be a subclass of {base.__name__}, got {cls!r}.")
    owner = next((k for k, c in DISCRIMINATORS.items() if c is discriminator), None)
    if owner is not None:  # one class, one kind: discriminator_kind could not tell them apart
        raise ValueError(f"{what}: {discriminator.__name__} is the {owner!r} kind's network; subclass it.")
    if not dataclasses.is_dataclass(config) or config().kind != kind:
        raise ValueError(f"{what}: {config.__name__} must be a dataclass whose `kind` default is {kind!r}.")
    OmegaConf.structured(config)  # a field type OmegaConf refuses fails here, before anything is registered
    base_keys = {f.name for f in dataclasses.fields(DiscriminatorConfig)}
    disc_params, disc_any = _parameters(discriminator, exclude=("observation_dim", "action_dim"))
    loss_params, loss_any = _parameters(loss, exclude=("discriminator",))
    if "gp_coeff" not in loss_params and not loss_any:
        raise ValueError(f"{what}: {loss.__name__} must take gp_coeff (every kind's section has it).")
    to_disc: list[str] = []
    to_loss: list[str] = []
    for f in dataclasses.fields(config):
        if f.name != "kind" and "spec" not in f.metadata:
            raise ValueError(f"{what}: {config.__name__}.{f.name} has no spec; declare it with "
                             "spec_field(default, spec).")
        if f.name in base_keys:
            continue
        in_disc, in_loss = f.name in disc_params, f.name in loss_params
        if in_disc and in_loss:
            raise ValueError(f"{what}: {config.__name__}.{f.name} is a parameter of both "
                             f"{discriminator.__name__} and {loss.__name__}; rename one.")
        if not (in_disc or in_loss):
            if not (disc_any or loss_any):
                raise ValueError(f"{what}: {config.__name__}.{f.name} is a parameter of neither "
                                 f"{discriminator.__name__} {sorted(disc_params)} nor {loss.__name__} "
                                 f"{sorted(loss_params)}.")
            in_disc = disc_any  # a **kwargs constructor takes it; the network's first
        (to_disc if in_disc else to_loss).append(f.name)
    store = ConfigStore.instance()
    store.store(group="discriminator", name=kind, node=config)
    store.store(group="method", name=kind, package="_global_", node={
        "defaults": [{"override /discriminator": kind}],
        "algorithm": kind, "reward": {"type": reward_type}, "fm": {"coeff": 0.0},
    })
    DISCRIMINATORS[kind] = discriminator
    LOSSES[kind] = loss
    DEFAULT_REWARD_TYPES[kind] = reward_type
    DISCRIMINATOR_CONFIGS[kind] = config
    _REGISTERED_KEYS[kind] = (tuple(to_disc), tuple(to_loss))


def _parameters(cls: type, exclude: tuple[str, ...]) -> tuple[set[str], bool]:
    """The parameter names (less ``exclude``) ``cls(...)`` accepts, following ``**kwargs`` up the
    classes' ``__init__`` chain, and whether the chain ends open (a ``**kwargs`` nothing names)."""
    names: set[str] = set()
    for klass in cls.__mro__:
        if "__init__" not in vars(klass) or klass in (torch.nn.Module, object):
            continue
        params = list(inspect.signature(vars(klass)["__init__"]).parameters.values())[1:]
        names |= {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)} - set(exclude)
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            return names, False
    return names, True


class DiscriminatorComponents(NamedTuple):
    """What :func:`components_from_config` builds; the three share one live discriminator."""

    kind: str
    discriminator: StateActionDiscriminator
    loss: AdversarialDiscriminatorLoss
    reward_transform: FMRewardTransform

    @property
    def generative(self) -> bool:
        """``fm``/``drail``: has ``fm_loss`` (teacher pre-training) and a Monte Carlo estimate."""
        return self.kind in GENERATIVE_KINDS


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


def _check_kind(kind: str) -> None:
    if kind not in DISCRIMINATORS:
        raise ValueError(f"Unknown discriminator kind {kind!r}; expected one of {tuple(DISCRIMINATORS)}.")


def discriminator_kind(discriminator: StateActionDiscriminator) -> str:
    """The kind (``fm`` … ``vail``, or one registered) of a discriminator built here: that of
    its most specific registered class (DRAIL's network is an FM one, WAIL's a GAIL one)."""
    mro = type(discriminator).__mro__
    matches = [(mro.index(cls), kind) for kind, cls in DISCRIMINATORS.items() if isinstance(discriminator, cls)]
    if matches:
        return min(matches)[1]
    raise ValueError(f"{type(discriminator).__name__} is not one of the discriminators of "
                     f"{tuple(DISCRIMINATORS)}.")


def build_discriminator(kind: str, observation_dim: int, action_dim: int, **options) -> StateActionDiscriminator:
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
        >>> from torchrl_fmirl import build_discriminator
        >>> type(build_discriminator("fm", 4, 2, hidden_dim=32, num_layers=2)).__name__
        'FlowMatchingDiscriminator'
        >>> type(build_discriminator("gail", 4, 2, hidden_sizes=(32,))).__name__
        'GAILDiscriminator'
    """
    _check_kind(kind)
    cls = DISCRIMINATORS[kind]
    _check_options(f"build_discriminator({kind!r})", options,
                   _keyword_names(cls.__init__, StateActionDiscriminator.__init__) - {"observation_dim", "action_dim"})
    return cls(observation_dim, action_dim, **options)


def build_discriminator_loss(discriminator: StateActionDiscriminator, **options) -> AdversarialDiscriminatorLoss:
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
        >>> from torchrl_fmirl import build_discriminator, build_discriminator_loss
        >>> disc = build_discriminator("fm", 4, 2, hidden_dim=32, num_layers=2)
        >>> type(build_discriminator_loss(disc, fm_bc_coeff=1.0)).__name__
        'FlowMatchingDiscriminatorLoss'
    """
    kind = discriminator_kind(discriminator)
    cls = LOSSES[kind]
    _check_options(f"build_discriminator_loss({kind!r})", options, _keyword_names(cls.__init__))
    return cls(discriminator, **options)


def build_reward_transform(discriminator: StateActionDiscriminator, *, reward_type: RewardType | None = None,
                           **options) -> FMRewardTransform:
    """:class:`FMRewardTransform` for ``discriminator``; ``reward_type=None`` takes the kind's
    default (fm/drail/airl ``"airl"``, gail/vail ``"gail"``, wail ``"wail"``). ``num_samples``
    is passed only to ``fm``/``drail`` (the others have no Monte Carlo estimate). AIRL's
    ``"airl"`` reward reads ``("next", "observation")``, ``("next", "terminated")`` and
    ``action_log_prob`` from the batch (keys: ``next_observation_key``, ``done_key``,
    ``log_prob_key``).

    Examples:
        >>> from torchrl_fmirl import build_discriminator, build_reward_transform
        >>> build_reward_transform(build_discriminator("gail", 4, 2, hidden_sizes=(32,))).reward_type  # the kind's own
        'gail'
    """
    kind = discriminator_kind(discriminator)
    if kind not in GENERATIVE_KINDS:
        options["num_samples"] = None
    return FMRewardTransform(discriminator, reward_type=reward_type or DEFAULT_REWARD_TYPES[kind], **options)


def _tuple(value):
    return None if value is None else tuple(int(v) for v in value)


def _plain(value):
    """A config value as a constructor takes it: OmegaConf containers as plain ones (nested too),
    a list as a tuple."""
    if isinstance(value, (ListConfig, DictConfig)):
        value = OmegaConf.to_container(value, resolve=True)
    return tuple(value) if isinstance(value, list) else value


def discriminator_section(cfg: Mapping) -> dict[str, Any]:
    """The config's ``discriminator`` section completed with its kind's defaults
    (:mod:`~torchrl_fmirl.training.discriminator_configs`); a ``ValueError`` names a key the
    kind does not have (e.g. ``temperature`` for ``gail``)."""
    d = dict(cfg["discriminator"])
    kind = d.get("kind", "fm")
    _check_kind(kind)
    defaults = dataclasses.asdict(DISCRIMINATOR_CONFIGS[kind]())
    _check_options(f"the {kind!r} discriminator config", d, set(defaults))
    return {**defaults, **d}


def config_options(cfg: Mapping, *, reward: Mapping | None = None, gamma: float | None = None) -> dict[str, Any]:
    """Map the recipe's config (``recipes/config/fmirl_ppo.yaml``: the ``discriminator``,
    ``reward`` and ``ppo`` sections; an OmegaConf ``DictConfig`` or nested dicts) to
    ``{"kind", "discriminator": ..., "loss": ..., "reward": ...}``, the keyword options of
    :func:`build_discriminator`, :func:`build_discriminator_loss` and
    :func:`build_reward_transform` for ``discriminator.kind``. The ``discriminator`` section
    holds the keys of its kind's dataclass (missing keys take its defaults, see
    :func:`discriminator_section`). ``reward``: the reward section to use instead of
    ``cfg["reward"]``; ``gamma``: AIRL's discount (default ``cfg["ppo"]["gamma"]``, the PPO
    student's)."""
    d, r = discriminator_section(cfg), (cfg["reward"] if reward is None else reward)
    kind = d["kind"]
    disc: dict[str, Any] = dict(normalize_observations=d["normalize_observations"],
                                normalize_actions=d["normalize_actions"])
    loss: dict[str, Any] = dict(gp_coeff=float(d["gp_coeff"]))
    if kind in GENERATIVE_KINDS:
        disc.update(
            hidden_dim=d["hidden_dim"], num_layers=d["num_layers"], num_samples=r["num_samples"],
            time_sampling=d["time_sampling"], noise_scale=d["noise_scale"], temperature=d["temperature"],
            common_random_numbers=d["common_random_numbers"], fm_num_steps=int(d["time_grid_size"]),
            dim_reduction=d["dim_reduction"],
        )
        loss.update(num_samples=d["num_samples"], fm_bc_coeff=d["fm_bc_coeff"], fm_agent_coeff=d["fm_agent_coeff"])
    elif kind in KINDS:
        disc["hidden_sizes"] = _tuple(d["hidden_sizes"])
    else:  # a registered kind: its own keys as they are
        to_disc, to_loss = _REGISTERED_KEYS[kind]
        disc.update({k: _plain(d[k]) for k in to_disc})
        loss.update({k: _plain(d[k]) for k in to_loss})
    if kind == "airl":
        disc.update(gamma=float(cfg["ppo"]["gamma"] if gamma is None else gamma), state_only=bool(d["state_only"]),
                    shaping_hidden_sizes=_tuple(d["shaping_hidden_sizes"]))
    if kind == "vail":
        disc.update(latent_dim=int(d["latent_dim"]), beta_init=float(d["beta_init"]))
        loss.update(information_constraint=float(d["information_constraint"]), beta_lr=float(d["beta_lr"]))
    reward = dict(reward_type=r["type"], num_samples=r["num_samples"], offset=float(r["offset"]),
                  logit_normalization=r.get("logit_normalization", "none"), logit_clip=float(r.get("logit_clip", 5.0)),
                  logit_momentum=float(r.get("logit_momentum", 0.1)))
    return {"kind": kind, "discriminator": disc, "loss": loss, "reward": reward}


def check_generator_fitted(cfg: Mapping) -> None:
    """Refuse a config whose regularizer (``fm.coeff > 0``) imitates a ``c = 1`` generator that
    nothing fits to the demonstrations: the BCE alone leaves the ``c = 1`` field arbitrary (adding
    any ``f(x)`` to both distances leaves every logit unchanged), so ``discriminator.fm_bc_coeff``
    or ``discriminator.pretrain_steps`` must be > 0, unless ``fm.allow_unfitted_generator`` is set.
    Raises a ``ValueError`` naming the keys."""
    d, fm = cfg["discriminator"], cfg["fm"]
    unfitted = d.get("kind", "fm") == "fm" and fm["coeff"] > 0 and d["fm_bc_coeff"] == 0 and d["pretrain_steps"] == 0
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
    disc = build_discriminator(opts["kind"], observation_dim, action_dim, **opts["discriminator"])
    return DiscriminatorComponents(
        opts["kind"], disc, build_discriminator_loss(disc, **opts["loss"]),
        build_reward_transform(disc, **opts["reward"]),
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
