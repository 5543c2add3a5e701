"""The label-volume visual inside napari: one call turns a Labels layer into the puzzle view.

:func:`add_puzzle_volume` puts a :class:`PuzzleLabels` layer (a ``Labels`` subclass
that shares the user's data array, never copying or modifying it) directly above the
user's Labels layer and hides the original; :meth:`PuzzleVolume.remove` takes the
puzzle layer out again and restores the original's visibility. napari draws a
``PuzzleLabels`` layer with :func:`._private.custom_3d_labels_vispy_layer`:

* in 3D, the custom :class:`~napari_volume_puzzle.render.LabelVolume` ray caster
  (dense ids, a per-segment colour table, label-mixture levels). napari's base view
  class applies the layer's data-to-world transform (scale, translate, rotate, shear,
  affine), visibility, opacity and blending to it, exactly as for its own volume node;
* in 2D, napari's own labels image node; the same per-segment colours are put on the
  layer's colormap with :func:`.colors.apply_segment_colors` (lazily: only when the
  viewer is, or switches to, 2D, because a napari colormap change re-slices the layer).

A colour change in 3D uploads only the ``(n + 1, 4)`` colour table. Replacing the
layer's data (``layer.data = ...``), painting (``events.paint``, at the end of each
stroke), undo / redo, or :meth:`PuzzleVolume.rebuild` (after in-place edits napari did
not see) marks the dense index and mixture pyramid stale; they are rebuilt when next
drawn in 3D (one :func:`~napari_volume_puzzle.render.mixture.dense_index` plus one
:func:`~napari_volume_puzzle.render.mixture.build_mixture_pyramid` of the whole volume and a
re-upload of all geometry textures; the colour table is re-mapped from the last
``set_colors`` call). Clipping planes and napari's labels rendering modes do not apply
to the custom node.

A multiscale layer is drawn from the finest of its own levels that fits the GPU (the
puzzle layer is single-scale: that level, placed where napari places it; a notification
names it); a lazy array is read slab by slab for the dense index, never whole.

Fallback: where the custom visual cannot be used (a layer that is not 3D, more than
``2**24 - 1`` segments, a volume that does not fit the GPU even reduced, or a napari
whose private API changed), :func:`add_puzzle_volume` logs a warning with the reason and
returns a handle whose colours go to the user's layer itself through
``apply_segment_colors``; :meth:`PuzzleVolume.remove` then restores its colormap.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import threading
import time
import weakref
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from napari.layers import Labels
from napari.utils.events import Event

from .. import _validate as v
from ..render import cache as view_cache
from ..render import gpu
from ..render._limits import MAX_3D_EXTENT, MAX_DENSE_ID, MODES, OPACITY_UNITS, SHADINGS, length_scale
from ..render._textures import CONTEXT_ALPHA
from ..render.mixture import (
    DenseLabels,
    MixturePyramid,
    build_mixture_pyramid,
    color_table,
    dense_level0,
)
from ..render.visual import PreparedGeometry, prepare_geometry
from . import _private
from .colors import apply_segment_colors

__all__ = [
    "MODES",
    "PendingPuzzleVolume",
    "PreparedVolume",
    "PuzzleLabels",
    "PuzzleVolume",
    "add_prepared_puzzle_volume",
    "add_puzzle_volume",
    "add_puzzle_volume_async",
    "layer_placement",
    "prepare_puzzle_volume",
]

logger = logging.getLogger(__name__)

#: volumes with at least this many voxels build their mixture pyramid in a worker thread
#: (when a Qt application runs); level 0 is drawn meanwhile
BACKGROUND_VOXELS: int = 1 << 24


def _reduction(shape: tuple[int, ...], viewer: Any = None) -> tuple[int, str | None]:
    """Factor by which level 0 of a ``shape`` volume is reduced to fit the GPU, and why.

    Asks the GL driver once per process (:func:`~napari_volume_puzzle.render.gpu.gl_limits`,
    main thread), in the context of ``viewer``'s canvas; without a viewer window only an
    earlier answer is used. Without GL limits (a viewer model, no display) nothing is
    reduced, and volumes longer than ``MAX_3D_EXTENT`` along an axis are refused as before.

    Raises
    ------
    ValueError
        If the volume does not fit even reduced (the reason names the texture).
    """
    canvas = None
    if viewer is not None and getattr(viewer, "window", None) is not None:
        with contextlib.suppress(Exception):
            canvas = _private.scene_canvas_of(viewer)
    limits = gpu.gl_limits(canvas, ask=canvas is not None)
    if limits is None:
        if max(shape) > MAX_3D_EXTENT:
            raise ValueError(f"an axis is longer than {MAX_3D_EXTENT} voxels: {shape}")
        return 1, None
    return gpu.reduction_factor(shape, limits)


def _dense_level0(data: Any, factor: int, cancel: threading.Event | None = None) -> DenseLabels:
    """Dense index of ``data``, or of its ``factor``-reduced level 0 (most frequent label per
    block); a lazy ``data`` is read slab by slab (:func:`~..render.mixture.dense_level0`), and a
    set ``cancel`` stops it between slabs (``RuntimeError``)."""
    t0 = time.perf_counter()

    def between_slabs(done: int, total: int) -> None:
        if cancel is not None and cancel.is_set():
            raise RuntimeError(f"cancelled after {done} of {total} slabs")

    dense = dense_level0(data, factor, progress=between_slabs)
    logger.info(
        "dense index of %s (%d segments, reduced %dx): %.3f s",
        dense.index.shape,
        dense.n,
        factor,
        time.perf_counter() - t0,
    )
    return dense


def _reduction_notice(name: str, shape: tuple[int, ...], factor: int, reason: str | None) -> str:
    return gpu.reduction_notice(f"{name!r} {shape} in 3D", factor, reason) + "; the data is unchanged"


def _level_data(layer: Labels, level: int) -> Any:
    """The array of ``layer`` at ``level`` (its only array when not multiscale)."""
    return layer.data[level] if layer.multiscale else layer.data


def _view_level(labels_layer: Labels, viewer: Any = None) -> tuple[int, tuple[int, str | None], str | None]:
    """Which array of the user's layer the custom view draws: ``(level, reduction, why_not_finer)``.

    Single-scale: level 0, reduced as :func:`_reduction` says. Multiscale: the finest of the
    layer's own levels that fits the GPU as it is (``why_not_finer``: why level 0 does not),
    else the coarsest one, reduced. Raises ``ValueError`` if even that does not fit.
    """
    if not labels_layer.multiscale:
        return 0, _reduction(tuple(int(s) for s in np.shape(labels_layer.data)), viewer), None
    shapes = [tuple(int(s) for s in shape) for shape in labels_layer.level_shapes]
    why_not: str | None = None
    for k, shape in enumerate(shapes):
        try:
            factor, why = _reduction(shape, viewer)
        except ValueError as exc:
            factor, why = 0, str(exc)
        if factor == 1:
            return k, (1, None), why_not
        why_not = why_not or why
    return len(shapes) - 1, _reduction(shapes[-1], viewer), why_not


def _level_notice(layer: Labels, level: int, why: str | None) -> str:
    """What to tell the user when the view of a multiscale layer draws one of its coarser levels."""
    ds = np.asarray(layer.downsample_factors[level], float)[-3:]
    shape = tuple(int(s) for s in layer.level_shapes[level])
    coarse = "x".join(f"{d:g}" for d in ds) if len(set(ds.tolist())) > 1 else f"{ds[0]:g}x"
    return (
        f"{layer.name!r} is multiscale: the 3D view draws its level {level} {shape}, {coarse} coarser than "
        f"level 0, the finest that fits the GPU (level 0: {why}); segments thinner than that may not show; "
        "the puzzle layer shows this level in 2D too; the data is unchanged"
    )


def _notify_reduction(text: str) -> None:
    logger.warning("%s", text)
    try:
        from napari.utils.notifications import show_warning
    except ImportError:  # pragma: no cover - napari is a dependency
        return
    show_warning(text)


def _start_worker(fn: Any, *args: Any, done: Any) -> bool:
    """Run ``fn(*args)`` in a napari worker thread, ``done(result)`` on the main thread.

    Returns False (nothing started) without a Qt application. Safe on every numba
    threading layer: the parallel kernels take one process-wide lock
    (:func:`napari_volume_puzzle._numba.parallel_section`).
    """
    try:
        from napari.qt.threading import create_worker
        from qtpy.QtWidgets import QApplication
    except ImportError:
        return False
    if QApplication.instance() is None:
        return False
    worker = create_worker(fn, *args, _start_thread=False)
    worker.returned.connect(done)
    worker.errored.connect(lambda exc: logger.warning("mixture pyramid build failed: %s", exc))
    worker.start()
    return True


def _check_outline(value: Any, name: str = "outline") -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _check_opacity_unit(value: Any) -> str | float:
    if isinstance(value, str):
        return v.as_choice(value, "opacity_unit", OPACITY_UNITS)
    if not v.is_number(value) or not 0 < float(value) < float("inf"):
        raise ValueError(f"opacity_unit must be one of {OPACITY_UNITS} or a positive thickness, got {value!r}")
    return float(value)


def _check_segment_colors(segment_ids: Any, rgba: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validated copies: ``(n,)`` integer ids (dtype kept) and ``(n, 4)`` float32 in [0, 1]."""
    raw = np.asarray(segment_ids)
    if raw.size == 0 and raw.dtype.kind != "b":
        raw = raw.astype(np.uint64)  # no ids (an empty list is float64 to numpy)
    ids = v.as_int_array(raw, "segment_ids", ndim=1, dtype=None)
    n = ids.shape[0]
    col = v.as_float_array(rgba, "rgba", finite=True, dtype=np.float32)
    if col.shape != (n, 4):
        raise ValueError(f"rgba must have shape (n, 4) = ({n}, 4) for n segment_ids, got {col.shape}")
    np.clip(col, 0.0, 1.0, out=col)
    return ids, col


