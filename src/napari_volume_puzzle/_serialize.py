"""The one JSON layer: documents with a type and a format version, arrays, atomic files.

Every saved object of the package (automatic results, transfer functions, run
parameters) goes through here, so that they share one format version, one array
encoding and one way of writing files.

Conventions
-----------
* A document is a dict ``{"type": <kind>, "version": FORMAT_VERSION, ...}``; ``kind`` is
  one of :data:`KINDS`. Files from older format versions (1, 2) are still read; format 3
  added the attribute preparation to automatic results (its parameters and decisions).
* An array is ``{"__ndarray__": [...flat values...], "dtype": "<f8", "shape": [...]}``.
  Floats keep full ``repr`` precision (a round trip is bit-identical); NaN and
  infinities, which JSON lacks, are written as the strings ``"nan"``, ``"inf"``, ``"-inf"``.
* numpy scalars and booleans are written as plain JSON numbers and booleans; tuples as
  lists. Anything else that JSON cannot hold raises a ``TypeError`` naming where it sits,
  *before* a file is touched.
* Files are written atomically: the document is serialised first, written to a temporary
  file in the target's folder, flushed to disk, then moved over the target with
  :func:`os.replace`. A failed save leaves the previous file as it was.
* Reading validates the schema: a missing key, a wrong type or an array whose size does
  not match its shape raises a ``ValueError`` that names the key and the file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FORMAT_VERSION",
    "KINDS",
    "SchemaError",
    "check_document",
    "decode_array",
    "encode_array",
    "get",
    "make_document",
    "read_document",
    "to_jsonable",
    "write_document",
]

#: the format version written by this package (one for every kind of document)
FORMAT_VERSION: int = 3

#: document kinds, with the older names they were saved under (format version 1)
KINDS: dict[str, tuple[str, ...]] = {
    "auto-result": ("volume-puzzle-auto-result",),
    "transfer-1d": ("1d",),
    "transfer-2d": ("2d",),
    "transfer-auto": ("auto",),
    "auto-params": (),
}

_ALIASES = {old: kind for kind, olds in KINDS.items() for old in olds}

#: what each kind is called in messages
_TITLES: dict[str, str] = {
    "auto-result": "Volume Puzzle result",
    "transfer-1d": "transfer function",
    "transfer-2d": "transfer function",
    "transfer-auto": "transfer function",
    "auto-params": "set of automatic transfer function parameters",
}


class SchemaError(ValueError):
    """A JSON document does not have the expected keys or value types."""


# ----------------------------------------------------------------------------- writing
def to_jsonable(value: Any, where: str = "value") -> Any:
    """``value`` as plain JSON types (numpy scalars and arrays, tuples converted).

    Parameters
    ----------
    value : any
        Nested dicts (str keys), lists, tuples, numbers, strings, booleans, None,
        numpy scalars or arrays.
    where : str
        Name used in the error message.

    Raises
    ------
    TypeError
        For a value JSON cannot hold (the message names its path), e.g. a set or an object.

    Examples
    --------
    >>> to_jsonable({"a": np.float32(0.5), "b": (np.int64(2), np.bool_(True))})
    {'a': 0.5, 'b': [2, True]}
    """
    if value is None or isinstance(value, (str, bool)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else repr(v)
    if isinstance(value, np.ndarray):
        return [to_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value.tolist())]
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where} has a non-string key {k!r}: JSON keys are strings")
            out[k] = to_jsonable(v, f"{where}[{k!r}]")
        return out
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise TypeError(f"{where} is a {type(value).__name__} ({value!r}), which cannot be saved as JSON")


def encode_array(a: Any) -> dict[str, Any]:
    """An array as ``{"__ndarray__": flat values, "dtype": ..., "shape": [...]}``.

    Examples
    --------
    >>> encode_array(np.array([1.0, np.nan]))
    {'__ndarray__': [1.0, 'nan'], 'dtype': '<f8', 'shape': [2]}
    """
    arr = np.asarray(a)
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"cannot save an array of dtype {arr.dtype} (numbers and booleans only)")
    flat = arr.ravel().tolist()
    if arr.dtype.kind == "f":
        flat = [v if math.isfinite(v) else repr(v) for v in flat]
    return {"__ndarray__": flat, "dtype": arr.dtype.str, "shape": list(arr.shape)}


def make_document(kind: str, body: Mapping[str, Any]) -> dict[str, Any]:
    """``{"type": kind, "version": FORMAT_VERSION, **body}`` with every value JSON-able.

    Raises
    ------
    TypeError
        For a value that cannot be saved (its path is named in the message).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown document kind {kind!r}")
    return {"type": kind, "version": FORMAT_VERSION, **to_jsonable(dict(body), kind)}


