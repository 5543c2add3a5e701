"""Faults while the widget works: a failing worker, a layer or the widget gone during a run,
a run or a measurement cancelled, a GL texture that cannot be allocated, a save that cannot
be written.

Each case checks that the previous state is kept (result, table, segment colours read back
from the layer's colormap, the file on disk) and that a clear notification was shown (the
widget's status line and napari's notification manager). GL failures are simulated at
the upload of the custom visual's textures.
"""

from __future__ import annotations

import contextlib
import errno
import threading

import numpy as np
import pytest

pytestmark = pytest.mark.gl

TIMEOUT_MS = 60_000


@pytest.fixture(scope="module")
def puzzle():
    import napari_volume_puzzle as vp

    return vp.make_sphere_puzzle(grid=8, shape=48, word="V", seed=0)


@pytest.fixture
def setup(shown_viewer, puzzle, qtbot):
    """A viewer with the sample layer and the widget docked."""
    from napari_volume_puzzle._napari.sample_data import puzzle_layer_data
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    data, kwargs, _ = puzzle_layer_data(puzzle, "spheres")[0]
    layer = shown_viewer.add_labels(data, **kwargs)
    widget = VolumePuzzleWidget(shown_viewer)
    shown_viewer.window.add_dock_widget(widget, name="Volume Puzzle")
    yield shown_viewer, layer, widget
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)


def layer_rgba(layer, ids) -> np.ndarray:
    return np.asarray(layer.colormap.map(np.asarray(ids).astype(layer.data.dtype)), np.float64)


def run_pca(widget, qtbot):
    widget.method_combo.setCurrentText("pca")
    widget.grid_spin.blockSignals(True)
    widget.grid_spin.setValue(48)
    widget.grid_spin.blockSignals(False)
    with qtbot.waitSignal(widget.result_ready, timeout=TIMEOUT_MS):
        widget.run()
    return widget.result


def run_with_persistence(widget, qtbot, persistence: float) -> None:
    """Set the persistence without a recompute, Run, and wait for the job to end."""
    widget.persistence_spin.blockSignals(True)
    widget.persistence_spin.setValue(persistence)
    widget.persistence_spin.blockSignals(False)
    widget.run()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)


def notifications_since(start: int) -> list[tuple[str, str]]:
    """``(severity, message)`` of napari's notifications after the first ``start``."""
    from napari.utils.notifications import notification_manager

    return [(str(n.severity), str(n.message)) for n in notification_manager.records[start:]]


def notification_count() -> int:
    from napari.utils.notifications import notification_manager

    return len(notification_manager.records)


def assert_error_shown(widget, start: int, phrase: str) -> None:
    level, text = widget.last_message
    assert level == "error" and phrase in text, widget.last_message
    assert phrase in widget.status.text()
    assert any(sev == "error" and phrase in msg for sev, msg in notifications_since(start)), notifications_since(start)


class Gate:
    """Wraps the pipeline's ``auto_transfer_function`` so that a run blocks until released."""

    def __init__(self, monkeypatch, error: BaseException | None = None):
        from napari_volume_puzzle.auto import pipeline

        self.entered = threading.Event()
        self.release = threading.Event()
        real = pipeline.auto_transfer_function
        self.result = None

        def gated(*args, **kwargs):
            self.entered.set()
            assert self.release.wait(30), "the test never released the run"
            if error is not None:
                raise error
            self.result = real(*args, **kwargs)
            return self.result

        monkeypatch.setattr(pipeline, "auto_transfer_function", gated)


