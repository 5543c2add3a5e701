"""Each private napari access of the plugin still works with the installed napari."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.gl


def test_resize_window(shown_viewer):
    from napari_volume_puzzle._napari._private import resize_window

    resize_window(shown_viewer, 1000, 800)
    win = shown_viewer.window._qt_window
    assert (win.width(), win.height()) == (1000, 800)


def test_labels_vispy_layer_class_is_napari_labels_view():
    from napari._vispy.layers.base import VispyBaseLayer
    from napari._vispy.utils.visual import layer_to_visual
    from napari.layers import Labels

    from napari_volume_puzzle._napari._private import labels_vispy_layer_class

    cls = labels_vispy_layer_class()
    assert issubclass(cls, VispyBaseLayer)
    assert layer_to_visual[Labels] is cls
    # the hooks the custom view overrides or relies on
    for name in (
        "_on_display_change",
        "_on_data_change",
        "_on_colormap_change",
        "_on_partial_labels_update",
        "_on_matrix_change",
        "_on_blending_change",
        "_on_opacity_change",
        "_on_visible_change",
        "reset",
        "close",
    ):
        assert callable(getattr(cls, name)), name
    assert callable(VispyBaseLayer._on_matrix_change)


def test_register_layer_visual_is_honoured_by_create_vispy_layer():
    from napari._vispy.utils import visual
    from napari.layers import Labels

    from napari_volume_puzzle._napari._private import register_layer_visual

    assert isinstance(visual.layer_to_visual, dict)
    assert all(isinstance(k, type) for k in visual.layer_to_visual)

    class MyLabels(Labels):
        """A plugin's Labels subclass."""

    class MySubLabels(MyLabels):
        """A subclass of it: found along the MRO."""

    class FakeView:
        def __init__(self, layer, **kwargs):
            self.layer, self.kwargs = layer, kwargs

    register_layer_visual(MyLabels, FakeView)
    try:
        view = visual.create_vispy_layer(MySubLabels(np.zeros((2, 3, 4), np.uint8)), font_info=None)
        assert isinstance(view, FakeView)  # found along the MRO
        assert view.kwargs == {"font_info": None}
    finally:
        del visual.layer_to_visual[MyLabels]


def test_vispy_layer_of_and_matrix_change(shown_viewer):
    from napari._vispy.layers.base import VispyBaseLayer

    from napari_volume_puzzle._napari._private import vispy_layer_of

    layer = shown_viewer.add_labels(np.zeros((4, 5, 6), np.uint8), scale=(2.0, 3.0, 4.0), translate=(1, 2, 3))
    view = vispy_layer_of(shown_viewer, layer)
    assert isinstance(view, VispyBaseLayer) and view.layer is layer
    shown_viewer.dims.ndisplay = 3
    matrix = view.node.transform.matrix  # napari put the data-to-world transform here (vispy xyz)
    np.testing.assert_allclose(np.diag(matrix)[:3], [4.0, 3.0, 2.0])
    np.testing.assert_allclose(matrix[3, :3], [3, 2, 1])
    assert vispy_layer_of(shown_viewer, object()) is None


def test_scene_canvas_of(shown_viewer):
    from vispy.scene import SceneCanvas

    from napari_volume_puzzle._napari._private import scene_canvas_of

    canvas = scene_canvas_of(shown_viewer)
    assert isinstance(canvas, SceneCanvas)
    assert callable(canvas.context.shared.parser.parse)  # the GLIR parser the upload spies wrap


def test_layer_ndisplay_follows_the_viewer(shown_viewer):
    from napari_volume_puzzle._napari._private import layer_ndisplay

    layer = shown_viewer.add_labels(np.zeros((4, 5, 6), np.uint8))
    assert layer_ndisplay(layer) == 2
    shown_viewer.dims.ndisplay = 3
    assert layer_ndisplay(layer) == 3


def test_labels_type_string():
    from napari.layers import Labels

    from napari_volume_puzzle._napari._private import LabelsTypeString

    class Sub(LabelsTypeString, Labels):
        """A Labels subclass napari should still call "labels"."""

    plain = Labels(np.zeros((2, 2), np.uint8))
    assert plain._type_string == "labels"
    assert plain.as_layer_data_tuple()[2] == "labels"
    assert Sub(np.zeros((2, 2), np.uint8)).as_layer_data_tuple()[2] == "labels"


