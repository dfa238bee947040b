"""Parts of a demonstration set: the first episodes or transitions, one transition in every k of
each episode (GAIL's protocol), a seeded random share; and the recipes' ``demos`` keys that
select them."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase


def subset_demonstrations(td: TensorDictBase, *, num_transitions: int | None = None,
                          num_episodes: int | None = None, subsample: int | None = None,
                          subsample_seed: int = 0, fraction: float | None = None,
                          fraction_seed: int = 0) -> TensorDictBase:
    """The first ``num_episodes`` episodes, then one transition in every ``subsample`` of each
    episode, then the first ``num_transitions`` transitions, then a random ``fraction`` of them.

    ``subsample = k`` is the protocol of Ho & Ermon's GAIL experiments: of each episode keep the
    transitions at positions ``o, o + k, o + 2k, ...`` with a random offset ``o`` in ``[0, k)``
    per episode (drawn with ``subsample_seed``). The kept pairs have the demonstrations' state-action
    distribution but ``k`` times fewer of them, which starves behaviour cloning and leaves a
    discriminator's target distribution unchanged. Per-episode sums of a subsampled set (e.g.
    :func:`~torchrl_fmirl.data.demonstrations.episode_returns`) cover only the kept transitions.

    ``fraction = f`` keeps ``int(f * N)`` of the ``N`` transitions drawn without replacement with
    ``fraction_seed``, in their original order (so ``"episode"`` stays sorted): how the FM-IRL
    authors' loader cuts a demonstration file by ``traj-frac`` (a shuffled index, the run's seed),
    which keeps parts of every episode rather than whole episodes.
    """
    if num_episodes is not None:
        ids = torch.unique_consecutive(td["episode"])
        if not 0 < num_episodes <= ids.numel():
            raise ValueError(f"num_episodes must be in [1, {ids.numel()}], got {num_episodes}.")
        td = td[td["episode"] <= ids[num_episodes - 1]]
    if subsample is not None:
        td = td[_subsample_mask(td["episode"], subsample, subsample_seed)]
    if num_transitions is not None:
        if not 0 < num_transitions <= td.shape[0]:
            raise ValueError(
                f"num_transitions must be in [1, {td.shape[0]}], got {num_transitions}."
            )
        td = td[:num_transitions]
    if fraction is not None:
        td = td[_fraction_index(td.shape[0], fraction, fraction_seed)]
    return td


def _fraction_index(n: int, fraction: float, seed: int) -> torch.Tensor:
    """``int(fraction * n)`` of ``range(n)`` drawn without replacement with ``seed``, sorted."""
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1] (the share of transitions kept), got {fraction!r}.")
    keep = int(fraction * n)
    if keep < 1:
        raise ValueError(f"fraction={fraction} of {n} transitions keeps none; use a larger fraction.")
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
    return perm[:keep].sort().values


def _subsample_mask(episode: torch.Tensor, every: int, seed: int) -> torch.Tensor:
    """``bool[N]``: the transitions at ``offset + j * every`` of each (contiguous) episode, one
    offset in ``[0, every)`` per episode; an episode shorter than its offset keeps its first."""
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"subsample must be a positive integer (keep 1 transition in every k), got {every!r}.")
    _, inverse, counts = torch.unique_consecutive(episode, return_inverse=True, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    position = torch.arange(episode.numel()) - starts[inverse]
    generator = torch.Generator().manual_seed(seed)
    offset = torch.randint(every, (counts.numel(),), generator=generator)
    offset = torch.minimum(offset, counts - 1)  # every episode keeps at least one transition
    return (position >= offset[inverse]) & ((position - offset[inverse]) % every == 0)


SUBSET_OPTIONS = ("num_transitions", "num_episodes", "subsample", "subsample_seed", "coverage", "coverage_seed",
                  "fraction", "fraction_seed")


def subset_options(cfg) -> dict:
    """The :func:`~torchrl_fmirl.data.demonstrations.load_demonstrations` subset arguments found
    in a mapping such as a recipe's ``demos:`` config group (missing ones keep their defaults)."""
    out = {k: cfg[k] for k in SUBSET_OPTIONS if k in cfg and cfg[k] is not None}
    if "coverage" not in out:
        out.pop("coverage_seed", None)  # meaningless without a coverage level
    if "subsample" not in out:
        out.pop("subsample_seed", None)
    if "fraction" not in out:
        out.pop("fraction_seed", None)
    return out

