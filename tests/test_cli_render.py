"""``volume-puzzle render``: off-screen pictures that match napari's own view of the volume.

GL tests (an X display, Xvfb in CI; without one they fail, never skip). The in-viewer
reference is ``viewer.screenshot(canvas_only=True)`` of the same volume shown through
``add_puzzle_volume`` with the same colours, camera angles and canvas size; the command's
PNG must be within a mean absolute difference of 2/255 of it.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import napari_volume_puzzle as vp
from napari_volume_puzzle.cli import main

pytestmark = pytest.mark.gl

TOL = 2.0 / 255.0
SPACING = (0.3, 0.1, 0.12)


@pytest.fixture(scope="module")
def gala(tmp_path_factory):
    """The vendored FIB-SEM volume and a saved PCA result of it."""
    from conftest import DATA

    path = DATA / "gala_fibsem_train.npz"
    d = np.load(path)
    table = vp.measure_segments(d["labels"], d["image"], spacing=SPACING)
    res = vp.auto_transfer_function(table, method="pca", seed=0)
    out = tmp_path_factory.mktemp("render") / "gala.json"
    res.save(out)
    return path, d["labels"], res, out


def _settle(seconds: float = 0.5) -> None:
    """Let Qt process its pending events (layout, resizes) for a moment."""
    import time

    from qtpy.QtWidgets import QApplication

    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        QApplication.processEvents()
        time.sleep(0.02)


def _mad(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of the RGBA channels, in [0, 1]."""
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.abs(a.astype(np.float64) - b.astype(np.float64)).mean() / 255.0)


def _coloured(img: np.ndarray) -> float:
    return float((img[..., :3].max(axis=-1) > 20).mean())


def _render(tmp_path, path, result, name, *options):
    import imageio.v3 as iio

    out = tmp_path / f"{name}.png"
    argv = ["render", str(path), "--result", str(result), "--spacing", ",".join(map(str, SPACING)), *options]
    assert main([*argv, "-o", str(out)]) == 0
    return iio.imread(out)


def test_pictures_match_the_napari_viewer(shown_viewer, gala, tmp_path, capsys):
    from napari_volume_puzzle import add_puzzle_volume
    from napari_volume_puzzle._napari._private import resize_window

    path, labels, res, result = gala
    resize_window(shown_viewer, 900, 560)
    layer = shown_viewer.add_labels(labels, scale=SPACING, opacity=1.0)
    shown_viewer.dims.ndisplay = 3
    shown_viewer.canvas.background_color_override = "black"
    pv = add_puzzle_volume(shown_viewer, layer, colors=res)
    assert pv.fallback_reason is None
    # the peak whose segments fill most of the volume
    voxels = np.bincount(labels.ravel())[res.segment_ids.astype(np.int64)]
    used = res.peak >= 0
    big = int(np.argmax(np.bincount(res.peak[used], weights=voxels[used], minlength=res.n_peaks)))
    keep = np.arange(res.n_peaks) == big
    faded = res.recolor(peak_opacity=np.where(keep, res.transfer.peak_opacity, 0.05)).rgba
    hidden = res.recolor(peak_opacity=np.where(keep, res.transfer.peak_opacity, 0.0)).rgba
    cases = [
        ("translucent", (-25.0, 35.0, 0.0), res.rgba, ()),
        ("translucent", (0.0, 0.0, 0.0), res.rgba, ()),
        ("first_hit", (40.0, -20.0, 110.0), res.rgba, ("--mode", "first-hit")),
        ("translucent", (10.0, 60.0, -30.0), faded, ("--highlight", str(big))),
        ("first_hit", (-25.0, 35.0, 0.0), hidden, ("--mode", "first-hit", "--highlight", str(big))),
        ("translucent", (-25.0, 35.0, 0.0), res.rgba, ("--opacity-unit", "volume")),
        ("translucent", (30.0, 20.0, 10.0), res.rgba, ("--opacity-unit", "2.5")),
        ("translucent", (-25.0, 35.0, 0.0), res.rgba, ("--shading", "boundary", "--outline")),
        ("first_hit", (15.0, 50.0, 20.0), res.rgba, ("--mode", "first-hit", "--outline")),
    ]
    for k, (mode, angles, rgba, options) in enumerate(cases):
        pv.mode = mode
        unit = options[options.index("--opacity-unit") + 1] if "--opacity-unit" in options else "voxel"
        pv.opacity_unit = unit if unit in ("voxel", "volume") else float(unit)
        pv.shading = "boundary" if "--shading" in options else "none"
        pv.outline = "--outline" in options
        pv.set_colors(res.segment_ids, rgba)
        shown_viewer.scene.camera.angles = angles
        _settle()  # the window's layout may still change (the 3D display, the layer controls): let it
        h, w = shown_viewer.canvas.size
        shown_viewer.fit_to_view()
        shot = np.asarray(shown_viewer.screenshot(canvas_only=True, flash=False))
        size = f"--size={w},{h}"
        picture = _render(tmp_path, path, result, f"case{k}", size, "--angles=" + ",".join(map(str, angles)), *options)
        assert picture.shape == shot.shape == (h, w, 4)
        assert _coloured(shot) > 0.02, f"case {k}: napari shows nothing"
        mad = _mad(picture, shot)
        assert mad <= TOL, f"case {k} ({mode}, {angles}, {options}): mean difference {mad * 255:.2f}/255"
    err = capsys.readouterr().err
    assert "off-screen rendering: vispy backend" in err  # the viewer's Qt app, already running


