"""The dock's plot canvas: view (zoom and pan) against the analytic mapping, brushing while
zoomed, the 2D histogram mode against numpy's histogram, and pixels read back."""

from __future__ import annotations

import os

import numpy as np
import pytest


@pytest.fixture
def canvas(qtbot):
    if not os.environ.get("DISPLAY"):
        pytest.fail("Qt widget test needs an X display: run it through `make test`", pytrace=False)
    from napari_volume_puzzle._napari.widget._plot import PlotCanvas

    c = PlotCanvas()
    c.selectable = True
    qtbot.addWidget(c)
    c.resize(301, 201)
    c.show()
    qtbot.waitExposed(c)
    return c


def _send(widget, kind, xy, button, buttons, modifiers=None, delta=0):
    from qtpy.QtCore import QPoint, QPointF, Qt
    from qtpy.QtGui import QMouseEvent, QWheelEvent
    from qtpy.QtWidgets import QApplication

    # a plot canvas takes the user's events on its vispy canvas's widget: send them there
    widget = getattr(widget, "native", widget)
    mods = Qt.KeyboardModifier.NoModifier if modifiers is None else modifiers
    local = QPointF(float(xy[0]), float(xy[1]))
    glob = QPointF(widget.mapToGlobal(QPoint(int(xy[0]), int(xy[1]))))
    if kind == "wheel":
        ev = QWheelEvent(
            local,
            glob,
            QPoint(0, 0),
            QPoint(0, int(delta)),
            Qt.MouseButton.NoButton,
            mods,
            Qt.ScrollPhase.NoScrollPhase,
            False,
        )
    else:
        ev = QMouseEvent(kind, local, glob, button, buttons, mods)
    QApplication.sendEvent(widget, ev)


def _drag(widget, pixels, button=None):
    from qtpy.QtCore import QEvent, Qt

    b = Qt.MouseButton.LeftButton if button is None else button
    _send(widget, QEvent.Type.MouseButtonPress, pixels[0], b, b)
    for xy in pixels[1:]:
        _send(widget, QEvent.Type.MouseMove, xy, Qt.MouseButton.NoButton, b)
    _send(widget, QEvent.Type.MouseButtonRelease, pixels[-1], b, Qt.MouseButton.NoButton)


def test_wheel_zoom_keeps_the_point_under_the_cursor(canvas):
    assert canvas.view == (0.0, 1.0, 0.0, 1.0)
    x, y = 90.0, 50.0
    before = canvas.to_plot(x, y)
    _send(canvas, "wheel", (x, y), None, None, delta=240)  # two notches in
    u0, u1, v0, v1 = canvas.view
    assert u1 - u0 == pytest.approx(1 / 1.25**2) and v1 - v0 == pytest.approx(1 / 1.25**2)
    np.testing.assert_allclose(canvas.to_plot(x, y), before, atol=1e-12)
    # analytic mapping of the view
    w, h = canvas.width() - 1, canvas.height() - 1
    assert canvas.to_plot(0, 0) == pytest.approx((u0, v1))
    assert canvas.to_plot(w, h) == pytest.approx((u0 + (u1 - u0), v0))
    np.testing.assert_allclose(canvas.to_pixel(*canvas.to_plot(123.0, 77.0)), (123.0, 77.0), atol=1e-9)
    # out again past the whole plot: clamped to the unit square
    _send(canvas, "wheel", (x, y), None, None, delta=-1200)
    assert canvas.view == (0.0, 1.0, 0.0, 1.0)


def test_right_drag_pans_by_the_dragged_distance_and_home_resets(canvas, qtbot):
    from qtpy.QtCore import Qt

    canvas.set_view(0.2, 0.4, 0.5, 0.7)
    w, h = canvas.width() - 1, canvas.height() - 1
    _drag(canvas, [(100, 100), (130, 90), (160, 80)], Qt.MouseButton.RightButton)
    du = -60 / w * 0.2
    dv = -20 / h * 0.2
    np.testing.assert_allclose(canvas.view, (0.2 + du, 0.4 + du, 0.5 + dv, 0.7 + dv), atol=1e-12)
    canvas.setFocus()
    qtbot.keyClick(canvas, Qt.Key.Key_Home)
    assert canvas.view == (0.0, 1.0, 0.0, 1.0)


