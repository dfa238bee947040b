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

import hashlib
import json
import math
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_fmirl._safe_files import (  # noqa: F401  (UnsafeFileError, read_tensordict: re-exported)
    UnsafeFileError,
    open_no_follow,
    read_tensordict,
    read_text_no_follow,
    refuse_links,
)
from torchrl_fmirl._version import __version__ as _PACKAGE_VERSION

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
_TD_DIR = "tensordict"
_META_FILE = "metadata.json"
MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = "torchrl_fmirl.manifest/1"
SHIPPED_DIR = Path(__file__).parent / "demos"


class ManifestMismatchError(UnsafeFileError):
    """A demonstration set's files differ from its ``manifest.json`` (or it has none); the
    message names the file."""


# ---------------------------------------------------------------- metadata.json fields
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_maze(v) -> bool:
    return isinstance(v, list) and all(isinstance(row, list) and all(_is_int(c) or isinstance(c, str) for c in row)
                                       for row in v)


_STRING = (lambda v: isinstance(v, str), "a string")
_COUNT = (lambda v: _is_int(v) and v >= 0, "an integer >= 0")
_NONNEG = (lambda v: _is_real(v) and v >= 0, "a finite number >= 0")
METADATA_FIELDS: dict[str, tuple[Any, str]] = {
    **dict.fromkeys(("format", "task", "env_id", "expert", "command", "actions", "metric", "torchrl_fmirl_version"),
                    _STRING),
    **dict.fromkeys(("num_transitions", "num_episodes", "obs_dim", "action_dim", "horizon", "collected_episodes",
                     "scenarios_covered", "scenarios_total", "num_scenarios"), _COUNT),
    **dict.fromkeys(("seed", "coverage_seed"), (_is_int, "an integer")),
    **dict.fromkeys(("return_std", "success_std", "collect_seconds"), _NONNEG),
    "return_mean": (_is_real, "a finite number"),
    "success_mean": (lambda v: _is_real(v) and 0 <= v <= 1, "a number in [0, 1]"),
    "coverage": (lambda v: _is_real(v) and 0 < v <= 1, "a number in (0, 1]"),
    "maze_size_scaling": (lambda v: _is_real(v) and v > 0, "a finite number > 0"),
    "knobs": (lambda v: isinstance(v, dict), "an object (knob name: value)"),
    "maze_map": (_is_maze, "a list of rows, each a list of cells"),
}
"""The known ``metadata.json`` fields and what each must be; other fields are kept unchecked."""


def check_metadata(meta: dict, where) -> None:
    """``ValueError`` naming ``where`` (the file) and the field when a known field of ``meta``
    (:data:`METADATA_FIELDS`) has the wrong type or range, e.g. ``success_mean: "abc"``."""
    for name, (ok, what) in METADATA_FIELDS.items():
        if name in meta and not ok(meta[name]):
            value = repr(meta[name])
            value = value if len(value) <= 60 else value[:57] + "..."
            raise ValueError(f"{where}: field {name!r} = {value} is not {what} (got {type(meta[name]).__name__}); "
                             "refusing the set")


# ---------------------------------------------------------------- manifest.json
def _rehash_hint(path: Path) -> str:
    return f"fmirl-rehash-demos {path} (python recipes/tools/rehash_demos.py {path})"


def _set_files(path: Path) -> list[str]:
    """Every file of the set at ``path`` but ``manifest.json``, relative, ``/``-separated, sorted;
    a symbolic link or a non-regular file anywhere is an :class:`UnsafeFileError`."""
    refuse_links(path)
    out = []
    for root, dirs, files in os.walk(path, followlinks=False):
        dirs.sort()
        for name in files:
            file = Path(root) / name
            rel = file.relative_to(path).as_posix()
            if rel == MANIFEST_FILE:
                continue
            if not file.is_file():
                raise UnsafeFileError(f"{file}: refused, not a regular file")
            out.append(rel)
    return sorted(out)


def _digest(file: Path) -> tuple[str, int]:
    h, size = hashlib.sha256(), 0
    with open_no_follow(file) as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
            size += len(chunk)
    return h.hexdigest(), size


def _manifest_of(path: Path) -> dict:
    files = {}
    for rel in _set_files(path):
        digest, size = _digest(path / rel)
        files[rel] = {"sha256": digest, "size": size}
    return {"format": MANIFEST_FORMAT, "hash": "sha256", "files": files}


