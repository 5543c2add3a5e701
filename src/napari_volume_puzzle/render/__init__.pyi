from . import mixture, reference, visual
from .mixture import (
    DenseLabels,
    MixtureLevel,
    MixturePyramid,
    build_mixture_pyramid,
    dense_index,
    mode_downsample,
    stride_downsample,
)
from .reference import raycast_reference
from .visual import LabelVolume, LabelVolumeVisual

__all__ = [
    "DenseLabels",
    "LabelVolume",
    "LabelVolumeVisual",
    "MixtureLevel",
    "MixturePyramid",
    "build_mixture_pyramid",
    "dense_index",
    "mixture",
    "mode_downsample",
    "raycast_reference",
    "reference",
    "stride_downsample",
    "visual",
]
