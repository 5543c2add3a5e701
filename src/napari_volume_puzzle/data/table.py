"""Segment attribute tables: one row per segment id, validated, aligned, encoded.

A :class:`SegmentTable` holds the attributes of the segments of a label volume: a sorted
array of segment ids (``uint64``, never passed through floating point, so ids above
2**53 stay exact) and a :class:`pandas.DataFrame` of attributes whose row ``i`` belongs to
``ids[i]``. Columns are *numeric* (integer, float and boolean dtypes; booleans count as
0/1) or *categorical* (text and category dtypes, stored as pandas categories for
display); columns that are neither are *excluded* (below). :meth:`SegmentTable.feature_matrix`
turns a selection of columns into the float matrix a projection (PCA / UMAP / t-SNE)
consumes.

Id column conventions (the same as napari's ``Labels.features``)
-----------------------------------------------------------------
napari 0.9 maps rows of ``Labels.features`` to label values in
``Labels._make_label_index``: when the table has an ``index`` column, the row whose
``index`` is ``v`` describes label ``v``; otherwise row ``i`` describes label ``i`` (so row
0 describes the background). The DataFrame's own index is ignored (napari resets it).
This module follows that, with one more explicit name in front:

1. ``label_column=`` when given;
2. else a column named ``label``;
3. else a column named ``index`` (napari's own convention);
4. else, when the DataFrame's index is *named* ``label`` (e.g. after
   ``df.set_index("label")``, or a Parquet file written that way), that index;
5. else row ``i`` is label ``i``. This is rarely what a file or a DataFrame means, so it
   warns (SegmentTableWarning), except where the caller says row numbers are the ids
   (``row_ids_ok=True``, as the napari glue does for ``layer.features``).

A row for label 0 (the background) is dropped. The id column is removed from the
attributes.

Reading attribute columns (DataFrames, CSV and Parquet alike)
-------------------------------------------------------------
Every attribute column that holds text or Python objects (object and string dtypes; not
the id column, not ``category`` columns, which are kept as they are) is read the way a
spreadsheet user means it:

* **Numbers stored as text** become a numeric column: ``" 12 "``, ``"-1.5e3"``, ``"inf"``,
  with thousands separators (``"1,234,567.5"``) or with a decimal comma (``"1,5"``,
  ``"1.234,5"``, as a ``;``-separated file from a European spreadsheet holds them).
  The style is decided per column: a value that only one style can read (``"1,5"``,
  ``"1.234,5"``, ``"1.5"`` or ``"1,234.5"``) proves it. When no value does (every
  separator is followed by exactly three digits: ``"1,234"`` is 1234 with thousands
  separators, 1.234 with a decimal comma), the decimal comma is taken for a CSV read
  with ``sep=";"`` (or ``decimal=","``), thousands separators otherwise (``decimal_comma=``
  of the constructor and :meth:`SegmentTable.from_dataframe`). Integers stay exact
  integers (nullable ``Int64`` / ``UInt64`` where cells are missing).
* **Error and missing markers** become NaN in such a column: the tokens of
  :data:`MISSING_TOKENS` (``"#DIV/0!"``, ``"#N/A"``, ``"#VALUE!"``, ``"n/a"``, ``"NA"``,
  ``"nan"``, ``"null"``, ``"None"``, ``"-"``, ``"--"``, ``"?"``, ``""`` ..., compared
  case-insensitively after stripping spaces). A SegmentTableWarning names the column and
  counts them.
* A column is converted only when *every* non-missing value is a number in one
  consistent style or such a token. To keep a column as text, give it the ``category``
  dtype (or, reading a CSV, a text ``dtype=``, e.g. ``dtype={"code": str}``). When at least half of its values are numbers but
  some are other text, it stays categorical and a SegmentTableWarning names the column,
  how many values are not numbers, and a few of them. A column of nothing but tokens or
  blanks stays as it is.
* **Excluded** (SegmentTableWarning naming them; recorded with the reason in
  :attr:`SegmentTable.excluded_columns`, absent from ``frame``): dates and times
  (datetime64 / timedelta64 / period dtypes, or such objects in any cell; convert them
  to numbers, e.g. seconds, to use them), complex numbers (dtype or any cell), and
  columns with a list, dict, set, tuple or array in any cell.

One-hot encoding is capped: ``feature_matrix(categorical="onehot")`` leaves out a
categorical column with more than :data:`MAX_ONEHOT_LEVELS` levels present among the
segments used, or whose values are mostly unique (more than half of at least
``20`` segments distinct: free text, one note per segment), with a SegmentTableWarning.
``categorical="ordinal"`` is not capped.

All numerics are plain numpy / pandas; this module never imports Qt, napari or vispy.
"""

from __future__ import annotations

import datetime
import decimal
import logging
import numbers
import os
import sys
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType, MappingProxyType
from typing import Any

import numpy as np
import pandas as pd

from .._threads import map_threads

__all__ = [
    "FeatureMatrix",
    "SegmentTable",
    "SegmentTableError",
    "SegmentTableWarning",
    "label_ids",
    "read_table",
]

logger = logging.getLogger(__name__)

_UINT64_MAX_STR = str(np.iinfo(np.uint64).max)
_FLOAT_EXACT_MAX = 2**53
STANDARDIZE = ("zscore", "robust", None)
NAN_POLICIES = ("drop", "impute")
CATEGORICAL = ("onehot", "ordinal", "exclude")
#: IQR of a normal distribution in units of its standard deviation.
_IQR_TO_STD = 1.3489795003921634
#: One-hot encoding leaves out a categorical column with more levels than this.
MAX_ONEHOT_LEVELS = 50
#: ... or one with more distinct values than half the segments, from this many segments on.
_ONEHOT_UNIQUE_MIN_ROWS = 20
#: Text that marks a missing or failed cell in a column of numbers (compared after
#: stripping spaces, case-insensitively): spreadsheet errors, pandas' own missing markers
#: and the usual blanks.
MISSING_TOKENS = frozenset(
    {
        "",
        "#div/0!",
        "#n/a",
        "#n/a n/a",
        "#na",
        "#value!",
        "#ref!",
        "#num!",
        "#name?",
        "#null!",
        "#spill!",
        "#calc!",
        "n/a",
        "na",
        "<na>",
        "nan",
        "-nan",
        "nat",
        "null",
        "none",
        "-",
        "--",
        "?",
        "1.#ind",
        "-1.#ind",
        "1.#qnan",
        "-1.#qnan",
    }
)


class SegmentTableError(ValueError):
    """Invalid segment table, id array or feature selection."""


class SegmentTableWarning(UserWarning):
    """Something in a segment table was dropped, imputed or excluded."""


def _preview(values: Any, limit: int = 10) -> str:
    """Format up to ``limit`` values, then the total count."""
    values = list(values)
    shown = ", ".join(str(v) for v in values[:limit])
    if len(values) > limit:
        shown += f", ... ({len(values)} in total)"
    return shown


def _warn(message: str) -> None:
    """Warn (SegmentTableWarning) at the first caller outside this module."""
    level = 2
    frame: FrameType | None = sys._getframe(1)
    while frame is not None and frame.f_code.co_filename == __file__:
        level, frame = level + 1, frame.f_back
    warnings.warn(message, SegmentTableWarning, stacklevel=level)


# --------------------------------------------------------------------------- ids


def _ids_from_strings(values: np.ndarray, what: str) -> np.ndarray:
    """Parse an object / string array of integers exactly into uint64."""
    s = pd.Series(values, dtype=object).map(str).str.strip()
    ok = s.str.fullmatch(r"\+?\d+(\.0*)?")
    negative = s.str.fullmatch(r"-\d+(\.0*)?") & ~s.str.fullmatch(r"-0+(\.0*)?")
    if negative.any():
        rows = np.flatnonzero(negative.to_numpy())
        raise SegmentTableError(
            f"{what} has negative ids at rows {_preview(rows)} "
            f"(values {_preview(np.asarray(values, dtype=object)[rows])}); "
            "segment ids must be non-negative integers"
        )
    bad = ~ok.to_numpy(dtype=bool)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise SegmentTableError(
            f"{what} has values that are not integers at rows {_preview(rows)} "
            f"(values {_preview(repr(v) for v in np.asarray(values, dtype=object)[rows])})"
        )
    digits = s.str.lstrip("+").str.replace(r"\.0*$", "", regex=True).str.lstrip("0")
    digits = digits.where(digits.str.len() > 0, "0")
    lengths = digits.str.len()
    too_big = (lengths > len(_UINT64_MAX_STR)) | ((lengths == len(_UINT64_MAX_STR)) & (digits > _UINT64_MAX_STR))
    if too_big.any():
        rows = np.flatnonzero(too_big.to_numpy())
        raise SegmentTableError(f"{what} has ids above 2**64 - 1 at rows {_preview(rows)}")
    return digits.to_numpy(dtype=str).astype(np.uint64)


