"""The paper's behaviour-cloning baselines (Appendix G): Flow-Matching Policy (FP) and
Diffusion Policy (DP), as torchrl pieces.

Both model ``π(a | s)`` with a generative model over the ACTION, conditioned on the
(normalized) state, trained by supervised regression on the demonstrations only:

- **FP** (Eq. 37–38): straight path ``a_t = (1 − t)·a_0 + t·a_1``, ``a_0 ~ N(0, I)``,
  ``a_1`` the expert action; the network ``v_θ(a_t, t, s)`` regresses ``a_1 − a_0``.
  Acting integrates ``da/dt = v_θ`` from ``t = 0`` to ``1`` with ``steps`` Euler steps
  (paper: 100), via torchrl's :class:`~torchrl.modules.FlowMatchingModel`.
- **DP** (Eq. 34–36): DDPM with ``T`` steps, linear or cosine ``β`` schedule,
  ``a_t = √ᾱ_t a_0 + √(1 − ᾱ_t) ε``; the network ``ε_θ(a_t, t, s)`` regresses ``ε``.
  Acting runs the ancestral (DDPM) reverse chain from ``a_T ~ N(0, I)``.

Pieces:

- the action models and actors (:mod:`~torchrl_fmirl.baselines.action_models`, with how they act
  deterministically or not): :class:`~torchrl_fmirl.baselines.action_models.StateConditionedField`,
  :class:`~torchrl_fmirl.baselines.action_models.FlowMatchingActionModel` /
  :class:`~torchrl_fmirl.baselines.action_models.DiffusionActionModel`,
  :class:`~torchrl_fmirl.baselines.action_models.FlowMatchingBCPolicy` /
  :class:`~torchrl_fmirl.baselines.action_models.DiffusionBCPolicy`; :func:`make_bc_policy` builds one.
- :class:`FlowMatchingBCLoss` / :class:`DDPMBCLoss`: torchrl ``LossModule`` s writing
  ``loss_bc`` (keys configurable with ``set_keys(observation=..., action=...)``), each the mean of
  its equation's per-sample error (:func:`flow_matching_bc_error`, :func:`diffusion_bc_error`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from torchrl_fmirl._validation import check_last_dim, get_key
from torchrl_fmirl.baselines.action_models import (
    ActionModel,
    DiffusionActionModel,
    DiffusionBCPolicy,
    FlowMatchingActionModel,
    FlowMatchingBCPolicy,
)
from torchrl_fmirl.modules.flow_path import interpolate, target_velocity


# --------------------------------------------------------------------------------- losses
def read_observation_action(tensordict: TensorDictBase, observation_key: NestedKey, action_key: NestedKey,
                            model: ActionModel, what: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The (detached) raw observation ``(*B, ds)`` and float action ``(*B, da)`` a loss reads,
    checked against ``model``'s sizes and each other (``ValueError`` naming the problem)."""
    obs = get_key(tensordict, observation_key, what).detach()
    act = get_key(tensordict, action_key, what).detach().float()
    check_last_dim(obs, model.observation_dim, "observation")
    check_last_dim(act, model.action_dim, "action")
    if obs.shape[:-1] != act.shape[:-1]:
        raise ValueError(f"observation and action batch shapes differ: {tuple(obs.shape[:-1])} vs "
                         f"{tuple(act.shape[:-1])}.")
    if act.shape[:-1].numel() == 0:
        raise ValueError(f"{what}: empty batch.")
    return obs, act


