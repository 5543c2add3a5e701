"""Benchmark: measuring a label volume larger than a comfortable share of memory, from zarr.

A 1024^3 uint32 zarr volume (4 GiB of labels, chunks of 256^3) of dense irregular cells:
a jittered grid of about 1e5 cells bent by smooth waves, one-voxel gaps between them, ids
scattered over 70,001 .. 4.1e9 (above 65535 and 2^24). Cells cross the chunk borders.

It is measured three ways, each in a process of its own so that each peak is its own:

``memory``
    the baseline: the zarr array read whole into NumPy, then ``measure_segments`` on it;
``threads``
    ``measure_segments`` on ``dask.array.from_zarr(...)``, dask's default threaded
    scheduler in one process (block by block, never read whole);
``cluster``
    the same call inside a ``dask.distributed`` ``LocalCluster`` of 2 worker processes
    (1 thread each): the client process only builds the graph and receives the merged
    moments.

Printed: wall time, the client process's peak resident memory (sampled every 0.05 s), for
the cluster the peak resident memory of each worker process (sampled every 0.2 s), and the
ratio against in-memory measuring. The three tables are checked equal (every column, exact
ids). The volume is written once into the cache folder (``$NAPARI_VOLUME_PUZZLE_DATA``, else
``~/.cache/napari-volume-puzzle``, about 0.1 GB compressed) and reused.

``view`` (part ``view``): the puzzle view's level 0 of the same zarr volume, reduced as
llvmpipe needs (1 GiB per texture: 2x for 1024^3), read whole then reduced (the baseline)
against :func:`~napari_volume_puzzle.render.mixture.dense_level0` slab by slab; time and
peak memory, the two dense indices checked equal.

``cache`` (part ``cache``): the puzzle view's whole preparation of the same zarr volume
(``prepare_puzzle_volume``, reduced 2x) in a first process with an empty view cache
(built, then stored: :mod:`napari_volume_puzzle.render.cache`) against a second process
that loads it; time, peak memory, the bytes stored, the two views checked equal.

``million`` (part ``million``): a 512^3 volume of about 1.1e6 cells (5 voxels a side)
end to end in memory: ``measure_segments``, the automatic transfer function with PCA (goal
2 s) and UMAP fitted on its default subsample (goal 60 s), a recolour (the result's
colours and the view's colour table on the CPU; then ``set_colors`` and a frame of our
visual, 800 x 800, which needs a GL context: run it under ``scripts/with-display.sh``).

Usage::

    python benchmarks/bench_scale.py            # 1024^3 (4 GiB of labels); 512^3, 1.1e6 cells
    python benchmarks/bench_scale.py --quick    # 384^3 (216 MiB); 256^3, 1.3e5 cells

Figures go to ``benchmarks/results/bench_scale.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from _bench import Results, add_json_arguments

CHUNK = 256
CELL = 22  # voxels per cell side: 1024^3 -> 47^3 = 103,823 cells
ID_STEP, ID_FIRST = 40_000, 70_001  # ids up to ~4.15e9: above 65535 and 2^24, inside uint32


def cache_dir() -> Path:
    return Path(os.environ.get("NAPARI_VOLUME_PUZZLE_DATA", Path.home() / ".cache" / "napari-volume-puzzle"))


def cells_block(
    lo: tuple[int, int, int], shape: tuple[int, int, int], size: int, cell_side: int = CELL, seed: int = 0
) -> np.ndarray:
    """The labels of the box at ``lo`` of ``shape`` in the ``size``^3 volume (vectorised, per box).

    The cell of a voxel is its grid cell after each coordinate is shifted by two smooth
    waves of the other two (amplitude 5 voxels, periods 90-150 voxels), so cells are bent
    polyhedra of varying size; voxels within one voxel of a bent cell face are background.
    """
    rng = np.random.default_rng(seed)
    g = -(-size // cell_side)
    step = min(ID_STEP, (2**32 - 1 - ID_FIRST) // g**3)
    ids = (rng.permutation(g**3).astype(np.uint64) * step + ID_FIRST).astype(np.uint32)
    periods = rng.uniform(90.0, 150.0, size=(3, 2))
    phases = rng.uniform(0.0, 2 * np.pi, size=(3, 2))
    z, y, x = (np.arange(o, o + n, dtype=np.float32) for o, n in zip(lo, shape))
    zz, yy, xx = z[:, None, None], y[None, :, None], x[None, None, :]

    def bent(c, a, b, k):  # coordinate c shifted by waves of the other two
        return (
            c
            + 5.0 * np.sin(a * (2 * np.pi / periods[k, 0]) + phases[k, 0])
            + 5.0 * np.sin(b * (2 * np.pi / periods[k, 1]) + phases[k, 1])
        )

    cell = np.zeros(shape, np.int64)
    gap = np.zeros(shape, bool)
    for k, (c, a, b) in enumerate(((zz, yy, xx), (yy, zz, xx), (xx, zz, yy))):
        w = bent(c, a, b, k) / cell_side
        i = np.clip(np.floor(w), 0, g - 1).astype(np.int64)
        f = (w - np.floor(w)) * cell_side
        gap |= f < 1.0
        cell = cell * g + i
    out = ids[cell]
    out[gap] = 0
    return out


def build_volume(path: Path, size: int) -> None:
    """Write the volume into the zarr folder ``path`` chunk by chunk (atomic: a temporary
    folder beside it, renamed when complete)."""
    import zarr

    tmp = Path(tempfile.mkdtemp(prefix=path.name + ".", dir=path.parent))
    try:
        arr = zarr.open_array(str(tmp / "labels"), mode="w", shape=(size,) * 3, chunks=(CHUNK,) * 3, dtype=np.uint32)
        for z0 in range(0, size, CHUNK):
            for y0 in range(0, size, CHUNK):
                for x0 in range(0, size, CHUNK):
                    lo = (z0, y0, x0)
                    shape = tuple(min(CHUNK, size - o) for o in lo)
                    arr[z0 : z0 + shape[0], y0 : y0 + shape[1], x0 : x0 + shape[2]] = cells_block(lo, shape, size)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def volume_path(size: int) -> Path:
    path = cache_dir() / f"bench_scale_cells_{size}.zarr"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        build_volume(path, size)
        print(f"wrote {path} in {time.perf_counter() - t0:.0f} s", flush=True)
    return path / "labels"


class _Sampler:
    """Calls ``self.sample()`` every ``every`` seconds in a thread while in the block, and once at the end."""

    def __init__(self, every: float) -> None:
        self.every = every
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def sample(self) -> None:
        raise NotImplementedError

    def _run(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.every)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()


def _rss_mib() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


class _OwnPeak(_Sampler):
    """This process's resident memory: ``before`` the block and its ``peak`` (MiB), every 0.05 s."""

    def __init__(self, every: float = 0.05) -> None:
        super().__init__(every)
        self.before = self.peak = _rss_mib()

    def sample(self) -> None:
        self.peak = max(self.peak, _rss_mib())


