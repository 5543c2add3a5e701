"""Assembly of the GLSL sources in ``shaders/``: one strict placeholder expander.

Placeholder syntax
------------------
A placeholder is a name in double braces, ``{{name}}`` (``name`` a Python
identifier, no spaces inside the braces).  GLSL never writes two braces in a
row, so a placeholder cannot be mistaken for shader code, and words such as
``level`` in the code or in a comment are never touched.  Two kinds:

* **block**: a placeholder alone on its line (only whitespace around it).  The
  value may span several lines; each non-empty line of it is inserted with the
  placeholder's indentation prepended, so snippet files are written at column 0.
  An empty value removes the line.
* **inline**: any other placeholder.  The value replaces it verbatim and must be
  a single line.

:func:`expand` is strict: a placeholder left without a value, a value that the
template does not use, a multi-line value for an inline placeholder, a value
that itself still holds a placeholder, and stray ``{{`` are all errors, so a
template and the code that fills it cannot silently drift apart.  Values are
inserted as they are (never expanded again): a snippet is expanded first, then
inserted.

The leading ``//`` comment block of every shader file (up to the first blank
line) is documentation for the reader and may name the file's placeholders;
:func:`load` drops it, so it is never expanded and never reaches the GPU.

The ``$name`` variables in the shaders are a different thing: they belong to
vispy, which fills them with the transform functions of each view (``$transform``,
``$to_camera``, ``$from_camera``) when it compiles the program.  Everything
that this package fills itself goes through :func:`expand`.
"""

from __future__ import annotations

import functools
import re
from importlib import resources

__all__ = ["expand", "load", "placeholders"]

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_INLINE = re.compile(r"\{\{(" + _NAME + r")\}\}")
_BLOCK = re.compile(r"^([ \t]*)\{\{(" + _NAME + r")\}\}[ \t]*$")


@functools.cache
def load(name: str) -> str:
    """Text of the shader file ``shaders/<name>`` without its leading comment block.

    Parameters
    ----------
    name : str
        File name inside the package's ``render/shaders`` folder.

    Returns
    -------
    str
        The file's text without its leading block of ``//`` lines and the blank
        lines after it (that block documents the file and its placeholders; it
        is dropped so that it is never expanded).  Comments after the first
        blank line are code comments and stay.  Cached: the files are read once.
    """
    text = resources.files(__package__).joinpath("shaders").joinpath(name).read_text(encoding="utf-8")
    lines = text.splitlines()
    start = 0
    while start < len(lines) and lines[start].lstrip().startswith("//"):
        start += 1
    while start < len(lines) and not lines[start].strip():
        start += 1
    return "\n".join(lines[start:]) + "\n"


def placeholders(template: str) -> set[str]:
    """Names of all ``{{name}}`` placeholders (block and inline) in ``template``."""
    return set(_INLINE.findall(template))


def _as_text(name: str, value: object) -> str:
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise TypeError(f"value for placeholder {{{{{name}}}}} must be str or int, got {type(value).__name__}")
    text = str(value)
    if "{{" in text:
        raise ValueError(f"value for placeholder {{{{{name}}}}} still holds a placeholder: expand it first")
    return text


def expand(template: str, **values: str | int) -> str:
    """Replace every ``{{name}}`` placeholder of ``template`` by ``values[name]``.

    Parameters
    ----------
    template : str
        GLSL text with placeholders (see the module docstring for the syntax).
    **values : str or int
        One value per placeholder name; ints are written in decimal.  A block
        placeholder takes any number of lines (indented like the placeholder),
        an inline one a single line.

    Returns
    -------
    str
        The expanded text, with the line structure of ``template`` (a block
        placeholder with an empty value leaves no line behind).

    Raises
    ------
    ValueError
        If a placeholder has no value, a value is not used by the template, an
        inline placeholder gets a multi-line value, a value holds a placeholder
        itself, or the template holds a ``{{`` that is not a placeholder.  The
        message names the placeholders concerned.
    TypeError
        If a value is neither ``str`` nor ``int``.
    """
    texts = {name: _as_text(name, value) for name, value in values.items()}
    used = placeholders(template)
    missing = sorted(used - texts.keys())
    unused = sorted(texts.keys() - used)
    if missing or unused:
        parts = []
        if missing:
            parts.append("no value for " + ", ".join(f"{{{{{n}}}}}" for n in missing))
        if unused:
            parts.append("the template has no placeholder " + ", ".join(f"{{{{{n}}}}}" for n in unused))
        raise ValueError("; ".join(parts))
    if "{{" in _INLINE.sub("", template):
        bad = sorted({line.strip() for line in template.splitlines() if "{{" in _INLINE.sub("", line)})
        raise ValueError(f"malformed placeholder (write {{{{name}}}}, no spaces) in: {bad}")

    def inline(match: re.Match[str]) -> str:
        name = match.group(1)
        text = texts[name]
        if "\n" in text:
            raise ValueError(
                f"placeholder {{{{{name}}}}} is inline (not alone on its line) but its value has several lines"
            )
        return text

    out: list[str] = []
    for line in template.splitlines():
        block = _BLOCK.match(line)
        if block:
            indent, name = block.groups()
            out.extend(indent + sub if sub.strip() else "" for sub in texts[name].splitlines())
        else:
            out.append(_INLINE.sub(inline, line))
    return "\n".join(out) + ("\n" if template.endswith("\n") else "")
