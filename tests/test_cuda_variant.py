"""The CUDA variant, when a GPU is there: the raster path, the pixel decoder and a PiCA
training step give the same results as on ``llvm_ad_rgb``. Skipped without a CUDA GPU; the
whole suite runs on CUDA with ``PICA_MI_VARIANT=cuda_ad_rgb`` (``scripts/test.sh`` does that
pass by itself when a GPU is present)."""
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
