"""The discriminator kinds: one :class:`DiscriminatorKind` record per kind (its config dataclass,
network, loss, default reward, whether it is generative, and which config keys its constructors
take), in one registry, :data:`DISCRIMINATOR_KINDS`. The shipped kinds (fm, drail, gail, wail,
airl, vail) are registered below with the public :func:`register_discriminator_kind`, the call a
kind of your own makes, so that a user's kind is checked, selected and built by the same code.

Whatever differs per kind is read off its record:
:func:`~torchrl_fmirl.training.components.config_options` (the constructors' keywords), the
builders of :mod:`~torchrl_fmirl.training.components`, the ``discriminator`` config group
(:data:`~torchrl_fmirl.training.discriminator_configs.DISCRIMINATOR_CONFIGS`) and the read-only
tables derived here (:data:`DISCRIMINATORS`, :data:`LOSSES`, :data:`DEFAULT_REWARD_TYPES`,
:data:`KINDS`, :data:`GENERATIVE_KINDS`).

Examples:
    >>> from torchrl_fmirl.training.discriminator_kinds import DISCRIMINATOR_KINDS
    >>> fm = DISCRIMINATOR_KINDS["fm"]
    >>> fm.network.__name__, fm.loss.__name__, fm.reward_type, fm.generative
    ('FlowMatchingDiscriminator', 'FlowMatchingDiscriminatorLoss', 'airl', True)
    >>> [(k.keyword, k.section, k.name) for k in fm.network_keys if (k.section, k.name) != ("discriminator", k.keyword)]
    [('num_samples', 'reward', 'num_samples'), ('fm_num_steps', 'discriminator', 'time_grid_size')]
"""
from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Any, Literal, get_args

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf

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
from torchrl_fmirl.training.discriminator_configs import (
    AIRLDiscriminatorConfig,
    DiscriminatorConfig,
    DRAILDiscriminatorConfig,
    FMDiscriminatorConfig,
    GAILDiscriminatorConfig,
    KindView,
    VAILDiscriminatorConfig,
    WAILDiscriminatorConfig,
    store_discriminator_config,
)
from torchrl_fmirl.transforms.fm_reward import RewardType

__all__ = [
    "ConfigKey", "DiscriminatorKind", "DISCRIMINATOR_KINDS", "register_discriminator_kind", "kind_record",
    "discriminator_kind", "plain_value", "int_tuple", "DISCRIMINATORS", "LOSSES", "DEFAULT_REWARD_TYPES", "KINDS",
    "GENERATIVE_KINDS", "REGULARIZER_KINDS",
]


def plain_value(value: Any) -> Any:
    """A config value as a constructor takes it: OmegaConf containers as plain ones (nested too),
    a list as a tuple."""
    if isinstance(value, (ListConfig, DictConfig)):
        value = OmegaConf.to_container(value, resolve=True)
    return tuple(value) if isinstance(value, list) else value


def int_tuple(value: Any) -> tuple[int, ...] | None:
    """Layer widths as the networks take them (``None`` stays ``None``)."""
    return None if value is None else tuple(int(v) for v in value)


@dataclasses.dataclass(frozen=True)
class ConfigKey:
    """One constructor keyword and the config value it receives.

    The value is ``name`` of ``section``: ``"discriminator"``, the kind's own section (completed
    with its dataclass's defaults); ``"reward"``, the reward section in use (the FM networks'
    ``num_samples`` is the reward's ``S``); or ``"discount"``, the RL discount (``gamma`` given to
    :func:`~torchrl_fmirl.training.components.config_options`, else ``ppo.gamma``; ``key`` unused).
    ``convert`` turns it into what the constructor takes.
    """

    keyword: str
    """The constructor's parameter."""
    key: str | None = None
    """The config key read, where it is not ``keyword`` (a rename: fm's ``time_grid_size`` is
    ``fm_num_steps``)."""
    section: Literal["discriminator", "reward", "discount"] = "discriminator"
    """Where the value lies."""
    convert: Callable[[Any], Any] = plain_value
    """Config value → constructor argument."""

    @property
    def name(self) -> str:
        """The config key read."""
        return self.keyword if self.key is None else self.key


