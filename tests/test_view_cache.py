"""The disk cache of a zarr-backed volume's view: identity (what makes a new key), the
stored view against the one built in memory, reuse by the view's preparation, and faults."""

from __future__ import annotations

import time

import numpy as np
import pytest

zarr = pytest.importorskip("zarr")  # the io extra; the testing extra installs it
da = pytest.importorskip("dask.array")

from napari_volume_puzzle.render import cache  # noqa: E402
from napari_volume_puzzle.render.mixture import build_mixture_pyramid, dense_level0  # noqa: E402


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    folder = tmp_path / "views"
    monkeypatch.setenv(cache.ENV, str(folder))
    return folder


def cells(shape=(40, 36, 33), seed=0):
    """Random boxes of large ids (above 2^32) on background."""
    rng = np.random.default_rng(seed)
    labels = np.zeros(shape, np.uint64)
    for i in range(60):
        z, y, x = (rng.integers(0, s - 4) for s in shape)
        labels[z : z + rng.integers(2, 9), y : y + rng.integers(2, 9), x : x + rng.integers(2, 9)] = 2**33 + 7 * i
    return labels


def on_disk(tmp_path, labels, name="labels.zarr"):
    z = zarr.open_array(str(tmp_path / name), mode="w", shape=labels.shape, dtype=labels.dtype, chunks=(16, 16, 16))
    z[...] = labels
    return z


def same_pyramid(a, b):
    assert np.array_equal(a.dense.index, b.dense.index) and a.dense.index.dtype == b.dense.index.dtype
    assert np.array_equal(a.dense.ids, b.dense.ids) and a.dense.ids.dtype == np.uint64
    assert len(a.levels) == len(b.levels) and a.k == b.k
    for la, lb in zip(a.levels, b.levels, strict=True):
        assert la.factor == lb.factor
        assert np.array_equal(la.ids, lb.ids) and np.array_equal(la.weights, lb.weights)


def test_identity_follows_the_files_not_the_handle(tmp_path):
    labels = cells()
    z = on_disk(tmp_path, labels)
    again = zarr.open_array(str(tmp_path / "labels.zarr"), mode="r")
    assert cache.identity(z) == cache.identity(again) is not None
    assert cache.identity(labels) is None  # in memory: not cached
    other = on_disk(tmp_path, labels, "copy.zarr")
    assert cache.identity(other) != cache.identity(z)  # the same values in another store


def test_identity_of_a_changed_chunk_is_new(tmp_path):
    z = on_disk(tmp_path, cells())
    before = cache.identity(z)
    time.sleep(0.05)
    z[20:24, 20:24, 20:24] = 99
    assert cache.identity(z) != before


def test_dask_identity_names_the_graph_and_its_zarr_sources(tmp_path):
    z = on_disk(tmp_path, cells())
    d = da.from_zarr(z)
    ident = cache.identity(d)
    assert ident is not None and ident["sources"] == [cache.identity(z)]
    assert cache.identity(da.from_zarr(str(tmp_path / "labels.zarr"))) is not None
    assert cache.identity(d[::2]) != ident  # another array of the same store
    assert cache.identity(da.from_array(cells(), chunks=16)) is None  # not read from files


@pytest.mark.parametrize("factor", [1, 2])
def test_stored_view_loads_equal_to_the_built_one(tmp_path, cache_dir, factor):
    z = on_disk(tmp_path, cells())
    built = build_mixture_pyramid(dense_level0(z, factor))
    assert cache.load(z, factor) is None
    path = cache.store(z, built, factor)
    assert path is not None and path.parent == cache_dir and path.suffix == ".zarr"
    assert not [p for p in cache_dir.iterdir() if p.suffix == ".tmp"]  # renamed into place
    loaded = cache.load(zarr.open_array(str(tmp_path / "labels.zarr"), mode="r"), factor)
    same_pyramid(loaded, built)
    assert not loaded.dense.index.flags.writeable and not loaded.levels[0].ids.flags.writeable
    assert cache.load(z, 3 - factor) is None  # another reduction: another key
    assert cache.clear() == 1 and cache.load(z, factor) is None


