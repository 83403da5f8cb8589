"""The CUDA variant, when a GPU is there: the raster path (a quad), a pixel-decoder
evaluation, and one training step of every registered method on its example data give the
same results as on ``llvm_ad_rgb``. Skipped without a CUDA GPU; the whole suite runs on CUDA
with ``PICA_MI_VARIANT=cuda_ad_rgb`` (``scripts/test.sh`` does that pass by itself when a GPU
is present)."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from pica_mi.variant import gpu_available

pytestmark = pytest.mark.skipif(not gpu_available(), reason="no CUDA GPU available")

_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import pica_mi
    pica_mi.set_variant(sys.argv[1])
    import drjit as dr
    import mitsuba as mi
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "pica_raster", "buffers": "mask,uv,depth"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 48, "height": 48,
                            "rfilter": {"type": "box"}}},
        "shape": {"type": "obj", "filename": sys.argv[2],
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}},
    })
    params = mi.traverse(scene)
    key = "shape.vertex_positions"
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=0)
    dr.backward(dr.sum(img))
    print(json.dumps({"image": np.array(img).tolist(),
                      "grad": np.array(dr.grad(params[key])).tolist()}))
    """)


def _run(variant: str, obj) -> dict:
    import json

    out = subprocess.run([sys.executable, "-c", _SCRIPT, variant, str(obj)], check=True,
                         capture_output=True, text=True, timeout=600)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_raster_render_and_gradients_match_llvm(tmp_path):
    import numpy as np

    obj = tmp_path / "quad.obj"
    obj.write_text("v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                   "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    cpu, gpu = _run("llvm_ad_rgb", obj), _run("cuda_ad_rgb", obj)
    np.testing.assert_allclose(gpu["image"], cpu["image"], atol=1e-4)
    np.testing.assert_allclose(gpu["grad"], cpu["grad"], rtol=1e-3, atol=1e-4)
    assert np.abs(cpu["grad"]).max() > 0


_DECODER_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import torch
    import pica_mi
    pica_mi.set_variant(sys.argv[1])
    import drjit as dr
    import mitsuba as mi
    from pica_mi.pica.pixel_decoder import PixelDecoderConfig, PixelDecoderParams, evaluate_drjit
    torch.manual_seed(0)
    cfg = PixelDecoderConfig(uv_map_size=16, uv_line_size=16)
    params = PixelDecoderParams(cfg)
    rng = np.random.default_rng(0)
    n = 4096
    uv = [mi.Float(rng.random(n).astype(np.float32)) for _ in range(2)]
    xyz = [mi.Float(rng.standard_normal(n).astype(np.float32)) for _ in range(3)]
    expr = mi.TensorXf(rng.standard_normal((16, 16, 4)).astype(np.float32))
    maps = [mi.TensorXf(t.detach().numpy()) for t in (params.uv_map, params.uv_u, params.uv_v)]
    flat = mi.Float(params.flat_weights().detach().numpy())
    rgb = evaluate_drjit(uv, xyz, maps + [expr], flat, params.layer_shapes(), cfg)
    print(json.dumps({"rgb": [np.array(c).tolist() for c in rgb]}))
    """)

_STEP_SCRIPT = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    import numpy as np
    import torch
    import pica_mi
    pica_mi.set_variant(sys.argv[1])
    from pica_mi import methods
    from pica_mi.cli.main import build_parser
    spec = methods.get(sys.argv[2])
    folder = Path(sys.argv[3])
    example = spec.example(folder / "data") if sys.argv[4] == "make" else json.loads(sys.argv[4])
    out = folder / ("run_" + sys.argv[1])
    args = build_parser().parse_args(["fit", spec.name, "--" + spec.data_option,
                                      str(example["data"]), "--out", str(out), *example["fit"]])
    method = spec.create_run(args, out, spec.new_config(args))
    dev = pica_mi.device()
    tensors = [*method.model.parameters(), *method.model.buffers()]
    assert all(t.device == dev for t in tensors), "the model is not on pica_mi.device()"
    torch.manual_seed(0)
    losses = method.training_step(1, np.random.default_rng(0))
    losses["loss"].backward()
    assert losses["loss"].device == dev
    grads = [float(p.grad.norm()) for p in method.model.parameters() if p.grad is not None]
    print(json.dumps({"loss": float(losses["loss"]), "grads": grads, "device": str(dev),
                      "example": {**example, "data": str(example["data"])}}))
    """)


def _json_run(script: str, *argv) -> dict:
    import json

    out = subprocess.run([sys.executable, "-c", script, *map(str, argv)], check=True,
                         capture_output=True, text=True, timeout=900)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_pixel_decoder_evaluation_matches_llvm():
    import numpy as np

    cpu, gpu = _json_run(_DECODER_SCRIPT, "llvm_ad_rgb"), _json_run(_DECODER_SCRIPT, "cuda_ad_rgb")
    np.testing.assert_allclose(gpu["rgb"], cpu["rgb"], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["pica", "pva"])
def test_a_training_step_matches_llvm(name, tmp_path):
    """Loss and parameter-gradient norms of one training step, on the method's example data
    (made once, by the llvm run), on both variants; the run the registry builds has its model
    on ``pica_mi.device()`` (the GPU under CUDA)."""
    import json

    import numpy as np

    cpu = _json_run(_STEP_SCRIPT, "llvm_ad_rgb", name, tmp_path, "make")
    gpu = _json_run(_STEP_SCRIPT, "cuda_ad_rgb", name, tmp_path, json.dumps(cpu["example"]))
    assert (cpu["device"], gpu["device"].split(":")[0]) == ("cpu", "cuda")
    assert np.isfinite(cpu["loss"]) and cpu["grads"]
    np.testing.assert_allclose(gpu["loss"], cpu["loss"], rtol=1e-3)
    np.testing.assert_allclose(gpu["grads"], cpu["grads"], rtol=1e-2, atol=1e-7)
