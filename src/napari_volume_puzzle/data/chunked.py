"""Per-segment attributes of a volume that does not fit in memory: block by block on dask.

:func:`measure_chunked` measures each block of a (dask) label volume on its own, as if the
volume ended at the block's faces (:meth:`.measure.SegmentMoments.from_chunk` without a
halo), and corrects the boundary crossings across the faces between blocks from thin
slabs: for each face, the two planes that meet there (plus a one-voxel rim), in which
every neighbour pair whose two voxels hold the same segment was counted as surface from
both sides (``data._measure_kernels.face_pair_runs``; a pair that crosses faces of
several axes is counted at the first of them). Each block's task reads only its own
chunk, and the slabs are cut from the chunks as they are read, so a chunk is freed as
soon as it is measured: memory is the chunks in flight plus two planes per face. The
blocks' moments and the faces' corrections are merged pairwise in a fixed order
(:meth:`.measure.SegmentMoments.merge`). The integer sums are exact, so the table equals
:func:`.measure.measure_segments` of the whole volume (geometry columns bit for bit;
intensity statistics up to float rounding, as the sums are added in another order).

The tasks run on dask's current scheduler: the threaded one by default, or a
``dask.distributed`` cluster when a ``Client`` is active (the blocks' moments and the
faces' corrections are small and pickle; only they and the slabs travel).

Examples
--------
>>> import dask.array as da
>>> from napari_volume_puzzle.data.measure import measure_segments
>>> vol = np.zeros((20, 16, 16), np.uint16)
>>> vol[2:15, 3:9, 4:12] = 7
>>> vol[9:19, 8:14, 1:6] = 3
>>> lazy = da.from_array(vol, chunks=(8, 8, 8))  # 3 x 2 x 2 blocks
>>> table = measure_chunked(lazy, spacing=(2.0, 1.0, 1.0))
>>> table.equals(measure_segments(vol, spacing=(2.0, 1.0, 1.0)))
True
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from .. import _validate as v
from .measure import _DIR27, N_DIRECTIONS, SegmentMoments, _empty_frame

__all__ = ["MIN_BLOCK_VOXELS", "block_bounds", "halo_blocks", "measure_chunked"]

#: blocks smaller than this (on average) are merged into larger ones first: each block
#: costs a task and a merge, so many tiny zarr / HDF5 chunks would make the overhead dominate
MIN_BLOCK_VOXELS: int = 1 << 21

ProgressCallback = Callable[[int, int], None]


def block_bounds(chunks: Sequence[Sequence[int]]) -> list[tuple[tuple[int, int], ...]]:
    """``((z0, z1), (y0, y1), (x0, x1))`` of every block of dask ``chunks``, in C order.

    Examples
    --------
    >>> block_bounds(((2, 2), (3,), (1, 1)))[:3]
    [((0, 2), (0, 3), (0, 1)), ((0, 2), (0, 3), (1, 2)), ((2, 4), (0, 3), (0, 1))]
    """
    edges = [np.concatenate([[0], np.cumsum(c)]).astype(int) for c in chunks]
    per_axis = [list(itertools.pairwise(e.tolist())) for e in edges]
    return [tuple(b) for b in itertools.product(*per_axis)]


def _block_moments(labels: np.ndarray, image: np.ndarray | None, offset, core, spacing) -> SegmentMoments:
    return SegmentMoments.from_chunk(labels, image, offset=offset, spacing=spacing, core=core)


def _merge(a: SegmentMoments, b: SegmentMoments) -> SegmentMoments:
    return a.merge(b)


def _as_dask(a: Any, chunks: Any) -> Any:
    import dask.array as da

    if hasattr(a, "__dask_graph__"):
        return a if chunks is None else a.rechunk(chunks)
    return da.from_array(a, chunks="auto" if chunks is None else chunks)


def halo_blocks(lab: Any) -> list:
    """The blocks of the dask array ``lab`` as delayed arrays, each with a one-voxel halo
    where the volume continues (none at its faces), in the order of :func:`block_bounds`."""
    import dask.array as da

    return list(da.overlap.overlap(lab, depth=1, boundary="none").to_delayed().ravel())


@dataclass(frozen=True)
class _FaceCorrection:
    """Crossings to add per segment (``delta``, negative) for neighbour pairs across block faces."""

    ids: np.ndarray  # sorted labels, the volume's dtype
    delta: np.ndarray  # (m, 13) int64

    def merge(self, other: _FaceCorrection) -> _FaceCorrection:
        if not other.ids.size:
            return self
        if not self.ids.size:
            return other
        ids, inv = np.unique(np.concatenate([self.ids, other.ids]), return_inverse=True)
        delta = np.zeros((ids.shape[0], N_DIRECTIONS), np.int64)
        np.add.at(delta, inv, np.concatenate([self.delta, other.delta]))
        return _FaceCorrection(ids, delta)

    def apply(self, moments: SegmentMoments) -> SegmentMoments:
        if not self.ids.size:
            return moments
        rows = np.searchsorted(moments.ids, self.ids)
        if rows.max(initial=0) >= moments.ids.shape[0] or not np.array_equal(moments.ids[rows], self.ids):
            raise AssertionError("a face correction names a segment that no block holds")
        cross = moments.crossings.copy()
        cross[rows] += self.delta
        return replace(moments, crossings=cross)


def _face_correction(slab: np.ndarray, axis: int, p_lo, p_hi, bid, restrict) -> _FaceCorrection:
    """The crossings that the blocks on both sides of one face counted as surface, to take back."""
    from . import _measure_kernels as K

    slab = v.as_label_volume(slab, "labels")
    dtype = slab.dtype
    # two compiled kernels, not one per integer type: a slab is two planes, widening is cheap
    slab = slab.astype(np.int64 if dtype.kind == "i" else np.uint64, copy=False)
    others = [k for k in range(3) if k != axis]
    n_p = int(np.prod([max(int(p_hi[k]) - int(p_lo[k]), 0) for k in others]))
    labels, dirs, counts = [], [], []
    out_label = np.empty(n_p, slab.dtype)
    out_count = np.empty(n_p, np.int64)
    for o1, o2 in itertools.product((-1, 0, 1), repeat=2):
        n = K.face_pair_runs(slab, axis, o1, o2, p_lo, p_hi, bid, restrict, out_label, out_count)
        off = [0, 0, 0]
        off[axis], off[others[0]], off[others[1]] = 1, o1, o2
        labels.append(out_label[:n].copy())
        counts.append(out_count[:n].copy())
        dirs.append(np.full(n, _DIR27[(off[0] + 1) * 9 + (off[1] + 1) * 3 + (off[2] + 1)], np.int64))
    lab = np.concatenate(labels)
    if not lab.size:
        return _FaceCorrection(np.zeros(0, dtype), np.zeros((0, N_DIRECTIONS), np.int64))
    ids, inv = np.unique(lab, return_inverse=True)
    ids = ids.astype(dtype)  # values of the volume: exact
    delta = np.zeros((ids.shape[0], N_DIRECTIONS), np.int64)
    # each pair was counted once from each of its voxels, both as the same direction
    np.add.at(delta, (inv, np.concatenate(dirs)), -2 * np.concatenate(counts))
    return _FaceCorrection(ids, delta)


def _chunk_planes(block: np.ndarray) -> tuple[np.ndarray, ...]:
    """The first and last plane of a block along each axis (copies: the block can be freed)."""
    return tuple(np.ascontiguousarray(np.take(block, i, axis=a)) for a in range(3) for i in (0, -1))


def _face_slab(axis: int, spans: dict, dtype: Any, pieces: list) -> np.ndarray:
    """The two planes meeting at a block face, over ``spans`` (global ``[s0, s1)`` per other
    axis), from the blocks' planes: ``pieces`` of ``(side, (lo1, lo2), planes, which)``, the
    ``which``-th of a block's :func:`_chunk_planes`, whose block starts at ``lo1, lo2`` along
    the other two axes; ``side`` 0 is the lower block, 1 the upper."""
    a1, a2 = [k for k in range(3) if k != axis]
    (u0, u1), (w0, w1) = spans[a1], spans[a2]
    slab_shape = [0, 0, 0]
    slab_shape[axis], slab_shape[a1], slab_shape[a2] = 2, u1 - u0, w1 - w0
    slab = np.empty(tuple(slab_shape), dtype)
    for side, (lo1, lo2), planes, which in pieces:
        plane = planes[which]
        g1a, g1b = max(lo1, u0), min(lo1 + plane.shape[0], u1)
        g2a, g2b = max(lo2, w0), min(lo2 + plane.shape[1], w1)
        dst: list[Any] = [slice(None)] * 3
        dst[axis], dst[a1], dst[a2] = side, slice(g1a - u0, g1b - u0), slice(g2a - w0, g2b - w0)
        slab[tuple(dst)] = plane[g1a - lo1 : g1b - lo1, g2a - lo2 : g2b - lo2]
    return slab


def _face_correction_of(axis, spans, dtype, pieces, p_lo, p_hi, bid, restrict) -> _FaceCorrection:
    return _face_correction(_face_slab(axis, spans, dtype, pieces), axis, p_lo, p_hi, bid, restrict)


def _face_tasks(lab: Any, blocks: list) -> list:
    """One delayed :func:`_face_correction` per (block face, block of the face's plane).

    The slabs are put together from each block's outer planes (:func:`_chunk_planes`, one
    small task per block on the block's own data), not sliced from the dask array, which
    would read the store's chunks again for every slab.
    """
    import dask

    shape = tuple(int(n) for n in lab.shape)
    nb = tuple(len(c) for c in lab.chunks)
    edges = [np.concatenate([[0], np.cumsum(c)]).astype(np.int64) for c in lab.chunks]
    grid = np.arange(len(blocks)).reshape(nb)
    planes = [dask.delayed(_chunk_planes, pure=True)(b) for b in blocks]
    tasks = []
    for axis in range(3):
        a1, a2 = [k for k in range(3) if k != axis]
        restrict = np.array([k < axis for k in range(3)])
        for ia in range(1, nb[axis]):
            for i1, i2 in itertools.product(range(nb[a1]), range(nb[a2])):
                p_lo = np.zeros(3, np.int64)
                p_hi = np.ones(3, np.int64)
                spans = {}
                for k, i in ((a1, i1), (a2, i2)):
                    lo, hi = int(edges[k][i]), int(edges[k][i + 1])
                    s0, s1 = max(lo - 1, 0), min(hi + 1, shape[k])
                    spans[k] = (s0, s1)
                    p_lo[k], p_hi[k] = lo - s0, hi - s0
                width = max(s1 - s0 for s0, s1 in spans.values())
                bid = np.zeros((3, width), np.int64)
                for k, (s0, s1) in spans.items():
                    bid[k, : s1 - s0] = np.searchsorted(edges[k], np.arange(s0, s1), side="right") - 1
                pieces = []
                for side, ja in ((0, ia - 1), (1, ia)):
                    which = 2 * axis + (1 if side == 0 else 0)  # the lower block's last plane, the upper's first
                    for j1, j2 in itertools.product((i1 - 1, i1, i1 + 1), (i2 - 1, i2, i2 + 1)):
                        if not (0 <= j1 < nb[a1] and 0 <= j2 < nb[a2]):
                            continue
                        index = [0, 0, 0]
                        index[axis], index[a1], index[a2] = ja, j1, j2
                        block = int(grid[tuple(index)])
                        pieces.append((side, (int(edges[a1][j1]), int(edges[a2][j2])), planes[block], which))
                tasks.append(
                    dask.delayed(_face_correction_of, pure=True)(
                        axis, spans, lab.dtype, pieces, p_lo, p_hi, bid, restrict
                    )
                )
    return tasks


def _tree(tasks: list, merge: Callable) -> Any:
    """Pairwise merges in a fixed order: the result does not depend on the scheduler."""
    import dask

    while len(tasks) > 1:
        tasks = [
            dask.delayed(merge, pure=True)(tasks[i], tasks[i + 1]) if i + 1 < len(tasks) else tasks[i]
            for i in range(0, len(tasks), 2)
        ]
    return tasks[0]


def _merge_faces(a: _FaceCorrection, b: _FaceCorrection) -> _FaceCorrection:
    return a.merge(b)


def measure_chunked(
    labels: Any,
    image: Any = None,
    spacing: Sequence[float] | None = None,
    *,
    chunks: Any = None,
    progress: ProgressCallback | None = None,
) -> pd.DataFrame:
    """Measure per-segment attributes of a (lazy) label volume block by block.

    Parameters
    ----------
    labels : dask.array.Array or array-like, shape (nz, ny, nx) or (ny, nx)
        Integer label volume (0 = background); a NumPy array, zarr array or HDF5 dataset
        is wrapped with :func:`dask.array.from_array`.
    image : dask.array.Array or array-like, optional
        Intensity image of the same shape (rechunked to the labels' blocks).
    spacing : sequence of float, optional
        Voxel size ``(sz, sy, sx)`` (``(sy, sx)`` in 2D); default ones.
    chunks : optional
        Blocks to measure (anything :meth:`dask.array.Array.rechunk` takes). Default: the
        array's own chunks, merged into blocks of about ``MIN_BLOCK_VOXELS`` voxels or more
        where they are smaller.
    progress : callable(done, total), optional
        Called as blocks finish, with the local schedulers (threads, processes, sync);
        a ``dask.distributed`` cluster reports on its dashboard instead.

    Returns
    -------
    pandas.DataFrame
        The table of :func:`~napari_volume_puzzle.data.measure.measure_segments`.

    Raises
    ------
    ValueError
        The errors of :func:`~napari_volume_puzzle.data.measure.measure_segments`: a
        non-integer or not 2D/3D ``labels``, an ``image`` of another shape or non-real
        dtype, bad ``spacing``.
    """
    import dask

    lab = _as_dask(labels, chunks)
    kind = np.dtype(lab.dtype).kind
    if kind not in "biu":
        raise ValueError(f"labels must have an integer dtype (label ids), got {lab.dtype}")
    if lab.ndim not in (2, 3):
        raise ValueError(f"labels must be 3D (Z, Y, X) or 2D (Y, X), got shape {tuple(lab.shape)}")
    if spacing is not None and not all(v.is_number(x) for x in np.asarray(spacing, dtype=object).reshape(-1)):
        raise ValueError(f"spacing entries must be numbers (not strings or booleans), got {spacing!r}")
    if spacing is not None:
        spacing = v.as_positive_triple(spacing, "spacing", n=lab.ndim)
    if lab.ndim == 2:
        lab = lab[None]
        spacing = None if spacing is None else (1.0, *spacing)
    if chunks is None and lab.npartitions > 1 and lab.size / lab.npartitions < MIN_BLOCK_VOXELS:
        target = max(MIN_BLOCK_VOXELS, 1) * lab.dtype.itemsize
        lab = lab.rechunk("auto", block_size_limit=target)
    img = None
    if image is not None:
        img = _as_dask(image, None)
        if img.ndim == 2 and lab.shape[0] == 1 and img.shape == lab.shape[1:]:
            img = img[None]
        if tuple(img.shape) != tuple(lab.shape):
            raise ValueError(f"image shape {tuple(img.shape)} does not match labels shape {tuple(lab.shape)}")
        if np.dtype(img.dtype).kind not in "biuf":
            raise ValueError(f"image must have a real numeric dtype, got {img.dtype}")
        img = img.rechunk(lab.chunks)
    if lab.size == 0:
        return _empty_frame(np.dtype(lab.dtype) if kind != "b" else np.dtype(np.uint8), img is not None)

    lab_blocks = list(lab.to_delayed().ravel())  # each block alone: no halo
    img_blocks = list(img.to_delayed().ravel()) if img is not None else [None] * len(lab_blocks)
    tasks = []
    for bounds, lab_block, img_block in zip(block_bounds(lab.chunks), lab_blocks, img_blocks):
        lo = tuple(a for a, _ in bounds)
        tasks.append(dask.delayed(_block_moments, pure=True)(lab_block, img_block, lo, None, spacing))
    n_blocks = len(tasks)
    faces = _face_tasks(lab, lab_blocks)
    graph = (_tree(tasks, _merge), _tree(faces, _merge_faces) if faces else None)
    if progress is None:
        moments, correction = dask.compute(*graph)
    else:
        with _BlockProgress(progress, n_blocks):
            moments, correction = dask.compute(*graph)
    if correction is not None:
        moments = correction.apply(moments)
    return moments.to_dataframe()


def _BlockProgress(progress: ProgressCallback, total: int) -> Any:
    """A dask local-scheduler callback that counts finished block tasks."""
    from dask.callbacks import Callback

    class _Counter(Callback):
        def __init__(self) -> None:
            super().__init__()
            self.done = 0

        def _posttask(self, key, result, dsk, state, worker_id) -> None:
            if isinstance(key, tuple):
                key = key[0]
            if str(key).startswith("_block_moments"):
                self.done += 1
                progress(self.done, total)

    return _Counter()
