"""Numba kernels of :mod:`napari_volume_puzzle.render._textures`: packing dense ids into bytes.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``_textures`` inside the functions that call them.
The ones a colour edit runs are :func:`~napari_volume_puzzle._numba.twins` (parallel and
serial), called with their work first: ``block_visibility(n_entries, indptr, ...)``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .._numba import twins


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


@twins
def block_visibility(indptr, ids, visible, out):
    """``out[b] = 255`` if a segment of block ``b`` (CSR ``indptr`` / ``ids``) is visible, else 0."""
    for b in prange(out.shape[0]):
        v = 0
        for j in range(indptr[b], indptr[b + 1]):
            if visible[ids[j]]:
                v = 255
                break
        out[b] = v


@twins
def segment_media(colors, tau, media, over):
    """Per segment ``d`` of the (m, 4) float32 table: ``over[d]`` (alpha above ``tau``) and
    ``media[d]`` = (optical depth ``-ln(1 - alpha)``, and it times red, green, blue) of a
    segment at or below ``tau`` (a segment over it makes its blocks not faint: its media
    are never read); row 0 (background) is clear. Returns whether faint context is drawn
    at all: some segment over ``tau`` and some visible one at or below it."""
    n_over = 0
    n_faint = 0
    for d in prange(colors.shape[0]):
        a = min(max(float(colors[d, 3]), 0.0), 1.0 - 1e-12)
        o = 1 if (d > 0 and a > tau) else 0
        f = 1 if (d > 0 and 0.0 < a <= tau) else 0
        depth = -math.log1p(-a) if f else 0.0
        over[d] = o
        media[d, 0] = depth
        media[d, 1] = depth * colors[d, 0]
        media[d, 2] = depth * colors[d, 1]
        media[d, 3] = depth * colors[d, 2]
        n_over += o
        n_faint += f
    return n_over > 0 and n_faint > 0


@twins
def block_media(indptr, ids, counts, bshape, vshape, block, media, over, faint, sums):
    """Per block: ``faint[b]`` (none of its segments ``over``) and, for a faint block only,
    ``sums[b]`` = (optical depth, its red / green / blue weighted sums, voxels inside the
    volume), from the per-segment ``media`` of :func:`segment_media` (the sums of other
    blocks are left as they were: nothing reads them, and not writing them saves 20 bytes
    a block of memory traffic)."""
    by, bx = bshape[1], bshape[2]
    for b in prange(faint.shape[0]):
        f = 1
        sd = 0.0
        cr = 0.0
        cg = 0.0
        cb = 0.0
        for j in range(indptr[b], indptr[b + 1]):
            d = ids[j]
            if over[d]:
                f = 0
                break
            w = float(counts[j])
            sd += w * media[d, 0]
            cr += w * media[d, 1]
            cg += w * media[d, 2]
            cb += w * media[d, 3]
        faint[b] = f
        if f == 0:
            continue
        z, rem = b // (by * bx), b % (by * bx)
        y, x = rem // bx, rem % bx
        n = min(block, vshape[0] - z * block) * min(block, vshape[1] - y * block) * min(block, vshape[2] - x * block)
        sums[b, 0] = sd
        sums[b, 1] = cr
        sums[b, 2] = cg
        sums[b, 3] = cb
        sums[b, 4] = n


@twins
def halve_media(src_f, src_s, dst_f, dst_s):
    """Faint flags (all) and, where all are faint, media sums (total) over each 2x2x2 group
    (cells beyond ``src``: none; the sums of a group that is not all faint are left)."""
    nz, ny, nx = src_f.shape
    for z in prange(dst_f.shape[0]):
        for y in range(dst_f.shape[1]):
            for x in range(dst_f.shape[2]):
                f = 1
                for zz in range(2 * z, min(2 * z + 2, nz)):
                    for yy in range(2 * y, min(2 * y + 2, ny)):
                        for xx in range(2 * x, min(2 * x + 2, nx)):
                            f &= src_f[zz, yy, xx]
                dst_f[z, y, x] = f
                if f == 0:
                    continue
                for c in range(5):
                    dst_s[z, y, x, c] = 0.0
                for zz in range(2 * z, min(2 * z + 2, nz)):
                    for yy in range(2 * y, min(2 * y + 2, ny)):
                        for xx in range(2 * x, min(2 * x + 2, nx)):
                            for c in range(5):
                                dst_s[z, y, x, c] += src_s[zz, yy, xx, c]


@njit(cache=True)
def _texel(out, z, y, x, sums, level, tau, steps):
    sd = sums[0]
    a = 1.0 - np.exp(-sd / sums[4])
    for c in range(3):
        out[z, y, x, c] = np.uint8(min(255.0, np.floor(255.0 * sums[1 + c] / sd + 0.5)))
    q = max(1.0, min(float(steps), np.floor(steps * a / tau + 0.5)))
    out[z, y, x, 3] = np.uint8(4 * int(q) + level)


@twins
def context_texels(uniform, f0, s0, f1, s1, f2, s2, tau, steps, out):
    """``out[b]``: the context texel of block ``b`` (see ``_textures.block_context``)."""
    nz, ny, nx = f0.shape
    for z in prange(nz):
        for y in range(ny):
            for x in range(nx):
                if f2[z >> 2, y >> 2, x >> 2] and s2[z >> 2, y >> 2, x >> 2, 0] > 0.0:
                    _texel(out, z, y, x, s2[z >> 2, y >> 2, x >> 2], 2, tau, steps)
                elif f1[z >> 1, y >> 1, x >> 1] and s1[z >> 1, y >> 1, x >> 1, 0] > 0.0:
                    _texel(out, z, y, x, s1[z >> 1, y >> 1, x >> 1], 1, tau, steps)
                elif f0[z, y, x] and s0[z, y, x, 0] > 0.0 and uniform[z, y, x] == 0:
                    _texel(out, z, y, x, s0[z, y, x], 0, tau, steps)


@njit(cache=True)
def _rows_runs(vis, n_rows, row_len, row0, row_step, cap, out, channel, nxt, prv):
    """Runs of invisible blocks along the rows ``row0 + i * row_step`` (``i < n_rows``) of
    ``row_len`` contiguous flat blocks each, every column of the rows at once (so that the
    passes along y and z read memory in order): towards increasing ``i`` in the low
    nibble of ``out[3 k + channel]``, towards decreasing ``i`` in the high one."""
    for x in range(row_len):
        nxt[x] = n_rows + cap + 1  # beyond the grid counts as invisible: the run goes on to the cap
        prv[x] = -cap - 2
    # (selects, not branches: a visible block breaks runs at random places)
    for i in range(n_rows - 1, -1, -1):
        base = row0 + i * row_step
        for x in range(row_len):
            k = base + x
            v = vis[k] != 0
            n = nxt[x]
            out[3 * k + channel] = 0 if v else min(n - i - 1, cap)
            nxt[x] = i if v else n
    for i in range(n_rows):
        base = row0 + i * row_step
        for x in range(row_len):
            k = base + x
            v = vis[k] != 0
            p = prv[x]
            out[3 * k + channel] += 0 if v else 16 * min(i - p - 1, cap)
            prv[x] = i if v else p


@twins
def invisible_column_runs(vis, bz, by, bx, cap, out):
    """``out`` (flat, 3 channels per block): see ``_textures.invisible_column_runs``."""
    for line in prange(bz * by):  # along x: channel 0, one block per row
        nxt = np.empty(1, np.int64)
        prv = np.empty(1, np.int64)
        _rows_runs(vis, bx, 1, line * bx, 1, cap, out, 0, nxt, prv)
    for z in prange(bz):  # along y: channel 1, rows of bx blocks
        nxt = np.empty(bx, np.int64)
        prv = np.empty(bx, np.int64)
        _rows_runs(vis, by, bx, z * by * bx, bx, cap, out, 1, nxt, prv)
    for y in prange(by):  # along z: channel 2, rows of bx blocks
        nxt = np.empty(bx, np.int64)
        prv = np.empty(bx, np.int64)
        _rows_runs(vis, bz, bx, y * bx, by * bx, cap, out, 2, nxt, prv)


@twins
def halve_all(src, dst):
    """``dst[c] = all(src[2c : 2c + 2])`` over each 2x2x2 group (cells beyond ``src`` count as True)."""
    nz, ny, nx = src.shape
    for z in prange(dst.shape[0]):
        for y in range(dst.shape[1]):
            for x in range(dst.shape[2]):
                v = True
                for zz in range(2 * z, min(2 * z + 2, nz)):
                    for yy in range(2 * y, min(2 * y + 2, ny)):
                        for xx in range(2 * x, min(2 * x + 2, nx)):
                            if not src[zz, yy, xx]:
                                v = False
                dst[z, y, x] = v


@twins
def expand_levels(coarse, fine, level, out):
    """One step down the run-level pyramid: a cell inherits its parent's level, else ``level`` where ``fine``."""
    for z in prange(out.shape[0]):
        for y in range(out.shape[1]):
            for x in range(out.shape[2]):
                up = coarse[z >> 1, y >> 1, x >> 1]
                out[z, y, x] = up if up > 0 else (level if fine[z, y, x] else 0)


