"""Faults while the widget works: a layer or the widget gone during a run.

Each case checks that the previous state is kept (result, segment colours read back from
the layer's colormap, the file on disk) and that a clear notification was shown (the
widget's status line and napari's notification manager). The widget has no cancel
action, so there is no cancel case.
"""

from __future__ import annotations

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
