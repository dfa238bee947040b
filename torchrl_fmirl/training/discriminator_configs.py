"""The ``discriminator`` config group: one typed dataclass per discriminator kind, registered
in Hydra's ConfigStore as ``discriminator/<kind>``.

A recipe's config selects one (``discriminator=gail``, or ``method=gail``, which selects it),
so the composed ``discriminator`` section holds only that kind's keys: a key of another kind
(``discriminator.temperature=1`` with GAIL) or a wrong type (``discriminator.lr=abc``) is
rejected by Hydra when the command line is merged, and
:func:`~torchrl_fmirl.training.config_schema.check_config` checks each value's range (the
``spec`` of each field).

Every kind shares :class:`DiscriminatorConfig`'s training keys; the FM profile's values for
the FM discriminator come from ``recipes/config/discriminator_profile/fm_<profile>.yaml``
(the other kinds keep their own settings under every profile, apart from the shared
``lr``/``updates_per_batch`` the profile sets for all). Each class is one field of its kind's
record in :mod:`~torchrl_fmirl.training.discriminator_kinds` (with the network and the loss),
and :data:`DISCRIMINATOR_CONFIGS` is read from those records.

    python recipes/fmirl_ppo.py method=drail discriminator.noise_scale=1.0
    python recipes/fmirl_ppo.py method=vail discriminator.latent_dim=64
"""
from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from typing import Any, TypeVar

from torchrl_fmirl.training.config_specs import (
    COEFF,
    LAYERS,
    LR,
    MAGNITUDE,
    MINIBATCH,
    NOISE_SCALE,
    NONNEG_GRAD_STEPS,
    ODE_STEPS,
    SAMPLES,
    SIZES,
    TEMPERATURE,
    UPDATES,
    WIDTH,
    Bool,
    Choice,
    Float,
    List,
    Nullable,
    Spec,
    spec_field,
)

__all__ = [
    "DiscriminatorConfig", "FMDiscriminatorConfig", "DRAILDiscriminatorConfig", "GAILDiscriminatorConfig",
    "WAILDiscriminatorConfig", "AIRLDiscriminatorConfig", "VAILDiscriminatorConfig", "DISCRIMINATOR_CONFIGS",
    "KindView", "discriminator_specs", "register_discriminator_configs", "store_discriminator_config", "spec_field",
]

T = TypeVar("T")


@dataclass
class DiscriminatorConfig:
    """Keys every kind has: the adversarial training of the discriminator."""

    kind: str = "fm"
    """Which discriminator this section configures; set by the group option, not changed by hand."""
    lr: float = spec_field(1e-4, LR, resume_mutable=True)
    """Adam learning rate (``--resume`` may change it)."""
    adam_betas: list[float] = spec_field([0.9, 0.999], List(Float(0, 1, hi_open=True), length=2))
    """Adam betas."""
    batch_size: int = spec_field(256, MINIBATCH)
    """Expert and agent minibatch size of each update."""
    updates_per_batch: int = spec_field(8, UPDATES)
    """Discriminator steps per collected batch."""
    gp_coeff: float = spec_field(0.0, COEFF)
    """Gradient penalty λ."""
    normalize_observations: bool = spec_field(True, Bool())
    """Inputs standardized with the demonstrations' statistics."""
    normalize_actions: bool = spec_field(False, Bool())
    """Actions standardized too."""


@dataclass
class FMDiscriminatorConfig(DiscriminatorConfig):
    """FM-IRL's conditional flow-matching teacher (Eq. 27/31), ``kind: fm``."""

    kind: str = "fm"
    hidden_dim: int = spec_field(128, WIDTH)
    """Width of the vector field's residual blocks."""
    num_layers: int = spec_field(4, LAYERS)
    """Residual blocks of the vector field."""
    num_samples: int = spec_field(1, SAMPLES)
    """S of the Dist estimate inside the BCE."""
    time_sampling: str = spec_field("stratified", Choice(("stratified", "antithetic", "uniform")))
    """How the FM times t are drawn."""
    time_grid_size: int = spec_field(100, ODE_STEPS)
    """Antithetic: t on a grid of this many steps."""
    noise_scale: float = spec_field(0.5, NOISE_SCALE)
    """Std of the source noise x0."""
    temperature: float = spec_field(0.1, TEMPERATURE)
    """T of logit = (Dist0 − Dist1) / T."""
    dim_reduction: str = spec_field("sum", Choice(("sum", "mean")))
    """Squared error over the D inputs: sum (the paper's norm) | mean (the authors' code)."""
    common_random_numbers: bool = spec_field(True, Bool())
    """The same (x0, t) for both labels."""
    fm_bc_coeff: float = spec_field(0.0, COEFF)
    """Weight of the c = 1 FM loss on expert data added to the BCE (what fits the generator)."""
    fm_agent_coeff: float = spec_field(0.0, COEFF)
    """Weight of the c = 0 FM loss on agent data added to the BCE."""
    pretrain_steps: int = spec_field(0, NONNEG_GRAD_STEPS)
    """c = 1 FM steps on the demonstrations before the first rollout."""
    pretrain_batch_size: int = spec_field(512, MINIBATCH)
    """Minibatch size of those steps."""


