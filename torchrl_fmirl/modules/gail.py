"""GAIL's discriminator (Ho & Ermon, 2016): an MLP logit over the normalized (state, action)."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torchrl.modules import MLP

from torchrl_fmirl.modules.base import StateActionDiscriminator


class GAILDiscriminator(StateActionDiscriminator):
    """``logit = f_ψ(x)``, an MLP over the joint ``x = (normalized state, action)``;
    ``D = σ(logit)`` (Eq. 39 of the paper's Appendix G). Same interface as
    :class:`FlowMatchingDiscriminator`, so :class:`FMRewardTransform` and the recipes use it
    unchanged (its reward types are computed from this logit).

    Args:
        observation_dim, action_dim: input sizes.
        hidden_sizes: MLP widths (the authors' baselines: 2 × 100 tanh; default 2 × 256).
        activation: hidden activation class.
        **kwargs: normalization and action-bound options of :class:`StateActionDiscriminator`.

    Examples:
        >>> import torch
        >>> from torchrl_fmirl import GAILDiscriminator
        >>> disc = GAILDiscriminator(4, 2, hidden_sizes=(32,))
        >>> obs, act = torch.randn(6, 4), torch.rand(6, 2)
        >>> disc.logit(obs, act).shape
        torch.Size([6])
        >>> bool(((disc.probability(obs, act) > 0) & (disc.probability(obs, act) < 1)).all())
        True
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        hidden_sizes: Sequence[int] = (256, 256),
        activation: type[nn.Module] = nn.Tanh,
        **kwargs,
    ):
        super().__init__(observation_dim, action_dim, **kwargs)
        self.net = MLP(
            in_features=observation_dim + action_dim, out_features=1,
            num_cells=list(hidden_sizes), activation_class=activation,
        )

    def logit(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        """``(*batch,)`` logits for raw ``(*batch, ds)`` observations and ``(*batch, da)`` actions."""
        self.check_inputs(observation, action)
        return self.net(self.normalize(observation, action)).squeeze(-1)
