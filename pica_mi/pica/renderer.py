"""The raster path for PiCA: the decoded mesh, the pixel-decoder shader, one sensor moved to
whichever capture camera is rendered, all bridged from PyTorch once per render."""
from __future__ import annotations

import numpy as np
import torch

import pica_mi
from pica_mi.render.mesh import mitsuba_mesh, split_uv_seams
from pica_mi.render.sensors import move_perspective_sensor, sensor_dict
from pica_mi.render.slots import SlotPool

BSDF_KEY = "avatar.bsdf"


class _Slot:
    """One Mitsuba scene (mesh, pixel-decoder shader, sensor) and its traversed parameters."""

    def __init__(self, scene, params, bsdf):
        self.scene, self.params, self.bsdf = scene, params, bsdf


class PiCARenderer:
    """Renders (H, W, 5) = RGB, alpha, mask for a camera, differentiably from torch inputs.

    ``faces``/``uvs``/``face_uvs`` the tracking-mesh topology, ``camera`` any capture camera
    (fixes the film size), ``pixel_cfg`` the pixel decoder's configuration, ``subpixels`` k:
    k x k rays per pixel, box-filtered (RGB is premultiplied by the fractional coverage, which
    the alpha channel holds); 1 traces pixel centres.

    Each batch element renders into a scene of its own (``slot``, a
    :class:`~pica_mi.render.slots.SlotPool`): sharing one scene across the renders of a batch
    would give every render the gradients of the last one.
    """

    def __init__(self, faces, uvs, face_uvs, n_vertices: int, camera, pixel_cfg,
                 subpixels: int = 1):
        self.subpixels = int(subpixels)
        self.pos_index, self._r_uvs, self._r_faces = split_uv_seams(faces, face_uvs, uvs)
        self.pos_index_t = torch.tensor(self.pos_index, dtype=torch.long, device=pica_mi.device())
        self.pixel_cfg = pixel_cfg
        self.size = (camera.width, camera.height)
        self._camera0 = camera
        self.slots = SlotPool(self._new_slot)

    def _new_slot(self) -> _Slot:
        import mitsuba as mi

        c = self.pixel_cfg
        bsdf = mi.load_dict({
            "type": "pica_pixel_decoder",
            "xyz_layers": ",".join(map(str, c.xyz_layers)),
            "layers": ",".join(map(str, c.layers)),
            "omega0": float(c.omega0), "omega": float(c.omega), "xyz_scale": float(c.xyz_scale_mm),
        })
        placeholder = np.zeros((len(self.pos_index), 3), np.float32)
        placeholder[:, 0] = np.arange(len(placeholder))  # any non-degenerate geometry
        mesh = mitsuba_mesh("avatar", placeholder, self._r_faces, self._r_uvs, bsdf=bsdf)
        scene = mi.load_dict({
            "type": "scene",
            "integrator": {"type": "pica_raster", "buffers": "mask",
                           "subpixels": self.subpixels},
            "avatar": mesh,
            "sensor": sensor_dict(self._camera0),
        })
        return _Slot(scene, mi.traverse(scene), bsdf)

    def slot(self, index: int = 0) -> _Slot:
        return self.slots[index]

    def set_camera(self, camera, slot: int = 0) -> None:
        params = self.slot(slot).params
        move_perspective_sensor(params, camera, self.size)
        params.update()

    def render(self, vertices_world: torch.Tensor, expression_map: torch.Tensor, decoder,
               camera, world_to_head: np.ndarray, seed: int = 0, slot: int = 0) -> torch.Tensor:
        """vertices_world (V, 3) mm; expression_map (C, w, w) (row 0 = v = 1); ``decoder`` the
        :class:`PixelDecoderParams`; world_to_head (4, 4); ``slot`` the batch element (renders
        whose gradients are pending at the same time need different slots). Returns
        (H, W, 5) torch: RGB (premultiplied), coverage, coverage."""
        import drjit as dr
        import mitsuba as mi

        target = self.slot(slot)
        move_perspective_sensor(target.params, camera, self.size)  # updated with the rest below
        target.bsdf.set_to_local(world_to_head)
        render_vertices = vertices_world[self.pos_index_t].contiguous()
        scene, params, key = target.scene, target.params, BSDF_KEY

        @dr.wrap(source="torch", target="drjit")
        def _render(v, expr, uv_map, uv_u, uv_v, weights):
            params["avatar.vertex_positions"] = mi.Float(v.array)
            params[f"{key}.expression_code"] = expr
            params[f"{key}.uv_map"] = uv_map
            params[f"{key}.uv_u"] = uv_u
            params[f"{key}.uv_v"] = uv_v
            params[f"{key}.weights"] = mi.Float(weights.array)
            params.update()
            if not differentiable:
                return mi.render(scene, params, seed=seed)
            # one recorded pass (see RasterIntegrator.render_differentiable), not mi.render's
            # primal render plus its re-render on the way back
            return scene.integrator().render_differentiable(scene, seed=seed)

        # dr.wrap converts plain tensors only: pass views of the nn.Parameters
        maps = [t.view_as(t) for t in (decoder.uv_map, decoder.uv_u, decoder.uv_v)]
        inputs = [render_vertices, expression_map.permute(1, 2, 0).contiguous(), *maps,
                  decoder.flat_weights()]
        differentiable = torch.is_grad_enabled() and any(t.requires_grad for t in inputs)
        img = _render(*inputs)
        # the film's alpha is 1 wherever any sub-ray hit; the mask buffer is the coverage
        return torch.cat([img[..., :3], img[..., 4:5], img[..., 4:5]], -1)
