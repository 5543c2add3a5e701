"""The automatic transfer function in one call (paper section 3.2).

``attributes -> projection (n, 2) -> Gaussian KDE on a G x G grid -> Morse-Smale complex
-> geodesic (RK4 streamline) interpolation factor sigma -> RGBA``.

The stages are cached on the result: :meth:`AutoResult.recolor` re-evaluates only the
RGBA (colours, opacities, alpha(sigma)); :meth:`AutoResult.recompute` with a new bandwidth,
grid size or persistence recomputes from the density (or from the complex) on, never the
projection. Results save to JSON and load back exactly.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _serialize as js
from ..transfer import AutoTransferFunction, categorical_palette
from .params import AutoParams

log = logging.getLogger(__name__)

__all__ = ["MIN_SEGMENTS", "AutoResult", "auto_transfer_function", "load_result", "prepare_for_run"]

ProgressCallback = Callable[[str, float], None]


@dataclass(frozen=True)
class AutoResult:
    """Everything the automatic transfer function computed, aligned with ``segment_ids``.

    Attributes
    ----------
    segment_ids : (n,) uint64
        All segments of the table, in table order.
    used : (n,) bool
        Segments that entered the projection (attributes present and finite).
    embedding : (n, 2) float64
        2D projection; NaN for unused segments.
    density : DensityGrid
        KDE of the embedding on a G x G grid (``density.values[i, j]`` at ``(x[i], y[j])``).
    complex : MorseSmaleComplex
        Peaks (maxima), valleys (minima), saddles and manifolds of the density.
    peak, valley : (n,) int64
        Index of the maximum / minimum each segment's streamline reaches; -1 if unused.
    sigma : (n,) float64
        ``d_valley / (d_peak + d_valley)`` in [0, 1]; NaN if unused.
    d_peak, d_valley : (n,) float64
        Arc lengths (embedding units) to the peak and the valley.
    transfer : AutoTransferFunction
        Colours and opacities of the peaks, valley colour and alpha(sigma).
    rgba : (n, 4) float32
        ``transfer`` evaluated per segment; transparent where unused.
    attributes : list of str
        Columns (after encoding) that entered the projection.
    params : AutoParams
        The parameters of the run (method, grid_size, bandwidth, persistence, ...).
    preparation : Preparation or None
        What the attribute preparation did with each column, and why
        (:func:`~napari_volume_puzzle.data.prepare.prepare_attributes`); None for a result
        loaded from a file of format 2 or older.
    timings : dict
        Seconds per stage of the run that made this result.

    Examples
    --------
    Three clusters of 100 segments each, 10 apart with unit spread, in two attributes:

    >>> import numpy as np, pandas as pd
    >>> rng = np.random.default_rng(0)
    >>> xy = np.repeat([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], 100, axis=0) + rng.normal(size=(300, 2))
    >>> table = pd.DataFrame({"label": np.arange(1, 301), "a": xy[:, 0], "b": xy[:, 1]})
    >>> res = auto_transfer_function(table, method="pca", grid_size=64)
    >>> res.n_peaks, res.attributes, res.rgba.shape
    (3, ['a', 'b'], (300, 4))
    >>> peaks = res.peak.reshape(3, 100)  # one row per cluster
    >>> bool((peaks == peaks[:, :1]).all()), sorted(peaks[:, 0].tolist())  # one peak each
    (True, [0, 1, 2])
    >>> bool(np.all(res.sigma == res.d_valley / (res.d_peak + res.d_valley)))
    True
    """

    segment_ids: np.ndarray
    used: np.ndarray
    embedding: np.ndarray
    density: Any
    complex: Any
    peak: np.ndarray
    valley: np.ndarray
    sigma: np.ndarray
    d_peak: np.ndarray
    d_valley: np.ndarray
    transfer: AutoTransferFunction
    rgba: np.ndarray
    attributes: list[str]
    params: AutoParams
    preparation: Any = None
    timings: dict[str, float] = field(default_factory=dict, compare=False)

    @property
    def n_peaks(self) -> int:
        return len(self.complex.maxima)

    @property
    def axes(self) -> tuple[str, str]:
        """Labels of the embedding's two axes.

        ``("PCA 1", "PCA 2")`` and the like for a projection; for ``method="axes"`` the two
        attributes inside their transform (``"log10(volume)"``), in the table's units.
        """
        if self.params.method == "axes" and self.preparation is not None:
            a, b = (self.preparation.axis_label(c) for c in self.attributes)
            return a, b
        name = {"pca": "PCA", "umap": "UMAP", "umap-learn": "UMAP", "tsne": "t-SNE"}.get(self.params.method, "axis")
        return f"{name} 1", f"{name} 2"

    # ------------------------------------------------------------------ cheap edits
    def recolor(self, transfer: AutoTransferFunction | None = None, **changes: Any) -> AutoResult:
        """Re-evaluate the RGBA with a new transfer function (or changed fields of it).

        ``changes`` are fields of :class:`AutoTransferFunction` (``peak_colors``,
        ``peak_opacity``, ``valley_color``, ``sigma_opacity``). Nothing else is recomputed.

        Examples
        --------
        >>> import numpy as np, pandas as pd
        >>> rng = np.random.default_rng(0)
        >>> xy = np.repeat([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], 100, axis=0) + rng.normal(size=(300, 2))
        >>> table = pd.DataFrame({"label": np.arange(1, 301), "a": xy[:, 0], "b": xy[:, 1]})
        >>> res = auto_transfer_function(table, method="pca", grid_size=64)
        >>> flat = res.recolor(sigma_opacity=[(0.0, 0.5), (1.0, 0.5)])  # alpha(sigma) = 0.5
        >>> np.unique(flat.rgba[:, 3]).tolist(), flat.embedding is res.embedding
        ([0.5], True)

        Peak 0 in red (no green): its segments' green is the valley grey's 0.85 times
        ``1 - sigma``:

        >>> red = res.recolor(res.transfer.with_peak(0, color="red"))
        >>> on = res.peak == 0
        >>> np.allclose(red.rgba[on, 1], (1 - res.sigma[on]) * 0.85)
        True
        """
        tf = transfer if transfer is not None else self.transfer
        if changes:
            tf = tf.replace(**changes)
        if tf.n_peaks != self.n_peaks:
            raise ValueError(f"transfer function has {tf.n_peaks} peaks, the complex has {self.n_peaks}")
        return dataclasses.replace(self, transfer=tf, rgba=tf.evaluate(self.sigma, self.peak))

    def recompute(
        self,
        *,
        bandwidth: Any = None,
        grid_size: int | None = None,
        persistence: float | None = None,
        interpolation: str | None = None,
        progress: ProgressCallback | None = None,
    ) -> AutoResult:
        """Recompute from the density on (bandwidth, grid size) or from the complex on
        (persistence, interpolation), reusing the projection.

        Examples
        --------
        >>> import numpy as np, pandas as pd
        >>> rng = np.random.default_rng(0)
        >>> xy = np.repeat([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], 100, axis=0) + rng.normal(size=(300, 2))
        >>> table = pd.DataFrame({"label": np.arange(1, 301), "a": xy[:, 0], "b": xy[:, 1]})
        >>> res = auto_transfer_function(table, method="pca", grid_size=64)
        >>> one = res.recompute(persistence=1.0)  # only the global maximum survives
        >>> one.n_peaks, one.params.persistence, np.array_equal(one.embedding, res.embedding)
        (1, 1.0, True)
        >>> res.recompute(grid_size=32).density.values.shape
        (32, 32)
        """
        changes = {
            key: value
            for key, value in (
                ("bandwidth", bandwidth),
                ("grid_size", grid_size),
                ("persistence", persistence),
                ("interpolation", interpolation),
            )
            if value is not None
        }
        p = self.params.replace(**changes)
        density = self.density if (bandwidth is None and grid_size is None) else None
        return _from_embedding(
            self.segment_ids,
            self.used,
            self.embedding,
            self.attributes,
            p,
            transfer=self.transfer,
            density=density,
            progress=progress,
            preparation=self.preparation,
        )

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        """The whole result as a JSON document (plain JSON values)."""
        enc = js.encode_array
        return js.make_document(
            "auto-result",
            {
                "segment_ids": [int(i) for i in self.segment_ids.tolist()],
                "used": enc(self.used),
                "embedding": enc(self.embedding),
                "density": _enc_dataclass(self.density),
                "complex": _enc_dataclass(self.complex),
                "peak": enc(self.peak),
                "valley": enc(self.valley),
                "sigma": enc(self.sigma),
                "d_peak": enc(self.d_peak),
                "d_valley": enc(self.d_valley),
                "transfer": self.transfer.to_dict(),
                "rgba": enc(self.rgba),
                "attributes": list(self.attributes),
                "params": self.params.to_dict(),
                "preparation": None if self.preparation is None else self.preparation.to_dict(),
            },
        )

    def to_json(self) -> str:
        """:meth:`to_dict` as a JSON string."""
        return json.dumps(self.to_dict(), allow_nan=False)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the whole result as JSON (exact: floats keep full precision).

        The file is written atomically: a failed save leaves any previous file intact.
        :func:`load_result` reads it back.

        Examples
        --------
        >>> import numpy as np, pandas as pd
        >>> rng = np.random.default_rng(0)
        >>> xy = np.repeat([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], 100, axis=0) + rng.normal(size=(300, 2))
        >>> table = pd.DataFrame({"label": np.arange(1, 301), "a": xy[:, 0], "b": xy[:, 1]})
        >>> res = auto_transfer_function(table, method="pca", grid_size=64)
        >>> import os, tempfile
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     path = os.path.join(tmp, "result.json")
        ...     res.save(path)
        ...     back = load_result(path)
        >>> np.array_equal(back.sigma, res.sigma), np.array_equal(back.rgba, res.rgba)
        (True, True)
        >>> back.params == res.params, back.transfer == res.transfer
        (True, True)
        """
        js.write_document(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "result") -> AutoResult:
        """Rebuild a result from :meth:`to_dict`.

        Raises
        ------
        ValueError
            If a key is missing or malformed, or the arrays disagree in length (the message
            names the key).
        """
        from .density import DensityGrid
        from .morse import MorseSmaleComplex

        d = js.check_document(d, ["auto-result"])
        ids = js.get(d, "segment_ids", "list", where=where)
        try:
            segment_ids = np.array(ids, dtype=np.uint64)
        except (TypeError, ValueError, OverflowError):
            raise js.SchemaError(f"{where}['segment_ids'] must be non-negative integers") from None
        if segment_ids.ndim != 1:
            raise js.SchemaError(f"{where}['segment_ids'] must be a flat list of integers")
        n = len(segment_ids)
        arrays = {}
        for key, shape in (
            ("used", (n,)),
            ("embedding", (n, 2)),
            ("peak", (n,)),
            ("valley", (n,)),
            ("sigma", (n,)),
            ("d_peak", (n,)),
            ("d_valley", (n,)),
            ("rgba", (n, 4)),
        ):
            arr = js.get(d, key, "array", where=where)
            if arr.shape != shape:
                raise js.SchemaError(
                    f"{where}[{key!r}] has shape {arr.shape}, expected {shape} (one row per segment id)"
                )
            arrays[key] = arr
        from ..transfer import transfer_function_from_dict

        try:
            transfer = transfer_function_from_dict(js.get(d, "transfer", "dict", where=where), f"{where}['transfer']")
        except js.SchemaError as err:
            if f"{where}['transfer']" in str(err):
                raise
            raise js.SchemaError(f"{where}['transfer']: {err}") from None
        if not isinstance(transfer, AutoTransferFunction):
            raise js.SchemaError(f"{where}['transfer'] must be an automatic transfer function")
        attributes = js.get(d, "attributes", "list", where=where)
        if not all(isinstance(a, str) for a in attributes):
            raise js.SchemaError(f"{where}['attributes'] must be a list of column names")
        density = _dec_dataclass(DensityGrid, js.get(d, "density", "dict", where=where), f"{where}['density']")
        msc = _dec_dataclass(MorseSmaleComplex, js.get(d, "complex", "dict", where=where), f"{where}['complex']")
        _check_loaded(segment_ids, arrays, density, msc, transfer, where)
        from ..data.prepare import Preparation
        from .params import LEGACY_PREPARATION

        params_doc = js.get(d, "params", "dict", where=where)
        if d.get("version", 1) < 3:  # before the preparation stage: say what the run did
            params_doc = {**LEGACY_PREPARATION, **params_doc}
        prep_doc = js.get(d, "preparation", "any", where=where, optional=True)
        return cls(
            segment_ids=segment_ids,
            density=density,
            complex=msc,
            transfer=transfer,
            attributes=list(attributes),
            params=AutoParams.from_dict(params_doc, f"{where}['params']"),
            preparation=None if prep_doc is None else Preparation.from_dict(prep_doc, f"{where}['preparation']"),
            **arrays,
        )


