"""CPU-side packing of label-volume data into texture layouts (numpy only, no GL).

Everything the GPU sees is prepared here, so it can be tested without a context:

* the dense index volume as two bytes per voxel (RG8) for up to 65535 dense ids, else
  three (RGB8, exact ids up to 2**24 - 1; drivers store RGB8 padded to four bytes, so the
  two-byte layout halves the index texture);
* the colour table as a row-major 2D RGBA32F image of fixed width :data:`TABLE_WIDTH`;
* per block of ``OCCUPANCY_BLOCK**3`` voxels, the list of its dense ids (CSR) and its
  single id, if it has one (geometry, computed once per volume), from which each
  colour edit derives the block visibility and the run levels of the block texture;
* a geometric occupancy grid (any non-background voxel per block);
* each coarse mixture level as one id texture (RG8 or RGB8, as the index) and one RGBA8
  weight texture,
  with the ``K`` slots of a coarse voxel laid side by side along the x axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _validate as v
from ._limits import MAX_3D_EXTENT, MAX_DENSE_ID

#: width of the colour-table texture (a power of two, so id / width is exact in float32)
TABLE_WIDTH: int = 4096

#: edge of an occupancy / run block in level-0 voxels (4 pays on sphere-like volumes,
#: where 8^3 blocks are rarely empty; aligned cubes of blocks make up for the small size)
OCCUPANCY_BLOCK: int = 4


def check_index(index: Any, name: str = "index") -> np.ndarray:
    """Validate a dense index volume.

    Parameters
    ----------
    index : array_like
        ``(Z, Y, X)`` unsigned or signed integer array of dense ids ``0..n``.
    name : str
        Argument name used in error messages.

    Returns
    -------
    np.ndarray
        The same array (no copy when already an ndarray).

    Raises
    ------
    ValueError
        If the array is not 3D, not integer, empty, longer than :data:`MAX_3D_EXTENT`
        along an axis, negative or above :data:`MAX_DENSE_ID`.
    """
    arr = v.as_int_array(index, name, ndim=3, dtype=None, copy=False)
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty, got shape {arr.shape}")
    if max(arr.shape) > MAX_3D_EXTENT:
        raise ValueError(f"{name} is larger than {MAX_3D_EXTENT} voxels along an axis: {arr.shape}")
    return v.as_int_array(arr, name, low=0, high=MAX_DENSE_ID, dtype=None, copy=False)


def pack_rgb8(index: np.ndarray) -> np.ndarray:
    """Pack dense ids into three bytes for an RGB8 texture, ``id = r + 256 g + 65536 b``.

    One parallel numba pass, much faster than the same packing with numpy's strided
    writes (three byte planes written with a stride of three).

    Parameters
    ----------
    index : np.ndarray
        Integer array of any shape ``(...)`` with values in ``[0, MAX_DENSE_ID]``
        (``2**24 - 1``).

    Returns
    -------
    np.ndarray
        ``(..., 3)`` uint8, C-contiguous, with ``r = id & 0xFF``, ``g = (id >> 8) & 0xFF``,
        ``b = id >> 16``. In GLSL with normalised sampling:
        ``id = round(255 * (r + 256 * g + 65536 * b))``.

    Raises
    ------
    ValueError
        If ``index`` is not integer or has values outside ``[0, MAX_DENSE_ID]``.

    Examples
    --------
    >>> pack_rgb8(np.array([1, 256, 65536 + 2]))
    array([[1, 0, 0],
           [0, 1, 0],
           [2, 0, 1]], dtype=uint8)
    """
    from .._numba import parallel_section
    from . import _textures_kernels as K

    a = v.as_int_array(index, "index", low=0, high=MAX_DENSE_ID, dtype=None, copy=False)
    if a.dtype.itemsize > 4 or a.dtype.kind == "b":
        a = a.astype(np.uint32)
    out = np.empty(a.shape + (3,), np.uint8)
    if a.size:
        with parallel_section():
            K.pack_rgb8(np.ascontiguousarray(a).reshape(-1), out.reshape(-1, 3))
    return out


#: largest dense id of the two-byte (RG8) id textures
MAX_RG8_ID: int = 2**16 - 1


def pack_ids(index: np.ndarray, n_ids: int) -> np.ndarray:
    """Pack validated dense ids into the fewest bytes a texture can hold them in.

    Two bytes per id (RG8, ``id = r + 256 g``) when ``n_ids <= 65535``, else three
    (:func:`pack_rgb8`). Either decodes in GLSL as ``r + 256 g + 65536 b``: an RG
    texture samples with ``b = 0``. A C-contiguous uint16 index is returned as a byte
    view of itself (little-endian byte order is the texture's), without a copy.

    Parameters
    ----------
    index : np.ndarray
        Integer array of any shape ``(...)`` with values in ``[0, n_ids]`` (validated by
        the caller, :func:`check_index`).
    n_ids : int
        Largest dense id ``index`` may hold.

    Returns
    -------
    np.ndarray
        ``(..., 2)`` or ``(..., 3)`` uint8, C-contiguous; read-only if it is a view of a
        read-only ``index``.

    Examples
    --------
    >>> pack_ids(np.array([1, 258], np.uint16), 258)
    array([[1, 0],
           [2, 1]], dtype=uint8)
    >>> pack_ids(np.array([70000]), 70000).shape
    (1, 3)
    """
    if int(n_ids) > MAX_RG8_ID:
        return pack_rgb8(index)
    a = np.asarray(index)
    if a.dtype != np.dtype("<u2") or not a.flags.c_contiguous:
        a = np.ascontiguousarray(a, dtype="<u2")
    return a.view(np.uint8).reshape(a.shape + (2,))


def unpack_ids(packed: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack_ids`: ``(..., 2)`` or ``(..., 3)`` uint8 -> ``(...)`` uint32.

    Examples
    --------
    >>> int(unpack_ids(pack_ids(np.array([513]), 513))[0])
    513
    """
    a = np.asarray(packed)
    if a.dtype != np.uint8 or a.ndim < 1 or a.shape[-1] not in (2, 3):
        raise ValueError(f"packed must be a (..., 2) or (..., 3) uint8 array, got {a.dtype} {a.shape}")
    if a.shape[-1] == 3:
        return unpack_rgb8(a)
    u = a.astype(np.uint32)
    return u[..., 0] | (u[..., 1] << 8)


def unpack_rgb8(rgb: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack_rgb8`: ``(..., 3)`` uint8 -> ``(...)`` uint32.

    Examples
    --------
    >>> int(unpack_rgb8(pack_rgb8(np.array([123456])))[0])
    123456
    """
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"rgb must be a (..., 3) uint8 array, got {a.dtype} {a.shape}")
    u = a.astype(np.uint32)
    return u[..., 0] | (u[..., 1] << 8) | (u[..., 2] << 16)


def check_colors(
    colors: Any, n_ids: int | None = None, name: str = "colors", out: np.ndarray | None = None
) -> np.ndarray:
    """Validate an ``(n + 1, 4)`` RGBA colour table and return a float32 copy.

    Values are clipped to ``[0, 1]`` and row 0 (background) of the copy is set to
    transparent black; the caller's array is never modified.  The copy is a view
    into a zero-padded buffer of whole :data:`TABLE_WIDTH` rows, which
    :func:`table_image` hands to the GPU without another copy.

    Parameters
    ----------
    colors : array_like
        ``(n + 1, 4)`` straight-alpha RGBA in ``[0, 1]``.
    n_ids : int, optional
        Largest dense id of the index volume; the table needs at least
        ``n_ids + 1`` rows.
    name : str
        Argument name used in error messages.
    out : np.ndarray, optional
        A buffer of an earlier call (its ``.base``) to fill instead of a new one, used
        when it has the padded shape this table needs: a renderer that recolours a
        million segments saves the page faults of a fresh 16 MiB buffer (10-15 ms).
    """
    # no copy when already float32: the one copy below goes straight into the padded table
    src = v.as_float_array(colors, name, shape=("n + 1", 4), min_rows=1, finite=True, dtype=np.float32, copy=False)
    if src.shape[0] - 1 > MAX_DENSE_ID:
        raise ValueError(f"{name} has more than {MAX_DENSE_ID} segment rows: {src.shape[0] - 1}")
    if n_ids is not None and src.shape[0] < n_ids + 1:
        raise ValueError(
            f"{name} has {src.shape[0]} rows but the index volume uses dense ids up to {n_ids}: "
            f"it needs at least {n_ids + 1} rows (row 0 = background)"
        )
    m = src.shape[0]
    # one copy, straight into the padded row-major layout of the table texture
    padded = m if m <= TABLE_WIDTH else -(-m // TABLE_WIDTH) * TABLE_WIDTH
    if out is None or out.shape != (padded, 4) or out.dtype != np.float32 or np.shares_memory(out, src):
        out = np.empty((padded, 4), np.float32)
    np.clip(src, 0.0, 1.0, out=out[:m])
    out[m:] = 0.0
    out[0] = 0.0
    return out[:m]


def table_image(colors: np.ndarray, width: int = TABLE_WIDTH) -> np.ndarray:
    """Lay a validated ``(m, 4)`` float32 table out as a row-major RGBA image.

    Dense id ``d`` lives at texel ``(d % width, d // width)``.  A table from
    :func:`check_colors` already sits in a padded buffer, so this is a view.

    Returns
    -------
    np.ndarray
        ``(ceil(m / width), width, 4)`` float32 (a single row of ``m`` texels
        when ``m <= width``).
    """
    m = colors.shape[0]
    if m <= width:
        return np.ascontiguousarray(colors.reshape(1, m, 4))
    rows = -(-m // width)
    base = colors.base if colors.base is not None else None
    if (
        base is not None
        and isinstance(base, np.ndarray)
        and base.dtype == np.float32
        and base.shape == (rows * width, 4)
        and colors.ctypes.data == base.ctypes.data
    ):
        return base.reshape(rows, width, 4)
    img = np.zeros((rows * width, 4), np.float32)
    img[:m] = colors
    return img.reshape(rows, width, 4)


def occupancy(index: np.ndarray, block: int = OCCUPANCY_BLOCK) -> np.ndarray:
    """Geometric occupancy of ``block**3`` blocks of level-0 voxels.

    Parameters
    ----------
    index : np.ndarray
        ``(Z, Y, X)`` dense index volume.
    block : int
        Block edge in voxels.

    Returns
    -------
    np.ndarray
        ``(ceil(Z / block), ceil(Y / block), ceil(X / block))`` uint8: 255 where the
        block holds any non-background voxel, else 0.
    """
    z, y, x = index.shape
    bz, by, bx = -(-z // block), -(-y // block), -(-x // block)
    nz = index != 0
    # pad to whole blocks, then reduce each block with any()
    padded = np.zeros((bz * block, by * block, bx * block), bool)
    padded[:z, :y, :x] = nz
    occ = padded.reshape(bz, block, by, block, bx, block).any(axis=(1, 3, 5))
    return occ.astype(np.uint8) * np.uint8(255)


@dataclass(frozen=True)
class PackedLevel:
    """One coarse mixture level in texture layout.

    Attributes
    ----------
    ids : np.ndarray
        ``(z, y, x * Kp, c)`` uint8 (:func:`pack_ids`: ``c`` = 2 up to 65535 dense ids,
        else 3): slot ``k`` of coarse voxel ``(cz, cy, cx)`` at column ``cx * Kp + k``;
        ``Kp`` = K rounded up to a multiple of 4.
    weights : np.ndarray
        ``(z, y, x * Kp / 4, 4)`` uint8: slots ``4g .. 4g + 3`` in the RGBA texel at
        column ``cx * Kp / 4 + g``.
    factor : int
        Level-0 voxels per coarse voxel along each axis (a power of two >= 2).
    shape : tuple of int
        ``(z, y, x)`` coarse shape.
    groups : int
        ``Kp / 4``.
    """

    ids: np.ndarray
    weights: np.ndarray
    factor: int
    shape: tuple[int, int, int]
    groups: int


def _level_parts(level: Any, i: int) -> tuple[np.ndarray, np.ndarray, int]:
    if hasattr(level, "ids") and hasattr(level, "weights") and hasattr(level, "factor"):
        return np.asarray(level.ids), np.asarray(level.weights), level.factor
    try:
        ids, weights, factor = level
    except (TypeError, ValueError):
        raise ValueError(f"levels[{i}] must be a (ids, weights, factor) triple") from None
    return np.asarray(ids), np.asarray(weights), factor


def check_levels(
    levels: Any, index_shape: tuple[int, int, int], n_ids: int
) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Validate mixture levels against the index volume.

    Parameters
    ----------
    levels : sequence or None
        ``(ids, weights, factor)`` triples (or objects with those attributes, or an
        object with a ``levels`` attribute holding them). ``factor`` must be
        ``2, 4, 8, ...`` in order; an entry with factor 1 (level 0) is ignored.
        ``ids`` ``(z, y, x, K)`` integer dense ids (0 = empty slot), ``weights``
        ``(z, y, x, K)`` uint8, ``(z, y, x) = ceil(index_shape / factor)``.
    index_shape : tuple of int
        ``(Z, Y, X)`` of the level-0 volume.
    n_ids : int
        Largest dense id in the index volume (ids in levels may not exceed it).

    Returns
    -------
    list of (ids, weights, factor)
        The coarse levels, finest first.
    """
    if levels is None:
        return []
    if hasattr(levels, "levels") and not isinstance(levels, (list, tuple)):
        levels = levels.levels
    if not isinstance(levels, Sequence):
        raise ValueError(f"levels must be a sequence of (ids, weights, factor), got {type(levels).__name__}")
    out: list[tuple[np.ndarray, np.ndarray, int]] = []
    expected = 2
    for i, level in enumerate(levels):
        ids, weights, factor = _level_parts(level, i)
        try:
            factor = int(factor)
        except (TypeError, ValueError):
            raise ValueError(f"levels[{i}]: factor must be an integer, got {factor!r}") from None
        if factor == 1 and not out:
            continue  # level 0 is the index volume itself
        if factor != expected:
            raise ValueError(f"levels[{i}]: factor must be {expected} (consecutive powers of two from 2), got {factor}")
        expected *= 2
        want = tuple(-(-s // factor) for s in index_shape)
        if ids.ndim != 4 or ids.shape[:3] != want:
            raise ValueError(f"levels[{i}]: ids must have shape {want} + (K,), got {ids.shape}")
        if weights.shape != ids.shape:
            raise ValueError(f"levels[{i}]: weights shape {weights.shape} differs from ids shape {ids.shape}")
        if ids.shape[3] < 1 or ids.shape[3] > 16:
            raise ValueError(f"levels[{i}]: K (slots) must be in 1..16, got {ids.shape[3]}")
        ids = v.as_int_array(ids, f"levels[{i}]: ids", low=0, high=n_ids, dtype=None, copy=False)
        if weights.dtype != np.uint8:
            raise ValueError(f"levels[{i}]: weights must be uint8, got {weights.dtype}")
        out.append((ids, weights, factor))
    return out


def pack_level(ids: np.ndarray, weights: np.ndarray, factor: int, n_ids: int | None = None) -> PackedLevel:
    """Pack one validated mixture level into its two texture images.

    Parameters
    ----------
    ids : np.ndarray
        ``(z, y, x, K)`` dense ids.
    weights : np.ndarray
        ``(z, y, x, K)`` uint8 weights (255 = the whole coarse voxel).
    factor : int
        Level factor.
    n_ids : int, optional
        Largest dense id of the volume (the id image is RG8 up to 65535, see
        :func:`pack_ids`); default: the largest id in ``ids``.

    Returns
    -------
    PackedLevel
    """
    z, y, x, k = ids.shape
    kp = -(-k // 4) * 4
    if kp != k:
        ids = np.concatenate([ids, np.zeros((z, y, x, kp - k), ids.dtype)], axis=3)
        weights = np.concatenate([weights, np.zeros((z, y, x, kp - k), np.uint8)], axis=3)
    if x * kp > MAX_3D_EXTENT:
        raise ValueError(
            f"mixture level with factor {factor} is too wide for a texture: {x} x {kp} slots > {MAX_3D_EXTENT}"
        )
    top = (int(ids.max()) if ids.size else 0) if n_ids is None else int(n_ids)
    id_img = pack_ids(ids.reshape(z, y, x * kp), top)
    w_img = np.ascontiguousarray(weights.reshape(z, y, x * kp // 4, 4))
    return PackedLevel(ids=id_img, weights=w_img, factor=int(factor), shape=(z, y, x), groups=kp // 4)


@dataclass(frozen=True)
class BlockSegments:
    """Which dense ids each occupancy block holds (geometry: colour edits never change it).

    Attributes
    ----------
    shape : tuple of int
        ``(bz, by, bx)`` blocks of ``block**3`` level-0 voxels.
    indptr : np.ndarray
        ``(bz * by * bx + 1,)`` int64 CSR row pointers, blocks in C order.
    ids : np.ndarray
        ``(nnz,)`` uint32 dense ids (background excluded), sorted within a block;
        block ``b`` holds ``ids[indptr[b]:indptr[b + 1]]``.
    uniform : np.ndarray
        ``(bz, by, bx)`` uint32: the id of a block whose voxels all carry that one
        non-background id, else 0.
    block : int
        Block edge in voxels.
    counts : np.ndarray
        ``(nnz,)`` uint16: how many voxels of its block carry ``ids[j]``.
    volume_shape : tuple of int
        ``(Z, Y, X)`` of the index (blocks at the far faces hold fewer voxels).
    """

    shape: tuple[int, int, int]
    indptr: np.ndarray
    ids: np.ndarray
    uniform: np.ndarray
    block: int
    counts: np.ndarray
    volume_shape: tuple[int, int, int]


def block_segments(index: np.ndarray, block: int = OCCUPANCY_BLOCK) -> BlockSegments:
    """List the dense ids of every ``block**3`` block (CSR) and find single-id blocks.

    Two numba passes over the blocks, parallel over rows of blocks: how many ids each
    holds (and its single id), then the lists of the blocks that hold several; no copy
    of the volume. On the real 512^3 connectomics cutout (2.1M blocks, 59 % single-id)
    0.6-0.8 s on 2 cores, against 1.4 s for the numpy slab-by-slab version it replaced,
    the same arrays (``tests/test_render_visual.py`` checks it against a brute-force
    listing).

    Parameters
    ----------
    index : np.ndarray
        ``(Z, Y, X)`` dense index volume (validated by the caller); not modified.
    block : int
        Block edge in voxels.

    Returns
    -------
    BlockSegments
    """
    from . import _textures_kernels as K

    z, y, x = index.shape
    bz, by, bx = -(-z // block), -(-y // block), -(-x // block)
    nb = bz * by * bx
    counts = np.zeros(nb, np.int64)
    uniform = np.zeros(nb, np.uint32)
    if nb and index.size:
        K.block_id_counts(index.size, index, int(block), by, bx, counts, uniform)
    indptr = np.zeros(nb + 1, np.int64)
    np.cumsum(counts, out=indptr[1:])
    ids = np.empty(int(indptr[-1]), np.uint32)
    nvox = np.empty(int(indptr[-1]), np.uint16)
    if ids.size:
        K.block_id_lists(index.size, index, int(block), by, bx, uniform, indptr, ids, nvox)
    return BlockSegments(
        shape=(bz, by, bx),
        indptr=indptr,
        ids=ids.astype(np.uint32, copy=False),
        uniform=uniform.reshape(bz, by, bx),
        block=int(block),
        counts=nvox,
        volume_shape=(int(z), int(y), int(x)),
    )


#: default table alpha (per reference thickness) at or below which a segment is faint
#: context in a highlight: see :func:`block_context`
CONTEXT_ALPHA: float = 0.05

#: largest faint-context cube: aligned cubes of up to ``2**MAX_CONTEXT_LEVEL`` blocks (the
#: texel kernel, ``_textures_kernels.context_texels``, takes exactly these three levels)
MAX_CONTEXT_LEVEL: int = 2

#: faint-context alpha steps of a context texel (6 bits; the low 2 bits hold the cube level)
CONTEXT_STEPS: int = 63


def block_context(
    blocks: BlockSegments,
    colors: np.ndarray,
    context_alpha: float = CONTEXT_ALPHA,
    scratch: dict[str, np.ndarray] | None = None,
) -> np.ndarray:
    """Per block: the mean medium of the faint-context cube that holds it, or nothing.

    While some segment of the table has alpha above ``context_alpha`` (something is
    highlighted), a block is *faint* when every one of its segments has alpha at most
    ``context_alpha`` (table alpha, per reference thickness; empty and invisible blocks
    count as faint). A block takes the largest aligned cube of ``2**s`` blocks
    (``s <= MAX_CONTEXT_LEVEL``) whose blocks are all faint and that holds a visible
    voxel, unless it is a single-id block or an invisible one with no such cube (those
    runs are exact already); the renderer then takes the ray's samples in that cube as
    equal samples of the cube's mean medium: the mean optical depth per reference
    thickness over its voxels inside the volume ``s = sum_i n_i (-ln(1 - a_i)) / n``
    (background counting 0), i.e. alpha ``1 - exp(-s)``, and the colour weighted by each
    segment's optical depth. A faint haze is drawn at the resolution of those cubes
    (4 to 16 voxels), in one step per cube; brighter segments, and the blocks that hold
    them, stay exact.

    Parameters
    ----------
    blocks : BlockSegments
        From :func:`block_segments`.
    colors : np.ndarray
        ``(m, 4)`` validated straight-alpha colour table, ``m`` above every id in ``blocks``.
    context_alpha : float
        The faint limit; ``0`` turns faint context off.
    scratch : dict, optional
        Work arrays kept between calls for the same ``blocks`` (a caller that recolours
        often saves their allocation, 20 bytes per block and 17 per segment; filled on
        first use).

    Returns
    -------
    np.ndarray
        ``(bz, by, bx, 4)`` uint8: for a block in a faint cube of level ``s``: ``rgb`` the
        cube's mean colour (straight, ``round(255 c)``) and ``a = 4 q + s`` with
        ``q = max(1, round(63 alpha / context_alpha))``; zeros for every other block (all
        of them when no table alpha exceeds ``context_alpha``). The GLSL side decodes
        ``alpha = floor(a / 4) / 63 * context_alpha`` and the cube edge ``4 * 2**s`` voxels.
    """
    from . import _textures_kernels as K

    out = np.zeros(blocks.shape + (4,), np.uint8)
    tau = float(context_alpha)
    colors = np.ascontiguousarray(colors, np.float32)
    m = colors.shape[0]
    if not 0.0 < tau < 1.0 or m < 2:
        return out
    nb = int(np.prod(blocks.shape))
    work = {} if scratch is None else scratch
    if work.get("faint") is None or work["faint"].shape != (nb,):
        work["faint"] = np.empty(nb, np.uint8)
        work["sums"] = np.empty((nb, 5), np.float32)  # optical depth, colour sums, voxels
    if work.get("media") is None or work["media"].shape[0] != m:
        work["media"] = np.empty((m, 4), np.float32)  # per segment: optical depth, its colour sums
        work["over"] = np.empty(m, np.uint8)  # per segment: alpha above tau
    faint, sums, media, over = work["faint"], work["sums"], work["media"], work["over"]
    if not K.segment_media(m, colors, tau, media, over):
        return out  # nothing highlighted, or nothing faint: no faint context
    K.block_media(
        blocks.ids.size,  # the work: one step per CSR entry
        blocks.indptr,
        blocks.ids,
        blocks.counts,
        np.asarray(blocks.shape, np.int64),
        np.asarray(blocks.volume_shape, np.int64),
        blocks.block,
        media,
        over,
        faint,
        sums,
    )
    levels_faint: list[np.ndarray] = [faint.reshape(blocks.shape)]
    levels_sums: list[np.ndarray] = [sums.reshape(blocks.shape + (5,))]
    for _ in range(MAX_CONTEXT_LEVEL):
        src_f, src_s = levels_faint[-1], levels_sums[-1]
        shape = tuple(-(-int(n) // 2) for n in src_f.shape)
        dst_f = np.empty(shape, np.uint8)
        dst_s = np.empty(shape + (5,), np.float32)
        K.halve_media(src_f.size, src_f, src_s, dst_f, dst_s)
        levels_faint.append(dst_f)
        levels_sums.append(dst_s)
    K.context_texels(
        blocks.uniform.size,
        blocks.uniform,
        levels_faint[0],
        levels_sums[0],
        levels_faint[1],
        levels_sums[1],
        levels_faint[2],
        levels_sums[2],
        tau,
        CONTEXT_STEPS,
        out,
    )
    return out


def block_visibility(blocks: BlockSegments, colors: np.ndarray) -> np.ndarray:
    """Per block: does any of its segments have a non-zero alpha under ``colors``?

    This is the transfer-function-aware occupancy: a block whose segments are all
    fully transparent (or that holds only background) is skipped like empty space.
    Cost: one pass over the CSR ids, stopping at a block's first visible segment (numba,
    parallel over blocks; 2M blocks of a dense 512^3 volume in a few milliseconds).

    Parameters
    ----------
    blocks : BlockSegments
        From :func:`block_segments`.
    colors : np.ndarray
        ``(m, 4)`` validated colour table, ``m`` above every id in ``blocks``.

    Returns
    -------
    np.ndarray
        ``(bz, by, bx)`` uint8: 255 where the block has a visible segment, else 0.
    """
    from ._textures_kernels import block_visibility as kernel

    vis = np.ascontiguousarray((colors[:, 3] > 0.0).view(np.uint8))
    out = np.empty(blocks.indptr.size - 1, np.uint8)
    kernel(blocks.ids.size, blocks.indptr, blocks.ids, vis, out)
    return out.reshape(blocks.shape)


#: largest run level of :func:`block_run_levels`: cubes of up to ``2**MAX_RUN_LEVEL`` blocks
MAX_RUN_LEVEL: int = 7

#: run-level byte of a block that is visible and holds several ids (sampled voxel by voxel)
MIXED: int = 255


def _pyramid_levels(value: np.ndarray, max_level: int, combine) -> np.ndarray:
    """Largest ``s`` per block whose aligned ``2**s``-block cube is "constant" (see callers).

    ``value`` is the level-0 state (0 = not constant); ``combine`` maps one level
    to the next (2x2x2 groups).  Levels are built bottom-up, then the result is
    expanded top-down one factor 2 at a time (about 1.2 full-size passes).
    """
    pyramid = [np.asarray(value) != 0]
    for _ in range(max_level):
        nxt = combine(pyramid[-1])
        if not nxt.any():
            break
        pyramid.append(nxt != 0)
    code = np.zeros(pyramid[-1].shape, np.uint8)
    code[pyramid[-1]] = len(pyramid) - 1
    for s in range(len(pyramid) - 2, -1, -1):
        fine = pyramid[s]
        zc, yc, xc = code.shape
        up = np.broadcast_to(code[:, None, :, None, :, None], (zc, 2, yc, 2, xc, 2)).reshape(2 * zc, 2 * yc, 2 * xc)
        up = up[: fine.shape[0], : fine.shape[1], : fine.shape[2]]
        code = np.where(up > 0, up, np.where(fine, np.uint8(s), np.uint8(0))).astype(np.uint8)
    return code


def _invisible_levels(inv: np.ndarray, max_level: int) -> np.ndarray:
    """``_pyramid_levels(inv, max_level, _all_invisible)`` with numba kernels (each colour
    edit that changes the visible blocks runs it: about 5 ms for the 2M blocks of 512^3)."""
    from ._textures_kernels import expand_levels, halve_all

    pyramid = [inv]
    for _ in range(max_level):
        nxt = np.empty(tuple(-(-d // 2) for d in pyramid[-1].shape), bool)
        halve_all(pyramid[-1].size, pyramid[-1], nxt)
        if not nxt.any():
            break
        pyramid.append(nxt)
    code = np.where(pyramid[-1], np.uint8(len(pyramid) - 1), np.uint8(0))
    for s in range(len(pyramid) - 2, -1, -1):
        out = np.empty(pyramid[s].shape, np.uint8)
        expand_levels(out.size, code, pyramid[s], np.uint8(s), out)
        code = out
    return code


def _halve(level: np.ndarray, pad: Any) -> np.ndarray:
    shp = tuple(-(-d // 2) * 2 for d in level.shape)
    if shp != level.shape:
        padded = np.full(shp, pad, level.dtype)
        padded[: level.shape[0], : level.shape[1], : level.shape[2]] = level
        level = padded
    return level.reshape(shp[0] // 2, 2, shp[1] // 2, 2, shp[2] // 2, 2)


def _all_invisible(level: np.ndarray) -> np.ndarray:
    # blocks beyond the grid count as invisible (no ray sample lies there)
    # numpy's stubs type ndarray.all(axis=...) as "bool | NDArray"; a 6D input gives a 3D array
    return _halve(level, True).all(axis=(1, 3, 5))  # type: ignore[return-value]


def _same_single_id(level: np.ndarray) -> np.ndarray:
    g = _halve(level, 0)
    lo = g.min(axis=(1, 3, 5))
    hi = g.max(axis=(1, 3, 5))
    return np.where(lo == hi, lo, 0)


def uniform_run_levels(uniform: np.ndarray, max_level: int = MAX_RUN_LEVEL) -> np.ndarray:
    """Per single-id block: the largest ``s`` whose aligned cube of ``2**s`` blocks all hold that one id.

    Geometry only (computed once per volume).  Blocks beyond the grid break a cube.

    Parameters
    ----------
    uniform : np.ndarray
        ``(bz, by, bx)`` uint32 single ids (0 = not a single-id block), from
        :func:`block_segments`.
    max_level : int
        Largest level considered.

    Returns
    -------
    np.ndarray
        ``(bz, by, bx)`` uint8 (0 for blocks that are not single-id).
    """
    return _pyramid_levels(np.asarray(uniform), max_level, _same_single_id)


def block_run_levels(
    visible: np.ndarray, uniform: np.ndarray, uniform_levels: np.ndarray, max_level: int = MAX_RUN_LEVEL
) -> np.ndarray:
    """Per block: how far a ray may take all its samples as one run of equal colour.

    A block is a run when it has no visible segment (its samples are transparent)
    or when it holds a single id (its samples share that id's colour).  Its byte
    is the level ``s`` of the largest aligned cube of ``2**s`` blocks around it
    that is of the same kind (all invisible, or all the same single id); other
    blocks (visible, several ids) get :data:`MIXED`.

    Parameters
    ----------
    visible : np.ndarray
        ``(bz, by, bx)``, non-zero where a segment of the block has alpha > 0.
    uniform : np.ndarray
        ``(bz, by, bx)`` single ids (0 = none).
    uniform_levels : np.ndarray
        :func:`uniform_run_levels` of ``uniform``.
    max_level : int
        Largest level considered (< 255).

    Returns
    -------
    np.ndarray
        ``(bz, by, bx)`` uint8.
    """
    inv = np.ascontiguousarray(np.asarray(visible) == 0)
    inv_levels = _invisible_levels(inv, max_level)
    # (np.where, not boolean-mask assignments: 4x faster on the 2M blocks of 512^3)
    out = np.where(np.asarray(uniform) != 0, np.asarray(uniform_levels, np.uint8), np.uint8(MIXED))
    return np.where(inv, inv_levels, out).astype(np.uint8, copy=False)


#: block runs pay when at least this share of blocks is empty or invisible (the rays of
#: neighbouring pixels skip them together) ...
SKIP_ON_SHARE: float = 0.05
#: ... and stay on until the share falls below this (hysteresis: an edit near the limit
#: does not recompile the shader each time)
SKIP_OFF_SHARE: float = 0.01
#: translucent: single-id runs pay in cubes of at least ``4 * 2**RUN_MIN_LEVEL`` voxels ...
RUN_MIN_LEVEL: int = 2
#: ... of segments at most this opaque per level-0 voxel, which a ray crosses before it
#: is opaque: ``(1 - 0.25)**16 = 0.01`` ...
RUN_MAX_ALPHA: float = 0.25
#: ... when such cubes hold at least this share of the blocks (off again below the second)
RUN_ON_SHARE: float = 1.0 / 3.0
RUN_OFF_SHARE: float = 0.25


def large_single_counts(uniform: np.ndarray, uniform_levels: np.ndarray, n_ids: int) -> tuple[np.ndarray, np.ndarray]:
    """Per dense id: how many of its single-id blocks lie in cubes of ``RUN_MIN_LEVEL`` or more.

    Geometry only (once per volume), for :func:`runs_pay`.

    Parameters
    ----------
    uniform, uniform_levels : np.ndarray
        ``(bz, by, bx)``: :func:`block_segments`' single ids and their
        :func:`uniform_run_levels`.
    n_ids : int
        Largest dense id.

    Returns
    -------
    ids, counts : np.ndarray
        The dense ids that have such blocks (sorted, int64) and how many each (int64).
    """
    big = np.asarray(uniform)[np.asarray(uniform_levels) >= RUN_MIN_LEVEL]
    counts = np.bincount(big.astype(np.intp, copy=False), minlength=n_ids + 1)[: n_ids + 1]
    counts[0] = 0
    ids = np.flatnonzero(counts)
    return ids, counts[ids]


def runs_pay(
    visible: np.ndarray,
    large_single: tuple[np.ndarray, np.ndarray],
    colors: np.ndarray,
    mode: str,
    voxel_thickness: float,
    now: bool,
) -> bool:
    """Should the shader march in block-wise runs (label_volume_march0.glsl) for these colours?

    The run code costs two more fetches per sample everywhere; it pays back only where
    whole groups of neighbouring rays take long runs together (a software rasteriser,
    and a GPU's warps, move at the pace of the slowest ray of a group). That is empty or
    invisible space, and, in translucent mode only, the interior of large single-id cubes
    of faint segments (a first hit stops at a visible segment's first sample anyway).
    Measured under llvmpipe at 800 x 800: on the real 512^3 connectomics cutout (59 % of
    its blocks single-id, 22 % in cubes of 16 voxels or more) runs made frames 15-40 %
    slower at every alpha tried (0.05 to its automatic colours); on 50 cells in 512^3
    (68 % in such cubes) 1.7x faster at alpha 0.1 and 2.1x at 0.02, 5-25 % slower with
    opaque colours.

    Parameters
    ----------
    visible : np.ndarray
        ``(bz, by, bx)`` :func:`block_visibility`.
    large_single : tuple of np.ndarray
        :func:`large_single_counts` (the table is read at those ids only: a colour edit
        of a million segments costs microseconds here).
    colors : np.ndarray
        ``(n_ids + 1, 4)`` colour table, alpha per reference thickness.
    mode : {"translucent", "first_hit"}
    voxel_thickness : float
        Reference thicknesses per level-0 voxel (the mean of the visual's ``length_scale``).
    now : bool
        Whether runs are on now (for the hysteresis).

    Returns
    -------
    bool
    """
    n = max(int(np.size(visible)), 1)
    skip = np.count_nonzero(np.asarray(visible) == 0) / n
    if skip >= (SKIP_OFF_SHARE if now else SKIP_ON_SHARE):
        return True
    if mode != "translucent":
        return False
    ids, counts = large_single
    table = np.asarray(colors)
    keep = ids < table.shape[0]
    alpha = table[ids[keep], 3].astype(np.float64)
    # at most RUN_MAX_ALPHA per voxel: 1 - (1 - a)^t <= RUN_MAX_ALPHA
    limit = 1.0 - (1.0 - RUN_MAX_ALPHA) ** (1.0 / float(voxel_thickness))
    faint = (alpha > 0.0) & (alpha <= limit)
    share = float(counts[keep][faint].sum()) / n
    return share >= (RUN_OFF_SHARE if now else RUN_ON_SHARE)


#: longest invisible column run (in blocks) stored per direction (4 bits)
MAX_COLUMN_RUN: int = 15


def invisible_column_runs(visible: np.ndarray, cap: int = MAX_COLUMN_RUN) -> np.ndarray:
    """Per invisible block: how many further invisible blocks follow it along each axis direction.

    Lets a ray that is close to an axis jump over a long straight column of
    invisible blocks, which aligned cubes (:func:`block_run_levels`) cut into
    pieces.  Blocks beyond the grid count as invisible; visible blocks get 0.

    Parameters
    ----------
    visible : np.ndarray
        ``(bz, by, bx)``, non-zero where the block is visible.
    cap : int
        Largest run stored (at most 15).

    Returns
    -------
    np.ndarray
        ``(bz, by, bx, 3)`` uint8; channel ``c`` is data axis ``c`` (x = last array
        axis): low nibble = run towards increasing, high nibble = towards
        decreasing coordinates, in blocks, capped at ``cap``.
    """
    from ._textures_kernels import invisible_column_runs as kernel

    vis = np.ascontiguousarray(np.asarray(visible) != 0)
    if not 0 <= cap <= MAX_COLUMN_RUN:
        raise ValueError(f"cap must be in 0..{MAX_COLUMN_RUN}, got {cap}")
    bz, by, bx = vis.shape
    out = np.zeros(vis.shape + (3,), np.uint8)
    kernel(3 * vis.size, vis.ravel(), bz, by, bx, int(cap), out.reshape(-1))
    return out
