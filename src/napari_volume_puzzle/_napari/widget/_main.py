"""The "Volume Puzzle" dock widget: pick a Labels layer, get an attribute table, colour segments.

Three ways to colour the segments of a napari Labels layer, one tab each:

* **Automatic** - the density-based transfer function of the paper
  (:func:`~napari_volume_puzzle.auto.pipeline.auto_transfer_function`), computed in a background
  thread; the result view shows the 2D density with its peaks and valleys and the
  embedding coloured by each segment's RGBA. Peak colours and opacities, the valley colour
  and alpha(sigma) are edited with cheap :meth:`AutoResult.recolor` calls; bandwidth,
  grid size, persistence and interpolation changes call :meth:`AutoResult.recompute` in
  the background (the projection is kept).
* **1D** - one attribute through a colormap and a piecewise-linear opacity curve (a
  :class:`~._curve.CurveEditor` over the attribute's histogram and the colormap).
* **2D** - two attributes, two colormaps, per-axis opacity curves and a mix weight; "Automatic
  on these axes" runs the automatic transfer function with the two attributes as the
  density's axes (``method="axes"``) and shows it in the Automatic tab.

The Automatic tab's preparation table shows what the attribute preparation
(:func:`~napari_volume_puzzle.data.prepare.prepare_attributes`) decides for each selected
attribute: a preview computed here when the table is small enough
(:data:`PREVIEW_MAX_ROWS`, :data:`PREVIEW_MAX_WORK`), the result's own record after a run.

A background job reports its progress by stage; Cancel stops it at the next stage boundary
(a job cannot be interrupted inside a stage, e.g. a projection or a measurement, whose result
is then dropped when it arrives), and the previous result, table and colours stay. Warnings
of a job (every ``UserWarning``, and log records at WARNING or above of the
``napari_volume_puzzle`` loggers from the job's thread) become napari notifications.

The attribute table comes from (first found): a table measured or loaded in this widget for
the layer, ``layer.metadata["segment_table"]`` (stored by the plugin's table reader, used
while ``layer.features`` still holds that table), or ``layer.features`` (napari's convention). The user's layer data, features and metadata are
never modified: only its colormap (or, with "custom 3D renderer", the colours of the
puzzle layer :func:`~napari_volume_puzzle.add_puzzle_volume` puts above it).

Errors are shown as napari notifications and in the widget's status line, never as a
traceback dialog. Heavy modules (numerics, numba, umap) are imported only when used.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from napari.utils.notifications import show_error, show_info, show_warning
from qtpy.QtCore import QEvent, Qt, QTimer, Signal
from qtpy.QtGui import QColor
from qtpy.QtWidgets import (
    QCheckBox,
    QColorDialog,
    QComboBox,
    QFileDialog,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QProgressBar,
    QPushButton,
    QScrollArea,
    QSlider,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from ..._validate import counted
from ..reader import METADATA_KEY
from ._curve import CurveEditor
from ._forms import AXES, AutoParamsForm
from ._plot import Line, Marker, PlotCanvas, Scatter, bar_image, partition_image, to_unit
from ._prep import PreparationView, rows_from_preparation, rows_pending
from ._select import SelectionPanel

__all__ = ["PREVIEW_MAX_ROWS", "PREVIEW_MAX_WORK", "SIGMA_POINTS", "VolumePuzzleWidget"]

logger = logging.getLogger(__name__)
#: the logger hierarchy whose warnings during a job become notifications
_PACKAGE_LOGGER = __name__.split(".")[0]

#: sigma positions that :meth:`VolumePuzzleWidget.set_sigma_opacity` takes one value each for
SIGMA_POINTS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
#: colours sampled from a colormap for a curve editor's ramp
_RAMP_SAMPLES = 64
_HIST_BINS = 64
#: the shortest interval between two recolourings while a curve's point is dragged (ms)
_DRAG_MS = 80
#: the tallest the 1D and 2D plots grow (pixels)
_PLOT_MAX_HEIGHT = 320
#: peak rows the peak list shows without scrolling
_PEAK_ROWS_SHOWN = 6
#: pixels from a peak's drawn marker within which a click in the density plot selects it
MARKER_PICK = 10.0
#: the preparation preview is computed in the GUI thread only for tables with fewer rows ...
PREVIEW_MAX_ROWS = 200_000
#: ... and at most this many rows x selected attributes (its cost grows with both: about
#: 0.2 s at this size on two shared cores); larger tables show the decisions after Run
PREVIEW_MAX_WORK = 1_000_000


#: how the curve editors are used
_CURVE_TIP = "drag a point; double-click to add one; right-click or Del removes one"


def _on_unit_range(points: Any) -> np.ndarray:
    """Control points spanning exactly x = 0 .. 1, the same piecewise-linear function
    (``np.interp`` is constant beyond the end points, so they are repeated at 0 and 1)."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    if pts[0, 0] > 0:
        pts = np.vstack([[0.0, pts[0, 1]], pts])
    if pts[-1, 0] < 1:
        pts = np.vstack([pts, [1.0, pts[-1, 1]]])
    if len(pts) < 2:
        pts = np.array([[0.0, pts[0, 1]], [1.0, pts[0, 1]]])
    return pts


def _unit(values: np.ndarray, rng: Any = None) -> np.ndarray:
    """``values`` mapped to [0, 1] as a transfer function maps them: over ``rng`` if given,
    else over their finite min and max (:func:`~napari_volume_puzzle.transfer.finite_range`)."""
    from ...transfer import finite_range

    return to_unit(values, *(finite_range(values) if rng is None else rng))


def _level0(layer: Any) -> Any:
    """A Labels layer's full-resolution array (level 0 of a multiscale one: data coordinates)."""
    return layer.data[0] if getattr(layer, "multiscale", False) else layer.data


def _preview_allowed(n_rows: int, n_attributes: int) -> bool:
    return n_rows < PREVIEW_MAX_ROWS and n_rows * max(n_attributes, 1) <= PREVIEW_MAX_WORK


class _Cancelled(Exception):
    """Raised by a job's progress callback after Cancel: the job stops at that stage boundary."""


class _ThreadRecords(logging.Handler):
    """Collects the messages of the WARNING+ records one thread logs."""

    def __init__(self, thread_id: int) -> None:
        super().__init__(logging.WARNING)
        self.thread_id = thread_id
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread != self.thread_id:
            return
        try:
            self.messages.append(record.getMessage())
        except Exception:  # a bad format string: logging's own report, never the job's failure
            self.handleError(record)


@dataclass
class _LayerState:
    """What the widget shows for one layer, kept while another layer is chosen."""

    result: Any = None
    colors: tuple[np.ndarray, np.ndarray] | None = None
    selection: np.ndarray | None = None
    classes: list = field(default_factory=list)
    picked: int | None = None


@dataclass
class _Job:
    """One background job: its name, cancel flag and what it warned."""

    what: str
    kept: str
    cancel: threading.Event = field(default_factory=threading.Event)
    warnings: list = field(default_factory=list)
    logged: list[str] = field(default_factory=list)


def _slider(value: int = 100, orientation: Any = Qt.Orientation.Horizontal) -> QSlider:
    s = QSlider(orientation)
    s.setRange(0, 100)
    s.setValue(value)
    s.setTracking(False)  # apply on release: napari re-slices the layer on a colormap change
    return s


def _swatch_style(rgb: Any) -> str:
    r, g, b = (int(round(255 * float(c))) for c in np.clip(np.asarray(rgb, float)[:3], 0, 1))
    return f"background-color: rgb({r},{g},{b}); min-width: 28px; border: 1px solid #444;"


def _matches_features(table: Any, features: Any) -> bool:
    """Whether ``features`` still is ``table`` in napari's convention (as the reader stored it).

    A table the reader kept in ``layer.metadata`` goes stale when the layer's features are
    replaced afterwards; the features win then.
    """
    if features is None or len(features) != len(table):
        return False
    from ...data.features import without_result_columns

    features = without_result_columns(features)  # a run's own columns are not the table's
    if [str(c) for c in features.columns] != ["index"] + list(table.columns):
        return False
    try:
        ids = np.asarray(features["index"])
        return ids.dtype.kind in "iu" and bool(np.array_equal(ids.astype(np.uint64), table.ids))
    except (TypeError, ValueError, OverflowError):
        return False


def _fit_peaks(tf: Any, n_peaks: int) -> Any:
    """An AutoTransferFunction with exactly ``n_peaks`` peaks: cut, or padded with new
    distinct colours at full opacity."""
    from ...transfer import categorical_palette

    k = min(tf.n_peaks, n_peaks)
    colors = np.vstack([tf.peak_colors[:k], categorical_palette(n_peaks)[k:]])
    alphas = np.concatenate([tf.peak_opacity[:k], np.ones(n_peaks - k)])
    return tf.replace(peak_colors=colors, peak_opacity=alphas)


