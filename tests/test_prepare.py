"""The attribute-preparation stage: each rule against an independent computation, the
overrides, the property that transforms keep order and inputs stay untouched, and its
place in the pipeline (result, JSON, method="axes", small tables)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import napari_volume_puzzle as vp
from napari_volume_puzzle.auto.params import LEGACY_PREPARATION, AutoParams
from napari_volume_puzzle.data.prepare import (
    DUPLICATE_THRESHOLD,
    SKEW_THRESHOLD,
    TAIL_RATIO,
    apply_transform,
    is_position,
    prepare_attributes,
)
from napari_volume_puzzle.data.table import SegmentTable, SegmentTableError


def skew(x):
    """Sample skewness, written out independently of the module's helper."""
    x = np.asarray(x, float)
    d = x - x.mean()
    return np.mean(d**3) / np.mean(d**2) ** 1.5


def table_of(**cols):
    n = len(next(iter(cols.values())))
    return SegmentTable.from_dataframe(pd.DataFrame({"label": np.arange(1, n + 1), **cols}))


@pytest.fixture
def rng():
    return np.random.default_rng(42)


# ------------------------------------------------------------------------- the rules


@pytest.mark.parametrize("scale", [1.0, 1e-200, 1e200, 1e-300])
def test_skewness_kernel_against_the_plain_formula(rng, scale):
    """The module's skewness (a numba kernel, scaled by a power of two beyond 2^+-60)
    equals the numpy formula on heavy-tailed, symmetric and tiny columns at any magnitude,
    and is 0 for constant and too short columns."""
    from napari_volume_puzzle.data.prepare import _skew

    for x in (rng.lognormal(0.0, 1.5, 100_001), rng.normal(size=5000), -rng.exponential(size=777), np.arange(3.0)):
        want = skew(x)  # at scale 1, where the plain formula stays inside float64
        assert _skew(x * scale) == pytest.approx(want, rel=1e-9, abs=1e-12), (scale, x.size)
    assert _skew(np.full(50, 3.0 * scale)) == 0.0
    assert _skew(np.array([1.0, 2.0]) * scale) == 0.0


def test_tail_ratio_against_the_plain_formula(rng):
    """std / (IQR / 1.349...), its standard deviation from the moments kernel, equals numpy's."""
    from napari_volume_puzzle.data.prepare import _tail_ratio

    for x in (rng.lognormal(0.0, 2.0, 200_001), rng.normal(size=999), np.r_[np.zeros(90), 1e6 * np.ones(10)]):
        q25, q75 = np.percentile(x, [25.0, 75.0])
        want = x.std() / ((q75 - q25) / 1.3489795003921634) if q75 > q25 else np.inf
        assert _tail_ratio(x) == pytest.approx(want, rel=1e-9), x.size
    assert _tail_ratio(np.full(20, 7.0)) == 1.0  # constant: neither spread


def test_heavy_right_tail_is_logged_and_the_matrix_is_its_zscore(rng):
    size = rng.lognormal(5.0, 2.0, 800)  # skewness far above 1
    shape = rng.normal(0.0, 1.0, 800)
    fm, prep = prepare_attributes(table_of(size=size, shape=shape))
    assert skew(size) > SKEW_THRESHOLD and abs(skew(shape)) < SKEW_THRESHOLD
    assert prep["size"].transform == "log" and prep["size"].formula == "log10(x)"
    assert prep["shape"].transform == "none" and prep["shape"].formula == "x"
    assert prep["size"].skew == pytest.approx(skew(size)) and prep["size"].skew_after == pytest.approx(
        skew(np.log10(size))
    )
    ls = np.log10(size)
    np.testing.assert_allclose(fm.X[:, fm.names.index("size")], (ls - ls.mean()) / ls.std(), atol=1e-12)
    np.testing.assert_allclose(fm.X[:, fm.names.index("shape")], (shape - shape.mean()) / shape.std(), atol=1e-12)


def test_zeros_get_a_started_log_and_negatives_asinh(rng):
    counts = np.floor(rng.lognormal(2.0, 1.5, 600))  # non-negative with zeros
    assert (counts == 0).any() and counts.min() == 0
    signed = np.concatenate([rng.normal(0, 1, 590), rng.uniform(50, 200, 10)])  # right tail, both signs
    assert skew(signed) > SKEW_THRESHOLD and signed.min() < 0
    _, prep = prepare_attributes(table_of(counts=counts, signed=signed))
    c = counts[counts > 0].min() / 2
    assert prep["counts"].formula == f"log10(x + {c:.6g})"
    assert prep["signed"].transform == "asinh"
    s = np.median(np.abs(signed[signed != 0]))
    assert prep["signed"].formula == f"asinh(x / {s:.6g})"


