"""A disk cache of the puzzle view's level 0 and mixture pyramid, for label volumes in zarr.

Before the custom renderer draws a lazy volume it reads the whole of it, slab by slab,
reduces it to what the GPU holds, indexes it and builds its label-mixture pyramid: for the
4 GiB 1024^3 zarr volume of ``benchmarks/bench_scale.py`` that is 21 s of reading and
indexing before the pyramid. None of it depends on anything but the data, so the result
is kept on disk and the next session (or the next view of the same data) loads it.

What is cached, and where
-------------------------
One zarr group per view, ``<cache dir>/<key>.zarr``, holding the dense index (``index``,
the view's level 0), the sorted label ids of its dense ids (``ids``, uint64) and the
pyramid's levels (``level<l>/ids`` and ``level<l>/weights``). The cache directory is
``$NAPARI_VOLUME_PUZZLE_CACHE`` when set (``off`` turns the cache off), else
``~/.cache/napari-volume-puzzle/views``. A group is written under a temporary name and
renamed into place, so a reader never sees half of one; :func:`clear` empties the folder.

The key: the data's identity
----------------------------
Only arrays read from files are cached; the key (:func:`identity`) is a hash of

* for a zarr array (v2 or v3, on a local directory store): its directory, shape, dtype and
  chunks, and the name, size and modification time of every file under its directory, so
  that rewriting a chunk (or the metadata) makes a new key;
* for a dask array: its name (dask's hash of the whole graph: slicing and arithmetic
  included) and the identity of every zarr array its graph reads;

together with the view's parameters (the reduction factor, the slots ``k``, the number of
levels) and :data:`FORMAT`. NumPy arrays in memory are not cached (hashing them costs about
what indexing them does), nor are remote stores, nor dask arrays not read from zarr.

Importing this module does not import zarr; without zarr nothing is cached.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from .mixture import DenseLabels, MixtureLevel, MixturePyramid

__all__ = ["ENV", "FORMAT", "cache_dir", "clear", "identity", "load", "store"]

logger = logging.getLogger(__name__)

#: environment variable naming the cache directory (``off``: no cache)
ENV = "NAPARI_VOLUME_PUZZLE_CACHE"

#: version of what a cached group holds; a new one makes new keys
FORMAT = 1


def cache_dir() -> Path | None:
    """The cache directory, or None when the cache is off (``$NAPARI_VOLUME_PUZZLE_CACHE=off``)."""
    given = os.environ.get(ENV)
    if given is not None and given.strip().lower() in ("off", "0", "none", ""):
        return None
    return Path(given) if given else Path.home() / ".cache" / "napari-volume-puzzle" / "views"


def _zarr_identity(arr: Any) -> dict[str, Any] | None:
    """Identity of a zarr array on a local directory store, or None."""
    store = getattr(arr, "store", None)
    root = getattr(store, "root", None) or getattr(store, "path", None)  # zarr v3 / v2
    if root is None:
        return None
    folder = Path(str(root)) / str(getattr(arr, "path", "") or "")
    if not folder.is_dir():
        return None
    files = []
    for dirpath, _, names in os.walk(folder):
        for name in names:
            path = os.path.join(dirpath, name)
            st = os.stat(path)
            files.append((os.path.relpath(path, folder), st.st_size, st.st_mtime_ns))
    files.sort()
    digest = hashlib.blake2b(json.dumps(files).encode(), digest_size=16).hexdigest()
    return {
        "zarr": str(folder.resolve()),
        "shape": [int(s) for s in arr.shape],
        "dtype": str(np.dtype(arr.dtype)),
        "chunks": [int(c) for c in arr.chunks],
        "files": digest,
    }


def _is_zarr_array(obj: Any) -> bool:
    cls = type(obj)
    return cls.__name__ == "Array" and cls.__module__.split(".")[0] == "zarr"


def identity(data: Any) -> dict[str, Any] | None:
    """What identifies ``data`` across sessions (JSON values), or None if it is not cached.

    See the module docstring. Cheap: a walk over the zarr arrays' files, no data read.

    Examples
    --------
    >>> identity(np.zeros((4, 4, 4), np.uint32)) is None  # in memory: not cached
    True
    """
    if _is_zarr_array(data):
        return _zarr_identity(data)
    graph = getattr(data, "__dask_graph__", None)
    if graph is None or not isinstance(getattr(data, "name", None), str):
        return None
    sources = []
    for value in dict(graph()).values():
        if _is_zarr_array(value):
            zid = _zarr_identity(value)
            if zid is None:
                return None
            sources.append(zid)
    if not sources:
        return None
    sources.sort(key=lambda s: s["zarr"])
    return {"dask": data.name, "shape": [int(s) for s in data.shape], "sources": sources}


def _where(data: Any, factor: int, k: int, n_levels: int | None) -> tuple[Path, dict[str, Any]] | None:
    """The group of ``data``'s view and the data's identity, or None when it is not cached."""
    folder = cache_dir()
    if folder is None:
        return None
    ident = identity(data)  # None for data in memory: zarr is not imported
    if ident is None:
        return None
    try:
        import zarr  # noqa: F401  (the store format)
    except ImportError:
        return None
    what = {"format": FORMAT, "data": ident, "factor": int(factor), "k": int(k), "n_levels": n_levels}
    key = hashlib.blake2b(json.dumps(what, sort_keys=True).encode(), digest_size=20).hexdigest()
    return folder / f"{key}.zarr", ident


def load(data: Any, factor: int = 1, *, k: int = 4, n_levels: int | None = None) -> MixturePyramid | None:
    """The cached view of ``data`` (dense level 0 reduced ``factor`` times, and its pyramid).

    None when ``data`` is not cached (see :func:`identity`), nothing is stored for it, or
    the stored group cannot be read (it is then removed, and logged).
    """
    where = _where(data, factor, k, n_levels)
    if where is None or not where[0].is_dir():
        return None
    path = where[0]
    try:
        import zarr

        group: Any = zarr.open_group(str(path), mode="r")
        n_coarse = int(group.attrs["levels"])
        index = np.asarray(group["index"][...])
        ids = np.asarray(group["ids"][...], dtype=np.uint64)
        levels = [
            MixtureLevel(
                _readonly(np.asarray(group[f"level{lv}/ids"][...])),
                _readonly(np.asarray(group[f"level{lv}/weights"][...])),
                1 << lv,
            )
            for lv in range(1, n_coarse + 1)
        ]
    except Exception as exc:  # a damaged or foreign group: rebuild rather than fail
        logger.warning("view cache %s unreadable (%s): removed, the view is built again", path, exc)
        shutil.rmtree(path, ignore_errors=True)
        return None
    logger.info("view of %s loaded from the cache %s", tuple(index.shape), path)
    return MixturePyramid(DenseLabels(index=_readonly(index), ids=_readonly(ids)), levels, int(k))


def store(data: Any, pyramid: MixturePyramid, factor: int = 1, *, n_levels: int | None = None) -> Path | None:
    """Keep ``pyramid`` (the view of ``data`` reduced ``factor`` times) for :func:`load`.

    Written under a temporary name and renamed into place. Returns the group's path, or
    None when ``data`` is not cached or writing failed (logged; the view is not affected).
    """
    where = _where(data, factor, pyramid.k, n_levels)
    if where is None:
        return None
    path, ident = where
    if path.is_dir():
        return path
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        import zarr

        path.parent.mkdir(parents=True, exist_ok=True)
        group: Any = zarr.open_group(str(tmp), mode="w")
        dense = pyramid.dense
        _write(group, "index", dense.index)
        _write(group, "ids", np.asarray(dense.ids, dtype=np.uint64))
        for level in pyramid.levels:
            lv = int(level.factor).bit_length() - 1
            sub = group.require_group(f"level{lv}")
            _write(sub, "ids", level.ids)
            _write(sub, "weights", level.weights)
        group.attrs["levels"] = len(pyramid.levels)
        group.attrs["identity"] = ident
        try:
            os.replace(tmp, path)
        except OSError:  # written meanwhile by another view of the same data
            if not path.is_dir():
                raise
    except Exception as exc:
        logger.warning("view cache: could not write %s (%s); the view is not affected", path, exc)
        return None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    logger.info("view of %s stored in the cache %s", tuple(pyramid.dense.index.shape), path)
    return path


def _write(group: Any, name: str, a: np.ndarray) -> None:
    a = np.ascontiguousarray(a)
    chunks = tuple(min(int(s), 128) for s in a.shape[:3]) + tuple(int(s) for s in a.shape[3:])
    if hasattr(group, "create_array"):  # zarr v3
        arr = group.create_array(name, shape=a.shape, dtype=a.dtype, chunks=chunks or None)
    else:  # pragma: no cover - zarr v2
        arr = group.create_dataset(name, shape=a.shape, dtype=a.dtype, chunks=chunks or None)
    arr[...] = a


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def clear() -> int:
    """Remove every cached view; returns how many were removed."""
    folder = cache_dir()
    if folder is None or not folder.is_dir():
        return 0
    removed = 0
    for entry in folder.iterdir():
        if entry.suffix in (".zarr", ".tmp") and entry.is_dir():
            shutil.rmtree(entry, ignore_errors=True)
            removed += 1
    return removed
