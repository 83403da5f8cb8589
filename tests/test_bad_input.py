"""Bad input for every reader and every CLI command.

Each case breaks one thing in a tiny capture, head model or run folder written to tmp_path and
checks (a) the reader API: a specific exception whose message names the file and the problem,
and (b) the CLI: exit 2 and exactly one line ``pica-mi: error: <file>: <problem>`` on stderr,
no traceback (``info`` reports problems of a capture it could open on stdout and exits 1, as
documented). The last section checks that failing commands leave earlier outputs intact and
no temporary or half-written files.
"""
from __future__ import annotations

import dataclasses

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pica_mi.capture import (Camera, Capture, CaptureError, MultifaceWriter, read_image,
                             read_krt, read_obj, write_image)
from pica_mi.io import atomic_path
from pica_mi.capture.multiface import read_head_pose

REPO = Path(__file__).resolve().parents[1]
SEGMENTS = ("E001_neutral", "E002_smile")
CAMS = ("400000", "400001", "400002")
W, H = 16, 12


# ---------------------------------------------------------------------------- tiny inputs
def _cameras() -> list[Camera]:
    out = []
    for i, cid in enumerate(CAMS):
        a = 2 * np.pi * i / len(CAMS)
        out.append(Camera.look_at(cid, [600 * np.sin(a), 0, 600 * np.cos(a)], [0, 0, 0],
                                  [0, 1, 0], 30.0, W, H))
    return out


def _tetra():
    v = np.array([[0, 0, 0], [60, 0, 0], [0, 60, 0], [0, 0, 60]], np.float32)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5]], np.float32)
    fuv = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 4, 3]], np.int32)
    return v, f, uv, fuv


def write_capture(root: Path) -> Path:
    """3 cameras (16x12), 2 segments x 2 frames: images, tracked meshes (a tetrahedron), head
    poses, textures and the manifest."""
    w = MultifaceWriter(root)
    cams = _cameras()
    w.write_cameras(cams)
    v, f, uv, fuv = _tetra()
    rng = np.random.default_rng(0)
    for seg in SEGMENTS:
        for fr in (0, 1):
            for c in cams:
                w.write_image(seg, fr, c.id, rng.uniform(0.2, 0.8, (H, W, 3)))
            w.write_tracked_mesh(seg, fr, v + fr, f, uv, fuv)
            w.write_head_pose(seg, fr, np.hstack([np.eye(3), np.zeros((3, 1))]))
            w.write_texture(seg, fr, np.full((16, 16, 3), 0.3))
    return root


def write_exr_raw(path: Path, rgb: np.ndarray) -> Path:
    """An EXR as is (write_image refuses non-finite values)."""
    import OpenEXR

    channels = {n: np.ascontiguousarray(rgb[:, :, i], dtype=np.float32)
                for i, n in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))
    return path


def image(root: Path, seg="E001_neutral", cam="400001", frame="000001") -> Path:
    return root / "images" / seg / cam / f"{frame}.png"


def mesh(root: Path, seg="E002_smile", frame="000001") -> Path:
    return root / "tracked_mesh" / seg / f"{frame}.obj"


def stray_files(root: Path) -> list[Path]:
    """Temporary files an interrupted atomic write would leave."""
    return [p for p in root.rglob("*") if ".tmp" in p.name]


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return write_capture(tmp_path_factory.mktemp("bad_input") / "capture")


@pytest.fixture
def cap(pristine, tmp_path) -> Path:
    """A fresh copy of the tiny capture to break."""
    return Path(shutil.copytree(pristine, tmp_path / "capture"))


# ---------------------------------------------------------------------------- CLI helpers
def cli(capsys, *argv) -> tuple[int, str, str]:
    from pica_mi.cli.main import main

    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_cli_error(result, *needles) -> str:
    """Exit 2, one line ``pica-mi: error: ...`` on stderr holding every needle."""
    rc, _, err = result
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert lines[0].startswith("pica-mi: error: "), err
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def assert_info_problem(result, *needles) -> str:
    """``info``: exit 1 and a problem line on stdout holding every needle, nothing on stderr."""
    rc, out, err = result
    assert rc == 1 and err == "", (rc, err)
    hits = [line for line in out.splitlines()
            if line.startswith("  - ") and all(str(n) in line for n in needles)]
    assert len(hits) == 1, out
    return hits[0].strip()


def edit_lines(path: Path, fn) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def set_token(row: int, col: int, value: str):
    def fn(lines):
        toks = lines[row].split()
        toks[col] = value
        lines[row] = " ".join(toks)
        return lines
    return fn


# ---------------------------------------------------------------------------- KRT, folders
# KRT blocks are 9 lines: id, K x3, distortion, [R|t] x3, blank (camera 400000 on lines 1-8)
KRT_CASES = {
    "truncated mid-camera": (lambda L: L[:12], "KRT:13", "truncated block"),
    "non-numeric token": (set_token(1, 0, "abc"), "KRT:2", "non-numeric value 'abc' in K row 1"),
    "too few numbers": (set_token(4, 0, ""), "KRT:5", "distortion needs 5 numbers, got 4"),
    "fx = 0": (set_token(1, 0, "0"), "KRT:1", "fx and fy must be > 0"),
    "singular K (last row 0 0 0)": (lambda L: L[:3] + ["0 0 0"] + L[4:], "KRT:1",
                                    "K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]"),
    "R not orthonormal": (set_token(5, 0, "2.5"), "KRT:6", "rotation is not orthonormal"),
    "R a reflection": (lambda L: L[:5] + [" ".join(str(-float(t)) for t in L[5].split()[:3])
                                          + " " + L[5].split()[3]] + L[6:],
                       "KRT:6", "det -1"),
    "NaN in R": (set_token(6, 1, "nan"), "KRT:7", "non-finite value in [R|t] row 2"),
    "inf in t": (set_token(7, 3, "inf"), "KRT:8", "non-finite value in [R|t] row 3"),
    "duplicate id": (lambda L: L[:9] + ["400000"] + L[10:], "KRT:10", "duplicate camera id"),
    "no cameras": (lambda L: [""], "KRT", "no cameras"),
}


