"""Multiface layout: KRT parsing, OBJ meshes, the reader / writer round trip and bad input."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from pica_mi.capture import (Capture, CaptureError, MultifaceWriter, linear_to_srgb, read_krt,
                             read_obj, write_image, write_krt, write_obj)
from pica_mi.capture.multiface import format_krt, parse_krt

from .conftest import make_camera, tetra_mesh


def assert_8bit_equal(actual, expected):
    """Equal to 8-bit sRGB quantisation."""
    diff = np.abs(linear_to_srgb(actual) - linear_to_srgb(np.clip(expected, 0, 1)))
    assert np.max(diff) <= 0.5 / 255 + 1e-6


# ---------------------------------------------------------------------------- KRT
def test_krt_round_trip(tmp_path, rng):
    cams = [make_camera(f"40000{i}", rng, dist=[0.1 * i, -0.01, 0.001, 0.002, 0.003])
            for i in range(4)]
    path = write_krt(tmp_path / "KRT", cams)
    back = read_krt(path, {c.id: c.size for c in cams})
    assert list(back) == [c.id for c in cams]
    for c in cams:
        assert back[c.id].allclose(c, atol=1e-12)


def test_krt_parsing_is_tolerant_of_whitespace(tmp_path, rng):
    cams = [make_camera("a", rng), make_camera("b", rng)]
    text = format_krt(cams)
    messy = "\n\n" + "\n".join(line + "  \t" for line in text.strip().splitlines()) + "\n\n\n"
    (tmp_path / "KRT").write_text(messy.replace("\n", "\r\n"))
    entries = parse_krt(tmp_path / "KRT")
    assert [e["id"] for e in entries] == ["a", "b"]
    np.testing.assert_allclose(entries[1]["t"], cams[1].t, atol=1e-12)
    (tmp_path / "KRT2").write_text(text.rstrip("\n"))  # final block without blank line
    assert [e["id"] for e in parse_krt(tmp_path / "KRT2")] == ["a", "b"]


def _krt_lines(rng) -> list[str]:
    return format_krt([make_camera("400001", rng), make_camera("400002", rng)]).splitlines()


@pytest.mark.parametrize("edit, text, line", [
    (lambda L: L[:13], "truncated", 14),                       # last block lost its last row
    (lambda L: L[:5] + [""] + L[5:], "truncated", 6),           # blank line inside a block
    (lambda L: L[:2] + ["1.0 abc 3.0"] + L[3:], "non-numeric", 3),
    (lambda L: L[:4] + ["0 0 0 0"] + L[5:], "distortion needs 5", 5),
    (lambda L: L[:5] + ["1 0 0 0 5"] + L[6:], "needs 4 numbers", 6),
    (lambda L: L[:9] + ["400001"] + L[10:], "duplicate camera id", 10),
    (lambda L: L[:5] + ["2 0 0 0", "0 2 0 0", "0 0 2 0"] + L[8:], "not orthonormal", 6),
])
def test_bad_krt_raises_naming_file_and_line(tmp_path, rng, edit, text, line):
    path = tmp_path / "KRT"
    path.write_text("\n".join(edit(_krt_lines(rng))) + "\n")
    with pytest.raises(CaptureError, match=text) as info:
        parse_krt(path)
    msg = str(info.value)
    assert f"{path}:{line}" in msg
    assert "\n" not in msg


# ---------------------------------------------------------------------------- OBJ
def test_obj_round_trip_and_formats(tmp_path, rng):
    v, f, uv, fuv = tetra_mesh(rng)
    obj = read_obj(write_obj(tmp_path / "m.obj", v, f, uv, fuv))
    np.testing.assert_array_equal(obj["vertices"], v)  # float32 written exactly
    np.testing.assert_array_equal(obj["faces"], f)
    np.testing.assert_array_equal(obj["uvs"], uv)
    np.testing.assert_array_equal(obj["face_uvs"], fuv)
    assert obj["faces"].dtype == np.int32 and obj["uvs"].dtype == np.float32
    # v//vn and negative (relative) indices, comments, normals
    (tmp_path / "n.obj").write_text("# c\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\n"
                                    "f 1//1 2//1 3//1\nf -3//1 -2//1 -1//1\n")
    obj = read_obj(tmp_path / "n.obj")
    np.testing.assert_array_equal(obj["faces"], [[0, 1, 2], [0, 1, 2]])
    assert obj["uvs"].shape == (0, 2) and obj["face_uvs"].shape == (0, 3)


@pytest.mark.parametrize("face, text", [
    ("f 1 2 3 4", "polygon"), ("f 1/1 2/1 9/1", "out of range"), ("f 1/1 2/1 3/7", "out of range"),
    ("f 0/1 1/1 2/1", "index 0"), ("f 1/1 2/x 3/1", "non-integer")])
def test_bad_obj_raises_naming_file_and_line(tmp_path, face, text):
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nf 1/1 2/1 3/1\n" + face + "\n")
    with pytest.raises(CaptureError, match=text) as info:
        read_obj(path)
    assert f"{path}:7" in str(info.value)


# ---------------------------------------------------------------------------- capture
def test_multiface_round_trip(multiface_capture):
    root, cams, written = multiface_capture
    cap = Capture.open(root)
    assert cap.format == "multiface"
    assert cap.camera_ids == [c.id for c in cams]
    for c in cams:
        assert cap.cameras[c.id].allclose(c, atol=1e-12)
    assert cap.segments == {"A": ["000000", "000001", "000002"], "B": ["000005", "000010"]}
    assert list(cap.frames())[3] == ("B", "000005")
    for key, value in written.items():
        kind = key[0]
        if kind == "image":
            got = cap.image(*key[1:])
            assert got.shape == value.shape and got.dtype == np.float32
            assert_8bit_equal(got, value)
        elif kind == "mask":
            assert np.max(np.abs(cap.mask(*key[1:]) - value)) <= 0.5 / 255 + 1e-7
        elif kind == "bg":
            assert_8bit_equal(cap.background(key[1]), value)
        elif kind == "mesh":
            np.testing.assert_array_equal(cap.tracked_mesh(*key[1:]), value)
        elif kind == "pose":
            np.testing.assert_allclose(cap.head_pose(*key[1:]), value, atol=1e-12)
        elif kind == "texture":
            assert_8bit_equal(cap.texture(*key[1:]), value)
    faces, uvs, fuv = cap.mesh_topology()
    for got, want in zip((faces, uvs, fuv), written["topology"]):
        np.testing.assert_array_equal(got, want)
    assert cap.manifest["format"] == "test capture"
    assert cap.manifest["image_sizes"] == {c.id: [c.width, c.height] for c in cams}
    assert cap.has_image("A", 1, cams[0].id)  # int frames are zero padded
    s = cap.summary()
    assert s["num_cameras"] == 3 and s["num_frames"] == 5
    assert s["segments"] == {"A": 3, "B": 2}
    assert s["resolutions"] == {"32x24": 3}
    for key in ("images", "masks"):
        assert s[key] == {"present": 15, "missing": 0}
    for key in ("tracked_meshes", "head_poses", "textures"):
        assert s[key] == {"present": 5, "missing": 0}
    assert s["backgrounds"] == {"present": 3, "missing": 0}
    assert cap.validate() == []
    assert cap.validate(check_images=True) == []


def test_camera_in_head_projects_head_local_mesh_like_world(multiface_capture):
    root, cams, written = multiface_capture
    cap = Capture.open(root)
    verts = cap.tracked_mesh("A", "000001")
    pose = cap.head_pose("A", "000001")
    world = verts @ pose[:, :3].T + pose[:, 3]
    uv_w, _ = cap.cameras[cams[1].id].project(world)
    uv_h, _ = cap.camera_in_head("A", "000001", cams[1].id).project(verts.astype(float))
    np.testing.assert_allclose(uv_h, uv_w, atol=1e-6)


def test_missing_pieces_are_none_and_reported(multiface_capture):
    root, cams, _ = multiface_capture
    (root / "masks" / "A" / cams[0].id / "000001.png").unlink()
    (root / "tracked_mesh" / "B" / "000010.obj").unlink()
    (root / "images" / "A" / cams[2].id / "000002.png").unlink()
    cap = Capture.open(root)
    assert cap.mask("A", "000001", cams[0].id) is None
    assert cap.tracked_mesh("B", "000010") is None
    assert not cap.has_image("A", "000002", cams[2].id)
    with pytest.raises(CaptureError, match="000002.png"):
        cap.image("A", "000002", cams[2].id)
    s = cap.summary()
    assert s["masks"] == {"present": 14, "missing": 1}
    assert s["images"] == {"present": 14, "missing": 1}
    problems = cap.validate()
    assert any("1 of 3 images missing" in p and cams[2].id in p for p in problems)
    assert any(p.startswith("masks: 1 missing") for p in problems)
    assert any(p.startswith("tracked meshes: 1 missing") for p in problems)


def test_image_sizes_come_from_images_without_manifest(multiface_capture):
    root, cams, _ = multiface_capture
    (root / "manifest.json").unlink()
    cap = Capture.open(root)
    assert cap.manifest == {}
    assert all(cap.cameras[c.id].size == c.size for c in cams)
    assert set(cap.size_source.values()) == {"image"}


def test_mesh_only_capture_estimates_sizes(tmp_path, rng):
    cams = [make_camera("c0", rng)]
    w = MultifaceWriter(tmp_path)
    write_krt(tmp_path / "KRT", cams)
    v, f, uv, fuv = tetra_mesh(rng)
    w.write_tracked_mesh("S", 3, v, f, uv, fuv)
    cap = Capture.open(tmp_path / "KRT")
    assert cap.segments == {"S": ["000003"]}
    np.testing.assert_array_equal(cap.tracked_mesh("S", 3), v)
    assert cap.head_pose("S", 3) is None
    assert any("estimated" in p for p in cap.validate())


def test_unknown_camera_folder_raises_naming_it(multiface_capture):
    root, cams, _ = multiface_capture
    shutil.copytree(root / "images" / "A" / cams[0].id, root / "images" / "A" / "999999")
    with pytest.raises(CaptureError, match="not in KRT") as info:
        Capture.open(root)
    assert "999999" in str(info.value)


def test_wrong_size_image_raises_when_read(multiface_capture, rng):
    root, cams, _ = multiface_capture
    bad = root / "images" / "B" / cams[1].id / "000005.png"
    write_image(bad, rng.uniform(size=(10, 12, 3)))
    cap = Capture.open(root)
    assert cap.image("B", "000010", cams[1].id).shape == (24, 32, 3)
    with pytest.raises(CaptureError) as info:
        cap.image("B", "000005", cams[1].id)
    msg = str(info.value)
    assert str(bad) in msg and "12x10" in msg and "32x24" in msg
    assert any(str(bad) in p for p in cap.validate(check_images=True))


def test_mesh_with_wrong_vertex_count_raises(multiface_capture, rng):
    root, _, written = multiface_capture
    faces, uvs, fuv = written["topology"]
    v = np.vstack([written[("mesh", "A", "000002")], [[1.0, 2.0, 3.0]]]).astype(np.float32)
    write_obj(root / "tracked_mesh" / "A" / "000002.obj", v, faces, uvs, fuv)
    cap = Capture.open(root)
    assert cap.tracked_mesh("A", "000001").shape == (4, 3)
    with pytest.raises(CaptureError) as info:
        cap.tracked_mesh("A", "000002")
    msg = str(info.value)
    assert "000002.obj" in msg and "5 vertices" in msg and "has 4" in msg


def test_truncated_png_in_capture_raises_naming_it(multiface_capture):
    root, cams, _ = multiface_capture
    path = root / "images" / "A" / cams[0].id / "000000.png"
    path.write_bytes(path.read_bytes()[:60])
    cap = Capture.open(root)
    with pytest.raises(CaptureError, match="truncated") as info:
        cap.image("A", 0, cams[0].id)
    assert str(path) in str(info.value)
    assert any("000000.png" in p for p in cap.validate(check_images=True))


def test_empty_or_foreign_folders_raise(tmp_path, rng):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CaptureError, match="neither") as info:
        Capture.open(empty)
    assert "empty" in str(info.value)
    with pytest.raises(CaptureError, match="does not exist"):
        Capture.open(tmp_path / "nothing_here")
    krt_only = tmp_path / "krt_only"
    write_krt(krt_only / "KRT", [make_camera("c", rng)])
    with pytest.raises(CaptureError, match="no frames") as info:
        Capture.open(krt_only)
    assert "krt_only" in str(info.value)
    no_cams = tmp_path / "no_cams"
    no_cams.mkdir()
    (no_cams / "KRT").write_text("\n")
    with pytest.raises(CaptureError, match="no cameras") as info:
        Capture.open(no_cams)
    assert "KRT" in str(info.value)


def test_lazy_loading_and_bounded_cache(multiface_capture, monkeypatch):
    import pica_mi.capture.capture as capture_mod

    root, cams, _ = multiface_capture
    calls = []
    real = capture_mod.read_image
    monkeypatch.setattr(capture_mod, "read_image", lambda *a, **k: calls.append(a) or real(*a, **k))
    cap = Capture.open(root, cache_size=2)
    cap.summary()
    cap.validate()
    assert calls == []  # opening, summarising and presence checks decode nothing
    for seg, frame in cap.frames():
        for cam in cap.camera_ids:
            cap.image(seg, frame, cam)
    assert len(calls) == 15
    assert len(cap._cache) <= 2
    first = cap.image("B", "000010", cams[2].id)  # the last one read: a cache hit
    assert len(calls) == 15
    first[:] = -1.0  # callers get copies; the cache is untouched
    assert cap.image("B", "000010", cams[2].id).min() >= 0.0


def test_writer_checks_cameras_and_names(tmp_path, rng):
    cams = [make_camera("c0", rng)]
    w = MultifaceWriter(tmp_path)
    w.write_cameras(cams)
    with pytest.raises(CaptureError, match="12x10.*32x24"):
        w.write_image("S", 0, "c0", np.zeros((10, 12, 3)))
    with pytest.raises(CaptureError, match="'zz'"):
        w.write_image("S", 0, "zz", np.zeros((24, 32, 3)))
    with pytest.raises(CaptureError, match="segment"):
        w.write_image("../up", 0, "c0", np.zeros((24, 32, 3)))
    with pytest.raises(CaptureError, match="orthonormal"):
        w.write_head_pose("S", 0, np.hstack([2 * np.eye(3), np.zeros((3, 1))]))
    w.write_manifest({"note": "x"})
    cap_manifest = __import__("json").loads((tmp_path / "manifest.json").read_text())
    assert cap_manifest == {"note": "x", "image_sizes": {"c0": [32, 24]}}
    assert not any(p.name.endswith(".tmp") or ".tmp." in p.name for p in tmp_path.rglob("*"))


def test_obj_mixed_corner_formats(tmp_path):
    path = tmp_path / "mixed.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\nf 1/1/1 2/1 3/1/1\n")
    np.testing.assert_array_equal(read_obj(path)["faces"], [[0, 1, 2], [0, 1, 2]])
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\nf 1 2 3\n")
    with pytest.raises(CaptureError, match="mixed.obj.*some face corners"):
        read_obj(path)
