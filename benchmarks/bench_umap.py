"""Benchmark: our UMAP (``project(X, "umap")``) against umap-learn (``project(X, "umap-learn")``).

Both through the same ``project`` call, same seed, same parameters (the defaults: 15
neighbours, min_dist 0.1), in one process: first the first call of each on a small set
(numba compilation or cache load, reported apart), then on each data set the median of
``--repeats`` warm calls and the trustworthiness (k = 10, ``sklearn.manifold``; on a fixed
2000-point subsample when larger) of the embedding. Ratios: umap-learn time / ours, and
umap-learn trustworthiness / ours.

Data sets, z-scored: ``blobs`` (6 Gaussian clusters in 10D), ``s-curve`` (scikit-learn's
S-curve linearly embedded in 10D, small noise), ``digits`` (scikit-learn's 1797 8x8
handwritten digits, constant pixels dropped).

Usage::

    python benchmarks/bench_umap.py            # blobs and s-curve at 5000 rows, 3 repeats
    python benchmarks/bench_umap.py --quick    # 1000 rows, 2 repeats (digits: always 1797)

Figures go to ``benchmarks/results/bench_umap.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse

import numpy as np

from _bench import Results, add_json_arguments, median_time


def _zscore(X: np.ndarray) -> np.ndarray:
    X = X[:, X.std(axis=0) > 0]
    return (X - X.mean(axis=0)) / X.std(axis=0)


def datasets(n: int) -> dict[str, np.ndarray]:
    from sklearn.datasets import load_digits, make_blobs, make_s_curve

    Xb, _ = make_blobs(n, 10, centers=6, cluster_std=2.0, random_state=0)
    S, _ = make_s_curve(n, noise=0.05, random_state=0)
    rng = np.random.default_rng(0)
    Xs = S @ rng.standard_normal((3, 10)) + 0.05 * rng.standard_normal((n, 10))
    return {"blobs": _zscore(Xb), "s-curve": _zscore(Xs), "digits": _zscore(load_digits().data)}


def trust(X: np.ndarray, Y: np.ndarray) -> float:
    from sklearn.manifold import trustworthiness

    idx = np.random.default_rng(1).choice(len(X), min(len(X), 2000), replace=False)
    return float(trustworthiness(X[idx], Y[idx], n_neighbors=10))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1000 rows, 2 repeats")
    ap.add_argument("--repeats", type=int, default=None)
    add_json_arguments(ap)
    args = ap.parse_args()
    n = 1000 if args.quick else 5000
    repeats = args.repeats or (2 if args.quick else 3)
    res = Results(
        "bench_umap",
        {"quick": args.quick, "n": n, "repeats": repeats, "seed": 0, "trust_k": 10},
        extra_packages=("umap-learn", "pynndescent", "scikit-learn"),
    )

    from napari_volume_puzzle.auto.projection import project

    small = datasets(300)["blobs"]
    first = {m: median_time(lambda m=m: project(small, m, seed=0, cache=False), 1) for m in ("umap", "umap-learn")}
    print(
        "first call in this process, 300 x 10 (numba compile or cache load, imports): "
        f"ours {first['umap'].wall:.2f} s [cpu {first['umap'].cpu:.2f}], "
        f"umap-learn {first['umap-learn'].wall:.2f} s [cpu {first['umap-learn'].cpu:.2f}]"
    )
    res.add(
        "first call 300 x 10 (compile / cache load): ours",
        first["umap"],
        baseline="umap-learn",
        baseline_value=first["umap-learn"],
    )

    print(f"warm calls, median of {repeats}; trustworthiness k=10; ratio = umap-learn / ours")
    print(
        f"{'data':>8} {'rows':>5} {'dims':>4} {'ours s':>8} {'[cpu]':>7} {'umap-learn s':>13} {'[cpu]':>7} "
        f"{'ratio':>6} {'trust ours':>11} {'umap-learn':>11} {'diff':>8}"
    )
    for name, X in datasets(n).items():
        t_ours = median_time(lambda X=X: project(X, "umap", seed=0, cache=False), repeats)
        t_ref = median_time(lambda X=X: project(X, "umap-learn", seed=0, cache=False), repeats)
        q_ours, q_ref = trust(X, t_ours.result), trust(X, t_ref.result)
        rows, dims = X.shape
        ratio = res.add(f"{name} {rows}x{dims}: time ours", t_ours, baseline="umap-learn", baseline_value=t_ref)
        res.add(
            f"{name} {rows}x{dims}: trustworthiness ours",
            q_ours,
            "trustworthiness (k=10)",
            baseline="umap-learn",
            baseline_value=q_ref,
            difference=q_ours - q_ref,
        )
        print(
            f"{name:>8} {rows:>5} {dims:>4} {t_ours.wall:>8.2f} {t_ours.cpu:>7.2f} {t_ref.wall:>13.2f} "
            f"{t_ref.cpu:>7.2f} {ratio:>5.1f}x {q_ours:>11.4f} {q_ref:>11.4f} {q_ours - q_ref:>+8.4f}",
            flush=True,
        )
    res.write(args)


if __name__ == "__main__":
    main()
