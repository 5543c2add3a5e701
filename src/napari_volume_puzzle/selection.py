"""Selections of segments: brushing in a plot, picking along a viewing ray, highlighting.

Pure functions on numpy arrays (no Qt, napari or vispy):

* :func:`points_in_polygon` - which plot points a lasso or rectangle encloses (even-odd
  rule, a numba kernel over points and edges);
* :func:`combine` - a new selection replacing, added to or subtracted from the last one;
* :func:`highlight` - the colour table of a selection: selected segments opaque in their
  own colour, the others' opacity multiplied by a dimming factor;
* :func:`keep_segments` - a labels volume with only the selected segments (exact ids,
  the input's dtype; a parallel numba kernel, lazily per chunk for dask arrays);
* :func:`pick_on_ray` - the segment a click on a 3D view means: the first segment along
  the ray that the colour table shows (opacity at least ``min_alpha``).

Label ids are exact unsigned 64-bit integers throughout (never floats). A selection is a
sorted array of unique ids.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["MODES", "combine", "highlight", "keep_segments", "member", "pick_on_ray", "points_in_polygon", "rectangle"]

#: how a new selection meets the last one
MODES: tuple[str, ...] = ("replace", "add", "subtract")


def rectangle(corner0: Sequence[float], corner1: Sequence[float]) -> np.ndarray:
    """The ``(4, 2)`` polygon of the axis-aligned rectangle with two opposite corners.

    Examples
    --------
    >>> rectangle((0, 0), (2, 1)).tolist()
    [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]
    """
    (x0, y0), (x1, y1) = (float(c) for c in corner0), (float(c) for c in corner1)
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)


def points_in_polygon(x: np.ndarray, y: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Which points ``(x[i], y[i])`` lie inside a polygon (even-odd rule).

    Parameters
    ----------
    x, y : (n,) float
        Point coordinates; NaN points are outside.
    polygon : (k, 2) float
        Vertices in order, the last joined to the first; fewer than 3 vertices enclose
        nothing. Self-intersecting lassos follow the even-odd rule.

    Returns
    -------
    (n,) bool

    Notes
    -----
    A point exactly on an edge may fall on either side. Cost: O(n k) in a compiled loop,
    parallel over the points, after a bounding-box test (see
    ``benchmarks/bench_widget_plot.py`` for figures).

    Examples
    --------
    >>> points_in_polygon(np.array([0.5, 2.0]), np.array([0.5, 0.5]), rectangle((0, 0), (1, 1))).tolist()
    [True, False]
    """
    x = np.ascontiguousarray(x, dtype=np.float64).ravel()
    y = np.ascontiguousarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"x and y must have the same length, got {x.shape} and {y.shape}")
    poly = np.asarray(polygon, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise ValueError(f"polygon must be (k, 2) vertices, got shape {poly.shape}")
    poly = poly[np.isfinite(poly).all(axis=1)]
    out = np.zeros(x.shape, bool)
    if len(poly) < 3 or x.size == 0:
        return out
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    cand = np.flatnonzero((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]))
    if cand.size:
        from ._numba import parallel_section
        from ._selection_kernels import even_odd

        with parallel_section():
            out[cand] = even_odd(x[cand], y[cand], np.ascontiguousarray(poly[:, 0]), np.ascontiguousarray(poly[:, 1]))
    return out


def _as_ids(ids: Any) -> np.ndarray:
    """Sorted unique uint64 ids (a selection already is one: returned as it is, O(n) check)."""
    a = np.asarray(ids)
    if a.dtype == np.uint64 and a.ndim == 1 and (a.size < 2 or bool(np.all(a[1:] > a[:-1]))):
        return a
    if a.size and a.dtype.kind not in "ui":
        raise ValueError(f"segment ids must be integers, got dtype {a.dtype}")
    if a.size and a.dtype.kind == "i" and int(a.min()) < 0:
        raise ValueError("segment ids must not be negative")
    return np.unique(a.astype(np.uint64, copy=False).ravel())


def member(segment_ids: Any, selected: Any) -> np.ndarray:
    """Which of ``segment_ids`` are in the selection ``selected`` (exact uint64 ids).

    ``np.isin`` by binary search on the sorted selection (a selection made by
    :func:`combine` is used as it is).

    Examples
    --------
    >>> member(np.array([5, 2**60 + 1, 7], np.uint64), [2**60 + 1, 5]).tolist()
    [True, True, False]
    """
    ids = np.asarray(segment_ids).astype(np.uint64, copy=False)
    return _member(ids, _as_ids(selected))


