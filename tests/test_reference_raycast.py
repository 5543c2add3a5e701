"""The CPU reference ray caster against analytic cases and a scalar brute force (no GL)."""

from __future__ import annotations

import numpy as np
import pytest

from napari_volume_puzzle.render.reference import AMBIENT, DIFFUSE, OPAQUE, raycast_reference


def _lattice(depth, step):
    n = max(int(np.floor(depth / step + 0.5)), 1)
    return n, depth / n


def test_uniform_slab_matches_beer_lambert():
    depth, a = 15, 0.04
    index = np.ones((depth, 4, 5), np.uint8)
    colors = np.array([[0, 0, 0, 0], [0.2, 0.6, 1.0, a]])
    for step in (0.8, 0.37, 2.0):
        img = raycast_reference(index, colors, relative_step_size=step)
        alpha = 1 - (1 - a) ** depth  # opacity per voxel length, independent of the step
        assert img.shape == (4, 5, 4)
        np.testing.assert_allclose(img[..., 3], alpha, rtol=1e-12)
        np.testing.assert_allclose(
            img[..., :3], np.broadcast_to(np.array([0.2, 0.6, 1.0]) * alpha, (4, 5, 3)), rtol=1e-12
        )


def test_early_termination_stops_above_threshold():
    depth, a, step = 15, 0.5, 0.8
    index = np.ones((depth, 2, 2), np.uint8)
    colors = np.array([[0, 0, 0, 0], [1, 1, 1, a]])
    img = raycast_reference(index, colors, relative_step_size=step)
    n, h0 = _lattice(depth, step)
    k = next(k for k in range(1, n + 1) if 1 - (1 - a) ** (k * h0) > OPAQUE)
    assert k < n
    np.testing.assert_allclose(img[..., 3], 1 - (1 - a) ** (k * h0), rtol=1e-12)


def test_front_to_back_order_and_reverse():
    index = np.zeros((9, 3, 3), np.uint8)
    index[:3] = 1  # front (low z): opaque red
    index[3:] = 2  # behind: green
    colors = np.array([[0, 0, 0, 0], [1, 0, 0, 1], [0, 1, 0, 1]])
    fwd = raycast_reference(index, colors)
    rev = raycast_reference(index, colors, reverse=True)
    np.testing.assert_allclose(fwd[..., :3], np.broadcast_to([1, 0, 0], fwd[..., :3].shape))
    np.testing.assert_allclose(rev[..., :3], np.broadcast_to([0, 1, 0], rev[..., :3].shape))
    # reverse == the flipped volume seen forwards
    rng = np.random.default_rng(0)
    vol = rng.integers(0, 6, size=(7, 5, 6))
    cols = rng.random((6, 4))
    for axis in range(3):
        np.testing.assert_allclose(
            raycast_reference(vol, cols, axis=axis, reverse=True),
            raycast_reference(np.flip(vol, axis), cols, axis=axis),
        )


def test_axes_are_transposes():
    rng = np.random.default_rng(1)
    vol = rng.integers(0, 6, size=(7, 5, 9))
    cols = rng.random((6, 4)) * [1, 1, 1, 0.4]
    along_x = raycast_reference(vol, cols, axis=2)
    assert along_x.shape == (7, 5, 4)  # (z, y)
    np.testing.assert_allclose(along_x, raycast_reference(np.transpose(vol, (2, 0, 1)), cols, axis=0))
    along_y = raycast_reference(vol, cols, axis=1)
    assert along_y.shape == (7, 9, 4)  # (z, x)
    np.testing.assert_allclose(along_y, raycast_reference(np.transpose(vol, (1, 0, 2)), cols, axis=0))


def _scalar_translucent(index, colors, step):
    """One ray at a time, one sample at a time (independent brute force)."""
    depth, hh, ww = index.shape
    n, h0 = _lattice(depth, step)
    out = np.zeros((hh, ww, 4))
    for r in range(hh):
        for c in range(ww):
            acc_c, acc_a = np.zeros(3), 0.0
            for i in range(n):
                if acc_a > OPAQUE:
                    break
                z = -0.5 + (i + 0.5) * h0
                label = index[int(np.floor(z + 0.5)), r, c]
                if label == 0:
                    continue
                col, a = colors[label, :3], colors[label, 3]
                if a <= 0:
                    continue
                a_step = 1.0 - (1.0 - a) ** h0
                acc_c += (1 - acc_a) * a_step * col
                acc_a += (1 - acc_a) * a_step
            out[r, c, :3], out[r, c, 3] = acc_c, acc_a
    return out


def test_matches_scalar_brute_force():
    rng = np.random.default_rng(2)
    index = rng.integers(0, 8, size=(11, 6, 7))
    colors = rng.random((8, 4))
    colors[3, 3] = 1.0
    for step in (0.8, 0.45):
        np.testing.assert_allclose(
            raycast_reference(index, colors, relative_step_size=step),
            _scalar_translucent(index, colors, step),
            atol=1e-12,
        )


