"""Each private napari access of the plugin still works with the installed napari."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.gl


def test_resize_window(shown_viewer):
    from napari_volume_puzzle._napari._private import resize_window

    resize_window(shown_viewer, 1000, 800)
    win = shown_viewer.window._qt_window
    assert (win.width(), win.height()) == (1000, 800)
