"""Dense index volume and top-K label mixture pyramid (no GL).

The renderer cannot sample arbitrary label ids (any integer up to uint64) from a
texture, and a plain mip pyramid of labels (nearest / mode downsampling) drops
thin and small segments at coarse levels.  This module prepares two things:

* :func:`dense_index` maps the label ids of a volume to consecutive *dense ids*
  ``1..n`` (0 stays background) and keeps the sorted original ids, so a
  per-segment table of ``n`` rows (colour, opacity) indexes the volume directly.
  ``render._textures.pack_ids`` packs dense ids into two bytes (RG8, up to 65535 ids) or
  three (RGB8) for a texture.
* :func:`build_mixture_pyramid` builds, for every coarse level ``l >= 1``, the
  ``K`` most frequent non-background dense ids of each ``2^l x 2^l x 2^l``
  block of level-0 voxels together with their fractions of the block (a
  *label mixture*, after the Mixture Graph of Al-Thelaya et al., 2021).  The
  renderer blends the per-segment colours with these weights, so a one-voxel
  segment still contributes at every level.

Every level is computed from exact histograms of the level-0 blocks (not from
the truncated mixtures of the level below), so truncation errors never
accumulate across levels.

Conventions
-----------
* Arrays are ``(Z, Y, X)`` in C order.
* Coarse level ``l`` has ``factor = 2**l`` and shape ``ceil(S / factor)`` per
  axis.  Sizes that are not multiples of the factor are padded conceptually:
  border blocks cover fewer level-0 voxels, and their ``covered_voxels`` counts
  only voxels inside the volume.
* ``weights = round_half_up(255 * count / covered_voxels)`` as uint8.  Background
  (dense id 0) counts in ``covered_voxels`` but takes no slot, so
  ``1 - sum(weights) / 255`` is background plus truncated labels.  An occupied
  slot never has weight 0: fractions below ``1 / 510`` are stored as 1 so a
  present segment never vanishes.  Because each weight is rounded on its own
  (each is off by less than 1), ``sum(weights)`` can exceed 255 by at most
  ``K - 1``; treat ``max(0, 1 - sum / 255)`` as the remaining fraction.
* Slots are sorted by count, descending; equal counts are ordered by the
  smaller dense id first (= the smaller original label id, since dense ids
  follow the sorted label ids).  Unused slots hold id 0 and weight 0.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _validate as v
from .._numba import parallel_section
from ._limits import MAX_DENSE_ID

__all__ = [
    "MAX_DENSE_ID",
    "DenseLabels",
    "LabelMap",
    "MixtureLevel",
    "MixturePyramid",
    "build_mixture_pyramid",
    "color_table",
    "default_n_levels",
    "dense_index",
    "dense_level0",
    "map_labels",
    "mode_downsample",
    "stride_downsample",
]

logger = logging.getLogger(__name__)

#: the coarsest default level is at most this many voxels on its longest side
DEFAULT_COARSEST_SIDE: int = 16

#: bytes of a lazy volume's labels that :func:`dense_level0` reads at a time (one z-slab)
SLAB_BYTES: int = 1 << 28

# ---------------------------------------------------------------------------
# internal utilities
# ---------------------------------------------------------------------------


def _n_workers() -> int:
    import numba

    return max(1, int(numba.get_num_threads()))


def _index_dtype(n: int) -> np.dtype:
    return np.dtype(np.uint16) if n <= 0xFFFF else np.dtype(np.uint32)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _z_chunks(nz: int, n_chunks: int) -> list[tuple[int, int]]:
    n_chunks = max(1, min(nz, n_chunks))
    edges = [(i * nz) // n_chunks for i in range(n_chunks + 1)]
    return [(edges[i], edges[i + 1]) for i in range(n_chunks) if edges[i + 1] > edges[i]]


# ---------------------------------------------------------------------------
# dense index
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class DenseLabels:
    """A label volume re-indexed to consecutive dense ids.

    Attributes
    ----------
    index : np.ndarray
        ``(Z, Y, X)`` uint16 if ``n <= 65535`` else uint32; 0 is background and
        ``k >= 1`` stands for the label id ``ids[k - 1]``.  Stored as a read-only
        view (not a copy) of the array given.
    ids : np.ndarray
        ``(n,)`` uint64, the sorted unique non-zero label ids (exact, never
        passed through float).  Read-only.

    Notes
    -----
    For the GPU the dense index is packed into two bytes up to 65535 dense ids, else
    three (``render._textures.pack_ids``), exact up to ``2**24 - 1`` dense ids.
    """

    index: np.ndarray
    ids: np.ndarray

    def __post_init__(self) -> None:
        index = np.asarray(self.index)
        ids = np.asarray(self.ids)
        if index.ndim != 3:
            raise ValueError(f"index must be a 3D (Z, Y, X) array, got shape {index.shape}")
        if index.dtype not in (np.dtype(np.uint16), np.dtype(np.uint32)):
            raise ValueError(f"index must be uint16 or uint32, got {index.dtype}")
        if ids.ndim != 1 or ids.dtype != np.uint64:
            raise ValueError(f"ids must be a 1D uint64 array, got {ids.dtype} {ids.shape}")
        n = ids.shape[0]
        if index.dtype != _index_dtype(n):
            raise ValueError(f"index dtype must be {_index_dtype(n)} for {n} ids, got {index.dtype}")
        if n and (ids[0] == 0 or np.any(ids[1:] <= ids[:-1])):
            raise ValueError("ids must be sorted, unique and non-zero")
        if index.size and int(index.max()) > n:
            raise ValueError(f"index holds dense ids above len(ids) = {n}")
        if index.flags.writeable:
            index = index.view()
            index.setflags(write=False)
        if ids.flags.writeable:
            ids = ids.copy()
            ids.setflags(write=False)
        object.__setattr__(self, "index", index)
        object.__setattr__(self, "ids", ids)

    @property
    def n(self) -> int:
        """Number of non-background segments."""
        return int(self.ids.shape[0])

    def lookup(self, label_ids: np.ndarray) -> np.ndarray:
        """Map original label ids to dense ids, exactly.

        Parameters
        ----------
        label_ids : np.ndarray
            Any shape, any integer dtype (uint64 above ``2**53`` is exact).

        Returns
        -------
        np.ndarray
            Same shape, dtype of :attr:`index`: the dense id of each label, 0 for
            background, for negative values and for ids absent from the volume.
        """
        return _lookup(self.ids, label_ids)

    def labels(self, dense: np.ndarray) -> np.ndarray:
        """Map dense ids back to original label ids (uint64; 0 stays 0)."""
        d = np.asarray(dense)
        if not np.issubdtype(d.dtype, np.integer):
            raise ValueError(f"dense must have an integer dtype, got {d.dtype}")
        if d.size and (d.min() < 0 or d.max() > self.n):
            raise ValueError(f"dense ids must lie in [0, {self.n}]")
        table = np.concatenate([np.zeros(1, np.uint64), self.ids])
        return table[d]

    def color_table(self, segment_ids: np.ndarray, rgba: np.ndarray) -> np.ndarray:
        """``(n + 1, 4)`` float32 colour table over dense ids, for the renderer.

        Parameters
        ----------
        segment_ids : np.ndarray
            ``(m,)`` label ids (any integer dtype; ids absent from the volume are ignored,
            for repeated ids the later entry wins).
        rgba : np.ndarray
            ``(m, 4)`` colours in ``[0, 1]``.

        Returns
        -------
        np.ndarray
            Row 0 (background) and the rows of unlisted segments are transparent.

        Examples
        --------
        >>> dense = dense_index(np.array([[[0, 9, 4]]], np.uint8))
        >>> dense.color_table(np.array([9, 5]), np.array([[1, 0, 0, 1], [0, 1, 0, 1]]))
        array([[0., 0., 0., 0.],
               [0., 0., 0., 0.],
               [1., 0., 0., 1.]], dtype=float32)
        """
        return color_table(self.ids, segment_ids, rgba)


def _lookup(dense_ids: np.ndarray, label_ids: np.ndarray) -> np.ndarray:
    """:meth:`DenseLabels.lookup` for the sorted ids ``dense_ids`` alone."""
    n = int(dense_ids.shape[0])
    a = np.asarray(label_ids)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"label_ids must have an integer dtype, got {a.dtype}")
    dtype = _index_dtype(n)
    out = np.zeros(a.shape, dtype=dtype)
    if n == 0 or a.size == 0:
        return out
    if np.issubdtype(a.dtype, np.signedinteger):
        valid = a > 0
        u = np.where(valid, a, 0).astype(np.uint64)
    else:
        u = a.astype(np.uint64)
        valid = u != 0
    pos = np.searchsorted(dense_ids, u)
    pos_c = np.minimum(pos, n - 1)
    hit = valid & (dense_ids[pos_c] == u)
    out[hit] = (pos_c[hit] + 1).astype(dtype)
    return out


def color_table(dense_ids: np.ndarray, segment_ids: np.ndarray, rgba: np.ndarray) -> np.ndarray:
    """:meth:`DenseLabels.color_table` from the sorted label ids of the dense ids alone.

    Parameters
    ----------
    dense_ids : np.ndarray
        ``(n,)`` uint64 :attr:`DenseLabels.ids` (dense id ``k`` is ``dense_ids[k - 1]``).
    segment_ids, rgba : np.ndarray
        As :meth:`DenseLabels.color_table`.

    Returns
    -------
    np.ndarray
        ``(n + 1, 4)`` float32; row 0 and unlisted segments transparent.

    Examples
    --------
    >>> color_table(np.array([4, 9], np.uint64), np.array([9]), np.array([[1, 0, 0, 1]]))
    array([[0., 0., 0., 0.],
           [0., 0., 0., 0.],
           [1., 0., 0., 1.]], dtype=float32)
    """
    ids = np.asarray(segment_ids)
    col = np.asarray(rgba, dtype=np.float32)
    if col.shape != (ids.shape[0], 4) or ids.ndim != 1:
        raise ValueError(f"rgba must have shape (m, 4) for m = {ids.shape[0]} segment ids, got {col.shape}")
    table = np.zeros((int(dense_ids.shape[0]) + 1, 4), np.float32)
    if ids.dtype == np.uint64 and ids.shape == dense_ids.shape and np.array_equal(ids, dense_ids):
        table[1:] = col  # the volume's own ids in order (a result over every segment): no lookup
    elif ids.size:
        d = _lookup(dense_ids, ids)
        hit = d > 0
        table[d[hit]] = col[hit]
    table[0] = 0.0
    return table


def dense_index(labels: np.ndarray) -> DenseLabels:
    """Re-index a label volume to consecutive dense ids.

    Parameters
    ----------
    labels : np.ndarray
        ``(Z, Y, X)`` integer array (any integer dtype up to uint64, or bool); 0 is
        background; ids need not be consecutive.  Not modified.

    Returns
    -------
    DenseLabels
        ``index`` (uint16 when at most 65535 segments, else uint32) and the
        sorted unique non-zero ``ids`` as uint64.

    Raises
    ------
    ValueError
        If ``labels`` is not 3D, not integer, holds negative values, or has more
        than ``2**32 - 1`` segments.

    Notes
    -----
    Exact for every integer (no float conversion), and much faster than
    ``np.unique`` on the whole volume, which sorts every voxel (measured by
    ``benchmarks/bench_mixture.py``, results in ``benchmarks/results/bench_mixture.json``).  When the largest
    label is below ``max(2**16, labels.size / 4)``: a parallel presence table of the
    values, then a parallel table look-up ``lut[labels]``.  Otherwise (large or
    uint64 ids) two parallel passes over z-slabs: a hash set of the distinct
    values, probed only where the value changes along x, then a hash-map lookup
    per run of equal values.  Extra memory besides the output is at most about
    half the output (tables) in the first case, the hash tables in the second.
    """
    a = v.as_label_volume(labels, "labels")
    if a.size == 0:
        return DenseLabels(np.zeros(a.shape, np.uint16), np.zeros(0, np.uint64))
    if np.issubdtype(a.dtype, np.signedinteger):
        if int(a.min()) < 0:
            raise ValueError("labels must be non-negative (0 = background)")
        a = a.view(np.dtype(f"u{a.dtype.itemsize}"))  # same values; fewer compiled kernels
    if int(a.max()) < _lut_limit(a.size):
        return _dense_index_lut(a)
    return _dense_index_hash(a)


def dense_level0(
    labels: Any,
    factor: int = 1,
    *,
    slab_bytes: int = SLAB_BYTES,
    progress: Callable[[int, int], None] | None = None,
) -> DenseLabels:
    """Dense index of a label volume, ``factor``-reduced, reading a lazy volume slab by slab.

    The level 0 the renderer draws: :func:`dense_index` of ``labels``, after
    :func:`mode_downsample` by ``factor`` when ``factor > 1``. A lazy volume (a dask or
    zarr array, an HDF5 dataset: anything with ``shape``, ``dtype`` and slicing that is not
    an ndarray) is never read whole: z-slabs of at most ``slab_bytes`` of labels (a
    multiple of ``factor`` planes, of the z chunk size where that fits too) are read one
    at a time, reduced and re-indexed, and the slabs' dense ids are merged at the end.

    Parameters
    ----------
    labels : array_like
        ``(Z, Y, X)`` non-negative integer labels (0 = background), up to uint64.
        Not modified.
    factor : int
        Reduction factor (1: full resolution).
    slab_bytes : int
        Bytes of labels read at a time from a lazy volume (at least ``factor`` planes).
    progress : callable, optional
        ``progress(done, total)`` after each slab of a lazy volume; an exception it
        raises (a cancel) stops the work.

    Returns
    -------
    DenseLabels
        Equal to ``dense_index(mode_downsample(np.asarray(labels), factor))``.

    Notes
    -----
    Host memory for a lazy volume: one slab of labels, the slabs' own dense indices
    (2 or 4 bytes per reduced voxel) and the output (2 or 4 bytes per reduced voxel).

    Examples
    --------
    >>> import dask.array as da
    >>> vol = np.zeros((8, 4, 4), np.uint64)
    >>> vol[:5, :2] = 2**40
    >>> vol[3:, 2:] = 7
    >>> lazy = da.from_array(vol, chunks=(2, 4, 4))
    >>> d = dense_level0(lazy, 2, slab_bytes=64)  # 2 z-planes at a time
    >>> d.ids.tolist(), d.index[:, 0, 0].tolist()
    ([7, 1099511627776], [2, 2, 0, 0])
    >>> bool(np.array_equal(d.index, dense_index(mode_downsample(vol, 2)).index))
    True
    """
    f = v.as_int(factor, "factor", low=1)
    if isinstance(labels, np.ndarray) or not (hasattr(labels, "shape") and hasattr(labels, "dtype")):
        a = v.as_label_volume(labels, "labels")
        return dense_index(mode_downsample(a, f) if f > 1 else a)
    shape = tuple(int(s) for s in labels.shape)
    if len(shape) != 3:
        raise ValueError(f"labels must be 3D (Z, Y, X), got shape {shape}")
    if min(shape) == 0:
        return dense_index(np.zeros(tuple(-(-s // f) for s in shape), np.uint8))
    depth = _slab_depth(labels, shape, f, int(slab_bytes))
    starts = list(range(0, shape[0], depth))
    parts: list[DenseLabels] = []
    for i, z0 in enumerate(starts):
        block = v.as_label_volume(np.asarray(labels[z0 : z0 + depth]), "labels")
        parts.append(dense_index(mode_downsample(block, f) if f > 1 else block))
        del block
        if progress is not None:
            progress(i + 1, len(starts))
    return _merge_slabs(parts)


def _slab_depth(labels: Any, shape: tuple[int, ...], factor: int, slab_bytes: int) -> int:
    """z-planes per slab: a multiple of ``factor`` (and of the z chunk where it fits) within the bytes."""
    plane = max(1, shape[1] * shape[2] * np.dtype(labels.dtype).itemsize)
    depth = max(1, slab_bytes // (plane * factor)) * factor
    chunks = getattr(labels, "chunks", None)
    cz = chunks[0] if chunks else None
    cz = int(cz[0]) if isinstance(cz, tuple) and cz else cz  # dask: per-block sizes; zarr / h5py: one size
    if isinstance(cz, int) and cz > 0:
        step = math.lcm(cz, factor)
        if step <= depth:
            depth = depth // step * step
    return depth


def _merge_slabs(parts: list[DenseLabels]) -> DenseLabels:
    """One dense index from the slabs' own dense indices (stacked along z)."""
    ids = np.unique(np.concatenate([p.ids for p in parts]))
    n = int(ids.shape[0])
    _check_n(n)
    dtype = _index_dtype(n)
    shape = (sum(p.index.shape[0] for p in parts), *parts[0].index.shape[1:])
    out = np.empty(shape, dtype)
    from . import _mixture_kernels as K

    z = 0
    parts.reverse()
    while parts:  # popped so that each slab's index is freed once copied
        p = parts.pop()
        lut = np.zeros(p.n + 1, dtype)
        lut[1:] = np.searchsorted(ids, p.ids) + 1
        with parallel_section():
            K.apply_lut(p.index, lut, out[z : z + p.index.shape[0]])
        z += p.index.shape[0]
        del p
    return DenseLabels(out, ids)


