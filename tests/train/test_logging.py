from __future__ import annotations

import json

import numpy as np
import pytest

from pica_mi.train import RunLogger, plot_losses, read_metrics


def test_log_truncate_and_partial_lines(tmp_path):
    with RunLogger(tmp_path, tensorboard=False) as logger:
        for step in range(1, 6):
            logger.log(step, {"loss": 1.0 / step, "psnr": float("inf")}, samples_per_s=10.0)
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"step": 6, "loss": 0.1')  # cut short by a killed process
    records = read_metrics(tmp_path)
    assert [r["step"] for r in records] == [1, 2, 3, 4, 5]
    assert records[1]["loss"] == 0.5 and records[1]["psnr"] is None
    assert records[1]["samples_per_s"] == 10.0
    assert RunLogger(tmp_path, tensorboard=False).truncate_after(3) == 3
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["step"] for line in lines] == [1, 2, 3]


def test_reserved_names_are_refused(tmp_path):
    with pytest.raises(ValueError, match="reserved"):
        RunLogger(tmp_path, tensorboard=False).log(1, {"step": 1.0})


def test_images_and_tensorboard(tmp_path):
    with RunLogger(tmp_path, purge_step=3) as logger:
        logger.log(3, {"loss": 0.5})
        paths = logger.log_images(3, {"val/render": np.full((4, 5, 3), 0.5, np.float32)})
        with pytest.raises(ValueError, match=r"shape \(H, W, 3\)"):
            logger.log_images(3, {"grey": np.zeros((4, 5), np.float32)})
    assert [p.name for p in paths] == ["step_00000003_val_render.png"]
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))


def test_plot_losses(tmp_path):
    with RunLogger(tmp_path, tensorboard=False) as logger:
        for step in range(1, 40):
            logger.log(step, {"loss": np.exp(-step / 10), "psnr": 20 + step / 4},
                       samples_per_s=100.0)
    path = plot_losses(tmp_path)
    assert path == tmp_path / "loss.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert plot_losses(empty).stat().st_size > 0
