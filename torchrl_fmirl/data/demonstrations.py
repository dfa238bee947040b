"""One on-disk format for expert demonstrations: a tensordict memmap + ``metadata.json``.

Layout of a demonstration set at ``path/``::

    path/metadata.json     # task, env_id, expert, counts, expert stats, command, version
    path/tensordict/       # TensorDict.memmap(prefix=path / "tensordict"); no pickle
    path/manifest.json     # SHA-256 and size of every other file (written by save_demonstrations)

Loading refuses a set holding a symbolic link anywhere, a ``meta.json`` key that would leave its
folder (``..``, separators, absolute paths), a ``metadata.json`` field of the wrong type (naming
the file and the field), and a file that differs from ``manifest.json`` or is not listed there
(naming the file). A set made or edited by other means gets its manifest from
:func:`rehash_demonstrations` (the ``fmirl-rehash-demos`` command), after the same checks.

Keys (``N`` transitions, flat batch ``[N]``):

* ``"observation"``: ``float32[N, obs_dim]``
* ``"action"``: ``float32[N, action_dim]``
* ``("next", "observation")``: ``float32[N, obs_dim]``
* ``("next", "done")``, ``("next", "terminated")``: ``bool[N, 1]``
* ``"episode"``: ``int64[N]``, episode index, non-decreasing (episodes are contiguous)
* optional: ``("next", "reward")`` ``float32[N, 1]``, ``("next", "truncated")`` and
  ``("next", "success")`` ``bool[N, 1]``.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from tensordict import TensorDictBase

from torchrl_fmirl._safe_files import read_tensordict
from torchrl_fmirl._version import __version__ as _PACKAGE_VERSION
from torchrl_fmirl.data.manifest import ManifestMismatchError, read_manifest, verify_manifest, write_manifest
from torchrl_fmirl.data.store import META_FILE, TD_DIR, check_metadata, load_metadata, resolve_set
from torchrl_fmirl.data.subsets import subset_demonstrations

REQUIRED_KEYS: tuple[str | tuple[str, ...], ...] = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "done"),
    ("next", "terminated"),
    "episode",
)
OPTIONAL_KEYS = (("next", "reward"), ("next", "truncated"), ("next", "success"))
_BOOL_KEYS = (("next", "done"), ("next", "terminated"), ("next", "truncated"), ("next", "success"))


def _fmt(key) -> str:
    return repr(key) if isinstance(key, tuple) else f"'{key}'"


def _version() -> str:
    return _PACKAGE_VERSION  # the code that writes the file, not whatever an (editable) install recorded


def validate_demonstrations(td: TensorDictBase, env=None) -> None:
    """Raises ``ValueError`` unless ``td`` is a well-formed demonstration set.

    Checks: 1-D non-empty batch; all :data:`REQUIRED_KEYS` present; float observations
    and actions free of NaN / inf (rewards too if present); boolean flags; integer,
    non-decreasing ``"episode"``; ``observation`` and ``("next", "observation")`` shapes
    agree. With ``env`` (a torchrl env), the trailing shapes and dtypes of
    ``"observation"`` and ``"action"`` must match ``env.observation_spec["observation"]``
    and ``env.action_spec``.
    """
    if not isinstance(td, TensorDictBase):
        raise ValueError(f"Demonstrations must be a TensorDict, got {type(td).__name__}.")
    if td.batch_dims != 1:
        raise ValueError(
            f"Demonstrations must have a flat batch [N], got batch_size {tuple(td.batch_size)}; "
            "flatten with td.reshape(-1)."
        )
    if td.shape[0] == 0:
        raise ValueError("Demonstrations are empty (0 transitions).")
    keys = set(td.keys(include_nested=True, leaves_only=True))
    missing = [k for k in REQUIRED_KEYS if k not in keys]
    if missing:
        raise ValueError(
            f"Demonstrations miss required key(s) {', '.join(map(_fmt, missing))}; "
            f"present: {sorted(map(_fmt, keys))}."
        )
    for key in ("observation", "action", ("next", "observation"), ("next", "reward")):
        if key not in keys:
            continue
        value = td.get(key)
        if not value.is_floating_point():
            raise ValueError(f"Demonstration {_fmt(key)} must be floating point, got {value.dtype}.")
        bad = ~torch.isfinite(value)
        if bad.any():
            rows = bad.reshape(bad.shape[0], -1).any(-1).nonzero().flatten()
            raise ValueError(
                f"Demonstration {_fmt(key)} has {int(bad.sum())} NaN/inf value(s), "
                f"first at transition {int(rows[0])}."
            )
    for key in _BOOL_KEYS:
        if key in keys and td.get(key).dtype != torch.bool:
            raise ValueError(f"Demonstration {_fmt(key)} must be bool, got {td.get(key).dtype}.")
    if td["observation"].shape != td["next", "observation"].shape:
        raise ValueError(
            f"'observation' {tuple(td['observation'].shape)} and ('next', 'observation') "
            f"{tuple(td['next', 'observation'].shape)} shapes differ."
        )
    episode = td["episode"]
    if episode.dtype.is_floating_point or episode.dtype == torch.bool or episode.dim() != 1:
        raise ValueError(
            f"'episode' must be an integer tensor of shape [N], got {episode.dtype} "
            f"{tuple(episode.shape)}."
        )
    if (episode[1:] < episode[:-1]).any():
        raise ValueError("'episode' must be non-decreasing (each episode stored contiguously).")
    if env is not None:
        _check_against_env(td, env)


def _check_against_env(td: TensorDictBase, env) -> None:
    bdims = len(env.batch_size)
    if "observation" not in env.observation_spec.keys():
        raise ValueError(f"The env has no 'observation' entry to check the demonstrations against "
                         f"(observation keys: {list(env.observation_spec.keys())}).")
    pairs = (
        ("observation", env.observation_spec["observation"]),
        ("action", env.action_spec),
    )
    for key, spec in pairs:
        want_shape, got = tuple(spec.shape[bdims:]), td.get(key)
        if tuple(got.shape[1:]) != want_shape:
            raise ValueError(
                f"Demonstration {_fmt(key)} has shape {tuple(got.shape[1:])} per transition but "
                f"the env expects {want_shape}."
            )
        if got.dtype != spec.dtype:
            raise ValueError(
                f"Demonstration {_fmt(key)} has dtype {got.dtype} but the env expects {spec.dtype}."
            )
    space = getattr(env.action_spec, "space", None)
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is not None and high is not None:
        shape = tuple(env.action_spec.shape[bdims:])
        low, high = low.reshape(-1, *shape)[0].cpu(), high.reshape(-1, *shape)[0].cpu()
        action = td["action"].cpu()
        tol = 1e-5 * (1 + torch.maximum(low.abs(), high.abs()))
        outside = ((action < low - tol) | (action > high + tol)).reshape(action.shape[0], -1).any(-1)
        if outside.any():
            first = int(outside.nonzero()[0])
            raise ValueError(
                f"Demonstration 'action' lies outside the env's action space [{low.min():.4g}, {high.max():.4g}] "
                f"at {int(outside.sum())} transition(s), first at transition {first} "
                f"({action[first].tolist()}); these demonstrations were not recorded in this env."
            )


def episode_returns(td: TensorDictBase) -> torch.Tensor:
    """Per-episode sum of ``("next", "reward")``: ``float[num_episodes]``, in episode order."""
    _, inverse = torch.unique_consecutive(td["episode"], return_inverse=True)
    reward = td["next", "reward"].reshape(td.shape[0], -1).sum(-1)
    return torch.zeros(int(inverse.max()) + 1, dtype=reward.dtype).index_add_(0, inverse, reward)


def episode_final_success(td: TensorDictBase) -> torch.Tensor:
    """Per-episode ``("next", "success")`` at the episode's last transition: ``bool[num_episodes]``."""
    episode = td["episode"]
    last = torch.ones_like(episode, dtype=torch.bool)
    last[:-1] = episode[1:] != episode[:-1]
    return td["next", "success"].reshape(td.shape[0], -1).any(-1)[last]


