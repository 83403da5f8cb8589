"""pica-mi's Mitsuba plugins, one per module, registered under stable names.

Installed as ``pica_mi.plugins``. Plugin classes subclass variant-specific Mitsuba types, so the
modules are (re)imported for each variant by :func:`register_all`, which ``pica_mi`` calls when a
variant is set.

| name            | kind       | module        |
|-----------------|------------|---------------|
| ``pica_raster`` | integrator | ``raster.py``        |
| ``pica_opencv`` | sensor     | ``opencv_sensor.py`` |
| ``pica_pixel_decoder`` | bsdf | ``pixel_decoder.py`` |
| ``pica_volume`` | integrator | ``volume_integrator.py`` (imports only ``pica_mi.volume``) |
"""
from __future__ import annotations

import importlib
import sys

PLUGIN_MODULES = ["raster", "opencv_sensor", "pixel_decoder", "volume_integrator"]

_registered_for: set[str] = set()


def register_all() -> None:
    import mitsuba as mi

    variant = mi.variant()
    if not variant or variant in _registered_for:
        return
    for name in PLUGIN_MODULES:
        full = f"{__name__}.{name}"
        if full in sys.modules:
            importlib.reload(sys.modules[full])
        else:
            importlib.import_module(full)
    _registered_for.add(variant)
