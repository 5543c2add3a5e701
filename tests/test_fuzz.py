"""Fuzzing the public entry points, and the deep errors the fuzzing found.

Every input ends either in a result that passes independent sanity checks (shapes, ids
exact, no NaN where none is allowed, values recomputed by brute force) or in a
``ValueError`` / ``TypeError`` raised by this package whose message names the argument;
never another exception, a hang (hypothesis deadline) or a modified input. The examples
are a fixed, derandomised budget, so every run tries the same inputs; the terminal
summary prints how many (``fuzz_tally`` in ``conftest.py``).
"""

from __future__ import annotations

import copy
import functools
import json
import tempfile
import traceback
import warnings
from datetime import timedelta
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from napari_volume_puzzle.auto.density import kde_grid, select_bandwidth
from napari_volume_puzzle.data.measure import measure_segments

PACKAGE = "napari_volume_puzzle"


# =========================================================================== helpers
def raised_by_us(exc: BaseException) -> bool:
    """The exception type is the package's, or the innermost frame is in the package."""
    if type(exc).__module__.split(".")[0] == PACKAGE:
        return True
    frames = traceback.extract_tb(exc.__traceback__)
    return bool(frames) and PACKAGE in Path(frames[-1].filename).parts


def check_refusal(exc: BaseException, *names: str) -> None:
    """``exc`` is a clear refusal: a ValueError / TypeError of ours naming one of ``names``."""
    text = "".join(traceback.format_exception(exc))
    assert isinstance(exc, (ValueError, TypeError)), f"not a ValueError / TypeError:\n{text}"
    assert raised_by_us(exc), f"raised outside {PACKAGE}:\n{text}"
    assert any(n in str(exc) for n in names), f"the message names none of {names}: {exc}"


def box_labels() -> np.ndarray:
    lab = np.zeros((4, 5, 6), np.uint8)
    lab[1:3, 1:4, 1:3] = 1
    lab[2:4, 2:5, 3:6] = 2
    return lab


# =========================================================================== deep errors
# Each of these reached numpy / scipy before the fix: scipy's "Duplicate generators
# present." or a LinAlgError for extreme spacing, +inf / -inf for an all-NaN segment,
# "cannot convert float NaN to integer" (or a silent NaN density) for huge coordinates.

SIZE_COLUMNS = {"volume": 3, "surface_area": 2, "centroid_z": 1, "centroid_x": 1, "extent_y": 1, "length": 1}


@pytest.mark.parametrize("k", [-330, -100, -64, 64, 100, 330])
def test_spacing_of_any_magnitude_is_measured_exactly(k):
    lab = box_labels()
    base = measure_segments(lab, spacing=(2.0, 1.0, 0.5))
    scaled = measure_segments(lab, spacing=tuple(np.ldexp([2.0, 1.0, 0.5], k)))
    for column, power in SIZE_COLUMNS.items():  # powers of two scale exactly
        np.testing.assert_array_equal(scaled[column].to_numpy(), np.ldexp(base[column].to_numpy(), power * k))
    for column in ("sphericity", "elongation", "flatness", "orientation_z"):
        np.testing.assert_allclose(scaled[column], base[column], rtol=1e-15, atol=1e-15)
    # the volume is the voxel count times the voxel volume (independent of the estimator)
    np.testing.assert_array_equal(scaled["voxel_count"], [12, 18])
    np.testing.assert_array_equal(scaled["volume"], np.ldexp(np.array([12.0, 18.0]), 3 * k))


def test_decimal_spacing_far_from_one_is_exact_to_rounding():
    lab = box_labels()
    base = measure_segments(lab, spacing=(2.0, 1.0, 0.5))
    for f in (1e-100, 1e-30, 1e30, 1e100):
        got = measure_segments(lab, spacing=(2.0 * f, f, 0.5 * f))
        for column, power in SIZE_COLUMNS.items():
            np.testing.assert_allclose(got[column], base[column] * f**power, rtol=1e-13)


@pytest.mark.parametrize("spacing", [(1e-300, 1e-300, 1e-300), (1e300, 1e300, 1e300), (1e-170, 1e-170, 1e-170)])
def test_spacing_whose_volumes_leave_float64_is_refused(spacing):
    with pytest.raises(ValueError) as info:
        measure_segments(box_labels(), spacing=spacing)
    check_refusal(info.value, "spacing")
    assert "float64 range" in str(info.value)


def test_anisotropic_spacing_up_to_a_million_is_measured():
    lab = box_labels()
    areas = {}
    for r in (1e4, 1e5, 1e6):
        df = measure_segments(lab, spacing=(r, 1.0, 1.0))
        np.testing.assert_array_equal(df["volume"], [12 * r, 18 * r])
        np.testing.assert_allclose(df["extent_z"], [2 * r, 2 * r])
        assert np.isfinite(df.to_numpy(float)).all()
        areas[r] = df["surface_area"].to_numpy()
    # the Crofton estimate is affine in the long spacing once the neighbour directions
    # cluster (slope: the faces along z): the million agrees with the extrapolated trend
    slope = (areas[1e5] - areas[1e4]) / 9e4
    np.testing.assert_allclose(areas[1e6], areas[1e5] + slope * 9e5, rtol=1e-5)
    # the same in 2D, whose slab is 1 unit thick: pixels of 1e-6 are the same ratio
    two_d = measure_segments(lab[2], spacing=(1e-6, 1e-6))
    assert np.isfinite(two_d.to_numpy(float)).all()


@pytest.mark.parametrize(
    ("labels", "spacing"),
    [(box_labels(), (1e6, 1.0, 0.5)), (box_labels(), (1.0, 1e-7, 1.0)), (box_labels()[2], (1e-7, 1e-7))],
)
def test_spacing_beyond_a_million_times_anisotropic_is_refused(labels, spacing):
    with pytest.raises(ValueError) as info:
        measure_segments(labels, spacing=spacing)
    check_refusal(info.value, "spacing")
    assert "anisotropic" in str(info.value)


def test_intensity_statistics_with_nan_and_inf():
    lab = np.zeros((1, 1, 12), np.uint8)
    lab[0, 0, 0:3] = 1  # all NaN
    lab[0, 0, 3:6] = 2  # one NaN
    lab[0, 0, 6:8] = 3  # finite then +inf
    lab[0, 0, 8:10] = 4  # +inf then finite (the voxel order must not matter)
    lab[0, 0, 10:12] = 5  # finite
    nan, inf = np.nan, np.inf
    img = np.array([[[nan, nan, nan, 1.0, nan, 5.0, 3.0, inf, inf, 3.0, 2.0, 4.0]]])
    df = measure_segments(lab, image=img).set_index("label")
    np.testing.assert_array_equal(df["intensity_mean"], [nan, nan, nan, nan, 3.0])
    np.testing.assert_array_equal(df["intensity_std"], [nan, nan, nan, nan, 1.0])
    np.testing.assert_array_equal(df["intensity_min"], [nan, 1.0, 3.0, 3.0, 2.0])
    np.testing.assert_array_equal(df["intensity_max"], [nan, 5.0, inf, inf, 4.0])
    # the geometry of those segments is unaffected
    assert np.isfinite(df[["volume", "surface_area", "length"]].to_numpy()).all()


def _blob(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(60, 2))