def _summary(td: TensorDictBase) -> dict:
    episode = td["episode"]
    out: dict[str, float] = {
        "num_transitions": int(td.shape[0]),
        "num_episodes": int(torch.unique_consecutive(episode).numel()),
        "obs_dim": int(td["observation"].shape[-1]),
        "action_dim": int(td["action"].shape[-1]),
    }
    if ("next", "reward") in td.keys(True):
        ret = episode_returns(td).double()
        out["return_mean"], out["return_std"] = float(ret.mean()), float(ret.std(unbiased=False))
    if ("next", "success") in td.keys(True):
        per_ep = episode_final_success(td).double()
        out["success_mean"] = float(per_ep.mean())
        out["success_std"] = float(per_ep.std(unbiased=False))
    return out


def save_demonstrations(td: TensorDictBase, path, metadata: dict | None = None,
                        *, overwrite: bool = False) -> Path:
    """Validates ``td`` and writes it to ``path/`` (memmap + ``metadata.json``).

    Only :data:`REQUIRED_KEYS` and present :data:`OPTIONAL_KEYS` are stored.
    ``metadata`` (JSON-serialisable; e.g. ``task``, ``env_id``, ``expert``, ``command``) is
    completed with ``num_transitions``, ``num_episodes``, dims, ``return_mean/std`` and
    ``success_mean/std`` (success at each episode's last step) when computable, ``format`` and
    ``torchrl_fmirl_version``; given values win (known fields must have their type:
    :data:`~torchrl_fmirl.data.store.METADATA_FIELDS`). Last, ``manifest.json`` records the
    SHA-256 and size of each file. Returns ``path``.
    """
    validate_demonstrations(td)
    path = Path(path)
    if path.exists():
        if not overwrite:
            raise ValueError(f"{path} exists; pass overwrite=True to replace it.")
        shutil.rmtree(path)
    keys = list(REQUIRED_KEYS) + [k for k in OPTIONAL_KEYS if k in td.keys(True)]
    out = td.select(*keys).contiguous().to("cpu")
    meta = {"format": "torchrl_fmirl.demonstrations/1", **_summary(out),
            "torchrl_fmirl_version": _version(), **(metadata or {})}
    try:
        text = json.dumps(meta, indent=2, sort_keys=True)
    except TypeError as err:
        raise ValueError(f"metadata must be JSON-serialisable: {err}") from None
    check_metadata(meta, "save_demonstrations: metadata")
    path.mkdir(parents=True)
    out.memmap(prefix=path / TD_DIR)
    (path / META_FILE).write_text(text + "\n")
    write_manifest(path)
    return path


