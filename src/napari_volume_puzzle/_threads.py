"""Per-column work on threads for long tables (no numba: NumPy releases the GIL).

Column statistics (reductions, partitions) and element-wise fills of a table's columns
release the GIL in NumPy, so a thread per core runs them side by side. Each call computes
exactly what the serial loop computes, in the same order: the results do not depend on
the number of threads (``tests/test_prepare.py`` checks them bit for bit).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from typing import TypeVar

__all__ = ["THREADED_ROWS", "map_threads"]

_T = TypeVar("_T")
_I = TypeVar("_I")

#: Rows from which per-column work runs on threads (below, one thread: the pool costs more)
THREADED_ROWS = 200_000


def map_threads(fn: Callable[[_I], _T], items: Iterable[_I], n_rows: int, name: str = "columns") -> list[_T]:
    """``[fn(x) for x in items]``, on a thread per core when ``n_rows >= THREADED_ROWS``.

    Parameters
    ----------
    fn : callable
        Work on one item (a column, a block of rows); must not touch pandas objects
        shared with other threads.
    items : iterable
        The items, in order; the results keep it.
    n_rows : int
        Rows of the table: the size that decides whether threads pay.
    name : str
        Prefix of the threads' names.
    """
    items = list(items)
    workers = min(len(items), os.cpu_count() or 1)
    if n_rows < THREADED_ROWS or workers < 2:
        return [fn(x) for x in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(workers, thread_name_prefix=name) as pool:
        return list(pool.map(fn, items))
