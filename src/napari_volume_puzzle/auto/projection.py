"""Projection of per-segment attribute vectors to 2D: PCA, UMAP or t-SNE behind one function.

The first stage of the Volume Puzzle automatic transfer function (paper section 3.2,
"Dimension reduction"): the caller passes a standardised attribute matrix (one row per
segment) and gets back one 2D point per segment.

Methods
-------
``"pca"``
    Principal component scores from the eigendecomposition of the p x p covariance (fast for
    many rows and few attributes). Sign convention: each component's largest-magnitude loading
    is positive.
``"umap"``
    A lean UMAP of our own (:mod:`napari_volume_puzzle.auto._umap`): exact kNN, fuzzy simplicial
    set, spectral/PCA initialisation, single-threaded numba SGD compiled with ``cache=True``.
    Parameters (keyword ``**params``): ``n_neighbors=15``, ``min_dist=0.1``, ``spread=1.0``,
    ``n_epochs=None`` (500 up to 2 000 rows, 200 beyond), ``learning_rate=1.0``, ``negative_sample_rate=5``,
    ``repulsion_strength=1.0``, ``init="auto"`` (``"spectral"``, ``"pca"``, ``"random"``),
    ``refine=True`` (SGD refinement of subsample-placed points).
``"tsne"``
    A t-SNE of our own (:mod:`napari_volume_puzzle.auto._tsne`): exact kNN affinities at the given
    perplexity, repulsion by FFT convolution on a grid. Parameters: ``perplexity=30``,
    ``n_iter=750``, ``early_exaggeration=12``, ``exaggeration_iter=250``,
    ``learning_rate=None`` (``n / 12``, at least 50).

Large inputs
------------
Past a per-method threshold (:data:`SUBSAMPLE_DEFAULTS`, overridable with ``subsample``)
the embedding is fitted on a seeded random subsample and every other point is placed from its
k nearest fitted points (UMAP: membership-weighted mean then a short SGD with the fitted
points fixed; t-SNE: affinity-weighted mean of the 5 nearest fitted points). PCA fits its axes on the subsample if one is
asked for and projects all points.

Why our own UMAP and t-SNE
--------------------------
On 1e4 x 10 (two cores, benchmarks/bench_projection.py) umap-learn 0.6 with a seed spends
~2-9 s importing and 20-80 s in its first fit (numba compilation of uncached functions,
seeded single-threaded layout); our UMAP takes ~4 s in a fresh process including imports,
~3 s repeated, with the same trustworthiness (0.9672 vs 0.9673 clustered, 0.9991 vs 0.9993
swiss roll). scikit-learn's TSNE takes 75 s CPU and openTSNE 43-64 s; ours 5-9 s at equal
trustworthiness (0.9797 vs 0.9796 / 0.9798). No umap, pynndescent, openTSNE or
scikit-learn import is needed.

Determinism
-----------
The same ``X``, ``method``, ``seed`` and parameters give bit-identical output within a
process (and across processes on the same machine and library versions). ``n_jobs`` only
sets the threads of the neighbour search and FFTs, which do not change the result.

UMAP and t-SNE results are cached within the process (LRU of :data:`CACHE_SIZE` entries,
keyed by a hash of X's bytes, shape and dtype, the method, seed, subsample and parameters); a
copy is returned. PCA is not cached: hashing X costs about as much as the PCA itself.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections import OrderedDict
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["CACHE_SIZE", "METHODS", "SUBSAMPLE_DEFAULTS", "clear_cache", "project"]

METHODS: tuple[str, ...] = ("pca", "umap", "tsne")

#: Rows above which the embedding is fitted on a seeded random subsample of this many rows
#: and the rest placed (None: never). Chosen so a default call stays around 10 s of one core.
#: Cost in quality, measured by ``benchmarks/bench_projection.py`` at n = 50 000 x 10
#: (trustworthiness k=10 on 2 000 points, full fit vs fit on 10 000 + placement):
#: UMAP blobs 0.9639 vs 0.9624, swiss roll 0.9950 vs 0.9990 (19-29 s vs 6-7 s CPU);
#: t-SNE blobs 0.9758 vs 0.9699, swiss roll 0.9952 vs 0.9990 (34 s vs 7 s CPU).
SUBSAMPLE_DEFAULTS: dict[str, int | None] = {"pca": None, "umap": 20_000, "tsne": 20_000}

#: Number of cached projections kept in the process.
CACHE_SIZE = 8

_UMAP_DEFAULTS: dict[str, Any] = {
    "n_neighbors": 15,
    "min_dist": 0.1,
    "spread": 1.0,
    "n_epochs": None,
    "learning_rate": 1.0,
    "negative_sample_rate": 5,
    "repulsion_strength": 1.0,
    "init": "auto",
    "refine": True,
}
_TSNE_DEFAULTS: dict[str, Any] = {
    "perplexity": 30.0,
    "n_iter": 750,
    "early_exaggeration": 12.0,
    "exaggeration_iter": 250,
    "learning_rate": None,
}
_PARAM_DEFAULTS: dict[str, dict[str, Any]] = {
    "pca": {},
    "umap": _UMAP_DEFAULTS,
    "tsne": _TSNE_DEFAULTS,
}

_cache: OrderedDict[tuple, np.ndarray] = OrderedDict()
_cache_lock = threading.Lock()


def clear_cache() -> None:
    """Forget every cached projection of this process."""
    with _cache_lock:
        _cache.clear()


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------


def _as_matrix(X: Any) -> np.ndarray:
    try:
        arr = np.asarray(X)
    except Exception as exc:  # ragged lists etc.
        raise ValueError(f"X must be a 2D numeric array, got {type(X).__name__}: {exc}") from None
    if arr.ndim != 2:
        raise ValueError(f"X must be 2D (n_segments, n_attributes), got ndim={arr.ndim}")
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer) or arr.dtype == np.bool_
    ):
        raise ValueError(f"X must be real numeric, got dtype {arr.dtype}")
    if arr.shape[1] < 2:
        raise ValueError(f"X needs at least 2 attributes (columns), got {arr.shape[1]}")
    Xf = np.ascontiguousarray(arr, dtype=np.float64)
    # a NaN or inf anywhere makes the sum non-finite; only then look element by element
    # (a finite-but-huge X can overflow the sum, which the exact check then clears)
    with np.errstate(over="ignore", invalid="ignore"):
        total = Xf.sum()
    if not np.isfinite(total):
        bad = int((~np.isfinite(Xf)).any(axis=1).sum())
        if bad:
            raise ValueError(f"X contains non-finite values (NaN or inf) in {bad} row(s)")
    return Xf


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _check_params(method: str, params: dict[str, Any], n: int, p: int) -> dict[str, Any]:
    defaults = _PARAM_DEFAULTS[method]
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        allowed = ", ".join(sorted(defaults)) or "none"
        raise ValueError(f"unknown parameter(s) {unknown} for method={method!r}; allowed: {allowed}")
    out = dict(defaults)
    out.update(params)
    if method == "umap":
        k = out["n_neighbors"]
        if not _is_int(k) or k < 2:
            raise ValueError(f"n_neighbors must be an integer >= 2, got {k!r}")
        for name in ("min_dist", "spread", "learning_rate", "repulsion_strength"):
            v = out[name]
            if not isinstance(v, (int, float, np.number)) or not np.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if out["min_dist"] < 0:
            raise ValueError(f"min_dist must be >= 0, got {out['min_dist']!r}")
        for name in ("spread", "learning_rate", "repulsion_strength"):
            if out[name] <= 0:
                raise ValueError(f"{name} must be > 0, got {out[name]!r}")
        if out["min_dist"] > out["spread"]:
            raise ValueError(f"min_dist ({out['min_dist']}) must not exceed spread ({out['spread']})")
        ne = out["n_epochs"]
        if ne is not None and (not _is_int(ne) or ne < 1):
            raise ValueError(f"n_epochs must be a positive integer or None, got {ne!r}")
        nsr = out["negative_sample_rate"]
        if not _is_int(nsr) or nsr < 1:
            raise ValueError(f"negative_sample_rate must be an integer >= 1, got {nsr!r}")
        if out["init"] not in ("auto", "spectral", "pca", "random"):
            raise ValueError(f"init must be 'auto', 'spectral', 'pca' or 'random', got {out['init']!r}")
        out["refine"] = bool(out["refine"])
        out["n_neighbors"] = int(k)
        out["negative_sample_rate"] = int(nsr)
    elif method == "tsne":
        perp = out["perplexity"]
        if not isinstance(perp, (int, float, np.number)) or not np.isfinite(perp) or perp <= 1:
            raise ValueError(f"perplexity must be a finite number > 1, got {perp!r}")
        out["perplexity"] = float(perp)
        for name in ("n_iter", "exaggeration_iter"):
            v = out[name]
            if not _is_int(v) or v < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
            out[name] = int(v)
        if out["n_iter"] < 1:
            raise ValueError(f"n_iter must be >= 1, got {out['n_iter']!r}")
        ee = out["early_exaggeration"]
        if not isinstance(ee, (int, float, np.number)) or not np.isfinite(ee) or ee < 1:
            raise ValueError(f"early_exaggeration must be a finite number >= 1, got {ee!r}")
        out["early_exaggeration"] = float(ee)
        lr = out["learning_rate"]
        if lr is not None and (not isinstance(lr, (int, float, np.number)) or not np.isfinite(lr) or lr <= 0):
            raise ValueError(f"learning_rate must be a positive number or None, got {lr!r}")
    return out


def _min_rows(method: str, params: dict[str, Any]) -> int:
    """Fewest rows the fitted set needs."""
    if method == "pca":
        return 3
    if method == "umap":
        return params["n_neighbors"] + 1
    return int(np.floor(3 * params["perplexity"])) + 2


def _cache_key(
    X: np.ndarray, method: str, seed: int, n_components: int, subsample: int | None, params: dict[str, Any]
) -> tuple:
    h = hashlib.blake2b(X.view(np.uint8).reshape(-1), digest_size=20).hexdigest()
    return (
        h,
        X.shape,
        X.dtype.str,
        method,
        seed,
        n_components,
        subsample,
        tuple(sorted((k, repr(v)) for k, v in params.items())),
    )


# --------------------------------------------------------------------------------------------
# methods
# --------------------------------------------------------------------------------------------


def _pca(X: np.ndarray, n_components: int, fit_rows: np.ndarray | None) -> np.ndarray:
    """PCA scores via the p x p covariance (one BLAS pass over X when X is near-centred)."""
    Xf = X if fit_rows is None else X[fit_rows]
    m = Xf.shape[0]
    mean = (np.ones(m) @ Xf) / m  # BLAS column sums: faster than ndarray.mean on tall X
    gram = Xf.T @ Xf
    cov = gram - m * np.outer(mean, mean)
    # the one-pass formula loses digits when a column's mean dwarfs its spread: recentre then
    if np.any(np.diag(cov) < 1e-6 * np.maximum(np.diag(gram), 1e-300)):
        Xc = Xf - mean
        cov = Xc.T @ Xc
    vals, vecs = np.linalg.eigh(cov)
    order = np.argsort(vals)[::-1][:n_components]
    V = vecs[:, order]
    s = np.sign(V[np.argmax(np.abs(V), axis=0), np.arange(n_components)])
    s[s == 0] = 1.0
    V = V * s
    return (V.T @ X.T).T - mean @ V


def _umap(
    X: np.ndarray, seed: int, fit_rows: np.ndarray | None, n_jobs: int | None, params: dict[str, Any]
) -> np.ndarray:
    from . import _umap as U

    refine = params.pop("refine")
    if fit_rows is None:
        return U.fit(X, seed=seed, n_jobs=n_jobs, **params)
    Xf = X[fit_rows]
    Yf = U.fit(Xf, seed=seed, n_jobs=n_jobs, **params)
    rest = np.ones(X.shape[0], dtype=bool)
    rest[fit_rows] = False
    place_params = {k: v for k, v in params.items() if k != "init"}
    Yr = U.place(Xf, Yf, X[rest], seed=seed, n_jobs=n_jobs, refine=refine, **place_params)
    Y = np.empty((X.shape[0], 2))
    Y[fit_rows] = Yf
    Y[rest] = Yr
    return Y


def _tsne(
    X: np.ndarray, seed: int, fit_rows: np.ndarray | None, n_jobs: int | None, params: dict[str, Any]
) -> np.ndarray:
    from . import _tsne as T

    if fit_rows is None:
        return T.fit(X, seed=seed, n_jobs=n_jobs, **params)
    Xf = X[fit_rows]
    Yf = T.fit(Xf, seed=seed, n_jobs=n_jobs, **params)
    rest = np.ones(X.shape[0], dtype=bool)
    rest[fit_rows] = False
    Yr = T.place(Xf, Yf, X[rest], perplexity=params["perplexity"], n_jobs=n_jobs)
    Y = np.empty((X.shape[0], 2))
    Y[fit_rows] = Yf
    Y[rest] = Yr
    return Y


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------


def project(
    X: np.ndarray,
    method: str = "umap",
    *,
    n_components: int = 2,
    seed: int = 0,
    subsample: int | None = None,
    cache: bool = True,
    n_jobs: int | None = None,
    **params: Any,
) -> np.ndarray:
    """Project attribute vectors to 2D.

    Parameters
    ----------
    X : (n, p) array_like of float
        One row per segment, ``p >= 2`` attributes, already standardised by the caller
        (z-scores). Converted to float64; never modified.
    method : {"pca", "umap", "tsne"}
        Projection method, see the module docstring.
    n_components : int
        Output dimension. UMAP and t-SNE support 2 only; PCA any ``1 <= n_components <= p``.
    seed : int
        Seed (>= 0) of every random choice (subsample, initialisation noise, SGD negatives).
    subsample : int, optional
        Fit on a random subsample of this many rows when ``n`` is larger and place the rest.
        Default: :data:`SUBSAMPLE_DEFAULTS` of the method. Pass ``subsample >= n`` to fit all.
    cache : bool
        Look up / store the result in the process-wide LRU cache (UMAP and t-SNE only).
    n_jobs : int, optional
        Threads for neighbour search and FFTs (no effect on the result).
    **params
        Method parameters, see the module docstring; unknown names raise ValueError.

    Returns
    -------
    (n, n_components) float64
        Embedding coordinates (arbitrary units; UMAP roughly 0-20, t-SNE tens).

    Raises
    ------
    ValueError
        For an unknown ``method``, bad ``X`` (not 2D, fewer than 2 columns, non-finite,
        non-numeric, too few rows for the method), unsupported ``n_components``, negative
        ``seed``, ``subsample`` below the method's minimum, or bad/unknown ``params``.
    """
    if not isinstance(method, str) or method.lower() not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    method = method.lower()
    Xf = _as_matrix(X)
    n, p = Xf.shape
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    if not _is_int(n_components):
        raise ValueError(f"n_components must be an integer, got {n_components!r}")
    if method == "pca":
        if not 1 <= n_components <= p:
            raise ValueError(f"n_components must be in [1, {p}] for PCA, got {n_components}")
    elif n_components != 2:
        raise ValueError(f"n_components must be 2 for method={method!r}, got {n_components}")
    if n_jobs is not None and (not _is_int(n_jobs) or n_jobs == 0):
        raise ValueError(f"n_jobs must be a non-zero integer or None, got {n_jobs!r}")
    full = _check_params(method, params, n, p)
    need = _min_rows(method, full)
    if n < need:
        raise ValueError(f"X has {n} rows; method={method!r} with these parameters needs at least {need}")
    if subsample is None:
        sub = SUBSAMPLE_DEFAULTS[method]
    else:
        if not _is_int(subsample):
            raise ValueError(f"subsample must be an integer or None, got {subsample!r}")
        sub = int(subsample)
        if sub < need:
            raise ValueError(f"subsample={sub} is below the {need} rows method={method!r} needs")
    if sub is not None and sub >= n:
        sub = None

    key = None
    cache = bool(cache) and method != "pca"
    if cache:
        key = _cache_key(Xf, method, seed, int(n_components), sub, full)
        with _cache_lock:
            hit = _cache.get(key)
            if hit is not None:
                _cache.move_to_end(key)
                log.debug("projection cache hit (%s, n=%d)", method, n)
                return hit.copy()

    fit_rows = None
    if sub is not None:
        rng = np.random.default_rng(seed)
        fit_rows = np.sort(rng.choice(n, size=sub, replace=False))
        log.info("%s: fitting on %d of %d rows, placing the rest", method, sub, n)

    if method == "pca":
        # PCA is linear: far from 1 (where X^T X leaves float64, and eigh fails) compute
        # in units of a power of two near max |X| (exact) and scale the scores back
        e = int(np.frexp(np.max(np.abs(Xf)))[1]) if Xf.size else 0
        e = e if abs(e) > 400 else 0
        with np.errstate(over="ignore"):  # checked below
            Y = np.ldexp(_pca(np.ldexp(Xf, -e), int(n_components), fit_rows), e)
    elif method == "umap":
        Y = _umap(Xf, seed, fit_rows, n_jobs, dict(full))
    else:
        Y = _tsne(Xf, seed, fit_rows, n_jobs, dict(full))
    Y = np.ascontiguousarray(Y, dtype=np.float64)
    if not np.isfinite(Y).all():
        raise ValueError(
            f"X: the {method} projection is not finite (values up to {np.max(np.abs(Xf)):.3g} leave the float64 "
            "range); standardise the attributes"
        )

    if cache:
        stored = Y.copy()
        stored.flags.writeable = False
        with _cache_lock:
            _cache[key] = stored
            _cache.move_to_end(key)
            while len(_cache) > CACHE_SIZE:
                _cache.popitem(last=False)
    return Y
