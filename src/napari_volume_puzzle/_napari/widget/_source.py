"""The "Source" box of the dock widget: the Labels layer, its attribute table, the ticks.

:class:`SourcePanel` lists the viewer's Labels layers (not the plugin's own view layers)
and Image layers, finds the attribute table of a layer and measures or loads one, and
holds the attribute checklist and the "custom 3D renderer" box. The main widget follows
:attr:`SourcePanel.layer_chosen` and :attr:`SourcePanel.table_loaded`.

The attribute table of a layer is (first found): a table measured or loaded here for the
layer (kept while the layer is listed), ``layer.metadata["segment_table"]`` (stored by the
plugin's table reader, used while ``layer.features`` still holds that table), or
``layer.features`` (napari's convention). The layer's data, features and metadata are only
read.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from qtpy.QtCore import Qt, Signal
from qtpy.QtWidgets import (
    QCheckBox,
    QComboBox,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QWidget,
)

from ..reader import METADATA_KEY
from ._controls import ask_path
from ._jobs import JobPanel

__all__ = ["OWN_TABLE", "TABLE_FILTER", "SourcePanel", "level0"]

#: where a table measured or loaded in the widget comes from, as the table label says
OWN_TABLE = "measured / loaded here"
#: the file dialog's filter for attribute tables
TABLE_FILTER = "Tables (*.csv *.tsv *.parquet *.pq)"


def level0(layer: Any) -> Any:
    """A layer's full-resolution array (level 0 of a multiscale one: data coordinates)."""
    return layer.data[0] if getattr(layer, "multiscale", False) else layer.data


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


