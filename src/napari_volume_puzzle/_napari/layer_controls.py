"""The layer controls napari shows for a puzzle layer: the ones that act on its 3D view.

napari's Labels controls offer, in 3D, a rendering mode (``iso_categorical`` /
``translucent``) and an iso-gradient mode; neither reaches the custom node. For a
:class:`~napari_volume_puzzle._napari.puzzle_layer.PuzzleLabels` layer, while its custom
node draws, those two rows are hidden and the node's own settings are shown instead:

==============  ===========================================  ==========================
row             choices                                      layer property
==============  ===========================================  ==========================
3D mode         translucent, first_hit                       ``puzzle_mode``
3D level        auto, 0, 1, ... (the uploaded levels)         ``puzzle_level``
opacity per     voxel, volume                                ``puzzle_opacity_unit``
shading         none, boundary                               ``puzzle_shading``
outline         on / off                                     ``puzzle_outline``
==============  ===========================================  ==========================

A physical opacity thickness set from a script shows as its number and can be chosen
again. The rows follow the layer (a change from a script shows here) and napari's own rows
come back in 2D or when napari's rendering took the layer over. The private napari
access (the controls class and its registry) is in ``_private``.
"""

from __future__ import annotations

from typing import Any

from ..render._limits import MODES, OPACITY_UNITS, SHADINGS
from . import _private

__all__ = ["puzzle_labels_controls"]

_CLASS: type | None = None

#: how many forced levels the level row offers (the view clamps to the uploaded ones)
MAX_LEVEL_CHOICE = 6


def puzzle_labels_controls() -> type:
    """A subclass of napari's Labels controls with the puzzle view's rows (made once)."""
    global _CLASS
    if _CLASS is not None:
        return _CLASS
    from qtpy.QtWidgets import QCheckBox, QComboBox, QLabel

    base = _private.labels_controls_class()

    class QtPuzzleLabelsControls(base):  # type: ignore[misc, valid-type]
        layer: Any

        def __init__(self, layer: Any) -> None:
            super().__init__(layer)
            self.puzzle_mode_combo = QComboBox()
            self.puzzle_mode_combo.addItems(list(MODES))
            self.puzzle_level_combo = QComboBox()
            self.puzzle_level_combo.addItems(["auto", *(str(k) for k in range(MAX_LEVEL_CHOICE + 1))])
            self.puzzle_unit_combo = QComboBox()
            self.puzzle_unit_combo.addItems(list(OPACITY_UNITS))
            self.puzzle_shading_combo = QComboBox()
            self.puzzle_shading_combo.addItems(list(SHADINGS))
            self.puzzle_outline_check = QCheckBox()
            self.puzzle_mode_combo.setToolTip("translucent: colours accumulate along the ray; first_hit: surfaces")
            self.puzzle_level_combo.setToolTip("mixture level: auto from the screen footprint, or forced")
            self.puzzle_unit_combo.setToolTip(
                "what a segment's opacity is per: one voxel, or an eighth of the volume's largest extent"
            )
            self.puzzle_shading_combo.setToolTip("translucent: flat colours, or lit by each segment's boundary")
            self.puzzle_outline_check.setToolTip("darken samples next to another segment")
            self._puzzle_rows: list[tuple[QLabel, Any]] = []
            for text, widget in (
                ("3D mode:", self.puzzle_mode_combo),
                ("3D level:", self.puzzle_level_combo),
                ("opacity per:", self.puzzle_unit_combo),
                ("shading:", self.puzzle_shading_combo),
                ("outline:", self.puzzle_outline_check),
            ):
                label = QLabel(text)
                self.layout().addRow(label, widget)
                self._puzzle_rows.append((label, widget))
            self._puzzle_sync()
            self.puzzle_mode_combo.currentTextChanged.connect(self._puzzle_set_mode)
            self.puzzle_level_combo.currentTextChanged.connect(self._puzzle_set_level)
            self.puzzle_unit_combo.currentTextChanged.connect(self._puzzle_set_unit)
            self.puzzle_shading_combo.currentTextChanged.connect(self._puzzle_set_shading)
            self.puzzle_outline_check.toggled.connect(self._puzzle_set_outline)
            layer.events.custom_3d.connect(self._puzzle_sync)
            layer.events.custom_3d_failed.connect(self._puzzle_sync)
            self._on_ndisplay_changed()

        # -- the layer -> the rows
        def _puzzle_sync(self, event: Any = None) -> None:
            layer = self.layer
            unit = layer.puzzle_opacity_unit
            unit_text = unit if isinstance(unit, str) else f"{unit:g}"
            if self.puzzle_unit_combo.findText(unit_text) < 0:
                self.puzzle_unit_combo.addItem(unit_text)
            level = layer.puzzle_level
            level_text = "auto" if level is None else str(level)
            if self.puzzle_level_combo.findText(level_text) < 0:
                self.puzzle_level_combo.addItem(level_text)
            for widget, value in (
                (self.puzzle_mode_combo, layer.puzzle_mode),
                (self.puzzle_level_combo, level_text),
                (self.puzzle_unit_combo, unit_text),
                (self.puzzle_shading_combo, layer.puzzle_shading),
            ):
                widget.blockSignals(True)
                widget.setCurrentText(value)
                widget.blockSignals(False)
            self.puzzle_outline_check.blockSignals(True)
            self.puzzle_outline_check.setChecked(bool(layer.puzzle_outline))
            self.puzzle_outline_check.blockSignals(False)
            self._puzzle_show_rows()

        # -- the rows -> the layer
        def _puzzle_set_mode(self, text: str) -> None:
            self.layer.puzzle_mode = text

        def _puzzle_set_level(self, text: str) -> None:
            self.layer.puzzle_level = None if text == "auto" else int(text)

        def _puzzle_set_unit(self, text: str) -> None:
            self.layer.puzzle_opacity_unit = text if text in OPACITY_UNITS else float(text)

        def _puzzle_set_shading(self, text: str) -> None:
            self.layer.puzzle_shading = text

        def _puzzle_set_outline(self, on: bool) -> None:
            self.layer.puzzle_outline = bool(on)

        # -- which rows show
        def _puzzle_custom(self) -> bool:
            return self.ndisplay == 3 and self.layer._custom_3d_draws()

        def _puzzle_show_rows(self) -> None:
            custom = self._puzzle_custom()
            for label, widget in getattr(self, "_puzzle_rows", ()):
                label.setVisible(custom)
                widget.setVisible(custom)
            render = getattr(self, "_render_control", None)
            if render is not None and custom:
                render._on_display_change_hide()  # napari's 3D rendering rows do not act on the node

        def _on_ndisplay_changed(self) -> None:
            super()._on_ndisplay_changed()
            self._puzzle_show_rows()

    QtPuzzleLabelsControls.__name__ = QtPuzzleLabelsControls.__qualname__ = "QtPuzzleLabelsControls"
    _CLASS = QtPuzzleLabelsControls
    return QtPuzzleLabelsControls
