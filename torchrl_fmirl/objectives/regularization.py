"""The FM policy regularizer of Eq. 11, shared by the PPO loss and any other student loss."""
from __future__ import annotations

import contextlib
from typing import Callable, Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_fmirl._validation import check_finite

Generator = Callable[[int], TensorDictBase]


def deterministic_action(dist: torch.distributions.Distribution) -> torch.Tensor:
    """The policy's deterministic action ``μ_π(s)``, differentiable: ``deterministic_sample``
    (torchrl distributions, e.g. TanhNormal), else the mode, else the mean."""
    for attr in ("deterministic_sample", "mode", "mean"):
        try:
            value = getattr(dist, attr)
        except (NotImplementedError, AttributeError):
            continue
        if value is not None:
            return value
    raise ValueError(f"Cannot take a deterministic action from {type(dist).__name__}.")


def fm_regularization(
    policy_action: torch.Tensor,
    generated_action: torch.Tensor,
    *,
    reduction: Literal["sum", "mean"] = "sum",
) -> torch.Tensor:
    """Second term of Eq. 11: ``E ‖μ_π(s_G) − a_G‖²`` (without β).

    ``reduction="sum"`` sums the squared error over action dimensions (the paper's norm);
    ``"mean"`` averages it (the authors' code's MSE). Both average over the batch.
    """
    if policy_action.shape != generated_action.shape:
        raise ValueError(
            f"policy action {tuple(policy_action.shape)} and generated action "
            f"{tuple(generated_action.shape)} shapes differ."
        )
    sq = (policy_action - generated_action.detach()).pow(2)
    if reduction == "sum":
        return sq.sum(-1).mean()
    if reduction == "mean":
        return sq.mean()
    raise ValueError(f"reduction must be 'sum' or 'mean', got {reduction!r}.")


def generated_pairs(
    tensordict: TensorDictBase,
    observation_key: NestedKey,
    action_key: NestedKey,
    generator: Generator | None,
    num_generated: int,
    generator_keys: tuple[NestedKey, NestedKey] = ("observation", "action"),
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(s_G, a_G)``: from ``tensordict`` if it holds the keys, else ``generator(num_generated)``
    (read at ``generator_keys``). Detached: the regularizer trains the policy only."""
    obs = tensordict.get(observation_key, None)
    act = tensordict.get(action_key, None)
    if obs is None or act is None:
        if generator is None:
            raise ValueError(
                f"No generated pairs: keys {observation_key!r}/{action_key!r} are not in the "
                "input and no generator was given."
            )
        with torch.no_grad():
            sample = generator(num_generated)
        obs, act = sample.get(generator_keys[0]), sample.get(generator_keys[1])
    obs, act = obs.detach(), act.detach()
    check_finite(obs, "generated observation")
    check_finite(act, "generated action")
    return obs, act


def policy_deterministic_action(
    actor: TensorDictModuleBase,
    observation: torch.Tensor,
    observation_key: NestedKey,
    params: TensorDictBase | None = None,
) -> torch.Tensor:
    """``μ_π(s)`` of a probabilistic actor (``get_dist``) for a batch of observations, using
    ``params`` (functional losses) when given."""
    td = TensorDict({observation_key: observation}, batch_size=observation.shape[:-1])
    ctx = params.to_module(actor) if params is not None else contextlib.nullcontext()
    with ctx:
        dist = actor.get_dist(td)
    return deterministic_action(dist)
