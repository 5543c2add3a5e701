"""Selections against independent references: the winding number of simple polygons,
Python's set algebra, and a brute-force walk along the ray."""

from __future__ import annotations

import numpy as np
import pytest

from napari_volume_puzzle.selection import (
    combine,
    highlight,
    keep_segments,
    member,
    pick_on_ray,
    points_in_polygon,
    rectangle,
)


def _star_polygon(rng: np.random.Generator, k: int) -> np.ndarray:
    """A simple (star-shaped) polygon: vertices at sorted angles and random radii around a centre."""
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = rng.uniform(0.2, 1.0, k)
    c = rng.uniform(-0.5, 0.5, 2)
    return np.column_stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)])


def _winding(x: float, y: float, poly: np.ndarray) -> int:
    """Winding number by summing the signed angles the edges subtend (independent of ray casting)."""
    d = poly - np.array([x, y])
    a = np.arctan2(d[:, 1], d[:, 0])
    turn = np.diff(np.append(a, a[0]))
    turn = (turn + np.pi) % (2 * np.pi) - np.pi
    return int(np.round(turn.sum() / (2 * np.pi)))


@pytest.mark.parametrize("seed", range(6))
def test_points_in_polygon_matches_the_winding_number(seed):
    rng = np.random.default_rng(seed)
    poly = _star_polygon(rng, int(rng.integers(3, 60)))
    x, y = rng.uniform(-1.6, 1.6, (2, 3000))
    got = points_in_polygon(x, y, poly)
    want = np.array([_winding(a, b, poly) != 0 for a, b in zip(x, y)])
    assert got.any() and not got.all()
    np.testing.assert_array_equal(got, want)


def test_rectangle_is_the_axis_aligned_box_in_either_corner_order():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 10, (2, 5000))
    for c0, c1 in [((2, 3), (7, 8)), ((7, 8), (2, 3)), ((7, 3), (2, 8))]:
        got = points_in_polygon(x, y, rectangle(c0, c1))
        want = (x > 2) & (x < 7) & (y > 3) & (y < 8)
        np.testing.assert_array_equal(got, want)


def test_self_intersecting_lasso_follows_even_odd():
    # a bow tie: the two triangles are inside, the crossing point's neighbourhood above and below is outside
    bow = np.array([[0, 0], [2, 2], [2, 0], [0, 2]], float)
    got = points_in_polygon(np.array([0.2, 1.8, 1.0, 1.0]), np.array([1.0, 1.0, 0.2, 1.8]), bow)
    assert got.tolist() == [True, True, False, False]


def test_degenerate_inputs_enclose_nothing():
    x = np.array([0.5, np.nan])
    y = np.array([0.5, 0.5])
    assert not points_in_polygon(x, y, np.array([[0, 0], [1, 1]])).any()
    assert points_in_polygon(x, y, rectangle((0, 0), (1, 1))).tolist() == [True, False]
    with pytest.raises(ValueError, match="same length"):
        points_in_polygon(x, y[:1], rectangle((0, 0), (1, 1)))
    with pytest.raises(ValueError, match=r"\(k, 2\)"):
        points_in_polygon(x, y, np.zeros((4, 3)))


@pytest.mark.parametrize("mode", ["replace", "add", "subtract"])
def test_combine_is_set_algebra_on_exact_ids(mode):
    rng = np.random.default_rng(2)
    big = np.uint64(2**63)
    a = rng.integers(0, 50, 30).astype(np.uint64) + big
    b = rng.integers(0, 50, 30).astype(np.uint64) + big
    got = combine(a, b, mode)
    sa, sb = {int(v) for v in a}, {int(v) for v in b}
    want = {"replace": sb, "add": sa | sb, "subtract": sa - sb}[mode]
    assert got.dtype == np.uint64
    assert [int(v) for v in got] == sorted(want)


def test_combine_refuses_unknown_modes_and_non_integer_ids():
    with pytest.raises(ValueError, match="mode"):
        combine([1], [2], "xor")
    with pytest.raises(ValueError, match="integers"):
        combine([1], [2.5], "add")
    assert combine(None, None, "add").size == 0


def test_highlight_keeps_colours_and_dims_the_others():
    ids = np.array([2**40 + 1, 5, 2**40 + 3], np.uint64)
    rgba = np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.6], [0, 0, 1, 0.3]], np.float32)
    out = highlight(ids, rgba, np.array([2**40 + 1, 999], np.uint64), 0.25)
    np.testing.assert_array_equal(out[:, :3], rgba[:, :3])
    np.testing.assert_allclose(out[:, 3], [1.0, 0.15, 0.075], rtol=1e-6)
    assert highlight(ids, rgba, [], 0.0)[:, 3].tolist() == [0, 0, 0]
    with pytest.raises(ValueError, match="dim"):
        highlight(ids, rgba, [5], 1.5)
    # a member mask the caller has already gives the same table
    sel = np.array([2**40 + 3, 5], np.uint64)
    np.testing.assert_array_equal(
        highlight(ids, rgba, sel, 0.25, chosen=member(ids, sel)), highlight(ids, rgba, sel, 0.25)
    )
    with pytest.raises(ValueError, match="chosen"):
        highlight(ids, rgba, sel, 0.25, chosen=np.ones(2, bool))