def test_a_brush_while_zoomed_is_in_plot_coordinates(canvas):
    polys = []
    canvas.brushed.connect(lambda poly, mode: polys.append((poly, mode)))
    canvas.set_view(0.5, 0.75, 0.25, 0.5)
    canvas.tool = "rectangle"
    _drag(canvas, [(30, 40), (200, 150), (250, 180)])
    ((poly, mode),) = polys
    assert mode == "replace"
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    np.testing.assert_allclose([lo[0], hi[0]], [canvas.to_plot(30, 0)[0], canvas.to_plot(250, 0)[0]], atol=1e-12)
    np.testing.assert_allclose([lo[1], hi[1]], [canvas.to_plot(0, 180)[1], canvas.to_plot(0, 40)[1]], atol=1e-12)
    assert 0.5 <= lo[0] < hi[0] <= 0.75 and 0.25 <= lo[1] < hi[1] <= 0.5


def test_a_zoomed_scatter_puts_a_point_where_the_view_says(canvas):
    from napari_volume_puzzle._napari.widget._plot import BACKGROUND, SCATTER_SIZE, Scatter

    u, v = np.array([0.6]), np.array([0.3])
    canvas.set_content(None, scatter=Scatter(u, v, np.array([[1.0, 0.0, 0.0, 1.0]]), point=3))
    canvas.set_view(0.5, 0.7, 0.2, 0.4)
    img = canvas.image
    assert img.shape == (SCATTER_SIZE, SCATTER_SIZE, 4)
    # in the rasterised view the point sits at ((u - u0) / (u1 - u0), (v - v0) / (v1 - v0)), about (0.5, 0.5)
    col = int(np.round((0.6 - 0.5) / (0.7 - 0.5) * (SCATTER_SIZE - 1)))
    row = int(np.round((1 - (0.3 - 0.2) / (0.4 - 0.2)) * (SCATTER_SIZE - 1)))
    red = np.argwhere((img[..., 0] == 255) & (img[..., 1] == 0))
    assert red.tolist() == [[r, c] for r in (row - 1, row, row + 1) for c in (col - 1, col, col + 1)]
    # and on the screen too: read back from the GL canvas
    shot = canvas.rendered()
    assert shot.shape == (canvas.height(), canvas.width(), 4)
    x, y = canvas.to_pixel(0.6, 0.3)
    px = shot[int(round(y)), int(round(x))]
    assert px[0] > 200 and px[1] < 60
    assert tuple(shot[canvas.height() - 10, 10, :3]) == BACKGROUND
    # outside the view: not drawn
    canvas.set_view(0.0, 0.2, 0.0, 0.2)
    assert not ((canvas.image[..., 0] == 255) & (canvas.image[..., 1] == 0)).any()