class SourcePanel(QGroupBox):
    """The Labels layer and intensity image choices, the attribute table and its ticks.

    Parameters
    ----------
    jobs : JobPanel
        Runs the measurement and shows the messages.

    Attributes
    ----------
    layer_combo, image_combo, measure_button, load_table_button, table_label, attribute_list, renderer_check
        The controls (Qt widgets).

    Signals
    -------
    layer_chosen(object)
        The user chose another Labels layer (None: none left).
    table_loaded(object, str)
        A table measured or loaded here for the chosen layer, and where it comes from.
    attributes_ticked()
        An attribute was ticked or unticked.
    """

    layer_chosen = Signal(object)
    table_loaded = Signal(object, str)
    attributes_ticked = Signal()

    def __init__(self, jobs: JobPanel, parent: QWidget | None = None) -> None:
        super().__init__("Source", parent)
        self._jobs = jobs
        self._layer_choices: list = []
        self._image_choices: list = []
        self._own_tables: dict[int, tuple[Any, Any]] = {}
        form = QFormLayout(self)
        self.layer_combo = QComboBox()
        self.layer_combo.currentIndexChanged.connect(self._on_layer_choice)
        form.addRow("Labels layer", self.layer_combo)
        self.image_combo = QComboBox()
        form.addRow("Intensity image", self.image_combo)
        row = QHBoxLayout()
        self.measure_button = QPushButton("Measure attributes")
        self.measure_button.clicked.connect(self.measure)
        self.load_table_button = QPushButton("Load table...")
        self.load_table_button.clicked.connect(lambda: ask_path(self, self.load_table, save=False, filter=TABLE_FILTER))
        row.addWidget(self.measure_button)
        row.addWidget(self.load_table_button)
        form.addRow(row)
        self.table_label = QLabel("no attribute table")
        self.table_label.setWordWrap(True)
        form.addRow(self.table_label)
        self.attribute_list = QListWidget()
        self.attribute_list.setMaximumHeight(110)
        self.attribute_list.itemChanged.connect(lambda _item: self.attributes_ticked.emit())
        form.addRow("Attributes", self.attribute_list)
        row = QHBoxLayout()
        all_button, none_button = QPushButton("All"), QPushButton("None")
        all_button.clicked.connect(lambda: self.check_all(True))
        none_button.clicked.connect(lambda: self.check_all(False))
        row.addWidget(all_button)
        row.addWidget(none_button)
        form.addRow(row)
        self.renderer_check = QCheckBox("custom 3D renderer")
        self.renderer_check.setToolTip(
            "In 3D, show the layer with the plugin's label-volume ray caster, prepared in the "
            "background (napari's Labels rendering meanwhile, and on failure)"
        )
        self.renderer_check.setChecked(True)  # on by default: it takes over once the viewer is 3D
        form.addRow(self.renderer_check)

    # ------------------------------------------------------------------ layers
    def refresh(
        self,
        layers: Iterable[Any],
        current: Any = None,
        active: Any = None,
        own: Callable[[Any], bool] = lambda layer: False,
    ) -> tuple[bool, Any]:
        """List the Labels layers of ``layers`` (but the plugin's ``own`` ones) and the Image
        layers, emitting nothing.

        Returns whether the Labels layers changed and, if so, the one to colour now:
        ``current`` if still listed, else ``active`` if it is listed, else the last one
        (None when there is none).
        """
        from napari.layers import Image, Labels

        layers = list(layers)
        labels = [ly for ly in layers if isinstance(ly, Labels) and not own(ly)]
        images = [ly for ly in layers if isinstance(ly, Image)]
        changed, chosen = False, None
        if [id(x) for x in labels] != [id(x) for x in self._layer_choices]:
            self._layer_choices = labels
            self.layer_combo.blockSignals(True)
            self.layer_combo.clear()
            self.layer_combo.addItems([ly.name for ly in labels])
            keep = next((i for i, ly in enumerate(labels) if ly is current), None)
            if keep is None and labels:
                keep = next((i for i, ly in enumerate(labels) if ly is active), len(labels) - 1)
            self.layer_combo.setCurrentIndex(-1 if keep is None else keep)
            self.layer_combo.blockSignals(False)
            changed, chosen = True, None if keep is None else labels[keep]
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
        return changed, chosen

    @property
    def layer(self) -> Any:
        """The Labels layer chosen (or None)."""
        i = self.layer_combo.currentIndex()
        return self._layer_choices[i] if 0 <= i < len(self._layer_choices) else None

    @property
    def image_layer(self) -> Any:
        """The intensity image chosen for measuring (or None)."""
        i = self.image_combo.currentIndex() - 1
        return self._image_choices[i] if 0 <= i < len(self._image_choices) else None

    def select_layer(self, layer: Any) -> None:
        """Choose ``layer`` (a listed Labels layer); :attr:`layer_chosen` follows if it was
        not chosen yet."""
        for i, ly in enumerate(self._layer_choices):
            if ly is layer:
                self.layer_combo.setCurrentIndex(i)
                return
        raise ValueError(f"layer {getattr(layer, 'name', layer)!r} is not a Labels layer of the viewer")

    def _on_layer_choice(self, index: int) -> None:
        self.layer_chosen.emit(self._layer_choices[index] if 0 <= index < len(self._layer_choices) else None)

    # ------------------------------------------------------------------ tables
    def _with_table_warnings(self, fn: Callable, *args: Any, **kw: Any) -> Any:
        """Run ``fn``; SegmentTableWarnings it emits become warning notifications."""
        from ...data.table import SegmentTableWarning

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SegmentTableWarning)
            out = fn(*args, **kw)
        self._jobs.show_warnings(caught)
        return out

    def table_of(self, layer: Any) -> tuple[Any, str]:
        """The attribute table of ``layer`` and where it comes from (``(None, "")``: none,
        or an error notification said why)."""
        if layer is None:
            return None, ""
        own = self._own_tables.get(id(layer))
        if own is not None and own[0] is layer:
            return own[1], OWN_TABLE
        found = self._jobs.guard(f"Attribute table of {layer.name!r}", self._table_from_layer, layer)
        return found if found is not None else (None, "")

    def forget_table(self, layer: Any) -> None:
        """Forget the table measured or loaded here for ``layer`` (its features changed)."""
        self._own_tables.pop(id(layer), None)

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

    def _keep_table(self, layer: Any, table: Any) -> None:
        self._own_tables[id(layer)] = (layer, table)
        self.table_loaded.emit(table, OWN_TABLE)

    def load_table(self, path: str) -> None:
        """Read a CSV / Parquet table, align it to the chosen layer's segments and use it."""
        layer = self.layer
        if layer is None:
            self._jobs.notify("error", "Load table: no Labels layer selected")
            return
        from ...data.table import read_table

        table = self._jobs.guard("Load table", self._with_table_warnings, read_table, path, np.asarray(level0(layer)))
        if table is None:
            return
        self._keep_table(layer, table)
        self._jobs.show_status(f"table loaded: {len(table)} segments")

    def measure(self) -> None:
        """Measure the segments of the chosen layer (optionally with the intensity image) in
        a worker; the table is used when it arrives (if the layer is still chosen)."""
        jobs = self._jobs
        if jobs.refuse_if_busy():
            return
        layer = self.layer
        if layer is None:
            jobs.notify("error", "Measure attributes: no Labels layer selected")
            return
        data = level0(layer)
        if data.ndim not in (2, 3):
            jobs.notify("error", f"Measure attributes: the Labels layer must be 2D or 3D, it is {data.ndim}D")
            return
        image = None
        img_layer = self.image_layer
        if img_layer is not None:
            image = level0(img_layer)
            if tuple(image.shape) != tuple(data.shape):
                jobs.notify(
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
            # a lazy (dask) layer is measured block by block, a step each: a Cancel acts between blocks
            return measure_segments(
                data,
                image=image,
                spacing=spacing,
                unit=unit,
                progress=lambda done, total: progress("measure", 0.1 + 0.9 * done / total),
            )

        def done(df: Any) -> None:
            from ...data.table import SegmentTable

            if self.layer is not layer:
                return
            table = jobs.guard("Measure attributes", self._with_table_warnings, SegmentTable.from_dataframe, df)
            if table is None:
                return
            self._keep_table(layer, table)
            jobs.show_status(f"measured {len(table)} segments")
            jobs.progress.setValue(100)

        jobs.start(job, done, "Measure attributes", kept="the attribute table is unchanged")

    def set_busy(self, busy: bool) -> None:
        """No measuring while a job runs."""
        self.measure_button.setEnabled(not busy)

    # ------------------------------------------------------------------ attributes
    def show_table(self, table: Any, source: str, has_layer: bool = True) -> None:
        """List the attributes of ``table`` (all ticked) and say where it comes from; emits
        nothing."""
        self.attribute_list.clear()
        names_numeric = [] if table is None else list(table.numeric_columns)
        names_cat = [] if table is None else list(table.categorical_columns)
        for name, kind in [(n, "") for n in names_numeric] + [(n, " (categorical)") for n in names_cat]:
            item = QListWidgetItem(name + kind)  # ticked before it is listed: no itemChanged
            item.setData(Qt.ItemDataRole.UserRole, name)
            item.setFlags(item.flags() | Qt.ItemFlag.ItemIsUserCheckable)
            item.setCheckState(Qt.CheckState.Checked)
            self.attribute_list.addItem(item)
        if table is None:
            self.table_label.setText(
                "no attribute table: measure the segments or load a table" if has_layer else "no Labels layer"
            )
        else:
            self.table_label.setText(
                f"{len(table)} segments, {len(names_numeric)} numeric and "
                f"{len(names_cat)} categorical attributes ({source})"
            )

    def _attribute_items(self) -> list[Any]:
        items = (self.attribute_list.item(i) for i in range(self.attribute_list.count()))
        return [item for item in items if item is not None]

    def selected_attributes(self) -> list[str]:
        """Names of the ticked attributes, in table order."""
        return [
            item.data(Qt.ItemDataRole.UserRole)
            for item in self._attribute_items()
            if item.checkState() == Qt.CheckState.Checked
        ]

    def set_attributes(self, names: list[str]) -> None:
        """Tick exactly the attributes in ``names``."""
        wanted = set(names)
        for item in self._attribute_items():
            on = item.data(Qt.ItemDataRole.UserRole) in wanted
            item.setCheckState(Qt.CheckState.Checked if on else Qt.CheckState.Unchecked)

    def check_all(self, on: bool) -> None:
        """Tick (or untick) every attribute."""
        for item in self._attribute_items():
            item.setCheckState(Qt.CheckState.Checked if on else Qt.CheckState.Unchecked)
