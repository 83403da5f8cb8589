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


def identity_weights(head, index: int, seed: int, modes: int = 12,
                     sigma: float = 0.9) -> np.ndarray:
    """(I,) identity-mode weights of synthetic person ``index`` (person 0 of a single-identity
    capture is still a random person, not the mean head): the first ``modes`` modes (0: all)
    drawn with standard deviation ``sigma`` (1 is a PCA model's natural scale, as ICT-FaceKit's
    modes are), clipped at 2.2 sigma."""
    rng = np.random.default_rng([seed, 7, index])
    n = len(head.identity_names)
    w = np.zeros(n, np.float32)
    k = n if modes <= 0 else min(n, modes)
    w[:k] = rng.normal(0, sigma, size=k)
    return np.clip(w, -2.2 * sigma, 2.2 * sigma)


def head_scale(cfg: SynthConfig, index: int) -> float:
    """Person ``index``'s head size relative to the model's (1 without ``head_size_sd``)."""
    if cfg.head_size_sd <= 0:
        return 1.0
    z = np.random.default_rng([cfg.seed, 8, index]).normal()
    return float(1.0 + cfg.head_size_sd * np.clip(z, -2.0, 2.0))


def beard_setup(cfg: SynthConfig, head, seed: int, beard_map: np.ndarray | None):
    """(N,) mm each of ``head``'s vertices stands off the skin as facial hair, or None
    (``cfg.beard_volume`` off, no styles, or no beard)."""
    from pica_mi.synth.hair import beard_thickness, vertex_uv_lookup
    from pica_mi.synth.styles import style_params

    if not (cfg.beard_volume and cfg.styles) or beard_map is None:
        return None
    thickness = beard_thickness(seed, style_params(seed).beard)
    if thickness <= 0:
        return None
    from pica_mi.synth.paint import smoothstep

    # texels a head's UV layout shares between the jaw and the back of the neck (ICT's
    # overlap 3 % of them) are read by both: facial hair stops where the styles' beard zone
    # does, 60-90 mm behind the chin
    z = np.asarray(head.vertices, np.float64)[:, 2]
    front = smoothstep(-90.0, -60.0, z - float(head.vertices[head.landmarks["chin"], 2]))
    return (np.clip(vertex_uv_lookup(head, beard_map), 0, 1) * thickness
            * skin_vertices(head) * front)


#: parts that are not skin (eyes, the shells over them, the mouth's inside, hair, lips):
#: they may share texels with the face in a head's UV layout, and grow no beard
NOT_SKIN = ("eye", "lacrimal", "mouth", "teeth", "gums", "hair", "lips", "brows", "lash")


def skin_vertices(head) -> np.ndarray:
    """(N,) 1 for ``head``'s skin vertices (its ``face`` and ``head_and_neck`` parts, or every
    vertex when it has neither), 0 for those of a :data:`NOT_SKIN` part."""
    parts = head.parts
    n = len(head.vertices)
    skin = np.zeros(n) if any(p in parts for p in ("face", "head_and_neck")) else np.ones(n)
    for p in ("face", "head_and_neck"):
        if p in parts:
            skin[np.asarray(parts[p], np.int64)] = 1.0
    for name, idx in parts.items():
        if any(word in name.lower() for word in NOT_SKIN):
            skin[np.asarray(idx, np.int64)] = 0.0
    return skin


