"""The pattern finder's box on the Automatic tab: Find patterns, the list of what it found.

:class:`PatternPanel` shows the patterns of :func:`~napari_volume_puzzle.auto.patterns.find_patterns`,
best first, each as a small picture of its 3D recolouring (its most coherent peak in its
colour, the other segments faint, seen along z:
:func:`~napari_volume_puzzle.render.reference.thumbnail`), its score and its attributes.
It computes nothing: the main widget runs the search in a worker and applies the pattern
chosen (a double-click, Enter, or *Apply*).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from qtpy.QtCore import QSize, Signal
from qtpy.QtGui import QIcon, QImage, QPixmap
from qtpy.QtWidgets import QHBoxLayout, QLabel, QListWidget, QListWidgetItem, QPushButton, QVBoxLayout, QWidget

__all__ = ["CONTEXT_DIM", "PATTERNS_SHOWN", "THUMBNAIL_SIZE", "PatternPanel", "pattern_colors"]

#: patterns the search returns and the list shows
PATTERNS_SHOWN = 6
#: longest side of a picture, in samples of the volume (and pixels)
THUMBNAIL_SIZE = 72
#: opacity factor of the segments outside the highlighted peak in a picture
CONTEXT_DIM = 0.03


def pattern_colors(pattern: Any) -> np.ndarray:
    """``(n, 4)`` the colours of a picture: the result's, the segments outside the pattern's
    peak at :data:`CONTEXT_DIM` times their opacity."""
    res = pattern.result
    rgba = np.array(res.rgba, dtype=np.float32, copy=True)
    rgba[res.peak != pattern.peak, 3] *= CONTEXT_DIM
    return rgba


def _icon(rgb: np.ndarray) -> QIcon:
    h, w = rgb.shape[:2]
    data = np.ascontiguousarray(rgb[..., :3], dtype=np.uint8)
    image = QImage(data.tobytes(), w, h, 3 * w, QImage.Format.Format_RGB888).copy()  # owns its pixels
    return QIcon(QPixmap.fromImage(image))


def describe(pattern: Any) -> str:
    """One line of the list: score, peaks and attributes."""
    return f"z = {pattern.score:.1f}, {pattern.result.n_peaks} peaks: {', '.join(pattern.attributes)}"


class PatternPanel(QWidget):
    """Find patterns, the list of patterns found and Apply.

    Attributes
    ----------
    find_button, pattern_list, apply_button, summary
        The Qt widgets.
    patterns : list
        The patterns the list shows (``find_patterns`` objects), best first.

    Signals
    -------
    find_wanted()
        *Find patterns* was clicked.
    chosen(int)
        A pattern was chosen (double-click, Enter or *Apply*): its row.
    """

    find_wanted = Signal()
    chosen = Signal(int)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        row = QHBoxLayout()
        self.find_button = QPushButton("Find patterns")
        self.find_button.setToolTip(
            "Search the checked attributes' subsets for the transfer function whose peaks are the most "
            "spatially coherent (segments of a peak next to each other, beyond chance); runs in the background"
        )
        self.find_button.clicked.connect(self.find_wanted.emit)
        self.apply_button = QPushButton("Apply")
        self.apply_button.setToolTip("Use the chosen pattern: its attributes and its result")
        self.apply_button.clicked.connect(self._apply_current)
        row.addWidget(self.find_button)
        row.addWidget(self.apply_button)
        lay.addLayout(row)
        self.summary = QLabel("")
        self.summary.setWordWrap(True)
        lay.addWidget(self.summary)
        self.pattern_list = QListWidget()
        self.pattern_list.setIconSize(QSize(THUMBNAIL_SIZE, THUMBNAIL_SIZE))
        self.pattern_list.setWordWrap(True)
        self.pattern_list.itemActivated.connect(lambda item: self.chosen.emit(self.pattern_list.row(item)))
        self.pattern_list.currentRowChanged.connect(lambda _: self._update_buttons())
        lay.addWidget(self.pattern_list)
        self.patterns: list[Any] = []
        self.show_patterns([], [])

    def _apply_current(self) -> None:
        row = self.pattern_list.currentRow()
        if 0 <= row < len(self.patterns):
            self.chosen.emit(row)

    def _update_buttons(self, busy: bool = False) -> None:
        self.find_button.setEnabled(not busy)
        self.apply_button.setEnabled(not busy and self.pattern_list.currentRow() >= 0)

    def set_busy(self, busy: bool) -> None:
        """No search and no Apply while a job runs."""
        self._update_buttons(busy)

    def show_patterns(self, patterns: Sequence[Any], pictures: Sequence[np.ndarray], summary: str = "") -> None:
        """List ``patterns`` (best first) with their ``pictures`` (``(H, W, 3)`` uint8 each)."""
        self.patterns = list(patterns)
        self.pattern_list.clear()
        for i, (p, rgb) in enumerate(zip(self.patterns, pictures, strict=True)):
            item = QListWidgetItem(_icon(rgb), f"{i + 1}. {describe(p)}")
            chance = "" if p.coherence.p_value is None else f", p = {p.coherence.p_value:.3g}"
            item.setToolTip(
                f"coherence z = {p.score:.2f}{chance} (excess over chance {p.coherence.excess:.3f}, "
                f"{p.coherence.edges} neighbour pairs); highlighted: peak {p.peak}"
            )
            self.pattern_list.addItem(item)
        if self.patterns:
            self.pattern_list.setCurrentRow(0)
        self.pattern_list.setVisible(bool(self.patterns))
        self.pattern_list.setMinimumHeight(min(3, len(self.patterns)) * (THUMBNAIL_SIZE + 6) if self.patterns else 0)
        self.summary.setText(summary)
        self.summary.setVisible(bool(summary))
        self._update_buttons()
