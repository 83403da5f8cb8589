"""HFA-GP's drivers on a talking-head video's held-out clips, through ``pica-mi reenact``:
how well each driven avatar's mouth follows the truth, and what tracked coefficients cost the
3DMM driver.

For every held-out clip of ``--video``:

* ``truth video``: the clip's own frames (``preview/<clip>.mp4``) tracked by ``pica-mi track``:
  the jawOpen correlation the tracker reaches on real frames at this resolution (the ceiling
  of every row below), and the tracked coefficients the ``3dmm, tracked`` row is driven by;
* ``rgb``, ``3dmm, true``, ``audio``: each driver's run reenacting the clip from its own
  inputs (frames, the true blendshape weights, the speech), tracked;
* ``audio, shuffled``: the audio run with the clip's per-frame audio windows permuted in time
  (``--shuffle-audio``), the control whose correlation should vanish;
* ``3dmm, tracked``: the 3DMM run driven by the tracked coefficients, at the true head poses.

Every reenactment is scored against the clip (PSNR over the head mask at the training view).
Figures: per clip and pooled over the clips' frames (jawOpen r at lag 0 and the best lag in
[-3, 3]; mean PSNR with an interval over 40-frame blocks).

Figures (``--figure F``): the mouth of the truth and of every driven avatar at each clip's
most closed and most open frame (by the true jawOpen), and beside it the jawOpen curves of
one clip (``F`` with ``_curves`` before its suffix). ``--figure-only`` draws them from an
earlier run's ``--out`` and ``--json`` without reenacting again.

Runs not given leave their rows out.

Usage: python benchmarks/lip_sync.py --video DIR [--rgb RUN] [--3dmm RUN] [--audio RUN] --out DIR
       [--json F] [--figure F [--figure-only]] [--threads N]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from _result import write_result


def _pooled(per_clip: list[dict]) -> dict:
    from pica_mi.metrics.stats import clustered_mean, lagged_correlation

    out: dict = {}
    truth = [np.asarray(c["jaw_true"], float) for c in per_clip if c.get("jaw_true")]
    meas = [np.asarray(c["jaw_tracked"], float) for c in per_clip if c.get("jaw_tracked")]
    if truth and len(truth) == len(meas):
        # lags within clips only: pad each clip with NaN between them
        gap = np.full(3, np.nan)
        t = np.concatenate([np.concatenate([x, gap]) for x in truth])
        m = np.concatenate([np.concatenate([x, gap]) for x in meas])
        out["jaw_open"] = lagged_correlation(t, m, 3)
    psnr = [(r["psnr"], f"{c['clip']}/{r['block']}") for c in per_clip
            for r in c.get("records", [])]
    if psnr:
        out["psnr"] = clustered_mean([p for p, _ in psnr], [b for _, b in psnr])
        out["psnr"].pop("cluster_means", None)
    return out


FIGURE_CASES = ["rgb", "3dmm, true", "3dmm, tracked", "audio", "audio, shuffled"]


def _mp4_frames(path: Path, wanted: set) -> dict:
    from pica_mi.capture.images import srgb_to_linear
    from pica_mi.track.video import frames, probe

    got = {}
    for k, rgb in enumerate(frames(probe(path))):
        if k in wanted:
            got[k] = srgb_to_linear(rgb.astype(np.float32) / 255.0)
        if len(got) == len(wanted):
            break
    return got


def paired_drop(out: Path, clips: list, case: str, against: str) -> dict:
    """PSNR of ``case`` minus ``against``, frame by frame (the two reenactments' records in
    ``out``), with an interval over 40-frame blocks of each clip."""
    from pica_mi.metrics.stats import clustered_mean

    diff, blocks = [], []
    for clip in clips:
        recs = [json.loads((out / clip / c.replace(", ", "_") / "reenact.json").read_text())
                ["scores"]["records"] for c in (case, against)]
        for a, b in zip(*recs):
            diff.append(a["psnr"] - b["psnr"])
            blocks.append(f"{clip}/{a['block']}")
    result = clustered_mean(diff, blocks)
    result.pop("cluster_means", None)
    result["share_worse"] = float(np.mean(np.asarray(diff) < 0))
    return result


def figures(video: Path, out: Path, record: dict, path: Path) -> None:
    """The mouth figure and the curves figure (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pica_mi.capture import Capture
    from pica_mi.metrics.figures import image_table

    cap = Capture.open(video)
    shown = [c for c in FIGURE_CASES if c in record["per_clip"]]
    main_camera = sorted(set(cap.camera_ids) - set(cap.manifest.get("camera_frames") or {}))[0]
    rows, labels = [], []
    for clip_rec in record["per_clip"]["truth video"]:
        clip = clip_rec["clip"]
        jaw = np.asarray(clip_rec["jaw_true"], float)
        frames = cap.segments[clip]
        for k in (int(np.argmin(jaw)), int(np.argmax(jaw))):
            mask = cap.mask(clip, frames[k], main_camera)
            ys, xs = np.nonzero(mask > 0.5)
            y0 = int(ys.min() + 0.40 * (ys.max() - ys.min()))
            y1 = int(ys.min() + 0.72 * (ys.max() - ys.min()))
            xc, half = int(xs.mean()), int(0.3 * (xs.max() - xs.min()))
            crop = (slice(y0, y1), slice(max(0, xc - half), xc + half))
            row = [cap.image(clip, frames[k], main_camera)[crop]]
            for case in shown:
                mp4 = out / clip / case.replace(", ", "_") / "reenact.mp4"
                row.append(_mp4_frames(mp4, {k})[k][crop])
            rows.append(row)
            labels.append(f"{clip}\nframe {k}, jawOpen {jaw[k]:.2f}")
    image_table(rows, path, ["truth", *shown], labels=labels,
                title="the mouth at each clip's most closed and most open frame")
    clip_rec = max(record["per_clip"]["truth video"], key=lambda c: np.nanstd(
        np.asarray(c["jaw_true"], float)))
    clip = clip_rec["clip"]
    fig, ax = plt.subplots(figsize=(9, 3.2))
    t = np.arange(len(clip_rec["jaw_true"])) / 25.0
    ax.plot(t, clip_rec["jaw_true"], "k-", lw=2, label="truth")
    for case, style in (("truth video", "k:"), ("rgb", "C0-"), ("3dmm, true", "C1-"),
                        ("audio", "C2-"), ("audio, shuffled", "C3--")):
        if case not in record["per_clip"]:
            continue
        rec = next(c for c in record["per_clip"][case] if c["clip"] == clip)
        y = np.array([np.nan if v is None else v for v in rec["jaw_tracked"]], float)
        r = (rec.get("jaw_open") or {}).get("r_at_0")
        ax.plot(t, y, style, lw=1.2, label=f"{case}, tracked" + (f" (r {r:.2f})" if r is not
                                                                 None else ""))
    ax.set_xlabel(f"{clip}, seconds")
    ax.set_ylabel("jawOpen")
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    fig.tight_layout()
    fig.savefig(path.with_name(path.stem + "_curves" + path.suffix), dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--video", required=True)
    ap.add_argument("--rgb", default=None)
    ap.add_argument("--3dmm", dest="coeffs", default=None)
    ap.add_argument("--audio", default=None)
    ap.add_argument("--out", required=True)
    ap.add_argument("--clips", nargs="+", default=None, help="default: every held-out clip")
    ap.add_argument("--shuffle-seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--figure", default=None)
    ap.add_argument("--figure-only", action="store_true")
    args = ap.parse_args()
    if args.figure_only:
        if not (args.figure and args.json):
            raise SystemExit("--figure-only needs --figure and the --json of an earlier run")
        record = json.loads(Path(args.json).read_text())
        figures(Path(args.video), Path(args.out), record, Path(args.figure))
        if "tracked_against_true_coefficients" not in record:       # records before it
            record["tracked_against_true_coefficients"] = paired_drop(
                Path(args.out), record["clips"], "3dmm, tracked", "3dmm, true")
            Path(args.json).write_text(json.dumps(record, indent=1))
        return

    import pica_mi

    if args.threads:
        pica_mi.set_threads(args.threads)
    pica_mi.set_variant()
    from pica_mi.hfagp.reenact import load_driver_input, reenact
    from pica_mi.hfagp.run import open_run
    from pica_mi.track.tracker import track_video

    video, out = Path(args.video), Path(args.out)
    given = {"rgb": args.rgb, "3dmm": args.coeffs, "audio": args.audio}
    runs = {driver: open_run(path, video_dir=video) for driver, path in given.items() if path}
    if not runs:
        raise SystemExit("give at least one of --rgb, --3dmm, --audio")
    data = next(iter(runs.values())).data
    clips = args.clips or list(dict.fromkeys(f.segment for f in data.heldout_frames))
    cases = ["truth video", "rgb", "3dmm, true", "3dmm, tracked", "audio", "audio, shuffled"]
    per_case: dict = {c: [] for c in cases}
    t0 = time.time()
    for clip in clips:
        from pica_mi.hfagp.datamanager import Frame

        frames = data.capture.segments[clip]
        jaw_true = [data.weight(Frame(clip, f), "jawOpen") for f in frames]
        tracked = out / clip / "truth_tracked"
        s = track_video(video / "preview" / f"{clip}.mp4", tracked, segment=clip,
                        overwrite=True, progress=False)
        tm = json.loads((tracked / "manifest.json").read_text())["frames"][clip]
        if len(tm) != len(frames):
            raise SystemExit(f"{clip}: the tracker found the face in {len(tm)} of "
                             f"{len(frames)} frames; the tracked coefficients would not line "
                             "up with the clip")
        jaw_tr = np.full(len(frames), np.nan)
        for fid, rec in tm.items():
            if int(fid) < len(frames):
                jaw_tr[int(fid)] = float(rec["expression"].get("jawOpen", 0.0))
        from pica_mi.metrics.stats import lagged_correlation

        per_case["truth video"].append({
            "clip": clip, "frames": len(frames), "seconds": s.get("seconds"),
            "jaw_true": jaw_true, "jaw_tracked": [float(v) for v in jaw_tr],
            "jaw_open": lagged_correlation(jaw_true, jaw_tr, 3)})
        plan = [("rgb", "rgb", video, {}), ("3dmm, true", "3dmm", video, {}),
                ("3dmm, tracked", "3dmm", tracked, {"pose": "video", "truth": clip}),
                ("audio", "audio", video, {}),
                ("audio, shuffled", "audio", video, {"shuffle": args.shuffle_seed})]
        for case, driver, source, opts in plan:
            if driver not in runs:
                continue
            method = runs[driver]
            segment = clip
            inp = load_driver_input(method, source, driver=driver, segment=segment,
                                    shuffle_audio=opts.get("shuffle"))
            folder = out / clip / case.replace(", ", "_")
            rec = reenact(method, inp, folder, pose=opts.get("pose"), truth=opts.get("truth"),
                          track=case != "3dmm, tracked", progress=False)
            ls = rec.get("lip_sync") or {}
            per_case[case].append({
                "clip": clip, "frames": rec["frames"], "seconds": rec["seconds"],
                "psnr": rec["scores"]["summary"]["psnr"]["mean"],
                "records": [{"psnr": r["psnr"], "block": r["block"]}
                            for r in rec["scores"]["records"]],
                "jaw_true": ls.get("jaw_open_true"),
                "jaw_tracked": [np.nan if v is None else v
                                for v in ls.get("jaw_open_tracked", [])] or None,
                "jaw_open": ls.get("correlation")})
            print(f"{clip} {case}: PSNR {per_case[case][-1]['psnr']:.2f} dB"
                  + (f", jawOpen r {ls['correlation']['r_at_0']:.2f} (lag 0)"
                     if ls.get("correlation") else ""), flush=True)
    per_case = {case: rows for case, rows in per_case.items() if rows}
    cases = list(per_case)
    summary = {case: _pooled(rows) for case, rows in per_case.items()}
    for case, rows in per_case.items():
        for row in rows:
            row.pop("records", None)
            for key in ("jaw_true", "jaw_tracked"):
                if row.get(key) is not None:
                    row[key] = [None if not np.isfinite(v) else round(float(v), 5)
                                for v in row[key]]
    r_audio = (summary.get("audio", {}).get("jaw_open") or {}).get("r_at_0")
    write_result(args.json, "lip_sync",
                 "HFA-GP's audio-driven avatar: jawOpen of its tracked renders against the "
                 "truth, Pearson r at lag 0, pooled over the held-out clips",
                 r_audio, None, "r",
                 target="audio: r >= 0.7 at a lag of at most one frame, shuffled |r| < 0.2, "
                        "PSNR >= 24 dB; 3DMM with true coefficients >= 25 dB",
                 video=str(video), clips=clips,
                 runs=given, summary=summary, per_clip=per_case,
                 seconds=round(time.time() - t0, 1),
                 tracked_against_true_coefficients=paired_drop(out, clips, "3dmm, tracked",
                                                               "3dmm, true")
                 if "3dmm" in runs else None)
    if args.figure and args.json:
        figures(video, out, json.loads(Path(args.json).read_text()), Path(args.figure))
    for case in cases:
        s = summary[case]
        jo = s.get("jaw_open") or {}
        print(f"{case:16s} PSNR {s['psnr']['mean'] if 'psnr' in s else float('nan'):6.2f}  "
              f"r(0) {jo.get('r_at_0') if jo.get('r_at_0') is not None else float('nan'):5.2f}  "
              f"best {jo.get('r_best') if jo.get('r_best') is not None else float('nan'):5.2f}"
              f" at lag {jo.get('best_lag')}")


if __name__ == "__main__":
    main()
