"""Tests of napari_volume_puzzle.auto.projection (PCA / UMAP / t-SNE behind ``project``)."""

from __future__ import annotations

import json
import logging
import subprocess
import sys

import numpy as np
import pytest
from sklearn.datasets import load_digits, make_blobs, make_s_curve
from sklearn.manifold import trustworthiness
from sklearn.model_selection import cross_val_score
from sklearn.neighbors import KNeighborsClassifier

from napari_volume_puzzle.auto import _tsne, _umap
from napari_volume_puzzle.auto.projection import METHODS, clear_cache, project


def _zscore(X):
    return (X - X.mean(axis=0)) / X.std(axis=0)


@pytest.fixture(scope="module")
def blobs():
    """600 points in 10D, 4 well-separated Gaussian clusters, z-scored."""
    X, y = make_blobs(600, 10, centers=4, cluster_std=1.0, center_box=(-10, 10), random_state=3)
    return _zscore(X), y


def _knn_accuracy(Y, y):
    """5-fold cross-validated 5-NN accuracy of the labels in the 2D embedding."""
    return cross_val_score(KNeighborsClassifier(5), Y, y, cv=5).mean()


# ------------------------------------------------------------------------------ shapes etc.


@pytest.mark.parametrize("method", METHODS)
def test_shape_dtype_and_input_untouched(method, blobs):
    X, _ = blobs
    X0 = X.copy()
    Y = project(X[:300], method, cache=False)
    assert Y.shape == (300, 2)
    assert Y.dtype == np.float64
    assert np.isfinite(Y).all()
    assert np.array_equal(X, X0)


@pytest.mark.parametrize("method", METHODS)
def test_deterministic_given_seed(method, blobs):
    X, _ = blobs
    a = project(X[:300], method, seed=5, cache=False)
    b = project(X[:300], method, seed=5, cache=False)
    assert np.array_equal(a, b)


def test_umap_seed_changes_result(blobs):
    X, _ = blobs
    a = project(X[:300], "umap", seed=1, cache=False)
    b = project(X[:300], "umap", seed=2, cache=False)
    assert not np.array_equal(a, b)


def test_integer_input_accepted():
    rng = np.random.default_rng(0)
    Xi = rng.integers(0, 50, size=(100, 4))
    Y = project(Xi, "pca", cache=False)
    assert np.allclose(Y, project(Xi.astype(float), "pca", cache=False))


# ------------------------------------------------------------------------------ cache


def test_cache_hit_returns_equal_independent_copy(blobs):
    X, _ = blobs
    clear_cache()
    a = project(X[:300], "umap", seed=0)
    b = project(X[:300], "umap", seed=0)
    assert np.array_equal(a, b) and a is not b
    a[:] = 1e9  # corrupting the caller's copy must not reach the cache
    c = project(X[:300], "umap", seed=0)
    assert np.array_equal(b, c)
    assert c.flags.writeable


def test_cache_distinguishes_data_and_params(blobs):
    X, _ = blobs
    clear_cache()
    a = project(X[:300], "umap", seed=0, n_epochs=50)
    b = project(X[:300], "umap", seed=0, n_epochs=60)
    assert not np.array_equal(a, b)
    X2 = X[:300].copy()
    X2[0, 0] += 1e-9
    c = project(X2, "umap", seed=0, n_epochs=50)
    assert not np.array_equal(a, c)
    clear_cache()
    d = project(X[:300], "umap", seed=0, n_epochs=50)
    assert np.array_equal(a, d)


def test_cache_is_bounded():
    from napari_volume_puzzle.auto import projection as P

    clear_cache()
    rng = np.random.default_rng(1)
    for _i in range(P.CACHE_SIZE + 3):
        project(rng.standard_normal((20, 3)), "umap", n_epochs=5)
    assert len(P._cache) == P.CACHE_SIZE
    clear_cache()
    assert len(P._cache) == 0


# ------------------------------------------------------------------------------ PCA


