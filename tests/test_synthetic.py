"""Tests of the synthetic puzzle generators against independent brute-force truth."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy import ndimage
from scipy.stats import gaussian_kde
from sklearn.decomposition import PCA
from sklearn.mixture import GaussianMixture
from sklearn.neighbors import NearestNeighbors

from napari_volume_puzzle.data.dense import DenseSegmentation, make_dense_segmentation
from napari_volume_puzzle.data.synthetic import (
    FONT_5X7,
    Puzzle,
    make_fibre_puzzle,
    make_sphere_puzzle,
    render_word,
)

SMALL = dict(grid=(4, 9, 13), shape=(40, 90, 130), n_attributes=5, word="VP")


@pytest.fixture(scope="module")
def small() -> Puzzle:
    return make_sphere_puzzle(**SMALL, seed=3)


@pytest.fixture(scope="module")
def medium() -> Puzzle:
    # 2048 spheres, the word about 5 % of them, as in the full-size default
    return make_sphere_puzzle(grid=(8, 16, 16), shape=(48, 96, 96), n_attributes=6, seed=1)


@pytest.fixture(scope="module")
def fibres() -> Puzzle:
    return make_fibre_puzzle(
        shape=(96, 96, 96),
        n_fibres=150,
        seed=5,
        n_plies=3,
        length=(18.0, 30.0),
        diameter=(3.0, 5.0),
    )


def _attributes(p: Puzzle) -> np.ndarray:
    return p.features.drop(columns="label").to_numpy(dtype=float)


def _zscore(x: np.ndarray) -> np.ndarray:
    return (x - x.mean(0)) / x.std(0)


def _f1(pred: np.ndarray, truth: np.ndarray) -> float:
    tp = np.sum(pred & truth)
    return 2.0 * tp / (pred.sum() + truth.sum())


def _best_interval_f1(v: np.ndarray, truth: np.ndarray) -> float:
    """Best F1 over all intervals [a, b] of one attribute, exhaustively.

    An optimal interval starts and ends on a positive (trimming negatives off its ends only
    raises F1), so all pairs of positives' ranks cover every interval worth trying,
    including every one-sided threshold in either direction.
    """
    ranks = np.flatnonzero(truth[np.argsort(v, kind="stable")] == 1)
    a, b = np.triu_indices(ranks.size)
    tp = b - a + 1
    size = ranks[b] - ranks[a] + 1
    return float(np.max(2.0 * tp / (ranks.size + size)))


def _mode_clusters(y: np.ndarray, iters: int = 100) -> np.ndarray:
    """Assign points to the peaks of a Scott-bandwidth Gaussian KDE by mean shift.

    Mean shift with the KDE's own kernel is gradient ascent on the KDE, so each point
    converges to the density peak whose basin it lies in; converged points closer than
    half a bandwidth share a peak.
    """
    kde = gaussian_kde(y.T)  # Scott's rule, full covariance
    w = y @ np.linalg.cholesky(np.linalg.inv(kde.covariance))  # whitened: unit kernel
    x = w.copy()
    ww = (w * w).sum(1)
    active = np.arange(len(x))  # points still moving
    for _ in range(iters):
        xa = x[active]
        d2 = (xa * xa).sum(1)[:, None] + ww[None, :] - 2.0 * xa @ w.T
        k = np.exp(-0.5 * np.maximum(d2, 0.0))
        nx = (k @ w) / k.sum(1, keepdims=True)
        moving = np.abs(nx - xa).max(1) > 1e-3
        x[active] = nx
        active = active[moving]
        if active.size == 0:
            break
    peaks: list[np.ndarray] = []
    lab = np.empty(len(x), dtype=np.int64)
    for i, xi in enumerate(x):
        for c, m in enumerate(peaks):
            if np.sum((xi - m) ** 2) < 0.25:
                lab[i] = c
                break
        else:
            peaks.append(xi)
            lab[i] = len(peaks) - 1
    return lab


# --------------------------------------------------------------------------- basics


def test_determinism(small: Puzzle) -> None:
    again = make_sphere_puzzle(**SMALL, seed=3)
    np.testing.assert_array_equal(again.labels, small.labels)
    pd.testing.assert_frame_equal(again.features, small.features)
    np.testing.assert_array_equal(again.truth, small.truth)
    assert again.meta == small.meta
    other = make_sphere_puzzle(**SMALL, seed=4)
    assert not np.array_equal(other.features["label"], small.features["label"])
    assert not np.allclose(_attributes(other), _attributes(small))


def test_segments_and_ids(small: Puzzle) -> None:
    k = 4 * 9 * 13
    ids = small.features["label"].to_numpy()
    assert small.labels.shape == (40, 90, 130) and small.labels.dtype == np.uint32
    assert ids.dtype == np.uint32 and len(ids) == k and len(np.unique(ids)) == k
    assert list(small.features.columns) == ["label"] + [f"attr_{j}" for j in range(5)]
    present = np.unique(small.labels)
    assert present[0] == 0
    np.testing.assert_array_equal(present[1:], np.sort(ids))
    assert small.truth.shape == (k,) and set(np.unique(small.truth)) == {0, 1}
    # random ids spread over the dtype's range, not 1..K
    assert ids.max() > 1_000_000
    cons = make_sphere_puzzle(**SMALL, seed=3, consecutive_ids=True)
    np.testing.assert_array_equal(cons.features["label"], np.arange(1, k + 1))
    np.testing.assert_array_equal(np.unique(cons.labels), np.arange(0, k + 1))
    json.dumps(small.meta)  # JSON-friendly


def test_sphere_voxels_match_ball(small: Puzzle) -> None:
    r = small.meta["radius"]
    rr = int(math.floor(r))
    lattice = sum(
        1 for dz, dy, dx in itertools.product(range(-rr, rr + 1), repeat=3) if dz * dz + dy * dy + dx * dx <= r * r
    )
    _, counts = np.unique(small.labels[small.labels > 0], return_counts=True)
    assert np.all(counts == lattice)
    assert abs(lattice - 4 / 3 * math.pi * r**3) / lattice < 0.15


def test_sphere_voxels_large_radius() -> None:
    p = make_sphere_puzzle(grid=(1, 7, 5), shape=(24, 168, 120), radius=10.5, word="I", n_attributes=4, jitter=0.1)
    _, counts = np.unique(p.labels[p.labels > 0], return_counts=True)
    assert np.all(counts == counts[0])
    assert abs(counts[0] - 4 / 3 * math.pi * 10.5**3) / counts[0] < 0.03


def test_spheres_separate_and_in_their_cells(small: Puzzle) -> None:
    comp, n_comp = ndimage.label(small.labels > 0, structure=np.ones((3, 3, 3)))
    assert n_comp == len(small.truth)  # no two spheres touch, even diagonally
    # every component carries exactly one id, and every id one component
    pairs = np.unique(np.stack([comp[comp > 0], small.labels[comp > 0]]), axis=1)
    assert pairs.shape[1] == n_comp
    ids = small.features["label"].to_numpy()
    row_of = {int(v): i for i, v in enumerate(ids)}
    idx = np.array([row_of[int(v)] for v in ids])
    centroids = np.array(ndimage.center_of_mass(np.ones_like(small.labels), small.labels, ids.astype(np.int64)))
    np.testing.assert_allclose(centroids, np.array(small.meta["centres"])[idx], atol=1e-9)
    cell = np.array((40, 90, 130)) / np.array((4, 9, 13))
    pos = np.array(small.meta["grid_positions"])
    np.testing.assert_array_equal(np.floor(centroids / cell).astype(int), pos)
    # jitter: not all spheres sit at the same offset in their cells
    assert np.unique(np.round(centroids - pos * cell, 3), axis=0).shape[0] > 10


def test_truth_spells_the_word(small: Puzzle) -> None:
    # independent check of the glyph shapes against letters drawn here
    expected_t = np.zeros((7, 5), bool)
    expected_t[0, :] = True
    expected_t[:, 2] = True
    np.testing.assert_array_equal(FONT_5X7["T"], expected_t)
    expected_l = np.zeros((7, 5), bool)
    expected_l[:, 0] = True
    expected_l[6, :] = True
    np.testing.assert_array_equal(FONT_5X7["L"], expected_l)
    glyphs = {k: v.tobytes() for k, v in FONT_5X7.items()}
    assert len(set(glyphs.values())) == len(glyphs)  # all glyphs distinct
    assert render_word("li").shape == (7, 11)
    np.testing.assert_array_equal(render_word("LI")[:, :5], FONT_5X7["L"])
    np.testing.assert_array_equal(render_word("LI")[:, 6:], FONT_5X7["I"])

    # from the volume alone: which grid cells of the (y, x) plane hold word voxels
    lab = small.labels
    word_ids = small.features["label"].to_numpy()[small.truth == 1]
    in_word = np.isin(lab, word_ids)
    zz, yy, xx = np.nonzero(in_word)
    cell = np.array((40, 90, 130)) / np.array((4, 9, 13))
    occupied = np.zeros((9, 13), bool)
    occupied[(yy // cell[1]).astype(int), (xx // cell[2]).astype(int)] = True
    bitmap = render_word("VP")  # 7 x 11: scale 1 fits 9 x 13 with a one-cell margin
    expected = np.zeros((9, 13), bool)
    expected[1:8, 1:12] = bitmap
    np.testing.assert_array_equal(occupied, expected)
    # extruded through the middle half of z (layers 1 and 2 of 4), in every such layer
    layers = np.unique((zz // cell[0]).astype(int))
    np.testing.assert_array_equal(layers, [1, 2])
    assert small.truth.sum() == 2 * bitmap.sum()


def test_word_scales_with_grid() -> None:
    p = make_sphere_puzzle(grid=(1, 16, 26), shape=(8, 128, 208), word="LI", n_attributes=3)
    assert p.meta["word_scale"] == 2
    pos = np.array(p.meta["grid_positions"])[p.truth == 1]
    img = np.zeros((16, 26), bool)
    img[pos[:, 1], pos[:, 2]] = True
    big = np.repeat(np.repeat(render_word("LI"), 2, axis=0), 2, axis=1)
    expected = np.zeros((16, 26), bool)
    expected[1:15, 2:24] = big  # 14 x 22 centred in 16 x 26
    np.testing.assert_array_equal(img, expected)


# --------------------------------------------------------------------------- separability


def test_no_single_attribute_reveals_the_word(medium: Puzzle) -> None:
    x, t = _attributes(medium), medium.truth
    assert 0.03 < t.mean() < 0.08
    best = max(_best_interval_f1(x[:, j], t) for j in range(x.shape[1]))
    assert best < 0.3
    # nor a pair: in every 2D scatter of two attributes the word's spheres are mostly
    # surrounded by background spheres (kNN purity of the word ~ its share of its cluster)
    z = _zscore(x)
    word = t == 1
    purities = []
    for a, b in itertools.combinations(range(z.shape[1]), 2):
        _, ind = NearestNeighbors(n_neighbors=16).fit(z[:, [a, b]]).kneighbors()
        purities.append(word[ind[word]].mean())
    assert max(purities) < 0.4


@pytest.mark.parametrize("n_attributes", [4, 6, 10])
def test_pca_plane_separates_the_word(n_attributes: int) -> None:
    p = make_sphere_puzzle(grid=(8, 16, 16), shape=(48, 96, 96), n_attributes=n_attributes, seed=n_attributes)
    t = p.truth == 1
    y = PCA(2, random_state=0).fit_transform(_zscore(_attributes(p)))
    lab = GaussianMixture(4, random_state=0, n_init=2).fit_predict(y)
    assert max(_f1(lab == c, t) for c in range(4)) > 0.95
    # the word forms its own peak of a Scott-bandwidth KDE of the embedding
    modes = _mode_clusters(y)
    assert 3 <= len(np.unique(modes)) <= 6
    assert max(_f1(modes == m, t) for m in np.unique(modes)) > 0.95
    # and neighbours in the full z-scored attribute space are mostly word spheres too
    _, ind = NearestNeighbors(n_neighbors=16).fit(_zscore(_attributes(p))).kneighbors()
    assert t[ind[t]].mean() > 0.85


# --------------------------------------------------------------------------- dtypes and errors


def test_uint64_big_ids() -> None:
    p = make_sphere_puzzle(grid=(2, 8, 12), shape=(16, 64, 96), n_attributes=4, word="L", dtype=np.uint64, seed=2)
    ids = p.features["label"].to_numpy()
    assert ids.dtype == np.uint64 and p.labels.dtype == np.uint64
    assert np.all(ids > np.uint64(2**53))
    # exact round trip volume <-> table (a float detour would merge or shift ids)
    np.testing.assert_array_equal(np.unique(p.labels)[1:], np.sort(ids))
    assert all(int(v) == int(str(v)) for v in ids)
    for dt in (np.int16, np.uint16, np.int64):
        q = make_sphere_puzzle(grid=(2, 8, 12), shape=(16, 64, 96), n_attributes=4, word="L", dtype=dt)
        assert q.labels.dtype == dt and q.features["label"].dtype == dt
        assert np.all(q.features["label"].to_numpy() > 0)
        assert len(np.unique(q.features["label"])) == 192


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(grid=0), "grid"),
        (dict(grid=(4, 4)), "grid"),
        (dict(shape="big"), "shape"),
        (dict(grid=16, shape=32), "shape"),
        (dict(grid=(2, 6, 12)), "word"),
        (dict(word="V*P"), "word"),
        (dict(word=""), "word"),
        (dict(word="   "), "word"),
        (dict(word=3), "word"),
        (dict(n_attributes=2), "n_attributes"),
        (dict(n_attributes=4.0), "n_attributes"),
        (dict(jitter=0.5), "jitter"),
        (dict(radius=20.0), "radius"),
        (dict(radius=0.5), "radius"),
        (dict(dtype=np.float32), "dtype"),
        (dict(dtype=np.int8), "dtype"),
        (dict(seed=-1), "seed"),
        (dict(consecutive_ids="yes"), "consecutive_ids"),
    ],
)
def test_bad_arguments(kwargs: dict, match: str) -> None:
    args = dict(grid=(2, 9, 13), shape=(20, 90, 130), n_attributes=4, word="VP")
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        make_sphere_puzzle(**args)


# --------------------------------------------------------------------------- fibres


def test_fibre_table_matches_volume(fibres: Puzzle) -> None:
    f, lab = fibres.features, fibres.labels
    assert list(f.columns) == [
        "label",
        "length",
        "diameter",
        "orientation_z",
        "orientation_y",
        "orientation_x",
        "volume",
        "noise",
    ]
    assert len(f) == fibres.meta["n_fibres"] == 150
    ids = f["label"].to_numpy()
    present, counts = np.unique(lab[lab > 0], return_counts=True)
    np.testing.assert_array_equal(present, np.sort(ids))
    order = np.argsort(ids)
    np.testing.assert_array_equal(counts, f["volume"].to_numpy()[order])
    # fibres never touch: one 26-connected component per fibre
    _, n_comp = ndimage.label(lab > 0, structure=np.ones((3, 3, 3)))
    assert n_comp == len(f)
    # a cylinder's voxel count ~ pi r^2 L
    nominal = math.pi * (f["diameter"] / 2) ** 2 * f["length"]
    assert np.median(f["volume"] / nominal) == pytest.approx(1.0, abs=0.15)
    json.dumps(fibres.meta)
    assert set(np.unique(fibres.truth)) == {0, 1, 2}
    again = make_fibre_puzzle(
        shape=(96, 96, 96), n_fibres=150, seed=5, n_plies=3, length=(18.0, 30.0), diameter=(3.0, 5.0)
    )
    np.testing.assert_array_equal(again.labels, lab)
    pd.testing.assert_frame_equal(again.features, f)


def test_fibre_orientation_families_match_voxels(fibres: Puzzle) -> None:
    lab = fibres.labels
    coords = np.argwhere(lab > 0).astype(float)
    vals = lab[lab > 0]
    order = np.argsort(vals, kind="stable")
    vals, coords = vals[order], coords[order]
    starts = np.flatnonzero(np.r_[True, vals[1:] != vals[:-1]])
    ends = np.r_[starts[1:], len(vals)]
    fam_dirs = np.array([fam["direction_zyx"] for fam in fibres.meta["families"]])
    row_of = {int(v): i for i, v in enumerate(fibres.features["label"])}
    angles, extents = [], []
    for s, e in zip(starts, ends):
        pts = coords[s:e]
        row = row_of[int(vals[s])]
        c = pts - pts.mean(0)
        _w, v = np.linalg.eigh(c.T @ c)
        axis = v[:, -1]
        # the measured principal axis is closest to the fibre's own family direction
        cosines = np.abs(fam_dirs @ axis)
        assert int(np.argmax(cosines)) == fibres.truth[row]
        measured = np.abs(axis)
        table = fibres.features.iloc[row][["orientation_z", "orientation_y", "orientation_x"]]
        angles.append(math.degrees(math.acos(min(1.0, float(measured @ table.to_numpy(float))))))
        proj = c @ axis
        extents.append((proj.max() - proj.min() + 1) / fibres.features["length"].iloc[row])
        # the fibre lies in the ply of its family (ply_axis = y, 3 plies of 32 voxels)
        ply = int(fibres.meta["centres"][row][1] // 32)
        assert fibres.meta["ply_family"][ply] == fibres.truth[row]
        assert abs(pts[:, 1].mean() - fibres.meta["centres"][row][1]) < 1.0
    assert np.median(angles) < 3.0 and np.max(angles) < 10.0
    assert np.median(extents) == pytest.approx(1.0, abs=0.1)


def test_fibre_bad_arguments() -> None:
    for kwargs, match in [
        (dict(n_fibres=0), "n_fibres"),
        (dict(ply_axis=3), "ply_axis"),
        (dict(ply_angles=()), "ply_angles"),
        (dict(length=(10.0,)), "length"),
        (dict(diameter=(5.0, 2.0)), "diameter"),
        (dict(length=(200.0, 300.0)), "fit"),
        (dict(angle_spread=-1.0), "angle_spread"),
        (dict(dtype=float), "dtype"),
        (dict(n_plies=1000), "n_plies"),
    ]:
        args = dict(shape=64, n_fibres=10)
        args.update(kwargs)
        with pytest.raises(ValueError, match=match):
            make_fibre_puzzle(**args)


def test_fibre_uint64_and_shortfall(caplog: pytest.LogCaptureFixture) -> None:
    p = make_fibre_puzzle(
        shape=48, n_fibres=400, seed=1, length=(12.0, 20.0), diameter=(3.0, 4.0), dtype=np.uint64, max_candidates=600
    )
    ids = p.features["label"].to_numpy()
    assert ids.dtype == np.uint64 and np.all(ids > np.uint64(2**53))
    assert p.meta["n_fibres"] < 400 and len(ids) == p.meta["n_fibres"]
    assert any("placed" in r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(np.unique(p.labels)[1:], np.sort(ids))


def test_single_attribute_f1_follows_the_design(caplog: pytest.LogCaptureFixture) -> None:
    # the word shares each informative attribute's mode with 2 of the 3 background
    # clusters: selecting that mode gives F1 = 2w / (2w + 2/3 (1 - w)) for word share w
    big = make_sphere_puzzle(grid=(2, 8, 12), shape=(16, 64, 96), n_attributes=4, seed=0)
    assert any("covers" in r.getMessage() for r in caplog.records)  # w ~ 0.29 warns
    for p in (big, make_sphere_puzzle(grid=(8, 16, 16), shape=(48, 96, 96), n_attributes=4)):
        x, t = _attributes(p), p.truth
        w = t.mean()
        predicted = 2 * w / (2 * w + 2 / 3 * (1 - w))
        best = max(_best_interval_f1(x[:, j], t) for j in range(x.shape[1]))
        assert predicted - 0.02 < best < predicted + 0.06, (w, predicted, best)


def test_umap_embedding_separates_the_word() -> None:
    from napari_volume_puzzle.auto.projection import project

    p = make_sphere_puzzle(grid=(8, 16, 16), shape=(48, 96, 96), n_attributes=8, seed=8)
    t = p.truth == 1
    y = project(_zscore(_attributes(p)), "umap", seed=0)
    modes = _mode_clusters(y)
    assert max(_f1(modes == m, t) for m in np.unique(modes)) > 0.95


def test_truth_for_looks_ids_up_exactly():
    pz = make_sphere_puzzle(grid=8, shape=48, word="V", seed=4, dtype=np.uint64)
    ids = pz.features["label"].to_numpy()
    lookup = dict(zip(ids.tolist(), np.asarray(pz.truth).tolist()))
    query = np.random.default_rng(0).permutation(ids)[:100]
    np.testing.assert_array_equal(pz.truth_for(query), [lookup[int(i)] for i in query])
    with pytest.raises(ValueError, match="not segments"):
        pz.truth_for(np.array([0], np.uint64))


# --------------------------------------------------------------------------- dense segmentations


def _segment_index(seg: DenseSegmentation) -> np.ndarray:
    """Position in ``seg.ids`` of every voxel's id."""
    order = np.argsort(seg.ids)
    return order[np.searchsorted(seg.ids[order], seg.labels)]


