"""Tests of segment tables: ids, conventions, alignment, encodings, errors."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from napari_volume_puzzle.data.table import (
    FeatureMatrix,
    SegmentTable,
    SegmentTableError,
    SegmentTableWarning,
    label_ids,
    read_table,
)

DATA = Path(__file__).resolve().parent / "data"  # vendored real volumes (see data/README.md)
BIG = [2**53 + 1, 2**63 + 7, 2**64 - 1, 9_007_199_254_740_993 + 10]


def _table_df(n: int = 12, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    ids = rng.choice(np.arange(1, 1000, dtype=np.uint64), size=n, replace=False)
    return pd.DataFrame(
        {
            "label": ids,
            "volume": rng.uniform(1, 100, n),
            "count": rng.integers(0, 50, n),
            "tissue": rng.choice(["root", "leaf", "stem"], n),
            "flag": rng.random(n) > 0.5,
        }
    )


def _no_warnings():
    return warnings.catch_warnings(action="error", category=SegmentTableWarning)


# ----------------------------------------------------------------------- label_ids


@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.int32, np.uint32, np.int64])
def test_label_ids_matches_numpy_unique(dtype):
    rng = np.random.default_rng(1)
    hi = min(np.iinfo(dtype).max, 5000)
    vol = rng.integers(0, hi, size=(7, 9, 11)).astype(dtype)
    expect = np.unique(vol)
    expect = expect[expect != 0].astype(np.uint64)
    got = label_ids(vol)
    assert got.dtype == np.uint64
    np.testing.assert_array_equal(got, expect)


def test_label_ids_exact_above_2_53():
    vals = np.array([0, *BIG, 5], dtype=np.uint64)
    vol = np.random.default_rng(2).choice(vals, size=(4, 5, 6))
    vol.flat[: len(vals)] = vals  # every value present
    got = label_ids(vol)
    assert got.tolist() == sorted({int(v) for v in vals} - {0})


def test_label_ids_dask_array():
    import dask.array as da

    vol = np.zeros((20, 20), dtype=np.uint64)
    vol[:5], vol[5:9], vol[12:] = 2**63 + 3, 2**53 + 1, 7
    got = label_ids(da.from_array(vol, chunks=(5, 5)))
    assert got.tolist() == [7, 2**53 + 1, 2**63 + 3]


def test_label_ids_real_volume():
    for name in ("plantseg_1135_mini.npz", "gala_fibsem_train.npz"):
        labels = np.load(DATA / name)["labels"]
        expect = np.unique(labels)
        np.testing.assert_array_equal(label_ids(labels), expect[expect != 0])


def test_label_ids_bad_input():
    with pytest.raises(SegmentTableError, match="labels.*integer dtype"):
        label_ids(np.zeros((3, 3), dtype=np.float32))
    with pytest.raises(SegmentTableError, match="negative.*-4"):
        label_ids(np.array([[0, 3], [-4, 2]], dtype=np.int32))
    assert label_ids(np.zeros((0, 4), dtype=np.uint16)).shape == (0,)
    assert label_ids(np.zeros((3, 4), dtype=np.uint16)).shape == (0,)


# ------------------------------------------------------------------ id conventions


def test_label_column_convention_sorts_and_drops_background():
    df = pd.DataFrame({"label": [7, 0, 3], "a": [70.0, 0.5, 30.0], "index": [1, 2, 3]})
    t = SegmentTable.from_dataframe(df)
    assert t.ids.tolist() == [3, 7]
    assert t.column("a").tolist() == [30.0, 70.0]
    # 'label' wins over 'index', which stays an attribute
    assert t.column("index").tolist() == [3.0, 1.0]
    assert list(t.frame.columns) == ["a", "index"]
    assert isinstance(t.frame.index, pd.RangeIndex)


def test_index_column_convention():
    df = pd.DataFrame({"index": [10, 4], "a": [1.0, 2.0]})
    t = SegmentTable.from_dataframe(df)
    assert t.ids.tolist() == [4, 10]
    assert t.column("a").tolist() == [2.0, 1.0]
    assert "index" not in t.frame.columns


def test_row_number_convention_row0_is_background():
    df = pd.DataFrame({"a": [0.0, 1.5, 2.5, 3.5]}, index=[9, 8, 7, 6])  # index ignored
    with pytest.warns(SegmentTableWarning, match="the DataFrame has no 'label' or 'index' column"):
        t = SegmentTable.from_dataframe(df)
    assert t.ids.tolist() == [1, 2, 3]
    assert t.column("a").tolist() == [1.5, 2.5, 3.5]


def test_named_index_and_label_column_override():
    df = pd.DataFrame({"a": [1.0, 2.0]}, index=pd.Index([5, 6], name="label"))
    assert SegmentTable.from_dataframe(df).ids.tolist() == [5, 6]
    df2 = pd.DataFrame({"seg": [8, 2], "label": [1, 2], "a": [1.0, 2.0]})
    t = SegmentTable.from_dataframe(df2, label_column="seg")
    assert t.ids.tolist() == [2, 8]
    assert t.column("label").tolist() == [2.0, 1.0]
    with pytest.raises(SegmentTableError, match="label_column 'nope'.*available.*'seg'"):
        SegmentTable.from_dataframe(df2, label_column="nope")
    with pytest.raises(SegmentTableError, match="clashes"):
        t.to_dataframe()
    assert t.to_dataframe(label_column="seg").columns[0] == "seg"


def test_from_dict_and_bad_type():
    assert SegmentTable.from_dataframe({"label": [1, 2], "a": [0, 1]}).ids.tolist() == [1, 2]
    with pytest.raises(SegmentTableError, match="df must be a pandas DataFrame"):
        SegmentTable.from_dataframe([1, 2, 3])


# ----------------------------------------------------------------------- id errors


def test_negative_ids_name_rows():
    df = pd.DataFrame({"label": [1, -2, 3, -9], "a": [1.0] * 4})
    with pytest.raises(SegmentTableError, match=r"negative ids at rows 1, 3 \(values -2, -9\)"):
        SegmentTable.from_dataframe(df)
    df = pd.DataFrame({"label": ["1", "-2"], "a": [1.0, 2.0]})
    with pytest.raises(SegmentTableError, match="negative ids at rows 1"):
        SegmentTable.from_dataframe(df)


@pytest.mark.parametrize(
    "ids, rows",
    [
        ([1.0, 3.5, 4.0], "1"),
        ([1.0, np.nan, 4.0, np.inf], "1, 3"),
        (["1", "x", "3.5", ""], "1, 2, 3"),
        ([1, None, 2.5], "1, 2"),
    ],
)
def test_non_integer_ids_name_rows(ids, rows):
    df = pd.DataFrame({"label": ids, "a": np.arange(len(ids), dtype=float)})
    with pytest.raises(SegmentTableError, match=f"not integers.*at rows {rows} "):
        SegmentTable.from_dataframe(df)


def test_other_bad_ids():
    with pytest.raises(SegmentTableError, match="boolean"):
        SegmentTable.from_dataframe(pd.DataFrame({"label": [True, False]}))
    with pytest.raises(SegmentTableError, match="above 2\\*\\*64 - 1 at rows 1"):
        SegmentTable.from_dataframe(pd.DataFrame({"label": ["5", str(2**64)]}))
    with pytest.raises(SegmentTableError, match="floating point.*above 2\\*\\*53.*rows 1"):
        SegmentTable.from_dataframe(pd.DataFrame({"label": [1.0, 2.0**60]}))
    with pytest.raises(SegmentTableError, match="missing ids at rows 1"):
        SegmentTable.from_dataframe(pd.DataFrame({"label": pd.array([4, None], dtype="UInt64")}))


def test_integral_float_and_nullable_ids_accepted():
    t = SegmentTable.from_dataframe(pd.DataFrame({"label": [4.0, 2.0], "a": [1, 2]}))
    assert t.ids.tolist() == [2, 4]
    t = SegmentTable.from_dataframe(pd.DataFrame({"label": pd.array([2**63 + 1, 3], dtype="UInt64"), "a": [1, 2]}))
    assert t.ids.tolist() == [3, 2**63 + 1]


def test_duplicate_ids_named():
    df = pd.DataFrame({"label": [5, 2**60, 5, 1, 2**60, 5], "a": np.arange(6.0)})
    with pytest.raises(SegmentTableError, match=f"duplicate segment ids \\(2\\): 5, {2**60}"):
        SegmentTable.from_dataframe(df)


# --------------------------------------------------------------- exactness via files


def test_uint64_exact_through_csv_and_parquet(tmp_path):
    ids = np.array(BIG + [1, 2**53], dtype=np.uint64)
    df = pd.DataFrame({"label": ids, "a": np.arange(ids.size) * 1.5, "kind": list("abcabc")})
    t = SegmentTable.from_dataframe(df)
    expect = sorted(int(v) for v in ids)
    assert t.ids.tolist() == expect
    # CSV written by pandas, and CSV written by hand (no dtype information at all)
    t.to_dataframe().to_csv(tmp_path / "t.csv", index=False)
    rows = "\n".join(f" {int(i)} ,{k}" for k, i in enumerate(ids))
    (tmp_path / "hand.csv").write_text("label,a\n" + rows + "\n")
    t.to_dataframe().to_parquet(tmp_path / "t.parquet")
    t.to_dataframe().set_index("label").to_parquet(tmp_path / "indexed.pq")
    for name in ("t.csv", "hand.csv", "t.parquet", "indexed.pq"):
        back = read_table(tmp_path / name)
        assert back.ids.dtype == np.uint64
        assert back.ids.tolist() == expect, name
    back = read_table(tmp_path / "t.csv")
    np.testing.assert_array_equal(back.column("a"), t.column("a"))
    assert back.frame["kind"].tolist() == t.frame["kind"].tolist()
    hand = read_table(tmp_path / "hand.csv")
    order = np.argsort(ids)
    np.testing.assert_array_equal(hand.column("a"), np.arange(ids.size, dtype=float)[order])


def test_read_table_sources(tmp_path):
    df = _table_df()
    df.to_csv(tmp_path / "t.tsv", sep="\t", index=False)
    a = read_table(df)
    b = read_table(tmp_path / "t.tsv")
    np.testing.assert_array_equal(a.ids, b.ids)
    np.testing.assert_allclose(a.column("volume"), b.column("volume"))
    assert read_table(a) is a
    (tmp_path / "t.xlsx").write_text("x")
    with pytest.raises(SegmentTableError, match="unsupported file type '.xlsx'"):
        read_table(tmp_path / "t.xlsx")
    with pytest.raises(SegmentTableError, match="no such file"):
        read_table(tmp_path / "missing.csv")
    with pytest.raises(SegmentTableError, match="source must be"):
        read_table(42)
    vol = np.zeros((2, 3, 4), dtype=np.uint32)
    vol[0, 0, : len(df)] = df["label"].to_numpy()[:4]
    with pytest.warns(SegmentTableWarning, match="not in the volume"):
        c = read_table(df, labels=vol)
    assert c.ids.tolist() == sorted(df["label"].to_numpy()[:4].tolist())


def test_csv_id_column_read_as_text_keeps_user_dtype(tmp_path):
    (tmp_path / "t.csv").write_text("index,a,b\n18446744073709551615,1,x\n3,2,y\n")
    t = SegmentTable.from_csv(tmp_path / "t.csv", dtype={"a": "float32"})
    assert t.ids.tolist() == [3, 2**64 - 1]
    assert t.frame["a"].dtype == np.float32
    # a column asked for as text stays text, however numeric it looks
    (tmp_path / "codes.csv").write_text("label,code,n\n1,007,1\n2,012,2\n")
    for dtype in ({"code": str}, {"code": "string"}, str):
        t = SegmentTable.from_csv(tmp_path / "codes.csv", dtype=dtype)
        assert t.categorical_columns == (["code"] if isinstance(dtype, dict) else ["code", "n"])
        assert t.frame["code"].tolist() == ["007", "012"]


# ---------------------------------------------------------------- column types


def test_column_types_and_column():
    df = _table_df()
    df["when"] = pd.Timestamp("2020-01-01")
    with pytest.warns(SegmentTableWarning, match="columns excluded.*'when' \\(dates or times"):
        t = SegmentTable.from_dataframe(df)
    assert t.numeric_columns == ["volume", "count", "flag"]
    assert t.categorical_columns == ["tissue"]
    assert dict(t.excluded_columns) == {"when": "dates or times: convert them to numbers, e.g. seconds, to use them"}
    assert "when" not in t.frame.columns
    assert isinstance(t.frame["tissue"].dtype, pd.CategoricalDtype)
    order = np.argsort(df["label"].to_numpy())
    flag = t.column("flag")
    assert flag.dtype == np.float64
    np.testing.assert_array_equal(flag, df["flag"].to_numpy()[order].astype(float))
    np.testing.assert_array_equal(t.column("count"), df["count"].to_numpy()[order])
    col = t.column("volume")
    col[:] = -1  # a copy: the table is unchanged
    np.testing.assert_array_equal(t.column("volume"), df["volume"].to_numpy()[order])
    with pytest.raises(SegmentTableError, match="'tissue' is categorical.*'volume'"):
        t.column("tissue")
    with pytest.raises(SegmentTableError, match="unknown column 'nope'.*'volume', 'count'"):
        t.column("nope")
    with pytest.raises(ValueError):
        t.ids[0] = 5  # read-only
    assert len(t) == len(df)


def test_to_dataframe_label_first():
    df = _table_df()
    t = SegmentTable.from_dataframe(df)
    out = t.to_dataframe()
    assert list(out.columns) == ["label", "volume", "count", "tissue", "flag"]
    assert out["label"].dtype == np.uint64
    merged = out.merge(df, on="label", suffixes=("", "_src"))
    assert len(merged) == len(df)
    np.testing.assert_array_equal(merged["volume"], merged["volume_src"])
    assert (merged["tissue"].astype(str) == merged["tissue_src"]).all()
    assert t.to_features().columns[0] == "index"


# ------------------------------------------------------------------------- align


def test_align_warns_and_fills():
    df = pd.DataFrame(
        {
            "label": np.array([3, 5, 2**62, 11], dtype=np.uint64),
            "n": np.array([2**60 + 1, 2, 3, 4], dtype=np.uint64),
            "a": [0.3, 0.5, 0.6, 1.1],
            "t": ["x", "y", "x", "z"],
            "b": [True, False, True, False],
        }
    )
    df_copy = df.copy(deep=True)
    vol = np.zeros((3, 4, 5), dtype=np.uint64)
    vol[0, 0, :4] = [3, 5, 7, 2**62 + 1]
    vol_copy = vol.copy()
    t = SegmentTable.from_dataframe(df)
    with pytest.warns(SegmentTableWarning) as rec:
        a = t.align(vol)
    messages = [str(w.message) for w in rec]
    assert any("not in the volume" in m and f"{2**62}" in m and "11" in m for m in messages)
    assert any("no row in the table" in m and "7" in m and f"{2**62 + 1}" in m for m in messages)
    assert a.ids.tolist() == [3, 5, 7, 2**62 + 1]
    assert a.has_attributes.tolist() == [True, True, False, False]
    np.testing.assert_array_equal(a.column("a"), [0.3, 0.5, np.nan, np.nan])
    # integer column stays exact next to missing rows
    assert a.frame["n"].dtype == pd.UInt64Dtype()
    assert int(a.frame["n"].iloc[0]) == 2**60 + 1  # int(): numpy compares ints as floats
    assert a.frame["n"].isna().tolist() == [False, False, True, True]
    assert a.frame["t"].iloc[:2].tolist() == ["x", "y"]
    assert a.frame["t"].isna().tolist() == [False, False, True, True]
    assert a.frame["b"].isna().tolist() == [False, False, True, True]
    assert a.numeric_columns == t.numeric_columns
    pd.testing.assert_frame_equal(df, df_copy)
    np.testing.assert_array_equal(vol, vol_copy)


def test_align_exact_match_no_warning_and_id_array():
    t = SegmentTable.from_dataframe(_table_df())
    with _no_warnings():
        a = t.align(t.ids[::-1].astype(np.int64))
    np.testing.assert_array_equal(a.ids, t.ids)
    pd.testing.assert_frame_equal(a.frame, t.frame)
    with pytest.raises(SegmentTableError, match="labels_or_ids must have an integer"):
        t.align(np.ones(3))


def test_align_empty_table():
    t = SegmentTable.from_dataframe(pd.DataFrame({"label": np.array([], dtype=int), "a": []}))
    with pytest.warns(SegmentTableWarning, match="no row in the table"):
        a = t.align(np.array([4, 2]))
    assert a.ids.tolist() == [2, 4]
    assert np.isnan(a.column("a")).all()
    assert not a.has_attributes.any()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    table_ids=st.sets(st.integers(1, 2**64 - 1), min_size=1, max_size=15),
    volume_ids=st.sets(st.integers(0, 2**64 - 1), min_size=1, max_size=15),
    shared=st.integers(0, 15),
)
def test_align_property_keeps_values(table_ids, volume_ids, shared):
    table_ids = sorted(table_ids)
    volume_ids = set(volume_ids) | set(table_ids[:shared])
    value = {i: float(k) * 0.25 + 1.0 for k, i in enumerate(table_ids)}
    name = {i: f"c{k % 3}" for k, i in enumerate(table_ids)}
    df = pd.DataFrame(
        {
            "label": np.array(table_ids, dtype=np.uint64),
            "v": [value[i] for i in table_ids],
            "c": [name[i] for i in table_ids],
        }
    ).iloc[::-1]
    vol = np.array(sorted(volume_ids), dtype=np.uint64)
    t = SegmentTable.from_dataframe(df)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        a = t.align(vol)
    out = a.to_dataframe()
    expect_ids = sorted(volume_ids - {0})
    assert out["label"].tolist() == expect_ids
    for row, i in enumerate(expect_ids):
        if i in value:
            assert a.has_attributes[row]
            assert out["v"].iloc[row] == value[i]
            assert out["c"].iloc[row] == name[i]
        else:
            assert not a.has_attributes[row]
            assert np.isnan(out["v"].iloc[row])
            assert pd.isna(out["c"].iloc[row])


# ---------------------------------------------------------------- feature matrix


def _numeric_table(n: int = 30, seed: int = 3) -> tuple[pd.DataFrame, SegmentTable]:
    rng = np.random.default_rng(seed)
    df = pd.DataFrame(
        {
            "label": np.arange(1, n + 1, dtype=np.uint32),
            "x": rng.normal(5, 2, n),
            "y": rng.exponential(3, n),
            "k": rng.integers(0, 4, n),
        }
    )
    return df, SegmentTable.from_dataframe(df)


def test_zscore_robust_none_match_formulas():
    df, t = _numeric_table()
    raw = df[["x", "y", "k"]].to_numpy(dtype=float)
    with _no_warnings():
        fz = t.feature_matrix()
        fr = t.feature_matrix(standardize="robust")
        fn = t.feature_matrix(standardize=None)
    assert isinstance(fz, FeatureMatrix)
    assert fz.names == ["x", "y", "k"]
    assert fz.X.dtype == np.float64 and fz.X.shape == (30, 3)
    np.testing.assert_allclose(fz.X, (raw - raw.mean(0)) / raw.std(0))
    np.testing.assert_allclose(fz.X, scipy.stats.zscore(raw, axis=0))
    robust = (raw - np.median(raw, 0)) / scipy.stats.iqr(raw, axis=0, scale="normal")
    np.testing.assert_allclose(fr.X, robust)
    np.testing.assert_array_equal(fn.X, raw)
    np.testing.assert_array_equal(fz.ids, df["label"].to_numpy().astype(np.uint64))
    np.testing.assert_array_equal(fz.rows, np.arange(30))
    assert fz.rows.dtype == np.int64 and fz.ids.dtype == np.uint64
    sub = t.feature_matrix(["y", "x"])
    np.testing.assert_allclose(sub.X, scipy.stats.zscore(raw[:, [1, 0]], axis=0))


def test_robust_zero_iqr_falls_back_to_std():
    x = np.array([0.0] * 8 + [1.0, 5.0])
    t = SegmentTable.from_dataframe(pd.DataFrame({"label": np.arange(1, 11), "x": x}))
    with pytest.warns(SegmentTableWarning, match="zero interquartile range"):
        fm = t.feature_matrix(standardize="robust")
    np.testing.assert_allclose(fm.X[:, 0], (x - np.median(x)) / x.std())


def test_onehot_ordinal_exclude():
    tissue = ["root", "leaf", "root", "stem", "root", "leaf"]
    df = pd.DataFrame({"label": [6, 5, 4, 3, 2, 1], "v": np.arange(6.0), "tissue": tissue})
    t = SegmentTable.from_dataframe(df)  # rows sorted: label 1..6 -> reversed
    tis = np.array(tissue[::-1])
    cats = sorted(set(tissue))
    onehot = (tis[:, None] == np.array(cats)[None, :]).astype(float)
    fn = t.feature_matrix(standardize=None)
    assert fn.names == ["v", "tissue=leaf", "tissue=root", "tissue=stem"]
    np.testing.assert_array_equal(fn.X[:, 1:], onehot)
    fz = t.feature_matrix()
    block = fz.X[:, 1:]
    np.testing.assert_allclose(block.mean(0), 0, atol=1e-12)
    # one categorical attribute weighs like one z-scored attribute: total variance 1
    np.testing.assert_allclose(block.var(0).sum(), 1.0)
    np.testing.assert_allclose(fz.X[:, 0].var(), 1.0)
    p = onehot.mean(0)
    np.testing.assert_allclose(block, (onehot - p) / np.sqrt(1 - (p**2).sum()))
    fo = t.feature_matrix(standardize=None, categorical="ordinal")
    assert fo.names == ["v", "tissue"]
    np.testing.assert_array_equal(fo.X[:, 1], [cats.index(s) for s in tis])
    fe = t.feature_matrix(categorical="exclude")
    assert fe.names == ["v"]
    msg = "'tissue' is categorical.*numeric columns: \\['v'\\]"
    with pytest.raises(SegmentTableError, match=msg):
        t.feature_matrix(["v", "tissue"], categorical="exclude")
    only_cat = SegmentTable.from_dataframe(df[["label", "tissue"]])
    with pytest.raises(SegmentTableError, match="no usable columns"):
        only_cat.feature_matrix(categorical="exclude")


def test_feature_matrix_argument_errors():
    _, t = _numeric_table()
    with pytest.raises(SegmentTableError, match="standardize must be one of"):
        t.feature_matrix(standardize="minmax")
    with pytest.raises(SegmentTableError, match="nan_policy must be one of"):
        t.feature_matrix(nan_policy="zero")
    with pytest.raises(SegmentTableError, match="categorical must be one of"):
        t.feature_matrix(categorical="hash")
    with pytest.raises(SegmentTableError, match="columns: unknown column 'z'.*\\['x', 'y', 'k'\\]"):
        t.feature_matrix(["x", "z"])
    with pytest.raises(SegmentTableError, match="columns is empty"):
        t.feature_matrix([])
    with pytest.raises(SegmentTableError, match="twice"):
        t.feature_matrix(["x", "x"])


def test_fewer_than_three_segments():
    t = SegmentTable.from_dataframe(pd.DataFrame({"label": [1, 2], "x": [1.0, 2.0]}))
    with pytest.raises(SegmentTableError, match="at least 3 segments.*has 2"):
        t.feature_matrix()
    t = SegmentTable.from_dataframe(
        pd.DataFrame({"label": [1, 2, 3, 4], "x": [1.0, np.nan, 3.0, np.inf], "y": [1.0, 2, 3, 4]})
    )
    with pytest.warns(SegmentTableWarning), pytest.raises(SegmentTableError, match="2 remain"):
        t.feature_matrix()


def test_constant_and_empty_columns_excluded():
    df, _ = _numeric_table()
    df = df.assign(const=7.0, allnan=np.nan, one_cat="a")
    t = SegmentTable.from_dataframe(df)
    with pytest.warns(SegmentTableWarning) as rec:
        fm = t.feature_matrix()
    messages = " ".join(str(w.message) for w in rec)
    assert "constant" in messages and "const" in messages and "one_cat" in messages
    assert "no finite values" in messages and "allnan" in messages
    assert fm.names == ["x", "y", "k"]
    t2 = SegmentTable.from_dataframe(df[["label", "const"]])
    with pytest.warns(SegmentTableWarning), pytest.raises(SegmentTableError, match="constant"):
        t2.feature_matrix()


def test_nan_policy_drop_and_impute():
    df, _ = _numeric_table(n=20)
    df.loc[3, "x"] = np.nan
    df.loc[7, "y"] = np.inf
    df.loc[11, "y"] = -np.inf
    df["tissue"] = ["a", "b"] * 10
    df.loc[15, "tissue"] = None
    df_copy = df.copy(deep=True)
    t = SegmentTable.from_dataframe(df)
    frame_copy = t.frame.copy(deep=True)
    bad = [3, 7, 11, 15]
    with pytest.warns(SegmentTableWarning, match="dropped 4 segment.*ids 4, 8, 12, 16") as rec:
        fd = t.feature_matrix()
    assert "'x'" in str(rec[0].message) and "'tissue'" in str(rec[0].message)
    keep = np.setdiff1d(np.arange(20), bad)
    np.testing.assert_array_equal(fd.rows, keep)
    np.testing.assert_array_equal(fd.ids, keep + 1)
    raw = df[["x", "y", "k"]].to_numpy(dtype=float)[keep]
    np.testing.assert_allclose(fd.X[:, :3], scipy.stats.zscore(raw, axis=0))
    with pytest.warns(SegmentTableWarning, match="imputed.*4 segment.*ids 4, 8, 12, 16"):
        fi = t.feature_matrix(standardize=None, nan_policy="impute")
    np.testing.assert_array_equal(fi.rows, np.arange(20))
    x = df["x"].to_numpy(dtype=float)
    y = df["y"].to_numpy(dtype=float)
    assert fi.X[3, 0] == np.median(x[np.isfinite(x)])
    assert fi.X[7, 1] == fi.X[11, 1] == np.median(y[np.isfinite(y)])
    # the missing category takes the most frequent one ('a': 10 vs 'b': 9 present)
    assert fi.names[3:] == ["tissue=a", "tissue=b"]
    np.testing.assert_array_equal(fi.X[15, 3:], [1.0, 0.0])
    assert np.isfinite(fi.X).all()
    pd.testing.assert_frame_equal(df, df_copy)
    pd.testing.assert_frame_equal(t.frame, frame_copy)


def test_rows_without_attributes_left_out():
    _df, t = _numeric_table(n=10)
    vol = np.arange(0, 14, dtype=np.uint16)  # ids 1..13: 11..13 have no row
    with pytest.warns(SegmentTableWarning, match="no row in the table"):
        a = t.align(vol)
    with _no_warnings():
        fm = a.feature_matrix()
    np.testing.assert_array_equal(fm.ids, np.arange(1, 11))
    np.testing.assert_allclose(fm.X, t.feature_matrix().X)
    # impute never invents attributes for them either
    with _no_warnings():
        fi = a.feature_matrix(nan_policy="impute")
    assert fi.X.shape == (10, 3)


def test_constructor_validation():
    with pytest.raises(SegmentTableError, match="frame has 1 rows but ids has 2"):
        SegmentTable([1, 2], pd.DataFrame({"a": [1]}))
    with pytest.raises(SegmentTableError, match="contains 0"):
        SegmentTable([0, 2], pd.DataFrame({"a": [1, 2]}))
    with pytest.raises(SegmentTableError, match="has_attributes must be a boolean"):
        SegmentTable([1, 2], pd.DataFrame({"a": [1, 2]}), has_attributes=[1, 0])
    t = SegmentTable(np.array([9, 4], dtype=np.int64), pd.DataFrame({"a": [9.0, 4.0]}))
    assert t.ids.tolist() == [4, 9] and t.column("a").tolist() == [4.0, 9.0]


def test_real_data_table_round_trip():
    labels = np.load(DATA / "plantseg_1135_mini.npz")["labels"]
    ids = label_ids(labels)
    counts = np.bincount(labels.ravel())[ids]
    df = pd.DataFrame({"label": ids[5:], "voxels": counts[5:]})
    extra = pd.DataFrame({"label": [60000], "voxels": [1]})
    with pytest.warns(SegmentTableWarning) as rec:
        t = read_table(pd.concat([df, extra]), labels=labels)
    assert len(rec) == 2
    np.testing.assert_array_equal(t.ids, ids)
    assert t.has_attributes.tolist() == [False] * 5 + [True] * (ids.size - 5)
    np.testing.assert_array_equal(t.column("voxels")[5:], counts[5:])


def test_csv_written_with_index_and_duplicate_columns(tmp_path):
    df = _table_df()
    df.to_csv(tmp_path / "with_index.csv")  # pandas writes an unnamed index column
    t = read_table(tmp_path / "with_index.csv")
    assert t.columns == ["volume", "count", "tissue", "flag"]
    np.testing.assert_array_equal(t.ids, np.sort(df["label"].to_numpy()))
    dup = pd.DataFrame([[1, 2.0, 3.0]], columns=["label", "a", "a"])
    with pytest.raises(SegmentTableError, match="duplicate column names: a"):
        SegmentTable.from_dataframe(dup)


@settings(max_examples=40, deadline=None)
@given(
    values=st.lists(
        st.tuples(
            st.one_of(st.floats(-1e6, 1e6), st.just(np.nan), st.just(np.inf)),
            st.one_of(st.integers(-1000, 1000).map(float), st.just(np.nan)),
        ),
        min_size=3,
        max_size=25,
    )
)
def test_drop_policy_property(values):
    """Dropping equals z-scoring the complete rows with numpy."""
    raw = np.array(values, dtype=float)
    n = raw.shape[0]
    assume(np.isfinite(raw).any(axis=0).all())  # else that column is excluded instead
    df = pd.DataFrame({"label": np.arange(n, 0, -1), "a": raw[:, 0], "b": raw[:, 1]})
    t = SegmentTable.from_dataframe(df)  # sorted: table row i is raw row n - 1 - i
    raw = raw[::-1]
    complete = np.isfinite(raw).all(axis=1)
    good = raw[complete]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        if complete.sum() < 3:
            with pytest.raises(SegmentTableError, match="at least 3 segments"):
                t.feature_matrix()
            return
        std = good.std(axis=0)
        usable = [j for j in range(2) if np.ptp(good[:, j]) > 0 and std[j] > 0]
        if not usable:
            with pytest.raises(SegmentTableError, match="constant"):
                t.feature_matrix()
            return
        fm = t.feature_matrix()
    assert fm.names == [["a", "b"][j] for j in usable]
    np.testing.assert_array_equal(fm.rows, np.flatnonzero(complete))
    np.testing.assert_array_equal(fm.ids, np.flatnonzero(complete) + 1)
    expect = (good[:, usable] - good[:, usable].mean(0)) / std[usable]
    np.testing.assert_allclose(fm.X, expect, rtol=1e-9, atol=1e-9)


def test_import_is_light():
    """The table module imports neither Qt, napari, vispy nor the heavy projections."""
    import subprocess
    import sys

    code = (
        "import sys, napari_volume_puzzle.data.table, napari_volume_puzzle._napari.reader\n"
        "heavy = {'napari', 'vispy', 'qtpy', 'PyQt6', 'PyQt5', 'sklearn', 'umap', 'numba'}\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_file_without_an_id_column_warns_that_row_numbers_are_ids(tmp_path):
    (tmp_path / "noid.csv").write_text("a,b\n0.0,1\n0.5,2\n1.5,3\n")
    with pytest.warns(SegmentTableWarning, match="no 'label' or 'index' column.*label_column=") as rec:
        t = read_table(tmp_path / "noid.csv")
    assert len(rec) == 1  # once, naming the file (not a second time as "the DataFrame")
    assert str(rec[0].message).startswith(repr(str(tmp_path / "noid.csv")))
    assert t.ids.tolist() == [1, 2]  # row 0 = background, row i = label i: the fallback
    # "label;a" read with the default comma separator is refused instead (one column)
    (tmp_path / "semi.csv").write_text("label;a\n1;0.5\n2;1.5\n")
    pd.DataFrame({"a": [1.0, 2.0, 3.0]}).to_parquet(tmp_path / "noid.parquet")
    with pytest.warns(SegmentTableWarning, match="no 'label' or 'index' column"):
        read_table(tmp_path / "noid.parquet")
    (tmp_path / "ok.csv").write_text("label,a\n1,0.5\n2,1.5\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", SegmentTableWarning)
        assert read_table(tmp_path / "ok.csv").ids.tolist() == [1, 2]
        assert read_table(tmp_path / "semi.csv", sep=";").ids.tolist() == [1, 2]


def test_big_endian_label_volumes():
    rng = np.random.default_rng(3)
    native = rng.integers(0, 7, (5, 6, 7)).astype(np.uint32)
    native.flat[0] = 9
    swapped = native.astype(">u4")
    np.testing.assert_array_equal(label_ids(swapped), np.unique(native)[1:].astype(np.uint64))
    t = SegmentTable.from_dataframe(pd.DataFrame({"label": [1, 2, 9], "a": [1.0, 2.0, 3.0]}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        got = t.align(swapped)
    assert got.ids.tolist() == sorted(set(native.ravel().tolist()) - {0})
    assert swapped.dtype == np.dtype(">u4")  # the caller's array untouched


# ------------------------------------------------------- reading columns as meant


def _messages(rec) -> list[str]:
    return [str(w.message) for w in rec if issubclass(w.category, SegmentTableWarning)]


def test_numbers_stored_as_text_become_numeric():
    df = pd.DataFrame(
        {
            "label": [1, 2, 3, 4],
            "spaces": [" 12 ", "3.5", "\t-7e2 ", "+.25"],
            "ints": [" 1", "2 ", "-30", "18"],
            "big": ["18446744073709551615", "1", "2", "3"],  # exact, not through float64
            "thousands": ["1,234,567.5", "12,000", "-3.5", "7"],
            "objects": [1, 2.5, "3", "inf"],  # Python numbers and text mixed
            "text": ["a", "b", "a", "c"],
        }
    )
    with _no_warnings():
        t = SegmentTable.from_dataframe(df)
    assert t.numeric_columns == ["spaces", "ints", "big", "thousands", "objects"]
    assert t.categorical_columns == ["text"]
    assert t.column("spaces").tolist() == [12.0, 3.5, -700.0, 0.25]
    assert t.frame["ints"].dtype == np.int64 and t.frame["ints"].tolist() == [1, 2, -30, 18]
    assert t.frame["big"].dtype == np.uint64 and int(t.frame["big"].iloc[0]) == 2**64 - 1
    assert t.column("thousands").tolist() == [1234567.5, 12000.0, -3.5, 7.0]
    assert t.column("objects").tolist() == [1.0, 2.5, 3.0, np.inf]
    # the same from a string dtype column, with a missing cell: nullable integers stay exact
    s = pd.DataFrame({"label": [1, 2, 3], "n": pd.array([str(2**62 + 1), None, "5"], dtype="string")})
    with _no_warnings():
        t = SegmentTable.from_dataframe(s)
    assert t.numeric_columns == ["n"] and t.frame["n"].dtype == pd.Int64Dtype()
    assert int(t.frame["n"].iloc[0]) == 2**62 + 1 and t.frame["n"].isna().tolist() == [False, True, False]


def test_decimal_comma_and_the_per_column_style():
    df = pd.DataFrame(
        {
            "label": [1, 2, 3],
            "comma": ["1,5", "2", "-0,25"],  # "1,5" proves a decimal comma
            "grouped": ["1.234,5", "1,234", "7"],  # "1.234,5" proves it: "1,234" is 1.234
            "thousands": ["1,234.5", "1,234", "7"],  # "1,234.5" proves thousands: 1234
            "ambiguous": ["1,234", "2,500", "7"],  # no proof, no hint: thousands
            "dots": ["1.234", "2.5", "7"],
        }
    )
    with _no_warnings():
        t = SegmentTable.from_dataframe(df)
    assert t.column("comma").tolist() == [1.5, 2.0, -0.25]
    assert t.column("grouped").tolist() == [1234.5, 1.234, 7.0]
    assert t.column("thousands").tolist() == [1234.5, 1234.0, 7.0]
    assert t.frame["ambiguous"].dtype == np.int64 and t.frame["ambiguous"].tolist() == [1234, 2500, 7]
    assert t.column("dots").tolist() == [1.234, 2.5, 7.0]
    with _no_warnings():
        hinted = SegmentTable.from_dataframe(df, decimal_comma=True)
    assert hinted.column("ambiguous").tolist() == [1.234, 2.5, 7.0]
    assert hinted.column("thousands").tolist() == [1234.5, 1234.0, 7.0]  # proven: the hint is not used


def test_european_and_comma_csv_files(tmp_path):
    # a ';' file from a European spreadsheet: decimal commas, ambiguous values read as such
    (tmp_path / "eu.csv").write_text(
        "label;size;mass;count;kind\n1;1,5;1,234;1.234;a\n2;2,25;2,5;#DIV/0!;b\n3;3;-1,75;12;a\n"
    )
    with pytest.warns(SegmentTableWarning) as rec:
        eu = read_table(tmp_path / "eu.csv", sep=";")
    assert _messages(rec) == [
        "column 'count': 1 value(s) marking a missing or failed cell became NaN ('#DIV/0!'); "
        "the other values are read as numbers"
    ]
    assert eu.numeric_columns == ["size", "mass", "count"] and eu.categorical_columns == ["kind"]
    assert eu.column("size").tolist() == [1.5, 2.25, 3.0]
    assert eu.column("mass").tolist() == [1.234, 2.5, -1.75]
    np.testing.assert_array_equal(eu.column("count"), [1234.0, np.nan, 12.0])  # dot thousands
    # a comma file: thousands separators come quoted, and "1,234" means 1234 there
    (tmp_path / "us.csv").write_text('label,mass,area\n1,"1,234",1.5\n2,"2,500,000.25",#REF!\n3,7,"1,000"\n')
    with pytest.warns(SegmentTableWarning, match="column 'area': 1 value.*became NaN \\('#REF!'\\)"):
        us = read_table(tmp_path / "us.csv")
    assert us.column("mass").tolist() == [1234.0, 2500000.25, 7.0]
    np.testing.assert_array_equal(us.column("area"), [1.5, np.nan, 1000.0])
    # the same ambiguous column through a ';' file and a ',' file
    (tmp_path / "amb_semi.csv").write_text("label;v\n1;1,234\n2;#VALUE!\n3;2,5\n4;3,125\n")
    (tmp_path / "amb_semi2.csv").write_text("label;v\n1;1,234\n2;#VALUE!\n3;2,500\n")
    (tmp_path / "amb_comma.csv").write_text('label,v\n1,"1,234"\n2,#VALUE!\n3,"2,500"\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        assert read_table(tmp_path / "amb_semi.csv", sep=";").column("v").tolist()[::2] == [1.234, 2.5]
        assert read_table(tmp_path / "amb_semi2.csv", sep=";").column("v").tolist()[::2] == [1.234, 2.5]
        assert read_table(tmp_path / "amb_comma.csv").column("v").tolist()[::2] == [1234.0, 2500.0]
        # decimal="," says the same as sep=";"
        got = read_table(tmp_path / "amb_comma.csv", decimal=",").column("v").tolist()
        assert got[::2] == [1.234, 2.5]


MISSING = ["#DIV/0!", "#N/A", "#VALUE!", "#REF!", "#NUM!", "#NAME?", "#NULL!", "n/a", "N/A", "NA", "na"]
MISSING += ["NaN", "nan", "null", "NULL", "None", "none", "-", "--", "?", "", "  ", " #div/0! "]


def test_error_and_missing_tokens_become_nan_with_a_count():
    n = len(MISSING)
    values = [f"{k}.5" for k in range(n)] + MISSING
    df = pd.DataFrame({"label": np.arange(1, 2 * n + 1), "v": values, "w": [str(k) for k in range(2 * n)]})
    with pytest.warns(SegmentTableWarning) as rec:
        t = SegmentTable.from_dataframe(df)
    (msg,) = _messages(rec)
    assert msg.startswith(f"column 'v': {n} value(s) marking a missing or failed cell became NaN ('#DIV/0!', '#N/A'")
    assert t.numeric_columns == ["v", "w"]
    got = t.column("v")
    np.testing.assert_array_equal(got[:n], np.arange(n) + 0.5)
    assert np.isnan(got[n:]).all()
    # every token on its own, next to numbers
    for token in MISSING:
        df = pd.DataFrame({"label": [1, 2, 3], "v": ["1", token, "2"]})
        with pytest.warns(SegmentTableWarning, match="column 'v': 1 value\\(s\\)"):
            t = SegmentTable.from_dataframe(df)
        assert t.numeric_columns == ["v"], token
        assert t.frame["v"].isna().tolist() == [False, True, False], token


def test_mostly_numbers_with_other_text_stay_categorical_with_a_warning():
    values = ["1.5", "2", "3", "n/a", "abc", "4", "5 kg", "6", "abc"]
    df = pd.DataFrame({"label": np.arange(1, 10), "v": values})
    with pytest.warns(SegmentTableWarning) as rec:
        t = SegmentTable.from_dataframe(df)
    assert _messages(rec) == [
        "column 'v' looks numeric but stays categorical: 3 of its 8 values are not numbers: 'abc', '5 kg'"
    ]
    assert t.numeric_columns == [] and t.categorical_columns == ["v"]
    assert t.frame["v"].tolist() == values  # kept as written
    # numbers in two styles: the style of the majority, the others named
    df = pd.DataFrame({"label": [1, 2, 3, 4], "v": ["1,5", "2,25", "3", "4.5"]})
    with pytest.warns(SegmentTableWarning, match="1 of its 4 values are not numbers \\(the others are numbers with a"):
        t = SegmentTable.from_dataframe(df)
    assert t.categorical_columns == ["v"]
    # mostly text: categorical without a warning; all tokens / blanks: left as they are
    df = pd.DataFrame(
        {
            "label": [1, 2, 3, 4],
            "words": ["a", "b", "1", "c"],
            "blank": ["", "n/a", "-", None],
            "flags": [True, False, None, True],
        }
    )
    with _no_warnings():
        t = SegmentTable.from_dataframe(df)
    assert t.categorical_columns == ["words", "blank", "flags"]
    assert t.frame["blank"].tolist()[:3] == ["", "n/a", "-"]


def test_numbers_as_text_in_parquet(tmp_path):
    df = pd.DataFrame({"label": np.array([3, 1, 2], dtype=np.uint64), "v": ["1,5", "#N/A", " 2 "]})
    df.to_parquet(tmp_path / "t.parquet")
    with pytest.warns(SegmentTableWarning, match="column 'v': 1 value"):
        t = read_table(tmp_path / "t.parquet")
    np.testing.assert_array_equal(t.column("v"), [np.nan, 2.0, 1.5])


def test_dates_complex_numbers_and_containers_are_excluded(tmp_path):
    n = 4
    df = pd.DataFrame(
        {
            "label": [4, 3, 2, 1],
            "when": pd.date_range("2020-01-01", periods=n),
            "when_tz": pd.date_range("2020-01-01", periods=n, tz="UTC"),
            "took": pd.to_timedelta(np.arange(n), unit="s"),
            "period": pd.period_range("2020-01", periods=n, freq="M"),
            "date_objects": pd.Series([pd.Timestamp(0), None, pd.Timestamp(1), pd.Timestamp(2)], dtype=object),
            "z": np.arange(n) * (1 + 1j),
            "z_objects": pd.Series([1 + 2j, 3, None, 4], dtype=object),
            "lists": [[1, 2], [3], [], [4]],
            "one_list": pd.Series([1.0, 2.0, [3.0], 4.0], dtype=object),
            "dicts": [{"a": 1}, {}, None, {"b": 2}],
            "sets": [{1}, set(), {2}, {3}],
            "tuples": [(1, 2), (3,), (), (4,)],
            "arrays": [np.zeros(2), np.ones(3), None, np.zeros(1)],
            "x": [1.0, 2.0, 3.0, 4.0],
            "kind": ["a", "b", "a", "b"],
        }
    )
    with pytest.warns(SegmentTableWarning) as rec:
        t = SegmentTable.from_dataframe(df)
    (msg,) = _messages(rec)
    gone = [c for c in df.columns if c not in ("label", "x", "kind")]
    assert msg == (
        "columns excluded (not usable as segment attributes): 'when', 'when_tz', 'took', 'period', "
        "'date_objects' (dates or times: convert them to numbers, e.g. seconds, to use them); 'z', "
        "'z_objects' (complex numbers: use their real part, imaginary part or magnitude as columns); "
        "'lists', 'one_list', 'dicts', 'sets', 'tuples', 'arrays' (lists, dicts, sets, tuples or arrays "
        "in its cells: one value per cell is needed)"
    )
    assert list(t.excluded_columns) == gone
    assert t.excluded_columns["z"].startswith("complex numbers")
    assert t.excluded_columns["z_objects"].startswith("complex numbers")
    assert t.excluded_columns["one_list"].startswith("lists, dicts, sets, tuples or arrays")
    assert t.excluded_columns["date_objects"].startswith("dates or times")
    assert t.numeric_columns == ["x"] and t.categorical_columns == ["kind"] and t.columns == ["x", "kind"]
    assert repr(t).endswith(f"excluded={gone})")
    with pytest.raises(TypeError):
        t.excluded_columns["x"] = "no"  # read-only
    with pytest.raises(SegmentTableError, match="unknown column 'lists'"):
        t.feature_matrix(["x", "lists"])
    # alignment keeps the record (and does not warn again about it)
    with pytest.warns(SegmentTableWarning, match="no row in the table") as rec:
        a = t.align(np.array([1, 2, 3, 4, 5]))
    assert dict(a.excluded_columns) == dict(t.excluded_columns) and len(rec) == 1
    # a Parquet list column arrives as arrays in object cells
    pd.DataFrame({"label": [1, 2], "lists": [[1, 2], [3]], "x": [1.0, 2.0]}).to_parquet(tmp_path / "l.parquet")
    with pytest.warns(SegmentTableWarning, match="'lists' \\(lists, dicts"):
        p = read_table(tmp_path / "l.parquet")
    assert p.columns == ["x"] and list(p.excluded_columns) == ["lists"]


def test_the_input_dataframe_is_not_modified():
    def make() -> pd.DataFrame:
        return pd.DataFrame(
            {
                "label": ["3", " 1", "2"],
                "num_text": ["1,5", "#DIV/0!", " 2 "],
                "thousands": ["1,234.5", "2", "3"],
                "words": ["a", "b", "a"],
                "objects": np.array([1, "2.5", None], dtype=object),
                "lists": [[1], [2, 3], []],
                "when": pd.date_range("2020-01-01", periods=3),
                "x": [0.5, 1.5, 2.5],
            },
            index=[10, 11, 12],
        )

    df, expect = make(), make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        t = SegmentTable.from_dataframe(df)
    pd.testing.assert_frame_equal(df, expect)
    assert df["lists"].tolist() == [[1], [2, 3], []]
    assert t.numeric_columns == ["num_text", "thousands", "objects", "x"]


# --------------------------------------------------------------- one-hot cap


def test_onehot_is_capped_for_many_levels_and_mostly_unique_columns():
    rng = np.random.default_rng(5)
    n = 200
    df = pd.DataFrame(
        {
            "label": np.arange(1, n + 1),
            "x": rng.normal(size=n),
            "many": [f"level {k % 60}" for k in range(n)],  # 60 levels > 50
            "few": rng.choice(["a", "b", "c"], n),
            "fifty": [f"l{k % 50}" for k in range(n)],  # 50 levels: kept
        }
    )
    t = SegmentTable.from_dataframe(df)
    with pytest.warns(SegmentTableWarning) as rec:
        fm = t.feature_matrix()
    (msg,) = _messages(rec)
    assert "too many levels for one-hot encoding" in msg and "MAX_ONEHOT_LEVELS = 50" in msg
    assert "'many' (60 levels)" in msg and "'fifty'" not in msg
    assert [c for c in fm.names if "=" not in c] == ["x"]
    assert sum(name.startswith("few=") for name in fm.names) == 3
    assert sum(name.startswith("fifty=") for name in fm.names) == 50
    assert not any(name.startswith("many=") for name in fm.names)
    # ordinal is not capped
    with _no_warnings():
        fo = t.feature_matrix(categorical="ordinal")
    assert fo.names == ["x", "many", "few", "fifty"]
    # mostly unique (more than half of >= 20 segments distinct), few levels in all
    df = pd.DataFrame({"label": np.arange(1, 31), "x": np.arange(30.0), "id": [f"c{k % 16}" for k in range(30)]})
    with pytest.warns(SegmentTableWarning, match="'id' \\(16 levels\\)"):
        assert SegmentTable.from_dataframe(df).feature_matrix().names == ["x"]
    # a tiny table with distinct categories is not affected
    tiny = pd.DataFrame({"label": [1, 2, 3, 4], "x": [1.0, 2, 3, 5], "t": ["a", "b", "c", "d"]})
    with _no_warnings():
        assert SegmentTable.from_dataframe(tiny).feature_matrix().names == ["x", "t=a", "t=b", "t=c", "t=d"]


def test_free_text_column_of_20000_rows_is_excluded_quickly():
    import time

    n = 20_000
    rng = np.random.default_rng(6)
    words = np.array(["cell", "near", "edge", "bright", "dim", "split", "merged", "check"])
    notes = [" ".join(ws) + f" #{k}" for k, ws in enumerate(rng.choice(words, (n, 4)))]
    df = pd.DataFrame({"label": np.arange(1, n + 1), "x": rng.normal(size=n), "y": rng.normal(size=n), "note": notes})
    t0 = time.perf_counter()
    t = SegmentTable.from_dataframe(df)
    assert t.categorical_columns == ["note"]
    with pytest.warns(SegmentTableWarning, match=f"'note' \\({n} levels\\)"):
        fm = t.feature_matrix()
    assert time.perf_counter() - t0 < 10  # was 70 s and 1.5 GB at 5,000 rows before the cap
    assert fm.names == ["x", "y"] and fm.X.shape == (n, 2)
    # asked for explicitly and nothing else left: the error says why
    with pytest.warns(SegmentTableWarning), pytest.raises(SegmentTableError) as info:
        t.feature_matrix(["note"])
    assert str(info.value) == (
        "no usable columns: too many levels for one-hot encoding (more than MAX_ONEHOT_LEVELS = 50 levels, "
        f"or more distinct values than half of the {n} segments): 'note' ({n} levels)"
    )


# ---------------------------------------------------------- ids from row numbers


def test_a_dataframe_without_an_id_column_warns_like_a_file():
    df = pd.DataFrame({"a": [0.0, 1.5, 2.5], "b": ["x", "y", "z"]})
    with pytest.warns(SegmentTableWarning) as rec:
        t = SegmentTable.from_dataframe(df)
    assert _messages(rec) == [
        "the DataFrame has no 'label' or 'index' column (columns: a, b); row i is taken as segment id i. "
        "Pass label_column= to name the id column"
    ]
    assert t.ids.tolist() == [1, 2]
    # napari's convention said explicitly (the widget's features), or an id column: no warning
    with _no_warnings():
        assert SegmentTable.from_dataframe(df, row_ids_ok=True).ids.tolist() == [1, 2]
        assert SegmentTable.from_dataframe(df.assign(index=[5, 6, 7])).ids.tolist() == [5, 6, 7]
        assert SegmentTable.from_dataframe(df.set_index(pd.Index([4, 5, 6], name="label"))).ids.tolist() == [4, 5, 6]
        assert SegmentTable.from_dataframe(df.assign(seg=[7, 8, 9]), label_column="seg").ids.tolist() == [7, 8, 9]
    # read_table of a DataFrame and the pipeline's DataFrame input warn the same
    with pytest.warns(SegmentTableWarning, match="^the DataFrame has no 'label'"):
        read_table(df)


# ------------------------------------------------------------- CSV separators


@pytest.mark.parametrize(("sep", "shown"), [(";", "';'"), ("\t", "'\\t'"), ("|", "'|'")])
def test_a_single_column_header_with_another_separator_is_refused(tmp_path, sep, shown):
    path = tmp_path / "cells.csv"
    path.write_text(sep.join(["label", "size", "kind"]) + "\n" + sep.join(["1", "2,5", "a"]) + "\n")
    with pytest.raises(SegmentTableError) as info:
        read_table(path)
    msg = str(info.value)
    assert msg.startswith(repr(str(path)))
    assert f"contains {shown}" in msg and msg.endswith(f"pass sep={shown}")
    with pytest.raises(SegmentTableError, match="pass sep="):
        SegmentTable.from_csv(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        assert read_table(path, sep=sep).ids.tolist() == [1]


def test_tsv_with_semicolons_and_genuine_one_column_files(tmp_path):
    (tmp_path / "t.tsv").write_text("label;a\n1;0.5\n")
    with pytest.raises(SegmentTableError, match="t.tsv.*separator '\\\\t'.*contains ';'.*pass sep=';'"):
        read_table(tmp_path / "t.tsv")
    # one column and no other separator: fine (the ids are the one column)
    (tmp_path / "ids.csv").write_text("label\n3\n1\n")
    with _no_warnings():
        assert read_table(tmp_path / "ids.csv").ids.tolist() == [1, 3]
    # a separator given explicitly is trusted
    (tmp_path / "name.csv").write_text("a;b\n1\n2\n")
    with pytest.warns(SegmentTableWarning, match="no 'label' or 'index' column"):
        assert read_table(tmp_path / "name.csv", sep=",").columns == ["a;b"]


def test_latin1_file_errors_name_the_file_and_suggest_an_encoding(tmp_path):
    path = tmp_path / "caf\u00e9s.csv"
    path.write_bytes("label,name,v\n1,caf\u00e9,1.5\n2,th\u00e9,2.5\n".encode("latin-1"))
    for read in (SegmentTable.from_csv, read_table):
        with pytest.raises(SegmentTableError) as info:
            read(path)
        msg = str(info.value)
        assert msg.startswith(repr(str(path))) and "is not UTF-8 text" in msg and "pass encoding=" in msg
    t = read_table(path, encoding="latin-1")
    assert t.frame["name"].tolist() == ["caf\u00e9", "th\u00e9"]
