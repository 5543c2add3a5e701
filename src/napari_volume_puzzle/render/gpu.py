"""What the GL driver allows, and the texture budget of a label volume.

A label volume that the driver cannot hold must never reach a draw: a failed texture
allocation during a paint aborts a Qt application (a GL "out of memory" error raised in
the paint handler). So the limits are asked for before the textures are built, and a
volume over them is drawn at a *reduced level 0*: every ``f x f x f`` block of voxels
becomes one voxel holding its most frequent label, with the smallest integer factor
``f`` that fits (see :func:`reduction_factor`). The coarse mixture levels are then built
from that reduced volume. Segments thinner than ``f`` voxels may vanish, so whoever
draws a reduced volume says so.

Conventions
-----------
* Shapes are ``(z, y, x)`` in voxels; bytes are counted as the driver stores the texels:
  4 bytes per texel, as drivers store RGB8 and RGBA8 (RGB8 padded; llvmpipe does). The
  id textures are RG8 (2 bytes) for up to 65535 segments, so the budget errs on the safe
  side there.
* :class:`GLLimits` is what :func:`query_gl_limits` reads from the *current* GL context:
  ``GL_MAX_3D_TEXTURE_SIZE``; the largest 3D texture the driver accepts, probed with
  proxy textures (``GL_PROXY_TEXTURE_3D``: the driver answers without allocating;
  Mesa's llvmpipe refuses textures over 1 GiB, NVIDIA's proxies check only the
  extent); and the free video memory where the driver reports it
  (``GL_NVX_gpu_memory_info``, ``GL_ATI_meminfo``; software drivers do not).
* The budget of all textures together is half the reported free memory, or
  ``budget_bytes`` when given; a budget set with :func:`set_texture_budget` (or the
  environment variable ``NAPARI_VOLUME_PUZZLE_GPU_BUDGET_MIB``) caps it further, for a
  GPU shared with other work; with none of them, only the per-texture limit applies.

Measured under llvmpipe (Mesa 22, 2 cores): 2048 x 512 x 512 needs ``f = 2`` (its index
texture would be 2 GiB), 1024^3 needs ``f = 2``, 512^3 fits (512 MiB index texture).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "GLLimits",
    "VolumeTextures",
    "gl_limits",
    "query_gl_limits",
    "reduced_shape",
    "reduction_factor",
    "reduction_notice",
    "set_texture_budget",
    "texture_budget",
    "volume_textures",
]

logger = logging.getLogger(__name__)

#: bytes a driver stores per texel of the RGB8 / RGBA8 textures of the visual
TEXEL_BYTES = 4

#: occupancy block edge of the visual's block textures, in voxels (``_textures.OCCUPANCY_BLOCK``)
_BLOCK = 4

#: share of the reported free video memory that the textures of one volume may take
MEMORY_SHARE = 0.5

#: the most a volume is reduced by before the renderer gives up (a 2048^3 volume at
#: ``f = 8`` is 256^3)
MAX_FACTOR = 16


@dataclass(frozen=True)
class GLLimits:
    """Limits of a GL driver for 3D textures.

    Attributes
    ----------
    renderer : str
        ``GL_RENDERER``, e.g. ``"llvmpipe (LLVM 15.0.6, 256 bits)"``.
    max_3d_texture_size : int
        ``GL_MAX_3D_TEXTURE_SIZE``: the longest axis of a 3D texture, in texels.
    max_texture_bytes : int
        The largest RGBA8 3D texture the driver accepts, in bytes (probed with proxy
        textures, to one slice of ``min(2048, max_3d_texture_size)^2`` texels).
    free_memory_bytes : int or None
        Free video memory the driver reports, in bytes; None when it does not.
    """

    renderer: str
    max_3d_texture_size: int
    max_texture_bytes: int
    free_memory_bytes: int | None = None

    def budget(self, budget_bytes: int | None = None) -> int | None:
        """Bytes all textures of one volume may take (None: no total limit).

        ``budget_bytes`` when given, else a share of the free memory the driver reports;
        either capped by :func:`texture_budget`.
        """
        if budget_bytes is not None:
            own: int | None = int(budget_bytes)
        elif self.free_memory_bytes is not None:
            own = int(self.free_memory_bytes * MEMORY_SHARE)
        else:
            own = None
        cap = texture_budget()
        return cap if own is None else own if cap is None else min(own, cap)


#: environment variable with a texture budget in MiB (see :func:`texture_budget`)
BUDGET_ENV = "NAPARI_VOLUME_PUZZLE_GPU_BUDGET_MIB"

_BUDGET: list[int | None] = [None]  # set_texture_budget's value


def set_texture_budget(nbytes: int | None) -> None:
    """Cap the bytes the textures of one volume may take on the GPU (None: no cap).

    For a GPU shared with other work, or to see how a smaller GPU would draw a volume:
    volumes over the cap are drawn reduced, or from a coarser level of a multiscale
    layer. Applies to views made afterwards.

    Examples
    --------
    >>> set_texture_budget(64 * 2**20)
    >>> reduction_factor((512, 512, 512), GLLimits("any", 2048, 2**40))[0]
    3
    >>> set_texture_budget(None)
    """
    if nbytes is not None and (isinstance(nbytes, bool) or int(nbytes) <= 0):
        raise ValueError(f"the texture budget must be a positive number of bytes or None, got {nbytes!r}")
    _BUDGET[0] = None if nbytes is None else int(nbytes)


def texture_budget() -> int | None:
    """The cap set by :func:`set_texture_budget`, else ``$NAPARI_VOLUME_PUZZLE_GPU_BUDGET_MIB``
    (MiB; ignored with a warning when it is not a positive number), else None."""
    if _BUDGET[0] is not None:
        return _BUDGET[0]
    raw = os.environ.get(BUDGET_ENV, "").strip()
    if not raw:
        return None
    try:
        mib = float(raw)
    except ValueError:
        mib = -1.0
    if not mib > 0:
        logger.warning("%s=%r is not a positive number of MiB: no texture budget", BUDGET_ENV, raw)
        return None
    return int(mib * 2**20)


@dataclass(frozen=True)
class VolumeTextures:
    """The 3D textures of a label volume, with their shapes and bytes.

    Attributes
    ----------
    shapes : dict of str to (int, int, int)
        Texture extents ``(depth, height, width)`` in texels, by name: ``"index"``,
        ``"blocks"``, ``"columns"``, and ``"ids_k"`` / ``"weights_k"`` for each coarse
        level ``k`` that is uploaded.
    """

    shapes: dict[str, tuple[int, int, int]]

    def nbytes(self, name: str) -> int:
        d, h, w = self.shapes[name]
        return d * h * w * TEXEL_BYTES

    @property
    def total_bytes(self) -> int:
        return sum(self.nbytes(name) for name in self.shapes)

    @property
    def largest(self) -> str:
        return max(self.shapes, key=self.nbytes)


def _mib(nbytes: float) -> str:
    """``nbytes`` in MiB, to the MiB from 10 MiB up, else to 3 significant digits."""
    mib = nbytes / 2**20
    return f"{mib:.0f} MiB" if mib >= 10 else f"{mib:.3g} MiB"


def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def reduced_shape(shape: Sequence[int], factor: int) -> tuple[int, int, int]:
    """Shape of a volume reduced by ``factor`` (``ceil`` per axis).

    Examples
    --------
    >>> reduced_shape((2048, 512, 511), 2)
    (1024, 256, 256)
    """
    z, y, x = (int(s) for s in shape)
    return (_ceil_div(z, factor), _ceil_div(y, factor), _ceil_div(x, factor))


def volume_textures(shape: Sequence[int], n_levels: int = 3, slots: int = 4, max_extent: int = 2048) -> VolumeTextures:
    """The textures the visual uploads for a dense index of ``shape``.

    Parameters
    ----------
    shape : (int, int, int)
        Dense index shape ``(z, y, x)`` in voxels.
    n_levels : int
        Coarse mixture levels uploaded (``max_gpu_levels`` of the visual), factors 2, 4, ...;
        a level is left out, with all coarser ones, once it is smaller than a voxel or
        its ids texture (``slots`` side by side along x) is wider than ``max_extent``,
        as the visual does.
    slots : int
        Mixture slots per coarse voxel (``K``, rounded up to a multiple of 4).

    Examples
    --------
    >>> t = volume_textures((512, 512, 512))
    >>> t.shapes["index"], t.shapes["ids_1"], t.nbytes("index") // 2**20
    ((512, 512, 512), (256, 256, 1024), 512)
    >>> sorted(volume_textures((64, 64, 2048)).shapes)  # level 1 would be 4096 wide
    ['blocks', 'columns', 'index']
    """
    z, y, x = (int(s) for s in shape)
    kp = _ceil_div(int(slots), 4) * 4
    bz, by, bx = (_ceil_div(s, _BLOCK) for s in (z, y, x))
    shapes = {"index": (z, y, x), "blocks": (bz, by, bx), "columns": (bz, by, bx)}
    for k in range(1, int(n_levels) + 1):
        f = 2**k
        lz, ly, lx = (_ceil_div(s, f) for s in (z, y, x))
        if max(z, y, x) < f or lx * kp > max_extent:
            break
        shapes[f"ids_{k}"] = (lz, ly, lx * kp)
        shapes[f"weights_{k}"] = (lz, ly, lx * kp // 4)
    return VolumeTextures(shapes)


def _fits(textures: VolumeTextures, limits: GLLimits, budget: int | None) -> str | None:
    """Why ``textures`` do not fit ``limits`` (None if they do)."""
    for name, (d, h, w) in textures.shapes.items():
        if max(d, h, w) > limits.max_3d_texture_size:
            return f"the {name} texture {(d, h, w)} is longer than the driver's {limits.max_3d_texture_size} texels"
        if textures.nbytes(name) > limits.max_texture_bytes:
            return (
                f"the {name} texture ({textures.nbytes(name) / 2**20:.0f} MiB) is larger than the "
                f"driver accepts ({limits.max_texture_bytes / 2**20:.0f} MiB)"
            )
    if budget is not None and textures.total_bytes > budget:
        return f"its textures ({_mib(textures.total_bytes)}) exceed the budget of {_mib(budget)}"
    return None


def reduction_factor(
    shape: Sequence[int],
    limits: GLLimits | None,
    *,
    n_levels: int = 3,
    budget_bytes: int | None = None,
) -> tuple[int, str | None]:
    """The smallest integer factor by which level 0 must be reduced to fit the GPU.

    Parameters
    ----------
    shape : (int, int, int)
        Label volume shape ``(z, y, x)`` in voxels.
    limits : GLLimits or None
        The driver's limits (None: unknown, nothing is reduced).
    n_levels : int
        Coarse levels the visual uploads (``max_gpu_levels``).
    budget_bytes : int, optional
        Bytes all textures may take (default :meth:`GLLimits.budget`).

    Returns
    -------
    factor : int
        1 when the volume fits as it is.
    reason : str or None
        Why the full volume does not fit (None when ``factor == 1``).

    Raises
    ------
    ValueError
        If even ``MAX_FACTOR`` does not fit.

    Examples
    --------
    >>> llvmpipe = GLLimits("llvmpipe", 2048, 2**30)
    >>> reduction_factor((512, 512, 512), llvmpipe)
    (1, None)
    >>> f, why = reduction_factor((2048, 512, 512), llvmpipe)
    >>> f, why
    (2, 'the index texture (2048 MiB) is larger than the driver accepts (1024 MiB)')
    """
    if limits is None:
        return 1, None
    budget = limits.budget(budget_bytes)
    first = _fits(volume_textures(shape, n_levels), limits, budget)
    if first is None:
        return 1, None
    for f in range(2, MAX_FACTOR + 1):
        if _fits(volume_textures(reduced_shape(shape, f), n_levels), limits, budget) is None:
            return f, first
    raise ValueError(f"a {tuple(shape)} volume does not fit the GPU even reduced {MAX_FACTOR} times: {first}")


def reduction_notice(what: str, factor: int, reason: str | None) -> str:
    """What to tell the user when ``what`` (a volume) is drawn reduced ``factor`` times.

    Examples
    --------
    >>> reduction_notice("labels (2048, 512, 512)", 2, "the index texture is too large")
    'labels (2048, 512, 512) is drawn at 1/2 resolution: the index texture is too large; segments thinner than 2 voxels may not show'
    """
    return f"{what} is drawn at 1/{factor} resolution: {reason}; segments thinner than {factor} voxels may not show"


# --------------------------------------------------------------------------- GL queries
_NVX_FREE = 0x9049  # GPU_MEMORY_INFO_CURRENT_AVAILABLE_VIDMEM_NVX, KiB
_ATI_TEXTURE_FREE = 0x87FC  # TEXTURE_FREE_MEMORY_ATI, 4 ints, the first: KiB


def _proxy_accepts(gl, depth: int, side: int) -> bool:
    gl.glTexImage3D(gl.GL_PROXY_TEXTURE_3D, 0, gl.GL_RGBA8, side, side, depth, 0, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, None)
    return int(gl.glGetTexLevelParameteriv(gl.GL_PROXY_TEXTURE_3D, 0, gl.GL_TEXTURE_WIDTH)) != 0


def query_gl_limits() -> GLLimits:
    """Read :class:`GLLimits` from the current GL context (PyOpenGL).

    The texture byte limit is the largest ``(d, s, s)`` RGBA8 proxy texture the driver
    accepts, ``s = min(2048, max_3d_texture_size)``, found by bisection over ``d`` (about
    11 proxy calls, no memory allocated).

    Raises
    ------
    RuntimeError
        If no GL context is current or the driver does not answer.
    """
    from OpenGL import GL as gl

    try:
        renderer = gl.glGetString(gl.GL_RENDERER)
        max3d = int(gl.glGetIntegerv(gl.GL_MAX_3D_TEXTURE_SIZE))
    except Exception as exc:  # PyOpenGL raises its own GLError / NullFunctionError
        raise RuntimeError(f"no GL context to ask for texture limits ({exc})") from exc
    if not renderer or max3d <= 0:
        raise RuntimeError("no GL context to ask for texture limits")
    side = min(2048, max3d)
    lo, hi = 0, max3d  # accepted depth, refused depth (hi: not tried yet)
    if _proxy_accepts(gl, hi, side):
        lo = hi
    else:
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if _proxy_accepts(gl, mid, side):
                lo = mid
            else:
                hi = mid
    max_bytes = max(lo, 1) * side * side * TEXEL_BYTES
    free = None
    extensions = _extensions(gl)
    for ext, enum in (("GL_NVX_gpu_memory_info", _NVX_FREE), ("GL_ATI_meminfo", _ATI_TEXTURE_FREE)):
        if ext in extensions:
            try:
                value = gl.glGetIntegerv(enum)
                free = int(value if isinstance(value, int) else next(iter(value))) * 1024
            except Exception as exc:  # a driver that lists the extension but fails it
                logger.info("GL %s did not answer: %s", ext, exc)
            break
    while gl.glGetError() != gl.GL_NO_ERROR:  # leave no error of ours for the next check
        pass
    name = renderer.decode() if isinstance(renderer, bytes) else str(renderer)
    return GLLimits(name, max3d, max_bytes, free)


def _extensions(gl) -> set[str]:
    try:
        n = int(gl.glGetIntegerv(gl.GL_NUM_EXTENSIONS))
        return {gl.glGetStringi(gl.GL_EXTENSIONS, i).decode() for i in range(n)}
    except Exception:  # a compatibility context without glGetStringi
        text = gl.glGetString(gl.GL_EXTENSIONS) or b""
        return set(text.decode().split())


_CACHED: list[GLLimits | None] = []  # the answer, once asked


def gl_limits(canvas: Any = None, *, ask: bool = True) -> GLLimits | None:
    """:class:`GLLimits` of this process's GL driver, asked once (None if there is no GL).

    Parameters
    ----------
    canvas : vispy canvas, optional
        Ask in its context (a napari viewer's scene canvas, say). Without one, a hidden
        vispy canvas of its own is made and closed: only for processes that have no
        canvas of their own (the command line), since closing a canvas in a running
        napari can take shared GL objects with it.
    ask : bool
        False: only return an earlier answer (None if there is none yet).
    """
    if _CACHED or not ask:
        return _CACHED[0] if _CACHED else None
    try:
        if canvas is not None:
            canvas.set_current()
            limits = query_gl_limits()
        else:
            from vispy import app

            own = app.Canvas(show=False)
            try:
                own.set_current()
                limits = query_gl_limits()
            finally:
                own.close()
    except Exception as exc:  # no display, no backend, no GL: nothing is reduced
        logger.info("GL texture limits unknown (%s): volumes are not reduced to fit", exc)
        return None
    logger.info("GL texture limits: %s", limits)
    _CACHED.append(limits)
    return limits