@dataclasses.dataclass(frozen=True)
class DiscriminatorKind:
    """Everything that differs per discriminator kind: what :func:`register_discriminator_kind`
    records, and all the builders, the schema and the config group read."""

    name: str
    """``discriminator.kind``, the ``discriminator=<name>`` option."""
    config: type[DiscriminatorConfig]
    """Its ``discriminator`` section's dataclass."""
    network: type[StateActionDiscriminator]
    """Built as ``network(observation_dim, action_dim, **network keywords)``."""
    loss: type[AdversarialDiscriminatorLoss]
    """Built as ``loss(discriminator, **loss keywords)``."""
    reward_type: RewardType
    """The reward when none is given (and of ``method=<name>`` for a registered kind)."""
    generative: bool
    """A flow-matching/diffusion network: teacher pre-training (``fm_loss``) applies and the
    reward takes a Monte Carlo ``num_samples``."""
    network_keys: tuple[ConfigKey, ...]
    """The network's keywords from the config (the shared ``normalize_*`` first)."""
    loss_keys: tuple[ConfigKey, ...]
    """The loss's keywords from the config (the shared ``gp_coeff`` first)."""
    regularizer_generator: bool = False
    """Its ``c = 1`` generator (``sample``) is what the FM regularizer imitates: ``fm.coeff > 0``
    is allowed, and needs that generator fitted to the demonstrations (fm; DRAIL's diffusion
    network has no such generator)."""


_RECORDS: dict[str, DiscriminatorKind] = {}
DISCRIMINATOR_KINDS: Mapping[str, DiscriminatorKind] = MappingProxyType(_RECORDS)
"""Every registered kind's record, in registration order: a read-only view of the registry."""

# the keys of DiscriminatorConfig that every kind's constructors take
_SHARED_NETWORK_KEYS = (ConfigKey("normalize_observations"), ConfigKey("normalize_actions"))
_SHARED_LOSS_KEYS = (ConfigKey("gp_coeff", convert=float),)

DISCRIMINATORS: KindView[type[StateActionDiscriminator]] = KindView("network")
"""Each kind's network class."""
LOSSES: KindView[type[AdversarialDiscriminatorLoss]] = KindView("loss")
"""Each kind's loss class."""
DEFAULT_REWARD_TYPES: KindView[RewardType] = KindView("reward_type")
"""Each kind's default reward type."""
KINDS = DISCRIMINATOR_KINDS.keys()
"""The registered kinds' names."""
GENERATIVE_KINDS = KindView("name", where="generative").keys()
"""The names of the generative kinds (fm, drail)."""
REGULARIZER_KINDS = KindView("name", where="regularizer_generator").keys()
"""The names of the kinds whose generator the FM regularizer imitates (fm)."""


def kind_record(kind: str) -> DiscriminatorKind:
    """The record of ``kind``; a ``ValueError`` lists the registered kinds."""
    record = _RECORDS.get(kind)
    if record is None:
        raise ValueError(f"Unknown discriminator kind {kind!r}; expected one of {tuple(_RECORDS)}.")
    return record


def discriminator_kind(discriminator: StateActionDiscriminator) -> str:
    """The kind (``fm`` … ``vail``, or one registered) of a discriminator built here: that of
    its most specific registered class (DRAIL's network is an FM one, WAIL's a GAIL one)."""
    mro = type(discriminator).__mro__
    matches = [(mro.index(r.network), kind) for kind, r in _RECORDS.items() if isinstance(discriminator, r.network)]
    if matches:
        return min(matches)[1]
    raise ValueError(f"{type(discriminator).__name__} is not one of the discriminators of {tuple(_RECORDS)}.")


