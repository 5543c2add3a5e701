"""Transfer functions: per-segment attributes -> RGBA.

Three kinds, each evaluating to an ``(n, 4)`` float32 RGBA array aligned with the
segments it is given (straight, not premultiplied, alpha in [0, 1]):

* :class:`TransferFunction1D` - one attribute -> a colormap and a piecewise-linear
  opacity over the attribute's range (paper section 3.1).
* :class:`TransferFunction2D` - two attributes; opacity is the product of the two
  axes' piecewise-linear opacities, colour is a fixed mix of the two axes' colormaps
  (see :class:`TransferFunction2D` for the exact rule).
* :class:`AutoTransferFunction` - the density-based automatic one (section 3.2):
  ``C = sigma * C_peak + (1 - sigma) * C_valley`` and ``alpha = alpha_peak * alpha(sigma)``.

Segments without attributes (a NaN value, or no Morse-Smale peak) are transparent.
Every transfer function saves to JSON and loads back exactly (floats are written with
``repr`` precision, so a round trip is bit-identical).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np

from . import _serialize as js
from . import _validate as v

__all__ = [
    "COLORMAPS",
    "DEFAULT_COLORMAP",
    "DEFAULT_COLORMAPS_2D",
    "AutoTransferFunction",
    "Colormap",
    "PiecewiseLinear",
    "TransferFunction1D",
    "TransferFunction2D",
    "categorical_palette",
    "finite_range",
    "load_transfer_function",
    "transfer_function_from_dict",
]

# Named colormaps as evenly spaced control colours, interpolated linearly in RGB. The
# published perceptual maps (viridis family by van der Walt & Smith; Moreland's coolwarm as
# matplotlib has it) are read whole from the ``cmap`` package (256 colours: napari's own
# viridis to 1e-5) on first use; the ramps are two colours.
_RAMPS: dict[str, tuple[str, ...]] = {
    "gray": ("#000000", "#ffffff"),
    "red": ("#000000", "#ff0000"),
    "green": ("#000000", "#00ff00"),
    "blue": ("#000000", "#0000ff"),
}
_PUBLISHED: dict[str, str] = {
    "viridis": "viridis",
    "magma": "magma",
    "inferno": "inferno",
    "plasma": "plasma",
    "cividis": "cividis",
    "coolwarm": "matplotlib:coolwarm",
}
_ORDER = ("viridis", "magma", "inferno", "plasma", "cividis", "gray", "coolwarm", "red", "green", "blue")


class _Colormaps(Mapping[str, tuple]):
    """Name -> control colours (hex strings or RGB triples in [0, 1])."""

    def __init__(self) -> None:
        self._published: dict[str, tuple[tuple[float, float, float], ...]] = {}

    def __getitem__(self, name: str) -> tuple:
        if name in _RAMPS:
            return _RAMPS[name]
        if name not in _PUBLISHED:
            raise KeyError(name)
        if name not in self._published:
            import cmap  # lazily: the package's catalogue loads on first use

            lut = np.asarray(cmap.Colormap(_PUBLISHED[name]).lut(256), dtype=np.float64)[:, :3]
            self._published[name] = tuple((float(r), float(g), float(b)) for r, g, b in lut)
        return self._published[name]

    def __iter__(self) -> Any:
        return iter(_ORDER)

    def __len__(self) -> int:
        return len(_ORDER)


#: the named colormaps (see :class:`Colormap`): name -> control colours
COLORMAPS: Mapping[str, tuple] = _Colormaps()
#: the colormap of a :class:`TransferFunction1D` that names none
DEFAULT_COLORMAP = "viridis"
#: the colormaps (x, y) of a :class:`TransferFunction2D` that names none
DEFAULT_COLORMAPS_2D: tuple[str, str] = ("blue", "red")

_NAMED = {
    "black": "#000000",
    "white": "#ffffff",
    "red": "#ff0000",
    "green": "#00ff00",
    "blue": "#0000ff",
    "yellow": "#ffff00",
    "cyan": "#00ffff",
    "magenta": "#ff00ff",
    "gray": "#808080",
    "grey": "#808080",
    "lightgray": "#d9d9d9",
    "lightgrey": "#d9d9d9",
    "orange": "#ff8000",
}

# The first colours of the categorical palette (distinct hues at similar lightness,
# red-green pairs kept apart); later peaks get golden-angle hues.
_PALETTE = (
    "#e6194b",
    "#3cb44b",
    "#4363d8",
    "#f58231",
    "#911eb4",
    "#42d4f4",
    "#f032e6",
    "#bfef45",
    "#469990",
    "#9a6324",
    "#800000",
    "#000075",
    "#808000",
    "#ffe119",
    "#dcbeff",
    "#aaffc3",
)

DEFAULT_VALLEY_COLOR = (0.85, 0.85, 0.85)


def _to_rgb(color: Any) -> np.ndarray:
    """One colour (hex string, name, or 3/4 floats in [0, 1]) -> (3,) float64."""
    if isinstance(color, str):
        s = _NAMED.get(color.lower(), color)
        if not (s.startswith("#") and len(s) in (7, 9)):
            raise ValueError(
                f"unknown colour {color!r}: use a hex string like '#ff8000', "
                f"a name in {sorted(_NAMED)}, or an RGB triple"
            )
        try:
            return np.array([int(s[k : k + 2], 16) / 255.0 for k in (1, 3, 5)])
        except ValueError:
            raise ValueError(f"bad hex colour {color!r}") from None
    arr = np.asarray(color, dtype=np.float64).ravel()
    if arr.size not in (3, 4) or not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > 1:
        raise ValueError(f"colour {color!r} must be 3 or 4 numbers in [0, 1]")
    return arr[:3].copy()


def categorical_palette(n: int) -> np.ndarray:
    """``n`` visually distinct RGB colours, ``(n, 3)`` float64 in [0, 1].

    The first 16 come from a fixed list of distinct hues; further ones are spread by
    the golden angle in hue (HSV with full value, alternating saturation).
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    base = np.array([_to_rgb(c) for c in _PALETTE])
    if n <= len(base):
        return base[:n].copy()
    k = np.arange(n - len(base))
    h = (0.1 + k * 0.618033988749895) % 1.0
    s = np.where(k % 2 == 0, 0.75, 0.5)
    extra = _hsv_to_rgb(h, s, np.full_like(h, 0.95))
    return np.vstack([base, extra])


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    i = np.floor(h * 6.0).astype(int) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    table = np.stack([np.stack(c, -1) for c in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))])
    return table[i, np.arange(h.size)]