class _WorkerPeaks(_Sampler):
    """Each worker process's peak resident memory (MiB, by worker address), every 0.2 s."""

    def __init__(self, client, every: float = 0.2) -> None:
        super().__init__(every)
        self.client = client
        self.peaks: dict[str, float] = {}

    def sample(self) -> None:
        for w, rss in self.client.run(_rss_mib).items():
            self.peaks[w] = max(self.peaks.get(w, 0.0), rss)


def run_mode(mode: str, path: str, out: str) -> None:
    """One measurement in this process; writes its figures (JSON) and table (pickle) to ``out``.

    Memory: this process's resident memory sampled during the timed work (``peak``), its
    level just before (``before``: Python, numpy, numba and dask loaded), and, for the
    cluster, each worker's peak.
    """
    import dask.array as da
    import zarr

    from napari_volume_puzzle.data.measure import measure_segments

    measure_segments(np.arange(64, dtype=np.uint32).reshape(4, 4, 4))  # numba compiled / cache loaded
    fig: dict[str, float | list[float]] = {}
    if mode == "memory":
        with _OwnPeak() as own:
            t0 = time.perf_counter()
            labels = zarr.open_array(path, mode="r")[...]
            fig["read_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            df = measure_segments(labels)
            fig["measure_s"] = time.perf_counter() - t0
    elif mode == "threads":
        with _OwnPeak() as own:
            t0 = time.perf_counter()
            df = measure_segments(da.from_zarr(path))
            fig["measure_s"] = time.perf_counter() - t0
    else:
        from distributed import Client, LocalCluster

        with (
            LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None, processes=True) as cluster,
            Client(cluster) as client,
        ):
            client.run(measure_segments, np.arange(64, dtype=np.uint32).reshape(4, 4, 4))  # compiled there too
            with _WorkerPeaks(client) as peaks, _OwnPeak() as own:
                t0 = time.perf_counter()
                df = measure_segments(da.from_zarr(path))
                fig["measure_s"] = time.perf_counter() - t0
            fig["worker_peak_rss_mib"] = sorted(peaks.peaks.values())
            fig["worker_before_rss_mib"] = sorted(client.run(_rss_mib).values())
    fig["before_rss_mib"], fig["peak_rss_mib"] = own.before, own.peak
    fig["segments"] = float(len(df))
    df.to_pickle(out + ".pkl")
    Path(out + ".json").write_text(json.dumps(fig))


