"""Numba kernels of :mod:`napari_volume_puzzle.data.dense`: a weighted Voronoi diagram and fibres.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``dense`` inside the functions that call them.

Weighted distance of voxel ``v`` to seed ``i``: ``key_i(v) = |p(v) - s_i|^2 * inv_w2[i]`` with
``p(v) = (z sz, y sy, x sx)`` the voxel centre in physical units, ``s_i`` the seed's
position and ``inv_w2[i] = 1 / w_i^2``; the owner of ``v`` is the first ``i`` of least
key. The squared distance is summed as ``(dz^2 + dy^2) + dx^2``.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange


def pool_size() -> int:
    """Rows the per-thread count arrays need: numba's thread pool size (``get_thread_id`` is below it)."""
    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]


@njit(cache=True, nogil=True)
def _box_bounds(lo, hi, sp, seeds, inv_w2, cand, n_cand, out):
    """Filter ``cand[:n_cand]`` to the seeds that may own a voxel of the box ``lo..hi``.

    ``lo``, ``hi`` are inclusive voxel index bounds; ``U`` = least ``dmax^2 inv_w2`` over
    the candidates (every voxel of the box has a key <= U with that seed), kept are the
    candidates with ``dmin^2 inv_w2 <= U``, in their order. Returns the count in ``out``.
    """
    best = np.inf
    for k in range(n_cand):
        i = cand[k]
        dmax = 0.0
        for a in range(3):
            p0 = lo[a] * sp[a]
            p1 = hi[a] * sp[a]
            s = seeds[i, a]
            d = max(abs(p0 - s), abs(p1 - s))
            dmax += d * d
        key = dmax * inv_w2[i]
        if key < best:
            best = key
    m = 0
    for k in range(n_cand):
        i = cand[k]
        dmin = 0.0
        for a in range(3):
            p0 = lo[a] * sp[a]
            p1 = hi[a] * sp[a]
            s = seeds[i, a]
            d = 0.0
            if s < p0:
                d = p0 - s
            elif s > p1:
                d = s - p1
            dmin += d * d
        if dmin * inv_w2[i] <= best:
            out[m] = i
            m += 1
    return m


@njit(cache=True, nogil=True)
def _paint_leaf(labels, lo, hi, sp, seeds, inv_w2, ids, cand, n_cand, counts, work, keep):
    """Each voxel of the box gets the id of its least-key candidate (the first on ties).

    ``work`` ((5, >= n_cand) float64) and ``keep`` ((>= n_cand,) int64) are scratch.
    """
    sz, sy, sx = sp[0], sp[1], sp[2]
    if n_cand == 1:
        i = cand[0]
        v = ids[i]
        for z in range(lo[0], hi[0] + 1):
            for y in range(lo[1], hi[1] + 1):
                for x in range(lo[2], hi[2] + 1):
                    labels[z, y, x] = v
        counts[i] += (hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1)
        return
    # per row: the candidates' (dz^2 + dy^2), pruned with the row's own bounds on dx^2
    qz = work[0]
    qy = work[1]
    qx = work[2]
    qw = work[3]
    base = work[4]
    for k in range(n_cand):
        i = cand[k]
        qz[k] = seeds[i, 0]
        qy[k] = seeds[i, 1]
        qx[k] = seeds[i, 2]
        qw[k] = inv_w2[i]
    p0 = lo[2] * sx
    p1 = hi[2] * sx
    for z in range(lo[0], hi[0] + 1):
        pz = z * sz
        for y in range(lo[1], hi[1] + 1):
            py = y * sy
            bound = np.inf
            for k in range(n_cand):
                dz = pz - qz[k]
                dy = py - qy[k]
                base[k] = dz * dz + dy * dy
                d = max(abs(p0 - qx[k]), abs(p1 - qx[k]))
                key = (base[k] + d * d) * qw[k]
                if key < bound:
                    bound = key
            m = 0
            for k in range(n_cand):
                d = 0.0
                if qx[k] < p0:
                    d = p0 - qx[k]
                elif qx[k] > p1:
                    d = qx[k] - p1
                if (base[k] + d * d) * qw[k] <= bound:
                    keep[m] = k
                    m += 1
            for x in range(lo[2], hi[2] + 1):
                px = x * sx
                best = np.inf
                arg = keep[0]
                for kk in range(m):
                    k = keep[kk]
                    dx = px - qx[k]
                    key = (base[k] + dx * dx) * qw[k]
                    if key < best:
                        best = key
                        arg = k
                i = cand[arg]
                labels[z, y, x] = ids[i]
                counts[i] += 1


