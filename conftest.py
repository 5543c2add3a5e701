"""pytest configuration of the docstring examples (``--doctest-modules``, see pyproject.toml).

It sits at the top of the repository, not in the package, so that it is not installed.

Each example runs under numpy's default print options, so the arrays it shows print the
same whatever ran before it.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

# modules that need Qt widgets or a GL backend at import: their docstrings are not
# collected, so the examples run without a display
collect_ignore = [
    "src/napari_volume_puzzle/_napari/widget",
    "src/napari_volume_puzzle/render/visual.py",
    "src/napari_volume_puzzle/__main__.py",
    "benchmarks",
    "docs",
    "build",
]


@pytest.fixture(autouse=True)
def _numpy_print_defaults() -> Iterator[None]:
    """numpy's documented defaults (:func:`numpy.set_printoptions`) around each example."""
    with np.printoptions(
        precision=8,
        threshold=1000,
        edgeitems=3,
        linewidth=75,
        suppress=False,
        nanstr="nan",
        infstr="inf",
        sign="-",
        floatmode="maxprec",
        legacy=False,
    ):
        yield
