"""Online-updated flow-matching (FM) policies: the paper's case study (Section 4.4, Figure 6,
Table 5, Appendix D) as torchrl pieces: FM-PPO, FM-A2C and FPO.

All three act with ONE policy, :class:`FlowMatchingRLPolicy`: the FP behaviour-cloning model of
:mod:`torchrl_fmirl.baselines.action_models` (:class:`~torchrl_fmirl.baselines.action_models.FlowMatchingActionModel`,
the residual field ``v_θ(a_t, t, s)`` and torchrl's ``FlowMatchingModel`` Euler sampler) used as
a stochastic policy: ``ξ ~ N(0, I)``, ``a = Φ_θ(ξ; s)`` by ``K`` Euler steps of
``da/dt = v_θ(a, t, s)`` from ``t = 0`` to ``1`` (Eq. 19; the paper's "reparameterization
through the solver"). The executed action is ``clip(a)``; the losses use the unclipped ``a``.

The three losses are in :mod:`torchrl_fmirl.baselines.fm_policy_losses`, the log-density and
the conditional FM loss they score actions with in :mod:`torchrl_fmirl.baselines.fm_density`.
"""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP, ValueOperator

from torchrl_fmirl._validation import check_last_dim
from torchrl_fmirl.baselines.action_models import FlowMatchingActionModel, StateConditionedField


class FlowMatchingActionSampler(nn.Module):
    """``observation (*B, ds) → (clip(a), a, ξ)``, each ``(*B, da)``: the reparameterised
    sample ``a = Φ_θ(ξ; s)`` of a :class:`FlowMatchingActionModel` (its ``steps`` Euler steps)
    from ``ξ ~ N(0, I)``, or ``ξ = 0`` under a deterministic exploration type."""

    def __init__(self, model: FlowMatchingActionModel):
        super().__init__()
        if not isinstance(model, FlowMatchingActionModel):
            raise TypeError(f"FlowMatchingActionSampler needs a FlowMatchingActionModel, got {type(model).__name__}.")
        self.model = model

    def forward(self, observation: torch.Tensor):
        check_last_dim(observation, self.model.observation_dim, "observation")
        noise = self.model.initial_noise(observation, None)
        raw = self.model.integrate(observation, noise)  # Eq. 19: a = Φ_θ(ξ; s), Euler
        return self.model.clip(raw), raw, noise


class FlowMatchingRLPolicy(TensorDictModule):
    """The FM policy of FM-PPO, FM-A2C and FPO: ``in_keys=["observation"]`` →
    ``out_keys=["action", "fm_action", "fm_noise"]`` (clipped action, unclipped sample, initial
    noise; see the module docstring).

    The network and sampler are FP's (:class:`StateConditionedField` inside a
    :class:`FlowMatchingActionModel`, reachable as :attr:`model`), so a behaviour-cloned FP
    state dict (``FlowMatchingBCPolicy.module.state_dict()``) loads into ``policy.model``.
    The model normalizes its input with stored statistics (identity unless
    ``policy.model.fit_normalization(...)`` is called; the recipe feeds already-normalized
    observations instead).

    Args:
        observation_dim, action_dim: sizes of ``s`` and ``a``.
        steps: Euler steps ``K`` of the sampler (and of FM-PPO's log-density integral).
        low, high: action bounds (scalars or ``(da,)``).
        hidden_dim, num_layers, num_time_frequencies: the residual field's size.
        in_keys: ``[observation]``; out_keys: ``[action, fm_action, fm_noise]``.
    """

    def __init__(self, observation_dim: int, action_dim: int, *, steps: int = 10, low=-1.0, high=1.0,
                 hidden_dim: int = 128, num_layers: int = 2, num_time_frequencies: int = 16,
                 in_keys: list[NestedKey] | None = None, out_keys: list[NestedKey] | None = None):
        if int(steps) < 1:
            raise ValueError(f"steps must be >= 1, got {steps}.")
        in_keys = in_keys or ["observation"]
        out_keys = out_keys or ["action", "fm_action", "fm_noise"]
        if len(in_keys) != 1 or len(out_keys) != 3:
            raise ValueError(f"FlowMatchingRLPolicy takes 1 in_key and 3 out_keys (action, fm_action, fm_noise), "
                             f"got {in_keys} and {out_keys}.")
        field = StateConditionedField(observation_dim, action_dim, hidden_dim, num_layers,
                                      num_time_frequencies=num_time_frequencies)
        model = FlowMatchingActionModel(field, steps=steps, low=low, high=high)
        super().__init__(FlowMatchingActionSampler(model), in_keys=in_keys, out_keys=out_keys)

    @property
    def model(self) -> FlowMatchingActionModel:
        return self.module.model


def flow_model_of(actor) -> FlowMatchingActionModel:
    """The :class:`FlowMatchingActionModel` inside ``actor`` (a :class:`FlowMatchingRLPolicy`,
    a ``FlowMatchingBCPolicy``, a sampler, or the model itself)."""
    m = actor
    for _ in range(3):
        if isinstance(m, FlowMatchingActionModel):
            return m
        inner = getattr(m, "model", None)
        m = inner if inner is not None else getattr(m, "module", None)
    raise TypeError(f"expected a flow-matching policy (FlowMatchingRLPolicy, FlowMatchingBCPolicy or "
                    f"FlowMatchingActionModel), got {type(actor).__name__}.")


def make_action_value_network(observation_dim: int, action_dim: int, *, hidden_sizes=(256, 256),
                              activation: type[nn.Module] = nn.Tanh, observation_key: NestedKey = "observation",
                              action_key: NestedKey = "fm_action") -> ValueOperator:
    """FM-A2C's ``Q_φ(s, a)``: an MLP on ``cat(s, a)``, ``in_keys=[observation_key, action_key]``
    → ``"state_action_value"`` ``(*B, 1)``."""
    if observation_dim < 1 or action_dim < 1:
        raise ValueError(f"observation_dim and action_dim must be positive, got {observation_dim}, {action_dim}.")
    net = MLP(in_features=observation_dim + action_dim, out_features=1, num_cells=list(hidden_sizes),
              activation_class=activation)
    return ValueOperator(net, in_keys=[observation_key, action_key], out_keys=["state_action_value"])


# --------------------------------------------------------------------------------- estimators
