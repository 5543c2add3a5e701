"""Transfer functions against their defining formulas, computed independently here."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from napari_volume_puzzle.transfer import (
    COLORMAPS,
    AutoTransferFunction,
    Colormap,
    PiecewiseLinear,
    TransferFunction1D,
    TransferFunction2D,
    categorical_palette,
    load_transfer_function,
    transfer_function_from_dict,
)


@pytest.fixture
def frame():
    rng = np.random.default_rng(1)
    return pd.DataFrame({"a": rng.normal(5, 2, 50), "b": rng.uniform(-1, 3, 50), "c": ["x"] * 50})


def test_gray_colormap_is_the_identity_ramp():
    t = np.linspace(0, 1, 11)
    np.testing.assert_allclose(Colormap.make("gray")(t), np.repeat(t[:, None], 3, 1), atol=1e-12)


def test_named_colormaps_hit_their_control_colours():
    for name, controls in COLORMAPS.items():
        cm = Colormap.make(name)
        pos = np.linspace(0, 1, len(controls))
        expected = np.array(
            [[int(c[k : k + 2], 16) / 255 for k in (1, 3, 5)] if isinstance(c, str) else list(c) for c in controls]
        )
        np.testing.assert_allclose(cm(pos), expected, atol=1e-12)


def test_perceptual_colormaps_are_napari_s_own():
    """The published maps are whole (256 colours), not a few samples: within 1/255 of
    napari's own colormaps of the same name everywhere (10 samples were 15/255 off)."""
    from napari.utils.colormaps import AVAILABLE_COLORMAPS, ensure_colormap

    t = np.linspace(0, 1, 1001)
    compared = []
    for name in ("viridis", "magma", "inferno", "plasma", "cividis"):
        try:
            theirs = (AVAILABLE_COLORMAPS.get(name) or ensure_colormap(name)).map(t)[:, :3]
        except (KeyError, ValueError):
            continue
        np.testing.assert_allclose(Colormap.make(name)(t), theirs, atol=1 / 255, err_msg=name)
        assert len(COLORMAPS[name]) == 256
        compared.append(name)
    assert {"viridis", "magma", "inferno", "plasma"} <= set(compared)


def test_1d_matches_formula(frame):
    pts = [(0.0, 0.1), (0.4, 0.9), (1.0, 0.3)]
    tf = TransferFunction1D("a", "gray", pts, range=(3.0, 8.0))
    rgba = tf.evaluate(frame)
    assert rgba.dtype == np.float32 and rgba.shape == (50, 4)
    t = np.clip((frame["a"].to_numpy() - 3.0) / 5.0, 0, 1)
    for k in range(50):  # scalar reference
        ti = (frame["a"].iloc[k] - 3.0) / 5.0
        ti = min(max(ti, 0.0), 1.0)
        if ti <= 0.4:
            alpha = 0.1 + (0.9 - 0.1) * ti / 0.4
        else:
            alpha = 0.9 + (0.3 - 0.9) * (ti - 0.4) / 0.6
        assert rgba[k, 3] == pytest.approx(alpha, abs=1e-6)
    np.testing.assert_allclose(rgba[:, 0], t, atol=1e-6)


def test_1d_default_range_is_min_max(frame):
    rgba = TransferFunction1D("a", "gray").evaluate(frame)
    i_min, i_max = frame["a"].argmin(), frame["a"].argmax()
    assert rgba[i_min, 0] == pytest.approx(0.0, abs=1e-7)
    assert rgba[i_max, 0] == pytest.approx(1.0, abs=1e-7)
    assert np.all(rgba[:, 3] == 1.0)


def test_missing_values_are_transparent(frame):
    f = frame.copy()
    f.loc[[3, 7], "a"] = np.nan
    rgba = TransferFunction1D("a").evaluate(f)
    assert np.all(rgba[[3, 7]] == 0)
    assert np.all(rgba[[0, 1, 2], 3] == 1)
    rgba2 = TransferFunction2D(("a", "b")).evaluate(f)
    assert np.all(rgba2[[3, 7]] == 0)


def test_segments_without_attributes_are_transparent():
    class Table:  # the SegmentTable protocol used by evaluate
        ids = np.array([1, 2, 3], np.uint64)
        has_attributes = np.array([True, False, True])

        def column(self, name):
            return np.array([0.0, 0.5, 1.0])

    rgba = TransferFunction1D("a").evaluate(Table())
    assert rgba[1].tolist() == [0, 0, 0, 0] and rgba[0, 3] == 1 and rgba[2, 3] == 1


