"""``pica_volume``: emission-absorption ray marching of a radiance field (PVA eqs. 6-8, 11)."""
from __future__ import annotations

from collections import OrderedDict

import drjit as dr
import mitsuba as mi
import numpy as np

from pica_mi.volume.sampling import box_span_drjit, jitter_drjit, seed_offset

_NO_GRAD_OK = dr.ADFlag.Default | dr.ADFlag.AllowNoGrad


class _Prefixed:
    """A traversal callback that prefixes the names its field puts."""

    def __init__(self, callback, prefix: str):
        self.callback, self.prefix = callback, prefix

    def put(self, name, value, flags):
        self.callback.put(self.prefix + name, value, flags)


class VolumeIntegrator(mi.ad.integrators.common.ADIntegrator):
    r"""
    Volume rendering of a :class:`pica_mi.volume.field.Field` inside the cube [-1, 1]^3 of a
    volume frame, one ray per pixel through its centre.

    Each ray is moved to the volume frame by ``to_volume`` and marched over its span inside
    the cube with ``n_samples`` stratified samples ``t_i = t0 + (i + u_i)(t1 - t0) / n_s``
    (``u_i`` a hash of pixel, sample and render seed: :mod:`pica_mi.volume.sampling`). With
    ``alpha_i = 1 - exp(-sigma_i delta_i)`` and ``T_i = prod_{j<i} (1 - alpha_j)``:
    ``I_rgb = sum_i T_i alpha_i c_i``, ``I_alpha = 1 - prod_i (1 - alpha_i)``, and the pixel
    is ``gain I_rgb + I_alpha bias + (1 - I_alpha) I_bg`` (eq. 11 with the per-camera colour
    correction of section 3.5 applied to the head only: ``I_bg`` is the background as the
    camera records it, a plate or the mean of its pixels outside the head, already through
    the camera's colour; ``background_gain``: the older ``gain (I_rgb + (1 - I_alpha) I_bg)
    + bias``, which puts the camera's colour on it twice). The output is an (H, W, 4) tensor ``[r, g, b, I_alpha]``, or
    (N, 1, 4) when ``pixels`` selects N pixels.

    The backward pass keeps no sample alive: it replays the march front to back (the same
    samples: the jitter of the matching forward render is reused), re-evaluates the field
    per sample and, from the forward's totals and the running transmittance and colour,
    computes each sample's ``dL/dc_i = dL/dI_rgb T_i alpha_i`` and ``dL/dsigma_i = delta_i
    (dL/dI_rgb . (T_{i+1} c_i - S_i) + dL/dI_alpha T_n)`` (``S_i`` the colour of the samples
    behind i), and back-propagates them into the field inside the symbolic loop: by
    ``dr.backward_from`` on the sample's evaluation, or by the field's fused adjoint
    (:meth:`pica_mi.volume.field.Field.adjoint`), whose weight gradients stay in per-lane
    registers until one reduction after the loop. Memory is flat in ``n_samples``. The
    forward's totals are kept per sensor until the scene's parameters change, so the
    backward pass does not march a primal pass again.

    The field is a Python object: ``integrator.set_field(field)``; its parameters appear in
    ``mi.traverse`` as ``integrator.field.<name>``.

    .. pluginparameters::

     * - n_samples
       - |int|
       - Samples per ray n_s (Default: 128)
     * - stratified
       - |bool|
       - Jitter each sample inside its bin (Default: true); false: bin centres
     * - min_transmittance
       - |float|
       - Stop a ray once its transmittance falls below this (Default: 0, never)
     * - to_volume
       - |tensor|
       - (16,) row-major world-to-volume matrix (Default: identity); set per render
     * - background
       - |tensor|
       - Background image I_bg, (H, W, 3) of the film, or (1, 1, 3) for one colour
         (Default: black). (Differentiable)
     * - gain, bias
       - |tensor|
       - (3,) per-camera colour correction (Default: 1 and 0). (Differentiable)
     * - background_gain
       - |bool|
       - Apply the gain and bias to the background too (Default: false; the runs made before
         the background was taken as recorded)
     * - pixels
       - |tensor|
       - UInt32 flat pixel indices ``y W + x`` to render (Default: empty, every pixel)
     * - depth
       - |bool|
       - Add a fifth channel: the expected depth ``sum_i T_i alpha_i t_i / I_alpha`` along
         the ray, in scene units (0 where ``I_alpha`` is 0); it takes no gradient
         (Default: false)
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.n_samples = int(props.get("n_samples", 128))
        if self.n_samples < 1:
            raise ValueError("pica_volume: n_samples must be >= 1")
        self.stratified = bool(props.get("stratified", True))
        self.min_transmittance = float(props.get("min_transmittance", 0.0))
        self.depth = bool(props.get("depth", False))
        self.background_gain = bool(props.get("background_gain", False))
        self.to_volume = mi.Float(np.eye(4, dtype=np.float32).ravel())
        self.background = mi.TensorXf(np.zeros((1, 1, 3), np.float32))
        self.gain = mi.Float(np.ones(3, np.float32))
        self.bias = mi.Float(np.zeros(3, np.float32))
        self.pixels = mi.UInt32()
        self.field = None
        self._seeds = OrderedDict()     # (sensor, gradient seed) -> forward seed
        self._totals = {}               # (sensor, forward seed) -> (I_rgb, I_alpha)
        self.parameters_changed([])

    # ---------------------------------------------------------------- parameters
    def set_field(self, field) -> None:
        self.field = field
        self._totals.clear()

    def traverse(self, callback):
        diff, nondiff = mi.ParamFlags.Differentiable, mi.ParamFlags.NonDifferentiable
        callback.put("to_volume", self.to_volume, nondiff)
        callback.put("background", self.background, diff)
        callback.put("gain", self.gain, diff)
        callback.put("bias", self.bias, diff)
        callback.put("pixels", self.pixels, nondiff)
        if self.field is not None:
            self.field.traverse(_Prefixed(callback, "field."))

    def parameters_changed(self, keys=()):
        if dr.width(self.to_volume) != 16:
            raise ValueError("pica_volume: to_volume must have 16 entries (a row-major 4x4)")
        if dr.width(self.gain) != 3 or dr.width(self.bias) != 3:
            raise ValueError("pica_volume: gain and bias must have 3 entries")
        shape = tuple(self.background.shape)
        if len(shape) != 3 or shape[2] != 3:
            raise ValueError(f"pica_volume: background must be (H, W, 3), got {shape}")
        M = mi.Matrix4f(np.asarray(self.to_volume, dtype=np.float32).reshape(4, 4))
        dr.make_opaque(M)  # a new head pose each render must not recompile the kernels
        self._to_volume = mi.Transform4f(M)
        # opaque: another n_samples reuses the compiled kernels
        self._n = dr.opaque(mi.UInt32, self.n_samples)
        self._inv_n = dr.opaque(mi.Float, 1.0 / self.n_samples)
        if self.field is not None:
            self.field.parameters_changed(keys)
        self._totals.clear()

    def aov_names(self):
        return []

    # ---------------------------------------------------------------- rays and samples
    def _rays(self, sensor):
        film = sensor.film()
        W, H = (int(v) for v in film.size())
        if tuple(film.crop_size()) != (W, H):
            raise ValueError("pica_volume: film crops are not supported; use 'pixels'")
        if dr.width(self.pixels) > 0:
            idx = mi.UInt32(self.pixels)
            shape = (dr.width(idx), 1, 4)
        else:
            idx = dr.arange(mi.UInt32, W * H)
            shape = (H, W, 4)
        pos = mi.Point2f((mi.Float(idx % W) + 0.5) / W, (mi.Float(idx // W) + 0.5) / H)
        ray, _ = sensor.sample_ray(time=0.0, sample1=0.0, sample2=pos,
                                   sample3=mi.Point2f(0.5, 0.5))
        o = self._to_volume @ mi.Point3f(ray.o)
        d = dr.normalize(self._to_volume @ mi.Vector3f(ray.d))
        t0, t1, hit = box_span_drjit(o, d)
        return idx, shape, o, d, t0, t1, hit, (W, H)

    def _u(self, idx, i, seed):
        if self.stratified:
            return jitter_drjit(idx, i, seed)
        return mi.Float(0.5)

    def _samples(self, idx, i, t0, t1, seed):
        """t of sample i and of sample i + 1 (t1 after the last)."""
        n = self._n
        step = (t1 - t0) * self._inv_n
        t = t0 + (mi.Float(i) + self._u(idx, i, seed)) * step
        j = i + 1
        t_next = dr.select(j < n, t0 + (mi.Float(j) + self._u(idx, j, seed)) * step, t1)
        return t, t_next

    # ---------------------------------------------------------------- forward march
    def _march(self, idx, o, d, t0, t1, hit, seed, depth: bool = False):
        """(I_rgb, I_alpha) without AD; with ``depth`` also sum_i T_i alpha_i t_i."""
        field, n, min_T = self.field, self._n, self.min_transmittance

        def cond(i, T, C, D):
            return hit & (i < n) & (T > min_T)

        def body(i, T, C, D):
            t, t_next = self._samples(idx, i, t0, t1, seed)
            sigma, c = field.eval_primal(o + t * d, d)
            trans = dr.exp(-sigma * (t_next - t))
            w = T * (1.0 - trans)
            C = dr.fma(mi.Color3f(w), c, C)
            if depth:
                D = dr.fma(w, t, D)
            return i + 1, T * trans, C, D

        _, T, C, D = dr.while_loop((mi.UInt32(0), mi.Float(1.0), mi.Color3f(0.0),
                                    mi.Float(0.0)), cond, body,
                                   labels=("i", "T", "C", "D"), label="pica_volume forward",
                                   mode="symbolic")
        return (C, 1.0 - T, D) if depth else (C, 1.0 - T)

    def _background(self, idx, W, H):
        shape = tuple(self.background.shape)
        if shape[:2] == (1, 1):
            base = dr.zeros(mi.UInt32, dr.width(idx))
        elif shape[:2] == (H, W):
            base = idx * 3
        else:
            raise ValueError(f"pica_volume: background is {shape[1]}x{shape[0]}, the film "
                             f"{W}x{H}")
        bg = self.background.array
        return mi.Color3f(*(dr.gather(mi.Float, bg, base + c) for c in range(3)))

    def _compose(self, C, A, bg):
        """(pixel, dpixel/dI_rgb, dpixel/dI_alpha) of the totals ``C``, ``A`` over ``bg``."""
        gain = mi.Color3f(*(dr.gather(mi.Float, self.gain, c) for c in range(3)))
        bias = mi.Color3f(*(dr.gather(mi.Float, self.bias, c) for c in range(3)))
        if self.background_gain:
            return gain * (C + (1.0 - A) * bg) + bias, gain, -gain * bg
        return gain * C + A * bias + (1.0 - A) * bg, gain, bias - bg

    # ---------------------------------------------------------------- Mitsuba interface
    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        if self.field is None:
            raise RuntimeError("pica_volume: no field; call integrator.set_field(field) first")
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        seed = int(seed)
        with dr.suspend_grad():
            idx, shape, o, d, t0, t1, hit, (W, H) = self._rays(sensor)
            out = self._march(idx, o, d, t0, t1, hit, seed_offset(seed), self.depth)
            C, A = out[:2]
            L = self._compose(C, A, self._background(idx, W, H))[0]
            # one scatter of 4-vectors: per-channel scatters into one array would each launch
            # a kernel, marching the rays again
            n_ch = 5 if self.depth else 4
            data = dr.zeros(mi.Float, dr.width(idx) * n_ch)
            lanes = dr.arange(mi.UInt32, dr.width(idx))
            if self.depth:
                # t is in volume units: the volume frame scales the scene uniformly
                scale = dr.norm(self._to_volume.inverse() @ mi.Vector3f(1, 0, 0))
                D = dr.select(A > 1e-6, out[2] / A * scale, 0.0)
                dr.eval(L, A, D)  # one march; the channel scatters below only copy
                for k, v in enumerate((L.x, L.y, L.z, A, D)):
                    dr.scatter(data, v, lanes * 5 + k)
            else:
                dr.scatter(data, mi.Vector4f(L.x, L.y, L.z, A), lanes)
            dr.eval(data, C, A)
            self._remember(sensor, seed, C, A)
            return mi.TensorXf(data, shape[:2] + (n_ch,))

    def _remember(self, sensor, seed, C, A):
        self._seeds[(id(sensor), int(mi.sample_tea_32(seed, 1)[0]))] = seed
        self._seeds[(id(sensor), None)] = seed
        while len(self._seeds) > 32:
            self._seeds.popitem(last=False)
        self._totals[(id(sensor), seed)] = (C, A)
        while len(self._totals) > 8:
            self._totals.pop(next(iter(self._totals)))

    def _forward_seed(self, sensor, seed):
        """The seed of the forward render a backward pass belongs to: ``mi.render`` calls
        ``render_backward`` with a seed derived from the forward one."""
        key = (id(sensor), int(seed))
        if key in self._seeds:
            return self._seeds[key]
        return self._seeds.get((id(sensor), None), int(seed))

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        raise NotImplementedError("pica_volume: forward-mode derivatives are not implemented; "
                                  "use reverse mode (dr.backward)")

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        if self.field is None:
            raise RuntimeError("pica_volume: no field; call integrator.set_field(field) first")
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        with dr.suspend_grad():
            idx, _, o, d, t0, t1, hit, (W, H) = self._rays(sensor)
            seed = self._forward_seed(sensor, seed)
            totals = self._totals.get((id(sensor), seed))
            seed_var = seed_offset(seed)
            if totals is None or dr.width(totals[1]) != dr.width(idx):
                totals = self._march(idx, o, d, t0, t1, hit, seed_var)
            C, A = totals
            g = grad_in.array
            base = dr.arange(mi.UInt32, dr.width(idx)) * (5 if self.depth else 4)
            dL = mi.Color3f(*(dr.gather(mi.Float, g, base + c) for c in range(3)))
            dA = dr.gather(mi.Float, g, base + 3)

            with dr.resume_grad():
                bg = self._background(idx, W, H)
                L, dL_dC, dL_dA = self._compose(C, A, bg)
                dr.backward_from(dr.sum(dL * L), flags=_NO_GRAD_OK)
            d_rgb = dr.detach(dL_dC) * dL
            d_alpha = dA + dr.sum(dr.detach(dL_dA) * dL)
            self._replay(idx, o, d, t0, t1, hit, seed_var, C, A, d_rgb, d_alpha)
            dr.eval()

    def _replay(self, idx, o, d, t0, t1, hit, seed, C_total, A_total, d_rgb, d_alpha):
        """Front-to-back replay of the march, back-propagating every sample."""
        field, n, min_T = self.field, self._n, self.min_transmittance
        adjoint = field.adjoint()
        T_final = 1.0 - A_total
        acc0 = adjoint.begin(dr.width(idx)) if adjoint is not None else []

        def cond(i, T, C, acc):
            return hit & (i < n) & (T > min_T)

        def body(i, T, C, acc):
            t, t_next = self._samples(idx, i, t0, t1, seed)
            x, delta = o + t * d, t_next - t
            if adjoint is not None:
                sigma, c, saved = adjoint.eval_saved(x, d, True)
            else:
                with dr.resume_grad():
                    sigma_ad, c_ad = field.eval(x, d)
                sigma, c = dr.detach(sigma_ad), dr.detach(c_ad)
            trans = dr.exp(-sigma * delta)
            w = T * (1.0 - trans)
            T_next = T * trans
            C_next = dr.fma(mi.Color3f(w), c, C)
            behind = C_total - C_next
            d_c = d_rgb * w
            d_sigma = delta * (dr.sum(d_rgb * (T_next * c - behind)) + d_alpha * T_final)
            if adjoint is not None:
                acc = adjoint.backward(saved, d_sigma, d_c, acc, True)
            else:
                with dr.resume_grad():
                    dr.backward_from(sigma_ad * d_sigma + dr.sum(c_ad * d_c), flags=_NO_GRAD_OK)
            return i + 1, T_next, C_next, acc

        state = (mi.UInt32(0), mi.Float(1.0), mi.Color3f(0.0), acc0)
        _, _, _, acc = dr.while_loop(state, cond, body, labels=("i", "T", "C", "acc"),
                                     label="pica_volume replay", mode="symbolic")
        if adjoint is not None:
            adjoint.end(acc)

    def to_string(self):
        return (f"VolumeIntegrator[n_samples={self.n_samples}, stratified={self.stratified}, "
                f"depth={self.depth}, background_gain={self.background_gain}, "
                f"field={type(self.field).__name__ if self.field is not None else None}]")


mi.register_integrator("pica_volume", lambda props: VolumeIntegrator(props))
