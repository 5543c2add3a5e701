from . import chunked, measure, synthetic, table, volumes
from .chunked import measure_chunked
from .measure import GEOMETRY_COLUMNS, INTENSITY_COLUMNS, SegmentMoments, measure_segments
from .synthetic import Puzzle, best_peak_f1, make_fibre_puzzle, make_sphere_puzzle
from .table import (
    FeatureMatrix,
    SegmentTable,
    SegmentTableError,
    SegmentTableWarning,
    label_ids,
    read_table,
)
from .volumes import Volume, read_volume

__all__ = [
    "GEOMETRY_COLUMNS",
    "INTENSITY_COLUMNS",
    "FeatureMatrix",
    "Puzzle",
    "SegmentMoments",
    "SegmentTable",
    "SegmentTableError",
    "SegmentTableWarning",
    "Volume",
    "best_peak_f1",
    "chunked",
    "label_ids",
    "make_fibre_puzzle",
    "make_sphere_puzzle",
    "measure",
    "measure_chunked",
    "measure_segments",
    "read_table",
    "read_volume",
    "synthetic",
    "table",
    "volumes",
]
