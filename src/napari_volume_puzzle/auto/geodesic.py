"""Geodesic interpolation factor sigma on a 2-D density (paper section 3.2, fig. 3).

For a sample ``x`` of the 2-D attribute embedding the streamline of the
density gradient through ``x`` is followed forward (ascent) to a peak and
backward (descent) to a valley of the Morse-Smale complex. With ``d_p`` and
``d_v`` the arc lengths of the two halves,

    sigma = d_v / (d_p + d_v),

so sigma = 1 at a peak and 0 at a valley. :func:`linear_sigma` is the straight
line alternative of fig. 3c.

Conventions
-----------
* The density is sampled on a grid: ``values[i, j]`` is the density at node
  ``(i, j)``; node ``k`` sits at grid coordinate ``k``; axis 0 is embedding
  column 0. ``spacing = (dx, dy)`` is the node spacing in embedding units
  (it may differ per axis).
* Sample positions (``coords``) are fractional grid coordinates ``(i, j)``;
  positions outside the grid box ``[0, G0 - 1] x [0, G1 - 1]`` are clipped
  onto it.
* All distances (``d_peak``, ``d_valley``) are in embedding units.
* ``maxima`` / ``minima`` (m, 2) / (k, 2) are integer node indices;
  ``ascending`` / ``descending`` (G0, G1) give, per node, the index into
  ``maxima`` / ``minima`` of the manifold the node belongs to (the
  ``MorseSmaleComplex`` fields of :mod:`napari_volume_puzzle.auto.morse`).

Integration
-----------
The gradient is taken by central differences of ``values`` (one-sided at the
border), divided by the spacing, and sampled with bilinear interpolation. A
streamline is integrated with classic fourth-order Runge-Kutta in a
unit-speed parametrisation (``step`` grid cells per step; the embedding arc
length is integrated alongside with the same RK4 weights). A streamline stops

* within one grid cell of the critical point of the manifold it is in (the
  label of its nearest node),
* where the gradient magnitude falls to ``grad_tol * max |gradient|``,
* where the four RK4 stages of a step disagree in direction (one turns by
  more than ~45 degrees from the first) even after halving the step six
  times: the streamline has run into a density extremum, which happens at a
  low-persistence local maximum (minimum) that simplification removed;
  (a halved step grows back after each accepted step),
* where it stops making progress (net displacement below a quarter of the
  path length over every 8 cells of path: creeping on the spot),
* after ``max_steps`` steps (including rejected, halved ones).

**Valleys on the grid boundary.** A minimum that lies on the boundary of the
grid stands for the outside of the grid (``morse.morse_smale`` drains the whole
boundary of a KDE grid into one such *outer minimum*; the density goes on
decreasing beyond the grid). A descending streamline in the manifold of such
a minimum ends where it reaches the boundary, with no straight segment added:
``d_valley`` is the arc length to the border (if it stalls before, the
straight distance to the nearest border point is added). Elsewhere on the border the
outward component of the gradient is removed, so a streamline slides along
the border instead of leaving the grid.

**Which peak and valley.** The peak (valley) of a sample is the label of the
node nearest to the point where its ascending (descending) streamline
*ends*, not of the node nearest to the sample: a sample just across a
discrete separatrix gets the extremum its streamline really reaches. At the
end point the straight distance to that label's critical point is added to
the arc length. This is also how merged manifolds are handled: a streamline
that stalls at a removed local maximum inside a merged basin is continued by
a straight segment to the surviving peak ``maxima[label]``.

Speed
-----
:func:`geodesic_sigma` with ``per_sample="auto"`` traces streamlines from the
grid nodes around the samples (in parallel, numba), and bilinearly
interpolates ``d_peak`` and ``d_valley`` at every sample whose grid cell has
four corners reach the same (peak, valley) pair with sigmas that differ by at
most ``auto_threshold`` (0.1); sigma is then computed from the interpolated
distances, so ``sigma == d_valley / (d_peak + d_valley)`` holds for every
sample (interpolating sigma itself instead was measured to be no more
accurate). Samples in the other cells get their own streamlines: cells that
straddle a separatrix, and cells where sigma is steep or jumps, e.g. where
the corner streamlines reach the same extremum by different routes (around
both sides of a saddle to the outer minimum, typically). Their streamlines run
only until they reach a cell of the first kind, where the interpolated node
length takes over (the rest of the way is what interpolation gives there
anyway): on the 1e6-sample KDE of ``benchmarks/bench_geodesic.py`` this halves
the time of "auto" and moves its p99 |sigma error| against integrating every
sample to the end from 0.0339 to 0.0343 (largest error 0.1125 either way).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .. import _validate as v
from .._numba import parallel_section

__all__ = [
    "SigmaResult",
    "geodesic_sigma",
    "linear_sigma",
    "sigma_field",
    "trace_streamline",
]

_log = logging.getLogger(__name__)

_PER_SAMPLE = ("auto", "all", "none")
_MIN_STEP_FRACTION = 1.0 / 64.0
# default max_step / step
_DEFAULT_GROWTH = 1.0


@dataclass(frozen=True)
class SigmaResult:
    """Interpolation factor and distances, per sample (or per grid node).

    Attributes
    ----------
    sigma : np.ndarray
        (n,) float64 in [0, 1]: ``d_valley / (d_peak + d_valley)``; 1 at a
        peak, 0 at a valley (0.5 in the degenerate case of both distances 0).
    peak : np.ndarray
        (n,) int64 index into ``maxima``.
    valley : np.ndarray
        (n,) int64 index into ``minima``.
    d_peak : np.ndarray
        (n,) float64 arc length to the peak, embedding units.
    d_valley : np.ndarray
        (n,) float64 arc length to the valley, embedding units.

    :func:`sigma_field` returns the same fields shaped (G0, G1).
    """

    sigma: np.ndarray
    peak: np.ndarray
    valley: np.ndarray
    d_peak: np.ndarray
    d_valley: np.ndarray

    def __len__(self) -> int:
        return int(self.sigma.shape[0])


# --------------------------------------------------------------------------- validation


def _check_nodes(points: Any, name: str, shape: tuple[int, int]) -> np.ndarray:
    """``(m, 2)`` int64 node indices inside the grid, ``m >= 1`` (critical points)."""
    arr = v.as_int_array(points, name, shape=(None, 2), min_rows=1)
    inside = np.all(arr >= 0) and np.all(arr[:, 0] < shape[0]) and np.all(arr[:, 1] < shape[1])
    if not inside:
        raise ValueError(f"{name} must be node indices inside the grid of shape {shape}")
    return arr


def _check_extrema(maxima: Any, minima: Any, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    return _check_nodes(maxima, "maxima", shape), _check_nodes(minima, "minima", shape)


def _check_labels(labels: Any, name: str, shape: tuple[int, int], count: int, what: str) -> np.ndarray:
    """Manifold labels per node: int64 indices into the ``count`` critical points ``what``."""
    arr = v.as_int_array(labels, name)
    if arr.shape != shape:
        raise ValueError(f"{name} must have the grid's shape {shape}, got {arr.shape}")
    if arr.size and (arr.min() < 0 or arr.max() >= count):
        raise ValueError(f"{name} must hold indices into {what} in [0, {count}), got range [{arr.min()}, {arr.max()}]")
    return arr


def _check_coords(coords: Any, shape: tuple[int, int], name: str = "coords") -> np.ndarray:
    """``(n, 2)`` fractional grid coordinates, clipped onto the grid box (a new array)."""
    out = v.as_float_array(coords, name, shape=(None, 2), finite=True)
    np.clip(out[:, 0], 0.0, shape[0] - 1, out=out[:, 0])
    np.clip(out[:, 1], 0.0, shape[1] - 1, out=out[:, 1])
    return out


def _check_step(
    step: Any, max_steps: Any, grad_tol: Any, shape: tuple[int, int], max_step: Any = None
) -> tuple[float, int, float, float]:
    """RK4 step (grid cells), step count, gradient tolerance and largest step, with defaults."""
    h = v.as_float(step, "step", low=0.0, low_open=True)
    h_max = v.as_optional_float(max_step, "max_step")
    if h_max is None:
        h_max = _DEFAULT_GROWTH * h
    elif h_max < h:
        raise ValueError(f"max_step must be >= step ({h}) or None, got {max_step!r}")
    n_steps = v.as_optional_int(max_steps, "max_steps", low=1)
    if n_steps is None:
        n_steps = int(math.ceil(2.0 * (shape[0] + shape[1]) / h))
    tol = v.as_float(grad_tol, "grad_tol", 0.0, 1.0, high_open=True)
    return h, n_steps, tol, h_max


@dataclass(frozen=True)
class _Flow:
    """Validated inputs and derived gradient fields for the kernels."""

    f: np.ndarray
    coef: np.ndarray
    maxima: np.ndarray
    minima: np.ndarray
    asc: np.ndarray
    desc: np.ndarray
    dx: float
    dy: float
    gmin2: float
    step: float
    max_steps: int
    max_step: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.f.shape

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return (self.coef, self.asc, self.maxima, self.desc, self.minima)

    def step_args(self) -> tuple[float, float, int, float, float, float, float]:
        return (self.step, self.max_step, self.max_steps, self.dx, self.dy, self.gmin2, self.step * _MIN_STEP_FRACTION)


def _make_flow(values, maxima, minima, ascending, descending, spacing, step, max_steps, grad_tol, max_step) -> _Flow:
    f = v.as_grid(values, "values")
    # streamlines follow the gradient's direction only: far from 1 (where the squared
    # gradients leave float64), use f in units of a power of two near its maximum (exact)
    e = int(np.frexp(np.max(np.abs(f)))[1])
    if abs(e) > 64:
        f = np.ldexp(f, -e)
    shape = f.shape
    dx, dy = v.as_positive_triple(spacing, "spacing", n=2, broadcast=True)
    mx, mn = _check_extrema(maxima, minima, shape)
    asc = _check_labels(ascending, "ascending", shape, mx.shape[0], "maxima")
    desc = _check_labels(descending, "descending", shape, mn.shape[0], "minima")
    h, n_steps, tol, h_max = _check_step(step, max_steps, grad_tol, shape, max_step)
    fi, fj = np.gradient(f)  # per grid step; central inside, one-sided at the border
    gi = fi / dx  # embedding gradient
    gj = fj / dy
    gmax = float(np.sqrt(np.max(gi * gi + gj * gj)))
    from ._geodesic_kernels import cell_coefficients

    return _Flow(
        f=f,
        coef=cell_coefficients(gi / dx, gj / dy),
        maxima=mx,
        minima=mn,
        asc=asc,
        desc=desc,
        dx=dx,
        dy=dy,
        gmin2=(tol * gmax) ** 2,
        step=h,
        max_steps=n_steps,
        max_step=h_max,
    )


def _on_boundary(nodes: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(m,) bool: which of the (m, 2) node indices lie on the grid boundary."""
    return (nodes[:, 0] == 0) | (nodes[:, 0] == shape[0] - 1) | (nodes[:, 1] == 0) | (nodes[:, 1] == shape[1] - 1)


