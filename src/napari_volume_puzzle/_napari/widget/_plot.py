"""Small, fast plots for the dock widget: numpy-rasterised images shown by a QPainter.

Every plot is an RGBA ``uint8`` image made with vectorised numpy (a scatter of up to
a million points is one fancy-indexed assignment per pixel offset of the marker, not a
loop over points), scaled to the widget by Qt, plus a handful of vector overlays
(markers for peaks and valleys, polylines for opacity curves) drawn with ``QPainter``.

Plot coordinates: ``(u, v)`` in [0, 1], ``u`` to the right and ``v`` upwards.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from qtpy.QtCore import QPointF, QRectF, QSize, Qt
from qtpy.QtGui import QColor, QImage, QPainter, QPen, QPolygonF
from qtpy.QtWidgets import QSizePolicy, QWidget

__all__ = ["Line", "Marker", "PlotCanvas", "bar_image", "grid_image", "layout_markers", "scatter_image", "to_unit"]

BACKGROUND = (24, 24, 28)


@dataclass
class Marker:
    """A vector marker at ``(u, v)`` in [0, 1]; ``shape`` is ``"^"``, ``"v"`` or ``"x"``."""

    u: float
    v: float
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    shape: str = "^"
    text: str = ""


@dataclass
class Line:
    """A polyline through ``points`` (``(k, 2)`` in [0, 1] plot coordinates)."""

    points: np.ndarray
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    width: float = 1.5


def to_unit(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``(values - lo) / (hi - lo)`` (zeros for an empty range); float64."""
    values = np.asarray(values, dtype=np.float64)
    span = float(hi) - float(lo)
    if not np.isfinite(span) or span <= 0:
        return np.zeros_like(values)
    return (values - float(lo)) / span


