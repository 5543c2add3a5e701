"""Numba kernels of :mod:`napari_volume_puzzle.selection`.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``selection`` inside the functions that call them.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True)
def even_odd(x, y, px, py):
    """``out[i]``: the point ``(x[i], y[i])`` crosses the polygon ``(px, py)`` an odd number of times.

    A horizontal ray to the right of the point is tested against every edge (half-open in y,
    so that a vertex on the ray counts once).
    """
    n = x.shape[0]
    k = px.shape[0]
    out = np.zeros(n, np.bool_)
    for i in prange(n):
        xi = x[i]
        yi = y[i]
        inside = False
        j = k - 1
        for m in range(k):
            ym = py[m]
            yj = py[j]
            if (ym > yi) != (yj > yi):
                xc = px[m] + (yi - ym) * (px[j] - px[m]) / (yj - ym)
                if xi < xc:
                    inside = not inside
            j = m
        out[i] = inside
    return out


@njit(cache=True, inline="always")
def find_sorted(sorted_ids, v):
    """Position of ``v`` in ``sorted_ids`` (ascending; binary search), or -1."""
    lo = 0
    hi = sorted_ids.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if sorted_ids[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    if lo < sorted_ids.shape[0] and sorted_ids[lo] == v:
        return lo
    return -1


@njit(cache=True, parallel=True)
def keep_sorted(flat, sorted_ids, out):
    """``out[i] = flat[i]`` where ``flat[i]`` is in ``sorted_ids`` (binary search), else 0."""
    n = flat.shape[0]
    chunk = 1 << 16
    for c in prange((n + chunk - 1) // chunk):
        lo_i = c * chunk
        hi_i = min(n, lo_i + chunk)
        for i in range(lo_i, hi_i):
            v = flat[i]
            out[i] = 0  # assigned apart: a conditional expression would unify uint64 and int to float64
            if find_sorted(sorted_ids, v) >= 0:
                out[i] = v