def _member(ids: np.ndarray, sorted_unique: np.ndarray) -> np.ndarray:
    """``np.isin(ids, sorted_unique)`` by binary search (the selection is sorted already)."""
    if sorted_unique.size == 0:
        return np.zeros(ids.shape, bool)
    pos = np.minimum(np.searchsorted(sorted_unique, ids), sorted_unique.size - 1)
    return sorted_unique[pos] == ids


def combine(previous: Any, new: Any, mode: str = "replace") -> np.ndarray:
    """The selection after ``new`` ids meet the ``previous`` ones.

    Parameters
    ----------
    previous, new : (n,) int or None
        Label ids (None is the empty selection).
    mode : {"replace", "add", "subtract"}

    Returns
    -------
    (m,) uint64, sorted and unique

    Examples
    --------
    >>> combine([1, 5], [5, 7], "add").tolist(), combine([1, 5], [5, 7], "subtract").tolist()
    ([1, 5, 7], [1])
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    b = _as_ids(() if new is None else new)
    if mode == "replace":
        return b
    a = _as_ids(() if previous is None else previous)
    return np.union1d(a, b) if mode == "add" else np.setdiff1d(a, b, assume_unique=True)


def highlight(
    segment_ids: Any, rgba: Any, selected: Any, dim: float, *, chosen: np.ndarray | None = None
) -> np.ndarray:
    """The colour table with a selection highlighted.

    Parameters
    ----------
    segment_ids : (n,) int
        The colour table's ids.
    rgba : (n, 4) float
        Its straight RGBA colours in [0, 1].
    selected : (m,) int
        Selected ids (ids that are not in the table are ignored).
    dim : float in [0, 1]
        Factor on the opacity of the segments that are not selected (0 hides them).
    chosen : (n,) bool, optional
        ``member(segment_ids, selected)`` when the caller has it already (not checked).

    Returns
    -------
    (n, 4) float32
        Selected segments keep their colour at opacity 1; the others keep their colour
        with opacity times ``dim``.

    Examples
    --------
    >>> highlight([3, 9], [[1, 0, 0, 0.2], [0, 1, 0, 0.5]], [9], 0.5).tolist()
    [[1.0, 0.0, 0.0, 0.10000000149011612], [0.0, 1.0, 0.0, 1.0]]
    """
    dim = float(dim)
    if not (np.isfinite(dim) and 0.0 <= dim <= 1.0):
        raise ValueError(f"dim must be in [0, 1], got {dim}")
    ids = np.asarray(segment_ids).astype(np.uint64, copy=False).ravel()
    out = np.array(rgba, dtype=np.float32, copy=True).reshape(-1, 4)
    if out.shape[0] != ids.shape[0]:
        raise ValueError(f"rgba has {out.shape[0]} rows for {ids.shape[0]} segment ids")
    if chosen is None:
        chosen = _member(ids, _as_ids(selected))
    elif chosen.shape != ids.shape:
        raise ValueError(f"chosen has {chosen.shape[0]} entries for {ids.shape[0]} segment ids")
    out[:, 3] = np.where(chosen, np.float32(1.0), out[:, 3] * np.float32(dim))
    return out


def _samples(shape: Sequence[int], start: np.ndarray, end: np.ndarray, step: float) -> np.ndarray:
    """Voxel indices along the segment start -> end, every ``step`` voxels, inside the volume, in order."""
    length = float(np.linalg.norm(end - start))
    n = max(2, int(np.ceil(length / step)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    idx = np.round(start[None, :] + t * (end - start)[None, :]).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < np.asarray(shape, np.int64)[None, :]), axis=1)
    idx = idx[inside]
    if len(idx) > 1:  # consecutive repeats add nothing
        keep = np.ones(len(idx), bool)
        keep[1:] = np.any(idx[1:] != idx[:-1], axis=1)
        idx = idx[keep]
    return idx


def _read(data: Any, idx: np.ndarray) -> np.ndarray:
    """``data`` at the voxel indices ``idx`` (numpy fancy indexing, ``vindex`` for dask and
    zarr, else one read per sample)."""
    if len(idx) == 0:
        return np.zeros(0, np.uint64)
    where = tuple(idx.T)
    if isinstance(data, np.ndarray):
        values = data[where]
    elif hasattr(data, "vindex"):
        values = data.vindex[where]
        values = values.compute() if hasattr(values, "compute") else values
    else:
        values = [np.asarray(data[tuple(int(c) for c in row)]) for row in idx]
    return np.asarray(values).ravel()


def pick_on_ray(
    data: Any,
    start: Sequence[float],
    end: Sequence[float],
    segment_ids: Any = None,
    alpha: Any = None,
    min_alpha: float = 0.1,
    step: float = 0.5,
) -> int | None:
    """The segment a click on a 3D view points at.

    Parameters
    ----------
    data : (Z, Y, X) integer array-like
        The labels (0 is background); numpy, dask or zarr.
    start, end : (3,) float
        The ray's entry and exit points in data (voxel) coordinates, nearest first.
    segment_ids, alpha : (n,) int and (n,) float, optional
        The shown opacity of each segment. Without them every segment counts as opaque.
    min_alpha : float
        The opacity a segment needs to count as seen (segments fainter than that, such as
        the faint context around a highlighted peak, are looked through).
    step : float
        Sampling step along the ray, in voxels.

    Returns
    -------
    int or None
        The first segment along the ray with opacity at least ``min_alpha``; failing that
        the most opaque segment on the ray if any has a non-zero opacity; else None
        (nothing shown under the cursor).

    Examples
    --------
    >>> vol = np.zeros((1, 1, 6), np.uint32); vol[0, 0, 1:3] = 7; vol[0, 0, 4:] = 9
    >>> pick_on_ray(vol, (0, 0, 0), (0, 0, 5)), pick_on_ray(vol, (0, 0, 0), (0, 0, 5), [7, 9], [0.02, 0.8])
    (7, 9)
    """
    shape = tuple(int(s) for s in np.shape(data))
    if len(shape) != 3:
        raise ValueError(f"labels must be 3D, got shape {shape}")
    a, b = np.asarray(start, np.float64).ravel(), np.asarray(end, np.float64).ravel()
    if a.shape != (3,) or b.shape != (3,) or not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("start and end must be finite 3D points")
    values = _read(data, _samples(shape, a, b, float(step)))
    values = values[values != 0].astype(np.uint64, copy=False)
    if values.size == 0:
        return None
    if segment_ids is None or alpha is None:
        return int(values[0])
    ids = np.asarray(segment_ids).astype(np.uint64, copy=False).ravel()
    alphas = np.asarray(alpha, np.float64).ravel()
    if ids.shape != alphas.shape:
        raise ValueError(f"segment_ids and alpha differ in length: {ids.shape} and {alphas.shape}")
    order = np.argsort(ids, kind="stable")
    ids, alphas = ids[order], alphas[order]
    pos = np.clip(np.searchsorted(ids, values), 0, max(len(ids) - 1, 0))
    known = (ids[pos] == values) if len(ids) else np.zeros(values.shape, bool)
    seen = np.where(known, alphas[pos] if len(ids) else 0.0, 0.0)
    first = np.flatnonzero(seen >= float(min_alpha))
    if first.size:
        return int(values[first[0]])
    if seen.max() > 0:
        return int(values[int(np.argmax(seen))])
    return None


def _keep_block(block: np.ndarray, sorted_ids: np.ndarray) -> np.ndarray:
    from ._numba import parallel_section
    from ._selection_kernels import keep_sorted

    flat = np.ascontiguousarray(block).reshape(-1)
    out = np.empty_like(flat)
    with parallel_section():
        keep_sorted(flat, sorted_ids.astype(flat.dtype), out)
    return out.reshape(block.shape)


def keep_segments(labels: Any, segment_ids: Any) -> Any:
    """The labels with every segment outside ``segment_ids`` set to background (0).

    Parameters
    ----------
    labels : integer array-like
        Any shape and integer dtype (numpy, or dask: the result is then dask too, computed
        chunk by chunk when read).
    segment_ids : (k,) int
        The segments to keep (exact ids; ids the labels do not hold, or beyond their dtype,
        are ignored).

    Returns
    -------
    array of the input's shape and dtype
        A new array; the input is not modified.

    Examples
    --------
    >>> keep_segments(np.array([[0, 3, 2**40], [3, 7, 2**40]], np.uint64), [2**40, 7]).tolist()
    [[0, 0, 1099511627776], [0, 7, 1099511627776]]
    """
    dtype = np.dtype(getattr(labels, "dtype", np.int64))
    if dtype.kind not in "ui":
        raise ValueError(f"labels must be integers, got dtype {dtype}")
    keep = _as_ids(segment_ids)
    info = np.iinfo(dtype)
    keep = keep[keep <= np.uint64(info.max)]
    if hasattr(labels, "map_blocks") and not isinstance(labels, np.ndarray):
        return labels.map_blocks(_keep_block, keep, dtype=dtype)
    return _keep_block(np.asarray(labels), keep)
