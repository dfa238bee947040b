"""Synthetic TensorDicts with the keys the components expect, and a 2-D multimodal toy.

Use them to unit-test your own pipeline::

    from torchrl_fmirl.testing import make_discriminator_batch, make_rollout
    batch = make_discriminator_batch(observation_dim=11, action_dim=3, expert_size=64, agent_size=32)
    loss_td = FlowMatchingDiscriminatorLoss(disc)(batch)
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict


def _gen(seed: int | None) -> torch.Generator | None:
    return None if seed is None else torch.Generator().manual_seed(seed)


def make_transitions(
    observation_dim: int,
    action_dim: int,
    batch_size: int | Sequence[int],
    *,
    seed: int | None = None,
    observation_shift: float = 0.0,
    action_scale: float = 1.0,
) -> TensorDict:
    """Random transitions: ``observation`` ``(*B, ds)``, ``action`` ``(*B, da)``, and
    ``("next", "observation" | "reward" (*B, 1) | "done" | "terminated" | "truncated")``."""
    B = (batch_size,) if isinstance(batch_size, int) else tuple(batch_size)
    g = _gen(seed)
    obs = torch.randn(*B, observation_dim, generator=g) + observation_shift
    return TensorDict(
        {
            "observation": obs,
            "action": action_scale * torch.randn(*B, action_dim, generator=g).tanh(),
            "next": {
                "observation": obs + 0.1 * torch.randn(*B, observation_dim, generator=g),
                "reward": torch.randn(*B, 1, generator=g),
                "done": torch.zeros(*B, 1, dtype=torch.bool),
                "terminated": torch.zeros(*B, 1, dtype=torch.bool),
                "truncated": torch.zeros(*B, 1, dtype=torch.bool),
            },
        },
        batch_size=B,
    )


def make_rollout(
    observation_dim: int,
    action_dim: int,
    num_envs: int = 2,
    num_steps: int = 16,
    *,
    episode_length: int | None = None,
    seed: int | None = None,
) -> TensorDict:
    """A collector-shaped batch ``[num_envs, num_steps]`` with ``action_log_prob`` and ``done``
    set every ``episode_length`` steps (if given), as PPO/GAE expect."""
    td = make_transitions(observation_dim, action_dim, (num_envs, num_steps), seed=seed)
    td["action_log_prob"] = -torch.rand(num_envs, num_steps, generator=_gen(None if seed is None else seed + 1))
    if episode_length:
        steps = torch.arange(num_steps)
        done = ((steps + 1) % episode_length == 0).view(1, num_steps, 1).expand(num_envs, num_steps, 1)
        td["next", "done"] = done.clone()
        td["next", "terminated"] = done.clone()
    return td


def make_discriminator_batch(
    observation_dim: int,
    action_dim: int,
    expert_size: int = 64,
    agent_size: int = 64,
    *,
    seed: int | None = None,
    agent_shift: float = 1.0,
) -> TensorDict:
    """Input for :class:`FlowMatchingDiscriminatorLoss`: ``"expert"`` and ``"agent"`` batches
    (sizes may differ), the agent's observations shifted by ``agent_shift``."""
    g_seed = None if seed is None else seed + 1
    return TensorDict(
        {
            "expert": make_transitions(observation_dim, action_dim, expert_size, seed=seed),
            "agent": make_transitions(
                observation_dim, action_dim, agent_size, seed=g_seed, observation_shift=agent_shift
            ),
        },
        batch_size=[],
    )


def eight_gaussians(
    num: int,
    *,
    radius: float = 2.0,
    std: float = 0.1,
    modes: Sequence[int] = tuple(range(8)),
    rotation: float = 0.0,
    seed: int | None = None,
) -> torch.Tensor:
    """``(num, 2)`` samples of a mixture of Gaussians at ``modes`` of 8 points on a circle
    (rotated by ``rotation`` radians). Drop modes or rotate to make a shifted "agent" copy."""
    g = _gen(seed)
    modes_t = torch.as_tensor(list(modes), dtype=torch.float32)
    idx = modes_t[torch.randint(len(modes_t), (num,), generator=g)]
    angle = idx * (2 * math.pi / 8) + rotation
    centers = radius * torch.stack((angle.cos(), angle.sin()), -1)
    return centers + std * torch.randn(num, 2, generator=g)


def roc_auc(scores_positive: torch.Tensor, scores_negative: torch.Tensor) -> float:
    """Area under the ROC curve: P(score of a positive > score of a negative), ties count 1/2."""
    pos = scores_positive.reshape(-1, 1).float()
    neg = scores_negative.reshape(1, -1).float()
    return float((pos > neg).float().mean() + 0.5 * (pos == neg).float().mean())
