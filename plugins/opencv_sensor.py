"""``pica_opencv``: an OpenCV pinhole camera with radial-tangential distortion."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi


class OpenCVSensor(mi.Sensor):
    r"""
    Pinhole camera with a full OpenCV intrinsic matrix and distortion, for cameras that
    Mitsuba's ``perspective`` sensor cannot represent (``fx != fy``, skew, distortion).

    ``to_world`` is the OpenCV camera-to-world transform (camera looks along +z, x right,
    y down). A film position (x, y) in [0, 1]^2 maps to the OpenCV pixel
    ``(x W - 0.5, y H - 0.5)`` (OpenCV puts pixel centres at integers), which is undistorted
    with a few fixed-point iterations and turned into a ray.

    Used by pica-mi's own integrators (``pica_raster``, ``pica_volume``); Mitsuba's C++
    integrators should be given the ``perspective`` sensor, which pica-mi builds whenever
    the camera allows it.

    .. pluginparameters::

     * - fx, fy, cx, cy, skew
       - |float|
       - Intrinsics in pixels, OpenCV convention
     * - k1, k2, p1, p2, k3
       - |float|
       - Distortion coefficients (Default: 0)
     * - to_world
       - |transform|
       - OpenCV camera-to-world transform
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.fx = props.get("fx")
        self.fy = props.get("fy")
        self.cx = props.get("cx")
        self.cy = props.get("cy")
        self.skew = props.get("skew", 0.0)
        self.dist = [props.get(k, 0.0) for k in ("k1", "k2", "p1", "p2", "k3")]
        self.undistort_iterations = props.get("undistort_iterations", 10)
        self.m_needs_sample_3 = False

    def _undistort(self, xd, yd):
        k1, k2, p1, p2, k3 = self.dist
        if not any(self.dist):
            return xd, yd
        x, y = mi.Float(xd), mi.Float(yd)
        for _ in range(self.undistort_iterations):
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x = (xd - dx) / radial
            y = (yd - dy) / radial
        return x, y

    def sample_ray(self, time, sample1, sample2, sample3, active=True):
        size = mi.ScalarVector2f(self.film().size())
        u = sample2.x * size.x - 0.5
        v = sample2.y * size.y - 0.5
        yd = (v - self.cy) / self.fy
        xd = (u - self.cx - self.skew * yd) / self.fx
        x, y = self._undistort(xd, yd)
        to_world = self.world_transform()
        d = dr.normalize(to_world @ mi.Vector3f(x, y, 1.0))
        o = to_world @ mi.Point3f(0.0, 0.0, 0.0)
        ray = mi.Ray3f(o, d)
        ray.time = time
        return ray, mi.Spectrum(1.0)

    def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
        ray, weight = self.sample_ray(time, sample1, sample2, sample3, active)
        return mi.RayDifferential3f(ray), weight

    def bbox(self):
        p = self.world_transform() @ mi.ScalarPoint3f(0.0)
        return mi.ScalarBoundingBox3f(p, p)

    def to_string(self):
        return (f"OpenCVSensor[fx={self.fx}, fy={self.fy}, cx={self.cx}, cy={self.cy}, "
                f"dist={self.dist}]")


mi.register_sensor("pica_opencv", lambda props: OpenCVSensor(props))
