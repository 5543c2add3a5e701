"""Every access to napari's private API, in one place.

napari has no public API for some things this plugin needs. Each access below is
checked by ``tests/test_napari_private.py`` so that a napari upgrade that moves or
renames one fails there, loudly, rather than somewhere deep in the GUI.
"""

from __future__ import annotations

__all__ = ["resize_window"]


def resize_window(viewer, width: int, height: int) -> None:
    """Resize the viewer's main window (there is no public setter for the size)."""
    viewer.window._qt_window.resize(int(width), int(height))
