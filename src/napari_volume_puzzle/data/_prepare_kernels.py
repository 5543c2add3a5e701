"""Numba kernels of :mod:`napari_volume_puzzle.data.prepare`: per-column moments.

Convention: ``@njit(cache=True, nogil=True)`` kernels (``prepare`` judges columns on
threads), imported lazily by ``prepare`` inside the functions that call them.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, nogil=True)
def skewness(x):
    """Sample skewness ``m3 / m2**1.5`` of the finite float64 values ``x`` (0 for a constant
    column, or where ``m2`` is 0 or not finite): the mean, corrected once by the mean of
    the residuals, then the central moments; no temporaries."""
    n = x.shape[0]
    if n == 0:
        return 0.0
    s = 0.0
    lo = x[0]
    hi = x[0]
    for i in range(n):
        v = x[i]
        s += v
        lo = min(lo, v)
        hi = max(hi, v)
    if lo == hi:
        return 0.0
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
    m2 /= n
    m3 /= n
    if not m2 > 0.0 or not math.isfinite(m2):
        return 0.0
    return m3 / m2**1.5