@dataclass(frozen=True)
class Colormap:
    """Colours at evenly spaced positions in [0, 1], interpolated linearly in RGB.

    Parameters
    ----------
    colors : (k, 3) float64
        Control colours, k >= 1; position of colour j is j / (k - 1).
    name : str
        A name from :data:`COLORMAPS`, or ``"custom"``.
    """

    colors: np.ndarray
    name: str = "custom"

    @classmethod
    def make(cls, spec: str | Sequence[Any] | Colormap) -> Colormap:
        """A colormap from a name in :data:`COLORMAPS`, a list of colours, or a Colormap."""
        if isinstance(spec, Colormap):
            return spec
        if isinstance(spec, str):
            if spec not in COLORMAPS:
                raise ValueError(
                    f"unknown colormap {spec!r}; available: {sorted(COLORMAPS)}, or pass a list of colours"
                )
            return cls(np.array([_to_rgb(c) for c in COLORMAPS[spec]]), spec)
        colors = [_to_rgb(c) for c in spec]
        if not colors:
            raise ValueError("a colormap needs at least one colour")
        return cls(np.array(colors), "custom")

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Colours at positions ``t`` (clipped to [0, 1]); ``(n,) -> (n, 3)`` float64."""
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
        k = len(self.colors)
        if k == 1:
            return np.broadcast_to(self.colors[0], t.shape + (3,)).copy()
        pos = np.linspace(0.0, 1.0, k)
        return np.stack([np.interp(t, pos, self.colors[:, c]) for c in range(3)], axis=-1)

    def to_dict(self) -> dict:
        if self.name in COLORMAPS:
            return {"name": self.name}
        return {"colors": self.colors.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Colormap:
        if "name" in d:
            return cls.make(d["name"])
        if "colors" not in d:
            raise ValueError("a saved colormap needs 'name' or 'colors'")
        return cls.make(d["colors"])

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Colormap) and self.name == other.name and np.array_equal(self.colors, other.colors)


@dataclass(frozen=True)
class PiecewiseLinear:
    """A piecewise-linear function on [0, 1] given by control points.

    Parameters
    ----------
    points : (k, 2) float64
        ``(x, y)`` pairs, x strictly increasing in [0, 1], y in [0, 1]. Constant
        beyond the first and last point.
    """

    points: np.ndarray

    @classmethod
    def make(cls, spec: OpacityLike) -> PiecewiseLinear:
        if isinstance(spec, PiecewiseLinear):
            return spec
        if isinstance(spec, str):
            raise ValueError(f"opacity must be a number or (x, alpha) points, got {spec!r}")
        if np.isscalar(spec):
            a = v.as_float(spec, "opacity", 0.0, 1.0)
            spec = [(0.0, a), (1.0, a)]
        pts = np.asarray(spec, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1:
            raise ValueError(f"opacity points must be a list of (x, alpha) pairs, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("opacity points must be finite")
        if pts[:, 0].min() < 0 or pts[:, 0].max() > 1 or pts[:, 1].min() < 0 or pts[:, 1].max() > 1:
            raise ValueError("opacity points must have x and alpha in [0, 1]")
        if np.any(np.diff(pts[:, 0]) <= 0):
            raise ValueError("opacity points must have strictly increasing x")
        return cls(pts.copy())

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(x, dtype=np.float64), self.points[:, 0], self.points[:, 1])

    def to_list(self) -> list:
        return self.points.tolist()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PiecewiseLinear) and np.array_equal(self.points, other.points)


class _JsonMixin:
    """``to_json`` and ``save`` for classes with ``to_dict``."""

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    def to_json(self) -> str:
        """:meth:`to_dict` as a JSON string."""
        return json.dumps(self.to_dict(), allow_nan=False)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the transfer function as JSON; :func:`load_transfer_function` reads it back.

        The file is written atomically: a failed save leaves any previous file intact.
        """
        js.write_document(path, self.to_dict(), indent=1)


