"""Every access to napari's private API, in one place.

napari has no public API for some things this plugin needs. Each access below is
checked by ``tests/test_napari_private.py`` so that a napari upgrade that moves or
renames one fails there, loudly, rather than somewhere deep in the GUI.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "Custom3DTexturePlaceholder",
    "LabelsTypeString",
    "PrivateAPIError",
    "custom_3d_labels_vispy_layer",
    "direct_label_colormap",
    "ensure_cursor_ray",
    "label_feature_row",
    "labels_controls_class",
    "labels_vispy_layer_class",
    "layer_controls_of",
    "layer_ndisplay",
    "register_layer_controls",
    "register_layer_visual",
    "release_hidden_volume_texture",
    "resize_window",
    "scene_canvas_of",
    "unwrap_viewer",
    "vispy_layer_of",
]


def resize_window(viewer, width: int, height: int) -> None:
    """Resize the viewer's main window (there is no public setter for the size)."""
    viewer.window._qt_window.resize(int(width), int(height))


# --------------------------------------------------------------------------------------
# custom rendering of a Labels subclass (the puzzle volume)
# --------------------------------------------------------------------------------------


class PrivateAPIError(RuntimeError):
    """napari's private API this plugin relies on is missing or changed."""


def labels_vispy_layer_class() -> type:
    """napari's vispy view class of Labels layers (``VispyLabelsLayer``)."""
    try:
        from napari._vispy.layers.labels import VispyLabelsLayer
    except ImportError as exc:  # pragma: no cover - depends on the napari version
        raise PrivateAPIError(f"napari._vispy.layers.labels.VispyLabelsLayer is gone: {exc}") from exc
    return VispyLabelsLayer


def register_layer_visual(layer_cls: type, vispy_cls: type) -> None:
    """Make napari draw layers of ``layer_cls`` (and subclasses) with ``vispy_cls``.

    napari looks the vispy class of a new layer up along the layer class's MRO in
    ``napari._vispy.utils.visual.layer_to_visual``; registering is idempotent.

    Raises
    ------
    PrivateAPIError
        If that registry is missing or not a dict keyed by layer classes.
    """
    try:
        from napari._vispy.utils import visual as _visual
    except ImportError as exc:  # pragma: no cover
        raise PrivateAPIError(f"napari._vispy.utils.visual is gone: {exc}") from exc
    registry = getattr(_visual, "layer_to_visual", None)
    if not isinstance(registry, dict) or not all(isinstance(k, type) for k in registry):
        raise PrivateAPIError("napari._vispy.utils.visual.layer_to_visual is not a dict of layer classes")
    if not callable(getattr(_visual, "create_vispy_layer", None)):
        raise PrivateAPIError("napari._vispy.utils.visual.create_vispy_layer is gone")
    registry[layer_cls] = vispy_cls


def labels_controls_class() -> type:
    """napari's layer-controls class of Labels layers (``QtLabelsControls``).

    Its instances have ``layout()`` (a form layout, one row per control),
    ``_on_ndisplay_changed()`` and ``_render_control`` with ``_on_display_change_hide()``
    / ``_on_display_change_show()`` (the 3D rendering and iso-gradient rows).
    """
    try:
        from napari._qt.layer_controls.qt_labels_controls import QtLabelsControls
    except ImportError as exc:  # pragma: no cover
        raise PrivateAPIError(f"napari._qt.layer_controls.qt_labels_controls.QtLabelsControls is gone: {exc}") from exc
    for name in ("_on_ndisplay_changed", "_add_widget_controls"):
        if not callable(getattr(QtLabelsControls, name, None)):
            raise PrivateAPIError(f"QtLabelsControls.{name} is gone")
    return QtLabelsControls


