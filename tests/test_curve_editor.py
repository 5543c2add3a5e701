"""The curve editor of opacity functions, driven with real mouse and key events.

Expected positions come from the pixel mapping (:func:`curve_rect` of the widget's size,
then :func:`from_pixels`) and from the clamping rules, computed here; colours are read
back from the widget's own rendering (``grab``).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from qtpy.QtCore import QEvent, QPoint, QPointF, Qt
from qtpy.QtGui import QImage, QMouseEvent
from qtpy.QtWidgets import QApplication

from napari_volume_puzzle._napari.widget._curve import (
    BACKGROUND,
    HISTOGRAM_COLOR,
    HIT_RADIUS,
    MARGIN,
    MIN_GAP,
    RAMP,
    RAMP_GAP,
    TITLE,
    CurveEditor,
    curve_rect,
    from_pixels,
    to_pixels,
)

SIZE = (300, 150)


@pytest.fixture
def make_editor(request):
    """``make_editor(points, title="")``: a shown 300 x 150 editor with recorded signals."""
    if not os.environ.get("DISPLAY"):
        pytest.fail("Qt widget test needs an X display: run it through scripts/with-display.sh", pytrace=False)
    qtbot = request.getfixturevalue("qtbot")

    def make(points=((0.0, 1.0), (1.0, 1.0)), title=""):
        w = CurveEditor(points, title=title)
        qtbot.addWidget(w)
        w.resize(*SIZE)
        w.show()
        qtbot.waitExposed(w)
        w.changes = []
        w.finished = []
        w.changed.connect(w.changes.append)
        w.edit_finished.connect(w.finished.append)
        return w

    return make


def rect_of(w, title=False):
    return curve_rect(w.width(), w.height(), title)


def pixel_of(w, point, title=False):
    """The pixel position of a curve point in ``w`` (floats)."""
    return to_pixels(np.asarray([point], np.float64), rect_of(w, title))[0]


def send_mouse(w, kind, pos, button, buttons):
    ev = QMouseEvent(
        kind,
        QPointF(*pos),
        QPointF(w.mapToGlobal(QPointF(*pos))),
        button,
        buttons,
        Qt.KeyboardModifier.NoModifier,
    )
    QApplication.sendEvent(w, ev)


def drag(w, start, end, steps=6):
    """Press the left button at ``start``, move it to ``end`` in ``steps`` steps, release."""
    left = Qt.MouseButton.LeftButton
    send_mouse(w, QEvent.Type.MouseButtonPress, start, left, left)
    for t in np.linspace(0.0, 1.0, steps + 1)[1:]:
        pos = (start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1]))
        send_mouse(w, QEvent.Type.MouseMove, pos, Qt.MouseButton.NoButton, left)
    send_mouse(w, QEvent.Type.MouseButtonRelease, end, left, Qt.MouseButton.NoButton)


def qpoint(xy):
    return QPoint(round(float(xy[0])), round(float(xy[1])))


def pixels(w):
    """The widget's rendering as an ``(H, W, 4)`` uint8 RGBA array, and its device pixel ratio."""
    img = w.grab().toImage().convertToFormat(QImage.Format.Format_RGBA8888)
    bits = img.constBits()
    if hasattr(bits, "setsize"):
        bits.setsize(img.sizeInBytes())
    arr = np.frombuffer(bits, np.uint8).reshape(img.height(), img.bytesPerLine())
    arr = arr[:, : 4 * img.width()].reshape(img.height(), img.width(), 4).copy()
    return arr, img.width() / w.width()


def color_at(arr, scale, xy):
    col, row = (int(np.floor(c * scale)) for c in xy)
    return arr[row, col, :3].astype(int)


# ------------------------------------------------------------------ pure mapping


def test_curve_rect_leaves_margins_a_ramp_band_and_a_title_band():
    left, top, w, h = curve_rect(300, 150)
    assert (left, top) == (MARGIN, MARGIN)
    assert left + w + MARGIN == pytest.approx(300)
    assert top + h + MARGIN + RAMP + RAMP_GAP == pytest.approx(150)
    t_left, t_top, t_w, t_h = curve_rect(300, 150, title=True)
    assert (t_left, t_w) == (left, w)
    assert t_top == pytest.approx(top + TITLE) and t_top + t_h == pytest.approx(top + h)


