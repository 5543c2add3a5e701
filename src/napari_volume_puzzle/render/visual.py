"""A vispy visual that ray casts a dense label volume with a per-segment colour table.

The visual keeps the kinds of GPU data apart, so that a transfer-function edit
costs small uploads only:

* geometry (never changes with colours): the dense index volume (nearest sampling;
  RG8, two bytes per voxel, for up to 65535 segments, else RGB8, which drivers store in
  four) and, per coarse level, the label mixtures (one id texture of the same format +
  one RGBA8 weight texture);
* the colour table (``(n + 1, 4)`` RGBA32F, row-major, 4096 texels wide);
* the block textures (one texel per 4^3-voxel block): RGBA8 with the id of a
  single-id block and a run level, RGB8 with the invisible column runs along each
  axis; both depend on which segments have alpha 0.  They drive empty-space /
  transparent-space skipping and block-wise runs.

:meth:`LabelVolumeVisual.set_colors` uploads the table, and the block textures
when the set of visible blocks changed.

Coordinates follow vispy's ``VolumeVisual``: data ``(Z, Y, X)``, scene x = last
axis, voxel centres at integer coordinates, the proxy box spans ``-0.5 .. shape - 0.5``
and ``_compute_bounds`` reports ``0 .. shape`` like ``VolumeVisual`` does.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from vispy.gloo import IndexBuffer, Texture2D, Texture3D, VertexBuffer
from vispy.scene.visuals import create_visual_node
from vispy.visuals import Visual
from vispy.visuals.transforms import ChainTransform, STTransform

from .. import _validate as v
from . import _textures as tx
from ._limits import MODES, SHADINGS
from ._shaders import expand, load

__all__ = [
    "MODES",
    "SHADINGS",
    "LabelVolume",
    "LabelVolumeVisual",
    "PreparedColors",
    "PreparedGeometry",
    "levels_in_view",
    "prepare_geometry",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PreparedColors:
    """The block textures of one colour table, made with the geometry (see :func:`prepare_geometry`).

    Attributes
    ----------
    source : np.ndarray
        The colour table given (``set_data`` uses the rest only with this very array).
    table : np.ndarray
        ``source`` validated (:func:`._textures.check_colors`).
    block_vis, run_levels, columns, context : np.ndarray
        :func:`._textures.block_visibility`, the run levels of
        :func:`._textures.block_run_levels`, :func:`._textures.invisible_column_runs` and
        :func:`._textures.block_context` (for ``context_alpha``) of ``table``.
    context_alpha : float
        The faint limit ``context`` was made for.
    """

    source: np.ndarray
    table: np.ndarray
    block_vis: np.ndarray
    run_levels: np.ndarray
    columns: np.ndarray
    context: np.ndarray
    context_alpha: float


@dataclass(frozen=True)
class PreparedGeometry:
    """The CPU side of a dense index's geometry textures (see :func:`prepare_geometry`).

    Attributes
    ----------
    index : np.ndarray
        The validated dense index it was made from (``set_data`` accepts it only
        together with this very array).
    n_ids : int
        Largest dense id of ``index``.
    packed : np.ndarray
        ``(Z, Y, X, c)`` uint8: the index texture (:func:`._textures.pack_ids`: ``c`` = 2,
        a byte view of a uint16 ``index``, up to 65535 dense ids, else 3).
    blocks : _textures.BlockSegments
        Which ids each occupancy block holds.
    uniform_levels : np.ndarray
        Run levels of the single-id blocks (:func:`._textures.uniform_run_levels`).
    block_rgb : np.ndarray
        ``(bz, by, bx, 3)`` uint8: the packed ids of the single-id blocks.
    packed_levels : tuple of _textures.PackedLevel
        The coarse levels' texture images, if ``levels`` were given (else empty), packed
        from the first ``max_gpu_levels`` of them.
    levels_checked : tuple of (ids, weights, factor)
        All the levels as validated here: ``set_data`` given levels with these very ids
        arrays neither validates them again (a pass over every coarse voxel) nor, if it
        uploads as many, packs them again.
    max_gpu_levels : int
        How many levels the packed images are for.
    colors : PreparedColors or None
        The block textures of the colour table given, if one was.
    """

    index: np.ndarray
    n_ids: int
    packed: np.ndarray
    blocks: tx.BlockSegments
    uniform_levels: np.ndarray
    block_rgb: np.ndarray
    packed_levels: tuple[tx.PackedLevel, ...] = ()
    levels_checked: tuple[tuple[np.ndarray, np.ndarray, int], ...] = ()
    max_gpu_levels: int = 0
    colors: PreparedColors | None = None

    @property
    def level_ids(self) -> tuple[np.ndarray, ...]:
        """The ``ids`` arrays of the levels the packed images were made from."""
        return tuple(ids for ids, _, _ in self.levels_checked[: self.max_gpu_levels])


def prepare_geometry(
    index: np.ndarray,
    levels: Any = None,
    max_gpu_levels: int = 3,
    colors: np.ndarray | None = None,
    context_alpha: float = tx.CONTEXT_ALPHA,
) -> PreparedGeometry:
    """Everything :meth:`LabelVolumeVisual.set_data` computes from the index (and from
    the coarse ``levels`` it will be given, packed for a visual of ``max_gpu_levels``,
    and from the colour table ``colors`` it will be given, for a visual of
    ``context_alpha``), without GL.

    Safe in a worker thread (the numba kernels release the GIL and take
    :func:`napari_volume_puzzle._numba.parallel_section`); pass the result as
    ``set_data(index, prepared=...)`` (or ``LabelVolume(..., prepared=...)``) so that the
    GL thread only uploads. The drawn result is the same as without it.

    Raises
    ------
    ValueError
        As :meth:`LabelVolumeVisual.set_data` for an invalid index.
    """
    index = tx.check_index(index, "index")
    blocks = tx.block_segments(index)
    n_ids = int(index.max())
    checked_all = tx.check_levels(levels, index.shape, n_ids)
    checked = checked_all[:max_gpu_levels]
    packed_levels = _pack_levels(checked, n_ids)
    uniform_levels = tx.uniform_run_levels(blocks.uniform)
    prepared_colors = None
    if colors is not None:
        table = tx.check_colors(colors, n_ids, "colors")
        vis = tx.block_visibility(blocks, table)
        prepared_colors = PreparedColors(
            source=colors,
            table=table,
            block_vis=vis,
            run_levels=tx.block_run_levels(vis, blocks.uniform, uniform_levels),
            columns=tx.invisible_column_runs(vis),
            context=tx.block_context(blocks, table, context_alpha),
            context_alpha=float(context_alpha),
        )
    return PreparedGeometry(
        index=index,
        n_ids=n_ids,
        packed=tx.pack_ids(index, n_ids),
        blocks=blocks,
        uniform_levels=uniform_levels,
        block_rgb=tx.pack_rgb8(blocks.uniform),
        packed_levels=tuple(packed_levels),
        levels_checked=tuple(checked_all),
        max_gpu_levels=int(max_gpu_levels),
        colors=prepared_colors,
    )


def _validated_before(levels: Any, prepared: PreparedGeometry) -> bool:
    """Whether ``levels`` hold the very ids arrays ``prepared`` validated (nothing to check again)."""
    done = prepared.levels_checked
    if not done or levels is None:
        return False
    if hasattr(levels, "levels") and not isinstance(levels, (list, tuple)):
        levels = levels.levels
    try:
        raw = [lv.ids if hasattr(lv, "ids") else lv[0] for lv in levels]
    except (TypeError, IndexError, KeyError):
        return False
    return len(raw) == len(done) and all(a is b for a, (b, _, _) in zip(raw, done, strict=True))


def _pack_levels(checked: list, n_ids: int) -> list[tx.PackedLevel]:
    """Texture images of validated levels, finest first, stopping at one too wide for a texture."""
    packed = []
    for ids, weights, factor in checked:
        try:
            packed.append(tx.pack_level(ids, weights, factor, n_ids))
        except ValueError as exc:  # too wide for a texture: stop at the finer levels
            logger.warning("%s; coarse levels from factor %d on are not uploaded", exc, factor)
            break
    return packed


#: texture (format, internal format) of the packed id images by bytes per id; RG8 goes as
#: the unsized GL_RG (with unsigned bytes, stored as RG8): vispy 0.17 maps "rg8" to a
#: wrong GL enum (GL_INVALID_VALUE)
_ID_FORMATS = {2: ("rg", None), 3: ("rgb", "rgb8")}


def _set_id_texture(texture: Texture3D, image: np.ndarray) -> None:
    """Upload a packed id image (:func:`._textures.pack_ids`), switching the format if needed."""
    fmt, internal = _ID_FORMATS[image.shape[-1]]
    if texture.format != fmt:
        texture.resize(image.shape, format=fmt, internalformat=internal)
    texture.set_data(image)


#: GLSL decoding a context texel ``ctx`` (``_textures.block_context``): whether the block
#: is faint context, the edge of its cube in voxels, and the cube's alpha
_CONTEXT_DECODE = """float ctx_code = floor(ctx.a * 255.0 + 0.5);
float faint = float(ctx_code > 3.5);
float ctx_size = u_block * exp2(ctx_code - 4.0 * floor(ctx_code / 4.0));
float ctx_a = floor(ctx_code / 4.0) / u_context_steps * u_context_alpha;"""


def _level_uniforms(max_levels: int) -> str:
    """Declarations of the samplers and shapes of coarse levels ``1..max_levels``."""
    template = load("label_volume_level_uniforms.glsl")
    return "".join(expand(template, level=lv) for lv in range(1, max_levels + 1))


def _march_source(
    n_levels: int,
    mode: str,
    skip_empty: bool = True,
    shading: bool = False,
    outline: bool = False,
    context: bool = False,
) -> str:
    """One marching loop per level ``0..n_levels`` with the compositing of ``mode``.

    Only the levels actually uploaded get a loop: a software rasteriser runs every
    loop body at least once, so unused loops would still cost texture fetches.
    ``skip_empty=False`` leaves out the block tests (for volumes whose blocks are
    all visible and mixed, where they would only cost two fetches per sample);
    with them, level 0 marches in block-wise runs (label_volume_march0.glsl) and
    the coarse levels skip invisible blocks (label_volume_skip.glsl).
    ``shading`` / ``outline`` (translucent only): each visible sample's colour is
    scaled by the boundary factor (label_volume_shade_translucent.glsl), and visible
    single-id blocks are no longer taken as runs.
    ``context`` (translucent only): level 0, and each coarse level whose voxels nest
    inside blocks, first takes the blocks of faint context ahead of the ray as runs of
    their mean medium (:func:`._textures.block_context`), one fetch per cube, in an
    inner loop (label_volume_faint_runs.glsl); the level's own step then never meets
    a faint sample.
    """
    per_sample = mode == "translucent" and (shading or outline)
    if mode == "translucent":
        shade = (
            expand(load("label_volume_shade_translucent.glsl"), shading=_flag(shading), outline=_flag(outline))
            if per_sample
            else ""
        )
        composite = expand(load("label_volume_composite_translucent.glsl"), shade=shade)
        flat = expand(load("label_volume_composite_translucent.glsl"), shade="")
    else:
        composite = flat = expand(load(f"label_volume_composite_{mode}.glsl"))
    run_guard = "m = smp.a > 0.0 ? 1.0 : m;" if per_sample else ""
    context = context and mode == "translucent"
    skip = expand(load("label_volume_skip.glsl"))
    march = load("label_volume_march.glsl")
    loops = []
    for lv in range(n_levels + 1):
        factor = 2**lv
        nests = factor <= tx.OCCUPANCY_BLOCK  # the level's voxels nest inside blocks
        faint = (
            expand(
                load("label_volume_faint_runs.glsl"), level=lv, factor=factor, decode=_CONTEXT_DECODE, composite=flat
            )
            if context and nests
            else ""
        )
        if lv == 0 and skip_empty:
            loops.append(
                expand(load("label_volume_march0.glsl"), composite=composite, run_guard=run_guard, faint_runs=faint)
            )
            continue
        if lv == 0:
            sample = "sample_level0(p)"
        else:
            sample = f"sample_mixture(u_ids_{lv}, u_wts_{lv}, u_lshape_{lv}, {factor}.0, u_groups_{lv}, p)"
        loops.append(
            expand(
                march,
                level=lv,
                factor=factor,
                sample=sample,
                faint_runs=faint,
                skip=skip if skip_empty and 1 < factor <= tx.OCCUPANCY_BLOCK else "",
                composite=composite,
            )
        )
    return "".join(loops)


def _flag(value: bool) -> str:
    """A GLSL float literal for a compile-time switch."""
    return "1.0" if value else "0.0"


def _fragment_source(
    mode: str,
    n_levels: int,
    skip_empty: bool,
    max_levels: int,
    shading: bool = False,
    outline: bool = False,
    context: bool = False,
) -> str:
    """The fragment shader of one variant, as handed to vispy.

    Parameters
    ----------
    mode : {"translucent", "first_hit"}
        Compositing and output.
    n_levels : int
        Coarse levels that get a marching loop (``0 <= n_levels <= max_levels``).
    skip_empty : bool
        Compile in block-wise runs at level 0 and skipping at coarse levels.
    max_levels : int
        Coarse levels whose samplers are declared (``max_gpu_levels``).
    shading : bool
        Translucent mode: boundary shading of every sample (first hit always shades).
    outline : bool
        Darken samples (translucent) or hits (first hit) at a lateral boundary
        between two segments.
    context : bool
        Translucent mode: blocks of faint context as one run of their mean medium.

    Returns
    -------
    str
        GLSL whose only template variable left is vispy's ``$to_camera``.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not 0 <= n_levels <= max_levels:
        raise ValueError(f"n_levels must be in 0..{max_levels}, got {n_levels}")
    if mode == "first_hit":
        finish = expand(load("label_volume_finish_first_hit.glsl"), outline=_flag(outline))
    else:
        finish = expand(load(f"label_volume_finish_{mode}.glsl"))
    return expand(
        load("label_volume.frag"),
        level_uniforms=_level_uniforms(max_levels),
        level_march=_march_source(n_levels, mode, skip_empty, shading, outline, context),
        finish=finish,
    )


