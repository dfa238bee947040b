"""Export / import demonstration sets to / from *local* Minari datasets.

Only local files are used: datasets live under ``$MINARI_DATASETS_PATH`` (Minari's default
``~/.minari/datasets`` otherwise); nothing is downloaded. Minari stores per episode
``observations [T + 1, obs_dim]`` (the last one is the final next-observation),
``actions``, ``rewards``, ``terminations``, ``truncations`` ``[T]``.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_fmirl._validation import require_optional
from torchrl_fmirl.data.demonstrations import validate_demonstrations

__all__ = ["from_minari", "to_minari"]


def _episode_slices(episode: torch.Tensor) -> list[slice]:
    _, counts = torch.unique_consecutive(episode, return_counts=True)
    ends = counts.cumsum(0).tolist()
    return [slice(e - c, e) for e, c in zip(ends, counts.tolist())]


def to_minari(td: TensorDictBase, dataset_id: str, *, env_id: str | None = None, **kwargs):
    """Writes a demonstration set as the local Minari dataset ``dataset_id``.

    ``env_id`` (a gymnasium id) is recorded if given; the observation / action spaces are
    unbounded / [-1, 1] ``Box`` es of the stored shapes. ``kwargs`` go to
    ``minari.create_dataset_from_buffers`` (``algorithm_name``, ``author``, ...).
    Returns the ``MinariDataset``.
    """
    minari = require_optional("minari", "minari", "to_minari")
    from minari.data_collector import EpisodeBuffer

    validate_demonstrations(td)
    kwargs.setdefault("description", "torchrl_fmirl expert demonstrations")
    buffers = []
    reward = td.get(("next", "reward"), torch.zeros(td.shape[0], 1))
    truncated = td.get(("next", "truncated"), torch.zeros(td.shape[0], 1, dtype=torch.bool))
    for i, sl in enumerate(_episode_slices(td["episode"])):
        ep = td[sl]
        obs = torch.cat([ep["observation"], ep["next", "observation"][-1:]], 0)
        buffers.append(EpisodeBuffer(
            id=i,
            observations=obs.numpy(),
            actions=ep["action"].numpy(),
            rewards=reward[sl].reshape(-1).tolist(),
            terminations=ep["next", "terminated"].reshape(-1).tolist(),
            truncations=truncated[sl].reshape(-1).tolist(),
        ))
    obs_dim, act_dim = td["observation"].shape[-1], td["action"].shape[-1]
    return minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env_id,
        observation_space=gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32),
        action_space=gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32),
        **kwargs,
    )


def from_minari(dataset_id: str) -> TensorDictBase:
    """Reads the local Minari dataset ``dataset_id`` into the demonstration format.

    Observations must be flat arrays (no dict spaces). ``("next", "done")`` is
    ``terminated | truncated``.

    Read here rather than through torchrl's ``MinariExperienceReplay(load_from_local_minari=True)``:
    torchrl 0.15 fills the episodes into a TensorDict and then stores it with ``memmap_like``, which
    writes a contentless copy, so every field of its storage reads back 0 (with minari 0.5.4, for
    any dataset; ``tests/data/test_data.py::test_torchrl_minari_reader_round_trips_a_written_set``
    fails until torchrl stores the data, the sign to read through it instead).
    """
    minari = require_optional("minari", "minari", "from_minari")
    try:
        dataset = minari.load_dataset(dataset_id, download=False)
    except FileNotFoundError as err:
        raise ValueError(f"No local Minari dataset {dataset_id!r}: {err}") from None
    parts = []
    for i, ep in enumerate(dataset.iterate_episodes()):
        if isinstance(ep.observations, dict):
            raise ValueError(f"Minari dataset {dataset_id!r} has dict observations; flatten first.")
        obs = torch.as_tensor(np.asarray(ep.observations), dtype=torch.float32)
        n = len(ep.rewards)
        term = torch.as_tensor(np.asarray(ep.terminations, dtype=bool)).reshape(n, 1)
        trunc = torch.as_tensor(np.asarray(ep.truncations, dtype=bool)).reshape(n, 1)
        parts.append(TensorDict({
            "observation": obs[:-1],
            "action": torch.as_tensor(np.asarray(ep.actions), dtype=torch.float32).reshape(n, -1),
            "episode": torch.full((n,), i, dtype=torch.int64),
            "next": {
                "observation": obs[1:],
                "reward": torch.as_tensor(np.asarray(ep.rewards), dtype=torch.float32).reshape(n, 1),
                "terminated": term,
                "truncated": trunc,
                "done": term | trunc,
            },
        }, batch_size=[n]))
    if not parts:
        raise ValueError(f"Minari dataset {dataset_id!r} has no episodes.")
    td: TensorDictBase = torch.cat(parts, 0)  # type: ignore[arg-type,assignment]  # TensorDict's torch.cat
    validate_demonstrations(td)
    return td
