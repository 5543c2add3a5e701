"""The parts of the dock widget, each built on its own (no viewer, no main widget).

The job row runs, cancels and reports jobs; the source box lists Labels layers, finds and
measures tables; the Automatic tab shows a result and emits its edits; the 1D and 2D tabs
build the transfer functions they show; the curve follower throttles drags; the look
highlights a selection; the custom view gives up when its preparation fails. Expected
values are computed independently of the parts.
"""

from __future__ import annotations

import inspect
import threading
import warnings
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

TIMEOUT_MS = 60_000


# --------------------------------------------------------------------------- the job row
def test_cancel_is_enabled_while_a_job_runs_and_a_cancelled_job_changes_nothing(qtbot):
    from napari_volume_puzzle._napari.widget._jobs import JobPanel

    jobs = JobPanel()
    qtbot.addWidget(jobs)
    entered, release = threading.Event(), threading.Event()
    state = {"value": "previous"}
    busy, messages = [], []
    jobs.busy_changed.connect(busy.append)
    jobs.message.connect(lambda level, text: messages.append((level, text)))

    def job(progress):
        progress("first", 0.25)
        entered.set()
        assert release.wait(30)
        progress("second", 0.5)  # after Cancel: raises, the job stops here
        return "new"

    assert not jobs.cancel_button.isEnabled() and not jobs.busy
    jobs.start(job, lambda value: state.update(value=value), "Test job", kept="the old value stays")
    assert jobs.busy and jobs.cancel_button.isEnabled() and busy == [True]
    assert jobs.status.text() == "Test job..."
    assert entered.wait(30)
    assert jobs.refuse_if_busy() and "busy" in jobs.status.text()
    jobs.cancel_button.click()
    assert not jobs.cancel_button.isEnabled() and jobs.cancel_button.text() == "Cancelling..."
    assert "cancelling Test job" in jobs.status.text()
    release.set()
    qtbot.waitUntil(lambda: not jobs.busy, timeout=TIMEOUT_MS)
    assert state["value"] == "previous"
    assert busy == [True, False]
    assert messages == [("info", "Test job cancelled: the old value stays")] and jobs.last_message == messages[0]
    assert jobs.progress.format() == "cancelled" and jobs.progress.value() == 0
    assert not jobs.cancel_button.isEnabled() and jobs.cancel_button.text() == "Cancel"


def test_a_finished_job_shows_its_value_progress_and_warnings_and_a_failure_is_an_error(qtbot):
    from napari_volume_puzzle._napari.widget._jobs import JobPanel

    jobs = JobPanel()
    qtbot.addWidget(jobs)
    got, stages, messages = [], [], []
    jobs.progress_changed.connect(lambda stage, fraction: stages.append((stage, fraction)))
    jobs.message.connect(lambda level, text: messages.append((level, text)))

    def job(progress):
        warnings.warn("a warning of the job", UserWarning, stacklevel=1)
        progress("half", 0.5)
        return threading.get_ident()

    with qtbot.waitSignal(jobs.busy_changed, timeout=TIMEOUT_MS, check_params_cb=lambda b: not b):
        jobs.start(job, got.append, "Good job")
    assert got and got[0] != threading.get_ident()  # the job ran in another thread, done() in this one
    assert stages == [("half", 0.5)] and jobs.progress.value() == 50 and jobs.progress.format() == "half %p%"
    assert messages == [("warning", "a warning of the job")]

    def failing(progress):
        raise RuntimeError("it broke")

    with qtbot.waitSignal(jobs.busy_changed, timeout=TIMEOUT_MS, check_params_cb=lambda b: not b):
        jobs.start(failing, got.append, "Bad job")
    assert len(got) == 1
    assert jobs.last_message == ("error", "Bad job: it broke") and jobs.status.text() == "Bad job: it broke"
    assert not jobs.busy and not jobs.refuse_if_busy()


