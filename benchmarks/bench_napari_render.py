"""Recolour latency inside napari: the puzzle volume against napari's own Labels colormaps.

Run under a (virtual) display::

    scripts/with-display.sh .venv/bin/python benchmarks/bench_napari_render.py --quick

For each volume (the same labels for every method, viewer in 3D, same window size) it
prints the median of a few repeats of "new per-segment colours until the frame is read
back":

* ``puzzle``: ``PuzzleVolume.set_colors(ids, rgba)`` + ``viewer.screenshot()``;
* ``napari-direct`` (the baseline): ``layer.colormap = DirectLabelColormap(...)`` +
  ``viewer.screenshot()`` on a plain Labels layer; the colormap object is built
  beforehand and its construction time is printed apart (``direct-build``);
* ``napari-cyclic``: the fastest exact napari path (``apply_segment_colors``: a
  ``CyclicLabelColormap`` with one entry per id) + ``viewer.screenshot()``.

Ratios are baseline time / puzzle time. Also printed: ``add_puzzle_volume`` set-up time
(dense index, mixture pyramid, first upload and frame) and a plain frame
(``viewer.screenshot()`` with nothing changed) for each renderer.

Full run: 128^3 at 1e4 and 1e5 segments, 800 x 800 window. ``--quick``: 64^3 at 1e3
and 1e4 segments, 500 x 500 window, fewer repeats. Figures go to
``benchmarks/results/bench_napari_render.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from _bench import Results, add_json_arguments, gl_info, median_time


def _labels(shape: tuple[int, int, int], n: int, seed: int) -> np.ndarray:
    """Exactly ``n`` segments on cubic blocks (ids ``7 * k + 3``, non-consecutive), no background."""
    rng = np.random.default_rng(seed)
    block = 1
    while np.prod([-(-s // (2 * block)) for s in shape]) >= n:
        block *= 2
    bshape = tuple(-(-s // block) for s in shape)
    nb = int(np.prod(bshape))
    if nb < n:
        raise ValueError(f"{shape} cannot hold {n} segments")
    lab = (np.arange(nb) % n)[rng.permutation(nb)].reshape(bshape)
    lab = np.kron(lab, np.ones((block,) * 3, np.int64))[: shape[0], : shape[1], : shape[2]]
    return (7 * lab + 3).astype(np.uint32)


def _median(fn, repeats: int) -> float:
    """Median wall seconds of ``repeats`` calls."""
    return median_time(fn, repeats).wall


def _palettes(ids: np.ndarray, k: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(k):
        rgba = rng.uniform(0.2, 1.0, (ids.size, 4)).astype(np.float32)
        rgba[:, 3] = 1.0
        out.append(rgba)
    return out


def run(quick: bool, res: Results) -> None:
    import napari
    from napari.utils.colormaps import DirectLabelColormap

    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari._private import resize_window
    from napari_volume_puzzle._napari.colors import apply_segment_colors

    shape = (64, 64, 64) if quick else (128, 128, 128)
    counts = (1_000, 10_000) if quick else (10_000, 100_000)
    size = 500 if quick else 800
    repeats = 3 if quick else 5
    res.params.update(quick=quick, shape=shape, segments=counts, window=size, repeats=repeats)

    viewer = napari.Viewer(show=True)
    resize_window(viewer, size, size)
    viewer.dims.ndisplay = 3
    viewer.screenshot(canvas_only=True, flash=False)
    res.machine.update(gl_info())
    rows = []
    try:
        for n in counts:
            data = _labels(shape, n, seed=n)
            ids = np.unique(data).astype(np.uint64)
            assert ids.size == n
            palettes = _palettes(ids, repeats + 1, seed=1)

            # ---- napari baselines on a plain Labels layer
            layer = viewer.add_labels(data, opacity=1.0)
            viewer.reset_view()
            viewer.screenshot(canvas_only=True, flash=False)
            t0 = time.perf_counter()
            cmaps = []
            for rgba in palettes:
                d = {None: np.zeros(4, np.float32), 0: np.zeros(4, np.float32)}
                d.update(zip(ids.tolist(), rgba))
                cmaps.append(DirectLabelColormap(color_dict=d, background_value=0))
            direct_build = (time.perf_counter() - t0) / len(palettes)
            layer.colormap = cmaps[0]
            viewer.screenshot(canvas_only=True, flash=False)
            it = iter(cmaps[1:])
            direct = _median(
                lambda: (setattr(layer, "colormap", next(it)), viewer.screenshot(canvas_only=True, flash=False)),
                repeats,
            )
            apply_segment_colors(layer, ids, palettes[0])
            viewer.screenshot(canvas_only=True, flash=False)
            it = iter(palettes[1:])
            cyclic = _median(
                lambda: (apply_segment_colors(layer, ids, next(it)), viewer.screenshot(canvas_only=True, flash=False)),
                repeats,
            )
            napari_frame = _median(lambda: viewer.screenshot(canvas_only=True, flash=False), repeats)

            # ---- the puzzle volume on the same layer
            t0 = time.perf_counter()
            pv = vp.add_puzzle_volume(viewer, layer, colors=(ids, palettes[0]))
            viewer.screenshot(canvas_only=True, flash=False)
            setup = time.perf_counter() - t0
            it = iter(palettes[1:])
            puzzle = _median(
                lambda: (pv.set_colors(ids, next(it)), viewer.screenshot(canvas_only=True, flash=False)), repeats
            )
            puzzle_frame = _median(lambda: viewer.screenshot(canvas_only=True, flash=False), repeats)
            pv.remove()
            viewer.layers.remove(layer)
            rows.append((n, puzzle, direct, direct_build, cyclic, setup, puzzle_frame, napari_frame))
    finally:
        viewer.close()

    print(f"recolour + screenshot, {shape[0]}^3 labels, {size}x{size} window, median of {repeats}")
    print(
        f"{'segments':>9} {'puzzle':>9} {'napari-direct':>14} {'ratio':>7} {'direct-build':>13} "
        f"{'napari-cyclic':>14} {'ratio':>7} {'setup':>7} {'frame ours':>11} {'frame napari':>13}"
    )
    for n, puzzle, direct, build, cyclic, setup, pf, nf in rows:
        print(
            f"{n:>9d} {puzzle * 1e3:>7.1f}ms {direct * 1e3:>12.1f}ms {direct / puzzle:>6.1f}x "
            f"{build * 1e3:>11.1f}ms {cyclic * 1e3:>12.1f}ms {cyclic / puzzle:>6.1f}x "
            f"{setup:>6.2f}s {pf * 1e3:>9.1f}ms {nf * 1e3:>11.1f}ms"
        )
        res.add(
            f"recolour + screenshot, {n} segments: puzzle",
            puzzle,
            baseline="napari DirectLabelColormap",
            baseline_value=direct,
            direct_build_s=build,
        )
        res.add(
            f"recolour + screenshot, {n} segments: puzzle vs napari-cyclic",
            puzzle,
            baseline="napari CyclicLabelColormap (apply_segment_colors)",
            baseline_value=cyclic,
        )
        res.add(f"add_puzzle_volume setup, {n} segments", setup)
        res.add(f"plain frame, {n} segments: puzzle", pf, baseline="napari Labels frame", baseline_value=nf)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small volume, few repeats")
    add_json_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    res = Results("bench_napari_render", extra_packages=("napari", "vispy"))
    run(args.quick, res)
    res.write(args)


if __name__ == "__main__":
    main()
