"""Numba kernels behind :mod:`napari_volume_puzzle.auto.geodesic`.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``geodesic`` inside the functions that call them.

All positions are fractional grid coordinates ``(i, j)`` (node ``k`` at coordinate
``k``); arc lengths are in embedding units (grid steps scaled by the per-axis spacing
``dx``, ``dy``).

The velocity passed to the kernels is the embedding gradient of the density
expressed in grid coordinates, ``(f_i / dx**2, f_j / dy**2)``: moving along it
in grid space is moving along the density gradient in embedding space. It is
passed as per-cell bilinear coefficients (:func:`cell_coefficients`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# a step is retried with half the size when one RK4 stage turns by more than
# about 45 degrees from the first
_MIN_COS = 0.7
# every _CHECK_ARC grid cells of accepted path the net displacement must be at
# least _MIN_PROGRESS times the path length, else the streamline has stalled
_CHECK_ARC = 8.0
_MIN_PROGRESS = 0.25
# the step grows (up to h_max) after a step whose stages turn by less than this
_GROW_COS = 0.998


@njit(cache=True, fastmath=True)
def _clamp(q: float, hi: float) -> float:
    if q < 0.0:
        return 0.0
    if q > hi:
        return hi
    return q


@njit(cache=True, fastmath=True)
def _nearest(q: float, n: int) -> int:
    k = int(math.floor(q + 0.5))
    if k < 0:
        return 0
    if k > n - 1:
        return n - 1
    return k


@njit(cache=True, fastmath=True)
def _cell(c, qi: float, qj: float):
    """Cell index and local coordinates of an in-box position."""
    i0 = int(qi)
    j0 = int(qj)
    if i0 > c.shape[0] - 1:
        i0 = c.shape[0] - 1
    if j0 > c.shape[1] - 1:
        j0 = c.shape[1] - 1
    return i0, j0, qi - i0, qj - j0


@njit(cache=True, fastmath=True)
def _direction(c, qi, qj, sgn, dx, dy, gmin2):
    """Unit grid-space direction of (sgn times) the gradient at ``(qi, qj)``.

    Positions outside the grid box (RK4 stages of a step that leaves it)
    take the gradient of the nearest box point. Exactly on the box boundary
    the outward component is removed, so that a streamline slides along the
    border instead of leaving the grid. Returns ``(ui, uj, ok)`` with
    ``ok = False`` where the (projected) embedding gradient magnitude is not
    above ``sqrt(gmin2)``.
    """
    hi_i = float(c.shape[0])
    hi_j = float(c.shape[1])
    ci = _clamp(qi, hi_i)
    cj = _clamp(qj, hi_j)
    i0, j0, ti, tj = _cell(c, ci, cj)
    vi = sgn * (c[i0, j0, 0] + ti * c[i0, j0, 1] + tj * (c[i0, j0, 2] + ti * c[i0, j0, 3]))
    vj = sgn * (c[i0, j0, 4] + ti * c[i0, j0, 5] + tj * (c[i0, j0, 6] + ti * c[i0, j0, 7]))
    if (qi == 0.0 and vi < 0.0) or (qi == hi_i and vi > 0.0):
        vi = 0.0
    if (qj == 0.0 and vj < 0.0) or (qj == hi_j and vj > 0.0):
        vj = 0.0
    gi = vi * dx
    gj = vj * dy
    if gi * gi + gj * gj <= gmin2:
        return 0.0, 0.0, False
    inv = 1.0 / math.sqrt(vi * vi + vj * vj)
    return vi * inv, vj * inv, True


@njit(cache=True, fastmath=True)
def trace(
    c,
    labels,
    targets,
    qi,
    qj,
    sgn,
    h0,
    h_max,
    max_steps,
    dx,
    dy,
    gmin2,
    min_h,
    border_ends,
    path,
    record,
    good,
    node_d,
    node_lab,
):
    """Integrate one streamline with unit-speed RK4 and return its length.

    Parameters
    ----------
    c : (G0 - 1, G1 - 1, 8) float64
        Per-cell bilinear coefficients of the grid-space velocity (see
        :func:`cell_coefficients`).
    labels : (G0, G1) int64
        Manifold label of each node (index into ``targets``).
    targets : (m, 2) int64
        Node of each manifold's critical point.
    qi, qj : float
        Seed, fractional grid coordinates inside the grid box.
    sgn : float
        +1 to ascend, -1 to descend.
    h0 : float
        Step in grid cells (grid-space arc length per step).
    h_max : float
        Longest step, grid cells: where the four RK4 stages turn by less
        than about 3.6 degrees the step doubles, up to ``h_max``; back to
        ``h0`` where the flow bends. ``h_max == h0`` gives fixed steps.
    max_steps : int
        Step limit (rejected, halved steps count too).
    dx, dy : float
        Grid spacing in embedding units.
    gmin2 : float
        Squared embedding-gradient magnitude below which the flow stalls.
    min_h : float
        Smallest step tried after halving.
    border_ends : bool
        If true, a critical point on the grid boundary stands for the outside
        of the grid (``morse``'s outer minimum): a streamline in its manifold
        ends, at distance 0 from it, where it reaches the boundary.
    path : (max_steps + 2, 2) float64
        Output buffer for the visited positions when ``record`` is true.
    record : bool
        Whether to write the path.
    good : (G0 - 1, G1 - 1) uint8, or (0, 0)
        Cells whose four corners' streamlines agree (see ``geodesic._good_cells``): after
        an accepted step that lands in one, the streamline ends there, its length the arc
        so far plus the bilinear interpolation of ``node_d`` at that point, its label the
        corners' ``node_lab`` (what the "auto" mode does for a sample in such a cell).
        Empty: integrate to the end.
    node_d : (G0, G1) float64
        Node streamline lengths in this direction (used with ``good``).
    node_lab : (G0, G1) int64
        Node labels in this direction (used with ``good``).

    Returns
    -------
    length : float
        Arc length in embedding units, including the straight segment
        from the end point to the critical point of the label reached
        (none when the streamline ended on the boundary, see ``border_ends``).
    label : int
        Label of the node nearest to the end point.
    npath : int
        Number of rows written to ``path`` (0 when not recording).
    """
    n0, n1 = labels.shape
    hi_i = float(n0 - 1)
    hi_j = float(n1 - 1)
    s = 0.0
    h = h0
    ai = qi
    aj = qj
    arc = 0.0
    npath = 0
    if record:
        path[0, 0] = qi
        path[0, 1] = qj
        npath = 1
    outside = False
    for _ in range(max_steps):
        lab = labels[_nearest(qi, n0), _nearest(qj, n1)]
        ti = targets[lab, 0]
        tj = targets[lab, 1]
        if (
            border_ends
            and (qi == 0.0 or qi == hi_i or qj == 0.0 or qj == hi_j)
            and (ti == 0 or ti == n0 - 1 or tj == 0 or tj == n1 - 1)
        ):
            outside = True
            break
        ei = qi - ti
        ej = qj - tj
        if ei * ei + ej * ej <= 1.0:
            break
        k1i, k1j, ok = _direction(c, qi, qj, sgn, dx, dy, gmin2)
        if not ok:
            break
        k2i, k2j, ok = _direction(c, qi + 0.5 * h * k1i, qj + 0.5 * h * k1j, sgn, dx, dy, gmin2)
        k3i, k3j, ok = _direction(c, qi + 0.5 * h * k2i, qj + 0.5 * h * k2j, sgn, dx, dy, gmin2)
        k4i, k4j, ok = _direction(c, qi + h * k3i, qj + h * k3j, sgn, dx, dy, gmin2)
        # the stages must agree in direction: otherwise the step jumps over
        # an extremum or across a ridge / valley line
        turn = min(k1i * k2i + k1j * k2j, k1i * k3i + k1j * k3j, k1i * k4i + k1j * k4j)
        if turn < _MIN_COS:
            if h * 0.5 >= min_h:
                h *= 0.5
                continue
            break
        ni = qi + h / 6.0 * (k1i + 2.0 * k2i + 2.0 * k3i + k4i)
        nj = qj + h / 6.0 * (k1j + 2.0 * k2j + 2.0 * k3j + k4j)
        # a step that leaves the box is cut where it crosses the boundary
        clamped = False
        frac = 1.0
        if ni < 0.0:
            frac = min(frac, qi / (qi - ni))
        elif ni > hi_i:
            frac = min(frac, (hi_i - qi) / (ni - qi))
        if nj < 0.0:
            frac = min(frac, qj / (qj - nj))
        elif nj > hi_j:
            frac = min(frac, (hi_j - qj) / (nj - qj))
        if frac < 1.0:
            clamped = True
            ni = _clamp(qi + frac * (ni - qi), hi_i)
            nj = _clamp(qj + frac * (nj - qj), hi_j)
            # land exactly on the boundary that was crossed (round-off)
            if abs(ni) < 1e-9:
                ni = 0.0
            elif abs(ni - hi_i) < 1e-9:
                ni = hi_i
            if abs(nj) < 1e-9:
                nj = 0.0
            elif abs(nj - hi_j) < 1e-9:
                nj = hi_j
        if clamped:
            ds = math.sqrt(((ni - qi) * dx) ** 2 + ((nj - qj) * dy) ** 2)
        else:
            ds = (
                h
                / 6.0
                * (
                    math.sqrt((k1i * dx) ** 2 + (k1j * dy) ** 2)
                    + 2.0 * math.sqrt((k2i * dx) ** 2 + (k2j * dy) ** 2)
                    + 2.0 * math.sqrt((k3i * dx) ** 2 + (k3j * dy) ** 2)
                    + math.sqrt((k4i * dx) ** 2 + (k4j * dy) ** 2)
                )
            )
        s += ds
        qi = ni
        qj = nj
        if record:
            path[npath, 0] = qi
            path[npath, 1] = qj
            npath += 1
        if good.shape[0] > 0:
            gi = min(int(qi), n0 - 2)
            gj = min(int(qj), n1 - 2)
            if good[gi, gj]:
                ti = qi - gi
                tj = qj - gj
                rest = (1.0 - ti) * ((1.0 - tj) * node_d[gi, gj] + tj * node_d[gi, gj + 1]) + ti * (
                    (1.0 - tj) * node_d[gi + 1, gj] + tj * node_d[gi + 1, gj + 1]
                )
                return s + rest, node_lab[gi, gj], npath
        # guard against creeping on the spot (a numerical limit cycle of the
        # interpolated field): compare the net progress with the arc length
        arc += h
        if arc >= _CHECK_ARC:
            if (qi - ai) ** 2 + (qj - aj) ** 2 < (_MIN_PROGRESS * arc) ** 2:
                break
            ai = qi
            aj = qj
            arc = 0.0
        if turn >= _GROW_COS:
            h = min(2.0 * h, h_max)  # straight flow: longer steps (up to h_max)
        elif h > h0:
            h = max(0.5 * h, h0)
        elif h < h0:
            h = min(2.0 * h, h0)
    lab = labels[_nearest(qi, n0), _nearest(qj, n1)]
    if not outside and border_ends:
        ti = targets[lab, 0]
        tj = targets[lab, 1]
        if ti == 0 or ti == n0 - 1 or tj == 0 or tj == n1 - 1:
            # stalled in the manifold of the outside: straight to the border
            s += min(qi * dx, (hi_i - qi) * dx, qj * dy, (hi_j - qj) * dy)
            outside = True
    if not outside:
        # continue in a straight line to the critical point of the label reached
        ti = float(targets[lab, 0])
        tj = float(targets[lab, 1])
        s += math.sqrt(((qi - ti) * dx) ** 2 + ((qj - tj) * dy) ** 2)
        if record:
            path[npath, 0] = ti
            path[npath, 1] = tj
            npath += 1
    return s, lab, npath


@njit(cache=True, parallel=True, fastmath=True)
def trace_points(
    c,
    asc,
    maxima,
    desc,
    minima,
    pts,
    h0,
    h_max,
    max_steps,
    dx,
    dy,
    gmin2,
    min_h,
    d_peak,
    d_valley,
    peak,
    valley,
    good,
    node_dp,
    node_dv,
    node_p,
    node_v,
):
    """Trace ascent and descent from every row of ``pts`` (n, 2) in parallel.

    Writes ``d_peak``, ``d_valley`` (n,) float64 and ``peak``, ``valley``
    (n,) int64 in place. ``good`` and the node fields: see :func:`trace` (an empty
    ``good`` integrates every streamline to its end).
    """
    dummy = np.empty((1, 2), dtype=np.float64)
    for k in prange(pts.shape[0]):
        qi = pts[k, 0]
        qj = pts[k, 1]
        dp, p, _ = trace(
            c,
            asc,
            maxima,
            qi,
            qj,
            1.0,
            h0,
            h_max,
            max_steps,
            dx,
            dy,
            gmin2,
            min_h,
            False,
            dummy,
            False,
            good,
            node_dp,
            node_p,
        )
        dv, v, _ = trace(
            c,
            desc,
            minima,
            qi,
            qj,
            -1.0,
            h0,
            h_max,
            max_steps,
            dx,
            dy,
            gmin2,
            min_h,
            True,
            dummy,
            False,
            good,
            node_dv,
            node_v,
        )
        d_peak[k] = dp
        d_valley[k] = dv
        peak[k] = p
        valley[k] = v


@njit(cache=True, parallel=True, fastmath=True)
def trace_nodes(
    c, asc, maxima, desc, minima, nodes, h0, h_max, max_steps, dx, dy, gmin2, min_h, d_peak, d_valley, peak, valley
):
    """Trace from the grid nodes with flat indices ``nodes`` (r,) int64.

    Writes into the flat (G0 * G1,) output arrays at those indices.
    """
    n1 = asc.shape[1]
    dummy = np.empty((1, 2), dtype=np.float64)
    none = np.zeros((0, 0), np.uint8)  # no early end: node streamlines run to their critical point
    nd = np.empty((1, 1), np.float64)
    nl = np.empty((1, 1), np.int64)
    for r in prange(nodes.shape[0]):
        k = nodes[r]
        qi = float(k // n1)
        qj = float(k % n1)
        dp, p, _ = trace(
            c, asc, maxima, qi, qj, 1.0, h0, h_max, max_steps, dx, dy, gmin2, min_h, False, dummy, False, none, nd, nl
        )
        dv, v, _ = trace(
            c, desc, minima, qi, qj, -1.0, h0, h_max, max_steps, dx, dy, gmin2, min_h, True, dummy, False, none, nd, nl
        )
        d_peak[k] = dp
        d_valley[k] = dv
        peak[k] = p
        valley[k] = v


def cell_coefficients(vi: np.ndarray, vj: np.ndarray) -> np.ndarray:
    """Per-cell bilinear coefficients of two (G0, G1) node fields.

    Returns a (G0 - 1, G1 - 1, 8) float64 array; for field ``k`` (0: vi,
    1: vj) and cell ``(i, j)`` with local coordinates ``ti, tj`` in [0, 1],
    the value is ``a + b * ti + tj * (c + d * ti)`` with
    ``a, b, c, d = out[i, j, 4 * k: 4 * k + 4]``.
    """
    out = np.empty((vi.shape[0] - 1, vi.shape[1] - 1, 8))
    for k, a in enumerate((vi, vj)):
        a00 = a[:-1, :-1]
        a10 = a[1:, :-1]
        a01 = a[:-1, 1:]
        a11 = a[1:, 1:]
        out[..., 4 * k] = a00
        out[..., 4 * k + 1] = a10 - a00
        out[..., 4 * k + 2] = a01 - a00
        out[..., 4 * k + 3] = a11 - a10 - a01 + a00
    return out
