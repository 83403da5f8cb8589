"""The bridge from PyTorch to the ``pica_volume`` integrator: one ``dr.wrap`` per render.

:class:`VolumeRenderer` owns one Mitsuba scene per batch element (a
:class:`~pica_mi.render.slots.SlotPool`): the ``pica_volume`` integrator with a field of its
own and a sensor moved to whichever capture camera is rendered. A field kind's
``inputs`` function (:mod:`pica_mi.volume.kinds`) turns its torch parameters and
conditioning into the ``(differentiable, constant)`` inputs :meth:`VolumeRenderer.render`
takes.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

import pica_mi
from pica_mi.render.sensors import move_perspective_sensor, sensor_dict
from pica_mi.render.slots import SlotPool
from pica_mi.volume.cameras import world_to_volume
from pica_mi.volume.config import VolumeConfig


class _Slot:
    def __init__(self, scene, params, field):
        self.scene, self.params, self.field = scene, params, field


class VolumeRenderer:
    """(H, W, 4) = [gain I_rgb + I_alpha bias + (1 - I_alpha) I_bg, I_alpha] of a field (the
    background as the camera records it; :class:`VolumeConfig`'s ``background_gain``: the
    older ``gain (I_rgb + (1 - I_alpha) I_bg) + bias``), from a capture camera,
    differentiable w.r.t. every torch input.

    ``make_field()`` builds the field of a new slot; ``camera`` fixes the film size;
    cameras must be undistorted pinholes with square pixels (Mitsuba's ``perspective``).
    ``depth``: a fifth channel with the expected depth (mm, no gradient)."""

    def __init__(self, make_field: Callable, volume: VolumeConfig, camera, depth: bool = False):
        self.make_field = make_field
        self.depth = depth
        self.volume = volume
        self.size = (camera.width, camera.height)
        self._camera0 = camera
        self.slots = SlotPool(self._new_slot)

    def _new_slot(self) -> _Slot:
        import mitsuba as mi

        v = self.volume
        scene = mi.load_dict({
            "type": "scene",
            "integrator": {"type": "pica_volume", "n_samples": int(v.n_samples),
                           "stratified": bool(v.stratified),
                           "min_transmittance": float(v.min_transmittance),
                           "background_gain": bool(v.background_gain),
                           "depth": bool(self.depth)},
            "sensor": sensor_dict(self._camera0),
        })
        field = self.make_field()
        scene.integrator().set_field(field)
        return _Slot(scene, mi.traverse(scene), field)

    def slot(self, index: int = 0) -> _Slot:
        return self.slots[index]

    def _set_camera(self, params, camera, head_pose) -> None:
        import mitsuba as mi

        move_perspective_sensor(params, camera, self.size)
        M = world_to_volume(head_pose, self.volume).astype(np.float32)
        params["integrator.to_volume"] = mi.Float(M.ravel())

    def render(self, camera, head_pose, field_inputs: dict, constants: dict | None = None,
               background: torch.Tensor | None = None, gain: torch.Tensor | None = None,
               bias: torch.Tensor | None = None, pixels=None, seed: int = 0,
               slot: int = 0) -> torch.Tensor:
        """Render ``camera`` (capture camera, world frame) of the head at ``head_pose``.

        ``field_inputs`` torch tensors for the field's differentiable parameters and
        ``constants`` numpy arrays for the others (a field kind's ``inputs``);
        ``background`` (H, W, 3) or (3,); ``gain``, ``bias`` (3,); ``pixels`` flat pixel
        indices (N,) to render only those (output (N, 1, 4)); ``seed`` the jitter. Tensors
        should be on :func:`pica_mi.device` (the defaults are made there), like the output."""
        import drjit as dr
        import mitsuba as mi

        target = self.slot(slot)
        params = target.params
        self._set_camera(params, camera, head_pose)
        for name, value in (constants or {}).items():
            params[f"integrator.field.{name}"] = mi.Float(np.asarray(value, np.float32).ravel())
        params["integrator.pixels"] = mi.UInt32(np.zeros(0, np.uint32) if pixels is None else
                                                np.asarray(pixels, dtype=np.uint32))
        dev = pica_mi.device()
        if background is None:
            background = torch.zeros(1, 1, 3, device=dev)
        elif background.ndim == 1:
            background = background.reshape(1, 1, 3)
        gain = torch.ones(3, device=dev) if gain is None else gain
        bias = torch.zeros(3, device=dev) if bias is None else bias
        names = list(field_inputs)
        kinds = {n: isinstance(params[f"integrator.field.{n}"], mi.TensorXf) for n in names}
        scene = target.scene

        @dr.wrap(source="torch", target="drjit")
        def _render(bg, g, b, *tensors):
            params["integrator.background"] = bg
            params["integrator.gain"] = mi.Float(g.array)
            params["integrator.bias"] = mi.Float(b.array)
            for n, t in zip(names, tensors):
                params[f"integrator.field.{n}"] = t if kinds[n] else mi.Float(t.array)
            params.update()
            return mi.render(scene, params, seed=seed)

        # dr.wrap converts plain tensors only: pass views of nn.Parameters
        tensors = [t.view_as(t) for t in field_inputs.values()]
        return _render(background.contiguous(), gain.view_as(gain), bias.view_as(bias), *tensors)