def test_histogram_mode_counts_the_points_like_numpy(canvas):
    from napari_volume_puzzle._napari.widget._plot import HISTOGRAM_BINS, Scatter, histogram_image

    rng = np.random.default_rng(3)
    u, v = rng.beta(2, 5, 20000), rng.beta(5, 2, 20000)
    mine = u > 0.5
    canvas.histogram = True
    canvas.set_content(None, scatter=Scatter(u, v, np.ones((u.size, 4)), mine))
    img = canvas.image
    assert img.shape == (HISTOGRAM_BINS, HISTOGRAM_BINS, 4)
    counts = np.histogram2d(u, v, bins=HISTOGRAM_BINS, range=[[0, 1], [0, 1]])[0].T[::-1]
    grey = img[..., 0].astype(int)
    # brighter where more points (log counts are monotone): compare ranks on the grey cells
    plain = (counts > 0) & ~np.histogram2d(u[mine], v[mine], bins=HISTOGRAM_BINS, range=[[0, 1], [0, 1]])[0].T[
        ::-1
    ].astype(bool)
    a, b = counts[plain], grey[plain]
    order = np.argsort(a, kind="stable")
    assert np.all(np.diff(b[order]) >= -1)  # rounding only
    assert (grey[counts == 0] == grey[counts == 0][0]).all()  # empty bins: the background
    # the selected points' bins are orange (red > blue), the others grey (red == blue)
    orange = img[..., 0].astype(int) - img[..., 2].astype(int) > 30
    sel_bins = np.histogram2d(u[mine], v[mine], bins=HISTOGRAM_BINS, range=[[0, 1], [0, 1]])[0].T[::-1] > 0
    np.testing.assert_array_equal(orange, sel_bins)
    np.testing.assert_array_equal(histogram_image(u, v, mine, size=HISTOGRAM_BINS), img)


def test_hover_shows_the_nearest_points_text_and_a_click_names_it(canvas, qtbot):
    from qtpy.QtCore import QEvent, Qt
    from qtpy.QtWidgets import QToolTip

    u = np.array([0.2, 0.5, 0.8])
    v = np.array([0.3, 0.6, 0.9])
    canvas.set_points(u, v, lambda k: f"point {k}")
    canvas.set_view(0.4, 0.9, 0.5, 1.0)  # zoomed: the mapping follows the view
    x, y = canvas.to_pixel(0.8, 0.9)
    _send(canvas, QEvent.Type.MouseMove, (x + 2, y - 2), Qt.MouseButton.NoButton, Qt.MouseButton.NoButton)
    qtbot.waitUntil(lambda: QToolTip.isVisible() and QToolTip.text() == "point 2", timeout=3000)
    clicked = []
    canvas.point_clicked.connect(clicked.append)
    x, y = canvas.to_pixel(0.5, 0.6)
    left, none = Qt.MouseButton.LeftButton, Qt.MouseButton.NoButton
    _send(canvas, QEvent.Type.MouseButtonPress, (x, y), left, left)
    _send(canvas, QEvent.Type.MouseButtonRelease, (x, y), left, none)
    assert clicked == [1]
    # far from every point: no tooltip, no point click
    _send(canvas, QEvent.Type.MouseMove, (3, canvas.height() - 3), none, none)
    qtbot.waitUntil(lambda: not QToolTip.isVisible(), timeout=3000)
    _send(canvas, QEvent.Type.MouseButtonPress, (3, canvas.height() - 3), left, left)
    _send(canvas, QEvent.Type.MouseButtonRelease, (3, canvas.height() - 3), left, none)
    assert clicked == [1]


def test_partition_image_colours_basins_and_draws_their_boundaries():
    from napari_volume_puzzle._napari.widget._plot import partition_image

    rng = np.random.default_rng(4)
    g0, g1 = 30, 20
    seeds = rng.uniform(0, [g0, g1], (3, 2))
    ii, jj = np.meshgrid(np.arange(g0), np.arange(g1), indexing="ij")
    basins = np.argmin(((ii[..., None] - seeds[:, 0]) ** 2 + (jj[..., None] - seeds[:, 1]) ** 2), axis=-1)
    values = rng.random((g0, g1))
    colors = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    img = partition_image(values, basins, colors)
    assert img.shape == (g1, g0, 4)
    t = (values - values.min()) / (values.max() - values.min())
    for i in range(g0):  # node by node: its pixel is (row g1 - 1 - j, column i)
        for j in range(g1):
            nbrs = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))]
            edge = any(0 <= a < g0 and 0 <= b < g1 and basins[a, b] != basins[i, j] for a, b in nbrs)
            want = np.full(3, 0.92) if edge else colors[basins[i, j]] * (0.2 + 0.8 * t[i, j])
            np.testing.assert_allclose(img[g1 - 1 - j, i, :3], np.round(want * 255), atol=0.51)


