"""The Volume Puzzle dock widget, driven like a user would through a really shown viewer.

Colours are read back from the layer's napari colormap (``layer.colormap.map(ids)``) and
compared with transfer functions evaluated independently of the widget.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

TIMEOUT_MS = 60_000


@pytest.fixture(scope="module")
def puzzle():
    import napari_volume_puzzle as vp

    return vp.make_sphere_puzzle(grid=8, shape=48, word="V", seed=0)


@pytest.fixture
def setup(shown_viewer, puzzle, qtbot):
    """A viewer with the sample layer and the widget docked; checks the layer is untouched after."""
    from napari_volume_puzzle._napari.sample_data import puzzle_layer_data
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    data, kwargs, _ = puzzle_layer_data(puzzle, "spheres")[0]
    layer = shown_viewer.add_labels(data, **kwargs)
    features_before = layer.features.copy(deep=True)
    data_before = np.array(layer.data, copy=True)
    widget = VolumePuzzleWidget(shown_viewer)
    shown_viewer.window.add_dock_widget(widget, name="Volume Puzzle")
    yield shown_viewer, layer, widget
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    from napari_volume_puzzle.data.features import without_result_columns

    # a run adds its own prefixed columns after the user's; the user's are as they were
    pd.testing.assert_frame_equal(without_result_columns(layer.features), features_before)
    np.testing.assert_array_equal(layer.data, data_before)
    assert layer.data.dtype == data_before.dtype


def layer_rgba(layer, ids) -> np.ndarray:
    return np.asarray(layer.colormap.map(np.asarray(ids).astype(layer.data.dtype)), np.float64)


def table_of(layer):
    from napari_volume_puzzle.data.table import SegmentTable

    return SegmentTable.from_dataframe(layer.features)


def run_pca(widget, qtbot, **params):
    widget.method_combo.setCurrentText("pca")
    widget.grid_spin.blockSignals(True)
    widget.grid_spin.setValue(params.get("grid_size", 64))
    widget.grid_spin.blockSignals(False)
    with qtbot.waitSignal(widget.result_ready, timeout=TIMEOUT_MS):
        widget.run()
    return widget.result


def test_manifest_names_the_widget():
    import importlib

    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    manifest = yaml.safe_load((Path(__file__).resolve().parents[1] / "napari.yaml").read_text())
    commands = {c["id"]: c["python_name"] for c in manifest["contributions"]["commands"]}
    (contribution,) = manifest["contributions"]["widgets"]
    module, name = commands[contribution["command"]].split(":")
    assert getattr(importlib.import_module(module), name) is VolumePuzzleWidget
    assert contribution["display_name"] == "Volume Puzzle"


def test_builds_and_lists_attributes(setup, puzzle):
    viewer, layer, widget = setup
    assert widget.layer is layer
    attrs = [c for c in puzzle.features.columns if c != "label"]
    assert widget.selected_attributes() == attrs
    assert widget.attribute_list.count() == len(attrs)
    np.testing.assert_array_equal(widget.table.ids, np.sort(puzzle.features["label"].to_numpy()).astype(np.uint64))
    # a second Labels layer appears in the picker; removing it leaves the first selected
    other = viewer.add_labels(np.zeros((4, 4, 4), np.uint8), name="empty")
    assert widget.layer_combo.count() == 2
    widget.select_layer(other)
    assert widget.layer is other and widget.table is None
    widget.select_layer(layer)
    assert widget.table is not None
    viewer.layers.remove(other)
    assert widget.layer is layer and widget.layer_combo.count() == 1


def test_run_colours_the_layer_with_the_result(setup, qtbot):
    import napari_volume_puzzle as vp

    _, layer, widget = setup
    stages = []
    widget.progress_changed.connect(lambda s, f: stages.append((s, f)))
    result = run_pca(widget, qtbot)
    # the same computation outside the widget
    expected = vp.auto_transfer_function(
        table_of(layer), widget.selected_attributes(), method="pca", grid_size=64, seed=0
    )
    np.testing.assert_array_equal(result.segment_ids, expected.segment_ids)
    np.testing.assert_allclose(result.rgba, expected.rgba, atol=1e-12)
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), result.rgba, atol=1e-6)
    assert layer_rgba(layer, [0])[0, 3] == 0
    assert result.n_peaks >= 2
    assert len(widget.peak_opacity_sliders) == result.n_peaks == len(widget.peak_color_buttons)
    assert widget.progress.value() == 100
    assert [s for s, _ in stages][-1] == "done" and "projection" in [s for s, _ in stages]
    assert widget.density_plot.image is not None and widget.embedding_plot.image is not None
    assert len([m for m in widget.density_plot.markers if m.shape == "^"]) == result.n_peaks
    assert widget.embedding_plot.axis_labels == widget.density_plot.axis_labels == result.axes == ("PCA 1", "PCA 2")


def test_second_click_while_running_is_ignored(setup, qtbot):
    _, _, widget = setup
    widget.method_combo.setCurrentText("pca")
    results = []
    widget.result_ready.connect(lambda: results.append(widget.result))
    widget.run()
    first = widget._worker
    assert first is not None and not widget.run_button.isEnabled()
    widget.run()
    assert widget._worker is first
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    qtbot.wait(50)
    assert len(results) == 1


def test_peak_opacity_changes_exactly_that_peaks_segments(setup, qtbot):
    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    counts = np.bincount(result.peak[result.peak >= 0], minlength=result.n_peaks)
    k = int(np.argmax(counts))
    before = layer_rgba(layer, result.segment_ids)
    widget.peak_opacity_sliders[k].setValue(30)
    after = layer_rgba(layer, result.segment_ids)
    alphas = result.transfer.peak_opacity.copy()
    alphas[k] = 0.3
    # independent evaluation of C and alpha for the edited peak
    s = result.sigma
    ok = (result.peak >= 0) & np.isfinite(s)
    expected_alpha = np.where(ok, alphas[np.maximum(result.peak, 0)] * np.interp(s, [0, 1], [0, 1]), 0)
    np.testing.assert_allclose(after[:, 3], expected_alpha, atol=1e-6)
    mine = result.peak == k
    np.testing.assert_array_equal(after[~mine], before[~mine])
    np.testing.assert_allclose(after[mine, :3], before[mine, :3], atol=1e-7)
    assert np.any(after[mine, 3] != before[mine, 3])
    assert widget.result.transfer.peak_opacity[k] == pytest.approx(0.3)


def test_peak_colour_valley_colour_and_alpha_sigma(setup, qtbot):
    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    widget.set_peak_color(0, (1.0, 0.0, 0.0))
    widget.set_valley_color((0.0, 0.0, 1.0))
    widget.sigma_editor.value = [(0, 0.2), (0.25, 0.2), (0.5, 0.6), (0.75, 1.0), (1, 1.0)]
    got = layer_rgba(layer, result.segment_ids)
    ok = (result.peak >= 0) & np.isfinite(result.sigma)
    s = np.where(ok, result.sigma, 0)
    peak_rgb = result.transfer.peak_colors[np.maximum(result.peak, 0)].copy()
    peak_rgb[result.peak == 0] = (1, 0, 0)
    rgb = s[:, None] * peak_rgb + (1 - s[:, None]) * np.array([0.0, 0.0, 1.0])
    alpha = result.transfer.peak_opacity[np.maximum(result.peak, 0)] * np.interp(
        s, [0, 0.25, 0.5, 0.75, 1], [0.2, 0.2, 0.6, 1.0, 1.0]
    )
    np.testing.assert_allclose(got[ok, :3], rgb[ok], atol=1e-6)
    np.testing.assert_allclose(got[ok, 3], alpha[ok], atol=1e-6)


def test_recompute_on_persistence_change(setup, qtbot):
    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    with qtbot.waitSignal(widget.result_ready, timeout=TIMEOUT_MS):
        widget.persistence_spin.setValue(0.5)
    new = widget.result
    assert new.params.persistence == 0.5
    np.testing.assert_array_equal(new.embedding, result.embedding)  # projection kept
    expected = result.recompute(persistence=0.5)
    assert new.n_peaks == expected.n_peaks <= result.n_peaks
    np.testing.assert_allclose(layer_rgba(layer, new.segment_ids), expected.rgba, atol=1e-6)


def test_1d_tab_applies_the_expected_colours(setup):
    from napari_volume_puzzle.transfer import TransferFunction1D

    _, layer, widget = setup
    widget.tabs.setCurrentIndex(1)
    widget.attr1d_combo.setCurrentText("attr_2")
    widget.cmap1d_combo.setCurrentText("magma")
    widget.opacity1d.value = [(0, 0), (0.5, 0.5), (1, 1)]
    table = table_of(layer)
    expected = TransferFunction1D("attr_2", "magma", [(0, 0), (0.5, 0.5), (1, 1)]).evaluate(table)
    np.testing.assert_allclose(layer_rgba(layer, table.ids), expected, atol=1e-6)
    # the colour really follows the attribute: the largest value gets magma's last colour
    # (the published map's last entry, 0.987053 0.991438 0.749504)
    top = int(np.argmax(table.column("attr_2")))
    np.testing.assert_allclose(layer_rgba(layer, table.ids)[top], [0.987053, 0.991438, 0.749504, 1], atol=1e-6)
    assert widget.plot_1d.image is not None


def test_2d_tab_applies_the_expected_colours(setup):
    from napari_volume_puzzle.transfer import TransferFunction2D

    _, layer, widget = setup
    widget.tabs.setCurrentIndex(2)
    widget.attr2d_combos[0].setCurrentText("attr_0")
    widget.attr2d_combos[1].setCurrentText("attr_3")
    widget.cmap2d_combos[0].setCurrentText("green")
    widget.cmap2d_combos[1].setCurrentText("blue")
    widget.opacity2d[0].value = [(0, 0.2), (0.5, 1), (1, 1)]
    widget.opacity2d[1].value = [(0, 1), (0.5, 1), (1, 0.4)]
    widget.mix_slider.setValue(25)
    table = table_of(layer)
    a, b = table.column("attr_0"), table.column("attr_3")
    u = (a - a.min()) / (a.max() - a.min())
    v = (b - b.min()) / (b.max() - b.min())
    rgb = 0.75 * np.column_stack([0 * u, u, 0 * u]) + 0.25 * np.column_stack([0 * v, 0 * v, v])
    alpha = np.interp(u, [0, 0.5, 1], [0.2, 1, 1]) * np.interp(v, [0, 0.5, 1], [1, 1, 0.4])
    got = layer_rgba(layer, table.ids)
    np.testing.assert_allclose(got[:, :3], rgb, atol=1e-6)
    np.testing.assert_allclose(got[:, 3], alpha, atol=1e-6)
    tf = TransferFunction2D(
        ("attr_0", "attr_3"), ("green", "blue"), ([(0, 0.2), (0.5, 1), (1, 1)], [(0, 1), (0.5, 1), (1, 0.4)]), mix=0.25
    )
    np.testing.assert_allclose(got, tf.evaluate(table), atol=1e-6)
    assert widget.plot_2d.image is not None


def test_no_attributes_selected_is_an_error_message(setup, qtbot):
    _, layer, widget = setup
    before = layer_rgba(layer, [1, 2, 3])
    widget.set_attributes([])
    widget.run()
    assert not widget.busy
    assert widget.last_message[0] == "error" and "no attributes" in widget.last_message[1]
    assert "no attributes" in widget.status.text()
    np.testing.assert_array_equal(layer_rgba(layer, [1, 2, 3]), before)


def test_tiny_table_and_numerics_errors_are_messages(shown_viewer, qtbot):
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    data = np.zeros((6, 6, 6), np.uint16)
    data[1, 1, 1], data[3, 3, 3], data[4, 4, 4], data[5, 5, 5] = 7, 9, 11, 13
    widget = VolumePuzzleWidget(shown_viewer)
    widget.run()  # no layer at all
    assert widget.last_message[0] == "error" and "no Labels layer" in widget.last_message[1]
    two = pd.DataFrame({"index": [7, 9], "a": [1.0, 2.0], "b": [3.0, 1.0]})
    shown_viewer.add_labels(data, features=two, name="two rows")
    assert len(widget.table) == 2
    widget.run()
    assert widget.last_message[0] == "error" and "at least 3" in widget.last_message[1]
    # an error raised by the numerics in the worker: every selected value missing
    nan = pd.DataFrame({"index": [7, 9, 11, 13], "a": [np.nan] * 4, "b": [1.0, 2, 3, 4]})
    layer = shown_viewer.add_labels(data, features=nan, name="missing")
    assert widget.layer is not layer  # a new layer does not take over the widget
    widget.select_layer(layer)
    assert widget.layer is layer and len(widget.table) == 4
    widget.set_attributes(["a"])
    widget.method_combo.setCurrentText("pca")
    widget.run()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    assert widget.last_message[0] == "error" and "no finite values" in widget.last_message[1]
    assert widget.result is None
    # a bad table (a segment listed twice) is an error message, not a traceback
    dup = pd.DataFrame({"index": [7, 7, 9], "a": [1.0, 2.0, 3.0]})
    bad = shown_viewer.add_labels(data, features=dup, name="duplicates")
    widget.select_layer(bad)
    assert widget.table is None and widget.last_message[0] == "error"
    assert "duplicate" in widget.last_message[1]
    widget.run()
    assert "no attribute table" in widget.last_message[1]
    widget.close()


def test_table_warnings_become_notifications(setup, tmp_path, puzzle):
    _, _layer, widget = setup
    df = puzzle.features.iloc[:-1].copy()  # one segment without a row
    extra = df.iloc[:1].copy()
    extra["label"] = 10**6  # and a row for a segment that is not in the volume
    pd.concat([df, extra]).to_csv(tmp_path / "t.csv", index=False)
    seen = []
    widget.message.connect(lambda level, text: seen.append((level, text)))
    widget.load_table(str(tmp_path / "t.csv"))
    assert len(widget.table) == len(puzzle.features)
    assert [lvl for lvl, _ in seen] == ["warning", "warning"]
    assert any("1000000" in t for _, t in seen)
    widget.load_table(str(tmp_path / "missing.csv"))
    assert widget.last_message[0] == "error"


def test_measure_attributes_in_the_worker(setup, qtbot, puzzle):
    from napari_volume_puzzle.data.measure import measure_segments

    viewer, layer, widget = setup
    layer.scale = (2.0, 1.0, 1.0)
    image = np.random.default_rng(3).random(puzzle.labels.shape).astype(np.float32)
    viewer.add_image(image, name="intensity")
    viewer.add_image(image[:4], name="wrong shape")
    widget.image_combo.setCurrentText("wrong shape")
    widget.measure()
    assert not widget.busy and widget.last_message[0] == "error" and "shape" in widget.last_message[1]
    widget.image_combo.setCurrentText("intensity")
    assert widget.image_layer.name == "intensity"
    with qtbot.waitSignal(widget.busy_changed, timeout=TIMEOUT_MS, check_params_cb=lambda b: not b):
        widget.measure()
    expected = measure_segments(puzzle.labels, image=image, spacing=(2.0, 1.0, 1.0))
    assert "volume" in widget.selected_attributes() and "intensity_mean" in widget.selected_attributes()
    np.testing.assert_allclose(widget.table.column("volume"), expected["volume"].to_numpy(float))
    np.testing.assert_allclose(widget.table.column("intensity_mean"), expected["intensity_mean"].to_numpy(float))
    np.testing.assert_array_equal(widget.table.ids, expected["label"].to_numpy().astype(np.uint64))
    # the measured table is the one the widget keeps using for this layer
    widget.tabs.setCurrentIndex(1)
    widget.attr1d_combo.setCurrentText("volume")
    assert widget.transfer_1d().attribute == "volume"


def test_save_and_load_result_round_trip(setup, qtbot, tmp_path):
    from napari_volume_puzzle.auto.pipeline import load_result

    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    widget.set_peak_color(1, (0.0, 1.0, 0.0))
    saved = widget.result
    widget.save_result(str(tmp_path / "r.json"))
    widget.save_transfer_function(str(tmp_path / "tf.json"))
    on_disk = load_result(tmp_path / "r.json")
    np.testing.assert_array_equal(on_disk.rgba, saved.rgba)
    # change everything, then load back
    widget.set_peak_opacity(0, 0.0)
    widget.set_valley_color((1.0, 0.0, 1.0))
    widget.persistence_spin.blockSignals(True)
    widget.persistence_spin.setValue(0.9)
    widget.persistence_spin.blockSignals(False)
    with qtbot.waitSignal(widget.result_ready, timeout=TIMEOUT_MS):
        widget.load_result(str(tmp_path / "r.json"))
    assert widget.result.transfer == saved.transfer
    assert widget.persistence_spin.value() == pytest.approx(saved.params.persistence)
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), saved.rgba, atol=1e-6)
    # the auto transfer function alone
    widget.set_peak_opacity(0, 0.0)
    widget.load_transfer_function(str(tmp_path / "tf.json"))
    assert widget.result.transfer == saved.transfer
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), saved.rgba, atol=1e-6)
    widget.load_result(str(tmp_path / "nothing.json"))
    assert widget.last_message[0] == "error"


def test_save_and_load_1d_transfer_function(setup, tmp_path):
    from napari_volume_puzzle.transfer import TransferFunction1D

    _, layer, widget = setup
    path = tmp_path / "tf1d.json"
    TransferFunction1D("attr_4", "plasma", [(0, 0.1), (0.5, 0.7), (1, 0.3)]).save(path)
    widget.load_transfer_function(str(path))
    assert widget.tabs.currentIndex() == 1
    assert widget.attr1d_combo.currentText() == "attr_4"
    table = table_of(layer)
    expected = TransferFunction1D("attr_4", "plasma", [(0, 0.1), (0.5, 0.7), (1, 0.3)]).evaluate(table)
    np.testing.assert_allclose(layer_rgba(layer, table.ids), expected, atol=1e-6)
    widget.save_transfer_function(str(tmp_path / "again.json"))
    assert (tmp_path / "again.json").read_text() == path.read_text()


def test_custom_renderer_checkbox_falls_back_on_failure(setup, qtbot, monkeypatch):
    import napari_volume_puzzle._napari.puzzle_layer as pl

    viewer, layer, widget = setup
    result = run_pca(widget, qtbot)

    def broken(*args, **kwargs):
        raise RuntimeError("no GL for you")

    monkeypatch.setattr(pl, "add_puzzle_volume_async", broken)
    assert widget.renderer_check.isChecked()  # on by default
    viewer.dims.ndisplay = 3  # the view is wanted now
    assert not widget.renderer_check.isChecked()
    assert widget.last_message[0] == "warning" and "no GL for you" in widget.last_message[1]
    widget.set_peak_opacity(0, 0.5)
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), widget.result.rgba, atol=1e-6)


def test_custom_renderer_is_on_in_3d_and_follows_the_layer(setup, qtbot):
    """Ticked by default: in 3D the view is prepared in the background (napari's rendering
    shows the layer meanwhile), stays through 2D and back, moves to another layer chosen in
    the widget, and goes when unticked."""
    viewer, layer, widget = setup
    result = run_pca(widget, qtbot)
    n_layers = len(viewer.layers)
    assert widget.renderer_check.isChecked() and widget._puzzle is None  # 2D: napari's own
    viewer.dims.ndisplay = 3
    assert layer.visible and len(viewer.layers) == n_layers  # not ready yet: the layer is shown
    qtbot.waitUntil(lambda: widget._puzzle is not None, timeout=TIMEOUT_MS)
    puzzle = widget._puzzle
    assert len(viewer.layers) == n_layers + 1 and not layer.visible and widget.layer_combo.count() == 1
    rows = puzzle.dense.lookup(result.segment_ids)
    np.testing.assert_allclose(puzzle.layer.puzzle_table[rows], result.rgba, atol=1e-6)
    widget.set_peak_opacity(0, 0.25)
    np.testing.assert_allclose(puzzle.layer.puzzle_table[rows], widget.result.rgba, atol=1e-6)
    viewer.dims.ndisplay = 2
    viewer.dims.ndisplay = 3
    assert widget._puzzle is puzzle  # kept through 2D
    other = viewer.add_labels(np.array(layer.data), name="other")
    widget.select_layer(other)
    assert puzzle.layer not in viewer.layers and layer.visible
    qtbot.waitUntil(lambda: widget._puzzle is not None, timeout=TIMEOUT_MS)
    assert widget._puzzle.source_layer is other and widget.renderer_check.isChecked()
    widget.renderer_check.setChecked(False)
    assert widget._puzzle is None and other.visible
    viewer.layers.remove(other)
    widget.select_layer(layer)
    assert len(viewer.layers) == n_layers and widget._puzzle is None  # unticked: nothing comes back


def test_custom_renderer_ticked_while_preparing_then_unticked(setup, qtbot):
    """Unticking while the view is prepared drops it: nothing is added later."""
    viewer, layer, widget = setup
    run_pca(widget, qtbot)
    n_layers = len(viewer.layers)
    viewer.dims.ndisplay = 3
    pending = widget._pending_view
    assert pending is not None and pending.pending
    widget.renderer_check.setChecked(False)
    assert not pending.pending and pending.cancelled
    qtbot.wait(500)
    assert len(viewer.layers) == n_layers and layer.visible and widget._puzzle is None


def test_module_import_is_light():
    import subprocess
    import sys

    code = (
        "import sys, napari_volume_puzzle._napari.widget._main as w; "
        "bad = [m for m in ('umap', 'sklearn.manifold', 'openTSNE', 'napari_volume_puzzle.auto.pipeline', "
        "'napari_volume_puzzle.data.measure', 'pynndescent') if m in sys.modules]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_plot_rasterisers_against_direct_pixels():
    from napari_volume_puzzle._napari.widget._plot import bar_image, grid_image, scatter_image

    img = scatter_image(
        np.array([0.0, 1.0, np.nan]),
        np.array([0.0, 1.0, 0.5]),
        np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]], float),
        size=10,
        point=1,
    )
    assert tuple(img[9, 0, :3]) == (255, 0, 0)  # (0, 0) is the bottom-left pixel
    assert tuple(img[0, 9, :3]) == (0, 255, 0)  # (1, 1) the top-right one
    assert np.count_nonzero((img[..., :3] != img[5, 5, :3]).any(-1)) == 2  # NaN not drawn
    vals = np.zeros((3, 4))
    vals[2, 0] = 1.0  # x index 2 (right), y index 0 (bottom)
    g = grid_image(vals)
    assert g.shape == (4, 3, 4) and g[3, 2, 0] > g[0, 0, 0]
    b = bar_image(np.array([0.0, 1.0]), np.ones((2, 4)), height=8, bar=2)
    assert b.shape == (8, 4, 4) and (b[:, 2:, :3] == 255).all() and not (b[:, :2, :3] == 255).any()


def test_colour_edits_during_a_recompute_are_kept(setup, qtbot):
    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    widget.persistence_spin.blockSignals(True)
    widget.persistence_spin.setValue(0.01)
    widget.persistence_spin.blockSignals(False)
    widget._recompute()  # what the debounce timer calls
    assert widget.busy
    widget.set_peak_color(0, (1.0, 1.0, 0.0))  # edited while the worker runs
    with qtbot.waitSignal(widget.result_ready, timeout=TIMEOUT_MS) as blocker:
        assert widget.busy  # the recompute still runs: its result is what is awaited
    assert blocker.signal_triggered
    new = widget.result
    assert new.params.persistence == 0.01
    np.testing.assert_array_equal(new.transfer.peak_colors[0], [1.0, 1.0, 0.0])
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), new.rgba, atol=1e-6)


def test_auto_transfer_function_with_other_peak_count(setup, qtbot, tmp_path):
    from napari_volume_puzzle.transfer import AutoTransferFunction

    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    m = result.n_peaks
    AutoTransferFunction([(0.0, 0.0, 1.0)], [0.5]).save(tmp_path / "one.json")
    widget.load_transfer_function(str(tmp_path / "one.json"))
    assert widget.last_message[0] == "warning"
    tf = widget.result.transfer
    assert tf.n_peaks == m and tf.peak_opacity[0] == 0.5
    np.testing.assert_array_equal(tf.peak_colors[0], [0, 0, 1])
    np.testing.assert_array_equal(tf.peak_opacity[1:], np.ones(m - 1))
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), tf.evaluate(result.sigma, result.peak), atol=1e-6)


def test_closed_widget_stops_following_the_viewer(shown_viewer):
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    widget = VolumePuzzleWidget(shown_viewer)
    widget.close()
    shown_viewer.add_labels(np.ones((2, 2, 2), np.uint8))
    assert widget.layer is None and widget.layer_combo.count() == 0


def test_categorical_attributes_and_worker_warnings(shown_viewer, qtbot):
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    rng = np.random.default_rng(1)
    n = 60
    data = np.arange(1, n + 1, dtype=np.uint64).reshape(3, 4, 5) * np.uint64(2**40)
    ids = data.ravel()
    features = pd.DataFrame(
        {"index": ids, "size": rng.normal(size=n), "empty": np.full(n, np.nan), "kind": rng.choice(["a", "b", "c"], n)}
    )
    layer = shown_viewer.add_labels(data, features=features)
    widget = VolumePuzzleWidget(shown_viewer)
    assert widget.selected_attributes() == ["size", "empty", "kind"]
    assert widget.attribute_list.item(2).text() == "kind (categorical)"
    seen = []
    widget.message.connect(lambda level, text: seen.append((level, text)))
    widget.method_combo.setCurrentText("pca")
    with qtbot.waitSignal(widget.result_ready, timeout=TIMEOUT_MS):
        widget.run()
    result = widget.result
    assert any(a.startswith("kind") for a in result.attributes) and "empty" not in result.attributes
    # the numerics warned (in the worker) that "empty" was excluded: shown as a notification
    assert any(level == "warning" and "empty" in text for level, text in seen)
    # ids above 2**53 reach the layer's colormap exactly
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), result.rgba, atol=1e-6)
    widget.close()


def test_table_attached_by_the_reader_is_picked_up(shown_viewer, qtbot, puzzle):
    from napari_volume_puzzle._napari.reader import attach_table
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget
    from napari_volume_puzzle.data.table import SegmentTable

    layer = shown_viewer.add_labels(puzzle.labels)  # no features yet
    widget = VolumePuzzleWidget(shown_viewer)
    assert widget.table is None and "no attribute table" in widget.table_label.text()
    df = puzzle.features[["label", "attr_1"]].copy()
    df["group"] = np.where(df["attr_1"] > df["attr_1"].median(), "hi", "lo")
    attach_table(layer, SegmentTable.from_dataframe(df))  # what opening a CSV does
    qtbot.waitUntil(lambda: widget.selected_attributes() == ["attr_1", "group"], timeout=5000)
    assert widget.table is layer.metadata["segment_table"]
    widget.close()


def test_features_replaced_after_the_reader_win_over_its_stale_table(shown_viewer, qtbot):
    import warnings

    from napari_volume_puzzle._napari.reader import attach_table
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget
    from napari_volume_puzzle.data.table import SegmentTable, SegmentTableWarning

    data = np.zeros((4, 4, 4), np.uint16)
    data[0], data[1], data[2], data[3, 0] = 1, 2, 3, 4
    layer = shown_viewer.add_labels(data)
    widget = VolumePuzzleWidget(shown_viewer)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SegmentTableWarning)  # id 4 has no row
        attach_table(layer, SegmentTable.from_dataframe(pd.DataFrame({"label": [1, 2, 3], "old": [1.0, 2, 3]})))
    qtbot.waitUntil(lambda: widget.selected_attributes() == ["old"], timeout=5000)
    assert widget.table is layer.metadata["segment_table"]  # keeps has_attributes
    assert widget.table.has_attributes.tolist() == [True, True, True, False]
    layer.features = pd.DataFrame({"index": [1, 2, 3, 4], "new": [4.0, 3, 2, 1]})
    qtbot.waitUntil(lambda: widget.selected_attributes() == ["new"], timeout=5000)
    np.testing.assert_array_equal(widget.table.column("new"), [4.0, 3, 2, 1])
    widget.close()


def test_scatter_draws_opaque_points_on_top_and_blends_alpha():
    from napari_volume_puzzle._napari.widget._plot import BACKGROUND, scatter_image

    n = 500
    u = np.full(n, 0.5)
    v = np.full(n, 0.5)
    rgba = np.zeros((n, 4))
    rgba[:, 0] = 1.0
    rgba[:, 3] = np.linspace(0.2, 0.9, n)
    top = 137
    rgba[top] = (0.0, 0.0, 1.0, 1.0)  # the only fully opaque point, somewhere in the middle
    img = scatter_image(u, v, rgba, size=9, point=1)
    assert tuple(img[4, 4]) == (0, 0, 255, 255)
    half = scatter_image(np.array([0.5]), np.array([0.5]), np.array([[1.0, 1.0, 1.0, 0.5]]), size=9, point=1)
    expected = np.round(0.5 * 255 + 0.5 * np.asarray(BACKGROUND, float))
    np.testing.assert_allclose(half[4, 4, :3], expected, atol=1)


def test_napari_opens_the_widget_from_the_plugin_menu(shown_viewer, puzzle):
    from napari_volume_puzzle._napari.sample_data import puzzle_layer_data
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget
    from napari_volume_puzzle.transfer import TransferFunction1D

    data, kwargs, _ = puzzle_layer_data(puzzle, "spheres")[0]
    layer = shown_viewer.add_labels(data, **kwargs)
    # napari passes a public-only proxy of the viewer to plugin widgets
    _dock, widget = shown_viewer.window.add_plugin_dock_widget("napari-volume-puzzle", "Volume Puzzle")
    assert isinstance(widget, VolumePuzzleWidget) and widget.viewer is shown_viewer
    assert widget.layer is layer
    widget.tabs.setCurrentIndex(1)
    table = table_of(layer)
    expected = TransferFunction1D(widget.attr1d_combo.currentText()).evaluate(table)
    np.testing.assert_allclose(layer_rgba(layer, table.ids), expected, atol=1e-6)


def test_parameter_form_offers_exactly_what_the_pipeline_accepts(qapp):
    """The magicgui form takes its choices and bounds from the constants the numerics check."""
    from napari_volume_puzzle._napari.widget._forms import BANDWIDTH_VALUE, AutoParamsForm
    from napari_volume_puzzle.auto.density import BANDWIDTH_RULES, GRID_SIZE_RANGE
    from napari_volume_puzzle.auto.params import INTERPOLATIONS, METHODS, AutoParams
    from napari_volume_puzzle.data.prepare import DUPLICATE_THRESHOLD, SCALINGS, TRANSFORMS

    form = AutoParamsForm()
    # every method but "axes", which the 2D tab runs on its two attributes
    assert tuple(form.method.choices) == tuple(m for m in METHODS if m != "axes")
    assert tuple(form.bandwidth.choices) == (*BANDWIDTH_RULES, BANDWIDTH_VALUE)
    assert tuple(form.interpolation.choices) == INTERPOLATIONS
    assert (form.grid_size.min, form.grid_size.max) == GRID_SIZE_RANGE
    assert tuple(form.transform.choices) == TRANSFORMS
    assert tuple(form.standardize.choices) == SCALINGS
    assert form.duplicate_threshold.value == DUPLICATE_THRESHOLD and form.duplicate_threshold.max == 1.0
    assert form.params() == AutoParams()  # the form's defaults are the pipeline's
    p = AutoParams(method="pca", grid_size=64, bandwidth=0.25, persistence=0.2, interpolation="linear", seed=7)
    form.set_params(p)
    assert form.params() == p and form.bandwidth_value.enabled
    form.set_params(p.replace(bandwidth="silverman"))
    assert form.params().bandwidth == "silverman" and not form.bandwidth_value.enabled
    # the preparation's controls, and the fields the form does not show, round-trip
    q = AutoParams(
        method="tsne",
        transform="none",
        transforms={"a": "log"},
        standardize=None,
        scalings={"b": "robust"},
        exclude_positions=("pos_a", "pos_b"),
        duplicate_threshold=None,
        nan_policy="impute",
        categorical="ordinal",
        projection_params={"perplexity": 12.5, "n_iter": 300},
    )
    form.set_params(q)
    assert form.params() == q
    assert form.standardize.native.currentText() == "none" and form.keep_duplicates.value
    assert not form.duplicate_threshold.enabled and form.exclude_positions.value
    form.keep_duplicates.value = False
    form.duplicate_threshold.value = 0.9
    form.exclude_positions.value = False
    assert form.params() == q.replace(duplicate_threshold=0.9, exclude_positions=False)


def test_perplexity_and_neighbours_apply_to_their_method_only(qapp):
    from napari_volume_puzzle._napari.widget._forms import AutoParamsForm

    form = AutoParamsForm()
    assert form.method.value == "umap" and form.n_neighbors.enabled and not form.perplexity.enabled
    assert form.n_neighbors.native.text() == "auto" and form.perplexity.native.text() == "auto"
    assert form.params().projection_params == {}  # auto: not passed, the adaptive default applies
    form.n_neighbors.value = 7
    assert form.params().projection_params == {"n_neighbors": 7}
    form.method.value = "tsne"
    assert form.perplexity.enabled and not form.n_neighbors.enabled
    assert form.params().projection_params == {}
    form.perplexity.value = 12.0
    assert form.params().projection_params == {"perplexity": 12.0}
    form.method.value = "pca"
    assert not form.perplexity.enabled and not form.n_neighbors.enabled
    assert form.params().projection_params == {}
    form.method.value = "umap-learn"
    assert form.n_neighbors.enabled and form.params().projection_params == {"n_neighbors": 7}
    form.n_neighbors.value = form.n_neighbors.min  # back to auto
    assert form.params().projection_params == {} and form.n_neighbors.native.text() == "auto"


# --------------------------------------------------------------------------- notifications
def notification_count() -> int:
    from napari.utils.notifications import notification_manager

    return len(notification_manager.records)


def notifications_since(start: int) -> list[tuple[str, str]]:
    """``(severity, message)`` of napari's notifications after the first ``start``."""
    from napari.utils.notifications import notification_manager

    return [(str(n.severity), str(n.message)) for n in notification_manager.records[start:]]


