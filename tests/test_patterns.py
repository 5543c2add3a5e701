"""The pattern finder against independent references: neighbour graphs by brute force, the
join-count null by enumerating every permutation, and the hidden word of sphere puzzles
whose strongest clusters (decoys) carry no spatial pattern."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest

import napari_volume_puzzle as vp
from napari_volume_puzzle.auto.patterns import (
    NeighbourGraph,
    centroids,
    find_patterns,
    neighbour_graph,
    spatial_coherence,
    table_positions,
)
from napari_volume_puzzle.data.synthetic import best_peak_f1


def _random_labels(rng: np.random.Generator, shape=(9, 10, 11), n=12, dtype=np.uint64) -> tuple[np.ndarray, np.ndarray]:
    """Blocky random labels with ids far above 2**32, some background."""
    ids = np.sort(rng.choice(2**40, n, replace=False).astype(np.uint64) + np.uint64(70000))
    coarse = rng.integers(0, n + 1, size=tuple(-(-s // 3) for s in shape))
    big = np.repeat(np.repeat(np.repeat(coarse, 3, 0), 3, 1), 3, 2)[: shape[0], : shape[1], : shape[2]]
    noise = rng.random(shape) < 0.1
    big = np.where(noise, rng.integers(0, n + 1, size=shape), big)
    lut = np.concatenate([[0], ids]).astype(np.uint64)
    return lut[big].astype(dtype), ids


def _brute_face_pairs(labels: np.ndarray, ids: np.ndarray) -> set[tuple[int, int]]:
    row = {int(v): i for i, v in enumerate(ids)}
    pairs = set()
    for axis in range(3):
        a = np.moveaxis(labels, axis, 0)
        for u, w in zip(a[:-1].ravel().tolist(), a[1:].ravel().tolist(), strict=True):
            if u and w and u != w and u in row and w in row:
                i, j = row[u], row[w]
                pairs.add((min(i, j), max(i, j)))
    return pairs


@pytest.mark.parametrize("seed", range(4))
def test_face_adjacency_is_every_pair_of_touching_segments(seed):
    rng = np.random.default_rng(seed)
    labels, ids = _random_labels(rng, dtype=[np.uint64, np.uint32, np.int64, np.uint16][seed] if seed else np.uint64)
    if labels.dtype.itemsize < 8:  # ids that fit the dtype
        ids = np.unique(labels[labels > 0]).astype(np.uint64)
    # nodes in a shuffled order, one id absent from the volume, one segment not a node
    nodes = np.append(rng.permutation(ids[1:]), np.uint64(12345))
    g = neighbour_graph(labels=labels, segment_ids=nodes, kind="faces")
    assert g.kind == "faces" and g.n == len(nodes)
    assert bool(np.all(g.ei < g.ej))
    assert set(zip(g.ei.tolist(), g.ej.tolist(), strict=True)) == _brute_face_pairs(labels, nodes)
    assert g.n_edges == len(set(zip(g.ei.tolist(), g.ej.tolist(), strict=True)))  # no repeats


@pytest.mark.parametrize("k", [1, 3, 8])
def test_knn_graph_joins_each_point_to_its_k_nearest(k):
    rng = np.random.default_rng(k)
    pos = rng.normal(size=(60, 3)) * [3.0, 1.0, 0.5]
    g = neighbour_graph(positions=pos, k=k)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    np.fill_diagonal(d, np.inf)
    want = {(min(i, j), max(i, j)) for i in range(60) for j in np.argsort(d[i])[:k].tolist()}
    assert set(zip(g.ei.tolist(), g.ej.tolist(), strict=True)) == want
    assert g.kind == "knn" and g.k == k


def test_knn_graph_leaves_segments_without_a_position_alone():
    pos = np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 1], [0, 0, 3]], float)
    g = neighbour_graph(positions=pos, k=1)
    assert set(zip(g.ei.tolist(), g.ej.tolist(), strict=True)) == {(0, 2), (2, 3)}


def test_centroids_are_the_mean_voxel_positions():
    rng = np.random.default_rng(5)
    labels, ids = _random_labels(rng)
    nodes = np.append(ids[::-1], np.uint64(3))
    got = centroids(labels, nodes, spacing=(2.0, 0.5, 1.0))
    for i, v in enumerate(nodes):
        where = np.argwhere(labels == v)
        if len(where):
            np.testing.assert_allclose(got[i], where.mean(axis=0) * [2.0, 0.5, 1.0], rtol=1e-12)
        else:
            assert np.isnan(got[i]).all()


def test_auto_graph_falls_back_to_centroids_where_segments_do_not_touch():
    pz = vp.make_sphere_puzzle(grid=(3, 9, 13), shape=(24, 72, 104), seed=0)
    ids = pz.features["label"].to_numpy()
    g = neighbour_graph(labels=pz.labels, segment_ids=ids, k=4)
    assert g.kind == "knn"  # spheres never touch
    ref = neighbour_graph(positions=centroids(pz.labels, ids), k=4)
    assert np.array_equal(g.ei, ref.ei) and np.array_equal(g.ej, ref.ej)
    dense = vp.data.make_dense_segmentation(shape=(48, 48, 48), n_cells=200, seed=0)
    dids = np.unique(dense.labels[dense.labels > 0])
    assert neighbour_graph(labels=dense.labels, segment_ids=dids).kind == "faces"


def test_a_lazy_volume_gives_the_same_graph_and_centroids_block_by_block():
    import dask.array as da

    rng = np.random.default_rng(7)
    labels, ids = _random_labels(rng, shape=(40, 30, 50), n=40)
    nodes = rng.permutation(ids)
    lazy = da.from_array(labels, chunks=(13, 16, 21))  # blocks of uneven sizes
    for kind in ("faces", "knn"):
        want = neighbour_graph(labels=labels, segment_ids=nodes, kind=kind)
        got = neighbour_graph(labels=lazy, segment_ids=nodes, kind=kind)
        assert np.array_equal(got.ei, want.ei) and np.array_equal(got.ej, want.ej)
    np.testing.assert_allclose(centroids(lazy, nodes, (2.0, 1.0, 0.5)), centroids(labels, nodes, (2.0, 1.0, 0.5)))


@pytest.mark.slow
def test_the_face_graph_of_a_zarr_volume_on_a_distributed_cluster(tmp_path):
    """The blocks' keys pickle: worker processes build the graph of a zarr volume."""
    import dask.array as da
    import zarr
    from distributed import Client, LocalCluster

    rng = np.random.default_rng(8)
    labels, ids = _random_labels(rng, shape=(36, 40, 44), n=30)
    z = zarr.create_array(store=str(tmp_path / "v.zarr"), shape=labels.shape, chunks=(12, 20, 22), dtype=labels.dtype)
    z[...] = labels
    want = neighbour_graph(labels=labels, segment_ids=ids, kind="faces")
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster, Client(cluster):
        got = neighbour_graph(labels=da.from_zarr(str(tmp_path / "v.zarr")), segment_ids=ids, kind="faces")
    assert np.array_equal(got.ei, want.ei) and np.array_equal(got.ej, want.ej) and got.n_edges > 50


