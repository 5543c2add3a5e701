"""Tests of the npe2 table reader and of attaching tables to Labels layers."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pandas as pd
import pytest

from napari_volume_puzzle._napari.reader import (
    METADATA_KEY,
    TableReaderError,
    attach_table,
    get_table_reader,
    read_table_into_viewer,
)
from napari_volume_puzzle.data.table import SegmentTable, SegmentTableError, SegmentTableWarning


def _labels(ids, shape=(4, 5, 6), name=None):
    from napari.layers import Labels

    vol = np.zeros(shape, dtype=np.uint64)
    vol.flat[: len(ids)] = ids
    return Labels(vol, name=name)


def _napari_row_attributes(layer, label: int) -> dict:
    """Attributes napari itself shows for `label` (its own row lookup)."""
    from napari_volume_puzzle._napari._private import label_feature_row

    row = label_feature_row(layer, label)
    return {k: v.iloc[row] for k, v in layer.features.items() if k != "index"}


def test_get_table_reader_patterns(tmp_path):
    for name in ("t.csv", "t.parquet", "t.pq", "T.CSV"):
        assert get_table_reader(str(tmp_path / name)) is read_table_into_viewer
    assert get_table_reader([str(tmp_path / "a.csv"), str(tmp_path / "b.pq")]) is not None
    for bad in ("t.tif", "t.csv.zip", "t", "csv"):
        assert get_table_reader(str(tmp_path / bad)) is None
    assert get_table_reader([str(tmp_path / "a.csv"), str(tmp_path / "b.tif")]) is None
    assert get_table_reader([]) is None


@pytest.mark.parametrize("convention", ["label", "index", "rows"])
def test_our_id_conventions_agree_with_napari(convention):
    """napari's own features -> label lookup and SegmentTable.from_dataframe agree."""
    from napari.layers import Labels

    rng = np.random.default_rng(0)
    if convention == "rows":
        df = pd.DataFrame({"a": rng.normal(size=8), "t": list("abcdabcd")})
        ids = np.arange(1, 8)
    else:
        ids = np.array([40, 7, 13, 2, 99])
        df = pd.DataFrame({"index": ids, "a": rng.normal(size=5), "t": list("abcab")})
    layer = Labels(np.zeros((2, 2), dtype=np.int32), features=df)  # napari's reading of df
    source = df.rename(columns={"index": "label"}) if convention == "label" else df
    ours = SegmentTable.from_dataframe(source, row_ids_ok=convention == "rows")  # napari's features: no warning
    assert sorted(ours.ids.tolist()) == sorted(int(i) for i in ids)
    for row, i in enumerate(ours.ids):
        theirs = _napari_row_attributes(layer, int(i))
        assert ours.frame["a"].iloc[row] == theirs["a"]
        assert ours.frame["t"].iloc[row] == theirs["t"]


def test_attach_table_features_in_napari_convention():
    big = 2**63 + 5
    layer = _labels([3, big, 9])
    df = pd.DataFrame(
        {
            "label": np.array([9, big, 4], dtype=np.uint64),
            "v": [0.9, 0.5, 0.4],
            "t": ["x", "y", "z"],
            "n": np.array([2**62 + 1, 2, 3], dtype=np.uint64),
            "ok": [True, False, True],
        }
    )
    df_copy = df.copy(deep=True)
    table = SegmentTable.from_dataframe(df)
    with pytest.warns(SegmentTableWarning):  # 4 not in the layer, 3 not in the table
        out = attach_table(layer, table)
    assert out is layer
    assert layer.features["index"].tolist() == [3, 9, big]
    assert _napari_row_attributes(layer, 9)["v"] == 0.9
    assert _napari_row_attributes(layer, big)["t"] == "y"
    assert np.isnan(_napari_row_attributes(layer, 3)["v"])
    assert int(_napari_row_attributes(layer, 9)["n"]) == 2**62 + 1  # exact beside a missing row
    assert pd.isna(_napari_row_attributes(layer, 3)["n"])
    assert not _napari_row_attributes(layer, big)["ok"]
    assert _napari_row_attributes(layer, 9)["ok"]
    aligned = layer.metadata[METADATA_KEY]
    assert isinstance(aligned, SegmentTable)
    assert aligned.has_attributes.tolist() == [False, True, True]
    # round trip: the features napari holds read back to the same table
    back = SegmentTable.from_dataframe(layer.features)
    np.testing.assert_array_equal(back.ids, aligned.ids)
    np.testing.assert_array_equal(back.column("v"), aligned.column("v"))
    pd.testing.assert_frame_equal(df, df_copy)
    assert table.ids.tolist() == [4, 9, big]  # input table unchanged


