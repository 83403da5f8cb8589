"""PiCA fits that must agree with an uninterrupted one-process fit of the same seed: one killed
with SIGKILL mid-run and resumed with ``--resume``, and one run data-parallel by ``torchrun``
with 2 processes on the CPU (gloo).

Tolerance: after 24 Adam steps (lr 2e-3, uv maps 2e-2) the parameters agree to 5e-3 in the
worst entry and 5e-5 RMS over all 660k entries. Two identical one-process fits already differ
by up to ~1e-3 (RMS ~5e-6): Dr.Jit's reductions of gradients over pixels run in a
thread-dependent order, and Adam turns the rounding differences of near-zero gradients into
differences of up to a step. A resume that replayed different views or noise differs by
orders of magnitude more. The fits trace pixel centres (``--render-subpixels 1``): with 2 x 2
supersampling many more uv-map texels get near-zero gradients, and the same rounding noise
grows to ~1e-2 in single entries (RMS ~1e-4), too close to what the test must catch.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

pytestmark = pytest.mark.slow

MAX_TOL, RMS_TOL = 5e-3, 5e-5


def _fit_args(capture, run, iters):
    # checkpoints every 3 steps, and all kept: the oldest serves as a "before" state
    return ["fit", "pica", "--capture", str(capture), "--out", str(run), "--iters", str(iters),
            "--batch", "2", "--checkpoint-every", "3", "--keep-checkpoints", "10",
            "--log-every", "1", "--image-every", "0", "--heldout-cameras", "2",
            "--heldout-segments", "1", "--render-subpixels", "1", "--quiet"]


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "pica_mi.cli.main", *args]


def _env():
    env = dict(os.environ)
    env.setdefault("PICA_MI_VARIANT", "llvm_ad_rgb")
    return env


def _final_model(run: Path) -> dict[str, torch.Tensor]:
    from pica_mi.train import CheckpointDir

    step, path = CheckpointDir(run / "checkpoints").list()[-1]
    return torch.load(path, weights_only=True)["model"]


def _oldest_model(run: Path) -> dict[str, torch.Tensor]:
    from pica_mi.train import CheckpointDir

    step, path = CheckpointDir(run / "checkpoints").list()[0]
    assert step <= 12
    return torch.load(path, weights_only=True)["model"]


def _assert_same_parameters(a: dict, b: dict, initial: dict | None = None) -> float:
    assert a.keys() == b.keys()

    def diff(x, y):
        return torch.cat([(x[k].double() - y[k].double()).reshape(-1) for k in x
                          if x[k].is_floating_point()]).abs()

    d = diff(a, b)
    assert float(d.max()) < MAX_TOL and float(d.pow(2).mean().sqrt()) < RMS_TOL, \
        (float(d.max()), float(d.pow(2).mean().sqrt()))
    if initial is not None:  # the fits moved the parameters by much more than the tolerance
        moved = diff(a, initial)
        assert float(moved.pow(2).mean().sqrt()) > 20 * RMS_TOL, float(moved.pow(2).mean())
    return float(d.max())


@pytest.fixture(scope="module")
def reference_fit(tiny_capture, tmp_path_factory):
    """An uninterrupted one-process fit of 24 steps."""
    run = tmp_path_factory.mktemp("reference") / "run"
    subprocess.run(_cli(*_fit_args(tiny_capture, run, 24)), check=True, env=_env(),
                   capture_output=True, timeout=600)
    return run


def test_fit_killed_by_sigkill_resumes_to_the_same_parameters(tiny_capture, reference_fit,
                                                              tmp_path):
    from pica_mi.train import CheckpointDir, read_metrics

    run = tmp_path / "killed"
    child = subprocess.Popen(_cli(*_fit_args(tiny_capture, run, 24)), env=_env(),
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = run / "checkpoints"
    deadline = time.monotonic() + 300
    try:
        while not (ckpt / "step_00000009.pt").exists():
            assert child.poll() is None, child.stderr.read().decode()
            assert time.monotonic() < deadline, "the fit never reached step 9"
            time.sleep(0.005)
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=60) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
    killed_at = [s for s, _ in CheckpointDir(ckpt).list()][-1]
    assert 9 <= killed_at < 24, "killed too late to test anything"

    resumed = subprocess.run(_cli(*_fit_args(tiny_capture, run, 24)[:-1], "--resume",
                                  "--quiet"), env=_env(), capture_output=True, text=True,
                             timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    _assert_same_parameters(_final_model(run), _final_model(reference_fit),
                            initial=_oldest_model(reference_fit))

    steps = [r["step"] for r in read_metrics(run)]
    assert steps == list(range(1, 25)), steps  # no gap, no duplicate
    for a, b in zip(read_metrics(run), read_metrics(reference_fit)):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-3)


@pytest.mark.skipif(not torch.distributed.is_available(), reason="no torch.distributed")
def test_two_processes_match_one_process_with_the_same_global_batch(tiny_capture,
                                                                     reference_fit, tmp_path):
    from pica_mi.train import read_metrics

    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.exists():
        torchrun = shutil.which("torchrun")
    assert torchrun, "torchrun not found next to the interpreter or on PATH"
    run = tmp_path / "ddp"
    env = _env() | {"OMP_NUM_THREADS": "1"}
    done = subprocess.run([str(torchrun), "--standalone", "--nproc-per-node", "2", "-m",
                           "pica_mi.cli.main", *_fit_args(tiny_capture, run, 24)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "2 processes" in done.stdout

    _assert_same_parameters(_final_model(run), _final_model(reference_fit),
                            initial=_oldest_model(reference_fit))
    # one writer: one record per step, the same values as the one-process fit
    records = read_metrics(run)
    assert [r["step"] for r in records] == list(range(1, 25))
    for a, b in zip(records, read_metrics(reference_fit)):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-3)
        assert a["image"] == pytest.approx(b["image"], rel=1e-3)
