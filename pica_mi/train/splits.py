"""The splits vocabulary of every method, and the train / held-out splits of one capture.

:data:`SPLIT_VOCABULARY` names each evaluation split once, with its meaning; a method offers
some of them (``MethodSpec.splits``) and writes their meanings into its run's ``splits.json``
(``split_meanings``), so a reader of a run folder knows what each split holds:

* ``train``: training cameras x training segments (of the people trained on);
* ``heldout-cameras``: cameras never trained on x training segments (novel views of seen
  expressions);
* ``heldout-expressions``: training cameras x segments never trained on (unseen expressions
  from seen views);
* ``unseen-identities``: people never trained on, at held-out cameras, every segment.
* ``heldout-frames``: frames of a monocular video never trained on, at its camera;
* ``off-view``: those held-out frames from other viewpoints (where the capture has them).

:class:`Splits` / :func:`make_splits` are the cameras-and-segments splits of one capture
(PiCA); a multi-person corpus adds identities and a conditioning pool
(:class:`pica_mi.pva.datamanager.PVASplits`).
"""
from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pica_mi.io import atomic_write_text

SPLIT_VOCABULARY = {
    "train": "training cameras x training segments, of the people trained on",
    "heldout-cameras": "cameras never trained on x training segments (novel views of seen "
                       "expressions)",
    "heldout-expressions": "training cameras x segments never trained on (unseen expressions "
                           "from seen views)",
    "unseen-identities": "people never trained on, at held-out cameras, every segment",
    "heldout-frames": "frames of a monocular video never trained on, at the video's camera",
    "off-view": "the held-out frames of a monocular video from other viewpoints",
}
SPLIT_NAMES = ("train", "heldout-cameras", "heldout-expressions")


def split_meanings(names) -> dict[str, str]:
    """``{name: meaning}`` of the given split names (ValueError for a name not in the
    vocabulary)."""
    unknown = [n for n in names if n not in SPLIT_VOCABULARY]
    if unknown:
        raise ValueError(f"splits {unknown} are not in the vocabulary "
                         f"({', '.join(SPLIT_VOCABULARY)})")
    return {n: SPLIT_VOCABULARY[n] for n in names}
_LIST_FIELDS = ("train_cameras", "heldout_cameras", "train_segments", "heldout_segments")


