"""Morse-Smale complex of a scalar field on a 2D grid, simplified by persistence.

Definitions used throughout (all on the grid nodes, indices ``(i, j)``):

Order
    Nodes are compared by ``(value, flat index)`` lexicographically (simulation of
    simplicity, flat index ``i * g1 + j``), so no two nodes tie. On a plateau, index
    order can still leave several local extrema (e.g. at corners of a digital disk);
    all but one of them die at a node of the same value, i.e. with persistence exactly
    0, and extrema of zero persistence are always cancelled (also with
    ``persistence=0``), so a plateau yields one extremum in the simplified complex.
Neighbourhood
    The 8-neighbourhood. Steepest ascent from node ``p`` goes to the higher neighbour
    maximising ``(v[q] - v[p]) / dist`` with ``dist`` = 1 (edge) or sqrt 2 (diagonal),
    in cells (grid-index units, cells treated as squares); ties go to the higher node.
    Steepest descent likewise. A maximum (minimum) is a node with no higher (lower)
    neighbour.
Boundary
    Nodes on the grid boundary are treated like interior nodes for ascent and maxima.
    For descent and minima the boundary is drained to one *outer minimum*: all boundary
    nodes are joined through a virtual node outside the grid, represented by the lowest
    boundary node. A boundary node that has no lower neighbour descends to that node,
    so at most one minimum lies on the boundary. A KDE grid decays to ~0 at its border;
    without this, every dip along the border (and every exact-0 plateau of the
    far field) would be a minimum.
Manifolds
    ``ascending[i, j]`` is the maximum reached by steepest ascent (its basin);
    ``descending[i, j]`` the minimum reached by steepest descent. Pointers are resolved
    with full path compression in one pass over the nodes in sorted order.
Persistence
    Union-find over the nodes in descending order (superlevel sets, 8-connected): a
    maximum starts a component; when components meet at a node, the one whose maximum
    is lower dies there (elder rule) with persistence ``its value - node value`` and is
    absorbed by the other. Minima likewise over ascending order (sublevel sets, with
    the boundary nodes joined as above). The global maximum and minimum have infinite
    persistence.
Saddles
    The nodes at which two components meet in those union-finds: a *join* saddle
    (``saddles_kind == 1``) merges the superlevel components of two maxima, a *split*
    saddle (``-1``) the sublevel components of two minima. A node merging k components
    is listed k - 1 times (degenerate "monkey" saddle). Counting them this way,
    ``#maxima - #saddles + #minima == 2``, the Euler characteristic of the sphere made
    by collapsing the grid boundary to a point (the outer minimum); equivalently 1, the
    square's, if the outer minimum is not counted.
Simplification
    With threshold ``persistence * (values.max() - values.min())`` (``persistence *
    values.max()`` for a density with minimum 0), extrema with persistence below it are
    removed, in order of increasing persistence, each cancelled with the saddle where
    it died: its manifold joins the (current, partly simplified) manifold on the other
    side of that saddle, i.e. the one containing the saddle's steepest neighbour outside
    the dying component (or the saddle itself). This is Morse-Smale cancellation; it
    keeps every manifold connected (merging into the elder-rule absorber instead can
    join regions that do not touch). A removed extremum always ends in a surviving one
    of the same merge-tree branch. A saddle remains iff the extremum that died at it
    survives; ``saddles_pair`` then holds the two surviving extrema whose manifolds meet
    at it. With threshold 0 only the zero-persistence extrema of ties are removed.

Invariance: the extrema, saddles and their pairing depend only on the order of the
values, so for ``persistence == 0`` a strictly increasing transformation of the field
(``log1p``, ``sqrt``; provided it creates no new ties) gives the same critical points and
pairs. The manifolds follow the steepest *slope*, which such a transformation can change
where two neighbours are nearly equally steep: their borders may move by a cell (over
99 % of the nodes keep their labels in the tests). An increasing affine map
``a * values + b`` leaves the whole complex unchanged at any ``persistence``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .. import _validate as v

__all__ = ["MorseSmaleComplex", "morse_smale", "persistence_diagram"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MorseSmaleComplex:
    """Persistence-simplified Morse-Smale complex of a 2D grid field.

    Attributes
    ----------
    maxima : np.ndarray
        ``(m, 2)`` int64 grid indices ``(i, j)`` of the surviving maxima, sorted by value
        descending (SoS order).
    maxima_value : np.ndarray
        ``(m,)`` float64 field values at ``maxima``.
    maxima_persistence : np.ndarray
        ``(m,)`` float64, in field units; ``np.inf`` for the global maximum.
    minima, minima_value, minima_persistence : np.ndarray
        The same for the surviving minima, sorted by value ascending; ``np.inf`` for the
        global minimum.
    saddles : np.ndarray
        ``(s, 2)`` int64 grid indices of the saddles that survive simplification,
        sorted by value descending.
    saddles_value : np.ndarray
        ``(s,)`` float64.
    ascending : np.ndarray
        ``(G0, G1)`` int32 index into ``maxima`` of each node's basin (steepest ascent).
    descending : np.ndarray
        ``(G0, G1)`` int32 index into ``minima`` (steepest descent).
    persistence : float
        The relative threshold used, in [0, 1].
    threshold : float
        The absolute threshold, ``persistence * (max - min)`` of the field.
    saddles_kind : np.ndarray
        ``(s,)`` int8: 1 for a join saddle (pairs two maxima), -1 for a split saddle
        (pairs two minima).
    saddles_pair : np.ndarray
        ``(s, 2)`` int32: indices into ``maxima`` (kind 1) or ``minima`` (kind -1) of
        the two extrema whose manifolds meet at the saddle: first the side of the
        younger (lower) component that died there, then the other side.
    all_maxima, all_maxima_value, all_maxima_persistence : np.ndarray
        Every maximum before simplification, sorted by value descending.
    all_minima, all_minima_value, all_minima_persistence : np.ndarray
        Every minimum before simplification, sorted by value ascending.
    """

    maxima: np.ndarray
    maxima_value: np.ndarray
    maxima_persistence: np.ndarray
    minima: np.ndarray
    minima_value: np.ndarray
    minima_persistence: np.ndarray
    saddles: np.ndarray
    saddles_value: np.ndarray
    ascending: np.ndarray
    descending: np.ndarray
    persistence: float
    threshold: float
    saddles_kind: np.ndarray
    saddles_pair: np.ndarray
    all_maxima: np.ndarray
    all_maxima_value: np.ndarray
    all_maxima_persistence: np.ndarray
    all_minima: np.ndarray
    all_minima_value: np.ndarray
    all_minima_persistence: np.ndarray


def _sos_rank(flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ascending (value, index) order and the rank of every node in it."""
    order = np.argsort(flat, kind="stable")  # ties keep increasing flat index
    rank = np.empty(flat.size, dtype=np.int64)
    rank[order] = np.arange(flat.size, dtype=np.int64)
    return order, rank