#: homogeneous images of this affine frame give the orientation of a transform
_FRAME = np.array([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0]])


def face_culling(to_framebuffer: Any) -> str | bool:
    """The GL face culling that leaves only the box faces the rays start from.

    Each pixel is shaded by the far (back-facing) side of the box; a fragment of the near
    side would only find an empty chord and discard itself, at the cost of its whole
    set-up (under llvmpipe, at 800 x 800, 35-40 % of a first-hit frame of a dense 512^3
    volume). Whether GL calls the far side "front" or "back" depends on the winding
    that the transform leaves on screen: it flips with the sign of the determinant of
    the visual -> framebuffer map in homogeneous coordinates (a mirror, a negative
    scale, a flipped camera axis), the same sign at every point in front of the eye.

    Parameters
    ----------
    to_framebuffer : vispy transform
        Visual (index) -> framebuffer, linear in homogeneous coordinates (vispy's
        matrix, scale-translate, perspective and chain transforms are).

    Returns
    -------
    str or bool
        ``"back"`` or ``"front"`` (vispy's ``cull_face`` state), or ``False`` (no
        culling: both sides drawn, the near one discarding itself) where the transform
        is degenerate or cannot be evaluated.
    """
    try:
        img = np.asarray(to_framebuffer.map(_FRAME), float)
    except (ValueError, TypeError, ZeroDivisionError, np.linalg.LinAlgError):  # pragma: no cover - exotic transform
        return False
    if img.shape != (4, 4) or not np.all(np.isfinite(img)):
        return False
    # scaling a coordinate by a positive factor keeps the sign (framebuffer depth is tiny
    # next to pixel coordinates)
    size = np.abs(img).max(axis=0)
    if not np.all(size > 0.0):
        return False
    det = float(np.linalg.det(img / size))
    if not abs(det) > 1e-9:
        return False
    # det(_FRAME) = -1: the far side is GL's front where the map reverses orientation
    return "front" if det > 0.0 else "back"


