from . import chunked, dense, features, measure, synthetic, table, volumes
from .chunked import measure_chunked
from .dense import DenseSegmentation, make_dense_segmentation
from .features import RESULT_PREFIX, merge_result_columns, without_result_columns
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
    "RESULT_PREFIX",
    "DenseSegmentation",
    "FeatureMatrix",
    "Puzzle",
    "SegmentMoments",
    "SegmentTable",
    "SegmentTableError",
    "SegmentTableWarning",
    "Volume",
    "best_peak_f1",
    "chunked",
    "dense",
    "features",
    "label_ids",
    "make_dense_segmentation",
    "make_fibre_puzzle",
    "make_sphere_puzzle",
    "measure",
    "measure_chunked",
    "measure_segments",
    "merge_result_columns",
    "read_table",
    "read_volume",
    "synthetic",
    "table",
    "volumes",
    "without_result_columns",
]
