"""The custom label-volume visual inside a real napari viewer (GL, pixel read-back).

Truth comes from napari itself: the same data drawn as a plain napari Labels layer
(coloured with ``apply_segment_colors``) under the same camera gives the footprint and
placement every puzzle rendering must match.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from conftest import canvas_pixels, dominant_mask

pytestmark = pytest.mark.gl

RED = (1.0, 0.0, 0.0, 1.0)
GREEN = (0.0, 1.0, 0.0, 1.0)
BLUE = (0.0, 0.0, 1.0, 1.0)

# two ids that float64 cannot tell apart, and one more
BIG = np.array([2**60 + 1, 2**60 + 2, 2**55 + 3], np.uint64)
SPARSE = np.array([3, 1000, 70000], np.int32)


def _boxes(ids: np.ndarray) -> np.ndarray:
    """(24, 40, 48) volume: three boxes side by side in (y, x), at different depths."""
    data = np.zeros((24, 40, 48), ids.dtype)
    data[2:12, 4:18, 4:20] = ids[0]
    data[8:20, 22:36, 6:22] = ids[1]
    data[10:22, 10:30, 28:44] = ids[2]
    return data


def _add(viewer, data, **kwargs):
    from napari_volume_puzzle._napari._private import resize_window

    resize_window(viewer, 640, 480)  # a small canvas keeps the software ray casting quick
    kwargs.setdefault("opacity", 1.0)
    layer = viewer.add_labels(data, **kwargs)
    viewer.dims.ndisplay = 3
    return layer


def _reference(viewer, layer, ids, colours):
    """Masks of napari's own rendering of `layer` with `colours` (it is left as it was)."""
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    saved = layer.colormap
    apply_segment_colors(layer, ids, np.array(colours, np.float32))
    img = canvas_pixels(viewer)
    layer.colormap = saved
    return img


def _centroid(mask):
    return np.argwhere(mask).mean(axis=0)


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def _vispy_node(viewer, layer):
    from napari_volume_puzzle._napari._private import vispy_layer_of

    return vispy_layer_of(viewer, layer).node


# ------------------------------------------------------------------------ colours
@pytest.mark.parametrize("ids", [BIG, SPARSE], ids=["uint64-above-2^53", "int32-sparse"])
def test_set_colors_show_in_3d_and_unlisted_are_transparent(shown_viewer, ids):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = _boxes(ids)
    layer = _add(viewer, data)
    ref = _reference(viewer, layer, ids, [RED, BLUE, GREEN])
    ref_masks = [dominant_mask(ref, c) for c in (0, 2, 1)]
    assert all(m.sum() > 200 for m in ref_masks)

    pv = vp.add_puzzle_volume(viewer, layer)
    assert type(_vispy_node(viewer, pv.layer)).__name__ == "LabelVolume"
    pv.set_colors(ids[:2], np.array([RED, BLUE]))  # the third segment unlisted
    img = canvas_pixels(viewer)
    red, blue = dominant_mask(img, 0), dominant_mask(img, 2)
    assert _iou(red, ref_masks[0]) > 0.9
    assert _iou(blue, ref_masks[1]) > 0.9
    # the unlisted segment is transparent: background wherever only it was drawn
    only_third = ref_masks[2] & ~ref_masks[0] & ~ref_masks[1]
    assert only_third.sum() > 200
    assert img[only_third][:, :3].max() <= 10

    # swap: each id gets its own colour even where float64 cannot separate them
    pv.set_colors(ids[::-1], np.array([GREEN, RED, BLUE]))
    img = canvas_pixels(viewer)
    assert _iou(dominant_mask(img, 2), ref_masks[0]) > 0.9
    assert _iou(dominant_mask(img, 0), ref_masks[1]) > 0.9
    assert _iou(dominant_mask(img, 1), ref_masks[2]) > 0.9


def test_default_colours_are_the_layers_colormap(shown_viewer):
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    apply_segment_colors(layer, SPARSE, np.array([RED, GREEN, BLUE]))
    pv = vp.add_puzzle_volume(viewer, layer)
    table = pv.layer.puzzle_table
    np.testing.assert_allclose(table[pv.dense.lookup(SPARSE)], [RED, GREEN, BLUE])
    assert np.all(table[0] == 0)


def test_colour_change_uploads_only_the_table(shown_viewer, monkeypatch):
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari._private import scene_canvas_of

    viewer = shown_viewer
    data = _boxes(BIG)
    layer = _add(viewer, data)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(BIG, np.array([RED, BLUE, GREEN])))
    canvas_pixels(viewer)
    vis = _vispy_node(viewer, pv.layer)
    parser = scene_canvas_of(viewer).context.shared.parser
    seen = []
    orig = parser.parse

    def spy(commands):
        seen.extend(commands)
        return orig(commands)

    monkeypatch.setattr(parser, "parse", spy)
    resliced = []
    pv.layer.events.set_data.connect(lambda e: resliced.append(1))
    volume_ids = {vis._index_tex.id, vis._block_tex.id, vis._column_tex.id}
    for ids_tex, wts_tex in vis._level_tex:
        volume_ids |= {ids_tex.id, wts_tex.id}

    pv.set_colors(BIG, np.array([GREEN, RED, BLUE]))
    img = canvas_pixels(viewer)
    targets = [c[1] for c in seen if c[0] == "DATA"]
    assert vis._table_tex.id in targets
    assert not volume_ids & set(targets)
    table_bytes = sum(np.asarray(c[3]).nbytes for c in seen if c[0] == "DATA" and c[1] == vis._table_tex.id)
    assert table_bytes == (len(BIG) + 1) * 16  # one RGBA32F texel per segment + background
    assert not resliced  # napari did not re-slice the layer
    assert dominant_mask(img, 1).sum() > 200  # and the new colours are on screen

    # control: replacing the data does re-upload the volume
    seen.clear()
    pv.layer.data = data.copy()
    canvas_pixels(viewer)
    assert vis._index_tex.id in [c[1] for c in seen if c[0] == "DATA"]


