"""Tests of the Morse-Smale complex against analytic fields and slow pure-Python references."""

from __future__ import annotations

import heapq
import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import ndimage

from napari_volume_puzzle.auto.density import kde_grid
from napari_volume_puzzle.auto.morse import MorseSmaleComplex, morse_smale, persistence_diagram

NB8 = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


# ----------------------------------------------------------------------------- references


def sos_key(v):
    """Rank of every node in (value, flat index) order, as a Python dict-free array."""
    g0, g1 = v.shape
    keys = sorted(range(g0 * g1), key=lambda p: (v.flat[p], p))
    rank = np.empty(g0 * g1, dtype=int)
    for r, p in enumerate(keys):
        rank[p] = r
    return rank.reshape(g0, g1)


def neighbours(p, shape, boundary_link=False):
    g0, g1 = shape
    i, j = p
    out = [(i + a, j + b) for a, b in NB8 if 0 <= i + a < g0 and 0 <= j + b < g1]
    if boundary_link and (i in (0, g0 - 1) or j in (0, g1 - 1)):
        out += [
            q for q in np.ndindex(shape) if q != p and (q[0] in (0, g0 - 1) or q[1] in (0, g1 - 1)) and q not in out
        ]
    return out


def ref_extrema(key, boundary_link=False):
    """Nodes with no neighbour of larger key (boundary nodes mutually adjacent if linked)."""
    return sorted(
        (p for p in np.ndindex(key.shape) if all(key[q] < key[p] for q in neighbours(p, key.shape, boundary_link))),
        key=lambda p: -key[p],
    )


def ref_death(key, m, boundary_link=False):
    """Max-bottleneck search: the highest level at which m connects to a larger node.

    Returns (death node, absorber) with the absorber the largest node of the component of
    {key >= death level} that contains m; (None, None) for the global extremum.
    """
    best = {m: key[m]}
    heap = [(-key[m], m)]
    done = set()
    while heap:
        nb, p = heapq.heappop(heap)
        b = -nb
        if p in done:
            continue
        done.add(p)
        if key[p] > key[m]:
            death = tuple(int(c) for c in np.argwhere(key == b)[0])
            # component of the superlevel set {key >= b} containing m
            seen, dq = {m}, deque([m])
            while dq:
                x = dq.popleft()
                for q in neighbours(x, key.shape, boundary_link):
                    if q not in seen and key[q] >= b:
                        seen.add(q)
                        dq.append(q)
            return death, max(seen, key=lambda q: key[q])
        for q in neighbours(p, key.shape, boundary_link):
            nbq = min(b, key[q])
            if q not in done and nbq > best.get(q, -math.inf):
                best[q] = nbq
                heapq.heappush(heap, (-nbq, q))
    return None, None


def ref_steepest(v, key, p, boundary_rep=None):
    """Steepest neighbour of larger key by slope (v difference / distance)."""
    best, best_s = p, None
    for q in neighbours(p, v.shape):
        if key[q] <= key[p]:
            continue
        s = abs(v[q] - v[p]) / math.hypot(q[0] - p[0], q[1] - p[1])
        if best_s is None or s > best_s or (s == best_s and key[q] > key[best]):
            best, best_s = q, s
    if best == p and boundary_rep is not None and p != boundary_rep:
        g0, g1 = v.shape
        if p[0] in (0, g0 - 1) or p[1] in (0, g1 - 1):
            best = boundary_rep
    return best


def ij_set(a):
    return {tuple(int(c) for c in row) for row in a}


def euler(msc):
    return len(msc.maxima) - len(msc.saddles) + len(msc.minima)


# ----------------------------------------------------------------------------- fields


def gaussians(shape, peaks):
    x, y = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    return sum(a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s)) for cx, cy, s, a in peaks)


THREE_PEAKS = [(20.3, 25.6, 6.0, 1.0), (70.2, 30.7, 8.0, 0.8), (45.5, 75.1, 7.0, 0.6)]


