"""Rolling a policy out episode by episode into a demonstration ``TensorDict``."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_fmirl.data.demonstrations import OPTIONAL_KEYS, REQUIRED_KEYS

__all__ = ["collect_episodes"]


def collect_episodes(env, policy, num_episodes: int, *, max_steps: int | None = None,
                     progress: bool = False) -> TensorDictBase:
    """Runs ``num_episodes`` episodes of ``policy`` in an unbatched ``env``.

    Each episode is one ``env.rollout(max_steps, policy)`` (it stops at the first done; the
    env's ``StepCounter`` truncates at the horizon). Returns the demonstration keys (see
    :mod:`torchrl_fmirl.data.demonstrations`) concatenated over episodes, batch ``[N]``,
    with ``"episode"`` = ``0 .. num_episodes - 1``.

    Args:
        env: a torchrl env with empty batch size (e.g. ``make_env(task, seed=...)``).
        policy: a ``TensorDictModule``-like callable writing ``"action"``.
        num_episodes: number of episodes (>= 1).
        max_steps: rollout cap; defaults to the env's ``StepCounter`` horizon or 1000.
        progress: show a tqdm progress bar.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}.")
    if len(env.batch_size):
        raise ValueError(f"collect_episodes needs an unbatched env, got batch {tuple(env.batch_size)}.")
    if max_steps is None:
        max_steps = _horizon(env) or 1000
    episodes = range(num_episodes)
    if progress:
        from tqdm import tqdm

        episodes = tqdm(episodes, desc="episodes", unit="ep")
    parts = []
    with torch.no_grad():
        for i in episodes:
            td = env.rollout(max_steps, policy, break_when_any_done=True)
            keys = [k for k in (*REQUIRED_KEYS, *OPTIONAL_KEYS) if k != "episode" and k in td.keys(True)]
            td = td.select(*keys)
            td["episode"] = torch.full((td.shape[0],), i, dtype=torch.int64)
            parts.append(td)
    return torch.cat(parts, 0)  # type: ignore[return-value]  # TensorDict's torch.cat (__torch_function__)


def _horizon(env) -> int | None:
    from torchrl.envs import Compose, StepCounter

    transform = getattr(env, "transform", None)
    transforms = transform.transforms if isinstance(transform, Compose) else [transform]
    for t in transforms:
        if isinstance(t, StepCounter) and t.max_steps is not None:
            return int(t.max_steps)
    return None