def test_to_and_from_pixels_round_trip_with_y_up():
    rect = (7.0, 23.0, 286.0, 101.0)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.2, 1.2, size=(50, 2))
    back = from_pixels(to_pixels(pts, rect), rect)
    np.testing.assert_allclose(back, pts, atol=1e-12)
    corners = to_pixels([(0, 1), (1, 0), (0, 0), (1, 1)], rect)
    np.testing.assert_allclose(corners, [(7, 23), (293, 124), (7, 124), (293, 23)])
    low, high = to_pixels([(0.5, 0.2), (0.5, 0.8)], rect)
    assert high[1] < low[1] and high[0] == low[0]  # larger y is higher up: a smaller row
    pix = rng.uniform(0, 300, size=(20, 2))
    np.testing.assert_allclose(to_pixels(from_pixels(pix, rect), rect), pix, atol=1e-9)


# ------------------------------------------------------------------ dragging


def test_drag_an_interior_point_to_a_pixel(make_editor):
    w = make_editor([(0, 0), (0.4, 0.3), (1, 1)])
    start = pixel_of(w, (0.4, 0.3))
    target = (150.0, 40.0)
    drag(w, start, target)
    expected = from_pixels([target], rect_of(w))[0]
    assert 0.0 < expected[0] < 1.0 and 0.0 <= expected[1] <= 1.0  # inside: no clamping applies
    np.testing.assert_allclose(w.points[1], expected, atol=1e-9)
    np.testing.assert_array_equal(w.points[[0, 2]], [(0, 0), (1, 1)])
    assert len(w.changes) >= 1
    np.testing.assert_array_equal(w.changes[-1], w.points)
    assert len(w.finished) == 1
    np.testing.assert_array_equal(w.finished[0], w.points)
    assert w.selected == 1


def test_a_drag_in_a_titled_editor_maps_through_the_title_band(make_editor):
    w = make_editor([(0, 0), (0.4, 0.3), (1, 1)], title="alpha")
    target = (120.0, 60.0)
    drag(w, pixel_of(w, (0.4, 0.3), title=True), target)
    np.testing.assert_allclose(w.points[1], from_pixels([target], rect_of(w, title=True))[0], atol=1e-9)


def test_pressing_a_point_without_moving_it_finishes_no_edit(make_editor):
    w = make_editor([(0, 0), (0.4, 0.3), (1, 1)])
    p = pixel_of(w, (0.4, 0.3))
    drag(w, p, p, steps=2)
    np.testing.assert_array_equal(w.points, [(0, 0), (0.4, 0.3), (1, 1)])
    assert w.changes == [] and w.finished == []
    assert w.selected == 1


def test_a_drag_back_to_where_it_started_restores_the_points_and_finishes_no_edit(make_editor):
    pts = [(0, 0), (0.4, 0.3), (1, 1)]
    w = make_editor(pts)
    start = pixel_of(w, (0.4, 0.3))
    left = Qt.MouseButton.LeftButton
    send_mouse(w, QEvent.Type.MouseButtonPress, start, left, left)
    send_mouse(w, QEvent.Type.MouseMove, (start[0] + 20, start[1] - 10), Qt.MouseButton.NoButton, left)
    assert len(w.changes) == 1 and not np.array_equal(w.points, pts)
    send_mouse(w, QEvent.Type.MouseMove, start, Qt.MouseButton.NoButton, left)
    send_mouse(w, QEvent.Type.MouseButtonRelease, start, left, Qt.MouseButton.NoButton)
    np.testing.assert_array_equal(w.points, pts)
    assert len(w.changes) == 2 and w.finished == []


def test_drag_past_the_right_neighbour_and_above_the_top_is_clamped(make_editor):
    pts = [(0, 0), (0.3, 0.5), (0.6, 0.4), (1, 1)]
    w = make_editor(pts)
    target = pixel_of(w, (0.9, 1.5))
    drag(w, pixel_of(w, (0.3, 0.5)), target)
    assert w.points[1, 0] == pytest.approx(0.6 - MIN_GAP, abs=1e-12)
    assert w.points[1, 1] == 1.0
    np.testing.assert_array_equal(w.points[[0, 2, 3]], np.asarray(pts)[[0, 2, 3]])
    assert np.all(np.diff(w.points[:, 0]) > 0)
    assert len(w.finished) == 1


