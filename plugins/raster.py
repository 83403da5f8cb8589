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
        self._subrays = None  # the sub-ray wavefront sample_rays hands to sample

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
        # consume the sampler's dimensions as the base class would, keeping seeds comparable
        sampler.next_2d()
        n = dr.prod(film_size) * spp
        ray, weight, pos = self._pixel_rays(sensor, n, spp, 1)
        # sample() runs right after this in the same render: with k x k subpixels it traces
        # every sub-ray of every pixel as one wavefront, pixel by pixel (k^2 rays in a row)
        k = self.subpixels
        self._subrays = self._pixel_rays(sensor, n, spp, k)[0] if k > 1 else None
        return ray, weight, pos

    def _pixel_rays(self, sensor, n: int, spp: int, k: int):
        """Rays through the centres of the k x k sub-cells of each of ``n`` pixel samples
        (row-major pixels, ``spp`` samples a pixel), k^2 consecutive rays per sample.
        Returns (ray, weight, pos) of width n k^2; pos is the pixel (x, y)."""
        film = sensor.film()
        idx = dr.arange(mi.UInt32, n * k * k)
        sample = idx // (k * k)
        pixel = sample // spp
        pos = mi.Vector2i()
        pos.y = pixel // film.crop_size()[0]
        pos.x = pixel - pos.y * film.crop_size()[0]
        pos += mi.Vector2i(film.crop_offset())
        pos_f = mi.Vector2f(pos) + 0.5
        if k > 1:
            sub = idx - sample * (k * k)
            j = sub // k
            pos_f += (mi.Vector2f(mi.Float(sub - j * k), mi.Float(j)) + 0.5) / k - 0.5
        with dr.resume_grad():
            ray, weight = sensor.sample_ray_differential(
                time=sensor.shutter_open(),
                sample1=0.0,
                sample2=pos_f * dr.rcp(mi.ScalarVector2f(film.size())),
                sample3=mi.Vector2f(0.5),
            )
        return ray, weight, mi.Vector2f(pos)

    def sample(self, mode, scene, sampler, ray, depth=None, δL=None, δaovs=None,
               state_in=None, active=True, **kwargs):
        subrays, self._subrays = self._subrays, None
        if subrays is None:
            return self._sample_one(scene, ray, active)
        kk = self.subpixels ** 2
        L, hit, aovs, _ = self._sample_one(scene, subrays, active)
        hit = dr.select(hit, mi.UInt32(1), mi.UInt32(0))
        # one kernel for every channel: each block_sum evaluates its input, which would
        # otherwise trace and shade the wavefront once per channel
        dr.eval(L, hit, aovs)
        w = 1.0 / kk
        L = mi.Spectrum(*[dr.block_sum(L[c], kk) * w for c in range(3)])
        hit = dr.block_sum(hit, kk) > 0
        return L, hit, [dr.block_sum(a, kk) * w for a in aovs], None

    def render_differentiable(self, scene, sensor=0, seed: int = 0) -> mi.TensorXf:
        """The image ``mi.render`` gives, (H, W, 4 + AOV channels), as a Dr.Jit expression
        of the scene's parameters, in one pass. ``mi.render(scene, params)`` renders a
        primal image and re-renders it with AD on the way back (its ``render_backward``);
        the raster path has no light transport to replay, so recording its one primary hit
        per sub-ray is the cheaper route: back-propagating into the returned tensor (for
        example through ``dr.wrap``) reaches the parameters directly. Needs
        ``pixel_center``; ``spp`` samples of a pixel are averaged as the box-filtered film
        averages them."""
        if not self.pixel_center:
            raise ValueError("pica_raster: render_differentiable needs pixel_center=true")
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        sampler, spp = self.prepare(sensor, seed, 0, self.aov_names())
        with dr.suspend_grad():
            ray, weight, _ = self.sample_rays(scene, sensor, sampler)
        L, hit, aovs, _ = self.sample(dr.ADMode.Primal, scene, sampler, ray,
                                      active=mi.Bool(True))
        channels = [L[c] * weight[c] for c in range(3)]
        channels += [dr.select(hit, mi.Float(1.0), mi.Float(0.0))] + list(aovs)
        if spp > 1:
            channels = [dr.block_sum(c, spp) * (1.0 / spp) for c in channels]
        width, height = sensor.film().crop_size()
        n = len(channels)
        image = dr.zeros(mi.Float, width * height * n)
        idx = dr.arange(mi.UInt32, width * height) * n
        for c, value in enumerate(channels):
            dr.scatter(image, value, idx + c)
        return mi.TensorXf(image, (height, width, n))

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
