"""The 1D and 2D tabs of the dock widget: manual transfer functions.

* :class:`Tab1D` - one attribute through a colormap and a piecewise-linear opacity curve
  (a :class:`~._curve.CurveEditor` over the attribute's histogram and the colormap), with
  the histogram coloured by the transfer function.
* :class:`Tab2D` - two attributes, two colormaps, per-axis opacity curves and a mix
  weight, with the scatter of the two attributes; its "Automatic on these axes" button is
  the main widget's to follow.

Each tab builds its :class:`~napari_volume_puzzle.transfer.TransferFunction1D` / ``2D``
(:meth:`Tab1D.transfer`), shows a loaded one (:meth:`Tab1D.set_transfer`) and draws its
plot for a table; the colormap choices are :data:`~napari_volume_puzzle.transfer.COLORMAPS`.
A tab emits ``edited`` when the user changes its transfer function; the main widget
applies it. Attributes map to [0, 1] over the tab's range (None: the finite min and max).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from qtpy.QtCore import Signal
from qtpy.QtWidgets import QComboBox, QFormLayout, QPushButton, QVBoxLayout, QWidget

from ._controls import (
    CURVE_TIP,
    HIST_BINS,
    PLOT_MAX_HEIGHT,
    RAMP_SAMPLES,
    CurveFollower,
    PointStyle,
    on_unit_range,
    percent_slider,
    unit,
)
from ._curve import CurveEditor
from ._plot import Line, PlotCanvas, bar_image, to_unit

__all__ = ["CUSTOM_COLORMAP", "FALLBACK_COLORMAP", "Tab1D", "Tab2D", "colormap_combo"]

#: the 1D colormap entry of a loaded transfer function whose colormap has no name
CUSTOM_COLORMAP = "custom (loaded)"
#: what the 2D tab shows for a loaded colormap without a name (it offers named ones only)
FALLBACK_COLORMAP = "gray"


def colormap_combo(default: str) -> QComboBox:
    """A choice of the named colormaps (:data:`~napari_volume_puzzle.transfer.COLORMAPS`)."""
    from ...transfer import COLORMAPS

    c = QComboBox()
    names = list(COLORMAPS)
    c.addItems(names)
    if default in names:
        c.setCurrentText(default)
    return c


def _set_items(combo: QComboBox, names: Sequence[str], default: int) -> None:
    combo.blockSignals(True)
    combo.clear()
    combo.addItems(list(names))
    if names:
        combo.setCurrentIndex(min(default, len(names) - 1))
    combo.blockSignals(False)


def _items(combo: QComboBox) -> list[str]:
    return [combo.itemText(i) for i in range(combo.count())]


class Tab1D(QWidget):
    """One attribute, a colormap and an opacity curve; the attribute's histogram.

    Parameters
    ----------
    curves : CurveFollower, optional
        Throttles the curve's edits (default: one of its own).

    Attributes
    ----------
    attribute_combo, colormap_combo, opacity, plot
        The controls (Qt widgets; ``opacity`` is a :class:`~._curve.CurveEditor`, its
        ``value`` the curve's points).

    Signals
    -------
    edited()
        The attribute, the colormap or the curve changed (the curve throttled during a drag).
    """

    edited = Signal()

    def __init__(self, curves: CurveFollower | None = None, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        from ...transfer import COLORMAPS, DEFAULT_COLORMAP

        self._colormap_names = list(COLORMAPS)
        self._custom_colormap: Any = None
        self._range: tuple[float, float] | None = None
        lay = QVBoxLayout(self)
        form = QFormLayout()
        self.attribute_combo = QComboBox()
        self.attribute_combo.currentIndexChanged.connect(self._on_attribute)
        form.addRow("Attribute", self.attribute_combo)
        self.colormap_combo = colormap_combo(DEFAULT_COLORMAP)
        self.colormap_combo.currentIndexChanged.connect(lambda *_: self.edited.emit())
        form.addRow("Colormap", self.colormap_combo)
        lay.addLayout(form)
        self.opacity = CurveEditor(title="opacity over the attribute's range")
        self.opacity.setToolTip(CURVE_TIP)
        (curves or CurveFollower(self)).follow(self.opacity, self.edited.emit)
        lay.addWidget(self.opacity)
        self.plot = PlotCanvas(side=200)
        self.plot.setMaximumHeight(PLOT_MAX_HEIGHT)  # not stretched thin in a tall dock
        lay.addWidget(self.plot, 1)
        lay.addStretch(0)

    def _on_attribute(self, *args: Any) -> None:
        self._range = None
        self.edited.emit()

    def set_attributes(self, names: Sequence[str]) -> None:
        """Offer the numeric attributes ``names`` (the first chosen; the range reset); emits nothing."""
        _set_items(self.attribute_combo, names, 0)
        self._range = None

    def transfer(self) -> Any:
        """The tab's :class:`~napari_volume_puzzle.transfer.TransferFunction1D` (None
        without attributes)."""
        from ...transfer import TransferFunction1D

        attr = self.attribute_combo.currentText()
        if not attr:
            return None
        combo, custom = self.colormap_combo, self._custom_colormap
        loaded = (
            custom is not None and combo.currentIndex() == combo.count() - 1 and combo.currentText() == CUSTOM_COLORMAP
        )
        return TransferFunction1D(attr, custom if loaded else combo.currentText(), self.opacity.points, self._range)

    def set_transfer(self, tf: Any) -> None:
        """Show ``tf`` (a TransferFunction1D on one of the offered attributes; a colormap
        without a name becomes the entry :data:`CUSTOM_COLORMAP`); emits nothing.

        Raises
        ------
        ValueError
            ``tf``'s attribute is not offered.
        """
        if tf.attribute not in _items(self.attribute_combo):
            raise ValueError(f"attribute {tf.attribute!r} is not a numeric attribute of the table")
        widgets = [self.attribute_combo, self.colormap_combo, self.opacity]
        for w in widgets:
            w.blockSignals(True)
        try:
            self.attribute_combo.setCurrentText(tf.attribute)
            combo = self.colormap_combo
            if combo.count() > len(self._colormap_names):  # drop an earlier custom entry
                combo.removeItem(combo.count() - 1)
            self._custom_colormap = None
            if tf.colormap.name in self._colormap_names:
                combo.setCurrentText(tf.colormap.name)
            else:
                self._custom_colormap = tf.colormap
                combo.addItem(CUSTOM_COLORMAP)
                combo.setCurrentIndex(combo.count() - 1)
            self.opacity.set_points(on_unit_range(tf.opacity.points))
            self._range = tf.range
        finally:
            for w in widgets:
                w.blockSignals(False)

    def points(self, table: Any, tf: Any) -> tuple[np.ndarray, np.ndarray]:
        """The segment ids of ``table`` and their values of ``tf``'s attribute in [0, 1]
        (the plot's horizontal axis)."""
        return table.ids, unit(table.column(tf.attribute), tf.range)

    def show_plot(self, table: Any, tf: Any) -> None:
        """The histogram of ``tf``'s attribute in ``table``, bars in the transfer
        function's colours, under its opacity (nothing when either is None); the curve
        editor gets the histogram and the colormap."""
        if table is None or tf is None:
            self.plot.clear()
            return
        values = table.column(tf.attribute)
        finite = values[np.isfinite(values)]
        if finite.size == 0:
            self.plot.set_content(None, title=f"{tf.attribute}: no values")
            return
        from ...transfer import finite_range

        lo, hi = finite_range(values) if tf.range is None else tf.range
        edges = np.linspace(lo, hi if hi > lo else lo + 1.0, HIST_BINS + 1)
        counts, _ = np.histogram(np.clip(finite, edges[0], edges[-1]), bins=edges)
        centres = 0.5 * (edges[:-1] + edges[1:])
        t = to_unit(centres, lo, hi) if hi > lo else np.zeros_like(centres)
        rgba = np.column_stack([tf.colormap(t), tf.opacity(t)])
        heights = np.sqrt(counts / max(counts.max(), 1))  # sqrt: small bins stay visible
        curve = np.column_stack([np.linspace(0, 1, 101), tf.opacity(np.linspace(0, 1, 101))])
        self.plot.set_content(
            bar_image(heights, rgba),
            lines=[Line(curve, (1.0, 1.0, 1.0))],
            title=f"{tf.attribute}  [{lo:.4g}, {hi:.4g}]",
        )
        self.opacity.set_histogram(heights)
        self.opacity.set_colormap(tf.colormap(np.linspace(0, 1, RAMP_SAMPLES)))


class Tab2D(QWidget):
    """Two attributes, two colormaps, two opacity curves and a mix weight; their scatter.

    Parameters
    ----------
    style : PointStyle, optional
        How the scatter draws its points (default: plainly).
    curves : CurveFollower, optional
        Throttles the curves' edits (default: one of its own).

    Attributes
    ----------
    attribute_combos, colormap_combos, opacities : list
        The x and y controls (``opacities`` are :class:`~._curve.CurveEditor` s).
    mix_slider, axes_button, plot
        The other controls (Qt widgets).

    Signals
    -------
    edited()
        An attribute, a colormap, a curve (throttled during a drag) or the mix changed.
    """

    edited = Signal()

    def __init__(
        self, style: PointStyle | None = None, curves: CurveFollower | None = None, parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        from ...transfer import COLORMAPS, DEFAULT_COLORMAPS_2D

        self._style = style or PointStyle()
        self._colormap_names = list(COLORMAPS)
        self._ranges: list = [None, None]
        curves = curves or CurveFollower(self)
        lay = QVBoxLayout(self)
        form = QFormLayout()
        self.attribute_combos = [QComboBox(), QComboBox()]
        self.colormap_combos = [colormap_combo(name) for name in DEFAULT_COLORMAPS_2D]
        self.opacities: list[CurveEditor] = []
        for axis, name in enumerate(("x", "y")):
            self.attribute_combos[axis].currentIndexChanged.connect(lambda _i, a=axis: self._on_attribute(a))
            self.colormap_combos[axis].currentIndexChanged.connect(lambda *_: self.edited.emit())
            form.addRow(f"Attribute {name}", self.attribute_combos[axis])
            form.addRow(f"Colormap {name}", self.colormap_combos[axis])
            editor = CurveEditor(title=f"opacity over {name}'s range")
            editor.setToolTip(CURVE_TIP)
            curves.follow(editor, self.edited.emit)
            self.opacities.append(editor)
            form.addRow(editor)
        self.mix_slider = percent_slider(50)
        self.mix_slider.valueChanged.connect(lambda *_: self.edited.emit())
        form.addRow("Mix (x .. y)", self.mix_slider)
        lay.addLayout(form)
        self.axes_button = QPushButton("Automatic on these axes")
        self.axes_button.setToolTip(
            "the automatic transfer function with x and y as the density's axes (method 'axes'), "
            "with the Automatic tab's other parameters; shown in the Automatic tab"
        )
        lay.addWidget(self.axes_button)
        self.plot = PlotCanvas(side=200)
        self.plot.setMaximumHeight(PLOT_MAX_HEIGHT)  # not stretched thin in a tall dock
        lay.addWidget(self.plot, 1)
        lay.addStretch(0)

    def _on_attribute(self, axis: int) -> None:
        self._ranges[axis] = None
        self.edited.emit()

    def set_busy(self, busy: bool) -> None:
        """No "Automatic on these axes" while a job runs."""
        self.axes_button.setEnabled(not busy)

    @property
    def axes(self) -> tuple[str, str]:
        """The names of the x and y attributes (``""`` where none)."""
        ax, ay = (c.currentText() for c in self.attribute_combos)
        return ax, ay

    def set_attributes(self, names: Sequence[str]) -> None:
        """Offer the numeric attributes ``names`` (x the first, y the second; the ranges
        reset); emits nothing."""
        for combo, default in zip(self.attribute_combos, (0, 1)):
            _set_items(combo, names, default)
        self._ranges = [None, None]

    def set_axes(self, names: Sequence[str]) -> None:
        """Choose the x and y attributes (the ranges reset); emits nothing."""
        for combo, name in zip(self.attribute_combos, names):
            combo.blockSignals(True)
            combo.setCurrentText(name)
            combo.blockSignals(False)
        self._ranges = [None, None]

    def transfer(self) -> Any:
        """The tab's :class:`~napari_volume_puzzle.transfer.TransferFunction2D` (None
        without two attributes)."""
        from ...transfer import TransferFunction2D

        ax, ay = self.axes
        if not ax or not ay:
            return None
        return TransferFunction2D(
            (ax, ay),
            tuple(c.currentText() for c in self.colormap_combos),
            tuple(e.points for e in self.opacities),
            tuple(self._ranges),
            self.mix_slider.value() / 100.0,
        )

    def set_transfer(self, tf: Any) -> bool:
        """Show ``tf`` (a TransferFunction2D on offered attributes); emits nothing. Returns
        whether a colormap without a name was shown as :data:`FALLBACK_COLORMAP`.

        Raises
        ------
        ValueError
            An attribute of ``tf`` is not offered.
        """
        offered = _items(self.attribute_combos[0])
        missing = [a for a in tf.attributes if a not in offered]
        if missing:
            raise ValueError(f"attribute(s) {missing} are not numeric attributes of the table")
        replaced = any(c.name not in self._colormap_names for c in tf.colormaps)
        widgets = [*self.attribute_combos, *self.colormap_combos, self.mix_slider, *self.opacities]
        for w in widgets:
            w.blockSignals(True)
        try:
            for axis in range(2):
                self.attribute_combos[axis].setCurrentText(tf.attributes[axis])
                name = tf.colormaps[axis].name
                self.colormap_combos[axis].setCurrentText(name if name in self._colormap_names else FALLBACK_COLORMAP)
                self.opacities[axis].set_points(on_unit_range(tf.opacities[axis].points))
            self.mix_slider.setValue(int(round(100 * tf.mix)))
            self._ranges = list(tf.ranges)
        finally:
            for w in widgets:
                w.blockSignals(False)
        return replaced

    def points(self, table: Any, tf: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The segment ids of ``table`` and their ``tf`` attributes in [0, 1] (the plot's axes)."""
        u, v = (unit(table.column(n), r) for n, r in zip(tf.attributes, tf.ranges, strict=True))
        return table.ids, u, v

    def show_plot(self, table: Any, tf: Any, rgba: Any) -> None:
        """The scatter of ``tf``'s attributes in ``table``, coloured ``rgba`` (nothing when
        ``table`` or ``tf`` is None); the curve editors get their axis' histogram and
        colormap."""
        if table is None or tf is None:
            self.plot.clear()
            return
        ids, u, v = self.points(table, tf)
        for editor, t, cmap in zip(self.opacities, (u, v), tf.colormaps, strict=True):
            counts = np.histogram(t[np.isfinite(t)], bins=HIST_BINS, range=(0, 1))[0]
            editor.set_histogram(np.sqrt(counts / max(counts.max(), 1)))
            editor.set_colormap(cmap(np.linspace(0, 1, RAMP_SAMPLES)))
        self._show_scatter(tf, ids, u, v, rgba)

    def show_points(self, table: Any, tf: Any, rgba: Any) -> None:
        """The scatter alone (as :meth:`show_plot` draws it; the curve editors as they are):
        what a selection or a pick changes."""
        self._show_scatter(tf, *self.points(table, tf), rgba)

    def _show_scatter(self, tf: Any, ids: np.ndarray, u: np.ndarray, v: np.ndarray, rgba: Any) -> None:
        style = self._style
        self.plot.set_content(
            None,
            style.markers(ids, u, v),
            title=f"{tf.attributes[0]} vs {tf.attributes[1]}",
            xlabel=tf.attributes[0],
            ylabel=tf.attributes[1],
            scatter=style.scatter(ids, u, v, rgba),
        )
        self.plot.set_points(u, v, lambda k: style.text(int(ids[k])))
