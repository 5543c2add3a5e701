"""Make the screenshots of the user guide (run under a display: ``scripts/with-display.sh``).

    scripts/with-display.sh .venv/bin/python docs/make_screenshots.py

Writes ``docs/images/puzzle.png`` (the demo's montage: the automatic transfer function on
the synthetic puzzle, each peak highlighted in turn) and ``docs/images/widget.png``
(the dock widget after a run on the sample data) and ``docs/images/levels.png`` (the
fibre puzzle through the custom visual at full resolution, at a coarse mixture level, and
mode-downsampled to the same level: thin fibres vanish from the mode volume only).
``tabs`` writes ``docs/images/tab_automatic.png``, ``tab_1d.png`` and ``tab_2d.png``: the
dock on each tab after a run on the sample, with a lasso selection and a picked segment.
``patterns`` writes ``docs/images/patterns.png``: the pattern finder's list on a sphere
puzzle with decoys, its first pattern applied and highlighted in 3D.

``cli``, ``scripting`` and ``cluster`` run the examples of ``docs/cli.md``,
``docs/scripting.md`` and ``docs/cluster.md`` on the vendored volumes of ``tests/data``
(``docs/examples.py``), write what they printed into the pages and make their pictures
(``docs/images/cli_*.png``, ``scripting.png``, ``cluster.png``). ``cli`` and ``cluster``
run without a display (in a child process with no ``DISPLAY``), as on a cluster node, so
the pages show the off-screen backend a headless machine gets.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
IMAGES = HERE / "images"
REPO = HERE.parent


def puzzle() -> None:
    from napari_volume_puzzle.cli import main

    main(["demo", "--output", str(IMAGES / "puzzle.png"), "--width", "900", "--height", "640"])
    (IMAGES / "puzzle.json").unlink(missing_ok=True)


def _sample_viewer(layer_data=None, size=(1500, 950)):
    """A shown viewer with a Labels layer (``layer_data``: napari's ``(data, kwargs, kind)``;
    default the sphere puzzle sample) and the dock widget on it."""
    import napari

    from napari_volume_puzzle._napari._private import resize_window
    from napari_volume_puzzle._napari.sample_data import sphere_puzzle_sample
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    viewer = napari.Viewer(show=True, title="Volume Puzzle")
    resize_window(viewer, *size)
    data, kwargs, _ = layer_data or sphere_puzzle_sample()[0]
    layer = viewer.add_labels(data, **kwargs)
    w = VolumePuzzleWidget(viewer)
    viewer.window.add_dock_widget(w, name="Volume Puzzle", area="right")
    w.select_layer(layer)
    return viewer, w


def widget() -> None:
    import imageio.v3 as iio
    from qtpy.QtWidgets import QApplication

    viewer, w = _sample_viewer()
    try:
        w.renderer_check.setChecked(True)  # the plugin's label-volume renderer
        w.run()
        t0 = time.perf_counter()
        while w.busy and time.perf_counter() - t0 < 300:
            QApplication.processEvents()
            time.sleep(0.05)
        # fade the three background peaks, as a user would with the sliders
        counts = {p: int((w.result.peak == p).sum()) for p in range(w.result.n_peaks)}
        for p in sorted(counts, key=counts.get, reverse=True)[:-1]:
            w.set_peak_opacity(p, 0.02)
        viewer.dims.ndisplay = 3
        for _ in range(40):
            QApplication.processEvents()
            time.sleep(0.05)
        iio.imwrite(IMAGES / "widget.png", viewer.screenshot(canvas_only=False, flash=False))
    finally:
        viewer.close()


def _settle(seconds: float) -> None:
    from qtpy.QtWidgets import QApplication

    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        QApplication.processEvents()
        time.sleep(0.02)


def tabs() -> None:
    import numpy as np
    from qtpy.QtWidgets import QApplication, QScrollArea

    from napari_volume_puzzle.selection import points_in_polygon

    viewer, w = _sample_viewer()
    try:
        w.method_combo.setCurrentText("pca")
        w.run()
        t0 = time.perf_counter()
        while (w.busy or w.result is None) and time.perf_counter() - t0 < 300:
            QApplication.processEvents()
            time.sleep(0.05)
        r = w.result
        # a lasso around the largest peak's points, as a user would draw it
        x0, x1, y0, y1 = r.density.extent
        u, v = (r.embedding[:, 0] - x0) / (x1 - x0), (r.embedding[:, 1] - y0) / (y1 - y0)
        big = int(np.argmax(np.bincount(r.peak[r.peak >= 0])))
        cu, cv = np.nanmedian(u[r.peak == big]), np.nanmedian(v[r.peak == big])
        ang = np.linspace(0, 2 * np.pi, 40)
        lasso = np.column_stack([cu + 0.12 * np.cos(ang), cv + 0.1 * np.sin(ang)])
        w.select_ids(r.segment_ids[points_in_polygon(u, v, lasso)])
        w.pick_segment(int(r.segment_ids[np.flatnonzero(r.peak == big)[0]]))
        w.sigma_editor.value = [(0, 0.05), (0.5, 0.35), (1, 1)]
        w.opacity1d.value = [(0, 0.2), (0.45, 1.0), (0.7, 0.1), (1, 0.6)]
        scroll = w.findChild(QScrollArea)
        scroll.setWidgetResizable(False)  # the page at its own height, as a user scrolls it
        content = scroll.widget()
        for index, name in ((0, "automatic"), (1, "1d"), (2, "2d")):
            w.tabs.setCurrentIndex(index)
            _settle(1.0)
            content.resize(content.width(), content.sizeHint().height())
            _settle(0.5)
            content.grab().save(str(IMAGES / f"tab_{name}.png"))
    finally:
        viewer.close()


def patterns() -> None:
    """The pattern finder on a sphere puzzle whose strongest clusters (two decoys) carry no
    pattern: the list of patterns found, the first applied, its peak highlighted in 3D."""
    import imageio.v3 as iio
    from qtpy.QtCore import QPoint
    from qtpy.QtWidgets import QScrollArea

    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari.sample_data import puzzle_layer_data

    pz = vp.make_sphere_puzzle(grid=16, shape=128, n_attributes=6, decoys=2, seed=0)
    viewer, w = _sample_viewer(puzzle_layer_data(pz, "spheres with decoys")[0], size=(1500, 1000))
    try:
        w.method.value = "pca"
        w.find_patterns()
        t0 = time.perf_counter()
        while (w.busy or not w.patterns) and time.perf_counter() - t0 < 300:
            _settle(0.05)
        w.apply_pattern(0)
        best = w.patterns[0]
        for k in range(best.result.n_peaks):
            if k != best.peak:
                w.set_peak_opacity(k, 0.02)
        ready: list[bool] = []
        w._view.ready.connect(lambda *_: ready.append(True))
        viewer.dims.ndisplay = 3
        t0 = time.perf_counter()
        while not ready and time.perf_counter() - t0 < 120:  # the custom view is prepared in a worker
            _settle(0.1)
        _settle(2.0)
        scroll = w.findChild(QScrollArea)
        top = w.auto.patterns.mapTo(scroll.widget(), QPoint(0, 0)).y()
        scroll.verticalScrollBar().setValue(top - 40)  # the list in view, as a user scrolls to it
        scroll.horizontalScrollBar().setValue(0)
        _settle(0.5)
        iio.imwrite(IMAGES / "patterns.png", viewer.screenshot(canvas_only=False, flash=False))
    finally:
        viewer.close()


def levels() -> None:
    import imageio.v3 as iio
    import numpy as np
    from vispy import scene

    import napari_volume_puzzle as vp
    from napari_volume_puzzle.cli import _tile
    from napari_volume_puzzle.render import LabelVolume

    pz = vp.make_fibre_puzzle(shape=128, n_fibres=500, diameter=(2.0, 4.0), seed=1)
    pyr = vp.build_mixture_pyramid(pz.labels, n_levels=4)
    family = np.array([[0.9, 0.3, 0.2, 0.6], [0.2, 0.8, 0.3, 0.6], [0.3, 0.4, 1.0, 0.6]], np.float32)
    ids = pz.features["label"].to_numpy().astype(np.uint64)
    colors = np.zeros((pyr.dense.n + 1, 4), np.float32)
    colors[pyr.dense.lookup(ids)] = family[np.asarray(pz.truth) % 3]
    factor = 4
    mode = vp.mode_downsample(pyr.dense.index, factor)

    panels = []
    for caption, index, levels, level, scale in (
        ("level 0 (every voxel)", pyr.dense.index, pyr.levels, 0, 1),
        (f"mixture level 2 (1/{factor} per axis): thin fibres blend in", pyr.dense.index, pyr.levels, 2, 1),
        (f"mode downsampling by {factor}: thin fibres vanish", mode, None, 0, factor),
    ):
        canvas = scene.SceneCanvas(size=(420, 420), show=True, bgcolor="black")
        view = canvas.central_widget.add_view()
        view.camera = scene.TurntableCamera(fov=0, elevation=25, azimuth=35)
        LabelVolume(index, colors, levels, parent=view.scene, level=level)
        side = 128 / scale  # same framing for the downsampled volume
        view.camera.set_range(x=(0, side), y=(0, side), z=(0, side))
        panels.append((canvas.render(), caption))
        canvas.close()
    iio.imwrite(IMAGES / "levels.png", _tile(panels))


def _run_page(name: str) -> Path:
    """Run docs/<name>.md in a fresh folder (kept until the process ends); returns the folder."""
    sys.path.insert(0, str(HERE))
    import examples

    folder = Path(tempfile.mkdtemp(prefix=f"docs-{name}-"))
    examples.run_page(HERE / f"{name}.md", examples.workdir_with_data(folder, REPO), update=True)
    return folder


def _headless(target: str) -> None:
    """Run ``target`` of this script in a child process without a display."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    subprocess.run([sys.executable, __file__, f"_{target}"], env=env, check=True)