def flow_matching_bc_error(model: FlowMatchingActionModel, observation_norm: torch.Tensor, action: torch.Tensor,
                           noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Eq. 38 per sample ``(*B,)``: ``‖v_θ(a_t, t, s) − (a_1 − a_0)‖²`` summed over action dimensions,
    ``a_t = (1 − t) a_0 + t a_1``, for the expert action ``a_1`` ``(*B, da)``, the noise ``a_0``
    ``(*B, da)``, the time ``t`` ``(*B,)`` and the normalized state ``(*B, ds)``."""
    v = model.velocity(interpolate(noise, action, t), observation_norm, t)
    return (v - target_velocity(noise, action)).pow(2).sum(-1)


def diffusion_bc_error(model: DiffusionActionModel, observation_norm: torch.Tensor, action: torch.Tensor,
                       k: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """Eq. 36 per sample ``(*B,)``: ``‖ε_θ(√ᾱ_k a_0 + √(1−ᾱ_k) ε, k, s) − ε‖²`` summed over action
    dimensions, for the expert action ``a_0`` ``(*B, da)``, the step ``k`` ``(*B,)`` (long), the noise
    ``ε`` ``(*B, da)`` and the normalized state ``(*B, ds)``."""
    pred = model.predict_noise(model.add_noise(action, k, noise), observation_norm, k)
    return (pred - noise).pow(2).sum(-1)


def _reduce(per_sample: torch.Tensor, reduction: str) -> torch.Tensor:
    if reduction == "mean":
        return per_sample.mean()
    if reduction == "sum":
        return per_sample.sum()
    return per_sample


class _BCLossBase(LossModule):
    @dataclass
    class _AcceptedKeys:
        """Keys read from the input tensordict.

        Attributes:
            observation: the RAW expert observation (the policy normalizes it); defaults to
                ``"observation"``.
            action: the expert action; defaults to ``"action"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    _model_type: type = ActionModel

    def __init__(self, actor_network: TensorDictModule | nn.Module, *, reduction: str = "mean"):
        super().__init__()
        model = getattr(actor_network, "module", actor_network)
        if not isinstance(model, self._model_type):
            raise TypeError(f"{type(self).__name__} needs a {self._model_type.__name__} (or an actor wrapping one), "
                            f"got {type(model).__name__}.")
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}.")
        self.actor_network = actor_network  # the live actor: the loss's parameters ARE the policy's
        self.model = model
        self.reduction = reduction

    @property
    def in_keys(self):
        return [self.tensor_keys.observation, self.tensor_keys.action]

    @property
    def out_keys(self):
        return ["loss_bc"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _inputs(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        obs, act = read_observation_action(tensordict, self.tensor_keys.observation, self.tensor_keys.action,
                                           self.model, type(self).__name__)
        return self.model.normalize(obs), act


class FlowMatchingBCLoss(_BCLossBase):
    """FP loss (Eq. 38): ``E_{t~U[0,1], a_0~N(0,I), (s,a_1)~D_E} ‖v_θ(a_t, t, s) − (a_1 − a_0)‖²``
    with ``a_t = (1 − t) a_0 + t a_1``. The squared norm is summed over action dimensions and
    reduced over the batch (``reduction``: mean | sum | none → shape of the batch).

    Output: ``loss_bc``. Only the policy's parameters receive gradients (the inputs are
    detached). Example::

        policy = FlowMatchingBCPolicy(ds, da, low=-1, high=1)
        policy.module.fit_normalization(demos["observation"])
        loss = FlowMatchingBCLoss(policy)
        loss(demos[:256])["loss_bc"].backward()
    """

    _model_type = FlowMatchingActionModel

    def draw(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The loss's random draws for expert actions ``(*B, da)``: ``a_0 ~ N(0, I)`` ``(*B, da)``
        and ``t ~ U[0, 1]`` ``(*B,)``, in this order from torch's global generator."""
        return torch.randn_like(action), torch.rand(action.shape[:-1], device=action.device)

    def per_sample(self, observation_norm: torch.Tensor, action: torch.Tensor, noise: torch.Tensor,
                   t: torch.Tensor) -> torch.Tensor:
        """Eq. 38's error per sample ``(*B,)`` at given draws (:meth:`draw`); ``observation_norm``
        is the normalized state (``model.normalize``)."""
        return flow_matching_bc_error(self.model, observation_norm, action, noise, t)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, a1 = self._inputs(tensordict)
        per_sample = self.per_sample(obs, a1, *self.draw(a1))
        return TensorDict({"loss_bc": _reduce(per_sample, self.reduction)}, batch_size=[])


class DDPMBCLoss(_BCLossBase):
    """DP loss (Eq. 36): ``E_{k~U{0..T−1}, ε~N(0,I), (s,a_0)~D_E} ‖ε_θ(√ᾱ_k a_0 + √(1−ᾱ_k) ε, k, s) − ε‖²``
    (squared norm over action dimensions, ``reduction`` over the batch). Output: ``loss_bc``.

    Not ``torchrl.objectives.DiffusionBCLoss``: that one has a fixed linear schedule, feeds the raw
    integer step to the network and writes ``loss_diffusion_bc``; this one reads the policy's
    :class:`DiffusionActionModel` (its schedule and step embedding)."""

    _model_type = DiffusionActionModel

    def draw(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The loss's random draws for expert actions ``(*B, da)``: the step ``k ~ U{0..T−1}``
        ``(*B,)`` and ``ε ~ N(0, I)`` ``(*B, da)``, in this order from torch's global generator."""
        k = torch.randint(self.model.num_steps, action.shape[:-1], device=action.device)
        return k, torch.randn_like(action)

    def per_sample(self, observation_norm: torch.Tensor, action: torch.Tensor, k: torch.Tensor,
                   noise: torch.Tensor) -> torch.Tensor:
        """Eq. 36's error per sample ``(*B,)`` at given draws (:meth:`draw`)."""
        return diffusion_bc_error(self.model, observation_norm, action, k, noise)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, a0 = self._inputs(tensordict)
        per_sample = self.per_sample(obs, a0, *self.draw(a0))
        return TensorDict({"loss_bc": _reduce(per_sample, self.reduction)}, batch_size=[])


def make_bc_policy(kind: str, observation_dim: int, action_dim: int, *, low=-1.0, high=1.0,
                   **kwargs) -> TensorDictModule:
    """``"fp"`` → :class:`FlowMatchingBCPolicy`, ``"dp"`` → :class:`DiffusionBCPolicy` (kwargs passed on)."""
    if kind == "fp":
        return FlowMatchingBCPolicy(observation_dim, action_dim, low=low, high=high, **kwargs)
    if kind == "dp":
        return DiffusionBCPolicy(observation_dim, action_dim, low=low, high=high, **kwargs)
    raise ValueError(f"Unknown BC policy {kind!r}; expected 'fp' or 'dp'.")


def make_bc_loss(policy: TensorDictModule, **kwargs) -> LossModule:
    """The loss matching ``policy``'s model."""
    model = getattr(policy, "module", policy)
    if isinstance(model, FlowMatchingActionModel):
        return FlowMatchingBCLoss(policy, **kwargs)
    if isinstance(model, DiffusionActionModel):
        return DDPMBCLoss(policy, **kwargs)
    raise TypeError(f"no BC loss for {type(model).__name__}.")