# --------------------------------------------------------------------------- the source box
def _labels(n=6, features=True):
    from napari.layers import Labels

    data = np.zeros((4, 6, 8), np.uint16)
    for k in range(1, n + 1):
        data[k % 4, k - 1, : k + 1] = k
    if not features:
        return Labels(data, name="plain")
    feats = pd.DataFrame({"index": np.arange(1, n + 1), "size": np.arange(1, n + 1) * 2.0, "kind": list("abcabc"[:n])})
    return Labels(data, features=feats, name="segments")


def test_the_source_box_lists_only_labels_layers_and_keeps_the_current_one(qtbot):
    from napari.layers import Image, Points

    from napari_volume_puzzle._napari.widget._jobs import JobPanel
    from napari_volume_puzzle._napari.widget._source import SourcePanel

    jobs = JobPanel()
    panel = SourcePanel(jobs)
    qtbot.addWidget(panel)
    first, second, own = _labels(), _labels(features=False), _labels(features=False)
    own.name = "view layer"
    image = Image(np.zeros((4, 6, 8), np.float32), name="intensity")
    layers = [first, image, Points(np.zeros((1, 3)), name="points"), own, second]
    chosen = []
    panel.layer_chosen.connect(chosen.append)
    changed, layer = panel.refresh(layers, current=None, active=first, own=lambda ly: ly is own)
    assert changed and layer is first  # the active one
    assert [panel.layer_combo.itemText(i) for i in range(panel.layer_combo.count())] == ["segments", "plain"]
    assert [panel.image_combo.itemText(i) for i in range(panel.image_combo.count())] == ["(none)", "intensity"]
    assert panel.layer is first and chosen == []  # refresh emits nothing
    assert panel.refresh(layers, current=first, own=lambda ly: ly is own) == (False, None)  # the same Labels layers
    assert panel.refresh(layers, current=first)[0]  # the view layer is one more: listed without ``own``
    changed, layer = panel.refresh([second, first], current=first)
    assert changed and layer is first  # reordered: the current one stays
    assert panel.refresh([image], current=first) == (True, None) and panel.layer is None
    panel.refresh(layers, current=None, active=None, own=lambda ly: ly is own)
    assert panel.layer is second  # neither current nor active: the last one
    panel.select_layer(first)
    assert chosen == [first]
    with pytest.raises(ValueError, match="not a Labels layer"):
        panel.select_layer(image)


def test_the_source_box_finds_the_layer_table_and_ticks_its_attributes(qtbot):
    from napari_volume_puzzle._napari.widget._jobs import JobPanel
    from napari_volume_puzzle._napari.widget._source import SourcePanel

    panel = SourcePanel(JobPanel())
    qtbot.addWidget(panel)
    layer = _labels()
    table, source = panel.table_of(layer)
    assert source == "layer features" and table.ids.tolist() == [1, 2, 3, 4, 5, 6]
    np.testing.assert_array_equal(table.column("size"), np.arange(1, 7) * 2.0)
    assert panel.table_of(_labels(features=False)) == (None, "")
    ticks = []
    panel.attributes_ticked.connect(lambda: ticks.append(1))
    panel.show_table(table, source)
    assert ticks == []  # listing emits nothing
    assert panel.selected_attributes() == ["size", "kind"]
    assert panel.attribute_list.item(1).text() == "kind (categorical)"
    assert panel.table_label.text() == "6 segments, 1 numeric and 1 categorical attributes (layer features)"
    panel.set_attributes(["kind"])
    assert panel.selected_attributes() == ["kind"] and ticks
    panel.check_all(True)
    assert panel.selected_attributes() == ["size", "kind"]
    panel.show_table(None, "", has_layer=False)
    assert panel.selected_attributes() == [] and panel.table_label.text() == "no Labels layer"


