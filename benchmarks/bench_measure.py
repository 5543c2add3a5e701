"""Benchmark: ``measure_segments`` against ``skimage.measure.regionprops_table``.

A volume of jittered balls on a regular grid (default 512^3 with 16^3 = 4096 balls) and a
uint16 intensity image. Prints the numba compile time (first call) separately from warm
timings (median of repeats), the regionprops time for the attributes both compute, the
speed-up ratio, peak resident memory and a numeric agreement check.

Usage::

    python benchmarks/bench_measure.py            # 512^3, ~4K segments
    python benchmarks/bench_measure.py --quick    # 128^3, 512 segments

Figures go to ``benchmarks/results/bench_measure.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc

import numpy as np

from _bench import Results, add_json_arguments, median_time

REGIONPROPS = (
    "label",
    "area",
    "centroid",
    "bbox",
    "axis_major_length",
    "axis_minor_length",
    "inertia_tensor_eigvals",
    "intensity_mean",
    "intensity_min",
    "intensity_max",
)


def make_balls(size: int, cell: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Balls on a grid of ``(size // cell)^3`` cells, jittered centre and radius."""
    rng = np.random.default_rng(seed)
    g = size // cell
    n = g**3
    centres = (np.indices((g, g, g)).reshape(3, -1).T + 0.5) * cell
    centres = centres + rng.uniform(-0.1, 0.1, size=(n, 3)) * cell
    radii = rng.uniform(0.25, 0.42, size=n) * cell
    ids = rng.permutation(np.arange(1, n + 1, dtype=np.uint32) * 7)  # non-consecutive
    means = rng.uniform(500, 3000, size=n)
    labels = np.zeros((size, size, size), np.uint32)
    image = np.empty((size, size, size), np.uint16)
    y, x = np.ogrid[:size, :size]
    cy, cx = (y // cell).astype(np.int64), (x // cell).astype(np.int64)
    for z in range(size):
        cz = z // cell
        k = (cz * g + cy) * g + cx  # (size, size) cell index
        c = centres[k]
        d2 = (z - c[..., 0]) ** 2 + (y - c[..., 1]) ** 2 + (x - c[..., 2]) ** 2
        inside = d2 <= radii[k] ** 2
        labels[z] = np.where(inside, ids[k], 0)
        noise = rng.normal(0.0, 100.0, size=(size, size))
        image[z] = np.clip(np.where(inside, means[k], 200.0) + noise, 0, 65535).astype(np.uint16)
    return labels, image


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (MiB, Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small fast run (128^3)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip-regionprops", action="store_true")
    add_json_arguments(parser)
    args = parser.parse_args()
    size, cell = (128, 16) if args.quick else (512, 32)
    res = Results(
        "bench_measure",
        {"quick": args.quick, "size": size, "cell": cell, "repeats": args.repeats},
        extra_packages=("scikit-image",),
    )

    t0 = time.perf_counter()
    labels, image = make_balls(size, cell)
    n_seg = len(np.unique(labels)) - 1
    print(
        f"volume {labels.shape} {labels.dtype}, {n_seg} segments, image {image.dtype} "
        f"(generated in {time.perf_counter() - t0:.1f} s)"
    )
    rss0 = peak_rss_mib()

    t0 = time.perf_counter()
    from napari_volume_puzzle.data.measure import measure_segments

    # first call on a tiny volume of the same dtypes: numba compile (or cache load)
    tiny = labels[:cell, :cell, :cell].copy()
    measure_segments(tiny, image[:cell, :cell, :cell].copy())
    t_first = time.perf_counter() - t0
    res.add("import + first call (numba compile or cache load)", t_first)
    print(f"import + first call (numba compile or cache load): {t_first:.2f} s")

    from napari_volume_puzzle.data.measure import _available_cpus

    n_cpu = _available_cpus()
    timings = {}
    for n_threads in sorted({1, n_cpu}):
        tm = median_time(lambda n=n_threads: measure_segments(labels, image, n_threads=n), args.repeats)
        timings[n_threads] = tm
        table = tm.result
        print(
            f"measure_segments, {n_threads} thread(s) (with image, all {table.shape[1]} columns incl. "
            f"surface area): median {tm.wall:.3f} s wall, {tm.cpu:.3f} s CPU, of {args.repeats} "
            f"({', '.join(f'{t:.3f}' for t in tm.walls)})"
        )
    results = {k: tm.wall for k, tm in timings.items()}
    cpu_1 = timings[1].cpu
    t_ours = results[n_cpu]
    tracemalloc.start()
    measure_segments(labels, image, n_threads=n_cpu)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(
        f"measure_segments peak traced allocation (tracemalloc, numpy buffers included): {peak / 2**20:.1f} MiB "
        f"(labels {labels.nbytes / 2**20:.0f} MiB, image {image.nbytes / 2**20:.0f} MiB)"
    )
    print(f"peak RSS: {peak_rss_mib():.0f} MiB (after data generation {rss0:.0f} MiB)")
    res.add("measure_segments peak traced allocation", peak / 2**20, "MiB", labels_mib=labels.nbytes / 2**20)
    res.add("peak RSS", peak_rss_mib(), "MiB")

    if args.skip_regionprops:
        for n_threads, tm in timings.items():
            res.add(f"measure_segments {n_seg} segments, {n_threads} thread(s)", tm)
        res.write(args)
        return
    from skimage.measure import regionprops_table

    rp = median_time(lambda: regionprops_table(labels, intensity_image=image, properties=REGIONPROPS), 1)
    ref, t_ref, c_ref = rp.result, rp.wall, rp.cpu
    for n_threads, tm in timings.items():
        res.add(
            f"measure_segments {n_seg} segments, {n_threads} thread(s)",
            tm,
            baseline="skimage regionprops_table (once)",
            baseline_value=rp,
        )
    res.add(
        "measure_segments CPU seconds, 1 thread",
        cpu_1,
        baseline="skimage regionprops_table CPU seconds",
        baseline_value=c_ref,
    )
    print(f"skimage regionprops_table ({', '.join(REGIONPROPS)}): {t_ref:.2f} s wall, {c_ref:.2f} s CPU (once)")
    print(
        f"speed-up (wall): {t_ref / t_ours:.1f}x with {n_cpu} thread(s), {t_ref / results[1]:.1f}x with 1 thread; "
        f"(CPU, 1 thread): {c_ref / cpu_1:.1f}x  (compared attributes: count/area, centroid, bbox, "
        "major axis length, covariance eigenvalues, intensity mean/min/max; "
        "ours additionally: surface area, sphericity, orientation, intensity std)"
    )

    # agreement (same order: both sorted by label)
    assert np.array_equal(ref["label"], table["label"].to_numpy())
    ok = np.array_equal(ref["area"], table["voxel_count"].to_numpy())
    for ax, name in enumerate("zyx"):
        ok &= np.allclose(ref[f"centroid-{ax}"], table[f"centroid_{name}"], rtol=1e-9, atol=1e-9)
    ok &= np.allclose(ref["intensity_mean"], table["intensity_mean"], rtol=1e-9)
    # skimage: voxel centres; ours adds s^2/12 per axis: major^2 = length^2 - 5/3
    ok &= np.allclose(ref["axis_major_length"], np.sqrt(table["length"] ** 2 - 5.0 / 3.0), rtol=1e-6)
    print(f"agreement with regionprops: {'OK' if ok else 'MISMATCH'}")
    res.params["agreement_with_regionprops"] = bool(ok)
    res.write(args)


if __name__ == "__main__":
    main()
