"""The rendered API reference (``mkdocs build --strict``, mkdocs.yml): the docstrings' Sphinx roles
become links to the rendered objects or inline code (docs/_ext/sphinx_roles.py), never raw text."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RAW_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|mod|data|obj|exc|const):`")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    pytest.importorskip("mkdocstrings")
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_the_api_reference_shows_no_raw_sphinx_roles(site):
    """Catches the extension unplugged or a role form it does not know: the role as literal text."""
    pages = sorted((site / "api").rglob("*.html"))
    assert pages
    raw = {p.relative_to(site).as_posix(): len(RAW_ROLE.findall(p.read_text())) for p in pages}
    assert not any(raw.values()), raw


def test_roles_link_to_the_rendered_objects(site):
    """Catches links dropped (every role shown as code) or pointed at an anchor that is not on a page:
    FMRewardTransform's docstring names FlowMatchingDiscriminator, its loss and a method of it."""
    html = (site / "api" / "transforms" / "index.html").read_text()
    hrefs = set(re.findall(r'<a class="autorefs autorefs-internal"[^>]*href="([^"]+)"', html))
    for href in ("../modules/#torchrl_fmirl.modules.FlowMatchingDiscriminator",
                 "../objectives/#torchrl_fmirl.objectives.FlowMatchingDiscriminatorLoss",
                 "../modules/#torchrl_fmirl.modules.FlowMatchingDiscriminator.distance"):
        assert href in hrefs, href
    modules = (site / "api" / "modules" / "index.html").read_text()
    assert 'id="torchrl_fmirl.modules.FlowMatchingDiscriminator.distance"' in modules
    assert not (site / "_ext").exists()  # the extension is build code, not a page