def _to_uint64_ids(values: Any, what: str) -> np.ndarray:
    """Convert an id column / array to exact uint64, or raise SegmentTableError.

    Parameters
    ----------
    values : array-like or pandas.Series, shape (n,)
        Integer ids (any integer dtype, nullable integers, integral floats up to 2**53,
        or strings / Python ints).
    what : str
        Name used in error messages (e.g. ``"label column 'label'"``).

    Returns
    -------
    numpy.ndarray, shape (n,), uint64
    """
    series = values if isinstance(values, pd.Series) else pd.Series(np.asarray(values))
    dtype = series.dtype
    if pd.api.types.is_bool_dtype(dtype):
        raise SegmentTableError(f"{what} is boolean; segment ids must be integers")
    if pd.api.types.is_integer_dtype(dtype):
        if isinstance(dtype, pd.api.extensions.ExtensionDtype):
            missing = series.isna().to_numpy()
            if missing.any():
                rows = np.flatnonzero(missing)
                raise SegmentTableError(f"{what} has missing ids at rows {_preview(rows)}")
            arr = series.to_numpy(dtype=dtype.numpy_dtype)  # type: ignore[attr-defined]  # nullable integer dtypes
        else:
            arr = series.to_numpy()
        if arr.dtype.kind == "i":
            neg = arr < 0
            if neg.any():
                rows = np.flatnonzero(neg)
                raise SegmentTableError(
                    f"{what} has negative ids at rows {_preview(rows)} "
                    f"(values {_preview(arr[rows])}); segment ids must be non-negative"
                )
        return arr.astype(np.uint64)
    if pd.api.types.is_float_dtype(dtype):
        arr = series.to_numpy(dtype=np.float64, na_value=np.nan)
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(arr) | (arr != np.round(arr))
        if bad.any():
            rows = np.flatnonzero(bad)
            raise SegmentTableError(
                f"{what} has values that are not integers (missing, NaN, inf or "
                f"fractional) at rows {_preview(rows)} (values {_preview(arr[rows])})"
            )
        neg = arr < 0
        if neg.any():
            rows = np.flatnonzero(neg)
            raise SegmentTableError(
                f"{what} has negative ids at rows {_preview(rows)} "
                f"(values {_preview(arr[rows])}); segment ids must be non-negative"
            )
        big = arr > _FLOAT_EXACT_MAX
        if big.any():
            rows = np.flatnonzero(big)
            raise SegmentTableError(
                f"{what} is floating point and has ids above 2**53 at rows "
                f"{_preview(rows)}, which floats cannot represent exactly; "
                "store or read the ids as integers or strings"
            )
        return arr.astype(np.uint64)
    if (
        pd.api.types.is_object_dtype(dtype)
        or pd.api.types.is_string_dtype(dtype)
        or isinstance(dtype, pd.CategoricalDtype)
    ):
        return _ids_from_strings(series.to_numpy(dtype=object), what)
    raise SegmentTableError(f"{what} has dtype {dtype}; segment ids must be integers")


def _volume_array(labels: Any, name: str) -> Any:
    """Validate a label volume / id array; returns a numpy array (or a dask array)."""
    if hasattr(labels, "__dask_graph__") and hasattr(labels, "dtype"):
        arr = labels
    else:
        try:
            arr = np.asarray(labels)
        except Exception as exc:
            raise SegmentTableError(f"{name} is not an array: {exc}") from exc
    kind = np.dtype(arr.dtype).kind
    if kind not in "iu":
        raise SegmentTableError(f"{name} must have an integer dtype (label ids), got {arr.dtype}")
    return arr


def label_ids(labels: np.ndarray) -> np.ndarray:
    """Unique non-zero segment ids of a label volume (or of an id array).

    Parameters
    ----------
    labels : numpy.ndarray (or dask array), any shape, integer dtype
        Label volume (0 = background) or a 1D array of ids (duplicates and 0 allowed).

    Returns
    -------
    numpy.ndarray, shape (n,), uint64
        Sorted ascending, exact for every id up to 2**64 - 1.

    Raises
    ------
    SegmentTableError
        If ``labels`` is not integer or holds negative values.

    Examples
    --------
    >>> vol = np.array([[0, 7, 7], [2**63, 0, 3]], dtype=np.uint64)
    >>> label_ids(vol).tolist()  # 2**63 stays exact (never passed through float64)
    [3, 7, 9223372036854775808]
    >>> label_ids([5, 0, 5, 2]).tolist()  # an id array: duplicates and 0 dropped
    [2, 5]
    """
    return _label_ids(labels, "labels")


def _warn_row_number_ids(df: pd.DataFrame, what: str) -> None:
    """A table without an id column falls back to "row i is label i": say so (it is rarely meant).

    ``what`` names the table in the message: a file's path (repr) or ``"the DataFrame"``.
    """
    columns = [str(c) for c in df.columns]
    _warn(
        f"{what} has no 'label' or 'index' column (columns: {_preview(columns)}); "
        "row i is taken as segment id i. Pass label_column= to name the id column"
    )


def _label_ids(labels: Any, name: str) -> np.ndarray:
    arr = _volume_array(labels, name)
    if hasattr(arr, "__dask_graph__"):
        import dask.array as da

        uniq = np.asarray(da.unique(arr.ravel()).compute())
    else:
        if arr.size == 0:
            return np.zeros(0, dtype=np.uint64)
        if not arr.dtype.isnative:  # pandas' hash tables read native byte order only
            arr = arr.astype(arr.dtype.newbyteorder("="))
        # hash-based, linear time; exact for uint64 (no float anywhere)
        uniq = np.asarray(pd.unique(np.ravel(arr, order="K")))
    if uniq.dtype.kind == "i" and uniq.size and uniq.min() < 0:
        neg = np.sort(uniq[uniq < 0])
        raise SegmentTableError(
            f"{name} holds negative values ({_preview(neg)}); segment ids must be non-negative (0 = background)"
        )
    uniq = np.sort(uniq.astype(np.uint64))
    if uniq.size and uniq[0] == 0:
        uniq = uniq[1:]
    return uniq


# ------------------------------------------------------------------------ columns


def _is_numeric_dtype(dtype: Any) -> bool:
    """Numeric attribute: integer, float or boolean (numpy or pandas nullable)."""
    return bool(
        pd.api.types.is_bool_dtype(dtype)
        or (pd.api.types.is_numeric_dtype(dtype) and not pd.api.types.is_complex_dtype(dtype))
    ) and not isinstance(dtype, pd.CategoricalDtype)


def _series_as_float(series: pd.Series) -> np.ndarray:
    """A numeric column as float64 (n,), NaN where missing."""
    return series.to_numpy(dtype=np.float64, na_value=np.nan, copy=True)


def _take_with_missing(series: pd.Series, pos: np.ndarray, found: np.ndarray) -> pd.Series:
    """Rows ``pos`` of ``series``; rows where ``found`` is False become missing.

    Integer and boolean numpy columns become pandas nullable dtypes so their values stay
    exact (no round trip through float).
    """
    out = series.iloc[pos].reset_index(drop=True)
    if found.all():
        return out
    dtype = out.dtype
    if not isinstance(dtype, pd.api.extensions.ExtensionDtype):
        if dtype.kind == "u":
            out = out.astype(pd.UInt64Dtype())
        elif dtype.kind == "i":
            out = out.astype(pd.Int64Dtype())
        elif dtype.kind == "b":
            out = out.astype(pd.BooleanDtype())
    return out.mask(~found)


# ------------------------------------------------------------------ text columns

