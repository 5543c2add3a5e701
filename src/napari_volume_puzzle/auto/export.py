"""The per-segment result as a table: what ``volume-puzzle solve --table-out`` writes.

Examples
--------
>>> import numpy as np, pandas as pd
>>> from napari_volume_puzzle.auto.pipeline import auto_transfer_function
>>> rng = np.random.default_rng(0)
>>> xy = np.repeat([[0.0, 0.0], [10.0, 0.0]], 50, axis=0) + rng.normal(size=(100, 2))
>>> cells = pd.DataFrame({"label": np.arange(1, 101), "a": xy[:, 0], "b": xy[:, 1]})
>>> res = auto_transfer_function(cells, method="pca", grid_size=64)
>>> frame = result_table(res, cells)
>>> frame.columns.tolist()
['label', 'a', 'b', 'embedding_x', 'embedding_y', 'peak', 'valley', 'sigma', 'red', 'green', 'blue', 'alpha']
>>> sorted(frame.groupby("peak").size().tolist())  # one peak per cluster
[50, 50]
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

__all__ = ["RESULT_COLUMNS", "result_table"]

#: the columns :func:`result_table` adds
RESULT_COLUMNS: tuple[str, ...] = (
    "embedding_x",
    "embedding_y",
    "peak",
    "valley",
    "sigma",
    "red",
    "green",
    "blue",
    "alpha",
)


def result_table(res: Any, table: Any = None) -> pd.DataFrame:
    """One row per segment of ``table`` with the result's columns added.

    Parameters
    ----------
    res : AutoResult
        A result of :func:`~napari_volume_puzzle.auto.pipeline.auto_transfer_function`.
    table : SegmentTable or pandas.DataFrame, optional
        The attributes (a ``label`` column); default: the result's segments only.

    Returns
    -------
    pandas.DataFrame
        ``label`` (uint64, sorted), the table's attributes, then ``embedding_x``,
        ``embedding_y`` (the 2D projection; NaN for segments the projection left out),
        ``peak``, ``valley`` (indices of the density's maximum / minimum, -1 where unused),
        ``sigma`` (0 at the valley, 1 at the peak) and ``red``, ``green``, ``blue``,
        ``alpha`` in [0, 1] (alpha is the opacity per voxel length). Segments of ``table``
        absent from ``res`` get NaN / -1 / transparent.
    """
    from ..data.table import read_table

    if table is None:
        frame = pd.DataFrame({"label": np.asarray(res.segment_ids, dtype=np.uint64)})
    else:
        frame = read_table(table).to_dataframe()
    ids = np.asarray(frame["label"], dtype=np.uint64)
    pos = pd.Index(np.asarray(res.segment_ids, dtype=np.uint64)).get_indexer(pd.Index(ids))
    found = pos >= 0
    pos = np.where(found, pos, 0)

    def take(values: Any, fill: float) -> np.ndarray:
        out = np.asarray(values)[pos]
        return out if found.all() else np.where(found, out, fill)

    frame["embedding_x"] = take(res.embedding[:, 0], np.nan)
    frame["embedding_y"] = take(res.embedding[:, 1], np.nan)
    frame["peak"] = take(res.peak, -1)
    frame["valley"] = take(res.valley, -1)
    frame["sigma"] = take(res.sigma, np.nan)
    for k, name in enumerate(("red", "green", "blue", "alpha")):
        frame[name] = take(np.asarray(res.rgba[:, k], dtype=np.float64), 0.0)
    return frame
