"""Wall time of ``pica-mi synth`` on the default capture (procedural head, 40 cameras at
128x128, 8 segments x 3 frames, 64 spp), or on another preset's default (``--preset pva`` or
``prior``: a corpus, ``--jobs`` people at a time).

Usage: python benchmarks/synth_default.py [--out DIR] [--preset P] [--jobs J] [--cameras N]
       [--size S] [--identities K] [--json F]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from _result import write_result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--cameras", type=int, default=None)
    ap.add_argument("--size", type=int, default=None)
    ap.add_argument("--frames", type=int, default=None, help="frames per segment")
    ap.add_argument("--preset", default="pica", choices=["pica", "pva", "prior"])
    ap.add_argument("--identities", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", default=None, help="also write the result here")
    args = ap.parse_args()

    import pica_mi
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    variant = pica_mi.set_variant()
    cfg = preset(args.preset, n_cameras=args.cameras, width=args.size, height=args.size,
                 frames_per_segment=args.frames, n_identities=args.identities)
    out = Path(args.out or tempfile.mkdtemp(prefix="pica-mi-synth-")) / "capture"
    t0 = time.perf_counter()
    synthesize(cfg, out, progress=True, jobs=args.jobs)
    dt = time.perf_counter() - t0
    n_img = cfg.n_cameras * len(cfg.segments) * cfg.frames_per_segment * cfg.n_identities
    print(f"variant {variant}: {n_img} images of {cfg.width}x{cfg.height} at {cfg.spp} spp "
          f"in {dt:.1f} s ({1000 * dt / n_img:.1f} ms per image, everything included)")
    name = "synth_default" if args.preset == "pica" else f"synth_{args.preset}"
    write_result(args.json, name, f"pica-mi synth --preset {args.preset}, {n_img} images of "
                 f"{cfg.width}x{cfg.height} at {cfg.spp} spp", dt, unit="s", variant=variant,
                 identities=cfg.n_identities, cameras=cfg.n_cameras,
                 segments=len(cfg.segments), jobs=args.jobs)


if __name__ == "__main__":
    main()
