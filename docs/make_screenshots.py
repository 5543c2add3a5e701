"""Make the screenshots of the user guide (run under a display: ``scripts/with-display.sh``).

    scripts/with-display.sh .venv/bin/python docs/make_screenshots.py

Writes ``docs/images/puzzle.png`` (the demo's montage: the automatic transfer function on
the synthetic puzzle, each peak highlighted in turn) and ``docs/images/widget.png``
(the dock widget after a run on the sample data) and ``docs/images/levels.png`` (the
fibre puzzle through the custom visual at full resolution, at a coarse mixture level, and
mode-downsampled to the same level: thin fibres vanish from the mode volume only).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
IMAGES = HERE / "images"


def puzzle() -> None:
    from napari_volume_puzzle.cli import main

    main(["demo", "--output", str(IMAGES / "puzzle.png"), "--width", "900", "--height", "640"])
    (IMAGES / "puzzle.json").unlink(missing_ok=True)


def widget() -> None:
    import imageio.v3 as iio
    import napari
    from qtpy.QtWidgets import QApplication

    from napari_volume_puzzle._napari._private import resize_window
    from napari_volume_puzzle._napari.sample_data import sphere_puzzle_sample
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    viewer = napari.Viewer(show=True, title="Volume Puzzle")
    try:
        resize_window(viewer, 1500, 950)
        ((data, kwargs, _),) = sphere_puzzle_sample()
        layer = viewer.add_labels(data, **kwargs)
        w = VolumePuzzleWidget(viewer)
        viewer.window.add_dock_widget(w, name="Volume Puzzle", area="right")
        w.select_layer(layer)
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


if __name__ == "__main__":
    IMAGES.mkdir(exist_ok=True)
    which = sys.argv[1:] or ["puzzle", "widget", "levels"]
    for name in which:
        globals()[name]()
        print(f"wrote {IMAGES / (name + '.png')}")
