"""The ``volume-puzzle`` command (also ``python -m napari_volume_puzzle``).

``volume-puzzle demo``
    Generate the paper's synthetic sphere puzzle, solve it with the automatic transfer
    function, show it in napari 3D and save a screenshot. Prints each step and its time.
``volume-puzzle measure LABELS [--image IMAGE] [--spacing z,y,x] -o TABLE``
    Measure per-segment attributes (size, shape, orientation, intensity) of a label volume
    (.npy / .npz, TIFF, zarr / OME-Zarr, HDF5; ``FILE:KEY`` names an array inside a
    container) and write them as CSV or Parquet. zarr and HDF5 volumes are measured block
    by block on dask.
``volume-puzzle solve (TABLE | LABELS) -o RESULT.json [--table-out TABLE]``
    Run the automatic transfer function on an attribute table (CSV / Parquet, a ``label``
    column) or on the attributes measured from a label volume, and save the result (JSON)
    for ``render``, scripts or the napari widget; ``--table-out`` adds the embedding, peak,
    valley, sigma and RGBA of every segment to the table.
``volume-puzzle render LABELS --result RESULT.json -o PICTURE.png``
    Draw the label volume in the result's colours off-screen, through the plugin's
    label-volume visual, as napari 3D shows it (camera angles as napari's
    ``camera.angles``); ``--highlight`` fades all but some peaks, ``--turntable N`` writes N
    views for a movie. Without a display it uses EGL, a virtual X server (Xvfb) or OSMesa,
    and says which.

Progress goes to stderr (``--quiet`` silences it), results to stdout. Exit codes: 0
success, 2 bad input (a message, no traceback), 1 internal error (a traceback).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path


class _Steps:
    """Prints what was done and how long it took, on stderr (nothing when ``quiet``)."""

    def __init__(self, quiet: bool = False) -> None:
        self.t0 = time.perf_counter()
        self.quiet = quiet

    def __call__(self, what: str, seconds: float) -> None:
        self.note(f"  {what:<58s} {seconds:8.2f} s")

    def note(self, text: str) -> None:
        """A progress line."""
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)

    def total(self) -> None:
        self("total", time.perf_counter() - self.t0)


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

    steps = _Steps(args.quiet)
    steps.note(
        f"Volume Puzzle demo: {args.grid}^3 spheres on a {args.size}^3 volume, "
        f"{args.attributes} attributes, hidden word {args.word!r}"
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
    steps.note(
        f"    {n} segments, label dtype {puzzle.labels.dtype}, {int((puzzle.truth > 0).sum())} of them spell the word"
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
        steps.note(f"      {stage:<20s} {sec:8.3f} s")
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
    from napari_volume_puzzle._validate import counted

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
                print(f"    custom renderer unavailable ({volume.fallback_reason}): napari's own", file=sys.stderr)

            def paint(ids, rgba):
                volume.set_colors(ids, rgba)
        else:

            def paint(ids, rgba):
                apply_segment_colors(layer, ids, rgba)

        paint(res.segment_ids, res.rgba)
        panels.append(
            (
                viewer.screenshot(canvas_only=True, flash=False),
                f"automatic TF: {counted(res.n_peaks, 'peak')}",
            )
        )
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


# ------------------------------------------------------------------------ inputs

#: suffixes read as attribute tables (everything else is a volume)
TABLE_SUFFIXES = (".csv", ".tsv", ".txt", ".parquet", ".pq")
#: suffixes a table may be written to
TABLE_OUT_SUFFIXES = (".csv", ".parquet", ".pq")


def _check_table_output(path: str | Path, what: str) -> Path:
    """``check_output`` plus a writable table format (Parquet needs pyarrow)."""
    out = check_output(path, what)
    suffix = out.suffix.lower()
    if suffix not in TABLE_OUT_SUFFIXES:
        raise UsageError(f"{what} {out}: write a table as .csv or .parquet, not {suffix or '(no suffix)'!r}")
    if suffix in (".parquet", ".pq"):
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise UsageError(
                f'{what} {out}: Parquet needs pyarrow (pip install "napari-volume-puzzle[parquet]"), or write .csv'
            ) from None
    return out


def check_output_folder(path: str | Path, what: str = "output folder") -> Path:
    """Fail early when ``path`` cannot be (made and) written as a folder.

    Raises
    ------
    UsageError
        If ``path`` is a file, or it (or, when it does not exist yet, its parent) is not
        a writable folder.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{what} {out} is a file; give a folder for the views")
    folder = out if out.exists() else out.parent
    if not folder.is_dir():
        raise UsageError(f"{what} {out}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{what} {folder} is not writable")
    return out