def register_layer_controls(layer_cls: type, controls_cls: type) -> None:
    """Make napari's layer list show ``controls_cls`` for layers of ``layer_cls``.

    napari picks the controls of a layer along its class's MRO in
    ``napari._qt.layer_controls.qt_layer_controls_container.layer_to_controls``.
    """
    try:
        from napari._qt.layer_controls import qt_layer_controls_container as _container
    except ImportError as exc:  # pragma: no cover
        raise PrivateAPIError(f"napari's layer controls container is gone: {exc}") from exc
    registry = getattr(_container, "layer_to_controls", None)
    if not isinstance(registry, dict):
        raise PrivateAPIError("napari's layer_to_controls is not a dict of layer classes")
    registry[layer_cls] = controls_cls


def layer_controls_of(viewer, layer):
    """The controls widget napari shows for ``layer`` (None if none)."""
    return viewer.window._qt_viewer.controls.widgets.get(layer)


def vispy_layer_of(viewer, layer):
    """The vispy view object napari made for ``layer`` in ``viewer`` (None if none)."""
    window = getattr(viewer, "window", None)
    if window is None:
        return None
    return window._qt_viewer.canvas.layer_to_visual.get(layer)


def release_hidden_volume_texture(viewer, layer) -> bool:
    """Give back the 3D texture napari keeps for a hidden layer; True if one was freed.

    napari keeps a hidden layer's vispy volume (and its texture, as large as the data on
    a software driver) until the layer is shown again; then ``Layer.visible`` refreshes
    the layer, which uploads the texture anew. Here the node's volume becomes one voxel.
    """
    if layer.visible or layer_ndisplay(layer) != 3:
        return False
    node = getattr(vispy_layer_of(viewer, layer), "node", None)
    texture = getattr(node, "_texture", None)
    last = getattr(node, "_last_data", None)
    if node is None or texture is None or last is None or not callable(getattr(node, "set_data", None)):
        return False
    if int(np.prod(texture.shape[:3])) <= 1:
        return False
    node.set_data(np.zeros((1, 1, 1), np.asarray(last).dtype))
    return True


def show_kept_slice(layer) -> bool:
    """Show a hidden layer from the slice napari kept for it, without slicing; True if done.

    ``Layer.visible = True`` refreshes the layer: the whole slice is sliced and converted
    to napari's texture again (``Labels._raw_to_displayed``: 0.5 s at 512^3 on the main
    thread, in a numba kernel that holds the GIL). A hidden layer keeps its last slice
    (``layer._slice``); when that slice is for the layer's current slice input and the
    caller knows that nothing it depends on changed while hidden (data, colormap,
    contour), this shows the layer and hands napari's vispy layer the kept slice
    (``events.set_data``), which it uploads at the next draw. False, with nothing done,
    when the kept slice is empty or for another slice input.
    """
    kept = getattr(layer, "_slice", None)
    if layer.visible or kept is None or getattr(kept, "empty", True):
        return False
    if getattr(kept, "slice_input", None) != layer._slice_input:
        return False  # the dims changed while hidden: napari slices anew
    layer._visible = True
    layer._on_visible_changed()
    layer.events.set_data()  # the vispy layer takes layer._data_view, the kept slice
    layer.events.visible()
    return True


def history_lengths(layer) -> tuple[int, int] | None:
    """Lengths of a Labels layer's undo and redo histories (None if napari keeps none).

    napari's ``Labels.undo`` / ``redo`` write the data and refresh the layer, which does
    nothing while it is hidden, and emit no event: these lengths are how a caller tells
    that one ran.
    """
    undo, redo = getattr(layer, "_undo_history", None), getattr(layer, "_redo_history", None)
    if undo is None or redo is None:
        return None
    return len(undo), len(redo)


