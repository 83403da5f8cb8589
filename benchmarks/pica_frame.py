"""One full PiCA frame, forward only, at 256x256 (paper-size decoders and maps): decode the
latent (PyTorch), build the mesh S(G) and place it, rasterize and shade (Mitsuba + the Dr.Jit
pixel decoder). Prints ms per frame and the share of each stage.

Usage: python benchmarks/pica_frame.py [--size 256] [--repeats 10] [--config paper|small]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from _result import sync, write_result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--config", default="paper")
    ap.add_argument("--json", default=None, help="also write the result here")
    args = ap.parse_args()

    import torch

    import pica_mi

    variant = pica_mi.set_variant()
    import drjit as dr

    from pica_mi.head import coarse_mesh, procedural_head
    from pica_mi.pica.config import get_config
    from pica_mi.pica.model import PiCAModel
    from pica_mi.pica.renderer import PiCARenderer
    from pica_mi.pica.uvmaps import PositionMapper
    from pica_mi.render.raster import RasterRenderer
    from pica_mi.synth.rig import make_camera

    cfg = get_config(args.config).model
    head, _ = coarse_mesh(procedural_head(), target_vertices=3000)
    w, T = cfg.position_map_size, cfg.texture_size
    mapper = PositionMapper(head.faces, head.uvs, head.face_uvs, len(head.vertices), w)
    g_mean = mapper.position_map(head.vertices).transpose(2, 0, 1)
    torch.manual_seed(0)
    dev = pica_mi.device()
    model = PiCAModel(cfg, g_mean, np.zeros((3, T, T)), 1.0, 1.0).eval().to(dev)
    cam = make_camera("bench", [0, 0, 900.0], [0, 0, 0], args.size, args.size, 20.0)
    renderer = PiCARenderer(head.faces, head.uvs, head.face_uvs, len(head.vertices), cam,
                            cfg.pixel_decoder)
    raster_only = RasterRenderer(head.vertices[renderer.pos_index], renderer_faces(head),
                                 None, [cam], buffers=("mask",))
    z = torch.randn(1, cfg.latent_channels, 8, 8).to(dev)
    vdir = torch.tensor([[0.0, 0.0, 1.0]], device=dev)
    pose = np.hstack([np.eye(3), np.zeros((3, 1))])

    def frame():
        sync()
        t0 = time.perf_counter()
        with torch.no_grad():
            G, E = model.decode(z, vdir)
            sync()
            t1 = time.perf_counter()
            verts = mapper.sample(G)[0]
            world = verts @ torch.tensor(pose[:, :3].T, dtype=torch.float32, device=dev) + \
                torch.tensor(pose[:, 3], dtype=torch.float32, device=dev)
            sync()
            t2 = time.perf_counter()
            img = renderer.render(world, E[0], model.pixel_decoder, cam, np.eye(4))
            sync()
            t3 = time.perf_counter()
        raster_only.set_vertices(world.cpu().numpy()[renderer.pos_index])
        t4 = time.perf_counter()
        r = raster_only.render(0)
        dr.eval(r)
        sync()
        t5 = time.perf_counter()
        return np.array([t1 - t0, t2 - t1, t3 - t2, t5 - t4]), \
            float(img[..., 3].cpu().numpy().mean())

    for _ in range(3):
        frame()
    times = np.median([frame()[0] for _ in range(args.repeats)], axis=0)
    coverage = frame()[1]
    decode, mesh, render, raster = times * 1000
    shade = max(render - raster, 0.0)
    total = decode + mesh + render
    print(f"PiCA frame ({args.config} decoders, {w}x{w} maps, {len(head.vertices)} vertices), "
          f"{args.size}x{args.size}, {variant}, {100 * coverage:.0f}% of pixels covered")
    for name, t in (("decode latent (torch)", decode), ("build mesh S(G)", mesh),
                    ("rasterize", min(raster, render)), ("shade (pixel decoder)", shade)):
        print(f"  {name:24s} {t:7.2f} ms  {100 * t / total:5.1f}%")
    print(f"  {'total':24s} {total:7.2f} ms per frame ({1000 / total:.1f} frames/s)")
    write_result(args.json, "pica_frame", f"PiCA frame, forward, {args.size}x{args.size} "
                 f"({args.config} decoders)", total, variant=variant, size=args.size,
                 shares={"decode": decode / total, "mesh": mesh / total,
                         "rasterize": min(raster, render) / total, "shade": shade / total})


def renderer_faces(head):
    from pica_mi.render.mesh import split_uv_seams

    return split_uv_seams(head.faces, head.face_uvs, head.uvs)[2]


if __name__ == "__main__":
    main()
