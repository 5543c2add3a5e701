"""Benchmark: binned FFT KDE vs scipy.stats.gaussian_kde, and the Morse-Smale complex.

Prints, for N points on a 128 x 128 grid, the median time of ``kde_grid`` and of
``scipy.stats.gaussian_kde`` evaluated at the same nodes with the same diagonal
bandwidth (scipy only up to 1e5 points, one repeat at 1e5: ~40 s), their ratio and the
largest relative difference where the density exceeds 1e-3 of its maximum. Then the
time of ``morse_smale`` on KDE grids of 128^2, 512^2 (and 2048^2), with
``skimage.segmentation.watershed`` of the negated density from its local maxima as a
reference point for the basin labelling alone.

Usage::

    python benchmarks/bench_density.py [--quick] [--json PATH | --no-json]

Figures go to ``benchmarks/results/bench_density.json`` (see ``benchmarks/_bench.py``).
"""

from __future__ import annotations

import argparse

import numpy as np

from _bench import Results, add_json_arguments, median_time


def sample(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [5.0, 1.0], [1.0, 6.0], [6.0, 6.0], [3.0, 3.0]])
    scales = np.array([0.6, 0.4, 0.8, 0.3, 1.2])
    k = rng.integers(0, len(centres), n)
    return centres[k] + rng.normal(size=(n, 2)) * scales[k, None]


def scipy_on_grid(points: np.ndarray, h: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    from scipy.stats import gaussian_kde

    kde = gaussian_kde(points.T)
    kde._data_covariance = np.diag(h**2)  # kernel covariance diag(h^2), as ours
    kde._data_cho_cov = np.diag(h)
    kde.set_bandwidth(1.0)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    return kde(np.vstack([gx.ravel(), gy.ravel()])).reshape(x.size, y.size)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, few repeats")
    add_json_arguments(parser)
    args = parser.parse_args()

    from napari_volume_puzzle.auto.density import kde_grid
    from napari_volume_puzzle.auto.morse import morse_smale

    sizes = [1_000, 10_000] if args.quick else [1_000, 10_000, 100_000, 1_000_000]
    scipy_max = 1_000 if args.quick else 100_000
    repeats = 3 if args.quick else 7
    grids = [128, 512] if args.quick else [128, 512, 2048]
    res = Results(
        "bench_density",
        {"quick": args.quick, "sizes": sizes, "scipy_max": scipy_max, "repeats": repeats, "morse_grids": grids},
        extra_packages=("scipy", "scikit-image"),
    )

    kde_grid(sample(100), 128)  # compile / load the numba kernel cache
    print("KDE on a 128 x 128 grid, Scott bandwidth (median of repeats)")
    print(f"{'N':>9} {'ours [ms]':>10} {'scipy [s]':>10} {'ratio':>9} {'max rel diff':>13}")
    for n in sizes:
        p = sample(n)
        ours = median_time(lambda: kde_grid(p, 128), repeats)
        t_ours, grid = ours.wall, ours.result
        if n <= scipy_max:
            reps = 1 if n >= 100_000 else max(1, repeats // 2)
            sp = median_time(lambda: scipy_on_grid(p, grid.bandwidth, grid.x, grid.y), reps)
            t_sp, ref = sp.wall, sp.result
            ref = ref / (ref.sum() * np.prod(grid.spacing))  # same normalisation as ours
            mask = ref > 1e-3 * ref.max()
            err = float(np.max(np.abs(grid.values - ref)[mask] / ref[mask]))
            res.add(
                f"kde_grid 128^2, N={n}",
                ours,
                baseline="scipy.stats.gaussian_kde",
                baseline_value=sp,
                max_rel_diff=err,
            )
            print(f"{n:>9} {t_ours * 1e3:>10.2f} {t_sp:>10.3f} {t_sp / t_ours:>8.0f}x {err:>13.2e}")
        else:
            res.add(f"kde_grid 128^2, N={n}", ours)
            print(f"{n:>9} {t_ours * 1e3:>10.2f} {'-':>10} {'-':>9} {'-':>13}")

    print("\nMorse-Smale complex of a KDE grid (10^4 points, persistence 0.05)")
    print(f"{'grid':>7} {'morse [ms]':>11} {'watershed [ms]':>15} {'ratio':>7} {'maxima':>7}")
    from skimage.feature import peak_local_max
    from skimage.segmentation import watershed

    morse_smale(np.random.default_rng(0).random((32, 32)))  # compile / load cache
    p = sample(10_000)
    for g in grids:
        values = kde_grid(p, g).values
        reps = repeats if g <= 512 else 3
        ms = median_time(lambda: morse_smale(values, 0.05), reps)
        t_ms, msc = ms.wall, ms.result

        def basins() -> np.ndarray:
            peaks = peak_local_max(values, min_distance=1, exclude_border=False)
            markers = np.zeros(values.shape, np.int32)
            markers[tuple(peaks.T)] = np.arange(1, len(peaks) + 1)
            return watershed(-values, markers, connectivity=2)

        ws = median_time(basins, reps)
        t_ws = ws.wall
        res.add(
            f"morse_smale {g}^2",
            ms,
            baseline="skimage watershed (basins only)",
            baseline_value=ws,
            maxima=len(msc.maxima),
        )
        print(f"{g:>5}^2 {t_ms * 1e3:>11.1f} {t_ws * 1e3:>15.1f} {t_ws / t_ms:>6.1f}x {len(msc.maxima):>7}")
    res.write(args)


if __name__ == "__main__":
    main()
