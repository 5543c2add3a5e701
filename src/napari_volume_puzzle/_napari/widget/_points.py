"""How the segments show, in the layer and as the plots' points.

:class:`SegmentLook` turns a transfer function's colours into the colours shown: with a
selection (:class:`~._select.SelectionPanel`) its segments at full opacity in their colour
and the others' opacity times the panel's dimming factor; with *Show classes* the kept
classes in their colours, opaque, the others dimmed the same way. It also colours the plots'
points (as shown, or by an attribute of the table), rings the picked segment and writes a
segment's hover text. The table and the result come from the main widget, through callables.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ._controls import PointStyle, unit
from ._plot import Marker, Scatter
from ._select import SelectionPanel

__all__ = ["POINTS_COLORMAP", "SegmentLook"]

#: the colormap of the plots' points coloured by an attribute ("Points by")
POINTS_COLORMAP = "viridis"


class SegmentLook:
    """The colours shown for the segments, and how the plots draw them.

    Parameters
    ----------
    panel : SelectionPanel
        The selection, the classes, the dimming factor and the point colours.
    table, result : callable
        ``table()`` -> the attribute table in use, ``result()`` -> the automatic result
        (either None).

    Attributes
    ----------
    picked : int or None
        The picked segment (its points get a ring).
    style : PointStyle
        :meth:`scatter`, :meth:`markers` and :meth:`text`, for the plots.
    """

    def __init__(self, panel: SelectionPanel, table: Callable[[], Any], result: Callable[[], Any]) -> None:
        self.panel = panel
        self._table = table
        self._result = result
        self.picked: int | None = None
        self._cache: tuple | None = None  # (ids, rgba, selection, dim) -> shown rgba
        self._chosen: tuple | None = None  # (ids, selection) -> their member mask
        self.style = PointStyle(self.scatter, self.markers, self.text)

    def shown(self, segment_ids: np.ndarray, rgba: np.ndarray) -> np.ndarray:
        """The colours shown: ``rgba`` with the selection (or the classes) highlighted.

        The same arrays with the same selection give the same (cached) array: the view and
        the plots share one.
        """
        panel = self.panel
        sel = panel.selection
        classes = panel.classes if panel.show_classes else None
        if sel is None and classes is None:
            return np.asarray(rgba, np.float32)
        key = (segment_ids, rgba, sel, (panel.dim, None if classes is None else len(classes)))
        cached = self._cache
        if cached is not None and all(a is b for a, b in zip(cached[0][:3], key[:3])) and cached[0][3] == key[3]:
            return cached[1]
        if classes is not None:  # the classes in their colours, opaque; the others dimmed
            out = np.array(rgba, np.float32, copy=True).reshape(-1, 4)
            rgb, has = panel.class_colors(segment_ids)
            out[has, :3] = rgb[has]
            out[:, 3] = np.where(has, np.float32(1.0), out[:, 3] * np.float32(panel.dim))
        else:
            from ...selection import highlight

            out = highlight(segment_ids, rgba, sel, panel.dim, chosen=self.chosen(segment_ids))
        self._cache = (key, out)
        return out

    def chosen(self, segment_ids: np.ndarray) -> np.ndarray | None:
        """Which of ``segment_ids`` are selected (None without a selection); the same arrays
        with the same selection give the same (cached) mask: the colours and the plots' 2D
        histograms share one."""
        sel = self.panel.selection
        if sel is None:
            return None
        cached = self._chosen
        if cached is not None and cached[0] is segment_ids and cached[1] is sel:
            return cached[2]
        from ...selection import member

        mask = member(segment_ids, sel)
        self._chosen = (segment_ids, sel, mask)
        return mask

    def scatter(self, ids: np.ndarray, u: np.ndarray, v: np.ndarray, rgba: np.ndarray) -> Scatter:
        """A plot's points: coloured as the segments are shown (selection included), or by
        the panel's attribute (viridis over its finite range; the selection still dims the
        others), with the selection as the histogram mode's highlight."""
        panel = self.panel
        mine = self.chosen(ids)
        attr = panel.color_by
        t = self._table()
        if attr is None or t is None or attr not in t.numeric_columns:
            return Scatter(u, v, self.shown(ids, rgba), mine)
        from ...transfer import Colormap

        if len(t) == 0:
            return Scatter(u, v, self.shown(ids, rgba), mine)
        ids_u = np.asarray(ids).astype(np.uint64)
        pos = np.minimum(np.searchsorted(t.ids, ids_u), len(t) - 1)
        values = np.where(t.ids[pos] == ids_u, t.column(attr)[pos], np.nan)
        out = np.ones((len(ids), 4), np.float32)
        out[:, :3] = Colormap.make(POINTS_COLORMAP)(unit(values))
        out[~np.isfinite(values), :3] = 0.5
        if mine is not None:
            out[:, 3] = np.where(mine, 1.0, panel.dim)
        return Scatter(u, v, out, mine)

    def markers(self, segment_ids: np.ndarray, u: np.ndarray, v: np.ndarray) -> list[Marker]:
        """A ring at the picked segment's point (none when it is not among ``segment_ids``)."""
        if self.picked is None:
            return []
        k = np.flatnonzero(np.asarray(segment_ids) == np.uint64(self.picked))
        if not k.size or not (np.isfinite(u[k[0]]) and np.isfinite(v[k[0]])):
            return []
        return [Marker(float(u[k[0]]), float(v[k[0]]), (1.0, 1.0, 1.0), "o")]

    def text(self, segment_id: int) -> str:
        """One line about a segment: its id and attribute values (and a run's peak and sigma)."""
        parts = [f"segment {segment_id}"]
        t = self._table()
        if t is not None:
            row = int(np.searchsorted(t.ids, np.uint64(segment_id)))
            if row < len(t) and int(t.ids[row]) == segment_id:
                for name in list(t.frame.columns)[:8]:
                    value = t.frame[name].iloc[row]
                    parts.append(f"{name}={value:.4g}" if isinstance(value, float | np.floating) else f"{name}={value}")
        r = self._result()
        if r is not None:
            k = np.flatnonzero(r.segment_ids == np.uint64(segment_id))
            if k.size and r.used[k[0]]:
                parts.append(f"peak {int(r.peak[k[0]])}, sigma={float(r.sigma[k[0]]):.2f}")
        return ", ".join(parts)
