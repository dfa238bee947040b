"""The ``Examples:`` of the package's docstrings run as written (``doctest``), so an example that
drifts from the API fails here instead of in a user's session."""
from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import pytest
import torch

PACKAGE = Path(__file__).resolve().parents[1] / "torchrl_fmirl"


def modules_with_examples() -> list[str]:
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if ">>>" in path.read_text():
            parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
            names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def test_the_building_blocks_have_examples():
    """Catches an example deleted from a component users start from."""
    have = set(modules_with_examples())
    for module in ("torchrl_fmirl.objectives.discriminator_loss", "torchrl_fmirl.objectives.ppo_loss",
                   "torchrl_fmirl.transforms.fm_reward", "torchrl_fmirl.data.demonstrations"):
        assert module in have, module


@pytest.mark.parametrize("module", modules_with_examples())
def test_examples_run(module):
    torch.manual_seed(0)
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    result = doctest.testmod(importlib.import_module(module), optionflags=flags, verbose=False, report=True)
    assert result.attempted > 0, f"{module}: no example found"
    assert result.failed == 0, f"{module}: {result.failed} of {result.attempted} example lines failed (see the output)"