# --------------------------------------------------------------------------- preparation
@pytest.fixture
def measured_like(shown_viewer, qtbot):
    """A layer whose features look measured: a heavy-tailed size, its duplicate in other
    units, a position, two shape attributes and a category."""
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    rng = np.random.default_rng(5)
    n = 300
    data = np.arange(1, n + 1, dtype=np.uint16).reshape(3, 10, 10)
    size = 10 ** rng.uniform(1, 5, n)
    features = pd.DataFrame(
        {
            "index": np.arange(1, n + 1),
            "size": size,
            "volume": 8.0 * size,
            "centroid_x": rng.uniform(0, 100, n),
            "roundness": rng.uniform(0.1, 1.0, n),
            "shape": rng.normal(size=n),
            "kind": rng.choice(["a", "b"], n),
        }
    )
    layer = shown_viewer.add_labels(data, features=features)
    before = layer.features.copy(deep=True)
    widget = VolumePuzzleWidget(shown_viewer)
    shown_viewer.window.add_dock_widget(widget, name="Volume Puzzle")
    yield layer, widget
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    from napari_volume_puzzle.data.features import without_result_columns

    pd.testing.assert_frame_equal(without_result_columns(layer.features), before)  # runs add vp_ columns only
    np.testing.assert_array_equal(layer.data, np.arange(1, n + 1, dtype=np.uint16).reshape(3, 10, 10))
    assert dict(layer.metadata) == {}
    widget.close()