@njit(cache=True, inline="always")
def _block_ids(index, z0, y0, x0, block, vals, nvox):
    """The distinct non-zero ids of the block at ``(z0, y0, x0)`` (clipped to the volume)
    into ``vals[:n]`` in increasing order, their voxel counts into ``nvox[:n]``; returns
    ``(n, whole)``, ``whole``: the block lies inside the volume and holds no background."""
    z1 = min(z0 + block, index.shape[0])
    y1 = min(y0 + block, index.shape[1])
    x1 = min(x0 + block, index.shape[2])
    whole = z1 - z0 == block and y1 - y0 == block and x1 - x0 == block
    n = 0
    last = -1  # slot of the value seen last (runs of one id are the rule)
    for z in range(z0, z1):
        for y in range(y0, y1):
            for x in range(x0, x1):
                v = index[z, y, x]
                if v == 0:
                    whole = False
                    continue
                if last >= 0 and vals[last] == v:
                    nvox[last] += 1
                    continue
                j = 0
                while j < n and vals[j] != v:
                    j += 1
                if j == n:
                    vals[n] = v
                    nvox[n] = 0
                    n += 1
                nvox[j] += 1
                last = j
    for a in range(1, n):  # insertion sort of the few ids, with their counts
        v = vals[a]
        c = nvox[a]
        b = a - 1
        while b >= 0 and vals[b] > v:
            vals[b + 1] = vals[b]
            nvox[b + 1] = nvox[b]
            b -= 1
        vals[b + 1] = v
        nvox[b + 1] = c
    return n, whole


