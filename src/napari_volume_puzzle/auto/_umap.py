"""A lean UMAP (uniform manifold approximation and projection) for small feature counts.

Private module behind :func:`napari_volume_puzzle.auto.projection.project` (``method="umap"``).
It follows McInnes, Healy & Melville (2018), *UMAP: Uniform Manifold Approximation and
Projection for Dimension Reduction*, arXiv:1802.03426:

1. exact k nearest neighbours (scipy's KD tree, fast for the ~10 attributes a segment
   table has);
2. a fuzzy simplicial set: per point a local connectivity offset ``rho`` (distance to the
   nearest neighbour) and a bandwidth ``sigma`` calibrated by bisection (a numba kernel, row by row) so that the
   memberships of the k-1 neighbours sum to ``log2(k)``; symmetrised by the fuzzy union
   ``A + A.T - A * A.T``;
3. a spectral initialisation (normalised graph Laplacian) when the graph is connected, PCA
   otherwise;
4. stochastic gradient descent of the fuzzy cross entropy with edge sampling proportional to
   the membership and negative sampling, in a numba kernel compiled with ``cache=True`` so only
   the very first process on a machine pays the compilation.

Determinism: the fit's SGD kernel runs on one thread with a seeded xorshift64* stream, so the
same input and seed give bit-identical output (threaded "hogwild" SGD as in umap-learn would
not). :func:`place` (rows beyond a subsample) optimises each new point against the fixed
fitted layout with a stream of its own, so it runs on every core with the same result. The
kNN search uses ``n_jobs`` threads (default every core); its result does not depend on the
thread count, nor does the bandwidth calibration's, which runs row by row in parallel.

Numerics only: no Qt, napari, vispy or scikit-learn; scipy is imported inside functions.
"""

from __future__ import annotations

import functools
import logging
import math

import numpy as np
from numba import njit, prange

from .._numba import twins
from .projection import pca_scores

log = logging.getLogger(__name__)

#: Tolerance of :func:`place`'s neighbour search (``exact_knn``'s ``eps``): each neighbour
#: found lies within 1.5 times the exact distance of its rank. It halves the search at a
#: million rows (12 attributes, 20 000 fitted); the trustworthiness of the subsample
#: section of ``benchmarks/bench_projection.py`` (50 000 rows) did not change against
#: the exact search (0.9617 on blobs, 0.999 on the roll).
PLACE_KNN_EPS = 0.5
_SMOOTH_ITER = 64  # most bisection steps of the bandwidth calibration
_SMOOTH_TOL = 1e-5  # ... which stops once the memberships sum to the target within this
_MIN_DIST_SCALE = 1e-3  # sigma floor, relative to the mean neighbour distance


# --------------------------------------------------------------------------------------------
# nearest neighbours and fuzzy simplicial set
# --------------------------------------------------------------------------------------------


