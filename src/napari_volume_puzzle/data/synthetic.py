"""Synthetic puzzles: label volumes whose spatial pattern hides in the attributes.

Two generators, numpy plus two small numba kernels that paint the voxels (in
``_synthetic_kernels``, imported on first use), both deterministic given a seed:

``make_sphere_puzzle``
    The paper's synthetic data (section 4): ``K`` identical spheres on a jittered regular
    3D grid, each with ``S`` normally distributed scalar attributes. A short word, drawn
    with a built-in 5x7 bitmap font in the (y, x) plane of the grid and extruded through
    the middle half of the z layers, marks a hidden group of spheres. No single attribute
    (and no pair of attributes) reveals the word; a 2D projection of all the z-scored
    attributes (PCA, UMAP) puts the word's spheres into their own dense cluster.

``make_fibre_puzzle``
    Cylinders ("fibres") of random length and diameter arranged in plies, like a CT scan
    of a fibre-reinforced laminate: each ply has one orientation family, so the spatial
    pattern (the ply stack) is in the orientation attributes.

Attribute design of the sphere puzzle
-------------------------------------
Each sphere gets a latent point ``u`` in 3D. The word's spheres sit at the cube corner
``(+1, +1, +1)``; every background sphere sits, at random, at one of the three corners
next to it, ``(+1, +1, -1)``, ``(+1, -1, +1)`` or ``(-1, +1, +1)``; all four clusters
have the same isotropic normal spread. Along every latent axis, and in every pair of latent
axes, the word's cluster coincides with a background cluster, so thresholds, intervals and
2D scatter plots of the attributes cannot isolate it. Jointly the four clusters form a
triangular pyramid: the three background clusters span the two directions of largest
variance (what PCA keeps) and the word projects onto the centre of that triangle, far
from each vertex, where it forms its own density peak. Each informative attribute is an
affine image (random mean, scale and sign) of one latent axis plus a little private noise;
the remaining attributes are pure normal noise with their own means and variances. With
``S >= 8`` each latent axis feeds ``S // 4`` attributes, which keeps the cluster structure
dominant over the noise attributes for neighbour-graph embeddings such as UMAP.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from .. import _validate as v

logger = logging.getLogger(__name__)

__all__ = ["FONT_5X7", "Puzzle", "best_peak_f1", "make_fibre_puzzle", "make_sphere_puzzle", "render_word"]


@dataclass(frozen=True, eq=False)
class Puzzle:
    """A synthetic label volume with its attribute table and the hidden truth.

    Attributes
    ----------
    labels : numpy.ndarray
        ``(Z, Y, X)`` integer label volume, 0 = background.
    features : pandas.DataFrame
        One row per segment; the first column ``"label"`` holds the ids (same dtype as
        ``labels``), the other columns are float64 attributes.
    truth : numpy.ndarray
        ``(n,)`` int64, aligned with the rows of ``features``: the hidden group of each
        segment (0 = background group, 1..G = hidden groups; for the fibre puzzle the
        orientation family, 0 = the first family).
    meta : dict
        JSON-friendly description of the generator parameters and the hidden pattern.

    Examples
    --------
    >>> puzzle = make_sphere_puzzle(grid=(4, 8, 12), shape=(32, 64, 96), seed=0)
    >>> ids = puzzle.features["label"].to_numpy()
    >>> bool((puzzle.truth_for(ids[::-1]) == puzzle.truth[::-1]).all())  # any order of ids
    True
    >>> puzzle.truth_for([0])
    Traceback (most recent call last):
    ...
    ValueError: segment_ids holds ids that are not segments of this puzzle
    """

    labels: np.ndarray
    features: pd.DataFrame
    truth: np.ndarray
    meta: dict = field(default_factory=dict)

    def truth_for(self, segment_ids: np.ndarray) -> np.ndarray:
        """The hidden group of each of ``segment_ids`` (any order; all must be segments).

        Parameters
        ----------
        segment_ids : (m,) integer
            Label ids, e.g. an ``AutoResult.segment_ids``; compared exactly as uint64.

        Returns
        -------
        (m,) int64
        """
        ids = self.features["label"].to_numpy().astype(np.uint64)
        query = np.asarray(segment_ids).astype(np.uint64)
        order = np.argsort(ids)
        pos = np.clip(np.searchsorted(ids[order], query), 0, max(len(ids) - 1, 0))
        if len(ids) == 0 or not np.array_equal(ids[order][pos], query):
            raise ValueError("segment_ids holds ids that are not segments of this puzzle")
        return np.asarray(self.truth, dtype=np.int64)[order][pos]


# --------------------------------------------------------------------------- font

# A 5x7 bitmap font drawn for this project: '#' = on. Rows top to bottom.
_GLYPHS: dict[str, tuple[str, ...]] = {
    "A": (".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"),
    "B": ("####.", "#...#", "#...#", "####.", "#...#", "#...#", "####."),
    "C": (".###.", "#...#", "#....", "#....", "#....", "#...#", ".###."),
    "D": ("####.", "#...#", "#...#", "#...#", "#...#", "#...#", "####."),
    "E": ("#####", "#....", "#....", "####.", "#....", "#....", "#####"),
    "F": ("#####", "#....", "#....", "####.", "#....", "#....", "#...."),
    "G": (".###.", "#...#", "#....", "#.###", "#...#", "#...#", ".####"),
    "H": ("#...#", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"),
    "I": (".###.", "..#..", "..#..", "..#..", "..#..", "..#..", ".###."),
    "J": ("..###", "...#.", "...#.", "...#.", "...#.", "#..#.", ".##.."),
    "K": ("#...#", "#..#.", "#.#..", "##...", "#.#..", "#..#.", "#...#"),
    "L": ("#....", "#....", "#....", "#....", "#....", "#....", "#####"),
    "M": ("#...#", "##.##", "#.#.#", "#.#.#", "#...#", "#...#", "#...#"),
    "N": ("#...#", "#...#", "##..#", "#.#.#", "#..##", "#...#", "#...#"),
    "O": (".###.", "#...#", "#...#", "#...#", "#...#", "#...#", ".###."),
    "P": ("####.", "#...#", "#...#", "####.", "#....", "#....", "#...."),
    "Q": (".###.", "#...#", "#...#", "#...#", "#.#.#", "#..#.", ".##.#"),
    "R": ("####.", "#...#", "#...#", "####.", "#.#..", "#..#.", "#...#"),
    "S": (".####", "#....", "#....", ".###.", "....#", "....#", "####."),
    "T": ("#####", "..#..", "..#..", "..#..", "..#..", "..#..", "..#.."),
    "U": ("#...#", "#...#", "#...#", "#...#", "#...#", "#...#", ".###."),
    "V": ("#...#", "#...#", "#...#", "#...#", "#...#", ".#.#.", "..#.."),
    "W": ("#...#", "#...#", "#...#", "#.#.#", "#.#.#", "#.#.#", ".#.#."),
    "X": ("#...#", "#...#", ".#.#.", "..#..", ".#.#.", "#...#", "#...#"),
    "Y": ("#...#", "#...#", ".#.#.", "..#..", "..#..", "..#..", "..#.."),
    "Z": ("#####", "....#", "...#.", "..#..", ".#...", "#....", "#####"),
    "0": (".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###."),
    "1": ("..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###."),
    "2": (".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####"),
    "3": ("####.", "....#", "....#", ".###.", "....#", "....#", "####."),
    "4": ("...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#."),
    "5": ("#####", "#....", "####.", "....#", "....#", "#...#", ".###."),
    "6": ("..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###."),
    "7": ("#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#..."),
    "8": (".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###."),
    "9": (".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##.."),
    " ": (".....",) * 7,
    "-": (".....", ".....", ".....", ".###.", ".....", ".....", "....."),
    ".": (".....", ".....", ".....", ".....", ".....", ".##..", ".##.."),
}

#: glyph bitmaps, ``(7, 5)`` bool arrays (row 0 at the top), for A-Z, 0-9, space, '-', '.'
FONT_5X7: dict[str, np.ndarray] = {
    ch: np.array([[c == "#" for c in row] for row in rows], dtype=bool) for ch, rows in _GLYPHS.items()
}

_GLYPH_H, _GLYPH_W, _GLYPH_GAP = 7, 5, 1


def render_word(word: str) -> np.ndarray:
    """The bitmap of a word in the built-in 5x7 font.

    Parameters
    ----------
    word : str
        Letters A-Z (case-insensitive), digits, space, '-' and '.'.

    Returns
    -------
    numpy.ndarray
        ``(7, 6 * len(word) - 1)`` bool, row 0 at the top (smallest y), one blank column
        between glyphs.
    """
    if not isinstance(word, str):
        raise ValueError(f"word must be a str, got {type(word).__name__}")
    if len(word) == 0:
        raise ValueError("word must not be empty")
    up = word.upper()
    bad = sorted({c for c in up if c not in FONT_5X7})
    if bad:
        raise ValueError(f"word {word!r} has characters without a glyph: {bad}; use A-Z, 0-9, space, '-' or '.'")
    width = len(up) * (_GLYPH_W + _GLYPH_GAP) - _GLYPH_GAP
    out = np.zeros((_GLYPH_H, width), dtype=bool)
    for i, ch in enumerate(up):
        x0 = i * (_GLYPH_W + _GLYPH_GAP)
        out[:, x0 : x0 + _GLYPH_W] = FONT_5X7[ch]
    return out


# --------------------------------------------------------------------------- validation


def _int_dtype(dtype: Any) -> np.dtype:
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be an integer dtype, got {dtype!r}") from None
    if dt.kind not in "iu":
        raise ValueError(f"dtype must be an integer dtype (int8..uint64), got {dt}")
    return dt


# --------------------------------------------------------------------------- ids


def _draw_ids(rng: np.random.Generator, n: int, dtype: np.dtype, consecutive: bool) -> np.ndarray:
    """``n`` distinct positive ids of ``dtype`` (exact integers, never via float).

    ``consecutive`` gives ``1..n``; otherwise ids are drawn uniformly from
    ``[1, iinfo(dtype).max]`` and shuffled.
    """
    top = int(np.iinfo(dtype).max)
    if n > top:
        raise ValueError(f"dtype {dtype} holds at most {top} positive ids, {n} segments requested")
    if consecutive:
        return np.arange(1, n + 1, dtype=dtype)
    if top <= 1 << 20:
        return (rng.choice(top, size=n, replace=False) + 1).astype(dtype)
    ids = np.empty(0, dtype=dtype)
    while ids.size < n:
        more = rng.integers(1, top, size=2 * (n - ids.size) + 8, dtype=dtype, endpoint=True)
        ids = np.union1d(ids, more)
    return rng.permutation(ids)[:n]


# --------------------------------------------------------------------------- spheres


def _ball_offsets(radius: float) -> np.ndarray:
    """Integer offsets ``(M, 3)`` of the lattice points within ``radius`` of the origin."""
    r = int(math.floor(radius))
    ax = np.arange(-r, r + 1)
    dz, dy, dx = np.meshgrid(ax, ax, ax, indexing="ij")
    inside = dz * dz + dy * dy + dx * dx <= radius * radius
    return np.stack([dz[inside], dy[inside], dx[inside]], axis=1).astype(np.int64)


def _word_layout(word: str, gy: int, gx: int) -> tuple[np.ndarray, int, tuple[int, int]]:
    """The word's bitmap scaled into a ``(gy, gx)`` grid: mask, scale, (y, x) origin."""
    bitmap = render_word(word)
    if not bitmap.any():
        raise ValueError(f"word {word!r} has no visible glyph pixels")
    h, w = bitmap.shape
    scale = min((gy - 2) // h, (gx - 2) // w)  # largest integer scale keeping a 1-cell margin
    if scale < 1:
        scale = 1 if (h <= gy and w <= gx) else 0
    if scale < 1:
        raise ValueError(f"word {word!r} needs a grid of at least {h} (y) x {w} (x) cells, grid has {gy} x {gx}")
    big = np.kron(bitmap, np.ones((scale, scale), dtype=bool))
    oy = (gy - big.shape[0]) // 2
    ox = (gx - big.shape[1]) // 2
    mask = np.zeros((gy, gx), dtype=bool)
    mask[oy : oy + big.shape[0], ox : ox + big.shape[1]] = big
    return mask, scale, (oy, ox)


def _cell_bounds(n_cells: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """First and last voxel index of each of ``n_cells`` equal cells along an axis."""
    edges = np.ceil(np.arange(n_cells + 1) * (size / n_cells)).astype(np.int64)
    return edges[:-1], edges[1:] - 1


#: latent corners of the sphere puzzle: word, then the three background clusters
_WORD_CORNER = np.array([1.0, 1.0, 1.0])
_BACKGROUND_CORNERS = np.array([[1.0, 1.0, -1.0], [1.0, -1.0, 1.0], [-1.0, 1.0, 1.0]])
_LATENT_SPREAD = 0.18  # within-cluster standard deviation per latent axis
_PRIVATE_NOISE = 0.08  # extra standard deviation of each informative attribute


def make_sphere_puzzle(
    grid: int | tuple[int, int, int] = 16,
    shape: int | tuple[int, int, int] = 512,
    n_attributes: int = 6,
    word: str = "VP",
    radius: float | None = None,
    jitter: float = 0.15,
    seed: int = 0,
    dtype: Any = np.uint32,
    consecutive_ids: bool = False,
    decoys: int = 0,
) -> Puzzle:
    """Identical spheres on a jittered grid; a word hidden in a combination of attributes.

    Parameters
    ----------
    grid : int or (gz, gy, gx)
        Spheres per axis; ``K = gz * gy * gx`` segments (default 16^3 = 4096).
    shape : int or (Z, Y, X)
        Volume shape in voxels (default 512^3; uint32 at 512^3 is 512 MiB, pass
        ``dtype=np.uint16`` to halve it when ``K < 65535``).
    n_attributes : int
        Number of attributes ``S >= 3`` (the paper uses 4 to 10). Three (``S // 4`` times
        three for ``S >= 8``) are informative, the rest are noise.
    word : str
        Hidden word (A-Z, 0-9, space, '-', '.'), drawn with a 5x7 font in the (y, x) plane
        of the grid, row 0 of the glyphs at the smallest y, at the largest integer scale
        that leaves a one-cell margin (or scale 1 without margin), centred, and extruded
        through the z layers ``gz // 4 .. gz - gz // 4 - 1``.
    radius : float, optional
        Sphere radius in voxels (voxels whose centre lies within ``radius`` of the sphere
        centre voxel). Default ``0.3 * min(shape / grid)``. Must be >= 1 and leave a gap
        of at least one voxel between spheres.
    jitter : float
        Maximum displacement of each sphere from its cell centre, as a fraction of the cell
        size, uniform per axis, in ``[0, 0.5)``. Displacements are clipped so that a
        sphere never leaves its cell (neighbouring spheres never touch).
    seed : int
        Seed of :func:`numpy.random.default_rng`; equal seeds give equal puzzles.
    dtype : integer dtype
        dtype of ``labels`` and of the ``label`` column (up to uint64).
    consecutive_ids : bool
        ``True``: ids ``1..K`` in grid raster order. ``False`` (default): distinct random
        ids drawn uniformly from ``[1, iinfo(dtype).max]`` (for uint64 almost all above
        2^53).
    decoys : int
        Extra attributes ``decoy_0 ..`` after the others that all split the spheres into
        the same two random halves, 8 standard deviations apart (plus private noise),
        independently of position and of the other attributes: clusters much stronger
        than the word's that carry no spatial pattern. They
        are drawn after the rest, so a puzzle with decoys is the puzzle without them plus
        these columns.

    Returns
    -------
    Puzzle
        ``features`` rows are in grid raster order (z slowest, x fastest) with columns
        ``label, attr_0 .. attr_{S-1}``; ``truth`` is 1 for the word's spheres, else 0.
        Keep the word below ~20 % of the spheres (a warning is logged above): the best
        single-attribute threshold reaches F1 = 2w / (2w + 2/3 (1 - w)) for a word share w
        (0.16 for the default 224 of 4096).
        ``meta`` holds the parameters, the word layout (``word_scale``,
        ``word_origin_yx``, ``word_z_layers``), ``grid_positions`` and ``centres``
        (per row, voxels), and which attributes are informative.

    Raises
    ------
    ValueError
        For a bad argument (named in the message), a word that does not fit the grid, a
        radius that does not fit the cells, or a dtype too small for ``K`` ids.

    Examples
    --------
    >>> puzzle = make_sphere_puzzle(grid=(4, 8, 12), shape=(32, 64, 96), seed=0)
    >>> puzzle.features.shape  # 4 * 8 * 12 spheres; the label column and 6 attributes
    (384, 7)

    Cells of 8 voxels give the radius ``0.3 * 8 = 2.4``; the offsets with ``|d|^2 <= 5.76``
    are ``1 + 6 + 12 + 8 + 6 + 24 = 57`` voxels (``|d|^2`` = 0, 1, 2, 3, 4, 5):

    >>> puzzle.meta["radius"], puzzle.meta["voxels_per_sphere"]
    (2.4, 57)
    >>> ids, counts = np.unique(puzzle.labels[puzzle.labels > 0], return_counts=True)
    >>> bool(np.array_equal(ids, np.sort(puzzle.features["label"]))), set(counts.tolist())
    (True, {57})

    The word "VP" (11 x 7 cells at scale 1) marks its 28 cells in the z layers 1 and 2:

    >>> int(render_word("VP").sum()), puzzle.meta["word_z_layers"], int(puzzle.truth.sum())
    (28, [1, 3], 56)
    """
    gz, gy, gx = v.as_int_triple(grid, "grid")
    shp = v.as_int_triple(shape, "shape")
    dt = _int_dtype(dtype)
    n_attr = v.as_int(n_attributes, "n_attributes", 3, 1024)
    n_decoys = v.as_int(decoys, "decoys", 0, 1024)
    jit = v.as_float(jitter, "jitter", 0.0, 0.5, high_open=True)
    if not isinstance(consecutive_ids, (bool, np.bool_)):
        raise ValueError(f"consecutive_ids must be a bool, got {consecutive_ids!r}")
    rng = np.random.default_rng(v.as_seed(seed))
    word_mask, word_scale, word_origin = _word_layout(word, gy, gx)

    g3 = np.array([gz, gy, gx])
    spacing = np.array(shp, dtype=float) / g3
    if spacing.min() < 3:
        raise ValueError(f"shape {shp} is too small for grid {(gz, gy, gx)}: need >= 3 voxels per cell")
    r = 0.3 * float(spacing.min()) if radius is None else v.as_float(radius, "radius")
    if r < 1.0:
        raise ValueError(f"radius must be >= 1 voxel, got {r}")
    r_int = int(math.floor(r))
    bounds = [_cell_bounds(int(g3[a]), shp[a]) for a in range(3)]
    for a in range(3):
        lo, hi = bounds[a]
        room = int((hi - lo).min())  # last - first voxel index of the smallest cell
        if 2 * r_int > room - 1:
            raise ValueError(
                f"radius {r} does not fit the cells along axis {a} ({room + 1} voxels): "
                f"need 2 * floor(radius) + 2 <= cell size; use a smaller radius or grid"
            )

    n = int(gz * gy * gx)
    ids = _draw_ids(rng, n, dt, bool(consecutive_ids))

    # grid positions (raster order) and jittered, clipped integer centres
    iz, iy, ix = np.meshgrid(np.arange(gz), np.arange(gy), np.arange(gx), indexing="ij")
    pos = np.stack([iz.ravel(), iy.ravel(), ix.ravel()], axis=1)
    offs = rng.uniform(-jit, jit, size=(n, 3)) * spacing
    centres = np.empty((n, 3), dtype=np.int64)
    for a in range(3):  # three axes, vectorised over spheres
        lo, hi = bounds[a]
        c = np.floor((pos[:, a] + 0.5) * spacing[a] + offs[:, a]).astype(np.int64)
        centres[:, a] = np.clip(c, lo[pos[:, a]] + r_int, hi[pos[:, a]] - 1 - r_int)

    # truth: the word in (y, x), extruded through the middle half of z
    z_lo, z_hi = gz // 4, gz - gz // 4
    in_z = (pos[:, 0] >= z_lo) & (pos[:, 0] < z_hi)
    truth = (word_mask[pos[:, 1], pos[:, 2]] & in_z).astype(np.int64)
    share = float(truth.mean())
    if share > 0.2:
        # the word's cluster shares each attribute's mode with 2/3 of the background, so a
        # single threshold reaches F1 = 2w / (2w + 2/3 (1 - w)), 0.5 at w = 1/4
        logger.warning(
            "the word covers %.0f %% of the spheres: single attributes start to reveal it; "
            "use a larger grid or a shorter word",
            100 * share,
        )

    # attributes
    features, informative, latent_axis = _sphere_attributes(rng, truth, n_attr)
    features.insert(0, "label", ids)

    ball = _ball_offsets(r)
    labels = _paint_balls(shp, dt, centres, ids, ball)

    meta: dict[str, Any] = {
        "generator": "sphere_puzzle",
        "grid": [gz, gy, gx],
        "shape": list(shp),
        "n_segments": n,
        "n_attributes": n_attr,
        "radius": r,
        "voxels_per_sphere": int(ball.shape[0]),
        "jitter": jit,
        "seed": int(seed),
        "dtype": dt.name,
        "consecutive_ids": bool(consecutive_ids),
        "word": word.upper(),
        "word_scale": int(word_scale),
        "word_origin_yx": [int(word_origin[0]), int(word_origin[1])],
        "word_z_layers": [int(z_lo), int(z_hi)],
        "n_hidden": int(truth.sum()),
        "informative_attributes": informative,
        "latent_axis": latent_axis,
        "decoys": [f"decoy_{j}" for j in range(n_decoys)],
        "grid_positions": pos.tolist(),
        "centres": centres.tolist(),
    }
    mode = rng.integers(0, 2, size=n) * 8.0 if n_decoys else np.zeros(n)
    for j in range(n_decoys):  # loop over the few decoy columns, vectorised over segments
        features[f"decoy_{j}"] = rng.uniform(-50.0, 50.0) + rng.uniform(0.5, 5.0) * (mode + rng.normal(size=n))
    return Puzzle(labels=labels, features=features, truth=truth, meta=meta)


def _sphere_attributes(
    rng: np.random.Generator, truth: np.ndarray, n_attr: int
) -> tuple[pd.DataFrame, list[str], dict[str, int]]:
    """Attribute table of the sphere puzzle (see the module docstring for the design)."""
    n = truth.shape[0]
    corner = rng.integers(0, 3, size=n)
    latent = np.where(truth[:, None] == 1, _WORD_CORNER[None, :], _BACKGROUND_CORNERS[corner])
    latent = latent + rng.normal(0.0, _LATENT_SPREAD, size=(n, 3))

    reps = max(1, n_attr // 4)
    n_inf = 3 * reps
    role = rng.permutation(n_attr)  # column j plays role role[j]: < n_inf informative
    means = rng.uniform(-50.0, 50.0, size=n_attr)
    scales = 10.0 ** rng.uniform(-1.0, 1.0, size=n_attr)
    signs = rng.choice(np.array([-1.0, 1.0]), size=n_attr)
    noise = rng.normal(0.0, 1.0, size=(n, n_attr))

    cols: dict[str, np.ndarray] = {}
    informative: list[str] = []
    latent_axis: dict[str, int] = {}
    for j in range(n_attr):  # loop over attributes (<= 1024), vectorised over segments
        name = f"attr_{j}"
        k = int(role[j])
        if k < n_inf:
            axis = k % 3
            base = latent[:, axis] + _PRIVATE_NOISE * noise[:, j]
            informative.append(name)
            latent_axis[name] = axis
        else:
            base = noise[:, j]
        cols[name] = means[j] + signs[j] * scales[j] * base
    return pd.DataFrame(cols), informative, latent_axis


def _paint_balls(
    shape: tuple[int, int, int],
    dtype: np.dtype,
    centres: np.ndarray,
    ids: np.ndarray,
    offsets: np.ndarray,
) -> np.ndarray:
    """A new zero volume with one precomputed ball painted at each (in-bounds) centre."""
    from ._synthetic_kernels import paint_balls

    labels = np.zeros(shape, dtype=dtype)
    paint_balls(labels, np.ascontiguousarray(centres, dtype=np.int64), ids, offsets)
    return labels


# --------------------------------------------------------------------------- fibres


def make_fibre_puzzle(
    shape: int | tuple[int, int, int] = 256,
    n_fibres: int = 1500,
    seed: int = 0,
    *,
    n_plies: int = 6,
    ply_axis: int = 1,
    ply_angles: tuple[float, ...] = (0.0, 45.0, 90.0),
    length: tuple[float, float] = (24.0, 64.0),
    diameter: tuple[float, float] = (3.0, 7.0),
    angle_spread: float = 4.0,
    gap: float = 2.0,
    max_candidates: int | None = None,
    dtype: Any = np.uint32,
    consecutive_ids: bool = False,
) -> Puzzle:
    """Fibres (cylinders) in plies of different orientation, like a laminate CT scan.

    The volume is cut into ``n_plies`` equal slabs along ``ply_axis``; ply ``k`` holds
    fibres of orientation family ``k % len(ply_angles)``, whose axis lies in the ply plane
    at angle ``ply_angles[family]`` (degrees) from the last in-plane axis towards the first
    (for ``ply_axis=1``: 0 = along x, 90 = along z), perturbed by a random tilt of about
    ``angle_spread`` degrees. Families are told apart by the orientation attributes
    (absolute unit-vector components, so angles should lie in ``[0, 90]``).

    Fibres never overlap or touch: candidates are drawn (centres uniform within their ply,
    lengths and diameters uniform in their ranges) and placed in order, each one rejected
    when it would come within ``gap`` voxels of a fibre already placed (``gap >= 1.75``
    keeps fibres apart even under 26-connectivity). Every fibre lies wholly inside the
    volume, so its attributes describe exactly what is painted.

    Parameters
    ----------
    shape : int or (Z, Y, X)
        Volume shape in voxels (default 256^3).
    n_fibres : int
        Number of fibres wanted. Fewer are placed (with a logged warning, and
        ``meta["n_fibres"]`` telling how many) when the candidates run out.
    seed : int
        Seed of :func:`numpy.random.default_rng`.
    n_plies, ply_axis, ply_angles
        The ply stack (``ply_axis`` in 0, 1, 2 = z, y, x).
    length, diameter : (min, max)
        Ranges of fibre length and diameter in voxels (uniform); ``length[0]`` should
        exceed ``diameter[1]`` for the fibres to be elongated.
    angle_spread : float
        Standard deviation (degrees, approximately) of each fibre's tilt from its family
        direction.
    gap : float
        Minimum clearance between fibres, voxels.
    max_candidates : int, optional
        Candidates to draw (default ``4 * n_fibres``).
    dtype, consecutive_ids
        As in :func:`make_sphere_puzzle`; ids are given in placement order.

    Returns
    -------
    Puzzle
        ``features`` columns: ``label, length, diameter, orientation_z, orientation_y,
        orientation_x, volume, noise`` (lengths and diameters in voxels, ``volume`` =
        voxel count, orientations = ``|unit vector|`` components, ``noise`` = a normal
        attribute unrelated to anything); ``truth`` = orientation family (0-based);
        ``meta`` holds the parameters, ``families`` (angle and unit direction of each) and
        ``centres``/``directions`` per row.

    Examples
    --------
    Two plies, the first along x (0 degrees), the second along z (90 degrees):

    >>> puzzle = make_fibre_puzzle(
    ...     shape=48, n_fibres=12, seed=0, n_plies=2, ply_angles=(0.0, 90.0),
    ...     length=(16.0, 24.0), diameter=(3.0, 4.0), dtype=np.uint8, consecutive_ids=True,
    ... )
    >>> puzzle.meta["n_fibres"], puzzle.features["label"].tolist() == list(range(1, 13))
    (12, True)
    >>> voxels = np.bincount(puzzle.labels.ravel(), minlength=13)[1:]  # counted in the volume
    >>> bool(np.array_equal(voxels, puzzle.features["volume"]))
    True
    >>> along_x = puzzle.features["orientation_x"].to_numpy() > 0.9
    >>> bool(np.array_equal(along_x, puzzle.truth == 0))
    True
    """
    shp = v.as_int_triple(shape, "shape")
    n_want = v.as_int(n_fibres, "n_fibres", low=1)
    rng = np.random.default_rng(v.as_seed(seed))
    n_pl = v.as_int(n_plies, "n_plies", low=1)
    axis = v.as_int(ply_axis, "ply_axis", 0, 2)
    try:
        angles = [v.as_float(a, "ply_angles") for a in ply_angles]
    except TypeError:
        raise ValueError(f"ply_angles must be a sequence of numbers, got {ply_angles!r}") from None
    if len(angles) == 0:
        raise ValueError("ply_angles must not be empty")
    lmin, lmax = v.as_range(length, "length", positive=True)
    dmin, dmax = v.as_range(diameter, "diameter", positive=True)
    spread = v.as_float(angle_spread, "angle_spread", low=0.0)
    g = v.as_float(gap, "gap", low=0.0)
    cand = v.as_optional_int(max_candidates, "max_candidates", low=1)
    n_cand = 4 * n_want if cand is None else cand
    dt = _int_dtype(dtype)
    if not isinstance(consecutive_ids, (bool, np.bool_)):
        raise ValueError(f"consecutive_ids must be a bool, got {consecutive_ids!r}")
    thickness = shp[axis] / n_pl
    if thickness < 1:
        raise ValueError(f"n_plies {n_pl} exceeds the {shp[axis]} voxels along ply_axis")

    # family directions: in-plane axes (a_first, a_last) are the two axes != ply_axis
    a_first, a_last = [a for a in range(3) if a != axis]
    fam_dirs = np.zeros((len(angles), 3))
    rad = np.deg2rad(np.array(angles))
    fam_dirs[:, a_last] = np.cos(rad)
    fam_dirs[:, a_first] = np.sin(rad)

    ids = _draw_ids(rng, n_want, dt, bool(consecutive_ids))

    ply = rng.integers(0, n_pl, size=n_cand)
    family = ply % len(angles)
    dirs = fam_dirs[family] + rng.normal(0.0, np.deg2rad(spread), size=(n_cand, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lengths = rng.uniform(lmin, lmax, size=n_cand)
    diams = rng.uniform(dmin, dmax, size=n_cand)
    half = lengths / 2.0
    rads = diams / 2.0
    # half extent of each cylinder along each axis (+ 1 voxel): keep it inside the volume
    ext = np.abs(dirs) * half[:, None] + rads[:, None] * np.sqrt(np.clip(1 - dirs**2, 0, None)) + 1
    size = np.array(shp, dtype=float)
    fits = np.all(2 * ext <= size[None, :] - 1, axis=1)
    if not fits.any():
        raise ValueError(f"fibres of length {length} and diameter {diameter} do not fit shape {shp}")
    lo = ext.copy()
    hi = size[None, :] - 1 - ext
    lo[:, axis] = np.maximum(lo[:, axis], ply * thickness)
    hi[:, axis] = np.minimum(hi[:, axis], (ply + 1) * thickness - 1)
    hi = np.maximum(hi, lo)
    centres = lo + rng.uniform(0.0, 1.0, size=(n_cand, 3)) * (hi - lo)
    noise = rng.normal(0.0, 1.0, size=n_cand)

    keep = np.flatnonzero(fits)  # candidates that cannot fit at all are dropped up front
    labels = np.zeros(shp, dtype=dt)
    accepted = np.zeros(n_want, dtype=np.int64)
    counts = np.zeros(n_want, dtype=np.int64)
    from ._synthetic_kernels import paint_cylinders

    n_acc = int(
        paint_cylinders(
            labels,
            np.ascontiguousarray(centres[keep]),
            np.ascontiguousarray(dirs[keep]),
            np.ascontiguousarray(half[keep]),
            np.ascontiguousarray(rads[keep]),
            ids,
            float(g),
            accepted,
            counts,
        )
    )
    if n_acc < n_want:
        logger.warning("placed %d of %d fibres (candidates ran out)", n_acc, n_want)
    sel = keep[accepted[:n_acc]]
    ids = ids[:n_acc]
    d = dirs[sel]
    features = pd.DataFrame(
        {
            "label": ids,
            "length": lengths[sel],
            "diameter": diams[sel],
            "orientation_z": np.abs(d[:, 0]),
            "orientation_y": np.abs(d[:, 1]),
            "orientation_x": np.abs(d[:, 2]),
            "volume": counts[:n_acc].astype(np.float64),
            "noise": 10.0 + 2.0 * noise[sel],
        }
    )
    truth = family[sel].astype(np.int64)
    meta: dict[str, Any] = {
        "generator": "fibre_puzzle",
        "shape": list(shp),
        "n_fibres_requested": n_want,
        "n_fibres": n_acc,
        "n_candidates": n_cand,
        "seed": int(seed),
        "dtype": dt.name,
        "consecutive_ids": bool(consecutive_ids),
        "n_plies": n_pl,
        "ply_axis": axis,
        "ply_thickness": float(thickness),
        "length": [lmin, lmax],
        "diameter": [dmin, dmax],
        "angle_spread_deg": spread,
        "gap": g,
        "families": [
            {"family": i, "angle_deg": angles[i], "direction_zyx": fam_dirs[i].tolist()} for i in range(len(angles))
        ],
        "ply_family": [k % len(angles) for k in range(n_pl)],
        "centres": centres[sel].tolist(),
        "directions": d.tolist(),
    }
    return Puzzle(labels=labels, features=features, truth=truth, meta=meta)


def best_peak_f1(peak: np.ndarray, truth: np.ndarray, group: int = 1) -> tuple[float, int]:
    """Best F1 of "segment reaches peak p" against ``truth == group``, over peaks p.

    Parameters
    ----------
    peak : (n,) int
        Peak index per segment (-1 = none).
    truth : (n,) int
        Ground-truth group per segment.

    Returns
    -------
    (f1, p) : the best F1 and the peak that reaches it.
    """
    peak = np.asarray(peak)
    pos = np.asarray(truth) == group
    valid = peak >= 0
    m = int(peak[valid].max(initial=-1)) + 1
    if m == 0 or not pos.any():
        return 0.0, -1
    tp = np.bincount(peak[valid & pos], minlength=m)
    size = np.bincount(peak[valid], minlength=m)
    f1 = 2 * tp / (size + pos.sum())
    p = int(np.argmax(f1))
    return float(f1[p]), p
