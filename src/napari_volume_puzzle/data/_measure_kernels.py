"""Numba kernels of :mod:`napari_volume_puzzle.data.measure`: one pass over the voxels of a chunk.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``measure`` inside the functions that call them.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _run_values_slice(lab, z, y0, y1, x0, x1, out, n, have_last, last):  # pragma: no cover - numba
    f = lab.ravel()
    ny, nx = lab.shape[1], lab.shape[2]
    one = np.uint64(1)
    block = np.uint64(16)
    ux1 = np.uint64(x1)
    for y in range(y0, y1):
        urow = np.uint64(z * ny * nx + y * nx)
        ux = np.uint64(x0)
        while True:
            while ux + block <= ux1:  # zero blocks of 16, as in accumulate
                acc = f[urow + ux]
                for i in range(1, 16):
                    acc |= f[urow + ux + np.uint64(i)]
                if acc != 0:
                    break
                ux += block
            while ux < ux1 and f[urow + ux] == 0:
                ux += one
            if ux >= ux1:
                break
            v = f[urow + ux]
            ux += one
            while ux < ux1 and f[urow + ux] == v:
                ux += one
            if not have_last or v != last:
                out[n] = v
                n += 1
                last = v
                have_last = True
    return n


@njit(cache=True, nogil=True)
def run_values(lab, z0, z1, y0, y1, x0, x1):  # pragma: no cover - numba
    """Values of the maximal runs of equal non-zero values of the core, raster order.

    Every non-zero value of the core appears at least once; consecutive duplicates are
    dropped, so the result is usually far shorter than the core.
    """
    per_slice = (y1 - y0) * (x1 - x0)
    out = np.empty(max(1024, per_slice), dtype=lab.dtype)
    n = 0
    have_last = False
    last = lab[z0, y0, x0]
    for z in range(z0, z1):
        if out.shape[0] - n < per_slice:
            # grow between slices only, so that the inner loops see a fixed buffer
            grown = np.empty(2 * out.shape[0] + per_slice, dtype=lab.dtype)
            grown[:n] = out[:n]
            out = grown
        n = _run_values_slice(lab, z, y0, y1, x0, x1, out, n, have_last, last)
        if n > 0:
            have_last = True
            last = out[n - 1]
    return out[:n]


@njit(cache=True, inline="always")
def _sum_sq(a, b):  # pragma: no cover - numba
    """Exact ``sum(x^2 for x in a..b)`` for integers ``0 <= a <= b``."""
    return (b * (b + 1) * (2 * b + 1) - (a - 1) * a * (2 * a - 1)) // 6


@njit(cache=True, nogil=True)
def accumulate(
    lab,
    img,
    has_img,
    direct,
    ids,
    z0,
    z1,
    y0,
    y1,
    x0,
    x1,
    oz,
    oy,
    ox,
    dir27,
    count,
    sum1,
    sum2,
    bmin,
    bmax,
    cross,
    iref,
    isum,
    isumsq,
    imin,
    imax,
):  # pragma: no cover - numba
    """One pass over the core voxels ``[z0:z1, y0:y1, x0:x1]`` of the block ``lab``.

    The core is scanned as runs of equal labels along x. Per run, the moments are added
    in closed form, the intensities in one contiguous loop, and the boundary crossings
    from one count loop per neighbouring row (8 rows; the three x offsets of a row differ
    only at the run ends). ``lab`` and ``img`` are C-contiguous 3D arrays. The row of a
    label value ``v`` is ``v`` itself if ``direct`` (non-negative ids, accumulators of
    length ``max + 1``), else its position in ``ids`` (sorted, holding every non-zero
    value of the core). ``dir27[(dz+1)*9 + (dy+1)*3 + dx+1]`` is the direction index of a
    neighbour offset. Coordinates are global voxel indices (block index + ``(oz, oy, ox)``).
    """
    nz, ny, nx = lab.shape
    f = lab.ravel()
    fi = img.ravel()
    sy = nx
    sz = ny * nx
    one = np.uint64(1)
    block = np.uint64(16)
    ux1 = np.uint64(x1)
    last = lab[z0, y0, x0]
    k = -1
    for z in range(z0, z1):
        gz = z + oz
        for y in range(y0, y1):
            gy = y + oy
            row = z * sz + y * sy
            urow = np.uint64(row)
            ux = np.uint64(x0)
            while True:
                # skip zero blocks of 16 with a vectorisable OR, then single voxels;
                # unsigned indices: no negative-index wrap-around test in the scan
                while ux + block <= ux1:
                    acc = f[urow + ux]
                    for i in range(1, 16):
                        acc |= f[urow + ux + np.uint64(i)]
                    if acc != 0:
                        break
                    ux += block
                while ux < ux1 and f[urow + ux] == 0:
                    ux += one
                if ux >= ux1:
                    break
                v = f[urow + ux]
                uxa = ux
                ux += one
                while ux < ux1 and f[urow + ux] == v:
                    ux += one
                xa = np.int64(uxa)
                xb = np.int64(ux) - 1
                if direct:
                    k = np.int64(v)
                elif k < 0 or v != last:
                    k = np.searchsorted(ids, v)
                    last = v
                n_run = xb - xa + 1
                ga = xa + ox
                gb = xb + ox
                if count[k] == 0:
                    bmin[k, 0] = gz
                    bmin[k, 1] = gy
                    bmin[k, 2] = ga
                    bmax[k, 0] = gz
                    bmax[k, 1] = gy
                    bmax[k, 2] = gb
                    if has_img:
                        iref[k] = np.float64(fi[row + xa])
                else:
                    bmin[k, 0] = min(bmin[k, 0], gz)
                    bmax[k, 0] = max(bmax[k, 0], gz)
                    bmin[k, 1] = min(bmin[k, 1], gy)
                    bmax[k, 1] = max(bmax[k, 1], gy)
                    bmin[k, 2] = min(bmin[k, 2], ga)
                    bmax[k, 2] = max(bmax[k, 2], gb)
                sx1 = (ga + gb) * n_run // 2
                count[k] += n_run
                sum1[k, 0] += n_run * gz
                sum1[k, 1] += n_run * gy
                sum1[k, 2] += sx1
                sum2[k, 0] += n_run * gz * gz
                sum2[k, 1] += n_run * gy * gy
                sum2[k, 2] += _sum_sq(ga, gb)
                sum2[k, 3] += n_run * gz * gy
                sum2[k, 4] += gz * sx1
                sum2[k, 5] += gy * sx1
                if has_img:
                    ref = iref[k]
                    s = 0.0
                    ss = 0.0
                    lo = imin[k]
                    hi = imax[k]
                    for p in range(urow + uxa, urow + ux):
                        val = np.float64(fi[p])
                        dv = val - ref
                        s += dv
                        ss += dv * dv
                        lo = min(lo, val)
                        hi = max(hi, val)
                    isum[k] += s
                    isumsq[k] += ss
                    imin[k] = lo
                    imax[k] = hi
                # boundary crossings; outside the block counts as outside the segment
                left_out = xa == 0
                right_out = xb == nx - 1
                for dz in range(-1, 2):
                    qz = z + dz
                    for dy in range(-1, 2):
                        qy = y + dy
                        base = (dz + 1) * 9 + (dy + 1) * 3 + 1  # dir27 index of dx = 0
                        if dz == 0 and dy == 0:
                            # own row: only the two run ends have an x neighbour outside
                            c = 0
                            if left_out or f[row + xa - 1] != v:
                                c += 1
                            if right_out or f[row + xb + 1] != v:
                                c += 1
                            cross[k, dir27[base + 1]] += c
                            continue
                        if qz < 0 or qz >= nz or qy < 0 or qy >= ny:
                            cross[k, dir27[base - 1]] += n_run
                            cross[k, dir27[base]] += n_run
                            cross[k, dir27[base + 1]] += n_run
                            continue
                        q = qz * sz + qy * sy
                        uq = np.uint64(q)
                        c = 0
                        for p in range(uq + uxa, uq + ux):
                            c += f[p] != v
                        # dx = -1 looks at xa-1 .. xb-1, dx = +1 at xa+1 .. xb+1
                        end_a = 1 if f[q + xa] != v else 0
                        end_b = 1 if f[q + xb] != v else 0
                        out_a = 1 if (left_out or f[q + xa - 1] != v) else 0
                        out_b = 1 if (right_out or f[q + xb + 1] != v) else 0
                        cross[k, dir27[base - 1]] += c - end_b + out_a
                        cross[k, dir27[base]] += c
                        cross[k, dir27[base + 1]] += c - end_a + out_b


@njit(cache=True, nogil=True)
def face_pair_runs(slab, axis, o1, o2, p_lo, p_hi, bid, restrict, out_label, out_count):
    """Neighbour pairs across one block face, for one offset, whose two voxels hold the same segment.

    ``slab`` holds two planes along ``axis`` (index 0: the last plane of the lower block,
    1: the first of the upper one) and, along the two other axes ``a1 < a2``, the face plus
    a one-voxel rim where the volume continues. For every ``p`` in plane 0 with its other
    coordinates in ``[p_lo, p_hi)`` (slab indices, per axis), the pair ``(p, p + o)`` with
    ``o[axis] = +1, o[a1] = o1, o[a2] = o2`` is counted when both voxels hold the same
    non-zero label, unless it also crosses a block border of an axis ``k`` with
    ``restrict[k]`` (``bid[k, i]``: the block index of slab index ``i`` along ``k``; such
    pairs belong to the faces of that axis). Counted as runs along ``a2``: ``out_label[r]``
    and ``out_count[r]`` (at most ``(p_hi - p_lo)[a1] * (p_hi - p_lo)[a2]`` of them).
    Returns the number of runs.
    """
    shape = slab.shape
    a1 = 1 if axis == 0 else 0
    a2 = 1 if axis == 2 else 2
    n = 0
    idx = np.zeros(3, np.int64)
    jdx = np.zeros(3, np.int64)
    idx[axis] = 0
    jdx[axis] = 1
    for i1 in range(p_lo[a1], p_hi[a1]):
        j1 = i1 + o1
        if j1 < 0 or j1 >= shape[a1] or (restrict[a1] and bid[a1, i1] != bid[a1, j1]):
            continue
        idx[a1] = i1
        jdx[a1] = j1
        run_label = slab[0, 0, 0]
        run = 0
        for i2 in range(p_lo[a2], p_hi[a2]):
            j2 = i2 + o2
            same = False
            lab = run_label
            if 0 <= j2 < shape[a2] and not (restrict[a2] and bid[a2, i2] != bid[a2, j2]):
                idx[a2] = i2
                jdx[a2] = j2
                lab = slab[idx[0], idx[1], idx[2]]
                same = lab != 0 and slab[jdx[0], jdx[1], jdx[2]] == lab
            if run > 0 and (not same or lab != run_label):
                out_label[n] = run_label
                out_count[n] = run
                n += 1
                run = 0
            if same:
                run_label = lab
                run += 1
        if run > 0:
            out_label[n] = run_label
            out_count[n] = run
            n += 1
    return n