def _scatter(frame, size=(480, 360)):
    """The embedding of a result table, each point in its segment's colour, peaks numbered."""
    import numpy as np
    from PIL import Image, ImageDraw

    w, h = size
    xy = frame[["embedding_x", "embedding_y"]].to_numpy()
    ok = np.isfinite(xy).all(axis=1)
    lo, hi = xy[ok].min(axis=0), xy[ok].max(axis=0)
    pad = 36
    px = pad + (xy[:, 0] - lo[0]) / max(hi[0] - lo[0], 1e-12) * (w - 2 * pad)
    py = h - pad - (xy[:, 1] - lo[1]) / max(hi[1] - lo[1], 1e-12) * (h - 2 * pad)
    img = Image.new("RGB", (w, h), (16, 16, 16))
    draw = ImageDraw.Draw(img)
    rgb = (frame[["red", "green", "blue"]].to_numpy() * 255).astype(int)
    for x, y, c, good in zip(px, py, rgb, ok):
        if good:
            draw.ellipse((x - 5, y - 5, x + 5, y + 5), fill=tuple(c), outline=(230, 230, 230))
    for p in sorted(set(frame["peak"]) - {-1}):
        sel = (frame["peak"] == p).to_numpy() & ok
        draw.text((px[sel].mean() + 10, py[sel].min() - 16), f"peak {p}", fill=(230, 230, 230))
    draw.text((8, h - 18), "embedding x", fill=(180, 180, 180))
    draw.text((8, 6), "embedding y", fill=(180, 180, 180))
    return np.asarray(img)