def register_discriminator_kind(
    kind: str,
    config: type[DiscriminatorConfig],
    discriminator: type[StateActionDiscriminator],
    loss: type[AdversarialDiscriminatorLoss] = AdversarialDiscriminatorLoss,
    *,
    reward_type: RewardType = "gail",
    generative: bool = False,
    network_keys: Sequence[ConfigKey | str] | None = None,
    loss_keys: Sequence[ConfigKey | str] | None = None,
    method: bool = True,
    regularizer_generator: bool = False,
) -> None:
    """Add a discriminator kind of your own to the recipes and to
    :func:`~torchrl_fmirl.training.components.components_from_config`.

    After the call, in ``fmirl_ppo``/``fmirl_sac``, ``method=<kind>`` runs it as the shipped
    baselines run (``algorithm: <kind>``, ``reward.type: <reward_type>``, no regularizer) and
    ``discriminator=<kind>`` selects only its section; the section is checked like the shipped
    kinds' (every field's spec), and ``make_discriminator``, ``make_discriminator_loss`` and
    ``make_reward_transform`` build it. Call it before the recipe composes its config, in every
    process that runs or resumes such a run (e.g. a script that registers, then calls the
    recipe's ``cli()``). The shipped kinds are registered with this call too.

    Args:
        kind: the new kind's name (an identifier; not a kind already registered).
        config: a :class:`DiscriminatorConfig` subclass whose ``kind`` default is ``kind``; every
            field has a spec (:func:`~torchrl_fmirl.training.discriminator_configs.spec_field`).
        discriminator: the network, a :class:`StateActionDiscriminator` subclass not registered
            under another kind, built as ``discriminator(observation_dim, action_dim,
            normalize_observations=..., normalize_actions=..., **its keys)``.
        loss: its training loss, an :class:`AdversarialDiscriminatorLoss` subclass built as
            ``loss(discriminator, gp_coeff=..., **its keys)``.
        reward_type: the reward of ``method=<kind>``, and of ``make_reward_transform`` when
            given none.
        generative: a flow-matching/diffusion kind (as fm, drail): teacher pre-training and the
            reward's Monte Carlo ``num_samples``; its network must be a
            :class:`~torchrl_fmirl.modules.discriminator.FlowMatchingDiscriminator` and its config
            an :class:`~torchrl_fmirl.training.discriminator_configs.FMDiscriminatorConfig`.
        network_keys, loss_keys: which constructor keywords take which config values
            (:class:`ConfigKey`; a string: the key of that name, as it is), besides the shared
            ones above. Both ``None``: each field ``config`` adds is a parameter of
            ``discriminator``'s or of ``loss``'s constructor, which receives its value. Given
            (either), they are all: a field they do not read is the recipe's (fm's
            ``pretrain_steps``).
        method: also store ``method/<kind>``; the shipped kinds' methods are the recipes' YAML
            files (``recipes/config/method/``).
        regularizer_generator: the network's ``sample(num, steps=, solver=)`` is a ``c = 1``
            generator fitted by ``fm_loss`` (a generative kind, as fm), so the FM regularizer
            (``fm.coeff > 0``) may imitate it; otherwise ``fm.coeff`` must be 0.

    Examples:
        >>> from dataclasses import dataclass
        >>> from torchrl_fmirl.modules.gail import GAILDiscriminator
        >>> from torchrl_fmirl.training import make_discriminator
        >>> from torchrl_fmirl.training.config_specs import SIZES
        >>> from torchrl_fmirl.training.discriminator_configs import DiscriminatorConfig, spec_field
        >>> class WideGAIL(GAILDiscriminator):
        ...     pass
        >>> @dataclass
        ... class WideGAILConfig(DiscriminatorConfig):
        ...     kind: str = "wide_gail"
        ...     hidden_sizes: list[int] = spec_field([1024, 1024], SIZES)
        >>> register_discriminator_kind("wide_gail", WideGAILConfig, WideGAIL)
        >>> make_discriminator("wide_gail", 4, 2, hidden_sizes=(8,)).__class__.__name__
        'WideGAIL'
        >>> [k.keyword for k in DISCRIMINATOR_KINDS["wide_gail"].network_keys]
        ['normalize_observations', 'normalize_actions', 'hidden_sizes']
    """
    what = "register_discriminator_kind"
    _check_classes(what, kind, config, discriminator, loss, reward_type, generative)
    if regularizer_generator and not generative:
        raise ValueError(f"{what}: regularizer_generator=True needs generative=True (the generator is fitted "
                         "by fm_loss, and pre-trained with discriminator.pretrain_steps).")
    disc_params = _parameters(discriminator, exclude=("observation_dim", "action_dim"))
    loss_params = _parameters(loss, exclude=("discriminator",))
    if "gp_coeff" not in loss_params[0] and not loss_params[1]:
        raise ValueError(f"{what}: {loss.__name__} must take gp_coeff (every kind's section has it).")
    if network_keys is None and loss_keys is None:
        own_network, own_loss = _inferred_keys(what, config, (discriminator, *disc_params), (loss, *loss_params))
    else:
        own_network = _given_keys(what, config, network_keys or (), discriminator, disc_params, _SHARED_NETWORK_KEYS)
        own_loss = _given_keys(what, config, loss_keys or (), loss, loss_params, _SHARED_LOSS_KEYS)
    store_discriminator_config(kind, config)
    if method:
        from hydra.core.config_store import ConfigStore

        ConfigStore.instance().store(group="method", name=kind, package="_global_", node={
            "defaults": [{"override /discriminator": kind}],
            "algorithm": kind, "reward": {"type": reward_type}, "fm": {"coeff": 0.0},
        })
    _RECORDS[kind] = DiscriminatorKind(kind, config, discriminator, loss, reward_type, generative,
                                       _SHARED_NETWORK_KEYS + own_network, _SHARED_LOSS_KEYS + own_loss,
                                       regularizer_generator=regularizer_generator)


