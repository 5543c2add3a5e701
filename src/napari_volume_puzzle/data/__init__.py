"""Segments and their attributes: ids, tables, measured attributes, synthetic puzzles.

* :mod:`.table`: :class:`SegmentTable` (one row per segment id, exact uint64 ids, napari's
  three id conventions), reading CSV / Parquet, encoding and standardisation into a
  :class:`FeatureMatrix`;
* :mod:`.measure`: per-segment geometry and intensity attributes of a label volume, one
  pass over the voxels, as mergeable chunk moments;
* :mod:`.chunked`: the same attributes of a volume that does not fit in memory, block by
  block on dask (a ``dask.distributed`` cluster too);
* :mod:`.volumes`: label volumes and images from .npy / .npz, TIFF, zarr / OME-Zarr and HDF5;
* :mod:`.synthetic`: the paper's sphere puzzle (a hidden word) and a fibre puzzle, with
  their ground truth and :func:`best_peak_f1`;
* :mod:`.dense`: dense synthetic segmentations (weighted Voronoi cells with heavy-tailed
  sizes, fibres, anisotropic voxels, large ids) for rendering and measuring at scale;
* :mod:`.features`: a run's per-segment results as prefixed columns of a napari layer's
  ``features`` table.

Nothing here imports Qt, napari or vispy; names load lazily.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
