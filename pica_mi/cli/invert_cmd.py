"""``pica-mi invert PRIOR --images IMG ... --cameras ID ... --out INV``: a person's posed images
-> a W+ latent of a fitted prior (the generator frozen), then pivotal tuning of the generator
around it (:mod:`pica_mi.prior.invert`).

Written: ``INV/ws.pt`` (the latent), ``INV/pti/`` (the tuned generator: ``prior.json`` and
``generator.pt``, loadable with ``load_generator``), ``INV/inversion.json`` (settings, the
images and cameras, the loss histories, steps taken) and ``INV/preview.png`` (per input
camera: the image, the inversion, the tuned generator)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("invert", help="invert posed images into a fitted prior (and tune it)",
                       description=__doc__)
    p.add_argument("prior", metavar="PRIOR", help="a fitted prior (pica-mi fit prior)")
    p.add_argument("--images", nargs="+", required=True, metavar="IMG",
                   help="the person's images (PNG / JPEG / EXR, at their cameras' size)")
    p.add_argument("--cameras", nargs="+", required=True, metavar="ID",
                   help="the camera id of each image (in --krt, default the prior's rig)")
    p.add_argument("--krt", default=None, help="calibration of the cameras (Multiface KRT)")
    p.add_argument("--head-pose", default=None,
                   help="3x4 head pose of the images (text; default the identity)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--steps", type=int, default=400, help="inversion steps at most (400)")
    p.add_argument("--pti-steps", type=int, default=300,
                   help="pivotal-tuning steps at most (300; 0: none)")
    p.add_argument("--lr", type=float, default=0.02, help="inversion learning rate")
    p.add_argument("--pti-lr", type=float, default=3e-4, help="pivotal-tuning learning rate")
    p.add_argument("--loss-space", default="srgb", choices=("linear", "srgb"),
                   help="the squared error on sRGB, the encoding images are scored in "
                        "(default), or on linear RGB")
    p.add_argument("--ray-grid", type=int, default=16, help="G x G rays per image and step")
    p.add_argument("--corpus", default=None, help="the prior's corpus, if it moved")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=run)


def run(args) -> int:
    import json
    import time
    from pathlib import Path

    import numpy as np
    import torch

    import pica_mi
    from pica_mi.capture.errors import CaptureError
    from pica_mi.capture.images import read_image
    from pica_mi.io import atomic_path, atomic_write_text, check_output_folder
    from pica_mi.prior.generator import save_generator
    from pica_mi.prior.invert import InversionConfig, invert, pivotal_tuning
    from pica_mi.prior.run import RUN_FILE, open_run
    from pica_mi.pva.render import read_head_pose

    cfg = InversionConfig(steps=args.steps, lr=args.lr, ray_grid=args.ray_grid,
                          pti_steps=args.pti_steps, pti_lr=args.pti_lr,
                          loss_space=args.loss_space, seed=args.seed)
    if len(args.images) != len(args.cameras):
        raise ValueError(f"{len(args.images)} --images need as many --cameras ids, got "
                         f"{len(args.cameras)}")
    out = check_output_folder(args.out)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out}: output folder is not empty")
    if not (Path(args.prior) / RUN_FILE).is_file():
        raise FileNotFoundError(f"{args.prior}: not a fitted prior (no {RUN_FILE})")
    pose = read_head_pose(args.head_pose) if args.head_pose else np.eye(4)[:3]
    pica_mi.set_variant(args.variant)
    method = open_run(args.prior, corpus_dir=args.corpus)
    rig = method.data.cameras
    if args.krt:
        from pica_mi.capture.images import image_size
        from pica_mi.capture.multiface import read_krt

        # KRT has no image size: each camera's is its image's (not one guessed from the
        # principal point, which is off by a pixel wherever it is not the image centre)
        rig = read_krt(args.krt, image_sizes={c: image_size(p) for c, p in
                                              zip(args.cameras, args.images)})
    unknown = [c for c in args.cameras if c not in rig]
    if unknown:
        raise CaptureError(Path(args.krt) if args.krt else method.data.root,
                           f"unknown camera id(s) {unknown}")
    cams = [rig[c] for c in args.cameras]
    images = [read_image(p, expect_size=(c.width, c.height))[..., :3]
              for p, c in zip(args.images, cams)]
    gen = method.model.generator
    t0 = time.time()
    ws, history = invert(gen, images, cams, pose, cfg, progress=not args.quiet)
    t_inv = time.time() - t0
    tuned, pti_history = (gen, []) if cfg.pti_steps == 0 else \
        pivotal_tuning(gen, ws, images, cams, pose, cfg, progress=not args.quiet)
    t_pti = time.time() - t0 - t_inv

    def render_all(g):
        with torch.no_grad():
            return [g.synthesize(ws, c, pose)["rgb"].cpu().numpy() for c in cams]

    inv_imgs, pti_imgs = render_all(gen), render_all(tuned)
    mse = {"inversion": float(np.mean([((a - b) ** 2).mean() for a, b in zip(inv_imgs, images)])),
           "pti": float(np.mean([((a - b) ** 2).mean() for a, b in zip(pti_imgs, images)]))}
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "ws.pt") as tmp:
        torch.save(ws.cpu(), tmp)
    if cfg.pti_steps:
        save_generator(tuned, out / "pti")
    from pica_mi.capture.images import linear_to_srgb
    from PIL import Image

    rows = [np.concatenate([a, b, c], 1) for a, b, c in zip(images, inv_imgs, pti_imgs)]
    grid = np.clip(linear_to_srgb(np.clip(np.concatenate(rows, 0), 0, 1)), 0, 1)
    with atomic_path(out / "preview.png") as tmp:
        Image.fromarray(np.rint(grid * 255).astype(np.uint8)).save(tmp, format="PNG")
    atomic_write_text(out / "inversion.json", json.dumps({
        "prior": str(Path(args.prior).resolve()), "images": [str(Path(p).resolve())
                                                             for p in args.images],
        "cameras": list(args.cameras), "head_pose": np.asarray(pose).tolist(),
        "settings": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
        "inversion": {"history": history, "steps": len(history) * cfg.check_every,
                      "seconds": round(t_inv, 2), "mse_linear": mse["inversion"]},
        "pti": {"history": pti_history, "steps": len(pti_history) * cfg.check_every,
                "seconds": round(t_pti, 2), "mse_linear": mse["pti"]}}, indent=1))
    print(f"inverted {len(images)} image(s) into {args.prior}: MSE (linear) {mse['inversion']:.5f}"
          f" after inversion, {mse['pti']:.5f} after pivotal tuning -> {out}")
    return 0
