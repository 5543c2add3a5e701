"""Volumes from files (data.volumes) and their block-by-block measurement on dask (data.chunked)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _volume_files import write_all_formats, write_ome_zarr, zarr_array
from napari_volume_puzzle.data.chunked import block_bounds, measure_chunked
from napari_volume_puzzle.data.measure import INTENSITY_COLUMNS, measure_segments
from napari_volume_puzzle.data.volumes import read_volume, split_key


@pytest.fixture(scope="module")
def gala(real_data_dir):
    d = np.load(real_data_dir / "gala_fibsem_train.npz")
    return d["labels"], d["image"]


@pytest.fixture(scope="module")
def real_data_dir():
    from conftest import DATA

    return DATA


# ----------------------------------------------------------------------------- reading


def test_every_format_reads_back_the_same_volume(tmp_path, gala):
    labels, image = gala
    specs = write_all_formats(tmp_path, labels, image)
    for fmt, (lab_spec, img_spec) in specs.items():
        lab = read_volume(lab_spec)
        img = read_volume(img_spec, role="image")
        assert lab.format == img.format == fmt
        assert lab.lazy == (fmt in ("zarr", "hdf5")), fmt  # zarr and HDF5 stay on disk
        np.testing.assert_array_equal(np.asarray(lab.data), labels, err_msg=fmt)
        np.testing.assert_array_equal(np.asarray(img.data), image, err_msg=fmt)
        assert lab.dtype == labels.dtype and lab.shape == labels.shape


def test_containers_pick_the_array_of_their_role(tmp_path, gala):
    labels, image = gala
    specs = write_all_formats(tmp_path, labels, image)
    # no key: the labels / image by name (the npz's 1D voxel_size_um is never a volume)
    npz = read_volume(tmp_path / "both.npz")
    assert npz.key == "labels"
    assert read_volume(tmp_path / "both.npz", role="image").key == "image"
    h5 = read_volume(tmp_path / "both.h5")
    assert h5.key == "volumes/labels"
    assert read_volume(tmp_path / "both.h5", role="image").key == "volumes/raw"
    assert read_volume(tmp_path / "both.zarr").key == "labels"
    assert specs  # written


def test_ome_zarr_gives_its_finest_labels_and_their_spacing(tmp_path, gala):
    labels, image = gala
    write_ome_zarr(tmp_path / "cells.ome.zarr", labels, image=image)
    vol = read_volume(tmp_path / "cells.ome.zarr")
    assert vol.format == "ome-zarr" and vol.key == "labels/cells/0"
    assert vol.shape == labels.shape  # t and c dropped
    assert vol.spacing == (2.0, 1.0, 0.5)
    np.testing.assert_array_equal(np.asarray(vol.data), labels)
    img = read_volume(tmp_path / "cells.ome.zarr", role="image")
    assert img.key == "0" and img.shape == labels.shape
    np.testing.assert_array_equal(np.asarray(img.data), image)


def test_hdf5_element_size_is_the_spacing(tmp_path):
    import h5py

    with h5py.File(tmp_path / "v.h5", "w") as f:
        d = f.create_dataset("seg", data=np.ones((4, 5, 6), np.uint16))
        d.attrs["element_size_um"] = (0.5, 0.25, 0.25)
    vol = read_volume(tmp_path / "v.h5")
    assert vol.key == "seg" and vol.spacing == (0.5, 0.25, 0.25)
    # nothing keeps the file open once the volume is gone: it can be written again
    del vol
    import gc

    gc.collect()
    with h5py.File(tmp_path / "v.h5", "w") as f:
        f.create_dataset("seg", data=np.zeros((2, 2, 2), np.uint8))
    assert read_volume(tmp_path / "v.h5").shape == (2, 2, 2)


def test_split_key_only_after_a_container_suffix(tmp_path):
    assert split_key("a/b.h5:/x/y") == (tmp_path.__class__("a/b.h5"), "/x/y")
    assert split_key("a.npz:labels")[1] == "labels"
    assert split_key("c:/data/cells.tif")[1] is None  # a drive letter, not a key
    assert split_key("cells.zarr:labels/cells/0")[1] == "labels/cells/0"


@pytest.mark.parametrize(
    ("make", "spec", "match"),
    [
        (None, "missing.npy", "does not exist"),
        (None, "missing.h5:/labels", "does not exist"),
        ("h5", "v.h5:/nothing", "no dataset '/nothing'"),
        ("h5", "v.h5:/grp", "it is a group"),
        ("npz", "v.npz:nothing", "no array 'nothing'"),
        ("npz2", "v.npz", "several arrays"),
        ("zarr", "v.zarr:nothing", "no array or group 'nothing'"),
        ("txt", "v.txt", "unknown volume format"),
        ("npy", "v.npy:key", "single array"),
        ("bad_h5", "v.h5", "not a readable HDF5 file"),
    ],
)
def test_missing_files_and_datasets_are_clear_errors(tmp_path, make, spec, match):
    import h5py
    import zarr

    if make == "h5":
        with h5py.File(tmp_path / "v.h5", "w") as f:
            f.create_dataset("labels", data=np.ones((2, 2, 2), np.uint8))
            f.create_group("grp")
    elif make == "bad_h5":
        (tmp_path / "v.h5").write_text("not hdf5")
    elif make == "npz":
        np.savez(tmp_path / "v.npz", labels=np.ones((2, 2, 2), np.uint8))
    elif make == "npz2":
        np.savez(tmp_path / "v.npz", a=np.ones((2, 2, 2), np.uint8), b=np.ones((2, 2, 2), np.uint8))
    elif make == "zarr":
        zarr_array(
            zarr.open_group(str(tmp_path / "v.zarr"), mode="w"), "labels", np.ones((2, 2, 2), np.uint8), (2, 2, 2)
        )
    elif make == "txt":
        (tmp_path / "v.txt").write_text("x")
    elif make == "npy":
        np.save(tmp_path / "v.npy", np.ones((2, 2, 2), np.uint8))
    with pytest.raises((ValueError, FileNotFoundError), match=match):
        read_volume(f"{tmp_path}/{spec}")


@pytest.mark.parametrize("package", ["h5py", "zarr"])
def test_a_missing_optional_package_names_the_extra(tmp_path, monkeypatch, package):
    import h5py
    import zarr

    with h5py.File(tmp_path / "v.h5", "w") as f:
        f.create_dataset("labels", data=np.ones((2, 2, 2), np.uint8))
    zarr_array(zarr.open_group(str(tmp_path / "v.zarr"), mode="w"), "labels", np.ones((2, 2, 2), np.uint8), (2, 2, 2))
    monkeypatch.setitem(sys.modules, package, None)  # import fails as if not installed
    path = tmp_path / ("v.h5" if package == "h5py" else "v.zarr")
    with pytest.raises(ValueError, match=r"napari-volume-puzzle\[io\]"):
        read_volume(path)


# ----------------------------------------------------------------------------- chunked


def test_block_bounds_cover_the_volume_once():
    chunks = ((3, 3, 1), (4, 2), (5,))
    covered = np.zeros((7, 6, 5), int)
    for (z0, z1), (y0, y1), (x0, x1) in block_bounds(chunks):
        covered[z0:z1, y0:y1, x0:x1] += 1
    assert (covered == 1).all()


@pytest.mark.parametrize("chunks", [(16, 32, 48), (50, 100, 200), (7, 100, 33), (1, 50, 200)])
def test_chunked_measurement_equals_the_whole_volume(gala, chunks):
    import dask.array as da

    labels, image = gala
    spacing = (0.3, 0.1, 0.12)
    whole = measure_segments(labels, image, spacing=spacing)
    calls = []
    blocks = measure_chunked(
        da.from_array(labels, chunks=chunks),
        da.from_array(image, chunks=(10, 10, 10)),  # rechunked to the labels' blocks
        spacing,
        chunks=chunks,
        progress=lambda done, total: calls.append((done, total)),
    )
    geometry = [c for c in whole.columns if c not in INTENSITY_COLUMNS]
    # the integer sums are exact: every geometry column bit for bit
    assert blocks[geometry].equals(whole[geometry])
    np.testing.assert_allclose(blocks[list(INTENSITY_COLUMNS)], whole[list(INTENSITY_COLUMNS)], rtol=1e-12)
    n_blocks = len(block_bounds(da.from_array(labels, chunks=chunks).chunks))
    assert calls[-1] == (n_blocks, n_blocks) and len(calls) == n_blocks


@settings(max_examples=60, deadline=None)
@given(
    shape=st.tuples(st.integers(1, 9), st.integers(1, 9), st.integers(1, 9)),
    cuts=st.tuples(st.integers(1, 4), st.integers(1, 4), st.integers(1, 4)),
    n_labels=st.integers(1, 3),
    dtype=st.sampled_from(["uint8", "int32", "uint64"]),
    seed=st.integers(0, 2**31 - 1),
)
def test_face_corrections_give_the_whole_volume_s_crossings(shape, cuts, n_labels, dtype, seed):
    """Few labels in tiny random blocks: segments meet across faces, edges and corners of the
    blocks in every direction, and each such pair must be taken back exactly once."""
    import dask.array as da

    rng = np.random.default_rng(seed)
    vol = rng.integers(0, n_labels + 1, shape).astype(dtype)
    if dtype == "uint64":
        vol = np.where(vol > 0, vol.astype(np.uint64) << np.uint64(62), np.uint64(0))
    chunks = tuple(
        tuple(np.diff(np.unique(np.r_[0, rng.integers(1, max(n, 2), c), n])).tolist()) for n, c in zip(shape, cuts)
    )
    got = measure_chunked(da.from_array(vol, chunks=chunks), chunks=chunks, spacing=(1.5, 1.0, 0.7))
    want = measure_segments(vol, spacing=(1.5, 1.0, 0.7))
    assert got.equals(want)


class _Reads:
    """An array-like that records the size of every read dask makes of it (a store)."""

    def __init__(self, a: np.ndarray) -> None:
        self.a, self.shape, self.dtype, self.ndim = a, a.shape, a.dtype, a.ndim
        self.sizes: list[int] = []

    def __getitem__(self, key):
        out = self.a[key]
        self.sizes.append(int(np.size(out)))
        return out


def test_measure_segments_reads_a_lazy_volume_block_by_block(gala):
    import dask.array as da
    import zarr

    labels, image = gala
    rng = np.random.default_rng(0)
    ids = np.sort(rng.choice(2**40, 300, replace=False).astype(np.uint64)) + np.uint64(2**33)
    coarse = rng.integers(0, 301, size=(32, 16, 16))
    vol = np.concatenate([[0], ids]).astype(np.uint64)[np.repeat(np.repeat(np.repeat(coarse, 8, 0), 8, 1), 8, 2)]
    reads = _Reads(vol)  # 256 x 128 x 128: two blocks of MIN_BLOCK_VOXELS
    lazy = da.from_array(reads, chunks=(64, 128, 128))
    got = measure_segments(lazy, spacing=(2.0, 1.0, 1.0), unit="um")
    want = measure_segments(vol, spacing=(2.0, 1.0, 1.0), unit="um")
    assert got.equals(want) and got.attrs == want.attrs
    assert max(reads.sizes) <= 64 * 128 * 128  # the store's chunks, never the whole volume
    # a zarr array and a lazy image alone take the same path
    z = zarr.create_array(store={}, shape=labels.shape, chunks=(25, 50, 50), dtype=labels.dtype)
    z[...] = labels
    whole = measure_segments(labels, image)
    geometry = [c for c in whole.columns if c not in INTENSITY_COLUMNS]
    assert measure_segments(z)[geometry].equals(measure_segments(labels)[geometry])
    lazy_image = measure_segments(labels, da.from_array(image, chunks=(20, 20, 20)))
    assert lazy_image[geometry].equals(whole[geometry])
    np.testing.assert_allclose(lazy_image[list(INTENSITY_COLUMNS)], whole[list(INTENSITY_COLUMNS)], rtol=1e-12)
    with pytest.raises(ValueError, match="unit"):
        measure_segments(lazy, unit=" ")


def test_chunked_measurement_merges_tiny_chunks_and_takes_numpy_and_2d(gala):
    import dask.array as da

    labels, _ = gala
    lazy = da.from_array(labels, chunks=(5, 10, 10))  # 2000 tiny chunks
    assert measure_chunked(lazy).equals(measure_segments(labels))
    assert measure_chunked(labels[20]).equals(measure_segments(labels[20]))  # numpy, 2D
    empty = measure_chunked(np.zeros((4, 4, 4), np.uint8))
    assert len(empty) == 0 and list(empty.columns) == list(measure_segments(np.zeros((4, 4, 4), np.uint8)).columns)


def test_chunked_measurement_rejects_what_measure_segments_rejects(gala):
    import dask.array as da

    labels, image = gala
    with pytest.raises(ValueError, match="integer dtype"):
        measure_chunked(da.from_array(image.astype(np.float32)))
    with pytest.raises(ValueError, match="does not match labels shape"):
        measure_chunked(da.from_array(labels), da.from_array(image[:-1]))
    with pytest.raises(ValueError, match="spacing"):
        measure_chunked(da.from_array(labels), spacing=(1.0, -1.0, 1.0))


@pytest.mark.slow
def test_chunked_measurement_on_a_distributed_cluster(tmp_path, gala):
    """The blocks' moments pickle: worker processes measure a zarr volume."""
    import dask.array as da
    import zarr
    from distributed import Client, LocalCluster

    labels, image = gala
    g = zarr.open_group(str(tmp_path / "v.zarr"), mode="w")
    zarr_array(g, "labels", labels, (25, 50, 100))
    zarr_array(g, "image", image, (25, 50, 100))
    from napari_volume_puzzle.cli import main

    out = tmp_path / "cells.parquet"
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        with Client(cluster):
            table = measure_chunked(
                da.from_zarr(str(tmp_path / "v.zarr"), component="labels"),
                da.from_zarr(str(tmp_path / "v.zarr"), component="image"),
                chunks=(25, 50, 100),
            )
        # the command line, on the same cluster
        zarr_path = tmp_path / "v.zarr"
        argv = ["measure", f"{zarr_path}:labels", "--image", f"{zarr_path}:image", "--chunks", "25,50,100"]
        assert main([*argv, "--scheduler", cluster.scheduler_address, "-o", str(out)]) == 0
    whole = measure_segments(labels, image)
    geometry = [c for c in whole.columns if c not in INTENSITY_COLUMNS]
    import pandas as pd

    for got in (table, pd.read_parquet(out)):
        assert got[geometry].equals(whole[geometry])
        np.testing.assert_allclose(got[list(INTENSITY_COLUMNS)], whole[list(INTENSITY_COLUMNS)], rtol=1e-12)
