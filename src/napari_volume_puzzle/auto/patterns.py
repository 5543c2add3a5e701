"""The pattern finder: which attributes' transfer function organises space the most.

The paper leaves the choice of attributes to the user. :func:`find_patterns` makes it a
search: every candidate subset of attributes gets the automatic transfer function, and the
subset is scored by how far segments that reach the same density peak are spatial
neighbours, beyond chance.

Spatial coherence (:func:`spatial_coherence`)
---------------------------------------------
Over a neighbourhood graph of the segments (:func:`neighbour_graph`: the ``k`` nearest
centroids, or face adjacency in the label volume), the statistic is the join count ``J``:
the number of edges whose two segments reach the same peak. Under the null hypothesis that
the peaks are spread over the segments at random (a permutation of the peak labels over the
scored segments, group sizes kept), its mean and variance are exact
(:func:`join_count_null`: from the group sizes and the node degrees, checked against every
permutation of small graphs), so the score needs no sampling and does not depend on a seed.
The score is the z-score ``(J - E[J]) / sd(J)``: 0 for peaks scattered at random, and 0 for
a single peak (nothing to tell apart); it grows with the number of segments in spatially
coherent groups. ``excess = (J - E[J]) / (m - E[J])`` (``m`` edges) is the same effect on a
0-to-1 scale. An empirical p-value from seeded random permutations (numba, each seeded on
its own, so it does not depend on the number of threads) comes on request. Segments that
did not enter the projection (peak -1) and their edges are left out.

Which graph
-----------
``"faces"``: two segments are neighbours when a voxel face separates them; the natural graph
of a dense segmentation. ``"knn"``: each segment's ``k`` nearest centroids (in the units of
the positions, so give physical positions for anisotropic voxels), symmetrised; the graph of
sparse segmentations, where segments do not touch. ``"auto"`` takes face adjacency from the
labels when at least :data:`MIN_FACE_COVERAGE` of the segments touch another one, and the
nearest centroids otherwise. The graph is built once and shared by every subset, so the
scores of one search are comparable.

The search
----------
Subsets of the prepared attributes (a categorical column and its one-hot columns count as one
attribute), of at least two attributes:

* up to ``max_exhaustive`` attributes, every subset (``2^p - p - 1`` of them);
* beyond, greedy: forward from the best pair, adding the attribute that raises the score
  most while one does, then backward, removing while that raises it; and backward from all
  attributes. Each step evaluates every candidate of that step.

Every subset is screened fast: PCA of the prepared columns (the attributes are prepared
once, for all columns), a ``screen_grid``-node density and straight-line interpolation (a
segment takes the peak of its nearest grid node's ascending manifold, which streamlines
reach too away from the basins' boundaries), and the exact score. The ``shortlist`` best
subsets are then run with the chosen method and parameters by
:func:`~napari_volume_puzzle.auto.pipeline.auto_transfer_function` itself and ranked by
their full score: each ``Pattern.result`` is exactly what a run on those attributes gives.

Measured (``benchmarks/bench_patterns.py``; 2 cores): on sphere puzzles of 4096 segments
whose 8 attributes are the 3 that hide the word, 3 of noise and 2 bimodal decoys, screening
all 247 subsets and running the short list takes about 1.6 s. Over 20 seeds the finder's
first subset is exactly the informative one in 20 (with PCA, and with UMAP for the short
list), where the transfer function of all attributes reaches the word (best-peak
F1 >= 0.9) in 0 (PCA) and 1 (UMAP).
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .params import AutoParams

log = logging.getLogger(__name__)

__all__ = [
    "GRAPH_KINDS",
    "MIN_FACE_COVERAGE",
    "Coherence",
    "NeighbourGraph",
    "Pattern",
    "find_patterns",
    "group_coherence",
    "join_count_null",
    "most_coherent_group",
    "neighbour_graph",
    "spatial_coherence",
]

#: the ``graph`` choices of :func:`neighbour_graph` and :func:`find_patterns`
GRAPH_KINDS: tuple[str, ...] = ("auto", "knn", "faces")
#: share of the segments that must touch another one for ``graph="auto"`` to use faces
MIN_FACE_COVERAGE: float = 0.9

ProgressCallback = Callable[[str, float], None]


@dataclass(frozen=True)
class NeighbourGraph:
    """An undirected simple graph over ``n`` segments (rows of a table).

    Attributes
    ----------
    ei, ej : (m,) int64
        The edges, ``ei < ej``, sorted, without repeats.
    n : int
        Number of nodes.
    kind : {"knn", "faces"}
        How it was built.
    k : int or None
        Neighbours per segment of a ``"knn"`` graph.
    """

    ei: np.ndarray
    ej: np.ndarray
    n: int
    kind: str
    k: int | None = None

    @property
    def n_edges(self) -> int:
        return int(self.ei.shape[0])

    def degree(self) -> np.ndarray:
        """``(n,)`` int64: the number of neighbours of each node."""
        return np.bincount(self.ei, minlength=self.n) + np.bincount(self.ej, minlength=self.n)


def _edges(keys: np.ndarray, n: int, kind: str, k: int | None = None) -> NeighbourGraph:
    keys = np.unique(keys)
    return NeighbourGraph(keys // n if n else keys, keys % n if n else keys, n, kind, k)


def _knn_graph(positions: np.ndarray, k: int) -> NeighbourGraph:
    from scipy.spatial import cKDTree

    n = positions.shape[0]
    kk = min(k, n - 1)
    if kk < 1:
        return NeighbourGraph(np.empty(0, np.int64), np.empty(0, np.int64), n, "knn", k)
    _, nb = cKDTree(positions).query(positions, k=kk + 1)
    i = np.repeat(np.arange(n, dtype=np.int64), kk)
    j = nb[:, 1:].astype(np.int64).ravel()
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    keep = lo != hi  # duplicate positions: a point may list itself after another one
    return _edges(lo[keep] * n + hi[keep], n, "knn", k)


def _block_face_keys(block: np.ndarray, sorted_ids: np.ndarray) -> np.ndarray:
    from ._patterns_kernels import face_pairs

    with _parallel():
        return np.unique(face_pairs(_labels_array(block), sorted_ids))


def _block_centroid_sums(block: np.ndarray, sorted_ids: np.ndarray, offset: tuple[int, ...]) -> tuple:
    from ._patterns_kernels import centroid_sums

    with _parallel():
        sums, counts = centroid_sums(_labels_array(block), sorted_ids)
    return sums + counts[:, None] * np.asarray(offset, float), counts


def _blockwise(labels: Any, fn: Callable, sorted_ids: np.ndarray, halo: bool) -> list:
    """``fn`` on every block of a lazy volume (with a one-voxel halo, or with the block's
    offset), on dask's current scheduler (a ``dask.distributed`` cluster included); the
    blocks' results in order."""
    import dask

    from ..data.chunked import _as_dask, block_bounds, halo_blocks

    lab = _as_dask(labels, None)
    if halo:
        tasks = [dask.delayed(fn, pure=True)(b, sorted_ids) for b in halo_blocks(lab)]
    else:
        offsets = [tuple(a for a, _ in bounds) for bounds in block_bounds(lab.chunks)]
        blocks = lab.to_delayed().ravel()
        tasks = [dask.delayed(fn, pure=True)(b, sorted_ids, o) for b, o in zip(blocks, offsets, strict=True)]
    return list(dask.compute(*tasks))


