"""The raster path: buffers land where the camera model says, and gradients are rasterizer-like
(checked against finite differences), for vertices, shader parameters and PyTorch producers."""
from __future__ import annotations

import numpy as np
import pytest

QUAD_P = np.array([[-60, -50, 0], [60, -40, 12], [50, 50, 0], [-50, 40, -10]], np.float32)
QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])
QUAD_UV = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)


def pinhole(W=48, H=40, f=55.0, cx=None, cy=None, fy=None, dist=None, yaw=0.0):
    """An OpenCV camera 300 mm in front of the origin, looking at it."""
    from pica_mi.capture.camera import Camera

    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    K = np.array([[f, 0, (W - 1) / 2 if cx is None else cx],
                  [0, fy or f, (H - 1) / 2 if cy is None else cy], [0, 0, 1.0]])
    return Camera(id="cam", K=K, R=R, t=np.array([0, 0, 300.0]), width=W, height=H,
                  dist=np.zeros(5) if dist is None else np.asarray(dist, float))


def project(cam, X):
    return cam.project(X)


CAMERA_ARGS = {
    "centred": {},
    "offset_principal_point": dict(cx=17.3, cy=25.8),
    "non_square_pixels": dict(fy=65.0, cx=20.0),
    "distorted": dict(dist=[0.12, -0.03, 0.002, -0.001, 0.0]),
    "rotated": dict(yaw=0.3, cx=26.0),
}


class _Cameras(dict):
    def __missing__(self, name):
        self[name] = pinhole(**CAMERA_ARGS[name])
        return self[name]


CAMERAS = _Cameras()


@pytest.mark.parametrize("name", list(CAMERA_ARGS))
def test_position_buffer_reprojects_onto_its_pixel(variant, name):
    from pica_mi.render.raster import RasterRenderer

    cam = CAMERAS[name]
    r = RasterRenderer(QUAD_P, QUAD_F, QUAD_UV, [cam])
    b = r.render_buffers(0).numpy()
    ys, xs = np.nonzero(b["mask"] > 0.5)
    assert len(xs) > 200
    uv, z = project(cam, b["position"][ys, xs])
    np.testing.assert_allclose(uv, np.stack([xs, ys], 1), atol=2e-3)
    np.testing.assert_allclose(b["depth"][ys, xs], z, rtol=1e-5)
    assert np.all(b["triangle_id"][ys, xs] >= 0) and np.all(b["triangle_id"][b["mask"] < 0.5] == -1)


def test_projected_vertices_land_on_the_mask(variant):
    from pica_mi.render.raster import RasterRenderer

    cam = CAMERAS["offset_principal_point"]
    # interior points of the quad (convex combinations away from the border) must be covered
    rng = np.random.default_rng(0)
    w = rng.dirichlet([4, 4, 4], size=200)
    tri = QUAD_F[rng.integers(0, 2, size=200)]
    pts = np.einsum("nk,nkd->nd", w, QUAD_P[tri])
    b = RasterRenderer(QUAD_P, QUAD_F, QUAD_UV, [cam]).render_buffers(0).numpy()
    uv, _ = project(cam, pts)
    px = np.round(uv).astype(int)
    assert np.all(b["mask"][px[:, 1], px[:, 0]] == 1.0)
    # and points well outside it are not
    far, _ = project(cam, np.array([[0.0, 65.0, 0.0], [75.0, 0.0, 0.0]]))
    px = np.round(far).astype(int)
    assert np.all(b["mask"][px[:, 1], px[:, 0]] == 0.0)


def _interior_pixels(mask, margin=2):
    from scipy.ndimage import binary_erosion

    return binary_erosion(mask > 0.5, iterations=margin)


