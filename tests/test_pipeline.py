"""The automatic transfer function end to end: it solves the puzzle, edits are cheap, results persist."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import napari_volume_puzzle as vp
from napari_volume_puzzle.auto import pipeline
from napari_volume_puzzle.auto.pipeline import AutoResult, load_result
from napari_volume_puzzle.data.synthetic import best_peak_f1


def _truth_for(puzzle, segment_ids):
    ids = puzzle.features["label"].to_numpy().astype(np.uint64)
    lookup = dict(zip(ids.tolist(), np.asarray(puzzle.truth).tolist()))
    return np.array([lookup[int(i)] for i in segment_ids])


@pytest.fixture(scope="module")
def puzzle():
    return vp.make_sphere_puzzle(grid=12, shape=72, word="VP", seed=3)


@pytest.fixture(scope="module")
def pca_result(puzzle):
    return vp.auto_transfer_function(puzzle.features, method="pca", seed=0)


def test_best_peak_f1_against_brute_force():
    rng = np.random.default_rng(0)
    peak = rng.integers(-1, 4, 300)
    truth = rng.integers(0, 2, 300)
    best = 0.0
    for p in range(4):
        pred = peak == p
        tp = np.sum(pred & (truth == 1))
        f1 = 2 * tp / (pred.sum() + (truth == 1).sum())
        best = max(best, f1)
    assert best_peak_f1(peak, truth)[0] == pytest.approx(best)


def test_pca_solves_the_puzzle_with_defaults(puzzle, pca_result):
    truth = _truth_for(puzzle, pca_result.segment_ids)
    f1, p = best_peak_f1(pca_result.peak, truth)
    assert f1 > 0.95
    # the word's peak is coloured, and its segments are the most opaque ones near the peak
    word = pca_result.peak == p
    assert np.median(pca_result.sigma[word]) > 0.5


@pytest.mark.slow
@pytest.mark.parametrize("method", ["umap", "tsne"])
def test_nonlinear_projections_solve_the_puzzle(puzzle, method):
    res = vp.auto_transfer_function(puzzle.features, method=method, seed=0)
    f1, _ = best_peak_f1(res.peak, _truth_for(puzzle, res.segment_ids))
    assert f1 > 0.9


def test_result_fields_are_consistent(pca_result):
    r = pca_result
    n = len(r.segment_ids)
    assert r.segment_ids.dtype == np.uint64 and n == len(r.used)
    assert r.embedding.shape == (n, 2) and r.rgba.shape == (n, 4) and r.rgba.dtype == np.float32
    assert r.density.values.shape == (128, 128)
    assert np.all((r.sigma >= 0) & (r.sigma <= 1))
    assert r.complex.ascending.shape == (128, 128)
    assert np.all((r.peak >= 0) & (r.peak < r.n_peaks))
    # the peak a segment reaches is the basin its grid position lies in (up to separatrix cells)
    g = np.rint(r.density.to_grid(r.embedding)).astype(int)
    basin = r.complex.ascending[g[:, 0], g[:, 1]]
    assert np.mean(basin == r.peak) > 0.97
    np.testing.assert_allclose(r.rgba, r.transfer.evaluate(r.sigma, r.peak))


def test_recolor_recomputes_nothing_else(pca_result, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("recolor must not recompute")

    for mod, name in [
        ("density", "kde_grid"),
        ("morse", "morse_smale"),
        ("geodesic", "geodesic_sigma"),
        ("projection", "project"),
    ]:
        monkeypatch.setattr(f"napari_volume_puzzle.auto.{mod}.{name}", boom)
    r2 = pca_result.recolor(pca_result.transfer.with_peak(0, color="#00ff00", opacity=0.5))
    assert r2.embedding is pca_result.embedding and r2.density is pca_result.density
    assert r2.complex is pca_result.complex and r2.sigma is pca_result.sigma
    on0 = pca_result.peak == 0
    np.testing.assert_allclose(r2.rgba[on0, 3], 0.5 * pca_result.rgba[on0, 3], atol=1e-6)
    np.testing.assert_array_equal(r2.rgba[~on0], pca_result.rgba[~on0])
    r3 = pca_result.recolor(sigma_opacity=[(0, 1), (1, 1)])
    assert np.all(r3.rgba[:, 3] == r3.transfer.peak_opacity[r3.peak])


def test_recompute_reuses_the_projection(pca_result, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("recompute must not project again")

    monkeypatch.setattr("napari_volume_puzzle.auto.projection.project", boom)
    r_p = pca_result.recompute(persistence=0.2)
    assert r_p.embedding is pca_result.embedding
    assert r_p.density is pca_result.density  # persistence: density reused
    assert r_p.n_peaks <= pca_result.n_peaks
    r_b = pca_result.recompute(bandwidth=0.5 * float(pca_result.density.bandwidth[0]))
    assert r_b.density is not pca_result.density
    np.testing.assert_allclose(r_b.density.bandwidth, 0.5 * pca_result.density.bandwidth[0])
    r_l = pca_result.recompute(interpolation="linear")
    assert r_l.params.interpolation == "linear" and np.all((r_l.sigma >= 0) & (r_l.sigma <= 1))


def test_save_and_load_exactly(pca_result, tmp_path):
    path = tmp_path / "res.json"
    pca_result.save(path)
    back = load_result(path)
    assert isinstance(back, AutoResult)
    for name in ("segment_ids", "used", "embedding", "peak", "valley", "sigma", "d_peak", "d_valley", "rgba"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pca_result, name), err_msg=name)
    np.testing.assert_array_equal(back.density.values, pca_result.density.values)
    np.testing.assert_array_equal(back.complex.ascending, pca_result.complex.ascending)
    np.testing.assert_array_equal(back.complex.maxima_persistence, pca_result.complex.maxima_persistence)
    assert back.transfer == pca_result.transfer and back.params == pca_result.params
    # a loaded result can be edited and recomputed like a fresh one
    assert back.recompute(persistence=0.1).n_peaks >= 1


def test_nan_rows_render_transparent(puzzle):
    f = puzzle.features.copy()
    f.loc[f.index[:5], "attr_0"] = np.nan
    with pytest.warns(UserWarning, match="missing or non-finite"):
        res = vp.auto_transfer_function(f, method="pca")
    ids = f["label"].to_numpy().astype(np.uint64)[:5]
    rows = np.searchsorted(res.segment_ids, ids)
    assert np.all(res.segment_ids[rows] == ids)
    assert np.all(res.rgba[rows] == 0) and np.all(res.peak[rows] == -1) and not res.used[rows].any()
    np.testing.assert_array_equal(puzzle.features["attr_0"].isna().sum(), 0)  # caller's frame untouched


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"method": "mds"}, "method"),
        ({"grid_size": 8}, "grid_size"),
        ({"grid_size": 4096}, "grid_size"),
        ({"bandwidth": 0.0}, "bandwidth"),
        ({"bandwidth": -1.0}, "bandwidth"),
        ({"bandwidth": "wide"}, "bandwidth"),
        ({"persistence": 1.5}, "persistence"),
        ({"persistence": -0.1}, "persistence"),
        ({"interpolation": "cubic"}, "interpolation"),
    ],
)
def test_bad_arguments_fail_before_any_work(puzzle, kwargs, name, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("nothing may be computed for bad arguments")

    monkeypatch.setattr("napari_volume_puzzle.auto.projection.project", boom)
    with pytest.raises(ValueError, match=name):
        vp.auto_transfer_function(puzzle.features, **kwargs)


def test_too_few_or_constant_segments_are_clear_errors():
    tiny = pd.DataFrame({"label": [1, 2], "a": [0.0, 1.0], "b": [1.0, 0.0]})
    with pytest.raises(ValueError):
        vp.auto_transfer_function(tiny, method="pca")
    const = pd.DataFrame({"label": np.arange(1, 21), "a": np.ones(20), "b": np.full(20, 2.0)})
    with pytest.raises(ValueError), pytest.warns(UserWarning, match="constant"):
        vp.auto_transfer_function(const, method="pca")


def test_given_transfer_is_fitted_to_the_peak_count(pca_result):
    tf = pca_result.transfer.with_peak(0, color="#123456")
    res = pipeline._from_embedding(
        pca_result.segment_ids,
        pca_result.used,
        pca_result.embedding,
        pca_result.attributes,
        pca_result.params.replace(persistence=0.0),
        transfer=tf,
    )
    assert res.transfer.n_peaks == res.n_peaks
    np.testing.assert_allclose(res.transfer.peak_colors[0], [0x12 / 255, 0x34 / 255, 0x56 / 255])


def test_progress_is_reported_in_order(puzzle):
    seen = []
    vp.auto_transfer_function(puzzle.features, method="pca", progress=lambda s, f: seen.append((s, f)))
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert [s for s, _ in seen][-1] == "done"
