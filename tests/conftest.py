"""Shared fixtures: a really shown napari viewer under a (virtual) display and pixel read-back.

GL tests need an X display: ``make test`` starts Xvfb when none is set. Without one these
tests fail (they are never skipped): a skipped rendering test proves nothing.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"  # vendored real volumes (see data/README.md)


def _require_display() -> None:
    if not os.environ.get("DISPLAY"):
        pytest.fail(
            "GL test needs an X display: run the suite through `make test` (it starts Xvfb), or set DISPLAY",
            pytrace=False,
        )


@pytest.fixture(autouse=True)
def _view_cache_in_tmp(tmp_path_factory, monkeypatch):
    """Views of zarr-backed volumes are cached on disk: never in the user's own cache."""
    from napari_volume_puzzle.render.cache import ENV

    monkeypatch.setenv(ENV, str(tmp_path_factory.getbasetemp() / "view-cache"))


@pytest.fixture
def shown_viewer(request):
    """A napari viewer that is really shown (so screenshots are not black)."""
    _require_display()  # before Qt starts: without a display Qt would abort the process
    request.getfixturevalue("qapp")
    import napari

    viewer = napari.Viewer(show=True)
    try:
        yield viewer
    finally:
        viewer.close()


def canvas_pixels(viewer) -> np.ndarray:
    """Read the viewer's GL canvas back as an (H, W, 4) uint8 array."""
    return np.asarray(viewer.screenshot(canvas_only=True, flash=False))


def dominant_mask(img: np.ndarray, channel: int, margin: int = 40) -> np.ndarray:
    """Pixels whose `channel` exceeds both other RGB channels by `margin` (robust to shading)."""
    rgb = img[..., :3].astype(np.int32)
    others = [c for c in range(3) if c != channel]
    return (rgb[..., channel] - np.maximum(rgb[..., others[0]], rgb[..., others[1]])) > margin


@pytest.fixture
def real_data() -> Path:
    """The folder of vendored real segmentations (``tests/data``)."""
    return DATA


# --------------------------------------------------------------------------- fuzz tally
# tests/test_fuzz.py counts the inputs it tried (per suite and outcome) in this Counter;
# the terminal summary prints it, whatever the output capture.
_FUZZ_TALLY = pytest.StashKey[dict]()


@pytest.fixture(scope="session")
def fuzz_tally(pytestconfig) -> dict:
    """``{(suite, outcome): count}`` of the fuzzed inputs, printed at the end of the run."""
    return pytestconfig.stash.setdefault(_FUZZ_TALLY, {})


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    tally = config.stash.get(_FUZZ_TALLY, None)
    if not tally:
        return
    terminalreporter.write_sep("-", "fuzzed inputs")
    suites = sorted({suite for suite, _ in tally})
    for suite in suites:
        parts = {outcome: n for (s, outcome), n in tally.items() if s == suite}
        detail = ", ".join(f"{n} {outcome}" for outcome, n in sorted(parts.items()))
        terminalreporter.write_line(f"{suite}: {sum(parts.values())} inputs ({detail})")
    terminalreporter.write_line(f"total: {sum(tally.values())} inputs tried")
