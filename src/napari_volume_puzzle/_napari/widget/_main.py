"""The "Volume Puzzle" dock widget: pick a Labels layer, get an attribute table, colour segments.

Three ways to colour the segments of a napari Labels layer, one tab each:

* **Automatic** (:class:`~._auto.AutoPanel`) - the density-based transfer function of the
  paper (:func:`~napari_volume_puzzle.auto.pipeline.auto_transfer_function`), computed in a
  background thread; the result view shows the 2D density with its peaks and valleys and
  the embedding coloured by each segment's RGBA. Peak colours and opacities, the valley
  colour and alpha(sigma) are edited with cheap :meth:`AutoResult.recolor` calls;
  bandwidth, grid size, persistence and interpolation changes call
  :meth:`AutoResult.recompute` in the background (the projection is kept).
* **1D** (:class:`~._manual.Tab1D`) - one attribute through a colormap and a
  piecewise-linear opacity curve.
* **2D** (:class:`~._manual.Tab2D`) - two attributes, two colormaps, per-axis opacity curves
  and a mix weight; "Automatic on these axes" runs the automatic transfer function with the
  two attributes as the density's axes (``method="axes"``) and shows it in the Automatic tab.

The widget composes its parts: the source box (:class:`~._source.SourcePanel`: layer,
table, attribute ticks), the tabs, the selection panel (:class:`~._select.SelectionPanel`)
and the job row (:class:`~._jobs.JobPanel`: progress, Cancel, status line, background
jobs); the custom 3D view is :class:`~._view.CustomView`. The parts hold their controls
and emit what the user does; this module owns the per-layer state (table, result, colours,
selection, picked segment), turns edits into colours on the layer, links the plots'
brushes and clicks to the selection and follows the viewer.

A background job reports its progress by stage; Cancel stops it at the next stage boundary
and the previous result, table and colours stay. The user's layer data, features and
metadata are never modified: only its colormap (or, with "custom 3D renderer", the colours
of the puzzle layer :func:`~napari_volume_puzzle.add_puzzle_volume` puts above it) and the
``vp_`` result columns of its features.

Errors are shown as napari notifications and in the widget's status line, never as a
traceback dialog. Heavy modules (numerics, numba, umap) are imported only when used.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from qtpy.QtCore import QEvent, QTimer, Signal
from qtpy.QtWidgets import QHBoxLayout, QPushButton, QScrollArea, QSlider, QTabWidget, QVBoxLayout, QWidget

from ..._validate import counted
from ._auto import PREVIEW_MAX_ROWS, PREVIEW_MAX_WORK, AutoPanel, embedding_points, fit_peaks, params_for_table
from ._controls import CurveFollower, ValueOf, ask_path
from ._forms import AXES, SCRIPT_FIELDS
from ._jobs import JobPanel
from ._manual import FALLBACK_COLORMAP, Tab1D, Tab2D
from ._patterns import PATTERNS_SHOWN, THUMBNAIL_SIZE, pattern_colors
from ._plot import PlotCanvas
from ._points import SegmentLook
from ._select import SelectionPanel
from ._source import SourcePanel, level0
from ._view import CustomView, centre_camera, segment_at, segment_centre

__all__ = ["PREVIEW_MAX_ROWS", "PREVIEW_MAX_WORK", "SIGMA_POINTS", "VolumePuzzleWidget"]

logger = logging.getLogger(__name__)

#: sigma positions that :meth:`VolumePuzzleWidget.set_sigma_opacity` takes one value each for
SIGMA_POINTS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)


@dataclass
class _LayerState:
    """What the widget shows for one layer, kept while another layer is chosen."""

    result: Any = None
    colors: tuple[np.ndarray, np.ndarray] | None = None
    selection: np.ndarray | None = None
    classes: list = field(default_factory=list)
    picked: int | None = None
    patterns: tuple = ()  # (patterns, pictures, summary) of the pattern finder


class VolumePuzzleWidget(QWidget):
    """The plugin's dock widget.

    Parameters
    ----------
    napari_viewer : napari.Viewer
        The viewer whose Labels layers are coloured.

    Notes
    -----
    Signals: ``result_ready`` after an automatic result (run, recompute or load) is
    shown; ``colors_applied`` after segment colours reached the layer; ``busy_changed``
    when a background job starts or ends; ``progress_changed(stage, fraction)`` as a job
    goes; ``message(level, text)`` for every notification; ``segment_picked(id)`` when a
    segment is picked (clicked in the viewer or as a point of a plot; None when a click met
    no segment).

    Parts: ``source`` (:class:`~._source.SourcePanel`), ``auto``
    (:class:`~._auto.AutoPanel`), ``tab1d`` and ``tab2d`` (:class:`~._manual.Tab1D`,
    :class:`~._manual.Tab2D`), ``select_panel`` and ``jobs`` (:class:`~._jobs.JobPanel`).
    Their controls are also attributes of the widget under their script names
    (``widget.grid_spin`` is ``widget.auto.grid_spin``, ``widget.opacity1d`` is
    ``widget.tab1d.opacity``, ``widget.progress`` is ``widget.jobs.progress``, ...).

    Selection: a lasso or rectangle in any plot selects its points' segments
    (:class:`~._select.SelectionPanel`): they show at full opacity in their colour, the
    others' opacity times the panel's dimming factor, in the 3D view and in the plots.
    With *Show classes* the kept classes show in their colours instead (opaque, the other
    segments dimmed the same way).
    """

    progress_changed = Signal(str, float)
    result_ready = Signal()
    colors_applied = Signal()
    busy_changed = Signal(bool)
    message = Signal(str, str)
    segment_picked = Signal(object)

    def __init__(self, napari_viewer: Any, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        # napari hands plugin widgets a public-only proxy of the viewer that re-wraps every
        # layer it returns; the widget needs the layers themselves (identity, colours) and
        # the custom renderer the real viewer, so use the object behind the proxy
        from .._private import unwrap_viewer

        self.viewer = unwrap_viewer(napari_viewer)
        self._layer: Any = None
        self._layer_states: dict[int, tuple[Any, _LayerState]] = {}
        self._writing_features = False  # the features event of our own result columns
        self._table: Any = None
        self._table_source = ""
        self._result: Any = None
        self._result_layer: Any = None
        self._closed = False  # a job that ends after the widget closed applies nothing
        self._docked = False
        self._colors: tuple[np.ndarray, np.ndarray] | None = None
        self._evaluated_memo: tuple | None = None  # ((table, tf json), rgba) of _evaluated
        self._pending_recompute = False
        self._focus_token = 0
        self._pattern_pictures: list[np.ndarray] = []

        self._recompute_timer = QTimer(self)
        self._recompute_timer.setSingleShot(True)
        self._recompute_timer.setInterval(300)
        self._recompute_timer.timeout.connect(self._recompute)
        self._preview_timer = QTimer(self)
        self._preview_timer.setSingleShot(True)
        self._preview_timer.setInterval(150)
        self._preview_timer.timeout.connect(self.update_preparation)
        self._pending_preview = False
        self._curves = CurveFollower(self)  # one drag at a time, whichever curve

        self.select_panel = SelectionPanel()
        self._look = SegmentLook(self.select_panel, lambda: self._table, lambda: self._result)
        self.jobs = JobPanel()
        self.source = SourcePanel(self.jobs)
        self.auto = AutoPanel(self._look.style, self._curves)
        self.tab1d = Tab1D(self._curves)
        self.tab2d = Tab2D(self._look.style, self._curves)
        self._view = CustomView(
            self.viewer, self.source.renderer_check, lambda: self._layer, self.jobs.notify, self._on_view_progress, self
        )
        self._bind_controls()

        # everything in a scroll area (the dock may be shorter than the widget), but the
        # progress bar, Cancel and the status line: they stay in view below it
        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QScrollArea.Shape.NoFrame)
        content = QWidget()
        scroll.setWidget(content)
        root = QVBoxLayout(self)
        root.setContentsMargins(0, 0, 0, 0)
        root.addWidget(scroll)
        outer = QVBoxLayout(content)
        outer.addWidget(self.source)
        self.tabs = QTabWidget()
        self.tabs.addTab(self.auto, "Automatic")
        self.tabs.addTab(self.tab1d, "1D")
        self.tabs.addTab(self.tab2d, "2D")
        outer.addWidget(self.tabs, 1)
        outer.addWidget(self.select_panel)
        row = QHBoxLayout()
        self.save_tf_button = QPushButton("Save transfer function...")
        self.load_tf_button = QPushButton("Load transfer function...")
        row.addWidget(self.save_tf_button)
        row.addWidget(self.load_tf_button)
        outer.addLayout(row)
        root.addWidget(self.jobs)
        self._connect_parts()

        layers = self.viewer.layers
        for emitter in (layers.events.inserted, layers.events.removed, layers.events.reordered):
            emitter.connect(self._refresh_layers)
        self.viewer.dims.events.ndisplay.connect(self._on_ndisplay)
        self.viewer.mouse_drag_callbacks.append(self._on_viewer_click)
        self._refresh_layers()

    def _bind_controls(self) -> None:
        """The parts' controls under the names scripts and tests use (the same objects)."""
        src, auto, one, two, jobs = self.source, self.auto, self.tab1d, self.tab2d, self.jobs
        self.layer_combo, self.image_combo = src.layer_combo, src.image_combo
        self.measure_button, self.load_table_button = src.measure_button, src.load_table_button
        self.table_label, self.attribute_list = src.table_label, src.attribute_list
        self.renderer_check = src.renderer_check
        self.auto_form, self.prep_view, self.run_button = auto.auto_form, auto.prep_view, auto.run_button
        self.method_combo, self.perplexity_spin = auto.method_combo, auto.perplexity_spin
        self.neighbors_spin, self.grid_spin = auto.neighbors_spin, auto.grid_spin
        self.bandwidth_combo, self.bandwidth_value = auto.bandwidth_combo, auto.bandwidth_value
        self.persistence_spin, self.interpolation_combo = auto.persistence_spin, auto.interpolation_combo
        self.seed_spin = auto.seed_spin
        self.find_patterns_button, self.pattern_list = auto.patterns.find_button, auto.patterns.pattern_list
        self.apply_pattern_button = auto.patterns.apply_button
        self.density_plot, self.embedding_plot = auto.density_plot, auto.embedding_plot
        self.peak_area, self.valley_button, self.sigma_editor = auto.peak_area, auto.valley_button, auto.sigma_editor
        self.save_result_button, self.load_result_button = auto.save_result_button, auto.load_result_button
        self.attr1d_combo, self.cmap1d_combo = one.attribute_combo, one.colormap_combo
        self.opacity1d, self.plot_1d = one.opacity, one.plot
        self.attr2d_combos, self.cmap2d_combos = two.attribute_combos, two.colormap_combos
        self.opacity2d, self.mix_slider = two.opacities, two.mix_slider
        self.axes_button, self.plot_2d = two.axes_button, two.plot
        self.progress, self.cancel_button, self.status = jobs.progress, jobs.cancel_button, jobs.status
        # the Automatic tab's parameters by name, as magicgui widgets: widget.grid_size.value = 64
        for name in SCRIPT_FIELDS:
            setattr(self, name, getattr(auto.auto_form, name))
        # the other controls with a .value too (widget.dim.value = 0.2), on the same Qt widgets
        panel = self.select_panel
        self.attributes = ValueOf(src.attribute_list, self.selected_attributes, self.set_attributes)
        self.custom_renderer = ValueOf(src.renderer_check)
        self.attribute_1d, self.colormap_1d = ValueOf(one.attribute_combo), ValueOf(one.colormap_combo)
        self.attribute_x, self.attribute_y = (ValueOf(c) for c in two.attribute_combos)
        self.colormap_x, self.colormap_y = (ValueOf(c) for c in two.colormap_combos)
        self.mix = ValueOf(two.mix_slider)
        self.tool, self.dim = ValueOf(panel.tool_combo), ValueOf(panel.dim_spin)
        self.points_by, self.histogram_2d = ValueOf(panel.color_combo), ValueOf(panel.histogram_check)
        self.show_classes = ValueOf(panel.classes_check)

    def _connect_parts(self) -> None:
        jobs, src, auto = self.jobs, self.source, self.auto
        jobs.progress_changed.connect(self.progress_changed)
        jobs.message.connect(self.message)
        jobs.busy_changed.connect(self._on_busy)
        jobs.cancelling.connect(self._on_cancelling)
        jobs.cancelled.connect(self._on_job_cancelled)
        src.layer_chosen.connect(self._set_layer)
        src.table_loaded.connect(self._set_table)
        src.attributes_ticked.connect(self._schedule_preview)
        src.renderer_check.toggled.connect(self._on_renderer_toggled)
        auto.recompute_wanted.connect(self._schedule_recompute)
        auto.preparation_changed.connect(self._schedule_preview)
        auto.peak_opacity_edited.connect(self.set_peak_opacity)
        auto.peak_color_chosen.connect(self.set_peak_color)
        auto.valley_color_chosen.connect(self.set_valley_color)
        auto.sigma_edited.connect(self.set_sigma_opacity)
        auto.peak_selected.connect(lambda k: self._status(f"peak {k} selected"))
        auto.run_button.clicked.connect(self.run)
        auto.patterns.find_wanted.connect(self.find_patterns)
        auto.patterns.chosen.connect(self.apply_pattern)
        auto.save_result_button.clicked.connect(lambda: self._ask_path(self.save_result, save=True))
        auto.load_result_button.clicked.connect(lambda: self._ask_path(self.load_result, save=False))
        self.tab1d.edited.connect(self._on_1d_edit)
        self.tab2d.edited.connect(self._on_2d_edit)
        self.tab2d.axes_button.clicked.connect(self.run_on_axes)
        self.tabs.currentChanged.connect(self._on_tab_changed)
        self.save_tf_button.clicked.connect(lambda: self._ask_path(self.save_transfer_function, save=True))
        self.load_tf_button.clicked.connect(lambda: self._ask_path(self.load_transfer_function, save=False))
        panel = self.select_panel
        panel.changed.connect(self._on_selection_changed)
        panel.classes_changed.connect(self._write_class_features)
        panel.export_requested.connect(self.export_class)
        panel.tool_changed.connect(self._set_tool)
        panel.points_changed.connect(self._on_points_changed)
        for canvas in self._plots():
            canvas.selectable = True
            canvas.brushed.connect(lambda poly, mode, c=canvas: self._on_brushed(c, poly, mode))
            canvas.cleared.connect(self.clear_selection)
            if canvas is not self.density_plot:  # a click there selects a peak
                canvas.point_clicked.connect(lambda k, c=canvas: self._on_point_clicked(c, k))
        self._view.ready.connect(self._reapply_colors)
        self._view.gave_up.connect(self._reapply_colors)

    # the parts' state under the names scripts and tests use
    @property
    def peak_color_buttons(self) -> list[QPushButton]:
        """One colour button per peak of the result shown."""
        return self.auto.peak_color_buttons

    @property
    def peak_opacity_sliders(self) -> list[QSlider]:
        """One opacity slider per peak of the result shown."""
        return self.auto.peak_opacity_sliders

    @property
    def selected_peak(self) -> int | None:
        """The peak last selected in the density plot or by :meth:`select_peak`."""
        return self.auto.selected_peak

    @property
    def last_message(self) -> tuple[str, str] | None:
        """``(level, text)`` of the latest notification."""
        return self.jobs.last_message

    @property
    def _worker(self) -> Any:
        return self.jobs.worker

    @property
    def _puzzle(self) -> Any:
        return self._view.handle

    @property
    def _pending_view(self) -> Any:
        return self._view.pending

    def changeEvent(self, event: Any) -> None:
        """Taken out of napari's dock (its close button reparents the widget to None): close."""
        super().changeEvent(event)
        if event.type() == QEvent.Type.ParentChange:
            if self.parent() is not None:
                self._docked = True
            elif self._docked and not self._closed:
                self.close()

    def closeEvent(self, event: Any) -> None:
        """Stop following the viewer's layers and take the custom renderer out; a job still
        running applies nothing when it ends."""
        self._closed = self.jobs.closed = self._view.closed = True
        layers = self.viewer.layers
        for emitter in (layers.events.inserted, layers.events.removed, layers.events.reordered):
            with contextlib.suppress(TypeError, ValueError, RuntimeError):
                emitter.disconnect(self._refresh_layers)
        with contextlib.suppress(TypeError, ValueError, RuntimeError):
            self.viewer.dims.events.ndisplay.disconnect(self._on_ndisplay)
        with contextlib.suppress(ValueError):
            self.viewer.mouse_drag_callbacks.remove(self._on_viewer_click)
        self._recompute_timer.stop()
        self._preview_timer.stop()
        self._curves.stop()
        self._view.drop()
        self._follow_features(self._layer, False)
        super().closeEvent(event)

    # ================================================================== messages and jobs
    def _notify(self, level: str, text: str) -> None:
        """Show ``text`` in the status line and as a napari notification."""
        self.jobs.notify(level, text)

    def _status(self, text: str) -> None:
        self.jobs.show_status(text)

    def _guard(self, what: str, fn: Callable, *args: Any) -> Any:
        """Call ``fn``; a ValueError/OSError/TypeError/KeyError becomes an error notification."""
        return self.jobs.guard(what, fn, *args)

    def _ask_path(self, action: Callable[[str], None], *, save: bool, filter: str = "JSON (*.json)") -> None:
        ask_path(self, action, save=save, filter=filter)

    @property
    def busy(self) -> bool:
        """True while a background job runs."""
        return self.jobs.busy

    def cancel(self) -> None:
        """Stop the running job at its next stage boundary; the previous result, table and
        colours stay as they are (nothing to do when no job runs)."""
        self.jobs.cancel()

    def _on_busy(self, busy: bool) -> None:
        self.source.set_busy(busy)
        self.auto.set_busy(busy)
        self.tab2d.set_busy(busy)
        if busy and self._preview_timer.isActive():  # previewed when the job ends (unless its result shows one)
            self._preview_timer.stop()
            self._pending_preview = True
        self.busy_changed.emit(busy)
        if busy:
            return
        if self._pending_recompute:
            self._pending_recompute = False
            self._recompute()
        if self._pending_preview and not self.jobs.busy:
            self._schedule_preview()

    def _on_cancelling(self) -> None:
        self._pending_recompute = False
        self._recompute_timer.stop()

    def _on_job_cancelled(self) -> None:
        self._pending_recompute = False

    # ================================================================== layers
    def _refresh_layers(self, event: Any = None) -> None:
        self._forget_removed_layers()
        try:
            layers = self.viewer.layers
            changed, chosen = self.source.refresh(layers, self._layer, layers.selection.active, self._view.is_own_layer)
            if changed:
                self._set_layer(chosen)
        except RuntimeError:  # the Qt side of this widget is already deleted
            logger.debug("layer list changed after the widget was deleted", exc_info=True)

    @property
    def layer(self) -> Any:
        """The Labels layer being coloured (or None)."""
        return self._layer

    @property
    def image_layer(self) -> Any:
        """The intensity image chosen for measuring (or None)."""
        return self.source.image_layer

    @property
    def table(self) -> Any:
        """The :class:`~napari_volume_puzzle.data.table.SegmentTable` in use (or None)."""
        return self._table

    @property
    def result(self) -> Any:
        """The current :class:`~napari_volume_puzzle.auto.pipeline.AutoResult` (or None)."""
        return self._result

    def select_layer(self, layer: Any) -> None:
        """Make ``layer`` (a Labels layer of the viewer) the one being coloured."""
        self.source.select_layer(layer)

    def _set_layer(self, layer: Any) -> None:
        if layer is self._layer:
            return
        self._view.drop()
        self._keep_layer_state()
        self._follow_features(self._layer, False)
        self._layer = layer
        self._follow_features(layer, True)
        kept = self._layer_states.pop(id(layer), None)
        state = kept[1] if kept is not None and kept[0] is layer else _LayerState()
        self._colors = state.colors
        self._look.picked = state.picked
        self._result, self._result_layer = (state.result, layer) if state.result is not None else (None, None)
        self.select_panel.restore(state.selection, state.classes)
        self._load_layer_table()
        if state.patterns:
            self.auto.patterns.show_patterns(*state.patterns)
        self.auto.rebuild_peaks(self._result)
        self._update_auto_controls()
        self._update_auto_plots()
        self._sync_view()

    def _forget_removed_layers(self) -> None:
        layers = list(self.viewer.layers)
        for key, (ly, _) in list(self._layer_states.items()):
            if not any(ly is other for other in layers):
                del self._layer_states[key]

    def _keep_layer_state(self) -> None:
        """Remember the current layer's result, colours, selection and classes, to show them
        again when it is chosen again (layers no longer in the viewer are forgotten)."""
        self._forget_removed_layers()
        layer = self._layer
        if layer is None or not any(layer is other for other in self.viewer.layers):
            return
        self._layer_states[id(layer)] = (
            layer,
            _LayerState(
                result=self._result if self._result_layer is layer else None,
                colors=self._colors,
                selection=self.select_panel.selection,
                classes=self.select_panel.classes,
                picked=self._look.picked,
                patterns=self._shown_patterns(),
            ),
        )

    def _follow_features(self, layer: Any, on: bool) -> None:
        emitter = getattr(getattr(layer, "events", None), "features", None)
        if emitter is None:
            return
        try:
            (emitter.connect if on else emitter.disconnect)(self._on_features_changed)
        except (TypeError, ValueError, RuntimeError):
            logger.debug("features event (dis)connection failed", exc_info=True)

    def _on_features_changed(self, event: Any = None) -> None:
        # e.g. the table reader attached a table: it sets features, then metadata, so look
        # again once control returns to the event loop
        if self._writing_features:
            return  # the result columns this widget wrote: the attribute table is the same
        layer = self._layer
        if layer is not None:
            self.source.forget_table(layer)
        QTimer.singleShot(0, lambda: self._reload_table_of(layer))

    def _reload_table_of(self, layer: Any) -> None:
        try:
            if layer is self._layer and layer is not None:
                self._load_layer_table()
                self._status(f"attribute table of {layer.name!r} changed")
        except RuntimeError:  # widget deleted meanwhile
            pass

    def _load_layer_table(self) -> None:
        self._set_table(*self.source.table_of(self._layer))

    def _set_table(self, table: Any, source: str) -> None:
        self._table = table
        self.auto.patterns.show_patterns([], [])  # found on another table
        self._table_source = source
        self.source.show_table(table, source, has_layer=self._layer is not None)
        names = self._numeric()
        self.tab1d.set_attributes(names)
        self.tab2d.set_attributes(names)
        self.select_panel.set_attributes(names)
        self._update_1d_plot()
        self._update_2d_plot()
        self.update_preparation()

    def _numeric(self) -> list[str]:
        return [] if self._table is None else list(self._table.numeric_columns)

    def selected_attributes(self) -> list[str]:
        """Names of the checked attributes, in table order."""
        return self.source.selected_attributes()

    def set_attributes(self, names: list[str]) -> None:
        """Check exactly the attributes in ``names``."""
        self.source.set_attributes(names)

    def load_table(self, path: str) -> None:
        """Read a CSV / Parquet table, align it to the layer's segments and use it."""
        self.source.load_table(path)

    def measure(self) -> None:
        """Measure the segments of the layer (optionally with the intensity image) in a worker."""
        self.source.measure()

    # ================================================================== automatic
    def auto_parameters(self) -> Any:
        """The automatic tab's parameters, an :class:`~napari_volume_puzzle.auto.params.AutoParams`."""
        return self.auto_form.params()

    def _can_run(self, what: str) -> bool:
        if self.jobs.refuse_if_busy():
            return False
        if self._layer is None:
            self._notify("error", f"{what}: no Labels layer selected")
            return False
        if self._table is None:
            self._notify("error", f"{what}: the layer has no attribute table; measure the segments or load a table")
            return False
        return True

    def run(self) -> None:
        """Compute the automatic transfer function in a background worker."""
        if not self._can_run("Run"):
            return
        attributes = self.selected_attributes()
        if not attributes:
            self._notify("error", "Run: no attributes selected")
            return
        self._run_auto(attributes, self.auto_parameters(), "Run")

    def run_on_axes(self) -> None:
        """The automatic transfer function on the 2D tab's two attributes as the density's
        axes (``method="axes"``; the Automatic tab's other parameters), in a background
        worker; the result shows in the Automatic tab."""
        what = "Automatic on these axes"
        if not self._can_run(what):
            return
        ax, ay = self.tab2d.axes
        if not ax or not ay:
            self._notify("error", f"{what}: the table has no two numeric attributes")
            return
        if ax == ay:
            self._notify("error", f"{what}: choose two different attributes for x and y (both are {ax!r})")
            return
        params = self.auto_parameters().replace(method=AXES, projection_params={})
        self._run_auto([ax, ay], params, what)

    def _run_auto(self, attributes: list[str], params: Any, what: str) -> None:
        table, layer = self._table, self._layer
        if len(table) < 3:
            self._notify(
                "error",
                f"{what}: the table has {len(table)} segment(s); the automatic transfer function needs at least 3",
            )
            return
        params = params_for_table(params, table)

        def job(progress: Callable[[str, float], None]) -> Any:
            from ...auto.pipeline import auto_transfer_function

            return auto_transfer_function(table, attributes, params=params, progress=progress)

        self.jobs.start(job, lambda r: self._on_result(r, layer), what)

    # ------------------------------------------------------------------ pattern finder
    @property
    def patterns(self) -> list:
        """The patterns the finder's list shows, best first (``find_patterns`` objects)."""
        return list(self.auto.patterns.patterns)

    def _shown_patterns(self) -> tuple:
        panel = self.auto.patterns
        if not panel.patterns:
            return ()
        return (list(panel.patterns), list(self._pattern_pictures), panel.summary.text())

    def find_patterns(self) -> None:
        """Search subsets of the checked attributes for the most spatially coherent transfer
        function (:func:`~napari_volume_puzzle.auto.patterns.find_patterns`, with the
        Automatic tab's parameters) in a background worker; list the best with pictures."""
        what = "Find patterns"
        if not self._can_run(what):
            return
        attributes = self.selected_attributes()
        if len(attributes) < 2:
            self._notify("error", f"{what}: check at least two attributes to search their subsets")
            return
        table, layer = self._table, self._layer
        if len(table) < 10:
            self._notify("error", f"{what}: the table has {len(table)} segment(s); the search needs at least 10")
            return
        params = params_for_table(self.auto_parameters(), table)
        if params.method == AXES:
            params = params.replace(method="pca", projection_params={})
        data = level0(layer)
        labels = data if data.ndim == 3 else None
        spacing = tuple(float(v) for v in layer.scale[-3:]) if labels is not None else None

        def job(progress: Callable[[str, float], None]) -> Any:
            from ...auto.patterns import find_patterns, table_positions
            from ...render.reference import thumbnail

            volume = labels  # a lazy array is read block by block (the graph) and at samples (the pictures)
            if volume is None and table_positions(table) is None:
                raise ValueError(
                    "the search needs where the segments are: a 3D Labels layer, or centroid columns "
                    "(centroid_z, centroid_y, centroid_x) in the table"
                )
            found = find_patterns(
                table,
                labels=volume,
                spacing=spacing,
                attributes=attributes,
                params=params,
                top=PATTERNS_SHOWN,
                progress=lambda stage, f: progress(stage, 0.9 * f),
            )
            pictures = []
            for i, p in enumerate(found):
                progress(f"pictures {i + 1}/{len(found)}", 0.9 + 0.1 * i / max(1, len(found)))
                if volume is None:
                    pictures.append(np.zeros((THUMBNAIL_SIZE, THUMBNAIL_SIZE, 3), np.uint8))
                else:
                    pictures.append(thumbnail(volume, p.result.segment_ids, pattern_colors(p), size=THUMBNAIL_SIZE))
            return found, pictures

        def done(value: Any) -> None:
            found, pictures = value
            if layer is not self._layer or table is not self._table:
                self._status("patterns discarded: the layer or its table changed while they were searched")
                return
            if not found:
                self._notify("warning", f"{what}: no subset of the checked attributes could be run")
                return
            best = found[0]
            summary = (
                f"best: {', '.join(best.attributes)} (z = {best.score:.1f}); "
                f"pictures: each pattern's most coherent peak, seen along z"
            )
            self._pattern_pictures = pictures
            self.auto.patterns.show_patterns(found, pictures, summary)
            self._status(f"{counted(len(found), 'pattern')} found; double-click one, or Apply, to use it")

        self.jobs.start(job, done, what, kept="the list of patterns is unchanged")

    def apply_pattern(self, index: int) -> None:
        """Use pattern ``index`` of the list: check its attributes and show its result
        (colours, plots, ``layer.features``), its most coherent peak selected."""
        found = self.auto.patterns.patterns
        if not 0 <= index < len(found):
            self._notify("error", f"Apply pattern: there is no pattern {index + 1} (the list has {len(found)})")
            return
        if self.jobs.refuse_if_busy():
            return
        p = found[index]
        self.set_attributes(list(p.attributes))
        self._on_result(p.result, self._layer)
        if p.peak >= 0:
            self.auto.select_peak(p.peak)
        self._status(f"pattern {index + 1} applied: {', '.join(p.attributes)} (z = {p.score:.1f})")

    def _schedule_preview(self, *args: Any) -> None:
        self._preview_timer.start()

    def update_preparation(self) -> None:
        """Show what the attribute preparation decides for the selected attributes with the
        form's settings: computed here when the table is small enough (cheap), else
        only the transform choices, the decisions coming with the run's result.

        Deferred while a job runs (both would capture warnings of the same process).
        """
        self._preview_timer.stop()
        if self.jobs.busy:
            self._pending_preview = True
            return
        self._pending_preview = False
        self.auto.show_preview(self._table, self.selected_attributes())

    def _schedule_recompute(self, *args: Any) -> None:
        if self._result is not None:
            self._recompute_timer.start()

    def _recompute(self) -> None:
        from ...auto.params import RECOMPUTE_PARAMETERS

        result = self._result
        if result is None:
            return
        if self.jobs.busy:
            self._pending_recompute = True
            return
        p = self.auto_parameters()
        changes = {k: getattr(p, k) for k in RECOMPUTE_PARAMETERS if getattr(p, k) != getattr(result.params, k)}
        if not changes:
            return
        layer = self._result_layer

        def job(progress: Callable[[str, float], None]) -> Any:
            return result.recompute(progress=progress, **changes)

        self.jobs.start(job, lambda r: self._on_result(self._keep_edits(r, result.transfer), layer), "Recompute")

    def _keep_edits(self, new: Any, started_with: Any) -> Any:
        """``new`` recoloured with colour edits made while it was recomputed."""
        current = None if self._result is None else self._result.transfer
        if current is None or current == started_with:
            return new
        try:
            return new.recolor(transfer=fit_peaks(current, new.n_peaks))
        except ValueError:
            return new

    def _on_result(self, result: Any, layer: Any) -> None:
        if layer is not self._layer:
            self._status("result discarded: the Labels layer changed while it was computed")
            return
        self._result = result
        self._result_layer = layer
        self.auto.rebuild_peaks(result)
        self._update_auto_controls()
        self._update_auto_plots()
        self._preview_timer.stop()
        self._pending_preview = False
        self.auto.show_result_preparation(result, self._table)
        if self.tabs.currentIndex() != 0:
            self.tabs.blockSignals(True)
            self.tabs.setCurrentIndex(0)
            self.tabs.blockSignals(False)
        self._apply_colors(result.segment_ids, result.rgba)
        self._write_result_features(layer, result)
        used = int(np.count_nonzero(result.used))
        on = f" on the axes {result.axes[0]} and {result.axes[1]}" if result.params.method == AXES else " projected"
        self._status(f"{counted(result.n_peaks, 'peak')}, {used} of {len(result.segment_ids)} segments{on}")
        self.progress.setValue(100)
        self.result_ready.emit()

    def _update_auto_controls(self) -> None:
        self.auto.update_controls(self._result)

    def _update_auto_plots(self) -> None:
        self.auto.update_plots(self._result)

    def _write_result_features(self, layer: Any, result: Any) -> None:
        """The run's per-segment results into ``layer.features`` (prefix ``vp_``: the embedding
        ``x`` / ``y``, ``peak``, ``valley``, ``sigma``, ``used``), after the user's columns;
        a re-run replaces them."""
        from ...data.features import RESULT_PREFIX

        columns = {
            "x": result.embedding[:, 0],
            "y": result.embedding[:, 1],
            "peak": result.peak,
            "valley": result.valley,
            "sigma": result.sigma,
            "used": result.used,
        }
        if not self._write_features(layer, result.segment_ids, columns, "results", replace_all=True):
            return
        logger.info("wrote %d result columns (%s*) to %r's features", len(columns), RESULT_PREFIX, layer.name)
        if self.select_panel.classes:  # a run replaces every result column: the classes again
            self._write_class_features(announce=False)

    def _write_features(self, layer: Any, ids: Any, columns: dict, what: str, replace_all: bool) -> bool:
        """Per-segment ``columns`` into ``layer.features`` (prefixed, after the user's
        columns, :func:`~napari_volume_puzzle.data.features.merge_result_columns`); a
        warning instead when they cannot be written (the result itself stands)."""
        from ...data.features import merge_result_columns

        try:
            merged = merge_result_columns(getattr(layer, "features", None), ids, columns, replace_all=replace_all)
        except ValueError as exc:
            self._notify("warning", f"the {what} were not written to the layer's features: {exc}")
            return False
        self._writing_features = True
        try:
            layer.features = merged
        except Exception as exc:  # napari refused the table
            self._notify("warning", f"the {what} were not written to the layer's features: {exc}")
            return False
        finally:
            self._writing_features = False
        return True

    # ------------------------------------------------------------- cheap edits
    def _recolor(self, **changes: Any) -> None:
        if self._result is None:
            return
        try:
            result = self._result.recolor(**changes)
        except ValueError as exc:
            self._notify("error", f"Transfer function: {exc}")
            return
        self._result = result
        self._update_auto_controls()
        self._update_auto_plots()
        if self.tabs.currentIndex() == 0:
            self._apply_colors(result.segment_ids, result.rgba)

    def set_peak_opacity(self, peak: int, opacity: float) -> None:
        """Set the opacity (in [0, 1]) of one Morse-Smale peak and repaint."""
        if self._result is None:
            return
        tf = self._result.transfer.with_peak(int(peak), opacity=float(opacity))
        self._recolor(peak_opacity=tf.peak_opacity)

    def set_peak_color(self, peak: int, rgb: Any) -> None:
        """Set the colour (RGB in [0, 1]) of one peak and repaint."""
        if self._result is None:
            return
        try:
            tf = self._result.transfer.with_peak(int(peak), color=rgb)
        except ValueError as exc:
            self._notify("error", f"Peak colour: {exc}")
            return
        self._recolor(peak_colors=tf.peak_colors)

    def set_valley_color(self, rgb: Any) -> None:
        """Set the valley colour (RGB in [0, 1]) and repaint."""
        self._recolor(valley_color=np.asarray(rgb, float)[:3])

    def set_sigma_opacity(self, alphas: Any) -> None:
        """Set alpha(sigma) and repaint: ``(k, 2)`` control points ``(sigma, alpha)``, or one
        value in [0, 1] at each of :data:`SIGMA_POINTS`."""
        a = np.asarray(alphas, float)
        if a.shape == (len(SIGMA_POINTS),):
            a = np.column_stack([SIGMA_POINTS, a])
        if a.ndim != 2 or a.shape[1] != 2:
            self._notify(
                "error", f"alpha(sigma) needs (sigma, alpha) points or {len(SIGMA_POINTS)} values, got {a.shape}"
            )
            return
        self._recolor(sigma_opacity=a)

    # ------------------------------------------------------------- save / load
    def save_result(self, path: str) -> None:
        """Save the automatic result as JSON."""
        if self._result is None:
            self._notify("error", "Save result: nothing computed yet")
            return
        try:
            self._result.save(path)
        except (OSError, ValueError, TypeError) as exc:
            self._notify("error", f"Save result: {exc}")
            return
        self._status(f"result saved to {path}")

    def load_result(self, path: str) -> None:
        """Load a saved automatic result, show it and colour the layer with it."""
        if self.jobs.refuse_if_busy():
            return
        if self._layer is None:
            self._notify("error", "Load result: no Labels layer selected")
            return
        from ...auto.pipeline import load_result

        result = self._guard("Load result", load_result, path)
        if result is None:
            return
        if self._table is not None and not np.isin(result.segment_ids, self._table.ids).any():
            self._notify("warning", "Load result: none of its segment ids are in the layer's table")
        self._set_auto_parameters(result.params, result.attributes)
        self._on_result(result, self._layer)
        self._status(f"result loaded from {path}")

    def _set_auto_parameters(self, p: Any, attributes: Sequence[str] = ()) -> None:
        """Show ``p`` in the form; a result on two axes also shows them in the 2D tab."""
        self.auto_form.set_params(p)
        if p.method == AXES and len(attributes) == 2 and all(a in self._numeric() for a in attributes):
            self.tab2d.set_axes(attributes)
            self._update_2d_plot()

    def current_transfer_function(self) -> Any:
        """The transfer function of the current tab (None if there is none)."""
        tab = self.tabs.currentIndex()
        if tab == 0:
            return None if self._result is None else self._result.transfer
        return self._guard("Transfer function", self.transfer_1d if tab == 1 else self.transfer_2d)

    def save_transfer_function(self, path: str) -> None:
        """Save the current tab's transfer function as JSON."""
        tf = self.current_transfer_function()
        if tf is None:
            self._notify("error", "Save transfer function: none defined in this tab")
            return
        try:
            tf.save(path)
        except (OSError, ValueError) as exc:
            self._notify("error", f"Save transfer function: {exc}")
            return
        self._status(f"transfer function saved to {path}")

    def load_transfer_function(self, path: str) -> None:
        """Load a transfer function; its kind selects the tab it goes to."""
        from ...transfer import AutoTransferFunction, TransferFunction1D, load_transfer_function

        tf = self._guard("Load transfer function", load_transfer_function, path)
        if tf is None:
            return
        if isinstance(tf, AutoTransferFunction):
            if self._result is None:
                self._notify("error", "Load transfer function: run the automatic transfer function first")
                return
            if tf.n_peaks != self._result.n_peaks:
                self._notify(
                    "warning",
                    f"Load transfer function: it has {counted(tf.n_peaks, 'peak')}, the result "
                    f"{self._result.n_peaks}; extra peaks dropped / missing ones default",
                )
                tf = fit_peaks(tf, self._result.n_peaks)
            self.tabs.setCurrentIndex(0)
            self._recolor(transfer=tf)
        elif isinstance(tf, TransferFunction1D):
            self._show_loaded(1, tf)
        else:
            self._show_loaded(2, tf)
        self._status(f"transfer function loaded from {path}")

    def _show_loaded(self, tab: int, tf: Any) -> None:
        """Show a loaded 1D or 2D transfer function in its tab and colour the layer with it."""
        try:
            if tab == 1:
                self.tab1d.set_transfer(tf)
                replaced = False
            else:
                replaced = self.tab2d.set_transfer(tf)
        except ValueError as exc:
            self._notify("error", f"Load transfer function: {exc}")
            return
        if replaced:
            self._notify("warning", f"Load transfer function: custom 2D colormaps are shown as {FALLBACK_COLORMAP!r}")
        if self.tabs.currentIndex() != tab:
            self.tabs.setCurrentIndex(tab)  # applies
        else:
            (self._on_1d_edit if tab == 1 else self._on_2d_edit)()
        self._update_tab_plots(tab)

    # ================================================================== 1D / 2D
    def transfer_1d(self) -> Any:
        """The 1D tab's :class:`~napari_volume_puzzle.transfer.TransferFunction1D` (None without attributes)."""
        return self.tab1d.transfer()

    def transfer_2d(self) -> Any:
        """The 2D tab's :class:`~napari_volume_puzzle.transfer.TransferFunction2D` (None without attributes)."""
        return self.tab2d.transfer()

    def _on_1d_edit(self, *args: Any) -> None:
        self._update_1d_plot()
        if self.tabs.currentIndex() == 1:
            self._apply_tab(1)

    def _on_2d_edit(self, *args: Any) -> None:
        self._update_2d_plot()
        if self.tabs.currentIndex() == 2:
            self._apply_tab(2)

    def _on_tab_changed(self, index: int) -> None:
        self._apply_tab(index)
        self._update_tab_plots(index)

    def _update_tab_plots(self, index: int) -> None:
        """Redraw the plots of tab ``index`` (the others are redrawn when their tab is shown)."""
        (self._update_auto_plots, self._update_1d_plot, self._update_2d_plot)[index]()

    def _apply_tab(self, index: int) -> None:
        """Colour the layer with the transfer function of tab ``index``."""
        if self._layer is None:
            return
        if index == 0:
            if self._result is not None:
                self._apply_colors(self._result.segment_ids, self._result.rgba)
            return
        if self._table is None:
            self._status("no attribute table: measure the segments or load a table")
            return
        tf = self._guard("Transfer function", self.transfer_1d if index == 1 else self.transfer_2d)
        if tf is None:
            return
        rgba = self._guard("Transfer function", self._evaluated, tf)
        if rgba is not None:
            self._apply_colors(self._table.ids, rgba)

    def _evaluated(self, tf: Any) -> np.ndarray:
        """``tf.evaluate(table)``, kept for the last transfer function and table: a brush or
        a pick redraws the plots with the colours the view has, without evaluating again."""
        try:
            key = (self._table, tf.to_json())
        except (TypeError, ValueError):  # not serialisable: no memo
            return tf.evaluate(self._table)
        memo = self._evaluated_memo
        if memo is not None and memo[0][0] is key[0] and memo[0][1] == key[1]:
            return memo[1]
        rgba = tf.evaluate(self._table)
        self._evaluated_memo = (key, rgba)
        return rgba

    def _update_1d_plot(self) -> None:
        tf = self._guard("1D transfer function", self.transfer_1d) if self._table is not None else None
        self.tab1d.show_plot(self._table, tf)

    def _update_2d_plot(self, points_only: bool = False) -> None:
        """The 2D tab's plot and curve histograms (``points_only``: the scatter alone)."""
        tf = self._guard("2D transfer function", self.transfer_2d) if self._table is not None else None
        if tf is None:
            self.tab2d.show_plot(None, None, None)
            return
        rgba = self._guard("2D transfer function", self._evaluated, tf)
        if rgba is not None:
            (self.tab2d.show_points if points_only else self.tab2d.show_plot)(self._table, tf, rgba)

    def _update_point_plots(self) -> None:
        """Redraw what shows the selection, the picked segment and the points' colours in the
        current tab: the automatic tab's plots (the density one only when its content
        changed), the 2D scatter; the 1D histogram shows none of them."""
        index = self.tabs.currentIndex()
        if index == 0:
            self._update_auto_plots()
        elif index == 2:
            self._update_2d_plot(points_only=True)

    # ================================================================== selection
    def _plots(self) -> tuple[PlotCanvas, ...]:
        return (self.density_plot, self.embedding_plot, self.plot_1d, self.plot_2d)

    @property
    def selection(self) -> np.ndarray | None:
        """The selected segment ids (sorted uint64), or None."""
        return self.select_panel.selection

    def select_ids(self, ids: Any, mode: str = "replace") -> None:
        """Select segments by id (``mode``: ``"replace"``, ``"add"`` or ``"subtract"``)."""
        self._guard("Selection", self.select_panel.apply, ids, mode)

    def clear_selection(self) -> None:
        """No selection: the view as the transfer function makes it."""
        self.select_panel.clear()

    def _on_selection_changed(self) -> None:
        self._reapply_colors()
        self._update_point_plots()
        sel = self.select_panel.selection
        if self.select_panel.show_classes:
            self._status(f"{counted(len(self.select_panel.classes), 'class')} shown in their colours")
        else:
            self._status("no selection" if sel is None else f"{counted(sel.size, 'segment')} selected")

    def _on_points_changed(self) -> None:
        for canvas in (self.embedding_plot, self.plot_2d):
            canvas.histogram = self.select_panel.histogram
        self._update_point_plots()

    def _set_tool(self, tool: str) -> None:
        for canvas in self._plots():
            canvas.tool = tool

    def _plot_points(self, canvas: PlotCanvas) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
        """The segment ids and plot coordinates ``(u, v)`` of a plot's points (``v`` None for
        the 1D histogram, whose points are attribute values along ``u``)."""
        if canvas in (self.density_plot, self.embedding_plot):
            r = self._result
            return None if r is None else (r.segment_ids, *embedding_points(r))
        if self._table is None:
            return None
        if canvas is self.plot_1d:
            tf = self._guard("1D transfer function", self.transfer_1d)
            return None if tf is None else (*self.tab1d.points(self._table, tf), None)
        tf = self._guard("2D transfer function", self.transfer_2d)
        return None if tf is None else self.tab2d.points(self._table, tf)

    def _on_brushed(self, canvas: PlotCanvas, polygon: np.ndarray, mode: str) -> None:
        from ...selection import points_in_polygon

        pts = self._plot_points(canvas)
        if pts is None:
            return
        ids, u, v = pts
        if v is None:  # the histogram: the brushed range of values
            lo, hi = float(polygon[:, 0].min()), float(polygon[:, 0].max())
            inside = (u >= lo) & (u <= hi)
        else:
            inside = points_in_polygon(u, v, polygon)
        self.select_ids(ids[inside], mode)

    def segment_text(self, segment_id: int) -> str:
        """One line about a segment: its id and attribute values (and a run's peak and sigma)."""
        return self._look.text(segment_id)

    def pick_segment(self, segment_id: int | None) -> None:
        """Show a segment's attributes and ring its point in the plots (None: nothing picked)."""
        self._look.picked = None if segment_id is None else int(segment_id)
        self.select_panel.picked_label.setText(
            "no segment under the cursor" if segment_id is None else self.segment_text(int(segment_id))
        )
        self._update_point_plots()
        self.segment_picked.emit(self._look.picked)

    def _on_point_clicked(self, canvas: PlotCanvas, index: int) -> None:
        pts = self._plot_points(canvas)
        if pts is None or not 0 <= index < len(pts[0]):
            return
        segment = int(pts[0][index])
        self.pick_segment(segment)
        self.focus_segment(segment)

    def select_peak(self, peak: int) -> None:
        """Bring peak ``peak``'s row of the peak list into view and give its opacity slider the focus."""
        self.auto.select_peak(peak)

    def focus_segment(self, segment_id: int) -> None:
        """Centre the camera on a segment (its voxels' mean, found in a background thread)."""
        layer = self._layer
        if layer is None or getattr(layer, "ndim", 0) != 3:
            return
        from napari.qt.threading import thread_worker

        data = level0(layer)
        self._focus_token += 1
        token = self._focus_token

        def done(c: Any) -> None:
            # only the latest request moves the camera, and only on the layer it was for
            if self._closed or c is None or layer is not self._layer or token != self._focus_token:
                return
            centre_camera(self.viewer, layer, c)

        def failed(exc: BaseException) -> None:
            logger.debug("centring on a segment failed", exc_info=exc)
            if not self._closed:
                self._notify("warning", f"could not centre the camera on segment {segment_id}: {exc}")

        worker = thread_worker(segment_centre, start_thread=False)(data, segment_id)
        worker.returned.connect(done)
        worker.errored.connect(failed)
        worker.start()

    def _on_viewer_click(self, viewer: Any, event: Any) -> Any:
        """A click (no drag) in the viewer picks the segment under the cursor: in 3D the first
        segment along the ray that the colours show (``pick_on_ray``), in 2D the voxel's."""
        if self._closed or self._layer is None:
            return
        active = viewer.layers.selection.active
        if getattr(active, "mode", "pan_zoom") not in ("pan_zoom", "transform"):
            return  # painting, filling, ...: the click is the tool's
        press = tuple(event.position)
        yield
        moved = False
        while event.type == "mouse_move":
            moved = True
            yield
        if moved and np.linalg.norm(np.subtract(event.position, press)) > 0:
            return
        try:
            self.pick_segment(segment_at(self._layer, event, self._shown_alphas))
        except Exception as exc:  # inside napari's mouse callback: never a traceback
            logger.debug("pick failed", exc_info=True)
            self._notify("warning", f"Pick: {exc}")

    def _shown_alphas(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The segment ids coloured and the opacities they are shown with (None: no colours yet)."""
        if self._colors is None:
            return None
        ids, rgba = self._colors
        return ids, self._look.shown(ids, rgba)[:, 3]

    def _write_class_features(self, announce: bool = True) -> None:
        """The kept classes as the ``vp_class`` column of the layer's features (0: none)."""
        layer = self._layer
        ids = self._table.ids if self._table is not None else None
        if layer is None or ids is None:
            return
        columns = {"class": self.select_panel.class_numbers(ids)}
        if not self._write_features(layer, ids, columns, "classes", replace_all=False) or not announce:
            return
        cls = self.select_panel.classes[-1]
        self._status(f"kept {cls.name}: {counted(cls.ids.size, 'segment')} (features column vp_class)")

    def export_class(self, number: int) -> None:
        """Class ``number`` as a new Labels layer: the same ids and voxels, every other segment 0
        (computed in the background; scale and translate as the source layer)."""
        layer = self._layer
        classes = {c.number: c for c in self.select_panel.classes}
        if layer is None or number not in classes or self.jobs.refuse_if_busy():
            return
        from ..puzzle_layer import layer_placement

        cls = classes[number]
        data = level0(layer)
        meta = {**layer_placement(layer), "name": f"{layer.name} {cls.name}"}

        def job(progress: Callable[[str, float], None]) -> Any:
            from ...selection import keep_segments

            progress("export", 0.0)
            out = keep_segments(data, cls.ids)
            progress("export", 1.0)
            return out

        def done(out: Any) -> None:
            self.viewer.add_labels(out, **meta)
            self._status(f"{cls.name} added as the layer {meta['name']!r}")

        self.jobs.start(job, done, f"Export {cls.name}", kept="no layer was added")

    # ================================================================== colours
    def _apply_colors(self, segment_ids: np.ndarray, rgba: np.ndarray) -> None:
        """Colour the segments: through the custom renderer when on, else the layer's colormap."""
        layer = self._layer
        if layer is None:
            return
        self._colors = (np.asarray(segment_ids), np.asarray(rgba))  # the caller's arrays: shown() caches on them
        rgba = self._look.shown(*self._colors)
        if self._view.show_colors(segment_ids, rgba):
            self.colors_applied.emit()
            return
        from ..colors import apply_segment_colors

        try:
            apply_segment_colors(layer, segment_ids, rgba)
        except ValueError as exc:
            self._notify("error", f"Colours: {exc}")
            return
        self.colors_applied.emit()

    def _reapply_colors(self) -> None:
        if self._colors is not None:
            self._apply_colors(*self._colors)

    def _on_renderer_toggled(self, on: bool) -> None:
        if not on:
            self._view.drop()
            self._reapply_colors()
            return
        if self._layer is None:
            self._notify("warning", "custom 3D renderer: no Labels layer selected")
            self._view.uncheck()
            return
        self._sync_view()

    def _on_ndisplay(self, event: Any = None) -> None:
        self._sync_view()

    def _sync_view(self) -> None:
        """Start preparing the custom view in the background when it is wanted (see
        :meth:`~._view.CustomView.wanted`); napari's rendering shows the layer until it is ready."""
        self._view.sync(self._layer, self._colors)

    def _on_view_progress(self, stage: str, fraction: float) -> None:
        if not self.jobs.busy:  # a running job owns the progress bar
            self.jobs.show_progress(stage, fraction)
