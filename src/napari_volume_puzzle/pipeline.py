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
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from .density import BANDWIDTH_RULES
from .transfer import AutoTransferFunction, categorical_palette

log = logging.getLogger(__name__)

__all__ = ["AutoResult", "auto_transfer_function", "load_result", "best_peak_f1"]

INTERPOLATIONS = ("geodesic", "linear")
_FORMAT_VERSION = 1

ProgressCallback = Callable[[str, float], None]


def _check_params(method: str, grid_size: int, bandwidth: Any, persistence: float,
                  interpolation: str) -> None:
    from .projection import METHODS

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if isinstance(grid_size, bool) or not isinstance(grid_size, (int, np.integer)):
        raise ValueError(f"grid_size must be an integer, got {grid_size!r}")
    if not 16 <= int(grid_size) <= 2048:
        raise ValueError(f"grid_size must be in [16, 2048], got {grid_size}")
    if isinstance(bandwidth, str):
        if bandwidth not in BANDWIDTH_RULES:
            raise ValueError(f"bandwidth must be one of {BANDWIDTH_RULES} or positive number(s), "
                             f"got {bandwidth!r}")
    else:
        bw = np.asarray(bandwidth, dtype=np.float64).ravel()
        if bw.size not in (1, 2) or not np.all(np.isfinite(bw)) or np.any(bw <= 0):
            raise ValueError(f"bandwidth must be > 0 (one value or one per axis), got {bandwidth!r}")
    if not (isinstance(persistence, (int, float, np.floating)) and 0.0 <= float(persistence) <= 1.0):
        raise ValueError(f"persistence must be in [0, 1] (relative to the maximum density), got {persistence!r}")
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")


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
    params : dict
        The parameters of the run (method, grid_size, bandwidth, persistence, ...).
    timings : dict
        Seconds per stage of the run that made this result.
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
    attributes: list
    params: dict
    timings: dict = field(default_factory=dict, compare=False)

    @property
    def n_peaks(self) -> int:
        return int(len(self.complex.maxima))

    # ------------------------------------------------------------------ cheap edits
    def recolor(self, transfer: AutoTransferFunction | None = None, **changes: Any) -> "AutoResult":
        """Re-evaluate the RGBA with a new transfer function (or changed fields of it).

        ``changes`` are fields of :class:`AutoTransferFunction` (``peak_colors``,
        ``peak_opacity``, ``valley_color``, ``sigma_opacity``). Nothing else is recomputed.
        """
        tf = transfer if transfer is not None else self.transfer
        if changes:
            tf = tf.replace(**changes)
        if tf.n_peaks != self.n_peaks:
            raise ValueError(f"transfer function has {tf.n_peaks} peaks, the complex has {self.n_peaks}")
        return dataclasses.replace(self, transfer=tf, rgba=tf.evaluate(self.sigma, self.peak))

    def recompute(self, *, bandwidth: Any = None, grid_size: int | None = None,
                  persistence: float | None = None, interpolation: str | None = None,
                  progress: ProgressCallback | None = None) -> "AutoResult":
        """Recompute from the density on (bandwidth, grid size) or from the complex on
        (persistence, interpolation), reusing the projection."""
        p = dict(self.params)
        for key, value in (("bandwidth", bandwidth), ("grid_size", grid_size),
                           ("persistence", persistence), ("interpolation", interpolation)):
            if value is not None:
                p[key] = value
        _check_params(p["method"], p["grid_size"], p["bandwidth"], p["persistence"], p["interpolation"])
        density = self.density if (bandwidth is None and grid_size is None) else None
        return _from_embedding(self.segment_ids, self.used, self.embedding, self.attributes, p,
                               transfer=self.transfer, density=density, progress=progress)

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        return {
            "type": "volume-puzzle-auto-result",
            "version": _FORMAT_VERSION,
            "segment_ids": [int(i) for i in self.segment_ids.tolist()],
            "used": _enc(self.used), "embedding": _enc(self.embedding),
            "density": _enc_dataclass(self.density), "complex": _enc_dataclass(self.complex),
            "peak": _enc(self.peak), "valley": _enc(self.valley), "sigma": _enc(self.sigma),
            "d_peak": _enc(self.d_peak), "d_valley": _enc(self.d_valley),
            "transfer": self.transfer.to_dict(), "rgba": _enc(self.rgba),
            "attributes": list(self.attributes), "params": _jsonable(self.params),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    def save(self, path: "str | os.PathLike[str]") -> None:
        """Write the whole result as JSON (exact: floats keep full precision)."""
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(self.to_dict(), fh)

    @classmethod
    def from_dict(cls, d: dict) -> "AutoResult":
        from .density import DensityGrid
        from .morse import MorseSmaleComplex

        if not isinstance(d, dict) or d.get("type") != "volume-puzzle-auto-result":
            raise ValueError("not a saved Volume Puzzle result")
        if d.get("version", 0) > _FORMAT_VERSION:
            raise ValueError(f"result saved by a newer version (format {d['version']})")
        return cls(
            segment_ids=np.array(d["segment_ids"], dtype=np.uint64),
            used=_dec(d["used"]), embedding=_dec(d["embedding"]),
            density=_dec_dataclass(DensityGrid, d["density"]),
            complex=_dec_dataclass(MorseSmaleComplex, d["complex"]),
            peak=_dec(d["peak"]), valley=_dec(d["valley"]), sigma=_dec(d["sigma"]),
            d_peak=_dec(d["d_peak"]), d_valley=_dec(d["d_valley"]),
            transfer=AutoTransferFunction.from_dict(d["transfer"]), rgba=_dec(d["rgba"]),
            attributes=list(d["attributes"]), params=dict(d["params"]),
        )


def load_result(path: "str | os.PathLike[str]") -> AutoResult:
    """Load an :class:`AutoResult` written by :meth:`AutoResult.save`."""
    with open(path, encoding="utf-8") as fh:
        return AutoResult.from_dict(json.load(fh))


# ---------------------------------------------------------------------- JSON helpers
def _enc(a: np.ndarray) -> dict:
    a = np.asarray(a)
    flat = a.ravel()
    if a.dtype.kind == "f":
        # NaN / inf are not JSON: store them as strings
        data = [v if np.isfinite(v) else repr(v) for v in flat.tolist()]
    else:
        data = flat.tolist()
    return {"__ndarray__": data, "dtype": a.dtype.str, "shape": list(a.shape)}


def _dec(d: dict) -> np.ndarray:
    dtype = np.dtype(d["dtype"])
    if dtype.kind == "f":
        vals = [float(v) if isinstance(v, str) else v for v in d["__ndarray__"]]
        return np.array(vals, dtype=dtype).reshape(d["shape"])
    return np.array(d["__ndarray__"], dtype=dtype).reshape(d["shape"])


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _enc_dataclass(obj: Any) -> dict:
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = _enc(v) if isinstance(v, np.ndarray) else {"__value__": _jsonable(v)}
    return out


def _dec_dataclass(cls: type, d: dict) -> Any:
    kwargs = {k: (_dec(v) if "__ndarray__" in v else v["__value__"]) for k, v in d.items()}
    return cls(**kwargs)


# ---------------------------------------------------------------------- the pipeline
def _as_table(table: Any) -> Any:
    from .table import SegmentTable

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
    standardize: str | None = "zscore",
    nan_policy: str = "drop",
    categorical: str = "onehot",
    projection_params: dict | None = None,
    transfer: AutoTransferFunction | None = None,
    progress: ProgressCallback | None = None,
) -> AutoResult:
    """Compute the density-based automatic transfer function of a segment table.

    Parameters
    ----------
    table : SegmentTable or pandas.DataFrame
        One row per segment (a DataFrame needs a ``label`` column, napari's conventions).
    attributes : sequence of str, optional
        Columns to project; default all numeric and categorical columns.
    method : {"umap", "pca", "tsne"}
        Projection to 2D (on standardised attributes).
    grid_size : int
        Density grid is ``grid_size x grid_size`` nodes, in [16, 2048].
    bandwidth : {"scott", "silverman", "botev"} or float or (float, float)
        KDE bandwidth rule, or kernel standard deviation(s) in embedding units.
    persistence : float
        Maxima (and minima) whose persistence is below ``persistence * (max - min)`` of the
        density grid (:func:`~napari_volume_puzzle.morse.morse_smale`)
        are merged into their neighbours; in [0, 1].
    interpolation : {"geodesic", "linear"}
        Arc lengths along RK4 gradient streamlines (the paper's), or straight lines.
    seed : int
        Seed of the projection (the rest is deterministic).
    standardize, nan_policy, categorical
        Passed to :meth:`SegmentTable.feature_matrix`.
    projection_params : dict, optional
        Extra parameters of the projection (e.g. ``n_neighbors`` for UMAP).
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
        For a bad argument (named in the message) before anything is computed.
    """
    _check_params(method, grid_size, bandwidth, persistence, interpolation)
    from .projection import project

    t0 = time.perf_counter()
    tab = _as_table(table)
    fm = tab.feature_matrix(attributes, standardize=standardize, nan_policy=nan_policy,
                            categorical=categorical)
    t1 = time.perf_counter()
    if progress:
        progress("attributes", 0.05)
    emb_used = project(fm.X, method, seed=seed, **(projection_params or {}))
    t2 = time.perf_counter()
    if progress:
        progress("projection", 0.6)
    n = len(tab.ids)
    used = np.zeros(n, bool)
    used[fm.rows] = True
    embedding = np.full((n, 2), np.nan)
    embedding[fm.rows] = emb_used
    params = {"method": method, "grid_size": int(grid_size),
              "bandwidth": bandwidth if isinstance(bandwidth, str) else _jsonable(np.asarray(bandwidth, float)),
              "persistence": float(persistence), "interpolation": interpolation, "seed": int(seed),
              "standardize": standardize, "nan_policy": nan_policy, "categorical": categorical,
              "projection_params": _jsonable(projection_params or {})}
    result = _from_embedding(np.asarray(tab.ids, dtype=np.uint64), used, embedding, list(fm.names), params,
                             transfer=transfer, progress=progress)
    result.timings.update({"attributes": t1 - t0, "projection": t2 - t1})
    return result