@pytest.mark.parametrize("case", KRT_CASES, ids=list(KRT_CASES))
def test_bad_krt(cap, capsys, case):
    edit, where, problem = KRT_CASES[case]
    edit_lines(cap / "KRT", edit)
    readers = [lambda: Capture.open(cap)]
    if case != "no cameras":  # an empty KRT is an empty dict to read_krt, an error to a capture
        readers.append(lambda: read_krt(cap / "KRT"))
    for read in readers:
        with pytest.raises(CaptureError) as exc:
            read()
        assert str(cap / where) in str(exc.value) and problem in str(exc.value)
    assert_cli_error(cli(capsys, "info", cap), cap / where, problem)


def _empty(root):
    shutil.rmtree(root)
    root.mkdir()


FOLDER_CASES = {
    "empty folder": (_empty, "", "neither a Multiface capture"),
    "missing folder": (shutil.rmtree, "", "capture path does not exist"),
    "no frames": (lambda r: [shutil.rmtree(r / d) for d in ("images", "tracked_mesh")], "",
                  "capture has no frames"),
    "camera folder not in KRT": (
        lambda r: shutil.copytree(r / "images/E001_neutral/400000", r / "images/E001_neutral/9"),
        "images/E001_neutral/9", "camera folder '9' is not in KRT"),
    "manifest not JSON": (lambda r: (r / "manifest.json").write_text("{oops"), "manifest.json",
                          "cannot read manifest"),
    "manifest image_sizes garbled": (
        lambda r: (r / "manifest.json").write_text('{"image_sizes": {"400000": "big"}}'),
        "manifest.json", "image_sizes['400000'] must be [W, H]"),
}


@pytest.mark.parametrize("case", FOLDER_CASES, ids=list(FOLDER_CASES))
def test_bad_capture_folder(cap, capsys, case):
    edit, where, problem = FOLDER_CASES[case]
    edit(cap)
    with pytest.raises(CaptureError) as exc:
        Capture.open(cap)
    assert str(cap / where).rstrip("/") in str(exc.value) and problem in str(exc.value)
    assert_cli_error(cli(capsys, "info", cap), problem)


# ---------------------------------------------------------------------------- images
def _wrong_size(p):
    write_image(p, np.zeros((5, 7, 3)))


def _truncate(p):
    p.write_bytes(p.read_bytes()[:-30])


def _flip_idat_byte(p):
    data = bytearray(p.read_bytes())
    data[45] ^= 0xFF  # inside the IDAT chunk (starts at byte 33)
    p.write_bytes(bytes(data))


def _exr(values):
    def fn(p):
        rgb = np.full((H, W, 3), 0.5, np.float32)
        rgb.reshape(-1)[:len(values)] = values
        write_exr_raw(p.with_suffix(".exr"), rgb)
        p.unlink()
    return fn


def _exr_truncated(p):
    q = write_exr_raw(p.with_suffix(".exr"), np.full((H, W, 3), 0.5, np.float32))
    q.write_bytes(q.read_bytes()[:120])
    p.unlink()