@dataclass
class Splits:
    """Camera ids and segment names of each side of the split (lists of str, in the order
    of the capture); ``extra``: how they were made (seed, keep_in_train, ...)."""

    train_cameras: list[str]
    heldout_cameras: list[str]
    train_segments: list[str]
    heldout_segments: list[str]
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in _LIST_FIELDS:
            setattr(self, name, [str(x) for x in getattr(self, name)])
        for a, b in (("train_cameras", "heldout_cameras"),
                     ("train_segments", "heldout_segments")):
            both = sorted(set(getattr(self, a)) & set(getattr(self, b)))
            if both:
                raise ValueError(f"Splits: {both} are in both {a} and {b}")
        for name in _LIST_FIELDS:
            values = getattr(self, name)
            if len(set(values)) != len(values):
                raise ValueError(f"Splits: {name} has duplicates")

    def for_split(self, name: str) -> tuple[list[str], list[str]]:
        """``(cameras, segments)`` of split ``name`` (one of :data:`SPLIT_NAMES`)."""
        if name == "train":
            return list(self.train_cameras), list(self.train_segments)
        if name == "heldout-cameras":
            return list(self.heldout_cameras), list(self.train_segments)
        if name == "heldout-expressions":
            return list(self.train_cameras), list(self.heldout_segments)
        raise ValueError(f"unknown split {name!r}; valid: {', '.join(SPLIT_NAMES)}")

    def to_dict(self) -> dict:
        return {**{k: list(getattr(self, k)) for k in _LIST_FIELDS}, "extra": dict(self.extra),
                "split_meanings": split_meanings(SPLIT_NAMES)}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the splits as JSON, atomically; returns the path."""
        return atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Splits":
        """Read :meth:`save` output; ``ValueError`` naming the file when it is malformed."""
        path = Path(path)
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ValueError(f"{path}: splits file not found") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(d, dict):
            raise ValueError(f"{path}: expected a JSON object")
        missing = [k for k in _LIST_FIELDS if not isinstance(d.get(k), list)]
        if missing:
            raise ValueError(f"{path}: missing or non-list keys {missing}")
        try:
            return cls(**{k: d[k] for k in _LIST_FIELDS}, extra=dict(d.get("extra") or {}))
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None


def _farthest_points(ids: list[str], positions: Mapping, n: int,
                     rng: np.random.Generator) -> list[str]:
    """``n`` of ``ids`` spread over the rig: a random first camera, then each next one the
    farthest (Euclidean) from those already chosen."""
    missing = [c for c in ids if c not in positions]
    if missing:
        raise ValueError(f"make_splits: camera_positions lacks cameras {missing[:5]}")
    xyz = np.array([np.asarray(positions[c], dtype=np.float64).reshape(3) for c in ids])
    chosen = [int(rng.integers(len(ids)))]
    dist = np.linalg.norm(xyz - xyz[chosen[0]], axis=1)
    while len(chosen) < n:
        dist[chosen] = -1.0
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(xyz - xyz[nxt], axis=1))
    return [ids[i] for i in chosen]


def make_splits(camera_ids: Sequence, segments: Sequence[str], n_heldout_cameras: int,
                n_heldout_segments: int, seed: int, keep_in_train: Sequence[str] = ("neutral",),
                camera_positions: Mapping | None = None) -> Splits:
    """Choose held-out cameras and expression segments, deterministically from ``seed``.

    Args:
        camera_ids: all camera ids (converted to str).
        segments: all expression segment names.
        n_heldout_cameras: cameras to hold out (at least one camera stays in train).
        n_heldout_segments: segments to hold out; never one whose name contains (ignoring
            case) any string of ``keep_in_train``.
        seed: the choice depends only on the seed and the sets of ids and names, not on
            their order; cameras and segments use separate random streams.
        camera_positions: optional camera id -> ``(3,)`` centre; when given, held-out
            cameras are spread by farthest-point sampling from a random first one, else they
            are a uniform random choice.

    Returns:
        :class:`Splits` with each list in the order of the inputs.
    """
    cams = [str(c) for c in camera_ids]
    segs = [str(s) for s in segments]
    for what, values in (("camera_ids", cams), ("segments", segs)):
        dup = sorted({v for v in values if values.count(v) > 1})
        if dup:
            raise ValueError(f"make_splits: duplicate {what} {dup[:5]}")
    for what, n in (("n_heldout_cameras", n_heldout_cameras),
                    ("n_heldout_segments", n_heldout_segments)):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"make_splits: {what} must be an int >= 0, got {n!r}")
    if n_heldout_cameras >= len(cams) and n_heldout_cameras > 0:
        raise ValueError(f"make_splits: cannot hold out {n_heldout_cameras} of {len(cams)} "
                         "cameras (at least one must stay in train)")
    keep = [k.lower() for k in keep_in_train]
    eligible = sorted(s for s in segs if not any(k in s.lower() for k in keep))
    if n_heldout_segments > len(eligible) or (n_heldout_segments and
                                              n_heldout_segments >= len(segs)):
        raise ValueError(f"make_splits: cannot hold out {n_heldout_segments} segments; "
                         f"{len(eligible)} of {len(segs)} may be held out (the others match "
                         f"keep_in_train={tuple(keep_in_train)}) and one must stay in train")
    cam_rng = np.random.default_rng([int(seed), 0])
    seg_rng = np.random.default_rng([int(seed), 1])
    pool = sorted(cams)
    if n_heldout_cameras == 0:
        held_c: set[str] = set()
    elif camera_positions is not None:
        held_c = set(_farthest_points(pool, {str(k): v for k, v in camera_positions.items()},
                                      int(n_heldout_cameras), cam_rng))
    else:
        held_c = {pool[i] for i in cam_rng.choice(len(pool), int(n_heldout_cameras),
                                                  replace=False)}
    held_s = ({eligible[i] for i in seg_rng.choice(len(eligible), int(n_heldout_segments),
                                                   replace=False)}
              if n_heldout_segments else set())
    return Splits(train_cameras=[c for c in cams if c not in held_c],
                  heldout_cameras=[c for c in cams if c in held_c],
                  train_segments=[s for s in segs if s not in held_s],
                  heldout_segments=[s for s in segs if s in held_s],
                  extra={"seed": int(seed), "keep_in_train": list(keep_in_train),
                         "camera_choice": "farthest" if camera_positions is not None
                         else "random"})