def _colors_argument(
    colors: Any, labels_layer: Labels, dense_ids: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray] | None:
    """``colors=`` of :func:`add_puzzle_volume` as (segment_ids, rgba); None: leave the colormap.

    ``dense_ids``: the segment ids of the view (:attr:`DenseLabels.ids`), coloured by the
    layer's colormap when ``colors`` is None; None in the fallback.
    """
    if colors is None:
        if dense_ids is None:
            return None  # fallback: the layer keeps its own colormap
        ids = dense_ids
        rgba = np.asarray(labels_layer.colormap.map(ids), dtype=np.float32) if ids.size else np.zeros((0, 4))
        return _check_segment_colors(ids, rgba)
    if hasattr(colors, "segment_ids") and hasattr(colors, "rgba"):
        return _check_segment_colors(colors.segment_ids, colors.rgba)
    if isinstance(colors, Mapping):
        keys = list(colors.keys())
        if not all(v.is_integer(k) for k in keys):
            raise ValueError("colors as a mapping must have integer label ids as keys")
        kinds = {"u" if int(k) >= 0 else "i" for k in keys}
        ids = np.array([int(k) for k in keys], dtype=np.int64 if "i" in kinds else np.uint64)
        rgba = np.array([np.asarray(c, dtype=np.float32) for c in colors.values()]).reshape(len(keys), -1)
        return _check_segment_colors(ids, rgba)
    if isinstance(colors, tuple) and len(colors) == 2:
        return _check_segment_colors(colors[0], colors[1])
    raise ValueError(
        "colors must be None, (segment_ids, rgba), a mapping {label id: rgba} or an object "
        f"with segment_ids and rgba attributes, got {type(colors).__name__}"
    )


def _table_from(dense_ids: np.ndarray, ids: np.ndarray, rgba: np.ndarray) -> np.ndarray:
    """``(n + 1, 4)`` float32 colour table over dense ids; unlisted segments transparent."""
    return color_table(dense_ids, ids, rgba)  # the off-screen renderer builds the same table


@dataclass
class _NodeState:
    """What the vispy view holds between syncs: the node and what it shows."""

    node: Any
    geometry: int
    table: int


