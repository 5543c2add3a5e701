"""Benchmark the dense index and the label mixture pyramid (``mixture.py``).

Prints, for a generated volume of about 4K segments (Voronoi cells or spheres on a
jittered grid):

* ``dense_index`` time against ``np.unique(..., return_inverse=True)`` (baseline),
* ``build_mixture_pyramid`` warm build time (numba compiled beforehand), bytes
  per level, and ``mode_downsample`` (baseline) time at factor 2,
* peak extra memory of the build (``ru_maxrss`` delta in a fresh process that
  only loaded the dense index), as a ratio to the dense index volume,
* the fraction of coarse voxels where more than K labels meet, and the mean
  truncated weight, for K = 1..8 on the real data and the generated volumes,
* how many segments survive at each level: mixture slots vs mode downsampling.

Usage::

    python benchmarks/bench_mixture.py            # 512^3, ~4K segments
    python benchmarks/bench_mixture.py --quick    # 128^3, seconds

Figures go to ``benchmarks/results/bench_mixture.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import numba
import numpy as np
from numba import njit, prange

from _bench import Results, Timing, add_json_arguments, median_time
from napari_volume_puzzle.render.mixture import (
    build_mixture_pyramid,
    dense_index,
    mode_downsample,
)

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


# ---------------------------------------------------------------------------
# volume generators (own, fast; independent of synthetic.py)
# ---------------------------------------------------------------------------


@njit(cache=True, parallel=True)
def _jittered_cells(size, grid, centres, radii, label_of, spheres, out):
    cell = size / grid
    for z in prange(size):
        cz = min(int(z / cell), grid - 1)
        for y in range(size):
            cy = min(int(y / cell), grid - 1)
            for x in range(size):
                cx = min(int(x / cell), grid - 1)
                best = 1e30
                best_i = -1
                for dz in range(-1, 2):
                    iz = cz + dz
                    if iz < 0 or iz >= grid:
                        continue
                    for dy in range(-1, 2):
                        iy = cy + dy
                        if iy < 0 or iy >= grid:
                            continue
                        for dx in range(-1, 2):
                            ix = cx + dx
                            if ix < 0 or ix >= grid:
                                continue
                            i = (iz * grid + iy) * grid + ix
                            d = (
                                (z + 0.5 - centres[i, 0]) ** 2
                                + (y + 0.5 - centres[i, 1]) ** 2
                                + (x + 0.5 - centres[i, 2]) ** 2
                            )
                            if spheres:
                                if d < radii[i] * radii[i]:
                                    d = d / (radii[i] * radii[i])
                                else:
                                    continue
                            if d < best:
                                best = d
                                best_i = i
                out[z, y, x] = 0 if best_i < 0 else label_of[best_i]


def make_volume(size: int, grid: int, kind: str, seed: int = 0) -> np.ndarray:
    """``(size,)*3`` uint32 labels: ``grid^3`` Voronoi cells or spheres, sparse ids."""
    rng = np.random.default_rng(seed)
    cell = size / grid
    idx = np.stack(np.meshgrid(*[np.arange(grid)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centres = (idx + 0.5 + rng.uniform(-0.3, 0.3, idx.shape)) * cell
    radii = rng.uniform(0.2, 0.6, len(idx)) * cell
    label_of = ((rng.permutation(len(idx)) + 1) * 104729).astype(np.uint32)
    out = np.empty((size,) * 3, np.uint32)
    _jittered_cells(size, grid, centres, radii, label_of, kind == "spheres", out)
    return out


# ---------------------------------------------------------------------------
# measurements
# ---------------------------------------------------------------------------


def cpu(t: Timing) -> str:
    """The median process CPU time (all threads): on a loaded machine the steadier figure."""
    return f"[cpu {t.cpu:.3f} s]"


def k_stats(name: str, labels: np.ndarray, res: Results, k_used: int, n_levels: int | None = None) -> None:
    """Fraction of coarse voxels with > K labels, mean truncated weight, per level (``k_used`` recorded)."""
    pyr = build_mixture_pyramid(labels, n_levels=n_levels, k=16)
    for lv in pyr.levels:
        occupied = (lv.ids != 0).sum(-1)
        nonempty = occupied > 0
        nvox = max(1, int(nonempty.sum()))
        w = lv.weights.astype(np.int64)
        cells = []
        for k in (1, 2, 3, 4, 6, 8):
            frac_more = float((occupied > k).sum()) / nvox
            lost = float(w[..., k:].sum(-1)[nonempty].mean()) / 255 if nonempty.any() else 0.0
            cells.append(f"K={k}: >K {100 * frac_more:6.2f}% lost {100 * lost:5.2f}%")
            if k == k_used:
                res.add(f"{name} f={lv.factor}: voxels with > {k} labels", 100 * frac_more, "%")
                res.add(f"{name} f={lv.factor}: truncated weight, K={k}", 100 * lost, "%")
        print(f"  {name:24s} f={lv.factor:<3d} {nvox:>9d} vox | " + " | ".join(cells))


def survivors(name: str, labels: np.ndarray, k: int, res: Results) -> None:
    d = dense_index(labels)
    pyr = build_mixture_pyramid(d, k=k)
    parts = []
    for lv in pyr.levels:
        mix = np.unique(lv.ids)
        mode = np.unique(mode_downsample(d.index, lv.factor))
        n_mix, n_mode = int((mix != 0).sum()), int((mode != 0).sum())
        parts.append(f"f={lv.factor}: mix {n_mix} mode {n_mode}")
        res.add(
            f"{name} f={lv.factor}: segments visible (mixture K={k})",
            n_mix,
            "segments",
            baseline="mode downsampling",
            baseline_value=n_mode,
            of=d.n,
        )
    print(f"  {name:24s} of {d.n} segments visible | " + " | ".join(parts))


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key):
                return int(line.split()[1])
    raise KeyError(key)


def _reset_peak() -> bool:
    """Reset the peak-RSS watermark VmHWM to the current RSS (Linux >= 4.0)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _peak_extra(fn) -> tuple[float, object]:
    """Run ``fn`` and return (peak RSS above the RSS before it, in bytes; result)."""
    reset = _reset_peak()
    before = _status_kb("VmRSS:") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    result = fn()
    after = _status_kb("VmHWM:") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(after - before) * 1024, result