def _as_optional_range(value: Any, name: str) -> tuple[float, float] | None:
    return None if value is None else v.as_range(value, name)


def _points(value: Any, where: str) -> Any:
    if not isinstance(value, list):
        raise js.SchemaError(f"{where} must be a list of (x, alpha) pairs, got {type(value).__name__}")
    try:
        return PiecewiseLinear.make(value)
    except (TypeError, ValueError) as err:
        raise js.SchemaError(f"{where}: {err}") from None


def _colormap(value: Any, where: str) -> Colormap:
    if not isinstance(value, dict):
        raise js.SchemaError(f"{where} must be a JSON object, got {type(value).__name__}")
    try:
        return Colormap.from_dict(value)
    except (TypeError, ValueError, KeyError) as err:
        raise js.SchemaError(f"{where}: {err}") from None


def _opt_range(value: Any, where: str) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        return v.as_range(value, where)
    except ValueError as err:
        raise js.SchemaError(str(err)) from None


def _table_column(table: Any, name: str) -> np.ndarray:
    """A numeric column as float64 from a SegmentTable or a DataFrame."""
    if hasattr(table, "column") and hasattr(table, "ids"):
        return np.asarray(table.column(name), dtype=np.float64)
    import pandas as pd

    if isinstance(table, pd.DataFrame):
        if name not in table.columns:
            raise ValueError(f"attribute {name!r} not in the table; columns: {list(table.columns)}")
        col = table[name]
        # booleans count as 0/1, as in SegmentTable.numeric_columns
        if not (pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col)):
            raise ValueError(f"attribute {name!r} is not numeric (dtype {col.dtype})")
        return col.to_numpy(dtype=np.float64, na_value=np.nan)
    raise TypeError("table must be a SegmentTable or a pandas DataFrame")