_EXPONENT = r"(?:[eE][+-]?[0-9]+)?"
#: decimal point, optional comma thousands separators ("1,234,567.5")
_DOT_NUMBER = rf"[+-]?(?:(?:[0-9]+|[1-9][0-9]{{0,2}}(?:,[0-9]{{3}})+)(?:\.[0-9]*)?|\.[0-9]+){_EXPONENT}"
#: decimal comma, optional dot thousands separators ("1.234,5")
_COMMA_NUMBER = rf"[+-]?(?:(?:[0-9]+|[1-9][0-9]{{0,2}}(?:\.[0-9]{{3}})+)(?:,[0-9]+)?|,[0-9]+){_EXPONENT}"
_INFINITY = r"[+-]?(?:inf|infinity)"
_INTEGER = r"[+-]?[0-9]+"

#: reasons recorded in SegmentTable.excluded_columns
_EXCLUDED_DATETIME = "dates or times: convert them to numbers, e.g. seconds, to use them"
_EXCLUDED_COMPLEX = "complex numbers: use their real part, imaginary part or magnitude as columns"
_EXCLUDED_CONTAINER = "lists, dicts, sets, tuples or arrays in its cells: one value per cell is needed"
_CONTAINER_TYPES = (list, tuple, dict, set, frozenset, np.ndarray, pd.Series, pd.DataFrame, pd.Index)
_DATETIME_TYPES = (datetime.date, datetime.time, datetime.timedelta, np.datetime64, np.timedelta64, pd.Period)
_COMPLEX_TYPES = (complex, np.complexfloating)


def _is_text_dtype(dtype: Any) -> bool:
    """Whether a ``dtype=`` given to :func:`pandas.read_csv` asks for text."""
    if dtype is None:
        return False
    if dtype in (str, object, "str", "string", "object", "O"):
        return True
    try:
        dt = pd.api.types.pandas_dtype(dtype)
    except TypeError:
        return False
    return bool(pd.api.types.is_string_dtype(dt) and not isinstance(dt, pd.CategoricalDtype))


def _excluded_by_dtype(dtype: Any) -> str | None:
    """Why a column of this dtype cannot be an attribute (None: it can)."""
    if pd.api.types.is_complex_dtype(dtype):
        return _EXCLUDED_COMPLEX
    if (
        pd.api.types.is_datetime64_any_dtype(dtype)
        or pd.api.types.is_timedelta64_dtype(dtype)
        or isinstance(dtype, pd.PeriodDtype)
    ):
        return _EXCLUDED_DATETIME
    return None


def _read_text_column(series: pd.Series, name: str, decimal_comma: bool) -> tuple[str, Any]:
    """Read an object / string column as the user means it (module docstring).

    Parameters
    ----------
    series : pandas.Series, shape (n,)
        Object, string (or other non-numeric, non-category) dtype. Not modified.
    name : str
        Column name for messages.
    decimal_comma : bool
        How a column is read when none of its values proves the style (``"1,234"``):
        True: decimal comma (1.234); False: thousands separator (1234).

    Returns
    -------
    ("numeric", pandas.Series) or ("categorical", None) or ("excluded", reason)
        The numeric series has a RangeIndex of length n: int64 / uint64 when every value
        is an integer (``Int64`` / ``UInt64`` when some are missing), else float64 with NaN.
    """
    n = len(series)
    objects: np.ndarray | None = None  # the cells as objects, where they are not all text
    if pd.api.types.is_string_dtype(series.dtype) and not pd.api.types.is_object_dtype(series.dtype):
        # a string dtype ("str", "string", pyarrow strings): every present cell is text
        codes, uniq = pd.factorize(series)  # -1 where missing
        is_num = is_other = np.zeros(n, dtype=bool)
        integral_objects = True
    else:
        values = series.to_numpy(dtype=object)
        missing = np.asarray(pd.isna(values), dtype=bool)
        inferred = pd.api.types.infer_dtype(values, skipna=True)
        if inferred == "empty":
            return "categorical", None
        if inferred == "string":
            is_str = ~missing
            is_num = is_other = np.zeros(n, dtype=bool)
            integral_objects = True
        else:
            # one check per distinct type, then per-cell masks (no Python loop over rows)
            types = pd.Series(values, dtype=object).map(type)
            present = pd.unique(types.to_numpy(dtype=object)[~missing])
            if any(issubclass(t, _CONTAINER_TYPES) for t in present):
                return "excluded", _EXCLUDED_CONTAINER
            if any(issubclass(t, _COMPLEX_TYPES) for t in present):
                return "excluded", _EXCLUDED_COMPLEX
            if any(issubclass(t, _DATETIME_TYPES) for t in present):
                return "excluded", _EXCLUDED_DATETIME
            str_types = [t for t in present if issubclass(t, str)]
            num_types = [
                t
                for t in present
                if issubclass(t, (numbers.Real, decimal.Decimal)) and not issubclass(t, (bool, np.bool_))
            ]
            is_str = ~missing & types.isin(str_types).to_numpy(dtype=bool)
            is_num = ~missing & types.isin(num_types).to_numpy(dtype=bool)
            is_other = ~missing & ~is_str & ~is_num  # booleans, bytes, other objects
            integral_objects = all(issubclass(t, numbers.Integral) for t in num_types)
            objects = values
        codes = np.full(n, -1, dtype=np.intp)
        str_codes, uniq = pd.factorize(values[is_str])
        codes[is_str] = str_codes
    is_str = codes >= 0

    # the distinct strings once (a categorical column has few), then back to the cells
    text = pd.Series(np.asarray(uniq, dtype=object), dtype=object).str.strip()
    token_u = text.str.casefold().isin(MISSING_TOKENS).to_numpy(dtype=bool)
    inf_u = text.str.fullmatch(_INFINITY, case=False).to_numpy(dtype=bool)
    dot_u = text.str.fullmatch(_DOT_NUMBER).to_numpy(dtype=bool) | inf_u
    comma_u = text.str.fullmatch(_COMMA_NUMBER).to_numpy(dtype=bool) | inf_u
    str_codes = codes[is_str]
    token = np.zeros(n, dtype=bool)
    token[is_str] = token_u[str_codes]
    dot = np.zeros(n, dtype=bool)
    dot[is_str] = (dot_u & ~token_u)[str_codes]
    comma = np.zeros(n, dtype=bool)
    comma[is_str] = (comma_u & ~token_u)[str_codes]
    n_objects = int(is_num.sum())
    if not (dot.any() or comma.any() or n_objects):
        return "categorical", None  # text, tokens or blanks only: no number to read

    proves_dot, proves_comma = bool((dot & ~comma).any()), bool((comma & ~dot).any())
    if proves_dot != proves_comma:
        use_comma = proves_comma
    elif proves_dot:  # both styles occur: the one that reads more values (a tie: the hint)
        n_dot, n_comma = int(dot.sum()), int(comma.sum())
        use_comma = n_comma > n_dot or (n_comma == n_dot and decimal_comma)
    else:
        use_comma = decimal_comma
    number = comma if use_comma else dot
    style = "a decimal comma" if use_comma else "a decimal point"
    bad = is_str & ~number & ~token
    n_numbers = int(number.sum()) + n_objects
    n_bad = int(bad.sum()) + int(is_other.sum())
    if n_bad:
        if n_numbers >= 0.5 * (n_numbers + n_bad):
            examples = list(np.asarray(uniq, dtype=object)[np.unique(codes[bad])])
            if objects is not None:
                examples += list(pd.unique(objects[is_other]))
            mixed = f" (the others are numbers with {style})" if (proves_dot and proves_comma) else ""
            _warn(
                f"column {name!r} looks numeric but stays categorical: {n_bad} of its "
                f"{n_numbers + n_bad} values are not numbers{mixed}: {_preview((repr(v) for v in examples), 5)}"
            )
        return "categorical", None

    # every non-missing value is a number in one style, or a token
    num_u = (comma_u if use_comma else dot_u) & ~token_u
    num_text = text[num_u]
    if use_comma:
        normal = num_text.str.replace(".", "", regex=False).str.replace(",", ".", regex=False)
    else:
        normal = num_text.str.replace(",", "", regex=False)
    normal_u = np.empty(len(text), dtype=object)
    normal_u[np.flatnonzero(num_u)] = normal.to_numpy(dtype=object)
    str_pos, obj_pos = np.flatnonzero(number), np.flatnonzero(is_num)
    pos = np.concatenate([str_pos, obj_pos])
    from_objects = objects[obj_pos] if objects is not None else np.zeros(0, dtype=object)
    parts = pd.Series(np.concatenate([normal_u[codes[str_pos]], from_objects]), dtype=object)
    out: pd.Series | None = None
    if integral_objects and bool(normal.str.fullmatch(_INTEGER).all()):
        ints = pd.to_numeric(parts) if len(parts) else pd.Series([], dtype=np.int64)
        dtype = ints.dtype
        if isinstance(dtype, np.dtype) and dtype.kind in "iu":
            arr = np.zeros(n, dtype=dtype)
            arr[pos] = ints.to_numpy()
            out = pd.Series(arr)
            if pos.size < n:
                found = np.zeros(n, dtype=bool)
                found[pos] = True
                nullable = pd.UInt64Dtype() if dtype.kind == "u" else pd.Int64Dtype()
                out = out.astype(nullable).mask(~found)
    if out is None:
        arr = np.full(n, np.nan)
        arr[pos] = parts.astype(np.float64).to_numpy()
        out = pd.Series(arr)
    n_tokens = int(token.sum())
    if n_tokens:
        tokens = np.asarray(uniq, dtype=object)[np.unique(codes[token])]
        _warn(
            f"column {name!r}: {n_tokens} value(s) marking a missing or failed cell became NaN "
            f"({_preview((repr(v) for v in tokens), 5)}); the other values are read as numbers"
        )
    if number.any():
        logger.info("column %r: numbers stored as text, read with %s", name, style)
    return "numeric", out