def memory_child(size: int, grid: int, kind: str, k: int) -> None:
    """Fresh process: warm everything up on a small volume, then measure peaks."""
    warm = make_volume(64, 4, kind)
    build_mixture_pyramid(dense_index(warm), k=k)
    labels = make_volume(size, grid, kind)
    extra_dense, dense = _peak_extra(partial(dense_index, labels))
    del labels
    extra_pyr, pyr = _peak_extra(lambda: build_mixture_pyramid(dense, k=k))
    print(
        json.dumps(
            {
                "index_bytes": int(dense.index.nbytes),
                "dense_extra": extra_dense,
                "pyramid_extra": extra_pyr,
                "out_bytes": int(pyr.nbytes - dense.index.nbytes),
                "watermark_reset": _reset_peak(),
            }
        )
    )


def peak_memory(size: int, grid: int, kind: str, k: int) -> dict:
    cmd = [sys.executable, __file__, "--memory-child", "--size", str(size), "--grid", str(grid)]
    cmd += ["--kind", kind, "--k", str(k)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="128^3 volume, one repeat")
    p.add_argument("--size", type=int, default=None, help="volume side (default 512, quick 128)")
    p.add_argument("--grid", type=int, default=16, help="cells per axis (grid^3 segments)")
    p.add_argument("--kind", choices=["voronoi", "spheres"], default="voronoi")
    p.add_argument("--k", type=int, default=4)
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--no-unique-baseline", action="store_true", help="skip np.unique at full size")
    p.add_argument("--memory-child", action="store_true", help=argparse.SUPPRESS)
    add_json_arguments(p)
    args = p.parse_args(argv)
    size = args.size or (128 if args.quick else 512)
    if args.memory_child:
        memory_child(size, args.grid, args.kind, args.k)
        return
    repeats = args.repeats or (1 if args.quick else 3)
    res = Results(
        "bench_mixture",
        {"quick": args.quick, "size": size, "grid": args.grid, "kind": args.kind, "k": args.k, "repeats": repeats},
    )

    print(f"# bench_mixture: {size}^3 {args.kind}, {args.grid**3} cells, K={args.k}, repeats={repeats}")
    print(f"# {os.cpu_count()} CPUs, numba threads {numba.get_num_threads()}, load average {os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    make_volume(16, 2, args.kind)  # compile
    labels = make_volume(size, args.grid, args.kind)
    print(f"generate volume: {time.perf_counter() - t0:.2f} s ({labels.nbytes / 2**20:.0f} MiB uint32)")

    # --- dense index -------------------------------------------------------
    dense_index(labels[:4, :4, :4].copy())  # compile / load cache (C-contiguous specialisation)
    t = median_time(lambda: dense_index(labels), repeats)
    t_dense, dense = t.wall, t.result
    print(
        f"dense_index (sparse uint32 ids, hash path): {t_dense:.3f} s {cpu(t)}  ({dense.n} segments, index {dense.index.dtype})"
    )
    if not args.no_unique_baseline:
        tu = median_time(lambda: np.unique(labels, return_inverse=True), 1)
        t_uniq, (u, inv) = tu.wall, tu.result
        assert np.array_equal(u[u != 0].astype(np.uint64), dense.ids)
        print(f"np.unique(return_inverse) baseline: {t_uniq:.3f} s {cpu(tu)}  -> speed-up x{t_uniq / t_dense:.1f}")
        res.add(
            f"dense_index uint32 sparse ids, {size}^3",
            t,
            baseline="np.unique(return_inverse=True)",
            baseline_value=tu,
            segments=dense.n,
        )
        del u, inv, tu
    else:
        res.add(f"dense_index uint32 sparse ids, {size}^3", t, segments=dense.n)
    big = (labels.astype(np.uint64) << np.uint64(30)) | np.uint64(1 << 62)
    big[labels == 0] = 0
    dense_index(big[:4, :4, :4].copy())
    tb = median_time(partial(dense_index, big), 1)
    t_big, dbig = tb.wall, tb.result
    assert np.array_equal(dbig.index, dense.index)
    print(f"dense_index uint64 ids > 2^62 (hash path): {t_big:.3f} s {cpu(tb)} (same index: ok)")
    res.add(f"dense_index uint64 ids > 2^62, {size}^3", tb)
    del big, dbig, tb
    small = (labels // np.uint32(104729)).astype(np.uint16)  # ids 1..n: look-up-table path
    dense_index(small[:4, :4, :4].copy())
    ts = median_time(partial(dense_index, small), repeats)
    t_small, dsmall = ts.wall, ts.result
    assert np.array_equal(dsmall.index, dense.index)
    print(f"dense_index uint16 ids 1..n (table path): {t_small:.3f} s {cpu(ts)} (same index: ok)")
    res.add(f"dense_index uint16 ids 1..n, {size}^3", ts)
    del small, dsmall, ts

    # --- pyramid -------------------------------------------------------------
    build_mixture_pyramid(dense_index(labels[:40, :40, :40]), k=args.k)  # compile / load cache
    tp = median_time(lambda: build_mixture_pyramid(dense, k=args.k), repeats)
    t_pyr, pyr = tp.wall, tp.result
    print(f"build_mixture_pyramid (warm, {pyr.n_levels} levels): {t_pyr:.3f} s {cpu(tp)}")
    print(f"  level 0: {dense.index.shape} {dense.index.nbytes / 2**20:.1f} MiB")
    for i, lv in enumerate(pyr.levels, start=1):
        print(f"  level {i}: {lv.shape} x{lv.ids.shape[-1]} {lv.nbytes / 2**20:.2f} MiB")
    out_bytes = pyr.nbytes - dense.index.nbytes
    print(f"  coarse levels total: {out_bytes / 2**20:.1f} MiB = {out_bytes / dense.index.nbytes:.2f} x level 0")
    tm = median_time(lambda: mode_downsample(dense.index, 2), repeats)
    print(f"mode_downsample factor 2 (baseline): {tm.wall:.3f} s {cpu(tm)}")
    tma = median_time(lambda: [mode_downsample(dense.index, lv.factor) for lv in pyr.levels], repeats)
    t_mode_all = tma.wall
    print(
        f"mode_downsample all levels (baseline): {t_mode_all:.3f} s {cpu(tma)}  -> pyramid / mode = {t_pyr / t_mode_all:.2f}"
    )
    res.add(
        f"build_mixture_pyramid K={args.k}, {pyr.n_levels} levels (warm)",
        tp,
        baseline="mode_downsample, all levels",
        baseline_value=tma,
        coarse_levels_over_level0=out_bytes / dense.index.nbytes,
    )
    res.add("mode_downsample factor 2", tm)

    mem = peak_memory(size, args.grid, args.kind, args.k)
    ib = mem["index_bytes"]
    print(
        f"peak extra memory (fresh process, VmHWM reset={mem['watermark_reset']}): "
        f"dense_index {mem['dense_extra'] / 2**20:.1f} MiB = {mem['dense_extra'] / ib:.2f} x level 0; "
        f"build_mixture_pyramid {mem['pyramid_extra'] / 2**20:.1f} MiB = {mem['pyramid_extra'] / ib:.2f} x level 0 "
        f"(its output {mem['out_bytes'] / 2**20:.1f} MiB; target <= 2.00)"
    )
    res.add(
        "dense_index peak extra memory", mem["dense_extra"] / ib, "x level 0", watermark_reset=mem["watermark_reset"]
    )
    res.add(
        "build_mixture_pyramid peak extra memory",
        mem["pyramid_extra"] / ib,
        "x level 0",
        baseline="target",
        baseline_value=2.0,
        watermark_reset=mem["watermark_reset"],
    )

    # --- K statistics --------------------------------------------------------
    print("fraction of non-empty coarse voxels with > K labels, and mean truncated weight:")
    for name in ("plantseg_1135_mini", "gala_fibsem_train"):
        path = DATA / f"{name}.npz"
        if path.exists():
            k_stats(name, np.load(path)["labels"], res, args.k)
    k_size = 128 if args.quick else 256
    for kind in ("spheres", "voronoi"):
        k_stats(f"{kind} {k_size}^3 g{args.grid}", make_volume(k_size, args.grid, kind, seed=1), res, args.k)
    print(f"segments still visible per level, mixture (K={args.k}) vs mode downsampling:")
    for name in ("plantseg_1135_mini", "gala_fibsem_train"):
        path = DATA / f"{name}.npz"
        if path.exists():
            survivors(name, np.load(path)["labels"], args.k, res)
    survivors(f"spheres {k_size}^3 g{args.grid}", make_volume(k_size, args.grid, "spheres", seed=1), args.k, res)
    print(f"max RSS of this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10:.0f} MiB")
    res.write(args)


if __name__ == "__main__":
    main()
