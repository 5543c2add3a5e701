"""Names and limits of the label-volume renderer, defined once for ``render`` and ``_napari``.

Pure Python (imports neither numpy, vispy nor napari), so the checks of the numeric
modules and of the napari layer can use them without loading the renderer.
"""

from __future__ import annotations

#: rendering modes of the custom visual
MODES: tuple[str, ...] = ("translucent", "first_hit")

#: largest dense id an RGB8 texel can hold (three bytes, ``2**24 - 1``): the most segments
#: the visual draws
MAX_DENSE_ID: int = (1 << 24) - 1

#: largest texture extent along one axis we rely on, in voxels (GL 3.x guarantees 256 for
#: 3D textures, llvmpipe 2048): the longest volume axis the visual accepts
MAX_3D_EXTENT: int = 2048