def triangle_field(g=96):
    r, c = 20.0, 48.0
    peaks = [
        (c + r * math.cos(t), c + r * math.sin(t), 8.0, a)
        for t, a in zip((0.3, 0.3 + 2 * math.pi / 3, 0.3 + 4 * math.pi / 3), (1.0, 0.9, 0.8))
    ]
    return gaussians((g, g), peaks), peaks


def bumps(shape, count, amp, seed):
    rng = np.random.default_rng(seed)
    pk = [(rng.uniform(0, shape[0]), rng.uniform(0, shape[1]), 1.5, amp) for _ in range(count)]
    return gaussians(shape, pk)


# ----------------------------------------------------------------------------- tests


def test_separated_gaussians_peaks_saddles_and_outer_minimum():
    f = gaussians((100, 110), THREE_PEAKS)
    msc = morse_smale(f, 0.05)
    assert isinstance(msc, MorseSmaleComplex)
    assert msc.maxima.shape == (3, 2) and msc.maxima.dtype == np.int64
    # sorted by value: the peak order is the amplitude order
    for (cx, cy, _, _), (i, j) in zip(THREE_PEAKS, msc.maxima):
        assert abs(i - cx) <= 1 and abs(j - cy) <= 1
    assert np.all(np.diff(msc.maxima_value) < 0)
    assert msc.maxima_persistence[0] == np.inf and np.isfinite(msc.maxima_persistence[1:]).all()
    # three separate hills: two join saddles, the only minimum is the outer one
    assert len(msc.saddles) == 2 and (msc.saddles_kind == 1).all()
    assert len(msc.minima) == 1 and msc.minima_persistence[0] == np.inf
    i, j = msc.minima[0]
    assert i in (0, 99) or j in (0, 109)
    assert euler(msc) == 2
    assert msc.ascending.shape == f.shape and msc.ascending.dtype == np.int32
    assert msc.descending.dtype == np.int32 and (msc.descending == 0).all()


def test_triangle_of_peaks_has_interior_minimum_and_split_saddle():
    f, peaks = triangle_field()
    msc = morse_smale(f, 0.01)
    assert len(msc.maxima) == 3 and len(msc.minima) == 2 and len(msc.saddles) == 3
    assert sorted(msc.saddles_kind.tolist()) == [-1, 1, 1]
    interior = [m for m in ij_set(msc.minima) if 0 < m[0] < 95 and 0 < m[1] < 95]
    assert len(interior) == 1 and max(abs(interior[0][0] - 48), abs(interior[0][1] - 48)) <= 1
    for cx, cy, _, _ in peaks:
        assert any(abs(i - cx) <= 1 and abs(j - cy) <= 1 for i, j in msc.maxima)
    assert euler(msc) == 2


def test_small_bumps_removed_by_threshold_true_peaks_survive():
    f = gaussians((100, 110), THREE_PEAKS) + bumps((100, 110), 40, 0.01, seed=1)
    raw = morse_smale(f, 0.0)
    assert len(raw.maxima) > 10
    assert euler(raw) == 2
    msc = morse_smale(f, 0.05)
    assert len(msc.maxima) == 3 and euler(msc) == 2
    for (cx, cy, _, _), (i, j) in zip(THREE_PEAKS, msc.maxima):
        assert abs(i - cx) <= 1.5 and abs(j - cy) <= 1.5
    assert (msc.maxima_persistence >= msc.threshold).all()
    assert msc.threshold == pytest.approx(0.05 * (f.max() - f.min()))
    # removed extrema are exactly those below the threshold
    assert np.sum(raw.maxima_persistence >= msc.threshold) == 3
    assert set(map(tuple, msc.maxima.tolist())) <= ij_set(raw.maxima)