def _exact_null(groups: np.ndarray, ei: np.ndarray, ej: np.ndarray) -> tuple[float, float]:
    """Mean and standard deviation of the join count over every permutation of the groups."""
    counts = [int(np.sum(np.asarray(p)[ei] == np.asarray(p)[ej])) for p in itertools.permutations(groups.tolist())]
    return float(np.mean(counts)), float(np.std(counts))


@pytest.mark.parametrize("seed", range(5))
def test_join_count_null_is_the_mean_and_deviation_over_every_permutation(seed):
    rng = np.random.default_rng(seed)
    n = 8
    groups = rng.integers(0, 1 + seed % 3 + 1, n)
    pairs = sorted({tuple(sorted(rng.choice(n, 2, replace=False).tolist())) for _ in range(6 + 3 * seed)})
    ei, ej = (np.array(c, np.int64) for c in zip(*pairs, strict=True))
    g = NeighbourGraph(ei, ej, n, "knn")
    mean, sd = _exact_null(groups, ei, ej)
    c = spatial_coherence(groups, g)
    assert c.joins == int(np.sum(groups[ei] == groups[ej]))
    assert math.isclose(c.expected, mean, rel_tol=1e-12, abs_tol=1e-12)
    assert math.isclose(c.std, sd, rel_tol=1e-9, abs_tol=1e-9)
    if sd > 0:
        assert math.isclose(c.z, (c.joins - mean) / sd, rel_tol=1e-9)


def test_random_permutations_agree_with_the_exact_null():
    from napari_volume_puzzle.auto._patterns_kernels import permuted_joins

    rng = np.random.default_rng(0)
    g = neighbour_graph(positions=rng.random((400, 3)), k=5)
    groups = rng.integers(0, 4, 400)
    c = spatial_coherence(groups, g, n_permutations=2000, seed=1)
    perm = permuted_joins.serial(g.ei, g.ej, groups.astype(np.int64), np.arange(4000, dtype=np.int64))
    assert abs(perm.mean() - c.expected) < 4 * c.std / np.sqrt(4000)
    assert abs(perm.std() - c.std) < 0.05 * c.std
    assert 0.02 < c.p_value <= 1  # random groups: no coherence


