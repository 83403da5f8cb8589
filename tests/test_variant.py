"""Variant choice and the LLVM check: an unusable libLLVM gives a clear error, not an abort."""
from __future__ import annotations

import glob
import os
import subprocess
import sys

import pytest

OLD_LLVM = sorted(glob.glob("/usr/lib/*-linux-gnu/libLLVM-1[456].so")) + \
    sorted(glob.glob("/usr/lib/llvm-1[456]/lib/libLLVM*.so*"))


def test_choose_variant_order(monkeypatch):
    from pica_mi.variant import choose_variant

    monkeypatch.setenv("PICA_MI_VARIANT", "scalar_rgb")
    assert choose_variant("llvm_ad_rgb") == "llvm_ad_rgb"
    assert choose_variant() == "scalar_rgb"
    monkeypatch.delenv("PICA_MI_VARIANT")
    assert choose_variant() in ("llvm_ad_rgb", "cuda_ad_rgb")


def test_set_variant_registers_plugins(variant):
    import mitsuba as mi

    assert mi.variant() == variant
    integrator = mi.load_dict({"type": "pica_raster", "buffers": "mask,uv"})
    assert integrator.aov_names() == ["mask", "uv.u", "uv.v"]


def test_unknown_variant_is_a_clear_error(variant):
    from pica_mi.variant import set_variant

    with pytest.raises(ValueError, match="not available"):
        set_variant("nonexistent_variant")


@pytest.mark.skipif(not OLD_LLVM, reason="no libLLVM 14-16 on this machine")
def test_old_llvm_is_refused_before_any_kernel(tmp_path):
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=OLD_LLVM[0], PICA_MI_VARIANT="llvm_ad_rgb")
    code = "import pica_mi; pica_mi.set_variant(); import drjit as dr; print(dr.sum(dr.llvm.Float([1,2])))"
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 1, p.stderr  # a Python exception, not SIGABRT (-6)
    assert "LLVMVersionError" in p.stderr and "libllvm19" in p.stderr
    assert "DRJIT_LIBLLVM_PATH" in p.stderr

    cli = subprocess.run([sys.executable, "-m", "pica_mi.cli.main", "synth", "--out",
                          str(tmp_path / "x")], env=env, capture_output=True, text=True,
                         timeout=120)
    assert cli.returncode == 2
    last = cli.stderr.strip().splitlines()[-1]
    assert last.startswith("pica-mi: error: Dr.Jit") and "libllvm19" in last
    assert not (tmp_path / "x").exists()


@pytest.mark.skipif(__import__("pica_mi.variant").variant.gpu_available(),
                    reason="a CUDA GPU is present")
def test_cuda_variant_without_a_gpu_is_a_clear_error():
    from pica_mi.variant import set_variant

    with pytest.raises(RuntimeError, match="needs a CUDA GPU.*use llvm_ad_rgb"):
        set_variant("cuda_ad_rgb")
