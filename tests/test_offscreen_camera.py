"""The off-screen renderer's camera is napari's: the same maths, re-derived without napari.

No GL: napari's camera model and its vispy conversions are pure functions; these tests pin
``render.offscreen`` to them, so a napari upgrade that changes its camera conventions fails
here. (tests/test_cli_render.py compares the pixels.)
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from napari_volume_puzzle.render import offscreen as off

ANGLES = [(0.0, 0.0, 0.0), (0.0, 0.0, 90.0), (-25.0, 35.0, 0.0), (40.0, -20.0, 110.0), (89.0, 10.0, -170.0)]


def _random_angles(n=40, seed=0):
    rng = np.random.default_rng(seed)
    return [tuple(a) for a in rng.uniform(-180, 180, size=(n, 3))] + ANGLES


def _orientation():
    """napari's default orientation, as its camera model holds it."""
    from napari.utils.camera_orientations import DEFAULT_ORIENTATION_TYPED

    return DEFAULT_ORIENTATION_TYPED


def test_view_and_up_are_napari_s():
    from napari.utils.camera_orientations import DEFAULT_ORIENTATION, view_and_up_directions_from_angles

    assert tuple(off.NAPARI_ORIENTATION) == tuple(DEFAULT_ORIENTATION)
    for angles in _random_angles():
        view, up = view_and_up_directions_from_angles(angles, _orientation())
        ours_view, ours_up = off.view_and_up(angles)
        np.testing.assert_allclose(ours_view, view, atol=1e-12)
        np.testing.assert_allclose(ours_up, up, atol=1e-12)


def test_quaternion_and_flip_are_napari_s():
    from napari._vispy.camera import _get_vispy_flipped_axes, napari_angles_to_vispy_quat

    assert off._vispy_flip(off.NAPARI_ORIENTATION) == _get_vispy_flipped_axes(_orientation(), ndisplay=3)
    for angles in _random_angles():
        want = napari_angles_to_vispy_quat(angles, _orientation())
        got = off.vispy_quaternion(*off.view_and_up(angles))
        np.testing.assert_allclose([got.w, got.x, got.y, got.z], [want.w, want.x, want.y, want.z], atol=1e-12)


def test_angles_from_view_and_up_invert_napari_s():
    from napari.utils.camera_orientations import angles_from_view_and_up_directions

    for angles in _random_angles(10):
        view, up = off.view_and_up(angles)
        want = angles_from_view_and_up_directions(tuple(view), tuple(up), _orientation())
        np.testing.assert_allclose(off._angles_from(view, up, off.NAPARI_ORIENTATION), want, atol=1e-9)


@pytest.mark.parametrize(
    ("shape", "spacing", "size"),
    [
        ((50, 100, 200), (0.3, 0.1, 0.12), (575, 610)),
        ((100, 100, 100), (0.284, 0.127, 0.127), (800, 600)),
        ((7, 3, 90), (1, 1, 1), (320, 240)),
    ],
)
def test_fit_view_is_napari_s_fit_to_view(shape, spacing, size):
    from napari.components import ViewerModel

    viewer = ViewerModel(ndisplay=3)
    viewer.add_labels(np.zeros(shape, np.uint8), scale=spacing)
    w, h = size
    viewer.canvas.size = (h, w)  # napari: height, width
    for angles in ANGLES:
        viewer.scene.camera.angles = angles
        viewer.fit_to_view()
        ours = off.fit_view(shape, spacing, angles, size)
        np.testing.assert_allclose(ours.center, viewer.scene.camera.center, rtol=1e-12)
        np.testing.assert_allclose(ours.zoom, viewer.scene.camera.zoom, rtol=1e-12)


def test_blending_is_napari_s_translucent():
    from napari._vispy.utils.gl import BLENDING_MODES

    assert BLENDING_MODES["translucent"] == off.NAPARI_TRANSLUCENT


def test_turntable_turns_about_the_screen_vertical_at_one_zoom():
    views = off.turntable_views((50, 100, 200), (0.3, 0.1, 0.12), (-25.0, 35.0, 0.0), (800, 600), 12)
    view0, up0 = off.view_and_up(views[0].angles)
    assert len({v.zoom for v in views}) == 1
    for k, v in enumerate(views):
        view, up = off.view_and_up(v.angles)
        np.testing.assert_allclose(up, up0, atol=1e-9)  # the screen's vertical stays
        np.testing.assert_allclose(np.dot(view, view0), np.cos(2 * np.pi * k / 12), atol=1e-9)
    assert views[0].zoom == min(
        off.fit_view((50, 100, 200), (0.3, 0.1, 0.12), v.angles, (800, 600)).zoom for v in views
    )


@pytest.mark.parametrize("module", ["render.offscreen", "data.volumes", "data.chunked", "cli"])
def test_batch_modules_import_neither_napari_nor_vispy(module):
    code = f"import napari_volume_puzzle.{module}, sys, json; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    mods = set(json.loads(out.stdout.strip().splitlines()[-1]))
    heavy = sorted(m for m in mods if m.split(".")[0] in ("napari", "vispy", "qtpy", "PyQt6", "numba", "zarr", "h5py"))
    assert heavy == [], f"{module} imports {heavy}"