def _face_graph(labels: Any, segment_ids: np.ndarray) -> NeighbourGraph:
    from ._patterns_kernels import face_pairs

    order = np.argsort(segment_ids, kind="stable")
    sorted_ids = segment_ids[order]
    if _is_lazy(labels):  # block by block; a pair across two blocks is in both halos, uniqued
        parts = _blockwise(labels, _block_face_keys, sorted_ids, halo=True)
        keys = np.concatenate(parts) if parts else np.empty(0, np.int64)
    else:
        with _parallel():
            keys = face_pairs(labels, sorted_ids)
    n = len(segment_ids)
    g = _edges(keys, n, "faces")
    # positions in the sorted ids back to table rows; keep ei < ej in row numbers
    a, b = order[g.ei], order[g.ej]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return _edges(lo * n + hi, n, "faces")


def _parallel() -> Any:
    from .._numba import parallel_section

    return parallel_section()


def _is_lazy(a: Any) -> bool:
    from ..data.measure import is_lazy

    return is_lazy(a)


def _labels_array(labels: Any) -> np.ndarray:
    """A 3D label volume the kernels read (:func:`~napari_volume_puzzle._validate.as_label_volume`),
    without negative ids, C-contiguous."""
    from .. import _validate as v

    a = v.as_label_volume(labels, "labels")
    if a.dtype.kind == "i" and a.size and a.min() < 0:
        raise ValueError("labels holds negative ids")
    return np.ascontiguousarray(a)