def test_pca_matches_svd_reference_up_to_sign():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((500, 6)) @ rng.standard_normal((6, 6))
    Xc = X - X.mean(axis=0)
    U, S, _Vt = np.linalg.svd(Xc, full_matrices=False)
    ref = U[:, :3] * S[:3]
    Y = project(X, "pca", n_components=3, cache=False)
    for c in range(3):
        sign = np.sign(Y[:, c] @ ref[:, c])
        np.testing.assert_allclose(sign * Y[:, c], ref[:, c], rtol=1e-8, atol=1e-8)
    # explained variance ordering
    assert np.all(np.diff(Y.var(axis=0)) <= 0)


def test_pca_subsample_fits_axes_on_subset_and_projects_all():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((4000, 3)) * np.array([5.0, 2.0, 0.5])
    Y = project(X, "pca", subsample=1000, cache=False)
    assert Y.shape == (4000, 2)
    # axes are the coordinate axes up to sign; scores are then +-x0, +-x1 minus a small mean
    for c in range(2):
        corr = abs(np.corrcoef(Y[:, c], X[:, c])[0, 1])
        assert corr > 0.999


# ------------------------------------------------------------------------------ UMAP


def test_umap_quality_on_clusters(blobs):
    X, y = blobs
    Y = project(X, "umap", cache=False)
    assert trustworthiness(X, Y, n_neighbors=10) >= 0.9
    assert _knn_accuracy(Y, y) > 0.95


def test_umap_curve_parameters_fit_target_curve():
    a, b = _umap.curve_ab(0.1, 1.0)
    x = np.linspace(0, 3, 300)
    target = np.where(x < 0.1, 1.0, np.exp(-(x - 0.1)))
    fitted = 1.0 / (1.0 + a * x ** (2 * b))
    assert np.sqrt(np.mean((fitted - target) ** 2)) < 0.05
    assert 1.0 < a < 2.5 and 0.6 < b < 1.2


def test_smooth_knn_calibration_hits_target():
    rng = np.random.default_rng(0)
    dist = np.sort(rng.uniform(0.1, 3.0, size=(50, 15)), axis=1)
    dist[:, 0] = 0.0
    valid = np.ones_like(dist, dtype=bool)
    valid[:, 0] = False
    rho, sigma = _umap.smooth_knn(dist, valid)
    np.testing.assert_allclose(rho, dist[:, 1])
    w = _umap.memberships(dist, valid, rho, sigma)
    np.testing.assert_allclose(w.sum(axis=1), np.log2(15), atol=_umap._SMOOTH_TOL)
    assert np.all(w[:, 0] == 0) and np.allclose(w[:, 1], 1.0)


def test_smooth_knn_rows_without_a_positive_distance_get_the_global_floor():
    dist = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 2.0]])
    valid = np.ones_like(dist, dtype=bool)
    rho, sigma = _umap.smooth_knn(dist, valid)
    assert rho.tolist() == [0.0, 1.0]
    # row 0: every membership is 1 whatever sigma, above log2(3): the bisection shrinks
    # sigma to the floor, taken from the mean distance of all rows (this row has none)
    assert sigma[0] == pytest.approx(_umap._MIN_DIST_SCALE * dist[valid].mean())
    # row 1: two memberships of 1 already exceed log2(3): sigma falls to the row's floor
    assert sigma[1] == pytest.approx(_umap._MIN_DIST_SCALE * 1.0)


def test_fuzzy_graph_is_fuzzy_union():
    rng = np.random.default_rng(4)
    X = rng.standard_normal((80, 3))
    dist, ind = _umap.exact_knn(X, 6)
    G = _umap.fuzzy_graph(dist, ind).toarray()
    # brute-force directed memberships
    n = len(X)
    A = np.zeros((n, n))
    valid = ind != np.arange(n)[:, None]
    rho, sigma = _umap.smooth_knn(dist, valid)
    for i in range(n):
        for j, d in zip(ind[i], dist[i]):
            if j != i:
                A[i, j] = np.exp(-max(d - rho[i], 0.0) / sigma[i])
    np.testing.assert_allclose(G, A + A.T - A * A.T, atol=1e-12)
    np.testing.assert_allclose(G, G.T)


