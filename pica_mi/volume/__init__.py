"""What every volumetric method shares: fields, their networks, sampling, the renderer.

| piece | where |
|---|---|
| field, volume and network configurations (frozen dataclasses) | ``config.py`` |
| the field interface (generic and fused backward), the density / colour head, the registry of field kinds | ``field.py`` |
| positional encoding phi | ``encoding.py`` |
| MLPs: torch parameters, plain Dr.Jit arithmetic with a hand-written adjoint, cooperative vectors | ``mlp.py`` |
| cameras relative to the head pose, the volume frame, camera codes | ``cameras.py`` |
| ray span in the unit cube, stratified seeded samples | ``sampling.py`` |
| field kind ``pixel_aligned``: projection into conditioning views, bilinear feature taps, the radiance network (PVA eqs. 2-4) | ``pixel_aligned.py`` |
| multi-view aggregation: concat, mean, camera-summarized N_cf (PVA eqs. 9-10) | ``aggregation.py`` |
| field kind ``global_code``: NeRF on one code vector (cNeRF) | ``global_code.py`` |
| field kind ``triplane``: three axis-aligned feature planes (EG3D's tri-plane) | ``triplane.py`` |
| torch -> Mitsuba bridge (one ``dr.wrap`` per render, a scene per batch element) | ``renderer.py`` |
| plain PyTorch reference of the fields and the renderer | ``reference_torch.py`` |
| ray marching, compositing, background, gain / bias, replay backward | ``plugins/volume_integrator.py`` (``pica_volume``, imports only this package) |

Dr.Jit helpers shared with the pixel decoder (weights as kernel parameters, lane reductions,
bilinear taps) are in :mod:`pica_mi.drjit_util`. A new field kind is a
module here with a :class:`~pica_mi.volume.field.Field`, a torch parameter module and an
``inputs`` function, registered with :func:`~pica_mi.volume.field.register_field_kind`; import
it below so that the kind is known whenever the package is.
"""
from __future__ import annotations

from pica_mi.volume import global_code, pixel_aligned, triplane  # noqa: F401  (register the field kinds)
from pica_mi.volume.field import FIELD_KINDS, Field, FieldAdjoint, FieldKind, field_kind, \
    register_field_kind

__all__ = ["Field", "FieldAdjoint", "FieldKind", "FIELD_KINDS", "field_kind",
           "register_field_kind"]
