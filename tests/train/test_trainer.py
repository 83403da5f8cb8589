from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from pica_mi.train import (CheckpointDir, Trainer, TrainerConfig, load_checkpoint,
                           read_metrics)

from .toy_method import ToyMethod

TESTS_DIR = Path(__file__).resolve().parents[1]


def cfg(**kw) -> TrainerConfig:
    base = dict(iters=30, lr=1e-2, log_every=1, checkpoint_every=5, image_every=0,
                keep_checkpoints=3, seed=3, progress=False)
    base.update(kw)
    return TrainerConfig(**base)


def assert_same_state(a: torch.nn.Module, b: torch.nn.Module, atol: float = 0.0):
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        if atol == 0.0:
            assert torch.equal(sa[k], sb[k]), k
        else:
            assert (sa[k] - sb[k]).abs().max().item() <= atol, k


def assert_same_optimizer(a: torch.optim.Optimizer, b: torch.optim.Optimizer):
    sa, sb = a.state_dict()["state"], b.state_dict()["state"]
    assert sa.keys() == sb.keys() and sa
    for i in sa:
        for k in sa[i]:
            assert torch.equal(sa[i][k], sb[i][k]), (i, k)


def numbers(records: list[dict]) -> list[dict]:
    """Records without the timing fields (which differ between runs)."""
    return [{k: v for k, v in r.items() if k not in ("time", "samples_per_s")} for r in records]


def fit(run: Path, method=None, resume=False, **kw):
    method = method or ToyMethod()
    trainer = Trainer(run, method, cfg(**kw))
    return trainer, trainer.fit(resume=resume)


def test_fit_reduces_loss_and_writes_logs(tmp_path):
    run = tmp_path / "run"
    trainer, result = fit(run, iters=100, lr=3e-2, log_every=5, checkpoint_every=20,
                          image_every=50, progress=True)
    records = read_metrics(run)
    assert [r["step"] for r in records] == list(range(5, 101, 5))
    assert records[-1]["loss"] < 0.3 * records[0]["loss"]
    assert all(r["samples_per_s"] > 0 for r in records)
    assert {"mse", "psnr", "grad_norm"} <= set(records[-1])
    assert result == records[-1]
    assert (run / "loss.png").stat().st_size > 1000
    assert list((run / "tensorboard").glob("events.out.tfevents.*"))
    assert sorted(p.name for p in (run / "images").glob("*.png")) == [
        "step_00000050_prediction.png", "step_00000100_prediction.png"]
    assert TrainerConfig.from_json((run / "trainer.json").read_text()) == trainer.config
    assert [s for s, _ in trainer.checkpoints.list()] == [60, 80, 100]
    assert not (run / "checkpoints" / "step_00000040.pt").exists()


def test_resume_equals_uninterrupted_fit(tmp_path):
    full, _ = fit(tmp_path / "full", iters=30)
    part, _ = fit(tmp_path / "part", iters=12)
    assert part.step == 12
    resumed, result = fit(tmp_path / "part", iters=30, resume=True)
    assert resumed.step == 30 and result["step"] == 30
    assert_same_state(full.method.model, resumed.method.model)
    assert_same_optimizer(full.optimizer, resumed.optimizer)
    assert resumed.method.steps_seen == list(range(13, 31))
    steps = [r["step"] for r in read_metrics(tmp_path / "part")]
    assert steps == list(range(1, 31))
    assert numbers(read_metrics(tmp_path / "part")) == numbers(read_metrics(tmp_path / "full"))


def test_logging_images_does_not_change_training(tmp_path):
    """ToyMethod.log_images draws from torch's generator; the trainer restores it."""
    plain, _ = fit(tmp_path / "plain", iters=12, image_every=0)
    imaged, _ = fit(tmp_path / "imaged", iters=12, image_every=3)
    assert len(list((tmp_path / "imaged" / "images").glob("*.png"))) == 4
    assert_same_state(plain.method.model, imaged.method.model)