class PuzzleLabels(_private.LabelsTypeString, _private.Custom3DTexturePlaceholder, Labels):
    """A Labels layer drawn by the custom label-volume visual in 3D.

    Parameters are those of :class:`napari.layers.Labels`, plus the puzzle state
    (keyword only): ``puzzle_mode``, ``puzzle_level``, ``puzzle_opacity_unit``,
    ``puzzle_shading``, ``puzzle_outline``, ``build_pyramid`` and optionally
    ``puzzle_pyramid`` (a prebuilt :class:`~napari_volume_puzzle.render.mixture.MixturePyramid`
    or :class:`~napari_volume_puzzle.render.mixture.DenseLabels` of exactly ``data``).

    Events
    ------
    custom_3d
        The custom node's data, colours, mode or level changed.
    """

    def __init__(
        self,
        data: Any,
        *,
        puzzle_mode: str = "translucent",
        puzzle_level: int | None = None,
        puzzle_opacity_unit: str | float = "voxel",
        puzzle_shading: str = "none",
        puzzle_outline: bool = False,
        puzzle_context_alpha: float = CONTEXT_ALPHA,
        build_pyramid: bool = True,
        puzzle_pyramid: MixturePyramid | DenseLabels | None = None,
        puzzle_prepared: PreparedGeometry | None = None,
        puzzle_factor: int = 1,
        **kwargs: Any,
    ) -> None:
        # set before napari's first slice: _raw_to_displayed reads them
        self._pz_disabled: str | None = None
        self._pz_gl_failed: str | None = None  # sticky: a GL failure is not retried
        self._pz_prepared: PreparedGeometry | None = None
        self._pz_factor = v.as_int(puzzle_factor, "puzzle_factor", low=1)  # level 0 reduction
        self._pz_source_level = 0  # the level of the user's multiscale layer this layer shows
        self._pz_reduced: str | None = None  # the notice shown for the current reduction
        self._pz_rebuilding = False  # a background rebuild runs
        self._pz_rebuild_again = False  # the data changed while it ran
        # edits of the data that napari reports without their region (data replaced, undo,
        # redo, rebuild()); painted regions come with labels_update (see PuzzleVolume.remove)
        self._pz_edits = 0
        super().__init__(data, **kwargs)
        # custom_3d: the node must be brought up to date; custom_3d_failed(reason=...): the
        # GL side could not build or update it, napari's own rendering took over
        self.events.add(custom_3d=Event, custom_3d_failed=Event)
        self._pz_mode = v.as_choice(puzzle_mode, "puzzle_mode", MODES)
        self._pz_level = v.as_optional_int(puzzle_level, "puzzle_level", low=0)
        self._pz_opacity_unit = _check_opacity_unit(puzzle_opacity_unit)
        self._pz_shading = v.as_choice(puzzle_shading, "puzzle_shading", SHADINGS)
        self._pz_outline = _check_outline(puzzle_outline, "puzzle_outline")
        self._pz_context_alpha = v.as_float(puzzle_context_alpha, "puzzle_context_alpha", low=0.0, high=1.0)
        self._pz_build_pyramid = bool(build_pyramid)
        # the CPU side of the current build, held only until the node has uploaded it
        # (host memory: the GPU copy is the one drawn; see puzzle_dense)
        self._pz_dense: DenseLabels | None = None
        self._pz_levels: list | None = None
        self._pz_dense_ids: np.ndarray | None = None  # DenseLabels.ids of the build; None: none
        self._pz_colored: _Colored | None = None  # a table made in a worker for this build
        self._pz_has_levels = False  # the build's mixture levels are done
        self._pz_geometry = 0  # generation of dense index + levels
        self._pz_table_gen = 0
        self._pz_stale = True
        self._pz_ids = np.zeros(0, np.uint64)
        self._pz_rgba = np.zeros((0, 4), np.float32)
        self._pz_table = np.zeros((1, 4), np.float32)
        if puzzle_pyramid is not None:
            given = puzzle_pyramid.dense if isinstance(puzzle_pyramid, MixturePyramid) else puzzle_pyramid
            expected = gpu.reduced_shape(np.shape(self.data), self._pz_factor) if self.ndim == 3 else None
            if not isinstance(given, DenseLabels) or given.index.shape != expected:
                raise ValueError(
                    "puzzle_pyramid must be a MixturePyramid or DenseLabels of data "
                    f"(shape {tuple(np.shape(self.data))}, reduced by puzzle_factor={self._pz_factor}: {expected})"
                )
        if puzzle_prepared is not None and (
            puzzle_pyramid is None
            or not isinstance(puzzle_prepared, PreparedGeometry)
            or puzzle_prepared.index is not given.index
        ):
            raise ValueError("puzzle_prepared must be prepare_geometry() of puzzle_pyramid's dense index")
        if isinstance(puzzle_pyramid, MixturePyramid):
            self._pz_adopt(puzzle_pyramid.dense, list(puzzle_pyramid.levels), puzzle_prepared)
        elif isinstance(puzzle_pyramid, DenseLabels):
            self._pz_adopt(puzzle_pyramid, None if self._pz_build_pyramid else [], puzzle_prepared)
        self.events.data.connect(self._pz_data_replaced)
        self.events.scale.connect(lambda event=None: self.events.custom_3d())  # the opacity unit
        # napari emits `paint` before it writes an unblocked edit (data_setitem) and after
        # the writes of a stroke, and `labels_update` after every write it displays: mark
        # stale on the first, rebuild on the second (napari's own view updates then too)
        self.events.paint.connect(self._pz_mark_stale)
        self.events.labels_update.connect(self._pz_invalidate)

    # ------------------------------------------------------------------ state
    @property
    def puzzle_dense(self) -> DenseLabels | None:
        """Dense index of the data as last built (None before the first build).

        The layer gives its copy of the index up once the GPU holds it (at 512^3 it is
        256 MB of host memory); this property then computes it again from the data (a
        full pass over the volume). :attr:`puzzle_segment_ids` costs nothing.
        """
        if self._pz_dense is not None or self._pz_dense_ids is None:
            return self._pz_dense
        return _dense_level0(self.data, self._pz_factor)

    @property
    def puzzle_segment_ids(self) -> np.ndarray | None:
        """``(n,)`` uint64 label ids of dense ids ``1..n`` as last built (None before a build)."""
        return self._pz_dense_ids

    @property
    def puzzle_gl_failure(self) -> str | None:
        """Why the GL side gave the custom visual up (a texture it could not allocate), or None.

        The layer is then drawn by napari's own labels rendering, in the same colours, and
        ``events.custom_3d_failed(reason=...)`` was emitted once.
        """
        return self._pz_gl_failed

    @property
    def puzzle_reduction(self) -> tuple[int, str | None]:
        """``(factor, notice)``: level 0 is drawn reduced ``factor`` times along each axis
        (each voxel the most frequent label of a ``factor^3`` block) because the full
        volume does not fit the GPU; ``(1, None)`` when it is drawn at full resolution."""
        return self._pz_factor, self._pz_reduced

    @property
    def puzzle_disabled(self) -> str | None:
        """Why the custom visual is not used for this data (None when it is)."""
        return self._pz_disabled

    @property
    def puzzle_opacity_unit(self) -> str | float:
        """What a segment's opacity is per: ``"voxel"``, ``"volume"`` (an eighth of the
        volume's largest physical extent) or a physical thickness in the layer's scale units."""
        return self._pz_opacity_unit

    @puzzle_opacity_unit.setter
    def puzzle_opacity_unit(self, value: str | float) -> None:
        self._pz_opacity_unit = _check_opacity_unit(value)
        self.events.custom_3d()

    @property
    def puzzle_shading(self) -> str:
        """Translucent shading: ``"none"`` (flat colours) or ``"boundary"`` (each sample
        lit by its segment's boundary normal); first hit always shades."""
        return self._pz_shading

    @puzzle_shading.setter
    def puzzle_shading(self, value: str) -> None:
        self._pz_shading = v.as_choice(value, "puzzle_shading", SHADINGS)
        self.events.custom_3d()

    @property
    def puzzle_outline(self) -> bool:
        """Darken samples next to another segment across a lateral axis (both modes)."""
        return self._pz_outline

    @puzzle_outline.setter
    def puzzle_outline(self, value: bool) -> None:
        self._pz_outline = _check_outline(value, "puzzle_outline")
        self.events.custom_3d()

    @property
    def puzzle_context_alpha(self) -> float:
        """Alpha at or below which segments are faint context, drawn in cubes while some
        segment is brighter (translucent mode; 0: off; see
        :attr:`~napari_volume_puzzle.render.visual.LabelVolumeVisual.context_alpha`)."""
        return self._pz_context_alpha

    @puzzle_context_alpha.setter
    def puzzle_context_alpha(self, value: float) -> None:
        self._pz_context_alpha = v.as_float(value, "puzzle_context_alpha", low=0.0, high=1.0)
        self.events.custom_3d()

    def _pz_length_scale(self) -> tuple[float, float, float]:
        shape = tuple(int(s) for s in np.shape(self.data))[-3:]
        scale = tuple(abs(float(s)) for s in self.scale[-3:])
        f = self._pz_factor  # a reduced voxel is f voxels thick
        z, y, x = length_scale(self._pz_opacity_unit, shape, scale)
        return (z * f, y * f, x * f)

    @property
    def puzzle_mode(self) -> str:
        """``"translucent"`` or ``"first_hit"``."""
        return self._pz_mode

    @puzzle_mode.setter
    def puzzle_mode(self, value: str) -> None:
        self._pz_mode = v.as_choice(value, "puzzle_mode", MODES)
        self.events.custom_3d()

    @property
    def puzzle_level(self) -> int | None:
        """Forced mixture level, or None for the automatic level from the screen footprint."""
        return self._pz_level

    @puzzle_level.setter
    def puzzle_level(self, value: int | None) -> None:
        self._pz_level = v.as_optional_int(value, "puzzle_level", low=0)
        self.events.custom_3d()

    @property
    def puzzle_table(self) -> np.ndarray:
        """The ``(n + 1, 4)`` float32 colour table over dense ids (a read-only view)."""
        view = self._pz_table.view()
        view.setflags(write=False)
        return view

    def _custom_3d_draws(self) -> bool:
        """Whether the custom node draws the 3D view (napari's own texture is then a placeholder)."""
        return self._pz_disabled is None and self._pz_gl_failed is None

    def _pz_mark_stale(self, event: Any = None) -> None:
        self._pz_stale = True

    def _pz_invalidate(self, event: Any = None) -> None:
        self._pz_stale = True
        self.events.custom_3d()

    def _pz_data_replaced(self, event: Any = None) -> None:
        self._pz_edits += 1
        self._pz_invalidate()

    def undo(self) -> None:
        self._pz_stale = True  # before napari's refresh, which redraws
        self._pz_edits += 1
        super().undo()
        self._pz_invalidate()

    def redo(self) -> None:
        self._pz_stale = True
        self._pz_edits += 1
        super().redo()
        self._pz_invalidate()

    def _pz_adopt(
        self,
        dense: DenseLabels,
        levels: list | None,
        prepared: PreparedGeometry | None = None,
        colored: _Colored | None = None,
    ) -> None:
        """Use ``dense`` (and ``levels``; None: build the pyramid, in the background if big).

        ``prepared``: :func:`~napari_volume_puzzle.render.visual.prepare_geometry` of
        ``dense.index``, handed to the node instead of packing on the GL thread.
        """
        # the data and factor of a built pyramid, for the view cache (zarr-backed data only)
        source = (self.data, self._pz_factor)
        background = (
            levels is None
            and dense.index.size >= BACKGROUND_VOXELS
            and _start_worker(
                self._pz_pyramid_levels,
                dense,
                True,
                source,
                done=lambda result: self._pz_pyramid_done(dense, *result),
            )
        )
        if levels is None and not background:
            levels, _ = self._pz_pyramid_levels(dense, False, source)
        self._pz_prepared = prepared if prepared is not None and prepared.index is dense.index else None
        self._pz_dense = dense
        self._pz_dense_ids = dense.ids
        self._pz_colored = colored
        self._pz_levels = levels or []  # level 0 only until a background pyramid is done
        self._pz_has_levels = levels is not None
        self._pz_geometry += 1
        self._pz_stale = False
        self._pz_remap()

    @staticmethod
    def _pz_pyramid_levels(
        dense: DenseLabels, prepare: bool = False, source: tuple[Any, int] | None = None
    ) -> tuple[list, PreparedGeometry | None]:
        """The pyramid's levels (and, if ``prepare``, the node's geometry for the upload with them).

        ``source``: ``(data, factor)`` that ``dense`` was built from; the pyramid then goes
        to the view cache when ``data`` is zarr-backed (:mod:`~napari_volume_puzzle.render.cache`).
        """
        t0 = time.perf_counter()
        pyramid = build_mixture_pyramid(dense)
        levels = list(pyramid.levels)
        logger.info("mixture pyramid of %s: %.3f s", dense.index.shape, time.perf_counter() - t0)
        if source is not None:
            view_cache.store(source[0], pyramid, source[1])  # for the next view of zarr-backed data
        return levels, prepare_geometry(dense.index, levels) if prepare else None

    def _pz_pyramid_done(self, dense: DenseLabels, levels: list, prepared: PreparedGeometry | None = None) -> None:
        """A background pyramid is ready (main thread); dropped if the data changed meanwhile."""
        if self._pz_dense_ids is not dense.ids or self._pz_stale:
            return
        self._pz_dense = dense  # for the node's upload of the levels with it
        self._pz_levels = levels
        self._pz_has_levels = True
        if prepared is not None:
            self._pz_prepared = prepared
        self._pz_geometry += 1
        self.events.custom_3d()

    @property
    def puzzle_levels_ready(self) -> bool:
        """Whether the mixture levels of the current data are built (or not wanted)."""
        return not self._pz_build_pyramid or self._pz_has_levels or self._pz_dense_ids is None

    def _pz_unusable(self) -> str | None:
        """Why the current data cannot go to the custom visual, or None."""
        if self._pz_gl_failed is not None:
            return self._pz_gl_failed
        if self.multiscale:
            return "multiscale data"
        if self.ndim != 3:
            return f"the layer is {self.ndim}D (the custom visual draws 3D volumes)"
        return None

    def _pz_ensure_built(self) -> None:
        """Rebuild the dense index (and pyramid) if the data changed since the last build.

        A big volume that is already drawn (``BACKGROUND_VOXELS`` and more; an edit, say)
        is rebuilt in a worker: the node keeps drawing the last build until the new one is
        ready, and edits made meanwhile start one more rebuild when it is done.
        """
        if not self._pz_stale:
            return
        reason = self._pz_unusable()
        if reason is None:
            shape = tuple(int(s) for s in np.shape(self.data))
            try:
                factor, why = _reduction(shape)
            except ValueError as exc:
                reason = str(exc)
        if reason is None and self._pz_dense_ids is not None and int(np.prod(shape)) >= BACKGROUND_VOXELS:
            if self._pz_rebuilding:
                self._pz_rebuild_again = True
                self._pz_stale = False
                return
            data = self.data
            job = functools.partial(
                prepare_puzzle_volume,
                data,
                build_pyramid=self._pz_build_pyramid,
                reduction=(factor, why),
                colors=(self._pz_ids, self._pz_rgba),
            )
            if _start_worker(job, done=self._pz_rebuild_done):
                self._pz_rebuilding = True
                self._pz_rebuild_again = False
                self._pz_stale = False  # the last build draws meanwhile
                return
        if reason is None:
            self._pz_set_reduction(factor, why)
            dense = _dense_level0(self.data, factor)
            if dense.n > MAX_DENSE_ID:
                reason = f"{dense.n} segments (the custom visual holds at most {MAX_DENSE_ID})"
        if reason is not None:
            if self._pz_disabled != reason:
                logger.warning(
                    "puzzle volume %r: custom visual not used: %s; napari's labels "
                    "rendering shows the segment colours instead",
                    self.name,
                    reason,
                )
            self._pz_disabled = reason
            self._pz_stale = False
            self._pz_drop_build()
            apply_segment_colors(self, self._pz_ids, self._pz_rgba)
            self._custom_3d_real_texture()
            return
        self._pz_disabled = None
        self._pz_adopt(dense, None if self._pz_build_pyramid else [])

    def _pz_rebuild_done(self, built: PreparedVolume) -> None:
        """A background rebuild is ready (main thread): adopt it unless it is out of date."""
        self._pz_rebuilding = False
        again = self._pz_rebuild_again or self.data is not built.data
        self._pz_rebuild_again = False
        if self.data is built.data and self._pz_disabled is None and built.dense.n <= MAX_DENSE_ID:
            self._pz_set_reduction(built.factor, built.reason)
            levels = list(built.pyramid.levels) if built.pyramid is not None else []
            self._pz_adopt(built.dense, levels, built.geometry, built.colors)
            self.events.custom_3d()
        if again:  # edited while it ran: once more, from the data as it is now
            self._pz_invalidate()

    def _pz_set_reduction(self, factor: int, why: str | None) -> None:
        """Take the level-0 reduction of the current data; a new one is announced once."""
        notice = None if factor == 1 else _reduction_notice(self.name, tuple(np.shape(self.data)), factor, why)
        self._pz_factor = factor
        if notice is not None and notice != self._pz_reduced:
            _notify_reduction(notice)
        self._pz_reduced = notice

    def _pz_drop_build(self) -> None:
        self._pz_colored = None
        self._pz_dense = None
        self._pz_levels = None
        self._pz_dense_ids = None
        self._pz_has_levels = False

    def _pz_remap(self) -> None:
        if self._pz_dense_ids is not None:
            pre = self._pz_colored
            if pre is not None and pre.matches(self._pz_dense_ids, self._pz_ids, self._pz_rgba):
                self._pz_table = pre.table  # the node takes the block data made with it
            else:
                self._pz_table = _table_from(self._pz_dense_ids, self._pz_ids, self._pz_rgba)
            self._pz_table_gen += 1

    def _pz_set_colors(self, ids: np.ndarray, rgba: np.ndarray, *, colormap_2d: bool) -> None:
        """Store validated colours; put them on the napari colormap too if ``colormap_2d``."""
        self._pz_ids, self._pz_rgba = ids, rgba
        if not self._pz_stale:
            self._pz_remap()
        if colormap_2d or self._pz_disabled is not None:
            apply_segment_colors(self, ids, rgba)
        self.events.custom_3d()

    def _pz_apply_colormap(self) -> None:
        apply_segment_colors(self, self._pz_ids, self._pz_rgba)

    # ----------------------------------------------------- vispy view protocol
    def custom_3d_sync(self, state: _NodeState | None) -> _NodeState | None:
        """Bring the custom 3D node up to date (called by the vispy view, GL side).

        Returns ``None`` when napari's own rendering must draw the layer.
        """
        self._pz_ensure_built()
        if self._pz_disabled is not None or self._pz_dense_ids is None:
            return None
        try:
            return self._pz_sync_node(state)
        except Exception as exc:  # e.g. GL_OUT_OF_MEMORY from a texture upload: never abort
            reason = f"the GL side could not build the label volume ({exc})"
            logger.warning("puzzle volume %r: %s; napari's labels rendering shows the colours", self.name, reason)
            self._pz_disabled = self._pz_gl_failed = reason
            self._pz_drop_build()
            apply_segment_colors(self, self._pz_ids, self._pz_rgba)
            self._custom_3d_real_texture()
            self.events.custom_3d_failed(reason=reason)
            return None

    def _pz_take_prepared(self, index: np.ndarray) -> PreparedGeometry | None:
        """The precomputed geometry of ``index`` if there is one (used once: it is big)."""
        prepared, self._pz_prepared = self._pz_prepared, None
        return prepared if prepared is not None and prepared.index is index else None

    def _pz_sync_node(self, state: _NodeState | None) -> _NodeState:
        if self._pz_dense is None and (state is None or state.geometry != self._pz_geometry):
            # an earlier node took the build (a new vispy view of the layer): build it again
            self._pz_adopt(_dense_level0(self.data, self._pz_factor), None if self._pz_build_pyramid else [])
        try:
            return self._pz_update_node(state)
        finally:
            # uploaded (vispy's command queue holds the arrays until the next draw): the
            # layer keeps no copy; a background pyramid brings its index back with it
            self._pz_dense = None
            self._pz_levels = None

    def _pz_update_node(self, state: _NodeState | None) -> _NodeState:
        assert self._pz_dense is not None or (state is not None and state.geometry == self._pz_geometry)
        if state is None:
            from ..render import LabelVolume

            assert self._pz_dense is not None
            index = self._pz_dense.index
            levels = self._pz_levels or None

            t0 = time.perf_counter()
            node = LabelVolume(
                index,
                self._pz_table,
                levels,
                mode=self._pz_mode,
                level=self._pz_level,
                length_scale=self._pz_length_scale(),
                prepared=self._pz_take_prepared(index),
                shading=self._pz_shading,
                outline=self._pz_outline,
                voxel_factor=self._pz_factor,
                context_alpha=self._pz_context_alpha,
            )
            logger.info("label volume node for %s: %.3f s", index.shape, time.perf_counter() - t0)
            return _NodeState(node, self._pz_geometry, self._pz_table_gen)
        node = state.node
        if state.geometry != self._pz_geometry:
            assert self._pz_dense is not None
            index = self._pz_dense.index
            node.set_data(
                index,
                levels=self._pz_levels or None,
                colors=self._pz_table,
                prepared=self._pz_take_prepared(index),
                voxel_factor=self._pz_factor,
            )
            state.geometry, state.table = self._pz_geometry, self._pz_table_gen
        elif state.table != self._pz_table_gen:
            node.set_colors(self._pz_table)
            state.table = self._pz_table_gen
        if node.mode != self._pz_mode:
            node.mode = self._pz_mode
        if node.shading != self._pz_shading:
            node.shading = self._pz_shading
        if node.outline != self._pz_outline:
            node.outline = self._pz_outline
        if node.context_alpha != self._pz_context_alpha:
            node.context_alpha = self._pz_context_alpha
        if node.length_scale != self._pz_length_scale():
            node.length_scale = self._pz_length_scale()
        if node.level != self._pz_level:
            node.level = self._pz_level
        return state


