"""Evaluation of a policy on separate env instances: return and success over N episodes."""
from __future__ import annotations

import torch
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy,
    num_episodes: int,
    *,
    max_steps: int = 1000,
    deterministic: bool = True,
) -> dict[str, float]:
    """Run ``num_episodes`` episodes of ``policy`` in ``env`` (each stops at its first ``done``)
    and return ``return_mean/std``, ``length_mean`` and, for tasks with a ``("next", "success")``
    entry, two success rates (``*_mean/std``):

    * ``success``: the episode succeeded at any step (the authors' evaluation, whose
      ``ep_found_goal`` sticks once set): the rate the learning curves and grids report;
    * ``final_success``: it is successful at its last step (gymnasium-robotics' convention, and
      how the expert tools and the demonstrations' metadata count success). The two differ only
      where success can be lost before the episode ends (Fetch: the object leaves the goal).

    ``deterministic`` uses ``ExplorationType.DETERMINISTIC`` (the Gaussian mean).

    ``env`` is unbatched (one episode after another) or has batch size ``(B,)``: then B episodes
    run side by side, the policy acting on all B at once (for policies whose cost hardly grows
    with the batch, such as an ODE-sampled flow policy, about B times faster), in rounds until
    ``num_episodes`` are done (the first ones of the last round are kept). A sub-env whose
    episode has ended is stepped on with the others until the round ends, its steps not counted.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}.")
    if len(env.batch_size) > 1:
        raise ValueError(f"evaluate_policy needs an unbatched env or one batch dimension, got batch "
                         f"{tuple(env.batch_size)}.")
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode):
        if env.batch_size:
            returns, lengths, successes = _batched_episodes(env, policy, num_episodes, max_steps)
        else:
            returns, lengths, successes = _sequential_episodes(env, policy, num_episodes, max_steps)
    out = {
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std(unbiased=False)),
        "length_mean": float(lengths.float().mean()),
    }
    if successes is not None:  # bool[num_episodes, 2]: (at any step, at the last step)
        for name, column in (("success", successes[:, 0]), ("final_success", successes[:, 1])):
            out[f"{name}_mean"] = float(column.float().mean())
            out[f"{name}_std"] = float(column.float().std(unbiased=False))
    return out


def _sequential_episodes(env: EnvBase, policy, num_episodes: int, max_steps: int):
    returns, successes, lengths = [], [], []
    for _ in range(num_episodes):
        td = env.rollout(max_steps, policy, break_when_any_done=True)
        returns.append(float(td["next", "reward"].sum()))
        lengths.append(td.shape[0])
        if ("next", "success") in td.keys(True):
            flags = td["next", "success"].reshape(td.shape[0], -1).any(-1)
            successes.append((bool(flags.any()), bool(flags[-1])))
    return (torch.tensor(returns), torch.tensor(lengths),
            torch.tensor(successes) if successes else None)


def _batched_episodes(env: EnvBase, policy, num_episodes: int, max_steps: int):
    (b,) = env.batch_size
    returns: list[float] = []
    lengths: list[int] = []
    successes: list[tuple[bool, bool]] = []
    has_success = False
    while len(returns) < num_episodes:
        td = env.reset()
        alive = torch.ones(b, dtype=torch.bool)
        ret, length = torch.zeros(b, dtype=torch.float64), torch.zeros(b, dtype=torch.long)
        success, final = torch.zeros(b, dtype=torch.bool), torch.zeros(b, dtype=torch.bool)
        for _ in range(max_steps):
            td = env.step(policy(td))
            nxt = td["next"]
            ret += torch.where(alive, nxt["reward"].reshape(b).double(), 0.0)
            length += alive
            if "success" in nxt.keys():
                has_success = True
                now = nxt["success"].reshape(b)
                success |= now & alive
                final = torch.where(alive, now, final)
            alive &= ~nxt["done"].reshape(b)
            if not alive.any():
                break
            td = step_mdp(td, keep_other=True)
        take = min(b, num_episodes - len(returns))
        returns += ret[:take].tolist()
        lengths += length[:take].tolist()
        successes += list(zip(success[:take].tolist(), final[:take].tolist()))
    return (torch.tensor(returns, dtype=torch.float32), torch.tensor(lengths),
            torch.tensor(successes) if has_success else None)
