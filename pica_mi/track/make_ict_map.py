"""Build ``mediapipe_ict.npz``, the MediaPipe-468 to ICT-FaceKit landmark map
(:mod:`pica_mi.track.ict_map`), by fitting::

    python -m pica_mi.track.make_ict_map [--head ict] [--out pica_mi/track/mediapipe_ict.npz]

How: the ICT head (the mean person and ``--people`` synthetic people, neutral expression) is
path-traced with the synthetic stage's lights and procedural skin at 512 x 512 from
``--views`` directions (yaw -16, 0, +16 degrees x pitch -8, 0, +8), 600 mm away. MediaPipe
(single images, no tracking) finds the 468 landmarks in each render; each landmark's camera
ray is intersected with the ICT ``face`` part (a ray through the eye or mouth opening takes
the front-facing ``face`` vertex projecting nearest to it). A hit is a triangle and
barycentric weights, i.e. the same surface point on every ICT shape; it is carried to the
mean head, where the views' and people's points are combined by their coordinate-wise median
(hits on surfaces seen at more than 70 degrees from the view direction left out) and snapped
to the nearest point of the mean head's ``face`` part. ``spread_mm`` is the median distance
of the hits to that point, ``weights = 1 / (1 + (spread_mm / 2)^2)``.

People are the synthetic stage's ``identity_weights(head, k, seed=1000)``, not the seed-0
person of the talking-head preset, so that tracking accuracy measured on that preset is not
measured on a person the map was made from.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

YAWS = (-16.0, 0.0, 16.0)
PITCHES = (-8.0, 0.0, 8.0)
SIZE = 512
DISTANCE = 600.0
FOV_Y = 25.0


def _face_part(head):
    mask = head.part_face_mask("face")
    return np.flatnonzero(mask), head.faces[mask].astype(np.int64)


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    out = np.stack([1 - v - w, v, w], axis=1)
    out = np.clip(out, 0, None)
    return out / out.sum(1, keepdims=True)


def _cameras(target: np.ndarray):
    from pica_mi.capture.camera import make_camera

    cams = []
    for pitch in PITCHES:
        for yaw in YAWS:
            a, p = np.radians(yaw), np.radians(pitch)
            d = np.array([np.sin(a) * np.cos(p), np.sin(p), np.cos(a) * np.cos(p)])
            cams.append(make_camera(f"y{yaw:+.0f}p{pitch:+.0f}", target + DISTANCE * d, target,
                                    SIZE, SIZE, FOV_Y))
    return cams


def _cast(shape: np.ndarray, faces: np.ndarray, cam, uv: np.ndarray):
    """(triangle index into ``faces``, barycentric (N, 3), hit position (N, 3)) of the rays
    through ``uv``; misses take the nearest-projecting front-facing vertex's corner."""
    import mitsuba as mi

    from pica_mi.render.mesh import mitsuba_mesh

    scene = mi.load_dict({"type": "scene", "face": mitsuba_mesh("face", shape, faces)})
    o, d = cam.pixel_rays(uv)
    ray = mi.Ray3f(mi.Point3f(*[o[:, i].astype(np.float32) for i in range(3)]),
                   mi.Vector3f(*[d[:, i].astype(np.float32) for i in range(3)]))
    si = scene.ray_intersect(ray)
    valid = np.asarray(si.is_valid(), bool).reshape(-1)
    prim = np.asarray(si.prim_index, np.int64).reshape(-1)
    hit = np.stack([np.asarray(c, np.float64).reshape(-1) for c in (si.p.x, si.p.y, si.p.z)], 1)
    tri = np.where(valid, prim, 0)
    bary = _barycentric(hit, shape[faces[tri]])
    if (~valid).any():
        n = np.cross(shape[faces[:, 1]] - shape[faces[:, 0]], shape[faces[:, 2]] - shape[faces[:, 0]])
        centre = shape[faces].mean(1)
        front = ((cam.center - centre) * n).sum(1) > 0
        cand = np.flatnonzero(front)
        proj, _ = cam.project(centre[cand])
        for k in np.flatnonzero(~valid):
            j = cand[np.argmin(((proj - uv[k]) ** 2).sum(1))]
            tri[k], bary[k] = j, (1 / 3, 1 / 3, 1 / 3)
            hit[k] = centre[j]
    return tri, bary, hit, valid


