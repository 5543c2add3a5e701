"""One set of argument checks for the whole package.

Each function takes the user's value and the argument's ``name``, and returns the value
converted to the type the code works with, or raises a ``ValueError`` (or a ``TypeError``
for a value of an unusable kind) whose message names the argument and says what is
accepted. Inputs are never modified: arrays are returned as new arrays whenever they are
converted.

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
from typing import Any

import numpy as np

__all__ = [
    "as_choice",
    "as_float",
    "as_float_array",
    "as_int",
    "as_int_triple",
    "as_points",
    "as_positive_triple",
    "as_range",
    "as_seed",
    "is_integer",
    "is_number",
]


def is_integer(value: Any) -> bool:
    """True for Python and numpy integers, False for booleans."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> bool:
    """True for Python and numpy integers and floats, False for booleans and strings."""
    return is_integer(value) or isinstance(value, (float, np.floating))


def _bounds_text(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {low}"
    return f"{'<' if high_open else '<='} {high}"


def _check_bounds(
    v: float, name: str, low: float | None, high: float | None, low_open: bool = False, high_open: bool = False
) -> None:
    bad_low = low is not None and (v <= low if low_open else v < low)
    bad_high = high is not None and (v >= high if high_open else v > high)
    if bad_low or bad_high:
        raise ValueError(f"{name} must be {_bounds_text(low, high, low_open, high_open)}, got {v}")


def as_int(value: Any, name: str, low: int | None = None, high: int | None = None) -> int:
    """An integer argument, optionally within ``[low, high]``.

    Examples
    --------
    >>> as_int(True, "n")
    Traceback (most recent call last):
    ...
    ValueError: n must be an integer, got True
    """
    if not is_integer(value):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    _check_bounds(v, name, low, high)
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
    if not is_number(value):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v) or (finite and not math.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v}")
    _check_bounds(v, name, low, high, low_open, high_open)
    return v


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
        vals = tuple(int(v) for v in seq)
    if min(vals) < low:
        raise ValueError(f"{name} must be >= {low} on every axis, got {vals}")
    return vals  # type: ignore[return-value]


def as_positive_triple(value: Any, name: str, n: int = 3) -> tuple[float, ...]:
    """``n`` finite positive numbers (a voxel spacing, say) as a tuple of floats."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {n} positive numbers, got {value!r}") from None
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(f"{name} must have {n} entries, got {value!r}")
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


def as_float_array(
    value: Any,
    name: str,
    *,
    ndim: int | None = None,
    shape: tuple[int | None, ...] | None = None,
    finite: bool = False,
    min_rows: int = 0,
    order: str = "C",
) -> np.ndarray:
    """A real-valued array as a new float64 array (booleans count as 0/1).

    Parameters
    ----------
    ndim, shape : optional
        Required number of dimensions, or shape with ``None`` for any length on an axis.
    finite : bool
        Refuse NaN and infinities.
    min_rows : int
        Least length of the first axis.
    """
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged lists and other objects numpy cannot hold
        raise ValueError(f"{name} must be a numeric array: {exc}") from None
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
        if not ok:
            want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
            raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    elif ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}D, got shape {arr.shape}")
    if arr.ndim and arr.shape[0] < min_rows:
        raise ValueError(f"{name} needs at least {min_rows} rows, got {arr.shape[0]}")
    out = np.array(arr, dtype=np.float64, order=order)  # always a copy
    if finite and not np.isfinite(out).all():
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return out


def as_points(value: Any, name: str = "points", min_n: int = 2, order: str = "C") -> np.ndarray:
    """Finite 2D points, ``(n, 2)`` float64 (a new array), ``n >= min_n``."""
    return as_float_array(value, name, shape=(None, 2), finite=True, min_rows=min_n, order=order)
