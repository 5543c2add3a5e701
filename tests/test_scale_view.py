"""A label volume far larger than memory in the 3D view: 4096 x 1024 x 1024 (16 GiB of
uint32 labels, 131,072 cells, ids above 65535) as a three-level multiscale layer, level 2
in zarr, levels 0 and 1 lazy dask arrays computed from the same cell function (never
stored anywhere). It opens in 3D, renders, recolours and turns under llvmpipe within a
stated host and GPU memory budget (:data:`HOST_BUDGET_MIB`, :data:`GPU_BUDGET_MIB`), and
neither napari nor the view ever computes a block of levels 0 or 1.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from conftest import canvas_pixels, dominant_mask

zarr = pytest.importorskip("zarr")
da = pytest.importorskip("dask.array")

SHAPE0 = (4096, 1024, 1024)
CELL = 32  # level-0 voxels per cell side: 128 x 32 x 32 = 131,072 cells
GRID = tuple(s // CELL for s in SHAPE0)
FIRST, STEP = 70_001, 3  # ids above 65535, not consecutive
CHUNKS = (64, 256, 256)
#: host memory the view may add at its peak (measured: 1.95 GiB; 1.1 GiB once drawn). Level 2
#: is 256 MiB of labels; the view holds its dense index and pyramid while it prepares them,
#: and under llvmpipe its 446 MiB of textures live in host memory too. napari's own layer
#: (1.6 GiB for the same level) is measured apart and not counted.
HOST_BUDGET_MIB = 2560
GPU_BUDGET_MIB = 512  # the view's textures (render.gpu.set_texture_budget)


def cells(level: int, lo: tuple[int, int, int], shape: tuple[int, ...]) -> np.ndarray:
    """The labels of the box at ``lo`` (``shape`` voxels) of level ``level``: level-0 voxel
    ``i * 2**level`` (nearest), in cells of a grid bent by a wave, 2-voxel gaps between
    them (background)."""
    f = 1 << level
    z, y, x = (np.arange(o, o + n, dtype=np.int64)[sl] * f for o, n, sl in zip(lo, shape, _AXES, strict=True))
    zb = z + (6 * np.sin(x / 97.0)).astype(np.int64)  # the wave bends the cells along z
    cz, cy, cx = np.clip(zb // CELL, 0, GRID[0] - 1), y // CELL, x // CELL
    gap = (zb % CELL < 2) | (y % CELL < 2) | (x % CELL < 2)
    ids = FIRST + STEP * ((cz * GRID[1] + cy) * GRID[2] + cx)
    return np.where(gap, 0, ids).astype(np.uint32)


_AXES = (np.s_[:, None, None], np.s_[None, :, None], np.s_[None, None, :])


def lazy_level(level: int, computed: dict) -> da.Array:
    """Level ``level`` as a dask array of :func:`cells`, counting the blocks computed."""
    shape = tuple(s >> level for s in SHAPE0)

    def block(block_info=None):
        computed[level] = computed.get(level, 0) + 1
        info = block_info[None]
        return cells(level, tuple(lo for lo, _ in info["array-location"]), info["chunk-shape"])

    meta = np.empty((0, 0, 0), np.uint32)  # dask would call block() to learn it otherwise
    return da.map_blocks(block, dtype=np.uint32, chunks=da.core.normalize_chunks(CHUNKS, shape), meta=meta)


class PeakRSS:
    """Peak resident memory of this process above its level at start, sampled every 20 ms."""

    def __init__(self) -> None:
        self.start = self.peak = self._rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @staticmethod
    def _rss() -> int:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * 4096

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            self.peak = max(self.peak, self._rss())

    def added_mib(self) -> float:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._rss())
        return (self.peak - self.start) / 2**20


def test_a_volume_larger_than_memory_opens_renders_recolours_and_turns(shown_viewer, tmp_path):
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari._private import resize_window
    from napari_volume_puzzle.render import gpu

    viewer = shown_viewer
    resize_window(viewer, 640, 480)
    shape2 = tuple(s >> 2 for s in SHAPE0)
    stored = zarr.open_array(str(tmp_path / "level2.zarr"), mode="w", shape=shape2, chunks=CHUNKS, dtype=np.uint32)
    for z0 in range(0, shape2[0], CHUNKS[0]):
        stored[z0 : z0 + CHUNKS[0]] = cells(2, (z0, 0, 0), (CHUNKS[0], *shape2[1:]))
    computed: dict[int, int] = {}
    levels = [lazy_level(0, computed), lazy_level(1, computed), da.from_zarr(stored)]
    viewer.dims.ndisplay = 3  # before the layer: napari slices the coarsest level only
    napari_memory = PeakRSS()
    t0 = time.perf_counter()
    layer = viewer.add_labels(levels, multiscale=True, opacity=1.0)
    canvas_pixels(viewer)
    napari_added = napari_memory.added_mib()
    memory = PeakRSS()
    gpu.set_texture_budget(GPU_BUDGET_MIB * 2**20)
    try:
        pv = vp.add_puzzle_volume(viewer, layer)
        img = canvas_pixels(viewer)
        opened = time.perf_counter() - t0
        # recolour: every segment red, then the cells of the lower half of x green
        ids = pv.dense.ids
        rgba = np.tile(np.float32([1, 0, 0, 1]), (ids.size, 1))
        pv.set_colors(ids, rgba)
        red = canvas_pixels(viewer)
        cx = (ids.astype(np.int64) - FIRST) // STEP % GRID[2]
        rgba[cx < GRID[2] // 2] = (0, 1, 0, 1)
        pv.set_colors(ids, rgba)
        mixed = canvas_pixels(viewer)
        viewer.scene.camera.angles = (10.0, 60.0, 120.0)
        turned = canvas_pixels(viewer)
        textures = gpu.volume_textures(pv.dense.index.shape).total_bytes
    finally:
        gpu.set_texture_budget(None)
    added = memory.added_mib()
    print(
        f"\nopened and drawn in {opened:.1f} s; host memory added by napari's layer {napari_added:.0f} MiB, "
        f"by the view {added:.0f} MiB (peak); the view's textures {textures / 2**20:.0f} MiB"
    )

    # drawn from level 2 (the finest whose textures fit), as napari places it, never reduced
    assert pv.fallback_reason is None and pv.layer.data is levels[2] and pv.layer.puzzle_reduction[0] == 1
    np.testing.assert_allclose(pv.layer.scale[-3:], layer.scale[-3:] * 4)
    assert pv.dense.n == int(np.prod(GRID)) and int(pv.dense.ids[-1]) > 2**16
    assert textures <= GPU_BUDGET_MIB * 2**20
    assert computed.get(0, 0) == 0 and computed.get(1, 0) == 0, computed  # never read
    assert added < HOST_BUDGET_MIB, added
    # it renders (a default colour per segment), recolours and turns
    seen = img[..., :3].max(axis=-1) > 40
    assert seen.mean() > 0.05
    assert dominant_mask(red, 0).sum() > 0.9 * (red[..., :3].max(axis=-1) > 40).sum() > 0.05 * seen.size
    green, reds = dominant_mask(mixed, 1).sum(), dominant_mask(mixed, 0).sum()
    assert green > 0.1 * seen.sum() and reds > 0.1 * seen.sum()  # both halves show
    moved = np.abs(turned.astype(int) - mixed.astype(int)).max(axis=-1) > 40
    assert moved.mean() > 0.05 and dominant_mask(turned, 1).sum() + dominant_mask(turned, 0).sum() > 0.05 * seen.size
    pv.remove()
    assert layer.visible and pv.layer not in viewer.layers
