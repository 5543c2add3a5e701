"""Per-segment attributes measured from a label volume in one pass over the voxels.

The measurement is split in two stages so that a chunked (e.g. dask) version is a thin
layer on top:

1. :meth:`SegmentMoments.from_chunk` makes one pass over the voxels of a chunk with a
   numba kernel and accumulates, per segment id, raw sums that *merge exactly*: voxel
   count, sums of voxel indices and of their products (int64, exact), bounding box,
   boundary crossings in the 13 lattice directions (int64, exact) and, with an intensity
   image, shifted sums / sums of squares / min / max of the intensities (float64).
2. :meth:`SegmentMoments.merge` combines two accumulators (union of ids) and
   :meth:`SegmentMoments.to_dataframe` turns the sums into the attribute table.

:func:`measure_segments` measures a whole volume as a fixed set of z slabs (each a chunk
with its halo, measured in worker threads; the kernels release the GIL) merged in a fixed
order.

Coordinates: voxel ``(z, y, x)`` of the volume has its centre at physical position
``(z * sz, y * sy, x * sx)``; every voxel is treated as a solid box of size
``(sz, sy, sx)`` centred there, so a segment is the union of its voxel boxes.

Surface area estimator
----------------------
Cauchy-Crofton formula on the 26-neighbourhood (13 line directions). For a surface ``S``
and a unit direction ``u``, the number of crossings of ``S`` by all lines parallel to ``u``
(per unit area of the orthogonal plane) is ``integral_S |n . u| dA``, whose mean over
isotropic directions is ``A / 2``. Digitally, lattice lines along the lattice vector
``d`` (physical vector ``d * spacing``) have an areal density ``|d * spacing| / v`` (``v``
the voxel volume), and a crossing is a neighbour pair ``(p, p + d)`` with exactly one
voxel in the segment. Hence::

    A = 2 * sum_d  w_d * c_d * v / |d * spacing|

where ``c_d`` counts the crossings of the segment's boundary along direction ``d`` and
``w_d`` is the fraction of the unit sphere closer to ``+-d * spacing / |d * spacing|``
than to any other of the 26 neighbour directions (exact spherical Voronoi areas, so the
weights adapt to anisotropic voxels). Neighbours outside the volume count as outside the
segment (the volume boundary is surface); faces shared with other segments count.

Measured error against ``4 pi r^2`` on digital balls (voxel centres within ``r`` of a
random sub-voxel centre; 6 balls each): r = 4: mean -0.8 % (range -2.6 .. +0.9 %);
r = 8: -0.4 % (-0.7 .. -0.1 %); r = 12: -0.2 % (-0.6 .. +0.2 %); r = 20: -0.04 %
(-0.1 .. +0.03 %). A ball of radius 12 centred on a voxel: -1.7 % (its voxel count is
itself 1.2 % below ``4/3 pi r^3``). A physical ball of radius 12 on voxels of
``(2, 1, 0.5)``: -1.3 %. Known biases: large flat faces get -7.3 % (axis-aligned) to
+2.3 % depending on their orientation (cubes of side 20 / 60 / 120: -10.0 / -8.2 /
-7.8 %); on voxels of ``(2, 1, 0.5)`` flat faces get -20 % to +12 %. Tiny segments are
under-estimated (a single voxel gets 3.0 instead of 6, hence sphericity 1.61). Tested in
``tests/test_measure.py``.

Chunks
------
A chunk is a block of the volume plus, where the volume continues, a halo of one voxel on
each side; ``core`` says which part of the block the chunk owns. Every attribute sums over
the core voxels only; the halo is read only to decide whether a core voxel's neighbours
belong to the same segment, and each voxel adds crossings to its own segment only, so
the crossings of a face between two chunks are counted once from each side and merging
chunks gives exactly the one-chunk integers. A block without halo on a side is treated
as if the volume ended there (surface is counted on that face).
"""

from __future__ import annotations

import itertools
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np
import pandas as pd

from .. import _validate as v

__all__ = ["GEOMETRY_COLUMNS", "INTENSITY_COLUMNS", "SegmentMoments", "is_lazy", "measure_segments"]

logger = logging.getLogger(__name__)

GEOMETRY_COLUMNS: tuple[str, ...] = (
    "label",
    "voxel_count",
    "volume",
    "centroid_z",
    "centroid_y",
    "centroid_x",
    "extent_z",
    "extent_y",
    "extent_x",
    "length",
    "diameter",
    "orientation_z",
    "orientation_y",
    "orientation_x",
    "elongation",
    "flatness",
    "surface_area",
    "sphericity",
)
INTENSITY_COLUMNS: tuple[str, ...] = (
    "intensity_mean",
    "intensity_std",
    "intensity_min",
    "intensity_max",
)

# 26 neighbour offsets (dz, dy, dx) and, for each, the index 0..12 of its line direction
# (d and -d share a direction). The 13 directions are the offsets that are
# lexicographically positive.
_OFFSETS = np.array(
    [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)],
    dtype=np.int64,
)
_DIRECTIONS = np.array([o for o in _OFFSETS if tuple(o) > (0, 0, 0)], dtype=np.int64)


def _direction_index() -> np.ndarray:
    index = np.empty(len(_OFFSETS), dtype=np.int64)
    for i, o in enumerate(_OFFSETS):
        d = o if tuple(o) > (0, 0, 0) else -o
        index[i] = int(np.flatnonzero((d == _DIRECTIONS).all(axis=1))[0])
    return index


