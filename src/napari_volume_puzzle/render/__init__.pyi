from . import cache, gpu, mixture, offscreen, reference, visual
from .mixture import (
    DenseLabels,
    MixtureLevel,
    MixturePyramid,
    build_mixture_pyramid,
    dense_index,
    dense_level0,
    mode_downsample,
    stride_downsample,
)
from .offscreen import OffscreenRenderer, render_labels
from .reference import raycast_reference
from .visual import LabelVolume, LabelVolumeVisual

__all__ = [
    "DenseLabels",
    "LabelVolume",
    "LabelVolumeVisual",
    "MixtureLevel",
    "MixturePyramid",
    "OffscreenRenderer",
    "build_mixture_pyramid",
    "cache",
    "dense_index",
    "dense_level0",
    "gpu",
    "mixture",
    "mode_downsample",
    "offscreen",
    "raycast_reference",
    "reference",
    "render_labels",
    "stride_downsample",
    "visual",
]
