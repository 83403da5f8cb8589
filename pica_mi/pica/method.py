"""PiCA as a trainable method: one training step (losses), predictions for evaluation and
rendering, and the images logged during training."""
from __future__ import annotations

import numpy as np
import torch

import pica_mi
from pica_mi.pica.config import PiCAConfig
from pica_mi.pica.datamanager import PiCADataManager, View, region_weights_from_parts
from pica_mi.pica.model import PiCAModel
from pica_mi.pica.renderer import PiCARenderer
from pica_mi.pica.smoothness import GeometricSmoothness
from pica_mi.train import distributed as dist


def _pose_matrices(pose: np.ndarray):
    R, t = pose[:, :3], pose[:, 3]
    head_to_world = np.eye(4)
    head_to_world[:3, :3], head_to_world[:3, 3] = R, t
    return head_to_world, np.linalg.inv(head_to_world)


class PiCAMethod:
    """Binds a capture, its splits and a :class:`PiCAConfig` into something the trainer runs.

    The model lives on :attr:`device` (:func:`pica_mi.device` when the method is built); the
    data manager keeps its tensors on the CPU and each step moves its batch there once."""

    def __init__(self, capture, splits, cfg: PiCAConfig):
        self.cfg = cfg
        self.device = pica_mi.device()
        m = cfg.model
        self.data = PiCADataManager(capture, splits, m.position_map_size, m.texture_size)
        frames = self.data.training_frames()
        pos = torch.stack([f.position_map for f in frames])
        tex = torch.stack([f.texture for f in frames])
        g_mean = pos.mean(0)
        self.model = PiCAModel(m, g_mean.numpy(), tex.mean(0).numpy(),
                               float(tex.std()) + 1e-6, float((pos - g_mean).std()) + 1e-6)
        weights = region_weights_from_parts(self.data.parts, self.data.n_vertices,
                                            cfg.loss.laplacian_high, cfg.loss.laplacian_low)
        self.model.smoothness = GeometricSmoothness(
            self.data.neutral, self.data.faces, weights, cfg.loss.smooth_gradient,
            cfg.loss.smooth_laplacian, cfg.loss.ema)
        self.model.to(self.device)
        cam0 = capture.camera(splits.train_cameras[0])
        self.renderer = PiCARenderer(self.data.faces, self.data.uvs, self.data.face_uvs,
                                     self.data.n_vertices, cam0, m.pixel_decoder,
                                     subpixels=cfg.render_subpixels)
        cameras = splits.train_cameras + splits.heldout_cameras
        #: the background actually used: "capture" (the plates) or "black"
        self.background = cfg.background
        if cfg.background == "auto":
            has_plates = all((p := capture.background_path(c)) is not None and p.exists()
                             for c in cameras)
            self.background = "capture" if has_plates else "black"
        if self.background == "capture":
            for c in cameras:
                self.data.background(c)  # fail now, naming the camera, not mid-fit
        self.samples_per_step = cfg.batch_size
        self._last_vertices = None
        self._backgrounds: dict[str, torch.Tensor] = {}

    # ------------------------------------------------------------------ decoding
    def view_direction(self, view: View) -> torch.Tensor:
        """(3,) unit direction from the head centre to the camera, head-local."""
        cam = self.data.capture.camera(view.camera_id)
        R, t = view.frame.pose[:, :3], view.frame.pose[:, 3]
        c = R.T @ (cam.center - t)
        return torch.tensor(c / np.linalg.norm(c), dtype=torch.float32, device=self.device)

    def decode_views(self, views: list[View], eps: torch.Tensor | None):
        """Encode the views' frames (their tensors on :attr:`device`), sample (or take the
        mean of) the latent, decode.

        Returns dict with mean, logvar, z (B, 4, 8, 8), G (B, 3, w, w), E (B, 4, w, w) and
        vertices (B, V, 3) (head-local mm)."""
        tex = torch.stack([v.frame.texture for v in views])
        pos = torch.stack([v.frame.position_map for v in views])
        mean, logvar = self.model.encode(tex, pos)
        z = mean if eps is None else mean + torch.exp(0.5 * logvar) * eps
        return self.decode_latent(z, views) | {"mean": mean, "logvar": logvar}

    def decode_latent(self, z: torch.Tensor, views: list[View]):
        vdir = torch.stack([self.view_direction(v) for v in views])
        G, E = self.model.decode(z, vdir)
        return {"z": z, "G": G, "E": E, "vertices": self.data.mapper.sample(G)}

    def render_view(self, vertices: torch.Tensor, E: torch.Tensor, view_pose: np.ndarray,
                    camera, seed: int = 0, slot: int = 0) -> torch.Tensor:
        """vertices (V, 3) head-local, E (4, w, w) -> (H, W, 5) (RGB, alpha, mask); ``slot``:
        the batch element (see :class:`PiCARenderer`). RGB is composited over the camera's
        background plate when :attr:`background` is ``"capture"`` and ``camera`` is one of
        the capture's (other cameras, e.g. an orbit, get black)."""
        h2w, w2h = _pose_matrices(view_pose)
        R = torch.tensor(h2w[:3, :3], dtype=torch.float32, device=vertices.device)
        t = torch.tensor(h2w[:3, 3], dtype=torch.float32, device=vertices.device)
        world = vertices @ R.T + t
        img = self.renderer.render(world, E, self.model.pixel_decoder, camera, w2h, seed=seed,
                                   slot=slot)
        if self.background == "capture" and camera.id in self.data.capture.cameras:
            if camera.id not in self._backgrounds:
                self._backgrounds[camera.id] = self.data.background(camera.id).to(img.device)
            rgb = img[..., :3] + (1.0 - img[..., 3:4]) * self._backgrounds[camera.id]
            img = torch.cat([rgb, img[..., 3:]], -1)
        return img

    # ------------------------------------------------------------------ training
    def training_step(self, step: int, rng: np.random.Generator) -> dict:
        """One step on ``cfg.batch_size`` views; under data parallelism every process draws
        the same global batch and works on its own slice of it (losses are means over it)."""
        views = self.data.sample(rng, self.cfg.batch_size)
        eps = torch.from_numpy(rng.standard_normal((len(views), self.cfg.model.latent_channels, 8, 8))
                               .astype(np.float32))
        views, eps = dist.shard(views), dist.shard(eps)
        views, eps = [v.to(self.device) for v in views], eps.to(self.device)
        out = self.decode_views(views, eps)
        L = self.cfg.loss
        image_loss, sq_err, n_fg = 0.0, 0.0, 0.0
        for b, view in enumerate(views):
            cam = self.data.capture.camera(view.camera_id)
            img = self.render_view(out["vertices"][b], out["E"][b], view.frame.pose, cam,
                                   seed=step, slot=b)
            m = view.mask[..., None]
            err = ((img[..., :3] - view.image) ** 2 * m).sum()
            fg = m.sum() * 3 + 1e-6
            image_loss = image_loss + err / fg / len(views)
            sq_err, n_fg = sq_err + float(err.detach()), n_fg + float(fg)
        tracked = torch.stack([v.frame.vertices for v in views])
        losses = {
            "image": image_loss,
            "kl": PiCAModel.kl(out["mean"], out["logvar"]),
            "vertex": (out["vertices"] - tracked).pow(2).mean(),
            "smooth_gradient": self.model.smoothness.gradient_term(out["G"]),
            "smooth_laplacian": self.model.smoothness.laplacian_term(out["vertices"]),
        }
        total = (L.image * losses["image"] + L.kl * losses["kl"] + L.vertex * losses["vertex"]
                 + losses["smooth_gradient"] + losses["smooth_laplacian"])
        self._last_vertices = out["vertices"].detach()
        mse = sq_err / max(n_fg, 1e-6)
        return {"loss": total, **losses, "psnr_linear": float(-10 * np.log10(max(mse, 1e-12)))}

    def after_step(self, step: int) -> None:
        if self._last_vertices is not None:
            batch_mean = self._last_vertices.mean(0, keepdim=True)
            dist.all_reduce_mean([batch_mean])
            self.model.smoothness.update_target(batch_mean)

    # ------------------------------------------------------------------ prediction
    @torch.no_grad()
    def predict(self, segment: str, frame: str, camera_id: str) -> dict:
        """The avatar decoded from the frame's encoder inputs (latent = posterior mean), seen
        from ``camera_id``: dict of numpy rgb (H, W, 3), alpha (H, W), gt (H, W, 3), mask."""
        view = self.data.view(segment, frame, camera_id)
        out = self.decode_views([view.to(self.device)], None)
        img = self.render_view(out["vertices"][0], out["E"][0], view.frame.pose,
                               self.data.capture.camera(camera_id)).cpu()
        return {"rgb": img[..., :3].numpy(), "alpha": img[..., 3].numpy(),
                "gt": view.image.numpy(), "mask": view.mask.numpy()}

    def log_images(self, step: int) -> dict:
        out = {}
        for split in ("train", "heldout-cameras"):
            views = self.data.views_of(split)
            if not views:
                continue
            s, f, c = views[len(views) // 2]
            p = self.predict(s, f, c)
            out[split] = np.concatenate([p["gt"], np.clip(p["rgb"], 0, 1)], 1)
        return out
