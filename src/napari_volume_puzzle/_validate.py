"""One set of argument checks for the whole package.

Each function takes the user's value and the argument's ``name``, and returns the value
converted to the type the code works with, or raises a ``ValueError`` (or a ``TypeError``
for a value of an unusable kind) whose message names the argument and says what is
accepted. Inputs are never modified: arrays are returned as new arrays whenever they are
converted (and the few checks that may hand back the caller's own array say so).

Conventions: booleans are not numbers here (``True`` is not accepted as ``1``); numpy
scalars are accepted wherever Python numbers are; strings that look like numbers are not
numbers (``"0.5"`` is refused, not parsed), so that a typo fails at the call, not later.

Examples
--------
>>> as_int(np.int64(3), "grid", low=1)
3
>>> as_float("0.5", "mix")
Traceback (most recent call last):
...
ValueError: mix must be a number, got '0.5'
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal, TypeGuard

import numpy as np

__all__ = [
    "as_choice",
    "as_float",
    "as_float_array",
    "as_grid",
    "as_int",
    "as_int_array",
    "as_int_triple",
    "as_label_volume",
    "as_optional_float",
    "as_optional_int",
    "as_points",
    "as_positive_triple",
    "as_range",
    "as_seed",
    "as_weights",
    "is_integer",
    "is_number",
]


def is_integer(value: Any) -> TypeGuard[int | np.integer]:
    """True for Python and numpy integers, False for booleans."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> TypeGuard[int | float | np.integer | np.floating]:
    """True for Python and numpy integers and floats, False for booleans and strings."""
    return is_integer(value) or isinstance(value, (float, np.floating))


def _bounds_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {low}"
    return f"{'<' if high_open else '<='} {high}"


def _check_bounds(
    v: float,
    name: str,
    low: float | None,
    high: float | None,
    low_open: bool = False,
    high_open: bool = False,
    or_none: bool = False,
) -> None:
    bad_low = low is not None and (v <= low if low_open else v < low)
    bad_high = high is not None and (v >= high if high_open else v > high)
    if bad_low or bad_high:
        alt = " or None" if or_none else ""
        raise ValueError(f"{name} must be {_bounds_text(low, high, low_open, high_open)}{alt}, got {v}")


def _int(value: Any, name: str, low: int | None, high: int | None, or_none: bool) -> int:
    if not is_integer(value):
        raise ValueError(f"{name} must be an integer{' or None' if or_none else ''}, got {value!r}")
    v = int(value)
    _check_bounds(v, name, low, high, or_none=or_none)
    return v


def counted(n: int, noun: str) -> str:
    """``n`` and ``noun``, plural unless ``n`` is 1 (for messages).

    Examples
    --------
    >>> counted(1, "peak"), counted(4, "peak"), counted(2, "class")
    ('1 peak', '4 peaks', '2 classes')
    """
    if n == 1:
        return f"{n} {noun}"
    return f"{n} {noun}{'es' if noun.endswith(('s', 'x', 'ch', 'sh')) else 's'}"


def as_int(value: Any, name: str, low: int | None = None, high: int | None = None) -> int:
    """An integer argument, optionally within ``[low, high]``.

    Examples
    --------
    >>> as_int(True, "n")
    Traceback (most recent call last):
    ...
    ValueError: n must be an integer, got True
    """
    return _int(value, name, low, high, False)


def as_optional_int(value: Any, name: str, low: int | None = None, high: int | None = None) -> int | None:
    """``None``, or an integer within ``[low, high]`` (the message says that None is accepted).

    Examples
    --------
    >>> as_optional_int(0, "level", low=1)
    Traceback (most recent call last):
    ...
    ValueError: level must be >= 1 or None, got 0
    """
    return None if value is None else _int(value, name, low, high, True)


def _float(
    value: Any,
    name: str,
    low: float | None,
    high: float | None,
    low_open: bool,
    high_open: bool,
    finite: bool,
    or_none: bool,
) -> float:
    if not is_number(value):
        raise ValueError(f"{name} must be a number{' or None' if or_none else ''}, got {value!r}")
    v = float(value)
    if math.isnan(v) or (finite and not math.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v}")
    _check_bounds(v, name, low, high, low_open, high_open, or_none)
    return v


def as_float(
    value: Any,
    name: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    finite: bool = True,
) -> float:
    """A real-number argument, finite unless ``finite=False``, optionally within bounds
    (closed unless ``low_open`` / ``high_open``)."""
    return _float(value, name, low, high, low_open, high_open, finite, False)


