"""The layer controls napari shows for a puzzle layer: the ones that act on its 3D view.

napari's Labels controls offer, in 3D, a rendering mode (``iso_categorical`` /
``translucent``) and an iso-gradient mode; neither reaches the custom node. For a
:class:`~napari_volume_puzzle._napari.puzzle_layer.PuzzleLabels` layer, while its custom
node draws, those two rows are hidden and the node's own settings are shown instead:

* **rendering**: translucent, translucent shaded, first hit (``puzzle_mode`` and
  ``puzzle_shading``: first hit always shades);
* **level, per**: the level, auto, 0, 1, ... (``puzzle_level``, a forced mixture level),
  and what the opacity is per, voxel or volume (``puzzle_opacity_unit``).

The outline (``puzzle_outline``) is the layer's and the handle's, not a row here. Two
narrow rows in place of napari's two keep the panel's size (and the canvas's) when the
view takes over. A physical opacity thickness set from a script shows as its number and
can be chosen again. The rows follow the layer (a change from a script shows here) and
napari's own rows come back in 2D or when napari's rendering took the layer over. The
private napari access (the controls class and its registry) is in ``_private``.
"""

from __future__ import annotations

from typing import Any

from ..render._limits import OPACITY_UNITS
from . import _private

__all__ = ["puzzle_labels_controls"]

_CLASS: type | None = None

#: how many forced levels the level row offers (the view clamps to the uploaded ones)
MAX_LEVEL_CHOICE = 6

#: the rendering row: its choices -> (puzzle_mode, puzzle_shading; None: left as it is)
RENDERINGS: dict[str, tuple[str, str | None]] = {
    "translucent": ("translucent", "none"),
    "translucent shaded": ("translucent", "boundary"),
    "first hit": ("first_hit", None),
}


def _rendering_of(layer: Any) -> tuple[str, str | None]:
    if layer.puzzle_mode == "first_hit":
        return ("first_hit", None)
    return ("translucent", layer.puzzle_shading)


def puzzle_labels_controls() -> type:
    """A subclass of napari's Labels controls with the puzzle view's rows (made once)."""
    global _CLASS
    if _CLASS is not None:
        return _CLASS
    from qtpy.QtWidgets import QComboBox, QHBoxLayout, QLabel, QWidget

    base = _private.labels_controls_class()

    class QtPuzzleLabelsControls(base):  # type: ignore[misc, valid-type]
        layer: Any

        def __init__(self, layer: Any) -> None:
            super().__init__(layer)
            self.puzzle_render_combo = QComboBox()
            self.puzzle_render_combo.addItems(list(RENDERINGS))
            self.puzzle_level_combo = QComboBox()
            self.puzzle_level_combo.addItems(["auto", *(str(k) for k in range(MAX_LEVEL_CHOICE + 1))])
            self.puzzle_unit_combo = QComboBox()
            self.puzzle_unit_combo.addItems(list(OPACITY_UNITS))
            self.puzzle_render_combo.setToolTip(
                "translucent: colours accumulate along the ray (shaded: lit by each segment's boundary); "
                "first hit: the first visible surface"
            )
            self.puzzle_level_combo.setToolTip("mixture level: auto from the screen footprint, or forced")
            self.puzzle_unit_combo.setToolTip(
                "what a segment's opacity is per: one voxel, or an eighth of the volume's largest extent"
            )
            pair = QWidget()  # level and unit share a row: two rows in place of napari's two
            box = QHBoxLayout(pair)
            box.setContentsMargins(0, 0, 0, 0)
            box.setSpacing(2)
            box.addWidget(self.puzzle_level_combo)
            box.addWidget(self.puzzle_unit_combo)
            self._puzzle_rows: list[tuple[QLabel, Any]] = []
            for text, widget in (("rendering:", self.puzzle_render_combo), ("level, per:", pair)):
                label = QLabel(text)
                self.layout().addRow(label, widget)
                self._puzzle_rows.append((label, widget))
            self._puzzle_sync()
            self.puzzle_render_combo.currentTextChanged.connect(self._puzzle_set_rendering)
            self.puzzle_level_combo.currentTextChanged.connect(self._puzzle_set_level)
            self.puzzle_unit_combo.currentTextChanged.connect(self._puzzle_set_unit)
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
            rendering = next(k for k, v in RENDERINGS.items() if v == _rendering_of(layer))
            for widget, value in (
                (self.puzzle_render_combo, rendering),
                (self.puzzle_level_combo, level_text),
                (self.puzzle_unit_combo, unit_text),
            ):
                widget.blockSignals(True)
                widget.setCurrentText(value)
                widget.blockSignals(False)
            self._puzzle_show_rows()

        # -- the rows -> the layer
        def _puzzle_set_rendering(self, text: str) -> None:
            mode, shading = RENDERINGS[text]
            if shading is not None:
                self.layer.puzzle_shading = shading
            self.layer.puzzle_mode = mode

        def _puzzle_set_level(self, text: str) -> None:
            self.layer.puzzle_level = None if text == "auto" else int(text)

        def _puzzle_set_unit(self, text: str) -> None:
            self.layer.puzzle_opacity_unit = text if text in OPACITY_UNITS else float(text)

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
