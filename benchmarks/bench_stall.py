"""Main-thread stalls of the custom 3D renderer: the longest event-loop gap while it comes and goes.

A ``QTimer`` ticks every 10 ms on the main thread of a shown napari viewer; the longest
time between two ticks is how long the viewer was frozen. vispy's draws (the GL frame
itself, software rendering under Xvfb) are timed apart: each gap is also reported less
the draw time inside it (``gap_no_gl``). Scenarios, each from a viewer holding only the
label layer, in 3D:

* ``attach sync``: ``add_puzzle_volume`` (the background pyramid included, until its
  upload is drawn);
* ``attach async``: ``add_puzzle_volume_async``, until the view is drawn;
* ``widget on`` / ``widget off``: ticking and unticking the dock widget's "custom 3D
  renderer" box (ticked by default: the bench unticks it first);
* ``colours``: ``PuzzleVolume.set_colors`` of the widget's view, a third of the segments
  made invisible (the block textures change: a peak opacity dragged to 0);
* ``measure done`` / ``run done`` / ``brush`` / ``pick`` / ``widget off after a Run``
  (once, at the end): the dock widget measures the segments, then runs the automatic
  transfer function (its default parameters), each in a worker, the view shown, until the
  table is in / the colours are applied; a lasso in the embedding plot, until the
  highlighted colours are applied; a click in the middle of the 3D view, until the picked
  segment shows; then the box is unticked (the user's layer gets the colours);
* ``paint``: a 9^3 brush written into the hidden user layer (``data_setitem``), until the
  view shows the rebuilt geometry;
* ``remove``: ``PuzzleVolume.remove()`` of a shown view.

Baselines, napari alone in the same viewer: ``napari add layer`` and ``napari remove
layer`` (a small 64^3 Labels layer: napari's fixed cost of a layer coming and going,
which the view's attach and remove include) and ``napari show layer`` (the user's
volume made visible again, eye icon: napari slices and converts it anew).

The volume: the real connectomics labels at 512^3 (``benchmarks/realdata.py``; 2,523
segments), or with ``--quick`` a 128^3 synthetic one. Figures are medians of
``--repeats`` runs; the results JSON comes from ``_bench.Results``.

    scripts/with-display.sh python benchmarks/bench_stall.py [--quick] [--repeats 3]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import Results, add_json_arguments, gl_info

TICK_MS = 10


class GapMeter:
    """Longest gap between ticks of a 10 ms main-thread timer, with and without GL draws."""

    def __init__(self, scene_canvas: Any) -> None:
        from qtpy.QtCore import QTimer

        self._timer = QTimer()
        self._timer.setInterval(TICK_MS)
        self._timer.timeout.connect(self._tick)
        self._draws: list[tuple[float, float]] = []
        self._draw_start: float | None = None
        scene_canvas.events.draw.connect(self._draw_begin, position="first")
        scene_canvas.events.draw.connect(self._draw_end, position="last")
        self.frames = 0
        self.reset()

    def reset(self) -> None:
        self.gap = 0.0
        self.gap_no_gl = 0.0
        self.gl = 0.0
        self._last = time.perf_counter()
        self._draws.clear()

    def _draw_begin(self, event: Any = None) -> None:
        self._draw_start = time.perf_counter()

    def _draw_end(self, event: Any = None) -> None:
        if self._draw_start is not None:
            self._draws.append((self._draw_start, time.perf_counter()))
            self._draw_start = None
            self.frames += 1

    def _tick(self) -> None:
        now = time.perf_counter()
        gap = now - self._last
        inside = sum(min(b, now) - max(a, self._last) for a, b in self._draws if b > self._last and a < now)
        self._draws = [d for d in self._draws if d[1] > now]
        self.gap = max(self.gap, gap)
        self.gap_no_gl = max(self.gap_no_gl, gap - inside)
        self.gl = max(self.gl, inside)
        self._last = now

    def start(self) -> None:
        self.reset()
        self._timer.start()

    def stop(self) -> None:
        self._tick()
        self._timer.stop()


def run_until(cond: Any, timeout: float = 300.0) -> bool:
    """Run the Qt event loop (the real one: the meter's timer ticks) until ``cond()``."""
    from qtpy.QtCore import QEventLoop, QTimer

    loop = QEventLoop()
    t0 = time.perf_counter()
    poll = QTimer()
    poll.setInterval(5)
    ok = [False]

    def check() -> None:
        if cond():
            ok[0] = True
            loop.quit()
        elif time.perf_counter() - t0 > timeout:
            loop.quit()

    poll.timeout.connect(check)
    poll.start()
    loop.exec_()
    poll.stop()
    return ok[0]


def measure(meter: GapMeter, canvas: Any, action: Any, ready: Any) -> dict[str, float]:
    """Start the meter, run ``action`` from the event loop, wait for ``ready()`` and one frame after."""
    from qtpy.QtCore import QTimer

    meter.start()
    t0 = time.perf_counter()
    work: list[float] = []

    def timed() -> None:  # the action's own main-thread time (its slots run inside it)
        t = time.perf_counter()
        action()
        work.append(time.perf_counter() - t)

    QTimer.singleShot(0, timed)
    if not run_until(ready):
        raise SystemExit("bench_stall: timed out waiting for the scenario to finish")
    frames = meter.frames
    canvas.update()
    run_until(lambda: meter.frames > frames, timeout=60)
    meter.stop()
    return {
        "gap": meter.gap,
        "gap_no_gl": meter.gap_no_gl,
        "gl": meter.gl,
        "work": work[0] if work else float("nan"),
        "total": time.perf_counter() - t0,
    }


class SelectionActions:
    """The dock widget's selection scenarios, each measured until it shows: a lasso in the
    embedding plot (a circle around the plot's middle, 64 vertices) until the highlighted
    colours are applied, Escape's clear, and a click in the middle of the 3D view until the
    picked segment is shown."""

    def __init__(self, widget: Any, canvas: Any) -> None:
        from qtpy.QtCore import QPoint
        from qtpy.QtTest import QTest

        self.widget, self.canvas = widget, canvas
        self.applied: list[int] = []
        self.picked: list[Any] = []
        widget.colors_applied.connect(lambda: self.applied.append(1))
        widget.segment_picked.connect(self.picked.append)
        ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        self.lasso = np.column_stack([0.5 + 0.3 * np.cos(ang), 0.5 + 0.3 * np.sin(ang)])
        native = canvas.native
        self._centre = QPoint(native.width() // 2, native.height() // 2)
        QTest.mouseMove(native, self._centre)

    def _recoloured(self, meter: GapMeter, action: Any) -> dict[str, float]:
        n = len(self.applied)
        return measure(meter, self.canvas, action, lambda: len(self.applied) > n)

    def brush(self, meter: GapMeter) -> dict[str, float]:
        return self._recoloured(meter, lambda: self.widget.embedding_plot.brushed.emit(self.lasso, "replace"))

    def clear(self, meter: GapMeter) -> dict[str, float]:
        return self._recoloured(meter, self.widget.clear_selection)

    def pick(self, meter: GapMeter) -> dict[str, float]:
        from qtpy.QtCore import Qt
        from qtpy.QtTest import QTest

        k = len(self.picked)
        native = self.canvas.native

        def click() -> None:
            QTest.mouseClick(native, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, self._centre)

        return measure(meter, self.canvas, click, lambda: len(self.picked) > k)


def _volume(quick: bool) -> tuple[np.ndarray, str]:
    if quick:
        rng = np.random.default_rng(0)
        coarse = rng.integers(1, 400, (16, 16, 16)).astype(np.uint32)
        return np.kron(coarse, np.ones((8, 8, 8), np.uint32)), "128^3 synthetic, 399 segments"
    import realdata

    labels = realdata.require("bench_stall")
    return labels, f"{'x'.join(map(str, labels.shape))} connectomics, {len(np.unique(labels)) - 1} segments"


def shown_viewer(labels: Any, size: tuple[int, int], name: str = "labels", timeout: float = 120.0) -> tuple:
    """A shown 3D viewer of ``size`` with ``labels`` as a layer, its first frame drawn:
    ``(viewer, canvas, layer, meter)`` with a running :class:`GapMeter` on the canvas."""
    import napari

    from napari_volume_puzzle._napari import _private

    viewer = napari.Viewer(ndisplay=3, show=True)
    _private.resize_window(viewer, *size)
    canvas = _private.scene_canvas_of(viewer)
    layer = viewer.add_labels(labels, name=name)
    meter = GapMeter(canvas)
    run_until(lambda: meter.frames > 0 or canvas.update() or False, timeout=timeout)
    return viewer, canvas, layer, meter


def run(quick: bool, repeats: int, res: Results) -> tuple[Any, Any]:

    from napari_volume_puzzle._napari.puzzle_layer import add_puzzle_volume, add_puzzle_volume_async
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    labels, what = _volume(quick)
    viewer, canvas, layer, meter = shown_viewer(labels, (800, 600))
    res.params.update(quick=quick, repeats=repeats, volume=what, tick_ms=TICK_MS)
    res.machine.update(gl_info())
    figures: dict[str, list[dict[str, float]]] = {}

    def record(name: str, fig: dict[str, float]) -> None:
        figures.setdefault(name, []).append(fig)
        print(
            f"  {name:<14} gap {fig['gap']:7.3f} s  without GL {fig['gap_no_gl']:7.3f} s  "
            f"GL {fig['gl']:6.3f} s  total {fig['total']:6.2f} s",
            flush=True,
        )

    widget = VolumePuzzleWidget(viewer)

    def tick_on() -> dict[str, float]:
        """Tick the widget's renderer box; measured until the view is shown."""
        return measure(
            meter,
            canvas,
            lambda: widget.renderer_check.setChecked(True),
            lambda: not widget.busy and widget._puzzle is not None,
        )

    widget.renderer_check.setChecked(False)  # ticked by default: the API scenarios come first
    viewer.window.add_dock_widget(widget, name="Volume Puzzle")
    viewer.layers.selection.active = layer
    for rep in range(repeats):
        print(f"repeat {rep + 1}/{repeats} ({what})", flush=True)
        box: dict[str, Any] = {}

        small = np.zeros((64, 64, 64), np.uint32)
        small[8:40, 8:40, 8:40] = 70000
        record(
            "napari add layer",
            measure(meter, canvas, lambda: box.update(small=viewer.add_labels(small)), lambda: "small" in box),
        )
        record(
            "napari remove layer",
            measure(meter, canvas, lambda: viewer.layers.remove(box.pop("small")), lambda: "small" not in box),
        )
        layer.visible = False
        run_until(lambda: True)

        def show() -> None:
            layer.visible = True
            box["shown"] = True

        record("napari show layer", measure(meter, canvas, show, lambda: box.pop("shown", False)))
        viewer.layers.selection.active = layer

        def attach_sync() -> None:
            box["pv"] = add_puzzle_volume(viewer, layer)

        record(
            "attach sync",
            measure(meter, canvas, attach_sync, lambda: "pv" in box and box["pv"].layer.puzzle_levels_ready),
        )
        record("remove", measure(meter, canvas, lambda: box.pop("pv").remove(), lambda: "pv" not in box))

        def attach_async() -> None:
            box["pending"] = add_puzzle_volume_async(viewer, layer)

        record(
            "attach async",
            measure(meter, canvas, attach_async, lambda: "pending" in box and not box["pending"].pending),
        )
        box.pop("pending").handle.remove()
        run_until(lambda: True)

        record("widget on", tick_on())
        view = widget._puzzle
        ids = view.segment_ids
        rng = np.random.default_rng(rep)
        rgba = rng.random((ids.size, 4)).astype(np.float32)
        rgba[rng.random(ids.size) < 1 / 3, 3] = 0.0
        record("colours", measure(meter, canvas, lambda: view.set_colors(ids, rgba), lambda: True))
        before = view.segment_ids
        z, y, x = (s // 2 for s in labels.shape)
        brush = tuple(a.ravel() for a in np.mgrid[z - 4 : z + 5, y - 4 : y + 5, x - 4 : x + 5])
        record(
            "paint",
            measure(
                meter,
                canvas,
                lambda: layer.data_setitem(brush, int(ids[rep + 1])),  # a new value each repeat
                lambda: view.segment_ids is not before and not view.layer._pz_rebuilding,
            ),
        )
        record(
            "widget off",
            measure(meter, canvas, lambda: widget.renderer_check.setChecked(False), lambda: widget._puzzle is None),
        )

    # once, last: the dock widget's own work with the view shown (measuring the segments,
    # then a Run of the automatic transfer function, each in a worker, until the table is
    # in / the colours are applied), and unticking after that Run, which gives the user's
    # layer the colours (ids above 65535: napari's DirectLabelColormap, converted in the
    # main thread). Last because napari 0.9 under llvmpipe segfaults in a later draw once a
    # layer is added and removed after that (seen with this 512^3 volume, also without the
    # plugin: not at 256^3 or with 100 colours); the results are written before closing.
    print("once: the widget's measure and Run, then unticking", flush=True)
    record("widget on", tick_on())
    record(
        "measure done", measure(meter, canvas, widget.measure, lambda: not widget.busy and widget._table is not None)
    )
    applied: list[int] = []
    widget.colors_applied.connect(lambda: applied.append(1))
    record("run done", measure(meter, canvas, widget.run, lambda: not widget.busy and bool(applied)))
    actions = SelectionActions(widget, canvas)
    record("brush", actions.brush(meter))
    record("pick", actions.pick(meter))
    record(
        "widget off after a Run",
        measure(meter, canvas, lambda: widget.renderer_check.setChecked(False), lambda: widget._puzzle is None),
    )
    for name, figs in figures.items():
        med = {k: statistics.median(f[k] for f in figs) for k in figs[0]}
        res.add(
            f"longest main-thread gap: {name}",
            med["gap"],
            note="median over repeats; GL draws inside the gap included",
            gap_without_gl_s=med["gap_no_gl"],
            gl_s=med["gl"],
            total_s=med["total"],
            all_gaps_s=[f["gap"] for f in figs],
        )
    return viewer, widget


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 128^3 synthetic volume instead of the real 512^3")
    parser.add_argument("--repeats", type=int, default=3)
    add_json_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    res = Results("bench_stall", extra_packages=("napari", "vispy"))
    viewer, widget = run(args.quick, args.repeats, res)
    res.write(args)
    widget.close()
    viewer.close()


if __name__ == "__main__":
    main()