# -------------------------------------------------------------------------- table


@dataclass(frozen=True)
class FeatureMatrix:
    """Encoded, standardised attributes ready for a projection.

    Attributes
    ----------
    X : numpy.ndarray, shape (m, p), float64
        One row per surviving segment, one column per encoded feature; all finite.
    ids : numpy.ndarray, shape (m,), uint64
        Segment id of each row.
    rows : numpy.ndarray, shape (m,), int64
        Index of each row into the table's rows (``table.ids[rows] == ids``).
    names : list of str, length p
        Feature names after encoding (``"tissue=root"`` for one-hot columns).
    """

    X: np.ndarray
    ids: np.ndarray
    rows: np.ndarray
    names: list[str]


class SegmentTable:
    """Attributes of labelled segments: one row per segment id.

    Parameters
    ----------
    ids : array-like, shape (n,)
        Segment ids: non-negative integers, unique, none equal to 0. Converted exactly
        to uint64; rows are sorted by id.
    frame : pandas.DataFrame, shape (n, k)
        Attributes; row ``i`` belongs to ``ids[i]`` (before sorting). Copied.
    has_attributes : array-like of bool, shape (n,), optional
        False for segments present in a volume but absent from the source table.
        Default: all True.
    decimal_comma : bool
        How a column of numbers stored as text is read when none of its values proves
        the style (``"1,234"``): True: decimal comma (1.234), False (default): thousands
        separator (1234). See the module docstring.

    Attributes
    ----------
    ids : numpy.ndarray, shape (n,), uint64
        Unique, ascending, no 0. Read-only.
    frame : pandas.DataFrame, shape (n, k)
        Attributes only (no id column), RangeIndex, row ``i`` <-> ``ids[i]``. The table's
        own copy: treat it as read-only.
    has_attributes : numpy.ndarray, shape (n,), bool
        Read-only.
    numeric_columns : list of str
        Integer, float and boolean columns (booleans count as 0/1), and text columns
        that hold numbers (module docstring).
    categorical_columns : list of str
        Other text, object and category columns, stored as pandas ``category`` dtype.
    excluded_columns : Mapping[str, str]
        Columns of the source frame that were left out, with the reason: dates and times,
        complex numbers, lists / dicts / sets / tuples / arrays in cells (a
        SegmentTableWarning names them). Read-only; in neither list above and not in
        ``frame``.

    Notes
    -----
    Build tables with :meth:`from_dataframe`, :meth:`from_csv`, :meth:`from_parquet` or
    :func:`read_table`; the constructor is for already separated ids and attributes.

    Examples
    --------
    >>> import pandas as pd
    >>> df = pd.DataFrame(
    ...     {"label": [30, 0, 2**60 + 1, 4], "size": [3.0, 9.0, 1.0, 2.0], "kind": ["a", "x", "b", "a"]}
    ... )
    >>> table = SegmentTable.from_dataframe(df)  # the row of label 0 (background) is dropped
    >>> table
    SegmentTable(3 segments; numeric=['size'], categorical=['kind'])
    >>> table.ids.tolist()  # sorted, exact uint64
    [4, 30, 1152921504606846977]
    >>> table.column("size").tolist()  # rows follow the ids
    [2.0, 3.0, 1.0]
    >>> table.to_features().columns.tolist()  # napari's Labels.features convention
    ['index', 'size', 'kind']
    >>> SegmentTable([3, 3])
    Traceback (most recent call last):
    ...
    napari_volume_puzzle.data.table.SegmentTableError: duplicate segment ids (1): 3; each segment must have exactly one row
    """

    ids: np.ndarray
    frame: pd.DataFrame
    has_attributes: np.ndarray
    numeric_columns: list[str]
    categorical_columns: list[str]
    excluded_columns: Mapping[str, str]

    def __init__(
        self,
        ids: Any,
        frame: pd.DataFrame | None = None,
        has_attributes: Any = None,
        *,
        decimal_comma: bool = False,
    ) -> None:
        ids_u = _to_uint64_ids(ids, "ids")
        n = ids_u.shape[0]
        if frame is None:
            frame = pd.DataFrame(index=pd.RangeIndex(n))
        if not isinstance(frame, pd.DataFrame):
            raise SegmentTableError(f"frame must be a pandas DataFrame, got {type(frame).__name__}")
        if len(frame) != n:
            raise SegmentTableError(f"frame has {len(frame)} rows but ids has {n} entries")
        if has_attributes is None:
            has = np.ones(n, dtype=bool)
        else:
            has = np.asarray(has_attributes)
            if has.shape != (n,) or has.dtype != bool:
                raise SegmentTableError(
                    f"has_attributes must be a boolean array of shape ({n},), got {has.dtype} {has.shape}"
                )
        if (ids_u == 0).any():
            raise SegmentTableError("ids contains 0, the background; drop that row or use from_dataframe")
        order = np.argsort(ids_u, kind="stable")
        sorted_ids = ids_u[order]
        dup_mask = sorted_ids[1:] == sorted_ids[:-1]
        if dup_mask.any():
            dups = np.unique(sorted_ids[1:][dup_mask])
            raise SegmentTableError(
                f"duplicate segment ids ({dups.size}): {_preview(dups)}; each segment must have exactly one row"
            )
        names = [str(c) for c in frame.columns]
        name_counts = pd.Series(names, dtype=object).value_counts()
        if (name_counts > 1).any():
            dup_cols = sorted(name_counts.index[name_counts > 1])
            raise SegmentTableError(f"duplicate column names: {_preview(dup_cols)}")
        out = frame.iloc[order].reset_index(drop=True).copy(deep=True)
        out.columns = names
        numeric: list[str] = []
        categorical: list[str] = []
        excluded: dict[str, str] = {}
        for name in names:
            dtype = out[name].dtype
            if _is_numeric_dtype(dtype):
                numeric.append(name)
                continue
            reason = _excluded_by_dtype(dtype)
            if reason is not None:
                excluded[name] = reason
                continue
            if isinstance(dtype, pd.CategoricalDtype):
                categorical.append(name)
                continue
            kind, result = _read_text_column(out[name], name, decimal_comma)
            if kind == "numeric":
                numeric.append(name)
                out[name] = result
            elif kind == "excluded":
                excluded[name] = result
            else:
                categorical.append(name)
                out[name] = out[name].astype("category")
        if excluded:
            out = out.drop(columns=list(excluded))
            by_reason: dict[str, list[str]] = {}
            for c, why in excluded.items():
                by_reason.setdefault(why, []).append(repr(c))
            _warn(
                "columns excluded (not usable as segment attributes): "
                + "; ".join(f"{_preview(cols)} ({why})" for why, cols in by_reason.items())
            )
        self._set(sorted_ids, out, has[order].copy(), numeric, categorical, excluded)

    def _set(
        self,
        ids: np.ndarray,
        frame: pd.DataFrame,
        has: np.ndarray,
        numeric: list[str],
        categorical: list[str],
        excluded: Mapping[str, str],
    ) -> None:
        ids = np.ascontiguousarray(ids, dtype=np.uint64)
        ids.setflags(write=False)
        has = np.ascontiguousarray(has, dtype=bool)
        has.setflags(write=False)
        self.ids = ids
        self.frame = frame
        self.has_attributes = has
        self.numeric_columns = numeric
        self.categorical_columns = categorical
        self.excluded_columns = MappingProxyType(dict(excluded))

    @classmethod
    def _from_parts(
        cls,
        ids: np.ndarray,
        frame: pd.DataFrame,
        has: np.ndarray,
        numeric: list[str],
        categorical: list[str],
        excluded: Mapping[str, str],
    ) -> SegmentTable:
        obj = cls.__new__(cls)
        obj._set(ids, frame, has, list(numeric), list(categorical), excluded)
        return obj

    # ---------------------------------------------------------------- constructors

    @classmethod
    def from_dataframe(
        cls,
        df: pd.DataFrame,
        *,
        label_column: str | None = None,
        row_ids_ok: bool = False,
        decimal_comma: bool = False,
    ) -> SegmentTable:
        """Build a table from a DataFrame (e.g. napari's ``layer.features``).

        Parameters
        ----------
        df : pandas.DataFrame (or a dict of columns)
            One row per segment. Not modified.
        label_column : str, optional
            Column holding the segment ids. Default: ``label``, else ``index``, else an
            index named ``label``, else row ``i`` = label ``i`` (module docstring).
        row_ids_ok : bool
            When the ids fall back to row numbers (no id column), that is meant: no
            warning. napari's ``Labels.features`` follow that convention (row ``i``
            describes label ``i``), so the napari widget passes True for them. Default
            False: a SegmentTableWarning says that row numbers are taken as ids, as for a
            file.
        decimal_comma : bool
            How ambiguous numbers stored as text (``"1,234"``) are read; see
            :class:`SegmentTable`. Default False: thousands separators.

        Returns
        -------
        SegmentTable
            Rows sorted by id; a row for label 0 (background) is dropped. Text columns
            holding numbers become numeric, some columns are excluded (module docstring).

        Raises
        ------
        SegmentTableError
            Unknown ``label_column``, negative / non-integer / duplicate ids.

        Examples
        --------
        >>> import warnings
        >>> import pandas as pd
        >>> df = pd.DataFrame({"label": [1, 2, 3], "area": ["1,234.5", " 7 ", "#DIV/0!"]})
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always", SegmentTableWarning)
        ...     table = SegmentTable.from_dataframe(df)
        >>> table.column("area").tolist()
        [1234.5, 7.0, nan]
        >>> print(caught[0].message)
        column 'area': 1 value(s) marking a missing or failed cell became NaN ('#DIV/0!'); the other values are read as numbers
        """
        return cls._from_frame(df, label_column, "the DataFrame", row_ids_ok=row_ids_ok, decimal_comma=decimal_comma)

    @classmethod
    def _from_frame(
        cls,
        df: pd.DataFrame,
        label_column: str | None,
        what: str,
        *,
        row_ids_ok: bool,
        decimal_comma: bool,
    ) -> SegmentTable:
        """:meth:`from_dataframe`; ``what`` names the source in the row-number warning."""
        if isinstance(df, dict):
            df = pd.DataFrame(df)
        if not isinstance(df, pd.DataFrame):
            raise SegmentTableError(f"df must be a pandas DataFrame, got {type(df).__name__}")
        columns = [str(c) for c in df.columns]
        if label_column is not None:
            if label_column not in columns:
                raise SegmentTableError(
                    f"label_column {label_column!r} is not a column of the table; available columns: {columns}"
                )
            id_col: str | None = label_column
        elif "label" in columns:
            id_col = "label"
        elif "index" in columns:
            id_col = "index"
        else:
            id_col = None
        if id_col is not None:
            pos = columns.index(id_col)
            ids = _to_uint64_ids(df.iloc[:, pos], f"label column {id_col!r}")
            attrs = df.drop(columns=df.columns[pos])
            source = f"column {id_col!r}"
        elif df.index.name == "label":
            ids = _to_uint64_ids(pd.Series(df.index.to_numpy(), dtype=df.index.dtype), "index 'label'")
            attrs = df
            source = "the DataFrame index 'label'"
        else:
            ids = np.arange(len(df), dtype=np.uint64)
            attrs = df
            source = "row number (napari's convention: row i is label i)"
            if not row_ids_ok:
                _warn_row_number_ids(df, what)
        logger.debug("segment ids taken from %s", source)
        attrs = attrs.reset_index(drop=True)
        keep = ids != 0
        if not keep.all():
            logger.info("dropped %d row(s) for label 0 (background)", int((~keep).sum()))
            ids = ids[keep]
            attrs = attrs.iloc[np.flatnonzero(keep)].reset_index(drop=True)
        return cls(ids, attrs, decimal_comma=decimal_comma)

    @classmethod
    def from_csv(cls, path: str | os.PathLike, *, label_column: str | None = None, **kw: Any) -> SegmentTable:
        """Read a CSV file; the id column is parsed as text, then exactly as integers.

        Parameters
        ----------
        path : str or os.PathLike
        label_column : str, optional
            See :meth:`from_dataframe`.
        **kw
            Passed to :func:`pandas.read_csv` (e.g. ``sep="\\t"``; default ``sep=","``).

        Raises
        ------
        SegmentTableError
            Besides the id problems of :meth:`from_dataframe`: a file that is empty, not
            text in ``encoding`` (default UTF-8), not parseable as CSV, or whose header
            is one column holding another separator (``label;size`` read with the
            default comma: pass ``sep=";"``). The message names the file.

        Notes
        -----
        An unnamed first column (the index ``DataFrame.to_csv()`` writes by default) is
        ignored, as napari ignores a DataFrame's index. Repeated column names in the
        header are made unique by pandas (``a``, ``a.1``). A file without an id column
        warns that row ``i`` is taken as segment id ``i``. Text columns are read as the
        module docstring says; with ``sep=";"`` (or ``decimal=","``) an ambiguous column
        (``"1,234"``) is read with a decimal comma, otherwise with thousands separators.
        A column given a text dtype (``dtype={"code": str}``) stays text (categorical).

        Examples
        --------
        >>> import os, tempfile
        >>> import pandas as pd
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     path = os.path.join(tmp, "segments.csv")
        ...     pd.DataFrame({"label": [2**53 + 1, 5], "size": [1.5, 2.5]}).to_csv(path, index=False)
        ...     table = SegmentTable.from_csv(path)
        >>> table.ids.tolist()  # 2**53 + 1 would become 2**53 through float64
        [5, 9007199254740993]
        >>> table.column("size").tolist()
        [2.5, 1.5]

        A ``;``-separated file from a European spreadsheet (decimal commas):

        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     path = os.path.join(tmp, "segments.csv")
        ...     with open(path, "w") as f:
        ...         _ = f.write("label;size;mass\\n1;1,5;1.234\\n2;2,25;2,5\\n")
        ...     table = SegmentTable.from_csv(path, sep=";")
        >>> table.column("size").tolist(), table.column("mass").tolist()
        ([1.5, 2.25], [1234.0, 2.5])
        """
        return cls._read_csv(path, label_column, kw, default_sep=",")

    @classmethod
    def _read_csv(
        cls, path: str | os.PathLike, label_column: str | None, kw: dict[str, Any], default_sep: str
    ) -> SegmentTable:
        """:meth:`from_csv` with ``default_sep`` where ``kw`` names no separator."""
        kw = dict(kw)
        sep_given = "sep" in kw or "delimiter" in kw
        if not sep_given:
            kw["sep"] = default_sep
        try:
            return cls._from_csv(path, label_column, kw, sep_given)
        except UnicodeDecodeError as exc:
            encoding = kw.get("encoding") or "UTF-8"
            raise SegmentTableError(
                f"{os.fspath(path)!r} is not {encoding} text ({exc.reason} at byte {exc.start}); "
                "pass encoding= (e.g. 'latin-1')"
            ) from None
        except pd.errors.EmptyDataError:
            raise SegmentTableError(f"{os.fspath(path)!r} is empty: no header line with column names") from None
        except pd.errors.ParserError as exc:
            raise SegmentTableError(f"{os.fspath(path)!r} is not a readable CSV table: {exc}") from None

    @classmethod
    def _from_csv(
        cls, path: str | os.PathLike, label_column: str | None, kw: dict[str, Any], sep_given: bool
    ) -> SegmentTable:
        header_kw = {k: v for k, v in kw.items() if k not in ("dtype", "nrows")}
        header = pd.read_csv(path, nrows=0, **header_kw)
        columns = [str(c) for c in header.columns]
        sep = kw.get("sep", kw.get("delimiter"))
        if not sep_given and len(columns) == 1:
            # "label;size" read with the default comma: one column, which is never meant
            found = [c for c in (";", "\t", "|", ",") if c != sep and c in columns[0]]
            if found:
                other = max(found, key=columns[0].count)
                raise SegmentTableError(
                    f"{os.fspath(path)!r}: the header {columns[0]!r} reads as a single column "
                    f"with the separator {sep!r}, but it contains {other!r}; the file is "
                    f"probably {other!r}-separated: pass sep={other!r}"
                )
        if label_column is not None:
            id_col: str | None = label_column
        else:
            id_col = next((c for c in ("label", "index") if c in columns), None)
        kw = dict(kw)
        dtype = kw.pop("dtype", None)
        # columns the caller asked to read as text stay text (e.g. codes such as "007")
        if isinstance(dtype, dict):
            as_text = [str(c) for c, t in dtype.items() if _is_text_dtype(t) and str(c) != id_col]
        else:
            as_text = [c for c in columns if c != id_col] if _is_text_dtype(dtype) else []
        if id_col is not None and id_col in columns:
            if dtype is None:
                dtype = {}
            elif not isinstance(dtype, dict):
                dtype = dict.fromkeys(columns, dtype)
            else:
                dtype = dict(dtype)
            dtype[id_col] = str  # exact: never parsed as float
        df = pd.read_csv(path, dtype=dtype, **kw)
        if (
            "index_col" not in kw
            and len(df.columns)
            and str(df.columns[0]) == "Unnamed: 0"
            and label_column != "Unnamed: 0"
        ):
            # a DataFrame index written by ``to_csv()`` (empty header): not an attribute
            logger.info("ignoring the unnamed first column of %s (a written index)", path)
            df = df.drop(columns=df.columns[0])
        for c in as_text:
            if c in df.columns:
                df[c] = df[c].astype("category")  # category columns are kept as they are
        decimal_comma = sep == ";" or kw.get("decimal") == ","
        return cls._from_frame(df, label_column, repr(os.fspath(path)), row_ids_ok=False, decimal_comma=decimal_comma)

    @classmethod
    def from_parquet(cls, path: str | os.PathLike, *, label_column: str | None = None, **kw: Any) -> SegmentTable:
        """Read a Parquet file (uint64 ids stay exact).

        Parameters
        ----------
        path : str or os.PathLike
        label_column : str, optional
            See :meth:`from_dataframe`.
        **kw
            Passed to :func:`pandas.read_parquet`.

        Notes
        -----
        Columns are read as for :meth:`from_dataframe` (text holding numbers becomes
        numeric; dates, complex numbers and list cells are excluded). A file without an
        id column warns that row ``i`` is taken as segment id ``i``.
        """
        df = pd.read_parquet(path, **kw)
        return cls._from_frame(df, label_column, repr(os.fspath(path)), row_ids_ok=False, decimal_comma=False)

    # ------------------------------------------------------------------- accessors

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def __repr__(self) -> str:
        missing = int((~self.has_attributes).sum())
        extra = f", {missing} without attributes" if missing else ""
        excluded = f", excluded={list(self.excluded_columns)}" if self.excluded_columns else ""
        return (
            f"SegmentTable({len(self)} segments{extra}; numeric={self.numeric_columns}, "
            f"categorical={self.categorical_columns}{excluded})"
        )

    @property
    def columns(self) -> list[str]:
        """All attribute column names, in table order."""
        return [str(c) for c in self.frame.columns]

    @property
    def units(self) -> dict[str, str]:
        """The unit of each column that has one (from the source frame's ``attrs["units"]``,
        as :func:`~napari_volume_puzzle.data.measure.measure_segments` records them)."""
        units = self.frame.attrs.get("units", {})
        if not isinstance(units, dict):
            return {}
        return {str(k): str(u) for k, u in units.items() if k in self.frame.columns and str(u)}

    def _check_column(self, name: Any, argument: str) -> str:
        if not isinstance(name, str) or name not in self.frame.columns:
            raise SegmentTableError(f"{argument}: unknown column {name!r}; available columns: {self.columns}")
        return name

    def column(self, name: str) -> np.ndarray:
        """A numeric column as float64.

        Parameters
        ----------
        name : str

        Returns
        -------
        numpy.ndarray, shape (n,), float64
            NaN where missing (and for segments without attributes); booleans as 0/1.
            Integers above 2**53 are rounded (float64).

        Raises
        ------
        SegmentTableError
            Unknown or categorical column.
        """
        self._check_column(name, "name")
        if name not in self.numeric_columns:
            raise SegmentTableError(
                f"column {name!r} is categorical, not numeric; numeric columns: {self.numeric_columns}"
            )
        return _series_as_float(self.frame[name])

    def to_dataframe(self, label_column: str = "label") -> pd.DataFrame:
        """The table as a new DataFrame: the id column (uint64) first, then attributes.

        Parameters
        ----------
        label_column : str
            Name of the id column.
        """
        if label_column in self.frame.columns:
            raise SegmentTableError(
                f"label_column {label_column!r} clashes with an attribute column of the "
                "same name; pass another label_column"
            )
        out = self.frame.copy(deep=True)
        out.insert(0, label_column, self.ids.copy())
        return out

    def to_features(self) -> pd.DataFrame:
        """The table in napari's ``Labels.features`` convention (``index`` column first).

        napari 0.9 looks label ``v`` up as the row whose ``index`` equals ``v``.
        """
        return self.to_dataframe(label_column="index")

    # --------------------------------------------------------------------- align

    def align(self, labels_or_ids: np.ndarray) -> SegmentTable:
        """Rows for exactly the segment ids present in a volume (or an id array).

        Parameters
        ----------
        labels_or_ids : numpy.ndarray, any shape, integer dtype
            A label volume (0 = background) or an array of ids; its unique non-zero
            values are the segments of the result.

        Returns
        -------
        SegmentTable
            ``ids == label_ids(labels_or_ids)``. Table rows for ids not in the volume are
            dropped (SegmentTableWarning naming them). Ids in the volume but not in the
            table get rows with missing attributes and ``has_attributes`` False
            (SegmentTableWarning naming them).

        Examples
        --------
        >>> import warnings
        >>> import pandas as pd
        >>> table = SegmentTable([4, 30], pd.DataFrame({"size": [2.0, 3.0]}))
        >>> vol = np.zeros((2, 4, 4), np.uint16)
        >>> vol[0, :2, :2] = 4
        >>> vol[1, 2:, 2:] = 7
        >>> with warnings.catch_warnings():
        ...     warnings.simplefilter("ignore", SegmentTableWarning)  # it names 30 (dropped) and 7 (no row)
        ...     aligned = table.align(vol)
        >>> aligned.ids.tolist(), aligned.has_attributes.tolist()
        ([4, 7], [True, False])
        >>> aligned.column("size").tolist()
        [2.0, nan]
        """
        vol = _label_ids(labels_or_ids, "labels_or_ids")
        n = len(self)
        if n:
            pos = np.searchsorted(self.ids, vol)
            pos_c = np.minimum(pos, n - 1)
            found = self.ids[pos_c] == vol
        else:
            pos_c = np.zeros(vol.shape, dtype=np.intp)
            found = np.zeros(vol.shape, dtype=bool)
        in_volume = np.zeros(n, dtype=bool)
        in_volume[pos_c[found]] = True
        if not in_volume.all():
            gone = self.ids[~in_volume]
            _warn(f"{gone.size} segment id(s) of the table are not in the volume and were dropped: {_preview(gone)}")
        if not found.all():
            absent = vol[~found]
            _warn(
                f"{absent.size} segment id(s) of the volume have no row in the table; "
                f"their attributes are missing (has_attributes False): {_preview(absent)}"
            )
        if n == 0:  # nothing to take from: every column entirely missing
            source = self.frame.reindex(pd.RangeIndex(1))
            pos_c = np.zeros(vol.shape, dtype=np.intp)
        else:
            source = self.frame
        frame = pd.DataFrame(
            {c: _take_with_missing(source[c], pos_c, found) for c in source.columns},
            index=pd.RangeIndex(vol.size),
        )
        has = found & self.has_attributes[pos_c] if n else found
        return self._from_parts(vol, frame, has, self.numeric_columns, self.categorical_columns, self.excluded_columns)

    # ------------------------------------------------------------- feature matrix

    def feature_matrix(
        self,
        columns: Sequence[str] | None = None,
        *,
        standardize: str | Mapping[str, str | None] | None = "zscore",
        nan_policy: str = "drop",
        categorical: str = "onehot",
    ) -> FeatureMatrix:
        """Encode and standardise attributes for a projection.

        Parameters
        ----------
        columns : sequence of str, optional
            Columns to use, in order. Default: every numeric column, plus every
            categorical column unless ``categorical="exclude"``.
        standardize : {"zscore", "robust", None}
            Per numeric (and ordinal) column: ``"zscore"`` gives ``(x - mean) / std``
            (population std, ddof=0); ``"robust"`` gives ``(x - median) / (IQR / 1.349)``
            (the scale equals the std for normal data; a column whose IQR is 0 falls back
            to its std, with a warning); None leaves values as they are. A mapping gives
            the scheme per column (columns it does not name are left as they are; one-hot
            blocks are then scaled as for ``"zscore"``).
        nan_policy : {"drop", "impute"}
            Missing or non-finite values (NaN, inf, missing categories): ``"drop"`` drops
            those segments, ``"impute"`` replaces them by the column median (numeric and
            ordinal) or most frequent category (one-hot). Both warn naming the segments.
        categorical : {"onehot", "ordinal", "exclude"}
            ``"onehot"``: one 0/1 column per category present (named ``"col=category"``).
            When ``standardize`` is not None the one-hot block of an attribute is centred
            and scaled by ``1 / sqrt(1 - sum p_k**2)`` (``p_k`` the category
            frequencies), so that its total variance is 1: one categorical attribute
            weighs like one z-scored attribute. Without standardisation it stays 0/1.
            ``"ordinal"``: category codes 0, 1, ... in category order (sorted for inferred
            categories), then treated as a numeric column. ``"exclude"``: categorical
            columns are not used; naming one in ``columns`` is an error.
            One-hot encoding is capped: a column with more than :data:`MAX_ONEHOT_LEVELS`
            (50) levels present among the segments used, or whose values are mostly
            unique (more distinct values than half the segments, from 20 segments on:
            free text, identifiers), is excluded with a SegmentTableWarning naming it and
            its level count. ``"ordinal"`` is not capped.

        Returns
        -------
        FeatureMatrix
            ``X`` (m, p) float64, all finite.

        Notes
        -----
        Segments without attributes (``has_attributes`` False) are always left out (they
        render transparent). Columns with no finite value, categorical columns over the
        one-hot cap, and columns that are constant over the remaining segments, are
        excluded with a SegmentTableWarning. Columns in ``excluded_columns`` are not in
        the table at all (naming one is an unknown column).

        Raises
        ------
        SegmentTableError
            Bad argument value, unknown / non-numeric column, empty selection, fewer than
            3 segments, or no usable column.

        Examples
        --------
        ``size`` (1, 2, 3 over ids 9, 4, 30) z-scored is ``(x - 2) / sqrt(2/3)``; ``kind``
        one-hot, with frequencies ``p = (2/3, 1/3)``, is centred and scaled by
        ``1 / sqrt(1 - 5/9) = 1.5``:

        >>> import pandas as pd
        >>> df = pd.DataFrame({"label": [4, 30, 9], "size": [2.0, 3.0, 1.0], "kind": ["a", "a", "b"]})
        >>> fm = SegmentTable.from_dataframe(df).feature_matrix()
        >>> fm.names, fm.ids.tolist()
        (['size', 'kind=a', 'kind=b'], [4, 9, 30])
        >>> fm.X.round(4)
        array([[ 0.    ,  0.5   , -0.5   ],
               [-1.2247, -1.    ,  1.    ],
               [ 1.2247,  0.5   , -0.5   ]])
        """
        if isinstance(standardize, Mapping):
            per_column = {str(k): val for k, val in standardize.items()}
            bad = {k: val for k, val in per_column.items() if val not in STANDARDIZE}
            if bad:
                raise SegmentTableError(f"standardize values must be one of {STANDARDIZE}, got {bad}")
            onehot_scaled = True
        elif standardize in STANDARDIZE:
            per_column = None
            onehot_scaled = standardize is not None
        else:
            raise SegmentTableError(f"standardize must be one of {STANDARDIZE}, got {standardize!r}")
        if nan_policy not in NAN_POLICIES:
            raise SegmentTableError(f"nan_policy must be one of {NAN_POLICIES}, got {nan_policy!r}")
        if categorical not in CATEGORICAL:
            raise SegmentTableError(f"categorical must be one of {CATEGORICAL}, got {categorical!r}")
        if columns is None:
            selected = [c for c in self.columns if c in self.numeric_columns or categorical != "exclude"]
            if not selected:
                raise SegmentTableError(
                    "the table has no usable columns "
                    f"(numeric: {self.numeric_columns}, categorical: "
                    f"{self.categorical_columns}, categorical={categorical!r})"
                )
        else:
            if isinstance(columns, str):
                columns = [columns]
            selected = list(columns)
            if not selected:
                raise SegmentTableError("columns is empty: select at least one column")
            for c in selected:
                self._check_column(c, "columns")
                if categorical == "exclude" and c not in self.numeric_columns:
                    raise SegmentTableError(
                        f"columns: {c!r} is categorical, not numeric, and "
                        f"categorical='exclude'; numeric columns: {self.numeric_columns}"
                    )
            if len(set(selected)) != len(selected):
                raise SegmentTableError(f"columns lists a column twice: {selected}")

        rows = np.flatnonzero(self.has_attributes).astype(np.int64)
        if rows.size < 3:
            raise SegmentTableError(
                f"a feature matrix needs at least 3 segments with attributes, the table has {rows.size}"
            )

        # raw columns over the attribute rows: ('num', float values) or ('cat', codes)
        raw: list[tuple[str, str, np.ndarray, list[Any]]] = []
        too_many: list[str] = []  # over the one-hot cap: "'name' (levels)"
        # numpy first, then take the rows: fancy indexing gives this function its own
        # copies (the table's arrays are never written)
        every_row = rows.size == len(self.ids)
        for c in selected:
            s = self.frame[c]
            if c in self.numeric_columns:
                x = s.to_numpy(dtype=np.float64, na_value=np.nan)
                raw.append((c, "num", x.copy() if every_row else x[rows], []))
            else:
                codes = s.cat.codes.to_numpy().astype(np.int64, copy=False)[rows]
                cats = list(s.cat.categories)
                if categorical == "ordinal":
                    vals = codes.astype(np.float64)
                    vals[codes < 0] = np.nan
                    raw.append((c, "num", vals, []))
                    continue
                # before the missing-value policy: a left-out column drops no segment
                levels = int(np.count_nonzero(np.bincount(codes[codes >= 0], minlength=len(cats))))
                if levels > MAX_ONEHOT_LEVELS or (rows.size >= _ONEHOT_UNIQUE_MIN_ROWS and levels > rows.size / 2):
                    too_many.append(f"{c!r} ({levels} levels)")
                    continue
                raw.append((c, "cat", codes, cats))
        unusable: list[str] = []  # why columns were left out, for the error when none is left
        if too_many:
            why = (
                f"more than MAX_ONEHOT_LEVELS = {MAX_ONEHOT_LEVELS} levels, or more distinct "
                f"values than half of the {rows.size} segments"
            )
            _warn(
                f"categorical columns with too many levels for one-hot encoding were excluded "
                f"({why}): {_preview(too_many)}; categorical='ordinal' uses their category codes instead"
            )
            unusable.append(f"too many levels for one-hot encoding ({why}): {_preview(too_many)}")

        # one missing mask per column (computed once)
        masks = [~np.isfinite(v) if kind == "num" else v < 0 for _, kind, v, _ in raw]
        empty = [r[0] for r, m in zip(raw, masks, strict=True) if m.all()]
        if empty:
            _warn(f"columns with no finite values were excluded: {_preview(empty)}")
            unusable.append(f"no finite values: {_preview(repr(c) for c in empty)}")
            kept = [j for j, r in enumerate(raw) if r[0] not in empty]
            raw = [raw[j] for j in kept]
            masks = [masks[j] for j in kept]
        if not raw:
            raise SegmentTableError(f"no usable columns: {'; '.join(unusable)}")

        bad_rows = np.logical_or.reduce(masks) if len(masks) > 1 else masks[0].copy()
        if bad_rows.any():
            bad_ids = self.ids[rows[bad_rows]]
            bad_cols = [r[0] for r, m in zip(raw, masks, strict=True) if m.any()]
            if nan_policy == "drop":
                _warn(
                    f"dropped {bad_ids.size} segment(s) with missing or non-finite "
                    f"values in columns {bad_cols}: ids {_preview(bad_ids)}"
                )
                keep = ~bad_rows
                rows = rows[keep]
                raw = [(c, kind, v[keep], cats) for c, kind, v, cats in raw]
                if rows.size < 3:
                    raise SegmentTableError(
                        f"a feature matrix needs at least 3 segments; {rows.size} remain "
                        "after dropping segments with missing values (try "
                        "nan_policy='impute')"
                    )
            else:
                imputed = []
                for (c, kind, v, _), m in zip(raw, masks, strict=True):
                    if not m.any():
                        continue
                    # v is this function's own copy: filling it leaves the table alone
                    if kind == "num":
                        v[m] = np.median(v[~m])
                    else:
                        v[m] = np.argmax(np.bincount(v[~m]))
                    imputed.append(f"{c} ({int(m.sum())})")
                _warn(
                    f"imputed missing or non-finite values of {bad_ids.size} segment(s) "
                    f"(column median, or most frequent category) in columns "
                    f"{_preview(imputed)}: ids {_preview(bad_ids)}"
                )

        # plan the output columns: (first column, kind, values or codes, a, b) where a
        # numeric column is (v - a) / b and a one-hot block takes b where hit, else a
        m_rows = rows.size

        def numeric_stats(item: tuple[str, str, np.ndarray, list[Any]]) -> tuple[bool, float, float, bool] | None:
            """(constant, centre, scale, zero IQR) of a numeric column (None: categorical)."""
            c, kind, v, _ = item
            if kind != "num":
                return None
            if v.min() == v.max():
                return True, 0.0, 1.0, False
            scheme = standardize if per_column is None else per_column.get(c)
            if scheme == "zscore":
                return False, float(v.mean()), float(v.std()), False
            if scheme == "robust":
                q25, centre, q75 = np.percentile(v, [25.0, 50.0, 75.0])
                scale = (q75 - q25) / _IQR_TO_STD
                return (
                    (False, float(centre), float(v.std()), True) if scale == 0 else (False, float(centre), scale, False)
                )
            return False, 0.0, 1.0, False

        stats = map_threads(numeric_stats, raw, m_rows, "feature-matrix")  # NumPy's reductions release the GIL
        fills: list[tuple[int, str, np.ndarray, Any, Any]] = []
        names: list[str] = []
        constant: list[str] = []
        for (c, kind, v, cats), stat in zip(raw, stats, strict=True):
            j = len(names)
            if kind == "cat":
                counts = np.bincount(v, minlength=len(cats))
                present = np.flatnonzero(counts)
                if present.size < 2:
                    constant.append(c)
                    continue
                k = present.size
                lut = np.full(len(cats), -1, dtype=np.int64)
                lut[present] = np.arange(k)
                codes = lut[v]
                if not onehot_scaled:
                    lo, hi = np.zeros(k), np.ones(k)
                else:
                    p = counts[present] / m_rows
                    scale = 1.0 / np.sqrt(1.0 - float(np.sum(p * p)))
                    lo, hi = -p * scale, (1.0 - p) * scale
                fills.append((j, "cat", codes, lo, hi))
                names.extend(f"{c}={cats[q]}" for q in present)
                continue
            assert stat is not None
            is_constant, centre, scale, zero_iqr = stat
            if is_constant:
                constant.append(c)
                continue
            if zero_iqr:
                _warn(f"column {c!r} has zero interquartile range; scaled by its standard deviation instead")
            if not (np.isfinite(scale) and scale > 0 and np.isfinite(centre)):
                # spread too small (or too large) for float64 arithmetic
                constant.append(c)
                continue
            fills.append((j, "num", v, centre, scale))
            names.append(c)
        if constant:
            _warn(
                "constant (or numerically degenerate) columns were excluded from the "
                f"feature matrix: {_preview(constant)}"
            )
        if not fills:
            raise SegmentTableError(f"no usable columns: every selected column is constant over the {m_rows} segments")

        # fill C-ordered X in row blocks that stay in cache (strided column writes), the
        # blocks on threads for long tables
        X = np.empty((m_rows, len(names)), dtype=np.float64)
        block = max(1, (1 << 19) // max(1, len(names)))  # ~4 MiB of X per block

        def fill(r0: int) -> None:
            r1 = min(m_rows, r0 + block)
            for j0, kind, v, a, b in fills:
                if kind == "cat":
                    k = a.size
                    hit = v[r0:r1, None] == np.arange(k)[None, :]
                    X[r0:r1, j0 : j0 + k] = np.where(hit, b, a)
                else:
                    out = X[r0:r1, j0]
                    np.subtract(v[r0:r1], a, out=out)
                    if b != 1.0:
                        out /= b

        map_threads(fill, range(0, m_rows, block), m_rows, "feature-matrix")
        return FeatureMatrix(X=X, ids=self.ids[rows].copy(), rows=rows, names=names)


# ------------------------------------------------------------------------ reading


def read_table(
    source: pd.DataFrame | str | os.PathLike,
    labels: np.ndarray | None = None,
    **kw: Any,
) -> SegmentTable:
    """Read a segment table from a DataFrame, a CSV or a Parquet file.

    Parameters
    ----------
    source : pandas.DataFrame, SegmentTable, str or os.PathLike
        ``*.csv`` / ``*.tsv`` / ``*.txt`` (comma, or tab for ``.tsv``), ``*.parquet`` /
        ``*.pq``.
    labels : numpy.ndarray, optional
        Label volume (or id array): when given, the table is aligned to it
        (:meth:`SegmentTable.align`).
    **kw
        ``label_column=`` (see :meth:`SegmentTable.from_dataframe`), the rest passed to
        the pandas reader.

    Returns
    -------
    SegmentTable

    Examples
    --------
    >>> import os, tempfile
    >>> import pandas as pd
    >>> vol = np.zeros((2, 2, 2), np.uint8)
    >>> vol[0], vol[1, 0] = 5, 2
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = os.path.join(tmp, "segments.tsv")  # .tsv: tab separated
    ...     pd.DataFrame({"label": [5, 2], "size": [4.0, 2.0]}).to_csv(path, sep="\\t", index=False)
    ...     table = read_table(path, labels=vol)
    >>> table.ids.tolist(), table.column("size").tolist()
    ([2, 5], [2.0, 4.0])
    """
    table: SegmentTable
    if isinstance(source, SegmentTable):
        if kw:
            raise SegmentTableError(f"source is already a SegmentTable; unexpected options {sorted(kw)}")
        table = source
    elif isinstance(source, pd.DataFrame | dict):
        table = SegmentTable.from_dataframe(source, **kw)
    elif isinstance(source, str | os.PathLike):
        path = Path(source)
        suffix = path.suffix.lower()
        if not path.is_file():
            raise SegmentTableError(f"source: no such file: {str(path)!r}")
        if suffix in (".csv", ".txt", ".tsv"):
            label_column = kw.pop("label_column", None)
            default_sep = "\t" if suffix == ".tsv" else ","
            table = SegmentTable._read_csv(path, label_column, kw, default_sep=default_sep)
        elif suffix in (".parquet", ".pq"):
            table = SegmentTable.from_parquet(path, **kw)
        else:
            raise SegmentTableError(
                f"source: unsupported file type {suffix!r} for {path.name!r}; use .csv, .tsv, .parquet or .pq"
            )
    else:
        raise SegmentTableError(
            f"source must be a DataFrame or a path to a CSV / Parquet file, got {type(source).__name__}"
        )
    if labels is not None:
        table = table.align(labels)
    return table