def _write_table(frame, path: Path) -> None:
    if path.suffix.lower() in (".parquet", ".pq"):
        frame.to_parquet(path, index=False)
    else:
        frame.to_csv(path, index=False)


def _spacing(text: str) -> tuple[float, ...]:
    """``z,y,x`` (or ``y,x``): positive finite numbers."""
    import math

    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected z,y,x positive numbers, got {text!r}") from None
    if len(values) not in (2, 3) or not all(math.isfinite(x) and x > 0 for x in values):
        raise argparse.ArgumentTypeError(f"expected three positive numbers z,y,x, got {text!r}")
    return values


def _numbers(n: int, kind: type = float):
    def parse(text: str):
        try:
            values = tuple(kind(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated {kind.__name__} values, got {text!r}")
        return values

    parse.__name__ = f"{n} numbers"
    return parse


def _open_volumes(args: argparse.Namespace, steps: _Steps, *, ndims: tuple[int, ...] = (2, 3)):
    """The labels (and image) of the command line, checked before any work.

    Returns ``(labels Volume, image Volume or None, spacing tuple or None)``.
    """
    from .data.volumes import read_volume

    labels = read_volume(args.labels, role="labels")
    if labels.dtype.kind not in "biu":
        raise UsageError(f"labels {labels.describe()} is not an integer volume (label ids); is it the image?")
    if len(labels.shape) not in ndims:
        want = " or ".join(f"{d}D" for d in ndims)
        raise UsageError(f"labels {labels.describe()} must be {want}")
    steps.note(f"  labels: {labels.describe()}")
    image = None
    if getattr(args, "image", None):
        image = read_volume(args.image, role="image")
        if image.dtype.kind not in "biuf":
            raise UsageError(f"image {image.describe()} must have a real numeric dtype")
        if image.shape != labels.shape:
            raise UsageError(f"image shape {image.shape} ({image.describe()}) differs from labels shape {labels.shape}")
        steps.note(f"  image:  {image.describe()}")
    spacing = args.spacing
    if spacing is not None and len(spacing) != len(labels.shape):
        raise UsageError(f"--spacing has {len(spacing)} numbers for {len(labels.shape)}D labels")
    if spacing is None and labels.spacing is not None:
        spacing = labels.spacing
        steps.note(f"  spacing {spacing} from the file's metadata (--spacing overrides)")
    return labels, image, spacing


def _connect(address: str | None, steps: _Steps):
    """A ``dask.distributed`` client of the scheduler at ``address`` (None: no client)."""
    if not address:
        return None
    try:
        from distributed import Client
    except ImportError:
        raise UsageError(
            f'--scheduler {address}: needs dask.distributed (pip install "napari-volume-puzzle[cluster]")'
        ) from None
    try:
        client = _timed(steps, f"connect to the dask scheduler {address}", Client, address, timeout="30s")
    except OSError as exc:
        raise UsageError(f"--scheduler {address}: cannot connect ({exc})") from None
    steps.note(f"  dask.distributed: {len(client.scheduler_info().get('workers', {}))} workers")
    return client


def _measure_volumes(labels, image, spacing, steps: _Steps, chunks=None, scheduler: str | None = None):
    """The attribute table of the (possibly lazy) volumes, with progress."""
    import napari_volume_puzzle as vp

    client = _connect(scheduler, steps)
    if client is not None:
        from .data.chunked import measure_chunked

        try:
            return _timed(
                steps,
                "measure the segments (block by block, dask.distributed)",
                measure_chunked,
                labels.data,
                None if image is None else image.data,
                spacing,
                chunks=chunks,
            )
        finally:
            client.close()
    if labels.lazy or (image is not None and image.lazy) or chunks is not None:
        from .data.chunked import measure_chunked

        last = [0.0]

        def progress(done: int, total: int) -> None:
            now = time.perf_counter()
            if done == total or now - last[0] > 2.0:
                last[0] = now
                steps.note(f"    measured block {done} of {total}")

        return _timed(
            steps,
            "measure the segments (block by block, dask)",
            measure_chunked,
            labels.data,
            None if image is None else image.data,
            spacing,
            chunks=chunks,
            progress=progress,
        )
    return _timed(
        steps,
        "measure the segments",
        vp.measure_segments,
        labels.data,
        None if image is None else image.data,
        spacing,
    )


# ------------------------------------------------------------------------ measure


def _measure(args: argparse.Namespace) -> int:
    out = _check_table_output(args.output, "--output")
    steps = _Steps(args.quiet)
    labels, image, spacing = _open_volumes(args, steps)
    frame = _measure_volumes(labels, image, spacing, steps, args.chunks, args.scheduler)
    _timed(steps, f"write {out}", _write_table, frame, out)
    steps.total()
    print(f"{len(frame)} segments, {len(frame.columns) - 1} attributes -> {out}", flush=True)
    return 0


# ------------------------------------------------------------------------ solve


def _solve(args: argparse.Namespace) -> int:
    import napari_volume_puzzle as vp

    from ._validate import counted
    from .auto.export import result_table

    check_output(args.output, "--output")
    table_out = _check_table_output(args.table_out, "--table-out") if args.table_out else None
    source = args.table
    is_table = Path(source).suffix.lower() in TABLE_SUFFIXES
    steps = _Steps(args.quiet)
    if is_table:
        for option in ("image", "spacing", "chunks", "scheduler"):
            if getattr(args, option) is not None:
                raise UsageError(f"--{option} applies to a label volume, not to the table {source}")
        table = _timed(steps, f"read {source}", vp.read_table, source)
    else:
        args.labels = source
        labels, image, spacing = _open_volumes(args, steps)
        frame = _measure_volumes(labels, image, spacing, steps, args.chunks, args.scheduler)
        table = vp.read_table(frame)
    attributes = args.attributes.split(",") if args.attributes else None
    projection_params: dict[str, float | int] = {}
    if args.perplexity is not None:
        projection_params["perplexity"] = args.perplexity
    if args.n_neighbors is not None:
        projection_params["n_neighbors"] = args.n_neighbors
    last = [""]

    def progress(stage: str, fraction: float) -> None:
        if stage != last[0]:
            last[0] = stage
            steps.note(f"    {int(round(100 * fraction)):3d} %  {stage}")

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
        progress=progress,
    )
    steps.note("    attribute preparation:")
    for line in str(res.preparation).splitlines():
        steps.note(f"      {line}")
    _timed(steps, f"save {args.output}", res.save, args.output)
    if table_out is not None:
        _timed(steps, f"write {table_out}", _write_table, result_table(res, table), table_out)
    steps.total()
    print(
        f"{len(res.segment_ids)} segments, {counted(res.n_peaks, 'peak')} -> {args.output}",
        flush=True,
    )
    return 0


# ------------------------------------------------------------------------ render


def _render(args: argparse.Namespace) -> int:
    import numpy as np

    from .auto.pipeline import load_result
    from .render._limits import MAX_3D_EXTENT, MAX_DENSE_ID

    mode = args.mode.replace("-", "_")
    if args.turntable is not None:
        if args.turntable < 1:
            raise UsageError(f"--turntable needs at least 1 view, got {args.turntable}")
        out = check_output_folder(args.output, "--output")
    else:
        out = check_output(args.output, "--output")
        if out.suffix.lower() != ".png":
            raise UsageError(f"--output {out}: the picture is written as PNG (give a .png name)")
    result_path = Path(args.result)
    if not result_path.is_file():
        raise UsageError(f"--result {result_path} does not exist")
    if min(args.size) < 1 or max(args.size) > 8192:
        raise UsageError(f"--size must be two integers in 1..8192, got {args.size}")
    if not 0.0 <= args.others_opacity <= 1.0:
        raise UsageError(f"--others-opacity must be in [0, 1], got {args.others_opacity}")
    if not 0.0 <= args.opacity <= 1.0:
        raise UsageError(f"--opacity must be in [0, 1], got {args.opacity}")
    steps = _Steps(args.quiet)
    labels, _, spacing = _open_volumes(args, steps, ndims=(3,))
    from .render.gpu import MAX_FACTOR

    if max(labels.shape) > MAX_FACTOR * MAX_3D_EXTENT:
        raise UsageError(
            f"labels {labels.describe()}: the renderer draws volumes up to {MAX_FACTOR * MAX_3D_EXTENT} voxels per axis "
            f"(longer than the GPU's limit, about {MAX_3D_EXTENT}, they are drawn at a reduced resolution)"
        )
    res = _timed(steps, f"read {result_path}", load_result, result_path)
    rgba = res.rgba
    if args.highlight:
        bad = [p for p in args.highlight if not 0 <= p < res.n_peaks]
        if bad:
            raise UsageError(f"--highlight {bad}: the result has peaks 0..{res.n_peaks - 1}")
        keep = np.isin(np.arange(res.n_peaks), args.highlight)
        # first hit draws any sample with alpha > 0 as an opaque surface: the others are hidden
        others = args.others_opacity if mode == "translucent" else 0.0
        alphas = np.where(keep, np.asarray(res.transfer.peak_opacity, dtype=np.float64), others)
        rgba = res.recolor(peak_opacity=alphas).rgba
        steps.note(
            f"  highlighted peaks {sorted(set(args.highlight))}, the others "
            + (f"at opacity {others}" if mode == "translucent" else "hidden (first-hit mode)")
        )

    from .render import gpu
    from .render.mixture import build_mixture_pyramid, dense_level0
    from .render.offscreen import OffscreenRenderer, fit_view, turntable_views, use_offscreen_backend

    # a lazy volume is read in slabs, never whole (twice when it must be reduced)
    dense = _timed(steps, "read the labels: dense index", dense_level0, labels.data)
    if dense.n > MAX_DENSE_ID:
        raise UsageError(f"{dense.n} segments: the renderer draws at most {MAX_DENSE_ID}")
    table = dense.color_table(res.segment_ids, rgba)
    coloured = int(np.count_nonzero(np.isin(dense.ids, res.segment_ids)))
    if dense.n and coloured == 0:
        raise UsageError(
            f"none of the {dense.n} segments of {labels.describe()} is in {result_path}: a result of another volume?"
        )
    if coloured < dense.n:
        steps.note(f"  {dense.n - coloured} of {dense.n} segments are not in the result: drawn transparent")
    backend = _timed(steps, "OpenGL context", use_offscreen_backend, args.backend)
    steps.note(f"  off-screen rendering: {backend}")
    factor, why = gpu.reduction_factor(labels.shape, gpu.gl_limits())
    if factor > 1:  # over the GPU's limits: level 0 reduced (the checks above are on the full volume)
        logging.getLogger(__name__).warning("%s", gpu.reduction_notice(f"labels {labels.describe()}", factor, why))
        dense = _timed(steps, f"reduce to 1/{factor} to fit the GPU: dense index", dense_level0, labels.data, factor)
        table = dense.color_table(res.segment_ids, rgba)
    levels = _timed(steps, "mixture pyramid", build_mixture_pyramid, dense).levels
    sp = tuple(spacing) if spacing is not None else (1.0, 1.0, 1.0)
    if args.turntable is not None:
        views = turntable_views(labels.shape, sp, args.angles, args.size, args.turntable, margin=args.margin)
        out.mkdir(exist_ok=True)
        paths = [out / f"frame_{k:04d}.png" for k in range(len(views))]
    else:
        views = [fit_view(labels.shape, sp, args.angles, args.size, margin=args.margin)]
        paths = [out]
    renderer = _timed(
        steps,
        "upload the volume",
        OffscreenRenderer,
        dense.index,
        table,
        levels,
        spacing=sp,
        size=args.size,
        mode=mode,
        background=args.background,
        opacity=args.opacity,
        opacity_unit=args.opacity_unit,
        shading=args.shading,
        outline=args.outline,
        voxel_factor=factor,
    )
    try:
        for k, (view, path) in enumerate(zip(views, paths)):
            t = time.perf_counter()
            image = renderer.render(view)
            _write_png(path, image)
            if k == 0:
                steps.note(f"  OpenGL: {renderer.gl_info()}")
            steps(f"view {k + 1} of {len(views)} -> {path.name}", time.perf_counter() - t)
    finally:
        renderer.close()
    steps.total()
    if args.turntable is not None:
        print(f"{len(views)} views -> {out}/frame_%04d.png (a movie: ffmpeg -i {out}/frame_%04d.png movie.mp4)")
    else:
        print(f"{args.size[0]}x{args.size[1]} picture -> {out}", flush=True)
    return 0


def _column_option(s: str) -> tuple[str, str]:
    """``COLUMN=VALUE`` of a per-column option."""
    name, sep, value = s.rpartition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected COLUMN=VALUE, got {s!r}")
    return name, value


def _opacity_unit(s: str) -> str | float:
    from .render._limits import OPACITY_UNITS

    if s in OPACITY_UNITS:
        return s
    try:
        value = float(s)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(
            f"expected one of {', '.join(OPACITY_UNITS)} or a positive thickness, got {s!r}"
        )
    return value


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
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr (errors still show)")
    volume_help = (
        "label volume: .npy, .npz, .tif, .zarr (OME-Zarr too) or .h5; FILE:KEY names the array inside a container"
    )

    def volume_options(parser: argparse.ArgumentParser, image: bool = True) -> None:
        if image:
            parser.add_argument(
                "--image", default=None, help="intensity image of the same shape (same formats, FILE:KEY too)"
            )
        parser.add_argument(
            "--spacing",
            type=_spacing,
            default=None,
            metavar="Z,Y,X",
            help="voxel size (default: the file's metadata, else 1,1,1)",
        )
        if image:
            parser.add_argument(
                "--chunks",
                type=_numbers(3, int),
                default=None,
                metavar="Z,Y,X",
                help="measure in blocks of this shape on dask (default: zarr / HDF5 chunks; in memory otherwise)",
            )
            parser.add_argument(
                "--scheduler",
                default=None,
                metavar="ADDRESS",
                help="measure on this dask.distributed scheduler (tcp://host:8786); default: threads here",
            )

    d = sub.add_parser("demo", parents=[common], help="solve the synthetic sphere puzzle and save a 3D screenshot")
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

    m = sub.add_parser(
        "measure",
        parents=[common],
        help="per-segment attributes of a label volume, as a table",
        description="Measure size, shape, orientation and (with --image) intensity of every segment.",
    )
    m.add_argument("labels", help=volume_help)
    volume_options(m)
    m.add_argument("-o", "--output", required=True, help="the table: .csv or .parquet")
    m.set_defaults(func=_measure)

    s = sub.add_parser(
        "solve", parents=[common], help="automatic transfer function of an attribute table or a label volume"
    )
    s.add_argument(
        "table",
        metavar="TABLE|LABELS",
        help="CSV or Parquet file with a 'label' column, or a label volume to measure first (" + volume_help + ")",
    )
    volume_options(s)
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
    s.add_argument("-o", "--output", default="volume-puzzle-result.json", help="the result (JSON)")
    s.add_argument(
        "--table-out",
        default=None,
        help="also write the table with embedding_x/y, peak, valley, sigma, red, green, blue, alpha (.csv, .parquet)",
    )
    s.set_defaults(func=_solve)

    from .render._limits import MODES, SHADINGS
    from .render.offscreen import BACKENDS

    r = sub.add_parser(
        "render",
        parents=[common],
        help="an off-screen picture (or a turntable) of a label volume in a result's colours",
        description="Render the label volume through the plugin's label-volume visual, framed as napari 3D "
        "frames it (fit to view), without a window. Negative angles: --angles=-30,20,0.",
    )
    r.add_argument("labels", help=volume_help)
    r.add_argument("--result", required=True, help="RESULT.json of volume-puzzle solve (or the widget)")
    volume_options(r, image=False)
    r.add_argument("-o", "--output", required=True, help="the picture (.png); with --turntable a folder")
    r.add_argument(
        "--angles",
        type=_numbers(3),
        default=(-25.0, 35.0, 0.0),
        metavar="A,B,C",
        help="napari 3D camera angles in degrees (napari's camera.angles; default -25,35,0; 0,0,0 looks down z)",
    )
    r.add_argument("--size", type=_numbers(2, int), default=(800, 600), metavar="W,H", help="in pixels")
    r.add_argument(
        "--highlight",
        type=int,
        nargs="+",
        default=None,
        metavar="PEAK",
        help="keep these peaks' opacity and fade the others to --others-opacity (hidden in first-hit mode)",
    )
    r.add_argument("--others-opacity", type=float, default=0.05, help="opacity of the peaks not highlighted")
    r.add_argument(
        "--mode",
        choices=[m_.replace("_", "-") for m_ in MODES] + [m_ for m_ in MODES if "_" in m_],
        default="translucent",
        help="translucent: accumulate colours front to back; first-hit: the first opaque surface, shaded",
    )
    r.add_argument("--turntable", type=int, default=None, metavar="N", help="N views turning once around the volume")
    r.add_argument("--opacity", type=float, default=1.0, help="layer opacity (napari's Labels default is 0.7)")
    r.add_argument(
        "--opacity-unit",
        type=_opacity_unit,
        default="voxel",
        help="what a segment's alpha is per: voxel (a voxel step), volume (1/8 of the largest extent) or a "
        "thickness in spacing units (as the napari view's opacity unit)",
    )
    r.add_argument(
        "--shading",
        choices=SHADINGS,
        default="none",
        help="translucent mode: boundary shades each sample by the segment's boundary normal (as the napari view)",
    )
    r.add_argument("--outline", action="store_true", help="darken the voxels where two segments meet")
    r.add_argument("--background", default="black", help="canvas colour (default black, napari's dark theme)")
    r.add_argument("--margin", type=float, default=0.05, help="blank fraction of the canvas around the volume")
    r.add_argument(
        "--backend",
        choices=("auto", *BACKENDS),
        default="auto",
        help="OpenGL context: auto = the display if there is one, else EGL, Xvfb, OSMesa (the one used is printed)",
    )
    r.set_defaults(func=_render)
    return p


class _NoOffscreenError(Exception):
    """Stands for OffscreenBackendError until the renderer is imported."""


def _offscreen_errors() -> tuple[type[BaseException], ...]:
    mod = sys.modules.get("napari_volume_puzzle.render.offscreen")
    return (mod.OffscreenBackendError,) if mod is not None else (_NoOffscreenError,)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; exit code 0 on success, 2 for bad input, 1 for an internal error."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as exc:  # bad input or an unusable file: a clear message, no traceback
        print(f"volume-puzzle: error: {exc}", file=sys.stderr)
        return 2
    except _offscreen_errors() as exc:  # no OpenGL here: not bad input, but not a bug either
        print(f"volume-puzzle: error: {exc}", file=sys.stderr)
        return 1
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
