"""The automatic tab's attribute preparation table: one row per attribute considered.

Each row shows what :func:`~napari_volume_puzzle.data.prepare.prepare_attributes` decided
(used or not, the transform formula as applied to ``x``, the scaling, and why: the reason is a column and
every cell's tooltip) and offers a transform and a scaling choice per numeric attribute,
which the widget turns into ``AutoParams.transforms`` and ``AutoParams.scalings``.

The choices are text cells that open a combo box when clicked (an item delegate): a combo
widget in every row cost napari's style sheet about 3 ms each, 100 ms for a table of 25
attributes each time a Run showed its result.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from qtpy.QtCore import Qt, Signal
from qtpy.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QHeaderView,
    QLabel,
    QStyledItemDelegate,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from ._forms import _scaling_label

__all__ = ["COLUMNS", "PreparationRow", "PreparationView", "rows_from_preparation", "rows_pending"]

#: the table's columns, in order
COLUMNS: tuple[str, ...] = ("Attribute", "Used", "Transform", "Formula", "Scale as", "Scaling", "Reason")

#: column of each choice combo, by kind
_CHOICE_COLUMN = {"transform": COLUMNS.index("Transform"), "scaling": COLUMNS.index("Scale as")}
_KIND_OF_COLUMN = {c: kind for kind, c in _CHOICE_COLUMN.items()}
_HINTS = {"transform": "auto: log/asinh of a heavy tail", "scaling": "auto: robust where outliers dominate"}


@dataclass(frozen=True)
class PreparationRow:
    """One row: ``choice`` is the transform asked for and ``scale_choice`` the scaling
    (both None for a categorical attribute; a scaling asked for may be ``"none"``);
    ``used`` None while the decision is not known yet."""

    name: str
    choice: str | None
    used: bool | None = None
    formula: str = ""
    scaling: str = ""
    reason: str = ""
    scale_choice: str | None = None


def rows_from_preparation(
    prep: object, choice_of: dict[str, str], numeric: Iterable[str], scale_of: dict[str, str | None] | None = None
) -> list[PreparationRow]:
    """Rows of a :class:`~napari_volume_puzzle.data.prepare.Preparation`; ``choice_of``
    and ``scale_of`` map every numeric attribute to its transform and scaling choice."""
    num = set(numeric)
    scale_of = scale_of or {}
    rows = []
    for d in getattr(prep, "decisions", ()):
        rows.append(
            PreparationRow(
                d.name,
                choice_of.get(d.name, "auto") if d.name in num else None,
                bool(d.used),
                d.formula if d.used and d.name in num else "",
                d.scaling,
                d.reason,
                _scaling_label(scale_of.get(d.name, "auto")) if d.name in num else None,
            )
        )
    return rows


def rows_pending(
    names: Sequence[str],
    choice_of: dict[str, str],
    numeric: Iterable[str],
    reason: str,
    scale_of: dict[str, str | None] | None = None,
) -> list[PreparationRow]:
    """Rows of attributes whose decisions are not known (yet): only the choices."""
    num = set(numeric)
    scale_of = scale_of or {}
    return [
        PreparationRow(
            n,
            choice_of.get(n, "auto") if n in num else None,
            None,
            "",
            "",
            reason,
            _scaling_label(scale_of.get(n, "auto")) if n in num else None,
        )
        for n in names
    ]


class _ChoiceDelegate(QStyledItemDelegate):
    """A combo box over the options of its column, opened on a choice cell; a pick is
    written to the cell and reported to the view at once."""

    def __init__(self, view: PreparationView) -> None:
        super().__init__(view.table)
        self._view = view

    def createEditor(self, parent: Any, option: Any, index: Any) -> QComboBox:
        combo = QComboBox(parent)
        combo.addItems(self._view._options_of(index.column()))
        combo.setToolTip(str(index.data(Qt.ItemDataRole.ToolTipRole) or ""))
        combo.currentTextChanged.connect(lambda _text, c=combo: self.commitData.emit(c))
        return combo

    def setEditorData(self, editor: Any, index: Any) -> None:
        editor.blockSignals(True)  # showing the cell's value is not a pick
        editor.setCurrentText(str(index.data() or ""))
        editor.blockSignals(False)

    def setModelData(self, editor: Any, model: Any, index: Any) -> None:
        value = editor.currentText()
        if value and value != index.data():
            model.setData(index, value)
            self._view._picked(index.row(), index.column(), value)


class PreparationView(QWidget):
    """A title, a note line and the table of :class:`PreparationRow`.

    Signals: ``transform_chosen(name, kind)`` and ``scaling_chosen(name, kind)`` (the
    label: ``"none"`` for no scaling) when the user picks one in a row.
    """

    transform_chosen = Signal(str, str)
    scaling_chosen = Signal(str, str)

    def __init__(
        self, transforms: Sequence[str], scalings: Sequence[str | None] = (), parent: QWidget | None = None
    ) -> None:
        super().__init__(parent)
        self._transforms = list(transforms)
        self._scalings = [_scaling_label(x) for x in scalings]
        self._rows: list[PreparationRow] = []
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.title = QLabel("Preparation")
        lay.addWidget(self.title)
        self.table = QTableWidget(0, len(COLUMNS))
        self.table.setHorizontalHeaderLabels(list(COLUMNS))
        vheader = self.table.verticalHeader()
        if vheader is not None:
            vheader.setVisible(False)
        # only the choice cells are editable (their items' flags): a click opens the combo
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.AllEditTriggers)
        self._delegate = _ChoiceDelegate(self)
        for c in _CHOICE_COLUMN.values():
            self.table.setItemDelegateForColumn(c, self._delegate)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.NoSelection)
        self.table.setWordWrap(False)
        header = self.table.horizontalHeader()
        if header is not None:
            for c in range(len(COLUMNS) - 1):
                header.setSectionResizeMode(c, QHeaderView.ResizeMode.ResizeToContents)
            header.setStretchLastSection(True)
        self.table.setMinimumHeight(110)
        self.table.setMaximumHeight(190)
        lay.addWidget(self.table)
        self.note = QLabel("")
        self.note.setWordWrap(True)
        lay.addWidget(self.note)

    # ------------------------------------------------------------------ content
    def show_rows(self, rows: Sequence[PreparationRow], title: str, note: str = "", warn: bool = False) -> None:
        """Replace the rows (a transform combo per numeric attribute) and the texts."""
        self._rows = list(rows)
        self.title.setText(title)
        self.note.setText(note)
        self.note.setStyleSheet("color: #f0c674;" if warn and note else "")
        t = self.table
        # one layout pass for the whole fill (the header sizes columns to their contents)
        t.setUpdatesEnabled(False)
        header = t.horizontalHeader()
        modes = []
        if header is not None:
            modes = [header.sectionResizeMode(c) for c in range(len(COLUMNS))]
            for c in range(len(COLUMNS)):
                header.setSectionResizeMode(c, QHeaderView.ResizeMode.Fixed)
        try:
            self._fill(rows)
        finally:
            if header is not None:
                for c, mode in enumerate(modes):
                    header.setSectionResizeMode(c, mode)
            t.setUpdatesEnabled(True)

    def _fill(self, rows: Sequence[PreparationRow]) -> None:
        t = self.table
        for r in range(t.rowCount()):  # an open combo shows another row's choice after this
            for c in _CHOICE_COLUMN.values():
                item = t.item(r, c)
                if item is not None and t.isPersistentEditorOpen(item):
                    t.closePersistentEditor(item)
        t.setRowCount(len(rows))
        for r, row in enumerate(rows):
            used = "" if row.used is None else ("yes" if row.used else "no")
            texts = (row.name, used, row.choice, row.formula, row.scale_choice, row.scaling, row.reason)
            for c, text in enumerate(texts):
                kind = _KIND_OF_COLUMN.get(c)
                editable = kind is not None and text is not None and bool(self._options_of(c))
                item = t.item(r, c)
                if item is None:
                    item = QTableWidgetItem()
                    t.setItem(r, c, item)
                item.setText(text if text is not None else "-" if kind is not None else "")
                flags = Qt.ItemFlag.ItemIsEnabled | (
                    Qt.ItemFlag.ItemIsEditable if editable else Qt.ItemFlag.NoItemFlags
                )
                item.setFlags(flags)
                hint = _HINTS.get(kind or "", "")
                item.setToolTip(f"{kind} of {row.name} ({hint}); click to choose" if editable else row.reason)

    def _options_of(self, column: int) -> list[str]:
        return self._transforms if _KIND_OF_COLUMN.get(column) == "transform" else self._scalings

    def _picked(self, r: int, column: int, value: str) -> None:
        """A choice made in the combo of row ``r`` (the delegate wrote it to the cell)."""
        if not 0 <= r < len(self._rows):
            return
        signal = self.transform_chosen if _KIND_OF_COLUMN.get(column) == "transform" else self.scaling_chosen
        signal.emit(self._rows[r].name, value)

    def clear_rows(self, title: str = "Preparation", note: str = "") -> None:
        self.show_rows([], title, note)

    # ------------------------------------------------------------------ reading back
    @property
    def rows(self) -> list[PreparationRow]:
        """The rows shown."""
        return list(self._rows)

    def row_of(self, name: str) -> int:
        for r, row in enumerate(self._rows):
            if row.name == name:
                return r
        raise KeyError(name)

    def cell(self, name: str, column: str) -> str:
        """The text of ``column`` (one of :data:`COLUMNS`) in the row of attribute ``name``
        (the Transform and Scale as columns: the choice)."""
        item = self.table.item(self.row_of(name), COLUMNS.index(column))
        return "" if item is None else item.text()

    def _combo(self, name: str, column: str) -> QComboBox | None:
        item = self.table.item(self.row_of(name), COLUMNS.index(column))
        if item is None or not item.flags() & Qt.ItemFlag.ItemIsEditable:
            return None
        self.table.openPersistentEditor(item)
        w = self.table.indexWidget(self.table.indexFromItem(item))
        return w if isinstance(w, QComboBox) else None

    def transform_combo(self, name: str) -> QComboBox | None:
        """The combo of attribute ``name``'s transform, opened as a click opens it (None
        for a categorical attribute): a choice in it is the user's."""
        return self._combo(name, "Transform")

    def scaling_combo(self, name: str) -> QComboBox | None:
        """The combo of attribute ``name``'s scaling, opened as a click opens it (None for a
        categorical attribute)."""
        return self._combo(name, "Scale as")