def _voronoi_reference(seg: DenseSegmentation) -> np.ndarray:
    """Each voxel's owner by brute force: the first seed of least weighted physical distance."""
    sp = np.array(seg.spacing)
    z, y, x = (np.arange(n) * s for n, s in zip(seg.labels.shape, sp, strict=True))
    s = seg.seeds * sp
    dz = z[:, None, None, None] - s[:, 0]
    dy = y[None, :, None, None] - s[:, 1]
    dx = x[None, None, :, None] - s[:, 2]
    key = (dz * dz + dy * dy + dx * dx) * (1.0 / (seg.weights * seg.weights))
    return np.argmin(key, axis=-1)


def _capsule_owner(seg: DenseSegmentation) -> np.ndarray:
    """Index (into ``seg.ids``) of the last fibre whose tube covers each voxel, -1 where none."""
    sp = np.array(seg.spacing)
    p = np.stack(np.meshgrid(*(np.arange(n) * s for n, s in zip(seg.labels.shape, sp, strict=True)), indexing="ij"), -1)
    owner = np.full(seg.labels.shape, -1, np.int64)
    for f, path in enumerate(seg.fibre_paths):
        r = seg.fibre_radius[f]
        for a, b in itertools.pairwise(path):
            e = b - a
            q = p - a
            ll = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
            t = np.clip((q[..., 0] * e[0] + q[..., 1] * e[1] + q[..., 2] * e[2]) / ll, 0.0, 1.0)
            d = q - t[..., None] * e
            inside = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2] <= r * r
            owner[inside] = seg.n_cells + f
    return owner


