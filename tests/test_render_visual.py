"""The label-volume visual renders real pixels that match the CPU reference.

GL tests: they need an X display (Xvfb); without one they fail, never skip.
The canvas is set up with an explicit orthographic mapping (no camera), so the
pixel <-> voxel correspondence is known exactly: ``s`` pixels per voxel, a margin
of ``m`` pixels, rays along one array axis.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from napari_volume_puzzle.render import _textures as tx
from napari_volume_puzzle.render.reference import AMBIENT, DIFFUSE, raycast_reference

pytestmark = pytest.mark.gl

TOL = 2.0 / 255.0  # mean absolute difference per channel


# --------------------------------------------------------------------------- GL setup
@pytest.fixture(scope="module")
def gl_app():
    if not os.environ.get("DISPLAY"):
        pytest.fail("GL test needs an X display (run under xvfb-run)", pytrace=False)
    from vispy import app

    app.use_app("pyqt6")
    return app


@pytest.fixture(scope="module")
def canvas_factory(gl_app):
    """One shown canvas, reused: each call resizes it and empties its scene."""
    from vispy import scene

    canvas = scene.SceneCanvas(size=(128, 128), show=True, bgcolor=(0, 0, 0, 0), keys=None)

    def make(size):
        for child in list(canvas.scene.children):
            child.parent = None
        canvas.size = size
        return canvas

    yield make
    canvas.close()


@pytest.fixture(scope="module")
def view_canvas(gl_app):
    """One shown canvas with a view, reused: each call sets the camera, empties the view."""
    from vispy import scene
    from vispy.scene.visuals import VisualNode

    canvas = scene.SceneCanvas(size=(96, 96), show=True, bgcolor=(0, 0, 0, 0), keys=None)
    view = canvas.central_widget.add_view()

    def make(size, camera):
        for child in list(view.scene.children):
            if isinstance(child, VisualNode):
                child.parent = None
        canvas.size = size
        view.camera = camera
        return canvas, view

    yield make
    canvas.close()


def _axis_transform(shape, axis, reverse, s, m):
    """Data (x, y, z) -> canvas pixels: rows = first lateral axis, cols = second."""
    from vispy.visuals.transforms import MatrixTransform

    data_coord = {0: 2, 1: 1, 2: 0}  # array axis -> data coordinate (x = last axis)
    lateral = [a for a in range(3) if a != axis]
    depth = shape[axis]
    mat = np.zeros((4, 4))
    mat[data_coord[lateral[1]], 0] = s
    mat[data_coord[lateral[0]], 1] = s
    sz = (1.6 / depth) * (-1.0 if reverse else 1.0)  # document z grows away from the viewer
    mat[data_coord[axis], 2] = sz
    mat[3, 0] = m + 0.5 * s
    mat[3, 1] = m + 0.5 * s
    mat[3, 2] = -sz * (depth - 1) / 2.0
    mat[3, 3] = 1.0
    return MatrixTransform(mat)


def render_axis(
    canvas_factory, index, colors, *, axis=0, reverse=False, s=8, m=4, levels=None, straight_alpha_readback=True, **kw
):
    """Render with rays along ``axis``; return (crop, full image) as float in [0, 1]."""
    from napari_volume_puzzle.render import LabelVolume

    lateral = [a for a in range(3) if a != axis]
    h, w = index.shape[lateral[0]], index.shape[lateral[1]]
    canvas = canvas_factory((w * s + 2 * m, h * s + 2 * m))
    vis = LabelVolume(index, colors, levels, parent=canvas.scene, **kw)
    vis.transform = _axis_transform(index.shape, axis, reverse, s, m)
    if straight_alpha_readback:
        # read back premultiplied colour and alpha over transparent black
        vis.set_gl_state(
            "translucent",
            cull_face=False,
            blend_func=("src_alpha", "one_minus_src_alpha", "one", "one_minus_src_alpha"),
        )
    img = canvas.render().astype(np.float64) / 255.0
    crop = img[m : m + h * s, m : m + w * s]
    return crop, img, vis, canvas


def upsample(ref, s):
    return np.repeat(np.repeat(ref, s, axis=0), s, axis=1)


def random_volume(shape, n, seed, empty_fraction=0.3):
    """Blocky random labels 1..n with empty space (several empty 8^3 blocks)."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, n + 1, size=tuple(-(-d // 3) for d in shape))
    vol = np.kron(coarse, np.ones((3, 3, 3), int))[: shape[0], : shape[1], : shape[2]]
    vol[rng.random(shape) < 0.1] = 0
    vol[:, :, : shape[2] // 2][rng.random((shape[0], shape[1], shape[2] // 2)) < empty_fraction] = 0
    vol[:8, :8, :8] = 0  # an empty occupancy block in a corner
    return vol.astype(np.uint16)


def random_colors(n, seed, alpha=(0.05, 0.6)):
    rng = np.random.default_rng(seed)
    c = rng.random((n + 1, 4)).astype(np.float32)
    c[:, 3] = rng.uniform(*alpha, n + 1)
    return c


def brute_mixture(index, factor, k=4):
    """Independent top-K mixtures per factor^3 block (Python loop, small volumes only)."""
    shp = tuple(-(-s // factor) for s in index.shape)
    ids = np.zeros(shp + (k,), np.uint32)
    wts = np.zeros(shp + (k,), np.uint8)
    for cz in range(shp[0]):
        for cy in range(shp[1]):
            for cx in range(shp[2]):
                blk = index[
                    cz * factor : (cz + 1) * factor, cy * factor : (cy + 1) * factor, cx * factor : (cx + 1) * factor
                ]
                vals, counts = np.unique(blk, return_counts=True)
                keep = vals != 0
                vals, counts = vals[keep], counts[keep]
                order = np.lexsort((vals, -counts))[:k]
                ids[cz, cy, cx, : len(order)] = vals[order]
                wts[cz, cy, cx, : len(order)] = np.floor(255.0 * counts[order] / blk.size + 0.5)
    return ids, wts, factor


def brute_mode(index, factor):
    """Most frequent value (background included) per block: the aliasing baseline."""
    shp = tuple(-(-s // factor) for s in index.shape)
    out = np.zeros(shp, index.dtype)
    for cz in range(shp[0]):
        for cy in range(shp[1]):
            for cx in range(shp[2]):
                blk = index[
                    cz * factor : (cz + 1) * factor, cy * factor : (cy + 1) * factor, cx * factor : (cx + 1) * factor
                ]
                vals, counts = np.unique(blk, return_counts=True)
                out[cz, cy, cx] = vals[np.argmax(counts)]
    return out


# --------------------------------------------------------------------------- GL vs CPU
@pytest.mark.parametrize("axis,reverse", [(0, False), (0, True), (1, False), (2, True)])
def test_translucent_matches_reference(canvas_factory, axis, reverse):
    index = random_volume((11, 13, 15), n=40, seed=axis + 3 * reverse)
    colors = random_colors(40, seed=1)
    colors[5, 3] = 1.0  # a fully opaque segment (a_step = 1 branch)
    crop, img, vis, _ = render_axis(canvas_factory, index, colors, axis=axis, reverse=reverse)
    assert vis._skip_empty  # empty blocks: the occupancy test is compiled in
    ref = raycast_reference(index, colors, axis=axis, reverse=reverse)
    exp = upsample(ref, 8)
    assert crop.shape == exp.shape
    mad = np.abs(crop - exp).mean(axis=(0, 1))
    assert np.all(mad <= TOL), mad
    assert exp[..., 3].max() > 0.9 and exp[..., 3].mean() > 0.3  # not a trivial image
    # outside the box nothing is drawn
    outside = np.ones(img.shape[:2], bool)
    outside[4 : 4 + crop.shape[0], 4 : 4 + crop.shape[1]] = False
    assert img[outside].max() == 0.0


@pytest.mark.parametrize("axis", [0, 2])
def test_opacity_per_reference_thickness_matches_reference(canvas_factory, axis):
    """length_scale sets the opacity unit: anisotropic voxels (z twice as long) and a
    reference thickness of 4 physical units; the GL image equals the reference ray caster,
    and equals the per-voxel image of the alphas converted by hand."""
    index = random_volume((11, 13, 15), n=40, seed=5 + axis)
    colors = random_colors(40, seed=2, alpha=(0.2, 0.9))
    voxel = np.array([2.0, 1.0, 1.0])
    scale = tuple(voxel / 4.0)  # thicknesses per voxel along z, y, x
    crop, _, vis, _ = render_axis(canvas_factory, index, colors, axis=axis, length_scale=scale)
    assert vis.length_scale == scale
    ref = raycast_reference(index, colors, axis=axis, length_scale=scale)
    mad = np.abs(crop - upsample(ref, 8)).mean(axis=(0, 1))
    assert np.all(mad <= TOL), mad
    # independent truth: per voxel along the axis, alpha a per thickness is 1 - (1 - a)^(v/4)
    per_voxel = colors.astype(np.float64).copy()
    per_voxel[:, 3] = 1.0 - (1.0 - per_voxel[:, 3]) ** (voxel[axis] / 4.0)
    ref_voxel = raycast_reference(index, per_voxel, axis=axis)
    np.testing.assert_allclose(ref, ref_voxel, atol=1e-9)
    # and it differs from the per-voxel image of the unconverted alphas (not a no-op)
    assert np.abs(ref - raycast_reference(index, colors, axis=axis)).mean() > 0.01
    vis.parent = None


def test_step_size_and_early_termination_match(canvas_factory):
    index = random_volume((13, 11, 9), n=12, seed=7, empty_fraction=0.0)
    index[index == 0] = 1  # dense: no empty block; the corner block holds id 1 only
    colors = random_colors(12, seed=3, alpha=(0.5, 0.95))
    # no single-id block either: the first voxel of every block differs from its second diagonal one
    mixed = index.copy()
    e = tx.OCCUPANCY_BLOCK
    sub = mixed[1::e, 1::e, 1::e]
    z, y, x = (e * n for n in sub.shape)
    mixed[0:z:e, 0:y:e, 0:x:e] = np.where(sub == 1, 2, 1)
    for vol in (index, mixed):
        for step in (0.37, 1.3):
            crop, _, vis, canvas = render_axis(canvas_factory, vol, colors, relative_step_size=step)
            # no empty or invisible block, no large faint cube: the runs do not pay
            assert not vis._skip_empty
            ref = raycast_reference(vol, colors, relative_step_size=step)
            exp = upsample(ref, 8)
            mad = np.abs(crop - exp).mean(axis=(0, 1))
            assert np.all(mad <= TOL), (step, mad)
            # the run code (a single-id corner block in `index`) draws the same picture
            vis._skip_empty = True
            vis._update_shader()
            runs = canvas.render().astype(np.float64)[4:-4, 4:-4] / 255.0
            assert np.all(np.abs(runs - exp).mean(axis=(0, 1)) <= TOL), (step, "runs")
    # the early-termination rule is visible: the reference stops above 0.99
    assert ref[..., 3].max() < 1.0 and ref[..., 3].max() > 0.99


@pytest.mark.parametrize("mode", ["translucent", "first_hit"])
def test_transparent_segments_are_skipped_and_reappear(canvas_factory, mode):
    """Most segments at alpha 0 (blocks skipped by colour), then one made visible."""
    rng = np.random.default_rng(11)
    # 4^3-voxel pieces, so that some 8^3 blocks hold a single id
    coarse = rng.integers(1, 61, size=(5, 5, 6))
    index = np.kron(coarse, np.ones((4, 4, 4), int))[:19, :18, :21].astype(np.uint32)
    index[:8, :8, :8] = 7  # a single-id block
    index[rng.random(index.shape) < 0.05] = 0
    colors = random_colors(60, seed=5, alpha=(0.05, 0.4))
    colors[rng.random(61) < 0.9, 3] = 0.0  # ~90 % fully transparent
    colors[7, 3] = 0.3
    hidden = 13
    colors[hidden, 3] = 0.0
    for axis, reverse in ((0, False), (2, True)):
        crop, _, vis, canvas = render_axis(canvas_factory, index, colors, axis=axis, reverse=reverse, mode=mode)
        assert vis._skip_empty
        assert (vis._block_vis == 0).any() and (vis._block_vis > 0).any()  # the colour skip matters
        ref = raycast_reference(index, colors, axis=axis, reverse=reverse, mode=mode)
        assert np.all(np.abs(crop - upsample(ref, 8)).mean(axis=(0, 1)) <= TOL), (axis, mode)
        assert ref[..., 3].max() > 0.2  # something is drawn
        # a segment that was invisible everywhere becomes visible
        before = vis._block_vis.copy()
        shown = colors.copy()
        shown[hidden] = (1.0, 0.0, 1.0, 0.8)
        vis.set_colors(shown)
        assert (vis._block_vis > before).any()  # some blocks only hold hidden segments
        lateral = [a for a in range(3) if a != axis]
        crop = (
            canvas.render().astype(np.float64)[4 : 4 + index.shape[lateral[0]] * 8, 4 : 4 + index.shape[lateral[1]] * 8]
            / 255.0
        )
        ref2 = raycast_reference(index, shown, axis=axis, reverse=reverse, mode=mode)
        assert np.abs(ref2 - ref).max() > 0.5  # the new segment changes the image
        assert np.all(np.abs(crop - upsample(ref2, 8)).mean(axis=(0, 1)) <= TOL), (axis, mode)


@pytest.mark.parametrize("axis,reverse", [(0, False), (2, True)])
def test_first_hit_matches_reference(canvas_factory, axis, reverse):
    index = random_volume((11, 13, 15), n=30, seed=11, empty_fraction=0.6)
    colors = random_colors(30, seed=2)
    colors[1:8, 3] = 0.0  # invisible segments: rays pass through them
    crop, *_ = render_axis(canvas_factory, index, colors, axis=axis, reverse=reverse, mode="first_hit")
    ref = raycast_reference(index, colors, axis=axis, reverse=reverse, mode="first_hit")
    exp = upsample(ref, 8)
    mad = np.abs(crop - exp).mean(axis=(0, 1))
    assert np.all(mad <= TOL), mad
    # first hit is opaque where anything visible is hit, and shading varies
    assert set(np.unique(ref[..., 3])) <= {0.0, 1.0}
    lum = ref[..., :3].sum(-1)[ref[..., 3] > 0]
    assert lum.std() > 0.05


def test_opacity_scales_alpha(canvas_factory):
    index = random_volume((9, 11, 13), n=10, seed=5)
    colors = random_colors(10, seed=5)
    crop, _, vis, canvas = render_axis(canvas_factory, index, colors, opacity=0.5)
    ref = raycast_reference(index, colors, opacity=0.5)
    assert np.all(np.abs(crop - upsample(ref, 8)).mean(axis=(0, 1)) <= TOL)
    vis.opacity = 1.0
    full = canvas.render().astype(np.float64)[4:-4, 4:-4] / 255.0
    ref1 = raycast_reference(index, colors)
    assert np.all(np.abs(full - upsample(ref1, 8)).mean(axis=(0, 1)) <= TOL)


def test_plain_visual_opacity_property(canvas_factory):
    from napari_volume_puzzle.render import LabelVolumeVisual

    index = random_volume((9, 9, 9), n=5, seed=1)
    vis = LabelVolumeVisual(index, random_colors(5, 0), opacity=0.25)
    assert vis.opacity == 0.25
    vis.opacity = 0.75
    assert vis.opacity == 0.75
    with pytest.raises(ValueError, match="opacity"):
        vis.opacity = 2.0


# --------------------------------------------------------------------------- coarse levels
def test_checkerboard_blends_at_coarse_level(canvas_factory):
    z, y, x = 15, 16, 16
    yy, xx = np.meshgrid(np.arange(y), np.arange(x), indexing="ij")
    board = np.where((yy + xx) % 2 == 0, 1, 2).astype(np.uint8)
    index = np.broadcast_to(board, (z, y, x)).copy()
    colors = np.array([[0, 0, 0, 0], [1, 0, 0, 0.1], [0, 1, 0, 0.1]], np.float32)
    levels = [brute_mixture(index, 2), brute_mixture(index, 4)]
    # aliasing baseline: a stride / mode pyramid keeps only one of the two labels
    assert np.unique(index[::2, ::2, ::2]).tolist() == [1]

    fine, *_ = render_axis(canvas_factory, index, colors, levels=levels, s=7, level=0)
    coarse, *_ = render_axis(canvas_factory, index, colors, levels=levels, s=7, level=1)
    # level 0: every pixel is one label (pure red or pure green)
    assert np.all(np.minimum(fine[..., 0], fine[..., 1]) < 2 / 255)
    # level 1: every pixel is the blend of both, red == green
    assert np.all(np.abs(coarse[..., 0] - coarse[..., 1]) <= 2 / 255)
    assert coarse[..., 0].min() > 0.1
    # analytic: a medium of alpha 0.1 * (2 * 128 / 255) per voxel over 15 voxels,
    # sampled in intervals of 2 * h0 (h0 = 15 / 19) with a last interval of h0
    a = 0.1 * 2 * 128 / 255
    h0 = 15 / 19
    transmit = (1 - a) ** (9 * 2 * h0 + h0)
    assert abs(coarse[..., 3].mean() - (1 - transmit)) < 2 / 255
    ref = raycast_reference(index, colors, level=1, levels=levels)
    assert np.all(np.abs(coarse - upsample(ref, 7)).mean(axis=(0, 1)) <= TOL)


def test_single_voxel_segment_tints_coarse_level(canvas_factory):
    index = np.zeros((15, 16, 16), np.uint16)
    index[:, 8:, 8:] = 1
    index[7, 5, 5] = 2  # one voxel
    colors = np.array([[0, 0, 0, 0], [0.5, 0.5, 0.5, 0.2], [0, 0, 1, 1]], np.float32)
    levels = [brute_mixture(index, 2), brute_mixture(index, 4)]
    assert 2 not in brute_mode(index, 2)  # mode downsampling drops it
    assert levels[0][0][3, 2, 2, 0] == 2 and levels[0][1][3, 2, 2, 0] == 32  # weight 255 / 8
    for lv, cell in ((1, slice(4, 6)), (2, slice(4, 8))):
        crop, *_ = render_axis(canvas_factory, index, colors, levels=levels, s=7, level=lv)
        ref = raycast_reference(index, colors, level=lv, levels=levels)
        assert np.all(np.abs(crop - upsample(ref, 7)).mean(axis=(0, 1)) <= TOL)
        px = crop[cell.start * 7 : cell.stop * 7, cell.start * 7 : cell.stop * 7]
        # the weighted blue shows over the whole coarse cell, nowhere else
        assert px[..., 2].min() > 0.08 and np.allclose(px[..., 0], 0, atol=1 / 255)
        tint = crop[..., 2] - crop[..., 0]  # grey has blue == red
        tint[cell.start * 7 : cell.stop * 7, cell.start * 7 : cell.stop * 7] = 0
        assert np.abs(tint).max() <= 2 / 255


def test_automatic_level_prefilters_when_zoomed_out(canvas_factory):
    # 2 x 2 voxel checker squares, 32 voxels wide, drawn 8 pixels wide:
    # 4 voxels per pixel -> automatic level 2
    z, y, x = 9, 32, 32
    yy, xx = np.meshgrid(np.arange(y) // 2, np.arange(x) // 2, indexing="ij")
    index = np.broadcast_to(np.where((yy + xx) % 2 == 0, 1, 2).astype(np.uint8), (z, y, x)).copy()
    colors = np.array([[0, 0, 0, 0], [1, 0, 0, 1], [0, 1, 0, 1]], np.float32)
    levels = [brute_mixture(index, 2), brute_mixture(index, 4), brute_mixture(index, 8)]
    from vispy.visuals.transforms import STTransform

    from napari_volume_puzzle.render import LabelVolume

    canvas = canvas_factory((8, 8))
    vis = LabelVolume(index, colors, levels, parent=canvas.scene)
    vis.transform = STTransform(scale=(0.25, 0.25, 1.6 / z), translate=(0.125, 0.125, -0.8 * (z - 1) / z))
    auto = canvas.render()[..., :3].astype(int)
    vis.level = 0
    forced0 = canvas.render()[..., :3].astype(int)
    # level 0 aliases: each pixel sees one label
    assert np.all(np.minimum(forced0[..., 0], forced0[..., 1]) <= 2)
    # automatic level: every pixel is the even blend
    assert np.all(np.abs(auto[..., 0] - auto[..., 1]) <= 3)
    assert auto[..., 0].min() > 100


def test_automatic_level_under_perspective(view_canvas):
    from scipy import ndimage
    from vispy import scene

    from napari_volume_puzzle.render import LabelVolume

    z, y, x = 9, 64, 64
    yy, xx = np.meshgrid(np.arange(y) // 2, np.arange(x) // 2, indexing="ij")
    index = np.broadcast_to(np.where((yy + xx) % 2 == 0, 1, 2).astype(np.uint8), (z, y, x)).copy()
    colors = np.array([[0, 0, 0, 0], [1, 0, 0, 1], [0, 1, 0, 1]], np.float32)
    levels = [brute_mixture(index, 2), brute_mixture(index, 4), brute_mixture(index, 8)]
    # far away: about four voxels per pixel -> level 2, where each coarse voxel
    # holds both labels half and half
    camera = scene.TurntableCamera(fov=60, elevation=90, azimuth=0, distance=222, center=(31.5, 31.5, 4))
    canvas, view = view_canvas((64, 64), camera)
    vis = LabelVolume(index, colors, levels, parent=view.scene)
    auto = canvas.render()[..., :3].astype(int)
    vis.level = 0
    fine = canvas.render()[..., :3].astype(int)
    inner = ndimage.binary_erosion(auto.max(-1) > 0, iterations=2)
    assert 100 < inner.sum() < 0.5 * inner.size
    assert np.all(np.abs(auto[inner, 0] - auto[inner, 1]) <= 3)
    assert auto[inner, 0].min() > 100
    assert np.all(np.minimum(fine[inner, 0], fine[inner, 1]) <= 2)  # level 0 aliases


def _brute_max_footprint(to_fb, shape, n=6):
    """Largest pixel footprint (level-0 voxels per framebuffer pixel) over an n^3 grid of
    points filling the box, by finite differences of the inverse map (independent of the
    corner argument of ``levels_in_view``)."""
    z, y, x = shape
    g = [np.linspace(-0.5, s - 0.5, n) for s in (x, y, z)]
    pts = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    pts = np.c_[pts, np.ones(len(pts))]
    fb = to_fb.map(pts)
    fb = fb / fb[:, 3:4]
    best, eps = 0.0, 0.25  # central differences, +-eps pixels
    for axis in (0, 1):
        a, b = fb.copy(), fb.copy()
        a[:, axis] -= eps
        b[:, axis] += eps
        pa, pb = to_fb.imap(a), to_fb.imap(b)
        d = pb[:, :3] / pb[:, 3:4] - pa[:, :3] / pa[:, 3:4]
        best = max(best, float(np.linalg.norm(d, axis=1).max()) / (2 * eps))
    return best


@pytest.mark.parametrize("scale", [4.0, 1.0, 0.75, 0.5, 0.3, 0.2, 0.1, 0.01])
def test_levels_in_view_orthographic_matches_the_footprint(scale):
    from vispy.visuals.transforms import STTransform

    from napari_volume_puzzle.render.visual import levels_in_view

    # scale pixels per voxel: a footprint of 1 / scale voxels per pixel everywhere
    tr = STTransform(scale=(scale, scale, 0.01), translate=(3.0, 5.0, 0.0))
    expected = int(np.clip(np.floor(np.log2(1 / scale) + 0.5), 0, 4))
    assert levels_in_view(tr, (9, 40, 30), 4) == expected
    assert levels_in_view(tr, (9, 40, 30), 1) == min(expected, 1)
    assert levels_in_view(tr, (9, 40, 30), 0) == 0


@pytest.mark.parametrize("distance", [60.0, 120.0, 250.0, 500.0, 1000.0])
def test_levels_in_view_under_perspective_covers_the_box(view_canvas, distance):
    from vispy import scene

    from napari_volume_puzzle.render import LabelVolume
    from napari_volume_puzzle.render.visual import levels_in_view

    shape = (20, 64, 48)
    index = np.ones(shape, np.uint8)
    camera = scene.TurntableCamera(fov=60, elevation=35, azimuth=20, distance=distance, center=(24, 32, 10))
    canvas, view = view_canvas((64, 64), camera)
    vis = LabelVolume(index, np.array([[0, 0, 0, 0], [1, 1, 1, 0.1]], np.float32), parent=view.scene)
    canvas.render()
    to_fb = vis.get_transform("visual", "framebuffer")
    fp = _brute_max_footprint(to_fb, shape)
    need = int(np.clip(np.floor(np.log2(fp) + 0.5), 0, 6))
    got = levels_in_view(to_fb, shape, 6)
    # never fewer loops than a sample can select; at most one more (the 2 % margin)
    assert need <= got <= need + 1, (fp, need, got)


def _scene_with_levels(canvas, z=9, y=32, x=32, seed=3):
    rng = np.random.default_rng(seed)
    index = rng.integers(0, 5, size=(z, y // 2, x // 2)).astype(np.uint8).repeat(2, 1).repeat(2, 2)
    colors = np.array([[0, 0, 0, 0], [1, 0, 0, 0.3], [0, 1, 0, 0.5], [0, 0, 1, 0.2], [1, 1, 0, 0.4]], np.float32)
    levels = [brute_mixture(index, 2), brute_mixture(index, 4), brute_mixture(index, 8)]
    from napari_volume_puzzle.render import LabelVolume

    return LabelVolume(index, colors, levels, parent=canvas.scene)


@pytest.mark.parametrize("mode", ["translucent", "first_hit"])
@pytest.mark.parametrize("pixels_per_voxel", [2.0, 1.0, 0.5, 0.25])
def test_culled_levels_draw_the_same_pixels(canvas_factory, monkeypatch, mode, pixels_per_voxel):
    """Only the levels a view can select are compiled in; the picture is the one with all."""
    from vispy.visuals.transforms import STTransform

    from napari_volume_puzzle.render import visual

    z, y, x = 9, 32, 32
    side = int(x * pixels_per_voxel)
    canvas = canvas_factory((side, side))
    vis = _scene_with_levels(canvas, z, y, x)
    vis.mode = mode
    s = pixels_per_voxel
    vis.transform = STTransform(scale=(s, s, 1.6 / z), translate=(s / 2, s / 2, -0.8 * (z - 1) / z))
    culled = canvas.render()
    expected = int(np.clip(np.floor(np.log2(1 / s) + 0.5), 0, 3))
    assert vis._shader_key[1] == expected  # loops compiled in: levels 0..expected
    monkeypatch.setattr(visual, "levels_in_view", lambda tr, shape, n: n)
    vis.update()
    full = canvas.render()
    assert vis._shader_key[1] == 3
    np.testing.assert_array_equal(culled, full)


def test_forced_level_compiles_only_its_loops(canvas_factory):
    from vispy.visuals.transforms import STTransform

    canvas = canvas_factory((32, 32))
    vis = _scene_with_levels(canvas)
    vis.transform = STTransform(scale=(1, 1, 1.6 / 9), translate=(0.5, 0.5, -0.8 * 8 / 9))
    for level, loops in [(2, 2), (0, 0), (7, 3), (None, 0)]:
        vis.level = level
        canvas.render()
        assert vis._shader_key[1] == loops, level


def test_mixture_module_levels_are_accepted(canvas_factory):
    from napari_volume_puzzle.render.mixture import build_mixture_pyramid

    index = random_volume((15, 16, 16), n=20, seed=4, empty_fraction=0.0)
    colors = random_colors(20, seed=9)
    pyr = build_mixture_pyramid(index, n_levels=3)
    levels = [brute_mixture(pyr.dense.index, 2), brute_mixture(pyr.dense.index, 4)]
    crop, *_ = render_axis(canvas_factory, pyr.dense.index, colors, levels=pyr.levels, s=7, level=1)
    ref = raycast_reference(pyr.dense.index, colors, level=1, levels=levels)
    assert np.all(np.abs(crop - upsample(ref, 7)).mean(axis=(0, 1)) <= TOL)


# --------------------------------------------------------------------------- big ids
def test_uint64_ids_and_many_segments(canvas_factory):
    side = 272  # 73 984 segments > 65 535, table of 19 rows of 4096
    rng = np.random.default_rng(0)
    labels = (
        np.uint64(2**60) + rng.permutation(side * side).astype(np.uint64) * np.uint64(977) + np.uint64(3)
    ).reshape(1, side, side)
    assert labels.min() > 2**53
    uniq, inv = np.unique(labels, return_inverse=True)
    index = (inv.reshape(labels.shape) + 1).astype(np.uint32)
    assert index.max() > 65535

    def colour_of(label_ids):  # computed from the original uint64 ids, never via float
        out = np.empty(label_ids.shape + (4,), np.float32)
        out[..., 0] = (label_ids % np.uint64(251)).astype(np.float32) / 250
        out[..., 1] = (label_ids % np.uint64(241)).astype(np.float32) / 240
        out[..., 2] = (label_ids % np.uint64(239)).astype(np.float32) / 238
        out[..., 3] = 1.0
        return out

    colors = np.vstack([np.zeros((1, 4), np.float32), colour_of(uniq)])
    from vispy.visuals.transforms import STTransform

    from napari_volume_puzzle.render import LabelVolume

    # one pixel per voxel; the canvas shows the 72 x 72 voxels at the origin
    # (the random permutation puts dense ids from the whole range there)
    canvas = canvas_factory((80, 80))
    vis = LabelVolume(index, colors, parent=canvas.scene)
    vis.transform = STTransform(scale=(1, 1, 1), translate=(8.5, 8.5, 0))
    vis.set_gl_state(
        "translucent", cull_face=False, blend_func=("src_alpha", "one_minus_src_alpha", "one", "one_minus_src_alpha")
    )
    crop = canvas.render().astype(np.float64)[8:80, 8:80] / 255.0
    window = labels[0, :72, :72]
    dense = index[0, :72, :72]
    assert dense.max() > 65536 and dense.min() < 4096
    expected = colour_of(window)
    assert np.abs(crop[..., :3] - expected[..., :3]).max() <= 1 / 255 + 1e-9
    assert np.all(crop[..., 3] == 1.0)
    # a few segments explicitly, including dense ids that use the third byte
    for r, c in np.argwhere(dense > 65536)[:5]:
        assert np.allclose(crop[r, c, :3], colour_of(uniq[dense[r, c] - 1])[:3], atol=1 / 255)

    # the same node, given a few-segment volume (two-byte ids) and back: same picture as new
    few = np.where(index % 7 == 0, 0, index % 700).astype(np.uint32)
    few_colors = colors[:701]
    vis.set_data(few, levels=[brute_mixture(few, 2)], colors=few_colors)
    assert vis._index_tex.format == "rg" and vis._level_tex[0][0].format == "rg"
    switched = canvas.render()
    vis.parent = None
    fresh = LabelVolume(few, few_colors, levels=[brute_mixture(few, 2)], parent=canvas.scene)
    fresh.transform = vis.transform
    fresh.set_gl_state(
        "translucent", cull_face=False, blend_func=("src_alpha", "one_minus_src_alpha", "one", "one_minus_src_alpha")
    )
    np.testing.assert_array_equal(switched, canvas.render())
    fresh.set_data(index, colors=colors)
    assert fresh._index_tex.format == "rgb"
    crop = canvas.render().astype(np.float64)[8:80, 8:80] / 255.0
    assert np.abs(crop[..., :3] - expected[..., :3]).max() <= 1 / 255 + 1e-9


# --------------------------------------------------------------------------- uploads
def test_set_colors_uploads_only_the_table(canvas_factory, monkeypatch):
    index = random_volume((15, 16, 16), n=20, seed=2)
    levels = [brute_mixture(index, 2)]
    _crop, _, vis, canvas = render_axis(canvas_factory, index, random_colors(20, 0), levels=levels, s=7)
    parser = canvas.context.shared.parser
    seen = []
    orig = parser.parse

    def spy(commands):
        seen.extend(commands)
        return orig(commands)

    monkeypatch.setattr(parser, "parse", spy)
    volume_ids = {vis._index_tex.id}
    for ids_tex, wts_tex in vis._level_tex:
        volume_ids |= {ids_tex.id, wts_tex.id}
    new = random_colors(20, 1)
    vis.set_colors(new)
    img = canvas.render().astype(np.float64)[4:-4, 4:-4] / 255.0
    data_targets = [c[1] for c in seen if c[0] == "DATA"]
    assert vis._table_tex.id in data_targets
    assert not volume_ids & set(data_targets)
    uploaded = sum(np.asarray(c[3]).nbytes for c in seen if c[0] == "DATA")
    assert uploaded == 21 * 16  # the table only: 21 RGBA32F texels
    # and the new colours are on screen
    ref = raycast_reference(index, new)
    assert np.all(np.abs(img - upsample(ref, 7)).mean(axis=(0, 1)) <= TOL)
    # fading segments out changes which blocks are visible: the table, the
    # 4-bytes-per-block block texture (single ids + run levels) and the
    # 3-bytes-per-block column texture travel, never the volume
    faded = new.copy()
    inner = np.unique(index[8:16, 8:16, 8:16])
    faded[inner, 3] = 0.0  # the far corner block only holds invisible segments now
    seen.clear()
    vis.set_colors(faded)
    img = canvas.render().astype(np.float64)[4:-4, 4:-4] / 255.0
    data = [c for c in seen if c[0] == "DATA"]
    assert {c[1] for c in data} == {vis._table_tex.id, vis._block_tex.id, vis._column_tex.id}
    n_blocks = int(np.prod([-(-d // tx.OCCUPANCY_BLOCK) for d in index.shape]))
    assert sum(np.asarray(c[3]).nbytes for c in data) == 21 * 16 + 7 * n_blocks
    expected_vis = np.zeros(n_blocks, bool)
    for b, (bz, by, bx) in enumerate(np.ndindex(*[-(-d // tx.OCCUPANCY_BLOCK) for d in index.shape])):
        e = tx.OCCUPANCY_BLOCK
        blk = index[bz * e : (bz + 1) * e, by * e : (by + 1) * e, bx * e : (bx + 1) * e]
        expected_vis[b] = np.any(faded[blk[blk != 0], 3] > 0)
    assert not expected_vis.all()  # some block really becomes invisible
    np.testing.assert_array_equal(vis._block_vis.ravel() > 0, expected_vis)
    ref = raycast_reference(index, faded)
    assert np.all(np.abs(img - upsample(ref, 7)).mean(axis=(0, 1)) <= TOL)
    # control: set_data does re-upload the volume (the spy sees volume uploads)
    seen.clear()
    vis.set_data(index, levels=levels)
    canvas.render()
    assert vis._index_tex.id in [c[1] for c in seen if c[0] == "DATA"]


def test_set_colors_does_not_modify_callers_array(canvas_factory):
    index = random_volume((9, 9, 9), n=5, seed=1)
    colors = random_colors(5, 0)
    colors[0] = (1, 1, 1, 1)
    before = colors.copy()
    _, _, vis, canvas = render_axis(canvas_factory, index, colors)
    vis.set_colors(colors)
    np.testing.assert_array_equal(colors, before)
    # a longer table (more rows than ids, two texture rows) resizes the table texture
    longer = np.vstack([colors, np.tile([[0.0, 0.0, 1.0, 1.0]], (5000, 1))]).astype(np.float32)
    longer[1:6] = (0, 0, 1, 1)
    vis.set_colors(longer)
    img = canvas.render()[4:-4, 4:-4].astype(np.float64) / 255.0
    ref = raycast_reference(index, longer)
    assert np.all(np.abs(img - upsample(ref, 8)).mean(axis=(0, 1)) <= TOL)
    # background row is transparent anyway: voxels of id 0 draw nothing
    empty = np.zeros((9, 9, 9), np.uint16)
    vis.set_data(empty)
    assert canvas.render().max() == 0


# --------------------------------------------------------------------------- coordinates
def test_bounds_match_vispy_volume():
    from vispy.visuals import VolumeVisual

    from napari_volume_puzzle.render import LabelVolumeVisual

    shape = (7, 11, 13)
    ref = VolumeVisual(np.zeros(shape, np.float32))
    ours = LabelVolumeVisual(np.zeros(shape, np.uint16), np.zeros((1, 4), np.float32))
    for axis in range(3):
        assert ours._compute_bounds(axis, None) == ref._compute_bounds(axis, None)
    # the proxy box: voxel centres at integers, box -0.5 .. shape - 0.5
    from napari_volume_puzzle.render.visual import _box_vertices

    pos, _ = _box_vertices(shape)
    np.testing.assert_array_equal(pos.min(0), [-0.5, -0.5, -0.5])
    np.testing.assert_array_equal(pos.max(0), [12.5, 10.5, 6.5])


def test_silhouette_matches_vispy_volume_in_perspective(view_canvas):
    from scipy import ndimage
    from vispy import scene

    from napari_volume_puzzle.render import LabelVolume

    shape = (7, 11, 13)
    masks = []
    for which in ("vispy", "ours"):
        camera = scene.TurntableCamera(fov=45, elevation=25, azimuth=35, distance=40, center=(6, 5, 3))
        canvas, view = view_canvas((96, 96), camera)
        if which == "vispy":
            scene.visuals.Volume(
                np.ones(shape, np.float32), parent=view.scene, method="mip", clim=(0, 1), interpolation="nearest"
            )
        else:
            LabelVolume(np.ones(shape, np.uint8), np.array([[0, 0, 0, 0], [1, 1, 1, 1]], np.float32), parent=view.scene)
        masks.append(canvas.render()[..., :3].max(-1) > 0)
    theirs, ours = masks
    assert theirs.sum() > 500
    # same placement: every pixel vispy draws we draw, and ours adds at most a
    # one-pixel rim (vispy drops rays whose chord is shorter than half a step)
    assert not (theirs & ~ours).any()
    assert not (ours & ~ndimage.binary_dilation(theirs)).any()


def test_camera_inside_volume_still_renders(view_canvas):
    from vispy import scene

    from napari_volume_puzzle.render import LabelVolume

    camera = scene.TurntableCamera(fov=60, elevation=0, azimuth=0, distance=2, center=(20, 20, 20))
    canvas, view = view_canvas((64, 64), camera)
    LabelVolume(
        np.ones((41, 41, 41), np.uint8), np.array([[0, 0, 0, 0], [1, 0, 0, 0.05]], np.float32), parent=view.scene
    )
    img = canvas.render()
    assert (img[..., 0] > 0).mean() > 0.9


# --------------------------------------------------------------------------- validation
def test_bad_arguments_raise_value_error(canvas_factory):
    from napari_volume_puzzle.render import LabelVolumeVisual

    index = np.zeros((4, 5, 6), np.uint16)
    index[1, 1, 1] = 3
    colors = np.zeros((4, 4), np.float32)
    with pytest.raises(ValueError, match="index"):
        LabelVolumeVisual(np.zeros((4, 5)), colors)
    with pytest.raises(ValueError, match="index"):
        LabelVolumeVisual(index.astype(np.float32), colors)
    with pytest.raises(ValueError, match="colors"):
        LabelVolumeVisual(index, np.zeros((3, 4), np.float32))
    with pytest.raises(ValueError, match="colors"):
        LabelVolumeVisual(index, np.zeros((4, 3), np.float32))
    vis = LabelVolumeVisual(index, colors)
    with pytest.raises(ValueError, match="mode"):
        vis.mode = "mip"
    with pytest.raises(ValueError, match="level"):
        vis.level = -1
    with pytest.raises(ValueError, match="relative_step_size"):
        vis.relative_step_size = 0
    for bad in ((0.0, 1.0, 1.0), (1.0, 1.0), (1.0, np.inf, 1.0)):
        with pytest.raises(ValueError, match="length_scale"):
            vis.length_scale = bad
    with pytest.raises(ValueError, match="levels"):
        vis.set_data(index, levels=[(np.zeros((2, 3, 3, 4), np.uint16), np.zeros((2, 3, 3, 4), np.uint8), 4)])
    with pytest.raises(ValueError, match="levels"):
        vis.set_data(index, levels=[(np.zeros((2, 2, 3, 4), np.uint16), np.zeros((2, 2, 3, 4), np.uint8), 2)])
    with pytest.raises(ValueError, match="colors"):
        vis.set_colors(np.zeros((2, 4)))
    big = index.astype(np.int64)
    big[0, 0, 0] = 2**24
    with pytest.raises(ValueError, match="index"):
        vis.set_data(big)


# --------------------------------------------------------------------------- faint context
def _highlight(n, seed, bright=(6, 9)):
    """A highlight table: segments ``bright`` at alpha 1, the crowd at 0.02 and a few at 0."""
    colors = random_colors(n, seed=seed)
    colors[1:, 3] = 0.02
    colors[2:4, 3] = 0.0
    colors[list(bright), 3] = 1.0
    return colors


def test_block_context_against_plain_reference():
    from napari_volume_puzzle.render.reference import _context_media

    index = random_volume((13, 18, 22), n=30, seed=2, empty_fraction=0.2)
    index[2:9, 3:11, 4:12] = 9
    colors = _highlight(30, seed=1)
    img = tx.block_context(tx.block_segments(index), tx.check_colors(colors, 30), 0.05)
    media = _context_media(index, colors, 0.05)
    faint = img[..., 3] > 0
    assert faint.sum() > 20 and (~faint).sum() > 5  # both kinds occur
    np.testing.assert_array_equal(faint, media[..., 3] > 0)
    assert len(np.unique(img[..., 3][faint] % 4)) > 1  # cubes of several sizes
    a = (img[..., 3] // 4) / 63.0 * 0.05
    np.testing.assert_allclose(a[faint], media[..., 3][faint], rtol=1e-6)
    np.testing.assert_allclose(img[..., :3][faint] / 255.0 * a[faint, None], media[..., :3][faint], atol=1e-7)
    # nothing is faint context without a brighter segment, or when switched off
    dim = colors.copy()
    dim[[6, 9], 3] = 0.02
    assert not tx.block_context(tx.block_segments(index), tx.check_colors(dim, 30), 0.05).any()
    assert not tx.block_context(tx.block_segments(index), tx.check_colors(colors, 30), 0.0).any()
    # ... or with no faint segment at all (bright ones and invisible ones only)
    stark = colors.copy()
    stark[1:, 3] = np.where(stark[1:, 3] > 0.05, stark[1:, 3], 0.0)
    assert (stark[1:, 3] > 0.05).any()
    assert not tx.block_context(tx.block_segments(index), tx.check_colors(stark, 30), 0.05).any()
    # work arrays kept between edits (their sums of blocks that are not faint are stale)
    # give what fresh ones give
    blocks = tx.block_segments(index)
    scratch: dict = {}
    other = _highlight(30, seed=5)
    for table in (colors, other, colors, dim, other):
        kept = tx.block_context(blocks, tx.check_colors(table, 30), 0.05, scratch)
        np.testing.assert_array_equal(kept, tx.block_context(blocks, tx.check_colors(table, 30), 0.05))


def test_colour_tables_reuse_their_buffers_without_touching_the_shown_one(canvas_factory):
    """check_colors fills a buffer of an earlier call only when it fits and is not the
    caller's array; the visual's set_colors alternates two of its own, so the table shown
    and any table handed in stay as they are."""
    colors = random_colors(5000, seed=3)
    first = tx.check_colors(colors)
    again = tx.check_colors(colors * 0.5, out=first.base)
    assert again.base is first.base
    np.testing.assert_array_equal(again, tx.check_colors(colors * 0.5))
    assert tx.check_colors(colors[:100], out=first.base).base is not first.base  # another size
    source = tx.check_colors(colors)
    assert tx.check_colors(source, out=source.base).base is not source.base  # its own input
    index = random_volume((12, 12, 12), n=5000, seed=1)
    _crop, _, vis, _ = render_axis(canvas_factory, index, colors)
    tables = [random_colors(5000, seed=s) for s in range(4)]
    handed = vis._table
    kept = handed.copy()
    shown = []
    for t in tables:
        vis.set_colors(t)
        np.testing.assert_array_equal(vis._table[1:], np.clip(t[1:], 0, 1).astype(np.float32))
        shown.append(vis._table.base)
    assert shown[2] is shown[0] and shown[3] is shown[1] and shown[0] is not shown[1]
    np.testing.assert_array_equal(handed, kept)  # the table of the constructor is left alone


def test_colour_edit_kernels_give_the_same_textures_serial_and_parallel(monkeypatch):
    """Each colour-edit kernel runs serially on small work and in parallel on large work
    (``_numba.twins``): both versions give the same textures, on one volume."""
    from napari_volume_puzzle import _numba

    index = random_volume((70, 61, 83), n=400, seed=7, empty_fraction=0.3)
    index[10:40, 5:50, 20:70] = 17  # single-id runs
    colors = _highlight(400, seed=3, bright=(5, 17, 60))
    colors[100:180, 3] = 0.0  # invisible segments: visibility and column runs change
    blocks = tx.block_segments(index)
    table = tx.check_colors(colors, 400)

    def textures():
        vis = tx.block_visibility(blocks, table)
        levels = tx.block_run_levels(vis, blocks.uniform, tx.uniform_run_levels(blocks.uniform))
        return vis, levels, tx.invisible_column_runs(vis), tx.block_context(blocks, table, 0.05)

    serial = textures()
    monkeypatch.setattr(_numba, "PARALLEL_MIN_WORK", 0)  # every kernel in parallel
    for a, b in zip(serial, textures(), strict=True):
        np.testing.assert_array_equal(a, b)
    assert (serial[0] == 0).any() and (serial[3][..., 3] > 0).any()  # all the paths were taken


@pytest.mark.parametrize(
    ("shading", "axis", "reverse", "level"),
    [
        ("none", 0, False, 0),
        ("none", 2, True, 0),
        ("boundary", 1, False, 0),
        ("none", 0, True, 1),
        ("none", 1, False, 2),
    ],
)
def test_faint_context_matches_reference(canvas_factory, shading, axis, reverse, level):
    """One run per faint block (its mean medium), at level 0 and at the coarse levels
    nested in blocks: the GL image is the reference's, and differs from the exact one."""
    index = random_volume((14, 15, 17), n=30, seed=5 + axis, empty_fraction=0.2)
    index[3:11, 4:12, 4:12] = 9  # a highlighted segment inside the crowd
    colors = _highlight(30, seed=3)
    levels = [brute_mixture(index, 2), brute_mixture(index, 4)]
    kw = dict(axis=axis, reverse=reverse, shading=shading, level=level, levels=levels)
    crop, _, vis, _ = render_axis(canvas_factory, index, colors, **kw)
    assert vis._shader_key[5]  # compiled in
    ref = raycast_reference(index, colors, **kw)
    mad = np.abs(crop - upsample(ref, 8)).mean(axis=(0, 1))
    assert np.all(mad <= TOL), mad
    exact = raycast_reference(index, colors, context_alpha=0.0, **kw)
    assert np.abs(ref - exact).max() > 0.02  # the context path draws something else
    crop0, _, vis0, _ = render_axis(canvas_factory, index, colors, context_alpha=0.0, **kw)
    assert not vis0._shader_key[5]
    assert np.all(np.abs(crop0 - upsample(exact, 8)).mean(axis=(0, 1)) <= TOL)
    # the highlighted segment keeps its colour where it is in front
    front = (ref[..., 3] > 0.9) & (np.abs(ref[..., :3] - colors[9, :3]).max(axis=2) < 0.15)
    assert front.sum() > (10 if level == 0 else 2)


def test_faint_context_follows_the_table_and_mode(canvas_factory):
    index = random_volume((12, 12, 12), n=20, seed=4, empty_fraction=0.2)
    colors = _highlight(20, seed=2)
    _, _, vis, canvas = render_axis(canvas_factory, index, colors)
    assert vis._shader_key[5]
    vis.set_colors(np.where(np.arange(4) == 3, 0.02, colors))  # nothing bright: exact again
    canvas.render()
    assert not vis._shader_key[5]
    vis.set_colors(colors)
    vis.mode = "first_hit"  # first hit takes the first visible voxel, faint or not
    canvas.render()
    assert not vis._shader_key[5]
    vis.mode = "translucent"
    vis.context_alpha = 0.0
    canvas.render()
    assert not vis._shader_key[5]
    with pytest.raises(ValueError, match="context_alpha"):
        vis.context_alpha = 1.5


def test_first_hit_edits_make_no_context_and_translucent_gets_the_right_one(canvas_factory, monkeypatch):
    """First hit never samples the faint context: its colour edits skip making it, and the
    switch back to translucent shows what a visual made translucent from the start shows."""
    from napari_volume_puzzle.render import _textures as tx_mod

    index = random_volume((12, 12, 12), n=20, seed=4, empty_fraction=0.2)
    first = _highlight(20, seed=2)
    last = _highlight(20, seed=2, bright=(3, 11))
    _, _, vis, canvas = render_axis(canvas_factory, index, first)
    calls = []
    real = tx_mod.block_context
    monkeypatch.setattr(tx_mod, "block_context", lambda *a, **k: calls.append(1) or real(*a, **k))
    vis.mode = "first_hit"
    for colors in (first, last, first, last):
        vis.set_colors(colors)
        canvas.render()
    assert calls == []
    vis.mode = "translucent"
    assert calls == [1]
    shown = canvas.render().astype(np.float64) / 255.0
    assert vis._shader_key[5]  # the faint-context path is on again
    _, fresh, _, _ = render_axis(canvas_factory, index, last)
    np.testing.assert_array_equal(shown, fresh)


# --------------------------------------------------------------------------- packing (no GL)
def test_texture_packing_against_brute_force():
    rng = np.random.default_rng(0)
    index = rng.integers(0, 2**24, size=(5, 6, 7)).astype(np.uint32)
    index[rng.random(index.shape) < 0.7] = 0
    rgb = tx.pack_rgb8(index)
    back = rgb[..., 0].astype(np.int64) + 256 * rgb[..., 1].astype(np.int64) + 65536 * rgb[..., 2].astype(np.int64)
    np.testing.assert_array_equal(back, index)
    # two bytes per id up to 65535 (a byte view of a uint16 index), three above
    small = (index % 65536).astype(np.uint16)
    rg = tx.pack_ids(small, 65535)
    assert rg.shape == small.shape + (2,) and np.shares_memory(rg, small)
    np.testing.assert_array_equal(rg[..., 0] + 256 * rg[..., 1].astype(np.int64), small)
    np.testing.assert_array_equal(tx.unpack_ids(tx.pack_ids(small.astype(np.int32), 65535)), small)
    np.testing.assert_array_equal(tx.pack_ids(index, 2**24 - 1), rgb)
    # occupancy against a triple loop
    occ = tx.occupancy(index, block=4)
    for bz in range(2):
        for by in range(2):
            for bx in range(2):
                blk = index[bz * 4 : bz * 4 + 4, by * 4 : by * 4 + 4, bx * 4 : bx * 4 + 4]
                assert occ[bz, by, bx] == (255 if blk.any() else 0)
    # table layout: id d at (d // W, d % W)
    table = rng.random((10000, 4)).astype(np.float32)
    img = tx.table_image(table)
    for d in (0, 1, 4095, 4096, 9999):
        np.testing.assert_array_equal(img[d // tx.TABLE_WIDTH, d % tx.TABLE_WIDTH], table[d])
    # mixture slot layout (two bytes per id: at most 65535 ids)
    ids, wts, f = brute_mixture(rng.integers(0, 9, size=(6, 6, 6)), 2, k=3)
    pl = tx.pack_level(ids, wts, f)
    assert pl.groups == 1 and pl.ids.shape == (3, 3, 12, 2) and pl.weights.shape == (3, 3, 3, 4)
    cz, cy, cx, k = 1, 2, 1, 2
    col = cx * 4 + k
    assert int(pl.ids[cz, cy, col, 0]) + 256 * int(pl.ids[cz, cy, col, 1]) == ids[cz, cy, cx, k]
    assert tx.pack_level(ids, wts, f, n_ids=70000).ids.shape == (3, 3, 12, 3)
    assert pl.weights[cz, cy, cx, k] == wts[cz, cy, cx, k]
    assert pl.weights[cz, cy, cx, 3] == 0  # padded slot


def test_block_segments_and_visibility_against_brute_force():
    rng = np.random.default_rng(4)
    index = rng.integers(0, 7, size=(13, 17, 9)).astype(np.uint32) * 70001  # ids above 2**16
    index[:8, :8, :8] = 5
    index[8:, 8:16, :8] = 0
    index[:8, 8:16, :4] = 9  # a single-id region that does not fill its block
    bs = tx.block_segments(index, block=8)
    assert bs.shape == (2, 3, 2)
    colors = np.zeros((int(index.max()) + 1, 4), np.float32)
    colors[[5, 140002], 3] = 0.5  # only these two ids are visible
    vis = tx.block_visibility(bs, colors)
    for b, (bz, by, bx) in enumerate(np.ndindex(*bs.shape)):
        blk = index[bz * 8 : bz * 8 + 8, by * 8 : by * 8 + 8, bx * 8 : bx * 8 + 8]
        ids = sorted(set(blk.ravel().tolist()) - {0})
        assert bs.ids[bs.indptr[b] : bs.indptr[b + 1]].tolist() == ids
        # and how many voxels of the block each holds
        assert bs.counts[bs.indptr[b] : bs.indptr[b + 1]].tolist() == [int((blk == i).sum()) for i in ids]
        # single id: the whole (padded) block holds one non-background id
        whole = blk.shape == (8, 8, 8) and len(ids) == 1 and np.all(blk == ids[0])
        assert bs.uniform[bz, by, bx] == (ids[0] if whole else 0)
        assert vis[bz, by, bx] == (255 if any(colors[i, 3] > 0 for i in ids) else 0)
    assert bs.uniform[0, 0, 0] == 5 and bs.uniform[0, 1, 0] == 0
    # the default 4^3 blocks of a uint16 index, and an empty volume
    small = tx.block_segments((index % 65535).astype(np.uint16))
    assert small.shape == (4, 5, 3) and small.indptr[-1] == small.ids.size == small.counts.size
    assert int(small.counts.sum()) == int(np.count_nonzero(index % 65535))
    empty = tx.block_segments(np.zeros((0, 5, 5), np.uint16))
    assert empty.shape == (0, 2, 2) and empty.ids.size == 0 and empty.indptr.tolist() == [0]


def test_block_run_levels_against_brute_force():
    rng = np.random.default_rng(3)
    shape = (9, 12, 7)
    visible = rng.random(shape) < 0.03
    visible[:8, :8] = False
    uniform = np.zeros(shape, np.uint32)
    uniform[rng.random(shape) < 0.3] = 4
    uniform[:4, 8:12, :4] = 9  # a 4^3 cube of one single id (level 2)
    uniform[4:6, 8:10, 4:6] = 9
    uniform[8, 8:10, 0:2] = 9  # a partial cube at the grid's edge: does not count
    visible[uniform == 9] = True
    uni_levels = tx.uniform_run_levels(uniform)
    out = tx.block_run_levels(visible, uniform, uni_levels)
    assert (out[:8, :8] == 3).all()  # an 8^3 cube of invisible blocks
    assert out[0, 8, 0] == 2 and out[4, 8, 4] == 1 and out[8, 8, 0] == 0

    def cube(arr, z, y, x, f):
        zz, yy, xx = z // f * f, y // f * f, x // f * f
        full = zz + f <= shape[0] and yy + f <= shape[1] and xx + f <= shape[2]
        return arr[zz : zz + f, yy : yy + f, xx : xx + f], full

    for z, y, x in np.ndindex(shape):
        if not visible[z, y, x]:
            # invisible: largest aligned cube (clipped to the grid) without a visible block
            kind = lambda c, full: not c.any()  # noqa: E731
        elif uniform[z, y, x]:
            # single id: largest aligned cube, whole inside the grid, of that id only
            kind = lambda c, full, u=uniform[z, y, x]: full and np.all(c == u)  # noqa: E731
        else:
            assert out[z, y, x] == tx.MIXED
            continue
        best = 0
        for s in range(1, tx.MAX_RUN_LEVEL + 1):
            f = 1 << s
            src = visible if not visible[z, y, x] else uniform
            c, full = cube(src, z, y, x, f)
            if not kind(c, full):
                break
            best = s
        assert out[z, y, x] == best, (z, y, x)


@pytest.mark.parametrize("shape", [(1, 1, 1), (9, 12, 7), (5, 3, 17), (33, 64, 65)])
def test_invisible_run_levels_kernel_equals_the_numpy_pyramid(shape):
    """The numba kernel of the colour-dependent run levels against the numpy pyramid
    (itself checked against brute force above), over sparse to full visibility."""
    rng = np.random.default_rng(len(shape) + shape[0])
    for p in (0.0, 0.001, 0.03, 0.5, 1.0):
        inv = rng.random(shape) >= p
        inv[: shape[0] // 2, : shape[1] // 2] = True
        expected = tx._pyramid_levels(inv, tx.MAX_RUN_LEVEL, tx._all_invisible)
        got = tx._invisible_levels(np.ascontiguousarray(inv), tx.MAX_RUN_LEVEL)
        assert got.dtype == np.uint8
        np.testing.assert_array_equal(got, expected)


def test_invisible_column_runs_against_brute_force():
    rng = np.random.default_rng(1)
    vis = rng.random((6, 30, 9)) < 0.08
    out = tx.invisible_column_runs(vis)
    assert (out[..., 1] & 15).max() == tx.MAX_COLUMN_RUN  # long runs along y are capped
    for z, y, x in np.ndindex(vis.shape):
        for c, ax in ((0, 2), (1, 1), (2, 0)):  # channel = data axis x, y, z
            v = int(out[z, y, x, c])
            if vis[z, y, x]:
                assert v == 0
                continue
            for sgn, got in ((1, v & 15), (-1, v >> 4)):
                # walk until a visible block; beyond the grid counts as invisible
                k, p = 0, [z, y, x]
                while k < tx.MAX_COLUMN_RUN:
                    p[ax] += sgn
                    if 0 <= p[ax] < vis.shape[ax] and vis[tuple(p)]:
                        break
                    k += 1
                assert got == k, (z, y, x, c, sgn)


@pytest.mark.parametrize("mode", ["translucent", "first_hit"])
def test_oblique_rays_with_runs_match_plain_sampling(view_canvas, mode):
    """Oblique perspective rays: cube and column jumps skip nothing visible.

    The reference ray caster only does axis views, so the truth here is the
    same visual compiled without block runs (one sample per lattice point).
    """
    from vispy import scene

    from napari_volume_puzzle.render import LabelVolume

    rng = np.random.default_rng(8)
    coarse = rng.integers(1, 201, size=(6, 6, 6))
    index = np.kron(coarse, np.ones((4, 4, 4), int))[:22, :23, :21].astype(np.uint32)
    index[rng.random(index.shape) < 0.02] = 0  # some mixed blocks
    colors = random_colors(200, seed=9, alpha=(0.05, 0.5))
    colors[rng.random(201) < 0.85, 3] = 0.0
    camera = scene.TurntableCamera(fov=40, elevation=27, azimuth=33, distance=36, center=(10, 11, 10.5))
    canvas, view = view_canvas((96, 96), camera)
    vis = LabelVolume(index, colors, mode=mode, parent=view.scene)
    vis.set_gl_state(
        "translucent", cull_face=False, blend_func=("src_alpha", "one_minus_src_alpha", "one", "one_minus_src_alpha")
    )
    assert vis._skip_empty and (vis._block_vis == 0).mean() > 0.2
    runs = canvas.render().astype(np.float64) / 255.0
    vis._skip_empty = False
    vis._update_shader()
    plain = canvas.render().astype(np.float64) / 255.0
    assert plain[..., 3].mean() > 0.2  # something is drawn
    mad = np.abs(runs - plain).mean(axis=(0, 1))
    assert np.all(mad <= TOL), mad


@pytest.mark.parametrize("camera_kind", ["turntable", "inside", "arcball"])
@pytest.mark.parametrize("mode", ["translucent", "first_hit"])
def test_face_culling_keeps_every_pixel(view_canvas, monkeypatch, camera_kind, mode):
    """Culling the near side of the box changes no pixel: perspective and orthographic
    views, a camera inside the volume, and mirrored transforms (the culled side flips)."""
    from vispy import scene
    from vispy.visuals.transforms import STTransform

    from napari_volume_puzzle.render import LabelVolume
    from napari_volume_puzzle.render import visual as visual_mod

    index = random_volume((14, 15, 13), n=30, seed=4)
    colors = random_colors(30, seed=6, alpha=(0.1, 0.6))
    centre = (6.0, 7.0, 6.5)  # of the box, scene (x, y, z)
    if camera_kind == "inside":  # the eye inside the box: its near side is clipped anyway
        camera = scene.TurntableCamera(fov=60, elevation=10, azimuth=20, distance=3, center=centre)
    elif camera_kind == "arcball":
        camera = scene.ArcballCamera(fov=0, center=centre, scale_factor=30)
    else:
        camera = scene.TurntableCamera(fov=40, elevation=27, azimuth=33, distance=40, center=centre)
    canvas, view = view_canvas((96, 96), camera)
    vis = LabelVolume(index, colors, mode=mode, parent=view.scene)
    real = visual_mod.face_culling
    sides = []
    for mirror in ((1, 1, 1), (-1, 1, 1), (1, -1, -1), (1, 1, -1)):
        # mirrored about the box centre, so that the view keeps seeing it
        vis.transform = STTransform(scale=mirror, translate=tuple(c * (1 - m) for c, m in zip(centre, mirror)))
        monkeypatch.setattr(visual_mod, "face_culling", real)
        culled = canvas.render()
        sides.append(vis._vshare.gl_state["cull_face"])
        monkeypatch.setattr(visual_mod, "face_culling", lambda to_framebuffer: False)
        both = canvas.render()
        assert vis._vshare.gl_state["cull_face"] is False
        assert (both[..., :3].max(axis=-1) > 0).mean() > 0.1, mirror  # something is drawn
        np.testing.assert_array_equal(culled, both, err_msg=str(mirror))
    # one mirror flips the culled side, two keep it
    assert sides[0] in ("front", "back") and sides[1] != sides[0] and sides[2] == sides[0] and sides[3] == sides[1]
    vis.parent = None


def test_face_culling_of_degenerate_or_odd_transforms():
    from vispy.visuals.transforms import STTransform

    from napari_volume_puzzle.render.visual import face_culling

    class Matrix:  # vispy's MatrixTransform refuses singular matrices
        def __init__(self, m):
            self.m = m

        def map(self, coords):
            return np.asarray(coords) @ self.m

    assert face_culling(STTransform(scale=(2, 3, 4))) in ("front", "back")
    assert face_culling(STTransform(scale=(2, 3, 4))) != face_culling(STTransform(scale=(-2, 3, 4)))
    assert face_culling(Matrix(np.diag([2.0, 3.0, 1e-6, 1.0]))) == face_culling(STTransform(scale=(2, 3, 4)))
    flat = np.eye(4)
    flat[2, 2] = 0.0  # every point onto one plane: no side to tell
    assert face_culling(Matrix(flat)) is False
    nan = np.eye(4)
    nan[0, 0] = np.nan
    assert face_culling(Matrix(nan)) is False


def test_colour_driven_runs_switch_on_and_off(canvas_factory):
    """A volume without empty or single-id blocks: runs only while colours hide blocks."""
    rng = np.random.default_rng(12)
    index = rng.integers(1, 31, size=(10, 12, 11)).astype(np.uint16)  # every block mixed
    colors = random_colors(30, seed=4, alpha=(0.1, 0.5))
    _crop, _, vis, canvas = render_axis(canvas_factory, index, colors)
    assert not vis._skip_empty
    faded = colors.copy()
    faded[1:, 3] = 0.0
    faded[3, 3] = 0.6  # one visible segment: most blocks invisible
    for table, runs in ((faded, True), (colors, False)):
        vis.set_colors(table)
        assert vis._skip_empty == runs
        img = canvas.render().astype(np.float64)[4:-4, 4:-4] / 255.0
        ref = raycast_reference(index, table)
        assert ref[..., 3].max() > 0.3
        assert np.all(np.abs(img - upsample(ref, 8)).mean(axis=(0, 1)) <= TOL), runs


def test_runs_pay_counts_skippable_and_large_faint_single_id_blocks():
    """The decision rule against counts made by hand: empty / invisible blocks in any mode,
    large single-id cubes of faint segments in translucent mode only, with hysteresis."""
    rng = np.random.default_rng(3)
    # 8 x 8 x 8 blocks; segment 1 fills the lower half in 16-voxel cubes (level 2)
    uniform = np.zeros((8, 8, 8), np.uint32)
    uniform[:4] = 1
    uniform[4:, :, :2] = rng.integers(2, 5, size=(4, 8, 2))  # lone single-id blocks
    levels = tx.uniform_run_levels(uniform)
    assert (levels[:4] == 2).all() and (levels[4:] < 2).all()
    big = tx.large_single_counts(uniform, levels, 4)
    assert [a.tolist() for a in big] == [[1], [256]]  # brute force: the 4 x 8 x 8 blocks of segment 1
    visible = np.ones((8, 8, 8), np.uint8)
    table = np.ones((5, 4), np.float32)
    for a1, mode, thick, expect in (
        (0.1, "translucent", 1.0, True),  # half the blocks: faint cubes a ray crosses
        (0.1, "first_hit", 1.0, False),  # a first hit stops at the first sample anyway
        (0.6, "translucent", 1.0, False),  # too opaque to cross 16 voxels
        (0.1, "translucent", 4.0, False),  # 0.1 per quarter voxel: 0.34 per voxel
        (0.0, "translucent", 1.0, False),  # invisible but still listed as visible blocks
    ):
        table[1, 3] = a1
        assert tx.runs_pay(visible, big, table, mode, thick, now=False) is expect, (a1, mode, thick)
    # empty / invisible share: on at 5 %, stays on down to 1 %, any mode
    for share, now, expect in ((0.06, False, True), (0.03, False, False), (0.03, True, True), (0.005, True, False)):
        vis = np.ones(10_000, np.uint8)
        vis[: int(share * vis.size)] = 0
        for mode in ("translucent", "first_hit"):
            none = (np.zeros(0, np.int64), np.zeros(0, np.int64))
            assert tx.runs_pay(vis, none, table, mode, 1.0, now) is expect, (share, now, mode)
    # the large-cube share's hysteresis: on at a third, stays on down to a quarter
    table[1, 3] = 0.1
    part = (big[0], np.array([int(0.3 * visible.size)]))
    assert not tx.runs_pay(visible, part, table, "translucent", 1.0, now=False)
    assert tx.runs_pay(visible, part, table, "translucent", 1.0, now=True)


def test_runs_follow_the_mode_and_the_colours_of_large_cells(canvas_factory):
    """Large single-id cubes: runs compiled in for faint colours in translucent mode only,
    and the picture equals the reference ray caster's either way."""
    rng = np.random.default_rng(21)
    coarse = rng.integers(1, 5, size=(2, 2, 2))
    index = np.kron(coarse, np.ones((16, 16, 16), int)).astype(np.uint16)  # 16-voxel cells
    index[0, 0, :3] = 5  # a few mixed blocks
    faint = random_colors(5, seed=2, alpha=(0.05, 0.2))
    opaque = random_colors(5, seed=2, alpha=(0.6, 0.9))
    _crop, _, vis, canvas = render_axis(canvas_factory, index, faint, s=2)
    assert vis._skip_empty
    for table, mode, runs in (
        (faint, "first_hit", False),
        (opaque, "translucent", False),
        (faint, "translucent", True),
    ):
        vis.set_colors(table)
        vis.mode = mode
        assert vis._skip_empty is runs, (mode, runs)
        img = canvas.render().astype(np.float64)[4:-4, 4:-4] / 255.0
        ref = raycast_reference(index, table, mode=mode)
        assert ref[..., 3].max() > 0.3
        assert np.all(np.abs(img - upsample(ref, 2)).mean(axis=(0, 1)) <= TOL), (mode, runs)


# --------------------------------------------------------------- shading and outlines
@pytest.mark.parametrize(
    "mode,shading,outline,axis,reverse,level",
    [
        ("translucent", "boundary", False, 0, False, 0),
        ("translucent", "boundary", False, 2, True, 0),
        ("translucent", "none", True, 1, False, 0),
        ("translucent", "boundary", True, 0, True, 0),
        ("translucent", "boundary", True, 0, False, 1),
        ("first_hit", "none", True, 0, False, 0),
        ("first_hit", "none", True, 2, True, 0),
        ("first_hit", "none", False, 0, False, 1),
        ("first_hit", "none", True, 1, False, 1),
    ],
)
def test_shading_and_outline_match_reference(canvas_factory, mode, shading, outline, axis, reverse, level):
    index = random_volume((11, 13, 15), n=30, seed=5 + axis, empty_fraction=0.4)
    colors = random_colors(30, seed=3)
    colors[1:5, 3] = 0.0  # invisible segments
    colors[6, 3] = 1.0
    index[2:9, 3:11, 4:12] = 9  # a large segment: runs of single-id blocks
    levels = [brute_mixture(index, 2)]
    kw = dict(axis=axis, reverse=reverse, mode=mode, shading=shading, outline=outline)
    crop, _, vis, _ = render_axis(canvas_factory, index, colors, levels=levels, level=level, **kw)
    assert vis._shader_key[3:5] == (mode == "translucent" and shading == "boundary", outline)
    ref = raycast_reference(index, colors, level=level, levels=levels, **kw)
    mad = np.abs(crop - upsample(ref, 8)).mean(axis=(0, 1))
    assert np.all(mad <= TOL), mad
    if mode == "translucent" or outline:  # the option changes the picture
        plain = raycast_reference(index, colors, level=level, levels=levels, axis=axis, reverse=reverse, mode=mode)
        assert np.abs(plain - ref).max() > 0.05


def test_first_hit_shades_the_segment_not_the_alpha_step(canvas_factory):
    """A large cube seen in first hit, in a dense neighbour of the same opacity.

    The face of the cube is one flat-lit colour and its rim (the voxels next to
    the neighbour) is lit by the cube's own side normal. The old rule (the
    gradient of the level-0 alpha) saw no step between the equal alphas and drew
    no rim, and where alphas differed it shaded by the alpha step instead.
    """
    index = np.full((12, 16, 16), 2, np.uint8)  # a dense neighbour all around
    index[3:12, 3:13, 3:13] = 1
    index[0:3, :, :] = 3  # an invisible layer in front
    colors = np.array([[0, 0, 0, 0], [0.9, 0.5, 0.1, 0.8], [0.2, 0.6, 0.9, 0.8], [1, 1, 1, 0]], np.float32)
    crop, *_ = render_axis(canvas_factory, index, colors, mode="first_hit", s=6)
    ref = raycast_reference(index, colors, mode="first_hit")
    assert np.all(np.abs(crop - upsample(ref, 6)).mean(axis=(0, 1)) <= TOL)
    # the face of the cube, its rim excluded: exactly the flat-lit colour
    inner = crop[4 * 6 : 12 * 6, 4 * 6 : 12 * 6, :3]
    assert np.abs(inner - colors[1, :3]).max() <= 2 / 255
    np.testing.assert_allclose(ref[4:12, 4:12, :3], np.broadcast_to(colors[1, :3], (8, 8, 3)), atol=1e-12)
    # the rim (an edge voxel, not a corner): normal (z, lateral) -> |cos| = 1 / sqrt(2)
    rim = colors[1, :3] * (AMBIENT + DIFFUSE / np.sqrt(2))
    np.testing.assert_allclose(ref[3, 6, :3], rim, atol=1e-12)
    assert np.abs(crop[3 * 6 + 3, 6 * 6 + 3, :3] - rim).max() <= 2 / 255
    # the neighbour's face away from the cube is flat lit too
    assert np.abs(crop[6:12, 6:-6, :3] - colors[2, :3]).max() <= 2 / 255


@pytest.mark.parametrize("mode", ["translucent", "first_hit"])
def test_oblique_shading_with_runs_matches_plain_sampling(view_canvas, mode):
    """Oblique perspective rays with shading and outline: runs skip nothing shaded."""
    from vispy import scene

    from napari_volume_puzzle.render import LabelVolume

    rng = np.random.default_rng(4)
    coarse = rng.integers(1, 41, size=(6, 6, 6))
    index = np.kron(coarse, np.ones((4, 4, 4), int))[:22, :23, :21].astype(np.uint32)
    index[rng.random(index.shape) < 0.02] = 0
    colors = random_colors(40, seed=6, alpha=(0.05, 0.5))
    colors[rng.random(41) < 0.5, 3] = 0.0
    camera = scene.TurntableCamera(fov=40, elevation=27, azimuth=33, distance=36, center=(10, 11, 10.5))
    canvas, view = view_canvas((96, 96), camera)
    vis = LabelVolume(index, colors, mode=mode, shading="boundary", outline=True, parent=view.scene)
    vis.set_gl_state(
        "translucent", cull_face=False, blend_func=("src_alpha", "one_minus_src_alpha", "one", "one_minus_src_alpha")
    )
    assert vis._skip_empty
    runs = canvas.render().astype(np.float64) / 255.0
    vis._skip_empty = False
    vis._update_shader()
    plain = canvas.render().astype(np.float64) / 255.0
    assert plain[..., 3].mean() > 0.2
    mad = np.abs(runs - plain).mean(axis=(0, 1))
    assert np.all(mad <= TOL), mad


def test_shading_and_outline_arguments(canvas_factory):
    from napari_volume_puzzle.render import LabelVolume

    index = np.ones((4, 4, 4), np.uint8)
    colors = np.array([[0, 0, 0, 0], [1, 0, 0, 0.5]], np.float32)
    vis = LabelVolume(index, colors)
    assert (vis.shading, vis.outline) == ("none", False)
    assert vis._shader_key[3:5] == (False, False)
    vis.shading = "boundary"
    vis.outline = True
    assert vis._shader_key[3:5] == (True, True)
    vis.mode = "first_hit"  # first hit always shades: the key does not carry it
    assert vis._shader_key[3:5] == (False, True)
    with pytest.raises(ValueError, match="shading"):
        vis.shading = "phong"
    with pytest.raises(ValueError, match="outline"):
        vis.outline = "yes"


# --------------------------------------------------------------------------- reduced level 0
@pytest.mark.parametrize(
    ("mode", "shading", "axis", "reverse"),
    [("translucent", "none", 0, False), ("translucent", "boundary", 2, True), ("first_hit", "none", 1, False)],
)
def test_reduced_level_0_draws_in_data_coordinates(canvas_factory, mode, shading, axis, reverse):
    """A reduced index (each voxel an f^3 block of the data, f = 2) drawn with
    ``voxel_factor=2`` under the data's own transform: it fills the full volume's box and
    equals the CPU reference of the reduced index, each of its voxels 2 data voxels wide."""
    from napari_volume_puzzle.render.mixture import mode_downsample

    data = random_volume((22, 26, 30), n=30, seed=11 + axis, empty_fraction=0.4)
    reduced = mode_downsample(data, 2)  # (11, 13, 15)
    colors = random_colors(30, seed=4)
    colors[7, 3] = 1.0
    levels = [brute_mixture(reduced, 2)]
    s, m = 4, 4  # pixels per data voxel, margin
    lateral = [a for a in range(3) if a != axis]
    h, w = data.shape[lateral[0]], data.shape[lateral[1]]
    canvas = canvas_factory((w * s + 2 * m, h * s + 2 * m))
    from napari_volume_puzzle.render import LabelVolume

    vis = LabelVolume(reduced, colors, levels, parent=canvas.scene, mode=mode, shading=shading, voxel_factor=2)
    assert vis.voxel_factor == 2
    assert [vis._compute_bounds(a, None) for a in range(3)] == [(0, 30), (0, 26), (0, 22)]
    vis.transform = _axis_transform(data.shape, axis, reverse, s, m)  # the data's transform
    vis.set_gl_state(
        "translucent", cull_face=False, blend_func=("src_alpha", "one_minus_src_alpha", "one", "one_minus_src_alpha")
    )
    img = canvas.render().astype(np.float64) / 255.0
    crop = img[m : m + h * s, m : m + w * s]
    ref = raycast_reference(reduced, colors, axis=axis, reverse=reverse, mode=mode, shading=shading, levels=levels)
    exp = upsample(ref, 2 * s)
    assert crop.shape == exp.shape
    mad = np.abs(crop - exp).mean(axis=(0, 1))
    assert np.all(mad <= TOL), mad
    assert exp[..., 3].mean() > 0.3
    outside = np.ones(img.shape[:2], bool)
    outside[m : m + h * s, m : m + w * s] = False
    assert img[outside].max() == 0.0  # the box is the data's, not twice as large or half
    # set_data keeps the factor unless told otherwise; factor 1 draws the reduced index small
    vis.set_data(reduced, levels=levels)
    assert vis.voxel_factor == 2
    vis.set_data(reduced, levels=levels, voxel_factor=1)
    small = canvas.render().astype(np.float64) / 255.0
    assert small[m + h * s // 2 + 2 :, :, 3].max() == 0.0 or small[:, m + w * s // 2 + 2 :, 3].max() == 0.0
    with pytest.raises(ValueError, match="voxel_factor"):
        vis.set_data(reduced, voxel_factor=0)
    vis.parent = None


# --------------------------------------------------------------------------- opacity unit
@pytest.mark.parametrize("depth", [128, 512])
def test_faint_context_stays_faint_at_any_depth_with_the_volume_unit(canvas_factory, depth):
    """One segment at opacity 1 behind a dense crowd of others at 0.02, three quarters of
    the volume deep. Per *voxel* (the default unit) the crowd's haze hides the segment at
    512 voxels; per reference thickness of an eighth of the volume (``opacity_unit=
    "volume"``) the whole depth is 8 thicknesses, so the crowd keeps at least 0.98^8 = 85 %
    of what lies behind it at every depth. Threshold: a highlighted pixel "keeps its own
    colour" when it is within 0.2 (RGB, max channel) of it: at most a fifth of haze, which
    the bound leaves room for (15 % and the crowd's own colours)."""
    from napari_volume_puzzle.render._limits import length_scale

    rng = np.random.default_rng(depth)
    coarse = rng.integers(2, 60, size=(depth // 4, 6, 6))
    index = np.kron(coarse, np.ones((4, 4, 4), int)).astype(np.uint16)  # dense: no background
    index[3 * depth // 4 :, 6:18, 6:18] = 1  # the highlighted segment, far behind the crowd
    colors = random_colors(60, seed=7, alpha=(0.02, 0.02))
    colors[1] = (1.0, 0.0, 0.0, 1.0)
    colors[2:, 0] *= 0.5  # the crowd is less red than the segment
    own = np.zeros((24, 24), bool)
    own[6:18, 6:18] = True
    near = {}
    for unit in ("voxel", "volume"):
        scale = length_scale(unit, index.shape, (1.0, 1.0, 1.0))
        crop, _, vis, _ = render_axis(canvas_factory, index, colors, s=4, length_scale=scale)
        px = crop.reshape(24, 4, 24, 4, 4)[:, 2, :, 2, :]  # one pixel per voxel column
        rgb = px[..., :3] / np.maximum(px[..., 3:4], 1e-6)  # straight colour of the composite
        near[unit] = float((np.abs(rgb[own] - colors[1, :3]).max(axis=1) <= 0.2).mean())
        vis.parent = None
    assert near["volume"] >= 0.9, near
    if depth == 512:
        assert near["voxel"] <= 0.1, near  # the haze the unit exists for
