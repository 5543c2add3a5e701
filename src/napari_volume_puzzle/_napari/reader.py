"""npe2 reader: open a segment attribute table onto a Labels layer of the viewer.

Opening ``cells.csv`` / ``cells.parquet`` / ``cells.pq`` with this plugin reads it as a
:class:`~napari_volume_puzzle.data.table.SegmentTable`, finds the Labels layer of the current
viewer it belongs to (the one whose segment ids overlap the table's most; ties go to the
active layer, then to another selected one, then to the topmost), aligns the table to
that layer's ids and stores it as ``layer.features`` in napari's convention (an ``index``
column holding the label ids; see :mod:`napari_volume_puzzle.data.table`). The aligned
:class:`SegmentTable` itself (with categorical dtypes and ``has_attributes``) is kept in
``layer.metadata["segment_table"]``.

The reader creates no layer: it returns ``[(None,)]``, the sentinel with which npe2 0.10 /
napari 0.9 accept "handled, nothing to add" (``npe2.io_utils._read``; napari's
``_is_null_layer_sentinel`` turns it into an empty layer list). When no Labels layer
matches it raises :class:`TableReaderError` saying why; napari shows it as a
notification.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from ..data.table import SegmentTable, SegmentTableError, label_ids, read_table

__all__ = [
    "METADATA_KEY",
    "TableReaderError",
    "attach_table",
    "get_table_reader",
    "read_table_into_viewer",
]

logger = logging.getLogger(__name__)

#: ``layer.metadata`` key under which :func:`attach_table` stores the aligned table.
METADATA_KEY = "segment_table"
_SUFFIXES = (".csv", ".parquet", ".pq")


class TableReaderError(SegmentTableError):
    """A table could not be attached to a Labels layer (no viewer, layer or overlap)."""


def _is_labels(layer: Any) -> bool:
    from napari.layers import Labels

    return isinstance(layer, Labels)


def _layer_ids(layer: Any) -> np.ndarray:
    """Unique non-zero ids of a Labels layer (finest level when multiscale), uint64."""
    data = layer.data[0] if getattr(layer, "multiscale", False) else layer.data
    return label_ids(data)


def attach_table(
    layer_or_layers: Any,
    table: SegmentTable,
    *,
    active: Any = None,
    selected: Iterable[Any] = (),
) -> Any:
    """Attach a segment table to the Labels layer it belongs to.

    Parameters
    ----------
    layer_or_layers : napari.layers.Labels or sequence of layers
        Candidate layers, bottom to top (napari's layer list order); layers that are not
        Labels are ignored.
    table : SegmentTable
        Not modified.
    active : napari layer, optional
        The viewer's active layer: wins ties.
    selected : iterable of napari layers, optional
        The viewer's selected layers: win ties after ``active``.

    Returns
    -------
    napari.layers.Labels
        The layer that most of the table's ids occur in (ties: ``active``, then a
        selected layer, then the topmost). Its ``features`` become ``table`` aligned to
        the layer's ids (``index`` column first: napari's convention); its
        ``metadata[METADATA_KEY]`` the aligned :class:`SegmentTable`.

    Raises
    ------
    TableReaderError
        No Labels layer among the candidates, or none shares an id with the table.
        (A Labels layer whose ids cannot be read, e.g. one holding negative values, is
        skipped as a candidate.)
    """
    if not isinstance(table, SegmentTable):
        raise TableReaderError(f"table must be a SegmentTable, got {type(table).__name__}")
    if _is_labels(layer_or_layers) or not isinstance(layer_or_layers, Iterable):
        candidates = [layer_or_layers]
    else:
        candidates = list(layer_or_layers)
    labels = [lyr for lyr in candidates if _is_labels(lyr)]
    if not labels:
        raise TableReaderError(
            "no Labels layer to attach the segment table to: open or add the label volume first, then open the table"
        )
    ids_of: list[np.ndarray] = []
    unreadable: dict[int, str] = {}
    for k, lyr in enumerate(labels):
        try:
            ids_of.append(_layer_ids(lyr))
        except SegmentTableError as exc:  # e.g. negative values: not a candidate, not fatal
            logger.info("Labels layer %r is not a candidate for the table: %s", lyr.name, exc)
            unreadable[k] = str(exc)
            ids_of.append(np.zeros(0, dtype=np.uint64))
    overlaps = np.array([np.count_nonzero(np.isin(table.ids, ids, assume_unique=True)) for ids in ids_of])
    best = int(overlaps.max())
    if best == 0:
        detail = "; ".join(
            f"{lyr.name!r}: " + (unreadable.get(k, f"{ids.size} ids"))
            for k, (lyr, ids) in enumerate(zip(labels, ids_of, strict=True))
        )
        raise TableReaderError(
            f"none of the table's {len(table)} segment ids occur in any Labels layer "
            f"(0 ids matched; {detail}); is it the table of another volume, or does it "
            "need label_column=?"
        )
    tied = [i for i in range(len(labels)) if overlaps[i] == best]
    selected_list = list(selected)
    chosen = tied[-1]  # topmost
    if len(tied) > 1:
        in_selection = [i for i in tied if any(labels[i] is s for s in selected_list)]
        if any(labels[i] is active for i in tied):
            chosen = next(i for i in tied if labels[i] is active)
        elif in_selection:
            chosen = in_selection[-1]
    layer = labels[chosen]
    aligned = table.align(ids_of[chosen])
    layer.features = aligned.to_features()
    layer.metadata[METADATA_KEY] = aligned
    logger.info(
        "attached %d-row table to Labels layer %r (%d of its %d ids matched)",
        len(table),
        layer.name,
        best,
        ids_of[chosen].size,
    )
    return layer


def read_table_into_viewer(path: str | os.PathLike | list[str]) -> list[tuple[None]]:
    """Read table file(s) and attach each to a Labels layer of the current viewer.

    Parameters
    ----------
    path : str, os.PathLike or list of str

    Returns
    -------
    list
        ``[(None,)]``: npe2's "handled, no new layer" sentinel.

    Raises
    ------
    TableReaderError
        No napari viewer, no Labels layer, or no overlapping ids.
    """
    import napari

    paths = [path] if isinstance(path, str | os.PathLike) else list(path)
    viewer = napari.current_viewer()
    if viewer is None:
        raise TableReaderError(
            "no napari viewer is open: a segment table is attached to a Labels layer of the current viewer"
        )
    for p in paths:
        table = read_table(p)
        layer = attach_table(
            list(viewer.layers),
            table,
            active=viewer.layers.selection.active,
            selected=list(viewer.layers.selection),
        )
        logger.debug("table %s attached to layer %r", os.fspath(p), layer.name)
    return [(None,)]


def get_table_reader(path: str | list[str]) -> Callable[..., list[tuple[None]]] | None:
    """npe2 reader contribution: a reader for ``*.csv``, ``*.parquet``, ``*.pq``.

    Parameters
    ----------
    path : str or list of str

    Returns
    -------
    callable or None
        :func:`read_table_into_viewer` when every path is a table file, else None.
    """
    paths = [path] if isinstance(path, str | os.PathLike) else list(path)
    if not paths:
        return None
    for p in paths:
        if not isinstance(p, str | os.PathLike):
            return None
        if not os.fspath(p).lower().endswith(_SUFFIXES):
            return None
    return read_table_into_viewer