@pytest.mark.parametrize("persistence", [0.0, 0.003, 0.05, 0.3])
def test_manifolds_partition_the_grid_and_are_connected(persistence):
    f = gaussians((90, 80), THREE_PEAKS) + bumps((90, 80), 25, 0.02, seed=2)
    f += triangle_field(96)[0][:90, :80] * 0.5
    msc = morse_smale(f, persistence)
    eight = np.ones((3, 3), bool)
    for labels, ext in ((msc.ascending, msc.maxima), (msc.descending, msc.minima)):
        assert labels.min() == 0 and labels.max() == len(ext) - 1
        assert len(np.unique(labels)) == len(ext)
        assert np.array_equal(labels[ext[:, 0], ext[:, 1]], np.arange(len(ext)))
    for k in range(len(msc.maxima)):
        assert ndimage.label(msc.ascending == k, eight)[1] == 1
    # the outer minimum's manifold is connected through the boundary: pad with a frame
    outer = [k for k, (i, j) in enumerate(msc.minima) if i in (0, 89) or j in (0, 79)]
    assert len(outer) <= 1
    frame = outer[0] if outer else -1
    padded = np.pad(msc.descending, 1, constant_values=frame)
    for k in range(len(msc.minima)):
        assert ndimage.label(padded == k, eight)[1] == 1
    assert euler(msc) == 2


def test_extrema_and_persistence_match_brute_force_on_small_fields():
    rng = np.random.default_rng(3)
    for trial in range(6):
        # coarse rounding creates plateaus and ties that SoS must resolve
        v = np.round(rng.random((12, 12)) * (4 if trial % 2 else 1000)) / 7.0
        key = sos_key(v)
        msc = morse_smale(v, 0.0)
        maxima = ref_extrema(key)
        assert [tuple(m) for m in msc.all_maxima.tolist()] == [tuple(map(int, m)) for m in maxima]
        low = -key
        minima = ref_extrema(low, boundary_link=True)
        assert [tuple(m) for m in msc.all_minima.tolist()] == [tuple(map(int, m)) for m in minima]
        for m, pers in zip(maxima, msc.all_maxima_persistence):
            death, _ = ref_death(key, m)
            assert pers == (np.inf if death is None else v[m] - v[death])
        for m, pers in zip(minima, msc.all_minima_persistence):
            death, _ = ref_death(low, m, boundary_link=True)
            assert pers == (np.inf if death is None else v[death] - v[m])
        assert euler(msc) == 2


def ref_simplified_labels(v, key, tau, link, boundary_rep):
    """Slow reference of the simplified manifolds: cancel each extremum whose persistence
    is below tau with its death saddle, in order of increasing persistence, joining the
    manifold on the other side of the saddle (BFS components, explicit path following)."""

    def extremum_of(p):
        while True:
            q = ref_steepest(v, key, p, boundary_rep)
            if q == p:
                return p
            p = q

    ext = ref_extrema(key, link)
    cancel = []
    for m in ext:
        death, _ = ref_death(key, m, link)
        if death is None or (abs(v[m] - v[death]) >= tau and v[m] != v[death]):
            continue
        comp, dq = {m}, deque([m])  # component of {key > key[death]} containing m
        while dq:
            x = dq.popleft()
            for q in neighbours(x, key.shape, link):
                if q not in comp and key[q] > key[death]:
                    comp.add(q)
                    dq.append(q)
        sp = ref_steepest(v, key, death, boundary_rep)
        if sp in comp:
            other = max(
                (q for q in neighbours(death, key.shape, link) if key[q] > key[death] and q not in comp),
                key=lambda q: key[q],
            )
        else:
            other = sp
        cancel.append((abs(v[m] - v[death]), -key[m], m, other))
    group = {m: m for m in ext}

    def find(x):
        while group[x] != x:
            x = group[x]
        return x

    for _, _, m, other in sorted(cancel):
        group[m] = find(extremum_of(other))
    return {p: find(extremum_of(p)) for p in np.ndindex(v.shape)}


