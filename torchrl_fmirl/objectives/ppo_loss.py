"""``FMRegularizedPPOLoss``: ClipPPOLoss plus the FM regularizer of Eq. 11."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from tensordict.utils import NestedKey
from torchrl.objectives import ClipPPOLoss

from torchrl_fmirl.objectives.regularization import FMRegularizerKeys, FMRegularizerMixin, Generator


class FMRegularizedPPOLoss(FMRegularizerMixin, ClipPPOLoss):
    """PPO-clip for the FM-IRL student, with ``loss_fm_regularization`` =
    ``β · E ‖μ_π(s_G) − a_G‖²`` (Eq. 11), ``μ_π`` the actor's deterministic action.

    All ``ClipPPOLoss`` arguments and outputs are unchanged; with ``fm_coeff = 0`` every
    ``ClipPPOLoss`` output is identical (same inputs, same seed: the generator is not even
    called) and ``loss_fm_regularization`` is 0. The regularizer's gradient reaches only the
    actor: the generated pairs are detached and the critic is not involved.

    Generated pairs ``(s_G, a_G)`` come from one of two places:

    1. the input tensordict, at ``("generated", "observation")`` and ``("generated", "action")``
       (change with :meth:`set_keys`), with the tensordict's batch shape, e.g. written by the
       caller for each minibatch; or
    2. if those keys are absent, ``generator(num_generated)``: any callable returning a
       tensordict with ``generator_keys`` (default ``("observation", "action")``), such as
       ``discriminator.sample`` wrapped with ``functools.partial(disc.sample, steps=40)``;
       fresh pairs are drawn on every call, as the authors do for every minibatch.

    ``s_G`` is fed to the actor under ``observation`` (``set_keys(observation=...)``), so it
    must be in the actor's input space (the discriminator's normalized space when the policy
    sits behind ``discriminator.observation_norm()``, else use the denormalized keys).

    Args:
        actor_network, critic_network: as ``ClipPPOLoss``.
        fm_coeff: β (schedulable buffer; paper 2, authors' code 0.5 with ``"mean"``).
        generator: optional callable ``num -> TensorDict``.
        num_generated: pairs per call of ``generator`` (authors: 1024, maze 512).
        fm_reduction: ``"sum"`` (paper's squared norm) or ``"mean"`` (authors' MSE) over
            action dimensions.
        generator_keys: keys of observation and action in the generator's output.
        fm_action: the student's action in the regularizer: ``"mean"`` (the authors' code: the
            Gaussian mean ``μ_π(s_G)``) or ``"sample"`` (Eq. 11: ``a_π ~ π(·|s_G)``, reparameterized).
        **kwargs: forwarded to ``ClipPPOLoss``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import FMRegularizedPPOLoss, make_student
        >>> actor, critic = make_student(4, 2, hidden_sizes=(16,))
        >>> loss_fn = FMRegularizedPPOLoss(actor, critic, fm_coeff=2.0)
        >>> batch = TensorDict({
        ...     "observation": torch.randn(10, 4), "action": torch.rand(10, 2),
        ...     "action_log_prob": torch.zeros(10), "advantage": torch.randn(10, 1),
        ...     "value_target": torch.randn(10, 1),
        ...     # (s_G, a_G), e.g. from discriminator.sample(10): the regularizer's pairs
        ...     "generated": {"observation": torch.randn(10, 4), "action": torch.rand(10, 2)},
        ... }, batch_size=[10])
        >>> out = loss_fn(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_critic', 'loss_entropy', 'loss_fm_regularization', 'loss_objective']
        >>> bool(out["loss_fm_regularization"] > 0)
        True
    """

    @dataclass
    class _AcceptedKeys(ClipPPOLoss._AcceptedKeys, FMRegularizerKeys):
        """ClipPPOLoss keys plus :class:`~torchrl_fmirl.objectives.regularization.FMRegularizerKeys`
        (``observation``, ``generated_observation``, ``generated_action``)."""

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        actor_network=None,
        critic_network=None,
        *,
        fm_coeff: float = 2.0,
        generator: Generator | None = None,
        num_generated: int = 1024,
        fm_reduction: Literal["sum", "mean"] = "sum",
        generator_keys: tuple[NestedKey, NestedKey] = ("observation", "action"),
        fm_action: Literal["mean", "sample"] = "mean",
        **kwargs,
    ):
        super().__init__(actor_network, critic_network, **kwargs)
        # ClipPPOLoss keeps a per-head entropy map only in a private attribute: recorded here, in public,
        # for the code that must know which entropy term it computes (the fused PPO update)
        self.per_head_entropy_coeff = isinstance(kwargs.get("entropy_coeff"), Mapping)
        self._init_fm_regularizer(fm_coeff, generator, num_generated, fm_reduction, generator_keys, fm_action)
