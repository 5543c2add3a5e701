"""Per-segment colours onto a plain napari Labels layer (the fallback renderer).

napari's ``DirectLabelColormap`` is slow for many labels; a ``CyclicLabelColormap`` whose
colour array has one exact entry per label is much faster, and exact whenever the ids are
positive integers no larger than the colour budget (napari allows 2**16 colours): label
``v`` then maps to entry ``v``. napari's cyclic map wraps labels beyond the last entry
(``v -> (v - 1) % (n - 1) + 1``), so the colour array must also cover the largest label of
the layer's data, not only the listed ids, or an unlisted label would take a listed one's
colour. Other ids, data with labels beyond the budget, and data whose maximum cannot be
known cheaply (lazy arrays) go through ``DirectLabelColormap`` (a subclass,
``_private.direct_label_colormap``, whose conversion of slices to napari's texture values,
and of the thumbnail to colours, runs in parallel without numba's typed dictionary: 0.2 s
instead of 2.6-5.5 s for a 512^3 volume of 2,523 labels).
"""

from __future__ import annotations

import contextlib
import weakref
from typing import Any

import numpy as np

__all__ = ["CYCLIC_MAX_ID", "apply_segment_colors"]

CYCLIC_MAX_ID = 2**16 - 1  # napari: at most 2**16 colours in a CyclicLabelColormap


# layer -> (id of its data array, largest label; beyond the budget if any is negative): one
# scan per data array, not per colour edit. Painting can raise the maximum: each paint event
# raises the cached value to the painted labels' maximum and, when that passes the colour
# array, the last colours are applied again (so an unlisted label never wraps onto a listed
# colour).
_MAX_CACHE: weakref.WeakKeyDictionary[object, tuple[int, int]] = weakref.WeakKeyDictionary()
# layer -> (segment ids, rgba, largest label the colour array covers) of the last apply
_APPLIED: weakref.WeakKeyDictionary[object, tuple[np.ndarray, np.ndarray, int | None]] = weakref.WeakKeyDictionary()


def _data_max_label(layer) -> int | None:
    """Largest label value the layer's data can hold, or None when unknown without reading a lazy array."""
    data = getattr(layer, "data", None)
    if getattr(layer, "multiscale", False) and data is not None:
        data = data[0]
    dtype = getattr(data, "dtype", None)
    if dtype is None or np.dtype(dtype).kind not in "iub":
        return None
    dtype = np.dtype(dtype)
    if dtype.kind == "b":
        return 1
    if dtype.kind == "u" and dtype.itemsize <= 2:  # the dtype bounds every value: no scan
        return int(np.iinfo(dtype).max)
    if not isinstance(data, np.ndarray):
        return None
    try:
        cached = _MAX_CACHE.get(layer)
    except TypeError:  # not weak-referenceable
        cached = None
    if cached is not None and cached[0] == id(data):
        return cached[1]
    lo, top = (int(data.min()), int(data.max())) if data.size else (0, 0)
    if lo < 0:  # negative labels: the cyclic map would wrap them onto listed entries
        top = CYCLIC_MAX_ID + 1
    with contextlib.suppress(TypeError):  # a layer that cannot be weakly referenced
        _MAX_CACHE[layer] = (id(data), top)
    return top


def apply_segment_colors(layer, segment_ids: np.ndarray, rgba: np.ndarray) -> None:
    """Colour each segment of a napari Labels layer.

    Parameters
    ----------
    layer : napari.layers.Labels
    segment_ids : (n,) integer
        Label ids (any integer dtype, exact).
    rgba : (n, 4) float
        Straight RGBA in [0, 1] per segment. Labels not listed are transparent.
        Neither the layer's data nor the arrays passed are modified.
    """
    from napari.utils.colormaps import CyclicLabelColormap

    from ._private import direct_label_colormap

    ids = np.asarray(segment_ids)
    rgba = np.clip(np.asarray(rgba, dtype=np.float32), 0.0, 1.0)
    if ids.ndim != 1 or rgba.shape != (ids.size, 4):
        raise ValueError(f"segment_ids (n,) and rgba (n, 4) expected, got {ids.shape} and {rgba.shape}")
    data_max = _data_max_label(layer)
    if (
        ids.size
        and ids.dtype.kind in "iu"
        and int(ids.min()) >= 1
        and int(ids.max()) <= CYCLIC_MAX_ID
        and data_max is not None
        and data_max <= CYCLIC_MAX_ID
    ):
        n = max(int(ids.max()), data_max, 1)
        colors = np.zeros((n + 1, 4), np.float32)
        colors[ids.astype(np.int64)] = rgba
        # a fully transparent entry must stay transparent: napari treats entry 0 as background
        layer.colormap = CyclicLabelColormap(colors=colors, background_value=0)
        _remember(layer, ids, rgba, n)
        return
    color_dict = {None: np.zeros(4, np.float32), 0: np.zeros(4, np.float32)}
    color_dict.update({int(i): c for i, c in zip(ids.tolist(), rgba)})
    # napari's direct colormap, its conversions run in parallel (seconds -> 0.2 s at 512^3)
    layer.colormap = direct_label_colormap(color_dict=color_dict, background_value=0)
    _remember(layer, ids, rgba, None)


def _remember(layer: Any, ids: np.ndarray, rgba: np.ndarray, covered: int | None) -> None:
    """Keep the colours of ``layer`` and follow its paint events (once per layer)."""
    try:
        first = layer not in _APPLIED
        _APPLIED[layer] = (ids.copy(), rgba.copy(), covered)
    except TypeError:  # not weak-referenceable: nothing to follow
        return
    events = getattr(layer, "events", None)
    if first and events is not None and hasattr(events, "paint"):
        ref = weakref.ref(layer)
        events.paint.connect(lambda event: _on_paint(ref, event))


def _painted_max(event: Any) -> int | None:
    """Largest label value written by a napari paint event (its history atoms), or None."""
    top = None
    for atom in getattr(event, "value", None) or ():
        new = atom[2] if isinstance(atom, tuple) and len(atom) == 3 else getattr(atom, "new_value", None)
        arr = np.asarray(new)
        if arr.size and arr.dtype.kind in "iub":
            m = int(arr.max())
            top = m if top is None else max(top, m)
    return top


def _on_paint(ref: weakref.ref, event: Any) -> None:
    layer = ref()
    if layer is None or layer not in _APPLIED:
        return
    painted = _painted_max(event)
    if painted is None:
        return
    cached = _MAX_CACHE.get(layer)
    if cached is not None and painted > cached[1]:
        _MAX_CACHE[layer] = (cached[0], painted)
    ids, rgba, covered = _APPLIED[layer]
    if covered is not None and painted > covered:
        apply_segment_colors(layer, ids, rgba)  # a larger colour array, or the direct map
