"""The ``volume-puzzle`` command.

``volume-puzzle demo``
    Generate the paper's synthetic sphere puzzle, solve it with the automatic transfer
    function, show it in napari 3D and save a screenshot. Prints each step and its time.
``volume-puzzle solve TABLE``
    Run the automatic transfer function on an attribute table (CSV / Parquet, a ``label``
    column) and save the result (JSON) for scripts or the napari widget.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path


class _Steps:
    """Prints what was done and how long it took."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def __call__(self, what: str, seconds: float) -> None:
        print(f"  {what:<58s} {seconds:8.2f} s", flush=True)

    def total(self) -> None:
        print(f"  {'total':<58s} {time.perf_counter() - self.t0:8.2f} s", flush=True)


class UsageError(ValueError):
    """Bad input given on the command line (exit code 2)."""


def check_output(path: str | Path, what: str = "output") -> Path:
    """Fail early (before any work) when ``path`` cannot be written.

    Raises
    ------
    UsageError
        If the folder does not exist or is not writable, or ``path`` is a folder.
    """
    out = Path(path)
    folder = out.parent
    if out.is_dir():
        raise UsageError(f"{what} {out} is a folder; give a file name")
    if not folder.is_dir():
        raise UsageError(f"{what} folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{what} folder {folder} is not writable")
    if out.exists() and not os.access(out, os.W_OK):
        raise UsageError(f"{what} {out} exists and is read-only")
    return out


def _timed(steps: _Steps, what: str, fn, *args, **kwargs):
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    steps(what, time.perf_counter() - t)
    return out


def _demo(args: argparse.Namespace) -> int:

    import napari_volume_puzzle as vp
    from napari_volume_puzzle.data.synthetic import best_peak_f1

    steps = _Steps()
    print(
        f"Volume Puzzle demo: {args.grid}^3 spheres on a {args.size}^3 volume, "
        f"{args.attributes} attributes, hidden word {args.word!r}",
        flush=True,
    )
    puzzle = _timed(
        steps,
        "generate the synthetic puzzle",
        vp.make_sphere_puzzle,
        grid=args.grid,
        shape=args.size,
        n_attributes=args.attributes,
        word=args.word,
        seed=args.seed,
    )
    n = len(puzzle.features)
    print(
        f"    {n} segments, label dtype {puzzle.labels.dtype}, {int((puzzle.truth > 0).sum())} of them spell the word",
        flush=True,
    )
    table = _timed(steps, "segment table from the attributes", vp.SegmentTable.from_dataframe, puzzle.features)
    res = _timed(
        steps,
        f"automatic transfer function ({args.method})",
        vp.auto_transfer_function,
        table,
        method=args.method,
        seed=args.seed,
    )
    for stage, sec in res.timings.items():
        print(f"      {stage:<20s} {sec:8.3f} s", flush=True)
    truth = puzzle.truth_for(res.segment_ids)
    f1, word_peak = best_peak_f1(res.peak, truth)
    print(f"    {res.n_peaks} density peaks; the word falls into peak {word_peak} with F1 = {f1:.3f}", flush=True)

    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        _timed(steps, f"save the result to {out.with_suffix('.json')}", res.save, out.with_suffix(".json"))
        shot = _timed(steps, "napari 3D: all peaks, then each peak highlighted", _montage, puzzle, res, truth, args)
        _timed(steps, f"save the screenshot to {out}", _write_png, out, shot)
    steps.total()
    return 0