def assert_rows_show(view, prep) -> None:
    assert [r.name for r in view.rows] == [d.name for d in prep.decisions]
    for d in prep.decisions:
        assert view.cell(d.name, "Used") == ("yes" if d.used else "no"), d
        categorical = d.scaling in ("onehot", "ordinal")
        assert view.cell(d.name, "Formula") == (d.formula if d.used and not categorical else ""), d
        assert view.cell(d.name, "Scaling") == d.scaling, d
        assert view.cell(d.name, "Reason") == d.reason
        assert view.table.item(view.row_of(d.name), 0).toolTip() == d.reason


def test_preparation_preview_overrides_and_the_run_that_uses_them(measured_like, qtbot, monkeypatch):
    import napari_volume_puzzle as vp
    from napari_volume_puzzle._napari.widget import _auto
    from napari_volume_puzzle.data.prepare import prepare_attributes

    layer, widget = measured_like
    view, form = widget.prep_view, widget.auto_form
    table = table_of(layer)
    names = widget.selected_attributes()
    # shown as soon as the table is there, and what the preparation itself decides
    assert view.title.text() == "Preparation (preview)"
    assert_rows_show(view, prepare_attributes(table, names)[1])
    assert view.cell("size", "Formula") == "log10(x)" and view.cell("size", "Transform") == "auto"
    assert view.cell("volume", "Used") == "no" and "near-duplicate of 'size'" in view.cell("volume", "Reason")
    assert view.cell("centroid_x", "Used") == "no" and "position" in view.cell("centroid_x", "Reason")
    assert view.transform_combo("kind") is None and view.cell("kind", "Transform") == "-"
    # the global controls
    form.exclude_positions.value = False
    qtbot.waitUntil(lambda: view.cell("centroid_x", "Used") == "yes", timeout=5000)
    form.keep_duplicates.value = True
    assert not form.duplicate_threshold.enabled
    qtbot.waitUntil(lambda: view.cell("volume", "Used") == "yes", timeout=5000)
    form.standardize.value = "robust"
    qtbot.waitUntil(lambda: view.cell("shape", "Scaling") == "robust", timeout=5000)
    # per attribute: a transform the rule would not pick, one that cannot apply, then back
    view.transform_combo("size").setCurrentText("none")
    qtbot.waitUntil(lambda: view.cell("size", "Formula") == "x", timeout=5000)
    view.transform_combo("shape").setCurrentText("log")  # shape has negative values
    qtbot.waitUntil(lambda: "non-negative" in view.note.text(), timeout=5000)
    assert widget.auto_parameters().transforms == {"size": "none", "shape": "log"}
    view.transform_combo("shape").setCurrentText("auto")  # the global choice: no override
    qtbot.waitUntil(lambda: view.cell("shape", "Used") == "yes", timeout=5000)
    assert view.note.text() == ""
    # per attribute scaling: z-score for one attribute under the global robust, then back
    assert view.cell("size", "Scale as") == "robust" and view.scaling_combo("kind") is None
    view.scaling_combo("size").setCurrentText("zscore")
    qtbot.waitUntil(lambda: view.cell("size", "Scaling") == "zscore", timeout=5000)
    assert view.cell("shape", "Scaling") == "robust"
    assert widget.auto_parameters().scalings == {"size": "zscore"}
    view.scaling_combo("size").setCurrentText("robust")  # the global choice: no override
    qtbot.waitUntil(lambda: view.cell("size", "Scaling") == "robust", timeout=5000)
    assert widget.auto_parameters().scalings == {}
    expected_params = vp.AutoParams(
        method="pca",
        grid_size=64,
        transforms={"size": "none"},
        standardize="robust",
        exclude_positions=False,
        duplicate_threshold=None,
    )
    assert_rows_show(
        view,
        prepare_attributes(
            table,
            names,
            transforms={"size": "none"},
            standardize="robust",
            exclude_positions=False,
            duplicate_threshold=None,
        )[1],
    )
    # the run gets exactly these parameters and shows its own record
    result = run_pca(widget, qtbot)
    assert result.params == expected_params
    assert view.title.text() == "Preparation of the result"
    assert_rows_show(view, result.preparation)
    expected = vp.auto_transfer_function(table, names, params=expected_params)
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), expected.rgba, atol=1e-6)
    # a table too large for a preview in the GUI thread: the choices, no decisions
    monkeypatch.setattr(_auto, "PREVIEW_MAX_WORK", 100)
    widget.update_preparation()
    assert "no preview" in view.note.text()
    assert view.cell("size", "Used") == "" and view.cell("size", "Transform") == "none"


