"""Numba kernels of :mod:`napari_volume_puzzle.data.synthetic`: painting balls and cylinders.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``synthetic`` inside the functions that call them.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, nogil=True)
def paint_balls(labels, centres, ids, offsets):
    """Write ``ids[i]`` at ``centres[i] + offsets[j]`` for all i, j."""
    for i in range(centres.shape[0]):
        cz, cy, cx = centres[i, 0], centres[i, 1], centres[i, 2]
        v = ids[i]
        for j in range(offsets.shape[0]):
            labels[cz + offsets[j, 0], cy + offsets[j, 1], cx + offsets[j, 2]] = v


@njit(cache=True, nogil=True)
def paint_cylinders(labels, centres, dirs, half_len, radius, ids, gap, accepted, counts):
    """Place candidate cylinders in order; skip those that would come within ``gap``.

    For each candidate ``f``: scan the bounding box of the cylinder grown by ``gap`` (half
    length ``half_len + gap``, radius ``radius + gap``); if any voxel there is already
    labelled, reject; otherwise paint the voxels with ``|t| <= half_len`` and distance to
    the axis ``<= radius`` (``t`` = axial coordinate) with the next id. Stops when all
    ``ids`` are used.

    Returns the number of placed fibres; ``accepted[i]`` is the candidate index and
    ``counts[i]`` the voxel count of the ``i``-th placed fibre.
    """
    nz, ny, nx = labels.shape
    n_acc = 0
    n_ids = ids.shape[0]
    for f in range(centres.shape[0]):
        if n_acc >= n_ids:
            break
        cz, cy, cx = centres[f, 0], centres[f, 1], centres[f, 2]
        uz, uy, ux = dirs[f, 0], dirs[f, 1], dirs[f, 2]
        h = half_len[f]
        r = radius[f]
        hg = h + gap
        rg = r + gap
        ez = abs(uz) * hg + rg * math.sqrt(max(0.0, 1.0 - uz * uz))
        ey = abs(uy) * hg + rg * math.sqrt(max(0.0, 1.0 - uy * uy))
        ex = abs(ux) * hg + rg * math.sqrt(max(0.0, 1.0 - ux * ux))
        z0 = max(0, int(math.floor(cz - ez)))
        z1 = min(nz - 1, int(math.ceil(cz + ez)))
        y0 = max(0, int(math.floor(cy - ey)))
        y1 = min(ny - 1, int(math.ceil(cy + ey)))
        x0 = max(0, int(math.floor(cx - ex)))
        x1 = min(nx - 1, int(math.ceil(cx + ex)))
        free = True
        for z in range(z0, z1 + 1):
            if not free:
                break
            dz = z - cz
            for y in range(y0, y1 + 1):
                if not free:
                    break
                dy = y - cy
                for x in range(x0, x1 + 1):
                    dx = x - cx
                    t = dz * uz + dy * uy + dx * ux
                    if abs(t) > hg:
                        continue
                    if dz * dz + dy * dy + dx * dx - t * t > rg * rg:
                        continue
                    if labels[z, y, x] != 0:
                        free = False
                        break
        if not free:
            continue
        cnt = 0
        lab = ids[n_acc]
        for z in range(z0, z1 + 1):
            dz = z - cz
            for y in range(y0, y1 + 1):
                dy = y - cy
                for x in range(x0, x1 + 1):
                    dx = x - cx
                    t = dz * uz + dy * uy + dx * ux
                    if abs(t) > h:
                        continue
                    if dz * dz + dy * dy + dx * dx - t * t > r * r:
                        continue
                    labels[z, y, x] = lab
                    cnt += 1
        if cnt == 0:
            continue
        accepted[n_acc] = f
        counts[n_acc] = cnt
        n_acc += 1
    return n_acc