def levels_in_view(to_framebuffer: Any, shape: tuple[int, int, int], n_levels: int) -> int:
    """The coarsest level that the automatic level choice can take anywhere in the box.

    The shader takes level ``clamp(floor(log2(f) + 0.5), 0, n_levels)`` at a sample
    whose screen footprint is ``f`` level-0 voxels per framebuffer pixel. ``f`` is an
    affine function of the depth (constant for orthographic views), so over the box
    it is largest at a corner; this evaluates it there, with a 2 % margin.

    Parameters
    ----------
    to_framebuffer : vispy transform
        Visual (data, level-0 voxel) coordinates to framebuffer pixels, with ``imap``.
    shape : tuple of int
        ``(Z, Y, X)`` level-0 voxels.
    n_levels : int
        Coarse levels available.

    Returns
    -------
    int
        In ``0..n_levels``; ``n_levels`` where it cannot tell (a corner behind the eye,
        a degenerate transform).
    """
    if n_levels <= 0:
        return 0
    z, y, x = shape
    corners = np.array(
        [[cx, cy, cz, 1.0] for cz in (-0.5, z - 0.5) for cy in (-0.5, y - 0.5) for cx in (-0.5, x - 0.5)]
    )
    try:
        fb = np.asarray(to_framebuffer.map(corners), float)
        w = fb[:, 3:4]
        if not np.all(np.isfinite(fb)) or np.any(w <= 0.0):
            return n_levels
        fb = fb / w
        footprint = np.zeros(len(corners))
        for axis in (0, 1):  # one framebuffer pixel along x, then y, at the same depth
            step = fb.copy()
            step[:, axis] += 1.0
            moved = np.asarray(to_framebuffer.imap(step), float)
            d = moved[:, :3] / moved[:, 3:4] - corners[:, :3]
            footprint = np.maximum(footprint, np.linalg.norm(d, axis=1))
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):  # pragma: no cover - singular view
        return n_levels
    f = float(np.max(footprint)) * 1.02
    if not np.isfinite(f):
        return n_levels
    if f <= 0.0:
        return 0
    return int(min(max(np.floor(np.log2(f) + 0.5), 0), n_levels))


