"""The parameters of one automatic transfer function run, as one frozen dataclass.

:class:`AutoParams` is what the pipeline, the widget, the command line and the saved JSON
pass around instead of a loose dict: it is checked once, at construction (a bad value
raises a ``ValueError`` naming the field before anything is computed), it is hashable and
comparable, and it round-trips through JSON exactly.

Examples
--------
>>> p = AutoParams(method="pca", persistence=0.1)
>>> p.replace(grid_size=64).grid_size
64
>>> AutoParams.from_dict(p.to_dict()) == p
True
>>> AutoParams(grid_size=8)
Traceback (most recent call last):
...
ValueError: grid_size must be in [16, 2048], got 8
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _serialize as js
from .. import _validate as v
from ..data.prepare import DUPLICATE_THRESHOLD, SCALINGS, TRANSFORMS
from ..data.table import CATEGORICAL, NAN_POLICIES
from .density import BANDWIDTH_RULES, GRID_SIZE_RANGE
from .projection import METHODS as PROJECTIONS

__all__ = ["INTERPOLATIONS", "METHODS", "RECOMPUTE_PARAMETERS", "AutoParams"]

#: ``method`` values: a projection, or ``"axes"`` (two attributes, prepared, not projected)
METHODS: tuple[str, ...] = (*PROJECTIONS, "axes")

#: what the fields added in format 3 were before it (no preparation stage): a file of an
#: older format is read with these, so that its parameters say what the run did
LEGACY_PREPARATION: dict[str, Any] = {"transform": "none", "exclude_positions": False, "duplicate_threshold": None}

#: how sigma is measured: along RK4 gradient streamlines (the paper's) or straight lines
INTERPOLATIONS: tuple[str, ...] = ("geodesic", "linear")

#: the fields :meth:`AutoResult.recompute <napari_volume_puzzle.auto.pipeline.AutoResult.recompute>`
#: changes, reusing the projection (from the density on, or from the complex on)
RECOMPUTE_PARAMETERS: tuple[str, ...] = ("bandwidth", "grid_size", "persistence", "interpolation")


def _check_bandwidth(bandwidth: Any) -> str | float | tuple[float, float]:
    if isinstance(bandwidth, str):
        return v.as_choice(bandwidth, "bandwidth", BANDWIDTH_RULES)
    if v.is_number(bandwidth):
        return v.as_float(bandwidth, "bandwidth", low=0.0, low_open=True)
    try:
        vals = tuple(bandwidth)
    except TypeError:
        raise ValueError(
            f"bandwidth must be one of {BANDWIDTH_RULES} or positive number(s), got {bandwidth!r}"
        ) from None
    if len(vals) == 1:
        return v.as_float(vals[0], "bandwidth", low=0.0, low_open=True)
    if len(vals) != 2:
        raise ValueError(f"bandwidth must be > 0 (one value or one per axis), got {bandwidth!r}")
    bx, by = (v.as_float(b, "bandwidth", low=0.0, low_open=True) for b in vals)
    return (bx, by)


def _freeze(value: Any, where: str) -> Any:
    """Projection parameters as JSON-able, hashable values (tuples for lists)."""
    plain = js.to_jsonable(value, where)
    if isinstance(plain, list):
        return tuple(_freeze(x, where) for x in plain)
    return plain


@dataclass(frozen=True)
class AutoParams:
    """Parameters of :func:`~napari_volume_puzzle.auto.pipeline.auto_transfer_function`.

    Parameters
    ----------
    method : {"umap", "pca", "tsne", "umap-learn", "axes"}
        Projection to 2D (on the prepared attributes), or ``"axes"``: exactly two
        attributes, prepared (transformed, not scaled) and used as the density's axes.
    grid_size : int
        Density grid of ``grid_size x grid_size`` nodes, in [16, 2048].
    bandwidth : {"scott", "silverman", "botev"} or float or (float, float)
        KDE bandwidth rule, or the kernel's standard deviation(s) in embedding units.
    persistence : float
        Maxima (and minima) whose persistence is below ``persistence * (max - min)`` of the
        density are merged into their neighbours; in [0, 1].
    interpolation : {"geodesic", "linear"}
        Arc lengths along RK4 gradient streamlines (the paper's), or straight lines.
    seed : int
        Seed of the projection (everything after it is deterministic).
    transform : {"auto", "none", "log", "asinh"}
    transforms : mapping, optional
        Transform of every numeric attribute, and per attribute.
    standardize : {"auto", "zscore", "robust", None}
    scalings : mapping, optional
        Scaling of every numeric attribute, and per attribute.
    exclude_positions : bool or tuple of str
        Leave out position-like attributes (True: by name; a tuple: exactly these).
    duplicate_threshold : float, optional
        Leave out an attribute whose ``|r|`` with an earlier one exceeds this (None: keep).
    nan_policy : {"drop", "impute"}
    categorical : {"onehot", "ordinal", "exclude"}
        Attribute preparation, see :func:`~napari_volume_puzzle.data.prepare.prepare_attributes`.
    projection_params : mapping, optional
        Extra parameters of the projection (``n_neighbors`` for UMAP, ``perplexity`` for
        t-SNE, ...); checked by :func:`~napari_volume_puzzle.auto.projection.project`.
        Stored as a read-only dict of JSON values.

    Examples
    --------
    >>> p = AutoParams(bandwidth=[0.5, 0.25], projection_params={"n_neighbors": 10})
    >>> p.bandwidth  # checked and normalised once, at construction
    (0.5, 0.25)
    >>> q = AutoParams(bandwidth=(0.5, 0.25), projection_params={"n_neighbors": 10})
    >>> p == q, hash(p) == hash(q)
    (True, True)
    >>> p.projection_params["n_neighbors"] = 5
    Traceback (most recent call last):
    ...
    TypeError: AutoParams fields are read-only: use AutoParams.replace
    """

    method: str = "umap"
    grid_size: int = 128
    bandwidth: str | float | Sequence[float] = "scott"
    persistence: float = 0.05
    interpolation: str = "geodesic"
    seed: int = 0
    transform: str = "auto"
    transforms: Mapping[str, str] = dataclasses.field(default_factory=dict)
    standardize: str | None = "auto"
    scalings: Mapping[str, str | None] = dataclasses.field(default_factory=dict)
    exclude_positions: bool | Sequence[str] = True
    duplicate_threshold: float | None = DUPLICATE_THRESHOLD
    nan_policy: str = "drop"
    categorical: str = "onehot"
    projection_params: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        lo, hi = GRID_SIZE_RANGE
        checked = {
            "method": v.as_choice(self.method, "method", METHODS),
            "grid_size": v.as_int(self.grid_size, "grid_size", low=lo, high=hi),
            "bandwidth": _check_bandwidth(self.bandwidth),
            "persistence": v.as_float(self.persistence, "persistence", 0.0, 1.0),
            "interpolation": v.as_choice(self.interpolation, "interpolation", INTERPOLATIONS),
            "seed": v.as_seed(self.seed),
            "transform": v.as_choice(self.transform, "transform", TRANSFORMS),
            "transforms": _column_map(self.transforms, "transforms", TRANSFORMS),
            "standardize": v.as_choice(self.standardize, "standardize", SCALINGS),
            "scalings": _column_map(self.scalings, "scalings", SCALINGS),
            "exclude_positions": _check_positions(self.exclude_positions),
            "duplicate_threshold": v.as_optional_float(
                self.duplicate_threshold, "duplicate_threshold", low=0.0, high=1.0, low_open=True
            ),
            "nan_policy": v.as_choice(self.nan_policy, "nan_policy", NAN_POLICIES),
            "categorical": v.as_choice(self.categorical, "categorical", CATEGORICAL),
        }
        pp = self.projection_params if self.projection_params is not None else {}
        if not isinstance(pp, Mapping):
            raise ValueError(f"projection_params must be a dict, got {type(pp).__name__}")
        try:
            frozen = {str(k): _freeze(x, f"projection_params[{k!r}]") for k, x in pp.items()}
        except TypeError as err:
            raise ValueError(str(err)) from None
        checked["projection_params"] = _FrozenDict(frozen)
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    def replace(self, **changes: Any) -> AutoParams:
        """A copy with some fields changed (and checked again)."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise TypeError(f"AutoParams has no field(s) {unknown}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain JSON values."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for k in ("projection_params", "transforms", "scalings"):
            d[k] = dict(d[k])
        if not isinstance(self.exclude_positions, bool):
            d["exclude_positions"] = list(self.exclude_positions)
        return js.to_jsonable(d, "params")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "params") -> AutoParams:
        """Parameters saved by :meth:`to_dict`; unknown keys or bad values raise ``ValueError``."""
        if not isinstance(d, Mapping):
            raise js.SchemaError(f"{where} must be a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise js.SchemaError(f"{where} has unknown key(s) {unknown}")
        kwargs = dict(d)
        for k in ("bandwidth", "exclude_positions"):
            if isinstance(kwargs.get(k), list):
                kwargs[k] = tuple(kwargs[k])
        try:
            return cls(**kwargs)
        except ValueError as err:
            raise js.SchemaError(f"{where}: {err}") from None


def _column_map(m: Any, name: str, allowed: Sequence[Any]) -> _FrozenDict:
    """A per-column option as a read-only ``{column: value}`` dict."""
    m = {} if m is None else m
    if not isinstance(m, Mapping):
        raise ValueError(f"{name} must be a dict of column -> value, got {type(m).__name__}")
    out = {}
    for k, val in m.items():
        if not isinstance(k, str):
            raise ValueError(f"{name}: column names must be strings, got {k!r}")
        out[k] = v.as_choice(val, f"{name}[{k!r}]", allowed)
    return _FrozenDict(out)


def _check_positions(value: Any) -> bool | tuple[str, ...]:
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, str) or not isinstance(value, Sequence | tuple | list):
        raise ValueError(f"exclude_positions must be True, False or a list of column names, got {value!r}")
    if not all(isinstance(c, str) for c in value):
        raise ValueError(f"exclude_positions: column names must be strings, got {list(value)!r}")
    return tuple(value)


class _FrozenDict(dict):
    """A dict that refuses changes and hashes by content (for frozen dataclasses)."""

    def _readonly(self, *args: Any, **kwargs: Any) -> None:
        raise TypeError("AutoParams fields are read-only: use AutoParams.replace")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = _readonly  # type: ignore[assignment]

    def __hash__(self) -> int:  # type: ignore[override]
        return hash(tuple(sorted(self.items())))

    def __reduce__(self) -> Any:
        return (_FrozenDict, (dict(self),))
