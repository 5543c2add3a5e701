"""The examples of the command-line, scripting, cluster and pattern-finder pages run, and print what the pages show.

``docs/examples.py`` runs a page like a notebook (python blocks in order, each checked
against the ``text`` block under it; ``$ volume-puzzle`` lines through the command). The
pages render pictures, so those runs are GL tests.
"""

from __future__ import annotations

import re
import shlex
import sys

import pytest

from conftest import REPO

PAGES = ("scripting.md", "cli.md", "cluster.md", "patterns.md")
sys.path.insert(0, str(REPO / "docs"))

import examples  # noqa: E402 (docs/examples.py)


@pytest.mark.parametrize("page", PAGES)
def test_the_page_shows_outputs_and_existing_pictures(page):
    """Every python block that prints has its output under it, every command parses, every picture exists."""
    from napari_volume_puzzle.cli import build_parser

    text = (REPO / "docs" / page).read_text()
    found = examples.blocks(text)
    runnable = [b for b in found if b.lang in ("python", "console")]
    assert runnable, f"{page} has no examples"
    for k, block in enumerate(found):
        if block.lang == "python" and "print(" in block.code:
            after = found[k + 1] if k + 1 < len(found) else None
            assert after is not None and after.lang == "text" and examples._adjacent(text, block, after), (
                f"{page}: python block {k} has no output block under it"
            )
        if block.lang == "console":
            for line in block.code.splitlines():
                if line.startswith("$ "):
                    argv = shlex.split(line[2:])
                    assert argv[0] == "volume-puzzle"
                    build_parser().parse_args(argv[1:])  # exits (fails the test) on a bad command
    for picture in re.findall(r"\]\((images/[^)]+)\)", text):
        assert (REPO / "docs" / picture).is_file(), f"{page} shows {picture}, which docs/images lacks"


@pytest.mark.gl
@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES)
def test_the_page_runs(page, tmp_path, request):
    from conftest import _require_display

    _require_display()
    request.getfixturevalue("qapp")
    folder = examples.workdir_with_data(tmp_path, REPO)
    results = examples.run_page(REPO / "docs" / page, folder)  # raises on a wrong output or a failed command
    assert results
    pictures = {"scripting.md": ["cells.png"], "cli.md": ["cells.png", "neurons.png"], "cluster.md": ["cells.png"]}
    for picture in pictures.get(page, []):
        assert (folder / picture).stat().st_size > 1000


def test_outputs_marked_as_varying_compare_words_and_layout_but_not_numbers(tmp_path):
    page = tmp_path / "page.md"
    code = f"print('2 peaks; sizes [23, 31]; alpha 0.34')  {examples.VARIES}\n"
    for shown, ok in [
        ("2 peaks; sizes [34, 20]; alpha 0.5\n", True),
        ("3 peaks; sizes [23, 31]; alpha -1.5e-3\n", True),
        ("2 valleys; sizes [23, 31]; alpha 0.34\n", False),  # a word differs
        ("2 peaks; sizes [23, 31, 7]; alpha 0.34\n", False),  # one number more
        ("2 peaks; sizes [23, 31]; alpha 0.34\nmore\n", False),  # a line more
    ]:
        page.write_text(f"```python\n{code}```\n\n```text\n{shown}```\n")
        if ok:
            examples.run_page(page, tmp_path)
        else:
            with pytest.raises(AssertionError, match="printed"):
                examples.run_page(page, tmp_path)
    # without the mark, numbers count
    page.write_text("```python\nprint('2 peaks')\n```\n\n```text\n3 peaks\n```\n")
    with pytest.raises(AssertionError, match="printed"):
        examples.run_page(page, tmp_path)
