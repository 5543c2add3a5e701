"""napari-volume-puzzle: find spatial patterns in segmented volumes with many attributes.

The public scripting API. Everything here is importable without Qt, napari's GUI,
vispy or umap: names are resolved lazily on first access, so ``import
napari_volume_puzzle`` is fast and needs no display.

Examples
--------
>>> import napari_volume_puzzle as vp
>>> puzzle = vp.make_sphere_puzzle(grid=4, shape=(64, 64, 64), seed=0)  # doctest: +SKIP
>>> table = vp.measure_segments(puzzle.labels)  # doctest: +SKIP
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> submodule that defines it
_LAZY: dict[str, str] = {
    # segment tables
    "SegmentTable": "table",
    "read_table": "table",
    "label_ids": "table",
    "FeatureMatrix": "table",
    "SegmentTableError": "table",
    "SegmentTableWarning": "table",
    # measured attributes
    "measure_segments": "measure",
    "SegmentMoments": "measure",
    "GEOMETRY_COLUMNS": "measure",
    "INTENSITY_COLUMNS": "measure",
    # synthetic data
    "make_sphere_puzzle": "synthetic",
    "make_fibre_puzzle": "synthetic",
    "Puzzle": "synthetic",
    # automatic transfer function stages
    "project": "projection",
    "kde_grid": "density",
    "DensityGrid": "density",
    "morse_smale": "morse",
    "MorseSmaleComplex": "morse",
    "geodesic_sigma": "geodesic",
    "linear_sigma": "geodesic",
    "sigma_field": "geodesic",
    "SigmaResult": "geodesic",
    "trace_streamline": "geodesic",
    "persistence_diagram": "morse",
    "select_bandwidth": "density",
    # transfer functions
    "TransferFunction1D": "transfer",
    "TransferFunction2D": "transfer",
    "AutoTransferFunction": "transfer",
    "auto_transfer_function": "pipeline",
    "AutoResult": "pipeline",
    "load_result": "pipeline",
    "best_peak_f1": "pipeline",
    "load_transfer_function": "transfer",
    "categorical_palette": "transfer",
    # rendering data (no GL)
    "DenseLabels": "mixture",
    "dense_index": "mixture",
    "build_mixture_pyramid": "mixture",
    "MixturePyramid": "mixture",
    "MixtureLevel": "mixture",
    "pack_rgb8": "mixture",
    "unpack_rgb8": "mixture",
    "mode_downsample": "mixture",
    "stride_downsample": "mixture",
    # napari (imports napari only when called)
    "add_puzzle_volume": "_napari.puzzle_layer",
    "PuzzleVolume": "_napari.puzzle_layer",
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str) -> Any:
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