def build(head_spec: str = "ict", people: int = 2, spp: int = 8, progress: bool = True) -> dict:
    import pica_mi
    from pica_mi.capture.images import linear_to_srgb
    from pica_mi.head import load_head
    from pica_mi.synth.albedo import make_albedo
    from pica_mi.synth.capture_stage import CaptureStage, identity_weights
    from pica_mi.track.mediapipe_mesh import FaceMesh

    pica_mi.set_variant()
    head = load_head(head_spec)
    _, faces = _face_part(head)
    mean = head.vertices.astype(np.float64)
    target = np.array([0.0, mean[head.landmarks["nose_tip"], 1], 0.0])
    cams = _cameras(target)
    ids = [np.zeros(len(head.identity_names), np.float32)]
    ids += [identity_weights(head, k, 1000) for k in range(people)]
    samples = [[] for _ in range(468)]
    detections = 0
    fm = FaceMesh(video=False)
    for p, idw in enumerate(ids):
        shape = head.shape(identity=idw).astype(np.float64)
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            albedo = make_albedo(head, seed=1000 + p, size=512)
        stage = CaptureStage(head, albedo, cams, spp, seed=1000 + p)
        stage.set_shape(shape)
        for c, cam in enumerate(cams):
            rgb, alpha = stage.render(c, seed=17 + c)
            img = rgb + (1 - alpha[..., None]) * 0.18
            u8 = np.rint(np.clip(linear_to_srgb(np.clip(img, 0, 1)), 0, 1) * 255).astype(np.uint8)
            landmarks = fm(u8)
            if landmarks is None:
                print(f"  person {p} view {cam.id}: no face found", file=sys.stderr)
                continue
            detections += 1
            tri, bary, hit, valid = _cast(shape, faces, cam, landmarks[:, :2])
            corner = shape[faces[tri]]
            n = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])
            n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
            view = cam.center - hit
            view /= np.linalg.norm(view, axis=1, keepdims=True)
            cos = (n * view).sum(1)
            on_mean = np.einsum("kjc,kj->kc", mean[faces[tri]], bary)
            for k in range(468):
                if cos[k] > np.cos(np.radians(70)):
                    samples[k].append(on_mean[k])
            if progress:
                print(f"  person {p} view {cam.id}: {valid.mean():.0%} of rays hit the face",
                      file=sys.stderr)
    fm.close()
    if detections == 0:
        raise RuntimeError("MediaPipe found no face in any render")
    from pica_mi.head.coarse import closest_points_on_mesh

    point = np.empty((468, 3))
    for k in range(468):
        if not samples[k]:
            raise RuntimeError(f"landmark {k} was never seen")
        point[k] = np.median(np.asarray(samples[k]), axis=0)
    used, local = np.unique(faces, return_inverse=True)
    tri, bary, _ = closest_points_on_mesh(point, mean[used], local.reshape(faces.shape), k=16)
    closest = np.einsum("kjc,kj->kc", mean[faces[tri]], bary)
    spread = np.array([np.median(np.linalg.norm(np.asarray(samples[k]) - closest[k], axis=1))
                       for k in range(468)])
    return {"vertices": faces[tri].astype(np.int32), "barycentric": bary.astype(np.float64),
            "spread_mm": spread, "weights": 1.0 / (1.0 + (spread / 2.0) ** 2),
            "views": np.array([c.id for c in cams]), "people": np.int32(len(ids)),
            "detections": np.int32(detections)}


def main(argv=None) -> int:
    from pica_mi.track.ict_map import MAP_PATH

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--head", default="ict")
    ap.add_argument("--people", type=int, default=2, help="synthetic people besides the mean")
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--out", default=str(MAP_PATH))
    args = ap.parse_args(argv)
    data = build(args.head, args.people, args.spp)
    out = Path(args.out)
    from pica_mi.io import atomic_path

    with atomic_path(out) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **data)
    s = data["spread_mm"]
    print(f"wrote {out}: {int(data['detections'])} renders with a face; landmark spread "
          f"median {np.median(s):.2f} mm, 90th percentile {np.percentile(s, 90):.2f} mm, "
          f"max {s.max():.2f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