def test_attach_table_picks_best_overlap_and_breaks_ties():
    from napari.layers import Image

    a = _labels([1, 2, 3], name="a")
    b = _labels([2, 3, 4, 5], name="b")
    c = _labels([3, 4, 5, 6], name="c")
    img = Image(np.zeros((3, 3)))
    table = SegmentTable.from_dataframe(pd.DataFrame({"label": [4, 5, 6], "v": [1.0, 2, 3]}))
    with pytest.warns(SegmentTableWarning, match="no row in the table.*: 3$"):
        assert attach_table([img, a, b, c], table) is c  # 3 matches beat 2
    assert c.features["index"].tolist() == [3, 4, 5, 6]
    tie = SegmentTable.from_dataframe(pd.DataFrame({"label": [3, 4, 5], "v": [1.0, 2, 3]}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        assert attach_table([a, b, c], tie) is c  # topmost
        assert attach_table([a, b, c], tie, active=b) is b
        assert attach_table([a, b, c], tie, active=a, selected=[b]) is b  # a is not tied
        assert attach_table([a, b, c], tie, selected=[b]) is b


def test_attach_table_skips_a_labels_layer_with_negative_values():
    from napari.layers import Labels

    cells = _labels([1, 2, 3], name="cells")
    ignore = Labels(np.full((2, 2, 2), -1, np.int8), name="ignore")  # -1 = "unlabelled"
    table = SegmentTable.from_dataframe(pd.DataFrame({"label": [1, 2, 3], "v": [1.0, 2, 3]}))
    assert attach_table([cells, ignore], table) is cells
    assert cells.features["index"].tolist() == [1, 2, 3]
    with pytest.raises(TableReaderError, match="'ignore': .*negative"):
        attach_table([ignore], table)


def test_attach_table_errors():
    from napari.layers import Image

    table = SegmentTable.from_dataframe(pd.DataFrame({"label": [70, 71], "v": [1.0, 2]}))
    with pytest.raises(TableReaderError, match="no Labels layer"):
        attach_table([Image(np.zeros((3, 3)))], table)
    with pytest.raises(TableReaderError, match="no Labels layer"):
        attach_table([], table)
    a = _labels([1, 2, 3], name="cells")
    msg = "table's 2 segment ids.*0 ids matched.*'cells': 3 ids"
    with pytest.raises(TableReaderError, match=msg):
        attach_table(a, table)
    with pytest.raises(TableReaderError, match="must be a SegmentTable"):
        attach_table(a, pd.DataFrame({"label": [1]}))
    assert issubclass(TableReaderError, SegmentTableError)
    assert issubclass(TableReaderError, ValueError)


def test_reader_without_viewer(tmp_path, monkeypatch):
    import napari

    path = tmp_path / "t.csv"
    pd.DataFrame({"label": [1, 2], "v": [0.5, 0.7]}).to_csv(path, index=False)
    monkeypatch.setattr(napari, "current_viewer", lambda: None)
    with pytest.raises(TableReaderError, match="no napari viewer is open"):
        read_table_into_viewer(str(path))


def test_viewer_open_attaches_table(tmp_path, monkeypatch, request):
    if not os.environ.get("DISPLAY"):
        monkeypatch.setenv("QT_QPA_PLATFORM", "offscreen")
    request.getfixturevalue("qapp")
    import napari

    big = 2**60 + 3
    vol = np.zeros((6, 6, 6), dtype=np.uint64)
    vol[:3] = 5
    vol[3:, :3] = big
    other = np.zeros((6, 6, 6), dtype=np.uint16)
    other[1:4] = 2
    pd.DataFrame({"label": np.array([big, 5], dtype=np.uint64), "size": [108.0, 108.0], "kind": ["b", "a"]}).to_parquet(
        tmp_path / "cells.pq"
    )
    (tmp_path / "empty_match.csv").write_text("label,size\n1000,1.0\n1001,2.0\n")
    viewer = napari.Viewer(show=False)
    try:
        # napari passes the reader's error through (and shows it as a notification)
        with pytest.raises(TableReaderError, match="no Labels layer"):
            viewer.open(str(tmp_path / "cells.pq"), plugin="napari-volume-puzzle")
        cells = viewer.add_labels(vol, name="cells")
        viewer.add_labels(other, name="other")
        viewer.add_points(np.zeros((1, 3)), name="spots")  # not Labels: ignored
        before = list(viewer.layers)
        added = viewer.open(str(tmp_path / "cells.pq"), plugin="napari-volume-puzzle")
        assert added == []
        assert list(viewer.layers) == before
        assert cells.features["index"].tolist() == [5, big]
        assert cells.features["kind"].tolist() == ["a", "b"]
        assert _napari_row_attributes(cells, big)["kind"] == "b"
        assert len(viewer.layers["other"].features.columns) == 0
        with pytest.raises(TableReaderError, match="0 ids matched"):
            viewer.open(str(tmp_path / "empty_match.csv"), plugin="napari-volume-puzzle")
    finally:
        viewer.close()


def test_reader_several_files_with_a_viewer_model(tmp_path, monkeypatch):
    """The reader callable on a list of paths, against a Qt-free ViewerModel."""
    import napari
    from napari.components import ViewerModel

    model = ViewerModel()
    a = model.add_labels(np.array([[0, 1], [2, 3]], dtype=np.uint8), name="a")
    b = model.add_labels(np.array([[0, 10], [20, 30]], dtype=np.int32), name="b")
    model.layers.selection.active = a
    pd.DataFrame({"label": [10, 20, 30], "v": [1.0, 2.0, 3.0]}).to_csv(tmp_path / "b.csv")
    pd.DataFrame({"index": [3, 2, 1], "v": [0.3, 0.2, 0.1]}).to_parquet(tmp_path / "a.parquet")
    monkeypatch.setattr(napari, "current_viewer", lambda: model)
    paths = [str(tmp_path / "b.csv"), str(tmp_path / "a.parquet")]
    reader = get_table_reader(paths)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SegmentTableWarning)  # exact matches: no warning
        assert reader(paths) == [(None,)]
    assert b.features["index"].tolist() == [10, 20, 30]
    assert b.features["v"].tolist() == [1.0, 2.0, 3.0]
    assert a.features["index"].tolist() == [1, 2, 3]
    assert a.features["v"].tolist() == [0.1, 0.2, 0.3]
    assert len(model.layers) == 2
