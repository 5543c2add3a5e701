"""Benchmark the label-volume visual against napari's own 3D Labels rendering.

Run under a (virtual) display, e.g.::

    xvfb-run -a -s "-screen 0 1280x1024x24" python benchmarks/bench_render.py --quick

Prints two tables (median of a few repeats, same process, same GL driver):

1. Recolour latency: a new per-segment colour table until the frame is drawn.
   Ours: ``set_colors`` + ``canvas.render()`` (draw + read-back).  Baseline: napari
   ``layer.colormap = DirectLabelColormap(...)`` + ``viewer.screenshot()`` on the
   same labels (the colormap object is built beforehand and reported apart).
2. Frame time of a full volume view (orthographic, rays along the first axis,
   the volume filling the canvas).  Ours in translucent mode (opaque segments,
   translucent alpha 0.1 per voxel, and alpha 0.1 with 90 % or 99 % of the
   segments faded to alpha 0) and first-hit mode; baseline napari 3D Labels with its default
   rendering (``viewer.screenshot()``; both read pixels back).

``--before REV`` also times the visual as it was at git revision ``REV`` (its
``render`` package is extracted into a temporary directory and imported as
``render_before``), in the same process, for before/after figures.

Full run: recolour at 1e4, 1e5, 1e6 segments on 128^3; frames at 256^3 and 512^3 on
800 x 800 pixels.  ``--quick``: 64^3 / 1e3 and 1e4 segments; frames at 128^3 on
400 x 400 pixels. Figures go to ``benchmarks/results/bench_render.json`` (``--json PATH``,
``--no-json``).
"""

from __future__ import annotations

import argparse
import gc
import importlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _bench import Results, add_json_arguments, gl_info, median_time


def _median_time(fn, repeats: int) -> float:
    """Median wall seconds of ``repeats`` calls."""
    return median_time(fn, repeats).wall


