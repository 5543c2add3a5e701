"""Pictures of a label volume without a window: the LabelVolume visual, framed as napari frames it.

:class:`OffscreenRenderer` draws a dense index with a colour table through
:class:`~napari_volume_puzzle.render.visual.LabelVolume` on a hidden vispy ``SceneCanvas``
and reads the image back with ``canvas.render()``. The camera reproduces napari's 3D view
(napari 0.9, default axis orientation), without importing napari, so that a picture made
here matches ``viewer.screenshot(canvas_only=True)`` of the same volume, colours, camera
angles and canvas size (``tests/test_cli_render.py`` compares them pixel by pixel):

* an orthographic ``ArcballCamera`` (napari's ``camera.perspective = 0``) whose
  quaternion comes from napari's Euler ``angles`` (degrees) as napari computes it
  (:func:`vispy_quaternion`), with vispy's z axis flipped (napari's ``towards`` depth);
* the volume's data-to-world transform: voxel ``(z, y, x)`` at ``(z sz, y sy, x sx)``;
* the fit of ``viewer.fit_to_view()``: the camera centred on the middle of the volume's
  voxel boxes, zoom (canvas pixels per world unit) ``(1 - margin)`` times the smallest
  ratio of the canvas size to the volume's box projected on the screen axes
  (:func:`fit_view`);
* napari's ``translucent`` blending and an opaque background.

:func:`use_offscreen_backend` picks the OpenGL context: the X display in ``DISPLAY``
(through vispy's GUI backend), else EGL (headless, e.g. Mesa's surfaceless platform or a
GPU's driver), else a virtual X server (``Xvfb``) started for the process, else OSMesa.
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import subprocess
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validate import as_int, as_positive_triple

__all__ = [
    "BACKENDS",
    "NAPARI_ORIENTATION",
    "NAPARI_TRANSLUCENT",
    "CameraView",
    "OffscreenBackendError",
    "OffscreenRenderer",
    "fit_view",
    "render_labels",
    "turntable_views",
    "use_offscreen_backend",
    "view_and_up",
    "vispy_quaternion",
]

logger = logging.getLogger(__name__)

#: napari's default 3D axis orientation (depth, vertical, horizontal), zyx order
NAPARI_ORIENTATION: tuple[str, str, str] = ("towards", "down", "right")
#: napari's ``translucent`` blending (``napari._vispy.utils.gl.BLENDING_MODES``)
NAPARI_TRANSLUCENT: dict[str, Any] = {
    "depth_test": True,
    "cull_face": False,
    "blend": True,
    "blend_func": ("src_alpha", "one_minus_src_alpha", "one", "one"),
    "blend_equation": "func_add",
}
#: napari's default margin of ``fit_to_view`` (fraction of the canvas)
DEFAULT_MARGIN: float = 0.05

#: the off-screen OpenGL contexts :func:`use_offscreen_backend` knows, in the order ``auto`` tries
BACKENDS: tuple[str, ...] = ("display", "egl", "xvfb", "osmesa")


# ------------------------------------------------------------------------- camera


def _rotation(angles: Sequence[float]) -> np.ndarray:
    """napari's camera rotation: scipy's intrinsic ``XYZ`` Euler rotation of ``-angles``."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("XYZ", -np.asarray(angles, dtype=np.float64), degrees=True).as_matrix()