def test_loading_a_result_restores_its_parameters_and_preparation(setup, qtbot, tmp_path):
    import dataclasses

    from napari_volume_puzzle.auto.params import AutoParams

    _, _layer, widget = setup
    form, view = widget.auto_form, widget.prep_view
    form.transform.value = "none"
    form.standardize.value = "robust"
    form.keep_duplicates.value = True
    form.exclude_positions.value = False
    widget.update_preparation()
    view.transform_combo("attr_4").setCurrentText("asinh")
    result = run_pca(widget, qtbot)
    p = result.params
    assert (p.transform, dict(p.transforms), p.standardize) == ("none", {"attr_4": "asinh"}, "robust")
    assert p.duplicate_threshold is None and p.exclude_positions is False
    # the same result as if t-SNE with an explicit perplexity had made it (t-SNE is slow here)
    tsne = dataclasses.replace(result, params=p.replace(method="tsne", projection_params={"perplexity": 12.0}))
    tsne.save(tmp_path / "r.json")
    form.set_params(AutoParams())
    widget.update_preparation()
    assert view.cell("attr_4", "Transform") == "auto" and widget.auto_parameters() == AutoParams()
    with qtbot.waitSignal(widget.result_ready, timeout=TIMEOUT_MS):
        widget.load_result(str(tmp_path / "r.json"))
    assert widget.auto_parameters() == tsne.params
    assert widget.method_combo.currentText() == "tsne"
    assert widget.perplexity_spin.isEnabled() and widget.perplexity_spin.value() == 12.0
    assert not widget.neighbors_spin.isEnabled()
    assert form.transform.value == "none" and form.standardize.value == "robust"
    assert form.keep_duplicates.value and not form.exclude_positions.value
    assert view.title.text() == "Preparation of the result"
    assert view.cell("attr_4", "Transform") == "asinh" and view.cell("attr_4", "Formula").startswith("asinh(x / ")
    assert view.cell("attr_0", "Transform") == "none"


