"""Numba kernels of :mod:`napari_volume_puzzle.render.mixture`: hashing of label ids, block histograms.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``mixture`` inside the functions that call them.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


# ---------------------------------------------------------------------------
# numba kernels: hashing of label ids
# ---------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _hash(key, mask):
    h = np.uint64(key) * _GOLDEN
    h ^= h >> np.uint64(31)
    return h & mask


@njit(cache=True)
def _grow(table):
    cap = table.shape[0] * 2
    new = np.zeros(cap, np.uint64)
    mask = np.uint64(cap - 1)
    for i in range(table.shape[0]):
        key = table[i]
        if key != 0:
            j = _hash(key, mask)
            while new[j] != 0:
                j = (j + np.uint64(1)) & mask
            new[j] = key
    return new


@njit(cache=True, nogil=True)
def unique_nonzero_slab(labels, z0, z1):
    """Unique non-zero values of ``labels[z0:z1]`` as uint64; flag for negatives.

    Open-addressing hash set (key 0 = empty slot); the hash is probed only when
    the value changes along the scan, so large segments cost one compare per voxel.
    """
    cap = 1024
    table = np.zeros(cap, np.uint64)
    mask = np.uint64(cap - 1)
    count = 0
    negative = False
    _, ny, nx = labels.shape
    have_prev = False
    prev = labels[0, 0, 0]
    for z in range(z0, z1):
        for y in range(ny):
            for x in range(nx):
                v = labels[z, y, x]
                if have_prev and v == prev:
                    continue
                have_prev = True
                prev = v
                if v == 0:
                    continue
                if v < 0:
                    negative = True
                    continue
                key = np.uint64(v)
                j = _hash(key, mask)
                while True:
                    t = table[j]
                    if t == key:
                        break
                    if t == 0:
                        table[j] = key
                        count += 1
                        if 2 * count > cap:
                            table = _grow(table)
                            cap = table.shape[0]
                            mask = np.uint64(cap - 1)
                        break
                    j = (j + np.uint64(1)) & mask
    out = np.empty(count, np.uint64)
    m = 0
    for i in range(cap):
        if table[i] != 0:
            out[m] = table[i]
            m += 1
    return out, negative


@njit(cache=True, inline="always")
def _value_lookup(keys, vals, mask, key, zero, missing):
    if key == 0:
        return zero
    j = _hash(key, mask)
    while True:
        t = keys[j]
        if t == key:
            return vals[j]
        if t == 0:
            return missing
        j = (j + np.uint64(1)) & mask


@njit(cache=True)
def build_value_map(ids, values):
    """Hash map uint64 id -> ``values[i]`` for the unique non-zero ``ids``."""
    cap = 16
    while cap < 2 * ids.shape[0] + 2:
        cap *= 2
    keys = np.zeros(cap, np.uint64)
    vals = np.zeros(cap, values.dtype)
    mask = np.uint64(cap - 1)
    for i in range(ids.shape[0]):
        key = ids[i]
        j = _hash(key, mask)
        while keys[j] != 0:
            j = (j + np.uint64(1)) & mask
        keys[j] = key
        vals[j] = values[i]
    return keys, vals


@njit(cache=True)
def build_map(ids):
    """Hash map uint64 id -> dense index (1-based) for the sorted unique ``ids``."""
    return build_value_map(ids, np.arange(1, ids.shape[0] + 1).astype(np.uint32))


@njit(cache=True, nogil=True)
def map_values_slab(labels, keys, vals, zero, missing, out, z0, z1):
    """``out[z] = value of labels[z]`` for ``z0 <= z < z1``: ``zero`` for 0, the map's value
    for a key, ``missing`` for any other value (probed once per run of equal values)."""
    mask = np.uint64(keys.shape[0] - 1)
    _, ny, nx = labels.shape
    prev = labels[z0, 0, 0]
    prev_out = _value_lookup(keys, vals, mask, np.uint64(prev), zero, missing)
    for z in range(z0, z1):
        for y in range(ny):
            for x in range(nx):
                v = labels[z, y, x]
                if v != prev:
                    prev = v
                    prev_out = _value_lookup(keys, vals, mask, np.uint64(v), zero, missing)
                out[z, y, x] = prev_out


@njit(cache=True, parallel=True)
def presence(labels, present):
    """``present[c, v] = 1`` for every value ``v`` in z-chunk ``c`` of ``labels``."""
    n_chunks = present.shape[0]
    nz, ny, nx = labels.shape
    for c in prange(n_chunks):
        z0 = (c * nz) // n_chunks
        z1 = ((c + 1) * nz) // n_chunks
        row = present[c]
        for z in range(z0, z1):
            for y in range(ny):
                for x in range(nx):
                    row[labels[z, y, x]] = 1


@njit(cache=True, parallel=True)
def apply_lut(labels, lut, out):
    """``out = lut[labels]`` (parallel over z)."""
    nz, ny, nx = labels.shape
    for z in prange(nz):
        for y in range(ny):
            for x in range(nx):
                out[z, y, x] = lut[labels[z, y, x]]


# ---------------------------------------------------------------------------
# numba kernels: block histograms
# ---------------------------------------------------------------------------


@njit(cache=True, parallel=True)
def mixture_level(index, factor, k, n_ids, skip_zero, out_ids, out_w, n_chunks):
    """Top-``k`` dense ids and weights of each ``factor``-cube of ``index``.

    The histogram of every block is exact (a scratch count array of ``n_ids + 1``
    entries per chunk, reset through the list of touched ids).  With
    ``skip_zero`` the background takes no slot (mixtures); without it the block
    mode including background is found (``k = 1``, :func:`mode_downsample`).
    ``out_w`` may have zero size, then only ids are written.
    """
    nz, ny, nx = index.shape
    f = factor
    cz_n = out_ids.shape[0]
    cy_n = out_ids.shape[1]
    cx_n = out_ids.shape[2]
    write_w = out_w.size > 0
    block = f * f * f
    n_touch = n_ids + 1
    if block < n_touch:
        n_touch = block
    for c in prange(n_chunks):
        cz_lo = (c * cz_n) // n_chunks
        cz_hi = ((c + 1) * cz_n) // n_chunks
        counts = np.zeros(n_ids + 1, np.int64)
        touched = np.empty(n_touch, np.int64)
        for cz in range(cz_lo, cz_hi):
            z0 = cz * f
            z1 = min(z0 + f, nz)
            for cy in range(cy_n):
                y0 = cy * f
                y1 = min(y0 + f, ny)
                for cx in range(cx_n):
                    x0 = cx * f
                    x1 = min(x0 + f, nx)
                    m = 0
                    prev = np.int64(index[z0, y0, x0])
                    run = 0
                    for z in range(z0, z1):
                        for y in range(y0, y1):
                            for x in range(x0, x1):
                                v = np.int64(index[z, y, x])
                                if v == prev:
                                    run += 1
                                else:
                                    if counts[prev] == 0:
                                        touched[m] = prev
                                        m += 1
                                    counts[prev] += run
                                    prev = v
                                    run = 1
                    if counts[prev] == 0:
                        touched[m] = prev
                        m += 1
                    counts[prev] += run
                    covered = np.int64((z1 - z0) * (y1 - y0) * (x1 - x0))
                    # top-k selection: count desc, then dense id asc
                    for s in range(k):
                        best = np.int64(-1)
                        best_c = np.int64(0)
                        for i in range(m):
                            t = touched[i]
                            if skip_zero and t == 0:
                                continue
                            cnt = counts[t]
                            if cnt > best_c or (cnt == best_c and cnt > 0 and t < best):
                                best = t
                                best_c = cnt
                        if best < 0:
                            break
                        out_ids[cz, cy, cx, s] = best
                        if write_w:
                            w = (510 * best_c + covered) // (2 * covered)
                            if w < 1:
                                w = 1
                            out_w[cz, cy, cx, s] = w
                        counts[best] = -best_c  # exclude from the next slots
                    for i in range(m):
                        counts[touched[i]] = 0
