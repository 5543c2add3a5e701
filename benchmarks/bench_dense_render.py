"""Frame times of dense label volumes in napari: the puzzle volume against napari's 3D Labels.

Run under a (virtual) display::

    scripts/with-display.sh .venv/bin/python benchmarks/bench_dense_render.py --quick

Volumes (every voxel a segment, anisotropic voxels, ids above 65535):

* ``real``: the 512^3 connectomics cutout of ``benchmarks/realdata.py`` (2,523 segments,
  40 x 32 x 32 nm voxels); skipped, with the command that rebuilds it, when missing;
* ``2k`` and ``50k``: :func:`~napari_volume_puzzle.data.dense.make_dense_segmentation`
  at 512^3 with 2,000 and 50,000 cells (plus ``n_cells // 40`` fibres), spacing
  (40, 32, 32), seed 0; the generation time is recorded.

Colours: the automatic transfer function of the volume's measured attributes
(``measure_segments(labels, spacing=...)``, ``auto_transfer_function(..., method="pca",
persistence=0.02)``: at the default 0.05 the 2K volume has one peak, at 0.02 its fibres
form a second one), its ``rgba`` as is, and one peak highlighted
(``recolor(peak_opacity=...)``: the peak holding the fewest segments at 1, the others at
0.02, so most of the volume is nearly transparent). Three views, the same colours for
both renderers (napari gets a ``DirectLabelColormap``, built beforehand):

=================  ==============================  ==========================================
view               puzzle volume                   napari Labels
=================  ==============================  ==========================================
translucent        ``mode="translucent"``, rgba    ``rendering="translucent"``, rgba
first-hit          ``mode="first_hit"``, rgba      ``rendering="iso_categorical"``, rgba
peak highlighted   ``mode="translucent"``, recolor ``rendering="translucent"``, recolor
=================  ==============================  ==========================================

A frame time is the median over ``repeats`` camera angles (turntable steps of 7 degrees
around an oblique view, the same sequence for both) of ``viewer.screenshot(canvas_only=True,
flash=False)`` right after the angle change, so every frame is drawn anew and read back;
one untimed frame precedes each view. Each volume runs in a fresh process. Also
recorded: the set-up time of ``add_puzzle_volume`` (dense index, uploads, first frame,
then the mixture pyramid, which above 2^24 voxels is built in a worker while level 0 is
drawn: frames are timed once it is in) and of napari's ``add_labels`` + first 3D frame,
and the growth of the process's resident memory (``VmRSS``; with Mesa llvmpipe textures
live in host memory) each adds, against the label volume's bytes.

Full run: 512^3 volumes, 800 x 800 canvas, 5 angles. ``--quick``: 256^3 (the real cutout's
first 256^3 corner), 3 angles. ``--volumes real,2k`` picks volumes. Figures go to
``benchmarks/results/bench_dense_render.json`` (``--json PATH``, ``--no-json``).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _bench import ROOT, Results, Timing, add_json_arguments, gl_info, median_time

SPACING = (40.0, 32.0, 32.0)
VOLUMES = ("real", "2k", "50k")
BASE_ANGLES = (15.0, -30.0, 80.0)  # napari camera angles (degrees): oblique
PERSISTENCE = 0.02


def _rss() -> int:
    """Resident memory of this process, bytes (``VmRSS`` of ``/proc/self/status``)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def _screenshot(viewer) -> np.ndarray:
    return viewer.screenshot(canvas_only=True, flash=False)


def _grow_canvas(viewer, size: int) -> tuple[int, int]:
    """Resize the window until the canvas is about ``size`` x ``size``; returns (height, width)."""
    w, h = size + 300, size + 200
    for _ in range(4):
        viewer.window.resize(w, h)
        ch, cw = _screenshot(viewer).shape[:2]
        if abs(cw - size) <= 2 and abs(ch - size) <= 2:
            break
        w, h = w + size - cw, h + size - ch
    return tuple(int(v) for v in _screenshot(viewer).shape[:2])  # type: ignore[return-value]