class PuzzleVolume:
    """Handle of a label volume shown by :func:`add_puzzle_volume`.

    Attributes
    ----------
    source_layer : napari.layers.Labels
        The user's layer (hidden while the puzzle layer shows; untouched otherwise).
    fallback_reason : str or None
        Why the custom visual is not used (colours then go to ``source_layer``).
    gl_failure : str or None
        Why the GL side gave the custom visual up after the view was made (property; the
        puzzle layer then draws through napari's rendering, see
        :attr:`PuzzleLabels.puzzle_gl_failure`).

    Examples
    --------
    On a viewer model (no window, so no display is needed):

    >>> from napari.components import ViewerModel
    >>> from napari_volume_puzzle import add_puzzle_volume
    >>> vol = np.zeros((8, 8, 8), np.uint64)
    >>> vol[1:4, 1:4, 1:4], vol[5:7, 5:7, 5:7] = 7, 2**63
    >>> viewer = ViewerModel(ndisplay=3)
    >>> pv = add_puzzle_volume(viewer, viewer.add_labels(vol, name="cells"))
    >>> pv.set_colors(np.array([2**63], np.uint64), np.array([[0.0, 1.0, 0.0, 1.0]]))
    >>> pv.layer.puzzle_table  # the colour table: background, then the ids in order
    array([[0., 0., 0., 0.],
           [0., 0., 0., 0.],
           [0., 1., 0., 1.]], dtype=float32)
    >>> pv.mode = "first_hit"
    >>> pv.layer.puzzle_mode
    'first_hit'
    >>> pv.remove()
    >>> [layer.name for layer in viewer.layers], pv.source_layer.visible
    (['cells'], True)
    """

    def __init__(
        self,
        viewer: Any,
        source: Labels,
        layer: Labels,
        *,
        fallback_reason: str | None = None,
        ids: np.ndarray | None,
        rgba: np.ndarray | None,
        mode: str,
        level: int | None,
    ) -> None:
        self._viewer = viewer
        self.source_layer = source
        self._layer = layer
        self.fallback_reason = fallback_reason
        self._removed = False
        self._mode = mode
        self._level = level
        self._source_visible = bool(source.visible)
        self._source_colormap = source.colormap if fallback_reason is not None else None
        self._ids, self._rgba = ids, rgba
        self._cmap_stale = True
        # whether napari's kept slice of the hidden source is still its picture (remove())
        self._source_changed = False
        self._edits_at_hide = 0
        self._history_at_hide: tuple[int, int] | None = None
        if isinstance(layer, PuzzleLabels):
            if ids is None or rgba is None:
                raise ValueError("a PuzzleLabels layer needs its segment colours: pass ids and rgba")
            source.visible = False
            self._edits_at_hide = layer._pz_edits
            self._history_at_hide = _private.history_lengths(source)
            self._follow_slice_inputs(True)
            if _private.release_hidden_volume_texture(viewer, source):
                logger.info("freed the 3D texture of the hidden layer %r", source.name)
            viewer.dims.events.ndisplay.connect(self._on_ndisplay)
            viewer.layers.events.removed.connect(self._on_layer_removed)
            source.events.data.connect(self._on_source_data)
            # edits of the user's layer (paint, fill, data_setitem): napari emits `paint`
            # before an unblocked write and after a stroke's writes; rebuild once the
            # write is done (the next event-loop turn), and at once for a stroke's end
            source.events.paint.connect(self._on_source_paint)
            source.events.labels_update.connect(self._on_source_written)
            layer.events.labels_update.connect(self._on_view_written)
            layer._pz_set_colors(ids, rgba, colormap_2d=self._in_2d())
            self._cmap_stale = not self._in_2d()
        elif ids is not None and rgba is not None:
            apply_segment_colors(layer, ids, rgba)
            self._cmap_stale = False

    # ----------------------------------------------------------- properties
    @property
    def gl_failure(self) -> str | None:
        return getattr(self._layer, "puzzle_gl_failure", None)

    @property
    def layer(self) -> Labels:
        """The napari layer that shows the volume (the user's layer in the fallback)."""
        return self._layer

    @property
    def dense(self) -> DenseLabels | None:
        """The dense index the custom visual draws (None in the fallback).

        Computed again from the data once the GPU holds it (see
        :attr:`PuzzleLabels.puzzle_dense`); :attr:`segment_ids` is free.
        """
        return self._layer.puzzle_dense if isinstance(self._layer, PuzzleLabels) else None

    @property
    def segment_ids(self) -> np.ndarray | None:
        """``(n,)`` uint64 label ids the custom visual draws, sorted (None in the fallback)."""
        return self._layer.puzzle_segment_ids if isinstance(self._layer, PuzzleLabels) else None

    @property
    def mode(self) -> str:
        """``"translucent"`` (front-to-back accumulation) or ``"first_hit"`` (opaque first hit)."""
        return self._mode

    @mode.setter
    def mode(self, value: str) -> None:
        self._mode = v.as_choice(value, "mode", MODES)
        if isinstance(self._layer, PuzzleLabels):
            self._layer.puzzle_mode = self._mode

    @property
    def shading(self) -> str:
        """Translucent shading, ``"none"`` or ``"boundary"`` (see :func:`add_puzzle_volume`)."""
        return self._layer.puzzle_shading if isinstance(self._layer, PuzzleLabels) else "none"

    @shading.setter
    def shading(self, value: str) -> None:
        shading = v.as_choice(value, "shading", SHADINGS)
        if isinstance(self._layer, PuzzleLabels):
            self._layer.puzzle_shading = shading

    @property
    def outline(self) -> bool:
        """Segment outlines on or off (see :func:`add_puzzle_volume`)."""
        return self._layer.puzzle_outline if isinstance(self._layer, PuzzleLabels) else False

    @outline.setter
    def outline(self, value: bool) -> None:
        outline = _check_outline(value)
        if isinstance(self._layer, PuzzleLabels):
            self._layer.puzzle_outline = outline

    @property
    def context_alpha(self) -> float:
        """Faint-context limit of the view (see :attr:`PuzzleLabels.puzzle_context_alpha`)."""
        return self._layer.puzzle_context_alpha if isinstance(self._layer, PuzzleLabels) else 0.0

    @context_alpha.setter
    def context_alpha(self, value: float) -> None:
        alpha = v.as_float(value, "context_alpha", low=0.0, high=1.0)
        if isinstance(self._layer, PuzzleLabels):
            self._layer.puzzle_context_alpha = alpha

    @property
    def opacity_unit(self) -> str | float:
        """What a segment's opacity is per (see :func:`add_puzzle_volume`)."""
        return self._layer.puzzle_opacity_unit if isinstance(self._layer, PuzzleLabels) else "voxel"

    @opacity_unit.setter
    def opacity_unit(self, value: str | float) -> None:
        unit = _check_opacity_unit(value)
        if isinstance(self._layer, PuzzleLabels):
            self._layer.puzzle_opacity_unit = unit

    @property
    def level(self) -> int | None:
        """Forced mixture level (0 = exact ids), or None for the automatic level."""
        return self._level

    @level.setter
    def level(self, value: int | None) -> None:
        self._level = v.as_optional_int(value, "level", low=0)
        if isinstance(self._layer, PuzzleLabels):
            self._layer.puzzle_level = self._level

    # -------------------------------------------------------------- actions
    def set_colors(self, segment_ids: np.ndarray, rgba: np.ndarray) -> None:
        """Colour each listed segment; unlisted segments become transparent.

        Parameters
        ----------
        segment_ids : np.ndarray
            ``(n,)`` label ids, any integer dtype up to uint64 (exact; ids absent
            from the volume are ignored; for repeated ids the later entry wins).
        rgba : np.ndarray
            ``(n, 4)`` straight RGBA in ``[0, 1]`` (clipped). In 3D translucent mode
            alpha is the opacity per voxel length.

        Notes
        -----
        In 3D only the ``(n_segments + 1, 4)`` colour table is uploaded. In 2D (and
        in the fallback) the colours go to the napari layer's colormap.
        """
        self._check_alive()
        ids, rgba = _check_segment_colors(segment_ids, rgba)
        self._ids, self._rgba = ids, rgba
        if isinstance(self._layer, PuzzleLabels):
            in_2d = self._in_2d()
            self._layer._pz_set_colors(ids, rgba, colormap_2d=in_2d)
            self._cmap_stale = not in_2d
        else:
            apply_segment_colors(self._layer, ids, rgba)

    def rebuild(self) -> None:
        """Rebuild the dense index and pyramid (after in-place edits napari did not see)."""
        self._check_alive()
        if isinstance(self._layer, PuzzleLabels):
            self._layer._pz_data_replaced()

    def remove(self) -> None:
        """Take the puzzle view out and restore the user's layer as it was (idempotent).

        Also happens by itself when the puzzle layer is deleted from the layer list.
        """
        if self._removed:
            return
        self._removed = True
        source = self.source_layer
        if isinstance(self._layer, PuzzleLabels):
            self._viewer.dims.events.ndisplay.disconnect(self._on_ndisplay)
            self._viewer.layers.events.removed.disconnect(self._on_layer_removed)
            source.events.data.disconnect(self._on_source_data)
            source.events.paint.disconnect(self._on_source_paint)
            source.events.labels_update.disconnect(self._on_source_written)
            self._layer.events.labels_update.disconnect(self._on_view_written)
            self._follow_slice_inputs(False)
            edited = self._source_changed or self._layer._pz_edits != self._edits_at_hide or self._source_undone()
            if self._layer in self._viewer.layers:
                self._viewer.layers.remove(self._layer)
            # showing the layer again re-slices it (napari refreshes a layer that becomes
            # visible: 0.5 s at 512^3), which also shows what was painted through the
            # puzzle layer; unedited, napari's kept slice is shown as it is; a layer that
            # stays hidden is re-sliced when it is shown
            if not (self._source_visible and not edited and _private.show_kept_slice(source)):
                source.visible = self._source_visible
            if source in self._viewer.layers:
                try:
                    self._viewer.layers.selection.active = source
                except Exception:
                    logger.debug("could not reselect the source layer", exc_info=True)
        elif self._source_colormap is not None:
            source.colormap = self._source_colormap

    # ------------------------------------------------------------- internals
    def _check_alive(self) -> None:
        if self._removed:
            raise ValueError("this puzzle volume was removed")

    def _in_2d(self) -> bool:
        return int(self._viewer.dims.ndisplay) == 2

    def _follow_slice_inputs(self, on: bool) -> None:
        """(Dis)connect the events of the user's layer that outdate napari's kept slice of it."""
        for name in _SLICE_INPUTS:
            emitter = getattr(self.source_layer.events, name, None)
            if emitter is not None:
                (emitter.connect if on else emitter.disconnect)(self._on_source_changed)

    def _on_source_changed(self, event: Any = None) -> None:
        self._source_changed = True

    def _source_undone(self) -> bool:
        """Whether the user's layer may have run undo or redo while hidden (no event tells).

        Its own paints keep napari's kept slice current (napari patches it); an undo or
        redo changes the redo history, or shortens the undo history. A paint right after an
        undo looks the same, and counts too.
        """
        now, then = _private.history_lengths(self.source_layer), self._history_at_hide
        if now is None or then is None:
            return True
        return now[1] != then[1] or now[0] < then[0]

    def _on_view_written(self, event: Any = None) -> None:
        """A region of the shared data was painted through the puzzle layer: bring napari's
        kept slice of the hidden user layer up to date there (else it is sliced anew on remove)."""
        if self._source_changed:
            return
        data, offset = getattr(event, "data", None), getattr(event, "offset", None)
        if (
            data is None
            or offset is None
            or not _private.refresh_kept_region(self.source_layer, offset, np.shape(data))
        ):
            self._source_changed = True

    def _on_ndisplay(self, event: Any = None) -> None:
        if self._cmap_stale and self._in_2d() and isinstance(self._layer, PuzzleLabels):
            self._layer._pz_apply_colormap()
            self._cmap_stale = False

    def _on_layer_removed(self, event: Any = None) -> None:
        if getattr(event, "value", None) is self._layer:
            self.remove()  # the user deleted the puzzle layer: show the original again

    def _on_source_data(self, event: Any = None) -> None:
        src = self.source_layer
        level = getattr(self._layer, "_pz_source_level", 0)
        new = _level_data(src, min(level, len(src.data) - 1) if src.multiscale else 0)
        if new is not self._layer.data:
            self._layer.data = new

    def _on_source_paint(self, event: Any = None) -> None:
        if self._removed or not isinstance(self._layer, PuzzleLabels):
            return
        self._layer._pz_mark_stale()
        from qtpy.QtCore import QTimer

        QTimer.singleShot(0, self._on_source_written)  # after the write that follows the event

    def _on_source_written(self, event: Any = None) -> None:
        if self._removed or not isinstance(self._layer, PuzzleLabels):
            return
        self._layer._pz_invalidate()
        self._layer.refresh()  # the 2D slice shows the shared array too


