# Public names of napari_volume_puzzle, resolved lazily by lazy_loader (see __init__.py).
from . import auto, data, render, transfer
from ._napari.puzzle_layer import PuzzleVolume, add_puzzle_volume, add_puzzle_volume_async
from ._version import __version__
from .auto.density import kde_grid
from .auto.geodesic import geodesic_sigma
from .auto.morse import morse_smale
from .auto.params import AutoParams
from .auto.patterns import Pattern, find_patterns, spatial_coherence
from .auto.pipeline import AutoResult, auto_transfer_function, load_result
from .auto.projection import project
from .data.measure import measure_segments
from .data.synthetic import Puzzle, make_fibre_puzzle, make_sphere_puzzle
from .data.table import SegmentTable, SegmentTableError, SegmentTableWarning, label_ids, read_table
from .transfer import (
    AutoTransferFunction,
    TransferFunction1D,
    TransferFunction2D,
    load_transfer_function,
)

__all__ = [
    "AutoParams",
    "AutoResult",
    "AutoTransferFunction",
    "Pattern",
    "Puzzle",
    "PuzzleVolume",
    "SegmentTable",
    "SegmentTableError",
    "SegmentTableWarning",
    "TransferFunction1D",
    "TransferFunction2D",
    "__version__",
    "add_puzzle_volume",
    "add_puzzle_volume_async",
    "auto",
    "auto_transfer_function",
    "data",
    "find_patterns",
    "geodesic_sigma",
    "kde_grid",
    "label_ids",
    "load_result",
    "load_transfer_function",
    "make_fibre_puzzle",
    "make_sphere_puzzle",
    "measure_segments",
    "morse_smale",
    "project",
    "read_table",
    "render",
    "spatial_coherence",
    "transfer",
]