def _wait_for_levels(pv, timeout: float = 600.0) -> None:
    """Run the Qt event loop until the view's mixture pyramid (built in a worker when big) is in."""
    from qtpy.QtWidgets import QApplication

    app = QApplication.instance()
    t0 = time.perf_counter()
    while not pv.layer.puzzle_levels_ready:
        if time.perf_counter() - t0 > timeout:
            raise RuntimeError(f"the mixture pyramid was not ready after {timeout:.0f} s")
        app.processEvents()
        time.sleep(0.01)


def _frames(viewer, repeats: int) -> Timing:
    """Median of ``repeats`` screenshots, each after a camera angle change (one untimed first)."""
    a0, a1, a2 = BASE_ANGLES
    step = iter(range(repeats + 1))

    def frame() -> np.ndarray:
        k = next(step)
        viewer.camera.angles = (a0, a1 + 7.0 * k, a2)
        return _screenshot(viewer)

    return median_time(frame, repeats, warmup=1)


def _volumes(names: list[str], quick: bool, res: Results):
    """Yield ``(name, labels, spacing)``, one volume at a time (the previous one freed)."""
    side = 256 if quick else 512
    for name in names:
        if name == "real":
            sys.path.insert(0, str(ROOT / "benchmarks"))
            import realdata

            got = realdata.load()
            if got is None:
                print(f"real volume skipped: {realdata.rebuild_hint()}")
                continue
            labels, spacing = got
            if quick:
                labels = np.ascontiguousarray(labels[:side, :side, :side])
            yield "connectomics", labels, tuple(spacing)
        else:
            from napari_volume_puzzle.data.dense import make_dense_segmentation

            n = {"2k": 2000, "50k": 50_000}[name]
            make_dense_segmentation((16, 16, 16), 20, seed=0)  # compile (cached) outside the timing
            t0 = time.perf_counter()
            seg = make_dense_segmentation((side,) * 3, n, spacing=SPACING, seed=0)
            gen = time.perf_counter() - t0
            print(
                f"make_dense_segmentation {side}^3, {n} cells + {seg.n_fibres} fibres: {gen:.2f} s "
                f"(cells {seg.meta['seconds']['cells']:.2f} s, fibres {seg.meta['seconds']['fibres']:.2f} s)"
            )
            res.add(
                f"make_dense_segmentation {side}^3, {n} cells + {seg.n_fibres} fibres",
                gen,
                cells_s=seg.meta["seconds"]["cells"],
                fibres_s=seg.meta["seconds"]["fibres"],
            )
            labels = seg.labels
            del seg
            yield f"dense {n // 1000}K", labels, SPACING
        del labels
        gc.collect()


def _colours(labels: np.ndarray, spacing: tuple[float, ...]) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
    """Segment ids, the rgba of each view's colours, and timings of the attribute chain."""
    from napari_volume_puzzle.auto.pipeline import auto_transfer_function
    from napari_volume_puzzle.data.measure import measure_segments

    t0 = time.perf_counter()
    table = measure_segments(labels, spacing=spacing)
    t_measure = time.perf_counter() - t0
    t0 = time.perf_counter()
    auto = auto_transfer_function(table, method="pca", persistence=PERSISTENCE)
    t_auto = time.perf_counter() - t0
    counts = np.bincount(auto.peak[auto.peak >= 0], minlength=auto.n_peaks)
    top = int(np.argmin(counts))
    opacity = np.full(auto.n_peaks, 0.02)
    opacity[top] = 1.0
    highlight = auto.recolor(peak_opacity=opacity)
    info = {
        "measure_s": t_measure,
        "auto_s": t_auto,
        "n_peaks": auto.n_peaks,
        "highlighted_share": float(counts[top] / max(1, auto.segment_ids.size)),
        "peak_sizes": counts.tolist(),
    }
    return auto.segment_ids, {"rgba": auto.rgba, "highlight": highlight.rgba}, info


