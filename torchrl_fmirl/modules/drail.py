"""DRAIL's discriminator (Lai et al., 2024): a class-conditional diffusion model (DDPM
ε-prediction) whose denoising losses under the two labels give the logit."""
from __future__ import annotations

import math

import torch

from torchrl_fmirl.modules.discriminator import FlowMatchingDiscriminator, fm_regression_error


def cosine_alpha_bar(t: torch.Tensor, s: float = 0.008) -> torch.Tensor:
    """Signal level ``ᾱ`` of the cosine schedule, with ``t = 1`` clean data and ``t = 0`` pure
    noise (the flow-matching convention, so the time samplers are shared)."""
    tau = 1.0 - t
    return torch.cos((tau + s) / (1 + s) * math.pi / 2).pow(2).clamp(1e-5, 1.0)


class DRAILDiscriminator(FlowMatchingDiscriminator):
    """``L_diff(s, a, c) = E_{t, ε} ‖ε_φ(x_t, t | c) − ε‖²`` (Eq. 46) with
    ``x_t = sqrt(ᾱ_t) x + sqrt(1 − ᾱ_t) ε``, and ``D = σ(L(c = 0) − L(c = 1))`` (Eq. 47); its
    AIRL-form reward (Eq. 49) is that logit.

    It reuses the flow-matching discriminator's machinery unchanged: the conditional network,
    the vectorized and chunked Monte Carlo estimate with common random numbers, the time
    samplers, normalization and the loss/transform interfaces; only the noising path and the
    regression target differ. ``fm_loss`` is the diffusion loss. It has no generator (DRAIL
    regularizes nothing): :meth:`sample` raises.

    Examples:
        >>> import torch
        >>> from torchrl_fmirl import DRAILDiscriminator
        >>> disc = DRAILDiscriminator(4, 2, hidden_dim=32, num_layers=2, num_samples=10)
        >>> disc.logit(torch.randn(6, 4), torch.rand(6, 2)).shape
        torch.Size([6])
    """

    def noisy_input(self, x0: torch.Tensor, x1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``x_t = sqrt(ᾱ_t)·x1 + sqrt(1 − ᾱ_t)·ε`` with ``ε = x0`` (the drawn noise)."""
        a = cosine_alpha_bar(t).unsqueeze(-1)
        return a.sqrt() * x1 + (1.0 - a).sqrt() * x0

    def regression_error(self, output: torch.Tensor, x0: torch.Tensor, x1: torch.Tensor,
                         t: torch.Tensor) -> torch.Tensor:
        """``‖ε_φ(x_t, t | c) − ε‖²`` per sample (Eq. 46)."""
        # fm_regression_error(v, x0, x1) is ‖v − (x1 − x0)‖²; with x1 = 0 and x0 = −ε it is ‖v − ε‖²
        return fm_regression_error(output, -x0, torch.zeros_like(x1), self.dim_reduction)

    def sample(self, *args, **kwargs):
        raise NotImplementedError(
            "DRAILDiscriminator is a discriminator only (no generator); train it with fm.coeff=0."
        )
