"""Tests of per-segment measurement against analytic shapes, brute force and scikit-image."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import ndimage
from skimage.measure import regionprops_table

from napari_volume_puzzle.data.measure import (
    GEOMETRY_COLUMNS,
    INTENSITY_COLUMNS,
    SegmentMoments,
    measure_segments,
)

DATA = Path(__file__).resolve().parent / "data"  # vendored real volumes (see data/README.md)

# offsets of the 26-neighbourhood and their line direction (d and -d are one direction),
# written independently of the module
OFFSETS = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)]
DIRECTIONS = [o for o in OFFSETS if o > (0, 0, 0)]


def ball(radius: float, centre, shape, spacing=(1.0, 1.0, 1.0), dtype=np.uint8) -> np.ndarray:
    """Voxels whose physical centre lies in the closed ball."""
    z, y, x = np.ogrid[: shape[0], : shape[1], : shape[2]]
    d2 = (z * spacing[0] - centre[0]) ** 2 + (y * spacing[1] - centre[1]) ** 2 + (x * spacing[2] - centre[2]) ** 2
    return (d2 <= radius**2).astype(dtype)


def blobs(shape=(18, 21, 25), n_ids=6, seed=0) -> np.ndarray:
    """Random blocky segments with ragged boundaries, touching each other and the edges."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, n_ids + 1, size=tuple(-(-s // 4) for s in shape))
    lab = np.kron(coarse, np.ones((4, 4, 4), dtype=np.int64))[: shape[0], : shape[1], : shape[2]]
    flip = rng.random(shape) < 0.1
    lab[flip] = rng.integers(0, n_ids + 1, size=int(flip.sum()))
    return lab.astype(np.uint16)


def brute_force(labels: np.ndarray, image=None, spacing=(1.0, 1.0, 1.0)) -> dict:
    """Per-label reference by explicit loops over labels and numpy on voxel lists."""
    s = np.asarray(spacing, dtype=float)
    ids = [v for v in np.unique(labels) if v != 0]
    padded = np.pad(labels, 1)  # outside the volume = background
    out = {k: [] for k in ("ids", "count", "centroid", "cov", "bmin", "bmax", "cross", "mean", "std", "min", "max")}
    for v in ids:
        mask = labels == v
        coords = np.argwhere(mask)
        phys = coords * s
        out["ids"].append(v)
        out["count"].append(len(coords))
        out["centroid"].append(phys.mean(axis=0))
        cov = np.cov(phys.T, bias=True).reshape(3, 3) + np.diag(s**2 / 12.0)
        out["cov"].append(cov)
        out["bmin"].append(coords.min(axis=0))
        out["bmax"].append(coords.max(axis=0))
        cross = np.zeros(len(DIRECTIONS), dtype=np.int64)
        for o in OFFSETS:
            neighbour = padded[
                1 + o[0] : 1 + o[0] + labels.shape[0],
                1 + o[1] : 1 + o[1] + labels.shape[1],
                1 + o[2] : 1 + o[2] + labels.shape[2],
            ]
            d = o if o > (0, 0, 0) else tuple(-c for c in o)
            cross[DIRECTIONS.index(d)] += np.count_nonzero(mask & (neighbour != v))
        out["cross"].append(cross)
        if image is not None:
            vals = image[mask].astype(np.float64)
            out["mean"].append(vals.mean())
            out["std"].append(vals.std())
            out["min"].append(vals.min())
            out["max"].append(vals.max())
    return {k: np.array(v) for k, v in out.items()}