@njit(cache=True, parallel=True)
def weighted_voronoi(labels, spacing, seeds, inv_w2, ids, tiles, leaf_voxels, counts):
    """Paint the multiplicatively weighted Voronoi diagram of ``seeds`` into ``labels``.

    Parameters
    ----------
    labels : (Z, Y, X) integer array, written
    spacing : (3,) float64, physical voxel size
    seeds : (n, 3) float64, seed positions in physical units
    inv_w2 : (n,) float64, ``1 / w^2``
    ids : (n,) labels.dtype, the id painted for each seed
    tiles : (t, 6) int64, inclusive voxel bounds ``z0, y0, x0, z1, y1, x1`` of the tiles
        that partition the volume (one parallel task each)
    leaf_voxels : int, boxes of at most this many voxels are painted voxel by voxel
    counts : (n_threads, n) int64, zeroed; voxels painted per seed, one row per thread

    Each tile filters all seeds to its candidates (:func:`_box_bounds`), then is split
    into octants depth first, each octant filtering its parent's candidates, down to a
    box with one candidate (filled at once) or at most ``leaf_voxels`` voxels.
    """
    n = seeds.shape[0]
    n_tiles = tiles.shape[0]
    for t in prange(n_tiles):
        tid = numba.get_thread_id()
        lo0 = np.empty(3, np.int64)
        hi0 = np.empty(3, np.int64)
        for a in range(3):
            lo0[a] = tiles[t, a]
            hi0[a] = tiles[t, 3 + a]
        allc = np.arange(n)
        first = np.empty(n, np.int64)
        m0 = _box_bounds(lo0, hi0, spacing, seeds, inv_w2, allc, n, first)
        # depth-first octree: depth d holds its candidate list in lists[d]
        ext = 1
        for a in range(3):
            ext = max(ext, hi0[a] - lo0[a] + 1)
        max_depth = 2
        while (1 << (max_depth - 2)) < ext:
            max_depth += 1
        lists = np.empty((max_depth + 1, max(m0, 1)), np.int64)
        sizes = np.zeros(max_depth + 1, np.int64)
        lists[0, :m0] = first[:m0]
        sizes[0] = m0
        stack = np.empty((8 * max_depth + 8, 7), np.int64)  # z0, y0, x0, z1, y1, x1, depth
        for a in range(3):
            stack[0, a] = lo0[a]
            stack[0, 3 + a] = hi0[a]
        stack[0, 6] = 0
        top = 1
        lo = np.empty(3, np.int64)
        hi = np.empty(3, np.int64)
        own = counts[tid]
        work = np.empty((5, max(m0, 1)))
        keep = np.empty(max(m0, 1), np.int64)
        while top > 0:
            top -= 1
            for a in range(3):
                lo[a] = stack[top, a]
                hi[a] = stack[top, 3 + a]
            d = stack[top, 6]
            if d > 0:
                sizes[d] = _box_bounds(lo, hi, spacing, seeds, inv_w2, lists[d - 1], sizes[d - 1], lists[d])
            m = sizes[d]
            nvox = (hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1)
            if m <= 1 or nvox <= leaf_voxels or d == max_depth:
                _paint_leaf(labels, lo, hi, spacing, seeds, inv_w2, ids, lists[d], m, own, work, keep)
                continue
            # octants (axes of one voxel are not split); pushed in reverse raster order
            for cz in range(1, -1, -1):
                for cy in range(1, -1, -1):
                    for cx in range(1, -1, -1):
                        c = (cz, cy, cx)
                        ok = True
                        for a in range(3):
                            if c[a] == 1 and hi[a] == lo[a]:
                                ok = False
                        if not ok:
                            continue
                        for a in range(3):
                            mid = (lo[a] + hi[a]) // 2
                            if hi[a] == lo[a]:
                                stack[top, a] = lo[a]
                                stack[top, 3 + a] = hi[a]
                            elif c[a] == 0:
                                stack[top, a] = lo[a]
                                stack[top, 3 + a] = mid
                            else:
                                stack[top, a] = mid + 1
                                stack[top, 3 + a] = hi[a]
                        stack[top, 6] = d + 1
                        top += 1


