"""GPU preparation and the vispy label-volume visual (never imports napari).

* :mod:`.mixture` (numpy + numba, no GL): the dense index of a label volume and its
  label-mixture mip pyramid;
* ``_textures``: packing of ids, colours and blocks into textures, with their checks;
* :mod:`.visual`: ``LabelVolumeVisual`` / ``LabelVolume`` (a scene node) ray cast the dense
  index with a per-segment colour table; importing it imports vispy;
* :mod:`.gpu`: the GL driver's texture limits and the texture budget of a volume (the level-0
  reduction of a volume that would not fit);
* :mod:`.offscreen`: pictures without a window (EGL, Xvfb, OSMesa or a display), framed
  like napari's 3D view; importing it imports neither vispy nor napari;
* :mod:`.reference`: a numpy-only CPU reference ray caster the GL image is tested against;
* :mod:`.cache`: a disk cache of a zarr-backed volume's view (level 0 and pyramid);
* ``shaders/``: the GLSL sources, assembled by :mod:`.visual`.

Names load lazily: ``import napari_volume_puzzle.render`` imports neither vispy nor numba.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
