"""GPU limits and the texture budget: volumes that do not fit are drawn at a reduced level 0.

Three kinds of truth: the budget's texture list against the textures the visual really
creates (GL); the driver's own answer for texture sizes (proxy textures, then a real
allocation); and, in napari, volumes too large for llvmpipe (2048 x 512 x 512 and 1024^3
uint32, ~1e4 segments with ids above 65535) drawn without a GL error, in the place and
colours of napari's own rendering of the reduced volume.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import canvas_pixels
from napari_volume_puzzle.render.gpu import GLLimits, reduced_shape, reduction_factor, volume_textures

MiB = 2**20


# --------------------------------------------------------------------------- pure budget
def test_reduction_factor_is_the_smallest_that_fits():
    per_texture = GLLimits("test", max_3d_texture_size=2048, max_texture_bytes=512 * MiB)
    assert reduction_factor((512, 512, 512), per_texture) == (1, None)  # 512 MiB exactly
    f, why = reduction_factor((513, 512, 512), per_texture)
    assert f == 2 and "index texture" in why
    # the extent limit: 4096 long needs 2 even with bytes to spare
    long_axis = GLLimits("test", 2048, 2**40)
    assert reduction_factor((4096, 64, 64), long_axis)[0] == 2
    assert "longer than the driver's 2048" in reduction_factor((4096, 64, 64), long_axis)[1]
    # factor 3 when 2 is not enough: ceil(1500 / 2)^3 * 4 B > 256 MiB >= ceil(1500 / 3)^3 * 4 B
    assert reduction_factor((1500, 1500, 1500), GLLimits("t", 2048, 512 * MiB))[0] == 3
    # a total budget from the free memory the driver reports: half of it
    reported = GLLimits("t", 16384, 2**40, free_memory_bytes=1024 * MiB)
    assert reported.budget() == 512 * MiB
    total = volume_textures((512, 512, 512)).total_bytes
    assert total > 512 * MiB and reduction_factor((512, 512, 512), reported)[0] == 2
    assert "exceed the budget" in reduction_factor((512, 512, 512), reported)[1]
    assert reduction_factor((512, 512, 512), reported, budget_bytes=total)[0] == 1
    assert reduction_factor((512, 512, 512), None) == (1, None)  # unknown limits: as it is
    with pytest.raises(ValueError, match="does not fit the GPU"):
        reduction_factor((2048, 2048, 2048), GLLimits("t", 2048, MiB))


def test_brute_force_smallest_factor():
    """Against a brute-force search over factors with the texture list itself."""
    limits = GLLimits("t", 700, 96 * MiB)
    for shape in [(300, 300, 300), (1200, 200, 100), (64, 64, 2000), (700, 700, 1)]:
        fits = [
            f
            for f in range(1, 17)
            if all(
                max(s) <= 700 and np.prod(s) * 4 <= 96 * MiB
                for s in volume_textures(reduced_shape(shape, f)).shapes.values()
            )
        ]
        assert reduction_factor(shape, limits)[0] == fits[0], shape


@pytest.mark.gl
def test_volume_textures_are_the_visuals(gl_canvas):
    """The budget lists exactly the 3D textures the visual uploads, at their sizes (with
    as many coarse levels as the pyramid has; the budget plans for ``max_gpu_levels``, an
    upper bound for a pyramid with fewer)."""
    from napari_volume_puzzle.render import LabelVolume, build_mixture_pyramid, dense_index

    rng = np.random.default_rng(0)
    data = np.kron(rng.integers(0, 50, size=(5, 9, 7)), np.ones((7, 7, 7), int))[:33, :61, :45]
    dense = dense_index(data)
    pyramid = build_mixture_pyramid(dense)
    node = LabelVolume(dense.index, np.ones((dense.n + 1, 4), np.float32), pyramid, parent=gl_canvas.scene)
    assert node.n_levels == len(pyramid.levels) == 2
    planned = volume_textures(dense.index.shape, n_levels=len(pyramid.levels))
    real = {"index": node._index_tex, "blocks": node._block_tex, "columns": node._column_tex}
    for k, (ids, wts) in enumerate(node._level_tex[: node.n_levels], start=1):
        real[f"ids_{k}"], real[f"weights_{k}"] = ids, wts
    assert set(planned.shapes) == set(real)
    for name, tex in real.items():
        assert planned.shapes[name] == tuple(tex.shape[:3]), name
    node.parent = None


# --------------------------------------------------------------------------- the driver
@pytest.fixture(scope="module")
def gl_canvas():
    from conftest import _require_display

    _require_display()
    from vispy import app, scene

    app.use_app("pyqt6")
    canvas = scene.SceneCanvas(size=(64, 64), show=True, keys=None)
    yield canvas
    canvas.close()


@pytest.mark.gl
def test_query_matches_the_drivers_own_answers(gl_canvas):
    """The byte limit is the edge of what the driver accepts: a proxy one slice larger is
    refused, and a real texture of the accepted size allocates without a GL error."""
    from OpenGL import GL as gl

    from napari_volume_puzzle.render.gpu import _proxy_accepts, gl_limits, query_gl_limits

    gl_canvas.set_current()
    limits = query_gl_limits()
    assert limits.renderer and limits.max_3d_texture_size >= 256
    side = min(2048, limits.max_3d_texture_size)
    depth = limits.max_texture_bytes // (side * side * 4)
    assert _proxy_accepts(gl, depth, side)
    if depth < limits.max_3d_texture_size:
        assert not _proxy_accepts(gl, depth + 1, side)
    assert gl_limits(gl_canvas) == limits and gl_limits(ask=False) == limits  # asked once, kept
    if "llvmpipe" in limits.renderer:  # Mesa refuses 2 GiB: the abort of a 2048 x 512 x 512 index
        assert limits.free_memory_bytes is None
        assert limits.max_texture_bytes < 2048 * MiB
        assert reduction_factor((2048, 512, 512), limits)[0] == 2


def test_texture_budget_caps_the_driver_and_reads_the_environment(monkeypatch):
    from napari_volume_puzzle.render import gpu

    big = GLLimits("t", 16384, 2**40, free_memory_bytes=4096 * MiB)
    monkeypatch.delenv(gpu.BUDGET_ENV, raising=False)
    assert gpu.texture_budget() is None and big.budget() == 2048 * MiB
    try:
        gpu.set_texture_budget(100 * MiB)
        assert big.budget() == 100 * MiB and big.budget(50 * MiB) == 50 * MiB  # the smaller wins
        assert GLLimits("t", 2048, 2**40).budget() == 100 * MiB  # no report: the cap alone
        f, why = reduction_factor((512, 512, 512), big)
        assert volume_textures(reduced_shape((512,) * 3, f)).total_bytes <= 100 * MiB
        assert volume_textures(reduced_shape((512,) * 3, f - 1)).total_bytes > 100 * MiB  # the smallest f
        assert "exceed the budget of 100 MiB" in why
        monkeypatch.setenv(gpu.BUDGET_ENV, "1")
        assert gpu.texture_budget() == 100 * MiB  # the call wins over the environment
        gpu.set_texture_budget(None)
        assert gpu.texture_budget() == 1 * MiB and big.budget() == 1 * MiB
        monkeypatch.setenv(gpu.BUDGET_ENV, "0.5")
        assert gpu.texture_budget() == MiB // 2
        monkeypatch.setenv(gpu.BUDGET_ENV, "lots")
        assert gpu.texture_budget() is None  # with a warning
        for bad in (0, -5, True):
            with pytest.raises(ValueError, match="texture budget"):
                gpu.set_texture_budget(bad)
    finally:
        gpu.set_texture_budget(None)


# --------------------------------------------------------------------------- in napari
def _big_volume(shape, seed=0):
    """~1e4 segments (ids above 65535) in 8^3 blocks, a quarter of the volume empty."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(1, 10_000, size=tuple(s // 8 for s in shape)).astype(np.uint32) + 70_000
    data = coarse.repeat(8, 0).repeat(8, 1).repeat(8, 2)
    data[:, :, : shape[2] // 4] = 0
    return data


@pytest.mark.gl
@pytest.mark.slow
@pytest.mark.parametrize("shape", [(2048, 512, 512), (1024, 1024, 1024)], ids=["2048x512x512", "1024^3"])
def test_volume_over_the_gpu_limit_renders_reduced(shown_viewer, shape):
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari._private import resize_window, scene_canvas_of, vispy_layer_of
    from napari_volume_puzzle._napari.colors import apply_segment_colors
    from napari_volume_puzzle.render.gpu import gl_limits
    from napari_volume_puzzle.render.mixture import mode_downsample

    limits = gl_limits(scene_canvas_of(shown_viewer))  # asked in napari's own context
    assert limits is not None
    factor, _ = reduction_factor(shape, limits)
    if factor == 1:
        pytest.fail(f"{limits.renderer} holds a {shape} volume: this test needs a driver that does not", pytrace=False)
    from napari.utils.notifications import notification_manager

    viewer = shown_viewer
    resize_window(viewer, 480, 400)
    data = _big_volume(shape)
    layer = viewer.add_labels(data, opacity=1.0)  # in 2D: napari uploads one slice
    start = len(notification_manager.records)
    pv = vp.add_puzzle_volume(viewer, layer)
    viewer.dims.ndisplay = 3
    img = canvas_pixels(viewer)
    node = vispy_layer_of(viewer, pv.layer).node
    assert type(node).__name__ == "LabelVolume" and node.voxel_factor == factor
    assert pv.layer.puzzle_gl_failure is None and pv.layer.puzzle_reduction[0] == factor
    assert pv.dense.index.shape == reduced_shape(shape, factor)
    notices = [str(n.message) for n in notification_manager.records[start:]]
    assert any(f"1/{factor} resolution" in m and "larger than the driver accepts" in m for m in notices), notices
    assert data.dtype == np.uint32 and pv.layer.data is data  # the user's data is untouched

    # napari's own rendering of the reduced volume (it fits) at the reduced voxel size
    reduced = mode_downsample(data, factor)
    ids = pv.dense.ids
    rgba = pv.layer.puzzle_table[1:]
    pv.layer.visible = False
    ref_layer = viewer.add_labels(
        reduced, scale=(factor,) * 3, translate=((factor - 1) / 2,) * 3, opacity=1.0, blending="translucent"
    )
    ref_layer.rendering = "translucent"  # napari's flat first hit (its default shades)
    apply_segment_colors(ref_layer, ids, rgba)
    ref = canvas_pixels(viewer)
    drawn, expected = img[..., :3].max(axis=2) > 0, ref[..., :3].max(axis=2) > 0
    assert expected.sum() > 0.05 * expected.size
    iou = (drawn & expected).sum() / (drawn | expected).sum()
    assert iou > 0.97, iou  # the same box on screen: the reduced index is drawn in data coordinates
    both = drawn & expected
    close = np.abs(img[both, :3].astype(int) - ref[both, :3].astype(int)).max(axis=1) <= 40
    assert close.mean() > 0.8, close.mean()  # the same segments in front, in their colours
    viewer.layers.remove(ref_layer)
    pv.remove()
