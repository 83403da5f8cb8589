"""``pica-mi render PRIOR``: a trained person (``--identity``, ``--segment``) at the rig's
cameras or on an orbit, or ``--random N`` heads the prior never saw, each on the orbit
(turntables: GIF / MP4 with ``--formats``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pica_mi.render.outputs import parse_formats, write_outputs


def render_run(args, run_dir) -> int:
    from tqdm.auto import tqdm

    import pica_mi
    from pica_mi.capture.errors import CaptureError
    from pica_mi.prior.run import open_run
    from pica_mi.render.preview import orbit_cameras

    formats = parse_formats(args.formats)
    n_random = getattr(args, "random", None)
    if n_random is not None and n_random < 1:
        raise ValueError(f"--random must be >= 1, got {n_random}")
    pica_mi.set_variant(args.variant)
    method = open_run(run_dir, corpus_dir=args.corpus)
    d = method.data
    person = args.identity or method.people[0]
    if person not in method.people:
        raise CaptureError(d.root / "corpus.json", f"{person!r} is not a person the prior was "
                           f"trained on ({', '.join(method.people[:5])}, ...)")
    seg = args.segment or method.segments[0]
    if seg not in method.segments:
        raise CaptureError(d.captures[person].root, f"no trained segment {seg!r}")
    p, e = method.people.index(person), method.segments.index(seg)
    frame = d.frames(person, [seg])[0][1]
    pose = d.head_pose(person, seg, frame)
    if args.orbit or n_random:
        like = d.cameras[d.camera_ids[0]]
        if args.size:
            like = like.scaled(args.size / like.width)
        radius = float(np.mean([np.linalg.norm(c.center - pose[:, 3])
                                for c in d.cameras.values()]))
        targets = orbit_cameras(args.orbit or 24, like, radius, center=pose[:, 3])
    else:
        ids = args.camera or d.splits.heldout_cameras[:1] or d.camera_ids[:1]
        unknown = [c for c in ids if c not in d.cameras]
        if unknown:
            raise CaptureError(d.root, f"unknown camera id(s) {unknown}")
        targets = [d.cameras[c] for c in ids]
    heads = [("", method.model.ws(p, e))] if not n_random else \
        [(f"random{k:02d}_", ws) for k, ws in enumerate(method.random_ws(n_random))]
    out, written = Path(args.out), []
    gen = method.model.generator
    with torch.no_grad():
        for prefix, ws in heads:
            rgbs = []
            for cam in tqdm(targets, desc=f"render {prefix or person}", unit="view",
                            disable=args.quiet):
                img = gen.synthesize(ws, cam, pose)
                rgbs.append(img["rgb"].cpu().numpy())
            names = [f"{prefix}{c.id}" for c in targets]
            written += write_outputs(out, names, rgbs, formats,
                                     f"{prefix}orbit" if (args.orbit or n_random) else
                                     f"{prefix}views", args.fps)
    what = f"{n_random} random heads" if n_random else f"{person} {seg}"
    print(f"rendered {len(targets)} view(s) of {what} -> {out} ({len(written)} files)")
    return 0
