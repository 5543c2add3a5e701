"""Tests of the dense index volume and the label mixture pyramid."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from napari_volume_puzzle.render._textures import pack_rgb8, unpack_rgb8
from napari_volume_puzzle.render.mixture import (
    MAX_DENSE_ID,
    DenseLabels,
    build_mixture_pyramid,
    default_n_levels,
    dense_index,
    dense_level0,
    mode_downsample,
    stride_downsample,
)

DATA = Path(__file__).resolve().parent / "data"  # vendored real volumes (see data/README.md)


# ---------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------


def _weight(count: int, covered: int) -> int:
    """The documented weight rule: round half up of 255 * count / covered, >= 1."""
    w = int(np.floor(255 * count / covered + 0.5)) if count else 0
    # exact half-way cases are decided with integers (floats can land either side)
    if (510 * count) % (2 * covered) == covered:
        w = (510 * count + covered) // (2 * covered)
    return max(w, 1) if count else 0


def brute_block_mixtures(index: np.ndarray, factor: int, k: int):
    """Per-block python loop: np.unique histogram of each block, sorted by
    (count desc, id asc), top k non-zero ids and their weights."""
    shape = tuple(-(-s // factor) for s in index.shape)
    ids = np.zeros(shape + (k,), np.int64)
    w = np.zeros(shape + (k,), np.int64)
    for cz, cy, cx in itertools.product(*map(range, shape)):
        block = index[
            cz * factor : (cz + 1) * factor,
            cy * factor : (cy + 1) * factor,
            cx * factor : (cx + 1) * factor,
        ]
        vals, counts = np.unique(block, return_counts=True)
        keep = vals != 0
        vals, counts = vals[keep], counts[keep]
        order = sorted(range(len(vals)), key=lambda i: (-counts[i], int(vals[i])))[:k]
        for s, i in enumerate(order):
            ids[cz, cy, cx, s] = int(vals[i])
            w[cz, cy, cx, s] = _weight(int(counts[i]), block.size)
    return ids, w


def vectorised_block_mixtures(index: np.ndarray, factor: int, k: int):
    """Same reference, vectorised with np.unique over (block, label) pairs."""
    cshape = tuple(-(-s // factor) for s in index.shape)
    zz, yy, xx = np.indices(index.shape)
    block = ((zz // factor) * cshape[1] + yy // factor) * cshape[2] + xx // factor
    block = block.ravel()
    lab = index.ravel().astype(np.int64)
    nb = int(np.prod(cshape))
    covered = np.bincount(block, minlength=nb)
    m = lab != 0
    base = int(lab.max()) + 1
    u, cnt = np.unique(block[m] * base + lab[m], return_counts=True)
    b, lv = u // base, u % base
    order = np.lexsort((lv, -cnt, b))
    b, lv, cnt = b[order], lv[order], cnt[order]
    rank = np.arange(len(b)) - np.searchsorted(b, b, side="left")
    keep = rank < k
    ids = np.zeros((nb, k), np.int64)
    w = np.zeros((nb, k), np.int64)
    ids[b[keep], rank[keep]] = lv[keep]
    cov = covered[b[keep]]
    w[b[keep], rank[keep]] = np.maximum((510 * cnt[keep] + cov) // (2 * cov), 1)
    return ids.reshape(cshape + (k,)), w.reshape(cshape + (k,))


def blobby(shape, n_labels, rng, background=0.3, smooth=2):
    """Random labels with some spatial coherence (runs of equal values)."""
    coarse = tuple(-(-s // smooth) for s in shape)
    a = rng.integers(1, n_labels + 1, coarse)
    a[rng.random(coarse) < background] = 0
    for ax in range(3):
        a = np.repeat(a, smooth, axis=ax)
    a = a[: shape[0], : shape[1], : shape[2]]
    noise = rng.random(shape) < 0.15
    a = a.copy()
    a[noise] = rng.integers(0, n_labels + 1, int(noise.sum()))
    return a


# ---------------------------------------------------------------------------
# dense index
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.uint32, np.uint64, np.int8, np.int16, np.int32, np.int64])
def test_dense_index_matches_np_unique(dtype):
    rng = np.random.default_rng(1)
    hi = min(np.iinfo(dtype).max, 10**6)
    vals = rng.choice(np.arange(1, hi, max(1, hi // 300)), 40, replace=False).astype(dtype)
    labels = vals[rng.integers(0, 40, (9, 14, 11))]
    labels[rng.random(labels.shape) < 0.3] = 0
    original = labels.copy()
    d = dense_index(labels)
    u, inv = np.unique(labels, return_inverse=True)
    assert np.array_equal(labels, original)
    assert d.ids.dtype == np.uint64 and d.index.dtype == np.uint16
    assert np.array_equal(d.ids, u[u != 0].astype(np.uint64))
    expected = inv.reshape(labels.shape) + (0 if u[0] == 0 else 1)
    assert np.array_equal(d.index, expected)
    assert np.array_equal(d.lookup(labels), d.index)


@pytest.mark.parametrize("dtype", [np.uint16, np.uint32, np.uint64])
def test_dense_index_lut_and_hash_paths_agree_with_np_unique(dtype):
    from napari_volume_puzzle.render import mixture

    rng = np.random.default_rng(11)
    labels = rng.integers(0, 3000, (7, 30, 33)).astype(dtype)  # noisy: runs of length ~1
    labels[:, :10] = 17  # and long runs
    u, inv = np.unique(labels, return_inverse=True)
    assert labels.max() < mixture._lut_limit(labels.size)  # dense_index takes the table path
    for impl in (mixture._dense_index_lut, mixture._dense_index_hash, dense_index):
        d = impl(labels)
        assert np.array_equal(d.ids, u[u != 0].astype(np.uint64))
        assert np.array_equal(d.index, inv.reshape(labels.shape))


def test_dense_index_uint64_above_2_53_exact():
    big = np.array([2**53, 2**53 + 1, 2**53 + 3, 2**63 + 5, 2**64 - 1, 2**64 - 2, 7], dtype=np.uint64)
    # as floats, 2**53 and 2**53 + 1 (and 2**64 - 1, 2**64 - 2) collide: a float path would fail
    assert float(big[0]) == float(big[1]) and float(big[4]) == float(big[5])
    rng = np.random.default_rng(2)
    labels = np.where(rng.random((6, 7, 8)) < 0.2, np.uint64(0), big[rng.integers(0, 7, (6, 7, 8))])
    d = dense_index(labels)
    assert np.array_equal(d.ids, np.unique(big))
    assert np.array_equal(d.labels(d.index), labels)
    # lookup: exact, absent / background / negative -> 0
    assert np.array_equal(d.lookup(big), np.searchsorted(np.unique(big), big) + 1)
    assert d.lookup(np.array([2**53 + 2, 0, 2**64 - 3], dtype=np.uint64)).tolist() == [0, 0, 0]
    assert d.lookup(np.array([-1, 7, 3], dtype=np.int64)).tolist() == [0, 1, 0]


def test_dense_index_many_labels_uint32_and_background():
    rng = np.random.default_rng(3)
    labels = (rng.permutation(70000).reshape(70, 10, 100).astype(np.int64) * 3).astype(np.uint32)
    d = dense_index(labels)
    assert d.index.dtype == np.uint32 and d.n == 69999  # value 0 is background
    u, inv = np.unique(labels, return_inverse=True)
    assert np.array_equal(d.index, inv.reshape(labels.shape))
    assert np.array_equal(d.ids, u[1:].astype(np.uint64))


def test_dense_index_bool_and_empty_and_all_background():
    d = dense_index(np.zeros((3, 4, 5), bool))
    assert d.n == 0 and not d.index.any()
    m = np.zeros((3, 4, 5), bool)
    m[1, 2, 3] = True
    d = dense_index(m)
    assert d.ids.tolist() == [1] and d.index.sum() == 1 and d.index[1, 2, 3] == 1
    d = dense_index(np.zeros((0, 4, 5), np.uint32))
    assert d.index.shape == (0, 4, 5) and d.n == 0


def test_dense_index_non_contiguous_input():
    rng = np.random.default_rng(4)
    base = rng.integers(0, 9, (10, 12, 14)).astype(np.int32) * 1000
    view = base[::2, 3:, ::-3]
    d = dense_index(view)
    _u, inv = np.unique(view, return_inverse=True)
    assert np.array_equal(d.index, inv.reshape(view.shape))


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.array([[[1, -2]]], np.int16), "non-negative"),
        (np.zeros((3, 3, 3), np.float32), "integer"),
        (np.zeros((3, 3), np.uint8), "3D"),
    ],
)
def test_dense_index_bad_input(bad, match):
    with pytest.raises(ValueError, match=match):
        dense_index(bad)


def test_dense_labels_validation_and_readonly():
    with pytest.raises(ValueError, match="above len"):
        DenseLabels(np.full((2, 2, 2), 3, np.uint16), np.array([5, 6], np.uint64))
    with pytest.raises(ValueError, match="sorted"):
        DenseLabels(np.zeros((2, 2, 2), np.uint16), np.array([6, 5], np.uint64))
    with pytest.raises(ValueError, match="uint64"):
        DenseLabels(np.zeros((2, 2, 2), np.uint16), np.array([5, 6], np.int64))
    d = dense_index(np.arange(8, dtype=np.uint8).reshape(2, 2, 2))
    with pytest.raises(ValueError):
        d.index[0, 0, 0] = 1
    with pytest.raises(ValueError, match="integer"):
        d.lookup(np.array([1.0]))


# ---------------------------------------------------------------------------
# GPU packing
# ---------------------------------------------------------------------------


def test_pack_rgb8_round_trip_and_byte_order():
    rng = np.random.default_rng(5)
    ids = np.concatenate(
        [np.array([0, 1, 255, 256, 65535, 65536, MAX_DENSE_ID - 1, MAX_DENSE_ID]), rng.integers(0, 2**24, 1000)]
    ).astype(np.uint32)
    rgb = pack_rgb8(ids)
    assert rgb.shape == ids.shape + (3,) and rgb.dtype == np.uint8
    assert np.array_equal(unpack_rgb8(rgb), ids)
    # r is the low byte, independently of the implementation
    assert rgb[3].tolist() == [0, 1, 0] and rgb[5].tolist() == [0, 0, 1]
    assert rgb[7].tolist() == [255, 255, 255]
    r, g, b = (rgb[..., i].astype(np.int64) for i in range(3))
    recon = r + 256 * g + 65536 * b
    assert np.array_equal(recon, ids)
    vol = rng.integers(0, 2**24, (3, 4, 5)).astype(np.uint32)
    assert np.array_equal(unpack_rgb8(pack_rgb8(vol)), vol)
    with pytest.raises(ValueError, match=f"index values must lie in \\[0, {MAX_DENSE_ID}\\]"):
        pack_rgb8(np.array([2**24], np.uint32))
    with pytest.raises(ValueError):
        pack_rgb8(np.array([-1], np.int32))


# ---------------------------------------------------------------------------
# mixture pyramid against brute force
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "shape, k, n_labels",
    [((8, 8, 8), 4, 6), ((7, 5, 9), 1, 4), ((9, 13, 6), 2, 12), ((1, 3, 17), 4, 3), ((12, 11, 10), 7, 30)],
)
def test_pyramid_matches_brute_force(shape, k, n_labels):
    rng = np.random.default_rng(sum(shape) * 10 + k)
    labels = blobby(shape, n_labels, rng).astype(np.uint32) * 1000 + 0
    labels[labels == 0] = 0
    original = labels.copy()
    pyr = build_mixture_pyramid(labels, n_levels=4 if max(shape) > 8 else 3, k=k)
    assert np.array_equal(labels, original)
    d = pyr.dense
    assert pyr.k == k and pyr.n_levels == len(pyr.levels) + 1
    for level, lv in enumerate(pyr.levels, start=1):
        f = 2**level
        assert lv.factor == f
        ref_ids, ref_w = brute_block_mixtures(labels, f, k)
        assert lv.ids.shape == ref_ids.shape and lv.ids.dtype == d.index.dtype
        assert lv.weights.dtype == np.uint8
        assert np.array_equal(d.labels(lv.ids).astype(np.int64), ref_ids), f"level {level}"
        assert np.array_equal(lv.weights.astype(np.int64), ref_w), f"level {level}"


@settings(max_examples=40, deadline=None)
@given(
    shape=st.tuples(*[st.integers(1, 9)] * 3),
    n_labels=st.integers(1, 9),
    k=st.integers(1, 5),
    seed=st.integers(0, 2**32 - 1),
)
def test_pyramid_property_all_levels(shape, n_labels, k, seed):
    rng = np.random.default_rng(seed)
    values = np.concatenate([[0], np.uint64(2**60) + rng.choice(2**40, n_labels, replace=False).astype(np.uint64)])
    labels = values.astype(np.uint64)[rng.integers(0, n_labels + 1, shape)]
    n_levels = max(1, int(np.ceil(np.log2(max(shape)))) + 1)
    pyr = build_mixture_pyramid(labels, n_levels=n_levels, k=k)
    assert pyr.n_levels == n_levels
    dense = pyr.dense.index.astype(np.int64)
    assert np.array_equal(pyr.dense.labels(pyr.dense.index), labels)
    for lv in pyr.levels:
        ref_ids, ref_w = brute_block_mixtures(dense, lv.factor, k)
        assert np.array_equal(lv.ids.astype(np.int64), ref_ids)
        assert np.array_equal(lv.weights.astype(np.int64), ref_w)
        assert (lv.weights.astype(np.int64).sum(-1) <= 255 + k - 1).all()  # documented bound
    if pyr.levels:  # the coarsest level is one voxel covering everything
        assert pyr.levels[-1].shape == (1, 1, 1)


def test_covered_voxels_counts_only_inside():
    shape = (5, 7, 9)
    pyr = build_mixture_pyramid(np.ones(shape, np.uint8), n_levels=3, k=2)
    for lv in pyr.levels:
        f = lv.factor
        cov = lv.covered_voxels(shape)
        ref = np.add.reduceat(
            np.add.reduceat(np.add.reduceat(np.ones(shape, int), np.arange(0, 5, f), 0), np.arange(0, 7, f), 1),
            np.arange(0, 9, f),
            2,
        )
        assert np.array_equal(cov, ref)
        # a volume of one label: weight 255 everywhere, second slot empty
        assert (lv.weights[..., 0] == 255).all() and (lv.ids[..., 0] == 1).all()
        assert not lv.ids[..., 1].any() and not lv.weights[..., 1].any()


def test_exact_when_at_most_k_labels_meet():
    rng = np.random.default_rng(6)
    k = 3
    labels = rng.choice(np.array([0, 11, 22, 33], np.uint16), size=(16, 12, 10))  # 3 non-zero labels
    pyr = build_mixture_pyramid(labels, n_levels=4, k=k)
    for lv in pyr.levels:
        f = lv.factor
        cov = lv.covered_voxels(labels.shape)
        for lab in (11, 22, 33):
            dense_id = int(pyr.dense.lookup(np.array([lab]))[0])
            # true fraction of this label per block, from a block sum of the indicator
            ind = (labels == lab).astype(np.int64)
            frac = (
                np.add.reduceat(
                    np.add.reduceat(np.add.reduceat(ind, np.arange(0, 16, f), 0), np.arange(0, 12, f), 1),
                    np.arange(0, 10, f),
                    2,
                )
                / cov
            )
            stored = np.where(lv.ids == dense_id, lv.weights, 0).sum(-1) / 255.0
            present = frac > 0
            assert ((lv.ids == dense_id).any(-1) == present).all()
            assert np.all(np.abs(stored[present] - frac[present]) <= 0.5 / 255 + 1e-12)
        # background + labels = 1 up to rounding
        total = lv.weights.astype(int).sum(-1)
        bg = np.add.reduceat(
            np.add.reduceat(np.add.reduceat((labels == 0).astype(int), np.arange(0, 16, f), 0), np.arange(0, 12, f), 1),
            np.arange(0, 10, f),
            2,
        )
        assert np.all(np.abs(total / 255 + bg / cov - 1) <= 1.5 / 255 + 1e-12)


def test_top_k_and_tie_rule_hand_made_block():
    # one 2x2x2 block: 50 x3, 90 x2, 20 x2, 70 x1  -> K=2 keeps 50 then 20 (tie with 90: smaller id)
    block = np.array([50, 50, 50, 90, 90, 20, 20, 70], np.uint32).reshape(2, 2, 2)
    pyr = build_mixture_pyramid(block, n_levels=2, k=2)
    lv = pyr.levels[0]
    assert pyr.dense.labels(lv.ids[0, 0, 0]).tolist() == [50, 20]
    assert lv.weights[0, 0, 0].tolist() == [96, 64]  # round(255*3/8)=95.6, round(255*2/8)=63.75
    pyr3 = build_mixture_pyramid(block, n_levels=2, k=3)
    assert pyr3.dense.labels(pyr3.levels[0].ids[0, 0, 0]).tolist() == [50, 20, 90]
    pyr8 = build_mixture_pyramid(block, n_levels=2, k=8)
    assert pyr8.dense.labels(pyr8.levels[0].ids[0, 0, 0]).tolist() == [50, 20, 90, 70, 0, 0, 0, 0]
    assert pyr8.levels[0].weights[0, 0, 0].tolist() == [96, 64, 64, 32, 0, 0, 0, 0]


def test_levels_built_from_exact_histograms_not_truncated_slots():
    # a 4^3 block of eight 2^3 children: child i holds its own label B_i four times and
    # label A three times (+1 background).  With K=1 every level-1 voxel keeps only B_i,
    # so merging the truncated slots would give some B_i at level 2; the exact level-0
    # histogram has A (24 of 64 voxels) on top.
    A = 1000
    vol = np.zeros((4, 4, 4), np.uint32)
    for i, (z, y, x) in enumerate(itertools.product((0, 2), (0, 2), (0, 2))):
        child = np.array([A, A, A, 1 + i, 1 + i, 1 + i, 1 + i, 0], np.uint32)
        vol[z : z + 2, y : y + 2, x : x + 2] = child.reshape(2, 2, 2)
    pyr = build_mixture_pyramid(vol, n_levels=3, k=1)
    lab = pyr.dense.labels
    assert lab(pyr.levels[0].ids[..., 0]).ravel().tolist() == list(range(1, 9))
    assert (pyr.levels[0].weights[..., 0] == 128).all()  # 4/8
    assert lab(pyr.levels[1].ids[0, 0, 0]).tolist() == [A]
    assert pyr.levels[1].weights[0, 0, 0, 0] == 96  # round(255 * 24 / 64) = round(95.6)
    # what merging the truncated level-1 slots would have given instead
    merged = {}
    for i, w in zip(lab(pyr.levels[0].ids[..., 0]).ravel(), pyr.levels[0].weights[..., 0].ravel()):
        merged[int(i)] = merged.get(int(i), 0) + int(w)
    assert A not in merged


def test_real_data_matches_vectorised_reference():
    labels = np.load(DATA / "gala_fibsem_train.npz")["labels"]  # (50, 100, 200) uint32
    pyr = build_mixture_pyramid(labels, k=4)
    assert pyr.n_levels == default_n_levels(labels.shape) == 5  # 200 -> 100 -> 50 -> 25 -> 13
    dense = pyr.dense.index.astype(np.int64)
    for lv in pyr.levels:
        ref_ids, ref_w = vectorised_block_mixtures(dense, lv.factor, 4)
        assert np.array_equal(lv.ids.astype(np.int64), ref_ids)
        assert np.array_equal(lv.weights.astype(np.int64), ref_w)


def test_one_voxel_segment_survives_mixture_but_not_mode():
    vol = np.full((32, 32, 32), 7, np.uint16)
    vol[13, 5, 22] = 9
    pyr = build_mixture_pyramid(vol, k=4, n_levels=6)
    dense9 = int(pyr.dense.lookup(np.array([9]))[0])
    for lv in pyr.levels:
        f = lv.factor
        cz, cy, cx = 13 // f, 5 // f, 22 // f
        slots = lv.ids[cz, cy, cx].tolist()
        assert dense9 in slots, f"factor {f}"
        assert lv.weights[cz, cy, cx, slots.index(dense9)] >= 1
        assert 9 not in mode_downsample(vol, f), f"factor {f}"
        assert 9 not in stride_downsample(vol, f)
    # in the coarsest level the single voxel is 1/32768 of the block: stored as weight 1
    assert pyr.levels[-1].weights[0, 0, 0].tolist() == [255, 1, 0, 0]


@pytest.mark.parametrize("shape", [(16, 16, 16), (8, 12, 4)])
def test_checkerboard_gives_half_half(shape):
    zz, yy, xx = np.indices(shape)
    vol = np.where((zz + yy + xx) % 2 == 0, 3, 8).astype(np.int32)
    pyr = build_mixture_pyramid(vol, k=4, n_levels=3)
    for lv in pyr.levels:
        assert np.array_equal(
            pyr.dense.labels(lv.ids[..., :2]).reshape(-1, 2), np.tile([3, 8], (lv.ids[..., 0].size, 1))
        )
        assert (lv.weights[..., 0] == 128).all() and (lv.weights[..., 1] == 128).all()  # round(127.5)
        assert not lv.ids[..., 2:].any()
    # mode downsampling keeps only one of the two
    m = mode_downsample(vol, 2)
    assert (m == 3).all()


def test_pyramid_from_dense_equals_from_labels_and_uint32_index():
    rng = np.random.default_rng(7)
    labels = (rng.permutation(100000).reshape(10, 100, 100) + 1).astype(np.uint64) << np.uint64(40)
    labels[:, :, :20] = np.repeat(labels[:, :, :20:4], 4, axis=2)  # runs of 4 too
    labels[:, 0] = 0
    d = dense_index(labels)
    assert d.index.dtype == np.uint32
    a = build_mixture_pyramid(d, n_levels=3, k=2)
    b = build_mixture_pyramid(labels, n_levels=3, k=2)
    for la, lb in zip(a.levels, b.levels):
        assert la.ids.dtype == np.uint32
        assert np.array_equal(la.ids, lb.ids) and np.array_equal(la.weights, lb.weights)
    ref_ids, ref_w = vectorised_block_mixtures(d.index.astype(np.int64), 4, 2)
    assert np.array_equal(a.levels[1].ids.astype(np.int64), ref_ids)
    assert np.array_equal(a.levels[1].weights.astype(np.int64), ref_w)


def test_default_n_levels_rule():
    assert default_n_levels((512, 512, 512)) == 6
    assert default_n_levels((100, 100, 100)) == 4
    assert default_n_levels((16, 16, 16)) == 1
    assert default_n_levels((17, 3, 3)) == 2
    rng = np.random.default_rng(8)
    for shape in rng.integers(1, 3000, (50, 3)):
        n = default_n_levels(tuple(shape))
        side = int(shape.max())
        assert -(-side // 2 ** (n - 1)) <= 16
        if n > 1:
            assert -(-side // 2 ** (n - 2)) > 16
    pyr = build_mixture_pyramid(np.ones((40, 3, 3), np.uint8))
    assert pyr.n_levels == 3 and pyr.levels[-1].shape == (10, 1, 1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"k": 0}, "k must"),
        ({"k": 17}, "k must"),
        ({"k": 2.0}, "k must"),
        ({"n_levels": 0}, "n_levels"),
        ({"n_levels": 9}, "n_levels"),
    ],
)
def test_pyramid_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        build_mixture_pyramid(np.ones((20, 20, 20), np.uint8), **kwargs)


def test_pyramid_outputs_are_read_only_and_largest_level_count():
    pyr = build_mixture_pyramid(np.ones((5, 5, 5), np.uint8), n_levels=4)  # 5 -> 3 -> 2 -> 1
    assert [lv.shape for lv in pyr.levels] == [(3, 3, 3), (2, 2, 2), (1, 1, 1)]
    with pytest.raises(ValueError):
        pyr.levels[0].weights[0, 0, 0, 0] = 0


# ---------------------------------------------------------------------------
# baselines
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("shape, factor", [((8, 8, 8), 2), ((9, 7, 5), 4), ((6, 10, 3), 2), ((10, 7, 8), 3)])
def test_mode_downsample_matches_brute_force(shape, factor):
    rng = np.random.default_rng(9)
    vol = rng.integers(0, 4, shape).astype(np.uint16) * 5
    out = mode_downsample(vol, factor)
    cshape = tuple(-(-s // factor) for s in shape)
    assert out.shape == cshape and out.dtype == vol.dtype
    for c in itertools.product(*map(range, cshape)):
        block = vol[tuple(slice(i * factor, (i + 1) * factor) for i in c)]
        vals, counts = np.unique(block, return_counts=True)
        assert out[c] == vals[np.argmax(counts)]  # argmax takes the first = smallest id
    big = (vol.astype(np.uint64) << np.uint64(58)) | np.uint64(3)
    big[vol == 0] = 0
    assert np.array_equal(
        mode_downsample(big, factor),
        (out.astype(np.uint64) << np.uint64(58)) | np.where(out > 0, np.uint64(3), np.uint64(0)),
    )


class _Recording:
    """A lazy array stand-in that records the z-extent of every read (and refuses ``__array__``)."""

    def __init__(self, a, chunks=None):
        self._a, self.shape, self.dtype, self.reads = a, a.shape, a.dtype, []
        if chunks is not None:
            self.chunks = chunks

    def __getitem__(self, key):
        z = key if isinstance(key, slice) else key[0]
        start, stop, _ = z.indices(self.shape[0])
        self.reads.append(stop - start)
        return self._a[key].copy()

    def __array__(self, *args, **kwargs):
        raise AssertionError("the whole lazy volume was read")


@settings(max_examples=40, deadline=None)
@given(
    shape=st.tuples(st.integers(1, 13), st.integers(1, 9), st.integers(1, 9)),
    factor=st.integers(1, 4),
    planes=st.integers(1, 6),
    chunk=st.integers(1, 7),
    big=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_dense_level0_of_a_lazy_volume_equals_the_in_memory_one(shape, factor, planes, chunk, big, seed):
    rng = np.random.default_rng(seed)
    vol = rng.integers(0, 6, shape).astype(np.uint64)
    if big:  # ids above 2**53 and far apart: the hash path, exact only in integers
        vol = np.where(vol > 0, (vol << np.uint64(60)) | np.uint64(12345), np.uint64(0))
    want = dense_index(mode_downsample(vol, factor))
    plane_bytes = shape[1] * shape[2] * 8
    lazy = _Recording(vol, chunks=(chunk, shape[1], shape[2]))
    got = dense_level0(lazy, factor, slab_bytes=planes * factor * plane_bytes)
    assert np.array_equal(got.ids, want.ids)
    assert got.index.dtype == want.index.dtype and np.array_equal(got.index, want.index)
    assert all(r % factor == 0 for r in lazy.reads[:-1])  # slabs hold whole blocks
    assert max(lazy.reads) <= max(planes * factor, factor)  # never more than the budget
    assert sum(lazy.reads) == shape[0]  # each plane read once


def test_dense_level0_on_dask_and_zarr_and_many_segments(tmp_path):
    da = pytest.importorskip("dask.array")
    zarr = pytest.importorskip("zarr")
    rng = np.random.default_rng(4)
    vol = rng.integers(0, 200_000, (48, 64, 64)).astype(np.uint32) + np.uint32(100_000)  # > 65535 segments
    vol[rng.random(vol.shape) < 0.2] = 0
    for factor in (1, 3):
        want = dense_index(mode_downsample(vol, factor))
        z = zarr.create_array(tmp_path / f"v{factor}.zarr", shape=vol.shape, chunks=(5, 16, 16), dtype=vol.dtype)
        z[:] = vol
        for lazy in (da.from_array(vol, chunks=(7, 20, 64)), z):
            got = dense_level0(lazy, factor, slab_bytes=6 * 64 * 64 * 4)
            assert np.array_equal(got.ids, want.ids) and np.array_equal(got.index, want.index)
    assert want.index.dtype == np.uint16 and dense_level0(z, 1).index.dtype == np.uint32
    empty = dense_level0(_Recording(np.zeros((0, 4, 4), np.uint8)), 2)
    assert empty.n == 0 and empty.index.shape == (0, 2, 2)
    with pytest.raises(ValueError, match="3D"):
        dense_level0(_Recording(np.zeros((4, 4), np.uint8)))


def test_dense_level0_progress_and_cancel():
    vol = np.arange(8 * 4 * 4, dtype=np.uint32).reshape(8, 4, 4)
    seen = []
    dense_level0(_Recording(vol), 1, slab_bytes=2 * 4 * 4 * 4, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]

    def cancel(done, total):
        raise KeyboardInterrupt

    lazy = _Recording(vol)
    with pytest.raises(KeyboardInterrupt):
        dense_level0(lazy, 1, slab_bytes=2 * 4 * 4 * 4, progress=cancel)
    assert lazy.reads == [2]  # stopped after the first slab


def test_stride_downsample_and_factor_validation():
    vol = np.arange(7 * 6 * 5, dtype=np.uint32).reshape(7, 6, 5)
    s = stride_downsample(vol, 2)
    assert s.shape == (4, 3, 3) and s[1, 2, 1] == vol[2, 4, 2] and s.flags.c_contiguous
    assert not np.shares_memory(s, vol)
    with pytest.raises(ValueError, match="factor"):
        mode_downsample(vol, 1.5)
    assert np.array_equal(mode_downsample(vol, 1), vol)  # factor 1: every block is one voxel
    with pytest.raises(ValueError, match="factor"):
        stride_downsample(vol, 0)


def test_module_imports_no_gui_packages():
    import subprocess
    import sys

    code = (
        "import sys, napari_volume_puzzle.render.mixture as m, numpy as np\n"
        "m.build_mixture_pyramid(np.ones((4, 4, 4), np.uint8))\n"
        "bad = [k for k in ('napari', 'vispy', 'qtpy', 'PyQt5', 'PyQt6', 'umap') if k in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_single_voxel_volume_has_only_level_zero():
    pyr = build_mixture_pyramid(np.full((1, 1, 1), 5, np.uint32))
    assert pyr.n_levels == 1 and pyr.levels == [] and pyr.dense.ids.tolist() == [5]
    with pytest.raises(ValueError, match="n_levels"):
        build_mixture_pyramid(np.full((1, 1, 1), 5, np.uint32), n_levels=2)
    with pytest.raises(ValueError, match="n_levels"):
        build_mixture_pyramid(pyr.dense, n_levels=2)


def test_big_endian_labels_give_the_native_result():
    rng = np.random.default_rng(4)
    native = rng.integers(0, 9, (6, 7, 9)).astype(np.uint64) * np.uint64(2**40)
    swapped = native.astype(">u8")
    a, b = dense_index(native), dense_index(swapped)
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_array_equal(a.index, b.index)
    np.testing.assert_array_equal(mode_downsample(a.index, 2), mode_downsample(a.index.astype(">u2"), 2))


def test_color_table_against_a_per_id_reference():
    from napari_volume_puzzle.render.mixture import color_table

    rng = np.random.default_rng(2)
    dense_ids = np.unique(np.r_[rng.choice(2**62, 500, replace=False), 2**53 + 1, 2**53 + 2]).astype(np.uint64)

    def reference(ids, rgba):
        row = {int(d): k + 1 for k, d in enumerate(dense_ids)}
        want = np.zeros((dense_ids.size + 1, 4), np.float32)
        for i, c in zip(ids.tolist(), rgba, strict=True):
            if int(i) in row:
                want[row[int(i)]] = c
        return want

    every = dense_ids.copy()  # the volume's own ids in order
    perm = rng.permutation(dense_ids)
    some = np.r_[rng.choice(dense_ids, 50, replace=False), np.uint64(7), np.uint64(2**63)]  # two unknown
    near = np.array([2**53 + 2, 2**53 + 1], np.uint64)  # differ only above float64's integers
    for ids in (every, perm, some, near, every.astype(np.int64)):
        rgba = rng.random((ids.size, 4)).astype(np.float32)
        np.testing.assert_array_equal(color_table(dense_ids, ids, rgba), reference(ids, rgba))


# ---------------------------------------------------------------------------
# map_labels: a table lookup per voxel, against a Python dictionary
# ---------------------------------------------------------------------------


def _map_reference(labels, keys, values, missing):
    table = {int(k): int(v) for k, v in zip(np.asarray(keys).tolist(), np.asarray(values).tolist(), strict=True)}
    flat = [table.get(int(x), int(missing)) for x in np.asarray(labels).ravel().tolist()]
    return np.array(flat, np.asarray(values).dtype).reshape(np.shape(labels))


@pytest.mark.parametrize(
    "dtype, pool",
    [
        (np.uint8, [0, 1, 7, 255]),
        (np.int16, [-300, -1, 0, 5, 32767]),
        (np.int32, [-(2**31), -5, 0, 70001, 2**31 - 1]),
        (np.uint32, [0, 3, 65536, 98_000_000, 2**32 - 1]),
        (np.int64, [-(2**62), -1, 0, 2**53 + 1, 2**53 + 2]),
        (np.uint64, [0, 1, 2**53 + 1, 2**53 + 2, 2**64 - 1]),
        (">u4", [0, 2, 70001, 2**31 + 5]),
    ],
)
@pytest.mark.parametrize("shape", [(5, 6, 7), (9, 11), (13,), (2, 3, 4, 5), (0,), (1, 0), (2, 0, 3), ()])
def test_map_labels_matches_a_dictionary(dtype, pool, shape):
    from napari_volume_puzzle.render.mixture import map_labels

    rng = np.random.default_rng(len(pool) + len(shape))
    labels = rng.choice(np.array(pool, dtype=dtype), size=shape)
    # some of the labels are keys (0 only sometimes), plus keys the volume lacks and keys
    # outside the labels' dtype (never matching)
    listed = [int(x) for x in pool[1::2]] + [int(pool[0])] * (len(shape) % 2)
    signed = np.dtype(dtype).kind == "i"
    if np.dtype(dtype).itemsize < 8:
        listed.append(-(2**63) if signed else 2**64 - 1)  # outside the labels' dtype
    keys = np.array(listed + [12345], np.int64 if signed else np.uint64)
    values = rng.integers(1, 60000, keys.size).astype(np.uint16)
    got = map_labels(labels, keys, values, missing=9)
    assert got.dtype == np.uint16 and got.shape == labels.shape
    np.testing.assert_array_equal(got, _map_reference(labels, keys, values, 9))


def test_map_labels_views_large_volumes_and_errors():
    from napari_volume_puzzle.render.mixture import map_labels

    rng = np.random.default_rng(3)
    ids = rng.choice(2**40, 3000, replace=False).astype(np.uint64) + np.uint64(1)
    labels = ids[rng.integers(0, ids.size, (40, 50, 60))]
    labels[::3] = 0
    view = labels[::2, 1:, ::-1]  # strided, reversed: not contiguous
    keys = ids[::2]
    values = np.arange(keys.size, dtype=np.uint32) + 1
    np.testing.assert_array_equal(map_labels(view, keys, values, 0), _map_reference(view, keys, values, 0))
    before = labels.copy()
    map_labels(labels, keys, values, 0)
    np.testing.assert_array_equal(labels, before)  # not modified
    with pytest.raises(ValueError, match="integer array"):
        map_labels(labels.astype(float), keys, values, 0)
    with pytest.raises(ValueError, match="one length"):
        map_labels(labels, keys, values[:-1], 0)
    with pytest.raises(ValueError, match="distinct"):
        map_labels(labels, np.r_[keys, keys[:1]], np.r_[values, values[:1]], 0)
    with pytest.raises(ValueError, match="missing"):
        map_labels(labels, keys, values.astype(np.uint8), 300)
