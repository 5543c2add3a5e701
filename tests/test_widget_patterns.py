"""The pattern finder in the dock: Find patterns in a worker, the list with its pictures,
Apply, Cancel and bad input, on a really shown viewer.

The expected subset is the puzzle's own record of its informative attributes; the pictures
are checked at the projected centres of the word's spheres and of the others.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

TIMEOUT_MS = 120_000


@pytest.fixture(scope="module")
def decoy_puzzle():
    import napari_volume_puzzle as vp

    return vp.make_sphere_puzzle(grid=(8, 16, 16), shape=(64, 128, 128), n_attributes=5, decoys=2, seed=4)


@pytest.fixture
def setup(shown_viewer, decoy_puzzle, qtbot):
    from napari_volume_puzzle._napari.sample_data import puzzle_layer_data
    from napari_volume_puzzle._napari.widget._main import VolumePuzzleWidget

    data, kwargs, _ = puzzle_layer_data(decoy_puzzle, "spheres")[0]
    layer = shown_viewer.add_labels(data, **kwargs)
    before = layer.features.copy(deep=True)
    widget = VolumePuzzleWidget(shown_viewer)
    shown_viewer.window.add_dock_widget(widget, name="Volume Puzzle")
    widget.method.value = "pca"
    yield shown_viewer, layer, widget
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    from napari_volume_puzzle.data.features import without_result_columns

    pd.testing.assert_frame_equal(without_result_columns(layer.features), before)


def find(widget, qtbot):
    widget.find_patterns_button.click()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    return widget.patterns


def test_find_patterns_lists_the_informative_subset_first_with_its_picture(setup, qtbot, decoy_puzzle):
    from napari_volume_puzzle._napari.widget._patterns import CONTEXT_DIM, PATTERNS_SHOWN, THUMBNAIL_SIZE

    pz = decoy_puzzle
    _viewer, _layer, widget = setup
    assert not widget.pattern_list.isVisible() and widget.patterns == []
    stages = []
    widget.progress_changed.connect(lambda stage, f: stages.append(stage))
    found = find(widget, qtbot)
    assert any(s.startswith("screening") for s in stages) and any(s.startswith("pictures") for s in stages)
    assert len(found) == PATTERNS_SHOWN == widget.pattern_list.count() and widget.pattern_list.isVisible()
    best = found[0]
    assert sorted(best.attributes) == sorted(pz.meta["informative_attributes"])
    assert widget.pattern_list.currentRow() == 0 and widget.apply_pattern_button.isEnabled()
    assert ", ".join(best.attributes) in widget.pattern_list.item(0).text()
    tip = widget.pattern_list.item(0).toolTip()
    assert f"z = {best.score:.2f}" in tip and f"p = {best.coherence.p_value:.3g}" in tip
    assert best.coherence.p_value < 0.01  # none of the permutations comes near the word
    assert "pattern" in widget.status.text()
    # the picture: the peak's colour at the word's spheres, dark context at the others
    picture = widget._pattern_pictures[0]
    step = -(-128 // THUMBNAIL_SIZE)
    assert picture.shape == (-(-128 // step), -(-128 // step), 3)  # seen along z: (y, x)
    centres = np.asarray(pz.meta["centres"]) // step
    truth = pz.truth == 1
    ids = pz.features["label"].to_numpy().astype(np.uint64)
    res = best.result
    peak_of = dict(zip(res.segment_ids.tolist(), res.peak.tolist(), strict=True))
    word_peak = np.array([peak_of[int(i)] == best.peak for i in ids])
    assert (word_peak == truth).mean() > 0.97  # the highlighted peak is the word
    colour = np.round(255 * res.transfer.peak_colors[best.peak]).astype(int)
    px = picture[centres[:, 1], centres[:, 2]].astype(int)
    near = np.abs(px - colour).max(axis=1) <= 60
    assert near[truth].mean() > 0.8  # seen through the faint context in front of them
    # spheres with no word sphere in front or behind them show only faint context
    word_yx = set(map(tuple, centres[truth, 1:].tolist()))
    lone = ~truth & np.array([tuple(c) not in word_yx for c in centres[:, 1:].tolist()])
    assert lone.sum() > 100
    assert px[lone].max(axis=1).mean() < 0.35 * px[truth].max(axis=1).mean()
    assert CONTEXT_DIM < 0.1


def test_apply_pattern_shows_its_result_and_checks_its_attributes(setup, qtbot, decoy_puzzle):
    from test_widget import layer_rgba

    _viewer, layer, widget = setup
    found = find(widget, qtbot)
    item = widget.pattern_list.item(1)
    widget.pattern_list.setCurrentItem(item)
    results = []
    widget.result_ready.connect(lambda: results.append(widget.result))
    widget.apply_pattern_button.click()
    chosen = found[1]
    assert results == [chosen.result] and widget.result is chosen.result
    assert widget.selected_attributes() == [c for c in widget.table.numeric_columns if c in chosen.attributes]
    assert widget.selected_peak == chosen.peak
    np.testing.assert_allclose(layer_rgba(layer, chosen.result.segment_ids), chosen.result.rgba, atol=1 / 255)
    vp_peak = layer.features.set_index("index")["vp_peak"]  # the sample layer names its id column "index"
    assert np.array_equal(
        vp_peak.loc[chosen.result.segment_ids.astype(layer.data.dtype)].to_numpy(), chosen.result.peak
    )
    # a double-click (itemActivated) applies too
    widget.pattern_list.itemActivated.emit(widget.pattern_list.item(0))
    assert widget.result is found[0].result
    assert "pattern 1 applied" in widget.status.text()


def test_cancelled_search_keeps_the_list_and_bad_input_is_a_message(setup, qtbot, monkeypatch):
    from test_widget import notification_count, notifications_since

    _viewer, _layer, widget = setup
    found = find(widget, qtbot)
    import napari_volume_puzzle.auto.patterns as patterns

    real = patterns.spatial_coherence
    calls = []
    monkeypatch.setattr(patterns, "spatial_coherence", lambda *a, **k: calls.append(1) or real(*a, **k))
    start = notification_count()
    widget.find_patterns_button.click()
    qtbot.waitUntil(lambda: len(calls) >= 1, timeout=TIMEOUT_MS)
    widget.cancel_button.click()
    qtbot.waitUntil(lambda: not widget.busy, timeout=TIMEOUT_MS)
    assert widget.patterns == found and widget.pattern_list.count() == len(found)
    phrase = "Find patterns cancelled: the list of patterns is unchanged"
    assert ("info", phrase) in notifications_since(start)
    monkeypatch.undo()
    widget.set_attributes(["attr_0"])
    start = notification_count()
    widget.find_patterns_button.click()
    assert not widget.busy
    assert notifications_since(start) == [
        ("error", "Find patterns: check at least two attributes to search their subsets")
    ]


def test_patterns_stay_with_their_layer(setup, qtbot, shown_viewer):
    _viewer, layer, widget = setup
    found = find(widget, qtbot)
    other = shown_viewer.add_labels(np.arange(1, 65, dtype=np.uint8).reshape(4, 4, 4), name="other")
    widget.select_layer(other)
    assert widget.patterns == [] and not widget.pattern_list.isVisible()
    widget.select_layer(layer)
    assert widget.patterns == found and widget.pattern_list.count() == len(found)
