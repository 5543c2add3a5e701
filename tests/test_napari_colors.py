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


def _big_volume(dtype, ids, shape=(96, 104, 112), seed=0):
    """A volume of random runs of ``ids`` (and 0), a million voxels."""
    rng = np.random.default_rng(seed)
    pool = np.r_[np.zeros(1, ids.dtype), ids]
    runs = rng.integers(0, pool.size, (shape[0], shape[1], shape[2] // 8))
    return np.repeat(pool[runs], 8, axis=2).astype(dtype)


@pytest.mark.parametrize(
    "dtype, ids",
    [
        (np.uint32, np.array([3, 65536, 70001, 98_000_000, 2**32 - 1], np.uint64)),
        (np.uint64, np.array([7, 2**53 + 1, 2**53 + 2, 2**62 + 11], np.uint64)),
        (np.int32, np.array([5, 70001, 2**31 - 1], np.uint64)),
        (np.uint32, np.arange(70_000, 95_000, dtype=np.uint64)),  # more than SCALAR_KEYS colours
    ],
)
def test_direct_colormap_gives_napari_s_own_texture_values(dtype, ids, monkeypatch):
    """The parallel conversion equals napari's DirectLabelColormap value for value: listed
    labels, labels it has no colour for, labels sharing a colour, and the selection mode."""
    from napari.utils.colormaps import DirectLabelColormap

    calls = _spy_map_labels(monkeypatch)

    from napari_volume_puzzle._napari._private import direct_label_colormap

    data = _big_volume(dtype, ids)
    listed = ids[:-1]  # the last id has no colour
    colors = np.random.default_rng(1).uniform(0.1, 1, (listed.size, 4))
    colors[1] = colors[0]  # two labels share a colour: napari gives them one texture value
    kwargs = {
        "color_dict": {None: np.zeros(4), 0: np.zeros(4), **dict(zip(listed.tolist(), colors))},
        "background_value": 0,
    }
    fast, plain = direct_label_colormap(**kwargs), DirectLabelColormap(**kwargs)
    assert type(fast) is not DirectLabelColormap and isinstance(fast, DirectLabelColormap)
    want = plain._data_to_texture(data)
    got = fast._data_to_texture(data)
    assert data.shape in calls  # the parallel path converted it
    assert got.dtype == want.dtype and got.flags.c_contiguous
    np.testing.assert_array_equal(got, want)
    if ids.size < 10:  # every id present: shared colour (-1), background and unlisted (+2)
        assert len(np.unique(want)) == listed.size + 1
    small = data[:2, :5, :7]  # a small slice, and napari's colours of it (as for the thumbnail)
    np.testing.assert_array_equal(fast._data_to_texture(small), plain._data_to_texture(small))
    np.testing.assert_array_equal(fast.map(small), plain.map(small))
    assert small.shape in calls
    for cm in (fast, plain):
        cm.selection, cm.use_selection = int(listed[1]), True
    np.testing.assert_array_equal(fast._data_to_texture(data), plain._data_to_texture(data))


def _spy_map_labels(monkeypatch) -> list:
    """Record the shapes that ``render.mixture.LabelMap`` converts."""
    from napari_volume_puzzle.render import mixture

    calls: list = []
    real = mixture.LabelMap.__call__

    def spy(self, labels):
        calls.append(np.shape(labels))
        return real(self, labels)

    monkeypatch.setattr(mixture.LabelMap, "__call__", spy)
    return calls


def test_a_layer_with_large_ids_slices_to_napari_s_values(monkeypatch):
    """apply_segment_colors on ids above the cyclic budget: the layer's own 3D slice (what
    napari uploads) is napari's conversion, also after a paint and a colour change."""
    from napari.components import ViewerModel
    from napari.utils.colormaps import DirectLabelColormap

    from napari_volume_puzzle._napari.colors import apply_segment_colors

    ids = np.array([70001, 2**40 + 3, 2**60 + 11], np.uint64)
    data = _big_volume(np.uint64, ids, seed=2)
    viewer = ViewerModel(ndisplay=3)
    layer = viewer.add_labels(data)
    rng = np.random.default_rng(3)

    def plain_view():
        return DirectLabelColormap(color_dict=dict(layer.colormap.color_dict), background_value=0)._data_to_texture(
            layer.data
        )

    calls = _spy_map_labels(monkeypatch)
    apply_segment_colors(layer, ids[:2], rng.uniform(0.1, 1, (2, 4)))
    assert type(layer.colormap) is not DirectLabelColormap and data.shape in calls
    np.testing.assert_array_equal(layer._slice.image.view, plain_view())
    layer.paint((10, 10, 10), int(ids[2]), refresh=True)  # napari's partial update
    layer.refresh()
    np.testing.assert_array_equal(layer._slice.image.view, plain_view())
    apply_segment_colors(layer, ids, rng.uniform(0.1, 1, (3, 4)))
    np.testing.assert_array_equal(layer._slice.image.view, plain_view())
    np.testing.assert_array_equal(layer.data, data)  # only the painted voxels changed
    # the thumbnail (napari's colours of a small slice, through colormap.map) is napari's
    twin = viewer.add_labels(layer.data)
    twin.colormap = DirectLabelColormap(color_dict=dict(layer.colormap.color_dict), background_value=0)
    np.testing.assert_array_equal(layer.thumbnail, twin.thumbnail)
    assert layer.thumbnail[..., 3].any()


@pytest.mark.gl
def test_direct_colormap_draws_what_napari_s_draws(shown_viewer):
    """Pixel read-back in 3D: the same picture as napari's own DirectLabelColormap."""
    from napari.utils.colormaps import DirectLabelColormap

    from napari_volume_puzzle._napari._private import direct_label_colormap

    ids = np.array([70001, 2**40 + 3, 2**60 + 11, 12], np.uint64)
    data = _big_volume(np.uint64, ids, seed=4)
    data[:, :40] = 0  # some empty space in front
    colors = np.array([[1, 0, 0, 1], [0, 1, 0, 0.5], [0, 0, 1, 1], [1, 1, 0, 0.2]], float)
    kwargs = {
        "color_dict": {None: np.zeros(4), 0: np.zeros(4), **dict(zip(ids.tolist(), colors))},
        "background_value": 0,
    }
    layer = shown_viewer.add_labels(data)
    shown_viewer.dims.ndisplay = 3
    shown_viewer.scene.camera.angles = (10, 30, 60)
    layer.colormap = DirectLabelColormap(**kwargs)
    want = canvas_pixels(shown_viewer)
    layer.colormap = direct_label_colormap(**kwargs)
    got = canvas_pixels(shown_viewer)
    assert dominant_mask(want, 0).sum() > 500 and dominant_mask(want, 2).sum() > 500
    np.testing.assert_array_equal(got, want)