def test_uv_and_depth_gradients_match_finite_differences(variant):
    import drjit as dr
    import mitsuba as mi
    from pica_mi.render.raster import RasterRenderer

    cam = CAMERAS["rotated"]
    r = RasterRenderer(QUAD_P, QUAD_F, QUAD_UV, [cam], buffers=("mask", "uv", "depth"))
    b0 = r.render_buffers(0).numpy()
    inside = _interior_pixels(b0["mask"])
    rng = np.random.default_rng(3)
    wu, wv, wd = (rng.normal(size=inside.shape) * inside for _ in range(3))

    def loss_np(P):
        r.set_vertices(P)
        b = r.render_buffers(0).numpy()
        return float(np.sum(wu * b["uv"][..., 0] + wv * b["uv"][..., 1] + 1e-3 * wd * b["depth"]))

    # analytic gradient through the rasterizer-style intersection; one weighted sum over the
    # whole output (see RasterRenderer.render on combining several slices of one render)
    weights = np.zeros(b0["mask"].shape + (4 + 1 + 2 + 1,), np.float32)
    weights[..., 5], weights[..., 6], weights[..., 7] = wu, wv, 1e-3 * wd
    r.set_vertices(QUAD_P)
    x = r.vertex_positions
    dr.enable_grad(x)
    r.params.update()
    dr.backward(dr.sum(mi.TensorXf(weights) * r.render(0)))
    grad = np.array(dr.grad(x)).reshape(-1, 3)
    assert np.abs(grad).max() > 1e-3

    eps = 0.05
    fd = np.zeros_like(grad)
    for i in range(4):
        for k in range(3):
            P = QUAD_P.copy(); P[i, k] += eps
            lp = loss_np(P)
            P[i, k] -= 2 * eps
            lm = loss_np(P)
            fd[i, k] = (lp - lm) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=2e-2, atol=2e-3 * np.abs(fd).max())


def test_follow_shape_would_freeze_uv(variant):
    """The opposite convention, for the record: with FollowShape the uv gradient vanishes."""
    import drjit as dr
    import mitsuba as mi
    from pica_mi.render.mesh import mitsuba_mesh
    from pica_mi.render.sensors import sensor_dict

    scene = mi.load_dict({"type": "scene", "m": mitsuba_mesh("m", QUAD_P, QUAD_F, QUAD_UV),
                          "s": sensor_dict(CAMERAS["centred"])})
    params = mi.traverse(scene)
    x = params["m.vertex_positions"]
    dr.enable_grad(x)
    params.update()
    sensor = scene.sensors()[0]
    ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(0.5, 0.5), mi.Point2f(0.5))
    si_default = scene.ray_intersect(ray)
    si_follow = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All | mi.RayFlags.FollowShape,
                                    coherent=True)
    dr.backward(si_default.uv.x)
    g_default = np.array(dr.grad(x))
    dr.clear_grad(x)
    dr.backward(si_follow.uv.x, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
    g_follow = np.array(dr.grad(x))
    assert np.abs(g_default).max() > 1e-4
    assert np.abs(g_follow).max() < 1e-9


def test_shader_parameter_gradient_matches_finite_differences(variant):
    import drjit as dr
    import mitsuba as mi
    from pica_mi.render.raster import RasterRenderer

    tex = np.random.default_rng(1).uniform(0.2, 0.8, size=(8, 8, 3)).astype(np.float32)
    bsdf = {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(tex),
                                               "filter_type": "bilinear", "raw": True}}
    r = RasterRenderer(QUAD_P, QUAD_F, QUAD_UV, [CAMERAS["centred"]], bsdf=bsdf,
                       buffers=("mask",))
    key = [k for k in r.params.keys() if k.endswith("reflectance.data")][0]
    w = np.random.default_rng(2).normal(size=(40, 48, 3)).astype(np.float32)

    def loss():
        return dr.sum(mi.TensorXf(w) * r.render(0)[..., 0:3])

    data = r.params[key]
    dr.enable_grad(data)
    r.params.update()
    dr.backward(loss())
    grad = np.array(dr.grad(data))
    assert np.abs(grad).max() > 1e-2
    base = np.array(data)
    eps = 1e-2
    for idx in [(3, 4, 0), (5, 2, 1), (1, 6, 2)]:
        vals = []
        for sgn in (1, -1):
            t = base.copy(); t[idx] += sgn * eps
            r.params[key] = mi.TensorXf(t); r.params.update()
            vals.append(float(np.array(loss())))
        fd = (vals[0] - vals[1]) / (2 * eps)
        assert fd == pytest.approx(grad[idx], rel=2e-2, abs=1e-3)


def test_gradients_reach_a_torch_producer(variant):
    import torch
    from pica_mi.render.raster import RasterRenderer

    cam = CAMERAS["rotated"]
    r = RasterRenderer(QUAD_P, QUAD_F, QUAD_UV, [cam], buffers=("mask", "uv"))
    inside = _interior_pixels(r.render_buffers(0).numpy()["mask"])
    weights = torch.tensor(np.random.default_rng(4).normal(size=inside.shape) * inside,
                           dtype=torch.float32)
    base = torch.tensor(QUAD_P)

    def loss_of(offset):
        verts = base + offset[None, :] * torch.tensor([1.0, 0.5, 0.0])
        img = r.render_torch(verts, 0)
        return (weights * img[..., 5]).sum()  # channel 5: uv.u (after RGB, A, mask)

    offset = torch.zeros(3, requires_grad=True)
    loss_of(offset).backward()
    g = offset.grad.detach().numpy()
    eps = 0.1
    with torch.no_grad():
        fd = (loss_of(torch.tensor([eps, 0, 0.0])) - loss_of(torch.tensor([-eps, 0, 0.0]))) / (2 * eps)
    assert abs(g[0]) > 1e-3
    assert g[0] == pytest.approx(float(fd), rel=3e-2)