def _from_embedding(ids: np.ndarray, used: np.ndarray, embedding: np.ndarray, attributes: list,
                    params: dict, *, transfer: AutoTransferFunction | None, density: Any = None,
                    progress: ProgressCallback | None = None) -> AutoResult:
    from .density import kde_grid
    from .geodesic import geodesic_sigma, linear_sigma
    from .morse import morse_smale

    timings: dict = {}
    pts = embedding[used]
    t0 = time.perf_counter()
    if density is None:
        bw = params["bandwidth"]
        density = kde_grid(pts, grid_size=params["grid_size"], bandwidth=bw)
    t1 = time.perf_counter()
    if progress:
        progress("density", 0.7)
    msc = morse_smale(density.values, persistence=params["persistence"])
    t2 = time.perf_counter()
    if progress:
        progress("morse-smale", 0.8)
    coords = density.to_grid(pts)
    if params["interpolation"] == "geodesic":
        sig = geodesic_sigma(coords, density.values, msc.maxima, msc.minima, msc.ascending,
                             msc.descending, spacing=density.spacing)
    else:
        sig = linear_sigma(coords, msc.maxima, msc.minima, msc.ascending, msc.descending,
                           spacing=density.spacing)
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
    timings.update({"density": t1 - t0, "morse_smale": t2 - t1, "interpolation": t3 - t2,
                    "colour": time.perf_counter() - t3})
    if progress:
        progress("done", 1.0)
    log.debug("automatic transfer function: %d segments, %d peaks, %s", n, m, timings)
    return AutoResult(ids, used, embedding, density, msc, peak, valley, sigma, d_peak, d_valley,
                      tf, rgba, attributes, params, timings)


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


def best_peak_f1(peak: np.ndarray, truth: np.ndarray, group: int = 1) -> tuple[float, int]:
    """Best F1 of "segment reaches peak p" against ``truth == group``, over peaks p.

    Parameters
    ----------
    peak : (n,) int
        Peak index per segment (-1 = none).
    truth : (n,) int
        Ground-truth group per segment.

    Returns
    -------
    (f1, p) : the best F1 and the peak that reaches it.
    """
    peak = np.asarray(peak)
    pos = np.asarray(truth) == group
    valid = peak >= 0
    m = int(peak[valid].max(initial=-1)) + 1
    if m == 0 or not pos.any():
        return 0.0, -1
    tp = np.bincount(peak[valid & pos], minlength=m)
    size = np.bincount(peak[valid], minlength=m)
    f1 = 2 * tp / (size + pos.sum())
    p = int(np.argmax(f1))
    return float(f1[p]), p
