from . import measure, synthetic, table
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

__all__ = [
    "GEOMETRY_COLUMNS",
    "INTENSITY_COLUMNS",
    "FeatureMatrix",
    "Puzzle",
    "SegmentMoments",
    "SegmentTable",
    "SegmentTableError",
    "SegmentTableWarning",
    "best_peak_f1",
    "label_ids",
    "make_fibre_puzzle",
    "make_sphere_puzzle",
    "measure",
    "measure_segments",
    "read_table",
    "synthetic",
    "table",
]
