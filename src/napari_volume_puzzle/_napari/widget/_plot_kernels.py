"""Numba kernels of the dock's plot rasterisers (:mod:`._plot`).

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``_plot`` inside the functions
that call them. Serial on purpose: points are drawn in order (later ones on top), and a
plot is small (256 x 256 pixels).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _channel(x, a, bg):
    """``round(255 (a x + (1 - a) bg))`` with ``x`` clipped to [0, 1] (NaN as 0), halves up."""
    x = 0.0 if not x > 0.0 else (1.0 if x > 1.0 else x)
    return np.uint32(np.floor((a * x + (1.0 - a) * bg) * 255.0 + 0.5))


@njit(cache=True)
def splat_points(u, v, rgba, size, point, min_alpha, bg, shifts, flat):
    """Draw each point ``(u[i], v[i])`` in [0, 1] (``v`` up) as a ``point x point`` square of its
    colour composited over ``bg``, in order of increasing 8-bit alpha (stable).

    ``flat`` is the ``(size * size,)`` uint32 view of a ``(size, size, 4)`` uint8 RGBA image,
    filled with the background already; ``shifts`` are the bit positions of red, green, blue
    and alpha in that view (0, 8, 16, 24 on a little-endian machine). Points outside
    [0, 1]^2 or not finite are not drawn. Alpha is ``clip(rgba[i, 3], min_alpha, 1)``.

    Three passes, each reading its input in order (a point's data is read once, not through
    the draw order, which would miss the cache at every point): each point's pixel offset,
    packed colour and alpha level; a counting sort of (offset, colour) by level; the squares.
    """
    n = u.shape[0]
    level = np.empty(n, np.int64)
    offset = np.empty(n, np.int64)
    color = np.empty(n, np.uint32)
    counts = np.zeros(257, np.int64)
    half = point // 2
    top = size - point
    for i in range(n):
        ui, vi = u[i], v[i]
        if not (0.0 <= ui <= 1.0 and 0.0 <= vi <= 1.0):  # NaN fails both
            level[i] = -1
            continue
        a = rgba[i, 3]
        if not a >= min_alpha:  # NaN alpha counts as the minimum
            a = min_alpha
        elif a > 1.0:
            a = 1.0
        q = int(np.floor(a * 255.0 + 0.5))
        level[i] = q
        counts[q + 1] += 1
        px = min(max(int(np.floor(ui * (size - 1) + 0.5)) - half, 0), top)
        py = min(max(int(np.floor((1.0 - vi) * (size - 1) + 0.5)) - half, 0), top)
        offset[i] = py * size + px
        r = _channel(rgba[i, 0], a, bg[0])
        g = _channel(rgba[i, 1], a, bg[1])
        b = _channel(rgba[i, 2], a, bg[2])
        color[i] = (r << shifts[0]) | (g << shifts[1]) | (b << shifts[2]) | (np.uint32(255) << shifts[3])
    for q in range(256):  # start of each alpha level
        counts[q + 1] += counts[q]
    m = counts[256]
    s_off = np.empty(m, np.int64)
    s_col = np.empty(m, np.uint32)
    for i in range(n):
        q = level[i]
        if q >= 0:
            k = counts[q]
            counts[q] = k + 1
            s_off[k] = offset[i]
            s_col[k] = color[i]
    for k in range(m):
        base = s_off[k]
        c = s_col[k]
        for dy in range(point):
            row = base + dy * size
            for dx in range(point):
                flat[row + dx] = c