#: events of the user's layer after which napari's kept 3D slice of it is out of date (its
#: own paints are not among them: napari patches the kept slice where it paints)
_SLICE_INPUTS = ("data", "colormap", "contour", "selected_label", "show_selected_label")

#: the live view of each user layer (weak: a deleted layer drops its entry)
_VIEWS: weakref.WeakKeyDictionary[Labels, PuzzleVolume] = weakref.WeakKeyDictionary()


def layer_placement(layer: Labels) -> dict[str, Any]:
    """Constructor arguments that put a new layer where ``layer`` is: its transforms, units
    and axis labels."""
    return dict(
        scale=layer.scale,
        translate=layer.translate,
        rotate=layer.rotate,
        shear=layer.shear,
        affine=layer.affine,
        units=layer.units,
        axis_labels=layer.axis_labels,
    )


def _copy_layer_kwargs(layer: Labels) -> dict[str, Any]:
    """Constructor arguments that reproduce a layer's placement and look."""
    return dict(
        **layer_placement(layer),
        opacity=layer.opacity,
        blending=layer.blending,
        name=f"{layer.name} (puzzle)",
        metadata=dict(layer.metadata),
        features=layer.features,
    )


def _check_call(
    viewer: Any,
    labels_layer: Labels,
    mode: str,
    level: int | None,
    opacity_unit: str | float,
    shading: str = "none",
    outline: Any = False,
) -> tuple[str, int | None, str | float, str, Any]:
    if not isinstance(labels_layer, Labels):
        raise ValueError(f"labels_layer must be a napari Labels layer, got {type(labels_layer).__name__}")
    layers = getattr(viewer, "layers", None)
    if layers is None or labels_layer not in layers:
        raise ValueError("labels_layer must be a layer of viewer (add it with viewer.add_labels first)")
    if isinstance(labels_layer, PuzzleLabels):
        raise ValueError("labels_layer is already a puzzle volume")
    return (
        v.as_choice(mode, "mode", MODES),
        v.as_optional_int(level, "level", low=0),
        _check_opacity_unit(opacity_unit),
        v.as_choice(shading, "shading", SHADINGS),
        _check_outline(outline),
    )


