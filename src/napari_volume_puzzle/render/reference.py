"""CPU reference ray caster for label volumes (numpy only, no GL).

An independent, deliberately plain implementation of the rendering rule of
:class:`~napari_volume_puzzle.render.visual.LabelVolumeVisual` for orthographic
views along one array axis, used to check the GPU image pixel by pixel.

Rendering rule (shared with the shader)
---------------------------------------
* The ray crosses the box ``-0.5 .. D - 0.5`` along the view axis (``D`` voxels
  deep); the chord is cut into ``nsteps = max(1, round_half_up(D / step))`` equal
  intervals of length ``h0 = D / nsteps`` and each interval is sampled at its
  midpoint. At level ``l`` an interval spans ``min(2**l, nsteps - i)`` base
  intervals.
* Level 0: nearest voxel ``floor(p + 0.5)``, dense id -> table colour.  Coarse
  level with factor ``f``: the coarse voxel ``voxel // f`` and the weighted sum
  of its slots' premultiplied colours (weights / 255), alpha clamped to 1.
* Translucent: ``a_step = 1 - (1 - a)**len`` with ``len`` the interval length in
  reference thicknesses (level-0 voxels times ``length_scale`` along the view
  axis), premultiplied colour scaled by ``a_step / a``, composited front to back; a
  ray stops once its alpha exceeds 0.99.
* Boundary factor at a point ``p`` (level factor ``f``): ``s = id(p)`` the level-0
  id (0 outside the box); ``g`` the central difference of the indicator
  ``id == s`` at ``p +- f`` along each axis (0 outside the box).  Shading:
  ``0.3 + 0.7 |cos(g, ray)|``, 1 where ``g = 0``; outline: times 0.4 where a
  neighbour ``p +- f e`` across a lateral axis (not the view axis) holds another
  nonzero id.  1 where ``s = 0``.
* First hit: the first sample with alpha above ``threshold``; colour = straight
  colour times the boundary factor (shading always, outline if asked); alpha 1.
* Translucent with ``shading="boundary"`` or ``outline``: each sample's
  premultiplied colour is scaled by the boundary factor before compositing.
* Faint context (translucent, levels 0 to 2, ``context_alpha > 0``, and some table
  alpha above it): the aligned cube of ``4 * 2**s`` voxels (``s`` = 2, else 1, else 0;
  its voxels inside the volume) around a sample whose segments all have alpha
  ``<= context_alpha`` and that holds a visible voxel (at ``s = 0``: not a single-id
  4^3 block) is one medium: the sample takes its mean, alpha ``1 - exp(-s)`` with ``s``
  the mean over the cube's voxels of ``-ln(1 - a)`` (background 0) and colour the
  ``-ln(1 - a)``-weighted mean colour, quantised as the shader's RGBA8 texel (colour
  ``round(255 c) / 255``, alpha ``max(1, round(63 alpha / context_alpha)) / 63 *
  context_alpha``); no boundary shading or outline there.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["AMBIENT", "DIFFUSE", "OPAQUE", "OUTLINE", "raycast_reference", "thumbnail"]

#: accumulated alpha above which a ray stops
OPAQUE: float = 0.99
#: first-hit shading terms
AMBIENT: float = 0.3
DIFFUSE: float = 0.7
#: colour factor of an outline sample
OUTLINE: float = 0.4


def _premultiplied(colors: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(colors, dtype=np.float64), 0.0, 1.0).copy()
    c[0] = 0.0
    out = np.empty_like(c)
    out[:, :3] = c[:, :3] * c[:, 3:4]
    out[:, 3] = c[:, 3]
    return out


class _Sampler:
    """Premultiplied RGBA at arbitrary (z, y, x) points for one level."""

    def __init__(self, index: np.ndarray, pm: np.ndarray, level: int, levels: Any) -> None:
        self.shape = np.array(index.shape)
        self.index = index
        self.pm = pm
        self.factor = 1
        if level > 0:
            ids, weights, factor = levels[level - 1]
            self.ids = np.asarray(ids).astype(np.int64)
            self.w = np.asarray(weights).astype(np.float64) / 255.0
            self.factor = int(factor)

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        """``pts`` (N, 3) float (z, y, x) -> (N, 4) premultiplied; 0 outside the box."""
        inside = np.all((pts >= -0.5) & (pts < self.shape - 0.5), axis=1)
        vox = np.clip(np.floor(pts + 0.5).astype(np.int64), 0, self.shape - 1)
        if self.factor == 1:
            rgba = self.pm[self.index[vox[:, 0], vox[:, 1], vox[:, 2]].astype(np.int64)]
        else:
            cell = vox // self.factor
            cell = np.minimum(cell, np.array(self.ids.shape[:3]) - 1)
            ids = self.ids[cell[:, 0], cell[:, 1], cell[:, 2]]  # (N, K)
            w = self.w[cell[:, 0], cell[:, 1], cell[:, 2]]
            rgba = np.einsum("nk,nkc->nc", w, self.pm[ids])
            over = rgba[:, 3] > 1.0
            rgba[over] /= rgba[over, 3:4]
        return np.where(inside[:, None], rgba, 0.0)


def _context_media(index: np.ndarray, colors: np.ndarray, tau: float, block: int = 4) -> np.ndarray | None:
    """``(bz, by, bx, 4)`` premultiplied medium of each block's faint cube (0 elsewhere), or
    None when faint context is off (see the module notes); block by block, cube by cube."""
    alpha = np.clip(np.asarray(colors, np.float32)[:, 3].astype(np.float64), 0.0, 1.0)
    rgb = np.clip(np.asarray(colors, np.float32)[:, :3].astype(np.float64), 0.0, 1.0)
    if not 0.0 < tau < 1.0 or not np.any(alpha[1:] > tau):
        return None
    shape = tuple(-(-s // block) for s in index.shape)
    media = np.zeros(shape + (4,))

    def medium(lo: tuple[int, ...], edge: int) -> tuple[bool, float, np.ndarray, float]:
        """(all faint, optical depth, its colour sum, voxels) of the voxels of a cube."""
        sub = index[tuple(slice(a, a + edge) for a in lo)]
        ids, n = np.unique(sub, return_counts=True)
        keep = ids != 0
        if np.any(alpha[ids[keep]] > tau):
            return False, 0.0, np.zeros(3), float(sub.size)
        depth = -np.log1p(-alpha[ids[keep]]) * n[keep]
        return True, float(depth.sum()), depth @ rgb[ids[keep]], float(sub.size)

    for b in np.ndindex(*shape):
        for level in (2, 1, 0):
            cube = 2**level
            lo = tuple((c // cube) * cube * block for c in b)
            faint, s, colour, n = medium(lo, cube * block)
            if not faint or s <= 0.0:
                continue
            if level == 0:
                blk = index[tuple(slice(a, a + block) for a in lo)]
                if blk.size == block**3 and np.all(blk == blk.flat[0]):
                    break  # a single-id block: an exact run already
            q = max(1.0, min(63.0, np.floor(63.0 * (1.0 - np.exp(-s / n)) / tau + 0.5)))
            a = q / 63.0 * tau
            media[b][:3] = np.floor(255.0 * colour / s + 0.5) / 255.0 * a
            media[b][3] = a
            break
    return media


def _ids_at(index: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Level-0 ids at ``pts`` (N, 3) (z, y, x); 0 outside the box."""
    shape = np.array(index.shape)
    inside = np.all((pts >= -0.5) & (pts < shape - 0.5), axis=1)
    vox = np.clip(np.floor(pts + 0.5).astype(np.int64), 0, shape - 1)
    return np.where(inside, index[vox[:, 0], vox[:, 1], vox[:, 2]].astype(np.int64), 0)