# --------------------------------------------------------------------- placement
@pytest.mark.parametrize(
    "placement",
    [
        dict(scale=(1.0, 2.0, 1.5), translate=(5.0, -20.0, 12.0)),
        dict(
            affine=np.array([[1.0, 0, 0, 0], [0, 0.8, -0.6, 10.0], [0, 0.6, 0.8, -5.0], [0, 0, 0, 1]]),
            scale=(1.0, 1.0, 1.2),
        ),
    ],
    ids=["scale-translate", "affine-rotation"],
)
def test_lands_where_napari_puts_the_layer(shown_viewer, placement):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE), **placement)
    viewer.scene.camera.angles = (5.0, 25.0, 80.0)  # oblique: all three axes matter
    ref = _reference(viewer, layer, SPARSE, [RED, BLUE, GREEN])
    camera = (viewer.scene.camera.center, viewer.scene.camera.zoom, viewer.scene.camera.angles)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE, np.array([RED, BLUE, GREEN])))
    viewer.scene.camera.center, viewer.scene.camera.zoom, viewer.scene.camera.angles = camera
    img = canvas_pixels(viewer)
    # the whole silhouette: same place and shape
    want, got = ref[..., :3].max(axis=2) > 30, img[..., :3].max(axis=2) > 30
    assert np.abs(_centroid(want) - _centroid(got)).max() <= 1.5
    assert _iou(want, got) > 0.95
    # each segment (napari outlines its surfaces with dark shading, which moves the
    # occlusion boundaries by a pixel or two)
    for channel in (0, 1, 2):
        want, got = dominant_mask(ref, channel), dominant_mask(img, channel)
        assert want.sum() > 200
        assert np.abs(_centroid(want) - _centroid(got)).max() <= 4.0
        assert _iou(want, got) > 0.85
    # napari's own transform reached our node: same matrix as the hidden layer would get
    np.testing.assert_allclose(pv.layer.affine.affine_matrix, layer.affine.affine_matrix)
    np.testing.assert_allclose(pv.layer.scale, layer.scale)
    np.testing.assert_allclose(pv.layer.translate, layer.translate)


# ----------------------------------------------------------- visibility, opacity
def test_visibility_and_opacity(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE[:1], np.array([RED])))
    full = canvas_pixels(viewer)
    red = dominant_mask(full, 0)
    assert red.sum() > 200
    level_full = np.median(full[red][:, 0].astype(float))
    assert level_full >= 250

    pv.layer.visible = False
    assert canvas_pixels(viewer)[red][:, :3].max() <= 10
    pv.layer.visible = True
    assert dominant_mask(canvas_pixels(viewer), 0).sum() == red.sum()

    pv.layer.opacity = 0.5
    half = canvas_pixels(viewer)
    level_half = np.median(half[red][:, 0].astype(float))
    assert abs(level_half - 0.5 * level_full) <= 6  # blended over the black canvas


def test_blending_mode_reaches_the_node(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    viewer.add_image(np.zeros((24, 40, 48), np.float32))  # so the puzzle layer is not the first visible
    layer = _add(viewer, _boxes(SPARSE))
    pv = vp.add_puzzle_volume(viewer, layer)
    node = _vispy_node(viewer, pv.layer)
    assert type(node).__name__ == "LabelVolume"
    pv.layer.blending = "additive"
    assert node._vshare.gl_state["blend_func"] == ("src_alpha", "dst_alpha", "one", "one")
    assert node._vshare.gl_state["depth_test"] is False
    pv.layer.blending = "opaque"
    assert node._vshare.gl_state["blend"] is False


# ------------------------------------------------------------------------- 2D
def test_2d_slice_shows_the_same_colours(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = _boxes(BIG)
    layer = _add(viewer, data)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(BIG[:2], np.array([RED, BLUE])))
    # colours set in 3D reach the 2D slice when the view switches
    pv.set_colors(BIG, np.array([BLUE, RED, GREEN]))
    viewer.dims.ndisplay = 2
    viewer.dims.set_point(0, 10)  # z = 10 cuts all three boxes
    img = canvas_pixels(viewer)
    blue, red, green = dominant_mask(img, 2), dominant_mask(img, 0), dominant_mask(img, 1)
    assert blue.sum() > 200 and red.sum() > 200 and green.sum() > 200
    # areas in the slice are proportional to the boxes' (y, x) cross sections
    areas = np.array([14 * 16, 14 * 16, 20 * 16], float)
    got = np.array([blue.sum(), red.sum(), green.sum()], float)
    np.testing.assert_allclose(got / got.sum(), areas / areas.sum(), atol=0.02)
    # a colour change in 2D goes to the slice at once; unlisted is transparent
    pv.set_colors(BIG[:1], np.array([GREEN]))
    img = canvas_pixels(viewer)
    assert dominant_mask(img, 1).sum() == pytest.approx(blue.sum(), rel=0.05)
    assert dominant_mask(img, 0).sum() == 0 and dominant_mask(img, 2).sum() == 0
    # and back in 3D the custom node shows the latest colours
    viewer.dims.ndisplay = 3
    img = canvas_pixels(viewer)
    assert type(_vispy_node(viewer, pv.layer)).__name__ == "LabelVolume"
    assert dominant_mask(img, 1).sum() > 200 and dominant_mask(img, 0).sum() == 0


# --------------------------------------------------------------- mode and level
def test_mode_and_level(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    faint = np.array([[1.0, 0, 0, 0.02]])
    pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE[:1], faint))
    node = _vispy_node(viewer, pv.layer)
    red = dominant_mask(_reference(viewer, pv.layer, SPARSE[:1], [RED]), 0)
    translucent = np.median(canvas_pixels(viewer)[red][:, 0].astype(float))
    assert 20 < translucent < 200  # ~10-16 voxels of 2 % opacity each
    pv.mode = "first_hit"
    assert node.mode == "first_hit" and pv.layer.puzzle_mode == "first_hit"
    first_hit = np.median(canvas_pixels(viewer)[red][:, 0].astype(float))
    assert first_hit > translucent + 40  # the first hit is drawn opaque (shaded)
    pv.level = 1
    assert node.level == 1
    pv.level = None
    assert node.level is None
    with pytest.raises(ValueError, match="mode"):
        pv.mode = "mip"
    with pytest.raises(ValueError, match="level"):
        pv.level = -1