def finite_range(values: np.ndarray) -> tuple[float, float]:
    """The finite min and max of ``values`` (NaN and +-inf left out); (0, 1) without any.

    The default range of a transfer function's attribute, and of the widget's plots.

    Examples
    --------
    >>> finite_range(np.array([2.0, np.nan, -np.inf, 5.0])), finite_range(np.array([np.nan]))
    ((2.0, 5.0), (0.0, 1.0))
    """
    finite = np.asarray(values)[np.isfinite(values)]
    return (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)


def _normalise(values: np.ndarray, value_range: RangeLike) -> tuple[np.ndarray, tuple[float, float]]:
    if value_range is None:
        lo, hi = finite_range(values)
    else:
        lo, hi = (float(v) for v in value_range)
        if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
            raise ValueError(f"range must be two finite numbers lo <= hi, got {value_range!r}")
    span = hi - lo
    t = (values - lo) / span if span > 0 else np.zeros_like(values)
    return t, (lo, hi)


#: what a colormap argument accepts: a name in :data:`COLORMAPS`, a list of colours, or a Colormap
ColormapLike = str | Sequence[Any] | Colormap
#: what an opacity argument accepts: one opacity, (x, alpha) control points (a list or a (k, 2)
#: array), or a PiecewiseLinear
OpacityLike = float | Sequence[Sequence[float]] | np.ndarray | PiecewiseLinear
#: what a value range accepts: (lo, hi), or None for the finite min and max of the values
RangeLike = Sequence[float] | None


def _has_attributes(table: Any, n: int) -> np.ndarray:
    mask = getattr(table, "has_attributes", None)
    return np.ones(n, bool) if mask is None else np.asarray(mask, bool)


@dataclass(frozen=True)
class TransferFunction1D(_JsonMixin):
    """One attribute -> colormap + piecewise-linear opacity (paper section 3.1).

    Parameters
    ----------
    attribute : str
        Numeric column of the segment table.
    colormap : str or sequence of colours
        A name in :data:`COLORMAPS` or a list of colours.
    opacity : sequence of (x, alpha)
        Piecewise-linear opacity over the attribute's range, x in [0, 1]
        (0 = ``range[0]``, 1 = ``range[1]``); default fully opaque.
    range : (lo, hi), optional
        Attribute values mapped to 0 and 1; default the finite min and max.

    Examples
    --------
    Over the range 0 .. 10 the "gray" colormap gives ``(t, t, t)`` and the opacity ramp
    ``t``, with ``t = value / 10``; a missing value is transparent:

    >>> import pandas as pd
    >>> df = pd.DataFrame({"volume": [0.0, 5.0, 10.0, np.nan]})
    >>> tf = TransferFunction1D("volume", "gray", opacity=[(0, 0), (1, 1)])
    >>> tf.evaluate(df)
    array([[0. , 0. , 0. , 0. ],
           [0.5, 0.5, 0.5, 0.5],
           [1. , 1. , 1. , 1. ],
           [0. , 0. , 0. , 0. ]], dtype=float32)
    >>> TransferFunction1D("volume", "gray", range=(0, 20)).evaluate(df)[:, 0].tolist()
    [0.0, 0.25, 0.5, 0.0]
    >>> TransferFunction1D.from_dict(tf.to_dict()) == tf  # JSON round trip
    True
    """

    attribute: str
    colormap: ColormapLike = field(default_factory=lambda: Colormap.make(DEFAULT_COLORMAP))
    opacity: OpacityLike = field(default_factory=lambda: PiecewiseLinear.make(1.0))
    range: RangeLike = None

    def __post_init__(self) -> None:
        if not isinstance(self.attribute, str):
            raise ValueError(f"attribute must be a column name (str), got {self.attribute!r}")
        object.__setattr__(self, "colormap", Colormap.make(self.colormap))
        object.__setattr__(self, "opacity", PiecewiseLinear.make(self.opacity))
        object.__setattr__(self, "range", _as_optional_range(self.range, "range"))

    def evaluate(self, table: Any) -> np.ndarray:
        """RGBA per segment, ``(n, 4)`` float32, rows aligned with the table's rows."""
        values = _table_column(table, self.attribute)
        t, _ = _normalise(values, self.range)
        rgba = np.empty((values.size, 4), np.float32)
        rgba[:, :3] = Colormap.make(self.colormap)(t)
        rgba[:, 3] = PiecewiseLinear.make(self.opacity)(t)
        invalid = ~np.isfinite(values) | ~_has_attributes(table, values.size)
        rgba[invalid] = 0.0
        return rgba

    def to_dict(self) -> dict[str, Any]:
        """The transfer function as a JSON document."""
        return js.make_document(
            "transfer-1d",
            {
                "attribute": self.attribute,
                "colormap": Colormap.make(self.colormap).to_dict(),
                "opacity": PiecewiseLinear.make(self.opacity).to_list(),
                "range": None if self.range is None else list(self.range),
            },
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "transfer function") -> TransferFunction1D:
        d = js.check_document(d, ["transfer-1d"])
        return cls(
            js.get(d, "attribute", "str", where=where),
            _colormap(js.get(d, "colormap", "dict", where=where), f"{where}['colormap']"),
            _points(js.get(d, "opacity", "list", where=where), f"{where}['opacity']"),
            _opt_range(d.get("range"), f"{where}['range']"),
        )