@pytest.mark.parametrize(
    ("shape", "spacing", "dtype"),
    [
        ((13, 17, 15), (2.0, 1.0, 1.5), np.uint32),
        ((10, 12, 20), (1.0, 1.0, 1.0), np.uint64),
        ((9, 30, 11), (40.0, 32.0, 32.0), np.int64),
    ],
)
def test_dense_matches_brute_force(shape, spacing, dtype) -> None:
    seg = make_dense_segmentation(shape, 40, n_fibres=3, spacing=spacing, fibre_radius=(1.0, 2.0), dtype=dtype, seed=7)
    got = _segment_index(seg)
    fibre = _capsule_owner(seg)
    cells = _voronoi_reference(seg)
    expected = np.where(fibre >= 0, fibre, cells)
    # a cell the fibres cover entirely keeps its seed voxel (the only exception)
    restored = np.flatnonzero(np.bincount(expected.ravel(), minlength=seg.ids.size) == 0)
    for j in restored:
        assert j < seg.n_cells
        expected[tuple(seg.seeds[j])] = j
    assert seg.meta["restored"] == restored.size
    np.testing.assert_array_equal(got, expected)
    assert (fibre >= 0).any()


def test_dense_voronoi_alone_is_the_brute_force_argmin() -> None:
    seg = make_dense_segmentation((11, 14, 16), 60, n_fibres=0, spacing=(3.0, 1.0, 2.0), size_sigma=0.8, seed=2)
    np.testing.assert_array_equal(_segment_index(seg), _voronoi_reference(seg))


