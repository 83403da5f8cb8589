"""Wall time of ``pica-mi synth --preset talking-head`` on a short clip, extrapolated to the
40-second capture of the preset's defaults (a 30 s training clip and three test clips of
about 3.3 s, off-view ground truth on every 4th test frame: about 1,000 frames and 1,300
images at 256x256).

The short capture is a training clip and one test clip of one short sentence each (about
2 s of video together). Rendering (Mitsuba) is timed per image, the rest (speech, head
shapes, the scene update, texture unwrapping, files, previews, start-up) per frame; the
40-second estimate is ``images * per_image + frames * per_frame`` with the start-up counted
in every frame (an over-estimate). Process CPU time is reported next to wall time: on
shared cores, CPU time / cores is what the run would take on idle ones.

``--full`` synthesizes the preset's default capture itself (no extrapolation) into
``--out``, then decodes every file of it as ``pica-mi info --check`` does, and records the
wall and CPU time, the clips and the check's problems (none expected). The README's
talking-head figures come from that record, ``docs/results/talking_head/synth_40s.json``.

Usage: python benchmarks/synth_talking_head.py [--size 256] [--spp N] [--out DIR] [--json F]
       python benchmarks/synth_talking_head.py --full --out DIR [--json F]
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from _result import write_result

SENTENCES = ("Five big pumpkins.", "Move the mirror.", "Ruth sells fish.")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--spp", type=int, default=None)
    ap.add_argument("--json", default=None, help="also write the result here")
    ap.add_argument("--full", action="store_true",
                    help="synthesize the preset's default 40-second capture and check it")
    args = ap.parse_args()
    if args.full:
        return full_capture(args)

    import pica_mi
    from pica_mi.synth import capture_stage
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    variant = pica_mi.set_variant()
    root = Path(args.out or tempfile.mkdtemp(prefix="pica-mi-talking-head-"))
    root.mkdir(parents=True, exist_ok=True)
    text = root / "sentences.txt"
    text.write_text("\n".join(SENTENCES) + "\n")
    cfg = preset("talking-head", width=args.size, height=args.size, spp=args.spp,
                 sentences=str(text), train_seconds=0.5, test_clips=1, test_seconds=0.5)
    timing = {"render": 0.0, "images": 0}
    render = capture_stage.CaptureStage.render

    def timed(self, *a, **kw):
        t = time.perf_counter()
        try:
            return render(self, *a, **kw)
        finally:
            timing["render"] += time.perf_counter() - t
            timing["images"] += 1

    capture_stage.CaptureStage.render = timed
    out = root / "capture"
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        synthesize(cfg, out, progress=True)
    finally:
        capture_stage.CaptureStage.render = render
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0

    import json

    manifest = json.loads((out / "manifest.json").read_text())
    frames = sum(c["num_frames"] for c in manifest["clips"].values())
    video_s = sum(c["duration"] for c in manifest["clips"].values())
    per_image = timing["render"] / timing["images"]
    per_frame = (wall - timing["render"]) / frames
    # the preset's defaults: 30 s training, 3 test clips of ~3.3 s, off-views every 4th
    train_frames, test_frames = 30 * 25, 10 * 25
    images_40 = train_frames + test_frames + 5 * (test_frames // 4 + 3)
    estimate = images_40 * per_image + (train_frames + test_frames) * per_frame
    cores = os.cpu_count() or 1
    print(f"variant {variant}, {cores} cores: {frames} frames ({video_s:.2f} s of video), "
          f"{timing['images']} images of {cfg.width}x{cfg.height} at {cfg.spp} spp in "
          f"{wall:.1f} s wall, {cpu:.1f} s CPU ({cpu / wall:.2f} cores busy)")
    print(f"  {1000 * per_image:.0f} ms per image rendered, {1000 * per_frame:.0f} ms per frame "
          f"for everything else (start-up included)")
    print(f"  40-second capture ({images_40} images, {train_frames + test_frames} frames): "
          f"about {estimate / 60:.1f} min at this machine's speed now; "
          f"{estimate * cpu / wall / cores / 60:.1f} min on {cores} idle cores")
    write_result(args.json, "synth_talking_head", f"talking-head synth, 40 s at "
                 f"{cfg.width}x{cfg.height}, {cfg.spp} spp (extrapolated)", estimate,
                 unit="s", variant=variant, per_image_ms=1000 * per_image,
                 per_frame_ms=1000 * per_frame, measured_frames=frames,
                 measured_wall_s=wall, measured_cpu_s=cpu)


def full_capture(args) -> None:
    import json

    import pica_mi
    from pica_mi.capture import Capture
    from pica_mi.synth.presets import preset
    from pica_mi.synth.synthesize import synthesize

    if not args.out:
        raise SystemExit("--full needs --out DIR (the capture is about 600 MB)")
    variant = pica_mi.set_variant()
    out = Path(args.out)
    cfg = preset("talking-head", width=args.size, height=args.size, spp=args.spp)
    t0, c0 = time.perf_counter(), time.process_time()
    synthesize(cfg, out, progress=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    t1 = time.perf_counter()
    problems = Capture.open(out).validate(check_images=True)
    check_s = time.perf_counter() - t1
    manifest = json.loads((out / "manifest.json").read_text())
    clips = {name: {k: c.get(k) for k in ("split", "voice", "rate", "num_frames")}
             for name, c in manifest["clips"].items()}
    frames = sum(c["num_frames"] for c in manifest["clips"].values())
    images = sum(len(list((out / "images" / seg).rglob("*.png"))) for seg in clips)
    video_s = frames / manifest["fps"]
    print(f"{frames} frames ({video_s:.1f} s of video), {images} images in {wall:.1f} s wall "
          f"({cpu / wall:.2f} cores busy); check: {len(problems)} problems")
    write_result(args.json, "synth_talking_head_40s",
                 f"talking-head synth, the preset's default capture at {cfg.width}x"
                 f"{cfg.height}, {cfg.spp} spp", wall, unit="s", target="<= 720 s on 2 cores",
                 variant=variant, cpu_s=cpu, frames=frames, seconds_of_video=video_s,
                 images=images, clips=clips, check_seconds=check_s, problems=problems,
                 manifest_seconds=manifest.get("seconds"))


if __name__ == "__main__":
    main()