def _own_timed(fn):
    """``fn()`` timed in this process: ``(result, {wall_s, before_rss_mib, peak_rss_mib})``."""
    with _OwnPeak() as own:
        t0 = time.perf_counter()
        result = fn()
        wall = time.perf_counter() - t0
    return result, {"wall_s": wall, "before_rss_mib": own.before, "peak_rss_mib": own.peak}


def _fresh_run(mode: str, path: Path, tmp: str, *extra: str) -> tuple[dict, str]:
    """Run ``--mode mode`` of this script on ``path`` in a fresh process: its figures, and
    the ``out`` prefix of its files."""
    out = str(Path(tmp) / mode)
    cmd = [sys.executable, __file__, "--mode", mode, "--path", str(path), "--out", out, *extra]
    subprocess.run(cmd, check=True)
    return json.loads(Path(out + ".json").read_text()), out


def run_view(mode: str, path: str, out: str, factor: int) -> None:
    """The puzzle view's level 0 of the zarr volume reduced ``factor`` times, in this process:
    ``whole`` (the former way: read whole, ``mode_downsample``, ``dense_index``) or ``slabs``
    (``dense_level0`` on the zarr array). Writes time, peak RSS and a digest of the result."""
    import hashlib

    import zarr

    from napari_volume_puzzle.render.mixture import dense_index, dense_level0, mode_downsample

    dense_level0(np.arange(64, dtype=np.uint32).reshape(4, 4, 4), 2)  # numba compiled / cache loaded
    z = zarr.open_array(path, mode="r")
    if mode == "whole":
        d, fig = _own_timed(lambda: dense_index(mode_downsample(z[...], factor)))
    else:
        d, fig = _own_timed(lambda: dense_level0(z, factor))
    fig.update(segments=d.n, digest=hashlib.sha1(d.index.tobytes() + d.ids.tobytes()).hexdigest())
    Path(out + ".json").write_text(json.dumps(fig))