def assert_moments_equal(a: SegmentMoments, b: SegmentMoments) -> None:
    np.testing.assert_array_equal(a.ids, b.ids)
    for name in ("count", "sum1", "sum2", "bbox_min", "bbox_max", "crossings"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    if a.has_image:
        pd.testing.assert_frame_equal(a.to_dataframe(), b.to_dataframe(), check_exact=False, rtol=1e-12)


# ----------------------------------------------------------------------------- analytic


def test_ball_radius_12():
    r = 12
    labels = ball(r, (16, 16, 16), (33, 33, 33))
    df = measure_segments(labels)
    row = df.iloc[0]
    assert list(df.columns) == list(GEOMETRY_COLUMNS)
    assert abs(row.volume / (4 / 3 * np.pi * r**3) - 1) < 0.02
    assert abs(row.length / (2 * r) - 1) < 0.05
    assert abs(row.diameter / (2 * r) - 1) < 0.05
    assert abs(row.sphericity - 1) < 0.02
    # centred on a voxel: -1.7 % (its voxel volume is itself -1.2 % off)
    assert abs(row.surface_area / (4 * np.pi * r**2) - 1) < 0.02
    np.testing.assert_allclose([row.centroid_z, row.centroid_y, row.centroid_x], 16.0, atol=1e-9)
    np.testing.assert_allclose([row.extent_z, row.extent_y, row.extent_x], 2 * r + 1)
    assert row.elongation > 0.999 and row.flatness > 0.999
    assert row.voxel_count == labels.sum()


@pytest.mark.parametrize(("radius", "tol"), [(4, 0.03), (8, 0.01), (12, 0.008), (20, 0.002)])
def test_surface_area_digital_balls(radius, tol):
    """The documented Crofton error bounds on balls with random sub-voxel centres."""
    rng = np.random.default_rng(radius)
    errors = []
    for _ in range(4):
        n = 2 * radius + 6
        centre = n / 2 + rng.uniform(-0.5, 0.5, size=3)
        df = measure_segments(ball(radius, centre, (n, n, n)))
        errors.append(df.surface_area.iloc[0] / (4 * np.pi * radius**2) - 1)
    assert max(abs(e) for e in errors) < tol, errors


def test_surface_area_axis_aligned_cube_documented_bias():
    """Axis-aligned flat faces are under-estimated (documented: about -8 % at side 60)."""
    cube = np.zeros((62, 62, 62), np.uint8)
    cube[1:-1, 1:-1, 1:-1] = 1
    err = measure_segments(cube).surface_area.iloc[0] / (6 * 60**2) - 1
    assert -0.09 < err < -0.073


def test_single_voxel():
    df = measure_segments(np.ones((1, 1, 1), np.uint8), spacing=(2.0, 2.0, 2.0))
    row = df.iloc[0]
    # a cube of side a has second moments a^2/12 per axis
    np.testing.assert_allclose([row.length, row.diameter], 2 * np.sqrt(5 * 4 / 12))
    np.testing.assert_allclose(row.volume, 8.0)
    np.testing.assert_allclose([row.extent_z, row.extent_y, row.extent_x], 2.0)
    # documented: the 26-neighbourhood Crofton estimate gives half the cube's area
    np.testing.assert_allclose(row.surface_area, 12.0, rtol=0.01)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_cylinder_along_axis(axis):
    r, length = 5, 41
    yy, xx = np.mgrid[-7:8, -7:8]
    disk = (yy**2 + xx**2 <= r * r).astype(np.uint8)
    cyl = np.zeros((length + 4, 15, 15), np.uint8)
    cyl[2 : 2 + length] = disk
    cyl = np.moveaxis(cyl, 0, axis)
    df = measure_segments(cyl)
    row = df.iloc[0]
    # along the axis the union of voxel boxes is a segment of length L: variance L^2/12
    np.testing.assert_allclose(row.length, 2 * np.sqrt(5 * length**2 / 12), rtol=1e-9)
    # a solid disk of radius r has variance r^2/4 per axis: diameter sqrt(5) r
    assert abs(row.diameter / (np.sqrt(5) * r) - 1) < 0.03
    orientation = np.array([row.orientation_z, row.orientation_y, row.orientation_x])
    np.testing.assert_allclose(orientation, np.eye(3)[axis], atol=1e-9)
    np.testing.assert_allclose(row.flatness, 1.0, atol=1e-9)  # 4-fold symmetric section
    assert abs(row.elongation / np.sqrt((r**2 / 4) / (length**2 / 12)) - 1) < 0.03
    extent = np.array([row.extent_z, row.extent_y, row.extent_x])
    assert extent[axis] == length
    lateral = 2 * np.pi * r * length + 2 * np.pi * r**2
    assert abs(row.surface_area / lateral - 1) < 0.1


def test_oblique_cylinder():
    u = np.array([1.0, 2.0, 2.0]) / 3.0
    r, half = 4.0, 25.0
    n = 60
    grid = np.stack(np.meshgrid(*(np.arange(n),) * 3, indexing="ij"), axis=-1).astype(float)
    rel = grid - (n - 1) / 2
    t = rel @ u
    radial = np.linalg.norm(rel - t[..., None] * u, axis=-1)
    labels = ((np.abs(t) <= half) & (radial <= r)).astype(np.uint32) * 7
    df = measure_segments(labels)
    row = df.iloc[0]
    orientation = np.array([row.orientation_z, row.orientation_y, row.orientation_x])
    np.testing.assert_allclose(orientation, u, atol=0.01)
    assert abs(row.length / (2 * np.sqrt(5 * (2 * half) ** 2 / 12)) - 1) < 0.02
    assert abs(row.diameter / (np.sqrt(5) * r) - 1) < 0.05
    ref = brute_force(labels)
    moments = SegmentMoments.from_chunk(labels)
    centroid, cov = moments.covariance()
    np.testing.assert_allclose(cov, ref["cov"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(centroid, ref["centroid"], rtol=1e-12)
    evals, evecs = np.linalg.eigh(ref["cov"][0])
    np.testing.assert_allclose(row.length, 2 * np.sqrt(5 * evals[2]), rtol=1e-9)
    np.testing.assert_allclose(orientation, np.abs(evecs[:, 2]), atol=1e-9)


def test_anisotropic_spacing_physical_ball():
    spacing = (2.0, 1.0, 0.5)
    r = 12.0
    centre = (15.3, 14.8, 15.1)
    labels = ball(r, centre, (16, 31, 62), spacing, dtype=np.int32)
    df = measure_segments(labels, spacing=spacing)
    row = df.iloc[0]
    np.testing.assert_allclose(row.volume, labels.sum() * 1.0)
    assert abs(row.volume / (4 / 3 * np.pi * r**3) - 1) < 0.02
    assert abs(row.length / (2 * r) - 1) < 0.05
    assert abs(row.diameter / (2 * r) - 1) < 0.05
    assert abs(row.surface_area / (4 * np.pi * r**2) - 1) < 0.025
    assert abs(row.sphericity - 1) < 0.03
    np.testing.assert_allclose([row.centroid_z, row.centroid_y, row.centroid_x], centre, atol=0.1)
    ref = brute_force(labels, spacing=spacing)
    centroid, cov = SegmentMoments.from_chunk(labels, spacing=spacing).covariance()
    np.testing.assert_allclose(centroid, ref["centroid"], rtol=1e-12)
    np.testing.assert_allclose(cov, ref["cov"], rtol=1e-9, atol=1e-9)
    extent = np.array([row.extent_z, row.extent_y, row.extent_x])
    np.testing.assert_allclose(extent, (ref["bmax"][0] - ref["bmin"][0] + 1) * spacing)


# ----------------------------------------------------------------------------- brute force


@pytest.mark.parametrize("seed", [0, 1])
def test_moments_and_crossings_against_brute_force(seed):
    labels = blobs(seed=seed)
    rng = np.random.default_rng(seed)
    image = rng.normal(1000.0, 50.0, size=labels.shape).astype(np.float32)
    spacing = (1.5, 1.0, 0.7)
    moments = SegmentMoments.from_chunk(labels, image, spacing=spacing)
    ref = brute_force(labels, image, spacing)
    np.testing.assert_array_equal(moments.ids, ref["ids"])
    np.testing.assert_array_equal(moments.count, ref["count"])
    np.testing.assert_array_equal(moments.bbox_min, ref["bmin"])
    np.testing.assert_array_equal(moments.bbox_max, ref["bmax"])
    np.testing.assert_array_equal(moments.crossings, ref["cross"])
    centroid, cov = moments.covariance()
    np.testing.assert_allclose(centroid, ref["centroid"], rtol=1e-12)
    np.testing.assert_allclose(cov, ref["cov"], rtol=1e-9, atol=1e-12)
    df = moments.to_dataframe()
    np.testing.assert_allclose(df.intensity_mean, ref["mean"], rtol=1e-12)
    np.testing.assert_allclose(df.intensity_std, ref["std"], rtol=1e-9)
    np.testing.assert_array_equal(df.intensity_min, ref["min"])
    np.testing.assert_array_equal(df.intensity_max, ref["max"])
    pd.testing.assert_frame_equal(measure_segments(labels, image, spacing), df)


def test_intensity_std_is_stable_for_large_offsets():
    labels = blobs(seed=3)
    rng = np.random.default_rng(3)
    image = 1e9 + rng.normal(0.0, 0.01, size=labels.shape)
    df = measure_segments(labels, image)
    ids = df.label.to_numpy()
    ref_std = ndimage.standard_deviation(image - 1e9, labels, ids)  # offset removed exactly
    np.testing.assert_allclose(df.intensity_std, ref_std, rtol=1e-4)


# ----------------------------------------------------------------------------- ids and dtypes


def test_large_uint64_ids_are_exact():
    base = blobs(seed=4)
    big = np.array([0, 2**64 - 1, 2**53 + 1, 2**60 + 3, 2**53, 2**63 + 5, 7], dtype=np.uint64)
    labels = big[base]
    df = measure_segments(labels)
    assert df.label.dtype == np.uint64
    present = np.unique(labels[labels != 0])
    np.testing.assert_array_equal(df.label.to_numpy(), present)
    # the same geometry with small consecutive ids (direct-indexing path)
    small = np.searchsorted(present, labels).astype(np.uint16) + 1
    small[labels == 0] = 0
    ref = measure_segments(small)
    pd.testing.assert_frame_equal(df.drop(columns="label"), ref.drop(columns="label"))


@pytest.mark.parametrize("dtype", [np.uint8, np.int8, np.int16, np.uint32, np.int64, np.uint64])
def test_integer_dtypes_and_non_consecutive_ids(dtype):
    base = blobs(seed=5, n_ids=5)
    info = np.iinfo(dtype)
    values = [0, 3, 17, int(info.max), 100, 42]
    if info.min < 0:
        values[2] = int(info.min)  # a negative id is an ordinary segment
    labels = np.array(values, dtype=dtype)[base]
    df = measure_segments(labels)
    assert df.label.dtype == dtype
    present = np.unique(labels[labels != 0])
    np.testing.assert_array_equal(df.label.to_numpy(), present)
    ref = brute_force(labels)
    np.testing.assert_array_equal(df.voxel_count, ref["count"])
    np.testing.assert_allclose(df[["centroid_z", "centroid_y", "centroid_x"]].to_numpy(), ref["centroid"])


def test_sorted_path_equals_direct_path():
    base = blobs(seed=6)
    sparse = np.array([0, 11, 5_000_000, 123_456, 9_999_999, 3, 77], dtype=np.uint32)[base]
    dense = np.array([0, 11, 50_000, 12_345, 60_000, 3, 77], dtype=np.uint32)[base]  # same order
    a = measure_segments(sparse)
    b = measure_segments(dense)
    pd.testing.assert_frame_equal(a.drop(columns="label"), b.drop(columns="label"))


def test_bool_labels_and_2d_input():
    mask = ball(6, (7, 7, 7), (15, 15, 15), dtype=bool)
    df = measure_segments(mask)
    assert df.label.tolist() == [1] and df.voxel_count.iloc[0] == mask.sum()
    labels2d = blobs(seed=7)[5]
    image2d = np.arange(labels2d.size, dtype=np.float64).reshape(labels2d.shape)
    d2 = measure_segments(labels2d, image2d, spacing=(0.5, 2.0))
    d3 = measure_segments(labels2d[None], image2d[None], spacing=(1.0, 0.5, 2.0))
    pd.testing.assert_frame_equal(d2, d3)


# ----------------------------------------------------------------------------- skimage


def _load(name):
    with np.load(DATA / name) as npz:
        return {k: npz[k] for k in npz.files}


@pytest.mark.parametrize("name", ["gala_fibsem_train.npz", "plantseg_1135_mini.npz"])
def test_agreement_with_regionprops(name):
    data = _load(name)
    labels, image = data["labels"], data["image"]
    spacing = tuple(float(v) for v in data.get("voxel_size_um", (1.0, 1.0, 1.0)))
    s = np.asarray(spacing)
    df = measure_segments(labels, image, spacing)
    ref = regionprops_table(
        labels,
        intensity_image=image,
        spacing=spacing,
        properties=("label", "area", "centroid", "bbox", "inertia_tensor", "axis_major_length",
                    "intensity_mean", "intensity_min", "intensity_max"),
    )  # fmt: skip
    np.testing.assert_array_equal(df.label.to_numpy(), ref["label"])
    np.testing.assert_allclose(df.volume, ref["area"], rtol=1e-12)
    np.testing.assert_array_equal(df.voxel_count * np.prod(s), ref["area"])
    for i, ax in enumerate("zyx"):
        np.testing.assert_allclose(df[f"centroid_{ax}"], ref[f"centroid-{i}"], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(df[f"extent_{ax}"], (ref[f"bbox-{i + 3}"] - ref[f"bbox-{i}"]) * s[i], rtol=1e-12)
    np.testing.assert_allclose(df.intensity_mean, ref["intensity_mean"], rtol=1e-10)
    np.testing.assert_array_equal(df.intensity_min, ref["intensity_min"])
    np.testing.assert_array_equal(df.intensity_max, ref["intensity_max"])
    # skimage's inertia tensor I of the voxel centres: I = tr(C) Id - C, so C = tr(I)/2 Id - I.
    # ours adds the second moment of one voxel box, s_i^2/12, on the diagonal.
    inertia = np.stack([[ref[f"inertia_tensor-{i}-{j}"] for j in range(3)] for i in range(3)], axis=-1)
    inertia = np.moveaxis(inertia, 0, -1)  # (n, 3, 3)
    c_centres = np.trace(inertia, axis1=1, axis2=2)[:, None, None] / 2 * np.eye(3) - inertia
    _, cov = SegmentMoments.from_chunk(labels, spacing=spacing).covariance()
    np.testing.assert_allclose(cov - np.diag(s**2 / 12), c_centres, rtol=1e-7, atol=1e-9 * float(s.max()) ** 2)
    if np.all(s == s[0]):
        # skimage axis_major_length = 2 sqrt(5 lambda_max) of the voxel centres
        major = np.sqrt(np.maximum(df.length**2 - 5 * s[0] ** 2 / 3, 0.0))
        np.testing.assert_allclose(major, ref["axis_major_length"], rtol=1e-7, atol=1e-6)


# ----------------------------------------------------------------------------- chunks


def _chunk(labels, image, bounds):
    """Block with a one-voxel halo where the volume continues, and its core."""
    lo = [max(a - 1, 0) for a, _ in bounds]
    hi = [min(b + 1, n) for (_, b), n in zip(bounds, labels.shape)]
    block = tuple(slice(a, b) for a, b in zip(lo, hi))
    core = tuple(slice(a - l, b - l) for (a, b), l in zip(bounds, lo))
    return SegmentMoments.from_chunk(labels[block], image[block], offset=lo, spacing=(1.2, 1.0, 0.9), core=core)


def test_chunk_merge_equals_one_chunk():
    data = _load("gala_fibsem_train.npz")
    labels, image = data["labels"], data["image"]
    whole = SegmentMoments.from_chunk(labels, image, spacing=(1.2, 1.0, 0.9))
    # two chunks along z
    a = _chunk(labels, image, [(0, 23), (0, 100), (0, 200)])
    b = _chunk(labels, image, [(23, 50), (0, 100), (0, 200)])
    assert_moments_equal(a.merge(b), whole)
    assert_moments_equal(b.merge(a), whole)
    # 2 x 3 x 2 chunks of uneven sizes, merged in a shuffled order
    edges = [(0, 17, 50), (0, 30, 61, 100), (0, 130, 200)]
    parts = [
        _chunk(labels, image, [(ez[i], ez[i + 1]), (ey[j], ey[j + 1]), (ex[k], ex[k + 1])])
        for ez, ey, ex in [edges]
        for i in range(2)
        for j in range(3)
        for k in range(2)
    ]
    order = np.random.default_rng(0).permutation(len(parts))
    merged = parts[order[0]]
    for i in order[1:]:
        merged = merged.merge(parts[i])
    assert_moments_equal(merged, whole)
    pd.testing.assert_frame_equal(merged.to_dataframe(), whole.to_dataframe(), check_exact=False, rtol=1e-12)


def test_threads_do_not_change_the_result():
    labels = np.concatenate([blobs(seed=8)] * 4, axis=0)  # 72 slices: several slabs
    image = np.random.default_rng(8).random(labels.shape)
    one = measure_segments(labels, image, n_threads=1)
    two = measure_segments(labels, image, n_threads=2)
    pd.testing.assert_frame_equal(one, two, check_exact=True)
    whole = SegmentMoments.from_chunk(labels, image).to_dataframe()
    pd.testing.assert_frame_equal(one, whole, check_exact=False, rtol=1e-12)


def test_chunk_without_halo_counts_the_cut_as_surface():
    labels = np.ones((10, 6, 6), np.uint8)
    halo = SegmentMoments.from_chunk(labels[:6], core=(slice(0, 5), slice(None), slice(None)))
    cut = SegmentMoments.from_chunk(labels[:5])
    assert cut.surface_area()[0] > halo.surface_area()[0]


# ----------------------------------------------------------------------------- inputs


def test_inputs_are_not_modified_and_layout_does_not_matter():
    labels = blobs(seed=9).astype(np.int32)
    image = np.random.default_rng(9).random(labels.shape)
    labels_copy, image_copy = labels.copy(), image.copy()
    df = measure_segments(labels, image, spacing=[2.0, 1.0, 1.0])
    np.testing.assert_array_equal(labels, labels_copy)
    np.testing.assert_array_equal(image, image_copy)
    # a non-contiguous view of a transposed copy gives the same table
    lt = np.ascontiguousarray(labels.transpose(2, 1, 0)).transpose(2, 1, 0)
    it = np.asfortranarray(image)
    pd.testing.assert_frame_equal(measure_segments(lt, it, spacing=(2.0, 1.0, 1.0)), df)


def test_big_endian_and_read_only_inputs():
    labels = blobs(seed=10).astype(np.int32)
    image = np.random.default_rng(10).random(labels.shape)
    ref = measure_segments(labels, image)
    be_labels, be_image = labels.astype(">i4"), image.astype(">f8")
    be_labels.setflags(write=False)
    be_image.setflags(write=False)
    df = measure_segments(be_labels, be_image)
    np.testing.assert_array_equal(df.label.to_numpy(), ref.label.to_numpy())
    pd.testing.assert_frame_equal(df.drop(columns="label"), ref.drop(columns="label"))
    half = image.astype(np.float16)
    d16 = measure_segments(labels, half)
    np.testing.assert_array_equal(d16.intensity_max, ndimage.maximum(half.astype(np.float64), labels, d16.label))


def test_empty_volume_gives_empty_table():
    df = measure_segments(np.zeros((4, 5, 6), np.uint16))
    assert list(df.columns) == list(GEOMETRY_COLUMNS) and len(df) == 0
    assert df.label.dtype == np.uint16
    dfi = measure_segments(np.zeros((0, 5, 6), np.int32), np.zeros((0, 5, 6)))
    assert list(dfi.columns) == list(GEOMETRY_COLUMNS) + list(INTENSITY_COLUMNS) and len(dfi) == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"labels": np.zeros((3, 3, 3), np.float32)}, "labels"),
        ({"labels": np.zeros((3, 3, 3, 3), np.uint8)}, "labels"),
        ({"labels": np.zeros(5, np.uint8)}, "labels"),
        ({"image": np.zeros((3, 3, 4))}, "image"),
        ({"image": np.zeros((3, 3, 3), np.complex64)}, "image"),
        ({"spacing": (1.0, 1.0)}, "spacing"),
        ({"spacing": (1.0, 0.0, 1.0)}, "spacing"),
        ({"spacing": (1.0, -1.0, 1.0)}, "spacing"),
        ({"spacing": (1.0, np.nan, 1.0)}, "spacing"),
        ({"spacing": "abc"}, "spacing"),
        ({"n_threads": 0}, "n_threads"),
    ],
)
def test_bad_input_raises_clear_error(kwargs, match):
    args = {"labels": np.ones((3, 3, 3), np.uint8), "image": None, "spacing": None}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        measure_segments(**args)


