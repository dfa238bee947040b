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


def test_every_public_name_has_an_example():
    """Catches a class or function of ``torchrl_fmirl.__all__`` (what users start from) without a
    runnable example, or one whose example sits in a module the runner below does not visit."""
    import torchrl_fmirl

    have = set(modules_with_examples())
    missing = []
    for name in torchrl_fmirl.__all__:
        obj = getattr(torchrl_fmirl, name)
        doc = obj.__doc__ or ""
        if "Examples:" not in doc or ">>>" not in doc or obj.__module__ not in have:
            missing.append(name)
    assert not missing, f"no doctested Examples: {missing}"


@pytest.mark.parametrize("module", modules_with_examples())
def test_examples_run(module):
    torch.manual_seed(0)
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    result = doctest.testmod(importlib.import_module(module), optionflags=flags, verbose=False, report=True)
    assert result.attempted > 0, f"{module}: no example found"
    assert result.failed == 0, f"{module}: {result.failed} of {result.attempted} example lines failed (see the output)"
