"""A compact t-SNE (t-distributed stochastic neighbour embedding) for small feature counts.

Private module behind :func:`napari_volume_puzzle.auto.projection.project` (``method="tsne"``).
After van der Maaten & Hinton (2008) with the usual accelerations:

* input affinities only between each point and its ``3 * perplexity`` exact nearest
  neighbours (scipy's KD tree), bandwidths by vectorised bisection on the entropy,
  symmetrised ``P = (P_cond + P_cond.T) / (2 n)``;
* attractive forces summed over those sparse edges in a numba kernel;
* repulsive forces and the normalisation ``Z`` by interpolating unit charges onto a regular
  grid (cloud-in-cell, bilinear), convolving with the kernels ``1 / (1 + r^2)`` and
  ``1 / (1 + r^2)^2`` by FFT and interpolating back (the idea of Linderman et al. 2019,
  "Fast interpolation-based t-SNE", with linear instead of polynomial interpolation);
* PCA initialisation scaled to a standard deviation of 1e-4, early exaggeration 12 for 250
  iterations (momentum 0.5), then momentum 0.8, per-coordinate gains, learning rate
  ``n / 12`` (Belkina et al. 2019), 750 iterations in all.

Deterministic: no random numbers after the PCA initialisation; numba kernels run on one
thread; the FFTs' thread count does not change their result.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numba import njit

from .projection import pca_scores

log = logging.getLogger(__name__)

#: target grid spacing of the repulsion grid, in embedding units (the kernel's width is 1)
GRID_SPACING = 0.5
#: most grid cells per side (the spacing grows beyond GRID_SPACING * MAX_CELLS)
MAX_CELLS = 320
_MIN_CELLS = 16
_BISECT_ITER = 64


def _knn_no_self(X: np.ndarray, k: int, n_jobs: int | None) -> tuple[np.ndarray, np.ndarray]:
    """k nearest neighbours of each row of X, the row itself excluded; (n, k) each."""
    from ._umap import exact_knn

    n = X.shape[0]
    dist, ind = exact_knn(X, k + 1, n_jobs=n_jobs)
    valid = ind != np.arange(n)[:, None]
    missing_self = valid.all(axis=1)  # duplicates pushed the point out: drop the farthest
    valid[missing_self, -1] = False
    order = np.argsort(~valid, axis=1, kind="stable")[:, :k]
    return (np.take_along_axis(dist, order, axis=1), np.take_along_axis(ind, order, axis=1))


def conditional_p(dist: np.ndarray, perplexity: float) -> np.ndarray:
    """Row-stochastic Gaussian affinities with the given perplexity (vectorised bisection).

    Parameters
    ----------
    dist : (m, k) float64
        Distances to k neighbours.
    perplexity : float
        Target ``exp(entropy)`` of each row, clipped below k.

    Returns
    -------
    (m, k) float64, rows summing to 1.
    """
    m, k = dist.shape
    target = math.log(min(perplexity, k - 1e-6)) if k > 1 else 0.0
    d2 = dist**2
    d2 = d2 - d2.min(axis=1, keepdims=True)
    lo = np.zeros(m)
    hi = np.full(m, np.inf)
    beta = np.ones(m)
    scale = np.maximum(d2.mean(axis=1), 1e-300)
    beta = beta / scale
    for _ in range(_BISECT_ITER):
        e = np.exp(-d2 * beta[:, None])
        s = e.sum(axis=1)
        H = np.log(s) + beta * (d2 * e).sum(axis=1) / s
        too_flat = target < H  # entropy too high -> sharpen (raise beta)
        lo = np.where(too_flat, beta, lo)
        hi = np.where(too_flat, hi, beta)
        beta = np.where(np.isfinite(hi), 0.5 * (lo + hi), np.minimum(2.0 * beta, 1e300))
    e = np.exp(-d2 * beta[:, None])
    return e / e.sum(axis=1, keepdims=True)


def joint_p(X: np.ndarray, perplexity: float, n_jobs: int | None):
    """Symmetric sparse input affinities P (CSR (n, n), sums to 1)."""
    import scipy.sparse as sp

    n = X.shape[0]
    k = min(n - 1, int(3 * perplexity))
    dist, ind = _knn_no_self(X, k, n_jobs)
    pc = conditional_p(dist, perplexity)
    rows = np.repeat(np.arange(n), k)
    P = sp.csr_matrix((pc.ravel(), (rows, ind.ravel())), shape=(n, n))
    P = ((P + P.T) / (2.0 * n)).tocsr()
    P.sort_indices()
    return P


@njit(cache=True, nogil=True)
def _attractive(Y, indptr, indices, data, out):  # pragma: no cover - compiled
    """out[i] = sum_j p_ij (y_i - y_j) / (1 + |y_i - y_j|^2)."""
    n = Y.shape[0]
    for i in range(n):
        ax = 0.0
        ay = 0.0
        yi0 = Y[i, 0]
        yi1 = Y[i, 1]
        for t in range(indptr[i], indptr[i + 1]):
            j = indices[t]
            dx = yi0 - Y[j, 0]
            dy = yi1 - Y[j, 1]
            w = data[t] / (1.0 + dx * dx + dy * dy)
            ax += w * dx
            ay += w * dy
        out[i, 0] = ax
        out[i, 1] = ay


@njit(cache=True, nogil=True)
def _spread(Y, lo0, lo1, h, G, charges):  # pragma: no cover - compiled
    """Cloud-in-cell unit charges on a G x G node grid; charges (N, N) zeroed, N >= G."""
    n = Y.shape[0]
    for i in range(n):
        fx = (Y[i, 0] - lo0) / h
        fy = (Y[i, 1] - lo1) / h
        ix = min(int(fx), G - 2)
        iy = min(int(fy), G - 2)
        tx = fx - ix
        ty = fy - iy
        charges[ix, iy] += (1.0 - tx) * (1.0 - ty)
        charges[ix + 1, iy] += tx * (1.0 - ty)
        charges[ix, iy + 1] += (1.0 - tx) * ty
        charges[ix + 1, iy + 1] += tx * ty


@njit(cache=True, nogil=True)
def _gather(Y, lo0, lo1, h, G, fields, out):  # pragma: no cover - compiled
    """Bilinear samples of fields (3, N, N) at each point; out (n, 4).

    out[:, 3] is the point's own smeared contribution to field 0, ``sum_ab w_a w_b K1(a-b)``
    over its four cell corners, which the caller subtracts from Z.
    """
    n = Y.shape[0]
    h2 = h * h
    k_edge = 1.0 / (1.0 + h2)
    k_diag = 1.0 / (1.0 + 2.0 * h2)
    for i in range(n):
        fx = (Y[i, 0] - lo0) / h
        fy = (Y[i, 1] - lo1) / h
        ix = min(int(fx), G - 2)
        iy = min(int(fy), G - 2)
        tx = fx - ix
        ty = fy - iy
        w00 = (1.0 - tx) * (1.0 - ty)
        w10 = tx * (1.0 - ty)
        w01 = (1.0 - tx) * ty
        w11 = tx * ty
        for c in range(3):
            out[i, c] = (
                w00 * fields[c, ix, iy]
                + w10 * fields[c, ix + 1, iy]
                + w01 * fields[c, ix, iy + 1]
                + w11 * fields[c, ix + 1, iy + 1]
            )
        same = w00 * w00 + w10 * w10 + w01 * w01 + w11 * w11
        edge = 2.0 * (w00 * w10 + w00 * w01 + w11 * w10 + w11 * w01)
        diag = 2.0 * (w00 * w11 + w10 * w01)
        out[i, 3] = same + edge * k_edge + diag * k_diag


_KERNEL_CACHE: dict[tuple[int, float], np.ndarray] = {}


def _kernel_fft(N: int, G: int, h: float, workers: int | None) -> np.ndarray:
    """rfft2 of the kernels 1/(1+r^2), x/(1+r^2)^2, y/(1+r^2)^2 sampled at the grid offsets."""
    from scipy import fft as sfft

    key = (N, h)
    hit = _KERNEL_CACHE.get(key)
    if hit is not None:
        return hit
    off = np.arange(N, dtype=np.float64)
    off = np.where(off < G, off, off - N) * h
    ox = off[:, None]
    oy = off[None, :]
    k1 = 1.0 / (1.0 + ox * ox + oy * oy)
    k2 = k1 * k1
    kern = np.empty((3, N, N), dtype=np.float32)
    kern[0] = k1
    kern[1] = ox * k2
    kern[2] = oy * k2
    kf = sfft.rfft2(kern, workers=workers)
    if len(_KERNEL_CACHE) >= 4:
        _KERNEL_CACHE.clear()
    _KERNEL_CACHE[key] = kf
    return kf


def _grid_geometry(span: float, spacing: float, max_cells: int) -> tuple[float, int, int]:
    """Grid spacing h, node count G and FFT length N for an embedding of the given span.

    h is ``spacing``, except that it shrinks (in 5 % steps) while the embedding is smaller
    than ``_MIN_CELLS`` cells and grows (in 5 % steps) when it would need more than
    ``max_cells``; G is rounded up to a multiple of 16. Both change rarely between
    iterations, so the kernel transforms are reused.
    """
    from scipy import fft as sfft

    h = spacing
    small = span / _MIN_CELLS
    if small < spacing:
        h = spacing * 1.05 ** math.floor(math.log(small / spacing) / math.log(1.05))
    elif span / spacing > max_cells:
        h = spacing * 1.05 ** math.ceil(math.log(span / (spacing * max_cells)) / math.log(1.05))
    G = max(_MIN_CELLS, 16 * math.ceil((span / h + 2.0) / 16.0))
    N = sfft.next_fast_len(2 * G - 1, real=True)
    return h, G, N


def repulsion(
    Y: np.ndarray, *, workers: int | None = None, spacing: float = GRID_SPACING, max_cells: int = MAX_CELLS
) -> tuple[np.ndarray, float]:
    """Unnormalised repulsive forces and the normalisation Z by grid interpolation + FFT.

    Charges are spread bilinearly onto a grid, convolved (FFT, float32) with
    ``1 / (1 + r^2)`` and with its gradient's kernel ``r / (1 + r^2)^2``, and interpolated
    back bilinearly. A point's own charge contributes nothing to its force (the kernel is odd
    and the spreading symmetric); its smeared contribution to Z is computed exactly and
    subtracted.

    Parameters
    ----------
    Y : (n, 2) float64
        Embedding.
    workers : int, optional
        FFT threads.
    spacing : float
        Target grid spacing in embedding units.
    max_cells : int
        Most cells per side before the spacing grows.

    Returns
    -------
    rep : (n, 2) float64
        ``sum_j (y_i - y_j) / (1 + |y_i - y_j|^2)^2`` (approximate).
    Z : float
        ``sum_{i != j} 1 / (1 + |y_i - y_j|^2)`` (approximate).
    """
    from scipy import fft as sfft

    n = Y.shape[0]
    lo = Y.min(axis=0) - 1e-9
    span = max(float((Y.max(axis=0) - lo).max()), 1e-12)
    h, G, N = _grid_geometry(span, spacing, max_cells)
    kf = _kernel_fft(N, G, h, workers)
    charges = np.zeros((N, N))
    _spread(Y, float(lo[0]), float(lo[1]), h, G, charges)
    qf = sfft.rfft2(charges.astype(np.float32), workers=workers)
    fields = sfft.irfft2(kf * qf[None], s=(N, N), workers=workers)
    vals = np.empty((n, 4))
    _gather(Y, float(lo[0]), float(lo[1]), h, G, np.ascontiguousarray(fields), vals)
    Z = float((vals[:, 0] - vals[:, 3]).sum())
    # every pair is at most span * sqrt(2) apart: a lower bound that keeps 1/Z finite
    Z_min = n * (n - 1) / (1.0 + 2.0 * span * span)
    return np.ascontiguousarray(vals[:, 1:3]), max(Z, Z_min, 1e-300)


def fit(
    X: np.ndarray,
    *,
    perplexity: float = 30.0,
    n_iter: int = 750,
    early_exaggeration: float = 12.0,
    exaggeration_iter: int = 250,
    learning_rate: float | None = None,
    seed: int = 0,
    n_jobs: int | None = None,
) -> np.ndarray:
    """Embed X (n, p) float64 into 2D by t-SNE; returns (n, 2) float64.

    ``seed`` only breaks ties in the PCA initialisation (a 1e-8-relative jitter), so results
    are reproducible and nearly seed-independent, as with PCA-initialised t-SNE generally.
    """
    n = X.shape[0]
    P = joint_p(X, perplexity, n_jobs)
    indptr = P.indptr.astype(np.int64)
    indices = P.indices.astype(np.int64)
    data = P.data.astype(np.float64)
    Y = pca_scores(X, 2)
    rng = np.random.default_rng(seed)
    sd = float(Y[:, 0].std()) or 1.0
    Y = Y + 1e-8 * sd * rng.standard_normal(Y.shape)
    Y = np.ascontiguousarray(Y * (1e-4 / sd))
    lr = float(learning_rate) if learning_rate is not None else max(n / early_exaggeration, 50.0)
    update = np.zeros_like(Y)
    gains = np.ones_like(Y)
    attr = np.empty_like(Y)
    for it in range(n_iter):
        ex = early_exaggeration if it < exaggeration_iter else 1.0
        mom = 0.5 if it < exaggeration_iter else 0.8
        _attractive(Y, indptr, indices, data, attr)
        rep, Z = repulsion(Y, workers=n_jobs)
        grad = 4.0 * (ex * attr - rep / Z)
        same = np.sign(grad) == np.sign(update)
        gains = np.where(same, gains * 0.8, gains + 0.2)
        np.maximum(gains, 0.01, out=gains)
        update = mom * update - lr * gains * grad
        Y = Y + update
        Y -= Y.mean(axis=0)
    return np.ascontiguousarray(Y)


#: fitted neighbours a placed point is averaged from (fewer keep clusters' fine structure:
#: at n = 6 000 blobs, trustworthiness 0.968 / 0.970 / 0.974 for k = 30 / 10 / 5)
PLACE_NEIGHBORS = 5


def place(
    X_fit: np.ndarray,
    Y_fit: np.ndarray,
    X_new: np.ndarray,
    *,
    perplexity: float = 30.0,
    n_jobs: int | None = None,
) -> np.ndarray:
    """Place new points at the affinity-weighted mean of their nearest fitted points.

    Each new point takes its ``PLACE_NEIGHBORS`` nearest fitted points with Gaussian weights
    of perplexity ``k / 3`` (at least 1.5). ``perplexity`` (of the fit) is accepted for
    symmetry and unused. Returns (m, 2) float64.
    """
    from ._umap import exact_knn

    k = int(min(PLACE_NEIGHBORS, X_fit.shape[0]))
    dist, ind = exact_knn(X_fit, k, query=X_new, n_jobs=n_jobs)
    if k == 1:
        return np.ascontiguousarray(Y_fit[ind[:, 0]])
    w = conditional_p(dist, max(1.5, k / 3.0))
    return np.ascontiguousarray(np.einsum("mk,mkd->md", w, Y_fit[ind]))
