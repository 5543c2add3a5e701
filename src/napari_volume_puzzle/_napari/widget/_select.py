"""The selection panel of the dock widget: the brushed segments, kept classes, the picked segment.

:class:`SelectionPanel` holds the state and its controls; the main widget turns plot
brushes into :meth:`SelectionPanel.apply` calls and follows :attr:`SelectionPanel.changed`
(recolour the 3D view and the plots). A selection is a sorted array of unique uint64 ids
(:func:`napari_volume_puzzle.selection.combine`); None is no selection (the view as the
transfer function makes it). Classes are numbered from 1 in the order they were kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from qtpy.QtCore import Signal
from qtpy.QtGui import QColor, QIcon, QPixmap
from qtpy.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QGridLayout,
    QGroupBox,
    QLabel,
    QPushButton,
    QWidget,
)

from ._plot import TOOLS

__all__ = ["DEFAULT_DIM", "TRANSFER_COLORS", "SegmentClass", "SelectionPanel", "class_color"]

#: default factor on the opacity of the segments outside a selection
DEFAULT_DIM = 0.1
#: the point-colour choice that means "as the transfer function colours the segments"
TRANSFER_COLORS = "transfer function"


@dataclass(frozen=True)
class SegmentClass:
    """A kept selection: its number (from 1), name, sorted uint64 ids and colour (RGB in [0, 1])."""

    number: int
    name: str
    ids: np.ndarray
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)


def class_color(number: int) -> tuple[float, float, float]:
    """The colour of class ``number`` (from 1): matplotlib's ``tab10`` (from the ``cmap``
    package), repeating after 10."""
    from cmap import Colormap

    stops = Colormap("tab10").color_stops.color_array
    r, g, b = (float(c) for c in stops[(int(number) - 1) % len(stops), :3])
    return r, g, b


def _swatch(rgb: tuple[float, float, float]) -> QIcon:
    pix = QPixmap(12, 12)
    pix.fill(QColor.fromRgbF(*rgb))
    return QIcon(pix)


class SelectionPanel(QGroupBox):
    """Controls of the selection: tool, dimming, clear, classes, export, picked segment.

    Attributes
    ----------
    tool_combo, dim_spin, clear_button, keep_button, class_combo, select_class_button, export_button, picked_label
        The controls (Qt widgets).

    Signals
    -------
    changed()
        The selection, the dimming factor, or the classes shown changed.
    classes_changed()
        A class was kept.
    export_requested(int)
        The user asked for class ``number`` as a new Labels layer.
    tool_changed(str)
        ``"lasso"`` or ``"rectangle"``.
    points_changed()
        How the plots draw their points changed (:attr:`color_by`, :attr:`histogram`).
    """

    changed = Signal()
    classes_changed = Signal()
    export_requested = Signal(int)
    tool_changed = Signal(str)
    points_changed = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__("Selection", parent)
        self._selection: np.ndarray | None = None
        self._classes: list[SegmentClass] = []
        grid = QGridLayout(self)
        self.tool_combo = QComboBox()
        self.tool_combo.addItems(list(TOOLS))
        self.tool_combo.setToolTip(
            "drag in a plot to select its points: Shift adds to the selection, Ctrl or Alt subtracts, Escape clears"
        )
        self.tool_combo.currentTextChanged.connect(self.tool_changed.emit)
        self.dim_spin = QDoubleSpinBox()
        self.dim_spin.setRange(0.0, 1.0)
        self.dim_spin.setSingleStep(0.05)
        self.dim_spin.setDecimals(2)
        self.dim_spin.setValue(DEFAULT_DIM)
        self.dim_spin.setToolTip("factor on the opacity of the segments outside the selection")
        self.dim_spin.valueChanged.connect(self._on_dim)
        self.clear_button = QPushButton("Clear")
        self.clear_button.clicked.connect(self.clear)
        self.keep_button = QPushButton("Keep as class")
        self.keep_button.setToolTip("keep the selection as a numbered class (a layer.features column)")
        self.keep_button.clicked.connect(lambda: self.keep())
        self.class_combo = QComboBox()
        self.select_class_button = QPushButton("Select")
        self.select_class_button.setToolTip("select the segments of this class again")
        self.select_class_button.clicked.connect(self._select_current_class)
        self.export_button = QPushButton("As layer")
        self.export_button.setToolTip("this class as a new Labels layer (the same ids, the others 0)")
        self.export_button.clicked.connect(self._export_current_class)
        self.color_combo = QComboBox()
        self.color_combo.addItem(TRANSFER_COLORS)
        self.color_combo.setToolTip("colour the plots' points by the transfer function or by an attribute (viridis)")
        self.color_combo.currentIndexChanged.connect(lambda _i: self.points_changed.emit())
        self.classes_check = QCheckBox("Show classes")
        self.classes_check.setToolTip("colour the kept classes in their colours (opaque) and dim the other segments")
        self.classes_check.toggled.connect(lambda _on: self.changed.emit() if self._classes else None)
        self.histogram_check = QCheckBox("2D histogram")
        self.histogram_check.setToolTip("draw the points as a 2D histogram (log counts; the selection in orange)")
        self.histogram_check.toggled.connect(lambda _on: self.points_changed.emit())
        self.picked_label = QLabel("click a segment in the viewer or a point in a plot")
        self.picked_label.setWordWrap(True)
        grid.addWidget(QLabel("Tool"), 0, 0)
        grid.addWidget(self.tool_combo, 0, 1)
        grid.addWidget(QLabel("Dim others"), 0, 2)
        grid.addWidget(self.dim_spin, 0, 3)
        grid.addWidget(self.clear_button, 0, 4)
        grid.addWidget(self.keep_button, 1, 0, 1, 2)
        grid.addWidget(self.class_combo, 1, 2)
        grid.addWidget(self.select_class_button, 1, 3)
        grid.addWidget(self.export_button, 1, 4)
        grid.addWidget(self.classes_check, 4, 0, 1, 2)
        grid.addWidget(QLabel("Points by"), 2, 0)
        grid.addWidget(self.color_combo, 2, 1, 1, 2)
        grid.addWidget(self.histogram_check, 2, 3, 1, 2)
        grid.addWidget(self.picked_label, 5, 0, 1, 5)
        self._update_controls()

    # ------------------------------------------------------------------ state
    @property
    def selection(self) -> np.ndarray | None:
        """The selected ids (sorted, unique uint64; read-only, the same array until the
        selection changes), or None."""
        return self._selection

    @property
    def dim(self) -> float:
        return float(self.dim_spin.value())

    @property
    def classes(self) -> list[SegmentClass]:
        return list(self._classes)

    @property
    def color_by(self) -> str | None:
        """The attribute the plots' points are coloured by (None: the transfer function)."""
        text = self.color_combo.currentText()
        return None if not text or text == TRANSFER_COLORS else text

    @property
    def histogram(self) -> bool:
        return self.histogram_check.isChecked()

    @property
    def show_classes(self) -> bool:
        """The kept classes shown in their colours (when there are any)."""
        return self.classes_check.isChecked() and bool(self._classes)

    def class_colors(self, segment_ids: Any) -> tuple[np.ndarray, np.ndarray]:
        """The class colour of each segment and whether it has a class (a later class wins)."""
        from ...selection import member

        ids = np.asarray(segment_ids).astype(np.uint64, copy=False)
        rgb = np.zeros((ids.size, 3), np.float32)
        has = np.zeros(ids.size, bool)
        for cls in self._classes:
            mine = member(ids, cls.ids)
            rgb[mine] = cls.color
            has |= mine
        return rgb, has

    def set_attributes(self, names: list[str]) -> None:
        """The attributes offered for point colours (the current one kept if still there)."""
        current = self.color_combo.currentText()
        self.color_combo.blockSignals(True)
        self.color_combo.clear()
        self.color_combo.addItems([TRANSFER_COLORS, *names])
        if current in names:
            self.color_combo.setCurrentText(current)
        self.color_combo.blockSignals(False)
        if current != self.color_combo.currentText():
            self.points_changed.emit()

    def apply(self, ids: Any, mode: str = "replace") -> np.ndarray | None:
        """Meet the selection with ``ids`` (``mode`` as :func:`~napari_volume_puzzle.selection.combine`);
        an empty result is no selection. Emits :attr:`changed` when it changed."""
        from ...selection import combine

        new = combine(self._selection, ids, mode)
        new_sel = new if new.size else None
        if new_sel is not None:
            new_sel = np.array(new_sel, np.uint64)  # our own copy, read-only
            new_sel.setflags(write=False)
        same = (new_sel is None and self._selection is None) or (
            new_sel is not None and self._selection is not None and np.array_equal(new_sel, self._selection)
        )
        self._selection = new_sel
        self._update_controls()
        if not same:
            self.changed.emit()
        return self.selection

    def clear(self) -> None:
        """No selection: the view as the transfer function makes it."""
        if self._selection is not None:
            self._selection = None
            self._update_controls()
            self.changed.emit()

    def keep(self, name: str | None = None) -> SegmentClass | None:
        """Keep the selection as the next class (None when nothing is selected)."""
        if self._selection is None:
            return None
        number = len(self._classes) + 1
        cls = SegmentClass(number, name or f"class {number}", self._selection.copy(), class_color(number))
        self._classes.append(cls)
        self.class_combo.addItem(_swatch(cls.color), f"{number}: {cls.name} ({cls.ids.size})")
        self.class_combo.setCurrentIndex(self.class_combo.count() - 1)
        self._update_controls()
        self.classes_changed.emit()
        if self.classes_check.isChecked():
            self.changed.emit()
        return cls

    def restore(self, selection: np.ndarray | None, classes: list[SegmentClass]) -> None:
        """Put back a selection and classes kept earlier (another layer's, shown again);
        emits nothing."""
        self._selection = None if selection is None else np.array(selection, np.uint64)
        if self._selection is not None:
            self._selection.setflags(write=False)
        self._classes = list(classes)
        self.class_combo.clear()
        for cls in self._classes:
            self.class_combo.addItem(_swatch(cls.color), f"{cls.number}: {cls.name} ({cls.ids.size})")
        self._update_controls()

    def forget_classes(self) -> None:
        """Drop the kept classes (a new layer)."""
        self._classes = []
        self.class_combo.clear()
        self._update_controls()

    def class_numbers(self, segment_ids: Any) -> np.ndarray:
        """The class of each segment (int32, 0 for none; a later class wins)."""
        ids = np.asarray(segment_ids).astype(np.uint64, copy=False)
        out = np.zeros(ids.shape, np.int32)
        for cls in self._classes:
            out[np.isin(ids, cls.ids)] = cls.number
        return out

    def _on_dim(self, *args: Any) -> None:
        if self._selection is not None:
            self.changed.emit()

    def _select_current_class(self) -> None:
        k = self.class_combo.currentIndex()
        if 0 <= k < len(self._classes):
            self.apply(self._classes[k].ids, "replace")

    def _export_current_class(self) -> None:
        k = self.class_combo.currentIndex()
        if 0 <= k < len(self._classes):
            self.export_requested.emit(self._classes[k].number)

    def _update_controls(self) -> None:
        sel = self._selection
        self.clear_button.setEnabled(sel is not None)
        self.keep_button.setEnabled(sel is not None)
        self.keep_button.setText("Keep as class" if sel is None else f"Keep as class ({sel.size})")
        for w in (self.class_combo, self.select_class_button, self.export_button):
            w.setEnabled(bool(self._classes))