def test_opacity_unit_sets_the_reference_thickness(shown_viewer):
    """The unit reaches the node as thicknesses per voxel from the layer's scale, follows a
    scale change, and a thicker reference makes the same 2 % segment fainter on screen."""
    import napari_volume_puzzle as vp
    from napari_volume_puzzle.render._limits import VOLUME_THICKNESS

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    faint = np.array([[1.0, 0, 0, 0.02]])
    pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE[:1], faint))
    node = _vispy_node(viewer, pv.layer)
    red = dominant_mask(_reference(viewer, pv.layer, SPARSE[:1], [RED]), 0)
    assert pv.opacity_unit == "voxel" and node.length_scale == (1.0, 1.0, 1.0)
    per_voxel = np.median(canvas_pixels(viewer)[red][:, 0].astype(float))
    pv.opacity_unit = 4.0  # four voxels thick (scale 1)
    assert node.length_scale == (0.25, 0.25, 0.25)
    thick = np.median(canvas_pixels(viewer)[red][:, 0].astype(float))
    assert thick < per_voxel - 10
    pv.layer.scale = (2.0, 1.0, 1.0)  # anisotropic voxels: z voxels span two units
    assert node.length_scale == (0.5, 0.25, 0.25)
    pv.opacity_unit = "volume"
    extent = max(n * sc for n, sc in zip(pv.layer.data.shape, (2.0, 1.0, 1.0), strict=True))
    expected = tuple(sc / (VOLUME_THICKNESS * extent) for sc in (2.0, 1.0, 1.0))
    np.testing.assert_allclose(node.length_scale, expected)
    for bad in ("metre", 0.0, -1.0, float("inf"), True):
        with pytest.raises(ValueError, match="opacity_unit"):
            pv.opacity_unit = bad
    pv.remove()


def test_shading_and_outline_reach_the_node(shown_viewer):
    """shading / outline go from add_puzzle_volume and the handle to the layer and the node,
    and change the picture (boundary shading dims the box's rim, not its middle)."""
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    colors = (SPARSE[:1], np.array([[1.0, 0, 0, 0.3]]))
    pv = vp.add_puzzle_volume(viewer, layer, colors=colors, shading="boundary", outline=True)
    node = _vispy_node(viewer, pv.layer)
    assert (pv.shading, pv.outline) == ("boundary", True)
    assert (pv.layer.puzzle_shading, pv.layer.puzzle_outline) == ("boundary", True)
    assert (node.shading, node.outline) == ("boundary", True)
    red = dominant_mask(_reference(viewer, pv.layer, SPARSE[:1], [RED]), 0)
    shaded = canvas_pixels(viewer)[red][:, 0].astype(float)
    pv.shading, pv.outline = "none", False
    assert (node.shading, node.outline) == ("none", False)
    flat = canvas_pixels(viewer)[red][:, 0].astype(float)
    assert (shaded < flat - 5).any()  # the rim got darker
    assert shaded.max() <= flat.max() + 2
    pv.layer.puzzle_shading = "boundary"
    assert node.shading == "boundary"
    again = vp.add_puzzle_volume(viewer, layer, shading="none", outline=True)
    assert again is pv and (node.shading, node.outline) == ("none", True)
    with pytest.raises(ValueError, match="shading"):
        pv.shading = "phong"
    with pytest.raises(ValueError, match="outline"):
        pv.outline = 1
    with pytest.raises(ValueError, match="puzzle_shading"):
        pv.layer.puzzle_shading = "flat"
    pv.remove()


# ------------------------------------------------------------------ sync, remove
def test_paint_and_data_replacement_rebuild(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(np.array([SPARSE[0], 99]), np.array([RED, GREEN])))
    assert 99 not in pv.dense.ids
    assert dominant_mask(canvas_pixels(viewer), 1).sum() == 0
    # paint label 99 over the third box (napari's API, one undoable step)
    idx = np.nonzero(data == SPARSE[2])
    pv.layer.data_setitem(idx, 99)
    img = canvas_pixels(viewer)
    assert 99 in pv.dense.ids and SPARSE[2] not in pv.dense.ids
    assert dominant_mask(img, 1).sum() > 200  # the colour waiting for id 99 shows
    pv.layer.undo()
    img = canvas_pixels(viewer)
    assert 99 not in pv.dense.ids and dominant_mask(img, 1).sum() == 0
    # replacing the data: a new array with new ids
    new = np.zeros_like(data)
    new[5:15, 5:30, 5:40] = 99
    pv.layer.data = new
    img = canvas_pixels(viewer)
    assert list(pv.dense.ids) == [99]
    assert dominant_mask(img, 1).sum() > 200 and dominant_mask(img, 0).sum() == 0


def test_painting_the_users_layer_is_followed(shown_viewer, qtbot):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(np.array([SPARSE[0], 99]), np.array([RED, GREEN])))
    assert dominant_mask(canvas_pixels(viewer), 1).sum() == 0
    idx = np.nonzero(data == SPARSE[2])
    layer.data_setitem(idx, 99)  # on the hidden source layer, not the puzzle layer
    qtbot.wait(50)  # the rebuild is scheduled for after the write
    img = canvas_pixels(viewer)
    assert 99 in pv.dense.ids and SPARSE[2] not in pv.dense.ids
    assert dominant_mask(img, 1).sum() > 200
    # napari emits nothing when a hidden layer undoes: rebuild() is the documented way
    layer.undo()
    pv.rebuild()
    img = canvas_pixels(viewer)
    assert 99 not in pv.dense.ids and dominant_mask(img, 1).sum() == 0


def test_edits_of_a_big_volume_rebuild_in_the_background(shown_viewer, qtbot, monkeypatch):
    """Above BACKGROUND_VOXELS an edit is rebuilt in a worker: the last build draws until
    the new one is ready; edits made meanwhile are rebuilt once more, ending on the data
    as it is (the dense index equals a fresh one, the picture shows the last paint)."""
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari import puzzle_layer as pl
    from napari_volume_puzzle.render.mixture import dense_index

    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(np.array([SPARSE[0], 99, 98]), np.array([RED, GREEN, BLUE])))
    qtbot.waitUntil(lambda: pv.layer.puzzle_levels_ready, timeout=10000)
    monkeypatch.setattr(pl, "BACKGROUND_VOXELS", 0)
    started = []
    real = pl.prepare_puzzle_volume
    monkeypatch.setattr(pl, "prepare_puzzle_volume", lambda *a, **k: started.append(1) or real(*a, **k))
    before = pv.dense
    pv.layer.data_setitem(np.nonzero(data == SPARSE[2]), 99)
    canvas_pixels(viewer)  # a frame while the worker runs: the last build draws
    pv.layer.data_setitem(np.nonzero(data == SPARSE[1]), 98)  # another edit meanwhile
    qtbot.waitUntil(lambda: not pv.layer._pz_rebuilding and 98 in pv.dense.ids, timeout=20000)
    assert pv.dense is not before and 1 <= len(started) <= 2
    fresh = dense_index(pv.layer.data)
    np.testing.assert_array_equal(pv.dense.ids, fresh.ids)
    np.testing.assert_array_equal(pv.dense.index, fresh.index)
    img = canvas_pixels(viewer)
    assert dominant_mask(img, 1).sum() > 200 and dominant_mask(img, 2).sum() > 200


