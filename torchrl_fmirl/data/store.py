"""Where a demonstration set lives and what its ``metadata.json`` may hold.

A set is a folder holding ``metadata.json`` and ``tensordict/`` (the layout in
:mod:`torchrl_fmirl.data.demonstrations`), named by its path or, for a set shipped in the
package, by its name. A known ``metadata.json`` field of the wrong type or range is refused,
naming the file and the field.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from torchrl_fmirl._safe_files import read_text_no_follow, refuse_links

TD_DIR = "tensordict"
META_FILE = "metadata.json"
SHIPPED_DIR = Path(__file__).parent / "demos"


# ---------------------------------------------------------------- metadata.json fields
def is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_maze(v) -> bool:
    return isinstance(v, list) and all(isinstance(row, list) and all(is_int(c) or isinstance(c, str) for c in row)
                                       for row in v)


_STRING = (lambda v: isinstance(v, str), "a string")
_COUNT = (lambda v: is_int(v) and v >= 0, "an integer >= 0")
_NONNEG = (lambda v: _is_real(v) and v >= 0, "a finite number >= 0")
METADATA_FIELDS: dict[str, tuple[Any, str]] = {
    **dict.fromkeys(("format", "task", "env_id", "expert", "command", "actions", "metric", "torchrl_fmirl_version"),
                    _STRING),
    **dict.fromkeys(("num_transitions", "num_episodes", "obs_dim", "action_dim", "horizon", "collected_episodes",
                     "scenarios_covered", "scenarios_total", "num_scenarios"), _COUNT),
    **dict.fromkeys(("seed", "coverage_seed"), (is_int, "an integer")),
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


def available_demonstrations() -> list[str]:
    """Names of the demonstration sets shipped in the package."""
    if not SHIPPED_DIR.is_dir():
        return []
    return sorted(p.name for p in SHIPPED_DIR.iterdir() if (p / META_FILE).is_file())


def resolve_set(name_or_path) -> Path:
    name = str(name_or_path)
    if name in available_demonstrations():
        return SHIPPED_DIR / name
    path = Path(name_or_path)
    if (path / META_FILE).is_file() and (path / TD_DIR).is_dir():
        return path
    raise ValueError(
        f"No demonstration set {name!r}: not a shipped set ({available_demonstrations()}) nor a "
        f"directory holding {META_FILE} and {TD_DIR}/."
    )


def load_metadata(name_or_path) -> dict:
    """The ``metadata.json`` of a shipped set (by task name) or of a set at a path. A set holding
    a symbolic link is refused (:class:`~torchrl_fmirl._safe_files.UnsafeFileError`), and so is a
    known field of the wrong type or range (``ValueError`` naming the file and the field,
    :func:`check_metadata`)."""
    path = resolve_set(name_or_path)
    refuse_links(path)
    file = path / META_FILE
    try:
        meta = json.loads(read_text_no_follow(file))
    except (ValueError, UnicodeDecodeError) as err:
        raise ValueError(f"{file}: not valid JSON ({err})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{file}: expected a JSON object, got {type(meta).__name__}")
    check_metadata(meta, file)
    return meta

