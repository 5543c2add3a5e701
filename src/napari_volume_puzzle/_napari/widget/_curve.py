"""An editor of piecewise-linear curves on [0, 1] with draggable control points.

Used for opacity functions: the opacity of a 1D transfer function, each axis of a 2D
one, and alpha(sigma). The curve is drawn with ``QPainter`` over an optional histogram
(grey bars) and above an optional colormap ramp.

Curve coordinates: ``(x, y)`` in [0, 1], ``x`` to the right and ``y`` upwards. The
control points obey the rules of :class:`~napari_volume_puzzle.transfer.PiecewiseLinear`
and more: a ``(k, 2)`` float64 array with ``k >= 2``, ``x`` strictly increasing from
exactly 0 to exactly 1, ``y`` in [0, 1]. The two end points stay at ``x = 0`` and
``x = 1``; interior points keep at least ``MIN_GAP`` from their neighbours in ``x``.

Widget layout, in pixels from the top-left corner: a ``MARGIN`` on every side (so that
the end points can be grabbed), a ``TITLE`` band at the top when a title is set, the
plot area (:func:`curve_rect`), and below it, after another ``MARGIN``, the ``RAMP``
band of the colormap, ``RAMP_GAP`` pixels above the bottom edge.

Mouse: left press on a point selects it and drags it, double-click away from the
points adds one, right press on an interior point deletes it; Delete or Backspace
deletes the selected interior point.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from qtpy.QtCore import QPointF, QRectF, QSize, Qt, Signal
from qtpy.QtGui import QBrush, QColor, QLinearGradient, QPainter, QPen, QPolygonF
from qtpy.QtWidgets import QSizePolicy, QWidget

from ._plot import BACKGROUND, _event_xy

__all__ = ["CurveEditor", "curve_rect", "from_pixels", "to_pixels"]

#: empty space on every side of the plot area, in pixels
MARGIN = 7.0
#: height of the colormap ramp band below the plot area, in pixels
RAMP = 10.0
#: space between the ramp band and the bottom edge of the widget, in pixels
RAMP_GAP = 2.0
#: height of the title band above the plot area, in pixels
TITLE = 16.0
#: a press this close to a control point (pixels) picks it; the nearest one wins
HIT_RADIUS = 6.0
#: the smallest distance in x between neighbouring control points
MIN_GAP = 1e-3
#: radius of a drawn control point, in pixels
POINT_RADIUS = 3.5

HISTOGRAM_COLOR = (64, 64, 72)
CURVE_COLOR = (235, 235, 235)
POINT_COLOR = (210, 210, 210)
SELECTED_COLOR = (255, 170, 40)
TITLE_COLOR = (220, 220, 220)

Rect = tuple[float, float, float, float]


def curve_rect(width: float, height: float, title: bool = False) -> Rect:
    """The plot area of a ``width x height`` pixel editor.

    Parameters
    ----------
    width, height : float
        Widget size in pixels.
    title : bool
        Whether a ``TITLE`` band is left above the plot area.

    Returns
    -------
    (left, top, w, h) : tuple of float
        Top-left corner and size of the plot area in pixels (``w`` and ``h`` at least 1).
        ``y = 1`` is at ``top`` and ``y = 0`` at ``top + h``.
    """
    left = MARGIN
    top = MARGIN + (TITLE if title else 0.0)
    w = max(float(width) - 2 * MARGIN, 1.0)
    h = max(float(height) - top - MARGIN - RAMP - RAMP_GAP, 1.0)
    return left, top, w, h


def _ramp_rect(width: float, height: float, title: bool = False) -> Rect:
    """The band of the colormap ramp: as wide as the plot area, ``RAMP`` pixels high."""
    left, top, w, h = curve_rect(width, height, title)
    return left, max(top + h + MARGIN, float(height) - RAMP - RAMP_GAP), w, RAMP


def to_pixels(points: np.ndarray | Sequence[Sequence[float]], rect: Rect) -> np.ndarray:
    """Curve coordinates to pixel positions in ``rect`` (``(left, top, w, h)``).

    Parameters
    ----------
    points : (k, 2) float
        ``(x, y)`` with ``x`` to the right and ``y`` upwards.
    rect : (left, top, w, h)
        The plot area, as returned by :func:`curve_rect`.

    Returns
    -------
    (k, 2) float64
        Pixel ``(column, row)`` positions; rows grow downwards.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    left, top, w, h = (float(r) for r in rect)
    out = np.empty_like(pts)
    out[:, 0] = left + pts[:, 0] * w
    out[:, 1] = top + (1.0 - pts[:, 1]) * h
    return out


