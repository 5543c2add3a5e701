"""Tests of geodesic interpolation (sigma) against analytic fields and brute force.

The Morse-Smale labels here come from an independent stand-in: discrete
steepest ascent / descent on the 8-neighbourhood with pointer jumping (plus a
test with the project's ``morse`` module when it is importable).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from napari_volume_puzzle.auto.geodesic import (
    SigmaResult,
    geodesic_sigma,
    linear_sigma,
    sigma_field,
    trace_streamline,
)

# --------------------------------------------------------------------------- helpers


def steepest_labels(values, spacing=(1.0, 1.0), ascend=True):
    """Discrete steepest-slope manifolds: (extrema (m, 2) int64, labels (G0, G1) int32)."""
    f = values if ascend else -values
    g0, g1 = f.shape
    dx, dy = spacing
    pad = np.pad(f, 1, constant_values=-np.inf)
    node = np.arange(f.size).reshape(f.shape)
    best = np.zeros(f.shape)
    ptr = node.copy()
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            nb = pad[1 + di : 1 + di + g0, 1 + dj : 1 + dj + g1]
            slope = (nb - f) / np.hypot(di * dx, dj * dy)
            better = slope > best
            best = np.where(better, slope, best)
            ptr = np.where(better, node + di * g1 + dj, ptr)
    ptr = ptr.ravel()
    while True:
        nxt = ptr[ptr]
        if np.array_equal(nxt, ptr):
            break
        ptr = nxt
    roots, lab = np.unique(ptr, return_inverse=True)
    extrema = np.stack([roots // g1, roots % g1], axis=1).astype(np.int64)
    return extrema, lab.reshape(f.shape).astype(np.int32)


def complex_of(values, spacing=(1.0, 1.0)):
    mx, asc = steepest_labels(values, spacing, True)
    mn, desc = steepest_labels(values, spacing, False)
    return mx, mn, asc, desc


def gaussian_mixture(shape, spacing, centres, widths, weights):
    """Sum of isotropic Gaussians in embedding space sampled at the grid nodes."""
    i, j = np.meshgrid(np.arange(shape[0]) * spacing[0], np.arange(shape[1]) * spacing[1], indexing="ij")
    out = np.zeros(shape)
    for (cx, cy), s, w in zip(centres, widths, weights):
        out += w * np.exp(-((i - cx) ** 2 + (j - cy) ** 2) / (2 * s * s))
    return out


def multi_peak(g=64, seed=3):
    rng = np.random.default_rng(seed)
    k = 5
    centres = rng.uniform(0.15 * g, 0.85 * g, (k, 2))
    widths = rng.uniform(0.06 * g, 0.14 * g, k)
    weights = rng.uniform(0.5, 1.5, k)
    return gaussian_mixture((g, g), (1.0, 1.0), centres, widths, weights)


def radial_truth(x, centre, extent):
    """Analytic d_p, d_v for a radial bump centred in a box [0, X] x [0, Y].

    The minima of the box lie on its boundary (the corners), so they stand for
    the outside of the grid: ascent is the straight ray to the centre, descent
    the straight ray out to the box border.
    """
    x = np.asarray(x, float)
    c = np.asarray(centre, float)
    ext = np.asarray(extent, float)
    u = x - c
    r = np.linalg.norm(u, axis=1)
    u = u / r[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(u > 0, (ext - c) / u, np.where(u < 0, -c / u, np.inf))
    t = t_axis.min(axis=1)
    return r, t - r


# --------------------------------------------------------------------------- analytic


@pytest.mark.parametrize(
    "shape, spacing",
    [((81, 81), (1.0, 1.0)), ((81, 121), (1.0, 0.5)), ((61, 71), (1.3, 0.9))],
)
def test_radial_gaussian_matches_analytic_arc_lengths(shape, spacing):
    extent = ((shape[0] - 1) * spacing[0], (shape[1] - 1) * spacing[1])
    centre = ((shape[0] // 2) * spacing[0], (shape[1] // 2) * spacing[1])
    s = 0.2 * min(extent)
    values = gaussian_mixture(shape, spacing, [centre], [s], [1.0])
    mx, mn, asc, desc = complex_of(values, spacing)
    assert len(mx) == 1 and len(mn) == 4  # one peak, the four corners
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (400, 2)) * (np.array(shape) - 1)
    emb = pts * spacing
    # keep away from the centre and from the four separatrices (the axis lines)
    off = np.abs(emb - centre)
    keep = (off.min(axis=1) > 3 * max(spacing)) & (np.linalg.norm(emb - centre, axis=1) > 3)
    pts, emb = pts[keep], emb[keep]
    res = geodesic_sigma(pts, values, mx, mn, asc, desc, spacing=spacing, per_sample="all")
    d_p, d_v = radial_truth(emb, centre, extent)
    cell = max(spacing)
    assert np.max(np.abs(res.d_peak - d_p)) < cell
    assert np.max(np.abs(res.d_valley - d_v)) < cell
    truth = d_v / (d_p + d_v)
    assert np.max(np.abs(res.sigma - truth)) < 0.02
    assert np.all(res.peak == 0)
    # the valley is the corner of the sample's quadrant
    corners = mn * spacing
    want = np.argmin(np.linalg.norm(corners[None] - np.where(emb > centre, extent, 0.0)[:, None], axis=2), axis=1)
    assert np.array_equal(res.valley, want)


def test_ascent_slides_along_the_border_to_a_boundary_peak():
    # a bump centred outside the grid: its maximum on the grid is the boundary node (0, 20)
    shape, centre = (40, 41), (-6.0, 20.0)
    values = gaussian_mixture(shape, (1.0, 1.0), [centre], [12.0], [1.0])
    mx, mn, asc, desc = complex_of(values)
    assert mx.tolist() == [[0, 20]]
    pts = np.array([[10.0, 5.0], [25.0, 33.0], [6.0, 28.0], [30.0, 12.0]])
    res = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="all")
    # truth: straight towards the centre until the border i = 0, then along it to (0, 20)
    u = np.subtract(centre, pts)
    t = pts[:, 0] / -u[:, 0]
    exit_j = pts[:, 1] + t * u[:, 1]
    truth = t * np.hypot(*u.T) + np.abs(exit_j - 20.0)
    np.testing.assert_allclose(res.d_peak, truth, atol=1.0)
    path = trace_streamline(values, pts[0], mx, asc)
    on_border = path[:, 0] == 0.0
    assert on_border.sum() > 5 and np.all(np.diff(path[on_border, 1]) > 0)  # slides up to j = 20


def test_sigma_is_one_at_peaks_zero_at_valleys_and_in_unit_interval():
    values = multi_peak(48, seed=1)
    mx, mn, asc, desc = complex_of(values)
    fld = sigma_field(values, mx, mn, asc, desc)
    assert fld.sigma.shape == values.shape
    assert np.all(fld.sigma[mx[:, 0], mx[:, 1]] == 1.0)
    assert np.all(fld.sigma[mn[:, 0], mn[:, 1]] == 0.0)
    assert np.all((fld.sigma >= 0) & (fld.sigma <= 1))
    # the same at the critical points as samples
    res = geodesic_sigma(mx.astype(float), values, mx, mn, asc, desc, per_sample="all")
    assert np.all(res.sigma == 1.0) and np.array_equal(res.peak, np.arange(len(mx)))
    res = geodesic_sigma(mn.astype(float), values, mx, mn, asc, desc, per_sample="all")
    assert np.all(res.sigma == 0.0) and np.array_equal(res.valley, np.arange(len(mn)))


def test_sigma_monotone_along_ascending_streamline():
    values = multi_peak(64, seed=2)
    mx, mn, asc, desc = complex_of(values)
    rng = np.random.default_rng(5)
    checked = 0
    for seed in rng.uniform(5, 58, (6, 2)):
        path = trace_streamline(values, seed, mx, asc, direction="ascent")
        # the last row is the peak the streamline is joined to
        assert np.any(np.all(mx == path[-1], axis=1))
        pts = path[:-1]
        if len(pts) < 5:
            continue
        res = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="all")
        assert np.all(np.diff(res.sigma) > -1e-3)
        assert res.sigma[-1] > res.sigma[0]
        assert np.all(np.diff(res.d_peak) < 0)
        checked += 1
    assert checked >= 3


def test_descending_streamline_goes_down_to_a_minimum():
    values = multi_peak(48, seed=4)
    _mx, mn, _asc, desc = complex_of(values)
    path = trace_streamline(values, (20.3, 30.7), mn, desc, direction="descent")
    from scipy.interpolate import RegularGridInterpolator

    interp = RegularGridInterpolator((np.arange(48), np.arange(48)), values)
    end = path[-1]
    if np.any(np.all(mn == end, axis=1)):  # joined to an interior minimum
        f = interp(path[:-1])
    else:  # or ended on the border, in the manifold of a boundary minimum
        assert np.any((end == 0) | (end == 47))
        v = mn[desc[tuple(np.floor(end + 0.5).astype(int))]]
        assert np.any((v == 0) | (v == 47))
        f = interp(path)
    assert len(f) > 10 and np.all(np.diff(f) < 0)


def test_halving_the_step_changes_sigma_little():
    values = multi_peak(64, seed=3)
    mx, mn, asc, desc = complex_of(values)
    pts = np.random.default_rng(1).uniform(0, 63, (1500, 2))
    a = geodesic_sigma(pts, values, mx, mn, asc, desc, step=0.5, per_sample="all")
    b = geodesic_sigma(pts, values, mx, mn, asc, desc, step=0.25, per_sample="all")
    same = (a.peak == b.peak) & (a.valley == b.valley)
    assert same.mean() > 0.97
    diff = np.abs(a.sigma - b.sigma)[same]
    assert np.median(diff) < 2e-3
    assert np.quantile(diff, 0.99) < 0.02


# --------------------------------------------------------------------------- interpolation modes


def test_auto_matches_per_sample_integration():
    values = multi_peak(64, seed=3)
    mx, mn, asc, desc = complex_of(values)
    assert len(mx) >= 3
    pts = np.random.default_rng(2).uniform(0, 63, (10000, 2))  # more samples than nodes
    ref = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="all")
    auto = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="auto")
    none = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="none")
    err_auto = np.abs(auto.sigma - ref.sigma)
    err_none = np.abs(none.sigma - ref.sigma)
    assert np.max(err_auto) < 0.05
    assert np.quantile(err_auto, 0.99) < 0.015
    assert np.mean((auto.peak == ref.peak) & (auto.valley == ref.valley)) > 0.99
    # integrating the straddling samples is what makes the difference
    assert np.max(err_none) > np.max(err_auto)
    # a stricter threshold integrates more samples and gets closer still
    strict = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="auto", auto_threshold=0.0)
    assert np.max(np.abs(strict.sigma - ref.sigma)) <= np.max(err_auto)
    for r in (ref, auto, none):
        assert np.allclose(r.sigma, r.d_valley / (r.d_peak + r.d_valley))


def test_auto_with_precomputed_field_is_identical():
    values = multi_peak(40, seed=6)
    mx, mn, asc, desc = complex_of(values)
    pts = np.random.default_rng(3).uniform(0, 39, (3000, 2))  # more samples than nodes
    fld = sigma_field(values, mx, mn, asc, desc)
    a = geodesic_sigma(pts, values, mx, mn, asc, desc)
    b = geodesic_sigma(pts, values, mx, mn, asc, desc, field=fld)
    for name in ("sigma", "peak", "valley", "d_peak", "d_valley"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # node values of the field equal per-sample integration at the nodes
    nodes = np.argwhere(np.ones(values.shape, bool))[::7].astype(float)
    c = geodesic_sigma(nodes, values, mx, mn, asc, desc, per_sample="all")
    ii, jj = nodes.astype(int).T
    np.testing.assert_allclose(c.sigma, fld.sigma[ii, jj], atol=1e-12)
    np.testing.assert_array_equal(c.peak, fld.peak[ii, jj])


def test_auto_with_few_samples_integrates_them_all():
    values = multi_peak(40, seed=6)
    mx, mn, asc, desc = complex_of(values)
    pts = np.random.default_rng(4).uniform(0, 39, (300, 2))
    a = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="auto")
    b = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="all")
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(a.peak, b.peak)


# --------------------------------------------------------------------------- merged basins


def test_streamline_stalling_at_removed_maximum_continues_straight_to_survivor():
    shape = (60, 60)
    big, small = (40.0, 40.0), (16.0, 18.0)
    values = gaussian_mixture(shape, (1.0, 1.0), [big, small], [9.0, 3.0], [1.0, 0.3])
    mx, mn, asc, desc = complex_of(values)
    assert len(mx) == 2
    ib = int(np.argmin(np.linalg.norm(mx - big, axis=1)))
    # simplification: the small peak's basin is merged into the big one
    merged_asc = np.zeros_like(asc)
    merged_max = mx[ib : ib + 1]
    pts = np.array([[14.0, 14.0], [19.0, 15.0], [13.0, 21.0]])
    res = geodesic_sigma(pts, values, merged_max, mn, merged_asc, desc, per_sample="all")
    assert np.all(res.peak == 0)
    # path: up to the removed bump (about), then straight to the survivor
    via = np.linalg.norm(pts - small, axis=1) + np.linalg.norm(np.subtract(small, big))
    np.testing.assert_allclose(res.d_peak, via, atol=1.5)
    assert np.all(res.d_peak >= np.linalg.norm(pts - big, axis=1) - 1e-9)
    assert np.all((res.sigma > 0) & (res.sigma < 1))


# --------------------------------------------------------------------------- linear


def test_linear_sigma_against_brute_force():
    values = multi_peak(32, seed=1)
    spacing = (0.7, 1.9)
    mx, mn, asc, desc = complex_of(values, spacing)
    interior = np.all((mn > 0) & (mn < 31), axis=1)
    assert interior.any() and not interior.all()  # both kinds of valley are exercised
    pts = np.random.default_rng(4).uniform(-2, 34, (300, 2))  # some outside: clipped
    res = linear_sigma(pts, mx, mn, asc, desc, spacing=spacing)
    nodes = np.argwhere(np.ones((32, 32), bool))
    for k, x in enumerate(pts):
        xc = np.clip(x, 0, 31)
        nearest = nodes[np.argmin(np.sum((nodes - xc) ** 2, axis=1))]
        p = asc[tuple(nearest)]
        v = desc[tuple(nearest)]
        dp = np.hypot(*((xc - mx[p]) * spacing))
        if np.any((mn[v] == 0) | (mn[v] == 31)):  # boundary valley: the outside
            dv = min(xc[0] * spacing[0], (31 - xc[0]) * spacing[0], xc[1] * spacing[1], (31 - xc[1]) * spacing[1])
        else:
            dv = np.hypot(*((xc - mn[v]) * spacing))
        assert res.peak[k] == p and res.valley[k] == v
        assert res.d_peak[k] == pytest.approx(dp, rel=1e-12, abs=1e-12)
        assert res.d_valley[k] == pytest.approx(dv, rel=1e-12, abs=1e-12)
        want = dv / (dp + dv) if dp + dv > 0 else 0.5
        assert res.sigma[k] == pytest.approx(want, rel=1e-12, abs=1e-12)
    # explicit labels override the nearest-node ones
    forced = linear_sigma(
        pts, mx, mn, asc, desc, spacing=spacing, peak=np.zeros(300, np.int64), valley=np.zeros(300, np.int64)
    )
    assert np.all(forced.peak == 0) and np.all(forced.valley == 0)


def test_geodesic_is_not_shorter_than_straight_line():
    values = multi_peak(48, seed=8)
    mx, mn, asc, desc = complex_of(values, (1.2, 0.8))
    pts = np.random.default_rng(9).uniform(0, 47, (800, 2))
    geo = geodesic_sigma(pts, values, mx, mn, asc, desc, spacing=(1.2, 0.8), per_sample="all")
    lin = linear_sigma(pts, mx, mn, asc, desc, spacing=(1.2, 0.8), peak=geo.peak, valley=geo.valley)
    # a path is at least as long as the straight line (for a boundary valley:
    # the distance to the grid border, see linear_sigma)
    assert np.all(geo.d_peak >= lin.d_peak - 1e-9)
    assert np.all(geo.d_valley >= lin.d_valley - 1e-9)
    assert np.mean(geo.d_valley > lin.d_valley + 0.5) > 0.2  # and often longer


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    g0=st.integers(8, 28),
    g1=st.integers(8, 28),
    k=st.integers(1, 4),
    dx=st.floats(0.3, 3.0),
    dy=st.floats(0.3, 3.0),
    seed=st.integers(0, 2**31),
    mode=st.sampled_from(["auto", "all", "none"]),
)
def test_random_fields_give_valid_results(g0, g1, k, dx, dy, seed, mode):
    rng = np.random.default_rng(seed)
    ext = np.array([(g0 - 1) * dx, (g1 - 1) * dy])
    values = gaussian_mixture(
        (g0, g1),
        (dx, dy),
        rng.uniform(0, 1, (k, 2)) * ext,
        rng.uniform(0.05, 0.4, k) * ext.min(),
        rng.uniform(0.2, 1, k),
    )
    mx, mn, asc, desc = complex_of(values, (dx, dy))
    pts = rng.uniform(0, 1, (50, 2)) * [g0 - 1, g1 - 1]
    res = geodesic_sigma(pts, values, mx, mn, asc, desc, spacing=(dx, dy), per_sample=mode)
    assert np.all(np.isfinite(res.sigma)) and np.all((res.sigma >= 0) & (res.sigma <= 1))
    assert np.all((res.peak >= 0) & (res.peak < len(mx)))
    assert np.all((res.valley >= 0) & (res.valley < len(mn)))
    assert np.all(res.d_peak >= 0) and np.all(res.d_valley >= 0)
    if mode == "all":
        straight = np.linalg.norm((pts - mx[res.peak]) * (dx, dy), axis=1)
        assert np.all(res.d_peak >= straight - 1e-9)


# --------------------------------------------------------------------------- API hygiene


def test_inputs_not_modified_and_dtypes_accepted():
    values = multi_peak(24, seed=1)
    mx, mn, asc, desc = complex_of(values)
    pts = np.array([[3, 4], [10, 20], [23, 23]], dtype=np.int16)
    copies = [a.copy() for a in (values, mx, mn, asc, desc, pts)]
    res = geodesic_sigma(
        pts,
        values.astype(np.float32),
        mx.astype(np.uint16),
        mn.astype(np.int8),
        asc.astype(np.uint8),
        desc.astype(np.int64),
    )
    ref = geodesic_sigma(pts.astype(float), values.astype(np.float32), mx, mn, asc, desc)
    np.testing.assert_array_equal(res.sigma, ref.sigma)
    for a, b in zip(copies, (values, mx, mn, asc, desc, pts)):
        np.testing.assert_array_equal(a, b)
    assert isinstance(res, SigmaResult) and len(res) == 3
    assert res.sigma.dtype == np.float64 and res.peak.dtype == np.int64
    empty = geodesic_sigma(np.empty((0, 2)), values, mx, mn, asc, desc)
    assert empty.sigma.shape == (0,) and empty.peak.dtype == np.int64
    # samples outside the grid are clipped onto it
    out = geodesic_sigma(np.array([[-5.0, 30.0]]), values, mx, mn, asc, desc, per_sample="all")
    on = geodesic_sigma(np.array([[0.0, 23.0]]), values, mx, mn, asc, desc, per_sample="all")
    np.testing.assert_array_equal(out.sigma, on.sigma)


def _bad_cases():
    values = multi_peak(16, seed=1)
    mx, mn, asc, desc = complex_of(values)
    pts = np.array([[1.0, 2.0]])
    good = dict(coords=pts, values=values, maxima=mx, minima=mn, ascending=asc, descending=desc)
    cases = [
        ("coords", dict(coords=np.zeros((3, 3)))),
        ("coords", dict(coords=np.array([[np.nan, 1.0]]))),
        ("values", dict(values=np.zeros(16))),
        ("values", dict(values=np.zeros((1, 16)))),
        ("values", dict(values=np.where(values > 0.5, np.inf, values))),
        ("maxima", dict(maxima=np.zeros((2, 3), np.int64))),
        ("maxima", dict(maxima=mx.astype(float))),
        ("maxima", dict(maxima=mx + 100)),
        ("minima", dict(minima=np.zeros((0, 2), np.int64))),
        ("ascending", dict(ascending=asc[:-1])),
        ("ascending", dict(ascending=asc + len(mx))),
        ("ascending", dict(ascending=asc.astype(float))),
        ("descending", dict(descending=desc - 1)),
        ("spacing", dict(spacing=(1.0, 0.0))),
        ("spacing", dict(spacing=(1.0, 2.0, 3.0))),
        ("step", dict(step=0.0)),
        ("max_steps", dict(max_steps=0)),
        ("per_sample", dict(per_sample="some")),
        ("field", dict(field="nope")),
        ("auto_threshold", dict(auto_threshold=2.0)),
        ("max_step", dict(max_step=0.1)),
    ]
    return good, cases


@pytest.mark.parametrize("index", range(len(_bad_cases()[1])))
def test_bad_input_raises_value_error_naming_argument(index):
    good, cases = _bad_cases()
    name, change = cases[index]
    kwargs = {**good, **change}
    with pytest.raises(ValueError, match=name):
        geodesic_sigma(**kwargs)


def test_bad_input_other_functions():
    values = multi_peak(16, seed=1)
    mx, mn, asc, desc = complex_of(values)
    with pytest.raises(ValueError, match="descending"):
        sigma_field(values, mx, mn, asc, desc[:, :3])
    with pytest.raises(ValueError, match="coords"):
        linear_sigma(np.zeros(4), mx, mn, asc, desc)
    with pytest.raises(ValueError, match="peak"):
        linear_sigma(np.zeros((2, 2)), mx, mn, asc, desc, peak=np.array([0, 99]))
    with pytest.raises(ValueError, match="direction"):
        trace_streamline(values, (1.0, 1.0), mx, asc, direction="up")
    with pytest.raises(ValueError, match="seed"):
        trace_streamline(values, (1.0, 1.0, 1.0), mx, asc)


# --------------------------------------------------------------------------- with the project's KDE and Morse-Smale complex


def _kde_complex(persistence):
    from napari_volume_puzzle.auto.density import kde_grid
    from napari_volume_puzzle.auto.morse import morse_smale

    rng = np.random.default_rng(11)
    centres = np.array([[0.0, 0.0], [6.0, 1.0], [2.0, 7.0], [8.0, 8.0]])
    pts = np.concatenate(
        [
            c + rng.normal(scale=s, size=(k, 2))
            for c, s, k in zip(centres, (1.0, 0.7, 1.3, 0.5), (2000, 1200, 1500, 400))
        ]
    )
    dens = kde_grid(pts, grid_size=64, bandwidth=0.5)
    msc = morse_smale(dens.values, persistence=persistence)
    return dens, msc, dens.to_grid(pts)


def test_with_project_kde_and_morse_smale_complex():
    dens, msc, coords = _kde_complex(0.05)
    values, spacing = dens.values, dens.spacing
    args = (values, msc.maxima, msc.minima, msc.ascending, msc.descending)
    assert len(msc.maxima) >= 3
    fld = sigma_field(*args, spacing=spacing)
    assert np.all(fld.sigma[msc.maxima[:, 0], msc.maxima[:, 1]] == 1.0)
    # the boundary is morse's outer minimum: sigma 0 all along it
    border = np.concatenate([fld.sigma[0], fld.sigma[-1], fld.sigma[:, 0], fld.sigma[:, -1]])
    assert np.all(border == 0.0)
    ref = geodesic_sigma(coords, *args, spacing=spacing, per_sample="all")
    auto = geodesic_sigma(coords, *args, spacing=spacing, per_sample="auto")
    assert np.all((ref.sigma >= 0) & (ref.sigma <= 1))
    err = np.abs(auto.sigma - ref.sigma)
    assert np.max(err) < 0.05 and np.quantile(err, 0.99) < 0.03
    strict = geodesic_sigma(coords, *args, spacing=spacing, auto_threshold=0.05)
    err = np.abs(strict.sigma - ref.sigma)
    assert np.max(err) < 0.05 and np.quantile(err, 0.99) < 0.01
    # the streamlines end in the basin the discrete complex assigns to the nearest node
    near = np.floor(coords + 0.5).astype(int)
    assert np.mean(ref.peak == msc.ascending[near[:, 0], near[:, 1]]) > 0.97
    # points of a dense cluster sit high: their sigma exceeds that of sparse outskirts
    rho = dens.evaluate(dens.to_embedding(coords))
    assert np.median(ref.sigma[rho > np.quantile(rho, 0.75)]) > np.median(ref.sigma[rho < np.quantile(rho, 0.25)]) + 0.1


def test_with_project_complex_merged_basins():
    dens, msc, coords = _kde_complex(0.3)
    values, spacing = dens.values, dens.spacing
    assert len(msc.all_maxima) > len(msc.maxima)  # simplification removed peaks
    res = geodesic_sigma(
        coords, values, msc.maxima, msc.minima, msc.ascending, msc.descending, spacing=spacing, per_sample="all"
    )
    assert np.all((res.sigma >= 0) & (res.sigma <= 1))
    assert np.all((res.peak >= 0) & (res.peak < len(msc.maxima)))
    # streamlines that stall at a removed maximum are joined straight to the survivor
    removed = [tuple(m) for m in msc.all_maxima if not np.any(np.all(msc.maxima == m, axis=1))]
    at = np.array(removed, float)
    r = geodesic_sigma(
        at, values, msc.maxima, msc.minima, msc.ascending, msc.descending, spacing=spacing, per_sample="all"
    )
    surv = msc.maxima[msc.ascending[at[:, 0].astype(int), at[:, 1].astype(int)]]
    straight = np.hypot(*((at - surv) * spacing).T)
    np.testing.assert_allclose(r.d_peak, straight, rtol=1e-9)
    assert np.all(r.sigma < 1)


def test_import_is_light():
    import subprocess
    import sys

    code = (
        "import sys, napari_volume_puzzle.auto.geodesic as g; "
        "bad = [m for m in ('numba', 'napari', 'vispy', 'PyQt5', 'PyQt6', 'qtpy') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_auto_streamlines_end_in_the_first_cell_auto_interpolates():
    """A sample that "auto" integrates follows its streamline only up to the first cell
    whose corners agree (the cells auto interpolates), then takes the interpolated node
    length there: its d_peak / d_valley equal the polyline of the streamline up to that
    point plus the bilinear node value, and its labels are those corners'."""
    from napari_volume_puzzle.auto.geodesic import _good_cells, trace_streamline

    values = multi_peak(64, seed=3)
    mx, mn, asc, desc = complex_of(values)
    pts = np.random.default_rng(2).uniform(0, 63, (10000, 2))
    auto = geodesic_sigma(pts, values, mx, mn, asc, desc, per_sample="auto")
    fld = sigma_field(values, mx, mn, asc, desc)
    flat = [np.ravel(a) for a in (fld.peak, fld.valley, fld.d_peak, fld.d_valley)]
    good = _good_cells(values.shape, *flat, 0.1)
    cell = np.minimum(pts.astype(int), 62)
    integrated = np.flatnonzero(~good[cell[:, 0], cell[:, 1]])
    assert 100 < integrated.size < pts.shape[0] / 4

    def bilinear(field, q):
        i, j = min(int(q[0]), 62), min(int(q[1]), 62)
        ti, tj = q[0] - i, q[1] - j
        return (1 - ti) * ((1 - tj) * field[i, j] + tj * field[i, j + 1]) + ti * (
            (1 - tj) * field[i + 1, j] + tj * field[i + 1, j + 1]
        )

    ended = 0
    for k in integrated[:: integrated.size // 60]:
        for targets, labels, d_node, lab_node, got, got_lab in (
            (mx, asc, fld.d_peak, fld.peak, auto.d_peak[k], auto.peak[k]),
            (mn, desc, fld.d_valley, fld.valley, auto.d_valley[k], auto.valley[k]),
        ):
            direction = "ascent" if targets is mx else "descent"
            path = trace_streamline(values, pts[k], targets, labels, direction=direction)
            inside = [n for n in range(1, len(path) - 1) if good[min(int(path[n, 0]), 62), min(int(path[n, 1]), 62)]]
            if not inside:
                continue  # reaches its critical point without crossing a good cell
            n = inside[0]
            ended += 1
            chord = float(np.sum(np.hypot(*np.diff(path[: n + 1], axis=0).T)))
            want = chord + bilinear(d_node, path[n])
            assert got == pytest.approx(want, rel=2e-3, abs=2e-3)
            q = np.minimum(path[n].astype(int), 62)
            assert got_lab == lab_node[q[0], q[1]]
    assert ended > 40
