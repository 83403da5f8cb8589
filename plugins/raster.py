"""``pica_raster``: screen-space buffers of the visible surface, rasterizer style."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

#: Buffer name -> number of channels, in output order (after RGB and alpha).
BUFFER_CHANNELS = {
    "mask": 1,
    "uv": 2,
    "position": 3,
    "normal": 3,
    "depth": 1,
    "triangle_id": 1,
}


class RasterIntegrator(mi.ad.integrators.common.ADIntegrator):
    r"""
    Rasterizer-style integrator: one primary hit per pixel, no light transport.

    RGB is the output of the surface shader attached to the hit shape (its BSDF's
    ``eval_diffuse_reflectance``: for Mitsuba's ``diffuse`` the albedo), alpha is coverage,
    and the requested buffers follow as AOV channels in the order of :data:`BUFFER_CHANNELS`.
    When every shape shares one neural shader (an object with ``decode(si)``, such as
    ``pica_pixel_decoder``), it is evaluated directly on the whole wavefront rather than
    through a symbolic virtual call, so that its custom backward can launch kernels.

    Gradients reach vertex positions as a rasterizer's do: the ray through a fixed pixel is
    intersected with Mitsuba's default differentiable ``ray_intersect``, so the hit's
    barycentrics, hence ``uv``, ``position`` and ``depth``, move with the vertices
    (``mi.RayFlags.FollowShape`` would freeze the barycentrics instead). Coverage is
    piecewise constant: silhouette gradients need a projective integrator
    (see :func:`pica_mi.render.raster.render_mask_projective`).

    .. pluginparameters::

     * - buffers
       - |string|
       - Comma-separated subset of ``mask, uv, position, normal, depth, triangle_id``
         (Default: all of them)
     * - pixel_center
       - |bool|
       - Trace exactly through pixel centres (Default: true). When false, the sensor's
         sampler jitters the sample inside the pixel and buffers are averaged.
     * - subpixels
       - |int|
       - With ``pixel_center``: trace a k x k grid of rays at the centres of the pixel's
         sub-cells and average them inside the kernel (Default: 1, the pixel centre). RGB and
         the buffers are box-filtered (misses count as 0, so RGB is premultiplied) and
         ``mask`` is the fractional coverage, while alpha is 1 where any sub-ray hit.
         Deterministic, unlike splatting several samples per pixel into the film.
     * - shade
       - |bool|
       - Evaluate the attached shader for the RGB channels (Default: true)

    ``depth`` is the camera-space z of the hit (distance along the sensor's optical axis), 0
    where nothing is hit; ``triangle_id`` is the primitive index, -1 where nothing is hit;
    ``normal`` is the world-space shading normal.
    """

    def __init__(self, props: mi.Properties):
        props_max_depth = props.get("max_depth", 1)
        super().__init__(props)
        self.max_depth = props_max_depth
        names = props.get("buffers", ",".join(BUFFER_CHANNELS))
        self.buffers = [n.strip() for n in names.split(",") if n.strip()]
        unknown = [n for n in self.buffers if n not in BUFFER_CHANNELS]
        if unknown:
            raise ValueError(
                f"pica_raster: unknown buffer(s) {unknown}; choose from {list(BUFFER_CHANNELS)}"
            )
        self.buffers = [n for n in BUFFER_CHANNELS if n in self.buffers]
        self.pixel_center = props.get("pixel_center", True)
        self.subpixels = int(props.get("subpixels", 1))
        if self.subpixels < 1 or (self.subpixels > 1 and not self.pixel_center):
            raise ValueError(f"pica_raster: subpixels must be >= 1 and needs pixel_center, got "
                             f"subpixels={self.subpixels}, pixel_center={self.pixel_center}")
        self.shade = props.get("shade", True)
        self._subrays = None

    def aov_names(self):
        suffixes = {1: [""], 2: [".u", ".v"], 3: [".x", ".y", ".z"]}
        names = []
        for name in self.buffers:
            names += [name + s for s in suffixes[BUFFER_CHANNELS[name]]]
        return names

    def sample_rays(self, scene, sensor, sampler):
        if not self.pixel_center:
            return super().sample_rays(scene, sensor, sampler)
        film = sensor.film()
        film_size = film.crop_size()
        spp = sampler.sample_count()
        idx = dr.arange(mi.UInt32, dr.prod(film_size) * spp) // spp
        pos = mi.Vector2i()
        pos.y = idx // film_size[0]
        pos.x = idx - pos.y * film_size[0]
        pos += mi.Vector2i(film.crop_offset())
        pos_f = mi.Vector2f(pos) + 0.5
        # consume the sampler's dimensions as the base class would, keeping seeds comparable
        sampler.next_2d()
        scale = dr.rcp(mi.ScalarVector2f(film.size()))
        k = self.subpixels
        offsets = [mi.Vector2f(0.0)] if k == 1 else [
            mi.Vector2f((i + 0.5) / k - 0.5, (j + 0.5) / k - 0.5)
            for j in range(k) for i in range(k)]
        rays = []
        with dr.resume_grad():
            for off in offsets:
                rays.append(sensor.sample_ray_differential(
                    time=sensor.shutter_open(),
                    sample1=0.0,
                    sample2=(pos_f + off) * scale,
                    sample3=mi.Vector2f(0.5),
                ))
        # sample() runs right after this in the same render and traces every sub-ray
        self._subrays = [r for r, _ in rays] if k > 1 else None
        ray, weight = rays[0]
        return ray, weight, mi.Vector2f(pos)

    def sample(self, mode, scene, sampler, ray, depth=None, δL=None, δaovs=None,
               state_in=None, active=True, **kwargs):
        subrays, self._subrays = self._subrays, None
        if subrays is None:
            return self._sample_one(scene, ray, active)
        L, hit, aovs = None, None, None
        w = 1.0 / len(subrays)
        for sub in subrays:
            L_k, hit_k, aovs_k, _ = self._sample_one(scene, sub, active)
            if L is None:
                L, hit, aovs = L_k * w, hit_k, [a * w for a in aovs_k]
            else:
                L, hit = L + L_k * w, hit | hit_k
                aovs = [a + b * w for a, b in zip(aovs, aovs_k)]
        return L, hit, aovs, None

    def _sample_one(self, scene, ray, active):
        active = mi.Bool(active)
        si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=True, active=active)
        hit = active & si.is_valid()

        if self.shade:
            direct = self._direct_shader(scene)
            if direct is not None:
                # outside a symbolic call: the shader may launch kernels and use custom ops
                rgb = direct.decode(si)
            else:
                rgb = si.bsdf(ray).eval_diffuse_reflectance(si, hit)
            L = dr.select(hit, mi.Spectrum(rgb), mi.Spectrum(0.0))
        else:
            L = mi.Spectrum(0.0)

        aovs = []
        for name in self.buffers:
            if name == "mask":
                aovs.append(dr.select(hit, mi.Float(1.0), mi.Float(0.0)))
            elif name == "uv":
                aovs += [dr.select(hit, si.uv.x, 0.0), dr.select(hit, si.uv.y, 0.0)]
            elif name == "position":
                aovs += [dr.select(hit, si.p[i], 0.0) for i in range(3)]
            elif name == "normal":
                aovs += [dr.select(hit, si.sh_frame.n[i], 0.0) for i in range(3)]
            elif name == "depth":
                aovs.append(dr.select(hit, dr.dot(si.p - self._origin, self._forward), 0.0))
            elif name == "triangle_id":
                aovs.append(dr.select(hit, mi.Float(si.prim_index), -1.0))
        return L, hit, aovs, None

    @staticmethod
    def _direct_shader(scene):
        """The scene's one shader when every shape uses the same shader object with a
        ``decode(si)`` method (pica-mi's neural shaders), else None."""
        shaders = {id(s.bsdf()): s.bsdf() for s in scene.shapes()}
        if len(shaders) != 1:
            return None
        (shader,) = shaders.values()
        return shader if hasattr(shader, "decode") else None

    def prepare(self, sensor, seed=0, spp=0, aovs=[]):
        to_world = sensor.world_transform()
        self._forward = dr.normalize(to_world @ mi.Vector3f(0.0, 0.0, 1.0))
        self._origin = to_world @ mi.Point3f(0.0, 0.0, 0.0)
        return super().prepare(sensor, seed, spp, aovs)

    def to_string(self):
        return (f"RasterIntegrator[buffers={self.buffers}, pixel_center={self.pixel_center}, "
                f"subpixels={self.subpixels}]")


mi.register_integrator("pica_raster", lambda props: RasterIntegrator(props))