def refresh_kept_region(layer, offset, shape) -> bool:
    """Convert one region of a hidden layer's kept 3D slice again; True if done.

    For edits of the data made through another layer that shares the array: napari's
    own conversion (``Labels._raw_to_displayed(raw, data_slice=region)``, as in its
    partial refresh) of the region ``offset .. offset + shape`` is written into the kept
    slice, so that :func:`show_kept_slice` shows the edit. False, with nothing done,
    unless the kept slice is the whole 3D volume and its raw array is the data itself.
    """
    kept = getattr(layer, "_slice", None)
    if kept is None or getattr(kept, "empty", True) or len(offset) != 3 or len(shape) != 3:
        return False
    raw, view = kept.image.raw, kept.image.view
    data = layer.data
    if not (
        isinstance(raw, np.ndarray)
        and isinstance(data, np.ndarray)
        and raw.shape == view.shape == data.shape
        and np.shares_memory(raw, data)
    ):
        return False
    region = tuple(slice(int(o), int(o) + int(n)) for o, n in zip(offset, shape, strict=True))
    view[region] = layer._raw_to_displayed(raw, data_slice=region)
    return True


def check_show_kept_slice() -> None:
    """Raise :class:`PrivateAPIError` unless napari keeps what :func:`show_kept_slice` needs."""
    import dataclasses

    from napari.layers import Labels
    from napari.layers._scalar_field._slice import _ScalarFieldSliceResponse

    fields = {f.name for f in dataclasses.fields(_ScalarFieldSliceResponse)}
    if not {"image", "slice_input", "empty"} <= fields:
        raise PrivateAPIError(f"napari's slice response lost image / slice_input / empty: {sorted(fields)}")
    if not callable(getattr(Labels, "_on_visible_changed", None)):
        raise PrivateAPIError("napari's Layer._on_visible_changed is gone")
    if not isinstance(getattr(Labels, "visible", None), property):
        raise PrivateAPIError("napari's Layer.visible is no longer a property")


def scene_canvas_of(viewer):
    """The vispy ``SceneCanvas`` of a shown viewer (its GL context, for upload spies)."""
    return viewer.window._qt_viewer.canvas._scene_canvas


def layer_ndisplay(layer) -> int:
    """Number of displayed dimensions of a layer's current slice (2 or 3)."""
    return int(layer._slice_input.ndisplay)


class LabelsTypeString:
    """Mixin for a Labels subclass: napari still treats it as ``"labels"`` (writers, tuples)."""

    @property
    def _type_string(self) -> str:
        return "labels"


class Custom3DTexturePlaceholder:
    """Mixin for a Labels subclass drawn by a custom 3D node: napari skips its own 3D texture.

    napari converts every new 3D slice of a Labels layer to the dtype of its own volume
    texture (``Labels._raw_to_displayed``, seconds at 512^3) even when a custom node draws
    it. While ``self._custom_3d_draws()`` is true, the whole-slice conversion of a 3D slice
    returns zeros instead (``np.zeros``: the operating system maps the pages lazily, so an
    untouched placeholder costs neither time nor memory; it stays writable for napari's
    partial updates while painting). 2D slices and partial conversions are napari's own.
    When the custom node is given up, :meth:`_custom_3d_real_texture` re-slices once so
    that napari's node gets the real texture.
    """

    _custom_3d_placeholder = False

    def _custom_3d_draws(self) -> bool:  # pragma: no cover - overridden
        return False

    def _raw_to_displayed(self, raw, data_slice=None):
        if (
            data_slice is None
            and getattr(raw, "ndim", 0) == 3
            and layer_ndisplay(self) == 3
            and self._custom_3d_draws()
        ):
            self._custom_3d_placeholder = True
            sample = super()._raw_to_displayed(raw[:1, :1, :1])  # type: ignore[misc]
            return np.zeros(raw.shape, dtype=np.asarray(sample).dtype)
        self._custom_3d_placeholder = False
        return super()._raw_to_displayed(raw, data_slice)  # type: ignore[misc]

    def _custom_3d_real_texture(self) -> None:
        """Re-slice if the current 3D slice holds the placeholder (the custom node is gone)."""
        if self._custom_3d_placeholder:
            self.refresh()  # type: ignore[attr-defined]