def test_bad_chunk_arguments():
    labels = np.ones((4, 4, 4), np.uint8)
    with pytest.raises(ValueError, match="offset"):
        SegmentMoments.from_chunk(labels, offset=(-1, 0, 0))
    with pytest.raises(ValueError, match="core"):
        SegmentMoments.from_chunk(labels, core=(slice(0, 4, 2), slice(None), slice(None)))
    a = SegmentMoments.from_chunk(labels, spacing=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="spacing"):
        a.merge(SegmentMoments.from_chunk(labels, spacing=(2.0, 1.0, 1.0)))
    with pytest.raises(ValueError, match="dtype"):
        a.merge(SegmentMoments.from_chunk(labels.astype(np.int32)))
    with pytest.raises(ValueError, match="intensity"):
        a.merge(SegmentMoments.from_chunk(labels, np.ones((4, 4, 4))))


def test_unit_names_the_physical_columns():
    """``unit=`` records each physical column's unit in ``attrs["units"]``: the spacing's
    unit to the power of the column's dimension; counts, ratios and directions have none."""
    labels = np.zeros((6, 7, 8), np.uint16)
    labels[1:4, 2:6, 1:7] = 5
    df = measure_segments(labels, spacing=(2.0, 1.0, 1.0), unit="nm")
    units = df.attrs["units"]
    assert units["volume"] == "nm³" and units["surface_area"] == "nm²"
    assert units["length"] == units["diameter"] == units["extent_z"] == units["centroid_x"] == "nm"
    assert not {"voxel_count", "sphericity", "elongation", "flatness", "orientation_z", "label"} & set(units)
    assert "units" not in measure_segments(labels).attrs
    with pytest.raises(ValueError, match="unit"):
        measure_segments(labels, unit=" ")