def _nearest_node(q: np.ndarray) -> np.ndarray:
    """Nearest node index of in-box coordinates (halves round up, as in the kernels)."""
    return np.floor(q + 0.5).astype(np.int64)


def _length_unit(spacing: Any) -> tuple[int, tuple[float, float]]:
    """``(e, spacing / 2**e)``: arc lengths are homogeneous in the spacing, so far from 1
    (where squared lengths leave float64) they are measured in units of ``2**e`` (exact)."""
    sp = v.as_positive_triple(spacing, "spacing", n=2, broadcast=True)
    e = int(np.frexp(max(sp))[1])
    if abs(e) <= 64:
        return 0, (sp[0], sp[1])
    return e, (float(np.ldexp(sp[0], -e)), float(np.ldexp(sp[1], -e)))


def _lengths_times(res: SigmaResult, e: int) -> SigmaResult:
    """``res`` with its arc lengths multiplied by ``2**e`` (sigma is a ratio: unchanged)."""
    with np.errstate(over="ignore"):
        return replace(
            res,
            d_peak=np.ldexp(np.asarray(res.d_peak, dtype=np.float64), e),
            d_valley=np.ldexp(np.asarray(res.d_valley, dtype=np.float64), e),
        )


def _sigma_from(d_peak: np.ndarray, d_valley: np.ndarray) -> np.ndarray:
    total = d_peak + d_valley
    sigma = np.full(total.shape, 0.5)
    np.divide(d_valley, total, out=sigma, where=total > 0)
    return np.clip(sigma, 0.0, 1.0, out=sigma)


