"""Result columns in a napari features table, against a row-by-row reference."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from napari_volume_puzzle.data.features import RESULT_PREFIX, merge_result_columns, without_result_columns


def _reference(features, ids, values, missing):
    """Row by row: the value of the segment whose id the row's label is, else ``missing``."""
    where = {int(s): k for k, s in enumerate(ids)}
    labels = features["index"] if "index" in features else range(len(features))
    return [values[where[int(v)]] if int(v) in where else missing for v in labels]


@pytest.mark.parametrize("with_index", [True, False])
def test_merge_matches_rows_by_label_exactly(with_index):
    rng = np.random.default_rng(0)
    if with_index:
        labels = np.array([5, 2**63 + 1, 2**53 + 1, 2**53, 17, 3], np.uint64)  # float64 cannot tell 2**53 + 1
        features = pd.DataFrame({"area": rng.random(6), "index": labels, "kind": list("abcabc")})
    else:
        features = pd.DataFrame({"area": rng.random(8)})  # row i = label i
    ids = np.array([2**53 + 1, 3, 99, 5, 2**63 + 1, 6], np.uint64) if with_index else np.array([6, 2, 9, 3], np.int64)
    peak = np.arange(ids.size) * 10
    sigma = rng.random(ids.size)
    used = rng.random(ids.size) > 0.5
    before = features.copy(deep=True)
    out = merge_result_columns(features, ids, {"peak": peak, "sigma": sigma, "used": used})
    pd.testing.assert_frame_equal(features, before)  # the input is not modified
    assert list(out.columns) == list(features.columns) + [f"{RESULT_PREFIX}{n}" for n in ("peak", "sigma", "used")]
    pd.testing.assert_frame_equal(out[list(features.columns)], features)  # user's columns and rows as they were
    assert out[f"{RESULT_PREFIX}peak"].tolist() == _reference(features, ids, peak.tolist(), -1)
    np.testing.assert_array_equal(out[f"{RESULT_PREFIX}sigma"], _reference(features, ids, sigma.tolist(), np.nan))
    assert out[f"{RESULT_PREFIX}used"].tolist() == _reference(features, ids, used.tolist(), False)
    # a second run replaces the columns
    again = merge_result_columns(out, ids, {"peak": peak + 1})
    assert list(again.columns) == list(features.columns) + [f"{RESULT_PREFIX}peak"]
    pd.testing.assert_frame_equal(without_result_columns(again), features)
    # a column written beside the run's keeps them, and replaces only itself
    cls = merge_result_columns(out, ids, {"class": peak % 3}, replace_all=False)
    assert list(cls.columns) == list(out.columns) + [f"{RESULT_PREFIX}class"]
    pd.testing.assert_frame_equal(cls[list(out.columns)], out)
    cls2 = merge_result_columns(cls, ids, {"class": peak % 2}, replace_all=False)
    assert list(cls2.columns) == list(cls.columns)
    assert cls2[f"{RESULT_PREFIX}class"].tolist() == _reference(features, ids, (peak % 2).tolist(), -1)


def test_empty_features_become_one_row_per_segment():
    ids = np.array([2**64 - 1, 4], np.uint64)
    for empty in (None, pd.DataFrame()):
        out = merge_result_columns(empty, ids, {"x": [0.5, 1.5]})
        assert out["index"].dtype == np.uint64 and out["index"].tolist() == [2**64 - 1, 4]
        assert out[f"{RESULT_PREFIX}x"].tolist() == [0.5, 1.5]


def test_bad_input_is_refused():
    feats = pd.DataFrame({"index": [1, 2]})
    with pytest.raises(ValueError, match="values for 2 segments"):
        merge_result_columns(feats, [1, 2], {"x": [1.0]})
    with pytest.raises(ValueError, match="negative"):
        merge_result_columns(feats, [-1, 2], {"x": [1.0, 2.0]})
    with pytest.raises(ValueError, match="integer"):
        merge_result_columns(feats, [1.5, 2.0], {"x": [1.0, 2.0]})
    with pytest.raises(ValueError, match="'index' column"):
        merge_result_columns(pd.DataFrame({"index": ["a", "b"]}), [1, 2], {"x": [1.0, 2.0]})
