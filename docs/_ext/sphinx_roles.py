"""A Griffe extension for the API reference (mkdocs.yml): the package's docstrings write
cross-references as Sphinx roles (``:class:`FlowMatchingDiscriminator```, ``:meth:`~X.sample```),
which read well in ``help()`` and an editor but which mkdocstrings' Markdown shows as raw text.
Each role becomes an autorefs link, ``[`FlowMatchingDiscriminator`][<the page's identifier>]``,
when its target is an object the reference renders (a ``::: identifier`` line of docs/api/*.md,
or a documented public member of a class rendered there), resolved as Python would from where the
docstring sits (its class, its module's names and imports, the package); any other target
(torchrl, torch, a private helper) becomes inline code."""
from __future__ import annotations

import re
from pathlib import Path

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|mod|data|obj|exc|const):`(~?)\.?([^`<]+?)\s*(?:<([^>`]+)>)?`")
API_PAGES = Path(__file__).resolve().parents[1] / "api"


def rendered_identifiers() -> list[str]:
    """The ``::: identifier`` lines of the API pages, in page order."""
    found = []
    for page in sorted(API_PAGES.glob("*.md")):
        found += re.findall(r"^::: *([\w.]+)", page.read_text(), flags=re.M)
    return found


class SphinxRoles(griffe.Extension):
    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        collection = pkg.modules_collection
        self.collection = collection
        self.anchors: dict[str, str] = {}  # canonical path -> the identifier the reference renders it under
        for ident in rendered_identifiers():
            obj = self._get(ident)
            if obj is not None:
                self.anchors.setdefault(self._canonical(obj), ident)
        for obj in self._walk(pkg):
            if obj.docstring is not None and ":`" in obj.docstring.value:
                obj.docstring.value = ROLE.sub(lambda m, o=obj: self._replace(m, o), obj.docstring.value)

    def _walk(self, obj):
        yield obj
        for member in obj.members.values():
            if not member.is_alias and member.is_module | member.is_class | member.is_function | member.is_attribute:
                yield from self._walk(member)

    def _get(self, path: str):
        try:
            return self.collection.get_member(path)
        except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
            return None

    @staticmethod
    def _canonical(obj) -> str:
        try:
            return obj.canonical_path
        except (griffe.AliasResolutionError, griffe.CyclicAliasError):
            return obj.path

    def _resolve(self, target: str, obj) -> str | None:
        """The rendered identifier of ``target`` seen from ``obj``, or None."""
        head, _, rest = target.partition(".")
        candidates = [target]
        scope = obj
        while scope is not None:
            member = scope.members.get(head) if hasattr(scope, "members") else None
            if member is not None:
                base = member.target_path if member.is_alias else member.path
                candidates.insert(0, base + ("." + rest if rest else ""))
                break
            scope = scope.parent
        for path in candidates:
            found = self._get(path)
            if found is None:
                continue
            canonical = self._canonical(found)
            if canonical in self.anchors:
                return self.anchors[canonical]
            owner, _, name = canonical.rpartition(".")
            # a member is rendered under its class when public and documented (mkdocstrings
            # leaves out members without a docstring, and inherited ones)
            if owner in self.anchors and not name.startswith("_") and found.docstring is not None:
                return f"{self.anchors[owner]}.{name}"
        return None

    def _replace(self, match: re.Match, obj) -> str:
        tilde, text, explicit = match.groups()
        target = (explicit or text).strip().lstrip("~.")
        shown = text.strip() if explicit else (target.rsplit(".", 1)[-1] if tilde else target)
        ident = self._resolve(target, obj)
        return f"[`{shown}`][{ident}]" if ident else f"`{shown}`"