VIEWS = (
    # name, colours, puzzle mode, napari rendering
    ("translucent", "rgba", "translucent", "translucent"),
    ("first-hit", "rgba", "first_hit", "iso_categorical"),
    ("peak highlighted", "highlight", "translucent", "translucent"),
)


def run(names: list[str], quick: bool, size: int, repeats: int, res: Results) -> list[tuple]:
    import napari
    from napari.utils.colormaps import DirectLabelColormap

    import napari_volume_puzzle as vp

    viewer = napari.Viewer(show=True)
    canvas = _grow_canvas(viewer, size)
    viewer.dims.ndisplay = 3
    res.params.update(canvas_hw=canvas)
    res.machine.update(gl_info())
    rows = []
    try:
        for vol, labels, spacing in _volumes(names, quick, res):
            ids, colours, info = _colours(labels, spacing)
            n = int(ids.size)
            print(
                f"{vol}: {labels.shape} {labels.dtype}, {n} segments, measure {info['measure_s']:.1f} s, "
                f"auto (pca) {info['auto_s']:.1f} s, peaks {info['peak_sizes']}, the highlighted one holds "
                f"{100 * info['highlighted_share']:.0f} % of the segments"
            )
            res.add(f"{vol}: measure_segments", info["measure_s"])
            res.add(
                f"{vol}: auto_transfer_function pca",
                info["auto_s"],
                n_peaks=info["n_peaks"],
                peak_sizes=info["peak_sizes"],
                highlighted_share=info["highlighted_share"],
            )
            t0 = time.perf_counter()
            cmaps = {}
            for key, rgba in colours.items():
                d = {None: np.zeros(4, np.float32), 0: np.zeros(4, np.float32)}
                d.update(zip(ids.tolist(), np.asarray(rgba, np.float32), strict=True))
                cmaps[key] = DirectLabelColormap(color_dict=d, background_value=0)
            build = (time.perf_counter() - t0) / len(cmaps)

            # ---- napari's own 3D Labels
            gc.collect()
            rss0 = _rss()
            t0 = time.perf_counter()
            layer = viewer.add_labels(labels, scale=spacing, colormap=cmaps["rgba"], opacity=1.0)
            viewer.reset_view()
            _screenshot(viewer)
            nap_setup = time.perf_counter() - t0
            nap_rss = _rss() - rss0
            nap = {}
            for view, key, _mode, rendering in VIEWS:
                layer.colormap = cmaps[key]
                layer.rendering = rendering
                nap[view] = _frames(viewer, repeats)

            # ---- the puzzle volume on the same layer
            gc.collect()
            rss0 = _rss()
            t0 = time.perf_counter()
            pv = vp.add_puzzle_volume(viewer, layer, colors=(ids, colours["rgba"]))
            _screenshot(viewer)
            first = time.perf_counter() - t0
            _wait_for_levels(pv)  # big volumes build the mixture pyramid in a worker
            _screenshot(viewer)
            setup = time.perf_counter() - t0
            pv_rss = _rss() - rss0
            ours = {}
            for view, key, mode, _rendering in VIEWS:
                pv.set_colors(ids, colours[key])
                pv.mode = mode
                ours[view] = _frames(viewer, repeats)
            pv.remove()
            viewer.layers.remove(layer)
            del layer, pv
            gc.collect()

            mb = labels.nbytes / 2**20
            print(
                f"  set-up: add_puzzle_volume {setup:.1f} s (first frame after {first:.1f} s, then the "
                f"pyramid), +{pv_rss / 2**20:.0f} MiB RSS; napari add_labels + "
                f"first frame {nap_setup:.1f} s, +{nap_rss / 2**20:.0f} MiB RSS; labels {mb:.0f} MiB; "
                f"napari colormap build {build:.2f} s"
            )
            res.add(
                f"{vol}: add_puzzle_volume set-up",
                setup,
                baseline="napari add_labels + first 3D frame",
                baseline_value=nap_setup,
                direct_colormap_build_s=build,
                first_frame_s=first,
                note="until the mixture pyramid (a worker above 2^24 voxels) is drawn; first_frame_s: level 0 drawn",
            )
            res.add(
                f"{vol}: RSS growth of add_puzzle_volume",
                pv_rss / 2**20,
                unit="MiB",
                baseline="napari add_labels + first 3D frame",
                baseline_value=nap_rss / 2**20,
                labels_mib=mb,
            )
            for view, _key, _mode, rendering in VIEWS:
                res.add(
                    f"{vol} ({n} segments): {view} frame",
                    ours[view],
                    baseline=f"napari 3D Labels ({rendering})",
                    baseline_value=nap[view],
                )
                rows.append((vol, n, view, ours[view].wall, nap[view].wall))
            rows.append((vol, n, "set-up", setup, nap_setup))
            rows.append((vol, n, "RSS MiB", pv_rss / 2**20, nap_rss / 2**20))
    finally:
        viewer.close()
    return rows


