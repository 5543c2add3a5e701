"""Small controls and conventions the parts of the dock widget share.

* :func:`percent_slider` - a 0 .. 100 slider that applies on release (napari re-slices a
  layer on every colormap change).
* :func:`swatch_style` - the style sheet of a colour button.
* :func:`ask_path` - a file dialog, then an action on the chosen path.
* :class:`CurveFollower` - recolour as a curve editor is edited, throttled during a drag.
* :class:`PointStyle` - how the plots draw the segments' points: the main widget decides
  (selection, picked segment, hover text); the default draws them plainly.
* :func:`on_unit_range` and :func:`unit` - control points over exactly 0 .. 1, and values
  mapped to [0, 1] as a transfer function maps them.
* :class:`ValueOf` - ``.value`` on a Qt control, for scripts (magicgui's convention).

Colours are RGB(A) floats in [0, 1]; plot coordinates ``(u, v)`` are in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from qtpy.QtCore import QObject, Qt, QTimer
from qtpy.QtWidgets import QAbstractButton, QAbstractSpinBox, QComboBox, QFileDialog, QSlider, QWidget

from ._curve import CurveEditor
from ._plot import Marker, Scatter, to_unit

__all__ = [
    "CURVE_TIP",
    "DRAG_MS",
    "HIST_BINS",
    "PLOT_MAX_HEIGHT",
    "RAMP_SAMPLES",
    "CurveFollower",
    "PointStyle",
    "ValueOf",
    "ask_path",
    "on_unit_range",
    "percent_slider",
    "swatch_style",
    "unit",
]

#: colours sampled from a colormap for a curve editor's ramp
RAMP_SAMPLES = 64
#: bins of the histograms under the curves and of the 1D plot
HIST_BINS = 64
#: the shortest interval between two recolourings while a curve's point is dragged (ms)
DRAG_MS = 80
#: the tallest the 1D and 2D plots grow (pixels)
PLOT_MAX_HEIGHT = 320
#: how the curve editors are used
CURVE_TIP = "drag a point; double-click to add one; right-click or Del removes one"


def percent_slider(value: int = 100, orientation: Any = Qt.Orientation.Horizontal) -> QSlider:
    """A slider over 0 .. 100 that emits ``valueChanged`` on release only."""
    s = QSlider(orientation)
    s.setRange(0, 100)
    s.setValue(value)
    s.setTracking(False)  # apply on release: napari re-slices the layer on a colormap change
    return s


def swatch_style(rgb: Any) -> str:
    """The style sheet of a button that shows the colour ``rgb``."""
    r, g, b = (int(round(255 * float(c))) for c in np.clip(np.asarray(rgb, float)[:3], 0, 1))
    return f"background-color: rgb({r},{g},{b}); min-width: 28px; border: 1px solid #444;"


def ask_path(parent: QWidget, action: Callable[[str], None], *, save: bool, filter: str = "JSON (*.json)") -> None:
    """Ask for a file to save to (``save``) or to open, then call ``action(path)`` (not
    when the dialog is cancelled)."""
    if save:
        path, _ = QFileDialog.getSaveFileName(parent, "Save", "", filter)
    else:
        path, _ = QFileDialog.getOpenFileName(parent, "Open", "", filter)
    if path:
        action(path)


def on_unit_range(points: Any) -> np.ndarray:
    """Control points spanning exactly x = 0 .. 1, the same piecewise-linear function
    (``np.interp`` is constant beyond the end points, so they are repeated at 0 and 1)."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    if pts[0, 0] > 0:
        pts = np.vstack([[0.0, pts[0, 1]], pts])
    if pts[-1, 0] < 1:
        pts = np.vstack([pts, [1.0, pts[-1, 1]]])
    if len(pts) < 2:
        pts = np.array([[0.0, pts[0, 1]], [1.0, pts[0, 1]]])
    return pts


def unit(values: np.ndarray, rng: Any = None) -> np.ndarray:
    """``values`` mapped to [0, 1] as a transfer function maps them: over ``rng`` if given,
    else over their finite min and max (:func:`~napari_volume_puzzle.transfer.finite_range`)."""
    from ...transfer import finite_range

    return to_unit(values, *(finite_range(values) if rng is None else rng))