def run_cache(path: str, out: str, factor: int, cache: str) -> None:
    """The puzzle view's preparation (``prepare_puzzle_volume``: level 0 reduced ``factor``
    times, mixture pyramid, geometry) of the zarr volume in this process, with the view
    cache at ``cache``: built then stored when it is empty (mode ``cache-cold``), loaded
    when a run before stored it (``cache-warm``). Writes time, peak RSS and a digest of
    the view."""
    import hashlib

    import zarr

    os.environ["NAPARI_VOLUME_PUZZLE_CACHE"] = cache
    from napari_volume_puzzle._napari.puzzle_layer import prepare_puzzle_volume
    from napari_volume_puzzle.render.mixture import dense_level0

    dense_level0(np.arange(64, dtype=np.uint32).reshape(4, 4, 4), 2)  # numba compiled / cache loaded
    z = zarr.open_array(path, mode="r")
    view, fig = _own_timed(lambda: prepare_puzzle_volume(z, reduction=(factor, "bench")))
    h = hashlib.sha1(view.dense.index.tobytes() + view.dense.ids.tobytes())
    for level in view.pyramid.levels:
        h.update(level.ids.tobytes() + level.weights.tobytes())
    stored = sum(f.stat().st_size for f in Path(cache).rglob("*") if f.is_file())
    fig.update(digest=h.hexdigest(), stored_mib=stored / 2**20)
    Path(out + ".json").write_text(json.dumps(fig))


def cache_section(res: Results, size: int) -> None:
    """The view's preparation of the zarr volume in a first session (built, then stored in
    the view cache) against a second one (loaded from it), each in a fresh process."""
    path = volume_path(size)
    factor = 2  # as in view_section: what llvmpipe's 1 GiB texture limit needs at 1024^3
    with tempfile.TemporaryDirectory() as tmp:
        extra = ("--factor", str(factor), "--cache", str(Path(tmp) / "views"))
        figs = {mode: _fresh_run(f"cache-{mode}", path, tmp, *extra)[0] for mode in ("cold", "warm")}
    assert figs["cold"]["digest"] == figs["warm"]["digest"], "the cached view differs from the built one"
    c, w = figs["cold"], figs["warm"]
    tag = f"view cache, zarr {size}^3 reduced {factor}x"
    print(f"\n{tag}: the loaded view equals the built one; {w['stored_mib']:.0f} MiB stored")
    res.add(f"{tag}: first session (read, index, pyramid, geometry; stored)", c["wall_s"], "s")
    res.add(f"{tag}: next session (loaded)", w["wall_s"], "s", baseline="first session", baseline_value=c["wall_s"])
    res.add(f"{tag}: first session, peak RSS", c["peak_rss_mib"], "MiB", note=f"{c['before_rss_mib']:.0f} MiB before")
    res.add(f"{tag}: next session, peak RSS", w["peak_rss_mib"], "MiB", note=f"{w['before_rss_mib']:.0f} MiB before")
    res.add(f"{tag}: stored on disk", w["stored_mib"], "MiB")


def view_section(res: Results, size: int) -> None:
    """The view's reduced level 0 of the zarr volume: read whole (baseline) against slab by slab."""
    from napari_volume_puzzle.render import gpu

    path = volume_path(size)
    llvmpipe = gpu.GLLimits("llvmpipe", 2048, 2**30)  # Mesa's software driver: 1 GiB per texture
    factor, why = gpu.reduction_factor((size,) * 3, llvmpipe)
    factor = max(factor, 2)
    with tempfile.TemporaryDirectory() as tmp:
        figs = {mode: _fresh_run(f"view-{mode}", path, tmp, "--factor", str(factor))[0] for mode in ("whole", "slabs")}
    assert figs["whole"]["digest"] == figs["slabs"]["digest"], "the two level-0 indices differ"
    w, sl = figs["whole"], figs["slabs"]
    tag = f"view of zarr {size}^3, level 0 reduced {factor}x"
    print(f"\n{tag} ({why or 'forced'}): {int(w['segments'])} segments; the two dense indices are equal")
    res.add(f"{tag}: read whole + mode_downsample + dense_index (baseline)", w["wall_s"], "s")
    res.add(f"{tag}: dense_level0 slab by slab", sl["wall_s"], "s", baseline="read whole", baseline_value=w["wall_s"])
    res.add(f"{tag}: read whole, peak RSS", w["peak_rss_mib"], "MiB", note=f"{w['before_rss_mib']:.0f} MiB before")
    res.add(
        f"{tag}: slab by slab, peak RSS",
        sl["peak_rss_mib"],
        "MiB",
        baseline="read whole peak RSS",
        baseline_value=w["peak_rss_mib"],
        note=f"{sl['before_rss_mib']:.0f} MiB before",
    )


