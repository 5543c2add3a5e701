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

Figures go to ``benchmarks/results/bench_table.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import pandas as pd

from _bench import Results, add_json_arguments, median_time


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
    add_json_arguments(ap)
    args = ap.parse_args()
    size, n_rows = (64, 10_000) if args.quick else (256, 1_000_000)
    res = Results(
        "bench_table",
        {"quick": args.quick, "size": size, "n_rows": n_rows, "repeats": args.repeats},
        extra_packages=("pandas", "scikit-learn"),
    )
    warnings.simplefilter("ignore", SegmentTableWarning)

    print(f"label_ids vs np.unique, {size}^3 volume of 4^3 cubes")
    for name, dtype, offset in (("uint32", np.uint32, 1), ("uint64 > 2^53", np.uint64, 2**60)):
        vol = block_volume(size, 4, offset).astype(dtype)
        to = median_time(lambda v=vol: label_ids(v), args.repeats)
        tb = median_time(lambda v=vol: np.unique(v), args.repeats)
        (t_ours, ours), (t_base, base) = (to.wall, to.result), (tb.wall, tb.result)
        base = base[base != 0].astype(np.uint64)
        assert np.array_equal(ours, base)
        res.add(f"label_ids {name}, {size}^3", to, baseline="np.unique", baseline_value=tb, ids=ours.size)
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
    to = median_time(lambda: table.align(volume_ids), args.repeats)
    vol_df = pd.DataFrame({"label": np.sort(volume_ids)})
    tb = median_time(lambda: vol_df.merge(df, on="label", how="left"), args.repeats)
    (t_ours, aligned), (t_base, merged) = (to.wall, to.result), (tb.wall, tb.result)
    res.add(f"SegmentTable.align, {n_rows} rows", to, baseline="pandas left merge", baseline_value=tb)
    assert np.array_equal(aligned.ids, merged["label"].to_numpy())
    np.testing.assert_array_equal(aligned.column("a"), merged["a"].to_numpy())
    print(
        f"  SegmentTable.align {t_ours * 1e3:8.1f} ms   pandas merge {t_base * 1e3:8.1f} ms   "
        f"ratio {t_base / t_ours:5.2f}x"
    )

    from sklearn.preprocessing import StandardScaler

    print(f"feature_matrix (z-score, one-hot) of {len(aligned)} rows")
    to = median_time(lambda: aligned.feature_matrix(), args.repeats)
    t_ours, fm = to.wall, to.result

    def baseline():
        frame = merged.dropna(subset=["a"]).drop(columns="label")
        X = pd.get_dummies(frame, columns=["kind"], dtype=float).to_numpy(dtype=float)
        return StandardScaler().fit_transform(X)

    tb = median_time(baseline, args.repeats)
    t_base, Xb = tb.wall, tb.result
    assert Xb.shape == fm.X.shape
    np.testing.assert_allclose(fm.X[:, :4], Xb[:, :4], atol=1e-9)
    res.add(
        f"feature_matrix, {len(aligned)} rows",
        to,
        baseline="pandas.get_dummies + StandardScaler",
        baseline_value=tb,
    )
    print(
        f"  feature_matrix {t_ours * 1e3:8.1f} ms   get_dummies + StandardScaler "
        f"{t_base * 1e3:8.1f} ms   ratio {t_base / t_ours:5.2f}x"
    )
    res.write(args)


if __name__ == "__main__":
    main()
