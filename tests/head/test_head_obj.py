"""OBJ reader/writer: corner formats, polygons, relative indices, gzip."""
from __future__ import annotations

import numpy as np
import pytest

from pica_mi.head.obj import fan_triangulate, read_obj, read_obj_vertices, write_obj

_OBJ = """# test
o thing
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0.5 2 0 1 0 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
usemtl m
f 1/1/1 2/2/1 3/3/1 4/4/1
f 4//1 3//1 5//1
f -2/-2 -3/-3 -1/-1
"""


def test_read_obj_formats(tmp_path):
    p = tmp_path / "t.obj"
    p.write_text(_OBJ)
    m = read_obj(p)
    assert m.vertices.shape == (5, 3) and m.uvs.shape == (4, 2)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [3, 2, 4], [3, 2, 4]])
    np.testing.assert_array_equal(m.face_uvs[:2], [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(m.face_uvs[2], [-1, -1, -1])     # v//vn has no vt
    np.testing.assert_array_equal(m.face_uvs[3], [2, 1, 3])        # relative vt indices
    np.testing.assert_array_equal(m.polygon_first_triangle, [0, 2, 3])
    np.testing.assert_array_equal(read_obj_vertices(p), m.vertices)


def test_fan_triangulation_order():
    tri, first = fan_triangulate(np.array([4, 3, 5]))
    np.testing.assert_array_equal(first, [0, 2, 3])
    np.testing.assert_array_equal(tri, [[0, 1, 2], [0, 2, 3], [4, 5, 6],
                                        [7, 8, 9], [7, 9, 10], [7, 10, 11]])
    with pytest.raises(ValueError):
        fan_triangulate(np.array([2]))


@pytest.mark.parametrize("name", ["quad.obj", "quad.obj.gz"])
def test_write_read_round_trip_quads(tmp_path, name):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(6, 3))
    uv = rng.uniform(size=(7, 2))
    quads = np.array([[0, 1, 2, 3], [2, 3, 4, 5]])
    quv = np.array([[0, 1, 2, 3], [4, 5, 6, 0]])
    m = read_obj(write_obj(tmp_path / name, v, quads, uv, quv))
    np.testing.assert_allclose(m.vertices, v, atol=1e-6)
    np.testing.assert_allclose(m.uvs, uv, atol=1e-6)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [2, 3, 4], [2, 4, 5]])
    np.testing.assert_array_equal(m.face_uvs, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 0]])


def test_out_of_range_index_raises(tmp_path):
    p = tmp_path / "bad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(ValueError, match="out of range"):
        read_obj(p)