def test_custom_3d_view_swaps_nodes(shown_viewer):
    from dataclasses import dataclass

    from napari._vispy.utils import visual
    from napari.layers import Labels
    from napari.utils.events import Event
    from vispy.scene.visuals import Markers

    from napari_volume_puzzle._napari._private import (
        custom_3d_labels_vispy_layer,
        register_layer_visual,
        vispy_layer_of,
    )

    @dataclass
    class State:
        node: object

    class Custom(Labels):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.events.add(custom_3d=Event)
            self.calls = 0
            self.use = True

        def custom_3d_sync(self, state):
            self.calls += 1
            if not self.use:
                return None
            return state or State(Markers())

    register_layer_visual(Custom, custom_3d_labels_vispy_layer())
    try:
        layer = Custom(np.ones((4, 5, 6), np.uint8), scale=(1.0, 2.0, 3.0))
        shown_viewer.add_layer(layer)
        view = vispy_layer_of(shown_viewer, layer)
        assert type(view).__name__ == "VispyCustom3DLabelsLayer"
        napari_2d = view.node
        assert not isinstance(napari_2d, Markers) and layer.calls == 0  # 2D: napari's own node
        shown_viewer.dims.ndisplay = 3
        assert isinstance(view.node, Markers) and view.node.parent is not None
        np.testing.assert_allclose(np.diag(view.node.transform.matrix)[:3], [3.0, 2.0, 1.0])
        layer.opacity = 0.25
        assert view.node.opacity == 0.25
        layer.visible = False
        assert not view.node.visible
        layer.visible = True
        custom = view.node
        custom_parent = custom.parent
        layer.use = False
        layer.events.custom_3d()
        assert not isinstance(view.node, Markers) and custom.parent is None  # napari's volume again
        layer.use = True
        layer.events.custom_3d()
        assert isinstance(view.node, Markers) and view.node.parent is custom_parent
        shown_viewer.dims.ndisplay = 2
        assert view.node is napari_2d
    finally:
        del visual.layer_to_visual[Custom]


def test_unwrap_viewer_sees_through_the_public_only_proxy(shown_viewer):
    from napari.utils._proxies import PublicOnlyProxy

    from napari_volume_puzzle._napari._private import unwrap_viewer

    proxy = PublicOnlyProxy(shown_viewer)
    assert proxy is not shown_viewer
    assert unwrap_viewer(proxy) is shown_viewer
    assert unwrap_viewer(shown_viewer) is shown_viewer


def test_label_feature_row_is_the_row_napari_shows():
    import pandas as pd
    from napari.layers import Labels

    from napari_volume_puzzle._napari._private import label_feature_row

    vol = np.zeros((2, 3, 4), np.uint64)
    vol.flat[:3] = [7, 2**60 + 1, 3]
    layer = Labels(vol)
    layer.features = pd.DataFrame({"index": np.array([3, 7, 2**60 + 1], np.uint64), "a": [0.5, 1.5, 2.5]})
    for k, label in enumerate([7, 2**60 + 1, 3]):
        row = label_feature_row(layer, label)
        # napari's own status text for the voxel holding `label` names that row's value
        status = layer.get_status((0, 0, k), view_direction=None, dims_displayed=[1, 2], world=True)
        assert f"a: {layer.features['a'].iloc[row]}" in status["value"]
    assert label_feature_row(layer, 5) is None


def test_raw_to_displayed_is_where_napari_converts_slices():
    from napari.layers import Labels

    from napari_volume_puzzle._napari import _private

    _private.check_raw_to_displayed()
    _private.check_show_kept_slice()
    # the placeholder mixin comes before Labels in the MRO, so its override is the one used
    cls = type("Probe", (_private.Custom3DTexturePlaceholder, Labels), {"_custom_3d_draws": lambda self: True})
    from napari.components import ViewerModel

    viewer = ViewerModel(ndisplay=3)
    layer = viewer.add_layer(cls(np.arange(1, 25, dtype=np.uint32).reshape(2, 3, 4)))
    assert layer._custom_3d_placeholder and layer._data_view.shape == (2, 3, 4) and not layer._data_view.any()
    layer._custom_3d_draws = lambda: False
    layer._custom_3d_real_texture()
    assert not layer._custom_3d_placeholder and layer._data_view.all()