def scatter_image(
    u: np.ndarray,
    v: np.ndarray,
    rgba: np.ndarray,
    size: int = 256,
    point: int = 2,
    min_alpha: float = 0.15,
    background: Sequence[int] = BACKGROUND,
) -> np.ndarray:
    """Rasterise a scatter plot.

    Parameters
    ----------
    u, v : (n,) float
        Point positions in [0, 1] (others and NaN are not drawn); ``v`` upwards.
    rgba : (n, 4) float
        Straight RGBA per point in [0, 1]; alpha is composited over the background with at
        least ``min_alpha`` so that transparent segments stay faintly visible.
    size : int
        Image side in pixels.
    point : int
        Marker side in pixels (square markers).

    Returns
    -------
    (size, size, 4) uint8
        Opaque points drawn in order of increasing alpha (opaque points on top).
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    rgba = np.asarray(rgba)
    img = np.empty((size, size, 4), np.uint8)
    img[..., :3] = np.asarray(background, np.uint8)
    img[..., 3] = 255
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    if not ok.all():
        u, v, rgba = u[ok], v[ok], rgba[ok]
    if u.size == 0:
        return img
    a = np.clip(np.nan_to_num(rgba[:, 3].astype(np.float32)), min_alpha, 1.0)
    # draw order by alpha quantised to 8 bits: a stable sort of uint8 is a linear-time radix sort
    order = np.argsort(np.round(a * 255).astype(np.uint8), kind="stable")
    a = a[order, None]
    bg = np.asarray(background, np.float32) / 255.0
    col = np.empty((u.size, 4), np.uint8)
    col[:, :3] = np.round((a * np.clip(rgba[order, :3].astype(np.float32), 0, 1) + (1 - a) * bg) * 255)
    col[:, 3] = 255
    packed = col.view(np.uint32).ravel()  # one 32-bit store per pixel, byte order as in img
    half = point // 2
    px = np.clip(np.round(u[order] * (size - 1)).astype(np.int64) - half, 0, size - point)
    py = np.clip(np.round((1 - v[order]) * (size - 1)).astype(np.int64) - half, 0, size - point)
    flat = img.view(np.uint32).reshape(-1)
    base = py * size + px
    for dy in range(point):  # loop over marker pixels only (point**2 iterations)
        for dx in range(point):
            flat[base + (dy * size + dx)] = packed
    return img


def grid_image(values: np.ndarray, colors: np.ndarray | None = None) -> np.ndarray:
    """A field ``values[i, j]`` at ``(x[i], y[j])`` as an image (x right, y up).

    Parameters
    ----------
    values : (G0, G1) float
    colors : (k, 3) float, optional
        Colormap control colours (evenly spaced, linear); default grey ramp.

    Returns
    -------
    (G1, G0, 4) uint8
    """
    vals = np.asarray(values, dtype=np.float64)
    finite = vals[np.isfinite(vals)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    t = np.clip(np.nan_to_num(to_unit(vals, lo, hi)), 0, 1).T[::-1]
    if colors is None:
        colors = np.array([[0.05, 0.05, 0.07], [0.9, 0.9, 0.9]])
    colors = np.asarray(colors, np.float64)
    pos = np.linspace(0, 1, len(colors))
    img = np.empty(t.shape + (4,), np.uint8)
    for c in range(3):
        img[..., c] = np.round(np.interp(t, pos, colors[:, c]) * 255).astype(np.uint8)
    img[..., 3] = 255
    return np.ascontiguousarray(img)


def bar_image(
    heights: np.ndarray, rgba: np.ndarray, height: int = 160, bar: int = 4, background: Sequence[int] = BACKGROUND
) -> np.ndarray:
    """A histogram: bar ``k`` of relative height ``heights[k]`` in [0, 1] and colour ``rgba[k]``.

    Parameters
    ----------
    heights : (k,) float in [0, 1]
    rgba : (k, 4) float
        Bar colours; alpha blends with the background (at least 0.25).

    Returns
    -------
    (height, k * bar, 4) uint8
    """
    heights = np.clip(np.nan_to_num(np.asarray(heights, np.float64)), 0, 1)
    rgba = np.asarray(rgba, np.float64)
    k = heights.size
    bg = np.asarray(background, np.float64) / 255.0
    alpha = np.clip(rgba[:, 3:4], 0.25, 1.0)
    col = np.round((alpha * np.clip(rgba[:, :3], 0, 1) + (1 - alpha) * bg) * 255).astype(np.uint8)
    rows = np.arange(height)[::-1][:, None]  # row r is at height (height - 1 - r)
    filled = rows < np.round(heights * height)[None, :]  # (height, k)
    img = np.empty((height, k, 4), np.uint8)
    img[..., :3] = np.where(filled[..., None], col[None, :, :], np.asarray(background, np.uint8))
    img[..., 3] = 255
    return np.ascontiguousarray(np.repeat(img, bar, axis=1))


#: half-size of a marker in pixels, and the gap between a marker and its label
MARKER_SIZE = 5.0
_LABEL_GAP = 2.0
#: heights of the title band (top) and the axis-label band (bottom), in pixels
_BAND = 18.0


def layout_markers(
    width: float,
    height: float,
    markers: Sequence[Marker],
    text_size: Sequence[tuple[float, float]],
    top: float = _BAND,
    bottom: float = 0.0,
) -> tuple[list[tuple[float, float]], list[tuple[float, float, float, float] | None]]:
    """Where each marker and its label go on a ``width x height`` pixel canvas.

    A marker is drawn whole inside the plot area (below the ``top`` band of the title,
    above the ``bottom`` band of an axis label): its centre is clamped ``MARKER_SIZE``
    pixels from every edge. Its label (``text_size[i]`` = (w, h) pixels) goes to the
    right of it, or to the left where it would leave the canvas, inside the plot area,
    and moves down (then up) past labels placed before it until it overlaps none.

    Returns
    -------
    centres : list of (x, y)
        Pixel centres of the markers, in order.
    labels : list of (x, y, w, h) or None
        The label rectangles (top-left corner and size); None for a marker without text.
    """
    s = MARKER_SIZE
    lo_y, hi_y = top + s, max(top + s, height - bottom - s)
    centres = []
    labels: list[tuple[float, float, float, float] | None] = []
    placed: list[tuple[float, float, float, float]] = []

    def overlaps(a: tuple[float, float, float, float]) -> bool:
        return any(
            a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3] for b in placed
        )

    for m, (tw, th) in zip(markers, text_size, strict=True):
        x = min(max(m.u * (width - 1), s), max(s, width - 1 - s))
        y = min(max((1 - m.v) * (height - 1), lo_y), hi_y)
        centres.append((x, y))
        if not m.text:
            labels.append(None)
            continue
        lx = x + s + _LABEL_GAP
        if lx + tw > width:
            lx = max(0.0, x - s - _LABEL_GAP - tw)
        y_min, y_max = top, max(top, height - bottom - th)
        base = min(max(y - th / 2, y_min), y_max)
        rect = (lx, base, tw, th)
        for k in range(1, 2 * int(height / max(th, 1.0)) + 2):
            if not overlaps(rect):
                break
            step = (k + 1) // 2 * th * (1 if k % 2 else -1)  # down, up, further down, ...
            ly = base + step
            if y_min <= ly <= y_max:
                rect = (lx, ly, tw, th)
        placed.append(rect)
        labels.append(rect)
    return centres, labels


@dataclass
class _Content:
    image: np.ndarray | None = None
    markers: list = field(default_factory=list)
    lines: list = field(default_factory=list)
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""


class PlotCanvas(QWidget):
    """Shows an RGBA image scaled to the widget, with markers and lines on top."""

    def __init__(self, parent: QWidget | None = None, side: int = 200) -> None:
        super().__init__(parent)
        self._side = side
        self._content = _Content()
        self._qimage: QImage | None = None
        self.setMinimumSize(120, 120)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)

    def sizeHint(self) -> QSize:
        return QSize(self._side, self._side)

    @property
    def image(self) -> np.ndarray | None:
        """The last image shown, ``(h, w, 4)`` uint8 (read-only use)."""
        return self._content.image

    @property
    def markers(self) -> list:
        return list(self._content.markers)

    @property
    def axis_labels(self) -> tuple[str, str]:
        """The labels of the horizontal and the vertical axis (``""`` for none)."""
        return self._content.xlabel, self._content.ylabel

    def set_content(
        self,
        image: np.ndarray | None,
        markers: Sequence[Marker] = (),
        lines: Sequence[Line] = (),
        title: str = "",
        xlabel: str = "",
        ylabel: str = "",
    ) -> None:
        """Replace what is shown: an ``(h, w, 4)`` uint8 image, markers, lines, a title and
        axis labels (the horizontal one along the bottom edge, the vertical one along the
        left edge, read bottom to top)."""
        if image is not None:
            image = np.ascontiguousarray(image, dtype=np.uint8)
            if image.ndim != 3 or image.shape[2] != 4:
                raise ValueError(f"image must be (h, w, 4) uint8, got {image.shape}")
            h, w = image.shape[:2]
            # QImage does not own the buffer: keep the array alive in _content
            self._qimage = QImage(image.data, w, h, 4 * w, QImage.Format.Format_RGBA8888)  # type: ignore[call-overload]
        else:
            self._qimage = None
        self._content = _Content(image, list(markers), list(lines), title, xlabel, ylabel)
        self.update()

    def clear(self) -> None:
        self.set_content(None)

    def paintEvent(self, event) -> None:
        p = QPainter(self)
        try:
            r = QRectF(self.rect())
            p.fillRect(r, QColor(*BACKGROUND))
            if self._qimage is not None:
                p.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, False)
                p.drawImage(r, self._qimage)
            p.setRenderHint(QPainter.RenderHint.Antialiasing, True)
            w, h = r.width(), r.height()

            def xy(u: float, v: float) -> QPointF:
                return QPointF(u * (w - 1), (1 - v) * (h - 1))

            for line in self._content.lines:
                pts = np.asarray(line.points, np.float64)
                if len(pts) < 2:
                    continue
                p.setPen(QPen(QColor.fromRgbF(*line.color), line.width))
                p.drawPolyline(QPolygonF([xy(a, b) for a, b in pts]))
            s = MARKER_SIZE
            metrics = p.fontMetrics()
            markers = self._content.markers
            sizes = [(float(metrics.horizontalAdvance(m.text)) + 2.0, float(metrics.height())) for m in markers]
            xlabel, ylabel = self.axis_labels
            centres, rects = layout_markers(w, h, markers, sizes, top=_BAND, bottom=_BAND if xlabel else 0.0)
            for m, (cx, cy), rect in zip(markers, centres, rects, strict=True):
                c = QPointF(cx, cy)
                p.setPen(QPen(QColor(0, 0, 0), 1.5))
                p.setBrush(QColor.fromRgbF(*m.color))
                if m.shape == "x":
                    p.setPen(QPen(QColor.fromRgbF(*m.color), 2))
                    p.drawLine(c + QPointF(-s, -s), c + QPointF(s, s))
                    p.drawLine(c + QPointF(-s, s), c + QPointF(s, -s))
                else:
                    sgn = -1.0 if m.shape == "^" else 1.0
                    p.drawPolygon(
                        QPolygonF(
                            [
                                c + QPointF(0, sgn * s * 1.2),
                                c + QPointF(-s, -sgn * s * 0.8),
                                c + QPointF(s, -sgn * s * 0.8),
                            ]
                        )
                    )
                if rect is not None:
                    p.setPen(QColor(255, 255, 255))
                    p.drawText(QRectF(*rect), Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignVCenter, m.text)
            if self._content.title:
                p.setPen(QColor(220, 220, 220))
                p.drawText(
                    QRectF(4, 2, w - 8, 16), Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop, self._content.title
                )
            p.setPen(QColor(200, 200, 200))
            if xlabel:
                p.drawText(
                    QRectF(4, h - 18, w - 8, 16), Qt.AlignmentFlag.AlignHCenter | Qt.AlignmentFlag.AlignBottom, xlabel
                )
            if ylabel:
                p.save()
                p.translate(2, h / 2)
                p.rotate(-90)
                p.drawText(
                    QRectF(-h / 2 + 4, 0, h - 8, 16), Qt.AlignmentFlag.AlignHCenter | Qt.AlignmentFlag.AlignTop, ylabel
                )
                p.restore()
        finally:
            p.end()