def _check_classes(what: str, kind: str, config: type[DiscriminatorConfig], discriminator: type, loss: type,
                   reward_type: str, generative: bool) -> None:
    """Refuse, before anything is registered, a kind the builders, the schema or Hydra could not
    handle: wrong base classes, a network that is already a kind's (:func:`discriminator_kind`
    could not tell them apart), a config whose ``kind`` default differs or whose field lacks a spec."""
    if not isinstance(kind, str) or not kind.isidentifier():
        raise ValueError(f"{what}: kind must be an identifier, got {kind!r}.")
    if kind in _RECORDS:
        raise ValueError(f"{what}: kind {kind!r} is registered already ({sorted(_RECORDS)}).")
    checks = ((config, DiscriminatorConfig, "config"), (discriminator, StateActionDiscriminator, "discriminator"),
              (loss, AdversarialDiscriminatorLoss, "loss"))
    for cls, base, name in checks:
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise TypeError(f"{what}: {name} must be a subclass of {base.__name__}, got {cls!r}.")
    owner = next((k for k, r in _RECORDS.items() if r.network is discriminator), None)
    if owner is not None:
        raise ValueError(f"{what}: {discriminator.__name__} is the {owner!r} kind's network; subclass it.")
    if not dataclasses.is_dataclass(config) or config().kind != kind:
        raise ValueError(f"{what}: {config.__name__} must be a dataclass whose `kind` default is {kind!r}.")
    if reward_type not in get_args(RewardType):
        raise ValueError(f"{what}: reward_type must be one of {get_args(RewardType)}, got {reward_type!r}.")
    if generative and not (issubclass(discriminator, FlowMatchingDiscriminator)
                           and issubclass(config, FMDiscriminatorConfig)):
        raise ValueError(f"{what}: a generative kind's network is a FlowMatchingDiscriminator (fm_loss, the "
                         "reward's num_samples) and its config an FMDiscriminatorConfig (pretrain_steps, ...).")
    OmegaConf.structured(config)  # a field type OmegaConf refuses fails here
    for f in dataclasses.fields(config):
        if f.name != "kind" and "spec" not in f.metadata:
            raise ValueError(f"{what}: {config.__name__}.{f.name} has no spec; declare it with "
                             "spec_field(default, spec).")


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


def _own_fields(config: type) -> list[str]:
    base = {f.name for f in dataclasses.fields(DiscriminatorConfig)}
    return [f.name for f in dataclasses.fields(config) if f.name not in base]