def _lut_limit(size: int) -> int:
    """Largest label value + 1 for the look-up-table path (tables <= 0.25 byte/voxel each)."""
    return max(1 << 16, size // 4)


def _check_n(n: int) -> None:
    if n > 0xFFFFFFFF:
        raise ValueError(f"labels has {n} segments; at most 2**32 - 1 are supported")


def _dense_index_lut(a: np.ndarray) -> DenseLabels:
    """Small label values: presence table, then ``out = lut[labels]`` (both parallel)."""
    from . import _mixture_kernels as K

    hi = int(a.max())
    present = np.zeros((min(a.shape[0], _n_workers()), hi + 1), np.uint8)
    with parallel_section():
        K.presence(a, present)
    # numpy's stubs type ndarray.any(axis=...) as "bool | NDArray"; a 2D input gives a 1D array
    any_present: np.ndarray = present.any(axis=0)  # type: ignore[assignment]
    del present
    any_present[0] = False
    values = np.flatnonzero(any_present)
    n = int(values.shape[0])
    _check_n(n)
    dtype = _index_dtype(n)
    lut = np.zeros(hi + 1, dtype)
    lut[values] = np.arange(1, n + 1, dtype=dtype)
    out = np.empty(a.shape, dtype)
    with parallel_section():
        K.apply_lut(a, lut, out)
    return DenseLabels(out, values.astype(np.uint64))


def _dense_index_hash(a: np.ndarray) -> DenseLabels:
    """Any label values (uint64 included): hash set of values, then hash map per run."""
    from . import _mixture_kernels as K

    chunks = _z_chunks(a.shape[0], _n_workers())
    with ThreadPoolExecutor(max_workers=len(chunks)) as pool:
        parts = list(pool.map(lambda zz: K.unique_nonzero_slab(a, zz[0], zz[1]), chunks))
    if any(neg for _, neg in parts):
        raise ValueError("labels must be non-negative (0 = background)")
    ids = np.sort(np.concatenate([p for p, _ in parts]))  # np.unique is slow on many uint64 values
    if ids.shape[0] > 1:
        ids = ids[np.concatenate(([True], ids[1:] != ids[:-1]))]
    n = int(ids.shape[0])
    _check_n(n)
    out = np.empty(a.shape, dtype=_index_dtype(n))
    keys, vals = K.build_map(ids)
    with ThreadPoolExecutor(max_workers=len(chunks)) as pool:
        list(
            pool.map(lambda zz: K.map_values_slab(a, keys, vals, np.uint32(0), np.uint32(0), out, zz[0], zz[1]), chunks)
        )
    logger.debug("dense_index: %d segments in %s volume", n, a.shape)
    return DenseLabels(out, ids)


def keys_in_range(keys: np.ndarray, dtype: Any) -> np.ndarray:
    """``(k,)`` bool: which integer ``keys`` the integer ``dtype`` can hold (exact compares)."""
    k = np.asarray(keys)
    info = np.iinfo(np.dtype(dtype))
    if k.size == 0:
        return np.zeros(k.shape, bool)
    if k.dtype.kind == "u":
        return k.astype(np.uint64) <= np.uint64(info.max)
    ks = k.astype(np.int64)
    return (ks >= np.int64(max(info.min, -(2**63)))) & (ks <= np.int64(min(info.max, 2**63 - 1)))


def map_labels(labels: np.ndarray, keys: Any, values: Any, missing: Any) -> np.ndarray:
    """Map every voxel's label through a table of ``keys -> values`` (exact, parallel).

    The per-voxel form of a lookup that libraries often run through a Python or typed
    dictionary: napari's ``DirectLabelColormap`` maps a 512^3 volume of 2,523 labels to
    its texture values in 3.3-4.7 s that way, this in about 0.2 s on 2 cores
    (``benchmarks/bench_direct_texture.py``). Labels are compared as integers, never
    through float.

    Parameters
    ----------
    labels : np.ndarray
        Integer array of any shape (uint64 and negative values included). Not modified.
    keys : array_like
        ``(k,)`` distinct integers. Keys outside the range of ``labels.dtype`` never
        match and are ignored.
    values : array_like
        ``(k,)`` integers: the value of each key; its dtype is the output's.
    missing
        The value of every label that is not a key (0 included, unless 0 is a key).

    Returns
    -------
    np.ndarray
        ``labels.shape``, ``values.dtype``: ``values[i]`` where ``labels == keys[i]``,
        ``missing`` elsewhere.

    Raises
    ------
    ValueError
        ``labels`` not integer, ``keys`` / ``values`` of different lengths or not
        integer, a repeated key, or ``missing`` outside the range of ``values.dtype``.

    Examples
    --------
    >>> lab = np.array([[0, 70001], [5, 2**40]], np.uint64)
    >>> map_labels(lab, [70001, 2**40, 0], np.array([3, 4, 9], np.uint16), missing=1)
    array([[9, 3],
           [1, 4]], dtype=uint16)
    """
    a = _integer_labels(labels)
    return LabelMap(keys, values, missing, a.dtype)(a)


def _integer_labels(labels: Any) -> np.ndarray:
    """``labels`` as a native-order integer array (bool as uint8)."""
    a = np.asarray(labels)
    if a.dtype.kind not in "iub":
        raise ValueError(f"labels must be an integer array, got dtype {a.dtype}")
    if a.dtype.kind == "b":
        a = a.view(np.uint8)
    if not a.dtype.isnative:  # the kernel reads native integers
        a = a.astype(a.dtype.newbyteorder("="))
    return a


class LabelMap:
    """The table of :func:`map_labels`, built once for labels of one dtype, then applied
    to any number of arrays of that dtype (each call costs no more than its voxels).

    Parameters
    ----------
    keys, values, missing
        As in :func:`map_labels`.
    dtype
        The integer dtype of the labels it will map (byte order aside).

    Examples
    --------
    >>> m = LabelMap([70001, 5], np.array([2, 3], np.uint8), 0, np.uint32)
    >>> m(np.array([5, 6, 70001], np.uint32)), m(np.array([[70001]], np.uint32))
    (array([3, 0, 2], dtype=uint8), array([[2]], dtype=uint8))
    """

    def __init__(self, keys: Any, values: Any, missing: Any, dtype: Any) -> None:
        from . import _mixture_kernels as K

        dt = _integer_labels(np.zeros(0, dtype)).dtype
        k = np.asarray(keys)
        vals = np.asarray(values)
        if k.ndim != 1 or vals.ndim != 1 or k.shape != vals.shape:
            raise ValueError(f"keys and values must be (k,) arrays of one length, got {k.shape} and {vals.shape}")
        if (k.size and k.dtype.kind not in "iu") or vals.dtype.kind not in "iu":
            raise ValueError(f"keys and values must be integers, got {k.dtype} and {vals.dtype}")
        info = np.iinfo(vals.dtype)
        if not info.min <= int(missing) <= info.max:
            raise ValueError(f"missing={missing!r} is outside the range of the values' dtype {vals.dtype}")
        # the keys as the labels' own integers (those out of range never match), then both
        # viewed as unsigned of the labels' width and widened to uint64 the same way
        inside = keys_in_range(k, dt)
        kept = k[inside].astype(dt)
        if np.unique(kept).size != kept.size:
            raise ValueError("keys must be distinct")
        self.dtype = dt
        self._unsigned = np.dtype(f"u{dt.itemsize}")
        key64 = kept.view(self._unsigned).astype(np.uint64)
        kv = vals[inside]
        self._out = vals.dtype
        self._missing = vals.dtype.type(missing)
        self._zero = kv[key64 == 0][0] if (key64 == 0).any() else self._missing
        nonzero = key64 != 0
        self._keys, self._vals = K.build_value_map(key64[nonzero], np.ascontiguousarray(kv[nonzero]))

    def __call__(self, labels: np.ndarray) -> np.ndarray:
        """``labels`` (any shape, of this map's dtype) mapped; a new array of the values' dtype."""
        from . import _mixture_kernels as K

        a = _integer_labels(labels)
        if a.dtype != self.dtype:
            raise ValueError(f"this map is for {self.dtype} labels, got {a.dtype}")
        if a.size == 0:
            return np.empty(a.shape, self._out)
        view = a.view(self._unsigned)
        if view.ndim == 3:
            v3 = view
        elif view.ndim == 2:
            v3 = view[:, None, :]
        else:
            v3 = view.reshape(-1, 1, view.shape[-1] if view.ndim else 1)
        out = np.empty(v3.shape, self._out)
        keys, vals, zero, missing = self._keys, self._vals, self._zero, self._missing
        chunks = _z_chunks(v3.shape[0], _n_workers() if out.size >= 1 << 16 else 1)
        if len(chunks) == 1:
            K.map_values_slab(v3, keys, vals, zero, missing, out, 0, v3.shape[0])
        else:
            with ThreadPoolExecutor(max_workers=len(chunks)) as pool:
                list(pool.map(lambda zz: K.map_values_slab(v3, keys, vals, zero, missing, out, *zz), chunks))
        return out.reshape(a.shape)


# ---------------------------------------------------------------------------
# GPU packing
# ---------------------------------------------------------------------------


# ---------------------------------------------------------------------------
# mixture pyramid
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class MixtureLevel:
    """One coarse level of the mixture pyramid.

    Attributes
    ----------
    ids : np.ndarray
        ``(z, y, x, K)`` dense ids (dtype of the dense index), 0 = empty slot.
        Slots are sorted by count descending, ties by smaller dense id.
    weights : np.ndarray
        ``(z, y, x, K)`` uint8, ``round_half_up(255 * count / covered_voxels)``,
        at least 1 for an occupied slot, 0 for an empty slot.
    factor : int
        ``2**level``: each voxel covers ``factor**3`` level-0 voxels; border voxels
        cover fewer, and ``covered_voxels`` counts only level-0 voxels inside the
        volume (see :meth:`covered_voxels`).
    """

    ids: np.ndarray
    weights: np.ndarray
    factor: int

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(z, y, x)`` shape of the level."""
        return tuple(int(s) for s in self.ids.shape[:3])  # type: ignore[return-value]

    @property
    def nbytes(self) -> int:
        """Bytes of ``ids`` plus ``weights``."""
        return int(self.ids.nbytes + self.weights.nbytes)

    def covered_voxels(self, level0_shape: tuple[int, int, int]) -> np.ndarray:
        """``(z, y, x)`` int64: level-0 voxels inside the volume per coarse voxel."""
        f = self.factor
        per_axis = []
        for n, s in zip(level0_shape, self.shape):
            starts = np.arange(s, dtype=np.int64) * f
            per_axis.append(np.minimum(starts + f, n) - starts)
        return per_axis[0][:, None, None] * per_axis[1][None, :, None] * per_axis[2][None, None, :]


@dataclass(frozen=True)
class MixturePyramid:
    """Dense index volume plus its label-mixture mip levels.

    Attributes
    ----------
    dense : DenseLabels
        Level 0 (``dense.index``) and the original label ids.
    levels : list of MixtureLevel
        ``levels[0]`` is level 1 (factor 2), ``levels[i]`` has factor ``2**(i+1)``.
    k : int
        Slots per coarse voxel.
    """

    dense: DenseLabels
    levels: list[MixtureLevel]
    k: int

    @property
    def n_levels(self) -> int:
        """Number of levels including level 0."""
        return len(self.levels) + 1

    @property
    def nbytes(self) -> int:
        """Bytes of the dense index plus all coarse levels."""
        return int(self.dense.index.nbytes + sum(lv.nbytes for lv in self.levels))


def default_n_levels(shape: tuple[int, ...], coarsest_side: int = DEFAULT_COARSEST_SIDE) -> int:
    """Default number of levels (including level 0) for a volume ``shape``.

    The smallest ``L >= 0`` with ``ceil(max(shape) / 2**L) <= coarsest_side``,
    plus one: e.g. 512^3 -> 6 levels (coarsest 16^3), 100^3 -> 4 (13^3), 16^3 -> 1.
    """
    side = max(int(s) for s in shape) if len(shape) else 1
    levels = 0
    while -(-side // (1 << levels)) > coarsest_side:
        levels += 1
    return levels + 1


def _max_levels(shape: tuple[int, ...]) -> int:
    """Levels (including 0) until the coarsest level is one voxel."""
    side = max([1] + [int(s) for s in shape])
    return math.ceil(math.log2(side)) + 1


def _block_reduce(index: np.ndarray, f: int, k: int, n_ids: int, skip_zero: bool, with_weights: bool):
    from . import _mixture_kernels as K

    cshape = tuple(-(-s // f) for s in index.shape)
    out_ids = np.zeros(cshape + (k,), index.dtype)
    out_w = np.zeros(cshape + (k,) if with_weights else (0, 0, 0, 0), np.uint8)
    if index.size:
        n_chunks = max(1, min(cshape[0], 4 * _n_workers()))
        with parallel_section():
            K.mixture_level(index, f, k, n_ids, skip_zero, out_ids, out_w, n_chunks)
    return out_ids, out_w


def build_mixture_pyramid(
    labels_or_dense: np.ndarray | DenseLabels,
    n_levels: int | None = None,
    k: int = 4,
) -> MixturePyramid:
    """Build the top-``k`` label mixture mip pyramid of a label volume.

    Parameters
    ----------
    labels_or_dense : np.ndarray or DenseLabels
        ``(Z, Y, X)`` label volume (any integer dtype, 0 = background) or its
        :func:`dense_index`.  Not modified.
    n_levels : int, optional
        Number of levels including level 0 (``>= 1``; at most the level where the
        volume is one voxel, ``ceil(log2(max side)) + 1``).  Default
        :func:`default_n_levels`: until the coarsest level is at most 16 voxels on
        its longest side.
    k : int
        Slots per coarse voxel, 1..16.  Default 4 (``benchmarks/bench_mixture.py``
        measures the fraction of coarse voxels where more than ``k`` labels meet
        and the weight the ``k`` slots drop; results in
        ``benchmarks/results/bench_mixture.json``).

    Returns
    -------
    MixturePyramid
        ``levels[i]`` is level ``i + 1`` with factor ``2**(i + 1)``; ids and
        weights are ``(ceil(Z/f), ceil(Y/f), ceil(X/f), k)``.

    Notes
    -----
    Every level is computed directly from exact histograms of its level-0 blocks
    (numba, parallel over coarse z-slabs; one pass over level 0 per level, with a
    scratch count array of ``n + 1`` int64 per chunk), so a coarse mixture is
    exact whenever at most ``k`` labels meet in its block and otherwise is the
    top ``k`` of the exact block histogram.  Extra memory is the output (about
    ``3k/7`` bytes per level-0 voxel with uint16 ids, ``5k/7`` with uint32: 0.86 x
    the uint16 index for ``k = 4``) plus the small scratch arrays.
    """
    k = v.as_int(k, "k", 1, 16)
    if isinstance(labels_or_dense, DenseLabels):
        dense = labels_or_dense
        shape = dense.index.shape
    else:  # the cheap checks before the dense index is computed
        dense = None
        shape = v.as_label_volume(labels_or_dense, "labels_or_dense").shape
    levels_given = v.as_optional_int(n_levels, f"n_levels for shape {shape}", 1, _max_levels(shape))
    n_levels = default_n_levels(shape) if levels_given is None else levels_given
    if dense is None:
        assert not isinstance(labels_or_dense, DenseLabels)  # dense is None only for a label volume
        dense = dense_index(labels_or_dense)
    levels: list[MixtureLevel] = []
    for level in range(1, n_levels):
        ids, w = _block_reduce(dense.index, 1 << level, k, dense.n, True, True)
        levels.append(MixtureLevel(_readonly(ids), _readonly(w), 1 << level))
    return MixturePyramid(dense, levels, k)


# ---------------------------------------------------------------------------
# baselines
# ---------------------------------------------------------------------------


def mode_downsample(index: np.ndarray, factor: int) -> np.ndarray:
    """Most frequent label (background included) of each ``factor^3`` block.

    The baseline the mixture pyramid beats: thin and minority segments vanish.

    Parameters
    ----------
    index : np.ndarray
        ``(Z, Y, X)`` non-negative integer labels (dense ids or any label ids).
    factor : int
        Block edge in voxels (any positive integer); border blocks cover fewer voxels.

    Returns
    -------
    np.ndarray
        ``(ceil(Z/f), ceil(Y/f), ceil(X/f))``, dtype of ``index``.  Ties go to the
        smallest label (so background wins a tie).
    """
    a = v.as_label_volume(index, "index")
    f = v.as_int(factor, "factor", low=1)
    if a.dtype in (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.uint32)) and (
        a.size == 0 or int(a.max()) <= max(1 << 16, a.size)
    ):  # small values: count directly (scratch of max + 1 per chunk), else re-index first
        n_ids = int(a.max()) if a.size else 0
        ids, _ = _block_reduce(a, f, 1, n_ids, False, False)
        return ids[..., 0]
    d = dense_index(a)
    ids, _ = _block_reduce(d.index, f, 1, d.n, False, False)
    return d.labels(ids[..., 0]).astype(a.dtype)


def stride_downsample(index: np.ndarray, factor: int) -> np.ndarray:
    """Nearest (strided) downsampling: ``index[::f, ::f, ::f]`` as a new array.

    Parameters
    ----------
    index : np.ndarray
        ``(Z, Y, X)`` integer labels.
    factor : int
        Positive integer step.

    Returns
    -------
    np.ndarray
        ``(ceil(Z/f), ceil(Y/f), ceil(X/f))`` copy, dtype of ``index``.
    """
    a = v.as_label_volume(index, "index")
    f = v.as_int(factor, "factor", low=1)
    return np.ascontiguousarray(a[::f, ::f, ::f])
