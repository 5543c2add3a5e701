"""The automatic tab's attribute preparation table: one row per attribute considered.

Each row shows what :func:`~napari_volume_puzzle.data.prepare.prepare_attributes` decided
(used or not, the transform formula as applied to ``x``, the scaling, and why: the reason is a column and
every cell's tooltip) and offers a transform and a scaling choice per numeric attribute,
which the widget turns into ``AutoParams.transforms`` and ``AutoParams.scalings``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from qtpy.QtCore import Signal
from qtpy.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QHeaderView,
    QLabel,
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
_CHOICE_COLUMN = {"transform": 2, "scaling": 4}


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
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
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
        # one layout pass for the whole fill (the header sizes columns to their contents),
        # and the combos of a row that keeps its attribute and options are kept: a Run
        # that shows the same attributes again changes texts and choices only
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
        t.setRowCount(len(rows))
        for r, row in enumerate(rows):
            used = "" if row.used is None else ("yes" if row.used else "no")
            texts = (row.name, used, "", row.formula, "", row.scaling, row.reason)
            for c, text in enumerate(texts):
                item = t.item(r, c)
                if item is None:
                    item = QTableWidgetItem(text)
                    t.setItem(r, c, item)
                else:
                    item.setText(text)
                item.setToolTip(row.reason)
            choices = (
                ("transform", row.choice, self._transforms, self.transform_chosen, "auto: log/asinh of a heavy tail"),
                (
                    "scaling",
                    row.scale_choice,
                    self._scalings,
                    self.scaling_chosen,
                    "auto: robust where outliers dominate",
                ),
            )
            for kind, chosen, options, signal, hint in choices:
                c = _CHOICE_COLUMN[kind]
                if chosen is None or not options:
                    t.removeCellWidget(r, c)
                    t.item(r, c).setText("-")  # type: ignore[union-attr]
                    continue
                tip = f"{kind} of {row.name} ({hint})"
                old = t.cellWidget(r, c)
                if (
                    isinstance(old, QComboBox)
                    and old.toolTip() == tip
                    and [old.itemText(i) for i in range(old.count())] == list(options)
                ):
                    old.blockSignals(True)  # the row's attribute and options: only the choice
                    old.setCurrentText(chosen)
                    old.blockSignals(False)
                    continue
                combo = QComboBox()
                combo.addItems(options)
                combo.setCurrentText(chosen)
                combo.setToolTip(tip)
                combo.currentTextChanged.connect(lambda value, name=row.name, sig=signal: sig.emit(name, value))
                t.setCellWidget(r, c, combo)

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
        (the Transform column: the choice of its combo)."""
        r, c = self.row_of(name), COLUMNS.index(column)
        combo = self.table.cellWidget(r, c)
        if isinstance(combo, QComboBox):
            return combo.currentText()
        item = self.table.item(r, c)
        return "" if item is None else item.text()

    def transform_combo(self, name: str) -> QComboBox | None:
        """The transform choice of attribute ``name`` (None for a categorical one)."""
        w = self.table.cellWidget(self.row_of(name), COLUMNS.index("Transform"))
        return w if isinstance(w, QComboBox) else None

    def scaling_combo(self, name: str) -> QComboBox | None:
        """The scaling choice of attribute ``name`` (None for a categorical one)."""
        w = self.table.cellWidget(self.row_of(name), COLUMNS.index("Scale as"))
        return w if isinstance(w, QComboBox) else None