def _montage(puzzle, res, truth, args):
    """Screenshots of napari 3D: all peaks coloured, then each peak alone (what a user
    does in the widget: make one peak opaque and fade the others), tiled with captions."""
    import napari
    import numpy as np

    from napari_volume_puzzle._napari._private import resize_window
    from napari_volume_puzzle._napari.colors import apply_segment_colors
    from napari_volume_puzzle._napari.puzzle_layer import add_puzzle_volume

    counts = np.bincount(res.peak[res.peak >= 0], minlength=res.n_peaks)
    order = np.argsort(-counts)[: args.max_panels - 1]
    word = truth > 0
    viewer = napari.Viewer(show=True, title="Volume Puzzle")
    panels = []
    try:
        resize_window(viewer, args.width, args.height)
        layer = viewer.add_labels(puzzle.labels, name="sphere puzzle", features=puzzle.features)
        viewer.dims.ndisplay = 3
        # napari >= 0.9 keeps the camera on viewer.scene; older versions on the viewer
        camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera
        camera.angles = tuple(args.angles)
        viewer.reset_view()
        if args.renderer == "custom":
            volume = add_puzzle_volume(viewer, layer, colors=(res.segment_ids, res.rgba))
            if volume.fallback_reason:
                print(f"    custom renderer unavailable ({volume.fallback_reason}): napari's own", flush=True)

            def paint(ids, rgba):
                volume.set_colors(ids, rgba)
        else:

            def paint(ids, rgba):
                apply_segment_colors(layer, ids, rgba)

        paint(res.segment_ids, res.rgba)
        panels.append((viewer.screenshot(canvas_only=True, flash=False), f"automatic TF: {res.n_peaks} peaks"))
        for p in order:
            alphas = np.where(np.arange(res.n_peaks) == p, 1.0, args.background_opacity)
            shown = res.recolor(peak_opacity=alphas)
            paint(shown.segment_ids, shown.rgba)
            n_word = int(np.sum(word & (res.peak == p)))
            panels.append(
                (
                    viewer.screenshot(canvas_only=True, flash=False),
                    f"peak {p}: {counts[p]} segments ({n_word} of the word)",
                )
            )
    finally:
        viewer.close()
    return _tile(panels)