def _check_against_metadata(td: TensorDictBase, meta: dict, path: Path) -> None:
    """The counts and dims ``metadata.json`` records must be those of the stored tensors."""
    actual = {"num_transitions": int(td.shape[0]) if td.batch_dims else None,
              "obs_dim": int(td["observation"].shape[-1]), "action_dim": int(td["action"].shape[-1]),
              "num_episodes": int(torch.unique_consecutive(td["episode"]).numel())}
    for key, value in actual.items():
        if key in meta and meta[key] != value:
            raise ValueError(
                f"{path / META_FILE} records {key} = {meta[key]!r} but {path / TD_DIR} holds {value}; "
                "the set is inconsistent (altered metadata or tensors), refusing to load it."
            )


def _load_checked(path: Path, *, manifest: bool) -> tuple[TensorDictBase, dict]:
    """The set at ``path`` read and checked (links, keys, sizes, metadata fields and counts;
    with ``manifest`` the files' hashes last, after the checks that name a more specific cause)."""
    meta = load_metadata(path)
    # read-only, no pickle, no link followed: sizes checked against meta.json before any byte is
    # read; an UnsafeFileError (a ValueError) names the offending file
    td = read_tensordict(path / TD_DIR)
    keys = set(td.keys(include_nested=True, leaves_only=True))
    if {"observation", "action", "episode"} <= keys:
        _check_against_metadata(td, meta, path)
    if manifest:
        verify_manifest(path)
    return td, meta


def rehash_demonstrations(name_or_path) -> dict:
    """(Re)write the ``manifest.json`` of a demonstration set made or edited outside
    :func:`save_demonstrations`, after every check :func:`load_demonstrations` makes but the
    manifest's (links, keys, sizes, metadata fields and counts, :func:`validate_demonstrations`):
    a set that would be refused for another reason is refused here too, not blessed. Returns
    ``{"path", "files", "new", "added", "changed", "removed"}`` (relative names, against the
    previous manifest; ``new``: there was no readable one)."""
    path = resolve_set(name_or_path)
    td, _ = _load_checked(path, manifest=False)
    validate_demonstrations(td)
    try:
        before = read_manifest(path)
    except ManifestMismatchError:
        before = {}
    write_manifest(path)
    after = read_manifest(path)
    return {"path": path, "files": len(after), "new": not before,
            "added": sorted(set(after) - set(before)), "removed": sorted(set(before) - set(after)),
            "changed": sorted(k for k in set(after) & set(before) if after[k] != before[k])}