def _by_attribute(folder: Path, column: str) -> None:
    """The vendored cells coloured by a measured attribute (viridis), as cli_measure.png."""
    import imageio.v3 as iio
    import numpy as np
    import pandas as pd
    from vispy.color import get_colormap

    from napari_volume_puzzle.render import render_labels

    table = pd.read_csv(folder / "cells.csv")
    values = table[column].to_numpy()
    t = (values - values.min()) / max(np.ptp(values), 1e-12)
    rgba = np.asarray(get_colormap("viridis").map(t), dtype=np.float32)
    rgba[:, 3] = 0.6
    labels = np.load(REPO / "tests" / "data" / "plantseg_1135_mini.npz")["labels"]
    picture = render_labels(labels, table["label"].to_numpy(), rgba, size=(480, 360), spacing=(0.284, 0.127, 0.127))
    iio.imwrite(IMAGES / "cli_measure.png", picture)


def _cli() -> None:
    import imageio.v3 as iio
    import pandas as pd

    from napari_volume_puzzle.cli import _tile

    folder = _run_page("cli")
    _by_attribute(folder, "sphericity")
    iio.imwrite(IMAGES / "cli_solve.png", _scatter(pd.read_csv(folder / "cells-result.csv")))
    panels = [
        (iio.imread(folder / "cells.png"), "all peaks (translucent)"),
        (iio.imread(folder / "cells-peak1.png"), "--highlight 1"),
        (iio.imread(folder / "cells-peak1-surface.png"), "--highlight 1 --mode first-hit"),
    ]
    iio.imwrite(IMAGES / "cli_render.png", _tile(panels))
    frames = sorted((folder / "turntable").glob("frame_*.png"))
    iio.imwrite(IMAGES / "cli_turntable.png", _tile([(iio.imread(f), f.name) for f in frames[::2]], columns=4))
    neurons = [
        (iio.imread(folder / "neurons.png"), "--mode first-hit"),
        (iio.imread(folder / "neurons-peak1.png"), "--highlight 1 --others-opacity 0.01"),
    ]
    iio.imwrite(IMAGES / "cli_neurons.png", _tile(neurons))
    shutil.rmtree(folder)


def _cluster() -> None:
    folder = _run_page("cluster")
    shutil.copy(folder / "cells.png", IMAGES / "cluster.png")
    shutil.rmtree(folder)


def cli() -> None:
    _headless("cli")


def cluster() -> None:
    _headless("cluster")


def scripting() -> None:
    folder = _run_page("scripting")
    shutil.copy(folder / "cells.png", IMAGES / "scripting.png")
    shutil.rmtree(folder)


if __name__ == "__main__":
    IMAGES.mkdir(exist_ok=True)
    which = sys.argv[1:] or ["puzzle", "widget", "tabs", "patterns", "levels", "cli", "scripting", "cluster"]
    for name in which:
        globals()[name]()
        if not name.startswith("_"):
            print(f"wrote the pictures of {name}")
