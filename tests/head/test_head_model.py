"""HeadModel: blendshape evaluation, parts, render mesh, npz round trip, validation errors."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pica_mi.head import HeadModel, load_head


def test_shape_dict_equals_manual_sum(small_head):
    h = small_head
    w = {"jawOpen": 0.7, "eyeBlink_L": 0.3, "mouthSmile_R": 1.0}
    a = {"nose_size": -1.5, "head_width": 0.5}
    manual = h.vertices.copy()
    for k, v in w.items():
        manual += v * h.expression_deltas[h.expression_index(k)]
    for k, v in a.items():
        manual += v * h.identity_deltas[h.identity_index(k)]
    np.testing.assert_allclose(h.shape(identity=a, expression=w), manual, atol=1e-4)
    arr = np.zeros(len(h.expression_names), np.float32)
    for k, v in w.items():
        arr[h.expression_index(k)] = v
    np.testing.assert_allclose(h.shape(expression=arr), h.shape(expression=w), atol=1e-5)
    assert not np.allclose(h.shape(expression=w), h.vertices, atol=1.0)
    np.testing.assert_array_equal(h.shape(), h.vertices)
    assert h.shape().dtype == np.float32 and h.shape().shape == (h.num_vertices, 3)


def test_unknown_names_and_bad_weights_raise(small_head):
    with pytest.raises(KeyError, match="jawOpen") as e:          # message lists valid names
        small_head.expression_index("jawOpened")
    assert "jawOpened" in str(e.value)
    with pytest.raises(KeyError, match="valid names"):
        small_head.shape(expression={"notAnExpression": 1.0})
    with pytest.raises(KeyError, match="identity"):
        small_head.shape(identity={"expression_of_doom": 1.0})
    with pytest.raises(ValueError, match="expected 12 values"):
        small_head.shape(expression=np.ones(3))


def test_parts_masks_and_faces(small_head):
    h = small_head
    pf = h.part_faces("mouth")
    assert len(pf) > 0
    assert np.isin(pf, h.parts["mouth"]).all()
    m = h.part_vertex_mask(["eye_L", "eye_R"])
    assert m.sum() == len(np.union1d(h.parts["eye_L"], h.parts["eye_R"]))
    assert h.part_vertex_mask("hair").sum() == len(h.parts["hair"])
    with pytest.raises(KeyError, match="valid parts"):
        h.part_vertex_mask("tentacles")


def test_region_weights(small_head):
    h = small_head
    w = h.region_weights()
    hi = h.part_vertex_mask(["mouth", "hair"])
    assert w.shape == (h.num_vertices,)
    assert np.all(w[hi] == 1.25) and np.all(w[~hi] == 0.25)
    w2 = h.region_weights(high_parts=("nose",), high=2.0, low=1.0)
    assert set(np.unique(w2)) == {1.0, 2.0}
    assert (w2 == 2.0).sum() == len(h.parts["nose"])


def test_render_mesh_splits_seams_and_reproduces_shape(small_head):
    h = small_head
    pos_idx, uvs, faces = h.render_mesh()
    assert len(pos_idx) == len(uvs) > h.num_vertices            # seams / poles were split
    assert faces.shape == h.faces.shape
    shape = h.shape(expression={"jawOpen": 1.0})
    np.testing.assert_array_equal(shape[pos_idx][faces], shape[h.faces])
    np.testing.assert_array_equal(uvs[faces], h.uvs[h.face_uvs])
    # every (vertex, uv) pair appears once
    pairs = np.stack([pos_idx, np.round(uvs[:, 0] * 1e6), np.round(uvs[:, 1] * 1e6)], 1)
    assert len(np.unique(pairs, axis=0)) == len(pairs)


def test_npz_round_trip(small_head, tmp_path):
    p = small_head.save_npz(tmp_path / "head.npz")
    back = HeadModel.load_npz(p)
    for f in dataclasses.fields(HeadModel):
        a, b = getattr(small_head, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype
        elif isinstance(a, dict):
            assert a.keys() == b.keys()
            for k in a:
                np.testing.assert_array_equal(a[k], b[k])
        else:
            assert a == b
    assert load_head(p).num_vertices == small_head.num_vertices
    with np.load(p) as d:
        assert int(d["pica_mi_head_format"]) == 1
        assert d["expression_deltas"].dtype == np.float32


def _copy(h, **kw):
    return dataclasses.replace(h, **kw)


def test_validate_names_the_problem(small_head):
    h = small_head
    assert h.validate() is h
    bad_faces = h.faces.copy()
    bad_faces[3, 1] = h.num_vertices + 5
    with pytest.raises(ValueError, match="face indices out of range"):
        _copy(h, faces=bad_faces).validate()
    with pytest.raises(ValueError, match="expression_deltas must be"):
        _copy(h, expression_deltas=h.expression_deltas[:, :-1]).validate()
    nan = h.expression_deltas.copy()
    nan[h.expression_index("eyeBlink_R"), 7, 0] = np.nan
    with pytest.raises(ValueError, match="NaN.*eyeBlink_R"):
        _copy(h, expression_deltas=nan).validate()
    nan_v = h.vertices.copy()
    nan_v[0, 0] = np.nan
    with pytest.raises(ValueError, match="vertices contain"):
        _copy(h, vertices=nan_v).validate()
    with pytest.raises(ValueError, match="uvs outside"):
        _copy(h, uvs=h.uvs + 2.0).validate()
    with pytest.raises(ValueError, match="identity_names"):
        _copy(h, identity_names=h.identity_names[:-1]).validate()
    with pytest.raises(ValueError, match="missing landmarks"):
        _copy(h, landmarks={}).validate()
    with pytest.raises(ValueError, match="landmark 'chin'"):
        _copy(h, landmarks={**h.landmarks, "chin": -1}).validate()


def test_load_head_specs(tmp_path):
    h = load_head("procedural:20")
    assert h.name == "procedural20" and h.num_vertices == 36 * 19 + 2   # 36 columns, 19 rings
    with pytest.raises(FileNotFoundError):
        load_head(tmp_path / "nope.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="neither"):
        load_head(tmp_path / "other.npz")