def test_manifolds_follow_steepest_paths_and_simplification_matches_reference():
    rng = np.random.default_rng(4)
    v = ndimage.gaussian_filter(rng.random((14, 13)), 1.2)
    key = sos_key(v)
    brep = min((p for p in np.ndindex(v.shape) if p[0] in (0, 13) or p[1] in (0, 12)), key=lambda p: key[p])
    for persistence in (0.0, 0.02, 0.1, 0.5):
        msc = morse_smale(v, persistence)
        tau = persistence * (v.max() - v.min())
        up = ref_simplified_labels(v, key, tau, False, None)
        down = ref_simplified_labels(v, -key, tau, True, brep)
        maxima = {tuple(m): k for k, m in enumerate(msc.maxima.tolist())}
        minima = {tuple(m): k for k, m in enumerate(msc.minima.tolist())}
        assert set(maxima) == set(up.values()) and set(minima) == set(down.values())
        for p in np.ndindex(v.shape):
            assert msc.ascending[p] == maxima[up[p]]
            assert msc.descending[p] == minima[down[p]]
        assert euler(msc) == 2


def test_saddles_separate_the_basins_they_pair():
    f = gaussians((100, 110), THREE_PEAKS) + bumps((100, 110), 30, 0.01, seed=5)
    msc = morse_smale(f, 0.01)
    for (i, j), kind, (a, b) in zip(msc.saddles, msc.saddles_kind, msc.saddles_pair):
        labels = msc.ascending if kind == 1 else msc.descending
        around = labels[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2]
        assert a != b and {a, b} <= set(np.unique(around).tolist())
        value = f[i, j]
        ext_value = msc.maxima_value if kind == 1 else msc.minima_value
        assert (ext_value[[a, b]] > value).all() if kind == 1 else (ext_value[[a, b]] < value).all()
    assert np.all(np.diff(msc.saddles_value) <= 0)


def test_invariant_under_strictly_monotone_transforms():
    rng = np.random.default_rng(6)
    f = 1.0 + gaussians((60, 70), THREE_PEAKS) + 0.05 * ndimage.gaussian_filter(rng.random((60, 70)), 1)
    base = morse_smale(f, 0.0)
    # critical points and their pairing depend only on the order of the values;
    # steepest (slope-based) manifolds may move at their borders
    order_fields = ("maxima", "minima", "saddles", "saddles_kind", "saddles_pair")
    fields = order_fields + ("ascending", "descending")
    for g in (np.log1p(f), np.sqrt(f), f**3):
        assert np.array_equal(np.argsort(g, axis=None, kind="stable"), np.argsort(f, axis=None, kind="stable"))
        other = morse_smale(g, 0.0)
        for name in order_fields:
            assert np.array_equal(getattr(base, name), getattr(other, name)), name
        assert (base.ascending == other.ascending).mean() > 0.98
        assert (base.descending == other.descending).mean() > 0.98
    # an increasing affine map keeps the complex at any relative threshold
    for p in (0.01, 0.1):
        a, b = morse_smale(f, p), morse_smale(3.0 * f - 2.0, p)
        for name in fields:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert np.allclose(3.0 * a.maxima_persistence, b.maxima_persistence)


def test_plateau_gives_one_extremum():
    f = np.minimum(gaussians((40, 40), [(20, 20, 6.0, 1.0)]), 0.5)
    msc = morse_smale(f, 0.0)
    assert len(msc.maxima) == 1
    plateau = np.flatnonzero(f.ravel() == f.max())
    assert plateau.size > 50
    assert np.ravel_multi_index(tuple(msc.maxima[0]), f.shape) == plateau.max()
    # index order leaves further local maxima on the digital disk: all of persistence 0
    on_plateau = np.isin(np.ravel_multi_index(msc.all_maxima.T, f.shape), plateau)
    assert on_plateau.sum() > 1 and on_plateau.sum() == len(msc.all_maxima)
    assert np.sum(msc.all_maxima_persistence == 0) == on_plateau.sum() - 1
    # the same on a flat-bottomed valley
    valley = morse_smale(-f, 0.0)
    inner = [m for m in valley.minima.tolist() if 0 < m[0] < 39 and 0 < m[1] < 39]
    assert len(inner) == 1 and f[tuple(inner[0])] == f.max()
    const = morse_smale(np.full((20, 30), 2.5), 0.0)
    assert const.maxima.tolist() == [[19, 29]] and const.minima.tolist() == [[0, 0]]
    assert len(const.saddles) == 0
    assert (const.ascending == 0).all() and (const.descending == 0).all()


