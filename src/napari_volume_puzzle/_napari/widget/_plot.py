"""The dock widget's plots: a vispy canvas (:class:`PlotCanvas`) showing images made on the CPU.

Every plot is an RGBA ``uint8`` image made by vectorised numpy (a density over its
Morse-Smale partition, a histogram, a 2D histogram) or by a numba kernel (a scatter of up
to a million points, :func:`scatter_image`), shown by a vispy ``Image`` visual under a
``PanZoomCamera``; polylines (opacity curves) are vispy ``Line`` visuals in plot
coordinates; the markers of peaks, valleys, saddles and the picked point, their labels, the
title, the axis labels and the lasso being drawn are one overlay image in canvas pixels,
painted by Qt and drawn by a second vispy ``Image`` (see :class:`_PlotScene` for why).

Why the points are rasterised rather than drawn as one vispy marker each: with software GL
(Mesa llvmpipe, the headless and remote-desktop case, 2 cores) a zoom step until drawn took
10 ms at 1e5 points against 37 ms for vispy's ``Markers`` under a moved camera, and 33 ms
against 299 ms at 1e6 (``bench_widget_plot``, medians); a rasterised scatter also keeps
every point a fixed number of pixels at any zoom. Images (densities, histograms) are
uploaded once: zoom and pan only move the camera.

Plot coordinates: ``(u, v)`` in [0, 1], ``u`` to the right and ``v`` upwards; unzoomed,
pixel ``(x, y)`` of a ``w x h`` canvas is ``u = x / (w - 1)``, ``v = 1 - y / (h - 1)``.

A canvas shows an image (a density grid, a histogram) or a scatter of points
(:class:`Scatter`) that it rasterises itself, as points or, with ``histogram`` on, as a
2D histogram (:func:`histogram_image`, for 1e5 points and more). The view is a window
``(u0, u1, v0, v1)`` of plot coordinates: the mouse wheel zooms around the cursor, a
right or middle drag pans, Home or R shows everything again. Plot coordinates of a pixel
follow the view: ``u = u0 + x / (w - 1) * (u1 - u0)``.

Interaction (:class:`PlotCanvas` with ``selectable`` on): a left drag draws a lasso (or a
rectangle, ``tool = "rectangle"``) and emits :attr:`PlotCanvas.brushed` with the polygon in
plot coordinates and a mode: ``"replace"``, ``"add"`` with Shift held, ``"subtract"`` with
Ctrl (or Alt). A click without a drag emits :attr:`PlotCanvas.clicked`, and Escape
:attr:`PlotCanvas.cleared`. With points given (:meth:`PlotCanvas.set_points`) a hover
shows the nearest point's tooltip text, and a click on a point emits
:attr:`PlotCanvas.point_clicked` with its index.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from qtpy.QtCore import QEvent, QPointF, QRectF, QSize, Qt, Signal
from qtpy.QtGui import QColor, QFontMetrics, QImage, QPainter, QPen, QPolygonF
from qtpy.QtWidgets import QSizePolicy, QToolTip, QVBoxLayout, QWidget

from ...transfer import finite_range

__all__ = [
    "TOOLS",
    "Line",
    "Marker",
    "PlotCanvas",
    "Scatter",
    "bar_image",
    "brush_mode",
    "grid_image",
    "histogram_image",
    "layout_markers",
    "partition_image",
    "scatter_image",
    "to_unit",
]

BACKGROUND = (24, 24, 28)


@dataclass
class Marker:
    """A vector marker at ``(u, v)`` in [0, 1]; ``shape`` is ``"^"``, ``"v"``, ``"x"`` or
    ``"o"`` (a ring, for a picked point) or ``"+"`` (a saddle)."""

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
        Opaque points drawn in order of increasing alpha (opaque points on top), each at
        pixel ``round(u (size - 1))``, ``round((1 - v) (size - 1))`` (halves up), its
        colour ``round(255 (a rgb + (1 - a) background))``.

    Notes
    -----
    One serial numba pass (``_plot_kernels.splat_points``: a counting sort on the 8-bit
    alpha, then the squares): 1e5 points in about 6 ms, a fifth of the vectorised numpy
    version it replaced (``bench_widget_plot``).
    """
    from ._plot_kernels import splat_points

    u = np.ascontiguousarray(u, dtype=np.float64).ravel()
    v = np.ascontiguousarray(v, dtype=np.float64).ravel()
    rgba = np.ascontiguousarray(rgba, dtype=np.float64).reshape(-1, 4)
    if not u.shape == v.shape == rgba.shape[:1]:
        raise ValueError(f"u, v and rgba must hold the same points, got {u.shape}, {v.shape} and {rgba.shape}")
    if not 1 <= int(point) <= int(size):
        raise ValueError(f"point must be 1 to size ({size}) pixels, got {point}")
    img = np.empty((size, size, 4), np.uint8)
    img[..., :3] = np.asarray(background, np.uint8)
    img[..., 3] = 255
    bg = np.asarray(background, np.float64) / 255.0
    # bit positions of the R, G, B, A bytes in a uint32 view of the image
    shifts = np.array([0, 8, 16, 24] if sys.byteorder == "little" else [24, 16, 8, 0], np.uint32)
    splat_points(u, v, rgba, int(size), int(point), float(min_alpha), bg, shifts, img.view(np.uint32).reshape(-1))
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
    t = np.clip(np.nan_to_num(to_unit(vals, *finite_range(vals))), 0, 1).T[::-1]
    if colors is None:
        colors = np.array([[0.05, 0.05, 0.07], [0.9, 0.9, 0.9]])
    colors = np.asarray(colors, np.float64)
    pos = np.linspace(0, 1, len(colors))
    img = np.empty(t.shape + (4,), np.uint8)
    for c in range(3):
        img[..., c] = np.round(np.interp(t, pos, colors[:, c]) * 255).astype(np.uint8)
    img[..., 3] = 255
    return np.ascontiguousarray(img)


