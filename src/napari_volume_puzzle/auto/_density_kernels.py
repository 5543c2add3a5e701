"""Numba kernels for :mod:`napari_volume_puzzle.auto.density`.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``density`` inside the functions that call them.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def taylor_binning(
    points: np.ndarray,
    weights: np.ndarray,
    lo0: float,
    lo1: float,
    d0: float,
    d1: float,
    h0: float,
    h1: float,
    g: int,
    order: int,
) -> np.ndarray:
    """Bin points to their nearest grid node with Taylor moments of their offsets.

    Node ``(k, l)`` sits at ``(lo0 + k * d0, lo1 + l * d1)``. For a point at offset
    ``(dx, dy)`` from its nearest node, with ``ux = dx / h0`` and ``uy = dy / h1``, the
    moment ``(a, b)`` (``a + b <= order``) receives ``w * ux**a * uy**b / (a! * b!)``.

    Returns
    -------
    np.ndarray
        ``(g, g, m)`` float64 with ``m = (order + 1) * (order + 2) / 2`` moments in the
        order ``(0,0), (0,1), ..., (0,order), (1,0), ..., (order,0)``.
        ``weights`` of length 0 means unit weights.
    """
    m = (order + 1) * (order + 2) // 2
    out = np.zeros((g, g, m), dtype=np.float64)  # a point's moments are contiguous
    n = points.shape[0]
    unit = weights.shape[0] == 0
    px = np.empty(order + 1)
    py = np.empty(order + 1)
    for k in range(n):
        t0 = (points[k, 0] - lo0) / d0
        t1 = (points[k, 1] - lo1) / d1
        i = int(np.floor(t0 + 0.5))
        j = int(np.floor(t1 + 0.5))
        i = min(max(i, 0), g - 1)
        j = min(max(j, 0), g - 1)
        ux = (t0 - i) * d0 / h0
        uy = (t1 - j) * d1 / h1
        w = 1.0 if unit else weights[k]
        px[0] = w
        py[0] = 1.0
        for a in range(1, order + 1):
            px[a] = px[a - 1] * ux / a
            py[a] = py[a - 1] * uy / a
        idx = 0
        for a in range(order + 1):
            for b in range(order + 1 - a):
                out[i, j, idx] += px[a] * py[b]
                idx += 1
    return out