def test_resume_truncates_logs_written_after_the_checkpoint(tmp_path):
    run = tmp_path / "run"
    fit(run, iters=12, checkpoint_every=5)
    # as if killed after step 12 was logged but before its checkpoint: newest is step 10
    (run / "checkpoints" / "step_00000012.pt").unlink()
    resumed, _ = fit(run, iters=14, checkpoint_every=5, resume=True)
    assert resumed.method.steps_seen == [11, 12, 13, 14]
    assert [r["step"] for r in read_metrics(run)] == list(range(1, 15))


_CHILD = textwrap.dedent("""
    import sys
    import torch
    sys.path.insert(0, sys.argv[1])
    torch.set_num_threads(int(sys.argv[3]))
    from train.toy_method import ToyMethod
    from pica_mi.train import Trainer, TrainerConfig
    Trainer(sys.argv[2], ToyMethod(kill_at=17),
            TrainerConfig.from_json(sys.argv[4])).fit()
    """)


def test_fit_killed_by_sigkill_resumes_to_the_same_result(tmp_path):
    """The fault test: a real process dies mid-run (SIGKILL at step 17; checkpoints at 5, 10,
    15; metrics logged to 16), then a resumed fit matches an uninterrupted one."""
    run = tmp_path / "killed"
    config = cfg(iters=30, log_every=2, checkpoint_every=5)
    child = subprocess.run(
        [sys.executable, "-c", _CHILD, str(TESTS_DIR), str(run), str(torch.get_num_threads()),
         config.to_json()], capture_output=True, text=True, timeout=120)
    assert child.returncode == -signal.SIGKILL, child.stderr
    assert [s for s, _ in CheckpointDir(run / "checkpoints").list()] == [5, 10, 15]
    assert read_metrics(run)[-1]["step"] == 16

    resumed = Trainer(run, ToyMethod(), config)
    resumed.fit(resume=True)
    assert resumed.method.steps_seen == list(range(16, 31))
    full, _ = fit(tmp_path / "full", iters=30, log_every=2, checkpoint_every=5)
    assert_same_state(full.method.model, resumed.method.model, atol=1e-7)
    records = read_metrics(run)
    assert [r["step"] for r in records] == list(range(2, 31, 2))
    # step 16 was logged by the killed process, dropped on resume and logged again
    for a, b in zip(numbers(records), numbers(read_metrics(tmp_path / "full"))):
        assert a.keys() == b.keys() and all(abs(a[k] - b[k]) <= 1e-6 * (1 + abs(b[k]))
                                            for k in a), (a, b)


@pytest.mark.parametrize("how", ["sigint", "raise"])
def test_interrupt_checkpoints_last_completed_step(tmp_path, how):
    run = tmp_path / "run"
    method = ToyMethod(sigint_at=6) if how == "sigint" else ToyMethod(raise_interrupt_at=7)
    with pytest.raises(KeyboardInterrupt):
        fit(run, method=method, iters=20, checkpoint_every=100)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert [s for s, _ in CheckpointDir(run / "checkpoints").list()] == [6]
    assert method.steps_seen == list(range(1, 8 if how == "raise" else 7))
    resumed, _ = fit(run, iters=20, checkpoint_every=100, resume=True)
    full, _ = fit(tmp_path / "full", iters=20, checkpoint_every=100)
    assert_same_state(full.method.model, resumed.method.model)
    assert [r["step"] for r in read_metrics(run)] == list(range(1, 21))


def test_refuses_to_overwrite_an_existing_run(tmp_path):
    run = tmp_path / "run"
    fit(run, iters=5)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match="exists; use --resume or another --out"):
        fit(run, iters=5)
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_resume_without_checkpoints_starts_fresh(tmp_path):
    trainer, result = fit(tmp_path / "new", iters=3, resume=True)
    assert trainer.method.steps_seen == [1, 2, 3] and result["step"] == 3


