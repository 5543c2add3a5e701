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
``"umap-learn"``
    The reference UMAP, umap-learn's ``umap.UMAP`` (imported only when this method is
    asked for), with the parameters of ``"umap"`` passed under the same names
    (``n_neighbors``, ``min_dist``, ``spread``, ``n_epochs`` (None: umap-learn's own rule),
    ``learning_rate``, ``negative_sample_rate``, ``repulsion_strength``, ``init``, where
    ``"auto"`` is umap-learn's ``"spectral"``), ``random_state=seed`` (umap-learn is then
    single-threaded and deterministic) and, on umap-learn versions that have it,
    ``compatibility_layout=True`` (its classic layout). Rows beyond the subsample are placed
    with ``UMAP.transform`` (``transform_seed=seed``). ``refine`` does not apply.
``"tsne"``
    A t-SNE of our own (:mod:`napari_volume_puzzle.auto._tsne`): exact kNN affinities at the given
    perplexity, repulsion by FFT convolution on a grid. Parameters: ``perplexity=30``,
    ``n_iter=750``, ``early_exaggeration=12``, ``exaggeration_iter=250``,
    ``learning_rate=None`` (``n / 12``, at least 50).

Small inputs
------------
On a table with few rows the default neighbourhood is lowered to what the rows allow:
UMAP's ``n_neighbors`` to at most ``n - 1`` and t-SNE's ``perplexity`` to at most
``n / 6`` (so that a point's neighbourhood stays within half the rows); values passed
explicitly are kept, and too few rows for them is an error naming the parameter and its
largest workable value (``(n - 2) / 3`` for the perplexity).

Large inputs
------------
Past a per-method threshold (:data:`SUBSAMPLE_DEFAULTS`, overridable with ``subsample``)
the embedding is fitted on a seeded random subsample and every other point is placed from its
k nearest fitted points (UMAP: membership-weighted mean then a short SGD with the fitted
points fixed, on every core; its neighbours are searched with a tolerance,
:data:`~napari_volume_puzzle.auto._umap.PLACE_KNN_EPS`, each within 1.5 times the exact
distance of its rank; t-SNE: affinity-weighted mean of the 5 nearest fitted points). PCA fits its axes on the subsample if one is
asked for and projects all points.

Why our own UMAP and t-SNE
--------------------------
umap-learn with a seed spends long in its imports and, above all, in its first fit (numba
compilation of uncached functions, then a seeded single-threaded layout); our UMAP loads its
kernels from numba's cache and reaches the same trustworthiness in a fraction of that time, in
a fresh process and repeated. Our t-SNE is faster than scikit-learn's TSNE and openTSNE at
equal trustworthiness. Measured by ``benchmarks/bench_projection.py`` (fresh processes,
imports included; results in ``benchmarks/results/bench_projection.json``) and
``benchmarks/bench_umap.py`` (our UMAP against ``method="umap-learn"`` in one warm process;
``benchmarks/results/bench_umap.json``); see ``docs/benchmarks.md``. Except for
``method="umap-learn"`` (which imports umap-learn and its dependencies), no umap,
pynndescent, openTSNE or scikit-learn import is needed.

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

from .. import _validate as v

log = logging.getLogger(__name__)

__all__ = ["CACHE_SIZE", "METHODS", "PARAMETERS", "SUBSAMPLE_DEFAULTS", "clear_cache", "project"]

METHODS: tuple[str, ...] = ("pca", "umap", "tsne", "umap-learn")

#: Rows above which the embedding is fitted on a seeded random subsample of this many rows
#: and the rest placed (None: never). Chosen so that a default call stays short on large
#: tables: fitting the subsample and placing the rest takes a fraction of a full fit's time
#: there and costs little trustworthiness. Time and quality (trustworthiness k=10, full fit
#: against subsample + placement) are measured by the subsample section of
#: ``benchmarks/bench_projection.py`` (results in ``benchmarks/results/bench_projection.json``).
#: umap-learn gets the threshold of our UMAP, so that both fit the same seeded subsample.
SUBSAMPLE_DEFAULTS: dict[str, int | None] = {"pca": None, "umap": 20_000, "tsne": 20_000, "umap-learn": 20_000}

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
    "umap-learn": {k: v for k, v in _UMAP_DEFAULTS.items() if k != "refine"},
}
#: the parameters each method takes (``project(..., **params)``), by method
PARAMETERS: dict[str, tuple[str, ...]] = {m: tuple(d) for m, d in _PARAM_DEFAULTS.items()}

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
    """``X`` as a C-contiguous float64 ``(n, p)`` matrix, ``p >= 2``, finite (no copy when it is one)."""
    Xf = v.as_float_array(X, "X", ndim=2, copy=False)
    if Xf.shape[1] < 2:
        raise ValueError(f"X needs at least 2 attributes (columns), got {Xf.shape[1]}")
    # a NaN or inf anywhere makes the sum non-finite; only then look element by element
    # (a finite-but-huge X can overflow the sum, which the exact check then clears)
    with np.errstate(over="ignore", invalid="ignore"):
        total = Xf.sum()
    if not np.isfinite(total):
        bad = int((~np.isfinite(Xf)).any(axis=1).sum())
        if bad:
            raise ValueError(f"X contains non-finite values (NaN or inf) in {bad} row(s)")
    return Xf


def _check_params(method: str, params: dict[str, Any]) -> dict[str, Any]:
    defaults = _PARAM_DEFAULTS[method]
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        allowed = ", ".join(sorted(defaults)) or "none"
        raise ValueError(f"unknown parameter(s) {unknown} for method={method!r}; allowed: {allowed}")
    out = dict(defaults)
    out.update(params)
    if method in ("umap", "umap-learn"):
        out["n_neighbors"] = v.as_int(out["n_neighbors"], "n_neighbors", low=2)
        out["min_dist"] = v.as_float(out["min_dist"], "min_dist", low=0.0)
        for name in ("spread", "learning_rate", "repulsion_strength"):
            out[name] = v.as_float(out[name], name, low=0.0, low_open=True)
        if out["min_dist"] > out["spread"]:
            raise ValueError(f"min_dist ({out['min_dist']}) must not exceed spread ({out['spread']})")
        out["n_epochs"] = v.as_optional_int(out["n_epochs"], "n_epochs", low=1)
        out["negative_sample_rate"] = v.as_int(out["negative_sample_rate"], "negative_sample_rate", low=1)
        out["init"] = v.as_choice(out["init"], "init", ("auto", "spectral", "pca", "random"))
        if "refine" in out:
            out["refine"] = bool(out["refine"])
    elif method == "tsne":
        out["perplexity"] = v.as_float(out["perplexity"], "perplexity", low=1.0, low_open=True)
        out["n_iter"] = v.as_int(out["n_iter"], "n_iter", low=1)
        out["exaggeration_iter"] = v.as_int(out["exaggeration_iter"], "exaggeration_iter", low=0)
        out["early_exaggeration"] = v.as_float(out["early_exaggeration"], "early_exaggeration", low=1.0)
        out["learning_rate"] = v.as_optional_float(out["learning_rate"], "learning_rate", low=0.0, low_open=True)
    return out


def _min_rows(method: str, params: dict[str, Any]) -> int:
    """Fewest rows the fitted set needs."""
    if method == "pca":
        return 3
    if method in ("umap", "umap-learn"):
        return params["n_neighbors"] + 1
    return int(np.floor(3 * params["perplexity"])) + 2


def _adapt_to_rows(method: str, full: dict[str, Any], given: dict[str, Any], n: int) -> None:
    """Lower the default neighbourhood size to what ``n`` fitted rows allow (in place).

    UMAP's ``n_neighbors`` (default 15) becomes at most ``n - 1``. t-SNE's ``perplexity``
    (default 30) becomes at most ``n / 6``: its affinities reach about ``3 * perplexity``
    neighbours, and a neighbourhood of more than half the rows spreads every point's
    affinity over the whole table, which merges groups of a few dozen segments (on a
    real 54-cell table, perplexity 17 gave one peak, 9 gave two for each of 5 seeds).
    Values the caller passed are kept (and checked by :func:`_min_rows`).
    """
    if method in ("umap", "umap-learn") and "n_neighbors" not in given and n - 1 < full["n_neighbors"]:
        full["n_neighbors"] = max(2, n - 1)
        log.info("%s: n_neighbors lowered to %d for %d rows", method, full["n_neighbors"], n)
    elif method == "tsne" and "perplexity" not in given and n / 6 < full["perplexity"]:
        perplexity = n / 6 if 3 * (n / 6) + 2 <= n else (n - 2) / 3
        full["perplexity"] = max(1.0 + 1e-9, perplexity)
        log.info("tsne: perplexity lowered to %.3g for %d rows", full["perplexity"], n)


def _limit_text(method: str, full: dict[str, Any], n: int) -> str:
    """Why ``n`` rows are too few, naming the parameter to change."""
    if method in ("umap", "umap-learn"):
        k = full["n_neighbors"]
        return f"n_neighbors={k} needs at least {k + 1}; pass n_neighbors <= {max(2, n - 1)}"
    if method == "tsne":
        perp = full["perplexity"]
        return (
            f"perplexity={perp:g} needs at least {_min_rows(method, full)} (3 * perplexity + 2); "
            f"pass perplexity <= {max(1.0, (n - 2) / 3):.3g}"
        )
    return f"needs at least {_min_rows(method, full)}"


def _cache_key(
    X: np.ndarray, method: str, seed: int, n_components: int, subsample: int | None, params: dict[str, Any]
) -> tuple:
    h = hashlib.blake2b(X.view(np.uint8).reshape(-1).data, digest_size=20).hexdigest()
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


def pca_scores(X: np.ndarray, n_components: int, fit_rows: np.ndarray | None = None) -> np.ndarray:
    """Principal-component scores of every row of ``X``, axes fitted on ``fit_rows``.

    The one PCA of the package: :func:`project` with ``method="pca"`` and the PCA
    initialisation of UMAP and t-SNE. Computed from the ``p x p`` covariance (one BLAS pass
    over ``X`` when it is near-centred; recentred first when a column's mean dwarfs its
    spread). Each axis has a deterministic sign: its largest-magnitude loading is positive.

    Parameters
    ----------
    X : np.ndarray
        ``(n, p)`` float64, finite.
    n_components : int
        ``1 <= n_components <= p``.
    fit_rows : np.ndarray, optional
        Row indices the mean and axes are fitted on (default: all rows).

    Returns
    -------
    np.ndarray
        ``(n, n_components)`` float64 scores, in the units of ``X``.
    """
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


def _umap_learn(X: np.ndarray, seed: int, fit_rows: np.ndarray | None, params: dict[str, Any]) -> np.ndarray:
    """umap-learn's UMAP with our parameter names; the rest of a subsample placed by ``transform``."""
    import inspect

    try:
        import umap
    except ImportError as exc:  # pragma: no cover - umap-learn is a runtime dependency
        raise ImportError("method='umap-learn' needs the umap-learn package: pip install umap-learn") from exc

    kw: dict[str, Any] = {
        "n_components": 2,
        "n_neighbors": params["n_neighbors"],
        "min_dist": float(params["min_dist"]),
        "spread": float(params["spread"]),
        "n_epochs": params["n_epochs"],
        "learning_rate": float(params["learning_rate"]),
        "negative_sample_rate": params["negative_sample_rate"],
        "repulsion_strength": float(params["repulsion_strength"]),
        "init": "spectral" if params["init"] == "auto" else params["init"],
        "random_state": seed,
        "transform_seed": seed,
        "n_jobs": 1,  # what a random_state imposes anyway (umap-learn warns otherwise)
    }
    if "compatibility_layout" in inspect.signature(umap.UMAP.__init__).parameters:
        kw["compatibility_layout"] = True  # the classic layout, and no FutureWarning
    reducer = umap.UMAP(**kw)
    if fit_rows is None:
        return np.asarray(reducer.fit_transform(X), dtype=np.float64)
    Yf = np.asarray(reducer.fit_transform(X[fit_rows]), dtype=np.float64)
    rest = np.ones(X.shape[0], dtype=bool)
    rest[fit_rows] = False
    Y = np.empty((X.shape[0], 2))
    Y[fit_rows] = Yf
    Y[rest] = reducer.transform(X[rest])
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
    method : {"pca", "umap", "tsne", "umap-learn"}
        Projection method, see the module docstring (``"umap-learn"`` imports umap-learn).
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
        Threads for the neighbour search (default every core) and t-SNE's FFTs (default
        one); no effect on the result. ``"umap-learn"`` runs single-threaded whatever its
        value, as umap-learn does with a seed.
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

    Examples
    --------
    Points on the line through the origin along ``(1, 2)``: the first principal axis is
    ``(1, 2) / sqrt(5)``, so the scores are ``sqrt(5) * t`` and nothing is left for the
    second axis:

    >>> t = np.linspace(-1.0, 1.0, 5)
    >>> Y = project(np.column_stack([t, 2 * t]), "pca")
    >>> Y.shape
    (5, 2)
    >>> np.allclose(Y[:, 0], np.sqrt(5) * t), np.allclose(Y[:, 1], 0.0)
    (True, True)
    """
    if not isinstance(method, str) or method.lower() not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    method = method.lower()
    Xf = _as_matrix(X)
    n, p = Xf.shape
    seed = v.as_seed(seed)
    n_components = v.as_int(n_components, "n_components")
    if method == "pca":
        if not 1 <= n_components <= p:
            raise ValueError(f"n_components must be in [1, {p}] for PCA, got {n_components}")
    elif n_components != 2:
        raise ValueError(f"n_components must be 2 for method={method!r}, got {n_components}")
    if v.as_optional_int(n_jobs, "n_jobs") == 0:
        raise ValueError("n_jobs must be a non-zero integer or None, got 0")
    full = _check_params(method, params)
    sub = v.as_optional_int(subsample, "subsample")
    _adapt_to_rows(method, full, params, n)
    need = _min_rows(method, full)
    if n < need:
        raise ValueError(f"X has {n} rows; method={method!r} with {_limit_text(method, full, n)}")
    if sub is None:
        sub = SUBSAMPLE_DEFAULTS[method]
    elif sub < need:
        raise ValueError(f"subsample={sub} is below the {need} rows method={method!r} needs")
    if sub is not None and sub >= n:
        sub = None

    key = None
    cache = bool(cache) and method != "pca"
    if cache:
        key = _cache_key(Xf, method, seed, n_components, sub, full)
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
        e = int(np.frexp(max(float(Xf.max()), -float(Xf.min())))[1]) if Xf.size else 0
        if abs(e) > 400:
            with np.errstate(over="ignore"):  # checked below
                Y = np.ldexp(pca_scores(np.ldexp(Xf, -e), int(n_components), fit_rows), e)
        else:
            Y = pca_scores(Xf, int(n_components), fit_rows)
    elif method == "umap":
        Y = _umap(Xf, seed, fit_rows, n_jobs, dict(full))
    elif method == "umap-learn":
        Y = _umap_learn(Xf, seed, fit_rows, dict(full))
    else:
        Y = _tsne(Xf, seed, fit_rows, n_jobs, dict(full))
    Y = np.ascontiguousarray(Y, dtype=np.float64)
    if not np.isfinite(Y).all():
        raise ValueError(
            f"X: the {method} projection is not finite (values up to {np.max(np.abs(Xf)):.3g} leave the float64 "
            "range); standardise the attributes"
        )

    if key is not None:  # caching
        stored = Y.copy()
        stored.flags.writeable = False
        with _cache_lock:
            _cache[key] = stored
            _cache.move_to_end(key)
            while len(_cache) > CACHE_SIZE:
                _cache.popitem(last=False)
    return Y