def check_raw_to_displayed() -> None:
    """Raise :class:`PrivateAPIError` unless napari converts slices in ``Labels._raw_to_displayed(raw, data_slice)``."""
    import inspect

    from napari.layers import Labels

    fn = getattr(Labels, "_raw_to_displayed", None)
    if not callable(fn) or list(inspect.signature(fn).parameters)[:3] != ["self", "raw", "data_slice"]:
        raise PrivateAPIError("napari's Labels._raw_to_displayed(raw, data_slice) is gone")


# DirectLabelColormap: napari converts every slice to texture values through a typed dict

#: up to this many colours, napari's value of each is asked one by one (a few µs each)
SCALAR_KEYS = 20_000


def _label_map(cmap: Any, dtype: np.dtype, napari_convert: Any) -> Any:
    """The :class:`~napari_volume_puzzle.render.mixture.LabelMap` of napari's texture value
    of every key of ``cmap.color_dict``, for labels of ``dtype`` (None: keys numpy cannot
    hold in one integer dtype); built once per colormap and dtype."""
    cache = cmap._pz_maps
    if dtype in cache:
        return cache[dtype]
    from ..render.mixture import LabelMap, keys_in_range

    keys = np.array([k for k in cmap.color_dict if k is not None])
    label_map = None
    if keys.size and keys.dtype.kind in "iu":
        keys = keys[keys_in_range(keys, dtype)].astype(dtype)
        # napari's value of a label it has no colour for: that of the smallest absent value
        small = keys[(keys >= 0) & (keys <= keys.size)]
        absent = np.setdiff1d(np.arange(keys.size + 1, dtype=dtype), small)[0]
        probe = np.r_[keys, absent].astype(dtype)
        if probe.size <= SCALAR_KEYS:
            # napari's own value of every key, by its per-value path, which (unlike its
            # array path: numba's typed dictionary, compiled in 1.4-2.3 s on first use in a
            # process) needs no compilation
            texture = np.array([napari_convert(k) for k in probe])
        else:
            texture = np.asarray(napari_convert(probe))
        label_map = LabelMap(keys, texture[:-1], texture[-1], dtype)
    cache[dtype] = label_map
    return label_map


def _fast_texture(cmap: Any, values: Any, napari_convert: Any) -> np.ndarray | None:
    """napari's texture values of an integer array wider than 16 bits, by the colormap's
    :class:`~napari_volume_puzzle.render.mixture.LabelMap`; None where napari's own
    conversion applies (scalars, 8/16-bit arrays, which napari passes through, the
    selection mode, keys numpy cannot hold in one integer dtype)."""
    if (
        not isinstance(values, np.ndarray)
        or values.dtype.kind not in "iu"
        or values.dtype.itemsize <= 2
        or cmap.use_selection
    ):
        return None
    label_map = _label_map(cmap, values.dtype.newbyteorder("="), napari_convert)
    return None if label_map is None else label_map(values)


_DIRECT_CLASS: type | None = None