def test_dense_segments_and_ids() -> None:
    seg = make_dense_segmentation((24, 32, 40), 150, n_fibres=6, seed=1)
    assert seg.labels.dtype == np.uint32 and seg.ids.dtype == np.uint32
    n = 156
    assert seg.ids.size == n and np.unique(seg.ids).size == n
    assert int(seg.ids.min()) > 65535
    assert np.diff(np.sort(seg.ids)).min() > 1  # random, not consecutive
    ids = np.unique(seg.labels)  # dense: no background
    np.testing.assert_array_equal(ids, np.sort(seg.ids))
    np.testing.assert_array_equal(seg.voxel_count, np.bincount(_segment_index(seg).ravel(), minlength=n))
    assert seg.kind.tolist() == ["cell"] * 150 + ["fibre"] * 6
    assert seg.n_cells == 150 and seg.n_fibres == 6 and seg.weights.shape == (150,)
    # every cell owns its seed voxel unless a fibre runs over it
    at_seed = _segment_index(seg)[tuple(seg.seeds.T)]
    assert np.all((at_seed == np.arange(150)) | (at_seed >= 150))
    # fibres are long: each spans at least half of the volume's diagonal, end to end
    diag = np.linalg.norm((np.array(seg.labels.shape) - 1) * np.array(seg.spacing))
    assert all(np.linalg.norm(p[-1] - p[0]) >= 0.5 * diag for p in seg.fibre_paths)
    json.dumps(seg.meta)