@twins
def block_id_counts(index, block, by, bx, counts, uniform):
    """Per block (flat, z-major): how many distinct non-zero ids it holds, and its single id
    where the whole block (inside the volume) is that one id (else 0)."""
    for row in prange(counts.shape[0] // bx):
        kz, ky = row // by, row % by
        vals = np.empty(block**3, np.uint32)
        nvox = np.empty(block**3, np.int64)
        for kx in range(bx):
            n, whole = _block_ids(index, kz * block, ky * block, kx * block, block, vals, nvox)
            b = row * bx + kx
            counts[b] = n
            uniform[b] = vals[0] if (n == 1 and whole) else 0


@twins
def block_id_lists(index, block, by, bx, uniform, indptr, ids, nvox_out):
    """Per block: its sorted distinct non-zero ids and their voxel counts, at
    ``indptr[b] .. indptr[b + 1]`` of ``ids`` / ``nvox_out`` (a single-id block of
    :func:`block_id_counts` without reading it again)."""
    for row in prange((indptr.shape[0] - 1) // bx):
        kz, ky = row // by, row % by
        vals = np.empty(block**3, np.uint32)
        nvox = np.empty(block**3, np.int64)
        for kx in range(bx):
            b = row * bx + kx
            o = indptr[b]
            if uniform[b] != 0:
                ids[o] = uniform[b]
                nvox_out[o] = block**3
                continue
            n, _ = _block_ids(index, kz * block, ky * block, kx * block, block, vals, nvox)
            for j in range(n):
                ids[o + j] = vals[j]
                nvox_out[o + j] = nvox[j]