def test_transform_kept_only_when_it_lowers_the_skew(rng):
    # left-skewed: never transformed
    left = -rng.lognormal(0.0, 1.0, 500) + 100
    # right-skewed but log makes it worse: a few huge values on a narrow positive base
    worse = np.concatenate([np.full(495, 1000.0) + rng.normal(0, 1, 495), np.full(5, 5000.0)])
    _, prep = prepare_attributes(table_of(left=left, worse=worse))
    assert skew(left) < -SKEW_THRESHOLD and prep["left"].transform == "none"
    assert "left-skewed" in prep["left"].reason
    assert skew(worse) > SKEW_THRESHOLD and abs(skew(np.log10(worse))) > abs(skew(worse)) / 2
    assert prep["worse"].transform == "none" and "would not lower" in prep["worse"].reason


@pytest.mark.parametrize(
    "name,expected",
    [
        ("centroid_z", True),
        ("centroid-0", True),
        ("bbox-3", True),
        ("weighted_centroid-1", True),
        ("CenterOfMassX", True),
        ("center_x", True),
        ("x", True),
        ("Z_um", True),
        ("pos_y", True),
        ("extent_z", False),
        ("voxel_count", False),
        ("orientation_x", False),
        ("complexity", False),
        ("max_intensity", False),
        ("xylem_fraction", False),
    ],
)
def test_position_names(name, expected):
    assert is_position(name) is expected


def test_positions_left_out_unless_overridden(rng):
    n = 300
    t = table_of(centroid_x=rng.uniform(0, 99, n), area=rng.normal(5, 1, n), depth=rng.normal(0, 1, n))
    fm, prep = prepare_attributes(t)
    assert fm.names == ["area", "depth"] and "position" in prep.excluded["centroid_x"]
    # listing it in columns does not bring it back: exclude_positions is the override
    fm, _ = prepare_attributes(t, ["centroid_x", "area"])
    assert fm.names == ["area"]
    fm, _ = prepare_attributes(t, exclude_positions=False)
    assert fm.names == ["centroid_x", "area", "depth"]
    fm, prep = prepare_attributes(t, exclude_positions=["depth"])  # the user says which
    assert fm.names == ["centroid_x", "area"] and list(prep.excluded) == ["depth"]
    with pytest.raises(SegmentTableError, match="exclude_positions names unknown"):
        prepare_attributes(t, exclude_positions=["nope"])


def test_near_duplicates_dropped_naming_the_kept_one(rng):
    n = 400
    a = rng.normal(0, 1, n)
    t = table_of(a=a, a_in_mm=a * 1000 + rng.normal(0, 1e-3, n), b=a + rng.normal(0, 0.5, n), c=-a)
    fm, prep = prepare_attributes(t)
    r_b = abs(np.corrcoef(a, t.column("b"))[0, 1])
    assert r_b < DUPLICATE_THRESHOLD
    assert fm.names == ["a", "b"]
    assert prep["a_in_mm"].reason.startswith("near-duplicate of 'a' (|r| = 1.000")
    assert prep["c"].reason.startswith("near-duplicate of 'a'")  # |r|: anti-correlated too
    fm, _ = prepare_attributes(t, duplicate_threshold=None)
    assert fm.names == ["a", "a_in_mm", "b", "c"]
    with pytest.raises(ValueError, match="duplicate_threshold"):
        prepare_attributes(t, duplicate_threshold=1.5)


def test_duplicates_are_judged_after_the_transform(rng):
    size = rng.lognormal(3, 1.5, 500)
    # exp-related, not linearly: |r| of the raw values is low, of the logs exactly 1
    t = table_of(size=size, size_squared=size**2)
    assert abs(np.corrcoef(size, size**2)[0, 1]) < DUPLICATE_THRESHOLD
    _, prep = prepare_attributes(t)
    assert not prep["size_squared"].used and "near-duplicate of 'size'" in prep["size_squared"].reason


