from . import dense, measure, synthetic, table
from .dense import DenseSegmentation, make_dense_segmentation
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
    "DenseSegmentation",
    "FeatureMatrix",
    "Puzzle",
    "SegmentMoments",
    "SegmentTable",
    "SegmentTableError",
    "SegmentTableWarning",
    "best_peak_f1",
    "dense",
    "label_ids",
    "make_dense_segmentation",
    "make_fibre_puzzle",
    "make_sphere_puzzle",
    "measure",
    "measure_segments",
    "read_table",
    "synthetic",
    "table",
]
