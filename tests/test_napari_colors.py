"""Segment colours reach a plain napari Labels layer exactly (the fallback renderer)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import canvas_pixels, dominant_mask


def _labels_layer(data):
    from napari.layers import Labels

    return Labels(data)


@pytest.mark.parametrize("ids", [np.array([1, 2, 5, 300], np.uint16), np.array([7, 2**40 + 3, 2**60 + 11], np.uint64)])
def test_every_segment_gets_its_colour(ids):
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    data = np.zeros((4, 4, len(ids) + 1), ids.dtype)
    data[..., 1:] = ids
    layer = _labels_layer(data)
    rng = np.random.default_rng(0)
    rgba = rng.uniform(0.1, 1, (len(ids), 4)).astype(np.float32)
    apply_segment_colors(layer, ids, rgba)
    mapped = layer.colormap.map(ids)
    np.testing.assert_allclose(mapped, rgba, atol=1e-6)
    assert layer.colormap.map(np.array([0], ids.dtype))[0, 3] == 0  # background transparent
    np.testing.assert_array_equal(layer.data, data)  # the user's data untouched


def test_unlisted_labels_are_transparent():
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    layer = _labels_layer(np.arange(10, dtype=np.uint8).reshape(1, 1, 10))
    apply_segment_colors(layer, np.array([3]), np.array([[1, 0, 0, 1]]))
    assert layer.colormap.map(np.array([4], np.uint8))[0, 3] == 0


@pytest.mark.parametrize("dtype", [np.uint8, np.int32, np.uint64])
def test_unlisted_labels_above_the_listed_ones_stay_transparent(dtype):
    # napari's cyclic colormap wraps labels beyond its last entry onto listed ones
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    data = np.arange(12, dtype=dtype).reshape(1, 1, 12)
    data[0, 0, -1] = 100 if dtype == np.uint8 else 70_000  # also beyond the cyclic budget
    layer = _labels_layer(data)
    apply_segment_colors(layer, np.array([3], dtype), np.array([[1, 0, 0, 1]]))
    alpha = layer.colormap.map(data.ravel())[:, 3]
    np.testing.assert_array_equal(alpha, (data.ravel() == 3).astype(np.float32))
    np.testing.assert_array_equal(layer.data, data)


@pytest.mark.parametrize("painted", [31, 32, 60, 61, 62, 70_000])
def test_a_label_painted_above_the_maximum_stays_unlisted(painted):
    """Painting a new label above the data's maximum after the colours were set: it must not
    take a listed label's colour (napari's cyclic map wraps), and setting colours again works."""
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    data = np.zeros((2, 4, 6), np.uint32)
    data[0, :, :3], data[0, :, 3:], data[1] = 1, 2, 30
    layer = _labels_layer(data)
    ids = np.array([1, 2, 30], np.uint32)
    rgba = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]], np.float32)
    apply_segment_colors(layer, ids, rgba)
    idx = np.nonzero(data == 2)
    layer.data_setitem(idx, painted)
    assert layer.colormap.map(np.array([painted], np.uint32))[0, 3] == 0
    np.testing.assert_allclose(layer.colormap.map(ids), rgba)
    apply_segment_colors(layer, ids[:2], rgba[:2])  # set again: still right
    assert layer.colormap.map(np.array([painted], np.uint32))[0, 3] == 0
    assert layer.colormap.map(np.array([30], np.uint32))[0, 3] == 0
    np.testing.assert_allclose(layer.colormap.map(ids[:2]), rgba[:2])


def test_negative_labels_do_not_wrap_onto_listed_colours():
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    data = np.array([[[0, 1, 2, -3, 5, -1]]], np.int16)
    layer = _labels_layer(data)
    apply_segment_colors(layer, np.array([1, 2], np.int16), np.ones((2, 4)))
    np.testing.assert_array_equal(layer.colormap.map(data.ravel())[:, 3], [0, 1, 1, 0, 0, 0])


def test_bad_shapes_are_rejected():
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    layer = _labels_layer(np.zeros((2, 2, 2), np.uint8))
    with pytest.raises(ValueError, match="rgba"):
        apply_segment_colors(layer, np.array([1, 2]), np.ones((3, 4)))


@pytest.mark.gl
def test_colours_show_on_the_canvas(shown_viewer):
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    data = np.zeros((16, 16, 32), np.uint64)
    data[4:12, 4:12, 2:14] = 2**62 + 1
    data[4:12, 4:12, 18:30] = 5
    layer = shown_viewer.add_labels(data)
    apply_segment_colors(layer, np.array([5, 2**62 + 1], np.uint64), np.array([[0, 0, 1, 1], [1, 0, 0, 1]]))
    shown_viewer.dims.ndisplay = 3
    img = canvas_pixels(shown_viewer)
    red, blue = dominant_mask(img, 0), dominant_mask(img, 2)
    assert red.sum() > 100 and blue.sum() > 100
    assert np.nonzero(red)[1].mean() < np.nonzero(blue)[1].mean()