def centroids(labels: Any, segment_ids: Any, spacing: Sequence[float] | None = None) -> np.ndarray:
    """``(n, 3)`` float64: the mean voxel centre of each of ``segment_ids`` in ``labels``,
    times ``spacing`` (z, y, x); NaN for an id without voxels.

    Examples
    --------
    >>> lab = np.zeros((2, 3, 4), np.uint32); lab[1, :, 2:] = 7; lab[0, 0, 0] = 9
    >>> centroids(lab, [9, 7, 5], spacing=(2.0, 1.0, 1.0)).tolist()
    [[0.0, 0.0, 0.0], [2.0, 1.0, 2.5], [nan, nan, nan]]
    """
    from ._patterns_kernels import centroid_sums

    ids = np.asarray(segment_ids).astype(np.uint64)
    order = np.argsort(ids, kind="stable")
    if _is_lazy(labels):
        if len(labels.shape) != 3:
            raise ValueError(f"labels must be a 3D label volume, got shape {tuple(labels.shape)}")
        parts = _blockwise(labels, _block_centroid_sums, ids[order], halo=False)
        sums = np.sum([p[0] for p in parts], axis=0)
        counts = np.sum([p[1] for p in parts], axis=0)
    else:
        with _parallel():
            sums, counts = centroid_sums(_labels_array(labels), ids[order])
    out = np.full((len(ids), 3), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        out[order] = sums / counts[:, None]
    return out * np.asarray(spacing if spacing is not None else (1.0, 1.0, 1.0), float)


def neighbour_graph(
    *,
    positions: Any = None,
    labels: Any = None,
    segment_ids: Any = None,
    kind: str = "auto",
    k: int = 8,
    spacing: Sequence[float] | None = None,
) -> NeighbourGraph:
    """The neighbourhood graph of the segments, nodes in the order of ``positions`` or
    ``segment_ids``.

    Parameters
    ----------
    positions : (n, 3) float, optional
        Segment centroids (any units; physical ones for anisotropic voxels).
    labels : (Z, Y, X) integer array, optional
        The label volume (0 = background), for face adjacency or for the centroids; a
        lazy one (dask, zarr) is read block by block on dask's current scheduler.
    segment_ids : (n,) integer, optional
        The segments (nodes) in order; needed with ``labels``.
    kind : {"auto", "knn", "faces"}
        See the module docstring.
    k : int
        Nearest centroids per segment for ``"knn"``, in [1, 256].
    spacing : (float, float, float), optional
        Voxel size (z, y, x) for centroids measured from ``labels``.

    Returns
    -------
    NeighbourGraph

    Examples
    --------
    Four points on a line, each joined to its nearest neighbour:

    >>> g = neighbour_graph(positions=[[0, 0, 0], [0, 0, 1], [0, 0, 5], [0, 0, 6]], k=1)
    >>> g.ei.tolist(), g.ej.tolist(), g.kind
    ([0, 2], [1, 3], 'knn')

    Two touching boxes and a third apart: face adjacency joins the first two only.

    >>> lab = np.zeros((4, 4, 8), np.uint32); lab[:, :, :2] = 5; lab[:, :, 2:4] = 70000; lab[:, :, 6:] = 3
    >>> g = neighbour_graph(labels=lab, segment_ids=[3, 5, 70000], kind="faces")
    >>> list(zip(g.ei.tolist(), g.ej.tolist()))
    [(1, 2)]
    """
    from .. import _validate as v

    if kind not in GRAPH_KINDS:
        raise ValueError(f"kind must be one of {GRAPH_KINDS}, got {kind!r}")
    k = v.as_int(k, "k", 1, 256)
    if labels is not None:
        if segment_ids is None:
            raise ValueError("neighbour_graph with labels needs the segment_ids (the nodes, in order)")
        ids = np.asarray(segment_ids)
        if ids.ndim != 1 or ids.dtype.kind not in "ui":
            raise ValueError(f"segment_ids must be a 1D integer array, got {ids.dtype} of shape {ids.shape}")
        ids = ids.astype(np.uint64)
        if len(np.unique(ids)) != len(ids):
            raise ValueError("segment_ids holds repeated ids")
        lab = labels if _is_lazy(labels) else _labels_array(labels)
        if len(lab.shape) != 3 or np.dtype(lab.dtype).kind not in "ui":
            raise ValueError(f"labels must be a 3D integer label volume, got {lab.dtype} of shape {tuple(lab.shape)}")
        if kind in ("auto", "faces"):
            g = _face_graph(lab, ids)
            touching = float((g.degree() > 0).mean()) if g.n else 0.0
            if kind == "faces" or touching >= MIN_FACE_COVERAGE:
                return g
            log.info("only %.0f %% of the segments touch another one: nearest centroids instead", 100 * touching)
        if positions is None:
            positions = centroids(lab, ids, spacing)
    elif kind == "faces":
        raise ValueError("kind='faces' needs the label volume (labels=...)")
    if positions is None:
        raise ValueError("neighbour_graph needs positions or labels")
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] not in (2, 3):
        raise ValueError(f"positions must be an (n, 3) array, got shape {pos.shape}")
    if segment_ids is not None and len(segment_ids) != pos.shape[0]:
        raise ValueError(f"positions has {pos.shape[0]} rows for {len(segment_ids)} segment_ids")
    finite = np.isfinite(pos).all(axis=1)
    if not finite.all():
        # a segment without a position has no neighbours
        rows = np.flatnonzero(finite)
        sub = _knn_graph(pos[rows], k)
        n = pos.shape[0]
        return _edges(rows[sub.ei] * n + rows[sub.ej], n, "knn", k)
    return _knn_graph(pos, k)