def test_nothing_is_cached_for_arrays_in_memory_or_with_the_cache_off(tmp_path, cache_dir, monkeypatch):
    labels = cells()
    built = build_mixture_pyramid(dense_level0(labels))
    assert cache.store(labels, built) is None and not cache_dir.exists()
    z = on_disk(tmp_path, labels)
    monkeypatch.setenv(cache.ENV, "off")
    assert cache.cache_dir() is None and cache.store(z, built) is None and cache.load(z) is None


def test_a_damaged_group_is_removed_and_rebuilt(tmp_path, cache_dir, caplog):
    z = on_disk(tmp_path, cells())
    path = cache.store(z, build_mixture_pyramid(dense_level0(z)))
    for chunk in (path / "index").rglob("*"):
        if chunk.is_file() and chunk.name != "zarr.json":
            chunk.write_bytes(b"not a chunk")
    with caplog.at_level("WARNING"):
        assert cache.load(z) is None
    assert "unreadable" in caplog.text and not path.exists()


def test_the_view_preparation_reuses_the_cache(tmp_path, cache_dir, monkeypatch):
    """The second preparation of the same zarr data reads nothing of it: the view comes
    from the cache, equal to the first one."""
    import napari_volume_puzzle._napari.puzzle_layer as pl

    z = on_disk(tmp_path, cells((48, 40, 36)))
    first = pl.prepare_puzzle_volume(z, reduction=(2, "test"))
    assert len(list(cache_dir.glob("*.zarr"))) == 1

    def no_reading(*args, **kwargs):
        raise AssertionError("the cached view was built again")

    monkeypatch.setattr(pl, "_dense_level0", no_reading)
    monkeypatch.setattr(pl, "build_mixture_pyramid", no_reading)
    again = pl.prepare_puzzle_volume(zarr.open_array(str(tmp_path / "labels.zarr"), mode="r"), reduction=(2, "test"))
    same_pyramid(again.pyramid, first.pyramid)
    assert np.array_equal(again.geometry.index, first.geometry.index)
    time.sleep(0.05)
    z[0:4, 0:4, 0:4] = 3  # the data changed: built again
    with pytest.raises(AssertionError, match="built again"):
        pl.prepare_puzzle_volume(z, reduction=(2, "test"))


def test_add_puzzle_volume_stores_and_reuses_the_view(tmp_path, cache_dir, monkeypatch):
    """The synchronous attach of a zarr-backed layer stores its view; the next attach of the
    same data (a new session's layer) reads nothing of it and shows the same picture data."""
    from napari.components import ViewerModel

    import napari_volume_puzzle._napari.puzzle_layer as pl

    on_disk(tmp_path, cells((48, 40, 36), seed=3))
    viewer = ViewerModel(ndisplay=3)
    layer = viewer.add_labels(zarr.open_array(str(tmp_path / "labels.zarr"), mode="r"))
    first = pl.add_puzzle_volume(viewer, layer)
    assert first.fallback_reason is None and len(list(cache_dir.glob("*.zarr"))) == 1
    want = cache.load(layer.data)
    first.remove()

    def no_reading(*args, **kwargs):
        raise AssertionError("the cached view was built again")

    monkeypatch.setattr(pl, "_dense_level0", no_reading)
    monkeypatch.setattr(pl, "build_mixture_pyramid", no_reading)
    viewer = ViewerModel(ndisplay=3)
    layer = viewer.add_labels(zarr.open_array(str(tmp_path / "labels.zarr"), mode="r"))
    again = pl.add_puzzle_volume(viewer, layer, colors={2**33 + 7: (1, 0, 0, 1)})
    assert again.fallback_reason is None
    same_pyramid(cache.load(layer.data), want)
    np.testing.assert_array_equal(again.dense.index, want.dense.index)
    assert np.count_nonzero(again.layer.puzzle_table[:, 3]) == 1  # the one coloured segment
