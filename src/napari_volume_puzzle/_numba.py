"""Entering numba's parallel kernels safely from several threads.

numba's ``workqueue`` threading layer (its fallback where neither TBB nor OpenMP is
available) is not thread-safe: two threads inside ``parallel=True`` kernels at once abort
the process (SIGABRT). The napari widget runs its numerics in worker threads while the
main thread may build a dense index after a paint, so every call of a parallel kernel goes
through :func:`parallel_section`, one process-wide lock. On the thread-safe layers (``omp``,
``tbb``) the lock only serialises the parallel sections, which each use every core anyway.

Importing this module does not import numba.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["parallel_section"]

_LOCK = threading.RLock()


@contextmanager
def parallel_section() -> Iterator[None]:
    """Hold the process-wide lock around a call of a ``parallel=True`` numba kernel.

    Re-entrant: a parallel section may call another one on the same thread.

    Examples
    --------
    >>> with parallel_section():
    ...     pass
    """
    with _LOCK:
        yield
