"""Results of a run as columns of a napari Labels layer's ``features`` table.

napari keeps one row of ``layer.features`` per label: the row of label ``v`` is the row
whose ``index`` column holds ``v``, or, without an ``index`` column, row ``v`` (napari's
convention). :func:`merge_result_columns` adds per-segment result columns to such a table
under a common prefix (:data:`RESULT_PREFIX`), matching rows to segments by label id,
exactly (uint64, never through float):

* the user's columns and rows stay as they are, in their order; the result columns come
  after them, and a second run replaces them (every column with the prefix is dropped
  first);
* a row whose label the result does not hold gets the column's missing value (NaN for
  floats, -1 for indices, False for flags); a segment that has no row is left out (the
  table's rows are the user's);
* an empty table becomes one row per segment with an ``index`` column of the segment ids.

:func:`without_result_columns` gives a table back without them (what a table reader
should see of the layer's features, so that a result never becomes an attribute).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["RESULT_PREFIX", "merge_result_columns", "without_result_columns"]

#: prefix of the result columns in ``layer.features``
RESULT_PREFIX: str = "vp_"

_MISSING = {"f": np.nan, "i": -1, "u": 0, "b": False}


def _row_labels(features: pd.DataFrame) -> np.ndarray | None:
    """The label id of each row in napari's convention (uint64), or None if not integer."""
    if "index" in features.columns:
        ids = np.asarray(features["index"])
        if ids.dtype.kind not in "iu" or (ids.dtype.kind == "i" and ids.size and ids.min() < 0):
            return None
        return ids.astype(np.uint64)
    return np.arange(len(features), dtype=np.uint64)


def without_result_columns(features: pd.DataFrame, prefix: str = RESULT_PREFIX) -> pd.DataFrame:
    """``features`` without the columns whose name starts with ``prefix`` (the same object
    when it has none)."""
    drop = [c for c in features.columns if str(c).startswith(prefix)]
    return features.drop(columns=drop) if drop else features


def merge_result_columns(
    features: pd.DataFrame | None,
    segment_ids: Any,
    columns: Mapping[str, Any],
    prefix: str = RESULT_PREFIX,
    replace_all: bool = True,
) -> pd.DataFrame:
    """A copy of ``features`` with the per-segment ``columns`` added under ``prefix``.

    Parameters
    ----------
    features : pandas.DataFrame or None
        The layer's features (napari's row convention, see the module docstring); not
        modified.
    segment_ids : (n,) integer array
        The segments the columns describe, in their order (exact ids, any integer dtype).
    columns : mapping of str to (n,) array
        Column name (without the prefix) to its values, aligned with ``segment_ids``.
    prefix : str
        Prefix of every result column.
    replace_all : bool
        Drop every column with the prefix first (a new run), or only the ones written
        (False: e.g. the selection classes beside a run's columns).

    Returns
    -------
    pandas.DataFrame
        The user's columns, then ``prefix + name`` for each of ``columns``.

    Raises
    ------
    ValueError
        If a column's length differs from ``segment_ids``, or the ids are not integers.

    Examples
    --------
    >>> feats = pd.DataFrame({"index": [5, 2**63], "area": [1.0, 2.0]})
    >>> out = merge_result_columns(feats, np.array([2**63], np.uint64), {"peak": np.array([3])})
    >>> out.columns.tolist(), out["vp_peak"].tolist()
    (['index', 'area', 'vp_peak'], [-1, 3])
    >>> merge_result_columns(None, [7, 9], {"sigma": [0.5, 1.0]}).to_dict("list")
    {'index': [7, 9], 'vp_sigma': [0.5, 1.0]}
    """
    ids = np.asarray(segment_ids)
    if ids.ndim != 1 or ids.dtype.kind not in "iu":
        raise ValueError(f"segment_ids must be a 1D integer array, got {ids.dtype} {ids.shape}")
    if ids.dtype.kind == "i" and ids.size and ids.min() < 0:
        raise ValueError("segment_ids must not be negative")
    ids = ids.astype(np.uint64)
    values = {}
    for name, col in columns.items():
        arr = np.asarray(col)
        if arr.shape[:1] != ids.shape:
            raise ValueError(f"column {name!r} has {arr.shape[0] if arr.ndim else 0} values for {ids.size} segments")
        values[prefix + name] = arr
    if features is None or (len(features) == 0 and len(features.columns) == 0):
        return pd.DataFrame({"index": ids, **values})
    if replace_all:
        out = without_result_columns(features, prefix).copy()
    else:
        out = features.drop(columns=[c for c in values if c in features.columns]).copy()
    rows = _row_labels(out)
    if rows is None:
        raise ValueError("the layer's features have an 'index' column that is not non-negative integer label ids")
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    pos = np.searchsorted(sorted_ids, rows)
    pos_c = np.minimum(pos, max(ids.size - 1, 0))
    hit = (pos < ids.size) & (sorted_ids[pos_c] == rows) if ids.size else np.zeros(rows.size, bool)
    src = order[pos_c]
    for name, arr in values.items():
        kind = arr.dtype.kind
        missing = _MISSING.get(kind)
        dtype = arr.dtype if kind in _MISSING else object
        col = np.full(rows.size, missing, dtype=dtype)
        col[hit] = arr[src[hit]]
        out[name] = col
    return out
