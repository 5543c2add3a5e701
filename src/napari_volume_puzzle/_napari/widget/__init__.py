"""The Volume Puzzle dock widget (Qt): the main widget and its plot canvas.

``VolumePuzzleWidget`` (in ``_main``) is what napari's manifest opens; ``_plot`` draws
its scatter, density and curve plots.
"""

from ._main import RAMP_POINTS, SIGMA_POINTS, VolumePuzzleWidget

__all__ = ["RAMP_POINTS", "SIGMA_POINTS", "VolumePuzzleWidget"]