def load_demonstrations(name_or_path, *, env=None, num_transitions: int | None = None,
                        num_episodes: int | None = None, subsample: int | None = None,
                        subsample_seed: int = 0, coverage: float | None = None,
                        coverage_seed: int = 0, fraction: float | None = None,
                        fraction_seed: int = 0) -> TensorDictBase:
    """Loads a demonstration set into memory and validates it.

    Args:
        name_or_path: a shipped set's name (see :func:`~torchrl_fmirl.data.store.available_demonstrations`, e.g.
            ``"pointmaze"``) or a directory written by :func:`save_demonstrations`.
        env: if given, observation / action shapes and dtypes are checked against its specs, and
            every action must lie inside its action space.
        num_transitions: keep only the first ``N`` transitions (after ``num_episodes``).
        num_episodes: keep only the first ``N`` episodes (after ``coverage``).
        subsample: keep one transition in every ``k`` of each episode, at a random offset per
            episode (GAIL's protocol; after ``num_episodes``, before ``num_transitions``).
        subsample_seed: seed of those offsets.
        coverage: for PointMaze sets (metadata with ``maze_map``), keep only the episodes of
            the fraction ``coverage`` of start/goal scenarios chosen with ``coverage_seed``
            (:func:`torchrl_fmirl.data.coverage.subset_by_coverage`; applied first).
        coverage_seed: seed of that scenario choice (one seed gives nested levels).
        fraction: keep a random ``int(fraction * N)`` of the ``N`` transitions left after the
            options above (applied last; the FM-IRL authors' ``traj-frac``).
        fraction_seed: seed of that draw (the authors draw it with the run's seed).

    Returns:
        A ``TensorDict`` with batch ``[N]`` and the keys listed in this module's docstring.

    The files are only read (never mapped writable, never grown, no symbolic link followed),
    nothing is unpickled, each ``.memmap`` must have the size its ``meta.json`` gives,
    ``metadata.json``'s fields their types and its counts and dims those of the tensors, and
    every file the SHA-256 and size ``manifest.json`` records; a folder breaking any of this is
    refused naming the file.
    """
    path = resolve_set(name_or_path)
    td, meta = _load_checked(path, manifest=True)
    validate_demonstrations(td, env)
    if coverage is not None:
        from torchrl_fmirl.data.coverage import subset_by_coverage

        if meta.get("task") != "pointmaze" or "maze_map" not in meta:
            raise ValueError(
                f"coverage={coverage} needs a pointmaze demonstration set whose metadata.json records "
                f"'maze_map' (recipes/tools/collect_demos.py writes it); {path} is task {meta.get('task')!r}"
                + ("" if "maze_map" in meta else " without one") + "."
            )
        td = subset_by_coverage(td, meta["maze_map"], coverage, coverage_seed, meta.get("maze_size_scaling", 1.0))
    return subset_demonstrations(td, num_transitions=num_transitions, num_episodes=num_episodes,
                                 subsample=subsample, subsample_seed=subsample_seed,
                                 fraction=fraction, fraction_seed=fraction_seed)



DEMONSTRATION_METRICS = ("return", "success")


def demonstration_score(name_or_path, metric: str, **subset) -> float:
    """The level of the demonstrations a run learns from: the mean, over the episodes that keep
    at least one transition in the subset ``subset`` selects (the :func:`load_demonstrations`
    options, e.g. ``**subset_options(cfg.demos)``), of each whole episode's ``metric``:
    ``"return"`` (:func:`episode_returns`) or ``"success"`` (:func:`episode_final_success`).

    The values come from the full episodes, so a cut that keeps parts of an episode
    (``fraction``, ``subsample``, ``num_transitions``) does not shorten its return. Without
    subset options this is the set's ``metadata.json`` ``<metric>_mean``. It is the "1" of a
    normalized score: a run trained on one episode is measured against that episode, not
    against the mean of a set it never saw.

    Examples:
        >>> from torchrl_fmirl.data import demonstration_score, load_metadata
        >>> whole = demonstration_score("hopper", "return")
        >>> abs(whole - load_metadata("hopper")["return_mean"]) < 1e-3
        True
        >>> one = demonstration_score("hopper", "return", num_episodes=1)
        >>> bool(one > 0)
        True
    """
    if metric not in DEMONSTRATION_METRICS:
        raise ValueError(f"metric must be one of {DEMONSTRATION_METRICS}, got {metric!r}.")
    full = load_demonstrations(name_or_path)
    key = ("next", "reward") if metric == "return" else ("next", "success")
    if key not in full.keys(True):
        raise ValueError(f"demonstrations {name_or_path!s} have no {key!r}, so their {metric} is unknown.")
    per_episode = (episode_returns(full) if metric == "return" else episode_final_success(full)).double()
    ids = torch.unique_consecutive(full["episode"])
    kept = load_demonstrations(name_or_path, **subset)["episode"] if subset else ids
    present = torch.isin(ids, kept)
    return float(per_episode[present].mean())