def test_a_second_view_of_one_layer_is_the_first(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data)
    n_layers = len(viewer.layers)
    pv = vp.add_puzzle_volume(viewer, layer)
    again = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE[:1], np.array([RED])), mode="first_hit")
    assert again is pv and again.mode == "first_hit"
    assert len(viewer.layers) == n_layers + 1
    pv.remove()
    again.remove()
    assert layer.visible and len(viewer.layers) == n_layers
    third = vp.add_puzzle_volume(viewer, layer)  # after remove(): a new view
    assert third is not pv and not layer.visible
    third.remove()
    assert layer.visible


def test_shares_data_never_modifies_and_remove_restores(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = _boxes(BIG)
    before = data.copy()
    layer = _add(viewer, data, name="cells")
    other = viewer.add_points(np.zeros((1, 3)))
    viewer.layers.move(viewer.layers.index(other), 0)
    colormap = layer.colormap
    names = [lyr.name for lyr in viewer.layers]
    pv = vp.add_puzzle_volume(viewer, layer, colors=(BIG, np.array([RED, GREEN, BLUE])))
    assert pv.layer.data is data and layer.data is data
    assert np.shares_memory(pv.layer.data, data)
    assert not layer.visible and pv.layer.visible
    assert viewer.layers.index(pv.layer) == viewer.layers.index(layer) + 1
    pv.set_colors(BIG[:1], np.array([RED]))
    pv.mode = "first_hit"
    viewer.dims.ndisplay = 2
    canvas_pixels(viewer)
    viewer.dims.ndisplay = 3
    canvas_pixels(viewer)
    np.testing.assert_array_equal(data, before)

    pv.remove()
    assert [lyr.name for lyr in viewer.layers] == names
    assert layer.visible and layer.colormap is colormap and layer.data is data
    assert viewer.layers.selection.active is layer
    np.testing.assert_array_equal(data, before)
    pv.remove()  # idempotent
    with pytest.raises(ValueError, match="removed"):
        pv.set_colors(BIG, np.ones((3, 4)))
    # napari draws the original again
    img = canvas_pixels(viewer)
    assert img[..., :3].max() > 50


def test_remove_shows_the_kept_slice_unless_edited(shown_viewer, qtbot, monkeypatch):
    """An unedited user layer is shown again from napari's kept slice (no conversion of the
    volume on the main thread) and looks as before; after an edit napari slices it anew."""
    from napari.layers import Labels

    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data, name="cells")
    before = canvas_pixels(viewer)
    assert before[..., :3].max(axis=2).astype(bool).mean() > 0.05
    converted = []
    own = Labels._raw_to_displayed

    def spy(self, raw, data_slice=None):
        if self is layer and data_slice is None:
            converted.append(raw.shape)
        return own(self, raw, data_slice)

    monkeypatch.setattr(Labels, "_raw_to_displayed", spy)
    pv = vp.add_puzzle_volume(viewer, layer)
    canvas_pixels(viewer)
    pv.remove()
    assert layer.visible and converted == []
    np.testing.assert_array_equal(canvas_pixels(viewer), before)

    # a round trip through 2D while hidden: napari may drop its kept slice; either way
    # the layer looks as before
    pv = vp.add_puzzle_volume(viewer, layer)
    canvas_pixels(viewer)
    viewer.dims.ndisplay = 2
    viewer.dims.ndisplay = 3
    canvas_pixels(viewer)
    pv.remove()
    shown = canvas_pixels(viewer)  # (the round trip may leave the canvas another size)
    layer.visible = False
    layer.visible = True  # napari's own refresh: sliced and drawn anew
    np.testing.assert_array_equal(shown, canvas_pixels(viewer))
    converted.clear()

    # an edit through the view: napari's kept slice is converted again where it was
    # painted only, and shows the edit as napari's own full refresh does
    pv = vp.add_puzzle_volume(viewer, layer)
    canvas_pixels(viewer)
    pv.layer.data_setitem(tuple(a.ravel() for a in np.mgrid[0:24, 0:40, 0:4]), 1000)
    pv.remove()
    assert converted == []
    assert layer._data_view[:, :, :4].all()  # the kept slice holds the painted slab
    painted = canvas_pixels(viewer)
    assert not np.array_equal(painted, before)
    layer.visible = False
    layer.visible = True
    assert converted == [data.shape]
    np.testing.assert_array_equal(canvas_pixels(viewer), painted)
    converted.clear()

    # an edit napari reports without its region (undo): sliced anew on remove
    pv = vp.add_puzzle_volume(viewer, layer)
    canvas_pixels(viewer)
    kept = data.copy()
    pv.layer.data_setitem(tuple(a.ravel() for a in np.mgrid[0:24, 0:40, 40:48]), 3)
    pv.layer.undo()
    np.testing.assert_array_equal(data, kept)
    pv.remove()
    assert converted == [data.shape]
    np.testing.assert_array_equal(canvas_pixels(viewer), painted)

    # a paint of the hidden user layer itself (napari patches its kept slice), then its
    # undo (napari refreshes nothing while it is hidden, and tells nobody)
    for undo in (False, True):
        converted.clear()
        pv = vp.add_puzzle_volume(viewer, layer)
        canvas_pixels(viewer)
        layer.data_setitem(tuple(a.ravel() for a in np.mgrid[0:24, 0:40, 20:24]), 70000)
        if undo:
            layer.undo()
        qtbot.wait(50)  # the view rebuilds after an edit of the user's layer
        pv.remove()
        assert converted == ([data.shape] if undo else [])
        shown = canvas_pixels(viewer)
        layer.visible = False
        layer.visible = True
        np.testing.assert_array_equal(shown, canvas_pixels(viewer))
    converted.clear()

    # a colormap change of the hidden layer: sliced anew too
    pv = vp.add_puzzle_volume(viewer, layer)
    canvas_pixels(viewer)
    from napari.utils.colormaps import DirectLabelColormap

    layer.colormap = DirectLabelColormap(color_dict={None: (0, 0, 0, 0), 1000: RED})
    pv.remove()
    assert converted == [data.shape]