def test_drag_past_the_left_neighbour_and_below_the_bottom_is_clamped(make_editor):
    pts = [(0, 0), (0.3, 0.5), (0.6, 0.4), (1, 1)]
    w = make_editor(pts)
    drag(w, pixel_of(w, (0.6, 0.4)), pixel_of(w, (0.1, -0.4)))
    assert w.points[2, 0] == pytest.approx(0.3 + MIN_GAP, abs=1e-12)
    assert w.points[2, 1] == 0.0
    np.testing.assert_array_equal(w.points[[0, 1, 3]], np.asarray(pts)[[0, 1, 3]])


@pytest.mark.parametrize("end", [0, -1])
def test_drag_an_end_point_sideways_moves_it_only_in_y(make_editor, end):
    pts = np.array([(0, 0.2), (0.5, 0.5), (1, 0.3)])
    w = make_editor(pts)
    target = pixel_of(w, (0.4, 0.7))
    target = (float(round(target[0])), float(round(target[1])))
    drag(w, pixel_of(w, pts[end]), target)
    expected_y = from_pixels([target], rect_of(w))[0, 1]
    assert w.points[end, 0] == pts[end, 0]
    assert w.points[end, 1] == pytest.approx(expected_y, abs=1e-9)
    assert abs(expected_y - pts[end, 1]) > 0.1  # the point really moved
    others = [i for i in range(3) if i != end % 3]
    np.testing.assert_array_equal(w.points[others], pts[others])
    assert len(w.finished) == 1


def test_drag_an_end_point_above_the_top_stops_at_one(make_editor):
    w = make_editor([(0, 0.2), (1, 0.3)])
    drag(w, pixel_of(w, (1, 0.3)), pixel_of(w, (1.3, 2.0)))
    np.testing.assert_array_equal(w.points, [(0, 0.2), (1, 1)])


# ------------------------------------------------------------------ adding and deleting


def test_double_click_on_empty_space_adds_a_point_in_x_order(make_editor, qtbot):
    pts = np.array([(0, 0.2), (0.5, 0.2), (1, 0.2)])
    w = make_editor(pts)
    pos = qpoint(pixel_of(w, (0.25, 0.8)))
    assert np.hypot(*(to_pixels(pts, rect_of(w)) - (pos.x(), pos.y())).T).min() > HIT_RADIUS
    qtbot.mouseDClick(w, Qt.MouseButton.LeftButton, pos=pos)
    expected = from_pixels([(pos.x(), pos.y())], rect_of(w))[0]
    assert w.points.shape == (4, 2)
    np.testing.assert_allclose(w.points[1], expected, atol=1e-9)
    np.testing.assert_array_equal(w.points[[0, 2, 3]], pts)
    assert w.selected == 1
    assert len(w.finished) == 1
    np.testing.assert_array_equal(w.finished[0], w.points)


def test_double_click_right_of_the_last_interior_point_inserts_it_last(make_editor, qtbot):
    pts = np.array([(0, 0.2), (0.3, 0.2), (1, 0.2)])
    w = make_editor(pts)
    pos = qpoint(pixel_of(w, (0.8, 0.6)))
    qtbot.mouseDClick(w, Qt.MouseButton.LeftButton, pos=pos)
    np.testing.assert_allclose(w.points[2], from_pixels([(pos.x(), pos.y())], rect_of(w))[0], atol=1e-9)
    np.testing.assert_array_equal(w.points[[0, 1, 3]], pts)


def test_double_click_on_a_point_adds_nothing(make_editor, qtbot):
    pts = np.array([(0, 0.2), (0.5, 0.6), (1, 0.2)])
    w = make_editor(pts)
    centre = pixel_of(w, (0.5, 0.6))
    pos = QPoint(round(centre[0]) + 3, round(centre[1]) - 2)  # off-centre, inside the hit radius
    assert np.hypot(pos.x() - centre[0], pos.y() - centre[1]) <= HIT_RADIUS
    assert abs(from_pixels([(pos.x(), pos.y())], rect_of(w))[0, 0] - 0.5) > MIN_GAP  # would be addable
    qtbot.mouseDClick(w, Qt.MouseButton.LeftButton, pos=pos)
    np.testing.assert_array_equal(w.points, pts)
    assert w.changes == [] and w.finished == []