def test_dense_is_deterministic_and_independent_of_threads() -> None:
    import numba

    kw = dict(shape=(20, 24, 28), n_cells=80, n_fibres=4, spacing=(2.0, 1.0, 1.0), seed=5)
    a = make_dense_segmentation(**kw)
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        b = make_dense_segmentation(**kw)
    finally:
        numba.set_num_threads(before)
    for x, y in ((a.labels, b.labels), (a.ids, b.ids), (a.voxel_count, b.voxel_count), (a.seeds, b.seeds)):
        np.testing.assert_array_equal(x, y)
    c = make_dense_segmentation(**{**kw, "seed": 6})
    assert not np.array_equal(a.ids, c.ids) and not np.array_equal(a.labels == a.ids[0], c.labels == c.ids[0])


def test_dense_sizes_are_heavy_tailed() -> None:
    def ratio(sigma: float) -> float:
        seg = make_dense_segmentation((32, 64, 64), 400, n_fibres=0, size_sigma=sigma, seed=0)
        q1, q50, q99 = np.quantile(seg.voxel_count, [0.01, 0.5, 0.99])
        return q99 / q50, q99 / q1

    heavy, plain = ratio(0.35), ratio(0.0)
    assert heavy[0] > 8 and heavy[1] > 200, heavy  # measured 12, 530
    assert plain[0] < 4 and plain[1] < 30, plain  # measured 2.6, 10