_OFFSET_DIRECTION = _direction_index()
# the same indexed by (dz + 1) * 9 + (dy + 1) * 3 + (dx + 1); -1 for the centre
_DIR27 = np.full(27, -1, dtype=np.int64)
_DIR27[(_OFFSETS[:, 0] + 1) * 9 + (_OFFSETS[:, 1] + 1) * 3 + (_OFFSETS[:, 2] + 1)] = _OFFSET_DIRECTION
N_DIRECTIONS = len(_DIRECTIONS)  # 13

# ids below this always use direct (id-indexed) accumulator rows
_DIRECT_MIN_ROWS = 1 << 16

# z slabs of measure_segments: at least _MIN_SLAB slices each, at most _MAX_SLABS
_MIN_SLAB = 32
_MAX_SLABS = 8

# The largest value a per-segment second-moment sum may reach (int64 safety margin).
_SUM_LIMIT = 2.0**62

# Largest ratio of the largest to the smallest spacing entry: beyond it the 26 neighbour
# directions of the surface estimator are too close for the spherical Voronoi weights.
_MAX_ANISOTROPY = 1e6
# to_dataframe computes with the spacing divided by a power of two when its largest
# entry is outside [2**-_SCALE_FREE, 2**_SCALE_FREE] (exact, so only the range changes)
_SCALE_FREE = 20
# the columns that scale with the spacing, and their physical dimension
_LENGTH_COLUMNS = ("centroid_z", "centroid_y", "centroid_x", "extent_z", "extent_y", "extent_x", "length", "diameter")


# --------------------------------------------------------------------------- utilities


@lru_cache(maxsize=64)
def _crofton_factors(spacing: tuple[float, float, float]) -> np.ndarray:
    """Per-direction factors ``2 * w_d * v / |d * spacing|`` of the surface estimator.

    Returns
    -------
    numpy.ndarray, shape (13,)
        Multiply by the crossing counts of the 13 directions and sum to get the area in
        physical units squared.
    """
    from scipy.spatial import SphericalVoronoi

    s = np.asarray(spacing, dtype=np.float64)
    vectors = _OFFSETS * s  # (26, 3) physical neighbour vectors
    norms = np.linalg.norm(vectors, axis=1)
    units = vectors / norms[:, None]
    # directions closer than 1e-9 radians are only refused (as duplicates) for spacing
    # more anisotropic than _MAX_ANISOTROPY, which the public functions reject first
    areas = SphericalVoronoi(units, threshold=1e-9).calculate_areas()  # sums to 4 pi
    weights = np.zeros(N_DIRECTIONS)
    np.add.at(weights, _OFFSET_DIRECTION, areas / (4.0 * np.pi))
    dir_norms = np.linalg.norm(_DIRECTIONS * s, axis=1)
    return 2.0 * weights * float(np.prod(s)) / dir_norms


def _spacing_zyx(spacing: Sequence[float] | None, ndim: int) -> tuple[float, float, float]:
    """``spacing`` (one entry per axis of the labels) as ``(sz, sy, sx)``; 1 along z in 2D."""
    if spacing is None:
        return (1.0, 1.0, 1.0)
    s = v.as_positive_triple(spacing, "spacing", n=ndim)
    return (1.0, s[0], s[1]) if ndim == 2 else (s[0], s[1], s[2])


def _check_image(image, shape: tuple[int, ...]) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype.kind not in "biuf":
        raise ValueError(f"image must have a real numeric dtype, got {image.dtype}")
    if image.shape != tuple(shape):
        raise ValueError(f"image shape {image.shape} does not match labels shape {tuple(shape)}")
    if image.dtype.kind == "b":
        image = image.view(np.uint8)
    if image.dtype.kind == "f" and image.dtype.itemsize not in (4, 8):
        image = image.astype(np.float64)  # float16 / longdouble: numba reads 32/64-bit floats
    elif not image.dtype.isnative:
        image = image.astype(image.dtype.newbyteorder("="))
    return image


def _check_core(core, shape: tuple[int, int, int]) -> tuple[int, int, int, int, int, int]:
    if core is None:
        return (0, shape[0], 0, shape[1], 0, shape[2])
    if len(core) != 3:
        raise ValueError(f"core must be 3 slices (z, y, x), got {core!r}")
    bounds: list[int] = []
    for sl, n in zip(core, shape):
        if not isinstance(sl, slice) or sl.step not in (None, 1):
            raise ValueError(f"core must be 3 slices with step 1, got {core!r}")
        start, stop, _ = sl.indices(n)
        if stop < start:
            stop = start
        bounds += [start, stop]
    return tuple(bounds)  # type: ignore[return-value]


