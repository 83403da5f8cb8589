"""Coarse tracking mesh: size, UVs, transferred blendshapes / parts / landmarks."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pica_mi.head import coarse_mesh
from pica_mi.head.coarse import closest_points_on_mesh


def test_ict_coarse_size_and_uvs(ict_coarse, ict_head):
    c, m = ict_coarse
    assert 0.8 * 3000 <= c.num_vertices <= 1.2 * 3000
    assert 1.7 * c.num_vertices < c.num_faces < 2.1 * c.num_vertices
    assert c.uvs.min() >= 0 and c.uvs.max() <= 1
    assert c.face_uvs.max() < len(c.uvs)
    t = c.uvs[c.face_uvs].astype(np.float64)
    area = 0.5 * ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                  - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
    assert (area > 0).mean() > 0.99                           # layout kept, hardly any flips
    assert m.distance.max() < 2.0 and np.median(m.distance) < 0.3
    # each corner's uv is the dense surface's uv at that place (seams aside)
    keep = np.flatnonzero(ict_head.part_face_mask(["face", "head_and_neck"]))
    fi, bary, _ = closest_points_on_mesh(c.vertices, ict_head.vertices, ict_head.faces[keep])
    dense_uv = (bary[:, :, None] * ict_head.uvs[ict_head.face_uvs[keep[fi]]]).sum(1)
    err = np.linalg.norm(c.uvs[c.face_uvs] - dense_uv[c.faces], axis=-1)
    assert np.median(err) < 1e-3 and np.percentile(err, 95) < 5e-3
    assert m.parts == ("face", "head_and_neck")


def test_ict_coarse_drops_inner_parts(ict_coarse, ict_head):
    c, m = ict_coarse
    skin = ict_head.part_vertex_mask(["face", "head_and_neck"])
    assert skin[m.triangles].all()
    assert c.parts["teeth"].size == 0 and c.parts["eyeball_left"].size == 0
    assert c.parts["face"].size > 1000 and c.parts["hair"].size > 100
    assert set(c.parts) == set(ict_head.parts)


def test_ict_coarse_transfers_blendshapes(ict_coarse, ict_head):
    c, m = ict_coarse
    j = ict_head.expression_index("jawOpen")
    dense_chin = ict_head.expression_deltas[j, ict_head.landmarks["chin"]]
    coarse_chin = c.expression_deltas[c.expression_index("jawOpen"), c.landmarks["chin"]]
    assert np.linalg.norm(dense_chin) > 30
    assert np.linalg.norm(coarse_chin - dense_chin) < 2.0
    w = {"jawOpen": 0.6, "mouthSmile_L": 1.0, "eyeBlink_R": 0.4}
    a = {"identity003": 1.5}
    np.testing.assert_allclose(c.shape(identity=a, expression=w),
                               m.apply(ict_head.shape(identity=a, expression=w)), atol=1e-3)
    for name, i in c.landmarks.items():
        assert np.linalg.norm(c.vertices[i] - ict_head.vertices[ict_head.landmarks[name]]) < 8


def test_coarse_deterministic(ict_head, ict_coarse):
    c2, _ = coarse_mesh(ict_head, target_vertices=3000)
    c, _ = ict_coarse
    np.testing.assert_array_equal(c.vertices, c2.vertices)
    np.testing.assert_array_equal(c.faces, c2.faces)


def test_procedural_coarse_stays_closed(proc_head):
    c, m = coarse_mesh(proc_head, target_vertices=2000)
    assert m.parts is None
    assert 1600 <= c.num_vertices <= 2400
    tm = trimesh.Trimesh(c.vertices, c.faces, process=False)
    assert tm.is_watertight and tm.volume > 0
    assert c.uvs.min() >= 0 and c.uvs.max() <= 1
    j = proc_head.expression_index("jawOpen")
    dense = proc_head.expression_deltas[j, proc_head.landmarks["chin"]]
    coarse = c.expression_deltas[j, c.landmarks["chin"]]
    assert np.linalg.norm(coarse - dense) < 0.1 * np.linalg.norm(dense)
    assert c.region_weights().max() == 1.25


def test_coarse_bad_target(small_head):
    with pytest.raises(ValueError, match="not below"):
        coarse_mesh(small_head, target_vertices=10 ** 6)


def test_closest_points_on_mesh():
    box = trimesh.creation.box(extents=(2, 2, 2))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    q = np.array([[0, 0, 3.0], [0.2, -0.3, 1.5], [5, 5, 5], [0.1, 0.2, 0.95]])
    fi, bary, d = closest_points_on_mesh(q, v, f, k=8)
    cp = (bary[:, :, None] * v[f[fi]]).sum(1)
    np.testing.assert_allclose(d, [2.0, 0.5, np.sqrt(3 * 16), 0.05], atol=1e-9)
    np.testing.assert_allclose(cp, [[0, 0, 1], [0.2, -0.3, 1], [1, 1, 1], [0.1, 0.2, 1]],
                               atol=1e-9)
    assert (bary >= -1e-12).all() and np.allclose(bary.sum(1), 1)
