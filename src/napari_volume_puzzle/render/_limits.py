"""Names and limits of the label-volume renderer, defined once for ``render`` and ``_napari``.

Pure Python (imports neither numpy, vispy nor napari), so the checks of the numeric
modules and of the napari layer can use them without loading the renderer.
"""

from __future__ import annotations

#: rendering modes of the custom visual
MODES: tuple[str, ...] = ("translucent", "first_hit")

#: translucent shading: flat colours or boundary shading (first hit always shades)
SHADINGS: tuple[str, ...] = ("none", "boundary")

#: largest dense id an RGB8 texel can hold (three bytes, ``2**24 - 1``): the most segments
#: the visual draws
MAX_DENSE_ID: int = (1 << 24) - 1

#: largest texture extent along one axis we rely on, in voxels (GL 3.x guarantees 256 for
#: 3D textures, llvmpipe 2048): the longest volume axis the visual accepts
MAX_3D_EXTENT: int = 2048


#: what a segment's opacity is per: ``"voxel"``, one voxel step of the ray, or
#: ``"volume"``, a reference thickness of :data:`VOLUME_THICKNESS` times the volume's
#: largest physical extent (the same opacities then read alike at 128^3 and 512^3); a
#: number is a physical reference thickness in the units of the voxel size
OPACITY_UNITS: tuple[str, ...] = ("voxel", "volume")

#: reference thickness of ``opacity_unit="volume"``, as a fraction of the largest extent
VOLUME_THICKNESS: float = 0.125


def length_scale(
    unit: str | float, shape: tuple[int, ...], voxel_size: tuple[float, ...]
) -> tuple[float, float, float]:
    """Reference thicknesses per voxel along ``(z, y, x)`` for an opacity unit.

    Parameters
    ----------
    unit : {"volume", "voxel"} or float
        See :data:`OPACITY_UNITS`; a float is a physical thickness (> 0) in the units of
        ``voxel_size``.
    shape : (int, int, int)
        Volume shape in voxels, ``(z, y, x)``.
    voxel_size : (float, float, float)
        Physical voxel size (a napari layer's ``scale``), ``(z, y, x)``, all > 0.

    Examples
    --------
    >>> length_scale("voxel", (64, 512, 512), (40.0, 32.0, 32.0))
    (1.0, 1.0, 1.0)
    >>> length_scale(80.0, (64, 512, 512), (40.0, 32.0, 32.0))  # 80 nm thick: 2 z voxels
    (0.5, 0.4, 0.4)
    >>> length_scale("volume", (100, 100, 100), (1.0, 1.0, 1.0))  # 12.5 voxels thick
    (0.08, 0.08, 0.08)
    """
    if unit == "voxel":
        return (1.0, 1.0, 1.0)
    if unit == "volume":
        thickness = VOLUME_THICKNESS * max(n * s for n, s in zip(shape, voxel_size, strict=True))
    elif isinstance(unit, int | float) and not isinstance(unit, bool) and unit > 0 and unit < float("inf"):
        thickness = float(unit)
    else:
        raise ValueError(f"opacity_unit must be one of {OPACITY_UNITS} or a positive thickness, got {unit!r}")
    z, y, x = (float(s) / thickness for s in voxel_size)
    return (z, y, x)