# --------------------------------------------------------------------------- a failing worker
@pytest.mark.parametrize("error", [RuntimeError("simulated failure in the worker"), MemoryError("simulated failure")])
def test_a_failing_worker_keeps_the_previous_result_and_colours(setup, qtbot, monkeypatch, error):
    from conftest import canvas_pixels
    from napari_volume_puzzle.auto import pipeline

    viewer, layer, widget = setup
    result = run_pca(widget, qtbot)
    colours = layer_rgba(layer, result.segment_ids)
    start = notification_count()

    def broken(*args, **kwargs):
        raise error

    monkeypatch.setattr(pipeline, "auto_transfer_function", broken)
    run_with_persistence(widget, qtbot, 0.2)
    assert_error_shown(widget, start, "simulated failure")
    assert widget.result is result
    np.testing.assert_array_equal(layer_rgba(layer, result.segment_ids), colours)
    # still usable: the controls are live, colour edits apply, the viewer draws, a new run works
    assert widget.run_button.isEnabled() and widget.measure_button.isEnabled()
    widget.set_peak_opacity(0, 0.25)
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), widget.result.rgba, atol=1e-6)
    z = int(np.argmax((np.asarray(layer.data) > 0).sum(axis=(1, 2))))
    viewer.dims.set_current_step(0, z)  # a slice through segments: the canvas draws them
    assert (canvas_pixels(viewer)[..., :3].max(axis=-1) > 0).mean() > 0.01
    monkeypatch.undo()
    again = run_pca(widget, qtbot)
    assert again is not result and again.params.persistence == pytest.approx(0.2)


def test_a_failure_while_showing_a_result_is_a_notification_not_a_traceback(setup, qtbot, monkeypatch):
    _, _, widget = setup
    result = run_pca(widget, qtbot)
    start = notification_count()

    def broken(*args, **kwargs):
        raise RuntimeError("simulated failure while showing")

    monkeypatch.setattr(widget, "_update_auto_plots", broken)
    run_with_persistence(widget, qtbot, 0.2)
    assert_error_shown(widget, start, "simulated failure while showing")
    monkeypatch.undo()
    assert widget.run_button.isEnabled()
    again = run_pca(widget, qtbot)
    assert again is not result


# --------------------------------------------------------------------------- gone during a run
def test_layer_removed_during_a_run_gets_nothing(setup, qtbot, monkeypatch):
    viewer, layer, widget = setup
    first = run_pca(widget, qtbot)
    colours = layer_rgba(layer, first.segment_ids)
    gate = Gate(monkeypatch)
    widget.grid_spin.blockSignals(True)
    widget.grid_spin.setValue(32)  # the gated run computes other colours
    widget.grid_spin.blockSignals(False)
    results = []
    widget.result_ready.connect(lambda: results.append(widget.result))
    widget.run()
    qtbot.waitUntil(gate.entered.is_set, timeout=TIMEOUT_MS)
    viewer.layers.remove(layer)
    assert widget.layer is None
    gate.release.set()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    qtbot.wait(50)
    assert results == [] and widget.result is None
    assert "discarded" in widget.status.text()
    assert not np.array_equal(gate.result.rgba, first.rgba)  # it computed other colours ...
    np.testing.assert_array_equal(layer_rgba(layer, first.segment_ids), colours)  # ... never applied


@pytest.mark.parametrize("how", ["close", "remove the dock"])
def test_widget_closed_during_a_run_applies_nothing(setup, qtbot, monkeypatch, how):
    # found here: the result of a run that ended after the widget closed still coloured the layer
    viewer, layer, widget = setup
    first = run_pca(widget, qtbot)
    colours = layer_rgba(layer, first.segment_ids)
    gate = Gate(monkeypatch)
    widget.grid_spin.blockSignals(True)
    widget.grid_spin.setValue(32)  # the gated run computes other colours
    widget.grid_spin.blockSignals(False)
    widget.run()
    qtbot.waitUntil(gate.entered.is_set, timeout=TIMEOUT_MS)
    worker = widget._worker
    with qtbot.waitSignal(worker.finished, timeout=TIMEOUT_MS):
        if how == "close":
            widget.close()
        else:
            viewer.window.remove_dock_widget(widget)
        gate.release.set()
    qtbot.wait(100)  # let the queued signals of the worker arrive
    assert not np.array_equal(gate.result.rgba, first.rgba)  # it computed other colours ...
    np.testing.assert_array_equal(layer_rgba(layer, first.segment_ids), colours)  # ... never applied
    # the viewer carries on; the closed widget no longer follows its layers
    listed = widget.layer_combo.count()
    viewer.add_labels(np.ones((2, 2, 2), np.uint8), name="later")
    assert widget.layer_combo.count() == listed