def test_double_click_at_the_x_of_a_point_adds_nothing(make_editor, qtbot):
    pts = np.array([(0, 0.2), (0.5, 0.1), (1, 0.2)])
    w = make_editor(pts)
    pixel = pixel_of(w, (0.5, 0.9))
    assert pixel[0] == round(pixel[0])  # the column of x = 0.5 exactly, far above the point
    qtbot.mouseDClick(w, Qt.MouseButton.LeftButton, pos=qpoint(pixel))
    assert abs(from_pixels([pixel], rect_of(w))[0, 0] - 0.5) < MIN_GAP
    np.testing.assert_array_equal(w.points, pts)
    assert w.changes == []


def test_right_click_deletes_an_interior_point_not_an_end_point(make_editor, qtbot):
    pts = np.array([(0, 0.2), (0.3, 0.6), (0.7, 0.4), (1, 0.9)])
    w = make_editor(pts)
    qtbot.mouseClick(w, Qt.MouseButton.RightButton, pos=qpoint(pixel_of(w, pts[1])))
    np.testing.assert_array_equal(w.points, pts[[0, 2, 3]])
    assert len(w.finished) == 1
    for end in (pts[0], pts[3]):
        qtbot.mouseClick(w, Qt.MouseButton.RightButton, pos=qpoint(pixel_of(w, end)))
    np.testing.assert_array_equal(w.points, pts[[0, 2, 3]])
    assert len(w.finished) == 1


@pytest.mark.parametrize("key", [Qt.Key.Key_Delete, Qt.Key.Key_Backspace])
def test_select_then_delete_key_deletes_the_point(make_editor, qtbot, key):
    pts = np.array([(0, 0.2), (0.3, 0.6), (0.7, 0.4), (1, 0.9)])
    w = make_editor(pts)
    qtbot.mouseClick(w, Qt.MouseButton.LeftButton, pos=qpoint(pixel_of(w, pts[2])))
    assert w.selected == 2
    qtbot.keyClick(w, key)
    np.testing.assert_array_equal(w.points, pts[[0, 1, 3]])
    assert w.selected is None
    assert len(w.finished) == 1


def test_delete_key_keeps_a_selected_end_point(make_editor, qtbot):
    pts = np.array([(0, 0.2), (0.3, 0.6), (1, 0.9)])
    w = make_editor(pts)
    qtbot.mouseClick(w, Qt.MouseButton.LeftButton, pos=qpoint(pixel_of(w, pts[0])))
    assert w.selected == 0
    qtbot.keyClick(w, Qt.Key.Key_Delete)
    np.testing.assert_array_equal(w.points, pts)
    assert w.changes == []


# ------------------------------------------------------------------ setting points


@pytest.mark.parametrize(
    "bad",
    [
        [(0, 0), (0.5, 0.5), (0.5, 0.7), (1, 1)],  # x not strictly increasing
        [(0, 0), (0.6, 0.5), (0.4, 0.7), (1, 1)],  # x decreasing
        [(0.1, 0), (1, 1)],  # first x is not 0
        [(0, 0), (0.9, 1)],  # last x is not 1
        [(0, 0), (0.5, 1.2), (1, 1)],  # y above 1
        [(0, -0.1), (1, 1)],  # y below 0
        [(0, 0), (0.5, np.nan), (1, 1)],  # not finite
        [(0, 0, 0), (1, 1, 1)],  # not (k, 2)
        [(0, 0)],  # one point
        [0.0, 1.0],  # one-dimensional
    ],
)
def test_set_points_rejects_invalid_curves(make_editor, bad):
    pts = np.array([(0, 0.2), (1, 0.9)])
    w = make_editor(pts)
    with pytest.raises(ValueError, match="curve points"):
        w.set_points(bad)
    np.testing.assert_array_equal(w.points, pts)
    with pytest.raises(ValueError):
        CurveEditor(bad)