def write_document(path: str | os.PathLike[str], doc: Mapping[str, Any], *, indent: int | None = None) -> None:
    """Write a document (from :func:`make_document`) to ``path`` as JSON, atomically.

    The whole document is serialised before the file system is touched; it is then
    written to a temporary file beside ``path`` and moved over it, so an error (a value
    JSON cannot hold, a full disk, a read-only folder) never leaves a truncated file.

    Raises
    ------
    TypeError
        For a value that cannot be saved (named in the message); nothing is written.
    OSError
        When the folder is missing or not writable, or the disk is full; the previous
        file at ``path`` is unchanged.
    """
    check_document(doc, list(KINDS))
    text = json.dumps(to_jsonable(dict(doc), str(doc.get("type"))), indent=indent, allow_nan=False)
    target = Path(os.fspath(path))
    folder = target.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"cannot save {target}: folder {folder} does not exist")
    if target.is_dir():
        raise IsADirectoryError(f"cannot save {target}: it is a folder")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        if target.exists():
            # keep the permissions of the file being replaced
            os.chmod(tmp, target.stat().st_mode & 0o7777)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


# ----------------------------------------------------------------------------- reading
def read_document(path: str | os.PathLike[str], kinds: Sequence[str]) -> dict[str, Any]:
    """Read a document of one of ``kinds`` from ``path`` and check its type and version.

    Returns the dict with ``"type"`` normalised to the current kind name.

    Raises
    ------
    ValueError
        If the file is not JSON, not a document of an expected kind, or from a newer
        format version. The message names the file.
    """
    name = os.fspath(path)
    try:
        with open(name, encoding="utf-8") as fh:
            doc = json.load(fh)
    except UnicodeDecodeError as err:
        raise ValueError(f"{name} is not a text JSON file ({err.reason})") from None
    except json.JSONDecodeError as err:
        raise ValueError(
            f"{name} is not valid JSON (line {err.lineno}, column {err.colno}: {err.msg}); it may be truncated"
        ) from None
    try:
        return check_document(doc, kinds)
    except SchemaError as err:
        raise SchemaError(f"{name}: {err}") from None


def check_document(doc: Any, kinds: Sequence[str]) -> dict[str, Any]:
    """Check that ``doc`` is a document of one of ``kinds`` that this version can read.

    Returns a shallow copy with ``"type"`` normalised to the current kind name.
    """
    if not isinstance(doc, dict):
        raise SchemaError(f"expected a JSON object, got {type(doc).__name__}")
    kind = doc.get("type")
    kind = _ALIASES.get(kind, kind) if isinstance(kind, str) else kind
    if kind not in kinds:
        titles = " or ".join(dict.fromkeys(_TITLES[k] for k in kinds))
        raise SchemaError(f"not a saved {titles} (its type is {doc.get('type')!r}; expected one of {list(kinds)})")
    version = doc.get("version", 1)
    if isinstance(version, bool) or not isinstance(version, int):
        raise SchemaError(f"'version' must be an integer, got {version!r}")
    if version > FORMAT_VERSION:
        raise SchemaError(
            f"saved by a newer napari-volume-puzzle (format {version}; this one "
            f"reads up to {FORMAT_VERSION}): upgrade the package"
        )
    return {**doc, "type": kind}


_TYPES: dict[str, tuple[type, ...]] = {
    "str": (str,),
    "int": (int,),
    "number": (int, float),
    "bool": (bool,),
    "list": (list,),
    "dict": (dict,),
    "any": (object,),
}