def _layer_unit(layer: Any, ndim: int) -> str | None:
    """The short name of the unit of a layer's scale (``"nm"``), if it has one unit that is
    a length (napari's default ``pixel`` is not)."""
    units = getattr(layer, "units", None)
    if units is None:
        return None
    try:
        names = {format(u, "~") for u in list(units)[-ndim:]}
    except (TypeError, ValueError):
        return None
    if len(names) != 1:
        return None
    name = names.pop()
    return None if name in ("pixel", "px", "", "dimensionless") else name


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
    when a background job starts or ends; ``message(level, text)`` for every
    notification; ``segment_picked(id)`` when a segment is picked (clicked in the viewer or
    as a point of a plot; None when a click met no segment).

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
        from ...transfer import COLORMAPS

        # napari hands plugin widgets a public-only proxy of the viewer that re-wraps every
        # layer it returns; the widget needs the layers themselves (identity, colours) and
        # the custom renderer the real viewer, so use the object behind the proxy
        from .._private import unwrap_viewer

        self.viewer = unwrap_viewer(napari_viewer)
        self._layer: Any = None
        self._layer_choices: list = []
        self._image_choices: list = []
        self._own_tables: dict[int, tuple[Any, Any]] = {}
        self._layer_states: dict[int, tuple[Any, _LayerState]] = {}
        self._writing_features = False  # the features event of our own result columns
        self._table: Any = None
        self._table_source = ""
        self._result: Any = None
        self._result_layer: Any = None
        self._worker: Any = None
        self._job: _Job | None = None
        self._closed = False  # a job that ends after the widget closed applies nothing
        self._docked = False
        self._puzzle: Any = None
        self._pending_view: Any = None  # a PendingPuzzleVolume under preparation
        self._colors: tuple[np.ndarray, np.ndarray] | None = None
        self._pending_recompute = False
        self._cmap_1d_custom: Any = None
        self._range_1d: tuple[float, float] | None = None
        self._ranges_2d: list = [None, None]
        self.last_message: tuple[str, str] | None = None
        self._colormap_names = list(COLORMAPS)

        self.progress_changed.connect(self._on_progress)
        self._recompute_timer = QTimer(self)
        self._recompute_timer.setSingleShot(True)
        self._recompute_timer.setInterval(300)
        self._recompute_timer.timeout.connect(self._recompute)
        self._preview_timer = QTimer(self)
        self._preview_timer.setSingleShot(True)
        self._preview_timer.setInterval(150)
        self._preview_timer.timeout.connect(self.update_preparation)
        self._pending_preview = False
        self._drag_timer = QTimer(self)
        self._drag_timer.setSingleShot(True)
        self._drag_timer.setInterval(_DRAG_MS)
        self._drag_timer.timeout.connect(self._on_drag_timer)
        self._drag_pending: Callable | None = None

        # everything in a scroll area: the dock may be shorter than the widget
        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QScrollArea.Shape.NoFrame)
        content = QWidget()
        scroll.setWidget(content)
        root = QVBoxLayout(self)
        root.setContentsMargins(0, 0, 0, 0)
        root.addWidget(scroll)
        outer = QVBoxLayout(content)
        outer.addWidget(self._build_source())
        self.tabs = QTabWidget()
        self.tabs.addTab(self._build_auto_tab(), "Automatic")
        self.tabs.addTab(self._build_1d_tab(), "1D")
        self.tabs.addTab(self._build_2d_tab(), "2D")
        self.tabs.currentChanged.connect(self._on_tab_changed)
        outer.addWidget(self.tabs, 1)
        self.select_panel = SelectionPanel()
        self.select_panel.changed.connect(self._on_selection_changed)
        self.select_panel.classes_changed.connect(self._write_class_features)
        self.select_panel.export_requested.connect(self.export_class)
        self.select_panel.tool_changed.connect(self._set_tool)
        self.select_panel.points_changed.connect(self._on_points_changed)
        outer.addWidget(self.select_panel)
        self._picked: int | None = None
        self.selected_peak: int | None = None
        self._focus_token = 0
        self._shown_cache: tuple | None = None  # (ids, rgba, selection, dim) -> shown rgba
        for canvas in self._plots():
            canvas.selectable = True
            canvas.brushed.connect(lambda poly, mode, c=canvas: self._on_brushed(c, poly, mode))
            canvas.cleared.connect(self.clear_selection)
            if canvas is not self.density_plot:  # a click there selects a peak
                canvas.point_clicked.connect(lambda k, c=canvas: self._on_point_clicked(c, k))
        self.density_plot.clicked.connect(self._on_density_clicked)
        row = QHBoxLayout()
        self.save_tf_button = QPushButton("Save transfer function...")
        self.load_tf_button = QPushButton("Load transfer function...")
        self.save_tf_button.clicked.connect(lambda: self._ask_path(self.save_transfer_function, save=True))
        self.load_tf_button.clicked.connect(lambda: self._ask_path(self.load_transfer_function, save=False))
        row.addWidget(self.save_tf_button)
        row.addWidget(self.load_tf_button)
        outer.addLayout(row)
        row = QHBoxLayout()
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setValue(0)
        self.progress.setFormat("%p%")
        row.addWidget(self.progress, 1)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("stop the running job at its next stage; the previous state is kept")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        row.addWidget(self.cancel_button)
        # the progress bar, Cancel and the status line stay in view below the scrolled part
        jobs = QWidget()
        bottom = QVBoxLayout(jobs)
        bottom.setContentsMargins(9, 4, 9, 6)
        bottom.addLayout(row)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        bottom.addWidget(self.status)
        root.addWidget(jobs)

        layers = self.viewer.layers
        for emitter in (layers.events.inserted, layers.events.removed, layers.events.reordered):
            emitter.connect(self._refresh_layers)
        self.viewer.dims.events.ndisplay.connect(self._on_ndisplay)
        self.viewer.mouse_drag_callbacks.append(self._on_viewer_click)
        self._refresh_layers()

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
        self._closed = True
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
        self._drag_timer.stop()
        self._drop_puzzle()
        self._follow_features(self._layer, False)
        super().closeEvent(event)

    # ================================================================== building
    def _build_source(self) -> QWidget:
        box = QGroupBox("Source")
        form = QFormLayout(box)
        self.layer_combo = QComboBox()
        self.layer_combo.currentIndexChanged.connect(self._on_layer_choice)
        form.addRow("Labels layer", self.layer_combo)
        self.image_combo = QComboBox()
        form.addRow("Intensity image", self.image_combo)
        row = QHBoxLayout()
        self.measure_button = QPushButton("Measure attributes")
        self.measure_button.clicked.connect(self.measure)
        self.load_table_button = QPushButton("Load table...")
        self.load_table_button.clicked.connect(
            lambda: self._ask_path(self.load_table, save=False, filter="Tables (*.csv *.tsv *.parquet *.pq)")
        )
        row.addWidget(self.measure_button)
        row.addWidget(self.load_table_button)
        form.addRow(row)
        self.table_label = QLabel("no attribute table")
        self.table_label.setWordWrap(True)
        form.addRow(self.table_label)
        self.attribute_list = QListWidget()
        self.attribute_list.setMaximumHeight(110)
        self.attribute_list.itemChanged.connect(self._schedule_preview)
        form.addRow("Attributes", self.attribute_list)
        row = QHBoxLayout()
        all_button, none_button = QPushButton("All"), QPushButton("None")
        all_button.clicked.connect(lambda: self._check_all(True))
        none_button.clicked.connect(lambda: self._check_all(False))
        row.addWidget(all_button)
        row.addWidget(none_button)
        form.addRow(row)
        self.renderer_check = QCheckBox("custom 3D renderer")
        self.renderer_check.setToolTip(
            "In 3D, show the layer with the plugin's label-volume ray caster, prepared in the "
            "background (napari's Labels rendering meanwhile, and on failure)"
        )
        self.renderer_check.setChecked(True)  # on by default: it takes over once the viewer is 3D
        self.renderer_check.toggled.connect(self._on_renderer_toggled)
        form.addRow(self.renderer_check)
        return box

    def _build_auto_tab(self) -> QWidget:
        from ...data.prepare import SCALINGS, TRANSFORMS

        page = QWidget()
        lay = QVBoxLayout(page)
        self.auto_form = AutoParamsForm()
        f = self.auto_form
        # the Qt widgets of the magicgui form, under the names the rest of the widget uses
        self.method_combo = f.method.native
        self.perplexity_spin = f.perplexity.native
        self.neighbors_spin = f.n_neighbors.native
        self.grid_spin = f.grid_size.native
        self.bandwidth_combo = f.bandwidth.native
        self.bandwidth_value = f.bandwidth_value.native
        self.persistence_spin = f.persistence.native
        self.interpolation_combo = f.interpolation.native
        self.seed_spin = f.seed.native
        lay.addWidget(f.container.native)
        for w in (self.grid_spin, self.persistence_spin, self.bandwidth_value):
            w.valueChanged.connect(self._schedule_recompute)
        for w in (self.bandwidth_combo, self.interpolation_combo):
            w.currentIndexChanged.connect(self._schedule_recompute)
        for w in f.preparation_widgets:
            w.changed.connect(self._schedule_preview)
        self.prep_view = PreparationView(TRANSFORMS, SCALINGS)
        self.prep_view.transform_chosen.connect(self._on_transform_chosen)
        self.prep_view.scaling_chosen.connect(self._on_scaling_chosen)
        lay.addWidget(self.prep_view)
        self.run_button = QPushButton("Run")
        self.run_button.clicked.connect(self.run)
        lay.addWidget(self.run_button)

        plots = QHBoxLayout()
        self.density_plot = PlotCanvas(side=180)
        self.embedding_plot = PlotCanvas(side=180)
        plots.addWidget(self.density_plot)
        plots.addWidget(self.embedding_plot)
        lay.addLayout(plots)

        self.peak_area = QScrollArea()
        self.peak_area.setWidgetResizable(True)
        self.peak_area.setMinimumHeight(120)
        self._peak_box = QWidget()
        self._peak_grid = QGridLayout(self._peak_box)
        self.peak_area.setWidget(self._peak_box)
        lay.addWidget(self.peak_area)
        self.peak_color_buttons: list[QPushButton] = []
        self.peak_opacity_sliders: list[QSlider] = []

        row = QHBoxLayout()
        row.addWidget(QLabel("Valley colour"))
        self.valley_button = QPushButton("")
        self.valley_button.clicked.connect(self._pick_valley_color)
        row.addWidget(self.valley_button)
        row.addStretch(1)
        lay.addLayout(row)

        self.sigma_editor = CurveEditor(((0.0, 0.0), (1.0, 1.0)), title="alpha(sigma): valley 0 .. peak 1")
        self.sigma_editor.setToolTip(_CURVE_TIP)
        self._follow_curve(self.sigma_editor, self._on_sigma_opacity)
        lay.addWidget(self.sigma_editor)

        row = QHBoxLayout()
        self.save_result_button = QPushButton("Save result...")
        self.load_result_button = QPushButton("Load result...")
        self.save_result_button.clicked.connect(lambda: self._ask_path(self.save_result, save=True))
        self.load_result_button.clicked.connect(lambda: self._ask_path(self.load_result, save=False))
        row.addWidget(self.save_result_button)
        row.addWidget(self.load_result_button)
        lay.addLayout(row)
        self._update_auto_controls()
        return page

    def _colormap_combo(self, default: str) -> QComboBox:
        c = QComboBox()
        c.addItems(self._colormap_names)
        if default in self._colormap_names:
            c.setCurrentText(default)
        return c

    def _curve(self, title: str, callback: Callable) -> CurveEditor:
        editor = CurveEditor(title=title)
        editor.setToolTip(_CURVE_TIP)
        self._follow_curve(editor, callback)
        return editor

    def _follow_curve(self, editor: CurveEditor, callback: Callable) -> None:
        """Recolour as a curve is edited: at most every :data:`_DRAG_MS` during a drag (the
        first move at once, the latest one when the interval ends), at once when the edit
        is finished (release, add, delete, a script setting ``value``)."""
        editor.changed.connect(lambda _points: self._throttled(callback))
        editor.edit_finished.connect(lambda _points: self._finish_drag(callback))

    def _throttled(self, callback: Callable) -> None:
        if self._drag_timer.isActive():
            self._drag_pending = callback
            return
        callback()
        self._drag_timer.start()

    def _on_drag_timer(self) -> None:
        callback, self._drag_pending = self._drag_pending, None
        if callback is not None:
            callback()
            self._drag_timer.start()

    def _finish_drag(self, callback: Callable) -> None:
        self._drag_timer.stop()
        self._drag_pending = None
        callback()

    def _build_1d_tab(self) -> QWidget:
        page = QWidget()
        lay = QVBoxLayout(page)
        form = QFormLayout()
        self.attr1d_combo = QComboBox()
        self.attr1d_combo.currentIndexChanged.connect(self._on_attr1d_changed)
        form.addRow("Attribute", self.attr1d_combo)
        self.cmap1d_combo = self._colormap_combo("viridis")
        self.cmap1d_combo.currentIndexChanged.connect(self._on_1d_edit)
        form.addRow("Colormap", self.cmap1d_combo)
        lay.addLayout(form)
        self.opacity1d = self._curve("opacity over the attribute's range", self._on_1d_edit)
        lay.addWidget(self.opacity1d)
        self.plot_1d = PlotCanvas(side=200)
        self.plot_1d.setMaximumHeight(_PLOT_MAX_HEIGHT)  # not stretched thin in a tall dock
        lay.addWidget(self.plot_1d, 1)
        lay.addStretch(0)
        return page

    def _build_2d_tab(self) -> QWidget:
        page = QWidget()
        lay = QVBoxLayout(page)
        form = QFormLayout()
        self.attr2d_combos = [QComboBox(), QComboBox()]
        self.cmap2d_combos = [self._colormap_combo("blue"), self._colormap_combo("red")]
        self.opacity2d: list[CurveEditor] = []
        for axis, name in enumerate(("x", "y")):
            self.attr2d_combos[axis].currentIndexChanged.connect(lambda _i, a=axis: self._on_attr2d_changed(a))
            self.cmap2d_combos[axis].currentIndexChanged.connect(self._on_2d_edit)
            form.addRow(f"Attribute {name}", self.attr2d_combos[axis])
            form.addRow(f"Colormap {name}", self.cmap2d_combos[axis])
            editor = self._curve(f"opacity over {name}'s range", self._on_2d_edit)
            self.opacity2d.append(editor)
            form.addRow(editor)
        self.mix_slider = _slider(50)
        self.mix_slider.valueChanged.connect(self._on_2d_edit)
        form.addRow("Mix (x .. y)", self.mix_slider)
        lay.addLayout(form)
        self.axes_button = QPushButton("Automatic on these axes")
        self.axes_button.setToolTip(
            "the automatic transfer function with x and y as the density's axes (method 'axes'), "
            "with the Automatic tab's other parameters; shown in the Automatic tab"
        )
        self.axes_button.clicked.connect(self.run_on_axes)
        lay.addWidget(self.axes_button)
        self.plot_2d = PlotCanvas(side=200)
        self.plot_2d.setMaximumHeight(_PLOT_MAX_HEIGHT)  # not stretched thin in a tall dock
        lay.addWidget(self.plot_2d, 1)
        lay.addStretch(0)
        return page

    # ================================================================== messages
    def _notify(self, level: str, text: str) -> None:
        """Show ``text`` in the status line and as a napari notification."""
        self.last_message = (level, text)
        colour = {"error": "#ff6b6b", "warning": "#f0c674"}.get(level, "")
        self.status.setStyleSheet(f"color: {colour};" if colour else "")
        self.status.setText(text)
        self.message.emit(level, text)
        (show_error if level == "error" else show_warning if level == "warning" else show_info)(text)

    def _status(self, text: str) -> None:
        self.status.setStyleSheet("")
        self.status.setText(text)

    def _guard(self, what: str, fn: Callable, *args: Any) -> Any:
        """Call ``fn``; a ValueError/OSError/TypeError becomes an error notification."""
        try:
            return fn(*args)
        except (ValueError, TypeError, OSError, KeyError) as exc:
            logger.debug("%s failed", what, exc_info=True)
            self._notify("error", f"{what}: {exc}")
            return None

    def _with_table_warnings(self, fn: Callable, *args: Any, **kw: Any) -> Any:
        """Run ``fn``; SegmentTableWarnings it emits become warning notifications."""
        from ...data.table import SegmentTableWarning

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SegmentTableWarning)
            out = fn(*args, **kw)
        self._show_warnings(caught)
        return out

    def _show_warnings(self, caught: list, logged: Sequence[str] = ()) -> None:
        """UserWarnings and logged warning messages become warning notifications (each
        text once); other warnings are re-issued."""
        shown: set[str] = set()

        def once(text: str) -> None:
            if text not in shown:
                shown.add(text)
                self._notify("warning", text)

        for w in caught:
            if issubclass(w.category, UserWarning):
                once(str(w.message))
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        for text in logged:
            once(text)

    # ================================================================== layers
    def _is_own_layer(self, layer: Any) -> bool:
        if self._puzzle is not None and layer is getattr(self._puzzle, "layer", None):
            return True
        return type(layer).__name__ == "PuzzleLabels"

    def _refresh_layers(self, event: Any = None) -> None:
        self._forget_removed_layers()
        try:
            self._refresh_layer_choices()
        except RuntimeError:  # the Qt side of this widget is already deleted
            logger.debug("layer list changed after the widget was deleted", exc_info=True)

    def _refresh_layer_choices(self) -> None:
        from napari.layers import Image, Labels

        labels = [ly for ly in self.viewer.layers if isinstance(ly, Labels) and not self._is_own_layer(ly)]
        images = [ly for ly in self.viewer.layers if isinstance(ly, Image)]
        if [id(x) for x in labels] != [id(x) for x in self._layer_choices]:
            current = self._layer
            self._layer_choices = labels
            self.layer_combo.blockSignals(True)
            self.layer_combo.clear()
            self.layer_combo.addItems([ly.name for ly in labels])
            keep = next((i for i, ly in enumerate(labels) if ly is current), None)
            if keep is None and labels:
                active = self.viewer.layers.selection.active
                keep = next((i for i, ly in enumerate(labels) if ly is active), len(labels) - 1)
            self.layer_combo.setCurrentIndex(-1 if keep is None else keep)
            self.layer_combo.blockSignals(False)
            self._set_layer(None if keep is None else labels[keep])
        current_image = self.image_layer
        self._image_choices = images
        self.image_combo.blockSignals(True)
        self.image_combo.clear()
        self.image_combo.addItems(["(none)"] + [ly.name for ly in images])
        idx = next((i + 1 for i, ly in enumerate(images) if ly is current_image), 0)
        self.image_combo.setCurrentIndex(idx)
        self.image_combo.blockSignals(False)
        alive = {id(ly) for ly in labels}
        self._own_tables = {k: v for k, v in self._own_tables.items() if k in alive}

    @property
    def layer(self) -> Any:
        """The Labels layer being coloured (or None)."""
        return self._layer

    @property
    def image_layer(self) -> Any:
        i = self.image_combo.currentIndex() - 1 if hasattr(self, "image_combo") else -1
        return self._image_choices[i] if 0 <= i < len(self._image_choices) else None

    @property
    def table(self) -> Any:
        """The :class:`~napari_volume_puzzle.data.table.SegmentTable` in use (or None)."""
        return self._table

    @property
    def result(self) -> Any:
        """The current :class:`~napari_volume_puzzle.auto.pipeline.AutoResult` (or None)."""
        return self._result

    def _on_layer_choice(self, index: int) -> None:
        self._set_layer(self._layer_choices[index] if 0 <= index < len(self._layer_choices) else None)

    def select_layer(self, layer: Any) -> None:
        """Make ``layer`` (a Labels layer of the viewer) the one being coloured."""
        for i, ly in enumerate(self._layer_choices):
            if ly is layer:
                self.layer_combo.setCurrentIndex(i)
                return
        raise ValueError(f"layer {getattr(layer, 'name', layer)!r} is not a Labels layer of the viewer")

    def _set_layer(self, layer: Any) -> None:
        if layer is self._layer:
            return
        self._drop_puzzle()
        self._keep_layer_state()
        self._follow_features(self._layer, False)
        self._layer = layer
        self._follow_features(layer, True)
        kept = self._layer_states.pop(id(layer), None)
        state = kept[1] if kept is not None and kept[0] is layer else _LayerState()
        self._colors = state.colors
        self._picked = state.picked
        self._result, self._result_layer = (state.result, layer) if state.result is not None else (None, None)
        self.select_panel.restore(state.selection, state.classes)
        self._load_layer_table()
        self._rebuild_peak_editor()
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
        layers = list(self.viewer.layers)
        layer = self._layer
        if layer is None or not any(layer is other for other in layers):
            return
        self._layer_states[id(layer)] = (
            layer,
            _LayerState(
                result=self._result if self._result_layer is layer else None,
                colors=self._colors,
                selection=self.select_panel.selection,
                classes=self.select_panel.classes,
                picked=self._picked,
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
            self._own_tables.pop(id(layer), None)
        QTimer.singleShot(0, lambda: self._reload_table_of(layer))

    def _reload_table_of(self, layer: Any) -> None:
        try:
            if layer is self._layer and layer is not None:
                self._load_layer_table()
                self._status(f"attribute table of {layer.name!r} changed")
        except RuntimeError:  # widget deleted meanwhile
            pass

    def _load_layer_table(self) -> None:
        layer = self._layer
        table, source = None, ""
        if layer is not None:
            own = self._own_tables.get(id(layer))
            if own is not None and own[0] is layer:
                table, source = own[1], "measured / loaded here"
            else:
                found = self._guard(f"Attribute table of {layer.name!r}", self._table_from_layer, layer)
                table, source = found if found is not None else (None, "")
        self._set_table(table, source)

    def _table_from_layer(self, layer: Any) -> tuple[Any, str]:
        from ...data.table import SegmentTable

        meta = getattr(layer, "metadata", {}) or {}
        stored = meta.get(METADATA_KEY)
        features = getattr(layer, "features", None)
        if isinstance(stored, SegmentTable) and _matches_features(stored, features):
            return stored, "layer metadata (table reader)"
        if features is not None:
            from ...data.features import without_result_columns

            features = without_result_columns(features)  # a run's results are no attributes
        if features is None or len(features) == 0 or len(features.columns) <= ("index" in features.columns):
            return None, ""
        # napari's features need no id column (row i describes label i): not worth a warning
        table = self._with_table_warnings(SegmentTable.from_dataframe, features, row_ids_ok=True)
        return table, "layer features"

    def _set_table(self, table: Any, source: str) -> None:
        self._table = table
        self._table_source = source
        self.attribute_list.clear()
        names_numeric = [] if table is None else list(table.numeric_columns)
        names_cat = [] if table is None else list(table.categorical_columns)
        for name, kind in [(n, "") for n in names_numeric] + [(n, " (categorical)") for n in names_cat]:
            item = QListWidgetItem(name + kind)
            item.setData(Qt.ItemDataRole.UserRole, name)
            item.setFlags(item.flags() | Qt.ItemFlag.ItemIsUserCheckable)
            item.setCheckState(Qt.CheckState.Checked)
            self.attribute_list.addItem(item)
        if table is None:
            self.table_label.setText(
                "no attribute table: measure the segments or load a table"
                if self._layer is not None
                else "no Labels layer"
            )
        else:
            self.table_label.setText(
                f"{len(table)} segments, {len(names_numeric)} numeric and "
                f"{len(names_cat)} categorical attributes ({source})"
            )
        for combo, default in ((self.attr1d_combo, 0), (self.attr2d_combos[0], 0), (self.attr2d_combos[1], 1)):
            combo.blockSignals(True)
            combo.clear()
            combo.addItems(names_numeric)
            if names_numeric:
                combo.setCurrentIndex(min(default, len(names_numeric) - 1))
            combo.blockSignals(False)
        self._range_1d = None
        self._ranges_2d = [None, None]
        self.select_panel.set_attributes(names_numeric)
        self._update_1d_plot()
        self._update_2d_plot()
        self.update_preparation()

    def _attribute_items(self) -> list[Any]:
        items = (self.attribute_list.item(i) for i in range(self.attribute_list.count()))
        return [item for item in items if item is not None]

    def selected_attributes(self) -> list[str]:
        """Names of the checked attributes, in table order."""
        return [
            item.data(Qt.ItemDataRole.UserRole)
            for item in self._attribute_items()
            if item.checkState() == Qt.CheckState.Checked
        ]

    def set_attributes(self, names: list[str]) -> None:
        """Check exactly the attributes in ``names``."""
        wanted = set(names)
        for item in self._attribute_items():
            on = item.data(Qt.ItemDataRole.UserRole) in wanted
            item.setCheckState(Qt.CheckState.Checked if on else Qt.CheckState.Unchecked)

    def _check_all(self, on: bool) -> None:
        for item in self._attribute_items():
            item.setCheckState(Qt.CheckState.Checked if on else Qt.CheckState.Unchecked)

    # ================================================================== tables
    def load_table(self, path: str) -> None:
        """Read a CSV / Parquet table, align it to the layer's segments and use it."""
        if self._layer is None:
            self._notify("error", "Load table: no Labels layer selected")
            return
        from ...data.table import read_table

        layer = self._layer
        data = layer.data[0] if getattr(layer, "multiscale", False) else layer.data
        table = self._guard("Load table", self._with_table_warnings, read_table, path, np.asarray(data))
        if table is None:
            return
        self._own_tables[id(layer)] = (layer, table)
        self._set_table(table, "measured / loaded here")
        self._status(f"table loaded: {len(table)} segments")

    def measure(self) -> None:
        """Measure the segments of the layer (optionally with the intensity image) in a worker."""
        if self._busy_refuse():
            return
        layer = self._layer
        if layer is None:
            self._notify("error", "Measure attributes: no Labels layer selected")
            return
        data = layer.data[0] if getattr(layer, "multiscale", False) else layer.data
        if data.ndim not in (2, 3):
            self._notify("error", f"Measure attributes: the Labels layer must be 2D or 3D, it is {data.ndim}D")
            return
        image = None
        img_layer = self.image_layer
        if img_layer is not None:
            image = img_layer.data[0] if getattr(img_layer, "multiscale", False) else img_layer.data
            if tuple(image.shape) != tuple(data.shape):
                self._notify(
                    "error",
                    f"Measure attributes: intensity image {img_layer.name!r} has shape "
                    f"{image.shape}, the labels {data.shape}",
                )
                return
        spacing = tuple(float(s) for s in layer.scale[-data.ndim :])
        unit = _layer_unit(layer, data.ndim)

        def job(progress: Callable[[str, float], None]) -> Any:
            from ...data.measure import measure_segments

            progress("measure", 0.1)
            # a lazy (e.g. dask) array is read here, in the worker, not in the GUI thread
            return measure_segments(
                np.asarray(data), image=None if image is None else np.asarray(image), spacing=spacing, unit=unit
            )

        def done(df: Any) -> None:
            from ...data.table import SegmentTable

            if self._layer is not layer:
                return
            table = self._guard("Measure attributes", self._with_table_warnings, SegmentTable.from_dataframe, df)
            if table is None:
                return
            self._own_tables[id(layer)] = (layer, table)
            self._set_table(table, "measured / loaded here")
            self._status(f"measured {len(table)} segments")
            self.progress.setValue(100)

        self._start(job, done, "Measure attributes", kept="the attribute table is unchanged")

    # ================================================================== workers
    def _busy_refuse(self) -> bool:
        if self._worker is not None:
            self._status("busy: a computation is running; wait for it to finish")
            return True
        return False

    @property
    def busy(self) -> bool:
        """True while a background job runs."""
        return self._worker is not None

    def _start(
        self,
        job: Callable[[Callable[[str, float], None]], Any],
        done: Callable[[Any], None],
        what: str,
        kept: str = "the previous result and colours are kept",
    ) -> None:
        """Run ``job(progress)`` in a worker thread, then ``done(value)`` in the GUI thread.

        ``progress(stage, fraction)`` moves the progress bar; after :meth:`cancel` it raises
        :class:`_Cancelled`, so the job stops at its next stage boundary, and a value that
        still arrives is dropped. ``kept`` says what a cancel leaves as it was.
        """
        from napari.qt.threading import thread_worker

        state = _Job(what, kept)

        def progress(stage: str, fraction: float) -> None:
            if state.cancel.is_set():
                raise _Cancelled(what)
            self.progress_changed.emit(str(stage), float(fraction))

        def recorded() -> Any:
            # warnings of the numerics, and what they log at WARNING or above from this
            # thread, come back to the GUI thread
            handler = _ThreadRecords(threading.get_ident())
            package = logging.getLogger(_PACKAGE_LOGGER)
            package.addHandler(handler)
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    try:
                        return job(progress)
                    finally:
                        state.warnings = list(caught)
            finally:
                package.removeHandler(handler)
                state.logged = list(handler.messages)

        def returned(value: Any) -> None:
            # the job is over once its value is handled (the ``finally``): a Run clicked
            # right after it, before the thread's ``finished`` arrives, is not refused as busy
            try:
                if self._closed:  # the user closed the widget meanwhile: leave their layer alone
                    logger.info("%s finished after the widget was closed; its result is dropped", what)
                    return
                if state.cancel.is_set():  # finished before a stage boundary noticed the cancel
                    self._on_cancelled(state)
                    return
                self._show_warnings(state.warnings, state.logged)
                try:
                    done(value)
                except Exception as exc:  # showing the value failed: a notification, never a traceback
                    logger.debug("%s: showing the result failed", what, exc_info=True)
                    self._notify("error", f"{what}: {exc}")
            finally:
                self._on_worker_finished(worker)

        def errored(exc: BaseException) -> None:
            try:
                if state.cancel.is_set() or isinstance(exc, _Cancelled):
                    logger.debug("%s stopped after cancel", what, exc_info=exc)
                    if not self._closed:
                        self._on_cancelled(state)
                    return
                if not self._closed:
                    self._show_warnings(state.warnings, state.logged)
                self._on_worker_error(what, exc)
            finally:
                self._on_worker_finished(worker)

        worker = thread_worker(recorded, ignore_errors=True, start_thread=False)()
        worker.returned.connect(returned)
        worker.errored.connect(errored)
        worker.finished.connect(lambda: self._on_worker_finished(worker))
        if self._preview_timer.isActive():  # previewed when the job ends (unless its result shows one)
            self._preview_timer.stop()
            self._pending_preview = True
        self._worker = worker
        self._job = state
        self._set_busy(True)
        self.progress.setValue(0)
        self.progress.setFormat("%p%")
        self._status(f"{what}...")
        worker.start()

    def cancel(self) -> None:
        """Stop the running job at its next stage boundary; the previous result, table and
        colours stay as they are (nothing to do when no job runs)."""
        job = self._job
        if self._worker is None or job is None or job.cancel.is_set():
            return
        job.cancel.set()
        self._pending_recompute = False
        self._recompute_timer.stop()
        self.cancel_button.setEnabled(False)
        self.cancel_button.setText("Cancelling...")
        self._status(f"cancelling {job.what}: it stops at the end of the current stage")

    def _on_cancelled(self, job: _Job) -> None:
        self._pending_recompute = False
        self.progress.setValue(0)
        self.progress.setFormat("cancelled")
        self._notify("info", f"{job.what} cancelled: {job.kept}")

    def _on_worker_error(self, what: str, exc: BaseException) -> None:
        logger.debug("%s failed", what, exc_info=exc)
        if self._closed:  # no status line any more (its Qt side may be gone): napari's only
            show_error(f"{what}: {exc}")
            return
        self._notify("error", f"{what}: {exc}")

    def _on_worker_finished(self, worker: Any) -> None:
        if self._worker is worker:
            self._worker = None
            self._job = None
            if self._closed:
                return
            self._set_busy(False)
            if self._pending_recompute:
                self._pending_recompute = False
                self._recompute()
            if self._pending_preview and self._worker is None:
                self._schedule_preview()

    def _set_busy(self, busy: bool) -> None:
        self.run_button.setEnabled(not busy)
        self.run_button.setText("Running..." if busy else "Run")
        self.measure_button.setEnabled(not busy)
        self.axes_button.setEnabled(not busy)
        self.cancel_button.setEnabled(busy)
        self.cancel_button.setText("Cancel")
        self.busy_changed.emit(busy)

    def _on_progress(self, stage: str, fraction: float) -> None:
        self.progress.setValue(int(round(100 * float(fraction))))
        self.progress.setFormat(f"{stage} %p%")

    # ================================================================== automatic
    def auto_parameters(self) -> Any:
        """The automatic tab's parameters, an :class:`~napari_volume_puzzle.auto.params.AutoParams`."""
        return self.auto_form.params()

    def _for_table(self, p: Any, table: Any) -> Any:
        """``p`` without per-attribute overrides of columns the table does not have (left
        from another layer's table or a loaded result)."""
        cols = set(table.columns)
        return p.replace(
            transforms={k: x for k, x in p.transforms.items() if k in cols},
            scalings={k: x for k, x in p.scalings.items() if k in cols},
        )

    def _can_run(self, what: str) -> bool:
        if self._busy_refuse():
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
        ax, ay = (c.currentText() for c in self.attr2d_combos)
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
        params = self._for_table(params, table)

        def job(progress: Callable[[str, float], None]) -> Any:
            from ...auto.pipeline import auto_transfer_function

            return auto_transfer_function(table, attributes, params=params, progress=progress)

        self._start(job, lambda r: self._on_result(r, layer), what)

    # ------------------------------------------------------------- preparation
    def _schedule_preview(self, *args: Any) -> None:
        self._preview_timer.start()

    def _on_transform_chosen(self, name: str, kind: str) -> None:
        self.auto_form.set_transform(name, kind)
        self._schedule_preview()

    def _on_scaling_chosen(self, name: str, label: str) -> None:
        self.auto_form.set_scaling(name, None if label == "none" else label)
        self._schedule_preview()

    def _transform_choices(self, names: Sequence[str]) -> dict[str, str]:
        return {n: self.auto_form.transform_choice(n) for n in names}

    def _scaling_choices(self, names: Sequence[str]) -> dict[str, str | None]:
        return {n: self.auto_form.scaling_choice(n) for n in names}

    def update_preparation(self) -> None:
        """Show what the attribute preparation decides for the selected attributes with the
        form's settings: computed here when the table is small enough (cheap), else
        only the transform choices, the decisions coming with the run's result.

        Deferred while a job runs (both would capture warnings of the same process).
        """
        self._preview_timer.stop()
        if self._worker is not None:
            self._pending_preview = True
            return
        self._pending_preview = False
        view, table = self.prep_view, self._table
        names = self.selected_attributes()
        if table is None:
            view.clear_rows("Preparation", "no attribute table")
            return
        if not names:
            view.clear_rows("Preparation", "no attributes selected")
            return
        numeric = set(table.numeric_columns)
        choices = self._transform_choices([n for n in names if n in numeric])
        scales = self._scaling_choices([n for n in names if n in numeric])
        if not _preview_allowed(len(table), len(names)):
            view.show_rows(
                rows_pending(names, choices, numeric, "decided when the run starts", scales),
                "Preparation",
                f"no preview for {len(table)} segments x {len(names)} attributes: the decisions show after Run",
            )
            return
        from ...auto.pipeline import prepare_for_run

        p = self._for_table(self.auto_parameters(), table)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the run shows them
                _, prep = prepare_for_run(table, names, p)
        except Exception as exc:  # a preview never breaks the widget; the run reports its errors
            logger.debug("preparation preview failed", exc_info=True)
            view.show_rows(
                rows_pending(names, choices, numeric, str(exc), scales), "Preparation (preview)", str(exc), warn=True
            )
            return
        view.show_rows(rows_from_preparation(prep, choices, numeric, scales), "Preparation (preview)")

    def _show_result_preparation(self, result: Any) -> None:
        self._preview_timer.stop()
        self._pending_preview = False
        prep = result.preparation
        title = "Preparation of the result"
        if result.params.method == AXES:
            title += f" (axes {' and '.join(result.attributes)})"
        if prep is None:
            self.prep_view.clear_rows(title, "not recorded (a result saved before the preparation stage)")
            return
        if self._table is not None:
            numeric = set(self._table.numeric_columns)
        else:
            numeric = {d.name for d in prep.decisions if d.scaling not in ("onehot", "ordinal")}
        names = [d.name for d in prep.decisions if d.name in numeric]
        choices, scales = self._transform_choices(names), self._scaling_choices(names)
        self.prep_view.show_rows(rows_from_preparation(prep, choices, numeric, scales), title)

    def _schedule_recompute(self, *args: Any) -> None:
        if self._result is not None:
            self._recompute_timer.start()

    def _recompute(self) -> None:
        result = self._result
        if result is None:
            return
        if self._worker is not None:
            self._pending_recompute = True
            return
        p = self.auto_parameters()
        changes = {
            k: getattr(p, k)
            for k in ("bandwidth", "grid_size", "persistence", "interpolation")
            if getattr(p, k) != getattr(result.params, k)
        }
        if not changes:
            return
        layer = self._result_layer

        def job(progress: Callable[[str, float], None]) -> Any:
            return result.recompute(progress=progress, **changes)

        self._start(job, lambda r: self._on_result(self._keep_edits(r, result.transfer), layer), "Recompute")

    def _keep_edits(self, new: Any, started_with: Any) -> Any:
        """``new`` recoloured with colour edits made while it was recomputed."""
        current = None if self._result is None else self._result.transfer
        if current is None or current == started_with:
            return new
        try:
            return new.recolor(transfer=_fit_peaks(current, new.n_peaks))
        except ValueError:
            return new

    def _on_result(self, result: Any, layer: Any) -> None:
        if layer is not self._layer:
            self._status("result discarded: the Labels layer changed while it was computed")
            return
        self._result = result
        self._result_layer = layer
        self._rebuild_peak_editor()
        self._update_auto_controls()
        self._update_auto_plots()
        self._show_result_preparation(result)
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

    def _rebuild_peak_editor(self) -> None:
        while self._peak_grid.count():
            item = self._peak_grid.takeAt(0)
            w = None if item is None else item.widget()
            if w is not None:
                w.deleteLater()
        self.peak_color_buttons, self.peak_opacity_sliders = [], []
        r = self._result
        if r is None:
            return
        counts = np.bincount(r.peak[r.peak >= 0], minlength=r.n_peaks)
        tf = r.transfer
        for k in range(r.n_peaks):
            self._peak_grid.addWidget(QLabel(f"peak {k}  ({int(counts[k])} segments)"), k, 0)
            b = QPushButton("")
            b.setStyleSheet(_swatch_style(tf.peak_colors[k]))
            b.setToolTip(f"colour of peak {k}")
            b.clicked.connect(lambda _c=False, kk=k: self._pick_peak_color(kk))
            self._peak_grid.addWidget(b, k, 1)
            s = _slider(int(round(100 * tf.peak_opacity[k])))
            s.setToolTip(f"opacity of peak {k}")
            s.valueChanged.connect(lambda v, kk=k: self.set_peak_opacity(kk, v / 100.0))
            self._peak_grid.addWidget(s, k, 2)
            self.peak_color_buttons.append(b)
            self.peak_opacity_sliders.append(s)
        if not self.peak_color_buttons:
            return
        # up to _PEAK_ROWS_SHOWN rows without scrolling
        row = max(b.sizeHint().height() for b in self.peak_color_buttons) + self._peak_grid.spacing()
        margins = self._peak_grid.contentsMargins()
        shown = min(r.n_peaks, _PEAK_ROWS_SHOWN)
        self.peak_area.setMinimumHeight(shown * row + margins.top() + margins.bottom() + 4)

    def _update_auto_controls(self) -> None:
        r = self._result
        tf = None if r is None else r.transfer
        for w in (self.valley_button, self.save_result_button, self.sigma_editor):
            w.setEnabled(tf is not None)
        if tf is None:
            self._rebuild_peak_editor()
            self.density_plot.clear()
            self.embedding_plot.clear()
            self.valley_button.setStyleSheet("")
            return
        self.valley_button.setStyleSheet(_swatch_style(tf.valley_color))
        self.sigma_editor.set_points(_on_unit_range(tf.sigma_opacity.points))
        sigma = r.sigma[np.isfinite(r.sigma)]
        self.sigma_editor.set_histogram(np.histogram(sigma, bins=_HIST_BINS, range=(0, 1))[0] if sigma.size else None)
        ramp = np.linspace(0, 1, _RAMP_SAMPLES)[:, None]
        self.sigma_editor.set_colormap(np.repeat(ramp * 0.9 + (1 - ramp) * 0.25, 3, axis=1))  # grey: valley .. peak
        for k, (b, s) in enumerate(zip(self.peak_color_buttons, self.peak_opacity_sliders)):
            b.setStyleSheet(_swatch_style(tf.peak_colors[k]))
            s.blockSignals(True)
            s.setValue(int(round(100 * tf.peak_opacity[k])))
            s.blockSignals(False)

    def _update_auto_plots(self) -> None:
        r = self._result
        if r is None:
            return
        d = r.density
        x0, x1, y0, y1 = d.extent
        g0, g1 = d.values.shape
        tf = r.transfer
        maxima = np.asarray(r.complex.maxima).reshape(-1, 2)
        minima = np.asarray(r.complex.minima).reshape(-1, 2)
        markers = [
            Marker(i / max(g0 - 1, 1), j / max(g1 - 1, 1), tuple(tf.peak_colors[k]), "^", str(k))
            for k, (i, j) in enumerate(maxima.tolist())
        ]
        markers += [Marker(i / max(g0 - 1, 1), j / max(g1 - 1, 1), (0.8, 0.8, 0.8), "x") for i, j in minima.tolist()]
        saddles = np.asarray(r.complex.saddles).reshape(-1, 2)
        markers += [Marker(i / max(g0 - 1, 1), j / max(g1 - 1, 1), (0.95, 0.85, 0.3), "+") for i, j in saddles.tolist()]
        xlabel, ylabel = r.axes
        image = partition_image(d.values, r.complex.ascending, tf.peak_colors)  # the paper's figure 3
        self.density_plot.set_content(image, markers, title="density", xlabel=xlabel, ylabel=ylabel)
        u = to_unit(r.embedding[:, 0], x0, x1)
        v = to_unit(r.embedding[:, 1], y0, y1)
        self.embedding_plot.set_content(
            None,
            [m for m in markers if m.shape == "^"] + self._picked_markers(r.segment_ids, u, v),
            title="embedding",
            xlabel=xlabel,
            ylabel=ylabel,
            scatter=self._scatter(r.segment_ids, u, v, r.rgba),
        )
        ids = r.segment_ids

        def tip(k: int) -> str:
            return self.segment_text(int(ids[k]))

        for canvas in (self.density_plot, self.embedding_plot):
            canvas.set_points(u, v, tip)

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

    def _on_sigma_opacity(self, points: Any = None) -> None:
        self.set_sigma_opacity(self.sigma_editor.points)

    def _pick_color(self, rgb: Any, title: str) -> Any:
        r, g, b = (int(round(255 * c)) for c in np.clip(np.asarray(rgb, float), 0, 1))
        c = QColorDialog.getColor(QColor(r, g, b), self, title)
        return (c.redF(), c.greenF(), c.blueF()) if c.isValid() else None

    def _pick_peak_color(self, peak: int) -> None:
        if self._result is None:
            return
        rgb = self._pick_color(self._result.transfer.peak_colors[peak], f"Colour of peak {peak}")
        if rgb is not None:
            self.set_peak_color(peak, rgb)

    def _pick_valley_color(self) -> None:
        if self._result is None:
            return
        rgb = self._pick_color(self._result.transfer.valley_color, "Valley colour")
        if rgb is not None:
            self.set_valley_color(rgb)

    # ------------------------------------------------------------- save / load
    def _ask_path(self, action: Callable[[str], None], *, save: bool, filter: str = "JSON (*.json)") -> None:
        if save:
            path, _ = QFileDialog.getSaveFileName(self, "Save", "", filter)
        else:
            path, _ = QFileDialog.getOpenFileName(self, "Open", "", filter)
        if path:
            action(path)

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
        if self._busy_refuse():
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
            for combo, name in zip(self.attr2d_combos, attributes):
                combo.blockSignals(True)
                combo.setCurrentText(name)
                combo.blockSignals(False)
            self._ranges_2d = [None, None]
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
                tf = _fit_peaks(tf, self._result.n_peaks)
            self.tabs.setCurrentIndex(0)
            self._recolor(transfer=tf)
        elif isinstance(tf, TransferFunction1D):
            self._set_1d_controls(tf)
        else:
            self._set_2d_controls(tf)
        self._status(f"transfer function loaded from {path}")

    # ================================================================== 1D / 2D
    def _numeric(self) -> list[str]:
        return [] if self._table is None else list(self._table.numeric_columns)

    def _colormap_of(self, combo: QComboBox, custom: Any = None) -> Any:
        if (
            custom is not None
            and combo.currentIndex() == combo.count() - 1
            and combo.currentText().startswith("custom")
        ):
            return custom
        return combo.currentText()

    def transfer_1d(self) -> Any:
        """The 1D tab's :class:`~napari_volume_puzzle.transfer.TransferFunction1D` (None without attributes)."""
        from ...transfer import TransferFunction1D

        attr = self.attr1d_combo.currentText()
        if not attr:
            return None
        return TransferFunction1D(
            attr,
            self._colormap_of(self.cmap1d_combo, self._cmap_1d_custom),
            self.opacity1d.points,
            self._range_1d,
        )

    def transfer_2d(self) -> Any:
        """The 2D tab's :class:`~napari_volume_puzzle.transfer.TransferFunction2D` (None without attributes)."""
        from ...transfer import TransferFunction2D

        ax, ay = (c.currentText() for c in self.attr2d_combos)
        if not ax or not ay:
            return None
        return TransferFunction2D(
            (ax, ay),
            tuple(c.currentText() for c in self.cmap2d_combos),
            tuple(e.points for e in self.opacity2d),
            tuple(self._ranges_2d),
            self.mix_slider.value() / 100.0,
        )

    def _on_attr1d_changed(self, *args: Any) -> None:
        self._range_1d = None
        self._on_1d_edit()

    def _on_attr2d_changed(self, axis: int) -> None:
        self._ranges_2d[axis] = None
        self._on_2d_edit()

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
        rgba = self._guard("Transfer function", tf.evaluate, self._table)
        if rgba is not None:
            self._apply_colors(self._table.ids, rgba)

    def _update_1d_plot(self) -> None:
        if not hasattr(self, "plot_1d"):
            return
        tf = self._guard("1D transfer function", self.transfer_1d) if self._table is not None else None
        if tf is None:
            self.plot_1d.clear()
            return
        values = self._table.column(tf.attribute)
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            self.plot_1d.set_content(None, title=f"{tf.attribute}: no values")
            return
        from ...transfer import finite_range

        lo, hi = finite_range(values) if tf.range is None else tf.range
        edges = np.linspace(lo, hi if hi > lo else lo + 1.0, _HIST_BINS + 1)
        counts, _ = np.histogram(np.clip(finite, edges[0], edges[-1]), bins=edges)
        centres = 0.5 * (edges[:-1] + edges[1:])
        t = to_unit(centres, lo, hi) if hi > lo else np.zeros_like(centres)
        rgba = np.column_stack([tf.colormap(t), tf.opacity(t)])
        heights = np.sqrt(counts / max(counts.max(), 1))  # sqrt: small bins stay visible
        curve = np.column_stack([np.linspace(0, 1, 101), tf.opacity(np.linspace(0, 1, 101))])
        self.plot_1d.set_content(
            bar_image(heights, rgba),
            lines=[Line(curve, (1.0, 1.0, 1.0))],
            title=f"{tf.attribute}  [{lo:.4g}, {hi:.4g}]",
        )
        self.opacity1d.set_histogram(heights)
        self.opacity1d.set_colormap(tf.colormap(np.linspace(0, 1, _RAMP_SAMPLES)))

    def _update_2d_plot(self) -> None:
        if not hasattr(self, "plot_2d"):
            return
        tf = self._guard("2D transfer function", self.transfer_2d) if self._table is not None else None
        if tf is None:
            self.plot_2d.clear()
            return
        rgba = self._guard("2D transfer function", tf.evaluate, self._table)
        if rgba is None:
            return
        u, v = self._unit_attributes(tf.attributes, tf.ranges)
        ids = self._table.ids
        for editor, t, cmap in zip(self.opacity2d, (u, v), tf.colormaps, strict=True):
            counts = np.histogram(t[np.isfinite(t)], bins=_HIST_BINS, range=(0, 1))[0]
            editor.set_histogram(np.sqrt(counts / max(counts.max(), 1)))
            editor.set_colormap(cmap(np.linspace(0, 1, _RAMP_SAMPLES)))
        self.plot_2d.set_content(
            None,
            self._picked_markers(ids, u, v),
            title=f"{tf.attributes[0]} vs {tf.attributes[1]}",
            xlabel=tf.attributes[0],
            ylabel=tf.attributes[1],
            scatter=self._scatter(ids, u, v, rgba),
        )
        self.plot_2d.set_points(u, v, lambda k: self.segment_text(int(ids[k])))

    def _set_1d_controls(self, tf: Any) -> None:
        from ...transfer import COLORMAPS

        if tf.attribute not in self._numeric():
            self._notify(
                "error", f"Load transfer function: attribute {tf.attribute!r} is not a numeric attribute of the table"
            )
            return
        widgets = [self.attr1d_combo, self.cmap1d_combo, self.opacity1d]
        for w in widgets:
            w.blockSignals(True)
        try:
            self.attr1d_combo.setCurrentText(tf.attribute)
            # drop an earlier custom entry
            if self.cmap1d_combo.count() > len(self._colormap_names):
                self.cmap1d_combo.removeItem(self.cmap1d_combo.count() - 1)
            self._cmap_1d_custom = None
            if tf.colormap.name in COLORMAPS:
                self.cmap1d_combo.setCurrentText(tf.colormap.name)
            else:
                self._cmap_1d_custom = tf.colormap
                self.cmap1d_combo.addItem("custom (loaded)")
                self.cmap1d_combo.setCurrentIndex(self.cmap1d_combo.count() - 1)
            self.opacity1d.set_points(_on_unit_range(tf.opacity.points))
            self._range_1d = tf.range
        finally:
            for w in widgets:
                w.blockSignals(False)
        if self.tabs.currentIndex() != 1:
            self.tabs.setCurrentIndex(1)  # applies
        else:
            self._on_1d_edit()
        self._update_1d_plot()

    def _set_2d_controls(self, tf: Any) -> None:
        missing = [a for a in tf.attributes if a not in self._numeric()]
        if missing:
            self._notify(
                "error", f"Load transfer function: attribute(s) {missing} are not numeric attributes of the table"
            )
            return
        bad = [c.name for c in tf.colormaps if c.name not in self._colormap_names]
        if bad:
            self._notify("warning", "Load transfer function: custom 2D colormaps are shown as 'gray'")
        widgets = self.attr2d_combos + self.cmap2d_combos + [self.mix_slider] + self.opacity2d
        for w in widgets:
            w.blockSignals(True)
        try:
            for axis in range(2):
                self.attr2d_combos[axis].setCurrentText(tf.attributes[axis])
                name = tf.colormaps[axis].name
                self.cmap2d_combos[axis].setCurrentText(name if name in self._colormap_names else "gray")
                self.opacity2d[axis].set_points(_on_unit_range(tf.opacities[axis].points))
            self.mix_slider.setValue(int(round(100 * tf.mix)))
            self._ranges_2d = list(tf.ranges)
        finally:
            for w in widgets:
                w.blockSignals(False)
        if self.tabs.currentIndex() != 2:
            self.tabs.setCurrentIndex(2)
        else:
            self._on_2d_edit()
        self._update_2d_plot()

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

    def _shown(self, segment_ids: np.ndarray, rgba: np.ndarray) -> np.ndarray:
        """The colours shown: ``rgba`` with the selection highlighted (see the class docstring)."""
        panel = self.select_panel
        sel = panel.selection
        classes = panel.classes if panel.show_classes else None
        if sel is None and classes is None:
            return np.asarray(rgba, np.float32)
        key = (segment_ids, rgba, sel, (panel.dim, None if classes is None else len(classes)))
        cached = self._shown_cache
        if cached is not None and all(a is b for a, b in zip(cached[0][:3], key[:3])) and cached[0][3] == key[3]:
            return cached[1]  # the same table and selection: the view and the plots share one
        if classes is not None:  # the classes in their colours, opaque; the others dimmed
            out = np.array(rgba, np.float32, copy=True).reshape(-1, 4)
            rgb, has = panel.class_colors(segment_ids)
            out[has, :3] = rgb[has]
            out[:, 3] = np.where(has, np.float32(1.0), out[:, 3] * np.float32(panel.dim))
        else:
            from ...selection import highlight

            out = highlight(segment_ids, rgba, sel, panel.dim)
        self._shown_cache = (key, out)
        return out

    def _on_selection_changed(self) -> None:
        if self._colors is not None:
            self._apply_colors(*self._colors)
        self._update_tab_plots(self.tabs.currentIndex())
        sel = self.select_panel.selection
        if self.select_panel.show_classes:
            self._status(f"{counted(len(self.select_panel.classes), 'class')} shown in their colours")
        else:
            self._status("no selection" if sel is None else f"{counted(sel.size, 'segment')} selected")

    def _scatter(self, ids: np.ndarray, u: np.ndarray, v: np.ndarray, rgba: np.ndarray) -> Scatter:
        """A plot's points: coloured as the segments are shown (selection included), or by
        the panel's attribute (viridis over its finite range; the selection still dims the
        others), with the selection as the histogram mode's highlight."""
        sel = self.select_panel.selection
        mine = None
        if sel is not None:
            from ...selection import member

            mine = member(ids, sel)
        attr = self.select_panel.color_by
        if attr is None or self._table is None or attr not in self._table.numeric_columns:
            return Scatter(u, v, self._shown(ids, rgba), mine)
        from ...transfer import Colormap

        t = self._table
        if len(t) == 0:
            return Scatter(u, v, self._shown(ids, rgba), mine)
        ids_u = np.asarray(ids).astype(np.uint64)
        pos = np.minimum(np.searchsorted(t.ids, ids_u), len(t) - 1)
        values = np.where(t.ids[pos] == ids_u, t.column(attr)[pos], np.nan)
        out = np.ones((len(ids), 4), np.float32)
        out[:, :3] = Colormap.make("viridis")(_unit(values))
        out[~np.isfinite(values), :3] = 0.5
        if mine is not None:
            out[:, 3] = np.where(mine, 1.0, self.select_panel.dim)
        return Scatter(u, v, out, mine)

    def _on_points_changed(self) -> None:
        for canvas in (self.embedding_plot, self.plot_2d):
            canvas.histogram = self.select_panel.histogram
        self._update_tab_plots(self.tabs.currentIndex())

    def _set_tool(self, tool: str) -> None:
        for canvas in self._plots():
            canvas.tool = tool

    def _plot_points(self, canvas: PlotCanvas) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
        """The segment ids and plot coordinates ``(u, v)`` of a plot's points (``v`` None for
        the 1D histogram, whose points are attribute values along ``u``)."""
        if canvas in (self.density_plot, self.embedding_plot):
            r = self._result
            if r is None:
                return None
            x0, x1, y0, y1 = r.density.extent
            return r.segment_ids, to_unit(r.embedding[:, 0], x0, x1), to_unit(r.embedding[:, 1], y0, y1)
        if self._table is None:
            return None
        if canvas is self.plot_1d:
            tf = self._guard("1D transfer function", self.transfer_1d)
            if tf is None:
                return None
            (u,) = self._unit_attributes([tf.attribute], [tf.range])
            return self._table.ids, u, None
        tf = self._guard("2D transfer function", self.transfer_2d)
        if tf is None:
            return None
        u, v = self._unit_attributes(tf.attributes, tf.ranges)
        return self._table.ids, u, v

    def _unit_attributes(self, names: Sequence[str], ranges: Sequence[Any]) -> list[np.ndarray]:
        """The table's attributes in [0, 1] as the plots draw them (and the transfer
        functions map them): over each given range, else the finite min and max."""
        return [_unit(self._table.column(n), r) for n, r in zip(names, ranges, strict=True)]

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
        parts = [f"segment {segment_id}"]
        t = self._table
        if t is not None:
            row = int(np.searchsorted(t.ids, np.uint64(segment_id)))
            if row < len(t) and int(t.ids[row]) == segment_id:
                for name in list(t.frame.columns)[:8]:
                    value = t.frame[name].iloc[row]
                    parts.append(f"{name}={value:.4g}" if isinstance(value, float | np.floating) else f"{name}={value}")
        r = self._result
        if r is not None:
            k = np.flatnonzero(r.segment_ids == np.uint64(segment_id))
            if k.size and r.used[k[0]]:
                parts.append(f"peak {int(r.peak[k[0]])}, sigma={float(r.sigma[k[0]]):.2f}")
        return ", ".join(parts)

    def _picked_markers(self, segment_ids: np.ndarray, u: np.ndarray, v: np.ndarray) -> list[Marker]:
        if self._picked is None:
            return []
        k = np.flatnonzero(np.asarray(segment_ids) == np.uint64(self._picked))
        if not k.size or not (np.isfinite(u[k[0]]) and np.isfinite(v[k[0]])):
            return []
        return [Marker(float(u[k[0]]), float(v[k[0]]), (1.0, 1.0, 1.0), "o")]

    def pick_segment(self, segment_id: int | None) -> None:
        """Show a segment's attributes and ring its point in the plots (None: nothing picked)."""
        self._picked = None if segment_id is None else int(segment_id)
        self.select_panel.picked_label.setText(
            "no segment under the cursor" if segment_id is None else self.segment_text(int(segment_id))
        )
        self._update_tab_plots(self.tabs.currentIndex())
        self.segment_picked.emit(self._picked)

    def _on_point_clicked(self, canvas: PlotCanvas, index: int) -> None:
        pts = self._plot_points(canvas)
        if pts is None or not 0 <= index < len(pts[0]):
            return
        segment = int(pts[0][index])
        self.pick_segment(segment)
        self.focus_segment(segment)

    def _on_density_clicked(self, u: float, v: float) -> None:
        """A click near a peak's marker of the density plot selects that peak in the list."""
        if self._result is None:
            return
        x, y = self.density_plot.to_pixel(u, v)
        best, best_d = None, MARKER_PICK
        for m, (mx, my) in self.density_plot.drawn_markers():  # where they are drawn (clamped, in view)
            d = float(np.hypot(mx - x, my - y))
            if m.shape == "^" and m.text.isdigit() and d <= best_d:
                best, best_d = int(m.text), d
        if best is not None:
            self.select_peak(best)

    def select_peak(self, peak: int) -> None:
        """Bring peak ``peak``'s row of the peak list into view and give its opacity slider the focus."""
        if not 0 <= peak < len(self.peak_opacity_sliders):
            return
        self.selected_peak = peak
        slider = self.peak_opacity_sliders[peak]
        self.peak_area.ensureWidgetVisible(slider)
        slider.setFocus()
        self._status(f"peak {peak} selected")

    def focus_segment(self, segment_id: int) -> None:
        """Centre the camera on a segment (its voxels' mean, found in a background thread)."""
        layer = self._layer
        if layer is None or getattr(layer, "ndim", 0) != 3:
            return
        from napari.qt.threading import thread_worker

        data = _level0(layer)
        self._focus_token += 1
        token = self._focus_token

        def centre() -> Any:
            where = np.nonzero(np.asarray(data == np.uint64(segment_id)))
            return None if where[0].size == 0 else np.array([w.mean() for w in where])

        def done(c: Any) -> None:
            # only the latest request moves the camera, and only on the layer it was for
            if self._closed or c is None or layer is not self._layer or token != self._focus_token:
                return
            world = np.asarray(layer.data_to_world(c), np.float64)  # the layer's own world axes
            viewer = self.viewer
            dims = viewer.dims
            offset = int(dims.ndim) - world.size  # the viewer may have more axes than the layer
            for axis in dims.not_displayed:  # in 2D: the segment's middle slice
                if axis - offset >= 0:
                    dims.set_point(axis, float(world[axis - offset]))
            camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera  # napari >= 0.9: scene
            centre_world = [float(world[a - offset]) if a - offset >= 0 else 0.0 for a in dims.displayed]
            camera.center = tuple(centre_world)

        def failed(exc: BaseException) -> None:
            logger.debug("centring on a segment failed", exc_info=exc)
            if not self._closed:
                self._notify("warning", f"could not centre the camera on segment {segment_id}: {exc}")

        worker = thread_worker(centre, start_thread=False)()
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
            self._pick_at(event)
        except Exception as exc:  # inside napari's mouse callback: never a traceback
            logger.debug("pick failed", exc_info=True)
            self._notify("warning", f"Pick: {exc}")

    def _pick_at(self, event: Any) -> None:
        layer = self._layer
        data = _level0(layer)
        if len(event.dims_displayed) == 3 and getattr(layer, "ndim", 0) == 3:
            from ...selection import pick_on_ray

            start, end = layer.get_ray_intersections(
                event.position, event.view_direction, event.dims_displayed, world=True
            )
            if start is None or end is None:
                self.pick_segment(None)
                return
            if self._colors is not None:
                ids, rgba = self._colors
                shown = self._shown(ids, rgba)
                segment = pick_on_ray(data, start, end, ids, shown[:, 3])
            else:
                segment = pick_on_ray(data, start, end)
        else:
            value = layer.get_value(event.position, world=True)
            if isinstance(value, tuple):  # multiscale: (level, value)
                value = value[1]
            segment = int(value) if value is not None and int(value) != 0 else None
        self.pick_segment(segment)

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
        if layer is None or number not in classes or self._busy_refuse():
            return
        from ..puzzle_layer import layer_placement

        cls = classes[number]
        data = _level0(layer)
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

        self._start(job, done, f"Export {cls.name}", kept="no layer was added")

    # ================================================================== colours
    def _apply_colors(self, segment_ids: np.ndarray, rgba: np.ndarray) -> None:
        """Colour the segments: through the custom renderer when on, else the layer's colormap."""
        layer = self._layer
        if layer is None:
            return
        self._colors = (np.asarray(segment_ids), np.asarray(rgba))  # the caller's arrays: _shown caches on them
        rgba = self._shown(*self._colors)
        if self._puzzle is not None:
            try:
                self._puzzle.set_colors(segment_ids, rgba)
                self.colors_applied.emit()
                return
            except Exception as exc:
                logger.debug("custom renderer failed", exc_info=True)
                self._notify("warning", f"custom 3D renderer failed ({exc}); using napari's Labels rendering")
                self._drop_puzzle(uncheck=True)
        from ..colors import apply_segment_colors

        try:
            apply_segment_colors(layer, segment_ids, rgba)
        except ValueError as exc:
            self._notify("error", f"Colours: {exc}")
            return
        self.colors_applied.emit()

    def _on_renderer_toggled(self, on: bool) -> None:
        if not on:
            self._drop_puzzle()
            if self._colors is not None:
                self._apply_colors(*self._colors)
            return
        if self._layer is None:
            self._notify("warning", "custom 3D renderer: no Labels layer selected")
            self._uncheck_renderer()
            return
        self._sync_view()

    def _on_ndisplay(self, event: Any = None) -> None:
        self._sync_view()

    def _wants_view(self) -> bool:
        """The box is ticked, the viewer is 3D and the layer a 3D one without a view yet."""
        return (
            not self._closed
            and self.renderer_check.isChecked()
            and self._layer is not None
            and getattr(self._layer, "ndim", 0) == 3
            and int(self.viewer.dims.ndisplay) == 3
            and self._puzzle is None
            and self._pending_view is None
        )

    def _sync_view(self) -> None:
        """Start preparing the custom view in the background when it is wanted (see
        :meth:`_wants_view`); napari's rendering shows the layer until it is ready."""
        if not self._wants_view():
            return
        layer = self._layer
        try:
            from ..puzzle_layer import add_puzzle_volume_async

            self._pending_view = add_puzzle_volume_async(
                self.viewer,
                layer,
                colors=self._colors,
                done=lambda handle: self._on_view_ready(layer, handle),
                failed=lambda exc: self._on_view_failed(layer, exc),
                progress=self._on_view_progress,
            )
        except Exception as exc:
            logger.debug("custom renderer unavailable", exc_info=True)
            self._pending_view = None
            self._notify("warning", f"custom 3D renderer unavailable ({exc}); using napari's Labels rendering")
            self._uncheck_renderer()
            return
        if self._pending_view is not None and not self._pending_view.pending:
            self._pending_view = None  # done at once (no Qt application, or a fallback)

    def _on_view_progress(self, stage: str, fraction: float) -> None:
        if not self._closed and not self.busy:  # a running job owns the progress bar
            self._on_progress(f"3D view: {stage}", fraction)

    def _on_view_ready(self, layer: Any, handle: Any) -> None:
        """The background preparation is shown (main thread)."""
        self._pending_view = None
        if self._closed or layer is not self._layer or not self.renderer_check.isChecked():
            with contextlib.suppress(Exception):
                handle.remove()
            return
        reason = getattr(handle, "fallback_reason", None) or getattr(handle, "gl_failure", None)
        if reason:
            self._fall_back_from(handle, reason)
            return
        self._puzzle = handle
        failed = getattr(getattr(handle.layer, "events", None), "custom_3d_failed", None)
        if failed is not None:  # e.g. GL_OUT_OF_MEMORY on the first 3D draw: napari's rendering takes over
            failed.connect(lambda event: QTimer.singleShot(0, lambda: self._on_puzzle_failed(handle)))
        if self._colors is not None:  # colours chosen while it was prepared
            self._apply_colors(*self._colors)

    def _on_view_failed(self, layer: Any, exc: BaseException) -> None:
        self._pending_view = None
        if self._closed or layer is not self._layer:
            return
        self._notify("warning", f"custom 3D renderer unavailable ({exc}); using napari's Labels rendering")
        self._uncheck_renderer()

    def _fall_back_from(self, handle: Any, reason: str) -> None:
        """Give the view up: napari's Labels rendering of the user's layer shows the colours."""
        self._notify("warning", f"custom 3D renderer not used: {reason}; using napari's Labels rendering")
        try:
            handle.remove()
        except Exception:
            logger.debug("removing the fallback handle failed", exc_info=True)
        self._uncheck_renderer()
        if self._colors is not None:
            self._apply_colors(*self._colors)

    def _on_puzzle_failed(self, handle: Any) -> None:
        if self._closed or self._puzzle is not handle:
            return
        self._puzzle = None
        self._fall_back_from(handle, handle.gl_failure or "the GL side failed")

    def _uncheck_renderer(self) -> None:
        self.renderer_check.blockSignals(True)
        self.renderer_check.setChecked(False)
        self.renderer_check.blockSignals(False)

    def _drop_puzzle(self, uncheck: bool = False) -> None:
        pending, self._pending_view = self._pending_view, None
        if pending is not None:
            pending.cancel()
        handle, self._puzzle = self._puzzle, None
        if handle is not None:
            try:
                handle.remove()
            except Exception:
                logger.debug("removing the puzzle volume failed", exc_info=True)
        if uncheck:
            self._uncheck_renderer()
