"""Does the automatic transfer function solve the synthetic puzzle?

For each projection method, with default settings, prints the best-peak F1 of the
hidden word against the ground truth, next to the best F1 that any single-attribute
threshold (either direction) or interval reaches, and the time of each run.

    python benchmarks/bench_puzzle.py            # 16^3 spheres, 4 / 6 / 10 attributes
    python benchmarks/bench_puzzle.py --quick    # 12^3 spheres, 6 attributes, PCA + UMAP

Figures go to ``benchmarks/results/bench_puzzle.json`` (``--json PATH``, ``--no-json``): the
F1 of each method with the best single-attribute F1 as its baseline, and each run's time.
"""

from __future__ import annotations

import argparse

import numpy as np

import napari_volume_puzzle as vp
from _bench import Results, add_json_arguments, median_time
from napari_volume_puzzle.data.synthetic import best_peak_f1


def best_single_attribute_f1(values: np.ndarray, truth: np.ndarray) -> float:
    """Best F1 of ``a <= x <= b`` (and of one-sided thresholds) for one attribute."""
    order = np.argsort(values, kind="stable")
    pos = (truth[order] > 0).astype(np.int64)
    n_pos = pos.sum()
    c = np.concatenate([[0], np.cumsum(pos)])
    n = len(values)
    best = 0.0
    # all intervals [i, j) in sorted order: F1 = 2 TP / (|I| + P), rows of i at a time
    for i in range(0, n, 256):
        ii = np.arange(i, min(i + 256, n))[:, None]
        jj = np.arange(n + 1)[None, :]
        tp = c[jj] - c[ii]
        size = jj - ii
        f1 = np.where(size > 0, 2 * tp / np.maximum(size + n_pos, 1), 0.0)
        best = max(best, float(f1.max()))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    add_json_arguments(ap)
    args = ap.parse_args()
    grid, shape = (12, 96) if args.quick else (16, 256)
    attrs = (6,) if args.quick else (4, 6, 10)
    methods = ("pca", "umap") if args.quick else ("pca", "umap", "tsne")
    out = Results(
        "bench_puzzle",
        {"quick": args.quick, "grid": grid, "shape": shape, "attributes": attrs, "methods": methods, "seed": 0},
    )
    print(f"sphere puzzle {grid}^3 on {shape}^3, defaults of auto_transfer_function")
    print(f"{'S':>3} {'method':>6} {'peaks':>5} {'F1 best peak':>12} {'F1 best 1-attr':>14} {'seconds':>8}")
    for s in attrs:
        pz = vp.make_sphere_puzzle(grid=grid, shape=shape, n_attributes=s, seed=0)
        cols = [c for c in pz.features.columns if c != "label"]
        f1_single = max(best_single_attribute_f1(pz.features[c].to_numpy(), pz.truth) for c in cols)
        for m in methods:
            run = median_time(lambda pz=pz, m=m: vp.auto_transfer_function(pz.features, method=m, seed=0), 1)
            res, dt = run.result, run.wall
            f1, _ = best_peak_f1(res.peak, pz.truth_for(res.segment_ids))
            out.add(
                f"{m}, {s} attributes: F1 of the best peak",
                f1,
                "F1",
                baseline="best single-attribute threshold or interval",
                baseline_value=f1_single,
                peaks=res.n_peaks,
            )
            out.add(f"{m}, {s} attributes: auto_transfer_function", run, "s")
            print(f"{s:>3} {m:>6} {res.n_peaks:>5} {f1:>12.3f} {f1_single:>14.3f} {dt:>8.2f}", flush=True)
    out.write(args)


if __name__ == "__main__":
    main()
