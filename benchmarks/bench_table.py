"""Benchmark: segment ids and tables against plain numpy / pandas / scikit-learn baselines.

* ``label_ids`` of a volume of cubic segments (uint32 ids, and uint64 ids above 2**53)
  against ``np.unique`` (then dropping 0);
* ``SegmentTable.align`` of an n-row table to n ids (10 % missing on either side) against
  a pandas left merge of the volume ids with the table;
* ``SegmentTable.feature_matrix`` (z-score, one-hot) against scikit-learn's
  ``StandardScaler`` on ``pandas.get_dummies`` of the same columns.

Prints the median of a few repeats and ratios (baseline / ours) measured in the same run.

Usage::

    python benchmarks/bench_table.py            # 256^3 volume, 1e6-row table
    python benchmarks/bench_table.py --quick    # 64^3 volume, 1e4-row table
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np
import pandas as pd


def median_time(fn, repeats: int) -> tuple[float, object]:
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def block_volume(size: int, cell: int, offset: int, seed: int = 0) -> np.ndarray:
    """Cubes of side ``cell``, random ids (+ offset), a quarter of them background."""
    rng = np.random.default_rng(seed)
    g = size // cell
    ids = rng.permutation(g**3).astype(np.uint64) + np.uint64(offset)
    ids[rng.random(g**3) < 0.25] = 0
    grid = ids.reshape(g, g, g)
    return np.repeat(np.repeat(np.repeat(grid, cell, 0), cell, 1), cell, 2)


def main() -> None:
    from napari_volume_puzzle.data.table import SegmentTable, SegmentTableWarning, label_ids

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small fast run")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    size, n_rows = (64, 10_000) if args.quick else (256, 1_000_000)
    warnings.simplefilter("ignore", SegmentTableWarning)

    print(f"label_ids vs np.unique, {size}^3 volume of 4^3 cubes")
    for name, dtype, offset in (("uint32", np.uint32, 1), ("uint64 > 2^53", np.uint64, 2**60)):
        vol = block_volume(size, 4, offset).astype(dtype)
        t_ours, ours = median_time(lambda v=vol: label_ids(v), args.repeats)
        t_base, base = median_time(lambda v=vol: np.unique(v), args.repeats)
        base = base[base != 0].astype(np.uint64)
        assert np.array_equal(ours, base)
        print(
            f"  {name:14s} {ours.size:7d} ids   label_ids {t_ours * 1e3:8.1f} ms   "
            f"np.unique {t_base * 1e3:8.1f} ms   ratio {t_base / t_ours:5.1f}x"
        )

    rng = np.random.default_rng(1)
    all_ids = rng.choice(2**62, size=int(n_rows * 1.1), replace=False).astype(np.uint64) + 1
    table_ids = all_ids[:n_rows]
    volume_ids = all_ids[int(n_rows * 0.1) :]
    df = pd.DataFrame(
        {
            "label": table_ids,
            "a": rng.normal(size=n_rows),
            "b": rng.exponential(size=n_rows),
            "c": rng.integers(0, 100, n_rows),
            "d": rng.normal(size=n_rows),
            "kind": pd.Categorical(rng.choice(["x", "y", "z", "w"], n_rows)),
        }
    )
    table = SegmentTable.from_dataframe(df)
    print(f"align: {n_rows} rows to {volume_ids.size} volume ids (10 % missing each side)")
    t_ours, aligned = median_time(lambda: table.align(volume_ids), args.repeats)
    vol_df = pd.DataFrame({"label": np.sort(volume_ids)})
    t_base, merged = median_time(lambda: vol_df.merge(df, on="label", how="left"), args.repeats)
    assert np.array_equal(aligned.ids, merged["label"].to_numpy())
    np.testing.assert_array_equal(aligned.column("a"), merged["a"].to_numpy())
    print(
        f"  SegmentTable.align {t_ours * 1e3:8.1f} ms   pandas merge {t_base * 1e3:8.1f} ms   "
        f"ratio {t_base / t_ours:5.2f}x"
    )

    from sklearn.preprocessing import StandardScaler

    print(f"feature_matrix (z-score, one-hot) of {len(aligned)} rows")
    t_ours, fm = median_time(lambda: aligned.feature_matrix(), args.repeats)

    def baseline():
        frame = merged.dropna(subset=["a"]).drop(columns="label")
        X = pd.get_dummies(frame, columns=["kind"], dtype=float).to_numpy(dtype=float)
        return StandardScaler().fit_transform(X)

    t_base, Xb = median_time(baseline, args.repeats)
    assert Xb.shape == fm.X.shape
    np.testing.assert_allclose(fm.X[:, :4], Xb[:, :4], atol=1e-9)
    print(
        f"  feature_matrix {t_ours * 1e3:8.1f} ms   get_dummies + StandardScaler "
        f"{t_base * 1e3:8.1f} ms   ratio {t_base / t_ours:5.2f}x"
    )


if __name__ == "__main__":
    main()