def _inferred_keys(what: str, config: type, disc: tuple[type, set[str], bool],
                   loss: tuple[type, set[str], bool]) -> tuple[tuple[ConfigKey, ...], tuple[ConfigKey, ...]]:
    """Each field ``config`` adds, to the one constructor that names it (to the network, if neither
    does and its constructor takes ``**kwargs``), as it is."""
    (disc_cls, disc_params, disc_any), (loss_cls, loss_params, loss_any) = disc, loss
    to_disc: list[ConfigKey] = []
    to_loss: list[ConfigKey] = []
    for name in _own_fields(config):
        in_disc, in_loss = name in disc_params, name in loss_params
        if in_disc and in_loss:
            raise ValueError(f"{what}: {config.__name__}.{name} is a parameter of both "
                             f"{disc_cls.__name__} and {loss_cls.__name__}; rename one.")
        if not (in_disc or in_loss):
            if not (disc_any or loss_any):
                raise ValueError(f"{what}: {config.__name__}.{name} is a parameter of neither "
                                 f"{disc_cls.__name__} {sorted(disc_params)} nor {loss_cls.__name__} "
                                 f"{sorted(loss_params)}.")
            in_disc = disc_any
        (to_disc if in_disc else to_loss).append(ConfigKey(name))
    return tuple(to_disc), tuple(to_loss)


def _given_keys(what: str, config: type, keys: Sequence[ConfigKey | str], target: type,
                params: tuple[set[str], bool], shared: tuple[ConfigKey, ...]) -> tuple[ConfigKey, ...]:
    """``keys`` as :class:`ConfigKey` s, each a keyword ``target`` takes (once) and, from the
    kind's section, a field of ``config``."""
    names, open_ = params
    fields_ = {f.name for f in dataclasses.fields(config)}
    out = tuple(ConfigKey(k) if isinstance(k, str) else k for k in keys)
    seen = {k.keyword for k in shared}
    for k in out:
        if not isinstance(k, ConfigKey):
            raise TypeError(f"{what}: a key must be a ConfigKey or a string, got {k!r}.")
        if k.keyword in seen:
            raise ValueError(f"{what}: {target.__name__}'s keyword {k.keyword!r} is given twice.")
        seen.add(k.keyword)
        if k.keyword not in names and not open_:
            raise ValueError(f"{what}: {k.keyword!r} is not a parameter of {target.__name__} {sorted(names)}.")
        if k.section == "discriminator" and k.name not in fields_:
            raise ValueError(f"{what}: {config.__name__} has no field {k.name!r} (for {target.__name__}'s "
                             f"{k.keyword!r}).")
    return out


# the shipped kinds, registered as a user's own are
_SIZES = ConfigKey("hidden_sizes", convert=int_tuple)
_FM_NETWORK = ("hidden_dim", "num_layers", ConfigKey("num_samples", section="reward"), "time_sampling",
               "noise_scale", "temperature", "common_random_numbers",
               ConfigKey("fm_num_steps", "time_grid_size", convert=int), "dim_reduction")
_FM_LOSS = ("num_samples", "fm_bc_coeff", "fm_agent_coeff")
for _kind, _config, _network in (("fm", FMDiscriminatorConfig, FlowMatchingDiscriminator),
                                 ("drail", DRAILDiscriminatorConfig, DRAILDiscriminator)):
    register_discriminator_kind(_kind, _config, _network, FlowMatchingDiscriminatorLoss, reward_type="airl",
                                generative=True, network_keys=_FM_NETWORK, loss_keys=_FM_LOSS, method=False,
                                regularizer_generator=_kind == "fm")
register_discriminator_kind("gail", GAILDiscriminatorConfig, GAILDiscriminator, reward_type="gail",
                            network_keys=(_SIZES,), method=False)
register_discriminator_kind("wail", WAILDiscriminatorConfig, WAILDiscriminator, WAILDiscriminatorLoss,
                            reward_type="wail", network_keys=(_SIZES,), method=False)
register_discriminator_kind("airl", AIRLDiscriminatorConfig, AIRLDiscriminator, AIRLDiscriminatorLoss,
                            reward_type="airl", method=False, network_keys=(
                                _SIZES, ConfigKey("gamma", section="discount", convert=float),
                                ConfigKey("state_only", convert=bool),
                                ConfigKey("shaping_hidden_sizes", convert=int_tuple)))
register_discriminator_kind("vail", VAILDiscriminatorConfig, VAILDiscriminator, VAILDiscriminatorLoss,
                            reward_type="gail", method=False,
                            network_keys=(_SIZES, ConfigKey("latent_dim", convert=int),
                                          ConfigKey("beta_init", convert=float)),
                            loss_keys=(ConfigKey("information_constraint", convert=float),
                                       ConfigKey("beta_lr", convert=float)))