@pytest.fixture
def recorded_runs(monkeypatch):
    """The parameters of each run, recorded instead of computed (the run then fails)."""
    from napari_volume_puzzle.auto import pipeline

    passed = []

    def recording(table, attributes, params, progress):
        passed.append(params)
        raise ValueError("recorded, not computed")

    monkeypatch.setattr(pipeline, "auto_transfer_function", recording)
    return passed


def test_perplexity_and_neighbours_reach_the_pipeline(setup, qtbot, recorded_runs):
    _, _layer, widget = setup
    passed = recorded_runs
    for method, spin, value, expected in [
        ("tsne", widget.perplexity_spin, None, {}),
        ("tsne", widget.perplexity_spin, 12.0, {"perplexity": 12.0}),
        ("umap", widget.neighbors_spin, None, {}),
        ("umap", widget.neighbors_spin, 7, {"n_neighbors": 7}),
        ("pca", widget.neighbors_spin, 7, {}),
    ]:
        widget.method_combo.setCurrentText(method)
        if value is not None:
            spin.setValue(value)
        widget.run()
        qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
        assert passed[-1].method == method and dict(passed[-1].projection_params) == expected
        assert widget.last_message[0] == "error" and "recorded" in widget.last_message[1]


def test_a_script_sets_every_parameter_by_name_and_the_run_gets_it(setup, qtbot, recorded_runs):
    from napari_volume_puzzle._napari.widget._forms import SCRIPT_FIELDS

    _, _layer, widget = setup
    passed = recorded_runs
    values = {
        "method": "umap",
        "n_neighbors": 9,
        "grid_size": 48,
        "bandwidth": "silverman",
        "persistence": 0.125,
        "interpolation": "linear",
        "seed": 1234,
    }
    assert set(values) | {"perplexity"} == set(SCRIPT_FIELDS)
    for name, value in values.items():
        getattr(widget, name).value = value
    # the dock shows them
    assert widget.method_combo.currentText() == "umap" and widget.grid_spin.value() == 48
    assert widget.seed_spin.value() == 1234 and widget.persistence_spin.value() == 0.125
    widget.run()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    p = passed[-1]
    assert (p.method, p.grid_size, p.bandwidth, p.persistence, p.interpolation, p.seed) == (
        "umap",
        48,
        "silverman",
        0.125,
        "linear",
        1234,
    )
    assert dict(p.projection_params) == {"n_neighbors": 9}
    widget.method.value = "tsne"
    widget.perplexity.value = 11.0
    widget.run()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    assert passed[-1].method == "tsne" and dict(passed[-1].projection_params) == {"perplexity": 11.0}


def test_a_script_sets_the_other_controls_by_value(setup, qtbot):
    """Every control of the dock has ``.value`` (magicgui's convention); setting it acts
    as the user's edit does."""
    _, _layer, widget = setup
    names = widget.table.numeric_columns
    a, b, c = names[:3]
    widget.attributes.value = [b, c]
    assert widget.attributes.value == [b, c] == widget.selected_attributes()
    widget.tabs.setCurrentIndex(1)
    widget.attribute_1d.value = b
    widget.colormap_1d.value = "magma"
    tf = widget.transfer_1d()
    assert (tf.attribute, tf.colormap.name) == (b, "magma") and widget.cmap1d_combo.currentText() == "magma"
    with pytest.raises(ValueError, match="not one of"):
        widget.colormap_1d.value = "no such colormap"
    assert widget.colormap_1d.value == "magma"
    widget.tabs.setCurrentIndex(2)
    widget.attribute_x.value, widget.attribute_y.value = c, a
    widget.colormap_x.value, widget.colormap_y.value = "green", "red"
    widget.mix.value = 0.25
    tf = widget.transfer_2d()
    assert tf.attributes == (c, a) and [m.name for m in tf.colormaps] == ["green", "red"]
    assert tf.mix == 0.25 and widget.mix.value == 0.25 and widget.mix_slider.value() == 25
    widget.tool.value = "rectangle"
    assert all(p.tool == "rectangle" for p in widget._plots())
    widget.dim.value = 0.3
    assert widget.select_panel.dim == pytest.approx(0.3)
    widget.points_by.value = b
    assert widget.select_panel.color_by == b
    widget.histogram_2d.value = True
    assert widget.embedding_plot.histogram and widget.plot_2d.histogram
    widget.show_classes.value = True
    assert widget.select_panel.classes_check.isChecked()
    widget.custom_renderer.value = False
    assert not widget.renderer_check.isChecked()
    widget.custom_renderer.value = True
    assert widget.renderer_check.isChecked()


# --------------------------------------------------------------------------- warnings
def test_warnings_and_logged_warnings_of_a_run_become_notifications(setup, qtbot, monkeypatch):
    import logging
    import threading
    import warnings

    from napari_volume_puzzle._napari.widget._jobs import _ThreadRecords
    from napari_volume_puzzle.auto import pipeline

    _, layer, widget = setup
    real = pipeline.auto_transfer_function

    def noisy(*args, **kwargs):
        warnings.warn("a plain UserWarning of the numerics", UserWarning, stacklevel=1)
        other = threading.Thread(
            target=lambda: logging.getLogger("napari_volume_puzzle.elsewhere").warning("logged by another thread")
        )
        other.start()
        other.join()
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "auto_transfer_function", noisy)
    widget.bandwidth_combo.setCurrentText("value")
    widget.bandwidth_value.setValue(0.0001)  # far narrower than a grid cell: the density logs why
    seen = []
    widget.message.connect(lambda level, text: seen.append((level, text)))
    start = notification_count()
    result = run_pca(widget, qtbot)
    assert result.params.bandwidth == pytest.approx(0.0001)
    shown = notifications_since(start)
    narrow = [msg for sev, msg in shown if sev == "warning" and "narrower than a grid cell" in msg]
    assert len(narrow) == 1 and "pass a larger bandwidth" in narrow[0], shown
    assert any(sev == "warning" and "a plain UserWarning" in msg for sev, msg in shown), shown
    assert not any("another thread" in msg for _, msg in shown)
    assert ("warning", narrow[0]) in seen
    assert not [h for h in logging.getLogger("napari_volume_puzzle").handlers if isinstance(h, _ThreadRecords)]
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), result.rgba, atol=1e-6)


# --------------------------------------------------------------------------- 2D axes
def test_automatic_on_the_2d_tab_axes(setup, qtbot):
    import napari_volume_puzzle as vp

    _, layer, widget = setup
    widget.tabs.setCurrentIndex(2)
    widget.attr2d_combos[0].setCurrentText("attr_1")
    widget.attr2d_combos[1].setCurrentText("attr_1")
    widget.axes_button.click()
    assert not widget.busy and widget.last_message[0] == "error" and "two different" in widget.last_message[1]
    widget.attr2d_combos[1].setCurrentText("attr_4")
    widget.grid_spin.blockSignals(True)
    widget.grid_spin.setValue(64)
    widget.grid_spin.blockSignals(False)
    with qtbot.waitSignal(widget.result_ready, timeout=TIMEOUT_MS):
        widget.axes_button.click()
    result = widget.result
    assert result.params.method == "axes" and result.attributes == ["attr_1", "attr_4"]
    assert widget.tabs.currentIndex() == 0
    assert widget.embedding_plot.axis_labels == widget.density_plot.axis_labels == result.axes
    assert result.axes == ("attr_1", "attr_4")  # neither is heavy-tailed: no transform
    expected = vp.auto_transfer_function(table_of(layer), ["attr_1", "attr_4"], method="axes", grid_size=64)
    np.testing.assert_array_equal(result.embedding, expected.embedding)
    np.testing.assert_allclose(result.rgba, expected.rgba, atol=1e-12)
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), expected.rgba, atol=1e-6)
    assert widget.prep_view.title.text() == "Preparation of the result (axes attr_1 and attr_4)"
    assert "axes attr_1 and attr_4" in widget.status.text()


# --------------------------------------------------------------------------- cancel
def test_cancel_keeps_the_previous_result_and_colours(setup, qtbot):
    _, layer, widget = setup
    first = run_pca(widget, qtbot)
    colours = layer_rgba(layer, first.segment_ids)
    assert not widget.cancel_button.isEnabled()
    widget.grid_spin.blockSignals(True)
    widget.grid_spin.setValue(32)  # a run that would give other colours
    widget.grid_spin.blockSignals(False)
    widget.interpolation_combo.blockSignals(True)
    widget.interpolation_combo.setCurrentText("linear")
    widget.interpolation_combo.blockSignals(False)
    results = []
    widget.result_ready.connect(lambda: results.append(widget.result))
    start = notification_count()
    widget.run()
    assert widget.busy and widget.cancel_button.isEnabled() and not widget.run_button.isEnabled()
    widget.cancel_button.click()
    assert not widget.cancel_button.isEnabled()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    qtbot.wait(50)
    assert results == [] and widget.result is first
    np.testing.assert_array_equal(layer_rgba(layer, first.segment_ids), colours)
    assert widget.last_message[0] == "info" and "Run cancelled" in widget.last_message[1]
    assert "cancelled" in widget.status.text()
    assert any(sev == "info" and "cancelled" in msg for sev, msg in notifications_since(start))
    assert widget.run_button.isEnabled() and not widget.cancel_button.isEnabled()
    # and the next run works
    again = run_pca(widget, qtbot, grid_size=32)
    assert again is not first and again.params.interpolation == "linear"


def test_the_unit_of_a_layer_is_its_scale_unit():
    """Measuring in the widget records the layer's unit (napari's ``units``), not napari's
    default ``pixel``, nor mixed units."""
    from napari.layers import Labels

    from napari_volume_puzzle._napari.widget._source import _layer_unit

    data = np.zeros((3, 4, 5), np.uint8)
    assert _layer_unit(Labels(data, units="nm"), 3) == "nm"
    assert _layer_unit(Labels(data, units="micrometer"), 3) == "µm"
    assert _layer_unit(Labels(data), 3) is None
    assert _layer_unit(Labels(data, units=("s", "nm", "nm")), 3) is None
    assert _layer_unit(Labels(data, units=("s", "nm", "nm")), 2) == "nm"