def glasses_setup(cfg: SynthConfig, head, id_w: np.ndarray, seed: int):
    """(GlassesParams, (positions (V, 3), faces) in the head frame or None)."""
    from pica_mi.synth.glasses import glasses_mesh, glasses_params

    prm = glasses_params(seed, cfg.glasses)
    if not prm.worn:
        return prm, None
    neutral = head.shape(identity=id_w, expression={})
    return prm, glasses_mesh(neutral, head.landmarks, prm)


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

    def __init__(self, head, albedo: np.ndarray, cameras, spp: int, seed: int,
                 glasses=None):
        """``glasses``: (GlassesParams, (positions, faces) in the head frame) of a person, the
        positions None when the person wears none."""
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
        self.glasses = None
        if glasses is not None and glasses[1] is not None:
            from pica_mi.synth.glasses import FRAME_COLOURS

            prm, (g_pos, g_faces) = glasses
            self.glasses = g_pos
            scene["glasses"] = mitsuba_mesh("glasses", g_pos, g_faces, bsdf={
                "type": "roughplastic", "distribution": "ggx", "alpha": 0.2,
                "diffuse_reflectance": {"type": "rgb", "value": list(FRAME_COLOURS[prm.colour])}})
        for i, cam in enumerate(cameras):
            # stratified samples: 3-4x less noise than independent ones at the same cost
            scene[f"sensor_{i:03d}"] = sensor_dict(cam, spp=spp, rfilter="box",
                                                   sampler="multijitter")
        self.scene = mi.load_dict(scene)
        self.params = mi.traverse(self.scene)

    def set_shape(self, vertices_world: np.ndarray, pose: np.ndarray | None = None) -> None:
        """The head's vertices in the world; ``pose`` (3, 4), the head pose the glasses (if
        any) follow."""
        import drjit as dr
        import mitsuba as mi

        p = np.ascontiguousarray(vertices_world[self.render_index].T, np.float32)
        self.params["head.vertex_positions"] = dr.ravel(mi.Point3f(p))
        if self.glasses is not None and pose is not None:
            g = np.ascontiguousarray((self.glasses @ pose[:, :3].T + pose[:, 3]).T, np.float32)
            self.params["glasses.vertex_positions"] = dr.ravel(mi.Point3f(g))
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
    # a setting added since the person was written had its default then
    written = {**json.loads(json.dumps(SynthConfig().to_json())), **written}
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
    from pica_mi.synth.hair import displace_along_normals, displace_hair
    from pica_mi.synth.styles import style_params
    from pica_mi.synth.rig import dome_rig
    from pica_mi.synth.stage import background_image, camera_colours, stage_wall
    from pica_mi.synth.unwrap import TextureUnwrapper

    t0 = time.time()
    seed = cfg.seed * 1000 + index
    rng = np.random.default_rng([cfg.seed, index])
    id_w = identity_weights(head, index, cfg.seed, cfg.identity_modes, cfg.identity_sigma)
    scale = head_scale(cfg, index)
    layers: dict = {}
    albedo = make_albedo(head, seed=seed, size=cfg.albedo_size, styles=cfg.styles,
                         layers=layers)
    beard = beard_setup(cfg, head, seed, layers.get("beard"))
    glasses = glasses_setup(cfg, head, id_w, seed)
    if cfg.monocular:
        cameras = dome_rig(1, cfg.width, cfg.height, radius=700.0, cap_deg=1.0,
                           fov_y_deg=26.0, seed=cfg.seed, first_id=0)
    else:
        cameras = dome_rig(cfg.n_cameras, cfg.width, cfg.height, cap_deg=cfg.cap_deg,
                           seed=cfg.seed)
    colours = camera_colours(len(cameras), cfg.seed)
    if cfg.backdrop not in ("per-camera", "shared") or cfg.plates not in ("linear", "observed"):
        raise ValueError(f"backdrop '{cfg.backdrop}' / plates '{cfg.plates}': choose "
                         "per-camera|shared and linear|observed")
    wall = stage_wall(cfg.seed) if cfg.backdrop == "shared" else None
    backgrounds = [background_image(cfg.width, cfg.height, cfg.seed * 100 + k, wall)
                   for k in range(len(cameras))]
    schedule = frame_schedule(cfg, head.expression_names, rng)
    hair = hair_setup(cfg, head, id_w, seed)

    writer = MultifaceWriter(out)
    writer.write_cameras(cameras)
    _write_json(out / "tracked_mesh" / "parts.json",
                {name: [int(i) for i in idx] for name, idx in coarse.parts.items()})
    for cam, colour, bg in zip(cameras, colours, backgrounds):
        writer.write_background(cam.id, colour.apply(bg) if cfg.plates == "observed" else bg)
    if glasses[1] is not None and scale != 1.0:
        glasses = (glasses[0], (glasses[1][0] * scale, glasses[1][1]))
    stage = CaptureStage(head, albedo, cameras, cfg.spp, seed, glasses=glasses)
    unwrapper = TextureUnwrapper(coarse.faces, coarse.uvs, coarse.face_uvs, cfg.unwrap_size)
    frames_meta: dict = {}
    bar = tqdm(total=len(schedule) * len(cameras), disable=not progress, unit="img",
               desc=f"synth {out.name}")
    for f_index, (segment, frame, weights, pose) in enumerate(schedule):
        dense = head.shape(identity=id_w, expression=weights)
        if beard is not None:
            dense = displace_along_normals(dense, head.faces, beard)
        if hair is not None:
            dense = displace_hair(dense, *hair)
        dense = dense * scale
        stage.set_shape(dense @ pose[:, :3].T + pose[:, 3], pose)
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
        tracked = (coarse.shape(identity=id_w, expression=weights) * scale).astype(np.float32)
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
        "beard_volume_mm": round(float(beard.max()), 2) if beard is not None else 0.0,
        "glasses": glasses[0].to_json(),
        "head_scale": round(scale, 4),
        "frames": frames_meta,
        "cameras": {cam.id: colours[k].to_json() for k, cam in enumerate(cameras)},
        "tracked_mesh": {"vertices": int(len(coarse.vertices)), "faces": int(len(coarse.faces))},
        "texture_size": cfg.unwrap_size,
        "seconds": round(time.time() - t0, 1),
    })
    return out
