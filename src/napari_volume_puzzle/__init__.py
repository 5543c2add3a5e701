"""napari-volume-puzzle: find spatial patterns in segmented volumes with many attributes.

The public scripting API. Everything here is importable without Qt, napari's GUI,
vispy or numba: names are resolved lazily on first access (``lazy_loader``, with the
names in ``__init__.pyi`` so type checkers see them), so ``import napari_volume_puzzle``
is fast and needs no display.

The subpackages follow the data flow of the method:

* :mod:`~napari_volume_puzzle.data`: segment ids, attribute tables, measured attributes,
  synthetic puzzles;
* :mod:`~napari_volume_puzzle.auto`: the automatic transfer function in the paper's stage
  order (projection, density, Morse-Smale complex, geodesic interpolation, pipeline);
* :mod:`~napari_volume_puzzle.transfer`: 1D, 2D and automatic transfer functions;
* :mod:`~napari_volume_puzzle.render`: GPU preparation (dense index, label-mixture
  pyramid) and the vispy label-volume visual;
* ``_napari``: the napari glue (reader, sample data, widget, puzzle layer).

Examples
--------
>>> import napari_volume_puzzle as vp
>>> puzzle = vp.make_sphere_puzzle(grid=12, shape=96, seed=0)
>>> table = vp.SegmentTable.from_dataframe(puzzle.features)
>>> res = vp.auto_transfer_function(table, method="pca", seed=0)
>>> res.rgba.shape == (len(table), 4)
True

The spheres of the hidden word (28 cells of "VP" in the 5x7 font, times 6 z layers) are
exactly the segments whose streamlines reach one of the peaks:

>>> import numpy as np
>>> hidden = puzzle.truth_for(res.segment_ids) == 1
>>> word_peak = res.peak[hidden][0]
>>> bool(np.array_equal(res.peak == word_peak, hidden)), int(hidden.sum())
(True, 168)
"""

from __future__ import annotations

import lazy_loader as _lazy

from ._version import __version__

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
__all__ = [*__all__, "__version__"]
