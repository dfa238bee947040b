"""VAIL's discriminator (Peng et al., 2019): a variational information bottleneck
``z ~ q(z | s, a)`` in front of the logit."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torchrl.modules import MLP

from torchrl_fmirl.modules.base import StateActionDiscriminator

LOG_STD_MIN, LOG_STD_MAX = -10.0, 5.0  # keeps exp(2 log σ) and the KL finite for any weights


def gaussian_kl(mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """``KL(N(μ, σ²) ‖ N(0, I))`` per sample, summed over the latent dim: ``(*B, k) → (*B,)``."""
    # KL of diagonal Gaussians to the standard normal prior p(z) of Eq. 41
    return 0.5 * (mu.pow(2) + (2 * log_std).exp() - 1.0 - 2 * log_std).sum(-1)


class VAILDiscriminator(StateActionDiscriminator):
    """``D(s, a) = σ(f_ψ(z))``, ``z ~ q_ψ(z | s, a) = N(μ(x), diag σ(x)²)`` (Eq. 40 of the
    paper's Appendix G), ``x`` the joint normalized ``(state, action)``.

    - :meth:`encode`: ``(μ, log σ)``, each ``(*B, latent_dim)`` (an MLP encoder; ``log σ`` is
      clamped to ``[-10, 5]``).
    - :meth:`latent_logit`: ``(logit, μ, log σ)`` with ``z`` sampled by reparameterization
      (``sample=True``, training) or ``z = μ`` (``sample=False``).
    - :meth:`logit`: ``z = μ`` by default, the deterministic score used for the reward
      (``−log(1 − D)``, as GAIL's) and the gradient penalty.
    - :meth:`kl`: ``KL(q(z | s, a) ‖ N(0, I))``, ``(*B,)`` (Eq. 41).

    The bottleneck's Lagrange multiplier ``β`` is the buffer ``beta`` of this module (so
    checkpointing the discriminator keeps it); :class:`~torchrl_fmirl.objectives.VAILDiscriminatorLoss`
    uses and updates it.

    Args:
        observation_dim, action_dim: input sizes.
        latent_dim: size of ``z`` (Peng et al.: 512 for motion imitation; default 32).
        hidden_sizes: encoder MLP widths (default 2 × 256).
        head_hidden_sizes: widths of the head ``z → logit`` (``()``: linear, as Peng et al.).
        activation: hidden activation class.
        beta_init: initial ``β`` >= 0 (Peng et al.: 0).
        **kwargs: normalization and action-bound options of :class:`StateActionDiscriminator`.

    Examples:
        >>> import torch
        >>> from torchrl_fmirl import VAILDiscriminator
        >>> disc = VAILDiscriminator(4, 2, hidden_sizes=(32,), latent_dim=8)
        >>> disc.logit(torch.randn(6, 4), torch.rand(6, 2)).shape
        torch.Size([6])
    """

    # buffers (registered in __init__), declared for the type checker
    beta: torch.Tensor

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        latent_dim: int = 32,
        hidden_sizes: Sequence[int] = (256, 256),
        head_hidden_sizes: Sequence[int] = (),
        activation: type[nn.Module] = nn.Tanh,
        beta_init: float = 0.0,
        **kwargs,
    ):
        super().__init__(observation_dim, action_dim, **kwargs)
        if int(latent_dim) < 1:
            raise ValueError(f"latent_dim must be >= 1, got {latent_dim}.")
        if not beta_init >= 0:
            raise ValueError(f"beta_init must be >= 0, got {beta_init}.")
        self.latent_dim = int(latent_dim)
        self.encoder = MLP(
            in_features=observation_dim + action_dim, out_features=2 * self.latent_dim,
            num_cells=list(hidden_sizes), activation_class=activation,
        )
        self.head = MLP(
            in_features=self.latent_dim, out_features=1, num_cells=list(head_hidden_sizes), activation_class=activation,
        )
        self.register_buffer("beta", torch.tensor(float(beta_init)))

    def encode(self, observation: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(μ, log σ)`` of ``q(z | s, a)``, each ``(*B, latent_dim)``."""
        self.check_inputs(observation, action)
        mu, log_std = self.encoder(self.normalize(observation, action)).chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def latent_logit(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        *,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(logit (*B,), μ, log σ)``; ``z = μ + σ ε`` if ``sample`` else ``z = μ``."""
        mu, log_std = self.encode(observation, action)
        z = mu
        if sample:
            eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
            z = mu + log_std.exp() * eps  # Eq. 40: z ~ q(z | s, a), reparameterized
        return self.head(z).squeeze(-1), mu, log_std

    def logit(  # type: ignore[override]  # its own estimator option
            self, observation: torch.Tensor, action: torch.Tensor, *, sample: bool = False) -> torch.Tensor:
        """``(*B,)`` logits, from ``z = μ`` unless ``sample``."""
        return self.latent_logit(observation, action, sample=sample)[0]

    def kl(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``KL(q(z | s, a) ‖ N(0, I))`` per sample, ``(*B,)``."""
        return gaussian_kl(*self.encode(observation, action))
