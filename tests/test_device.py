"""``pica_mi.device()``: the CPU on ``llvm_ad_rgb``, the GPU Dr.Jit uses on ``cuda_ad_rgb``; the
models the registry builds for a fit live there (run on CUDA with ``PICA_MI_VARIANT``)."""
from __future__ import annotations

import pytest
import torch

import pica_mi
from pica_mi import methods


def test_device_follows_the_variant(variant):
    dev = pica_mi.device()
    if variant.startswith("cuda_"):
        assert dev.type == "cuda" and dev.index is not None
    else:
        assert dev == torch.device("cpu")


def test_device_is_cpu_without_a_variant_or_on_llvm(monkeypatch):
    import mitsuba as mi

    monkeypatch.setattr(mi, "variant", lambda: None)
    assert pica_mi.device() == torch.device("cpu")
    monkeypatch.setattr(mi, "variant", lambda: "llvm_ad_rgb")
    assert pica_mi.device() == torch.device("cpu")


@pytest.mark.parametrize("name", ["pica", "pva"])
def test_registry_builds_models_on_the_device(name, tmp_path, variant):
    from pica_mi.cli.main import build_parser

    spec = methods.get(name)
    example = spec.example(tmp_path / "data")
    out = tmp_path / "run"
    args = build_parser().parse_args(["fit", spec.name, f"--{spec.data_option}",
                                      str(example["data"]), "--out", str(out), *example["fit"]])
    method = spec.create_run(args, out, spec.new_config(args))
    dev = pica_mi.device()
    tensors = dict(method.model.named_parameters()) | dict(method.model.named_buffers())
    assert tensors
    assert {k: t.device for k, t in tensors.items() if t.device != dev} == {}
    if variant.startswith("llvm_"):
        assert dev == torch.device("cpu")
