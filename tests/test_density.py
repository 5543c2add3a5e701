"""Tests of the binned FFT Gaussian KDE against exact kernel sums and scipy."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator
from scipy.stats import gaussian_kde

from napari_volume_puzzle.auto import density as D
from napari_volume_puzzle.auto.density import DensityGrid, kde_grid, select_bandwidth

DATA = Path(__file__).resolve().parent / "data"  # vendored real volumes (see data/README.md)


def exact_kde(points, h, x, y, weights=None):
    """Exact weighted Gaussian sum with diagonal bandwidth ``h`` at nodes (x[i], y[j])."""
    w = np.ones(len(points)) if weights is None else np.asarray(weights, float)
    kx = np.exp(-0.5 * ((x[:, None] - points[None, :, 0]) / h[0]) ** 2)
    ky = np.exp(-0.5 * ((y[:, None] - points[None, :, 1]) / h[1]) ** 2)
    return (kx * w) @ ky.T / (2 * np.pi * h[0] * h[1] * w.sum())


def mixture(n, seed=0):
    rng = np.random.default_rng(seed)
    k = n // 3
    return np.concatenate(
        [
            rng.normal((0, 0), (1.0, 0.6), (k, 2)),
            rng.normal((5, 2), (0.5, 2.0), (k, 2)),
            rng.normal((-2, 6), (0.3, 0.3), (n - 2 * k, 2)),
        ]
    )


def assert_close_where_dense(values, ref, rtol=0.01):
    mask = ref > 1e-3 * ref.max()
    rel = np.abs(values - ref)[mask] / ref[mask]
    assert rel.max() < rtol, f"max relative error {rel.max():.4g}"


@pytest.mark.parametrize("n", [40, 600, 6000])
@pytest.mark.parametrize("bandwidth", ["scott", "silverman", "botev", 0.4, (0.25, 1.2)])
@pytest.mark.parametrize("weighted", [False, True])
def test_matches_exact_gaussian_sum(n, bandwidth, weighted):
    p = mixture(n, seed=n)
    w = np.random.default_rng(1).uniform(0.1, 3.0, n) if weighted else None
    grid = kde_grid(p, 128, bandwidth, weights=w)
    ref = exact_kde(p, grid.bandwidth, grid.x, grid.y, w)
    assert_close_where_dense(grid.values, ref)


def test_matches_scipy_gaussian_kde_with_diagonal_bandwidth():
    p = mixture(900, seed=3)
    w = np.random.default_rng(2).uniform(0.5, 2.0, len(p))
    h = np.array([0.3, 0.7])
    grid = kde_grid(p, 96, h, weights=w)
    kde = gaussian_kde(p.T, weights=w)
    # force the kernel covariance to diag(h**2): scipy scales its cached data covariance
    kde._data_covariance = np.diag(h**2)
    kde._data_cho_cov = np.diag(h)
    kde.set_bandwidth(1.0)
    assert np.allclose(kde.covariance, np.diag(h**2))
    gx, gy = np.meshgrid(grid.x, grid.y, indexing="ij")
    ref = kde(np.vstack([gx.ravel(), gy.ravel()])).reshape(grid.values.shape)
    assert_close_where_dense(grid.values, ref)


def test_kernel_wider_than_grid_has_no_wraparound():
    p = np.array([[0.0, 0.0], [1.0, 0.2], [0.3, 1.0]])
    h = (5.0, 4.0)  # far wider than the data; margin 0.2 h => kernel >> grid
    grid = kde_grid(p, 64, h, margin=0.2)
    ref = exact_kde(p, grid.bandwidth, grid.x, grid.y)
    assert_close_where_dense(grid.values, ref / (ref.sum() * np.prod(grid.spacing)), 1e-3)


def test_small_bandwidth_large_grid_and_margin_zero():
    p = mixture(300, seed=5)
    grid = kde_grid(p, 400, 0.2, margin=0.0)
    assert grid.x[0] == pytest.approx(p[:, 0].min()) and grid.x[-1] == pytest.approx(p[:, 0].max())
    assert grid.y[0] == pytest.approx(p[:, 1].min()) and grid.y[-1] == pytest.approx(p[:, 1].max())
    ref = exact_kde(p, grid.bandwidth, grid.x, grid.y)
    # no margin: mass is lost off the grid, so compare shapes after normalisation
    ref = ref / (ref.sum() * np.prod(grid.spacing))
    assert_close_where_dense(grid.values, ref)


def test_grid_geometry_normalisation_and_axis_order():
    p = np.array([[0.0, 0.0], [4.0, 1.0], [4.0, 1.0], [4.0, 1.0]])
    h = np.array([0.5, 0.25])
    g = kde_grid(p, 64, h, margin=3.0)
    assert g.values.shape == (64, 64) and g.values.dtype == np.float64
    assert g.extent == pytest.approx((-1.5, 5.5, -0.75, 1.75))
    assert np.allclose(np.diff(g.x), g.spacing[0]) and np.allclose(np.diff(g.y), g.spacing[1])
    assert g.values.sum() * g.spacing[0] * g.spacing[1] == pytest.approx(1.0, abs=1e-12)
    assert (g.values >= 0).all()
    i, j = np.unravel_index(np.argmax(g.values), g.values.shape)
    assert abs(g.x[i] - 4.0) <= g.spacing[0] and abs(g.y[j] - 1.0) <= g.spacing[1]
    assert np.array_equal(g.bandwidth, h)


def test_coordinate_maps_round_trip():
    g = kde_grid(mixture(200), 50)
    nodes = np.column_stack([g.x[[0, 7, 49]], g.y[[0, 30, 49]]])
    assert np.allclose(g.to_grid(nodes), [[0, 0], [7, 30], [49, 49]])
    c = np.random.default_rng(0).uniform(-3, 52, (40, 2))
    assert np.allclose(g.to_grid(g.to_embedding(c)), c)


def test_evaluate_is_bilinear_and_zero_outside():
    g = kde_grid(mixture(500), 40)
    interp = RegularGridInterpolator((g.x, g.y), g.values, method="linear")
    rng = np.random.default_rng(4)
    q = np.column_stack([rng.uniform(g.x[0], g.x[-1], 200), rng.uniform(g.y[0], g.y[-1], 200)])
    assert np.allclose(g.evaluate(q), interp(q), rtol=1e-12, atol=1e-15)
    nodes = np.column_stack([g.x[[3, 39]], g.y[[5, 0]]])
    assert np.allclose(g.evaluate(nodes), g.values[[3, 39], [5, 0]])
    outside = np.array([[g.x[0] - 1, g.y[5]], [g.x[4], g.y[-1] + 0.1]])
    assert np.array_equal(g.evaluate(outside), [0.0, 0.0])


def test_integer_weights_equal_repeated_points():
    p = mixture(120, seed=7)
    w = np.random.default_rng(3).integers(1, 4, len(p))
    a = kde_grid(p, 64, (0.5, 0.5), weights=w)
    b = kde_grid(np.repeat(p, w, axis=0), 64, (0.5, 0.5))
    assert np.allclose(a.x, b.x) and np.allclose(a.y, b.y)
    assert np.allclose(a.values, b.values, rtol=1e-9, atol=1e-14 * a.values.max())


def test_scott_and_silverman_rules_against_scipy_factors():
    p = mixture(3000, seed=11)
    kde = gaussian_kde(p.T)
    std = np.sqrt(np.diag(kde.covariance)) / kde.factor  # data standard deviations
    assert np.allclose(select_bandwidth(p, "scott"), std * kde.scotts_factor())
    # Silverman's 2D factor equals Scott's; the spread is min(std, IQR / 1.349)
    assert kde.silverman_factor() == pytest.approx(kde.scotts_factor())
    iqr = np.subtract(*np.percentile(p, [75, 25], axis=0)) / 1.349
    assert np.allclose(select_bandwidth(p, "Silverman"), np.minimum(std, iqr) * kde.silverman_factor())
    w = np.random.default_rng(0).uniform(0.2, 5.0, len(p))
    kw = gaussian_kde(p.T, weights=w)
    stdw = np.sqrt(np.diag(kw.covariance)) / kw.factor
    assert np.allclose(select_bandwidth(p, "scott", weights=w), stdw * kw.neff ** (-1 / 6))


def test_explicit_bandwidths():
    p = mixture(50)
    assert np.array_equal(select_bandwidth(p, 0.3), [0.3, 0.3])
    assert np.array_equal(select_bandwidth(p, (0.1, 2)), [0.1, 2.0])
    assert np.array_equal(select_bandwidth(p, np.float32(0.5)), [0.5, 0.5])


def test_botev_matches_amise_optimum_of_a_normal():
    # for N(0, s^2 I) the AMISE-optimal isotropic bandwidth is s * N**(-1/6)
    n = 20000
    p = np.random.default_rng(8).normal(0, 2.0, (n, 2))
    h = select_bandwidth(p, "botev")
    assert np.allclose(h, 2.0 * n ** (-1 / 6), rtol=0.1)


def test_botev_matches_amise_optimum_of_separated_clusters():
    # 4 equal, well separated unit Gaussians: int (Lap f)^2 = 4 * (1/4)^2 / (2 pi)
    # -> h* = (N / 4) ** (-1/6); Scott's rule oversmooths by a factor ~3 here
    n = 20000
    rng = np.random.default_rng(9)
    centres = np.array([[0, 0], [10, 0], [0, 10], [10, 10]])
    p = centres[rng.integers(0, 4, n)] + rng.normal(0, 1.0, (n, 2))
    h_opt = (n / 4) ** (-1 / 6)
    h = select_bandwidth(p, "botev")
    assert np.allclose(h, h_opt, rtol=0.1)
    assert (select_bandwidth(p, "scott") > 2.5 * h).all()


def test_botev_fallback_warns_and_uses_scott(monkeypatch, caplog):
    p = mixture(300)
    monkeypatch.setattr(D, "_botev", lambda *args: None)
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle.auto.density"):
        h = select_bandwidth(p, "botev")
    assert np.array_equal(h, select_bandwidth(p, "scott"))
    assert any("falling back" in r.getMessage() for r in caplog.records)


def test_identical_points_with_explicit_bandwidth_is_one_gaussian():
    p = np.full((10, 2), 3.0)
    g = kde_grid(p, 33, (1.0, 2.0), margin=4.0)
    gx, gy = np.meshgrid(g.x - 3.0, g.y - 3.0, indexing="ij")
    ref = np.exp(-0.5 * (gx**2 + (gy / 2.0) ** 2))
    ref /= ref.sum() * np.prod(g.spacing)
    assert np.allclose(g.values, ref, rtol=1e-6, atol=1e-12 * ref.max())


def test_inputs_are_not_modified_and_integer_points_work():
    p = np.array([[0, 0], [3, 1], [1, 4], [2, 2]], dtype=np.int64)
    p0 = p.copy()
    w = np.array([1.0, 2.0, 1.0, 1.0])
    w0 = w.copy()
    g = kde_grid(p, 32, "scott", weights=w)
    assert np.array_equal(p, p0) and np.array_equal(w, w0)
    assert np.isfinite(g.values).all()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(points=np.zeros((1, 2))), "points"),
        (dict(points=np.zeros((5, 3))), "points"),
        (dict(points=np.zeros(10)), "points"),
        (dict(points=np.array([[0.0, 1.0], [np.nan, 2.0], [1.0, 1.0]])), "points"),
        (dict(points=np.array([[0.0, 1.0], [np.inf, 2.0]])), "points"),
        (dict(points=np.array([["a", "b"], ["c", "d"]])), "points"),
        (dict(grid_size=15), "grid_size"),
        (dict(grid_size=2049), "grid_size"),
        (dict(grid_size=64.0), "grid_size"),
        (dict(bandwidth=0.0), "bandwidth"),
        (dict(bandwidth=-1.0), "bandwidth"),
        (dict(bandwidth=(0.1, -0.1)), "bandwidth"),
        (dict(bandwidth=(0.1, 0.2, 0.3)), "bandwidth"),
        (dict(bandwidth="nope"), "bandwidth"),
        (dict(bandwidth=np.nan), "bandwidth"),
        (dict(margin=-1.0), "margin"),
        (dict(margin=np.inf), "margin"),
        (dict(weights=np.ones(3)), "weights"),
        (dict(weights=-np.ones(20)), "weights"),
        (dict(weights=np.zeros(20)), "weights"),
        (dict(weights=np.full(20, np.nan)), "weights"),
    ],
)
def test_bad_input_raises_value_error_naming_argument(kwargs, match):
    args = dict(points=mixture(20))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        kde_grid(**args)


@pytest.mark.parametrize("rule", ["scott", "silverman", "botev"])
def test_degenerate_data_raises_clear_error(rule):
    same = np.full((10, 2), 1.5)
    flat = np.column_stack([np.arange(10.0), np.zeros(10)])
    for p in (same, flat):
        with pytest.raises(ValueError, match="zero spread"):
            kde_grid(p, 32, rule)
    with pytest.raises(ValueError, match="margin"):
        kde_grid(same, 32, 0.5, margin=0.0)


def test_density_grid_is_frozen():
    g = kde_grid(mixture(30), 16)
    assert isinstance(g, DensityGrid)
    with pytest.raises(AttributeError):
        g.values = None  # type: ignore[misc]


@pytest.mark.parametrize("name", ["plantseg_1135_mini.npz", "gala_fibsem_train.npz"])
def test_real_segment_attributes(name):
    """Per-segment (log size, mean intensity) of real label volumes: exact agreement."""
    with np.load(DATA / name) as f:
        labels, image = f["labels"].ravel(), f["image"].ravel().astype(float)
    ids, inv = np.unique(labels, return_inverse=True)
    size = np.bincount(inv)
    mean = np.bincount(inv, weights=image) / size
    keep = ids != 0
    p = np.column_stack([np.log(size[keep]), mean[keep]])
    for bw in ("scott", "botev"):
        grid = kde_grid(p, 128, bw, weights=size[keep])
        ref = exact_kde(p, grid.bandwidth, grid.x, grid.y, size[keep])
        assert_close_where_dense(grid.values, ref)


def test_kernel_narrower_than_a_cell_warns(caplog):
    p = mixture(200)
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle.auto.density"):
        g = kde_grid(p, 32, 0.01)
    assert any("narrower than a grid cell" in r.getMessage() for r in caplog.records)
    assert g.values.sum() * np.prod(g.spacing) == pytest.approx(1.0)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle.auto.density"):
        kde_grid(p, 32, "scott")
    assert not caplog.records


def test_narrow_kernel_warning_names_what_changes_the_result(caplog):
    """Far outliers stretch the grid: the advice is the preparation or the bandwidth, not
    grid_size (on a real EM table, grid_size 1024 still gave one peak); a plainly small
    explicit bandwidth gets the plain advice."""
    rng = np.random.default_rng(3)
    bulk = rng.normal(size=(2000, 2))
    far = rng.normal(size=(5, 2)) * 1e3
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle.auto.density"):
        kde_grid(np.vstack([bulk, far]), 64, 0.05)
    (msg,) = [r.getMessage() for r in caplog.records]
    assert "grid_size does not change the peaks" in msg and "transform='auto'" in msg
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle.auto.density"):
        kde_grid(bulk, 64, 0.01)
    (msg,) = [r.getMessage() for r in caplog.records]
    assert "pass a larger bandwidth" in msg and "transform" not in msg


def test_botev_fallback_on_tiny_sample(caplog):
    # 10 points carry too little information: no fixed point in (0, 0.1]
    p = np.random.default_rng(0).normal(size=(10, 2))
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle.auto.density"):
        h = select_bandwidth(p, "botev")
    assert any("falling back" in r.getMessage() for r in caplog.records)
    assert np.array_equal(h, select_bandwidth(p, "scott"))