def test_2d_opacity_is_the_product_and_colours_mix(frame):
    ox, oy = [(0, 0), (1, 1)], [(0, 1), (0.5, 0.2), (1, 0.6)]
    tf = TransferFunction2D(("a", "b"), ("gray", ["#ff0000", "#0000ff"]), (ox, oy), mix=0.25)
    rgba = tf.evaluate(frame)
    u = (frame["a"] - frame["a"].min()) / (frame["a"].max() - frame["a"].min())
    v = ((frame["b"] - frame["b"].min()) / (frame["b"].max() - frame["b"].min())).to_numpy()
    ay = np.where(v <= 0.5, 1 + (0.2 - 1) * v / 0.5, 0.2 + (0.6 - 0.2) * (v - 0.5) / 0.5)
    np.testing.assert_allclose(rgba[:, 3], u * ay, atol=1e-6)
    cx = np.repeat(u.to_numpy()[:, None], 3, 1)
    cy = np.stack([1 - v, np.zeros_like(v), v], 1)
    np.testing.assert_allclose(rgba[:, :3], 0.75 * cx + 0.25 * cy, atol=1e-6)


def test_errors_name_the_problem(frame):
    with pytest.raises(ValueError, match="not in the table"):
        TransferFunction1D("nope").evaluate(frame)
    with pytest.raises(ValueError, match="not numeric"):
        TransferFunction1D("c").evaluate(frame)
    with pytest.raises(ValueError, match="unknown colormap"):
        TransferFunction1D("a", "no-such-map")
    with pytest.raises(ValueError, match="increasing"):
        TransferFunction1D("a", opacity=[(0.5, 1), (0.2, 0)])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        TransferFunction1D("a", opacity=[(0, 2.0), (1, 0)])
    with pytest.raises(ValueError, match="mix"):
        TransferFunction2D(("a", "b"), mix=1.5)
    with pytest.raises(ValueError, match="peak_opacity"):
        AutoTransferFunction(categorical_palette(3), [1, 1])


def test_auto_matches_paper_formula():
    rng = np.random.default_rng(0)
    m, n = 5, 200
    tf = AutoTransferFunction(
        rng.uniform(0, 1, (m, 3)), rng.uniform(0, 1, m), (0.9, 0.8, 0.7), [(0, 0.2), (0.6, 0.5), (1, 1.0)]
    )
    sigma = rng.uniform(0, 1, n)
    peak = rng.integers(0, m, n)
    rgba = tf.evaluate(sigma, peak)
    for k in range(n):
        s, p = sigma[k], peak[k]
        color = s * tf.peak_colors[p] + (1 - s) * np.array([0.9, 0.8, 0.7])
        a_s = 0.2 + 0.3 * s / 0.6 if s <= 0.6 else 0.5 + 0.5 * (s - 0.6) / 0.4
        np.testing.assert_allclose(rgba[k, :3], color, atol=1e-6)
        assert rgba[k, 3] == pytest.approx(tf.peak_opacity[p] * a_s, abs=1e-6)


def test_auto_extremes_and_invalid():
    tf = AutoTransferFunction.default(2)
    rgba = tf.evaluate(np.array([1.0, 0.0, np.nan, 0.5]), np.array([1, 0, 0, -1]))
    np.testing.assert_allclose(rgba[0, :3], tf.peak_colors[1], atol=1e-6)
    np.testing.assert_allclose(rgba[1, :3], tf.valley_color, atol=1e-6)
    assert rgba[1, 3] == 0.0  # alpha(0) = 0 by default
    assert np.all(rgba[2:] == 0)
    with pytest.raises(ValueError, match="out of range"):
        tf.evaluate(np.array([0.5]), np.array([2]))


def _auto_rgba_numpy(tf, sigma, peak):
    """The NumPy expression of the paper's formula: the reference of the numba kernel."""
    valid = (peak >= 0) & np.isfinite(sigma)
    s = np.clip(np.where(valid, sigma, 0.0), 0.0, 1.0)
    p = np.where(valid, peak, 0)
    rgba = np.zeros((sigma.size, 4), np.float32)
    rgba[:, :3] = s[:, None] * tf.peak_colors[p] + (1.0 - s[:, None]) * tf.valley_color
    rgba[:, 3] = tf.peak_opacity[p] * np.interp(s, tf.sigma_opacity.points[:, 0], tf.sigma_opacity.points[:, 1])
    rgba[~valid] = 0.0
    return rgba


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "parallel"])
def test_auto_evaluate_equals_the_numpy_expression_bit_for_bit(parallel, monkeypatch):
    from napari_volume_puzzle import _numba

    if parallel:
        monkeypatch.setattr(_numba, "PARALLEL_MIN_WORK", 0)
    rng = np.random.default_rng(5)
    m, n = 4, 20_000
    pts = [(0.0, 0.1), (0.25, 0.9), (0.5, 0.3), (1.0, 1.0)]
    tf = AutoTransferFunction(rng.uniform(0, 1, (m, 3)), rng.uniform(0, 1, m), (0.2, 0.4, 0.6), pts)
    sigma = rng.uniform(-0.2, 1.2, n)  # outside [0, 1] too: clipped
    sigma[:8] = [0.0, 0.25, 0.5, 1.0, np.nan, np.inf, -np.inf, 0.5]  # on the points, not finite
    peak = rng.integers(-1, m, n)
    peak[:8] = [0, 1, 2, 3, 0, 1, 2, -1]
    got = tf.evaluate(sigma, peak)
    want = _auto_rgba_numpy(tf, sigma, peak)
    assert got.dtype == np.float32 and got.shape == (n, 4)
    np.testing.assert_array_equal(got, want)
    assert np.all(got[4:8] == 0) and got[3, 3] == np.float32(tf.peak_opacity[3] * 1.0)
    assert tf.evaluate(np.zeros(0), np.zeros(0, int)).shape == (0, 4)
    one = AutoTransferFunction(rng.uniform(0, 1, (1, 3)), [0.7], (0, 0, 0), [(0.3, 0.5)])  # one point: constant
    np.testing.assert_array_equal(
        one.evaluate(sigma, np.where(peak > 0, 0, peak)), _auto_rgba_numpy(one, sigma, np.where(peak > 0, 0, peak))
    )