def direct_label_colormap(**kwargs: Any) -> Any:
    """A napari ``DirectLabelColormap`` that converts slices in parallel, without numba's
    typed dictionary.

    napari turns every slice of a Labels layer into texture values with
    ``colormap._data_to_texture`` (``Labels._raw_to_displayed``), and the thumbnail into
    colours with ``colormap.map``. For a direct colormap over 32/64-bit labels both are a
    per-voxel typed-dict lookup on the main thread: 3.3-5.5 s for a 512^3 volume of 2,523
    labels, and the typed dictionary's compilation (1.4-2.3 s) on its first use in a
    process. This subclass computes the same values (napari's own, for every key of its
    ``color_dict``, asked once per colormap) with a
    :class:`~napari_volume_puzzle.render.mixture.LabelMap`; everything else (the colour
    table napari uploads, the colours of the texture values, events, serialisation) is
    napari's.
    """
    global _DIRECT_CLASS
    if _DIRECT_CLASS is None:
        import warnings

        from napari.utils.colormaps import DirectLabelColormap
        from pydantic import PrivateAttr

        with warnings.catch_warnings():  # pydantic's deprecation of napari's model config, per subclass
            warnings.simplefilter("ignore", DeprecationWarning)

            class FastDirectLabelColormap(DirectLabelColormap):
                _pz_maps: dict = PrivateAttr(default_factory=dict)  # dtype -> LabelMap

                def _data_to_texture(self, values):
                    convert = super()._data_to_texture
                    fast = _fast_texture(self, values, convert)
                    return convert(values) if fast is None else fast

                def map(self, values):
                    if isinstance(values, list | tuple):
                        values = np.array(values)
                    cast = _fast_texture(self, values, super()._data_to_texture)
                    if cast is None:
                        return super().map(values)
                    return self._map_precast(cast, apply_selection=True)  # napari's colours of its values

                def _clear_cache(self):
                    super()._clear_cache()
                    self._pz_maps = {}

        _DIRECT_CLASS = FastDirectLabelColormap
    return _DIRECT_CLASS(**kwargs)


def check_direct_texture() -> None:
    """Raise :class:`PrivateAPIError` unless napari converts a slice through its
    colormap's ``_data_to_texture(values)`` and maps texture values to colours with
    ``_map_precast(values, apply_selection)``."""
    import inspect

    from napari.layers import Labels
    from napari.utils.colormaps import DirectLabelColormap

    for name, params in (
        ("_data_to_texture", ["self", "values"]),
        ("_map_precast", ["self", "values", "apply_selection"]),
    ):
        fn = getattr(DirectLabelColormap, name, None)
        if not callable(fn) or list(inspect.signature(fn).parameters)[: len(params)] != params:
            raise PrivateAPIError(f"napari's DirectLabelColormap.{name}({', '.join(params[1:])}) is gone")
    if "colormap._data_to_texture(" not in inspect.getsource(Labels._raw_to_displayed):
        raise PrivateAPIError("napari's Labels._raw_to_displayed no longer calls colormap._data_to_texture")


_CUSTOM_3D_CLASS: type | None = None