def test_the_source_box_measures_in_a_worker_and_keeps_the_table_for_the_layer(qtbot):
    from napari.layers import Image

    from napari_volume_puzzle._napari.widget._jobs import JobPanel
    from napari_volume_puzzle._napari.widget._source import OWN_TABLE, SourcePanel
    from napari_volume_puzzle.data.measure import measure_segments

    jobs = JobPanel()
    panel = SourcePanel(jobs)
    qtbot.addWidget(panel)
    layer = _labels(features=False)
    layer.scale = (2.0, 1.0, 1.0)
    wrong = Image(np.zeros((2, 2, 2), np.float32), name="wrong")
    panel.refresh([layer, wrong])
    panel.image_combo.setCurrentText("wrong")
    panel.measure()
    assert not jobs.busy and jobs.last_message[0] == "error" and "has shape" in jobs.last_message[1]
    panel.image_combo.setCurrentIndex(0)
    busy = []
    jobs.busy_changed.connect(lambda b: (busy.append(b), panel.set_busy(b)))
    with qtbot.waitSignal(panel.table_loaded, timeout=TIMEOUT_MS) as loaded:
        panel.measure()
        assert not panel.measure_button.isEnabled()
    table, source = loaded.args
    expected = measure_segments(np.asarray(layer.data), spacing=(2.0, 1.0, 1.0))
    assert source == OWN_TABLE
    np.testing.assert_allclose(table.column("volume"), expected["volume"].to_numpy(float))
    qtbot.waitUntil(lambda: not jobs.busy, timeout=TIMEOUT_MS)
    assert busy == [True, False] and panel.measure_button.isEnabled()
    assert jobs.status.text() == f"measured {len(table)} segments"
    assert panel.table_of(layer) == (table, OWN_TABLE)  # kept for the layer ...
    panel.forget_table(layer)
    assert panel.table_of(layer) == (None, "")  # ... until its features change
    panel.refresh([wrong])
    panel.load_table("nothing.csv")
    assert jobs.last_message == ("error", "Load table: no Labels layer selected")


# --------------------------------------------------------------------------- the Automatic tab
@pytest.fixture(scope="module")
def small_result():
    import napari_volume_puzzle as vp

    rng = np.random.default_rng(0)
    xy = np.repeat([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], 40, axis=0) + rng.normal(size=(120, 2))
    table = vp.SegmentTable.from_dataframe(pd.DataFrame({"label": np.arange(1, 121), "a": xy[:, 0], "b": xy[:, 1]}))
    return table, vp.auto_transfer_function(table, method="pca", grid_size=48, seed=0)


def test_the_automatic_tab_shows_a_result_and_emits_its_edits(qtbot, small_result):
    from napari_volume_puzzle._napari.widget._auto import AutoPanel

    _, result = small_result
    panel = AutoPanel()
    qtbot.addWidget(panel)
    panel.resize(500, 1200)
    panel.show()
    qtbot.waitExposed(panel)
    assert not panel.valley_button.isEnabled() and not panel.sigma_editor.isEnabled()
    panel.rebuild_peaks(result)
    panel.update_controls(result)
    panel.update_plots(result)
    assert result.n_peaks >= 2 and len(panel.peak_opacity_sliders) == result.n_peaks
    assert panel.valley_button.isEnabled() and panel.save_result_button.isEnabled()
    assert len([m for m in panel.density_plot.markers if m.shape == "^"]) == result.n_peaks
    np.testing.assert_allclose(panel.embedding_plot.scatter.rgba, result.rgba, atol=1e-6)  # the plain style
    edits = []
    panel.peak_opacity_edited.connect(lambda k, a: edits.append((k, a)))
    panel.peak_opacity_sliders[1].setValue(30)
    assert edits == [(1, pytest.approx(0.3))]
    sigma = []
    panel.sigma_edited.connect(sigma.append)
    panel.sigma_editor.value = [(0, 0.5), (1, 1)]
    np.testing.assert_array_equal(sigma[-1], [[0, 0.5], [1, 1]])
    wanted, prepared = [], []
    panel.recompute_wanted.connect(lambda: wanted.append(1))
    panel.preparation_changed.connect(lambda: prepared.append(1))
    panel.grid_spin.setValue(40)
    panel.auto_form.transform.value = "none"
    assert wanted and prepared
    # a click on a peak's triangle selects that peak
    selected = []
    panel.peak_selected.connect(selected.append)
    canvas = panel.density_plot
    x, y = next(xy for m, xy in canvas.drawn_markers() if m.shape == "^" and m.text == "1")
    u, v = canvas.to_plot(x, y)
    canvas.clicked.emit(u, v)
    assert selected == [1] and panel.selected_peak == 1
    assert not panel.select_peak(result.n_peaks)  # no such peak
    panel.set_busy(True)
    assert not panel.run_button.isEnabled() and panel.run_button.text() == "Running..."
    panel.update_controls(None)
    assert panel.peak_opacity_sliders == [] and panel.density_plot.image is None


