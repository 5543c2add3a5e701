"""Numba kernels of :mod:`napari_volume_puzzle.transfer`: a transfer function evaluated per segment.

Convention: kernels imported lazily by ``transfer`` inside the functions that call them.
Every colour edit of the automatic transfer function runs :func:`auto_rgba` on the main
thread, so it is :func:`~napari_volume_puzzle._numba.twins` (parallel and serial), called
with its work first: ``auto_rgba(n, sigma, ...)``. The arithmetic is the NumPy
expression's, in the same order and in float64, rounded once to float32.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ._numba import twins


@njit(cache=True, inline="always")
def _interp(x, xp, fp):
    """``np.interp(x, xp, fp)`` for one ``x`` (``xp`` increasing; clamped at both ends)."""
    m = xp.shape[0]
    if x <= xp[0]:
        return fp[0]
    if x >= xp[m - 1]:
        return fp[m - 1]
    j = 0
    while xp[j + 1] <= x:  # few points: a scan beats a bisection
        j += 1
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


@twins
def auto_rgba(sigma, peak, peak_colors, peak_opacity, valley, xp, fp, out):
    """``out[i]``: RGBA of a segment with geodesic factor ``sigma[i]`` that reaches ``peak[i]``.

    colour = s * C_peak + (1 - s) * C_valley, alpha = alpha_peak * alpha(s), with
    ``s = clip(sigma, 0, 1)``; transparent where ``peak < 0`` or ``sigma`` is not finite.
    """
    for i in prange(sigma.shape[0]):
        s = sigma[i]
        p = peak[i]
        if p < 0 or not np.isfinite(s):
            for c in range(4):
                out[i, c] = 0.0
            continue
        s = min(max(s, 0.0), 1.0)
        r = 1.0 - s
        for c in range(3):
            out[i, c] = s * peak_colors[p, c] + r * valley[c]
        out[i, 3] = peak_opacity[p] * _interp(s, xp, fp)