def test_nonfinite_loss_raises_after_saving_the_last_good_state(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(FloatingPointError, match=r"non-finite loss at step 7 \(loss=nan"):
        fit(run, method=ToyMethod(nan_at=7), iters=12, checkpoint_every=100)
    assert [s for s, _ in CheckpointDir(run / "checkpoints").list()] == [6]
    assert load_checkpoint(run / "checkpoints" / "step_00000006.pt")["step"] == 6
    # the saved state is that before step 7, random generators included
    resumed, _ = fit(run, iters=12, checkpoint_every=100, resume=True)
    full, _ = fit(tmp_path / "full", iters=12, checkpoint_every=100)
    assert_same_state(full.method.model, resumed.method.model)


def test_param_groups_scale_the_learning_rate(tmp_path):
    method = ToyMethod()
    before = {k: v.clone() for k, v in method.model.state_dict().items()}
    trainer, _ = fit(tmp_path / "run", method=method, iters=5, param_groups={"decoder.": 0.0})
    after = method.model.state_dict()
    assert torch.equal(after["decoder.weight"], before["decoder.weight"])
    assert not torch.equal(after["encoder.weight"], before["encoder.weight"])
    assert [g["lr"] for g in trainer.optimizer.param_groups] == [1e-2, 0.0]
    with pytest.raises(ValueError, match="match no trainable parameter"):
        fit(tmp_path / "typo", iters=5, param_groups={"decodr.": 0.5})


def test_a_method_s_stage_scales_multiply_its_groups_learning_rates(tmp_path):
    """``method.lr_scales(step)``: the decoder frozen (0) to step 3, then at half its group's
    rate; a scale for a group the optimiser lacks is refused in one message."""
    class Staged(ToyMethod):
        def lr_scales(self, step):
            return {"decoder.": 0.0 if step <= 3 else 0.5}

    method = Staged()
    start = method.model.decoder.weight.detach().clone()
    trainer, _ = fit(tmp_path / "three", method=method, iters=3, param_groups={"decoder.": 2.0})
    assert torch.equal(method.model.decoder.weight, start)
    trainer, _ = fit(tmp_path / "three", method=method, iters=6, param_groups={"decoder.": 2.0},
                     resume=True)
    assert not torch.equal(method.model.decoder.weight, start)
    assert [g["lr"] for g in trainer.optimizer.param_groups] == pytest.approx([1e-2, 1e-2])

    class Typo(ToyMethod):
        def lr_scales(self, step):
            return {"decodr.": 1.0}

    with pytest.raises(ValueError, match="lr_scales"):
        fit(tmp_path / "typo", method=Typo(), iters=2)


def test_grad_clip_applies_before_the_update(tmp_path):
    """Adam's first step moves each weight by about lr whatever the gradient scale, unless
    the clipped gradient is far below Adam's eps (1e-8)."""
    def first_step_change(**kw) -> float:
        method = ToyMethod()
        w0 = method.model.encoder.weight.detach().clone()
        fit(tmp_path / f"run{len(kw)}", method=method, iters=1, **kw)
        return (method.model.encoder.weight - w0).abs().max().item()

    assert first_step_change() > 0.5e-2
    assert first_step_change(grad_clip=1e-12) < 1e-5


def test_a_second_trainer_on_a_running_folder_is_refused(tmp_path):
    from pica_mi.train.trainer import _RunLock

    run = tmp_path / "run"
    run.mkdir()
    with _RunLock(run):
        with pytest.raises(ValueError, match="another trainer is running"):
            fit(run, iters=2)


def test_max_minutes_stops_early_with_a_checkpoint(tmp_path):
    run = tmp_path / "run"
    trainer, result = fit(run, iters=50, checkpoint_every=100, max_minutes=1e-9)
    assert trainer.step == 1 and result["step"] == 1
    assert [s for s, _ in trainer.checkpoints.list()] == [1]
    resumed, result = fit(run, iters=50, checkpoint_every=100, resume=True)
    assert resumed.step == 50 and result["step"] == 50


def test_bad_training_step_output_is_reported(tmp_path):
    class NoLoss(ToyMethod):
        def training_step(self, step, rng):
            return {"mse": super().training_step(step, rng)["mse"]}

    with pytest.raises(ValueError, match="'loss' entry"):
        fit(tmp_path / "run", method=NoLoss(), iters=2)


def test_config_json_round_trip_and_errors():
    c = TrainerConfig(iters=7, betas=(0.5, 0.9), param_groups={"a.": 0.1}, grad_clip=1.0)
    assert TrainerConfig.from_json(c.to_json()) == c
    assert json.loads(c.to_json())["betas"] == [0.5, 0.9]
    with pytest.raises(ValueError, match="unknown keys"):
        TrainerConfig.from_json('{"iter": 5}')
    with pytest.raises(ValueError, match="log_every"):
        TrainerConfig(log_every=0)


def test_learning_rate_decays_exponentially_and_resumes_exactly(tmp_path):
    straight = Trainer(tmp_path / "a", ToyMethod(seed=1), cfg(lr_final=0.01, param_groups={"encoder": 2.0}))
    straight.fit()
    lrs = [g["lr"] for g in straight.optimizer.param_groups]
    assert sorted(lrs) == pytest.approx(sorted([1e-4, 2e-4]))
    assert straight._lr_at(1) == pytest.approx(1e-2) and straight._lr_at(30) == pytest.approx(1e-4)
    assert straight._lr_at(16) == pytest.approx(1e-2 * 0.01 ** (15 / 29))
    Trainer(tmp_path / "b", ToyMethod(seed=1), cfg(iters=12, lr_final=0.01 ** (11 / 29),
                                                  param_groups={"encoder": 2.0})).fit()
    # resuming with the full schedule continues it where it stopped
    resumed = Trainer(tmp_path / "b", ToyMethod(seed=1), cfg(lr_final=0.01, param_groups={"encoder": 2.0}))
    resumed.fit(resume=True)
    assert_same_state(straight.method.model, resumed.method.model, atol=1e-6)
    with pytest.raises(ValueError, match="lr_final"):
        TrainerConfig(lr_final=0.0)


def test_time_schedule_decays_over_the_time_budget_across_resumes(tmp_path):
    """``lr_schedule="time"``: the decay spans max_minutes of the run's fitting (or iters, if
    that comes first), and the fitting time so far travels in the checkpoint."""
    with pytest.raises(ValueError, match="needs max_minutes"):
        cfg(lr_schedule="time")
    with pytest.raises(ValueError, match="lr_schedule"):
        cfg(lr_schedule="epochs")
    t = Trainer(tmp_path / "a", ToyMethod(seed=1),
                cfg(iters=1000, lr_final=0.01, lr_schedule="time", max_minutes=2.0))
    assert t._lr_at(1, fit_seconds=0.0) == pytest.approx(1e-2)
    assert t._lr_at(1, fit_seconds=60.0) == pytest.approx(1e-2 * 0.01 ** 0.5)
    assert t._lr_at(1, fit_seconds=600.0) == pytest.approx(1e-4)
    assert t._lr_at(1000, fit_seconds=0.0) == pytest.approx(1e-4)  # iters came first
    steps = Trainer(tmp_path / "b", ToyMethod(seed=1), cfg(iters=1000, lr_final=0.01))
    assert steps._lr_at(1, fit_seconds=600.0) == pytest.approx(1e-2)  # "steps" ignores time

    t.config.iters = 8
    t.fit()
    first = t.fit_seconds()
    saved = load_checkpoint(CheckpointDir(tmp_path / "a" / "checkpoints").list()[-1][1])
    assert 0 < saved["extra"]["trainer"]["fit_seconds"] <= first
    resumed = Trainer(tmp_path / "a", ToyMethod(seed=1),
                      cfg(iters=12, lr_final=0.01, lr_schedule="time", max_minutes=2.0))
    resumed.fit(resume=True)
    assert resumed._fit_seconds_before == pytest.approx(saved["extra"]["trainer"]["fit_seconds"])
    assert resumed.fit_seconds() > resumed._fit_seconds_before
    assert TrainerConfig.from_json(resumed.config.to_json()).lr_schedule == "time"
