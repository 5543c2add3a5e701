"""Numba kernels of :mod:`napari_volume_puzzle.render._textures`: packing dense ids into bytes.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``_textures`` inside the functions that call them.
"""

from __future__ import annotations

from numba import njit, prange


@njit(cache=True, parallel=True)
def pack_rgb8(flat, out):
    """``out[i] = (id & 255, (id >> 8) & 255, id >> 16)`` for the flat ids (parallel over chunks)."""
    n = flat.shape[0]
    chunk = 1 << 16
    for c in prange((n + chunk - 1) // chunk):
        lo = c * chunk
        hi = min(n, lo + chunk)
        for i in range(lo, hi):
            u = flat[i]
            out[i, 0] = u & 0xFF
            out[i, 1] = (u >> 8) & 0xFF
            out[i, 2] = (u >> 16) & 0xFF