class CurveFollower(QObject):
    """Calls back as curve editors are edited: at most every ``interval_ms`` during a drag
    (the first move at once, the latest one when the interval ends), at once when the edit
    is finished (release, add, delete, a script setting ``value``).

    One follower serves any number of editors (one drag at a time).
    """

    def __init__(self, parent: QObject | None = None, interval_ms: int = DRAG_MS) -> None:
        super().__init__(parent)
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(interval_ms)
        self._timer.timeout.connect(self._on_timer)
        self._pending: Callable[[], None] | None = None

    def follow(self, editor: CurveEditor, callback: Callable[[], None]) -> None:
        """Call ``callback()`` as ``editor`` is edited."""
        editor.changed.connect(lambda _points: self._throttled(callback))
        editor.edit_finished.connect(lambda _points: self._finish(callback))

    def stop(self) -> None:
        """Drop a pending call."""
        self._timer.stop()
        self._pending = None

    def _throttled(self, callback: Callable[[], None]) -> None:
        if self._timer.isActive():
            self._pending = callback
            return
        callback()
        self._timer.start()

    def _on_timer(self) -> None:
        callback, self._pending = self._pending, None
        if callback is not None:
            callback()
            self._timer.start()

    def _finish(self, callback: Callable[[], None]) -> None:
        self.stop()
        callback()


def _plain_scatter(ids: np.ndarray, u: np.ndarray, v: np.ndarray, rgba: np.ndarray) -> Scatter:
    return Scatter(u, v, np.asarray(rgba, np.float32), None)


def _no_markers(ids: np.ndarray, u: np.ndarray, v: np.ndarray) -> list[Marker]:
    return []


def _plain_text(segment_id: int) -> str:
    return f"segment {segment_id}"


@dataclass(frozen=True)
class PointStyle:
    """How a plot draws the points of segments ``ids`` at ``(u, v)`` with colours ``rgba``.

    Attributes
    ----------
    scatter : callable
        ``scatter(ids, u, v, rgba)`` -> the plot's :class:`~._plot.Scatter` (the colours
        shown, the highlighted points).
    markers : callable
        ``markers(ids, u, v)`` -> extra markers (the picked segment's ring).
    text : callable
        ``text(segment_id)`` -> the hover text of a point.
    """

    scatter: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], Scatter] = _plain_scatter
    markers: Callable[[np.ndarray, np.ndarray, np.ndarray], list[Marker]] = _no_markers
    text: Callable[[int], str] = _plain_text


class ValueOf:
    """``.value`` for scripts on a Qt control of the dock, as magicgui's widgets have it
    (``widget.dim.value = 0.2``); setting it changes the control, whose own signals then
    act as for a user's edit.

    A combo box's value is its current text (a name it does not offer is refused), a check
    box's its state, a spin box's its number, a 0 .. 100 slider's a fraction in [0, 1]
    (:func:`percent_slider`); ``get`` and ``set`` give any other value.

    Parameters
    ----------
    native : QWidget
        The control (kept as :attr:`native`).
    get, set : callable, optional
        Read and write the value instead.
    """

    def __init__(self, native: QWidget, get: Callable[[], Any] | None = None, set: Callable[[Any], None] | None = None):
        self.native = native
        self._get, self._set = get, set
        if (get is None) != (set is None) or (
            get is None and not isinstance(native, QComboBox | QAbstractButton | QAbstractSpinBox | QSlider)
        ):
            raise TypeError(f"no value for a {type(native).__name__} without get and set")

    @property
    def value(self) -> Any:
        w = self.native
        if self._get is not None:
            return self._get()
        if isinstance(w, QComboBox):
            return w.currentText()
        if isinstance(w, QAbstractButton):
            return w.isChecked()
        if isinstance(w, QSlider):
            return w.value() / 100.0
        return w.value()  # type: ignore[attr-defined]

    @value.setter
    def value(self, value: Any) -> None:
        w = self.native
        if self._set is not None:
            self._set(value)
        elif isinstance(w, QComboBox):
            offered = [w.itemText(i) for i in range(w.count())]
            if str(value) not in offered:
                raise ValueError(f"{value!r} is not one of {offered}")
            w.setCurrentText(str(value))
        elif isinstance(w, QAbstractButton):
            w.setChecked(bool(value))
        elif isinstance(w, QSlider):
            w.setValue(int(round(100.0 * float(value))))
        else:
            w.setValue(value)  # type: ignore[attr-defined]

    def __repr__(self) -> str:
        return f"ValueOf({type(self.native).__name__}, value={self.value!r})"