def test_highlight_fades_the_other_peaks(gala, tmp_path, qapp):
    path, _, res, result = gala
    assert res.n_peaks >= 2
    full = _render(tmp_path, path, result, "all", "--size=200,150")
    one = _render(tmp_path, path, result, "one", "--size=200,150", "--highlight", "0", "--others-opacity", "0")
    # peak 0 alone covers less of the picture than all peaks together
    assert 0 < _coloured(one) < _coloured(full)


def test_turntable_writes_n_views(gala, tmp_path, qapp, capsys):
    import imageio.v3 as iio

    path, _, _, result = gala
    out = tmp_path / "turn"
    argv = ["render", str(path), "--result", str(result), "--size=160,120", "--turntable", "4", "-o", str(out)]
    assert main(argv) == 0
    frames = sorted(out.glob("frame_*.png"))
    assert [f.name for f in frames] == [f"frame_{k:04d}.png" for k in range(4)]
    pictures = [iio.imread(f) for f in frames]
    assert all(p.shape == (120, 160, 4) and _coloured(p) > 0.05 for p in pictures)
    assert all(_mad(pictures[0], p) > 1.0 / 255 for p in pictures[1:])  # each view is another one
    assert "4 views ->" in capsys.readouterr().out


def _headless(tmp_path, path, result, name, backend):
    """``render`` in a fresh process without DISPLAY; returns (returncode, stderr, picture or None)."""
    import imageio.v3 as iio

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "EGL_PLATFORM")}
    env["PYTHONPATH"] = os.pathsep.join([str(vp.__file__).rsplit(os.sep, 2)[0], env.get("PYTHONPATH", "")])
    out = tmp_path / f"{name}.png"
    code = (
        "import sys; from napari_volume_puzzle.cli import main; rc = main(sys.argv[1:]); "
        "print('napari imported' if 'napari' in sys.modules else 'no napari'); sys.exit(rc)"
    )
    argv = ["render", str(path), "--result", str(result), "--spacing", ",".join(map(str, SPACING))]
    argv += ["--size=240,180", "--backend", backend, "-o", str(out)]
    proc = subprocess.run([sys.executable, "-c", code, *argv], env=env, capture_output=True, text=True, timeout=300)
    picture = iio.imread(out) if out.exists() else None
    return proc, picture


@pytest.mark.slow
def test_without_a_display_egl_and_xvfb_give_the_same_picture(gala, tmp_path, qapp):
    path, _, _, result = gala
    reference = _render(tmp_path, path, result, "display", "--size=240,180")  # this process: Qt on the display
    egl, egl_picture = _headless(tmp_path, path, result, "egl", "auto")
    assert egl.returncode == 0, egl.stderr
    assert "off-screen rendering: EGL" in egl.stderr  # auto without a display: EGL first
    assert "no napari" in egl.stdout  # the renderer never imports napari
    xvfb, xvfb_picture = _headless(tmp_path, path, result, "xvfb", "xvfb")
    assert xvfb.returncode == 0, xvfb.stderr
    assert "off-screen rendering: virtual X display" in xvfb.stderr and "(Xvfb)" in xvfb.stderr
    for picture in (egl_picture, xvfb_picture):
        assert _mad(picture, reference) <= TOL
    assert _coloured(reference) > 0.05
    # a backend that is missing here (no OSMesa library): exit 1 and the reason, no traceback
    osmesa, _ = _headless(tmp_path, path, result, "osmesa", "osmesa")
    if osmesa.returncode != 0:
        assert osmesa.returncode == 1
        last = osmesa.stderr.strip().splitlines()[-1]
        assert last.startswith("volume-puzzle: error: no OpenGL context for off-screen rendering: osmesa:")
        assert "Traceback" not in osmesa.stderr


def test_a_volume_longer_than_the_gpu_allows_is_drawn_reduced(gala, tmp_path, qapp, caplog):
    """2,100 slices (each of the fly volume's repeated 42 times): longer than llvmpipe's
    2,048 per axis, so the picture is drawn at 1/2 resolution with a warning; before, the
    command refused such a volume. It covers about what the original volume covers."""
    import logging

    _, labels, _, result = gala
    long = tmp_path / "long.npy"
    np.save(long, np.repeat(labels, 42, axis=0))
    with caplog.at_level(logging.WARNING, logger="napari_volume_puzzle"):
        img = _render(tmp_path, long, result, "long", "--size=200,150")
    assert any("1/2 resolution" in r.getMessage() for r in caplog.records), [r.getMessage() for r in caplog.records]
    assert _coloured(img) > 0.05