def test_robust_scaling_where_outliers_dominate(rng):
    bulk = rng.normal(0, 1, 990)
    spiky = np.concatenate([bulk, np.full(10, 60.0)])  # symmetric-ish bulk, far outliers
    plain = rng.normal(0, 1, 1000)
    t = table_of(spiky=spiky, plain=plain)
    fm, prep = prepare_attributes(t, transform="none")
    q25, q50, q75 = np.percentile(spiky, [25, 50, 75])
    assert spiky.std() / ((q75 - q25) / 1.3489795003921634) > TAIL_RATIO
    assert prep["spiky"].scaling == "robust" and prep["plain"].scaling == "zscore"
    np.testing.assert_allclose(fm.X[:, 0], (spiky - q50) / ((q75 - q25) / 1.3489795003921634), atol=1e-12)
    fm, prep = prepare_attributes(t, transform="none", scalings={"spiky": "zscore"})
    assert prep["spiky"].scaling == "zscore"
    np.testing.assert_allclose(fm.X[:, 0], (spiky - spiky.mean()) / spiky.std(), atol=1e-12)
    fm, prep = prepare_attributes(t, transform="none", standardize=None)
    np.testing.assert_array_equal(fm.X[:, 0], spiky)


def test_overrides_and_bad_options(rng):
    size = rng.lognormal(5.0, 2.0, 200)
    t = table_of(size=size, other=rng.normal(size=200))
    _, prep = prepare_attributes(t, transforms={"size": "none"})
    assert prep["size"].transform == "none" and "asked for" in prep["size"].reason
    _, prep = prepare_attributes(t, transform="asinh")
    assert prep["other"].transform == "asinh" and prep["size"].transform == "asinh"
    for kw, match in [
        ({"transform": "sqrt"}, "transform must be one of"),
        ({"transforms": {"size": "exp"}}, r"transforms\['size'\] must be one of"),
        ({"transforms": {"nope": "log"}}, "'nope' is not a column"),
        ({"scalings": {"size": "minmax"}}, r"scalings\['size'\]"),
        ({"standardize": "minmax"}, "standardize must be one of"),
        ({"transforms": {"other": "log"}}, "column 'other': transform 'log' needs non-negative"),
    ]:
        with pytest.raises(SegmentTableError, match=match):
            prepare_attributes(t, **kw)


def test_categorical_and_constant_columns_are_listed(rng):
    n = 120
    t = table_of(kind=rng.choice(["a", "b", "c"], n), flat=np.ones(n), x1=rng.normal(size=n))
    with pytest.warns(UserWarning, match="constant"):
        fm, prep = prepare_attributes(t)
    assert prep["kind"].used and prep["kind"].scaling == "onehot"
    assert not prep["flat"].used and "constant" in prep["flat"].reason
    assert fm.names[:3] == ["kind=a", "kind=b", "kind=c"]
    assert [d.name for d in prep.decisions] == ["kind", "flat", "x1"]  # table order
    text = str(prep)
    assert text.splitlines()[0].split()[:5] == ["attribute", "used", "transform", "scaling", "reason"]
    assert len(text.splitlines()) == 4
    frame = prep.to_frame()
    assert list(frame["name"]) == ["kind", "flat", "x1"] and list(frame["used"]) == [True, False, True]


@pytest.mark.parametrize("unit", [1e-310, 1.0, 1e300])
def test_correlations_at_any_magnitude(rng, unit):
    """Subnormal and huge columns too: |r| is scale-free (no overflow to inf or NaN)."""
    from napari_volume_puzzle.data.prepare import _abs_corr_matrix

    base = rng.normal(size=200)
    other = rng.normal(size=200)
    cols = [base * unit, -(2.0 * base + 1.0) * unit, other * unit]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        r = _abs_corr_matrix(cols)
    want = np.abs(np.corrcoef(np.stack([base, -(2.0 * base + 1.0), other])))
    np.fill_diagonal(want, r.diagonal())  # the diagonal is not used
    np.testing.assert_allclose(r, want, atol=1e-6 if unit < 1e-300 else 1e-12)