def test_preparation_choices_are_cells_with_a_combo_on_click(qtbot):
    """The choices are text cells (no combo widget per row: a Run's result shows fast); a
    combo opens on a cell, and a pick in it writes the cell and emits; showing rows again
    sets the choices without emitting."""
    from qtpy.QtWidgets import QComboBox

    from napari_volume_puzzle._napari.widget._prep import COLUMNS, PreparationRow, PreparationView

    view = PreparationView(["auto", "none", "log"], ["auto", None, "robust"])
    qtbot.addWidget(view)
    view.show()
    picked = []
    view.transform_chosen.connect(lambda name, kind: picked.append(("t", name, kind)))
    view.scaling_chosen.connect(lambda name, kind: picked.append(("s", name, kind)))
    col = COLUMNS.index("Transform")
    view.show_rows([PreparationRow("a", "auto", scale_choice="auto"), PreparationRow("b", "log")], "first")
    assert view.table.findChildren(QComboBox) == []  # none until a cell is opened
    assert view.cell("a", "Transform") == "auto" and view.cell("b", "Scale as") == "-"
    view.show_rows([PreparationRow("a", "none", True, "x", scale_choice="robust"), PreparationRow("b", None)], "again")
    assert view.cell("a", "Transform") == "none" and view.cell("a", "Scale as") == "robust" and picked == []
    assert view.cell("a", "Used") == "yes" and view.cell("b", "Transform") == "-"
    assert view.transform_combo("b") is None  # categorical: nothing to choose
    # a click on the cell opens the combo (the view's edit triggers), a pick emits
    item = view.table.item(0, col)
    view.table.setCurrentItem(item)
    view.table.editItem(item)
    qtbot.waitUntil(lambda: bool(view.table.findChildren(QComboBox)), timeout=2000)
    editor = view.table.findChildren(QComboBox)[0]
    assert editor.currentText() == "none" and picked == []
    editor.setCurrentText("log")
    assert picked == [("t", "a", "log")] and view.cell("a", "Transform") == "log"
    combo = view.scaling_combo("a")
    assert isinstance(combo, QComboBox) and combo.currentText() == "robust"
    combo.setCurrentText("none")
    assert picked[-1] == ("s", "a", "none") and view.cell("a", "Scale as") == "none"
    view.show_rows([PreparationRow("c", "log")], "other")
    assert view.table.rowCount() == 1 and view.cell("c", "Transform") == "log" and len(picked) == 2


def test_a_run_writes_its_results_into_the_layer_features(setup, qtbot):
    """After a Run the layer's features hold the embedding, peak, valley, sigma and used of
    each segment (prefix vp_), after the user's columns, row by label id; a re-run replaces
    them; they never become attributes, and the result stays."""
    from napari_volume_puzzle.data.features import RESULT_PREFIX

    viewer, layer, widget = setup
    viewer.layers.selection.active = layer
    qtbot.waitUntil(lambda: widget._table is not None, timeout=TIMEOUT_MS)
    user_columns = list(layer.features.columns)
    attributes = [widget.attribute_list.item(i).text() for i in range(widget.attribute_list.count())]
    res = run_pca(widget, qtbot)
    qtbot.wait(50)  # a features event would reload the table at the next turn
    feats = layer.features
    ours = [c for c in feats.columns if str(c).startswith(RESULT_PREFIX)]
    assert list(feats.columns) == user_columns + ours
    assert ours == [f"{RESULT_PREFIX}{n}" for n in ("x", "y", "peak", "valley", "sigma", "used")]
    row_of = {int(v): i for i, v in enumerate(feats["index"])} if "index" in feats else None
    for k in range(0, len(res.segment_ids), 37):  # each checked row against the result
        sid = int(res.segment_ids[k])
        row = row_of[sid] if row_of is not None else sid
        assert feats[f"{RESULT_PREFIX}peak"].iloc[row] == res.peak[k]
        np.testing.assert_equal(feats[f"{RESULT_PREFIX}sigma"].iloc[row], res.sigma[k])
        np.testing.assert_equal(feats[f"{RESULT_PREFIX}x"].iloc[row], res.embedding[k, 0])
    assert widget.result is res
    assert [widget.attribute_list.item(i).text() for i in range(widget.attribute_list.count())] == attributes
    run_pca(widget, qtbot, grid_size=48)
    qtbot.wait(50)
    assert list(layer.features.columns) == user_columns + ours  # replaced, not added again


def test_plot_markers_and_labels_stay_inside_and_apart():
    """Markers at the very edges are drawn whole inside the plot area (not under the
    title, not cut); labels stay on the canvas, below the title and apart."""
    from napari_volume_puzzle._napari.widget._plot import MARKER_SIZE, Marker, layout_markers

    w, h, top, bottom = 200.0, 160.0, 18.0, 18.0
    markers = [Marker(0.0, 1.0, text="min 0"), Marker(1.0, 0.0, text="peak 1"), Marker(1.0, 1.0, shape="x")]
    markers += [Marker(0.5, 0.5, text=f"peak {k}") for k in range(4)]  # four peaks at one spot
    sizes = [(6.0 * len(m.text) + 2, 12.0) for m in markers]
    centres, rects = layout_markers(w, h, markers, sizes, top=top, bottom=bottom)
    s = MARKER_SIZE
    for x, y in centres:
        assert s <= x <= w - 1 - s and top + s <= y <= h - bottom - s
    boxes = [r for r in rects if r is not None]
    assert rects[2] is None and len(boxes) == 6
    for x, y, bw, bh in boxes:
        assert x >= 0 and x + bw <= w and top <= y and y + bh <= h - bottom
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            apart = a[0] + a[2] <= b[0] or b[0] + b[2] <= a[0] or a[1] + a[3] <= b[1] or b[1] + b[3] <= a[1]
            assert apart, (a, b)
    assert rects[1][0] + rects[1][2] <= centres[1][0]  # at the right edge the label goes left
    # with a vertical axis label along the left edge: markers and labels right of its band
    left = 18.0
    centres, rects = layout_markers(w, h, markers, sizes, top=top, bottom=bottom, left=left)
    assert all(x >= left + s for x, _ in centres)
    assert all(r[0] >= left for r in rects if r is not None)


# ------------------------------------------------------------------ selection linked both ways
def _mouse(widget, kind, xy, button, buttons, modifiers):
    from qtpy.QtCore import QPoint, QPointF
    from qtpy.QtGui import QMouseEvent
    from qtpy.QtWidgets import QApplication

    local = QPointF(float(xy[0]), float(xy[1]))
    glob = QPointF(widget.mapToGlobal(QPoint(int(round(xy[0])), int(round(xy[1])))))
    QApplication.sendEvent(widget, QMouseEvent(kind, local, glob, button, buttons, modifiers))


def drag(widget, pixels, modifiers=None):
    """A left-button drag through the pixel path (press, moves with the button held, release)."""
    from qtpy.QtCore import QEvent, Qt

    mods = Qt.KeyboardModifier.NoModifier if modifiers is None else modifiers
    left, none = Qt.MouseButton.LeftButton, Qt.MouseButton.NoButton
    _mouse(widget, QEvent.Type.MouseButtonPress, pixels[0], left, left, mods)
    for xy in pixels[1:]:
        _mouse(widget, QEvent.Type.MouseMove, xy, none, left, mods)
    _mouse(widget, QEvent.Type.MouseButtonRelease, pixels[-1], left, none, mods)


def _viewer_canvas(viewer, qtbot):
    """The viewer's GL canvas widget, with room beside the dock (a big window, a real size)."""
    from napari_volume_puzzle._napari._private import resize_window

    resize_window(viewer, 1600, 1000)
    native = viewer.window._qt_viewer.canvas.native
    qtbot.waitExposed(native)
    qtbot.waitUntil(lambda: native.width() > 300 and native.height() > 300, timeout=10_000)
    return native


def click(widget, xy):
    """A left click (press and release, no move) at the pixel ``xy``."""
    from qtpy.QtCore import QEvent, Qt

    left, none, mods = Qt.MouseButton.LeftButton, Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier
    _mouse(widget, QEvent.Type.MouseButtonPress, xy, left, left, mods)
    _mouse(widget, QEvent.Type.MouseButtonRelease, xy, left, none, mods)


def _embedding_unit(result):
    """The embedding in the plot's coordinates: [0, 1] over the density's extent."""
    x0, x1, y0, y1 = result.density.extent
    return (result.embedding - [x0, y0]) / [x1 - x0, y1 - y0]


def _camera(viewer):
    return viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera  # napari >= 0.9: scene


def _plot_pixels(canvas, u, v):
    return u * (canvas.width() - 1), (1 - v) * (canvas.height() - 1)


def _expected_shown(rgba, selected_mask, dim):
    out = np.array(rgba, np.float64)
    out[:, 3] = np.where(selected_mask, 1.0, out[:, 3] * dim)
    return out


def test_brushing_the_embedding_highlights_exactly_the_enclosed_segments(setup, qtbot):
    from qtpy.QtCore import Qt

    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    canvas = widget.embedding_plot
    qtbot.waitExposed(canvas)
    u, v = _embedding_unit(result).T
    px, py = _plot_pixels(canvas, u, v)
    # a convex lasso (hexagon around the plot's middle): inside = on the left of every edge
    w, h = canvas.width(), canvas.height()
    ang = np.linspace(0, 2 * np.pi, 7)[:-1]
    hexagon = np.column_stack([w * (0.5 + 0.3 * np.cos(ang)), h * (0.5 + 0.3 * np.sin(ang))])
    path = [tuple(p) for p in np.repeat(hexagon, 1, axis=0)]
    drag(canvas, path)
    edges = np.roll(hexagon, -1, axis=0) - hexagon
    # pixels are y-down: with increasing angles the interior is on the edges' positive cross side
    cross = edges[None, :, 0] * (py[:, None] - hexagon[None, :, 1]) - edges[None, :, 1] * (
        px[:, None] - hexagon[None, :, 0]
    )
    want = np.all(cross > 0, axis=1) & np.isfinite(px)
    assert 0 < want.sum() < len(want)
    sel = widget.selection
    assert sel is not None
    assert sel.tolist() == sorted(int(i) for i in result.segment_ids[want])
    dim = widget.select_panel.dim
    np.testing.assert_allclose(
        layer_rgba(layer, result.segment_ids), _expected_shown(result.rgba, want, dim), atol=1e-6
    )

    # a rectangle with Shift adds, one with Ctrl subtracts
    widget.select_panel.tool_combo.setCurrentText("rectangle")
    box = [(0.05 * w, 0.05 * h), (0.4 * w, 0.3 * h), (0.45 * w, 0.45 * h)]
    drag(canvas, box, Qt.KeyboardModifier.ShiftModifier)
    in_box = (px > 0.05 * w) & (px < 0.45 * w) & (py > 0.05 * h) & (py < 0.45 * h)
    assert widget.selection.tolist() == sorted(int(i) for i in result.segment_ids[want | in_box])
    drag(canvas, box, Qt.KeyboardModifier.ControlModifier)
    assert widget.selection.tolist() == sorted(int(i) for i in result.segment_ids[want & ~in_box])
    # the dimming factor acts at once; Escape restores the transfer function's colours
    widget.select_panel.dim_spin.setValue(0.0)
    got = layer_rgba(layer, result.segment_ids)
    np.testing.assert_allclose(got[:, 3], np.where(want & ~in_box, 1.0, 0.0), atol=1e-6)
    canvas.setFocus()
    qtbot.keyClick(canvas, Qt.Key.Key_Escape)
    assert widget.selection is None
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), result.rgba, atol=1e-6)