def test_with_peak_changes_only_that_peak():
    tf = AutoTransferFunction.default(4)
    tf2 = tf.with_peak(2, color="#00ff00", opacity=0.25)
    assert tf2.peak_opacity.tolist() == [1, 1, 0.25, 1]
    np.testing.assert_array_equal(tf2.peak_colors[[0, 1, 3]], tf.peak_colors[[0, 1, 3]])
    np.testing.assert_array_equal(tf2.peak_colors[2], [0, 1, 0])
    assert tf.peak_opacity[2] == 1  # the original is untouched


def test_palette_colours_are_distinct():
    for n in (8, 16, 40):
        pal = categorical_palette(n)
        assert pal.shape == (n, 3) and pal.min() >= 0 and pal.max() <= 1
        d = np.sqrt(((pal[:, None] - pal[None]) ** 2).sum(-1))
        assert d[~np.eye(n, dtype=bool)].min() > 0.05


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.floats(0, 1, allow_nan=False), min_size=2, max_size=6, unique=True),
    st.integers(1, 12),
    st.integers(0, 2**31),
)
def test_json_round_trip_is_exact(xs, m, seed):
    rng = np.random.default_rng(seed)
    pts = [(x, float(rng.uniform())) for x in sorted(xs)]
    tfs = [
        AutoTransferFunction(rng.uniform(0, 1, (m, 3)), rng.uniform(0, 1, m), rng.uniform(0, 1, 3), pts),
        TransferFunction1D(
            "a", [tuple(rng.uniform(0, 1, 3)) for _ in range(3)], pts, (float(rng.normal()), float(rng.normal() + 10))
        ),
        TransferFunction2D(
            ("a", "b"), ("magma", "viridis"), (pts, [(0, 1), (1, 0)]), (None, (0.1, 0.7)), float(rng.uniform())
        ),
    ]
    for tf in tfs:
        back = transfer_function_from_dict(json.loads(tf.to_json()))
        assert type(back) is type(tf)
        assert back == tf


def test_save_and_load(tmp_path, frame):
    tf = TransferFunction2D(("a", "b"), opacities=([(0, 0.5), (1, 1)], 0.7))
    path = tmp_path / "tf.json"
    tf.save(path)
    back = load_transfer_function(path)
    np.testing.assert_array_equal(back.evaluate(frame), tf.evaluate(frame))
    with pytest.raises(ValueError, match="not a saved transfer function"):
        transfer_function_from_dict({"type": "3d"})


def test_piecewise_linear_constant_outside():
    f = PiecewiseLinear.make([(0.2, 0.3), (0.8, 0.9)])
    np.testing.assert_allclose(f(np.array([0.0, 0.2, 0.5, 0.8, 1.0])), [0.3, 0.3, 0.6, 0.9, 0.9])


def test_boolean_attribute_counts_as_0_1_for_a_dataframe_as_for_a_table():
    from napari_volume_puzzle.data.table import SegmentTable

    df = pd.DataFrame(
        {
            "label": [1, 2, 3, 4],
            "flag": pd.array([True, False, None, True], dtype="boolean"),
            "plain": [False, True, True, False],
        }
    )
    tf = TransferFunction1D("flag", "gray")
    by_frame = tf.evaluate(df)
    np.testing.assert_array_equal(by_frame[:, 0], [1, 0, 0, 1])
    np.testing.assert_array_equal(by_frame[:, 3], [1, 1, 0, 1])  # missing: transparent
    np.testing.assert_array_equal(by_frame, tf.evaluate(SegmentTable.from_dataframe(df)))
    np.testing.assert_array_equal(TransferFunction1D("plain", "gray").evaluate(df)[:, 0], [0, 1, 1, 0])
