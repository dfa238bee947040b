"""The ``Examples:`` of the package's docstrings run as written (``doctest``), so an example that
drifts from the API fails here instead of in a user's session."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


_RUNNER = """
import doctest, importlib, json, sys, torch
results = {}
for name in sys.argv[1:]:
    torch.manual_seed(0)
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    r = doctest.testmod(importlib.import_module(name), optionflags=flags, report=True)
    results[name] = [r.attempted, r.failed]
print("RESULTS " + json.dumps(results))
"""


def test_examples_run():
    """Every module's examples, in one fresh interpreter: an example may register things (a
    discriminator kind) that the rest of the suite must not see."""
    modules = modules_with_examples()
    proc = subprocess.run([sys.executable, "-c", _RUNNER, *modules], capture_output=True, text=True, timeout=600,
                          cwd=PACKAGE.parent)
    line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULTS ")), None)
    assert proc.returncode == 0 and line, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads(line[len("RESULTS "):])
    assert set(results) == set(modules)
    assert all(attempted > 0 for attempted, _ in results.values()), results
    failed = {m: f for m, (_, f) in results.items() if f}
    assert not failed, f"failing examples {failed}:\n{proc.stdout[-6000:]}"
