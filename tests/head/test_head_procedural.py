"""The built-in procedural head: closed mesh, UV layout, plausible, local expressions."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pica_mi.head import REQUIRED_LANDMARKS, procedural_head
from pica_mi.head.procedural import EXPRESSIONS, IDENTITIES, procedural_uv_masks


def _self_intersections(vertices, faces) -> int:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().selected_face_number()


def _uv_signed_areas(h):
    t = h.uvs[h.face_uvs].astype(np.float64)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def test_counts_and_closed_mesh(proc_head):
    h = proc_head
    assert 4000 <= h.num_vertices <= 8000
    assert h.num_faces == 2 * h.num_vertices - 4                  # genus-0 closed triangle mesh
    m = trimesh.Trimesh(h.vertices, h.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert 3.5e6 < m.volume < 6.5e6                               # positive = outward normals
    assert m.is_volume


def test_dimensions_and_frame(proc_head):
    h = proc_head
    v = h.vertices
    np.testing.assert_allclose((v.min(0) + v.max(0)) / 2, 0, atol=1e-3)
    skull = v[h.part_vertex_mask(["hair", "face"]) & ~h.part_vertex_mask("ears")]
    width, depth = np.ptp(skull[:, 0]), np.ptp(skull[:, 2])
    crown_to_chin = v[:, 1].max() - v[h.landmarks["chin"], 1]
    assert 140 < width < 170 and 180 < depth < 240 and 200 < crown_to_chin < 250
    assert v[h.landmarks["nose_tip"], 2] == pytest.approx(v[:, 2].max())   # face towards +Z


def test_uv_layout(proc_head):
    h = proc_head
    assert h.uvs.min() >= 0 and h.uvs.max() <= 1
    area = _uv_signed_areas(h)
    assert (area > 0).all()                                       # no flipped / folded uvs
    assert area.sum() == pytest.approx(1.0, abs=0.05)   # covered once (pole fans leave gaps)
    face = h.part_face_mask("face")
    assert area[face].sum() > 0.45                                # the face is large in UV
    # nearly undistorted on the face: singular values of d(surface)/d(uv) within ~x1.6
    p = h.vertices[h.faces].astype(np.float64)
    t = h.uvs[h.face_uvs].astype(np.float64)
    jac = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], -1) @ np.linalg.inv(
        np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]], -1))
    s = np.linalg.svd(jac, compute_uv=False)
    core = face & ~h.part_face_mask(["mouth_interior", "ears"])
    assert np.median(s[core, 0] / s[core, 1]) < 1.6


def test_render_mesh_reproduces_shape(proc_head):
    pos_idx, uvs, faces = proc_head.render_mesh()
    w = {"jawOpen": 0.8, "mouthSmile_L": 0.5, "eyeBlink_R": 1.0}
    s = proc_head.shape(expression=w)
    np.testing.assert_array_equal(s[pos_idx][faces], s[proc_head.faces])
    assert uvs.min() >= 0 and uvs.max() <= 1
    m = trimesh.Trimesh(s[pos_idx], faces, process=False)
    assert not m.is_watertight                                    # split at the seam...
    assert len(pos_idx) - proc_head.num_vertices < 0.1 * proc_head.num_vertices   # ...only there


def test_landmarks_and_parts(proc_head):
    h = proc_head
    p = {k: h.vertices[i] for k, i in h.landmarks.items()}
    assert set(REQUIRED_LANDMARKS) <= set(p)
    assert p["eye_L"][0] > 20 and p["eye_R"][0] < -20
    np.testing.assert_allclose(p["eye_L"] * [-1, 1, 1], p["eye_R"], atol=1e-3)  # symmetric
    assert p["forehead"][1] > p["brow_L"][1] > p["eye_L"][1] > p["nose_tip"][1] \
        > p["mouth_center"][1] > p["chin"][1]
    assert p["mouth_corner_L"][0] - p["mouth_corner_R"][0] > 40
    face, hair, neck = (h.part_vertex_mask(n) for n in ("face", "hair", "neck"))
    assert not (face & hair).any() and not (face & neck).any() and not (hair & neck).any()
    assert (face | hair | neck).all()
    for n in ("mouth", "eye_L", "eye_R", "brows", "nose", "eye_region_L", "mouth_interior"):
        assert h.parts[n].size > 5 and face[h.parts[n]].all(), n
    assert h.vertices[h.parts["hair"], 1].mean() > 30
    assert h.landmarks["eye_L"] in h.parts["eye_L"]
    assert np.isin(h.parts["eye_L"], h.parts["eye_region_L"]).all()
    assert h.landmarks["mouth_center"] in h.parts["mouth_interior"]


def _moved(h, name):
    return np.linalg.norm(h.expression_deltas[h.expression_index(name)], axis=1)


def _near(h, landmark, radius):
    return np.linalg.norm(h.vertices - h.vertices[h.landmarks[landmark]], axis=1) < radius


def test_every_expression_moves_several_mm(proc_head):
    assert proc_head.expression_names == list(EXPRESSIONS)
    for name in EXPRESSIONS:
        d = _moved(proc_head, name)
        assert d.max() > 2.0, name
        jaw = name == "jawOpen"                                   # moves the whole lower head
        assert (d > 0.5).mean() < (0.45 if jaw else 0.15), name   # local, not global
        assert d[proc_head.parts["hair"]].max() < (3.0 if jaw else 1.0), name   # skull stays
        for pole in (0, proc_head.num_vertices - 1):
            assert d[pole] == 0


def test_jaw_open(proc_head):
    h = proc_head
    dj = h.expression_deltas[h.expression_index("jawOpen")]
    chin = h.landmarks["chin"]
    assert dj[chin, 1] < -15 and dj[chin, 2] < 0                  # down and back
    for lm in ("eye_L", "eye_R", "nose_tip", "forehead", "brow_L"):
        assert np.linalg.norm(dj[h.landmarks[lm]]) < 0.5, lm
    # the mouth band opens: vertical extent of the band at the midline
    band = h.parts["mouth_interior"]
    mid = band[np.abs(h.vertices[band, 0]) < 3]
    open_ = h.shape(expression={"jawOpen": 1.0})
    assert np.ptp(h.vertices[mid, 1]) < 3 and np.ptp(open_[mid, 1]) > 15


def test_eye_blink_is_local_and_closes(proc_head):
    h = proc_head
    d = _moved(h, "eyeBlink_L")
    assert d[_near(h, "eye_L", 20)].max() > 2.0
    assert d[_near(h, "eye_R", 30)].max() < 1e-3
    dr = _moved(h, "eyeBlink_R")
    assert dr[_near(h, "eye_R", 20)].max() == pytest.approx(d[_near(h, "eye_L", 20)].max(),
                                                            rel=1e-3)
    # the opening (central columns) collapses to a small fraction of its height
    closed = h.shape(expression={"eyeBlink_L": 1.0})
    op = h.parts["eye_L"]
    inner = op[np.abs(h.vertices[op, 0] - h.vertices[h.landmarks["eye_L"], 0]) < 6]
    assert np.ptp(h.vertices[inner, 1]) > 5
    assert np.ptp(closed[inner, 1]) < 0.3 * np.ptp(h.vertices[inner, 1])


def test_smile_brows_cheeks(proc_head):
    h = proc_head
    ds = h.expression_deltas[h.expression_index("mouthSmile_L")]
    assert ds[h.landmarks["mouth_corner_L"], 1] > 3
    assert np.linalg.norm(ds[h.landmarks["mouth_corner_R"]]) < 0.5
    df = h.expression_deltas[h.expression_index("mouthFrown_R")]
    assert df[h.landmarks["mouth_corner_R"], 1] < -3
    for name in ("browInnerUp", "browOuterUp_L"):
        db = _moved(h, name)
        assert db[_near(h, "brow_L", 25)].max() > 4, name
        assert db[_near(h, "mouth_center", 30)].max() < 0.1, name
    assert _moved(h, "browOuterUp_L")[_near(h, "brow_R", 25)].max() < 0.2
    dp = h.expression_deltas[h.expression_index("cheekPuff")]
    n = np.asarray(trimesh.Trimesh(h.vertices, h.faces, process=False).vertex_normals)
    assert (dp * n).sum(1).max() > 5                              # outwards


def test_identity_modes(proc_head):
    assert proc_head.identity_names == list(IDENTITIES)
    for name in IDENTITIES:
        d = np.linalg.norm(proc_head.identity_deltas[proc_head.identity_index(name)], axis=1)
        assert d.max() > 1.0, name
    d = proc_head.identity_deltas[proc_head.identity_index("head_width")]
    x = proc_head.vertices[:, 0]
    assert (d[x > 60, 0] > 0).all() and (d[x < -60, 0] < 0).all()


def test_no_self_intersections(proc_head):
    h = proc_head
    assert _self_intersections(h.vertices, h.faces) == 0
    for name in EXPRESSIONS:
        assert _self_intersections(h.shape(expression={name: 1.0}), h.faces) == 0, name
    rng = np.random.default_rng(7)
    for _ in range(3):
        s = h.shape(identity=rng.uniform(-2, 2, len(IDENTITIES)),
                    expression=rng.uniform(0, 1, len(EXPRESSIONS)))
        assert _self_intersections(s, h.faces) == 0
    # the check itself can fail: push the nose tip through the head
    bad = h.vertices.copy()
    bad[h.landmarks["nose_tip"], 2] -= 250
    assert _self_intersections(bad, h.faces) > 0


def test_deterministic_and_resolution():
    a, b = procedural_head(32), procedural_head(32)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.expression_deltas, b.expression_deltas)
    assert a.num_vertices == 56 * 31 + 2
    with pytest.raises(ValueError, match="resolution"):
        procedural_head(8)


def test_uv_masks_match_parts(proc_head):
    masks = procedural_uv_masks(256)
    assert {"eye_L", "iris_R", "mouth_interior", "lips", "brows", "hair"} <= set(masks)
    h = proc_head

    def sample(mask, vertex):
        corner = np.argwhere(h.faces == vertex)[0]
        u, v = h.uvs[h.face_uvs[corner[0], corner[1]]]
        return mask[int((1 - v) * 255.999), int(u * 255.999)]

    assert sample(masks["eye_L"], h.landmarks["eye_L"]) > 0.9
    assert sample(masks["eye_R"], h.landmarks["eye_L"]) == 0
    assert sample(masks["mouth_interior"], h.landmarks["mouth_center"]) > 0.5
    assert sample(masks["hair"], h.landmarks["forehead"]) < 0.1
    assert sample(masks["hair"], int(np.argmax(h.vertices[:, 1]))) > 0.9


def test_preview_png(small_head, tmp_path):
    from pica_mi.head.preview import preview_png

    p = preview_png(small_head, tmp_path / "p.png", size=48, views=("front",),
                    expressions=[("neutral", {}), ("jaw", {"jawOpen": 1.0})],
                    texture=np.full((4, 4, 3), 0.5))
    assert p.stat().st_size > 1000 and p.read_bytes()[:4] == b"\x89PNG"