def test_source_data_replacement_follows(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    pv = vp.add_puzzle_volume(viewer, layer)
    new = _boxes(BIG)
    layer.data = new
    assert pv.layer.data is new
    canvas_pixels(viewer)
    np.testing.assert_array_equal(pv.dense.ids, np.sort(BIG))


# ----------------------------------------------------------------------- fallback
@pytest.mark.parametrize("shape", [(40, 48), (2, 12, 16, 20)], ids=["2d", "4d"])
def test_fallback_colours_a_plain_labels_layer(shown_viewer, caplog, shape):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = np.zeros(shape, np.uint64)
    data[..., 2:10, 3:12] = BIG[0]
    data[..., 12:20, 3:12] = BIG[1]
    layer = viewer.add_labels(data, opacity=1.0)
    colormap = layer.colormap
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle"):
        pv = vp.add_puzzle_volume(viewer, layer, colors=(BIG[:2], np.array([RED, BLUE])))
    assert pv.layer is layer and pv.fallback_reason and f"{len(shape)}D" in pv.fallback_reason
    assert any("custom visual not used" in r.getMessage() for r in caplog.records)
    np.testing.assert_allclose(layer.colormap.map(BIG[:2]), [RED, BLUE], atol=1e-6)
    img = canvas_pixels(viewer)
    assert dominant_mask(img, 0).sum() > 100 and dominant_mask(img, 2).sum() > 100
    pv.set_colors(BIG[:1], np.array([GREEN]))
    np.testing.assert_allclose(layer.colormap.map(BIG[:1]), [GREEN], atol=1e-6)
    assert layer.colormap.map(BIG[1:2])[0, 3] == 0
    pv.remove()
    assert layer.colormap is colormap and len(viewer.layers) == 1


def test_fallback_when_private_registration_fails(shown_viewer, caplog, monkeypatch):
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari import _private

    def broken(*args, **kwargs):
        raise _private.PrivateAPIError("layer_to_visual is gone")

    monkeypatch.setattr(_private, "register_layer_visual", broken)
    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle"):
        pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE[:1], np.array([RED])))
    assert pv.layer is layer and "private" in pv.fallback_reason
    assert any("private" in r.getMessage() for r in caplog.records)
    assert dominant_mask(canvas_pixels(viewer), 0).sum() > 200


def test_bad_arguments(shown_viewer):
    from napari.layers import Labels

    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    with pytest.raises(ValueError, match="labels_layer"):
        vp.add_puzzle_volume(viewer, viewer.add_points(np.zeros((1, 3))))
    with pytest.raises(ValueError, match="labels_layer"):
        vp.add_puzzle_volume(viewer, Labels(np.zeros((4, 4, 4), np.uint8)))
    with pytest.raises(ValueError, match="mode"):
        vp.add_puzzle_volume(viewer, layer, mode="mip")
    with pytest.raises(ValueError, match="level"):
        vp.add_puzzle_volume(viewer, layer, level=1.5)
    with pytest.raises(ValueError, match="colors"):
        vp.add_puzzle_volume(viewer, layer, colors="red")
    assert len(viewer.layers) == 2  # nothing was added by the failed calls
    pv = vp.add_puzzle_volume(viewer, layer)
    with pytest.raises(ValueError, match="rgba"):
        pv.set_colors(SPARSE, np.ones((2, 4)))
    with pytest.raises(ValueError, match="segment_ids"):
        pv.set_colors(np.array([1.5, 2.0]), np.ones((2, 4)))
    with pytest.raises(ValueError, match="rgba"):
        pv.set_colors(SPARSE[:1], np.array([[np.nan, 0, 0, 1]]))
    with pytest.raises(ValueError, match="already"):
        vp.add_puzzle_volume(viewer, pv.layer)


def test_deleting_the_puzzle_layer_restores_the_original(shown_viewer):
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    pv = vp.add_puzzle_volume(viewer, layer)
    assert not layer.visible
    viewer.layers.remove(pv.layer)
    assert layer.visible and list(viewer.layers) == [layer]
    pv.remove()  # nothing left to do
    assert list(viewer.layers) == [layer]


def test_big_volume_builds_the_pyramid_in_the_background(shown_viewer, qtbot, monkeypatch):
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari import puzzle_layer
    from napari_volume_puzzle.render.mixture import build_mixture_pyramid

    monkeypatch.setattr(puzzle_layer, "BACKGROUND_VOXELS", 1)
    uploaded = []
    set_data = vp.render.visual.LabelVolumeVisual.set_data

    def spy(self, index, levels=None, *args, **kwargs):
        uploaded.append(levels)
        return set_data(self, index, levels, *args, **kwargs)

    monkeypatch.setattr(vp.render.visual.LabelVolumeVisual, "set_data", spy)
    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE, np.array([RED, GREEN, BLUE])))
    assert not pv.layer.puzzle_levels_ready  # the worker's result arrives through the event loop
    assert dominant_mask(canvas_pixels(viewer), 0).sum() > 200  # level 0 meanwhile
    qtbot.waitUntil(lambda: pv.layer.puzzle_levels_ready, timeout=20000)
    canvas_pixels(viewer)
    node = _vispy_node(viewer, pv.layer)
    want = build_mixture_pyramid(data)
    assert node.n_levels == min(3, len(want.levels)) > 0
    # the node got the levels; the layer kept no CPU copy of them nor of the index
    assert pv.layer._pz_levels is None and pv.layer._pz_dense is None
    np.testing.assert_array_equal(pv.layer.puzzle_dense.index, want.dense.index)  # computed again
    for got, ref in zip(uploaded[-1], want.levels):
        np.testing.assert_array_equal(got.ids, ref.ids)
        np.testing.assert_array_equal(got.weights, ref.weights)


def test_fallback_for_too_many_segments(shown_viewer, caplog, monkeypatch):
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari import puzzle_layer

    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data)
    monkeypatch.setattr(puzzle_layer, "MAX_DENSE_ID", 2)  # stands for 2**24 - 1
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle"):
        pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE, np.array([RED, GREEN, BLUE])))
    assert pv.layer is layer and "3 segments" in pv.fallback_reason
    np.testing.assert_allclose(layer.colormap.map(SPARSE.astype(np.uint64)), [RED, GREEN, BLUE], atol=1e-6)