def from_pixels(xy: np.ndarray | Sequence[Sequence[float]], rect: Rect) -> np.ndarray:
    """The inverse of :func:`to_pixels` (not clipped to [0, 1]).

    Parameters
    ----------
    xy : (k, 2) float
        Pixel ``(column, row)`` positions.
    rect : (left, top, w, h)
        The plot area.

    Returns
    -------
    (k, 2) float64
        Curve coordinates ``(x, y)``.
    """
    pix = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    left, top, w, h = (float(r) for r in rect)
    out = np.empty_like(pix)
    out[:, 0] = (pix[:, 0] - left) / w
    out[:, 1] = 1.0 - (pix[:, 1] - top) / h
    return out


def _validated(points: Any) -> np.ndarray:
    try:
        pts = np.array(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"curve points must be a list of (x, y) pairs, got {points!r}") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise ValueError(f"curve points must be a (k, 2) array with k >= 2, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("curve points must be finite")
    if pts.min() < 0 or pts.max() > 1:
        raise ValueError("curve points must have x and y in [0, 1]")
    if np.any(np.diff(pts[:, 0]) <= 0):
        raise ValueError("curve points must have strictly increasing x")
    if pts[0, 0] != 0 or pts[-1, 0] != 1:
        raise ValueError(f"curve points must start at x = 0 and end at x = 1, got {pts[0, 0]} and {pts[-1, 0]}")
    return pts


class CurveEditor(QWidget):
    """A piecewise-linear curve on [0, 1] edited with the mouse.

    Parameters
    ----------
    points : (k, 2) float
        Initial control points (see the module docstring for the rules).
    parent : QWidget, optional
    title : str
        Text drawn in a band above the plot area (none when empty).

    Signals
    -------
    changed(points)
        A copy of the ``(k, 2)`` float64 points after every change by the user (each
        drag step that moves a point, an added or deleted point) and after
        ``set_points(..., emit=True)`` or setting :attr:`value`.
    edit_finished(points)
        A copy of the points when an edit is complete: on release after a drag that
        changed them, after a point was added or deleted, and after
        ``set_points(..., emit=True)`` or setting :attr:`value`.
    """

    changed = Signal(object)
    edit_finished = Signal(object)

    def __init__(
        self,
        points: np.ndarray | Sequence[Sequence[float]] = ((0.0, 1.0), (1.0, 1.0)),
        parent: QWidget | None = None,
        title: str = "",
    ) -> None:
        super().__init__(parent)
        self._points = _validated(points)
        self._title = str(title)
        self._histogram: np.ndarray | None = None
        self._colors: np.ndarray | None = None
        self._selected: int | None = None
        self._dragging: int | None = None
        self._press: tuple[tuple[float, float], np.ndarray] | None = None
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setMinimumSize(80, 70)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)

    # ------------------------------------------------------------------ state

    def sizeHint(self) -> QSize:
        return QSize(220, 110)

    def minimumSizeHint(self) -> QSize:
        return QSize(80, 70)

    @property
    def points(self) -> np.ndarray:
        """A copy of the control points, ``(k, 2)`` float64."""
        return self._points.copy()

    def set_points(self, points: np.ndarray | Sequence[Sequence[float]], emit: bool = False) -> None:
        """Replace the control points (clears the selection).

        Raises
        ------
        ValueError
            If ``points`` is not ``(k, 2)`` with ``k >= 2``, not finite, not in [0, 1],
            not strictly increasing in ``x``, or does not start at ``x = 0`` and end at
            ``x = 1``.
        """
        self._points = _validated(points)
        self._selected = None
        self._dragging = None
        self._press = None
        self.update()
        if emit:  # a complete edit: both signals
            self.changed.emit(self.points)
            self.edit_finished.emit(self.points)

    @property
    def value(self) -> np.ndarray:
        """The control points; setting them emits :attr:`changed` and :attr:`edit_finished`."""
        return self.points

    @value.setter
    def value(self, points: np.ndarray | Sequence[Sequence[float]]) -> None:
        self.set_points(points, emit=True)

    @property
    def selected(self) -> int | None:
        """Index of the selected control point, or None."""
        return self._selected

    @property
    def title(self) -> str:
        return self._title

    def set_title(self, text: str) -> None:
        """Set the title (an empty one removes the title band)."""
        self._title = str(text)
        self.update()

    @property
    def histogram(self) -> np.ndarray | None:
        """The histogram bar heights scaled to a maximum of 1, or None."""
        return None if self._histogram is None else self._histogram.copy()

    def set_histogram(self, heights: np.ndarray | Sequence[float] | None) -> None:
        """Draw bars of these relative heights behind the curve (None or empty clears).

        Parameters
        ----------
        heights : (n,) float, optional
            Non-negative; bar ``i`` spans ``x`` in ``[i / n, (i + 1) / n]`` and the highest
            bar fills the plot area. NaN counts as 0.
        """
        if heights is None:
            self._histogram = None
        else:
            h = np.asarray(heights, dtype=np.float64).ravel()
            if h.size and np.any(np.isinf(h) | (np.nan_to_num(h) < 0)):
                raise ValueError("histogram heights must be finite and non-negative")
            h = np.nan_to_num(h)
            top = float(h.max()) if h.size else 0.0
            self._histogram = h / top if top > 0 else (np.zeros_like(h) if h.size else None)
        self.update()

    @property
    def colormap(self) -> np.ndarray | None:
        """The ramp colours, ``(m, 3)`` float64 in [0, 1], or None."""
        return None if self._colors is None else self._colors.copy()

    def set_colormap(self, colors: np.ndarray | Sequence[Sequence[float]] | None) -> None:
        """Draw a ramp of these evenly spaced colours below the plot area (None clears).

        Parameters
        ----------
        colors : (m, 3) float in [0, 1], optional
            Interpolated linearly between neighbours.
        """
        if colors is None:
            self._colors = None
        else:
            c = np.asarray(colors, dtype=np.float64)
            if c.ndim != 2 or c.shape[1] < 3 or len(c) < 1:
                raise ValueError(f"colormap colours must be an (m, 3) array, got shape {c.shape}")
            if not np.all(np.isfinite(c[:, :3])):
                raise ValueError("colormap colours must be finite")
            self._colors = np.clip(c[:, :3], 0.0, 1.0)
        self.update()

    # ---------------------------------------------------------------- geometry

    def plot_rect(self) -> Rect:
        """The plot area of this widget now: :func:`curve_rect` of its size and title."""
        return curve_rect(self.width(), self.height(), bool(self._title))

    def _hit(self, x: float, y: float) -> int | None:
        pix = to_pixels(self._points, self.plot_rect())
        d = np.hypot(pix[:, 0] - x, pix[:, 1] - y)
        i = int(np.argmin(d))
        return i if d[i] <= HIT_RADIUS else None

    def _moved(self, i: int, x: float, y: float) -> np.ndarray:
        """The points with point ``i`` moved towards pixel ``(x, y)``, clamped."""
        (px, py) = from_pixels([(x, y)], self.plot_rect())[0]
        pts = self._points.copy()
        pts[i, 1] = min(max(py, 0.0), 1.0)
        if 0 < i < len(pts) - 1:
            lo, hi = pts[i - 1, 0] + MIN_GAP, pts[i + 1, 0] - MIN_GAP
            if lo <= hi:
                pts[i, 0] = min(max(px, lo), hi)
        return pts

    def _delete(self, i: int) -> bool:
        if not 0 < i < len(self._points) - 1:
            return False
        self._points = np.delete(self._points, i, axis=0)
        if self._selected == i:
            self._selected = None
        elif self._selected is not None and self._selected > i:
            self._selected -= 1
        self._dragging = None
        self._press = None
        self.update()
        self.changed.emit(self.points)
        self.edit_finished.emit(self.points)
        return True

    def _add(self, x: float, y: float) -> bool:
        (px, py) = from_pixels([(x, y)], self.plot_rect())[0]
        px = min(max(px, MIN_GAP), 1.0 - MIN_GAP)
        py = min(max(py, 0.0), 1.0)
        xs = self._points[:, 0]
        if np.min(np.abs(xs - px)) < MIN_GAP * (1 - 1e-9):
            return False
        i = int(np.searchsorted(xs, px))
        self._points = np.insert(self._points, i, (px, py), axis=0)
        self._selected = i
        self.update()
        self.changed.emit(self.points)
        self.edit_finished.emit(self.points)
        return True

    # ------------------------------------------------------------------ events

    def mousePressEvent(self, event: Any) -> None:
        x, y = _event_xy(event)
        hit = self._hit(x, y)
        button = event.button()
        if button == Qt.MouseButton.LeftButton:
            self.setFocus(Qt.FocusReason.MouseFocusReason)
            self._selected = hit
            self._dragging = hit
            self._press = ((x, y), self._points.copy())
            self.update()
            event.accept()
        elif button == Qt.MouseButton.RightButton:
            if hit is not None:
                self._delete(hit)
            event.accept()
        else:
            super().mousePressEvent(event)

    def mouseMoveEvent(self, event: Any) -> None:
        i = self._dragging
        if i is None or not event.buttons() & Qt.MouseButton.LeftButton:
            super().mouseMoveEvent(event)
            return
        xy = _event_xy(event)
        if self._press is not None and xy == self._press[0]:
            pts = self._press[1].copy()  # back where it was pressed: exactly the points then
        else:
            pts = self._moved(i, *xy)
        if not np.array_equal(pts, self._points):
            self._points = pts
            self.update()
            self.changed.emit(self.points)
        event.accept()

    def mouseReleaseEvent(self, event: Any) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self._dragging is not None:
            changed = self._press is not None and not np.array_equal(self._press[1], self._points)
            self._dragging = None
            self._press = None
            if changed:
                self.edit_finished.emit(self.points)
            event.accept()
            return
        super().mouseReleaseEvent(event)

    def mouseDoubleClickEvent(self, event: Any) -> None:
        if event.button() != Qt.MouseButton.LeftButton:
            super().mouseDoubleClickEvent(event)
            return
        x, y = _event_xy(event)
        if self._hit(x, y) is None:
            self._add(x, y)
        event.accept()

    def keyPressEvent(self, event: Any) -> None:
        if event.key() in (Qt.Key.Key_Delete, Qt.Key.Key_Backspace) and self._selected is not None:
            self._delete(self._selected)
            event.accept()
            return
        super().keyPressEvent(event)

    # ------------------------------------------------------------------- paint

    def paintEvent(self, event: Any) -> None:
        p = QPainter(self)
        try:
            p.fillRect(QRectF(self.rect()), QColor(*BACKGROUND))
            width, height = float(self.width()), float(self.height())
            titled = bool(self._title)
            left, top, w, h = curve_rect(width, height, titled)
            if self._histogram is not None and self._histogram.size:
                n = self._histogram.size
                edges = left + np.arange(n + 1) * (w / n)
                color = QColor(*HISTOGRAM_COLOR)
                for i, v in enumerate(self._histogram):
                    if v > 0:
                        bar_h = float(v) * h
                        p.fillRect(QRectF(edges[i], top + h - bar_h, edges[i + 1] - edges[i], bar_h), color)
            if self._colors is not None:
                rl, rt, rw, rh = _ramp_rect(width, height, titled)
                if len(self._colors) == 1:
                    p.fillRect(QRectF(rl, rt, rw, rh), QColor.fromRgbF(*self._colors[0]))
                else:
                    grad = QLinearGradient(QPointF(rl, 0.0), QPointF(rl + rw, 0.0))
                    for t, c in zip(np.linspace(0.0, 1.0, len(self._colors)), self._colors):
                        grad.setColorAt(float(t), QColor.fromRgbF(*(float(a) for a in c)))
                    p.fillRect(QRectF(rl, rt, rw, rh), QBrush(grad))
            p.setRenderHint(QPainter.RenderHint.Antialiasing, True)
            pix = to_pixels(self._points, (left, top, w, h))
            p.setPen(QPen(QColor(*CURVE_COLOR), 1.5))
            p.drawPolyline(QPolygonF([QPointF(float(a), float(b)) for a, b in pix]))
            p.setPen(QPen(QColor(0, 0, 0), 1.0))
            for i, (a, b) in enumerate(pix):
                p.setBrush(QColor(*(SELECTED_COLOR if i == self._selected else POINT_COLOR)))
                r = POINT_RADIUS + (1.0 if i == self._selected else 0.0)
                p.drawEllipse(QPointF(float(a), float(b)), r, r)
            if titled:
                p.setPen(QColor(*TITLE_COLOR))
                p.drawText(
                    QRectF(4.0, 2.0, max(width - 8.0, 1.0), TITLE),
                    Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop,
                    self._title,
                )
        finally:
            p.end()
