"""ICT-FaceKit: compact npz loader and the importer for the original OBJ folder layout."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from pica_mi.head import import_ict_folder, load_head, load_ict_npz
from pica_mi.head.model import REQUIRED_LANDMARKS
from pica_mi.head.obj import write_obj


def test_npz_shapes_units_and_frame(ict_head, ict_dir):
    h = ict_head
    assert h.units == "mm"
    assert h.vertices.shape == (26719, 3) and h.vertices.dtype == np.float32
    assert h.faces.shape == (52220 - 1224, 3) and h.faces.dtype == np.int32  # no helper shells
    assert h.face_uvs.shape == h.faces.shape and h.uvs.shape == (28911, 2)
    assert h.uvs.min() >= 0 and h.uvs.max() <= 1            # UDIM tiles packed into [0, 1]
    assert h.expression_deltas.shape == (57, 26719, 3) and h.expression_deltas.dtype == np.float32
    assert h.identity_deltas.shape == (80, 26719, 3) and h.identity_deltas.dtype == np.float32
    assert "jawOpen" in h.expression_names and h.identity_names[0] == "identity000"
    skin = h.part_vertex_mask(["face", "head_and_neck"])
    lo, hi = h.vertices[skin].min(0), h.vertices[skin].max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-3)     # origin = skin bbox centre
    assert 200 < hi[1] - lo[1] < 400                           # head + neck height in mm
    assert 200 < hi[0] - lo[0] < 300                           # shoulders incl.
    with np.load(ict_dir / "ict_facekit.npz") as d:
        j = list(d["expression_names"]).index("jawOpen")
        np.testing.assert_allclose(h.expression_deltas[j],
                                   d["expression_deltas"][j].astype(np.float32) * 10, rtol=1e-6)
        np.testing.assert_allclose(np.ptp(h.vertices, 0), np.ptp(d["vertices"], 0) * 10,
                                   rtol=1e-5)


def test_ict_landmarks_are_anatomical(ict_head):
    h = ict_head
    assert set(REQUIRED_LANDMARKS) <= set(h.landmarks)
    p = {k: h.vertices[i] for k, i in h.landmarks.items()}
    assert p["eye_L"][0] > 20 and p["eye_R"][0] < -20               # subject's left at +X
    assert p["mouth_corner_L"][0] > 15 and p["mouth_corner_R"][0] < -15
    assert p["forehead"][1] > p["brow_L"][1] > p["eye_L"][1] > p["nose_tip"][1] \
        > p["mouth_center"][1] > p["chin"][1]
    assert p["nose_tip"][2] >= h.vertices[h.parts["face"], 2].max() - 1.0
    assert 55 < np.linalg.norm(p["eye_L"] - p["eye_R"]) < 75          # interpupillary
    # the ICT eyeBlink_L closes the subject's left eye
    d = np.linalg.norm(h.expression_deltas[h.expression_index("eyeBlink_L")], axis=1)
    near_l = np.linalg.norm(h.vertices - p["eye_L"], axis=1) < 25
    near_r = np.linalg.norm(h.vertices - p["eye_R"], axis=1) < 25
    assert d[near_l].max() > 5 and d[near_r].max() < 0.5


def test_geometric_landmarks_close_to_json(ict_dir, ict_head):
    g = load_ict_npz(ict_dir, landmarks="geometric")
    for k, i in ict_head.landmarks.items():
        dist = np.linalg.norm(ict_head.vertices[i] - g.vertices[g.landmarks[k]])
        assert dist < 15.0, (k, dist)


def test_semantic_parts(ict_head):
    h = ict_head
    mouth = h.part_vertex_mask("mouth")
    assert h.part_vertex_mask(["teeth", "gums_and_tongue", "mouth_socket"])[mouth].sum() > 0
    assert mouth[h.parts["teeth"]].all()
    lips = h.vertices[h.parts["lips"]]
    assert np.abs(lips[:, 1] - h.vertices[h.landmarks["mouth_center"], 1]).max() < 17
    hair = h.vertices[h.parts["hair"]]
    assert hair[:, 2].mean() < 0 and hair[:, 1].mean() > 0          # back / top of the head
    assert not np.intersect1d(h.parts["hair"], h.parts["neck"]).size
    w = h.region_weights()
    assert w[h.parts["teeth"]].min() == 1.25 and w[h.parts["eyeball_left"]].max() == 0.25


@pytest.fixture(scope="module")
def obj_folder(ict_dir, tmp_path_factory):
    folder = tmp_path_factory.mktemp("ict_objs")
    for name in ("generic_neutral_mesh.obj.gz", "jawOpen.obj.gz", "identity000.obj.gz"):
        shutil.copy(ict_dir / name, folder / name)
    return folder


def test_obj_folder_matches_npz(obj_folder, ict_head):
    h = import_ict_folder(obj_folder)
    assert h.expression_names == ["jawOpen"] and h.identity_names == ["identity000"]
    np.testing.assert_allclose(h.vertices, ict_head.vertices, atol=1e-3)
    np.testing.assert_array_equal(h.faces, ict_head.faces)
    np.testing.assert_array_equal(h.face_uvs, ict_head.face_uvs)
    np.testing.assert_allclose(h.uvs, ict_head.uvs, atol=1e-6)
    ref_jaw = ict_head.expression_deltas[ict_head.expression_index("jawOpen")]
    ref_id = ict_head.identity_deltas[ict_head.identity_index("identity000")]
    for got, ref in ((h.expression_deltas[0], ref_jaw), (h.identity_deltas[0], ref_id)):
        assert np.abs(ref).max() > 10                                # a real, large offset
        np.testing.assert_allclose(got, ref, atol=0.1)               # float16 cm -> 0.1 mm
    assert set(h.parts) == set(ict_head.parts)
    assert set(REQUIRED_LANDMARKS) <= set(h.landmarks)               # geometric (no json)
    assert load_head(obj_folder).expression_names == ["jawOpen"]


def test_obj_folder_wrong_vertex_count(obj_folder, tmp_path):
    for p in obj_folder.iterdir():
        shutil.copy(p, tmp_path / p.name)
    write_obj(tmp_path / "mouthBroken.obj", np.zeros((10, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match=r"mouthBroken\.obj has 10 vertices.*26719"):
        import_ict_folder(tmp_path)


def test_obj_folder_without_neutral(tmp_path):
    write_obj(tmp_path / "jawOpen.obj", np.zeros((3, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(FileNotFoundError, match="generic_neutral_mesh"):
        import_ict_folder(tmp_path)


def test_load_head_finds_ict(ict_dir):
    h = load_head(ict_dir / "ict_facekit.npz")
    assert h.name == "ict" and h.num_vertices == 26719


def test_no_two_surfaces_share_texels_and_helper_shells_are_not_drawn(ict_head):
    """The face tile is the face's alone (each eyeball has a square of its own), and ICT's
    transparent helper shells have no faces (they would hide the eyes)."""
    from pica_mi.head.ict import HELPER_SHELLS, ICT_PARTS
    from pica_mi.head.uvmap import rasterize_uv

    faces, uvs, face_uvs = (np.asarray(a) for a in (ict_head.faces, ict_head.uvs,
                                                    ict_head.face_uvs))
    ranges = {n: (a, b) for n, a, b in ICT_PARTS}
    for shell in HELPER_SHELLS:
        a, b = ranges[shell]
        assert not ((faces >= a) & (faces < b)).any(), shell
    cover = {}
    for name in ("face", "head_and_neck", "eyeball_left", "eyeball_right", "teeth"):
        a, b = ranges[name]
        on = (faces[:, 0] >= a) & (faces[:, 0] < b)
        cover[name] = rasterize_uv(uvs, face_uvs[on], 128).valid
        assert cover[name].sum() > 20, name
    names = list(cover)
    for i, x in enumerate(names):
        for y in names[i + 1:]:
            assert (cover[x] & cover[y]).sum() <= 5, (x, y)
def test_eye_charts_have_their_own_uv_space(ict_head):
    """The eye surfaces ICT lays over the face tile are moved to the free bottom-row slot, so
    no eyeball, eye-blend or eye-occlusion texel is painted over the face's skin."""
    from pica_mi.head.uvmap import rasterize_uv

    eyes = ict_head.part_face_mask(["eyeball_left", "eyeball_right", "eye_blend_left",
                                    "eye_blend_right", "eye_occlusion_left",
                                    "eye_occlusion_right"])
    uv = ict_head.uvs[ict_head.face_uvs[eyes]]
    assert uv[..., 0].min() >= 0.5 - 1e-6 and uv[..., 0].max() <= 0.75 + 1e-6
    assert uv[..., 1].min() >= -1e-6 and uv[..., 1].max() <= 0.25 + 1e-6
    skin = ict_head.part_face_mask(["face", "head_and_neck"])
    on_skin = rasterize_uv(ict_head.uvs, ict_head.face_uvs[skin], 256).valid
    on_eyes = rasterize_uv(ict_head.uvs, ict_head.face_uvs[eyes], 256).valid
    assert on_eyes.sum() > 100 and (on_skin & on_eyes).sum() < 0.002 * on_skin.sum()
