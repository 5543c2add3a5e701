"""Make the screenshots of the user guide (run under a display: ``scripts/with-display.sh``).

    scripts/with-display.sh .venv/bin/python docs/make_screenshots.py

Writes ``docs/images/puzzle.png`` (the demo's montage: the automatic transfer function on
the synthetic puzzle, each peak highlighted in turn) and ``docs/images/widget.png``
(the dock widget after a run on the sample data).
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
    from napari_volume_puzzle._napari.widget import VolumePuzzleWidget

    viewer = napari.Viewer(show=True, title="Volume Puzzle")
    try:
        resize_window(viewer, 1500, 950)
        (data, kwargs, _), = sphere_puzzle_sample()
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


if __name__ == "__main__":
    IMAGES.mkdir(exist_ok=True)
    which = sys.argv[1:] or ["puzzle", "widget"]
    for name in which:
        globals()[name]()
        print(f"wrote {IMAGES / (name + '.png')}")
