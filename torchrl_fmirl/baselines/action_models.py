"""The action models of the behaviour-cloning baselines FP and DP (:mod:`~torchrl_fmirl.baselines.bc`
holds their losses): ``π(a | s)`` as a generative model over the action, conditioned on the
normalized state.

- :class:`StateConditionedField`: the residual MLP ``f(a_t, t, s)`` shared by both (sinusoidal
  time embedding, or the authors' two-feature one, and residual blocks of the teacher's field).
- :class:`FlowMatchingActionModel` / :class:`DiffusionActionModel`: plain ``nn.Module`` s,
  ``raw observation (*B, ds) -> action (*B, da)``; they hold the expert observation
  statistics (``fit_normalization``) and clip the action to the env bounds.
- :class:`FlowMatchingBCPolicy` / :class:`DiffusionBCPolicy`: ``TensorDictModule`` actors,
  ``in_keys=["observation"]``, ``out_keys=["action"]``.

Deterministic vs stochastic acting (the choice is the caller's, through torchrl's exploration
type, e.g. ``evaluate_policy(deterministic=...)``):

- ``ExplorationType.RANDOM`` (or none set): a sample of ``π(a | s)``: FP integrates from
  ``a_0 ~ N(0, I)``, DP runs ancestral sampling (fresh noise at every reverse step, posterior
  variance ``β̃_t``).
- ``DETERMINISTIC`` / ``MODE`` / ``MEAN`` / ``MEDIAN``: the initial noise is fixed to ZEROS
  (the mode of the prior). FP integrates the same ODE from ``a_0 = 0``; DP cannot be
  deterministic with ancestral sampling, so it runs the deterministic DDIM (η = 0) chain
  from ``a_T = 0`` over the same ``T`` steps with the same ε-network (the discretized
  probability-flow ODE). The result is one fixed action per state (repeatable), not a
  sample: for a multimodal ``π(· | s)`` it is whichever mode the origin flows to.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import torch
from tensordict.nn import InteractionType, TensorDictModule, interaction_type
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import FlowMatchingModel

from torchrl_fmirl._validation import check_finite, check_last_dim
from torchrl_fmirl.modules.vector_field import ResidualBlock, SinusoidalTimeEmbedding

Schedule = Literal["linear", "cosine"]
_DETERMINISTIC = (InteractionType.DETERMINISTIC, InteractionType.MODE, InteractionType.MEAN, InteractionType.MEDIAN)


def acting_deterministically() -> bool:
    """Whether the current torchrl/tensordict exploration type asks for a deterministic action."""
    return interaction_type() in _DETERMINISTIC


# --------------------------------------------------------------------------------- network
class TwoFeatureTimeEmbedding(nn.Module):
    """``t`` ``(*B,)`` → ``(*B, out_dim)``: ``Linear(1, 64)``, SiLU, ``Linear(64, 2)``, a LayerNorm over
    those 2 features, then ``Linear(2, out_dim)``. The time input of the authors' FP network,
    where the 2 features are concatenated to the field's input (the same as adding their linear
    map to the input projection, as here). A LayerNorm over 2 features returns ``±(1, −1)`` up to
    its affine part: one feature that saturates within a small range of ``t``."""

    def __init__(self, out_dim: int, width: int = 64):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(1, width), nn.SiLU(), nn.Linear(width, 2), nn.LayerNorm(2))
        self.out = nn.Linear(2, out_dim)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.out(self.mlp(t.unsqueeze(-1)))


class StateConditionedField(nn.Module):
    """Residual MLP ``f(a_t, t, s)`` over actions: the FP velocity or the DP noise predictor.

    ``a_t`` ``(*B, da)`` and the normalized state ``s`` ``(*B, ds)`` are concatenated and
    projected to ``hidden_dim``, the embedding of ``t`` ``(*B,)`` (in ``[0, 1]``) is added, then
    ``num_layers`` residual blocks and a LayerNorm + linear head give ``(*B, da)``.

    ``time_embedding``: ``"sinusoidal"`` (:class:`SinusoidalTimeEmbedding`, ``num_time_frequencies``
    Fourier features) or ``"two_feature"`` (:class:`TwoFeatureTimeEmbedding`, the authors' FP:
    an MLP of ``t`` to 2 features and a LayerNorm over them, which leaves about one saturating
    feature, so the field barely tells the times of the ODE apart).
    """

    def __init__(self, observation_dim: int, action_dim: int, hidden_dim: int = 256, num_layers: int = 4, *,
                 num_time_frequencies: int = 32, time_embedding: str = "sinusoidal"):
        super().__init__()
        if min(observation_dim, action_dim, hidden_dim, num_layers) < 1:
            raise ValueError("observation_dim, action_dim, hidden_dim and num_layers must be positive, got "
                             f"{observation_dim}, {action_dim}, {hidden_dim}, {num_layers}.")
        self.observation_dim, self.action_dim = observation_dim, action_dim
        self.input_proj = nn.Linear(action_dim + observation_dim, hidden_dim)
        self.time_embedding: nn.Module
        if time_embedding == "sinusoidal":
            self.time_embedding = SinusoidalTimeEmbedding(hidden_dim, num_time_frequencies)
        elif time_embedding == "two_feature":
            self.time_embedding = TwoFeatureTimeEmbedding(hidden_dim)
        else:
            raise ValueError(f"time_embedding must be 'sinusoidal' or 'two_feature', got {time_embedding!r}.")
        self.blocks = nn.Sequential(*(ResidualBlock(hidden_dim) for _ in range(num_layers)))
        self.head = nn.Sequential(nn.LayerNorm(hidden_dim), nn.Linear(hidden_dim, action_dim))

    def forward(self, action: torch.Tensor, observation: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        h = self.input_proj(torch.cat((action, observation), dim=-1)) + self.time_embedding(t)
        return self.head(self.blocks(h))

    @torch.no_grad()
    def conditioned(self, observation: torch.Tensor,
                    times: torch.Tensor) -> Callable[[torch.Tensor, int], torch.Tensor]:
        """``(a, k) -> f(a, times[k], s)`` for a fixed state batch ``(*B, ds)`` and time grid ``(K,)``,
        inference only: the state's share of the input projection (with its bias) and the K time
        embeddings are computed once, so each of an ODE's or a reverse chain's K steps runs the
        action's share of the input projection, the blocks and the head. The same function as
        :meth:`forward` up to float rounding (the projection's sum is split in two)."""
        da = self.action_dim
        weight, bias = self.input_proj.weight, self.input_proj.bias
        w_action, w_state = weight[:, :da], weight[:, da:]
        base = torch.nn.functional.linear(observation, w_state, bias)  # (*B, H)
        embedded = self.time_embedding(times)  # (K, H)
        w_action_t = w_action.t()

        def field(action: torch.Tensor, k: int) -> torch.Tensor:
            h = base + embedded[k] + action @ w_action_t
            return self.head(self.blocks(h))

        return field


class _ConcatVelocity(nn.Module):
    """Adapter to torchrl's ``FlowMatchingModel`` interface: ``cat(s, a, t) -> v``."""

    def __init__(self, field: StateConditionedField):
        super().__init__()
        self.field = field

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.field
        obs, act, t = x.split([f.observation_dim, f.action_dim, 1], dim=-1)
        return f(act, obs, t.squeeze(-1))


# --------------------------------------------------------------------------------- models
class ActionModel(nn.Module):
    """Shared state: expert observation statistics and the action bounds."""

    def __init__(self, field: StateConditionedField, low, high):
        super().__init__()
        ds, da = field.observation_dim, field.action_dim
        self.observation_dim, self.action_dim = ds, da
        low = torch.as_tensor(low, dtype=torch.float32).reshape(-1).expand(da).clone()
        high = torch.as_tensor(high, dtype=torch.float32).reshape(-1).expand(da).clone()
        if not (low < high).all():
            raise ValueError(f"action bounds need low < high, got {low.tolist()} and {high.tolist()}.")
        #: acting without autograd runs the field conditioned once per call on the states and the
        #: time grid (StateConditionedField.conditioned): the same actions up to float rounding;
        #: False: one full field pass per step (with autograd always)
        self.fast_inference = True
        self.register_buffer("obs_loc", torch.zeros(ds))
        self.register_buffer("obs_scale", torch.ones(ds))
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)

    @torch.no_grad()
    def fit_normalization(self, observation: torch.Tensor, *, eps: float = 1e-6) -> ActionModel:
        """Store mean/std of the (expert) observations; dimensions with std < ``eps`` keep scale 1."""
        observation = observation.reshape(-1, observation.shape[-1]).float()
        check_last_dim(observation, self.observation_dim, "observation")
        if observation.shape[0] == 0:
            raise ValueError("fit_normalization got an empty observation batch.")
        check_finite(observation, "observation")
        std = observation.std(0, unbiased=False)
        self.obs_loc.copy_(observation.mean(0))
        self.obs_scale.copy_(torch.where(std < eps, torch.ones_like(std), std))
        return self

    def normalize(self, observation: torch.Tensor) -> torch.Tensor:
        return (observation.float() - self.obs_loc) / self.obs_scale

    def clip(self, action: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(action, self.action_high), self.action_low)

    def initial_noise(self, observation: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        if noise is not None:
            return noise.float()
        shape = (*observation.shape[:-1], self.action_dim)
        if acting_deterministically():
            return observation.new_zeros(shape, dtype=torch.float32)
        return torch.randn(shape, device=observation.device)


class FlowMatchingActionModel(ActionModel):
    """FP: raw observation ``(*B, ds)`` → action ``(*B, da)`` by Euler integration of
    ``da/dt = v_θ(a, t, s)`` from ``a_0`` (zeros when acting deterministically, else
    ``N(0, I)``; or the ``noise`` argument) over ``steps`` steps, clipped to the bounds."""

    def __init__(self, field: StateConditionedField, *, steps: int = 100, low=-1.0, high=1.0):
        super().__init__(field, low, high)
        self.sampler = FlowMatchingModel(_ConcatVelocity(field), field.action_dim, steps,
                                         low=self.action_low.clone(), high=self.action_high.clone())

    @property
    def field(self) -> StateConditionedField:  # registered once, inside the sampler
        return self.sampler.velocity_network.field

    @property
    def steps(self) -> int:
        return self.sampler.num_steps

    @steps.setter
    def steps(self, value: int) -> None:
        if int(value) < 1:
            raise ValueError(f"steps must be >= 1, got {value}.")
        self.sampler.num_steps = int(value)

    def velocity(self, action: torch.Tensor, observation_norm: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.field(action, observation_norm, t)

    def integrate(self, observation: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """The UNCLIPPED Euler solution ``a_1 = Φ_θ(a_0 = noise; s)`` ``(*B, da)`` of the raw
        observation ``(*B, ds)``: differentiable in θ and in ``noise`` (the reparameterised
        sample the online FM-policy losses of :mod:`torchrl_fmirl.baselines.fm_policy` use)."""
        return self.sampler.integrate(self.normalize(observation), noise.float())

    def forward(self, observation: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        if self.fast_inference and not torch.is_grad_enabled():
            return self.clip(self.euler_no_grad(self.normalize(observation), self.initial_noise(observation, noise)))
        return self.sampler(self.normalize(observation), self.initial_noise(observation, noise))

    @torch.no_grad()
    def euler_no_grad(self, observation_norm: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The sampler's Euler solution (unclipped) ``a ← a + v(a, k/K, s)/K``, ``k = 0..K−1``, with
        the field conditioned once on the states and the time grid (:meth:`StateConditionedField.conditioned`)."""
        k_steps = self.steps
        times = torch.tensor([k / k_steps for k in range(k_steps)], dtype=torch.float32, device=action.device)
        field = self.field.conditioned(observation_norm, times)
        for k in range(k_steps):
            action = action + field(action, k) / k_steps
        return action


def make_beta_schedule(num_steps: int, schedule: Schedule = "cosine", *, beta_start: float | None = None,
                       beta_end: float | None = None, cosine_offset: float = 0.008,
                       max_beta: float = 0.999) -> torch.Tensor:
    """``β_1..β_T`` (float64).

    - ``"linear"``: ``linspace(β_start, β_end, T)``; the defaults are DDPM's 1e-4 → 0.02 for
      T = 1000, scaled by 1000/T (Nichol & Dhariwal 2021) so that ``ᾱ_T ≈ 0`` for any ``T``
      (unscaled, T = 100 leaves ``ᾱ_T ≈ 0.37``: the chain would not start from noise).
    - ``"cosine"``: ``ᾱ(t) = cos²(((t/T) + s)/(1 + s) · π/2)``, ``β_t = 1 − ᾱ_t/ᾱ_{t−1}``
      capped at ``max_beta`` (Nichol & Dhariwal 2021; Diffusion Policy's ``squaredcos_cap_v2``).
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}.")
    if schedule == "linear":
        scale = 1000.0 / num_steps
        b0 = scale * 1e-4 if beta_start is None else beta_start
        b1 = min(scale * 0.02, max_beta) if beta_end is None else beta_end
        if not 0 < b0 <= b1 < 1:
            raise ValueError(f"linear schedule needs 0 < beta_start <= beta_end < 1, got {b0}, {b1}.")
        return torch.linspace(b0, b1, num_steps, dtype=torch.float64)
    if schedule == "cosine":
        t = torch.arange(num_steps + 1, dtype=torch.float64) / num_steps
        f = torch.cos((t + cosine_offset) / (1 + cosine_offset) * math.pi / 2) ** 2
        return (1 - f[1:] / f[:-1]).clamp(max=max_beta)
    raise ValueError(f"Unknown beta schedule {schedule!r}; expected 'linear' or 'cosine'.")


class DiffusionActionModel(ActionModel):
    """DP: raw observation ``(*B, ds)`` → action ``(*B, da)`` by the DDPM reverse chain.

    Timesteps are indexed ``k = 0..T−1`` (the paper's ``t = k + 1``); the network sees
    ``(k + 1)/T ∈ (0, 1]``. Each reverse step predicts ``ε``, forms ``â_0`` (clipped to the
    action bounds when ``clip_sample``, as Diffusion Policy's scheduler does), and steps to
    the posterior ``q(a_{k−1} | a_k, â_0)``: ancestral (variance ``β̃_k``) when sampling,
    DDIM η = 0 when acting deterministically (see the module docstring). Outputs are clipped.
    """

    def __init__(self, field: StateConditionedField, *, num_steps: int = 100, schedule: Schedule = "cosine",
                 beta_start: float | None = None, beta_end: float | None = None, clip_sample: bool = True,
                 low=-1.0, high=1.0):
        super().__init__(field, low, high)
        self.field = field
        self.num_steps = int(num_steps)
        self.schedule = schedule
        self.clip_sample = bool(clip_sample)
        betas = make_beta_schedule(self.num_steps, schedule, beta_start=beta_start, beta_end=beta_end)
        alphas = 1 - betas
        abar = torch.cumprod(alphas, 0)
        abar_prev = torch.cat((abar.new_ones(1), abar[:-1]))
        buffers = {
            "betas": betas, "alphas": alphas, "alphas_cumprod": abar, "alphas_cumprod_prev": abar_prev,
            # posterior q(a_{k-1} | a_k, a_0) = N(c0 a_0 + ck a_k, β̃_k)
            "posterior_coef_x0": betas * abar_prev.sqrt() / (1 - abar),
            "posterior_coef_xt": (1 - abar_prev) * alphas.sqrt() / (1 - abar),
            "posterior_variance": betas * (1 - abar_prev) / (1 - abar),
        }
        for name, value in buffers.items():  # schedule: fixed, not saved (rebuilt from the config)
            self.register_buffer(name, value.float(), persistent=False)

    def network_time(self, k: torch.Tensor) -> torch.Tensor:
        return (k.float() + 1.0) / self.num_steps

    def add_noise(self, action: torch.Tensor, k: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Forward process (Eq. 36): ``a_k = √ᾱ_k a_0 + √(1 − ᾱ_k) ε``."""
        abar = self.alphas_cumprod[k].unsqueeze(-1)
        return abar.sqrt() * action + (1 - abar).sqrt() * noise

    def predict_noise(self, noisy_action: torch.Tensor, observation_norm: torch.Tensor,
                      k: torch.Tensor) -> torch.Tensor:
        return self.field(noisy_action, observation_norm, self.network_time(k))

    def forward(self, observation: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        obs = self.normalize(observation)
        deterministic = noise is None and acting_deterministically()
        x = self.initial_noise(observation, noise)
        batch = x.shape[:-1]
        fast = self.fast_inference and not torch.is_grad_enabled()
        if fast:  # the ε-network conditioned once on the states and the T network times
            steps = torch.arange(self.num_steps, device=x.device)
            field = self.field.conditioned(obs, self.network_time(steps))
        for k in range(self.num_steps - 1, -1, -1):
            if fast:
                eps = field(x, k)
            else:
                kk = torch.full(batch, k, dtype=torch.long, device=x.device)
                eps = self.predict_noise(x, obs, kk)
            abar = self.alphas_cumprod[k]
            x0 = (x - (1 - abar).sqrt() * eps) / abar.sqrt()
            if self.clip_sample:
                x0 = self.clip(x0)
            if deterministic:  # DDIM, η = 0: keep the (re-derived) noise direction, no fresh noise
                eps = (x - abar.sqrt() * x0) / (1 - abar).sqrt()
                abar_prev = self.alphas_cumprod_prev[k]
                x = abar_prev.sqrt() * x0 + (1 - abar_prev).sqrt() * eps
            else:  # DDPM ancestral step
                x = self.posterior_coef_x0[k] * x0 + self.posterior_coef_xt[k] * x
                if k > 0:
                    x = x + self.posterior_variance[k].sqrt() * torch.randn_like(x)
        return self.clip(x)


# --------------------------------------------------------------------------------- actors
class FlowMatchingBCPolicy(TensorDictModule):
    """FP actor: ``"observation"`` (raw) → ``"action"``; the model is ``.module``
    (a :class:`FlowMatchingActionModel`). Fit the expert statistics with
    ``policy.module.fit_normalization(demos["observation"])``."""

    def __init__(self, observation_dim: int, action_dim: int, *, steps: int = 100, low=-1.0, high=1.0,
                 hidden_dim: int = 256, num_layers: int = 4, num_time_frequencies: int = 32,
                 time_embedding: str = "sinusoidal",
                 in_keys: list[NestedKey] | None = None, out_keys: list[NestedKey] | None = None):
        field = StateConditionedField(observation_dim, action_dim, hidden_dim, num_layers,
                                      num_time_frequencies=num_time_frequencies, time_embedding=time_embedding)
        super().__init__(FlowMatchingActionModel(field, steps=steps, low=low, high=high),
                         in_keys=in_keys or ["observation"], out_keys=out_keys or ["action"])


class DiffusionBCPolicy(TensorDictModule):
    """DP actor: ``"observation"`` (raw) → ``"action"``; the model is ``.module``
    (a :class:`DiffusionActionModel`)."""

    def __init__(self, observation_dim: int, action_dim: int, *, num_steps: int = 100,
                 schedule: Schedule = "cosine", clip_sample: bool = True, low=-1.0, high=1.0,
                 hidden_dim: int = 256, num_layers: int = 4, num_time_frequencies: int = 32,
                 time_embedding: str = "sinusoidal",
                 in_keys: list[NestedKey] | None = None, out_keys: list[NestedKey] | None = None):
        field = StateConditionedField(observation_dim, action_dim, hidden_dim, num_layers,
                                      num_time_frequencies=num_time_frequencies, time_embedding=time_embedding)
        model = DiffusionActionModel(field, num_steps=num_steps, schedule=schedule, clip_sample=clip_sample,
                                     low=low, high=high)
        super().__init__(model, in_keys=in_keys or ["observation"], out_keys=out_keys or ["action"])