def custom_3d_labels_vispy_layer() -> type:
    """A subclass of napari's ``VispyLabelsLayer`` that draws a custom node in 3D.

    The napari layer model provides the node: ``layer.custom_3d_sync(state)`` is
    called whenever the view needs its 3D node (display or data change, and on the
    layer's ``custom_3d`` event); it returns an object with a ``node`` attribute (a
    vispy scene node, brought up to date by the model) or ``None`` to let napari
    draw the slice itself. The state it returned last time is passed back in.

    In 2D, and whenever ``custom_3d_sync`` returns ``None``, everything is napari's
    own labels rendering. With the custom node, napari's base class still applies
    the layer's data-to-world transform (``_on_matrix_change``), visibility, opacity
    (vispy node opacity) and blending (GL state); napari's colormap, rendering,
    plane, iso-gradient and clipping-plane settings do not apply to it.
    """
    global _CUSTOM_3D_CLASS
    if _CUSTOM_3D_CLASS is not None:
        return _CUSTOM_3D_CLASS
    base = labels_vispy_layer_class()
    for name in (
        "_on_display_change",
        "_on_data_change",
        "_on_colormap_change",
        "_on_partial_labels_update",
        "_on_matrix_change",
        "reset",
    ):
        if not callable(getattr(base, name, None)):
            raise PrivateAPIError(f"VispyLabelsLayer.{name} is gone")

    class VispyCustom3DLabelsLayer(base):  # type: ignore[misc, valid-type]
        # set by napari's base class (its vispy node) and swapped by _swap_to; untyped there
        node: Any

        def __init__(self, layer, **kwargs) -> None:
            self._custom_state = None
            super().__init__(layer, **kwargs)
            emitter = getattr(layer.events, "custom_3d", None)
            if emitter is not None:
                emitter.connect(self._on_custom_3d_change)

        # -- which node
        def _custom_node(self):
            if layer_ndisplay(self.layer) != 3:
                return None
            prev = self._custom_state
            self._custom_state = self.layer.custom_3d_sync(prev)
            if self._custom_state is None and prev is not None and self.node is prev.node:
                # the model gave up its node (a GL failure): napari's own node comes back
                super()._on_display_change()
            return None if self._custom_state is None else self._custom_state.node

        def _showing_custom(self) -> bool:
            return self._custom_state is not None and self.node is self._custom_state.node

        def _swap_to(self, new) -> None:
            old = self.node
            parent, children, order = old.parent, list(old.children), old.order
            old.parent = None
            self.node = new
            new.visible = not self.layer._slice.empty and self.layer.visible
            new.parent = parent
            new.order = order
            for child in children:
                child.parent = new

        # -- napari hooks
        def _on_display_change(self, data=None) -> None:
            node = self._custom_node()
            if node is None:
                super()._on_display_change(data)
                return
            if self.node is not node:
                self._swap_to(node)
            self.reset()

        def _on_data_change(self) -> None:
            node = self._custom_node()
            if node is None:
                super()._on_data_change()
                return
            self._data = self.layer._data_view
            if self.node is not node:
                self._on_display_change()
            self.node.visible = not self.layer._slice.empty and self.layer.visible
            self._on_matrix_change()
            self.node.update()

        def _on_colormap_change(self, event=None) -> None:
            if self._showing_custom():
                return  # the custom node has its own colour table
            super()._on_colormap_change(event)

        def _on_partial_labels_update(self, event) -> None:
            if self._showing_custom():
                return  # the model rebuilds the custom node after the stroke
            super()._on_partial_labels_update(event)

        def _on_custom_3d_change(self, event=None) -> None:
            if layer_ndisplay(self.layer) == 3:
                self._on_data_change()

    VispyCustom3DLabelsLayer.__name__ = VispyCustom3DLabelsLayer.__qualname__ = "VispyCustom3DLabelsLayer"
    _CUSTOM_3D_CLASS = VispyCustom3DLabelsLayer
    return VispyCustom3DLabelsLayer


def unwrap_viewer(viewer):
    """The real viewer behind napari's ``PublicOnlyProxy`` (what plugin widgets receive).

    The proxy re-wraps every layer it hands out, so layer identity and the vispy side
    (the custom renderer) need the object behind it.
    """
    while hasattr(type(viewer), "__wrapped__") and hasattr(viewer, "__wrapped__"):
        viewer = viewer.__wrapped__
    return viewer


def label_feature_row(layer, label: int) -> int | None:
    """The row of ``layer.features`` napari itself shows for ``label`` (None: no row).

    napari keeps that lookup in ``Labels._label_index`` (built from the ``index`` column,
    else row i = label i); there is no public accessor.
    """
    row = layer._label_index.get(int(label))
    return None if row is None else int(row)


def ensure_cursor_ray(viewer) -> bool:
    """Give the cursor the camera's view direction when it has none yet (True if set).

    napari sets ``viewer.cursor._view_direction`` on the first mouse move over the canvas.
    Before that it is None, and in 3D a Labels layer with features that becomes the active
    layer raises in napari's status update (``Labels._get_properties`` turns the None into
    a 0-d array): a script or notebook that goes 3D before the mouse moved could not show
    the view. The camera's direction is what the first mouse move would set.
    """
    cursor = viewer.cursor
    if getattr(cursor, "_view_direction", None) is not None or int(viewer.dims.ndisplay) != 3:
        return False
    camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera
    cursor._view_direction = np.asarray(camera.view_direction, np.float64)
    return True