def write_manifest(path) -> Path:
    """Write ``path/manifest.json``: the SHA-256 and size of every other file of the set
    (atomically: a temporary file renamed into place). Returns the manifest's path. It checks
    nothing else: :func:`rehash_demonstrations` checks the set first."""
    path = Path(path)
    text = json.dumps(_manifest_of(path), indent=1, sort_keys=True) + "\n"
    target = path / MANIFEST_FILE
    fd, tmp = tempfile.mkstemp(dir=path, prefix=f".{MANIFEST_FILE}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target


def _read_manifest(path: Path) -> dict[str, dict]:
    """The ``files`` of ``path/manifest.json``, its structure checked; refusals name it."""
    file = path / MANIFEST_FILE
    if not file.exists() and not file.is_symlink():
        raise ManifestMismatchError(
            f"{file}: missing; a demonstration set lists the SHA-256 and size of each of its files there "
            f"(save_demonstrations writes it). For a set made or edited by other means, check it, then write one with "
            f"{_rehash_hint(path)}")
    try:
        manifest = json.loads(read_text_no_follow(file))
    except (ValueError, UnicodeDecodeError) as err:
        raise ManifestMismatchError(f"{file}: not valid JSON ({err})") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT or not isinstance(files, dict):
        raise ManifestMismatchError(f"{file}: not a {MANIFEST_FORMAT} manifest (an object with 'format' and 'files')")
    for rel, entry in files.items():
        parts = rel.split("/") if isinstance(rel, str) else []
        if not parts or any(p in ("", ".", "..") for p in parts) or "\\" in rel or "\0" in rel or rel == MANIFEST_FILE:
            raise ManifestMismatchError(f"{file}: entry {rel!r} refused (not a plain relative path inside the set)")
        if not (isinstance(entry, dict) and isinstance(entry.get("sha256"), str)
                and re.fullmatch(r"[0-9a-f]{64}", entry["sha256"]) and _is_int(entry.get("size"))
                and entry["size"] >= 0):
            raise ManifestMismatchError(f"{file}: entry {rel!r} is not {{'sha256': <64 hex>, 'size': <bytes>}}")
    return files


def demonstration_digest(name_or_path) -> str | None:
    """The SHA-256 of a set's ``manifest.json`` (which holds the SHA-256 of each of its files):
    one hex string that names exactly these demonstrations, recorded in run summaries so that two
    runs can be told to have trained on the same data. ``None`` for a set without a manifest.
    A manifest that is a symbolic link is refused (:class:`UnsafeFileError`).

    Examples:
        >>> from torchrl_fmirl.data import demonstration_digest
        >>> digest = demonstration_digest("hopper")
        >>> len(digest), digest == demonstration_digest("hopper")
        (64, True)
    """
    path = _resolve(name_or_path)
    file = path / MANIFEST_FILE
    if not os.path.lexists(file):
        return None
    return hashlib.sha256(read_text_no_follow(file).encode()).hexdigest()


def verify_manifest(name_or_path) -> Path:
    """Check every file of a demonstration set against its ``manifest.json``: each listed file
    present with its size and SHA-256, no file unlisted. A :class:`ManifestMismatchError` names
    the first file that differs (and the manifest); returns the set's path."""
    path = _resolve(name_or_path)
    files = _read_manifest(path)
    manifest = path / MANIFEST_FILE
    present = _set_files(path)
    hint = (f"refusing to load the set. If the change is yours (a set edited on purpose), check it, then re-hash it: "
            f"{_rehash_hint(path)}")
    for rel in present:
        if rel not in files:
            raise ManifestMismatchError(f"{path / rel}: not listed in {manifest} (added after the set was written); "
                                        + hint)
    for rel, entry in sorted(files.items()):
        file = path / rel
        if rel not in present:
            raise ManifestMismatchError(f"{file}: listed in {manifest} but missing; " + hint)
        size = os.lstat(file).st_size
        if size != entry["size"]:
            raise ManifestMismatchError(f"{file}: {size} bytes but {manifest} records {entry['size']}: the file "
                                        "changed after the set was written; " + hint)
        digest, _ = _digest(file)
        if digest != entry["sha256"]:
            raise ManifestMismatchError(
                f"{file}: SHA-256 differs from the one recorded in {manifest}: the file changed after the set was "
                "written (corrupted or edited); " + hint)
    return path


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
    :data:`METADATA_FIELDS`). Last, ``manifest.json`` records the SHA-256 and size of each file.
    Returns ``path``.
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
    out.memmap(prefix=path / _TD_DIR)
    (path / _META_FILE).write_text(text + "\n")
    write_manifest(path)
    return path