def test_threads_give_the_serial_decisions_and_matrix(rng, monkeypatch):
    """Long columns are judged, scaled and filled on threads: the same decisions, skews and
    matrix bit for bit as one column after the other, also with missing values and skipped rows."""
    import napari_volume_puzzle._threads as T

    n = 3000
    size = rng.lognormal(5.0, 2.0, n)
    size[::97] = np.nan  # a column with missing values: transformed from its finite part
    cols = {
        "size": size,
        "volume": 8.0 * rng.lognormal(5.0, 2.0, n),
        "count": rng.poisson(0.5, n).astype(float),  # zeros: a started log
        "signed": rng.lognormal(0.0, 1.5, n) - 1.0,  # negatives: asinh
        "spiky": np.where(np.arange(n) < 40, np.resize([-1e3, 1e3], n), rng.normal(size=n)),  # robust scaling
        "shape": rng.normal(size=n),
        "twin": rng.normal(size=n),
        "kind": rng.choice(["a", "b"], n),
    }
    cols["twin"] = cols["shape"] * 3.0 + 1e-4 * cols["twin"]
    table = table_of(**cols)
    runs = {}
    for threaded in (False, True):
        monkeypatch.setattr(T, "THREADED_ROWS", 0 if threaded else 10**12)  # prepare and feature_matrix
        with pytest.warns(UserWarning, match="imputed"):
            runs[threaded] = prepare_attributes(table, nan_policy="impute")
    (fm0, prep0), (fm1, prep1) = runs[False], runs[True]
    assert prep1 == prep0 and fm1.names == fm0.names
    np.testing.assert_array_equal(fm1.X, fm0.X)
    kinds = {d.name: (d.transform, d.scaling, d.used) for d in prep0.decisions}
    assert kinds["size"][0] == "log" and kinds["count"][0] == "log" and kinds["signed"][0] == "asinh"
    assert kinds["spiky"][:2] == ("none", "robust")
    assert kinds["twin"][2] is False  # the near-duplicate rule saw the threaded columns


# -------------------------------------------------------------------- properties


finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-6, 1e9, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(x=arrays(np.float64, st.integers(2, 60), elements=finite), kind=st.sampled_from(["none", "asinh"]))
@example(x=np.array([1.0, 1.0, 2.22507386e-311, 2.22507386e-311]), kind="asinh")  # x / s overflowed
def test_transforms_keep_the_order(x, kind):
    before = x.copy()
    y, _ = apply_transform(x, kind)
    np.testing.assert_array_equal(x, before)  # input untouched
    order = np.argsort(x, kind="stable")
    assert (np.diff(y[order]) >= 0).all()


@settings(max_examples=150, deadline=None)
@given(x=arrays(np.float64, st.integers(2, 60), elements=positive | st.just(0.0)))
def test_log_keeps_the_order(x):
    y, formula = apply_transform(x, "log")
    assert np.isfinite(y).all() and formula.startswith("log10(x")
    order = np.argsort(x, kind="stable")
    assert (np.diff(y[order]) >= 0).all()


@pytest.mark.filterwarnings("ignore::napari_volume_puzzle.data.table.SegmentTableWarning")
@settings(max_examples=40, deadline=None)
@given(
    data=arrays(np.float64, st.tuples(st.integers(12, 80), st.integers(2, 5)), elements=finite),
    seed=st.integers(0, 2**16),
)
def test_preparation_never_modifies_its_input(data, seed):
    rng = np.random.default_rng(seed)
    df = pd.DataFrame(data, columns=[f"a{j}" for j in range(data.shape[1])])
    df.insert(0, "label", rng.permutation(len(df)) + 1)
    df["centroid_x"] = rng.uniform(0, 10, len(df))
    df["tag"] = rng.choice(["p", "q"], len(df))
    before = df.copy(deep=True)
    t = SegmentTable.from_dataframe(df)
    frame_before = t.frame.copy(deep=True)
    try:
        fm, prep = prepare_attributes(t)
    except SegmentTableError:
        pass  # e.g. every column constant: a clear error is a valid outcome
    else:
        assert np.isfinite(fm.X).all()
        assert set(prep.used) | set(prep.excluded) == set(t.columns)
    pd.testing.assert_frame_equal(df, before)
    pd.testing.assert_frame_equal(t.frame, frame_before)


# ----------------------------------------------------------------------- pipeline


def clusters_with_positions(rng, n_per=80):
    """Three groups that differ in size (log-normal) and shape; centroids uniform."""
    centres = np.array([[2.0, -1.0], [4.0, 1.0], [6.0, -1.0]])
    g = np.repeat(np.arange(3), n_per)
    logsize = centres[g, 0] + rng.normal(0, 0.25, g.size)
    shape = centres[g, 1] + rng.normal(0, 0.25, g.size)
    df = pd.DataFrame(
        {
            "label": 70_000 + np.arange(g.size) * 3,
            "voxel_count": 10**logsize,
            "volume": 0.5 * 10**logsize,
            "shape": shape,
            "centroid_x": rng.uniform(0, 500, g.size),
            "centroid_y": rng.uniform(0, 500, g.size),
        }
    )
    return df, g


