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
  section (griffe would read it as one more item) is moved into a Notes section;
* a Methods / Functions / Classes / Modules section whose items are not Python names
  (``"pca"``, the values of an argument) becomes a bold title over a Markdown list,
  instead of a table of functions;
* reStructuredText's ``.. math:: expr`` becomes an indented (code) line and a paragraph's
  closing ``::`` (a literal block follows) a single colon.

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
LIST_SECTIONS = {"methods", "functions", "classes", "modules"}
NAME = re.compile(r"^[A-Za-z_][\w.]*(\(.*\))?(\s*:.*)?$")
MATH = re.compile(r"^(?P<indent>\s*)\.\. math::\s*(?P<expr>.*)$")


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


def _is_header(lines: list[str], i: int) -> bool:
    return bool(lines[i].strip()) and i + 1 < len(lines) and bool(DASHES.match(lines[i + 1]))


def _list_sections(text: str) -> str:
    """A Methods-like section that lists values rather than names, as a bold title and a list."""
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        if not (_is_header(lines, i) and lines[i].strip().lower() in LIST_SECTIONS):
            out.append(lines[i])
            i += 1
            continue
        end = i + 2
        while end < len(lines) and not _is_header(lines, end):
            end += 1
        body = lines[i + 2 : end]
        items = [ln for ln in body if ln.strip() and not ln[0].isspace()]
        if all(NAME.match(ln) for ln in items):
            out += lines[i:end]
        else:
            out += [f"**{lines[i].strip()}**", ""]
            first = False
            for ln in body:
                if ln.strip() and not ln[0].isspace():
                    out.append(f"- {ln.strip()}")
                    first = True
                elif ln.strip() and first:
                    out[-1] += ": " + ln.strip()
                    first = False
                elif ln.strip():
                    out.append("    " + ln.strip())
            out.append("")
        i = end
    return "\n".join(out)


def _rst_to_markdown(text: str) -> str:
    """``.. math::`` lines and literal-block ``::`` markers, in Markdown."""
    out = []
    for line in text.split("\n"):
        math = MATH.match(line)
        if math:
            line = "    " + math["expr"]
        elif line.rstrip().endswith("::") and not line.lstrip().startswith(">>>"):
            line = line.rstrip()[:-1]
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
                text = _rst_to_markdown(_list_sections(_close_item_sections(obj.docstring.value)))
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