# --------------------------------------------------------------------------- kernels


def _no_ends() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The kernels' ``good``, ``node_d``, ``node_lab`` when streamlines run to their end:
    no good cell (an empty mask), and placeholder node fields that are never read."""
    return np.zeros((0, 0), np.uint8), np.empty((1, 1)), np.empty((1, 1), np.int64)


def _trace_points(flow: _Flow, pts: np.ndarray, ends: tuple[np.ndarray, ...] | None = None) -> tuple[np.ndarray, ...]:
    """Streamlines from every sample; ``ends``: ``(good, d_peak, d_valley, peak, valley)``,
    the cells where a streamline may end (``_good_cells``) and the (G0, G1) node fields."""
    from . import _geodesic_kernels as K

    n = pts.shape[0]
    d_p = np.empty(n)
    d_v = np.empty(n)
    p = np.empty(n, dtype=np.int64)
    v = np.empty(n, dtype=np.int64)
    if ends is None:
        good, node_d, node_lab = _no_ends()
        ends = (good, node_d, node_d, node_lab, node_lab)
    if n:
        with parallel_section():
            K.trace_points(
                *flow.kernel_args(),
                np.ascontiguousarray(pts, dtype=np.float64),
                *flow.step_args(),
                d_p,
                d_v,
                p,
                v,
                *(np.ascontiguousarray(a) for a in ends),
            )
    return d_p, d_v, p, v


def _trace_nodes(flow: _Flow, nodes: np.ndarray | None) -> tuple[np.ndarray, ...]:
    """Trace from flat node indices ``nodes`` (all nodes if None); flat outputs.

    Untraced nodes get NaN distances and label -1.
    """
    from . import _geodesic_kernels as K

    size = flow.f.size
    if nodes is None:
        nodes = np.arange(size, dtype=np.int64)
        d_p = np.empty(size)
        d_v = np.empty(size)
        p = np.empty(size, dtype=np.int64)
        v = np.empty(size, dtype=np.int64)
    else:
        nodes = np.ascontiguousarray(nodes, dtype=np.int64)
        d_p = np.full(size, np.nan)
        d_v = np.full(size, np.nan)
        p = np.full(size, -1, dtype=np.int64)
        v = np.full(size, -1, dtype=np.int64)
    if nodes.size:
        with parallel_section():
            K.trace_nodes(*flow.kernel_args(), nodes, *flow.step_args(), d_p, d_v, p, v)
    return d_p, d_v, p, v


def _good_cells(
    shape: tuple[int, int],
    peak: np.ndarray,
    valley: np.ndarray,
    d_peak: np.ndarray,
    d_valley: np.ndarray,
    threshold: float,
) -> np.ndarray:
    """(G0 - 1, G1 - 1) bool: the cells ``"auto"`` interpolates (flat node fields; a
    corner left untraced, label -1, makes its cells not good)."""
    g0, g1 = shape
    k00 = (np.arange(g0 - 1)[:, None] * g1 + np.arange(g1 - 1)[None, :]).ravel()
    corners = (k00, k00 + g1, k00 + 1, k00 + g1 + 1)
    traced = np.logical_and.reduce([peak[c] >= 0 for c in corners])
    good = traced & ~_auto_integrate(corners, peak, valley, d_peak, d_valley, threshold)
    return good.reshape(g0 - 1, g1 - 1)


def _auto_integrate(corners, peak, valley, d_peak, d_valley, threshold: float) -> np.ndarray:
    """(n,) bool: the samples ``"auto"`` integrates itself.

    Those whose cell's four corner streamlines do not all reach the same
    (peak, valley) pair, or whose corner sigmas spread by more than
    ``threshold``.
    """
    c00 = corners[0]
    mixed = np.zeros(c00.shape[0], dtype=bool)
    for c in corners[1:]:
        mixed |= (peak[c] != peak[c00]) | (valley[c] != valley[c00])
    sig = [_sigma_from(d_peak[c], d_valley[c]) for c in corners]
    spread = np.maximum(np.maximum(sig[0], sig[1]), np.maximum(sig[2], sig[3])) - np.minimum(
        np.minimum(sig[0], sig[1]), np.minimum(sig[2], sig[3])
    )
    return mixed | (spread > threshold)


# --------------------------------------------------------------------------- public API


def sigma_field(
    values: np.ndarray,
    maxima: np.ndarray,
    minima: np.ndarray,
    ascending: np.ndarray,
    descending: np.ndarray,
    *,
    spacing: float | tuple[float, float] = (1.0, 1.0),
    step: float = 0.5,
    max_steps: int | None = None,
    grad_tol: float = 1e-10,
    max_step: float | None = None,
) -> SigmaResult:
    """Geodesic sigma at every grid node.

    Parameters
    ----------
    values : (G0, G1) array
        Density at the grid nodes.
    maxima, minima : (m, 2), (k, 2) integer arrays
        Node indices of the peaks and valleys.
    ascending, descending : (G0, G1) integer arrays
        Per node, index into ``maxima`` (``minima``) of its ascending
        (descending) manifold.
    spacing : float or (dx, dy)
        Grid spacing in embedding units, any magnitude (far from 1 the arc lengths
        are measured in units of a power of two near it: exact, no overflow).
    step : float
        RK4 step in grid cells.
    max_steps : int, optional
        Step limit per streamline half; default ``ceil(2 * (G0 + G1) / step)``.
    grad_tol : float
        Relative gradient magnitude (fraction of the grid maximum) at which a
        streamline stalls.
    max_step : float, optional
        Longest RK4 step, grid cells; default ``step`` (fixed steps, classic
        RK4). Larger values let the step double where the flow is straight
        (the four stages turn by < 3.6 degrees): on KDE grids this saved
        little time for a clearly larger error, so it is off by default
        (``benchmarks/bench_geodesic.py`` times the fixed-step default; results
        in ``benchmarks/results/bench_geodesic.json``).

    Returns
    -------
    SigmaResult
        Every field shaped (G0, G1): ``sigma[i, j]`` etc. belong to node
        ``(i, j)``; ``peak`` / ``valley`` are the labels the node's
        streamlines reach (which can differ from ``ascending`` /
        ``descending`` next to a separatrix).

    Raises
    ------
    ValueError
        On malformed input; the message names the argument.
    """
    e, spacing = _length_unit(spacing)
    if e:
        return _lengths_times(
            sigma_field(values, maxima, minima, ascending, descending, spacing=spacing, step=step,
                        max_steps=max_steps, grad_tol=grad_tol, max_step=max_step),
            e,
        )  # fmt: skip
    flow = _make_flow(values, maxima, minima, ascending, descending, spacing, step, max_steps, grad_tol, max_step)
    d_p, d_v, p, v = _trace_nodes(flow, None)
    shape = flow.shape
    d_p = d_p.reshape(shape)
    d_v = d_v.reshape(shape)
    return SigmaResult(
        sigma=_sigma_from(d_p, d_v), peak=p.reshape(shape), valley=v.reshape(shape), d_peak=d_p, d_valley=d_v
    )


def _check_field(field: Any, shape: tuple[int, int]) -> SigmaResult:
    if not isinstance(field, SigmaResult):
        raise ValueError(f"field must be a SigmaResult from sigma_field, got {type(field).__name__}")
    for name in ("sigma", "peak", "valley", "d_peak", "d_valley"):
        arr = getattr(field, name)
        if np.shape(arr) != shape:
            raise ValueError(f"field.{name} must have the grid's shape {shape}, got {np.shape(arr)}")
    return field


def geodesic_sigma(
    coords: np.ndarray,
    values: np.ndarray,
    maxima: np.ndarray,
    minima: np.ndarray,
    ascending: np.ndarray,
    descending: np.ndarray,
    *,
    spacing: float | tuple[float, float] = (1.0, 1.0),
    step: float = 0.5,
    max_steps: int | None = None,
    per_sample: str = "auto",
    grad_tol: float = 1e-10,
    field: SigmaResult | None = None,
    max_step: float | None = None,
    auto_threshold: float = 0.1,
) -> SigmaResult:
    """Geodesic interpolation factor of each sample (paper eq. for sigma, fig. 3a).

    Parameters
    ----------
    coords : (n, 2) array
        Samples in fractional grid coordinates ``(i, j)``; clipped onto the
        grid box.
    values, maxima, minima, ascending, descending, spacing, step, max_steps, grad_tol, max_step
        As in :func:`sigma_field`.
    per_sample : {"auto", "all", "none"}
        ``"all"`` integrates two streamlines from every sample. ``"none"``
        traces from the grid nodes around the samples and bilinearly
        interpolates ``d_peak`` and ``d_valley`` everywhere (peak and valley
        are those of the sample's nearest node). ``"auto"`` (default)
        interpolates in cells whose four corners reach the same (peak,
        valley) pair with corner sigmas within ``auto_threshold`` of each
        other, and integrates the samples of the other cells, each
        streamline up to the first such cell it reaches (its length there
        is the arc so far plus the interpolated node length, its label the
        corners'; see the module docstring); when
        there are no more samples than grid nodes around them it integrates
        every sample (same result as ``"all"``, and cheaper).
    field : SigmaResult, optional
        A :func:`sigma_field` result for the same inputs, to reuse the node
        streamlines across calls (``"auto"`` and ``"none"`` only).
    auto_threshold : float
        Largest spread of the corner sigmas of a cell that ``"auto"`` still
        interpolates; 0 integrates every sample of every cell whose corners
        are not identical, 1 only cells that straddle a separatrix. A smaller
        threshold integrates more samples and comes closer to ``"all"``; a
        larger one interpolates more cells, faster and less exact.
        ``benchmarks/bench_geodesic.py`` measures the default against
        ``"all"`` on a KDE of clustered points: the time, the fraction of
        samples integrated and the p99 and largest |sigma error| (results in
        ``benchmarks/results/bench_geodesic.json``). (Halving the RK4 step
        moves per-sample sigma by a comparable amount on such a grid: a grid
        this coarse for its bandwidth limits the accuracy anyway.)

    Returns
    -------
    SigmaResult
        (n,) arrays; ``sigma == d_valley / (d_peak + d_valley)`` exactly.

    Raises
    ------
    ValueError
        On malformed input; the message names the argument.

    Examples
    --------
    One round bump on a 33 x 33 grid of spacing 0.5; its border drains to one outer
    minimum:

    >>> from napari_volume_puzzle.auto.morse import morse_smale
    >>> i, j = np.mgrid[0:33, 0:33]
    >>> f = np.exp(-((i - 16.0) ** 2 + (j - 16.0) ** 2) / 200)
    >>> c = morse_smale(f)
    >>> c.maxima.tolist(), c.minima.tolist()
    ([[16, 16]], [[0, 0]])

    The streamlines are straight rays: from node (16, 26) 10 cells in to the peak and 6
    cells out to the border; from (24, 24) ``8 sqrt(2)`` cells either way:

    >>> s = geodesic_sigma([[16.0, 26.0], [24.0, 24.0]], f, c.maxima, c.minima, c.ascending, c.descending, spacing=0.5)
    >>> s.d_peak.round(6).tolist(), s.d_valley.round(6).tolist(), round(4 * 2**0.5, 6)
    ([5.0, 5.656854], [3.0, 5.656854], 5.656854)
    >>> s.sigma.round(6).tolist()  # 3 / (5 + 3), and half way
    [0.375, 0.5]
    """
    v.as_choice(per_sample, "per_sample", _PER_SAMPLE)
    thr = v.as_float(auto_threshold, "auto_threshold", 0.0, 1.0)
    e, spacing = _length_unit(spacing)
    if e:
        fld = None if field is None else _lengths_times(_check_field(field, np.shape(getattr(field, "sigma", ()))), -e)
        return _lengths_times(
            geodesic_sigma(coords, values, maxima, minima, ascending, descending, spacing=spacing, step=step,
                           max_steps=max_steps, per_sample=per_sample, grad_tol=grad_tol, field=fld,
                           max_step=max_step, auto_threshold=auto_threshold),
            e,
        )  # fmt: skip
    flow = _make_flow(values, maxima, minima, ascending, descending, spacing, step, max_steps, grad_tol, max_step)
    shape = flow.shape
    pts = _check_coords(coords, shape)
    n = pts.shape[0]
    if per_sample == "all":
        d_p, d_v, p, vl = _trace_points(flow, pts)
        return SigmaResult(sigma=_sigma_from(d_p, d_v), peak=p, valley=vl, d_peak=d_p, d_valley=d_v)

    g0, g1 = shape
    i0 = np.minimum(pts[:, 0].astype(np.int64), g0 - 2)  # coords are >= 0: trunc == floor
    j0 = np.minimum(pts[:, 1].astype(np.int64), g1 - 2)
    ti = pts[:, 0] - i0
    tj = pts[:, 1] - j0
    c00 = i0 * g1 + j0
    corners = (c00, c00 + g1, c00 + 1, c00 + g1 + 1)  # (i0,j0) (i0+1,j0) (i0,j0+1) (i0+1,j0+1)
    weights = ((1 - ti) * (1 - tj), ti * (1 - tj), (1 - ti) * tj, ti * tj)

    if field is not None:
        fld = _check_field(field, shape)
        nd_p = np.asarray(fld.d_peak, dtype=np.float64).ravel()
        nd_v = np.asarray(fld.d_valley, dtype=np.float64).ravel()
        np_ = np.asarray(fld.peak, dtype=np.int64).ravel()
        nv_ = np.asarray(fld.valley, dtype=np.int64).ravel()
    else:
        need = np.zeros(g0 * g1, dtype=bool)
        for c in corners:
            need[c] = True
        nodes = np.flatnonzero(need)
        if per_sample == "auto" and nodes.size >= n:
            # fewer samples than nodes around them: integrating them all is cheaper
            d_p, d_v, p, vl = _trace_points(flow, pts)
            return SigmaResult(sigma=_sigma_from(d_p, d_v), peak=p, valley=vl, d_peak=d_p, d_valley=d_v)
        nd_p, nd_v, np_, nv_ = _trace_nodes(flow, nodes)

    d_p = np.zeros(n)
    d_v = np.zeros(n)
    for c, w in zip(corners, weights):
        d_p += w * nd_p[c]
        d_v += w * nd_v[c]
    near = _nearest_node(pts[:, 0]) * g1 + _nearest_node(pts[:, 1])
    p = np_[near]
    vl = nv_[near]

    if per_sample == "auto" and n:
        good = _good_cells(shape, np_, nv_, nd_p, nd_v, thr)
        idx = np.flatnonzero(~good.ravel()[i0 * (g1 - 1) + j0])
        _log.debug("geodesic_sigma: %d of %d samples integrated", idx.size, n)
        if idx.size:
            # each streamline up to the first good cell it reaches, then as "auto" does there
            ends = (good.view(np.uint8), *(a.reshape(shape) for a in (nd_p, nd_v, np_, nv_)))
            s_p, s_v, s_pk, s_vl = _trace_points(flow, pts[idx], ends)
            d_p[idx] = s_p
            d_v[idx] = s_v
            p[idx] = s_pk
            vl[idx] = s_vl
    return SigmaResult(
        sigma=_sigma_from(d_p, d_v),
        peak=np.ascontiguousarray(p),
        valley=np.ascontiguousarray(vl),
        d_peak=d_p,
        d_valley=d_v,
    )


def linear_sigma(
    coords: np.ndarray,
    maxima: np.ndarray,
    minima: np.ndarray,
    ascending: np.ndarray,
    descending: np.ndarray,
    *,
    spacing: float | tuple[float, float] = (1.0, 1.0),
    peak: np.ndarray | None = None,
    valley: np.ndarray | None = None,
) -> SigmaResult:
    """Straight-line interpolation factor (paper fig. 3c).

    ``d_peak`` and ``d_valley`` are Euclidean distances (embedding units)
    from each sample to the peak and valley of the manifolds of its nearest
    grid node (``ascending`` / ``descending`` at ``floor(coords + 0.5)``), unless
    ``peak`` / ``valley`` (n,) indices are given, e.g. the labels of a
    :func:`geodesic_sigma` result for a like-for-like comparison. As in
    :func:`geodesic_sigma`, a valley on the grid boundary stands for the
    outside of the grid: ``d_valley`` is then the distance to the nearest
    point of the grid boundary.

    Parameters
    ----------
    coords : (n, 2) array
        Samples in fractional grid coordinates; clipped onto the grid box.
    maxima, minima : (m, 2), (k, 2) integer arrays
        Node indices of the peaks and valleys.
    ascending, descending : (G0, G1) integer arrays
        Manifold labels per node (indices into ``maxima`` / ``minima``).
    spacing : float or (dx, dy)
        Grid spacing in embedding units.
    peak, valley : (n,) integer arrays, optional
        Override the labels.

    Returns
    -------
    SigmaResult
        (n,) arrays.

    Raises
    ------
    ValueError
        On malformed input; the message names the argument.
    """
    asc_arr = v.as_int_array(ascending, "ascending", ndim=2)
    shape = (int(asc_arr.shape[0]), int(asc_arr.shape[1]))
    e, (dx, dy) = _length_unit(spacing)
    if e:
        scaled = linear_sigma(coords, maxima, minima, ascending, descending, spacing=(dx, dy), peak=peak, valley=valley)
        return _lengths_times(scaled, e)
    mx, mn = _check_extrema(maxima, minima, shape)
    asc = _check_labels(asc_arr, "ascending", shape, mx.shape[0], "maxima")
    desc = _check_labels(descending, "descending", shape, mn.shape[0], "minima")
    pts = _check_coords(coords, shape)
    n = pts.shape[0]
    ni = _nearest_node(pts[:, 0])
    nj = _nearest_node(pts[:, 1])
    labels = []
    for given, name, lab_grid, count in ((peak, "peak", asc, mx.shape[0]), (valley, "valley", desc, mn.shape[0])):
        if given is None:
            labels.append(lab_grid[ni, nj])
            continue
        labels.append(v.as_int_array(given, name, shape=(n,), low=0, high=count - 1))
    p, vl = labels
    scale = np.array([dx, dy])
    d_p = np.sqrt(np.sum(((pts - mx[p]) * scale) ** 2, axis=1))
    d_v = np.sqrt(np.sum(((pts - mn[vl]) * scale) ** 2, axis=1))
    outer = _on_boundary(mn, shape)[vl]
    if np.any(outer):
        to_border = np.minimum(
            np.minimum(pts[:, 0], shape[0] - 1 - pts[:, 0]) * dx, np.minimum(pts[:, 1], shape[1] - 1 - pts[:, 1]) * dy
        )
        d_v = np.where(outer, to_border, d_v)
    return SigmaResult(sigma=_sigma_from(d_p, d_v), peak=p, valley=vl, d_peak=d_p, d_valley=d_v)


def trace_streamline(
    values: np.ndarray,
    seed: np.ndarray,
    targets: np.ndarray,
    labels: np.ndarray,
    *,
    direction: str = "ascent",
    spacing: float | tuple[float, float] = (1.0, 1.0),
    step: float = 0.5,
    max_steps: int | None = None,
    grad_tol: float = 1e-10,
    max_step: float | None = None,
) -> np.ndarray:
    """Polyline of one streamline, for drawing (fig. 3a) and checking.

    Parameters
    ----------
    values : (G0, G1) array
        Density at the grid nodes.
    seed : (2,) array
        Start, fractional grid coordinates (clipped onto the grid box).
    targets : (m, 2) integer array
        ``maxima`` for ``direction="ascent"``, ``minima`` for ``"descent"``.
    labels : (G0, G1) integer array
        ``ascending`` or ``descending`` respectively.
    direction : {"ascent", "descent"}
    spacing, step, max_steps, grad_tol, max_step
        As in :func:`sigma_field`.

    Returns
    -------
    np.ndarray
        (k, 2) float64 grid coordinates: the seed, every accepted RK4 step,
        and last the critical point the streamline is joined to by a straight
        segment (no such row when a descent ends on the grid boundary in the
        manifold of a boundary minimum, see the module docstring).
    """
    from . import _geodesic_kernels as K

    v.as_choice(direction, "direction", ("ascent", "descent"))
    f = v.as_grid(values, "values")
    shape = f.shape
    tg = _check_nodes(targets, "targets", shape)
    pt = _check_coords(v.as_float_array(seed, "seed", shape=(2,)).reshape(1, 2), shape, "seed")[0]
    lab = _check_labels(labels, "labels", shape, tg.shape[0], "targets")
    dx, dy = v.as_positive_triple(spacing, "spacing", n=2, broadcast=True)
    h, n_steps, tol, h_max = _check_step(step, max_steps, grad_tol, shape, max_step)
    fi, fj = np.gradient(f)
    gi, gj = fi / dx, fj / dy
    gmin2 = (tol * float(np.sqrt(np.max(gi * gi + gj * gj)))) ** 2
    path = np.empty((n_steps + 2, 2))
    sgn = 1.0 if direction == "ascent" else -1.0
    coef = K.cell_coefficients(gi / dx, gj / dy)
    _, _, npath = K.trace(
        coef,
        lab,
        tg,
        float(pt[0]),
        float(pt[1]),
        sgn,
        h,
        h_max,
        n_steps,
        dx,
        dy,
        gmin2,
        h * _MIN_STEP_FRACTION,
        sgn < 0,
        path,
        True,
        *_no_ends(),
    )
    return path[:npath].copy()