def test_pipeline_records_the_preparation_and_finds_the_groups(rng):
    df, g = clusters_with_positions(rng)
    res = vp.auto_transfer_function(df, method="pca", seed=0)
    assert res.attributes == ["voxel_count", "shape"]
    assert res.preparation.excluded.keys() == {"volume", "centroid_x", "centroid_y"}
    assert res.preparation["voxel_count"].formula == "log10(x)"
    assert res.n_peaks == 3
    assert all(vp.data.best_peak_f1(res.peak, g, k)[0] > 0.95 for k in range(3))
    # the old preparation (z-scores of everything, positions in) loses the groups
    old = vp.auto_transfer_function(df, method="pca", seed=0, params=None, **LEGACY_PREPARATION, standardize="zscore")
    assert old.attributes == ["voxel_count", "volume", "shape", "centroid_x", "centroid_y"]
    assert old.n_peaks < 3


def test_result_round_trips_with_its_preparation(tmp_path, rng):
    df, _ = clusters_with_positions(rng)
    res = vp.auto_transfer_function(df, method="pca", transforms={"shape": "asinh"}, duplicate_threshold=0.99)
    path = tmp_path / "r.json"
    res.save(path)
    back = vp.load_result(path)
    assert back.preparation == res.preparation and back.params == res.params
    assert back.params.transforms == {"shape": "asinh"} and back.params.duplicate_threshold == 0.99
    # a file of format 2 (before the preparation stage) says what its run did
    doc = json.loads(path.read_text())
    doc["version"] = 2
    del doc["preparation"]
    for k in ("transform", "transforms", "scalings", "exclude_positions", "duplicate_threshold"):
        del doc["params"][k]
    doc["params"]["standardize"] = "zscore"
    old = vp.AutoResult.from_dict(doc)
    assert old.preparation is None
    assert (old.params.transform, old.params.exclude_positions, old.params.duplicate_threshold) == ("none", False, None)


def test_params_fields_checked_and_frozen():
    p = AutoParams(transforms={"a": "log"}, exclude_positions=["cx"], scalings={"b": None})
    assert p.exclude_positions == ("cx",) and AutoParams.from_dict(p.to_dict()) == p
    with pytest.raises(TypeError, match="read-only"):
        p.transforms["a"] = "none"
    for kw, match in [
        ({"transform": "sqrt"}, "transform"),
        ({"transforms": {"a": "exp"}}, r"transforms\['a'\]"),
        ({"exclude_positions": "cx"}, "exclude_positions"),
        ({"duplicate_threshold": 0.0}, "duplicate_threshold"),
        ({"standardize": "minmax"}, "standardize"),
        ({"method": "lda"}, "method"),
    ]:
        with pytest.raises(ValueError, match=match):
            AutoParams(**kw)


def test_axes_method_uses_the_two_attributes_as_they_are(rng):
    df, _g = clusters_with_positions(rng)
    res = vp.auto_transfer_function(df, ["voxel_count", "shape"], method="axes", seed=0)
    np.testing.assert_allclose(res.embedding[:, 0], np.log10(df["voxel_count"].to_numpy()), rtol=1e-12)
    np.testing.assert_array_equal(res.embedding[:, 1], df["shape"].to_numpy())
    assert res.axes == ("log10(voxel_count)", "shape")
    # the density's grid is in the attributes' units: it spans the data
    assert (
        res.density.x[0] < np.log10(df["voxel_count"]).min() and res.density.x[-1] > np.log10(df["voxel_count"]).max()
    )
    assert res.n_peaks == 3
    # positions are the user's choice here: kept
    pos = vp.auto_transfer_function(df, ["centroid_x", "centroid_y"], method="axes")
    assert pos.attributes == ["centroid_x", "centroid_y"] and pos.axes == ("centroid_x", "centroid_y")
    raw = vp.auto_transfer_function(df, ["voxel_count", "shape"], method="axes", transform="none")
    assert raw.axes == ("voxel_count", "shape")
    assert vp.auto_transfer_function(df, method="pca").axes == ("PCA 1", "PCA 2")


