"""What feeds PVA: a multi-identity corpus, its splits, training samples, conditioning views
and the initial background estimates.

A corpus is a folder with ``corpus.json`` (``{"identities": [name, ...]}``) and one capture
(Multiface layout) per identity, all taken with the same rig (same camera ids and
calibration). :class:`PVASplits` records the held-out identities (never trained on: the
``unseen-identities`` split), held-out cameras (never a target or a conditioning view in
training), held-out expression segments and the conditioning pool (the training cameras
nearest the rig's frontal axis, from which conditioning views are drawn).
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from pica_mi.capture.errors import CaptureError
from pica_mi.io import atomic_write_text

#: evaluation splits of a PVA run
PVA_SPLITS = ("unseen-identities", "heldout-cameras", "heldout-expressions", "train")


def read_corpus(path) -> tuple[Path, list[str]]:
    """(root, identity names) of a corpus folder; CaptureError naming the problem."""
    root = Path(path)
    index = root / "corpus.json"
    if not index.is_file():
        raise CaptureError(root, "not a corpus (no corpus.json; make one with "
                                 "'pica-mi synth --preset pva')")
    try:
        data = json.loads(index.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(index, f"not valid JSON ({exc})") from None
    names = data.get("identities") if isinstance(data, dict) else None
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise CaptureError(index, "expected {\"identities\": [name, ...]} with at least one name")
    missing = [n for n in names if not (root / n).is_dir()]
    if missing:
        raise CaptureError(index, f"identity folder(s) {missing[:5]} missing")
    return root, names


@dataclass
class PVASplits:
    train_identities: list[str]
    heldout_identities: list[str]
    train_cameras: list[str]
    heldout_cameras: list[str]
    conditioning_cameras: list[str]     # the pool, most frontal first
    train_segments: list[str]
    heldout_segments: list[str]
    extra: dict = field(default_factory=dict)

    def save(self, path) -> None:
        from pica_mi.train.splits import split_meanings

        atomic_write_text(Path(path), json.dumps(
            {**asdict(self), "split_meanings": split_meanings(PVA_SPLITS)}, indent=1))

    @classmethod
    def load(cls, path) -> PVASplits:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if isinstance(data, dict):
                data.pop("split_meanings", None)
            return cls(**data)
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: missing") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, TypeError) as exc:
            raise ValueError(f"{path}: not a PVA splits file ({exc})") from None

    def training_on_the_rest(self, identities: list[str]) -> PVASplits:
        """These splits with every one of ``identities`` (a corpus's) that is not held out
        trained on: a larger training set with the same test set."""
        held = set(self.heldout_identities)
        return replace(self, train_identities=[i for i in identities if i not in held],
                       extra={**self.extra, "trained_on_the_rest": True})

    def check_against(self, identities: list[str], capture: Capture) -> None:
        """ValueError naming what these splits list that the corpus lacks (identities, or
        cameras and segments of its first capture), or when nothing is left to train on."""
        missing = []
        for what, listed, have in (
                ("identities", self.train_identities + self.heldout_identities, identities),
                ("cameras", self.train_cameras + self.heldout_cameras
                 + self.conditioning_cameras, capture.camera_ids),
                ("segments", self.train_segments + self.heldout_segments,
                 list(capture.segments))):
            lost = sorted(set(listed) - set(have))
            if lost:
                missing.append(f"{what} {', '.join(lost)}")
        if missing:
            raise ValueError("the splits name what the corpus does not have: "
                             + "; ".join(missing))
        if not self.train_identities or not self.conditioning_cameras:
            raise ValueError("the splits leave no identity to train on or no conditioning pool")


def frontal_order(cameras: dict, ids: list[str]) -> list[str]:
    """``ids`` sorted by the angle between each camera's position and the rig's mean
    viewing direction (the most frontal first)."""
    centres = np.stack([cameras[c].center for c in ids])
    dirs = centres / np.linalg.norm(centres, axis=1, keepdims=True)
    axis = dirs.mean(0)
    axis /= np.linalg.norm(axis)
    return [ids[i] for i in np.argsort(-(dirs @ axis), kind="stable")]


def spread_subset(cameras: dict, pool: list[str], n: int) -> list[str]:
    """``n`` cameras of ``pool``: its first (most frontal) one, then farthest-point picks."""
    if n > len(pool):
        raise ValueError(f"{n} conditioning views asked for, the pool has {len(pool)} cameras")
    centres = {c: np.asarray(cameras[c].center, float) for c in pool}
    chosen = [pool[0]]
    while len(chosen) < n:
        best = max((c for c in pool if c not in chosen),
                   key=lambda c: min(np.linalg.norm(centres[c] - centres[o]) for o in chosen))
        chosen.append(best)
    return chosen


def camera_yaw(cameras: dict, ids: list[str]) -> dict[str, float]:
    """Each camera's yaw (degrees) about the rig's vertical, from its frontal axis: the angle
    of its centre around the world's +Y, 0 for the rig's mean viewing direction."""
    centres = np.stack([cameras[c].center for c in ids])
    dirs = centres / np.linalg.norm(centres, axis=1, keepdims=True)
    axis = dirs.mean(0)
    front = np.arctan2(axis[0], axis[2])
    yaw = np.degrees(np.arctan2(dirs[:, 0], dirs[:, 2]) - front)
    return {c: float((y + 180.0) % 360.0 - 180.0) for c, y in zip(ids, yaw)}


def yaw_spread(cameras: dict, ids: list[str], n: int) -> list[str]:
    """``n`` of ``ids`` evenly over their yaw range: sorted by yaw, the cameras at the
    quantiles (k + 0.5) / n (each a different camera)."""
    if n <= 0:
        return []
    yaw = camera_yaw(cameras, ids)
    order = sorted(ids, key=lambda c: (yaw[c], c))
    picks = [order[min(int((k + 0.5) * len(order) / n), len(order) - 1)] for k in range(n)]
    return sorted(dict.fromkeys(picks))


def make_pva_splits(identities: list[str], capture: Capture, n_heldout_identities: int,
                    n_heldout_cameras: int, n_heldout_segments: int, pool_size: int,
                    seed: int, heldout_cameras: str = "spread") -> PVASplits:
    """Held-out identities at random (by ``seed``); held-out cameras ``spread`` over the
    rig's yaw range (:func:`yaw_spread`) with the conditioning pool the most frontal of the
    rest, or (``off-pool``, the older protocol) the pool first and held-out cameras at random
    outside it; one held-out non-neutral expression segment."""
    rng = np.random.default_rng([seed, 31])
    if not 0 <= n_heldout_identities < len(identities):
        raise ValueError(f"cannot hold out {n_heldout_identities} of {len(identities)} "
                         "identities (at least one must be trained on)")
    ids = sorted(identities)
    held = sorted(rng.choice(ids, n_heldout_identities, replace=False).tolist()) \
        if n_heldout_identities else []
    cams = capture.camera_ids
    order = frontal_order(capture.cameras, cams)
    if pool_size + n_heldout_cameras > len(cams):
        raise ValueError(f"{len(cams)} cameras cannot give a conditioning pool of {pool_size} "
                         f"and {n_heldout_cameras} held-out cameras")
    if heldout_cameras == "spread":
        held_cams = yaw_spread(capture.cameras, cams, n_heldout_cameras)
        pool = [c for c in order if c not in held_cams][:pool_size]
    elif heldout_cameras == "off-pool":
        pool = order[:pool_size]
        rest = [c for c in cams if c not in pool]
        held_cams = sorted(np.random.default_rng([seed, 32]).choice(
            rest, n_heldout_cameras, replace=False).tolist()) if n_heldout_cameras else []
    else:
        raise ValueError(f"held-out cameras '{heldout_cameras}': choose spread or off-pool")
    segs = list(capture.segments)
    eligible = sorted(s for s in segs if "neutral" not in s.lower())
    n_seg = min(n_heldout_segments, len(eligible), max(len(segs) - 1, 0))
    held_segs = sorted(np.random.default_rng([seed, 33]).choice(
        eligible, n_seg, replace=False).tolist()) if n_seg else []
    return PVASplits(
        train_identities=[i for i in identities if i not in held], heldout_identities=held,
        train_cameras=[c for c in cams if c not in held_cams], heldout_cameras=held_cams,
        conditioning_cameras=pool, train_segments=[s for s in segs if s not in held_segs],
        heldout_segments=held_segs, extra={"seed": seed, "heldout_cameras": heldout_cameras})


@dataclass
class Sample:
    """One training or evaluation item: a person's frame seen from ``target`` given
    ``conditioning`` views of the same frame."""

    identity: str
    segment: str
    frame: str
    conditioning: list[str]
    target: str


class PVADataManager:
    """Images, cameras, head poses and backgrounds of a corpus, and the samples of each split."""

    def __init__(self, corpus_dir, splits: PVASplits, image_size: int | None = None):
        """``image_size``: read every person's capture at that longer image side through
        ideal pinhole cameras (:class:`pica_mi.capture.resample.ResampledCapture`)."""
        from pica_mi.capture.resample import open_capture

        self.root, names = read_corpus(corpus_dir)
        self.splits = splits
        self.image_size = image_size
        unknown = [n for n in splits.train_identities + splits.heldout_identities
                   if n not in names]
        if unknown:
            raise CaptureError(self.root / "corpus.json", f"identities {unknown[:5]} of the run "
                                                          "are not in the corpus")
        self.captures = {n: open_capture(self.root / n, image_size) for n in names}
        first = self.captures[splits.train_identities[0]]
        self.cameras = first.cameras
        self.camera_ids = sorted(self.cameras)
        self.camera_index = {c: k for k, c in enumerate(self.camera_ids)}
        for n in splits.train_identities + splits.heldout_identities:
            cap = self.captures[n]
            if sorted(cap.cameras) != self.camera_ids:
                raise CaptureError(cap.root, "a corpus needs one rig: this identity's camera ids "
                                             f"differ from {first.root.name}'s")
        cam0 = self.cameras[self.camera_ids[0]]
        self.size = (cam0.width, cam0.height)
        self._images: dict = {}

    # ------------------------------------------------------------------ images
    def image(self, identity: str, segment: str, frame: str, cam: str) -> torch.Tensor:
        """(H, W, 3) linear RGB."""
        key = (identity, segment, frame, cam)
        if key not in self._images:
            img = self.captures[identity].image(segment, frame, cam)
            self._images[key] = torch.tensor(np.ascontiguousarray(img[..., :3]),
                                             dtype=torch.float32)
        return self._images[key]

    def mask(self, identity: str, segment: str, frame: str, cam: str) -> np.ndarray | None:
        return self.captures[identity].mask(segment, frame, cam)

    def head_pose(self, identity: str, segment: str, frame: str) -> np.ndarray:
        pose = self.captures[identity].head_pose(segment, frame)
        return np.hstack([np.eye(3), np.zeros((3, 1))]) if pose is None else pose

    def conditioning_images(self, s: Sample) -> torch.Tensor:
        """(n, 3, H, W) of the sample's conditioning views."""
        return torch.stack([self.image(s.identity, s.segment, s.frame, c).permute(2, 0, 1)
                            for c in s.conditioning])

    def frames(self, identity: str, segments: list[str]) -> list[tuple[str, str]]:
        segs = self.captures[identity].segments
        return [(s, f) for s in segments if s in segs for f in segs[s]]

    # ------------------------------------------------------------------ background
    def initial_backgrounds(self, progress: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """``(estimate (n_cams, 3, H, W), observed (n_cams, 1, H, W))``: per camera, the mean
        over the training frames of the pixels outside the head mask, and the fraction of
        frames in which each pixel was background; pixels the head always covers are
        inpainted from the nearest observed ones (then lightly smoothed). Without masks, a
        camera's background plate is used when there is one, else the per-pixel median of
        its frames, and every pixel counts as observed."""
        from scipy.ndimage import distance_transform_edt, gaussian_filter
        from tqdm.auto import tqdm

        W, H = self.size
        out = np.zeros((len(self.camera_ids), 3, H, W), np.float32)
        observed = np.ones((len(self.camera_ids), 1, H, W), np.float32)
        frames = [(i, s, f) for i in self.splits.train_identities
                  for s, f in self.frames(i, self.splits.train_segments)]
        for k, cam in enumerate(tqdm(self.camera_ids, desc="background estimates",
                                     disable=not progress)):
            acc, wsum, stack, masked = np.zeros((H, W, 3)), np.zeros((H, W)), [], True
            for i, s, f in frames:
                img = self.image(i, s, f, cam).numpy()
                m = self.mask(i, s, f, cam)
                if m is None:
                    masked = False
                    stack.append(img)
                    continue
                w = 1.0 - np.clip(m, 0, 1)
                w = np.where(w > 0.99, 1.0, 0.0)   # strictly outside the head
                acc += img * w[..., None]
                wsum += w
            if not masked:
                plate = self.captures[self.splits.train_identities[0]].background(cam)
                bg = plate[..., :3] if plate is not None else np.median(np.stack(stack), 0)
            else:
                seen = wsum > 0.5
                observed[k, 0] = wsum / max(len(frames), 1)
                bg = acc / np.maximum(wsum, 1e-6)[..., None]
                if not seen.any():
                    bg[:] = 0.0
                elif not seen.all():
                    _, (iy, ix) = distance_transform_edt(~seen, return_indices=True)
                    filled = bg[iy, ix]
                    smooth = np.stack([gaussian_filter(filled[..., c], 1.5) for c in range(3)], -1)
                    bg = np.where(seen[..., None], bg, smooth)
            out[k] = np.transpose(bg, (2, 0, 1))
        return torch.tensor(out), torch.tensor(observed)

    # ------------------------------------------------------------------ samples
    def sample(self, rng: np.random.Generator, n: int, view_counts: tuple) -> list[Sample]:
        """``n`` random training samples: identity, frame, conditioning views (their count
        from ``view_counts``) from the pool, and a target camera among the other training
        cameras."""
        sp = self.splits
        out = []
        targets = [c for c in sp.train_cameras]
        for _ in range(n):
            ident = sp.train_identities[rng.integers(len(sp.train_identities))]
            frames = self.frames(ident, sp.train_segments)
            seg, fr = frames[rng.integers(len(frames))]
            k = int(view_counts[rng.integers(len(view_counts))])
            cond = [sp.conditioning_cameras[j] for j in
                    rng.choice(len(sp.conditioning_cameras), k, replace=False)]
            choices = [c for c in targets if c not in cond]
            out.append(Sample(ident, seg, fr, cond, choices[rng.integers(len(choices))]))
        return out

    def eval_conditioning(self, n_views: int) -> list[str]:
        """The fixed conditioning cameras of evaluations with ``n_views`` views."""
        return spread_subset(self.cameras, self.splits.conditioning_cameras, n_views)

    def samples_of(self, split: str, n_views: int) -> list[Sample]:
        sp = self.splits
        cond = self.eval_conditioning(n_views)
        if split == "unseen-identities":
            ids, segs, cams = sp.heldout_identities, sp.train_segments + sp.heldout_segments, \
                sp.heldout_cameras
        elif split == "heldout-cameras":
            ids, segs, cams = sp.train_identities, sp.train_segments, sp.heldout_cameras
        elif split in ("heldout-expressions", "train"):
            ids = sp.train_identities
            segs = sp.heldout_segments if split == "heldout-expressions" else sp.train_segments
            # training cameras outside the conditioning pool: four of them, rendered per frame
            cams = [c for c in sp.train_cameras if c not in sp.conditioning_cameras][:4]
        else:
            raise ValueError(f"unknown split '{split}'; choose one of {', '.join(PVA_SPLITS)}")
        return [Sample(i, s, f, cond, c) for i in ids for s, f in self.frames(i, segs)
                for c in cams]


def run_corpus(info: dict, corpus_dir, run_file) -> str:
    """The corpus a run reads: ``corpus_dir`` when given (checked against the data the run
    file ``info`` recorded, at the image size it records: ValueError naming what differs),
    else the one recorded."""
    from pica_mi.capture.resample import open_capture
    from pica_mi.train.runs import check_same_data, data_signature, recorded_data

    corpus = str(corpus_dir) if corpus_dir else info.get("corpus")
    if not isinstance(corpus, str):
        raise ValueError(f"{run_file}: no 'corpus' path (give --corpus)")
    if corpus_dir:
        def signature(path):
            root, people = read_corpus(path)
            return data_signature(open_capture(root / people[0], info.get("image_size")),
                                  people)

        root = read_corpus(corpus)[0]
        check_same_data(recorded_data(info, "corpus", root, signature), signature(root),
                        root, run_file)
    return corpus


def corpus_path(path) -> str:
    return os.fspath(Path(path).resolve())