def _base_view_up(orientation: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    depth, vertical, _ = orientation
    view = np.array([-1.0 if str(depth) == "towards" else 1.0, 0.0, 0.0])
    up = np.array([0.0, -1.0 if str(vertical) == "down" else 1.0, 0.0])
    return view, up


def view_and_up(
    angles: Sequence[float], orientation: Sequence[str] = NAPARI_ORIENTATION
) -> tuple[np.ndarray, np.ndarray]:
    """napari's view and up directions (world ``z, y, x``) for camera ``angles`` (degrees).

    Examples
    --------
    napari's home view looks along ``-z`` with ``-y`` up on the screen:

    >>> view, up = view_and_up((0, 0, 0))
    >>> view.tolist(), up.tolist()
    ([-1.0, 0.0, 0.0], [0.0, -1.0, 0.0])
    """
    base_view, base_up = _base_view_up(orientation)
    rot = _rotation(angles)
    return rot @ base_view, rot @ base_up


def _angles_from(view: np.ndarray, up: np.ndarray, orientation: Sequence[str]) -> tuple[float, float, float]:
    """Inverse of :func:`view_and_up` (napari's ``angles_from_view_and_up_directions``)."""
    import warnings

    from scipy.spatial.transform import Rotation

    view = np.asarray(view, dtype=np.float64)
    view = view / np.linalg.norm(view)
    up = np.asarray(up, dtype=np.float64)
    up = up - np.dot(up, view) * view
    up = up / np.linalg.norm(up)
    base_view, base_up = _base_view_up(orientation)
    camera = np.stack([view, up, np.cross(view, up)], axis=1)
    home = np.stack([base_view, base_up, np.cross(base_view, base_up)], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock is expected
        angles = Rotation.from_matrix(camera @ home.T).as_euler("XYZ", degrees=True)
    return tuple(float(-a) for a in angles)  # type: ignore[return-value]


def _vispy_flip(orientation: Sequence[str]) -> tuple[int, int, int]:
    """vispy camera axis flips of a napari orientation (vispy's 3D default: right, down, away)."""
    default = ("right", "down", "away")
    return tuple(int(str(o) != d) for o, d in zip(tuple(orientation)[::-1], default))  # type: ignore[return-value]


def vispy_quaternion(view: Any, up: Any, orientation: Sequence[str] = NAPARI_ORIENTATION):
    """The ``ArcballCamera`` quaternion napari sets for these view / up directions.

    Mirrors ``napari._vispy.camera._directions_to_vispy_quat`` (including vispy's
    ``(x, z, y)`` order of the quaternion's vector part).
    """
    from scipy.spatial.transform import Rotation
    from vispy.util.quaternion import Quaternion

    factors = np.where(_vispy_flip(orientation), -1.0, 1.0)
    view_row = factors * np.asarray(view, dtype=np.float64)[::-1]
    up_row = factors * np.asarray(up, dtype=np.float64)[::-1]
    matrix = np.stack([np.cross(view_row, up_row), view_row, up_row])
    qx, qy, qz, qw = Rotation.from_matrix(matrix.T).as_quat()
    return Quaternion(qw, qx, qz, qy)


@dataclass(frozen=True)
class CameraView:
    """One napari-style 3D camera: what ``viewer.camera`` holds.

    Attributes
    ----------
    angles : tuple of float
        napari's Euler angles (degrees).
    center : tuple of float
        World point at the canvas centre, ``(z, y, x)``.
    zoom : float
        Canvas pixels per world unit.
    """

    angles: tuple[float, float, float]
    center: tuple[float, float, float]
    zoom: float


def _extent(shape: Sequence[int], spacing: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """World box of the voxel boxes: ``-0.5 s .. (shape - 0.5) s`` (napari's augmented extent)."""
    s = np.asarray(spacing, dtype=np.float64)
    return -0.5 * s, (np.asarray(shape, dtype=np.float64) - 0.5) * s


def _fit_zoom(
    size_zyx: np.ndarray, angles: Sequence[float], canvas_hw: np.ndarray, margin: float, orientation
) -> float:
    view, up = view_and_up(angles, orientation)
    right = np.cross(view, up)
    box = np.array([np.dot(np.abs(up), size_zyx), np.dot(np.abs(right), size_zyx)])
    return float((1.0 - margin) * np.min(canvas_hw / box))


def fit_view(
    shape: Sequence[int],
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    angles: Sequence[float] = (0.0, 0.0, 0.0),
    size: Sequence[int] = (800, 600),
    *,
    margin: float = DEFAULT_MARGIN,
    orientation: Sequence[str] = NAPARI_ORIENTATION,
) -> CameraView:
    """The camera ``viewer.fit_to_view()`` gives a volume seen from ``angles``.

    Parameters
    ----------
    shape : sequence of 3 int
        ``(Z, Y, X)``.
    spacing : sequence of 3 float
        Voxel size ``(sz, sy, sx)`` (the layer's ``scale``).
    angles : sequence of 3 float
        napari camera angles (degrees).
    size : sequence of 2 int
        Canvas ``(width, height)`` in pixels.
    margin : float
        Blank fraction of the canvas around the volume (napari's default 0.05).

    Examples
    --------
    A 10 x 20 x 40 volume on a 400 x 300 canvas, seen from the front: its 40 x 20
    footprint fills 95 % of the width (400 / 40 * 0.95 = 9.5 pixels per voxel):

    >>> fit_view((10, 20, 40), size=(400, 300))
    CameraView(angles=(0.0, 0.0, 0.0), center=(4.5, 9.5, 19.5), zoom=9.5)
    """
    lo, hi = _extent(shape, spacing)
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"margin must be in [0, 1), got {margin}")
    w, h = (int(x) for x in size)
    zoom = _fit_zoom(hi - lo, angles, np.array([h, w], dtype=np.float64), margin, orientation)
    center = tuple(float(c) for c in (lo + hi) / 2.0)
    return CameraView(tuple(float(a) for a in angles), center, zoom)  # type: ignore[arg-type]


def turntable_views(
    shape: Sequence[int],
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    angles: Sequence[float] = (0.0, 0.0, 0.0),
    size: Sequence[int] = (800, 600),
    n: int = 36,
    *,
    margin: float = DEFAULT_MARGIN,
    orientation: Sequence[str] = NAPARI_ORIENTATION,
) -> list[CameraView]:
    """``n`` views turning once around the screen's vertical axis of the view at ``angles``.

    The zoom is the same in every view (the smallest fit), so the volume does not pulse.

    Examples
    --------
    From the home view (looking along ``-z``, ``-y`` up), a quarter turn each:

    >>> views = turntable_views((8, 8, 8), n=4)
    >>> [(np.round(view_and_up(v.angles)[0], 6) + 0.0).tolist() for v in views]  # view directions
    [[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    >>> {tuple((np.round(view_and_up(v.angles)[1], 6) + 0.0).tolist()) for v in views}  # the same up
    {(0.0, -1.0, 0.0)}
    >>> len({v.zoom for v in views})
    1
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    from scipy.spatial.transform import Rotation

    view0, up = view_and_up(angles, orientation)
    frames = []
    for k in range(n):
        turn = Rotation.from_rotvec(up * (2.0 * np.pi * k / n)).as_matrix()
        frames.append(_angles_from(turn @ view0, up, orientation) if k else tuple(float(a) for a in angles))
    fits = [fit_view(shape, spacing, a, size, margin=margin, orientation=orientation) for a in frames]
    zoom = min(f.zoom for f in fits)
    return [CameraView(f.angles, f.center, zoom) for f in fits]


# ------------------------------------------------------------------------ backends


class OffscreenBackendError(RuntimeError):
    """No OpenGL context for off-screen rendering could be made."""


_XVFB: subprocess.Popen | None = None


def _start_xvfb(screen: str = "1280x1024x24") -> str:
    """Start a virtual X server for this process; returns its ``DISPLAY`` (``:N``)."""
    global _XVFB
    exe = shutil.which("Xvfb")
    if exe is None:
        raise OffscreenBackendError("Xvfb is not installed (apt-get install xvfb)")
    read, write = os.pipe()
    try:
        proc = subprocess.Popen(
            [exe, "-displayfd", str(write), "-screen", "0", screen, "-nolisten", "tcp"],
            pass_fds=(write,),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    finally:
        os.close(write)
    with os.fdopen(read) as pipe:
        number = pipe.readline().strip()  # Xvfb writes the display number once it is ready
    if not number.isdigit():
        proc.kill()
        raise OffscreenBackendError("Xvfb did not start")
    _XVFB = proc
    atexit.register(_stop_xvfb)
    return f":{number}"


def _stop_xvfb() -> None:
    global _XVFB
    if _XVFB is not None and _XVFB.poll() is None:
        _XVFB.terminate()
        try:
            _XVFB.wait(timeout=5)
        except subprocess.TimeoutExpired:
            _XVFB.kill()
    _XVFB = None


def _has_display() -> bool:
    if sys.platform != "linux" and not sys.platform.startswith("freebsd"):
        return True  # macOS and Windows always have a window system
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _current_app() -> Any:
    from vispy.app import _default_app

    return _default_app.default_app


def _use_egl() -> Any:
    import importlib

    from vispy import app

    if not os.environ.get("EGL_PLATFORM") and not _has_display():
        # Mesa's EGL looks for an X server by default; headless it needs "surfaceless"
        # (a GPU vendor's EGL ignores the variable)
        os.environ["EGL_PLATFORM"] = "surfaceless"
    try:
        return app.use_app("egl")
    except RuntimeError:
        if os.environ.get("EGL_PLATFORM") != "surfaceless":
            raise
        from vispy.app.backends import _egl  # the module gave up at import: try the device platform

        os.environ["EGL_PLATFORM"] = "device"
        importlib.reload(_egl)
        return app.use_app("egl")


def use_offscreen_backend(backend: str = "auto") -> str:
    """Choose the OpenGL context of off-screen pictures; returns what was chosen, in words.

    Parameters
    ----------
    backend : {"auto", "display", "egl", "xvfb", "osmesa"}
        ``display``: the window system of ``DISPLAY`` through vispy's GUI backend (Qt);
        ``egl``: vispy's headless EGL backend; ``xvfb``: start a virtual X server for this
        process, then as ``display``; ``osmesa``: Mesa's software off-screen library.
        ``auto`` uses the vispy backend already in use, else ``display`` when there is
        one, else the first of ``egl``, ``xvfb``, ``osmesa`` that works.

    Raises
    ------
    OffscreenBackendError
        If none of the backends tried works (the message says why each failed).
    """
    from vispy import app

    choices = ("auto", *BACKENDS)
    if backend not in choices:
        raise ValueError(f"backend must be one of {choices}, got {backend!r}")
    current = _current_app()
    if current is not None:
        name = current.backend_name
        if backend in ("auto", "display", "xvfb") or backend.lower() in name.lower():
            return f"vispy backend {name} (already in use)"
        raise OffscreenBackendError(f"vispy already uses {name}; {backend} cannot be chosen in this process")
    if backend == "auto":
        order = ["display"] if _has_display() else ["egl", "xvfb", "osmesa"]
    else:
        order = [backend]
    failures = []
    for name in order:
        try:
            if name == "display":
                if not _has_display():
                    raise OffscreenBackendError("no DISPLAY is set")
                used = app.use_app()
                return f"display {os.environ.get('DISPLAY', '')} through vispy's {used.backend_name}".replace("  ", " ")
            if name == "egl":
                _use_egl()
                return f"EGL ({os.environ.get('EGL_PLATFORM') or 'default platform'})"
            if name == "xvfb":
                display = _start_xvfb()
                os.environ["DISPLAY"] = display
                used = app.use_app()
                return f"virtual X display {display} (Xvfb) through vispy's {used.backend_name}"
            if name == "osmesa":
                app.use_app("osmesa")
                return "OSMesa"
        except Exception as exc:  # each backend fails in its own way; report them all
            failures.append(f"{name}: {str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__}")
            logger.debug("off-screen backend %s failed", name, exc_info=True)
            if _current_app() is not None:
                break  # vispy holds a half-made app: no other backend can be chosen
    raise OffscreenBackendError("no OpenGL context for off-screen rendering: " + "; ".join(failures))


# ------------------------------------------------------------------------- renderer


class OffscreenRenderer:
    """A hidden canvas with one label volume; :meth:`render` gives a picture per camera view.

    Parameters
    ----------
    index : numpy.ndarray
        ``(Z, Y, X)`` dense index (:func:`~napari_volume_puzzle.render.mixture.dense_index`).
    table : numpy.ndarray
        ``(n + 1, 4)`` colour table over dense ids (straight RGBA, alpha per voxel length).
    levels : optional
        Mixture levels (a ``MixturePyramid``'s ``levels``), as for ``LabelVolume``.
    spacing : sequence of 3 float
        Voxel size ``(sz, sy, sx)``.
    size : sequence of 2 int
        Canvas ``(width, height)``.
    mode : {"translucent", "first_hit"}
        Compositing of the visual.
    background : color
        Canvas colour (napari's dark theme: black).
    level : int, optional
        Forced mixture level; None: per sample from the screen footprint (napari's default).
    opacity : float
        The node's opacity in ``[0, 1]`` (napari's layer opacity; napari's Labels default
        is 0.7).
    opacity_unit : {"voxel", "volume"} or float
        What a segment's alpha is per, as ``add_puzzle_volume``'s ``opacity_unit``: one
        voxel step, an eighth of the volume's largest physical extent, or a physical
        thickness in the units of ``spacing``.
    shading, outline
        As ``LabelVolume``'s (and ``add_puzzle_volume``'s): ``"boundary"`` shading of the
        translucent samples, dark outlines where segments meet.
    voxel_factor : int
        ``index`` is a level 0 reduced this many times along each axis (see
        :mod:`.gpu`): it is drawn, and the camera framed, as the full volume.

    Notes
    -----
    Call :func:`use_offscreen_backend` first (or have a vispy GUI app running).
    """

    def __init__(
        self,
        index: np.ndarray,
        table: np.ndarray,
        levels: Any = None,
        *,
        spacing: Sequence[float] = (1.0, 1.0, 1.0),
        size: Sequence[int] = (800, 600),
        mode: str = "translucent",
        background: Any = "black",
        level: int | None = None,
        opacity: float = 1.0,
        opacity_unit: str | float = "voxel",
        shading: str = "none",
        outline: bool = False,
        voxel_factor: int = 1,
    ) -> None:
        from vispy import scene
        from vispy.visuals.transforms import MatrixTransform

        from .visual import LabelVolume

        w, h = (int(x) for x in size)
        if w < 1 or h < 1:
            raise ValueError(f"size must be two positive integers, got {tuple(size)!r}")
        self.spacing = as_positive_triple(spacing, "spacing")
        self.size = (w, h)
        factor = as_int(voxel_factor, "voxel_factor", low=1)
        self.shape = tuple(int(s) * factor for s in np.shape(index))
        self.canvas = scene.SceneCanvas(size=(w, h), show=False, bgcolor=background, keys=None)
        # napari: a grid of one viewbox, no border
        grid = self.canvas.central_widget.add_grid(border_width=0)
        self.view = grid.add_view(row=0, col=0, border_width=0)
        self.camera = scene.ArcballCamera(fov=0)
        self.camera.flip = _vispy_flip(NAPARI_ORIENTATION)
        self.view.camera = self.camera
        from ._limits import length_scale

        self.node = LabelVolume(
            index,
            table,
            levels,
            mode=mode,
            level=level,
            opacity=opacity,
            length_scale=tuple(s * factor for s in length_scale(opacity_unit, self.shape, self.spacing)),
            shading=shading,
            outline=outline,
            voxel_factor=factor,
            parent=self.view.scene,
        )
        matrix = np.eye(4)
        matrix[:3, :3] = np.diag(self.spacing[::-1])  # napari: the layer's scale, in vispy's x, y, z
        self.node.transform = MatrixTransform(matrix)
        self.node.set_gl_state(**NAPARI_TRANSLUCENT)

    def gl_info(self) -> str:
        """The OpenGL renderer and version of the context (after a first :meth:`render`)."""
        from vispy.gloo import gl

        self.canvas.set_current()
        return f"{gl.glGetParameter(gl.GL_RENDERER)}, OpenGL {gl.glGetParameter(gl.GL_VERSION)}"

    def set_colors(self, table: np.ndarray) -> None:
        """Replace the colour table (a cheap upload)."""
        self.node.set_colors(table)

    def fit(self, angles: Sequence[float], margin: float = DEFAULT_MARGIN) -> CameraView:
        """The fitted camera of this volume and canvas seen from ``angles``."""
        return fit_view(self.shape, self.spacing, angles, self.size, margin=margin)

    def render(self, view: CameraView | Sequence[float]) -> np.ndarray:
        """The ``(H, W, 4)`` uint8 picture from a camera view (or from angles, fitted).

        Returns
        -------
        numpy.ndarray
        """
        if not isinstance(view, CameraView):
            view = self.fit(view)
        cam = self.camera
        view_dir, up = view_and_up(view.angles)
        cam.fov = 0.0
        cam.center = tuple(view.center[::-1])
        # napari: min(viewbox size) / zoom; the viewbox fills the canvas (its rect is only
        # laid out at the first draw)
        cam.scale_factor = float(min(self.size)) / float(view.zoom)
        cam.set_state(_quaternion=vispy_quaternion(view_dir, up))
        cam.view_changed()
        return np.asarray(self.canvas.render())

    def render_all(self, views: Iterable[CameraView | Sequence[float]]) -> list[np.ndarray]:
        return [self.render(v) for v in views]

    def close(self) -> None:
        self.canvas.close()

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def render_labels(
    labels: np.ndarray,
    segment_ids: np.ndarray,
    rgba: np.ndarray,
    angles: Sequence[float] | Sequence[Sequence[float]] = (-25.0, 35.0, 0.0),
    *,
    size: Sequence[int] = (800, 600),
    spacing: Sequence[float] = (1.0, 1.0, 1.0),
    mode: str = "translucent",
    background: Any = "black",
    opacity: float = 1.0,
    opacity_unit: str | float = "voxel",
    shading: str = "none",
    outline: bool = False,
    margin: float = DEFAULT_MARGIN,
    backend: str = "auto",
) -> np.ndarray | list[np.ndarray]:
    """Pictures of a label volume in per-segment colours, as napari 3D would show it.

    Parameters
    ----------
    labels : array_like
        ``(Z, Y, X)`` integer label volume (0 = background): numpy, or lazy (dask, zarr,
        HDF5), then read in z-slabs, never whole.
    segment_ids, rgba : numpy.ndarray
        ``(n,)`` ids and their ``(n, 4)`` colours (e.g. an ``AutoResult``'s); unlisted
        segments are transparent.
    angles : 3 floats, or a sequence of them
        napari camera angles (degrees): one picture, or one per entry.
    size, spacing, mode, background, opacity, opacity_unit, shading, outline, margin
        As for :class:`OffscreenRenderer` and :func:`fit_view`.
    backend : str
        :func:`use_offscreen_backend`'s choice (used only if vispy has no app yet).

    Returns
    -------
    numpy.ndarray or list of numpy.ndarray
        ``(H, W, 4)`` uint8 pictures.
    """
    from . import gpu
    from .mixture import build_mixture_pyramid, dense_level0

    many = np.ndim(angles) == 2
    views = [tuple(a) for a in angles] if many else [tuple(angles)]  # type: ignore[arg-type]
    use_offscreen_backend(backend)
    factor, why = gpu.reduction_factor(np.shape(labels), gpu.gl_limits())
    if factor > 1:
        logger.warning("%s", gpu.reduction_notice(f"labels {np.shape(labels)}", factor, why))
    dense = dense_level0(labels, factor)  # a lazy volume is read in slabs
    pyramid = build_mixture_pyramid(dense)
    table = dense.color_table(segment_ids, rgba)
    with OffscreenRenderer(
        dense.index,
        table,
        pyramid.levels,
        spacing=spacing,
        size=size,
        mode=mode,
        background=background,
        opacity=opacity,
        opacity_unit=opacity_unit,
        shading=shading,
        outline=outline,
        voxel_factor=factor,
    ) as renderer:
        pictures = [renderer.render(renderer.fit(a, margin)) for a in views]  # type: ignore[arg-type]
    return pictures if many else pictures[0]
