"""Attribute preparation: the stage between a segment table and the projection.

Real measurements are not the tidy attributes of a synthetic puzzle. Voxel counts of a dense
EM segmentation span seven decades, so z-scores squash the middle half of the segments into
a sliver of the embedding; centroids and bounding boxes say *where* a segment is, which
defeats a method meant to find where alike segments are; and ``voxel_count`` and ``volume``
are the same attribute twice. :func:`prepare_attributes` decides, per attribute, what enters
the projection and how, and records every decision with its reason in a
:class:`Preparation` that the result carries (``AutoResult.preparation``), the widget shows
and the user can override.

The rules, in the order they are applied
----------------------------------------
1. **Positions are left out.** A column whose name says it is a position (a token
   ``centroid``, ``center``/``centre``, ``com``, ``bbox``, ``position``/``pos``,
   ``coord(s)``/``coordinate(s)`` or ``location``, or a whole name ``x``, ``y``, ``z``,
   ``row``, ``col``, ``column`` or ``slice``, optionally with a unit such as ``x_um``; see
   :func:`is_position`) is excluded, also when ``columns`` lists it, unless
   ``exclude_positions=False`` or ``exclude_positions`` names the position columns
   explicitly.
   ``extent_*`` (a size) is not a position.
2. **Heavy tails are transformed** (``transform="auto"``). For a numeric column whose
   sample skewness ``g1 = m3 / m2**1.5`` (over its finite values) exceeds
   :data:`SKEW_THRESHOLD` = 1 (the usual bound for a "highly skewed" distribution), the
   candidate is ``log10(x)`` when all values are positive, ``log10(x + c)`` with ``c``
   half the smallest positive value when some are 0, and ``asinh(x / s)`` (``s`` the median
   of ``|x|`` over non-zero values) when some are negative. It is applied when it pays:
   when the result is no longer highly skewed (``|g1| <= 1``) or at least halves ``|g1|``;
   otherwise (e.g. a bulk far from 0, where a log is nearly linear) the column stays as it
   is. Left-skewed and moderately skewed
   columns are not transformed. Every transform is monotone: the order of the segments
   along an attribute never changes. ``transforms={"col": "none" | "log" | "asinh"}``
   overrides the rule per column, ``transform=`` for all.
3. **Near-duplicates are dropped.** Among the numeric columns left (after their
   transforms), a column whose Pearson correlation with an earlier one exceeds
   :data:`DUPLICATE_THRESHOLD` = 0.98 in absolute value is dropped, with a note naming the
   kept one (table order decides which is kept). ``duplicate_threshold=None`` keeps all.
4. **Scaling** (``standardize="auto"``): a z-score, ``(x - mean) / std``, unless outliers
   dominate the column's spread, ``std > TAIL_RATIO * IQR / 1.349`` with
   :data:`TAIL_RATIO` = 2 (for normal data the two are equal), where the robust scale
   ``(x - median) / (IQR / 1.349)`` is used, so that a few extreme segments do not shrink
   the informative bulk. ``standardize="zscore"``, ``"robust"`` or None apply one scheme to
   all, ``scalings={"col": ...}`` per column. Categorical columns are encoded as
   :meth:`SegmentTable.feature_matrix` does (one-hot blocks scaled to unit total variance).

Missing values, constant columns and categorical encoding then follow
:meth:`~napari_volume_puzzle.data.table.SegmentTable.feature_matrix`, whose warnings are
re-issued. The input table is never modified.

Measured on the 512^3 dense connectomics cutout (2,523 segments, the 17 attributes of
:func:`~napari_volume_puzzle.data.measure.measure_segments`): with the old preparation
(every column z-scored, positions included) PCA found 1 peak; with this stage 6 of the
17 columns are log-transformed, 3 positions and 2 near-duplicates (``volume``,
``surface_area``) are left out, and PCA, UMAP and t-SNE find 4, 4 and 5 peaks
(``benchmarks/bench_real_attributes.py``, ``docs/attributes.md``).
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from .._threads import map_threads
from .table import (
    CATEGORICAL,
    NAN_POLICIES,
    STANDARDIZE,
    FeatureMatrix,
    SegmentTable,
    SegmentTableError,
    SegmentTableWarning,
)

__all__ = [
    "DUPLICATE_THRESHOLD",
    "SCALINGS",
    "SKEW_THRESHOLD",
    "TAIL_RATIO",
    "TRANSFORMS",
    "AttributeDecision",
    "Preparation",
    "apply_transform",
    "is_position",
    "prepare_attributes",
]

#: ``transform`` / ``transforms`` values: "auto" applies the skewness rule.
TRANSFORMS: tuple[str, ...] = ("auto", "none", "log", "asinh")
#: ``standardize`` / ``scalings`` values: "auto" applies the tail rule.
SCALINGS: tuple[str | None, ...] = ("auto", *STANDARDIZE)
#: |sample skewness| above which a column counts as heavy-tailed.
SKEW_THRESHOLD = 1.0
#: std / (IQR / 1.349) above which outliers dominate a column's spread.
TAIL_RATIO = 2.0
#: |Pearson r| above which a column duplicates an earlier one.
DUPLICATE_THRESHOLD = 0.98
_IQR_TO_STD = 1.3489795003921634

_POSITION_TOKENS = frozenset(
    [
        "centroid",
        "center",
        "centre",
        "com",
        "bbox",
        "position",
        "pos",
        "coord",
        "coords",
        "coordinate",
        "coordinates",
        "location",
    ]
)
_POSITION_NAMES = frozenset(["x", "y", "z", "row", "col", "column", "slice"])
_UNIT_TOKENS = frozenset(["um", "µm", "nm", "mm", "px", "vx", "voxel", "voxels", "pixel", "pixels", "phys", "physical"])


def is_position(name: str) -> bool:
    """Whether a column name says that it holds a position (rule 1 of the module docstring).

    Examples
    --------
    >>> [is_position(c) for c in ("centroid_z", "bbox-0", "weighted_centroid-1", "x_um", "CenterX")]
    [True, True, True, True, True]
    >>> [is_position(c) for c in ("extent_z", "voxel_count", "orientation_x", "complexity")]
    [False, False, False, False]
    """
    spaced = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", str(name))
    tokens = [t for t in re.split(r"[^0-9A-Za-zµ]+", spaced.lower()) if t]
    if any(t in _POSITION_TOKENS for t in tokens):
        return True
    words = [t for t in tokens if t not in _UNIT_TOKENS and not t.isdigit()]
    return len(words) == 1 and words[0] in _POSITION_NAMES


@dataclass(frozen=True)
class AttributeDecision:
    """What the preparation did with one column, and why.

    Attributes
    ----------
    name : str
        Column of the table.
    used : bool
        Whether it entered the feature matrix.
    transform : str
        ``"none"``, ``"log"`` or ``"asinh"`` (``formula`` says exactly what).
    scaling : str
        ``"zscore"``, ``"robust"``, ``"none"``, ``"onehot"`` or ``"ordinal"``; ``""`` when
        the column is not used.
    reason : str
        One sentence a user can read.
    formula : str
        The transform as applied, e.g. ``"log10(x)"``, ``"log10(x + 0.5)"``,
        ``"asinh(x / 3.2)"`` or ``"x"``.
    skew, skew_after : float or None
        Sample skewness before and after the transform (None for categorical columns).
    unit : str
        The column's unit as the table records it (``""``: none), shown in axis labels.
    """

    name: str
    used: bool
    transform: str
    scaling: str
    reason: str
    formula: str = "x"
    skew: float | None = None
    skew_after: float | None = None
    unit: str = ""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "decision") -> AttributeDecision:
        from .._serialize import SchemaError

        names = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(d, Mapping) or set(d) - names or not {"name", "used", "transform", "scaling"} <= set(d):
            raise SchemaError(f"{where} must be an object with keys {sorted(names)}")
        kw = dict(d)
        for k in ("skew", "skew_after"):
            kw[k] = None if kw.get(k) is None else float(kw[k])
        try:
            return cls(**kw)
        except TypeError as err:
            raise SchemaError(f"{where}: {err}") from None


@dataclass(frozen=True)
class Preparation:
    """Every decision of :func:`prepare_attributes`, one per column considered, in table order.

    ``str(preparation)`` is a readable table; :meth:`to_frame` gives a DataFrame.
    """

    decisions: tuple[AttributeDecision, ...]

    @property
    def used(self) -> list[str]:
        """Columns that entered the feature matrix."""
        return [d.name for d in self.decisions if d.used]

    @property
    def excluded(self) -> dict[str, str]:
        """Columns left out, with the reason."""
        return {d.name: d.reason for d in self.decisions if not d.used}

    @property
    def transforms(self) -> dict[str, str]:
        """Transform applied per used column (``"none"`` included)."""
        return {d.name: d.transform for d in self.decisions if d.used}

    def __getitem__(self, name: str) -> AttributeDecision:
        for d in self.decisions:
            if d.name == name:
                return d
        raise KeyError(name)

    def axis_label(self, name: str) -> str:
        """The axis label of a used column: its name (and unit) inside the transform formula,
        e.g. ``"log10(volume [um³])"``."""
        d = self[name]
        label = f"{name} [{d.unit}]" if d.unit else name
        return d.formula.replace("x", label, 1) if d.formula != "x" else label

    def to_frame(self) -> pd.DataFrame:
        return pd.DataFrame(
            [d.to_dict() for d in self.decisions], columns=[f.name for f in dataclasses.fields(AttributeDecision)]
        )

    def __str__(self) -> str:
        rows = [
            (d.name, "yes" if d.used else "no", d.formula if d.used else "", d.scaling, d.reason)
            for d in self.decisions
        ]
        head = ("attribute", "used", "transform", "scaling", "reason")
        widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(4)]
        lines = [
            "  ".join(str(c).ljust(w) for c, w in zip(r[:4], widths, strict=True)) + "  " + r[4] for r in [head, *rows]
        ]
        return "\n".join(lines)

    def to_dict(self) -> list[dict[str, Any]]:
        return [d.to_dict() for d in self.decisions]

    @classmethod
    def from_dict(cls, items: Any, where: str = "preparation") -> Preparation:
        from .._serialize import SchemaError

        if not isinstance(items, list):
            raise SchemaError(f"{where} must be a list of decisions")
        return cls(tuple(AttributeDecision.from_dict(x, f"{where}[{i}]") for i, x in enumerate(items)))


# ------------------------------------------------------------------------ transforms


def _skew(x: np.ndarray) -> float:
    """Sample skewness ``m3 / m2**1.5`` of finite ``x`` (0 for a constant column)."""
    if x.size < 3:
        return 0.0
    top = max(float(x.max()), -float(x.min()))
    if not 0 < top < np.inf:
        return 0.0
    e = int(np.frexp(top)[1])
    if abs(e) > 60:  # skewness is scale-free: cubes of such values would leave float64
        x = np.ldexp(x, -e)
    from ._prepare_kernels import central_moments

    # one kernel, no temporaries: at a million rows 2-3 ms against 15-25 ms for the
    # numpy expression (its three 8 MB temporaries, page faults included)
    m2, m3 = central_moments(np.ascontiguousarray(x, dtype=np.float64))
    if not m2 > 0 or not np.isfinite(m2):
        return 0.0
    return float(m3 / m2**1.5)


def apply_transform(x: np.ndarray, kind: str) -> tuple[np.ndarray, str]:
    """Apply a monotone transform to a column (NaN stays NaN).

    Parameters
    ----------
    x : numpy.ndarray, shape (n,), float64
        Values (may hold NaN / inf: those stay non-finite). Not modified.
    kind : {"none", "log", "asinh"}
        ``"log"``: ``log10(x)``, or ``log10(x + c)`` with ``c`` half the smallest positive
        value when some values are 0; refused for negative values. ``"asinh"``:
        ``asinh(x / s)``, ``s`` the median of ``|x|`` over non-zero finite values.

    Returns
    -------
    values : numpy.ndarray, shape (n,), float64
    formula : str
        E.g. ``"log10(x + 0.5)"``.

    Examples
    --------
    >>> values, formula = apply_transform(np.array([0.0, 1.0, 100.0]), "log")
    >>> values.round(4), formula
    (array([-0.301 ,  0.1761,  2.0022]), 'log10(x + 0.5)')
    """
    x = np.asarray(x, dtype=np.float64)
    if kind == "none":
        return x.copy(), "x"
    finite = np.isfinite(x)
    fin = x if finite.all() else x[finite]  # (no copy of an all-finite column)
    if kind == "log":
        low = float(fin.min()) if fin.size else 0.0
        if fin.size and low < 0:
            raise SegmentTableError(f"transform 'log' needs non-negative values (minimum {low:.6g}); use 'asinh'")
        if fin.size and low == 0:
            pos = fin[fin > 0]
            c = float(pos.min()) / 2 if pos.size else 1.0
            with np.errstate(invalid="ignore"):
                return np.log10(x + c), f"log10(x + {c:.6g})"
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.log10(x), "log10(x)"
    if kind == "asinh":
        nz = np.abs(fin[fin != 0])
        s = float(np.median(nz)) if nz.size else 1.0
        with np.errstate(over="ignore", invalid="ignore"):
            y = np.arcsinh(x / s)
        # x / s beyond the float64 range (a tiny s): asinh(r) = sign(r) (log 2|x| - log s)
        far = np.isfinite(x) & ~np.isfinite(y)
        if far.any():
            y[far] = np.sign(x[far]) * (np.log(2.0) + np.log(np.abs(x[far])) - np.log(s))
        return y, f"asinh(x / {s:.6g})"
    raise SegmentTableError(f"transform must be one of {TRANSFORMS[1:]}, got {kind!r}")


def _auto_transform(fin: np.ndarray, g: float) -> tuple[str, str, tuple[np.ndarray, str] | None, float]:
    """Rule 2 for the finite values ``fin`` of a column of skewness ``g``.

    Returns ``(kind, reason, transformed, skew)``: :func:`apply_transform` of ``fin``
    and its skewness when a transform was tried and kept (``None`` and ``g``
    otherwise), so that the caller need not compute them again.
    """
    if g <= SKEW_THRESHOLD:
        side = "left-skewed" if g < -SKEW_THRESHOLD else "not heavy-tailed"
        return "none", f"skewness {g:.2f}: {side}, left as it is", None, g
    kind = "log" if fin.min() >= 0 else "asinh"
    tried = apply_transform(fin, kind)
    after = _skew(tried[0])
    if abs(after) <= SKEW_THRESHOLD or abs(after) <= abs(g) / 2:
        return kind, f"heavy right tail (skewness {g:.2f} -> {after:.2f} after {kind})", tried, after
    return "none", f"skewness {g:.2f}, but {kind} would not lower it ({after:.2f}): left as it is", None, g


def _tail_ratio(x: np.ndarray) -> float:
    from ._prepare_kernels import central_moments

    q25, q75 = np.percentile(x, [25.0, 75.0])
    iqr = (q75 - q25) / _IQR_TO_STD
    sd = float(np.sqrt(central_moments(np.ascontiguousarray(x, dtype=np.float64))[0]))  # x.std(), no temporaries
    return sd / iqr if iqr > 0 else float("inf") if sd > 0 else 1.0


def _abs_corr(a: np.ndarray, b: np.ndarray) -> float:
    """|Pearson r| of two columns over the rows where both are finite (0 if undefined)."""
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3:
        return 0.0
    a, b = a[ok], b[ok]
    a, b = (z / np.ldexp(1.0, int(np.frexp(max(float(np.max(np.abs(z))), 1e-300))[1])) for z in (a, b))
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt(np.dot(a, a) * np.dot(b, b)))
    return abs(float(np.dot(a, b)) / den) if den > 0 else 0.0


def _abs_corr_matrix(columns: list[np.ndarray]) -> np.ndarray:
    """|Pearson r| between all pairs of columns, each over the rows where both are finite.

    Columns without missing values go through one matrix product (``O(n p^2)`` in BLAS);
    only pairs with a column that has missing values are computed pair by pair.
    """
    p = len(columns)
    r = np.zeros((p, p))
    complete = [j for j, x in enumerate(columns) if np.isfinite(x).all()]
    if complete:
        # one row per column, each scaled by a power of two near its largest |value| (r is
        # scale-free: this keeps the products inside float64) and centred
        Z = np.empty((len(complete), columns[complete[0]].size))

        def fill(r: int) -> None:
            x, row = columns[complete[r]], Z[r]
            top = max(float(x.max()), -float(x.min()))
            e = int(np.frexp(top)[1]) if top > 0 else 0
            # x * 2**-e, exact either way: a product by the power of two while it is a
            # normal float (7x faster), else ldexp (2**-e overflows for subnormal x)
            if -e <= 1023:
                np.multiply(x, 2.0**-e, out=row)
            else:
                np.ldexp(x, -e, out=row)
            row -= row.mean()

        map_threads(fill, range(len(complete)), Z.shape[1], "prepare")  # rows of their own: any order
        gram = Z @ Z.T
        norms = np.sqrt(np.diag(gram).copy())
        norms[norms == 0] = np.inf  # constant column: r = 0
        r[np.ix_(complete, complete)] = np.abs(gram) / np.outer(norms, norms)
    partial = [j for j in range(p) if j not in set(complete)]
    for j in partial:  # a loop over columns, not over segments
        for k in range(p):
            if k != j:
                r[j, k] = r[k, j] = _abs_corr(columns[j], columns[k])
    return r


# ------------------------------------------------------------------------ the stage


def _check_mapping(
    m: Mapping[str, Any] | None, name: str, allowed: Sequence[Any], table: SegmentTable
) -> dict[str, Any]:
    if m is None:
        return {}
    if not isinstance(m, Mapping):
        raise SegmentTableError(f"{name} must be a dict of column -> value, got {type(m).__name__}")
    out = {}
    for k, val in m.items():
        if str(k) not in table.columns:
            raise SegmentTableError(f"{name}: {k!r} is not a column of the table; columns: {table.columns}")
        if val not in allowed:
            raise SegmentTableError(f"{name}[{k!r}] must be one of {tuple(allowed)}, got {val!r}")
        out[str(k)] = val
    return out


def prepare_attributes(
    table: SegmentTable,
    columns: Sequence[str] | None = None,
    *,
    transform: str = "auto",
    transforms: Mapping[str, str] | None = None,
    standardize: str | None = "auto",
    scalings: Mapping[str, str | None] | None = None,
    exclude_positions: bool | Sequence[str] = True,
    duplicate_threshold: float | None = DUPLICATE_THRESHOLD,
    nan_policy: str = "drop",
    categorical: str = "onehot",
) -> tuple[FeatureMatrix, Preparation]:
    """Decide per attribute what enters the projection, and build its feature matrix.

    Parameters
    ----------
    table : SegmentTable
        Not modified.
    columns : sequence of str, optional
        Columns to consider. Default: every numeric column, and every categorical one
        unless ``categorical="exclude"``.
    transform : {"auto", "none", "log", "asinh"}
        Transform of every numeric column ("auto": the skewness rule of the module
        docstring).
    transforms : dict, optional
        Per-column transform, overriding ``transform``.
    standardize : {"auto", "zscore", "robust", None}
        Scaling of every numeric column ("auto": the tail rule).
    scalings : dict, optional
        Per-column scaling, overriding ``standardize``.
    exclude_positions : bool or sequence of str
        True: leave out the columns :func:`is_position` recognises; a sequence: exactly
        these columns are positions; False: keep all.
    duplicate_threshold : float in (0, 1], optional
        Drop a numeric column whose ``|r|`` with an earlier kept one is above this; None
        keeps near-duplicates.
    nan_policy, categorical
        See :meth:`SegmentTable.feature_matrix`.

    Returns
    -------
    FeatureMatrix
        ``X`` (m, p) of the used columns, transformed and scaled.
    Preparation
        One :class:`AttributeDecision` per column considered.

    Raises
    ------
    SegmentTableError
        Bad option (named), an unknown column, a ``"log"`` transform asked for a column
        with negative values, or nothing left to use.

    Examples
    --------
    A size spanning five decades, its duplicate in other units, a position and a
    shape attribute:

    >>> rng = np.random.default_rng(0)
    >>> n = 500
    >>> size = 10 ** rng.uniform(1, 6, n)
    >>> df = pd.DataFrame({"label": np.arange(1, n + 1), "voxel_count": size, "volume": 8.0 * size,
    ...                    "centroid_x": rng.uniform(0, 100, n), "roundness": rng.uniform(0, 1, n)})
    >>> fm, prep = prepare_attributes(SegmentTable.from_dataframe(df))
    >>> fm.names
    ['voxel_count', 'roundness']
    >>> prep["voxel_count"].formula, prep["volume"].reason
    ('log10(x)', "near-duplicate of 'voxel_count' (|r| = 1.000 > 0.98)")
    >>> prep.excluded["centroid_x"]
    'a position: where a segment is, not what it is (exclude_positions=False keeps it)'
    """
    if not isinstance(table, SegmentTable):
        raise SegmentTableError(f"table must be a SegmentTable, got {type(table).__name__}")
    if transform not in TRANSFORMS:
        raise SegmentTableError(f"transform must be one of {TRANSFORMS}, got {transform!r}")
    if standardize not in SCALINGS:
        raise SegmentTableError(f"standardize must be one of {SCALINGS}, got {standardize!r}")
    if nan_policy not in NAN_POLICIES:
        raise SegmentTableError(f"nan_policy must be one of {NAN_POLICIES}, got {nan_policy!r}")
    if categorical not in CATEGORICAL:
        raise SegmentTableError(f"categorical must be one of {CATEGORICAL}, got {categorical!r}")
    per_transform = _check_mapping(transforms, "transforms", TRANSFORMS, table)
    per_scaling = _check_mapping(scalings, "scalings", SCALINGS, table)
    if duplicate_threshold is not None:
        from .._validate import as_float

        duplicate_threshold = as_float(duplicate_threshold, "duplicate_threshold", 0.0, 1.0, low_open=True)

    if columns is None:
        selected = [c for c in table.columns if c in table.numeric_columns or categorical != "exclude"]
    else:
        selected = [columns] if isinstance(columns, str) else [str(c) for c in columns]
        for c in selected:
            if c not in table.columns:
                raise SegmentTableError(f"columns: {c!r} is not a column of the table; columns: {table.columns}")
    if isinstance(exclude_positions, bool):
        positions = {c for c in selected if is_position(c)} if exclude_positions else set()
    else:
        positions = {str(c) for c in exclude_positions}
        unknown = sorted(positions - set(table.columns))
        if unknown:
            raise SegmentTableError(f"exclude_positions names unknown columns {unknown}; columns: {table.columns}")

    rows = np.flatnonzero(table.has_attributes)
    every_row = rows.size == len(table)
    decisions: dict[str, AttributeDecision] = {}
    values: dict[str, np.ndarray] = {}  # transformed numeric columns, all rows
    used_values: dict[str, np.ndarray] = {}  # the same over the rows with attributes
    candidates: list[str] = []
    for c in selected:
        if c in positions:
            decisions[c] = AttributeDecision(
                c,
                False,
                "none",
                "",
                "a position: where a segment is, not what it is (exclude_positions=False keeps it)",
            )
            continue
        candidates.append(c)
    numeric_candidates = [c for c in candidates if c in table.numeric_columns]

    # the columns are read here, in this thread: pandas' frame is not touched from threads
    raw = {c: table.frame[c].to_numpy(dtype=np.float64, na_value=np.nan) for c in numeric_candidates}

    def decide(c: str) -> tuple[str, np.ndarray, AttributeDecision]:
        x = raw[c]
        xr = x if every_row else x[rows]
        fin_mask = np.isfinite(xr)
        fin = xr if fin_mask.all() else xr[fin_mask]
        g0 = _skew(fin)
        kind = per_transform.get(c, transform)
        tried = None
        if kind != "auto":
            reason = f"transform {kind!r} asked for"
        elif fin.size >= 3:
            kind, reason, tried, g1 = _auto_transform(fin, g0)
        else:
            kind, reason = "none", "too few values to judge"
        if tried is not None and fin is x:  # every value finite, every row used: done already
            tx, formula = tried
        else:
            try:
                tx, formula = apply_transform(x, kind)
            except SegmentTableError as err:
                raise SegmentTableError(f"column {c!r}: {err}") from None
            used = tx if every_row else tx[rows]
            g1 = g0 if kind == "none" else _skew(used[np.isfinite(used)])
        return c, tx, AttributeDecision(c, True, kind, "", reason, formula, g0, g1)

    for c, tx, decision in map_threads(decide, numeric_candidates, rows.size, "prepare"):
        values[c] = tx
        used_values[c] = tx if every_row else tx[rows]
        decisions[c] = decision
    raw.clear()  # the converted columns: what is kept is in values

    # rule 3: near-duplicates among the numeric candidates, earlier columns win
    numeric = [c for c in candidates if c in values]
    kept_numeric: list[str] = []
    if duplicate_threshold is None or len(numeric) < 2:
        kept_numeric = numeric
    else:
        corr = _abs_corr_matrix([used_values[c] for c in numeric])
        kept_at: list[int] = []
        for j, c in enumerate(numeric):
            twins = [k for k in kept_at if corr[j, k] > duplicate_threshold]
            if not twins:
                kept_at.append(j)
                kept_numeric.append(c)
                continue
            k = twins[0]
            decisions[c] = dataclasses.replace(
                decisions[c],
                used=False,
                reason=f"near-duplicate of {numeric[k]!r} (|r| = {corr[j, k]:.3f} > {duplicate_threshold:g})",
            )
            candidates.remove(c)

    # rule 4: scaling per numeric column
    def ratio_of(c: str) -> float:
        tx = used_values[c]
        finite = np.isfinite(tx)
        fin = tx if finite.all() else tx[finite]
        return _tail_ratio(fin) if fin.size >= 3 else 1.0

    auto_scaled = [c for c in kept_numeric if per_scaling.get(c, standardize) == "auto"]
    ratios = dict(zip(auto_scaled, map_threads(ratio_of, auto_scaled, rows.size, "prepare")))
    schemes: dict[str, str | None] = {}
    for c in kept_numeric:
        scheme = per_scaling.get(c, standardize)
        note = ""
        if scheme == "auto":
            ratio = ratios[c]
            scheme = "robust" if np.isfinite(ratio) and ratio > TAIL_RATIO else "zscore"
            if scheme == "robust":
                note = f"; outliers dominate its spread (std = {ratio:.1f} x IQR/1.349): robust scaling"
        schemes[c] = scheme
        decisions[c] = dataclasses.replace(decisions[c], scaling=scheme or "none", reason=decisions[c].reason + note)

    if not candidates:
        raise SegmentTableError(
            "no attributes left to project: " + "; ".join(f"{d.name}: {d.reason}" for d in decisions.values())
        )

    frame = pd.DataFrame({c: (values[c] if c in values else table.frame[c]) for c in candidates})
    derived = SegmentTable._from_parts(
        table.ids,
        frame,
        table.has_attributes,
        [c for c in candidates if c in table.numeric_columns],
        [c for c in candidates if c not in table.numeric_columns],
        {},
    )
    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SegmentTableWarning)
            fm = derived.feature_matrix(candidates, standardize=schemes, nan_policy=nan_policy, categorical=categorical)
    finally:  # the table's warnings reach the caller, also when it raises
        for w in caught:
            warnings.warn(w.message, w.category, stacklevel=2)

    # columns that feature_matrix left out (constant, all missing, capped one-hot)
    encoded = {n.split("=", 1)[0] if n not in candidates else n for n in fm.names}
    for c in candidates:
        if c not in table.numeric_columns:
            scaling = categorical if c in encoded else ""
            decisions[c] = AttributeDecision(
                c,
                c in encoded,
                "none",
                scaling,
                f"categorical, {categorical}" if c in encoded else "categorical, left out (see the table's warnings)",
            )
        elif c not in encoded:
            decisions[c] = dataclasses.replace(
                decisions[c], used=False, scaling="", reason="constant or entirely missing over the segments used"
            )
    order = {c: i for i, c in enumerate(table.columns)}
    listed = sorted(decisions.values(), key=lambda d: order[d.name])
    if columns is None:  # what the table itself could not read as an attribute, last
        listed += [
            AttributeDecision(c, False, "none", "", f"not an attribute: {why}")
            for c, why in table.excluded_columns.items()
        ]
    units = table.units
    if units:
        listed = [dataclasses.replace(d, unit=units.get(d.name, "")) for d in listed]
    prep = Preparation(tuple(listed))
    return fm, prep
