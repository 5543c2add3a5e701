"""Dock-widget plots: numpy-rasterised scatter vs drawing each point with QPainter.

The widget's embedding and 2D scatter plots are rasterised by
``napari_volume_puzzle._napari.widget._plot.scatter_image`` (one fancy-indexed assignment per
marker pixel) and shown as one QImage. The baseline is the straightforward alternative:
a ``QPainter.fillRect`` per point onto a QImage of the same size. Also reported: one
peak-opacity edit of the automatic tab without the layer update (``AutoResult.recolor``
plus the scatter re-rasterisation), i.e. the plot part of the widget's edit latency.

Selection: a 200-vertex lasso over the points (``selection.points_in_polygon``, a numba
kernel), against the same even-odd test written as numpy over the lasso's edges; and the
whole brush without the GL frame: the lasso, the highlighted colour table
(``selection.highlight``) and the re-rasterised scatter.

Redraws: a zoom or pan step of a ``PlotCanvas`` holding the points (re-rasterised at the
new view), and the 2D histogram mode's image (``histogram_image``).

Prints the median of a few repeats per size and the ratio baseline / ours.

Usage::

    python benchmarks/bench_widget_plot.py [--quick] [--json PATH | --no-json]

Figures go to ``benchmarks/results/bench_widget_plot.json``.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from _bench import Results, add_json_arguments, median_time


def _qpainter_scatter(u, v, rgba, size, point):
    from qtpy.QtGui import QColor, QImage, QPainter

    img = QImage(size, size, QImage.Format_RGBA8888)
    img.fill(QColor(24, 24, 28))
    p = QPainter(img)
    order = np.argsort(rgba[:, 3], kind="stable")
    px = np.round(u * (size - 1)).astype(int) - point // 2
    py = np.round((1 - v) * (size - 1)).astype(int) - point // 2
    c8 = np.round(np.clip(rgba, 0, 1) * 255).astype(int)
    for k in order.tolist():
        r, g, b, a = c8[k]
        p.fillRect(int(px[k]), int(py[k]), point, point, QColor(int(r), int(g), int(b), max(int(a), 38)))
    p.end()
    return img


def _numpy_in_polygon(x, y, poly):
    """Even-odd rule, vectorised over the points, one numpy pass per edge."""
    inside = np.zeros(x.shape, bool)
    px, py = poly[:, 0], poly[:, 1]
    qx, qy = np.roll(px, 1), np.roll(py, 1)
    for ax, ay, bx, by in zip(px, py, qx, qy):
        crosses = (ay > y) != (by > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = ax + (y - ay) * (bx - ax) / (by - ay)
        inside ^= crosses & (x < xc)
    return inside


def _lasso(rng, k=200):
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = 0.35 * (1 + 0.3 * np.sin(5 * ang))
    return np.column_stack([0.5 + r * np.cos(ang), 0.5 + r * np.sin(ang)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, fewer repeats")
    add_json_arguments(ap)
    args = ap.parse_args()
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from qtpy.QtWidgets import QApplication

    from napari_volume_puzzle._napari.widget._plot import PlotCanvas, Scatter, histogram_image, scatter_image
    from napari_volume_puzzle.selection import highlight, points_in_polygon
    from napari_volume_puzzle.transfer import AutoTransferFunction

    app = QApplication.instance() or QApplication([])  # noqa: F841 (keeps Qt alive)
    sizes = [10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000]
    repeats = 3 if args.quick else 5
    size, point = 256, 3
    rng = np.random.default_rng(0)
    res = Results(
        "bench_widget_plot",
        {"quick": args.quick, "sizes": sizes, "repeats": repeats, "image_px": size, "marker_px": point},
        extra_packages=("qtpy", "PyQt6", "PyQt5"),
    )
    print(f"scatter {size}x{size} px, {point}x{point} px markers; median of {repeats}")
    print(f"{'points':>10} {'numpy (ms)':>12} {'QPainter (ms)':>14} {'ratio':>7} {'edit (ms)':>10}")
    for n in sizes:
        u, v = rng.random(n), rng.random(n)
        rgba = rng.random((n, 4))
        t_ours = median_time(lambda: scatter_image(u, v, rgba, size=size, point=point), repeats)
        base_repeats = repeats if n <= 100_000 else 1
        t_base = median_time(lambda: _qpainter_scatter(u, v, rgba, size, point), base_repeats)
        ours, base = t_ours.wall, t_base.wall
        # one peak-opacity edit: recolour n segments (8 peaks) and re-rasterise
        peak = rng.integers(0, 8, n)
        sigma = rng.random(n)
        tf = AutoTransferFunction.default(8)

        def edit():
            t2 = tf.with_peak(3, opacity=0.4)
            scatter_image(u, v, t2.evaluate(sigma, peak), size=size, point=point)

        edit_t = median_time(edit, repeats)
        t_edit = edit_t.wall
        res.add(f"scatter_image, {n} points", t_ours, baseline="QPainter.fillRect per point", baseline_value=t_base)
        res.add(f"peak-opacity edit (recolor + scatter), {n} points", edit_t)
        print(f"{n:>10} {ours * 1e3:>12.1f} {base * 1e3:>14.1f} {base / ours:>7.1f} {t_edit * 1e3:>10.1f}")
    print(f"\nlasso selection (200 vertices); median of {repeats}")
    print(f"{'points':>10} {'lasso (ms)':>11} {'numpy (ms)':>11} {'ratio':>7} {'brush (ms)':>11}")
    for n in sizes:
        u, v = rng.random(n), rng.random(n)
        rgba = rng.random((n, 4))
        ids = rng.choice(2**40, n, replace=False).astype(np.uint64)
        poly = _lasso(rng)
        assert np.array_equal(points_in_polygon(u, v, poly), _numpy_in_polygon(u, v, poly))
        t_lasso = median_time(lambda: points_in_polygon(u, v, poly), repeats)
        t_np = median_time(lambda: _numpy_in_polygon(u, v, poly), repeats)

        def brush():
            sel = ids[points_in_polygon(u, v, poly)]
            scatter_image(u, v, highlight(ids, rgba, sel, 0.1), size=size, point=point)

        t_brush = median_time(brush, repeats)
        res.add(
            f"lasso points_in_polygon, {n} points", t_lasso, baseline="numpy even-odd per edge", baseline_value=t_np
        )
        res.add(f"brush (lasso + highlight + scatter), {n} points", t_brush)
        print(
            f"{n:>10} {t_lasso.wall * 1e3:>11.1f} {t_np.wall * 1e3:>11.1f} {t_np.wall / t_lasso.wall:>7.1f}"
            f" {t_brush.wall * 1e3:>11.1f}"
        )
    print(f"\nredraws; median of {repeats}")
    print(f"{'points':>10} {'zoom step (ms)':>15} {'2D histogram (ms)':>18}")
    canvas = PlotCanvas()
    canvas.resize(300, 300)
    for n in sizes:
        u, v = rng.random(n), rng.random(n)
        rgba = rng.random((n, 4))
        mine = rng.random(n) < 0.2
        canvas.set_content(None, scatter=Scatter(u, v, rgba, mine))
        windows = iter([(0.1 + 0.01 * k, 0.6 + 0.01 * k, 0.2, 0.7) for k in range(1000)])
        t_zoom = median_time(lambda: canvas.set_view(*next(windows)), repeats)
        t_hist = median_time(lambda: histogram_image(u, v, mine), repeats)
        res.add(f"zoom/pan redraw, {n} points", t_zoom)
        res.add(f"2D histogram image, {n} points", t_hist)
        print(f"{n:>10} {t_zoom.wall * 1e3:>15.1f} {t_hist.wall * 1e3:>18.1f}")
    res.write(args)


if __name__ == "__main__":
    main()
