"""Dense synthetic segmentations: weighted Voronoi cells with heavy-tailed sizes, and fibres.

:func:`make_dense_segmentation` builds a label volume that looks, to a renderer or a
measurement, like an automatic segmentation of tissue (connectomics, cell culture): every
voxel belongs to a segment, cells are irregular polyhedra-like regions of very different
volumes, long thin fibres (neurites, axons) cross the volume over the cells, voxels may be
anisotropic, and ids are large, random and non-consecutive. numpy plus two numba kernels
(in ``_dense_kernels``, imported on first use), deterministic given a seed.

Cells
    A multiplicatively weighted Voronoi diagram: voxel ``v`` belongs to the seed ``i``
    that minimises ``|p(v) - s_i| / w_i``, the distance measured in physical units
    (voxel ``(z, y, x)`` at ``(z sz, y sy, x sx)``), so cells are isotropic in physical
    space and flattened in voxel space along a coarse axis. Seeds are distinct voxel
    centres drawn uniformly; weights are lognormal, ``w = exp(size_sigma * N(0, 1))``,
    so volumes are heavy-tailed (a cell grows about like ``w^3`` against its neighbours;
    heavy cells wrap around light ones, which then become small, rounded inclusions).
Fibres
    Smooth random curves from one point of the volume's surface to another (at least half
    the diagonal apart; a straight chord plus three sine modes across it), each a tube of
    constant radius, painted over the cells in order (a later fibre over an earlier one).

The kernel cuts the volume into tiles, lists for each tile the seeds that can own one
of its voxels (the others are farther, in weighted distance, than some seed is from the
tile's farthest voxel), then halves the tile along each axis with the same filter, down
to boxes owned by one seed (filled at once) or of at most 512 voxels (decided voxel by
voxel among the few seeds left, pruned again per row): the result equals the brute-force argmin over all
seeds, ties to the lower seed index.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _validate as v
from .._numba import parallel_section
from .synthetic import _int_dtype

logger = logging.getLogger(__name__)

__all__ = ["DenseSegmentation", "make_dense_segmentation"]

_LEAF_VOXELS = 512  # boxes of at most this many voxels are decided voxel by voxel
_WIGGLE = 0.04  # amplitude of a fibre's first sine mode, fraction of its chord length


@dataclass(frozen=True, eq=False)
class DenseSegmentation:
    """A dense synthetic label volume and how it was made.

    Attributes
    ----------
    labels : numpy.ndarray
        ``(Z, Y, X)`` label volume (uint32 by default); every voxel holds one of ``ids``
        (no background).
    spacing : (float, float, float)
        Physical voxel size ``(sz, sy, sx)`` the cells were grown with.
    ids : numpy.ndarray
        ``(n,)`` the segment ids, dtype of ``labels``: the ``n_cells`` cells in seed
        order, then the fibres in painting order. Distinct, random, not consecutive.
    kind : numpy.ndarray
        ``(n,)`` str, ``"cell"`` or ``"fibre"`` per entry of ``ids``.
    voxel_count : numpy.ndarray
        ``(n,)`` int64, voxels of each segment in ``labels`` (all >= 1).
    seeds : numpy.ndarray
        ``(n_cells, 3)`` int64, the voxel ``(z, y, x)`` of each cell's seed.
    weights : numpy.ndarray
        ``(n_cells,)`` float64, the Voronoi weight ``w`` of each cell.
    fibre_paths : tuple of numpy.ndarray
        One ``(m, 3)`` float64 polyline per fibre, vertices in physical units ``(z, y, x)``.
    fibre_radius : numpy.ndarray
        ``(n_fibres,)`` float64, tube radius of each fibre, physical units.
    meta : dict
        JSON-friendly parameters of the run (shape, seed, dtype, timings, ...).
    """

    labels: np.ndarray
    spacing: tuple[float, float, float]
    ids: np.ndarray
    kind: np.ndarray
    voxel_count: np.ndarray
    seeds: np.ndarray
    weights: np.ndarray
    fibre_paths: tuple[np.ndarray, ...]
    fibre_radius: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def n_cells(self) -> int:
        return int(self.seeds.shape[0])

    @property
    def n_fibres(self) -> int:
        return len(self.fibre_paths)


# --------------------------------------------------------------------------- helpers


def _draw_ids(rng: np.random.Generator, n: int, low: int, high: int, dtype: np.dtype) -> np.ndarray:
    """``n`` distinct ids drawn uniformly from ``[low, high]``, in random order (exact integers)."""
    span = high - low + 1
    if n > span:
        raise ValueError(f"ids in [{low}, {high}] hold at most {span} segments, {n} requested")
    if span <= 1 << 22:
        return (rng.choice(span, size=n, replace=False) + low).astype(dtype)
    picked = np.empty(0, dtype=np.uint64)
    while picked.size < n:
        more = rng.integers(0, span, size=2 * (n - picked.size) + 8, dtype=np.uint64, endpoint=False)
        picked = np.union1d(picked, more)
    return (rng.permutation(picked)[:n] + np.uint64(low)).astype(dtype)


def _tiles(shape: tuple[int, int, int], per_axis: int = 8, min_side: int = 8) -> np.ndarray:
    """Inclusive voxel bounds ``(t, 6)`` of about ``per_axis^3`` tiles covering ``shape``."""
    edges = []
    for s in shape:
        k = max(1, min(per_axis, s // min_side))
        e = np.unique(np.round(np.linspace(0, s, k + 1)).astype(np.int64))
        edges.append(e)
    out = []
    for z0, z1 in zip(edges[0][:-1], edges[0][1:], strict=True):
        for y0, y1 in zip(edges[1][:-1], edges[1][1:], strict=True):
            for x0, x1 in zip(edges[2][:-1], edges[2][1:], strict=True):
                out.append((z0, y0, x0, z1 - 1, y1 - 1, x1 - 1))
    return np.array(out, dtype=np.int64)


def _surface_points(rng: np.random.Generator, extent: np.ndarray, n: int) -> np.ndarray:
    """``n`` points uniform (by area) on the surface of the box ``[0, extent]``."""
    ez, ey, ex = np.maximum(extent, 1e-9)
    areas = np.array([ey * ex, ey * ex, ez * ex, ez * ex, ez * ey, ez * ey])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    pts = rng.uniform(0.0, 1.0, size=(n, 3)) * extent
    axis = face // 2
    pts[np.arange(n), axis] = np.where(face % 2 == 0, 0.0, extent[axis])
    return pts


def _fibre_paths(
    rng: np.random.Generator, n: int, extent: np.ndarray, radius: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """Polylines (physical units) of ``n`` smooth curves between surface points; their radii."""
    diag = float(np.linalg.norm(extent))
    paths = []
    for f in range(n):
        for _ in range(64):  # endpoints at least half the diagonal apart
            a, b = _surface_points(rng, extent, 2)
            if np.linalg.norm(b - a) >= 0.5 * diag:
                break
        chord = b - a
        length = float(np.linalg.norm(chord))
        u = chord / max(length, 1e-12)
        modes = rng.normal(0.0, 1.0, size=(3, 3))
        modes -= (modes @ u)[:, None] * u[None, :]  # across the chord
        modes *= (_WIGGLE * length / np.arange(1, 4))[:, None]
        m = max(2, int(math.ceil(length / (2.0 * radius[f]))) + 1)
        t = np.linspace(0.0, 1.0, m)
        wiggle = np.sin(np.pi * np.outer(t, np.arange(1, 4))) @ modes
        paths.append(a[None, :] + t[:, None] * chord[None, :] + wiggle)
    return paths, radius


def _restore_vanished(
    labels: np.ndarray,
    ids: np.ndarray,
    counts: np.ndarray,
    seeds: np.ndarray,
    paths: list[np.ndarray],
    spacing: np.ndarray,
) -> int:
    """Give every segment left without a voxel one voxel back (a few at most); returns how many.

    A cell gets its seed voxel back (a cell loses all its voxels only to fibres, which
    then cover its seed); a fibre the first voxel along its path, from the middle out,
    whose owner keeps another voxel.
    """
    empty = np.flatnonzero(counts == 0)
    if empty.size == 0:
        return 0
    order = np.argsort(ids)
    sorted_ids = ids[order]
    pinned: set[tuple[int, int, int]] = set()
    shape = np.array(labels.shape)
    n_cells = seeds.shape[0]
    for j in empty:
        if j < n_cells:
            cands = [(int(seeds[j, 0]), int(seeds[j, 1]), int(seeds[j, 2]))]
        else:
            p = paths[j - n_cells]
            mid = p.shape[0] // 2
            walk = np.r_[mid : p.shape[0], mid - 1 : -1 : -1] if mid > 0 else np.arange(p.shape[0])
            vox = np.rint(p[walk] / spacing).astype(np.int64)
            vox = vox[np.all((vox >= 0) & (vox < shape), axis=1)]
            cands = [(int(r[0]), int(r[1]), int(r[2])) for r in vox]
        for vx in cands:
            if vx in pinned:
                continue
            old = int(order[np.searchsorted(sorted_ids, labels[vx])])
            if counts[old] < 2:
                continue
            labels[vx] = ids[j]
            counts[old] -= 1
            counts[j] = 1
            pinned.add(vx)
            break
        else:
            raise RuntimeError(f"segment {int(ids[j])} was painted over entirely and no voxel of it can be restored")
    return int(empty.size)


# --------------------------------------------------------------------------- generator


def make_dense_segmentation(
    shape: int | tuple[int, int, int] = (512, 512, 512),
    n_cells: int = 2000,
    *,
    n_fibres: int | None = None,
    spacing: float | tuple[float, float, float] = (1.0, 1.0, 1.0),
    size_sigma: float = 0.35,
    fibre_radius: tuple[float, float] = (1.5, 3.0),
    id_offset: int | None = None,
    dtype: Any = np.uint32,
    seed: int = 0,
) -> DenseSegmentation:
    """A dense label volume of weighted Voronoi cells with heavy-tailed sizes, crossed by fibres.

    Parameters
    ----------
    shape : int or (Z, Y, X)
        Volume shape in voxels (default 512^3: 512 MiB as uint32).
    n_cells : int
        Number of cells (Voronoi seeds), at most the number of voxels.
    n_fibres : int, optional
        Number of fibres; default ``n_cells // 40`` (50 for 2000 cells, 1250 for 50,000).
    spacing : float or (sz, sy, sx)
        Physical voxel size. Distances are measured in these units, so with
        ``spacing=(40, 32, 32)`` cells are 0.8 times as many voxels deep along z as they
        are wide along x.
    size_sigma : float
        Standard deviation of ``log w``, the Voronoi weights (>= 0; 0 gives an ordinary
        Voronoi diagram). With the default 0.35 the cells' voxel counts span about three
        decades from their 1st to their 99th percentile (measured at 512^3, spacing
        (40, 32, 32): q99 / q1 = 890 with 2000 cells, 970 with 50,000; q99 / median
        about 13; the smallest cells hold a few voxels), against about 10 for
        ``size_sigma=0``.
    fibre_radius : (min, max)
        Range of the fibres' tube radii (uniform), in voxels of the finest axis: the
        physical radius is the drawn value times ``min(spacing)``.
    id_offset : int, optional
        Smallest allowed id; default 65536 (above uint16) for dtypes of up to 32 bits and
        2**32 for 64-bit dtypes. Ids are drawn uniformly without replacement from
        ``[id_offset, id_offset + 2**32 - 1]``, clipped to the dtype's range.
    dtype : integer dtype
        dtype of ``labels`` and ``ids`` (uint32 default; uint64 for ids above 2**32).
    seed : int
        Seed of :func:`numpy.random.default_rng`; equal arguments give equal volumes.

    Returns
    -------
    DenseSegmentation
        ``labels`` with exactly ``n_cells + n_fibres`` distinct ids, each of at least one
        voxel, and the seeds, weights and fibre paths that made them.

    Notes
    -----
    Every cell owns its seed voxel in the Voronoi diagram; fibres painted over may cover a
    small cell entirely, and such a cell gets its seed voxel back (likewise a fibre
    covered by later ones keeps one voxel of its path), so no segment is lost.

    At 512^3 on two shared cores (numba threads) a volume takes 2-5 s with 2000 cells
    and 6-12 s with 50,000 cells and 1250 fibres; memory is the labels plus small
    per-thread tables.

    Examples
    --------
    >>> seg = make_dense_segmentation((12, 16, 16), 20, n_fibres=2, spacing=(2.0, 1.0, 1.0), seed=1)
    >>> seg.labels.shape, seg.labels.dtype.name, seg.ids.size, int(seg.voxel_count.sum())
    ((12, 16, 16), 'uint32', 22, 3072)
    >>> bool(np.array_equal(np.unique(seg.labels), np.sort(seg.ids))), bool(seg.ids.min() > 65535)
    (True, True)
    >>> seg.kind[-3:].tolist()
    ['cell', 'fibre', 'fibre']
    """
    shp = v.as_int_triple(shape, "shape")
    n_c = v.as_int(n_cells, "n_cells", low=1)
    n_vox = shp[0] * shp[1] * shp[2]
    if n_c > n_vox:
        raise ValueError(f"n_cells {n_c} exceeds the {n_vox} voxels of shape {shp}")
    n_f = n_c // 40 if n_fibres is None else v.as_int(n_fibres, "n_fibres", low=0)
    sp = np.array(v.as_positive_triple(spacing, "spacing", broadcast=True), dtype=np.float64)
    sigma = v.as_float(size_sigma, "size_sigma", low=0.0)
    r_lo, r_hi = v.as_range(fibre_radius, "fibre_radius", positive=True)
    dt = _int_dtype(dtype)
    info = np.iinfo(dt)
    off = v.as_optional_int(id_offset, "id_offset", low=1)
    if off is None:
        off = 65536 if dt.itemsize <= 4 else 2**32
    if off > int(info.max):
        raise ValueError(f"id_offset {off} exceeds the largest {dt} ({int(info.max)})")
    rng = np.random.default_rng(v.as_seed(seed))
    n = n_c + n_f
    t_start = time.perf_counter()

    flat = rng.choice(n_vox, size=n_c, replace=False) if n_vox <= 1 << 24 else _distinct(rng, n_vox, n_c)
    seeds = np.stack(np.unravel_index(flat, shp), axis=1).astype(np.int64)
    weights = np.exp(sigma * rng.standard_normal(n_c))
    radius = rng.uniform(r_lo, r_hi, size=n_f) * float(sp.min())
    extent = (np.array(shp) - 1) * sp
    paths, radius = _fibre_paths(rng, n_f, extent, radius)
    ids = _draw_ids(rng, n, off, min(int(info.max), off + 2**32 - 1), dt)  # last: the geometry ignores dtype

    from ._dense_kernels import paint_capsules, pool_size, weighted_voronoi

    threads = pool_size()
    labels = np.empty(shp, dtype=dt)
    counts = np.zeros((threads, n), dtype=np.int64)
    seeds_phys = np.ascontiguousarray(seeds * sp[None, :])  # the same products the kernel forms
    inv_w2 = 1.0 / (weights * weights)
    t0 = time.perf_counter()
    with parallel_section():
        weighted_voronoi(labels, sp, seeds_phys, inv_w2, ids[:n_c], _tiles(shp), _LEAF_VOXELS, counts[:, :n_c])
    t_cells = time.perf_counter() - t0
    t0 = time.perf_counter()
    if n_f:
        a = np.concatenate([p[:-1] for p in paths])
        b = np.concatenate([p[1:] for p in paths])
        rad = np.concatenate([np.full(p.shape[0] - 1, radius[f]) for f, p in enumerate(paths)])
        seg = np.concatenate([np.full(p.shape[0] - 1, n_c + f, np.int64) for f, p in enumerate(paths)])
        order = np.argsort(ids, kind="stable")
        with parallel_section():
            paint_capsules(labels, sp, a, b, rad, seg, ids, ids[order], order, 8, counts)
    voxel_count = counts.sum(axis=0)
    restored = _restore_vanished(labels, ids, voxel_count, seeds, paths, sp)
    t_fibres = time.perf_counter() - t0
    if restored:
        logger.info("%d segments painted over entirely got one voxel back", restored)
    kind = np.array(["cell"] * n_c + ["fibre"] * n_f, dtype="<U5")
    meta: dict[str, Any] = {
        "generator": "dense_segmentation",
        "shape": list(shp),
        "n_cells": n_c,
        "n_fibres": n_f,
        "spacing": sp.tolist(),
        "size_sigma": sigma,
        "fibre_radius": [r_lo, r_hi],
        "id_offset": off,
        "dtype": dt.name,
        "seed": int(seed),
        "restored": restored,
        "seconds": {
            "cells": t_cells,
            "fibres": t_fibres,
            "total": time.perf_counter() - t_start,
        },
    }
    logger.debug("dense segmentation %s: cells %.2f s, fibres %.2f s", shp, t_cells, t_fibres)
    return DenseSegmentation(
        labels=labels,
        spacing=(float(sp[0]), float(sp[1]), float(sp[2])),
        ids=ids,
        kind=kind,
        voxel_count=voxel_count,
        seeds=seeds,
        weights=weights,
        fibre_paths=tuple(paths),
        fibre_radius=radius,
        meta=meta,
    )


def _distinct(rng: np.random.Generator, high: int, n: int) -> np.ndarray:
    """``n`` distinct integers in ``[0, high)``, in random order."""
    picked = np.empty(0, dtype=np.int64)
    while picked.size < n:
        picked = np.union1d(picked, rng.integers(0, high, size=2 * (n - picked.size) + 8))
    return rng.permutation(picked)[:n]