def test_brushing_the_1d_histogram_selects_a_value_range(setup, qtbot):
    _, layer, widget = setup
    widget.tabs.setCurrentIndex(1)
    widget.attr1d_combo.setCurrentText("attr_1")
    canvas = widget.plot_1d
    qtbot.waitExposed(canvas)
    w, h = canvas.width(), canvas.height()
    widget.select_panel.tool_combo.setCurrentText("rectangle")
    drag(canvas, [(0.25 * (w - 1), 0.9 * h), (0.6 * (w - 1), 0.1 * h)])
    table = table_of(layer)
    a = table.column("attr_1")
    t = (a - a.min()) / (a.max() - a.min())
    want = (t >= 0.25 - 1e-9) & (t <= 0.6 + 1e-9)
    assert widget.selection.tolist() == sorted(int(i) for i in table.ids[want])


def test_classes_go_to_the_features_and_export_as_an_exact_labels_layer(setup, qtbot):
    viewer, layer, widget = setup
    result = run_pca(widget, qtbot)
    ids = result.segment_ids
    first, second = ids[::3], ids[1::4]
    widget.select_ids(first)
    assert widget.select_panel.keep() is not None
    widget.select_ids(second)
    widget.select_panel.keep("second")
    feats = layer.features
    rows = np.asarray(feats["index"], np.uint64) if "index" in feats else np.arange(len(feats), dtype=np.uint64)
    want = np.where(np.isin(rows, second), 2, np.where(np.isin(rows, first), 1, 0))
    np.testing.assert_array_equal(np.asarray(feats["vp_class"]), want)
    assert {"vp_x", "vp_peak", "vp_sigma"} <= set(feats.columns)  # the run's columns stay
    run_pca(widget, qtbot)  # a re-run replaces the result columns, and writes the classes again
    np.testing.assert_array_equal(np.asarray(layer.features["vp_class"]), want)
    before = len(viewer.layers)
    widget.select_panel.class_combo.setCurrentIndex(0)
    widget.select_panel.export_button.click()
    qtbot.waitUntil(lambda: len(viewer.layers) == before + 1, timeout=TIMEOUT_MS)
    new = viewer.layers[-1]
    assert new.data.dtype == layer.data.dtype
    np.testing.assert_array_equal(new.data, np.where(np.isin(layer.data, first), layer.data, 0))
    np.testing.assert_array_equal(new.scale, layer.scale)
    assert widget.select_panel.classes[1].name == "second"
    widget.select_panel.select_class_button.click()  # the combo shows class 1 again
    assert widget.selection.tolist() == sorted(int(i) for i in first)


