"""Evaluation of a policy on separate env instances: return and success over N episodes."""
from __future__ import annotations

import torch
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy,
    num_episodes: int,
    *,
    max_steps: int = 1000,
    deterministic: bool = True,
) -> dict[str, float]:
    """Run ``num_episodes`` episodes of ``policy`` in the unbatched ``env`` (each stops at its
    first ``done``) and return ``return_mean/std``, ``success_mean/std`` (success = any
    ``("next", "success")`` in the episode; absent for tasks without one) and ``length_mean``.
    ``deterministic`` uses ``ExplorationType.DETERMINISTIC`` (the Gaussian mean)."""
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}.")
    if env.batch_size:
        raise ValueError(f"evaluate_policy needs an unbatched env, got batch {tuple(env.batch_size)}.")
    returns, successes, lengths = [], [], []
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode):
        for _ in range(num_episodes):
            td = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(td["next", "reward"].sum()))
            lengths.append(td.shape[0])
            if ("next", "success") in td.keys(True):
                successes.append(float(td["next", "success"].any()))
    out = {
        "return_mean": float(torch.tensor(returns).mean()),
        "return_std": float(torch.tensor(returns).std(unbiased=False)),
        "length_mean": float(torch.tensor(lengths, dtype=torch.float32).mean()),
    }
    if successes:
        out["success_mean"] = float(torch.tensor(successes).mean())
        out["success_std"] = float(torch.tensor(successes).std(unbiased=False))
    return out