def _brute_first_seen(vol, start, end, ids, alpha, min_alpha):
    """Walk the ray in tiny steps; the first labelled voxel whose opacity reaches min_alpha."""
    lut = dict(zip((int(i) for i in ids), alpha))
    t = np.linspace(0, 1, 20001)[:, None]
    p = np.round(np.asarray(start) + t * (np.asarray(end) - np.asarray(start))).astype(int)
    p = p[np.all((p >= 0) & (p < vol.shape), axis=1)]
    best, best_a = None, 0.0
    for v in vol[tuple(p.T)].tolist():
        if v == 0:
            continue
        a = lut.get(v, 0.0)
        if a >= min_alpha:
            return v
        if a > best_a:
            best, best_a = v, a
    return best


@pytest.mark.parametrize("seed", range(4))
def test_pick_on_ray_is_the_first_segment_shown(seed):
    rng = np.random.default_rng(seed)
    vol = np.zeros((24, 20, 28), np.uint64)
    ids = (rng.choice(10_000, 12, replace=False) + 2**33).astype(np.uint64)
    for v in ids:  # random boxes, later ones over earlier ones
        lo = rng.integers(0, [20, 16, 24])
        hi = lo + rng.integers(2, 8, 3)
        vol[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = v
    alpha = rng.choice([0.0, 0.02, 0.05, 0.3, 1.0], len(ids))
    for _ in range(20):
        start = rng.uniform(-3, [27, 23, 31])
        end = rng.uniform(-3, [27, 23, 31])
        got = pick_on_ray(vol, start, end, ids, alpha, min_alpha=0.1, step=0.25)
        assert got == _brute_first_seen(vol, start, end, ids, alpha, 0.1)
    # without a colour table: the first labelled voxel
    z = np.zeros((1, 1, 10), np.uint32)
    z[0, 0, 6:] = 4
    z[0, 0, 3] = 8
    assert pick_on_ray(z, (0, 0, 9), (0, 0, 0)) == 4
    assert pick_on_ray(z, (0, 0, 0), (0, 0, 9)) == 8
    assert pick_on_ray(z, (0, 0, 0), (0, 0, 9), [4, 8], [0.0, 0.0]) is None


def test_pick_on_ray_reads_dask_arrays_like_numpy():
    da = pytest.importorskip("dask.array")
    rng = np.random.default_rng(5)
    vol = rng.integers(0, 4, (16, 16, 16)).astype(np.uint32)
    lazy = da.from_array(vol, chunks=8)
    for _ in range(10):
        s, e = rng.uniform(0, 15, (2, 3))
        assert pick_on_ray(lazy, s, e) == pick_on_ray(vol, s, e)


@pytest.mark.parametrize("dtype", [np.uint8, np.int32, np.uint64])
def test_keep_segments_is_isin_exactly(dtype):
    rng = np.random.default_rng(7)
    hi = min(np.iinfo(dtype).max, 2**63)
    values = np.unique(rng.integers(1, hi, 40, dtype=np.uint64)).astype(dtype)
    vol = rng.choice(np.append(values, dtype(0)), (9, 10, 11)).astype(dtype)
    keep = np.append(rng.choice(values, 7, replace=False).astype(np.uint64), np.uint64(2**64 - 1))
    before = vol.copy()
    got = keep_segments(vol, keep)
    want = np.where(np.isin(vol.astype(np.uint64), keep), vol, 0)
    assert got.dtype == vol.dtype
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(vol, before)
    da = pytest.importorskip("dask.array")
    lazy = keep_segments(da.from_array(vol, chunks=4), keep)
    np.testing.assert_array_equal(lazy.compute(), want)


def test_member_is_isin_on_exact_ids():
    from napari_volume_puzzle.selection import member

    rng = np.random.default_rng(9)
    base = np.uint64(2**62)
    ids = base + rng.choice(10_000, 500, replace=False).astype(np.uint64)
    chosen = combine(None, rng.choice(ids, 120, replace=False))
    extra = np.array([base + np.uint64(20_001)], np.uint64)  # not a segment of ids
    got = member(ids, np.concatenate([chosen, extra]))
    np.testing.assert_array_equal(got, np.isin(ids, chosen))
    np.testing.assert_array_equal(member(ids, chosen), np.isin(ids, chosen))
    assert not member(ids, []).any()