@dataclass(frozen=True)
class Coherence:
    """The spatial coherence of a grouping of the segments (see the module docstring).

    Attributes
    ----------
    z : float
        ``(joins - expected) / std``; 0 where ``std`` is 0 (one group).
    joins : int
        Edges whose two segments are in the same group.
    expected, std : float
        Exact mean and standard deviation of ``joins`` over all permutations of the groups
        (:func:`join_count_null`).
    excess : float
        ``(joins - expected) / (edges - expected)``: 0 at chance, 1 when every edge joins
        one group; 0 where undefined.
    edges : int
        Edges between scored segments.
    n : int
        Scored segments (group >= 0).
    p_value : float or None
        Share of ``n_permutations`` random permutations (plus the observed grouping) with
        at least ``joins``; None without permutations.
    """

    z: float
    joins: int
    expected: float
    std: float
    excess: float
    edges: int
    n: int
    p_value: float | None = None


def join_count_null(sizes: Any, degrees: Any) -> tuple[float, float]:
    """Exact mean and standard deviation of the join count (edges whose two ends share a
    group) over all permutations of the groups on a simple graph.

    With ``N`` nodes, ``m`` edges, group sizes ``n_g`` and degrees ``d_i``, let ``P2``,
    ``P3`` be the chances that 2 and 3 distinct nodes drawn without replacement share a
    group, and ``P4`` that two disjoint pairs each share one. Ordered pairs of distinct
    edges that share a node number ``A = sum_i d_i (d_i - 1)``, disjoint ones
    ``B = m (m - 1) - A``, so

        ``E[J] = m P2``,
        ``Var[J] = m (P2 - P2^2) + A (P3 - P2^2) + B (P4 - P2^2)``.

    Parameters
    ----------
    sizes : (G,) int
        Nodes per group (empty groups allowed).
    degrees : (N,) int
        Degree of every node (``N = sizes.sum()``).

    Returns
    -------
    (mean, std) : float

    Examples
    --------
    A triangle with two nodes in one group: one of its 3 edges joins them, always.

    >>> join_count_null([2, 1], [2, 2, 2])
    (1.0, 0.0)
    """
    n_g = np.asarray(sizes, dtype=np.float64)
    d = np.asarray(degrees, dtype=np.float64)
    n = float(n_g.sum())
    if d.shape[0] != int(n):
        raise ValueError(f"degrees has {d.shape[0]} nodes, the groups {int(n)}")
    m = float(d.sum()) / 2.0
    if n < 2 or m == 0:
        return 0.0, 0.0
    pairs = n_g * (n_g - 1)
    p2 = float(pairs.sum()) / (n * (n - 1))
    p3 = float((pairs * (n_g - 2)).sum()) / (n * (n - 1) * (n - 2)) if n > 2 else 0.0
    if n > 3:
        same = float((pairs * (n_g - 2) * (n_g - 3)).sum()) + float(pairs.sum()) ** 2 - float((pairs**2).sum())
        p4 = same / (n * (n - 1) * (n - 2) * (n - 3))
    else:
        p4 = 0.0
    a = float((d * (d - 1)).sum())
    b = m * (m - 1) - a
    var = m * (p2 - p2 * p2) + a * (p3 - p2 * p2) + b * (p4 - p2 * p2)
    return m * p2, float(np.sqrt(max(var, 0.0)))


def _permutation_seeds(seed: int, n_permutations: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 2**31 - 1, size=n_permutations).astype(np.int64)