def as_optional_float(
    value: Any,
    name: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float | None:
    """``None``, or a finite number within the bounds of :func:`as_float`."""
    if value is None:
        return None
    return _float(value, name, low, high, low_open, high_open, True, True)


def as_choice(value: Any, name: str, choices: Sequence[Any]) -> Any:
    """One of ``choices`` (compared with ``==``; strings must match exactly)."""
    if (isinstance(value, str) or value is None) and value in choices:
        return value
    raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")


def as_seed(value: Any, name: str = "seed") -> int:
    """A non-negative integer seed."""
    return as_int(value, name, low=0)


def as_int_triple(value: Any, name: str, low: int = 1) -> tuple[int, int, int]:
    """An integer or three integers, each ``>= low``, as ``(z, y, x)``.

    Examples
    --------
    >>> as_int_triple(4, "shape")
    (4, 4, 4)
    """
    if is_integer(value):
        vals = (int(value),) * 3
    else:
        try:
            seq = tuple(value)
        except TypeError:
            raise ValueError(f"{name} must be an integer or 3 integers, got {value!r}") from None
        if len(seq) != 3 or not all(is_integer(v) for v in seq):
            raise ValueError(f"{name} must be an integer or 3 integers, got {value!r}")
        vals = (int(seq[0]), int(seq[1]), int(seq[2]))
    if min(vals) < low:
        raise ValueError(f"{name} must be >= {low} on every axis, got {vals}")
    return vals


def as_positive_triple(value: Any, name: str, n: int = 3, *, broadcast: bool = False) -> tuple[float, ...]:
    """``n`` finite positive numbers (a voxel or grid spacing, say) as a tuple of floats.

    With ``broadcast``, one number stands for all ``n``.

    Examples
    --------
    >>> as_positive_triple(0.5, "spacing", n=2, broadcast=True)
    (0.5, 0.5)
    """
    what = f"one or {n}" if broadcast else f"{n}"
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {what} positive numbers, got {value!r}") from None
    if broadcast and arr.ndim == 0:
        arr = np.full(n, arr)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(f"{name} must have {what} entries (one per axis), got {value!r}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} entries must be finite and positive, got {value!r}")
    return tuple(float(v) for v in arr)


def as_range(value: Any, name: str, *, positive: bool = False) -> tuple[float, float]:
    """A ``(lo, hi)`` pair of finite numbers with ``lo <= hi`` (and ``lo > 0`` if ``positive``)."""
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (min, max) pair, got {value!r}") from None
    lo, hi = as_float(lo, name), as_float(hi, name)
    if hi < lo or (positive and lo <= 0):
        cond = "0 < min <= max" if positive else "min <= max"
        raise ValueError(f"{name} must satisfy {cond}, got {(lo, hi)}")
    return lo, hi


def _as_array(value: Any, name: str) -> np.ndarray:
    try:
        return np.asarray(value)
    except Exception as exc:  # ragged lists and other objects numpy cannot hold
        raise ValueError(f"{name} must be a numeric array: {exc}") from None


#: an expected shape: an int is a required length, None or a string (its name in messages,
#: e.g. ``"n + 1"``) any length
Shape = tuple[int | str | None, ...]


def _check_shape(arr: np.ndarray, name: str, ndim: int | None, shape: Shape | None, min_rows: int) -> None:
    if shape is not None:
        ok = arr.ndim == len(shape) and all(not is_integer(s) or s == a for s, a in zip(shape, arr.shape))
        if not ok:
            want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
            raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    elif ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}D, got shape {arr.shape}")
    if arr.ndim and arr.shape[0] < min_rows:
        raise ValueError(f"{name} needs at least {counted(min_rows, 'row')}, got {arr.shape[0]}")


def as_float_array(
    value: Any,
    name: str,
    *,
    ndim: int | None = None,
    shape: Shape | None = None,
    finite: bool = False,
    min_rows: int = 0,
    order: Literal["C", "F"] = "C",
    dtype: Any = np.float64,
    copy: bool = True,
) -> np.ndarray:
    """A real-valued array as a new float64 array (booleans count as 0/1).

    Parameters
    ----------
    ndim, shape : optional
        Required number of dimensions, or shape with ``None`` (or the axis's name as a
        string) for any length on an axis.
    finite : bool
        Refuse NaN and infinities.
    min_rows : int
        Least length of the first axis.
    order : {"C", "F"}
        Memory layout of the result.
    dtype : float dtype
        Of the result (float64 unless said otherwise, e.g. float32 for a GL table).
    copy : bool
        False returns ``value`` itself when it already is an array of that dtype and
        layout; the caller must then only read it.
    """
    arr = _as_array(value, name)
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    _check_shape(arr, name, ndim, shape, min_rows)
    if copy:
        out = np.array(arr, dtype=dtype, order=order)
    else:
        out = np.asarray(arr, dtype=dtype, order=order)
    if finite and not np.isfinite(out).all():
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return out