def _existing_view(
    viewer: Any,
    labels_layer: Labels,
    colors: Any,
    mode: str,
    level: int | None,
    opacity_unit: str | float,
    shading: str = "none",
    outline: Any = False,
) -> PuzzleVolume | None:
    """The live view of ``labels_layer`` in ``viewer``, updated to the arguments; None if none."""
    existing = _VIEWS.get(labels_layer)
    if existing is None or existing._removed or existing._viewer is not viewer:
        return None
    # one view per layer: a second call returns it (so one remove() restores the layer)
    if colors is not None:
        parsed = _colors_argument(colors, labels_layer, existing.segment_ids)
        if parsed is not None:
            existing.set_colors(*parsed)
    existing.mode = mode
    existing.level = level
    existing.opacity_unit = opacity_unit
    existing.shading = shading
    existing.outline = outline
    return existing


def add_puzzle_volume(
    viewer: Any,
    labels_layer: Labels,
    *,
    colors: Any = None,
    mode: str = "translucent",
    level: int | None = None,
    opacity_unit: str | float = "voxel",
    shading: str = "none",
    outline: bool = False,
    build_pyramid: bool = True,
) -> PuzzleVolume:
    """Show a napari Labels layer with the custom label-volume visual, kept in sync.

    Parameters
    ----------
    viewer : napari.Viewer
        The viewer holding ``labels_layer`` (a ``ViewerModel`` works too).
    labels_layer : napari.layers.Labels
        A 3D Labels layer of ``viewer`` (any integer dtype up to uint64, 0 =
        background). Its data array is shared, never copied or modified.
    colors : optional
        Initial segment colours: ``(segment_ids, rgba)``, a mapping ``{label id:
        rgba}``, or an object with ``segment_ids`` and ``rgba`` attributes (e.g. an
        :class:`~napari_volume_puzzle.auto.pipeline.AutoResult`). Default: the layer's
        current colormap.
    mode : {"translucent", "first_hit"}
        3D rendering mode.
    level : int, optional
        Force a mixture level (0 = exact ids); None: automatic from the screen footprint.
    opacity_unit : {"voxel", "volume"} or float
        What a segment's opacity ``a`` is per: a ray through a thickness ``t`` of the
        segment keeps ``(1 - a)**(t / T)`` of what lies behind it. ``"voxel"``
        (default): ``T`` is one voxel step of the ray. ``"volume"``: ``T`` is an eighth
        of the volume's largest physical extent (the layer's ``scale`` times its
        shape), so that the same opacities read alike at 128^3 and 512^3. A number:
        ``T`` itself, a physical thickness in the layer's scale units (anisotropic
        voxels are accounted for).
    shading : {"none", "boundary"}
        Translucent mode: flat colours (default), or each sample lit by a headlight on
        the boundary normal of its own segment (the gradient of the segment's indicator
        field), which brings out the segments' 3D shape. First-hit mode always shades.
    outline : bool
        Darken samples next to another segment across a lateral axis (both modes).
    build_pyramid : bool
        Build the label-mixture levels (better zoomed-out views, about ``3k/16``
        bytes per voxel more); False draws level 0 only.

    Returns
    -------
    PuzzleVolume
        The handle: ``set_colors``, ``mode``, ``level``, ``layer``, ``remove()``.

    Raises
    ------
    ValueError
        If ``labels_layer`` is not a Labels layer of ``viewer``, or an argument is invalid.

    Notes
    -----
    The puzzle layer is inserted directly above ``labels_layer``, which is hidden
    (its other state is untouched); ``remove()`` reverses both. A layer has at most one
    view: calling this again for the same layer returns the existing handle (with the
    new colours, mode and level applied). Edits of ``labels_layer`` (painting, fill,
    ``data_setitem``, a new ``data``) are followed; napari emits no event when the hidden
    layer undoes or redoes, so call :meth:`PuzzleVolume.rebuild` after ``labels_layer.undo()``
    in a script (undo in the GUI acts on the puzzle layer, which follows it). The dense index is
    built here, synchronously (timings are logged at INFO), and the pyramid too below
    ``BACKGROUND_VOXELS`` voxels (above, in a worker: level 0 is drawn meanwhile);
    :func:`add_puzzle_volume_async` does all the heavy work in a worker instead. While the
    custom node draws, napari builds no 3D texture of its own for the puzzle layer.

    Examples
    --------
    On a viewer model (no window, so no display is needed):

    >>> from napari.components import ViewerModel
    >>> vol = np.zeros((8, 8, 8), np.uint32)
    >>> vol[1:4, 1:4, 1:4], vol[5:7, 5:7, 5:7] = 7, 2**31
    >>> viewer = ViewerModel(ndisplay=3)
    >>> layer = viewer.add_labels(vol, name="cells")
    >>> pv = add_puzzle_volume(viewer, layer, colors={7: (1, 0, 0, 1), 2**31: (0, 0, 1, 0.5)})
    >>> [lay.name for lay in viewer.layers], layer.visible, pv.fallback_reason
    (['cells', 'cells (puzzle)'], False, None)
    >>> pv.dense.n, pv.layer.data is vol  # two segments; the data array is shared
    (2, True)
    >>> pv.remove()
    >>> [lay.name for lay in viewer.layers], layer.visible
    (['cells'], True)

    In a napari window (skipped here: a window needs a display):

    >>> import napari
    >>> viewer = napari.Viewer(ndisplay=3)  # doctest: +SKIP
    >>> pv = add_puzzle_volume(viewer, viewer.add_labels(vol), colors={7: "red"})  # doctest: +SKIP
    """
    mode, level, opacity_unit, shading, outline = _check_call(
        viewer, labels_layer, mode, level, opacity_unit, shading, outline
    )
    existing = _existing_view(viewer, labels_layer, colors, mode, level, opacity_unit, shading, outline)
    if existing is not None:
        return existing

    probe = _probe(labels_layer, viewer)
    dense = None
    pyramid = None
    reduction: tuple[int, str | None] = (1, None)
    source_level = 0
    if probe is None:
        source_level, reduction, _ = _view_level(labels_layer, viewer)
        data = _level_data(labels_layer, source_level)
        # zarr-backed data seen before: its view from the cache (the layer stores it after a build)
        pyramid = view_cache.load(data, reduction[0]) if build_pyramid else None
        dense = pyramid.dense if pyramid is not None else _dense_level0(data, reduction[0])
    return _attach(
        viewer,
        labels_layer,
        probe,
        dense,
        pyramid=pyramid,
        colors=colors,
        mode=mode,
        level=level,
        opacity_unit=opacity_unit,
        build_pyramid=build_pyramid,
        shading=shading,
        outline=outline,
        reduction=reduction,
        source_level=source_level,
    )


