from __future__ import annotations

import numpy as np
import pytest

from pica_mi.train import SPLIT_NAMES, Splits, make_splits

CAMERAS = [f"4000{i:02d}" for i in range(24)]
SEGMENTS = ["EXP_neutral", "EXP_jaw_open", "EXP_smile", "EXP_frown", "SEN_sentence_1",
            "NEUTRAL_rotate", "EXP_cheeks"]


def test_deterministic_disjoint_and_neutral_stays_in_train():
    a = make_splits(CAMERAS, SEGMENTS, 4, 2, seed=5)
    b = make_splits(list(reversed(CAMERAS)), list(reversed(SEGMENTS)), 4, 2, seed=5)
    assert set(a.heldout_cameras) == set(b.heldout_cameras)
    assert set(a.heldout_segments) == set(b.heldout_segments)
    assert len(a.heldout_cameras) == 4 and len(a.heldout_segments) == 2
    assert sorted(a.train_cameras + a.heldout_cameras) == sorted(CAMERAS)
    assert sorted(a.train_segments + a.heldout_segments) == sorted(SEGMENTS)
    assert not set(a.train_cameras) & set(a.heldout_cameras)
    assert {"EXP_neutral", "NEUTRAL_rotate"} <= set(a.train_segments)
    assert a.train_cameras == [c for c in CAMERAS if c in a.train_cameras]  # capture order
    others = [make_splits(CAMERAS, SEGMENTS, 4, 2, seed=s) for s in range(6, 12)]
    assert any(set(o.heldout_cameras) != set(a.heldout_cameras) for o in others)
    # neutral segments are never held out, whatever the seed
    for s in range(20):
        held = make_splits(CAMERAS, SEGMENTS, 1, 5, seed=s).heldout_segments
        assert not any("neutral" in h.lower() for h in held)


def test_for_split_and_unknown_name():
    sp = make_splits(CAMERAS, SEGMENTS, 3, 2, seed=0)
    assert sp.for_split("train") == (sp.train_cameras, sp.train_segments)
    assert sp.for_split("heldout-cameras") == (sp.heldout_cameras, sp.train_segments)
    assert sp.for_split("heldout-expressions") == (sp.train_cameras, sp.heldout_segments)
    with pytest.raises(ValueError, match="heldout-cameras") as info:
        sp.for_split("test")
    assert all(name in str(info.value) for name in SPLIT_NAMES)


def test_save_load_round_trip(tmp_path):
    sp = make_splits(CAMERAS, SEGMENTS, 3, 2, seed=1)
    assert Splits.load(sp.save(tmp_path / "splits.json")) == sp
    (tmp_path / "bad.json").write_text('{"train_cameras": ["a"]}')
    with pytest.raises(ValueError, match="bad.json"):
        Splits.load(tmp_path / "bad.json")


def test_positions_spread_the_heldout_cameras():
    angles = np.arange(24) * (2 * np.pi / 24)
    pos = {c: (np.cos(a), np.sin(a), 0.0) for c, a in zip(CAMERAS, angles)}
    held = make_splits(CAMERAS, SEGMENTS, 4, 0, seed=2, camera_positions=pos).heldout_cameras
    idx = sorted(CAMERAS.index(c) for c in held)
    gaps = np.diff(idx + [idx[0] + 24])
    assert gaps.min() >= 5  # about a quarter turn apart


def test_impossible_requests_are_refused():
    with pytest.raises(ValueError, match="at least one must stay in train"):
        make_splits(CAMERAS, SEGMENTS, 24, 1, seed=0)
    with pytest.raises(ValueError, match="keep_in_train"):
        make_splits(CAMERAS, SEGMENTS, 1, 6, seed=0)
    with pytest.raises(ValueError, match="duplicate"):
        make_splits(CAMERAS + CAMERAS[:1], SEGMENTS, 1, 1, seed=0)
    with pytest.raises(ValueError, match="both"):
        Splits(["a"], ["a"], ["x"], [], {})