def _labels_with_n_segments(shape, n, seed):
    """Exactly ``n`` segments (ids 1..n) in small random pieces, no background."""
    rng = np.random.default_rng(seed)
    size = int(np.prod(shape))
    if n * 8 <= size:
        # blocks of 2x2x2 voxels, then shuffled block labels
        bshape = tuple(s // 2 for s in shape)
        nb = int(np.prod(bshape))
        lab = (np.arange(nb) % n + 1)[rng.permutation(nb)].reshape(bshape)
        lab = np.kron(lab, np.ones((2, 2, 2), np.int64))
    else:
        lab = (np.arange(size) % n + 1)[rng.permutation(size)].reshape(shape)
    return lab.astype(np.uint32)


def _blocky_labels(shape, n, block, seed, background=0.3):
    """Random labels 1..n on blocks of ``block^3`` voxels, a fraction of background blocks."""
    rng = np.random.default_rng(seed)
    bshape = tuple(-(-s // block) for s in shape)
    lab = rng.integers(1, n + 1, size=bshape).astype(np.uint32)
    lab[rng.random(bshape) < background] = 0
    out = np.repeat(np.repeat(np.repeat(lab, block, 0), block, 1), block, 2)
    return np.ascontiguousarray(out[: shape[0], : shape[1], : shape[2]])


def _sphere_labels(shape, radius=5, spacing=16):
    """Balls of ``radius`` voxels centred on a ``spacing`` grid, one id each (sphere-puzzle-like)."""
    cells = tuple(-(-s // spacing) for s in shape)
    ids = np.arange(1, int(np.prod(cells)) + 1, dtype=np.uint32).reshape(cells)
    out = np.repeat(np.repeat(np.repeat(ids, spacing, 0), spacing, 1), spacing, 2)
    out = np.ascontiguousarray(out[: shape[0], : shape[1], : shape[2]])
    r = [(np.arange(s) % spacing - spacing // 2) ** 2 for s in shape]
    ball = (r[0][:, None, None] + r[1][None, :, None] + r[2][None, None, :]) <= radius * radius
    out[~ball] = 0
    return out, int(ids.size)


def _random_table(n, seed, alpha):
    rng = np.random.default_rng(seed)
    t = rng.random((n + 1, 4)).astype(np.float32)
    t[:, 3] = alpha
    t[0] = 0
    return t


def _napari_colormap(table):
    from napari.utils.colormaps import DirectLabelColormap

    color_dict = {i: tuple(map(float, table[i])) for i in range(1, table.shape[0])}
    color_dict[0] = (0.0, 0.0, 0.0, 0.0)
    color_dict[None] = (0.0, 0.0, 0.0, 0.0)
    return DirectLabelColormap(color_dict=color_dict)


def _faded_table(n, seed, alpha, fraction):
    """Like :func:`_random_table` with a random ``fraction`` of segments at alpha 0."""
    t = _random_table(n, seed, alpha)
    rng = np.random.default_rng(seed + 1000)
    t[1:][rng.random(n) < fraction, 3] = 0.0
    return t


def _load_before(rev):
    """Import the ``render`` package of git revision ``rev`` as ``render_before``."""
    root = Path(__file__).resolve().parents[1]
    sub = "src/napari_volume_puzzle/render"
    names = subprocess.run(
        ["git", "ls-tree", "--name-only", f"{rev}:{sub}"], cwd=root, check=True, capture_output=True, text=True
    ).stdout.split()
    tmp = Path(tempfile.mkdtemp(prefix="bench_render_"))
    pkg = tmp / "render_before"
    pkg.mkdir()
    for name in names:
        blob = subprocess.run(["git", "show", f"{rev}:{sub}/{name}"], cwd=root, check=True, capture_output=True).stdout
        (pkg / name).write_bytes(blob)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("render_before.visual")


class Ours:
    """Our visual on a plain vispy canvas with an orthographic fit along axis 0."""

    def __init__(self, size):
        from vispy import scene

        self.canvas = scene.SceneCanvas(size=size, show=True, bgcolor="black", keys=None)
        self.size = size
        self.vis = None

    def show(self, index, table, module=None, **kw):
        from vispy.visuals.transforms import STTransform

        if module is None:
            from napari_volume_puzzle.render import LabelVolume
        else:
            LabelVolume = module.LabelVolume

        if self.vis is not None:
            self.vis.parent = None
            self.vis = None
            gc.collect()
        self.vis = LabelVolume(index, table, parent=self.canvas.scene, **kw)
        z, y, x = index.shape
        s = min(self.size) / max(x, y)
        self.vis.transform = STTransform(scale=(s, s, 1.6 / z), translate=(s / 2, s / 2, -0.8 + 0.8 / z))
        self.canvas.render()  # upload + compile outside the timings

    def render(self):
        return self.canvas.render()


class Napari:
    def __init__(self, size):
        import napari

        self.viewer = napari.Viewer(show=True)
        self.layer = None
        # grow the window until the canvas has (about) the requested size
        w, h = size[0] + 300, size[1] + 200
        for _ in range(4):
            self.viewer.window.resize(w, h)
            ch, cw = self.canvas_size()
            if abs(cw - size[0]) <= 2 and abs(ch - size[1]) <= 2:
                break
            w, h = w + size[0] - cw, h + size[1] - ch

    def show(self, labels):
        if self.layer is not None:
            self.viewer.layers.remove(self.layer)
            self.layer = None
            gc.collect()
        self.layer = self.viewer.add_labels(labels)
        self.viewer.dims.ndisplay = 3
        self.viewer.reset_view()
        self.render()

    def render(self):
        return self.viewer.screenshot(canvas_only=True, flash=False)

    def canvas_size(self):
        return self.render().shape[:2]


def bench_recolour(ours, nap, shape, counts, repeats, res):
    print(f"\n== recolour latency, labels {shape} (median of {repeats}) ==")
    print("ours = set_colors + frame; napari = colormap assignment + screenshot; ratio = napari / ours")
    print(f"{'segments':>9} {'ours ms':>9} {'napari ms':>10} {'ratio':>8} {'napari cmap build ms':>21}")
    for n in counts:
        labels = _labels_with_n_segments(shape, n, seed=n)
        tables = [_random_table(n, seed=k, alpha=0.3) for k in range(repeats + 1)]
        ours.show(labels, tables[0])
        it = iter(tables[1:])
        t_ours = _median_time(lambda: (ours.vis.set_colors(next(it)), ours.render()), repeats)
        t_set = _median_time(lambda: ours.vis.set_colors(tables[0]), repeats)
        # tables with a different 90 % of the segments at alpha 0 each time: the
        # block visibility changes, so the block texture is recomputed (and re-sent)
        fit = iter([_faded_table(n, seed=100 + k, alpha=0.3, fraction=0.9) for k in range(repeats)])
        t_fade = _median_time(lambda: ours.vis.set_colors(next(fit)), repeats)
        ours.render()
        ours.vis.set_colors(tables[0])  # back to all segments visible for the frame alone
        ours.render()  # flush the queued uploads before the visual may be dropped
        t_frame = _median_time(ours.render, repeats)
        nap.show(labels)
        nrep = repeats if n <= 10**5 else 1
        t0 = time.perf_counter()
        cmaps = [_napari_colormap(tables[k]) for k in range(nrep)]
        t_build = (time.perf_counter() - t0) / nrep
        cit = iter(cmaps)

        def napari_recolour():
            nap.layer.colormap = next(cit)
            nap.render()

        t_nap = _median_time(napari_recolour, nrep)
        print(
            f"{n:>9d} {1e3 * t_ours:>9.1f} {1e3 * t_nap:>10.1f} {t_nap / t_ours:>7.1f}x {1e3 * t_build:>21.1f}"
            f"   (ours: set_colors alone {1e3 * t_set:.1f} ms, {1e3 * t_fade:.1f} ms when 90 % fade to"
            f" alpha 0; frame alone {1e3 * t_frame:.1f} ms)"
        )
        res.add(
            f"recolour {shape[0]}^3, {n} segments: set_colors + frame",
            t_ours,
            baseline="napari DirectLabelColormap assignment + screenshot",
            baseline_value=t_nap,
            napari_cmap_build_s=t_build,
        )
        res.add(f"recolour {shape[0]}^3, {n} segments: set_colors alone", t_set)
        res.add(f"recolour {shape[0]}^3, {n} segments: set_colors, 90 % fade to alpha 0", t_fade)
        res.add(f"recolour {shape[0]}^3, {n} segments: frame alone", t_frame)


def bench_frames(ours, nap, shapes, repeats, canvas_px, res, before=None, volume="blocky"):
    print(f"\n== frame time, {canvas_px} canvas, rays along axis 0 (median of {repeats}) ==")
    print(f"{'volume':>9} {'variant':>36} {'ms':>9} {'vs napari':>10}")
    versions = [("ours", None)] + ([("before", before)] if before is not None else [])
    for side in shapes:
        shape = (side, side, side)
        if volume == "spheres":
            labels, n_seg = _sphere_labels(shape)
        else:
            labels, n_seg = _blocky_labels(shape, n=5000, block=8, seed=side), 5000
        nap.show(labels)
        t_nap = _median_time(nap.render, repeats)
        print(f"{side:>6}^3 {volume + ': napari 3D labels (default)':>36} {1e3 * t_nap:>9.1f} {'1.00x':>10}")
        for name, alpha, faded, mode in (
            ("translucent, opaque", 1.0, 0.0, "translucent"),
            ("translucent, a=0.1", 0.1, 0.0, "translucent"),
            ("translucent, a=0.1, 90% a=0", 0.1, 0.9, "translucent"),
            ("translucent, a=0.1, 99% a=0", 0.1, 0.99, "translucent"),
            ("first_hit", 1.0, 0.0, "first_hit"),
        ):
            table = _faded_table(n_seg, seed=1, alpha=alpha, fraction=faded)
            for who, module in versions:
                ours.show(labels, table, module=module, mode=mode)
                t = _median_time(ours.render, repeats)
                label = f"{who} {name}"
                print(f"{side:>6}^3 {label:>36} {1e3 * t:>9.1f} {t / t_nap:>9.2f}x")
                res.add(
                    f"frame {volume} {side}^3: {label}",
                    t,
                    baseline="napari 3D labels (default)",
                    baseline_value=t_nap,
                )
        ours.vis.parent = None
        ours.vis = None
        del labels
        gc.collect()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small, fast run")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--skip-recolour", action="store_true")
    ap.add_argument("--skip-frames", action="store_true")
    ap.add_argument(
        "--volume",
        choices=("blocky", "spheres"),
        default="blocky",
        help="frame volume: 8^3 blocks of 5000 labels with 30%% background blocks, or "
        "balls of radius 5 on a 16-voxel grid (sphere-puzzle-like)",
    )
    ap.add_argument(
        "--before", metavar="REV", default=None, help="also time the render package of this git revision (frames only)"
    )
    add_json_arguments(ap)
    args = ap.parse_args(argv)
    repeats = args.repeats or (3 if args.quick else 5)

    # napari first: it creates the Qt application that vispy then reuses
    frame_px = (400, 400) if args.quick else (800, 800)
    nap = Napari(frame_px)
    from vispy import app

    app.use_app("pyqt6")
    got = nap.canvas_size()  # (height, width) the window manager gave napari's canvas
    size = (int(got[1]), int(got[0]))
    print(f"asked for a {frame_px} canvas; napari's is {size} (width, height); ours uses the same")
    ours = Ours(size)
    ours.canvas.render()
    res = Results(
        "bench_render",
        {"quick": args.quick, "repeats": repeats, "canvas": size, "volume": args.volume, "before": args.before},
        extra_packages=("napari", "vispy"),
    )
    res.machine.update(gl_info())
    if not args.skip_recolour:
        if args.quick:
            bench_recolour(ours, nap, (64, 64, 64), [10**3, 10**4], repeats, res)
        else:
            bench_recolour(ours, nap, (128, 128, 128), [10**4, 10**5, 10**6], repeats, res)
    if not args.skip_frames:
        shapes = [128] if args.quick else [256, 512]
        before = _load_before(args.before) if args.before else None
        bench_frames(ours, nap, shapes, repeats, size, res, before, args.volume)
    nap.viewer.close()
    ours.canvas.close()
    res.write(args)


if __name__ == "__main__":
    main()
