"""Dock-widget plots: the rasterised scatter vs numpy and vs drawing each point with QPainter.

The widget's embedding and 2D scatter plots are rasterised by
``napari_volume_puzzle._napari.widget._plot.scatter_image`` (a serial numba kernel) and
shown as one image. Baselines: the vectorised numpy rasteriser it replaced (a stable
argsort, then one fancy-indexed store per marker pixel offset), and the straightforward
alternative, a ``QPainter.fillRect`` per point onto a QImage of the same size. Also reported: one
peak-opacity edit of the automatic tab without the layer update (``AutoResult.recolor``
plus the scatter re-rasterisation), i.e. the plot part of the widget's edit latency.

Selection: a 200-vertex lasso over the points (``selection.points_in_polygon``, a numba
kernel), against the same even-odd test written as numpy over the lasso's edges; and the
whole brush without the GL frame: the lasso, the highlighted colour table
(``selection.highlight``) and the re-rasterised scatter.

Redraws: a zoom or pan step of a ``PlotCanvas`` holding the points (re-rasterised at the
new view), and the 2D histogram mode's image (``histogram_image``). With an X display, also
a zoom step until GL has drawn the frame (the canvas: re-rasterise, texture upload, the
vispy frame), against the straightforward vispy plot: one ``Markers`` point per segment
and a moved camera, on a canvas of the same size. Both frames are drawn offscreen and read
back, so that neither can be skipped.

Prints the median of a few repeats per size and the ratio baseline / ours.

Usage::

    python benchmarks/bench_widget_plot.py [--quick] [--json PATH | --no-json]

Figures go to ``benchmarks/results/bench_widget_plot.json``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from _bench import Results, add_json_arguments, gl_info, median_time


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


def _numpy_scatter(u, v, rgba, size, point, min_alpha=0.15, background=(24, 24, 28)):
    """The vectorised numpy rasteriser the numba kernel replaced: a stable argsort on the
    8-bit alpha, then one fancy-indexed 32-bit store per marker pixel offset."""
    img = np.empty((size, size, 4), np.uint8)
    img[..., :3] = np.asarray(background, np.uint8)
    img[..., 3] = 255
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    u, v, rgba = u[ok], v[ok], rgba[ok]
    a = np.clip(np.nan_to_num(rgba[:, 3].astype(np.float32)), min_alpha, 1.0)
    order = np.argsort(np.round(a * 255).astype(np.uint8), kind="stable")
    a = a[order, None]
    bg = np.asarray(background, np.float32) / 255.0
    col = np.empty((u.size, 4), np.uint8)
    col[:, :3] = np.round((a * np.clip(rgba[order, :3].astype(np.float32), 0, 1) + (1 - a) * bg) * 255)
    col[:, 3] = 255
    packed = col.view(np.uint32).ravel()
    half = point // 2
    px = np.clip(np.round(u[order] * (size - 1)).astype(np.int64) - half, 0, size - point)
    py = np.clip(np.round((1 - v[order]) * (size - 1)).astype(np.int64) - half, 0, size - point)
    flat = img.view(np.uint32).reshape(-1)
    base = py * size + px
    for dy in range(point):
        for dx in range(point):
            flat[base + (dy * size + dx)] = packed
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
    print(
        f"{'points':>10} {'ours (ms)':>11} {'numpy (ms)':>11} {'ratio':>6} {'QPainter (ms)':>14} {'ratio':>7}"
        f" {'edit (ms)':>10}"
    )
    for n in sizes:
        u, v = rng.random(n), rng.random(n)
        rgba = rng.random((n, 4))
        scatter_image(u, v, rgba, size=size, point=point)  # compiled (numba's cache)
        t_ours = median_time(lambda: scatter_image(u, v, rgba, size=size, point=point), repeats)
        base_repeats = repeats if n <= 100_000 else 1
        t_base = median_time(lambda: _qpainter_scatter(u, v, rgba, size, point), base_repeats)
        t_np = median_time(lambda: _numpy_scatter(u, v, rgba, size, point), repeats)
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
        res.add(f"scatter_image vs numpy, {n} points", t_ours, baseline="vectorised numpy", baseline_value=t_np)
        res.add(f"peak-opacity edit (recolor + scatter), {n} points", edit_t)
        print(
            f"{n:>10} {ours * 1e3:>11.1f} {t_np.wall * 1e3:>11.1f} {t_np.wall / ours:>6.1f}"
            f" {base * 1e3:>14.1f} {base / ours:>7.1f} {t_edit * 1e3:>10.1f}"
        )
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
    if os.environ.get("DISPLAY"):
        _gl_frames(canvas, sizes, repeats, rng, res)
    else:
        print("\nGL frames skipped: no X display (run under scripts/with-display.sh)")
    res.write(args)


def _gl_frames(canvas, sizes, repeats, rng, res) -> None:
    """A zoom step until the frame is drawn: the canvas (re-rasterise, upload, GL frame)
    against one vispy ``Markers`` point per segment under a moved camera, same size."""
    from qtpy.QtWidgets import QApplication
    from vispy import scene

    from napari_volume_puzzle._napari.widget._plot import Scatter

    app = QApplication.instance()
    canvas.show()
    other = scene.SceneCanvas(keys=None, size=(canvas.width(), canvas.height()), show=True)
    box = other.central_widget.add_view(margin=0, border_width=0)
    box.camera = scene.PanZoomCamera(rect=(0, 0, 1, 1), aspect=None)
    markers = scene.visuals.Markers(parent=box.scene)
    for _ in range(20):
        app.processEvents()
    other.render()
    info = gl_info().get("gl_renderer", "GL")
    res.params["gl_renderer"] = info
    print(f"\nzoom step until drawn ({info}); median of {repeats}")
    print(f"{'points':>10} {'canvas (ms)':>12} {'vispy Markers (ms)':>19} {'ratio':>7}")
    for n in sizes:
        u, v = rng.random(n), rng.random(n)
        rgba = rng.random((n, 4))
        rgba[:, 3] = 1.0
        canvas.set_content(None, scatter=Scatter(u, v, rgba))
        markers.set_data(np.c_[u, v].astype(np.float32), face_color=rgba.astype(np.float32), size=3, edge_width=0)
        windows = iter([(0.1 + 0.01 * k, 0.6 + 0.01 * k, 0.2, 0.7) for k in range(1000)])
        rects = iter([(0.1 + 0.01 * k, 0.2, 0.5, 0.5) for k in range(1000)])

        # a frame drawn by GL into an offscreen buffer and read back (a few hundred
        # microseconds at this size): a frame that cannot be skipped, for both
        def ours() -> None:
            canvas.set_view(*next(windows))
            canvas.rendered()

        def theirs() -> None:
            box.camera.rect = next(rects)
            other.render(alpha=True)

        ours()
        theirs()  # shaders compiled, buffers uploaded
        t_ours = median_time(ours, repeats)
        t_base = median_time(theirs, repeats)
        res.add(
            f"zoom step until drawn, {n} points", t_ours, baseline="vispy Markers, camera moved", baseline_value=t_base
        )
        print(f"{n:>10} {t_ours.wall * 1e3:>12.1f} {t_base.wall * 1e3:>19.1f} {t_base.wall / t_ours.wall:>7.1f}")
    other.close()
    _first_frames(repeats, rng, res)


def _first_frames(repeats, rng, res) -> None:
    """A new plot canvas's first frame (shown, drawn): a density with four labelled peak
    markers, a title and axis labels; what each plot costs the first time its tab shows."""
    from qtpy.QtWidgets import QApplication

    from napari_volume_puzzle._napari.widget._plot import Marker, PlotCanvas, grid_image

    app = QApplication.instance()
    image = grid_image(rng.random((128, 128)))
    markers = [Marker(0.2 * k + 0.1, 0.5, (1.0, 0.3, 0.3), "^", f"peak {k}") for k in range(4)]
    times = []
    canvases = []
    for _ in range(repeats):
        c = PlotCanvas()
        c.resize(300, 300)
        c.set_content(image, markers, title="density", xlabel="PCA 1", ylabel="PCA 2")
        t = time.perf_counter()
        c.show()
        c.native.repaint()
        app.processEvents()
        times.append(time.perf_counter() - t)
        canvases.append(c)  # kept alive: closing GL widgets mid-run is not what is measured
    fig = statistics.median(times)
    res.add("first frame of a new plot canvas", fig, unit="s")
    print(f"\nfirst frame of a new plot canvas: {fig * 1e3:.0f} ms (median of {repeats})")


if __name__ == "__main__":
    main()