def png_bomb(path: Path, width=20000, height=20000, bits=16) -> Path:
    """A small PNG whose IHDR declares ``width`` x ``height`` RGB pixels (a decompression
    bomb's header) followed by a short IDAT and IEND: valid chunk structure and CRCs."""
    import struct
    import zlib

    def chunk(ctype: bytes, body: bytes) -> bytes:
        return (struct.pack(">I", len(body)) + ctype + body
                + struct.pack(">I", zlib.crc32(ctype + body) & 0xFFFFFFFF))

    path.write_bytes(b"\x89PNG\r\n\x1a\n"
                     + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, bits, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\0" * 4096)) + chunk(b"IEND", b""))
    return path


BOMB = "declares 20000 x 20000 pixels, above the limit of 67108864 pixels"

IMAGE_CASES = {
    "missing image": (lambda p: p.unlink(), ".png", "file not found", "images missing"),
    "wrong size": (_wrong_size, ".png", "image is 7x5, expected 16x12 (WxH)", None),
    "truncated PNG": (_truncate, ".png", "truncated PNG", None),
    "corrupt PNG (CRC)": (_flip_idat_byte, ".png", "corrupt PNG (CRC mismatch in IDAT", None),
    "not a PNG": (lambda p: p.write_bytes(b"GIF89a, honestly not a png"), ".png",
                  "not a PNG file (bad signature)", None),
    "EXR with NaN/inf": (_exr([np.nan, np.inf, -np.inf]), ".exr",
                         "3 non-finite (NaN/inf) values", None),
    "truncated EXR": (_exr_truncated, ".exr", "cannot read EXR", None),
    "16-bit PNG bomb": (png_bomb, ".png", BOMB, None),
    "8-bit PNG bomb": (lambda p: png_bomb(p, bits=8), ".png", BOMB, None),
}


@pytest.mark.parametrize("case", IMAGE_CASES, ids=list(IMAGE_CASES))
def test_bad_image(cap, capsys, case):
    edit, ext, problem, info_problem = IMAGE_CASES[case]
    target = image(cap)
    edit(target)
    path = target.with_suffix(ext)
    if path.exists():
        with pytest.raises(CaptureError) as exc:
            read_image(path, expect_size=(W, H))
        assert str(exc.value).startswith(f"{path}: {problem}")
    c = Capture.open(cap)
    with pytest.raises(CaptureError) as exc:
        c.image("E001_neutral", "000001", "400001")
    assert str(exc.value).startswith(f"{path}: {problem}")
    # presence problems show without --check, broken files with it
    assert_info_problem(cli(capsys, "info", cap, "--check"), path, info_problem or problem)


def test_image_bomb_texture_is_refused_before_decoding(cap, capsys):
    """A 16-bit PNG texture declaring 20000 x 20000 pixels (no expected size to catch it) is
    refused from its header: read_image, Capture.texture and info --check, in little memory."""
    import tracemalloc

    tex = png_bomb(cap / "unwrapped_uv_1024" / "E001_neutral" / "average" / "000001.png")
    c = Capture.open(cap)
    tracemalloc.start()
    try:
        for read in (lambda: read_image(tex), lambda: c.texture("E001_neutral", "000001")):
            with pytest.raises(CaptureError) as exc:
                read()
            assert str(exc.value).startswith(f"{tex}: {BOMB}")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 50e6, peak
    assert_info_problem(cli(capsys, "info", cap, "--check"), tex, BOMB)


@pytest.mark.parametrize("ext", [".png", ".exr", ".jpg"])
def test_image_pixel_limit_from_the_environment(tmp_path, monkeypatch, ext):
    """PICA_MI_MAX_IMAGE_PIXELS lowers (or raises) the limit, for every format and bit
    depth; a garbled value is one clear error."""
    from PIL import Image

    from pica_mi.capture import read_mask

    rgb = np.full((H, W, 3), 0.5, np.float32)
    paths = [tmp_path / f"a{ext}"]
    if ext == ".jpg":
        Image.fromarray(np.full((H, W, 3), 128, np.uint8)).save(paths[0])
    else:
        write_image(paths[0], rgb)
    if ext == ".png":
        paths.append(write_image(tmp_path / "b16.png", rgb, bit_depth=16))
    monkeypatch.setenv("PICA_MI_MAX_IMAGE_PIXELS", str(W * H - 1))
    for path in paths:
        for read in (read_image, read_mask):
            with pytest.raises(CaptureError) as exc:
                read(path)
            assert str(exc.value).startswith(
                f"{path}: declares {W} x {H} pixels, above the limit of {W * H - 1} pixels")
    monkeypatch.setenv("PICA_MI_MAX_IMAGE_PIXELS", str(W * H))
    assert read_image(paths[0]).shape == (H, W, 3)
    monkeypatch.setenv("PICA_MI_MAX_IMAGE_PIXELS", "lots")
    with pytest.raises(CaptureError, match="PICA_MI_MAX_IMAGE_PIXELS: must be a positive "
                                           "integer, got 'lots'"):
        read_image(paths[0])


def test_nan_exr_in_a_transforms_json_capture(cap, capsys, tmp_path):
    from pica_mi.capture import write_transforms_json

    tj = write_transforms_json(Capture.open(cap), tmp_path / "tj")
    data = json.loads(tj.read_text())
    png = tj.parent / data["frames"][0]["file_path"]
    rgb = np.full((H, W, 3), 0.5, np.float32)
    rgb[3, 4, 1] = np.nan
    exr = write_exr_raw(png.with_suffix(".exr"), rgb)
    data["frames"][0]["file_path"] = str(exr.relative_to(tj.parent))
    tj.write_text(json.dumps(data))
    with pytest.raises(CaptureError, match="1 non-finite"):
        Capture.open(tj).image("default", "000000", exr.stem)
    assert_info_problem(cli(capsys, "info", tj.parent, "--check"), exr, "non-finite")


# ---------------------------------------------------------------------------- meshes, poses
def _extra_vertex(p):
    p.write_text(p.read_text().replace("v ", "v 1 2 3\nv ", 1))


def _swap_face(p):
    p.write_text(p.read_text().replace("f 1/1 3/3 2/2", "f 1/1 2/2 3/3"))


MESH_CASES = {
    "wrong vertex count": (_extra_vertex, "tracked_mesh", "mesh has 5 vertices, the topology"),
    "other topology": (_swap_face, "tracked_mesh",
                       "faces differ from the topology (from "),
    "face index out of range": (lambda p: p.write_text(p.read_text() + "f 1/1 2/2 99/3\n"),
                                "read_obj",
                                ":15: vertex index 99 out of range (file has 4 vertices)"),
    "uv index out of range": (lambda p: p.write_text(p.read_text() + "f 1/1 2/2 3/9\n"),
                              "read_obj", ":15: texture coordinate index 9 out of range"),
    "quad face": (lambda p: p.write_text(p.read_text() + "f 1/1 2/2 3/3 4/4\n"), "read_obj",
                  ":15: face with 4 vertices is a polygon"),
    "non-numeric vertex": (lambda p: p.write_text(p.read_text().replace("v 1", "v x", 1)),
                           "read_obj", ":2: non-numeric vertex"),
    "NaN vertex": (lambda p: p.write_text(p.read_text().replace("v 1 61 1", "v 1 nan 1")),
                   "tracked_mesh", ":4: non-finite vertex coordinates (first at vertex 2)"),
    "inf vertex (read_obj)": (lambda p: p.write_text(p.read_text().replace("v 61 1 1",
                                                                           "v 61 -inf 1")),
                              "read_obj", ":3: non-finite vertex coordinates (first at vertex 1)"),
}


@pytest.mark.parametrize("case", MESH_CASES, ids=list(MESH_CASES))
def test_bad_tracked_mesh(cap, capsys, case, variant_name):
    edit, reader, problem = MESH_CASES[case]
    path = mesh(cap)
    edit(path)
    c = Capture.open(cap)
    with pytest.raises(CaptureError) as exc:
        if reader == "read_obj":
            read_obj(path)
        else:
            c.tracked_mesh("E002_smile", "000001", check_topology=True)
    assert str(exc.value).startswith(str(path)) and problem in str(exc.value)
    assert_info_problem(cli(capsys, "info", cap, "--check"), path, problem)
    out = cap.parent / "render"
    assert_cli_error(cli(capsys, "render", cap, "--segment", "E002_smile", "--frame", "000001",
                         "--out", out, "--formats", "png", "--quiet"), path, problem)
    assert not out.exists()


def test_nan_in_the_topology_mesh_is_one_problem(cap, capsys):
    """The first tracked mesh (the one the shared topology is read from) with a NaN vertex:
    info --check lists it once, not once per frame."""
    path = mesh(cap, "E001_neutral", "000000")
    path.write_text(path.read_text().replace("v 0 60 0", "v 0 nan 0"))
    with pytest.raises(CaptureError, match="non-finite vertex coordinates"):
        Capture.open(cap).mesh_topology()
    assert_info_problem(cli(capsys, "info", cap, "--check"), f"{path}:4",
                        "non-finite vertex coordinates (first at vertex 2)")


PARTS_CASES = {
    "index out of range": ('{"hair": [0, 1, 4], "mouth": [2]}',
                           "part 'hair': vertex index 4 (entry 2) out of range [0, 4)"),
    "negative index": ('{"mouth": [-1]}', "part 'mouth': vertex index -1 (entry 0) out of range"),
    "float index": ('{"mouth": [1.5]}', "part 'mouth': vertex indices must be a list of "
                                        "integers, got '1.5'"),
    "not a list": ('{"mouth": 3}', "part 'mouth': vertex indices must be a list of integers"),
    "empty name": ('{"": [0]}', "part name '' must be a non-empty string"),
    "not an object": ('[[0, 1]]', "must be a JSON object of part name -> list of vertex"),
    "not JSON": ('{"mouth": [0,', "cannot read JSON"),
}


@pytest.mark.parametrize("case", PARTS_CASES, ids=list(PARTS_CASES))
def test_bad_parts_json(cap, capsys, case):
    text, problem = PARTS_CASES[case]
    path = cap / "tracked_mesh" / "parts.json"
    path.write_text(text)
    with pytest.raises(CaptureError) as exc:
        Capture.open(cap).parts()
    assert str(exc.value).startswith(f"{path}: ") and problem in str(exc.value)
    assert_info_problem(cli(capsys, "info", cap, "--check"), path, problem)


def test_good_parts_json(cap):
    (cap / "tracked_mesh" / "parts.json").write_text('{"hair": [0, 3], "mouth": []}')
    parts = Capture.open(cap).parts()
    assert sorted(parts) == ["hair", "mouth"] and parts["hair"].tolist() == [0, 3]
    (cap / "tracked_mesh" / "parts.json").unlink()
    assert Capture.open(cap).parts() == {}


POSE_CASES = {
    "too few numbers": ("1 0 0 0\n0 1 0 0\n", "head pose needs 12 numbers (3x4), got 8"),
    "non-numeric": ("1 0 0 0\n0 1 0 0\n0 0 one 0\n", "head pose has non-numeric values"),
    "NaN": ("nan 0 0 0\n0 1 0 0\n0 0 1 0\n", "head pose has non-finite values"),
    "not a rotation": ("2 0 0 0\n0 1 0 0\n0 0 1 0\n", "rotation is not orthonormal"),
}


@pytest.mark.parametrize("case", POSE_CASES, ids=list(POSE_CASES))
def test_bad_head_pose(cap, capsys, case, variant_name):
    text, problem = POSE_CASES[case]
    path = cap / "tracked_mesh" / "E001_neutral" / "000000_transform.txt"
    path.write_text(text)
    with pytest.raises(CaptureError) as exc:
        read_head_pose(path)
    assert str(exc.value).startswith(str(path)) and problem in str(exc.value)
    assert_cli_error(cli(capsys, "render", cap, "--out", cap.parent / "render", "--formats",
                         "png", "--quiet"), path, problem)


def test_render_capture_bad_texture_and_arguments(cap, capsys, variant_name):
    out = cap.parent / "render"
    base = ["render", cap, "--out", out, "--formats", "png", "--quiet"]
    assert_cli_error(cli(capsys, *base, "--camera", "999"), cap / "KRT",
                     "unknown camera id(s) ['999']")
    assert_cli_error(cli(capsys, *base, "--segment", "nope"), "no segment 'nope'")
    assert_cli_error(cli(capsys, *base, "--frame", "000007"), "has no frame '000007'")
    assert_cli_error(cli(capsys, "render", cap, "--out", out, "--formats", "jpg"),
                     "unknown output format(s) ['jpg']")
    tex = cap / "unwrapped_uv_1024" / "E001_neutral" / "average" / "000000.png"
    tex.write_bytes(b"junk")
    assert_cli_error(cli(capsys, *base), tex, "truncated PNG")
    assert not out.exists()


# ---------------------------------------------------------------------------- transforms.json
@pytest.fixture
def transforms(cap, tmp_path) -> Path:
    from pica_mi.capture import write_transforms_json

    return write_transforms_json(Capture.open(cap), tmp_path / "tj")


def _frame0(key, value):
    def fn(d):
        d["frames"][0][key] = value
        return d
    return fn


def _top(key, value):
    def fn(d):
        d[key] = value
        return d
    return fn


TRANSFORMS_CASES = {
    "not JSON": ('{"frames": [', "", "cannot read JSON"),
    "top level a list": ("[]", "", "top level must be a JSON object"),
    "no frames": (_top("frames", []), "", "capture has no frames"),
    "file_path missing": (_frame0("file_path", None), " frames[0]",
                          "frame needs a 'file_path' string"),
    "transform_matrix missing": (lambda d: d["frames"][0].pop("transform_matrix") and d,
                                 " frames[0]", "frame has no transform_matrix"),
    "transform_matrix 3x3": (_frame0("transform_matrix", np.eye(3).tolist()), " frames[0]",
                             "must be 4x4 or 3x4, got (3, 3)"),
    "transform_matrix ragged": (_frame0("transform_matrix", [[1, 0, 0, 0], [0, 1]]),
                                " frames[0]", "transform_matrix is not a numeric matrix"),
    "transform_matrix NaN": (_frame0("transform_matrix", [[float("nan"), 0, 0, 0], [0, 1, 0, 0],
                                                          [0, 0, 1, 0], [0, 0, 0, 1]]),
                             " frames[0]", "non-finite entries"),
    "transform_matrix scaled": (_frame0("transform_matrix", np.diag([3.0, 1, 1, 1]).tolist()),
                                " frames[0]", "rotation is not orthonormal"),
    "fl_x not a number": (_top("fl_x", "wide"), " frames[0]", "fl_x must be a number"),
    "fl_x negative": (_top("fl_x", -5.0), " frames[0]", "fx and fy must be > 0"),
    "w a bool": (_top("w", True), " frames[0]", "w must be a number, got True"),
    "w fractional": (_top("w", 16.5), " frames[0]", "w, h must be positive integers"),
    "w 1e300": (_top("w", 1e300), " frames[0]",
                "w, h must be positive integers <= 65536, got 1e+300, 12"),
    "h 70000": (_top("h", 70000), " frames[0]", "w, h must be positive integers <= 65536"),
    "fl_x 1e300": (_top("fl_x", 1e300), " frames[0]", "fl_x, fl_y must be <= 1e+07 pixels"),
    "camera_angle_x 0": (lambda d: {**{k: v for k, v in d.items() if k != "fl_x"},
                                    "camera_angle_x": 0}, " frames[0]",
                         "camera_angle_x must be in (0, pi) radians, got 0"),
    "file_path with ..": (_frame0("file_path", "../elsewhere/400000.png"),
                          " frames[0] (../elsewhere/400000.png)",
                          "file_path '../elsewhere/400000.png' is outside the capture folder"),
    "file_path absolute": (_frame0("file_path", "/etc/hostname"), " frames[0] (/etc/hostname)",
                           "file_path '/etc/hostname' is outside the capture folder"),
    "mask_path with ..": (lambda d: {**d, "frames": [d["frames"][0]] + [
                              {**d["frames"][1], "mask_path": "masks/../../m.png"}]},
                          " frames[1]", "mask_path 'masks/../../m.png' is outside the capture"),
    "fisheye model": (_top("camera_model", "OPENCV_FISHEYE"), " frames[0]",
                      "camera_model 'OPENCV_FISHEYE' not supported"),
    "duplicate image stem": (lambda d: {**d, "frames": d["frames"] + d["frames"][:1]},
                             " frames[3]", "image stem '400000' is used twice"),
}


@pytest.mark.parametrize("case", TRANSFORMS_CASES, ids=list(TRANSFORMS_CASES))
def test_bad_transforms_json(transforms, capsys, case):
    edit, where, problem = TRANSFORMS_CASES[case]
    if isinstance(edit, str):
        transforms.write_text(edit)
    else:
        transforms.write_text(json.dumps(edit(json.loads(transforms.read_text()))))
    with pytest.raises(CaptureError) as exc:
        Capture.open(transforms)
    assert str(exc.value).startswith(f"{transforms}{where}") and problem in str(exc.value)
    assert_cli_error(cli(capsys, "info", transforms.parent), f"{transforms}{where}", problem)


def test_transforms_json_outside_paths_opt_in(transforms, tmp_path, capsys):
    """Paths out of the capture folder open with allow_outside_paths=True (Capture.open and
    the TransformsJsonCapture constructor); an absolute path inside the folder is fine by
    default; Capture.open takes the keyword for every format."""
    from pica_mi.capture import TransformsJsonCapture

    data = json.loads(transforms.read_text())
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    shutil.copy(transforms.parent / data["frames"][0]["file_path"], outside / "400000.png")
    data["frames"][0]["file_path"] = "../elsewhere/400000.png"
    data["frames"][1]["file_path"] = str(transforms.parent / data["frames"][1]["file_path"])
    transforms.write_text(json.dumps(data))
    with pytest.raises(CaptureError, match="is outside the capture folder"):
        Capture.open(transforms.parent)
    for c in (Capture.open(transforms.parent, allow_outside_paths=True),
              TransformsJsonCapture(transforms, allow_outside_paths=True)):
        assert c.image_path("default", "000000", "400000") == (
            transforms.parent / "../elsewhere/400000.png")
        assert c.image("default", "000000", "400000").shape == (H, W, 3)
    del data["frames"][0]
    transforms.write_text(json.dumps(data))
    assert Capture.open(transforms).camera_ids == ["400001", "400002"]


def test_the_command_line_refuses_outside_paths_unless_allowed(transforms, tmp_path, capsys):
    """``pica-mi info`` on a transforms.json naming a file outside its folder: one error line
    by default, the capture listed with ``pica-mi --allow-outside-paths``."""
    data = json.loads(transforms.read_text())
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    shutil.copy(transforms.parent / data["frames"][0]["file_path"], outside / "400000.png")
    data["frames"][0]["file_path"] = "../elsewhere/400000.png"
    transforms.write_text(json.dumps(data))
    assert_cli_error(cli(capsys, "info", str(transforms.parent)), "outside the capture folder",
                     "--allow-outside-paths")
    code, out, err = cli(capsys, "--allow-outside-paths", "info", str(transforms.parent))
    assert code == 0 and "400000" in out, err
    assert_cli_error(cli(capsys, "info", str(transforms.parent)), "outside the capture folder")


def test_capture_open_takes_allow_outside_paths_for_every_format(cap):
    c = Capture.open(cap, allow_outside_paths=True)
    assert c.format == "multiface"


def test_transforms_json_missing_image(transforms, capsys):
    img = transforms.parent / "images" / "400001.png"
    img.unlink()
    with pytest.raises(CaptureError, match="file not found"):
        Capture.open(transforms).image("default", "000000", "400001")
    assert_info_problem(cli(capsys, "info", transforms.parent), img, "images missing")


def test_bad_corpus_json(tmp_path, capsys):
    corpus = tmp_path / "corpus.json"
    for text, problem in (("{bad", "not valid JSON"), ("{}", "'identities' list"),
                          ('{"identities": ["../x"]}', "'identities' list")):
        corpus.write_text(text)
        assert_cli_error(cli(capsys, "info", tmp_path), corpus, problem)


# ---------------------------------------------------------------------------- head models
@pytest.fixture(scope="module")
def head_npz(tmp_path_factory) -> Path:
    from pica_mi.head import REQUIRED_LANDMARKS, HeadModel

    v, f, uv, fuv = _tetra()
    head = HeadModel("tiny", v, f, uv, fuv, landmarks={n: 0 for n in REQUIRED_LANDMARKS})
    return head.save_npz(tmp_path_factory.mktemp("head") / "head.npz")


def _npz_edit(fn):
    def make(good: Path, out: Path):
        with np.load(good) as d:
            data = {k: d[k] for k in d.files}
        np.savez(out, **fn(data))
    return make


HEAD_CASES = {
    "missing keys": (_npz_edit(lambda d: {k: v for k, v in d.items() if k != "faces"}),
                     "pica_mi head npz lacks keys ['faces']"),
    "not a zip": (lambda good, out: out.write_bytes(b"certainly not an npz"),
                  "not an npz archive (no zip signature)"),
    "truncated": (lambda good, out: out.write_bytes(good.read_bytes()[:300]),
                  "truncated or corrupt npz archive"),
    "face index out of range": (_npz_edit(lambda d: {**d, "faces": d["faces"] + 10}),
                                "face indices out of range"),
    "object array": (_npz_edit(lambda d: {**d, "name": np.array([{"a": 1}], dtype=object)}),
                     "cannot read the head npz"),
    "vertices (V, 2)": (_npz_edit(lambda d: {**d, "vertices": d["vertices"][:, :2]}),
                        "vertices must be (V, 3)"),
}


@pytest.mark.parametrize("case", HEAD_CASES, ids=list(HEAD_CASES))
def test_bad_head_npz(head_npz, tmp_path, capsys, case, variant_name):
    from pica_mi.head import HeadModel, load_head

    make, problem = HEAD_CASES[case]
    bad = tmp_path / "bad.npz"
    make(head_npz, bad)
    for load in (HeadModel.load_npz, load_head):
        with pytest.raises(ValueError) as exc:
            load(bad)
        assert str(exc.value).startswith(f"{bad}") and problem in str(exc.value)
    out = tmp_path / "synth"
    assert_cli_error(cli(capsys, "synth", "--out", out, "--head", bad, "--cameras", "1",
                         "--size", "8", "--spp", "1", "--frames", "1", "--quiet"), bad, problem)
    assert not out.exists()


def _ict_not_a_zip(tmp, ict):
    bad = tmp / "ict_facekit.npz"
    bad.write_bytes(b"PK\x03\x04 and then nothing")
    return bad, [], bad, "truncated or corrupt npz"


def _ict_truncated_gz(name):
    def make(tmp, ict):
        src = tmp / "FaceXModel"
        src.mkdir()
        for n in ("generic_neutral_mesh.obj.gz", "jawOpen.obj.gz"):
            data = (ict / n).read_bytes()
            (src / n).write_bytes(data[:len(data) // 2] if n == name else data)
        return src, [], src / name, "truncated gzip file"
    return make


def _ict_npz_rows(tmp, ict):
    with np.load(ict / "ict_facekit.npz") as d:
        data = {k: d[k] for k in d.files}
    data["vertices"] = data["vertices"][:100]
    bad = tmp / "ict_facekit.npz"
    np.savez(bad, **data)
    return bad, [], bad, "out of range for 100 vertices"


ICT_CASES = {
    "npz not a zip": _ict_not_a_zip,
    "truncated neutral .obj.gz": _ict_truncated_gz("generic_neutral_mesh.obj.gz"),
    "truncated blendshape .obj.gz": _ict_truncated_gz("jawOpen.obj.gz"),
    "npz vertices with 100 rows": _ict_npz_rows,
    "--coarse -5": lambda tmp, ict: (ict / "ict_facekit.npz", ["--coarse", "-5"], "--coarse",
                                     "--coarse must be 0 (no coarse mesh) or a vertex count "
                                     ">= 4, got -5"),
    "--coarse above the vertex count": lambda tmp, ict: (
        ict / "ict_facekit.npz", ["--coarse", "99999"], ict / "ict_facekit.npz",
        "cannot build a --coarse 99999 mesh (target_vertices=99999 is not below"),
}


@pytest.mark.parametrize("case", ICT_CASES, ids=list(ICT_CASES))
def test_bad_ict_import(tmp_path, capsys, case, ict_dir):
    """import-ict: one error line naming the file (the reader raises ValueError naming it),
    and an existing --out (and its _coarse.npz) is left as it was, nothing else written."""
    from pica_mi.head import import_ict_folder, load_ict_npz

    src, extra, where, problem = ICT_CASES[case](tmp_path, ict_dir)
    if not extra:
        with pytest.raises(ValueError) as exc:
            (load_ict_npz if src.suffix == ".npz" else import_ict_folder)(src)
        assert str(exc.value).startswith(f"{where}: ") and problem in str(exc.value)
    outdir = tmp_path / "out"
    outdir.mkdir()
    (outdir / "head.npz").write_bytes(b"an earlier head")
    before = snapshot(outdir)
    assert_cli_error(cli(capsys, "assets", "import-ict", src, "--out", outdir / "head.npz",
                         *extra), where, problem)
    assert snapshot(outdir) == before
    assert_cli_error(cli(capsys, "assets", "import-ict", src, "--out", tmp_path / "new.npz",
                         *extra), where, problem)
    assert not (tmp_path / "new.npz").exists() and not (tmp_path / "new_coarse.npz").exists()


# ---------------------------------------------------------------------------- run folders
@pytest.fixture(scope="module")
def pristine_run(pristine, tmp_path_factory, variant_name) -> Path:
    """A PiCA run (small config, 1 held-out camera) with the untrained weights checkpointed."""
    from pica_mi.pica.config import small
    from pica_mi.pica.run import create_run
    from pica_mi.train import CheckpointDir

    cfg = dataclasses.replace(small(), n_heldout_cameras=1)
    run = tmp_path_factory.mktemp("run") / "run"
    method = create_run(pristine, run, cfg)
    CheckpointDir(run / "checkpoints").save(0, method.model, None, np.random.default_rng(0))
    return run


@pytest.fixture
def run_and_capture(pristine_run, cap, tmp_path) -> tuple[Path, Path]:
    """A copy of the run pointing at a copy of the capture (both safe to break)."""
    run = Path(shutil.copytree(pristine_run, tmp_path / "run"))
    info = json.loads((run / "pica.json").read_text())
    info["capture"] = str(cap)
    (run / "pica.json").write_text(json.dumps(info))
    return run, cap


def test_eval_and_render_bad_arguments(pristine_run, tmp_path, capsys, variant_name):
    m = tmp_path / "m.json"
    assert_cli_error(cli(capsys, "eval", pristine_run, "--split", "bogus", "--out", m),
                     "unknown split 'bogus'; choose one of train, heldout-cameras, "
                     "heldout-expressions")
    assert_cli_error(cli(capsys, "eval", pristine_run, "--split", "train", "--max-images", "0",
                         "--out", m), "--max-images must be >= 1")
    assert_cli_error(cli(capsys, "eval", tmp_path, "--split", "train", "--out", m),
                     "not a fitted run")
    assert not m.exists()
    out = tmp_path / "render"
    capture = json.loads((pristine_run / "pica.json").read_text())["capture"]
    for args, problem in ((["--camera", "999"], f"{capture}/KRT: unknown camera id(s) ['999']"),
                          (["--segment", "E009"], "no segment 'E009'"),
                          (["--frame", "000009"], "no frame E001_neutral/000009"),
                          (["--interpolate", "E001_neutral/000000", "nope"],
                           "give frames as SEGMENT/FRAME")):
        assert_cli_error(cli(capsys, "render", pristine_run, *args, "--out", out, "--quiet"),
                         problem)
    assert not out.exists()


def _config_key(run):
    info = json.loads((run / "pica.json").read_text())
    info["config"]["model"]["bogus"] = 1
    (run / "pica.json").write_text(json.dumps(info))


RUN_CASES = {
    "pica.json not JSON": (lambda run: (run / "pica.json").write_text("{oops"), "pica.json",
                           "not valid JSON"),
    "pica.json without config": (lambda run: (run / "pica.json").write_text("{}"), "pica.json",
                                 "with a 'config' object"),
    "pica.json garbled config": (_config_key, "pica.json", "invalid PiCA configuration"),
    "splits.json not JSON": (lambda run: (run / "splits.json").write_text("[1"), "splits.json",
                             "not valid JSON"),
    "splits.json unknown segment": (
        lambda run: (run / "splits.json").write_text(
            (run / "splits.json").read_text().replace("E002_smile", "E009")),
        "splits.json", "segment(s) ['E009'] not in capture"),
}


@pytest.mark.parametrize("case", RUN_CASES, ids=list(RUN_CASES))
def test_bad_run_folder(run_and_capture, capsys, case, variant_name):
    from pica_mi.pica.run import open_run

    run, _ = run_and_capture
    edit, name, problem = RUN_CASES[case]
    edit(run)
    with pytest.raises(ValueError) as exc:
        open_run(run)
    assert str(exc.value).startswith(f"{run / name}: ") and problem in str(exc.value)
    m = run.parent / "m.json"
    assert_cli_error(cli(capsys, "eval", run, "--split", "train", "--out", m, "--quiet"),
                     run / name, problem)
    assert_cli_error(cli(capsys, "render", run, "--out", run.parent / "render", "--quiet"),
                     run / name, problem)
    assert not m.exists() and not (run.parent / "render").exists()


@pytest.mark.parametrize("case", ["pica.json not JSON", "pica.json garbled config"])
def test_fit_resume_with_bad_pica_json(run_and_capture, capsys, case, variant_name):
    run, _ = run_and_capture
    edit, name, problem = RUN_CASES[case]
    edit(run)
    before = snapshot(run)
    assert_cli_error(cli(capsys, "fit", "pica", "--out", run, "--resume", "--quiet"),
                     run / name, problem)
    assert snapshot(run) == before


# ---------------------------------------------------------------------------- output safety
def test_synth_into_a_non_empty_folder_keeps_it(tmp_path, capsys):
    out = tmp_path / "out"
    (out / "images").mkdir(parents=True)
    (out / "KRT").write_text("precious\n")
    before = snapshot(out)
    assert_cli_error(cli(capsys, "synth", "--out", out, "--cameras", "1", "--size", "8",
                         "--spp", "1", "--frames", "1", "--quiet"), out,
                     "output folder is not empty (use --resume to continue it")
    assert snapshot(out) == before and not stray_files(tmp_path)
    assert sorted(p.name for p in out.iterdir()) == ["KRT", "images"]


def test_failed_eval_keeps_existing_metrics(run_and_capture, capsys, variant_name):
    """An eval that fails after a first view was evaluated leaves metrics.json (with another
    split in it), its per-image file and the grids as they were."""
    run, cap = run_and_capture
    held = json.loads((run / "splits.json").read_text())["heldout_cameras"][0]
    out_dir = run.parent / "metrics"
    out_dir.mkdir()
    metrics = out_dir / "metrics.json"
    metrics.write_text(json.dumps({"train": {"mse": 1.0, "psnr": 48.1, "ssim": 0.99,
                                             "n_images": 4}}, indent=2) + "\n")
    (out_dir / "metrics_per_image.json").write_text('{"train": []}\n')
    before = snapshot(out_dir)
    broken = image(cap, "E001_neutral", held, "000001")  # the split's second view
    broken.write_bytes(broken.read_bytes()[:50])
    assert_cli_error(cli(capsys, "eval", run, "--split", "heldout-cameras", "--out", metrics,
                         "--quiet"), broken, "truncated PNG")
    assert snapshot(out_dir) == before and not stray_files(run.parent)


def test_eval_refuses_an_unmergeable_metrics_file_before_working(pristine_run, tmp_path,
                                                                 capsys, variant_name):
    metrics = tmp_path / "metrics.json"
    for text, problem in (("[1, 2]", "holds a list, expected an object of splits"),
                          ("{oops", "is not valid JSON")):
        metrics.write_text(text)
        assert_cli_error(cli(capsys, "eval", pristine_run, "--split", "train", "--out",
                             metrics, "--quiet"), metrics, problem)
        assert metrics.read_text() == text
        assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_fit_on_a_broken_capture_writes_no_run(cap, tmp_path, capsys, variant_name):
    tex = cap / "unwrapped_uv_1024" / "E001_neutral" / "average" / "000001.png"
    tex.write_bytes(tex.read_bytes()[:60])
    run = tmp_path / "run"
    base = ["fit", "pica", "--out", run, "--heldout-cameras", "1", "--iters", "1", "--quiet"]
    assert_cli_error(cli(capsys, *base, "--capture", cap), tex, "truncated PNG")
    assert not run.exists()
    edit_lines(cap / "KRT", lambda L: L[:12])
    assert_cli_error(cli(capsys, *base, "--capture", cap), cap / "KRT:13", "truncated block")
    assert not run.exists()


def _fail_after(monkeypatch, module, name, calls: int):
    """Make ``module.name`` raise OSError (a full disk) on its ``calls``-th call."""
    real = getattr(module, name)
    count = {"n": 0}

    def flaky(*args, **kwargs):
        count["n"] += 1
        if count["n"] >= calls:
            raise OSError(28, "No space left on device")
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, flaky)


def test_failed_head_save_keeps_the_old_file(head_npz, tmp_path, monkeypatch):
    """A HeadModel.save_npz that fails half-way (after a few arrays) leaves the old npz
    byte-identical and no temporary file."""
    from pica_mi.head import HeadModel

    out = Path(shutil.copy(head_npz, tmp_path / "head.npz"))
    before = out.read_bytes()
    head = HeadModel.load_npz(out)
    head.vertices = head.vertices * 2
    _fail_after(monkeypatch, np.lib.format, "write_array", 4)
    with pytest.raises(OSError, match="No space left"):
        head.save_npz(out)
    assert out.read_bytes() == before and not stray_files(tmp_path)


def test_failed_head_obj_write_keeps_the_old_file(tmp_path, monkeypatch):
    """pica_mi.head.obj.write_obj (.obj and .obj.gz) failing half-way through writing the
    bytes (a full disk) leaves the old file byte-identical."""
    import builtins

    import pica_mi.io
    from pica_mi.head.obj import write_obj

    class HalfWriter:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            self.fh.write(data[:len(data) // 2])
            raise OSError(28, "No space left on device")

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    real_open = builtins.open

    def half_open(file, mode="r", *args, **kwargs):
        fh = real_open(file, mode, *args, **kwargs)
        return HalfWriter(fh) if "w" in mode or "x" in mode else fh

    v, f, uv, fuv = _tetra()
    for name in ("m.obj", "m.obj.gz"):
        out = write_obj(tmp_path / name, v, f, uv, fuv)
        before = out.read_bytes()
        with monkeypatch.context() as m:
            m.setattr(pica_mi.io, "open", half_open, raising=False)
            m.setattr(builtins, "open", half_open)
            with pytest.raises(OSError, match="No space left"):
                write_obj(out, v * 2, f, uv, fuv)
        assert out.read_bytes() == before and not stray_files(tmp_path)


def _nan_vertex(cap: Path) -> Path:
    path = mesh(cap, "E001_neutral", "000000")
    path.write_text(path.read_text().replace("v 0 60 0", "v 0 nan 0"))
    return Path(f"{path}:4")


def _bad_parts(cap: Path) -> Path:
    path = cap / "tracked_mesh" / "parts.json"
    path.write_text('{"hair": [0, 1, 99], "mouth": [2]}')
    return path


FIT_CASES = {
    "NaN tracked-mesh vertex": (_nan_vertex, "non-finite vertex coordinates (first at vertex 2)"),
    "parts.json index out of range": (_bad_parts, "part 'hair': vertex index 99 (entry 2) out "
                                                  "of range [0, 4)"),
}


@pytest.mark.parametrize("case", FIT_CASES, ids=list(FIT_CASES))
def test_fit_on_bad_tracked_data_writes_no_run(cap, tmp_path, capsys, case, variant_name):
    """Tracked-mesh data that used to surface mid-fit as a traceback (FloatingPointError,
    IndexError) is one error line before the run folder is made, and an info --check
    problem."""
    edit, problem = FIT_CASES[case]
    where = edit(cap)
    run = tmp_path / "run"
    assert_cli_error(cli(capsys, "fit", "pica", "--capture", cap, "--out", run,
                         "--heldout-cameras", "1", "--iters", "1", "--quiet"), where, problem)
    assert not run.exists()
    assert_info_problem(cli(capsys, "info", cap, "--check"), where, problem)


def test_fit_into_a_non_empty_folder_keeps_it(cap, tmp_path, capsys, variant_name):
    run = tmp_path / "run"
    run.mkdir()
    (run / "notes.txt").write_text("mine")
    assert_cli_error(cli(capsys, "fit", "pica", "--capture", cap, "--out", run, "--quiet"),
                     run, "run folder is not empty")
    assert snapshot(run) == {"notes.txt": b"mine"}


def test_failed_writes_leave_no_partial_files(tmp_path):
    w = MultifaceWriter(tmp_path / "cap")
    w.write_cameras(_cameras())
    with pytest.raises(CaptureError, match="image is 7x5, camera '400000' is 16x12"):
        w.write_image("S", 0, "400000", np.zeros((5, 7, 3)))
    with pytest.raises(CaptureError, match="non-finite"):
        w.write_image("S", 0, "400000", np.full((H, W, 3), np.nan))
    target = tmp_path / "cap" / "KRT"
    before = target.read_bytes()
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half a KRT")
        raise RuntimeError("interrupted")
    assert target.read_bytes() == before
    assert not stray_files(tmp_path) and not (tmp_path / "cap" / "images").exists()


# ---------------------------------------------------------------------------- console entry
def test_console_entry_prints_one_line_and_exits_2(cap):
    edit_lines(cap / "KRT", set_token(1, 0, "abc"))
    proc = subprocess.run([sys.executable, "-m", "pica_mi.cli.main", "info", str(cap)],
                          check=False, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"pica-mi: error: {cap / 'KRT'}:2: camera '400000': non-numeric value 'abc' in K row 1"]