@pytest.mark.parametrize("budget", [None, "level 1"], ids=["level-0-fits", "level-0-over-budget"])
def test_a_multiscale_layer_is_drawn_from_its_finest_level_that_fits(shown_viewer, qtbot, budget):
    """Its own levels, not a fallback: level 0 when it fits; over the texture budget, the
    finest that fits, placed and coloured as napari's own 3D view of that level draws it."""
    from napari.utils.notifications import notification_manager

    import napari_volume_puzzle as vp
    from napari_volume_puzzle.render import gpu
    from napari_volume_puzzle.render.mixture import dense_index, mode_downsample

    viewer = shown_viewer
    data = np.repeat(np.repeat(np.repeat(_boxes(SPARSE), 2, 0), 2, 1), 2, 2)  # (48, 80, 96)
    levels = [data, mode_downsample(data, 2), mode_downsample(data, 4)]
    multi = _add(viewer, levels, scale=(2.0, 1.0, 1.0), multiscale=True)
    want_level = 0
    if budget is not None:  # level 1's textures fit exactly, level 0's do not
        gpu.set_texture_budget(gpu.volume_textures(levels[1].shape).total_bytes)
        want_level = 1
    colours = np.array([RED, GREEN, BLUE])
    try:
        start = len(notification_manager.records)
        pv = vp.add_puzzle_volume(viewer, multi, colors=(SPARSE, colours))
        pending = vp.add_puzzle_volume_async(
            viewer, viewer.add_labels(levels, multiscale=True, visible=False), colors=(SPARSE, colours)
        )
        qtbot.waitUntil(lambda: not pending.pending, timeout=20000)
    finally:
        gpu.set_texture_budget(None)
    assert pv.fallback_reason is None and pv.layer is not multi
    assert pv.layer.data is levels[want_level] and pv.layer.puzzle_reduction[0] == 1
    assert (
        pending.handle.fallback_reason is None
        and pending.handle.layer.data is pending.handle.source_layer.data[want_level]
    )
    np.testing.assert_array_equal(pv.dense.index, dense_index(levels[want_level]).index)
    np.testing.assert_allclose(pv.layer.scale, np.array([2.0, 1.0, 1.0]) * 2**want_level)
    notices = [str(n.message) for n in notification_manager.records[start:]]
    told = [m for m in notices if "is multiscale: the 3D view draws its level 1" in m]
    assert len(told) == (2 if budget else 0), notices  # once per view
    assert not budget or "exceed the budget" in told[0]
    viewer.layers.remove(pending.handle.layer)
    img = canvas_pixels(viewer)
    assert _vispy_node(viewer, pv.layer).__class__.__name__ == "LabelVolume"
    # napari's own 3D view of the multiscale layer draws its coarsest level: compare with
    # it drawing the level we draw, as a single-scale layer at napari's place for it
    pv.layer.visible = False
    ref = viewer.add_labels(levels[want_level], scale=multi.scale * 2**want_level, opacity=1.0)
    ref.rendering = "translucent"
    ref_img = _reference(viewer, ref, SPARSE, colours)
    for k in range(3):  # red, green, blue
        ours, theirs = dominant_mask(img, k), dominant_mask(ref_img, k)
        assert theirs.sum() > 200 and _iou(ours, theirs) > 0.9, (k, _iou(ours, theirs))
    viewer.layers.remove(ref)
    pv.remove()
    assert multi.visible and pv.layer not in viewer.layers


def test_colour_table_against_brute_force_without_a_window():
    """Headless (a ViewerModel): the table over dense ids, by a dict of the exact ids."""
    from napari.components import ViewerModel

    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari.puzzle_layer import PuzzleLabels
    from napari_volume_puzzle.render.mixture import dense_index

    rng = np.random.default_rng(3)
    pool = np.array([5, 2**53 + 1, 2**53 + 2, 2**63 + 9, 2**64 - 1, 70000], np.uint64)
    data = np.concatenate([np.zeros(1, np.uint64), pool])[rng.integers(0, 7, size=(6, 7, 8))]
    data.flat[: pool.size] = pool  # every id present
    viewer = ViewerModel()
    layer = viewer.add_labels(data)
    viewer.dims.ndisplay = 3
    pv = vp.add_puzzle_volume(viewer, layer)
    np.testing.assert_array_equal(pv.dense.ids, np.sort(pool))
    ids = np.array([2**53 + 2, 7, 2**64 - 1, 5, 2**53 + 2], np.uint64)  # 7 absent, one repeated
    rgba = rng.uniform(0, 1, (5, 4)).astype(np.float32)
    given = rgba.copy()
    pv.set_colors(ids, rgba)
    np.testing.assert_array_equal(rgba, given)  # the caller's array untouched
    want = {}
    for i, c in zip(ids.tolist(), rgba):
        want[i] = c  # later entries win
    table = pv.layer.puzzle_table
    for k, label in enumerate(pv.dense.ids.tolist(), start=1):
        np.testing.assert_array_equal(table[k], want.get(label, np.zeros(4, np.float32)))
    assert np.all(table[0] == 0)
    # signed ids work too (negative ones are ignored)
    pv.set_colors(np.array([-5, 5], np.int64), np.array([[1, 1, 1, 1], [0.5, 0, 0, 1]]))
    np.testing.assert_array_equal(pv.layer.puzzle_table[pv.dense.lookup(np.array([5]))[0]], [0.5, 0, 0, 1])
    assert np.count_nonzero(pv.layer.puzzle_table[:, 3]) == 1
    # a prebuilt dense index must belong to the data
    with pytest.raises(ValueError, match="puzzle_pyramid"):
        PuzzleLabels(data, puzzle_pyramid=dense_index(data[:3]))
    pv.remove()
    assert list(viewer.layers) == [layer] and layer.visible


def test_forced_level_blends_a_checkerboard(shown_viewer):
    """Level 0 shows single voxels; a forced coarse level shows their mixture."""
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    z, y, x = np.indices((32, 32, 32))  # 32^3: one coarse level by default
    data = ((x + y + z) % 2 + 1).astype(np.uint16)  # ids 1 and 2 alternate voxel by voxel
    layer = _add(viewer, data)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(np.array([1, 2]), np.array([RED, BLUE])))

    def mixed_fraction():
        rgb = canvas_pixels(viewer)[..., :3].astype(int)
        drawn = rgb.max(axis=2) > 60
        both = (rgb[..., 0] > 60) & (rgb[..., 2] > 60)
        return both[drawn].mean(), drawn.sum()

    fine, n_fine = mixed_fraction()
    pv.level = 1
    coarse, n_coarse = mixed_fraction()
    assert n_fine > 1000 and abs(n_coarse - n_fine) < 0.1 * n_fine
    assert fine < 0.15  # voxels are ~15 px wide: only their edges mix
    assert coarse > 0.8  # every coarse voxel is half red, half blue
    pv.level = None
    assert mixed_fraction()[0] < 0.15


# ------------------------------------------------------------- asynchronous attach
def _wait_pending(qtbot, pending):
    qtbot.waitUntil(lambda: not pending.pending, timeout=30000)