def test_first_hit_shading_of_a_cube():
    index = np.zeros((9, 9, 9), np.uint8)
    index[3:7, 2:7, 2:7] = 1
    colors = np.array([[0, 0, 0, 0], [0.2, 0.4, 0.8, 0.5]])
    img = raycast_reference(index, colors, mode="first_hit")
    # outside the cube's footprint: nothing
    assert np.all(img[0, :, 3] == 0) and np.all(img[:, 8, 3] == 0)
    # inside the front face the gradient is along the ray: full light
    np.testing.assert_allclose(img[4, 4, :3], [0.2, 0.4, 0.8])
    np.testing.assert_allclose(img[4, 4, 3], 1.0)
    # along an edge of the face the gradient tilts by 45 degrees
    np.testing.assert_allclose(img[4, 2, :3], np.array([0.2, 0.4, 0.8]) * (AMBIENT + DIFFUSE / np.sqrt(2)))
    # at a corner it is the cube diagonal
    np.testing.assert_allclose(img[2, 2, :3], np.array([0.2, 0.4, 0.8]) * (AMBIENT + DIFFUSE / np.sqrt(3)))
    # a transparent segment in front is passed through
    index[1, :, :] = 2
    colors2 = np.vstack([colors, [1, 1, 1, 0.0]])
    np.testing.assert_allclose(raycast_reference(index, colors2, mode="first_hit"), img)


def test_coarse_level_of_uniform_volume_equals_level0():
    depth = 15
    index = np.ones((depth, 6, 6), np.uint8)
    colors = np.array([[0, 0, 0, 0], [0.3, 0.5, 0.7, 0.05]])
    ids = np.zeros((8, 3, 3, 4), np.uint8)
    ids[..., 0] = 1
    w = np.zeros((8, 3, 3, 4), np.uint8)
    w[..., 0] = 255
    lvl1 = raycast_reference(index, colors, level=1, levels=[(ids, w, 2)])
    np.testing.assert_allclose(lvl1, raycast_reference(index, colors), rtol=1e-12)


def test_half_covered_coarse_voxels_halve_the_opacity():
    depth, a = 15, 0.1
    index = np.ones((depth, 4, 4), np.uint8)
    colors = np.array([[0, 0, 0, 0], [1.0, 0.0, 0.0, a]])
    ids = np.zeros((8, 2, 2, 4), np.uint8)
    ids[..., 0] = 1
    w = np.zeros((8, 2, 2, 4), np.uint8)
    w[..., 0] = 128  # about half of each coarse voxel, the rest background
    img = raycast_reference(index, colors, level=1, levels=[(ids, w, 2)])
    np.testing.assert_allclose(img[..., 3], 1 - (1 - a * 128 / 255) ** depth, rtol=1e-12)
    np.testing.assert_allclose(img[..., 0], img[..., 3])


def test_weights_above_one_are_renormalised():
    index = np.ones((3, 2, 2), np.uint8)
    colors = np.array([[0, 0, 0, 0], [1, 0, 0, 1.0], [0, 0, 1, 1.0]])
    ids = np.zeros((2, 1, 1, 4), np.uint8)
    ids[..., 0], ids[..., 1] = 1, 2
    w = np.zeros((2, 1, 1, 4), np.uint8)
    w[..., 0], w[..., 1] = 130, 130  # rounding can make the sum exceed 255
    img = raycast_reference(index, colors, level=1, levels=[(ids, w, 2)], relative_step_size=3.0)
    np.testing.assert_allclose(img[..., 3], 1.0)
    np.testing.assert_allclose(img[..., 0], img[..., 2])


def test_opacity_multiplies_the_frame():
    rng = np.random.default_rng(3)
    index = rng.integers(0, 5, size=(7, 4, 4))
    colors = rng.random((5, 4))
    np.testing.assert_allclose(raycast_reference(index, colors, opacity=0.25), 0.25 * raycast_reference(index, colors))


def test_background_row_is_ignored_and_input_untouched():
    index = np.zeros((5, 3, 3), np.uint8)
    colors = np.array([[1.0, 1.0, 1.0, 1.0], [1, 0, 0, 1]])
    before = colors.copy()
    assert raycast_reference(index, colors).max() == 0
    np.testing.assert_array_equal(colors, before)


def test_bad_arguments():
    index = np.zeros((5, 3, 3), np.uint8)
    colors = np.zeros((2, 4))
    with pytest.raises(ValueError, match="index"):
        raycast_reference(np.zeros((3, 3)), colors)
    with pytest.raises(ValueError, match="axis"):
        raycast_reference(index, colors, axis=3)
    with pytest.raises(ValueError, match="mode"):
        raycast_reference(index, colors, mode="mip")
    with pytest.raises(ValueError, match="level"):
        raycast_reference(index, colors, level=1)


def test_thumbnail_reads_a_lazy_volume_at_its_samples_and_matches_numpy():
    import dask.array as da

    from napari_volume_puzzle.render.reference import thumbnail

    rng = np.random.default_rng(0)
    labels = np.repeat(rng.integers(0, 6, size=(10, 12, 14)), 4, axis=0).astype(np.uint64) * np.uint64(2**40)
    ids = np.unique(labels[labels > 0])
    rgba = np.c_[rng.random((len(ids), 3)), np.full(len(ids), 0.4)]
    want = thumbnail(labels, ids, rgba, size=16)
    assert want.shape == (4, 5, 3)  # every third voxel of 12 x 14 (step ceil(40 / 16) = 3)
    assert np.array_equal(thumbnail(da.from_array(labels, chunks=(8, 6, 7)), ids, rgba, size=16), want)
    assert want.any()