def _image_colour_at(canvas, img, x, y):
    """The colour of ``img`` (covering the unit square, row 0 at the top) at the plot point
    under canvas pixel ``(x, y)``, and how far that point is from an image pixel's edge (in
    image pixels)."""
    u, v = canvas.to_plot(x, y)
    h, w = img.shape[:2]
    fx, fy = u * w, (1 - v) * h
    col, row = min(int(fx), w - 1), min(int(fy), h - 1)
    edge = min(fx - np.floor(fx), np.ceil(fx) - fx, fy - np.floor(fy), np.ceil(fy) - fy)
    return img[row, col, :3], edge


def test_gl_pixels_show_the_image_through_the_view_and_the_markers_at_their_centres(canvas):
    from napari_volume_puzzle._napari.widget._plot import Marker

    rng = np.random.default_rng(5)
    img = rng.integers(0, 256, (12, 16, 4), dtype=np.uint8)
    img[..., 3] = 255
    peak = Marker(0.3, 0.6, (1.0, 0.0, 1.0), "^", "")
    for view in ((0.0, 1.0, 0.0, 1.0), (0.2, 0.6, 0.3, 0.9)):
        canvas.reset_view()
        canvas.set_content(img, [peak])
        canvas.set_view(*view)
        shot = canvas.rendered()
        ((_, (cx, cy)),) = canvas.drawn_markers()
        checked = 0
        for y in range(30, canvas.height() - 30, 7):  # away from the title and label bands
            for x in range(3, canvas.width() - 3, 7):
                if abs(x - cx) < 10 and abs(y - cy) < 10:
                    continue  # the marker
                want, edge = _image_colour_at(canvas, img, x, y)
                if edge < 0.05:
                    continue  # on an image pixel's border: either neighbour is right
                np.testing.assert_array_equal(shot[y, x, :3], want, err_msg=f"pixel {(x, y)} at view {view}")
                checked += 1
        assert checked > 400
        # the marker's face colour at its centre, where the view puts it
        np.testing.assert_allclose(canvas.to_pixel(0.3, 0.6), (cx, cy), atol=1e-9)
        r, g, b = shot[int(round(cy)), int(round(cx)), :3]
        assert r > 220 and g < 40 and b > 220