def available_demonstrations() -> list[str]:
    """Names of the demonstration sets shipped in the package."""
    if not SHIPPED_DIR.is_dir():
        return []
    return sorted(p.name for p in SHIPPED_DIR.iterdir() if (p / _META_FILE).is_file())


def _resolve(name_or_path) -> Path:
    name = str(name_or_path)
    if name in available_demonstrations():
        return SHIPPED_DIR / name
    path = Path(name_or_path)
    if (path / _META_FILE).is_file() and (path / _TD_DIR).is_dir():
        return path
    raise ValueError(
        f"No demonstration set {name!r}: not a shipped set ({available_demonstrations()}) nor a "
        f"directory holding {_META_FILE} and {_TD_DIR}/."
    )


def load_metadata(name_or_path) -> dict:
    """The ``metadata.json`` of a shipped set (by task name) or of a set at a path. A set holding
    a symbolic link is refused (:class:`UnsafeFileError`), and so is a known field of the wrong
    type or range (``ValueError`` naming the file and the field, :func:`check_metadata`)."""
    path = _resolve(name_or_path)
    refuse_links(path)
    file = path / _META_FILE
    try:
        meta = json.loads(read_text_no_follow(file))
    except (ValueError, UnicodeDecodeError) as err:
        raise ValueError(f"{file}: not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{file}: expected a JSON object, got {type(meta).__name__}")
    check_metadata(meta, file)
    return meta


def _check_against_metadata(td: TensorDictBase, meta: dict, path: Path) -> None:
    """The counts and dims ``metadata.json`` records must be those of the stored tensors."""
    actual = {"num_transitions": int(td.shape[0]) if td.batch_dims else None,
              "obs_dim": int(td["observation"].shape[-1]), "action_dim": int(td["action"].shape[-1]),
              "num_episodes": int(torch.unique_consecutive(td["episode"]).numel())}
    for key, value in actual.items():
        if key in meta and meta[key] != value:
            raise ValueError(
                f"{path / _META_FILE} records {key} = {meta[key]!r} but {path / _TD_DIR} holds {value}; "
                "the set is inconsistent (altered metadata or tensors), refusing to load it."
            )


def _load_checked(path: Path, *, manifest: bool) -> tuple[TensorDictBase, dict]:
    """The set at ``path`` read and checked (links, keys, sizes, metadata fields and counts;
    with ``manifest`` the files' hashes last, after the checks that name a more specific cause)."""
    meta = load_metadata(path)
    # read-only, no pickle, no link followed: sizes checked against meta.json before any byte is
    # read; an UnsafeFileError (a ValueError) names the offending file
    td = read_tensordict(path / _TD_DIR)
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
    path = _resolve(name_or_path)
    td, _ = _load_checked(path, manifest=False)
    validate_demonstrations(td)
    try:
        before = _read_manifest(path)
    except ManifestMismatchError:
        before = {}
    write_manifest(path)
    after = _read_manifest(path)
    return {"path": path, "files": len(after), "new": not before,
            "added": sorted(set(after) - set(before)), "removed": sorted(set(before) - set(after)),
            "changed": sorted(k for k in set(after) & set(before) if after[k] != before[k])}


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
    :func:`episode_returns`) cover only the kept transitions.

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
    """The :func:`load_demonstrations` subset arguments found in a mapping such as a recipe's
    ``demos:`` config group (missing ones keep their defaults)."""
    out = {k: cfg[k] for k in SUBSET_OPTIONS if k in cfg and cfg[k] is not None}
    if "coverage" not in out:
        out.pop("coverage_seed", None)  # meaningless without a coverage level
    if "subsample" not in out:
        out.pop("subsample_seed", None)
    if "fraction" not in out:
        out.pop("fraction_seed", None)
    return out


def load_demonstrations(name_or_path, *, env=None, num_transitions: int | None = None,
                        num_episodes: int | None = None, subsample: int | None = None,
                        subsample_seed: int = 0, coverage: float | None = None,
                        coverage_seed: int = 0, fraction: float | None = None,
                        fraction_seed: int = 0) -> TensorDictBase:
    """Loads a demonstration set into memory and validates it.

    Args:
        name_or_path: a shipped set's name (see :func:`available_demonstrations`, e.g.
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
    path = _resolve(name_or_path)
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