@pytest.mark.parametrize("method", ["umap", "tsne"])
def test_subsample_path_keeps_clusters_separated(method, blobs):
    X, y = blobs
    Xb = np.concatenate([X, X + 0.05 * np.random.default_rng(0).standard_normal(X.shape)])
    yb = np.concatenate([y, y])
    Y = project(Xb, method, subsample=400, cache=False)
    assert Y.shape == (1200, 2) and np.isfinite(Y).all()
    assert _knn_accuracy(Y, yb) > 0.95
    # points placed from the subsample land among their own cluster's fitted points:
    # each cluster's embedded points are closer to their own centroid than to any other
    cents = np.stack([Y[yb == c].mean(axis=0) for c in range(4)])
    nearest = np.argmin(((Y[:, None, :] - cents[None]) ** 2).sum(-1), axis=1)
    assert np.mean(nearest == yb) > 0.95


def test_umap_place_puts_copies_next_to_originals(blobs):
    X, _ = blobs
    Yf = _umap.fit(X[:400], seed=0, n_epochs=100)
    Yn = _umap.place(X[:400], Yf, X[:50] + 1e-6, refine=False)
    spread = np.ptp(Yf, axis=0).max()
    assert np.abs(Yn - Yf[:50]).max() < 0.05 * spread


def test_umap_place_refined_copies_stay_next_to_originals(blobs):
    X, _ = blobs
    Yf = _umap.fit(X[:400], seed=0, n_epochs=100)
    Yn = _umap.place(X[:400], Yf, X[:200] + 1e-6, seed=3)
    spread = np.ptp(Yf, axis=0).max()
    assert np.median(np.abs(Yn - Yf[:200]).max(axis=1)) < 0.05 * spread


def test_umap_place_is_the_same_on_any_thread_count_and_in_either_twin(blobs, monkeypatch):
    """Each placed point has its own random stream: the parallel and serial kernels, and
    any thread count, give the same placement bit for bit."""
    import numba

    import napari_volume_puzzle._numba as N

    X, _ = blobs
    Yf = _umap.fit(X[:300], seed=0, n_epochs=60)
    new = X[300:] + 0.01
    runs = []
    for min_work, threads in ((1 << 62, None), (0, 1), (0, None)):
        monkeypatch.setattr(N, "PARALLEL_MIN_WORK", min_work)
        before = numba.get_num_threads()
        if threads:
            numba.set_num_threads(threads)
        try:
            runs.append(_umap.place(X[:300], Yf, new, seed=1, n_epochs=60))
        finally:
            numba.set_num_threads(before)
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])
    assert not np.array_equal(runs[0], _umap.place(X[:300], Yf, new, seed=2, n_epochs=60))


def test_umap_place_epochs_follow_umap_learn_beyond_ten_thousand_points():
    assert _umap.place_epochs(10_000, 20_000, None) == 66  # a third of the fit's 200
    assert _umap.place_epochs(10_001, 20_000, None) == 30  # umap-learn's transform
    assert _umap.place_epochs(50_000, 1_000, 90) == 30 and _umap.place_epochs(5, 100, 12) == 10


@pytest.mark.parametrize("copies", [20, 120])
def test_duplicate_rows_are_handled(copies):
    rng = np.random.default_rng(5)
    base = rng.standard_normal((4, 4))
    X = np.repeat(base, copies, axis=0)  # every point has copies - 1 exact duplicates
    for method in ("umap", "tsne"):
        kw = {"perplexity": 10, "n_iter": 200} if method == "tsne" else {"n_epochs": 100}
        Y = project(X, method, cache=False, **kw)
        assert np.isfinite(Y).all()
        # copies of one point stay together, apart from the other groups
        groups = np.repeat(np.arange(4), copies)
        assert _knn_accuracy(Y, groups) > 0.95