@pytest.mark.parametrize("bandwidth", ["scott", "silverman", "botev", (0.4, 0.3)])
def test_kde_of_huge_and_tiny_coordinates_is_the_scaled_estimate(bandwidth):
    pts = _blob()
    base = kde_grid(pts, grid_size=32, bandwidth=bandwidth)
    k = np.array([1000, -1000])  # x around 1e301, y around 1e-301: a density near 1
    bw = bandwidth if isinstance(bandwidth, str) else tuple(np.ldexp(bandwidth, k))
    got = kde_grid(np.ldexp(pts, k), grid_size=32, bandwidth=bw)
    np.testing.assert_array_equal(got.values, base.values)
    np.testing.assert_array_equal(got.x, np.ldexp(base.x, k[0]))
    np.testing.assert_array_equal(got.y, np.ldexp(base.y, k[1]))
    np.testing.assert_array_equal(got.bandwidth, np.ldexp(base.bandwidth, k))


def test_kde_of_points_spread_over_1e250_in_one_axis():
    pts = _blob() * np.array([1e250, 1.0])
    base = kde_grid(_blob(), grid_size=32)
    got = kde_grid(pts, grid_size=32)
    # not a power of two: the same estimate up to FFT round-off (relative to the peak)
    np.testing.assert_allclose(got.values * 1e250, base.values, rtol=1e-12, atol=1e-13 * base.values.max())
    np.testing.assert_allclose(got.x / 1e250, base.x, rtol=1e-12)
    assert np.isfinite(got.values).all()
    np.testing.assert_allclose(select_bandwidth(pts), select_bandwidth(_blob()) * [1e250, 1.0], rtol=1e-12)


@pytest.mark.parametrize(
    "points",
    [
        1e300 + _blob() * 1e290,  # density ~1e-580: below float64
        _blob() * 1e300,
        _blob() * 1e-300,  # density ~1e600: above float64
        _blob() * [1e300, 1.0],  # density ~1e-300: its tails (1e-12 of the peak) below normal floats
        1e16 + _blob(),  # grid nodes float64 cannot tell apart
    ],
)
def test_kde_of_unrepresentable_points_is_refused(points):
    with pytest.raises(ValueError) as info:
        kde_grid(points, grid_size=32)
    check_refusal(info.value, "points")


def test_kde_bandwidth_out_of_range_for_the_points_is_refused():
    with pytest.raises(ValueError) as info:
        kde_grid(_blob() * 1e-300, grid_size=32, bandwidth=1e10)
    check_refusal(info.value, "bandwidth")


@pytest.mark.parametrize("spacing", [("1", 1.0, 1.0), (True, 1.0, 1.0), (1.0, "0.5", 2.0)])
def test_spacing_given_as_text_or_booleans_is_refused(spacing):
    # found by fuzzing: np.asarray(spacing, float) read "1" as 1.0 and True as 1.0
    from napari_volume_puzzle.data.measure import SegmentMoments

    with pytest.raises(ValueError) as info:
        measure_segments(box_labels(), spacing=spacing)
    check_refusal(info.value, "spacing")
    with pytest.raises(ValueError) as info:
        SegmentMoments.from_chunk(box_labels(), spacing=spacing)
    check_refusal(info.value, "spacing")


def test_read_only_labels_and_images_reuse_the_compiled_kernel(tmp_path):
    # found by fuzzing: every read-only input (a memmap, a read-only array) compiled the
    # numba kernels a second time (5 to 15 s per dtype)
    from napari_volume_puzzle.data import _measure_kernels as K

    lab = box_labels().astype(np.int32)
    image = np.linspace(0.0, 1.0, lab.size).reshape(lab.shape)
    expected = measure_segments(lab, image)
    compiled = (len(K.accumulate.signatures), len(K.run_values.signatures))
    frozen, frozen_image = lab.copy(), image.copy()
    frozen.setflags(write=False)
    frozen_image.setflags(write=False)
    mapped = np.memmap(tmp_path / "labels.dat", dtype=lab.dtype, mode="w+", shape=lab.shape)
    mapped[...] = lab
    mapped.flush()
    mapped = np.memmap(tmp_path / "labels.dat", dtype=lab.dtype, mode="r", shape=lab.shape)
    for labels, img in ((frozen, frozen_image), (mapped, image), (lab, frozen_image)):
        pd.testing.assert_frame_equal(measure_segments(labels, img), expected)
    assert (len(K.accumulate.signatures), len(K.run_values.signatures)) == compiled


@pytest.mark.parametrize("k", [-900, -500, 500, 1000])
def test_pca_of_attributes_of_any_magnitude_is_the_scaled_projection(k):
    # found by fuzzing unstandardised tables: X^T X overflowed and eigh raised numpy's
    # LinAlgError "Eigenvalues did not converge"
    from napari_volume_puzzle.auto.projection import project

    X = np.random.default_rng(2).normal(size=(40, 3)) * [3.0, 1.0, 0.2]
    base = project(X, "pca")
    np.testing.assert_array_equal(project(np.ldexp(X, k), "pca"), np.ldexp(base, k))


def test_pca_whose_scores_leave_float64_is_refused():
    from napari_volume_puzzle.auto.projection import project

    X = np.random.default_rng(2).uniform(-1.0, 1.0, size=(40, 3)) * 1.7e308
    with pytest.raises(ValueError) as info:
        project(X, "pca")
    check_refusal(info.value, "X")
    assert "not finite" in str(info.value)


@pytest.mark.parametrize("interpolation", ["geodesic", "linear"])
def test_automatic_run_on_huge_attributes_is_the_scaled_run(interpolation):
    # found by fuzzing unstandardised tables: arc lengths of ~1e155 squared overflowed,
    # d_peak became inf and sigma 0 (silently); now every stage is exactly equivariant
    from napari_volume_puzzle.auto.pipeline import auto_transfer_function

    rng = np.random.default_rng(4)
    df = pd.DataFrame({"label": np.arange(1, 41, dtype=np.uint64), "a": rng.normal(size=40)})
    df["b"] = np.r_[rng.normal(size=25), rng.normal(size=15) + 5]
    k = 400  # attributes ~1e120: the density (~1e-240) is still a normal float
    big = df.assign(a=np.ldexp(df["a"], k), b=np.ldexp(df["b"], k))
    kw = dict(method="pca", grid_size=32, standardize=None, interpolation=interpolation)
    base, got = auto_transfer_function(df, **kw), auto_transfer_function(big, **kw)
    np.testing.assert_array_equal(got.embedding, np.ldexp(base.embedding, k))
    np.testing.assert_array_equal(got.density.values, np.ldexp(base.density.values, -2 * k))
    for key in ("sigma", "peak", "valley", "rgba"):
        np.testing.assert_array_equal(getattr(got, key), getattr(base, key))
    for key in ("d_peak", "d_valley"):
        np.testing.assert_array_equal(getattr(got, key), np.ldexp(getattr(base, key), k))
    assert np.isfinite(got.d_peak).all()


@pytest.mark.parametrize("k", [-600, 600])
def test_sigma_field_of_any_spacing_is_the_scaled_field(k):
    from napari_volume_puzzle.auto.geodesic import geodesic_sigma, sigma_field
    from napari_volume_puzzle.auto.morse import morse_smale

    pts = np.r_[_blob(1), _blob(2) + 4]
    d = kde_grid(pts, grid_size=24)
    msc = morse_smale(d.values, persistence=0.05)
    args = (d.values, msc.maxima, msc.minima, msc.ascending, msc.descending)
    base = sigma_field(*args, spacing=d.spacing)
    got = sigma_field(*args, spacing=tuple(np.ldexp(d.spacing, k)))
    np.testing.assert_array_equal(got.sigma, base.sigma)
    np.testing.assert_array_equal(got.d_peak, np.ldexp(base.d_peak, k))
    coords = d.to_grid(pts)
    one = geodesic_sigma(coords, *args, spacing=d.spacing, field=base, per_sample="none")
    two = geodesic_sigma(coords, *args, spacing=tuple(np.ldexp(d.spacing, k)), field=got, per_sample="none")
    np.testing.assert_array_equal(two.sigma, one.sigma)
    np.testing.assert_array_equal(two.d_valley, np.ldexp(one.d_valley, k))


