"""Benchmark: the automatic transfer function evaluated per segment, a colour edit's CPU core.

Every peak colour or opacity edit re-evaluates ``AutoTransferFunction.evaluate`` (colour =
sigma * C_peak + (1 - sigma) * C_valley, alpha = alpha_peak * alpha(sigma)) for all
segments on the main thread. Ours is one numba pass (``_transfer_kernels.auto_rgba``,
serial below 2^21 segments, parallel from there); the baseline is the NumPy expression it
replaced (clip, fancy-indexed peak colours, ``np.interp``, float64 temporaries), measured
in the same run. The two are checked equal bit for bit. Also printed: the whole
``AutoResult.recolor`` of an edit followed by the view's colour table (``color_table``),
as ``bench_scale`` times it at a million segments.

Usage::

    python benchmarks/bench_transfer.py [--quick] [--json PATH | --no-json]

Figures go to ``benchmarks/results/bench_transfer.json``.
"""

from __future__ import annotations

import argparse

import numpy as np

from _bench import Results, add_json_arguments, median_time


def numpy_rgba(tf, sigma: np.ndarray, peak: np.ndarray) -> np.ndarray:
    """The NumPy expression (the former ``evaluate``)."""
    valid = (peak >= 0) & np.isfinite(sigma)
    s = np.clip(np.where(valid, sigma, 0.0), 0.0, 1.0)
    p = np.where(valid, peak, 0)
    rgba = np.zeros((sigma.size, 4), np.float32)
    rgba[:, :3] = s[:, None] * tf.peak_colors[p] + (1.0 - s[:, None]) * tf.valley_color
    rgba[:, 3] = tf.peak_opacity[p] * tf.sigma_opacity(s)
    rgba[~valid] = 0.0
    return rgba


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="1e4 and 1e5 segments only")
    add_json_arguments(parser)
    args = parser.parse_args()
    import pandas as pd

    import napari_volume_puzzle as vp
    from napari_volume_puzzle.render.mixture import color_table
    from napari_volume_puzzle.transfer import AutoTransferFunction

    sizes = [10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000, 4_000_000]
    repeats = 5 if args.quick else 7
    res = Results("bench_transfer", {"quick": args.quick, "sizes": sizes, "repeats": repeats, "peaks": 8})
    rng = np.random.default_rng(0)
    tf = AutoTransferFunction.default(8)
    tf.evaluate(np.zeros(4), np.zeros(4, np.int64))  # compiled / cache loaded
    print(f"{'segments':>10} {'ours (ms)':>10} {'numpy (ms)':>11} {'ratio':>6} {'recolor + table (ms)':>21}")
    for n in sizes:
        sigma = rng.random(n)
        sigma[rng.random(n) < 0.01] = np.nan
        peak = rng.integers(-1, 8, n)
        edits = [tf.with_peak(k % 8, opacity=o) for k, o in enumerate((0.05, 0.5, 1.0) * 3)]
        assert np.array_equal(edits[0].evaluate(sigma, peak), numpy_rgba(edits[0], sigma, peak))
        state = {"i": 0}

        def nxt():
            state["i"] += 1
            return edits[state["i"] % len(edits)]

        ours = median_time(lambda: nxt().evaluate(sigma, peak), repeats, warmup=1)
        base = median_time(lambda: numpy_rgba(nxt(), sigma, peak), repeats, warmup=1)
        res.add(f"evaluate, {n} segments", ours, baseline="numpy expression", baseline_value=base)
        # a whole edit as the dock makes it: recolor the result, then the view's colour table
        ids = np.sort(rng.choice(2**40, n, replace=False)).astype(np.uint64) + 1
        a = np.r_[rng.normal(0, 1, n // 2), rng.normal(6, 1, n - n // 2)]
        table = pd.DataFrame({"label": ids, "a": a, "b": rng.normal(0, 1, n)})
        result = vp.auto_transfer_function(table, method="pca", seed=0)
        peaks = [result.transfer.with_peak(k, opacity=o) for o in (0.05, 0.5, 1.0) for k in range(result.n_peaks)]
        state2 = {"i": 0}

        def edit():
            state2["i"] += 1
            r = result.recolor(peaks[state2["i"] % len(peaks)])
            return color_table(ids, r.segment_ids, r.rgba)

        whole = median_time(edit, repeats, warmup=1)
        res.add(f"recolor + colour table, {n} segments ({result.n_peaks} peaks)", whole)
        print(
            f"{n:>10} {ours.wall * 1e3:>10.2f} {base.wall * 1e3:>11.2f} {base.wall / ours.wall:>6.1f}"
            f" {whole.wall * 1e3:>21.2f}"
        )
    res.write(args)


if __name__ == "__main__":
    main()