def test_coherence_leaves_out_unscored_segments_and_is_deterministic():
    rng = np.random.default_rng(1)
    pos = rng.random((300, 3))
    g = neighbour_graph(positions=pos, k=6)
    groups = (pos[:, 0] > 0.5).astype(np.int64)
    groups[rng.random(300) < 0.2] = -1
    c = spatial_coherence(groups, g, n_permutations=99, seed=7)
    keep = groups >= 0
    # the same graph restricted by hand to the scored segments
    e = keep[g.ei] & keep[g.ej]
    new = np.cumsum(keep) - 1
    sub = NeighbourGraph(new[g.ei[e]], new[g.ej[e]], int(keep.sum()), "knn")
    assert spatial_coherence(groups[keep], sub, n_permutations=99, seed=7) == c
    assert c.n == keep.sum() and c.edges == e.sum()
    assert c.z > 10 and 0.5 < c.excess <= 1  # a half-space split is coherent
    assert spatial_coherence(groups, g, n_permutations=99, seed=7) == c  # same seed, same p-value
    assert c.p_value == 0.01  # none of 99 permutations comes near
    shuffled = groups.copy()
    shuffled[keep] = rng.permutation(groups[keep])
    assert abs(spatial_coherence(shuffled, g).z) < 4  # chance


def test_permuted_joins_serial_and_parallel_agree():
    from napari_volume_puzzle.auto._patterns_kernels import permuted_joins

    rng = np.random.default_rng(2)
    ei = rng.integers(0, 500, 3000).astype(np.int64)
    ej = ei + 1 + rng.integers(0, 10, 3000).astype(np.int64)
    labels = rng.integers(0, 4, 511).astype(np.int64)
    seeds = np.arange(40, dtype=np.int64) * 7919
    a = permuted_joins.serial(ei, ej, labels, seeds)
    b = permuted_joins.parallel(ei, ej, labels, seeds)
    assert np.array_equal(a, b) and len(set(a.tolist())) > 5


def test_coherence_errors_name_the_problem():
    g = neighbour_graph(positions=np.random.default_rng(0).random((20, 3)), k=2)
    with pytest.raises(ValueError, match="one entry per node"):
        spatial_coherence(np.zeros(19, int), g)
    with pytest.raises(ValueError, match="integers"):
        spatial_coherence(np.zeros(20), g)
    with pytest.raises(ValueError, match="n_permutations"):
        spatial_coherence(np.zeros(20, int), g, n_permutations=-1)
    with pytest.raises(ValueError, match="kind must be one of"):
        neighbour_graph(positions=np.zeros((3, 3)), kind="delaunay")
    with pytest.raises(ValueError, match="needs the label volume"):
        neighbour_graph(positions=np.zeros((3, 3)), kind="faces")
    with pytest.raises(ValueError, match="segment_ids"):
        neighbour_graph(labels=np.zeros((2, 2, 2), np.uint8))


@pytest.fixture(scope="module")
def decoy_puzzle():
    return vp.make_sphere_puzzle(grid=(8, 16, 16), shape=(64, 128, 128), n_attributes=5, decoys=2, seed=4)


def test_decoys_are_strong_clusters_that_hide_the_word_from_all_attributes(decoy_puzzle):
    pz = decoy_puzzle
    d = pz.features[pz.meta["decoys"]].to_numpy()
    z = (d - d.mean(0)) / d.std(0)
    assert np.corrcoef(z.T)[0, 1] > 0.9  # one shared split
    assert (np.abs(z) < 0.5).mean() < 0.05  # bimodal: hardly any value between the modes
    everything = vp.auto_transfer_function(pz.features, method="pca", seed=0)
    assert best_peak_f1(everything.peak, pz.truth_for(everything.segment_ids))[0] < 0.5
    word = vp.auto_transfer_function(pz.features, pz.meta["informative_attributes"], method="pca", seed=0)
    assert best_peak_f1(word.peak, pz.truth_for(word.segment_ids))[0] > 0.9