def load_result(path: str | os.PathLike[str]) -> AutoResult:
    """Load an :class:`AutoResult` written by :meth:`AutoResult.save`.

    Raises
    ------
    ValueError
        If the file is not a saved result, is truncated, or a key is missing or malformed
        (the message names the file and the key).

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> rng = np.random.default_rng(0)
    >>> xy = np.repeat([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], 100, axis=0) + rng.normal(size=(300, 2))
    >>> table = pd.DataFrame({"label": np.arange(1, 301), "a": xy[:, 0], "b": xy[:, 1]})
    >>> res = auto_transfer_function(table, method="pca", grid_size=64)
    >>> import os, tempfile
    >>> from napari_volume_puzzle.transfer import TransferFunction1D
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     res.save(os.path.join(tmp, "result.json"))
    ...     back = load_result(os.path.join(tmp, "result.json"))
    >>> np.array_equal(back.embedding, res.embedding), back.n_peaks
    (True, 3)

    Another kind of document is refused, naming the file:

    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     TransferFunction1D("a").save(os.path.join(tmp, "tf.json"))
    ...     load_result(os.path.join(tmp, "tf.json"))
    Traceback (most recent call last):
    ...
    napari_volume_puzzle._serialize.SchemaError: ...tf.json: not a saved Volume Puzzle result (its type is 'transfer-1d'; ...)
    """
    doc = js.read_document(path, ["auto-result"])
    try:
        return AutoResult.from_dict(doc)
    except js.SchemaError as err:
        raise js.SchemaError(f"{os.fspath(path)}: {err}") from None


