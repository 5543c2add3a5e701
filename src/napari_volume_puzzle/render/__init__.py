"""vispy rendering of label volumes (never imports napari).

``LabelVolumeVisual`` / ``LabelVolume`` (a scene node) ray cast a dense index volume
with a per-segment colour table and optional label-mixture levels; importing them
imports vispy.  :mod:`.reference` is a numpy-only CPU reference ray caster.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "LabelVolumeVisual": "visual",
    "LabelVolume": "visual",
    "raycast_reference": "reference",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value