def get(
    doc: Mapping[str, Any], key: str, kind: str, *, where: str = "document", optional: bool = False, default: Any = None
) -> Any:
    """``doc[key]`` checked to be of ``kind`` (``"str"``, ``"int"``, ``"number"``, ``"bool"``,
    ``"list"``, ``"dict"``, ``"array"`` or ``"any"``); arrays are decoded.

    Raises
    ------
    SchemaError
        If the key is missing (and not ``optional``) or its value has the wrong type.
    """
    if key not in doc:
        if optional:
            return default
        raise SchemaError(f"{where} lacks the key {key!r}")
    value = doc[key]
    if optional and value is None:
        return default
    if kind == "array":
        return decode_array(value, f"{where}[{key!r}]")
    if kind == "number" and isinstance(value, str) and value in ("nan", "inf", "-inf"):
        return float(value)
    ok = isinstance(value, _TYPES[kind]) and not (kind in ("int", "number") and isinstance(value, bool))
    if not ok:
        raise SchemaError(f"{where}[{key!r}] must be {kind}, got {type(value).__name__} {value!r:.60}")
    return value


def decode_array(d: Any, where: str = "array") -> np.ndarray:
    """The array of :func:`encode_array`, with its dtype, shape, size and the JSON type of
    every value checked (booleans for ``|b1``, integers for integer dtypes, numbers or
    ``"nan"`` / ``"inf"`` / ``"-inf"`` for floats, in range of the dtype)."""
    if not isinstance(d, dict) or "__ndarray__" not in d:
        raise SchemaError(
            f"{where} must be an encoded array ({{'__ndarray__': ..., 'dtype': ..., "
            f"'shape': ...}}), got {type(d).__name__}"
        )
    name = d.get("dtype")
    if not isinstance(name, str):  # np.dtype(None) is float64, np.dtype([...]) a record
        raise SchemaError(f"{where} needs a 'dtype' string (e.g. '<f8'), got {name!r:.60}")
    try:
        dtype = np.dtype(name)
    except (TypeError, ValueError):
        raise SchemaError(f"{where} has an unknown dtype {name!r:.60}") from None
    if dtype.kind not in "biuf":
        raise SchemaError(f"{where} has dtype {dtype}, expected numbers or booleans")
    shape = d.get("shape")
    if not (isinstance(shape, list) and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
        raise SchemaError(f"{where} has a bad shape {shape!r:.60}")
    values = d["__ndarray__"]
    if not isinstance(values, list):
        raise SchemaError(f"{where} values must be a list, got {type(values).__name__}")
    size = math.prod(shape)  # Python integers: no overflow for absurd shapes
    if len(values) != size:
        raise SchemaError(f"{where} has {len(values)} values for shape {tuple(shape)} ({size} expected)")
    # the JSON types each dtype is written with: numpy would also take (and silently
    # convert) None, strings, nested lists, or 0.5 for an integer
    types: set[type] = set(map(type, values))
    json_types: dict[str, set[type]] = {"b": {bool}, "i": {int}, "u": {int}, "f": {int, float, str}}
    allowed = json_types[dtype.kind]
    specials = ("nan", "inf", "-inf")
    texts = {v for v in values if isinstance(v, str)} if str in types else set()
    if not types <= allowed or not texts <= set(specials):
        odd = next(v for v in values if type(v) not in allowed or (isinstance(v, str) and v not in specials))
        raise SchemaError(f"{where} has a value that does not fit its dtype {dtype}: {odd!r:.60}")
    try:
        if dtype.kind == "f":
            exact = np.array([float(v) if isinstance(v, str) else v for v in values], dtype=np.float64)
            with np.errstate(over="ignore"):  # checked on the next line
                out = exact.astype(dtype)
            if not np.array_equal(np.isfinite(out), np.isfinite(exact)):
                raise OverflowError(f"a value is out of the range of {dtype}")
            return out.reshape(shape)
        return np.array(values, dtype=dtype).reshape(shape)
    except (TypeError, ValueError, OverflowError) as err:
        raise SchemaError(f"{where} has values that are not {dtype}: {err}") from None


def get_list(
    doc: Mapping[str, Any],
    key: str,
    item: Callable[[Any, str], Any],
    *,
    where: str = "document",
    length: int | None = None,
) -> list[Any]:
    """``doc[key]`` as a list whose items are converted by ``item(value, where)``."""
    values = get(doc, key, "list", where=where)
    if length is not None and len(values) != length:
        raise SchemaError(f"{where}[{key!r}] must have {length} items, got {len(values)}")
    return [item(v, f"{where}[{key!r}][{i}]") for i, v in enumerate(values)]
