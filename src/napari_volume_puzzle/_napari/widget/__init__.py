"""The Volume Puzzle dock widget (Qt): the main widget and its plot canvas.

``VolumePuzzleWidget`` (in ``_main``) is what napari's manifest opens. Its parts:
``_plot`` draws the scatter, density and histogram plots (and takes their lassos,
rectangles and clicks), ``_curve`` the opacity curve editors, ``_select`` the selection
panel, ``_forms`` the magicgui parameter form, ``_prep`` the preparation table.
"""

from ._main import SIGMA_POINTS, VolumePuzzleWidget

__all__ = ["SIGMA_POINTS", "VolumePuzzleWidget"]
