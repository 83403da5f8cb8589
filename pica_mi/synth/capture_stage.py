"""``pica-mi synth``: render a synthetic multi-view face capture with Mitsuba's path tracer.

Output is a capture in the Multiface layout (see :mod:`pica_mi.capture.multiface`) plus a
``manifest.json`` with the ground truth: identity and expression weights, head poses, the
per-camera colour model and the configuration. A multi-identity corpus is a folder of such
captures with a ``corpus.json`` listing them.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from pica_mi.synth.presets import SynthConfig


def euler_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rotation (3, 3) from angles in radians: yaw about +Y, pitch about +X, roll about +Z."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    Rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return Ry @ Rx @ Rz


def frame_schedule(cfg: SynthConfig, expression_names, rng) -> list[tuple[str, str, dict, np.ndarray]]:
    """(segment, frame id, expression weights, head pose (3, 4)) for every frame to render."""
    known = set(expression_names)
    out, frame_no = [], 0
    for segment, peak in cfg.segments.items():
        missing = [k for k in peak if k not in known]
        if missing:
            raise ValueError(f"segment {segment}: the head model has no expression(s) {missing}")
        n = cfg.frames_per_segment
        for i in range(n):
            if cfg.monocular:
                s = i / max(n - 1, 1)
                weights = {
                    "jawOpen": float(0.45 * (1 + np.sin(2 * np.pi * 3.1 * s + 0.4)) * rng.uniform(0.6, 1.0)),
                    "mouthSmile_L": float(0.3 * (1 + np.sin(2 * np.pi * 0.8 * s))),
                    "mouthSmile_R": float(0.3 * (1 + np.sin(2 * np.pi * 0.8 * s + 0.3))),
                    "eyeBlink_L": 1.0 if i % 17 == 8 else 0.0,
                    "eyeBlink_R": 1.0 if i % 17 == 8 else 0.0,
                    "browInnerUp": float(0.4 * max(0.0, np.sin(2 * np.pi * 1.3 * s))),
                }
                weights = {k: v for k, v in weights.items() if k in known and v > 0}
                yaw = np.radians(cfg.head_motion_deg) * 4 * np.sin(2 * np.pi * 0.6 * s)
                pitch = np.radians(cfg.head_motion_deg) * np.sin(2 * np.pi * 0.9 * s + 1.0)
                roll = np.radians(cfg.head_motion_deg) * 0.5 * np.sin(2 * np.pi * 0.4 * s)
            else:
                ramp = (i + 1) / n
                weights = {k: float(np.clip(v * ramp + rng.normal(0, 0.03), 0, 1)) for k, v in peak.items()}
                yaw, pitch, roll = np.radians(rng.normal(0, cfg.head_motion_deg, size=3) * [1, 0.6, 0.3])
            pose = np.zeros((3, 4))
            pose[:, :3] = euler_rotation(yaw, pitch, roll)
            pose[:, 3] = rng.normal(0, cfg.head_motion_mm, size=3)
            out.append((segment, f"{frame_no:06d}", weights, pose))
            frame_no += 1
    return out


def identity_weights(head, index: int, seed: int) -> np.ndarray:
    """(I,) identity-mode weights of synthetic person ``index`` (person 0 of a single-identity
    capture is still a random person, not the mean head)."""
    rng = np.random.default_rng([seed, 7, index])
    n = len(head.identity_names)
    w = np.zeros(n, np.float32)
    k = min(n, 12)
    w[:k] = rng.normal(0, 0.9, size=k)
    return np.clip(w, -2.0, 2.0)


def hair_setup(cfg, head, id_w: np.ndarray, seed: int):
    """``(weights, scalp centre, HairVolume)`` of person ``id_w``'s hair shells
    (:func:`pica_mi.synth.hair.displace_hair`'s arguments after the vertices), or None when
    ``cfg.hair_volume`` is off; ValueError for a head without a ``hair`` part."""
    from pica_mi.synth.hair import hair_volume, hair_weights, scalp_center

    if not cfg.hair_volume:
        return None
    if "hair" not in head.parts:
        raise ValueError(f"hair_volume needs a head with a 'hair' part; {cfg.head} has "
                         f"{sorted(head.parts)}")
    neutral = head.shape(identity=id_w, expression={})
    volume = hair_volume(seed)
    return (hair_weights(neutral, head.parts["hair"], volume.ramp_mm),
            scalp_center(neutral, head.parts["hair"]), volume)


class CaptureStage:
    """One person on the stage: the head mesh in Mitsuba, the lights, the cameras."""

    def __init__(self, head, albedo: np.ndarray, cameras, spp: int, seed: int):
        import mitsuba as mi

        from pica_mi.render.mesh import mitsuba_mesh
        from pica_mi.render.sensors import sensor_dict
        from pica_mi.synth.stage import stage_emitters

        self.head = head
        self.cameras = cameras
        self.spp = spp
        self.render_index, render_uvs, render_faces = head.render_mesh()
        bsdf = {
            "type": "roughplastic",
            "distribution": "ggx",
            "alpha": 0.35,
            "int_ior": 1.44,
            "diffuse_reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(albedo),
                                    "raw": True, "filter_type": "bilinear"},
        }
        positions = head.vertices[self.render_index]
        mesh = mitsuba_mesh("head", positions, render_faces, render_uvs, bsdf=bsdf)
        scene = {"type": "scene",
                 "integrator": {"type": "path", "max_depth": 3, "hide_emitters": True},
                 "head": mesh, **stage_emitters(seed)}
        for i, cam in enumerate(cameras):
            # stratified samples: 3-4x less noise than independent ones at the same cost
            scene[f"sensor_{i:03d}"] = sensor_dict(cam, spp=spp, rfilter="box",
                                                   sampler="multijitter")
        self.scene = mi.load_dict(scene)
        self.params = mi.traverse(self.scene)

    def set_shape(self, vertices_world: np.ndarray) -> None:
        import drjit as dr
        import mitsuba as mi

        p = np.ascontiguousarray(vertices_world[self.render_index].T, np.float32)
        self.params["head.vertex_positions"] = dr.ravel(mi.Point3f(p))
        self.params.update()

    def render(self, camera_index: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) premultiplied linear, alpha (H, W))."""
        import mitsuba as mi

        img = np.array(mi.render(self.scene, sensor=camera_index, seed=seed, spp=self.spp))
        return img[..., :3], img[..., 3]


def synthesize_stage(cfg: SynthConfig, out: str | Path, progress: bool = True, jobs: int = 1,
                     resume: bool = False) -> Path:
    """Render the capture (or, with several identities, the corpus) described by ``cfg``
    (:func:`pica_mi.synth.synthesize.synthesize` is the entry point for every preset).

    ``jobs`` > 1 renders that many people at once, each in a process of its own (a corpus
    only); the images are the same as with one job. ``resume`` keeps the people of an
    interrupted run of the same configuration that are complete (their ``manifest.json``
    written last) and renders the rest; a person found half-written is rendered over."""
    out = Path(out)
    if cfg.talking_head:
        raise ValueError("a talking-head configuration: use pica_mi.synth.synthesize.synthesize")
    if cfg.n_cameras < 1 or cfg.width < 8 or cfg.height < 8 or cfg.spp < 1:
        raise ValueError("synth needs at least 1 camera, 8x8 pixels and 1 sample per pixel")
    if cfg.n_identities < 1 or cfg.frames_per_segment < 1 or not cfg.segments:
        raise ValueError("synth needs at least one identity, one segment and one frame")
    if jobs < 1:
        raise ValueError(f"synth needs at least 1 job, got {jobs}")
    t0 = time.time()
    if cfg.n_identities == 1:
        if not (resume and _complete(out, cfg)):
            head, coarse = _load_heads(cfg)
            _synthesize_identity(cfg, head, coarse, 0, out, progress)
        return out
    out.mkdir(parents=True, exist_ok=True)
    names = [f"identity{k:03d}" for k in range(cfg.n_identities)]
    todo = [k for k, name in enumerate(names) if not (resume and _complete(out / name, cfg))]
    if jobs == 1 or len(todo) <= 1:
        head, coarse = (_load_heads(cfg) if todo else (None, None))
        bar = tqdm(total=len(names), initial=len(names) - len(todo), disable=not progress,
                   unit="person", desc=f"synth {out.name}") if len(todo) > 1 else None
        for k in todo:
            _synthesize_identity(cfg, head, coarse, k, out / names[k],
                                 progress and bar is None)
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
    else:
        _synthesize_in_parallel(cfg, out, names, todo, jobs, progress)
    _write_json(out / "corpus.json", {
        "format": "pica-mi corpus", "version": 1, "identities": names,
        "config": cfg.to_json(), "seconds": round(time.time() - t0, 1)})
    return out


def _load_heads(cfg: SynthConfig):
    from pica_mi.head import coarse_mesh, load_head

    head = load_head(cfg.head)
    coarse, _ = coarse_mesh(head, target_vertices=cfg.coarse_vertices)
    return head, coarse


def _complete(capture_dir: Path, cfg: SynthConfig) -> bool:
    """Whether ``capture_dir`` holds a finished person of ``cfg``. The number of people may
    differ (person k is the same in a corpus of any size, so a corpus can be extended); any
    other setting that differs is an error, as resuming must not mix two corpora."""
    written = _written_config(capture_dir)
    if written is None:
        return False
    wanted = json.loads(json.dumps(cfg.to_json()))  # tuples as lists, as written
    changed = sorted(k for k in set(written) | set(wanted)
                     if k != "n_identities" and written.get(k) != wanted.get(k))
    if changed:
        raise ValueError(f"{capture_dir}: rendered with other synth settings "
                         f"({', '.join(changed[:4])} differ); resume with the same settings "
                         "or choose another --out")
    return True


def _written_config(capture_dir: Path) -> dict | None:
    """The configuration in a person's ``manifest.json``, written when the person is finished
    (until then the file holds only the image sizes); None while unfinished."""
    try:
        written = json.loads((capture_dir / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    config = written.get("config") if isinstance(written, dict) else None
    return config if isinstance(config, dict) and "frames" in written else None


_WORKER: dict = {}


def _worker_start(cfg_json: dict, variant: str, threads: int) -> None:
    import drjit as dr

    import pica_mi
    from pica_mi.synth.presets import SynthConfig as _Config

    pica_mi.set_variant(variant)
    dr.set_thread_count(threads)
    cfg = _Config.from_json(cfg_json)
    _WORKER.update(cfg=cfg, heads=_load_heads(cfg))


def _worker_identity(k: int, path: str) -> None:
    head, coarse = _WORKER["heads"]
    _synthesize_identity(_WORKER["cfg"], head, coarse, k, Path(path), False)


def _synthesize_in_parallel(cfg: SynthConfig, out: Path, names: list, todo: list, jobs: int,
                            progress: bool) -> None:
    """Each of ``jobs`` processes renders whole people; Dr.Jit's threads are shared out."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor, as_completed

    import mitsuba as mi

    jobs = min(jobs, len(todo))
    threads = max(1, (os.cpu_count() or 1) // jobs)
    ctx = multiprocessing.get_context("spawn")  # Dr.Jit's thread pool does not survive fork
    bar = tqdm(total=len(names), initial=len(names) - len(todo), disable=not progress,
               unit="person", desc=f"synth {out.name} ({jobs} jobs)")
    with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_worker_start,
                             initargs=(cfg.to_json(), mi.variant(), threads)) as pool:
        futures = [pool.submit(_worker_identity, k, str(out / names[k])) for k in todo]
        try:
            for f in as_completed(futures):
                f.result()
                bar.update(1)
        except BaseException:
            for f in futures:
                f.cancel()
            raise
        finally:
            bar.close()


def _write_json(path: Path, data: dict) -> None:
    from pica_mi.io import atomic_write_text

    atomic_write_text(path, json.dumps(data, indent=1))


def _synthesize_identity(cfg: SynthConfig, head, coarse, index: int, out: Path, progress: bool):
    from pica_mi.capture.multiface import MultifaceWriter
    from pica_mi.synth.albedo import make_albedo
    from pica_mi.synth.hair import displace_hair
    from pica_mi.synth.styles import style_params
    from pica_mi.synth.rig import dome_rig
    from pica_mi.synth.stage import background_image, camera_colours
    from pica_mi.synth.unwrap import TextureUnwrapper

    t0 = time.time()
    seed = cfg.seed * 1000 + index
    rng = np.random.default_rng([cfg.seed, index])
    id_w = identity_weights(head, index, cfg.seed)
    albedo = make_albedo(head, seed=seed, size=cfg.albedo_size, styles=cfg.styles)
    if cfg.monocular:
        cameras = dome_rig(1, cfg.width, cfg.height, radius=700.0, cap_deg=1.0,
                           fov_y_deg=26.0, seed=cfg.seed, first_id=0)
    else:
        cameras = dome_rig(cfg.n_cameras, cfg.width, cfg.height, cap_deg=cfg.cap_deg,
                           seed=cfg.seed)
    colours = camera_colours(len(cameras), cfg.seed)
    backgrounds = [background_image(cfg.width, cfg.height, cfg.seed * 100 + k)
                   for k in range(len(cameras))]
    schedule = frame_schedule(cfg, head.expression_names, rng)
    hair = hair_setup(cfg, head, id_w, seed)

    writer = MultifaceWriter(out)
    writer.write_cameras(cameras)
    _write_json(out / "tracked_mesh" / "parts.json",
                {name: [int(i) for i in idx] for name, idx in coarse.parts.items()})
    for cam, bg in zip(cameras, backgrounds):
        writer.write_background(cam.id, bg)
    stage = CaptureStage(head, albedo, cameras, cfg.spp, seed)
    unwrapper = TextureUnwrapper(coarse.faces, coarse.uvs, coarse.face_uvs, cfg.unwrap_size)
    frames_meta: dict = {}
    bar = tqdm(total=len(schedule) * len(cameras), disable=not progress, unit="img",
               desc=f"synth {out.name}")
    for f_index, (segment, frame, weights, pose) in enumerate(schedule):
        dense = head.shape(identity=id_w, expression=weights)
        if hair is not None:
            dense = displace_hair(dense, *hair)
        stage.set_shape(dense @ pose[:, :3].T + pose[:, 3])
        images, masks = [], []
        for c, cam in enumerate(cameras):
            rgb, alpha = stage.render(c, seed=(f_index * 7919 + c) & 0x7FFFFFFF)
            composite = rgb + (1.0 - alpha[..., None]) * backgrounds[c]
            observed = colours[c].apply(composite)
            writer.write_image(segment, frame, cam.id, observed)
            writer.write_mask(segment, frame, cam.id, alpha)
            images.append(observed)
            masks.append(alpha)
            bar.update(1)
        tracked = coarse.shape(identity=id_w, expression=weights).astype(np.float32)
        writer.write_tracked_mesh(segment, frame, tracked, coarse.faces, coarse.uvs, coarse.face_uvs)
        writer.write_head_pose(segment, frame, pose)
        texture, _ = unwrapper(images, cameras, tracked @ pose[:, :3].T + pose[:, 3], masks=masks)
        writer.write_texture(segment, frame, texture)
        frames_meta.setdefault(segment, {})[frame] = {
            "expression": weights, "head_pose": pose.tolist()}
    bar.close()
    writer.write_manifest({
        "format": "pica-mi synthetic capture",
        "version": 1,
        "units": "mm",
        "config": cfg.to_json(),
        "identity": {"index": index, "seed": seed,
                     "weights": {n: float(w) for n, w in zip(head.identity_names, id_w) if w}},
        "albedo_seed": seed,
        "styles": style_params(seed).to_json() if cfg.styles else None,
        "hair_volume": hair[2].to_json() if hair is not None else None,
        "frames": frames_meta,
        "cameras": {cam.id: colours[k].to_json() for k, cam in enumerate(cameras)},
        "tracked_mesh": {"vertices": int(len(coarse.vertices)), "faces": int(len(coarse.faces))},
        "texture_size": cfg.unwrap_size,
        "seconds": round(time.time() - t0, 1),
    })
    return out