# ------------------------------------------------------------------------------ t-SNE


def test_tsne_quality_on_clusters(blobs):
    X, y = blobs
    Y = project(X, "tsne", cache=False)
    assert trustworthiness(X, Y, n_neighbors=10) >= 0.9
    assert _knn_accuracy(Y, y) > 0.95


def test_tsne_conditional_p_reaches_perplexity():
    rng = np.random.default_rng(0)
    dist = np.sort(rng.uniform(0.0, 4.0, size=(40, 90)), axis=1)
    P = _tsne.conditional_p(dist, 30.0)
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    H = -(P * np.log(np.where(P > 0, P, 1.0))).sum(axis=1)
    np.testing.assert_allclose(np.exp(H), 30.0, rtol=1e-4)


@pytest.mark.parametrize("spacing,tol", [(0.5, 0.12), (0.25, 0.04)])
def test_tsne_grid_repulsion_matches_brute_force(spacing, tol):
    rng = np.random.default_rng(1)
    C = rng.uniform(-20, 20, (6, 2))
    Y = C[rng.integers(0, 6, 800)] + 2.0 * rng.standard_normal((800, 2))
    d = Y[:, None, :] - Y[None, :, :]
    w = 1.0 / (1.0 + (d**2).sum(-1))
    np.fill_diagonal(w, 0.0)
    Z_ref = w.sum()
    rep_ref = ((w**2)[..., None] * d).sum(axis=1)
    rep, Z = _tsne.repulsion(Y, spacing=spacing, max_cells=1000)
    assert abs(Z - Z_ref) / Z_ref < tol / 4
    assert np.linalg.norm(rep - rep_ref) / np.linalg.norm(rep_ref) < tol


def test_tsne_joint_p_symmetric_normalised(blobs):
    X, _ = blobs
    P = _tsne.joint_p(X[:200], 10.0, None)
    np.testing.assert_allclose(P.sum(), 1.0)
    assert abs(P - P.T).max() < 1e-15
    assert P.diagonal().max() == 0


# ------------------------------------------------------------------------------ umap-learn


def _trust_datasets():
    """Three small data sets (<= 2000 rows each), z-scored: clusters, a manifold, real digits."""
    Xb, _ = make_blobs(1000, 10, centers=6, cluster_std=2.0, random_state=0)
    S, _ = make_s_curve(1000, noise=0.05, random_state=0)
    rng = np.random.default_rng(0)
    Xs = S @ rng.standard_normal((3, 10)) + 0.05 * rng.standard_normal((1000, 10))
    Xd = load_digits().data  # 1797 x 64 handwritten digits, shipped with scikit-learn
    Xd = Xd[:, Xd.std(axis=0) > 0]  # a few border pixels are always 0
    return {"blobs": _zscore(Xb), "s-curve": _zscore(Xs), "digits": _zscore(Xd)}


def test_umap_learn_method_uses_umap_learn_with_our_parameter_names():
    """``method="umap-learn"`` is umap-learn's UMAP, called with the mapped parameters."""
    import umap

    X = _zscore(make_blobs(200, 5, centers=3, random_state=1)[0])
    kw = dict(n_neighbors=10, min_dist=0.3, n_epochs=50, learning_rate=0.5, repulsion_strength=2.0)
    ours_api = project(X, "umap-learn", seed=3, cache=False, **kw)
    extra = {"compatibility_layout": True} if "compatibility_layout" in umap.UMAP().get_params() else {}
    direct = umap.UMAP(random_state=3, transform_seed=3, n_jobs=1, init="spectral", **kw, **extra).fit_transform(X)
    assert np.array_equal(ours_api, np.asarray(direct, dtype=np.float64))
    with pytest.raises(ValueError, match="refine"):
        project(X, "umap-learn", refine=False)


