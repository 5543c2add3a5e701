"""Gaussian kernel density estimate of a 2D point set on a regular grid.

Implements the estimator of the paper (eq. 3-4),

.. math:: \\delta(\\mathbf{x}) = \\frac{1}{N} \\sum_k K_h(\\mathbf{x} - \\mathbf{x}_k),

with a Gaussian kernel of diagonal covariance ``diag(hx**2, hy**2)``, evaluated on a
``G x G`` grid in ``O(N + G**2 log G)`` (times a small Taylor-order factor):

1. *Binning with Taylor moments*: every point goes to its nearest grid node; with
   ``u = (offset from the node) / h`` per axis, the node also accumulates the moments
   ``w * ux**a * uy**b / (a! b!)`` for ``a + b <= Q`` (numba, one pass over the points).
   By the generating function of the (probabilists') Hermite polynomials,
   ``phi(x - u) = phi(x) * sum_a He_a(x) u**a / a!``, so the exact Gaussian sum equals
   the sum over moments of each moment grid convolved with ``He_a(x) He_b(y) phi(x, y)``
   sampled at the grid offsets. ``Q`` (1..8) is chosen from ``d / h`` so that the
   truncation error is below 1e-3 of a kernel's value out to 4 bandwidths from its
   centre. Plain linear binning (cloud-in-cell) has errors of several percent in the
   tails at ``h ~ 5 d``; this is exact to ~1e-4 there at the same cost class.
2. *Convolution*: separable, by zero-padded real FFTs (no wrap-around, also when the
   kernel is wider than the grid), the moment terms summed in the frequency domain.
   Kernels are truncated at 9 bandwidths.
3. Normalisation so that ``values.sum() * dx * dy == 1`` (this absorbs the mass of the
   kernels that falls outside the grid, < 0.3 % for ``margin=3``); values below
   ``1e-12 * values.max()`` (FFT round-off) are set to exactly 0, so the far field is an
   exact-0 plateau rather than noise.

Cost ``O(N Q**2 + Q**2 G**2 log G)``.

Grid
----
The grid covers the bounding box of the points widened by ``margin`` bandwidths on
each side (per axis, ``margin * h_k``), so the density has decayed to
``exp(-margin**2 / 2)`` of a point's peak at the border (1.1 % for ``margin=3``).
Node ``k`` along axis 0 is at ``x[k] = x0 + k * dx``.

Accuracy
--------
Relative to the exact kernel sum (evaluated at the nodes) the error is ~1e-4 wherever
the density exceeds 1e-3 of its maximum, for kernels at least as wide as a grid cell
(``h >= d``). Narrower kernels cannot be represented on the grid and are less accurate
(the Taylor order is capped at 8).

Bandwidth rules (``select_bandwidth``)
--------------------------------------
``"scott"``
    ``h_k = n**(-1/6) * s_k`` with ``s_k`` the (weighted) standard deviation of column
    ``k`` and ``n`` the (effective) number of points: Scott's rule ``n**(-1/(d+4))``
    in ``d = 2``.
``"silverman"``
    Silverman's factor ``(n * (d + 2) / 4) ** (-1 / (d + 4))`` equals ``n**(-1/6)`` in
    ``d = 2``, the same as Scott's; to make it useful it is combined with Silverman's
    robust spread ``s_k = min(std_k, IQR_k / 1.349)``.
``"botev"``
    The diffusion estimator of Botev, Grotowski and Kroese (2010, Ann. Stat. 38(5)),
    "improved Sheather-Jones" fixed point in 2D, computed from the discrete cosine
    transform of the data binned on 256 x 256 in the unit square that contains the
    points (bounding box widened by 10 % of its size on each side). The bandwidth is
    isotropic in that square, so ``h_x / h_y`` equals the ratio of the data ranges.
    Better than the normal-reference rules for multimodal data (they oversmooth).
    Falls back to Scott with a logged warning when the fixed point has no solution.
a float ``h`` or a pair ``(hx, hy)``
    Explicit bandwidths in embedding units.

With ``weights``, standard deviations are weighted and ``n`` is Kish's effective sample
size ``sum(w)**2 / sum(w**2)``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import _validate as v

__all__ = ["DensityGrid", "kde_grid", "select_bandwidth"]

log = logging.getLogger(__name__)

BANDWIDTH_RULES = ("scott", "silverman", "botev")  # names accepted as ``bandwidth``
#: least and largest grid size (nodes per axis)
GRID_SIZE_RANGE: tuple[int, int] = (16, 2048)
_TRUNCATE = 9.0  # kernel truncation, in bandwidths
_FLOOR = 1e-12  # relative round-off floor
_BOTEV_BINS = 256
_TAYLOR_TOL = 1e-3  # truncation error target of the binning expansion
_TAIL = 4.0  # ... at this many bandwidths from a point
_MAX_ORDER = 8


@dataclass(frozen=True)
class DensityGrid:
    """A density sampled on a uniform ``G x G`` grid.

    Attributes
    ----------
    values : np.ndarray
        ``(G, G)`` float64, ``values[i, j]`` is the density at ``(x[i], y[j])``;
        axis 0 corresponds to embedding column 0. Units: 1 / (embedding units)^2;
        ``values.sum() * dx * dy == 1``.
    x : np.ndarray
        ``(G,)`` node coordinates along embedding column 0 (uniform, increasing).
    y : np.ndarray
        ``(G,)`` node coordinates along embedding column 1 (uniform, increasing).
    bandwidth : np.ndarray
        ``(2,)`` kernel standard deviation per axis, embedding units.
    """

    values: np.ndarray
    x: np.ndarray
    y: np.ndarray
    bandwidth: np.ndarray

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x0, x1, y0, y1)``: coordinates of the first and last nodes per axis."""
        return (float(self.x[0]), float(self.x[-1]), float(self.y[0]), float(self.y[-1]))

    @property
    def spacing(self) -> tuple[float, float]:
        """``(dx, dy)``: node spacing per axis, embedding units."""
        return (
            (float(self.x[-1]) - float(self.x[0])) / (self.x.size - 1),
            (float(self.y[-1]) - float(self.y[0])) / (self.y.size - 1),
        )

    def to_grid(self, points: np.ndarray) -> np.ndarray:
        """Embedding coordinates -> fractional grid coordinates.

        Parameters
        ----------
        points : np.ndarray
            ``(n, 2)`` embedding coordinates.

        Returns
        -------
        np.ndarray
            ``(n, 2)`` float64 ``(i, j)``; node ``(k, l)`` is at ``(k, l)``.
        """
        p = v.as_points(points, "points", min_n=0)
        dx, dy = self.spacing
        return np.column_stack(((p[:, 0] - self.x[0]) / dx, (p[:, 1] - self.y[0]) / dy))

    def to_embedding(self, coords: np.ndarray) -> np.ndarray:
        """Fractional grid coordinates ``(n, 2)`` -> embedding coordinates ``(n, 2)``."""
        c = v.as_points(coords, "coords", min_n=0)
        dx, dy = self.spacing
        return np.column_stack((self.x[0] + c[:, 0] * dx, self.y[0] + c[:, 1] * dy))

    def evaluate(self, points: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of :attr:`values` at embedding points.

        Parameters
        ----------
        points : np.ndarray
            ``(n, 2)`` embedding coordinates.

        Returns
        -------
        np.ndarray
            ``(n,)`` float64 density; 0 outside the grid's extent.
        """
        c = self.to_grid(points)
        g0, g1 = self.values.shape
        inside = (c[:, 0] >= 0) & (c[:, 0] <= g0 - 1) & (c[:, 1] >= 0) & (c[:, 1] <= g1 - 1)
        ci = np.where(inside, c[:, 0], 0.0)
        cj = np.where(inside, c[:, 1], 0.0)
        i0 = np.minimum(np.floor(ci).astype(np.intp), g0 - 2)
        j0 = np.minimum(np.floor(cj).astype(np.intp), g1 - 2)
        fi = ci - i0
        fj = cj - j0
        v = self.values
        out = (
            v[i0, j0] * (1 - fi) * (1 - fj)
            + v[i0 + 1, j0] * fi * (1 - fj)
            + v[i0, j0 + 1] * (1 - fi) * fj
            + v[i0 + 1, j0 + 1] * fi * fj
        )
        return np.where(inside, out, 0.0)


# --------------------------------------------------------------------------- weighted statistics


def _weighted_stats(p: np.ndarray, w: np.ndarray | None) -> tuple[np.ndarray, float]:
    """Per-column standard deviation and effective sample size."""
    if w is None:
        return p.std(axis=0, ddof=1), float(p.shape[0])
    v1 = w.sum()
    v2 = np.square(w).sum()
    mean = (w[:, None] * p).sum(axis=0) / v1
    denom = v1 - v2 / v1
    if denom <= 0:
        return np.zeros(2), 1.0
    var = (w[:, None] * np.square(p - mean)).sum(axis=0) / denom
    return np.sqrt(var), float(v1 * v1 / v2)


def _weighted_iqr(p: np.ndarray, w: np.ndarray | None) -> np.ndarray:
    if w is None:
        q75, q25 = np.percentile(p, [75, 25], axis=0)
        return q75 - q25
    out = np.empty(2)
    for k in range(2):  # two columns, not a hot loop
        order = np.argsort(p[:, k], kind="stable")
        xs = p[order, k]
        cw = np.cumsum(w[order])
        mid = (cw - 0.5 * w[order]) / cw[-1]
        q25, q75 = np.interp([0.25, 0.75], mid, xs)
        out[k] = q75 - q25
    return out


# --------------------------------------------------------------------------- bandwidth


def select_bandwidth(
    points: np.ndarray,
    rule: str | float | Sequence[float] = "scott",
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """Kernel bandwidth per axis for a 2D point set.

    Parameters
    ----------
    points : np.ndarray
        ``(n, 2)`` embedding coordinates, ``n >= 2``, finite.
    rule : str or float or sequence of two floats
        ``"scott"``, ``"silverman"``, ``"botev"`` (see the module docstring), or an
        explicit bandwidth ``h`` (both axes) or ``(hx, hy)``, embedding units, > 0.
    weights : np.ndarray, optional
        ``(n,)`` non-negative point weights.

    Returns
    -------
    np.ndarray
        ``(2,)`` float64 kernel standard deviation per axis, embedding units.

    Raises
    ------
    ValueError
        For bad input, an unknown rule, a non-positive bandwidth, or data whose spread is
        zero along an axis (give an explicit bandwidth then).
    """
    p = v.as_points(points, "points", order="F")  # column-major: per-column reductions
    w = None if weights is None else v.as_weights(weights, p.shape[0])
    if not isinstance(rule, str):
        return _select_bandwidth(p, rule, w)
    # in units of a power of two near each column's magnitude (exact, see kde_grid)
    unit = np.ldexp(1.0, np.frexp(np.max(np.abs(p), axis=0))[1] - 1)
    return _select_bandwidth(p / unit, rule, w) * unit


def _select_bandwidth(p: np.ndarray, rule: object, w: np.ndarray | None) -> np.ndarray:
    if isinstance(rule, str):
        name = rule.strip().lower()
        if name not in BANDWIDTH_RULES:
            raise ValueError(
                f"bandwidth: unknown rule {rule!r}; use 'scott', 'silverman', 'botev', "
                "a positive float or a pair (hx, hy)"
            )
        std, n_eff = _weighted_stats(p, w)
        if name == "botev":
            h = _botev(p, w, n_eff)
            if h is not None:
                return h
            log.warning("botev bandwidth: fixed point not found, falling back to Scott's rule")
            name = "scott"
        spread = std
        if name == "silverman":
            iqr = _weighted_iqr(p, w) / 1.349
            spread = np.where(iqr > 0, np.minimum(std, iqr), std)
        if not (spread > 0).all():
            axis = int(np.argmin(spread))
            raise ValueError(
                f"points: zero spread along column {axis}; the {name!r} bandwidth rule "
                "is undefined, pass an explicit bandwidth"
            )
        return spread * n_eff ** (-1.0 / 6.0)
    if isinstance(rule, (bool, np.bool_)):
        raise ValueError(f"bandwidth must be a rule name or positive number(s), got {rule!r}")
    if v.is_number(rule):
        h = np.array([float(rule), float(rule)])
    else:
        try:
            h = np.asarray(rule, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"bandwidth must be a rule name or positive number(s), got {rule!r}") from None
        if h.shape == ():
            h = np.array([float(h), float(h)])
        if h.shape != (2,):
            raise ValueError(f"bandwidth must be a scalar or a pair (hx, hy), got shape {h.shape}")
    if not (np.isfinite(h).all() and (h > 0).all()):
        raise ValueError(f"bandwidth must be finite and > 0, got {h.tolist()}")
    return h


def _botev(p: np.ndarray, w: np.ndarray | None, n_eff: float) -> np.ndarray | None:
    """2D diffusion (improved Sheather-Jones) bandwidth, or None if no fixed point.

    Let ``f`` be the density rescaled to the unit square, expanded in the Neumann cosine
    basis ``f = sum a_k cos(pi k1 x) cos(pi k2 y)``. Then the squared L2 norm of a mixed
    derivative of ``f`` smoothed by a Gaussian of variance ``t`` (per axis) is

        psi_s(t) = sum_k w_k1 w_k2 a_k**2 (pi k1)**(2 s1) (pi k2)**(2 s2) exp(-pi**2 |k|**2 t)

    with ``w_0 = 1`` and ``w_k = 1/2`` otherwise. The AMISE-optimal time of a Gaussian
    KDE is ``t* = (2 pi N (psi_20 + 2 psi_11 + psi_02)) ** (-1/3)``; each ``psi_s`` with
    ``|s| < 5`` is estimated at its own AMSE-optimal pilot time, which depends on
    ``psi_{s+e1} + psi_{s+e2}``; the recursion stops at ``|s| = 5``, evaluated at ``t``
    itself. ``t`` is the fixed point of that map.
    """
    from scipy.fft import dct
    from scipy.optimize import brentq

    lo = p.min(axis=0)
    hi = p.max(axis=0)
    span = hi - lo
    if not (span > 0).all():
        axis = int(np.argmin(span))
        raise ValueError(
            f"points: zero spread along column {axis}; the 'botev' bandwidth rule is "
            "undefined, pass an explicit bandwidth"
        )
    lo = lo - 0.1 * span
    scale = 1.2 * span
    n = _BOTEV_BINS
    u = (p - lo) / scale
    idx = np.clip((u * n).astype(np.intp), 0, n - 1)
    hist = np.bincount(idx[:, 0] * n + idx[:, 1], weights=w, minlength=n * n).reshape(n, n).astype(np.float64)
    hist /= hist.sum()
    # unnormalised DCT-II: y_k = 2 sum_i p_i cos(pi k (i + 1/2) / n); a_0 = y_0 / 2, a_k = y_k
    a = dct(dct(hist, type=2, axis=0), type=2, axis=1)
    a[0, :] *= 0.5
    a[:, 0] *= 0.5
    wk = np.full(n, 0.5)
    wk[0] = 1.0
    a2 = np.square(a) * np.outer(wk, wk)
    k2 = np.arange(n, dtype=np.float64) ** 2
    pi2 = math.pi**2

    def psi(s1: int, s2: int, t: float) -> float:
        e = np.exp(-pi2 * k2 * t)
        vx = e * (pi2 * k2) ** s1
        vy = e * (pi2 * k2) ** s2
        return float(vx @ a2 @ vy)

    def dfact(s: int) -> float:  # (2s - 1)!!, with (-1)!! = 1
        return float(np.prod(np.arange(1, 2 * s, 2))) if s > 0 else 1.0

    def psi_hat(s1: int, s2: int, t: float, memo: dict) -> float:
        key = (s1, s2)
        if key in memo:
            return memo[key]
        order = s1 + s2
        if order >= 5:
            val = psi(s1, s2, t)
        else:
            nxt = psi_hat(s1 + 1, s2, t, memo) + psi_hat(s1, s2 + 1, t, memo)
            const = (1.0 + 2.0 ** (-(order + 1))) / 3.0
            if not nxt > 0:
                val = math.nan
            else:
                tau = (const * dfact(s1) * dfact(s2) / (math.pi * n_eff * nxt)) ** (1.0 / (2 + order))
                val = psi(s1, s2, tau)
        memo[key] = val
        return val

    def gap(t: float) -> float:
        memo: dict = {}
        total = psi_hat(2, 0, t, memo) + 2.0 * psi_hat(1, 1, t, memo) + psi_hat(0, 2, t, memo)
        if not (math.isfinite(total) and total > 0):
            return math.nan
        return t - (2.0 * math.pi * n_eff * total) ** (-1.0 / 3.0)

    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        lo_t, hi_t = 1e-9, 0.1
        g_lo, g_hi = gap(lo_t), gap(hi_t)
        if not (math.isfinite(g_lo) and math.isfinite(g_hi)) or g_lo * g_hi > 0:
            return None
        try:
            t = brentq(gap, lo_t, hi_t, xtol=1e-12, rtol=1e-10, maxiter=200)
        except (ValueError, RuntimeError):
            return None
    if not (math.isfinite(t) and t > 0):
        return None
    return math.sqrt(t) * scale


# --------------------------------------------------------------------------- KDE


def _taylor_order(rho: float) -> int:
    """Smallest Taylor order whose truncation error is below ``_TAYLOR_TOL`` (relative,
    at ``_TAIL`` bandwidths from a point) when offsets are at most ``rho / 2`` bandwidths."""
    u = 0.5 * rho * _TAIL
    term = u
    for q in range(1, _MAX_ORDER + 1):
        term *= u / (q + 1)  # u**(q+1) / (q+1)!
        if term <= _TAYLOR_TOL:
            return q
    return _MAX_ORDER


def _hermite_kernels(order: int, ratio: float, half: int) -> np.ndarray:
    """``(order + 1, 2 * half + 1)``: ``He_a(x) exp(-x**2 / 2)`` at ``x = k * ratio``,
    ``k = -half..half`` (probabilists' Hermite polynomials)."""
    x = np.arange(-half, half + 1, dtype=np.float64) * ratio
    out = np.empty((order + 1, x.size))
    out[0] = 1.0
    if order >= 1:
        out[1] = x
    for a in range(1, order):
        out[a + 1] = x * out[a] - a * out[a - 1]
    out *= np.exp(-0.5 * x * x)
    return out


def _hermite_convolve(moments: np.ndarray, order: int, ratio: np.ndarray) -> np.ndarray:
    """Sum over moments ``(a, b)`` of ``M_ab`` convolved with ``He_a(x) phi(x) He_b(y) phi(y)``.

    By the Hermite generating function, a unit point at offset ``u`` bandwidths from a
    node contributes ``phi(x - u) = phi(x) * sum_a He_a(x) u**a / a!`` per axis, so this is
    the Gaussian sum up to the truncated Taylor order. Linear ('same') convolutions by
    zero-padded real FFTs, summed in the frequency domain; no wrap-around.
    """
    from scipy.fft import irfft, next_fast_len, rfft

    g = moments.shape[1]
    half = [int(min(math.ceil(_TRUNCATE / r), g - 1)) for r in ratio]
    n0 = next_fast_len(g + 2 * half[0], real=True)
    n1 = next_fast_len(g + 2 * half[1], real=True)
    kx = rfft(_hermite_kernels(order, float(ratio[0]), half[0]), n0, axis=1)
    ky = rfft(_hermite_kernels(order, float(ratio[1]), half[1]), n1, axis=1)
    acc = np.zeros((n0 // 2 + 1, g), dtype=np.complex128)
    idx = 0
    for a in range(order + 1):  # at most _MAX_ORDER + 1 iterations over whole grids
        nb = order + 1 - a
        fm = rfft(moments[idx : idx + nb], n1, axis=2)  # (nb, g, n1 // 2 + 1)
        rows = np.einsum("bik,bk->ik", fm, ky[:nb])
        idx += nb
        part = irfft(rows, n1, axis=1)[:, half[1] : half[1] + g]
        acc += rfft(part, n0, axis=0) * kx[a][:, None]
    return irfft(acc, n0, axis=0)[half[0] : half[0] + g]


def _narrow_kernel_advice(p: np.ndarray, h: np.ndarray, d: np.ndarray, unit: np.ndarray) -> str:
    """Why the kernels are narrower than a grid cell, and what changes the result.

    Two causes look alike: far outlying points stretch the grid while the bulk keeps a
    narrow bandwidth (the common case on heavy-tailed attributes, where a finer grid only
    resolves the same one peak), or an explicit bandwidth that is simply small.
    """
    # the quartiles of a strided sample of at most ~1e5 points: a message needs no more
    q25, q75 = np.percentile(p[:: max(1, p.shape[0] // 100_000)], [25.0, 75.0], axis=0)
    span = p.max(axis=0) - p.min(axis=0)
    iqr = np.maximum(q75 - q25, np.finfo(np.float64).tiny)
    stretch = float(np.max(span / iqr))
    text = (
        f"bandwidth {(h * unit).tolist()} is narrower than a grid cell {(d * unit).tolist()}, "
        "so the density is a set of isolated spikes"
    )
    if stretch > 20.0:
        return (
            f"{text}: a few far points stretch the grid to {stretch:.0f} times the spread of the middle "
            "half of the points. A larger grid_size does not change the peaks found: transform or "
            "leave out the heavy-tailed attributes (transform='auto', the default preparation), "
            "or pass a larger bandwidth"
        )
    return f"{text}: pass a larger bandwidth (or a bandwidth rule such as 'scott'), or a larger grid_size"


def kde_grid(
    points: np.ndarray,
    grid_size: int = 128,
    bandwidth: str | float | Sequence[float] = "scott",
    margin: float = 3.0,
    weights: np.ndarray | None = None,
) -> DensityGrid:
    """Gaussian KDE of 2D points on a ``grid_size x grid_size`` grid (binned + FFT).

    Parameters
    ----------
    points : np.ndarray
        ``(n, 2)`` embedding coordinates, ``n >= 2``, finite. Not modified.
    grid_size : int
        Nodes per axis ``G``, 16 <= G <= 2048.
    bandwidth : str or float or sequence of two floats
        A rule (``"scott"``, ``"silverman"``, ``"botev"``) or explicit kernel standard
        deviation(s) in embedding units; see :func:`select_bandwidth`.
    margin : float
        The grid spans the points' bounding box widened by ``margin * h_k`` on each side
        of axis ``k``. Must be >= 0; with 0 the box must have positive size.
    weights : np.ndarray, optional
        ``(n,)`` non-negative point weights (the estimate is the weighted mean of kernels).

    Returns
    -------
    DensityGrid
        ``values`` of shape ``(G, G)``, ``values.sum() * dx * dy == 1``.

    Raises
    ------
    ValueError
        For bad arguments (the message names the argument) or degenerate data: also
        points far from 0 with a tiny spread (a grid cell below 1024 float64 ulps of the
        grid's coordinates, ~2.3e-13 relative) or whose density leaves the float64 range. Any other finite
        points are estimated exactly as their rescaled copy would be: the computation
        runs in units of a power of two near each column's magnitude.

    Examples
    --------
    Two points 4 apart with unit kernels: the density at a point is
    ``(1 + exp(-8)) / (4 pi)``, half way between them ``2 exp(-2) / (4 pi)``:

    >>> d = kde_grid([[0.0, 0.0], [4.0, 0.0]], grid_size=65, bandwidth=1.0, margin=6.0)
    >>> d.values.shape, d.extent, d.spacing  # the points' box widened by 6 bandwidths
    ((65, 65), (-6.0, 10.0, -6.0, 6.0), (0.25, 0.1875))
    >>> exact = np.array([1 + np.exp(-8), 2 * np.exp(-2)]) / (4 * np.pi)
    >>> d.evaluate([[0.0, 0.0], [2.0, 0.0]]).round(5).tolist(), exact.round(5).tolist()
    ([0.0796, 0.02154], [0.0796, 0.02154])
    >>> round(float(d.values.sum() * d.spacing[0] * d.spacing[1]), 12)
    1.0
    """
    p = v.as_points(points, "points", order="F")  # column-major: per-column reductions
    g = v.as_int(grid_size, "grid_size", *GRID_SIZE_RANGE)
    margin = v.as_float(margin, "margin", low=0.0)
    w = None if weights is None else v.as_weights(weights, p.shape[0])
    # The estimate is equivariant under scaling each axis, so compute in units of a power
    # of two near each column's magnitude (exact: no rounding changes), which keeps the
    # variances, the grid and the densities inside the float64 range for any finite points.
    exponent = np.frexp(np.max(np.abs(p), axis=0))[1] - 1
    unit = np.ldexp(1.0, exponent)
    p = p / unit
    if isinstance(bandwidth, str):
        h = _select_bandwidth(p, bandwidth, w)
    else:
        with np.errstate(over="ignore", under="ignore"):  # checked below
            h = _select_bandwidth(p, bandwidth, w) / unit
        if not (np.isfinite(h).all() and (h >= np.finfo(np.float64).tiny).all()):
            raise ValueError(
                f"bandwidth {bandwidth!r} is out of the float64 range relative to the points' magnitude {unit.tolist()}"
            )

    with np.errstate(over="ignore"):  # checked below
        lo = p.min(axis=0) - margin * h
        hi = p.max(axis=0) + margin * h
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(
            f"margin {margin!r} times the bandwidth {(h * unit).tolist()} takes the grid out of the float64 range"
        )
    if not (hi > lo).all():
        raise ValueError(
            "points: all points coincide along an axis and margin is 0, so the grid "
            "would have zero size; use margin > 0"
        )
    d = (hi - lo) / (g - 1)
    # nodes that float64 cannot tell apart (points far from 0 with a tiny spread)
    if not (d > 1024 * np.spacing(np.maximum(np.abs(lo), np.abs(hi)))).all():
        raise ValueError(
            "points: their spread is too small relative to their distance from 0 for a float64 grid "
            f"(cell {(d * unit).tolist()} at coordinates up to {(np.maximum(np.abs(lo), np.abs(hi)) * unit).tolist()}); "
            "subtract their mean first"
        )
    rho = float(np.max(d / h))
    if rho > 1.0:
        log.warning("kde_grid: %s", _narrow_kernel_advice(p, h, d, unit))
    order = _taylor_order(rho)
    from ._density_kernels import taylor_binning

    moments = taylor_binning(p, np.empty(0) if w is None else w, lo[0], lo[1], d[0], d[1], h[0], h[1], g, order)
    dens = _hermite_convolve(np.ascontiguousarray(np.moveaxis(moments, 2, 0)), order, d / h)
    np.maximum(dens, 0.0, out=dens)
    top = dens.max()
    if not top > 0:  # kernels far narrower than a grid cell (an explicit bandwidth)
        raise ValueError("points: the density is zero everywhere on the grid (bandwidth far below a grid cell)")
    dens[dens < _FLOOR * top] = 0.0
    dens /= dens.sum() * d[0] * d[1]

    x = (lo[0] + d[0] * np.arange(g)) * unit[0]
    y = (lo[1] + d[1] * np.arange(g)) * unit[1]
    with np.errstate(over="ignore", under="ignore"):
        dens = np.ldexp(dens, -int(exponent.sum()))  # a density: 1 / units^2 (one exact step)
    # every kept value (down to _FLOOR of the peak) a normal float: full precision
    if not (dens.max() >= np.finfo(np.float64).tiny / _FLOOR and np.isfinite(dens.sum())):
        raise ValueError(
            f"points: their spread (about {unit.tolist()} per axis) is so large or small that the density "
            "(1 / area) leaves the float64 range; rescale the points"
        )
    return DensityGrid(values=dens, x=x, y=y, bandwidth=h * unit)