@dataclass(frozen=True)
class TransferFunction2D(_JsonMixin):
    """Two attributes -> colour and opacity (paper section 3.1).

    With ``u`` and ``v`` the two attributes normalised to [0, 1] over their ranges:

    * opacity ``alpha = opacity_x(u) * opacity_y(v)`` (the per-axis opacities multiplied);
    * colour ``C = (1 - mix) * colormap_x(u) + mix * colormap_y(v)`` (the two axes'
      colormaps interpolated with a fixed weight; ``mix = 0.5`` weighs both equally,
      0 or 1 reduces to a 1D colouring by one axis with the other's opacity).

    Parameters
    ----------
    attributes : (str, str)
    colormaps : (colormap, colormap)
    opacities : (points, points)
    ranges : ((lo, hi) | None, (lo, hi) | None)
    mix : float in [0, 1]

    Examples
    --------
    ``u = (0, 0.5, 1)`` and ``v = (0, 1, 0.5)``; "red" gives ``(u, 0, 0)`` and "blue"
    ``(0, 0, v)``, mixed half and half; the opacity is ``u * 1``:

    >>> import pandas as pd
    >>> df = pd.DataFrame({"a": [0.0, 1.0, 2.0], "b": [10.0, 30.0, 20.0]})
    >>> tf = TransferFunction2D(("a", "b"), ("red", "blue"), opacities=([(0, 0), (1, 1)], 1.0))
    >>> tf.evaluate(df)
    array([[0.  , 0.  , 0.  , 0.  ],
           [0.25, 0.  , 0.5 , 0.5 ],
           [0.5 , 0.  , 0.25, 1.  ]], dtype=float32)
    """

    attributes: Sequence[str]
    colormaps: Sequence[ColormapLike] = field(
        default_factory=lambda: tuple(Colormap.make(name) for name in DEFAULT_COLORMAPS_2D)
    )
    opacities: Sequence[OpacityLike] = field(
        default_factory=lambda: (PiecewiseLinear.make(1.0), PiecewiseLinear.make(1.0))
    )
    ranges: Sequence[RangeLike] = (None, None)
    mix: float = 0.5

    def __post_init__(self) -> None:
        attrs = tuple(self.attributes) if not isinstance(self.attributes, str) else (self.attributes,)
        if len(attrs) != 2 or not all(isinstance(a, str) for a in attrs):
            raise ValueError(f"attributes must be two column names, got {self.attributes!r}")
        for name, value in (("colormaps", self.colormaps), ("opacities", self.opacities), ("ranges", self.ranges)):
            if isinstance(value, str) or len(value) != 2:
                raise ValueError(f"{name} must have two entries (one per attribute), got {value!r}")
        object.__setattr__(self, "attributes", attrs)
        object.__setattr__(self, "colormaps", tuple(Colormap.make(c) for c in self.colormaps))
        object.__setattr__(self, "opacities", tuple(PiecewiseLinear.make(o) for o in self.opacities))
        object.__setattr__(
            self, "ranges", tuple(_as_optional_range(r, f"ranges[{i}]") for i, r in enumerate(self.ranges))
        )
        object.__setattr__(self, "mix", v.as_float(self.mix, "mix", 0.0, 1.0))

    def evaluate(self, table: Any) -> np.ndarray:
        """RGBA per segment, ``(n, 4)`` float32, rows aligned with the table's rows."""
        a = _table_column(table, self.attributes[0])
        b = _table_column(table, self.attributes[1])
        u, _ = _normalise(a, self.ranges[0])
        v, _ = _normalise(b, self.ranges[1])
        rgba = np.empty((a.size, 4), np.float32)
        cx, cy = (Colormap.make(c) for c in self.colormaps)
        ox, oy = (PiecewiseLinear.make(o) for o in self.opacities)
        rgba[:, :3] = (1.0 - self.mix) * cx(u) + self.mix * cy(v)
        rgba[:, 3] = ox(u) * oy(v)
        invalid = ~np.isfinite(a) | ~np.isfinite(b) | ~_has_attributes(table, a.size)
        rgba[invalid] = 0.0
        return rgba

    def to_dict(self) -> dict[str, Any]:
        """The transfer function as a JSON document."""
        return js.make_document(
            "transfer-2d",
            {
                "attributes": list(self.attributes),
                "colormaps": [Colormap.make(c).to_dict() for c in self.colormaps],
                "opacities": [PiecewiseLinear.make(o).to_list() for o in self.opacities],
                "ranges": [None if r is None else list(r) for r in self.ranges],
                "mix": self.mix,
            },
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "transfer function") -> TransferFunction2D:
        d = js.check_document(d, ["transfer-2d"])
        attrs = js.get_list(d, "attributes", _str_item, where=where, length=2)
        cmaps = js.get_list(d, "colormaps", _colormap, where=where, length=2)
        opac = js.get_list(d, "opacities", _points, where=where, length=2)
        ranges = js.get_list(d, "ranges", _opt_range, where=where, length=2)
        try:
            mix = v.as_float(js.get(d, "mix", "number", where=where), f"{where}['mix']", 0.0, 1.0)
        except ValueError as err:
            raise js.SchemaError(str(err)) from None
        return cls((attrs[0], attrs[1]), (cmaps[0], cmaps[1]), (opac[0], opac[1]), (ranges[0], ranges[1]), mix)