def partition_image(
    values: np.ndarray, basins: np.ndarray, colors: np.ndarray, boundary: Sequence[float] = (0.92, 0.92, 0.92)
) -> np.ndarray:
    """A density over a partition into basins, as in the paper's figure 3.

    Each grid node takes its basin's colour (the transfer function's peak colour), darker
    where the density is low (brightness ``0.2 + 0.8 * t``, ``t`` the density scaled to
    [0, 1]); nodes with a 4-neighbour in another basin are drawn in ``boundary``.

    Parameters
    ----------
    values : (G0, G1) float
        The density ``values[i, j]`` at ``(x[i], y[j])``.
    basins : (G0, G1) int
        The basin (peak index) of each node; negative: none (drawn grey).
    colors : (k, 3) float
        The colour of each basin, RGB in [0, 1].

    Returns
    -------
    (G1, G0, 4) uint8
        x to the right, y up (the orientation of :func:`grid_image`).
    """
    vals = np.asarray(values, np.float64)
    lab = np.asarray(basins)
    if vals.shape != lab.shape or vals.ndim != 2:
        raise ValueError(f"values and basins must be the same 2D shape, got {vals.shape} and {lab.shape}")
    cols = np.asarray(colors, np.float64).reshape(-1, 3)
    t = np.clip(np.nan_to_num(to_unit(vals, *finite_range(vals))), 0, 1)
    known = (lab >= 0) & (lab < len(cols))
    rgb = np.where(known[..., None], cols[np.clip(lab, 0, max(len(cols) - 1, 0))] if len(cols) else 0.5, 0.5)
    rgb = rgb * (0.2 + 0.8 * t)[..., None]
    edge = np.zeros(lab.shape, bool)
    diff0 = lab[1:, :] != lab[:-1, :]
    diff1 = lab[:, 1:] != lab[:, :-1]
    edge[1:, :] |= diff0
    edge[:-1, :] |= diff0
    edge[:, 1:] |= diff1
    edge[:, :-1] |= diff1
    rgb[edge] = np.asarray(boundary, np.float64)
    img = np.empty(lab.shape[::-1] + (4,), np.uint8)
    img[..., :3] = np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8).transpose(1, 0, 2)[::-1]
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
    left: float = 0.0,
) -> tuple[list[tuple[float, float]], list[tuple[float, float, float, float] | None]]:
    """Where each marker and its label go on a ``width x height`` pixel canvas.

    A marker is drawn whole inside the plot area (below the ``top`` band of the title,
    above the ``bottom`` band of the horizontal axis label, right of the ``left`` band of
    the vertical one; labels stay out of the bands too): its centre is clamped ``MARKER_SIZE``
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
        x = min(max(m.u * (width - 1), left + s), max(left + s, width - 1 - s))
        y = min(max((1 - m.v) * (height - 1), lo_y), hi_y)
        centres.append((x, y))
        if not m.text:
            labels.append(None)
            continue
        lx = x + s + _LABEL_GAP
        if lx + tw > width:
            lx = max(left, x - s - _LABEL_GAP - tw)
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


def histogram_image(u: np.ndarray, v: np.ndarray, highlight: np.ndarray | None = None, size: int = 128) -> np.ndarray:
    """A 2D histogram of points as an image: log counts in grey, the ``highlight`` points' own
    log counts in orange over it.

    Parameters
    ----------
    u, v : (n,) float
        Positions in [0, 1] (others and NaN are left out).
    highlight : (n,) bool, optional
        The points to show in colour (a selection).
    size : int
        Bins per axis (image side in pixels).

    Returns
    -------
    (size, size, 4) uint8
    """
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    # bin k holds [k / size, (k + 1) / size), the last one also 1.0 (numpy's histogram2d bins);
    # the image row of v bin j is size - 1 - j
    col = np.minimum((np.where(ok, u, 0.0) * size).astype(np.int64), size - 1)
    row = size - 1 - np.minimum((np.where(ok, v, 0.0) * size).astype(np.int64), size - 1)
    flat = row * size + col

    def counts(mask: np.ndarray) -> np.ndarray:
        c = np.bincount(flat[mask], minlength=size * size).reshape(size, size)
        return np.log1p(c.astype(np.float64))

    every = counts(ok)
    top = max(float(every.max()), 1e-12)
    bg = np.asarray(BACKGROUND, np.float64) / 255.0
    grey = np.clip(every / top, 0, 1)[..., None]
    rgb = bg + grey * (np.array([0.85, 0.85, 0.85]) - bg)
    if highlight is not None:
        mine = counts(ok & np.asarray(highlight, bool))
        t = np.clip(mine / top, 0, 1)[..., None]
        t = np.where(t > 0, 0.35 + 0.65 * t, 0.0)
        rgb = (1 - t) * rgb + t * np.array([1.0, 0.62, 0.15])
    img = np.empty((size, size, 4), np.uint8)
    img[..., :3] = np.round(np.clip(rgb, 0, 1) * 255)
    img[..., 3] = 255
    return img


@dataclass
class Scatter:
    """Points for a :class:`PlotCanvas` to rasterise at its view.

    ``u, v`` (n,) in [0, 1] plot coordinates; ``rgba`` (n, 4) straight colours; ``highlight``
    (n,) bool, the points shown in colour in histogram mode (None: no selection).
    """

    u: np.ndarray
    v: np.ndarray
    rgba: np.ndarray
    highlight: np.ndarray | None = None
    point: int = 3


#: side in pixels of a rasterised scatter, and bins per axis of the 2D histogram mode
SCATTER_SIZE = 256
HISTOGRAM_BINS = 128
#: zoom per wheel notch; the narrowest view (plot units)
ZOOM_STEP = 1.25
MIN_VIEW = 1e-3


@dataclass
class _Content:
    image: np.ndarray | None = None
    markers: list = field(default_factory=list)
    lines: list = field(default_factory=list)
    title: str = ""
    xlabel: str = ""
    ylabel: str = ""
    scatter: Scatter | None = None


#: pixels a press may move and still count as a click; pixel radius of a point's hit area
CLICK_SLOP = 3.0
HIT_RADIUS = 6.0
#: selection tools
TOOLS: tuple[str, ...] = ("lasso", "rectangle")


def brush_mode(modifiers: Qt.KeyboardModifier) -> str:
    """``"add"`` with Shift, ``"subtract"`` with Ctrl or Alt, else ``"replace"``."""
    if modifiers & Qt.KeyboardModifier.ShiftModifier:
        return "add"
    if modifiers & (Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.AltModifier):
        return "subtract"
    return "replace"


def _event_xy(event) -> tuple[float, float]:
    """The position of a mouse event in widget pixels (Qt 6 ``position``, Qt 5 ``pos``)."""
    pos = event.position() if hasattr(event, "position") else event.pos()
    return float(pos.x()), float(pos.y())


class _PlotScene:
    """The vispy side of a :class:`PlotCanvas`.

    A ``SceneCanvas`` whose view box shows plot coordinates through a ``PanZoomCamera``
    set to the canvas's view (``v`` upwards): the image (a density, a histogram, or the
    scatter rasterised at the view) and the lines live there. Markers, their labels, the
    title, the axis labels and the lasso being drawn are one overlay image in canvas
    pixels (``y`` downwards, the coordinates of :func:`layout_markers` and of mouse
    events), painted by Qt (its text is what ``QFontMetrics`` measured for the layout) and
    drawn by a second vispy ``Image``.

    Why not vispy's ``Text`` and ``Markers``: each visual parses its shaders and each
    ``Text`` renders its glyphs on the CPU at its first frame; with five texts and the
    markers a canvas's first frame took 1.5 s under llvmpipe, with the overlay image 0.2 s.
    """

    def __init__(self, parent: QWidget) -> None:
        from vispy import scene
        from vispy.visuals.transforms import STTransform

        bg = (*(np.asarray(BACKGROUND, np.float64) / 255.0), 1.0)
        self.canvas = scene.SceneCanvas(keys=None, bgcolor=bg, show=False, parent=parent)
        self.native: QWidget = self.canvas.native
        self.box = self.canvas.central_widget.add_view(margin=0, border_width=0)
        self.camera = scene.PanZoomCamera(rect=(0.0, 0.0, 1.0, 1.0), aspect=None)
        self.camera.interactive = False  # the view is the PlotCanvas's, set from its events
        self.box.camera = self.camera
        self.image = scene.visuals.Image(
            np.zeros((1, 1, 4), np.uint8), parent=self.box.scene, interpolation="nearest", method="subdivide"
        )
        self.image.transform = STTransform()
        self.image.visible = False
        self.image.set_gl_state("translucent", depth_test=False)
        self.lines: list[Any] = []
        self._scene = scene
        self.overlay = scene.visuals.Image(
            np.zeros((1, 1, 4), np.uint8), parent=self.canvas.scene, interpolation="nearest", method="subdivide"
        )
        self.overlay.transform = STTransform()
        self.overlay.order = 10  # over the view box
        self.overlay.set_gl_state("translucent", depth_test=False)

    def show_image(self, image: np.ndarray | None, rect: tuple[float, float, float, float]) -> None:
        """Show an ``(h, w, 4)`` uint8 image over the plot window ``rect = (u0, u1, v0, v1)``
        (row 0 at the top, ``v1``), or none."""
        if image is None:
            self.image.visible = False
            return
        h, w = image.shape[:2]
        u0, u1, v0, v1 = rect
        self.image.set_data(image)
        self.image.transform.scale = ((u1 - u0) / w, -(v1 - v0) / h)
        self.image.transform.translate = (u0, v1)
        self.image.visible = True

    def show_lines(self, lines: Sequence[Line]) -> None:
        """The polylines, in plot coordinates (one vispy ``Line`` each)."""
        for node in self.lines:
            node.parent = None
        self.lines = []
        for k, line in enumerate(lines):
            pts = np.asarray(line.points, np.float32)
            if len(pts) < 2:
                continue
            node = self._scene.visuals.Line(
                pts, color=(*line.color, 1.0), width=line.width, parent=self.box.scene, method="gl"
            )
            node.order = 1 + k
            node.set_gl_state("translucent", depth_test=False)
            self.lines.append(node)

    def show_overlay(self, image: np.ndarray, ratio: float) -> None:
        """The overlay: an ``(h, w, 4)`` uint8 straight-alpha image of the canvas painted at
        ``ratio`` device pixels per canvas pixel."""
        self.overlay.set_data(image)
        self.overlay.transform.scale = (1.0 / ratio, 1.0 / ratio)

    def set_view(self, view: tuple[float, float, float, float]) -> None:
        u0, u1, v0, v1 = view
        self.camera.rect = (u0, v0, u1 - u0, v1 - v0)

    def update(self) -> None:
        self.canvas.update()

    def render(self) -> np.ndarray:
        """The canvas drawn now, read back from GL: ``(h, w, 4)`` uint8."""
        return np.asarray(self.canvas.render(alpha=True))


@dataclass
class _Overlay:
    """What the overlay shows, in canvas pixels (see :func:`paint_overlay`)."""

    width: int
    height: int
    markers: list = field(default_factory=list)
    centres: list = field(default_factory=list)
    rects: list = field(default_factory=list)
    title: str = ""
    zoom: str = ""
    xlabel: str = ""
    ylabel: str = ""
    path: list = field(default_factory=list)
    rectangle: bool = False


def paint_overlay(o: _Overlay, font: Any, ratio: float = 1.0) -> np.ndarray:
    """Paint the markers, their labels, the title, the zoom note, the axis labels and the
    lasso (or rectangle) being drawn onto a transparent ``(h, w, 4)`` uint8 image (straight
    alpha), at ``ratio`` device pixels per canvas pixel."""
    w, h = max(int(round(o.width * ratio)), 1), max(int(round(o.height * ratio)), 1)
    img = QImage(w, h, QImage.Format.Format_RGBA8888)
    img.fill(QColor(0, 0, 0, 0))
    p = QPainter(img)
    try:
        p.scale(ratio, ratio)
        p.setFont(font)
        p.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        s = MARKER_SIZE
        for m, (cx, cy), rect in zip(o.markers, o.centres, o.rects, strict=True):
            c = QPointF(cx, cy)
            color = QColor.fromRgbF(*(float(x) for x in m.color))
            if m.shape in "+xo":
                p.setPen(QPen(color, 2))
                p.setBrush(Qt.BrushStyle.NoBrush)
                if m.shape == "+":
                    p.drawLine(c + QPointF(-s, 0), c + QPointF(s, 0))
                    p.drawLine(c + QPointF(0, -s), c + QPointF(0, s))
                elif m.shape == "x":
                    p.drawLine(c + QPointF(-s, -s), c + QPointF(s, s))
                    p.drawLine(c + QPointF(-s, s), c + QPointF(s, -s))
                else:
                    p.drawEllipse(c, s + 1, s + 1)
            else:  # a triangle, pointing up for a peak, down for a valley
                p.setPen(QPen(QColor(0, 0, 0), 1.5))
                p.setBrush(color)
                sgn = -1.0 if m.shape == "^" else 1.0
                tip, left, right = (QPointF(0, sgn * s * 1.2), QPointF(-s, -sgn * s * 0.8), QPointF(s, -sgn * s * 0.8))
                p.drawPolygon(QPolygonF([c + tip, c + left, c + right]))
            if rect is not None:
                p.setPen(QColor(255, 255, 255))
                p.drawText(QRectF(*rect), Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignVCenter, m.text)
        band = QRectF(4, 2, o.width - 8, _BAND - 2)
        if o.zoom:
            p.setPen(QColor(200, 200, 120))
            p.drawText(band, Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignTop, o.zoom)
        if o.title:
            p.setPen(QColor(220, 220, 220))
            p.drawText(band, Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop, o.title)
        p.setPen(QColor(200, 200, 200))
        if o.xlabel:
            bottom = QRectF(4, o.height - _BAND, o.width - 8, _BAND - 2)
            p.drawText(bottom, Qt.AlignmentFlag.AlignHCenter | Qt.AlignmentFlag.AlignBottom, o.xlabel)
        if o.ylabel:  # along the left edge, read bottom to top
            p.save()
            p.translate(2, o.height / 2)
            p.rotate(-90)
            p.drawText(
                QRectF(-o.height / 2 + 4, 0, o.height - 8, _BAND - 2),
                Qt.AlignmentFlag.AlignHCenter | Qt.AlignmentFlag.AlignTop,
                o.ylabel,
            )
            p.restore()
        if len(o.path) >= 2:  # crisp: one pixel wide, dashed
            p.setRenderHint(QPainter.RenderHint.Antialiasing, False)
            p.setPen(QPen(QColor(255, 255, 255), 1, Qt.PenStyle.DashLine))
            p.setBrush(Qt.BrushStyle.NoBrush)
            if o.rectangle:
                (x0, y0), (x1, y1) = o.path[0], o.path[-1]
                p.drawRect(QRectF(QPointF(x0, y0), QPointF(x1, y1)).normalized())
            else:
                p.drawPolygon(QPolygonF([QPointF(x, y) for x, y in o.path]))
    finally:
        p.end()
    ptr: Any = img.constBits()  # a sip.voidptr over the image's rows (never None for a valid image)
    ptr.setsize(img.sizeInBytes())
    rows = np.frombuffer(ptr, np.uint8).reshape(h, img.bytesPerLine())
    return rows[:, : 4 * w].reshape(h, w, 4).copy()


class PlotCanvas(QWidget):
    """A vispy canvas that shows an RGBA image or a scatter, with markers, lines and labels on
    top; with ``selectable`` on, lassos, rectangles, clicks and hovers (see the module
    docstring).

    Signals
    -------
    brushed(polygon, mode)
        ``(k, 2)`` float64 polygon in plot coordinates, and ``"replace"``, ``"add"`` or
        ``"subtract"``.
    clicked(u, v)
        A click without a drag, in plot coordinates.
    point_clicked(index)
        A click within :data:`HIT_RADIUS` pixels of a point given to :meth:`set_points`.
    cleared()
        Escape pressed.
    """

    brushed = Signal(object, str)
    clicked = Signal(float, float)
    point_clicked = Signal(int)
    cleared = Signal()

    def __init__(self, parent: QWidget | None = None, side: int = 200) -> None:
        super().__init__(parent)
        self._side = side
        self._content = _Content()
        self.selectable = False
        self.tool = "lasso"
        self._path: list[tuple[float, float]] = []  # pixels of the drag in progress
        self._press: tuple[float, float] | None = None
        self._mode = "replace"
        self._points: tuple[np.ndarray, np.ndarray] | None = None
        self._tooltip: Callable[[int], str] | None = None
        self._view = (0.0, 1.0, 0.0, 1.0)
        self._pan: tuple[float, float, tuple[float, float, float, float]] | None = None
        self._histogram = False
        self.setMinimumSize(120, 120)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self._scene = _PlotScene(self)
        native = self._scene.native
        native.setMouseTracking(True)  # moves without a button held: the hover tooltips
        native.setFocusPolicy(Qt.FocusPolicy.ClickFocus)
        native.installEventFilter(self)
        self.setFocusProxy(native)
        self.setFocusPolicy(Qt.FocusPolicy.ClickFocus)
        self.setMouseTracking(True)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(native)

    @property
    def native(self) -> QWidget:
        """The vispy canvas's Qt widget, where the user's mouse and key events arrive."""
        return self._scene.native

    def eventFilter(self, obj: Any, event: Any) -> bool:
        """The vispy canvas's mouse, wheel and key events go to this widget's handlers (vispy's
        own camera interaction is off: the view is :attr:`view`); a resize lays the
        overlays out again."""
        if obj is self._scene.native:
            kind = event.type()
            handler = _HANDLERS.get(kind)
            if handler is not None:
                getattr(self, handler)(event)
                return True
            if kind == QEvent.Type.Resize:
                self._draw_overlays()
        return super().eventFilter(obj, event)

    def rendered(self) -> np.ndarray:
        """What the canvas shows, drawn now by GL and read back: ``(h, w, 4)`` uint8."""
        self._draw_overlays()
        return self._scene.render()

    # ------------------------------------------------------------------ coordinates
    def to_plot(self, x: float, y: float) -> tuple[float, float]:
        """Plot coordinates ``(u, v)`` of the widget pixel ``(x, y)`` (at the current view)."""
        w, h = max(self.width() - 1, 1), max(self.height() - 1, 1)
        u0, u1, v0, v1 = self._view
        return u0 + x / w * (u1 - u0), v0 + (1.0 - y / h) * (v1 - v0)

    def to_pixel(self, u: Any, v: Any) -> tuple[Any, Any]:
        """Widget pixel ``(x, y)`` of the plot point ``(u, v)`` (at the current view; floats
        or arrays)."""
        u0, u1, v0, v1 = self._view
        return (u - u0) / (u1 - u0) * (self.width() - 1), (1.0 - (v - v0) / (v1 - v0)) * (self.height() - 1)

    # ------------------------------------------------------------------ view
    @property
    def view(self) -> tuple[float, float, float, float]:
        """The window ``(u0, u1, v0, v1)`` of plot coordinates shown."""
        return self._view

    def set_view(self, u0: float, u1: float, v0: float, v1: float) -> None:
        """Show the window ``[u0, u1] x [v0, v1]`` (clamped to the unit square, at least
        :data:`MIN_VIEW` wide)."""

        def axis(lo: float, hi: float) -> tuple[float, float]:
            span = min(max(hi - lo, MIN_VIEW), 1.0)
            lo = min(max(lo, 0.0), 1.0 - span)
            return lo, lo + span

        (a, b), (c, d) = axis(float(u0), float(u1)), axis(float(v0), float(v1))
        if (a, b, c, d) != self._view:
            self._view = (a, b, c, d)
            self._scene.set_view(self._view)
            self._rasterise()
            self._draw_overlays()

    def reset_view(self) -> None:
        """Show the whole plot."""
        self.set_view(0.0, 1.0, 0.0, 1.0)

    def zoom(self, factor: float, x: float, y: float) -> None:
        """Zoom by ``factor`` (> 1: in) keeping the plot point under pixel ``(x, y)`` in place."""
        u, v = self.to_plot(x, y)
        u0, u1, v0, v1 = self._view
        f = 1.0 / float(factor)
        self.set_view(u + (u0 - u) * f, u + (u1 - u) * f, v + (v0 - v) * f, v + (v1 - v) * f)

    @property
    def histogram(self) -> bool:
        """Scatters drawn as 2D histograms (for very many points)."""
        return self._histogram

    @histogram.setter
    def histogram(self, on: bool) -> None:
        if bool(on) != self._histogram:
            self._histogram = bool(on)
            self._rasterise()
            self._scene.update()

    def set_points(
        self, u: np.ndarray | None, v: np.ndarray | None = None, tooltip: Callable[[int], str] | None = None
    ) -> None:
        """The points that hover and :attr:`point_clicked` look at (plot coordinates; None
        for none), and ``tooltip(index)`` giving a point's hover text."""
        if u is None or v is None:
            self._points = None
        else:
            self._points = (np.asarray(u, np.float64).ravel(), np.asarray(v, np.float64).ravel())
        self._tooltip = tooltip

    def nearest_point(self, x: float, y: float, radius: float = HIT_RADIUS) -> int | None:
        """Index of the point nearest the pixel ``(x, y)`` within ``radius`` pixels, else None."""
        if self._points is None or self._points[0].size == 0:
            return None
        px, py = self.to_pixel(*self._points)  # elementwise over the points
        d2 = (px - x) ** 2 + (py - y) ** 2
        d2 = np.where(np.isfinite(d2), d2, np.inf)
        k = int(np.argmin(d2))
        return k if d2[k] <= radius * radius else None

    # ------------------------------------------------------------------ mouse
    def mousePressEvent(self, event) -> None:
        if event.button() in (Qt.MouseButton.RightButton, Qt.MouseButton.MiddleButton):
            self._pan = (*_event_xy(event), self._view)
            event.accept()
            return
        if not self.selectable or event.button() != Qt.MouseButton.LeftButton:
            super().mousePressEvent(event)
            return
        self._press = _event_xy(event)
        self._path = [self._press]
        self._mode = brush_mode(event.modifiers())
        event.accept()

    def mouseMoveEvent(self, event) -> None:
        xy = _event_xy(event)
        if self._pan is not None:
            x0, y0, (u0, u1, v0, v1) = self._pan
            du = -(xy[0] - x0) / max(self.width() - 1, 1) * (u1 - u0)
            dv = (xy[1] - y0) / max(self.height() - 1, 1) * (v1 - v0)
            self.set_view(u0 + du, u1 + du, v0 + dv, v1 + dv)
            event.accept()
            return
        if self._press is not None and event.buttons() & Qt.MouseButton.LeftButton:
            if self.tool == "rectangle":
                self._path = [self._press, xy]
            elif np.hypot(xy[0] - self._path[-1][0], xy[1] - self._path[-1][1]) >= 1.0:
                self._path.append(xy)
            self._draw_overlays()
            event.accept()
            return
        if self._points is not None and self._tooltip is not None:
            k = self.nearest_point(*xy)
            if k is not None:
                pos = event.globalPosition().toPoint() if hasattr(event, "globalPosition") else event.globalPos()
                QToolTip.showText(pos, self._tooltip(k), self)
            else:
                QToolTip.hideText()
        super().mouseMoveEvent(event)

    def mouseReleaseEvent(self, event) -> None:
        if self._pan is not None and event.button() in (Qt.MouseButton.RightButton, Qt.MouseButton.MiddleButton):
            self._pan = None
            event.accept()
            return
        if self._press is None or event.button() != Qt.MouseButton.LeftButton:
            super().mouseReleaseEvent(event)
            return
        xy = _event_xy(event)
        press, path, self._press, self._path = self._press, self._path, None, []
        self._draw_overlays()
        event.accept()
        if np.hypot(xy[0] - press[0], xy[1] - press[1]) <= CLICK_SLOP and len(path) <= 3:
            k = self.nearest_point(*xy)
            if k is not None:
                self.point_clicked.emit(k)
            self.clicked.emit(*self.to_plot(*xy))
            return
        if self.tool == "rectangle":
            (x0, y0), (x1, y1) = press, xy
            pixels = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        else:
            pixels = path + [xy]
        if len(pixels) < 3:
            return
        poly = np.array([self.to_plot(x, y) for x, y in pixels], np.float64)
        self.brushed.emit(poly, self._mode)

    def wheelEvent(self, event) -> None:
        steps = event.angleDelta().y() / 120.0
        if steps:
            self.zoom(ZOOM_STEP**steps, *_event_xy(event))
        event.accept()

    def keyPressEvent(self, event) -> None:
        if event.key() in (Qt.Key.Key_Home, Qt.Key.Key_R):
            self.reset_view()
            event.accept()
            return
        if event.key() == Qt.Key.Key_Escape:
            self._press, self._path = None, []
            self._draw_overlays()
            self.cleared.emit()
            event.accept()
            return
        super().keyPressEvent(event)

    def sizeHint(self) -> QSize:
        return QSize(self._side, self._side)

    @property
    def image(self) -> np.ndarray | None:
        """The last image shown, ``(h, w, 4)`` uint8 (read-only use)."""
        return self._content.image

    @property
    def scatter(self) -> Scatter | None:
        """The points shown (None for an image plot)."""
        return self._content.scatter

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
        scatter: Scatter | None = None,
    ) -> None:
        """Replace what is shown: an ``(h, w, 4)`` uint8 image covering the unit square (or
        a :class:`Scatter` the canvas rasterises at its view, ``image`` then None), markers,
        lines, a title and axis labels (the horizontal one along the bottom edge, the
        vertical one along the left edge, read bottom to top). The view is kept."""
        self._content = _Content(None, list(markers), list(lines), title, xlabel, ylabel, scatter)
        if scatter is not None:
            self._rasterise()
        else:
            self._set_image(image, (0.0, 1.0, 0.0, 1.0))
        self._scene.show_lines(self._content.lines)
        self._draw_overlays()

    def _set_image(self, image: np.ndarray | None, rect: tuple[float, float, float, float]) -> None:
        """Show ``image`` over the plot window ``rect``."""
        if image is not None:
            image = np.ascontiguousarray(image, dtype=np.uint8)
            if image.ndim != 3 or image.shape[2] != 4:
                raise ValueError(f"image must be (h, w, 4) uint8, got {image.shape}")
        self._content.image = image
        self._scene.show_image(image, rect)  # vispy uploads it at the next frame (none while hidden)

    def _rasterise(self) -> None:
        """Draw the scatter (if any) at the current view, as points or as a 2D histogram: an
        image over the view, so that points keep their size in pixels at any zoom."""
        sc = self._content.scatter
        if sc is None:
            return
        u0, u1, v0, v1 = self._view
        u = (np.asarray(sc.u, np.float64) - u0) / (u1 - u0)
        v = (np.asarray(sc.v, np.float64) - v0) / (v1 - v0)
        if self._histogram:
            image = histogram_image(u, v, sc.highlight, size=HISTOGRAM_BINS)
        else:
            image = scatter_image(u, v, sc.rgba, size=SCATTER_SIZE, point=sc.point)
        self._set_image(image, self._view)
        self._scene.update()

    def clear(self) -> None:
        """Show nothing; hover and point clicks look at no points."""
        self.set_content(None)
        self.set_points(None)

    def _marker_layout(self) -> tuple[list, list, list, list]:
        """The markers inside the view, at view coordinates, with the markers they come
        from, their drawn pixel centres and their label rectangles (:func:`layout_markers`)."""
        metrics = QFontMetrics(self.font())
        u0, u1, v0, v1 = self._view
        source = [m for m in self._content.markers if u0 <= m.u <= u1 and v0 <= m.v <= v1]
        markers = [Marker((m.u - u0) / (u1 - u0), (m.v - v0) / (v1 - v0), m.color, m.shape, m.text) for m in source]
        sizes = [(float(metrics.horizontalAdvance(m.text)) + 2.0, float(metrics.height())) for m in markers]
        bottom = _BAND if self._content.xlabel else 0.0
        left = _BAND if self._content.ylabel else 0.0
        centres, rects = layout_markers(
            self.width(), self.height(), markers, sizes, top=_BAND, bottom=bottom, left=left
        )
        return markers, source, centres, rects

    def drawn_markers(self) -> list[tuple[Marker, tuple[float, float]]]:
        """Each marker drawn at the current view with the pixel centre it is drawn at
        (clamped inside the plot area; markers outside the view are left out)."""
        _, source, centres, _ = self._marker_layout()
        return list(zip(source, centres, strict=True))

    def _draw_overlays(self) -> None:
        """Paint the pixel overlay for the current size, view and drag, and redraw."""
        markers, _, centres, rects = self._marker_layout()
        u0, u1, v0, v1 = self._view
        zoom = "" if self._view == (0.0, 1.0, 0.0, 1.0) else f"x{1.0 / max(u1 - u0, v1 - v0):.3g} (Home: all)"
        c = self._content
        o = _Overlay(self.width(), self.height(), markers, centres, rects, c.title, zoom, c.xlabel, c.ylabel)
        o.path, o.rectangle = list(self._path), self.tool == "rectangle"
        ratio = float(self._scene.native.devicePixelRatioF()) or 1.0
        self._scene.show_overlay(paint_overlay(o, self.font(), ratio), ratio)
        self._scene.update()


#: the Qt events of the vispy canvas that :class:`PlotCanvas` handles itself
_HANDLERS = {
    QEvent.Type.MouseButtonPress: "mousePressEvent",
    QEvent.Type.MouseButtonDblClick: "mousePressEvent",
    QEvent.Type.MouseMove: "mouseMoveEvent",
    QEvent.Type.MouseButtonRelease: "mouseReleaseEvent",
    QEvent.Type.Wheel: "wheelEvent",
    QEvent.Type.KeyPress: "keyPressEvent",
}