def _probe(labels_layer: Labels, viewer: Any = None) -> str | None:
    """Why the custom visual cannot show ``labels_layer`` (before its dense index), or None."""
    try:
        _private.register_layer_visual(PuzzleLabels, _private.custom_3d_labels_vispy_layer())
    except (_private.PrivateAPIError, ImportError, AttributeError, TypeError) as exc:
        return f"napari's private rendering API is not usable ({exc})"
    try:  # the layer controls that act on the view; napari's own Labels controls without them
        from .layer_controls import puzzle_labels_controls

        _private.register_layer_controls(PuzzleLabels, puzzle_labels_controls())
    except (_private.PrivateAPIError, ImportError, AttributeError, TypeError) as exc:
        logger.warning("puzzle layer controls not available (%s): napari's Labels controls are shown", exc)
    if labels_layer.ndim != 3:
        return f"the layer is {labels_layer.ndim}D (the custom visual draws 3D volumes)"
    try:
        _view_level(labels_layer, viewer)
    except ValueError as exc:
        return str(exc)
    return None


def _attach(
    viewer: Any,
    labels_layer: Labels,
    probe: str | None,
    dense: DenseLabels | None,
    *,
    colors: Any,
    mode: str,
    level: int | None,
    opacity_unit: str | float,
    build_pyramid: bool,
    shading: str = "none",
    outline: Any = False,
    pyramid: MixturePyramid | None = None,
    prepared: PreparedGeometry | None = None,
    reduction: tuple[int, str | None] = (1, None),
    colored: _Colored | None = None,
    source_level: int = 0,
) -> PuzzleVolume:
    """Insert the puzzle layer (or make the fallback handle) from a dense index built before
    (of the user's ``source_level`` array, reduced ``reduction[0]`` times for the reason
    ``reduction[1]``; ``colored``: the colour table a worker made with ``prepared``)."""
    layers = viewer.layers
    if probe is None and dense is not None and dense.n > MAX_DENSE_ID:
        probe = f"{dense.n} segments (the custom visual holds at most {MAX_DENSE_ID})"
    if probe is not None:
        dense = None
    parsed = _colors_argument(colors, labels_layer, None if dense is None else dense.ids)
    ids, rgba = parsed if parsed is not None else (None, None)
    if probe is not None:
        logger.warning(
            "add_puzzle_volume: custom visual not used for %r: %s; colours go to the Labels layer's colormap instead",
            labels_layer.name,
            probe,
        )
        handle = PuzzleVolume(
            viewer, labels_layer, labels_layer, fallback_reason=probe, ids=ids, rgba=rgba, mode=mode, level=level
        )
        _VIEWS[labels_layer] = handle
        return handle

    placement = _copy_layer_kwargs(labels_layer)
    if labels_layer.multiscale:  # one of its levels, placed as napari places it (voxel k at k * ds)
        placement["scale"] = np.asarray(labels_layer.scale) * np.asarray(labels_layer.downsample_factors[source_level])
        if source_level > 0:
            _notify_reduction(_level_notice(labels_layer, source_level, _view_level(labels_layer, viewer)[2]))
    puzzle = PuzzleLabels(
        _level_data(labels_layer, source_level),
        puzzle_mode=mode,
        puzzle_level=level,
        puzzle_opacity_unit=opacity_unit,
        puzzle_shading=shading,
        puzzle_outline=outline,
        build_pyramid=build_pyramid,
        puzzle_pyramid=pyramid if pyramid is not None and pyramid.dense is dense else dense,
        puzzle_prepared=prepared,
        puzzle_factor=reduction[0],
        **placement,
    )
    puzzle._pz_source_level = source_level
    puzzle._pz_set_reduction(*reduction)
    puzzle._pz_colored = colored  # the table (and block data) a worker made for these colours
    handle = PuzzleVolume(viewer, labels_layer, puzzle, ids=ids, rgba=rgba, mode=mode, level=level)
    _VIEWS[labels_layer] = handle
    _private.ensure_cursor_ray(viewer)  # napari's status update fails in 3D before the first mouse move
    layers.insert(list(layers).index(labels_layer) + 1, puzzle)
    layers.selection.active = puzzle
    return handle


class PendingPuzzleVolume:
    """A puzzle view being prepared in a worker thread (see :func:`add_puzzle_volume_async`).

    Attributes
    ----------
    handle : PuzzleVolume or None
        The view, once it is shown (None before, and after a cancel or an error).
    error : BaseException or None
        Why the preparation failed (the user's layer is then unchanged).
    """

    def __init__(self, viewer: Any, labels_layer: Labels, kwargs: dict[str, Any], done: Any, failed: Any) -> None:
        self._viewer = viewer
        self._layer = labels_layer
        self._data = labels_layer.data
        self._kwargs = kwargs
        self._done = done
        self._failed = failed
        self._cancel = threading.Event()
        self._reduction: tuple[int, str | None] = (1, None)  # set in the main thread before the worker
        self._level = 0  # the user's array the view draws (a level of a multiscale layer)
        self.handle: PuzzleVolume | None = None
        self.error: BaseException | None = None
        self.worker: Any = None
        self._finished = False
        viewer.layers.events.removed.connect(self._on_removed)

    @property
    def pending(self) -> bool:
        """True while the worker runs (neither shown, cancelled nor failed yet)."""
        return not self._finished

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def cancel(self) -> None:
        """Drop the preparation: the viewer stays as it is (idempotent; no effect once shown)."""
        if self._finished:
            return
        self._cancel.set()
        if self.worker is not None:
            self.worker.quit()
        self._finish()

    # ------------------------------------------------------------- internals
    def _finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        with contextlib.suppress(Exception):
            self._viewer.layers.events.removed.disconnect(self._on_removed)
        if _PENDING.get(self._layer) is self:
            del _PENDING[self._layer]

    def _on_removed(self, event: Any = None) -> None:
        if getattr(event, "value", None) is self._layer:
            self.cancel()  # the layer is gone: nothing to show

    def _stale(self) -> bool:
        return self._cancel.is_set() or self._layer not in self._viewer.layers or self._layer.data is not self._data

    def _prepare(self) -> Any:
        """The worker: one yield per step (napari's progress bar), then the PreparedVolume."""
        colors, layer = self._kwargs["colors"], self._layer

        def parsed(dense_ids: np.ndarray) -> Any:  # the colours _attach will give the view
            return _colors_argument(colors, layer, dense_ids)

        return (
            yield from _prepare_steps(
                _level_data(self._layer, self._level) if self._layer.multiscale else self._data,
                self._kwargs["build_pyramid"],
                self._cancel,
                self._reduction,
                colors=parsed,
            )
        )

    def _on_returned(self, result: Any) -> None:
        if self._finished or self._stale():
            self._finish()
            return
        try:
            self.handle = add_prepared_puzzle_volume(self._viewer, self._layer, result, **self._kwargs)
        except Exception as exc:
            self._on_error(exc)
            return
        self._finish()
        if self._done is not None:
            self._done(self.handle)

    def _on_error(self, exc: BaseException) -> None:
        if self._finished:
            return
        self.error = exc
        self._finish()
        if self._cancel.is_set():
            return
        logger.debug("puzzle view preparation failed", exc_info=exc)
        from napari.utils.notifications import show_warning

        show_warning(f"custom 3D renderer: preparing {self._layer.name!r} failed ({exc}); the layer is unchanged")
        if self._failed is not None:
            self._failed(exc)


@dataclass
class PreparedVolume:
    """What :func:`prepare_puzzle_volume` computed for a label array (see there)."""

    data: Any
    dense: DenseLabels
    pyramid: MixturePyramid | None
    geometry: PreparedGeometry | None
    factor: int = 1  # level 0 reduced this many times along each axis (to fit the GPU)
    reason: str | None = None  # why it was reduced
    colors: _Colored | None = None  # the colour table made with the geometry, if colours were given


@dataclass(frozen=True)
class _Colored:
    """A colour table made in a worker for segment colours (``ids``, ``rgba``) over the dense
    ids ``dense_ids`` of one build; the layer takes ``table`` when its colours are equal."""

    dense_ids: np.ndarray
    ids: np.ndarray
    rgba: np.ndarray
    table: np.ndarray

    def matches(self, dense_ids: np.ndarray | None, ids: np.ndarray, rgba: np.ndarray) -> bool:
        return dense_ids is self.dense_ids and np.array_equal(ids, self.ids) and np.array_equal(rgba, self.rgba)