@dataclass(frozen=True)
class AutoTransferFunction(_JsonMixin):
    """The density-based automatic transfer function (paper section 3.2).

    For a segment with geodesic factor ``sigma`` whose streamline reaches peak ``p``:
    ``C = sigma * peak_colors[p] + (1 - sigma) * valley_color`` and
    ``alpha = peak_opacity[p] * sigma_opacity(sigma)``.

    Parameters
    ----------
    peak_colors : (m, 3) float64
        One colour per Morse-Smale peak (default :func:`categorical_palette`).
    peak_opacity : (m,) float64
        One opacity per peak, in [0, 1].
    valley_color : (3,) float64
        One colour for all valleys; default a neutral light grey.
    sigma_opacity : (k, 2) control points
        The 1D opacity ``alpha(sigma)``, piecewise linear on [0, 1].

    Examples
    --------
    A red and a half-opaque blue peak over white valleys, ``alpha(sigma) = sigma``:

    >>> tf = AutoTransferFunction(["red", "blue"], [1.0, 0.5], valley_color="white")
    >>> sigma = np.array([1.0, 0.5, 0.25, np.nan])
    >>> tf.evaluate(sigma, np.array([0, 1, 0, 0]))
    array([[1.  , 0.  , 0.  , 1.  ],
           [0.5 , 0.5 , 1.  , 0.25],
           [1.  , 0.75, 0.75, 0.25],
           [0.  , 0.  , 0.  , 0.  ]], dtype=float32)
    """

    peak_colors: np.ndarray
    peak_opacity: np.ndarray
    valley_color: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_VALLEY_COLOR))
    sigma_opacity: PiecewiseLinear = field(default_factory=lambda: PiecewiseLinear.make([(0.0, 0.0), (1.0, 1.0)]))

    def __post_init__(self) -> None:
        colors = np.array([_to_rgb(c) for c in self.peak_colors]).reshape(-1, 3)
        opacity = np.asarray(self.peak_opacity, dtype=np.float64).reshape(-1)
        if opacity.size != len(colors):
            raise ValueError(f"peak_opacity has {opacity.size} values for {len(colors)} peak colours")
        if opacity.size and (not np.all(np.isfinite(opacity)) or opacity.min() < 0 or opacity.max() > 1):
            raise ValueError("peak_opacity must be in [0, 1]")
        object.__setattr__(self, "peak_colors", colors)
        object.__setattr__(self, "peak_opacity", opacity.copy())
        object.__setattr__(self, "valley_color", _to_rgb(self.valley_color))
        object.__setattr__(self, "sigma_opacity", PiecewiseLinear.make(self.sigma_opacity))

    @classmethod
    def default(cls, n_peaks: int, **kw: Any) -> AutoTransferFunction:
        """Distinct colours and full opacity for ``n_peaks`` peaks."""
        return cls(categorical_palette(n_peaks), np.ones(n_peaks), **kw)

    @property
    def n_peaks(self) -> int:
        return len(self.peak_colors)

    def replace(self, **changes: Any) -> AutoTransferFunction:
        """A copy with some fields changed (and checked again)."""
        d: dict[str, Any] = {
            "peak_colors": self.peak_colors,
            "peak_opacity": self.peak_opacity,
            "valley_color": self.valley_color,
            "sigma_opacity": self.sigma_opacity,
        }
        d.update(changes)
        return AutoTransferFunction(**d)

    def with_peak(self, peak: int, color: Any = None, opacity: float | None = None) -> AutoTransferFunction:
        """A copy with one peak's colour and/or opacity changed."""
        if not 0 <= peak < self.n_peaks:
            raise ValueError(f"peak must be in [0, {self.n_peaks}), got {peak}")
        colors, alphas = self.peak_colors.copy(), self.peak_opacity.copy()
        if color is not None:
            colors[peak] = _to_rgb(color)
        if opacity is not None:
            alphas[peak] = opacity
        return self.replace(peak_colors=colors, peak_opacity=alphas)

    def evaluate(self, sigma: np.ndarray, peak: np.ndarray) -> np.ndarray:
        """RGBA per segment.

        Parameters
        ----------
        sigma : (n,) float
            Geodesic interpolation factor in [0, 1]; NaN = no attributes.
        peak : (n,) int
            Index of the peak each segment's streamline reaches; -1 = none.

        Returns
        -------
        (n, 4) float32 RGBA; transparent where ``peak < 0`` or ``sigma`` is NaN.
        """
        sigma = np.asarray(sigma, dtype=np.float64)
        peak = np.asarray(peak, dtype=np.int64)
        if sigma.shape != peak.shape or sigma.ndim != 1:
            raise ValueError(f"sigma and peak must be 1D of equal length, got {sigma.shape} and {peak.shape}")
        if peak.size and peak.max(initial=-1) >= self.n_peaks:
            raise ValueError(f"peak index {int(peak.max())} out of range for {self.n_peaks} peaks")
        rgba = np.zeros((sigma.size, 4), np.float32)
        if self.n_peaks == 0:
            return rgba
        from ._transfer_kernels import auto_rgba  # numba: one pass, 1e6 segments in a few ms

        points = self.sigma_opacity.points
        auto_rgba(
            sigma.size,
            np.ascontiguousarray(sigma),
            np.ascontiguousarray(peak),
            np.ascontiguousarray(self.peak_colors, dtype=np.float64),
            np.ascontiguousarray(self.peak_opacity, dtype=np.float64),
            np.ascontiguousarray(self.valley_color, dtype=np.float64),
            np.ascontiguousarray(points[:, 0]),
            np.ascontiguousarray(points[:, 1]),
            rgba,
        )
        return rgba

    def to_dict(self) -> dict[str, Any]:
        """The transfer function as a JSON document."""
        return js.make_document(
            "transfer-auto",
            {
                "peak_colors": self.peak_colors.tolist(),
                "peak_opacity": self.peak_opacity.tolist(),
                "valley_color": self.valley_color.tolist(),
                "sigma_opacity": self.sigma_opacity.to_list(),
            },
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "transfer function") -> AutoTransferFunction:
        d = js.check_document(d, ["transfer-auto"])
        colors = js.get(d, "peak_colors", "list", where=where)
        opacity = js.get(d, "peak_opacity", "list", where=where)
        try:
            return cls(
                np.array(colors, dtype=np.float64).reshape(-1, 3),
                np.array(opacity, dtype=np.float64),
                np.array(js.get(d, "valley_color", "list", where=where), dtype=np.float64),
                _points(js.get(d, "sigma_opacity", "list", where=where), f"{where}['sigma_opacity']"),
            )
        except (TypeError, ValueError) as err:
            if isinstance(err, js.SchemaError):
                raise
            raise js.SchemaError(f"{where}: {err}") from None

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, AutoTransferFunction)
            and np.array_equal(self.peak_colors, other.peak_colors)
            and np.array_equal(self.peak_opacity, other.peak_opacity)
            and np.array_equal(self.valley_color, other.valley_color)
            and self.sigma_opacity == other.sigma_opacity
        )


