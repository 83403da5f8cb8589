"""The method registry: a method is one package plus one registry entry.

A toy method, registered from this file (it ships nowhere), is fitted, evaluated, rendered
and reported by the same ``pica-mi`` commands as PiCA and PVA; every registered method runs
that chain on the tiny data its spec makes (``MethodSpec.example``)."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from pica_mi import methods
from pica_mi.io import atomic_write_text

SIZE = 8


# ------------------------------------------------------------------ the toy method package
@dataclass(frozen=True)
class ToyConfig:
    """An image of SIZE x SIZE pixels learnt directly (its parameters are the pixels)."""

    iters: int = 20
    lr: float = 0.2
    batch_size: int = 1
    brightness: float = 1.0

    def __post_init__(self):
        if self.brightness <= 0:
            raise ValueError(f"brightness must be > 0, got {self.brightness}")


class ToyMethod:
    def __init__(self, data_dir, cfg: ToyConfig):
        self.cfg = cfg
        self.target = torch.from_numpy(np.load(Path(data_dir) / "target.npy")) * cfg.brightness
        self.model = torch.nn.Module()
        self.model.image = torch.nn.Parameter(torch.zeros(SIZE, SIZE, 3))
        self.samples_per_step = SIZE * SIZE

    def training_step(self, step, rng):
        loss = (self.model.image - self.target).pow(2).mean()
        return {"loss": loss}


TOY_OPTIONS = (methods.ConfigOption("--brightness", "brightness", "target scale"),)


def _toy_open(run_dir, data_dir=None, load_weights=True, progress=True, args=None):
    from pica_mi.train.runs import load_newest_weights, read_run_file

    info, cfg = read_run_file(run_dir, "toy.json", "toy", lambda d: ToyConfig(**d))
    method = ToyMethod(data_dir or info["data"], cfg)
    if load_weights:
        load_newest_weights(method, run_dir)
    return method


def _toy_create(args, out, cfg):
    method = ToyMethod(args.data, cfg)
    Path(out).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(out) / "toy.json", json.dumps(
        {"method": "toy", "data": str(Path(args.data).resolve()),
         "config": dataclasses.asdict(cfg)}))
    return method


def _toy_predict(method, item):
    rgb = method.model.image.detach().numpy().clip(0, 1)
    return {"name": item, "rgb": rgb, "gt": method.target.numpy(), "metric_mask": None,
            "grid_label": item, "fields": {}}


def _toy_render(args, run_dir):
    from pica_mi.capture.images import write_image

    method = _toy_open(run_dir)
    write_image(Path(args.out) / "toy.png", method.model.image.detach().numpy().clip(0, 1))
    return 0


def _toy_report(args):
    from pica_mi.metrics import markdown_table

    rows = {}
    for run in args.runs:
        spec = methods.spec_of_run(run)
        method = spec.open_run(run)
        rows[Path(run).name] = methods.evaluate(spec, method, "train", lpips=None,
                                                progress=False)[0]
    Path(args.out).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(args.out) / "report.md", markdown_table(rows))
    return 0


def _toy_example(folder):
    data = Path(folder) / "toy_data"
    data.mkdir(parents=True)
    rng = np.random.default_rng(0)
    np.save(data / "target.npy", rng.random((SIZE, SIZE, 3)).astype(np.float32) * 0.8)
    return {"data": data, "fit": ["--iters", "30"], "eval": ["--split", "train",
                                                             "--lpips", "none"],
            "render": [], "report": []}


def _toy_report_arguments(parser):
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--out", required=True)


TOY = methods.MethodSpec(
    name="toy", help="a learnt image (test only)", run_file="toy.json", data_option="data",
    data_help="folder with target.npy", splits=("train",),
    add_arguments=lambda p: methods.config_options(p, ToyConfig, TOY_OPTIONS),
    new_config=lambda args: methods.apply_options(
        dataclasses.replace(ToyConfig(), **({"iters": args.iters} if args.iters else {})),
        args, TOY_OPTIONS),
    create_run=_toy_create, open_run=_toy_open,
    trainer_options=lambda cfg: {"iters": cfg.iters, "lr": cfg.lr},
    eval_items=lambda method, split, args: ["image"], predict=_toy_predict,
    render=_toy_render, report=_toy_report, add_report_arguments=_toy_report_arguments,
    example=_toy_example)


@pytest.fixture
def toy_registered():
    methods.register(TOY)
    yield TOY
    methods.unregister("toy")


# ------------------------------------------------------------------ tests
def test_fit_help_lists_every_registered_method(toy_registered, capsys):
    from pica_mi.cli.main import main

    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    out = capsys.readouterr().out
    for name in ("pica", "pva", "toy"):
        assert name in out
    assert "a learnt image" in out


def test_registry_refuses_clashes_and_names_unknown_methods(toy_registered):
    with pytest.raises(ValueError, match="clashes"):
        methods.register(dataclasses.replace(TOY, help="another"))
    with pytest.raises(ValueError, match="clashes"):
        methods.register(dataclasses.replace(TOY, name="toy2"))    # same run file
    with pytest.raises(ValueError, match="registered: pica, pva, prior, monocular, toy"):
        methods.get("nope")
    assert methods.register(TOY) is TOY


def test_config_options_are_typed_from_the_dataclass_and_validated(toy_registered, tmp_path):
    import argparse

    parser = argparse.ArgumentParser()
    methods.config_options(parser, ToyConfig, TOY_OPTIONS)
    args = parser.parse_args(["--brightness", "0.5"])
    assert args.brightness == 0.5 and isinstance(args.brightness, float)
    assert methods.apply_options(ToyConfig(), args, TOY_OPTIONS).brightness == 0.5
    with pytest.raises(ValueError, match="brightness must be > 0"):
        methods.apply_options(ToyConfig(), parser.parse_args(["--brightness", "-1"]),
                              TOY_OPTIONS)


def test_entry_point_methods_are_loaded(monkeypatch):
    """A method another package declares under the ``pica_mi.methods`` entry point group."""
    import importlib.metadata as md

    class EP:
        name, value = "toy", "tests.test_methods:TOY"

        def load(self):
            return TOY

    real = md.entry_points
    monkeypatch.setattr(md, "entry_points",
                        lambda group=None, **kw: [EP()] if group == methods.ENTRY_POINT_GROUP
                        else real(group=group, **kw))
    monkeypatch.setattr(methods, "_loaded", False)
    try:
        assert "toy" in methods.methods()
    finally:
        methods.unregister("toy")


def test_a_bad_option_leaves_no_run_folder(toy_registered, tmp_path, capsys):
    from pica_mi.cli.main import main

    example = _toy_example(tmp_path)
    run = tmp_path / "run"
    assert main(["fit", "toy", "--data", str(example["data"]), "--out", str(run),
                 "--brightness", "-2"]) == 2
    assert main(["fit", "toy", "--data", str(example["data"]), "--out", str(run),
                 "--keep-checkpoints", "0"]) == 2
    assert not run.exists()
    assert capsys.readouterr().err.count("pica-mi: error:") == 2


def _chain(spec, tmp_path, variant_name):
    """fit -> eval -> render (-> report) from the command line, for ``spec``."""
    from pica_mi.cli.main import main

    assert spec.example is not None, f"method {spec.name} registers no example data"
    ex = spec.example(tmp_path)
    run = tmp_path / f"{spec.name}_run"
    assert main(["--variant", variant_name, "fit", spec.name, f"--{spec.data_option}",
                 str(ex["data"]), "--out", str(run), "--quiet", *ex["fit"]]) == 0
    assert spec.is_run(run) and list((run / "checkpoints").glob("step_*.pt"))
    metrics = tmp_path / "metrics.json"
    assert main(["--variant", variant_name, "eval", str(run), "--out", str(metrics),
                 "--quiet", *ex["eval"]]) == 0
    split = ex["eval"][ex["eval"].index("--split") + 1]
    result = json.loads(metrics.read_text())[split]
    assert result["n_images"] >= 1 and np.isfinite(result["mse"])
    renders = tmp_path / "renders"
    assert main(["--variant", variant_name, "render", str(run), "--out", str(renders),
                 "--quiet", *ex["render"]]) == 0
    assert list(renders.glob("*.png"))
    if spec.report is not None and ex["report"] is not None:
        report = tmp_path / "report"
        argv = ["--variant", variant_name, "report", spec.name, str(run), "--out", str(report)]
        if spec.name != "toy":
            argv.append("--quiet")
        assert main(argv + ex["report"]) == 0
        assert (report / "report.md").read_text().strip()
    return result


def test_toy_method_runs_through_fit_eval_render_report(toy_registered, tmp_path, variant):
    result = _chain(TOY, tmp_path, variant)
    assert result["psnr"] > 20     # 30 Adam steps at lr 0.2 learn the 8 x 8 image


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(methods.methods()))
def test_every_registered_method_runs_through_fit_eval_render_report(name, tmp_path, variant):
    """(``variant`` clears Dr.Jit's state afterwards: one method's scenes must not linger into
    the next one's renders.)"""
    _chain(methods.get(name), tmp_path, variant)