def million(res: Results, size: int, cell_side: int, repeats: int) -> None:
    """A million segments end to end: measure, the automatic TF with PCA and with UMAP
    (fitted on its default subsample), a recolour to the shown colours (CPU: the result's
    colours and the view's colour table; GL: ``set_colors`` and a frame of our visual)."""
    import napari_volume_puzzle as vp
    from _bench import median_time
    from bench_render import Ours
    from napari_volume_puzzle.render.mixture import color_table, dense_index

    labels = np.empty((size,) * 3, np.uint32)
    for z0 in range(0, size, CHUNK):
        for y0 in range(0, size, CHUNK):
            for x0 in range(0, size, CHUNK):
                lo = (z0, y0, x0)
                shape = tuple(min(CHUNK, size - o) for o in lo)
                sl = tuple(slice(o, o + n) for o, n in zip(lo, shape))
                labels[sl] = cells_block(lo, shape, size, cell_side)
    vp.measure_segments(labels[:16, :16, :16])  # compiled / cache loaded
    t = median_time(lambda: vp.measure_segments(labels), 1)
    table = t.result
    n = len(table)
    print(f"\n== a million segments end to end: {size}^3, {n} segments ==", flush=True)
    res.add(f"million: measure_segments {size}^3, {n} segments", t)
    vp.auto_transfer_function(table.iloc[:2000], method="pca")  # compiled / cache loaded
    t_pca = median_time(lambda: vp.auto_transfer_function(table, method="pca"), repeats)
    res.add(f"million: auto_transfer_function pca, {n} segments", t_pca, baseline="goal", baseline_value=2.0)
    t_umap = median_time(lambda: vp.auto_transfer_function(table, method="umap"), 1)
    res.add(
        f"million: auto_transfer_function umap (fit on a subsample), {n} segments",
        t_umap,
        baseline="goal",
        baseline_value=60.0,
    )
    result = t_pca.result
    dense = dense_index(labels)
    # each edit gives a peak another opacity (the others keep theirs): new colours for its segments
    edits = itertools.cycle(
        [result.transfer.with_peak(k, opacity=o) for o in (0.05, 0.5, 1.0) for k in range(result.n_peaks)]
    )

    def recolour_cpu():
        r = result.recolor(next(edits))
        return color_table(dense.ids, r.segment_ids, r.rgba)

    t_cpu = median_time(recolour_cpu, repeats)
    res.add(f"million: recolour to the view's colour table (CPU), {result.n_peaks} peaks", t_cpu)
    ours = Ours((800, 800))
    ours.show(dense.index, color_table(dense.ids, result.segment_ids, result.rgba))
    t_set = median_time(lambda: ours.vis.set_colors(recolour_cpu()), repeats)
    res.add("million: recolour, CPU + set_colors (uploads queued)", t_set)
    t_all = median_time(lambda: (ours.vis.set_colors(recolour_cpu()), ours.render()), repeats)
    t_frame = median_time(ours.render, repeats)
    res.add("million: recolour, CPU + set_colors + frame (800 x 800)", t_all, note=f"frame alone {t_frame.wall:.3f} s")
    res.add("million: frame alone (800 x 800)", t_frame)