def test_the_automatic_tab_previews_the_preparation(qtbot, small_result, monkeypatch):
    from napari_volume_puzzle._napari.widget import _auto
    from napari_volume_puzzle.data.prepare import prepare_attributes

    table, result = small_result
    panel = _auto.AutoPanel()
    qtbot.addWidget(panel)
    panel.show_preview(table, ["a", "b"])
    view = panel.prep_view
    assert view.title.text() == "Preparation (preview)"
    decisions = prepare_attributes(table, ["a", "b"])[1].decisions
    assert [r.name for r in view.rows] == [d.name for d in decisions]
    assert [view.cell(d.name, "Scaling") for d in decisions] == [d.scaling for d in decisions]
    monkeypatch.setattr(_auto, "PREVIEW_MAX_WORK", 10)
    panel.show_preview(table, ["a", "b"])
    assert "no preview for 120 segments x 2 attributes" in view.note.text()
    panel.show_preview(None, ["a"])
    assert "no attribute table" in view.note.text()
    panel.show_result_preparation(result, table)
    assert view.title.text() == "Preparation of the result"


# --------------------------------------------------------------------------- the 1D and 2D tabs
def test_the_1d_tab_builds_the_transfer_function_it_shows(qtbot, small_result):
    from napari_volume_puzzle._napari.widget._manual import CUSTOM_COLORMAP, Tab1D
    from napari_volume_puzzle.transfer import COLORMAPS, DEFAULT_COLORMAP, TransferFunction1D

    table, _ = small_result
    tab = Tab1D()
    qtbot.addWidget(tab)
    names = [tab.colormap_combo.itemText(i) for i in range(tab.colormap_combo.count())]
    assert names == list(COLORMAPS) and tab.colormap_combo.currentText() == DEFAULT_COLORMAP
    assert tab.transfer() is None
    edited = []
    tab.edited.connect(lambda: edited.append(1))
    tab.set_attributes(["a", "b"])
    assert edited == [] and tab.attribute_combo.currentText() == "a"
    tab.attribute_combo.setCurrentText("b")
    tab.colormap_combo.setCurrentText("magma")
    tab.opacity.value = [(0, 0.1), (0.5, 1), (1, 0.2)]
    assert len(edited) == 4  # a script's curve edit is a move and its finish, both at once
    tf = tab.transfer()
    assert tf == TransferFunction1D("b", "magma", [(0, 0.1), (0.5, 1), (1, 0.2)])
    tab.show_plot(table, tf)
    lo, hi = np.nanmin(table.column("b")), np.nanmax(table.column("b"))
    assert tab.plot.image is not None
    np.testing.assert_allclose(tab.opacity.colormap[-1], tf.colormap(np.array([1.0]))[0])
    assert tab.opacity.histogram is not None and tab.opacity.histogram.max() == pytest.approx(1.0)
    ids, u = tab.points(table, tf)
    assert ids is table.ids
    np.testing.assert_allclose(u, (table.column("b") - lo) / (hi - lo))
    # a loaded one, with a colormap that has no name
    loaded = TransferFunction1D("a", [(0, 0, 0), (1, 0.5, 0)], [(0.2, 0.3), (0.8, 0.9)], (0.0, 5.0))
    tab.set_transfer(loaded)
    assert tab.colormap_combo.currentText() == CUSTOM_COLORMAP and len(edited) == 4
    assert tab.transfer() == TransferFunction1D(
        "a", loaded.colormap, [(0, 0.3), (0.2, 0.3), (0.8, 0.9), (1, 0.9)], (0, 5)
    )
    with pytest.raises(ValueError, match="'c' is not a numeric attribute"):
        tab.set_transfer(TransferFunction1D("c"))