def spatial_coherence(groups: Any, graph: NeighbourGraph, *, n_permutations: int = 0, seed: int = 0) -> Coherence:
    """How far segments of the same group are neighbours in ``graph``, beyond chance.

    Parameters
    ----------
    groups : (n,) int
        Group of each node (e.g. ``AutoResult.peak``); negative = not scored.
    graph : NeighbourGraph
        Over the same ``n`` nodes.
    n_permutations : int
        Random permutations for an empirical p-value (numba, seeded; 0: none), in
        [0, 100000]. The z-score needs none: its mean and deviation are exact.
    seed : int
        Seed of the permutations.

    Returns
    -------
    Coherence

    Examples
    --------
    A row of 40 segments, the left half in group 0 and the right half in group 1, is
    coherent; the same groups alternating are anti-coherent. With ``k=2`` each segment is
    joined to both of its neighbours, the two ends also to their second one: 41 edges, of
    which only (19, 20) crosses the halves; by chance ``41 * (2 * 20 * 19) / (40 * 39)``
    would join one group:

    >>> g = neighbour_graph(positions=np.c_[np.zeros((40, 2)), np.arange(40)], k=2)
    >>> halves = np.repeat([0, 1], 20)
    >>> c = spatial_coherence(halves, g, n_permutations=99)
    >>> c.joins, c.edges, round(c.expected, 2), c.z > 5, c.p_value
    (40, 41, 19.97, True, 0.01)
    >>> spatial_coherence(np.arange(40) % 2, g).z < -5
    True
    >>> spatial_coherence(np.zeros(40, int), g).z  # one group: nothing to tell apart
    0.0
    """
    from .. import _validate as v
    from ._patterns_kernels import permuted_joins, same_label_joins

    n_permutations = v.as_int(n_permutations, "n_permutations", 0, 100_000)
    g = np.asarray(groups)
    if g.shape != (graph.n,):
        raise ValueError(f"groups must have one entry per node ({graph.n}), got shape {g.shape}")
    if g.dtype.kind not in "iu":
        raise ValueError(f"groups must be integers, got {g.dtype}")
    g = g.astype(np.int64)
    valid = g >= 0
    keep = valid[graph.ei] & valid[graph.ej]
    new = np.cumsum(valid) - 1
    ei, ej = new[graph.ei[keep]], new[graph.ej[keep]]
    labels = g[valid]
    n, m = int(labels.shape[0]), int(ei.shape[0])
    joins = int(same_label_joins(ei, ej, labels)) if m else 0
    if n < 2 or m == 0:
        return Coherence(0.0, joins, float(joins), 0.0, 0.0, m, n)
    degrees = np.bincount(ei, minlength=n) + np.bincount(ej, minlength=n)
    expected, std = join_count_null(np.bincount(labels), degrees)
    # a z below the rounding of the moments is no signal (one group: std is 0 up to rounding)
    z = (joins - expected) / std if std > 1e-9 * max(1.0, expected) else 0.0
    excess = (joins - expected) / (m - expected) if m - expected > 1e-9 * m else 0.0
    p_value = None
    if n_permutations:
        perm = permuted_joins(n_permutations * m, ei, ej, labels, _permutation_seeds(seed, n_permutations))
        p_value = float((1 + np.count_nonzero(perm >= joins)) / (1 + n_permutations))
    return Coherence(float(z), joins, float(expected), std, float(excess), m, n, p_value)


def group_coherence(groups: Any, graph: NeighbourGraph) -> tuple[np.ndarray, np.ndarray]:
    """Per group ``g`` (``0 .. max(groups)``): the edges inside it, and their exact mean
    ``m * n_g (n_g - 1) / (N (N - 1))`` under random permutations of the groups (``m``
    edges between the ``N`` scored segments, ``groups >= 0``).

    Returns
    -------
    joins : (G,) int64
    expected : (G,) float64

    Examples
    --------
    >>> g = neighbour_graph(positions=np.c_[np.zeros((40, 2)), np.arange(40)], k=2)
    >>> joins, expected = group_coherence(np.repeat([0, 1], 20), g)
    >>> joins.tolist(), np.round(expected, 2).tolist()
    ([20, 20], [9.99, 9.99])
    """
    gr = np.asarray(groups).astype(np.int64)
    if gr.shape != (graph.n,):
        raise ValueError(f"groups must have one entry per node ({graph.n}), got shape {gr.shape}")
    n_groups = int(gr.max(initial=-1)) + 1
    valid = gr >= 0
    a, b = gr[graph.ei], gr[graph.ej]
    keep = (a >= 0) & (b >= 0)
    m = int(keep.sum())
    inside = keep & (a == b)
    joins = np.bincount(a[inside], minlength=n_groups).astype(np.int64)
    sizes = np.bincount(gr[valid], minlength=n_groups).astype(np.float64)
    n = float(valid.sum())
    expected = m * sizes * (sizes - 1) / (n * (n - 1)) if n > 1 else np.zeros(n_groups)
    return joins, expected


def most_coherent_group(groups: Any, graph: NeighbourGraph) -> int:
    """The group whose inside edges exceed chance the most, ``(J_g - E_g) / sqrt(E_g)``
    (:func:`group_coherence`); -1 without groups."""
    joins, expected = group_coherence(groups, graph)
    if joins.size == 0:
        return -1
    with np.errstate(divide="ignore", invalid="ignore"):
        score = np.where(expected > 0, (joins - expected) / np.sqrt(expected), -np.inf)
    return int(np.argmax(score))


