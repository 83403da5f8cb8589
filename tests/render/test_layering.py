"""Import layering of the packages below the trainers: capture < head, render < synth.

Every ``pica_mi`` import is read from the source (module level and inside functions), so a
lazy import that closes a circle is caught as well."""
from __future__ import annotations

import ast
from pathlib import Path

import numpy as np

import pica_mi

ROOT = Path(pica_mi.__file__).parent
RANK = {"capture": 0, "head": 1, "render": 1, "synth": 2}


def _modules() -> dict[str, tuple[Path, bool]]:
    mods = {}
    for f in ROOT.rglob("*.py"):
        parts = list(f.relative_to(ROOT.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return mods


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for m, (f, is_pkg) in mods.items():
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = m.split(".") if is_pkg else m.split(".")[:-1]
                    base = base[:len(base) - (node.level - 1)]
                    t = ".".join(base + ([node.module] if node.module else []))
                else:
                    t = node.module or ""
                if t.startswith("pica_mi"):
                    targets.append(t)
                    targets += [f"{t}.{a.name}" for a in node.names if f"{t}.{a.name}" in mods]
            elif isinstance(node, ast.Import):
                targets += [a.name for a in node.names if a.name.startswith("pica_mi")]
            for t in targets:
                while t not in mods and "." in t:
                    t = t.rsplit(".", 1)[0]
                if t in mods and t != m:
                    edges[m].add(t)
    return edges


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK else None


def test_no_import_goes_up_a_layer():
    up = [(a, b) for a, targets in _graph().items() for b in targets
          if _package(a) and _package(b) and RANK[_package(b)] > RANK[_package(a)]]
    assert not up, up


def test_no_import_circles_among_capture_head_render_synth():
    edges = {m: {t for t in ts if _package(t)} for m, ts in _graph().items() if _package(m)}
    done: set[str] = set()

    def walk(m, path):
        if m in path:
            return path[path.index(m):] + [m]
        if m in done:
            return None
        for t in sorted(edges.get(m, ())):
            found = walk(t, path + [m])
            if found:
                return found
        done.add(m)
        return None

    for m in sorted(edges):
        circle = walk(m, [])
        assert circle is None, " -> ".join(circle)


def test_make_camera_lives_in_capture_and_synth_re_exports_it():
    from pica_mi.capture.camera import make_camera
    from pica_mi.synth.rig import make_camera as rig_make_camera

    assert rig_make_camera is make_camera
    cam = make_camera("c", [0.0, 0.0, 900.0], [0.0, 0.0, 0.0], 64, 48, 20.0)
    assert cam.size == (64, 48)
    assert abs(cam.center - [0.0, 0.0, 900.0]).max() < 1e-9
    uv, depth = cam.project(np.zeros((1, 3)))  # the target lands on the image centre
    assert abs(uv[0] - [31.5, 23.5]).max() < 1e-9 and abs(depth[0] - 900.0) < 1e-9