# ---------------------------------------------------------------------- JSON helpers
def _check_loaded(ids: np.ndarray, a: dict[str, np.ndarray], density: Any, msc: Any, transfer: Any, where: str) -> None:
    """Refuse a loaded result whose parts do not fit together (each problem names its key).

    What a computed result always satisfies: dtypes, index ranges (peaks, valleys and basins
    of the complex, extrema on the grid), sigma in [0, 1] and RGBA in [0, 1] for the used
    segments, a finite non-negative density on an increasing grid, as many peak colours as
    peaks, and the stored RGBA equal to the transfer function evaluated at sigma and peak.
    """

    def fail(key: str, text: str) -> None:
        raise js.SchemaError(f"{where}[{key!r}] {text}")

    if len(np.unique(ids)) != len(ids) or (ids == 0).any():
        fail("segment_ids", "must be distinct non-zero ids")
    kinds = {"used": "b", "peak": "iu", "valley": "iu"}
    for key, arr in a.items():
        if arr.dtype.kind not in kinds.get(key, "f"):
            fail(
                key,
                f"has dtype {arr.dtype}, expected {'booleans' if key == 'used' else 'integers' if key in kinds else 'floats'}",
            )
    used = a["used"]
    values = density.values
    if not (isinstance(values, np.ndarray) and values.ndim == 2 and min(values.shape) >= 2):
        fail("density", "values must be a 2D grid of at least 2 x 2 nodes")
    if values.dtype.kind != "f" or not (np.isfinite(values).all() and (values >= 0).all()):
        fail("density", "values must be finite and non-negative")
    for axis, key in enumerate(("x", "y")):
        nodes = np.asarray(getattr(density, key))
        if nodes.shape != (values.shape[axis],) or not (np.isfinite(nodes).all() and (np.diff(nodes) > 0).all()):
            fail("density", f"{key} must be {values.shape[axis]} finite increasing node coordinates")
    h = np.asarray(density.bandwidth)
    if h.shape != (2,) or h.dtype.kind != "f" or not (np.isfinite(h).all() and (h > 0).all()):
        fail("density", "bandwidth must be 2 positive numbers")
    counts = {}
    for key in ("maxima", "minima"):
        ext = np.asarray(getattr(msc, key))
        if ext.ndim != 2 or ext.shape[1] != 2 or ext.shape[0] < 1 or ext.dtype.kind not in "iu":
            fail("complex", f"{key} must be (m, 2) grid indices, m >= 1")
        if not ((ext >= 0) & (ext < np.array(values.shape))).all():
            fail("complex", f"{key} must lie on the density grid")
        counts[key] = ext.shape[0]
    for key, n_ext in (("ascending", counts["maxima"]), ("descending", counts["minima"])):
        basin = np.asarray(getattr(msc, key))
        if basin.shape != values.shape or basin.dtype.kind not in "iu" or not ((basin >= 0) & (basin < n_ext)).all():
            fail("complex", f"{key} must index the extrema at every node of the density grid")
    if transfer.n_peaks != counts["maxima"]:
        fail("transfer", f"has {transfer.n_peaks} peak colours for {counts['maxima']} peaks")
    for key, n_ext in (("peak", counts["maxima"]), ("valley", counts["minima"])):
        idx = a[key]
        if not ((idx[used] >= 0) & (idx[used] < n_ext)).all() or not (idx[~used] == -1).all():
            fail(key, f"must be in [0, {n_ext}) for used segments and -1 for the others")
    sigma = a["sigma"][used]
    if not ((sigma >= 0) & (sigma <= 1)).all():
        fail("sigma", "must be in [0, 1] for used segments")
    if not np.isfinite(a["embedding"][used]).all():
        fail("embedding", "must be finite for used segments")
    rgba = a["rgba"]
    if not (np.isfinite(rgba).all() and (rgba >= 0).all() and (rgba <= 1).all()):
        fail("rgba", "must be in [0, 1]")
    if not np.allclose(rgba, transfer.evaluate(a["sigma"], a["peak"]), rtol=0, atol=1e-6):
        fail("rgba", "does not match the transfer function at sigma and peak")