def test_a_point_click_picks_its_segment_and_centres_the_camera(setup, qtbot):
    viewer, layer, widget = setup
    result = run_pca(widget, qtbot)
    canvas = widget.embedding_plot
    qtbot.waitExposed(canvas)
    uv = _embedding_unit(result)
    k = int(np.flatnonzero(result.used)[len(result.segment_ids) // 3])
    xy = _plot_pixels(canvas, *uv[k])
    picked = []
    widget.segment_picked.connect(picked.append)
    click(canvas, xy)
    # the nearest point to the click may be another one that lies on top: it is within the hit radius
    seg = picked[-1]
    j = int(np.flatnonzero(result.segment_ids == np.uint64(seg))[0])
    assert np.hypot(*(np.array(_plot_pixels(canvas, *uv[j])) - xy)) <= 6.0
    assert f"segment {seg}" in widget.select_panel.picked_label.text()
    assert any(m.shape == "o" for m in canvas.markers)
    where = np.argwhere(np.asarray(layer.data) == seg).mean(axis=0)
    world = np.asarray(layer.data_to_world(where))
    disp = list(viewer.dims.displayed)
    camera = _camera(viewer)
    qtbot.waitUntil(lambda: np.allclose(camera.center[-len(disp) :], world[disp], atol=1e-6), timeout=TIMEOUT_MS)
    assert viewer.dims.point[0] == pytest.approx(world[0], abs=max(layer.scale[0], 1e-9))


def test_a_click_in_the_3d_view_picks_the_first_segment_shown(setup, qtbot):
    from qtpy.QtCore import QPoint, Qt

    viewer, layer, widget = setup
    widget.renderer_check.setChecked(False)
    result = run_pca(widget, qtbot)
    viewer.dims.ndisplay = 3
    camera = _camera(viewer)
    camera.angles = (0, 0, 90)
    # look at the middle of the most opaque segment: the centre ray goes through it
    top = result.segment_ids[int(np.argmax(result.rgba[:, 3]))]
    camera.center = tuple(layer.data_to_world(np.argwhere(np.asarray(layer.data) == top).mean(axis=0)))
    picked = []
    widget.segment_picked.connect(picked.append)
    native = _viewer_canvas(viewer, qtbot)
    centre = QPoint(native.width() // 2, native.height() // 2)
    qtbot.mouseMove(native, centre)
    qtbot.mousePress(native, Qt.MouseButton.LeftButton, pos=centre)
    qtbot.mouseRelease(native, Qt.MouseButton.LeftButton, pos=centre)
    qtbot.waitUntil(lambda: len(picked) > 0, timeout=10_000)
    # reference: napari's own ray through the cursor, walked voxel by voxel in the data
    start, end = layer.get_ray_intersections(
        viewer.cursor.position, camera.view_direction, list(viewer.dims.displayed), world=True
    )
    n = int(np.ceil(np.linalg.norm(end - start) * 8)) + 2
    pts = np.round(start + np.linspace(0, 1, n)[:, None] * (end - start)).astype(int)
    pts = pts[np.all((pts >= 0) & (pts < layer.data.shape), axis=1)]
    values = layer.data[tuple(pts.T)]

    def first_shown() -> int:
        r = widget.result
        alpha = dict(zip(r.segment_ids.tolist(), r.rgba[:, 3].tolist()))
        seen = [int(x) for x in values if x and alpha.get(int(x), 0.0) >= 0.1]
        assert seen, "the centre ray meets a shown segment"
        return seen[0]

    assert picked[-1] == first_shown()
    # hide the picked segment's peak: the same click now looks through it
    hidden = picked[-1]
    widget.set_peak_opacity(int(result.peak[result.segment_ids == np.uint64(hidden)][0]), 0.0)
    qtbot.mousePress(native, Qt.MouseButton.LeftButton, pos=centre)
    qtbot.mouseRelease(native, Qt.MouseButton.LeftButton, pos=centre)
    qtbot.waitUntil(lambda: len(picked) > 1, timeout=10_000)
    assert picked[-1] != hidden
    assert picked[-1] == first_shown()


def test_opacity_curves_edited_with_the_mouse_recolour_the_layer(setup, qtbot):
    from qtpy.QtCore import QPoint, Qt

    from napari_volume_puzzle._napari.widget._curve import curve_rect, from_pixels, to_pixels
    from napari_volume_puzzle.transfer import TransferFunction1D

    _, layer, widget = setup
    widget.tabs.setCurrentIndex(1)
    widget.attr1d_combo.setCurrentText("attr_2")
    ed = widget.opacity1d
    ed.parentWidget().parentWidget().setMinimumHeight(600)
    qtbot.waitExposed(ed)
    rect = curve_rect(ed.width(), ed.height(), title=True)
    table = table_of(layer)
    # double-click on the flat curve adds a point; drag it down; drag the end point at x = 1 down
    x, y = to_pixels([(0.5, 1.0)], rect)[0]
    at = QPoint(int(round(x)), int(round(y)))
    qtbot.mouseDClick(ed, Qt.MouseButton.LeftButton, pos=at)
    assert len(ed.points) == 3
    target = to_pixels([(0.4, 0.25)], rect)[0]
    drag(ed, [(at.x(), at.y()), (at.x() - 3, at.y() + 10), tuple(target)])
    end = to_pixels([(1.0, 1.0)], rect)[0]
    end_target = to_pixels([(1.0, 0.6)], rect)[0] + [15, 0]  # sideways too: the end point keeps x = 1
    drag(ed, [tuple(end), tuple(end_target)])
    want = np.array([[0, 1], from_pixels([target], rect)[0], [1, from_pixels([end_target], rect)[0, 1]]])
    np.testing.assert_allclose(ed.points, want, atol=1e-9)
    expected = TransferFunction1D("attr_2", "viridis", want).evaluate(table)
    np.testing.assert_allclose(layer_rgba(layer, table.ids), expected, atol=1e-6)
    # a right-click on the middle point deletes it
    mx, my = to_pixels([want[1]], rect)[0]
    qtbot.mouseClick(ed, Qt.MouseButton.RightButton, pos=QPoint(int(round(mx)), int(round(my))))
    assert len(ed.points) == 2
    expected = TransferFunction1D("attr_2", "viridis", ed.points).evaluate(table)
    np.testing.assert_allclose(layer_rgba(layer, table.ids), expected, atol=1e-6)
    # the editor shows the attribute's histogram and the colormap
    assert ed.histogram is not None and ed.histogram.size > 0
    np.testing.assert_allclose(ed.colormap[-1], TransferFunction1D("attr_2", "viridis").colormap(np.array([1.0]))[0])


def test_points_coloured_by_an_attribute_and_as_a_2d_histogram(setup, qtbot):
    from napari_volume_puzzle._napari.widget._plot import HISTOGRAM_BINS
    from napari_volume_puzzle.transfer import Colormap

    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    panel = widget.select_panel
    panel.color_combo.setCurrentText("attr_1")
    table = table_of(layer)
    pos = np.searchsorted(table.ids, result.segment_ids)
    a = table.column("attr_1")[pos]
    want = Colormap.make("viridis")((a - a.min()) / (a.max() - a.min()))
    sc = widget.embedding_plot.scatter
    np.testing.assert_allclose(sc.rgba[:, :3], want, atol=1e-6)
    np.testing.assert_allclose(sc.rgba[:, 3], 1.0)
    # the layer's colours stay the transfer function's
    np.testing.assert_allclose(layer_rgba(layer, result.segment_ids), result.rgba, atol=1e-6)
    # a selection dims the other points, and the histogram mode highlights it
    widget.select_ids(result.segment_ids[:50])
    sc = widget.embedding_plot.scatter
    assert sc.highlight.sum() == 50
    np.testing.assert_allclose(sc.rgba[50:, 3], panel.dim)
    panel.histogram_check.setChecked(True)
    assert widget.embedding_plot.image.shape == (HISTOGRAM_BINS, HISTOGRAM_BINS, 4)
    panel.color_combo.setCurrentIndex(0)  # the transfer function again
    np.testing.assert_allclose(widget.embedding_plot.scatter.rgba[50:, 3], result.rgba[50:, 3] * panel.dim, atol=1e-6)


def test_each_layers_result_selection_and_classes_survive_switching_layers(setup, qtbot):
    viewer, layer, widget = setup
    result = run_pca(widget, qtbot)
    chosen = result.segment_ids[::5]
    widget.select_ids(chosen)
    widget.select_panel.keep("mine")
    widget.pick_segment(int(chosen[0]))
    other = viewer.add_labels(np.asarray(layer.data)[:, ::-1].copy(), name="other", features=layer.features.copy())
    widget.select_layer(other)
    assert widget.result is None and widget.selection is None and widget.select_panel.classes == []
    assert not widget.density_plot.markers
    widget.select_layer(layer)
    assert widget.result is result
    assert widget.selection.tolist() == sorted(int(i) for i in chosen)
    assert [c.name for c in widget.select_panel.classes] == ["mine"]
    assert len(widget.peak_opacity_sliders) == result.n_peaks
    assert f"segment {int(chosen[0])}" in widget.segment_text(int(chosen[0]))
    assert any(m.shape == "o" for m in widget.embedding_plot.markers)
    # the shown colours are the highlighted ones, as before the switch
    np.testing.assert_allclose(
        layer_rgba(layer, result.segment_ids),
        _expected_shown(result.rgba, np.isin(result.segment_ids, chosen), widget.select_panel.dim),
        atol=1e-6,
    )
    # a removed layer's state is forgotten
    widget.select_layer(other)
    viewer.layers.remove(layer)
    assert all(ly is not layer for ly, _ in widget._layer_states.values())


def test_a_click_in_the_2d_view_picks_the_voxel_under_the_cursor(setup, qtbot):
    from qtpy.QtCore import QPoint, Qt

    viewer, layer, widget = setup
    assert viewer.dims.ndisplay == 2
    z = int(np.argmax((np.asarray(layer.data) != 0).sum(axis=(1, 2))))  # the slice with most segment voxels
    viewer.dims.set_point(0, float(layer.data_to_world((z, 0, 0))[0]))
    picked: list = []
    seen: set = set()
    widget.segment_picked.connect(picked.append)
    native = _viewer_canvas(viewer, qtbot)
    rng = np.random.default_rng(0)
    for _ in range(6):
        at = QPoint(int(native.width() * rng.uniform(0.3, 0.7)), int(native.height() * rng.uniform(0.3, 0.7)))
        n = len(picked)
        qtbot.mouseMove(native, at)
        qtbot.mousePress(native, Qt.MouseButton.LeftButton, pos=at)
        qtbot.mouseRelease(native, Qt.MouseButton.LeftButton, pos=at)
        qtbot.waitUntil(lambda n=n: len(picked) > n, timeout=10_000)
        voxel = np.round(layer.world_to_data(viewer.cursor.position)).astype(int)
        inside = np.all((voxel >= 0) & (voxel < layer.data.shape))
        value = int(layer.data[tuple(voxel)]) if inside else 0
        assert picked[-1] == (value or None)
        seen.add(picked[-1])
    assert len(seen - {None}) >= 2  # segments were met, not only background


@pytest.fixture
def big_id_layer(shown_viewer):
    """Boxes with ids above 2**60 (no two equal as float64 would be), an anisotropic scale and
    a translate; the attribute 'a' holds an infinity, 'b' a NaN."""
    rng = np.random.default_rng(11)
    data = np.zeros((24, 20, 16), np.uint64)
    ids = (np.uint64(2**60) + np.arange(1, 25, dtype=np.uint64) * np.uint64(2)).astype(np.uint64)
    for k, v in enumerate(ids):
        z, y, x = 4 * (k // 8) + 1, 4 * ((k // 2) % 4) + 1, 8 * (k % 2) + 1
        data[z : z + 3, y : y + 3, x : x + 6] = v
    a = rng.normal(size=ids.size)
    a[3] = np.inf
    b = rng.normal(size=ids.size)
    b[5] = np.nan
    features = pd.DataFrame({"index": ids, "a": a, "b": b})
    layer = shown_viewer.add_labels(data, scale=(2.0, 1.0, 0.5), translate=(10.0, -5.0, 3.0), features=features)
    return layer, ids, a, b


def test_brushing_exports_and_centring_with_ids_above_2_to_the_60_and_an_anisotropic_scale(
    shown_viewer, big_id_layer, qtbot
):
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    layer, ids, a, _ = big_id_layer
    widget = VolumePuzzleWidget(shown_viewer)
    shown_viewer.window.add_dock_widget(widget, name="Volume Puzzle")
    widget.select_layer(layer)
    widget.tabs.setCurrentIndex(1)
    widget.attr1d_combo.setCurrentText("a")
    canvas = widget.plot_1d
    qtbot.waitExposed(canvas)
    widget.select_panel.tool_combo.setCurrentText("rectangle")
    w, h = canvas.width(), canvas.height()
    drag(canvas, [(0.3 * (w - 1), 0.9 * h), (0.8 * (w - 1), 0.1 * h)])
    finite = a[np.isfinite(a)]
    t = (a - finite.min()) / (finite.max() - finite.min())  # the infinity is off the plot
    want = ids[(t >= 0.3 - 1e-9) & (t <= 0.8 + 1e-9)]
    assert 0 < want.size < ids.size
    assert widget.selection.dtype == np.uint64
    assert widget.selection.tolist() == sorted(int(i) for i in want)
    # export: exact ids, the source's placement
    widget.select_panel.keep()
    before = len(shown_viewer.layers)
    widget.export_class(1)
    qtbot.waitUntil(lambda: len(shown_viewer.layers) == before + 1, timeout=TIMEOUT_MS)
    new = shown_viewer.layers[-1]
    expected = np.where(np.isin(layer.data, want), layer.data, np.uint64(0))
    assert new.data.dtype == np.uint64 and np.array_equal(new.data, expected)
    np.testing.assert_array_equal(new.scale, [2.0, 1.0, 0.5])
    np.testing.assert_array_equal(new.translate, [10.0, -5.0, 3.0])
    # centring: world = translate + scale * (mean voxel index), computed here by hand
    target = int(want[0])
    centre_idx = np.argwhere(layer.data == np.uint64(target)).mean(axis=0)
    world = np.array([10.0, -5.0, 3.0]) + np.array([2.0, 1.0, 0.5]) * centre_idx
    widget.focus_segment(target)
    camera = _camera(shown_viewer)
    qtbot.waitUntil(lambda: np.allclose(camera.center[-2:], world[1:], atol=1e-9), timeout=TIMEOUT_MS)
    assert shown_viewer.dims.point[0] == pytest.approx(world[0], abs=2.0)
    assert f"segment {target}" in widget.segment_text(target)
    widget.close()


def test_a_click_on_a_peak_marker_selects_the_peak_and_picks_no_segment(setup, qtbot):
    _, _, widget = setup
    result = run_pca(widget, qtbot)
    canvas = widget.density_plot
    qtbot.waitExposed(canvas)
    picked = []
    widget.segment_picked.connect(picked.append)
    for marker, (x, y) in canvas.drawn_markers():
        if marker.shape != "^":
            continue
        click(canvas, (x + 1, y + 1))
        assert widget.selected_peak == int(marker.text)
    assert widget.selected_peak is not None and result.n_peaks >= 2
    assert picked == []


def test_kept_classes_show_in_their_own_colours(setup, qtbot):
    from napari_volume_puzzle._napari.widget._select import class_color

    _, layer, widget = setup
    result = run_pca(widget, qtbot)
    ids = result.segment_ids
    first, second = ids[::3], ids[1::4]
    widget.select_ids(first)
    widget.select_panel.keep()
    widget.select_ids(second)
    widget.select_panel.keep()
    widget.clear_selection()
    np.testing.assert_allclose(layer_rgba(layer, ids), result.rgba, atol=1e-6)  # not shown yet
    widget.select_panel.classes_check.setChecked(True)
    c1, c2 = np.array(class_color(1)), np.array(class_color(2))
    assert not np.allclose(c1, c2)
    in1, in2 = np.isin(ids, first), np.isin(ids, second)
    want = result.rgba.astype(np.float64).copy()
    want[in1, :3] = c1
    want[in2, :3] = c2  # the later class wins
    want[:, 3] = np.where(in1 | in2, 1.0, result.rgba[:, 3] * widget.select_panel.dim)
    np.testing.assert_allclose(layer_rgba(layer, ids), want, atol=1e-6)
    assert widget.select_panel.classes[1].color == class_color(2)
    widget.select_panel.classes_check.setChecked(False)
    np.testing.assert_allclose(layer_rgba(layer, ids), result.rgba, atol=1e-6)


def test_the_progress_bar_cancel_and_status_stay_in_view_in_a_short_dock(shown_viewer, qtbot):
    from qtpy.QtCore import QPoint
    from qtpy.QtWidgets import QScrollArea

    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    widget = VolumePuzzleWidget(shown_viewer)
    qtbot.addWidget(widget)
    widget.resize(460, 600)  # shorter than its content: the middle scrolls
    widget.show()
    qtbot.waitExposed(widget)
    widget._status("a message")
    for part in (widget.progress, widget.cancel_button, widget.status):
        qtbot.waitUntil(part.isVisible, timeout=3000)
        top = part.mapTo(widget, QPoint(0, 0)).y()
        assert top >= 0 and top + part.height() <= widget.height(), part
    scroll = widget.findChild(QScrollArea)
    assert scroll.widget().height() > scroll.viewport().height()  # the rest scrolls
    widget.close()