def _str_item(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise js.SchemaError(f"{where} must be a column name (str), got {value!r}")
    return value


TransferFunction = Union["TransferFunction1D", "TransferFunction2D", "AutoTransferFunction"]

_KINDS: dict[str, Any] = {
    "transfer-1d": TransferFunction1D,
    "transfer-2d": TransferFunction2D,
    "transfer-auto": AutoTransferFunction,
}


def transfer_function_from_dict(d: Mapping[str, Any], where: str = "transfer function") -> TransferFunction:
    """Rebuild a transfer function saved with ``to_dict`` / ``to_json``.

    Raises
    ------
    ValueError
        If ``d`` is not a saved transfer function, or a key is missing or malformed (named).
    """
    doc = js.check_document(d, list(_KINDS))
    return _KINDS[doc["type"]].from_dict(doc, where)


def load_transfer_function(path: str | os.PathLike[str]) -> TransferFunction:
    """Load a transfer function saved with ``.save(path)``.

    Examples
    --------
    >>> import os, tempfile
    >>> tf = TransferFunction1D("volume", "magma", opacity=[(0, 0.1), (1, 1)])
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = os.path.join(tmp, "tf.json")
    ...     tf.save(path)
    ...     back = load_transfer_function(path)
    >>> back == tf, type(back).__name__
    (True, 'TransferFunction1D')
    """
    doc = js.read_document(path, list(_KINDS))
    try:
        return transfer_function_from_dict(doc)
    except js.SchemaError as err:
        raise js.SchemaError(f"{os.fspath(path)}: {err}") from None