def test_the_2d_tab_builds_the_transfer_function_it_shows(qtbot, small_result):
    from napari_volume_puzzle._napari.widget._manual import FALLBACK_COLORMAP, Tab2D
    from napari_volume_puzzle.transfer import DEFAULT_COLORMAPS_2D, TransferFunction2D

    table, _ = small_result
    tab = Tab2D()
    qtbot.addWidget(tab)
    assert tuple(c.currentText() for c in tab.colormap_combos) == DEFAULT_COLORMAPS_2D
    tab.set_attributes(["a", "b"])
    assert tab.axes == ("a", "b")
    edited = []
    tab.edited.connect(lambda: edited.append(1))
    tab.mix_slider.setValue(20)
    tab.opacities[1].value = [(0, 1), (1, 0.5)]
    assert len(edited) == 3
    tf = tab.transfer()
    assert tf == TransferFunction2D(("a", "b"), DEFAULT_COLORMAPS_2D, ([(0, 1), (1, 1)], [(0, 1), (1, 0.5)]), mix=0.2)
    tab.show_plot(table, tf, tf.evaluate(table))
    np.testing.assert_allclose(tab.plot.scatter.rgba, tf.evaluate(table), atol=1e-6)
    ids, u, v = tab.points(table, tf)
    assert np.nanmin(u) == 0 and np.nanmax(v) == 1 and ids is table.ids
    odd = TransferFunction2D(("b", "a"), ("green", [(0, 0, 0), (1, 1, 0)]), mix=0.75)
    assert tab.set_transfer(odd)  # the unnamed colormap shows as the fallback
    assert tab.axes == ("b", "a") and tab.colormap_combos[1].currentText() == FALLBACK_COLORMAP
    assert tab.mix_slider.value() == 75 and len(edited) == 3
    with pytest.raises(ValueError, match=r"\['z'\]"):
        tab.set_transfer(TransferFunction2D(("a", "z")))
    tab.set_busy(True)
    assert not tab.axes_button.isEnabled()


# --------------------------------------------------------------------------- shared pieces
def test_the_curve_follower_throttles_a_drag_and_calls_at_once_when_it_ends(qtbot):
    from napari_volume_puzzle._napari.widget._controls import CurveFollower
    from napari_volume_puzzle._napari.widget._curve import CurveEditor

    editor = CurveEditor()
    qtbot.addWidget(editor)
    follower = CurveFollower(interval_ms=200)
    calls = []
    follower.follow(editor, lambda: calls.append(editor.points[1, 1]))
    for y in (0.9, 0.8, 0.7):  # three moves of a drag within the interval
        editor.changed.emit(np.array([[0, 1], [1, y]]))
        editor.set_points([[0, 1], [1, y]])
    assert len(calls) == 1  # the first move at once
    qtbot.waitUntil(lambda: len(calls) == 2, timeout=3000)
    assert calls[-1] == pytest.approx(0.7)  # the latest move when the interval ends
    editor.changed.emit(editor.points)
    editor.edit_finished.emit(editor.points)
    assert len(calls) == 3  # the release at once; the pending move dropped
    qtbot.wait(300)
    assert len(calls) == 3


def test_the_look_highlights_the_selection_rings_the_picked_segment_and_describes_segments(qtbot, small_result):
    from napari_volume_puzzle._napari.widget._points import SegmentLook
    from napari_volume_puzzle._napari.widget._select import SelectionPanel

    table, result = small_result
    panel = SelectionPanel()
    qtbot.addWidget(panel)
    look = SegmentLook(panel, lambda: table, lambda: result)
    ids, rgba = result.segment_ids, result.rgba
    np.testing.assert_allclose(look.shown(ids, rgba), rgba, atol=1e-7)
    panel.apply(ids[:10])
    panel.dim_spin.setValue(0.5)
    shown = look.shown(ids, rgba)
    np.testing.assert_allclose(shown[:10, 3], 1.0)
    np.testing.assert_allclose(shown[10:, 3], rgba[10:, 3] * 0.5, atol=1e-6)
    assert look.shown(ids, rgba) is shown  # the same arrays and selection: the same colours
    u, v = np.linspace(0, 1, len(ids)), np.zeros(len(ids))
    assert look.markers(ids, u, v) == []
    look.picked = int(ids[3])
    (ring,) = look.markers(ids, u, v)
    assert (ring.u, ring.v, ring.shape) == (pytest.approx(u[3]), 0.0, "o")
    text = look.text(int(ids[3]))
    assert text.startswith(f"segment {int(ids[3])}, a=") and f"peak {int(result.peak[3])}" in text
    assert look.style.text(7) == look.text(7)