@pytest.mark.parametrize(
    ("content", "kw", "phrase"),
    [
        ("label,name\n1,caf\u00e9\n2,na\u00efve\n".encode("latin-1"), {}, "not UTF-8 text"),
        (b"", {}, "is empty"),
        (b"\n\n", {}, "is empty"),
        (b"label,a\n1,2\n2,3,4,5\n", {}, "not a readable CSV"),
        ("label;a\n1;\u00e9\n".encode(), {"sep": ";", "encoding": "ascii"}, "not ascii text"),
    ],
)
def test_unreadable_csv_files_are_refused_naming_the_file(tmp_path, content, kw, phrase):
    # found by the CSV fuzzing: pandas' UnicodeDecodeError / EmptyDataError / ParserError
    from napari_volume_puzzle.data.table import SegmentTableError, read_table

    path = tmp_path / "segments.csv"
    path.write_bytes(content)
    with pytest.raises(SegmentTableError) as info:
        read_table(path, **kw)
    check_refusal(info.value, "segments.csv")
    assert phrase in str(info.value)
    assert path.read_bytes() == content


def test_latin1_csv_reads_with_its_encoding(tmp_path):
    from napari_volume_puzzle.data.table import read_table

    path = tmp_path / "segments.csv"
    path.write_bytes("label,name,v\n7,caf\u00e9,1.5\n3,na\u00efve,2.5\n".encode("latin-1"))
    table = read_table(path, encoding="latin-1")
    np.testing.assert_array_equal(table.ids, np.array([3, 7], np.uint64))
    assert list(table.frame["name"].astype(str)) == ["na\u00efve", "caf\u00e9"]
    np.testing.assert_array_equal(table.column("v"), [2.5, 1.5])


@pytest.mark.parametrize(
    ("array", "phrase"),
    [
        ({"__ndarray__": [1.0, 2.0], "shape": [2]}, "needs a 'dtype' string"),  # was read as float64
        ({"__ndarray__": [1.0], "dtype": [["a", "<f8"]], "shape": [1]}, "needs a 'dtype' string"),  # numpy's ValueError
        ({"__ndarray__": [], "dtype": "<f8", "shape": [3, 0]}, None),  # a valid empty array
        ({"__ndarray__": [1.0], "dtype": "<f8", "shape": [2**70, 2**70]}, "values for shape"),  # was OverflowError
        ({"__ndarray__": [1, 0.5], "dtype": "<i8", "shape": [2]}, "does not fit its dtype"),  # was truncated to 0
        ({"__ndarray__": [None, 1.0], "dtype": "<f8", "shape": [2]}, "does not fit its dtype"),  # was NaN
        ({"__ndarray__": [[1.0], [2.0]], "dtype": "<f8", "shape": [2]}, "does not fit its dtype"),  # was flattened
        ({"__ndarray__": [2, 0], "dtype": "|b1", "shape": [2]}, "does not fit its dtype"),  # was True
        ({"__ndarray__": ["1"], "dtype": "<i8", "shape": [1]}, "does not fit its dtype"),  # was parsed
        ({"__ndarray__": [1e300], "dtype": "<f4", "shape": [1]}, "out of the range of float32"),  # was inf
        ({"__ndarray__": ["nan", "-inf", 2], "dtype": "<f8", "shape": [3]}, None),
    ],
)
def test_decoded_arrays_take_only_values_of_their_dtype(array, phrase):
    from napari_volume_puzzle import _serialize as js

    if phrase is None:
        out = js.decode_array(array, "doc['a']")
        assert out.dtype == np.dtype(array["dtype"]) and out.shape == tuple(array["shape"])
        return
    with pytest.raises(js.SchemaError) as info:
        js.decode_array(array, "doc['a']")
    check_refusal(info.value, "doc['a']")
    assert phrase in str(info.value)


def _small_result():
    from napari_volume_puzzle.auto.pipeline import auto_transfer_function

    rng = np.random.default_rng(5)
    df = pd.DataFrame({"label": np.arange(1, 16, dtype=np.uint64) * 7, "a": rng.normal(size=15)})
    df["b"] = np.r_[rng.normal(size=10), rng.normal(size=5) + 6]
    return auto_transfer_function(df, method="pca", grid_size=16)


