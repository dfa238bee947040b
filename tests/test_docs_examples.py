"""The runnable examples of docs/ run as written."""
import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


def python_blocks(page: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (DOCS / page).read_text(), flags=re.S)


@pytest.mark.parametrize("page", ["composition.md"])
def test_documented_example_runs(page, capsys):
    blocks = python_blocks(page)
    assert blocks, f"no python example in docs/{page}"
    for code in blocks:
        exec(compile(code, f"docs/{page}", "exec"), {"__name__": "__docs__"})
    out = capsys.readouterr().out
    assert "PPO student:" in out and "SAC student:" in out
    assert "nan" not in out
