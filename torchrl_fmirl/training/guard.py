"""The non-finite-loss guard: a NaN or inf in a loss (or in a state about to be checkpointed)
stops the run naming the quantity and the iteration, and the last good checkpoint is never
written over (:class:`~torchrl_fmirl.training.run.TrainingRun` and recipes/bc.py use it)."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import torch
from tensordict import TensorDictBase

from torchrl_fmirl.training.checkpoint import nan_entries


class NonFiniteLossError(FloatingPointError):
    """A loss (or a state about to be checkpointed) became NaN/inf. The last good checkpoint is
    never written over: it stays as it was, and the message says where it is."""


def guarded_total_loss(losses: TensorDictBase, what: str, iteration: int, on_error: Callable[[], Any]):
    """Sum of the ``loss_*`` entries; if any is NaN/inf, call ``on_error()`` (which must not write
    over the last good checkpoint; it may return a sentence saying where the last good state
    is) and stop the run naming the quantity and the iteration."""
    terms = {k: cast(torch.Tensor, v) for k, v in losses.items() if k.startswith("loss_")}
    if not terms:
        raise ValueError(f"{what}: the loss module returned no loss_* entries (keys: {list(losses.keys())})")
    for key, value in terms.items():
        if not torch.isfinite(value).all():
            where = on_error()
            raise NonFiniteLossError(
                f"{what}: {key} = {float(value.detach())} at iteration {iteration}; "
                + (where if isinstance(where, str) else "no checkpoint was written over")
            )
    return sum(terms.values())


# names of the tensors of a nested state holding NaN (+-inf is legit: unbounded action spaces); the
# checkpoint loader's own check, used by the NaN guard before a checkpoint is written
non_finite_entries = nan_entries