def test_gl_pixels_show_lines_labels_and_the_lasso_being_drawn(canvas):
    from qtpy.QtCore import QEvent, Qt

    from napari_volume_puzzle._napari.widget._plot import BACKGROUND, Line, Marker

    canvas.set_content(
        None,
        [Marker(0.5, 0.5, (0.0, 1.0, 0.0), "v", "valley"), Marker(0.5, 0.5, (1.0, 0.0, 0.0), "^", "peak 1")],
        [Line(np.array([[0.0, 0.2], [1.0, 0.2]]), (1.0, 1.0, 0.0), width=1.0)],
        title="density",
    )
    shot = canvas.rendered()
    # the line: yellow pixels on the row of v = 0.2, across the canvas
    _, y = canvas.to_pixel(0.0, 0.2)
    rows = shot[int(np.floor(y)) - 1 : int(np.ceil(y)) + 2, 20:-20, :3].astype(int)
    yellow = (rows[..., 0] > 180) & (rows[..., 1] > 180) & (rows[..., 2] < 80)
    assert yellow.any(axis=0).mean() > 0.95
    # two labels at one spot: laid apart, each drawn as bright text in its own rectangle
    _, _, _, rects = canvas._marker_layout()
    (_, y0, _, h0), (_, y1, _, h1) = rects
    assert y0 + h0 <= y1 or y1 + h1 <= y0  # apart
    for x, y, w, h in rects:
        box = shot[int(y) : int(y + h), int(x) : int(x + w), :3].astype(int)
        assert (box.min(axis=-1) > 150).sum() >= 10  # white text
    # the title in the top band
    assert (shot[:18, :80, :3].astype(int).min(axis=-1) > 150).sum() >= 10
    # and no text anywhere else: the text stays inside the rectangles laid out apart
    white = shot[..., :3].astype(int).min(axis=-1) > 150
    inside = np.zeros_like(white)
    inside[:18, :] = True
    for x, y, w, h in rects:
        inside[max(int(y) - 1, 0) : int(np.ceil(y + h)) + 1, max(int(x) - 1, 0) : int(np.ceil(x + w)) + 1] = True
    assert not (white & ~inside).any(), np.argwhere(white & ~inside)[:5]
    # a lasso being drawn shows; on release it is gone
    left, none = Qt.MouseButton.LeftButton, Qt.MouseButton.NoButton
    path = [(40, 150), (260, 150), (260, 180)]
    _send(canvas, QEvent.Type.MouseButtonPress, path[0], left, left)
    for xy in path[1:]:
        _send(canvas, QEvent.Type.MouseMove, xy, none, left)
    shot = canvas.rendered()
    row = shot[148:153, 60:240, :3].astype(int)
    assert ((row.min(axis=-1) > 200).any(axis=0)).mean() > 0.5  # the white (dashed) edge along y = 150
    _send(canvas, QEvent.Type.MouseButtonRelease, path[-1], left, none)
    shot = canvas.rendered()
    assert (shot[148:153, 60:240, :3] == np.asarray(BACKGROUND, np.uint8)).all()


def _reference_scatter(u, v, rgba, size, point, min_alpha, background):
    """One point at a time, in Python: the scatter rasteriser's specification."""
    img = np.zeros((size, size, 4), np.uint8)
    img[..., :3] = background
    img[..., 3] = 255
    bg = np.asarray(background, float) / 255

    def alpha(i):
        a = rgba[i, 3]
        return min_alpha if not a >= min_alpha else min(a, 1.0)

    shown = [i for i in range(len(u)) if 0 <= u[i] <= 1 and 0 <= v[i] <= 1]
    shown.sort(key=lambda i: int(np.floor(alpha(i) * 255 + 0.5)))  # stable
    for i in shown:
        a = alpha(i)
        rgb = np.clip(np.nan_to_num(rgba[i, :3]), 0, 1)
        col = np.floor((a * rgb + (1 - a) * bg) * 255 + 0.5).astype(np.uint8)
        x = min(max(int(np.floor(u[i] * (size - 1) + 0.5)) - point // 2, 0), size - point)
        y = min(max(int(np.floor((1 - v[i]) * (size - 1) + 0.5)) - point // 2, 0), size - point)
        img[y : y + point, x : x + point, :3] = col
    return img


@pytest.mark.parametrize("point", [1, 2, 3, 4])
def test_scatter_image_matches_a_point_by_point_reference(point):
    from napari_volume_puzzle._napari.widget._plot import BACKGROUND, scatter_image

    rng = np.random.default_rng(point)
    n = 3000
    u = rng.uniform(-0.05, 1.05, n)  # some outside
    v = rng.uniform(-0.05, 1.05, n)
    u[:5] = [np.nan, 0.0, 1.0, 0.5, 0.25]
    v[:5] = [0.5, 0.0, 1.0, np.nan, 0.75]
    rgba = rng.random((n, 4))
    rgba[::7, 3] = 1.0  # many opaque ties: the stable order decides
    rgba[3::11, 3] = np.nan
    rgba[5::13, :3] = rng.uniform(-0.5, 1.5, (len(rgba[5::13]), 3))  # out of range: clipped
    got = scatter_image(u, v, rgba, size=64, point=point, min_alpha=0.15)
    want = _reference_scatter(u, v, rgba, 64, point, 0.15, BACKGROUND)
    np.testing.assert_array_equal(got, want)
