"""What an HFA-GP run's encoder does with the frames: how much its basis coefficients vary
from frame to frame, and whether any follows the mouth; and whether the prior itself can show
what the run does not (frames inverted into it, then pivotal tuning).

For every ``LABEL=RUN``: the driver's coefficients ``alpha`` (K,) of every ``--every``-th
training frame, their mean absolute value and standard deviation per coefficient, the
Pearson r of each with the frame's true jawOpen, and the mean distance of the frames'
latents from their mean (W+, flattened); the same for the held-out frames.

With ``--invert SEGMENT/FRAME ...``: each frame is inverted into the first run's prior (its
generator as the run's stage one started, i.e. the prior; the generator frozen), then tuned
around the latent (pivotal tuning), and drawn beside the truth and the run's render:
``--figure``.

Usage: python benchmarks/monocular_latents.py LABEL=RUN ... --capture VIDEO [--every 8]
       [--invert SEG/FRAME ...] [--figure F] [--json F] [--threads N]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _result import write_result


def alpha_statistics(method, frames, driver: str) -> dict:
    d = method.data
    jaw_index = d.coefficient_names.index("jawOpen") if "jawOpen" in d.coefficient_names \
        else None
    with torch.no_grad():
        x = method.inputs(driver, frames)
        alpha = torch.cat([method.model.encoders[driver](x[i:i + 64])
                           for i in range(0, len(x), 64)])
        ws = method.model.basis(alpha).reshape(len(alpha), -1)
    a = alpha.cpu().numpy().astype(np.float64)
    out = {"frames": len(frames), "k": int(a.shape[1]),
           "alpha_mean_abs": np.abs(a).mean(0).round(4).tolist(),
           "alpha_std": a.std(0).round(4).tolist(),
           "latent_spread": float((ws - ws.mean(0)).norm(dim=1).mean()),
           "delta_norm": float(method.model.basis.delta.detach().norm())}
    if jaw_index is not None:
        jaw = np.array([float(d.coefficients(f)[jaw_index]) for f in frames])
        r = [float(np.corrcoef(a[:, k], jaw)[0, 1]) if a[:, k].std() > 0 else 0.0
             for k in range(a.shape[1])]
        out["r_with_jaw_open"] = np.round(r, 4).tolist()
        out["max_abs_r_with_jaw_open"] = float(np.max(np.abs(r)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", metavar="LABEL=RUN")
    ap.add_argument("--capture", default=None)
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--invert", nargs="*", default=[], metavar="SEG/FRAME")
    ap.add_argument("--pti-steps", type=int, default=300)
    ap.add_argument("--figure", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()

    import pica_mi

    if args.threads:
        pica_mi.set_threads(args.threads)
    pica_mi.set_variant()
    from pica_mi.hfagp.run import open_run

    t0 = time.time()
    runs = {}
    for item in args.runs:
        label, _, path = item.partition("=")
        runs[label] = (path, open_run(path, video_dir=args.capture))
    result = {}
    for label, (path, m) in runs.items():
        driver = m.cfg.drivers[0]
        result[label] = {"run": path, "driver": driver,
                         "train": alpha_statistics(m, m.data.train_frames[::args.every], driver),
                         "heldout": alpha_statistics(m, m.data.heldout_frames[::args.every],
                                                     driver)}
        s = result[label]["train"]
        print(f"{label}: alpha std {min(s['alpha_std']):.3f}-{max(s['alpha_std']):.3f}, mean "
              f"|alpha| up to {max(s['alpha_mean_abs']):.2f}, max |r| with jawOpen "
              f"{s.get('max_abs_r_with_jaw_open', float('nan')):.2f}, latent spread "
              f"{s['latent_spread']:.3f}", flush=True)
    if args.invert:
        from pica_mi.hfagp.datamanager import Frame
        from pica_mi.hfagp.run import INIT_FILE
        from pica_mi.metrics.figures import image_table
        from pica_mi.prior.invert import InversionConfig, invert, pivotal_tuning

        path, m = next(iter(runs.values()))
        prior = type(m.model.generator).from_config(m.model.generator.config_dict())
        init = torch.load(f"{path}/{INIT_FILE}", map_location="cpu", weights_only=True)
        prior.load_state_dict({k[len("generator."):]: v for k, v in init.items()
                               if k.startswith("generator.")})
        d = m.data
        cam, bg = d.camera, d.background().numpy()
        rows, labels, inversions = [], [], []
        for item in args.invert:
            seg, _, fid = item.partition("/")
            fr = Frame(seg, fid)
            img, pose = d.image(fr).numpy(), d.head_pose(fr)
            cfg = InversionConfig(pti_steps=args.pti_steps, loss_space="linear")  # its record's
            ws, hist = invert(prior, [img], [cam], pose, cfg, backgrounds=[bg])
            tuned, hist_pti = pivotal_tuning(prior, ws, [img], [cam], pose, cfg,
                                             backgrounds=[bg])
            with torch.no_grad():
                rendered = []
                for g in (prior, tuned):
                    r = g.synthesize(ws, cam, pose)
                    rendered.append((r["rgb"] + (1 - r["alpha"])[..., None]
                                     * torch.from_numpy(bg)).cpu().numpy())
            row = [img, *rendered]
            row += [np.clip(runs[label][1].predict(fr)["rgb"], 0, 1) for label in runs]
            rows.append(row)
            jaw = float(d.coefficients(fr)[d.coefficient_names.index("jawOpen")]) \
                if "jawOpen" in d.coefficient_names else float("nan")
            labels.append(f"{seg} {fid}\njawOpen {jaw:.2f}")
            inversions.append({"frame": item, "jaw_open": jaw,
                               "inversion_loss": hist[-1] if hist else None,
                               "pti_loss": hist_pti[-1] if hist_pti else None})
        if args.figure:
            image_table(rows, args.figure, ["truth", "prior, inverted",
                                            f"prior, PTI {args.pti_steps} steps",
                                            *[f"{label}" for label in runs]], labels=labels)
        result["inversions"] = inversions
    first = next(iter(result.values()))
    write_result(args.json, "monocular_latents",
                 "HFA-GP runs' basis coefficients across training frames: the largest |r| of "
                 "a coefficient with the true jawOpen (first run)",
                 first["train"].get("max_abs_r_with_jaw_open"), None, "r",
                 runs=result, capture=args.capture, every=args.every,
                 seconds=round(time.time() - t0, 1))


if __name__ == "__main__":
    main()
