"""Numba kernels of :mod:`napari_volume_puzzle.auto.patterns`.

Convention: ``@njit(cache=True)`` kernels (or :func:`~napari_volume_puzzle._numba.twins`),
imported lazily by ``patterns`` inside the functions that call them. Edges are two int64
arrays ``(ei, ej)`` of node indices with ``ei < ej``; node labels are int64.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .._numba import twins
from .._selection_kernels import find_sorted


@njit(cache=True)
def same_label_joins(ei, ej, labels):
    """Number of edges whose two ends carry the same label."""
    c = 0
    for e in range(ei.shape[0]):
        if labels[ei[e]] == labels[ej[e]]:
            c += 1
    return c


@twins
def permuted_joins(ei, ej, labels, seeds):
    """``out[p]``: :func:`same_label_joins` after a random permutation of ``labels``.

    Permutation ``p`` is drawn by numba's generator seeded with ``seeds[p]`` at the start of
    its iteration, so the result does not depend on the number of threads or their order.
    """
    n_perm = seeds.shape[0]
    m = ei.shape[0]
    out = np.empty(n_perm, np.int64)
    for p in prange(n_perm):
        np.random.seed(seeds[p])
        perm = labels.copy()
        np.random.shuffle(perm)
        c = 0
        for e in range(m):
            if perm[ei[e]] == perm[ej[e]]:
                c += 1
        out[p] = c
    return out


@njit(cache=True)
def _plane_pairs(labels, z, sorted_ids, keys, start, write):
    """Face pairs of plane ``z`` with the planes and rows after it (see :func:`face_pairs`);
    writes them to ``keys[start:]`` when ``write``; returns their number."""
    nz, ny, nx = labels.shape
    n = np.int64(sorted_ids.shape[0])
    c = np.int64(0)
    for y in range(ny):
        last = np.int64(-1)
        for x in range(nx):
            a = labels[z, y, x]
            if a == 0:
                continue
            for d in range(3):
                if d == 0:
                    if z + 1 >= nz:
                        continue
                    b = labels[z + 1, y, x]
                elif d == 1:
                    if y + 1 >= ny:
                        continue
                    b = labels[z, y + 1, x]
                else:
                    if x + 1 >= nx:
                        continue
                    b = labels[z, y, x + 1]
                if b == 0 or b == a:
                    continue
                i = find_sorted(sorted_ids, np.uint64(a))
                j = find_sorted(sorted_ids, np.uint64(b))
                if i < 0 or j < 0:
                    continue
                if i > j:
                    i, j = j, i
                key = np.int64(i) * n + np.int64(j)
                if key == last:
                    continue
                last = key
                if write:
                    keys[start + c] = key
                c += 1
    return c


@njit(cache=True, parallel=True)
def face_pairs(labels, sorted_ids):
    """Keys ``i * n + j`` (``i < j``, positions in ``sorted_ids``) of the pairs of face-adjacent
    voxels carrying two different segments of ``sorted_ids``. A pair repeated within one run
    along x is written once; the caller uniques the rest. Two parallel passes over the z
    planes: count, then fill.
    """
    nz = labels.shape[0]
    counts = np.zeros(nz, np.int64)
    none = np.empty(0, np.int64)
    for z in prange(nz):
        counts[z] = _plane_pairs(labels, z, sorted_ids, none, 0, False)
    starts = np.zeros(nz + 1, np.int64)
    for z in range(nz):
        starts[z + 1] = starts[z] + counts[z]
    keys = np.empty(starts[nz], np.int64)
    for z in prange(nz):
        _plane_pairs(labels, z, sorted_ids, keys, starts[z], True)
    return keys


@njit(cache=True, parallel=True)
def centroid_sums(labels, sorted_ids):
    """``(sums (n, 3), counts (n,))`` of the voxel coordinates of each segment of ``sorted_ids``.

    Per z plane into private rows of a per-thread-chunk accumulator, then reduced.
    """
    nz, ny, nx = labels.shape
    n = sorted_ids.shape[0]
    n_chunks = min(nz, 16)
    sums = np.zeros((n_chunks, n, 3), np.float64)
    counts = np.zeros((n_chunks, n), np.int64)
    for c in prange(n_chunks):
        z0 = c * nz // n_chunks
        z1 = (c + 1) * nz // n_chunks
        for z in range(z0, z1):
            for y in range(ny):
                for x in range(nx):
                    a = labels[z, y, x]
                    if a == 0:
                        continue
                    i = find_sorted(sorted_ids, np.uint64(a))
                    if i < 0:
                        continue
                    sums[c, i, 0] += z
                    sums[c, i, 1] += y
                    sums[c, i, 2] += x
                    counts[c, i] += 1
    return sums.sum(axis=0), counts.sum(axis=0)
