"""The Volume Puzzle dock widget (Qt): the main widget and the small widgets it composes.

``VolumePuzzleWidget`` (in ``_main``) is what napari's manifest opens. It owns the
per-layer state (table, result, colours, selection) and the links between its parts:

* ``_source`` - :class:`SourcePanel`: the Labels layer and intensity image choices, the
  attribute table (found, measured or loaded) and its ticks, the custom renderer box;
* ``_auto`` - :class:`AutoPanel`: the Automatic tab (parameter form, preparation table,
  Run, density and embedding plots, peak list, valley colour, alpha(sigma));
* ``_manual`` - :class:`Tab1D` and :class:`Tab2D`: the manual transfer functions;
* ``_select`` - :class:`SelectionPanel`: brushed segments, kept classes, the picked segment;
* ``_jobs`` - :class:`JobPanel`: progress bar, Cancel, status line and the background jobs;
* ``_view`` - :class:`CustomView`: the custom 3D view of the layer, picking and centring;
* ``_points`` - :class:`SegmentLook`: the colours shown with a selection, the plots' points.

Their building blocks: ``_plot`` draws the scatter, density and histogram plots (and takes
their lassos, rectangles and clicks), ``_curve`` the opacity curve editors, ``_forms`` the
magicgui parameter form, ``_prep`` the preparation table, ``_controls`` the small shared
controls. The parts take their option lists from the numeric modules (colormaps from
``transfer.COLORMAPS``, the form's choices from ``auto.params`` and friends) and reach the
main widget only through signals and the callables they are given.
"""

from ._main import SIGMA_POINTS, VolumePuzzleWidget

__all__ = ["SIGMA_POINTS", "VolumePuzzleWidget"]