@pytest.mark.parametrize("spacing", [(2.0, 1.0, 1.0), (40.0, 32.0, 32.0), (1.0, 1.0, 1.0)])
def test_dense_cells_follow_the_spacing(spacing) -> None:
    # physically isotropic cells: their extent in voxels along z against x is sx / sz
    seg = make_dense_segmentation((40, 80, 80), 200, n_fibres=0, spacing=spacing, seed=0)
    idx = _segment_index(seg).ravel()
    z, _, x = (a.ravel().astype(float) for a in np.indices(seg.labels.shape))

    def std(a: np.ndarray) -> np.ndarray:
        n = np.bincount(idx, minlength=200)
        m = np.bincount(idx, a, minlength=200) / n
        return np.sqrt(np.maximum(np.bincount(idx, a * a, minlength=200) / n - m * m, 0.0))

    big = seg.voxel_count > 100
    ratio = float(np.median(std(z)[big] / std(x)[big]))
    assert ratio == pytest.approx(spacing[2] / spacing[0], rel=0.08)


def test_dense_dtypes_and_id_offsets() -> None:
    big = make_dense_segmentation((8, 9, 10), 30, n_fibres=2, dtype=np.uint64, seed=0)
    assert big.labels.dtype == np.uint64 and int(big.ids.min()) >= 2**32
    np.testing.assert_array_equal(np.unique(big.labels), np.sort(big.ids))
    small = make_dense_segmentation((8, 9, 10), 30, n_fibres=2, dtype=np.uint16, id_offset=1, seed=0)
    assert small.labels.dtype == np.uint16 and np.unique(small.labels).size == 32
    # the same seed grows the same cells whatever the dtype
    np.testing.assert_array_equal(_segment_index(big), _segment_index(small))
    signed = make_dense_segmentation((8, 9, 10), 30, dtype=np.int32, seed=0)
    assert signed.labels.dtype == np.int32 and int(signed.ids.min()) >= 65536
    tight = make_dense_segmentation((4, 4, 4), 5, n_fibres=0, dtype=np.uint8, id_offset=250, seed=0)
    assert set(tight.ids.tolist()) <= set(range(250, 256)) and tight.ids.size == 5