def test_a_run_failing_after_the_widget_closed_is_a_notification(setup, qtbot, monkeypatch):
    viewer, layer, widget = setup
    first = run_pca(widget, qtbot)
    colours = layer_rgba(layer, first.segment_ids)
    gate = Gate(monkeypatch, error=RuntimeError("simulated failure after closing"))
    widget.run()
    qtbot.waitUntil(gate.entered.is_set, timeout=TIMEOUT_MS)
    start = notification_count()
    with qtbot.waitSignal(widget._worker.finished, timeout=TIMEOUT_MS):
        viewer.window.remove_dock_widget(widget)
        gate.release.set()
    qtbot.wait(100)
    assert any(sev == "error" and "simulated failure after closing" in msg for sev, msg in notifications_since(start))
    np.testing.assert_array_equal(layer_rgba(layer, first.segment_ids), colours)


# --------------------------------------------------------------------------- cancel
class StageGate:
    """Blocks the calls of ``module.name`` until released."""

    def __init__(self, monkeypatch, module, name):
        self.entered = threading.Event()
        self.release = threading.Event()
        self.returned = []
        real = getattr(module, name)

        def gated(*args, **kwargs):
            self.entered.set()
            assert self.release.wait(30), "the test never released the stage"
            out = real(*args, **kwargs)
            self.returned.append(out)
            return out

        monkeypatch.setattr(module, name, gated)


def test_cancel_during_a_run_stops_at_the_next_stage_and_keeps_the_previous_state(setup, qtbot, monkeypatch):
    from napari_volume_puzzle.auto import density, morse

    _viewer, layer, widget = setup
    first = run_pca(widget, qtbot)
    colours = layer_rgba(layer, first.segment_ids)
    gate = StageGate(monkeypatch, density, "kde_grid")
    later = []
    real_morse = morse.morse_smale
    monkeypatch.setattr(morse, "morse_smale", lambda *a, **k: later.append(1) or real_morse(*a, **k))
    widget.grid_spin.blockSignals(True)
    widget.grid_spin.setValue(32)  # the run would give other colours
    widget.grid_spin.blockSignals(False)
    results = []
    widget.result_ready.connect(lambda: results.append(widget.result))
    widget.run()
    qtbot.waitUntil(gate.entered.is_set, timeout=TIMEOUT_MS)  # in the density stage
    widget.persistence_spin.setValue(0.3)  # a recompute asked for meanwhile waits for the run
    qtbot.waitUntil(lambda: widget._pending_recompute, timeout=5000)
    start = notification_count()
    widget.cancel_button.click()
    assert widget.busy and "cancelling Run" in widget.status.text()  # the stage itself runs on
    assert not widget.cancel_button.isEnabled() and not widget.run_button.isEnabled()
    gate.release.set()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    qtbot.wait(400)  # longer than the recompute's debounce: it was dropped with the run
    assert not widget.busy
    assert len(gate.returned) == 1 and later == []  # stopped at the end of the density stage
    assert results == [] and widget.result is first
    np.testing.assert_array_equal(layer_rgba(layer, first.segment_ids), colours)
    phrase = "Run cancelled: the previous result and colours are kept"
    assert widget.last_message == ("info", phrase) and widget.status.text() == phrase
    assert ("info", phrase) in notifications_since(start)
    assert widget.progress.format() == "cancelled" and widget.run_button.isEnabled()
    monkeypatch.undo()
    again = run_pca(widget, qtbot)
    assert again is not first and again.params.persistence == pytest.approx(0.3)