def _boundary_factor(
    index: np.ndarray, pts: np.ndarray, f: int, ray: np.ndarray, axis: int, shading: bool, outline: bool
) -> np.ndarray:
    """Colour factor of boundary shading / outline at ``pts`` (see the module notes)."""
    sid = _ids_at(index, pts)
    g = np.zeros((pts.shape[0], 3))
    edge = np.zeros(pts.shape[0], bool)
    for ax in range(3):
        e = np.zeros(3)
        e[ax] = f
        for sgn in (1.0, -1.0):
            nid = _ids_at(index, pts + sgn * e)
            same = nid == sid
            g[:, ax] += sgn * same
            if ax != axis:
                edge |= ~same & (nid > 0)
    out = np.ones(pts.shape[0])
    if shading:
        gl = np.linalg.norm(g, axis=1)
        cosang = np.divide(np.abs(g @ ray), gl, out=np.ones_like(gl), where=gl > 0.5)
        out = AMBIENT + DIFFUSE * cosang
    if outline:
        out = np.where(edge, out * OUTLINE, out)
    return np.where(sid > 0, out, 1.0)


def raycast_reference(
    index: np.ndarray,
    colors: np.ndarray,
    *,
    axis: int = 0,
    reverse: bool = False,
    relative_step_size: float = 0.8,
    mode: str = "translucent",
    level: int = 0,
    levels: Any = None,
    threshold: float = 0.0,
    opacity: float = 1.0,
    length_scale: Any = (1.0, 1.0, 1.0),
    shading: str = "none",
    outline: bool = False,
    context_alpha: float = 0.05,
) -> np.ndarray:
    """Orthographic reference rendering of a dense label volume along one axis.

    Parameters
    ----------
    index : np.ndarray
        ``(Z, Y, X)`` integer dense index (0 = background).
    colors : np.ndarray
        ``(m, 4)`` straight-alpha RGBA table, row 0 ignored (transparent).
    axis : int
        Array axis the rays travel along (0 = z, the first axis).
    reverse : bool
        ``False``: rays travel towards increasing index along ``axis`` (the slice
        at index 0 is in front); ``True``: the opposite.
    relative_step_size : float
        Base step in level-0 voxels.
    mode : {"translucent", "first_hit"}
    level : int
        0 for the exact index volume, ``l >= 1`` for ``levels[l - 1]``.
    levels : sequence of (ids, weights, factor), optional
        Coarse mixture levels, finest first (factor ``2**l`` at position ``l - 1``).
    threshold : float
        First-hit alpha threshold.
    opacity : float
        Global multiplier of the output alpha.
    length_scale : (float, float, float)
        Reference thicknesses per level-0 voxel along ``(z, y, x)`` (the opacity unit;
        ``(1, 1, 1)``: per voxel).
    shading : {"none", "boundary"}
        Translucent mode: boundary shading of every sample (first hit always shades).
    outline : bool
        Darken samples / hits next to another segment across a lateral axis.
    context_alpha : float
        Faint-context limit (see the module notes; the visual's default); 0: off.

    Returns
    -------
    np.ndarray
        ``(H, W, 4)`` float64: premultiplied RGB and alpha of the frame drawn over
        transparent black, ``H, W`` = the sizes of the two other axes in increasing
        axis order (e.g. ``(Y, X)`` for ``axis=0``); pixel ``(h, w)`` is the ray
        through the voxel centres with those coordinates.
    """
    index = np.asarray(index)
    if index.ndim != 3:
        raise ValueError(f"index must be 3D, got shape {index.shape}")
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis}")
    if mode not in ("translucent", "first_hit"):
        raise ValueError(f"mode must be 'translucent' or 'first_hit', got {mode!r}")
    if level > 0 and (levels is None or len(levels) < level):
        raise ValueError(f"level {level} needs at least {level} entries in levels")
    if shading not in ("none", "boundary"):
        raise ValueError(f"shading must be 'none' or 'boundary', got {shading!r}")
    pm = _premultiplied(colors)
    sampler = _Sampler(index, pm, level, levels)
    f = sampler.factor
    media = _context_media(index, colors, float(context_alpha)) if mode == "translucent" and f <= 4 else None
    per_sample = mode == "translucent" and (shading == "boundary" or bool(outline))

    depth = index.shape[axis]
    lateral = [a for a in range(3) if a != axis]
    hh, ww = index.shape[lateral[0]], index.shape[lateral[1]]
    gh, gw = np.meshgrid(np.arange(hh, dtype=np.float64), np.arange(ww, dtype=np.float64), indexing="ij")
    base = np.zeros((hh * ww, 3))
    base[:, lateral[0]] = gh.ravel()
    base[:, lateral[1]] = gw.ravel()
    ray = np.zeros(3)
    ray[axis] = -1.0 if reverse else 1.0

    per_voxel = float(np.asarray(length_scale, dtype=np.float64)[axis])
    nsteps = max(int(np.floor(depth / relative_step_size + 0.5)), 1)
    h0 = depth / nsteps
    acc = np.zeros((hh * ww, 4))
    hit = np.zeros(hh * ww, bool)
    i = 0
    while i < nsteps:
        m = min(f, nsteps - i)
        t = (i + 0.5 * m) * h0
        pts = base.copy()
        pts[:, axis] = (depth - 0.5 - t) if reverse else (-0.5 + t)
        smp = sampler(pts)
        flat = np.zeros(len(pts), bool)
        if media is not None:
            vox = np.clip(np.floor(pts + 0.5).astype(np.int64), 0, np.array(index.shape) - 1) // 4
            medium = media[vox[:, 0], vox[:, 1], vox[:, 2]]
            flat = medium[:, 3] > 0.0
            smp[flat] = medium[flat]
        a = smp[:, 3]
        if mode == "translucent":
            live = (acc[:, 3] <= OPAQUE) & (a > 0.0)
            shaded = live & ~flat
            if per_sample and np.any(shaded):
                smp[shaded, :3] *= _boundary_factor(
                    index, pts[shaded], f, ray, axis, shading == "boundary", bool(outline)
                )[:, None]
            seg = m * h0 * per_voxel
            a_step = np.where(a >= 1.0, 1.0, 1.0 - np.power(np.clip(1.0 - a, 0.0, 1.0), seg))
            scale = np.divide(a_step, a, out=np.zeros_like(a), where=a > 0)
            rem = 1.0 - acc[:, 3]
            acc[live, :3] += (rem * scale)[live, None] * smp[live, :3]
            acc[live, 3] += (rem * a_step)[live]
        else:
            new = (~hit) & (a > threshold)
            if np.any(new):
                shade = _boundary_factor(index, pts[new], f, ray, axis, True, bool(outline))
                straight = smp[new, :3] / a[new, None]
                acc[new, :3] = straight * shade[:, None]
                acc[new, 3] = 1.0
                hit |= new
        i += m
    acc *= opacity
    return acc.reshape(hh, ww, 4)


