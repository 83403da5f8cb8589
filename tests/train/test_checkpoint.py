from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from pica_mi.train import CheckpointDir, CheckpointError, load_checkpoint, save_checkpoint

from .toy_method import ToyModel


def make_state(seed: int = 0):
    torch.manual_seed(seed)
    model = ToyModel()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    rng = np.random.default_rng(seed)
    rng.random(3)
    return model, opt, rng


def test_round_trip_restores_everything(tmp_path):
    model, opt, rng = make_state()
    path = save_checkpoint(tmp_path / "c.pt", model, opt, 7, rng, extra={"note": "x", "n": [1, 2]})
    torch_state = torch.get_rng_state()
    raw = torch.load(path, weights_only=True)  # plain data only
    assert raw["step"] == 7 and raw["extra"] == {"note": "x", "n": [1, 2]}
    state = load_checkpoint(path)
    model2, opt2, _ = make_state(seed=1)
    model2.load_state_dict(state["model"])
    opt2.load_state_dict(state["optimizer"])
    for k, v in model.state_dict().items():
        assert torch.equal(v, model2.state_dict()[k]), k
    assert torch.equal(opt.state_dict()["state"][0]["exp_avg"],
                       opt2.state_dict()["state"][0]["exp_avg"])
    rng2 = np.random.default_rng(99)
    rng2.bit_generator.state = state["rng"]["numpy"]
    assert np.array_equal(rng.random(5), rng2.random(5))
    assert torch.equal(state["rng"]["torch"], torch_state)
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind


def test_unsavable_extra_is_refused_before_writing(tmp_path):
    model, opt, rng = make_state()
    with pytest.raises(TypeError, match=r"checkpoint\['extra'\]\['bad'\]"):
        save_checkpoint(tmp_path / "c.pt", model, opt, 1, rng, extra={"bad": object()})
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("content", [b"", b"garbage, not a checkpoint", "pickle", "dict"])
def test_load_of_a_bad_file_raises_checkpoint_error_naming_it(tmp_path, content):
    path = tmp_path / "bad.pt"
    if content == "pickle":
        torch.save({"step": 1, "obj": ToyModel()}, path)  # needs arbitrary unpickling
    elif content == "dict":
        torch.save({"format": "pica-mi-checkpoint", "version": 1, "step": 3}, path)
    else:
        path.write_bytes(content)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    if content == "dict":
        assert "missing keys" in message
    assert isinstance(info.value, ValueError)


def test_truncated_newest_falls_back_and_is_kept_as_corrupt(tmp_path, caplog):
    model, opt, rng = make_state()
    ckpts = CheckpointDir(tmp_path / "checkpoints", keep=3)
    for step in (10, 20, 30):
        ckpts.save(step, model, opt, rng)
    newest = ckpts.path_for(30)
    data = newest.read_bytes()
    newest.write_bytes(data[: len(data) // 2])
    with caplog.at_level(logging.WARNING, logger="pica_mi.train"):
        path, state = ckpts.latest_good()
    assert path == ckpts.path_for(20) and state["step"] == 20
    kept = tmp_path / "checkpoints" / "step_00000030.pt.corrupt"
    assert kept.read_bytes() == data[: len(data) // 2]
    assert str(newest) in caplog.text
    assert [s for s, _ in ckpts.list()] == [10, 20]
    with pytest.raises(CheckpointError, match="step_00000030.pt.corrupt"):
        load_checkpoint(kept)


def test_save_keeps_the_newest_and_removes_stale_temporaries(tmp_path):
    model, opt, rng = make_state()
    ckpts = CheckpointDir(tmp_path, keep=2)
    stale = tmp_path / ".step_00000005.pt.123.abcd.tmp.pt"
    stale.write_bytes(b"half")
    for step in (1, 2, 3, 4):
        ckpts.save(step, model, opt, rng)
    assert [s for s, _ in ckpts.list()] == [3, 4]
    assert ckpts.latest_good()[1]["step"] == 4
    assert not stale.exists()
    assert CheckpointDir(tmp_path / "none").latest_good() is None


def test_wrong_step_in_file_is_treated_as_corrupt(tmp_path):
    model, opt, rng = make_state()
    ckpts = CheckpointDir(tmp_path)
    ckpts.save(1, model, opt, rng)
    save_checkpoint(ckpts.path_for(2), model, opt, 5, rng)
    assert ckpts.latest_good()[1]["step"] == 1
    assert (tmp_path / "step_00000002.pt.corrupt").exists()


def test_a_weights_only_checkpoint_loads_its_weights_and_refuses_to_resume(tmp_path):
    from pica_mi.train import Trainer, TrainerConfig
    from pica_mi.train.checkpoint import weights_only_checkpoint
    from pica_mi.train.export import main as export

    from .toy_method import ToyMethod

    run = tmp_path / "run"
    method = ToyMethod()
    Trainer(run, method, TrainerConfig(iters=4, checkpoint_every=4, progress=False)).fit()
    full = run / "checkpoints" / "step_00000004.pt"
    slim = weights_only_checkpoint(full, tmp_path / "slim" / "step_00000004.pt")
    state, raw = load_checkpoint(slim), load_checkpoint(full)
    assert state["weights_only"] and state["optimizer"] == {} and state["step"] == 4
    fresh = ToyModel()
    fresh.load_state_dict(state["model"])
    for k, v in raw["model"].items():
        assert fresh.state_dict()[k].dtype == v.dtype
        assert torch.allclose(fresh.state_dict()[k], v, rtol=1e-3, atol=1e-4)
    assert export([str(full), str(tmp_path / "f32.pt"), "--float32"]) == 0
    f32 = load_checkpoint(tmp_path / "f32.pt")["model"]
    assert all(torch.equal(f32[k], v) for k, v in raw["model"].items())
    # a run folder holding only the weights-only file evaluates, but does not resume
    full.unlink()
    for p in (run / "checkpoints").glob("*.pt"):
        p.unlink()
    slim.replace(full)
    with pytest.raises(CheckpointError, match="weights-only"):
        Trainer(run, ToyMethod(), TrainerConfig(iters=8, checkpoint_every=4,
                                                progress=False)).fit(resume=True)
