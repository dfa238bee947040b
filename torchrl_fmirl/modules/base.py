"""Shared state-action plumbing of every discriminator: normalization, action bounds, checks."""
from __future__ import annotations

import torch
from torch import nn
from torchrl.envs.transforms import ObservationNorm

from torchrl_fmirl._validation import check_finite, check_state_action


class StateActionDiscriminator(nn.Module):
    """Base of the discriminators (FM, DRAIL, GAIL, AIRL, WAIL, VAIL): the common interface
    the reward transform and the recipes rely on.

    - ``logit(observation, action, **estimator_options) -> (*batch,)``: the discriminator's
      logit, ``D = σ(logit)`` the probability of "expert"; subclasses implement it.
    - ``transition_inputs``: names of the extra per-transition inputs ``logit`` needs besides
      ``(s, a)`` (empty; AIRL: ``("next_observation", "done", "log_prob")``), which
      :class:`~torchrl_fmirl.transforms.FMRewardTransform` reads from its configured keys.
    - ``logit_is_probability``: ``False`` where the score is not a logit of a probability
      (WAIL's critic), so rewards built on ``D = σ(logit)`` are refused.
    - ``normalize`` / ``denormalize`` / ``split``: raw ``(observation, action)`` ↔ the joint
      model space ``x`` (stored statistics, fitted with :meth:`fit_normalization`).
    - ``observation_norm()``: a torchrl ``ObservationNorm`` with the same statistics.
    - ``set_action_bounds``: actions are clipped to the env's bounds before scoring.
    """

    transition_inputs: tuple[str, ...] = ()
    logit_is_probability: bool = True

    # buffers (registered in __init__), declared for the type checker
    observation_loc: torch.Tensor
    observation_scale: torch.Tensor
    action_loc: torch.Tensor
    action_scale: torch.Tensor
    action_low: torch.Tensor
    action_high: torch.Tensor

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        normalize_observations: bool = True,
        normalize_actions: bool = False,
        action_low: torch.Tensor | float | None = None,
        action_high: torch.Tensor | float | None = None,
    ):
        super().__init__()
        if observation_dim < 1 or action_dim < 1:
            raise ValueError(
                f"observation_dim and action_dim must be positive, got {observation_dim}, {action_dim}."
            )
        self.observation_dim = int(observation_dim)
        self.action_dim = int(action_dim)
        self.normalize_observations = normalize_observations
        self.normalize_actions = normalize_actions
        self.register_buffer("observation_loc", torch.zeros(observation_dim))
        self.register_buffer("observation_scale", torch.ones(observation_dim))
        self.register_buffer("action_loc", torch.zeros(action_dim))
        self.register_buffer("action_scale", torch.ones(action_dim))
        self.register_buffer("action_low", torch.full((action_dim,), -float("inf")))
        self.register_buffer("action_high", torch.full((action_dim,), float("inf")))
        if action_low is not None or action_high is not None:
            self.set_action_bounds(action_low, action_high)

    def check_inputs(self, observation: torch.Tensor, action: torch.Tensor) -> None:
        """Raise a clear ``ValueError`` on wrong dims, mismatched batches or NaN/inf."""
        check_state_action(observation, action, self.observation_dim, self.action_dim)

    def logit(self, observation: torch.Tensor, action: torch.Tensor, **estimator_options) -> torch.Tensor:
        raise NotImplementedError

    def probability(self, observation: torch.Tensor, action: torch.Tensor, **kwargs) -> torch.Tensor:
        """``D(s, a) = σ(logit)``: the probability that ``(s, a)`` is expert data."""
        return torch.sigmoid(self.logit(observation, action, **kwargs))

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The logit with the model's default settings, ``(*batch,)``."""
        return self.logit(observation, action)

    @property
    def input_dim(self) -> int:
        return self.observation_dim + self.action_dim

    # ------------------------------------------------------------------ normalization
    @torch.no_grad()
    def set_action_bounds(self, low=None, high=None) -> StateActionDiscriminator:
        """Clip actions to ``[low, high]`` (scalars or ``(action_dim,)``) before scoring."""
        if low is not None:
            self.action_low.copy_(torch.as_tensor(low, dtype=torch.float32).expand(self.action_dim))
        if high is not None:
            self.action_high.copy_(torch.as_tensor(high, dtype=torch.float32).expand(self.action_dim))
        if (self.action_low > self.action_high).any():
            raise ValueError("action_low must not exceed action_high.")
        return self

    @torch.no_grad()
    def fit_normalization(
        self, observation: torch.Tensor, action: torch.Tensor | None = None, *, eps: float = 1e-6
    ) -> StateActionDiscriminator:
        """Store mean/std of (expert) data; dimensions with std < ``eps`` keep scale 1."""
        observation = observation.reshape(-1, observation.shape[-1])
        if observation.shape[0] == 0:
            raise ValueError("fit_normalization got an empty observation batch.")
        check_finite(observation, "observation")
        if self.normalize_observations:
            self._set_stats("observation", observation, eps)
        if action is not None and self.normalize_actions:
            action = action.reshape(-1, action.shape[-1])
            check_finite(action, "action")
            self._set_stats("action", action, eps)
        return self

    def _set_stats(self, name: str, data: torch.Tensor, eps: float) -> None:
        loc, scale = getattr(self, f"{name}_loc"), getattr(self, f"{name}_scale")
        if data.shape[-1] != loc.shape[-1]:
            raise ValueError(f"{name} has {data.shape[-1]} features, expected {loc.shape[-1]}.")
        std = data.float().std(0, unbiased=False)
        loc.copy_(data.float().mean(0))
        scale.copy_(torch.where(std < eps, torch.ones_like(std), std))

    def normalize_observation(self, observation: torch.Tensor) -> torch.Tensor:
        """Raw ``(*batch, ds)`` observation → its model-space part (the first ``ds`` of ``x``)."""
        obs = observation.float()
        if self.normalize_observations:
            obs = (obs - self.observation_loc) / self.observation_scale
        return obs

    def normalize(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Raw ``(observation, action)`` → joint flow-space ``x``, shape ``(*batch, D)``."""
        obs = self.normalize_observation(observation)
        act = torch.maximum(torch.minimum(action.float(), self.action_high), self.action_low)
        if self.normalize_actions:
            act = (act - self.action_loc) / self.action_scale
        return torch.cat((obs, act), dim=-1)

    def split(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint ``x`` → ``(state part, action part)``, still in flow space."""
        return x[..., : self.observation_dim], x[..., self.observation_dim :]

    def denormalize(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Flow-space ``x`` → raw ``(observation, action)``."""
        obs, act = self.split(x)
        if self.normalize_observations:
            obs = obs * self.observation_scale + self.observation_loc
        if self.normalize_actions:
            act = act * self.action_scale + self.action_loc
        return obs, act

    def observation_norm(self, in_keys=("observation",), out_keys=None) -> ObservationNorm:
        """A torchrl ``ObservationNorm`` computing ``(obs − loc) / scale`` with this model's
        current statistics (a copy), for an env or a policy that must see the same state
        space as the generator."""
        if self.normalize_observations:
            loc, scale = self.observation_loc.clone(), self.observation_scale.clone()
        else:
            loc, scale = torch.zeros_like(self.observation_loc), torch.ones_like(self.observation_scale)
        return ObservationNorm(
            loc=loc, scale=scale, in_keys=list(in_keys),
            out_keys=None if out_keys is None else list(out_keys), standard_normal=True,
        )