@dataclass(frozen=True)
class Pattern:
    """One attribute subset found by :func:`find_patterns`.

    Attributes
    ----------
    attributes : tuple of str
        Columns of the table (before encoding).
    score : float
        ``coherence.z`` of ``result``.
    coherence : Coherence
        Of ``result.peak`` over the search's graph.
    result : AutoResult
        The automatic transfer function on ``attributes`` with the search's method and
        parameters (what ``auto_transfer_function(table, attributes, ...)`` gives).
    screen_score : float
        The subset's z-score in the fast screening.
    peak : int
        The peak of ``result`` whose segments are neighbours the most beyond chance
        (:func:`most_coherent_group`): the one to highlight first.
    """

    attributes: tuple[str, ...]
    score: float
    coherence: Coherence
    result: Any
    screen_score: float
    peak: int = -1


def table_positions(tab: Any) -> np.ndarray | None:
    """``(n, 3)`` centroids from the table's columns (``centroid_z/y/x`` as
    :func:`~napari_volume_puzzle.data.measure.measure_segments` writes them, scikit-image's
    ``centroid-0/1/2``, or ``z, y, x``), or None."""
    for names in (
        ("centroid_z", "centroid_y", "centroid_x"),
        ("centroid-0", "centroid-1", "centroid-2"),
        ("z", "y", "x"),
    ):
        if all(c in tab.numeric_columns for c in names):
            return np.column_stack([tab.column(c) for c in names]).astype(np.float64)
    return None


_POSITION_KEYS = ("\0position z", "\0position y", "\0position x")


def _with_positions(table: Any, positions: Any) -> tuple[Any, np.ndarray | None]:
    """The table as a SegmentTable, and ``positions`` (in the rows of ``table``, a
    DataFrame's or a SegmentTable's own) in the SegmentTable's rows (sorted by id)."""
    import pandas as pd

    from ..data.table import SegmentTable
    from .pipeline import _as_table

    if positions is None:
        return _as_table(table), None
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must be an (n, 3) array, got shape {pos.shape}")
    if not isinstance(table, pd.DataFrame):
        tab = _as_table(table)
        if pos.shape[0] != len(tab.ids):
            raise ValueError(f"positions has {pos.shape[0]} rows for a table of {len(tab.ids)} rows")
        return tab, pos
    if pos.shape[0] != len(table):
        raise ValueError(f"positions has {pos.shape[0]} rows for a table of {len(table)} rows")
    # carried through the conversion (rows sorted by id, a background row dropped) as columns
    marked = table.assign(**{k: pos[:, a] for a, k in enumerate(_POSITION_KEYS)})
    full = SegmentTable.from_dataframe(marked)
    moved = np.column_stack([full.column(k) for k in _POSITION_KEYS])
    keep = [c for c in full.numeric_columns if c not in _POSITION_KEYS]
    tab = SegmentTable._from_parts(
        full.ids,
        full.frame.drop(columns=list(_POSITION_KEYS)),
        full.has_attributes,
        keep,
        full.categorical_columns,
        full.excluded_columns,
    )
    return tab, moved


def _column_groups(names: Sequence[str], used: Sequence[str]) -> dict[str, np.ndarray]:
    """Prepared-matrix columns of each used table column (one-hot ``c=value`` columns
    belong to ``c``)."""
    out: dict[str, np.ndarray] = {}
    for c in used:
        cols = [i for i, nm in enumerate(names) if nm == c or nm.startswith(c + "=")]
        if cols:
            out[c] = np.asarray(cols)
    return out


class _Screen:
    """The fast screening of subsets, memoised."""

    def __init__(
        self,
        tab: Any,
        fm: Any,
        groups: dict[str, np.ndarray],
        graph: NeighbourGraph,
        params: AutoParams,
        grid: int,
    ) -> None:
        self.ids = np.asarray(tab.ids, dtype=np.uint64)
        self.used = np.zeros(len(self.ids), bool)
        self.used[fm.rows] = True
        self.fm, self.groups, self.graph = fm, groups, graph
        self.params = params.replace(method="pca", grid_size=grid, interpolation="linear", projection_params={})
        self.scores: dict[tuple[str, ...], float] = {}
        self._thread = threading.get_ident()

    def filter(self, record: logging.LogRecord) -> bool:
        """Drop the density's warnings of the screening thread (a coarse screening grid)."""
        return record.thread != self._thread

    def __call__(self, subset: tuple[str, ...]) -> float:
        if subset in self.scores:
            return self.scores[subset]
        from .pipeline import _from_embedding
        from .projection import project

        cols = np.concatenate([self.groups[c] for c in subset])
        emb = np.full((len(self.ids), 2), np.nan)
        emb[self.fm.rows] = project(self.fm.X[:, cols], "pca", seed=self.params.seed)
        res = _from_embedding(self.ids, self.used, emb, list(subset), self.params, transfer=None)
        z = spatial_coherence(res.peak, self.graph).z
        self.scores[subset] = z
        return z


