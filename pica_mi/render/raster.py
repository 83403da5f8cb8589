"""Screen-space buffers of a triangle mesh seen by capture cameras (the raster path).

:class:`RasterRenderer` holds one Mitsuba scene: the mesh (any shader plugin attached as its
BSDF) and one sensor per capture camera, rendered with the ``pica_raster`` integrator. Vertex
positions are a differentiable Dr.Jit array; :meth:`RasterRenderer.render_torch` bridges a
PyTorch tensor of vertices into the render with ``dr.wrap`` so gradients reach whatever
produced them (a decoder, a rigid pose, ...).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pica_mi.render.mesh import mitsuba_mesh
from pica_mi.render.sensors import sensor_dict

ALL_BUFFERS = ("mask", "uv", "position", "normal", "depth", "triangle_id")
_CHANNELS = {"mask": 1, "uv": 2, "position": 3, "normal": 3, "depth": 1, "triangle_id": 1}


@dataclass
class RasterBuffers:
    """Named views into one rendered tensor; every entry is (H, W, C)."""

    rgb: object
    alpha: object
    buffers: dict

    def __getitem__(self, name: str):
        if name == "rgb":
            return self.rgb
        if name == "alpha":
            return self.alpha
        return self.buffers[name]

    def numpy(self) -> dict:
        out = {"rgb": np.asarray(self.rgb), "alpha": np.asarray(self.alpha)[..., 0]}
        for k, v in self.buffers.items():
            a = np.asarray(v)
            out[k] = a[..., 0] if a.shape[-1] == 1 else a
        return out


def split_channels(image, buffers=ALL_BUFFERS) -> RasterBuffers:
    """Split a ``pica_raster`` output (H, W, 4 + sum(channels)) into named (H, W, C) views."""
    rgb = image[:, :, 0:3]
    alpha = image[:, :, 3:4]
    out, c = {}, 4
    for name in ALL_BUFFERS:
        if name in buffers:
            n = _CHANNELS[name]
            out[name] = image[:, :, c:c + n]
            c += n
    return RasterBuffers(rgb=rgb, alpha=alpha, buffers=out)


class RasterRenderer:
    """Rasterizer-style renders of one mesh from a list of cameras.

    Parameters: ``positions`` (V, 3) initial vertex positions, ``faces`` (F, 3), ``uvs``
    (V, 2) per-vertex uv (OBJ convention) or None, ``cameras`` a list of capture cameras,
    ``bsdf`` a ``mi.load_dict`` description of the shader (default: white ``diffuse``),
    ``buffers`` the screen-space buffers to produce.
    """

    MESH_KEY = "mesh"

    def __init__(self, positions, faces, uvs=None, cameras=(), bsdf: dict | None = None,
                 buffers=ALL_BUFFERS, spp: int = 1, pixel_center: bool = True,
                 extra_shapes: dict | None = None):
        import mitsuba as mi

        self.faces = np.asarray(faces, dtype=np.int64)
        self.n_vertices = int(np.asarray(positions).shape[0])
        self.cameras = list(cameras)
        self.buffers = tuple(b for b in ALL_BUFFERS if b in buffers)
        bsdf = bsdf or {"type": "diffuse", "reflectance": {"type": "rgb", "value": 1.0}}
        scene = {
            "type": "scene",
            "integrator": {
                "type": "pica_raster",
                "buffers": ",".join(self.buffers),
                "pixel_center": bool(pixel_center),
            },
        }
        mesh = mitsuba_mesh(self.MESH_KEY, positions, faces, uvs, bsdf=bsdf)
        scene[self.MESH_KEY] = mesh
        for i, cam in enumerate(self.cameras):
            scene[f"sensor_{i:03d}"] = sensor_dict(cam, spp=spp)
        if extra_shapes:
            scene.update(extra_shapes)
        self.scene = mi.load_dict(scene)
        self.params = mi.traverse(self.scene)
        self.vertex_key = f"{self.MESH_KEY}.vertex_positions"

    @property
    def vertex_positions(self):
        """The flat Dr.Jit array (3V,) of vertex positions in the scene."""
        return self.params[self.vertex_key]

    def set_vertices(self, positions) -> None:
        """positions: (V, 3) numpy array or a flat / Point3f Dr.Jit array (may carry grad)."""
        import drjit as dr
        import mitsuba as mi

        if isinstance(positions, np.ndarray):
            if positions.shape != (self.n_vertices, 3):
                raise ValueError(
                    f"expected vertex positions of shape ({self.n_vertices}, 3), "
                    f"got {positions.shape}"
                )
            positions = dr.ravel(mi.Point3f(np.ascontiguousarray(positions.T, np.float32)))
        elif isinstance(positions, mi.Point3f):
            positions = dr.ravel(positions)
        self.params[self.vertex_key] = positions
        self.params.update()

    def render(self, camera_index: int = 0, seed: int = 0, spp: int = 0):
        """The raw tensor (H, W, 4 + buffer channels), differentiable w.r.t. ``self.params``.

        Form a Dr.Jit-side loss as one expression over the whole tensor (e.g. a weighted sum
        with per-channel weights): with Dr.Jit 1.5 and Mitsuba 3.9, several separately sliced
        views of one ``mi.render`` output that are combined into a loss backpropagate only
        one view's gradient (tests/render/test_raster.py checks the supported forms).
        Losses computed in PyTorch on :meth:`render_torch`'s output are not affected.
        """
        import mitsuba as mi

        if not 0 <= camera_index < len(self.cameras):
            raise IndexError(
                f"camera index {camera_index} out of range for {len(self.cameras)} cameras"
            )
        return mi.render(self.scene, self.params, sensor=camera_index, seed=seed, spp=spp)

    def render_buffers(self, camera_index: int = 0, **kw) -> RasterBuffers:
        return split_channels(self.render(camera_index, **kw), self.buffers)

    def render_torch(self, vertices, camera_index: int = 0, seed: int = 0):
        """Render with vertices from PyTorch: (V, 3) torch tensor -> (H, W, C) torch tensor.

        The call is bridged once with ``dr.wrap``, so ``loss.backward()`` in torch reaches the
        tensor's producer through the rasterizer-style gradients.
        """
        import drjit as dr
        import mitsuba as mi

        @dr.wrap(source="torch", target="drjit")
        def _render(v):
            # a (V, 3) row-major tensor's storage is the mesh's flat x0 y0 z0 x1 ... layout
            self.params[self.vertex_key] = mi.Float(v.array)
            self.params.update()
            return mi.render(self.scene, self.params, sensor=camera_index, seed=seed)

        return _render(vertices)


def render_mask_projective(positions, faces, camera, spp: int = 64, seed: int = 0,
                           vertex_positions=None):
    """Coverage (H, W, 1) of a mesh with silhouette gradients (Mitsuba's projective sampling).

    The mesh is rendered as a unit-radiance emitter with ``direct_projective``, whose
    estimator includes the boundary term that moves the silhouette; use it where the mask
    must pull geometry (the raster integrator's coverage has zero gradient). If
    ``vertex_positions`` (a flat Dr.Jit array, possibly with grad) is given it replaces the
    mesh's vertices before rendering. Returns the tensor and the scene parameters.
    """
    import mitsuba as mi

    from pica_mi.render.mesh import mitsuba_mesh

    mesh = mitsuba_mesh("mesh", positions, faces, None,
                        bsdf={"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
                        emitter={"type": "area", "radiance": {"type": "rgb", "value": 1.0}})
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "direct_projective", "sppc": spp, "sppp": spp, "sppi": 0},
        "mesh": mesh,
        "sensor": sensor_dict(camera, spp=spp, pixel_format="rgb", sample_border=True),
    })
    params = mi.traverse(scene)
    if vertex_positions is not None:
        params["mesh.vertex_positions"] = vertex_positions
        params.update()
    img = mi.render(scene, params, seed=seed, spp=spp)
    return img[:, :, 0:1], params