def test_projective_mask_has_silhouette_gradients(variant):
    """d(covered pixels)/d(vertex) matches the derivative of the projected quad's area."""
    import drjit as dr
    import mitsuba as mi
    from pica_mi.render.raster import render_mask_projective

    cam = pinhole(W=64, H=64, f=70.0)
    x = dr.ravel(mi.Point3f(np.ascontiguousarray(QUAD_P.T)))
    dr.enable_grad(x)
    # wound to face the camera (area emitters are one-sided)
    mask, _ = render_mask_projective(QUAD_P, QUAD_F[:, ::-1], cam, spp=64, vertex_positions=x)
    dr.backward(dr.sum(mask))
    grad = np.array(dr.grad(x)).reshape(-1, 3)

    def area(P):
        uv, _ = cam.project(P.astype(np.float64))
        u, v = uv[:, 0], uv[:, 1]
        return 0.5 * abs(np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1)))

    assert float(np.array(dr.sum(mask))) == pytest.approx(area(QUAD_P), rel=0.02)
    fd = np.zeros((4, 3))
    for i in range(4):
        for k in range(2):  # in-plane motion changes the silhouette most
            P = QUAD_P.astype(np.float64).copy(); P[i, k] += 1e-3
            a1 = area(P); P[i, k] -= 2e-3
            fd[i, k] = (a1 - area(P)) / 2e-3
    np.testing.assert_allclose(grad[:, :2], fd[:, :2], rtol=0.15, atol=0.05 * np.abs(fd).max())


@pytest.mark.parametrize("subpixels", [1, 2])
def test_one_pass_render_matches_mi_render_and_its_gradients(variant, subpixels):
    """``render_differentiable`` (what PiCA trains with) gives mi.render's image, and the same
    vertex and shader gradients as mi.render's replayed backward."""
    import drjit as dr
    import mitsuba as mi
    from pica_mi.render.mesh import mitsuba_mesh
    from pica_mi.render.sensors import sensor_dict

    tex = np.random.default_rng(1).uniform(0.2, 0.8, size=(8, 8, 3)).astype(np.float32)
    bsdf = {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(tex),
                                               "filter_type": "bilinear", "raw": True}}
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "pica_raster", "buffers": "mask,uv", "subpixels": subpixels},
        "mesh": mitsuba_mesh("mesh", QUAD_P, QUAD_F, QUAD_UV, bsdf=bsdf),
        "sensor": sensor_dict(CAMERAS["rotated"]),
    })
    params = mi.traverse(scene)
    keys = ["mesh.vertex_positions",
            [k for k in params.keys() if k.endswith("reflectance.data")][0]]
    w = mi.TensorXf(np.random.default_rng(3).normal(size=(40, 48, 7)).astype(np.float32))
    results = []
    for one_pass in (False, True):
        for k in keys:
            dr.enable_grad(params[k])
        params.update()
        img = (scene.integrator().render_differentiable(scene, seed=0) if one_pass
               else mi.render(scene, params, seed=0))
        dr.backward(dr.sum(w * img))
        results.append([np.array(img)] + [np.array(dr.grad(params[k])) for k in keys])
        for k in keys:
            dr.disable_grad(params[k])
    (img_a, *grads_a), (img_b, *grads_b) = results
    assert img_a.shape == img_b.shape == (40, 48, 7)
    assert img_a[..., 4].max() == 1.0 and 0 < img_a[..., 4].mean() < 1
    if subpixels > 1:  # fractional coverage along the edges
        assert ((img_a[..., 4] > 0.01) & (img_a[..., 4] < 0.99)).any()
    np.testing.assert_allclose(img_b, img_a, atol=1e-5)
    for ga, gb in zip(grads_a, grads_b):
        assert np.abs(ga).max() > 1e-3
        np.testing.assert_allclose(gb, ga, rtol=1e-4, atol=1e-4 * np.abs(ga).max())