@dataclass
class DRAILDiscriminatorConfig(FMDiscriminatorConfig):
    """DRAIL's diffusion discriminator (Lai et al. 2024), ``kind: drail``: its own settings,
    unit-variance DDPM noise, ``T = 1``, the mean over inputs; the FM profile does not change them."""

    kind: str = "drail"
    time_sampling: str = spec_field("antithetic", Choice(("stratified", "antithetic", "uniform")))
    """How the diffusion times t are drawn."""
    noise_scale: float = spec_field(1.0, NOISE_SCALE)
    """Std of the diffusion noise (DDPM: 1)."""
    temperature: float = spec_field(1.0, TEMPERATURE)
    """T of the logit."""
    dim_reduction: str = spec_field("mean", Choice(("sum", "mean")))
    """Squared error over the D inputs."""


@dataclass
class GAILDiscriminatorConfig(DiscriminatorConfig):
    """GAIL's MLP discriminator (Ho & Ermon 2016), ``kind: gail``."""

    kind: str = "gail"
    hidden_sizes: list[int] = spec_field([256, 256], SIZES)
    """Widths of the MLP's hidden layers."""


@dataclass
class WAILDiscriminatorConfig(GAILDiscriminatorConfig):
    """WAIL's WGAN-GP critic, ``kind: wail``: the GAIL MLP trained as a critic, with the WGAN-GP
    Adam setting and penalty (Gulrajani et al.)."""

    kind: str = "wail"
    adam_betas: list[float] = spec_field([0.5, 0.9], List(Float(0, 1, hi_open=True), length=2))
    """Adam betas."""
    gp_coeff: float = spec_field(10.0, COEFF)
    """Gradient penalty λ."""


@dataclass
class AIRLDiscriminatorConfig(GAILDiscriminatorConfig):
    """AIRL's ``f = g + γ h(s') − h(s)`` (Fu et al. 2018), ``kind: airl``; ``γ`` is the RL discount."""

    kind: str = "airl"
    state_only: bool = spec_field(False, Bool())
    """g(s) instead of g(s, a) (the disentangled reward)."""
    shaping_hidden_sizes: list[int] | None = spec_field(None, Nullable(SIZES))
    """Widths of the shaping potential h(s) (null: hidden_sizes)."""


@dataclass
class VAILDiscriminatorConfig(GAILDiscriminatorConfig):
    """VAIL's bottlenecked discriminator (Peng et al. 2019), ``kind: vail``."""

    kind: str = "vail"
    latent_dim: int = spec_field(32, WIDTH)
    """Size of the bottleneck z."""
    information_constraint: float = spec_field(0.5, Float(0, MAGNITUDE.hi))
    """I_c of β (KL − I_c) (nats; bounded as the other reward-scale values)."""
    beta_lr: float = spec_field(1e-5, Float(0, 1))
    """α_β of β ← max(0, β + α_β (KL − I_c)) (at most 1: β is an O(1) loss weight, and a dual step of 1
    per nat of excess KL already moves it by its own size each update; VAIL: 1e-5)."""
    beta_init: float = spec_field(0.0, COEFF)
    """Initial β (a discriminator buffer, checkpointed)."""


class KindView(Mapping[str, T]):
    """One field of each registered kind's record
    (:data:`~torchrl_fmirl.training.discriminator_kinds.DISCRIMINATOR_KINDS`), by kind: read-only,
    and read at each access, so a kind registered later is in it. ``where``: only the kinds whose
    record has that flag set. It lives here, below the registry, because
    :data:`DISCRIMINATOR_CONFIGS` is one."""

    def __init__(self, field: str, where: str | None = None):
        self._field, self._where = field, where

    def _records(self) -> dict[str, Any]:
        # imported here: the registry's module imports this one for the config classes
        from torchrl_fmirl.training.discriminator_kinds import DISCRIMINATOR_KINDS

        return {k: r for k, r in DISCRIMINATOR_KINDS.items() if self._where is None or getattr(r, self._where)}

    def __getitem__(self, kind: str) -> T:
        return getattr(self._records()[kind], self._field)

    def __iter__(self) -> Iterator[str]:
        return iter(self._records())

    def __len__(self) -> int:
        return len(self._records())

    def __repr__(self) -> str:
        return f"KindView({self._field!r}: {dict(self)!r})"


DISCRIMINATOR_CONFIGS: KindView[type[DiscriminatorConfig]] = KindView("config")
"""Each registered kind's dataclass, the shipped ones' and those of
:func:`~torchrl_fmirl.training.discriminator_kinds.register_discriminator_kind`."""


def discriminator_specs(kind: str, prefix: str = "discriminator.") -> dict[str, Spec]:
    """``{"discriminator.<key>": spec}`` for every key of ``kind``'s config, ``kind`` itself a
    :class:`Choice` of that one kind (a section whose ``kind`` was changed by hand fails)."""
    cls = DISCRIMINATOR_CONFIGS[kind]
    specs: dict[str, Spec] = {f"{prefix}kind": Choice((kind,))}
    for f in fields(cls):
        if f.name != "kind":
            specs[prefix + f.name] = f.metadata["spec"]
    return specs


def store_discriminator_config(kind: str, cls: type[DiscriminatorConfig]) -> None:
    """Store ``cls`` as the option ``discriminator/<kind>`` of Hydra's ConfigStore."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="discriminator", name=kind, node=cls)


def register_discriminator_configs() -> None:
    """Store each registered kind's dataclass as the option ``discriminator/<kind>`` of Hydra's
    ConfigStore (idempotent; called when :mod:`torchrl_fmirl.training` is imported)."""
    for kind, cls in DISCRIMINATOR_CONFIGS.items():
        store_discriminator_config(kind, cls)