def test_umap_learn_subsample_places_the_rest_with_transform():
    X = _zscore(make_blobs(400, 6, centers=4, cluster_std=0.5, random_state=2)[0])
    y = make_blobs(400, 6, centers=4, cluster_std=0.5, random_state=2)[1]
    Y = project(X, "umap-learn", subsample=200, n_epochs=100, cache=False)
    assert Y.shape == (400, 2) and np.isfinite(Y).all()
    assert _knn_accuracy(Y, y) > 0.95  # placed points land in their cluster


@pytest.mark.slow
def test_our_umap_is_as_trustworthy_as_umap_learn():
    """Our UMAP's trustworthiness (k=10) is at least umap-learn's minus 0.01 on three data sets.

    Cost: under a minute on two cores once umap-learn is compiled; the first umap-learn
    fit in a process compiles its uncached numba functions, and the very first import of
    umap on a new machine (empty numba cache) can take ~80 s more.
    """
    scores = {}
    for name, X in _trust_datasets().items():
        ours = trustworthiness(X, project(X, "umap", seed=0, cache=False), n_neighbors=10)
        ref = trustworthiness(X, project(X, "umap-learn", seed=0, cache=False), n_neighbors=10)
        scores[name] = (ours, ref)
    for name, (ours, ref) in scores.items():
        assert ours >= ref - 0.01, f"{name}: ours {ours:.4f} < umap-learn {ref:.4f} - 0.01 ({scores})"
    # the comparison means something: both embeddings are good ones
    assert min(r for _, r in scores.values()) > 0.85


# ------------------------------------------------------------------------------ imports