def _tile(panels, columns: int = 3):
    """Tile (image, caption) pairs in rows of ``columns``, each caption above its image."""
    import numpy as np
    from PIL import Image, ImageDraw

    h = max(img.shape[0] for img, _ in panels) + 28
    w = max(img.shape[1] for img, _ in panels)
    cols = min(columns, len(panels))
    rows = -(-len(panels) // cols)
    canvas = Image.new("RGB", (w * cols, h * rows), (16, 16, 16))
    draw = ImageDraw.Draw(canvas)
    for k, (img, caption) in enumerate(panels):
        x, y = (k % cols) * w, (k // cols) * h
        canvas.paste(Image.fromarray(np.ascontiguousarray(img[..., :3])), (x, y + 28))
        draw.text((x + 8, y + 8), caption, fill=(230, 230, 230))
    return np.asarray(canvas)


def _write_png(path: Path, image) -> None:
    import imageio.v3 as iio

    iio.imwrite(path, image)


def _solve(args: argparse.Namespace) -> int:
    import napari_volume_puzzle as vp

    check_output(args.output, "--output")
    steps = _Steps()
    table = _timed(steps, f"read {args.table}", vp.read_table, args.table)
    attributes = args.attributes.split(",") if args.attributes else None
    projection_params: dict[str, float | int] = {}
    if args.perplexity is not None:
        projection_params["perplexity"] = args.perplexity
    if args.n_neighbors is not None:
        projection_params["n_neighbors"] = args.n_neighbors
    res = _timed(
        steps,
        f"automatic transfer function ({args.method})",
        vp.auto_transfer_function,
        table,
        attributes=attributes,
        method=args.method,
        grid_size=args.grid_size,
        bandwidth=args.bandwidth,
        persistence=args.persistence,
        seed=args.seed,
        transform=args.transform,
        transforms=dict(args.transform_of),
        standardize=None if args.standardize == "none" else args.standardize,
        scalings={k: (None if val == "none" else val) for k, val in args.scale_of},
        exclude_positions=(args.positions.split(",") if args.positions else not args.keep_positions),
        duplicate_threshold=args.duplicates,
        projection_params=projection_params,
    )
    print("    attribute preparation:", flush=True)
    for line in str(res.preparation).splitlines():
        print(f"      {line}", flush=True)
    print(f"    {len(res.segment_ids)} segments, {res.n_peaks} peaks", flush=True)
    _timed(steps, f"save {args.output}", res.save, args.output)
    steps.total()
    return 0


def _column_option(s: str) -> tuple[str, str]:
    """``COLUMN=VALUE`` of a per-column option."""
    name, sep, value = s.rpartition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected COLUMN=VALUE, got {s!r}")
    return name, value


def _threshold(s: str) -> float | None:
    if s.lower() == "none":
        return None
    try:
        return float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1] or 'none', got {s!r}") from None


def _bandwidth(s: str):
    try:
        return float(s)
    except ValueError:
        return s


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser."""
    from .auto.params import METHODS  # the pipeline's methods (projections and "axes"), defined once
    from .data.prepare import DUPLICATE_THRESHOLD, SCALINGS, TRANSFORMS

    p = argparse.ArgumentParser(
        prog="volume-puzzle", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="solve the synthetic sphere puzzle and save a 3D screenshot")
    d.add_argument("--grid", type=int, default=16, help="spheres per axis (default 16: 4096 spheres)")
    d.add_argument("--size", type=int, default=256, help="volume edge in voxels (default 256)")
    d.add_argument("--attributes", type=int, default=6, help="attributes per sphere (4-10)")
    d.add_argument("--word", default="VP", help="the hidden word")
    d.add_argument("--method", default="umap", choices=METHODS)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument(
        "--background-opacity", type=float, default=0.0, help="opacity of the other peaks when one is highlighted"
    )
    d.add_argument("--output", default="out/puzzle.png", help="screenshot file (PNG); '' for none")
    d.add_argument("--width", type=int, default=1000)
    d.add_argument("--height", type=int, default=720)
    d.add_argument(
        "--angles",
        type=float,
        nargs=3,
        default=(0.0, 0.0, 90.0),
        help="napari 3D camera angles (default: looking down z onto the y-x plane)",
    )
    d.add_argument(
        "--renderer",
        choices=("custom", "napari"),
        default="custom",
        help="the plugin's label-volume renderer, or napari's own Labels rendering",
    )
    d.add_argument("--max-panels", type=int, default=5, help="all peaks + this many minus one peaks")
    d.set_defaults(func=_demo)

    s = sub.add_parser("solve", help="automatic transfer function of an attribute table")
    s.add_argument("table", help="CSV or Parquet file with a 'label' column")
    s.add_argument("--attributes", default="", help="comma-separated columns (default: all)")
    s.add_argument("--method", default="umap", choices=METHODS)
    s.add_argument("--grid-size", type=int, default=128)
    s.add_argument("--bandwidth", type=_bandwidth, default="scott")
    s.add_argument("--persistence", type=float, default=0.05)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument(
        "--perplexity", type=float, default=None, help="t-SNE perplexity (default: 30, lower for small tables)"
    )
    s.add_argument(
        "--n-neighbors", type=int, default=None, help="UMAP neighbours (default: 15, lower for small tables)"
    )
    prep = s.add_argument_group("attribute preparation (each decision is printed)")
    prep.add_argument(
        "--transform", choices=TRANSFORMS, default="auto", help="of every attribute (auto: skewness rule)"
    )
    prep.add_argument(
        "--transform-of", type=_column_option, action="append", default=[], metavar="COL=KIND", help="per attribute"
    )
    prep.add_argument(
        "--standardize",
        choices=[str(x).lower() for x in SCALINGS],
        default="auto",
        help="auto: robust where outliers dominate",
    )
    prep.add_argument("--scale-of", type=_column_option, action="append", default=[], metavar="COL=KIND")
    prep.add_argument("--keep-positions", action="store_true", help="keep centroids, bounding boxes and the like")
    prep.add_argument(
        "--positions", default="", help="comma-separated position columns to leave out (default: by name)"
    )
    prep.add_argument(
        "--duplicates",
        type=_threshold,
        default=DUPLICATE_THRESHOLD,
        help=f"drop attributes with |r| above this with an earlier one (default {DUPLICATE_THRESHOLD}; 'none' keeps all)",
    )
    s.add_argument("-o", "--output", default="volume-puzzle-result.json")
    s.set_defaults(func=_solve)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; exit code 0 on success, 2 for bad input, 1 for an internal error."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as exc:  # bad input or an unusable file: a clear message, no traceback
        print(f"volume-puzzle: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("volume-puzzle: interrupted", file=sys.stderr)
        return 130
    except Exception:  # a bug of ours: say so, with the traceback to report
        import traceback

        traceback.print_exc()
        print("volume-puzzle: internal error (the traceback above belongs in a bug report)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
