"""Run a docs page like a notebook: what ``tests/test_docs_examples.py`` and ``make_screenshots.py`` share.

A page's fenced blocks run in order, in one namespace, in a working folder where
``tests/data`` (the vendored volumes) is reachable:

* ```` ```python ````: executed; the ```` ```text ```` block right after it, if any, is
  its expected standard output (compared exactly, or with numbers masked where the
  block says :data:`VARIES`; ``update=True`` rewrites it);
* ```` ```console ````: each ``$ volume-puzzle ...`` line runs the command in this process
  (it must exit 0); the other lines are its output, shown but not compared (timings
  vary), rewritten with ``update=True``;
* any other block (``bash`` job scripts, ``text`` not after a python block) is shown only.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

FENCE = re.compile(r"^```(\w*)\n(.*?)^```\n", re.S | re.M)

#: a python block holding this comment prints numbers that depend on floating point
#: beyond IEEE (UMAP / t-SNE layouts differ between processor types): its output is
#: compared with every number masked, so the words, the lines and the layout still count
VARIES = "# numbers vary by processor"
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


@dataclass
class Block:
    lang: str
    code: str
    start: int  # span of the block's body in the page text
    end: int


def blocks(text: str) -> list[Block]:
    """The fenced blocks of a page, in order."""
    out = []
    for m in FENCE.finditer(text):
        out.append(Block(m.group(1), m.group(2), m.start(2), m.end(2)))
    return out


def _run_python(code: str, namespace: dict) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(code, "<docs>", "exec"), namespace)
    return buf.getvalue()


def _run_console(code: str) -> tuple[str, str]:
    """Run the ``$ volume-puzzle`` lines; returns (the block with fresh outputs, all output)."""
    from napari_volume_puzzle.cli import main

    lines_out = []
    everything = []
    for line in code.splitlines():
        if not line.startswith("$ "):
            continue
        lines_out.append(line)
        argv = shlex.split(line[2:])
        if argv[:1] != ["volume-puzzle"]:
            raise AssertionError(f"console lines run volume-puzzle only: {line}")
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(argv[1:])
        text = err.getvalue() + out.getvalue()
        everything.append(text)
        if rc != 0:
            raise AssertionError(f"{line} exited {rc}:\n{text}")
        lines_out.extend(text.rstrip("\n").splitlines())
    return "\n".join(lines_out) + "\n", "".join(everything)


def run_page(page: Path, workdir: Path, *, update: bool = False) -> list[tuple[Block, str]]:
    """Run the page's blocks in ``workdir``; returns (block, what it printed) per block run.

    Raises
    ------
    AssertionError
        If a python block prints other than its ```` ```text ```` block says (without
        ``update``), or a command exits non-zero.
    """
    text = page.read_text()
    found = blocks(text)
    namespace: dict = {"__name__": "__docs__"}
    results: list[tuple[Block, str]] = []
    replacements: list[tuple[Block, str]] = []
    here = os.getcwd()
    os.chdir(workdir)
    try:
        for k, block in enumerate(found):
            if block.lang == "python":
                printed = _run_python(block.code, namespace)
                results.append((block, printed))
                after = found[k + 1] if k + 1 < len(found) else None
                expected = (
                    after if after is not None and after.lang == "text" and _adjacent(text, block, after) else None
                )
                if expected is not None:
                    if update:
                        replacements.append((expected, printed))
                    elif not _same_output(printed, expected.code, VARIES in block.code):
                        raise AssertionError(
                            f"{page.name}: block {k} printed\n{printed}\nbut the page shows\n{expected.code}"
                        )
            elif block.lang == "console":
                fresh, printed = _run_console(block.code)
                results.append((block, printed))
                if update:
                    replacements.append((block, fresh))
    finally:
        os.chdir(here)
    if update and replacements:
        for block, new in sorted(replacements, key=lambda r: r[0].start, reverse=True):
            text = text[: block.start] + new + text[block.end :]
        page.write_text(text)
    return results


def _same_output(printed: str, expected: str, numbers_vary: bool) -> bool:
    """Exact comparison; for a block marked with :data:`VARIES`, numbers are masked."""
    if not numbers_vary:
        return printed == expected
    return NUMBER.sub("#", printed) == NUMBER.sub("#", expected)


def _adjacent(text: str, a: Block, b: Block) -> bool:
    """Whether block ``b`` follows ``a`` with only blank lines between them."""
    between = text[a.end : b.start]
    return re.fullmatch(r"```\n\s*```text\n", between) is not None


def workdir_with_data(folder: Path, repo: Path) -> Path:
    """``folder`` with ``tests/data`` linked in (the pages' paths are relative to the repository)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tests").mkdir(exist_ok=True)
    link = folder / "tests" / "data"
    if not link.exists():
        link.symlink_to(repo / "tests" / "data", target_is_directory=True)
    return folder