def test_async_attach_gives_the_sync_node(shown_viewer, qtbot):
    """Prepared in a worker, the node holds what the synchronous path gives it: the same
    dense index, colour table, levels and pixels; the user's layer shows until then."""
    from napari_volume_puzzle._napari import puzzle_layer as pl

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    colors = (SPARSE, np.array([RED, BLUE, GREEN], np.float32))
    sync = pl.add_puzzle_volume(viewer, layer, colors=colors)
    sync_pixels = canvas_pixels(viewer)
    sync_node = _vispy_node(viewer, sync.layer)
    sync_dense, sync_table, sync_levels = sync.dense, sync.layer.puzzle_table.copy(), sync_node.n_levels
    sync.remove()
    got = []
    pending = pl.add_puzzle_volume_async(viewer, layer, colors=colors, done=got.append)
    assert pending.pending and layer.visible and [ly.name for ly in viewer.layers] == [layer.name]
    _wait_pending(qtbot, pending)
    assert got == [pending.handle] and pending.error is None
    handle = pending.handle
    assert not layer.visible and handle.layer in viewer.layers
    np.testing.assert_array_equal(handle.dense.index, sync_dense.index)
    np.testing.assert_array_equal(handle.dense.ids, sync_dense.ids)
    np.testing.assert_array_equal(handle.layer.puzzle_table, sync_table)
    node = _vispy_node(viewer, handle.layer)
    assert node.n_levels == sync_levels
    np.testing.assert_array_equal(canvas_pixels(viewer), sync_pixels)
    handle.remove()
    assert layer.visible and len(viewer.layers) == 1


def test_block_data_of_the_colours_is_made_in_the_worker(shown_viewer, qtbot, monkeypatch):
    """The async attach and the background rebuild after a paint make the colour table and
    the node's block data (visibility, runs, columns, faint context) in the worker: the
    main thread only uploads them, and the picture is the synchronous path's."""
    import threading

    from napari_volume_puzzle._napari import puzzle_layer as pl
    from napari_volume_puzzle.render import _textures as tx

    monkeypatch.setattr(pl, "BACKGROUND_VOXELS", 1)
    on_main = []
    kernels = {name: getattr(tx, name) for name in ("block_visibility", "block_run_levels", "block_context")}

    def spy(name):
        def call(*args, **kwargs):
            on_main.append((name, threading.current_thread() is threading.main_thread()))
            return kernels[name](*args, **kwargs)

        return call

    for name in kernels:
        monkeypatch.setattr(tx, name, spy(name))
    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data)
    colors = (SPARSE, np.array([RED, (0.0, 1.0, 0.0, 0.03), BLUE], np.float32))  # one faint
    sync = pl.add_puzzle_volume(viewer, layer, colors=colors)
    qtbot.waitUntil(lambda: sync.layer.puzzle_levels_ready, timeout=20000)
    sync_pixels = canvas_pixels(viewer)
    sync.remove()
    on_main.clear()
    pending = pl.add_puzzle_volume_async(viewer, layer, colors=colors)
    _wait_pending(qtbot, pending)
    np.testing.assert_array_equal(canvas_pixels(viewer), sync_pixels)
    assert {name for name, _ in on_main} == set(kernels)
    assert not [name for name, main in on_main if main]  # none in the main thread
    # a paint: the rebuild makes them with the geometry, in the worker
    handle = pending.handle
    on_main.clear()
    handle.layer.data_setitem(tuple(a.ravel() for a in np.mgrid[0:2, 0:2, 0:2]), 70000)
    qtbot.waitUntil(lambda: not handle.layer._pz_rebuilding and not handle.layer._pz_stale, timeout=20000)
    canvas_pixels(viewer)
    assert on_main and not [name for name, main in on_main if main]
    # new colours: computed in the main thread (no worker involved)
    on_main.clear()
    handle.set_colors(SPARSE, np.array([BLUE, RED, GREEN], np.float32))
    canvas_pixels(viewer)
    assert on_main and all(main for _, main in on_main)


def test_context_alpha_reaches_the_node(shown_viewer):
    """Faint context is on by default for a highlight and the view's setting turns it off."""
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    faint = (0.0, 1.0, 0.0, 0.02)
    pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE, np.array([RED, faint, faint], np.float32)))
    canvas_pixels(viewer)
    node = _vispy_node(viewer, pv.layer)
    assert pv.context_alpha == node.context_alpha == 0.05 and node._shader_key[5]
    pv.context_alpha = 0.0
    canvas_pixels(viewer)
    assert pv.layer.puzzle_context_alpha == node.context_alpha == 0.0 and not node._shader_key[5]
    with pytest.raises(ValueError, match="context_alpha"):
        pv.context_alpha = -1


def test_prepared_geometry_is_what_set_data_packs():
    from napari_volume_puzzle.render import _textures as tx
    from napari_volume_puzzle.render.mixture import dense_index
    from napari_volume_puzzle.render.visual import prepare_geometry

    index = dense_index(_boxes(SPARSE)).index
    prepared = prepare_geometry(index)
    assert prepared.index is index and prepared.n_ids == int(index.max())
    np.testing.assert_array_equal(tx.unpack_ids(prepared.packed), index)
    blocks = tx.block_segments(index)
    np.testing.assert_array_equal(prepared.blocks.uniform, blocks.uniform)
    np.testing.assert_array_equal(prepared.blocks.ids, blocks.ids)
    np.testing.assert_array_equal(prepared.block_rgb, tx.pack_rgb8(blocks.uniform))


def test_prepared_levels_are_packed_once_and_only_for_their_arrays(monkeypatch):
    """Levels packed in prepare_geometry (a worker) are what set_data would pack; set_data
    takes them for levels holding the very same arrays, and packs other levels itself."""
    from napari_volume_puzzle.render import _textures as tx
    from napari_volume_puzzle.render import visual
    from napari_volume_puzzle.render.mixture import build_mixture_pyramid, dense_index

    dense = dense_index(_boxes(SPARSE))
    levels = list(build_mixture_pyramid(dense).levels)
    prepared = visual.prepare_geometry(dense.index, levels)
    assert len(prepared.packed_levels) == len(levels) == len(prepared.level_ids)
    for pl, lv in zip(prepared.packed_levels, levels, strict=True):
        own = tx.pack_level(lv.ids, lv.weights, lv.factor)
        np.testing.assert_array_equal(pl.ids, own.ids)
        np.testing.assert_array_equal(pl.weights, own.weights)
    again = visual.prepare_geometry(dense.index, levels)
    calls, checks = [], []
    real, real_check = tx.pack_level, tx.check_levels
    monkeypatch.setattr(tx, "pack_level", lambda *a: calls.append(a[2]) or real(*a))
    monkeypatch.setattr(tx, "check_levels", lambda *a: checks.append(1) or real_check(*a))
    table = np.ones((dense.n + 1, 4), np.float32)
    node = visual.LabelVolumeVisual(dense.index, table, levels, prepared=prepared)
    assert calls == [] and checks == [] and node.n_levels == len(levels)  # nothing packed or checked again
    copies = [(lv.ids.copy(), lv.weights, lv.factor) for lv in levels]
    node.set_data(dense.index, levels=copies, prepared=again)
    assert calls == [lv.factor for lv in levels] and checks == [1]  # other arrays: checked, packed anew


