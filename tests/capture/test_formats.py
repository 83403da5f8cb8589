"""The capture format registry behind Capture.open."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import pica_mi.capture.capture as capture_module
from pica_mi.capture import (Camera, Capture, CaptureError, MultifaceCapture,
                             TransformsJsonCapture, capture_formats, register_format,
                             unregister_format)


class _ToyCapture(Capture):
    """A one-camera, one-frame capture: any folder holding a ``toy.txt``."""

    format = "toy"

    @classmethod
    def from_path(cls, path, cache_size=8):
        path = Path(path)
        root = path.parent if path.is_file() else path
        cam = Camera.look_at("c0", (0.0, 0.0, 500.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 30.0,
                             16, 12)
        return cls(root, {"c0": cam}, {"default": ["000000"]}, cache_size=cache_size)


def _is_toy(path: Path) -> bool:
    return path.name == "toy.txt" if path.is_file() else (path / "toy.txt").is_file()


@pytest.fixture
def toy_format():
    register_format("toy", _is_toy, file_hint="a toy.txt file",
                    folder_hint="a toy capture (no toy.txt)")(_ToyCapture)
    yield
    unregister_format("toy")


def test_builtin_formats_registered_in_order():
    names = [f.name for f in capture_formats()]
    assert names[:2] == ["multiface", "transforms_json"]
    assert capture_formats()[0].cls is MultifaceCapture
    assert capture_formats()[1].cls is TransformsJsonCapture


def test_a_registered_format_is_picked_by_open(tmp_path, toy_format):
    (tmp_path / "toy.txt").write_text("toy\n")
    cap = Capture.open(tmp_path, cache_size=3)
    assert type(cap) is _ToyCapture and cap.format == "toy"
    assert cap.root == tmp_path and cap.cache_size == 3
    assert cap.camera_ids == ["c0"] and list(cap.frames()) == [("default", "000000")]
    cap = Capture.open(tmp_path / "toy.txt")
    assert type(cap) is _ToyCapture and cap.root == tmp_path
    # allow_outside_paths is taken for every format, left out for a from_path without it
    cap = Capture.open(tmp_path, allow_outside_paths=True)
    assert type(cap) is _ToyCapture
    # The new format shows in the errors too.
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CaptureError, match=r"nor a toy capture \(no toy.txt\)$"):
        Capture.open(empty)


def test_unknown_folder_and_file_give_the_same_one_line_errors(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CaptureError) as info:
        Capture.open(empty)
    assert str(info.value) == (
        f"{empty}: neither a Multiface capture (no KRT file) nor a transforms.json capture "
        "(no transforms.json)")
    assert "\n" not in str(info.value)
    other = tmp_path / "notes.txt"
    other.write_text("x")
    with pytest.raises(CaptureError) as info:
        Capture.open(other)
    assert str(info.value) == (
        f"{other}: not a capture: expected a folder, a KRT file or a .json file")
    missing = tmp_path / "nothing_here"
    with pytest.raises(CaptureError) as info:
        Capture.open(missing)
    assert str(info.value) == f"{missing}: capture path does not exist"


def test_unregistered_format_is_not_tried(tmp_path, toy_format):
    unregister_format("toy")
    (tmp_path / "toy.txt").write_text("toy\n")
    with pytest.raises(CaptureError, match="neither"):
        Capture.open(tmp_path)


def test_capture_module_imports_no_format_module():
    tree = ast.parse(Path(capture_module.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    assert not any(m.endswith(("multiface", "transforms_json")) for m in imported), imported


def test_multiface_wins_over_transforms_json_in_one_folder(multiface_capture):
    root, _, _ = multiface_capture
    (root / "transforms.json").write_text("{not json")
    assert type(Capture.open(root)) is MultifaceCapture
    with pytest.raises(CaptureError, match="transforms.json"):
        Capture.open(root / "transforms.json")