def _enc_dataclass(obj: Any) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(obj):
        val = getattr(obj, f.name)
        out[f.name] = (
            js.encode_array(val) if isinstance(val, np.ndarray) else {"__value__": js.to_jsonable(val, f.name)}
        )
    return out


def _dec_dataclass(cls: type, d: Mapping[str, Any], where: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    missing = sorted(names - set(d))
    if missing:
        raise js.SchemaError(f"{where} lacks the key(s) {missing}")
    kwargs: dict[str, Any] = {}
    for k in names:
        item = d[k]
        if isinstance(item, dict) and "__ndarray__" in item:
            kwargs[k] = js.decode_array(item, f"{where}[{k!r}]")
        elif isinstance(item, dict) and "__value__" in item:
            value = item["__value__"]
            kwargs[k] = tuple(value) if isinstance(value, list) else value
        else:
            raise js.SchemaError(f"{where}[{k!r}] must be an encoded array or value")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise js.SchemaError(f"{where}: {err}") from None


# ---------------------------------------------------------------------- the pipeline
def _as_table(table: Any) -> Any:
    from ..data.table import SegmentTable

    if isinstance(table, SegmentTable):
        return table
    import pandas as pd

    if isinstance(table, pd.DataFrame):
        return SegmentTable.from_dataframe(table)
    raise TypeError(f"table must be a SegmentTable or a pandas DataFrame, got {type(table).__name__}")


def auto_transfer_function(
    table: Any,
    attributes: Sequence[str] | None = None,
    method: str = "umap",
    grid_size: int = 128,
    bandwidth: str | float | Sequence[float] = "scott",
    persistence: float = 0.05,
    interpolation: str = "geodesic",
    seed: int = 0,
    *,
    transform: str = "auto",
    transforms: Mapping[str, str] | None = None,
    standardize: str | None = "auto",
    scalings: Mapping[str, str | None] | None = None,
    exclude_positions: bool | Sequence[str] = True,
    duplicate_threshold: float | None = 0.98,
    nan_policy: str = "drop",
    categorical: str = "onehot",
    projection_params: Mapping[str, Any] | None = None,
    params: AutoParams | None = None,
    transfer: AutoTransferFunction | None = None,
    progress: ProgressCallback | None = None,
) -> AutoResult:
    """Compute the density-based automatic transfer function of a segment table.

    Parameters
    ----------
    table : SegmentTable or pandas.DataFrame
        One row per segment (a DataFrame needs a ``label`` column, napari's conventions).
    attributes : sequence of str, optional
        Columns to consider; default all numeric and categorical columns (positions and
        near-duplicates are then left out by the preparation). Exactly two for
        ``method="axes"``.
    method : {"umap", "pca", "tsne", "umap-learn", "axes"}
        Projection to 2D of the prepared attributes, or ``"axes"``: the paper's other
        density input, two attributes chosen by the user used as the axes (prepared:
        transformed where the rule or ``transforms`` says, not scaled, not projected).
    grid_size : int
        Density grid is ``grid_size x grid_size`` nodes, in [16, 2048].
    bandwidth : {"scott", "silverman", "botev"} or float or (float, float)
        KDE bandwidth rule, or kernel standard deviation(s) in embedding units.
    persistence : float
        Maxima (and minima) whose persistence is below ``persistence * (max - min)`` of the
        density grid (:func:`~napari_volume_puzzle.auto.morse.morse_smale`)
        are merged into their neighbours; in [0, 1].
    interpolation : {"geodesic", "linear"}
        Arc lengths along RK4 gradient streamlines (the paper's), or straight lines.
    seed : int
        Seed of the projection (the rest is deterministic).
    transform, transforms, standardize, scalings, exclude_positions, duplicate_threshold, nan_policy, categorical
        The attribute preparation (:func:`~napari_volume_puzzle.data.prepare.prepare_attributes`):
        log/asinh of heavy-tailed attributes, robust scaling where outliers dominate,
        positions and near-duplicates left out, each decision on ``result.preparation``.
    projection_params : dict, optional
        Extra parameters of the projection (e.g. ``n_neighbors`` for UMAP).
    params : AutoParams, optional
        All of the parameters above in one object (e.g. ``result.params`` of an earlier
        run); then the individual parameter arguments must keep their defaults.
    transfer : AutoTransferFunction, optional
        Colours and opacities; default distinct colours per peak, alpha(sigma) = sigma.
    progress : callable(stage, fraction), optional
        Called as the stages complete (for a GUI progress bar).

    Returns
    -------
    AutoResult

    Raises
    ------
    ValueError
        For a bad argument (named in the message) before anything is computed, and for
        fewer than :data:`MIN_SEGMENTS` (10) segments with usable attributes.

    Examples
    --------
    >>> import napari_volume_puzzle as vp
    >>> puzzle = vp.make_sphere_puzzle(grid=12, shape=96, seed=0)
    >>> res = vp.auto_transfer_function(puzzle.features, method="pca", seed=0)
    >>> res.n_peaks >= 1 and res.sigma.shape == res.segment_ids.shape
    True
    >>> res.params.method
    'pca'

    With the default transfer function (opaque peaks, ``alpha(sigma) = sigma``) the opacity
    of each segment is its sigma:

    >>> import numpy as np
    >>> bool(np.allclose(res.rgba[res.used, 3], res.sigma[res.used]))
    True
    """
    given = AutoParams(
        method=method,
        grid_size=grid_size,
        bandwidth=bandwidth,
        persistence=persistence,
        interpolation=interpolation,
        seed=seed,
        transform=transform,
        transforms=transforms or {},
        standardize=standardize,
        scalings=scalings or {},
        exclude_positions=exclude_positions,
        duplicate_threshold=duplicate_threshold,
        nan_policy=nan_policy,
        categorical=categorical,
        projection_params=projection_params or {},
    )
    if params is None:
        params = given
    elif not isinstance(params, AutoParams):
        raise TypeError(f"params must be an AutoParams, got {type(params).__name__}")
    elif given != AutoParams():
        changed = sorted(k for k, val in given.to_dict().items() if AutoParams().to_dict()[k] != val)
        raise TypeError(f"pass either params or individual parameters, not both (got params and {changed})")
    from .projection import project

    t0 = time.perf_counter()
    tab = _as_table(table)
    fm, prep = prepare_for_run(tab, attributes, params)
    t1 = time.perf_counter()
    if progress:
        progress("attributes", 0.05)
    if params.method == "axes":
        if params.projection_params:
            raise ValueError(f"projection_params do not apply to method='axes', got {dict(params.projection_params)}")
        emb_used = np.array(fm.X, dtype=np.float64)
    else:
        emb_used = project(fm.X, params.method, seed=params.seed, **params.projection_params)
    t2 = time.perf_counter()
    if progress:
        progress("projection", 0.6)
    n = len(tab.ids)
    used = np.zeros(n, bool)
    used[fm.rows] = True
    embedding = np.full((n, 2), np.nan)
    embedding[fm.rows] = emb_used
    result = _from_embedding(
        np.asarray(tab.ids, dtype=np.uint64),
        used,
        embedding,
        list(fm.names),
        params,
        transfer=transfer,
        progress=progress,
        preparation=prep,
    )
    result.timings.update({"attributes": t1 - t0, "projection": t2 - t1})
    return result


#: Fewest segments with usable attributes the automatic transfer function runs on.
MIN_SEGMENTS = 10


def prepare_for_run(tab: Any, attributes: Sequence[str] | None, params: AutoParams) -> tuple[Any, Any]:
    """The preparation stage of a run: ``(FeatureMatrix, Preparation)``, checked for the method.

    What :func:`auto_transfer_function` does before its projection (a preview of a run
    shows exactly what the run will do). ``tab`` is a SegmentTable or a DataFrame.

    Raises
    ------
    ValueError
        Everything the run would refuse about its attributes: the wrong number for
        ``method="axes"``, fewer than :data:`MIN_SEGMENTS` usable segments, fewer than
        two attributes left for a projection.
    """
    from ..data.prepare import prepare_attributes

    tab = _as_table(tab)
    axes = params.method == "axes"
    if axes:
        names = [attributes] if isinstance(attributes, str) else list(attributes or [])
        if len(names) != 2:
            raise ValueError(
                f"method='axes' needs exactly two attributes (the density's axes), got {names or 'none'}; "
                f"columns: {tab.columns}"
            )
        wrong = [c for c in names if c in tab.columns and c not in tab.numeric_columns]
        if wrong:
            raise ValueError(f"method='axes' needs numeric attributes; {wrong} are categorical")
    fm, prep = prepare_attributes(
        tab,
        attributes,
        transform=params.transform,
        transforms=params.transforms,
        standardize=None if axes else params.standardize,
        scalings={} if axes else params.scalings,
        exclude_positions=False if axes else params.exclude_positions,
        duplicate_threshold=None if axes else params.duplicate_threshold,
        nan_policy=params.nan_policy,
        categorical=params.categorical,
    )
    if axes and fm.X.shape[1] != 2:
        raise ValueError(f"method='axes': {sorted(set(names) - set(fm.names))} could not be used ({prep.excluded})")
    if fm.X.shape[0] < MIN_SEGMENTS:
        raise ValueError(
            f"the automatic transfer function needs at least {MIN_SEGMENTS} segments with usable attributes; "
            f"{fm.X.shape[0]} of the table's {len(tab.ids)} have them"
        )
    if fm.X.shape[1] < 2 and not axes:
        raise ValueError(
            f"a projection needs at least 2 attributes; only {fm.names} remain after the preparation "
            f"(left out: {prep.excluded}); name more attributes or use method='axes'"
        )
    return fm, prep


def _from_embedding(
    ids: np.ndarray,
    used: np.ndarray,
    embedding: np.ndarray,
    attributes: list[str],
    params: AutoParams,
    *,
    transfer: AutoTransferFunction | None,
    density: Any = None,
    progress: ProgressCallback | None = None,
    preparation: Any = None,
) -> AutoResult:
    from .density import kde_grid
    from .geodesic import geodesic_sigma, linear_sigma
    from .morse import morse_smale

    timings: dict[str, float] = {}
    pts = embedding[used]
    t0 = time.perf_counter()
    if density is None:
        density = kde_grid(pts, grid_size=params.grid_size, bandwidth=params.bandwidth)
    t1 = time.perf_counter()
    if progress:
        progress("density", 0.7)
    msc = morse_smale(density.values, persistence=params.persistence)
    t2 = time.perf_counter()
    if progress:
        progress("morse-smale", 0.8)
    coords = density.to_grid(pts)
    if params.interpolation == "geodesic":
        sig = geodesic_sigma(
            coords, density.values, msc.maxima, msc.minima, msc.ascending, msc.descending, spacing=density.spacing
        )
    else:
        sig = linear_sigma(coords, msc.maxima, msc.minima, msc.ascending, msc.descending, spacing=density.spacing)
    t3 = time.perf_counter()
    if progress:
        progress("interpolation", 0.95)

    n = len(ids)
    peak = np.full(n, -1, np.int64)
    valley = np.full(n, -1, np.int64)
    sigma = np.full(n, np.nan)
    d_peak = np.full(n, np.nan)
    d_valley = np.full(n, np.nan)
    peak[used], valley[used], sigma[used] = sig.peak, sig.valley, sig.sigma
    d_peak[used], d_valley[used] = sig.d_peak, sig.d_valley

    m = len(msc.maxima)
    tf = _fit_transfer(transfer, m)
    rgba = tf.evaluate(sigma, peak)
    timings.update(
        {"density": t1 - t0, "morse_smale": t2 - t1, "interpolation": t3 - t2, "colour": time.perf_counter() - t3}
    )
    if progress:
        progress("done", 1.0)
    log.debug("automatic transfer function: %d segments, %d peaks, %s", n, m, timings)
    return AutoResult(
        ids,
        used,
        embedding,
        density,
        msc,
        peak,
        valley,
        sigma,
        d_peak,
        d_valley,
        tf,
        rgba,
        attributes,
        params,
        preparation=preparation,
        timings=timings,
    )


def _fit_transfer(transfer: AutoTransferFunction | None, n_peaks: int) -> AutoTransferFunction:
    """The given transfer function, padded (distinct colours, opaque) or cut to ``n_peaks``."""
    if transfer is None:
        return AutoTransferFunction.default(n_peaks)
    if transfer.n_peaks == n_peaks:
        return transfer
    k = min(transfer.n_peaks, n_peaks)
    colors = np.vstack([transfer.peak_colors[:k], categorical_palette(n_peaks)[k:]])
    alphas = np.concatenate([transfer.peak_opacity[:k], np.ones(n_peaks - k)])
    return transfer.replace(peak_colors=colors, peak_opacity=alphas)
