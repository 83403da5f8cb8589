"""Texture-space rasterization and dilation (pica_mi.head.uvmap)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pica_mi.head.uvmap import UVRaster, dilate, rasterize_uv, texel_uv

ICT_DIR = Path(__file__).resolve().parents[2].parent / "shared/assets/ict-facekit"


def _quad(u0, v0, u1, v1):
    uvs = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    return uvs, faces


def _centres_in_box(S, u0, v0, u1, v1):
    uv = texel_uv(S).astype(np.float64)
    return (uv[..., 0] >= u0) & (uv[..., 0] <= u1) & (uv[..., 1] >= v0) & (uv[..., 1] <= v1)


def _jittered_grid(n, seed=0, jitter=0.3):
    """Triangulated [0,1]^2 grid of n x n cells, interior vertices jittered, random diagonals."""
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 1.0, n + 1)
    U, V = np.meshgrid(g, g, indexing="xy")
    uv = np.stack([U, V], -1).reshape(-1, 2)
    inner = (uv > 0) & (uv < 1)
    uv = uv + np.where(inner, rng.uniform(-jitter, jitter, uv.shape) / n, 0.0)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    flip = rng.uniform(size=a.shape) < 0.5
    t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(flip[:, None], np.stack([a, d, c], 1), np.stack([b, d, c], 1))
    faces = np.concatenate([t1, t2]).astype(np.int32)
    # Random winding: the rasterizer must accept both.
    swap = rng.uniform(size=len(faces)) < 0.5
    faces[swap] = faces[swap][:, [0, 2, 1]]
    return uv.astype(np.float32), faces


def test_quad_covers_exactly_its_texels():
    S = 97
    box = (0.23, 0.17, 0.71, 0.64)
    uvs, faces = _quad(*box)
    r = rasterize_uv(uvs, faces, S)
    assert isinstance(r, UVRaster) and r.size == S
    assert r.face_index.shape == (S, S) and r.face_index.dtype == np.int32
    assert r.barycentric.shape == (S, S, 3) and r.barycentric.dtype == np.float32
    expected = _centres_in_box(S, *box)
    np.testing.assert_array_equal(r.valid, expected)
    area = (box[2] - box[0]) * (box[3] - box[1])
    assert abs(r.valid.mean() - area) < 2.0 / S
    assert set(np.unique(r.face_index[r.valid])) == {0, 1}
    assert np.all(r.face_index[~r.valid] == -1)


def test_no_holes_on_shared_edge_through_texel_centres():
    # Corners on texel centres: the shared diagonal passes exactly through texel centres.
    S = 64
    lo, hi = 10.5 / S, 50.5 / S
    uvs, faces = _quad(lo, lo, hi, hi)
    r = rasterize_uv(uvs, faces, S)
    expected = _centres_in_box(S, lo - 1e-9, lo - 1e-9, hi + 1e-9, hi + 1e-9)
    assert expected.sum() == 41 * 41
    np.testing.assert_array_equal(r.valid, expected)
    # The diagonal texels (u == v) belong to one of the two triangles, with a valid barycentric.
    uv = texel_uv(S)
    diag = expected & np.isclose(uv[..., 0], uv[..., 1])
    assert diag.sum() == 41
    assert np.all(r.face_index[diag] >= 0)


def test_jittered_mesh_has_no_holes_and_bary_sum_to_one():
    uvs, faces = _jittered_grid(23, seed=3)
    S = 128
    r = rasterize_uv(uvs, faces, S)
    assert r.valid.all(), f"{(~r.valid).sum()} holes"
    b = r.barycentric.astype(np.float64)
    np.testing.assert_allclose(b.sum(-1), 1.0, atol=1e-5)
    assert b.min() > -1e-4 and b.max() < 1 + 1e-4
    # Every triangle of this fine mesh gets texels; none overlaps another's texels.
    assert len(np.unique(r.face_index)) > 0.9 * len(faces)


def test_interpolate_linear_function_exactly():
    uvs, faces = _jittered_grid(9, seed=1)
    S = 80
    r = rasterize_uv(uvs, faces, S)
    f = np.stack([3.0 * uvs[:, 0] - 2.0 * uvs[:, 1] + 1.0, uvs[:, 0] * 0.5], axis=1)
    got = r.interpolate(f, faces)
    uv = texel_uv(S).astype(np.float64)
    want = np.stack([3.0 * uv[..., 0] - 2.0 * uv[..., 1] + 1.0, uv[..., 0] * 0.5], axis=-1)
    assert got.shape == (S, S, 2)
    np.testing.assert_allclose(got, want, atol=1e-5)
    # Interpolating the UVs themselves gives the texel centres; 1D values work too.
    np.testing.assert_allclose(r.interpolate(uvs, faces), uv, atol=1e-5)
    np.testing.assert_allclose(r.interpolate(f[:, 0], faces), want[..., 0], atol=1e-5)


def test_interpolate_is_zero_where_invalid():
    uvs, faces = _quad(0.1, 0.1, 0.4, 0.4)
    r = rasterize_uv(uvs, faces, 32)
    vals = np.full((4, 3), 7.0)
    out = r.interpolate(vals, faces)
    assert np.all(out[~r.valid] == 0.0)
    np.testing.assert_allclose(out[r.valid], 7.0, atol=1e-5)


def test_row_zero_is_v_one():
    # A triangle in the top-left of uv space (u small, v near 1) lands in low rows and columns.
    S = 50
    uvs = np.array([[0.02, 0.98], [0.25, 0.98], [0.02, 0.75]], dtype=np.float32)
    r = rasterize_uv(uvs, np.array([[0, 1, 2]]), S)
    rows, cols = np.nonzero(r.valid)
    assert rows.size > 50
    assert rows.max() < 0.3 * S and cols.max() < 0.3 * S
    # and the same triangle at the bottom (v near 0) lands in the last rows
    uvs_b = uvs.copy()
    uvs_b[:, 1] = 1.0 - uvs_b[:, 1]
    rb, _ = np.nonzero(rasterize_uv(uvs_b, np.array([[0, 1, 2]]), S).valid)
    assert rb.min() > 0.7 * S
    # texel (i, j) centre convention
    uv = texel_uv(S)
    np.testing.assert_allclose(uv[0, 0], [0.5 / S, 1 - 0.5 / S], atol=1e-7)
    np.testing.assert_allclose(uv[S - 1, 3], [3.5 / S, 0.5 / S], atol=1e-7)


def test_degenerate_and_outside_triangles_cover_nothing():
    uvs = np.array([[0.1, 0.1], [0.5, 0.5], [0.9, 0.9],  # collinear
                    [1.2, 0.2], [1.8, 0.2], [1.5, 0.8]], dtype=np.float32)  # UDIM tile 1001
    r = rasterize_uv(uvs, np.array([[0, 1, 2], [3, 4, 5]]), 64)
    assert not r.valid.any()


def test_overlap_goes_to_the_deepest_triangle():
    # A large triangle and a small one inside it: texels well inside the small one are its own.
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0],
                    [0.1, 0.1], [0.4, 0.1], [0.1, 0.4]], dtype=np.float32)
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    r = rasterize_uv(uvs, faces, 64)
    uv = texel_uv(64)
    centre = np.argmin(np.linalg.norm(uv - [0.2, 0.2], axis=-1))
    assert r.face_index.ravel()[centre] == 1
    corner = np.argmin(np.linalg.norm(uv - [0.05, 0.9], axis=-1))
    assert r.face_index.ravel()[corner] == 0
    # coverage counts both triangles where they overlap
    assert r.coverage.ravel()[centre] == 2 and r.coverage.ravel()[corner] == 1
    assert 0.05 < r.overlap_fraction < 0.15  # small triangle area 0.045 of the big one's 0.5


def test_coverage_does_not_double_count_shared_edges():
    uvs, faces = _jittered_grid(23, seed=4)
    r = rasterize_uv(uvs, faces, 128)
    assert r.coverage.max() == 1 and r.overlap_fraction == 0.0
    lo, hi = 10.5 / 64, 50.5 / 64
    r = rasterize_uv(*_quad(lo, lo, hi, hi), 64)
    np.testing.assert_array_equal(r.coverage[r.valid] <= 1, True)


def test_50k_triangles_cover_every_texel_once():
    uvs, faces = _jittered_grid(160, seed=2)  # 51,200 triangles
    assert len(faces) > 50_000
    r = rasterize_uv(uvs, faces, 512)
    assert r.valid.all()
    # A tiling of the square: no texel centre strictly inside two triangles (centres on a
    # shared edge count for none), almost all strictly inside one.
    assert r.coverage.max() == 1 and (r.coverage == 1).mean() > 0.99
    assert r.overlap_fraction == 0.0
    # Each texel's triangle and barycentrics reproduce its centre.
    np.testing.assert_allclose(r.interpolate(uvs, faces), texel_uv(512), atol=2e-6)
    assert r.barycentric.min() >= -1e-4
    # Many distinct triangles are hit (no texel block left to one triangle).
    assert np.unique(r.face_index).size > 0.95 * len(faces)


def test_ict_head_layout():
    npz = ICT_DIR / "ict_facekit.npz"
    if not npz.exists():
        pytest.skip(f"ICT-FaceKit assets not found at {ICT_DIR}")
    d = np.load(npz)
    r = rasterize_uv(d["uvs"], d["face_uvs"], 512)
    # The face tile (u in [0, 1]) is almost fully covered by the face, eyeballs, occlusion.
    assert r.valid.mean() > 0.9
    pos = r.interpolate(d["vertices"] * 10.0, d["faces"])
    assert np.isfinite(pos).all()
    # Interpolated positions stay inside the covering triangle's bounding box.
    fi = r.face_index[r.valid]
    tri = (d["vertices"] * 10.0)[d["faces"][fi]]
    p = pos[r.valid]
    assert np.all(p >= tri.min(1) - 1e-3) and np.all(p <= tri.max(1) + 1e-3)


def test_dilate_fills_the_border():
    S = 16
    tex = np.zeros((S, S, 3), dtype=np.float32)
    valid = np.zeros((S, S), bool)
    valid[5:10, 5:10] = True
    tex[valid] = [0.2, 0.4, 0.6]
    tex[~valid] = 123.0  # garbage that must not leak
    out, grown = dilate(tex, valid, iterations=1, return_valid=True)
    ring = np.zeros_like(valid)
    ring[4:11, 4:11] = True
    np.testing.assert_array_equal(grown, ring)
    np.testing.assert_allclose(out[ring], np.broadcast_to([0.2, 0.4, 0.6], (ring.sum(), 3)),
                               atol=1e-6)
    assert np.all(out[~ring] == 0.0)
    np.testing.assert_array_equal(out[valid], tex[valid])
    assert out.dtype == np.float32
    # Mean of the valid neighbours.
    tex2 = np.zeros((S, S, 1), dtype=np.float32)
    v2 = np.zeros((S, S), bool)
    v2[8, 7] = v2[8, 9] = True
    tex2[8, 7] = 1.0
    tex2[8, 9] = 3.0
    out2 = dilate(tex2, v2, iterations=1)
    assert out2[8, 8, 0] == pytest.approx(2.0)
    assert out2[7, 6, 0] == pytest.approx(1.0)
    # Fill everything.
    full = dilate(tex, valid, iterations=None)
    np.testing.assert_allclose(full.reshape(-1, 3), np.broadcast_to([0.2, 0.4, 0.6], (S * S, 3)),
                               atol=1e-6)
    # 2D input
    assert dilate(tex[..., 0], valid, 2).shape == (S, S)
