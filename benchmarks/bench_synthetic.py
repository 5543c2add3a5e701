"""Benchmark: voxelising the synthetic puzzles.

* ``make_sphere_puzzle`` (numba kernel writing one precomputed ball per sphere) against the
  plain baseline: a Python loop painting each sphere into its bounding box with the same
  ball mask (``labels[box][mask] = id``); both produce identical volumes (checked).
* ``make_fibre_puzzle`` (numba rejection placement), timed after a warm-up call that
  compiles (or loads the cached) kernel; no baseline, the figure is absolute.

Prints the median of a few repeats and the ratio baseline / ours measured in the same run.

Usage::

    python benchmarks/bench_synthetic.py           # 16^3 spheres on 512^3, fibres on 256^3
    python benchmarks/bench_synthetic.py --quick   # 4x12x12 spheres on 192^3, fibres on 128^3

Figures go to ``benchmarks/results/bench_synthetic.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse

import numpy as np

from _bench import Results, add_json_arguments, median_time


def loop_paint(shape, dtype, centres, ids, radius) -> np.ndarray:
    """Baseline: one bounding-box slice assignment per sphere."""
    r = int(np.floor(radius))
    ax = np.arange(-r, r + 1)
    dz, dy, dx = np.meshgrid(ax, ax, ax, indexing="ij")
    mask = dz**2 + dy**2 + dx**2 <= radius * radius
    labels = np.zeros(shape, dtype=dtype)
    for (cz, cy, cx), i in zip(centres, ids):
        box = labels[cz - r : cz + r + 1, cy - r : cy + r + 1, cx - r : cx + r + 1]
        box[mask] = i
    return labels


def main() -> None:
    from napari_volume_puzzle.data.synthetic import make_fibre_puzzle, make_sphere_puzzle

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small fast run")
    ap.add_argument("--repeats", type=int, default=3)
    add_json_arguments(ap)
    args = ap.parse_args()
    grid, shape = ((4, 12, 12), 192) if args.quick else (16, 512)
    fshape, nfib = (128, 200) if args.quick else (256, 1500)
    res = Results(
        "bench_synthetic",
        {
            "quick": args.quick,
            "grid": grid,
            "shape": shape,
            "fibre_shape": fshape,
            "n_fibres": nfib,
            "repeats": args.repeats,
        },
    )

    from napari_volume_puzzle.data.synthetic import _ball_offsets, _paint_balls

    gen = median_time(lambda: make_sphere_puzzle(grid=grid, shape=shape), args.repeats)
    t_gen, p = gen.wall, gen.result
    centres = np.array(p.meta["centres"])
    ids = p.features["label"].to_numpy()
    r = p.meta["radius"]
    offsets = _ball_offsets(r)
    t_o = median_time(lambda: _paint_balls(p.labels.shape, p.labels.dtype, centres, ids, offsets), args.repeats)
    t_b = median_time(lambda: loop_paint(p.labels.shape, p.labels.dtype, centres, ids, r), args.repeats)
    (t_ours, ours), (t_base, ref) = (t_o.wall, t_o.result), (t_b.wall, t_b.result)
    assert np.array_equal(ref, ours) and np.array_equal(ours, p.labels), "paintings disagree"
    res.add(f"make_sphere_puzzle {grid} on {shape}^3 (whole generator)", gen)
    res.add(
        f"sphere painting, numba ball kernel, {shape}^3",
        t_o,
        baseline="per-sphere box loop",
        baseline_value=t_b,
        identical=True,
    )
    print(f"sphere puzzle {grid} spheres on {shape}^3 (uint32, r={r:.1f}):")
    print(f"  make_sphere_puzzle, whole generator:       {t_gen:8.3f} s")
    print(f"  painting, numba ball kernel (ours):         {t_ours:8.3f} s")
    print(f"  painting, per-sphere box loop (baseline):   {t_base:8.3f} s")
    print(f"  ratio baseline / ours: {t_base / t_ours:6.2f}x")

    make_fibre_puzzle(shape=32, n_fibres=5, length=(8.0, 10.0), diameter=(2.0, 3.0))  # compile
    fib = median_time(lambda: make_fibre_puzzle(shape=fshape, n_fibres=nfib), args.repeats)
    t_fib, f = fib.wall, fib.result
    print(f"fibre puzzle {fshape}^3, {nfib} fibres requested, {f.meta['n_fibres']} placed:")
    print(f"  make_fibre_puzzle: {t_fib:8.3f} s  (fill {np.mean(f.labels > 0):.3f})")
    res.add(
        f"make_fibre_puzzle {fshape}^3, {nfib} fibres requested",
        fib,
        placed=f.meta["n_fibres"],
        fill=float(np.mean(f.labels > 0)),
    )
    res.write(args)


if __name__ == "__main__":
    main()
