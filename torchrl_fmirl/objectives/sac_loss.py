"""``FMRegularizedSACLoss``: torchrl's SACLoss plus the FM regularizer of Eq. 11 on the actor."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tensordict.utils import NestedKey
from torchrl.objectives import SACLoss

from torchrl_fmirl.objectives.regularization import FMRegularizerKeys, FMRegularizerMixin, Generator


class FMRegularizedSACLoss(FMRegularizerMixin, SACLoss):
    """SAC for an off-policy FM-IRL student: every ``SACLoss`` output unchanged, plus
    ``loss_fm_regularization = β · E ‖μ_π(s_G) − a_G‖²`` (Eq. 11) on the actor, ``μ_π`` its
    deterministic action (``TanhNormal``: ``tanh`` of the mean, scaled to the bounds). With
    ``fm_coeff = 0`` it is ``SACLoss`` (the generator is not called) and the term is 0.

    The regularizer is the same function as :class:`FMRegularizedPPOLoss`'s
    (:func:`~torchrl_fmirl.objectives.regularization.actor_fm_regularization`); its gradient
    reaches only the actor (generated pairs are detached, the Q-nets are not involved).
    Generated pairs come from the input (``("generated", "observation")``/``("generated",
    "action")``, see :meth:`set_keys`) or, when absent, ``generator(num_generated)``.

    Args:
        actor_network, qvalue_network: as ``SACLoss``.
        fm_coeff: β (schedulable buffer).
        generator: optional callable ``num -> TensorDict`` (e.g. a ``GeneratedPairPool``).
        num_generated: pairs per call of ``generator``.
        fm_reduction: ``"sum"`` (paper) or ``"mean"`` (authors' MSE) over action dimensions.
        generator_keys: observation and action keys of the generator's output.
        fm_action: ``"mean"`` (the authors' choice: the deterministic action) or ``"sample"``
            (Eq. 11: a reparameterized ``a_π ~ π(·|s_G)``).
        **kwargs: forwarded to ``SACLoss``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.modules import MLP, ValueOperator
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_fmirl import FMRegularizedSACLoss, make_student
        >>> bounds = Bounded(-1.0, 1.0, shape=(2,))
        >>> actor, _ = make_student(4, 2, hidden_sizes=(16,), tanh_squash=True, action_spec=bounds)
        >>> q_net = MLP(in_features=6, out_features=1, num_cells=(16,))
        >>> qvalue = ValueOperator(q_net, in_keys=["observation", "action"])
        >>> loss_fn = FMRegularizedSACLoss(actor, qvalue, fm_coeff=2.0)
        >>> target_updater = SoftUpdate(loss_fn, eps=0.995)
        >>> batch = TensorDict({
        ...     "observation": torch.randn(10, 4), "action": torch.rand(10, 2) * 2 - 1,
        ...     "next": {"observation": torch.randn(10, 4), "reward": torch.randn(10, 1),
        ...              "done": torch.zeros(10, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(10, 1, dtype=torch.bool)},
        ...     "generated": {"observation": torch.randn(10, 4), "action": torch.rand(10, 2) * 2 - 1},  # (s_G, a_G)
        ... }, batch_size=[10])
        >>> sorted(k for k in loss_fn(batch).keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_alpha', 'loss_fm_regularization', 'loss_qvalue']
    """

    @dataclass
    class _AcceptedKeys(SACLoss._AcceptedKeys, FMRegularizerKeys):
        """SACLoss keys plus :class:`~torchrl_fmirl.objectives.regularization.FMRegularizerKeys`
        (``observation``, ``generated_observation``, ``generated_action``)."""

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        actor_network,
        qvalue_network,
        *,
        fm_coeff: float = 2.0,
        generator: Generator | None = None,
        num_generated: int = 256,
        fm_reduction: Literal["sum", "mean"] = "sum",
        generator_keys: tuple[NestedKey, NestedKey] = ("observation", "action"),
        fm_action: Literal["mean", "sample"] = "mean",
        **kwargs,
    ):
        super().__init__(actor_network, qvalue_network, **kwargs)
        self._init_fm_regularizer(fm_coeff, generator, num_generated, fm_reduction, generator_keys, fm_action)