def as_points(value: Any, name: str = "points", min_n: int = 2, order: Literal["C", "F"] = "C") -> np.ndarray:
    """Finite 2D points, ``(n, 2)`` float64 (a new array), ``n >= min_n``."""
    return as_float_array(value, name, shape=(None, 2), finite=True, min_rows=min_n, order=order)


def as_grid(value: Any, name: str = "values", min_side: int = 2) -> np.ndarray:
    """A finite real field on a 2D grid of nodes, ``(G0, G1)`` with at least ``min_side``
    nodes per axis, as a new C-contiguous float64 array."""
    out = as_float_array(value, name, ndim=2, finite=True)
    if min(out.shape) < min_side:
        raise ValueError(f"{name} must have at least {min_side} nodes per axis, got shape {out.shape}")
    return out


def as_weights(value: Any, n: int, name: str = "weights", of: str = "points") -> np.ndarray:
    """``(n,)`` finite non-negative weights with a positive sum, as a new float64 array.

    ``of`` names what the ``n`` weights belong to, for the message.
    """
    w = _as_array(value, name)
    if w.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a real numeric array, got dtype {w.dtype}")
    if w.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) to match {of}, got {w.shape}")
    out = as_float_array(w, name, finite=True)
    if (out < 0).any():
        raise ValueError(f"{name} must be non-negative")
    if not out.sum() > 0:
        raise ValueError(f"{name} must have a positive sum")
    return out


def _integer_dtype(arr: np.ndarray, name: str) -> None:
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must have an integer dtype, got {arr.dtype}")


def _value_range(arr: np.ndarray, name: str, low: int | None, high: int | None) -> None:
    if arr.size == 0 or (low is None and high is None):
        return
    lo, hi = int(arr.min()), int(arr.max())
    if (low is not None and lo < low) or (high is not None and hi > high):
        want = f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
        raise ValueError(f"{name} values must lie in {want}, got [{lo}, {hi}]")


def as_int_array(
    value: Any,
    name: str,
    *,
    ndim: int | None = None,
    shape: Shape | None = None,
    min_rows: int = 0,
    low: int | None = None,
    high: int | None = None,
    dtype: Any = np.int64,
    copy: bool = True,
) -> np.ndarray:
    """An integer array (booleans refused), values within ``[low, high]``, as a new
    C-contiguous array of ``dtype`` (``None``: the integer dtype of ``value``, exact for
    any id up to uint64).

    ``copy=False`` returns ``value`` itself (any memory layout) when it already is an
    array of that dtype, so a volume is checked without being duplicated; the caller must
    then only read it.

    Examples
    --------
    >>> as_int_array([1.0, 2.0], "ids")
    Traceback (most recent call last):
    ...
    ValueError: ids must have an integer dtype, got float64
    """
    arr = _as_array(value, name)
    _integer_dtype(arr, name)
    _check_shape(arr, name, ndim, shape, min_rows)
    _value_range(arr, name, low, high)
    out_dtype = arr.dtype if dtype is None else dtype
    if copy:
        return np.array(arr, dtype=out_dtype, order="C")
    return np.asarray(arr, dtype=out_dtype)


def as_label_volume(value: Any, name: str = "labels", ndims: tuple[int, ...] = (3,)) -> np.ndarray:
    """An integer label volume (0 = background) as an ndarray the numba kernels can read.

    Any integer dtype up to uint64; booleans are read as uint8. No copy when ``value`` is
    already such an ndarray in native byte order (the caller only reads it), otherwise a
    converted copy.

    Parameters
    ----------
    ndims : tuple of int
        Accepted numbers of dimensions: ``(3,)`` for ``(Z, Y, X)``, ``(2, 3)`` to accept
        a ``(Y, X)`` image too.

    Examples
    --------
    >>> as_label_volume(np.zeros((4, 4), np.uint8)).shape
    Traceback (most recent call last):
    ...
    ValueError: labels must be 3D (Z, Y, X), got shape (4, 4)
    """
    arr = _as_array(value, name)
    if arr.dtype.kind == "b":
        arr = arr.view(np.uint8)
    _integer_dtype(arr, name)
    if arr.ndim not in ndims:
        axes = {2: "2D (Y, X)", 3: "3D (Z, Y, X)"}
        want = " or ".join(axes.get(d, f"{d}D") for d in sorted(ndims, reverse=True))
        raise ValueError(f"{name} must be {want}, got shape {arr.shape}")
    if not arr.dtype.isnative:  # numba reads native byte order only
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return arr