def _set(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value(node[path[-1]]) if callable(value) else value


@pytest.mark.parametrize(
    ("path", "value", "key"),
    [
        (("peak", "__ndarray__", 0), lambda v: 99, "peak"),
        (("peak", "dtype"), "<f8", "peak"),
        (("used", "__ndarray__", 0), False, "peak"),  # an unused segment that has a peak
        (("sigma", "__ndarray__", 1), 1.5, "sigma"),
        (("rgba", "__ndarray__", 3), 0.123, "rgba"),  # colours that are not the transfer function's
        (("transfer", "peak_opacity"), lambda v: v + [1.0], "transfer"),
        (("transfer", "peak_colors"), lambda v: v + [[0.0, 0.0, 0.0]], "transfer"),
        (("transfer", "type"), "transfer-1d", "transfer"),
        (("complex", "ascending", "__ndarray__", 0), 50, "complex"),
        (("complex", "maxima", "__ndarray__", 0), 16, "complex"),
        (("density", "x", "__ndarray__", 1), -1e9, "density"),
        (("density", "values", "shape"), [8, 32], "density"),
        (("segment_ids", 1), 7, "segment_ids"),
    ],
)
def test_inconsistent_saved_results_are_refused_naming_the_key(tmp_path, path, value, key):
    # found by fuzzing: each of these edits loaded, and failed later (recolor, plots, painting)
    from napari_volume_puzzle.auto.pipeline import load_result

    doc = json.loads(_small_result().to_json())
    _set(doc, path, value)
    file = tmp_path / "edited.json"
    file.write_text(json.dumps(doc))
    with pytest.raises(ValueError) as info:
        load_result(file)
    check_refusal(info.value, "edited.json")
    assert f"[{key!r}]" in str(info.value)


def test_an_unedited_saved_result_still_loads_exactly(tmp_path):
    from napari_volume_puzzle.auto.pipeline import load_result

    result = _small_result()
    result.save(tmp_path / "r.json")
    loaded = load_result(tmp_path / "r.json")
    for key in ("segment_ids", "used", "embedding", "peak", "valley", "sigma", "d_peak", "d_valley", "rgba"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(result, key))
        assert getattr(loaded, key).dtype == getattr(result, key).dtype
    np.testing.assert_array_equal(loaded.density.values, result.density.values)
    assert loaded.transfer == result.transfer and loaded.params == result.params


# =========================================================================== fuzzing
def fuzz(max_examples: int):
    """A fixed, reproducible example budget; the deadline catches hangs, not slowness."""
    return settings(
        max_examples=max_examples,
        deadline=timedelta(seconds=60),
        derandomize=True,
        database=None,
        print_blob=False,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


def count(tally: dict, suite: str, outcome: str) -> None:
    tally[(suite, outcome)] = tally.get((suite, outcome), 0) + 1


def attempt(fn, *args, **kwargs):
    """``(result, None)``, or ``(None, exception)``: any exception, for check_refusal to judge."""
    try:
        return fn(*args, **kwargs), None
    except Exception as exc:
        return None, exc


# --------------------------------------------------------------------------- tables
U64_MAX = 2**64 - 1
ID_KINDS = ("int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64")
ID_KINDS += ("Int64", "UInt64", "float64", "str", "object", "bool")
SPECIAL_IDS = (0, 1, 2, 255, 2**31, 2**53, 2**53 + 1, 2**63, U64_MAX, -1, -(2**63))
ID_TEXT = ("abc", "1e3", " 7 ", "+5", "-0", "0x10", "", "3.0", "3.5", "nan", str(U64_MAX + 1), "007")
ID_RANGES = {k: (int(np.iinfo(k).min), int(np.iinfo(k).max)) for k in ID_KINDS[:8]}
ID_RANGES.update({"Int64": ID_RANGES["int64"], "UInt64": ID_RANGES["uint64"]})
ID_RANGES.update({"float64": (-(2**54), 2**54), "str": (-(2**64), 2**65), "object": (-(2**64), 2**65)})


def _id_value(text: str) -> int | None:
    """A textual id as ``SegmentTable`` accepts it (digits, optional + and .0), else None."""
    import re

    t = text.strip()
    if not re.fullmatch(r"\+?\d+(\.0*)?", t):
        return None
    return int(t.lstrip("+").split(".")[0])


def expected_ids(kind: str, values: list) -> np.ndarray | None:
    """The sorted ids a table with this id column has, or None if it must be refused."""
    if kind == "bool":
        return None
    out = []
    for v in values:
        if v is None:
            return None
        if isinstance(v, str):
            v = _id_value(v)
            if v is None:
                return None
        elif isinstance(v, float):
            if not np.isfinite(v) or v != round(v) or abs(v) > 2**53:
                return None
            v = int(v)
        if v < 0 or v > U64_MAX:
            return None
        out.append(v)
    ids = [v for v in out if v != 0]
    if len(set(ids)) != len(ids):
        return None
    return np.array(sorted(ids), dtype=np.uint64)


@st.composite
def id_columns(draw, n: int):
    """``(kind, values, series)``: an id column of one of many dtypes (or None for "no column")."""
    kind = draw(st.sampled_from(ID_KINDS))
    if kind == "bool":
        values = draw(st.lists(st.booleans(), min_size=n, max_size=n))
        return kind, values, pd.Series(values, dtype=bool)
    lo, hi = ID_RANGES[kind]
    ints = st.one_of(st.integers(lo, hi), st.sampled_from([v for v in SPECIAL_IDS if lo <= v <= hi]))
    if draw(st.booleans()):
        values = draw(st.lists(ints, min_size=n, max_size=n, unique=True))
    else:  # a small pool: duplicates likely
        pool = draw(st.lists(ints, min_size=1, max_size=3))
        values = draw(st.lists(st.sampled_from(pool), min_size=n, max_size=n))
    if kind == "float64":
        extra = st.sampled_from([0.5, 2.5, np.nan, np.inf, -3.0, 2.0**53, 2.0**54])
        values = [float(v) for v in values]
        if n and draw(st.booleans()):
            values[draw(st.integers(0, n - 1))] = draw(extra)
    elif kind in ("str", "object") and n and draw(st.booleans()):
        values = [str(v) for v in values]
        if draw(st.booleans()):
            values[draw(st.integers(0, n - 1))] = draw(st.sampled_from(ID_TEXT))
    if kind in ("Int64", "UInt64", "object") and n and draw(st.integers(0, 3)) == 0:
        values[draw(st.integers(0, n - 1))] = None
    if kind == "str":
        values = [None if v is None else str(v) for v in values]
    dtype = {"str": object, "object": object}.get(kind, kind)
    if kind == "UInt64":
        # pandas 3.1 builds UInt64 from a list holding values above 2**63 through float64
        # (2**53 + 1 becomes 2**53): build it from an exact uint64 array instead
        present = np.array([v is not None for v in values], dtype=bool)
        exact = np.array([0 if v is None else v for v in values], dtype=np.uint64)
        series = pd.Series(exact).astype("UInt64").mask(~present)
    else:
        series = pd.Series([np.nan if (v is None and kind == "float64") else v for v in values], dtype=dtype)
    if kind == "float64":
        values = [None if np.isnan(v) else v for v in values]
    return kind, values, series


ATTRIBUTE_KINDS = ("float", "int", "uint64", "bool", "text", "numbers-as-text", "category", "mixed", "Int64")


def _text(latin1: bool):
    # no lone "\r": pandas' CSV writer leaves it unquoted with "\n" line ends, so the
    # file it writes has more rows than the frame (a writer limit, not a reader's)
    chars = st.characters(max_codepoint=255 if latin1 else 0x2FFF, exclude_categories=("Cs",), exclude_characters="\r")
    return st.text(chars, max_size=6)


@st.composite
def attribute_columns(draw, n: int, latin1: bool = False):
    kind = draw(st.sampled_from(ATTRIBUTE_KINDS))
    floats = st.floats(allow_nan=True, allow_infinity=True)
    if kind == "float":
        return kind, pd.Series(draw(st.lists(floats, min_size=n, max_size=n)), dtype=np.float64)
    if kind == "int":
        return kind, pd.Series(draw(st.lists(st.integers(-(2**63), 2**63 - 1), min_size=n, max_size=n)), dtype=np.int64)
    if kind == "uint64":
        return kind, pd.Series(draw(st.lists(st.integers(0, U64_MAX), min_size=n, max_size=n)), dtype=np.uint64)
    if kind == "bool":
        return kind, pd.Series(draw(st.lists(st.booleans(), min_size=n, max_size=n)), dtype=bool)
    if kind == "text":
        return kind, pd.Series(draw(st.lists(_text(latin1), min_size=n, max_size=n)), dtype=object)
    if kind == "numbers-as-text":
        nums = st.one_of(floats.map(repr), st.integers(-(10**20), 10**20).map(str))
        return kind, pd.Series(draw(st.lists(nums, min_size=n, max_size=n)), dtype=object)
    if kind == "category":
        pool = draw(st.lists(_text(latin1), min_size=1, max_size=3, unique=True))
        return kind, pd.Series(pd.Categorical(draw(st.lists(st.sampled_from(pool), min_size=n, max_size=n))))
    if kind == "Int64":
        vals = draw(st.lists(st.one_of(st.none(), st.integers(-(2**63), 2**63 - 1)), min_size=n, max_size=n))
        return kind, pd.Series(vals, dtype="Int64")
    mixed = st.one_of(st.none(), st.integers(-5, 5), floats, _text(latin1), st.booleans())
    return kind, pd.Series(draw(st.lists(mixed, min_size=n, max_size=n)), dtype=object)


@st.composite
def tables(draw, latin1: bool = False):
    """``(df, label_column, expected ids or None, attribute names and kinds, repeated names)``."""
    n = draw(st.integers(0, 10))
    where = draw(st.sampled_from(["label", "index", "custom", "index named label", "row number"]))
    n_attr = draw(st.integers(0, 4))
    names = [f"a{j}" + draw(_text(latin1).filter(lambda t: t.strip() == t)) for j in range(n_attr)]
    if n_attr >= 2 and draw(st.integers(0, 7)) == 0:
        names[-1] = names[0]  # a duplicate column name
    attrs = [draw(attribute_columns(n, latin1)) for _ in range(n_attr)]
    parts = [s.rename(name) for name, (_, s) in zip(names, attrs)]
    label_column = None
    if where == "row number":
        ids = expected_ids("int64", list(range(n)))
    else:
        kind, values, series = draw(id_columns(n))
        ids = expected_ids(kind, values)
        if where == "index named label":
            if kind in ("Int64", "UInt64", "object", "str", "bool") or kind == "float64":
                kind, values, series = "int64", list(range(5, 5 + n)), pd.Series(range(5, 5 + n), dtype=np.int64)
                ids = expected_ids(kind, values)
        else:
            name = {"label": "label", "index": "index", "custom": "segment id"}[where]
            label_column = name if where == "custom" else None
            position = draw(st.integers(0, len(parts)))
            parts.insert(position, series.rename(name))
    df = pd.concat(parts, axis=1) if parts else pd.DataFrame(index=pd.RangeIndex(n))
    if where == "index named label":
        df.index = pd.Index(series.to_numpy(), name="label")
    # ids: None when the id column must be refused; repeated names are refused too (a
    # CSV header makes them unique instead)
    return df, label_column, ids, names, [k for k, _ in attrs], len(set(names)) != len(names)


def rows_of(df: pd.DataFrame, label_column: str | None, ids: np.ndarray) -> np.ndarray:
    """Position in ``df`` of each id (brute force, through Python ints)."""
    col = label_column or next((c for c in ("label", "index") if c in df.columns), None)
    if col is not None:
        raw = list(df[col])
    elif df.index.name == "label":
        raw = list(df.index)
    else:
        raw = list(range(len(df)))
    as_int = [_id_value(str(v)) if isinstance(v, str) else int(v) for v in raw]
    where = {v: i for i, v in enumerate(as_int)}
    return np.array([where[int(i)] for i in ids], dtype=np.int64)


def check_table(table, df, label_column, ids, names, kinds, *, exact: bool = True) -> None:
    from napari_volume_puzzle.data.table import SegmentTable

    assert isinstance(table, SegmentTable)
    assert table.ids.dtype == np.uint64
    np.testing.assert_array_equal(table.ids, ids)
    assert len(table.frame) == len(ids) and table.has_attributes.all()
    if exact:
        assert table.columns == names
    rows = rows_of(df, label_column, ids)
    for name, kind in zip(names, kinds):
        if kind not in ("float", "int", "uint64", "bool") or name not in table.numeric_columns:
            continue
        got = table.column(name)
        want = df[name].to_numpy(dtype=np.float64)[rows] if exact else got
        if exact:
            np.testing.assert_array_equal(got, want)
    for name in table.categorical_columns:
        assert isinstance(table.frame[name].dtype, pd.CategoricalDtype)


def check_feature_matrix(table, tally, suite: str, data) -> None:
    from napari_volume_puzzle.data.table import SegmentTableError

    standardize = data.draw(st.sampled_from(["zscore", "robust", None]))
    nan_policy = data.draw(st.sampled_from(["drop", "impute"]))
    categorical = data.draw(st.sampled_from(["onehot", "ordinal", "exclude"]))
    fm, exc = attempt(table.feature_matrix, standardize=standardize, nan_policy=nan_policy, categorical=categorical)
    if exc is not None:
        assert isinstance(exc, SegmentTableError), exc
        check_refusal(exc, "column", "segment")
        count(tally, suite + " feature matrix", "refused")
        return
    assert fm.X.dtype == np.float64 and fm.X.shape == (len(fm.ids), len(fm.names))
    assert np.isfinite(fm.X).all()
    np.testing.assert_array_equal(fm.ids, table.ids[fm.rows])
    assert len(fm.ids) >= 3 and len(np.unique(fm.rows)) == len(fm.rows)
    count(tally, suite + " feature matrix", "accepted")


@fuzz(300)
@given(case=tables(), data=st.data())
def test_fuzz_tables_from_dataframes(case, data, fuzz_tally):
    from napari_volume_puzzle.data.table import SegmentTable, SegmentTableWarning

    df, label_column, ids, names, kinds, repeated = case
    if repeated:
        ids = None
    before = df.copy(deep=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        table, exc = attempt(SegmentTable.from_dataframe, df, label_column=label_column)
        if exc is not None:
            check_refusal(exc, "label column", "ids", "index 'label'", "duplicate", "column")
            assert ids is None, f"refused a valid table: {exc}"
            count(fuzz_tally, "tables (DataFrame)", "refused")
        else:
            assert ids is not None, f"accepted an invalid table: {df!r}"
            check_table(table, df, label_column, ids, names, kinds)
            count(fuzz_tally, "tables (DataFrame)", "accepted")
            check_feature_matrix(table, fuzz_tally, "tables (DataFrame)", data)
    pd.testing.assert_frame_equal(df, before)


@fuzz(200)
@given(
    case=st.sampled_from(["utf-8", "latin-1"]).flatmap(lambda enc: st.tuples(st.just(enc), tables(enc == "latin-1"))),
    sep=st.sampled_from([",", ";", "\t", "|"]),
    suffix=st.sampled_from([".csv", ".tsv", ".txt"]),
    write_index=st.booleans(),
    say_encoding=st.booleans(),
    data=st.data(),
)
def test_fuzz_tables_from_csv_files(case, sep, suffix, write_index, say_encoding, data, fuzz_tally):
    from napari_volume_puzzle.data.table import SegmentTableWarning, read_table

    encoding, (df, label_column, ids, names, kinds, _) = case
    if df.index.name == "label":
        write_index = True  # the ids are the index: written as the column "label"
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"table{suffix}"
        df.to_csv(path, sep=sep, encoding=encoding, index=write_index)
        written = path.read_bytes()
        kw = {"sep": sep}
        if say_encoding:
            kw["encoding"] = encoding
        if label_column is not None:
            kw["label_column"] = label_column
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SegmentTableWarning)
            table, exc = attempt(read_table, path, **kw)
            if exc is not None:
                check_refusal(exc, "label column", "ids", "duplicate", "column", path.name)
                undecodable = encoding != "utf-8" and not say_encoding and not written.isascii()
                if ids is not None and not undecodable:
                    # a text file can only lose what CSV cannot hold: an empty file
                    assert not written.strip(), f"refused a valid table: {exc}"
                count(fuzz_tally, "tables (CSV file)", "refused")
            else:
                if encoding == "utf-8" or say_encoding or written.isascii():
                    assert ids is not None, f"accepted an invalid table: {df!r}"
                    check_table(table, df, label_column, ids, names, kinds, exact=False)
                count(fuzz_tally, "tables (CSV file)", "accepted")
                check_feature_matrix(table, fuzz_tally, "tables (CSV file)", data)
        assert path.read_bytes() == written


# --------------------------------------------------------------------------- label volumes
LABEL_DTYPES = ("bool", "i1", "u1", "<i2", ">i2", "<u2", ">u2", "<i4", ">i4", "<u4", ">u4", "<i8", ">i8", "<u8", ">u8")
LAYOUTS = ("C", "Fortran", "transposed", "sliced", "reversed", "read-only", "memmap")


@st.composite
def label_arrays(draw):
    """A label array of any integer dtype and byte order, 2D or 3D, 1..12 voxels per axis."""
    dtype = np.dtype(draw(st.sampled_from(LABEL_DTYPES)))
    shape = tuple(draw(st.lists(st.integers(1, 12), min_size=2, max_size=3)))
    if dtype.kind == "b":
        return draw(hnp.arrays(dtype, shape, elements=st.booleans()))
    info = np.iinfo(dtype)
    lo, hi = int(info.min), int(info.max)
    special = [v for v in (1, 2, hi, hi - 1, lo, -1, 2**53 + 1, 2**63 + 1) if lo <= v <= hi and v != 0]
    pool = [0] + draw(st.lists(st.one_of(st.integers(lo, hi), st.sampled_from(special)), min_size=1, max_size=5))
    index = draw(hnp.arrays(np.uint8, shape, elements=st.integers(0, len(pool) - 1)))
    return np.array(pool, dtype=dtype)[index]


def laid_out(arr: np.ndarray, layout: str, folder: str) -> np.ndarray:
    """The same values as ``arr`` with other strides, flags or storage."""
    if layout == "Fortran":
        return np.asfortranarray(arr)
    if layout == "transposed":
        return np.ascontiguousarray(arr.T).T
    if layout == "sliced":  # every other element of a larger array holding other values
        big = np.full((2 * arr.shape[0],) + arr.shape[1:], arr.flat[-1], dtype=arr.dtype)
        big[::2] = arr
        big[1::2] = ~arr if arr.dtype.kind == "b" else arr[::-1]
        return big[::2]
    if layout == "reversed":
        return arr[::-1].copy()[::-1]
    if layout == "read-only":
        out = arr.copy()
        out.setflags(write=False)
        return out
    if layout == "memmap":
        path = Path(folder) / "labels.dat"
        mm = np.memmap(path, dtype=arr.dtype, mode="w+", shape=arr.shape)
        mm[...] = arr
        mm.flush()
        del mm
        return np.memmap(path, dtype=arr.dtype, mode="r", shape=arr.shape)
    return arr


GOOD_SPACING = st.floats(0.05, 20.0)
WILD_SPACING = st.floats(1e-300, 1e300)
BAD_SPACING = st.sampled_from([0.0, -1.0, np.nan, np.inf, "1", True, None])


@st.composite
def spacings(draw, ndim: int):
    """``(spacing, valid)``: None, ordinary, extreme or invalid voxel sizes."""
    kind = draw(st.sampled_from(["none", "good", "good", "wild", "bad entry", "bad length"]))
    if kind == "none":
        return None, True
    if kind == "bad length":
        return tuple(draw(st.lists(GOOD_SPACING, min_size=0, max_size=4).filter(lambda s: len(s) != ndim))), False
    values = draw(st.lists(WILD_SPACING if kind == "wild" else GOOD_SPACING, min_size=ndim, max_size=ndim))
    if kind == "bad entry":
        values[draw(st.integers(0, ndim - 1))] = draw(BAD_SPACING)
        return tuple(values), False
    return tuple(values), True


@st.composite
def images(draw, shape: tuple[int, ...]):
    """``(image or None, valid)``: a float intensity image with NaN / inf, or a wrong one."""
    # (each label x image dtype pair is one numba compilation, so few image dtypes)
    kind = draw(st.sampled_from(["none", "float64", "float64", "float32", "wrong shape", "complex"]))
    if kind == "none":
        return None, True
    if kind == "wrong shape":
        return np.zeros(shape[:-1] + (shape[-1] + 1,)), False
    if kind == "complex":
        return np.zeros(shape, np.complex128), False
    width = 64 if kind == "float64" else 32
    limit = 1e150 if width == 64 else None  # squares of larger values leave float64 (documented)
    finite = (
        st.floats(-limit, limit, width=width)
        if limit
        else st.floats(width=width, allow_nan=False, allow_infinity=False)
    )
    elements = st.one_of(finite, st.sampled_from([np.nan, np.inf, -np.inf]))
    return draw(hnp.arrays(np.dtype(kind), shape, elements=elements)), True


def brute_force_measure(labels: np.ndarray, image: np.ndarray | None, spacing) -> dict:
    """Voxel counts, centroids, extents and intensity statistics by plain numpy."""
    lab = np.array(labels)
    lab = lab.view(np.uint8) if lab.dtype.kind == "b" else lab.astype(lab.dtype.newbyteorder("="))
    if lab.ndim == 2:
        lab = lab[None]
        image = None if image is None else np.asarray(image)[None]
    sp = np.ones(3) if spacing is None else np.asarray(((1.0,) if len(spacing) == 2 else ()) + tuple(spacing))
    ids, inverse, counts = np.unique(lab.ravel(), return_inverse=True, return_counts=True)
    keep = ids != 0
    coords = np.indices(lab.shape).reshape(3, -1)
    n = len(ids)
    mean = np.stack([np.bincount(inverse, weights=c, minlength=n) for c in coords], axis=1) / counts[:, None]
    lo = np.full((n, 3), np.iinfo(np.int64).max)
    hi = np.full((n, 3), -1)
    for axis in range(3):
        np.minimum.at(lo[:, axis], inverse, coords[axis])
        np.maximum.at(hi[:, axis], inverse, coords[axis])
    out = {
        "label": ids[keep],
        "voxel_count": counts[keep],
        "volume": counts[keep] * float(np.prod(sp)),
        "centroid": mean[keep] * sp,
        "extent": (hi - lo + 1)[keep] * sp,
        "spacing": sp,
    }
    if image is not None:
        values = np.asarray(image, dtype=np.float64).ravel()
        order = np.argsort(inverse, kind="stable")
        groups = np.split(values[order], np.cumsum(counts)[:-1])
        stats = []
        for g in (g for g, k in zip(groups, keep) if k):  # a few segments of a tiny volume
            finite = np.isfinite(g).all()
            real = g[~np.isnan(g)]
            stats.append(
                (
                    g.mean() if finite else np.nan,
                    g.std() if finite else np.nan,
                    real.min() if real.size else np.nan,
                    real.max() if real.size else np.nan,
                    np.abs(g[np.isfinite(g)]).max(initial=0.0),
                )
            )
        out["intensity"] = np.array(stats).reshape(-1, 5)
    return out


def check_measured(df: pd.DataFrame, labels: np.ndarray, image, spacing) -> None:
    from napari_volume_puzzle.data.measure import GEOMETRY_COLUMNS, INTENSITY_COLUMNS

    want = brute_force_measure(labels, image, spacing)
    columns = list(GEOMETRY_COLUMNS) + (list(INTENSITY_COLUMNS) if image is not None else [])
    assert list(df.columns) == columns
    assert df["label"].dtype == want["label"].dtype  # the labels' dtype, native byte order
    np.testing.assert_array_equal(df["label"].to_numpy(), want["label"])  # exact, also above 2**53
    np.testing.assert_array_equal(df["voxel_count"].to_numpy(), want["voxel_count"])
    geometry = df[list(GEOMETRY_COLUMNS[1:])].to_numpy(np.float64)
    assert np.isfinite(geometry).all(), "NaN or inf in the geometry"
    sp = want["spacing"]
    np.testing.assert_allclose(df["volume"], want["volume"], rtol=1e-12)
    scale = sp * np.array(np.shape(labels) if np.ndim(labels) == 3 else (1,) + np.shape(labels))
    got_centroid = df[["centroid_z", "centroid_y", "centroid_x"]].to_numpy()
    np.testing.assert_allclose(got_centroid, want["centroid"], rtol=1e-12, atol=1e-12 * scale.max())
    np.testing.assert_allclose(df[["extent_z", "extent_y", "extent_x"]].to_numpy(), want["extent"], rtol=1e-12)
    for c in ("elongation", "flatness"):
        assert ((df[c] > 0) & (df[c] <= 1 + 1e-12)).all(), c
    assert ((df["orientation_z"] >= 0) & (df["orientation_z"] <= 1 + 1e-12)).all()
    assert (df["surface_area"] > 0).all() and (df["sphericity"] > 0).all()
    if image is not None:
        mean, std, lo, hi, big = want["intensity"].T
        np.testing.assert_array_equal(df["intensity_min"].to_numpy(), lo)
        np.testing.assert_array_equal(df["intensity_max"].to_numpy(), hi)
        tol = 1e-9 * big + 1e-300
        got_mean, got_std = df["intensity_mean"].to_numpy(), df["intensity_std"].to_numpy()
        assert np.array_equal(np.isnan(got_mean), np.isnan(mean)) and np.array_equal(np.isnan(got_std), np.isnan(std))
        ok = ~np.isnan(mean)
        assert (np.abs(got_mean - mean)[ok] <= tol[ok]).all(), (got_mean, mean)
        assert (np.abs(got_std - std)[ok] <= 1e-6 * big[ok] + 1e-300).all(), (got_std, std)


@fuzz(300)
@given(labels=label_arrays(), layout=st.sampled_from(LAYOUTS), data=st.data())
def test_fuzz_measure_segments(labels, layout, data, fuzz_tally):
    spacing, spacing_ok = data.draw(spacings(labels.ndim))
    image, image_ok = data.draw(images(labels.shape))
    with tempfile.TemporaryDirectory() as folder:
        arr = laid_out(labels, layout, folder)
        before = np.array(arr, copy=True)
        image_before = None if image is None else image.copy()
        df, exc = attempt(measure_segments, arr, image, spacing)
        if exc is not None:
            check_refusal(exc, "spacing", "image")
            assert not (spacing_ok and image_ok) or "spacing" in str(exc), f"refused valid input: {exc}"
            if spacing_ok and image_ok:  # an extreme spacing: out of float64 range, or too anisotropic
                assert "float64 range" in str(exc) or "anisotropic" in str(exc), exc
            count(fuzz_tally, "label volumes (measure_segments)", "refused")
        else:
            assert spacing_ok and image_ok, f"accepted spacing {spacing!r} / image {type(image)}"
            check_measured(df, labels, image, spacing)
            count(fuzz_tally, "label volumes (measure_segments)", "accepted")
        # never modified: values, dtype, and the file behind a memmap
        assert arr.dtype == labels.dtype
        np.testing.assert_array_equal(arr, before)
        np.testing.assert_array_equal(arr, labels)
        if image is not None:
            np.testing.assert_array_equal(image, image_before)
        del arr


# --------------------------------------------------------------------------- automatic runs
@st.composite
def attribute_tables(draw):
    """A small segment table: unique ids (any uint64), 1 to 4 numeric columns of any scale."""
    n = draw(st.integers(3, 24))
    ids = draw(st.lists(st.integers(1, U64_MAX), min_size=n, max_size=n, unique=True))
    columns = {"label": np.array(ids, dtype=np.uint64)}
    for j in range(draw(st.sampled_from([2, 2, 3, 4, 1]))):  # PCA needs 2 attributes
        kind = draw(st.sampled_from(["normal", "normal", "few values", "constant", "integers", "booleans"]))
        if kind == "normal":
            scale = 10.0 ** draw(st.integers(-300, 300))
            values = np.array(draw(st.lists(st.floats(-10, 10), min_size=n, max_size=n))) * scale
        elif kind == "few values":
            values = np.array(draw(st.lists(st.sampled_from([-1.0, 0.0, 2.5]), min_size=n, max_size=n)))
        elif kind == "constant":
            values = np.full(n, draw(st.floats(-1e300, 1e300)))
        elif kind == "integers":
            values = np.array(draw(st.lists(st.integers(-(2**63), 2**63 - 1), min_size=n, max_size=n)), np.int64)
        else:
            values = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
        if values.dtype.kind == "f" and draw(st.booleans()):
            values[draw(st.integers(0, n - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        columns[f"c{j}"] = values
    return pd.DataFrame(columns)


def check_auto_result(result, df: pd.DataFrame) -> None:
    ids = np.sort(df["label"].to_numpy(np.uint64))
    np.testing.assert_array_equal(result.segment_ids, ids)
    n, used = len(ids), result.used
    assert used.dtype == bool and used.shape == (n,) and used.sum() >= 3
    assert result.embedding.shape == (n, 2) and np.isfinite(result.embedding[used]).all()
    assert np.isnan(result.embedding[~used]).all()
    d = result.density
    g = result.params.grid_size
    assert d.values.shape == (g, g) and np.isfinite(d.values).all() and (d.values >= 0).all()
    assert (np.diff(d.x) > 0).all() and (np.diff(d.y) > 0).all()
    dx, dy = d.spacing
    assert d.values.sum() * dx * dy == pytest.approx(1.0, rel=1e-9)
    m = result.n_peaks
    assert m >= 1 and result.transfer.n_peaks == m
    assert ((result.peak[used] >= 0) & (result.peak[used] < m)).all() and (result.peak[~used] == -1).all()
    assert ((result.valley[used] >= 0) & (result.valley[used] < len(result.complex.minima))).all()
    sigma = result.sigma
    assert ((sigma[used] >= 0) & (sigma[used] <= 1)).all() and np.isnan(sigma[~used]).all()
    assert np.isfinite(result.d_peak[used]).all() and (result.d_peak[used] >= 0).all()
    rgba = result.rgba
    assert rgba.shape == (n, 4) and np.isfinite(rgba).all() and (rgba >= 0).all() and (rgba <= 1).all()
    assert (rgba[~used] == 0).all()
    np.testing.assert_array_equal(rgba, result.transfer.evaluate(sigma, result.peak))
    # embedded points lie inside the density grid
    c = d.to_grid(result.embedding[used])
    assert (c >= -1e-9).all() and (c <= g - 1 + 1e-9).all()


@fuzz(60)
@given(
    df=attribute_tables(),
    grid_size=st.integers(16, 64),
    bandwidth=st.one_of(st.sampled_from(["scott", "silverman", "botev"]), st.floats(1e-3, 10.0)),
    persistence=st.floats(0.0, 1.0),
    interpolation=st.sampled_from(["geodesic", "linear"]),
    standardize=st.sampled_from(["zscore", "robust", None]),
    nan_policy=st.sampled_from(["drop", "impute"]),
)
def test_fuzz_automatic_runs(df, grid_size, bandwidth, persistence, interpolation, standardize, nan_policy, fuzz_tally):
    from napari_volume_puzzle.auto.pipeline import auto_transfer_function
    from napari_volume_puzzle.data.table import SegmentTableWarning

    before = df.copy(deep=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow in the statistics of extreme columns
        result, exc = attempt(
            auto_transfer_function,
            df,
            method="pca",
            grid_size=grid_size,
            bandwidth=bandwidth,
            persistence=persistence,
            interpolation=interpolation,
            standardize=standardize,
            nan_policy=nan_policy,
        )
    if exc is not None:
        check_refusal(exc, "table", "column", "segment", "attribute", "points", "bandwidth")
        count(fuzz_tally, "automatic runs (pca)", "refused")
    else:
        check_auto_result(result, df)
        count(fuzz_tally, "automatic runs (pca)", "accepted")
    pd.testing.assert_frame_equal(df, before)


# --------------------------------------------------------------------------- saved documents
JSON_LEAVES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 20),
    st.integers(-(2**70), 2**70),
    st.sampled_from([0.5, -0.0, 1.5, 1e300, 2.0]),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from(["nan", "inf", "-inf", "", "x", "<f8", "|b1", "<i8", "<u8", "|u1", "<c16", "O"]),
    st.sampled_from(["auto-result", "transfer-auto", "transfer-1d", "transfer-2d", "viridis", "label"]),
)
JSON_KEYS = st.sampled_from(["__ndarray__", "dtype", "shape", "__value__", "type", "version", "name", "colors"])
JSON_VALUES = st.recursive(
    JSON_LEAVES, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(JSON_KEYS, inner, max_size=3), max_leaves=6
)
EDITS = ("drop", "replace", "replace", "truncate", "extend", "scale", "nudge", "nudge", "as text")


def edit_document(data, doc: dict) -> dict:
    """A copy of ``doc`` with 1..3 random edits at random depths."""
    doc = copy.deepcopy(doc)
    # where to edit: uniformly at random (hypothesis' own choices favour the first keys)
    rnd = data.draw(st.randoms(use_true_random=True), label="where")
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        parent, key, node = None, None, doc
        while isinstance(node, (dict, list)) and node and (parent is None or rnd.random() < 0.75):
            key = rnd.choice(list(node) if isinstance(node, dict) else range(len(node)))
            parent, node = node, node[key]
        if parent is None:
            continue
        op = rnd.choice(EDITS)
        if op == "drop":
            del parent[key]
        elif op == "truncate" and isinstance(node, list) and node:
            parent[key] = node[: data.draw(st.integers(0, len(node) - 1))]
        elif op == "extend" and isinstance(node, list):
            parent[key] = node + [copy.deepcopy(node[-1]) if node else 0]
        elif op == "scale" and isinstance(node, (int, float)) and not isinstance(node, bool):
            factor = data.draw(st.sampled_from([-1, 0, 2, 1e300, 1e-300, 2**64]))
            parent[key] = node * factor
        elif op == "nudge" and isinstance(node, (int, float)) and not isinstance(node, bool):
            parent[key] = node + 1 if isinstance(node, int) else node * 1.5
        elif op == "as text":
            parent[key] = json.dumps(node)
        else:
            parent[key] = data.draw(JSON_VALUES, label="value")
    return doc


@functools.cache
def saved_documents() -> dict:
    """Plain-JSON documents of a small automatic result and of each transfer function kind."""
    from napari_volume_puzzle.transfer import TransferFunction1D, TransferFunction2D

    result = _small_result()
    docs = {
        "result": result.to_dict(),
        "transfer-auto": result.transfer.to_dict(),
        "transfer-1d": TransferFunction1D("a", "magma", [(0, 0.1), (0.5, 0.4), (1, 1)], range=(-1, 2)).to_dict(),
        "transfer-2d": TransferFunction2D(("a", "b"), ("viridis", ["#ff0000", "#0000ff"]), mix=0.3).to_dict(),
    }
    return {k: json.loads(json.dumps(v)) for k, v in docs.items()}


def check_loaded_result(r) -> None:
    n = len(r.segment_ids)
    assert r.segment_ids.dtype == np.uint64 and r.segment_ids.ndim == 1
    assert r.used.dtype == bool and r.used.shape == (n,)
    assert r.embedding.shape == (n, 2) and np.isfinite(r.embedding[r.used]).all()
    d, msc = r.density, r.complex
    g0, g1 = d.values.shape
    assert d.x.shape == (g0,) and d.y.shape == (g1,) and min(g0, g1) >= 2
    assert np.isfinite(d.values).all() and (d.values >= 0).all()
    assert (np.diff(d.x) > 0).all() and (np.diff(d.y) > 0).all()
    assert d.bandwidth.shape == (2,) and (d.bandwidth > 0).all()
    m, k = len(msc.maxima), len(msc.minima)
    assert msc.maxima.shape == (m, 2) and msc.minima.shape == (k, 2) and m >= 1 and k >= 1
    for extrema in (msc.maxima, msc.minima):
        assert ((extrema >= 0) & (extrema < [g0, g1])).all()
    assert msc.ascending.shape == d.values.shape and msc.descending.shape == d.values.shape
    assert ((msc.ascending >= 0) & (msc.ascending < m)).all() and ((msc.descending >= 0) & (msc.descending < k)).all()
    assert r.transfer.n_peaks == m
    assert r.peak.dtype.kind == "i" and r.peak.shape == (n,) and ((r.peak >= -1) & (r.peak < m)).all()
    assert r.valley.dtype.kind == "i" and ((r.valley >= -1) & (r.valley < k)).all()
    s = r.sigma[r.used]
    assert ((s >= 0) & (s <= 1)).all()
    assert r.rgba.shape == (n, 4) and np.isfinite(r.rgba).all() and (r.rgba >= 0).all() and (r.rgba <= 1).all()
    # what the widget does next with a loaded result
    np.testing.assert_array_equal(r.recolor().rgba, r.transfer.evaluate(r.sigma, r.peak))


def check_loaded_transfer(tf) -> None:
    from napari_volume_puzzle.data.table import SegmentTable
    from napari_volume_puzzle.transfer import AutoTransferFunction, TransferFunction1D

    if isinstance(tf, AutoTransferFunction):
        m = tf.n_peaks
        if m == 0:
            return
        rgba = tf.evaluate(np.array([0.0, 0.5, 1.0, np.nan]), np.array([0, m - 1, -1, 0]))
    else:
        names = [tf.attribute] if isinstance(tf, TransferFunction1D) else list(tf.attributes)
        if len(set(names)) != len(names) or {"label", "index"} & set(names):
            return
        values = [0.0, 1.0, np.nan, 5.0, -3.0]
        table = SegmentTable.from_dataframe(pd.DataFrame({"label": [1, 2, 3, 4, 5], **dict.fromkeys(names, values)}))
        rgba = tf.evaluate(table)
    assert np.isfinite(rgba).all() and (rgba >= 0).all() and (rgba <= 1).all()


@fuzz(400)
@given(kind=st.sampled_from(["result", "result", "transfer-auto", "transfer-1d", "transfer-2d"]), data=st.data())
def test_fuzz_saved_documents(kind, data, fuzz_tally):
    from napari_volume_puzzle.auto.pipeline import load_result
    from napari_volume_puzzle.transfer import load_transfer_function

    doc = edit_document(data, saved_documents()[kind])
    raw = json.dumps(doc).encode()
    damage = data.draw(st.sampled_from(["none"] * 6 + ["truncated", "bad bytes"]), label="damage")
    if damage == "truncated":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif damage == "bad bytes":
        at = data.draw(st.integers(0, len(raw)))
        raw = raw[:at] + b"\xff\xfe" + raw[at:]
    other = data.draw(st.integers(0, 5)) == 0  # the other loader: a document of the wrong kind
    loader = load_result if (kind == "result") != other else load_transfer_function
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "saved.json"
        path.write_bytes(raw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            obj, exc = attempt(loader, path)
        suite = f"saved documents ({loader.__name__})"
        if exc is not None:
            assert isinstance(exc, ValueError), exc
            check_refusal(exc, path.name)
            count(fuzz_tally, suite, "refused")
        else:
            assert not other
            (check_loaded_result if loader is load_result else check_loaded_transfer)(obj)
            count(fuzz_tally, suite, "accepted")
        assert path.read_bytes() == raw