def _rank_key(z: float, size: int, parsimony: float) -> float:
    """Sort key, best first: the score shrunk by ``(1 + parsimony)`` per attribute."""
    factor = (1.0 + parsimony) ** size
    return -(z / factor if z >= 0 else z * factor)


def _candidates(
    names: Sequence[str], min_size: int, max_exhaustive: int, screen: _Screen, step: Callable[[str, float], None]
) -> None:
    """Screen the subsets of the search (module docstring); fills ``screen.scores``."""
    p = len(names)
    if p <= max_exhaustive:
        subsets = [c for r in range(min_size, p + 1) for c in itertools.combinations(names, r)]
        for i, s in enumerate(subsets):
            screen(s)
            step(f"screening {i + 1}/{len(subsets)}", (i + 1) / len(subsets))
        return

    phase: dict[str, Any] = {"stage": "greedy forward", "fraction": 0.0}

    def best(options: list[tuple[str, ...]]) -> tuple[tuple[str, ...], float]:
        zs = []
        for s in options:  # a progress call per subset: a Cancel acts within a step
            zs.append(screen(s))
            step(f"{phase['stage']}: {len(screen.scores)} subsets screened", phase["fraction"])
        i = int(np.argmax(zs))
        return options[i], zs[i]

    order = {c: i for i, c in enumerate(names)}

    def key(s: Any) -> tuple[str, ...]:
        return tuple(sorted(s, key=order.__getitem__))

    # forward from the best subset of min_size, then backward
    cur, z = best([key(c) for c in itertools.combinations(names, min_size)])
    phase["fraction"] = 0.3
    while len(cur) < p:
        nxt, zn = best([key((*cur, c)) for c in names if c not in cur])
        if zn <= z:
            break
        cur, z = nxt, zn
    phase.update(stage="greedy backward", fraction=0.6)
    for start in (cur, tuple(names)):
        cur, z = start, screen(start)
        while len(cur) > min_size:
            nxt, zn = best([key(tuple(c for c in cur if c != d)) for d in cur])
            if zn <= z:
                break
            cur, z = nxt, zn
    step("screened", 1.0)