@pytest.mark.parametrize("how", ["cancel", "remove the layer", "new data"])
def test_async_attach_dropped_leaves_the_viewer_unchanged(shown_viewer, qtbot, how):
    from napari_volume_puzzle._napari import puzzle_layer as pl

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    before = [ly.name for ly in viewer.layers]
    got = []
    pending = pl.add_puzzle_volume_async(viewer, layer, done=got.append)
    if how == "cancel":
        pending.cancel()
    elif how == "remove the layer":
        viewer.layers.remove(layer)
        before = []
    else:
        layer.data = _boxes(SPARSE) + 1
    _wait_pending(qtbot, pending)
    worker = pending.worker
    qtbot.waitUntil(lambda: worker is None or not worker.is_running, timeout=30000)
    qtbot.wait(50)  # a result that still arrives is dropped
    assert got == [] and pending.handle is None
    assert [ly.name for ly in viewer.layers] == before
    if how != "remove the layer":
        assert layer.visible and not any(isinstance(ly, pl.PuzzleLabels) for ly in viewer.layers)


def test_async_attach_error_is_notified_and_the_layer_kept(shown_viewer, qtbot, monkeypatch):
    from napari.utils.notifications import notification_manager

    from napari_volume_puzzle._napari import puzzle_layer as pl

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))

    def broken(*args, **kwargs):
        raise ValueError("no index for you")

    monkeypatch.setattr(pl, "dense_level0", broken)
    seen = []
    notification_manager.notification_ready.connect(seen.append)
    try:
        failed = []
        pending = pl.add_puzzle_volume_async(viewer, layer, failed=failed.append)
        _wait_pending(qtbot, pending)
    finally:
        notification_manager.notification_ready.disconnect(seen.append)
    assert pending.handle is None and isinstance(pending.error, ValueError) and failed == [pending.error]
    assert any("no index for you" in str(n.message) for n in seen)
    assert layer.visible and [ly.name for ly in viewer.layers] == [layer.name]


def test_napari_builds_no_3d_texture_while_the_custom_node_draws(shown_viewer):
    """napari's own 3D texture of the puzzle layer is a lazy placeholder; 2D is napari's."""
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    data = _boxes(SPARSE)
    layer = _add(viewer, data)
    pv = vp.add_puzzle_volume(viewer, layer)
    assert pv.layer._custom_3d_placeholder and not pv.layer._data_view.any()
    viewer.dims.ndisplay = 2
    assert not pv.layer._custom_3d_placeholder and pv.layer._data_view.any()
    viewer.dims.ndisplay = 3
    assert pv.layer._custom_3d_placeholder
    pv.layer._pz_gl_failed = pv.layer._pz_disabled = "test"
    pv.layer._custom_3d_real_texture()  # the custom node is given up: napari's texture is real
    assert not pv.layer._custom_3d_placeholder and pv.layer._data_view.any()
    pv.remove()


def test_the_hidden_source_layer_gives_its_3d_texture_back(shown_viewer):
    """Attached in 3D, the user's hidden layer holds no volume texture (one voxel);
    ``remove()`` shows it again, napari uploads its texture anew and draws it as before."""
    import napari_volume_puzzle as vp

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    before = canvas_pixels(viewer)
    node = _vispy_node(viewer, layer)
    assert tuple(node._texture.shape[:3]) == layer.data.shape
    pv = vp.add_puzzle_volume(viewer, layer)
    assert not layer.visible and tuple(node._texture.shape[:3]) == (1, 1, 1)
    pv.remove()
    assert layer.visible
    assert tuple(_vispy_node(viewer, layer)._texture.shape[:3]) == layer.data.shape
    np.testing.assert_array_equal(canvas_pixels(viewer), before)


def test_layer_controls_are_the_ones_that_act(shown_viewer):
    """napari's layer panel shows the view's own settings for a puzzle layer in 3D (its
    rendering and iso-gradient rows, which do not reach the custom node, are hidden; the
    canvas keeps its size), both ways: a choice there changes the node and its picture, a
    change from a script shows."""
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari._private import layer_controls_of

    viewer = shown_viewer
    layer = _add(viewer, _boxes(SPARSE))
    size = canvas_pixels(viewer).shape
    pv = vp.add_puzzle_volume(viewer, layer, colors=(SPARSE, np.array([RED, GREEN, BLUE]) * [1, 1, 1, 0.3]))
    controls = layer_controls_of(viewer, pv.layer)
    assert type(controls).__name__ == "QtPuzzleLabelsControls"
    assert controls.puzzle_render_combo.isVisible() and not controls._render_control.render_combobox.isVisible()
    node = _vispy_node(viewer, pv.layer)
    before = canvas_pixels(viewer)
    assert before.shape == size  # the panel did not grow
    controls.puzzle_render_combo.setCurrentText("first hit")
    assert pv.layer.puzzle_mode == "first_hit" and node.mode == "first_hit"
    assert np.abs(canvas_pixels(viewer).astype(int) - before.astype(int)).max() > 50  # the picture changed
    controls.puzzle_render_combo.setCurrentText("translucent shaded")
    controls.puzzle_level_combo.setCurrentText("1")
    controls.puzzle_unit_combo.setCurrentText("volume")
    canvas_pixels(viewer)
    assert (node.mode, node.shading, node.level) == ("translucent", "boundary", 1)
    assert pv.layer.puzzle_opacity_unit == "volume" and node.length_scale == pv.layer._pz_length_scale()
    # from a script: the rows follow
    pv.layer.puzzle_mode = "first_hit"
    pv.layer.puzzle_level = None
    pv.layer.puzzle_opacity_unit = 4.0
    assert controls.puzzle_render_combo.currentText() == "first hit"
    assert controls.puzzle_level_combo.currentText() == "auto"
    assert controls.puzzle_unit_combo.currentText() == "4"
    # in 2D napari's own rows, not the view's
    viewer.dims.ndisplay = 2
    assert not controls.puzzle_render_combo.isVisible()
    viewer.dims.ndisplay = 3
    assert controls.puzzle_render_combo.isVisible()