def test_value_setter_emits_changed_and_set_points_only_when_asked(make_editor):
    w = make_editor()
    w.set_points([(0, 0), (1, 0.5)])
    assert w.changes == []
    w.value = [(0, 0), (0.5, 1), (1, 1)]
    assert len(w.changes) == 1
    assert len(w.finished) == 1  # a programmatic set is a finished edit
    np.testing.assert_array_equal(w.changes[0], [(0, 0), (0.5, 1), (1, 1)])
    assert w.changes[0].dtype == np.float64
    np.testing.assert_array_equal(w.value, w.points)
    w.set_points([(0, 1), (1, 0)], emit=True)
    assert len(w.changes) == 2
    w.changes[-1][0, 1] = 0.5  # a copy: the editor keeps its points
    assert w.points[0, 1] == 1.0


# ------------------------------------------------------------------ rendering


def test_the_curve_is_drawn_over_the_background(make_editor):
    w = make_editor([(0, 0), (1, 1)])
    arr, scale = pixels(w)
    on = color_at(arr, scale, pixel_of(w, (0.5, 0.5)))
    above = color_at(arr, scale, pixel_of(w, (0.5, 0.9)))
    below = color_at(arr, scale, pixel_of(w, (0.5, 0.1)))
    assert on.sum() > np.sum(BACKGROUND) + 150
    np.testing.assert_array_equal(above, BACKGROUND)
    np.testing.assert_array_equal(below, BACKGROUND)


def test_the_histogram_is_drawn_behind_the_curve_scaled_to_its_maximum(make_editor, qtbot):
    w = make_editor([(0, 0), (1, 1)])
    w.set_histogram([2.0, 1.0])  # the right bar is half as high as the left one
    qtbot.wait(10)
    arr, scale = pixels(w)
    np.testing.assert_array_equal(color_at(arr, scale, pixel_of(w, (0.25, 0.9))), HISTOGRAM_COLOR)
    np.testing.assert_array_equal(color_at(arr, scale, pixel_of(w, (0.75, 0.4))), HISTOGRAM_COLOR)
    np.testing.assert_array_equal(color_at(arr, scale, pixel_of(w, (0.75, 0.6))), BACKGROUND)
    assert tuple(HISTOGRAM_COLOR) != tuple(BACKGROUND)
    w.set_histogram(None)
    arr, scale = pixels(w)
    np.testing.assert_array_equal(color_at(arr, scale, pixel_of(w, (0.25, 0.9))), BACKGROUND)


def test_the_colormap_ramp_runs_from_left_to_right_below_the_plot(make_editor):
    w = make_editor([(0, 0), (1, 1)])
    left, top, width, height = rect_of(w)
    row = w.height() - RAMP_GAP - RAMP / 2
    assert row > top + height + HIT_RADIUS  # below the plot area and the end points
    ends = [(left + 1.5, row), (left + width - 1.5, row)]
    arr, scale = pixels(w)
    for xy in ends:
        np.testing.assert_array_equal(color_at(arr, scale, xy), BACKGROUND)
    w.set_colormap([(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)])
    arr, scale = pixels(w)
    r0, g0, b0 = color_at(arr, scale, ends[0])
    r1, g1, b1 = color_at(arr, scale, ends[1])
    assert r0 > 200 and b0 < 60 and g0 < 60
    assert b1 > 200 and r1 < 60 and g1 < 60
    w.set_colormap(None)
    arr, scale = pixels(w)
    np.testing.assert_array_equal(color_at(arr, scale, ends[0]), BACKGROUND)


def test_the_selected_point_is_highlighted(make_editor, qtbot):
    pts = np.array([(0, 0.2), (0.5, 0.5), (1, 0.2)])
    w = make_editor(pts)
    centre = pixel_of(w, pts[1])
    before = color_at(*pixels(w), centre)
    qtbot.mouseClick(w, Qt.MouseButton.LeftButton, pos=qpoint(centre))
    assert w.selected == 1
    after = color_at(*pixels(w), centre)
    assert not np.array_equal(before, after)
    assert after[0] > after[2] + 80  # the selection colour is orange, the others grey