def test_direct_texture_is_where_napari_converts_a_slice(monkeypatch):
    """napari converts a slice through ``colormap._data_to_texture(values)``: the direct
    colormap's override is called by napari's own slicing (and the check fails loudly when
    napari stops doing so)."""
    from napari.components import ViewerModel
    from napari.layers import Labels

    from napari_volume_puzzle._napari import _private

    _private.check_direct_texture()
    data = np.zeros((64, 128, 130), np.uint32)
    data[10:50, 20:100, 5:120] = 70001
    data[20:30, 30:40, 40:50] = 2**31 + 7
    viewer = ViewerModel(ndisplay=3)
    layer = viewer.add_labels(data)
    seen: list = []
    real = _private._fast_texture
    monkeypatch.setattr(
        _private, "_fast_texture", lambda cm, values, conv: seen.append(np.shape(values)) or real(cm, values, conv)
    )
    layer.colormap = _private.direct_label_colormap(
        color_dict={None: np.zeros(4), 0: np.zeros(4), 70001: np.array([1.0, 0, 0, 1])}, background_value=0
    )
    assert data.shape in seen
    view = layer._slice.image.view
    assert view[15, 25, 6] != view[0, 0, 0] and view[25, 35, 45] not in (view[15, 25, 6], view[0, 0, 0])
    monkeypatch.setattr(Labels, "_raw_to_displayed", lambda self, raw, data_slice=None: raw)
    with pytest.raises(_private.PrivateAPIError, match="_data_to_texture"):
        _private.check_direct_texture()


def test_release_hidden_volume_texture_and_napari_uploads_it_again(shown_viewer):
    """A hidden layer's 3D texture shrinks to one voxel; showing the layer re-uploads it
    (napari refreshes a layer made visible) and napari draws it as before."""
    from conftest import canvas_pixels
    from napari_volume_puzzle._napari._private import release_hidden_volume_texture, vispy_layer_of

    viewer = shown_viewer
    data = np.zeros((32, 40, 48), np.uint32)
    data[4:20, 5:30, 6:40] = 70000
    layer = viewer.add_labels(data, opacity=1.0)
    viewer.dims.ndisplay = 3
    before = canvas_pixels(viewer)
    node = vispy_layer_of(viewer, layer).node
    assert tuple(node._texture.shape[:3]) == data.shape
    assert not release_hidden_volume_texture(viewer, layer)  # shown: kept
    layer.visible = False
    assert release_hidden_volume_texture(viewer, layer)
    assert tuple(node._texture.shape[:3]) == (1, 1, 1)
    assert not release_hidden_volume_texture(viewer, layer)  # nothing left to free
    layer.visible = True
    after = canvas_pixels(viewer)
    assert tuple(vispy_layer_of(viewer, layer).node._texture.shape[:3]) == data.shape
    assert before[..., :3].max(axis=2).astype(bool).mean() > 0.05
    np.testing.assert_array_equal(after, before)
    viewer.dims.ndisplay = 2
    layer.visible = False
    assert not release_hidden_volume_texture(viewer, layer)  # 2D: a slice, nothing to free


def test_layer_controls_registry_is_honoured(shown_viewer):
    """napari builds a layer's controls from ``layer_to_controls`` along the class's MRO."""
    from napari.layers import Labels

    from napari_volume_puzzle._napari._private import labels_controls_class, layer_controls_of, register_layer_controls

    base = labels_controls_class()

    class MyControls(base):
        """A plugin's controls class."""

    class MyLabels(Labels):
        """A plugin's Labels subclass."""

    register_layer_controls(MyLabels, MyControls)
    layer = shown_viewer.add_layer(MyLabels(np.zeros((4, 5, 6), np.uint8)))
    plain = shown_viewer.add_labels(np.zeros((4, 5, 6), np.uint8))
    assert type(layer_controls_of(shown_viewer, layer)) is MyControls
    assert type(layer_controls_of(shown_viewer, plain)) is base
    controls = layer_controls_of(shown_viewer, layer)
    controls._render_control._on_display_change_hide()  # the rows the puzzle controls hide
    assert not controls._render_control.render_combobox.isVisible()


def test_ensure_cursor_ray_lets_a_labels_layer_with_features_become_active_in_3d():
    import pandas as pd
    from napari.components import ViewerModel

    from napari_volume_puzzle._napari._private import ensure_cursor_ray

    vm = ViewerModel()
    data = np.zeros((8, 8, 8), np.uint32)
    data[2:5, 2:5, 2:5] = 7
    first = vm.add_labels(data, features=pd.DataFrame({"index": [7], "size": [27.0]}))
    vm.dims.ndisplay = 3
    vm.mouse_over_canvas = True  # the pointer rests over the canvas (a window opened under it)
    assert vm.cursor._view_direction is None  # no mouse move yet
    with pytest.raises(TypeError):  # napari's own failure that ensure_cursor_ray works around
        vm.add_labels(data.copy(), features=pd.DataFrame({"index": [7], "size": [27.0]}))
    second = vm.layers[-1]
    assert ensure_cursor_ray(vm) is True
    camera = vm.scene.camera if hasattr(vm, "scene") else vm.camera
    np.testing.assert_allclose(vm.cursor._view_direction, camera.view_direction)
    vm.layers.selection.active = second
    vm.layers.selection.active = first  # no error now
    assert ensure_cursor_ray(vm) is False  # already set: left alone