def test_the_custom_view_gives_up_when_its_preparation_fails(qtbot, monkeypatch):
    from qtpy.QtWidgets import QCheckBox

    import napari_volume_puzzle._napari.puzzle_layer as pl
    from napari_volume_puzzle._napari.widget._view import CustomView

    check = QCheckBox()
    check.setChecked(True)
    toggles, messages, layer = [], [], _labels()
    check.toggled.connect(toggles.append)
    viewer = SimpleNamespace(dims=SimpleNamespace(ndisplay=2))
    view = CustomView(
        viewer, check, lambda: layer, lambda level, text: messages.append((level, text)), lambda s, f: None
    )
    assert not view.wanted(layer)  # a 2D viewer
    viewer.dims.ndisplay = 3
    assert view.wanted(layer) and not view.wanted(None)
    assert view.is_own_layer(SimpleNamespace()) is False

    def broken(*args, **kwargs):
        raise RuntimeError("no GL here")

    monkeypatch.setattr(pl, "add_puzzle_volume_async", broken)
    view.sync(layer)
    assert not check.isChecked() and toggles == []  # unticked without a signal
    assert messages == [("warning", "custom 3D renderer unavailable (no GL here); using napari's Labels rendering")]
    assert view.pending is None and view.handle is None and not view.wanted(layer)
    assert not view.show_colors(np.array([1]), np.ones((1, 4)))  # no view: napari's colours


# --------------------------------------------------------------------------- option lists
def test_the_option_lists_come_from_the_numeric_modules(qtbot):
    from napari_volume_puzzle._napari.widget._forms import AutoParamsForm
    from napari_volume_puzzle.auto import projection
    from napari_volume_puzzle.auto.params import RECOMPUTE_PARAMETERS
    from napari_volume_puzzle.auto.pipeline import AutoResult

    keywords = [p for p in inspect.signature(AutoResult.recompute).parameters if p not in ("self", "progress")]
    assert tuple(keywords) == RECOMPUTE_PARAMETERS
    assert tuple(projection.PARAMETERS) == projection.METHODS
    form = AutoParamsForm()
    for method in form.method.choices:
        form.method.value = method
        assert form.perplexity.enabled == ("perplexity" in projection.PARAMETERS[method]), method
        assert form.n_neighbors.enabled == ("n_neighbors" in projection.PARAMETERS[method]), method


def test_value_of_reads_and_writes_each_kind_of_control(qtbot):
    from qtpy.QtWidgets import QCheckBox, QComboBox, QDoubleSpinBox, QLabel

    from napari_volume_puzzle._napari.widget._controls import ValueOf, percent_slider

    combo = QComboBox()
    combo.addItems(["a", "b"])
    seen = []
    combo.currentTextChanged.connect(seen.append)
    v = ValueOf(combo)
    v.value = "b"
    assert v.value == "b" and seen == ["b"]  # the control's own signal, as for a user's choice
    with pytest.raises(ValueError, match="not one of"):
        v.value = "c"
    check, spin, slider = QCheckBox(), QDoubleSpinBox(), percent_slider(50)
    moved = []
    slider.valueChanged.connect(moved.append)
    ValueOf(check).value = True
    ValueOf(spin).value = 0.75
    ValueOf(slider).value = 0.3
    assert check.isChecked() and spin.value() == 0.75 and slider.value() == 30 and moved == [30]
    assert ValueOf(slider).value == 0.3
    box = {"x": 1}
    other = ValueOf(QLabel(), lambda: box["x"], lambda x: box.update(x=x))
    other.value = 5
    assert other.value == 5 == box["x"]
    with pytest.raises(TypeError, match="QLabel"):
        ValueOf(QLabel())
