"""Numba kernels of :mod:`napari_volume_puzzle.data.prepare`: per-column moments.

Convention: ``@njit(cache=True, nogil=True)`` kernels (``prepare`` judges columns on
threads), imported lazily by ``prepare`` inside the functions that call them.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True)
def central_moments(x):
    """``(m2, m3)``, the second and third central moments (divided by ``n``) of the finite
    float64 values ``x``; ``(0, 0)`` for an empty or constant column. The mean is corrected
    once by the mean of its residuals; no temporaries."""
    n = x.shape[0]
    if n == 0:
        return 0.0, 0.0
    s = 0.0
    lo = x[0]
    hi = x[0]
    for i in range(n):
        v = x[i]
        s += v
        lo = min(lo, v)
        hi = max(hi, v)
    if lo == hi:
        return 0.0, 0.0
    mean = s / n
    r = 0.0
    for i in range(n):
        r += x[i] - mean
    mean += r / n
    m2 = 0.0
    m3 = 0.0
    for i in range(n):
        d = x[i] - mean
        d2 = d * d
        m2 += d2
        m3 += d2 * d
    return m2 / n, m3 / n
