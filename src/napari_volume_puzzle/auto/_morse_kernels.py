"""Numba kernels for :mod:`napari_volume_puzzle.auto.morse`.

Convention: ``@njit(cache=True)`` kernels, imported lazily by ``morse`` inside the functions that call them.

Nodes are flat indices into a C-ordered ``(g0, g1)`` grid. ``rank`` is the position of
each node in the total order "(value, flat index) lexicographically" (simulation of
simplicity), so ranks are distinct and every comparison is strict.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_DI = np.array([-1, -1, -1, 0, 0, 1, 1, 1], dtype=np.int64)
_DJ = np.array([-1, 0, 1, -1, 1, -1, 0, 1], dtype=np.int64)
_DIST = np.array([math.sqrt(2.0), 1.0, math.sqrt(2.0), 1.0, 1.0, math.sqrt(2.0), 1.0, math.sqrt(2.0)])


@njit(cache=True, nogil=True)
def steepest(v: np.ndarray, rank: np.ndarray, g0: int, g1: int, ascend: bool, brep: int) -> np.ndarray:
    """Steepest 8-neighbour pointer of every node (itself at an extremum).

    Ascending: among the neighbours of higher rank, the one maximising
    ``(v[q] - v[p]) / dist`` (dist 1 or sqrt 2, in cells); ties by higher rank.
    Descending: symmetric. If ``brep >= 0`` (descending only), a boundary node other
    than ``brep`` with no lower neighbour points to ``brep``, the lowest boundary node
    (the boundary drains to one outer minimum).
    """
    n = g0 * g1
    ptr = np.empty(n, dtype=np.int64)
    for p in range(n):
        i = p // g1
        j = p - i * g1
        best = p
        best_slope = -1.0
        best_rank = rank[p]
        rp = rank[p]
        vp = v[p]
        for k in range(8):
            ii = i + _DI[k]
            jj = j + _DJ[k]
            if ii < 0 or ii >= g0 or jj < 0 or jj >= g1:
                continue
            q = ii * g1 + jj
            rq = rank[q]
            if ascend:
                if rq <= rp:
                    continue
                slope = (v[q] - vp) / _DIST[k]
                if slope > best_slope or (slope == best_slope and rq > best_rank):
                    best, best_slope, best_rank = q, slope, rq
            else:
                if rq >= rp:
                    continue
                slope = (vp - v[q]) / _DIST[k]
                if slope > best_slope or (slope == best_slope and rq < best_rank):
                    best, best_slope, best_rank = q, slope, rq
        on_border = i == 0 or j == 0 or i == g0 - 1 or j == g1 - 1
        if best == p and brep >= 0 and p != brep and on_border:
            best = brep
        ptr[p] = best
    return ptr


@njit(cache=True, nogil=True)
def resolve_roots(order: np.ndarray, ptr: np.ndarray) -> np.ndarray:
    """Terminal node of every pointer path (full path compression).

    ``order`` lists nodes so that ``ptr[p]`` always comes before ``p`` (descending rank
    for ascent pointers, ascending rank for descent pointers).
    """
    root = np.empty(ptr.size, dtype=np.int64)
    for p in order:
        q = ptr[p]
        root[p] = p if q == p else root[q]
    return root


@njit(cache=True, nogil=True)
def _find(parent: np.ndarray, x: int) -> int:
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit(cache=True, nogil=True)
def merge_tree(
    order: np.ndarray, key: np.ndarray, ptr: np.ndarray, g0: int, g1: int, boundary_link: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Union-find over nodes in ``order`` (decreasing ``key``), 8-connectivity.

    With ``boundary_link`` all boundary nodes are also mutually adjacent (joined through
    a virtual node outside the grid). ``ptr`` are the steepest pointers towards larger
    ``key`` (from :func:`steepest`).

    Returns
    -------
    born : (n,) bool, node starts a component (an extremum)
    death : (n,) int64, for an extremum the node (saddle) at which its component merged
        into an older one (elder rule: the component whose extremum has the larger key
        survives); -1 for the oldest extremum and for non-extrema
    absorber : (n,) int64, the surviving component's extremum at that merge; -1 otherwise
    die_node, other_node : (n,) int64, for an extremum that dies: a node on its side of
        the saddle and a node on the other side, both adjacent to or equal to the saddle
        (the saddle's steepest pointer on one side, the saddle's neighbour of largest key
        on the other); -1 otherwise
    """
    n = g0 * g1
    parent = np.full(n, -1, dtype=np.int64)
    top = np.full(n, -1, dtype=np.int64)  # extremum of a root's component
    born = np.zeros(n, dtype=np.bool_)
    death = np.full(n, -1, dtype=np.int64)
    absorber = np.full(n, -1, dtype=np.int64)
    die_node = np.full(n, -1, dtype=np.int64)
    other_node = np.full(n, -1, dtype=np.int64)
    roots = np.empty(9, dtype=np.int64)
    best = np.empty(9, dtype=np.int64)  # neighbour of largest key in each root's component
    first_boundary = -1
    for p in order:
        i = p // g1
        j = p - i * g1
        on_boundary = i == 0 or j == 0 or i == g0 - 1 or j == g1 - 1
        nr = 0
        for k in range(9):
            if k < 8:
                ii = i + _DI[k]
                jj = j + _DJ[k]
                if ii < 0 or ii >= g0 or jj < 0 or jj >= g1:
                    continue
                q = ii * g1 + jj
                if parent[q] < 0:
                    continue
            else:
                if not (boundary_link and on_boundary and first_boundary >= 0):
                    continue
                q = first_boundary
            r = _find(parent, q)
            slot = -1
            for t in range(nr):
                if roots[t] == r:
                    slot = t
                    break
            if slot < 0:
                roots[nr] = r
                best[nr] = q
                nr += 1
            elif key[q] > key[best[slot]]:
                best[slot] = q
        if on_boundary and first_boundary < 0:
            first_boundary = p
        if nr == 0:
            parent[p] = p
            top[p] = p
            born[p] = True
            continue
        w = 0
        for t in range(1, nr):
            if key[top[roots[t]]] > key[top[roots[w]]]:
                w = t
        win = roots[w]
        sp = ptr[p]
        rsp = _find(parent, sp)
        for t in range(nr):
            r = roots[t]
            if r != win:
                m = top[r]
                death[m] = p
                absorber[m] = top[win]
                if rsp == r:
                    die_node[m] = sp
                    other_node[m] = best[w]
                else:
                    die_node[m] = best[t]
                    other_node[m] = sp
        for t in range(nr):
            if roots[t] != win:
                parent[roots[t]] = win
        parent[p] = win
    return born, death, absorber, die_node, other_node


@njit(cache=True, nogil=True)
def simplify(removed: np.ndarray, other_node: np.ndarray, absorber: np.ndarray, root: np.ndarray, n: int) -> np.ndarray:
    """Cancel extrema with their saddles in the given order (increasing persistence).

    Each removed extremum's group joins the current group of the gradient extremum on the
    other side of its saddle (``root[other_node[m]]``), so every simplified manifold stays
    connected. Returns ``grp`` (n,): follow ``grp`` with :func:`find_groups` to the
    surviving representative.
    """
    grp = np.arange(n, dtype=np.int64)
    for t in range(removed.size):
        m = removed[t]
        target = _find(grp, root[other_node[m]])
        if target == m:  # cannot happen for a valid merge tree; stay safe
            target = _find(grp, absorber[m])
        if target != m:
            grp[m] = target
    return grp


@njit(cache=True, nogil=True)
def find_all(grp: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Group representative of each of ``nodes``."""
    out = np.empty(nodes.size, dtype=np.int64)
    for t in range(nodes.size):
        out[t] = _find(grp, nodes[t])
    return out