def test_cancel_during_measuring_drops_the_table_when_it_arrives(setup, qtbot, monkeypatch):
    from napari_volume_puzzle.data import measure

    _viewer, _layer, widget = setup
    table, label, attributes = widget.table, widget.table_label.text(), widget.selected_attributes()
    gate = StageGate(monkeypatch, measure, "measure_segments")  # no progress hook inside
    widget.measure()
    qtbot.waitUntil(gate.entered.is_set, timeout=TIMEOUT_MS)
    start = notification_count()
    widget.cancel()
    gate.release.set()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    qtbot.wait(50)
    assert len(gate.returned) == 1  # it measured, and the table it made was dropped
    assert widget.table is table and widget.table_label.text() == label
    assert widget.selected_attributes() == attributes
    phrase = "Measure attributes cancelled: the attribute table is unchanged"
    assert widget.last_message == ("info", phrase)
    assert ("info", phrase) in notifications_since(start)
    assert widget.measure_button.isEnabled()


def test_a_lazy_layer_is_measured_block_by_block_and_cancel_stops_between_blocks(shown_viewer, qtbot, monkeypatch):
    import dask.array as da

    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget
    from napari_volume_puzzle.data import chunked
    from napari_volume_puzzle.data.measure import measure_segments

    rng = np.random.default_rng(1)
    coarse = rng.integers(0, 200, size=(32, 16, 16)).astype(np.uint32) * 70001  # ids above 65535
    vol = np.repeat(np.repeat(np.repeat(coarse, 8, 0), 8, 1), 8, 2)  # 256 x 128 x 128: two blocks
    layer = shown_viewer.add_labels(da.from_array(vol, chunks=(64, 128, 128)), name="lazy")
    widget = VolumePuzzleWidget(shown_viewer)
    shown_viewer.window.add_dock_widget(widget, name="Volume Puzzle")
    widget.select_layer(layer)
    stages = []
    widget.progress_changed.connect(lambda stage, f: stages.append(f))
    with qtbot.waitSignal(widget.busy_changed, timeout=TIMEOUT_MS, check_params_cb=lambda b: not b):
        widget.measure()
    expected = measure_segments(vol)
    np.testing.assert_array_equal(widget.table.ids, expected["label"].to_numpy().astype(np.uint64))
    np.testing.assert_array_equal(widget.table.column("voxel_count"), expected["voxel_count"].to_numpy(float))
    assert stages[-1] == pytest.approx(1.0) and len(stages) >= 3  # a step per block
    table = widget.table
    gate = StageGate(monkeypatch, chunked, "_block_moments")
    widget.measure()
    qtbot.waitUntil(gate.entered.is_set, timeout=TIMEOUT_MS)
    start = notification_count()
    widget.cancel()
    gate.release.set()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    phrase = "Measure attributes cancelled: the attribute table is unchanged"
    assert widget.table is table and ("info", phrase) in notifications_since(start)
    assert not [m for m in notifications_since(start) if m[0] == "error"]


# --------------------------------------------------------------------------- GL
GL_OUT_OF_MEMORY = "OpenGL got errors (Check before draw): GL_OUT_OF_MEMORY"


@pytest.mark.parametrize("order", ["3D first", "renderer first"])
def test_texture_allocation_failure_falls_back_with_a_message(setup, qtbot, monkeypatch, order):
    from vispy.gloo import Texture3D

    from napari_volume_puzzle.render import visual

    viewer, layer, widget = setup
    result = run_pca(widget, qtbot)
    n_layers = len(viewer.layers)
    start = notification_count()

    class OutOfMemory(Texture3D):  # only the custom visual's volume textures fail
        def set_data(self, *args, **kwargs):
            raise RuntimeError(GL_OUT_OF_MEMORY)

    monkeypatch.setattr(visual, "Texture3D", OutOfMemory)
    try:
        if order == "3D first":  # ticked by default: going 3D brings the view
            viewer.dims.ndisplay = 3
        else:
            widget.renderer_check.setChecked(False)
            viewer.dims.ndisplay = 3
            widget.renderer_check.setChecked(True)
        qtbot.waitUntil(lambda: not widget.renderer_check.isChecked(), timeout=TIMEOUT_MS)
        # fell back: napari's own rendering of the user's layer shows the colours, with a warning
        assert not widget.renderer_check.isChecked()
        assert widget.last_message[0] == "warning" and "GL_OUT_OF_MEMORY" in widget.last_message[1]
        assert any("GL_OUT_OF_MEMORY" in msg for _, msg in notifications_since(start))
        assert len(viewer.layers) == n_layers and layer.visible
        np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), result.rgba, atol=1e-6)
    finally:  # a half-built puzzle layer has no vispy view: napari cannot close the viewer with it
        for leftover in [ly for ly in viewer.layers if ly is not layer]:
            with contextlib.suppress(KeyError):
                viewer.layers.remove(leftover)


