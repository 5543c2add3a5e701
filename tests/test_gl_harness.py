"""The headless GL harness renders real pixels: a two-label volume in napari 3D."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import canvas_pixels, dominant_mask

pytestmark = pytest.mark.gl


def test_two_labels_render_where_expected(shown_viewer):
    from napari.utils.colormaps import DirectLabelColormap

    labels = np.zeros((32, 32, 48), np.uint8)
    labels[8:24, 8:24, 4:20] = 1  # low x: left of the image in napari's default 3D view
    labels[8:24, 8:24, 28:44] = 2  # high x: right
    layer = shown_viewer.add_labels(labels)
    layer.colormap = DirectLabelColormap(
        color_dict={None: (0, 0, 0, 0), 0: (0, 0, 0, 0), 1: (1, 0, 0, 1), 2: (0, 0, 1, 1)}
    )
    shown_viewer.dims.ndisplay = 3
    img = canvas_pixels(shown_viewer)
    assert img.ndim == 3 and img.shape[2] == 4

    red = dominant_mask(img, 0)
    blue = dominant_mask(img, 2)
    # both labels are visible, each covering a real area of the canvas
    assert red.sum() > 0.02 * red.size
    assert blue.sum() > 0.02 * blue.size
    # and each lies in its own half: x grows to the right
    red_x = np.nonzero(red)[1].mean()
    blue_x = np.nonzero(blue)[1].mean()
    assert red_x < img.shape[1] / 2 < blue_x
    # nothing else is coloured: background is black where neither label projects
    coloured = img[..., :3].max(axis=-1) > 30
    assert not (coloured & ~red & ~blue).sum() > 0.01 * img.shape[0] * img.shape[1]


def test_changing_a_colour_changes_the_pixels(shown_viewer):
    from napari.utils.colormaps import DirectLabelColormap

    labels = np.zeros((16, 16, 16), np.uint8)
    labels[4:12, 4:12, 4:12] = 7
    layer = shown_viewer.add_labels(labels)
    shown_viewer.dims.ndisplay = 3
    layer.colormap = DirectLabelColormap(color_dict={None: (0, 0, 0, 0), 7: (0, 1, 0, 1)})
    green = dominant_mask(canvas_pixels(shown_viewer), 1).sum()
    layer.colormap = DirectLabelColormap(color_dict={None: (0, 0, 0, 0), 7: (1, 0, 0, 1)})
    img = canvas_pixels(shown_viewer)
    assert green > 0
    assert dominant_mask(img, 1).sum() == 0
    assert dominant_mask(img, 0).sum() > 0.5 * green
