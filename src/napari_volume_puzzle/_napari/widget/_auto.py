"""The Automatic tab of the dock widget: parameters, preparation table, result view, edits.

:class:`AutoPanel` shows an :class:`~napari_volume_puzzle.auto.pipeline.AutoResult`: the
density plot with the Morse-Smale partition and its peaks (triangles), valleys (x) and
saddles (+), the embedding coloured by each segment's RGBA, one colour button and opacity
slider per peak, the valley colour and the alpha(sigma) curve. It computes nothing heavy
and changes no result: it emits what the user edits, and the main widget recolours
(:meth:`AutoResult.recolor`) or recomputes and shows the new result again.

The parameter form is :class:`~._forms.AutoParamsForm` (its choices and bounds from the
numeric modules). The preparation table shows what the attribute preparation
(:func:`~napari_volume_puzzle.data.prepare.prepare_attributes`) decides for each selected
attribute: a preview computed here when the table is small enough (:data:`PREVIEW_MAX_ROWS`,
:data:`PREVIEW_MAX_WORK`), the result's own record after a run.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from qtpy.QtCore import Signal
from qtpy.QtGui import QColor
from qtpy.QtWidgets import (
    QColorDialog,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QScrollArea,
    QSlider,
    QVBoxLayout,
    QWidget,
)

from ._controls import (
    CURVE_TIP,
    HIST_BINS,
    RAMP_SAMPLES,
    CurveFollower,
    PointStyle,
    on_unit_range,
    percent_slider,
    swatch_style,
)
from ._curve import CurveEditor
from ._forms import AXES, AutoParamsForm
from ._patterns import PatternPanel
from ._plot import Marker, PlotCanvas, partition_image, to_unit
from ._prep import PreparationView, rows_from_preparation, rows_pending

__all__ = [
    "MARKER_PICK",
    "PREVIEW_MAX_ROWS",
    "PREVIEW_MAX_WORK",
    "AutoPanel",
    "embedding_points",
    "fit_peaks",
    "params_for_table",
]

logger = logging.getLogger(__name__)

#: peak rows the peak list shows without scrolling
_PEAK_ROWS_SHOWN = 6
#: pixels from a peak's drawn marker within which a click in the density plot selects it
MARKER_PICK = 10.0
#: the preparation preview is computed in the GUI thread only for tables with fewer rows ...
PREVIEW_MAX_ROWS = 200_000
#: ... and at most this many rows x selected attributes (its cost grows with both: about
#: 0.2 s at this size on two shared cores); larger tables show the decisions after Run
PREVIEW_MAX_WORK = 1_000_000


def _preview_allowed(n_rows: int, n_attributes: int) -> bool:
    return n_rows < PREVIEW_MAX_ROWS and n_rows * max(n_attributes, 1) <= PREVIEW_MAX_WORK


def fit_peaks(tf: Any, n_peaks: int) -> Any:
    """An AutoTransferFunction with exactly ``n_peaks`` peaks: cut, or padded with new
    distinct colours at full opacity."""
    from ...transfer import categorical_palette

    k = min(tf.n_peaks, n_peaks)
    colors = np.vstack([tf.peak_colors[:k], categorical_palette(n_peaks)[k:]])
    alphas = np.concatenate([tf.peak_opacity[:k], np.ones(n_peaks - k)])
    return tf.replace(peak_colors=colors, peak_opacity=alphas)


def params_for_table(p: Any, table: Any) -> Any:
    """``p`` without per-attribute overrides of columns the table does not have (left
    from another layer's table or a loaded result)."""
    cols = set(table.columns)
    return p.replace(
        transforms={k: x for k, x in p.transforms.items() if k in cols},
        scalings={k: x for k, x in p.scalings.items() if k in cols},
    )


def embedding_points(result: Any) -> tuple[np.ndarray, np.ndarray]:
    """A result's embedding in the plots' coordinates: [0, 1] over the density's extent."""
    x0, x1, y0, y1 = result.density.extent
    return to_unit(result.embedding[:, 0], x0, x1), to_unit(result.embedding[:, 1], y0, y1)


class AutoPanel(QWidget):
    """The Automatic tab: the parameter form, the preparation table, Run, the result view
    and its colour edits.

    Parameters
    ----------
    style : PointStyle, optional
        How the embedding plot draws its points (default: plainly).
    curves : CurveFollower, optional
        Throttles the alpha(sigma) curve's edits (default: one of its own).

    Attributes
    ----------
    auto_form : AutoParamsForm
        The parameter form; ``method_combo``, ``perplexity_spin``, ``neighbors_spin``,
        ``grid_spin``, ``bandwidth_combo``, ``bandwidth_value``, ``persistence_spin``,
        ``interpolation_combo`` and ``seed_spin`` are its Qt widgets.
    prep_view, run_button, density_plot, embedding_plot, peak_area, valley_button, sigma_editor, save_result_button, load_result_button
        The other controls (Qt widgets).
    patterns : PatternPanel
        Find patterns and the list of patterns found.
    peak_color_buttons, peak_opacity_sliders : list
        One per peak of the result shown (rebuilt with each result).
    selected_peak : int or None
        The peak last selected (:meth:`select_peak`).

    Signals
    -------
    recompute_wanted()
        A parameter that :meth:`AutoResult.recompute` takes changed.
    preparation_changed()
        A control of the attribute preparation changed (a preview is due).
    peak_opacity_edited(int, float)
        A peak's opacity slider moved: peak, opacity in [0, 1].
    peak_color_chosen(int, object)
        A peak's colour was chosen in the dialog: peak, RGB in [0, 1].
    valley_color_chosen(object)
        The valley colour was chosen: RGB in [0, 1].
    sigma_edited(object)
        The alpha(sigma) curve was edited (throttled during a drag): its points.
    peak_selected(int)
        :meth:`select_peak` brought a peak's row into view (a click on its marker).
    """

    recompute_wanted = Signal()
    preparation_changed = Signal()
    peak_opacity_edited = Signal(int, float)
    peak_color_chosen = Signal(int, object)
    valley_color_chosen = Signal(object)
    sigma_edited = Signal(object)
    peak_selected = Signal(int)

    def __init__(
        self, style: PointStyle | None = None, curves: CurveFollower | None = None, parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        from ...data.prepare import SCALINGS, TRANSFORMS

        self._style = style or PointStyle()
        self._density_key: tuple | None = None  # what the density plot shows (see update_plots)
        self._transfer: Any = None  # the transfer function the controls show
        self.selected_peak: int | None = None
        lay = QVBoxLayout(self)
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
            w.valueChanged.connect(lambda *_: self.recompute_wanted.emit())
        for w in (self.bandwidth_combo, self.interpolation_combo):
            w.currentIndexChanged.connect(lambda *_: self.recompute_wanted.emit())
        for w in f.preparation_widgets:
            w.changed.connect(lambda *_: self.preparation_changed.emit())
        self.prep_view = PreparationView(TRANSFORMS, SCALINGS)
        self.prep_view.transform_chosen.connect(self._on_transform_chosen)
        self.prep_view.scaling_chosen.connect(self._on_scaling_chosen)
        lay.addWidget(self.prep_view)
        self.run_button = QPushButton("Run")
        lay.addWidget(self.run_button)
        self.patterns = PatternPanel()
        lay.addWidget(self.patterns)

        plots = QHBoxLayout()
        self.density_plot = PlotCanvas(side=180)
        self.embedding_plot = PlotCanvas(side=180)
        plots.addWidget(self.density_plot)
        plots.addWidget(self.embedding_plot)
        lay.addLayout(plots)
        self.density_plot.clicked.connect(self._on_density_clicked)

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
        self.sigma_editor.setToolTip(CURVE_TIP)
        (curves or CurveFollower(self)).follow(
            self.sigma_editor, lambda: self.sigma_edited.emit(self.sigma_editor.points)
        )
        lay.addWidget(self.sigma_editor)

        row = QHBoxLayout()
        self.save_result_button = QPushButton("Save result...")
        self.load_result_button = QPushButton("Load result...")
        row.addWidget(self.save_result_button)
        row.addWidget(self.load_result_button)
        lay.addLayout(row)
        self.update_controls(None)

    def set_busy(self, busy: bool) -> None:
        """No Run while a job runs."""
        self.run_button.setEnabled(not busy)
        self.run_button.setText("Running..." if busy else "Run")
        self.patterns.set_busy(busy)

    # ------------------------------------------------------------------ the result shown
    def rebuild_peaks(self, result: Any) -> None:
        """One row per peak of ``result`` (none for None): its segment count, colour button
        and opacity slider."""
        while self._peak_grid.count():
            item = self._peak_grid.takeAt(0)
            w = None if item is None else item.widget()
            if w is not None:
                w.deleteLater()
        self.peak_color_buttons, self.peak_opacity_sliders = [], []
        r = result
        if r is None:
            return
        counts = np.bincount(r.peak[r.peak >= 0], minlength=r.n_peaks)
        tf = r.transfer
        for k in range(r.n_peaks):
            self._peak_grid.addWidget(QLabel(f"peak {k}  ({int(counts[k])} segments)"), k, 0)
            b = QPushButton("")
            b.setStyleSheet(swatch_style(tf.peak_colors[k]))
            b.setToolTip(f"colour of peak {k}")
            b.clicked.connect(lambda _c=False, kk=k: self._pick_peak_color(kk))
            self._peak_grid.addWidget(b, k, 1)
            s = percent_slider(int(round(100 * tf.peak_opacity[k])))
            s.setToolTip(f"opacity of peak {k}")
            s.valueChanged.connect(lambda v, kk=k: self.peak_opacity_edited.emit(kk, v / 100.0))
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

    def update_controls(self, result: Any) -> None:
        """The colour controls as ``result``'s transfer function has them (disabled, and
        the plots cleared, for None)."""
        r = result
        tf = None if r is None else r.transfer
        self._transfer = tf
        for w in (self.valley_button, self.save_result_button, self.sigma_editor):
            w.setEnabled(tf is not None)
        if tf is None:
            self.rebuild_peaks(None)
            self.density_plot.clear()
            self._density_key = None
            self.embedding_plot.clear()
            self.valley_button.setStyleSheet("")
            return
        self.valley_button.setStyleSheet(swatch_style(tf.valley_color))
        self.sigma_editor.set_points(on_unit_range(tf.sigma_opacity.points))
        sigma = r.sigma[np.isfinite(r.sigma)]
        self.sigma_editor.set_histogram(np.histogram(sigma, bins=HIST_BINS, range=(0, 1))[0] if sigma.size else None)
        ramp = np.linspace(0, 1, RAMP_SAMPLES)[:, None]
        self.sigma_editor.set_colormap(np.repeat(ramp * 0.9 + (1 - ramp) * 0.25, 3, axis=1))  # grey: valley .. peak
        for k, (b, s) in enumerate(zip(self.peak_color_buttons, self.peak_opacity_sliders)):
            b.setStyleSheet(swatch_style(tf.peak_colors[k]))
            s.blockSignals(True)
            s.setValue(int(round(100 * tf.peak_opacity[k])))
            s.blockSignals(False)

    def update_plots(self, result: Any) -> None:
        """Draw ``result``'s density (the paper's figure 3) and embedding (nothing for None)."""
        r = result
        if r is None:
            return
        d = r.density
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
        # the density plot shows no selection: a brush or a pick leaves it as it is
        key = (d.values, r.complex, np.asarray(tf.peak_colors, np.float64).tobytes(), tuple(r.axes))
        last = self._density_key
        if last is None or last[0] is not key[0] or last[1] is not key[1] or last[2:] != key[2:]:
            image = partition_image(d.values, r.complex.ascending, tf.peak_colors)  # the paper's figure 3
            self.density_plot.set_content(image, markers, title="density", xlabel=xlabel, ylabel=ylabel)
            self._density_key = key
        u, v = embedding_points(r)
        style = self._style
        self.embedding_plot.set_content(
            None,
            [m for m in markers if m.shape == "^"] + style.markers(r.segment_ids, u, v),
            title="embedding",
            xlabel=xlabel,
            ylabel=ylabel,
            scatter=style.scatter(r.segment_ids, u, v, r.rgba),
        )
        ids = r.segment_ids

        def tip(k: int) -> str:
            return style.text(int(ids[k]))

        for canvas in (self.density_plot, self.embedding_plot):
            canvas.set_points(u, v, tip)

    # ------------------------------------------------------------------ peaks
    def _on_density_clicked(self, u: float, v: float) -> None:
        """A click near a peak's marker of the density plot selects that peak in the list."""
        if self._transfer is None:
            return
        x, y = self.density_plot.to_pixel(u, v)
        best, best_d = None, MARKER_PICK
        for m, (mx, my) in self.density_plot.drawn_markers():  # where they are drawn (clamped, in view)
            d = float(np.hypot(mx - x, my - y))
            if m.shape == "^" and m.text.isdigit() and d <= best_d:
                best, best_d = int(m.text), d
        if best is not None:
            self.select_peak(best)

    def select_peak(self, peak: int) -> bool:
        """Bring peak ``peak``'s row of the peak list into view and give its opacity slider
        the focus (False when there is no such peak)."""
        if not 0 <= peak < len(self.peak_opacity_sliders):
            return False
        self.selected_peak = peak
        slider = self.peak_opacity_sliders[peak]
        self.peak_area.ensureWidgetVisible(slider)
        slider.setFocus()
        self.peak_selected.emit(peak)
        return True

    def _pick_color(self, rgb: Any, title: str) -> Any:
        r, g, b = (int(round(255 * c)) for c in np.clip(np.asarray(rgb, float), 0, 1))
        c = QColorDialog.getColor(QColor(r, g, b), self, title)
        return (c.redF(), c.greenF(), c.blueF()) if c.isValid() else None

    def _pick_peak_color(self, peak: int) -> None:
        if self._transfer is None:
            return
        rgb = self._pick_color(self._transfer.peak_colors[peak], f"Colour of peak {peak}")
        if rgb is not None:
            self.peak_color_chosen.emit(peak, rgb)

    def _pick_valley_color(self) -> None:
        if self._transfer is None:
            return
        rgb = self._pick_color(self._transfer.valley_color, "Valley colour")
        if rgb is not None:
            self.valley_color_chosen.emit(rgb)

    # ------------------------------------------------------------------ preparation
    def _on_transform_chosen(self, name: str, kind: str) -> None:
        self.auto_form.set_transform(name, kind)
        self.preparation_changed.emit()

    def _on_scaling_chosen(self, name: str, label: str) -> None:
        self.auto_form.set_scaling(name, None if label == "none" else label)
        self.preparation_changed.emit()

    def _choices(self, names: Sequence[str]) -> tuple[dict[str, str], dict[str, str | None]]:
        form = self.auto_form
        return {n: form.transform_choice(n) for n in names}, {n: form.scaling_choice(n) for n in names}

    def show_preview(self, table: Any, names: Sequence[str]) -> None:
        """Show what the attribute preparation decides for attributes ``names`` of ``table``
        with the form's settings: computed here when the table is small enough (cheap), else
        only the choices, the decisions coming with the run's result."""
        view = self.prep_view
        names = list(names)
        if table is None:
            view.clear_rows("Preparation", "no attribute table")
            return
        if not names:
            view.clear_rows("Preparation", "no attributes selected")
            return
        numeric = set(table.numeric_columns)
        choices, scales = self._choices([n for n in names if n in numeric])
        if not _preview_allowed(len(table), len(names)):
            view.show_rows(
                rows_pending(names, choices, numeric, "decided when the run starts", scales),
                "Preparation",
                f"no preview for {len(table)} segments x {len(names)} attributes: the decisions show after Run",
            )
            return
        from ...auto.pipeline import prepare_for_run

        p = params_for_table(self.auto_form.params(), table)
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

    def show_result_preparation(self, result: Any, table: Any) -> None:
        """Show the preparation ``result`` recorded (its numeric attributes those of
        ``table`` when there is one)."""
        prep = result.preparation
        title = "Preparation of the result"
        if result.params.method == AXES:
            title += f" (axes {' and '.join(result.attributes)})"
        if prep is None:
            self.prep_view.clear_rows(title, "not recorded (a result saved before the preparation stage)")
            return
        if table is not None:
            numeric = set(table.numeric_columns)
        else:
            numeric = {d.name for d in prep.decisions if d.scaling not in ("onehot", "ordinal")}
        names = [d.name for d in prep.decisions if d.name in numeric]
        choices, scales = self._choices(names)
        self.prep_view.show_rows(rows_from_preparation(prep, choices, numeric, scales), title)