def test_upload_failure_of_a_shown_view_gives_napari_its_node_back(setup, qtbot, monkeypatch):
    """The view drew; then an edit needs a new upload and the GL side fails: napari's own
    node comes back in the same colours, the view is given up with a warning."""
    from napari_volume_puzzle._napari import _private
    from napari_volume_puzzle.render import visual

    viewer, layer, widget = setup
    result = run_pca(widget, qtbot)
    n_layers = len(viewer.layers)
    viewer.dims.ndisplay = 3  # ticked by default: the view is prepared in the background
    qtbot.waitUntil(lambda: widget._puzzle is not None, timeout=TIMEOUT_MS)
    qtbot.wait(100)
    handle = widget._puzzle
    assert handle is not None and handle.gl_failure is None
    view = _private.vispy_layer_of(viewer, handle.layer)
    assert isinstance(view.node, visual.LabelVolume)
    start = notification_count()

    def out_of_memory(self, *args, **kwargs):
        raise RuntimeError(GL_OUT_OF_MEMORY)

    monkeypatch.setattr(visual.LabelVolumeVisual, "set_data", out_of_memory)
    painted = int(result.segment_ids[0])
    layer.data_setitem(np.nonzero(layer.data == painted), int(result.segment_ids[1]))  # a new upload
    qtbot.waitUntil(lambda: not widget.renderer_check.isChecked(), timeout=5000)
    assert not isinstance(view.node, visual.LabelVolume)  # napari's node is back in the scene
    assert "GL_OUT_OF_MEMORY" in (handle.gl_failure or "")
    assert widget.last_message[0] == "warning" and "GL_OUT_OF_MEMORY" in widget.last_message[1]
    assert any("GL_OUT_OF_MEMORY" in msg for _, msg in notifications_since(start))
    assert len(viewer.layers) == n_layers and layer.visible
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), result.rgba, atol=1e-6)


# --------------------------------------------------------------------------- saving
def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def _read_only(*args, **kwargs):
    raise PermissionError(errno.EACCES, "Permission denied")


@pytest.mark.parametrize(
    ("target", "fault", "phrase"),
    [("replace", _disk_full, "No space left"), ("fdopen", _read_only, "Permission denied")],
    ids=["disk full", "read-only folder"],
)
@pytest.mark.parametrize("what", ["result", "transfer function"])
def test_a_save_that_fails_keeps_the_previous_file(setup, qtbot, monkeypatch, tmp_path, target, fault, phrase, what):
    from napari_volume_puzzle import _serialize
    from napari_volume_puzzle._napari.widget import _controls
    from napari_volume_puzzle.auto.pipeline import load_result
    from napari_volume_puzzle.transfer import load_transfer_function

    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    path = tmp_path / "saved.json"
    monkeypatch.setattr(_controls.QFileDialog, "getSaveFileName", staticmethod(lambda *a, **k: (str(path), "JSON")))
    button = widget.save_result_button if what == "result" else widget.save_tf_button
    button.click()  # through the dialog: a first save that works
    before = path.read_bytes()
    widget.set_peak_opacity(0, 0.3)  # something new to save
    edited = widget.result
    start = notification_count()
    monkeypatch.setattr(_serialize.os, target, fault)
    button.click()
    monkeypatch.undo()
    assert_error_shown(widget, start, phrase)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["saved.json"]  # no temporary file left
    # the previous file is whole and loads; the widget keeps the edited state
    if what == "result":
        np.testing.assert_array_equal(load_result(path).rgba, result.rgba)
    else:
        assert load_transfer_function(path) == result.transfer
    assert widget.result is edited
    np.testing.assert_allclose(layer_rgba(layer, edited.segment_ids), edited.rgba, atol=1e-6)
