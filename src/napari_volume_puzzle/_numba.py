"""Entering numba's parallel kernels safely from several threads.

numba's ``workqueue`` threading layer (its fallback where neither TBB nor OpenMP is
available) is not thread-safe: two threads inside ``parallel=True`` kernels at once abort
the process (SIGABRT). The napari widget runs its numerics in worker threads while the
main thread may build a dense index after a paint, so every call of a parallel kernel goes
through :func:`parallel_section`, one process-wide lock. On the thread-safe layers (``omp``,
``tbb``) the lock only serialises the parallel sections, which each use every core anyway.

Small loops run serially (:func:`twins`): a parallel region costs a wake-up of the worker
threads on every call, tens of microseconds on idle cores but a scheduler time slice (about
8 ms, measured) when another process holds a core, which is more than a loop of a million
simple iterations takes on one core. Colour edits call such loops on the main thread.

Importing this module does not import numba.
"""

from __future__ import annotations

import threading
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["PARALLEL_MIN_WORK", "Twins", "parallel_section", "twins"]

#: inner-loop iterations from which a :class:`Twins` kernel runs its parallel version
PARALLEL_MIN_WORK: int = 1 << 21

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


class Twins:
    """A numba kernel compiled twice, parallel and serial; a call names its work and runs
    the serial version below :data:`PARALLEL_MIN_WORK` iterations, the parallel one (inside
    :func:`parallel_section`) from there on. Both give the same result (``prange`` is
    ``range`` in the serial one).

    Attributes
    ----------
    parallel, serial : numba dispatchers
    """

    def __init__(self, parallel: Any, serial: Any) -> None:
        self.parallel, self.serial = parallel, serial

    def __call__(self, work: int, *args: Any) -> Any:
        if work < PARALLEL_MIN_WORK:
            return self.serial(*args)
        with parallel_section():
            return self.parallel(*args)


def twins(fn: Callable, **options: Any) -> Twins:
    """Compile ``fn`` (a kernel written with ``prange``) as ``njit(cache=True, parallel=True)``
    and as ``njit(cache=True)``, both with the further njit ``options`` (e.g.
    ``fastmath=True``); the serial copy is named ``<name>_serial`` so that numba's cache
    keeps the two apart."""
    from numba import njit

    copy = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + "_serial", fn.__defaults__, fn.__closure__)
    copy.__qualname__ = fn.__qualname__ + "_serial"
    copy.__doc__ = fn.__doc__
    return Twins(njit(cache=True, parallel=True, **options)(fn), njit(cache=True, **options)(copy))
