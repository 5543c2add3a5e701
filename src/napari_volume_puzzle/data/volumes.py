"""Label volumes and intensity images from files: NumPy, TIFF, zarr / OME-Zarr and HDF5.

:func:`read_volume` opens one array and says what it opened:

=====================  ==========================================  =======================
suffix                 how                                         in memory?
=====================  ==========================================  =======================
``.npy``               :func:`numpy.load` (memory-mapped)          pages as they are read
``.npz``               :func:`numpy.load`, one named array         yes
``.tif``, ``.tiff``    ``tifffile.imread`` (multi-page: z)         yes
``.zarr`` (a folder)   ``zarr`` + :func:`dask.array.from_zarr`     no: a dask array
``.h5``, ``.hdf5``,    ``h5py`` + :func:`dask.array.from_array`    no: a dask array
``.hdf``, ``.he5``
=====================  ==========================================  =======================

A container with several arrays takes the array's name after a colon:
``cells.h5:/volumes/labels``, ``cells.npz:labels``, ``cells.ome.zarr:labels/cells/0``.
Without one, the only array is taken, else the one named after its role (``labels``,
``segmentation``, ... for label volumes; ``image``, ``raw``, ... for images); an OME-Zarr
group gives its first (finest) resolution, and for label volumes its ``labels/`` group's
only label image. Leading axes of length 1 (OME-Zarr's ``t, c``) are dropped.

OME-Zarr ``scale`` transformations and an HDF5 ``element_size_um`` attribute give the
voxel spacing (:attr:`Volume.spacing`); nothing else is read as metadata.

zarr and h5py are optional: ``pip install "napari-volume-puzzle[io]"``.

Examples
--------
>>> import os, tempfile
>>> with tempfile.TemporaryDirectory() as tmp:
...     path = os.path.join(tmp, "cells.npz")
...     np.savez(path, labels=np.ones((2, 3, 4), np.uint16), image=np.zeros((2, 3, 4), np.float32))
...     vol = read_volume(path)
...     img = read_volume(path, role="image")
...     (vol.key, vol.shape, str(vol.dtype)), (img.key, str(img.dtype))
(('labels', (2, 3, 4), 'uint16'), ('image', 'float32'))
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "IMAGE_KEYS",
    "LABEL_KEYS",
    "VOLUME_SUFFIXES",
    "Volume",
    "is_lazy",
    "read_volume",
    "split_key",
]

#: file suffixes of volumes and their format
VOLUME_SUFFIXES: dict[str, str] = {
    ".npy": "npy",
    ".npz": "npz",
    ".tif": "tiff",
    ".tiff": "tiff",
    ".zarr": "zarr",
    ".h5": "hdf5",
    ".hdf5": "hdf5",
    ".hdf": "hdf5",
    ".he5": "hdf5",
}
#: names tried, in this order, for the label volume of a container with several arrays
LABEL_KEYS: tuple[str, ...] = ("labels", "label", "segmentation", "seg", "segments", "cells", "volumes/labels")
#: and for the intensity image
IMAGE_KEYS: tuple[str, ...] = ("image", "raw", "intensity", "data", "volumes/raw", "volumes/image")

_INSTALL_IO = 'pip install "napari-volume-puzzle[io]"'


@dataclass(frozen=True)
class Volume:
    """One array opened by :func:`read_volume`.

    Attributes
    ----------
    data : numpy.ndarray or dask.array.Array
        The array, ``(Z, Y, X)`` (or ``(Y, X)``); a dask array for zarr and HDF5 (nothing
        read yet), a NumPy array (possibly memory-mapped) otherwise.
    path : pathlib.Path
        The file (or zarr folder).
    key : str or None
        The array inside the container (``None`` for single-array files).
    format : str
        ``"npy"``, ``"npz"``, ``"tiff"``, ``"zarr"``, ``"ome-zarr"`` or ``"hdf5"``.
    spacing : tuple of float or None
        Voxel size ``(sz, sy, sx)`` from the file's metadata, if it has one.
    """

    data: Any
    path: Path
    key: str | None
    format: str
    spacing: tuple[float, ...] | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(int(s) for s in self.data.shape)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(self.data.dtype)

    @property
    def lazy(self) -> bool:
        """Whether :attr:`data` is a dask array (read chunk by chunk when computed)."""
        return is_lazy(self.data)

    def describe(self) -> str:
        """``path:key (format, shape, dtype[, lazy])`` for messages."""
        where = f"{self.path}" + (f":{self.key}" if self.key else "")
        lazy = ", lazy" if self.lazy else ""
        return f"{where} ({self.format}, {'x'.join(map(str, self.shape))} {self.dtype}{lazy})"


def is_lazy(a: Any) -> bool:
    """Whether ``a`` is a dask collection."""
    return hasattr(a, "__dask_graph__")


def _missing(what: str, exc: ImportError) -> ValueError:
    return ValueError(f"reading {what} needs the optional package {exc.name or what}: {_INSTALL_IO}")


def split_key(spec: str | os.PathLike[str]) -> tuple[Path, str | None]:
    """``"file.h5:/a/b"`` -> ``(Path("file.h5"), "/a/b")``; a plain path -> ``(path, None)``.

    The colon separates a key only after a known volume suffix, so Windows drive letters
    and colons inside folder names are left alone; a path that exists as given is never
    split.

    Examples
    --------
    >>> split_key("cells.h5:/volumes/labels")
    (PosixPath('cells.h5'), '/volumes/labels')
    >>> split_key("a:b/cells.npz")
    (PosixPath('a:b/cells.npz'), None)
    """
    text = os.fspath(spec)
    if os.path.exists(text):
        return Path(text), None
    suffixes = "|".join(re.escape(s) for s in VOLUME_SUFFIXES)
    m = re.match(rf"^(.*?(?:{suffixes}))[:]([^:\\]+)$", text, flags=re.IGNORECASE)
    if m:
        return Path(m.group(1)), m.group(2)
    return Path(text), None


def _format_of(path: Path) -> str:
    suffix = path.suffix.lower()
    fmt = VOLUME_SUFFIXES.get(suffix)
    if fmt is None:
        known = ", ".join(sorted(VOLUME_SUFFIXES))
        raise ValueError(f"{path}: unknown volume format {suffix or '(no suffix)'!r} (known: {known})")
    return fmt


def _pick(keys: Sequence[str], role: str, path: Path, preferred: Sequence[str]) -> str:
    """The key of the array to read when none was named."""
    if len(keys) == 1:
        return keys[0]
    lower = {k.lower().strip("/"): k for k in keys}
    for name in preferred:
        if name in lower:
            return lower[name]
    if not keys:
        raise ValueError(f"{path} holds no arrays")
    shown = ", ".join(keys[:12]) + (", ..." if len(keys) > 12 else "")
    raise ValueError(f"{path} holds several arrays ({shown}): name the {role} as {path}:NAME")


def read_volume(
    spec: str | os.PathLike[str],
    *,
    role: str = "labels",
    key: str | None = None,
) -> Volume:
    """Open a label volume or an image from a file (nothing is read yet for zarr / HDF5).

    Parameters
    ----------
    spec : str or os.PathLike
        The file, optionally with ``:KEY`` for the array inside a container.
    role : {"labels", "image"}
        Which array to pick from a container when no key is given.
    key : str, optional
        The array inside the container (overrides a key in ``spec``).

    Returns
    -------
    Volume

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        For an unknown suffix, a key the container does not hold (or none where it holds
        several arrays), or a missing optional package (zarr, h5py).
    """
    if role not in ("labels", "image"):
        raise ValueError(f"role must be 'labels' or 'image', got {role!r}")
    path, inline = split_key(spec)
    key = key if key is not None else inline
    fmt = _format_of(path)
    if not path.exists():
        raise FileNotFoundError(f"{role} file {path} does not exist")
    preferred = LABEL_KEYS if role == "labels" else IMAGE_KEYS
    reader = {"npy": _read_npy, "npz": _read_npz, "tiff": _read_tiff, "zarr": _read_zarr, "hdf5": _read_hdf5}[fmt]
    vol = reader(path, key, role, preferred)
    return _squeeze(vol)


def _squeeze(vol: Volume) -> Volume:
    """Drop leading axes of length 1 down to 3D (OME-Zarr's t and c)."""
    data = vol.data
    drop = 0
    while data.ndim - drop > 3 and data.shape[drop] == 1:
        drop += 1
    if drop:
        data = data[(0,) * drop]
    spacing = vol.spacing
    if spacing is not None and len(spacing) > data.ndim:
        spacing = tuple(spacing[-data.ndim :])
    if spacing is not None and len(spacing) != data.ndim:
        spacing = None
    return Volume(data, vol.path, vol.key, vol.format, spacing)


def _read_npy(path: Path, key: str | None, role: str, preferred: Sequence[str]) -> Volume:
    if key:
        raise ValueError(f"{path} is a single array (.npy): it has no {key!r} inside")
    try:
        data = np.load(path, mmap_mode="r", allow_pickle=False)
    except ValueError as exc:
        raise ValueError(f"{path} is not a readable .npy array: {exc}") from None
    return Volume(data, path, None, "npy")


def _read_npz(path: Path, key: str | None, role: str, preferred: Sequence[str]) -> Volume:
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{path} is not a readable .npz file: {exc}") from None
    with z:
        keys = list(z.files)
        if key is None:
            # arrays of at least 2 dimensions only: small metadata arrays are never volumes
            candidates = [k for k in keys if z[k].ndim >= 2]
            key = _pick(candidates, role, path, preferred)
        elif key not in keys:
            raise ValueError(f"{path} has no array {key!r} (it holds {', '.join(keys)})")
        data = z[key]
    return Volume(data, path, key, "npz")


def _read_tiff(path: Path, key: str | None, role: str, preferred: Sequence[str]) -> Volume:
    if key:
        raise ValueError(f"{path} is a single TIFF image: it has no {key!r} inside")
    try:
        import tifffile
    except ImportError as exc:  # pragma: no cover - tifffile comes with napari's readers
        raise _missing("TIFF", exc) from None
    try:
        data = tifffile.imread(path)
    except Exception as exc:  # tifffile raises its own errors for broken files
        raise ValueError(f"{path} is not a readable TIFF file: {exc}") from None
    return Volume(np.asarray(data), path, None, "tiff")


# ------------------------------------------------------------------------------ zarr


def _ome_multiscales(attrs: Any) -> list | None:
    """OME-Zarr ``multiscales`` of a group's attributes (0.4: top level; 0.5: under ``ome``)."""
    ms = attrs.get("multiscales")
    if ms is None and isinstance(attrs.get("ome"), dict):
        ms = attrs["ome"].get("multiscales")
    return ms if isinstance(ms, list) and ms else None


def _ome_field(attrs: dict, name: str) -> Any:
    """An OME-Zarr attribute (0.4: at the top level; 0.5: under ``ome``)."""
    if name in attrs:
        return attrs[name]
    ome = attrs.get("ome")
    return ome.get(name) if isinstance(ome, dict) else None


def _ome_scale(multiscale: dict, level: dict) -> tuple[float, ...] | None:
    """The ``scale`` of a dataset (times a global one), from coordinateTransformations."""
    scale: np.ndarray | None = None
    for transforms in (level.get("coordinateTransformations"), multiscale.get("coordinateTransformations")):
        for t in transforms or ():
            if isinstance(t, dict) and t.get("type") == "scale" and "scale" in t:
                s = np.asarray(t["scale"], dtype=np.float64)
                scale = s if scale is None else scale * s
    if scale is None or not np.all(np.isfinite(scale)) or not np.all(scale > 0):
        return None
    return tuple(float(x) for x in scale)


def _zarr_arrays(group: Any, prefix: str = "") -> list[str]:
    """Paths of every array below a group (zarr 2 and 3)."""
    out = []
    for name in sorted(group.keys()):
        item = group[name]
        path = f"{prefix}{name}"
        if hasattr(item, "shape") and hasattr(item, "dtype"):
            out.append(path)
        else:
            out.extend(_zarr_arrays(item, path + "/"))
    return out


def _read_zarr(path: Path, key: str | None, role: str, preferred: Sequence[str]) -> Volume:
    try:
        import dask.array as da
        import zarr
    except ImportError as exc:
        raise _missing("zarr", exc) from None
    node: Any
    try:
        node = zarr.open(store=str(path), mode="r")
    except Exception as exc:  # zarr raises several kinds for a folder that is no zarr
        raise ValueError(f"{path} is not a readable zarr store: {exc}") from None
    fmt = "zarr"
    spacing = None
    if key:
        try:
            node = node[key.strip("/")] if not hasattr(node, "shape") else None
        except KeyError:
            node = None
        if node is None:
            raise ValueError(f"{path} has no array or group {key!r}")
    # descend through groups: an OME-Zarr labels/ group (label volumes), OME-Zarr
    # multiscales (the finest level), or the group's one array
    while not hasattr(node, "shape"):
        attrs = dict(node.attrs)
        sub_labels = _ome_field(dict(node["labels"].attrs), "labels") if "labels" in node else None
        here_labels = _ome_field(attrs, "labels")
        ms = _ome_multiscales(attrs)
        if role == "labels" and isinstance(sub_labels, list) and _ome_field(attrs, "image-label") is None:
            step = "labels/" + _pick(list(map(str, sub_labels)), role, path, preferred)
        elif role == "labels" and isinstance(here_labels, list):
            step = _pick(list(map(str, here_labels)), role, path, preferred)
        elif ms is not None:
            if role == "labels" and _ome_field(attrs, "image-label") is None:
                where = f"{path}:{key}" if key else str(path)
                raise ValueError(
                    f"{where} is an OME-Zarr image without label images (labels/); name the label volume as {path}:PATH"
                )
            first = ms[0]
            level = first["datasets"][0]
            spacing = _ome_scale(first, level)
            fmt = "ome-zarr"
            step = str(level["path"])
        else:
            step = _pick(_zarr_arrays(node), role, path, preferred)
        key = f"{key.strip('/')}/{step}" if key else step
        node = node[step]
    data = da.from_zarr(node)
    return Volume(data, path, key, fmt, spacing)


# ------------------------------------------------------------------------------ HDF5


def _read_hdf5(path: Path, key: str | None, role: str, preferred: Sequence[str]) -> Volume:
    try:
        import dask.array as da
        import h5py
    except ImportError as exc:
        raise _missing("HDF5", exc) from None
    try:
        # read only; the file stays open as long as the dataset (held by the dask array) lives
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path} is not a readable HDF5 file: {exc}") from None
    if key is None:
        names: list[str] = []
        f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) and obj.ndim >= 2 else None)
        key = _pick(names, role, path, preferred)
    dset = f.get(key)
    if not isinstance(dset, h5py.Dataset):
        raise ValueError(f"{path} has no dataset {key!r}" + (" (it is a group)" if dset is not None else ""))
    spacing = None
    for attr in ("element_size_um", "resolution"):
        if attr in dset.attrs:
            s = np.asarray(dset.attrs[attr], dtype=np.float64).reshape(-1)
            if s.size == dset.ndim and np.all(np.isfinite(s)) and np.all(s > 0):
                spacing = tuple(float(x) for x in s)
                break
    chunks = dset.chunks if dset.chunks is not None else "auto"
    data = da.from_array(dset, chunks=chunks, lock=True, asarray=True)
    return Volume(data, path, key.lstrip("/"), "hdf5", spacing)