def test_axes_are_labelled_in_the_units_the_table_records(rng, tmp_path):
    """Units from a measured frame's attrs reach the decisions, the axis labels (inside the
    transform), a saved result and back; a table without units labels as before."""
    df, _g = clusters_with_positions(rng)
    df.attrs["units"] = {"volume": "um³", "centroid_x": "um", "nothere": "m"}
    table = vp.SegmentTable.from_dataframe(df)
    assert table.units == {"volume": "um³", "centroid_x": "um"}  # only columns it has
    res = vp.auto_transfer_function(table, ["volume", "centroid_x"], method="axes", seed=0)
    assert res.axes == ("log10(volume [um³])", "centroid_x [um]")
    assert res.preparation["volume"].unit == "um³" and res.preparation["centroid_x"].unit == "um"
    path = tmp_path / "r.json"
    res.save(path)
    again = vp.load_result(path)
    assert again.axes == res.axes
    # a result saved before decisions had a unit (no "unit" key) loads, without units
    import json

    doc = json.loads(path.read_text())
    for d in doc["preparation"]:
        d.pop("unit")
    path.write_text(json.dumps(doc))
    assert vp.load_result(path).axes == ("log10(volume)", "centroid_x")
    bare = df.copy()
    bare.attrs = {}
    assert vp.SegmentTable.from_dataframe(bare).units == {}
    assert vp.auto_transfer_function(bare, ["volume", "centroid_x"], method="axes").axes == (
        "log10(volume)",
        "centroid_x",
    )


@pytest.mark.parametrize(
    "attributes,match",
    [(None, "exactly two attributes"), (["shape"], "exactly two"), (["shape", "volume", "voxel_count"], "exactly two")],
)
def test_axes_method_needs_two_numeric_attributes(attributes, match, rng):
    df, _ = clusters_with_positions(rng)
    with pytest.raises(ValueError, match=match):
        vp.auto_transfer_function(df, attributes, method="axes")
    df["kind"] = "a"
    with pytest.raises(ValueError, match="categorical"):
        vp.auto_transfer_function(df, ["kind", "shape"], method="axes")
    with pytest.raises(ValueError, match="projection_params do not apply"):
        vp.auto_transfer_function(df, ["voxel_count", "shape"], method="axes", projection_params={"perplexity": 5})


@pytest.mark.parametrize("method", ["pca", "umap", "tsne"])
def test_every_method_runs_on_ten_segments_and_refuses_nine(method, rng):
    xy = np.vstack([rng.normal(0, 1, (5, 3)), rng.normal(8, 1, (5, 3))])
    df = pd.DataFrame({"label": np.arange(1, 11), "a": xy[:, 0], "b": xy[:, 1], "c": xy[:, 2]})
    res = vp.auto_transfer_function(df, method=method, seed=0, duplicate_threshold=None)
    assert res.used.all() and res.n_peaks >= 1
    with pytest.raises(ValueError, match="at least 10 segments with usable attributes; 9"):
        vp.auto_transfer_function(df.iloc[:9], method=method, duplicate_threshold=None)


def test_cli_preparation_options(tmp_path, rng, capsys):
    from napari_volume_puzzle.cli import main

    df, _ = clusters_with_positions(rng)
    src = tmp_path / "t.csv"
    df.to_csv(src, index=False)
    out = tmp_path / "r.json"
    argv = ["solve", str(src), "--method", "tsne", "--perplexity", "12", "--transform-of", "shape=asinh"]
    argv += ["--keep-positions", "--duplicates", "none", "--standardize", "robust", "-o", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().err  # progress and the preparation go to stderr
    assert "attribute preparation" in printed and "asinh(x / " in printed
    p = vp.load_result(out).params
    assert p.projection_params == {"perplexity": 12.0} and p.transforms == {"shape": "asinh"}
    assert p.exclude_positions is False and p.duplicate_threshold is None and p.standardize == "robust"
    assert main(["solve", str(src), "--positions", "centroid_x", "--method", "pca", "-o", str(out)]) == 0
    assert vp.load_result(out).attributes == ["voxel_count", "shape", "centroid_y"]
    with pytest.raises(SystemExit) as exit_:
        main(["solve", str(src), "--transform-of", "shape", "-o", str(out)])
    assert exit_.value.code == 2 and "expected COLUMN=VALUE" in capsys.readouterr().err