def exact_knn(
    X: np.ndarray, k: int, *, query: np.ndarray | None = None, n_jobs: int | None = None, eps: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Exact k nearest neighbours (Euclidean) with scipy's KD tree.

    Parameters
    ----------
    X : (n, p) float64
        Reference points.
    k : int
        Neighbours per query point, ``k <= n``.
    query : (m, p) float64, optional
        Query points; default ``X`` itself (each point is then usually its own first
        neighbour, at distance 0).
    n_jobs : int, optional
        Threads for the query; None or -1: every core (the result does not depend on it).
    eps : float
        0 (default): exact. Larger: the tree may stop early, each returned neighbour then
        lies within ``1 + eps`` times the distance of the true neighbour of its rank.

    Returns
    -------
    dist : (m, k) float64
        Ascending distances.
    ind : (m, k) int64
        Indices into ``X``.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(X)
    dist, ind = tree.query(
        X if query is None else query, k=[*range(1, k + 1)], workers=-1 if n_jobs is None else int(n_jobs), eps=eps
    )
    return np.ascontiguousarray(dist, dtype=np.float64), np.ascontiguousarray(ind, dtype=np.int64)


def smooth_knn(dist: np.ndarray, valid: np.ndarray, *, target: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-point connectivity offset ``rho`` and bandwidth ``sigma`` (bisection, row by row).

    For each row ``i`` find ``sigma_i`` with
    ``sum_j exp(-max(d_ij - rho_i, 0) / sigma_i) = target`` over the valid entries, where
    ``rho_i`` is the smallest positive valid distance (local connectivity 1).

    Parameters
    ----------
    dist : (m, k) float64
        Neighbour distances.
    valid : (m, k) bool
        Entries that take part (False for a point's own entry).
    target : float, optional
        Sum of memberships, default ``log2(k)``.

    Returns
    -------
    rho : (m,) float64
    sigma : (m,) float64, > 0
    """
    m, k = dist.shape
    if target is None:
        target = math.log2(k)
    dist = np.ascontiguousarray(dist, dtype=np.float64)
    valid = np.ascontiguousarray(valid, dtype=np.bool_)
    n_valid = int(np.count_nonzero(valid))
    mean_all = float(np.where(valid, dist, 0.0).sum() / max(n_valid, 1))
    rho = np.empty(m)
    sigma = np.empty(m)
    _smooth_rows(m * k * _SMOOTH_ITER, dist, valid, float(target), _SMOOTH_ITER, _SMOOTH_TOL, mean_all, rho, sigma)
    return rho, sigma


def _smooth_rows_impl(dist, valid, target, n_iter, tol, mean_all, rho, sigma):  # pragma: no cover - compiled
    """Row by row: ``rho`` the smallest positive valid distance, ``sigma`` by at most
    ``n_iter`` bisection steps (doubling while no upper bound is known; done once the
    memberships sum to ``target`` within ``tol``, as umap-learn's calibration), floored at
    ``_MIN_DIST_SCALE`` times the row's mean valid distance (the mean over all rows when
    the row has no positive distance)."""
    m, k = dist.shape
    for i in prange(m):
        r = np.inf
        total = 0.0
        cnt = 0
        for j in range(k):
            if valid[i, j]:
                d = dist[i, j]
                total += d
                cnt += 1
                if 0.0 < d < r:
                    r = d
        if not np.isfinite(r):
            r = 0.0
        lo = 0.0
        hi = np.inf
        mid = 1.0
        for _ in range(n_iter):
            s = 0.0
            for j in range(k):
                if valid[i, j]:
                    s += math.exp(-max(dist[i, j] - r, 0.0) / mid)
            if abs(s - target) < tol:
                break
            if s > target:
                hi = mid
            else:
                lo = mid
            mid = 0.5 * (lo + hi) if np.isfinite(hi) else min(2.0 * mid, 1e300)
        floor = _MIN_DIST_SCALE * (total / max(cnt, 1) if r > 0 else mean_all)
        rho[i] = r
        sigma[i] = max(mid, floor, 1e-12)


_smooth_rows = twins(_smooth_rows_impl, nogil=True)


def memberships(dist: np.ndarray, valid: np.ndarray, rho: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Fuzzy memberships ``exp(-max(d - rho, 0) / sigma)``, 0 where not ``valid``; (m, k)."""
    w = np.exp(-np.maximum(dist - rho[:, None], 0.0) / sigma[:, None])
    return np.where(valid, w, 0.0)


def fuzzy_graph(dist: np.ndarray, ind: np.ndarray):
    """Symmetric fuzzy simplicial set of a self-kNN result, as scipy CSR (n, n) float64."""
    import scipy.sparse as sp

    n, k = ind.shape
    valid = ind != np.arange(n)[:, None]
    rho, sigma = smooth_knn(dist, valid)
    w = memberships(dist, valid, rho, sigma)
    rows = np.repeat(np.arange(n), k)
    a = sp.csr_matrix((w.ravel(), (rows, ind.ravel())), shape=(n, n))
    a.eliminate_zeros()
    at = a.T.tocsr()
    g = (a + at - a.multiply(at)).tocsr()
    g.eliminate_zeros()
    g.sort_indices()
    return g


# --------------------------------------------------------------------------------------------
# curve parameters
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def curve_ab(min_dist: float, spread: float) -> tuple[float, float]:
    """Fit ``1 / (1 + a x^(2b))`` to the offset exponential defined by ``min_dist``/``spread``.

    Returns
    -------
    a, b : float
        For the defaults (0.1, 1.0) about (1.58, 0.90).
    """
    from scipy.optimize import curve_fit

    x = np.linspace(0.0, 3.0 * spread, 300)
    y = np.where(x < min_dist, 1.0, np.exp(-(x - min_dist) / spread))

    def f(x, a, b):
        return 1.0 / (1.0 + a * x ** (2.0 * b))

    (a, b), _ = curve_fit(f, x, y, p0=(1.0, 1.0), maxfev=10000)
    return float(a), float(b)


# --------------------------------------------------------------------------------------------
# SGD kernel
# --------------------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _clip4(v):
    if v > 4.0:
        return 4.0
    if v < -4.0:
        return -4.0
    return v


@njit(cache=True, nogil=True)
def _next_rand(state):  # pragma: no cover - compiled
    """xorshift64* step; returns (new state, 53-bit uniform in [0, 1))."""
    x = state
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    r = x * np.uint64(2685821657736338717)
    return x, (r >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True, fastmath=True)
def _sgd_epochs(
    head_emb,
    tail_emb,
    head,
    tail,
    eps,
    n_epochs,
    a,
    b,
    gamma,
    lr,
    neg_rate,
    seed,
    move_other,
):  # pragma: no cover - compiled
    """Optimise 2D ``head_emb`` (and ``tail_emb`` when ``move_other``) in place.

    head, tail : (E,) int64 edge end points (rows of head_emb / tail_emb);
    eps : (E,) float64 epochs per sample of each edge (1 for the strongest).
    The negative samples come from a xorshift64* stream seeded by ``seed``.
    """
    state = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(0x2545F4914F6CDD1D)
    if state == np.uint64(0):
        state = np.uint64(1)
    n_edges = head.shape[0]
    n_tail = tail_emb.shape[0]
    next_pos = eps.copy()
    eps_neg = eps / neg_rate
    next_neg = eps_neg.copy()
    two_ab = 2.0 * a * b
    two_gb = 2.0 * gamma * b
    for epoch in range(n_epochs):
        alpha = lr * (1.0 - epoch / n_epochs)
        fe = float(epoch)
        for e in range(n_edges):
            if next_pos[e] > fe:
                continue
            j = head[e]
            k = tail[e]
            yj0 = head_emb[j, 0]
            yj1 = head_emb[j, 1]
            dx = yj0 - tail_emb[k, 0]
            dy = yj1 - tail_emb[k, 1]
            d2 = dx * dx + dy * dy
            if d2 > 0.0:
                pb = math.exp(b * math.log(d2))
                coeff = -two_ab * pb / (d2 * (a * pb + 1.0))
                gx = _clip4(coeff * dx) * alpha
                gy = _clip4(coeff * dy) * alpha
                yj0 += gx
                yj1 += gy
                if move_other:
                    tail_emb[k, 0] -= gx
                    tail_emb[k, 1] -= gy
            next_pos[e] += eps[e]
            n_neg = int((fe - next_neg[e]) / eps_neg[e])
            for _ in range(n_neg):
                state, u = _next_rand(state)
                k = int(u * n_tail)
                if move_other and k == j:
                    continue
                dx = yj0 - tail_emb[k, 0]
                dy = yj1 - tail_emb[k, 1]
                d2 = dx * dx + dy * dy
                if d2 > 0.0:
                    coeff = two_gb / ((0.001 + d2) * (a * math.exp(b * math.log(d2)) + 1.0))
                    yj0 += _clip4(coeff * dx) * alpha
                    yj1 += _clip4(coeff * dy) * alpha
                else:
                    yj0 += 4.0 * alpha
                    yj1 += 4.0 * alpha
            head_emb[j, 0] = yj0
            head_emb[j, 1] = yj1
            next_neg[e] += n_neg * eps_neg[e]


@njit(cache=True, nogil=True)
def _point_state(seed, j):  # pragma: no cover - compiled
    """A non-zero xorshift64* state for point ``j`` of a run seeded ``seed`` (splitmix64)."""
    z = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(j + 1) * np.uint64(0xD1B54A32D192ED03)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z ^= z >> np.uint64(31)
    return z if z != np.uint64(0) else np.uint64(1)


def _place_epochs_impl(
    emb, ref, indptr, tail, eps, n_epochs, a, b, gamma, lr, neg_rate, seed, next_pos, next_neg
):  # pragma: no cover - compiled
    """Optimise the new points ``emb`` (m, 2) in place against the fixed ``ref`` (r, 2).

    Point ``j``'s edges are ``indptr[j]:indptr[j + 1]`` of ``tail`` (rows of ``ref``) and
    ``eps`` (epochs per sample); ``next_pos`` / ``next_neg`` (E,) are scratch. The fitted
    points do not move, so the new points do not interact: each is optimised on its own,
    all its epochs in turn, with a random stream of its own (``_point_state``), so the
    result does not depend on the thread count. The updates are those of ``_sgd_epochs``
    with ``move_other=False``.
    """
    n_tail = ref.shape[0]
    two_ab = 2.0 * a * b
    two_gb = 2.0 * gamma * b
    for j in prange(emb.shape[0]):
        lo = indptr[j]
        hi = indptr[j + 1]
        if hi == lo:
            continue
        state = _point_state(seed, j)
        y0 = emb[j, 0]
        y1 = emb[j, 1]
        for e in range(lo, hi):
            next_pos[e] = eps[e]
            next_neg[e] = eps[e] / neg_rate
        for epoch in range(n_epochs):
            alpha = lr * (1.0 - epoch / n_epochs)
            fe = float(epoch)
            for e in range(lo, hi):
                if next_pos[e] > fe:
                    continue
                k = tail[e]
                dx = y0 - ref[k, 0]
                dy = y1 - ref[k, 1]
                d2 = dx * dx + dy * dy
                if d2 > 0.0:
                    pb = math.exp(b * math.log(d2))
                    coeff = -two_ab * pb / (d2 * (a * pb + 1.0))
                    y0 += _clip4(coeff * dx) * alpha
                    y1 += _clip4(coeff * dy) * alpha
                next_pos[e] += eps[e]
                eps_neg = eps[e] / neg_rate
                n_neg = int((fe - next_neg[e]) / eps_neg)
                for _ in range(n_neg):
                    state, u = _next_rand(state)
                    k = int(u * n_tail)
                    dx = y0 - ref[k, 0]
                    dy = y1 - ref[k, 1]
                    d2 = dx * dx + dy * dy
                    if d2 > 0.0:
                        coeff = two_gb / ((0.001 + d2) * (a * math.exp(b * math.log(d2)) + 1.0))
                        y0 += _clip4(coeff * dx) * alpha
                        y1 += _clip4(coeff * dy) * alpha
                    else:
                        y0 += 4.0 * alpha
                        y1 += 4.0 * alpha
                next_neg[e] += n_neg * eps_neg
        emb[j, 0] = y0
        emb[j, 1] = y1


_place_epochs = twins(_place_epochs_impl, fastmath=True, nogil=True)


def place_epochs(m: int, n_fit: int, n_epochs: int | None) -> int:
    """Refinement epochs of :func:`place` for ``m`` new points.

    A third of the fit's epochs (at least 10) for up to 10 000 new points; beyond, 30
    unless ``n_epochs`` is given, as umap-learn's ``transform`` does (each new point moves
    against a fixed layout, and more points need no more epochs each).
    """
    if n_epochs is None:
        if m > 10_000:
            return 30
        n_epochs = default_epochs(n_fit)
    return max(10, int(n_epochs) // 3)


def _edges(graph, n_epochs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edge lists and epochs-per-sample of a fuzzy graph, weak edges pruned."""
    coo = graph.tocoo()
    w = coo.data
    wmax = float(w.max()) if w.size else 1.0
    keep = w >= wmax / n_epochs
    head = coo.row[keep].astype(np.int64)
    tail = coo.col[keep].astype(np.int64)
    eps = wmax / w[keep]
    return head, tail, np.ascontiguousarray(eps, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# initialisation
# --------------------------------------------------------------------------------------------


def _scale_init(Y: np.ndarray) -> np.ndarray:
    """Scale each column to [0, 10]."""
    Y = Y - Y.min(axis=0)
    span = Y.max(axis=0)
    span[span == 0] = 1.0
    return np.ascontiguousarray(10.0 * Y / span)


def spectral_init(graph, dim: int, seed: int) -> np.ndarray | None:
    """Eigenvectors 2..dim+1 of the normalised graph Laplacian, or None if not converged."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh

    n = graph.shape[0]
    deg = np.asarray(graph.sum(axis=1)).ravel()
    dinv = 1.0 / np.sqrt(np.maximum(deg, 1e-300))
    D = sp.diags(dinv)
    A = (D @ graph @ D).tocsr()
    rng = np.random.default_rng(seed)
    v0 = np.sqrt(deg) + 1e-3 * rng.standard_normal(n)
    try:
        vals, vecs = eigsh(A, k=dim + 1, which="LA", tol=1e-4, v0=v0, maxiter=n * 5)
    except Exception as exc:  # ARPACK non-convergence
        log.debug("spectral initialisation failed (%s); falling back to PCA", exc)
        return None
    order = np.argsort(vals)[::-1]
    vecs = vecs[:, order[1 : dim + 1]]
    s = np.sign(vecs[np.argmax(np.abs(vecs), axis=0), np.arange(dim)])
    s[s == 0] = 1.0
    return vecs * s


# --------------------------------------------------------------------------------------------
# public (private-module) entry points
# --------------------------------------------------------------------------------------------


def default_epochs(n: int) -> int:
    """Epoch count: 500 up to 2 000 points (cheap there), 200 beyond.

    umap-learn uses 500 up to 10 000 points. The layout time grows with the epoch count, so
    the shorter schedule beyond 2 000 points saves much of it, and it loses next to no
    trustworthiness: ``benchmarks/bench_projection.py`` at its full size (1e4 x 10, our 200
    epochs against umap-learn's 500) compares both on clustered and manifold data (results in
    ``benchmarks/results/bench_projection.json``).
    """
    return 500 if n <= 2_000 else 200


def fit(
    X: np.ndarray,
    *,
    n_neighbors: int = 15,
    min_dist: float = 0.1,
    spread: float = 1.0,
    n_epochs: int | None = None,
    learning_rate: float = 1.0,
    negative_sample_rate: int = 5,
    repulsion_strength: float = 1.0,
    init: str = "auto",
    seed: int = 0,
    n_jobs: int | None = None,
) -> np.ndarray:
    """Embed X (n, p) float64 into 2D; returns (n, 2) float64. See the module docstring."""
    from scipy.sparse.csgraph import connected_components

    n = X.shape[0]
    dim = 2
    dist, ind = exact_knn(X, n_neighbors, n_jobs=n_jobs)
    graph = fuzzy_graph(dist, ind)
    if n_epochs is None:
        n_epochs = default_epochs(n)
    Y: np.ndarray | None = None
    if init in ("auto", "spectral"):
        n_comp, _ = connected_components(graph, directed=False)
        if n_comp == 1:
            Y = spectral_init(graph, dim, seed)
        else:
            log.debug("kNN graph has %d components: PCA initialisation", n_comp)
        if Y is None and init == "spectral":
            log.info("spectral initialisation unavailable; using PCA")
    if Y is None and init in ("auto", "spectral", "pca"):
        Y = pca_scores(X, dim)
    if init == "random":
        Y = np.random.default_rng(seed).uniform(0, 10, size=(n, dim))
    if Y is None:
        raise ValueError(f"init must be 'auto', 'spectral', 'pca' or 'random', got {init!r}")
    rng = np.random.default_rng(seed)
    Y = _scale_init(Y + 1e-4 * np.std(Y) * rng.standard_normal(Y.shape))
    a, b = curve_ab(float(min_dist), float(spread))
    head, tail, eps = _edges(graph, n_epochs)
    _sgd_epochs(
        Y,
        Y,
        head,
        tail,
        eps,
        int(n_epochs),
        a,
        b,
        float(repulsion_strength),
        float(learning_rate),
        float(negative_sample_rate),
        int(seed % (2**32)),
        True,
    )
    return Y


def place(
    X_fit: np.ndarray,
    Y_fit: np.ndarray,
    X_new: np.ndarray,
    *,
    n_neighbors: int = 15,
    min_dist: float = 0.1,
    spread: float = 1.0,
    n_epochs: int | None = None,
    learning_rate: float = 1.0,
    negative_sample_rate: int = 5,
    repulsion_strength: float = 1.0,
    seed: int = 0,
    n_jobs: int | None = None,
    refine: bool = True,
) -> np.ndarray:
    """Place new points in an existing UMAP embedding (UMAP's out-of-sample transform).

    Each new point starts at the membership-weighted mean of its ``n_neighbors`` nearest
    fitted points' embeddings; with ``refine`` a short SGD (:func:`place_epochs`) then
    optimises the new points only, the fitted embedding held fixed. The new points do not
    interact, so the SGD runs on every core, each point with a random stream of its own.

    Returns
    -------
    (m, 2) float64
    """
    k = min(n_neighbors, X_fit.shape[0])
    dist, ind = exact_knn(X_fit, k, query=X_new, n_jobs=n_jobs, eps=PLACE_KNN_EPS)
    valid = np.ones_like(dist, dtype=bool)
    rho, sigma = smooth_knn(dist, valid)
    w = memberships(dist, valid, rho, sigma)
    wsum = w.sum(axis=1, keepdims=True)
    wn = w / np.where(wsum > 0, wsum, 1.0)
    Y_new = np.einsum("mk,mkd->md", wn, Y_fit[ind])
    Y_new = np.ascontiguousarray(Y_new)
    if not refine:
        return Y_new
    m = X_new.shape[0]
    n_ref = place_epochs(m, X_fit.shape[0], n_epochs)
    wmax = float(w.max()) if w.size else 1.0
    keep = w >= wmax / n_ref
    indptr = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(keep.sum(axis=1), out=indptr[1:])
    tail = np.ascontiguousarray(ind[keep], dtype=np.int64)
    eps = np.ascontiguousarray(wmax / w[keep])
    a, b = curve_ab(float(min_dist), float(spread))
    _place_epochs(
        int(eps.size) * n_ref,
        Y_new,
        np.ascontiguousarray(Y_fit, dtype=np.float64),
        indptr,
        tail,
        eps,
        int(n_ref),
        a,
        b,
        float(repulsion_strength),
        float(learning_rate) / 4.0,
        float(negative_sample_rate),
        int((seed + 1) % (2**32)),
        np.empty(eps.size),
        np.empty(eps.size),
    )
    return Y_new
