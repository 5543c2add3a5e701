"""Fuzzing the public entry points, and the deep errors the fuzzing found.

Every input ends either in a result that passes independent sanity checks (shapes, ids
exact, no NaN where none is allowed, values recomputed by brute force) or in a
``ValueError`` / ``TypeError`` raised by this package whose message names the argument;
never another exception, a hang (hypothesis deadline) or a modified input. The examples
are a fixed, derandomised budget, so every run tries the same inputs; the terminal
summary prints how many (``fuzz_tally`` in ``conftest.py``).
"""

from __future__ import annotations

import json
import traceback
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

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
    from napari_volume_puzzle.data import measure

    lab = box_labels().astype(np.int32)
    image = np.linspace(0.0, 1.0, lab.size).reshape(lab.shape)
    expected = measure_segments(lab, image)
    compiled = (len(measure._accumulate.signatures), len(measure._run_values.signatures))
    frozen, frozen_image = lab.copy(), image.copy()
    frozen.setflags(write=False)
    frozen_image.setflags(write=False)
    mapped = np.memmap(tmp_path / "labels.dat", dtype=lab.dtype, mode="w+", shape=lab.shape)
    mapped[...] = lab
    mapped.flush()
    mapped = np.memmap(tmp_path / "labels.dat", dtype=lab.dtype, mode="r", shape=lab.shape)
    for labels, img in ((frozen, frozen_image), (mapped, image), (lab, frozen_image)):
        pd.testing.assert_frame_equal(measure_segments(labels, img), expected)
    assert (len(measure._accumulate.signatures), len(measure._run_values.signatures)) == compiled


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
