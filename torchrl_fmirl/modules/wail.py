"""WAIL's critic (Xiao et al., 2019): an MLP ``f_ψ(s, a)`` trained as a WGAN-GP critic."""
from __future__ import annotations

import torch

from torchrl_fmirl.modules.gail import GAILDiscriminator


class WAILDiscriminator(GAILDiscriminator):
    """The 1-Lipschitz critic ``f_ψ(s, a)`` of WAIL (Eq. 43–44 of the paper's Appendix G): the
    same MLP over the joint ``x = (normalized state, action)`` as :class:`GAILDiscriminator`,
    but its output is a Wasserstein critic value, not a logit: it is trained by
    :class:`~torchrl_fmirl.objectives.WAILDiscriminatorLoss` (``E_agent f − E_expert f`` plus a
    gradient penalty), high on expert data, and the policy's reward is ``f`` itself
    (``FMRewardTransform(reward_type="wail")``).

    :meth:`logit` returns the critic value (the name is the shared interface's); ``D = σ(f)``
    has no probabilistic meaning, so ``logit_is_probability`` is ``False`` and the reward
    transform refuses the ``"gail"``/``"raw"`` rewards for it.

    Args: as :class:`GAILDiscriminator` (``hidden_sizes``, ``activation``, normalization and
    action-bound options).

    Examples:
        >>> import torch
        >>> from torchrl_fmirl import WAILDiscriminator
        >>> critic = WAILDiscriminator(4, 2, hidden_sizes=(32,))
        >>> critic.logit(torch.randn(6, 4), torch.rand(6, 2)).shape  # the critic value f(s, a)
        torch.Size([6])
        >>> critic.logit_is_probability  # so the probability rewards are refused for it
        False
    """

    logit_is_probability = False

    def critic(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``f_ψ(s, a)``, ``(*batch,)``, for raw ``(*batch, ds)`` / ``(*batch, da)`` inputs."""
        return self.logit(observation, action)