@njit(cache=True, nogil=True)
def _lookup(sorted_ids, value):
    """Index of ``value`` in the sorted ``sorted_ids`` (it must be there)."""
    lo = 0
    hi = sorted_ids.shape[0] - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_ids[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, parallel=True)
def paint_capsules(labels, spacing, a, b, radius, seg, ids, sorted_ids, order, slab, delta):
    """Paint capsules (points within ``radius`` of the segment ``a``-``b``, physical units) in order.

    Capsule ``k`` paints ``ids[seg[k]]``; later capsules overwrite earlier ones, so the
    result equals painting them one after the other. Parallel over z slabs of ``slab``
    voxels (each slab paints every capsule in order, within its z range).
    ``delta[tid, j]`` (int64, zeroed) gains +1 for each voxel segment ``j`` wins and
    -1 for each it loses, with ``j`` the position of an id in ``ids`` found through
    ``sorted_ids`` (the ids sorted) and ``order`` (``ids[order] == sorted_ids``).
    """
    nz, ny, nx = labels.shape
    sz, sy, sx = spacing[0], spacing[1], spacing[2]
    n_slabs = (nz + slab - 1) // slab
    for s in prange(n_slabs):
        tid = numba.get_thread_id()
        zs0 = s * slab
        zs1 = min(nz, zs0 + slab) - 1
        for k in range(a.shape[0]):
            r = radius[k]
            az, ay, ax = a[k, 0], a[k, 1], a[k, 2]
            ez, ey, ex = b[k, 0] - az, b[k, 1] - ay, b[k, 2] - ax
            ll = ez * ez + ey * ey + ex * ex
            z0 = max(zs0, int(np.ceil((min(az, b[k, 0]) - r) / sz)))
            z1 = min(zs1, int(np.floor((max(az, b[k, 0]) + r) / sz)))
            if z0 > z1:
                continue
            y0 = max(0, int(np.ceil((min(ay, b[k, 1]) - r) / sy)))
            y1 = min(ny - 1, int(np.floor((max(ay, b[k, 1]) + r) / sy)))
            x0 = max(0, int(np.ceil((min(ax, b[k, 2]) - r) / sx)))
            x1 = min(nx - 1, int(np.floor((max(ax, b[k, 2]) + r) / sx)))
            j = seg[k]
            v = ids[j]
            rr = r * r
            for z in range(z0, z1 + 1):
                qz = z * sz - az
                for y in range(y0, y1 + 1):
                    qy = y * sy - ay
                    for x in range(x0, x1 + 1):
                        qx = x * sx - ax
                        t = 0.0
                        if ll > 0.0:
                            t = (qz * ez + qy * ey + qx * ex) / ll
                            t = min(1.0, max(0.0, t))
                        dz = qz - t * ez
                        dy = qy - t * ey
                        dx = qx - t * ex
                        if dz * dz + dy * dy + dx * dx > rr:
                            continue
                        old = labels[z, y, x]
                        if old == v:
                            continue
                        delta[tid, order[_lookup(sorted_ids, old)]] -= 1
                        delta[tid, j] += 1
                        labels[z, y, x] = v