def zarr_section(res: Results, size: int) -> None:
    """The zarr volume measured in memory (baseline), on dask threads and on a LocalCluster."""
    import pandas as pd

    path = volume_path(size)
    gib = size**3 * 4 / 2**30
    figs, tables = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("memory", "threads", "cluster"):
            figs[mode], out = _fresh_run(mode, path, tmp)
            tables[mode] = pd.read_pickle(out + ".pkl")
    ref = tables["memory"]
    for mode in ("threads", "cluster"):
        pd.testing.assert_frame_equal(tables[mode], ref, check_exact=False, rtol=1e-9)
    n = int(ref.shape[0])
    mem = figs["memory"]
    print(f"{size}^3 uint32 ({gib:.2f} GiB of labels), {n} segments; the three tables are equal")
    tag = f"zarr {size}^3 ({gib:.2g} GiB)"
    res.add(f"{tag}: segments", n, "")
    base = mem["read_s"] + mem["measure_s"]
    res.add(
        f"{tag}: in memory, read whole + measure_segments (baseline)",
        base,
        "s",
        note=f"read {mem['read_s']:.1f} s, measure {mem['measure_s']:.1f} s",
    )
    res.add(f"{tag}: in memory, peak RSS", mem["peak_rss_mib"], "MiB", note=f"{mem['before_rss_mib']:.0f} MiB before")
    for mode, label in (("threads", "dask threads, one process"), ("cluster", "LocalCluster, 2 workers x 1 thread")):
        f = figs[mode]
        res.add(
            f"{tag}: {label}, measure_segments(from_zarr)",
            f["measure_s"],
            "s",
            baseline="in memory",
            baseline_value=base,
        )
        res.add(
            f"{tag}: {label}, client peak RSS",
            f["peak_rss_mib"],
            "MiB",
            baseline="in memory peak RSS",
            baseline_value=mem["peak_rss_mib"],
            note=f"{f['before_rss_mib']:.0f} MiB before",
        )
    c = figs["cluster"]
    for k, (peak, before) in enumerate(zip(c["worker_peak_rss_mib"], c["worker_before_rss_mib"])):
        res.add(f"{tag}: LocalCluster worker {k}, peak RSS", peak, "MiB", note=f"{before:.0f} MiB idle after the run")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="384^3 zarr, 256^3 with 1e5 segments")
    parser.add_argument("--part", choices=("all", "zarr", "view", "cache", "million"), default="all")
    parser.add_argument("--repeats", type=int, default=3)
    modes = ("memory", "threads", "cluster", "view-whole", "view-slabs", "cache-cold", "cache-warm")
    parser.add_argument("--mode", choices=modes, help=argparse.SUPPRESS)
    parser.add_argument("--factor", type=int, default=2, help=argparse.SUPPRESS)
    parser.add_argument("--path", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    parser.add_argument("--cache", help=argparse.SUPPRESS)
    add_json_arguments(parser)
    args = parser.parse_args()
    if args.mode and args.mode.startswith("cache-"):
        run_cache(args.path, args.out, args.factor, args.cache)
        return
    if args.mode and args.mode.startswith("view-"):
        run_view(args.mode.removeprefix("view-"), args.path, args.out, args.factor)
        return
    if args.mode:
        run_mode(args.mode, args.path, args.out)
        return
    zarr_size = 384 if args.quick else 1024
    million_size, million_cell = (256, 5) if args.quick else (512, 5)
    res = Results(
        "bench_scale",
        {
            "quick": args.quick,
            "part": args.part,
            "zarr_shape": [zarr_size] * 3,
            "chunks": [CHUNK] * 3,
            "million_shape": [million_size] * 3,
            "million_cell": million_cell,
            "repeats": args.repeats,
        },
    )
    if args.part in ("all", "zarr"):
        zarr_section(res, zarr_size)
    if args.part in ("all", "view"):
        view_section(res, zarr_size)
    if args.part in ("all", "cache"):
        cache_section(res, zarr_size)
    if args.part in ("all", "million"):
        million(res, million_size, million_cell, args.repeats)
    for f in res.figures:
        ratio = f" (ratio {f['ratio']:.2f})" if f.get("ratio") else ""
        note = f"  [{f['note']}]" if f.get("note") else ""
        print(f"{f['name']}: {f['value']:.4g} {f['unit']}{ratio}{note}")
    res.write(args)


if __name__ == "__main__":
    main()
