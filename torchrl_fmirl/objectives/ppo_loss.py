"""``FMRegularizedPPOLoss``: ClipPPOLoss plus the FM regularizer of Eq. 11."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import ClipPPOLoss

from torchrl_fmirl.objectives.regularization import (
    Generator,
    fm_regularization,
    generated_pairs,
    policy_deterministic_action,
)


class FMRegularizedPPOLoss(ClipPPOLoss):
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
        **kwargs: forwarded to ``ClipPPOLoss``.
    """

    @dataclass
    class _AcceptedKeys(ClipPPOLoss._AcceptedKeys):
        """ClipPPOLoss keys plus:

        Attributes:
            observation: actor input key the generated state is fed under. Defaults to
                ``"observation"``.
            generated_observation: defaults to ``("generated", "observation")``.
            generated_action: defaults to ``("generated", "action")``.
        """

        observation: NestedKey = "observation"
        generated_observation: NestedKey = ("generated", "observation")
        generated_action: NestedKey = ("generated", "action")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    _schedulable_buffers = frozenset({"fm_coeff"})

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
        **kwargs,
    ):
        super().__init__(actor_network, critic_network, **kwargs)
        if fm_coeff < 0:
            raise ValueError(f"fm_coeff must be >= 0, got {fm_coeff}.")
        if int(num_generated) < 1:
            raise ValueError(f"num_generated must be >= 1, got {num_generated}.")
        if fm_reduction not in ("sum", "mean"):
            raise ValueError(f"fm_reduction must be 'sum' or 'mean', got {fm_reduction!r}.")
        self.register_coeff_buffer("fm_coeff", float(fm_coeff))
        self.generator = generator
        self.num_generated = int(num_generated)
        self.fm_reduction = fm_reduction
        self.generator_keys = tuple(generator_keys)

    @property
    def out_keys(self):
        return [*super().out_keys, "loss_fm_regularization"]

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td_out = super().forward(tensordict)
        if float(self.fm_coeff) == 0.0:
            td_out.set("loss_fm_regularization", torch.zeros((), device=self.fm_coeff.device))
            return td_out
        td_out.set("loss_fm_regularization", self.fm_coeff * self.regularization(tensordict))
        return td_out

    def regularization(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``E ‖μ_π(s_G) − a_G‖²`` (Eq. 11's second term, without β)."""
        k = self.tensor_keys
        obs, act = generated_pairs(
            tensordict, k.generated_observation, k.generated_action,
            self.generator, self.num_generated, self.generator_keys,
        )
        params = self.actor_network_params if self.functional else None
        mu = policy_deterministic_action(self.actor_network, obs, k.observation, params)
        return fm_regularization(mu, act, reduction=self.fm_reduction)