def _read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (no copy)."""
    view = a.view(np.ndarray)
    view.setflags(write=False)
    return view


def _empty_frame(dtype: np.dtype, with_image: bool) -> pd.DataFrame:
    columns = list(GEOMETRY_COLUMNS) + (list(INTENSITY_COLUMNS) if with_image else [])
    data = {c: np.empty(0, dtype=np.float64) for c in columns}
    data["label"] = np.empty(0, dtype=dtype)
    data["voxel_count"] = np.empty(0, dtype=np.int64)
    return pd.DataFrame(data, columns=columns)


# --------------------------------------------------------------------------- public


@dataclass(frozen=True, eq=False)
class SegmentMoments:
    """Mergeable raw per-segment sums of one or more chunks of a label volume.

    All arrays have one row per segment id, in the order of ``ids`` (sorted ascending).
    Coordinates are global voxel indices ``(z, y, x)``; sums of them are exact int64.

    Attributes
    ----------
    ids : numpy.ndarray, shape (n,)
        Segment ids, sorted, in the volume's integer dtype (0 never appears).
    spacing : tuple of float
        Physical voxel size ``(sz, sy, sx)``.
    count : numpy.ndarray of int64, shape (n,)
        Voxel counts.
    sum1 : numpy.ndarray of int64, shape (n, 3)
        Sums of ``z, y, x`` voxel indices.
    sum2 : numpy.ndarray of int64, shape (n, 6)
        Sums of ``zz, yy, xx, zy, zx, yx``.
    bbox_min, bbox_max : numpy.ndarray of int64, shape (n, 3)
        Inclusive bounding box in voxel indices.
    crossings : numpy.ndarray of int64, shape (n, 13)
        Boundary crossings per lattice direction (see the module docstring).
    intensity_ref : numpy.ndarray of float64, shape (n,) or None
        Per-segment shift ``r`` of the intensity sums (a value of the segment).
    intensity_sum, intensity_sumsq : numpy.ndarray of float64, shape (n,) or None
        ``sum(I - r)`` and ``sum((I - r)^2)``.
    intensity_min, intensity_max : numpy.ndarray of float64, shape (n,) or None
        Intensity extremes.
    """

    ids: np.ndarray
    spacing: tuple[float, float, float]
    count: np.ndarray
    sum1: np.ndarray
    sum2: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    crossings: np.ndarray
    intensity_ref: np.ndarray | None = None
    intensity_sum: np.ndarray | None = None
    intensity_sumsq: np.ndarray | None = None
    intensity_min: np.ndarray | None = None
    intensity_max: np.ndarray | None = None

    @property
    def n_segments(self) -> int:
        """Number of segments (rows)."""
        return int(self.ids.shape[0])

    @property
    def has_image(self) -> bool:
        """Whether intensity sums are present."""
        return self.intensity_sum is not None

    def _intensity(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(ref, sum, sumsq, min, max)`` intensity arrays; only for moments with an image."""
        ref, isum, isumsq = self.intensity_ref, self.intensity_sum, self.intensity_sumsq
        imin, imax = self.intensity_min, self.intensity_max
        if ref is None or isum is None or isumsq is None or imin is None or imax is None:
            raise ValueError("these moments have no (or incomplete) intensity arrays")
        return ref, isum, isumsq, imin, imax

    # ------------------------------------------------------------------ build
    @classmethod
    def from_chunk(
        cls,
        labels: np.ndarray,
        image: np.ndarray | None = None,
        *,
        offset: Sequence[int] = (0, 0, 0),
        spacing: Sequence[float] | None = None,
        core: tuple[slice, slice, slice] | None = None,
    ) -> SegmentMoments:
        """Accumulate the sums of one chunk in a single pass over its voxels.

        Parameters
        ----------
        labels : numpy.ndarray, shape (nz, ny, nx) or (ny, nx), integer dtype
            The block: the chunk's core plus, on each side where the volume continues, a
            one-voxel halo. 0 is background. Any integer dtype up to uint64 (ids are
            never converted to float); bool is read as 0/1.
        image : numpy.ndarray, same shape as ``labels``, real dtype, optional
            Intensity image.
        offset : sequence of 3 int
            Global voxel index of ``labels[0, 0, 0]`` in the volume (non-negative).
        spacing : sequence of float, optional
            Physical voxel size ``(sz, sy, sx)`` (``(sy, sx)`` for 2D); default ones.
        core : tuple of 3 slices, optional
            The part of ``labels`` this chunk owns (default: all of it). Voxels outside
            ``core`` are halo, read only for neighbour tests.

        Returns
        -------
        SegmentMoments
            One row per id present in the core.

        Raises
        ------
        ValueError
            For a non-integer ``labels``, an ``image`` of another shape or a non-real
            dtype, bad ``spacing``/``offset``/``core`` (a spacing whose largest entry
            exceeds 1e6 times its smallest is refused), or a chunk whose second-moment
            sums could overflow int64 (global coordinate ``c`` and ``m`` core voxels
            with ``c^2 m >= 2^62``).

        Examples
        --------
        Two chunks of 4 slices each, given with their one-slice halo, merge to the
        one-chunk result:

        >>> vol = np.zeros((8, 4, 4), np.uint8)
        >>> vol[2:6, 1:3, 1:3] = 1
        >>> every = (slice(None), slice(None))
        >>> a = SegmentMoments.from_chunk(vol[0:5], core=(slice(0, 4), *every))
        >>> b = SegmentMoments.from_chunk(vol[3:8], offset=(3, 0, 0), core=(slice(1, 5), *every))
        >>> whole = SegmentMoments.from_chunk(vol)
        >>> bool((a.merge(b).crossings == whole.crossings).all())
        True
        """
        labels = v.as_label_volume(labels, "labels", ndims=(2, 3))
        ndim = labels.ndim
        if spacing is not None and not all(v.is_number(x) for x in np.asarray(spacing, dtype=object).reshape(-1)):
            raise ValueError(f"spacing entries must be numbers (not strings or booleans), got {spacing!r}")
        sp = _spacing_zyx(spacing, ndim)
        if max(sp) > _MAX_ANISOTROPY * min(sp):
            raise ValueError(
                f"spacing {spacing!r} is too anisotropic: its largest entry is {max(sp) / min(sp):.10g} times the "
                f"smallest (at most {_MAX_ANISOTROPY:.0e}; for 2D labels the slab is 1 unit thick)"
            )
        if image is not None:
            image = _check_image(image, labels.shape)
        if ndim == 2:
            labels = labels[None]
            if image is not None:
                image = image[None]
        try:
            off = [int(o) for o in offset]
        except (TypeError, ValueError):
            raise ValueError(f"offset must be {ndim} non-negative integers, got {offset!r}") from None
        if len(off) == 2 and ndim == 2:
            off = [0] + off
        if len(off) != 3 or min(off) < 0:
            raise ValueError(f"offset must be {ndim} non-negative integers, got {offset!r}")
        if core is not None and ndim == 2:
            core = (slice(None),) + tuple(core)  # type: ignore[assignment]
        z0, z1, y0, y1, x0, x1 = _check_core(core, labels.shape)

        from . import _measure_kernels as K

        dtype = labels.dtype
        n_core = (z1 - z0) * (y1 - y0) * (x1 - x0)
        if n_core == 0:
            return cls._empty(dtype, sp, image is not None)
        max_coord = float(max(off[0] + z1, off[1] + y1, off[2] + x1))
        if max_coord * max_coord * n_core >= _SUM_LIMIT:
            raise ValueError(
                "labels chunk too large for exact int64 moment sums "
                f"(max coordinate {max_coord:.0f}, {n_core} voxels); split it into chunks"
            )

        # read-only views: numba compiles read-only and writable arrays separately, so one
        # kind for every input (memmaps, read-only arrays) is one compilation per dtype
        lab = _read_only(np.ascontiguousarray(labels))
        core_view = lab[z0:z1, y0:y1, x0:x1]
        # ids < ~max(65536, voxels / 256): accumulate straight into rows indexed by the
        # id (no pass to find the ids); otherwise find the ids first (sorted runs)
        direct = False
        if dtype.kind == "u" and dtype.itemsize == 1:
            top = 255  # no pass needed
            direct = True
        elif dtype.kind == "u" or int(core_view.min()) >= 0:
            top = int(core_view.max())
            direct = top < max(_DIRECT_MIN_ROWS, n_core // 256)
        logger.debug("chunk of %d voxels: %s accumulator rows", n_core, "id-indexed" if direct else "sorted-id")
        if direct:
            ids = np.empty(0, dtype)
            n = top + 1
        else:
            ids = np.unique(K.run_values(lab, z0, z1, y0, y1, x0, x1))
            n = ids.shape[0]
            if n == 0:
                return cls._empty(dtype, sp, image is not None)

        count = np.zeros(n, np.int64)
        sum1 = np.zeros((n, 3), np.int64)
        sum2 = np.zeros((n, 6), np.int64)
        bmin = np.zeros((n, 3), np.int64)
        bmax = np.zeros((n, 3), np.int64)
        cross = np.zeros((n, N_DIRECTIONS), np.int64)
        has_img = image is not None
        if has_img:
            img = _read_only(np.ascontiguousarray(image))
            iref = np.zeros(n)
            isum = np.zeros(n)
            isumsq = np.zeros(n)
            imin = np.full(n, np.inf)
            imax = np.full(n, -np.inf)
        else:
            img = _read_only(np.zeros((1, 1, 1), np.uint8))
            iref = isum = isumsq = imin = imax = np.zeros(1)
        K.accumulate(
            lab, img, has_img, direct, ids, z0, z1, y0, y1, x0, x1, off[0], off[1], off[2],
            _DIR27, count, sum1, sum2, bmin, bmax, cross,
            iref, isum, isumsq, imin, imax,
        )  # fmt: skip
        if direct:
            rows = np.flatnonzero(count)
            ids = rows.astype(dtype)
            count, sum1, sum2, bmin, bmax, cross = (a[rows] for a in (count, sum1, sum2, bmin, bmax, cross))
            if has_img:
                iref, isum, isumsq, imin, imax = (a[rows] for a in (iref, isum, isumsq, imin, imax))
            if rows.shape[0] == 0:
                return cls._empty(dtype, sp, has_img)
        if has_img:
            return cls(ids, sp, count, sum1, sum2, bmin, bmax, cross, iref, isum, isumsq, imin, imax)
        return cls(ids, sp, count, sum1, sum2, bmin, bmax, cross)

    @classmethod
    def _empty(cls, dtype: np.dtype, spacing: tuple[float, float, float], with_image: bool) -> SegmentMoments:
        z = np.zeros
        extra = (z(0), z(0), z(0), z(0), z(0)) if with_image else (None,) * 5
        return cls(
            np.empty(0, dtype), spacing, z(0, np.int64), z((0, 3), np.int64), z((0, 6), np.int64),
            z((0, 3), np.int64), z((0, 3), np.int64), z((0, N_DIRECTIONS), np.int64), *extra,
        )  # fmt: skip

    # ------------------------------------------------------------------ merge
    def merge(self, other: SegmentMoments) -> SegmentMoments:
        """Combine the sums of two disjoint sets of voxels (e.g. two chunks).

        Parameters
        ----------
        other : SegmentMoments
            Same id dtype, spacing and image presence as ``self``.

        Returns
        -------
        SegmentMoments
            Rows for the union of ids. Integer sums are exact; intensity sums are
            re-shifted to a common reference (exact up to float rounding).
        """
        if not isinstance(other, SegmentMoments):
            raise ValueError(f"other must be a SegmentMoments, got {type(other).__name__}")
        if other.ids.dtype != self.ids.dtype:
            raise ValueError(f"other has id dtype {other.ids.dtype}, expected {self.ids.dtype}")
        if not np.allclose(other.spacing, self.spacing, rtol=1e-12, atol=0):
            raise ValueError(f"other has spacing {other.spacing}, expected {self.spacing}")
        if other.has_image != self.has_image:
            raise ValueError("cannot merge moments with and without intensity sums")
        ids = np.union1d(self.ids, other.ids)
        ia = np.searchsorted(ids, self.ids)
        ib = np.searchsorted(ids, other.ids)
        n = ids.shape[0]

        def add(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            out = np.zeros((n,) + a.shape[1:], dtype=a.dtype)
            out[ia] += a
            out[ib] += b
            return out

        def extreme(a: np.ndarray, b: np.ndarray, fn, fill) -> np.ndarray:
            out = np.full((n,) + a.shape[1:], fill, dtype=a.dtype)
            out[ia] = a
            out[ib] = fn(out[ib], b)
            return out

        big = np.iinfo(np.int64).max
        count = add(self.count, other.count)
        sum1 = add(self.sum1, other.sum1)
        sum2 = add(self.sum2, other.sum2)
        if n and float(np.max(self.sum2[:, :3], initial=0)) + float(np.max(other.sum2[:, :3], initial=0)) >= _SUM_LIMIT:
            raise ValueError("merged moment sums would overflow int64; the volume is too large")
        bmin = extreme(self.bbox_min, other.bbox_min, np.minimum, big)
        bmax = extreme(self.bbox_max, other.bbox_max, np.maximum, -big)
        cross = add(self.crossings, other.crossings)
        if not self.has_image:
            return SegmentMoments(ids, self.spacing, count, sum1, sum2, bmin, bmax, cross)
        ref_a, sum_a, sumsq_a, min_a, max_a = self._intensity()
        ref_b, sum_b, sumsq_b, min_b, max_b = other._intensity()
        ref = np.zeros(n)
        ref[ib] = ref_b
        ref[ia] = ref_a  # self's reference wins where both have the id
        da = ref_a - ref[ia]  # zeros
        db = ref_b - ref[ib]
        isum = np.zeros(n)
        isumsq = np.zeros(n)
        for idx, d, cnt, s, ss in (
            (ia, da, self.count, sum_a, sumsq_a),
            (ib, db, other.count, sum_b, sumsq_b),
        ):
            # sum(I - r') = sum(I - r) + cnt d ; sum((I - r')^2) = ss + 2 d s + cnt d^2
            isum[idx] += s + cnt * d
            isumsq[idx] += ss + 2.0 * d * s + cnt * d * d
        imin = extreme(min_a, min_b, np.minimum, np.inf)
        imax = extreme(max_a, max_b, np.maximum, -np.inf)
        return SegmentMoments(ids, self.spacing, count, sum1, sum2, bmin, bmax, cross, ref, isum, isumsq, imin, imax)

    # ------------------------------------------------------------------ attributes
    def covariance(self) -> tuple[np.ndarray, np.ndarray]:
        """Centroids and second-moment tensors in physical units.

        Returns
        -------
        centroid : numpy.ndarray, shape (n, 3)
            Mean voxel-centre position ``(z, y, x) * spacing``.
        cov : numpy.ndarray, shape (n, 3, 3)
            Covariance of the uniform distribution over the union of the segment's voxel
            boxes: covariance of the voxel centres (normalised by n) times
            ``spacing_i * spacing_j``, plus ``spacing_i^2 / 12`` on the diagonal (the
            second moment of one box).
        """
        n = self.count.astype(np.float64)
        c0 = self.bbox_min
        # exact int64 shift of the sums to the bounding-box corner
        a = self.sum1 - self.count[:, None] * c0  # sum(z - z0) ...
        pairs = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
        b = np.empty_like(self.sum2)
        for col, (i, j) in enumerate(pairs):
            # sum((i - i0)(j - j0)) = S_ij - j0 S_i - i0 (S_j - n j0)
            b[:, col] = self.sum2[:, col] - c0[:, j] * self.sum1[:, i] - c0[:, i] * a[:, j]
        mean = a / n[:, None]
        s = np.asarray(self.spacing)
        cov = np.empty((self.n_segments, 3, 3))
        for col, (i, j) in enumerate(pairs):
            v = (b[:, col] / n - mean[:, i] * mean[:, j]) * (s[i] * s[j])
            cov[:, i, j] = v
            cov[:, j, i] = v
        cov[:, (0, 1, 2), (0, 1, 2)] += s * s / 12.0
        centroid = (c0 + mean) * s
        return centroid, cov

    def surface_area(self) -> np.ndarray:
        """Crofton surface-area estimate per segment, physical units squared, shape (n,)."""
        return self.crossings @ _crofton_factors(self.spacing)

    def to_dataframe(self) -> pd.DataFrame:
        """The attribute table, one row per segment sorted by id.

        See :func:`measure_segments` for the columns.
        """
        if self.n_segments == 0:
            return _empty_frame(self.ids.dtype, self.has_image)
        k = int(np.frexp(max(self.spacing))[1])
        if abs(k) > _SCALE_FREE:
            # far from 1, the products of the spacing (volumes, second moments) leave the
            # float64 range: measure in units of 2**k (exact) and scale the columns back
            sz, sy, sx = (float(np.ldexp(s, -k)) for s in self.spacing)
            return _scaled_back(replace(self, spacing=(sz, sy, sx)), k)
        s = np.asarray(self.spacing)
        centroid, cov = self.covariance()
        evals, evecs = np.linalg.eigh(cov)  # ascending
        evals = np.maximum(evals, 0.0)
        lmin, lmid, lmax = evals[:, 0], evals[:, 1], evals[:, 2]
        major = np.abs(evecs[:, :, 2])
        volume = self.count * float(np.prod(s))
        area = self.surface_area()
        extent = (self.bbox_max - self.bbox_min + 1) * s
        with np.errstate(divide="ignore", invalid="ignore"):
            data = {
                "label": self.ids.copy(),
                "voxel_count": self.count.copy(),
                "volume": volume,
                "centroid_z": centroid[:, 0],
                "centroid_y": centroid[:, 1],
                "centroid_x": centroid[:, 2],
                "extent_z": extent[:, 0],
                "extent_y": extent[:, 1],
                "extent_x": extent[:, 2],
                "length": 2.0 * np.sqrt(5.0 * lmax),
                "diameter": 2.0 * np.sqrt(5.0 * np.sqrt(lmid * lmin)),
                "orientation_z": major[:, 0],
                "orientation_y": major[:, 1],
                "orientation_x": major[:, 2],
                "elongation": np.sqrt(lmid / lmax),
                "flatness": np.sqrt(lmin / lmid),
                "surface_area": area,
                "sphericity": np.pi ** (1.0 / 3.0) * (6.0 * volume) ** (2.0 / 3.0) / area,
            }
            if self.has_image:
                ref, isum, isumsq, imin, imax = self._intensity()
                n = self.count.astype(np.float64)
                m = isum / n
                mean = ref + m
                std = np.sqrt(np.maximum(isumsq / n - m * m, 0.0))
                # a NaN or infinite intensity (or sums beyond float64): NaN, whatever the
                # voxel order made of the shifted sums
                bad = ~(np.isfinite(mean) & np.isfinite(std))
                data["intensity_mean"] = np.where(bad, np.nan, mean)
                data["intensity_std"] = np.where(bad, np.nan, std)
                # min / max skip NaN; a segment whose intensities are all NaN has none
                no_value = ~(imin <= imax)
                data["intensity_min"] = np.where(no_value, np.nan, imin)
                data["intensity_max"] = np.where(no_value, np.nan, imax)
        return pd.DataFrame(data)


def _scaled_back(moments: SegmentMoments, k: int) -> pd.DataFrame:
    """The table of ``moments`` (measured in units of ``2**k``) in the original units."""
    frame = moments.to_dataframe()
    with np.errstate(over="ignore", under="ignore"):  # checked below
        for columns, power in ((_LENGTH_COLUMNS, 1), (("surface_area",), 2), (("volume",), 3)):
            for c in columns:
                frame[c] = np.ldexp(frame[c].to_numpy(), power * k)
    sizes = frame[["volume", "surface_area", "length", "diameter", "extent_z", "extent_y", "extent_x"]].to_numpy()
    centroids = frame[["centroid_z", "centroid_y", "centroid_x"]].to_numpy()
    in_range = (sizes >= np.finfo(np.float64).tiny) & np.isfinite(sizes)
    if not (in_range.all() and np.isfinite(centroids).all()):
        spacing = tuple(float(np.ldexp(v, k)) for v in moments.spacing)
        raise ValueError(
            f"spacing {spacing!r}: the volumes, areas or lengths of the segments leave the float64 range "
            "(overflow or underflow); give the spacing in other units"
        )
    return frame


def measure_segments(
    labels: np.ndarray,
    image: np.ndarray | None = None,
    spacing: Sequence[float] | None = None,
    *,
    n_threads: int | None = None,
    unit: str | None = None,
    progress: Any = None,
) -> pd.DataFrame:
    """Measure per-segment attributes of a label volume in one pass over its voxels.

    Parameters
    ----------
    labels : numpy.ndarray, shape (nz, ny, nx) or (ny, nx)
        Segment ids, any integer dtype up to uint64 (exact for ids above 2^53; ids need
        not be consecutive; negative ids are measured as ordinary segments here, but
        :class:`~napari_volume_puzzle.data.table.SegmentTable` and the renderer reject them,
        so relabel them before the automatic transfer function); 0 is background. A 2D
        array is one z slice (a slab one voxel thick). bool is read as 0/1. A lazy array
        (dask, zarr, an HDF5 dataset: :func:`is_lazy`), or a lazy ``image``, is measured
        block by block on dask's current scheduler (:func:`~.chunked.measure_chunked`, a
        ``dask.distributed`` cluster included), never read whole; the table is the same.
    image : numpy.ndarray, same shape as ``labels``, optional
        Intensity image, any real dtype (values are read as float64).
    spacing : sequence of float, optional
        Physical voxel size ``(sz, sy, sx)`` (``(sy, sx)`` for 2D); default ``(1, 1, 1)``.
        Every physical quantity below is in these units.
    unit : str, optional
        Name of the spacing's unit (``"um"``, ``"nm"``): the frame's ``attrs["units"]``
        then names the unit of each physical column (``volume``: ``"um³"``, lengths
        ``"um"``, ``surface_area``: ``"um²"``), which tables keep and plot axes show.
        Default: no units recorded.
    n_threads : int, optional
        Worker threads (default: the CPUs this process may use). The volume is measured
        as a fixed set of z slabs merged in a fixed order, so the result does not depend
        on ``n_threads``. Not used for a lazy array (dask's scheduler runs the blocks).
    progress : callable(done, total), optional
        For a lazy array: called as its blocks finish (:func:`~.chunked.measure_chunked`);
        an exception it raises stops the measurement. Not called for a NumPy array.

    Returns
    -------
    pandas.DataFrame
        One row per segment, sorted by id, with columns (``s`` the spacing, ``v`` the
        voxel volume, ``C`` the second-moment tensor of the segment's union of voxel boxes
        (covariance of voxel centres in physical units plus ``s_i^2/12`` on the
        diagonal), ``l_min <= l_mid <= l_max`` its eigenvalues):

        - ``label``: segment id, in the dtype of ``labels`` (native byte order; bool gives
          uint8).
        - ``voxel_count`` (int64): number of voxels ``N``.
        - ``volume``: ``N * v`` (units^3).
        - ``centroid_z``, ``centroid_y``, ``centroid_x``: mean voxel centre, voxel
          ``(z, y, x)`` being at ``(z sz, y sy, x sx)`` (units).
        - ``extent_z``, ``extent_y``, ``extent_x``: bounding-box size
          ``(max - min + 1) * s`` (units).
        - ``length``: ``2 sqrt(5 l_max)``, the major axis of the solid ellipsoid with the
          same second moments (a solid ellipsoid with semi-axes a >= b >= c has
          eigenvalues a^2/5, b^2/5, c^2/5, so a ball of radius r gives 2r; a solid
          cylinder of length L along its axis gives ``sqrt(5/3) L`` = 1.29 L) (units).
          For isotropic spacing ``s``, skimage's ``axis_major_length`` equals
          ``sqrt(length^2 - 5 s^2 / 3)`` (skimage uses voxel centres only).
        - ``diameter``: ``2 sqrt(5 sqrt(l_mid l_min))``, the geometric mean of the two
          minor axes of that ellipsoid: a ball gives 2r, a solid cylinder of radius r
          gives ``sqrt(5) r`` = 1.118 * 2r (no second-moment formula gives 2r for both) (units).
        - ``orientation_z``, ``orientation_y``, ``orientation_x``: absolute components
          ``|e . axis|`` of the unit major eigenvector of ``C`` (physical space;
          arbitrary for segments without a unique major axis, e.g. balls).
        - ``elongation``: ``sqrt(l_mid / l_max)`` in (0, 1]; 1 for a ball or a
          disc, small for needles.
        - ``flatness``: ``sqrt(l_min / l_mid)`` in (0, 1]; 1 for a ball or a
          cylinder, small for discs.
        - ``surface_area``: Crofton estimate on the 26-neighbourhood (module docstring:
          error -0.5 % on a digital ball of radius 12; the volume boundary counts as
          surface; faces shared with other segments count) (units^2).
        - ``sphericity``: ``pi^(1/3) (6 volume)^(2/3) / surface_area`` (1 for a
          ball; may exceed 1 for segments of a few voxels).

        With ``image`` also (population statistics over the segment's voxels):
        ``intensity_mean``, ``intensity_std`` (ddof 0), ``intensity_min``,
        ``intensity_max`` (float64, image units). The mean and std of a segment with a
        NaN or infinite intensity are NaN (also when the sums of squares leave float64,
        for intensities beyond ~1e150 in magnitude); min and max skip NaN and are NaN
        when every intensity of the segment is NaN.

        A volume without segments gives an empty DataFrame with these columns.

    Raises
    ------
    ValueError
        Non-integer ``labels`` or not 2D/3D, ``image`` of another shape or non-real dtype,
        ``spacing`` of the wrong length or with non-positive / non-finite entries, a
        ``spacing`` whose largest entry exceeds 1e6 times its smallest (for 2D labels the
        slab thickness 1 counts), or one whose volumes / areas leave the float64 range.
        Any spacing magnitude inside that range is measured exactly (the computation
        runs in units of a power of two near the spacing).

    Notes
    -----
    One numba pass over the voxels (compiled once per label/image dtype and cached), no
    Python loop over segments; the inputs are never modified. Ids below
    ``max(65536, voxels / 256)`` index the accumulators directly; larger (or negative)
    ids take one extra scan to collect the sorted ids first.

    Examples
    --------
    A box of 2 x 3 x 4 voxels of size ``(2, 1, 0.5)`` is a 4 x 3 x 2 cuboid; a cuboid's
    second moment along a side of length ``L`` is ``L^2 / 12``, so ``length`` is
    ``2 sqrt(5 * 4^2 / 12) = 4 sqrt(5/3)``:

    >>> labels = np.zeros((6, 8, 10), np.uint16)
    >>> labels[1:3, 2:5, 3:7] = 5
    >>> df = measure_segments(labels, spacing=(2.0, 1.0, 0.5))
    >>> df["label"].tolist(), df["voxel_count"].tolist(), df["volume"].tolist()
    ([5], [24], [24.0])
    >>> df.loc[0, ["centroid_z", "centroid_y", "centroid_x"]].tolist()  # (1.5 * 2, 3 * 1, 4.5 * 0.5)
    [3.0, 3.0, 2.25]
    >>> df.loc[0, ["extent_z", "extent_y", "extent_x"]].tolist()
    [4.0, 3.0, 2.0]
    >>> round(float(df.loc[0, "length"]), 6), round(4 * (5 / 3) ** 0.5, 6)
    (5.163978, 5.163978)
    """
    if unit is not None and (not isinstance(unit, str) or not unit.strip()):
        raise ValueError(f"unit must be a non-empty string such as 'um', got {unit!r}")
    if is_lazy(labels) or is_lazy(image):
        from .chunked import measure_chunked

        df = measure_chunked(labels, image, spacing, progress=progress)  # block by block, never whole
        return _with_units(df, unit)
    labels = v.as_label_volume(labels, "labels", ndims=(2, 3))
    if spacing is not None and not all(v.is_number(x) for x in np.asarray(spacing, dtype=object).reshape(-1)):
        raise ValueError(f"spacing entries must be numbers (not strings or booleans), got {spacing!r}")
    sp = _spacing_zyx(spacing, labels.ndim)
    if max(sp) > _MAX_ANISOTROPY * min(sp):
        # the surface-area weights need distinguishable neighbour directions
        raise ValueError(
            f"spacing {spacing!r} is too anisotropic: its largest entry is {max(sp) / min(sp):.10g} times the "
            f"smallest (at most {_MAX_ANISOTROPY:.0e}; for 2D labels the slab is 1 unit thick)"
        )
    if image is not None:
        image = _check_image(image, labels.shape)
    threads = v.as_optional_int(n_threads, "n_threads", low=1)
    n_threads = _available_cpus() if threads is None else threads
    if labels.ndim == 2:
        labels = labels[None]
        image = None if image is None else image[None]
    moments = _measure_slabs(labels, image, sp, int(n_threads))
    return _with_units(moments.to_dataframe(), unit)


def _with_units(df: pd.DataFrame, unit: str | None) -> pd.DataFrame:
    """``df`` with its columns' units in ``attrs["units"]`` (``unit`` checked by the caller)."""
    if unit is not None:
        df.attrs["units"] = physical_units([str(c) for c in df.columns], unit.strip())
    return df


def is_lazy(a: Any) -> bool:
    """Whether ``a`` is an array read on demand (dask, zarr, an HDF5 dataset): not a NumPy
    array, with a shape, a dtype and chunks (or dask's blocks).

    Examples
    --------
    >>> import dask.array as da
    >>> is_lazy(np.zeros(3)), is_lazy(da.zeros(3)), is_lazy(None)
    (False, True, False)
    """
    if a is None or isinstance(a, np.ndarray):
        return False
    return all(hasattr(a, k) for k in ("shape", "dtype")) and (hasattr(a, "chunks") or hasattr(a, "blocks"))


#: the physical dimension of each measured column: its power of the spacing's unit
_UNIT_POWERS = {"volume": 3, "surface_area": 2, "length": 1, "diameter": 1}


def physical_units(columns: Sequence[str], unit: str) -> dict[str, str]:
    """The unit of each physical column of :func:`measure_segments` for a spacing in ``unit``.

    Examples
    --------
    >>> physical_units(["voxel_count", "volume", "extent_z", "surface_area", "sphericity"], "um")
    {'volume': 'um³', 'extent_z': 'um', 'surface_area': 'um²'}
    """
    out = {}
    for c in columns:
        power = _UNIT_POWERS.get(c, 1 if c.startswith(("centroid_", "extent_")) else 0)
        if power:
            out[c] = unit + {1: "", 2: "²", 3: "³"}[power]
    return out


def _available_cpus() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _slab_bounds(nz: int) -> list[tuple[int, int]]:
    """Fixed z partition (from the shape only, so results never depend on threads)."""
    n_slabs = min(_MAX_SLABS, max(1, nz // _MIN_SLAB))
    edges = np.linspace(0, nz, n_slabs + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges)]


def _measure_slabs(
    labels: np.ndarray, image: np.ndarray | None, spacing: tuple[float, float, float], n_threads: int
) -> SegmentMoments:
    """Moments of a 3D volume as z slabs with a one-voxel halo, merged in slab order."""
    nz = labels.shape[0]

    def one(bounds: tuple[int, int]) -> SegmentMoments:
        z0, z1 = bounds
        lo, hi = max(z0 - 1, 0), min(z1 + 1, nz)
        core = (slice(z0 - lo, z1 - lo), slice(None), slice(None))
        block_image = None if image is None else image[lo:hi]
        return SegmentMoments.from_chunk(labels[lo:hi], block_image, offset=(lo, 0, 0), spacing=spacing, core=core)

    slabs = _slab_bounds(nz)
    if n_threads == 1 or len(slabs) == 1:
        parts = [one(b) for b in slabs]
    else:
        from concurrent.futures import ThreadPoolExecutor

        # the numba kernels release the GIL
        with ThreadPoolExecutor(max_workers=min(n_threads, len(slabs))) as pool:
            parts = list(pool.map(one, slabs))
    while len(parts) > 1:  # pairwise, in a fixed order
        parts = [parts[i].merge(parts[i + 1]) if i + 1 < len(parts) else parts[i] for i in range(0, len(parts), 2)]
    return parts[0]