def test_find_patterns_ranks_the_informative_attributes_first(decoy_puzzle):
    pz = decoy_puzzle
    stages = []
    found = find_patterns(pz.features, labels=pz.labels, top=4, progress=lambda s, f: stages.append((s, f)))
    assert len(found) == 4
    best = found[0]
    assert sorted(best.attributes) == sorted(pz.meta["informative_attributes"])
    assert best_peak_f1(best.result.peak, pz.truth_for(best.result.segment_ids))[0] > 0.9
    # the result is the run on those attributes, exactly
    run = vp.auto_transfer_function(pz.features, list(best.attributes), method="pca", seed=0)
    assert np.array_equal(run.peak, best.result.peak) and np.array_equal(run.rgba, best.result.rgba)
    g = neighbour_graph(labels=pz.labels, segment_ids=run.segment_ids)
    assert spatial_coherence(run.peak, g, n_permutations=199, seed=0) == best.coherence
    # ranked by the score shrunk 3 % per attribute, every subset of at least 2 of the 7 screened
    keys = [-p.score / 1.03 ** len(p.attributes) for p in found]
    assert keys == sorted(keys)
    screened = [s for s, _ in stages if s.startswith("screening")]
    assert screened[-1] == f"screening {2**7 - 7 - 1}/{2**7 - 7 - 1}"
    fractions = [f for _, f in stages]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0


def test_greedy_search_finds_the_informative_attributes_too(decoy_puzzle):
    pz = decoy_puzzle
    stages = []
    found = find_patterns(
        pz.features,
        positions=np.asarray(pz.meta["centres"], float),
        max_exhaustive=3,
        top=1,
        progress=lambda s, f: stages.append((s, f)),
    )
    assert sorted(found[0].attributes) == sorted(pz.meta["informative_attributes"])
    greedy = [s for s, _ in stages if s.startswith("greedy")]
    assert len(greedy) >= 21 and greedy[0] == "greedy forward: 1 subsets screened"  # a call per subset
    assert any(s.startswith("greedy backward") for s in greedy)
    fractions = [f for _, f in stages]
    assert fractions == sorted(fractions)


def test_find_patterns_reads_the_tables_centroid_columns(decoy_puzzle):
    pz = decoy_puzzle
    centres = np.asarray(pz.meta["centres"], float)
    table = pz.features.assign(centroid_z=centres[:, 0], centroid_y=centres[:, 1], centroid_x=centres[:, 2])
    tab = vp.SegmentTable.from_dataframe(table)
    order = np.argsort(table["label"].to_numpy())  # a SegmentTable's rows are sorted by id
    assert np.array_equal(table_positions(tab), centres[order])
    a = find_patterns(table, top=2)
    b = find_patterns(pz.features, positions=centres, top=2)
    assert [p.attributes for p in a] == [p.attributes for p in b]
    assert all("centroid" not in c for p in a for c in p.attributes)  # positions are not attributes


def test_find_patterns_stops_when_progress_raises(decoy_puzzle):
    class Stop(Exception):
        pass

    calls = []

    def progress(stage, fraction):
        calls.append(stage)
        if len(calls) == 5:
            raise Stop

    with pytest.raises(Stop):
        find_patterns(decoy_puzzle.features, labels=decoy_puzzle.labels, progress=progress)
    assert len(calls) == 5


def test_find_patterns_errors_name_the_problem():
    table = pd.DataFrame({"label": np.arange(1, 51), "a": np.arange(50.0), "b": np.arange(50.0) % 7})
    with pytest.raises(ValueError, match="centroid"):
        find_patterns(table)
    with pytest.raises(ValueError, match="method='axes'"):
        find_patterns(table, positions=np.zeros((50, 3)), method="axes")
    with pytest.raises(ValueError, match="at least 3 usable attributes"):
        find_patterns(table, positions=np.zeros((50, 3)), min_attributes=3)
    with pytest.raises(ValueError, match="rows"):
        find_patterns(table, positions=np.zeros((49, 3)))
    with pytest.raises(ValueError, match="top"):
        find_patterns(table, positions=np.zeros((50, 3)), top=0)


def test_the_screenings_coarse_grid_warnings_stay_out_of_the_log(decoy_puzzle, caplog):
    import logging

    from napari_volume_puzzle.auto.density import kde_grid
    from napari_volume_puzzle.auto.projection import project

    pz = decoy_puzzle
    x = pz.features[pz.meta["informative_attributes"]].to_numpy()
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle.auto.density"):
        kde_grid(project((x - x.mean(0)) / x.std(0), "pca", seed=0), grid_size=16)
        assert any("narrower than a grid cell" in r.getMessage() for r in caplog.records)  # the grid warns
        caplog.clear()
        find_patterns(pz.features, labels=pz.labels, screen_grid=16, top=1)
    assert not [r for r in caplog.records if "narrower than a grid cell" in r.getMessage()]