def test_import_is_lazy():
    code = (
        "import sys, json\n"
        "import napari_volume_puzzle.auto.projection\n"
        "heavy = ['umap', 'sklearn.manifold', 'sklearn', 'openTSNE', 'pynndescent', 'numba',\n"
        "         'napari', 'vispy', 'qtpy', 'scipy.sparse']\n"
        "print(json.dumps([m for m in heavy if m in sys.modules]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_umap_path_does_not_import_umap_learn(blobs):
    X, _ = blobs
    code = (
        "import sys, json, numpy as np\n"
        "from napari_volume_puzzle.auto.projection import project\n"
        f"X = np.array({X[:60].tolist()!r})\n"
        "project(X, 'umap', n_epochs=20)\n"
        "project(X, 'tsne', perplexity=5, n_iter=20)\n"
        "print(json.dumps([m for m in ('umap', 'openTSNE', 'pynndescent', 'sklearn')\n"
        "                  if m in sys.modules]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


# ------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "args,kwargs,match",
    [
        ((np.zeros((50, 3)), "lda"), {}, "method"),
        ((np.zeros((50, 3)), 3), {}, "method"),
        ((np.zeros(50), "pca"), {}, "2D"),
        ((np.zeros((5, 4, 3)), "pca"), {}, "2D"),
        ((np.zeros((50, 1)), "pca"), {}, "attributes"),
        ((np.array([[1.0, np.nan]] * 20), "pca"), {}, "non-finite"),
        ((np.array([[1.0, np.inf]] * 20), "umap"), {}, "non-finite"),
        ((np.array([["a", "b"]] * 20), "pca"), {}, "numeric"),
        ((np.zeros((50, 3), dtype=complex), "pca"), {}, "numeric"),
        ((np.ones((2, 3)), "pca"), {}, "rows"),
        ((np.ones((2, 3)), "umap"), {}, "rows"),
        ((np.ones((15, 3)), "umap"), {"n_neighbors": 15}, r"n_neighbors=15 needs at least 16; pass n_neighbors <= 14"),
        ((np.ones((60, 3)), "tsne"), {"perplexity": 30}, r"perplexity=30 needs at least 92.*perplexity <= 19\.3"),
        ((np.ones((50, 3)), "umap"), {"n_components": 3}, "n_components"),
        ((np.ones((50, 3)), "tsne"), {"n_components": 1}, "n_components"),
        ((np.ones((50, 3)), "pca"), {"n_components": 4}, "n_components"),
        ((np.ones((50, 3)), "pca"), {"seed": -1}, "seed"),
        ((np.ones((50, 3)), "pca"), {"seed": 1.5}, "seed"),
        ((np.ones((50, 3)), "umap"), {"subsample": 10}, "subsample"),
        ((np.ones((50, 3)), "umap"), {"subsample": 20.0}, "subsample"),
        ((np.ones((50, 3)), "umap"), {"n_neighbors": 1}, "n_neighbors"),
        ((np.ones((50, 3)), "umap"), {"min_dist": -1.0}, "min_dist"),
        ((np.ones((50, 3)), "umap"), {"init": "magic"}, "init"),
        ((np.ones((50, 3)), "umap"), {"perplexity": 5}, "perplexity"),
        ((np.ones((50, 3)), "tsne"), {"n_neighbors": 5}, "n_neighbors"),
        ((np.ones((100, 3)), "tsne"), {"perplexity": 0.5}, "perplexity"),
        ((np.ones((100, 3)), "tsne"), {"learning_rate": -3}, "learning_rate"),
        ((np.ones((50, 3)), "pca"), {"n_jobs": 0}, "n_jobs"),
    ],
)
def test_bad_input_raises_value_error_naming_argument(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        project(*args, **kwargs)


@pytest.mark.parametrize("method", ["umap", "tsne"])
@pytest.mark.parametrize("n", [10, 54, 87])
def test_default_neighbourhood_adapts_to_small_tables(method, n, caplog):
    """Every method runs on 10 rows and up: the real 54-cell and 87-segment tables failed
    t-SNE's fixed perplexity 30 ("needs at least 92 rows")."""
    rng = np.random.default_rng(n)
    X = np.vstack([rng.normal(0, 1, (n // 2, 4)), rng.normal(6, 1, (n - n // 2, 4))])
    with caplog.at_level(logging.INFO, logger="napari_volume_puzzle.auto.projection"):
        Y = project(X, method, seed=0, cache=False)
    assert Y.shape == (n, 2) and np.isfinite(Y).all()
    lowered = [r.getMessage() for r in caplog.records if "lowered" in r.getMessage()]
    limit = {"umap": n - 1 < 15, "tsne": n / 6 < 30}[method]
    assert bool(lowered) == limit
    # the two clusters stay apart: every point's nearest neighbour is in its own cluster
    d = np.linalg.norm(Y[:, None] - Y[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    truth = np.arange(n) >= n // 2
    assert (truth[d.argmin(1)] == truth).mean() > 0.9


def test_default_subsample_threshold_applies(blobs, monkeypatch):
    from napari_volume_puzzle.auto import projection as P

    X, _ = blobs
    explicit = project(X, "umap", subsample=300, n_epochs=50, cache=False)
    full = project(X, "umap", subsample=len(X), n_epochs=50, cache=False)
    monkeypatch.setitem(P.SUBSAMPLE_DEFAULTS, "umap", 300)
    auto = project(X, "umap", n_epochs=50, cache=False)
    assert np.array_equal(auto, explicit)
    assert not np.array_equal(auto, full)


def test_huge_finite_values_are_not_mistaken_for_non_finite():
    from napari_volume_puzzle.auto.projection import _as_matrix

    X = np.array([[1e308, 1.0], [1e308, 2.0], [1e308, 3.5], [-1e308, 0.0]])
    with np.errstate(over="ignore"):
        assert not np.isfinite(X.sum())  # the quick check overflows ...
    assert np.array_equal(_as_matrix(X), X)  # ... and the exact check clears it


@pytest.mark.parametrize("method", ["umap", "tsne"])
def test_thread_count_does_not_change_result(method, blobs):
    X, _ = blobs
    kw = {"n_epochs": 60} if method == "umap" else {"n_iter": 120}
    a = project(X[:300], method, n_jobs=None, cache=False, **kw)
    b = project(X[:300], method, n_jobs=2, cache=False, **kw)
    assert np.array_equal(a, b)