def test_dense_keeps_cells_the_fibres_cover() -> None:
    # many small cells under thick fibres: some lie wholly inside a tube
    seg = make_dense_segmentation((16, 16, 16), 400, n_fibres=12, fibre_radius=(3.0, 4.0), seed=0)
    assert seg.meta["restored"] > 0
    assert np.unique(seg.labels).size == 412 and seg.voxel_count.min() >= 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(shape=(4, 4, 4), n_cells=65), "exceeds the 64 voxels"),
        (dict(shape=(4, 4, 4), n_cells=0), "n_cells"),
        (dict(shape=8, n_cells=4, spacing=(1.0, -1.0, 1.0)), "spacing"),
        (dict(shape=8, n_cells=4, size_sigma=-1.0), "size_sigma"),
        (dict(shape=8, n_cells=4, fibre_radius=(2.0, 1.0)), "fibre_radius"),
        (dict(shape=8, n_cells=4, dtype=np.float32), "integer dtype"),
        (dict(shape=8, n_cells=4, dtype=np.uint16), "id_offset"),
        (dict(shape=8, n_cells=10, dtype=np.uint8, id_offset=250), "at most 6 segments"),
        (dict(shape=8, n_cells=4, n_fibres=-1), "n_fibres"),
    ],
)
def test_dense_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_dense_segmentation(**kwargs)
