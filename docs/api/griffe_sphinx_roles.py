"""A griffe extension for the API reference: Sphinx-style roles in numpy docstrings.

The package's docstrings follow numpydoc, cross-referencing with Sphinx roles
(``:func:`project```, ``:class:`~napari_volume_puzzle.data.table.SegmentTable```,
``:mod:`.density```). mkdocstrings renders Markdown, where such a role would show up
verbatim. Once griffe has loaded the package this extension rewrites every docstring:

* a role whose target is an object of the package that the reference pages render
  becomes an autorefs link, ``[`SegmentTable`][napari_volume_puzzle.data.table.SegmentTable]``;
  the target is resolved like Sphinx does (``~`` shows the last name only, a leading
  ``.`` is relative to the current module or package, a bare name is looked up in the
  scope of the documented object, then along its parents);
* any other role (numpy, pandas, the standard library, private helpers) becomes plain
  code, ``` `numpy.random.default_rng` ```, as there are no external inventories offline;
* a paragraph that numpydoc allows after the last item of a Parameters / Attributes
  section (griffe would read it as one more item) is moved into a Notes section.

Nothing in the package is changed; only what the reference pages show.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?P<role>mod|class|func|meth|attr|data|obj|exc|const|type):`(?P<target>[^`]+)`")
ITEM_SECTIONS = {"parameters", "other parameters", "attributes"}
ITEM = re.compile(r"^\*{0,2}[A-Za-z_]\w*(\s*,\s*\*{0,2}[A-Za-z_]\w*)*(\s*:.*)?$")
DASHES = re.compile(r"^-{3,}\s*$")


def _walk(obj: griffe.Object):
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _walk(member)


def _close_item_sections(text: str) -> str:
    """Put a free paragraph that follows a Parameters / Attributes list into a Notes section."""
    lines = text.split("\n")
    out: list[str] = []
    section = ""
    for i, line in enumerate(lines):
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.strip() and DASHES.match(nxt):
            section = line.strip().lower()
        elif (
            section in ITEM_SECTIONS
            and line
            and not line[0].isspace()
            and not DASHES.match(line)
            and i > 0
            and not lines[i - 1].strip()
            and not ITEM.match(line)
        ):
            out += ["Notes", "-----"]
            section = "notes"
        out.append(line)
    return "\n".join(out)


def _scope_lookup(obj: griffe.Object, name: str) -> str | None:
    """Full path of ``name`` as seen from ``obj`` (its members, then its parents')."""
    scope: griffe.Object | None = obj
    while scope is not None:
        if name in scope.members:
            member = scope.members[name]
            return member.target_path if member.is_alias else member.path
        scope = scope.parent
    return None


class SphinxRoles(griffe.Extension):
    """Rewrite Sphinx roles in the docstrings of the package into Markdown (see the module)."""

    def __init__(self) -> None:
        super().__init__()
        self.package: griffe.Module | None = None
        self.exported: dict[str, str] = {}  # canonical path -> top-level name, for the _napari glue

    # griffe >= 1.14 calls on_package, older releases on_package_loaded
    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        self.package = pkg
        for name, member in pkg.members.items():
            if member.is_alias and not name.startswith("_"):
                self.exported[member.target_path] = member.path
        for obj in _walk(pkg):
            if obj.docstring is not None:
                text = _close_item_sections(obj.docstring.value)
                obj.docstring.value = ROLE.sub(lambda m, obj=obj: self._role(obj, m), text)

    on_package_loaded = on_package

    # ------------------------------------------------------------------ resolution
    def _lookup(self, path: str) -> griffe.Object | None:
        assert self.package is not None
        parts = path.split(".")
        if parts[0] != self.package.name:
            return None
        obj: Any = self.package
        for part in parts[1:]:
            members = getattr(obj, "members", None)
            if members is None or part not in members:
                return None
            obj = members[part]
            if obj.is_alias:
                try:
                    obj = obj.final_target
                except (griffe.AliasResolutionError, griffe.CyclicAliasError):
                    return None
        return obj

    def _resolve(self, obj: griffe.Object, target: str) -> str | None:
        module = obj if obj.is_module else obj.module
        if target.startswith("."):
            bases = [module.path]
            if module.parent is not None:
                bases.append(module.parent.path)
            for base in bases:
                if self._lookup(base + target) is not None:
                    return base + target
            return None
        head, _, rest = target.partition(".")
        if self.package is not None and head == self.package.name:
            return target if self._lookup(target) is not None else None
        found = _scope_lookup(obj, head)
        if found is None:
            return None
        full = f"{found}.{rest}" if rest else found
        return full if self._lookup(full) is not None else None

    def _rendered(self, path: str) -> bool:
        """Whether the reference pages show ``path`` (public, documented, in a public module)."""
        target = self._lookup(path)
        if target is None:
            return False
        path = target.path
        if path in self.exported:
            return True
        if any(part.startswith("_") and not part.startswith("__") for part in path.split(".")[1:]):
            return False
        if target.is_module:
            return True
        if target.docstring is None and not target.is_class:
            return False
        # a member of a class is shown when its class is
        parent = target.parent
        return parent is None or parent.is_module or self._rendered(parent.path)

    def _role(self, obj: griffe.Object, match: re.Match[str]) -> str:
        target = match["target"].strip()
        short = target.startswith("~")
        target = target.lstrip("~")
        shown = target.rsplit(".", 1)[-1] if short else target.lstrip(".")
        path = self._resolve(obj, target)
        if path is None or not self._rendered(path):
            return f"`{shown}`"
        canonical = self._lookup(path).path  # type: ignore[union-attr]
        return f"[`{shown}`][{self.exported.get(canonical, canonical)}]"