def find_patterns(
    table: Any,
    *,
    labels: Any = None,
    positions: Any = None,
    method: str = "pca",
    top: int = 10,
    seed: int = 0,
    progress: ProgressCallback | None = None,
    attributes: Sequence[str] | None = None,
    params: AutoParams | None = None,
    graph: str | NeighbourGraph = "auto",
    k: int = 8,
    spacing: Sequence[float] | None = None,
    max_exhaustive: int = 8,
    shortlist: int | None = None,
    screen_grid: int = 64,
    n_permutations: int = 199,
    min_attributes: int = 2,
    parsimony: float = 0.03,
) -> list[Pattern]:
    """Rank subsets of the attributes by how strongly their automatic transfer function
    organises space (module docstring).

    Parameters
    ----------
    table : SegmentTable or pandas.DataFrame
        The segments and their attributes.
    labels : (Z, Y, X) integer array, optional
        The label volume: face adjacency (or centroids) for the graph.
    positions : (n, 3) float, optional
        Centroids in table row order. Without ``labels`` or ``positions`` the table's
        centroid columns are used (:func:`table_positions`).
    method : {"pca", "umap", "tsne", "umap-learn"}
        Projection of the short-listed subsets (screening always uses PCA).
    top : int
        Patterns returned, best first.
    seed : int
        Seed of the projections and of the permutations.
    progress : callable(stage, fraction), optional
        Called as the search goes; an exception it raises (a Cancel) stops the search.
    attributes : sequence of str, optional
        Columns to search over; default every column the preparation uses.
    params : AutoParams, optional
        Parameters of the short-listed runs (and of the preparation); ``method`` and
        ``seed`` then come from it. Default ``AutoParams(method=method, seed=seed)``.
    graph : {"auto", "knn", "faces"} or NeighbourGraph
        The neighbourhood graph (:func:`neighbour_graph`), or one built already over the
        table's rows.
    k : int
        Nearest centroids per segment of a ``"knn"`` graph.
    spacing : (float, float, float), optional
        Voxel size for centroids measured from ``labels``.
    max_exhaustive : int
        Up to this many attributes every subset is screened; beyond, the greedy search.
    shortlist : int, optional
        Subsets run with ``method`` and full parameters; default ``top``.
    screen_grid : int
        Density grid of the screening.
    n_permutations : int
        Permutations of the p-values of the patterns returned (``coherence.p_value``).
    min_attributes : int
        Smallest subset (a projection needs 2).
    parsimony : float
        The ranking is by ``score / (1 + parsimony) ** len(attributes)``: a subset that adds
        an attribute to another must raise the z-score by more than ``parsimony`` (3 %) to
        rank above it. 0 ranks by the score alone.

    Returns
    -------
    list of Pattern
        At most ``top``, best first (see ``parsimony``).

    Raises
    ------
    ValueError
        For a bad argument, fewer than ``min_attributes`` usable attributes, or no positions.

    Examples
    --------
    A sphere puzzle whose word hides in 3 attributes, with 2 strong decoys that split the
    spheres at random:

    >>> import napari_volume_puzzle as vp
    >>> from napari_volume_puzzle.data.synthetic import best_peak_f1
    >>> pz = vp.make_sphere_puzzle(grid=12, shape=96, n_attributes=4, decoys=2, seed=1)
    >>> best = find_patterns(pz.features, labels=pz.labels, top=3)[0]
    >>> sorted(best.attributes) == sorted(pz.meta["informative_attributes"])
    True
    >>> f1, _ = best_peak_f1(best.result.peak, pz.truth_for(best.result.segment_ids))
    >>> f1 > 0.9
    True
    """
    from .. import _validate as v
    from .pipeline import auto_transfer_function, prepare_for_run

    t0 = time.perf_counter()
    top = v.as_int(top, "top", 1, 10_000)
    max_exhaustive = v.as_int(max_exhaustive, "max_exhaustive", 2, 16)
    min_attributes = v.as_int(min_attributes, "min_attributes", 2, 1024)
    screen_grid = v.as_int(screen_grid, "screen_grid", 16, 512)
    parsimony = v.as_float(parsimony, "parsimony", 0.0)
    n_short = top if shortlist is None else v.as_int(shortlist, "shortlist", 1, 10_000)
    if params is None:
        params = AutoParams(method=method, seed=seed)
    elif not isinstance(params, AutoParams):
        raise TypeError(f"params must be an AutoParams, got {type(params).__name__}")
    if params.method == "axes":
        raise ValueError("find_patterns needs a projection (pca, umap, tsne), not method='axes'")

    def step(stage: str, fraction: float) -> None:
        if progress is not None:
            progress(stage, fraction)

    tab, positions = _with_positions(table, positions)
    ids = np.asarray(tab.ids, dtype=np.uint64)
    step("neighbours", 0.0)
    if isinstance(graph, NeighbourGraph):
        if graph.n != len(ids):
            raise ValueError(f"graph has {graph.n} nodes for a table of {len(ids)} segments")
        g = graph
    else:
        if labels is None and positions is None:
            positions = table_positions(tab)
            if positions is None:
                raise ValueError(
                    "find_patterns needs where the segments are: labels=..., positions=... (n, 3), "
                    f"or centroid columns (centroid_z, centroid_y, centroid_x) in the table; columns: {tab.columns}"
                )
        g = neighbour_graph(positions=positions, labels=labels, segment_ids=ids, kind=graph, k=k, spacing=spacing)
    fm, prep = prepare_for_run(tab, attributes, params)
    groups = _column_groups(fm.names, prep.used)
    names = list(groups)
    if len(names) < min_attributes:
        raise ValueError(
            f"find_patterns needs at least {min_attributes} usable attributes; the preparation kept {names} "
            f"(left out: {prep.excluded})"
        )
    screen = _Screen(tab, fm, groups, g, params, screen_grid)
    density_log = logging.getLogger(__name__.rsplit(".", 1)[0] + ".density")
    density_log.addFilter(screen)  # for the whole screening: its coarse grid's warnings are not the user's
    try:
        _candidates(names, min_attributes, max_exhaustive, screen, lambda s, f: step(s, 0.05 + 0.6 * f))
    finally:
        density_log.removeFilter(screen)
    ranked = sorted(screen.scores, key=lambda s: _rank_key(screen.scores[s], len(s), parsimony))[:n_short]
    t1 = time.perf_counter()
    found = []
    n = len(ranked)
    for i, subset in enumerate(ranked):
        step(f"short list {i + 1}/{n}", 0.7 + 0.3 * i / n)

        def within(stage: str, fraction: float, i: int = i) -> None:
            step(f"short list {i + 1}/{n}: {stage}", 0.7 + 0.3 * (i + fraction) / n)

        res = auto_transfer_function(tab, list(subset), params=params, progress=within)
        coh = spatial_coherence(res.peak, g, n_permutations=n_permutations, seed=seed)
        found.append(Pattern(subset, coh.z, coh, res, screen.scores[subset], most_coherent_group(res.peak, g)))
    found.sort(key=lambda p: _rank_key(p.score, len(p.attributes), parsimony))
    step("done", 1.0)
    log.debug(
        "find_patterns: %d subsets screened in %.2f s, %d run in %.2f s",
        len(screen.scores),
        t1 - t0,
        len(ranked),
        time.perf_counter() - t1,
    )
    return found[:top]