def _prepare_steps(
    data: Any,
    build_pyramid: bool,
    cancel: threading.Event | None = None,
    reduction: tuple[int, str | None] = (1, None),
    colors: Any = None,
) -> Any:
    """Generator of :func:`prepare_puzzle_volume`: yields ``(stage, fraction)`` after each step.

    ``colors``: None, or ``colors(dense_ids)`` -> ``(segment ids, rgba)`` or None, the colours
    the view will get; their table and the node's block data are then made here too.
    """
    factor, reason = reduction
    pyramid = view_cache.load(data, factor) if build_pyramid else None  # zarr-backed data seen before
    dense = pyramid.dense if pyramid is not None else _dense_level0(data, factor, cancel)
    yield "dense index", 1 / 3
    if dense.n > MAX_DENSE_ID or (cancel is not None and cancel.is_set()):
        return PreparedVolume(data, dense, None, None, factor, reason)  # the fallback needs no more
    if pyramid is None and build_pyramid:
        pyramid = build_mixture_pyramid(dense)
        view_cache.store(data, pyramid, factor)  # for the next view of zarr-backed data
    yield "mixture pyramid", 2 / 3
    if cancel is not None and cancel.is_set():
        return PreparedVolume(data, dense, None, None, factor, reason)
    levels = pyramid.levels if pyramid is not None else None
    parsed = colors(dense.ids) if colors is not None else None
    colored = None
    if parsed is not None:
        ids, rgba = parsed
        colored = _Colored(dense.ids, ids, rgba, _table_from(dense.ids, ids, rgba))
    geometry = prepare_geometry(dense.index, levels, colors=None if colored is None else colored.table)
    return PreparedVolume(data, dense, pyramid, geometry, factor, reason, colored)


def prepare_puzzle_volume(
    data: Any,
    *,
    build_pyramid: bool = True,
    progress: Any = None,
    reduction: tuple[int, str | None] = (1, None),
    colors: tuple[np.ndarray, np.ndarray] | None = None,
) -> PreparedVolume:
    """The heavy part of :func:`add_puzzle_volume`, for a worker thread (no napari, no GL).

    Computes the dense index, the mixture pyramid (if ``build_pyramid``) and the node's
    packed geometry of a 3D label array; ``progress(stage, fraction)`` is called after
    each step (it may raise to stop). Hand the result to :func:`add_prepared_puzzle_volume`
    in the main thread. ``reduction``: ``(factor, reason)``, level 0 reduced ``factor``
    times to fit the GPU (ask in the main thread with
    :func:`~napari_volume_puzzle.render.gpu.reduction_factor`); default full resolution.
    ``colors``: validated ``(segment ids, rgba)`` the view will show; the colour table and
    the node's block data for them are then made here too.
    """
    given = None if colors is None else (lambda dense_ids: colors)
    gen = _prepare_steps(data, build_pyramid, reduction=reduction, colors=given)
    try:
        while True:
            stage, fraction = next(gen)
            if progress is not None:
                progress(stage, fraction)
    except StopIteration as stop:
        return stop.value


def add_prepared_puzzle_volume(
    viewer: Any,
    labels_layer: Labels,
    prepared: PreparedVolume,
    *,
    colors: Any = None,
    mode: str = "translucent",
    level: int | None = None,
    opacity_unit: str | float = "voxel",
    build_pyramid: bool = True,
    shading: str = "none",
    outline: Any = False,
) -> PuzzleVolume:
    """:func:`add_puzzle_volume` from :func:`prepare_puzzle_volume` of ``labels_layer.data``.

    The main-thread part only: the puzzle layer is inserted with everything precomputed.

    Raises
    ------
    ValueError
        As :func:`add_puzzle_volume`, and if ``prepared`` is not of the layer's current
        data array (it was replaced meanwhile).
    """
    mode, level, opacity_unit, shading, outline = _check_call(
        viewer, labels_layer, mode, level, opacity_unit, shading, outline
    )
    arrays = list(labels_layer.data) if labels_layer.multiscale else [labels_layer.data]
    source_level = next(
        (k for k, a in enumerate(arrays) if isinstance(prepared, PreparedVolume) and prepared.data is a), None
    )
    if source_level is None:
        raise ValueError("prepared is not prepare_puzzle_volume() of the layer's current data (or one of its levels)")
    existing = _existing_view(viewer, labels_layer, colors, mode, level, opacity_unit, shading, outline)
    if existing is not None:
        return existing
    return _attach(
        viewer,
        labels_layer,
        _probe(labels_layer, viewer),
        prepared.dense,
        colors=colors,
        mode=mode,
        level=level,
        opacity_unit=opacity_unit,
        build_pyramid=build_pyramid,
        shading=shading,
        outline=outline,
        pyramid=prepared.pyramid,
        prepared=prepared.geometry,
        reduction=(prepared.factor, prepared.reason),
        colored=prepared.colors,
        source_level=source_level,
    )


#: the preparations under way, per user layer
_PENDING: weakref.WeakKeyDictionary[Labels, PendingPuzzleVolume] = weakref.WeakKeyDictionary()


def add_puzzle_volume_async(
    viewer: Any,
    labels_layer: Labels,
    *,
    colors: Any = None,
    mode: str = "translucent",
    level: int | None = None,
    opacity_unit: str | float = "voxel",
    build_pyramid: bool = True,
    shading: str = "none",
    outline: Any = False,
    done: Any = None,
    failed: Any = None,
    progress: Any = None,
) -> PendingPuzzleVolume:
    """:func:`add_puzzle_volume` with the heavy preparation in a worker thread.

    The dense index, the mixture pyramid and the node's packed geometry are computed in
    a napari worker; the user's layer stays shown meanwhile, and ``progress(stage,
    fraction)`` is called in the main thread after each step (the dock widget shows it in
    its progress bar). napari's own worker progress bar is not used: with it, a later
    napari viewer of the same process crashed in a GL draw (seen under llvmpipe).
    When they are ready, the main thread inserts the puzzle layer with all of it
    precomputed, then calls ``done(handle)`` (a :class:`PuzzleVolume`, as
    :func:`add_puzzle_volume` returns). :meth:`PendingPuzzleVolume.cancel`, removing
    ``labels_layer`` or replacing its ``data`` meanwhile drops the result, leaving the
    viewer as it was. An error becomes a napari warning notification and ``failed(exc)``;
    the layer is unchanged. The fallback cases of :func:`add_puzzle_volume` are decided
    as there (the handle then has a ``fallback_reason``). Without a Qt application the
    preparation runs at once, in this thread.

    Other parameters are those of :func:`add_puzzle_volume`; they are validated here.

    Returns
    -------
    PendingPuzzleVolume
        ``cancel()``, ``pending``, ``handle`` (once shown), ``error``. A second call for
        a layer under preparation returns the same object.
    """
    mode, level, opacity_unit, shading, outline = _check_call(
        viewer, labels_layer, mode, level, opacity_unit, shading, outline
    )
    if colors is not None:
        _colors_argument(colors, labels_layer, None)  # invalid colours fail here, not in the worker
    kwargs = dict(
        colors=colors,
        mode=mode,
        level=level,
        opacity_unit=opacity_unit,
        build_pyramid=build_pyramid,
        shading=shading,
        outline=outline,
    )
    under_way = _PENDING.get(labels_layer)
    if under_way is not None and under_way.pending and under_way._viewer is viewer:
        under_way._kwargs.update(kwargs)
        return under_way
    pending = PendingPuzzleVolume(viewer, labels_layer, kwargs, done, failed)
    existing = _existing_view(viewer, labels_layer, colors, mode, level, opacity_unit, shading, outline)
    probe = None if existing is not None else _probe(labels_layer, viewer)
    if existing is not None or probe is not None:  # nothing heavy to prepare
        pending.handle = existing or _attach(viewer, labels_layer, probe, None, **kwargs)
        pending._finish()
        if done is not None:
            done(pending.handle)
        return pending
    pending._level, pending._reduction, _ = _view_level(labels_layer, viewer)  # main thread: asks GL
    _PENDING[labels_layer] = pending
    try:
        from napari.qt.threading import create_worker
        from qtpy.QtWidgets import QApplication
    except ImportError:
        create_worker = None
    if create_worker is None or QApplication.instance() is None:
        gen = pending._prepare()
        try:
            while True:
                next(gen)
        except StopIteration as stop:
            pending._on_returned(stop.value)
        except Exception as exc:
            pending._on_error(exc)
        return pending
    worker = create_worker(
        pending._prepare,
        _start_thread=False,
        _ignore_errors=True,  # errors become a warning notification (_on_error)
    )
    if progress is not None:  # napari's own progress bar is not used: see the docstring
        worker.yielded.connect(lambda step: progress(*step))
    worker.returned.connect(pending._on_returned)
    worker.errored.connect(pending._on_error)
    # a RuntimeError ends a worker without `errored` (superqt takes it for a deleted Qt object)
    worker.finished.connect(lambda: pending._on_error(RuntimeError("the preparation stopped unexpectedly")))
    pending.worker = worker
    worker.start()
    return pending
