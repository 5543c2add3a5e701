"""The whole automatic transfer function with PCA, per stage, at 1e4 and 1e6 segments.

Goals (issue): <= 100 ms at 1e4 segments and <= 2 s at 1e6, warm (numba compiled and
cached). The first call in this process, which loads or compiles the numba kernels, is
reported separately. Medians of repeats.

    python benchmarks/bench_pipeline.py [--quick] [--json PATH | --no-json]

Figures go to ``benchmarks/results/bench_pipeline.json``; the baseline of a total is its goal.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pandas as pd

import napari_volume_puzzle as vp
from _bench import Results, add_json_arguments, median_time


def blobs(n: int, p: int = 10, k: int = 6, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 4, (k, p))
    X = centres[rng.integers(0, k, n)] + rng.normal(0, 1, (n, p))
    df = pd.DataFrame(X, columns=[f"a{j}" for j in range(p)])
    df.insert(0, "label", np.arange(1, n + 1, dtype=np.uint32))
    return df


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    add_json_arguments(ap)
    args = ap.parse_args()
    sizes = (10_000, 100_000) if args.quick else (10_000, 100_000, 1_000_000)
    out = Results("bench_pipeline", {"quick": args.quick, "sizes": sizes, "repeats": args.repeats, "method": "pca"})
    table0 = vp.SegmentTable.from_dataframe(blobs(2000))
    t = time.perf_counter()
    vp.auto_transfer_function(table0, method="pca")
    t_first = time.perf_counter() - t
    out.add("first call in this process (numba load/compile), 2000 segments", t_first)
    print(f"first call in this process (numba load/compile): {t_first:.2f} s")
    print(f"{'n':>9} {'total ms':>9}  per stage (ms, medians)        goal")
    for n in sizes:
        table = vp.SegmentTable.from_dataframe(blobs(n))
        stages = []

        def run(table=table, stages=stages):
            r = vp.auto_transfer_function(table, method="pca")
            stages.append(r.timings)
            return r

        total = median_time(run, args.repeats)
        res = total.result
        med = {k: 1e3 * statistics.median(s[k] for s in stages) for k in stages[0]}
        goal = {10_000: 100, 1_000_000: 2000}.get(n)
        tot = 1e3 * total.wall
        ratio = f"{tot / goal:.2f} x goal ({goal} ms)" if goal else ""
        out.add(
            f"auto_transfer_function pca, {n} segments",
            total,
            baseline="goal" if goal else None,
            baseline_value=goal / 1e3 if goal else None,
            stages_ms=med,
            peaks=res.n_peaks,
        )
        per = " ".join(f"{k}={v:.0f}" for k, v in med.items())
        print(f"{n:>9} {tot:>9.0f}  {per}  {ratio}  peaks={res.n_peaks}", flush=True)
    out.write(args)


if __name__ == "__main__":
    main()
