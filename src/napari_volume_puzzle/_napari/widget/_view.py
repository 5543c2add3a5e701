"""The viewer side of the dock widget: the custom 3D view, the segment under a click, centring.

:class:`CustomView` keeps the plugin's label-volume view
(:func:`~napari_volume_puzzle._napari.puzzle_layer.add_puzzle_volume_async`) of the layer
the widget colours: prepared in the background when it is wanted (the "custom 3D renderer"
box ticked, the viewer and the layer 3D), napari's Labels rendering showing the layer
meanwhile and whenever the view is given up (a fallback, a GL failure: a warning says why,
and the box is unticked).

:func:`segment_at` is the segment under a viewer click: in 3D the first segment along the
ray that the colours show (:func:`~napari_volume_puzzle.selection.pick_on_ray`), in 2D the
voxel's. :func:`segment_centre` and :func:`centre_camera` centre the camera on a segment.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from qtpy.QtCore import QObject, QTimer, Signal
from qtpy.QtWidgets import QCheckBox

from ._source import level0

__all__ = ["CustomView", "centre_camera", "segment_at", "segment_centre"]

logger = logging.getLogger(__name__)


class CustomView(QObject):
    """The custom 3D view of the layer being coloured.

    Parameters
    ----------
    viewer : napari.Viewer
        The viewer (the real one, not napari's public proxy).
    check : QCheckBox
        The "custom 3D renderer" box: the view is wanted while it is ticked; unticked
        (without a signal) when the view is given up.
    current : callable
        ``current()`` -> the layer being coloured now (a view that gets ready for another
        one is removed).
    notify : callable
        ``notify(level, text)`` shows a message.
    progress : callable
        ``progress(stage, fraction)`` while the view is prepared.

    Attributes
    ----------
    handle : PuzzleVolume or None
        The view shown.
    pending : PendingPuzzleVolume or None
        The view under preparation.
    closed : bool
        Set when the owner closed: nothing more is put up.

    Signals
    -------
    ready()
        A view was put up (colours chosen while it was prepared are the owner's to apply).
    gave_up()
        A shown or prepared view was given up: napari's rendering of the layer shows the
        colours again (the owner applies them).
    """

    ready = Signal()
    gave_up = Signal()

    def __init__(
        self,
        viewer: Any,
        check: QCheckBox,
        current: Callable[[], Any],
        notify: Callable[[str, str], None],
        progress: Callable[[str, float], None],
        parent: QObject | None = None,
    ) -> None:
        super().__init__(parent)
        self._viewer = viewer
        self._check = check
        self._current = current
        self._notify = notify
        self._progress = progress
        self.handle: Any = None
        self.pending: Any = None
        self.closed = False

    def is_own_layer(self, layer: Any) -> bool:
        """Whether ``layer`` is a view layer of the plugin (never a layer to colour)."""
        if self.handle is not None and layer is getattr(self.handle, "layer", None):
            return True
        return type(layer).__name__ == "PuzzleLabels"

    def wanted(self, layer: Any) -> bool:
        """The box is ticked, the viewer is 3D and ``layer`` a 3D one without a view yet."""
        return (
            not self.closed
            and self._check.isChecked()
            and layer is not None
            and getattr(layer, "ndim", 0) == 3
            and int(self._viewer.dims.ndisplay) == 3
            and self.handle is None
            and self.pending is None
        )

    def sync(self, layer: Any, colors: Any = None) -> None:
        """Start preparing the view of ``layer`` (with ``colors``, ``(ids, rgba)`` or None)
        in the background when it is wanted (:meth:`wanted`)."""
        if not self.wanted(layer):
            return
        try:
            from ..puzzle_layer import add_puzzle_volume_async

            self.pending = add_puzzle_volume_async(
                self._viewer,
                layer,
                colors=colors,
                done=lambda handle: self._on_ready(layer, handle),
                failed=lambda exc: self._on_failed(layer, exc),
                progress=self._on_progress,
            )
        except Exception as exc:
            logger.debug("custom renderer unavailable", exc_info=True)
            self.pending = None
            self._notify("warning", f"custom 3D renderer unavailable ({exc}); using napari's Labels rendering")
            self.uncheck()
            return
        if self.pending is not None and not self.pending.pending:
            self.pending = None  # done at once (no Qt application, or a fallback)

    def show_colors(self, segment_ids: np.ndarray, rgba: np.ndarray) -> bool:
        """Colour the shown view; False when there is none, or it failed (then it is
        given up, with a warning, and the box unticked)."""
        if self.handle is None:
            return False
        try:
            self.handle.set_colors(segment_ids, rgba)
            return True
        except Exception as exc:
            logger.debug("custom renderer failed", exc_info=True)
            self._notify("warning", f"custom 3D renderer failed ({exc}); using napari's Labels rendering")
            self.drop(uncheck=True)
            return False

    def drop(self, uncheck: bool = False) -> None:
        """Take the view (shown or under preparation) out; untick the box if ``uncheck``."""
        pending, self.pending = self.pending, None
        if pending is not None:
            pending.cancel()
        handle, self.handle = self.handle, None
        if handle is not None:
            try:
                handle.remove()
            except Exception:
                logger.debug("removing the puzzle volume failed", exc_info=True)
        if uncheck:
            self.uncheck()

    def uncheck(self) -> None:
        """Untick the box without its ``toggled`` signal."""
        self._check.blockSignals(True)
        self._check.setChecked(False)
        self._check.blockSignals(False)

    def _on_progress(self, stage: str, fraction: float) -> None:
        if not self.closed:
            self._progress(f"3D view: {stage}", fraction)

    def _on_ready(self, layer: Any, handle: Any) -> None:
        """The background preparation is shown (main thread)."""
        self.pending = None
        if self.closed or layer is not self._current() or not self._check.isChecked():
            with contextlib.suppress(Exception):
                handle.remove()
            return
        reason = getattr(handle, "fallback_reason", None) or getattr(handle, "gl_failure", None)
        if reason:
            self._fall_back_from(handle, reason)
            return
        self.handle = handle
        failed = getattr(getattr(handle.layer, "events", None), "custom_3d_failed", None)
        if failed is not None:  # e.g. GL_OUT_OF_MEMORY on the first 3D draw: napari's rendering takes over
            failed.connect(lambda event: QTimer.singleShot(0, lambda: self._on_view_failed(handle)))
        self.ready.emit()

    def _on_failed(self, layer: Any, exc: BaseException) -> None:
        self.pending = None
        if self.closed or layer is not self._current():
            return
        self._notify("warning", f"custom 3D renderer unavailable ({exc}); using napari's Labels rendering")
        self.uncheck()

    def _fall_back_from(self, handle: Any, reason: str) -> None:
        """Give the view up: napari's Labels rendering of the user's layer shows the colours."""
        self._notify("warning", f"custom 3D renderer not used: {reason}; using napari's Labels rendering")
        try:
            handle.remove()
        except Exception:
            logger.debug("removing the fallback handle failed", exc_info=True)
        self.uncheck()
        self.gave_up.emit()

    def _on_view_failed(self, handle: Any) -> None:
        if self.closed or self.handle is not handle:
            return
        self.handle = None
        self._fall_back_from(handle, handle.gl_failure or "the GL side failed")


def segment_at(
    layer: Any, event: Any, alphas: Callable[[], tuple[np.ndarray, np.ndarray] | None] = lambda: None
) -> int | None:
    """The segment of ``layer`` under a viewer mouse ``event`` (None: background or none).

    In 3D the first segment along the ray whose opacity ``alphas()`` (``(ids, alpha)``,
    or None: every segment) makes it shown (:func:`~napari_volume_puzzle.selection.pick_on_ray`);
    in 2D the voxel's.
    """
    data = level0(layer)
    if len(event.dims_displayed) == 3 and getattr(layer, "ndim", 0) == 3:
        from ...selection import pick_on_ray

        start, end = layer.get_ray_intersections(event.position, event.view_direction, event.dims_displayed, world=True)
        if start is None or end is None:
            return None
        shown = alphas()
        if shown is not None:
            return pick_on_ray(data, start, end, *shown)
        return pick_on_ray(data, start, end)
    value = layer.get_value(event.position, world=True)
    if isinstance(value, tuple):  # multiscale: (level, value)
        value = value[1]
    return int(value) if value is not None and int(value) != 0 else None


def segment_centre(data: Any, segment_id: int) -> np.ndarray | None:
    """The mean voxel index of a segment (None when it has no voxel); reads the whole array."""
    where = np.nonzero(np.asarray(data == np.uint64(segment_id)))
    return None if where[0].size == 0 else np.array([w.mean() for w in where])


def centre_camera(viewer: Any, layer: Any, centre: np.ndarray) -> None:
    """Centre the camera on ``centre`` (data coordinates of ``layer``); in 2D go to its slice."""
    world = np.asarray(layer.data_to_world(centre), np.float64)  # the layer's own world axes
    dims = viewer.dims
    offset = int(dims.ndim) - world.size  # the viewer may have more axes than the layer
    for axis in dims.not_displayed:  # in 2D: the segment's middle slice
        if axis - offset >= 0:
            dims.set_point(axis, float(world[axis - offset]))
    camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera  # napari >= 0.9: scene
    camera.center = tuple(float(world[a - offset]) if a - offset >= 0 else 0.0 for a in dims.displayed)