def test_kde_clusters_give_one_peak_each():
    rng = np.random.default_rng(7)
    centres = np.array([[0.0, 0.0], [6.0, 1.0], [2.0, 7.0], [8.0, 8.0]])
    pts = np.concatenate([c + rng.normal(0, 0.6, (800, 2)) for c in centres])
    grid = kde_grid(pts, 128, "botev")
    msc = morse_smale(grid.values, 0.05)
    assert len(msc.maxima) == 4
    found = grid.to_embedding(msc.maxima.astype(float))
    for c in centres:
        assert np.min(np.linalg.norm(found - c, axis=1)) < 0.3
    assert euler(msc) == 2
    # the exact-0 far field does not create spurious minima in the simplified complex
    assert len(msc.minima) <= 2


def test_persistence_diagram():
    f = gaussians((100, 110), THREE_PEAKS) + bumps((100, 110), 20, 0.01, seed=8)
    dgm = persistence_diagram(f)
    msc = morse_smale(f, 0.0)
    assert dgm.shape == (len(msc.all_maxima), 2)
    assert (dgm[:, 0] >= dgm[:, 1]).all()
    assert dgm[0, 0] == f.max() and dgm[0, 1] == f.min()
    pers = dgm[:, 0] - dgm[:, 1]
    assert np.all(np.diff(pers) <= 0)
    assert np.sum(pers > 0.05 * f.max()) == 3


def test_input_not_modified_and_integer_fields_accepted():
    v = np.random.default_rng(9).integers(0, 5, (16, 17))
    v0 = v.copy()
    msc = morse_smale(v, 0.1)
    assert np.array_equal(v, v0)
    assert euler(msc) == 2


@pytest.mark.parametrize(
    "values, persistence, match",
    [
        (np.zeros(10), 0.05, "values"),
        (np.zeros((4, 4, 4)), 0.05, "values"),
        (np.zeros((1, 8)), 0.05, "values"),
        (np.array([[0.0, np.nan], [1.0, 2.0]]), 0.05, "values"),
        (np.array([[0.0, np.inf], [1.0, 2.0]]), 0.05, "values"),
        (np.array([["a", "b"], ["c", "d"]]), 0.05, "values"),
        (np.zeros((8, 8)), -0.1, "persistence"),
        (np.zeros((8, 8)), 1.5, "persistence"),
        (np.zeros((8, 8)), float("nan"), "persistence"),
        (np.zeros((8, 8)), "0.1", "persistence"),
    ],
)
def test_bad_input_raises_value_error_naming_argument(values, persistence, match):
    with pytest.raises(ValueError, match=match):
        morse_smale(values, persistence)


@settings(max_examples=40, deadline=None)
@given(
    arrays(np.float64, st.tuples(st.integers(2, 9), st.integers(2, 9)), elements=st.integers(0, 6).map(float)),
    st.sampled_from([0.0, 0.1, 0.4]),
)
def test_random_small_fields_properties(v, persistence):
    msc = morse_smale(v, persistence)
    key = sos_key(v)
    assert [tuple(m) for m in msc.all_maxima.tolist()] == [tuple(map(int, m)) for m in ref_extrema(key)]
    assert [tuple(m) for m in msc.all_minima.tolist()] == [
        tuple(map(int, m)) for m in ref_extrema(-key, boundary_link=True)
    ]
    assert euler(msc) == 2
    for labels, ext in ((msc.ascending, msc.maxima), (msc.descending, msc.minima)):
        assert len(ext) >= 1 and labels.min() == 0 and labels.max() == len(ext) - 1
        assert np.array_equal(labels[ext[:, 0], ext[:, 1]], np.arange(len(ext)))
    for k in range(len(msc.maxima)):
        assert ndimage.label(msc.ascending == k, np.ones((3, 3), bool))[1] == 1