def _in_child(name: str, args: argparse.Namespace, repeats: int, res: Results) -> list[tuple]:
    """Run one volume in a fresh process (so that its memory figures start from a clean heap)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "child.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", name, "--repeats", str(repeats)]
        cmd += ["--window", str(args.window), "--json", str(out)] + (["--quick"] if args.quick else [])
        subprocess.run(cmd, check=True)
        doc = json.loads(out.read_text())
    res.figures.extend(doc["figures"])
    res.machine.update({k: v for k, v in doc["machine"].items() if k.startswith("gl_")})
    if "canvas_hw" in doc["params"]:
        res.params["canvas_hw"] = doc["params"]["canvas_hw"]
    return [tuple(r) for r in doc["params"].get("rows", [])]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)  # one volume, in this process
    parser.add_argument("--quick", action="store_true", help="256^3 volumes, 3 angles")
    parser.add_argument("--volumes", default=",".join(VOLUMES), help=f"comma-separated subset of {VOLUMES}")
    parser.add_argument("--repeats", type=int, default=None, help="camera angles per view (default 5, quick 3)")
    parser.add_argument("--window", type=int, default=800, help="canvas side in pixels (default 800)")
    add_json_arguments(parser)
    args = parser.parse_args(argv)
    names = [v.strip() for v in args.volumes.split(",") if v.strip()]
    bad = [v for v in names if v not in VOLUMES]
    if bad:
        parser.error(f"unknown volumes {bad}; choose from {VOLUMES}")
    repeats = args.repeats or (3 if args.quick else 5)
    logging.basicConfig(level=logging.WARNING)
    res = Results(
        "bench_dense_render",
        {"quick": args.quick, "volumes": names, "repeats": repeats, "window": args.window, "spacing": SPACING},
        extra_packages=("napari", "vispy"),
    )
    if args.child is not None:  # one volume, figures to --json for the parent
        res.params["rows"] = run([args.child], args.quick, args.window, repeats, res)
        res.write(args)
        return
    rows = []
    for name in names:
        rows.extend(_in_child(name, args, repeats, res))
    print(f"\nmedian of {repeats} camera angles, {args.window} x {args.window} canvas; ratio = napari / puzzle")
    print(f"{'volume':>14} {'segments':>9} {'view':>17} {'puzzle':>10} {'napari':>10} {'ratio':>7}")
    for vol, n, view, ours, nap in rows:
        if view == "RSS MiB":
            print(f"{vol:>14} {n:>9d} {view:>17} {ours:>7.0f}MiB {nap:>7.0f}MiB")
        elif view == "set-up":
            print(f"{vol:>14} {n:>9d} {view:>17} {ours:>9.2f}s {nap:>9.2f}s {nap / ours:>6.2f}x")
        else:
            print(f"{vol:>14} {n:>9d} {view:>17} {ours * 1e3:>8.0f}ms {nap * 1e3:>8.0f}ms {nap / ours:>6.2f}x")
    res.write(args)


if __name__ == "__main__":
    main()