def _lowest_boundary(rank: np.ndarray, g0: int, g1: int) -> int:
    r = rank.reshape(g0, g1)
    idx = np.arange(g0 * g1).reshape(g0, g1)
    border = np.concatenate((idx[0], idx[-1], idx[1:-1, 0], idx[1:-1, -1]))
    return int(border[np.argmin(r.ravel()[border])])


def morse_smale(values: np.ndarray, persistence: float = 0.05) -> MorseSmaleComplex:
    """Persistence-simplified Morse-Smale complex of a 2D grid field.

    Parameters
    ----------
    values : np.ndarray
        ``(G0, G1)`` finite real field, e.g. ``DensityGrid.values``. Not modified.
    persistence : float
        Relative simplification threshold in [0, 1]: extrema whose persistence is below
        ``persistence * (values.max() - values.min())`` are merged away.

    Returns
    -------
    MorseSmaleComplex
        See the module docstring for the definitions.

    Raises
    ------
    ValueError
        If ``values`` is not a finite 2D real array of at least 2 x 2, or
        ``persistence`` is not a number in [0, 1].

    Examples
    --------
    Two Gaussian bumps, of heights 1 and 0.5, joined by a saddle on the diagonal between
    them:

    >>> i, j = np.mgrid[0:48, 0:48]
    >>> f = np.exp(-((i - 16) ** 2 + (j - 16) ** 2) / 50) + 0.5 * np.exp(-((i - 32) ** 2 + (j - 32) ** 2) / 50)
    >>> c = morse_smale(f, persistence=0.0)
    >>> c.maxima.tolist(), c.saddles.tolist(), c.minima.tolist()  # the border: one outer minimum
    ([[16, 16], [32, 32]], [[25, 25]], [[0, 47]])
    >>> len(c.maxima) - len(c.saddles) + len(c.minima)  # Euler characteristic of the sphere
    2

    The lower bump dies where it meets the higher one: its persistence is its height less
    the lowest value on the ridge (the diagonal) between the two:

    >>> ridge = f[np.arange(16, 33), np.arange(16, 33)]
    >>> round(float(c.maxima_persistence[1]), 6), round(float(f[32, 32] - ridge.min()), 6)
    (0.390443, 0.390443)
    >>> morse_smale(f, persistence=0.5).maxima.tolist()  # 0.39 is below 0.5 * (max - min)
    [[16, 16]]
    """
    field = v.as_grid(values, "values")
    persistence = v.as_float(persistence, "persistence", 0.0, 1.0)

    from . import _morse_kernels as K

    g0, g1 = field.shape
    n = g0 * g1
    flat = field.ravel()
    order, rank = _sos_rank(flat)
    desc_order = order[::-1].copy()
    brep = _lowest_boundary(rank, g0, g1)

    ptr_up = K.steepest(flat, rank, g0, g1, True, -1)
    ptr_dn = K.steepest(flat, rank, g0, g1, False, brep)
    root_up = K.resolve_roots(desc_order, ptr_up)
    root_dn = K.resolve_roots(order, ptr_dn)

    tree_up = K.merge_tree(desc_order, rank, ptr_up, g0, g1, False)
    tree_dn = K.merge_tree(order, n - 1 - rank, ptr_dn, g0, g1, True)

    vmin, vmax = float(flat.min()), float(flat.max())
    threshold = persistence * (vmax - vmin)

    def side(tree, root, oldest_first, sign):
        born, death, absorber, die_node, other_node = tree
        ext = oldest_first[born[oldest_first]]  # extrema, oldest (most extreme) first
        d = death[ext]
        pers = np.full(ext.size, np.inf)
        alive = d >= 0
        pers[alive] = sign * (flat[ext[alive]] - flat[d[alive]])
        survive = (pers >= threshold) & (pers > 0)  # ties (persistence 0) always go
        gone = ~survive
        # cancel in order of increasing persistence, ties: less extreme first
        age = np.arange(ext.size)
        cancel = ext[gone][np.lexsort((-age[gone], pers[gone]))]
        grp = K.simplify(cancel, other_node, absorber, root, n)
        final = np.full(n, -1, dtype=np.int64)
        final[ext] = K.find_all(grp, ext)
        kept = ext[survive]
        label = np.full(n, -1, dtype=np.int64)
        label[kept] = np.arange(kept.size)
        dying = ext[survive & alive]  # extrema whose saddle survives
        sad = death[dying]
        pair = np.column_stack((label[final[root[die_node[dying]]]], label[final[root[other_node[dying]]]]))
        return ext, pers, survive, final, label, kept, sad, pair

    mx, mx_pers, mx_surv, mx_final, mx_label, mx_kept, sad_up, pair_up = side(tree_up, root_up, desc_order, 1.0)
    mn, mn_pers, mn_surv, mn_final, mn_label, mn_kept, sad_dn, pair_dn = side(tree_dn, root_dn, order, -1.0)

    ascending = mx_label[mx_final[root_up]].astype(np.int32).reshape(g0, g1)
    descending = mn_label[mn_final[root_dn]].astype(np.int32).reshape(g0, g1)

    sad = np.concatenate((sad_up, sad_dn))
    kind = np.concatenate((np.ones(sad_up.size, np.int8), -np.ones(sad_dn.size, np.int8)))
    pair = np.concatenate((pair_up, pair_dn)).astype(np.int32).reshape(-1, 2)
    so = np.argsort(-rank[sad], kind="stable") if sad.size else np.zeros(0, np.intp)
    sad, kind, pair = sad[so], kind[so], pair[so]

    def ij(nodes: np.ndarray) -> np.ndarray:
        return np.column_stack(np.divmod(nodes.astype(np.int64), g1)).astype(np.int64).reshape(-1, 2)

    if log.isEnabledFor(logging.DEBUG):
        log.debug(
            "morse_smale %dx%d: %d/%d maxima, %d/%d minima, %d saddles kept (threshold %g)",
            g0,
            g1,
            mx_kept.size,
            mx.size,
            mn_kept.size,
            mn.size,
            sad.size,
            threshold,
        )
    return MorseSmaleComplex(
        maxima=ij(mx_kept),
        maxima_value=flat[mx_kept].copy(),
        maxima_persistence=mx_pers[mx_surv],
        minima=ij(mn_kept),
        minima_value=flat[mn_kept].copy(),
        minima_persistence=mn_pers[mn_surv],
        saddles=ij(sad),
        saddles_value=flat[sad].copy(),
        ascending=ascending,
        descending=descending,
        persistence=persistence,
        threshold=threshold,
        saddles_kind=kind,
        saddles_pair=pair,
        all_maxima=ij(mx),
        all_maxima_value=flat[mx].copy(),
        all_maxima_persistence=mx_pers,
        all_minima=ij(mn),
        all_minima_value=flat[mn].copy(),
        all_minima_persistence=mn_pers,
    )


def persistence_diagram(values: np.ndarray) -> np.ndarray:
    """Birth-death pairs of all maxima of a 2D field, for a persistence plot.

    Parameters
    ----------
    values : np.ndarray
        ``(G0, G1)`` finite real field.

    Returns
    -------
    np.ndarray
        ``(m, 2)`` float64 ``(birth, death)`` = (value of the maximum, value of the
        saddle where it dies), sorted by persistence ``birth - death`` descending. The
        global maximum never dies; its death is reported as ``values.min()``.
    """
    msc = morse_smale(values, 0.0)
    birth = msc.all_maxima_value
    death = birth - msc.all_maxima_persistence
    death[~np.isfinite(death)] = float(np.min(np.asarray(values, dtype=np.float64)))
    out = np.column_stack((birth, death))
    return out[np.argsort(-(birth - death), kind="stable")]