def _box_vertices(shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the volume's box and a triangle strip over its six faces.

    Parameters
    ----------
    shape : tuple of int
        ``(Z, Y, X)``.

    Returns
    -------
    positions : np.ndarray
        ``(8, 3)`` float32 ``(x, y, z)`` corners, ``-0.5`` and ``size - 0.5`` per axis.
    strip : np.ndarray
        ``(14,)`` uint32 vertex indices of one strip covering all faces.
    """
    z, y, x = shape
    lo = -0.5
    hx, hy, hz = x - 0.5, y - 0.5, z - 0.5
    # corner c has bit 0 -> x high, bit 1 -> y high, bit 2 -> z high
    pos = np.array(
        [[hx if c & 1 else lo, hy if c & 2 else lo, hz if c & 4 else lo] for c in range(8)],
        dtype=np.float32,
    )
    # a 14-index strip that visits all 12 triangles of a cube
    strip = np.array([3, 2, 7, 6, 4, 2, 0, 3, 1, 7, 5, 4, 1, 0], dtype=np.uint32)
    return pos, strip


class LabelVolumeVisual(Visual):
    """Ray-cast label volume: exact ids at level 0, label mixtures at coarse levels.

    Parameters
    ----------
    index : np.ndarray
        ``(Z, Y, X)`` integer dense index, 0 = background, ``1..n`` segments
        (at most ``2**24 - 1``).
    colors : np.ndarray
        ``(m, 4)`` float RGBA in ``[0, 1]``, ``m >= max(index) + 1``; row 0 is
        background and always transparent; straight alpha, alpha = opacity per
        reference thickness (see ``length_scale``; by default one level-0 voxel).
    levels : sequence of (ids, weights, factor), optional
        Coarse mixture levels, finest first, factors ``2, 4, 8, ...``;
        ``ids`` / ``weights`` ``(ceil(Z/f), ceil(Y/f), ceil(X/f), K)`` (dense ids,
        uint8 weights with 255 = whole coarse voxel). ``mixture.MixtureLevel``
        objects or a ``MixturePyramid`` work too.
    mode : {"translucent", "first_hit"}
        Front-to-back accumulation (opacity corrected for the step length, rays
        stop above alpha 0.99), or the first sample whose alpha exceeds
        :attr:`threshold` (default 0), drawn opaque and shaded with
        ``0.3 + 0.7 |cos|`` between the view ray and the gradient of the hit
        segment's indicator field (1 where the level-0 id is the hit's, central
        differences ``+-2**level`` voxels away; flat lit where it is zero).
    relative_step_size : float
        Ray step in level-0 voxels (coarse samples step ``2**level`` times as far).
    level : int, optional
        ``None``: per-sample level from the screen footprint of a voxel; an int
        forces that level (clamped to the uploaded levels).
    opacity : float
        Global multiplier of the output alpha.
    max_gpu_levels : int
        At most this many coarse levels (the finest ones) are uploaded; each takes
        two texture units.
    length_scale : (float, float, float)
        The opacity unit: reference thicknesses per level-0 voxel along ``(z, y, x)``.
        A ray interval of ``L`` voxels along the unit direction ``d`` (voxel space)
        spans ``L * |length_scale * d|`` thicknesses, and a segment of alpha ``a``
        takes ``1 - (1 - a)**thicknesses`` of what is left. ``(1, 1, 1)`` (default):
        opacity per voxel; ``voxel_size / T`` for a physical reference thickness
        ``T``, which also accounts for anisotropic voxels.
    shading : {"none", "boundary"}
        Translucent mode: flat colours, or each sample shaded by its segment's
        boundary normal (see :attr:`shading`).
    outline : bool
        Darken samples next to another segment across a lateral axis (see :attr:`outline`).
    voxel_factor : int
        ``f >= 1``: ``index`` is a reduced level 0, each of its voxels standing for an
        ``f x f x f`` block of the data (see :mod:`.gpu`); the visual draws it in data
        coordinates (index voxel ``i`` is centred on ``f * i + (f - 1) / 2``), so the box
        and the transform are those of the full volume. ``length_scale`` stays per
        *index* voxel.

    Notes
    -----
    GPU layout: index volume RG8 3D texture (2 bytes / voxel; RGB8 above 65535
    dense ids, stored in 4 bytes / voxel); block texture
    RGBA8 3D, one texel per 4^3-voxel block (rgb = id of a single-id block, a =
    run level, see ``_textures.block_run_levels``); colour table RGBA32F 2D
    texture 4096 wide (16 bytes / segment); per coarse level one RG8 / RGB8 texture
    with the K slots side by side along x and one RGBA8 weight texture.  Only
    :meth:`set_colors` runs on a transfer-function edit: it uploads the table and,
    when the set of visible blocks changed, the block textures (4 + 3 bytes /
    block).  Level-0 rays take invisible blocks (empty or all segments at alpha
    0) and single-id blocks, merged into aligned cubes of such blocks (and, for
    invisible ones, into columns along the ray's dominant axis), as one run of
    equal samples composited in closed form (the image is that of sampling each
    lattice point); coarse levels skip invisible blocks.  This is compiled in
    only where it pays (``_textures.runs_pay``: at least 5 % of the blocks empty or
    invisible, or in translucent mode a third of them in large single-id cubes of
    faint segments; off again below 1 % and a quarter), decided again on each colour
    table, mode or opacity unit (a change recompiles once).  The shader is
    specialised (recompiled, a noticeable pause on software GL such as llvmpipe)
    when the mode or the number of uploaded levels changes.

    The output is straight-alpha colour with the usual ``translucent`` blending;
    ``gl_FragDepth`` is the first contributing sample (translucent) or the hit.
    Clipping planes are not supported.
    """

    _shaders: ClassVar[dict[str, str]] = {"vertex": expand(load("label_volume.vert"))}

    def __init__(
        self,
        index: np.ndarray,
        colors: np.ndarray,
        levels: Any = None,
        *,
        mode: str = "translucent",
        relative_step_size: float = 0.8,
        level: int | None = None,
        opacity: float = 1.0,
        max_gpu_levels: int = 3,
        length_scale: Any = (1.0, 1.0, 1.0),
        prepared: PreparedGeometry | None = None,
        shading: str = "none",
        outline: bool = False,
        voxel_factor: int = 1,
        context_alpha: float = tx.CONTEXT_ALPHA,
    ) -> None:
        try:
            max_gpu_levels = int(max_gpu_levels)
        except (TypeError, ValueError):
            raise ValueError(f"max_gpu_levels must be an integer, got {max_gpu_levels!r}") from None
        if not 0 <= max_gpu_levels <= 12:
            raise ValueError(f"max_gpu_levels must be in 0..12, got {max_gpu_levels}")
        self._max_gpu_levels = max_gpu_levels
        self._vol_shape: tuple[int, int, int] = (0, 0, 0)
        self._voxel_factor = 1
        self._voxel_transform = STTransform()
        self._set_voxel_factor(v.as_int(voxel_factor, "voxel_factor", low=1))  # before the first transforms
        self._n_ids = 0
        self._need_vertex_update = True
        self._mode = "translucent"
        self._level: int | None = None
        self._global_opacity = 1.0
        self._relative_step_size = 0.8
        self._threshold = 0.0
        self._n_levels = 0
        self._drawn_levels = 0  # coarse levels with a marching loop in the shader
        self._shading = "none"
        self._outline = False
        # (mode, n_levels, skip_empty, shading, outline, context) the fragment shader is
        # specialised for
        self._shader_key: tuple[str, int, bool, bool, bool, bool] = ("translucent", 0, True, False, False, False)
        self._skip_empty = True
        self._context_alpha = v.as_float(context_alpha, "context_alpha", low=0.0, high=1.0)
        self._context: np.ndarray | None = None  # the uploaded block_context image
        self._context_scratch: dict[str, np.ndarray] = {}  # block_context's work arrays
        self._context_any = False  # some block is faint context
        self._context_stale = False  # a first-hit table's context is not made yet
        self._large_single: tuple[np.ndarray, np.ndarray] | None = None  # _textures.large_single_counts
        self._length_scale = (1.0, 1.0, 1.0)

        self._table_len = 0
        self._vertices = VertexBuffer()
        # textures are created on first data; placeholders keep samplers bound
        self._index_tex = Texture3D(
            np.zeros((1, 1, 1, 3), np.uint8), interpolation="nearest", wrapping="clamp_to_edge", internalformat="rgb8"
        )
        self._block_tex = Texture3D(
            np.zeros((1, 1, 1, 4), np.uint8), interpolation="nearest", wrapping="clamp_to_edge", internalformat="rgba8"
        )
        self._column_tex = Texture3D(
            np.zeros((1, 1, 1, 3), np.uint8), interpolation="nearest", wrapping="clamp_to_edge", internalformat="rgb8"
        )
        self._context_tex = Texture3D(
            np.zeros((1, 1, 1, 4), np.uint8), interpolation="nearest", wrapping="clamp_to_edge", internalformat="rgba8"
        )
        self._blocks: tx.BlockSegments | None = None
        self._block_rgba: np.ndarray | None = None  # (bz, by, bx, 4): single id bytes, visibility
        self._block_vis: np.ndarray | None = None
        self._uniform_levels: np.ndarray | None = None
        self._table: np.ndarray | None = None
        self._table_buffers: list[np.ndarray] = []  # set_colors' padded tables, reused in turn
        self._table_tex = Texture2D(
            np.zeros((1, 1, 4), np.float32), interpolation="nearest", wrapping="clamp_to_edge", internalformat="rgba32f"
        )
        self._level_tex: list[tuple[Texture3D, Texture3D]] = []
        for _ in range(max_gpu_levels):
            ids = Texture3D(
                np.zeros((1, 1, 4, 3), np.uint8),
                interpolation="nearest",
                wrapping="clamp_to_edge",
                internalformat="rgb8",
            )
            wts = Texture3D(
                np.zeros((1, 1, 1, 4), np.uint8),
                interpolation="nearest",
                wrapping="clamp_to_edge",
                internalformat="rgba8",
            )
            self._level_tex.append((ids, wts))

        Visual.__init__(self, vcode=self._shaders["vertex"], fcode=self._fragment_code(self._shader_key))
        self._index_buffer = IndexBuffer()
        prog = self.shared_program
        prog["a_position"] = self._vertices
        prog["u_index"] = self._index_tex
        prog["u_blocks"] = self._block_tex
        prog["u_columns"] = self._column_tex
        prog["u_context"] = self._context_tex
        prog["u_context_alpha"] = max(self._context_alpha, 1e-6)
        prog["u_context_steps"] = float(tx.CONTEXT_STEPS)
        prog["u_table"] = self._table_tex
        prog["u_block"] = float(tx.OCCUPANCY_BLOCK)
        for lv, (ids, wts) in enumerate(self._level_tex, start=1):
            prog[f"u_ids_{lv}"] = ids
            prog[f"u_wts_{lv}"] = wts
            prog[f"u_lshape_{lv}"] = (1.0, 1.0, 1.0)
            prog[f"u_groups_{lv}"] = 1.0
        self._draw_mode = "triangle_strip"
        # each draw culls the near side of the box for its view (face_culling); the
        # fragments of a near side that is still drawn discard themselves
        self.set_gl_state("translucent", cull_face=False)

        self.set_data(index, levels=levels, colors=colors, prepared=prepared, voxel_factor=voxel_factor)
        self.mode = mode
        self.shading = shading
        self.outline = outline
        self.relative_step_size = relative_step_size
        self.length_scale = length_scale
        self.level = level
        # not through the property: on the scene node, `opacity` is vispy's node
        # opacity (an alpha filter), see LabelVolume below
        self._set_global_opacity(opacity)
        self.threshold = 0.0
        self.freeze()

    # ------------------------------------------------------------------ data
    def set_data(
        self,
        index: np.ndarray,
        levels: Any = None,
        colors: np.ndarray | None = None,
        *,
        prepared: PreparedGeometry | None = None,
        voxel_factor: int | None = None,
    ) -> None:
        """Replace the label volume (and optionally the mixture levels and colours).

        Parameters
        ----------
        index : np.ndarray
            ``(Z, Y, X)`` integer dense index (see the class docstring).
        levels : sequence of (ids, weights, factor), optional
            Coarse mixture levels for this volume; ``None`` removes coarse levels.
        colors : np.ndarray, optional
            New ``(m, 4)`` colour table; ``None`` keeps the current one, which must
            then still cover the new ids.
        prepared : PreparedGeometry, optional
            :func:`prepare_geometry` of this very ``index`` (made in a worker, say): the
            packing and block analysis are taken from it instead of being redone here.
        voxel_factor : int, optional
            Data voxels per index voxel along each axis (see the class docstring);
            ``None`` keeps the current one.

        Raises
        ------
        ValueError
            If an argument has the wrong shape, dtype or value range.
        """
        vfactor = self._voxel_factor if voxel_factor is None else v.as_int(voxel_factor, "voxel_factor", low=1)
        if prepared is not None:
            if not isinstance(prepared, PreparedGeometry) or prepared.index is not index:
                raise ValueError("prepared must be prepare_geometry(index) of this very index array")
            n_ids = prepared.n_ids
        else:
            prepared = prepare_geometry(index)
            index, n_ids = prepared.index, prepared.n_ids
        validated = _validated_before(levels, prepared)
        checked = list(prepared.levels_checked) if validated else tx.check_levels(levels, index.shape, n_ids)
        pre = prepared.colors
        if pre is not None and not (colors is pre.source and pre.context_alpha == self._context_alpha):
            pre = None  # made for another table (or faint limit): computed here
        if pre is not None:
            table = pre.table
        elif colors is not None:
            table = tx.check_colors(colors, n_ids, "colors")
        elif self._table is None or self._table_rows < n_ids + 1:
            raise ValueError(
                f"index uses dense ids up to {n_ids} but the current colour table has "
                f"{self._table_rows} rows: pass colors= with at least {n_ids + 1} rows"
            )
        else:
            table = self._table
        if len(checked) > self._max_gpu_levels:
            logger.info("uploading %d of %d coarse levels (max_gpu_levels)", self._max_gpu_levels, len(checked))
        checked = checked[: self._max_gpu_levels]
        # the levels prepare_geometry packed, as many as uploaded here: its images
        same = validated and len(checked) == len(prepared.level_ids)
        packed = list(prepared.packed_levels) if same else _pack_levels(checked, n_ids)

        # geometry textures
        _set_id_texture(self._index_tex, prepared.packed)
        blocks = prepared.blocks
        self._blocks = blocks
        self._uniform_levels = prepared.uniform_levels
        self._block_rgba = np.zeros(blocks.shape + (4,), np.uint8)
        self._block_rgba[..., :3] = prepared.block_rgb
        # whether block runs pay is decided with each table (_choose_runs); the
        # geometry's part of it: the large single-id cubes of each segment
        self._large_single = tx.large_single_counts(blocks.uniform, prepared.uniform_levels, n_ids)
        self._block_vis = None
        self._context = None  # the new blocks' context image comes with the table
        self._context_scratch = {}
        for lv, pl in enumerate(packed, start=1):
            ids_tex, wts_tex = self._level_tex[lv - 1]
            _set_id_texture(ids_tex, pl.ids)
            wts_tex.set_data(pl.weights)
            self.shared_program[f"u_lshape_{lv}"] = (float(pl.shape[2]), float(pl.shape[1]), float(pl.shape[0]))
            self.shared_program[f"u_groups_{lv}"] = float(pl.groups)
        self._n_levels = len(packed)
        # until a view culls them (_cull_levels, at its next draw): every uploaded level
        self._drawn_levels = self._n_levels
        self.shared_program["u_n_levels"] = float(self._n_levels)
        self._update_shader()
        z, y, x = index.shape
        self.shared_program["u_shape"] = (float(x), float(y), float(z))
        occ_shape = tuple(-(-s // tx.OCCUPANCY_BLOCK) for s in index.shape)
        self.shared_program["u_occ_shape"] = (float(occ_shape[2]), float(occ_shape[1]), float(occ_shape[0]))
        self._n_ids = n_ids
        if tuple(index.shape) != self._vol_shape:
            self._vol_shape = (int(z), int(y), int(x))
            self._need_vertex_update = True
        if vfactor != self._voxel_factor:
            self._set_voxel_factor(vfactor)
            for view in list(self._vshare.views):  # the transforms are set once per view
                self._prepare_transforms(view)
        self._upload_table(table, pre)
        self.update()

    def _set_voxel_factor(self, factor: int) -> None:
        self._voxel_factor = factor
        self._voxel_transform = STTransform(scale=(factor,) * 3, translate=((factor - 1) / 2,) * 3)

    @property
    def voxel_factor(self) -> int:
        """Data voxels per index voxel along each axis (1: the index is the full volume)."""
        return self._voxel_factor

    @property
    def _table_rows(self) -> int:
        return self._table_len

    def set_colors(self, colors: np.ndarray) -> None:
        """Replace the colour table; uploads only small tables, never the volume.

        Uploads the table texture and, when it changed, the block-visibility
        texture (1 byte per block: does the block hold a segment with alpha > 0),
        computed from the per-block segment lists of :meth:`set_data`.

        Parameters
        ----------
        colors : np.ndarray
            ``(m, 4)`` float RGBA in ``[0, 1]`` (straight alpha, alpha per level-0
            voxel length), ``m >= n + 1`` for the current volume's largest dense id
            ``n``; row 0 is ignored (background is transparent).
        """
        # this method's own two padded buffers in turn (never one a caller handed in,
        # nor the one of the table shown)
        shown = None if self._table is None else self._table.base
        spare = next((b for b in self._table_buffers if b is not shown), None)
        table = tx.check_colors(colors, self._n_ids, "colors", out=spare)
        buffer = table.base  # check_colors gives a view of its padded buffer
        if isinstance(buffer, np.ndarray) and buffer is not spare:
            self._table_buffers = [b for b in self._table_buffers if b is shown] + [buffer]
        self._upload_table(table)
        self.update()

    def _upload_table(self, table: np.ndarray, pre: PreparedColors | None = None) -> None:
        img = tx.table_image(table)
        self._table_tex.set_data(img)
        self.shared_program["u_table_size"] = (float(img.shape[1]), float(img.shape[0]))
        self._table_len = table.shape[0]
        self._table = table
        # transfer-function-aware skipping: blocks whose segments are all at alpha 0
        blocks, block_rgba, uniform_levels = self._blocks, self._block_rgba, self._uniform_levels
        # set_data (run by __init__) computes all three before any table is uploaded
        assert blocks is not None and block_rgba is not None and uniform_levels is not None
        vis = pre.block_vis if pre is not None else tx.block_visibility(blocks, table)
        if self._block_vis is None or not np.array_equal(vis, self._block_vis):
            block_rgba[..., 3] = (
                pre.run_levels if pre is not None else tx.block_run_levels(vis, blocks.uniform, uniform_levels)
            )
            self._block_tex.set_data(block_rgba)
            self._column_tex.set_data(pre.columns if pre is not None else tx.invisible_column_runs(vis))
            self._block_vis = vis
        self._choose_runs()
        self._upload_context(table, None if pre is None else pre.context)

    def _choose_runs(self) -> None:
        """Compile the block runs in or out for the current table, mode and opacity unit."""
        if self._block_vis is None or self._table is None or self._large_single is None:
            return
        want = tx.runs_pay(
            self._block_vis,
            self._large_single,
            self._table,
            self._mode,
            float(np.mean(self._length_scale)),
            self._skip_empty,
        )
        if want != self._skip_empty:
            self._skip_empty = want
            self._update_shader()

    def _upload_context(self, table: np.ndarray, ctx: np.ndarray | None = None) -> None:
        """Faint context (``_textures.block_context``, or ``ctx`` made before): upload its
        image when it changed."""
        assert self._blocks is not None
        if ctx is None:
            if self._mode == "first_hit":  # never sampled there: made when translucent comes back
                self._context_stale = True
                return
            ctx = tx.block_context(self._blocks, table, self._context_alpha, self._context_scratch)
        self._context_stale = False
        faint = bool(ctx[..., 3].any())
        # with no faint block now nor before, the texture is not sampled: nothing to upload
        if (faint or self._context_any) and (self._context is None or not np.array_equal(ctx, self._context)):
            self._context_tex.set_data(ctx)
            self._context = ctx
        if faint != self._context_any:
            self._context_any = faint
            self._update_shader()

    # ------------------------------------------------------------ properties
    @property
    def context_alpha(self) -> float:
        """Table alpha at or below which segments are faint context (0: off).

        In translucent mode, while some segment is brighter, a block whose segments
        are all faint is drawn as one run of its mean medium
        (:func:`._textures.block_context`): one step per block through a faint haze.
        """
        return self._context_alpha

    @context_alpha.setter
    def context_alpha(self, value: float) -> None:
        self._context_alpha = v.as_float(value, "context_alpha", low=0.0, high=1.0)
        self.shared_program["u_context_alpha"] = max(self._context_alpha, 1e-6)
        if self._table is not None:
            self._upload_context(self._table)
        self.update()

    @property
    def mode(self) -> str:
        """``"translucent"`` (front-to-back accumulation) or ``"first_hit"``."""
        return self._mode

    @mode.setter
    def mode(self, value: str) -> None:
        self._mode = v.as_choice(value, "mode", MODES)
        if self._mode == "translucent" and self._context_stale and self._table is not None:
            self._upload_context(self._table)
        self._choose_runs()
        self._update_shader()

    @property
    def shading(self) -> str:
        """Translucent mode: ``"none"`` (flat colours) or ``"boundary"``.

        ``"boundary"`` scales each sample's colour by a headlight term, ``0.3 + 0.7
        |cos|`` between the view ray and the gradient of the sample's segment
        indicator (central differences at +-1 level-0 voxel, +-f at a coarse level
        of factor f), which is nonzero only next to the segment's boundary; 1 inside.
        First-hit mode always shades this way.  Costs six id fetches per visible
        sample and turns off the block-wise runs of visible single-id blocks.
        """
        return self._shading

    @shading.setter
    def shading(self, value: str) -> None:
        self._shading = v.as_choice(value, "shading", SHADINGS)
        self._update_shader()

    @property
    def outline(self) -> bool:
        """Darken (times 0.4) samples next to another segment across a lateral axis.

        Lateral: any axis but the view ray's dominant one; a neighbour of background
        is no outline. Both modes; default off.
        """
        return self._outline

    @outline.setter
    def outline(self, value: bool) -> None:
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"outline must be True or False, got {value!r}")
        self._outline = bool(value)
        self._update_shader()

    def _fragment_code(self, key: tuple[str, int, bool, bool, bool, bool]) -> str:
        mode, n_levels, skip_empty, shading, outline, context = key
        return _fragment_source(
            mode, n_levels, skip_empty, self._max_gpu_levels, shading=shading, outline=outline, context=context
        )

    def _update_shader(self, redraw: bool = True) -> None:
        """Specialise the fragment shader for the mode, drawn level count, skipping, shading
        and outline (``redraw=False`` from within a draw)."""
        shading = self._mode == "translucent" and self._shading == "boundary"
        context = self._mode == "translucent" and self._context_any
        key = (self._mode, self._drawn_levels, self._skip_empty, shading, self._outline, context)
        if key == self._shader_key:
            return
        self._shader_key = key
        # replaces the code of every program (this visual's views too); vispy keeps
        # the $to_camera function assigned to each and recompiles on the next draw
        self.shared_program.frag = self._fragment_code(key)
        if redraw:
            self.update()

    @property
    def level(self) -> int | None:
        """Forced level (int) or ``None`` for the automatic per-sample level."""
        return self._level

    @level.setter
    def level(self, value: int | None) -> None:
        if value is None:
            self._level = None
            self.shared_program["u_forced_level"] = -1.0
        else:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"level must be None or an integer >= 0, got {value!r}")
            self._level = int(value)
            self.shared_program["u_forced_level"] = float(value)
        self.update()  # the next draw compiles in the loops this level needs (_cull_levels)

    @property
    def n_levels(self) -> int:
        """Number of coarse levels on the GPU (levels ``1..n_levels`` can be drawn)."""
        return self._n_levels

    @property
    def opacity(self) -> float:
        """Global multiplier of the output alpha, in ``[0, 1]``."""
        return self._global_opacity

    @opacity.setter
    def opacity(self, value: float) -> None:
        self._set_global_opacity(value)

    def _set_global_opacity(self, value: float) -> None:
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"opacity must be a number in [0, 1], got {value!r}") from None
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"opacity must be in [0, 1], got {value}")
        self._global_opacity = value
        self.shared_program["u_opacity"] = value
        self.update()

    @property
    def relative_step_size(self) -> float:
        """Ray step in level-0 voxels (> 0)."""
        return self._relative_step_size

    @relative_step_size.setter
    def relative_step_size(self, value: float) -> None:
        value = float(value)
        if not value > 0.0 or not np.isfinite(value):
            raise ValueError(f"relative_step_size must be a positive number, got {value}")
        if value < 0.05:
            logger.warning("relative_step_size %.3g is very small; clipping to 0.05", value)
            value = 0.05
        self._relative_step_size = value
        self.shared_program["u_relative_step_size"] = value
        self.update()

    @property
    def length_scale(self) -> tuple[float, float, float]:
        """Reference thicknesses per level-0 voxel along ``(z, y, x)`` (the opacity unit)."""
        return self._length_scale

    @length_scale.setter
    def length_scale(self, value: Any) -> None:
        from .. import _validate as v

        zyx = v.as_positive_triple(value, "length_scale")
        self._length_scale = (float(zyx[0]), float(zyx[1]), float(zyx[2]))
        self.shared_program["u_length_scale"] = self._length_scale[::-1]  # shader order x, y, z
        self._choose_runs()
        self.update()

    @property
    def threshold(self) -> float:
        """First-hit mode: a sample counts as a hit when its alpha exceeds this."""
        return self._threshold

    @threshold.setter
    def threshold(self, value: float) -> None:
        value = float(value)
        if not 0.0 <= value < 1.0:
            raise ValueError(f"threshold must be in [0, 1), got {value}")
        self._threshold = value
        self.shared_program["u_threshold"] = value
        self.update()

    # -------------------------------------------------------------- drawing
    def _create_vertex_data(self) -> None:
        pos, strip = _box_vertices(self._vol_shape)
        self._vertices.set_data(pos)
        self._index_buffer.set_data(strip)
        self._need_vertex_update = False

    def _compute_bounds(self, axis: int, view: Any) -> tuple[float, float]:
        # same convention as vispy's VolumeVisual: axis 0 = x = last array axis
        return 0, self._vol_shape[2 - axis] * self._voxel_factor

    def _from_index(self, transform: Any) -> Any:
        """``transform`` (from the visual's data coordinates) applied after index -> data."""
        return transform if self._voxel_factor == 1 else ChainTransform([transform, self._voxel_transform])

    def _prepare_transforms(self, view: Any) -> None:
        trs = view.transforms
        to_camera = self._from_index(trs.get_transform("visual", "document"))
        view.view_program.vert["transform"] = self._from_index(trs.get_transform())
        view.view_program.vert["to_camera"] = to_camera
        view.view_program.vert["from_camera"] = to_camera.inverse
        view.view_program.frag["to_camera"] = to_camera

    def _prepare_draw(self, view: Any) -> bool:
        if self._need_vertex_update:
            self._create_vertex_data()
        to_framebuffer = self._from_index(view.transforms.get_transform("visual", "framebuffer"))
        self._cull_levels(to_framebuffer)
        # per view, after any preset a host set (napari's blending presets switch culling off)
        self._vshare.gl_state["cull_face"] = face_culling(to_framebuffer)
        return True

    def _cull_levels(self, to_framebuffer: Any) -> None:
        """Compile in only the coarse levels this view can choose (see :func:`levels_in_view`).

        A marching loop costs on a software rasteriser even where no sample takes its
        level (under llvmpipe each uploaded loop made a level-0 frame 1.1-3x slower,
        see docs/render.md), so the shader gets loops up to the coarsest level that the largest
        screen footprint inside the box selects; ``u_n_levels`` clamps the per-sample
        level to it, which changes no sample (none selects a coarser one).
        """
        if self._n_levels == 0:
            drawn = 0
        elif self._level is not None:
            drawn = min(self._level, self._n_levels)
        else:
            drawn = levels_in_view(to_framebuffer, self._vol_shape, self._n_levels)
        if drawn != self._drawn_levels:
            self._drawn_levels = drawn
            self.shared_program["u_n_levels"] = float(drawn)
            self._update_shader(redraw=False)


_LabelVolumeNode = create_visual_node(LabelVolumeVisual)


class LabelVolume(_LabelVolumeNode):  # type: ignore[misc, valid-type]
    """Scene-graph node of :class:`LabelVolumeVisual` (``parent=``, ``name=`` as usual).

    On the node, :attr:`opacity` is vispy's node opacity (an alpha filter that
    multiplies the output alpha, which is what napari sets for layer opacity);
    it has the same effect as the visual's ``opacity``.
    """

    def __init__(self, *args: Any, opacity: float = 1.0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        opacity = float(opacity)
        if not 0.0 <= opacity <= 1.0:
            raise ValueError(f"opacity must be in [0, 1], got {opacity}")
        self.opacity = opacity