def thumbnail(
    labels: Any,
    segment_ids: Any,
    rgba: Any,
    *,
    size: int = 96,
    axis: int = 0,
    background: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """A small picture of a recoloured label volume: :func:`raycast_reference` (translucent,
    opacity per voxel of the picture) of the volume sampled every ``ceil(max(shape) / size)``
    voxels, over ``background``.

    Parameters
    ----------
    labels : (Z, Y, X) integer array
        The label volume (0 = background), NumPy or lazy (dask, zarr); read at the sampled
        voxels only.
    segment_ids : (n,) integer
        Segments of ``rgba``; other segments are transparent.
    rgba : (n, 4) float
        Straight-alpha colours in [0, 1].
    size : int
        Longest side of the sampled volume, in [8, 1024].
    axis : int
        The axis the picture looks along.
    background : (r, g, b)
        In [0, 1].

    Returns
    -------
    (H, W, 3) uint8
        ``H, W`` the sampled sizes of the two other axes.

    Examples
    --------
    A red box in front of a faint green one, seen along z:

    >>> lab = np.zeros((8, 8, 8), np.uint32); lab[:4, 2:6, 2:6] = 70000; lab[4:, :, :] = 3
    >>> img = thumbnail(lab, [3, 70000], [[0, 1, 0, 0.05], [1, 0, 0, 1]], size=8)
    >>> img.shape, img[4, 4].tolist(), int(img[0, 0, 1]) > 0, int(img[0, 0, 0])
    ((8, 8, 3), [255, 0, 0], True, 0)
    """
    from .mixture import color_table, dense_index

    shape = tuple(int(n) for n in np.shape(labels))
    if len(shape) != 3:
        raise ValueError(f"labels must be 3D, got shape {shape}")
    size = int(size)
    if not 8 <= size <= 1024:
        raise ValueError(f"size must be in [8, 1024], got {size}")
    step = max(1, -(-max(shape) // size))
    # sliced before it is read: a lazy (dask, zarr) volume is read at the samples only
    sampled = np.ascontiguousarray(np.asarray(labels[::step, ::step, ::step]))
    if sampled.dtype.kind == "i":
        sampled = sampled.astype(np.uint64)
    dense = dense_index(sampled)
    colors = color_table(dense.ids, np.asarray(segment_ids).astype(np.uint64), np.asarray(rgba, np.float32))
    img = raycast_reference(dense.index, colors, axis=axis, context_alpha=0.0)
    rgb = img[..., :3] + (1.0 - img[..., 3:4]) * np.asarray(background, float)
    return np.clip(np.round(255 * rgb), 0, 255).astype(np.uint8)
