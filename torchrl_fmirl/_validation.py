"""Boundary checks shared by the components: clear ``ValueError``s instead of deep torch errors."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey


def check_finite(tensor: torch.Tensor, name: str) -> None:
    """Raise if ``tensor`` holds NaN or ±inf."""
    if tensor.is_floating_point() and not torch.isfinite(tensor).all():
        n_nan = int(torch.isnan(tensor).sum())
        n_inf = int(torch.isinf(tensor).sum())
        raise ValueError(f"{name} contains non-finite values ({n_nan} NaN, {n_inf} inf).")


def check_last_dim(tensor: torch.Tensor, expected: int, name: str) -> None:
    if tensor.ndim == 0 or tensor.shape[-1] != expected:
        raise ValueError(
            f"{name} must have trailing dimension {expected}, got shape {tuple(tensor.shape)}."
        )


def check_state_action(
    observation: torch.Tensor, action: torch.Tensor, observation_dim: int, action_dim: int
) -> None:
    """Validate a (state, action) batch against the discriminator's input size."""
    check_last_dim(observation, observation_dim, "observation")
    check_last_dim(action, action_dim, "action")
    if observation.shape[:-1] != action.shape[:-1]:
        raise ValueError(
            "observation and action batch shapes differ: "
            f"{tuple(observation.shape[:-1])} vs {tuple(action.shape[:-1])}."
        )
    check_finite(observation, "observation")
    check_finite(action, "action")


def check_labels(label: torch.Tensor) -> None:
    if label.numel() and not ((label == 0) | (label == 1)).all():
        bad = torch.unique(label[(label != 0) & (label != 1)])[:5].tolist()
        raise ValueError(f"labels must be 0 (agent) or 1 (expert), got values {bad}.")


def get_key(tensordict: TensorDictBase, key: NestedKey, what: str) -> torch.Tensor:
    """``tensordict.get(key)`` with an error that names the key and the keys present."""
    value = tensordict.get(key, None)
    if value is None:
        present = sorted(str(k) for k in tensordict.keys(include_nested=True, leaves_only=True))
        raise ValueError(
            f"{what}: key {key!r} not found in the input tensordict (leaf keys present: "
            f"{present}). Point the component at the right key with set_keys(...)."
        )
    return value


def require_optional(module: str, extra: str, what: str):
    """Import the optional dependency ``module`` (installed by ``pip install
    "torchrl_fmirl[<extra>]"``), or raise an ImportError saying which feature needs it and how
    to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise ImportError(f"{what} needs the optional dependency {module!r}, which is not installed "
                          f"({err}); install it with: pip install \"torchrl_fmirl[{extra}]\"") from err
